"""The MPC's compiled per-period bounds (hil.cueing.mpc_bounds) against their definitions written
out with numpy here, and the compiled leg lengths against the geometry of each leg vector."""

import numpy as np

from hil.cueing.mpc_bounds import dead_zone_rates, felt_bounds, leg_row_bounds
from hil.platform.kinematics import _legs, inverse_kinematics, load_platform

RNG = np.random.default_rng(11)


def test_leg_row_bounds_are_the_smallest_free_share_of_each_rows_members():
    n, rows, width = 13, 9, 4
    rowpart = RNG.normal(scale=0.05, size=(n, rows))
    legs = 1.5 + RNG.normal(scale=0.1, size=(n, 6))
    hi_soft, lo_soft = np.full(6, 1.8), np.full(6, 1.2)
    cols_hi = RNG.integers(0, 12, size=(rows, width))
    cols_lo = np.where(cols_hi < 6, cols_hi + 6, cols_hi - 6)
    lo, hi = np.empty((n, rows)), np.empty((n, rows))
    leg_row_bounds(rowpart, legs, hi_soft, lo_soft, 1.0 / 3, cols_hi, cols_lo, lo, hi)
    free = np.concatenate([hi_soft - legs, legs - lo_soft], axis=1) / 3
    for r in range(rows):
        np.testing.assert_allclose(hi[:, r], rowpart[:, r] + free[:, cols_hi[r]].min(axis=1), rtol=0, atol=1e-15)
        np.testing.assert_allclose(lo[:, r], rowpart[:, r] - free[:, cols_lo[r]].min(axis=1), rtol=0, atol=1e-15)


def test_felt_bounds_free_a_felt_axis_and_never_outrun_the_angular_acceleration_limit():
    n = 13
    thr, felt_max, rate_max = np.array([0.05, 0.06, 0.04]), np.array([0.047, 0.047, 0.04]), np.array([0.5, 0.5, 0.6])
    y = np.zeros((n, 9))
    y[:, :3] = RNG.uniform(-0.1, 0.1, size=(n, 3))
    w_prev = np.array([0.3, 0.0, 0.02])
    drop = np.cumsum(np.full(n, 0.05))[:, None] * np.array([1.0, 1.0, 0.5])
    hi, felt_hi = np.empty((n, 3)), np.empty((n, 3))
    felt_bounds(y, thr, felt_max, rate_max, w_prev, drop, hi, felt_hi)
    felt = np.abs(y[:, :3]) >= thr
    reach = np.maximum(w_prev - drop, 0.0) + 1e-6
    np.testing.assert_array_equal(hi, np.minimum(np.where(felt, rate_max, np.maximum(felt_max, reach)), rate_max))
    np.testing.assert_array_equal(felt_hi, np.where(felt, rate_max, felt_max))
    assert np.all(hi[~felt] >= felt_max[np.nonzero(~felt)[1]])        # never below the felt bound


def test_dead_zone_rates_move_only_the_unfelt_rates_towards_the_plan():
    n = 13
    thr, felt_max = np.array([0.05, 0.06, 0.04]), np.array([0.047, 0.047, 0.04])
    y = RNG.uniform(-0.1, 0.1, size=(n, 9))
    plat = RNG.uniform(-0.1, 0.1, size=(n, 3))
    out = np.empty_like(y)
    dead_zone_rates(y, plat, thr, felt_max, 0.9, out)
    quiet = np.abs(y[:, :3]) < thr
    want = y.copy()
    want[:, :3] = np.where(quiet, 0.9 * np.clip(plat, -felt_max, felt_max) + (1.0 - 0.9) * y[:, :3], y[:, :3])
    np.testing.assert_array_equal(out, want)


def test_compiled_leg_lengths_are_the_norms_of_the_leg_vectors_for_any_batch_shape():
    cfg = load_platform()
    poses = RNG.normal(scale=[0.1, 0.1, 0.1, 0.1, 0.1, 0.2], size=(3, 4, 6))
    v, _ = _legs(cfg, poses)
    np.testing.assert_allclose(inverse_kinematics(cfg, poses), np.linalg.norm(v, axis=-1), rtol=0, atol=1e-14)
    one = inverse_kinematics(cfg, poses[1, 2].tolist())              # a list, one pose
    assert one.shape == (6,)
    np.testing.assert_allclose(one, np.linalg.norm(v[1, 2], axis=-1), rtol=0, atol=1e-14)
    strided = poses.reshape(-1, 6)[::2]                               # a non-contiguous view
    np.testing.assert_allclose(inverse_kinematics(cfg, strided), np.linalg.norm(v.reshape(-1, 6, 3)[::2], axis=-1),
                               rtol=0, atol=1e-14)
