"""Path-following driver: tracking on the ISO 3888-1 line, speed steps, human limits, stop/start.

The test vehicle is a kinematic bicycle written here (L = 2.85 m, lr = 1.5 m, i_s = 16) with a
pedal map and resistance deliberately different from the driver's internal model.
"""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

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


# The numpy-only Path look-ups as they were before the plain-float fast paths: the reference.
def _ref_point(path, s_m):
    s = path.s_m
    i = int(np.clip(np.searchsorted(s, s_m, side="right") - 1, 0, s.size - 2))
    u = (s_m - s[i]) / (s[i + 1] - s[i])
    return (float(path.x_m[i] + u * (path.x_m[i + 1] - path.x_m[i])),
            float(path.y_m[i] + u * (path.y_m[i + 1] - path.y_m[i])))


def _ref_heading(path, s_m):
    i = int(np.clip(np.searchsorted(path.s_m, s_m, side="right") - 1, 0, path.s_m.size - 2))
    return float(path.segment_heading_rad[i])


def _ref_project(path, x_m, y_m, s_hint_m=None, window_m=30.0):
    s = path.s_m
    if s_hint_m is None:
        lo, hi = 0, s.size - 1
    else:
        lo = max(int(np.searchsorted(s, s_hint_m - window_m)) - 1, 0)
        hi = min(int(np.searchsorted(s, s_hint_m + window_m)) + 1, s.size - 1)
        lo = min(lo, s.size - 2)
        hi = max(hi, lo + 1)
    x0, y0 = path.x_m[lo:hi], path.y_m[lo:hi]
    dx, dy = path.x_m[lo + 1:hi + 1] - x0, path.y_m[lo + 1:hi + 1] - y0
    seg2 = dx * dx + dy * dy
    u = ((x_m - x0) * dx + (y_m - y0) * dy) / seg2
    u_lo = np.zeros_like(u)
    u_hi = np.ones_like(u)
    if lo == 0:
        u_lo[0] = -np.inf
    if hi == s.size - 1:
        u_hi[-1] = np.inf
    u = np.clip(u, u_lo, u_hi)
    px, py = x0 + u * dx, y0 + u * dy
    d2 = (x_m - px) ** 2 + (y_m - py) ** 2
    k = int(np.argmin(d2))
    s_k = float(s[lo + k] + u[k] * math.sqrt(seg2[k]))
    cross = dx[k] * (y_m - py[k]) - dy[k] * (x_m - px[k])
    return s_k, math.copysign(math.sqrt(d2[k]), cross) if cross != 0.0 else 0.0


_PATHS = [Path(np.linspace(0.0, 200.0, 801), 3.0 * np.sin(np.linspace(0.0, 200.0, 801) / 15.0)),
          Path([0.0, 10.0], [0.0, 1.0]),                                    # one segment
          Path([0.0, 1.0, 3.0, 3.5, 8.0], [0.0, 0.5, 0.2, -1.0, 2.0])]


@settings(max_examples=300, deadline=None, derandomize=True)
@given(st.sampled_from(range(len(_PATHS))), st.floats(-50.0, 260.0), st.floats(-40.0, 40.0),
       st.one_of(st.none(), st.floats(-60.0, 280.0)), st.sampled_from([30.0, 2.0, 0.1]))
def test_path_lookups_equal_the_numpy_reference_exactly(which, x, y, hint, window):
    path = _PATHS[which]
    assert path.project(x, y, hint, window) == _ref_project(path, x, y, hint, window)
    for s_m in (x, y, 0.0, float(path.s_m[-1]), float(path.s_m[1])):
        assert path.point(s_m) == _ref_point(path, s_m)
        assert path.heading(s_m) == _ref_heading(path, s_m)
