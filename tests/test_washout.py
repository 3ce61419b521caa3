"""Classical washout: filter DC gains, tilt-rate limit, tilt coordination, envelope, bad input."""

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

import hil.cueing
from hil.cueing.base import VehicleMotion
from hil.cueing.washout import WashoutCueing, WashoutParams, rotational_filter, translational_filter
from hil.errors import ConfigError
from hil.platform.kinematics import head_motion, inverse_kinematics, leg_jacobian, load_platform

CFG = load_platform()
G = 9.81
DT = 0.01


#: The literature-style parameters the tuned defaults replaced (docs/models.md): full tilt
#: coordination of the sustained specific force, the structure these tests check.
CLASSIC = {"force_scale": [0.5, 0.5, 0.5], "omega_scale": [0.5, 0.5, 0.5], "trans_hp_omega_radps": [3.5, 3.5, 3.5],
           "trans_hp_break_radps": 0.5, "tilt_lp_omega_radps": 1.25, "tilt_scale": 1.0,
           "tilt_rate_limit_radps": math.radians(3.0), "tilt_angle_limit_rad": math.radians(15.0),
           "rot_hp_omega_radps": [1.0, 1.0, 1.0]}


def _algo(params=None):
    return hil.cueing.create("washout", params or {}, CFG, DT)


def _motion(f, w=(0.0, 0.0, 0.0)):
    return VehicleMotion(np.asarray(f, float), np.asarray(w, float))


def test_high_pass_channels_have_zero_dc_gain():
    p = WashoutParams()
    trans = control.ss(*translational_filter(p.trans_hp_omega_radps[0], p.trans_hp_zeta, p.trans_hp_break_radps))
    np.testing.assert_allclose(control.dcgain(trans), 0.0, atol=1e-12)       # pos, vel, acc
    rot = control.ss(*rotational_filter(p.rot_hp_omega_radps[0], p.rot_hp_zeta))
    np.testing.assert_allclose(control.dcgain(rot), 0.0, atol=1e-12)         # angle, rate
    # The acceleration output is the published cascade s^2/(s^2+2 zeta wn s+wn^2) * s/(s+wb).
    s = control.tf("s")
    wn, z, wb = p.trans_hp_omega_radps[0], p.trans_hp_zeta, p.trans_hp_break_radps
    ref = s**2 / (s**2 + 2 * z * wn * s + wn**2) * s / (s + wb)
    for w in (0.1, 1.0, 5.0):
        assert complex(trans(1j * w)[2, 0]) == pytest.approx(complex(ref(1j * w)), rel=1e-9)


def test_rest_gives_neutral_and_gravity_is_removed():
    algo = _algo()
    for _ in range(200):
        sp = algo.step(VehicleMotion.at_rest())
    assert sp.status == "ok"
    np.testing.assert_array_equal(sp.pose, np.zeros(6))


def test_sustained_acceleration_is_rendered_by_tilt_and_surge_returns():
    algo = _algo(CLASSIC)
    fx = 1.0                                   # asin(1/9.81) = 5.9 deg, inside the 15 deg limit
    poses, rates, accels = [], [], []
    for k in range(6000):
        sp = algo.step(_motion([fx if k >= 100 else 0.0, 0.0, -G]))
        poses.append(sp.pose), rates.append(sp.rate), accels.append(sp.accel)
    f_head, _ = head_motion(CFG, np.array(poses[-1]), np.array(rates[-1]), np.array(accels[-1]))
    assert f_head[0] == pytest.approx(fx, rel=0.01)
    assert abs(poses[-1][0]) < 1e-3                       # surge back at neutral
    assert poses[-1][4] == pytest.approx(math.asin(fx / G), rel=0.01)
    # Beyond the tilt limit the pitch saturates at it.
    algo = _algo(CLASSIC)
    for _ in range(3000):
        sp = algo.step(_motion([4.0, 0.0, -G]))
    assert sp.pose[4] == pytest.approx(CLASSIC["tilt_angle_limit_rad"], rel=1e-6)
    # The tuned defaults tilt a tilt_scale fraction of it, within their own angle limit.
    algo, p = _algo(), WashoutParams()
    for k in range(6000):
        sp = algo.step(_motion([fx if k >= 100 else 0.0, 0.0, -G]))
    assert sp.pose[4] == pytest.approx(min(math.asin(p.tilt_scale * fx / G), p.tilt_angle_limit_rad), rel=0.01)


def test_lateral_tilt_sign():
    algo = _algo(CLASSIC)
    for _ in range(3000):
        sp = algo.step(_motion([0.0, 1.0, -G]))
    f_head, _ = head_motion(CFG, sp.pose, sp.rate, sp.accel)
    assert sp.pose[3] < 0 and f_head[1] == pytest.approx(1.0, rel=0.01)


force = st.floats(-30.0, 30.0, allow_nan=False)
rate = st.floats(-3.0, 3.0, allow_nan=False)
segment = st.tuples(st.tuples(force, force, force), st.tuples(rate, rate, rate), st.integers(1, 40),
                    st.booleans())


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.lists(segment, min_size=1, max_size=6))
def test_tilt_rate_never_exceeds_limit(segments):
    algo = _algo()
    limit = WashoutParams().tilt_rate_limit_radps
    prev = np.zeros(6)
    for f, _, n, _ in segments:
        for _ in range(n):
            sp = algo.step(_motion([f[0], f[1], f[2] - G]))      # no rotation: roll/pitch = tilt
            assert np.all(np.abs(sp.rate[3:5]) <= limit + 1e-12)
            assert np.all(np.abs(sp.pose[3:5] - prev[3:5]) <= limit * DT + 1e-12)
            prev = sp.pose


@settings(max_examples=10, deadline=None, derandomize=True)
@given(st.lists(segment, min_size=1, max_size=6))
def test_setpoints_inside_envelope_for_any_input(segments):
    algo = _algo({"force_scale": [1.5, 1.5, 1.5], "omega_scale": [1.5, 1.5, 1.5],
                  "force_limit_mps2": [15.0, 15.0, 15.0], "omega_limit_radps": [3.0, 3.0, 3.0]})
    for f, w, n, nan in segments:
        for _ in range(n):
            fi = [f[0], f[1], f[2] - G] if not nan else [np.nan, 0.0, -G]
            sp = algo.step(_motion(fi, w))
            assert np.all(sp.pose >= CFG.pos_min) and np.all(sp.pose <= CFG.pos_max)
            assert np.all(np.abs(sp.rate) <= CFG.vel_max)
            assert np.all(sp.accel >= CFG.acc_min) and np.all(sp.accel <= CFG.acc_max)
            legs = inverse_kinematics(CFG, sp.pose)
            assert np.all(legs >= CFG.len_min_m) and np.all(legs <= CFG.len_max_m)
            assert sp.status in ("ok", "clipped", "fallback:nan")
            assert np.all(np.abs(sp.rate) <= WashoutCueing.VEL_SHARE * np.asarray(CFG.vel_max) + 1e-9)
            assert np.all(np.isfinite(sp.pose))


def test_nan_input_holds_last_valid_motion():
    a, b = _algo(), _algo()
    for k in range(100):
        m = _motion([2.0, -1.0, -G], [0.1, 0.0, 0.2])
        a.step(m), b.step(m)
    for k in range(50):
        sa = a.step(_motion([np.nan, 0.0, -G], [0.0, np.inf, 0.0]))
        sb = b.step(_motion([2.0, -1.0, -G], [0.1, 0.0, 0.2]))
        assert sa.status == "fallback:nan"
        np.testing.assert_array_equal(sa.pose, sb.pose)


def test_params_errors_name_the_key():
    with pytest.raises(ConfigError, match="cueing.washout.tilt_rate_limt_radps.*did you mean"):
        _algo({"tilt_rate_limt_radps": 0.1})
    with pytest.raises(ConfigError, match="trans_hp_zeta"):
        _algo({"trans_hp_zeta": -1.0})


def test_stepped_channels_are_the_published_filters_on_a_small_drive():
    """The compiled period (scaling, the three filters, the pose assembly) against an independent
    simulation: python-control's step response of the continuous filters, discretised with ZOH
    at the cueing period, on the same scaled input. A small surge pulse and a small yaw-rate pulse
    stay inside every limit, so the setpoint's x and yaw are the filters' outputs themselves."""
    p = WashoutParams()
    algo = _algo()
    n = 400
    t = np.arange(n) * DT
    ax = 0.6 * np.sin(np.pi * np.clip(t / 1.5, 0, 1)) ** 2          # m/s^2, a 1.5 s pulse
    wz = 0.05 * np.sin(np.pi * np.clip((t - 0.5) / 1.0, 0, 1)) ** 2 * (t >= 0.5)   # rad/s
    poses = np.array([algo.step(_motion((ax[k], 0.0, -G), (0.0, 0.0, wz[k]))).pose for k in range(n)])
    trans = control.c2d(control.ss(*translational_filter(p.trans_hp_omega_radps[0], p.trans_hp_zeta,
                                                         p.trans_hp_break_radps)), DT, "zoh")
    rot = control.c2d(control.ss(*rotational_filter(p.rot_hp_omega_radps[2], p.rot_hp_zeta)), DT, "zoh")
    x_ref = control.forced_response(trans, t, p.force_scale[0] * ax).outputs[0]
    yaw_ref = control.forced_response(rot, t, p.omega_scale[2] * wz).outputs[0]
    assert np.max(np.abs(x_ref)) > 0.01 and np.max(np.abs(yaw_ref)) > 1e-3         # the channels moved
    np.testing.assert_allclose(poses[:, 0], x_ref, atol=1e-12)
    np.testing.assert_allclose(poses[:, 5], yaw_ref, atol=1e-12)


@pytest.mark.parametrize("name", ["washout", "optimal_washout", "adaptive_washout"])
def test_legs_keep_their_rate_limit_where_the_dof_rates_add_up(name):
    """DOF rates each inside their limits add up to more than a leg can do (leg 1 at neutral:
    1.15 m/s at 95 % of every DOF rate limit, from the leg Jacobian); driven to all of them at
    once, with the signs of that leg's Jacobian row, the washout family's output still moves no
    leg faster than ``LEG_RATE_SHARE`` of its limit over a period and keeps the node's stroke
    margin: the node would clip that leg (or that setpoint) and the platform leave the path."""
    jac = leg_jacobian(CFG, np.zeros(6))
    assert np.max(np.abs(jac) @ (0.95 * np.asarray(CFG.vel_max))) > CFG.vel_max_mps     # the premise
    sign = np.sign(jac[0])
    algo = hil.cueing.create(name, {}, CFG, DT)
    cap = WashoutCueing.LEG_RATE_SHARE * CFG.vel_max_mps
    margin = WashoutCueing.NODE_MARGIN_M
    legs_prev = inverse_kinematics(CFG, np.zeros(6))
    fastest = 0.0
    for k in range(600):                  # every channel reversing together, 1 Hz
        s = 1.0 if (k // 50) % 2 == 0 else -1.0
        f = [8.0 * s * sign[0], 8.0 * s * sign[1], -G + 4.0 * s * sign[2]]
        sp = algo.step(_motion(f, 1.2 * s * sign[3:]))
        legs = inverse_kinematics(CFG, sp.pose)
        rate = np.max(np.abs(legs - legs_prev)) / DT
        assert rate <= cap * (1 + 1e-6), f"step {k}: a leg at {rate:.6f} m/s"
        assert np.all(legs >= CFG.len_min_m + margin - 1e-12) and np.all(legs <= CFG.len_max_m - margin + 1e-12)
        assert np.all(np.abs(sp.rate) <= WashoutCueing.VEL_SHARE * np.asarray(CFG.vel_max) + 1e-9)
        fastest = max(fastest, rate)
        legs_prev = legs
    assert fastest > 0.99 * cap                                     # the limit was reached


#: Platforms the shipped tuning was never made for: the shipped one with a shorter stroke
#: (1.05-1.35 m, 0.3 m) and slower legs (0.4 m/s, 8 m/s²), and one with a narrower top (platform
#: joints on a 0.45 m circle) and a stroke of 1.0-1.3 m.
PLATFORM_VARIANTS = {
    "short_stroke": (("len_min_m = 0.99", "len_min_m = 1.05"), ("len_max_m = 1.41", "len_max_m = 1.35"),
                     ("vel_max_mps = 0.6", "vel_max_mps = 0.4"), ("acc_max_mps2 = 12.0", "acc_max_mps2 = 8.0")),
    "narrow": (("platform_radius_m = 0.6", "platform_radius_m = 0.45"), ("len_min_m = 0.99", "len_min_m = 1.0"),
               ("len_max_m = 1.41", "len_max_m = 1.3")),
}


def _platform_variant(tmp_path, variant):
    from hil.platform.kinematics import DEFAULT_PLATFORM
    text = DEFAULT_PLATFORM.read_text()
    for old, new in PLATFORM_VARIANTS[variant]:
        assert old in text
        text = text.replace(old, new)
    path = tmp_path / f"{variant}.toml"
    path.write_text(text)
    return load_platform(path)


@pytest.mark.parametrize("variant, name, freq_hz", [
    pytest.param(v, name, f, marks=() if (v, name, f) == ("short_stroke", "washout", 0.4) else pytest.mark.slow)
    for v in PLATFORM_VARIANTS for name in ("washout", "optimal_washout", "adaptive_washout")
    for f in ((0.3, 0.4, 0.5) if v == "short_stroke" else (0.3, 0.5))])
def test_the_path_brakes_for_the_stroke_ends_inside_its_acceleration_limits(tmp_path, variant, name, freq_hz):
    """Slow S-bends far beyond the platform (7 m/s² of lateral force, 0.5 rad/s of yaw rate, with
    surge, heave, roll and pitch): the limited path reaches the stroke ends again and again. It
    must brake for them in time: every DOF's acceleration (second difference of the setpoints)
    inside its envelope, the legs inside the stroke less the node's margin and no leg faster than
    its rate margin. Cut at the wall instead (before the leg guard), the path stopped dead: up to
    7.5 times the acceleration limits on these drives."""
    cfg = _platform_variant(tmp_path, variant)
    algo = hil.cueing.create(name, {}, cfg, DT)
    poses = []
    for k in range(int(20.0 / DT)):
        s, c = np.sin(2 * np.pi * freq_hz * k * DT), np.cos(2 * np.pi * freq_hz * k * DT)
        poses.append(algo.step(_motion([2.0 * c, 7.0 * s, -G + 2.0 * c], [0.1 * s, 0.05 * c, 0.5 * s])).pose)
    poses = np.array(poses)
    legs = inverse_kinematics(cfg, poses)
    room = np.minimum(legs - cfg.len_min_m, cfg.len_max_m - legs)
    assert room.min() < 0.02, "the drive never came near a stroke end: the test is vacuous"
    assert room.min() >= WashoutCueing.NODE_MARGIN_M - 1e-9
    acc = np.diff(poses, 2, axis=0) / DT ** 2
    over = np.maximum(acc / cfg.acc_max, acc / cfg.acc_min).max()
    assert over <= 1.0, f"a DOF acceleration at {over:.2f} of its limit"
    assert np.max(np.abs(np.diff(legs, axis=0))) / DT <= WashoutCueing.LEG_RATE_SHARE * cfg.vel_max_mps * (1 + 1e-9)
