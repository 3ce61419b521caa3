"""The platform's drives through the bench (issue #29): the optional actuator signals, the trace's
``actuators`` group, ``metrics.actuators`` of summary.json, the report's force figure, the suite's
force use and ``hil check-fmu`` with and without force outputs."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from hil import trace_schema as ts
from hil.analysis.evaluation import actuator_metrics
from hil.bench.summary import trace_metrics
from hil.fmi.check import check_fmu
from hil.signals import ACTUATOR, PLATFORM, SATURATED


def _synthetic(n=1001, dt=1e-3):
    t = np.arange(n) * dt
    forces = np.zeros((n, 6))
    forces[:, 0] = 300.0 * np.sin(2 * np.pi * t)            # |f| peaks at 300 N
    forces[:, 3] = -800.0 * np.cos(np.pi * t)               # |f| peaks at 800 N (t = 0 and 1)
    power = 100.0 * np.sin(2 * np.pi * t)                   # W, one period over [0, 1] s
    heat = np.tile(np.linspace(0.0, 0.5, n)[:, None], (1, 6)) * np.arange(1, 7) / 6.0
    sat = np.zeros((n, 6))
    sat[100:200, 2] = 1                                     # leg 3 for 100 samples
    sat[150:250, 4] = 1                                     # leg 5, overlapping 50: any-leg 150 samples
    return t, forces, power, heat, sat


def test_actuator_metrics_of_a_synthetic_trace_are_the_hand_computed_values():
    t, forces, power, heat, sat = _synthetic()
    m = actuator_metrics(t, forces, power, heat, sat, force_limit_N=1000.0)
    assert m["peak_force_N"]["leg1"] == pytest.approx(300.0, rel=1e-5)
    assert m["peak_force_N"]["overall"] == pytest.approx(800.0)
    assert m["peak_force_use"]["leg4"] == pytest.approx(0.8)
    assert m["peak_force_use"]["leg2"] == 0.0
    assert m["peak_force_use"]["overall"] == pytest.approx(0.8)
    assert m["saturated_s"] == pytest.approx(0.150)
    # P = 100 sin(2 pi t): the motoring half-period gives 100/pi J, the regenerating one the same
    e = m["energy_J"]
    assert e["motoring"] == pytest.approx(100.0 / math.pi, rel=1e-5)
    assert e["regenerating"] == pytest.approx(100.0 / math.pi, rel=1e-5)
    assert e["net"] == pytest.approx(0.0, abs=1e-9)
    assert m["peak_power_W"] == pytest.approx(100.0, rel=1e-5)
    assert m["peak_thermal_load"]["leg6"] == pytest.approx(0.5)
    assert m["peak_thermal_load"]["leg1"] == pytest.approx(0.5 / 6.0)


def test_net_energy_of_a_constant_power_is_power_times_time():
    t, forces, _, heat, sat = _synthetic()
    m = actuator_metrics(t, forces, np.full(len(t), 250.0), heat, sat, force_limit_N=None)
    assert m["energy_J"] == pytest.approx({"motoring": 250.0, "regenerating": 0.0, "net": 250.0})
    assert m["peak_force_use"] is None and m["force_limit_N"] is None


def test_actuator_metrics_reject_wrong_shapes():
    t, forces, power, heat, sat = _synthetic()
    with pytest.raises(Exception, match="forces_N must have shape"):
        actuator_metrics(t, forces[:, :5], power, heat, sat, 1000.0)


def test_the_actuator_signals_are_optional_role_signals():
    for name in ACTUATOR + SATURATED:
        assert PLATFORM.signal(name).need == "optional"
    assert PLATFORM.signal("leg1_force_N").unit == "N" and PLATFORM.signal("motor1_torque_Nm").unit == "N.m"
    assert PLATFORM.signal("power_total_W").unit == "W"


def _trace(actuators: bool, n=50, leg_forces: bool = False):
    names = list(ts.columns(actuators=actuators, leg_forces=leg_forces))
    data = np.zeros((n, len(names)))
    data[:, 0] = np.arange(n) * 0.01
    return names, data


def test_summary_reports_the_actuators_absent_with_the_bench_reason():
    from hil.platform.kinematics import load_platform

    names, data = _trace(False)
    m = trace_metrics(names, data, load_platform(), [], {}, actuators_absent="platform model \"kinematic\"")
    assert m["actuators"] == {"absent": "platform model \"kinematic\""}


def test_summary_force_use_is_the_traces_max_force_over_the_peak_force():
    from hil.platform.kinematics import load_platform

    pc = load_platform(model="rigid_body")
    names, data = _trace(True)
    col = {n: k for k, n in enumerate(names)}
    data[:, col["leg2_force_N"]] = np.linspace(-3000.0, 1000.0, data.shape[0])
    m = trace_metrics(names, data, pc, [], {})["actuators"]
    assert m["force_limit_N"] == pytest.approx(pc.actuator.force_peak_N)
    assert m["peak_force_use"]["leg2"] == pytest.approx(3000.0 / pc.actuator.force_peak_N)


def test_a_remote_platforms_heard_leg_forces_give_the_force_metrics_alone():
    """A trace with the leg forces alone (a remote platform's, NaN until the first LegForce pair
    is heard): the force metrics on the rows with forces, the drives' metrics None with the
    bench's reason; no pair heard at all: absent."""
    from hil.platform.kinematics import load_platform

    pc = load_platform(model="rigid_body")
    names, data = _trace(False, leg_forces=True)
    assert ts.has_leg_forces(names) and not ts.has_actuators(names)
    assert names[-6:] == list(ts.LEG_FORCE) and not set(ts.DRIVES) & set(names)
    col = {n: k for k, n in enumerate(names)}
    forces = np.array([col[n] for n in ts.LEG_FORCE])
    data[:, forces] = 2000.0
    data[:5, forces] = np.nan                           # before the first pair
    data[10, col["leg4_force_N"]] = -5000.0
    reason = "remote platform: no drives"
    m = trace_metrics(names, data, pc, [], {}, actuators_absent=reason)["actuators"]
    assert m["source"] == "LegForce frames" and m["drives_absent"] == reason
    assert m["peak_force_N"]["leg4"] == 5000.0 and m["peak_force_N"]["leg1"] == 2000.0
    assert m["peak_force_use"]["overall"] == pytest.approx(5000.0 / pc.actuator.force_peak_N)
    assert m["energy_J"] is None and m["peak_thermal_load"] is None and m["saturated_s"] is None
    data[:, forces] = np.nan
    m = trace_metrics(names, data, pc, [], {}, actuators_absent=reason)["actuators"]
    assert "no LegForce pair heard" in m["absent"]


@pytest.mark.slow   # three reports of ~15 matplotlib figures
def test_the_report_plots_forces_or_says_they_are_absent(tmp_path):
    from hil.analysis.report import write_report

    for kind in ("actuators", "leg_forces", "none"):
        run = tmp_path / f"run_{kind}"
        run.mkdir()
        names, data = _trace(kind == "actuators", leg_forces=kind == "leg_forces")
        np.savetxt(run / "trace.csv", data, delimiter=",", header=",".join(names), comments="")
        reason = "the platform FMU offers no leg forces"
        act = {"force_limit_N": 1000.0} if kind != "none" else {"absent": reason}
        (run / "summary.json").write_text(json.dumps({"status": "completed", "metrics": {"actuators": act}}))
        page = write_report(run).read_text()
        plotted = kind != "none"
        assert ((run / "report" / "actuators.png").exists(), "report/actuators.png" in page) == (plotted,) * 2
        assert (f"Absent: {reason}" in page) == (not plotted)
        assert ("heard in the LegForce frames" in page) == (kind == "leg_forces")


def test_suite_rows_and_summary_carry_the_peak_force_use():
    from hil.study.suite import _row_from_metrics, format_table, load_suite, summarise

    assert _row_from_metrics({"actuators": {"absent": "kinematic"}})["peak_force_use"] is None
    assert _row_from_metrics({"actuators": {"peak_force_use": {"overall": 0.4}}})["peak_force_use"] == 0.4
    suite = load_suite("standard")
    rows = [{"scenario": "slalom", "algorithm": "mpc", "score": 0.4, "limit_violations": 0, "error": None,
             "false_cue_s": 0.1, "peak_force_use": 0.3},
            {"scenario": "step_steer", "algorithm": "mpc", "score": 0.6, "limit_violations": 0, "error": None,
             "false_cue_s": 0.2, "peak_force_use": 0.55},
            {"scenario": "slalom", "algorithm": "washout", "score": 0.5, "limit_violations": 0, "error": None,
             "false_cue_s": 0.3, "peak_force_use": None}]
    res = summarise(rows, suite, ["mpc", "washout"])
    assert res["summary"]["mpc"]["peak_force_use"] == pytest.approx(0.55)
    assert res["summary"]["washout"]["peak_force_use"] is None
    table = format_table({"algorithms": ["mpc", "washout"], **res})
    line = next(ln for ln in table.splitlines() if ln.startswith("peak force use"))
    assert line.split() == ["peak", "force", "use", "0.55", "-"]


# ---- check-fmu ----------------------------------------------------------------------------------

def _notes(problems):
    return [str(p) for p in problems if p.severity == "note"]


def test_check_fmu_passes_our_platform_with_forces_and_a_vendors_in_kN(platform_fmu):
    problems = check_fmu(platform_fmu, "platform")
    assert [p for p in problems if p.severity == "error"] == []
    assert any("offers leg forces" in n for n in _notes(problems))
    # a vendor's forces in kN: the unit conversion of the mapping (here our variables declared as kN)
    kn = {n: {"variable": n, "unit": "kN"} for n in ts.LEG_FORCE}
    problems = check_fmu(platform_fmu, "platform", kn)
    assert [p for p in problems if p.severity == "error"] == []


def test_check_fmu_passes_a_platform_without_forces_and_marks_them_absent(test_fmus):
    from test_roles import THIRDPARTY_MAPPING

    problems = check_fmu(test_fmus["thirdparty_platform"], "platform", THIRDPARTY_MAPPING)
    assert [p for p in problems if p.severity == "error"] == []
    notes = _notes(problems)
    assert sum("absent" in n for n in notes) == 1
    assert not any(n.startswith(f"note: {s} ") for n in notes for s in ACTUATOR + SATURATED)


def test_a_vendors_forces_in_kN_reach_the_bench_in_N(platform_fmu):
    from hil.fmi.mapping import offered_outputs, open_role_slave
    from hil.platform.kinematics import load_platform

    pc = load_platform(model="rigid_body")
    kn = {n: {"variable": n, "unit": "kN"} for n in ts.LEG_FORCE}
    native = open_role_slave(platform_fmu, "platform", None, platform_cfg=pc, default_parameters=pc.fmu_parameters())
    mapped = open_role_slave(platform_fmu, "platform", kn, platform_cfg=pc, default_parameters=pc.fmu_parameters())
    try:
        assert offered_outputs(mapped, ts.LEG_FORCE) == list(ts.LEG_FORCE)
        assert offered_outputs(mapped, ts.THERMAL_LOAD) == list(ts.THERMAL_LOAD)
        f_native = np.array(native.outputs(list(ts.LEG_FORCE)).get())
        f_mapped = np.array(mapped.outputs(list(ts.LEG_FORCE)).get())
    finally:
        native.close()
        mapped.close()
    assert np.all(np.abs(f_native) > 100.0)          # the payload's static forces
    np.testing.assert_allclose(f_mapped, 1e3 * f_native, rtol=1e-12)


# ---- bench runs ---------------------------------------------------------------------------------

def _run(tmp_path, model: str):
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config

    cfg = load_bench_config(None, ["run.duration_s=2.0", 'cueing.algorithm="washout"', f'platform.model="{model}"',
                                   "run.report=false"])
    return run_bench(cfg, tmp_path / model)


@pytest.mark.slow
def test_a_rigid_body_run_records_its_drives_and_their_metrics(tmp_path):
    from hil.analysis.report import write_report
    from hil.platform.kinematics import load_platform

    run_dir, summary = _run(tmp_path, "rigid_body")
    assert summary["status"] == "completed", summary.get("reason")
    header = (run_dir / "trace.csv").read_text().split("\n", 1)[0].split(",")
    assert tuple(header) == ts.columns(actuators=True)
    units = json.loads((run_dir / "trace.units.json").read_text())
    assert units["leg1_force_N"] == "N" and units["power_total_W"] == "W" and units["leg1_saturated"] == "1"
    data = np.loadtxt(run_dir / "trace.csv", delimiter=",", skiprows=1)
    forces = data[:, [header.index(n) for n in ts.LEG_FORCE]]
    from hil.platform.dynamics import static_leg_forces
    plat = load_platform(model="rigid_body")
    # the run starts settled: the legs carry the payload's statics (J^T f = -G, solved separately)
    assert forces[0] == pytest.approx(static_leg_forces(plat, plat.payload), rel=1e-3)
    # and the cueing moves it: its accelerations (the washout's first 2 s, not the link's quantisation)
    # take the forces 91 N (7.8 %) off the statics
    assert np.max(np.abs(forces - forces[0])) > 0.05 * np.max(np.abs(forces[0]))
    act = summary["metrics"]["actuators"]
    limit = load_platform(model="rigid_body").actuator.force_peak_N
    assert act["force_limit_N"] == pytest.approx(limit)
    assert act["peak_force_use"]["overall"] == pytest.approx(np.max(np.abs(forces)) / limit, rel=1e-9)
    assert act["energy_J"]["motoring"] > 0.0
    assert act["energy_J"]["net"] == pytest.approx(act["energy_J"]["motoring"] - act["energy_J"]["regenerating"])
    page = write_report(run_dir).read_text()
    assert "report/actuators.png" in page and (run_dir / "report" / "actuators.png").stat().st_size > 0


@pytest.mark.slow
def test_a_kinematic_run_has_no_actuator_columns_and_says_why(tmp_path):
    run_dir, summary = _run(tmp_path, "kinematic")
    header = (run_dir / "trace.csv").read_text().split("\n", 1)[0].split(",")
    assert tuple(header) == ts.columns() and not set(header) & set(ts.ACTUATORS)
    assert "kinematic" in summary["metrics"]["actuators"]["absent"]


def test_our_platform_fmu_still_fills_the_role_natively(platform_fmu):
    """The actuator signals carry our FMU's names, units and types: no adapter between the bench
    and our FMU (the adapter converts and derives on every step)."""
    from hil.fmi.mapping import open_role_slave
    from hil.fmi.slave import FmuSlave

    slave = open_role_slave(platform_fmu, "platform")
    try:
        assert isinstance(slave, FmuSlave)
    finally:
        slave.close()


def test_the_bench_says_why_a_platform_reports_no_actuators(platform_fmu, test_fmus):
    from test_roles import THIRDPARTY_MAPPING

    from hil.bench.builder import actuators_absent
    from hil.config.bench import load_bench_config
    from hil.fmi.mapping import open_role_slave
    from hil.platform.kinematics import load_platform

    cfg = load_bench_config(None, [])
    kinematic, rigid = load_platform(), load_platform(model="rigid_body")
    ours = open_role_slave(platform_fmu, "platform")
    vendor = open_role_slave(test_fmus["thirdparty_platform"], "platform", THIRDPARTY_MAPPING)
    try:
        assert actuators_absent(ours, cfg, rigid) is None
        assert "kinematic" in actuators_absent(ours, cfg, kinematic)
        assert "offers no leg forces" in actuators_absent(vendor, cfg, rigid)
    finally:
        ours.close()
        vendor.close()
