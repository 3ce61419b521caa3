"""hil.bench.faults: the [faults] schema and every injector function, on synthetic frames.

Expected rejections come from the independent model receiver of tests/fault_model.py, run on the
frames that really reached the bus. Frames come from hil.can (LinkCodec.encode_setpoint via LinkSender); the receiver side is the real
hil.node.node.PlatformNode, so "a correct receiver rejects it" is checked against the node.
"""

from __future__ import annotations

import dataclasses

import itertools
import math

import can
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil import REPO_ROOT
from hil.config.bench import load_bench_config
from hil.errors import ConfigError
from hil.bench.faults import KINDS, Burst, FaultInjector, FaultsParams, LinkFaults
from hil.can import LinkCodec, LinkSender
from hil.node import LegLimits, NodeParams, PlatformNode
from hil.platform.kinematics import load_platform

from fault_model import expected_rejections, flatten

DT = 0.001
CODEC = LinkCodec(1.2)
#: The platform file's [legs] limits, with round neutral legs (1.2 m) for readable expectations.
LIMITS = dataclasses.replace(LegLimits.from_platform(load_platform()), neutral_leg_len_m=(1.2,) * 6)
SP_IDS = CODEC.setpoint_ids


def link(**kw) -> FaultsParams:
    return FaultsParams(link=LinkFaults(**kw))


def legs_at(k: int) -> list[float]:
    return [1.2 + 0.05 * math.sin(2 * math.pi * 0.5 * k * DT + i) for i in range(6)]


def stream(n_ticks: int, engage: bool = False):
    """Per tick, the frames the bench would send: setpoint pairs at 1 kHz (+ engage at tick 0)."""
    snd = LinkSender(CODEC)
    out = []
    for k in range(n_ticks):
        frames = [snd.command_frame("engage")] if engage and k == 0 else []
        out.append(frames + snd.setpoint_frames(k, legs_at(k)))
    return out


def key(m: can.Message) -> tuple[int, bytes]:
    return m.arbitration_id, bytes(m.data)


def run(inj: FaultInjector, ticks, node: PlatformNode | None = None):
    """Drive the injector like the bench: before_tick, tx_frames, one bus_error per frame, send."""
    sent = []
    for k, frames in enumerate(ticks):
        inj.before_tick(k, k * DT)
        out = [m for m in inj.tx_frames(k, frames) if not inj.bus_error(k)]
        sent.append(out)
        if node is not None:
            node.step(k, out)
            node.outbox()
    return sent


# ------------------------------------------------------------------------------------- schema

def test_defaults_inject_nothing():
    p = FaultsParams.from_table({})
    assert not p.enabled
    inj = FaultInjector(p, DT)
    ticks = stream(200)
    sent = run(inj, ticks)
    assert [[key(m) for m in f] for f in sent] == [[key(m) for m in f] for f in ticks]
    assert all(inj.fmu_fault(n, k) is None for n in ("vehicle", "platform") for k in range(200))
    assert all(inj.cueing_fault(k) is None for k in range(0, 200, 10))
    assert inj.counts() == {k: 0 for k in KINDS}
    assert sum(expected_rejections(flatten(sent), CODEC).values()) == 0


def test_full_table_parses():
    p = FaultsParams.from_table({
        "seed": 3,
        "link": {"drop_probability": 0.1, "drop_bursts": [{"start_s": 3.0, "duration_s": 0.05}],
                 "delay_ms": 5, "delay_start_s": 1.0, "delay_duration_s": 0.5, "duplicate_probability": 0.01,
                 "reorder_probability": 0.01, "reorder_mode": "with_previous_pair", "corrupt_probability": 0.01,
                 "stuck_counter_start_s": 2.0, "stuck_counter_duration_s": 0.1, "silence_from_s": 7.0,
                 "bus_error_probability": 0.001, "bus_error_bursts": [{"start_s": 4, "duration_s": 0.01}]},
        "vehicle": {"error_at_s": 5.0, "discard_at_s": [1.0, 2.0], "discard_attempts": 2},
        "platform": {"nan_at_s": 6.0},
        "cueing": {"exception_at_s": 1.0, "overrun_at_s": [2.0, 3.0], "qp_infeasible_at_s": [4.0],
                   "qp_status_at_s": 4.5}}, "x.toml")
    assert p.seed == 3 and p.enabled
    assert p.link.drop_bursts == (Burst(3.0, 0.05),)
    assert p.vehicle.error_at_s == (5.0,) and p.vehicle.discard_at_s == (1.0, 2.0)
    assert p.cueing.qp_status_at_s == (4.5,) and p.cueing.overrun_at_s == (2.0, 3.0)


@pytest.mark.parametrize("table, message", [
    ({"link": {"drop_probability": 1.5}}, "x.toml: faults.link.drop_probability: expected a number in [0, 1], found 1.5"),
    ({"link": {"corrupt_probability": -0.1}}, "faults.link.corrupt_probability: expected a number in [0, 1]"),
    ({"link": {"silence_from_s": -1.0}}, "faults.link.silence_from_s: expected a time >= 0 s, found -1.0"),
    ({"link": {"drop_bursts": [{"start_s": 1.0, "duration_s": 0.0}]}},
     "faults.link.drop_bursts[0].duration_s: expected a duration > 0 s, found 0.0"),
    ({"link": {"bus_error_bursts": [{"start_s": 1.0}]}}, "faults.link.bus_error_bursts[0].duration_s: missing"),
    ({"link": {"stuck_counter_start_s": 1.0, "stuck_counter_duration_s": -2.0}},
     "faults.link.stuck_counter_duration_s: expected a duration > 0 s"),
    ({"link": {"delay_ms": -1}}, "faults.link.delay_ms: expected a delay >= 0 ms"),
    ({"link": {"drop_probabilty": 0.1}}, "faults.link.drop_probabilty: unknown key (did you mean 'drop_probability'?)"),
    ({"link": {"reorder_mode": "swap"}}, "faults.link.reorder_mode: expected one of"),
    ({"link": {"drop_probability": "high"}}, "faults.link.drop_probability: expected a number, found 'high'"),
    ({"vehicle": {"error_at_s": -3.0}}, "faults.vehicle.error_at_s: expected a time >= 0 s, found -3.0"),
    ({"platform": {"nan_at_s": [1.0, -1.0]}}, "faults.platform.nan_at_s[1]: expected a time >= 0 s"),
    ({"vehicle": {"discard_attempts": 3}}, "faults.vehicle.discard_attempts: expected 1 or 2, found 3"),
    ({"cueing": {"overun_at_s": [1.0]}}, "faults.cueing.overun_at_s: unknown key (did you mean 'overrun_at_s'?)"),
    ({"seed": -1}, "faults.seed: expected an integer >= 0, found -1"),
    ({"lnk": {}}, "faults.lnk: unknown key (did you mean 'link'?)"),
])
def test_schema_errors_name_the_key(table, message):
    with pytest.raises(ConfigError) as err:
        FaultsParams.from_table(table, "x.toml")
    assert message in str(err.value)
    assert str(err.value).startswith("x.toml: faults.")


def test_direct_construction_validates_too():
    with pytest.raises(ConfigError, match=r"faults\.link\.drop_probability: expected a number in \[0, 1\], found 1.5"):
        LinkFaults(drop_probability=1.5)
    with pytest.raises(ConfigError, match=r"faults\.link\.delay_ms: expected a whole number of 1 ms ticks"):
        FaultInjector(link(delay_ms=2.5), DT)


# --------------------------------------------------------------------------------------- drops

def test_drop_probability_matches_the_expected_rate():
    p, n_ticks = 0.2, 6000
    ticks = stream(n_ticks)
    inj = FaultInjector(link(drop_probability=p), DT, seed=7)
    sent = run(inj, ticks)
    n_in = sum(map(len, ticks))
    n_out = sum(map(len, sent))
    lost = n_in - n_out
    assert inj.counts()["drop"] == lost
    sigma = math.sqrt(n_in * p * (1 - p))
    assert abs(lost - p * n_in) < 4 * sigma, (lost, p * n_in, sigma)
    # what survives is the input, in order, unmodified
    it = iter(key(m) for f in ticks for m in f)
    assert all(any(k == x for x in it) for k in (key(m) for f in sent for m in f))


def test_drop_burst_is_exact_and_the_node_counts_the_resync():
    ticks = stream(400, engage=True)
    inj = FaultInjector(link(drop_bursts=[Burst(0.1, 0.05), Burst(0.3, 0.001)]), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    empty = [k for k, f in enumerate(sent) if not f]
    assert empty == list(range(100, 150)) + [300]
    assert inj.counts()["drop_burst"] == 2 * 51
    # 50 pairs lost: the counter jumps by 51 = 3 (mod 16) > counter_max_delta -> one "sequence" per id;
    # one pair lost: a step of 2 is still accepted
    assert expected_rejections(flatten(sent), CODEC)["sequence"] == 2
    assert node.status().frames_rejected == expected_rejections(flatten(sent), CODEC)


def test_silence_drops_everything_after_t_even_held_frames():
    ticks = stream(300)
    inj = FaultInjector(link(silence_from_s=0.2, delay_ms=5, delay_start_s=0.1), DT)
    sent = run(inj, ticks)
    assert all(sent[k] for k in range(105, 200))          # delayed but flowing before T
    assert not any(sent[k] for k in range(200, 300))
    # the frames held at T (5 ticks of pairs) are discarded too
    assert inj.counts()["silence"] == 2 * 100 + 2 * 5


# ----------------------------------------------------------------------------------------- delay

def test_delay_keeps_order_and_releases_after_n_ticks():
    ticks = stream(300)
    inj = FaultInjector(link(delay_ms=7, delay_start_s=0.1, delay_duration_s=0.1), DT)
    sent = run(inj, ticks)
    for k in range(100, 200):
        if k + 7 < 200:
            assert [key(m) for m in sent[k + 7]] == [key(m) for m in ticks[k]]
    assert all(not sent[k] for k in range(100, 107))
    # at the window end the 7 held pairs go out at once, ahead of tick 200's own pair, in order
    assert [key(m) for m in sent[200]] == [key(m) for k in range(193, 201) for m in ticks[k]]
    assert [key(m) for f in sent for m in f] == [key(m) for f in ticks for m in f]
    assert inj.counts()["delay"] == 200
    assert sum(expected_rejections(flatten(sent), CODEC).values()) == 0


def test_a_delay_beyond_the_watchdog_trips_it():
    ticks = stream(200, engage=True)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    inj = FaultInjector(link(delay_ms=30, delay_start_s=0.1), DT)
    run(inj, ticks, node)
    assert node.state == "fault" and node.status().active_faults == ("watchdog",)
    assert node.status().fault_log[0][1] == pytest.approx(0.1 + NodeParams().watchdog_s, abs=2 * DT)


# ------------------------------------------------------------------------------ duplicate, reorder

def test_duplicates_are_identical_copies_the_node_rejects_as_repeated():
    ticks = stream(300, engage=True)
    inj = FaultInjector(link(duplicate_probability=1.0, random_from_s=0.01), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    for k in range(10, 300):
        assert [key(m) for m in sent[k]] == [key(m) for m in ticks[k] for _ in range(2)]
        assert sent[k][0] is not sent[k][1]
    assert inj.counts()["duplicate"] == 2 * 290
    assert expected_rejections(flatten(sent), CODEC)["repeated"] == 2 * 290
    assert node.status().frames_rejected == expected_rejections(flatten(sent), CODEC)
    assert node.state != "fault" and not node.status().active_faults   # duplicates never starve the node


def test_reorder_within_pair_swaps_and_is_harmless():
    ticks = stream(200, engage=True)
    inj = FaultInjector(link(reorder_probability=1.0, random_from_s=0.01), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    for k in range(10, 200):
        assert [key(m) for m in sent[k]] == [key(m) for m in reversed(ticks[k])]
    assert inj.counts()["reorder"] == 190
    assert sum(expected_rejections(flatten(sent), CODEC).values()) == 0 and sum(node.status().frames_rejected.values()) == 0
    assert node.state != "fault" and node.status().setpoints_received == 200


def test_reorder_with_previous_pair_sends_a_pair_after_its_successor():
    ticks = stream(60)
    inj = FaultInjector(link(reorder_probability=0.3, reorder_mode="with_previous_pair", random_until_s=0.059),
                        DT, seed=2)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    assert [key(m) for f in sent for m in f] != [key(m) for f in ticks for m in f]
    assert sorted(key(m) for f in sent for m in f) == sorted(key(m) for f in ticks for m in f)
    n = inj.counts()["reorder"]
    assert n > 0
    swapped = [k for k in range(59) if [key(m) for m in sent[k + 1]] == [key(m) for m in ticks[k + 1] + ticks[k]]]
    assert len(swapped) == n and all(not sent[k] for k in swapped)
    # the late pair's counter is 15 steps "ahead": at least one "sequence" rejection per id and swap
    assert expected_rejections(flatten(sent), CODEC)["sequence"] >= 2 * n
    assert node.status().frames_rejected == expected_rejections(flatten(sent), CODEC)


def test_one_swap_with_the_previous_pair_costs_one_sequence_rejection_per_id():
    ticks = stream(60)
    inj = FaultInjector(link(reorder_probability=1.0, reorder_mode="with_previous_pair", random_from_s=0.02,
                             random_until_s=0.021), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    assert sent[20] == [] and [key(m) for m in sent[21]] == [key(m) for m in ticks[21] + ticks[20]]
    assert inj.counts()["reorder"] == 1
    assert expected_rejections(flatten(sent), CODEC) == {**{r: 0 for r in node.rejected}, "sequence": 2}
    assert node.status().frames_rejected == expected_rejections(flatten(sent), CODEC)


# --------------------------------------------------------------------------------------- corrupt

def test_every_corrupted_frame_fails_the_crc_with_one_to_three_flipped_bits():
    ticks = stream(1500)
    inj = FaultInjector(link(corrupt_probability=1.0), DT, seed=5)
    sent = run(inj, ticks)
    flips = []
    for k in range(1500):
        assert len(sent[k]) == len(ticks[k]) == 2
        for a, b in zip(ticks[k], sent[k]):
            assert a.arbitration_id == b.arbitration_id
            assert CODEC.crc_ok(a.arbitration_id, bytes(a.data))
            assert not CODEC.crc_ok(b.arbitration_id, bytes(b.data))          # 100 %
            flips.append(int.from_bytes(bytes(a.data), "little") ^ int.from_bytes(bytes(b.data), "little"))
    counts = np.bincount([f.bit_count() for f in flips], minlength=4)
    assert counts[0] == 0 and counts[1:].min() > 800                          # 1, 2 and 3 flips occur
    positions = np.bincount([i for f in flips for i in range(64) if f >> i & 1], minlength=64)
    assert positions.min() > 0                                                # every bit can flip
    assert inj.counts()["corrupt"] == 3000
    assert expected_rejections(flatten(sent), CODEC)["crc"] == 3000


def test_crc8_hamming_distance_is_three_so_the_injector_avoids_undetectable_patterns():
    """CRC-8 0x1D (primitive, no x+1 factor) catches every 1- and 2-bit error but not every 3-bit
    one: the injector must cut those to two flips, which the receiver then always detects."""
    frame = CODEC.encode_setpoint([1.21, 1.19, 1.2, 1.25, 1.15, 1.2], 9)[0]
    fid, data = frame.arbitration_id, int.from_bytes(bytes(frame.data), "little")
    missed = {}
    for n in (1, 2, 3):
        missed[n] = [bits for bits in itertools.combinations(range(64), n)
                     if CODEC.crc_ok(fid, (data ^ sum(1 << b for b in bits)).to_bytes(8, "little"))]
    assert missed[1] == [] and missed[2] == []
    assert 0 < len(missed[3]) < 0.01 * math.comb(64, 3)
    # force the injector onto an undetectable pattern: uniforms that select exactly those 3 bits
    inj = FaultInjector(link(corrupt_probability=1.0), DT)
    for bits in missed[3][:20]:
        u = [0.99]                                   # 3 flips
        chosen: list[int] = []
        for j, b in enumerate(bits):                 # invert the r-th-unchosen-bit mapping
            r = b - sum(1 for c in chosen if c < b)
            u.append((r + 0.5) / (64 - j))
            chosen.append(b)
        out = inj._flip(frame, u)
        diff = int.from_bytes(bytes(out.data), "little") ^ data
        assert diff == (1 << bits[0]) | (1 << bits[1])
        assert not CODEC.crc_ok(fid, bytes(out.data))


def test_corruption_against_the_node():
    ticks = stream(2000, engage=True)
    inj = FaultInjector(link(corrupt_probability=0.05, random_from_s=0.05), DT, seed=11)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    exp = expected_rejections(flatten(sent), CODEC)
    assert exp["crc"] == inj.counts()["corrupt"] > 150
    assert node.status().frames_rejected == exp
    assert node.state != "fault" and not node.status().active_faults


# ---------------------------------------------------------------------------------- stuck counter

@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(1, 40), st.integers(0, 30))
def test_stuck_counter_keeps_a_valid_crc_and_a_constant_counter(n, start):
    ticks = stream(120, engage=True)
    inj = FaultInjector(link(stuck_counter_start_s=(20 + start) * DT, stuck_counter_duration_s=n * DT), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    window = range(20 + start, 20 + start + n)
    for fid in SP_IDS:
        counters = [m.data[1] & 0x0F for k in window for m in sent[k] if m.arbitration_id == fid]
        assert len(counters) == n and len(set(counters)) == 1
        assert counters[0] == (20 + start) % 16                           # the window's first frame
    assert all(CODEC.crc_ok(m.arbitration_id, bytes(m.data)) for f in sent for m in f)
    assert inj.counts()["stuck_counter"] == 2 * (n - 1)
    # per id: n-1 repeats; after the window the counter jumps by n (mod 16)
    jump = n % 16
    tail = {"repeated": 1 if jump == 0 else 0, "sequence": 1 if jump > NodeParams().counter_max_delta else 0}
    exp = expected_rejections(flatten(sent), CODEC)
    assert exp["repeated"] == 2 * (n - 1 + tail["repeated"]) and exp["sequence"] == 2 * tail["sequence"]
    assert exp["crc"] == 0
    assert node.status().frames_rejected == exp


# ------------------------------------------------------------------------------------ bus errors

def test_bus_error_bursts_and_rate():
    ticks = stream(3000)
    inj = FaultInjector(link(bus_error_bursts=[Burst(0.5, 0.01)], bus_error_probability=0.05,
                             random_from_s=1.0), DT, seed=4)
    fails = []
    for k, frames in enumerate(ticks):
        inj.before_tick(k, k * DT)
        fails.append([inj.bus_error(k) for _ in inj.tx_frames(k, frames)])
    assert [k for k in range(1000) if any(fails[k])] == list(range(500, 510))
    assert all(all(fails[k]) for k in range(500, 510))
    n = sum(map(sum, fails[1000:]))
    assert inj.counts()["bus_error"] == 20 + n
    assert abs(n - 0.05 * 4000) < 4 * math.sqrt(4000 * 0.05 * 0.95)


def test_lost_sends_count_for_the_model_receiver():
    ticks = stream(200, engage=True)
    inj = FaultInjector(link(bus_error_bursts=[Burst(0.05, 0.004)]), DT)
    node = PlatformNode(LIMITS, NodeParams(), CODEC)
    sent = run(inj, ticks, node)
    # 4 pairs lost on the bus: a counter step of 5 -> one "sequence" per id, exactly as for drops
    assert expected_rejections(flatten(sent), CODEC)["sequence"] == 2
    assert node.status().frames_rejected == expected_rejections(flatten(sent), CODEC)


# ----------------------------------------------------------------------------------- determinism

ALL_RANDOM = dict(drop_probability=0.05, duplicate_probability=0.05, corrupt_probability=0.05,
                  reorder_probability=0.05, bus_error_probability=0.05)


def _trace(seed: int, every: int = 1):
    ticks = stream(1000)
    inj = FaultInjector(link(**ALL_RANDOM), DT, seed=seed)
    out, sent = [], []
    for k in range(0, 1000, every):
        inj.before_tick(k, k * DT)
        row = [(m, inj.bus_error(k)) for m in inj.tx_frames(k, ticks[k])]
        out.append([(key(m), err) for m, err in row])
        sent.append([m for m, err in row if not err])
    return out, inj.counts(), expected_rejections(flatten(sent), CODEC)


def test_same_seed_same_faults_different_seed_different_faults():
    a, b, c = _trace(3), _trace(3), _trace(4)
    assert a == b
    assert a[0] != c[0]


def test_draws_depend_on_the_tick_not_on_the_traffic():
    full, _, _ = _trace(3)
    sparse, _, _ = _trace(3, every=3)                    # the bench skipping ticks changes nothing
    assert sparse == full[::3]


def test_params_seed_is_the_default_seed():
    ticks = stream(300)
    p = FaultsParams(seed=9, link=LinkFaults(**ALL_RANDOM))
    a = run(FaultInjector(p, DT), ticks)
    b = run(FaultInjector(p, DT, seed=9), ticks)
    assert [[key(m) for m in f] for f in a] == [[key(m) for m in f] for f in b]


def test_ticks_must_not_go_back():
    inj = FaultInjector(link(drop_probability=0.1), DT)
    inj.before_tick(5, 0.005)
    with pytest.raises(ValueError, match="tick must not decrease"):
        inj.tx_frames(4, [])


# --------------------------------------------------------------------------------- FMU and cueing

def test_fmu_faults_fire_once_at_the_first_step_at_or_after_their_time():
    p = FaultsParams.from_table({"vehicle": {"error_at_s": 0.0105, "nan_at_s": 0.003},
                                 "platform": {"discard_at_s": [0.002, 0.004]}})
    inj = FaultInjector(p, DT)
    veh = {k: inj.fmu_fault("vehicle", k) for k in range(20)}
    assert {k: v for k, v in veh.items() if v} == {3: "nan", 11: "error"}
    plat = {k: inj.fmu_fault("platform", k) for k in range(20)}
    assert {k: v for k, v in plat.items() if v} == {2: "discard", 4: "discard"}
    c = inj.counts()
    assert (c["vehicle_nan"], c["vehicle_error"], c["platform_discard"], c["platform_error"]) == (1, 1, 2, 0)
    with pytest.raises(ValueError, match="'vehicle' or 'platform'"):
        inj.fmu_fault("driver", 0)


@pytest.mark.parametrize("attempts, retry", [(1, None), (2, "discard")])
def test_discard_retry(attempts, retry):
    inj = FaultInjector(FaultsParams.from_table({"vehicle": {"discard_at_s": 0.005, "discard_attempts": attempts}}),
                        DT)
    assert [inj.fmu_fault("vehicle", k) for k in range(5)] == [None] * 5
    assert inj.fmu_fault("vehicle", 5) == "discard"
    assert inj.fmu_fault("vehicle", 5, attempt=1) == retry      # the retry with two half steps
    assert inj.fmu_fault("vehicle", 5, attempt=2) is None
    assert inj.fmu_fault("vehicle", 6) is None
    assert inj.counts()["vehicle_discard"] == 1


def test_cueing_faults_hit_the_next_cueing_step():
    p = FaultsParams.from_table({"cueing": {"exception_at_s": 0.013, "overrun_at_s": [0.02, 0.021],
                                            "qp_infeasible_at_s": 0.05, "qp_status_at_s": 0.0}})
    inj = FaultInjector(p, DT)
    got = {k: inj.cueing_fault(k) for k in range(0, 100, 10)}          # a 10-tick cueing period
    assert {k: v for k, v in got.items() if v} == {0: "qp_status", 20: "exception", 30: "overrun",
                                                   40: "overrun", 50: "qp_infeasible"}
    c = inj.counts()
    assert (c["cueing_exception"], c["cueing_overrun"], c["cueing_qp_infeasible"], c["cueing_qp_status"]) == (1, 2, 1, 1)


# ------------------------------------------------------------------------ the shipped config's link

def test_shipped_fault_config_node_absorbs_faults_then_parks_after_silence():
    cfg = load_bench_config(REPO_ROOT / "configs" / "faults.toml")
    assert (cfg.run.scenario, cfg.cueing.algorithm) == ("double_lane_change", "mpc")
    p = FaultsParams.from_table(cfg.faults, cfg.source)
    lf = p.link
    assert lf.corrupt_probability == 0.01 and lf.drop_bursts and lf.duplicate_probability > 0
    assert lf.stuck_counter_start_s is not None and lf.silence_from_s == 7.0
    limits = LIMITS
    node_params = NodeParams()
    node = PlatformNode(limits, node_params, CODEC)
    inj = FaultInjector(p, DT, codec=CODEC)
    snd = LinkSender(CODEC)
    states, legs, sent = [], [], []
    for k in range(10_000):                                        # the scenario's 10 s
        inj.before_tick(k, k * DT)
        frames = ([snd.command_frame("engage")] if k == 0 else []) + snd.setpoint_frames(k, legs_at(k))
        out = [m for m in inj.tx_frames(k, frames) if not inj.bus_error(k)]
        sent.append(out)
        legs.append(node.step(k, out))
        node.outbox()
        states.append(node.state)
    legs = np.array(legs)
    c = inj.counts()
    assert c["corrupt"] > 0 and c["drop_burst"] > 0 and c["duplicate"] > 0 and c["stuck_counter"] > 0
    assert c["silence"] == 2 * 3000
    assert "fault" not in states[:7000]                            # every fault before T absorbed
    assert set(states[2500:7000]) == {"engaged"}
    status = node.status()
    assert status.fault_log == (("watchdog", pytest.approx(7.0 + node_params.watchdog_s, abs=DT)),)
    assert status.frames_rejected == expected_rejections(flatten(sent), CODEC)
    assert np.allclose(legs[-1], limits.neutral_leg_len_m, atol=1e-9)      # at the park pose
    assert np.all(legs >= limits.len_min_m) and np.all(legs <= limits.len_max_m)
    vel = np.diff(legs, axis=0) / DT
    acc = np.diff(vel, axis=0) / DT
    # from the silence on: the legs slow down at no more than brake_acc (no jolt), and once at the
    # park ramp's speed stay within it
    assert np.abs(acc[7000:]).max() <= node_params.brake_acc_mps2 + 1e-6
    slow = np.flatnonzero(np.all(np.abs(vel[7000:]) <= node_params.ramp_vel_mps + 1e-9, axis=1))
    first = 7000 + int(slow[0])
    assert first < 7100 and np.abs(vel[first:]).max() <= node_params.ramp_vel_mps + 1e-9


def test_operator_commands_are_due_once_each_at_their_tick_in_request_order():
    from hil.bench.faults import OperatorCommands

    p = FaultsParams.from_table({"operator": {"estop_at_s": 1.0, "reset_at_s": [2.0, 1.0], "engage_at_s": 2.0005}})
    assert p.enabled and isinstance(p.operator, OperatorCommands)
    inj = FaultInjector(p, 0.001)
    assert inj.operator_scheduled
    due = {k: inj.operator_requests(k) for k in range(0, 2100, 1)}
    assert {k: v for k, v in due.items() if v} == {1000: ["estop", "reset"], 2000: ["reset"], 2001: ["engage"]}
    c = inj.counts()
    assert (c["operator_estop"], c["operator_reset"], c["operator_engage"], c["operator_park"]) == (1, 2, 1, 0)
    assert not FaultInjector(FaultsParams(), 0.001).operator_scheduled


@pytest.mark.parametrize("table, key", [({"estop_at_s": -1.0}, "faults.operator.estop_at_s"),
                                        ({"engage_at_s": [1.0, float("nan")]}, "faults.operator.engage_at_s"),
                                        ({"estop_at": 1.0}, "faults.operator.estop_at")])
def test_bad_operator_commands_are_refused_naming_the_key(table, key):
    with pytest.raises(ConfigError) as err:
        FaultsParams.from_table({"operator": table}, "run.toml")
    assert key in str(err.value) and "run.toml" in str(err.value)
