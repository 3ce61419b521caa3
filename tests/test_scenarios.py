"""Scenarios: shipped files load, ISO 3888-1 geometry, slalom, country road, schedules, telemetry."""

import math

import numpy as np
import pytest

from hil.errors import ConfigError
from hil.scenario.scenarios import (EXAMPLE_TELEMETRY, SCENARIO_DIR, SignalSpec, Telemetry, example_telemetry_text,
                           list_scenarios, load_scenario, profile_travel_time_s)

SHIPPED = {"accel_brake", "step_steer", "sine_steer", "double_lane_change", "slalom", "country_road",
           "telemetry_replay"}


def test_every_shipped_scenario_loads_and_drives():
    listed = {name: (desc, dur) for name, desc, dur in list_scenarios()}
    assert SHIPPED <= set(listed)
    for name in listed:
        sc = load_scenario(name)
        assert sc.duration_s == listed[name][1] > 0 and listed[name][0]
        u = sc.make_driver().step(0.0, {"pos_x_m": 0.0, "pos_y_m": 0.0, "yaw_rad": 0.0,
                                        "speed_mps": sc.initial_speed_mps, "yaw_rate_radps": 0.0})
        assert set(u) == {"steering_wheel_angle_rad", "throttle", "brake"}
        assert all(math.isfinite(v) for v in u.values()) and 0 <= u["throttle"] <= 1 and 0 <= u["brake"] <= 1
    assert load_scenario(SCENARIO_DIR / "slalom.toml").kind == "path"


def test_iso3888_1_geometry():
    sc = load_scenario("double_lane_change")
    w = sc.spec.path.vehicle_width_m
    g1, g3, g5 = sc.extras["gates"]
    # section lengths 15 / 30 / 25 / 25 / 15 m
    assert g1.x_end_m - g1.x_start_m == pytest.approx(15.0)
    assert g3.x_start_m - g1.x_end_m == pytest.approx(30.0)
    assert g3.x_end_m - g3.x_start_m == pytest.approx(25.0)
    assert g5.x_start_m - g3.x_end_m == pytest.approx(25.0)
    assert g5.x_end_m - g5.x_start_m == pytest.approx(15.0)
    # widths 1.1 w + 0.25, 1.2 w + 0.25, 1.3 w + 0.25; lane offset 3.5 m; sections 1 and 5 aligned
    assert g1.width_m == pytest.approx(1.1 * w + 0.25)
    assert g3.width_m == pytest.approx(1.2 * w + 0.25)
    assert g5.width_m == pytest.approx(1.3 * w + 0.25)
    assert g1.y_right_m - g3.y_right_m == pytest.approx(3.5)
    assert g5.y_right_m == pytest.approx(g1.y_right_m)
    # the reference line: a 4.8 m x w car on it keeps inside every cone line
    x, y = sc.path.x_m, sc.path.y_m
    psi = np.arctan(np.gradient(y, x))
    for lx in (2.4, -2.4):
        for ly in (-w / 2, w / 2):
            cx = x + lx * np.cos(psi) - ly * np.sin(psi)
            cy = y + lx * np.sin(psi) + ly * np.cos(psi)
            for g in (g1, g3, g5):
                m = (cx >= g.x_start_m) & (cx <= g.x_end_m)
                assert np.all(cy[m] > g.y_left_m) and np.all(cy[m] < g.y_right_m)
    # it is centred in each gate's middle and straight before and after
    for g in (g1, g3, g5):
        i = np.argmin(np.abs(x - 0.5 * (g.x_start_m + g.x_end_m)))
        assert y[i] == pytest.approx(g.centre_m, abs=1e-9)
    assert np.all(y[x < g1.x_start_m] == y[0]) and y[0] == pytest.approx(g1.centre_m)


def test_slalom_cones_every_18_m_passed_alternately():
    sc = load_scenario("slalom")
    cones = sc.extras["cone_x_m"]
    assert np.allclose(np.diff(cones), 18.0) and cones.size == sc.spec.path.cone_count
    a = sc.spec.path.amplitude_m
    ys = [sc.path.point(sc.path.project(c, 0.0)[0])[1] for c in cones]
    sides = np.sign(ys)
    assert np.all(sides[1:] == -sides[:-1])                       # alternately left and right
    assert np.allclose(np.abs([np.interp(c, sc.path.x_m, sc.path.y_m) for c in cones]), a, atol=1e-6)
    assert sc.path.heading(0.0) == 0.0 and abs(sc.path.heading(sc.path.length_m - 1.0)) < 1e-9


def test_country_road_length_speed_limits_and_stop():
    sc = load_scenario("country_road")
    spec = sc.spec.path
    assert sc.duration_s >= 180.0
    assert profile_travel_time_s(sc.profile, sc.initial_speed_mps) >= sc.duration_s
    s, k = sc.extras["s_m"], sc.extras["curvature_1pm"]
    v = np.interp(s, sc.profile.s_m, sc.profile.v_mps)
    assert np.max(v * v * np.abs(k)) <= spec.lateral_accel_max_mps2 + 1e-9
    assert np.max(v) <= spec.target_speed_mps + 1e-9 and v[-1] == 0.0
    dv2 = np.diff(v ** 2) / (2 * np.diff(s))
    assert dv2.max() <= spec.accel_max_mps2 + 1e-9 and dv2.min() >= -spec.decel_max_mps2 - 1e-9
    assert sc.profile.stops and sc.initial_speed_mps == 0.0
    # curves of both directions, straights in between
    assert k.max() > 1 / 100 and k.min() < -1 / 100 and np.count_nonzero(k == 0) > 100


def test_bad_keys_name_file_key_and_near_miss(tmp_path):
    f = tmp_path / "bad.toml"
    f.write_text('kind = "path"\nduraton_s = 5.0\n[path]\nshape = "slalom"\n')
    with pytest.raises(ConfigError, match=r"bad\.toml: duraton_s: unknown key \(did you mean 'duration_s'\?\)"):
        load_scenario(f)
    f.write_text('kind = "path"\n[path]\nshape = "slalom"\ntarget_sped_mps = 5.0\n')
    with pytest.raises(ConfigError, match=r"path\.target_sped_mps.*did you mean 'target_speed_mps'"):
        load_scenario(f)
    f.write_text('kind = "path"\n[path]\nshape = "slalon"\n')
    with pytest.raises(ConfigError, match=r"path\.shape.*did you mean 'slalom'"):
        load_scenario(f)
    f.write_text('kind = "open_loop"\n')
    with pytest.raises(ConfigError, match=r"\[open_loop\] table"):
        load_scenario(f)
    with pytest.raises(ConfigError, match="did you mean 'slalom'"):
        load_scenario("slalm")


def test_signal_schedules():
    step = SignalSpec(shape="step", t0_s=1.0, amplitude=0.6, rise_time_s=0.1)
    assert step.at(0.99) == 0.0 and step.at(1.05) == pytest.approx(0.3) and step.at(3.0) == pytest.approx(0.6)
    sine = SignalSpec(shape="sine", t0_s=2.0, amplitude=0.5, frequency_hz=0.5, cycles=3)
    t = 2.0 + np.arange(0, 6000) * 1e-3
    vals = np.array([sine.at(x) for x in t])
    assert abs(vals.mean()) < 1e-3 and vals.max() == pytest.approx(0.5, abs=1e-6)
    assert sine.at(1.0) == 0.0 and sine.at(8.5) == 0.0 and sine.at(2.5) == pytest.approx(0.5)
    sc = load_scenario("accel_brake")
    drv = sc.make_driver()
    u = [drv.step(k * 0.01, {}) for k in range(int(sc.duration_s / 0.01))]
    thr = np.array([x["throttle"] for x in u])
    brk = np.array([x["brake"] for x in u])
    assert thr.max() > 0.5 and brk[-1] > 0.5 and np.all((thr == 0) | (brk == 0))


def test_telemetry_replay_interpolates_and_previews():
    sc = load_scenario("telemetry_replay")
    tel = sc.telemetry
    t = tel.time_s
    assert sc.duration_s <= tel.duration_s
    i = 100
    m = sc.motion_at(0.5 * (t[i] + t[i + 1]) - t[0])
    expect = 0.5 * (tel.columns["specific_force_y_mps2"][i] + tel.columns["specific_force_y_mps2"][i + 1])
    assert m.specific_force_mps2[1] == pytest.approx(expect)
    prev = sc.preview(1.0, 5, 0.01)
    assert len(prev) == 5
    assert prev[2].angular_velocity_radps[2] == pytest.approx(sc.motion_at(1.03).angular_velocity_radps[2])
    # physics: the yaw column is the integral of the yaw-rate column
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (tel.columns["angular_velocity_z_radps"][1:]
                                                  + tel.columns["angular_velocity_z_radps"][:-1]) * np.diff(t))])
    assert np.max(np.abs(yaw - tel.columns["yaw_rad"])) < 5e-3   # 50 Hz trapezoid vs 1 kHz model
    # at the start (straight, level) the specific force is gravity's: (.., 0, -9.81)
    assert sc.motion_at(0.0).specific_force_mps2[2] == pytest.approx(-9.81, abs=1e-3)
    with pytest.raises(ConfigError, match="not telemetry"):
        load_scenario("slalom").motion_at(0.0)


def test_telemetry_motion_table_is_motion_at_bit_for_bit(tmp_path):
    """The bench samples a telemetry's motions for all cueing periods at set-up: every row is the
    motion one call of ``motion_at`` gives at that time, bit for bit, beyond the file's ends too
    (held); columns the file lacks are NaN in both."""
    tel = load_scenario("telemetry_replay").telemetry
    times = np.concatenate([np.arange(0, 2200, 10) * 0.001 + 0.001, [-1.0, tel.duration_s + 5.0]])
    table = tel.motion_table(times)
    for i, t_s in enumerate(times):
        m = tel.motion_at(float(t_s))
        for row, field in zip(table, (m.specific_force_mps2, m.angular_velocity_radps, m.euler_rad, m.velocity_mps)):
            assert np.array_equal(row[i], np.asarray(field, float))
    bare = tmp_path / "bare.csv"                 # only the head signals: no Euler angles, no velocity
    cols = ("time_s", "specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
            "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
    bare.write_text(",".join(cols) + "\n0,0,0,-9.81,0,0,0\n1,1,0,-9.81,0,0,0.1\n")
    part = Telemetry(bare)
    f, _, euler, vel = part.motion_table(np.array([0.5]))
    assert np.array_equal(f[0], [0.5, 0.0, -9.81]) and np.isnan(euler).all() and np.isnan(vel).all()
    assert np.isnan(part.motion_at(0.5).euler_rad).all() and np.isnan(part.motion_at(0.5).velocity_mps).all()


def test_shipped_telemetry_is_what_the_documented_generator_writes():
    assert EXAMPLE_TELEMETRY.read_text() == example_telemetry_text()
    assert EXAMPLE_TELEMETRY.stat().st_size < 100_000


HEADER = ("time_s,specific_force_x_mps2,specific_force_y_mps2,specific_force_z_mps2,"
          "angular_velocity_x_radps,angular_velocity_y_radps,angular_velocity_z_radps")


@pytest.mark.parametrize("body, match", [
    ("0,0,0,-9.81,0,0,0\n0.1,0,nan,-9.81,0,0,0\n", r"column specific_force_y_mps2, row at line 3"),
    ("0,0,0,-9.81,0,0,0\n0.1,0,0,-9.81,x,0,0\n", r"column angular_velocity_x_radps, row at line 3.*'x'"),
    ("0,0,0,-9.81,0,0,0\n0,0,0,-9.81,0,0,0\n", r"column time_s, row at line 3: time must increase"),
    ("0,0,0,-9.81,0,0,0\n0.1,0,0,-9.81,0,0\n", r"line 3: expected 7 values, found 6"),
    ("0,0,0,-9.81,0,0,0\n0.1,1e300,0,-9.81,0,0,0\n", r"column specific_force_x_mps2, row at line 3: expected a "
                                                     r"magnitude <= 1e\+15, found '1e300'"),
    ("0,0,0,-9.81,0,0,0\n0.1,1_000,0,-9.81,0,0,0\n", r"column specific_force_x_mps2, row at line 3.*'1_000'"),
])
def test_telemetry_errors_name_file_column_row(tmp_path, body, match):
    f = tmp_path / "tel.csv"
    f.write_text(HEADER + "\n" + body)
    with pytest.raises(ConfigError, match=match) as exc:
        Telemetry(f)
    assert "tel.csv" in str(exc.value)


def test_telemetry_refuses_a_repeated_column(tmp_path):
    f = tmp_path / "tel.csv"
    f.write_text(HEADER + ",specific_force_y_mps2\n0,0,0,-9.81,0,0,0,5\n0.1,0,0,-9.81,0,0,0,5\n")
    with pytest.raises(ConfigError, match=r"tel.csv: line 1: column\(s\) specific_force_y_mps2 appear more than once"):
        Telemetry(f)


def test_telemetry_missing_column_suggests_near_miss(tmp_path):
    f = tmp_path / "tel.csv"
    f.write_text(HEADER.replace("specific_force_z_mps2", "specific_force_z_mps") + "\n0,0,0,-9.81,0,0,0\n")
    with pytest.raises(ConfigError, match=r"tel\.csv.*missing column\(s\) specific_force_z_mps2.*did you mean"):
        Telemetry(f)


def _vehicle_fmu():
    try:
        from hil.fmi.build import ensure_fmu
        return ensure_fmu("vehicle")
    except Exception as exc:  # noqa: BLE001 - FMU not buildable here: the kinematic tests still run
        pytest.skip(f"vehicle FMU not available: {exc}")


def test_dlc_with_the_vehicle_fmu_stays_within_the_cones():
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    fmu = _vehicle_fmu()
    sc = load_scenario("double_lane_change")
    md = read_model_description(fmu)
    ud = extract(fmu)
    vr = {v.name: v.valueReference for v in md.modelVariables}
    s = FMU2Slave(guid=md.guid, unzipDirectory=ud, modelIdentifier=md.coSimulation.modelIdentifier,
                  instanceName="vehicle")
    s.instantiate()
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.setReal([vr["initial_speed_mps"]], [sc.initial_speed_mps])
    s.exitInitializationMode()
    outs = ["pos_x_m", "pos_y_m", "yaw_rad", "speed_mps", "yaw_rate_radps"]
    ovr, ivr = [vr[o] for o in outs], [vr[i] for i in ("steering_wheel_angle_rad", "throttle", "brake")]
    drv = sc.make_driver()
    log = []
    dt = 0.001
    for k in range(int(round(sc.duration_s / dt))):
        y = dict(zip(outs, s.getReal(ovr)))
        if k % 10 == 0:
            u = drv.step(k * dt, y)
            s.setReal(ivr, [u["steering_wheel_angle_rad"], u["throttle"], u["brake"]])
            log.append([y[o] for o in outs] + [drv.driver.lateral_error_m])
        s.doStep(k * dt, dt)
    s.terminate()
    s.freeInstance()
    x, yy, psi, v, _, e = np.array(log).T
    w = sc.spec.path.vehicle_width_m
    for lx in (2.3, -2.5):             # body corners ahead of / behind the CoG
        for ly in (-w / 2, w / 2):
            cx = x + lx * np.cos(psi) - ly * np.sin(psi)
            cy = yy + lx * np.sin(psi) + ly * np.cos(psi)
            for g in sc.extras["gates"]:
                m = (cx >= g.x_start_m) & (cx <= g.x_end_m)
                assert np.all(cy[m] > g.y_left_m) and np.all(cy[m] < g.y_right_m), g
    assert np.max(np.abs(e)) < 0.3 and np.all(np.abs(v - sc.initial_speed_mps) < 0.5)


def test_telemetry_preview_ends_with_the_file():
    """The true future of a replay is what its file holds: the preview stops at the last sample
    instead of holding it (what comes after is the cueing's own expectation)."""
    from hil.scenario.scenarios import load_scenario

    sc = load_scenario("telemetry_replay")
    end = sc.telemetry.duration_s
    assert len(sc.preview(0.0, 50, 0.01)) == 50
    near = sc.preview(end - 0.105, 50, 0.01)
    assert len(near) == 10
    assert near[-1].specific_force_mps2 == pytest.approx(sc.motion_at(end - 0.005).specific_force_mps2)
    assert sc.preview(end, 50, 0.01) == []


@pytest.mark.parametrize("table, match", [
    ('[open_loop.throttle]\nshape = "constant"\noffset = 5.0\n', r"open_loop\.throttle: expected a schedule within \[0, 1\], found one from 5 to 5"),
    ('[open_loop.brake]\nshape = "pwl"\ntimes_s = [0.0, 1.0]\nvalues = [0.0, -3.0]\n', r"open_loop\.brake: .* from -3 to 0"),
    ('[open_loop.steering_wheel_angle_rad]\nshape = "sine"\namplitude = 100.0\n',
     r"open_loop\.steering_wheel_angle_rad: expected a schedule within \[-12, 12\] rad"),
])
def test_an_open_loop_input_outside_its_range_names_the_file_and_key(tmp_path, table, match):
    # throttle 5 and brake -3 ran (clamped without a word); a 100 rad steering wheel failed in the FMU
    f = tmp_path / "s.toml"
    f.write_text('description = "t"\nkind = "open_loop"\nduration_s = 2.0\ninitial_speed_mps = 10.0\n' + table)
    with pytest.raises(ConfigError, match=match) as exc:
        load_scenario(f)
    assert str(f) in str(exc.value)


def test_the_steering_range_is_the_vehicle_fmus(vehicle_fmu):
    from fmpy import read_model_description

    from hil.scenario.scenarios import STEERING_MAX_RAD

    var = next(v for v in read_model_description(str(vehicle_fmu)).modelVariables
               if v.name == "steering_wheel_angle_rad")
    assert (float(var.min), float(var.max)) == (-STEERING_MAX_RAD, STEERING_MAX_RAD)


def test_the_suites_telemetry_files_are_what_their_generator_writes(tmp_path):
    import subprocess
    import sys

    tool = SCENARIO_DIR.parents[1] / "tools" / "make_suite_telemetry.py"
    subprocess.run([sys.executable, str(tool), "--out", str(tmp_path)], check=True, capture_output=True)
    for name in ("rough_road", "urban_telemetry", "stress_random", "offroad"):
        assert (tmp_path / f"{name}.csv").read_bytes() == (SCENARIO_DIR / "data" / f"{name}.csv").read_bytes(), name


@pytest.mark.parametrize("table, match", [
    ("[driver]\nrear_axle_offset_m = 100.0\n", r"driver\.rear_axle_offset_m: expected <= 2\.85, found 100\.0"),
    ("[driver]\nsteering_ratio = 1e-300\n", r"driver\.steering_ratio: expected >= 5\.0"),
    ("[driver]\ndt_s = 1e300\n", r"driver\.dt_s: expected <= 0\.1"),
    ("[driver]\nlookahead_min_m = 1e300\n", r"driver\.lookahead_min_m: expected <= 200\.0"),
])
def test_driver_values_no_car_or_driver_has_are_refused(tmp_path, table, match):
    # each of these ran to the end before (a rear axle 100 m behind the centre of mass of a 2.85 m car)
    f = tmp_path / "s.toml"
    f.write_text((SCENARIO_DIR / "double_lane_change.toml").read_text() + "\n" + table)
    with pytest.raises(ConfigError, match=match):
        load_scenario(f)
