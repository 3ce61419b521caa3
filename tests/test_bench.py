"""End-to-end bench runs: each cueing algorithm, determinism, CAN log, outputs, bad input."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import can
import numpy as np
import pytest

from hil.bench.bench import run_bench
from hil.config.bench import load_bench_config
from hil.errors import ConfigError
from hil.can import LinkCodec
from hil.analysis.recording import read_trace

#: Slow tier (end-to-end bench runs): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

SHORT = ["run.duration_s=2.0"]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """One short double-lane-change run per algorithm (2 s), shared by the tests below."""
    out = {}
    for algo in ("mpc", "washout"):
        cfg = load_bench_config(None, SHORT + [f'cueing.algorithm="{algo}"'])
        run_dir, summary = run_bench(cfg, tmp_path_factory.mktemp(algo) / "run")
        out[algo] = (run_dir, summary)
    return out


@pytest.mark.parametrize("algo", ["mpc", "washout"])
def test_end_to_end_run_completes_within_limits(runs, algo):
    run_dir, s = runs[algo]
    assert s["status"] == "completed", s["reason"]
    assert s["sim_time_s"] == pytest.approx(2.0)
    assert s["cueing"]["algorithm"] == algo
    assert s["metrics"]["limit_violations"] == 0
    assert s["link"]["frames_rejected"] == 0
    assert s["platform_node"]["final_state"] == "engaged"
    for ch in ("felt_f_x", "felt_f_y", "felt_f_z", "felt_omega_x", "felt_omega_y", "felt_omega_z"):
        assert {"rms_error", "nrms_error", "correlation", "delay_s"} <= set(s["metrics"]["channels"][ch])
    for key in ("mean_nrms_error", "false_cues", "workspace_use"):
        assert key in s["metrics"]
    assert set(s["cueing"]["solve_ms"]) == {"p50", "p99", "max"}
    assert set(s["link"]) >= {"frames_sent", "frames_received", "frames_rejected", "bus_load"}
    for f in ("trace.csv", "trace.units.json", "config.toml", "summary.json", "report.html", "can.blf"):
        assert (run_dir / f).is_file(), f
    names, units, data = read_trace(run_dir / "trace.csv")
    assert names[0] == "time_s" and units[0] == "s"
    assert data.shape[0] == 201                       # 100 Hz over 2 s plus the initial row
    assert np.all(np.diff(data[:, 0]) > 0)
    # The platform really moved (the cue reached the legs through the CAN link).
    legs = data[:, [names.index(f"leg{i}_len_m") for i in range(1, 7)]]
    assert np.ptp(legs) > 1e-3


def test_legs_stay_inside_stroke_and_rate_limits(runs):
    from hil.platform.kinematics import load_platform
    cfg = load_platform()
    for run_dir, _ in runs.values():
        names, _, data = read_trace(run_dir / "trace.csv")
        col = {n: data[:, k] for k, n in enumerate(names)}
        for i in range(1, 7):
            assert np.all(col[f"leg{i}_len_m"] >= cfg.len_min_m - 1e-9)
            assert np.all(col[f"leg{i}_len_m"] <= cfg.len_max_m + 1e-9)
            assert np.all(np.abs(col[f"leg{i}_vel_mps"]) <= cfg.vel_max_mps + 1e-9)
            assert np.all(np.abs(col[f"leg{i}_acc_mps2"]) <= cfg.acc_max_mps2 + 1e-9)


def test_every_logged_frame_decodes_with_the_dbc(runs):
    run_dir, s = runs["washout"]
    codec = LinkCodec()
    n = 0
    with can.LogReader(str(run_dir / "can.blf")) as reader:
        for msg in reader:
            d = codec.decode(msg)
            assert d is not None and d.ok, msg
            n += 1
    # Every frame on the bus was logged once by the bench endpoint.
    assert n == s["link"]["frames_sent"]
    assert n > 2 * 2000          # two setpoint frames per ms over 2 s


@pytest.mark.parametrize("algorithm", ["washout", "mpc"])
def test_two_identical_runs_give_byte_identical_traces(runs, tmp_path, algorithm):
    """The trace holds no wall-clock value: two identical runs write the same bytes. The cueing
    solve times are in timing.csv, one row per cueing step."""
    cfg = load_bench_config(None, SHORT + [f'cueing.algorithm="{algorithm}"'])
    run_dir, _ = run_bench(cfg, tmp_path / "again")
    assert (runs[algorithm][0] / "trace.csv").read_bytes() == (run_dir / "trace.csv").read_bytes()
    assert (runs[algorithm][0] / "trace.units.json").read_bytes() == (run_dir / "trace.units.json").read_bytes()
    timing = (run_dir / "timing.csv").read_text().splitlines()
    assert timing[0] == "time_s,cueing_solve_ms" and len(timing) == 1 + int(round(2.0 / 0.01))
    assert all(float(r.split(",")[1]) > 0 for r in timing[1:])


def test_an_existing_run_folder_is_never_overwritten(runs):
    run_dir, _ = runs["washout"]
    before = (run_dir / "trace.csv").read_bytes()
    cfg = load_bench_config(None, SHORT + ['cueing.algorithm="washout"'])
    with pytest.raises(ConfigError, match="not empty"):
        run_bench(cfg, run_dir)
    assert (run_dir / "trace.csv").read_bytes() == before


def test_summary_json_is_plain_json(runs):
    run_dir, s = runs["mpc"]
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["status"] == "completed"
    assert on_disk["config_hash"] == s["config_hash"]
    assert on_disk["cueing"]["status_counts"]


@pytest.mark.parametrize("args, message", [
    (["--set", "cueing.algoritm=mpc"], "did you mean 'algorithm'"),
    (["--set", "run.dt_s=fast"], "run.dt_s: expected a number"),
    (["--set", "cueing.algorithm=mcp"], "unknown cueing algorithm"),
    (["--set", "run.scenario=double_lane_chang"], "did you mean 'double_lane_change'"),
    (["--set", "vehicle.fmu=missing.fmu"], "FMU file not found"),
    (["does-not-exist.toml"], "does-not-exist.toml: file not found"),
])
def test_cli_bad_input_is_one_clear_line_and_exit_2(tmp_path, args, message):
    out = tmp_path / "run"
    proc = subprocess.run([sys.executable, "-m", "hil", "run", *args, "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and message in lines[0], proc.stderr
    assert not out.exists()


def _write_bad_telemetry(tmp_path: Path) -> Path:
    csv = tmp_path / "bad.csv"
    csv.write_text("time_s,specific_force_x_mps2\n0.0,0.0\n0.01,0.1\n")
    scen = tmp_path / "bad_scenario.toml"
    scen.write_text(f'description = "bad"\nkind = "telemetry"\nduration_s = 0.01\n'
                    f'[telemetry]\ncsv = "{csv}"\n')
    return scen


def test_cli_bad_scenario_csv_and_fmu_that_does_not_fill_the_role(tmp_path):
    from hil.fmi.build import build
    scen = _write_bad_telemetry(tmp_path)
    out = tmp_path / "run1"
    proc = subprocess.run([sys.executable, "-m", "hil", "run", "--set", f'run.scenario="{scen}"', "--out", str(out),
                           "--no-progress"], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2
    assert "bad.csv" in proc.stderr and "specific_force_y_mps2" in proc.stderr
    assert not out.exists()
    # An FMU that is not a vehicle: the damped oscillator of the framework tests.
    osc = build(Path(__file__).parent / "fmu_models" / "oscillator", tmp_path / "fmus", 2)
    out = tmp_path / "run2"
    proc = subprocess.run([sys.executable, "-m", "hil", "run", "--set", f'vehicle.fmu="{osc}"', "--set",
                           "run.duration_s=0.1", "--out", str(out), "--no-progress"],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 2, proc.stderr
    lines = [ln for ln in proc.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "steering_wheel_angle_rad" in lines[0], proc.stderr
    assert not out.exists()


def test_ctrl_c_leaves_a_readable_trace_and_a_summary_saying_why(tmp_path):
    import signal
    import time

    out = tmp_path / "run"
    # (Ctrl-C as in a terminal: SIGINT at its default, even where this test runs with it ignored,
    # as under a background shell job)
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "--set", 'cueing.algorithm="washout"',
                             "--set", 'run.scenario="country_road"', "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (out / "trace.csv").exists():
        time.sleep(0.2)
    time.sleep(3.0)                       # let it record a few hundred rows
    proc.send_signal(signal.SIGINT)
    proc.communicate(timeout=120)
    assert proc.returncode == 130                    # 128 + SIGINT: interrupted, the folder complete
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert "interrupt" in summary["reason"].lower()
    names, _, data = read_trace(out / "trace.csv")
    assert 10 < data.shape[0] < 19501 and np.all(np.isfinite(data[:, 0]))
    assert summary["sim_time_s"] == pytest.approx(data[-1, 0], abs=0.011)
    assert (out / "can.blf").stat().st_size > 0


def test_realtime_run_paces_to_the_wall_clock_and_reports_deadline_misses(tmp_path):
    import time
    cfg = load_bench_config(None, ["run.duration_s=0.5", 'cueing.algorithm="washout"', "run.realtime=true"])
    t0 = time.perf_counter()
    run_dir, s = run_bench(cfg, tmp_path / "rt")
    wall = time.perf_counter() - t0
    assert s["status"] == "completed"
    assert wall >= 0.5                                  # never faster than the wall clock
    rt = s["realtime"]
    assert rt["policy"] == "continue"
    assert set(rt["overrun_causes"]) == {"os_wakeup", "loop_work", "catch_up"}
    assert rt["deadline_misses"] == sum(rt["overrun_causes"].values())   # every miss has its cause
    assert 0.0 <= rt["jitter_p50_us"] <= rt["jitter_p99_us"] <= rt["jitter_max_us"]   # late, never early


@pytest.mark.parametrize("sets", [['cueing.mpc.reference="road"'],
                                  ['run.scenario="telemetry_replay"', 'cueing.mpc.reference="oracle"']],
                         ids=["road-on-a-path", "oracle-on-telemetry"])
def test_preview_references_run_in_the_bench(tmp_path, sets):
    """The MPC's preview references get the scenario's preview in the bench: the road ahead on
    a path scenario, the recorded future on a telemetry replay."""
    cfg = load_bench_config(None, ["run.duration_s=1.0", *sets])
    _, s = run_bench(cfg, tmp_path / "run")
    assert s["status"] == "completed" and s["metrics"]["limit_violations"] == 0
    assert s["cueing"]["status_counts"].get("ok", 0) > 0


def test_a_reference_the_scenario_cannot_serve_fails_before_the_run(tmp_path):
    cfg = load_bench_config(None, ['cueing.mpc.reference="oracle"'])       # a path scenario
    with pytest.raises(ConfigError, match="cueing.mpc.reference.*oracle.*road"):
        run_bench(cfg, tmp_path / "run")
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("algorithm", ["optimal_washout", "adaptive_washout"])
def test_every_algorithm_runs_in_the_bench(tmp_path, algorithm):
    cfg = load_bench_config(None, ["run.duration_s=1.0", f'cueing.algorithm="{algorithm}"'])
    _, s = run_bench(cfg, tmp_path / "run")
    assert s["status"] == "completed" and s["cueing"]["algorithm"] == algorithm
    assert s["metrics"]["limit_violations"] == 0


def test_closing_the_parts_logs_a_failing_closer_and_runs_the_others(caplog):
    """Parts.close never raises (it must not hide the run's outcome) but names what failed to
    close on the hil.bench logger, and the closers after it still run (last opened first)."""
    import dataclasses

    from hil.bench.builder import Parts

    parts = Parts(**{f.name: None for f in dataclasses.fields(Parts) if f.default is dataclasses.MISSING
                     and f.default_factory is dataclasses.MISSING})
    closed = []

    class Link:
        def __repr__(self):
            return "the CAN link 'hil'"

        def close(self):
            raise OSError("bus gone")

    parts.closers += [lambda: closed.append("vehicle"), Link().close, lambda: closed.append("cueing")]
    with caplog.at_level("WARNING", logger="hil.bench"):
        parts.close()
    assert closed == ["cueing", "vehicle"] and parts.closers == []
    [rec] = [r for r in caplog.records if r.name == "hil.bench"]
    assert "the CAN link 'hil'" in rec.getMessage() and "Link.close" in rec.getMessage()
    # an OSError (a full disk, a device gone) is its reason on the line, no traceback; others keep theirs
    assert rec.getMessage().endswith("failed: bus gone") and rec.exc_info is None
    caplog.clear()

    def broken():
        raise RuntimeError("a bug")

    parts.closers += [broken]
    with caplog.at_level("WARNING", logger="hil.bench"):
        parts.close()
    [rec] = [r for r in caplog.records if r.name == "hil.bench"]
    assert isinstance(rec.exc_info[1], RuntimeError)


def test_a_bus_load_above_one_is_a_warning_of_the_run(tmp_path):
    # two 8-byte setpoint frames a millisecond need 270 kbit/s: a 250 kbit/s bus cannot carry them
    cfg = load_bench_config(None, ["run.duration_s=0.3", "run.report=false", 'cueing.algorithm="washout"',
                                   "link.bitrate=250000"])
    _run_dir, summary = run_bench(cfg, tmp_path / "run")
    assert summary["status"] == "completed" and summary["link"]["bus_load"] > 1.0
    assert any("a real CAN bus cannot carry them" in w for w in summary["warnings"])
    cfg = load_bench_config(None, ["run.duration_s=0.3", "run.report=false", 'cueing.algorithm="washout"'])
    assert "warnings" not in run_bench(cfg, tmp_path / "default")[1]
