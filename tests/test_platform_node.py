"""hil.node: frame checks, state machine, watchdog, e-stop, and the never-past-the-limits core."""

from __future__ import annotations

import dataclasses

import json
import math
import random

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from dequantised import smoothed

from hil.config import from_dict, load_toml
from hil.errors import ConfigError
from hil.can import LinkCodec, LinkSender
from hil.platform.kinematics import load_platform
from hil.platform.limits import FREE_EPS_M, SMOOTH_TICKS
from hil.node import LegLimits, NodeParams, PlatformNode, limit_legs, limit_step, safe_speed

#: The platform file's [legs] limits, with round neutral legs (1.2 m) for readable expectations.
LIMITS = dataclasses.replace(LegLimits.from_platform(load_platform()), neutral_leg_len_m=(1.2,) * 6)
DT = 1e-3
TOL_P, TOL_V, TOL_A = 1e-12, 1e-9, 1e-6


def make(params: NodeParams | None = None):
    node = PlatformNode(LIMITS, params or NodeParams())
    return node, LinkSender(node.codec)


def check_motion(legs: np.ndarray, node: PlatformNode, vel=LIMITS.vel_max_mps, acc=LIMITS.acc_max_mps2):
    """Legs inside the clamped stroke; finite-difference velocity and acceleration within limits."""
    assert np.all(legs >= node.lo - TOL_P) and np.all(legs <= node.hi + TOL_P)
    v = np.diff(legs, axis=0) / DT
    assert np.all(np.abs(v) <= vel + TOL_V), np.abs(v).max()
    a = np.diff(np.vstack([np.zeros((1, 6)), v]), axis=0) / DT      # starts at rest
    assert np.all(np.abs(a) <= acc + TOL_A), np.abs(a).max()


def run(node, snd, n, setpoint=None, commands=None, start=0, mutate=None):
    """Step ``n`` ticks; ``setpoint(k)`` legs or None (send nothing); ``commands`` {tick: request}."""
    commands = commands or {}
    out = []
    for k in range(start, start + n):
        frames = []
        if k in commands:
            frames.append(snd.command_frame(commands[k]))
        if setpoint is not None:
            legs = setpoint(k)
            if legs is not None:
                frames += snd.setpoint_frames(k, legs)
        if mutate is not None:
            frames = mutate(k, frames)
        out.append(node.step(k, frames))
        node.outbox()
    return np.array(out)


def const(x):
    return lambda k: [x] * 6


# -- the limiter --------------------------------------------------------------------------------

def braking_travel(v: float, a: float, dt: float) -> float:
    """Distance covered moving at v this tick, then slowing by a*dt per tick to a stop."""
    d = 0.0
    while v > 0:
        d += v * dt
        v -= a * dt
    return d


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(0.0, 0.5), st.floats(0.5, 20.0))
def test_safe_speed_is_the_largest_speed_that_still_stops(dist, acc):
    v = safe_speed(dist, acc, DT)
    assert braking_travel(v, acc, DT) <= dist + 1e-12
    if dist > 1e-9:
        assert braking_travel(v * (1 + 1e-6) + 1e-9, acc, DT) > dist


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.floats(-0.6, 0.6), st.floats(-1.0, 1.0), st.floats(-5.0, 5.0))
def test_limit_step_stops_before_the_stroke_end_from_any_admissible_state(v0, target, target_vel):
    # start at full speed next to the upper end with a target beyond it in the direction of motion
    lo, hi = 1.0, 1.4
    p = hi - braking_travel(abs(v0), 12.0, DT) if v0 > 0 else lo + braking_travel(abs(v0), 12.0, DT)
    v, tvp = v0, target_vel
    ps = [p - v * DT, p]
    for _ in range(200):
        p_new = limit_step(p, v, min(max(target, lo), hi), target_vel, tvp, lo, hi, 0.6, 12.0, 0.1, 0.5, DT)
        v_new = (p_new - p) / DT
        assert lo - TOL_P <= p_new <= hi + TOL_P
        assert abs(v_new) <= 0.6 + TOL_V and abs(v_new - v) / DT <= 12.0 + TOL_A
        p, v, tvp = p_new, v_new, target_vel
        ps.append(p)


def test_limit_step_tracks_a_feasible_target_exactly():
    # inside all limits the engaged node reproduces the setpoint (deadbeat, no lag)
    lo, hi = 1.0, 1.4
    t = np.arange(500) * DT
    ref = 1.2 + 0.05 * np.sin(2 * np.pi * 1.0 * t)           # 0.31 m/s, 2 m/s^2
    v0 = (ref[0] - (1.2 + 0.05 * np.sin(-2 * np.pi * DT))) / DT      # already moving with the target
    p, v, tvp = ref[0], v0, v0
    out = []
    for k in range(1, len(t)):
        tv = (ref[k] - ref[k - 1]) / DT
        p_new = limit_step(p, v, ref[k], tv, tvp, lo, hi, 0.6, 12.0, 0.6, 12.0, DT)
        v, p, tvp = (p_new - p) / DT, p_new, tv
        out.append(p)
    assert np.max(np.abs(np.array(out) - ref[1:])) < 1e-12


# -- states ------------------------------------------------------------------------------------

_leg_state = st.tuples(st.floats(0.9, 1.5), st.floats(-0.8, 0.8), st.floats(0.9, 1.5), st.floats(-1.0, 1.0),
                       st.floats(-1.0, 1.0))


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(_leg_state, min_size=6, max_size=6), st.sampled_from([(0.1, 0.5), (0.6, 12.0), (0.6, 3.0)]),
       st.lists(st.sampled_from([0.5, 3.0, 12.0]), min_size=6, max_size=6))
def test_limit_legs_never_leaves_the_hard_box_from_an_admissible_state(legs, ramp, ramp_accs):
    """Six legs at once, each from a state the limiter itself could have produced, any target:
    the stroke, the speed limit, the acceleration limit and the braking distance all hold for
    200 ticks, and the returned velocities are the position differences."""
    lo, hi = 0.995, 1.405
    p = [min(max(x[0], lo), hi) for x in legs]
    v = [max(-0.6, min(0.6, x[1])) for x in legs]
    # admissible: the last tick's speed stops before the ends from the position before it, less
    # the limiter's own FREE_EPS_M (at the bare edge its braking needs eps/dt^2 = 1e-6 m/s^2 more)
    eps = FREE_EPS_M
    p = [min(max(pi, lo + eps + braking_travel(max(-vi, 0.0), 12.0, DT) - vi * DT * (vi < 0)),
             hi - eps - braking_travel(max(vi, 0.0), 12.0, DT) + vi * DT * (vi > 0)) for pi, vi in zip(p, v)]
    target = [min(max(x[2], lo), hi) for x in legs]
    tv = [x[3] for x in legs]
    tvp = [x[4] for x in legs]
    rv, _ = ramp
    for _ in range(200):
        p_new, v_new = limit_legs(p, v, target, tv, tvp, lo, hi, 0.6, 12.0, rv, ramp_accs, DT)
        for i in range(6):
            assert lo <= p_new[i] <= hi
            assert v_new[i] == (p_new[i] - p[i]) / DT
            assert abs(v_new[i]) <= 0.6 + TOL_V and abs(v_new[i] - v[i]) / DT <= 12.0 + TOL_A
            # this tick's speed still stops before either end from where the tick began
            assert braking_travel(max(v_new[i], 0.0), 12.0, DT) <= hi - p[i] + 1e-9
            assert braking_travel(max(-v_new[i], 0.0), 12.0, DT) <= p[i] - lo + 1e-9
        p, v, tvp = p_new, v_new, tv


def test_limit_step_brakes_time_optimally_to_a_wall():
    """Heading for the stroke end at full speed with a target beyond it: the leg brakes at the full
    deceleration only when it must, stops inside the stroke less than one braking step short of
    the end, and brakes for no more ticks than the analytic minimum ceil(v / (a dt)) (+1)."""
    lo, hi, vmax, amax = 1.0, 1.4, 0.6, 12.0
    p, v = 1.2, vmax
    ticks_at_full = 0
    vs = []
    for _ in range(400):
        p_new = limit_step(p, v, hi, 0.0, 0.0, lo, hi, vmax, amax, vmax, amax, DT)
        v_new = (p_new - p) / DT
        vs.append(v_new)
        p, v = p_new, v_new
        if v == 0.0:
            break
        ticks_at_full += abs(v - vmax) < 1e-12
    assert lo <= p <= hi and hi - p < amax * DT * DT + 1e-9        # stops within one tick's braking step
    decel = [k for k in range(1, len(vs)) if vs[k] < vs[k - 1] - 1e-12]
    assert len(decel) <= math.ceil(vmax / (amax * DT)) + 1
    assert all((vs[k - 1] - vs[k]) / DT <= amax + TOL_A for k in decel)


def test_power_up_parks_at_the_park_pose_and_needs_an_engage():
    node, snd = make(NodeParams(park_offset_m=-0.1))
    assert node.state == "off"
    legs = run(node, snd, 300, const(1.3))
    assert node.state == "parked"
    assert np.allclose(legs, 1.1)                      # park pose, setpoints ignored without engage
    assert node.status().setpoints_received == 300


def test_engage_ramps_to_the_setpoint_with_ramp_limits_then_tracks():
    node, snd = make()
    legs = run(node, snd, 3000, const(1.3), commands={5: "engage"})
    assert node.state == "engaged"
    assert np.allclose(legs[-1], 1.3, atol=1e-12)
    check_motion(legs, node, vel=NodeParams().ramp_vel_mps, acc=NodeParams().ramp_acc_mps2)
    # 0.1 m at 0.1 m/s and 0.5 m/s^2: 1 s cruise + 0.2 s ramps
    first = int(np.argmax(np.all(np.abs(legs - 1.3) < 1e-9, axis=1)))
    assert 1195 <= first - 5 <= 1210


@pytest.mark.parametrize("amplitude_m, freq_hz", [(0.1, 0.8), (0.04, 2.0), (0.025, 3.0)])
def test_engage_onto_a_moving_trajectory_joins_it_without_overshoot(amplitude_m, freq_hz):
    """Engaging while the setpoints already move (a drive that starts in motion): the legs join
    the trajectory and stay on it, however fast it accelerates within the leg limits.

    The trajectory is what a master that interpolates linearly sends (the bench's own stream has
    no velocity steps, tests/test_stream.py): 100 Hz poses, linearly interpolated to 1 kHz setpoints,
    so the leg velocity steps at every 10 ms boundary by more than ``acc_max·dt`` allows; the hard
    box makes the legs lag each step. That lag must be shed at the hard limits, not carried on as
    momentum at the engage ramp's 0.5 m/s² (which ran a leg 8 cm past a stopping trajectory)."""
    node, snd = make()
    # 100 Hz samples of legs from the park pose (neutral) on, already moving at the first one,
    # within the leg limits (A·ω ≤ 0.6 m/s, A·ω² ≤ 12 m/s²)
    w = 2 * np.pi * freq_hz
    assert amplitude_m * w < LIMITS.vel_max_mps and amplitude_m * w ** 2 < LIMITS.acc_max_mps2
    share = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.3])
    samples = [1.2 + amplitude_m * share * np.sin(w * (i * 0.01)) for i in range(301)]

    def setpoint(k):
        i, j = divmod(k, 10)
        return list(samples[i] + (samples[i + 1] - samples[i]) * (j + 1) / 10)

    legs = run(node, snd, 3000, setpoint, commands={0: "engage"})
    target = smoothed(np.array([setpoint(k) for k in range(3000)]))     # the node's de-quantised trajectory
    check_motion(np.vstack([np.full((1, 6), 1.2), legs]), node)     # from rest at the park pose
    err = np.abs(legs - target).max(axis=1)
    # a leg at rest falls behind a trajectory that already moves at v0 by v0²/(2·acc_max) while it
    # speeds up (10 mm at 0.5 m/s); no more than that, plus the 100 Hz velocity steps' lag
    v0 = amplitude_m * w
    lag_m = v0 ** 2 / (2 * LIMITS.acc_max_mps2) + 2e-3
    assert err.max() < lag_m, f"legs left the trajectory by {err.max() * 1e3:.1f} mm (> {lag_m * 1e3:.1f} mm)"
    assert node.state == "engaged"
    engaged_from = next(k for k in range(3000) if err[k:].max() < 1e-3)
    assert engaged_from < 600, f"still more than 1 mm off the trajectory at {engaged_from} ms"


def test_park_command_ramps_back_and_parks():
    node, snd = make()
    legs = run(node, snd, 4000, const(1.25), commands={0: "engage", 2000: "park"})
    assert node.state == "parked"
    assert np.allclose(legs[-1], 1.2, atol=1e-9)
    check_motion(legs, node)


def test_rejects_bit_flips_and_counts_them():
    node, snd = make()
    run(node, snd, 10, const(1.2), commands={0: "engage"})

    def flip(k, frames):
        if k == 10:
            data = bytearray(frames[0].data)
            data[3] ^= 0x10
            frames[0] = can.Message(arbitration_id=frames[0].arbitration_id, data=data, is_extended_id=False)
        return frames
    before = node.status().setpoints_received
    run(node, snd, 1, const(1.3), start=10, mutate=flip)
    s = node.status()
    assert s.frames_rejected["crc"] == 1
    assert s.setpoints_received == before            # a half alone is never used


def test_rejects_repeated_and_stale_counters_and_resynchronises():
    node, snd = make(NodeParams(counter_max_delta=2))
    c = node.codec
    node.step(0, [c.encode_command("engage", 0)])
    node.step(1, c.encode_setpoint([1.2] * 6, 3))
    node.step(2, c.encode_setpoint([1.2] * 6, 3))          # repeated
    node.step(3, c.encode_setpoint([1.2] * 6, 5))          # +2: allowed (one frame lost)
    node.step(4, c.encode_setpoint([1.2] * 6, 4))          # -1 == +15: stale
    node.step(5, c.encode_setpoint([1.2] * 6, 5))          # +1 after resync to 4
    s = node.status()
    assert s.frames_rejected["repeated"] == 2 and s.frames_rejected["sequence"] == 2
    assert s.setpoints_received == 3
    node.step(6, [c.encode_command("park", 0)])             # repeated command counter
    assert node.state == "engaged" and node.status().frames_rejected["repeated"] == 3   # park ignored


def test_rejects_wrong_length_unknown_id_format_and_value():
    node, snd = make()
    c = node.codec
    good = c.encode_setpoint([1.2] * 6, 0)[0]
    frames = [can.Message(arbitration_id=0x110, data=bytes(good.data)[:7], is_extended_id=False),
              can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False),
              can.Message(arbitration_id=0x110, data=bytes(good.data), is_extended_id=True),
              can.Message(arbitration_id=0x110, is_remote_frame=True, is_extended_id=False),
              can.Message(is_error_frame=True)]
    bad_request = bytearray(8)
    bad_request[2] = 7
    bad_request[0] = c.crc(c.command_id, bytes(bad_request))
    frames.append(can.Message(arbitration_id=c.command_id, data=bad_request, is_extended_id=False))
    frames.append(c.encode_status("parked", (), 0, 0, 0, 0, False, 0))   # own frame echoed: ignored
    node.step(0, frames)
    r = node.status().frames_rejected
    assert (r["length"], r["unknown_id"], r["format"], r["value"]) == (1, 1, 3, 1)
    assert node.status().frames_ignored == 1 and node.state == "parked"


def test_watchdog_latches_and_parks_with_bounded_motion():
    params = NodeParams(watchdog_s=0.02)
    node, snd = make(params)
    sine = lambda k: [1.2 + 0.15 * math.sin(2 * math.pi * 0.8 * k * DT)] * 6
    legs = run(node, snd, 2500, sine, commands={0: "engage"})
    assert node.state == "engaged"
    # the link goes silent at tick 2500 while the legs move at speed
    legs2 = run(node, snd, 3000, None, start=2500)
    s = node.status()
    assert s.state == "fault" and s.active_faults == ("watchdog",)
    name, t_s = s.fault_log[0]
    assert name == "watchdog" and t_s == pytest.approx((2499 + 20 + 1) * DT)
    allw = np.vstack([legs, legs2])
    check_motion(allw, node)
    assert np.allclose(legs2[-1], node.park_m, atol=1e-9)       # parked, still in fault
    # from the silence on the legs slow down at no more than brake_acc (3 m/s^2, not the 12 m/s^2
    # hard limit), and once at the park ramp's speed change speed at no more than ramp_acc
    v = np.diff(legs2, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.abs(a[1:]).max() <= params.brake_acc_mps2 + TOL_A
    slow = np.all(np.abs(v[1:]) <= params.ramp_vel_mps + TOL_V, axis=1)
    first_slow = int(np.argmax(slow))
    assert slow[first_slow:].all()
    assert np.abs(a[first_slow + 1:]).max() <= params.ramp_acc_mps2 + TOL_A
    assert np.abs(v[1500:]).max() <= params.ramp_vel_mps + TOL_V


def test_watchdog_while_engaging_without_any_setpoint():
    node, snd = make()
    run(node, snd, 40, None, commands={3: "engage"})
    assert node.state == "fault" and node.status().active_faults == ("watchdog",)


def test_estop_latches_reset_then_explicit_engage():
    node, snd = make()
    legs = run(node, snd, 2000, const(1.3), commands={0: "engage", 1500: "estop", 1600: "engage"})
    s = node.status()
    assert s.state == "fault" and s.active_faults == ("estop",) and s.commands_refused == 1
    legs2 = run(node, snd, 2000, const(1.3), commands={2000: "reset"}, start=2000)
    assert node.state == "parked" and node.status().active_faults == ()
    assert np.allclose(legs2[-1], 1.2, atol=1e-9)                 # no re-engage on its own
    legs3 = run(node, snd, 2100, const(1.3), commands={4000: "engage"}, start=4000)   # the 2 s engage ramp
    assert node.state == "engaged" and np.allclose(legs3[-1], 1.3, atol=1e-9)
    check_motion(np.vstack([legs, legs2, legs3]), node)
    assert [f for f, _ in node.status().fault_log] == ["estop"]


def test_consecutive_crc_errors_latch_the_crc_fault():
    node, snd = make(NodeParams(e2e_error_limit=5, watchdog_s=0.05))
    run(node, snd, 100, const(1.2), commands={0: "engage"})

    def corrupt(k, frames):
        return [can.Message(arbitration_id=f.arbitration_id, data=bytes([f.data[0] ^ 1]) + bytes(f.data[1:]),
                            is_extended_id=False) for f in frames]
    run(node, snd, 5, const(1.2), start=100, mutate=corrupt)
    assert node.state == "fault" and "crc" in node.status().active_faults


def test_setpoints_outside_the_stroke_are_clamped_and_optionally_latch():
    node, snd = make()
    legs = run(node, snd, 3000, const(1.5), commands={0: "engage"})
    assert np.allclose(legs[-1], node.hi) and node.status().setpoints_clamped == 3000
    node, snd = make(NodeParams(latch_limit_fault=True))
    run(node, snd, 50, const(1.5), commands={0: "engage"})
    assert node.state == "fault" and node.status().active_faults == ("limit",)


def test_random_bit_flips_on_one_percent_of_frames_are_all_detected():
    node, snd = make()
    rng = random.Random(1234)
    injected = []

    def flips(k, frames):
        out = []
        for f in frames:
            if rng.random() < 0.01:
                data = bytearray(f.data)
                bit = rng.randrange(64)
                data[bit // 8] ^= 1 << (bit % 8)
                f = can.Message(arbitration_id=f.arbitration_id, data=data, is_extended_id=False)
                injected.append(k)
            out.append(f)
        return out
    sine = lambda k: [1.2 + 0.1 * math.sin(2 * math.pi * 0.5 * k * DT)] * 6
    legs = run(node, snd, 10000, sine, commands={0: "engage"}, mutate=flips)
    s = node.status()
    print(f"bit flips detected {s.frames_rejected['crc']} / injected {len(injected)}")
    assert len(injected) > 100
    assert s.frames_rejected["crc"] == len(injected)
    assert s.state == "engaged" and s.active_faults == ()
    check_motion(legs, node)


# -- the safety core under arbitrary input ------------------------------------------------------

CODEC = LinkCodec((1.2,) * 6)
IDS = [0x100, 0x110, 0x111, 0x200, 0x210, 0x211, 0x0, 0x7FF, 0x112]

random_frame = st.builds(lambda fid, data: can.Message(arbitration_id=fid, data=data, is_extended_id=False),
                         st.sampled_from(IDS) | st.integers(0, 0x7FF), st.binary(min_size=0, max_size=8))
wild_setpoint = st.tuples(st.lists(st.floats(1.2 - 0.327, 1.2 + 0.327), min_size=6, max_size=6),
                          st.integers(0, 15)).map(lambda a: CODEC.encode_setpoint(*a))
command = st.tuples(st.sampled_from(["engage", "engage", "park", "estop", "reset", "none"]),
                    st.integers(0, 15)).map(lambda a: [CODEC.encode_command(*a)])
tick_frames = st.lists(st.one_of(random_frame.map(lambda m: [m]), wild_setpoint, command), max_size=4).map(
    lambda groups: [m for g in groups for m in g])


@pytest.mark.slow   # 60 node runs of up to 1000 ticks
@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.lists(tick_frames, min_size=50, max_size=300), st.booleans())
def test_no_input_drives_the_legs_past_their_limits(ticks, engage_first):
    node = PlatformNode(LIMITS, NodeParams(counter_max_delta=15), codec=CODEC)
    out = [list(node.p)]   # at rest at the power-up pose before tick 0: tick 0 may already engage and move
    if engage_first:       # engaged at neutral first, so the garbage also hits the engaged state
        snd = LinkSender(CODEC)
        for k in range(3):
            out.append(node.step(k, ([snd.command_frame("engage")] if k == 0 else [])
                                 + snd.setpoint_frames(k, [1.2] * 6)))
        assert node.state == "engaged"
    for k, frames in enumerate(ticks, start=len(out) - 1):
        out.append(node.step(k, frames))
        node.outbox()
    check_motion(np.array(out), node)
    s = node.status()
    json.dumps(s.to_dict())


def test_engage_on_the_first_tick_moves_from_rest_inside_the_limits():
    """A case the property found: setpoints and an engage in the node's very first tick, then
    silence. The legs start at rest at the power-up pose, so the motion of tick 0 counts."""
    msg = lambda fid, data: can.Message(arbitration_id=fid, data=data, is_extended_id=False)
    node = PlatformNode(LIMITS, NodeParams(counter_max_delta=15), codec=CODEC)
    out = [list(node.p)]
    out.append(node.step(0, [msg(0x110, [177, 0, 224, 177, 224, 177, 224, 177]),
                             msg(0x111, [212, 0, 224, 177, 224, 177, 224, 177]),
                             msg(0x100, [252, 0, 1, 0, 0, 0, 0, 0])]))
    out += [node.step(k, []) for k in range(1, 60)]
    assert np.ptp(np.array(out), axis=0).max() > 1e-4        # it did move
    check_motion(np.array(out), node)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.lists(st.floats(0.5, 2.0), min_size=6, max_size=6), st.integers(1, 30)),
                min_size=2, max_size=30))
def test_wild_valid_setpoints_while_engaged_stay_inside_limits(jumps):
    # valid CRC and counters, targets jumping anywhere (clamped), held 1..30 ticks each
    node, snd = make()
    out = [list(node.p)]   # at rest at the power-up pose before tick 0
    out.append(node.step(0, [snd.command_frame("engage")] + snd.setpoint_frames(0, [1.2] * 6)))
    assert node.state == "engaged"
    k = 1
    for legs, hold in jumps:
        legs = [min(max(x, 1.2 - 0.32), 1.2 + 0.32) for x in legs]
        for _ in range(hold):
            out.append(node.step(k, snd.setpoint_frames(k, legs)))
            k += 1
    assert node.state == "engaged"
    check_motion(np.array(out), node)


# -- status frames, parameters -----------------------------------------------------------------

def test_status_and_feedback_frames():
    node, snd = make()
    run(node, snd, 30, const(1.2), commands={0: "engage", 25: "estop"})
    node.step(30, [], legs_actual_m=[1.21] * 6)
    frames = node.outbox()
    assert [f.arbitration_id for f in frames] == [0x200, 0x210, 0x211]
    dec = [node.codec.decode(f) for f in frames]
    assert all(d.ok for d in dec)
    assert dec[0].values["State"] == "fault" and dec[0].values["Fault_Estop"] == 1
    assert dec[0].counter == 3                       # 4th status frame (ticks 0, 10, 20, 30)
    assert all(abs(x - 1.21) <= 0.5e-5 for f in frames[1:] for x in node.codec.unpack_legs(f)[1])
    with pytest.raises(ValueError, match="legs_actual_m"):
        node.step(31, [], legs_actual_m=[float("nan")] * 6)
    with pytest.raises(ValueError, match="tick"):
        node.step(30, [])



def test_node_status_summary():
    node, snd = make()
    run(node, snd, 100, None, commands={0: "engage"})
    d = node.status().to_dict()
    assert d["final_state"] == "fault"
    assert d["faults"] == [{"name": "watchdog", "t_s": pytest.approx(0.021)}]
    assert set(d["frames_rejected"]) >= {"crc", "repeated", "sequence", "length", "unknown_id"}
    json.dumps(d)


def test_params_from_toml_mapping_and_bad_values():
    p = from_dict(NodeParams, {"watchdog_s": 0.05, "counter_max_delta": 3}, key="node", file="x.toml")
    assert p.watchdog_s == 0.05 and p.counter_max_delta == 3
    with pytest.raises(ConfigError, match="watchdog_s"):
        from_dict(NodeParams, {"watchdog_sec": 0.05}, key="node", file="x.toml")
    with pytest.raises(ConfigError, match="counter_max_delta"):
        from_dict(NodeParams, {"counter_max_delta": 16}, key="node", file="x.toml")
    with pytest.raises(ConfigError, match="setpoint_period_s"):
        from_dict(NodeParams, {"setpoint_period_s": 0.0015}, key="node", file="x.toml")
    with pytest.raises(ConfigError, match="park"):
        PlatformNode(LIMITS, NodeParams(park_offset_m=-0.3))


@pytest.mark.parametrize("edit", [None, ("len_max_m = 1.41", "len_max_m = 1.38")])
def test_limits_from_the_platform_file(tmp_path, edit):
    """The node's leg limits are the platform file's [legs] table and neutral legs, for the
    shipped file and for an edited copy (no constant of the node stands in for the file)."""
    from hil.platform.kinematics import DEFAULT_PLATFORM, inverse_kinematics
    path = DEFAULT_PLATFORM
    if edit:
        path = tmp_path / "p.toml"
        path.write_text(DEFAULT_PLATFORM.read_text().replace(*edit))
    legs = load_toml(path)["legs"]
    cfg = load_platform(path)
    node = PlatformNode(cfg)
    assert (node.limits.len_min_m, node.limits.len_max_m, node.limits.vel_max_mps,
            node.limits.acc_max_mps2) == tuple(legs[k] for k in ("len_min_m", "len_max_m", "vel_max_mps",
                                                                 "acc_max_mps2"))
    assert node.limits.neutral_leg_len_m == tuple(inverse_kinematics(cfg, np.zeros(6)))
    margin = NodeParams().stroke_margin_m
    assert (node.lo, node.hi) == pytest.approx((legs["len_min_m"] + margin, legs["len_max_m"] - margin))


def test_target_position_equals_the_trajectory_position():
    """The node's position-only target (used for each new segment) is the full target's position."""
    node = PlatformNode(LIMITS, NodeParams(setpoint_period_s=0.005))
    node._seg_from[:], node._seg_to[:], node._seg_k0 = [1.1, 1.2, 1.3, 1.0, 1.25, 1.4], [1.3, 1.0, 1.2, 1.1, 1.2, 1.0], 40
    for k in range(30, 60):
        assert node._target_pos(k) == node._target(k)[0]


def test_a_lost_setpoint_is_bridged_by_extrapolation():
    """A ramp at constant leg speed with single lost frames (and a 3-frame gap): the legs move
    exactly as without the loss (the node continues the last segment for up to extrapolate_s);
    a gap longer than that brakes the legs at brake_acc, then the next setpoints are followed."""
    ramp = lambda k: [1.2 + 0.2 * (k - 200) * DT if k >= 200 else 1.2] * 6     # 0.2 m/s from tick 200
    node, snd = make()
    ref = run(node, snd, 800, lambda k: 1.2 if k < 0 else [1.2] * 6 if k < 200 else ramp(k),
              commands={0: "engage"})
    assert node.state == "engaged"
    lost = {400, 450, 451, 452}                           # one lost, then three in a row
    node, snd = make()
    got = run(node, snd, 800, lambda k: None if k in lost else ([1.2] * 6 if k < 200 else ramp(k)),
              commands={0: "engage"})
    np.testing.assert_allclose(got, ref, atol=1e-12)
    # four in a row (> 3 ms): the legs brake gently, then catch up; always within the limits
    lost = set(range(500, 504))
    node, snd = make()
    got = run(node, snd, 800, lambda k: None if k in lost else ([1.2] * 6 if k < 200 else ramp(k)),
              commands={0: "engage"})
    check_motion(got, node)
    v = np.diff(got, axis=0) / DT
    a = np.diff(v, axis=0) / DT
    assert np.abs(a[500:502]).max() <= NodeParams().brake_acc_mps2 + TOL_A     # the stale tick brakes
    # (on the ramp, SMOOTH_TICKS - 1 ticks behind it: the de-quantising FIR's delay)
    assert node.state == "engaged" and abs(got[-1][0] - ramp(799 - (SMOOTH_TICKS - 1))[0]) < 1e-9


def test_target_position_is_the_position_of_the_target_trajectory():
    node, snd = make(NodeParams(setpoint_period_s=0.004, watchdog_s=0.02, extrapolate_s=0.006))
    node._seg_from[:], node._seg_to[:], node._seg_k0 = [1.1] * 6, [1.3] * 6, 100
    for k in range(95, 120):
        assert node._target_pos(k) == node._target(k)[0]
