"""The leg (or DOF) limiter: a time-optimal discrete tracker that never leaves its position, speed
and acceleration box.

One axis moves in ticks of ``dt``: position ``p``, velocity ``v`` (the last position difference
over ``dt``). Each tick the limiter picks the new velocity ``v'`` and steps ``p' = p + v'·dt``::

    hard box   v' ∈ [v − a·dt, v + a·dt] ∩ [−v_max, v_max] ∩ [−s(p − lo), s(hi − p)]
    tracking   v' = target_vel + w,  w = sign(e)·s_ramp(|e|)  clipped to ±ramp_vel and ±ramp_acc·dt
               around the previous correction (shrinking by up to shrink_acc·dt), e the
               position error in the target's frame

where ``s(d)`` (:func:`safe_speed`) is the largest speed from which braking by ``a·dt`` per tick
still stops within ``d``. The box is never empty once the previous step was taken from it, so no
input sequence pushes the axis past ``[lo, hi]``, ``v_max`` or ``a``; within the limits it follows
the target exactly (deadbeat). The platform node runs it per leg at 1 kHz (the safety core of
:mod:`hil.node`); the classical washout runs it per DOF on its output.

The arithmetic is compiled once with numba (``cache=True``: the machine code is kept next to this
file after the first run). :func:`limit_step` is the one-axis form; :func:`limit_legs_into` applies
the same function to every axis of arrays, :func:`limit_legs` is its list form.

The platform node's whole per-tick leg motion is here too, so one compiled call does it:
:func:`segment_target` (the setpoint trajectory), :func:`smooth_target` (its de-quantising
FIR), :func:`start_segment` (a new setpoint) and
:func:`track_segment` (target + :func:`limit_legs_into` for one tick) work on one tracker state
array whose rows are named by :data:`ROW_P` ... (all in this file because numba's cache checks
only the file of the function it caches: a cached caller in another file would keep a stale
copy of the limiter after an edit here).
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np
from numba import njit

from hil.platform.kinematics import leg_jacobian_inverse_into, newton_pose_into

__all__ = ["safe_speed", "limit_step", "limit_legs", "limit_legs_into", "FREE_EPS_M", "segment_target",
           "smooth_target", "SMOOTH_TICKS", "start_segment", "track_segment", "tracker_state", "dof_box_into", "leg_box_into", "guard_rates_into", "legs_brake_ok", "guard_pass", "GUARD_BRAKE_SHARE",
           "dof_track_into", "GUARD_RAMP_SHARE", "GUARD_CAUGHT_UP", "TARGET_SEGMENT", "TARGET_HOLD", "TARGET_PARK",
           "TARGET_GIVEN"]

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
def hard_box(p: float, v: float, lo: float, hi: float, vel_max: float, acc_max: float, adt: float, free: float,
             dt: float) -> tuple[float, float]:
    """The velocities an axis at ``p`` moving at ``v`` may take this tick, m/s: ``[v − a·dt, v +
    a·dt] ∩ [−v_max, v_max] ∩ [−s(p − lo), s(hi − p)]`` with ``s`` = :func:`safe_speed` (tested
    only nearer a limit than ``free`` = :func:`free_distance_m`); ``adt`` = ``acc_max·dt``. The
    box of :func:`limit_step`, whatever its target; the washout's leg guard keeps its DOFs in it."""
    eps = FREE_EPS_M
    s_lo = v - adt
    if s_lo < -vel_max:
        s_lo = -vel_max
    d = p - lo - eps
    if d < free:
        b = -safe_speed(d, acc_max, dt)
        if b > s_lo:
            s_lo = b
    s_hi = v + adt
    if s_hi > vel_max:
        s_hi = vel_max
    d = hi - p - eps
    if d < free:
        b = safe_speed(d, acc_max, dt)
        if b < s_hi:
            s_hi = b
    return s_lo, s_hi


@njit(cache=True, nogil=True)
def _track(pi: float, vi: float, target: float, tv: float, tvp: float, s_lo: float, s_hi: float, lo: float,
           hi: float, vel_max: float, ramp_vel: float, ra: float, shrink: float, dt: float) -> float:
    """The tracking law of one tick of one axis inside its velocity box ``[s_lo, s_hi]`` (m/s):
    the new position. The target's velocity (``tv``, the previous tick's ``tvp``) is followed
    exactly; the correction ``w`` towards the target is the time-optimal approach at ``ra``,
    growing by at most ``ra·dt`` per tick and shrinking by up to ``shrink·dt`` (see
    :func:`limit_step`); the result is clipped into the box and ``[lo, hi]``."""
    sdt = shrink * dt if shrink > ra else ra * dt
    if not -vel_max <= tv <= vel_max:
        tv = math.copysign(vel_max, tv)
        sdt = ra * dt           # a target faster than the axis (a jump) is no motion to follow
    if not -vel_max <= tvp <= vel_max:
        tvp = math.copysign(vel_max, tvp)
        sdt = ra * dt
    e = target - tv * dt - pi
    ae = e if e >= 0.0 else -e
    rdt = ra * dt
    w = ae / dt if ae <= rdt * dt else safe_speed(ae, ra, dt)
    if e < 0.0:
        w = -w
    # the correction grows (and reverses) by at most ra·dt per tick and shrinks towards zero by
    # up to shrink·dt: a correction the hard box forced on the axis (the target accelerated
    # faster than acc_max allows) is not carried on as momentum at the gentle ramp acceleration
    w_prev = vi - tvp
    if w_prev >= 0.0:
        lower = w_prev - rdt
        if sdt > rdt:
            lower = max(w_prev - sdt, min(0.0, lower))
        upper = w_prev + rdt
    else:
        upper = w_prev + rdt
        if sdt > rdt:
            upper = min(w_prev + sdt, max(0.0, upper))
        lower = w_prev - rdt
    w_lo = lower if lower > -ramp_vel else -ramp_vel
    w_hi = upper if upper < ramp_vel else ramp_vel
    if w_lo <= w_hi:
        w = w_lo if w < w_lo else (w_hi if w > w_hi else w)
    else:
        w = lower if w_prev > 0.0 else upper
    vn = tv + w
    vn = s_lo if vn < s_lo else (s_hi if vn > s_hi else vn)
    pn = pi + vn * dt
    return lo if pn < lo else (hi if pn > hi else pn)


@njit(cache=True, nogil=True)
def _step(pi: float, vi: float, target: float, tv: float, tvp: float, lo: float, hi: float, vel_max: float,
          acc_max: float, adt: float, free: float, ramp_vel: float, ra: float, shrink: float, dt: float) -> float:
    """One tick of one axis with the per-call constants ``adt = a·dt`` and ``free`` precomputed;
    ``shrink``: the acceleration at which a correction shrinks (>= ``ra``, see :func:`limit_step`).
    :func:`hard_box`, then :func:`_track` inside it."""
    s_lo, s_hi = hard_box(pi, vi, lo, hi, vel_max, acc_max, adt, free, dt)
    return _track(pi, vi, target, tv, tvp, s_lo, s_hi, lo, hi, vel_max, ramp_vel, ra, shrink, dt)


@njit(cache=True, nogil=True)
def free_distance_m(vel_max: float, acc_max: float, dt: float) -> float:
    """Distance beyond which ``safe_speed(d) >= vel_max`` (the wall test can be skipped), m."""
    return vel_max * (vel_max + acc_max * dt) / (2.0 * acc_max) + vel_max * dt


@njit(cache=True, nogil=True)
def limit_step(p: float, v: float, target: float, target_vel: float, target_vel_prev: float, lo: float,
               hi: float, vel_max: float, acc_max: float, ramp_vel: float, ramp_acc: float, dt: float,
               shrink_acc: float = 0.0) -> float:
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
    shrink_acc : float
        Acceleration at which a correction larger than the ramp allows shrinks towards zero, m/s²
        (default, or anything below ``ramp_acc``: ``ramp_acc``). A correction grows only at
        ``ramp_acc``; but when the target accelerates faster than ``acc_max`` allows, the hard box
        forces one on the axis (it lags the target's velocity), and shrinking that at a gentle
        ramp acceleration would carry it on as momentum: the axis would overshoot the target by
        ``w²/(2·ramp_acc)`` (8 cm for a leg 0.3 m/s behind a stopping target at 0.5 m/s²).

    Returns
    -------
    float
        New position, m; its velocity is ``(p_new − p) / dt``.

    Notes
    -----
    Hard box: ``v' ∈ [v − a·dt, v + a·dt] ∩ [−v_max, v_max] ∩ [−s(p − lo), s(hi − p)]`` with
    ``s = safe_speed``. Tracking: the correction ``w = v' − target_vel`` is the time-optimal
    discrete approach ``sign(e)·s_ramp(|e|)`` to the error ``e`` in the target's frame, bounded by
    ``ramp_vel`` and by ``ramp_acc·dt`` per tick as it grows (``shrink_acc·dt`` as it shrinks).
    """
    return _step(p, v, target, target_vel, target_vel_prev, lo, hi, vel_max, acc_max, acc_max * dt,
                 free_distance_m(vel_max, acc_max, dt), ramp_vel, ramp_acc, shrink_acc, dt)


@njit(cache=True, nogil=True)
def limit_legs_into(p, v, target, target_vel, target_vel_prev, lo: float, hi: float, vel_max: float,
                    acc_max: float, ramp_vel: float, ramp_acc, dt: float, p_out, v_out,
                    shrink_acc: float = 0.0) -> None:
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
    shrink_acc : float
        As in :func:`limit_step`, for every axis.
    """
    adt = acc_max * dt
    free = free_distance_m(vel_max, acc_max, dt)
    for i in range(p.shape[0]):
        pn = _step(p[i], v[i], target[i], target_vel[i], target_vel_prev[i], lo, hi, vel_max, acc_max, adt,
                   free, ramp_vel, ramp_acc[i], shrink_acc, dt)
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


# ---------------------------------------------------------------------------------------------
# The platform node's leg motion: setpoint trajectory + limiter, one compiled call per tick
# ---------------------------------------------------------------------------------------------

#: Half-width of the triangular FIR that de-quantises the setpoint trajectory
#: (:func:`smooth_target`), ticks: the box of ``M`` ticks convolved with itself, ``2M − 1`` taps
#: ``(M − |j − (M − 1)|) / M²``, a delay of ``M − 1`` ticks (4 ms at 1 kHz). Linear phase, so a
#: trajectory of constant velocity passes exactly, delayed; a position error bounded by ``q/2``
#: on every sample (the link's quantum ``q`` = 10 µm) moves the output's acceleration by at most
#: ``2q/(M²·dt²)`` (0.8 m/s² at M = 5, 1 kHz: the unfiltered stream's is ``2q/dt²`` = 20 m/s²)
#: and its tick-to-tick change by at most ``4q/(M²·dt²)`` (1.6 m/s²). A drive's first-order
#: 15 Hz reference filter passes 9 % of an acceleration step of one tick: 0.07 m/s², well inside
#: the DOF guard's 1 % rate margin, where the quantised stream's own 10 m/s² steps are not.
SMOOTH_TICKS = 5
#: Rows of a tracker state array (:func:`tracker_state`), one column per axis: commanded positions
#: (m) and velocities (m/s); this tick's target (m) and its velocity (m/s); the target velocity of
#: the previous tick; the setpoint segment's start and end (m); the park pose (m); then work rows
#: (per-axis ramp acceleration and the limiter's outputs); then the setpoint trajectory of the
#: last ``2·SMOOTH_TICKS`` ticks, newest first (:func:`smooth_target`; its first column of row
#: ``ROW_HIST_N``: how many of them are valid).
ROW_P, ROW_V, ROW_TGT, ROW_TVEL, ROW_TVEL_PREV, ROW_SEG_FROM, ROW_SEG_TO, ROW_PARK, ROW_RAMP_ACC, \
    ROW_P_OUT, ROW_V_OUT, ROW_HIST_N = range(12)
ROW_HIST = 12
TRACKER_ROWS = ROW_HIST + 2 * SMOOTH_TICKS

#: What :func:`track_segment` steers to: the setpoint trajectory, the axes' own positions (hold),
#: the park pose, or the target the caller wrote into rows ``ROW_TGT`` and ``ROW_TVEL`` (given:
#: the platform node's engage ramp).
TARGET_SEGMENT, TARGET_HOLD, TARGET_PARK, TARGET_GIVEN = 0, 1, 2, 3


def tracker_state(park_m: Sequence[float]) -> np.ndarray:
    """A tracker state array at rest at ``park_m`` (n,), m: positions, segment ends and the park
    row at ``park_m``, velocities zero."""
    park = np.asarray(park_m, dtype=np.float64)
    state = np.zeros((TRACKER_ROWS, park.shape[0]))
    for row in (ROW_P, ROW_TGT, ROW_SEG_FROM, ROW_SEG_TO, ROW_PARK):
        state[row] = park
    return state


@njit(cache=True, nogil=True)
def segment_target(k: int, seg_k0: int, n: int, extrap_ticks: int, dt_s: float, seg_from, seg_to,
                   pos_out, vel_out) -> None:
    """The setpoint trajectory at tick ``k``, written into ``pos_out`` (m) and ``vel_out`` (m/s).

    First-order hold from ``seg_from`` to ``seg_to`` (arrays (6,), m) over ``n`` ticks starting at
    tick ``seg_k0``; when no new setpoint has come, the same segment extrapolated for up to
    ``extrap_ticks`` ticks, then held at the extrapolated end with zero velocity. The outputs may
    not alias the inputs.
    """
    j = k - seg_k0 + 1
    if j <= 0:
        for i in range(6):
            pos_out[i] = seg_from[i]
            vel_out[i] = 0.0
        return
    span = n * dt_s
    if j < n:
        f = j / n
        for i in range(6):
            x = seg_from[i]
            y = seg_to[i]
            pos_out[i] = x + (y - x) * f
            vel_out[i] = (y - x) / span
        return
    e = j - n
    if e == 0 or extrap_ticks == 0:
        for i in range(6):
            pos_out[i] = seg_to[i]
            vel_out[i] = (seg_to[i] - seg_from[i]) / span if e == 0 else 0.0
        return
    f = min(e, extrap_ticks) / n
    for i in range(6):
        x = seg_from[i]
        y = seg_to[i]
        pos_out[i] = y + (y - x) * f
        vel_out[i] = (y - x) / span if e <= extrap_ticks else 0.0


@njit(cache=True, nogil=True)
def smooth_target(state, k: int, seg_k0: int, n: int, extrap_ticks: int, dt_s: float) -> None:
    """The de-quantised setpoint trajectory at tick ``k``, written into rows ``ROW_TGT`` (m) and
    ``ROW_TVEL`` (m/s) of a tracker ``state``.

    The link quantises the setpoints (10 µm), so the trajectory :func:`segment_target` holds
    them on steps by one quantum more or less from tick to tick; its velocity jumps by ±q/dt
    (10 mm/s) and its acceleration by ±q/dt² (10 m/s²) at the tick rate, which a stiff drive
    partly follows. Here it passes the triangular FIR of :data:`SMOOTH_TICKS` (its history in
    rows ``ROW_HIST`` ..., shifted by one tick per call): the target is the FIR's output, its
    velocity the output's difference over the tick, so the limiter follows it exactly wherever
    its limits allow. A history not valid for the last ``2·SMOOTH_TICKS`` ticks (the first
    call, or after :func:`track_segment` steered elsewhere: row ``ROW_HIST_N``) is filled with
    this tick's trajectory: the target then starts at rest where the trajectory is.
    """
    taps = 2 * SMOOTH_TICKS
    h0 = ROW_HIST
    pos, vel = state[ROW_P_OUT], state[ROW_V_OUT]
    segment_target(k, seg_k0, n, extrap_ticks, dt_s, state[ROW_SEG_FROM], state[ROW_SEG_TO], pos, vel)
    if state[ROW_HIST_N, 0] < taps:
        for r in range(taps):
            state[h0 + r, :] = pos
        state[ROW_HIST_N, 0] = taps
    else:
        for r in range(taps - 1, 0, -1):
            state[h0 + r, :] = state[h0 + r - 1, :]
        state[h0, :] = pos
    m = SMOOTH_TICKS
    scale = 1.0 / (m * m)
    tgt, tvel = state[ROW_TGT], state[ROW_TVEL]
    for i in range(state.shape[1]):
        y = 0.0
        y_prev = 0.0
        for j in range(taps - 1):
            w = m - abs(j - (m - 1))
            y += w * state[h0 + j, i]
            y_prev += w * state[h0 + j + 1, i]
        y *= scale
        tgt[i] = y
        tvel[i] = (y - y_prev * scale) / dt_s


@njit(cache=True, nogil=True)
def start_segment(state, k: int, seg_k0: int, n: int, extrap_ticks: int, dt_s: float, legs, lo: float,
                  hi: float) -> bool:
    """A new setpoint ``legs`` (a tuple of finite floats, m) at tick ``k``: the segment now runs from
    where the trajectory was at ``k - 1`` (:func:`segment_target` of the old segment starting at
    ``seg_k0``) to ``legs`` clamped into ``[lo, hi]``; True if a leg was clamped.

    Writes rows ``ROW_SEG_FROM`` and ``ROW_SEG_TO`` of ``state`` (the output rows are scratch)."""
    pos, vel = state[ROW_P_OUT], state[ROW_V_OUT]
    segment_target(k - 1, seg_k0, n, extrap_ticks, dt_s, state[ROW_SEG_FROM], state[ROW_SEG_TO], pos, vel)
    state[ROW_SEG_FROM, :] = pos
    clamped = False
    for i in range(len(legs)):
        x = legs[i]
        m = lo if lo > x else x             # min(max(x, lo), hi)
        c = hi if hi < m else m
        if c != x:
            clamped = True
        state[ROW_SEG_TO, i] = c
    return clamped


@njit(cache=True, nogil=True)
def track_segment(state, kind: int, same_source: bool, k: int, seg_k0: int, n: int, extrap_ticks: int,
                  dt: float, lo: float, hi: float, vel_max: float, acc_max: float, ramp_vel: float,
                  ramp_acc: float, brake_acc: float, tol_p: float, tol_v: float, shrink_acc: float = 0.0) -> bool:
    """One tick of every axis of a tracker ``state`` (rows ``ROW_*``) towards a target of ``kind``.

    ``TARGET_SEGMENT``: the de-quantised setpoint trajectory at tick ``k`` (:func:`smooth_target`
    of :func:`segment_target` with ``seg_k0, n, extrap_ticks``); ``TARGET_HOLD``: the axes' own
    positions; ``TARGET_PARK``: the park row, where an axis still faster than ``ramp_vel`` ramps at ``brake_acc`` instead of
    ``ramp_acc``; ``TARGET_GIVEN``: rows ``ROW_TGT`` (m) and ``ROW_TVEL`` (m/s) as the caller
    wrote them. Hold and park targets stand still and void the trajectory's FIR history. The target velocity history (the previous
    tick's target velocity) counts only if ``same_source`` (the target came from the same source
    last tick) and the target is not the park pose. The positions and velocities are advanced by
    :func:`limit_legs_into` (with ``shrink_acc``, see :func:`limit_step`), the target velocity is
    kept for the next tick.

    Returns True if every axis is within ``tol_p`` of its target and ``tol_v`` of its velocity
    (the caller's "caught up" / "at the park pose" test).
    """
    tgt, tvel = state[ROW_TGT], state[ROW_TVEL]
    p, v = state[ROW_P], state[ROW_V]
    ra = state[ROW_RAMP_ACC]
    if kind == TARGET_SEGMENT:
        smooth_target(state, k, seg_k0, n, extrap_ticks, dt)
    elif kind != TARGET_GIVEN:
        tgt[:] = p if kind == TARGET_HOLD else state[ROW_PARK]
        tvel[:] = 0.0
        state[ROW_HIST_N, 0] = 0.0      # the trajectory's history is void from here on
    tvp = state[ROW_TVEL_PREV] if same_source and kind != TARGET_PARK else tvel
    if kind == TARGET_PARK:
        for i in range(ra.shape[0]):
            ra[i] = brake_acc if abs(v[i]) > ramp_vel + 1e-9 else ramp_acc
    else:
        ra[:] = ramp_acc
    p_out, v_out = state[ROW_P_OUT], state[ROW_V_OUT]
    limit_legs_into(p, v, tgt, tvel, tvp, lo, hi, vel_max, acc_max, ramp_vel, ra, dt, p_out, v_out, shrink_acc)
    state[ROW_TVEL_PREV, :] = tvel
    p[:] = p_out
    v[:] = v_out
    caught_up = True
    for i in range(p.shape[0]):
        if not (abs(p[i] - tgt[i]) <= tol_p and abs(v[i] - tvel[i]) <= tol_v):
            caught_up = False
    return caught_up


# ---------------------------------------------------------------------------------------------
# The platform node's DOF guard: the pose of the commanded legs inside the DOF envelope
# ---------------------------------------------------------------------------------------------

#: Share of the braking the DOF limits can give a leg (``Σ_i |J_ji|·a_i``) that the DOF guard
#: plans a leg's approach to its stroke ends with: the rest is for the DOFs' own limits and for
#: the other legs, so that both boxes keep a common point near the walls.
GUARD_BRAKE_SHARE = 0.5


@njit(cache=True, nogil=True)
def legs_brake_ok(legs, legs_new, lo: float, hi: float, acc: float, dt: float) -> bool:
    """Whether every leg's step ``legs -> legs_new`` (6,) moves towards a stroke end no faster
    than :func:`safe_speed` at ``acc`` (the DOF guard's leg braking, at least this) allows."""
    for j in range(legs.shape[0]):
        w = (legs_new[j] - legs[j]) / dt
        if w > 0.0 and w > safe_speed(hi - legs[j] - FREE_EPS_M, acc, dt):
            return False
        if w < 0.0 and -w > safe_speed(legs[j] - lo - FREE_EPS_M, acc, dt):
            return False
    return True


@njit(cache=True, nogil=True)
def dof_rate_box(pose: float, vel: float, lo: float, hi: float, vel_max: float, acc_min: float, acc_max: float,
                 dt: float) -> tuple[float, float]:
    """The rates ``(s_lo, s_hi)`` one DOF at ``pose`` moving at ``vel`` may take over the next
    step: within ``vel_max``, within ``[acc_min, acc_max]`` of ``vel``, and slow enough to brake
    before ``lo`` and ``hi`` (:func:`safe_speed`); never empty (rounding brakes)."""
    s_lo = vel + acc_min * dt
    s_hi = vel + acc_max * dt
    if s_lo < -vel_max:
        s_lo = -vel_max
    if s_hi > vel_max:
        s_hi = vel_max
    b = safe_speed(hi - pose - FREE_EPS_M, -acc_min, dt)
    if b < s_hi:
        s_hi = b
    b = -safe_speed(pose - lo - FREE_EPS_M, acc_max, dt)
    if b > s_lo:
        s_lo = b
    if s_hi < s_lo:             # rounding only (the box is not empty): brake
        s_hi = s_lo
    return s_lo, s_hi


@njit(cache=True, nogil=True)
def dof_box_into(pose, vel, pose_new, lo, hi, vel_max, acc_min, acc_max, dt: float, out) -> bool:
    """The pose step ``pose -> pose_new`` (arrays (6,)) clipped, per DOF, into the DOF hard box;
    written into ``out``; True if no DOF needed clipping.

    Per DOF, with ``vel`` the pose rate of the last step: the new rate ``(out − pose)/dt`` lies in
    ``[vel + acc_min·dt, vel + acc_max·dt] ∩ [−vel_max, vel_max] ∩ [−s_up(pose − lo), s_dn(hi −
    pose)]``, ``s`` = :func:`safe_speed` at the braking acceleration towards that limit
    (``−acc_min`` moving up, ``acc_max`` moving down: the data sheet's heave is asymmetric). As
    in :func:`hard_box`, the box is never empty once the previous step was taken from it, so no
    sequence of steps leaves ``[lo, hi]``, ``vel_max`` or ``[acc_min, acc_max]``.
    """
    inside = True
    for i in range(pose.shape[0]):
        s_lo, s_hi = dof_rate_box(pose[i], vel[i], lo[i], hi[i], vel_max[i], acc_min[i], acc_max[i], dt)
        w = (pose_new[i] - pose[i]) / dt
        if w < s_lo:
            out[i] = pose[i] + s_lo * dt
            inside = False
        elif w > s_hi:
            out[i] = pose[i] + s_hi * dt
            inside = False
        else:
            out[i] = pose_new[i]
    return inside


#: The DOF guard's reference (:func:`dof_track_into`) corrects what the DOF box took off its
#: target with at most this share of each DOF's acceleration limit (the correction's growth; it
#: shrinks at the full limit, the box's own braking): a return to the target gentle enough that
#: the target's own motion still has the rest of the limit.
GUARD_RAMP_SHARE = 0.5

#: The DOF guard hands back once its reference is this close to its target on every DOF (m, rad;
#: :func:`dof_track_into`): a hundredth of the link's leg quantum, so the legs it hands back need
#: no correction the quantised stream itself would not make.
GUARD_CAUGHT_UP = 1e-7


@njit(cache=True, nogil=True)
def dof_track_into(ref, ref_vel, target, target_vel, target_vel_prev, lo, hi, vel_max, acc_min, acc_max,
                   dt: float, tol, out) -> bool:
    """One tick of the DOF guard's reference towards a target pose: per DOF, :func:`_track` (the
    leg limiter's tracking law) inside :func:`dof_rate_box` (from ``ref`` moving at ``ref_vel``,
    arrays (6,)), so the reference follows the target's own motion (``target_vel``, the
    previous tick's ``target_vel_prev``) exactly wherever the box allows, and returns to it with
    a correction that grows at :data:`GUARD_RAMP_SHARE` of the DOF's acceleration limit and
    shrinks at the full limit, braking in time (no overshoot of the target, no bang-bang at the
    tick rate). ``out`` receives the reference's new rate, m/s and rad/s; True if the new
    reference is within ``tol`` (m, rad) of ``target`` and its rate within one tick of the
    correction's acceleration of ``target_vel`` on every DOF (caught up)."""
    caught = True
    for i in range(ref.shape[0]):
        s_lo, s_hi = dof_rate_box(ref[i], ref_vel[i], lo[i], hi[i], vel_max[i], acc_min[i], acc_max[i], dt)
        a = min(-acc_min[i], acc_max[i])
        ra = GUARD_RAMP_SHARE * a
        pn = _track(ref[i], ref_vel[i], target[i], target_vel[i], target_vel_prev[i], s_lo, s_hi, lo[i], hi[i],
                    vel_max[i], vel_max[i], ra, a, dt)
        w = (pn - ref[i]) / dt
        out[i] = w
        if not (abs(pn - target[i]) <= tol and abs(w - target_vel[i]) <= ra * dt):
            caught = False
    return caught


@njit(cache=True, nogil=True)
def leg_box_into(p, v, legs, lo: float, hi: float, vel_max: float, acc_max: float, dt: float, out) -> bool:
    """The legs ``legs`` (6,) clipped, per leg from ``p`` moving at ``v``, into :func:`hard_box`'s
    velocity box (stroke ``[lo, hi]``, ``vel_max``, ``acc_max``); written into ``out``; True if no
    leg needed clipping."""
    adt = acc_max * dt
    free = free_distance_m(vel_max, acc_max, dt)
    inside = True
    for i in range(p.shape[0]):
        s_lo, s_hi = hard_box(p[i], v[i], lo, hi, vel_max, acc_max, adt, free, dt)
        w = (legs[i] - p[i]) / dt
        if w < s_lo:
            out[i] = p[i] + s_lo * dt
            inside = False
        elif w > s_hi:
            out[i] = p[i] + s_hi * dt
            inside = False
        else:
            out[i] = legs[i]
    return inside


@njit(cache=True, nogil=True)
def guard_rates_into(pose, vel, rate, jac, jac_inv, leg_rate_offset, lo, hi, vel_max, acc_min, acc_max,
                     legs, legs_vel, leg_lo: float, leg_hi: float, leg_vel_max: float, leg_acc_max: float,
                     dt: float, iterations: int, out) -> bool:
    """The pose rate nearest ``rate`` (6,) inside both the DOF hard box (:func:`dof_box_into`'s,
    from ``pose`` moving at ``vel``) and the legs' hard box (:func:`hard_box` of each leg from
    ``legs`` moving at ``legs_vel``), written into ``out``; True if one was found.

    The legs' rates are linearised: ``jac @ w + leg_rate_offset`` (``jac`` the leg Jacobian at
    ``pose``, ``jac_inv`` its inverse, the offset the legs' second-order part over the tick, m/s).
    Alternating projections onto the two boxes (each convex in the rates): the DOFs clipped into
    theirs, then the pose rate moved by ``jac_inv`` of what the legs' clip into theirs takes off,
    up to ``iterations`` times; the last projection is the DOFs'. False (and ``out`` the last
    iterate) if the legs are still outside theirs by more than 1e-12 m/s.
    """
    n = pose.shape[0]
    s_lo = np.empty(n)
    s_hi = np.empty(n)
    for i in range(n):
        s_lo[i], s_hi[i] = dof_rate_box(pose[i], vel[i], lo[i], hi[i], vel_max[i], acc_min[i], acc_max[i], dt)
    t_lo = np.empty(n)
    t_hi = np.empty(n)
    adt = leg_acc_max * dt
    for j in range(n):
        # a leg brakes to its stroke ends at a share of what the DOFs can give it
        a_b = 0.0
        for i in range(n):
            a_b += abs(jac[j, i]) * min(-acc_min[i], acc_max[i])
        a_b = min(GUARD_BRAKE_SHARE * a_b, leg_acc_max)
        t_lo[j], t_hi[j] = hard_box(legs[j], legs_vel[j], leg_lo, leg_hi, leg_vel_max, a_b, adt,
                                    free_distance_m(leg_vel_max, a_b, dt), dt)
    w = np.empty(n)
    for i in range(n):
        w[i] = min(max(rate[i], s_lo[i]), s_hi[i])
    d = np.empty(n)
    for _ in range(iterations):
        worst = 0.0
        for j in range(n):
            l = leg_rate_offset[j]
            for i in range(n):
                l += jac[j, i] * w[i]
            c = min(max(l, t_lo[j]), t_hi[j])
            d[j] = c - l
            if abs(d[j]) > worst:
                worst = abs(d[j])
        if worst <= 1e-12:
            break
        for i in range(n):
            x = w[i]
            for j in range(n):
                x += jac_inv[i, j] * d[j]
            w[i] = min(max(x, s_lo[i]), s_hi[i])
    found = True
    for j in range(n):
        l = leg_rate_offset[j]
        for i in range(n):
            l += jac[j, i] * w[i]
        if l < t_lo[j] - 1e-12 or l > t_hi[j] + 1e-12:
            found = False
    for i in range(n):
        out[i] = w[i]
    return found


@njit(cache=True, nogil=True)
def guard_pass(pose_new, legs_new, ref, ref_vel, lo, hi, vel_max, acc_min, acc_max, tube, legs_prev, leg_lo: float,
               leg_hi: float, leg_brake: float, dt: float, guarding: bool, ref_out) -> int:
    """The DOF guard's test of one tick (the node's :meth:`~hil.node.node.PlatformNode._guard_dofs`).

    ``ref_out`` receives the reference ``ref`` (moving at ``ref_vel``) stepped towards
    ``pose_new`` (the pose of the legs ``legs_new``) inside the DOF hard box
    (:func:`dof_box_into`). Returns 0 if the legs pass (not ``guarding``, the pose within ``tube``
    of ``ref_out`` and :func:`legs_brake_ok` from ``legs_prev``), 1 if the guard must act (it
    acts on every tick while ``guarding``: it hands back only once its reference is back on
    its target, :func:`dof_track_into`), plus 2 if the pose could follow the reference exactly.
    """
    n = pose_new.shape[0]
    exact = dof_box_into(ref, ref_vel, pose_new, lo, hi, vel_max, acc_min, acc_max, dt, ref_out)
    act = guarding
    if not act:
        for i in range(n):
            if abs(pose_new[i] - ref_out[i]) > tube[i]:
                act = True
                break
    if not act and not legs_brake_ok(legs_prev, legs_new, leg_lo, leg_hi, leg_brake, dt):
        act = True
    return (1 if act else 0) + (2 if exact else 0)


#: The DOF guard's forward kinematics (:func:`guard_tick`): Newton steps until every leg's
#: residual is <= this, m ...
POSE_TOL_M = 1e-13
#: ... in at most this many steps ...
POSE_MAX_STEPS = 4
#: ... with the Jacobian kept from within this distance (m, rad, per DOF) of the start: each step
#: then shrinks the error by a factor of about 1e-3, and the Jacobian is evaluated only as the
#: platform moves.
JACOBIAN_REUSE = 1e-3


#: Rows of the DOF guard's limits (:func:`guard_tick`'s ``box``, (6, 6), per DOF): the position
#: box, velocity and acceleration limits of :func:`dof_box_into` and the tube of :func:`guard_pass`.
BOX_LO, BOX_HI, BOX_VEL_MAX, BOX_ACC_MIN, BOX_ACC_MAX, BOX_TUBE = range(6)
#: Rows of the DOF guard's state (:func:`guard_tick`'s ``state``, (6, 6), per DOF): the pose of the
#: commanded legs and its rate over the last tick, the reference and its rate, and this tick's
#: pose of the legs and step of the reference.
G_POSE, G_POSE_VEL, G_REF, G_REF_VEL, G_POSE_NEW, G_REF_OUT = range(6)


@njit(cache=True, nogil=True)
def guard_tick(platform_joints, base_joints, neutral_height_m: float, legs, legs_prev, state, box, jac, jac_inv,
               jac_pose, leg_lo: float, leg_hi: float, leg_brake: float, dt: float, guarding: bool, scratch) -> int:
    """One tick of the node's DOF guard up to its verdict (:meth:`~hil.node.node.PlatformNode._guard_dofs`).

    With the rows ``G_*`` of ``state`` and ``BOX_*`` of ``box``: ``state[G_POSE_NEW]`` receives
    the pose of ``legs`` (:func:`~hil.platform.kinematics.newton_pose_into` from
    ``pose + pose_vel * dt``, with the kept Jacobian ``jac`` (1, 6, 6) and its inverse ``jac_inv``
    taken at ``jac_pose``, renewed there first if the start is more than :data:`JACOBIAN_REUSE`
    from it), ``state[G_REF_OUT]`` the reference stepped towards it; the verdict is
    :func:`guard_pass`'s (from ``legs_prev``). If the legs pass (verdict bit 1 clear), the state
    moves on in place: ``ref_vel = (ref_out - ref) / dt``, ``ref = ref_out``,
    ``pose_vel = (pose_new - pose) / dt``, ``pose = pose_new``; otherwise it is left for the
    caller. ``scratch`` (3, 6): working rows; no allocation unless the Jacobian is renewed.
    """
    pose, pose_vel, ref, ref_vel = state[G_POSE], state[G_POSE_VEL], state[G_REF], state[G_REF_VEL]
    pose_new, ref_out = state[G_POSE_NEW], state[G_REF_OUT]
    start = scratch[0]
    far = False
    for j in range(6):
        start[j] = pose[j] + pose_vel[j] * dt
        if abs(start[j] - jac_pose[j]) > JACOBIAN_REUSE:
            far = True
    if far:
        leg_jacobian_inverse_into(platform_joints, base_joints, neutral_height_m, start, jac, jac_inv, jac_pose)
    newton_pose_into(platform_joints, base_joints, neutral_height_m, legs, start, jac_inv, POSE_TOL_M,
                     POSE_MAX_STEPS, scratch[1:3], pose_new)
    verdict = guard_pass(pose_new, legs, ref, ref_vel, box[BOX_LO], box[BOX_HI], box[BOX_VEL_MAX], box[BOX_ACC_MIN],
                         box[BOX_ACC_MAX], box[BOX_TUBE], legs_prev, leg_lo, leg_hi, leg_brake, dt, guarding, ref_out)
    if not verdict & 1:
        for j in range(6):
            ref_vel[j] = (ref_out[j] - ref[j]) / dt
            ref[j] = ref_out[j]
            pose_vel[j] = (pose_new[j] - pose[j]) / dt
            pose[j] = pose_new[j]
    return verdict
