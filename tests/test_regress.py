"""hil.analysis.regress: grid and tube comparison of traces, tolerance files, exit codes, JUnit XML."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil.errors import ConfigError
from hil.analysis.regress import RegressError, Tolerances, Trace, compare_traces, load_tolerances
from hil.cli.regress import main

REPO = Path(__file__).resolve().parents[1]
GOLDEN = REPO / "tests" / "golden"
TOLERANCES = GOLDEN / "tolerances.toml"
SMOOTH = "platform_pitch_rad"       # a continuous signal that moves (tilt coordination)


def write_trace(path: Path, names, units, data) -> Path:
    """Write a trace in the recorder's format (repr floats, units sidecar)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    lines = [",".join(names)] + [",".join(repr(float(v)) for v in row) for row in np.asarray(data)]
    path.write_text("\n".join(lines) + "\n")
    path.with_name(path.stem + ".units.json").write_text(json.dumps(dict(zip(names, units))))
    return path


def cli(*args) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "hil", "regress", *map(str, args)], capture_output=True,
                          text=True, timeout=120)


#: Base data of the synthetic changes: a committed golden (3 s at 33 Hz), so these tests do not
#: depend on today's cueing tuning; only test_rerun_passes runs the bench.
REF = GOLDEN / "accel_brake_washout.csv"


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """Two bench runs of the same short config (telemetry replay, washout, 0.5 s at 100 Hz)."""
    import hil.analysis.report
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config

    base = tmp_path_factory.mktemp("runs")
    mp = pytest.MonkeyPatch()
    mp.setattr(hil.analysis.report, "write_report", lambda run_dir: None)   # the trace is what we compare
    try:
        out = []
        for k in range(2):
            cfg = load_bench_config(GOLDEN / "telemetry_replay_washout.toml",
                                    ["run.duration_s=0.5", "run.record_period_s=0.01"])
            run_dir, summary = run_bench(cfg, base / f"run{k}")
            assert summary["status"] == "completed", summary["reason"]
            out.append(run_dir / "trace.csv")
    finally:
        mp.undo()
    return out


@pytest.fixture(scope="module")
def golden_trace():
    from hil.analysis.recording import read_trace
    names, units, data = read_trace(REF)
    assert data.shape[0] == 101
    return Trace(names, units, data, str(REF))


def modified(tmp_path: Path, tr: Trace, name: str, data: np.ndarray, names=None) -> Path:
    return write_trace(tmp_path / f"{name}.csv", names or tr.names, tr.units if names is None else
                       [dict(zip(tr.names, tr.units))[n] for n in names], data)


@pytest.mark.slow   # bench runs
def test_rerun_passes(runs):
    p = cli(runs[1], runs[0], "--tolerances", TOLERANCES)
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("PASS") and "ignored" not in p.stdout
    # the trace holds no wall-clock value: two identical runs agree exactly, signal by signal
    res = compare_traces(runs[1], runs[0], Tolerances(signals={"*": (0.0, 0.0)}))
    assert res.passed and not res.failures


def test_one_step_shift_fails(tmp_path, golden_trace):
    tr = golden_trace
    data = tr.data.copy()
    data[1:, 1:] = tr.data[:-1, 1:]                 # values one sample late, same time column
    path = modified(tmp_path, tr, "shifted", data)
    p = cli(path, REF, "--tolerances", TOLERANCES)
    assert p.returncode == 1, p.stdout + p.stderr
    assert "FAIL" in p.stdout and SMOOTH in p.stdout
    res = compare_traces(path, REF, TOLERANCES)
    k = tr.names.index(SMOOTH)
    f = next(f for f in res.failures if f.name == SMOOTH)
    steps = np.abs(np.diff(tr.data[:, k]))
    # worst deviation of a one-sample delay = the largest one-sample change of the signal
    assert f.worst_deviation == pytest.approx(steps.max(), rel=1e-12)
    assert f.time_s == tr.data[f.index, 0]


@pytest.mark.parametrize("kind", ["additive", "gain"])
def test_one_percent_offset_in_one_signal_fails(tmp_path, golden_trace, kind):
    tr = golden_trace
    k = tr.names.index(SMOOTH)
    data = tr.data.copy()
    r = tr.data[:, k]
    data[:, k] = r + 0.01 * np.ptp(r) if kind == "additive" else 1.01 * r
    path = modified(tmp_path, tr, kind, data)
    p = cli(path, REF, "--tolerances", TOLERANCES)
    assert p.returncode == 1 and SMOOTH in p.stdout
    res = compare_traces(path, REF, TOLERANCES)
    assert [f.name for f in res.failures] == [SMOOTH]
    f = res.failures[0]
    expected = 0.01 * np.ptp(r) if kind == "additive" else 0.01 * np.abs(r).max()
    assert f.worst_deviation == pytest.approx(expected, rel=1e-9)
    assert f.tolerance == pytest.approx(1e-6 + 1e-6 * abs(f.golden_value))      # unit "rad" row
    # the same change passes when that signal is ignored or the tolerance is loosened
    assert main([str(path), str(REF), "--ignore", SMOOTH]) == 0
    assert compare_traces(path, REF, Tolerances(signals={"platform_*_rad": (0.02 * np.ptp(r), 0.0)})).passed


def test_where_and_when(tmp_path, golden_trace):
    tr = golden_trace
    k = tr.names.index("platform_x_m")
    data = tr.data.copy()
    data[57, k] += 3e-6
    data[80, k] += 2e-6
    res = compare_traces(modified(tmp_path, tr, "blip", data), tr)
    (f,) = res.failures
    assert (f.index, f.time_s, f.n_failed, f.first_time_s) == (57, tr.data[57, 0], 2, tr.data[57, 0])
    assert f.worst_deviation == pytest.approx(3e-6, rel=1e-6) and f.unit == "m"
    table = res.table()
    assert "platform_x_m" in table and "2/101" in table and f"{tr.data[57, 0]:.2f}" in table


def test_missing_signal_exit_2_names_it(tmp_path, golden_trace):
    tr = golden_trace
    keep = [n for n in tr.names if n != "leg3_len_m"]
    path = modified(tmp_path, tr, "missing", tr.data[:, [tr.names.index(n) for n in keep]], names=keep)
    p = cli(path, REF)
    assert p.returncode == 2 and "leg3_len_m" in p.stderr and "missing" in p.stderr
    assert main([str(path), str(REF), "--ignore", "leg3_len_m"]) == 0


@pytest.mark.slow   # bench runs
def test_golden_from_another_config_exit_2(runs):
    # same scenario recorded at 50 Hz: the sample period differs
    p = cli(runs[0], GOLDEN / "telemetry_replay_washout.csv")
    assert p.returncode == 2 and "sample period" in p.stderr and "0.03 s (33.3333 Hz)" in p.stderr
    # ... and says where the run's config.toml and the golden's NAME.toml differ
    assert "configs differ" in p.stderr and "run.record_period_s: 0.01 vs 0.03" in p.stderr
    # a driven scenario has the driver and vehicle signals the telemetry replay lacks
    p = cli(GOLDEN / "telemetry_replay_washout.csv", REF, "--tube")
    assert p.returncode == 2 and "different signals" in p.stderr and "steering_wheel_angle_rad" in p.stderr
    assert "run.scenario: 'telemetry_replay' vs 'accel_brake'" in p.stderr


def test_time_base_and_unreadable_exit_2(tmp_path, golden_trace):
    tr = golden_trace
    short = modified(tmp_path, tr, "short", tr.data[:-3])
    with pytest.raises(RegressError, match="different time base"):
        compare_traces(short, REF)
    with pytest.raises(RegressError, match="different time span"):
        compare_traces(short, REF, mode="tube")
    bad = tmp_path / "bad.csv"
    bad.write_text("time_s,x\n0.0,oops\n")
    bad.with_name("bad.units.json").write_text('{"time_s": "s", "x": "m"}')
    p = cli(bad, REF)
    assert p.returncode == 2 and str(bad) in p.stderr and "oops" in p.stderr
    assert main([str(tmp_path / "nope.csv"), str(REF)]) == 2


def test_junit_xml_counts_failures(tmp_path, golden_trace):
    tr = golden_trace
    data = tr.data.copy()
    for name in (SMOOTH, "leg2_len_m"):
        data[:, tr.names.index(name)] *= 1.01
    path = modified(tmp_path, tr, "two", data)
    xml = tmp_path / "junit.xml"
    assert main([str(path), str(REF), "--tolerances", str(TOLERANCES), "--junit", str(xml)]) == 1
    suite = ET.parse(xml).getroot()
    assert suite.tag == "testsuite" and suite.get("failures") == "2"
    cases = suite.findall("testcase")
    failed = sorted(c.get("name") for c in cases if c.find("failure") is not None)
    assert failed == sorted([SMOOTH, "leg2_len_m"])
    assert int(suite.get("tests")) == len(cases) == len(tr.names) - 1
    assert [c.get("name") for c in cases if c.find("skipped") is not None] == []


def test_discrete_signals_compare_exactly(tmp_path, golden_trace):
    tr = golden_trace
    data = tr.data.copy()
    data[40, tr.names.index("node_state")] += 1e-9           # far below any continuous tolerance
    res = compare_traces(modified(tmp_path, tr, "disc", data), tr)
    assert [(f.name, f.kind) for f in res.failures] == [("node_state", "exact")]
    # unit "1" with integer data is discrete; with fractional data (a pedal) it is continuous
    t = np.arange(5) * 0.01
    ref = Trace(["time_s", "gear", "pedal"], ["s", "1", "1"], np.column_stack([t, [1, 1, 2, 2, 3], t * 7.3]))
    test = Trace(ref.names, ref.units, ref.data + [0.0, 1e-9, 1e-9])
    assert [f.name for f in compare_traces(test, ref).failures] == ["gear"]
    assert compare_traces(test, ref, Tolerances(signals={"gear": (1e-6, None)})).passed


def test_nan_in_test_only_fails(golden_trace):
    tr = golden_trace
    data = tr.data.copy()
    data[10, tr.names.index("platform_y_m")] = np.nan
    res = compare_traces(Trace(tr.names, tr.units, data), tr)
    (f,) = res.failures
    assert f.name == "platform_y_m" and f.index == 10 and f.worst_deviation == np.inf
    assert compare_traces(Trace(tr.names, tr.units, data), Trace(tr.names, tr.units, data)).passed


# ------------------------------------------------------------------------------------------ tube mode
def _resample(tr: Trace, t_new: np.ndarray, discrete: set[str]) -> np.ndarray:
    t = tr.data[:, 0]
    cols = [t_new]
    for k, n in enumerate(tr.names[1:], 1):
        if n in discrete:     # zero-order hold keeps integer states integer
            cols.append(tr.data[np.searchsorted(t, t_new + 1e-12, side="right") - 1, k])
        else:
            cols.append(np.interp(t_new, t, tr.data[:, k]))
    return np.column_stack(cols)


def test_tube_passes_resampled_identical_trace(tmp_path, golden_trace):
    tr = golden_trace
    t = tr.data[:, 0]
    t_new = np.concatenate([[t[0]], np.arange(t[0] + 0.0037, t[-1], 0.0071), [t[-1]]])   # ~141 Hz, off-grid
    path = modified(tmp_path, tr, "resampled", _resample(tr, t_new, {"node_state", "platform_limit_flags"}))
    assert cli(path, REF, "--tolerances", TOLERANCES, "--tube").returncode == 0
    with pytest.raises(RegressError, match="sample period"):
        compare_traces(path, REF)                        # grid mode refuses another time base


def test_tube_catches_one_step_shift_and_one_percent_offset(tmp_path, golden_trace):
    tr = golden_trace
    k = tr.names.index(SMOOTH)
    shifted = tr.data.copy()
    shifted[1:, 1:] = tr.data[:-1, 1:]
    p = cli(modified(tmp_path, tr, "shift", shifted), REF, "--tolerances", TOLERANCES, "--tube")
    assert p.returncode == 1 and SMOOTH in p.stdout
    offset = tr.data.copy()
    offset[:, k] += 0.01 * np.ptp(tr.data[:, k])
    res = compare_traces(modified(tmp_path, tr, "off", offset), REF, TOLERANCES, mode="tube")
    assert [f.name for f in res.failures] == [SMOOTH]
    assert res.failures[0].tolerance == pytest.approx(0.002 * np.ptp(tr.data[:, k]))
    assert res.failures[0].worst_deviation == pytest.approx(0.01 * np.ptp(tr.data[:, k]), rel=1e-9)


def _sine(t, shift=0.0, offset=0.0):
    return Trace(["time_s", "roll_rad"], ["s", "rad"], np.column_stack([t, np.cos(np.pi * (t - shift)) + offset]))


def test_tube_analytic_sine():
    """0.5 Hz unit cosine at 100 Hz (zero slope at both ends): dt = 5 ms, dy = 0.004. A 10 ms delay deviates by at most
    |r'| (h - dt) = pi * 0.005 = 0.0157 > dy; a 1 % offset (0.02) > dy; a 2 ms delay, inside
    dt, passes; a 0.1 % offset (0.002) passes."""
    t = np.arange(301) * 0.01
    ref = _sine(t)
    res = compare_traces(_sine(t, shift=0.01), ref, mode="tube")
    (f,) = res.failures
    assert f.tolerance == pytest.approx(0.004, rel=1e-3)
    assert f.worst_deviation == pytest.approx(np.pi * 0.005, rel=0.01)
    assert not compare_traces(_sine(t, offset=0.02), ref, mode="tube").passed
    assert compare_traces(_sine(t, shift=0.002), ref, mode="tube").passed
    assert compare_traces(_sine(t, offset=0.002), ref, mode="tube").passed
    # the same delay passes a tube twice as wide as the delay (fmpy-like looseness is opt-in only)
    assert compare_traces(_sine(t, shift=0.01), ref, Tolerances(tube_dt_s=0.02), mode="tube").passed


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.lists(st.floats(-5, 5, allow_nan=False), min_size=4, max_size=40),
       st.lists(st.floats(0, 1), min_size=1, max_size=60))
def test_tube_contains_any_linear_resampling(values, fractions):
    """Identity: points of the reference's own piecewise-linear interpolant are always in its tube."""
    t = np.arange(len(values)) * 0.02
    ref = Trace(["time_s", "y_m"], ["s", "m"], np.column_stack([t, values]))
    t_new = np.unique(np.concatenate([[0.0, t[-1]], np.asarray(fractions) * t[-1]]))
    test = Trace(ref.names, ref.units, np.column_stack([t_new, np.interp(t_new, t, values)]))
    assert compare_traces(test, ref, mode="tube").passed


# ---------------------------------------------------------------------------------------- tolerances
def test_tolerance_file_precedence(tmp_path):
    f = tmp_path / "tol.toml"
    f.write_text('[units."m/s2"]\natol = 0.5\n[signals."leg*_acc_mps2"]\natol = 1e-3\n'
                 '[signals.leg1_acc_mps2]\nrtol = 0.1\n[ignore]\nsignals = ["felt_*"]\n'
                 '[discrete]\nsignals = ["mode_flag"]\n[tube]\ndt_s = 0.004\n')
    tol = load_tolerances(f)
    assert tol.tolerance("leg1_acc_mps2", "m/s2") == (0.5, 0.1)          # exact name over the glob
    assert tol.tolerance("leg2_acc_mps2", "m/s2") == (1e-3, 1e-6)        # glob over the unit row
    assert tol.tolerance("platform_f_x_mps2", "m/s2") == (0.5, 1e-6)     # [units] over the table
    assert tol.tolerance("x_m", "m") == (1e-6, 1e-6) and tol.tolerance("x", "furlong") == (1e-6, 1e-6)
    assert tol.with_overrides(atol=2.0).tolerance("leg1_acc_mps2", "m/s2") == (2.0, 0.1)   # flag wins
    assert tol.is_ignored("felt_vehicle_f_x_mps2") and tol.is_ignored("cueing_solve_ms")
    assert not Tolerances(signals={"cueing_solve_ms": (1.0, 0.0)}).is_ignored("cueing_solve_ms")
    assert tol.is_discrete("mode_flag", "m", np.array([0.5])) and tol.tube_dt_s == 0.004


@pytest.mark.parametrize("text, match", [
    ("[signal.x]\natol = 1\n", r"signal: unknown table \(did you mean 'signals'\?\)"),
    ("[signals.x]\natl = 1\n", r"signals\.x\.atl: unknown key \(did you mean 'atol'\?\)"),
    ("[signals.x]\natol = -1\n", r"signals\.x\.atol: expected a number from 0 to 1000, found -1"),
    ("[ignore]\nsignals = 'x'\n", r"ignore\.signals: expected a list"),
    ("[tube]\ndt = 0.1\n", r"tube\.dt: unknown key \(did you mean 'dt_s'\?\)"),
])
def test_bad_tolerance_file_names_file_and_key(tmp_path, text, match):
    f = tmp_path / "tol.toml"
    f.write_text(text)
    with pytest.raises(ConfigError, match=match) as exc:
        load_tolerances(f)
    assert str(f) in str(exc.value)


def test_bad_tolerance_file_exit_2(tmp_path, capsys):
    f = tmp_path / "tol.toml"
    f.write_text("[signals.x]\natol = 'big'\n")
    assert main([str(REF), str(REF), "--tolerances", str(f)]) == 2
    assert "signals.x.atol" in capsys.readouterr().err


# ------------------------------------------------------------------------------------- MDF4 traces
@pytest.mark.slow   # bench runs
def test_mf4_trace_has_every_signal_and_unit_and_passes_against_its_csv(tmp_path, runs):
    import asammdf
    from hil.analysis.mdf import read_trace_mf4, write_trace_mf4
    from hil.analysis.recording import read_trace

    names, units, data = read_trace(runs[0])
    meta = {"config_hash": "0123abcd", "versions": {"hil": "0.1.0", "asammdf": asammdf.__version__}}
    mf4 = write_trace_mf4(tmp_path / "trace.mf4", names, units, data, meta)
    mdf = asammdf.MDF(mf4)               # a plain asammdf user sees every signal with its unit
    try:
        for n, u, k in zip(names[1:], units[1:], range(1, len(names))):
            sig = mdf.get(n)
            assert sig.unit == u
            np.testing.assert_array_equal(sig.samples, data[:, k])
            np.testing.assert_array_equal(sig.timestamps, data[:, 0])
        assert "0123abcd" in mdf.header.comment
    finally:
        mdf.close()
    back = read_trace_mf4(mf4, with_metadata=True)
    assert back.names == names and back.units == units and back.written_by_hil
    assert np.array_equal(back.data, data)                              # float64: bit-identical
    assert back.metadata == meta
    # hil regress reads .mf4 on either side, against the CSV of the same run and the rerun
    for a, b in ((mf4, runs[0]), (runs[0], mf4), (mf4, runs[1])):
        p = cli(a, b, "--tolerances", TOLERANCES)
        assert p.returncode == 0, p.stdout + p.stderr
    from hil.analysis.recording import TraceError
    with pytest.raises(TraceError, match="exists already"):
        write_trace_mf4(mf4, names, units, data)


@pytest.mark.slow   # CLI processes
def test_mf4_shift_fails_and_bad_file_exit_2(tmp_path, golden_trace):
    from hil.analysis.mdf import write_trace_mf4

    tr = golden_trace
    shifted = tr.data.copy()
    shifted[1:, 1:] = tr.data[:-1, 1:]
    mf4 = write_trace_mf4(tmp_path / "shift.mf4", tr.names, tr.units, shifted)
    res = compare_traces(mf4, REF, TOLERANCES)
    assert SMOOTH in [f.name for f in res.failures]
    junk = tmp_path / "junk.mf4"
    junk.write_bytes(b"not an MDF file at all" * 10)
    p = cli(junk, REF)
    assert p.returncode == 2 and "junk.mf4" in p.stderr and "MDF" in p.stderr
    from hil.analysis.recording import TraceError
    with pytest.raises(TraceError, match="first column 'time_s'"):
        write_trace_mf4(tmp_path / "x.mf4", ["t", "y_m"], ["s", "m"], np.zeros((2, 2)))


# ---------------------------------------------------------------------------------- foreign traces
#: The signals another simulator would export: a subset of the golden's, a few hundred columns less.
FOREIGN = ("platform_x_m", "platform_pitch_rad", "platform_roll_rad", "leg1_len_m", "felt_vehicle_f_x_mps2",
           "felt_platform_f_x_mps2", "speed_mps")


def write_fmusim_csv(path: Path, tr: Trace, data: np.ndarray, cols=FOREIGN) -> Path:
    """As the Reference FMUs' fmusim (and fmpy's write_csv) write results: a quoted header whose
    first column is "time", %.16g numbers, no units anywhere."""
    k = [tr.names.index(c) for c in cols]
    lines = [",".join(f'"{n}"' for n in ("time", *cols))]
    lines += [",".join(f"{v:.16g}" for v in row) for row in data[:, [0, *k]]]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_dymola_csv(path: Path, tr: Trace, data: np.ndarray) -> Path:
    """As Dymola's 'Export result as CSV': quoted "Time" first, Modelica names with dots (no unit
    suffix), the pitch angle in degrees, %.10E numbers, CRLF line ends, and an event row written
    twice (before and after) at the same time."""
    kx, kr, kp = (tr.names.index(n) for n in ("platform_x_m", "platform_roll_rad", "platform_pitch_rad"))
    head = '"Time","platform.body.r_0[1]","platform.body.roll","platform.body.pitch"'
    rows = [[r[0], r[kx], r[kr], np.degrees(r[kp])] for r in data]
    rows.insert(40, list(rows[39]))                 # the event: time 39 again
    lines = [head] + [",".join(f"{v:.10E}" for v in row) for row in rows]
    path.write_bytes(("\r\n".join(lines) + "\r\n").encode())
    return path


@pytest.mark.slow   # CLI processes
def test_fmusim_csv_without_sidecar_passes_and_catches_shift_and_offset(tmp_path, golden_trace):
    tr = golden_trace
    same = write_fmusim_csv(tmp_path / "fmusim.csv", tr, tr.data)
    assert not same.with_name("fmusim.units.json").exists()
    # the golden's other signals are missing: an error naming them, unless --common says so
    p = cli(same, REF, "--tube")
    assert p.returncode == 2 and "golden signals missing from" in p.stderr and "steering_wheel_angle_rad" in p.stderr
    assert "--common" in p.stderr
    p = cli(same, REF, "--tube", "--common")
    assert p.returncode == 0, p.stdout + p.stderr
    assert p.stdout.startswith("PASS") and f"{len(FOREIGN)} signals" in p.stdout
    assert "not compared (--common)" in p.stdout      # the golden's other signals, listed
    # a one-step shift and a 1 % offset of one signal are flagged, naming the signal
    shifted = tr.data.copy()
    shifted[1:, 1:] = tr.data[:-1, 1:]
    p = cli(write_fmusim_csv(tmp_path / "shift.csv", tr, shifted), REF, "--tube", "--common")
    assert p.returncode == 1 and SMOOTH in p.stdout
    k = tr.names.index(SMOOTH)
    off = tr.data.copy()
    off[:, k] *= 1.01
    res = compare_traces(write_fmusim_csv(tmp_path / "off.csv", tr, off), REF, mode="tube", common=True)
    assert [f.name for f in res.failures] == [SMOOTH]
    assert res.failures[0].worst_deviation == pytest.approx(0.01 * np.abs(tr.data[:, k]).max(), rel=1e-6)


@pytest.mark.slow   # CLI processes
def test_dymola_csv_with_map_and_units_conversion(tmp_path, golden_trace):
    tr = golden_trace
    path = write_dymola_csv(tmp_path / "dymola.csv", tr, tr.data)
    mapping = tmp_path / "map.toml"
    mapping.write_text('platform_x_m = "platform.body.r_0[1]"\n'
                       'platform_pitch_rad = "platform.body.pitch"\n'
                       'platform_roll_rad = {variable = "platform.body.roll", unit = "rad"}\n')
    units = tmp_path / "units.toml"
    units.write_text('"platform.body.r_0[1]" = "m"\n"platform.body.pitch" = "deg"\n')
    p = cli(path, REF, "--tube", "--common", "--map", mapping, "--units", units)
    assert p.returncode == 0, p.stdout + p.stderr
    assert "3 signals" in p.stdout and "Time" in p.stdout and "dropped" in p.stdout
    # the degrees really were converted: a file claiming radians fails on the roll only
    units.write_text('"platform.body.r_0[1]" = "m"\n"platform.body.pitch" = "rad"\n')
    res = compare_traces(path, REF, mode="tube", units=units, mapping=mapping, common=True)
    assert [f.name for f in res.failures] == ["platform_pitch_rad"]
    # an explicit scale in the map does the same job as the unit
    res = compare_traces(path, REF, mode="tube", common=True, mapping={
        "platform_pitch_rad": {"variable": "platform.body.pitch", "scale": np.pi / 180},
        "platform_x_m": {"variable": "platform.body.r_0[1]", "unit": "m"}})
    assert res.passed and res.compared == ["platform_x_m", "platform_pitch_rad"]
    # 1 % offset in the Dymola file's x, in grid-independent tube mode
    off = tr.data.copy()
    off[:, tr.names.index("platform_x_m")] += 0.01 * np.ptp(tr.data[:, tr.names.index("platform_x_m")])
    res = compare_traces(write_dymola_csv(tmp_path / "off.csv", tr, off), REF, mode="tube",
                         units={"platform.body.pitch": "deg", "platform.body.r_0[1]": "m"}, mapping=mapping,
                         common=True)
    assert [f.name for f in res.failures] == ["platform_x_m"]


@pytest.mark.parametrize("time_name", ["time", "t", "Time"])
def test_time_column_names_and_position(tmp_path, time_name):
    t = np.arange(101) * 0.01
    y = np.sin(2 * np.pi * t)
    ref = Trace(["time_s", "roll_rad"], ["s", "rad"], np.column_stack([t, y]))
    path = tmp_path / "f.csv"
    path.write_text(f"roll_rad,{time_name}\n" + "".join(f"{b:.17g},{a:.17g}\n" for a, b in zip(t, y)))
    res = compare_traces(path, ref, mode="tube")
    assert res.passed and res.compared == ["roll_rad"] and res.n_samples == 101
    # on a finer, shifted grid (another tool's step) the tube still holds
    t2 = np.arange(0, 1.0 + 1e-9, 0.004)
    path.write_text("time,roll_rad\n" + "".join(f"{a:.17g},{b:.17g}\n" for a, b in zip(t2, np.sin(2 * np.pi * t2))))
    assert compare_traces(path, ref, mode="tube").passed


@pytest.mark.slow   # six CLI processes
def test_foreign_csv_errors_name_file_and_column(tmp_path, golden_trace):
    tr = golden_trace
    no_time = tmp_path / "nt.csv"
    no_time.write_text("clock,platform_x_m\n0,0\n")
    p = cli(no_time, REF, "--tube")
    assert p.returncode == 2 and "nt.csv" in p.stderr and "no time column" in p.stderr and "Time" in p.stderr
    unitless = tmp_path / "ul.csv"
    unitless.write_text("time,platform.x\n" + "".join(f"{r[0]:.17g},{r[1]:.17g}\n" for r in tr.data[:, [0, tr.names.index("platform_x_m")]]))
    p = cli(unitless, REF, "--tube", "--map", _toml(tmp_path, 'platform_x_m = "platform.x"\n'))
    assert p.returncode == 2 and "'platform.x' has no unit" in p.stderr and "--units" in p.stderr
    p = cli(unitless, REF, "--tube", "--map", _toml(tmp_path, 'platform_x_m = "platform.y"\n'))
    assert p.returncode == 2 and "map.platform_x_m" in p.stderr and "no column 'platform.y'" in p.stderr \
        and "platform.x" in p.stderr                     # the near miss
    p = cli(unitless, REF, "--tube", "--map", _toml(tmp_path, 'platform_xx_m = "platform.x"\n'))
    assert p.returncode == 2 and "map.platform_xx_m" in p.stderr and "platform_x_m" in p.stderr
    p = cli(unitless, REF, "--tube", "--map", _toml(tmp_path, 'platform_x_m = {variable = "platform.x", '
                                                               'unit = "deg"}\n'))
    assert p.returncode == 2 and "'deg'" in p.stderr and "'m'" in p.stderr and "different dimensions" in p.stderr
    p = cli(unitless, REF, "--tube")
    assert p.returncode == 2 and "no column of the golden" in p.stderr and "--map" in p.stderr


def _toml(tmp_path: Path, text: str) -> Path:
    f = tmp_path / "m.toml"
    f.write_text(text)
    return f


# ------------------------------------------------------------------- entries that match nothing, magnitudes
TELEMETRY_GOLDEN = GOLDEN / "telemetry_replay_washout.csv"    # no driver or vehicle-state columns
TIME_S = "time_s"


@pytest.mark.parametrize("text, key, found, near", [
    ("[signals.platform_xx_m]\natol = 1.0\n", "signals.platform_xx_m", "'platform_xx_m'", "platform_x_m"),
    ('[signals."nothing_matches_*"]\natol = 1.0\n', "signals.nothing_matches_*", "'nothing_matches_*'", None),
    ('[ignore]\nsignals = ["platform_xx_m"]\n', "ignore.signals", "'platform_xx_m'", "platform_x_m"),
    ('[ignore]\nsignals = ["felt_vehcle_*"]\n', "ignore.signals", "'felt_vehcle_*'", None),
    ('[discrete]\nsignals = ["nosuch"]\n', "discrete.signals", "'nosuch'", None),
    ('[discrete]\nsignals = ["node_stat"]\n', "discrete.signals", "'node_stat'", "node_state"),
    ('[units."furlong"]\natol = 1.0\n', "units.furlong", "'furlong'", None),
    ('[units."m/s^2"]\natol = 1.0\n', "units.m/s^2", "'m/s^2'", "m/s2"),
    ('[ignore]\nsignals = ["time_s"]\n', "ignore.signals", "'time_s', the time base", None),
    ('[ignore]\nsignals = ["platform_x_m"]\n[discrete]\nsignals = ["platform_*_m"]\n', "discrete.signals",
     "'platform_x_m' under both", None),
])
def test_a_tolerance_entry_that_matches_nothing_is_an_error_naming_file_key_and_entry(
        tmp_path, capsys, text, key, found, near):
    f = tmp_path / "tol.toml"
    f.write_text(text)
    tol = load_tolerances(f)                             # well-formed: only the golden can refuse it
    with pytest.raises(ConfigError) as exc:
        compare_traces(REF, REF, tol)
    msg = str(exc.value)
    assert msg.startswith(f"{f}: {key}: ") and found in msg and "\n" not in msg, msg
    if near:
        assert f"(did you mean '{near}'?)" in msg, msg
    assert main([str(REF), str(REF), "--tolerances", str(f)]) == 2
    assert capsys.readouterr().err.count("\n") == 1


def test_an_ignore_option_that_matches_nothing_is_an_error(capsys):
    for arg, found in (("nosuch", "'nosuch'"), ("platform_xx_m", "did you mean 'platform_x_m'"),
                       ("time_s", "the time base")):
        assert main([str(REF), str(REF), "--ignore", arg]) == 2
        err = capsys.readouterr().err
        assert err.startswith("hil regress: error: --ignore: ") and found in err and err.count("\n") == 1, err
    # the command line names this comparison: a column of the trace schema the golden lacks is refused
    with pytest.raises(ConfigError, match=r"--ignore: .*telemetry_replay_washout\.csv, found 'steering_\*'"):
        compare_traces(TELEMETRY_GOLDEN, TELEMETRY_GOLDEN, Tolerances().with_overrides(ignore=["steering_*"]))


def test_a_shared_tolerance_file_loads_against_every_golden(tmp_path):
    """A file's entries may name trace-schema columns a golden lacks (a file shared by goldens
    with and without the driver's, the drives' or the wall clock's columns)."""
    for golden in sorted(GOLDEN.glob("*.csv")):
        assert compare_traces(golden, golden, TOLERANCES).passed, golden
    f = tmp_path / "shared.toml"
    f.write_text('[signals.steering_wheel_angle_rad]\natol = 1e-3\n[signals."motor*_torque_Nm"]\natol = 1e-3\n'
                 '[ignore]\nsignals = ["cueing_solve_ms", "throttle"]\n[discrete]\nsignals = ["leg*_saturated"]\n'
                 '[units."N.m"]\natol = 1e-3\n')
    res = compare_traces(TELEMETRY_GOLDEN, TELEMETRY_GOLDEN, f)
    assert res.passed and "throttle" not in res.ignored and "steering_wheel_angle_rad" not in res.compared


def test_comparing_no_signal_is_an_error_not_a_pass(tmp_path, golden_trace, capsys):
    tr = golden_trace
    data = tr.data.copy()
    data[50, tr.names.index("platform_x_m")] += 1e-3                 # a real difference
    path = modified(tmp_path, tr, "diff", data)
    assert main([str(path), str(REF), "--ignore", "*"]) == 2
    err = capsys.readouterr().err
    assert "nothing to compare" in err and "--ignore *" in err and err.count("\n") == 1
    f = tmp_path / "tol.toml"
    f.write_text('[ignore]\nsignals = ["*_m", "*_rad", "*_mps*", "*_radps", "*_N", "*_Nm", "*_W", "throttle", '
                 '"brake", "node_state", "platform_limit_flags", "leg*_thermal_load", "leg*_saturated"]\n')
    with pytest.raises(RegressError, match=rf"nothing to compare: .* \(by \[ignore\] of {f}\)"):
        compare_traces(path, REF, f)
    assert main([str(path), str(REF), "--ignore", "leg*"]) == 1      # what is left still compares


def test_a_golden_signal_missing_from_a_foreign_trace_is_an_error_unless_ignored_or_common(tmp_path, golden_trace,
                                                                                           capsys):
    tr = golden_trace
    names = ["t" if n == TIME_S else ("X_mm" if n == "platform_x_m" else n) for n in tr.names]
    other = tmp_path / "other.csv"                       # another tool's CSV: no sidecar, one column renamed
    other.write_text(",".join(names) + "\n" + "".join(",".join(repr(float(v)) for v in row) + "\n" for row in tr.data))
    assert main([str(other), str(REF), "--tube"]) == 2
    err = capsys.readouterr().err
    assert "1 golden signals missing from" in err and "platform_x_m" in err and "X_mm" in err, err
    assert main([str(other), str(REF), "--tube", "--ignore", "platform_x_m"]) == 0
    assert "ignored: platform_x_m" in capsys.readouterr().out
    xml = tmp_path / "junit.xml"
    assert main([str(other), str(REF), "--tube", "--common", "--junit", str(xml)]) == 0
    assert "not compared (--common): platform_x_m" in capsys.readouterr().out
    skipped = [c for c in ET.parse(xml).getroot().findall("testcase") if c.find("skipped") is not None]
    assert [(c.get("name"), c.find("skipped").get("message")) for c in skipped] == [
        ("platform_x_m", "not in the trace (--common)")]
    # nothing in common: the message lists the trace's own columns
    one = tmp_path / "one.csv"
    one.write_text("t,zzz\n0.0,1\n0.03,1\n")
    with pytest.raises(RegressError, match=r"no column of the golden .*\(columns zzz; golden steering_wheel"):
        compare_traces(one, REF, mode="tube")



def test_nonsense_tube_width_and_tolerances_are_refused(tmp_path, golden_trace, capsys):
    tr = golden_trace
    data = tr.data.copy()
    data[1:, 1:] = tr.data[:-1, 1:]                    # one sample late: fails the tube, not a 1e9 s wide one
    path = modified(tmp_path, tr, "shift", data)
    assert main([str(path), str(REF), "--tube"]) == 1
    assert main([str(path), str(REF), "--tube", "--tube-dt", "1e9"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("hil regress: error: --tube-dt: expected a tube half-width of at most 0.3 s") and \
        "found 1e+09 s" in err, err
    f = tmp_path / "tol.toml"
    f.write_text("[tube]\ndt_s = 0.5\n")
    with pytest.raises(RegressError, match=rf"{f}: tube\.dt_s: expected a tube half-width of at most 0\.3 s"):
        compare_traces(path, REF, f, mode="tube")
    compare_traces(path, REF, Tolerances(tube_dt_s=0.3), mode="tube")               # the bound itself
    t = np.arange(3) * 0.01          # a golden of three samples: one sample period is still accepted
    short = Trace(["time_s", "y_m"], ["s", "m"], np.column_stack([t, t]))
    assert compare_traces(short, short, Tolerances(tube_dt_s=0.01), mode="tube").passed
    for text, key in (("[signals.platform_x_m]\natol = 1e300\n", r"signals\.platform_x_m\.atol"),
                      ('[units."m"]\nrtol = 2.0\n', r"units\.m\.rtol"), ("[tube]\nrel = 0.5\n", r"tube\.rel")):
        f.write_text(text)
        with pytest.raises(ConfigError, match=rf"{f}: {key}: expected a number from 0 to "):
            load_tolerances(f)
    assert main([str(path), str(REF), "--atol", "1e300"]) == 2
    assert "--atol: expected a number from 0 to 1000, found 1e+300" in capsys.readouterr().err


def test_a_golden_signal_nan_throughout_is_noted(golden_trace):
    tr = golden_trace
    data = tr.data.copy()
    k = tr.names.index("platform_x_m")
    data[:, k] = np.nan
    nan = Trace(tr.names, tr.units, data, "nan.csv")
    res = compare_traces(nan, nan)
    assert res.passed and any("NaN throughout" in n and "platform_x_m" in n for n in res.notes), res.notes
    assert [f.name for f in compare_traces(tr, nan).failures] == ["platform_x_m"]     # a value where NaN was
    # NaN before a first value (a remote platform's leg forces before the first pair) compares, with no note
    data = tr.data.copy()
    data[:5, tr.names.index("leg1_force_N")] = np.nan
    part = Trace(tr.names, tr.units, data)
    res = compare_traces(part, part)
    assert res.passed and not any("NaN" in n for n in res.notes)
