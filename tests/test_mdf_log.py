"""hil.can.mdf_log: the CAN log as an MDF4 bus-logging file, read back by asammdf and python-can."""

import can
import numpy as np
import pytest

from hil.can import LinkCodec, LinkSender
from hil.can.mdf_log import CanLogError, MdfCanLog, decode_can_mf4


def _frames(n_ticks=200):
    codec = LinkCodec()
    snd = LinkSender(codec)
    frames, legs = [], []
    for k in range(n_ticks):
        lk = [1.2 + 1e-3 * np.sin(0.05 * k + i) for i in range(6)]
        for m in snd.setpoint_frames(k, lk):
            m.timestamp = k * 1e-3                       # the bench stamps frames with sim time
            frames.append(m)
        legs.append(lk)
    cmd = snd.command_frame("park")
    cmd.timestamp = 0.1505
    frames.insert(301, cmd)
    return codec, frames, np.array(legs)


def test_mf4_can_log_decodes_with_asammdf_bus_logging_and_reads_with_python_can(tmp_path):
    codec, frames, legs = _frames()
    path = tmp_path / "can.mf4"
    log = MdfCanLog(path)
    for m in frames:
        log.on_message_received(m)
    log.stop()
    log.stop()                                            # idempotent
    assert log.frames == len(frames)
    sig = decode_can_mf4(path)                            # MDF.extract_bus_logging with the DBC
    t, leg1 = sig["LegSetpoint123.Leg1Offset"]
    np.testing.assert_allclose(t, np.arange(200) * 1e-3, atol=1e-12)     # sim time kept exactly
    # the DBC's scaling (1e-5 m per bit) against the codec's own decoding of the same frames
    ref = [codec.decode(m).values["Leg1Offset"] for m in frames if m.arbitration_id == 0x110]
    np.testing.assert_allclose(leg1, ref, atol=1e-12)
    np.testing.assert_allclose(leg1, legs[:, 0] - 1.2, atol=0.6e-5)      # quantisation of the frame
    tc, req = sig["Command.Request"]
    assert list(tc) == [pytest.approx(0.1505)] and req[0] in (b"park", "park")
    # an independent reader: python-can's MF4Reader gives back the same ids and bytes in order
    back = list(can.MF4Reader(path))
    assert [(m.arbitration_id, bytes(m.data)) for m in back] == \
        [(m.arbitration_id, bytes(m.data)) for m in sorted(frames, key=lambda m: m.timestamp)]


def test_epoch_timestamps_are_relative_to_the_first_frame(tmp_path):
    frames = [m for m in _frames(20)[1] if m.arbitration_id != 0x100]
    for m in frames:
        m.timestamp += 1.7e9
    log = MdfCanLog(tmp_path / "can.mf4")
    for m in frames:
        log.on_message_received(m)
    t, _ = log.records()
    assert t[0] == 0.0 and t[-1] == pytest.approx(0.019, abs=1e-6)


def test_bad_paths_name_the_file(tmp_path):
    with pytest.raises(CanLogError, match="DBC to attach not found"):
        MdfCanLog(tmp_path / "can.mf4", dbc=tmp_path / "nope.dbc")
    (tmp_path / "old.mf4").write_bytes(b"x")
    with pytest.raises(CanLogError, match="old.mf4: exists already"):
        MdfCanLog(tmp_path / "old.mf4")
    with pytest.raises(CanLogError, match="old.mf4: not a readable MDF"):
        decode_can_mf4(tmp_path / "old.mf4")
