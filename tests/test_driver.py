"""Path-following driver: tracking on the ISO 3888-1 line, speed steps, human limits, stop/start.

The test vehicle is a kinematic bicycle written here (L = 2.85 m, lr = 1.5 m, i_s = 16) with a
pedal map and resistance deliberately different from the driver's internal model.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hostile import examples

from hil.config import from_dict
from hil.scenario.driver import DriverParams, Path, PathFollowingDriver, SpeedProfile
from hil.errors import ConfigError
from hil.scenario.scenarios import load_scenario, profile_travel_time_s


def bicycle_run(driver, path, v0, duration_s, dt=0.01, y0=0.0, psi0=0.0):
    L, lr = 2.85, 1.5
    x, y = path.point(0.0)
    y += y0
    psi, v, r = path.heading(0.0) + psi0, v0, 0.0
    log = {k: [] for k in ("t", "x", "y", "psi", "v", "e", "sw", "thr", "brk", "s")}
    for k in range(int(round(duration_s / dt))):
        t = k * dt
        sw, thr, brk = driver.step(t, {"pos_x_m": x, "pos_y_m": y, "yaw_rad": psi, "speed_mps": v,
                                       "yaw_rate_radps": r})
        for key, val in zip(log, (t, x, y, psi, v, driver.lateral_error_m, sw, thr, brk, driver.s_m)):
            log[key].append(val)
        delta = sw / 16.0
        beta = math.atan(lr * math.tan(delta) / L)
        r = v * math.cos(beta) * math.tan(delta) / L
        acc = 3.6 * thr - 8.5 * brk - (0.15 + 0.0005 * v * v) * (v > 0.01)
        x += v * math.cos(psi + beta) * dt
        y += v * math.sin(psi + beta) * dt
        psi += r * dt
        v = max(v + acc * dt, 0.0)
    return {k: np.array(v) for k, v in log.items()}


def test_path_projection_sign_and_arc_length():
    p = Path([0.0, 10.0, 10.0], [0.0, 0.0, 10.0])   # east... x then turn to +y (right)
    s, e = p.project(4.0, 1.5)                       # y > 0 is to the right of a path along +x
    assert s == pytest.approx(4.0) and e == pytest.approx(1.5)
    s, e = p.project(9.0, 5.0)      # second leg heads +y: its right-hand side is -x (z down)
    assert s == pytest.approx(15.0) and e == pytest.approx(1.0)
    assert p.length_m == pytest.approx(20.0)
    assert p.point(15.0) == pytest.approx((10.0, 5.0))


def test_dlc_lateral_error_small_at_80_kmh():
    sc = load_scenario("double_lane_change")
    assert sc.initial_speed_mps == pytest.approx(80 / 3.6, abs=0.01)
    drv = sc.make_driver().driver
    log = bicycle_run(drv, sc.path, sc.initial_speed_mps, sc.path.length_m / sc.initial_speed_mps)
    assert np.max(np.abs(log["e"])) < 0.3
    assert np.all(np.abs(log["v"] - 80 / 3.6) < 0.3)   # entry speed held
    # the path really swerves: the car reaches the section-3 gate centre
    g3 = sc.extras["gates"][1]
    inside = (log["x"] > g3.x_start_m + 8) & (log["x"] < g3.x_end_m - 6)
    assert np.all(np.abs(log["y"][inside] - g3.centre_m) < 0.3)


def test_speed_controller_tracks_a_step_in_target_speed():
    path = Path([0.0, 5000.0], [0.0, 0.0])
    profile = SpeedProfile((0.0, 200.0, 200.01), (15.0, 15.0, 20.0))
    drv = PathFollowingDriver(path, profile, DriverParams(), initial_speed_mps=15.0)
    log = bicycle_run(drv, path, 15.0, 40.0)
    before = log["s"] < 200.0
    assert np.all(np.abs(log["v"][before][100:] - 15.0) < 0.2)
    t_step = log["t"][np.argmax(~before)]
    after = log["t"] > t_step + 15.0
    assert np.all(np.abs(log["v"][after] - 20.0) < 0.1)          # settled on the new speed
    assert np.max(log["v"]) < 20.5                                 # small overshoot
    assert np.all((log["thr"] == 0) | (log["brk"] == 0))           # one pedal at a time


@settings(max_examples=15, deadline=None, derandomize=True)
@given(y0=st.floats(-2.0, 2.0), psi0=st.floats(-0.15, 0.15), v0=st.floats(5.0, 30.0))
def test_converges_to_a_straight_path_within_human_limits(y0, psi0, v0):
    p = DriverParams()
    path = Path([0.0, 3000.0], [0.0, 0.0])
    drv = PathFollowingDriver(path, SpeedProfile.constant(v0), p, v0)
    log = bicycle_run(drv, path, v0, 8.0, y0=y0, psi0=psi0)
    assert abs(log["e"][-1]) < 0.05
    rate = np.abs(np.diff(log["sw"])) / 0.01
    assert np.all(rate <= p.steering_wheel_rate_max_radps + 1e-9)
    assert np.all(np.abs(log["sw"]) <= p.steering_wheel_max_rad)
    assert np.all(np.abs(np.diff(log["thr"])) <= p.throttle_rate_max_per_s * 0.01 + 1e-12)
    assert np.all((log["thr"] == 0) | (log["brk"] == 0))


def test_country_road_stop_and_start_and_lasts_the_scenario():
    sc = load_scenario("country_road")
    assert sc.duration_s >= 180.0
    drv = sc.make_driver().driver
    log = bicycle_run(drv, sc.path, sc.initial_speed_mps, sc.duration_s)
    s_stop, dwell = sc.profile.stops[0]
    stopped = (log["v"] < 0.05) & (log["t"] > 5.0)
    assert np.count_nonzero(stopped) * 0.01 >= dwell - 0.1           # stood still for the dwell
    assert np.all(np.abs(log["s"][stopped] - s_stop) < 5.0)          # at the junction
    assert log["s"][-1] > s_stop + 500.0 and log["v"][-1] > 5.0       # drove off, still driving
    assert log["s"][-1] < sc.path.length_m                           # the road lasts the run
    assert np.max(np.abs(log["e"])) < 0.3
    assert profile_travel_time_s(sc.profile, sc.initial_speed_mps) >= sc.duration_s


def test_driver_params_from_dict_rejects_near_miss():
    assert from_dict(DriverParams, {"steering_ratio": 17}).steering_ratio == 17.0
    with pytest.raises(ConfigError, match="did you mean 'lookahead_time_s'"):
        from_dict(DriverParams, {"lookahead_tme_s": 0.3}, key="driver", file="x.toml")
    with pytest.raises(ConfigError, match="hold_brake"):
        from_dict(DriverParams, {"hold_brake": 2.0})


def test_deterministic():
    sc = load_scenario("slalom")
    a = bicycle_run(sc.make_driver().driver, sc.path, sc.initial_speed_mps, 5.0)
    b = bicycle_run(sc.make_driver().driver, sc.path, sc.initial_speed_mps, 5.0)
    assert np.array_equal(a["sw"], b["sw"]) and np.array_equal(a["thr"], b["thr"])


# Path look-ups against the geometry itself: a point put at arc length s and lateral offset d
# (along the path's right-hand normal, y right) projects back to (s, d); nodes are where the
# arc lengths say; headings are the segments' directions.

_PATHS = [Path(np.linspace(0.0, 200.0, 801), 3.0 * np.sin(np.linspace(0.0, 200.0, 801) / 15.0)),
          Path([0.0, 10.0], [0.0, 1.0]),                                    # one segment
          Path([0.0, 1.0, 3.0, 3.5, 8.0], [0.0, 0.5, 0.2, -1.0, 2.0])]


@settings(max_examples=examples(60, 300), deadline=None, derandomize=True)
@given(st.sampled_from(range(len(_PATHS))), st.floats(0.02, 0.98), st.floats(0.02, 0.98), st.floats(-1.0, 1.0),
       st.sampled_from([None, 30.0, 2.0]))
def test_a_point_off_the_path_projects_back_to_its_arc_length_and_offset(which, seg_frac, u, d_frac, window):
    path = _PATHS[which]
    x, y, s = np.asarray(path.x_m), np.asarray(path.y_m), np.asarray(path.s_m)
    i = int(seg_frac * (s.size - 1))                                  # a segment, a point inside it
    dx, dy = x[i + 1] - x[i], y[i + 1] - y[i]
    length = math.hypot(dx, dy)
    s_m = float(s[i] + u * length)
    # room to the neighbouring segments' lines: a quarter of the shorter of this and its neighbours
    near = [math.hypot(x[j + 1] - x[j], y[j + 1] - y[j]) for j in range(max(i - 1, 0), min(i + 2, s.size - 1))]
    d = d_frac * 0.25 * min(near) * min(u, 1.0 - u)
    px, py = x[i] + u * dx, y[i] + u * dy
    assert path.point(s_m) == pytest.approx((px, py), abs=1e-12)
    assert path.heading(s_m) == pytest.approx(math.atan2(dy, dx), abs=1e-15)
    nx, ny = -dy / length, dx / length                                # to the right of the heading (y right)
    hint = None if window is None else s_m + 0.3 * d
    got = path.project(px + d * nx, py + d * ny) if window is None else path.project(px + d * nx, py + d * ny, hint, window)
    assert got == pytest.approx((s_m, d), abs=1e-9)


def test_path_nodes_are_at_their_arc_lengths_and_the_ends_extend_straight():
    for path in _PATHS:
        x, y, s = np.asarray(path.x_m), np.asarray(path.y_m), np.asarray(path.s_m)
        assert s[0] == 0.0 and np.allclose(np.diff(s), np.hypot(np.diff(x), np.diff(y)), rtol=1e-15)
        for k in range(s.size):
            assert path.point(float(s[k])) == pytest.approx((x[k], y[k]), abs=1e-12)
        # beyond the end: on the last segment's line, its distance past the end
        h = math.atan2(y[-1] - y[-2], x[-1] - x[-2])
        assert path.point(float(s[-1]) + 2.0) == pytest.approx((x[-1] + 2.0 * math.cos(h), y[-1] + 2.0 * math.sin(h)),
                                                               abs=1e-12)
        assert path.project(x[-1] + 2.0 * math.cos(h), y[-1] + 2.0 * math.sin(h)) == pytest.approx((s[-1] + 2.0, 0.0),
                                                                                                    abs=1e-9)
