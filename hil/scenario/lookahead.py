"""Road look-ahead of a path-following scenario: the head motion the road ahead implies.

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

import numpy as np

import copy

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
                 *, driver: DriverParams | None = None, g_mps2: float = 9.81,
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
