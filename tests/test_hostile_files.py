"""Hostile files: random bytes and mutated valid files as every kind of input file the CLI reads.

The guarantee (docs/faults.md, "Bad input files"): whatever bytes a file holds, the CLI exits 2 with
exactly one line on stderr naming the file, or accepts the file (a mutation that is still valid);
never exit 3 (internal error), never a traceback. Every case goes through the real entry point
(``hil.cli.main.main``, in-process); no bench runs: where a file is accepted, the command is
stopped where the run would start (:class:`_Stop`, raised by the patched cueing factory, suite
runner and Optuna study), after every input was read.
"""

from __future__ import annotations

import contextlib
import io
import os
import re
import shutil
import tempfile
import zipfile
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings, strategies as st

from hil import REPO_ROOT
from hil.cli.main import main, os_error_line
from hil.config.files import MAX_CSV_BYTES, MAX_LINE_BYTES

from hostile import examples

CONFIGS = REPO_ROOT / "configs"
TELEMETRY = (CONFIGS / "scenarios" / "data" / "telemetry_example.csv").read_bytes()
#: A small valid telemetry CSV: the example's comment, header and first 30 rows.
SMALL_TELEMETRY = b"".join(TELEMETRY.splitlines(keepends=True)[:33])
FOREIGN_TRACE = b"time_s,x_m,roll_rad\n0.0,1.0,0.1\n0.01,1.5,0.2\n0.02,1.25,0.0\n0.03,1.0,-0.1\n"
TOLERANCES = b'[signals.x_m]\natol = 1e-3\nrtol = 0.0\n[ignore]\nsignals = ["felt_*"]\n[tube]\ndt_s = 0.005\n'
UNITS = b'x_m = "m"\nroll_rad = "rad"\n'
MAPPING = b'x_m = "x_m"\nroll_rad = {variable = "roll_rad", scale = 1.0}\n'
SUITE = b'description = "one case"\n[scenarios]\nslalom = "train"\ntelemetry_replay = "heldout"\n'
MODEL_DESCRIPTION = b"""<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="cs" guid="{00000000-0000-0000-0000-000000000002}">
  <CoSimulation modelIdentifier="cs"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="1" causality="output" variability="continuous" initial="exact">
      <Real start="0"/>
    </ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


class _Stop(BaseException):
    """Raised where a run would start: every input file was read and accepted (not an Exception,
    so the CLI's handlers let it through to the test)."""


def _stop(*args, **kwargs):
    raise _Stop


@pytest.fixture
def stopped(monkeypatch):
    """The CLI with every run entry point replaced by :class:`_Stop`."""
    import optuna

    import hil.cueing
    import hil.study.suite

    monkeypatch.setattr(hil.cueing, "check_preview", _stop)   # hil run: config, scenario, geometry, node, algorithm
    monkeypatch.setattr(hil.study.suite, "run_suite", _stop)  # hil suite: after the suite and its scenarios
    monkeypatch.setattr(optuna, "create_study", _stop)        # hil tune: after suite and search ranges
    monkeypatch.delenv("HIL_DEBUG", raising=False)


def cli(argv: list[str]) -> tuple[int | str, str, str]:
    """(exit code or "stopped", stdout, stderr) of ``hil argv``."""
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            code: int | str = main(argv)
        except _Stop:
            code = "stopped"
    return code, out.getvalue(), err.getvalue()


# ------------------------------------------------------------------- each kind of input file
def _scenario_for(csv: Path) -> bytes:
    return (f'description = "t"\nkind = "telemetry"\nduration_s = 0.2\n[telemetry]\ncsv = "{csv}"\n').encode()


#: ``hil run``'s options of every case: the washout (built in a millisecond, where the MPC's set-up
#: takes a fraction of a second) validates its own table (``--params`` is the tuned washout's).
RUN = ["--set", "cueing.algorithm=washout", "--no-progress"]
#: kind -> (valid content, file name, argv builder(file, folder)); the folder holds the other files.
KINDS = {
    "config": (None, "bench.toml", lambda f, d: ["run", str(f), "--out", str(d / "run"), *RUN]),
    "params": (None, "params.toml", lambda f, d: ["run", "--params", str(f), "--out", str(d / "run"), *RUN]),
    "geometry": (None, "geometry.toml",
                 lambda f, d: ["run", "--set", f'platform.geometry="{f}"', "--out", str(d / "run"), *RUN]),
    "scenario": (None, "scenario.toml",
                 lambda f, d: ["run", "--set", f'run.scenario="{f}"', "--out", str(d / "run"), *RUN]),
    "telemetry": (SMALL_TELEMETRY, "motion.csv",
                  lambda f, d: ["run", "--set", f'run.scenario="{d / "tele.toml"}"', "--out", str(d / "run"), *RUN]),
    "tolerances": (TOLERANCES, "tol.toml", lambda f, d: ["regress", str(d / "g.csv"), str(d / "g.csv"), "--tolerances", str(f)]),
    "regress trace": (FOREIGN_TRACE, "trace.csv", lambda f, d: ["regress", str(f), str(d / "g.csv")]),
    "regress golden": (FOREIGN_TRACE, "golden.csv", lambda f, d: ["regress", str(d / "g.csv"), str(f), "--tube"]),
    "regress units": (UNITS, "units.toml", lambda f, d: ["regress", str(d / "g.csv"), str(d / "g.csv"), "--units", str(f)]),
    "regress map": (MAPPING, "map.toml", lambda f, d: ["regress", str(d / "g.csv"), str(d / "g.csv"), "--map", str(f)]),
    "suite": (SUITE, "suite.toml", lambda f, d: ["suite", str(f), "--offline", "--out", str(d / "s")]),
    "tuning ranges": (None, "ranges.toml", lambda f, d: ["tune", "washout", "--suite", str(d / "suite.toml"),
                                                          "--ranges", str(f), "--out", str(d / "t.toml")]),
    "fmu": (None, "model.fmu", lambda f, d: ["check-fmu", str(f), "--role", "vehicle"]),
}
VALID = {
    "config": (CONFIGS / "default.toml").read_bytes(),
    "params": (CONFIGS / "tuned" / "washout.toml").read_bytes(),
    "geometry": (CONFIGS / "platform" / "moog_6dof2000e.toml").read_bytes(),
    "scenario": (CONFIGS / "scenarios" / "step_steer.toml").read_bytes(),
    "tuning ranges": (CONFIGS / "tuning" / "washout.toml").read_bytes(),
    **{k: v[0] for k, v in KINDS.items() if v[0] is not None},
}


def _fmu(md: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("modelDescription.xml", md)
    return buf.getvalue()


VALID["fmu"] = _fmu(MODEL_DESCRIPTION)


def _folder() -> Path:
    d = Path(tempfile.mkdtemp(prefix="hostile-"))
    (d / "g.csv").write_bytes(FOREIGN_TRACE)
    (d / "suite.toml").write_bytes(b'[scenarios]\nstep_steer = "train"\n')
    (d / "tele.toml").write_bytes(_scenario_for(d / "motion.csv"))
    return d


#: A message that begins with a path (``hil run: error: /some/file.toml: ...``).
_FILE_FIRST = re.compile(r"^hil [\w-]+: (error: )?(/|\S+\.(toml|csv|fmu): )")


def _check(kind: str, content: bytes, *, must_fail: bool = False) -> tuple[int | str, str]:
    """Write ``content`` as a file of ``kind``, run the CLI on it, assert the guarantee."""
    _, name, argv = KINDS[kind]
    d = _folder()
    try:
        f = d / name
        f.write_bytes(content)
        code, out, err = cli(argv(f, d))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    assert code != 3, err
    assert "Traceback" not in out + err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    if code == 2 and (lines or kind != "fmu"):     # check-fmu reports an unusable FMU's problems on stdout
        assert len(lines) == 1, err
        # the file itself, or a file it names (a mutated path: "/work/x/ onfigs/platform/...: file not found")
        assert name in lines[0] or "g.csv" in lines[0] or _FILE_FIRST.search(lines[0]), lines[0]
    if must_fail:
        assert code == 2, (code, out, err)
    return code, err


_SETTINGS = settings(max_examples=examples(8, 60), deadline=None,
                     suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])


@pytest.mark.parametrize("kind", sorted(KINDS))
def test_the_valid_files_of_each_kind_are_accepted(stopped, kind):
    """The base of every mutation is valid: the command reads it and gets to the run (or compares)."""
    code, err = _check(kind, VALID[kind])
    assert code in ("stopped", 0, 2 if kind == "fmu" else 0), err   # the test FMU has no binary: exit 2


@pytest.mark.parametrize("kind", sorted(KINDS))
@_SETTINGS
@given(data=st.binary(max_size=600))
def test_random_bytes_as_any_input_file_are_one_line_exit_2_never_an_internal_error(stopped, kind, data):
    _check(kind, data)


@st.composite
def mutations(draw, base: bytes) -> bytes:
    """A valid file truncated, a byte replaced, a number replaced by a huge or non-finite one, a
    BOM prepended, or a stretch of random bytes inserted."""
    how = draw(st.sampled_from(["truncate", "byte", "number", "bom", "insert"]))
    if how == "truncate":
        return base[:draw(st.integers(0, len(base)))]
    if how == "byte":
        i = draw(st.integers(0, len(base) - 1))
        return base[:i] + bytes([draw(st.integers(0, 255))]) + base[i + 1:]
    if how == "number":
        numbers = list(re.finditer(rb"(?<![\w.])-?\d+(\.\d+)?([eE][-+]?\d+)?", base))
        if not numbers:
            return base
        m = numbers[draw(st.integers(0, len(numbers) - 1))]
        huge = draw(st.sampled_from([b"1e12", b"-1e12", b"1e308", b"-1e308", b"9" * 400, b"nan", b"inf",
                                     b"-inf", b"1e999", b"0", b"-0.0"]))
        return base[:m.start()] + huge + base[m.end():]
    if how == "bom":
        return b"\xef\xbb\xbf" + base
    i = draw(st.integers(0, len(base)))
    return base[:i] + draw(st.binary(min_size=1, max_size=40)) + base[i:]


@pytest.mark.parametrize("kind", sorted(KINDS))
@_SETTINGS
@given(data=st.data())
def test_mutated_valid_files_are_accepted_or_one_line_exit_2(stopped, kind, data):
    base = VALID[kind] if kind != "fmu" else MODEL_DESCRIPTION
    content = data.draw(mutations(base))
    _check(kind, _fmu(content) if kind == "fmu" else content)


# ------------------------------------------------------------------- the defects, one by one
NOT_UTF8 = {
    "config": "config", "params": "params", "geometry": "geometry", "scenario": "scenario",
    "telemetry": "telemetry", "tolerances": "tolerances", "regress trace": "regress trace",
    "regress units": "regress units", "regress map": "regress map", "suite": "suite",
    "tuning ranges": "tuning ranges",
}


@pytest.mark.parametrize("kind", sorted(NOT_UTF8))
def test_non_utf8_bytes_name_the_file_the_byte_offset_and_the_line(stopped, kind):
    base = VALID[kind]
    lines = base.splitlines(keepends=True)
    i = next(k for k in range(2, len(lines)) if lines[k].strip()) if len(lines) > 2 else len(lines) - 1
    offset = sum(len(ln) for ln in lines[:i]) + 1
    content = b"".join(lines[:i]) + lines[i][:1] + b"\xff\xfe" + lines[i][1:] + b"".join(lines[i + 1:])
    code, err = _check(kind, content, must_fail=True)
    assert f"line {i + 1}: byte {offset} (0xff) is not UTF-8" in err and "expected a UTF-8" in err, err


def test_an_oversized_telemetry_field_is_refused_before_parsing(stopped):
    rows = SMALL_TELEMETRY.splitlines(keepends=True)
    content = b"".join(rows[:5]) + b"0." + b"1" * 200_000 + rows[5] + b"".join(rows[6:])
    code, err = _check("telemetry", content, must_fail=True)
    assert f"line 6: line too long: expected at most {MAX_LINE_BYTES} bytes" in err, err


def test_a_line_at_the_limit_is_read(stopped):
    """The limit is inclusive and no field up to it trips the csv module's own field limit."""
    from hil.config.files import csv_fields, iter_lines

    with tempfile.TemporaryDirectory() as d:
        f = Path(d) / "wide.csv"
        f.write_bytes(b"time_s\n" + b"7" * MAX_LINE_BYTES + b"\r\n")
        rows = [csv_fields(text, n, f) for n, text in iter_lines(f)]
    assert rows == [["time_s"], ["7" * MAX_LINE_BYTES]]


@pytest.mark.parametrize("kind", ["telemetry", "regress trace"])
def test_a_csv_larger_than_the_limit_is_refused_from_its_size_alone(stopped, kind):
    """A sparse file of MAX_CSV_BYTES + 1 MiB (no disk used): the error states the size that stat
    found, so the file was not read."""
    _, name, argv = KINDS[kind]
    d = _folder()
    try:
        f = d / name
        with open(f, "wb") as fh:
            fh.truncate(MAX_CSV_BYTES + 2**20)
        code, out, err = cli(argv(f, d))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    assert code == 2 and err.count("\n") == 1, err
    assert name in err and f"at most {MAX_CSV_BYTES} bytes" in err and f"found {MAX_CSV_BYTES + 2**20} bytes" in err


@pytest.mark.parametrize("kind", ["telemetry", "regress trace", "config", "geometry"])
def test_a_byte_order_mark_is_dropped(stopped, kind):
    code, err = _check(kind, b"\xef\xbb\xbf" + VALID[kind])
    assert code in ("stopped", 0), err


def _assert_one_line_config_error(tmp_path, sets: list[str], words: list[str]) -> None:
    """``hil run`` on a valid config file with ``--set``s: exit 2, one line naming the file and ``words``, no run folder."""
    cfg = tmp_path / "bench.toml"
    cfg.write_bytes(VALID["config"])
    code, out, err = cli(["run", str(cfg), *(x for kv in sets for x in ("--set", kv)), "--out", str(tmp_path / "run")])
    lines = err.splitlines()
    assert code == 2 and len(lines) == 1, err
    assert f"{cfg}: " in lines[0], lines[0]
    for w in words:
        assert w in lines[0], (w, lines[0])
    assert not (tmp_path / "run").exists()


@pytest.mark.parametrize("setting, words", [
    ("node.watchdog_s=1e9", ["node.watchdog_s", "expected <= 1.0 s", "1000000000.0"]),
    ("node.watchdog_s=-1", ["node.watchdog_s", "expected >="]),
    ("node.ramp_vel_mps=1e12", ["node.ramp_vel_mps", "expected <= 10.0"]),
    ("node.status_period_s=1e9", ["node.status_period_s", "expected <= 1.0"]),
    ("node.e2e_error_limit=1000000000000", ["node.e2e_error_limit"]),
    ("node.park_offset_m=0.3", ["node.park_offset_m", "outside the clamped stroke"]),
    ("cueing.algorithm=mcp", ["cueing.algorithm", "did you mean 'mpc'"]),
    ("run.duration_s=1e12", ["run.duration_s", "expected <= 36000.0"]),
    ("link.remote_timeout_s=1e12", ["link.remote_timeout_s", "expected <= 600.0"]),
    ("link.remote_timeout_s=-1", ["link.remote_timeout_s", "expected >= 0.01"]),
    ("metrics.score_weights.felt_f_x=inf", ["metrics.score_weights", "felt_f_x"]),
    ("run.dt_s=nan", ["run.dt_s", "finite"]),
    ("run.scenario=", ["run.scenario", "expected a name or a path, found an empty string"]),   # named '.' before
    ("platform.geometry=", ["platform.geometry", "expected a path, found an empty string"]),
    ("run.realtime_priority=" + "9" * 400, ["run.realtime_priority", "finite"]),
    # the MPC's size: more stages than real time allows (1e9 took all memory: tests/test_config_cueing.py)
    ("cueing.mpc.grid=[[98,0.01],[3,0.5]]", ["cueing.mpc.grid", "at most 100 stages", "found 101"]),
    ("cueing.mpc.grid=[[3,0.01],[10,5.0]]", ["cueing.mpc.grid", "horizon of at most 30.0 s", "found 50.03 s"]),
    ("cueing.mpc.max_iter=1e300", ["cueing.mpc.max_iter", "integer in 1..100000", "found 1e+300"]),
    ("cueing.mpc.max_iter=1e12", ["cueing.mpc.max_iter", "integer in 1..100000", "found 1000000000000"]),
    ("cueing.mpc.max_iter=" + "9" * 400, ["cueing.mpc.max_iter", "found an integer of 400 digits"]),
    # weights that make every QP fail
    ("cueing.mpc.w_pos=[1e300,1,1]", ["cueing.mpc.w_pos[0]", "expected <= 1000000.0", "1e+300"]),
    ("cueing.mpc.q_force=[1,1,1e300]", ["cueing.mpc.q_force[2]", "expected <= 1000000.0"]),
    ("cueing.mpc.r_acc=[1e300,1,1]", ["cueing.mpc.r_acc[0]", "expected <= 1000000.0"]),
    ("cueing.mpc.r_rot=[1e300,1,1]", ["cueing.mpc.r_rot[0]", "expected <= 1000000.0"]),
    ("cueing.mpc.slack_leg_l1=1e300", ["cueing.mpc.slack_leg_l1", "expected <= 1000000000.0"]),
    # the tables of algorithms not selected (the MPC is) are checked as if they were
    ('cueing.washout.force_scale="abc"', ["cueing.washout.force_scale", "expected an array", "'abc'"]),
    ("cueing.washout.force_scale=[1,1]", ["cueing.washout.force_scale", "expected an array of 3 values, found 2"]),
    ("cueing.optimal_washout.q_force=[1e300,1e300,1e300,1e300]",
     ["cueing.optimal_washout.q_force[0]", "expected <= 1000000.0"]),
    ("cueing.optimal_washout.r_acc=[0,0,0,0]", ["cueing.optimal_washout.r_acc[0]", "expected > 0", "found 0.0"]),
    ("cueing.optimal_washout.r_rate=[1,1,0,0]", ["cueing.optimal_washout.r_rate[3]", "yaw channel", "expected > 0"]),
    ("cueing.optimal_washout.w_pos=[4,0,10,0]", ["cueing.optimal_washout.w_pos[1]", "lateral channel", "expected > 0"]),
    ("cueing.adaptive_washout.g_mps2=0", ["cueing.adaptive_washout.g_mps2", "expected >= 9.0 m/s^2"]),
    ("cueing.adaptive_washout.trans_gain_max=1e300", ["cueing.adaptive_washout.trans_gain_max", "expected <= 2.0"]),
    ("cueing.adaptive_washout.trans_adapt_rate=1e300",
     ["cueing.adaptive_washout.trans_adapt_rate", "expected <= 1000.0"]),
    ("cueing.adaptive_washout.rot_leak_per_s=1e300", ["cueing.adaptive_washout.rot_leak_per_s", "expected <= 100.0"]),
    ("cueing.adaptive_washout.rot_gain0=[0.3,0.3,1.5]",
     ["cueing.adaptive_washout.rot_gain0[2]", "expected <= rot_gain_max = 1.0, found 1.5"]),
])
def test_numeric_and_named_config_errors_name_the_file_and_the_key(stopped, tmp_path, setting, words):
    _assert_one_line_config_error(tmp_path, [setting], words)


@pytest.mark.parametrize("algorithm, settings, words", [
    ("optimal_washout", ["q_force=[1e300,1e300,1e300,1e300]"], ["cueing.optimal_washout.q_force[0]"]),
    ("optimal_washout", ["r_acc=[0,0,0,0]", "r_rate=[0,0,0,0]"], ["cueing.optimal_washout.r_acc[0]", "> 0"]),
    ("optimal_washout", ["w_pos=[0,0,0,0]", "w_vel=[0,0,0,0]", "w_ang=[0,0,0,0]"],
     ["cueing.optimal_washout.w_pos[0]", "position weight", "> 0"]),
    ("adaptive_washout", ["g_mps2=0"], ["cueing.adaptive_washout.g_mps2", "expected >= 9.0"]),
    ("mpc", ["max_iter=1e300"], ["cueing.mpc.max_iter", "1..100000"]),
])
def test_a_bad_table_of_the_selected_algorithm_is_a_config_error(stopped, tmp_path, algorithm, settings, words):
    """Values the algorithm's construction would trip over (a Riccati equation, the inner washout's
    check, PIQP's settings) are refused by its parameters, naming the key: exit 2, never 3."""
    _assert_one_line_config_error(tmp_path, [f'cueing.algorithm="{algorithm}"',
                                             *(f"cueing.{algorithm}.{kv}" for kv in settings)], words)


def test_a_remote_channel_that_is_not_a_url_is_a_one_line_error(tmp_path):
    # python-can-remote's connect raised http.client.InvalidURL (no ValueError): an internal error
    code, out, err = cli(["run", "--set", 'platform.fmu="remote"', "--set", 'link.interface="remote"',
                          "--set", 'link.channel="not a url"', "--out", str(tmp_path / "run")])
    assert code == 2 and err.count("\n") == 1, err
    assert "link.interface" in err and "'not a url'" in err and "InvalidURL" in err, err


def test_a_huge_number_in_the_geometry_file_names_the_key(stopped, tmp_path):
    geo = tmp_path / "geo.toml"
    geo.write_bytes(VALID["geometry"].replace(b"acc_max_mps2 = 12.0", b"acc_max_mps2 = " + b"9" * 400))
    code, out, err = cli(["run", "--set", f'platform.geometry="{geo}"', "--out", str(tmp_path / "run")])
    assert code == 2 and err.count("\n") == 1 and f"{geo}: legs.acc_max_mps2: expected a finite number" in err, err


MD_CASES = [
    ("no model description", None, ["expected modelDescription.xml", "found dummy.txt"]),
    ("not XML", b"this is <not xml", ["expected well-formed XML"]),
    ("not UTF-8", MODEL_DESCRIPTION.replace(b'name="x"', b'name="\xff\xfe"'), ["expected well-formed XML"]),
    ("wrong root", b"<?xml version='1.0'?><foo/>", ["expected a root element <fmiModelDescription", "found <foo>"]),
    ("no fmiVersion", MODEL_DESCRIPTION.replace(b'fmiVersion="2.0" ', b""), ["fmiVersion", "found <fmiModelDescription>"]),
    ("no ModelVariables", MODEL_DESCRIPTION.split(b"<ModelVariables>")[0] + b"</fmiModelDescription>",
     ["expected a <ModelVariables> element"]),
    ("no name", MODEL_DESCRIPTION.replace(b'name="x" ', b""), ["variable #1 <ScalarVariable>", "'name' attribute"]),
    ("bad valueReference", MODEL_DESCRIPTION.replace(b'valueReference="1"', b'valueReference="abc"'),
     ["unsigned integer valueReference", "'abc'"]),
    ("no type", MODEL_DESCRIPTION.replace(b'<Real start="0"/>', b""), ["expected one of <Real>", "found nothing"]),
    ("index out of range", MODEL_DESCRIPTION.replace(b'index="1"', b'index="7"'), ["<Unknown index='7'>", "1..1"]),
]


@pytest.mark.parametrize("case, md, words", MD_CASES, ids=[c[0] for c in MD_CASES])
def test_check_fmu_on_a_malformed_model_description_is_one_line_exit_2(tmp_path, case, md, words):
    fmu = tmp_path / "bad.fmu"
    with zipfile.ZipFile(fmu, "w") as z:
        z.writestr("dummy.txt", "x")
        if md is not None:
            z.writestr("modelDescription.xml", md)
    code, out, err = cli(["check-fmu", str(fmu), "--role", "vehicle"])
    assert code == 2 and err.count("\n") == 1, err
    assert f"{fmu}: not a readable FMU: " in err, err
    for w in words:
        assert w in err, (w, err)


def test_check_fmu_on_random_bytes_says_it_is_no_zip(tmp_path):
    fmu = tmp_path / "r.fmu"
    fmu.write_bytes(os.urandom(64) + b"PK")
    code, out, err = cli(["check-fmu", str(fmu), "--role", "platform"])
    assert code == 2 and err.count("\n") == 1 and "expected a zip archive (an .fmu), found 66 bytes" in err, err


def test_a_full_disk_writing_an_output_is_one_line_naming_the_path(tmp_path):
    """/dev/full answers every write with ENOSPC, whose OSError carries no file name."""
    g = tmp_path / "g.csv"
    g.write_bytes(FOREIGN_TRACE)
    code, out, err = cli(["regress", str(g), str(g), "--junit", "/dev/full"])
    assert code == 2 and err == "hil regress: error: /dev/full: cannot write the JUnit report: No space left on device\n"


def test_an_os_error_line_names_the_path():
    assert os_error_line(FileNotFoundError(2, "No such file or directory", "/x/y")) == "/x/y: No such file or directory"
    assert os_error_line(OSError(28, "No space left on device")) == "No space left on device"
    assert os_error_line(OSError(18, "Invalid cross-device link", "/a", None, "/b")) == \
        "/a -> /b: Invalid cross-device link"


@pytest.mark.parametrize("line, key", [("entry_m = 1e12", "path.entry_m"), ("cone_count = 1e12", "path.cone_count"),
                                       ("target_speed_mps = 1e12", "path.target_speed_mps")])
def test_a_path_scenario_too_large_to_sample_is_refused(stopped, tmp_path, line, key):
    """A road of 1e12 m would be sampled into 1e12 points (memory exhausted, or hours): refused."""
    text = (CONFIGS / "scenarios" / "slalom.toml").read_text()
    sc = tmp_path / "big.toml"
    name = line.split(" = ")[0]
    sc.write_text(re.sub(rf"^{name} = .*$", line, text, flags=re.M))
    code, out, err = cli(["run", "--set", f'run.scenario="{sc}"', "--out", str(tmp_path / "run"), *RUN])
    assert code == 2 and err.count("\n") == 1 and f"{sc}: {key}: expected <=" in err, err


@pytest.mark.parametrize("target", ["os:getcwd", "antigravity:x", "hil.config.bench:DEFAULT_CONFIG", ":"])
def test_a_tuning_file_names_only_hil_parameter_classes(stopped, tmp_path, target):
    """``params_class`` is imported: a file naming any other module would run that module's code."""
    f = tmp_path / "ranges.toml"
    f.write_text(f'params_class = "{target}"\n[[param]]\nkey = "x"\nlow = 0\nhigh = 1\n')
    d = _folder()
    try:
        code, out, err = cli(KINDS["tuning ranges"][2](f, d))
    finally:
        shutil.rmtree(d, ignore_errors=True)
    assert code == 2 and err.count("\n") == 1 and f"{f}: params_class: expected" in err, err


def test_a_folder_given_as_a_config_is_one_line(stopped, tmp_path):
    code, out, err = cli(["run", str(tmp_path), "--out", str(tmp_path / "run")])
    assert code == 2 and err == f"hil run: error: {tmp_path}: expected a TOML file, found a folder\n"
