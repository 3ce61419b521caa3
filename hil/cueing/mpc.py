"""MPC motion cueing on PIQP (DESIGN.md §3.4, seed §2.7): vehicle motion in, platform setpoint out.

Data flow of one :meth:`MpcCueing.step` (every ``dt_s``)::

    vehicle motion ──► references.predict_inputs ──► ReferenceModel.outputs ──► y_ref (N, 6)
    plant state x, previous input ──────────────┐                                │
                                                 ▼                                ▼
                      mpc_qp.qp_vectors (c, b, h_l, h_u) ──► PIQP update + solve ──► status?
                      SOLVED: u_0 ──► x_next = A_dt x + B_dt u_0 ──► limit check ──► setpoint
                      otherwise / check fails: fallback (tail of last plan, else braking)

PIQP is set up once per run; each step only the vectors ``c``, ``b``, ``h_l``, ``h_u`` change
(``SparseSolver.update``), and the status is checked every step. PIQP 0.7's Python interface has no
warm start (``setup``/``update``/``solve`` only; an interior-point method gains little from one):
the previous plan serves as the fallback instead.

The plant (:mod:`hil.cueing.mpc_model`) is the linear vestibular model of the driver on the
platform plus tilt-coordination and position/velocity/Euler-angle monitoring states; the QP
(:mod:`hil.cueing.mpc_qp`) is sparse multiple shooting over a non-uniform grid, set up once.
The platform is assumed to follow the setpoints: the plant state advances with the applied input.

Fallback (documented contract, never a setpoint outside a limit): when PIQP does not return
``PIQP_SOLVED`` or its first move fails the limit check, the next input of the last accepted plan
is used if it still passes the check; otherwise a braking/wash-back input (velocity to zero at the
acceleration limits, Euler rates towards slow wash-back within the rate and angular-acceleration
limits). The status is ``"fallback:<reason>"``; :attr:`MpcCueing.status_counts` counts every status.
A NaN vehicle motion is replaced by the last valid one (status ``"fallback:nan"``).
"""

from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, Mapping, Sequence

import numpy as np
import piqp

from hil.config import check_range, from_dict
from hil.cueing import mpc_model as M
from hil.cueing import mpc_qp as Q
from hil.cueing import references as R
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.errors import ConfigError
from hil.perception import VestibularParams

__all__ = ["MpcParams", "MpcCueing", "create", "LIMIT_TOL"]

#: Tolerance of the limit check (SI units of each limit).
LIMIT_TOL = 1e-7
#: Hard node-1 limits are this far inside the envelope, so solver tolerances cannot cross it.
_HARD_INSET = 1e-4

_STATUS_NAMES = {getattr(piqp, n): n for n in dir(piqp) if n.startswith("PIQP_")}

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class MpcParams:
    """Parameters of the MPC cueing algorithm (``[cueing.mpc]``), SI units.

    Weights are per unit of the signal squared, time-weighted by stage length (see
    :mod:`hil.cueing.mpc_qp`). Order of 3-tuples: x, y, z or roll, pitch, yaw.
    """

    #: Horizon grid as (number of stages, stage length s); the first stage must be ``dt_s`` long
    #: and every stage a multiple of it. Default 10 x 10 ms + 10 x 50 ms + 10 x 200 ms = 2.6 s.
    grid: tuple[tuple[int, float], ...] = ((10, 0.01), (10, 0.05), (10, 0.2))
    #: Discretisation of every stage: exact zero-order hold or forward Euler.
    discretisation: Literal["zoh", "euler"] = "zoh"
    #: Reference method (seed §2.2).
    reference: Literal["hold", "bicycle_hold", "bicycle_ramp", "oracle"] = "hold"
    #: Tracking weights on felt angular rate error, 1/(rad/s)^2.
    q_rate: Vec3 = (3000.0, 3000.0, 20.0)
    #: Tracking weights on felt specific force error, 1/(m/s^2)^2.
    q_force: Vec3 = (1.0, 1.0, 1.0)
    #: Input weights: translational acceleration 1/(m/s^2)^2, rotation rate and tilt rate 1/(rad/s)^2.
    s_acc: Vec3 = (1e-3, 1e-3, 1e-3)
    s_rot: Vec3 = (1e-3, 1e-3, 1e-3)
    s_tilt: tuple[float, float] = (1e-3, 1e-3)
    #: Input-change weights (same units per change).
    r_acc: Vec3 = (1e-3, 1e-3, 1e-3)
    r_rot: Vec3 = (1e-2, 1e-2, 1e-2)
    r_tilt: tuple[float, float] = (30.0, 30.0)
    #: Wash-back weights: position 1/m^2, velocity 1/(m/s)^2, rotation-cue angle 1/rad^2, tilt 1/rad^2.
    w_pos: Vec3 = (2.0, 2.0, 2.0)
    w_vel: Vec3 = (0.5, 0.5, 0.5)
    w_ang: Vec3 = (2.0, 2.0, 2.0)
    w_tilt: tuple[float, float] = (0.0, 0.0)
    #: Soft-limit slack weights (L1 per unit, L2 per unit squared).
    slack_l1: float = 1e3
    slack_l2: float = 1e5
    #: Tilt-coordination rate limit, rad/s: 2.3 deg/s, below the ~3 deg/s tilt-rate threshold with margin
    #: (a reversing tilt rate then stays sub-threshold in the roll canal, 3.0 deg/s).
    tilt_rate_max_radps: float = math.radians(2.3)
    #: Soft limits on position, velocity and angles sit this fraction inside the envelope.
    envelope_margin: float = 0.05
    #: Soft (all nodes) and hard (node 1) margins of the linearised leg-length limits, m.
    leg_margin_soft_m: float = 0.02
    leg_margin_hard_m: float = 0.005
    #: PIQP settings.
    eps_abs: float = 1e-6
    eps_rel: float = 1e-7
    max_iter: int = 100
    #: Vestibular model of the plant and the references.
    vestibular: VestibularParams = field(default_factory=VestibularParams)

    def __post_init__(self) -> None:
        if len(self.grid) == 0:
            raise ValueError("grid: expected at least one (count, stage length) pair, found none")
        for i, (count, h) in enumerate(self.grid):
            if count <= 0:
                raise ValueError(f"grid[{i}]: expected a stage count > 0, found {count}")
            check_range(f"grid[{i}] stage length", h, 0.0, 10.0, lo_open=True, unit="s")
        for name in ("q_rate", "q_force", "s_acc", "s_rot", "s_tilt", "r_acc", "r_rot", "r_tilt",
                     "w_pos", "w_vel", "w_ang", "w_tilt"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0)
        check_range("slack_l1", self.slack_l1, 0.0)
        check_range("slack_l2", self.slack_l2, 0.0, lo_open=True)
        check_range("tilt_rate_max_radps", self.tilt_rate_max_radps, 0.0, 1.0, lo_open=True, unit="rad/s")
        check_range("envelope_margin", self.envelope_margin, 0.0, 0.5, hi_open=True)
        check_range("leg_margin_soft_m", self.leg_margin_soft_m, 0.0, 0.5, unit="m")
        check_range("leg_margin_hard_m", self.leg_margin_hard_m, 0.0, 0.5, unit="m")
        check_range("eps_abs", self.eps_abs, 0.0, 1.0, lo_open=True)
        check_range("eps_rel", self.eps_rel, 0.0, 1.0)
        if self.max_iter < 1:
            raise ValueError(f"max_iter: expected >= 1, found {self.max_iter}")

    def stage_lengths(self) -> np.ndarray:
        """(N,) stage lengths, s."""
        return np.concatenate([np.full(c, h) for c, h in self.grid])

    @staticmethod
    def from_dict(data: Mapping | None, *, key: str = "cueing.mpc", file: str | None = None) -> "MpcParams":
        return from_dict(MpcParams, data, key=key, file=file)


def create(params: Mapping | MpcParams | None, platform=None, dt_s: float = 0.01, *,
           file: str | None = None) -> "MpcCueing":
    """Factory of the registry: ``params`` is the ``[cueing.mpc]`` table (or an :class:`MpcParams`)."""
    p = params if isinstance(params, MpcParams) else MpcParams.from_dict(params, file=file)
    if platform is None:
        from hil.kinematics import load_platform
        platform = load_platform()
    return MpcCueing(p, platform, dt_s, file=file)


class MpcCueing:
    """MPC cueing algorithm; owns the plant state, the reference state and the PIQP solver.

    Attributes
    ----------
    status_counts : Counter of setpoint statuses (``"ok"``, ``"fallback:<reason>"``).
    fallback_kinds : Counter of fallbacks used (``"tail"``, ``"brake"``).
    last_qp_time_s : wall time of the last PIQP solve alone, s.
    last_z, last_c : solution and linear cost of the last QP (for cross-checks).
    last_vectors : ``(c, b, h_l, h_u)`` of the last QP; last_constant : its cost constant.
    """

    name = "mpc"

    def __init__(self, params: MpcParams, platform, dt_s: float = 0.01, *, file: str | None = None):
        key = "cueing.mpc"
        check_range_cfg = _cfg_checker(file, key)
        check_range_cfg("dt_s", dt_s, 1e-4, 1.0)
        self.params = params
        self.platform = platform
        self.dt_s = float(dt_s)
        h = params.stage_lengths()
        ratio = h / self.dt_s
        if abs(h[0] - self.dt_s) > 1e-9 * self.dt_s:
            raise ConfigError(f"first stage must last dt_s = {self.dt_s} s, found {h[0]} s",
                              file=file, key=f"{key}.grid")
        if np.any(np.abs(ratio - np.rint(ratio)) > 1e-6):
            raise ConfigError(f"every stage length must be a multiple of dt_s = {self.dt_s} s, found "
                              f"{sorted(set(h.tolist()))}", file=file, key=f"{key}.grid")
        self.h_s = np.rint(ratio) * self.dt_s
        self.horizon_s = float(self.h_s.sum())
        self.plant = M.build_plant(params.vestibular)
        self.g_mps2 = params.vestibular.g_mps2
        self._limits, self._u_lo, self._u_hi = _limits(params, platform, file, key)
        self._rate_step = np.asarray(self._limits.rate_step_max) * self.dt_s

        disc = params.discretisation
        cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        stages = []
        for hk in self.h_s:
            kk = round(float(hk), 12)
            if kk not in cache:
                cache[kk] = M.discretise(self.plant.a, self.plant.b, float(hk), disc)
            stages.append(cache[kk])
        self._a_dt, self._b_dt = stages[0]
        self.qp = Q.build_qp(stages, self.h_s, self.plant.c, _weights(params), self._limits)
        self.ref_model = R.ReferenceModel(self.plant, self.h_s, self.dt_s, disc)
        self._solver = piqp.SparseSolver()
        s = self._solver.settings
        s.eps_abs = params.eps_abs
        s.eps_rel = params.eps_rel
        s.max_iter = params.max_iter
        s.compute_timings = False
        s.verbose = False
        c, b, h_l, h_u = Q.qp_vectors(self.qp, np.zeros(M.NX), np.zeros((len(self.h_s), M.NY)),
                                      np.zeros(M.NU))
        self._solver.setup(self.qp.P, c, self.qp.A, b, self.qp.G, h_l, h_u, self.qp.x_l, self.qp.x_u)
        self._leg_j = np.asarray(self._limits.leg_e)
        self.status_counts: Counter[str] = Counter()
        self.fallback_kinds: Counter[str] = Counter()
        self._injected_status = None
        self.reset()

    def inject_solver_status(self, status_name: str) -> None:
        """Fault injection (hil.faults): the next step's QP reports ``piqp.<status_name>``.

        The step then takes the documented fallback exactly as for a real non-solved status.
        """
        status = getattr(piqp, status_name, None)
        if status is None or status == piqp.PIQP_SOLVED:
            raise ValueError(f"inject_solver_status: expected a non-solved piqp.PIQP_* name, found {status_name!r}")
        self._injected_status = status

    # ------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Neutral pose, all states zero, no plan; counters kept (use a new object to clear them)."""
        self.x = np.zeros(M.NX)
        self.u_prev = np.zeros(M.NU)
        self.ref_model.reset()
        self._last_valid: VehicleMotion | None = None
        self._previous: VehicleMotion | None = None
        self._plan: np.ndarray | None = None          # (N, 8) inputs of the last accepted plan
        self._plan_age = 0                            # periods since that plan was computed
        self.last_qp_time_s = 0.0
        self.last_z: np.ndarray | None = None
        self.last_c: np.ndarray | None = None
        self.last_vectors: tuple | None = None
        self.last_constant = 0.0
        self.last_status = None

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None
             ) -> PlatformSetpoint:
        """One cueing period (see the module docstring); returns the setpoint for ``t + dt_s``."""
        t_start = time.perf_counter()
        reasons: list[str] = []
        if R.motion_is_finite(motion):
            self._last_valid = motion
        else:
            reasons.append("nan")
            motion = self._last_valid if self._last_valid is not None else VehicleMotion.at_rest(self.g_mps2)
        p = self.params
        inputs = R.predict_inputs(p.reference, motion, self.h_s, self.dt_s, self.g_mps2,
                                  preview=preview, previous=self._previous)
        y_ref = self.ref_model.outputs(inputs)
        c, b, h_l, h_u = Q.qp_vectors(self.qp, self.x, y_ref, self.u_prev)
        self._solver.update(c=c, b=b, h_l=h_l, h_u=h_u)
        t_qp = time.perf_counter()
        status = self._solver.solve()
        if self._injected_status is not None:
            status, self._injected_status = self._injected_status, None
        self.last_qp_time_s = time.perf_counter() - t_qp
        self.last_status = status
        self.last_c = c
        self.last_vectors = (c, b, h_l, h_u)
        self.last_constant = Q.objective_constant(self.qp, y_ref, self.u_prev)
        u = None
        if status == piqp.PIQP_SOLVED:
            z = np.array(self._solver.result.x)
            self.last_z = z
            plan = z[self.qp.iu(0):self.qp.iu(0) + len(self.h_s) * M.NU].reshape(-1, M.NU)
            cand = np.clip(plan[0], self._u_lo, self._u_hi)
            problem = self._check(cand)
            if problem is None:
                u = cand
                self._plan, self._plan_age = plan, 0
            else:
                reasons.append(f"limit-{problem}")
        else:
            self.last_z = None
            reasons.append("solver-" + _STATUS_NAMES.get(status, str(status)).removeprefix("PIQP_").lower())
        if u is None:
            u = self._fallback()
        setpoint = self._apply(u)
        self.ref_model.advance(R.vestibular_input(motion, self.g_mps2))
        self._previous = motion
        setpoint.status = "ok" if not reasons else "fallback:" + ",".join(reasons)
        self.status_counts[setpoint.status] += 1
        setpoint.solve_time_s = time.perf_counter() - t_start
        return setpoint

    # ------------------------------------------------------------------------------------------
    def _next_state(self, u: np.ndarray) -> np.ndarray:
        return self._a_dt @ self.x + self._b_dt @ u

    def _setpoint_of(self, u: np.ndarray, x_next: np.ndarray) -> PlatformSetpoint:
        w = M.total_rates(u)
        pose = np.concatenate([x_next[M.POS], x_next[M.ANG]])
        rate = np.concatenate([x_next[M.VEL], w])
        accel = np.concatenate([u[M.U_ACC], (w - M.total_rates(self.u_prev)) / self.dt_s])
        return PlatformSetpoint(pose, rate, accel)

    def _check(self, u: np.ndarray) -> str | None:
        """Name of the first limit the input ``u`` would violate at the next node, or None."""
        sp = self._setpoint_of(u, self._next_state(u))
        return setpoint_violation(self.platform, sp, u[M.U_TILT], self.params.tilt_rate_max_radps)

    def _apply(self, u: np.ndarray) -> PlatformSetpoint:
        x_next = self._next_state(u)
        sp = self._setpoint_of(u, x_next)
        self.x = x_next
        self.u_prev = u.copy()
        self._plan_age += 1
        return sp

    def _fallback(self) -> np.ndarray:
        """The tail of the last accepted plan if it passes the limit check, else braking."""
        if self._plan is not None:
            starts = R.stage_start_ticks(self.h_s, self.dt_s)
            if self._plan_age <= starts[-1] + round(self.h_s[-1] / self.dt_s) - 1:
                j = int(np.searchsorted(starts, self._plan_age, side="right") - 1)
                u = np.clip(self._plan[j], self._u_lo, self._u_hi)
                if self._check(u) is None:
                    self.fallback_kinds["tail"] += 1
                    return u
        self.fallback_kinds["brake"] += 1
        return self._brake()

    def _brake(self) -> np.ndarray:
        """Braking/wash-back input: stop translational motion at the acceleration limits, drive
        the Euler rates towards a slow return to neutral within the rate and angular-acceleration
        limits, tilt back at most at the tilt-rate limit."""
        x, dt = self.x, self.dt_s
        u = np.zeros(M.NU)
        v_target = np.clip(-0.5 * x[M.POS], -0.05, 0.05)
        u[M.U_ACC] = np.clip((v_target - x[M.VEL]) / dt, self._u_lo[M.U_ACC], self._u_hi[M.U_ACC])
        tilt_max = self.params.tilt_rate_max_radps
        u[M.U_TILT] = np.clip(-0.5 * x[M.TILT], -tilt_max, tilt_max)
        rot_angle = x[M.ANG].copy()
        rot_angle[:2] -= x[M.TILT]
        w_prev = M.total_rates(self.u_prev)
        w_target = np.clip(-0.5 * rot_angle, -math.radians(2.0), math.radians(2.0))
        w_target[:2] += u[M.U_TILT]
        w = w_prev + np.clip(w_target - w_prev, -self._rate_step, self._rate_step)
        rot = w.copy()
        rot[:2] -= u[M.U_TILT]
        u[M.U_ROT] = np.clip(rot, self._u_lo[M.U_ROT], self._u_hi[M.U_ROT])
        return u


def setpoint_violation(platform, sp: PlatformSetpoint, tilt_rate_radps: np.ndarray,
                       tilt_rate_max_radps: float, tol: float = LIMIT_TOL) -> str | None:
    """Name of the first platform limit ``sp`` violates (pose, rate, accel, tilt rate, legs) or None."""
    from hil.kinematics import inverse_kinematics

    if not (np.all(np.isfinite(sp.pose)) and np.all(np.isfinite(sp.rate)) and np.all(np.isfinite(sp.accel))):
        return "nonfinite"
    if np.any(sp.pose < platform.pos_min - tol) or np.any(sp.pose > platform.pos_max + tol):
        return "pose"
    if np.any(np.abs(sp.rate) > platform.vel_max + tol):
        return "rate"
    if np.any(sp.accel < platform.acc_min - tol) or np.any(sp.accel > platform.acc_max + tol):
        return "accel"
    if np.any(np.abs(tilt_rate_radps) > tilt_rate_max_radps + tol):
        return "tilt_rate"
    legs = inverse_kinematics(platform, sp.pose)
    if np.any(legs < platform.len_min_m - tol) or np.any(legs > platform.len_max_m + tol):
        return "legs"
    return None


# ----------------------------------------------------------------------------------------------
def _cfg_checker(file, key):
    def check(name, value, lo=None, hi=None):
        try:
            check_range(name, value, lo, hi)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
    return check


def _weights(p: MpcParams) -> Q.QpWeights:
    w_e = np.zeros((11, M.NX))
    w_e[0:3, M.POS] = np.eye(3)
    w_e[3:6, M.VEL] = np.eye(3)
    w_e[6:9, M.ANG] = np.eye(3)
    w_e[6, M.TILT.start] = -1.0          # rotation-cue part of roll = roll - roll tilt
    w_e[7, M.TILT.start + 1] = -1.0
    w_e[9:11, M.TILT] = np.eye(2)
    w = np.concatenate([p.w_pos, p.w_vel, p.w_ang, p.w_tilt])
    return Q.QpWeights(q=np.concatenate([p.q_rate, p.q_force]), w_e=w_e, w=w,
                       s=np.concatenate([p.s_acc, p.s_rot, p.s_tilt]),
                       r=np.concatenate([p.r_acc, p.r_rot, p.r_tilt]),
                       slack_l1=p.slack_l1, slack_l2=p.slack_l2)


def _limits(p: MpcParams, platform, file, key) -> tuple[Q.QpLimits, np.ndarray, np.ndarray]:
    """QP limits from the platform envelope; raise ConfigError when neutral would be infeasible."""
    from hil.kinematics import inverse_kinematics, leg_jacobian

    pos_min, pos_max = np.asarray(platform.pos_min, float), np.asarray(platform.pos_max, float)
    vel_max = np.asarray(platform.vel_max, float)
    acc_min, acc_max = np.asarray(platform.acc_min, float), np.asarray(platform.acc_max, float)
    src = getattr(platform, "source", None) or file
    for i in range(6):
        if not (pos_min[i] + _HARD_INSET < 0.0 < pos_max[i] - _HARD_INSET):
            raise ConfigError(f"neutral pose is outside the envelope in DOF {i}: [{pos_min[i]}, {pos_max[i]}]",
                              file=src, key="envelope.pos_min/pos_max")
        if not vel_max[i] > 0.0:
            raise ConfigError(f"velocity limit of DOF {i} must be > 0, found {vel_max[i]}", file=src,
                              key="envelope.vel_max")
        if not (acc_min[i] < 0.0 < acc_max[i]):
            raise ConfigError(f"acceleration limits of DOF {i} must bracket 0, found [{acc_min[i]}, {acc_max[i]}]",
                              file=src, key="envelope.acc_min/acc_max")
    tilt = p.tilt_rate_max_radps
    if not tilt < min(vel_max[3], vel_max[4]):
        raise ConfigError(f"expected < the roll/pitch rate limits {vel_max[3]:.4g}, {vel_max[4]:.4g} rad/s, "
                          f"found {tilt}", file=file, key=f"{key}.tilt_rate_max_radps")
    u_lo = np.concatenate([acc_min[:3], -(vel_max[3:5] - tilt), [-vel_max[5]], [-tilt, -tilt]])
    u_hi = -u_lo
    u_hi[:3] = acc_max[:3]
    neutral = np.zeros(6)
    l0 = inverse_kinematics(platform, neutral)
    j = leg_jacobian(platform, neutral)
    for name, m in (("leg_margin_soft_m", p.leg_margin_soft_m), ("leg_margin_hard_m", p.leg_margin_hard_m)):
        if not (np.all(platform.len_min_m + m < l0) and np.all(l0 < platform.len_max_m - m)):
            raise ConfigError(f"neutral legs {l0.min():.4f}..{l0.max():.4f} m are not inside the stroke "
                              f"[{platform.len_min_m}, {platform.len_max_m}] m shrunk by {m} m",
                              file=file, key=f"{key}.{name}")
    leg_e = np.zeros((6, M.NX))
    leg_e[:, M.POS] = j[:, :3]
    leg_e[:, M.ANG] = j[:, 3:]
    shrink = 1.0 - p.envelope_margin
    soft_e = np.zeros((15, M.NX))
    soft_e[0:3, M.POS] = np.eye(3)
    soft_e[3:6, M.VEL] = np.eye(3)
    soft_e[6:9, M.ANG] = np.eye(3)
    soft_e[9:15] = leg_e
    ms = p.leg_margin_soft_m
    soft_lo = np.concatenate([pos_min[:3] * shrink, -vel_max[:3] * shrink, pos_min[3:] * shrink,
                              platform.len_min_m + ms - l0])
    soft_hi = np.concatenate([pos_max[:3] * shrink, vel_max[:3] * shrink, pos_max[3:] * shrink,
                              platform.len_max_m - ms - l0])
    node1_lo = np.full(M.NX, -np.inf)
    node1_hi = np.full(M.NX, np.inf)
    node1_lo[M.POS], node1_hi[M.POS] = pos_min[:3] + _HARD_INSET, pos_max[:3] - _HARD_INSET
    node1_lo[M.VEL], node1_hi[M.VEL] = -vel_max[:3] + _HARD_INSET, vel_max[:3] - _HARD_INSET
    node1_lo[M.ANG], node1_hi[M.ANG] = pos_min[3:] + _HARD_INSET, pos_max[3:] - _HARD_INSET
    mh = p.leg_margin_hard_m
    rate_step = 0.999 * np.minimum(-acc_min[3:], acc_max[3:])   # inset: solver tolerance
    limits = Q.QpLimits(u_lo=u_lo, u_hi=u_hi, node1_lo=node1_lo, node1_hi=node1_hi, soft_e=soft_e,
                        soft_lo=soft_lo, soft_hi=soft_hi, leg_e=leg_e,
                        leg_lo=platform.len_min_m + mh - l0, leg_hi=platform.len_max_m - mh - l0,
                        rate_step_max=rate_step)
    return limits, u_lo, u_hi
