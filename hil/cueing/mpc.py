"""MPC motion cueing on PIQP (Augusto & Loureiro, *Motion Cueing in the Chalmers Driving Simulator: an MPC approach*, Chalmers, 2009, §2.7): vehicle motion in, platform setpoint out.

Data flow of one :meth:`MpcCueing.step` (every ``dt_s``)::

    vehicle motion ──► references.predict_inputs ──► ReferenceModel.outputs ──► y_ref (N, 6)
    plant state x, previous input, leg budgets ─┐                                │
                                                 ▼                                ▼
              per axis group: hot start on the last active set ──► verified optimum?
                              no: mpc_qp.qp_vectors (c, b, h_l, h_u) ──► PIQP update + solve ──► status?
              all SOLVED: u_0 ──► x_next = A_dt x + B_dt u_0 ──► limit check ──► setpoint
              otherwise / check fails: fallback (tail of last plan, else braking)

The plant (:mod:`hil.cueing.mpc_model`) is the linear vestibular model of the driver on the
platform plus tilt-coordination and position/velocity/Euler-angle monitoring states. It separates
exactly into independent axis groups (longitudinal: surge + pitch; lateral: sway + roll; heave
and yaw, independent too but small enough to share one QP), so the MPC solves three small QPs
(:mod:`hil.cueing.mpc_qp`, sparse multiple shooting over the same
non-uniform grid) instead of one large one: the same optimum where the groups do not compete,
and a fraction of the cost (a sparse LDL factorisation grows with the square of the coupled block
size). PIQP is set up once per group; each step only the vectors ``c``, ``b``, ``h_l``, ``h_u`` change
(``SparseSolver.update``), and every status is checked every step. PIQP 0.7's Python interface
has no warm start (``setup``/``update``/``solve`` only; an interior-point method gains little from
one). The warm start is the **active-set hot start** in front of it (:mod:`hil.cueing.mpc_active`,
``hot_start``): each group QP is first solved on the active set of the last period and accepted
only if that solution passes the QP's optimality conditions, so it is the exact optimum; when it
does not, PIQP solves the QP and its duals give the next guess. ``solver_counts`` counts both.

**Leg strokes** are what couples the groups: leg ``i``'s linearised length change is the sum of
each group's part, ``J_i,g · pose_g``. Each group gets a stroke *budget* per leg and node, and the
budgets add up to the usable stroke (soft limit: stroke minus ``leg_margin_soft_m``), so plans
that keep to their budgets keep every leg inside its limits together. The budgets follow demand:
every step, each group's budget is what its part of the previous plan uses at that (time-shifted)
node plus an equal share of the stroke that plan left unused (or minus an equal share of what it
overshot); a group that needs more stroke takes the free stroke within a few periods. The exact
nonlinear leg lengths of the first move are checked after the solve (fallback on violation).

**Actuator forces** (a platform with an actuator model, ``[platform] model = "rigid_body"``): every
stage's DOF accelerations (the translational inputs, the change of the total Euler rates over the
stage) need motor forces, ``F = f0 + A a`` at the current pose and rates
(:func:`hil.platform.dynamics.force_map`: Newton-Euler of the payload, the cylinders' reflected
inertia and friction). Each group's QP has soft force rows on its part ``A_g a_g`` with the
matrix at neutral (``A_0``, so that the QP's matrices stay fixed); the bounds carry the rest,
each period: ``+-force_share`` of the peak force less ``f0`` and less ``(A - A_0) a`` of the last
plan's (time-shifted) accelerations, split between the groups as the leg budgets are (each
group's own part of the last plan plus an equal share of what is left; an overshoot is taken
from the groups that push that way, in proportion to their push, so that heave is not made to unload a leg that
surge overloads: :func:`hil.cueing.mpc_bounds.force_row_bounds`). So the rows bound the
forces linearised at the current pose, exactly for the last plan's accelerations and to first
order around them. Without an actuator model the QPs have no force rows.

**Sickness term** (``sickness_weight`` > 0; off by default): each group's QP also penalises the
subjective-vertical conflict of the driver on the platform, the 6-DOF SVC model of
:mod:`hil.sickness` linearised about rest (:class:`hil.cueing.mpc_model.SvcTerm`): its states
are appended to the group's, its conflict axis to the group's outputs with reference 0, so the
QP's matrices stay fixed (PIQP's set-up and the hot start's factorisations as without it). Every
period the nonlinear model is advanced on the applied setpoint's head motion; its state (less
rest) starts the prediction (``docs/metrics.md`` "The MPC's sickness term").

The platform is assumed to follow the setpoints: the plant state advances with the applied input.

Fallback (documented contract, never a setpoint outside a limit): when PIQP does not return
``PIQP_SOLVED`` or its first move fails the limit check, the next input of the last accepted plan
is used if it still passes the check; otherwise a braking/wash-back input (velocity to zero at the
acceleration limits, Euler rates towards slow wash-back within the rate and angular-acceleration
limits). The check keeps every DOF, and the legs of the pose where full braking stops, inside the
limits (the legs: the stroke less the node's clamp, :data:`hil.cueing.base.NODE_MARGIN_M`), so the
brake always has room. The status is ``"fallback:<reason>"``; :attr:`MpcCueing.status_counts` counts every status.
Any group's non-solved status is a failed step. A NaN vehicle motion is replaced by the last valid
one (status ``"fallback:nan"``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field, replace
from typing import Mapping, Sequence

import numpy as np
import piqp
import scipy.linalg

from hil.cueing import mpc_model
from hil.cueing import mpc_qp
from hil.cueing.mpc_active import ActiveSetQp
from hil.cueing.mpc_bounds import dead_zone_rates, felt_bounds, force_row_bounds, leg_row_bounds
from hil.cueing.mpc_params import MpcParams, PlatformLimits, cfg_checker, platform_limits, qp_weights
from hil.cueing import references
from hil.cueing.base import NODE_MARGIN_M, PlatformSetpoint, VehicleMotion
from hil import perception, sickness
from hil.errors import ConfigError
from hil.platform.dynamics import force_map
from hil.platform.kinematics import inverse_kinematics

__all__ = ["MpcParams", "MpcCueing", "check_params", "create", "new_solver", "setpoint_violation", "LIMIT_TOL"]

#: Tolerance of the limit check (SI units of each limit).
LIMIT_TOL = 1e-7

_STATUS_NAMES = {getattr(piqp, n): n for n in dir(piqp) if n.startswith("PIQP_")}



def check_params(params: Mapping | None, *, file: str | None = None) -> None:
    """Check ``[cueing.mpc]`` as :func:`create` would without a platform or a period (their
    checks, the envelope's and the grid's first stage, come when the MPC is built): a
    :class:`~hil.errors.ConfigError` naming the key."""
    MpcParams.from_dict(params, file=file)


def create(params: Mapping | MpcParams | None, platform=None, dt_s: float = 0.01, *,
           file: str | None = None) -> "MpcCueing":
    """Factory of the registry: ``params`` is the ``[cueing.mpc]`` table (or an :class:`MpcParams`)."""
    p = params if isinstance(params, MpcParams) else MpcParams.from_dict(params, file=file)
    if platform is None:
        from hil.platform.kinematics import load_platform
        platform = load_platform()
    return MpcCueing(p, platform, dt_s, file=file)


@dataclass(frozen=True)
class LegRows:
    """A group's distinct leg rows: legs whose part of the leg-length change is the same row, up
    to its sign, share one QP row whose bounds are the tightest of theirs (exact, not an
    approximation). A symmetric hexapod has mirror legs: surge/pitch and sway/roll see three
    distinct rows, heave/yaw two, instead of six each.

    ``rows`` (m, nx); ``members[j]`` the legs of row j with their signs (+1: leg = row, -1: leg =
    -row).
    """

    rows: np.ndarray
    members: tuple[tuple[tuple[int, float], ...], ...]
    columns: np.ndarray          # (m, w) columns of [lo | -hi] / [hi | -lo] bounding each row

    @staticmethod
    def of(leg_e: np.ndarray, rtol: float = 1e-9) -> "LegRows":
        rows: list[np.ndarray] = []
        members: list[list[tuple[int, float]]] = []
        for i, r in enumerate(leg_e):
            scale = max(float(np.max(np.abs(r))), 1e-300)
            for j, u in enumerate(rows):
                for sign in (1.0, -1.0):
                    if np.all(np.abs(sign * r - u) <= rtol * scale):
                        members[j].append((i, sign))
                        break
                else:
                    continue
                break
            else:
                rows.append(np.array(r, float))
                members.append([(i, 1.0)])
        # row j is bounded below by lo_i (sign +1) or -hi_i (sign -1) of each member leg i: column i
        # or 6 + i of [lo | -hi]; padded to equal width by repeating a member (max is idempotent)
        n_leg = leg_e.shape[0]
        width = max(len(m) for m in members)
        cols = [[i if sign > 0 else i + n_leg for i, sign in m] for m in members]
        cols = np.array([c + [c[0]] * (width - len(c)) for c in cols], dtype=int)
        return LegRows(np.array(rows), tuple(tuple(m) for m in members), cols)

    def bounds(self, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Per-leg bounds (N, 6) -> per-row bounds (N, m): the intersection over member legs."""
        lo_c = np.concatenate([lo, -hi], axis=1)
        hi_c = np.concatenate([hi, -lo], axis=1)
        return lo_c[:, self.columns].max(axis=2), hi_c[:, self.columns].min(axis=2)


@dataclass(frozen=True)
class ForceRows:
    """The MPC's actuator-force rows (a platform with an actuator model), in shares of the peak
    force: the motor forces per DOF acceleration at neutral, at rest (``a0``, (6 legs, 6 DOFs)),
    each group's columns of it (``group_a0``), its distinct rows (:class:`LegRows`: mirror legs
    of a centred payload share a row) and where they sit side by side (``slices``)."""

    share: float
    force_peak_N: float
    a0: np.ndarray
    group_a0: tuple[np.ndarray, ...]
    inputs: tuple[np.ndarray, ...]
    rows: tuple[LegRows, ...]
    slices: tuple[slice, ...]
    n_rows: int
    a_groups: np.ndarray         # (groups, 6, 6) group_a0 stacked
    row_group: np.ndarray        # (n_rows,) the group of each row, side by side
    cols: np.ndarray             # (n_rows, w) its member legs (i; 6 + i: the row is minus leg i)

    @staticmethod
    def of(platform, share: float, groups: Sequence[mpc_model.AxisGroup]) -> "ForceRows | None":
        """None unless the platform has an actuator model (``model = "rigid_body"``)."""
        if getattr(platform, "model", "kinematic") != "rigid_body" or platform.actuator is None \
                or platform.payload is None:
            return None
        peak = platform.actuator.force_peak_N
        a0 = force_map(platform, np.zeros(6), np.zeros(6)).drive_A / peak
        # per input: the translational accelerations directly, the total Euler rates per second
        acc_full = np.zeros((6, mpc_model.NU))
        acc_full[:, mpc_model.U_ACC] = a0[:, :3]
        rate_full = a0[:, 3:] @ _RATE_T
        group_a0, inputs, rows, slices, at = [], [], [], [], 0
        for g in groups:
            cols = np.isin(np.arange(6), g.dofs)
            group_a0.append(a0 * cols)
            us = np.asarray(g.inputs)
            r = LegRows.of(np.hstack([acc_full[:, us], rate_full[:, us]]))
            rows.append(r)
            inputs.append(us)
            slices.append(slice(at, at + len(r.rows)))
            at += len(r.rows)
        width = max(r.columns.shape[1] for r in rows)
        cols = np.vstack([np.hstack([r.columns, np.repeat(r.columns[:, :1], width - r.columns.shape[1], axis=1)])
                          for r in rows])
        row_group = np.concatenate([np.full(len(r.rows), gi) for gi, r in enumerate(rows)]).astype(np.int64)
        return ForceRows(float(share), float(peak), a0, tuple(group_a0), tuple(inputs), tuple(rows),
                         tuple(slices), at, np.ascontiguousarray(np.stack(group_a0)), row_group,
                         np.ascontiguousarray(cols, dtype=np.int64))

    def qp_rows(self, gi: int) -> tuple[np.ndarray, np.ndarray, float]:
        """Group ``gi``'s rows for :class:`hil.cueing.mpc_qp.QpLimits`: ``(force_acc, force_rate,
        force_abs_max)``, each row the group's part of a leg's force (share of the peak)."""
        rows = self.rows[gi].rows
        nu = len(self.inputs[gi])
        share_of_groups = self.share / len(self.rows)
        return rows[:, :nu].copy(), rows[:, nu:].copy(), share_of_groups


@dataclass
class Subproblem:
    """The QP of one axis group, its PIQP solver, its hot start and what its last solve saw
    and returned."""

    group: mpc_model.AxisGroup
    qp: mpc_qp.Qp
    solver: "piqp.SparseSolver"
    hot: "ActiveSetQp | None" = None         # active-set hot start (None: PIQP only)
    last_v: np.ndarray | None = None         # the last QP's data: qp_vectors' arguments after qp, concatenated
    last_z: np.ndarray | None = None         # solution (None if not solved)
    last_status: object = None
    last_solver: str | None = None           # "hot" or "piqp": who solved the last QP
    last_time_s: float = 0.0                 # wall time of the QP solve alone (hot start and/or PIQP)
    leg_rows: "LegRows | None" = None         # the group's distinct leg rows
    _vectors: tuple | None = field(default=None, repr=False)

    @property
    def last_data(self) -> tuple | None:
        """The arguments of :func:`hil.cueing.mpc_qp.qp_vectors` after ``qp`` (``x_init`` ..
        ``force_hi``; the force bounds empty without force rows) of the last QP."""
        return None if self.last_v is None else mpc_qp.split_data(self.qp, self.last_v)

    @property
    def last_vectors(self) -> tuple | None:
        """``(c, b, h_l, h_u)`` of the last QP (:func:`hil.cueing.mpc_qp.qp_vectors`)."""
        if self._vectors is None and self.last_v is not None:
            self._vectors = mpc_qp.qp_vectors(self.qp, *self.last_data)
        return self._vectors

    @property
    def last_y_ref(self) -> np.ndarray | None:
        return None if self.last_v is None else self.last_data[1]

    @property
    def last_u_prev(self) -> np.ndarray | None:
        return None if self.last_v is None else self.last_data[2]

    def clear(self) -> None:
        """Forget the last QP."""
        self.last_v, self._vectors, self.last_z, self.last_status, self.last_solver = None, None, None, None, None

    def cost_constant(self) -> float:
        """The constant of the last QP's cost left out of ``c`` (full cost = objective + this >= 0)."""
        if self.last_y_ref is None:
            return 0.0
        return mpc_qp.objective_constant(self.qp, self.last_y_ref, self.last_u_prev)


class MpcCueing:
    """MPC cueing algorithm; owns the plant state, the reference state and the PIQP solvers.

    Attributes
    ----------
    subproblems : one :class:`Subproblem` per axis group (QP, solver, last vectors and solution);
        with ``score_force_weights`` the one of the group's two that it solves now.
    status_counts : Counter of setpoint statuses (``"ok"``, ``"fallback:<reason>"``).
    fallback_kinds : Counter of fallbacks used (``"tail"``, ``"brake"``).
    solver_counts : Counter of group QPs solved by the hot start (``"hot"``) and by PIQP (``"piqp"``).
    last_qp_time_s : wall time of the last step's QP solves alone (hot start and PIQP), s.
    """

    name = "mpc"

    def __init__(self, params: MpcParams, platform, dt_s: float = 0.01, *, file: str | None = None):
        key = "cueing.mpc"
        check_range_cfg = cfg_checker(file, key)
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
        self._node_t = np.concatenate([[0.0], np.cumsum(self.h_s)])
        self._interp: dict[int, np.ndarray] = {}
        self.plant = mpc_model.build_plant(params.vestibular,
                                   head_height_m=platform.head_height_m if params.lever_arm else 0.0)
        self.g_mps2 = params.vestibular.g_mps2
        self._input_lim = params.input_limits()
        lim = platform_limits(params, platform, file, key)
        self._lim = lim
        self._u_lo, self._u_hi = lim.u_lo, lim.u_hi
        self._rate_step = lim.rate_step * self.dt_s
        self._leg_j = lim.leg_j
        disc = params.discretisation
        self._a_dt, self._b_dt = mpc_model.discretise(self.plant.a, self.plant.b, self.dt_s, disc)
        self.groups = mpc_model.axis_groups()
        mpc_model.check_separable(self.plant.a, self.plant.b, self.plant.c, self.groups, self.plant.d)
        weights = qp_weights(params)
        self._force = ForceRows.of(platform, params.force_share, self.groups)
        self._force_stage: dict[int, np.ndarray] = {}     # plan age -> the last plan's stage of each stage
        self._no_acc = np.zeros((len(self.h_s), 6))
        #: the sickness term (None: off, ``sickness_weight`` = 0): the SVC conflict in the plant's
        #: variables, and the nonlinear SVC model's state on the platform's head motion
        self.svc: mpc_model.SvcTerm | None = None
        if params.sickness_weight > 0.0:
            self.svc = mpc_model.svc_term(self.plant, self.groups)
            mpc_model.check_svc_separable(self.plant, self.svc, self.groups)
            self._svc_rest = sickness.svc_rest_state((0.0, 0.0, -self.g_mps2))[self.svc.states]
            self._svc_h_ang = perception.tilt_input_matrix(self.g_mps2)[:, :3]
            self._svc_lever = mpc_model.lever_matrix(self.plant.head_height_m)
        self.subproblems: list[Subproblem] = []
        #: ``score_force_weights``: per group (its QP with ``q_force``, with ``q_force_unexcited``)
        self._weight_variants: list[tuple[Subproblem, Subproblem]] | None = None
        for gi, g in enumerate(self.groups):
            self.subproblems.append(self._subproblem(gi, weights))
        if params.uses_score_force_weights:
            unexcited = qp_weights(replace(params, q_force=params.q_force_unexcited))
            self._weight_variants = [(sub, self._subproblem(gi, unexcited)) for gi, sub in enumerate(self.subproblems)]
            # each group's force channel (plant outputs [w (3) | f (3)])
            self._group_force_axis = np.array([int(g.outputs[g.outputs >= 3][0]) - 3 for g in self.groups])
            self._excited_ms = (params.excited_ratio * np.asarray(params.vestibular.thresholds_mps2, float)) ** 2
        # all groups' leg rows at once: row r of group g is bounded by the columns _leg_cols[g*m + r]
        # of the groups' [lo | -hi] side by side (padding repeats a member: max/min are idempotent)
        m_max = max(len(sub.leg_rows.rows) for sub in self.subproblems)
        width = max(sub.leg_rows.columns.shape[1] for sub in self.subproblems)
        table = np.zeros((len(self.subproblems), m_max, width), dtype=int)
        for gi, sub in enumerate(self.subproblems):
            cols = sub.leg_rows.columns
            cols = np.concatenate([cols, np.repeat(cols[:, :1], width - cols.shape[1], axis=1)], axis=1)
            cols = np.concatenate([cols, np.repeat(cols[:1], m_max - cols.shape[0], axis=0)], axis=0)
            table[gi] = cols + gi * 12
        self._leg_cols = table.reshape(-1, width)
        # the same rows for _group_row_budgets: each row's pose Jacobian (its first member, sign
        # +1) and which free share bounds it: [free_hi | free_lo] column i for a +1 member i, 6 + i
        # for a -1 member (upper bound), and the other way round (lower bound)
        # the leg Jacobian with the columns of other groups' DOFs zeroed, (groups, 6 legs, 6 DOFs)
        self._leg_j_groups = np.stack([self._leg_j * np.isin(np.arange(6), g.dofs) for g in self.groups])
        per_leg = table - (np.arange(len(self.subproblems)) * 12)[:, None, None]     # 0..11: i or 6 + i
        self._row_cols_hi = per_leg.reshape(-1, width)
        self._row_cols_lo = np.where(per_leg < 6, per_leg + 6, per_leg - 6).reshape(-1, width)
        first = per_leg[:, :, 0] % 6                                                 # first member: sign +1
        self._row_j = np.stack([self._leg_j_groups[gi, first[gi]] for gi in range(len(self.subproblems))]
                               ).reshape(-1, 6).T.copy()                           # (6, groups * m)
        self._len_hi_soft = lim.l0 + lim.leg_hi
        self._len_lo_soft = lim.l0 + lim.leg_lo
        self._leg_row_slices = [slice(gi * m_max, gi * m_max + len(sub.leg_rows.rows))
                                for gi, sub in enumerate(self.subproblems)]
        # every box limit of a setpoint at once: [pose, rate, accel, tilt rates] (NaN fails)
        tol, tilt = LIMIT_TOL, params.tilt_rate_max_radps
        pf = platform
        self._box_lo = np.concatenate([np.asarray(pf.pos_min) - tol, -np.asarray(pf.vel_max) - tol,
                                       np.asarray(pf.acc_min) - tol, [-tilt - tol] * 2])
        self._box_hi = np.concatenate([np.asarray(pf.pos_max) + tol, np.asarray(pf.vel_max) + tol,
                                       np.asarray(pf.acc_max) + tol, [tilt + tol] * 2])
        # the legs' hard limit: the stroke less the node's clamp (NODE_MARGIN_M; a setpoint inside
        # it is clamped by the node, a step of the legs off the plan)
        self._leg_min_tol = pf.len_min_m + NODE_MARGIN_M - tol
        self._leg_max_tol = pf.len_max_m - NODE_MARGIN_M + tol
        # the braking the fallback has (:meth:`_stoppable`): per DOF (x y z roll pitch yaw) the
        # deceleration towards the upper and the lower limit, and the limits themselves
        self._stop_acc_hi = np.concatenate([-self._u_lo[mpc_model.U_ACC], lim.rate_step])
        self._stop_acc_lo = np.concatenate([self._u_hi[mpc_model.U_ACC], lim.rate_step])
        self._stop_lo = np.asarray(pf.pos_min, float) + tol
        self._stop_hi = np.asarray(pf.pos_max, float) - tol
        self._leg_step_tol = (pf.vel_max_mps + tol) * self.dt_s      # the legs' rate limit over a period
        self.ref_model = references.ReferenceModel(self.plant, self.h_s, self.dt_s, disc)
        #: ``"decay"``: the reference's input response for the decaying inputs, built once
        self._decay_gamma = (self.ref_model.scaled_gamma(references.decay_input_weights(
            self.h_s, params.decay_rate_s + params.decay_force_s)) if params.reference == "decay" else None)
        self._level_gain = -math.expm1(-self.dt_s / params.decay_level_s)    # exact first-order step
        # felt-rotation bounds: which of (roll, pitch, yaw) each group's rate rows are, thresholds,
        # and how far the rates can fall by the end of each stage at the angular-acceleration limit
        self._group_rate_axes = [np.flatnonzero(np.any(mpc_model.rate_matrix()[:, g.inputs] != 0.0, axis=1))
                                 for g in self.groups]
        self._data_index = [self._group_data_index(gi) for gi in range(len(self.subproblems))]
        self._canal_thr = np.asarray(params.vestibular.thresholds_radps, float)
        self._felt_max = np.asarray(params.felt_rate_max_radps, float)
        self._c_rate = self.plant.c[:3]
        self._reach_drop = np.cumsum(self.h_s)[:, None] * lim.rate_step[None, :]
        self.status_counts: Counter[str] = Counter()
        self.fallback_kinds: Counter[str] = Counter()
        self.solver_counts: Counter[str] = Counter()
        self._injected_status = None
        self.reset()
        # the compiled bounds (hil.cueing.mpc_bounds), loaded from numba's cache (or compiled)
        # now rather than in the first step of a run
        y0 = np.zeros((len(self.h_s), mpc_model.NY))
        self._group_row_budgets()
        if self._force is not None:
            self._force_row_bounds()
        self._felt_rate_bounds(y0)
        dead_zone_rates(y0, y0[:, :3].copy(), self._canal_thr, self._felt_max, 0.5, np.empty_like(y0))

    def _subproblem(self, gi: int, weights: mpc_qp.QpWeights) -> Subproblem:
        """Group ``gi``'s QP with ``weights``, its PIQP solver (set up and solved once) and its hot start."""
        g, params = self.groups[gi], self.params
        svc_g = None if self.svc is None else (self.svc, gi, params.sickness_weight)
        qp, leg_rows = _group_qp(g, self.plant, self.h_s, params.discretisation, weights, self._lim, len(self.groups),
                                 felt_bound=params.felt_bound,
                                 force=None if self._force is None else self._force.qp_rows(gi), svc=svc_g)
        solver = new_solver(params)
        c, b, h_l, h_u = mpc_qp.qp_vectors(qp, np.zeros(qp.nx), np.zeros((len(self.h_s), qp.cq_blocks.shape[2])),
                                      np.zeros(qp.nu))
        solver.setup(qp.P, c, qp.A, b, qp.G, h_l, h_u, qp.x_l, qp.x_u)
        # the first solve's one-off costs (~3 ms a group) here rather than in a run's first
        # period; PIQP has no warm start, so the run's solves do not depend on this one
        solver.solve()
        hot = None
        if params.hot_start:
            try:
                hot = ActiveSetQp(qp, max_changes=params.hot_start_max_changes)
            except ValueError as exc:          # ill-conditioned weights: PIQP alone, as documented
                warnings.warn(f"MPC {g.name} group: no hot start ({exc})", RuntimeWarning, stacklevel=2)
        return Subproblem(g, qp, solver, hot=hot, leg_rows=leg_rows)

    def _select_force_weights(self, y_ref: np.ndarray) -> None:
        """``score_force_weights``: each group's QP for its force channel's estimated excitation.

        The mean square of the linear felt vehicle force over ``[0, t + horizon]``: the past
        periods' (the reference's first node, accumulated) and the horizon's (``y_ref`` at the
        nodes, each over its stage); a channel below ``excited_ratio`` x its threshold takes the
        group's QP with ``q_force_unexcited``."""
        f_sq = y_ref[:, 3:] ** 2
        self._force_sq_past += self.dt_s * f_sq[0]
        ms = (self._force_sq_past + self.h_s @ f_sq) / (self._k_steps * self.dt_s + self.horizon_s)
        self._k_steps += 1
        excited = ms >= self._excited_ms
        for gi, pair in enumerate(self._weight_variants):
            self.subproblems[gi] = pair[0] if excited[self._group_force_axis[gi]] else pair[1]

    def _group_data_index(self, gi: int) -> np.ndarray:
        """Where group ``gi``'s data vector (:func:`hil.cueing.mpc_qp.split_data`) is in the
        step's concatenation ``[x, y_ref, u_prev, leg_lo, leg_hi, rate_lo, rate_hi, felt_lo,
        felt_hi]`` (the arrays of all groups, each flattened row-major)."""
        g, n = self.subproblems[gi].group, len(self.h_s)
        n_legs = self._row_j.shape[1]
        sl, r_ax = self._leg_row_slices[gi], self._group_rate_axes[gi]
        k = np.arange(n)[:, None]
        parts, at = [], 0

        def block(width: int, cols) -> None:          # columns ``cols`` of an (n, width) array at ``at``
            parts.append((at + k * width + np.asarray(cols)[None, :]).ravel())

        parts.append(np.asarray(g.states))
        at = mpc_model.NX
        block(mpc_model.NY, g.outputs)
        at += n * mpc_model.NY
        i_y = len(parts) - 1                           # the y_ref block (the sickness term extends it)
        parts.append(at + np.asarray(g.inputs))
        at += mpc_model.NU
        for _ in range(2):                            # leg_lo, leg_hi
            block(n_legs, np.arange(sl.start, sl.stop))
            at += n * n_legs
        qp = self.subproblems[gi].qp
        for width in (qp.felt_rows.shape[1],) * 2 + (qp.felt_x_hi.shape[1],) * 2:
            block(3, r_ax[:width])                    # rate_lo, rate_hi, felt_lo, felt_hi (none: the
            at += n * 3                               # group has no such rows)
        if self._force is not None:                   # force_lo, force_hi
            fsl = self._force.slices[gi]
            for _ in range(2):
                block(self._force.n_rows, np.arange(fsl.start, fsl.stop))
                at += n * self._force.n_rows
        if self.svc is not None:                      # [x_g | s~_g] and [y_ref,g | 0]: s~ of all groups and
            parts[0] = np.concatenate([parts[0], at + self.svc.group_states[gi]])   # one zero follow the rest
            zero = at + len(self.svc.states)          # the zero entry, read for every conflict reference
            y = parts[i_y].reshape(n, -1)
            parts[i_y] = np.hstack([y, np.full((n, len(self.svc.group_axes[gi])), zero)]).ravel()
        idx = np.concatenate(parts).astype(np.intp)
        if len(idx) != sum(mpc_qp.data_sizes(self.subproblems[gi].qp)):
            raise AssertionError(f"{g.name}: the data index has {len(idx)} entries, the QP takes "
                                 f"{sum(mpc_qp.data_sizes(self.subproblems[gi].qp))}")
        return idx

    @property
    def preview_needs(self) -> str | None:
        """What the reference method needs from the scenario (:data:`hil.cueing.references.NEEDS`)."""
        return references.NEEDS[self.params.reference]

    @property
    def needs_preview(self) -> bool:
        """True when :meth:`step` needs a ``preview`` (``"oracle"``, ``"road"``)."""
        return self.preview_needs in ("motion", "road")

    @property
    def preview_steps(self) -> int:
        """Preview samples the reference uses (one per cueing period over the horizon)."""
        return int(round(self.horizon_s / self.dt_s)) + 1

    @property
    def n_var(self) -> int:
        """Decision variables of all the group QPs together."""
        return sum(sp.qp.n_var for sp in self.subproblems)

    def inject_solver_status(self, status_name: str) -> None:
        """Fault injection (hil.bench.faults): the next step's QP reports ``piqp.<status_name>``.

        The step then takes the documented fallback exactly as for a real non-solved status.
        """
        status = getattr(piqp, status_name, None)
        if status is None or status == piqp.PIQP_SOLVED:
            raise ValueError(f"inject_solver_status: expected a non-solved piqp.PIQP_* name, found {status_name!r}")
        self._injected_status = status

    # ------------------------------------------------------------------------------------------
    def reset(self) -> None:
        """Neutral pose, all states zero, no plan; counters kept (use a new object to clear them)."""
        self.x = np.zeros(mpc_model.NX)
        self._legs_x = inverse_kinematics(self.platform, self.x[_POSE_COLS])   # the legs of x's pose
        self.u_prev = np.zeros(mpc_model.NU)
        self.ref_model.reset()
        self._level = np.zeros(6)                     # "decay": the lasting part of the inputs
        self._last_valid: VehicleMotion | None = None
        self._previous: VehicleMotion | None = None
        self._plan: np.ndarray | None = None          # (N, 8) inputs of the last accepted plan
        self._xplan: np.ndarray | None = None         # (N+1, 26) its states at the nodes
        self._plan_age = 0                            # periods since that plan was computed
        self._plan_acc: np.ndarray | None = None      # (N, 6) its DOF accelerations per stage
        self._checked = None                          # (u, next state, setpoint, its legs) of the last check
        self.last_qp_time_s = 0.0
        self.last_status = None
        self.svc_state: sickness.SvcState | None = None
        if self.svc is not None:                      # the SVC model adapted to rest, its first sample fed
            rest = np.array([0.0, 0.0, -self.g_mps2])
            self.svc_state = sickness.SvcState.start(rest, self.dt_s)
            sickness.svc_advance(self.svc_state, rest, np.zeros(3))
        self._force_sq_past = np.zeros(3)             # score_force_weights: sum of dt f^2 so far
        self._k_steps = 0
        variants = self._weight_variants
        if variants is not None:                      # no force channel excited before the drive
            self.subproblems[:] = [pair[1] for pair in variants]
        for sub in (self.subproblems if variants is None else [s for pair in variants for s in pair]):
            sub.clear()
            if sub.hot is not None:
                sub.hot.reset()

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None
             ) -> PlatformSetpoint:
        """One cueing period (see the module docstring); returns the setpoint for ``t + dt_s``."""
        t_start = time.perf_counter()
        reasons: list[str] = []
        if references.motion_is_finite(motion):
            self._last_valid = motion
        else:
            reasons.append("nan")
            motion = self._last_valid if self._last_valid is not None else VehicleMotion.at_rest(self.g_mps2)
        p = self.params
        u_veh = self._vestibular_input(motion)
        if p.reference == "hold":              # one product, no (N, 6) inputs
            y_ref = self.ref_model.outputs_held(u_veh)
        elif p.reference == "decay":           # the lasting part held, the rest decaying
            u0 = u_veh
            level = self._level = self._level + self._level_gain * (u0 - self._level)
            y_ref = self.ref_model.outputs_held(level) + (self._decay_gamma @ (u0 - level)).reshape(-1, mpc_model.NY)
        else:
            inputs = references.predict_inputs(p.reference, motion, self.h_s, self.dt_s, self.g_mps2,
                                      preview=preview, previous=self._previous, decay_s=p.decay_rate_s + p.decay_force_s,
                                      bicycle_blend_s=p.bicycle_blend_s)
            y_ref = self.ref_model.outputs(np.clip(inputs, -self._input_lim, self._input_lim))
        leg_lo, leg_hi = self._leg_row_bounds()
        rate_lo, rate_hi, felt_hi = self._felt_rate_bounds(y_ref)
        self.last_rate_bound_radps = rate_hi[0]
        if self._weight_variants is not None:
            self._select_force_weights(y_ref)
        if p.dead_zone_reference:
            y_ref = self._dead_zone_reference(y_ref)
        # every group's data at once (the layout of _data_index): one concatenation, one take each
        parts = [self.x, y_ref.ravel(), self.u_prev, leg_lo.ravel(), leg_hi.ravel(), rate_lo.ravel(),
                 rate_hi.ravel(), -felt_hi.ravel(), felt_hi.ravel()]
        if self._force is not None:
            force_lo, force_hi = self._force_row_bounds()
            parts += [force_lo.ravel(), force_hi.ravel()]
        if self.svc is not None:
            parts += [self._svc_initial(), _ZERO]
        data = np.concatenate(parts)
        n = len(self.h_s)
        plan = np.empty((n, mpc_model.NU))
        xplan = np.empty((n + 1, mpc_model.NX))
        status = piqp.PIQP_SOLVED
        self.last_qp_time_s = 0.0
        for gi, sub in enumerate(self.subproblems):
            g = sub.group
            sub.clear()
            t_qp = time.perf_counter()
            v = sub.last_v = data.take(self._data_index[gi])
            z = None
            if sub.hot is not None and self._injected_status is None:
                z = sub.hot.solve_vector(v)
            if z is not None:
                st, sub.last_solver = piqp.PIQP_SOLVED, "hot"
            else:
                c, b, h_l, h_u = sub.last_vectors
                sub.solver.update(c=c, b=b, h_l=h_l, h_u=h_u)
                st, sub.last_solver = sub.solver.solve(), "piqp"
                if self._injected_status is not None:
                    st, self._injected_status = self._injected_status, None
                if st == piqp.PIQP_SOLVED:
                    z = np.array(sub.solver.result.x)
                    if sub.hot is not None:
                        sub.hot.learn(sub.solver.result)
            sub.last_time_s = time.perf_counter() - t_qp
            self.last_qp_time_s += sub.last_time_s
            self.solver_counts[sub.last_solver] += 1
            sub.last_status = st
            if st != piqp.PIQP_SOLVED:
                status = st
                for rest in self.subproblems[gi + 1:]:
                    rest.clear()
                break
            sub.last_z = z
            plan[:, g.inputs] = mpc_qp.input_plan(sub.qp, z)
            xplan[:, g.states] = mpc_qp.state_plan(sub.qp, z)[:, :len(g.states)]
        self.last_status = status
        u = None
        if status == piqp.PIQP_SOLVED:
            cand = np.minimum(np.maximum(plan[0], self._u_lo), self._u_hi)     # np.clip, cheaper
            problem = self._check(cand)
            if problem is None:
                u = cand
                self._plan, self._xplan, self._plan_age = plan, xplan, 0
                if self._force is not None:
                    w = plan @ _RATE_T.T                              # total Euler rates per stage
                    dw = np.diff(np.vstack([_RATE_T @ self.u_prev, w]), axis=0) / self.h_s[:, None]
                    self._plan_acc = np.hstack([plan[:, mpc_model.U_ACC], dw])
            else:
                reasons.append(f"limit-{problem}")
        else:
            reasons.append("solver-" + _STATUS_NAMES.get(status, str(status)).removeprefix("PIQP_").lower())
        if u is None:
            u = self._fallback()
        setpoint = self._apply(u)
        self.ref_model.advance(u_veh)
        self._previous = motion
        setpoint.status = "ok" if not reasons else "fallback:" + ",".join(reasons)
        self.status_counts[setpoint.status] += 1
        setpoint.solve_time_s = time.perf_counter() - t_start
        return setpoint

    def _vestibular_input(self, motion: VehicleMotion) -> np.ndarray:
        """The vehicle's vestibular input ``[w, f + (0, 0, g)]`` (6,) saturated at
        ``input_omega_limit_radps`` / ``input_force_limit_mps2`` (:meth:`MpcParams.input_limits`)."""
        u = references.vestibular_input(motion, self.g_mps2)
        return np.minimum(np.maximum(u, -self._input_lim), self._input_lim)

    # ------------------------------------------------------------------------------------------
    def _dead_zone_reference(self, y_ref: np.ndarray) -> np.ndarray:
        """``y_ref`` with the felt rates the vehicle does not feel moved towards the platform's own.

        The linear tracking cost would penalise any felt platform rate where the vehicle feels
        none, though a rate below the canal threshold is not perceived (the dead zone of the
        perception model, Augusto & Loureiro 2009, §2.5, that the linear plant lacks); it would
        then forbid the tilt coordination that the felt-rate bound already keeps imperceptible.
        Where the vehicle's felt rate is below the threshold, the reference becomes
        ``share * plan + (1 - share) * vehicle``: ``plan`` the felt rate the last accepted plan
        predicts for that node, clipped to ``felt_rate_max_radps``, ``share`` is
        ``dead_zone_share``. Sub-threshold felt rates near the last plan cost little, as in the
        dead zone, anything beyond is still pulled back, and the remaining pull towards the
        vehicle's own (sub-threshold) rate keeps a plan from drifting: at ``share = 1`` a
        sub-threshold rotation, once planned, cost nothing for ever after, and the run score,
        which counts every felt error against the threshold, paid for it. Without a plan the
        reference is unchanged."""
        if self._xplan is None:
            return y_ref
        w = self._interp.get(self._plan_age)
        if w is None:
            w = _interp_matrix(self._node_t, self._node_t[1:] + self._plan_age * self.dt_s)
            self._interp[self._plan_age] = w
        plat = (w @ self._xplan) @ self._c_rate.T                      # (N, 3) felt platform rates
        out = np.empty_like(y_ref)
        dead_zone_rates(y_ref, plat, self._canal_thr, self._felt_max, self.params.dead_zone_share, out)
        return out

    def _felt_rate_bounds(self, y_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Bounds (N, 3) of the platform's total Euler rates (roll, pitch, yaw) per stage, rad/s,
        (lower, upper), and the upper bound of the felt rotation (the lower is its negative).

        On an axis where the vehicle's felt rate at the stage's end node (``y_ref``, linear
        vestibular model) is below the canal threshold, the total rate and the felt rotation are
        bounded by ``felt_rate_max_radps``; elsewhere by the rate limit only (the tracking cost
        decides). A total-rate bound is never tighter than the angular-acceleration limit can
        reach from the current rate (``|w_prev| - a_max t``), so the QP stays feasible after the
        vehicle's rotation ends (:func:`hil.cueing.mpc_bounds.felt_bounds`).
        """
        n = y_ref.shape[0]
        hi, felt_hi = np.empty((n, 3)), np.empty((n, 3))
        felt_bounds(y_ref, self._canal_thr, self._felt_max, self._lim.rate_max, np.abs(_RATE_T @ self.u_prev),
                    self._reach_drop, hi, felt_hi)
        return -hi, hi, felt_hi

    def _leg_budgets(self) -> tuple[np.ndarray, np.ndarray]:
        """Each group's leg-stroke budget at nodes 1..N: (lower, upper), each (groups, N, 6), m.

        From the pose the last accepted plan predicts for these nodes (its node poses
        interpolated at the shifted times; the current pose when there is no plan): a group's
        budget is its own part of the predicted leg-length change plus an equal share of the
        stroke left free (negative when the prediction exceeds the limit), so the budgets of all
        groups add up to the usable stroke exactly.

        The QP rows are linear in the pose (leg Jacobian at neutral); at large combined angles
        the exact leg lengths differ from that by centimetres. The usable stroke at each node is
        corrected by this difference at the predicted pose (``l(p) - l0 - J0 p``), so the rows
        bound the exact leg lengths to first order around the predicted motion.
        """
        n_g = len(self.subproblems)
        pose = self._predicted_pose()
        total = pose @ self._leg_j.T
        residual = inverse_kinematics(self.platform, pose) - self._lim.l0 - total
        self._last_leg_residual = residual
        free_hi = (self._lim.leg_hi - residual - total) / n_g
        free_lo = (total - self._lim.leg_lo + residual) / n_g
        parts = np.einsum("nd,gld->gnl", pose, self._leg_j_groups)     # each group's part
        hi = parts + free_hi
        lo = parts - free_lo
        return lo, hi

    def _predicted_pose(self) -> np.ndarray:
        """(N, 6) pose the last accepted plan predicts for nodes 1..N (its node poses linearly
        interpolated at the times shifted by the plan's age, held beyond; the current pose when
        there is no plan)."""
        if self._xplan is None:
            return np.tile(self.x[_POSE_COLS], (len(self.h_s), 1))
        w = self._interp.get(self._plan_age)
        if w is None:
            w = _interp_matrix(self._node_t, self._node_t[1:] + self._plan_age * self.dt_s)
            self._interp[self._plan_age] = w
        return w @ self._xplan[:, _POSE_COLS]

    def _group_row_budgets(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Each group's leg-row bounds (N, m_g): :meth:`_leg_row_bounds` split by group."""
        lo, hi = self._leg_row_bounds()
        return [(lo[:, sl], hi[:, sl]) for sl in self._leg_row_slices]

    def _leg_row_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """``_row_budgets(*_leg_budgets())`` in fewer operations (the form the step uses), all
        groups side by side (N, groups * m_max) (group ``g``'s rows are ``_leg_row_slices[g]``).

        A row of a group is a leg ``i`` (sign +1) or its mirror (sign -1) with the same part
        ``rowpart`` of the length change; its upper bound is ``rowpart`` plus the smallest free
        share of its members (``free_hi`` of a +1 member, ``free_lo`` of a -1 member), its lower
        bound ``rowpart`` minus the smallest of the others; the free shares are the same for
        every group: ``(len_max_soft - l(p)) / n_groups`` and ``(l(p) - len_min_soft) / n_groups``."""
        pose = self._predicted_pose()
        legs = inverse_kinematics(self.platform, pose)
        self._last_pose_legs = (pose, legs)
        rowpart = pose @ self._row_j                       # (N, groups * m)
        lo, hi = np.empty_like(rowpart), np.empty_like(rowpart)
        leg_row_bounds(rowpart, legs, self._len_hi_soft, self._len_lo_soft, 1.0 / len(self.subproblems),
                       self._row_cols_hi, self._row_cols_lo, lo, hi)
        return lo, hi

    def _row_budgets(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per-leg budgets (groups, N, 6) -> each group's leg-row bounds (N, m_g), as
        :meth:`LegRows.bounds` for every group at once."""
        n_g, n = lo.shape[0], lo.shape[1]
        lo_c = np.concatenate([lo, -hi], axis=2).transpose(1, 0, 2).reshape(n, n_g * 12)
        hi_c = np.concatenate([hi, -lo], axis=2).transpose(1, 0, 2).reshape(n, n_g * 12)
        lo_r = lo_c[:, self._leg_cols].max(axis=2)
        hi_r = hi_c[:, self._leg_cols].min(axis=2)
        return [(lo_r[:, sl], hi_r[:, sl]) for sl in self._leg_row_slices]

    def _force_row_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """The force rows' bounds of all groups side by side (N, rows), in shares of the peak force
        (group ``g``'s rows are ``_force.slices[g]``).

        At the current pose and rates (the Euler rates of the applied input)
        ``F = f0 + A a`` (:func:`force_map`); the QP rows are ``A_0 a`` per group. With ``a_p``
        the last plan's accelerations at each stage (time-shifted, held beyond its end; zero
        without a plan), the force it predicts is ``F_p = f0 + A a_p``; group ``g``'s bound is its
        part ``A_0,g a_p,g`` plus its share of ``+-force_share - F_p`` (the room left, negative
        where the prediction exceeds the limit: :func:`force_row_bounds`), so the groups' bounds
        add up to ``+-force_share - f0 - (A - A_0) a_p``."""
        fr = self._force
        pose = self.x[_POSE_COLS]
        rate = np.concatenate([self.x[mpc_model.VEL], _RATE_T @ self.u_prev])
        fm = force_map(self.platform, pose, rate)
        n = len(self.h_s)
        if self._plan_acc is None:
            acc = self._no_acc
        else:
            stage = self._force_stage.get(self._plan_age)
            if stage is None:
                stage = np.searchsorted(self._node_t, self._node_t[:-1] + self._plan_age * self.dt_s, side="right") - 1
                stage = self._force_stage[self._plan_age] = np.minimum(stage, n - 1)
            acc = self._plan_acc[stage]
        scale = 1.0 / fr.force_peak_N
        lo, hi = np.empty((n, fr.n_rows)), np.empty((n, fr.n_rows))
        force_row_bounds(acc, fm.drive_f0_N * scale, fm.drive_A * scale, fr.a_groups, fr.share, fr.row_group,
                         fr.cols, lo, hi)
        return lo, hi

    def _next_state(self, u: np.ndarray) -> np.ndarray:
        return self._a_dt @ self.x + self._b_dt @ u

    def _head_motion(self, u: np.ndarray, x_next: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The head's specific force and angular velocity (3,) each at the end of the period in
        which ``u`` is applied (from the plant state ``x_next``), as the plant sees them: the
        otolith input ``(0, 0, -g) + H [angles, a] + L w'`` (``w'`` the change of the total
        Euler rates over the period) and the total Euler rates (:class:`mpc_model.SvcTerm`)."""
        w = _RATE_T @ u
        f = self._svc_h_ang @ x_next[mpc_model.ANG] + u[mpc_model.U_ACC]
        f += self._svc_lever @ (w - _RATE_T @ self.u_prev) / self.dt_s
        f[2] -= self.g_mps2
        return f, w

    def _svc_initial(self) -> np.ndarray:
        """The sickness term's initial state: the nonlinear SVC model's state less its rest state
        (the deviation the linear model starts from), on the states the conflict depends on,
        renamed for the applied input's lever-arm term (:class:`mpc_model.SvcTerm`)."""
        dev = self.svc_state.x[self.svc.states] - self._svc_rest
        return dev - self.svc.rename @ self.u_prev

    def predicted_conflict(self) -> np.ndarray | None:
        """(N, 3) the SVC conflict vector (m/s^2) the last solved QPs predict at nodes 1..N, from
        their states and inputs (``c_s s~_k + d_s u_{k-1}``); None without the sickness term or a
        solved step."""
        if self.svc is None or any(sub.last_z is None for sub in self.subproblems):
            return None
        out = np.zeros((len(self.h_s), 3))
        for gi, sub in enumerate(self.subproblems):
            g, term = sub.group, self.svc
            xs = mpc_qp.state_plan(sub.qp, sub.last_z)[1:, len(g.states):]
            us = mpc_qp.input_plan(sub.qp, sub.last_z)
            ax, st = term.group_axes[gi], term.group_states[gi]
            out[:, ax] = xs @ term.c_s[np.ix_(ax, st)].T + us @ term.d_s[np.ix_(ax, g.inputs)].T
        return out

    def _setpoint_of(self, u: np.ndarray, x_next: np.ndarray) -> PlatformSetpoint:
        w = _RATE_T @ u                                   # total Euler rates (mpc_model.total_rates)
        rate = np.concatenate([x_next[mpc_model.VEL], w])
        accel = np.concatenate([u[mpc_model.U_ACC], (w - _RATE_T @ self.u_prev) / self.dt_s])
        return PlatformSetpoint(x_next[_POSE_COLS], rate, accel)

    def _check(self, u: np.ndarray) -> str | None:
        """Name of the first limit the input ``u`` would violate at the next node, or None."""
        x_next = self._next_state(u)
        sp = self._setpoint_of(u, x_next)
        legs = inverse_kinematics(self.platform, sp.pose)
        self._checked = (u, x_next, sp, legs)
        v = np.concatenate((sp.pose, sp.rate, sp.accel, u[mpc_model.U_TILT]))
        if not self._stoppable(sp.pose, sp.rate).all():
            return "stop"
        if not self._legs_stoppable(sp.pose, sp.rate):
            return "leg_stop"
        if (v >= self._box_lo).all() and (v <= self._box_hi).all():         # fast path
            if (legs.min() >= self._leg_min_tol and legs.max() <= self._leg_max_tol
                    and np.abs(legs - self._legs_x).max() <= self._leg_step_tol):
                return None
        return setpoint_violation(self.platform, sp, u[mpc_model.U_TILT], self.params.tilt_rate_max_radps,
                                  legs_prev=self._legs_x, dt_s=self.dt_s, leg_margin_m=NODE_MARGIN_M)

    def _stop_point(self, pose: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Where full braking of every DOF (:meth:`_stoppable`'s decelerations) stops ``pose``
        moving at ``rate`` (6,)."""
        return pose + rate * np.abs(rate) * 0.5 / np.where(rate > 0.0, self._stop_acc_hi, self._stop_acc_lo)

    def _legs_stoppable(self, pose: np.ndarray, rate: np.ndarray) -> bool:
        """Whether the legs of the pose where full braking of every DOF stops (:meth:`_stop_point`)
        are inside the stroke less the node's clamp.

        Each DOF's own stop inside the envelope (:meth:`_stoppable`) does not keep the legs inside
        their stroke: near a corner of the envelope two legs can be at opposite stroke ends and
        the DOFs' braking carry them out (a yaw-rate step of 1900 rad/s drove the MPC there, 5 mm
        past both ends). Full braking does not move the translation's stop point (it stops the
        rotations short of theirs), so from a state that passes this, the braking of
        :meth:`_brake` stops with the legs inside the stroke at the stop point; in between, the
        pose stays in the box between where it is and the stop point."""
        legs = inverse_kinematics(self.platform, self._stop_point(pose, rate))
        return bool(legs.min() >= self._leg_min_tol and legs.max() <= self._leg_max_tol)

    def _stoppable(self, pose: np.ndarray, rate: np.ndarray) -> np.ndarray:
        """Per DOF (6,), whether the braking fallback can still stop the pose ``pose`` moving at
        ``rate`` inside the envelope: ``pose + rate·|rate| / (2 a) <= pos_max`` moving up (and
        the mirror image moving down), ``a`` the fallback's deceleration (the input bounds in
        translation, the angular-acceleration limit on the Euler rates).

        The stop point of full braking never moves out: in translation the plant integrates
        the input exactly (zero-order hold), so the stop point stays where it is; on the
        Euler angles the rate steps by ``a·dt`` per period, which stops ``a·dt²/2`` short of it.
        :meth:`_check` refuses every move after which a DOF is not stoppable, so from every
        accepted state the braking of :meth:`_brake` keeps the pose inside the envelope."""
        stop = self._stop_point(pose, rate)
        return (stop <= self._stop_hi) & (stop >= self._stop_lo)

    def _apply(self, u: np.ndarray) -> PlatformSetpoint:
        checked = self._checked
        if checked is not None and checked[0] is u:          # computed by _check for this u
            _, x_next, sp, legs = checked
        else:
            x_next = self._next_state(u)
            sp = self._setpoint_of(u, x_next)
            legs = inverse_kinematics(self.platform, sp.pose)
        self._checked = None
        if self.svc_state is not None:
            f, w = self._head_motion(u, x_next)
            sickness.svc_advance(self.svc_state, f, w)
        self.x = x_next
        self._legs_x = legs
        self.u_prev = u.copy()
        self._plan_age += 1
        return sp

    def _fallback(self) -> np.ndarray:
        """The tail of the last accepted plan if it passes the limit check, else braking."""
        if self._plan is not None:
            starts = references.stage_start_ticks(self.h_s, self.dt_s)
            if self._plan_age <= starts[-1] + round(self.h_s[-1] / self.dt_s) - 1:
                j = int(np.searchsorted(starts, self._plan_age, side="right") - 1)
                u = np.clip(self._plan[j], self._u_lo, self._u_hi)
                if self._check(u) is None:
                    self.fallback_kinds["tail"] += 1
                    return u
        self.fallback_kinds["brake"] += 1
        u = self._brake()
        self._check(u)            # the brake's setpoint, for _apply (stoppable by construction)
        return u

    def _brake(self) -> np.ndarray:
        """Braking/wash-back input: stop translational motion at the acceleration limits, drive
        the Euler rates towards a slow return to neutral within the rate and angular-acceleration
        limits, tilt back at most at the tilt-rate limit. If that would leave the legs unable to
        stop inside the stroke (:meth:`_legs_stoppable`), every DOF brakes at its limit."""
        u = self._brake_input(full=False)
        sp = self._setpoint_of(u, self._next_state(u))
        if self._legs_stoppable(sp.pose, sp.rate):
            return u
        return self._brake_input(full=True)

    def _brake_input(self, full: bool) -> np.ndarray:
        """:meth:`_brake`'s input: the gentle wash-back where each DOF stays stoppable, or (``full``)
        every DOF braking at its limit (the Euler rates towards zero by the angular-acceleration
        step, tilt and rotation split as the gentle brake does)."""
        x, dt = self.x, self.dt_s
        u = np.zeros(mpc_model.NU)
        v_target = np.clip(-0.5 * x[mpc_model.POS], -0.05, 0.05)
        u[mpc_model.U_ACC] = np.clip((v_target - x[mpc_model.VEL]) / dt, self._u_lo[mpc_model.U_ACC], self._u_hi[mpc_model.U_ACC])
        # a DOF this would leave unable to stop inside the envelope brakes at its limit instead
        # (which, from the stoppable state every accepted move left, keeps it stoppable)
        x_next = self._next_state(u)
        keep = self._stoppable(x_next[_POSE_COLS], np.concatenate([x_next[mpc_model.VEL], np.zeros(3)]))[:3] & (not full)
        v = x[mpc_model.VEL]
        stop = np.where(v > 0.0, self._u_lo[mpc_model.U_ACC], self._u_hi[mpc_model.U_ACC])   # at the limit
        if full:                    # against the velocity, to rest and not beyond (none at rest)
            stop = np.where(v == 0.0, 0.0, np.where(np.abs(v) < np.abs(stop) * dt, -v / dt, stop))
        u[mpc_model.U_ACC] = np.where(keep, u[mpc_model.U_ACC], stop)
        tilt_max = self.params.tilt_rate_max_radps
        tilt_want = np.clip(-0.5 * x[mpc_model.TILT], -tilt_max, tilt_max)
        rot_angle = x[mpc_model.ANG].copy()
        rot_angle[:2] -= x[mpc_model.TILT]
        w_prev = mpc_model.total_rates(self.u_prev)
        w_target = np.clip(-0.5 * rot_angle, -math.radians(2.0), math.radians(2.0))
        w_target[:2] += tilt_want
        # the total Euler rates: within the angular-acceleration window of the last ones and the
        # rate limits (rotation cue + tilt bounds), which the last rates were inside
        rot_lo, rot_hi = self._u_lo[mpc_model.U_ROT], self._u_hi[mpc_model.U_ROT]
        w_max = rot_hi.copy()
        w_max[:2] += tilt_max
        w = w_prev + np.clip(w_target - w_prev, -self._rate_step, self._rate_step)
        w = np.clip(w, -w_max, w_max)
        # an Euler angle this rate would leave unable to stop inside the envelope: full braking
        keep = self._stoppable(np.concatenate([np.zeros(3), x[mpc_model.ANG] + w * dt]), np.concatenate([np.zeros(3), w]))[3:] & (not full)
        w = np.where(keep, w, w_prev - np.sign(w_prev) * np.minimum(np.abs(w_prev), self._rate_step))
        # split them into tilt and rotation cue, each inside its bounds, so that their sum (what
        # the acceleration limit sees) is exactly w
        tilt = np.clip(tilt_want, np.maximum(w[:2] - rot_hi[:2], -tilt_max), np.minimum(w[:2] - rot_lo[:2], tilt_max))
        u[mpc_model.U_TILT] = tilt
        rot = w.copy()
        rot[:2] -= tilt
        u[mpc_model.U_ROT] = np.clip(rot, rot_lo, rot_hi)
        return u


#: The sickness term's zero references (the data vector's last entry, read for every one).
_ZERO = np.zeros(1)
#: Columns of the plant state holding the platform pose (x y z roll pitch yaw).
_POSE_COLS = np.r_[mpc_model.POS, mpc_model.ANG]
#: Total Euler-angle rates of an input vector: _RATE_T @ u (rotation + tilt rates, rad/s).
_RATE_T = mpc_model.rate_matrix()


def _interp_matrix(t_nodes: np.ndarray, t_query: np.ndarray) -> np.ndarray:
    """(len(t_query), len(t_nodes)) matrix W with ``W @ v = np.interp(t_query, t_nodes, v)``."""
    eye = np.eye(len(t_nodes))
    return np.column_stack([np.interp(t_query, t_nodes, eye[j]) for j in range(len(t_nodes))])


def new_solver(params: MpcParams) -> "piqp.SparseSolver":
    """A PIQP sparse solver with the settings of ``params`` (the MPC's, and its cross-checks')."""
    solver = piqp.SparseSolver()
    s = solver.settings
    s.eps_abs = params.eps_abs
    s.eps_rel = params.eps_rel
    s.max_iter = params.max_iter
    s.kkt_solver = getattr(piqp.KKTSolver, params.kkt_solver)
    s.check_duality_gap = params.check_duality_gap
    s.compute_timings = False
    s.verbose = False
    return solver


def setpoint_violation(platform, sp: PlatformSetpoint, tilt_rate_radps: np.ndarray,
                       tilt_rate_max_radps: float, tol: float = LIMIT_TOL, *,
                       legs_prev: np.ndarray | None = None, dt_s: float = 0.0,
                       leg_margin_m: float = 0.0) -> str | None:
    """Name of the first platform limit ``sp`` violates (pose, rate, accel, tilt rate, legs
    inside the stroke less ``leg_margin_m`` at each end, and with ``legs_prev``, the legs of the
    pose ``dt_s`` before, the legs' rate) or None."""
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
    if np.any(legs < platform.len_min_m + leg_margin_m - tol) or np.any(legs > platform.len_max_m - leg_margin_m + tol):
        return "legs"
    if legs_prev is not None and np.any(np.abs(legs - legs_prev) > (platform.vel_max_mps + tol) * dt_s):
        return "leg_rate"
    return None




def _group_qp(g: mpc_model.AxisGroup, plant: mpc_model.Plant, h_s: np.ndarray, disc: str, weights: mpc_qp.QpWeights,
              lim: PlatformLimits, n_groups: int, felt_bound: bool = True,
              force: tuple[np.ndarray, np.ndarray, float] | None = None,
              svc: tuple[mpc_model.SvcTerm, int, float] | None = None) -> tuple[mpc_qp.Qp, LegRows]:
    """The QP of axis group ``g``: its block of the plant, weights and limits; its leg rows.
    ``force``: the group's force rows ``(on the inputs, on their change per second, default bound)``
    (:meth:`ForceRows.qp_rows`; None: no force rows). ``svc``: ``(term, group index, weight)`` of
    the sickness term: the group's SVC states are appended to its states (after the plant's, free,
    in no limit) and its conflict axes to its outputs, tracked to zero with ``weight``."""
    xs, us, ys = g.states, g.inputs, g.outputs
    a, b, c = plant.a[np.ix_(xs, xs)], plant.b[np.ix_(xs, us)], plant.c[np.ix_(ys, xs)]
    d = plant.d[np.ix_(ys, us)]
    nx_p = len(xs)
    if svc is not None:
        term, gi, weight = svc
        st, ax = term.group_states[gi], term.group_axes[gi]
        a = np.block([[a, np.zeros((nx_p, len(st)))], [term.a_sx[np.ix_(st, xs)], term.a_ss[np.ix_(st, st)]]])
        b = np.vstack([b, term.b_s[np.ix_(st, us)]])
        c = scipy.linalg.block_diag(c, term.c_s[np.ix_(ax, st)])
        d = np.vstack([d, term.d_s[np.ix_(ax, us)]])
    pad = lambda m: np.hstack([m, np.zeros((m.shape[0], a.shape[0] - nx_p))])       # noqa: E731
    free = lambda v, fill: np.concatenate([v, np.full(a.shape[0] - nx_p, fill)])    # noqa: E731
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    stages = []
    for hk in h_s:
        kk = round(float(hk), 12)
        if kk not in cache:
            cache[kk] = mpc_model.discretise(a, b, float(hk), disc)
        stages.append(cache[kk])
    w_rows, w_e = mpc_model.restrict_rows(weights.w_e, g, "wash-back")
    b_rows, box_e = mpc_model.restrict_rows(lim.box_e, g, "soft limit")
    r_rows, rate_t = mpc_model.restrict_rows(mpc_model.rate_matrix(), g, "angular-rate", columns="inputs")
    f_rows, felt_e = mpc_model.restrict_rows(plant.c[:3], g, "felt-rate")
    if not np.array_equal(f_rows, r_rows):
        raise ValueError(f"{g.name}: felt-rate rows {f_rows} are not the rate rows {r_rows}")
    leg_e = np.zeros((6, mpc_model.NX))
    leg_e[:, mpc_model.POS] = lim.leg_j[:, :3]
    leg_e[:, mpc_model.ANG] = lim.leg_j[:, 3:]
    legs = LegRows.of(leg_e[:, xs])
    lo0, hi0 = legs.bounds(np.tile(lim.leg_lo / n_groups, (1, 1)), np.tile(lim.leg_hi / n_groups, (1, 1)))
    q = weights.q[ys] if svc is None else np.concatenate([weights.q[ys], np.full(len(svc[0].group_axes[svc[1]]), svc[2])])
    gw = mpc_qp.QpWeights(q=q, w_e=pad(w_e), w=weights.w[w_rows], s=weights.s[us], r=weights.r[us],
                     slack_l1=weights.slack_l1, slack_l2=weights.slack_l2,
                     slack_leg_l1=weights.slack_leg_l1, slack_felt_l1=weights.slack_felt_l1,
                     slack_force_l1=weights.slack_force_l1)
    gl = mpc_qp.QpLimits(u_lo=lim.u_lo[us], u_hi=lim.u_hi[us], node1_lo=free(lim.node1_lo[xs], -np.inf),
                    node1_hi=free(lim.node1_hi[xs], np.inf), soft_e=pad(box_e), soft_lo=lim.box_lo[b_rows],
                    soft_hi=lim.box_hi[b_rows], leg_e=pad(legs.rows), leg_lo=lo0[0], leg_hi=hi0[0], rate_t=rate_t,
                    rate_step_max=lim.rate_step[r_rows], rate_abs_max=lim.rate_max[r_rows],
                    node_lo=free(lim.node_lo[xs], -np.inf), node_hi=free(lim.node_hi[xs], np.inf),
                    felt_e=pad(felt_e) if felt_bound else None, felt_abs_max=lim.rate_max[r_rows],
                    force_acc=None if force is None else force[0], force_rate=None if force is None else force[1],
                    force_abs_max=1.0 if force is None else force[2])
    return mpc_qp.build_qp(stages, h_s, c, gw, gl, d_out=d), legs
