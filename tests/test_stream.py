"""The setpoint stream between the cueing's targets (``BenchState.sample``, docs/models.md §5a)."""

from __future__ import annotations

import dataclasses

import numpy as np
from dequantised import smoothed

from hil.bench.state import BenchState
from hil.can import LinkSender
from hil.platform.kinematics import load_platform
from hil.node import LegLimits, NodeParams, PlatformNode

T_TICKS = 10                      # ticks per cueing period
DT = 1e-3
#: The platform file's [legs] limits, with round neutral legs (1.2 m) for readable expectations.
LIMITS = dataclasses.replace(LegLimits.from_platform(load_platform()), neutral_leg_len_m=(1.2,) * 6)


def stream(targets: np.ndarray) -> np.ndarray:
    """The 1 kHz leg stream the link sends for 100 Hz leg ``targets`` (n, 6), from rest at the first."""
    state = BenchState()
    state.neutral_legs(targets[0])
    out = []
    for i, legs in enumerate(targets):
        state.target(i * T_TICKS, [0.0] * 6, legs)
        for j in range(T_TICKS):
            state.sample((j + 1) / T_TICKS)
            out.append(state.legs_sp)
    return np.array(out)


def test_the_stream_is_the_quadratic_b_spline_of_the_targets():
    """Its velocity never steps and is the targets' mean velocities joined linearly; its acceleration
    is their second difference, constant over a period; it never leaves the targets' hull and ends
    each period halfway between the last two targets."""
    rng = np.random.default_rng(3)
    targets = 1.2 + np.cumsum(rng.normal(0.0, 2e-3, (40, 6)), axis=0)
    s = np.vstack([targets[:1], stream(targets)])                  # tick -1: at rest on the first
    T = T_TICKS * DT
    ends = s[T_TICKS::T_TICKS]
    np.testing.assert_allclose(ends[1:], 0.5 * (targets[:-1] + targets[1:]), atol=1e-14)
    v = np.diff(s, axis=0) / DT                                    # per tick
    a = np.diff(v, axis=0) / DT
    d2 = np.diff(np.vstack([targets[:1], targets]), 2, axis=0) / T ** 2   # d2[i - 1]: period i's
    for i in range(1, len(targets)):
        seg = a[i * T_TICKS:(i + 1) * T_TICKS - 1]                 # three samples inside period i
        np.testing.assert_allclose(seg, np.broadcast_to(d2[i - 1], seg.shape), atol=1e-6)
    # at the period boundaries the acceleration changes, the velocity does not step
    assert np.abs(np.diff(v, axis=0)).max() <= np.abs(d2).max() * DT + 1e-9
    mean_v = np.abs(np.diff(targets, axis=0)).max() / T
    assert np.abs(v).max() <= mean_v + 1e-9
    assert s.min() >= targets.min() - 1e-15 and s.max() <= targets.max() + 1e-15


def test_the_node_follows_the_stream_where_it_cut_the_corners_of_linear_interpolation():
    """A leg swinging at 10 m/s² and 0.53 m/s, inside the node's 12 m/s² and 0.6 m/s box: the node passes the spline stream
    on to the servo as its de-quantised target (tests/dequantised.py), while a linearly
    interpolated one, whose velocity steps by 0.1 m/s at every period boundary, is more than the
    box allows and left the path."""
    w = 2 * np.pi * 3.0
    amp = 10.0 / w ** 2                                           # 2.8 cm: 0.53 m/s at the most
    share = np.array([1.0, -1.0, 0.5, -0.5, 0.8, -0.3])
    targets = np.array([1.2 + amp * share * (1 - np.cos(w * max(i - 50, 0) * 0.01)) for i in range(200)])
    linear = np.array([targets[i] + (targets[i + 1] - targets[i]) * (j + 1) / T_TICKS
                       for i in range(len(targets) - 1) for j in range(T_TICKS)])

    def follow(setpoints: np.ndarray) -> float:
        node = PlatformNode(LIMITS, NodeParams())
        snd = LinkSender(node.codec)
        err = 0.0
        # the node's target: the stream through its de-quantising FIR (4 ticks behind it)
        for k, (legs, target) in enumerate(zip(setpoints, smoothed(setpoints))):
            frames = ([snd.command_frame("engage")] if k == 0 else []) + snd.setpoint_frames(k, list(legs))
            out = node.step(k, frames)
            node.outbox()
            if k > 500:                                            # engaged, at rest, from 0.5 s on
                err = max(err, float(np.abs(np.asarray(out) - target).max()))
        assert node.state == "engaged"
        return err

    # 3.6 µm: within half the link's 10 µm resolution of the node's de-quantised target, against
    # 60 µm (the node's FIR spreads each 0.1 m/s step over 9 ticks: still 20 m/s², more than the box)
    assert follow(stream(targets)) < 5e-6
    assert follow(linear) > 4e-5
