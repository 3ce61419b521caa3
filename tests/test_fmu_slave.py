"""FMU slaves: the fmpy adapter (a real FMU built from a tiny probe model) and the mock slave."""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import pytest

from hil.errors import FmuError, FmuStepError
from hil.fmi.slave import FmuSlave
from mock_slave import MockSlave
from hil.cosim.master import Execution, FunctionBlock, SlaveBlock
from hil.analysis.recording import TraceRecorder, read_trace

# ------------------------------------------------------------------------------- the probe FMU
# y' = gain*u (exact for piecewise-constant u); fail_mode 1 -> the step returns Discard, 2 -> Error.

_VARIABLES = """\
[model]
name = "probe"
description = "hil master test probe: y' = gain*u, with injectable Discard/Error"
instantiation_token = "{5a1e6c3d-7b1f-4e7a-9a55-0c2d3e4f5a6b}"
default_step_s = 0.001
default_stop_s = 1.0

[[variable]]
name = "u"
type = "Float64"
causality = "input"
variability = "continuous"
unit = "1"
start = 0.0
description = "Integrator input"

[[variable]]
name = "fail_mode"
type = "Int32"
causality = "input"
variability = "discrete"
start = 0
min = 0
max = 2
description = "0 ok, 1 the step returns Discard, 2 the step returns Error"

[[variable]]
name = "gain"
type = "Float64"
causality = "parameter"
variability = "fixed"
unit = "1/s"
start = 1.0
min = -100.0
max = 100.0
description = "Integrator gain"

[[variable]]
name = "y"
type = "Float64"
causality = "output"
variability = "continuous"
unit = "1"
description = "Integrator state"

[[variable]]
name = "positive"
type = "Boolean"
causality = "output"
variability = "discrete"
description = "y > 0"
"""

_CONFIG_H = """\
#ifndef PROBE_CONFIG_H
#define PROBE_CONFIG_H
#define MODEL_IDENTIFIER probe
#define INSTANTIATION_TOKEN "{5a1e6c3d-7b1f-4e7a-9a55-0c2d3e4f5a6b}"
typedef struct { double y; } Internal;
#endif
"""

_MODEL_C = """\
#include "model.h"

static void outputs(ModelInstance *comp)
{
    comp->d.v.y = comp->d.x.y;
    comp->d.v.positive = comp->d.x.y > 0.0;
}

Status model_initialize(ModelInstance *comp) { comp->d.x.y = 0.0; outputs(comp); return OK; }

Status model_do_step(ModelInstance *comp, double h_s)
{
    if (comp->d.v.fail_mode == 1) { logError(comp, "probe: step rejected (fail_mode 1)"); return Discard; }
    if (comp->d.v.fail_mode == 2) { logError(comp, "probe: integrator blew up (fail_mode 2)"); return Error; }
    comp->d.x.y += comp->d.v.gain * comp->d.v.u * h_s;
    outputs(comp);
    return OK;
}

Status model_update_outputs(ModelInstance *comp) { outputs(comp); return OK; }
"""


@pytest.fixture(scope="module", params=[2, 3], ids=["fmi2", "fmi3"])
def probe_fmu(request, test_fmu_dir) -> Path:
    fmus = pytest.importorskip("hil.fmi.build", reason="hil.fmi.build (FMU builder) not available yet")
    import hil

    framework = getattr(fmus, "FRAMEWORK_DIR", hil.REPO_ROOT / "fmus" / "framework")
    if not (framework / f"fmi{request.param}.c").exists():
        pytest.skip(f"the FMU framework has no FMI {request.param} binding yet")
    model = test_fmu_dir / "probe_model"
    model.mkdir(parents=True, exist_ok=True)
    for name, text in (("variables.toml", _VARIABLES), ("config.h", _CONFIG_H), ("model.c", _MODEL_C)):
        if not (model / name).is_file() or (model / name).read_text() != text:   # unchanged: no rebuild
            (model / name).write_text(text)
    return Path(fmus.ensure_fmu(model, request.param, test_fmu_dir))


def test_fmu_slave_integrates_and_reports_types_units(probe_fmu):
    with FmuSlave(probe_fmu, "p", {"gain": 2.5}) as s:
        assert s.fmi_version in ("2.0", "3.0") and s.can_get_set_state
        u = s.inputs(["u", "fail_mode"])
        y = s.outputs(["y", "positive"])
        assert y.units == ["1", ""] and s.units["gain"] == "1/s"
        assert y.get() == [0.0, 0.0]
        u.set([-0.4, 0])
        for k in range(100):
            s.do_step(k * 0.001, 0.001)
        yv, pos = y.get()
        assert yv == pytest.approx(2.5 * -0.4 * 0.1, rel=1e-12) and pos == 0.0
        assert s.time_s == pytest.approx(0.1)


def test_fmu_slave_state_rollback_after_discard(probe_fmu):
    with FmuSlave(probe_fmu, "p") as s:
        u, y = s.inputs(["u", "fail_mode"]), s.outputs(["y"])
        u.set([1.0, 0])
        s.do_step(0.0, 0.01)
        snap = s.get_state()
        u.set([1.0, 1])
        with pytest.raises(FmuStepError, match=r"discard.*t = 0\.01 s.*step rejected"):
            s.do_step(0.01, 0.01)
        with pytest.raises(FmuError, match="cannot step"):
            s.do_step(0.01, 0.01)                       # never retried silently
        s.set_state(snap)
        u.set([1.0, 0])
        s.do_step(0.01, 0.01)
        assert y.get() == [pytest.approx(0.02, rel=1e-12)]
        s.free_state(snap)


def test_fmu_error_carries_the_logged_message_and_close_is_idempotent(probe_fmu):
    s = FmuSlave(probe_fmu, "p")
    s.inputs(["fail_mode"]).set([2])
    with pytest.raises(FmuStepError, match=r"Error in the step from t = 0\.5 s.*integrator blew up"):
        s.do_step(0.5, 0.001)
    s.close()
    s.close()


def test_a_failing_fmi_call_in_close_is_logged_and_the_instance_still_freed(probe_fmu, monkeypatch, caplog):
    """close() never raises, but it says what failed: the FMU file, the instance and the FMI call,
    on the hil.fmi logger; freeInstance still runs after a failing terminate."""
    from fmpy import fmi2, fmi3

    freed = []
    s = FmuSlave(probe_fmu, "probe_instance")
    cls = fmi2.FMU2Slave if s.fmi_version.startswith("2") else fmi3.FMU3Slave
    free_instance = cls.freeInstance

    def broken_terminate(self):
        raise RuntimeError("terminate blew up")

    def counted_free(self):
        freed.append(True)
        return free_instance(self)

    monkeypatch.setattr(cls, "terminate", broken_terminate)
    monkeypatch.setattr(cls, "freeInstance", counted_free)
    with caplog.at_level("WARNING", logger="hil.fmi"):
        s.close()
    [rec] = [r for r in caplog.records if r.name == "hil.fmi"]
    assert "probe" in rec.getMessage() and "probe_instance" in rec.getMessage() and "terminate" in rec.getMessage()
    assert rec.exc_info and "terminate blew up" in str(rec.exc_info[1])
    assert freed == [True]


def test_fmu_reset_returns_to_start_with_the_same_parameters(probe_fmu):
    with FmuSlave(probe_fmu, "p", {"gain": -3.0}) as s:
        u, y = s.inputs(["u"]), s.outputs(["y"])
        u.set([1.0])
        s.do_step(0.0, 0.1)
        s.reset()
        assert y.get() == [0.0] and s.time_s == 0.0
        u.set([1.0])
        s.do_step(0.0, 0.1)
        assert y.get() == [pytest.approx(-0.3, rel=1e-12)]


def test_fmu_variable_and_parameter_errors(probe_fmu):
    with pytest.raises(FmuError, match=r"parameter 'gian'.*did you mean 'gain'"):
        FmuSlave(probe_fmu, "p", {"gian": 2.0})
    with pytest.raises(FmuError, match=r"'y' has causality 'output', expected 'parameter'"):
        FmuSlave(probe_fmu, "p", {"y": 2.0})
    with pytest.raises(FmuError, match=r"gain.*outside"):           # the FMU's own range check
        FmuSlave(probe_fmu, "p", {"gain": 1e3})
    with FmuSlave(probe_fmu, "p") as s:
        with pytest.raises(FmuError, match=r"no variable 'uu'.*did you mean 'u'"):
            s.inputs(["uu"])
        with pytest.raises(FmuError, match=r"'y' has causality 'output', expected 'input'"):
            s.inputs(["y"])
        with pytest.raises(FmuError, match=r"no variable 'yy'"):
            s.outputs(["yy"])
        with pytest.raises(FmuStepError, match=r"non-finite input.*u = nan"):
            s.inputs(["u"]).set([math.nan])
        with pytest.raises(FmuError, match="expected 1 input values"):
            s.inputs(["u"]).set([1.0, 2.0])
        with pytest.raises(FmuStepError, match=r"Set(Integer|Int32) failed.*fail_mode = 5 is outside"):
            s.inputs(["u", "fail_mode"]).set([0.0, 5])


def test_fmu_in_the_master_discard_fails_the_run_with_a_flushed_trace(probe_fmu, tmp_path):
    slave = FmuSlave(probe_fmu, "probe", {"gain": 1.0})
    u, y = slave.inputs(["u", "fail_mode"]), slave.outputs(["y"])
    last = {"y": 0.0}

    def before(k, t):
        u.set([1.0, 1 if k == 40 else 0])

    def after(k, t):
        last["y"] = y.get()[0]

    rec = TraceRecorder(tmp_path / "trace.csv", [("y", "1", lambda: last["y"])], period_ticks=10)
    ex = Execution(0.001, [SlaveBlock("probe", slave, 1, before=before, after=after)], observers=[rec])
    res = ex.run(100)
    slave.close()
    assert res.status == "failed" and "discard" in res.reason and isinstance(res.exception, FmuStepError)
    assert res.ticks == 40
    _, _, data = read_trace(tmp_path / "trace.csv")
    assert data[:, 0].tolist() == [0.0, 0.01, 0.02, 0.03, 0.04]
    assert data[:, 1] == pytest.approx(data[:, 0], rel=1e-12)   # y = t for u = 1, gain 1


# ---------------------------------------------------------------------------- bad FMU files

_ME_ONLY = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="me" guid="{00000000-0000-0000-0000-000000000001}"
  numberOfEventIndicators="0">
  <ModelExchange modelIdentifier="me"/>
  <ModelVariables>
    <ScalarVariable name="x" valueReference="0" causality="output" variability="continuous"
      initial="calculated"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""


def test_model_exchange_only_fmu_is_rejected_naming_the_file(tmp_path):
    path = tmp_path / "me_only.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", _ME_ONLY)
    with pytest.raises(FmuError, match=r"me_only\.fmu: Model Exchange only"):
        FmuSlave(path)


def test_missing_or_garbage_fmu(tmp_path):
    with pytest.raises(FmuError, match="not found"):
        FmuSlave(tmp_path / "nope.fmu")
    bad = tmp_path / "bad.fmu"
    bad.write_bytes(b"not a zip")
    with pytest.raises(FmuError, match=r"bad\.fmu: not a readable FMU"):
        FmuSlave(bad)


# -------------------------------------------------------------------------------- mock slave

def _mock_integrator(fail_at=None, mode="discard"):
    def step(t_s, h_s, v):
        if fail_at is not None and abs(t_s - fail_at) < 1e-12:
            return (mode, "mock failure")
        v["y"] += v["gain"] * v["u"] * h_s
        return None

    return MockSlave(step, inputs={"u": 0.0}, outputs={"y": 0.0}, parameters={"gain": 1.0},
                     parameter_values={"gain": 0.5}, units={"y": "m"})


def test_mock_slave_in_a_multirate_execution():
    m = _mock_integrator()
    u, y = m.inputs(["u"]), m.outputs(["y"])
    seen = []
    ex = Execution(0.001, [FunctionBlock("drive", 10, lambda k, t, h: u.set([t])),
                           SlaveBlock("int", m, 1),
                           FunctionBlock("read", 10, lambda k, t, h: seen.append(y.get()[0]), offset_ticks=9)])
    assert ex.run(100).status == "completed"
    # u held at t_j = 0.01*j over [t_j, t_j + 0.01): y(0.01*(j+1)) = 0.5 * 0.01 * sum_{i<=j} 0.01*i
    expected = [0.5 * 0.01 * sum(0.01 * i for i in range(j + 1)) for j in range(10)]
    assert seen == pytest.approx(expected, rel=1e-12)
    assert y.units == ["m"]


@pytest.mark.parametrize("mode,match", [("discard", "discard"), ("error", "Error.*mock failure")])
def test_mock_slave_maps_statuses_like_an_fmu(mode, match):
    m = _mock_integrator(fail_at=0.003, mode=mode)
    m.inputs(["u"]).set([1.0])
    res = Execution(0.001, [SlaveBlock("int", m, 1)]).run(10)
    assert res.status == "failed" and res.ticks == 3
    assert isinstance(res.exception, FmuStepError)
    import re
    assert re.search(match, res.reason) and "t = 0.003 s" in res.reason


def test_mock_slave_state_nan_and_errors():
    m = _mock_integrator()
    m.inputs(["u"]).set([2.0])
    m.do_step(0.0, 1.0)
    snap = m.get_state()
    m.do_step(1.0, 1.0)
    m.set_state(snap)
    assert m.outputs(["y"]).get() == [1.0] and m.time_s == 1.0
    m.values["y"] = math.inf
    with pytest.raises(FmuStepError, match=r"non-finite output.*y = inf"):
        m.outputs(["y"]).get()
    with pytest.raises(FmuError, match=r"no variable 'gian'.*'gain'"):
        m.outputs(["gian"])
    with pytest.raises(FmuError, match="causality 'parameter'"):
        m.inputs(["gain"])
    m.reset()
    assert m.outputs(["y", "gain"]).get() == [0.0, 0.5]


def test_ports_of_a_closed_slave_raise_instead_of_calling_the_fmu(probe_fmu):
    """Ports call the FMU with prebuilt ctypes arguments; after close they refuse (FmuError)."""
    s = FmuSlave(probe_fmu, "p", {"gain": 2.0})
    u, y, mixed = s.inputs(["u"]), s.outputs(["y"]), s.outputs(["positive", "y"])
    u.set([0.5])
    s.do_step(0.0, 0.1)
    assert y.get() == [pytest.approx(0.1, rel=1e-12)] and mixed.get() == [1.0, pytest.approx(0.1, rel=1e-12)]
    s.close()
    for call in (lambda: u.set([0.5]), y.get, mixed.get):
        with pytest.raises(FmuError, match="closed"):
            call()


# ------------------------------------------------------------------- the fmpy API the slave uses
# hil.fmi.slave calls fmpy's typed FMI functions with positional argument tuples built once
# (instance, value references, count(s), buffer) and fmpy's classes by keyword: a changed fmpy
# must fail here, naming what changed, rather than deep inside a run. pyproject.toml pins fmpy
# to the range this was checked on.

_RAW_CALLS = {
    "FMU2Slave": {**{f"fmi2{v}{t}": ["c", "vr", "nvr", "value"] for v in ("Get", "Set")
                     for t in ("Real", "Integer", "Boolean")},
                  "fmi2DoStep": ["c", "currentCommunicationPoint", "communicationStepSize",
                                 "noSetFMUStatePriorToCurrentPoint"]},
    "FMU3Slave": {**{f"fmi3{v}{t}": ["instance", "valueReferences", "nValueReferences", "values", "nValues"]
                     for v in ("Get", "Set") for t in ("Float64", "Int32", "Boolean")},
                  "fmi3DoStep": ["instance", "currentCommunicationPoint", "communicationStepSize",
                                 "noSetFMUStatePriorToCurrentPoint", "eventHandlingNeeded", "terminateSimulation",
                                 "earlyReturn", "lastSuccessfulTime"]},
}
_METHODS = {
    "FMU2Slave": {"instantiate": ["callbacks", "loggingOn"], "setupExperiment": ["startTime"],
                  "enterInitializationMode": [], "exitInitializationMode": [], "getRealStatus": ["kind"],
                  "getFMUstate": [], "setFMUstate": ["state"], "freeFMUstate": ["state"], "reset": [],
                  "terminate": [], "freeInstance": []},
    "FMU3Slave": {"instantiate": ["loggingOn", "logMessage"], "enterInitializationMode": ["startTime"],
                  "exitInitializationMode": [], "getFMUState": [], "setFMUState": ["state"],
                  "freeFMUState": ["state"], "reset": [], "terminate": [], "freeInstance": []},
}


def test_the_fmpy_functions_the_slave_calls_have_the_expected_signatures():
    import inspect

    import fmpy
    from fmpy import fmi1, fmi2, fmi3, logging as fmpy_logging

    classes = {"FMU2Slave": fmi2.FMU2Slave, "FMU3Slave": fmi3.FMU3Slave}
    changed = []
    for cls_name, calls in _RAW_CALLS.items():        # positional: the exact parameter list
        for name, params in calls.items():
            fn = getattr(classes[cls_name], name, None)
            got = None if fn is None else list(inspect.signature(fn).parameters)[1:]
            if got != params:
                changed.append(f"{cls_name}.{name}{tuple(params)} is now {got}")
    for cls_name, methods in _METHODS.items():        # by keyword: the keywords used exist
        for name, keywords in methods.items():
            fn = getattr(classes[cls_name], name, None)
            got = set() if fn is None else set(inspect.signature(fn).parameters)
            if fn is None or not set(keywords) <= got:
                changed.append(f"{cls_name}.{name}: expected keywords {keywords}, found {sorted(got)}")
    for mod, names in ((fmpy, ("read_model_description", "extract", "calloc", "free")),
                       (fmi2, ("fmi2Real", "fmi2Integer", "fmi2Boolean", "fmi2ValueReference", "fmi2CallbackFunctions",
                               "fmi2CallbackLoggerTYPE", "fmi2CallbackAllocateMemoryTYPE", "fmi2CallbackFreeMemoryTYPE")),
                       (fmi3, ("fmi3Float64", "fmi3Int32", "fmi3Boolean", "fmi3ValueReference")),
                       (fmi1, ("FMICallException",)), (fmpy_logging, ("addLoggerProxy",))):
        changed += [f"{mod.__name__}.{n} is gone" for n in names if not hasattr(mod, n)]
    assert fmi2.fmi2LastSuccessfulTime == 2                       # the FMI 2 status kind's value
    assert {"filename", "validate"} <= set(inspect.signature(fmpy.read_model_description).parameters)
    assert {"filename", "unzipdir"} <= set(inspect.signature(fmpy.extract).parameters)
    assert [f for f, _ in fmi2.fmi2CallbackFunctions._fields_][:3] == ["logger", "allocateMemory", "freeMemory"]
    assert not changed, f"fmpy {fmpy.__version__} changed the API hil.fmi.slave uses:\n" + "\n".join(changed)
