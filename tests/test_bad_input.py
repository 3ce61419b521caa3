"""The bad-input matrix: every malformed input to ``hil run`` is one clear line and exit code 2.

Each case is run through the real CLI entry point (in-process, ``hil.cli.main.main``); none may crash,
hang, or create a run folder. Random bytes as CAN frames into the node are in
tests/test_platform_node.py (hypothesis), NaN in the vehicle motion in tests/test_mpc.py and
tests/test_washout.py.
"""

from __future__ import annotations

import zipfile
from pathlib import Path

import pytest

from hil.cli.main import main

ME_ONLY_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="me" guid="{00000000-0000-0000-0000-000000000001}">
  <ModelExchange modelIdentifier="me"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="1" causality="output" variability="continuous" initial="exact">
      <Real start="0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def _files(tmp: Path) -> dict[str, Path]:
    bad_toml = tmp / "bad.toml"
    bad_toml.write_text("[run\nscenario = 'x'\n")
    not_zip = tmp / "garbage.fmu"
    not_zip.write_bytes(b"this is not a zip file at all" * 10)
    me_only = tmp / "me_only.fmu"
    with zipfile.ZipFile(me_only, "w") as z:
        z.writestr("modelDescription.xml", ME_ONLY_MD)
    nan_csv = tmp / "nan.csv"
    nan_csv.write_text("time_s,specific_force_x_mps2,specific_force_y_mps2,specific_force_z_mps2,"
                       "angular_velocity_x_radps,angular_velocity_y_radps,angular_velocity_z_radps\n"
                       "0.0,0,0,-9.81,0,0,0\n0.01,0,nan,-9.81,0,0,0\n0.02,0,0,-9.81,0,0,0\n")
    missing_csv = tmp / "missing.csv"
    missing_csv.write_text("time_s,specific_force_x_mps2\n0.0,0.0\n0.01,0.0\n")
    for name, csv in (("nan_scenario", nan_csv), ("missing_scenario", missing_csv)):
        (tmp / f"{name}.toml").write_text(f'description = "bad"\nkind = "telemetry"\nduration_s = 0.02\n'
                                          f'[telemetry]\ncsv = "{csv}"\n')
    return {"bad_toml": bad_toml, "not_zip": not_zip, "me_only": me_only,
            "nan_scenario": tmp / "nan_scenario.toml", "missing_scenario": tmp / "missing_scenario.toml"}


CASES = [
    # (id, argv builder, words the one-line message must contain)
    ("malformed TOML", lambda f: [str(f["bad_toml"])], ["bad.toml", "malformed TOML"]),
    ("unknown key", lambda f: ["--set", "run.duraton_s=3"], ["run.duraton_s", "did you mean 'duration_s'"]),
    ("unknown table", lambda f: ["--set", "cuing.algorithm=mpc"], ["cuing", "did you mean 'cueing'"]),
    ("wrong type", lambda f: ["--set", "link.bitrate=fast"], ["link.bitrate", "expected an integer", "fast"]),
    ("out of range", lambda f: ["--set", "run.dt_s=0.5"], ["run.dt_s", "expected <= 0.01", "0.5"]),
    ("spin longer than a tick", lambda f: ["--set", "run.spin_s=0.002"], ["run.spin_s", "expected <= 0.001", "0.002"]),
    ("not a multiple", lambda f: ["--set", "link.setpoint_rate_hz=300"], ["setpoint_rate_hz", "whole"]),
    ("bad node key", lambda f: ["--set", "node.watchdog=0.1"], ["node.watchdog", "did you mean 'watchdog_s'"]),
    ("bad MPC weight", lambda f: ["--set", "cueing.mpc.no_such_weight=1"], ["cueing.mpc.no_such_weight"]),
    ("unknown algorithm", lambda f: ["--set", "cueing.algorithm=washot"],
     ["default.toml", "cueing.algorithm", "did you mean 'washout'", "available: adaptive_washout"]),
    ("unknown algorithm table", lambda f: ["--set", "cueing.mcp.horizon_s=2"],
     ["default.toml", "cueing.mcp", "did you mean 'mpc'", "known keys"]),
    ("algorithm table not a table", lambda f: ["--set", "cueing.washout=3"],
     ["default.toml", "cueing.washout", "expected a table", "3"]),
    ("bad fault value", lambda f: ["--set", "faults.link.drop_probability=1.5"],
     ["faults.link.drop_probability", "1.5"]),
    ("missing FMU", lambda f: ["--set", 'vehicle.fmu="no/such.fmu"'], ["FMU file not found", "no/such.fmu"]),
    ("FMU not a zip", lambda f: ["--set", f'platform.fmu="{f["not_zip"]}"'], ["garbage.fmu", "not a readable FMU"]),
    ("Model Exchange only", lambda f: ["--set", f'vehicle.fmu="{f["me_only"]}"'], ["me_only.fmu", "Model Exchange only"]),
    ("scenario CSV with NaN", lambda f: ["--set", f'run.scenario="{f["nan_scenario"]}"'], ["nan.csv", "specific_force_y_mps2"]),
    ("scenario CSV missing columns", lambda f: ["--set", f'run.scenario="{f["missing_scenario"]}"'],
     ["missing.csv", "specific_force_y_mps2"]),
    ("unknown scenario", lambda f: ["--set", "run.scenario=slalomm"], ["did you mean 'slalom'"]),
    ("missing config", lambda f: ["nope.toml"], ["nope.toml", "file not found"]),
]


@pytest.mark.parametrize("case_id, argv, words", CASES, ids=[c[0] for c in CASES])
def test_bad_input_is_one_clear_line_exit_2_and_no_run_folder(tmp_path, capsys, case_id, argv, words):
    files = _files(tmp_path)
    out = tmp_path / "run"
    code = main(["run", *argv(files), "--out", str(out), "--no-progress"])
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert code == 2, err
    assert len(lines) == 1, err
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not out.exists()


def test_an_existing_run_folder_is_refused_and_left_alone(tmp_path, capsys):
    out = tmp_path / "run"
    out.mkdir()
    (out / "trace.csv").write_text("time_s\n0.0\n")
    code = main(["run", "--set", "run.duration_s=0.05", "--set", "cueing.algorithm=washout", "--out", str(out),
                 "--no-progress"])
    err = capsys.readouterr().err
    assert code == 2 and "not empty" in err
    assert (out / "trace.csv").read_text() == "time_s\n0.0\n"


@pytest.mark.slow   # CLI processes and a bench run
def test_a_run_that_fails_before_any_metric_prints_lines_not_a_traceback(tmp_path, capsys):
    """A vehicle FMU that fails in its first step: the run ends parked with no metric; the CLI
    prints its summary lines (n/a where a number is missing) and exits 1."""
    rc = main(["run", "--out", str(tmp_path / "r"), "--set", "run.duration_s=0.002",
               "--set", "faults.vehicle.error_at_s=0.0"])
    out, err = capsys.readouterr()
    assert rc == 1, err
    assert "Traceback" not in out + err
    assert "status: failed" in out and "vehicle FMU failed" in out


def test_an_internal_error_is_one_line(monkeypatch, capsys):
    """An unexpected exception in a command is one line naming it, exit 3 (HIL_DEBUG=1 re-raises)."""
    import hil.cli.run as run_cli

    def boom(argv):
        raise TypeError("unsupported format string passed to NoneType.__format__")

    monkeypatch.setattr(run_cli, "main_run", boom)
    monkeypatch.delenv("HIL_DEBUG", raising=False)
    assert main(["run"]) == 3
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "internal error: TypeError" in err
    monkeypatch.setenv("HIL_DEBUG", "1")
    with pytest.raises(TypeError):
        main(["run"])
