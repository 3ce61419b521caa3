"""road preview of a path-following scenario: the head motion the road ahead implies.

What a driver (or a lab's cueing computer) knows in advance on a path scenario is the road: its
curvature and the planned speed profile. :func:`road_preview` turns them into a predicted
vehicle motion over the next seconds, a point mass on the path at the planned speed, without the
vehicle model (its future is not known to anyone but the simulation):

* arc length and speed advance as ``s' = v``, ``v' = a_x`` with the driver's own speed law on the
  point mass: the reference of its :class:`~hil.scenario.driver.SpeedPlan` (the profile, braking
  to each stop line, the dwell there, the drive-off ramp), ``a_x = a_ref + K_p (v_ref - v) + I``
  (``I`` the driver's integral term now, held) clipped to its throttle and brake accelerations,
  with the plan's state copied from the driver (which stop is next, how long it has stood): a
  junction stop ahead is a braking the prediction knows;
* the yaw rate is ``r = v kappa(s)`` and the lateral specific force ``f_y = v^2 kappa(s)``
  (right turns positive, axes x forward, y right, z down), with ``kappa`` the path curvature
  ``d heading / d s`` smoothed over the pure-pursuit look-ahead of the driver (its preview point
  cuts the corners by about that length);
* ``f = (a_x, f_y, -g)``, roll and pitch rates zero (body roll and pitch are not modelled).
"""

from __future__ import annotations

import copy
import math

import numpy as np

from hil.constants import G_MPS2
from hil.motion import MOTION_WORDS, WORDS_F, WORDS_OMEGA, WORDS_VELOCITY, PreviewWords, motion_columns
from hil.scenario.driver import DriverParams, Path, SpeedPlan, SpeedProfile


def path_curvature(path: Path, smooth_m: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Curvature of ``path`` at its segment midpoints: ``(s_m, kappa_1pm)``, 1/m (positive right).

    ``smooth_m`` > 0 averages the curvature over a centred window of that length (heading change
    over the window / window length)."""
    heading = np.unwrap(path.segment_heading_rad)
    s_mid = 0.5 * (path.s_m[1:] + path.s_m[:-1])
    if len(s_mid) < 2:
        return s_mid, np.zeros_like(s_mid)
    if smooth_m > 0.0:
        lo = np.interp(s_mid - 0.5 * smooth_m, s_mid, heading)
        hi = np.interp(s_mid + 0.5 * smooth_m, s_mid, heading)
        return s_mid, (hi - lo) / smooth_m
    return s_mid, np.gradient(heading, s_mid)


def road_preview(path: Path, profile: SpeedProfile, s_m: float, speed_mps: float, n: int, dt_s: float,
                 *, driver: DriverParams | None = None, g_mps2: float = G_MPS2,
                 curvature: tuple[np.ndarray, np.ndarray] | None = None, t_s: float = 0.0,
                 plan: SpeedPlan | None = None, integral_mps2: float = 0.0) -> PreviewWords:
    """Predicted head motion at ``t + (k + 1) dt_s``, k = 0..n-1 (see the module docstring).

    Parameters
    ----------
    path, profile : the scenario's path and planned speed over arc length.
    s_m : the vehicle's current arc length on the path, m (e.g. the driver's projection).
    speed_mps : its current forward speed, m/s.
    n, dt_s : number of samples and their spacing, s.
    driver : the driver's parameters (speed law, acceleration limits, look-ahead); defaults if None.
    curvature : precomputed :func:`path_curvature` (else computed here).
    t_s : the time now, s (the plan's dwell and drive-off ramp run on it).
    plan : the driver's :class:`~hil.scenario.driver.SpeedPlan` now (copied, never changed);
        None: a fresh plan from ``speed_mps`` (first stop of the profile next, no ramp).
    integral_mps2 : the driver's speed-controller integral now, m/s^2 (held over the preview).
    """
    p = driver or DriverParams()
    if curvature is None:
        curvature = path_curvature(path, max(p.lookahead_min_m, p.lookahead_time_s * speed_mps))
    s_k, kappa = curvature
    s, v = float(s_m), max(float(speed_mps), 0.0)
    plan = SpeedPlan(profile, p, v) if plan is None else copy.copy(plan)
    a_max = p.throttle_accel_mps2 - p.resistance_c0_mps2          # full throttle less the resistance
    stand_v = max(p.stopped_speed_mps, 0.5)
    kp, brake, reference = p.speed_kp_per_s, -p.brake_decel_mps2, plan.reference
    axs, vs, ss = [0.0] * n, [0.0] * n, [0.0] * n
    for k in range(n):                    # the speed law is sequential (the plan's stops); the rest is not
        v_ref, a_ref = reference(t_s + k * dt_s, s, v)
        if v_ref <= 0.0 and v < stand_v:
            ax = -v / dt_s                                  # stands (hold brake)
        else:
            ax = min(max(a_ref + kp * (v_ref - v) + integral_mps2, brake), a_max)
        v_new = max(v + ax * dt_s, 0.0)
        axs[k] = (v_new - v) / dt_s
        s += 0.5 * (v + v_new) * dt_s
        v = vs[k] = v_new
        ss[k] = s
    v_arr = np.asarray(vs)
    kap = np.interp(np.asarray(ss), s_k, kappa)
    words = np.zeros((n, MOTION_WORDS))
    words[:, WORDS_F.start] = axs
    words[:, WORDS_F.start + 1] = v_arr * v_arr * kap
    words[:, WORDS_F.start + 2] = -g_mps2
    words[:, WORDS_OMEGA.start + 2] = v_arr * kap
    for name in ("euler_rad", "road_wheel_angle_rad", "slip_ratio", "tyre_force_x_N"):
        words[:, motion_columns(name)] = np.nan             # not predicted (VehicleMotion's defaults)
    words[:, WORDS_VELOCITY.start] = v_arr                  # (v, 0)
    return PreviewWords(words)


#: The words of a :class:`RoadState` (what crosses to a cueing worker instead of the samples).
ROAD_STATE_WORDS = 8


class RoadState(tuple):
    """What the road preview needs from the run at one cueing period, as eight floats.

    ``(t_s, s_m, speed_mps, integral_mps2, stop_index, stopped_since_s, launch_t_s,
    launch_v_mps)``: the time, the vehicle's arc length and forward speed, the driver's speed
    integral and its :class:`~hil.scenario.driver.SpeedPlan`'s state (``stopped_since_s`` NaN: not
    standing). The loop hands this to its cueing (a few stores, ``tuple(words)`` on the other
    side); :meth:`RoadPreview.preview` expands it into the samples where the cueing runs, so a
    cueing worker pays the road preview, not the 1 kHz loop."""

    __slots__ = ()

    def __new__(cls, words):
        words = tuple(float(w) for w in words)
        if len(words) != ROAD_STATE_WORDS:
            raise ValueError(f"RoadState: expected {ROAD_STATE_WORDS} words, found {len(words)}")
        return super().__new__(cls, words)

    @classmethod
    def of(cls, driver, speed_mps: float, t_s: float) -> "RoadState":
        """The state of ``driver`` (a :class:`~hil.scenario.driver.PathFollowingDriver`) now."""
        plan = driver.speed_plan
        since = math.nan if plan.stopped_since is None else plan.stopped_since
        return cls((t_s, driver.s_m, speed_mps, driver.speed_integral_mps2, plan.stop_index, since,
                    plan.launch_t, plan.launch_v))

    def speed_plan(self, profile: SpeedProfile, params: DriverParams) -> SpeedPlan:
        """A :class:`~hil.scenario.driver.SpeedPlan` in this state (a fresh object)."""
        plan = SpeedPlan(profile, params)
        plan.stop_index = int(self[4])
        plan.stopped_since = None if math.isnan(self[5]) else self[5]
        plan.launch_t, plan.launch_v = self[6], self[7]
        return plan


class RoadPreview:
    """A path scenario's road ahead: its path, speed profile and driver (all picklable, so a cueing
    worker gets its own copy at spawn), with the smoothed curvatures it has used (one per
    look-ahead length, rounded to 1 m).

    :meth:`preview` is :func:`road_preview` from a :class:`RoadState`."""

    def __init__(self, path: Path, profile: SpeedProfile, driver: DriverParams | None = None,
                 g_mps2: float = G_MPS2):
        self.path, self.profile, self.driver, self.g_mps2 = path, profile, driver or DriverParams(), g_mps2
        self._curvature: dict[float, tuple[np.ndarray, np.ndarray]] = {}

    def curvature(self, speed_mps: float) -> tuple[np.ndarray, np.ndarray]:
        """The path's curvature smoothed over the driver's look-ahead at ``speed_mps`` (cached)."""
        p = self.driver
        key = round(max(p.lookahead_min_m, p.lookahead_time_s * max(speed_mps, 0.0)), 0)
        got = self._curvature.get(key)
        if got is None:
            got = self._curvature[key] = path_curvature(self.path, key)
        return got

    def preview(self, state: RoadState, n: int, dt_s: float) -> PreviewWords:
        """The predicted head motion at ``t + (k + 1) dt_s``, k = 0..n-1, from ``state``."""
        t_s, s_m, speed = state[0], state[1], state[2]
        return road_preview(self.path, self.profile, s_m, speed, n, dt_s, driver=self.driver,
                            g_mps2=self.g_mps2, curvature=self.curvature(speed), t_s=t_s,
                            plan=state.speed_plan(self.profile, self.driver), integral_mps2=state[3])

    def __getstate__(self):
        return {"path": self.path, "profile": self.profile, "driver": self.driver, "g_mps2": self.g_mps2}

    def __setstate__(self, state):
        self.__init__(state["path"], state["profile"], state["driver"], state["g_mps2"])
