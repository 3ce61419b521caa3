"""hil.can: CRC, DBC encode/decode, the sender's counters, the python-can wrapper and bus load."""

from __future__ import annotations

import itertools
import math

import can
import pytest
from hypothesis import given, settings, strategies as st

from hil.errors import ConfigError
from hil.can import (CRC8_TABLE, FAULTS, REQUESTS, STATES, CanLink, LinkCodec, LinkEncodeError, LinkFrame, LinkSender,
                     crc8_sae_j1850, e2e_crc, frame_bits)

NEUTRAL = (1.2, 1.21, 1.19, 1.2, 1.205, 1.195)
CODEC = LinkCodec(NEUTRAL)
_channels = itertools.count()


def crc8_bitwise(data: bytes, init=0xFF, xorout=0xFF) -> int:
    """Reference CRC-8 SAE J1850, bit by bit (no table)."""
    crc = init
    for b in data:
        crc ^= b
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ xorout


def test_crc_published_check_value():
    # AUTOSAR SWS CRC Library, CRC-8 SAE J1850: check value of "123456789" is 0x4B
    assert crc8_sae_j1850(b"123456789") == 0x4B
    assert crc8_bitwise(b"123456789") == 0x4B
    # AUTOSAR's table of results: 00 00 00 00 -> 0x59, F2 01 83 -> 0x37, FF FF FF FF -> 0x74
    assert crc8_sae_j1850(bytes(4)) == 0x59
    assert crc8_sae_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_sae_j1850(b"\xff" * 4) == 0x74
    assert len(CRC8_TABLE) == 256


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(min_size=0, max_size=16))
def test_table_crc_equals_bitwise(data):
    assert crc8_sae_j1850(data) == crc8_bitwise(data)


@settings(max_examples=100, deadline=None, derandomize=True)
@given(st.integers(0, 0xFFFF), st.binary(min_size=8, max_size=8))
def test_e2e_crc_covers_data_id_and_bytes_1_to_7(data_id, data):
    expected = crc8_bitwise(bytes([data_id & 0xFF, data_id >> 8]) + data[1:])
    assert e2e_crc(data_id, data) == expected


def test_dbc_is_the_contract():
    for m in CODEC.db.messages:
        assert m.length == 8 and not m.is_extended_frame
        for s in m.signals:
            assert s.unit, f"{m.name}.{s.name} has no unit"
            assert s.byte_order == "little_endian"
        assert CODEC.data_id[m.frame_id] > 0
    assert len(set(CODEC.data_id.values())) == len(CODEC.db.messages)


legs_strategy = st.lists(st.floats(-0.32768, 0.32767, allow_nan=False), min_size=6, max_size=6)


@settings(max_examples=150, deadline=None, derandomize=True)
@given(legs_strategy, st.integers(0, 15))
def test_setpoint_round_trip_within_half_a_step(offsets, counter):
    legs = [n + o for n, o in zip(NEUTRAL, offsets)]
    if not all(-0.32768 <= x - n <= 0.32767 for x, n in zip(legs, NEUTRAL)):
        return   # the float sum left the DBC range
    frames = CODEC.encode_setpoint(legs, counter)
    assert [f.arbitration_id for f in frames] == [0x110, 0x111]
    for half, f in enumerate(frames):
        dec = CODEC.decode(f)
        assert dec.ok and dec.counter == counter
        raw = CODEC.by_id[f.arbitration_id].decode(bytes(f.data), scaling=False)
        h, lengths, c, crc_ok = CODEC.unpack_legs(f)
        assert (h, c, crc_ok) == (half, counter, True)
        for j in range(3):
            i = 3 * half + j
            name = f"Leg{i + 1}Offset"
            assert raw[name] == round((legs[i] - NEUTRAL[i]) / 1e-5)     # raw integers
            assert abs(lengths[j] - legs[i]) <= 0.5e-5 + 1e-12
            assert abs(dec.values[name] - (legs[i] - NEUTRAL[i])) <= 0.5e-5 + 1e-12


def _cantools_leg_frame(m, legs, counter):
    """The oracle: cantools' strict encode of a leg message's offsets, sealed with the E2E CRC, or
    "error" where cantools refuses the values."""
    half = 0 if m.name.endswith("123") else 1
    values = {"CRC": 0, "Counter": counter & 0x0F}
    for j, s in enumerate(m.signals[2:]):
        values[s.name] = legs[3 * half + j] - NEUTRAL[3 * half + j]
    try:
        ref = bytearray(m.encode(values, strict=True))
    except Exception:  # noqa: BLE001 - cantools' EncodeError (range) or ValueError (NaN)
        return "error"
    ref[0] = e2e_crc(CODEC.data_id[m.frame_id], bytes(ref))
    return bytes(ref)


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.lists(st.one_of(st.floats(-0.34, 0.34, allow_nan=False), st.just(math.nan),
                          st.sampled_from([-0.32768, 0.32767, -0.3276805, 0.3276705])), min_size=6, max_size=6),
       st.integers(0, 40))
def test_leg_frames_are_what_cantools_encodes_from_the_dbc_or_both_refuse(offsets, counter):
    """The codec's leg frames against cantools (the independent oracle): the same bytes for every
    value cantools accepts, LinkEncodeError for every value it refuses (range edges and NaN)."""
    legs = [n + o for n, o in zip(NEUTRAL, offsets)]
    for enc, names in (("encode_setpoint", CODEC.SETPOINT), ("encode_feedback", CODEC.FEEDBACK)):
        refs = [_cantools_leg_frame(CODEC.by_name[n], legs, counter) for n in names]
        try:
            frames = getattr(CODEC, enc)(legs, counter)
        except LinkEncodeError:
            assert "error" in refs
            continue
        assert [bytes(f.data) for f in frames] == refs
        assert [f.arbitration_id for f in frames] == [CODEC.by_name[n].frame_id for n in names]
        for f in frames:
            assert (f.dlc, f.is_extended_id, f.is_remote_frame, f.is_fd) == (8, False, False, False)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.binary(min_size=8, max_size=8), st.sampled_from(LinkCodec.SETPOINT + LinkCodec.FEEDBACK))
def test_leg_decode_is_what_cantools_decodes(data, name):
    """Any 8 bytes: the leg lengths are neutral + cantools' physical offsets, the counter its raw
    value, and the CRC verdict the bitwise CRC's."""
    m = CODEC.by_name[name]
    msg = can.Message(arbitration_id=m.frame_id, data=data, is_extended_id=False)
    half, lengths, counter, crc_ok = CODEC.unpack_legs(msg)
    values = m.decode(data, decode_choices=False)
    assert half == (0 if name.endswith("123") else 1)
    assert counter == values["Counter"]
    want = [NEUTRAL[3 * half + j] + values[s.name] for j, s in enumerate(m.signals[2:])]
    assert list(lengths) == pytest.approx(want, abs=1e-12)
    assert CODEC.leg_lengths(m.frame_id, data) == (half, lengths)
    seeded = crc8_bitwise(bytes([CODEC.data_id[m.frame_id] & 0xFF, CODEC.data_id[m.frame_id] >> 8]) + data[1:])
    assert crc_ok == (data[0] == seeded)


def test_a_dbc_with_another_leg_layout_is_refused_naming_the_message(tmp_path):
    from hil.can import DBC_PATH

    text = DBC_PATH.read_text()
    bad = tmp_path / "bad.dbc"
    bad.write_text(text.replace("Leg4Offset : 16|16@1-", "Leg4Offset : 16|16@0-", 1))
    assert bad.read_text() != text
    with pytest.raises(ConfigError, match="LegSetpoint456") as exc:
        LinkCodec(NEUTRAL, bad)
    assert "bad.dbc" in str(exc.value)


@settings(max_examples=200, deadline=None, derandomize=True)
@given(st.sampled_from(STATES), st.sets(st.sampled_from(FAULTS)), st.integers(0, 2000), st.integers(0, 2000),
       st.integers(0, 2000), st.integers(0, 2000), st.booleans(), st.integers(0, 40))
def test_status_round_trips_through_cantools_decode(state, faults, crc_n, cnt_n, other_n, clamped, warn, counter):
    msg = CODEC.encode_status(state, faults, crc_n, cnt_n, other_n, clamped, warn, counter)
    values = CODEC.by_id[msg.arbitration_id].decode(bytes(msg.data), decode_choices=True)
    assert str(values["State"]) == state and values["Counter"] == counter % 16
    assert {f for f in FAULTS if values["Fault_" + f.capitalize()]} == set(faults)
    assert (values["RejectedCrc"], values["RejectedCounter"], values["RejectedOther"], values["ClampedSetpoints"]) == \
        (crc_n % 256, cnt_n % 256, other_n % 256, clamped % 256)
    assert values["Warn_Clamped"] == int(warn)
    assert msg.data[0] == crc8_bitwise(bytes([CODEC.data_id[msg.arbitration_id] & 0xFF,
                                              CODEC.data_id[msg.arbitration_id] >> 8]) + bytes(msg.data[1:]))


def test_strict_encoding_raises():
    legs = list(NEUTRAL)
    legs[4] += 0.33
    with pytest.raises(LinkEncodeError, match="leg 5"):
        CODEC.encode_setpoint(legs, 0)
    legs[4] = float("nan")
    with pytest.raises(LinkEncodeError):
        CODEC.encode_setpoint(legs, 0)
    with pytest.raises(LinkEncodeError):
        CODEC.encode_setpoint(NEUTRAL[:5], 0)
    with pytest.raises(LinkEncodeError, match="engage"):
        CODEC.encode_command("engag", 0)
    with pytest.raises(LinkEncodeError):
        CODEC.encode_command(9, 0)           # outside the DBC's [0|4]
    with pytest.raises(LinkEncodeError):
        CODEC.encode_status("flying", (), 0, 0, 0, 0, False, 0)
    with pytest.raises(LinkEncodeError):
        CODEC.encode_status("fault", ("gremlins",), 0, 0, 0, 0, False, 0)


def test_every_frame_type_round_trips():
    for counter, request in enumerate(REQUESTS):
        dec = CODEC.decode(CODEC.encode_command(request, counter))
        assert dec.ok and dec.name == "Command" and dec.values["Request"] == request and dec.counter == counter
    for counter, state in enumerate(STATES):
        faults = {"watchdog", "estop"} if state == "fault" else set()
        msg = CODEC.encode_status(state, faults, 257, 3, 511, 12, True, counter + 9)
        dec = CODEC.decode(msg)
        assert dec.ok and dec.values["State"] == state and dec.counter == (counter + 9) % 16
        assert dec.values["Fault_Watchdog"] == dec.values["Fault_Estop"] == int(bool(faults))
        assert dec.values["Fault_Crc"] == 0
        assert (dec.values["RejectedCrc"], dec.values["RejectedCounter"], dec.values["RejectedOther"]) == (1, 3, 255)
        assert dec.values["ClampedSetpoints"] == 12 and dec.values["Warn_Clamped"] == 1
    legs = [n + 0.01 * i for i, n in enumerate(NEUTRAL)]
    for f in CODEC.encode_feedback(legs, 7):
        half, lengths, counter, ok = CODEC.unpack_legs(f)
        assert ok and counter == 7
        assert all(abs(a - b) <= 0.5e-5 for a, b in zip(lengths, legs[3 * half:3 * half + 3]))


def test_every_single_bit_flip_is_detected():
    frames = CODEC.encode_setpoint([n + 0.0123 for n in NEUTRAL], 5) + [CODEC.encode_command("engage", 1)]
    for f in frames:
        for bit in range(64):
            data = bytearray(f.data)
            data[bit // 8] ^= 1 << (bit % 8)
            assert not CODEC.crc_ok(f.arbitration_id, bytes(data))
            dec = CODEC.decode(can.Message(arbitration_id=f.arbitration_id, data=data, is_extended_id=False))
            assert not dec.ok


def test_decode_wrong_length_and_unknown_id():
    dec = CODEC.decode(can.Message(arbitration_id=0x110, data=bytes(5), is_extended_id=False))
    assert dec.name == "LegSetpoint123" and not dec.length_ok and not dec.ok
    assert CODEC.decode(can.Message(arbitration_id=0x7FF, data=bytes(8), is_extended_id=False)) is None


def test_worst_case_frame_lengths():
    # Davis, Burns, Bril, Lukkien (2007), "CAN schedulability analysis: refuted, revisited and
    # revised": an 8-byte frame is at most 135 bits (11-bit id) and 160 bits (29-bit id)
    assert frame_bits(8) == 135
    assert frame_bits(8, extended=True) == 160
    # without stuffing an 8-byte standard frame is 111 bits; stuffing adds at most 1 per 4 of 98 bits
    assert frame_bits(8) == 111 + (34 + 64 - 1) // 4
    with pytest.raises(ValueError):
        frame_bits(9)


def test_sender_counters_and_rate():
    snd = LinkSender(CODEC, base_dt_s=0.001, setpoint_rate_hz=500.0)
    assert snd.period_ticks == 2
    sent = [snd.setpoint_frames(k, NEUTRAL) for k in range(40)]
    assert [len(s) for s in sent[:4]] == [2, 0, 2, 0]
    counters = [CODEC.decode(s[0]).counter for s in sent if s]
    assert counters == [k % 16 for k in range(20)]
    assert all(CODEC.decode(s[0]).counter == CODEC.decode(s[1]).counter for s in sent if s)
    assert [CODEC.decode(snd.command_frame("park")).counter for _ in range(17)] == [k % 16 for k in range(17)]
    with pytest.raises(ConfigError, match="setpoint_rate_hz"):
        LinkSender(CODEC, base_dt_s=0.001, setpoint_rate_hz=300.0)
    with pytest.raises(ConfigError):
        LinkSender(CODEC, base_dt_s=0.001, setpoint_rate_hz=2000.0)


def _channel() -> str:
    return f"test_link_{next(_channels)}"


def test_canlink_sends_drains_counts_and_bus_load():
    ch = _channel()
    with CanLink(channel=ch) as master, CanLink(channel=ch) as platform:
        snd = LinkSender(CODEC)
        n_ticks = 500
        got = 0
        for k in range(n_ticks):
            master.send_all(snd.setpoint_frames(k, NEUTRAL), t_s=k * 1e-3)
            frames = platform.drain()
            got += len(frames)
            assert all(CODEC.decode(f).ok for f in frames)
        assert got == 2 * n_ticks
        assert master.stats.frames_sent == platform.stats.frames_received == 2 * n_ticks
        assert master.stats.send_errors == platform.stats.frames_rejected == 0
        # 2 frames of 135 bits each millisecond at 1 Mbit/s: 27 % busy
        expected = 2 * 135 / (1e6 * 1e-3)
        assert platform.bus_load(n_ticks * 1e-3) == pytest.approx(expected, rel=1e-12)
        assert master.bus_load(n_ticks * 1e-3) == pytest.approx(expected, rel=1e-12)
        assert master.stats.bits_on_wire == 2 * n_ticks * 135
        assert platform.drain() == []


def test_canlink_counts_send_errors_and_filters_ids():
    ch = _channel()
    with CanLink(channel=ch) as master, CanLink(channel=ch, rx_queue_size=1,
                                                accept_ids={CODEC.command_id}) as platform:
        frames = CODEC.encode_setpoint(NEUTRAL, 0)
        assert master.send(frames[0]) is True
        assert master.send(frames[1]) is False        # the receiver's queue (1 frame) is full
        assert master.stats.send_errors == 1 and master.stats.frames_sent == 1
        assert platform.drain() == []                 # a setpoint id is not accepted here
        assert platform.stats.frames_rejected == 1 and platform.stats.frames_received == 1
        master.send(CODEC.encode_command("engage", 0))
        assert [f.arbitration_id for f in platform.drain()] == [CODEC.command_id]


def test_canlink_bad_interface_is_a_config_error():
    with pytest.raises(ConfigError, match="interface"):
        CanLink(interface="no_such_interface", channel="x")


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_canlink_log_decodes_with_the_dbc(tmp_path, suffix):
    ch = _channel()
    path = tmp_path / f"bus{suffix}"
    snd = LinkSender(CODEC)
    with CanLink(channel=ch, log_path=path) as master, CanLink(channel=ch) as platform:
        master.send(snd.command_frame("engage"), t_s=0.0)
        for k in range(50):
            master.send_all(snd.setpoint_frames(k, [n + 1e-4 * k for n in NEUTRAL]), t_s=k * 1e-3)
            if k % 10 == 0:
                platform.send(CODEC.encode_status("engaged", (), 0, 0, 0, 0, False, k // 10), t_s=k * 1e-3)
            platform.drain()
            master.drain(t_s=k * 1e-3)
    logged = list(can.LogReader(str(path)))
    assert len(logged) == 1 + 100 + 5
    names = [CODEC.decode(m).name for m in logged]
    assert names.count("LegSetpoint123") == names.count("LegSetpoint456") == 50
    assert names.count("PlatformStatus") == 5 and names.count("Command") == 1
    assert all(CODEC.decode(m).ok for m in logged)
    sp = [CODEC.unpack_legs(m) for m in logged if m.arbitration_id == 0x110]
    assert [c for _, _, c, _ in sp] == [k % 16 for k in range(50)]
    assert abs(sp[-1][1][0] - (NEUTRAL[0] + 49e-4)) <= 0.5e-5
    assert logged[-1].timestamp == pytest.approx(0.049, abs=1e-6)


@pytest.mark.parametrize("name, channel_read_back", [("rig-20261224", 0), ("hil-7f3a123456", 0), ("vcan3", 3),
                                                      ("hil-no-digits", 0)])
def test_a_blf_log_takes_any_channel_name(tmp_path, name, channel_read_back):
    """A BLF file numbers channels in 16 bits: a channel name ending in a larger number (a lab's
    dated rig name, or a test's hex id) used to raise ``struct.error`` on the first received frame
    and fail the run; it is logged on the default channel, and a name like ``vcan3`` keeps its
    number. Both directions are in the log."""
    path = tmp_path / "bus.blf"
    snd = LinkSender(CODEC)
    with CanLink(channel=name, log_path=path) as master, CanLink(channel=name) as platform:
        for k in range(3):
            master.send_all(snd.setpoint_frames(k, NEUTRAL), t_s=k * 1e-3)
            platform.drain()
            platform.send(CODEC.encode_status("engaged", (), 0, 0, 0, 0, False, k), t_s=k * 1e-3)
            assert len(master.drain(t_s=k * 1e-3)) == 1
    logged = list(can.LogReader(str(path)))
    assert len(logged) == 3 * 3
    received = [m for m in logged if m.is_rx]
    assert [CODEC.decode(m).name for m in received] == ["PlatformStatus"] * 3
    assert {m.channel for m in received} == {channel_read_back}


def test_link_frame_deep_copy_is_a_message_with_its_own_data():
    """What python-can's virtual bus hands each receiver: equal to can.Message's own deep copy,
    field by field, and independent of the sent frame."""
    import copy

    for kwargs in ({"channel": "hil-ab-sil"}, {"channel": None, "is_rx": False}, {"channel": ("a", 1)},
                   {"is_extended_id": True, "arbitration_id": 0x1ABCDE}, {"is_remote_frame": True, "data": None},
                   {"is_fd": True, "bitrate_switch": True, "data": bytes(range(12))}):
        args = {"timestamp": 1.25, "arbitration_id": 0x110, "is_extended_id": False, "data": bytes(range(8)), **kwargs}
        frame = LinkFrame(**args)
        dup = copy.deepcopy(frame)
        ref = copy.deepcopy(can.Message(**args))
        assert type(dup) is LinkFrame and dup is not frame and dup.data is not frame.data
        for field in ("timestamp", "arbitration_id", "is_extended_id", "is_remote_frame", "is_error_frame",
                      "channel", "dlc", "data", "is_fd", "is_rx", "bitrate_switch", "error_state_indicator"):
            assert getattr(dup, field) == getattr(ref, field), field
        dup.data[0:1] = b"\xff"
        assert bytes(frame.data[:1]) != b"\xff" or args["data"] is None


def test_canlink_interoperates_with_a_plain_python_can_virtual_bus():
    ch = _channel()
    plain = can.Bus(interface="virtual", channel=ch, preserve_timestamps=True)
    try:
        with CanLink(channel=ch) as link:
            sent = CODEC.encode_setpoint(NEUTRAL, 3)[0]
            assert link.send(sent, t_s=1.5)
            got = plain.recv(timeout=1.0)
            assert got is not None and got is not sent and got.is_rx
            assert got.arbitration_id == 0x110 and bytes(got.data) == bytes(sent.data) and got.timestamp == 1.5
            plain.send(can.Message(arbitration_id=0x200, data=b"\x01" * 8, is_extended_id=False))
            back = link.drain()
            assert [m.arbitration_id for m in back] == [0x200] and back[0].is_rx
            assert link.drain() == []
    finally:
        plain.shutdown()


def test_wall_clock_stamps_replace_sim_time_once_asked_for():
    import time as _time

    import can as _can

    from hil.can import CanLink as _Link

    with _Link("virtual", "hil-wall-clock-test") as a, _Link("virtual", "hil-wall-clock-test") as b:
        msg = _can.Message(arbitration_id=0x10, data=bytes(8), is_extended_id=False)
        a.send(msg, 123.0)
        assert msg.timestamp == 123.0                 # sim time by default
        origin = _time.perf_counter()
        a.use_wall_clock(origin)
        b.use_wall_clock(origin)
        msg2 = _can.Message(arbitration_id=0x11, data=bytes(8), is_extended_id=False)
        a.send(msg2, 123.0)
        assert 0.0 <= msg2.timestamp <= _time.perf_counter() - origin
        got = b.drain(456.0)
        assert [m.arbitration_id for m in got] == [0x10, 0x11]
        assert all(0.0 <= m.timestamp <= _time.perf_counter() - origin for m in got)
