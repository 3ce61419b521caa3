"""Reference predictors of the MPC: hold, oracle, and the vehicle-driver vestibular filter."""

import math

import numpy as np
import pytest
from scipy import signal

from hil.cueing import mpc_model as M
from hil.cueing import references as R
from hil.cueing.base import VehicleMotion
from hil.errors import CueingError
from hil.perception import VestibularParams

G = 9.81
H = np.array([0.01] * 10 + [0.05] * 10 + [0.2] * 10)


def _motion(f, w):
    return VehicleMotion(np.asarray(f, float), np.asarray(w, float))


def test_hold_repeats_current_motion_with_gravity_removed():
    u = R.predict_inputs("hold", _motion([1.0, -2.0, -G], [0.1, 0.2, 0.3]), H, 0.01, G)
    assert u.shape == (30, 6)
    np.testing.assert_allclose(u, np.tile([0.1, 0.2, 0.3, 1.0, -2.0, 0.0], (30, 1)), atol=1e-15)


def test_decay_is_the_stage_mean_of_an_exponential_return_to_rest():
    u0 = np.array([0.1, 0.2, 0.3, 1.0, -2.0, 0.0])
    u = R.predict_inputs("decay", _motion([1.0, -2.0, -G], [0.1, 0.2, 0.3]), H, 0.01, G, decay_s=0.5)
    t0 = np.concatenate([[0.0], np.cumsum(H)[:-1]])
    for k in (0, 12, 29):                      # stage mean by quadrature, independent of the formula
        s = np.linspace(t0[k], t0[k] + H[k], 2001)
        np.testing.assert_allclose(u[k], u0 * np.trapezoid(np.exp(-s / 0.5), s) / H[k], rtol=1e-6)
    assert np.all(np.diff(u[:, 3]) < 0) and u[-1, 3] < 1.0 * math.exp(-t0[-1] / 0.5) + 1e-12
    # a long time constant tends to hold
    np.testing.assert_allclose(R.predict_inputs("decay", _motion([1.0, -2.0, -G], [0.1, 0.2, 0.3]), H, 0.01, G,
                                                decay_s=1e6), np.tile(u0, (30, 1)), rtol=1e-5)
    with pytest.raises(CueingError, match="decay_s"):
        R.predict_inputs("decay", _motion([1.0, -2.0, -G], [0, 0, 0]), H, 0.01, G, decay_s=0.0)


def test_oracle_holds_the_mean_of_each_stage_s_samples():
    preview = [_motion([float(i + 1), 0, -G], [0, 0, 0.01 * (i + 1)]) for i in range(400)]
    u = R.predict_inputs("oracle", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G, preview=preview)
    # sample j (0: now, j >= 1: preview[j - 1], j periods ahead) has f_x = j; stage k covers
    # samples starts[k] .. starts[k] + ticks[k] - 1, added up one by one here
    ticks = np.rint(H / 0.01).astype(int)
    starts = np.concatenate([[0], np.cumsum(ticks)[:-1]])
    expect = [sum(range(s, s + t)) / t for s, t in zip(starts, ticks)]
    np.testing.assert_allclose(u[:, 3], expect)
    np.testing.assert_allclose(u[:, 2], 0.01 * np.asarray(expect))
    np.testing.assert_allclose(u[:, 5], 0.0, atol=1e-12)
    assert u[0, 3] == 0.0                        # the first stage is the current period alone


def test_oracle_stage_mean_removes_what_the_stage_cannot_hold():
    """A 10 Hz heave under a 0.2 s stage averages out (two whole periods), where one sample per
    stage would have handed the MPC whatever phase the stage happened to start at."""
    preview = [_motion([0.0, 0.0, -G + math.sin(2 * math.pi * 10 * 0.01 * (i + 1) + 0.3)], [0, 0, 0])
               for i in range(400)]
    u = R.predict_inputs("oracle", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G, preview=preview)
    assert np.max(np.abs(u[20:, 5])) < 1e-9                 # the 0.2 s stages
    # a 0.05 s stage is half a period: it keeps the mean of its 5 samples of the half-wave (at
    # most (1 + 2 sin 54 deg + 2 sin 18 deg) / 5 = 0.647 of the amplitude), never a full peak
    half = (1 + 2 * math.sin(math.radians(54)) + 2 * math.sin(math.radians(18))) / 5
    assert 0.5 < np.max(np.abs(u[10:20, 5])) <= half + 1e-12


def test_oracle_replaces_a_non_finite_sample_by_the_last_finite_one():
    preview = [_motion([1.0, 0, -G], [0, 0, 0]), _motion([np.nan, 0, -G], [0, 0, 0]),
               _motion([3.0, 0, -G], [0, 0, 0])]
    u = R.predict_inputs("oracle", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G, preview=preview)
    np.testing.assert_allclose(u[:4, 3], [0.0, 1.0, 1.0, 3.0])
    assert np.isfinite(u).all()


def test_oracle_decays_to_rest_beyond_preview_and_needs_preview():
    """Beyond the known future the last sample decays to rest as exp(-t / decay_s), per input."""
    preview = [_motion([5.0, 0, -G], [0, 0.1, 0])] * 3
    u = R.predict_inputs("oracle", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G, preview=preview, decay_s=0.7)
    assert u[0, 3] == 0.0 and np.all(u[1:3, 3] == 5.0)           # stages within the preview
    starts = R.stage_start_ticks(H, 0.01)
    ticks = np.rint(H / 0.01).astype(int)
    for k in range(3, len(H)):                                  # stage means of the decaying tail
        j = np.arange(starts[k], starts[k] + ticks[k])
        expect = np.mean(np.where(j <= 3, 1.0, np.exp(-(j - 3) * 0.01 / 0.7)))
        assert u[k, 3] == pytest.approx(5.0 * expect, rel=1e-12)
        assert u[k, 1] == pytest.approx(0.1 * expect, rel=1e-12)
    assert u[-1, 3] < 0.5                                       # rest, seconds later
    with pytest.raises(CueingError, match="preview"):
        R.predict_inputs("oracle", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G)


def test_unknown_method_is_named():
    with pytest.raises(CueingError, match="hold"):
        R.predict_inputs("holdd", _motion([0.0, 0, -G], [0, 0, 0]), H, 0.01, G)


def test_reference_outputs_equal_analytic_step_responses():
    """Held inputs from rest: felt outputs at the node times equal the step responses of the
    canal and otolith transfer functions (thesis eq. 2.30, 2.42) computed independently."""
    vp = VestibularParams()
    plant = M.build_plant(vp)
    ref = R.ReferenceModel(plant, H, 0.01)
    u = np.array([0.2, 0.0, 0.0, 1.5, 0.0, 0.0])
    y = ref.outputs(np.tile(u, (len(H), 1)))
    t_nodes = np.cumsum(H)
    tl, ts, ta = vp.tl_s[0], vp.ts_s, vp.ta_s
    canal = signal.lti([tl * ta, 0, 0], np.polymul(np.polymul([ta, 1], [tl, 1]), [ts, 1]))
    oto = signal.lti([vp.k * vp.tau_a_s, vp.k], np.polymul([vp.tau_l_s, 1], [vp.tau_s_s, 1]))
    t = np.arange(0, round(t_nodes[-1] / 0.001) + 1) * 0.001
    idx = np.rint(t_nodes / 0.001).astype(int)
    _, yc = signal.step(canal, T=t)
    _, yo = signal.step(oto, T=t)
    np.testing.assert_allclose(y[:, 0], 0.2 * yc[idx], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(y[:, 3], 1.5 * yo[idx], rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(y[:, [1, 2, 4, 5]], 0.0, atol=1e-15)


def test_advance_then_outputs_is_consistent_with_one_long_prediction():
    plant = M.build_plant()
    ref = R.ReferenceModel(plant, np.full(5, 0.01), 0.01)
    u = np.array([0.1, -0.2, 0.05, 1.0, 2.0, -0.5])
    y_all = ref.outputs(np.tile(u, (5, 1)))
    ref.advance(u)
    y_after = ref.outputs(np.tile(u, (5, 1)))
    np.testing.assert_allclose(y_after[:4], y_all[1:], rtol=1e-12, atol=1e-14)


def test_motion_is_finite():
    assert R.motion_is_finite(_motion([0, 0, -G], [0, 0, 0]))
    assert not R.motion_is_finite(_motion([np.nan, 0, -G], [0, 0, 0]))


# ---- thesis methods 2 and 3: the linear bicycle model -------------------------------------------

from hil.scenario.bicycle import BicycleParams, steady_state_yaw_rate_gain  # noqa: E402

predict_inputs = R.predict_inputs

GRID = np.array([0.01] * 10 + [0.05] * 10 + [0.2] * 10)


def _cornering(vx=20.0, delta=0.02, r=None, fy=None):
    """A consistent motion just after a steer step: the model's own instantaneous a_y and r."""
    from hil.scenario.bicycle import lateral_state_space
    p = BicycleParams.from_vehicle_fmu_defaults()
    a, b, c, d = lateral_state_space(p, vx)
    ay0 = float(d[0, 0] * delta) if fy is None else fy
    return VehicleMotion(np.array([0.0, ay0, -9.81]), np.array([0.0, 0.0, 0.0 if r is None else r]),
                         euler_rad=np.zeros(3), velocity_mps=np.array([vx, 0.0]), road_wheel_angle_rad=delta)


def test_bicycle_hold_converges_to_the_steady_state_cornering_of_the_linear_model():
    p = BicycleParams.from_vehicle_fmu_defaults()
    out = predict_inputs("bicycle_hold", _cornering(), GRID, 0.01, 9.81, bicycle_blend_s=math.inf)
    gain = steady_state_yaw_rate_gain(p, 20.0)
    assert out[-1, 2] == pytest.approx(0.02 * gain, rel=1e-6)          # r -> δ v/(L + K v²)
    assert out[-1, 4] == pytest.approx(20.0 * 0.02 * gain, rel=1e-6)   # a_y -> v r
    assert np.allclose(out[0], predict_inputs("hold", _cornering(), GRID, 0.01, 9.81)[0])
    held = [0, 1, 3, 5]                                                # channels the model cannot predict
    assert np.allclose(out[:, held], out[0, held])


def test_bicycle_ramp_extrapolates_the_steering_rate():
    now, before = _cornering(delta=0.02), _cornering(delta=0.019)
    hold = predict_inputs("bicycle_hold", now, GRID, 0.01, 9.81, bicycle_blend_s=math.inf)
    ramp = predict_inputs("bicycle_ramp", now, GRID, 0.01, 9.81, previous=before, bicycle_blend_s=math.inf)
    assert np.all(np.diff(ramp[:20, 2]) > 0)                  # 0.1 rad/s more steer every second...
    assert ramp[-1, 2] > 2 * hold[-1, 2]                      # ...for R.BICYCLE_RAMP_MAX_S: 0.07 rad in all
    # without a previous sample the ramp has no rate: it is the held prediction
    assert np.allclose(predict_inputs("bicycle_ramp", now, GRID, 0.01, 9.81, bicycle_blend_s=math.inf), hold)


def test_bicycle_methods_hold_at_standstill_and_refuse_without_vehicle_states():
    tel = VehicleMotion(np.array([0.5, 1.0, -9.81]), np.array([0.0, 0.0, 0.1]))   # telemetry: no v, δ
    slow = _cornering(vx=0.5)
    for method in ("bicycle_hold", "bicycle_ramp"):
        assert np.allclose(predict_inputs(method, slow, GRID, 0.01, 9.81),
                           predict_inputs("hold", slow, GRID, 0.01, 9.81))
        with pytest.raises(CueingError, match="road-wheel angle"):
            predict_inputs(method, tel, GRID, 0.01, 9.81)


def test_stacked_outputs_equal_stage_by_stage_simulation():
    """The precomputed y = Phi x + Gamma u equals simulating the stages one after another."""
    plant = M.build_plant()
    h = np.array([0.01, 0.01, 0.05, 0.05, 0.15, 0.28, 0.28])
    ref = R.ReferenceModel(plant, h, 0.01)
    rng = np.random.default_rng(7)
    ref.x = rng.normal(size=M.NX_REF)
    inputs = rng.normal(size=(len(h), 6))
    x, expect = ref.x.copy(), []
    for k, hk in enumerate(h):
        a, b = M.discretise(plant.a_ref, plant.b_ref, hk)
        x = a @ x + b @ inputs[k]
        expect.append(plant.c_ref @ x)
    np.testing.assert_allclose(ref.outputs(inputs), np.array(expect), rtol=1e-10, atol=1e-12)
    # one input held over every stage (the "hold" references): the same outputs
    np.testing.assert_allclose(ref.outputs_held(inputs[0]), ref.outputs(np.tile(inputs[0], (len(h), 1))),
                               rtol=1e-12, atol=1e-14)


# --- preview requirements: clear errors before a run, never a silent fallback ------------------
def test_check_preview_rejects_what_a_scenario_cannot_give():
    import hil.cueing
    from hil.errors import ConfigError
    from hil.platform.kinematics import load_platform
    from hil.scenario.scenarios import load_scenario

    cfg = load_platform()
    path = load_scenario("double_lane_change")
    tele = load_scenario("telemetry_replay")
    algo = {r: hil.cueing.create("mpc", {"reference": r, "grid": [[3, 0.01], [2, 0.05]]}, cfg, 0.01)
            for r in ("hold", "oracle", "road", "bicycle_hold")}
    hil.cueing.check_preview(algo["hold"], path)
    hil.cueing.check_preview(algo["road"], path)
    hil.cueing.check_preview(algo["oracle"], tele)
    hil.cueing.check_preview(algo["bicycle_hold"], path)
    with pytest.raises(ConfigError, match=r"cueing\.mpc\.reference.*oracle.*hold, decay, bicycle_hold, bicycle_ramp, road"):
        hil.cueing.check_preview(algo["oracle"], path)
    with pytest.raises(ConfigError, match="road preview"):
        hil.cueing.check_preview(algo["road"], tele)
    with pytest.raises(ConfigError, match="road-wheel angle"):
        hil.cueing.check_preview(algo["bicycle_hold"], tele)
    # washouts need nothing
    hil.cueing.check_preview(hil.cueing.create("washout", {}, cfg, 0.01), tele)


def test_scenario_preview_gives_the_true_future_or_the_road_ahead():
    import hil.cueing
    from hil.platform.kinematics import load_platform
    from hil.scenario.scenarios import load_scenario

    cfg = load_platform()
    tele = load_scenario("telemetry_replay")
    oracle = hil.cueing.create("mpc", {"reference": "oracle", "grid": [[3, 0.01], [2, 0.05]]}, cfg, 0.01)
    prev = hil.cueing.scenario_preview(oracle, tele, 2.0)
    assert len(prev) == oracle.preview_steps
    np.testing.assert_allclose(prev[4].specific_force_mps2, tele.motion_at(2.05).specific_force_mps2)
    sp = oracle.step(tele.motion_at(2.0), prev)
    assert sp.status == "ok"
    path = load_scenario("double_lane_change")
    road = hil.cueing.create("mpc", {"reference": "road", "grid": [[3, 0.01], [2, 0.05]]}, cfg, 0.01)
    ahead = hil.cueing.scenario_preview(road, path, 0.0, s_m=0.0, speed_mps=path.initial_speed_mps)
    assert len(ahead) == road.preview_steps
    assert road.step(ahead[0], ahead).status == "ok"


def test_road_preview_is_the_point_mass_on_a_circle():
    """Independent check: on a circle of radius R at constant planned speed v the road preview
    gives yaw rate v/R and lateral specific force v^2/R (right turn positive)."""
    from hil.scenario.driver import Path, SpeedProfile
    from hil.scenario.road_preview import road_preview

    r_m, v = 50.0, 12.0
    th = np.linspace(0.0, 1.5 * np.pi, 2000)
    # clockwise seen from above in (x north, y east): a right turn
    path = Path(r_m * np.sin(th), r_m * (1.0 - np.cos(th)))
    out = road_preview(path, SpeedProfile.constant(v), 20.0, v, 100, 0.01)
    assert out[50].angular_velocity_radps[2] == pytest.approx(v / r_m, rel=0.02)
    assert out[50].specific_force_mps2[1] == pytest.approx(v * v / r_m, rel=0.02)
    assert out[50].specific_force_mps2[0] == pytest.approx(0.0, abs=1e-9)


def test_bicycle_methods_need_the_road_wheel_angle_and_stay_near_hold():
    from hil.cueing.base import VehicleMotion
    from hil.errors import CueingError

    h = np.array([0.01] * 3 + [0.36] * 6)
    m = VehicleMotion(np.array([0.0, 1.0, -9.81]), np.array([0.0, 0.0, 0.1]))
    with pytest.raises(CueingError, match="road-wheel angle"):
        R.predict_inputs("bicycle_hold", m, h, 0.01, 9.81)
    m2 = VehicleMotion(np.array([0.0, 1.0, -9.81]), np.array([0.0, 0.0, 0.1]),
                       velocity_mps=np.array([15.0, 0.0]), road_wheel_angle_rad=0.05)
    held = R.predict_inputs("hold", m2, h, 0.01, 9.81)
    ramp = R.predict_inputs("bicycle_ramp", m2, h, 0.01, 9.81, previous=VehicleMotion(
        m2.specific_force_mps2, m2.angular_velocity_radps, velocity_mps=m2.velocity_mps,
        road_wheel_angle_rad=0.0))
    # blended back towards hold: by the end of the horizon the prediction is the held motion again
    assert np.abs(ramp[-1] - held[-1]).max() < 0.05 * np.abs(ramp - held).max() + 1e-12


def test_decay_reference_in_the_mpc_equals_the_stage_by_stage_prediction():
    """The MPC's one-product form of ``"decay"`` gives the outputs of the (N, 6) decayed inputs."""
    from hil.cueing.mpc import create
    algo = create({"reference": "decay", "decay_force_s": [0.5, 0.8, 0.1], "decay_rate_s": [0.6, 0.7, 0.9]},
                  None, 0.01)
    m = _motion([1.5, -0.7, -G + 0.3], [0.05, -0.02, 0.2])
    for _ in range(5):
        algo.step(m)
    level = algo._level                             # the lasting part, after this step's update
    u = R.predict_inputs("decay", m, algo.h_s, 0.01, G, decay_s=(0.6, 0.7, 0.9, 0.5, 0.8, 0.1), level=level)
    u0 = R.vestibular_input(m, G)
    one_product = (algo.ref_model.outputs_held(level)
                   + (algo._decay_gamma @ (u0 - level)).reshape(-1, 6))
    np.testing.assert_allclose(one_product, algo.ref_model.outputs(u), rtol=1e-12, atol=1e-14)


def test_road_preview_brakes_for_a_stop_line_ahead_waits_and_drives_off():
    """The road ahead includes its stops: the road preview brakes the point mass at the driver's
    stop deceleration to stand at the line, holds it for the dwell and drives off on the launch
    ramp, with the driver's own speed plan (copied: the driver's state is left as it was)."""
    import copy

    from hil.scenario.driver import DriverParams, Path, PathFollowingDriver, SpeedProfile
    from hil.scenario.road_preview import road_preview

    params = DriverParams()
    path = Path(np.linspace(0.0, 400.0, 401), np.zeros(401))
    profile = SpeedProfile((0.0,), (10.0,), stops=((60.0, 1.0),))
    driver = PathFollowingDriver(path, profile, params, initial_speed_mps=10.0)
    before = copy.copy(driver.speed_plan.__dict__)
    dt = 0.01
    out = road_preview(path, profile, 30.0, 10.0, 800, dt, driver=params, plan=driver.speed_plan, t_s=0.0)
    assert driver.speed_plan.__dict__ == before
    fx = np.array([m.specific_force_mps2[0] for m in out])
    v = np.array([m.velocity_mps[0] for m in out])
    s = 30.0 + np.cumsum(v) * dt
    stand = np.flatnonzero(v == 0.0)
    assert stand.size > 0
    k0 = stand[0]
    assert 55.0 < s[k0] <= 60.5                                  # stands at the line
    assert fx[:k0].min() == pytest.approx(-params.stop_decel_mps2, abs=0.6)
    drive_off = k0 + np.flatnonzero(v[k0:] > 0.0)[0]
    assert (drive_off - k0) * dt == pytest.approx(1.0, abs=0.05)   # the dwell
    assert fx[drive_off + 20] == pytest.approx(params.launch_accel_mps2, abs=0.3)
    # without the stop (the former constant-speed road preview) nothing of this is predicted
    free = road_preview(path, SpeedProfile((0.0,), (10.0,)), 30.0, 10.0, 800, dt, driver=params)
    assert max(abs(m.specific_force_mps2[0]) for m in free) < 1e-9


def test_the_road_state_carries_everything_the_look_ahead_reads_across_a_process_boundary():
    """What a cueing worker gets instead of the road's samples (eight floats: the driver's arc
    length, speed, integral and speed-plan state, pickled road preview at spawn, the state through
    the shared block) expands to the road preview made from the driver itself, bit for bit:
    approaching a stop, standing at it, driving off after it."""
    import pickle

    from hil.bench.plan_block import BlockLayout, PlanBlock
    from hil.scenario.driver import DriverParams, Path, PathFollowingDriver, SpeedProfile
    from hil.scenario.road_preview import RoadPreview, RoadState, path_curvature, road_preview

    params = DriverParams()
    x = np.linspace(0.0, 400.0, 401)
    path = Path(x, 5.0 * np.sin(x / 40.0))                     # curved: the curvature matters too
    profile = SpeedProfile((0.0, 200.0), (10.0, 14.0), stops=((60.0, 1.0), (300.0, 2.0)))
    road = pickle.loads(pickle.dumps(RoadPreview(path, profile, params)))
    layout = BlockLayout(2, 4, 1)
    block = PlanBlock(layout, bytearray(layout.size))
    cases = [(30.0, 10.0, 0.4, 0, None, 0.0, 10.0, 3.0),        # approaching the first stop
             (59.6, 0.0, 0.0, 0, 5.5, 0.0, 10.0, 6.0),          # standing at it since 5.5 s
             (75.0, 6.0, -0.2, 1, None, 6.5, 0.0, 8.0)]         # driving off after it
    for n, (s_m, v, integral, stop, since, launch_t, launch_v, t) in enumerate(cases):
        driver = PathFollowingDriver(path, profile, params, initial_speed_mps=10.0)
        driver.s_m, driver._integral = s_m, integral
        plan = driver.speed_plan
        plan.stop_index, plan.stopped_since, plan.launch_t, plan.launch_v = stop, since, launch_t, launch_v
        state = RoadState.of(driver, v, t)
        block.put_request(n, [0.0] * 4, state)
        crossed = block.get_request(n)[1]
        assert isinstance(crossed, RoadState) and np.array(crossed).tobytes() == np.array(state).tobytes()
        got = road.preview(crossed, 300, 0.01).words
        ld = round(max(params.lookahead_min_m, params.lookahead_time_s * v), 0)
        want = road_preview(path, profile, s_m, v, 300, 0.01, driver=params, plan=plan, t_s=t,
                            integral_mps2=integral, curvature=path_curvature(path, ld)).words
        assert got.tobytes() == want.tobytes()
        assert np.ptp(want[:, 0]) > 0.1 or n == 1              # the speed law acts (it stands in case 1)
    with pytest.raises(ValueError, match="8 words"):
        RoadState((1.0, 2.0))


def test_road_lags_the_point_mass_by_the_vehicles_lateral_time_constant():
    """The road reference's yaw rate and lateral force follow the road preview through a first-order
    lag from the measured motion, with the bicycle model's time constant at the current speed
    (its slower mode, -1/Re(lambda), computed here from the state matrix)."""
    from hil.scenario import bicycle as B

    v = 20.0
    a = B.lateral_state_space(B.BicycleParams(), v)[0]
    tau = -1.0 / np.max(np.linalg.eigvals(a).real)
    assert R.road_lateral_lag_s(None, v) == pytest.approx(tau, rel=1e-12)
    assert 0.05 < tau < 0.3
    h = np.full(40, 0.01)                         # one sample per stage
    ahead = [VehicleMotion(np.array([0.0, 3.0, -G]), np.array([0.0, 0.0, 0.15]),
                           velocity_mps=np.array([v, 0.0]))] * 60
    now = _motion([0.0, 0.0, -G], [0.0, 0.0, 0.0])
    u = R.predict_inputs("road", now, h, 0.01, G, preview=ahead)
    t = np.arange(40) * 0.01
    np.testing.assert_allclose(u[:, 4], 3.0 * (1.0 - np.exp(-t / tau)), atol=1e-9)
    np.testing.assert_allclose(u[:, 2], 0.15 * (1.0 - np.exp(-t / tau)), atol=1e-9)
    assert u[0, 4] == 0.0                         # starts at the measured motion
