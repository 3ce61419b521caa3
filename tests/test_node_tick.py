"""hil.node's per-tick machinery: the one numba call per tick (target + limiter), its warm-up at
construction, and the PlatformStatus frame re-stamped with a new counter while unchanged."""

from __future__ import annotations

import dataclasses

import random
import subprocess
import sys

import numpy as np
import pytest

from hil.can import DBC_PATH, FAULTS, STATES, LinkCodec, LinkEncodeError, LinkSender
from hil.errors import ConfigError
from hil.platform.kinematics import load_platform
from hil.node import LegLimits, NodeParams, PlatformNode, limit_legs
from hil.platform import limits as lim

#: The platform file's [legs] limits, with round neutral legs (1.2 m) for readable expectations.
LIMITS = dataclasses.replace(LegLimits.from_platform(load_platform()), neutral_leg_len_m=(1.2,) * 6)
DT = 1e-3


def make(params: NodeParams | None = None):
    node = PlatformNode(LIMITS, params or NodeParams())
    return node, LinkSender(node.codec)


def run(node, snd, n, setpoint=None, commands=None, start=0):
    """Step ``n`` ticks with the setpoint legs ``setpoint(k)`` and ``commands`` {tick: request}."""
    commands = commands or {}
    for k in range(start, start + n):
        frames = [snd.command_frame(commands[k])] if k in commands else []
        if setpoint is not None:
            frames += snd.setpoint_frames(k, setpoint(k))
        node.step(k, frames)
        node.outbox()


def const(x):
    return lambda k: [x] * 6


@pytest.mark.parametrize("kind", [lim.TARGET_SEGMENT, lim.TARGET_HOLD, lim.TARGET_PARK])
def test_track_segment_is_segment_target_then_the_limiter(kind):
    """The fused tick equals its parts: the target of its kind (the setpoint trajectory through the
    de-quantising FIR), the velocity history as the node defines it, the per-leg park ramp, then
    limit_legs; and its caught-up test."""
    rnd = np.random.default_rng(kind)
    lo, hi, vmax, amax, rv, ra, brake = 0.995, 1.405, 0.6, 12.0, 0.1, 0.5, 3.0
    for _ in range(300):
        state = lim.tracker_state(rnd.uniform(lo, hi, 6))
        for row in (lim.ROW_P, lim.ROW_SEG_FROM, lim.ROW_SEG_TO):
            state[row] = rnd.uniform(lo, hi, 6)
        state[lim.ROW_V] = rnd.uniform(-vmax, vmax, 6) * rnd.choice([0.01, 1.0])
        state[lim.ROW_TVEL_PREV] = rnd.uniform(-vmax, vmax, 6)
        k, seg_k0, n, extrap = int(rnd.integers(0, 30)), int(rnd.integers(0, 20)), int(rnd.integers(1, 6)), \
            int(rnd.integers(0, 4))
        same = bool(rnd.integers(0, 2))
        # the de-quantising FIR's history: valid (random past samples) or void (first call)
        valid = bool(rnd.integers(0, 2))
        hist = state[lim.ROW_HIST:lim.ROW_HIST + 2 * lim.SMOOTH_TICKS]
        hist[:] = rnd.uniform(lo, hi, hist.shape)
        state[lim.ROW_HIST_N] = 2 * lim.SMOOTH_TICKS if valid else 0
        before = state.copy()
        tgt, tvel = np.empty(6), np.zeros(6)
        if kind == lim.TARGET_SEGMENT:
            lim.segment_target(k, seg_k0, n, extrap, DT, before[lim.ROW_SEG_FROM], before[lim.ROW_SEG_TO], tgt, tvel)
            # the FIR over this sample and the history (or this sample alone, at rest)
            samples = np.vstack([tgt, before[lim.ROW_HIST:lim.ROW_HIST + 2 * lim.SMOOTH_TICKS - 1]]) if valid \
                else np.repeat(tgt[None], 2 * lim.SMOOTH_TICKS, axis=0)
            m = lim.SMOOTH_TICKS
            w = np.array([m - abs(j - (m - 1)) for j in range(2 * m - 1)]) / m ** 2
            tgt, tvel = w @ samples[:-1], (w @ samples[:-1] - w @ samples[1:]) / DT
        else:
            tgt[:] = before[lim.ROW_P] if kind == lim.TARGET_HOLD else before[lim.ROW_PARK]
        ramp = [brake if kind == lim.TARGET_PARK and abs(x) > rv + 1e-9 else ra for x in before[lim.ROW_V]]
        tol_p, tol_v = float(rnd.choice([1e-7, 1e-2, 1.0])), float(rnd.choice([1e-6, 0.1, 10.0]))
        caught_up = lim.track_segment(state, kind, same, k, seg_k0, n, extrap, DT, lo, hi, vmax, amax, rv, ra,
                                      brake, tol_p, tol_v)
        np.testing.assert_allclose(state[lim.ROW_TGT], tgt, rtol=0, atol=1e-15)
        np.testing.assert_allclose(state[lim.ROW_TVEL_PREV], tvel, rtol=0, atol=1e-11)
        # the limiter on exactly the target the tick computed
        tgt, tvel = state[lim.ROW_TGT].copy(), state[lim.ROW_TVEL_PREV].copy()
        tvp = before[lim.ROW_TVEL_PREV] if same and kind != lim.TARGET_PARK else tvel
        p_new, v_new = limit_legs(before[lim.ROW_P], before[lim.ROW_V], tgt, tvel, tvp, lo, hi, vmax, amax, rv,
                                  ramp, DT)
        assert state[lim.ROW_P].tolist() == p_new and state[lim.ROW_V].tolist() == v_new
        assert caught_up == (all(abs(x - t) <= tol_p for x, t in zip(p_new, tgt))
                             and all(abs(x - t) <= tol_v for x, t in zip(v_new, tvel)))


def test_start_segment_starts_where_the_trajectory_is_and_clamps():
    state = lim.tracker_state([1.2] * 6)
    state[lim.ROW_SEG_FROM], state[lim.ROW_SEG_TO] = [1.1, 1.2, 1.3, 1.0, 1.25, 1.4], [1.3, 1.0, 1.2, 1.1, 1.2, 1.0]
    pos, vel = np.empty(6), np.empty(6)
    lim.segment_target(11, 8, 5, 3, DT, state[lim.ROW_SEG_FROM].copy(), state[lim.ROW_SEG_TO].copy(), pos, vel)
    assert not lim.start_segment(state, 12, 8, 5, 3, DT, (1.0, 1.1, 1.2, 1.3, 1.4, 1.0), 0.995, 1.405)
    assert state[lim.ROW_SEG_FROM].tolist() == pos.tolist()
    assert lim.start_segment(state, 13, 12, 5, 3, DT, (0.5, 1.1, 1.2, 1.3, 1.5, 1.0), 0.995, 1.405)
    assert state[lim.ROW_SEG_TO].tolist() == [0.995, 1.1, 1.2, 1.3, 1.405, 1.0]


def test_status_frames_are_the_codecs_encoding_of_every_value_and_counter():
    """Re-stamping an unchanged status with a new counter gives exactly the codec's frame, and a
    changed value goes through the codec's strict encoder (an invalid one is refused)."""
    node, snd = make()
    codec = node.codec
    rnd = random.Random(5)
    values = ("parked", frozenset(), 0, 0, 0, 0, False)
    for i in range(400):
        if rnd.random() < 0.2:
            values = (rnd.choice(STATES), frozenset(rnd.sample(FAULTS, rnd.randint(0, 2))), rnd.randint(0, 300),
                      rnd.randint(0, 300), rnd.randint(0, 3), rnd.randint(0, 300), rnd.random() < 0.5)
        counter = i & 0x0F
        got = node._status_frame(values, counter)
        want = codec.encode_status(*values, counter)
        assert (got.arbitration_id, bytes(got.data), got.dlc) == (want.arbitration_id, bytes(want.data), want.dlc)
    with pytest.raises(LinkEncodeError):
        node._status_frame(("bogus",) + values[1:], 0)
    # a run's status frames: the decoded counters count up, the values follow the node
    run(node, snd, 60, const(1.2), commands={0: "engage", 45: "estop"})
    node.step(60, [])
    frames = [f for f in node.outbox() if f.arbitration_id == codec.status_id]
    assert codec.decode(frames[-1]).ok and codec.decode(frames[-1]).values["State"] == "fault"


def test_a_dbc_without_the_status_counter_in_byte_1_is_refused(tmp_path):
    text = DBC_PATH.read_text()
    swapped = text.replace(' SG_ Counter : 8|4@1+ (1,0) [0|15] "1" MASTER\n SG_ State : 12|4@1+',
                           ' SG_ Counter : 12|4@1+ (1,0) [0|15] "1" MASTER\n SG_ State : 8|4@1+')
    assert swapped != text
    dbc = tmp_path / "swapped.dbc"
    dbc.write_text(swapped)
    with pytest.raises(ConfigError, match="alive counter"):
        PlatformNode(LIMITS, codec=LinkCodec((1.2,) * 6, dbc))


@pytest.mark.slow   # a fresh Python process
def test_the_numba_code_is_ready_before_the_first_tick():
    """Construction compiles (or loads) every numba call of a tick: the ticks add no signature.
    In a fresh process, so that no earlier test has compiled them."""
    code = """if True:
        from hil.can import LinkSender
        from hil.node import LegLimits, NodeParams, PlatformNode
        from hil.platform.kinematics import load_platform
        from hil.platform.limits import limit_step, start_segment, track_segment
        node = PlatformNode(LegLimits.from_platform(load_platform()), NodeParams(latch_limit_fault=True))
        snd = LinkSender(node.codec)
        sigs = lambda: [list(f.signatures) for f in (start_segment, track_segment, limit_step)]
        before = sigs()
        assert all(before), before
        commands = {0: "engage", 100: "park", 120: "engage", 200: "reset"}
        for k in range(3200):
            frames = [snd.command_frame(commands[k])] if k in commands else []
            if k < 200:
                frames += snd.setpoint_frames(k, [1.2 + 1e-4 * k] * 6 if k < 150 else [1.5] * 6)
            node.advance(k, frames)
            assert k != 199 or (node.state, node.active_faults) == ("fault", {"limit"})
        assert node.state == "parked", node.state
        assert sigs() == before, (sigs(), before)
    """
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr