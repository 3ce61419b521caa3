"""The platform node's engage ramp: after an E-stop (or a park) engaging again blends the legs from
the park pose into the setpoint trajectory over ``node.engage_ramp_s`` (hil.node.node)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from dequantised import smoothed

from hil import REPO_ROOT
from hil.can import LinkSender
from hil.errors import ConfigError
from hil.config import from_dict
from hil.node import LegLimits, NodeParams, PlatformNode
from hil.node.node import ENGAGE_BLEND_PEAK_ACC, ENGAGE_BLEND_PEAK_RATE, engage_blend
from hil.platform.kinematics import inverse_kinematics, load_platform

DT = 1e-3
#: The platform file's leg limits with round neutral legs (1.2 m, the park pose).
LIMITS = dataclasses.replace(LegLimits.from_platform(load_platform()), neutral_leg_len_m=(1.2,) * 6)
PARK = 1.2
SHARE = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.3])
QUANTUM_M = 1e-5            # the link's leg resolution


def drive(node: PlatformNode, n: int, setpoint, commands: dict[int, str], period: int) -> np.ndarray:
    """Step ``n`` ticks from 0 with ``commands`` {tick: request} and ``setpoint(k)`` sent every
    ``period`` ticks; the commanded legs (n, 6)."""
    snd = LinkSender(node.codec)
    out = np.empty((n, 6))
    for k in range(n):
        frames = [snd.command_frame(commands[k])] if k in commands else []
        if k % period == 0:
            frames += snd.setpoint_frames(k, list(setpoint(k)))
        out[k] = node.step(k, frames)
        node.outbox()
    return out


def moving(k: int) -> np.ndarray:
    """A cue that moves all the time (offset 3 cm, ±2 cm at 0.5 Hz per leg share), on the link's
    leg quanta so that the frames carry it exactly."""
    x = 0.03 * SHARE + 0.02 * SHARE * np.sin(2 * np.pi * 0.5 * k * DT)
    return PARK + np.round(x / QUANTUM_M) * QUANTUM_M


def first_order_hold(setpoint, n: int, period: int) -> np.ndarray:
    """The node's setpoint trajectory (docs/models.md §7): each setpoint reached linearly over one
    setpoint period from the one before, ``traj(p·m + i) = x(m−1) + (x(m) − x(m−1))·(i + 1)/p``."""
    out = np.empty((n, 6))
    prev = setpoint(0)
    for m in range(0, n, period):
        x = setpoint(m)
        for i in range(min(period, n - m)):
            out[m + i] = prev + (x - prev) * (i + 1) / period
        prev = x
    return out


def accelerations(legs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    v = np.diff(legs, axis=0) / DT
    return v, np.diff(v, axis=0) / DT


@pytest.mark.parametrize("ramp_s", [1.0, 5.0])
def test_resume_after_estop_ramps_from_park_into_the_moving_trajectory(ramp_s):
    """E-stop while engaged on a moving cue, reset, engage: the legs follow
    ``park + s(t)·(trajectory(t) − park)`` with s the blend over ``engage_ramp_s``, then the
    trajectory itself, engaged after the configured time, inside every leg limit."""
    period = 10                                             # 100 Hz setpoints, first-order hold
    params = NodeParams(setpoint_period_s=period * DT, engage_ramp_s=ramp_s)
    node = PlatformNode(LIMITS, params)
    engage = 3000
    n = engage + int(ramp_s / DT) + 500
    states = []
    snd = LinkSender(node.codec)
    commands = {0: "engage", 1000: "estop", 1500: "reset", engage: "engage"}
    legs = np.empty((n, 6))
    for k in range(n):
        frames = [snd.command_frame(commands[k])] if k in commands else []
        if k % period == 0:
            frames += snd.setpoint_frames(k, list(moving(k)))
        legs[k] = node.step(k, frames)
        node.outbox()
        states.append(node.state)
    # the node's trajectory: the first-order hold through its de-quantising FIR, from the ramp's
    # first tick on (the park before voided the FIR's history)
    traj = smoothed(first_order_hold(moving, n, period), engage)
    assert states[999] == "engaged" and states[1000] == "fault" and states[engage - 1] == "parked"
    assert np.allclose(legs[engage - 1], PARK, atol=1e-12) and np.allclose(legs[engage - 2], PARK, atol=1e-12)
    # the ramp: the blend of the park pose into the moving trajectory, tick by tick
    N = int(round(ramp_s / DT))
    ks = np.arange(engage, engage + N)
    s = np.array([engage_blend((k - engage + 1) / N) for k in ks])
    expected = PARK + s[:, None] * (traj[ks] - PARK)
    err = np.abs(legs[ks] - expected).max()
    assert err < 1e-9, f"legs off the ramp by {err:.3g} m"
    # the node is engaged on the trajectory itself from the end of the ramp on, not before
    engaged_at = states.index("engaged", engage)
    assert engaged_at == engage + N
    assert np.abs(legs[engage + N - 1:] - traj[engage + N - 1:]).max() < 1e-9
    ramp = node.status().to_dict()["engage_ramps"]
    assert ramp == [{"t_s": engage * DT, "duration_s": pytest.approx(ramp_s), "limited": False}]
    # inside the leg limits all along, and the ramp's own share of the acceleration inside its bound
    v, a = accelerations(legs)
    assert np.abs(v).max() <= LIMITS.vel_max_mps + 1e-9 and np.abs(a).max() <= LIMITS.acc_max_mps2 + 1e-6
    assert np.all(legs >= node.lo) and np.all(legs <= node.hi)
    amp = np.abs(traj[ks] - PARK).max()
    assert ENGAGE_BLEND_PEAK_ACC * amp / ramp_s ** 2 <= node.ramp_acc_mps2
    _, a_traj = accelerations(PARK + s[:, None] * (traj[ks[-1]] - PARK))    # the blend alone (cue frozen)
    assert np.abs(a_traj).max() <= ENGAGE_BLEND_PEAK_ACC * amp / ramp_s ** 2 + 1e-6


def test_engage_blend_is_a_c2_step_with_the_stated_peaks():
    u = np.linspace(0.0, 1.0, 200_001)
    s = np.array([engage_blend(x) for x in u])
    du = u[1] - u[0]
    d1, d2 = np.gradient(s, du), np.gradient(np.gradient(s, du), du)
    assert s[0] == 0.0 and s[-1] == 1.0 and np.all(np.diff(s) >= 0)
    assert d1.max() == pytest.approx(ENGAGE_BLEND_PEAK_RATE, rel=1e-6)
    assert np.abs(d2[2:-2]).max() == pytest.approx(ENGAGE_BLEND_PEAK_ACC, rel=1e-4)
    assert abs(d1[0]) < 1e-6 and abs(d1[-1]) < 1e-6 and abs(d2[2]) < 1e-3 and abs(d2[-3]) < 1e-3
    assert engage_blend(-1.0) == 0.0 and engage_blend(2.0) == 1.0


def test_a_long_stroke_over_a_short_ramp_is_held_to_the_parks_force_bound():
    """A cue 13 cm of leg from park, engaged over 1 s on the heavy off-centre payload: the blend
    would need 10/√3·A/T² = 0.74 m/s² of leg acceleration, more than the park's force bound
    (0.63 m/s² at park_force_fraction 0.4), and 15/8·A/T = 0.24 m/s, more than ramp_vel_mps 0.2;
    the limiter holds the legs to both, then the ramp joins the cue exactly."""
    heavy = load_platform(model="rigid_body", payload=REPO_ROOT / "configs/platform/payload_heavy_offcentre.toml")
    params = from_dict(NodeParams, {"engage_ramp_s": 1.0, "ramp_acc_mps2": 5.0, "ramp_vel_mps": 0.2,
                                    "park_force_fraction": 0.4}, key="node")
    node = PlatformNode(heavy, params)
    bound = node.ramp_acc_mps2
    assert bound == node.park_acc_bound_mps2 < 5.0
    cue = inverse_kinematics(heavy, np.array([0.0, 0.0, -0.15, 0.0, 0.0, 0.0]))
    neutral = np.asarray(heavy.neutral_leg_len_m, float)
    cue = neutral + np.round((cue - neutral) / QUANTUM_M) * QUANTUM_M
    amp = np.abs(cue - neutral).max()
    assert ENGAGE_BLEND_PEAK_ACC * amp / 1.0 ** 2 > bound                # the plain blend would exceed it
    engage, n = 500, 4000
    states = []
    snd = LinkSender(node.codec)
    commands = {0: "engage", 100: "park", engage: "engage"}
    legs = np.empty((n, 6))
    for k in range(n):
        frames = [snd.command_frame(commands[k])] if k in commands else []
        frames += snd.setpoint_frames(k, list(neutral if k < engage else cue))
        legs[k] = node.step(k, frames)
        node.outbox()
        states.append(node.state)
    assert states[engage - 1] == "parked"
    ramp = node.status().to_dict()["engage_ramps"]
    assert len(ramp) == 1 and ramp[0]["limited"] and ramp[0]["duration_s"] >= 1.0
    v, a = accelerations(legs[engage - 2:])
    assert np.abs(a).max() <= bound + 1e-6, f"leg acceleration {np.abs(a).max():.4f} > bound {bound:.4f} m/s^2"
    assert np.abs(a).max() > 0.95 * bound                   # it is the bound that held it
    assert np.abs(v).max() <= params.ramp_vel_mps + 1e-9
    end = engage + int(round(ramp[0]["duration_s"] / DT))
    assert states[end] == "engaged" and np.abs(legs[end:] - cue).max() < 1e-9
    assert node.dof_guarded == 0


def test_the_first_engage_after_power_up_joins_as_before():
    """The bench engages at its first tick (the trajectory at rest at neutral): no ramp there, so
    the goldens are unchanged; the first engage after a park ramps (2 s by default)."""
    node = PlatformNode(LIMITS, NodeParams())
    states = []
    snd = LinkSender(node.codec)
    commands = {0: "engage", 1500: "park", 3000: "engage"}
    for k in range(5100):
        frames = [snd.command_frame(commands[k])] if k in commands else []
        frames += snd.setpoint_frames(k, [1.25] * 6)
        node.step(k, frames)
        node.outbox()
        states.append(node.state)
    # the power-up engage: at the ramp limits (0.05 m at 0.1 m/s and 0.5 m/s^2), well under 2 s
    assert states.index("engaged") < 1000 and states[2999] == "parked"
    assert states.index("engaged", 3000) == 5000
    assert [r["duration_s"] for r in node.status().engage_ramps] == [pytest.approx(2.0)]


@pytest.mark.parametrize("value", [0.5, 5.5, float("nan")])
def test_engage_ramp_s_outside_1_to_5_s_is_refused_naming_the_key(value):
    with pytest.raises(ConfigError, match=r"node\.engage_ramp_s"):
        from_dict(NodeParams, {"engage_ramp_s": value}, key="node")


def test_an_engage_during_a_park_joins_the_ramp_at_the_ramp_acceleration():
    """Engaging while the legs still move towards park: the ramp starts where they are, and their
    motion is turned round at the ramp's acceleration (plus the blend's own), never the hard 12 m/s²."""
    node = PlatformNode(LIMITS, NodeParams())
    legs = drive(node, 4000, lambda k: np.full(6, 1.3), {0: "engage", 1000: "park", 1300: "engage"}, 1)
    v, a = accelerations(legs)
    assert np.abs(v[1298]).max() > 0.04                     # parking at the engage, not yet at rest
    blend_acc = ENGAGE_BLEND_PEAK_ACC * np.abs(1.3 - legs[1299]).max() / 2.0 ** 2
    assert np.abs(a[1290:]).max() <= node.ramp_acc_mps2 + blend_acc + 1e-6
    assert node.state == "engaged" and np.abs(legs[-1] - 1.3).max() < 1e-9
    assert [r["t_s"] for r in node.status().engage_ramps] == [pytest.approx(1.3)]
