"""The washout family's leg guard: the step of a DOF-limited path made safe for the legs.

The washout's output limiter (:func:`hil.platform.limits.limit_step`) limits every DOF on its own:
position, velocity and acceleration, with braking distance to the DOF's limits. It knows nothing
of the legs, and two things go wrong there:

* DOF rates each inside their limits add up to more than one leg can do (1.15 m/s in one leg at
  neutral on the shipped platform, against 0.6 m/s). The node clips that leg while the others go
  on; the platform leaves the commanded path and its DOF velocity overshoots.
* a path can reach a stroke end faster than it can stop. Cut there in one period it stops dead:
  a DOF acceleration of several times its limit (2.1 times in sway on fast S-bends on a platform
  of 0.3 m stroke).

:meth:`LegGuard.step` leaves a step alone that moves no leg faster than ``rate_share`` of the leg
velocity limit over the period and none towards a stroke end (less ``wall_margin_m``) faster than
it can stop from (:func:`hil.platform.limits.safe_speed`, at ``brake_share`` of the leg's best
braking ``Σ_i |J_ji| a_i`` over x, y, z and yaw, at most its own acceleration limit: the rest is
for the DOFs the path still moves towards that end). Otherwise it solves, with PIQP's dense
interface, the step nearest the limiter's (each DOF's difference in units of its planned
acceleration over the period) inside the same DOF box the limiter keeps (planned accelerations
from the last step's rates, planned velocities, braking to the DOF limits), with roll and pitch
only slowed (:attr:`LegGuard.SLOW_ONLY`), and the legs' constraints linearised at the last pose
with their second-order part at the limiter's step (then at each solution, up to three
passes; what is left, :attr:`LegGuard.LINEAR_SLACK_M`). Every DOF then stays inside its planned acceleration while the legs
brake in time. Where no such step exists (the path already too fast for its stroke), the step
that brakes every DOF as hard as it may is taken, and the stroke check of the caller is what is
left (:meth:`hil.cueing.washout.WashoutCueing._setpoint`).

On a platform with an actuator model (``[platform] model = "rigid_body"``) the guard keeps the
actuator forces too: the step's DOF acceleration ``a = (d / dt - v) / dt`` needs the motor forces
``f0 + A a`` at the last pose and rate (:func:`hil.platform.dynamics.force_map`, exact there:
affine in ``a``), and a step that needs more than ``force_share`` of the peak force in some leg
goes to the same QP with these six rows added (``|f0 + A a| <= force_share`` peak, linear in the
step) and each DOF's acceleration only cut (between none and the limiter's, never reversed or
moved into a DOF the path does not move): the nearest step that keeps the forces, so the
acceleration is cut in the DOFs where force binds and the legs' and the DOF box's constraints
still hold. Where the box and the legs leave no
such step (braking towards a limit), the QP is solved without the force rows: the envelope comes
first. So that braking needs no more force than the actuators have, the path's planned DOF
accelerations are capped on such a platform by what the actuators give each DOF alone at
neutral and at each DOF's planned limits, holding the payload (:func:`force_acceleration_caps`).
"""

from __future__ import annotations

import math
from typing import Any, Sequence

import numpy as np
import piqp
from numba import njit

from hil.platform.dynamics import force_map, force_map_args, force_map_into
from hil.platform.kinematics import inverse_kinematics, leg_jacobian, leg_jacobian_into, leg_lengths_into
from hil.platform.limits import free_distance_m, hard_box, safe_speed


def has_actuator_model(platform: Any) -> bool:
    """Whether ``platform`` has an actuator model the cueing keeps the forces of
    (``model = "rigid_body"`` with ``[payload]`` and ``[actuator]``)."""
    return (getattr(platform, "model", "kinematic") == "rigid_body" and getattr(platform, "actuator", None) is not None
            and getattr(platform, "payload", None) is not None)


def force_acceleration_caps(platform: Any, force_share: float, poses: Sequence[Sequence[float]] = ((0.0,) * 6,)
                            ) -> np.ndarray | None:
    """Per DOF (6,), the largest acceleration (either sign) the actuators give that DOF alone at
    rest at each of ``poses`` (default neutral) while they hold the payload:
    ``min over poses, legs i of (s F_peak - |f0_i|) / |A_ij|`` with the motor forces ``f0 + A a``
    there (:func:`hil.platform.dynamics.force_map`), ``s`` = ``force_share`` (m/s^2, rad/s^2;
    0 where the payload alone needs more). None without an actuator model."""
    if not has_actuator_model(platform):
        return None
    caps = np.full(6, np.inf)
    for pose in poses:
        fm = force_map(platform, np.asarray(pose, float), np.zeros(6))
        room = np.maximum(force_share * platform.actuator.force_peak_N - np.abs(fm.drive_f0_N), 0.0)
        with np.errstate(divide="ignore"):
            caps = np.minimum(caps, np.min(room[:, None] / np.abs(fm.drive_A), axis=0))
    return caps


class LegGuard:
    """The leg constraints of one platform on the steps of a DOF-limited path.

    Parameters
    ----------
    platform : PlatformConfig
        Geometry, stroke and leg limits.
    dof_limits : sequence of 6 (lo, hi, vel, acc)
        The planned DOF limits the path keeps (m, rad, per second and per second squared).
    dt_s : float
        The path's period, s.
    rate_share : float
        Share of the leg velocity limit a leg may move at over a period.
    wall_margin_m : float
        Distance from each stroke end the legs stay at, m.
    brake_share : float
        Share of a leg's best braking it must be able to stop with.
    force_share : float
        Share of the actuators' peak force a step may need (used only on a platform with an
        actuator model, ``model = "rigid_body"``).
    """

    #: DOFs the guard may only slow down (roll, pitch: the tilt coordination's rate limit).
    SLOW_ONLY = [3, 4]
    #: Room left for the linearisation error of the legs over one step, m.
    LINEAR_SLACK_M = 1e-4

    def __init__(self, platform: Any, dof_limits: Sequence[tuple[float, float, float, float]], dt_s: float,
                 rate_share: float, wall_margin_m: float, brake_share: float, force_share: float = 0.8):
        self.platform = platform
        self.dt_s = float(dt_s)
        self.dof_limits = [tuple(float(v) for v in lim) for lim in dof_limits]
        self.cap_m = rate_share * platform.vel_max_mps * self.dt_s
        # the linearised legs may end a few micrometres past the planned wall: plan it this much
        # further in, so that the exact legs keep ``wall_margin_m``
        self.lo_wall_m = platform.len_min_m + wall_margin_m + self.LINEAR_SLACK_M
        self.hi_wall_m = platform.len_max_m - wall_margin_m - self.LINEAR_SLACK_M
        self.brake_share = float(brake_share)
        self._acc = np.array([lim[3] for lim in self.dof_limits])
        self._free = [free_distance_m(lim[2], lim[3], self.dt_s) for lim in self.dof_limits]
        self._brake_acc = self._acc.copy()        # what each DOF can brake a leg with
        self._brake_acc[self.SLOW_ONLY] = 0.0
        # a leg's braking is at least brake_share times the weakest translation's (its unit vector's
        # components add up to at least 1)
        self._a_lo = min(self.brake_share * float(np.min(self._acc[:3])), platform.acc_max_mps2)
        w = 1.0 / (self._acc * self.dt_s * self.dt_s) ** 2     # a DOF's step in units of its acc limit
        self._p2 = 2.0 * np.diag(w)
        self._w = w
        self.solves = 0                    # how often the QP was needed (diagnostics)
        self.force_cuts = 0                # steps whose forces the QP had to keep (diagnostics)
        #: the force the steps may need, N (None: no actuator model, no force rows)
        self.force_max_N = (float(force_share) * platform.actuator.force_peak_N if has_actuator_model(platform)
                            else None)
        # the compiled check's arguments (:func:`guard_check`): the geometry, then the model of the
        # force rows (a placeholder body without an actuator model: the rows are then not made)
        model = (force_map_args(platform, platform.payload, platform.actuator) if self.force_max_N is not None
                 else (platform.platform_joints_m, platform.base_joints_m, platform.neutral_height_m, 0.0, 0.0,
                       np.zeros(3), np.zeros((3, 3)), 0.0, 0.0, 0.0, 1.0, 0.0))
        pj, bj, nh, g, mass, com, inertia, axial, leg_mass, coulomb, v_s, viscous = model
        force_scale = 0.0 if self.force_max_N is None else 1.0 / self.force_max_N
        #: (platform joints, base joints, neutral height, constants, braking accelerations, centre of
        #: mass, inertia): the leading arguments of :func:`guard_check` for this guard
        self.check_args = (np.ascontiguousarray(pj, float), np.ascontiguousarray(bj, float), float(nh),
                           np.array([self.cap_m, self.lo_wall_m, self.hi_wall_m, self._a_lo, self.dt_s,
                                     self.brake_share, platform.acc_max_mps2, force_scale, g, mass, axial, leg_mass,
                                     coulomb, v_s, viscous], float),
                           self._brake_acc.copy(), np.ascontiguousarray(com, float),
                           np.ascontiguousarray(inertia, float))

    def warm_up(self) -> None:
        """Pay the first-call costs now rather than in a run: the compiled checks (loaded from
        their on-disk cache or compiled) and PIQP's dense solver on a QP of this shape."""
        z = np.zeros(6)
        legs = inverse_kinematics(self.platform, z)
        work = self.work()
        guard_check(*self.check_args, z, z, legs, z, *work)
        solver = piqp.DenseSolver()
        solver.settings.verbose = False
        solver.setup(self._p2, z, None, None, leg_jacobian(self.platform, z), -np.ones(6), np.ones(6), -np.ones(6),
                     np.ones(6))
        solver.solve()

    @staticmethod
    def work() -> tuple[np.ndarray, ...]:
        """Fresh output arrays of :func:`guard_check`: ``legs`` (6,), ``jac`` (6, 6), ``up``,
        ``down`` (6,), the force rows ``fm`` (6, 6) and ``fc0`` (6,)."""
        return np.empty(6), np.empty((6, 6)), np.empty(6), np.empty(6), np.empty((6, 6)), np.empty(6)

    def step(self, last, rate_last, legs_last, out) -> tuple[list[float], np.ndarray]:
        """The step from ``last`` (pose, its rate ``rate_last`` and legs ``legs_last``) towards
        ``out`` (the limiter's pose) that keeps the legs' constraints: the pose and its legs
        (``out`` itself when it keeps them). The checks are compiled (:func:`guard_check`), the QP
        is :meth:`solve`."""
        last, rate_last, legs_last, out_a = (np.ascontiguousarray(a, float) for a in (last, rate_last, legs_last, out))
        work = self.work()
        verdict = guard_check(*self.check_args, last, rate_last, legs_last, out_a, *work)
        if verdict == KEEP:
            return out, work[0]
        return self.solve(verdict == SOLVE_FORCES, last, rate_last, legs_last, out_a, *work)

    def solve(self, forces: bool, last: np.ndarray, rate_last: np.ndarray, legs_last: np.ndarray, out: np.ndarray,
              legs: np.ndarray, jac: np.ndarray, up: np.ndarray, down: np.ndarray, fm: np.ndarray,
              fc0: np.ndarray) -> tuple[list[float], np.ndarray]:
        """The QP of a step :func:`guard_check` did not keep (its verdict ``forces``: with the force
        rows ``fc0 + fm d``; its outputs ``legs`` of ``out``, ``jac`` at ``last``, the legs' room
        ``up``, ``down``): the step nearest ``out - last`` that keeps the legs (and the forces),
        with its legs."""
        dl = legs - legs_last
        d = out - last
        force = (fm, fc0) if forces else None
        if force is not None:
            self.force_cuts += 1
        dt, tiny = self.dt_s, 1e-12
        lo, hi = np.empty(6), np.empty(6)           # the limiter's own box, as steps
        for i, (p, v, (p_lo, p_hi, v_max, a), free) in enumerate(zip(last, rate_last, self.dof_limits, self._free)):
            v_lo, v_hi = hard_box(p, v, p_lo, p_hi, v_max, a, a * dt, free, dt)
            lo[i], hi[i] = v_lo * dt, v_hi * dt
        # roll and pitch may be slowed, never sped up or reversed against the limiter's step: the
        # tilt's rate stays below the perception threshold the limiter planned it at
        t = self.SLOW_ONLY
        lo[t], hi[t] = np.maximum(lo[t], np.minimum(d[t], 0.0)), np.minimum(hi[t], np.maximum(d[t], 0.0))
        lo, hi = np.minimum(lo, d), np.maximum(hi, d)       # the limiter's own step is in its box
        x = None
        for rows in ((force, None) if force is not None else (None,)):
            e = dl - jac @ d               # the legs' second-order part, at the limiter's step
            b_lo, b_hi = lo, hi
            if rows is None:
                g, g_lo, g_hi = jac, -down, up
            else:                          # and the forces: -1 <= c0 + M x <= 1 (exact in x)
                g = np.vstack([jac, rows[0]])
                g_lo = np.concatenate([-down, -1.0 - rows[1]])
                g_hi = np.concatenate([up, 1.0 - rows[1]])
                # each DOF's acceleration only cut, between none (the step v dt) and the
                # limiter's: no DOF moves that the path does not move, to relieve a leg
                coast = np.asarray(rate_last, float) * dt
                b_lo = np.maximum(lo, np.minimum(coast, d))
                b_hi = np.minimum(hi, np.maximum(coast, d))
            zero = np.zeros(g.shape[0] - 6)
            for _ in range(3):             # linearised again at each solution (a few µm per pass)
                solver = piqp.DenseSolver()
                solver.settings.verbose = False
                solver.setup(self._p2, -2.0 * self._w * d, None, None, g, g_lo - np.concatenate([e, zero]),
                             g_hi - np.concatenate([e, zero]), b_lo - tiny, b_hi + tiny)
                self.solves += 1
                if solver.solve() != piqp.PIQP_SOLVED:
                    x = None
                    break
                x = np.clip(np.asarray(solver.result.x), b_lo, b_hi)
                dlx = inverse_kinematics(self.platform, (np.array(last) + x).tolist()) - legs_last
                if np.all(dlx <= up + 1e-9) and np.all(-dlx <= down + 1e-9):
                    break
                e = dlx - jac @ x
            if x is not None:
                break
        if x is None:                      # brake every DOF as hard as it may, towards rest
            x = np.array([v * dt - math.copysign(min(abs(v) * dt, a * dt * dt), v)
                          for v, (_, _, _, a) in zip(rate_last, self.dof_limits)])
            x = np.clip(x, lo, hi)
        pose = (np.array(last) + x).tolist()
        legs = inverse_kinematics(self.platform, pose)
        for _ in range(2):            # the linearised rate a hair over the cap: shorten by that hair
            fastest = float(np.max(np.abs(legs - legs_last)))
            if fastest <= self.cap_m:
                break
            x = x * (self.cap_m / fastest * (1.0 - 1e-9))
            pose = (np.array(last) + x).tolist()
            legs = inverse_kinematics(self.platform, pose)
        return pose, legs



@njit(cache=True, nogil=True)
def _stops_anyway(legs, legs_last, cap, lo_wall, hi_wall, a_lo, dt) -> bool:
    """Whether every leg's step is within ``cap`` and stops before its wall even at ``a_lo``, the
    least braking any leg has (then the Jacobian's bounds hold too: ``safe_speed`` grows with the
    braking)."""
    for j in range(6):
        d = legs[j] - legs_last[j]
        if abs(d) > cap:
            return False
        room = hi_wall - legs_last[j] if d > 0.0 else legs_last[j] - lo_wall
        if room < free_distance_m(abs(d) / dt, a_lo, dt):
            return False
    return True


@njit(cache=True, nogil=True)
def _leg_bounds_into(jac, legs_last, brake_acc, share, acc_leg, cap, lo_wall, hi_wall, dt, up, down) -> None:
    """How far each leg may move out (``up``) and in (``down``) this period, m (≥ 0): the cap, and the distance a leg at
    ``share`` of its best braking ``Σ_i |J_ji| a_i`` (at most ``acc_leg``) still stops from."""
    for j in range(6):
        a_b = 0.0
        for i in range(6):
            a_b += abs(jac[j, i]) * brake_acc[i]
        a_b = min(share * a_b, acc_leg)
        up[j] = min(cap, safe_speed(hi_wall - legs_last[j], a_b, dt) * dt)
        down[j] = min(cap, safe_speed(legs_last[j] - lo_wall, a_b, dt) * dt)


#: :func:`guard_check`'s verdicts: the limiter's step keeps the legs (and the forces) ...
KEEP = 0
#: ... the QP must make it keep the legs ...
SOLVE = 1
#: ... the QP must make it keep the legs and the forces (the force rows bind).
SOLVE_FORCES = 2


@njit(cache=True, nogil=True)
def guard_check(platform_joints, base_joints, neutral_height_m, c, brake_acc, com_m, inertia_kgm2, last, rate_last,
                legs_last, out, legs, jac, up, down, fm, fc0) -> int:
    """The checks of :meth:`LegGuard.step` on the limiter's pose ``out`` from ``last`` (its rate
    ``rate_last``, legs ``legs_last``): :data:`KEEP`, :data:`SOLVE` or :data:`SOLVE_FORCES`.

    ``c`` holds the guard's constants (:attr:`LegGuard.check_args`: cap, walls, least braking,
    period, brake share, leg acceleration limit, 1 / the force the steps may need (0: no force
    rows), then the model of :func:`hil.platform.dynamics.force_map_into`). Writes ``legs`` (of
    ``out``) and, where they were needed, the force rows in shares of that force ``fc0 + fm d``
    (the DOF acceleration ``(d / dt - v) / dt`` of a step ``d``, through the inverse dynamics at
    ``last`` and ``rate_last``), the leg Jacobian ``jac`` at ``last`` and the legs' room this
    period ``up``, ``down`` (:func:`_leg_bounds_into`). A step is kept when the forces do not bind
    and either every leg stops before its wall even at the least braking
    (:func:`_stops_anyway`) or the legs' moves are within their room."""
    cap, lo_wall, hi_wall, a_lo, dt, share, acc_leg, force_scale = c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]
    leg_lengths_into(platform_joints, base_joints, neutral_height_m, out.reshape(1, 6), legs.reshape(1, 6))
    d = out - last
    force = False
    if force_scale != 0.0:
        leg_f0, leg_a, drive_f0 = np.empty(6), np.empty((6, 6)), np.empty(6)
        force_map_into(platform_joints, base_joints, neutral_height_m, c[8], c[9], com_m, inertia_kgm2, c[10], c[11],
                       c[12], c[13], c[14], last, rate_last, leg_f0, leg_a, drive_f0, fm)
        fc0[:] = (drive_f0 - fm @ rate_last / dt) * force_scale
        fm *= force_scale / (dt * dt)
        f = fc0 + fm @ d
        worst, nan = 0.0, False        # np.max(np.abs(f)) > 1: a NaN force is never "> 1"
        for i in range(6):
            a = abs(f[i])
            nan = nan or a != a
            worst = max(worst, a)
        force = not nan and worst > 1.0
    if not force and _stops_anyway(legs, legs_last, cap, lo_wall, hi_wall, a_lo, dt):
        return KEEP
    leg_jacobian_into(platform_joints, base_joints, neutral_height_m, last.reshape(1, 6), jac.reshape(1, 6, 6))
    _leg_bounds_into(jac, legs_last, brake_acc, share, acc_leg, cap, lo_wall, hi_wall, dt, up, down)
    if force:
        return SOLVE_FORCES
    for j in range(6):
        dl = legs[j] - legs_last[j]
        if not (dl <= up[j] and -dl <= down[j]):
            return SOLVE
    return KEEP
