"""Trace recorder: CSV + units sidecar, reproducible bytes, flushed on failure and Ctrl-C."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import HilError
from hil.cosim.master import Execution, FunctionBlock
from hil.analysis.recording import TraceError, TraceExistsError, TraceRecorder, read_trace, units_path


def _oscillator_bench(path, n_ticks, fail_at=None, interrupt_at=None, period=1, **kw):
    """A 1 Hz harmonic oscillator integrated exactly per step (rotation), recorded every tick."""
    s = {"x": 1.0, "v": 0.0}
    w = 2 * math.pi

    def step(k, t, h):
        if k == fail_at:
            raise RuntimeError("FMU said no")
        if k == interrupt_at:
            raise KeyboardInterrupt
        c, sn = math.cos(w * h), math.sin(w * h)
        s["x"], s["v"] = c * s["x"] + sn * s["v"] / w, -w * sn * s["x"] + c * s["v"]

    rec = TraceRecorder(path, [("x_m", "m", lambda: s["x"]), ("v_mps", "m/s", lambda: s["v"])],
                        period_ticks=period, **kw)
    res = Execution(0.001, [FunctionBlock("osc", 1, step)], observers=[rec]).run(n_ticks)
    return res, rec


def test_trace_round_trip_units_and_physics(tmp_path):
    path = tmp_path / "trace.csv"
    res, rec = _oscillator_bench(path, 1000, period=10)
    assert res.status == "completed"
    names, units, data = read_trace(path)
    assert names == ["time_s", "x_m", "v_mps"] and units == ["s", "m", "m/s"]
    assert data.shape == (101, 3) and rec.rows == 101
    # rows on the grid t = m * 10 ms, values after the step that reached that time
    np.testing.assert_array_equal(data[:, 0], [m * 10 * 0.001 for m in range(101)])
    np.testing.assert_allclose(data[:, 1], np.cos(2 * np.pi * data[:, 0]), atol=1e-12)
    np.testing.assert_allclose(data[:, 2], -2 * np.pi * np.sin(2 * np.pi * data[:, 0]), atol=1e-11)
    # the files read with the usual tools too
    arr = np.genfromtxt(path, delimiter=",", names=True)
    assert arr.dtype.names == ("time_s", "x_m", "v_mps") and len(arr) == 101
    assert json.loads(units_path(path).read_text()) == {"time_s": "s", "x_m": "m", "v_mps": "m/s"}
    assert units_path(path).name == "trace.units.json"


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=True, width=64), min_size=1, max_size=20))
def test_floats_read_back_bit_identical(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("t") / "trace.csv"
    it = iter(values)
    cur = {"v": 0.0}
    rec = TraceRecorder(path, [("v", "1", lambda: cur["v"])], record_initial=False)
    Execution(0.001, [FunctionBlock("feed", 1, lambda k, t, h: cur.__setitem__("v", next(it)))],
              observers=[rec]).run(len(values))
    _, _, data = read_trace(path)
    assert [float(x).hex() for x in data[:, 1]] == [float(x).hex() for x in values]


def test_two_identical_runs_give_byte_identical_files(tmp_path):
    _oscillator_bench(tmp_path / "a.csv", 500)
    _oscillator_bench(tmp_path / "b.csv", 500)
    assert (tmp_path / "a.csv").read_bytes() == (tmp_path / "b.csv").read_bytes()
    assert (tmp_path / "a.units.json").read_bytes() == (tmp_path / "b.units.json").read_bytes()


def test_failed_run_leaves_every_completed_step(tmp_path):
    path = tmp_path / "trace.csv"
    res, _ = _oscillator_bench(path, 5000, fail_at=2345, flush_every=1000)
    assert res.status == "failed" and "FMU said no" in res.reason
    _, _, data = read_trace(path)
    # initial row + ticks 0..2344 completed
    assert data.shape[0] == 1 + 2345
    assert data[-1, 0] == 2345 * 0.001


def test_interrupted_run_leaves_a_flushed_trace(tmp_path):
    path = tmp_path / "trace.csv"
    res, _ = _oscillator_bench(path, 5000, interrupt_at=777, flush_every=10_000)
    assert res.status == "interrupted"
    _, _, data = read_trace(path)
    assert data.shape[0] == 1 + 777 and data[-1, 0] == 777 * 0.001


def test_continued_run_appends(tmp_path):
    path = tmp_path / "trace.csv"
    vals = {"v": 0.0}
    rec = TraceRecorder(path, [("k", "1", lambda: vals["v"])], period_ticks=2)
    ex = Execution(0.001, [FunctionBlock("b", 1, lambda k, t, h: vals.__setitem__("v", float(k)))],
                   observers=[rec])
    ex.run(4)
    ex.run(4)
    _, _, data = read_trace(path)
    np.testing.assert_array_equal(data[:, 1], [0.0, 1.0, 3.0, 5.0, 7.0])


def test_existing_trace_is_never_overwritten_unless_told(tmp_path):
    path = tmp_path / "trace.csv"
    path.write_text("precious\n")
    with pytest.raises(TraceExistsError, match="exists") as info:
        TraceRecorder(path, [("x", "m", lambda: 0.0)])
    assert isinstance(info.value, HilError) and isinstance(info.value, FileExistsError)
    assert path.read_text() == "precious\n"
    rec = TraceRecorder(path, [("x", "m", lambda: 1.5)], overwrite=True)
    Execution(0.001, observers=[rec]).run(1)
    assert read_trace(path)[2].tolist() == [[0.0, 1.5], [0.001, 1.5]]


def test_bad_signal_definitions(tmp_path):
    p = tmp_path / "t.csv"
    with pytest.raises(TraceError, match="duplicate"):
        TraceRecorder(p, [("x", "m", float), ("x", "m", float)])
    with pytest.raises(TraceError, match="duplicate"):
        TraceRecorder(p, [("time_s", "s", float)])
    with pytest.raises(TraceError, match="unit"):
        TraceRecorder(p, [("x", "", float)])
    with pytest.raises(TraceError, match="commas"):
        TraceRecorder(p, [("a,b", "m", float)])
    with pytest.raises(TraceError, match="period_ticks"):
        TraceRecorder(p, [("x", "m", float)], period_ticks=0)


def test_read_trace_errors_name_the_file_and_line(tmp_path):
    p = tmp_path / "t.csv"
    with pytest.raises(TraceError, match="not found"):
        read_trace(p)
    p.write_text("time_s,x\n0.0,1.0\n")
    with pytest.raises(TraceError, match="sidecar not found"):
        read_trace(p)
    units_path(p).write_text(json.dumps({"time_s": "s", "x": "m"}))
    p.write_text("time_s,x\n0.0,1.0\n0.1,abc\n")
    with pytest.raises(TraceError, match=r"line 3, column 'x'.*'abc'"):
        read_trace(p)
    p.write_text("time_s,x\n0.0,1.0\n0.1\n")
    with pytest.raises(TraceError, match="line 3: expected 2 fields, found 1"):
        read_trace(p)
    p.write_text("time_s,y\n")
    with pytest.raises(TraceError, match="do not match"):
        read_trace(p)
    p.write_text("time_s,x\n")
    names, units, data = read_trace(p)
    assert data.shape == (0, 2) and units == ["s", "m"]


def test_read_trace_takes_a_bom_crlf_copy_and_stops_at_the_last_complete_row(tmp_path):
    res, rec = _oscillator_bench(tmp_path / "t.csv", 50)
    names, units, data = read_trace(tmp_path / "t.csv")
    raw = (tmp_path / "t.csv").read_bytes()
    copy = tmp_path / "c.csv"
    units_path(copy).write_bytes(units_path(tmp_path / "t.csv").read_bytes())
    copy.write_bytes(b"\xef\xbb\xbf" + raw.replace(b"\n", b"\r\n"))     # a spreadsheet's save
    assert np.array_equal(read_trace(copy)[2], data)
    cut = raw[:raw.rindex(b"\n", 0, len(raw) - 1) + 6]                        # the last row cut mid-number
    copy.write_bytes(cut)
    assert np.array_equal(read_trace(copy)[2], data[:-1])
    copy.write_bytes("time_s,x_m,v_mps\n0.0,1.0,0.0\n0.001,0.5µ,0.0\n".encode())
    with pytest.raises(TraceError, match=r"line 3, column 'x_m'"):
        read_trace(copy)
    copy.write_bytes(b"time_s,x_m,x_m\n")
    with pytest.raises(TraceError, match=r"in the sidecar only: 'v_mps'; repeated in the header: 'x_m'"):
        read_trace(copy)


def test_group_signals_write_the_same_file_as_single_getters(tmp_path):
    """A group getter (one call per row for several columns) gives the byte-identical trace;
    numpy scalars are recorded as floats."""
    s = {"x": 1.0, "v": np.float64(0.25)}

    def step(k, t, h):
        s["x"], s["v"] = s["x"] * 0.999 + 1e-3 * k, np.float64(s["v"] * 1.001)

    files = []
    for grouped in (False, True):
        path = tmp_path / f"trace-{grouped}.csv"
        sig = ([(("x_m", "v_mps"), ("m", "m/s"), lambda: [s["x"], s["v"]])] if grouped else
               [("x_m", "m", lambda: s["x"]), ("v_mps", "m/s", lambda: s["v"])])
        rec = TraceRecorder(path, sig, period_ticks=3, flush_every=4, capacity=2)   # grows, flushes often
        s.update(x=1.0, v=np.float64(0.25))
        assert Execution(0.001, [FunctionBlock("f", 1, step)], observers=[rec]).run(50).status == "completed"
        files.append(path.read_bytes())
    assert files[0] == files[1]
    names, units, data = read_trace(tmp_path / "trace-True.csv")
    assert names == ["time_s", "x_m", "v_mps"] and units == ["s", "m", "m/s"] and data.shape == (17, 3)


def test_derived_columns_are_filled_per_chunk_before_writing(tmp_path):
    """``derive`` sees each chunk once, in order, and what it writes is what the file holds."""
    chunks = []

    def derive(block, a, b):
        chunks.append((a, b))
        block[a:b, 2] = 2.0 * block[a:b, 1]          # a column computed from a recorded one

    cur = {"k": 0.0}
    rec = TraceRecorder(tmp_path / "trace.csv", [("k", "1", lambda: cur["k"]), ("twice_k", "1", lambda: 0.0)],
                        flush_every=4, derive=derive)
    ex = Execution(0.001, [FunctionBlock("f", 1, lambda k, t, h: cur.update(k=float(k)))], observers=[rec])
    assert ex.run(10).status == "completed"
    _, _, data = read_trace(tmp_path / "trace.csv")
    assert chunks == [(0, 4), (4, 8), (8, 11)]
    np.testing.assert_array_equal(data[:, 2], 2.0 * data[:, 1])
    np.testing.assert_array_equal(rec.data, data)


def test_bad_group_definitions(tmp_path):
    with pytest.raises(TraceError, match="2 names but 1 units"):
        TraceRecorder(tmp_path / "t.csv", [(("a", "b"), ("m",), lambda: [0.0, 0.0])])
    with pytest.raises(TraceError, match="capacity"):
        TraceRecorder(tmp_path / "t.csv", [("a", "m", float)], capacity=0)


@pytest.mark.skipif(not __import__("os").path.exists("/proc/self/smaps"), reason="needs Linux /proc")
def test_commit_memory_makes_the_preallocated_block_resident_before_the_run(tmp_path):
    """A real-time run must not take a page fault (a 2 MiB huge-page zeroing) inside a tick:
    after commit_memory the block's own mapping is resident, before any row is recorded (its
    resident size read from /proc/self/smaps, whatever else the process holds)."""

    def resident_of(address: int, size: int) -> int:
        """Resident bytes of the mappings that overlap [address, address + size)."""
        rss, inside = 0, False
        with open("/proc/self/smaps") as fh:
            for line in fh:
                head = line.split()[0]
                if "-" in head and not head.endswith(":"):
                    lo, hi = (int(x, 16) for x in head.split("-"))
                    inside = lo < address + size and address < hi
                elif inside and head == "Rss:":
                    rss += int(line.split()[1]) * 1024
        return rss

    rec = TraceRecorder(tmp_path / "t.csv", [("x", "m", lambda: 0.0)], capacity=4_000_000)   # 64 MB
    size = rec._block.nbytes
    rec.commit_memory()
    assert resident_of(rec._block.ctypes.data, size) > 0.9 * size
    assert rec.rows == 0 and not rec._block.any()
