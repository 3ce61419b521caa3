"""The live UDP source without a bench (hil.scenario.live_udp): the stream's order, plausibility,
resampling, hold/decay, stop, pause and park on a synthetic clock; the receiver on a loopback
socket; the recording read back by the telemetry replay bit for bit; the settings' refusals."""

from __future__ import annotations

import math
import socket

import numpy as np
import pytest

from hil.config import from_dict
from hil.constants import G_MPS2
from hil.errors import ConfigError
from hil.scenario.live_udp import REST, SPIKE_ACCEPT_AFTER, LiveStream, UdpReceiver, UdpSpec, write_recording
from hil.scenario.packets import DECODERS, LiveSample
from hil.scenario.scenarios import Telemetry, load_scenario

PERIOD = 0.01
#: drive() reads packets every 10 ms: the first of a stream arrives 10 ms after its stamp
LAT = 0.01


def signal(t):
    """A smooth drive: every value linear in t over a short window (exact interpolation)."""
    return (0.5 + 0.2 * t, -0.3 * t, -G_MPS2 + 0.1 * t, 0.01 * t, -0.02, 0.05 + 0.01 * t)


def sample(k, t=None, paused=False, head=None, rate=100.0):
    t = k / rate if t is None else t
    return LiveSample(k, t, paused, signal(t) if head is None else head)


def drive(stream, t_end, *, rate=100.0, start=0.0, latency=0.002, k0=0, skip=(), paused=()):
    """Offer packets at ``rate`` from ``start`` and call cue_input every 10 ms; inputs by time."""
    out = {}
    k = k0
    next_pkt = start
    t = start
    while t < t_end - 1e-12:
        while next_pkt + latency <= t + 1e-12:
            if not any(a <= next_pkt < b for a, b in skip):
                stream.offer(sample(k, next_pkt, paused=any(a <= next_pkt < b for a, b in paused)), t)
            k += 1
            next_pkt = start + (k - k0) / rate
        out[round(t + PERIOD, 6)] = stream.cue_input(t + PERIOD)
        t = round(t + PERIOD, 9)
    return out


def dist(row):
    return max(abs(a - b) for a, b in zip(row, REST))


def test_steady_stream_is_the_signal_delayed_by_the_playout_buffer():
    spec = UdpSpec(port=0)
    s = LiveStream(spec, PERIOD)
    out = drive(s, 3.0)
    for t in (1.5, 2.0, 2.99):
        # the time base is the first sample's arrival: input(T) = signal(T - LAT - buffer)
        assert out[t] == pytest.approx(signal(t - LAT - spec.buffer_s), abs=1e-9)
    assert s.counters["lost"] == s.counters["duplicate"] == s.counters["reordered"] == 0
    assert s.counters["held_periods"] == 0 and s.counters["stops"] == 0


def test_first_second_ramps_up_from_rest():
    s = LiveStream(UdpSpec(port=0, resume_ramp_s=1.0), PERIOD)
    out = drive(s, 2.0)
    d = [dist(out[round(0.01 * i, 6)]) for i in range(1, 30)]
    assert d[0] < 0.02                          # starts from rest, no step
    assert out[1.5] == pytest.approx(signal(1.5 - LAT - 0.03), abs=1e-9)


def test_loss_holds_then_decays_to_rest_and_a_long_silence_stops_then_parks():
    spec = UdpSpec(port=0, hold_s=0.1, decay_tau_s=0.3, stop_s=1.0, park_after_s=3.0)
    s = LiveStream(spec, PERIOD)
    out = drive(s, 2.0)
    last = s.last_input
    held = out[2.0]
    # no packets from here on
    parks = []
    t = 2.0
    series = {}
    while t < 6.0:
        series[round(t + PERIOD, 6)] = s.cue_input(t + PERIOD)
        parks.append(s.should_park(t + PERIOD))
        t = round(t + PERIOD, 9)
    assert last == held
    # held: the newest sample (stamp 1.98 s, read at 1.99 s)
    assert series[2.1] == pytest.approx(signal(1.98), abs=1e-9)
    d = [dist(series[round(2.0 + 0.01 * i, 6)]) for i in range(20, 200)]
    assert all(b <= a + 1e-12 for a, b in zip(d, d[1:]))          # decays monotonically
    assert dist(series[4.0]) < 1e-2 * dist(held)
    assert s.counters["stops"] == 1 and s.counters["decay_periods"] > 0
    assert sum(parks) == 1 and s.counters["parks"] == 1
    assert parks.index(True) == pytest.approx(int((3.0 - 0.01) / PERIOD), abs=2)


def test_a_gap_goes_to_rest_and_the_stream_resumes():
    spec = UdpSpec(port=0, stop_s=1.0, resume_ramp_s=0.5)
    s = LiveStream(spec, PERIOD)
    out = drive(s, 6.0, skip=[(2.0, 4.0)])
    assert dist(out[3.9]) < 1e-2 * dist(out[2.0])          # ~6 decay time constants
    assert s.counters["stops"] == 1 and s.counters["resumes"] == 1
    assert s.counters["lost"] == 0                         # a stop is not a loss: a new stream
    # back on the stream after the ramp (the new stream's time base: its first arrival)
    assert out[5.5] == pytest.approx(signal(5.5 - LAT - spec.buffer_s), abs=1e-9)
    d = [dist(out[round(4.0 + 0.01 * i, 6)]) for i in range(1, 50)]
    assert max(abs(b - a) for a, b in zip(d, d[1:])) < 0.05     # no step on resume


def test_pause_flag_washes_out_to_rest_and_unpausing_resumes():
    s = LiveStream(UdpSpec(port=0), PERIOD)
    out = drive(s, 6.0, paused=[(2.0, 4.0)])
    assert dist(out[3.9]) < 1e-2 * dist(out[2.0])
    assert s.counters["pauses"] == 1 and s.counters["paused_packets"] == 200
    assert s.counters["stops"] == 0                        # paused packets keep the stream alive
    assert out[5.9] == pytest.approx(signal(5.9 - LAT - 0.03), abs=1e-9)


def test_sequence_duplicates_reorders_and_losses_are_counted_and_dropped():
    s = LiveStream(UdpSpec(port=0), PERIOD)
    order = [0, 1, 2, 2, 4, 3, 5, 8, 6, 9, 9, 1, 10]
    taken = [s.offer(sample(k), 0.001 * i) for i, k in enumerate(order)]
    c = s.counters
    assert taken == [True, True, True, False, True, False, True, True, False, True, False, False, True]
    assert (c["duplicate"], c["reordered"], c["lost"]) == (3, 2, 1)   # 7 never came
    assert c["accepted"] == 8


def test_late_packets_from_before_the_stream_or_a_resync_are_not_negative_losses():
    # packets older than a stream's first (or a resync's) were never counted lost: late, not found
    s = LiveStream(UdpSpec(port=0), PERIOD)
    for i, k in enumerate([100, 99, 98, 97, 101, 103, 102]):
        s.offer(sample(k), 0.001 * i)
    c = s.counters
    assert (c["lost"], c["reordered"], c["accepted"]) == (0, 4, 3)     # 102 filled the gap it opened
    s = LiveStream(UdpSpec(port=0), PERIOD)
    for i, k in enumerate(list(range(10)) + [5000, 4999, 4998, 5002]):
        s.offer(sample(k), 0.001 * i)
    c = s.counters
    assert (c["resyncs"], c["reordered"], c["lost"]) == (1, 2, 1)       # 5001 never came


def test_a_jump_of_the_senders_clock_is_a_resync():
    s = LiveStream(UdpSpec(port=0), PERIOD)
    stamps = [0.0, 0.01, 0.02, 10.02, 10.03, 0.04]          # forward 10 s, then back 10 s
    for i, t in enumerate(stamps):
        assert s.offer(sample(i, t), 0.01 * i)
    assert s.counters["resyncs"] == 2 and s.counters["accepted"] == 6 and s.counters["lost"] == 0


def test_sequence_wraps_at_32_bits():
    s = LiveStream(UdpSpec(port=0), PERIOD)
    for i, k in enumerate([2**32 - 2, 2**32 - 1, 0, 1]):
        assert s.offer(LiveSample(k, 0.01 * i, False, signal(0.0)), 0.001 * i)
    assert s.counters["lost"] == 0


def test_plausibility_drops_nan_out_of_range_and_spikes_but_takes_a_new_level():
    s = LiveStream(UdpSpec(port=0), PERIOD)
    base = signal(0.0)
    assert s.offer(LiveSample(0, 0.00, False, base), 0.0)
    assert not s.offer(LiveSample(1, 0.01, False, (math.nan,) + base[1:]), 0.01)
    assert not s.offer(LiveSample(2, 0.02, False, (base[0], 1e9) + base[2:]), 0.02)
    assert not s.offer(LiveSample(3, 0.03, False, (base[0] + 45.0,) + base[1:]), 0.03)     # a spike
    assert s.offer(LiveSample(4, 0.04, False, base), 0.04)
    step = (base[0] + 40.0,) + base[1:]
    got = [s.offer(LiveSample(5 + i, 0.05 + 0.01 * i, False, step), 0.05 + 0.01 * i)
           for i in range(SPIKE_ACCEPT_AFTER)]
    assert got == [False] * (SPIKE_ACCEPT_AFTER - 1) + [True]
    c = s.counters
    assert (c["implausible_nonfinite"], c["implausible_range"], c["implausible_spike"]) == \
        (1, 1, 1 + SPIKE_ACCEPT_AFTER - 1)


def test_stamp_less_format_is_stamped_on_arrival():
    s = LiveStream(UdpSpec(port=0, format="beamng"), PERIOD)
    for i in range(100):
        s.offer(LiveSample(None, None, False, signal(0.01 * i)), 0.01 * i)
    s.offer(LiveSample(None, None, False, signal(1.0)), 0.99)       # same tick: replaces the newest
    assert s.counters["accepted"] == 101 and s.counters["stale_stamp"] == 0


def test_receiver_counts_bad_datagrams_and_reads_a_bounded_number_per_poll():
    rx = UdpReceiver(UdpSpec(port=0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        hil = DECODERS["hil"]
        good = [hil.encode(sample(k)) for k in range(40)]
        for g in good:
            tx.sendto(g, (rx.address, rx.port))
        bad = [b"", b"x" * 3, good[0] + b"!", good[1][:-1] + bytes([good[1][-1] ^ 1]), b"BNG1" + b"\0" * 108]
        for b in bad:
            tx.sendto(b, (rx.address, rx.port))
        tx.sendto(b"\0" * 4000, (rx.address, rx.port))                # oversized, cut by the read
        got = []
        polls = 0
        import time
        deadline = time.monotonic() + 5.0
        while len(got) < 40 or rx.counters["datagrams"] < 46:
            batch = rx.poll(16)
            assert len(batch) <= 16
            got += batch
            polls += 1
            assert time.monotonic() < deadline
        assert [p.seq for p in got] == list(range(40))
        c = rx.counters
        assert (c["truncated"], c["oversized"], c["bad_crc"], c["bad_magic"]) == (2, 2, 1, 1)
        assert c["read_capped_ticks"] >= 2                             # 46 datagrams, 16 a poll
        assert rx.poll(16) == []
    finally:
        tx.close()
        rx.close()


def test_receiver_drops_senders_outside_the_allow_list():
    rx = UdpReceiver(UdpSpec(port=0, allowed_senders=["127.0.0.2"]))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        tx.bind(("127.0.0.1", 0))
        for k in range(5):
            tx.sendto(DECODERS["hil"].encode(sample(k)), (rx.address, rx.port))
        import time
        deadline = time.monotonic() + 5.0
        while rx.counters["datagrams"] < 5:
            assert rx.poll(16) == []
            assert time.monotonic() < deadline
        assert rx.counters["foreign_sender"] == 5 and rx.counters["decoded"] == 0
    finally:
        tx.close()
        rx.close()


def test_settings_refuse_a_non_loopback_address_without_an_allow_list(tmp_path):
    with pytest.raises(ConfigError, match="udp.address.*allow_remote"):
        from_dict(UdpSpec, {"address": "0.0.0.0"}, key="udp", file="x.toml")
    with pytest.raises(ConfigError, match="udp.allowed_senders"):
        from_dict(UdpSpec, {"address": "0.0.0.0", "allow_remote": True}, key="udp", file="x.toml")
    ok = from_dict(UdpSpec, {"address": "0.0.0.0", "allow_remote": True, "allowed_senders": ["10.0.0.5"]})
    assert ok.allowed_senders == ["10.0.0.5"]
    f = tmp_path / "live.toml"
    f.write_text('kind = "udp"\nduration_s = 5\n[udp]\naddress = "192.168.1.10"\n')
    with pytest.raises(ConfigError) as exc:
        load_scenario(f)
    assert str(f) in str(exc.value) and "udp.address" in str(exc.value)
    f.write_text('kind = "udp"\nduration_s = 5\n')
    assert load_scenario(f).udp == UdpSpec()


def test_recording_replays_bit_for_bit_through_the_telemetry_reader(tmp_path):
    """The tick grid of a replay, values with no short decimal form: the replay's resampling
    returns every recorded float exactly, per tick and at the cueing ticks."""
    n, dt, cue = 500, 0.001, 10
    times = np.concatenate([[0.0], np.arange(n) * dt + dt])
    rng = np.random.default_rng(3)
    rows = np.repeat(rng.normal(size=(n // cue + 1, 6)) * [1, 1, 1, 0.1, 0.1, 0.1] + REST, cue, axis=0)[:n + 1]
    rows[0] = REST
    path = write_recording(tmp_path / "rec.csv", times, rows, comment="test")
    assert (tmp_path / "rec.units.json").is_file()
    tele = Telemetry(path)
    assert np.array_equal(tele.samples(times), rows)
    cue_times = np.arange(0, n, cue) * dt + dt
    f, w, _e, _v = tele.motion_table(cue_times)
    assert np.array_equal(np.hstack([f, w]), rows[np.arange(0, n, cue) + 1])


def test_receiver_discards_the_backlog_from_before_the_run():
    rx = UdpReceiver(UdpSpec(port=0))
    tx = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        for k in range(30):
            tx.sendto(DECODERS["hil"].encode(sample(k)), (rx.address, rx.port))
        import time
        deadline = time.monotonic() + 5.0
        n = 0
        while n < 30:
            n += rx.discard_pending()
            assert time.monotonic() < deadline
        assert rx.counters["discarded_before_start"] == 30 and rx.counters["datagrams"] == 0
        assert rx.poll(16) == []
    finally:
        tx.close()
        rx.close()


def test_no_park_before_the_first_packet():
    s = LiveStream(UdpSpec(port=0, park_after_s=2.0), PERIOD)
    s.start_clock(0.0)
    assert not any(s.should_park(0.01 * i) for i in range(1, 1000))
    assert s.cue_input(10.0) == REST


def test_a_sender_that_restarts_its_count_or_clock_is_followed():
    from hil.scenario.live_udp import MAX_SEQ_GAP, RESYNC_AFTER
    s = LiveStream(UdpSpec(port=0), PERIOD)
    for k in range(200, 300):
        s.offer(sample(k, t=0.01 * (k - 200)), 0.01 * (k - 200))
    # restarted at 0 with a new clock: dropped as late RESYNC_AFTER - 1 times, then followed
    got = [s.offer(sample(k, t=100.0 + 0.01 * k), 1.0 + 0.01 * k) for k in range(5)]
    assert got == [False] * (RESYNC_AFTER - 1) + [True] * (5 - RESYNC_AFTER + 1)
    assert s.counters["resyncs"] == 1 and s.counters["lost"] == 0
    # a jump far ahead is a restart too, not two thousand losses
    assert s.offer(sample(5 + 2 * MAX_SEQ_GAP, t=100.2), 1.2)
    assert s.counters["resyncs"] == 2 and s.counters["lost"] == 0
    # the input follows the new stream (its time base: stamp 100.2 s read at 1.2 s)
    k0 = 5 + 2 * MAX_SEQ_GAP
    for i in range(1, 200):
        t = 1.2 + 0.01 * i
        s.offer(sample(k0 + i, t=100.2 + 0.01 * i), t)
        got = s.cue_input(t + PERIOD)
    assert got == pytest.approx(signal(100.2 + 0.01 * 199 + PERIOD - 0.03), abs=1e-9)
    assert s.counters["resyncs"] == 2


def test_a_stopped_stream_blends_the_platform_to_neutral_smoothly_and_back():
    """neutral_weight: 1 while the stream runs; once stopped (stop_s after the last packet) a
    quintic smoothstep to 0 over neutral_ramp_s (at rest at both ends: its first and second
    differences vanish there, and its peak rate is 15/8 per ramp time); the next stream turns it
    back to 1 over resume_ramp_s; one blend counted per stop; 1 before any stream."""
    spec = UdpSpec(port=0, stop_s=1.0, neutral_ramp_s=0.8, resume_ramp_s=0.5)
    s = LiveStream(spec, PERIOD)
    w = {}
    t, k = 0.0, 0
    while t < 6.0 - 1e-12:
        if not 2.0 <= t < 4.0 and t >= 0.5:              # packets from 0.5 s, none from 2 s to 4 s
            s.offer(sample(k, t), t)
            k += 1
        s.cue_input(t + PERIOD)
        w[round(t + PERIOD, 6)] = s.neutral_weight(t + PERIOD)
        t = round(t + PERIOD, 9)
    times = sorted(w)
    ws = np.array([w[x] for x in times])
    assert ws[np.array(times) < 0.5].min() == 1.0       # before the first packet: nothing to blend
    assert all(v == 1.0 for x, v in w.items() if x <= 2.99)     # the stream runs, then is held
    stop = max(x for x, v in w.items() if v == 1.0 and x < 3.5)     # the period the stop was noticed
    assert stop == pytest.approx(2.0 - PERIOD + 1.0, abs=2 * PERIOD)  # stop_s after the last packet
    ramp = ws[(np.array(times) >= stop) & (np.array(times) <= stop + 0.8 + 1e-9)]
    assert all(b <= a for a, b in zip(ramp, ramp[1:]))          # monotone to 0
    assert w[round(stop + 0.8, 6)] == pytest.approx(0.0, abs=1e-9)
    assert all(v < 1e-9 for x, v in w.items() if stop + 0.8 <= x < 4.0)
    rate = np.diff(ramp) / PERIOD
    assert np.abs(rate).max() == pytest.approx(15 / 8 / 0.8, rel=0.01)     # the quintic's peak rate
    assert abs(rate[0]) < 0.01 and abs(rate[-1]) < 0.01                    # no step in rate at its ends
    assert w[5.0] == 1.0 and 0.0 < w[4.2] < 1.0                  # back over resume_ramp_s
    assert s.counters["neutral_blends"] == 1 and s.counters["stops"] == 1


def test_neutral_ramp_s_is_range_checked():
    with pytest.raises(ValueError, match="neutral_ramp_s"):
        UdpSpec(port=0, neutral_ramp_s=0.0)
