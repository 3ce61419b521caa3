"""Metrics identities, evaluate() on an ideal platform, manoeuvres physics, CSV loader errors."""

import math

import numpy as np
import pytest

import hil.cueing
from hil.cueing.base import PlatformSetpoint
from hil.errors import ConfigError
from hil.analysis.evaluation import CHANNELS, channel_metrics, compute_metrics, evaluate
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import NAMES, load_motion_csv, manoeuvre

CFG = load_platform()
DT = 0.01


def test_identical_signals_give_zero_error_unit_correlation_zero_delay():
    m = manoeuvre("lane_change")
    n = len(m)
    poses = np.zeros((n, 6))
    met = compute_metrics(m.t_s, m.f_mps2, m.omega_radps, m.f_mps2, m.omega_radps, poses,
                          platform_cfg=CFG)
    for name in ("felt_f_y", "felt_omega_z"):
        c = met["channels"][name]
        assert c["rms_error"] == 0.0 and c["nrms_error"] == 0.0
        assert c["correlation"] == pytest.approx(1.0) and c["delay_s"] == 0.0
    assert met["mean_nrms_error"] == 0.0
    assert met["false_cues"]["above_threshold"] == 0 and met["false_cues"]["opposite_sign"] == 0
    assert met["limit_violations"] == 0 and met["workspace_use"]["leg_stroke"] == 0.0
    # Channels where the vehicle feels nothing have no normalised error.
    assert met["channels"]["felt_f_x"]["nrms_error"] is None


@pytest.mark.parametrize("shift", [7, 23])
def test_known_shift_gives_known_delay(shift):
    m = manoeuvre("sine_steer")
    delayed_f = np.vstack([np.tile(m.f_mps2[0], (shift, 1)), m.f_mps2[:-shift]])
    delayed_w = np.vstack([np.zeros((shift, 3)), m.omega_radps[:-shift]])
    met = compute_metrics(m.t_s, m.f_mps2, m.omega_radps, delayed_f, delayed_w, np.zeros((len(m), 6)))
    for name in ("felt_f_y", "felt_omega_x", "felt_omega_z"):
        assert met["channels"][name]["delay_s"] == pytest.approx(shift * DT)
        assert met["channels"][name]["rms_error"] > 0


def test_channel_metrics_scaled_and_inverted():
    t = np.arange(1000) * DT
    v = np.sin(2 * np.pi * 0.5 * t)
    half = channel_metrics(v, 0.5 * v, DT, threshold=0.1)
    assert half["nrms_error"] == pytest.approx(0.5) and half["correlation"] == pytest.approx(1.0)
    inv = channel_metrics(v, -v, DT, threshold=0.1)
    assert inv["nrms_error"] == pytest.approx(2.0) and inv["correlation"] == pytest.approx(-1.0)


def test_limit_violations_and_workspace_use():
    n = 10
    t = np.arange(n) * DT
    rest = np.tile([0.0, 0.0, -9.81], (n, 1))
    poses = np.zeros((n, 6))
    poses[3, 0] = CFG.pos_max[0] * 0.5
    poses[5, 1] = CFG.pos_min[1] * 1.01                    # outside the sway limit
    met = compute_metrics(t, rest, np.zeros((n, 3)), rest, np.zeros((n, 3)), poses,
                          rates=np.zeros((n, 6)), accels=np.zeros((n, 6)), platform_cfg=CFG,
                          solve_time_s=[0.001] * n, statuses=["ok"] * (n - 1) + ["clipped"])
    assert met["workspace_use"]["x"] == pytest.approx(0.5)
    assert met["workspace_use"]["y"] == pytest.approx(1.01)
    assert met["limit_violations"] == 1 and met["limit_violations_by_kind"]["position"] == 1
    assert met["solve_ms"]["p99"] == pytest.approx(1.0)
    assert met["status_counts"] == {"ok": n - 1, "clipped": 1}


def test_limit_check_catches_a_pose_path_faster_than_its_reported_rates():
    """A trajectory consistent with limited rates passes; the same rates reported for poses that
    move 20 % faster fail on velocity (first difference) and a jump fails on acceleration."""
    n = 50
    t = np.arange(n) * DT
    rest = np.tile([0.0, 0.0, -9.81], (n, 1))
    a = 0.99 * CFG.acc_max[1]
    tt = np.minimum(t, 0.99 * CFG.vel_max[1] / a)         # accelerate, then cruise below v_max
    v = a * tt
    y = 0.5 * a * tt ** 2 + v * (t - tt)
    poses, rates, accels = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
    poses[:, 1], rates[:, 1], accels[:, 1] = y, v, np.where(t < tt[-1], a, 0.0)
    args = (t, rest, np.zeros((n, 3)), rest, np.zeros((n, 3)))
    ok = compute_metrics(*args, poses, rates=rates, accels=accels, platform_cfg=CFG, check_path=True)
    assert ok["limit_violations"] == 0
    fast = poses.copy()
    fast[:, 1] *= 1.2
    bad = compute_metrics(*args, fast, rates=rates, accels=accels, platform_cfg=CFG, check_path=True)
    assert bad["limit_violations_by_kind"]["velocity"] > 0
    jump = poses.copy()
    jump[30:, 1] += 0.004                                  # 4 mm in one period: 0.4 m/s extra
    bad = compute_metrics(*args, jump, rates=rates, accels=accels, platform_cfg=CFG, check_path=True)
    # without the path check (the bench: measured rates) only the given rates count
    assert compute_metrics(*args, jump, rates=rates, accels=accels, platform_cfg=CFG)["limit_violations"] == 0
    assert bad["limit_violations_by_kind"]["acceleration"] > 0


class _Ideal:
    """An 'algorithm' that plays back a given pose trajectory (setpoint k = sample k + 1)."""

    name = "playback"
    dt_s = DT

    def __init__(self, poses, rates, accels):
        self.p, self.r, self.a = poses, rates, accels
        self.k = 0

    def reset(self):
        self.k = 0

    def step(self, motion, preview=None):
        self.k += 1
        return PlatformSetpoint(self.p[self.k], self.r[self.k], self.a[self.k])


def test_evaluate_pure_surge_platform_reproduces_its_acceleration():
    n = 800
    t = np.arange(n) * DT
    acc = 0.5 * np.sin(2 * np.pi * 0.8 * t)
    vel = -0.5 / (2 * np.pi * 0.8) * np.cos(2 * np.pi * 0.8 * t) + 0.5 / (2 * np.pi * 0.8)
    poses, rates, accels = np.zeros((n, 6)), np.zeros((n, 6)), np.zeros((n, 6))
    accels[:, 0], rates[:, 0] = acc, vel
    from hil.scenario.manoeuvres import Manoeuvre
    f = np.tile([0.0, 0.0, -9.81], (n, 1))
    f[:, 0] = acc
    man = Manoeuvre("surge", t, f, np.zeros((n, 3)), np.zeros((n, 3)), np.zeros((n, 2)))
    ev = evaluate(_Ideal(poses, rates, accels), man, CFG)
    np.testing.assert_allclose(ev.platform_f_mps2[:, 0], acc, atol=1e-12)
    c = ev.metrics["channels"]["felt_f_x"]
    assert c["rms_error"] == pytest.approx(0.0, abs=1e-9) and c["delay_s"] == 0.0


def test_evaluate_washout_on_braking_stays_inside_limits():
    ev = evaluate(hil.cueing.create("washout", {}, CFG, DT), manoeuvre("braking"), CFG)
    m = ev.metrics
    assert m["limit_violations"] == 0
    assert 0 < m["workspace_use"]["x"] < 1 and 0 < m["workspace_use"]["pitch"] < 1
    fx = m["channels"]["felt_f_x"]                 # the braking is cued: better than a platform at rest
    assert 0.0 < fx["nrms_error"] < 1.0 and fx["correlation"] > 0.0   # (at rest: nrms 1, no correlation)
    assert set(m["channels"]) == set(CHANNELS)
    assert sum(m["status_counts"].values()) == len(ev.t_s) - 1


@pytest.mark.parametrize("name", NAMES)
def test_manoeuvres_are_physically_consistent(name):
    m = manoeuvre(name)
    np.testing.assert_allclose(m.f_mps2[0], [0.0, 0.0, -9.81], atol=1e-12)
    np.testing.assert_allclose(m.omega_radps[0], 0.0, atol=1e-12)
    np.testing.assert_array_equal(m.t_s, np.arange(len(m)) * 0.01)
    # Lateral force from v * r (roll and pitch modes are small).
    ay = m.velocity_mps[:, 0] * m.omega_radps[:, 2]
    assert np.max(np.abs(m.f_mps2[:, 1] - ay)) < 0.05 * max(1.0, np.max(np.abs(ay))) + 0.2
    assert np.max(np.abs(m.euler_rad[:, :2])) < math.radians(4)
    assert np.linalg.norm(m.f_mps2, axis=1).min() > 9.0
    if name == "mixed_drive":
        assert m.t_s[-1] >= 120.0


def _write(tmp_path, text, name="tele.csv"):
    p = tmp_path / name
    p.write_text(text)
    return p


HEADER = ("time_s,specific_force_x_mps2,specific_force_y_mps2,specific_force_z_mps2,"
          "angular_velocity_x_radps,angular_velocity_y_radps,angular_velocity_z_radps\n")


def test_load_motion_csv_reads_and_errors(tmp_path):
    ok = _write(tmp_path, HEADER + "0.0,0,0,-9.81,0,0,0\n0.01,1.0,0,-9.81,0,0,0.1\n")
    m = load_motion_csv(ok)
    assert m.f_mps2.shape == (2, 3) and m.omega_radps[1, 2] == 0.1 and m.dt_s == pytest.approx(0.01)
    assert np.all(np.isnan(m.euler_rad))
    bad = _write(tmp_path, HEADER.replace("specific_force_y_mps2", "spec_y") + "0,0,0,-9.81,0,0,0\n", "b.csv")
    with pytest.raises(ConfigError, match=r"b\.csv.*specific_force_y_mps2"):
        load_motion_csv(bad)
    nan = _write(tmp_path, HEADER + "0.0,0,0,-9.81,0,0,0\n0.01,nan,0,-9.81,0,0,0\n", "n.csv")
    with pytest.raises(ConfigError, match=r"n\.csv.*line 3.*specific_force_x_mps2"):
        load_motion_csv(nan)
    text = _write(tmp_path, HEADER + "0.0,0,0,-9.81,0,0,0\n0.01,x,0,-9.81,0,0,0\n", "t.csv")
    with pytest.raises(ConfigError, match="expected a number, found 'x'"):
        load_motion_csv(text)
    with pytest.raises(ConfigError, match="not found"):
        load_motion_csv(tmp_path / "missing.csv")
    with pytest.raises(ConfigError, match="unknown manoeuvre 'brakin'.*did you mean 'braking'"):
        manoeuvre("brakin")


# ---------------------------------------------------------------------------------------------
# The score (docs/metrics.md): linear felt signals, error / max(vehicle RMS, threshold), false cues

from hil.analysis.evaluation import DEFAULT_SCORE_WEIGHTS, linear_felt_signals, score_metrics
from hil.perception import VestibularParams, perceive

TH = list(VestibularParams().thresholds_mps2) + list(VestibularParams().thresholds_radps)


def test_linear_felt_signals_match_the_perception_models_linear_form():
    """python-control transfer functions vs hil.perception's state-space form without dead zones
    (two independent discretisations of the same tables: agree within a few % of the peak)."""
    m = manoeuvre("lane_change")
    lin = linear_felt_signals(m.f_mps2, m.omega_radps, m.f_mps2, m.omega_radps, DT)
    ref_f, ref_w = perceive(m.f_mps2, m.omega_radps, DT, dead_zone=False)
    for got, ref in ((lin["vehicle_f"], ref_f), (lin["vehicle_omega"], ref_w)):
        for j in range(3):
            peak = np.max(np.abs(ref[:, j]))
            if peak > 1e-6:
                assert np.max(np.abs(got[:, j] - ref[:, j])) < 0.05 * peak


def test_linear_felt_dc_gain_and_rest():
    """A sustained specific-force change is felt as K times it (Table 2.2, K = 0.4); rest is 0;
    a constant angular velocity from the start is felt as 0 (canals are high-pass)."""
    n = 8000                                       # 80 s: the slow pole (5.33 s) has settled
    f = np.tile([0.0, 1.0, -9.81], (n, 1))
    f[:100, 1] = 0.0                               # step of 1 m/s^2 at t = 1 s
    w = np.tile([0.0, 0.0, 0.2], (n, 1))           # constant yaw rate from the start
    lin = linear_felt_signals(f, w, np.tile([0.0, 0.0, -9.81], (n, 1)), np.zeros((n, 3)), DT)
    assert lin["vehicle_f"][-1, 1] == pytest.approx(0.4, rel=1e-3)
    assert np.max(np.abs(lin["vehicle_f"][:100])) < 1e-12
    assert np.max(np.abs(lin["vehicle_omega"][:, 2])) < 1e-9
    assert np.max(np.abs(lin["platform_f"])) < 1e-12


def test_score_of_no_motion_is_one_on_excited_channels_and_identity_is_zero():
    m = manoeuvre("lane_change")
    n = len(m)
    rest = np.tile([0.0, 0.0, -9.81], (n, 1))
    still = compute_metrics(m.t_s, m.f_mps2, m.omega_radps, rest, np.zeros((n, 3)), np.zeros((n, 6)))
    lin = linear_felt_signals(m.f_mps2, m.omega_radps, rest, np.zeros((n, 3)), DT)
    veh = np.hstack([lin["vehicle_f"], lin["vehicle_omega"]])
    for j, name in enumerate(CHANNELS):
        rms_v = float(np.sqrt(np.mean(veh[:, j] ** 2)))
        assert still["score_channels"][name] == pytest.approx(rms_v / max(rms_v, TH[j]))
    assert still["score_channels"]["felt_f_y"] == pytest.approx(1.0)      # excited: exactly 1
    assert still["score"] == pytest.approx(np.mean(list(still["score_channels"].values())))
    assert still["false_cue_s"]["total"] == 0.0     # no motion: never a false cue
    same = compute_metrics(m.t_s, m.f_mps2, m.omega_radps, m.f_mps2, m.omega_radps, np.zeros((n, 6)))
    assert same["score"] == 0.0 and same["false_cue_s"]["total"] == 0.0


def test_score_normalises_a_barely_excited_channel_by_its_threshold():
    """A vehicle channel far below threshold: the error is divided by the threshold, not by the
    channel's own tiny RMS (which would make a small error look huge)."""
    n = 500
    veh = np.zeros((n, 6))
    veh[:, 3] = 0.01 * TH[3]                       # roll rate at 1 % of its threshold
    plat = veh.copy()
    plat[:, 3] += 0.5 * TH[3]                      # error of half a threshold
    out = score_metrics(veh, plat, DT, TH, weights={"felt_omega_x": 1.0})
    assert out["score_channels"]["felt_omega_x"] == pytest.approx(0.5)
    assert out["score"] == pytest.approx(0.5)      # only that channel weighs
    assert out["score_weights"]["felt_f_x"] == 0.0


def test_false_cue_seconds_per_channel_and_total():
    n = 400
    veh, plat = np.zeros((n, 6)), np.zeros((n, 6))
    plat[0:50, 1] = 2 * TH[1]                      # 0.5 s above threshold, vehicle feels nothing
    veh[100:200, 5], plat[100:130, 5] = 2 * TH[5], -2 * TH[5]   # 0.3 s opposite sign
    plat[130:200, 5] = 2 * TH[5]                   # same sign: not a false cue
    plat[300:400, 0] = 0.5 * TH[0]                 # below threshold: not a false cue
    out = score_metrics(veh, plat, DT, TH)
    fc = out["false_cue_s"]
    assert fc["felt_f_y"] == pytest.approx(0.5) and fc["felt_omega_z"] == pytest.approx(0.3)
    assert fc["felt_f_x"] == 0.0
    assert fc["total"] == pytest.approx(0.8)
    assert out["false_cue_s_by_kind"]["above_threshold"]["felt_f_y"] == pytest.approx(0.5)
    assert out["false_cue_s_by_kind"]["opposite_sign"]["felt_omega_z"] == pytest.approx(0.3)


def test_score_weights_bad_input_names_the_channel():
    z = np.zeros((10, 6))
    with pytest.raises(Exception, match="felt_f_q.*did you mean"):
        score_metrics(z, z, DT, TH, weights={"felt_f_q": 1.0})
    with pytest.raises(Exception, match="felt_f_x: expected a finite weight >= 0, found -1"):
        score_metrics(z, z, DT, TH, weights={"felt_f_x": -1})
    assert set(DEFAULT_SCORE_WEIGHTS) == set(CHANNELS)
