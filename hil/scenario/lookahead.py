"""Road look-ahead of a path-following scenario: the head motion the road ahead implies.

What a driver (or a lab's cueing computer) knows in advance on a path scenario is the road: its
curvature and the planned speed profile. :func:`road_preview` turns them into a predicted
vehicle motion over the next seconds, a point mass on the path at the planned speed, without the
vehicle model (its future is not known to anyone but the simulation):

* arc length and speed advance as ``s' = v``, ``v' = a_x`` with ``a_x = (v_plan(s + v tau) - v) /
  tau`` clipped to the driver's acceleration and braking limits (``tau`` = ``SPEED_TAU_S``: the
  driver's speed loop reaches the profile in about that time);
* the yaw rate is ``r = v kappa(s)`` and the lateral specific force ``f_y = v^2 kappa(s)``
  (right turns positive, axes x forward, y right, z down), with ``kappa`` the path curvature
  ``d heading / d s`` smoothed over the pure-pursuit look-ahead of the driver (its preview point
  cuts the corners by about that length);
* ``f = (a_x, f_y, -g)``, roll and pitch rates zero (body roll and pitch are not modelled).
"""

from __future__ import annotations

import numpy as np

from hil.motion import VehicleMotion
from hil.scenario.driver import DriverParams, Path, SpeedProfile

#: Time the driver's speed loop takes to reach the planned speed, s.
SPEED_TAU_S = 1.0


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
                 curvature: tuple[np.ndarray, np.ndarray] | None = None) -> list[VehicleMotion]:
    """Predicted head motion at ``t + (k + 1) dt_s``, k = 0..n-1 (see the module docstring).

    Parameters
    ----------
    path, profile : the scenario's path and planned speed over arc length.
    s_m : the vehicle's current arc length on the path, m (e.g. the driver's projection).
    speed_mps : its current forward speed, m/s.
    n, dt_s : number of samples and their spacing, s.
    driver : the driver's parameters (acceleration limits, look-ahead); defaults if None.
    curvature : precomputed :func:`path_curvature` (else computed here).
    """
    p = driver or DriverParams()
    if curvature is None:
        curvature = path_curvature(path, max(p.lookahead_min_m, p.lookahead_time_s * speed_mps))
    s_k, kappa = curvature
    s, v = float(s_m), max(float(speed_mps), 0.0)
    out = []
    for _ in range(n):
        target = profile.at(s + v * SPEED_TAU_S)
        ax = min(max((target - v) / SPEED_TAU_S, -p.brake_decel_mps2), p.throttle_accel_mps2)
        v_new = max(v + ax * dt_s, 0.0)
        ax = (v_new - v) / dt_s
        s += 0.5 * (v + v_new) * dt_s
        v = v_new
        k = float(np.interp(s, s_k, kappa))
        out.append(VehicleMotion(np.array([ax, v * v * k, -g_mps2]), np.array([0.0, 0.0, v * k]),
                                 velocity_mps=np.array([v, 0.0])))
    return out
