"""hil.platform.kinematics: identities (IK then FK), Jacobian vs finite differences, head-motion physics
(thesis eq. 2.28), the data-sheet envelope against the leg stroke, and bad-input errors."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import ConfigError, KinematicsError
from hil.platform.kinematics import (DEFAULT_PLATFORM, euler_rate_matrix, forward_kinematics, head_motion,
                                    leg_jacobian_inverse_into, newton_pose_into,
                            in_workspace, inverse_kinematics, inverse_kinematics_checked,
                            leg_jacobian, load_platform, rotation_matrix)

CFG = load_platform()
G = 9.81


def _pose_in_envelope(frac: float = 0.5):
    """Random poses inside a scaled copy of the data-sheet envelope that keep legs in stroke."""
    lo, hi = CFG.pos_min * frac, CFG.pos_max * frac
    return st.tuples(*[st.floats(float(a), float(b)) for a, b in zip(lo, hi)]).map(np.array).filter(
        lambda p: in_workspace(CFG, p))


# ---- geometry -------------------------------------------------------------------------------

def test_neutral_legs_are_1_200_m():
    """docs/models.md §2: every neutral leg is 1.200 m (sqrt(1 + 1.36 - 1.2 cos 40°) = 1.2003 m)."""
    expected = math.sqrt(1.0 + 1.0 + 0.36 - 2 * 0.6 * math.cos(math.radians(40.0)))
    np.testing.assert_allclose(CFG.neutral_leg_len_m, expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(inverse_kinematics(CFG, np.zeros(6)), CFG.neutral_leg_len_m, atol=1e-15)
    assert abs(expected - 1.200) < 5e-4


def test_config_converts_degrees_to_si():
    assert CFG.pos_max[3] == pytest.approx(math.radians(21.0))
    assert CFG.vel_max[5] == pytest.approx(math.radians(40.0))
    assert CFG.acc_min[2] == pytest.approx(-0.7 * 9.81)
    assert CFG.acc_max[3] == pytest.approx(math.radians(500.0))
    np.testing.assert_allclose(np.linalg.norm(CFG.base_joints_m, axis=1), 1.0)
    np.testing.assert_allclose(CFG.platform_joints_m[1], 0.6 * np.array(
        [math.cos(math.radians(50)), math.sin(math.radians(50)), 0.0]))


def test_single_dof_data_sheet_excursions_fit_the_stroke():
    """Each single-DOF envelope extreme needs legs 1.03–1.39 m (docs/models.md §2), inside 0.99–1.41 m."""
    lengths = []
    for i in range(6):
        for extreme in (CFG.pos_min[i], CFG.pos_max[i]):
            pose = np.zeros(6)
            pose[i] = extreme
            lengths.append(inverse_kinematics_checked(CFG, pose))
    lengths = np.concatenate(lengths)
    assert lengths.min() >= CFG.len_min_m and lengths.max() <= CFG.len_max_m
    assert round(lengths.min(), 2) == 1.03 and round(lengths.max(), 2) == 1.39


def test_combined_excursion_hits_leg_limits_first():
    """All six DOF at their envelope maxima together is outside the stroke (docs/models.md §2)."""
    pose = CFG.pos_max.copy()
    assert not in_workspace(CFG, pose)
    with pytest.raises(KinematicsError, match=r"leg \d would be .* m [<>] len_m.._m"):
        inverse_kinematics_checked(CFG, pose)


def test_heave_up_lengthens_legs_symmetrically():
    """z < 0 is up (z down axes): the legs lengthen, all by the same amount."""
    legs = inverse_kinematics(CFG, [0, 0, -0.1, 0, 0, 0])
    assert np.all(legs > CFG.neutral_leg_len_m)
    np.testing.assert_allclose(legs, legs[0], atol=1e-15)
    horiz = np.linalg.norm((CFG.platform_joints_m - CFG.base_joints_m)[0])
    assert legs[0] == pytest.approx(math.hypot(horiz, CFG.neutral_height_m + 0.1), abs=1e-14)


# ---- rotations ------------------------------------------------------------------------------

def test_rotation_matrix_convention():
    """R (S->I) is orthonormal; pitch up (θ > 0) lifts the nose: S's x axis gets a -z component."""
    R = rotation_matrix(0.3, -0.2, 0.7)
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-15)
    assert np.linalg.det(R) == pytest.approx(1.0)
    nose = rotation_matrix(0.0, 0.1, 0.0) @ [1.0, 0.0, 0.0]
    assert nose[2] == pytest.approx(-math.sin(0.1))
    right = rotation_matrix(0.1, 0.0, 0.0) @ [0.0, 1.0, 0.0]   # roll right: right side goes down
    assert right[2] == pytest.approx(math.sin(0.1))
    yawed = rotation_matrix(0.0, 0.0, 0.1) @ [1.0, 0.0, 0.0]   # yaw right: nose towards +y
    assert yawed[1] == pytest.approx(math.sin(0.1))
    # L = Rx Ry Rz, composed from the elementary rotations (thesis eq. 2.15–2.17)
    def rx(a): return np.array([[1, 0, 0], [0, math.cos(a), math.sin(a)], [0, -math.sin(a), math.cos(a)]])
    def ry(a): return np.array([[math.cos(a), 0, -math.sin(a)], [0, 1, 0], [math.sin(a), 0, math.cos(a)]])
    def rz(a): return np.array([[math.cos(a), math.sin(a), 0], [-math.sin(a), math.cos(a), 0], [0, 0, 1]])
    np.testing.assert_allclose(R.T, rx(0.3) @ ry(-0.2) @ rz(0.7), atol=1e-15)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(st.tuples(*[st.floats(-0.4, 0.4)] * 3), st.tuples(*[st.floats(-1.0, 1.0)] * 3))
def test_euler_rate_matrix_gives_body_rate(eta, eta_dot):
    """ω = E η̇ equals the body rate from Rᵀ Ṙ = [ω]x, with Ṙ by central differences."""
    eta, eta_dot = np.array(eta), np.array(eta_dot)
    h = 1e-6
    Rdot = (rotation_matrix(*(eta + h * eta_dot)) - rotation_matrix(*(eta - h * eta_dot))) / (2 * h)
    W = rotation_matrix(*eta).T @ Rdot
    omega = np.array([W[2, 1], W[0, 2], W[1, 0]])
    np.testing.assert_allclose(euler_rate_matrix(eta[0], eta[1]) @ eta_dot, omega, atol=1e-8)


# ---- inverse / forward kinematics -----------------------------------------------------------

@settings(max_examples=60, deadline=None, derandomize=True)
@given(_pose_in_envelope(1.0))
def test_inverse_then_forward_returns_pose(pose):
    legs = inverse_kinematics_checked(CFG, pose)
    back = forward_kinematics(CFG, legs)
    np.testing.assert_allclose(back, pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(inverse_kinematics(CFG, back), legs, rtol=0, atol=1e-12)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(_pose_in_envelope(0.8), st.tuples(*[st.floats(-1, 1)] * 6).map(np.array))
def test_forward_kinematics_warm_start(pose, offset):
    """Warm-started from a nearby pose (as the FMU does), FK converges to the same pose."""
    legs = inverse_kinematics(CFG, pose)
    back = forward_kinematics(CFG, legs, pose0=pose + 0.01 * offset)
    np.testing.assert_allclose(back, pose, rtol=0, atol=1e-9)


def test_vectorised_inverse_kinematics_matches_loop():
    poses = np.array([[0.1, 0, 0, 0, 0, 0], [0, 0, -0.1, 0.1, 0, 0], [0.02, -0.05, 0.03, -0.1, 0.2, 0.3]])
    np.testing.assert_allclose(inverse_kinematics(CFG, poses), [inverse_kinematics(CFG, p) for p in poses])
    np.testing.assert_allclose(leg_jacobian(CFG, poses), [leg_jacobian(CFG, p) for p in poses])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(_pose_in_envelope(1.0))
def test_leg_jacobian_matches_finite_differences(pose):
    h = 1e-6
    fd = np.column_stack([(inverse_kinematics(CFG, pose + h * e) - inverse_kinematics(CFG, pose - h * e)) / (2 * h)
                          for e in np.eye(6)])
    np.testing.assert_allclose(leg_jacobian(CFG, pose), fd, rtol=0, atol=1e-8)


def test_forward_kinematics_rejects_legs_outside_stroke():
    legs = CFG.neutral_leg_len_m.copy()
    legs[3] = 1.5
    with pytest.raises(KinematicsError, match="leg 4 length 1.500000 m is outside the stroke"):
        forward_kinematics(CFG, legs)
    legs[3] = float("nan")
    with pytest.raises(KinematicsError, match="not finite"):
        forward_kinematics(CFG, legs)


def test_forward_kinematics_reports_non_convergence():
    legs = inverse_kinematics_checked(CFG, [0.05, 0.05, -0.05, 0.1, 0.1, 0.15])
    with pytest.raises(KinematicsError, match="did not converge in 1 iterations"):
        forward_kinematics(CFG, legs, max_iter=1)


def test_pose_outside_stroke_names_leg_and_limit():
    with pytest.raises(KinematicsError, match=r"leg 1 would be 1\.4\d+ m > len_max_m 1\.41 m"):
        inverse_kinematics_checked(CFG, [0, 0, -0.3, 0, 0, 0])
    with pytest.raises(KinematicsError, match=r"< len_min_m 0\.99 m"):
        inverse_kinematics_checked(CFG, [0, 0, 0.3, 0, 0, 0])
    with pytest.raises(KinematicsError, match="not finite"):
        inverse_kinematics_checked(CFG, [0, 0, float("nan"), 0, 0, 0])
    assert not in_workspace(CFG, [0, 0, 0.3, 0, 0, 0])
    assert in_workspace(CFG, np.zeros(6))


# ---- head motion ----------------------------------------------------------------------------

def test_head_motion_at_neutral_and_rest():
    f, w = head_motion(CFG, np.zeros(6), np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(f, [0.0, 0.0, -G], atol=1e-15)
    np.testing.assert_allclose(w, 0.0)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.floats(-0.38, 0.38), st.floats(-0.36, 0.36), st.floats(-0.38, 0.38))
def test_static_tilt_gives_seed_eq_2_28(roll, pitch, yaw):
    """f = (g sinθ, -g cosθ sinφ, -g cosθ cosφ) for a static tilt; yaw changes nothing."""
    f, w = head_motion(CFG, [0.01, -0.02, 0.03, roll, pitch, yaw], np.zeros(6), np.zeros(6))
    np.testing.assert_allclose(f, [G * math.sin(pitch), -G * math.cos(pitch) * math.sin(roll),
                                   -G * math.cos(pitch) * math.cos(roll)], atol=1e-13)
    np.testing.assert_allclose(w, 0.0, atol=0)


def test_pure_surge_acceleration():
    f, _ = head_motion(CFG, np.zeros(6), np.zeros(6), [2.5, 0, 0, 0, 0, 0])
    np.testing.assert_allclose(f, [2.5, 0.0, -G], atol=1e-15)
    f, _ = head_motion(CFG, np.zeros(6), np.zeros(6), [0, 0, -1.0, 0, 0, 0])   # heave up: feel heavier
    np.testing.assert_allclose(f, [0.0, 0.0, -G - 1.0], atol=1e-15)


def test_angular_acceleration_and_rate_at_head_lever_arm():
    """Pitch-up acceleration at neutral tips the head (r above S) backwards, a_x = -θ̈ r; a yaw rate
    ψ̇ alone at neutral gives ω = (0, 0, ψ̇) and no centripetal term (head on the yaw axis)."""
    r = CFG.head_height_m
    f, w = head_motion(CFG, np.zeros(6), np.zeros(6), [0, 0, 0, 0, 3.0, 0])
    np.testing.assert_allclose(f, [-3.0 * r, 0.0, -G], atol=1e-14)
    f, w = head_motion(CFG, np.zeros(6), [0, 0, 0, 0.0, 0.0, 0.5], np.zeros(6))
    np.testing.assert_allclose(w, [0, 0, 0.5], atol=1e-15)
    np.testing.assert_allclose(f, [0, 0, -G], atol=1e-14)
    f, w = head_motion(CFG, np.zeros(6), [0, 0, 0, 2.0, 0, 0], np.zeros(6))   # roll rate: centripetal
    np.testing.assert_allclose(f, [0, 0, -G + 4.0 * r], atol=1e-14)         # towards the axis (+z)


def test_head_motion_matches_finite_differences_of_a_trajectory():
    """Head position in I differentiated twice numerically, minus g, rotated into D."""
    t = np.linspace(0.0, 1.0, 2001)
    dt = t[1] - t[0]
    amp = np.array([0.05, -0.04, 0.03, 0.1, -0.08, 0.15])
    freq = np.array([1.1, 0.7, 1.3, 0.9, 1.7, 0.5])
    pose = amp * np.sin(2 * np.pi * freq * t[:, None])
    rate = amp * 2 * np.pi * freq * np.cos(2 * np.pi * freq * t[:, None])
    accel = -amp * (2 * np.pi * freq) ** 2 * np.sin(2 * np.pi * freq * t[:, None])
    f, w = head_motion(CFG, pose, rate, accel)
    R = rotation_matrix(pose[:, 3], pose[:, 4], pose[:, 5])
    head_I = pose[:, :3] + np.einsum("nij,j->ni", R, [0.0, 0.0, -CFG.head_height_m])
    acc_I = np.gradient(np.gradient(head_I, dt, axis=0), dt, axis=0)
    f_fd = np.einsum("nji,nj->ni", R, acc_I - [0.0, 0.0, G])
    np.testing.assert_allclose(f[5:-5], f_fd[5:-5], atol=2e-3)
    Rdot = np.gradient(R, dt, axis=0)
    W = np.einsum("nji,njk->nik", R, Rdot)
    np.testing.assert_allclose(w[5:-5], np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], 1)[5:-5], atol=1e-4)


# ---- config errors --------------------------------------------------------------------------

def _variant(tmp_path: Path, old: str, new: str) -> Path:
    text = DEFAULT_PLATFORM.read_text()
    assert old in text
    p = tmp_path / "bad.toml"
    p.write_text(text.replace(old, new, 1))
    return p


@pytest.mark.parametrize("old, new, key, message", [
    ("[-10.0, 10.0, 110.0, 130.0, 230.0, 250.0]", "[-10.0, 10.0, 110.0, 130.0, 230.0]",
     "geometry.base_joint_angles_deg", "expected an array of 6 numbers, found 5 values"),
    ("base_radius_m = 1.0", "base_radius_m = 0.0", "geometry.base_radius_m", "expected > 0.0 m, found 0.0 m"),
    ("platform_radius_m = 0.6", "platform_radius_m = -0.6", "geometry.platform_radius_m", "expected > 0.0"),
    ("len_max_m = 1.41", "len_max_m = 0.95", "legs.len_max_m", "expected len_max_m > len_min_m"),
    ("neutral_height_m = 1.0", "neutral_height_m = 1.5", "geometry", "cannot reach neutral: leg 1"),
    ("len_min_m = 0.99", "len_min_m = 1.25", "geometry", "cannot reach neutral"),
    ("vel_max_mps = 0.6", "vel_max_mps = 'fast'", "legs.vel_max_mps", "expected a finite number, found 'fast'"),
    ("servo_damping = 0.9", "servo_dampign = 0.9", "legs.servo_dampign", "did you mean 'servo_damping'"),
    ("servo_damping = 0.9", "", "legs.servo_damping", "missing key"),
    ("pos_max = [0.259,", "pos_max = [-0.1,", "envelope.pos_min[0]", "x: expected pos_min <= 0 <= pos_max"),
    ("pos_max = [0.259, 0.259, 0.178, 21.0,", "pos_max = [0.259, 0.259, 0.178, 1e5,", "envelope.pos_max[3]",
     "roll: expected |pos_max| <= 89 deg, found 100000 deg"),      # it named node.park_force_fraction
    ("pos_max = [0.259,", "pos_max = [100.0,", "envelope.pos_max[0]", "x: expected |pos_max| <= 1.41 m"),
    ("head_height_m = 1.0", "head_height_m = -10.0", "geometry.head_height_m", "expected >= 0.0 m"),
    ("[-50.0, 50.0, 70.0, 170.0, 190.0, 290.0]", "[-10.0, 10.0, 110.0, 130.0, 230.0, 250.0]",
     "geometry", "singular at neutral"),   # radial legs: yaw moves no leg to first order
])
def test_bad_geometry_file_names_file_and_key(tmp_path, old, new, key, message):
    path = _variant(tmp_path, old, new)
    with pytest.raises(ConfigError) as exc:
        load_platform(path)
    assert exc.value.file == str(path)
    assert exc.value.key == key
    assert message in str(exc.value)
    assert str(path) in str(exc.value)


def test_missing_file_is_config_error(tmp_path):
    with pytest.raises(ConfigError, match="file not found"):
        load_platform(tmp_path / "none.toml")


def test_fmu_parameters_from_file():
    p = CFG.fmu_parameters()
    assert p["base_joint_angle_3_rad"] == pytest.approx(math.radians(110.0), abs=1e-15)
    assert p["platform_joint_angle_6_rad"] == pytest.approx(math.radians(290.0), abs=1e-15)
    assert (p["leg_len_min_m"], p["leg_len_max_m"], p["leg_vel_max_mps"], p["leg_acc_max_mps2"]) == (0.99, 1.41, 0.6, 12.0)
    # 23 of the kinematic model, the model switch (Int32), 10 of the payload, 17 of the actuators
    assert p["model"] == 0 and isinstance(p.pop("model"), int)
    assert len(p) == 23 + 10 + 19 and all(isinstance(v, float) for v in p.values())


def test_leg_lengths_equal_an_independent_geometry_for_any_batch_shape():
    """inverse_kinematics' one-pose and many-pose paths against the legs written from the
    platform file with scipy's rotation (_reference_leg_lengths), a 3-D batch included; and the
    neutral pose's legs against the closed form sqrt(h0^2 + |p_i - b_i|^2)."""
    cfg = load_platform()
    rng = np.random.default_rng(11)
    poses = rng.normal(scale=[0.1, 0.1, 0.05, 0.3, 0.3, 0.5], size=(2, 7, 6))
    want = _reference_leg_lengths(poses)
    np.testing.assert_allclose(inverse_kinematics(cfg, poses), want, rtol=1e-13)
    np.testing.assert_allclose(inverse_kinematics(cfg, poses[0]), want[0], rtol=1e-13)
    for i in range(7):
        np.testing.assert_allclose(inverse_kinematics(cfg, poses[1, i]), want[1, i], rtol=1e-13)
    # neutral: leg 1 joins base joint -10 deg (r 1.0) to platform joint -50 deg (r 0.6), 1.0 m up
    chord2 = 1.0 ** 2 + 0.6 ** 2 - 2 * 1.0 * 0.6 * math.cos(math.radians(40.0))
    np.testing.assert_allclose(inverse_kinematics(cfg, np.zeros(6)), math.sqrt(1.0 + chord2), rtol=1e-15)


def test_forward_kinematics_can_return_the_jacobian_at_the_pose():
    pose = np.array([0.05, -0.03, 0.04, 0.05, -0.04, 0.08])
    legs = inverse_kinematics(CFG, pose)
    # J at the last iterate: one Newton step of <~1e-4 from the pose (from neutral, from 1e-4 off),
    # or at the pose itself (no step)
    for start, atol in ((None, 1e-5), (pose + 1e-4, 1e-5), (pose, 1e-12)):
        back, jac = forward_kinematics(CFG, legs, start, tol=1e-9, jacobian=True)
        np.testing.assert_allclose(back, pose, atol=1e-8)
        np.testing.assert_allclose(jac, leg_jacobian(CFG, pose), atol=atol)


def test_leg_jacobian_equals_finite_differences_of_an_independent_geometry_for_any_batch_shape():
    """leg_jacobian (one compiled implementation) for a 3-D batch of poses and pose by pose:
    the same bits either way, and within 1e-8 of central differences of the scipy-rotation leg
    lengths (_reference_leg_lengths), independent of hil.platform.kinematics."""
    rng = np.random.default_rng(5)
    poses = rng.normal(scale=[0.1, 0.1, 0.05, 0.2, 0.2, 0.3], size=(2, 4, 6))
    jac = leg_jacobian(CFG, poses)
    assert jac.shape == (2, 4, 6, 6)
    h = 1e-6
    for idx in np.ndindex(2, 4):
        pose = poses[idx]
        np.testing.assert_array_equal(leg_jacobian(CFG, pose), jac[idx])
        fd = np.column_stack([(_reference_leg_lengths(pose + h * e) - _reference_leg_lengths(pose - h * e)) / (2 * h)
                              for e in np.eye(6)])
        np.testing.assert_allclose(jac[idx], fd, rtol=0, atol=1e-8)


def test_newton_pose_into_recovers_the_pose_of_legs_with_a_kept_jacobian():
    """The node's forward kinematics: from a start 1e-4 off, with the inverse Jacobian taken at
    the start (leg_jacobian_inverse_into), Newton steps reach the pose whose (independent) legs
    were given to a leg residual of 1e-13 m; too few steps from further off report False."""
    pose = np.array([0.05, -0.03, 0.04, 0.05, -0.04, 0.08])
    legs = _reference_leg_lengths(pose)
    start = pose + 1e-4 * np.array([1.0, -1.0, 0.5, -0.5, 1.0, -1.0])
    jac, jac_inv, jac_pose = np.empty((1, 6, 6)), np.empty((6, 6)), np.empty(6)
    leg_jacobian_inverse_into(CFG.platform_joints_m, CFG.base_joints_m, CFG.neutral_height_m, start, jac, jac_inv,
                              jac_pose)
    np.testing.assert_array_equal(jac[0], leg_jacobian(CFG, start))
    np.testing.assert_allclose(jac_inv @ jac[0], np.eye(6), atol=1e-12)
    np.testing.assert_array_equal(jac_pose, start)
    out = np.empty(6)
    assert newton_pose_into(CFG.platform_joints_m, CFG.base_joints_m, CFG.neutral_height_m, legs, start, jac_inv,
                            1e-13, 4, np.empty((2, 6)), out)
    assert np.max(np.abs(inverse_kinematics(CFG, out) - legs)) <= 1e-13
    np.testing.assert_allclose(out, pose, rtol=0, atol=1e-12)
    assert not newton_pose_into(CFG.platform_joints_m, CFG.base_joints_m, CFG.neutral_height_m, legs, pose + 0.05,
                                jac_inv, 1e-13, 2, np.empty((2, 6)), out)


def _reference_leg_lengths(pose):
    """Leg lengths written from the platform file alone, independent of hil.platform.kinematics:
    joints on their circles at the file's angles (z down, the platform plane neutral_height_m
    above the base), the platform rotated by scipy's intrinsic z-y'-x'' (yaw, pitch, roll) Euler
    rotation, leg i = |position + R p_i - b_i|."""
    from scipy.spatial.transform import Rotation

    from hil import REPO_ROOT
    from hil.config import load_toml
    geo = load_toml(REPO_ROOT / "configs" / "platform" / "moog_6dof2000e.toml")["geometry"]

    def circle(r, deg):
        a = np.radians(deg)
        return np.stack([r * np.cos(a), r * np.sin(a), np.zeros(6)], axis=1)

    base = circle(geo["base_radius_m"], geo["base_joint_angles_deg"])
    top = circle(geo["platform_radius_m"], geo["platform_joint_angles_deg"])
    pose = np.asarray(pose, float)
    flat = pose.reshape(-1, 6)
    rot = Rotation.from_euler("ZYX", flat[:, [5, 4, 3]]).as_matrix()             # (n, 3, 3)
    centre = flat[:, :3] - np.array([0.0, 0.0, geo["neutral_height_m"]])
    legs = centre[:, None, :] + np.einsum("nij,kj->nki", rot, top) - base[None]
    return np.linalg.norm(legs, axis=-1).reshape(pose.shape[:-1] + (6,))
