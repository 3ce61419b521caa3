"""Forged and garbage frames on the link: exact counts, a clock they cannot move, limits they cannot break.

* The PlatformStatus frame carries the node's counters mod 256; the bench's totals
  (:class:`hil.can.codec.CounterTotals`, read by :class:`hil.bench.blocks.RemotePlatformBlock`)
  must equal the node's own counts past any number of wraps.
* A lock-stepped node process (``hil platform-node``) advances only on the valid setpoint pairs
  its node accepts: garbage on the setpoint ids leaves its ticks and its legs exactly as without it.
* Random frames on every id and CRC-valid forgeries between the bench's frames: the node stays
  inside its stroke, speed and acceleration limits, and its rejections per reason are those of the
  independent model receiver (tests/fault_model.py) on the frames that reached it.
"""

from __future__ import annotations

import math

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil.bench.blocks import RemotePlatformBlock
from hil.bench.faults import FaultInjector, FaultsParams, LinkFaults
from hil.bench.state import BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.can import CanLink, LinkCodec, LinkSender
from hil.can.codec import CounterTotals
from hil.node import NodeParams, PlatformNode
from hil.platform.estimation import LegFeedbackPlatform
from hil.platform.kinematics import load_platform

from fault_model import expected_rejections
from hostile import examples

DT = 0.001
PLATFORM = load_platform()
CODEC = LinkCodec(PLATFORM.neutral_leg_len_m)
NEUTRAL = np.asarray(PLATFORM.neutral_leg_len_m, float)
SP_IDS = CODEC.setpoint_ids


def legs_at(k: int, amplitude_m: float = 0.05, freq_hz: float = 0.5) -> list[float]:
    return [NEUTRAL[i] + amplitude_m * math.sin(2 * math.pi * freq_hz * k * DT + i) for i in range(6)]


def bench_stream(n_ticks: int, amplitude_m: float = 0.05, freq_hz: float = 0.5):
    """Per tick, the bench's frames: engage at tick 0, a setpoint pair every tick."""
    snd = LinkSender(CODEC)
    return [([snd.command_frame("engage")] if k == 0 else [])
            + snd.setpoint_frames(k, legs_at(k, amplitude_m, freq_hz)) for k in range(n_ticks)]


def garbage(fid: int, rng: np.random.Generator) -> can.Message:
    """An 8-byte frame on ``fid`` with random bytes and a wrong E2E CRC."""
    data = bytearray(rng.integers(0, 256, 8, dtype=np.uint8).tobytes())
    data[0] = CODEC.crc(fid, data) ^ (1 + int(rng.integers(0, 255)))
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)


def forger(n_ticks: int, **kw) -> FaultInjector:
    return FaultInjector(FaultsParams(link=LinkFaults(**kw)), DT, codec=CODEC)


# -- defect 7: the status frame's 8-bit counters ---------------------------------------------

@settings(max_examples=examples(50, 500), deadline=None, derandomize=True)
@given(st.lists(st.tuples(st.integers(0, 255), st.integers(0, 255), st.booleans()), min_size=1, max_size=60))
def test_counter_totals_follow_the_senders_counts_across_wraps_and_lost_frames(steps):
    """Each step: events of two counters (< 256 per received interval), the frame lost or not."""
    totals = CounterTotals({"a": 8, "b": 8})
    true = {"a": 0, "b": 0}
    pending = {"a": 0, "b": 0}
    for da, db, lost in steps:
        for name, d in (("a", da), ("b", db)):
            # the bound: fewer than 256 events between two frames the receiver gets
            d = min(d, 255 - pending[name])
            true[name] += d
            pending[name] += d
        if not lost:
            totals.update({n: v & 0xFF for n, v in true.items()})
            pending = {"a": 0, "b": 0}
            assert totals.totals == true


def test_status_totals_use_the_dbc_widths():
    totals = CODEC.status_totals()
    assert set(totals.totals) == {"RejectedCrc", "RejectedCounter", "RejectedOther", "ClampedSetpoints"}
    for v in (200, 10, 250, 4):                 # 200, +66, +240, +10
        totals.update(dict.fromkeys(totals.totals, v))
    assert set(totals.totals.values()) == {516}


def test_the_remote_platform_reports_the_nodes_totals_past_255_rejections():
    """The 3127-against-55 case: a node that rejects thousands of frames and clamps hundreds of
    setpoints in a run reports them 8-bit wide; the bench's remote-platform block, which reads
    only its status frames, ends with the node's exact totals."""
    n = 3001                                # the last tick sends a status frame (every 10 ms)
    node = PlatformNode(PLATFORM, NodeParams(), CODEC)
    rng = np.random.default_rng(7)
    channel = f"hil-forged-{id(node):x}"
    node_link, bench_link = CanLink("virtual", channel), CanLink("virtual", channel)
    state = BenchState()
    state.neutral_legs(PLATFORM.neutral_leg_len_m)
    block = RemotePlatformBlock(state, bench_link, CODEC, LegFeedbackPlatform(PLATFORM, 0.01), PLATFORM,
                                SafetySupervisor(state), 1, False, 1.0)
    try:
        for k, frames in enumerate(bench_stream(n, 0.25, 0.25)):   # out of stroke part of the time
            if k:
                # garbage between the bench's frames: on the second setpoint id, an unknown id, a short frame
                frames = frames + [garbage(SP_IDS[1], rng), can.Message(arbitration_id=0x123, data=b"\0" * 8,
                                                                           is_extended_id=False)]
                if k % 3 == 0:
                    frames.insert(1, can.Message(arbitration_id=SP_IDS[0], data=b"\1\2", is_extended_id=False))
            node.step(k, frames)
            node_link.send_all(node.outbox(), k * DT)
            block.do_step(k, k * DT, DT)
    finally:
        node_link.close()
        bench_link.close()
    r = node.status().frames_rejected
    assert r["crc"] > 255 and r["unknown_id"] + r["length"] > 255 and node.clamped > 255
    assert block.status["frames_rejected"] == {"crc": r["crc"], "counter": r["repeated"] + r["sequence"],
                                               "other": r["length"] + r["unknown_id"] + r["format"] + r["value"]}
    assert block.status["setpoints_clamped"] == node.clamped
    # (setpoints out of the DOF envelope keep a node engaging: its DOF guard holds the legs off them)
    assert block.status["final_state"] == node.state and node.state in ("engaging", "engaged")


# -- defect 8: the lock-step clock -----------------------------------------------------------

def lockstep(cfg, frames_per_period):
    """Serve a lock-stepped NodeProcess (``hil platform-node``'s loop, in a thread) on a virtual
    bus as the lock-stepped bench does: send a period's frames, wait for the node's answer (the
    LegFeedback pair). Per period: the node's tick and its platform's legs after the answer; and
    the feedback frames' bytes."""
    import threading

    from hil.cli.node import NodeProcess

    channel = f"hil-lockstep-{id(frames_per_period):x}"
    proc = NodeProcess(cfg, "virtual", channel)
    bench = CanLink("virtual", channel)
    stop = {"flag": False}
    server = threading.Thread(target=proc.serve, args=(30.0, stop), daemon=True)
    server.start()
    ticks, legs, feedback = [], [], []
    try:
        for k, frames in enumerate(frames_per_period):
            bench.send_all(frames, k * DT)
            answer = bench.recv_until(CODEC.feedback_ids[1], 10.0, k * DT)
            feedback.append([bytes(m.data) for m in answer if m.arbitration_id in CODEC.feedback_ids])
            ticks.append(proc.tick)
            legs.append(proc.legs_actual.copy())
        stop["flag"] = True                    # seen within serve's 0.2 s receive timeout
        server.join(10.0)
        assert not server.is_alive()
        return ticks, np.array(legs), feedback, proc.node.status()
    finally:
        bench.close()
        proc.close()


def test_garbage_on_the_setpoint_ids_never_steps_the_lockstepped_node_process(platform_fmu):
    """Bad-CRC frames on the second (and first) setpoint id, duplicates and a stale pair between
    the bench's frames: the node process's ticks are the bench's, and its platform's legs are bit
    for bit those of the run without them."""
    from hil.config.bench import load_bench_config

    cfg = load_bench_config(None, [])
    n = 400
    clean = bench_stream(n)
    rng = np.random.default_rng(3)
    dirty = []
    for k, frames in enumerate(clean):
        frames = list(frames)
        if k % 2:
            frames.insert(len(frames) - 1, garbage(SP_IDS[1], rng))      # between the two halves
            frames.append(garbage(SP_IDS[1], rng))
        if k % 5 == 0:
            frames.insert(0, garbage(SP_IDS[0], rng))
        if k % 7 == 3:
            frames.append(frames[-1])                                     # a duplicate: repeated
        if k % 50 == 10:
            frames = clean[k - 2][-2:] + frames                           # a stale pair: sequence
        dirty.append(frames)
    t_clean, legs_clean, fb_clean, s_clean = lockstep(cfg, clean)
    t_dirty, legs_dirty, fb_dirty, s_dirty = lockstep(cfg, dirty)
    assert t_clean == t_dirty == list(range(1, n + 1))            # one period per bench period
    assert np.array_equal(legs_clean, legs_dirty)
    assert fb_clean == fb_dirty and all(len(f) == 2 for f in fb_dirty)   # one answer per period
    assert np.ptp(legs_clean) > 1e-2                                      # the platform moved
    assert s_dirty.setpoints_received == s_clean.setpoints_received == n
    expected = expected_rejections([m for f in dirty for m in f], CODEC)
    assert s_dirty.frames_rejected == expected and expected["crc"] > 255
    assert s_dirty.state == s_clean.state and s_dirty.active_faults == ()


# -- the forged-frames property ----------------------------------------------------------------

LIMITS_V, LIMITS_A = PLATFORM.vel_max_mps, PLATFORM.acc_max_mps2
_STD_IDS = (*SP_IDS, CODEC.command_id, CODEC.status_id, *CODEC.feedback_ids)


@st.composite
def forged_frame(draw, last_counter):
    """One forged frame: garbage on any id (any length, maybe an error/remote/extended/FD frame) or
    an E2E-valid frame on a setpoint or the command id with a plausible or wild counter and any
    payload (for a command: any request value)."""
    fid = draw(st.sampled_from(_STD_IDS) | st.integers(0, 0x7FF))
    if draw(st.booleans()):
        kind = draw(st.sampled_from(["data", "data", "data", "error", "remote", "extended", "fd"]))
        data = draw(st.binary(min_size=0, max_size=8))
        return can.Message(arbitration_id=fid if kind != "extended" else fid | 0x10000, data=data,
                           is_extended_id=kind == "extended", is_error_frame=kind == "error",
                           is_remote_frame=kind == "remote", is_fd=kind == "fd")
    fid = draw(st.sampled_from((*SP_IDS, CODEC.command_id)))
    data = bytearray(draw(st.binary(min_size=8, max_size=8)))
    if draw(st.booleans()):                   # plausible: the bench's last counter + 0..3
        counter = (last_counter.get(fid, 0) + draw(st.integers(0, 3))) & 0x0F
    else:
        counter = draw(st.integers(0, 15))
    data[1] = (data[1] & 0xF0) | counter
    data[0] = CODEC.crc(fid, data)
    return can.Message(arbitration_id=fid, data=bytes(data), is_extended_id=False)


@settings(max_examples=examples(10, 150), deadline=None, derandomize=True)
@given(st.data(), st.integers(60, 160))
def test_forged_frames_between_the_benchs_frames_break_no_limit_and_are_counted_exactly(data, n_ticks):
    node = PlatformNode(PLATFORM, NodeParams(), CODEC)
    last_counter: dict[int, int] = {}
    legs, sent = [], []
    for k, frames in enumerate(bench_stream(n_ticks)):
        out = list(frames)
        for m in frames:
            last_counter[m.arbitration_id] = m.data[1] & 0x0F
        if k > 0:                             # the engage command at tick 0 gets through clean
            for pos, m in data.draw(st.lists(st.tuples(st.integers(0, len(out)), forged_frame(last_counter)),
                                             max_size=3)):
                out.insert(pos, m)            # before, between or after the bench's frames
        sent += out
        legs.append(node.step(k, out))
        node.outbox()
    legs = np.array(legs)
    assert np.all(legs >= PLATFORM.len_min_m) and np.all(legs <= PLATFORM.len_max_m)
    assert np.all(legs >= node.lo - 1e-12) and np.all(legs <= node.hi + 1e-12)
    v = np.diff(legs, axis=0) / DT
    assert np.abs(v).max() <= LIMITS_V + 1e-9
    a = np.diff(v, axis=0) / DT
    assert np.abs(a).max() <= LIMITS_A + 1e-6
    assert node.status().frames_rejected == expected_rejections(sent, CODEC)


def test_the_injectors_forger_is_reproducible_and_its_garbage_is_all_rejected():
    n = 2000
    inj, again = forger(n, forge_probability=0.5), forger(n, forge_probability=0.5)
    node = PlatformNode(PLATFORM, NodeParams(), CODEC)
    sent = []
    for k, frames in enumerate(bench_stream(n)):
        inj.before_tick(k)
        again.before_tick(k)
        out = inj.tx_frames(k, frames)
        assert [(m.arbitration_id, bytes(m.data)) for m in out] == \
            [(m.arbitration_id, bytes(m.data)) for m in again.tx_frames(k, frames)]
        assert [m for m in out if m in frames] == frames              # the bench's frames, in order
        sent += out
        node.step(k, out)
        node.outbox()
    forged = inj.counts()["forge"]
    assert 900 < forged < 1100 and len(sent) == forged + 2 * n + 1
    rej = node.status().frames_rejected
    assert rej == expected_rejections(sent, CODEC)
    # garbage: every forged frame is rejected (or ignored, on the node's own status/feedback ids)
    assert sum(rej.values()) + node.status().frames_ignored == forged
    assert rej["crc"] > 0 and rej["length"] > 255 and node.state == "engaged" and node.setpoints == n


def test_crc_valid_forgeries_from_the_injector_are_guarded_by_the_node():
    n = 2000
    inj = forger(n, forge_probability=0.3, forge_ids=(SP_IDS[0], SP_IDS[1]), forge_crc="valid")
    node = PlatformNode(PLATFORM, NodeParams(), CODEC)
    sent, legs = [], []
    for k, frames in enumerate(bench_stream(n)):
        inj.before_tick(k)
        out = inj.tx_frames(k, frames)
        assert all(CODEC.crc_ok(m.arbitration_id, m.data) for m in out)
        sent += out
        legs.append(node.step(k, out))
        node.outbox()
    assert node.status().frames_rejected == expected_rejections(sent, CODEC)
    legs = np.array(legs)
    assert np.all(legs >= node.lo - 1e-12) and np.all(legs <= node.hi + 1e-12)
    v = np.diff(legs, axis=0) / DT
    assert np.abs(v).max() <= LIMITS_V + 1e-9
    assert np.abs(np.diff(v, axis=0)).max() / DT <= LIMITS_A + 1e-6


@pytest.mark.parametrize("table, message", [
    ({"link": {"forge_probability": 2}}, "faults.link.forge_probability: expected a number in [0, 1]"),
    ({"link": {"forge_ids": [0x800]}}, "faults.link.forge_ids[0]: expected an 11-bit CAN identifier"),
    ({"link": {"forge_crc": "maybe"}}, "faults.link.forge_crc: expected one of 'wrong', 'valid', found 'maybe'"),
])
def test_forge_keys_are_checked(table, message):
    from hil.errors import ConfigError

    with pytest.raises(ConfigError, match=message.replace("[", r"\[").replace("]", r"\]")):
        FaultsParams.from_table(table)



@pytest.mark.parametrize("table, keys", [
    ({"corrupt_probability": 0.01}, ["corrupt_probability"]),
    ({"drop_bursts": [{"start_s": 0.5, "duration_s": 0.01}], "delay_ms": 2}, ["drop_bursts", "delay_ms"]),
    ({"stuck_counter_start_s": 0.5, "silence_from_s": 1.0, "bus_error_probability": 0.1, "drop_probability": 0.1},
     ["drop_probability", "stuck_counter_start_s", "silence_from_s", "bus_error_probability"]),
    ({"reorder_probability": 0.1, "reorder_mode": "with_previous_pair"}, ["reorder_probability"]),
    ({"reorder_probability": 0.1, "duplicate_probability": 0.1, "forge_probability": 0.5}, []),
])
def test_the_link_faults_that_lose_or_hold_setpoint_frames(table, keys):
    assert FaultsParams.from_table({"link": table}).link.setpoint_losing_keys() == keys


def test_a_link_fault_that_loses_setpoints_is_refused_for_a_lockstepped_remote_node(vehicle_fmu):
    """The lock-stepped node advances only on valid setpoint pairs: a fault that loses, holds or
    corrupts them would stall the run, so the config is refused, naming the key (within-pair
    reordering, duplicates and forged frames lock-step fine; in real time the node has its own clock)."""
    from hil.bench.builder import build
    from hil.config.bench import load_bench_config
    from hil.errors import ConfigError

    sets = ['platform.fmu="remote"', 'cueing.algorithm="washout"', "faults.link.corrupt_probability=0.01"]
    with pytest.raises(ConfigError, match="faults.link.corrupt_probability: .* lock-stepped .* "
                                          "expected run.realtime = true, found false"):
        build(load_bench_config(None, sets))


def test_receive_then_advance_is_advance_with_the_frames():
    """What the lock-stepped node process does (receive a frame at a time, then move) is what the
    in-process node does with the tick's frames in one step: same legs, same counts, same state."""
    rng = np.random.default_rng(11)
    a = PlatformNode(PLATFORM, NodeParams(), CODEC)
    b = PlatformNode(PLATFORM, NodeParams(), CODEC)
    for k, frames in enumerate(bench_stream(300)):
        if k % 4 == 1:
            frames = [garbage(SP_IDS[k % 2], rng)] + frames + [frames[-1]]
        legs_a = a.step(k, frames)
        pairs = sum(b.receive(k, [m]) for m in frames)
        assert pairs == 1
        legs_b = b.step(k)
        assert np.array_equal(legs_a, legs_b)
        assert [bytes(m.data) for m in a.outbox()] == [bytes(m.data) for m in b.outbox()]
    assert a.status() == b.status() and a.state == b.state != "fault"
