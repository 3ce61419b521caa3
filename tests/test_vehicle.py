"""The vehicle FMU (fmus/vehicle) against physics, and hil.scenario.bicycle (the linear reference model).

Axes: x forward, y right, z down; positive steering turns right (r > 0, a_y > 0).
"""

from __future__ import annotations

import math
import tomllib

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import hil
from hil.scenario import bicycle
from hil.errors import FmuError
from hil.fmi.slave import FmuSlave
from hil.fmi.build import ensure_fmu

fmpy = pytest.importorskip("fmpy")
from fmpy import extract, read_model_description, simulate_fmu  # noqa: E402
from fmpy.fmi2 import FMU2Slave  # noqa: E402
from fmpy.validation import validate_fmu  # noqa: E402

G = 9.81
VARIABLES_TOML = hil.REPO_ROOT / "fmus" / "vehicle" / "variables.toml"


@pytest.fixture(scope="module")
def fmu(vehicle_fmu):
    return vehicle_fmu


@pytest.fixture(scope="module")
def unzipped(fmu, tmp_path_factory):
    md = read_model_description(fmu)
    d = extract(fmu, unzipdir=tmp_path_factory.mktemp("vehicle"))
    return md, d, {v.name: v.valueReference for v in md.modelVariables}


def toml_starts() -> dict[str, float]:
    with VARIABLES_TOML.open("rb") as fh:
        spec = tomllib.load(fh)
    return {v["name"]: v["start"] for v in spec["variable"] if v["causality"] == "parameter"}


class Vehicle:
    """A stepped vehicle FMU (FMI 2 co-simulation) with integer-tick time."""

    def __init__(self, unzipped, params=None, inputs=None):
        md, d, self.vr = unzipped
        self.s = FMU2Slave(guid=md.guid, unzipDirectory=d, modelIdentifier=md.coSimulation.modelIdentifier,
                           instanceName="vehicle")
        self.s.instantiate()
        self.s.setupExperiment(startTime=0.0)
        self.s.enterInitializationMode()
        self.set(params or {})
        self.set(inputs or {})
        self.s.exitInitializationMode()
        self.k = 0

    def set(self, values):
        for name, value in values.items():
            self.s.setReal([self.vr[name]], [float(value)])

    def get(self, *names):
        return np.array(self.s.getReal([self.vr[n] for n in names]))

    def step(self, dt_s, inputs=None):
        if inputs:
            self.set(inputs)
        self.s.doStep(self.k * dt_s, dt_s)
        self.k += 1

    def close(self):
        self.s.terminate()
        self.s.freeInstance()


def run(unzipped, names, dt_s, duration_s, params=None, inputs=lambda t: {}):
    """Outputs (n, len(names)) after each of n = duration/dt steps; inputs(t) set before each step."""
    v = Vehicle(unzipped, params, inputs(0.0))
    n = int(round(duration_s / dt_s))
    out = np.empty((n, len(names)))
    for k in range(n):
        v.step(dt_s, inputs(k * dt_s))
        out[k] = v.get(*names)
    v.close()
    return out


def steady_turn(unzipped, speed_mps, swa_rad, duration_s=4.0, params=None):
    """Hold speed with a proportional throttle and a constant steering-wheel angle; final outputs."""
    names = ["vel_x_mps", "yaw_rate_radps", "accel_y_mps2", "roll_rad", "road_wheel_angle_rad",
             "accel_x_mps2", "head_specific_force_y_mps2"]
    v = Vehicle(unzipped, {"initial_speed_mps": speed_mps, **(params or {})}, {"steering_wheel_angle_rad": swa_rad})
    dt = 0.01
    for k in range(int(round(duration_s / dt))):
        vx = v.get("vel_x_mps")[0]
        v.step(dt, {"throttle": min(1.0, max(0.0, 0.05 + 0.5 * (speed_mps - vx)))})
    out = dict(zip(names, v.get(*names)))
    v.close()
    return out


# ---- hil.scenario.bicycle on its own --------------------------------------------------------------------

def test_bicycle_defaults_follow_the_fmu_parameters():
    starts = toml_starts()
    for name, value in bicycle.VEHICLE_FMU_DEFAULTS.items():
        assert starts[name] == value, name
    derived = bicycle.BicycleParams.from_vehicle_fmu_defaults()
    plain = bicycle.BicycleParams()
    for field in ("cornering_stiffness_front_Npr", "cornering_stiffness_rear_Npr",
                  "longitudinal_stiffness_front_N", "longitudinal_stiffness_rear_N"):
        assert getattr(plain, field) == pytest.approx(getattr(derived, field), abs=0.1)
    # B C D with D = mu Fz, Fz the static axle load
    assert derived.cornering_stiffness_front_Npr == pytest.approx(9.0 * 1.3 * 2100 * G * 1.5 / 2.85)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(m=st.floats(800, 4000), iz=st.floats(500, 8000), lf=st.floats(0.8, 2.0), lr=st.floats(0.8, 2.0),
       cf=st.floats(3e4, 3e5), cr=st.floats(3e4, 3e5), vx=st.floats(3.0, 40.0))
def test_yaw_rate_gain_is_the_state_space_dc_gain(m, iz, lf, lr, cf, cr, vx):
    p = bicycle.BicycleParams(m, iz, lf, lr, cf, cr, 1e5, 1e5)
    a, b, c, d = bicycle.lateral_state_space(p, vx)
    if np.max(np.linalg.eigvals(a).real) >= 0:  # oversteer above its critical speed: no steady state
        assert bicycle.understeer_gradient(p) < 0 and vx**2 > -p.wheelbase_m / bicycle.understeer_gradient(p)
        return
    dc = (-c @ np.linalg.solve(a, b) + d)[:, 0]
    gain = bicycle.steady_state_yaw_rate_gain(p, vx)
    assert dc[1] == pytest.approx(gain, rel=1e-9)
    assert dc[0] == pytest.approx(gain * vx, rel=1e-9)  # steady state: a_y = v_x r


def test_bicycle_simulation_converges_to_the_steady_state_and_extrapolates_inputs():
    p = bicycle.BicycleParams.from_vehicle_fmu_defaults()
    res = bicycle.predict(p, bicycle.BicycleState(20.0), [0.01, 0.0, 0.0], 0.01, 400)
    gain = bicycle.steady_state_yaw_rate_gain(p, 20.0)
    assert res.yaw_rate_radps[-1] == pytest.approx(0.01 * gain, rel=2e-3)  # v_x decays slightly (F_yf δ)
    assert res.accel_y_mps2[-1] == pytest.approx(res.vx_mps[-1] * res.yaw_rate_radps[-1], rel=1e-3)
    ramp = bicycle.predict(p, [20.0, 0.0, 0.0], [0.0, 0.0, 0.0], 0.01, 100, input_rates=[0.02, 0.0, 0.0])
    assert ramp.inputs[-1, 0] == pytest.approx(0.02)
    assert ramp.yaw_rate_radps[-1] > 0
    # longitudinal: a_x = (C_lf s_f + C_lr s_r) / m on a straight road
    straight = bicycle.predict(p, [20.0, 0.0, 0.0], [0.0, 0.01, 0.01], 0.01, 1)
    assert straight.accel_x_mps2[0] == pytest.approx(
        0.01 * (p.longitudinal_stiffness_front_N + p.longitudinal_stiffness_rear_N) / p.mass_kg)
    with pytest.raises(ValueError, match="vx_mps"):
        bicycle.lateral_state_space(p, 0.0)


# ---- the FMU -------------------------------------------------------------------------------------

@pytest.mark.parametrize("fmi_version", [2, 3])
def test_fmu_validates_and_simulates_10_s(fmi_version):
    fmu = ensure_fmu("vehicle", fmi_version)
    assert validate_fmu(str(fmu)) == []
    res = simulate_fmu(str(fmu), stop_time=10.0, step_size=0.001, output_interval=0.05,
                       start_values={"initial_speed_mps": 15.0},
                       input=np.array([(0.0, 0.0, 0.3), (10.0, 1.0, 0.3)],
                                      dtype=[("time", float), ("steering_wheel_angle_rad", float),
                                             ("throttle", float)]))
    assert res["time"][-1] == pytest.approx(10.0)
    for name in res.dtype.names:
        assert np.all(np.isfinite(res[name])), name
    assert res["yaw_rate_radps"][-1] > 0  # positive steering turns right


def test_parameter_defaults_are_the_fmu_start_values(fmu):
    md = read_model_description(fmu)
    starts = toml_starts()
    xml = {v.name: float(v.start) for v in md.modelVariables if v.causality == "parameter"}
    assert xml == starts


def test_at_rest_head_specific_force_is_minus_g_exactly(unzipped):
    names = ["head_specific_force_x_mps2", "head_specific_force_y_mps2", "head_specific_force_z_mps2",
             "head_angular_velocity_x_radps", "head_angular_velocity_y_radps", "head_angular_velocity_z_radps",
             "vel_x_mps", "roll_rad", "pitch_rad", "heave_m"]
    out = run(unzipped, names, 0.01, 3.0)
    expected = np.zeros(len(names))
    expected[2] = -G
    assert np.max(np.abs(out - expected)) <= 1e-9


def test_small_angle_yaw_rate_gain_matches_the_linear_bicycle(unzipped):
    p = bicycle.BicycleParams.from_vehicle_fmu_defaults()
    swa = 0.08  # road-wheel angle 5 mrad
    s = steady_turn(unzipped, 20.0, swa)
    delta = s["road_wheel_angle_rad"]
    assert delta == pytest.approx(swa / 16.0)
    measured = s["yaw_rate_radps"] / delta
    assert measured == pytest.approx(bicycle.steady_state_yaw_rate_gain(p, s["vel_x_mps"]), rel=0.05)


def test_understeer_gradient_sign_and_size_match_the_parameters(unzipped):
    p = bicycle.BicycleParams.from_vehicle_fmu_defaults()
    k_lin = bicycle.understeer_gradient(p)
    # lf < lr puts more load on the front axle; the front tyres' lower B makes the front axle's
    # cornering stiffness per unit load lower, so l_r/C_f > l_f/C_r: understeer.
    assert k_lin > 0
    measured = []
    for speed in (15.0, 25.0):
        s = steady_turn(unzipped, speed, 0.16)
        vx, r, ay, delta = s["vel_x_mps"], s["yaw_rate_radps"], s["accel_y_mps2"], s["road_wheel_angle_rad"]
        measured.append((delta - p.wheelbase_m * r / vx) / ay)  # δ = L/R + K a_y
    assert all(k > 0 for k in measured)
    assert measured == pytest.approx([k_lin, k_lin], rel=0.05)


def test_full_throttle_0_to_100_kmh_is_plausible_for_a_2_1_t_suv(unzipped):
    out = run(unzipped, ["vel_x_mps", "slip_ratio_rear"], 0.01, 12.0, inputs=lambda t: {"throttle": 1.0})
    reached = np.nonzero(out[:, 0] >= 100 / 3.6)[0]
    assert reached.size, f"100 km/h not reached in 12 s (top {out[:, 0].max():.1f} m/s)"
    t_100 = (reached[0] + 1) * 0.01
    assert 5.0 <= t_100 <= 12.0
    assert np.all(out[:, 1] < 0.2)  # traction without wild wheel spin (AWD)


def test_full_brake_from_100_kmh_decelerates_at_mu_g_and_stops_stably(unzipped):
    names = ["vel_x_mps", "accel_x_mps2", "wheel_speed_front_radps", "wheel_speed_rear_radps", "pitch_rad",
             "slip_ratio_front", "slip_ratio_rear"]
    for mu in (1.0, 0.5):
        out = run(unzipped, names, 0.01, 8.0 / mu, params={"initial_speed_mps": 100 / 3.6, "friction_coefficient": mu},
                  inputs=lambda t: {"brake": 1.0})
        assert np.all(np.isfinite(out))
        vx = out[:, 0]
        window = (vx < 25.0) & (vx > 5.0)
        decel = -out[window, 1].mean()
        assert decel == pytest.approx(mu * G, rel=0.15)
        assert np.all(out[window, 5] > -0.3) and np.all(out[window, 6] > -0.3)  # ABS: no locked wheels
        assert np.all(out[window, 4] < 0)  # nose dives under braking
        assert abs(vx[-1]) < 1e-3 and vx.min() > -1e-3  # stops, does not reverse
        assert np.all(out[-20:, 2:4] > -1e-3) and np.all(np.abs(out[-20:, 2:4]) < 0.1)


def test_roll_per_lateral_g_is_plausible_with_the_right_sign(unzipped):
    s = steady_turn(unzipped, 20.0, 0.5)
    ay, roll = s["accel_y_mps2"], s["roll_rad"]
    assert s["yaw_rate_radps"] > 0 and ay > 2.0  # turning right
    assert roll < 0  # body rolls outward: left side down, φ < 0 with φ > 0 = right side down
    deg_per_g = math.degrees(-roll) / (ay / G)
    assert 3.0 <= deg_per_g <= 8.0
    # static roll balance about the roll axis: K φ = -m_s h (a_y cos φ) + m_s g h sin φ
    starts = toml_starts()
    msh = starts["sprung_mass_fraction"] * starts["mass_kg"] * starts["suspension_arm_m"]
    assert roll == pytest.approx(-msh * ay / (starts["roll_stiffness_Nmprad"] - msh * G), rel=0.02)
    # specific force at the head: outward lean adds g sin|φ| to the lateral specific force
    assert s["head_specific_force_y_mps2"] > ay


def test_communication_step_does_not_change_the_result(unzipped):
    names = ["vel_x_mps", "yaw_rate_radps", "head_specific_force_x_mps2", "head_specific_force_y_mps2",
             "roll_rad", "pitch_rad", "wheel_speed_front_radps", "slip_angle_front_rad"]

    def inputs(t):
        # steps at tick boundaries (the 1e-9 keeps k*dt rounding from moving them by one tick)
        return {"steering_wheel_angle_rad": 1.0 if t >= 0.5 - 1e-9 else 0.0,
                "throttle": 0.5 if t >= 0.2 - 1e-9 else 0.0}

    params = {"initial_speed_mps": 20.0}
    fine = run(unzipped, names, 0.001, 2.0, params, inputs)[9::10]
    coarse = run(unzipped, names, 0.01, 2.0, params, inputs)
    scale = np.max(np.abs(fine), axis=0) + 1e-12
    assert np.max(np.abs(fine - coarse) / scale) < 1e-9  # identical internal sub-steps
    finest = run(unzipped, names, 0.0001, 1.0, params, inputs)[99::100]
    assert np.max(np.abs(finest - coarse[:100]) / scale) < 1e-5  # 0.1 ms vs 0.25 ms sub-steps


def test_bad_parameter_is_an_error_at_initialisation_naming_it(fmu):
    # mass_kg < 0 is outside the declared range; the roll stiffness is inside it but too low for
    # the sprung mass (model_initialize's own cross-check). Both name the parameter and the value.
    cases = (({"mass_kg": -2100.0}, r"mass_kg.*-2100"), ({"roll_stiffness_Nmprad": 5000.0}, r"roll_stiffness_Nmprad.*5000"))
    for params, pattern in cases:
        with pytest.raises(FmuError, match=pattern):
            FmuSlave(fmu, "v", params)


@pytest.mark.parametrize("name", ["steering_wheel_angle_rad", "throttle", "brake", "road_grade_rad"])
def test_nan_input_is_an_error_naming_the_input(fmu, name):
    with FmuSlave(fmu, "v", {"initial_speed_mps": 10.0}) as s:
        s.do_step(0.0, 0.001)
        with pytest.raises(FmuError, match=name):
            s.inputs([name]).set([float("nan")])
            s.do_step(0.001, 0.001)
