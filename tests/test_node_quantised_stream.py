"""The platform node on the link's quantised 1 kHz stream: what it commands is something a stiff
drive can follow inside the DOF limits (docs/faults.md, Findings: the node's tracker rang on the
quantised stream, and a stiff platform followed it).

The link carries the legs in quanta of ``q`` = 10 µm, so a smooth trajectory arrives as steps of
one quantum more or less from tick to tick: its velocity jumps by ±q/dt = 10 mm/s and its
acceleration by ±q/dt² = 10 m/s² at the tick rate. Followed as it is, that is a tick-rate
oscillation of the commanded acceleration of the order of the legs' whole limit (12 m/s²), which
a drive with a first-order 15 Hz reference filter passes at 9 %; and each time the DOF guard took
over and handed back, the leg tracker returned at the hard limit, a bang-bang of a few ticks.
"""

from __future__ import annotations

import numpy as np
import pytest

from hil.can import LinkSender
from hil.node import LegLimits, NodeParams, PlatformNode
from hil.platform.kinematics import forward_kinematics, inverse_kinematics, load_platform
from hil.platform.limits import GUARD_RAMP_SHARE, SMOOTH_TICKS

PLATFORM = load_platform()
DT = 1e-3
QUANTUM_M = 1e-5            # the link's leg resolution (hil/data/hil.dbc)
#: The most the quantisation can move the node's target acceleration from one tick to the next:
#: each sample is off the trajectory by at most q/2, and the de-quantising FIR's third difference
#: has taps summing to 8/M² in magnitude (hil.platform.limits.SMOOTH_TICKS), m/s² per tick.
QUANTISATION_JERK_MPS2 = 4 * QUANTUM_M / (SMOOTH_TICKS * DT) ** 2


def commanded(node: PlatformNode, legs_sp: np.ndarray) -> np.ndarray:
    """Engage at tick 0 and send ``legs_sp`` (n, 6) one setpoint a tick; the commanded legs."""
    snd = LinkSender(node.codec)
    out = []
    for k, legs in enumerate(legs_sp):
        frames = snd.setpoint_frames(k, list(legs))
        out.append(node.step(k, ([snd.command_frame("engage")] if k == 0 else []) + frames))
        node.outbox()
    return np.array(out)


def poses_of(legs: np.ndarray) -> np.ndarray:
    out, p = [], np.zeros(6)
    for x in legs:
        p = forward_kinematics(PLATFORM, x, p)
        out.append(p)
    return np.array(out)


def test_a_quantised_smooth_stream_is_followed_without_tick_rate_jerk():
    """Six legs on sines (up to 0.19 m/s, 5.9 m/s², inside the leg limits) sent over the link:
    the commanded legs' acceleration changes from one tick to the next by no more than the
    quantisation can move the de-quantised target (QUANTISATION_JERK_MPS2, 1.6 m/s²) plus the
    trajectory's own jerk over a tick; the unfiltered stream changes it by up to 2q/dt² = 20 m/s².
    And the legs stay on the trajectory, SMOOTH_TICKS - 1 ticks behind it (the FIR's delay)."""
    node = PlatformNode(LegLimits.from_platform(PLATFORM), NodeParams())
    k = np.arange(1500)
    w = 2 * np.pi * np.array([1.5, 2.0, 1.1, 2.5, 0.7, 1.8])
    amp = np.array([0.02, 0.015, 0.03, 0.01, 0.04, 0.012])
    neutral = np.asarray(PLATFORM.neutral_leg_len_m)
    traj = neutral + amp * (1.0 - np.cos(w * k[:, None] * DT))       # from rest at neutral
    legs = commanded(node, traj)
    acc = np.diff(legs, 2, axis=0) / DT ** 2
    own_jerk = np.max(amp * w ** 3) * DT
    assert np.abs(np.diff(acc, axis=0)).max() <= QUANTISATION_JERK_MPS2 + own_jerk + 1e-6
    lag = SMOOTH_TICKS - 1
    # on the trajectory: within the quantum, plus the FIR's second-order smoothing of the sines
    # (its variance (M² - 1)/6 ticks² times half their acceleration)
    smoothing = (SMOOTH_TICKS ** 2 - 1) / 6 * DT ** 2 * np.max(amp * w ** 2) / 2
    assert np.abs(legs[lag:] - traj[:-lag]).max() <= QUANTUM_M / 2 + smoothing + 1e-9
    assert node.state == "engaged"


@pytest.mark.parametrize("over, f_hz", [(1.3, 4.0), (2.0, 6.0)])
def test_a_stream_beyond_the_roll_limit_is_held_at_it_without_bang_bang(over, f_hz):
    """A pure roll cue whose acceleration is ``over`` times the roll limit, quantised by the link:
    the DOF guard holds the roll at its limit and hands back between, and what it commands stays
    something a stiff drive follows inside the envelope, tick by tick (the 1 kHz second
    difference, not only the bench's 10 ms samples):

    - every DOF's acceleration inside its limit on every tick (before: up to 3.2 times it);
    - the DOFs the cue does not move stay still up to the quantisation (< 25 % of their limits;
      before: surge, sway and yaw bang-banged between their limits);
    - the legs' acceleration changes by more than the quantisation's QUANTISATION_JERK_MPS2 only
      where the guard's reference switches between braking at the limit and its correction (at
      most three ticks per half period of the cue, each below (1 + GUARD_RAMP_SHARE) times the
      roll limit on a leg's lever of at most 0.45 m); before, it changed by up to 24 m/s² (the
      legs' limit, both ways) on most ticks."""
    n, dof = 1000, 3
    w = 2 * np.pi * f_hz
    amp = over * PLATFORM.acc_max[dof] / w ** 2
    assert amp * w < PLATFORM.vel_max[dof]               # only the acceleration exceeds its limit
    cue = np.zeros((n, 6))
    cue[:, dof] = amp * (1.0 - np.cos(w * np.arange(n) * DT))
    node = PlatformNode(PLATFORM, NodeParams())
    legs = commanded(node, inverse_kinematics(PLATFORM, cue))
    assert node.dof_guarded > n // 2 and node.dof_leg_clipped == 0
    acc = np.diff(poses_of(legs), 2, axis=0) / DT ** 2
    use = np.max(np.maximum(acc / PLATFORM.acc_max, acc / PLATFORM.acc_min), axis=0)
    assert np.all(use <= 1.0), use
    assert np.all(np.delete(use, dof) < 0.25), use
    jerk = np.abs(np.diff(np.diff(legs, 2, axis=0) / DT ** 2, axis=0)).max(axis=1)
    switch_mps2 = (1 + GUARD_RAMP_SHARE) * PLATFORM.acc_max[dof] * 0.45
    assert jerk.max() <= switch_mps2, jerk.max()
    assert np.sum(jerk > QUANTISATION_JERK_MPS2) <= 3 * 2 * f_hz * n * DT
