"""hil.fmi.build and fmus/framework: build the oscillator test model as FMI 2 and FMI 3 FMUs, validate,
simulate against the analytic damped-oscillator solution, FMU state rollback, source-FMU rebuild,
error statuses, staleness, malformed variables.toml, missing tools."""

from __future__ import annotations

import ctypes
import math
import os
import shutil
import zipfile
from pathlib import Path

import fmpy
import numpy as np
import pytest
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import FMU2Slave, fmi2CallbackFunctions, fmi2CallbackLoggerTYPE
from fmpy.fmi3 import FMU3Slave
from fmpy.validation import validate_fmu

import hil
from hil.fmi import build as fmus
from hil.errors import BuildError, ConfigError

OSC = hil.REPO_ROOT / "tests" / "fmu_models" / "oscillator"
VERSIONS = (2, 3)
M_KG, K_NPM, C_NSPM, X0_M, V0_MPS = 1.0, 39.47841760435743, 0.4, 0.1, 0.0


@pytest.fixture(scope="module")
def built(test_fmu_dir) -> dict[int, Path]:
    """The oscillator FMUs, built when missing or older than a source (the rebuild tests build
    their own copies)."""
    return {v: fmus.ensure_fmu(OSC, v, test_fmu_dir) for v in VERSIONS}


def analytic_x(t: np.ndarray, force_n: float, m=M_KG, k=K_NPM, c=C_NSPM, x0=X0_M, v0=V0_MPS) -> np.ndarray:
    """Underdamped m x'' + c x' + k x = F (constant F) from x(0) = x0, x'(0) = v0."""
    wn = math.sqrt(k / m)
    zeta = c / (2.0 * math.sqrt(k * m))
    wd = wn * math.sqrt(1.0 - zeta ** 2)
    xs = force_n / k
    a = x0 - xs
    b = (v0 + zeta * wn * a) / wd
    return xs + np.exp(-zeta * wn * t) * (a * np.cos(wd * t) + b * np.sin(wd * t))


class Slave:
    """An instantiated, initialised oscillator FMU with its log messages collected."""

    def __init__(self, fmu: Path, version: int, tmp: Path, **start: float):
        self.messages: list[str] = []
        md = fmpy.read_model_description(fmu)
        self.vr = {v.name: v.valueReference for v in md.modelVariables}
        unzip = fmpy.extract(fmu, unzipdir=tmp / f"unzip{version}")
        kw = dict(guid=md.guid, unzipDirectory=unzip, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="osc")
        self.version = version
        if version == 2:
            self.fmu = FMU2Slave(**kw)
            cb = fmi2CallbackFunctions()
            cb.logger = fmi2CallbackLoggerTYPE(self._log2)
            cb.allocateMemory = fmpy.fmi2.defaultCallbacks.allocateMemory
            cb.freeMemory = fmpy.fmi2.defaultCallbacks.freeMemory
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(ctypes.byref(cb))
            self._cb = cb
            self.fmu.instantiate(callbacks=cb)
            self.fmu.setupExperiment(startTime=0.0)
        else:
            self.fmu = FMU3Slave(**kw)
            self.fmu.instantiate(logMessage=self._log3)
        self.fmu.enterInitializationMode()
        for name, value in start.items():
            self.set(name, value)
        self.fmu.exitInitializationMode()

    def _log2(self, env, name, status, category, message):
        self.messages.append(message.decode())

    def _log3(self, env, status, category, message):
        self.messages.append(message.decode())

    def set(self, name: str, value: float) -> None:
        if self.version == 2:
            self.fmu.setReal([self.vr[name]], [value])
        else:
            self.fmu.setFloat64([self.vr[name]], [value])

    def get(self, *names: str) -> list[float]:
        vrs = [self.vr[n] for n in names]
        return list(self.fmu.getReal(vrs) if self.version == 2 else self.fmu.getFloat64(vrs))

    def steps(self, k0: int, n: int, dt_s: float) -> list[list[float]]:
        rows = []
        for k in range(k0, k0 + n):
            self.fmu.doStep(k * dt_s, dt_s)  # integer ticks: t = k*dt
            rows.append(self.get("position_m", "velocity_mps"))
        return rows

    def close(self) -> None:
        self.fmu.terminate()
        self.fmu.freeInstance()


@pytest.mark.parametrize("version", VERSIONS)
def test_built_fmu_validates_and_contains_binary_and_sources(built, version):
    fmu = built[version]
    assert fmu.name == ("oscillator.fmu" if version == 2 else "oscillator-fmi3.fmu")
    assert validate_fmu(str(fmu)) == []
    names = zipfile.ZipFile(fmu).namelist()
    platform = "linux64" if version == 2 else "x86_64-linux"
    assert f"binaries/{platform}/oscillator.so" in names
    for src in ("model.c", "config.h", "variables.h", "framework.c", f"fmi{version}.c",
                f"fmi{version}Functions.h"):
        assert f"sources/{src}" in names
    md = fmpy.read_model_description(fmu)
    assert md.coSimulation.canGetAndSetFMUstate and md.coSimulation.canSerializeFMUstate
    assert md.coSimulation.canHandleVariableCommunicationStepSize
    assert not md.coSimulation.needsExecutionTool
    assert md.guid == "{3b1f6a52-7c1e-4d0a-9e55-0b9c2f8e7a11}"
    assert {o.variable.name for o in md.outputs} == {"position_m", "velocity_mps",
                                                     "acceleration_mps2", "rk4_steps"}
    units = {u.name: u.baseUnit for u in md.unitDefinitions}
    assert (units["N.s/m"].kg, units["N.s/m"].m, units["N.s/m"].s) == (1, 0, -1)
    assert (units["N/m"].kg, units["N/m"].s) == (1, -2)
    assert float(md.defaultExperiment.stepSize) == 0.001
    assert float(md.defaultExperiment.stopTime) == 10.0


@pytest.mark.parametrize("version", VERSIONS)
@pytest.mark.parametrize("step_s", [0.001, 0.01])
def test_simulation_matches_analytic_solution(built, version, step_s):
    force_n = 2.0
    res = fmpy.simulate_fmu(str(built[version]), stop_time=10.0, step_size=step_s,
                            output_interval=step_s, start_values={"force_n": force_n},
                            output=["position_m", "velocity_mps", "acceleration_mps2", "rk4_steps"])
    t = res["time"]
    assert t[-1] == pytest.approx(10.0)
    x_ref = analytic_x(t, force_n)
    assert np.max(np.abs(res["position_m"] - x_ref)) < 1e-8
    # acceleration output is the equation of motion itself
    a_ref = (force_n - C_NSPM * res["velocity_mps"] - K_NPM * res["position_m"]) / M_KG
    np.testing.assert_allclose(res["acceleration_mps2"], a_ref, atol=1e-9)
    # sub-stepping: 0.5 ms internal steps whatever the communication step
    assert res["rk4_steps"][-1] == 20000


@pytest.mark.parametrize("version", VERSIONS)
def test_fmu_state_rolls_back_exactly(built, version, tmp_path):
    s = Slave(built[version], version, tmp_path, force_n=1.0)
    dt = 0.001
    s.steps(0, 500, dt)
    state = s.fmu.getFMUState() if version == 3 else s.fmu.getFMUstate()
    s.set("force_n", -3.0)
    first = s.steps(500, 300, dt)
    # restore from the state, then from its serialized bytes: the step sequence repeats exactly
    get_, set_, ser, deser, free = (("getFMUstate", "setFMUstate", "serializeFMUstate",
                                     "deSerializeFMUstate", "freeFMUstate") if version == 2 else
                                    ("getFMUState", "setFMUState", "serializeFMUState",
                                     "deserializeFMUState", "freeFMUState"))
    getattr(s.fmu, set_)(state)
    assert s.get("force_n") == [1.0]  # inputs are part of the state
    blob = getattr(s.fmu, ser)(state)
    getattr(s.fmu, free)(state)
    s.set("force_n", -3.0)
    again = s.steps(500, 300, dt)
    restored = getattr(s.fmu, deser)(blob)
    getattr(s.fmu, set_)(restored)
    getattr(s.fmu, free)(restored)
    s.set("force_n", -3.0)
    third = s.steps(500, 300, dt)
    assert first == again == third
    assert first[0] != first[-1]
    s.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_bad_calls_give_error_status_and_name_the_variable(built, version, tmp_path):
    s = Slave(built[version], version, tmp_path)
    with pytest.raises(FMICallException):
        s.set("position_m", 1.0)
    assert any("position_m" in m and "output" in m for m in s.messages)
    with pytest.raises(FMICallException):
        s.set("force_n", float("nan"))
    assert any("force_n" in m and "finite" in m for m in s.messages)
    with pytest.raises(FMICallException):
        s.set("mass_kg", 2.0)  # fixed parameter after initialisation
    assert any("mass_kg" in m and "fixed" in m for m in s.messages)
    s.set("damping_ns_per_m", 0.8)  # tunable: allowed
    with pytest.raises(FMICallException):
        s.fmu.doStep(0.0, 0.0)
    assert any("step size must be > 0" in m for m in s.messages)
    # a step from a point other than the FMU's time is accepted (the master owns time)
    s.fmu.doStep(5.0, 0.001)
    assert (s.fmu.getReal([0]) if version == 2 else s.fmu.getFloat64([0]))[0] == pytest.approx(5.001)
    s.close()


@pytest.mark.parametrize("version", VERSIONS)
def test_non_finite_output_is_an_error_naming_it(built, version, tmp_path):
    # m = 1e-6 kg: w*h_int = 3.1 is outside RK4's stability region, the state blows up to inf/NaN
    s = Slave(built[version], version, tmp_path, mass_kg=1e-6)
    with pytest.raises(FMICallException):
        for k in range(100):
            s.fmu.doStep(k * 0.1, 0.1)
    assert any("is not finite" in m and ("position_m" in m or "velocity_mps" in m
                                         or "acceleration_mps2" in m) for m in s.messages)
    s.fmu.freeInstance()


@pytest.mark.slow   # C compiler runs
@pytest.mark.parametrize("version", VERSIONS)
def test_source_fmu_rebuilds_with_fmpy(built, version, tmp_path, monkeypatch):
    from fmpy.build import build_platform_binary

    unzip = Path(fmpy.extract(built[version], unzipdir=tmp_path / "src"))
    shutil.rmtree(unzip / "binaries")
    monkeypatch.setenv("PATH", fmus._tool_env()["PATH"])
    (tmp_path / "cmake").mkdir()
    build_platform_binary(unzip, build_dir=tmp_path / "cmake")
    opts = dict(stop_time=1.0, step_size=0.01, output_interval=0.01, start_values={"force_n": 1.0})
    rebuilt = fmpy.simulate_fmu(str(unzip), **opts)
    original = fmpy.simulate_fmu(str(built[version]), **opts)
    np.testing.assert_array_equal(rebuilt["position_m"], original["position_m"])


@pytest.mark.slow   # C compiler runs
def test_ensure_fmu_rebuilds_only_when_stale(tmp_path):
    model = tmp_path / "oscillator"
    shutil.copytree(OSC, model)
    out = tmp_path / "out"
    p1 = fmus.ensure_fmu(model, 2, out)
    assert p1 == out / "oscillator.fmu" and p1.is_file()
    m1 = p1.stat().st_mtime_ns
    assert fmus.ensure_fmu(model, 2, out).stat().st_mtime_ns == m1  # fresh: not rebuilt
    future = p1.stat().st_mtime + 10.0
    os.utime(model / "model.c", (future, future))
    p2 = fmus.ensure_fmu(model, 2, out)
    assert p2 == p1 and p2.stat().st_mtime_ns != m1
    assert validate_fmu(str(p2)) == []
    assert not [p for p in out.iterdir() if p.suffix != ".fmu" and not p.name.endswith(".lock")]


def test_env_var_sets_default_output_dir(tmp_path, monkeypatch):
    monkeypatch.setenv("HIL_FMU_DIR", str(tmp_path))
    assert fmus.fmu_path("vehicle", 3) == tmp_path / "vehicle-fmi3.fmu"
    monkeypatch.delenv("HIL_FMU_DIR")
    assert fmus.fmu_path("vehicle") == hil.REPO_ROOT / "build" / "fmus" / "vehicle.fmu"


def test_main_build_prints_paths(built, capsys):
    out = built[2].parent
    assert fmus.main_build([str(OSC), "--fmi", "both", "--out", str(out)]) == 0
    printed = capsys.readouterr().out.split()
    assert printed == [str(built[2]), str(built[3])]


def _write_toml(tmp_path: Path, old: str, new: str) -> Path:
    model = tmp_path / "oscillator"
    shutil.copytree(OSC, model)
    text = (model / "variables.toml").read_text()
    assert old in text
    (model / "variables.toml").write_text(text.replace(old, new, 1))
    return model


@pytest.mark.parametrize("old,new,variable,expect", [
    ('unit = "kg"\n', 'unti = "kg"\n', "mass_kg", "did you mean 'unit'"),
    ('unit = "kg"\n', '', "mass_kg", "needs a unit"),
    ('unit = "kg"\n', 'unit = "furlong"\n', "mass_kg", "unknown unit"),
    ('causality = "input"', 'causality = "inptu"', "force_n", "did you mean 'input'"),
    ('start = 0.0\ndescription = "External', 'description = "External', "force_n", "needs a start"),
    ('start = 1.0\nmin = 1e-6', 'start = 0.0\nmin = 1e-6', "mass_kg", "outside [min, max]"),
    ('name = "v0_mps"', 'name = "x0_m"', "x0_m", "duplicate"),
    ('variability = "discrete"\ndescription = "Number', 'variability = "continuous"\ndescription = "Number',
     "rk4_steps", "cannot be continuous"),
    ('start = true', 'start = 1', "force_enabled", "expected true or false"),
])
def test_malformed_variables_toml_names_file_and_variable(tmp_path, old, new, variable, expect):
    model = _write_toml(tmp_path, old, new)
    with pytest.raises(ConfigError) as err:
        fmus.load_model_spec(model)
    msg = str(err.value)
    assert str(model / "variables.toml") in msg and f"'{variable}'" in msg and expect in msg


def test_output_with_start_and_token_mismatch_are_rejected(tmp_path):
    model = _write_toml(tmp_path, 'name = "position_m"\n', 'name = "position_m"\nstart = 0.0\n')
    with pytest.raises(ConfigError, match=r"position_m.*remove start"):
        fmus.build(model, tmp_path / "out")
    model2 = _write_toml(tmp_path / "b", "0b9c2f8e7a11", "0b9c2f8e7a12")
    with pytest.raises(ConfigError, match=r"config.h.*INSTANTIATION_TOKEN"):
        fmus.load_model_spec(model2)


def test_units_parse_to_base_units():
    assert fmus.unit_base("N.s/m") == (1.0, {"kg": 1, "s": -1})
    assert fmus.unit_base("kg.m2") == (1.0, {"kg": 1, "m": 2})
    assert fmus.unit_base("rad/s2") == (1.0, {"s": -2, "rad": 1})
    assert fmus.unit_base("1") == (1.0, {})
    assert fmus.unit_base("1/s") == fmus.unit_base("Hz")
    f, e = fmus.unit_base("deg/s")
    assert f == pytest.approx(math.pi / 180) and e == {"s": -1, "rad": 1}
    assert fmus.unit_base("mm") == (1e-3, {"m": 1})
    with pytest.raises(ValueError, match="unknown unit"):
        fmus.unit_base("m/sec")


def test_missing_compiler_and_compile_error_are_build_errors(tmp_path, monkeypatch):
    model = tmp_path / "oscillator"
    shutil.copytree(OSC, model)
    (model / "model.c").write_text((model / "model.c").read_text().replace("return OK;\n}\n\nStatus model_do_step",
                                                                        "return OK\n}\n\nStatus model_do_step"))
    with pytest.raises(BuildError, match=r"(?s)compiling oscillator.*model\.c.*error") as err:
        fmus.build(model, tmp_path / "out")
    assert f"{model / 'model.c'}:" in str(err.value)  # points at the user's file, not a temp copy
    assert not (tmp_path / "out" / "oscillator.fmu").exists()
    empty = tmp_path / "empty"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    env = fmus._tool_env()
    if shutil.which("cmake", path=env["PATH"]):
        with pytest.raises(BuildError, match="apt-get install gcc"):
            fmus.build(OSC, tmp_path / "out")
    monkeypatch.setattr(fmus, "_tool_env", lambda: {"PATH": str(empty)})
    with pytest.raises(BuildError, match="pip install cmake"):
        fmus.build(OSC, tmp_path / "out")


@pytest.mark.slow   # C compiler runs in parallel processes
def test_parallel_ensure_fmu_builds_once(tmp_path, monkeypatch):
    import threading

    calls = []
    real = fmus._build_unlocked

    def counting(*args):
        calls.append(args)
        return real(*args)

    monkeypatch.setattr(fmus, "_build_unlocked", counting)
    out = tmp_path / "out"
    results, errors = [], []

    def worker():
        try:
            results.append(fmus.ensure_fmu(OSC, 3, out))
        except Exception as exc:  # surfaced by the assert below
            errors.append(exc)

    threads = [threading.Thread(target=worker) for _ in range(3)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert errors == [] and len(calls) == 1
    assert results == [out / "oscillator-fmi3.fmu"] * 3
    assert validate_fmu(str(results[0])) == []


@pytest.mark.parametrize("version", VERSIONS)
def test_boolean_and_int32_access(built, version, tmp_path):
    s = Slave(built[version], version, tmp_path, force_n=5.0)
    vr_en, vr_n = s.vr["force_enabled"], s.vr["rk4_steps"]
    get_b = s.fmu.getBoolean
    get_i = s.fmu.getInteger if version == 2 else s.fmu.getInt32
    assert list(get_b([vr_en])) == [True]
    s.fmu.setBoolean([vr_en], [False])  # tunable: the force is now ignored
    rows = s.steps(0, 1000, 0.001)
    assert rows[-1][0] == pytest.approx(float(analytic_x(np.array(1.0), 0.0)), abs=1e-9)
    assert list(get_i([vr_n])) == [2000]
    with pytest.raises(FMICallException):
        (s.fmu.setInteger if version == 2 else s.fmu.setInt32)([vr_n], [0])  # an output
    with pytest.raises(FMICallException):
        get_i([s.vr["position_m"]])  # a Float64 read as an integer
    assert any("position_m" in m and "Float64" in m for m in s.messages)
    s.close()
