"""Bad FMU-related input is refused with one line naming the file, the key or the variable:
an FMI version key contradicting the .fmu file, an FMI version the bench does not run (or a
model description whose structure is another version's), two role signals on one value
reference, an integer variable for a real role signal, a mapping or parameter entry, and a
parameter the bench sets itself from the platform file or the scenario."""

from __future__ import annotations

import re
import shutil
import zipfile
from pathlib import Path
from types import SimpleNamespace

import pytest

from hil import REPO_ROOT
from hil.bench.builder import fmu_file, open_platform_slave, open_vehicle_slave, resolved_config
from hil.config.bench import load_bench_config
from hil.errors import ConfigError, FmuError
from hil.fmi.build import ensure_fmu
from hil.fmi.check import check_fmu, main as check_main
from hil.fmi.mapping import MapEntry, bind_role, open_role_slave, shared_references
from hil.platform.kinematics import load_platform
from hil.signals import role_for

FMI3_MD = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="3.0" modelName="v3" instantiationToken="{00000000-0000-0000-0000-000000000003}">
  <CoSimulation modelIdentifier="v3"/>
  <ModelVariables>
    <Float64 name="time" valueReference="0" causality="independent" variability="continuous"/>
  </ModelVariables>
  <ModelStructure/>
</fmiModelDescription>
"""


def _rewrite(src: Path, dst: Path, edit) -> Path:
    """A copy of the FMU ``src`` with its modelDescription.xml passed through ``edit``."""
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(dst, "w", zipfile.ZIP_DEFLATED) as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "modelDescription.xml":
                data = edit(data.decode()).encode()
            zout.writestr(item.filename, data)
    return dst


def _md_only(path: Path, md: str) -> Path:
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", md)
    return path


@pytest.fixture(scope="module")
def vehicle_fmu() -> Path:
    return ensure_fmu("vehicle", 2)


@pytest.fixture(scope="module")
def platform_fmu() -> Path:
    return ensure_fmu("stewart_platform", 2)


def _vr(md: str, name: str) -> str:
    return re.search(rf'name="{name}" valueReference="(\d+)"', md).group(1)


# ---- <role>.fmi_version against the file --------------------------------------------------------

def test_an_fmi_version_key_set_against_the_fmu_file_is_refused_naming_the_key(vehicle_fmu, tmp_path):
    cfg = load_bench_config(None, [f'vehicle.fmu="{vehicle_fmu}"', "vehicle.fmi_version=3"])
    with pytest.raises(ConfigError) as e:
        fmu_file(cfg, "vehicle", None)
    assert e.value.key == "vehicle.fmi_version" and "expected 2" in str(e.value) and "found 3" in str(e.value)
    assert str(vehicle_fmu) in str(e.value)
    fmi3 = _md_only(tmp_path / "v3.fmu", FMI3_MD)
    cfg = load_bench_config(None, [f'platform.fmu="{fmi3}"', "platform.fmi_version=2"])
    with pytest.raises(ConfigError, match=r"platform\.fmi_version: expected 3 .* found 2"):
        fmu_file(cfg, "platform", None)
    # in the user's own config file too
    toml = tmp_path / "c.toml"
    toml.write_text(f'[platform]\nfmu = "{fmi3}"\nfmi_version = 2\n')
    with pytest.raises(ConfigError, match=rf"{re.escape(str(toml))}: platform\.fmi_version: expected 3"):
        fmu_file(load_bench_config(toml), "platform", None)


def test_an_fmi_version_left_at_the_default_or_agreeing_follows_the_file(vehicle_fmu, tmp_path):
    fmi3 = _md_only(tmp_path / "v3.fmu", FMI3_MD)
    for sets in ([f'platform.fmu="{fmi3}"'], [f'platform.fmu="{fmi3}"', "platform.fmi_version=3"]):
        cfg = load_bench_config(None, sets)
        assert fmu_file(cfg, "platform", None) == fmi3
        resolved = resolved_config(cfg, {"vehicle": None, "platform": {"fmi_version": "3.0"}})
        assert resolved.platform.fmi_version == 3 and resolved.vehicle == cfg.vehicle
    cfg = load_bench_config(None, [f'vehicle.fmu="{vehicle_fmu}"', "vehicle.fmi_version=2"])
    assert fmu_file(cfg, "vehicle", None) == vehicle_fmu


@pytest.mark.slow   # a bench run (and the FMI 3 vehicle built)
def test_the_run_records_the_fmi_version_it_ran(tmp_path):
    import tomllib

    from hil.bench.bench import run_bench

    fmi3 = ensure_fmu("vehicle", 3)
    cfg = load_bench_config(None, ["run.duration_s=0.2", "run.report=false", 'cueing.algorithm="washout"',
                                   f'vehicle.fmu="{fmi3}"'])
    run_dir, summary = run_bench(cfg, tmp_path / "run")
    assert summary["status"] == "completed", summary["reason"]
    assert summary["fmus"]["vehicle"] == {"fmu": str(fmi3), "file": str(fmi3), "fmi_version": "3.0",
                                          "model_name": "vehicle"}
    assert summary["fmus"]["platform"]["fmi_version"] == "2.0"
    written = tomllib.loads((run_dir / "config.toml").read_text())
    assert written["vehicle"]["fmi_version"] == 3 and written["platform"]["fmi_version"] == 2


# ---- the FMI version and structure of the model description --------------------------------------

def test_an_fmi_1_fmu_is_refused_before_fmpy_reads_it(vehicle_fmu, tmp_path, capsys):
    bad = _rewrite(vehicle_fmu, tmp_path / "v1.fmu", lambda t: t.replace('fmiVersion="2.0"', 'fmiVersion="1.0"'))
    assert check_main([str(bad), "--role", "vehicle"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and 'fmiVersion "1.0": expected 2.0 or 3.0' in err and "fmpy" not in err, err


def test_a_version_claim_that_contradicts_the_structure_is_named(vehicle_fmu, tmp_path, capsys):
    bad = _rewrite(vehicle_fmu, tmp_path / "v3claim.fmu", lambda t: t.replace('fmiVersion="2.0"', 'fmiVersion="3.0"'))
    assert check_main([str(bad), "--role", "vehicle"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "fmpy" not in err and "KeyError" not in err, err
    assert 'fmiVersion "3.0" but the structure is FMI 2 (<ScalarVariable>)' in err, err
    bad = _md_only(tmp_path / "v2claim.fmu", FMI3_MD.replace('fmiVersion="3.0"', 'fmiVersion="2.0"'))
    assert check_main([str(bad), "--role", "vehicle"]) == 2
    err = capsys.readouterr().err
    assert 'fmiVersion "2.0" but <ModelVariables> holds <Float64> (an FMI 3 variable element)' in err, err


# ---- two role signals on one value reference -----------------------------------------------------

def test_two_role_signals_on_one_value_reference_are_refused(vehicle_fmu, tmp_path):
    md = zipfile.ZipFile(vehicle_fmu).read("modelDescription.xml").decode()
    x, y = _vr(md, "head_specific_force_x_mps2"), _vr(md, "head_specific_force_y_mps2")
    bad = _rewrite(vehicle_fmu, tmp_path / "dupvr.fmu",
                   lambda t: t.replace(f'name="head_specific_force_y_mps2" valueReference="{y}"',
                                       f'name="head_specific_force_y_mps2" valueReference="{x}"'))
    errs = [p for p in check_fmu(bad, "vehicle") if p.severity == "error"]
    assert len(errs) == 1, errs
    msg = errs[0].message
    assert "'head_specific_force_x_mps2'" in msg and "'head_specific_force_y_mps2'" in msg
    assert f"valueReference {x} (Real)" in msg
    with pytest.raises(FmuError, match=rf"head_specific_force_y_mps2.*valueReference {x}"):
        open_role_slave(bad, "vehicle")           # the run: our names, no mapping


def test_a_mapping_that_puts_two_role_signals_on_one_variable_names_the_key(platform_fmu, tmp_path):
    probs = [p for p in check_fmu(platform_fmu, "platform", {"pos_x_m": "pos_y_m"}, file="bench.toml")
             if p.severity == "error"]
    assert len(probs) == 1, probs
    assert probs[0].message.startswith("bench.toml: platform.mapping.pos_x_m: ")
    assert "'pos_x_m' and 'pos_y_m'" in probs[0].message and "both on FMU variable 'pos_y_m'" in probs[0].message
    cfg = tmp_path / "c.toml"
    cfg.write_text('[platform.mapping]\nleg1_len_setpoint_m = "leg2_len_setpoint_m"\n')
    with pytest.raises(ConfigError) as e:
        open_platform_slave(load_bench_config(cfg), load_platform(), cfg.parent)
    assert f"{cfg}: platform.mapping.leg1_len_setpoint_m: " in str(e.value)
    assert "duplicate" not in str(e.value)


def test_aliases_of_one_role_signal_are_fine():
    role = role_for("vehicle")
    var = lambda vr, t="Real": SimpleNamespace(type=t, valueReference=vr)  # noqa: E731
    variables = {"yaw_rate_radps": var(5), "r_alias": var(5), "vel_x_mps": var(5, "Integer")}
    resolved = {"yaw_rate_radps": "yaw_rate_radps", "vel_x_mps": "vel_x_mps"}
    assert shared_references(role, resolved, variables, {}) == []
    resolved["vel_y_mps"] = "r_alias"
    [(name, exc)] = shared_references(role, resolved, variables, {"vel_y_mps": MapEntry("r_alias")}, "v.fmu", "c.toml")
    assert {name, exc.key} == {"yaw_rate_radps", "vehicle.mapping.vel_y_mps"} and isinstance(exc, ConfigError)
    assert "'vel_y_mps' and 'yaw_rate_radps'" in str(exc) and "valueReference 5 (Real)" in str(exc)


# ---- types -------------------------------------------------------------------------------------

def test_an_integer_variable_for_a_real_role_signal_is_a_type_error(vehicle_fmu, tmp_path):
    def typ(t):
        i = t.index('name="head_specific_force_y_mps2"')
        j = t.index('<Real unit="m/s2" />', i)
        return t[:j] + "<Integer />" + t[j + len('<Real unit="m/s2" />'):]
    bad = _rewrite(vehicle_fmu, tmp_path / "wrongtype.fmu", typ)
    errs = [p.message for p in check_fmu(bad, "vehicle") if p.variable == "head_specific_force_y_mps2"]
    assert len(errs) == 1 and "is Integer, expected Real (m/s2)" in errs[0] and "unit '1'" not in errs[0], errs
    # with its conversion given in the mapping, an integer variable fills a real signal
    role = role_for("vehicle")
    variables = {s.name: SimpleNamespace(type=s.type if s.type == "Integer" else "Real", valueReference=k, causality=s.causality, unit=s.unit,
                                         declaredType=None) for k, s in enumerate(role.signals)}
    variables["ay_counts"] = SimpleNamespace(type="Integer", valueReference=999, causality="output", unit=None,
                                             declaredType=None)
    bindings, problems = bind_role(role, {"head_specific_force_y_mps2": MapEntry("ay_counts", scale=0.01)},
                                   variables)
    assert problems == [] and bindings["head_specific_force_y_mps2"].scale == 0.01


# ---- parameters --------------------------------------------------------------------------------

def test_an_unknown_parameter_names_the_config_key_and_file(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text("[platform]\nparameters = { nosuch_param = 1.0 }\n")
    with pytest.raises(ConfigError) as e:
        open_platform_slave(load_bench_config(cfg), load_platform(), cfg.parent)
    assert str(e.value).startswith(f"{cfg}: platform.parameters.nosuch_param: ")
    assert "'nosuch_param' is not a variable of the FMU" in str(e.value)


@pytest.mark.parametrize("name, value, origin", [("base_joint_angle_1_rad", 0.1745, "geometry.base_joint_angles_deg[0]"),
                                                 ("leg_len_max_m", 3.0, "legs.len_max_m"),
                                                 ("model", 0, "platform.model")])
def test_a_parameter_the_bench_sets_from_the_platform_file_is_refused(name, value, origin):
    cfg = load_bench_config(None, [f"platform.parameters.{name}={value}"])
    with pytest.raises(ConfigError) as e:
        open_platform_slave(cfg, load_platform(), None)
    assert e.value.key == f"platform.parameters.{name}" and f"change {origin}" in str(e.value)


def test_the_vehicle_initial_speed_is_the_scenarios(tmp_path, capsys):
    cfg = load_bench_config(None, ["vehicle.parameters.initial_speed_mps=3.0"])
    with pytest.raises(ConfigError) as e:
        open_vehicle_slave(cfg, None, 22.22, "scenario.toml")
    assert e.value.key == "vehicle.parameters.initial_speed_mps" and "initial_speed_mps in scenario.toml" in str(e.value)
    toml = tmp_path / "c.toml"
    toml.write_text("[vehicle]\nparameters = { initial_speed_mps = 3.0 }\n")
    assert check_main([str(ensure_fmu("vehicle", 2)), "--role", "vehicle", "--config", str(toml)]) == 2
    assert "vehicle.parameters.initial_speed_mps: expected no entry" in capsys.readouterr().err


def test_a_platform_file_value_the_fmu_refuses_names_the_file_and_key(tmp_path):
    geo = tmp_path / "platform.toml"
    shutil.copy(REPO_ROOT / "configs" / "platform" / "moog_6dof2000e.toml", geo)
    geo.write_text(re.sub(r"(?m)^vel_max_mps\s*=.*$", "vel_max_mps = 1e6", geo.read_text()))
    platform_cfg = load_platform(geo)
    assert platform_cfg.vel_max_mps == 1e6
    with pytest.raises(ConfigError) as e:
        open_platform_slave(load_bench_config(None), platform_cfg, None)
    assert e.value.file == str(geo) and e.value.key == "legs.vel_max_mps", str(e.value)
    assert "leg_vel_max_mps" in str(e.value)
