"""A path-following driver model: pure-pursuit steering with yaw-rate damping, PI speed control.

The driver turns the vehicle's outputs (position, yaw, speed, yaw rate) into the vehicle FMU's
inputs (steering-wheel angle, throttle, brake), as a competent human test driver would::

    lateral:       target point P on the path, look-ahead  l = max(l_min, T_la * v)  ahead of the
                   projection of the rear axle; pure-pursuit curvature  k = 2 sin(alpha) / l
                   (alpha = bearing of P in body axes, > 0 to the right);
                   |v^2 k| <= a_y,max (the driver's lateral-acceleration comfort limit);
                   road-wheel angle  delta = atan(L k) + K_us a_y,ref + K_r (v k - r)
                   steering wheel    delta_sw = i_s * delta
    longitudinal:  a_dem = a_ref + a_res(v) + K_p e + K_i integral(e),   e = v_ref - v
                   a_dem > 0 -> throttle = a_dem / a_throttle, a_dem < 0 -> brake = -a_dem / a_brake
    human limits:  |delta_sw| <= delta_sw,max, |d delta_sw/dt| <= rate_max (default 700 deg/s),
                   pedal rates limited; the foot is on one pedal at a time (throttle must be
                   released to 0 before the brake is applied and vice versa), so throttle and brake
                   never overlap.

Axes as everywhere in hil (``docs/conventions.md``): x forward/north, y right/east, yaw psi > 0
turns right, heading vector (cos psi, sin psi) in (x, y). Positive steering turns right.

The speed reference comes from a :class:`SpeedProfile` over arc length plus an optional list of
stops (arrive, stand still for ``dwell_s``, drive off with a time-ramped reference). Everything is
deterministic: the state advances only from the ``t_s`` values it is given.
"""

from __future__ import annotations

import bisect
import math
from dataclasses import dataclass
from typing import Mapping, Sequence

import numpy as np
from numba import njit

from hil.config import check_range
from hil.errors import ConfigError


@dataclass(frozen=True)
class DriverParams:
    """Parameters of :class:`PathFollowingDriver` (TOML table ``[driver]`` of a scenario).

    Human-limit defaults: a skilled test driver reaches 500-1000 deg/s steering-wheel rate in an
    emergency lane change; 700 deg/s is used. Steering lock 540 deg (1.5 turns, typical for
    i_s = 16 and 34 deg road-wheel lock). Throttle 0->1 in 0.4 s, brake 0->1 in 0.2 s.
    """

    #: Steering ratio i_s = steering-wheel angle / road-wheel angle (vehicle FMU: about 16).
    steering_ratio: float = 16.0
    #: Wheelbase L used by the pure-pursuit law, m (vehicle FMU: lf + lr = 2.85 m).
    wheelbase_m: float = 2.85
    #: Distance from the reported position point (CoG) back to the rear axle, m (lr).
    rear_axle_offset_m: float = 1.50
    #: Minimum look-ahead distance, m.
    lookahead_min_m: float = 6.0
    #: Look-ahead time T_la: look-ahead distance = T_la * speed, s.
    lookahead_time_s: float = 0.30
    #: Yaw-rate damping gain K_r: road-wheel angle per yaw-rate error, rad/(rad/s) = s.
    yaw_rate_gain_s: float = 0.06
    #: Largest lateral acceleration v^2 k the driver commands (clamps the pure-pursuit curvature), m/s^2.
    lateral_accel_max_mps2: float = 8.0
    #: Understeer feed-forward K_us: extra road-wheel angle per lateral acceleration, rad/(m/s^2).
    understeer_gain_radpmps2: float = 0.006
    #: Steering-wheel angle limit (lock), rad (540 deg).
    steering_wheel_max_rad: float = 9.42
    #: Steering-wheel rate limit, rad/s (700 deg/s).
    steering_wheel_rate_max_radps: float = 12.2
    #: Speed controller proportional gain, (m/s^2)/(m/s).
    speed_kp_per_s: float = 1.0
    #: Speed controller integral gain, (m/s^2)/m.
    speed_ki_per_s2: float = 0.2
    #: Integrator clamp, m/s^2.
    speed_integral_max_mps2: float = 3.0
    #: Acceleration the driver expects at full throttle, m/s^2 (pedal map of the driver's model).
    throttle_accel_mps2: float = 4.0
    #: Deceleration the driver expects at full brake, m/s^2.
    brake_decel_mps2: float = 9.0
    #: Driving-resistance model a_res = c0 + c2 v^2: constant part (rolling), m/s^2.
    resistance_c0_mps2: float = 0.12
    #: Driving-resistance model: quadratic part (aerodynamic), 1/m.
    resistance_c2_per_m: float = 0.0006
    #: Throttle pedal rate limit, 1/s.
    throttle_rate_max_per_s: float = 2.5
    #: Brake pedal rate limit, 1/s.
    brake_rate_max_per_s: float = 5.0
    #: Brake held while standing still with a zero speed reference, 0..1.
    hold_brake: float = 0.3
    #: Below this speed with a zero reference the vehicle counts as stopped, m/s.
    stopped_speed_mps: float = 0.1
    #: Acceleration of the time-ramped speed reference when driving off, m/s^2.
    launch_accel_mps2: float = 1.5
    #: Deceleration of the speed reference approaching a stop, m/s^2.
    stop_decel_mps2: float = 2.5
    #: Period the driver assumes on its first call (no previous time yet), s.
    dt_s: float = 0.01

    def __post_init__(self) -> None:
        # upper bounds: what a car and a driver can mean (each several times the default), so that a
        # unit slip is an error and not a drive that means nothing
        check_range("steering_ratio", self.steering_ratio, 5.0, 50.0)    # road cars: 12 to 20
        for name, hi in (("wheelbase_m", 10.0), ("lookahead_min_m", 200.0),
                         ("steering_wheel_max_rad", 12.0), ("steering_wheel_rate_max_radps", 50.0),
                         ("throttle_accel_mps2", 20.0), ("brake_decel_mps2", 20.0),
                         ("throttle_rate_max_per_s", 100.0), ("brake_rate_max_per_s", 100.0),
                         ("launch_accel_mps2", 20.0), ("lateral_accel_max_mps2", 20.0), ("stop_decel_mps2", 20.0),
                         ("dt_s", 0.1)):
            check_range(name, getattr(self, name), 0.0, hi, lo_open=True)
        for name, hi in (("rear_axle_offset_m", self.wheelbase_m), ("lookahead_time_s", 5.0),
                         ("yaw_rate_gain_s", 2.0), ("speed_kp_per_s", 50.0), ("speed_ki_per_s2", 50.0),
                         ("speed_integral_max_mps2", 20.0), ("stopped_speed_mps", 5.0),
                         ("resistance_c0_mps2", 2.0), ("resistance_c2_per_m", 0.01)):
            check_range(name, getattr(self, name), 0.0, hi)
        check_range("understeer_gain_radpmps2", self.understeer_gain_radpmps2, -0.1, 0.1)
        check_range("hold_brake", self.hold_brake, 0.0, 1.0)


class Path:
    """A planar path through (x, y) points, parametrised by arc length and linearly interpolated.

    Parameters
    ----------
    x_m, y_m : array_like, shape (n,)
        Points in inertial axes (x north, y east), n >= 2, consecutive points distinct.

    Beyond either end the path continues as a straight line along the end segment.
    """

    def __init__(self, x_m: Sequence[float], y_m: Sequence[float]):
        x = np.asarray(x_m, dtype=float)
        y = np.asarray(y_m, dtype=float)
        if x.ndim != 1 or x.shape != y.shape or x.size < 2:
            raise ConfigError(f"path: expected two equal-length 1-D arrays of >= 2 points, found shapes "
                              f"{x.shape} and {y.shape}")
        if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
            raise ConfigError("path: points must be finite")
        ds = np.hypot(np.diff(x), np.diff(y))
        if np.any(ds <= 1e-9):
            i = int(np.argmax(ds <= 1e-9))
            raise ConfigError(f"path: points {i} and {i + 1} coincide")
        self.x_m = x
        self.y_m = y
        #: Cumulative arc length at each point, m, shape (n,).
        self.s_m = np.concatenate([[0.0], np.cumsum(ds)])
        #: Heading of each segment, rad, shape (n-1,).
        self.segment_heading_rad = np.arctan2(np.diff(y), np.diff(x))
        # Plain-float copies for the per-step scalar look-ups (bisect instead of searchsorted and
        # np.clip on scalars, ~20 µs less per call); the same values, so the same results.
        self._s = self.s_m.tolist()
        self._x = x.tolist()
        self._y = y.tolist()
        self._h = self.segment_heading_rad.tolist()
        # Segment vectors and squared lengths once (the same element-wise differences project()
        # took per window).
        self._dx = x[1:] - x[:-1]
        self._dy = y[1:] - y[:-1]
        self._seg2 = self._dx * self._dx + self._dy * self._dy
        self.project(float(x[0]), float(y[0]))      # the compiled search loaded now, not in a run

    def _segment(self, s_m: float) -> int:
        """``clip(searchsorted(s_m, s, side="right") - 1, 0, n - 2)``: the segment containing ``s``."""
        i = bisect.bisect_right(self._s, s_m) - 1
        last = len(self._s) - 2
        return 0 if i < 0 else (last if i > last else i)

    @property
    def length_m(self) -> float:
        return float(self.s_m[-1])

    def point(self, s_m: float) -> tuple[float, float]:
        """(x, y) at arc length ``s_m`` (straight extrapolation beyond the ends), m."""
        s, x, y = self._s, self._x, self._y
        i = self._segment(s_m)
        u = (s_m - s[i]) / (s[i + 1] - s[i])
        return (float(x[i] + u * (x[i + 1] - x[i])), float(y[i] + u * (y[i + 1] - y[i])))

    def heading(self, s_m: float) -> float:
        """Heading of the segment containing ``s_m``, rad."""
        return float(self._h[self._segment(s_m)])

    def project(self, x_m: float, y_m: float, s_hint_m: float | None = None,
                window_m: float = 30.0) -> tuple[float, float]:
        """Nearest point of the path to (x, y): returns (s_m, signed lateral offset_m).

        The offset is > 0 when the point lies to the right of the path (y-right convention).
        With ``s_hint_m`` only segments within ``window_m`` of it are searched (so a path that
        passes near itself is followed in order); without it, all segments.
        """
        s = self.s_m
        if s_hint_m is None:
            lo, hi = 0, s.size - 1
        else:          # bisect_left == searchsorted(side="left") on the same sorted values
            lo = max(bisect.bisect_left(self._s, s_hint_m - window_m) - 1, 0)
            hi = min(bisect.bisect_left(self._s, s_hint_m + window_m) + 1, s.size - 1)
            # A hint beyond either end still searches the end segment (never an empty window).
            lo = min(lo, s.size - 2)
            hi = max(hi, lo + 1)
        return _nearest_on_segments(self.x_m, self.y_m, self._dx, self._dy, self._seg2, self.s_m, lo, hi,
                                    float(x_m), float(y_m))


@njit(cache=True, nogil=True)
def _nearest_on_segments(x: np.ndarray, y: np.ndarray, dx: np.ndarray, dy: np.ndarray, seg2: np.ndarray,
                         s: np.ndarray, lo: int, hi: int, x_m: float, y_m: float) -> tuple[float, float]:
    """:meth:`Path.project` on the segments ``lo .. hi - 1`` (compiled: the driver projects twice
    per step, ~0.1 ms of numpy calls on a window of a densely sampled road).

    Each segment's nearest point has the parameter ``u = ((p - a) . d) / |d|^2`` clipped to [0, 1],
    except towards the outside on the path's first segment (``u <= 1`` only) and its last one
    (``u >= 0`` only), or not at all on a one-segment path; the nearest of these (the first on a
    tie) gives ``(s, signed lateral offset)``, > 0 to the right of the path."""
    n_pts = s.shape[0]
    first, last = lo == 0, hi == n_pts - 1
    k, best_d2, best_u, best_px, best_py = lo, np.inf, 0.0, 0.0, 0.0
    for j in range(lo, hi):
        u_raw = ((x_m - x[j]) * dx[j] + (y_m - y[j]) * dy[j]) / seg2[j]
        u = min(max(u_raw, 0.0), 1.0)
        if first and last and hi - lo == 1:
            u = u_raw
        else:
            if first and j == lo:
                u = min(u_raw, 1.0)
            if last and j == hi - 1:
                u = max(u_raw, 0.0)
        px = x[j] + u * dx[j]
        py = y[j] + u * dy[j]
        ex, ey = x_m - px, y_m - py
        d2 = ex * ex + ey * ey
        if d2 < best_d2:
            k, best_d2, best_u, best_px, best_py = j, d2, u, px, py
    s_k = s[k] + best_u * math.sqrt(seg2[k])
    cross = dx[k] * (y_m - best_py) - dy[k] * (x_m - best_px)
    return s_k, (math.copysign(math.sqrt(best_d2), cross) if cross != 0.0 else 0.0)


@dataclass(frozen=True)
class SpeedProfile:
    """Target speed over arc length, linearly interpolated (held beyond the ends).

    ``stops`` are (s_m, dwell_s) pairs: the driver brakes to stand still at s_m, waits dwell_s,
    then drives off with a time ramp; see :class:`PathFollowingDriver`.
    """

    s_m: tuple[float, ...]
    v_mps: tuple[float, ...]
    stops: tuple[tuple[float, float], ...] = ()

    def __post_init__(self) -> None:
        if len(self.s_m) != len(self.v_mps) or len(self.s_m) < 1:
            raise ValueError(f"speed profile: s_m and v_mps must have the same length >= 1, found "
                             f"{len(self.s_m)} and {len(self.v_mps)}")
        if any(b < a for a, b in zip(self.s_m, self.s_m[1:])):
            raise ValueError("speed profile: s_m must be non-decreasing")
        if any(not math.isfinite(v) or v < 0 for v in self.v_mps):
            raise ValueError("speed profile: v_mps must be finite and >= 0")
        object.__setattr__(self, "_s", np.asarray(self.s_m, dtype=float))
        object.__setattr__(self, "_v", np.asarray(self.v_mps, dtype=float))

    @staticmethod
    def constant(v_mps: float) -> "SpeedProfile":
        return SpeedProfile((0.0,), (float(v_mps),))

    def at(self, s_m: float) -> float:
        return float(np.interp(s_m, self._s, self._v))


def speed_limited_profile(s_m: np.ndarray, curvature_1pm: np.ndarray, *, v_max_mps: float,
                          a_lat_max_mps2: float, a_acc_max_mps2: float, a_dec_max_mps2: float,
                          v_start_mps: float | None = None, v_end_mps: float | None = None) -> np.ndarray:
    """Fastest speed over arc length within lateral and longitudinal acceleration limits.

    v(s) <= min(v_max, sqrt(a_lat,max / |kappa(s)|)), then a backward pass (deceleration,
    v_i^2 <= v_{i+1}^2 + 2 a_dec ds) and a forward pass (acceleration, v_{i+1}^2 <= v_i^2 +
    2 a_acc ds). Shapes: ``s_m`` and ``curvature_1pm`` (n,), returns (n,) in m/s.
    """
    s = np.asarray(s_m, dtype=float)
    k = np.abs(np.asarray(curvature_1pm, dtype=float))
    v = np.minimum(v_max_mps, np.sqrt(a_lat_max_mps2 / np.maximum(k, 1e-12)))
    if v_start_mps is not None:
        v[0] = min(v[0], v_start_mps)
    if v_end_mps is not None:
        v[-1] = min(v[-1], v_end_mps)
    ds = np.diff(s)
    for i in range(s.size - 2, -1, -1):
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2.0 * a_dec_max_mps2 * ds[i]))
    for i in range(s.size - 1):
        v[i + 1] = min(v[i + 1], math.sqrt(v[i] ** 2 + 2.0 * a_acc_max_mps2 * ds[i]))
    return v


def _rate_limit(target: float, current: float, rate: float, dt: float) -> float:
    step = rate * dt
    return current + min(max(target - current, -step), step)


class SpeedPlan:
    """The driver's speed reference along the path (:meth:`reference`), with the state it keeps.

    The profile's speed, capped on approach to the next stop so the vehicle brakes to stand
    still at its line at ``stop_decel_mps2`` (``v = sqrt(2 a gap)``); standing there for the
    stop's dwell; then driving off on a time ramp at ``launch_accel_mps2`` (as from the initial
    speed at the start). Its state is which stop is next, since when the vehicle stands and the
    ramp's start: a copy (:func:`copy.copy`) advanced on predicted speeds predicts the reference
    ahead (:func:`hil.scenario.road_preview.road_preview`) without touching the driver's own.
    """

    def __init__(self, profile: SpeedProfile, params: DriverParams, initial_speed_mps: float = 0.0):
        self.profile, self.params = profile, params
        self.stop_index = 0
        self.stopped_since: float | None = None
        self.launch_t, self.launch_v = 0.0, float(initial_speed_mps)

    def reference(self, t: float, s: float, v: float) -> tuple[float, float]:
        """(v_ref m/s, a_ref m/s^2) at time ``t`` and arc length ``s`` for the speed ``v``."""
        p = self.params
        v_prof = self.profile.at(s)
        # feed-forward acceleration along the profile: a = v dv/ds
        ds = max(v, 1.0) * 0.1
        a_ref = v_prof * (self.profile.at(s + ds) - v_prof) / ds
        v_ramp = self.launch_v + p.launch_accel_mps2 * (t - self.launch_t)
        if v_ramp < v_prof:
            v_prof, a_ref = v_ramp, p.launch_accel_mps2
        stops = self.profile.stops
        if self.stop_index < len(stops):
            s_stop, dwell = stops[self.stop_index]
            if self.stopped_since is not None:
                if t - self.stopped_since >= dwell:
                    self.stop_index += 1
                    self.stopped_since = None
                    self.launch_t, self.launch_v = t, 0.0
                    return 0.0, p.launch_accel_mps2
                return 0.0, 0.0
            a_dec = p.stop_decel_mps2
            gap = s_stop - s
            v_stop = math.sqrt(2.0 * a_dec * max(gap, 0.0))
            if v_stop < v_prof:
                v_prof, a_ref = v_stop, -a_dec
            if v < p.stopped_speed_mps and gap < 5.0:
                self.stopped_since = t
                return 0.0, 0.0
        return v_prof, a_ref


class PathFollowingDriver:
    """Closed-loop driver: follows ``path`` at the speeds of ``profile``.

    Parameters
    ----------
    path : Path
    profile : SpeedProfile
    params : DriverParams
    initial_speed_mps : float
        Speed at t = 0; the reference ramps up from it (``launch_accel_mps2``) when it is lower
        than the profile.

    Call :meth:`step` once per driver period with the time and the vehicle outputs. After each
    call, ``lateral_error_m`` (signed, > 0 right of the path), ``s_m`` (arc length of the
    position point) and ``speed_ref_mps`` describe what the driver saw.
    """

    def __init__(self, path: Path, profile: SpeedProfile, params: DriverParams | None = None,
                 initial_speed_mps: float = 0.0):
        self.path = path
        self.profile = profile
        self.params = params or DriverParams()
        self.initial_speed_mps = float(initial_speed_mps)
        self.reset()

    def reset(self) -> None:
        self._t_prev: float | None = None
        self._sw = 0.0
        self._throttle = 0.0
        self._brake = 0.0
        self._integral = 0.0
        #: The speed reference and its state (stops, launch ramp): :class:`SpeedPlan`.
        self.speed_plan = SpeedPlan(self.profile, self.params, self.initial_speed_mps)
        self._s_rear: float | None = None
        self.s_m = 0.0
        self.lateral_error_m = 0.0
        self.speed_ref_mps = 0.0

    @property
    def speed_integral_mps2(self) -> float:
        """The speed controller's integral term now, m/s^2 (what its demand carries beyond the
        reference's feed-forward and the proportional part)."""
        return self._integral

    # -- one step ----------------------------------------------------------------------------
    def step(self, t_s: float, state: Mapping[str, float]) -> tuple[float, float, float]:
        """One driver update.

        Parameters
        ----------
        t_s : float
            Simulation time, s (non-decreasing between calls).
        state : mapping
            Vehicle outputs: ``pos_x_m``, ``pos_y_m``, ``yaw_rad``, ``speed_mps`` (or
            ``vel_x_mps``), ``yaw_rate_radps``; ``accel_y_mps2`` is not needed.

        Returns
        -------
        (steering_wheel_angle_rad, throttle, brake)
        """
        p = self.params
        dt = p.dt_s if self._t_prev is None else t_s - self._t_prev
        if dt < 0:
            raise ValueError(f"driver: time went backwards ({self._t_prev} -> {t_s} s)")
        self._t_prev = t_s
        try:
            x = float(state["pos_x_m"])
            y = float(state["pos_y_m"])
            psi = float(state["yaw_rad"])
            v = float(state["speed_mps"] if "speed_mps" in state else state["vel_x_mps"])
            r = float(state.get("yaw_rate_radps", 0.0))
        except KeyError as exc:
            raise ConfigError(f"driver: vehicle output {exc.args[0]!r} missing") from None
        if not all(math.isfinite(q) for q in (x, y, psi, v, r)):
            raise ValueError(f"driver: non-finite vehicle state at t = {t_s} s")

        # lateral: pure pursuit from the rear axle, look-ahead proportional to speed
        c, s_ = math.cos(psi), math.sin(psi)
        xr, yr = x - p.rear_axle_offset_m * c, y - p.rear_axle_offset_m * s_
        self._s_rear, _ = self.path.project(xr, yr, self._s_rear)
        self.s_m, self.lateral_error_m = self.path.project(x, y, self._s_rear + p.rear_axle_offset_m)
        ld = max(p.lookahead_min_m, p.lookahead_time_s * v)
        tx, ty = self.path.point(self._s_rear + ld)
        dx, dy = tx - xr, ty - yr
        alpha = math.atan2(-s_ * dx + c * dy, c * dx + s_ * dy)
        kappa = 2.0 * math.sin(alpha) / math.hypot(dx, dy)
        k_max = p.lateral_accel_max_mps2 / max(v * v, 1e-6)
        kappa = min(max(kappa, -k_max), k_max)
        delta = (math.atan(p.wheelbase_m * kappa) + p.understeer_gain_radpmps2 * v * v * kappa
                 + p.yaw_rate_gain_s * (v * kappa - r))
        sw_target = min(max(p.steering_ratio * delta, -p.steering_wheel_max_rad), p.steering_wheel_max_rad)
        self._sw = _rate_limit(sw_target, self._sw, p.steering_wheel_rate_max_radps, dt)

        # longitudinal: PI on speed with acceleration and resistance feed-forward
        v_ref, a_ref = self.speed_plan.reference(t_s, self.s_m, v)
        self.speed_ref_mps = v_ref
        err = v_ref - v
        if v_ref <= 0.0 and v < max(p.stopped_speed_mps, 0.5):
            self._integral = 0.0
            throttle_t, brake_t = 0.0, p.hold_brake
        else:
            a_dem = a_ref + p.resistance_c0_mps2 + p.resistance_c2_per_m * v * v + p.speed_kp_per_s * err
            a_try = a_dem + self._integral + p.speed_ki_per_s2 * err * dt
            saturated = (a_try > p.throttle_accel_mps2 and err > 0) or (a_try < -p.brake_decel_mps2 and err < 0)
            if not saturated:  # conditional integration (anti-windup)
                self._integral = min(max(self._integral + p.speed_ki_per_s2 * err * dt,
                                         -p.speed_integral_max_mps2), p.speed_integral_max_mps2)
            a_dem += self._integral
            throttle_t = min(max(a_dem / p.throttle_accel_mps2, 0.0), 1.0)
            brake_t = min(max(-a_dem / p.brake_decel_mps2, 0.0), 1.0)
        # one foot: release one pedal fully before pressing the other
        if brake_t > 0.0 and self._throttle > 0.0:
            self._throttle = _rate_limit(0.0, self._throttle, p.throttle_rate_max_per_s, dt)
        elif throttle_t > 0.0 and self._brake > 0.0:
            self._brake = _rate_limit(0.0, self._brake, p.brake_rate_max_per_s, dt)
        else:
            self._throttle = _rate_limit(throttle_t, self._throttle, p.throttle_rate_max_per_s, dt)
            self._brake = _rate_limit(brake_t, self._brake, p.brake_rate_max_per_s, dt)
        return self._sw, self._throttle, self._brake
