"""The leg (or DOF) limiter: a time-optimal discrete tracker that never leaves its position, speed
and acceleration box.

One axis moves in ticks of ``dt``: position ``p``, velocity ``v`` (the last position difference
over ``dt``). Each tick the limiter picks the new velocity ``v'`` and steps ``p' = p + v'·dt``::

    hard box   v' ∈ [v − a·dt, v + a·dt] ∩ [−v_max, v_max] ∩ [−s(p − lo), s(hi − p)]
    tracking   v' = target_vel + w,  w = sign(e)·s_ramp(|e|)  clipped to ±ramp_vel and ±ramp_acc·dt
               around the previous correction, e the position error in the target's frame

where ``s(d)`` (:func:`safe_speed`) is the largest speed from which braking by ``a·dt`` per tick
still stops within ``d``. The box is never empty once the previous step was taken from it, so no
input sequence pushes the axis past ``[lo, hi]``, ``v_max`` or ``a``; within the limits it follows
the target exactly (deadbeat). The platform node runs it per leg at 1 kHz (the safety core of
:mod:`hil.node`); the classical washout runs it per DOF on its output.

The arithmetic is compiled once with numba (``cache=True``: the machine code is kept next to this
file after the first run). :func:`limit_step` is the one-axis form; :func:`limit_legs_into` applies
the same function to every axis of arrays, :func:`limit_legs` is its list form.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numba import njit

__all__ = ["safe_speed", "limit_step", "limit_legs", "limit_legs_into", "FREE_EPS_M"]

#: Distance kept from the stroke ends in the braking test, m (rounding guard).
FREE_EPS_M = 1e-12


@njit(cache=True, nogil=True)
def safe_speed(dist_m: float, acc_mps2: float, dt_s: float) -> float:
    """Largest speed towards a wall ``dist_m`` away from which the discrete system still stops.

    Parameters
    ----------
    dist_m : float
        Distance to the wall, m (≤ 0 gives 0).
    acc_mps2 : float
        Braking deceleration, m/s² (> 0).
    dt_s : float
        Tick, s (> 0).

    Returns
    -------
    float
        Speed, m/s.

    Notes
    -----
    Moving at ``v`` this tick and braking by ``a·dt`` per tick afterwards travels
    ``T(v) = (k+1)·v·dt − a·dt²·k(k+1)/2`` with ``k = ceil(v/(a·dt)) − 1`` (convex, piecewise
    linear); this returns ``T⁻¹(dist)``. Every ``v`` with ``T(v) <= dist`` keeps ``v − a·dt``
    admissible at the next tick, which is what makes the stroke unreachable-past for any input.
    """
    if dist_m <= 0.0:
        return 0.0
    h = acc_mps2 * dt_s * dt_s
    m = 0.5 * (math.sqrt(1.0 + 8.0 * dist_m / h) - 1.0)
    k = max(math.ceil(m) - 1, 0)
    return (dist_m + 0.5 * h * k * (k + 1)) / ((k + 1) * dt_s)


@njit(cache=True, nogil=True)
def _step(pi: float, vi: float, target: float, tv: float, tvp: float, lo: float, hi: float, vel_max: float,
          acc_max: float, adt: float, free: float, ramp_vel: float, ra: float, dt: float) -> float:
    """One tick of one axis with the per-call constants ``adt = a·dt`` and ``free`` precomputed."""
    eps = FREE_EPS_M
    s_lo = vi - adt
    if s_lo < -vel_max:
        s_lo = -vel_max
    d = pi - lo - eps
    if d < free:
        b = -safe_speed(d, acc_max, dt)
        if b > s_lo:
            s_lo = b
    s_hi = vi + adt
    if s_hi > vel_max:
        s_hi = vel_max
    d = hi - pi - eps
    if d < free:
        b = safe_speed(d, acc_max, dt)
        if b < s_hi:
            s_hi = b
    if not -vel_max <= tv <= vel_max:
        tv = math.copysign(vel_max, tv)
    if not -vel_max <= tvp <= vel_max:
        tvp = math.copysign(vel_max, tvp)
    e = target - tv * dt - pi
    ae = e if e >= 0.0 else -e
    rdt = ra * dt
    w = ae / dt if ae <= rdt * dt else safe_speed(ae, ra, dt)
    if e < 0.0:
        w = -w
    w_prev = vi - tvp
    w_lo = w_prev - rdt if w_prev - rdt > -ramp_vel else -ramp_vel
    w_hi = w_prev + rdt if w_prev + rdt < ramp_vel else ramp_vel
    if w_lo <= w_hi:
        w = w_lo if w < w_lo else (w_hi if w > w_hi else w)
    else:
        w = w_prev - rdt if w_prev > 0.0 else w_prev + rdt
    vn = tv + w
    vn = s_lo if vn < s_lo else (s_hi if vn > s_hi else vn)
    pn = pi + vn * dt
    return lo if pn < lo else (hi if pn > hi else pn)


@njit(cache=True, nogil=True)
def _free_m(vel_max: float, acc_max: float, dt: float) -> float:
    """Distance beyond which ``safe_speed(d) >= vel_max`` (the wall test can be skipped), m."""
    return vel_max * (vel_max + acc_max * dt) / (2.0 * acc_max) + vel_max * dt


@njit(cache=True, nogil=True)
def limit_step(p: float, v: float, target: float, target_vel: float, target_vel_prev: float, lo: float,
               hi: float, vel_max: float, acc_max: float, ramp_vel: float, ramp_acc: float, dt: float) -> float:
    """One tick of one axis: the new commanded position, m.

    Parameters
    ----------
    p, v : float
        Commanded position (m) and velocity (m/s) of the previous tick.
    target, target_vel, target_vel_prev : float
        Target position at this tick (m, inside [lo, hi]), its velocity now and at the previous
        tick (m/s).
    lo, hi : float
        Stroke the axis may never leave, m.
    vel_max, acc_max : float
        Hard limits, m/s and m/s²: they bound the result whatever the other arguments are.
    ramp_vel, ramp_acc : float
        Limits of the motion *relative to the target* (the engage/park ramp; the hard ones when
        tracking); honoured when the hard box allows.
    dt : float
        Tick, s.

    Returns
    -------
    float
        New position, m; its velocity is ``(p_new − p) / dt``.

    Notes
    -----
    Hard box: ``v' ∈ [v − a·dt, v + a·dt] ∩ [−v_max, v_max] ∩ [−s(p − lo), s(hi − p)]`` with
    ``s = safe_speed``. Tracking: the correction ``w = v' − target_vel`` is the time-optimal
    discrete approach ``sign(e)·s_ramp(|e|)`` to the error ``e`` in the target's frame, bounded by
    ``ramp_vel`` and by ``ramp_acc·dt`` per tick.
    """
    return _step(p, v, target, target_vel, target_vel_prev, lo, hi, vel_max, acc_max, acc_max * dt,
                 _free_m(vel_max, acc_max, dt), ramp_vel, ramp_acc, dt)


@njit(cache=True, nogil=True)
def limit_legs_into(p, v, target, target_vel, target_vel_prev, lo: float, hi: float, vel_max: float,
                    acc_max: float, ramp_vel: float, ramp_acc, dt: float, p_out, v_out) -> None:
    """:func:`limit_step` for every axis of float64 arrays, written into ``p_out`` and ``v_out``.

    Parameters
    ----------
    p, v, target, target_vel, target_vel_prev : ndarray (n,)
        As in :func:`limit_step`, one entry per axis (m, m/s).
    ramp_acc : ndarray (n,)
        Ramp acceleration per axis, m/s².
    p_out, v_out : ndarray (n,)
        Receive the new positions (m) and their finite-difference velocities ``(p_out − p)/dt``
        (m/s); they may not alias the inputs.
    """
    adt = acc_max * dt
    free = _free_m(vel_max, acc_max, dt)
    for i in range(p.shape[0]):
        pn = _step(p[i], v[i], target[i], target_vel[i], target_vel_prev[i], lo, hi, vel_max, acc_max, adt,
                   free, ramp_vel, ramp_acc[i], dt)
        p_out[i] = pn
        v_out[i] = (pn - p[i]) / dt


def limit_legs(p: Sequence[float], v: Sequence[float], target: Sequence[float], target_vel: Sequence[float],
               target_vel_prev: Sequence[float], lo: float, hi: float, vel_max: float, acc_max: float,
               ramp_vel: float, ramp_acc: float | Sequence[float], dt: float) -> tuple[list[float], list[float]]:
    """:func:`limit_step` for every axis (``ramp_acc`` a float or one per axis), as lists.

    Returns
    -------
    p_new : list of float
        New positions, m.
    v_new : list of float
        ``(p_new − p) / dt``, m/s.
    """
    arrays = [np.asarray(x, dtype=np.float64) for x in (p, v, target, target_vel, target_vel_prev)]
    n = arrays[0].shape[0]
    if any(a.shape != (n,) for a in arrays):
        raise ValueError(f"limit_legs: expected p, v, target, target_vel, target_vel_prev of one shape (n,), "
                         f"found {[a.shape for a in arrays]}")
    ra = np.broadcast_to(np.asarray(ramp_acc, dtype=np.float64), (n,)).copy()
    p_out = np.empty(n)
    v_out = np.empty(n)
    limit_legs_into(*arrays, float(lo), float(hi), float(vel_max), float(acc_max), float(ramp_vel), ra,
                    float(dt), p_out, v_out)
    return p_out.tolist(), v_out.tolist()
