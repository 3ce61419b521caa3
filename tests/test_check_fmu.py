"""hil check-fmu: passes our FMUs, names what is wrong with a broken one, Model Exchange only,
a binary for another platform, a usable third-party FMU through a config's mapping."""

from __future__ import annotations

import zipfile

import pytest

from hil.fmi.check import check_fmu, main
from hil.fmi.build import ensure_fmu



@pytest.fixture(scope="module")
def fmus(test_fmus):
    return test_fmus


def _errors(problems):
    return [p for p in problems if p.severity == "error"]


@pytest.mark.parametrize("model, role, version", [("stewart_platform", "platform", 2),
                                                  ("stewart_platform", "platform", 3),
                                                  ("vehicle", "vehicle", 2)])
def test_our_fmus_pass(model, role, version, capsys):
    path = ensure_fmu(model, version)
    assert _errors(check_fmu(path, role)) == []
    assert main([str(path), "--role", role]) == 0
    assert "OK" in capsys.readouterr().out


@pytest.mark.slow   # builds broken FMUs with the C compiler
def test_broken_fmu_names_each_problem(fmus, capsys):
    assert main([str(fmus["broken_platform"]), "--role", "platform"]) == 1
    out = capsys.readouterr().out
    lines = [ln for ln in out.splitlines() if ln.startswith("error:")]
    assert len(lines) == 4
    assert any("'pitch_rad'" in ln and "near misses: 'pitch_angle_rad'" in ln for ln in lines)
    assert any("'pos_z_m'" in ln and "Boolean" in ln for ln in lines)
    assert any("'leg3_len_setpoint_m'" in ln and "causality 'parameter'" in ln for ln in lines)
    assert any("'yaw_rad'" in ln and "'s'" in ln and "'rad'" in ln for ln in lines)


def test_thirdparty_fmu_fails_unmapped_and_passes_with_the_config_mapping(fmus, tmp_path, capsys):
    from test_roles import THIRDPARTY_MAPPING
    path = fmus["thirdparty_platform"]
    errs = _errors(check_fmu(path, "platform"))
    assert {p.variable for p in errs} == {f"leg{i}_len_setpoint_m" for i in range(1, 7)} | {
        "pos_x_m", "pos_y_m", "pos_z_m", "roll_rad", "pitch_rad", "yaw_rad"}
    problems = check_fmu(path, "platform", THIRDPARTY_MAPPING)
    assert _errors(problems) == []
    notes = {p.variable for p in problems if p.severity == "note"}
    assert "head_specific_force_x_mps2" in notes and "leg1_len_m" in notes
    cfg = tmp_path / "c.toml"
    rows = [f'{k} = "{v}"' if isinstance(v, str) else
            f"{k} = {{ " + ", ".join(f'{a} = "{b}"' if isinstance(b, str) else f"{a} = {b}" for a, b in v.items()) + " }"
            for k, v in THIRDPARTY_MAPPING.items()]
    cfg.write_text("[platform.mapping]\n" + "\n".join(rows) + "\n")
    assert main([str(path), "--role", "platform", "--config", str(cfg)]) == 0


def test_model_exchange_only(tmp_path, capsys):
    md = """<?xml version="1.0" encoding="UTF-8"?>
<fmiModelDescription fmiVersion="2.0" modelName="me" guid="{00000000-0000-0000-0000-000000000001}">
  <ModelExchange modelIdentifier="me"/>
  <ModelVariables>
    <ScalarVariable name="pos_x_m" valueReference="1" causality="output" variability="continuous"><Real/></ScalarVariable>
  </ModelVariables>
  <ModelStructure><Outputs><Unknown index="1"/></Outputs></ModelStructure>
</fmiModelDescription>
"""
    path = tmp_path / "me.fmu"
    with zipfile.ZipFile(path, "w") as z:
        z.writestr("modelDescription.xml", md)
        z.writestr("binaries/linux64/me.so", b"")
    assert main([str(path), "--role", "platform"]) == 2
    assert "Model Exchange only" in capsys.readouterr().out


def test_binary_for_another_platform_only(tmp_path, capsys):
    src = ensure_fmu("stewart_platform", 2)
    path = tmp_path / "win.fmu"
    with zipfile.ZipFile(src) as zin, zipfile.ZipFile(path, "w") as zout:
        for item in zin.infolist():
            name = item.filename
            if name.startswith("sources/"):
                continue
            if name.startswith("binaries/linux64/"):
                name = name.replace("binaries/linux64/", "binaries/win64/").replace(".so", ".dll")
            zout.writestr(name, zin.read(item.filename))
    assert main([str(path), "--role", "platform"]) == 2
    out = capsys.readouterr().out
    assert "no binary for this machine (linux64)" in out and "win64" in out


def test_usage_errors_exit_2(tmp_path, capsys):
    assert main([str(tmp_path / "missing.fmu"), "--role", "platform"]) == 2
    (tmp_path / "x.fmu").write_text("not a zip")
    assert main([str(tmp_path / "x.fmu"), "--role", "platform"]) == 2
    assert main([str(tmp_path / "x.fmu"), "--role", "driver"]) == 2
