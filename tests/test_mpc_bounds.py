"""The MPC's compiled per-period bounds (hil.cueing.mpc_bounds) by what they promise (each leg's
share of its room, the rate it cannot brake below, the dead zone's blend at its limits), and the
compiled leg lengths against a geometry written independently from the platform file."""

import numpy as np

from hil.cueing.mpc_bounds import dead_zone_rates, felt_bounds, leg_row_bounds
from hil.platform.kinematics import inverse_kinematics, load_platform

RNG = np.random.default_rng(11)


def _leg_rows(n, rows, width, groups, legs):
    rowpart = RNG.normal(scale=0.05, size=(n, rows))
    hi_soft, lo_soft = np.full(6, 1.8), np.full(6, 1.2)
    cols_hi = RNG.integers(0, 6, size=(rows, width))                # members' upper shares (0..5)
    cols_lo = cols_hi + 6                                           # and their lower shares (6..11)
    lo, hi = np.empty((n, rows)), np.empty((n, rows))
    leg_row_bounds(rowpart, legs, hi_soft, lo_soft, 1.0 / groups, cols_hi, cols_lo, lo, hi)
    return rowpart, hi_soft, lo_soft, cols_hi, lo, hi


def test_a_leg_row_may_use_each_members_share_of_its_room_and_no_more():
    """What the bounds promise: a row's length change may grow by ``hi - rowpart`` (shrink by
    ``rowpart - lo``) and every member leg still keeps within its ``1/groups`` share of the room
    to its soft end, the tightest member exactly at its share; a member at its soft end pins the
    row to its own part; legs in the middle of the stroke leave the row's own part inside."""
    n, rows, width, groups = 13, 9, 4, 3
    legs = 1.5 + RNG.uniform(-0.25, 0.25, size=(n, 6))
    legs[0, :] = 1.8                                               # every leg at its soft upper end
    legs[1, :] = 1.2                                               # and at its soft lower end
    rowpart, hi_soft, lo_soft, cols, lo, hi = _leg_rows(n, rows, width, groups, legs)
    for k in range(n):
        for r in range(rows):
            members = cols[r]
            up, down = hi[k, r] - rowpart[k, r], rowpart[k, r] - lo[k, r]
            assert np.all(legs[k, members] + groups * up <= hi_soft[members] + 1e-12)
            assert np.all(legs[k, members] - groups * down >= lo_soft[members] - 1e-12)
            assert np.isclose(np.max(legs[k, members] + groups * up - hi_soft[members]), 0.0, atol=1e-12)
            assert np.isclose(np.min(legs[k, members] - groups * down - lo_soft[members]), 0.0, atol=1e-12)
    np.testing.assert_array_equal(hi[0], rowpart[0])               # no room up: the row's own part
    np.testing.assert_array_equal(lo[1], rowpart[1])               # no room down
    inside = slice(2, n)
    assert np.all(lo[inside] <= rowpart[inside]) and np.all(rowpart[inside] <= hi[inside])


def test_felt_bounds_free_a_felt_axis_and_never_outrun_the_angular_acceleration_limit():
    """On an axis the vehicle feels, both bounds are the rate limit; elsewhere the felt rotation is
    held to felt_max, and the total rate to felt_max unless the platform is still turning faster
    and cannot brake below that yet (|w_prev| minus what the acceleration limit takes off by then),
    never above the rate limit."""
    n = 13
    thr, felt_max, rate_max = np.array([0.05, 0.06, 0.04]), np.array([0.047, 0.047, 0.04]), np.array([0.5, 0.5, 0.6])
    y = np.zeros((n, 9))
    y[:, :3] = RNG.uniform(-0.1, 0.1, size=(n, 3))
    w_prev = np.array([0.3, 0.0, 0.02])                 # roll still turning fast, pitch at rest, yaw slow
    drop = np.cumsum(np.full(n, 0.05))[:, None] * np.array([1.0, 1.0, 0.5])
    hi, felt_hi = np.empty((n, 3)), np.empty((n, 3))
    felt_bounds(y, thr, felt_max, rate_max, w_prev, drop, hi, felt_hi)
    felt = np.abs(y[:, :3]) >= thr
    assert felt.any() and (~felt).any()
    np.testing.assert_array_equal(hi[felt], np.broadcast_to(rate_max, (n, 3))[felt])
    np.testing.assert_array_equal(felt_hi[felt], np.broadcast_to(rate_max, (n, 3))[felt])
    quiet = ~felt
    np.testing.assert_array_equal(felt_hi[quiet], np.broadcast_to(felt_max, (n, 3))[quiet])
    still_turning = np.maximum(w_prev - drop, 0.0)                  # the rate it cannot brake below
    assert np.all(hi[quiet] >= np.maximum(felt_max, still_turning)[quiet])
    assert np.all(hi[quiet] <= np.maximum(felt_max, still_turning + 1e-6)[quiet])
    assert np.all(hi <= rate_max)
    assert np.all(hi[quiet[:, 1], 1] == felt_max[1])               # pitch at rest: just the felt bound
    assert hi[0, 0] > felt_max[0] or felt[0, 0]                    # roll, one stage on: still turning


def test_dead_zone_rates_move_only_the_unfelt_rates_towards_the_plan():
    """share 0: the vehicle's rates as they are; share 1: the plan's own (clipped) felt rates where
    the vehicle feels nothing; in between, on the segment between the two; felt axes and the
    other columns never move."""
    n = 13
    thr, felt_max = np.array([0.05, 0.06, 0.04]), np.array([0.047, 0.047, 0.04])
    y = RNG.uniform(-0.1, 0.1, size=(n, 9))
    plat = RNG.uniform(-0.1, 0.1, size=(n, 3))
    quiet = np.abs(y[:, :3]) < thr
    assert quiet.any() and (~quiet).any()
    outs = {}
    for share in (0.0, 0.9, 1.0):
        out = np.empty_like(y)
        dead_zone_rates(y, plat, thr, felt_max, share, out)
        outs[share] = out
        np.testing.assert_array_equal(out[:, 3:], y[:, 3:])
        np.testing.assert_array_equal(out[:, :3][~quiet], y[:, :3][~quiet])
    np.testing.assert_array_equal(outs[0.0], y)
    clipped = np.clip(plat, -felt_max, felt_max)
    np.testing.assert_allclose(outs[1.0][:, :3][quiet], clipped[quiet], rtol=0, atol=0)
    mid = outs[0.9][:, :3][quiet]
    lo, hi = np.minimum(y[:, :3], clipped)[quiet], np.maximum(y[:, :3], clipped)[quiet]
    assert np.all((lo - 1e-15 <= mid) & (mid <= hi + 1e-15))
    np.testing.assert_allclose(np.abs(mid - clipped[quiet]), 0.1 * np.abs(y[:, :3][quiet] - clipped[quiet]),
                               rtol=1e-12, atol=1e-15)


def test_compiled_leg_lengths_equal_an_independent_geometry_for_any_input_form():
    """The compiled leg lengths against the legs written from the platform file with scipy's
    rotation (tests/test_kinematics.py), for a batch, one pose as a list and a strided view."""
    from test_kinematics import _reference_leg_lengths

    cfg = load_platform()
    poses = RNG.normal(scale=[0.1, 0.1, 0.1, 0.1, 0.1, 0.2], size=(3, 4, 6))
    want = _reference_leg_lengths(poses)
    np.testing.assert_allclose(inverse_kinematics(cfg, poses), want, rtol=0, atol=1e-13)
    one = inverse_kinematics(cfg, poses[1, 2].tolist())              # a list, one pose
    assert one.shape == (6,)
    np.testing.assert_allclose(one, want[1, 2], rtol=0, atol=1e-13)
    strided = poses.reshape(-1, 6)[::2]                               # a non-contiguous view
    np.testing.assert_allclose(inverse_kinematics(cfg, strided), want.reshape(-1, 6)[::2], rtol=0, atol=1e-13)
