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

The platform is assumed to follow the setpoints: the plant state advances with the applied input.

Fallback (documented contract, never a setpoint outside a limit): when PIQP does not return
``PIQP_SOLVED`` or its first move fails the limit check, the next input of the last accepted plan
is used if it still passes the check; otherwise a braking/wash-back input (velocity to zero at the
acceleration limits, Euler rates towards slow wash-back within the rate and angular-acceleration
limits). The status is ``"fallback:<reason>"``; :attr:`MpcCueing.status_counts` counts every status.
Any group's non-solved status is a failed step. A NaN vehicle motion is replaced by the last valid
one (status ``"fallback:nan"``).
"""

from __future__ import annotations

import math
import time
import warnings
from collections import Counter
from dataclasses import dataclass, field
from typing import Literal, Mapping, Sequence

import numpy as np
import piqp

from hil.config import check_range, from_dict
from hil.cueing import mpc_model as M
from hil.cueing import mpc_qp as Q
from hil.cueing.mpc_active import ActiveSetQp
from hil.cueing import references as R
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.errors import ConfigError
from hil.platform.kinematics import inverse_kinematics
from hil.perception import VestibularParams

__all__ = ["MpcParams", "MpcCueing", "create", "new_solver", "setpoint_violation", "LIMIT_TOL"]

#: Tolerance of the limit check (SI units of each limit).
LIMIT_TOL = 1e-7
#: Hard node-1 limits are this far inside the envelope, so solver tolerances cannot cross it.
_HARD_INSET = 1e-4

_STATUS_NAMES = {getattr(piqp, n): n for n in dir(piqp) if n.startswith("PIQP_")}

Vec3 = tuple[float, float, float]


#: Default horizon of the references that predict (``"decay"``, ``"hold"``, the bicycle methods):
#: 3 x 10 ms + 3 x 50 ms + 2 x 200 ms + 5 x 500 ms = 3.08 s in 13 stages.
GRID: tuple[tuple[int, float], ...] = ((3, 0.01), (3, 0.05), (2, 0.2), (5, 0.5))
#: Default horizon of the references with a preview of the future (``"oracle"``, ``"road"``):
#: 3 x 10 ms + 3 x 50 ms + 3 x 200 ms + 2 x 500 ms + 3 x 1 s = 4.78 s in 14 stages. A known
#: future is worth planning further for: a tilt held through a long bend needs seconds to
#: return at sub-threshold rates, and over 3.08 s the MPC saw the next bend too late (standard
#: suite offline with preview, train / held out / false-cue s: 3.08 s 0.302 / 0.337 / 94, this
#: grid 0.290 / 0.326 / 88). A predicted future is not: ``"decay"`` over 4.78 s made 130 s of
#: false cues against 104 s over 3.08 s.
PREVIEW_GRID: tuple[tuple[int, float], ...] = ((3, 0.01), (3, 0.05), (3, 0.2), (2, 0.5), (3, 1.0))


@dataclass(frozen=True)
class MpcParams:
    """Parameters of the MPC cueing algorithm (``[cueing.mpc]``), SI units.

    Weights are per unit of the signal squared, time-weighted by stage length (see
    :mod:`hil.cueing.mpc_qp`). Order of 3-tuples: x, y, z or roll, pitch, yaw.
    """

    #: Horizon grid as (number of stages, stage length s); the first stage must be ``dt_s`` long
    #: and every stage a multiple of it. Default 3 x 10 ms + 3 x 50 ms + 2 x 200 ms + 5 x 500 ms
    #: = 3.08 s in 13 stages (:data:`GRID`): fine where the first moves are decided, coarse for
    #: the wash-back. Unset, it depends on the reference: the references with a preview of the
    #: future (``"oracle"``, ``"road"``) plan over :data:`PREVIEW_GRID` (4.78 s), the others
    #: over :data:`GRID`; set, it is used with every reference.
    grid: tuple[tuple[int, float], ...] | None = None
    #: Discretisation of every stage: exact zero-order hold or forward Euler.
    discretisation: Literal["zoh", "euler"] = "zoh"
    #: Reference method (Augusto & Loureiro 2009, §2.2; ``"road"``: :mod:`hil.cueing.references`).
    #: Default ``"decay"``: a driver's accelerations and turns last about a second, not the whole
    #: 3 s horizon that ``"hold"`` assumes (standard suite, offline: mean score 0.48 -> 0.39 on
    #: the train drives, 0.49 -> 0.41 held out).
    reference: Literal["hold", "decay", "bicycle_hold", "bicycle_ramp", "oracle", "road"] = "decay"
    #: Time constants of the ``"decay"`` reference, s: what is new in the vehicle's specific force
    #: (x, y, z, relative to rest) and angular velocity (roll, pitch, yaw) is expected to return
    #: as exp(-t / tau) to the part that has lasted (below). Road-induced heave is short-lived.
    decay_force_s: Vec3 = (0.7, 0.7, 0.1)
    decay_rate_s: Vec3 = (0.7, 0.7, 0.7)
    #: ``"decay"``: the part of the inputs that has lasted is their first-order low-pass with this
    #: time constant, s, and is held over the horizon: a transient is expected to end, an input
    #: that has lasted seconds (a long braking, a long bend) to go on, as ``"hold"`` expects.
    decay_level_s: float = 10.0
    #: ``"bicycle_hold"`` / ``"bicycle_ramp"``: the bicycle model's prediction is blended back to
    #: the held motion with weight exp(-t / bicycle_blend_s), s (a linear model seconds ahead is
    #: worse than holding).
    bicycle_blend_s: float = R.BICYCLE_BLEND_S
    #: Tracking weights on felt angular rate error, 1/(rad/s)^2.
    q_rate: Vec3 = (3000.0, 3000.0, 3000.0)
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
    w_ang: Vec3 = (2.0, 2.0, 0.2)
    w_tilt: tuple[float, float] = (0.0, 0.0)
    #: Soft-limit slack weights (L1 per unit, L2 per unit squared).
    slack_l1: float = 1e3
    slack_l2: float = 1e5
    #: L1 weight of the soft leg-stroke limits' slack, per m. An L1 weight is an exact penalty:
    #: above the limit's Lagrange multiplier the soft limit holds whenever it can. At ``slack_l1``
    #: (1e3) a 1 rad/s pitch-rate reference (far beyond the platform) bought its way through the
    #: 2 cm leg margin, and the platform left the stroke before the braking fallback could stop;
    #: at 1e5 the margin holds (``tests/test_mpc.py``) and the suite's scores are unchanged.
    slack_leg_l1: float = 1e5
    #: Hard limit of the tilt-coordination rate input, rad/s. What the driver feels is bounded by
    #: ``felt_rate_max_radps`` (on tilt plus rotation cue); this only caps the tilt actuation.
    tilt_rate_max_radps: float = math.radians(5.0)
    #: Felt-rotation limit per axis (roll, pitch, yaw), rad/s: wherever the vehicle's felt rate on
    #: an axis (its reference, linear vestibular model) is below that axis' canal threshold
    #: (3.0, 3.6, 2.6 deg/s), the platform's total Euler rate there (rotation cue + tilt) stays
    #: within this bound, so nothing is felt that the vehicle does not give (0.9 x the thresholds,
    #: and roll and pitch below the 3 deg/s tilt-rate threshold of the evaluation).
    felt_rate_max_radps: Vec3 = (math.radians(2.7), math.radians(2.7), math.radians(2.3))
    #: Wherever the vehicle feels no rotation on an axis, the platform's *felt* rate there (the
    #: linear canal output, which lags and overshoots the rate: a tilt reversal from -2.7 to
    #: +2.7 deg/s is felt at 3.3 deg/s) is softly bounded by ``felt_rate_max_radps`` too, with
    #: the L1 slack weight ``slack_felt_l1`` per rad/s and node.
    felt_bound: bool = True
    slack_felt_l1: float = 1e4
    #: Where the vehicle feels no rotation, track a blend of the last plan's own (bounded) felt
    #: rate and the vehicle's: the dead zone of perception in the linear cost
    #: (:meth:`MpcCueing._dead_zone_reference`).
    dead_zone_reference: bool = True
    #: Share of the plan's own felt rate in that blend (the rest is the vehicle's felt rate):
    #: 1 makes sub-threshold platform rotation free (a plan's drift is never pulled back), 0
    #: is ``dead_zone_reference = false``. Standard suite, offline (``decay`` / ``preview``),
    #: mean score train, held-out, false-cue s: 1.0: 0.393, 0.429, 115 / 0.330, 0.386, 137;
    #: 0.9: 0.360, 0.388, 107 / 0.304, 0.348, 114; 0.8: 0.348, 0.381, 146 / 0.299, 0.344,
    #: 131. 0.9 is better on every figure than 1.0; below it the score gains little and the
    #: false cues grow.
    dead_zone_share: float = 0.9
    #: Soft limits on position, velocity and angles sit this fraction inside the envelope.
    envelope_margin: float = 0.05
    #: Hard limits on translational and angular accelerations sit this fraction inside the
    #: envelope: the leg servos lag a commanded acceleration step and briefly overshoot it
    #: (seen as 5 % on the platform FMU in a sway reversal at the full limit).
    accel_margin: float = 0.1
    #: Margin of the (soft) linearised leg-length limits inside the stroke, m; it also covers the
    #: linearisation error (the first move is checked on the exact leg lengths).
    leg_margin_soft_m: float = 0.02
    #: PIQP settings. ``kkt_solver``: PIQP's KKT factorisation (``sparse_ldlt_cond`` condenses
    #: equalities and inequalities into one LDL of the size of z: ~10 % faster here than
    #: ``sparse_ldlt``). ``check_duality_gap``: PIQP's extra stop test on the duality gap; off, a
    #: solve stops on the primal/dual residuals (eps_abs, eps_rel) two iterations earlier with the
    #: objective within ~1e-7 relative (``tools/bench_mpc.py`` reports the difference to OSQP).
    eps_abs: float = 1e-6
    eps_rel: float = 1e-7
    max_iter: int = 100
    kkt_solver: Literal["sparse_ldlt", "sparse_ldlt_eq_cond", "sparse_ldlt_ineq_cond",
                        "sparse_ldlt_cond"] = "sparse_ldlt_cond"
    check_duality_gap: bool = False
    #: Active-set hot start (:mod:`hil.cueing.mpc_active`): each group QP is first solved on the
    #: last step's active set and the result accepted only if it passes the QP's optimality
    #: conditions (then it is the exact optimum); otherwise PIQP solves it, as with ``false``.
    hot_start: bool = True
    #: Active-set changes the hot start may try per group and step before handing over to PIQP.
    hot_start_max_changes: int = 5
    #: The head's lever arm above the platform's centre of rotation in the plant
    #: (:func:`hil.cueing.mpc_model.lever_arm_terms`, ``geometry.head_height_m``): the felt force
    #: of an angular acceleration at the head, which the MPC then cancels with translation
    #: where it is not wanted. Off, the plant feels rotation cues at the joint plane and the
    #: head gets their lever-arm force unplanned (rough road, 1 m lever: felt f_x error 0.38 of
    #: the threshold, see docs/models.md).
    lever_arm: bool = True
    #: Vestibular model of the plant and the references.
    vestibular: VestibularParams = field(default_factory=VestibularParams)

    def __post_init__(self) -> None:
        if self.grid is not None:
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
        check_range("slack_leg_l1", self.slack_leg_l1, 0.0)
        check_range("slack_felt_l1", self.slack_felt_l1, 0.0)
        check_range("decay_level_s", self.decay_level_s, 0.0, 1e3, lo_open=True, unit="s")
        check_range("bicycle_blend_s", self.bicycle_blend_s, 0.0, 1e3, lo_open=True, unit="s")
        for name in ("decay_force_s", "decay_rate_s"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0, 1e3, lo_open=True, unit="s")
        check_range("dead_zone_share", self.dead_zone_share, 0.0, 1.0)
        check_range("tilt_rate_max_radps", self.tilt_rate_max_radps, 0.0, 1.0, lo_open=True, unit="rad/s")
        for i, v in enumerate(self.felt_rate_max_radps):
            check_range(f"felt_rate_max_radps[{i}]", v, 0.0, 1.0, lo_open=True, unit="rad/s")
        check_range("envelope_margin", self.envelope_margin, 0.0, 0.5, hi_open=True)
        check_range("accel_margin", self.accel_margin, 0.0, 0.5, hi_open=True)
        check_range("leg_margin_soft_m", self.leg_margin_soft_m, 0.0, 0.5, unit="m")
        check_range("eps_abs", self.eps_abs, 0.0, 1.0, lo_open=True)
        check_range("eps_rel", self.eps_rel, 0.0, 1.0)
        if self.max_iter < 1:
            raise ValueError(f"max_iter: expected >= 1, found {self.max_iter}")
        if not 0 <= self.hot_start_max_changes <= 100:
            raise ValueError(f"hot_start_max_changes: expected 0..100, found {self.hot_start_max_changes}")

    @property
    def horizon_grid(self) -> tuple[tuple[int, float], ...]:
        """The grid the MPC plans on: ``grid`` if set, else :data:`PREVIEW_GRID` for the
        references with a preview (``"oracle"``, ``"road"``) and :data:`GRID` for the others."""
        if self.grid is not None:
            return tuple(tuple(g) for g in self.grid)
        return PREVIEW_GRID if self.reference in ("oracle", "road") else GRID

    def stage_lengths(self) -> np.ndarray:
        """(N,) stage lengths of :attr:`horizon_grid`, s."""
        return np.concatenate([np.full(c, h) for c, h in self.horizon_grid])

    @staticmethod
    def from_dict(data: Mapping | None, *, key: str = "cueing.mpc", file: str | None = None) -> "MpcParams":
        return from_dict(MpcParams, data, key=key, file=file)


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


@dataclass
class Subproblem:
    """The QP of one axis group, its PIQP solver, its hot start and what its last solve saw
    and returned."""

    group: M.AxisGroup
    qp: Q.Qp
    solver: "piqp.SparseSolver"
    hot: "ActiveSetQp | None" = None         # active-set hot start (None: PIQP only)
    last_data: tuple | None = None           # the arguments of qp_vectors after qp (x_init .. felt_hi) of the last QP
    last_z: np.ndarray | None = None         # solution (None if not solved)
    last_status: object = None
    last_solver: str | None = None           # "hot" or "piqp": who solved the last QP
    last_time_s: float = 0.0                 # wall time of the QP solve alone (hot start and/or PIQP)
    leg_rows: "LegRows | None" = None         # the group's distinct leg rows
    _vectors: tuple | None = field(default=None, repr=False)

    @property
    def last_vectors(self) -> tuple | None:
        """``(c, b, h_l, h_u)`` of the last QP (:func:`hil.cueing.mpc_qp.qp_vectors`)."""
        if self._vectors is None and self.last_data is not None:
            self._vectors = Q.qp_vectors(self.qp, *self.last_data)
        return self._vectors

    @property
    def last_y_ref(self) -> np.ndarray | None:
        return None if self.last_data is None else self.last_data[1]

    @property
    def last_u_prev(self) -> np.ndarray | None:
        return None if self.last_data is None else self.last_data[2]

    def clear(self) -> None:
        """Forget the last QP."""
        self.last_data, self._vectors, self.last_z, self.last_status, self.last_solver = None, None, None, None, None

    def cost_constant(self) -> float:
        """The constant of the last QP's cost left out of ``c`` (full cost = objective + this >= 0)."""
        if self.last_y_ref is None:
            return 0.0
        return Q.objective_constant(self.qp, self.last_y_ref, self.last_u_prev)


class MpcCueing:
    """MPC cueing algorithm; owns the plant state, the reference state and the PIQP solvers.

    Attributes
    ----------
    subproblems : one :class:`Subproblem` per axis group (QP, solver, last vectors and solution).
    status_counts : Counter of setpoint statuses (``"ok"``, ``"fallback:<reason>"``).
    fallback_kinds : Counter of fallbacks used (``"tail"``, ``"brake"``).
    solver_counts : Counter of group QPs solved by the hot start (``"hot"``) and by PIQP (``"piqp"``).
    last_qp_time_s : wall time of the last step's QP solves alone (hot start and PIQP), s.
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
        self._node_t = np.concatenate([[0.0], np.cumsum(self.h_s)])
        self._interp: dict[int, np.ndarray] = {}
        self.plant = M.build_plant(params.vestibular,
                                   head_height_m=platform.head_height_m if params.lever_arm else 0.0)
        self.g_mps2 = params.vestibular.g_mps2
        lim = _limits(params, platform, file, key)
        self._lim = lim
        self._u_lo, self._u_hi = lim.u_lo, lim.u_hi
        self._rate_step = lim.rate_step * self.dt_s
        self._leg_j = lim.leg_j
        disc = params.discretisation
        self._a_dt, self._b_dt = M.discretise(self.plant.a, self.plant.b, self.dt_s, disc)
        self.groups = M.axis_groups()
        M.check_separable(self.plant.a, self.plant.b, self.plant.c, self.groups, self.plant.d)
        weights = _weights(params)
        self.subproblems: list[Subproblem] = []
        for g in self.groups:
            qp, leg_rows = _group_qp(g, self.plant, self.h_s, disc, weights, lim, len(self.groups),
                                     felt_bound=params.felt_bound)
            solver = new_solver(params)
            c, b, h_l, h_u = Q.qp_vectors(qp, np.zeros(qp.nx), np.zeros((len(self.h_s), len(g.outputs))),
                                          np.zeros(qp.nu))
            solver.setup(qp.P, c, qp.A, b, qp.G, h_l, h_u, qp.x_l, qp.x_u)
            hot = None
            if params.hot_start:
                try:
                    hot = ActiveSetQp(qp, max_changes=params.hot_start_max_changes)
                except ValueError as exc:          # ill-conditioned weights: PIQP alone, as documented
                    warnings.warn(f"MPC {g.name} group: no hot start ({exc})", RuntimeWarning, stacklevel=2)
            self.subproblems.append(Subproblem(g, qp, solver, hot=hot, leg_rows=leg_rows))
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
        self._leg_min_tol, self._leg_max_tol = pf.len_min_m - tol, pf.len_max_m + tol
        self.ref_model = R.ReferenceModel(self.plant, self.h_s, self.dt_s, disc)
        #: ``"decay"``: the reference's input response for the decaying inputs, built once
        self._decay_gamma = (self.ref_model.scaled_gamma(R.decay_input_weights(
            self.h_s, params.decay_rate_s + params.decay_force_s)) if params.reference == "decay" else None)
        self._level_gain = -math.expm1(-self.dt_s / params.decay_level_s)    # exact first-order step
        # felt-rotation bounds: which of (roll, pitch, yaw) each group's rate rows are, thresholds,
        # and how far the rates can fall by the end of each stage at the angular-acceleration limit
        self._group_rate_axes = [np.flatnonzero(np.any(M.rate_matrix()[:, g.inputs] != 0.0, axis=1))
                                 for g in self.groups]
        self._canal_thr = np.asarray(params.vestibular.thresholds_radps, float)
        self._felt_max = np.asarray(params.felt_rate_max_radps, float)
        self._c_rate = self.plant.c[:3]
        self._reach_drop = np.cumsum(self.h_s)[:, None] * lim.rate_step[None, :]
        self.status_counts: Counter[str] = Counter()
        self.fallback_kinds: Counter[str] = Counter()
        self.solver_counts: Counter[str] = Counter()
        self._injected_status = None
        self.reset()

    @property
    def preview_needs(self) -> str | None:
        """What the reference method needs from the scenario (:data:`hil.cueing.references.NEEDS`)."""
        return R.NEEDS[self.params.reference]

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
        self.x = np.zeros(M.NX)
        self.u_prev = np.zeros(M.NU)
        self.ref_model.reset()
        self._level = np.zeros(6)                     # "decay": the lasting part of the inputs
        self._last_valid: VehicleMotion | None = None
        self._previous: VehicleMotion | None = None
        self._plan: np.ndarray | None = None          # (N, 8) inputs of the last accepted plan
        self._xplan: np.ndarray | None = None         # (N+1, 26) its states at the nodes
        self._plan_age = 0                            # periods since that plan was computed
        self._checked = None                          # (u, next state, setpoint) of the last check
        self.last_qp_time_s = 0.0
        self.last_status = None
        for sub in self.subproblems:
            sub.clear()
            if sub.hot is not None:
                sub.hot.reset()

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
        if p.reference == "hold":              # one product, no (N, 6) inputs
            y_ref = self.ref_model.outputs_held(R.vestibular_input(motion, self.g_mps2))
        elif p.reference == "decay":           # the lasting part held, the rest decaying
            u0 = R.vestibular_input(motion, self.g_mps2)
            level = self._level = self._level + self._level_gain * (u0 - self._level)
            y_ref = self.ref_model.outputs_held(level) + (self._decay_gamma @ (u0 - level)).reshape(-1, M.NY)
        else:
            inputs = R.predict_inputs(p.reference, motion, self.h_s, self.dt_s, self.g_mps2,
                                      preview=preview, previous=self._previous, decay_s=p.decay_rate_s + p.decay_force_s,
                                      bicycle_blend_s=p.bicycle_blend_s)
            y_ref = self.ref_model.outputs(inputs)
        row_bounds = self._group_row_budgets()
        rate_lo, rate_hi = self._felt_rate_bounds(y_ref)
        self.last_rate_bound_radps = rate_hi[0]
        felt_hi = np.where(np.abs(y_ref[:, :3]) >= self._canal_thr, self._lim.rate_max, self._felt_max)
        if p.dead_zone_reference:
            y_ref = self._dead_zone_reference(y_ref)
        n = len(self.h_s)
        plan = np.empty((n, M.NU))
        xplan = np.empty((n + 1, M.NX))
        status = piqp.PIQP_SOLVED
        self.last_qp_time_s = 0.0
        for gi, sub in enumerate(self.subproblems):
            g = sub.group
            lo_g, hi_g = row_bounds[gi]
            r_ax = self._group_rate_axes[gi]
            data = (self.x[g.states], y_ref[:, g.outputs], self.u_prev[g.inputs], lo_g, hi_g,
                    rate_lo[:, r_ax], rate_hi[:, r_ax], -felt_hi[:, r_ax], felt_hi[:, r_ax])
            sub.clear()
            sub.last_data = data
            t_qp = time.perf_counter()
            z = None
            if sub.hot is not None and self._injected_status is None:
                z = sub.hot.solve(*data)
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
            plan[:, g.inputs] = Q.input_plan(sub.qp, z)
            xplan[:, g.states] = Q.state_plan(sub.qp, z)
        self.last_status = status
        u = None
        if status == piqp.PIQP_SOLVED:
            cand = np.minimum(np.maximum(plan[0], self._u_lo), self._u_hi)     # np.clip, cheaper
            problem = self._check(cand)
            if problem is None:
                u = cand
                self._plan, self._xplan, self._plan_age = plan, xplan, 0
            else:
                reasons.append(f"limit-{problem}")
        else:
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
        quiet = np.abs(y_ref[:, :3]) < self._canal_thr
        out = y_ref.copy()
        a = self.params.dead_zone_share
        own = np.clip(plat, -self._felt_max, self._felt_max)
        out[:, :3] = np.where(quiet, a * own + (1.0 - a) * y_ref[:, :3], y_ref[:, :3])
        return out

    def _felt_rate_bounds(self, y_ref: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds (N, 3) of the platform's total Euler rates (roll, pitch, yaw) per stage, rad/s.

        On an axis where the vehicle's felt rate at the stage's end node (``y_ref``, linear
        vestibular model) is below the canal threshold, the total rate is bounded by
        ``felt_rate_max_radps``; elsewhere by the rate limit only (the tracking cost decides).
        A bound is never tighter than the angular-acceleration limit can reach from the current
        rate (``|w_prev| - a_max t``), so the QP stays feasible after the vehicle's rotation ends.
        """
        felt = np.abs(y_ref[:, :3]) >= self._canal_thr
        w_prev = np.abs(_RATE_T @ self.u_prev)
        reach = np.maximum(w_prev[None, :] - self._reach_drop, 0.0) + 1e-6
        hi = np.where(felt, self._lim.rate_max, np.maximum(self._felt_max, reach))
        hi = np.minimum(hi, self._lim.rate_max)
        return -hi, hi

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
        """``_row_budgets(*_leg_budgets())`` in fewer operations (the form the step uses).

        A row of a group is a leg ``i`` (sign +1) or its mirror (sign -1) with the same part
        ``rowpart`` of the length change; its upper bound is ``rowpart`` plus the smallest free
        share of its members (``free_hi`` of a +1 member, ``free_lo`` of a -1 member), its lower
        bound ``rowpart`` minus the smallest of the others; the free shares are the same for
        every group: ``(len_max_soft - l(p)) / n_groups`` and ``(l(p) - len_min_soft) / n_groups``."""
        pose = self._predicted_pose()
        legs = inverse_kinematics(self.platform, pose)
        self._last_pose_legs = (pose, legs)
        free = np.concatenate([self._len_hi_soft - legs, legs - self._len_lo_soft], axis=1)
        free *= 1.0 / len(self.subproblems)
        rowpart = pose @ self._row_j                       # (N, groups * m)
        hi = rowpart + free[:, self._row_cols_hi].min(axis=2)
        lo = rowpart - free[:, self._row_cols_lo].min(axis=2)
        return [(lo[:, sl], hi[:, sl]) for sl in self._leg_row_slices]

    def _row_budgets(self, lo: np.ndarray, hi: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per-leg budgets (groups, N, 6) -> each group's leg-row bounds (N, m_g), as
        :meth:`LegRows.bounds` for every group at once."""
        n_g, n = lo.shape[0], lo.shape[1]
        lo_c = np.concatenate([lo, -hi], axis=2).transpose(1, 0, 2).reshape(n, n_g * 12)
        hi_c = np.concatenate([hi, -lo], axis=2).transpose(1, 0, 2).reshape(n, n_g * 12)
        lo_r = lo_c[:, self._leg_cols].max(axis=2)
        hi_r = hi_c[:, self._leg_cols].min(axis=2)
        return [(lo_r[:, sl], hi_r[:, sl]) for sl in self._leg_row_slices]

    def _next_state(self, u: np.ndarray) -> np.ndarray:
        return self._a_dt @ self.x + self._b_dt @ u

    def _setpoint_of(self, u: np.ndarray, x_next: np.ndarray) -> PlatformSetpoint:
        w = _RATE_T @ u                                   # total Euler rates (M.total_rates)
        rate = np.concatenate([x_next[M.VEL], w])
        accel = np.concatenate([u[M.U_ACC], (w - _RATE_T @ self.u_prev) / self.dt_s])
        return PlatformSetpoint(x_next[_POSE_COLS], rate, accel)

    def _check(self, u: np.ndarray) -> str | None:
        """Name of the first limit the input ``u`` would violate at the next node, or None."""
        x_next = self._next_state(u)
        sp = self._setpoint_of(u, x_next)
        self._checked = (u, x_next, sp)
        v = np.concatenate((sp.pose, sp.rate, sp.accel, u[M.U_TILT]))
        if (v >= self._box_lo).all() and (v <= self._box_hi).all():         # fast path
            legs = inverse_kinematics(self.platform, sp.pose)
            if legs.min() >= self._leg_min_tol and legs.max() <= self._leg_max_tol:
                return None
        return setpoint_violation(self.platform, sp, u[M.U_TILT], self.params.tilt_rate_max_radps)

    def _apply(self, u: np.ndarray) -> PlatformSetpoint:
        checked = self._checked
        if checked is not None and checked[0] is u:          # computed by _check for this u
            _, x_next, sp = checked
        else:
            x_next = self._next_state(u)
            sp = self._setpoint_of(u, x_next)
        self._checked = None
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
        tilt_want = np.clip(-0.5 * x[M.TILT], -tilt_max, tilt_max)
        rot_angle = x[M.ANG].copy()
        rot_angle[:2] -= x[M.TILT]
        w_prev = M.total_rates(self.u_prev)
        w_target = np.clip(-0.5 * rot_angle, -math.radians(2.0), math.radians(2.0))
        w_target[:2] += tilt_want
        # the total Euler rates: within the angular-acceleration window of the last ones and the
        # rate limits (rotation cue + tilt bounds), which the last rates were inside
        rot_lo, rot_hi = self._u_lo[M.U_ROT], self._u_hi[M.U_ROT]
        w_max = rot_hi.copy()
        w_max[:2] += tilt_max
        w = w_prev + np.clip(w_target - w_prev, -self._rate_step, self._rate_step)
        w = np.clip(w, -w_max, w_max)
        # split them into tilt and rotation cue, each inside its bounds, so that their sum (what
        # the acceleration limit sees) is exactly w
        tilt = np.clip(tilt_want, np.maximum(w[:2] - rot_hi[:2], -tilt_max), np.minimum(w[:2] - rot_lo[:2], tilt_max))
        u[M.U_TILT] = tilt
        rot = w.copy()
        rot[:2] -= tilt
        u[M.U_ROT] = np.clip(rot, rot_lo, rot_hi)
        return u


#: Columns of the plant state holding the platform pose (x y z roll pitch yaw).
_POSE_COLS = np.r_[M.POS, M.ANG]
#: Total Euler-angle rates of an input vector: _RATE_T @ u (rotation + tilt rates, rad/s).
_RATE_T = M.rate_matrix()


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
                       tilt_rate_max_radps: float, tol: float = LIMIT_TOL) -> str | None:
    """Name of the first platform limit ``sp`` violates (pose, rate, accel, tilt rate, legs) or None."""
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
                       slack_l1=p.slack_l1, slack_l2=p.slack_l2, slack_leg_l1=p.slack_leg_l1,
                       slack_felt_l1=p.slack_felt_l1)


@dataclass(frozen=True)
class _Limits:
    """The platform envelope as the MPC sees it, on the full plant (split per group later)."""

    u_lo: np.ndarray            # (8,) hard input bounds
    u_hi: np.ndarray
    node1_lo: np.ndarray        # (26,) hard state bounds at node 1
    node1_hi: np.ndarray
    box_e: np.ndarray           # (9, 26) soft position, velocity and angle rows
    box_lo: np.ndarray
    box_hi: np.ndarray
    leg_j: np.ndarray           # (6, 6) leg Jacobian at neutral, legs x pose
    l0: np.ndarray              # (6,) neutral leg lengths, m
    leg_lo: np.ndarray          # (6,) usable (soft) leg-length change from neutral, m
    leg_hi: np.ndarray
    rate_step: np.ndarray       # (3,) angular acceleration limit, rad/s^2
    rate_max: np.ndarray        # (3,) total Euler-rate limit, rad/s
    node_lo: np.ndarray         # (26,) hard state bounds at nodes 2..N (the Euler angles)
    node_hi: np.ndarray


def _limits(p: MpcParams, platform, file, key) -> _Limits:
    """QP limits from the platform envelope; raise ConfigError when neutral would be infeasible."""
    from hil.platform.kinematics import inverse_kinematics, leg_jacobian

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
    for i in range(3):
        if not p.felt_rate_max_radps[i] < vel_max[3 + i]:
            raise ConfigError(f"expected < the rate limit {vel_max[3 + i]:.4g} rad/s of DOF {3 + i}, found "
                              f"{p.felt_rate_max_radps[i]}", file=file, key=f"{key}.felt_rate_max_radps")
    tilt = p.tilt_rate_max_radps
    if not tilt < min(vel_max[3], vel_max[4]):
        raise ConfigError(f"expected < the roll/pitch rate limits {vel_max[3]:.4g}, {vel_max[4]:.4g} rad/s, "
                          f"found {tilt}", file=file, key=f"{key}.tilt_rate_max_radps")
    acc_keep = 1.0 - p.accel_margin
    u_lo = np.concatenate([acc_min[:3] * acc_keep, -(vel_max[3:5] - tilt), [-vel_max[5]], [-tilt, -tilt]])
    u_hi = -u_lo
    u_hi[:3] = acc_max[:3] * acc_keep
    neutral = np.zeros(6)
    l0 = inverse_kinematics(platform, neutral)
    j = leg_jacobian(platform, neutral)
    for name, m in (("leg_margin_soft_m", p.leg_margin_soft_m),):
        if not (np.all(platform.len_min_m + m < l0) and np.all(l0 < platform.len_max_m - m)):
            raise ConfigError(f"neutral legs {l0.min():.4f}..{l0.max():.4f} m are not inside the stroke "
                              f"[{platform.len_min_m}, {platform.len_max_m}] m shrunk by {m} m",
                              file=file, key=f"{key}.{name}")
    shrink = 1.0 - p.envelope_margin
    box_e = np.zeros((9, M.NX))
    box_e[0:3, M.POS] = np.eye(3)
    box_e[3:6, M.VEL] = np.eye(3)
    box_e[6:9, M.ANG] = np.eye(3)
    box_lo = np.concatenate([pos_min[:3] * shrink, -vel_max[:3] * shrink, pos_min[3:] * shrink])
    box_hi = np.concatenate([pos_max[:3] * shrink, vel_max[:3] * shrink, pos_max[3:] * shrink])
    ms = p.leg_margin_soft_m
    node1_lo = np.full(M.NX, -np.inf)
    node1_hi = np.full(M.NX, np.inf)
    node1_lo[M.POS], node1_hi[M.POS] = pos_min[:3] + _HARD_INSET, pos_max[:3] - _HARD_INSET
    node1_lo[M.VEL], node1_hi[M.VEL] = -vel_max[:3] + _HARD_INSET, vel_max[:3] - _HARD_INSET
    node1_lo[M.ANG], node1_hi[M.ANG] = pos_min[3:] + _HARD_INSET, pos_max[3:] - _HARD_INSET
    rate_step = acc_keep * np.minimum(-acc_min[3:], acc_max[3:])
    node_lo = np.full(M.NX, -np.inf)
    node_hi = np.full(M.NX, np.inf)
    node_lo[M.ANG], node_hi[M.ANG] = node1_lo[M.ANG], node1_hi[M.ANG]
    return _Limits(u_lo=u_lo, u_hi=u_hi, node1_lo=node1_lo, node1_hi=node1_hi, box_e=box_e,
                   box_lo=box_lo, box_hi=box_hi, leg_j=j, l0=l0, leg_lo=platform.len_min_m + ms - l0,
                   leg_hi=platform.len_max_m - ms - l0, rate_step=rate_step,
                   rate_max=vel_max[3:] - _HARD_INSET, node_lo=node_lo, node_hi=node_hi)


def _group_qp(g: M.AxisGroup, plant: M.Plant, h_s: np.ndarray, disc: str, weights: Q.QpWeights,
              lim: _Limits, n_groups: int, felt_bound: bool = True) -> tuple[Q.Qp, LegRows]:
    """The QP of axis group ``g``: its block of the plant, weights and limits; its leg rows."""
    xs, us, ys = g.states, g.inputs, g.outputs
    a, b, c = plant.a[np.ix_(xs, xs)], plant.b[np.ix_(xs, us)], plant.c[np.ix_(ys, xs)]
    d = plant.d[np.ix_(ys, us)]
    cache: dict[float, tuple[np.ndarray, np.ndarray]] = {}
    stages = []
    for hk in h_s:
        kk = round(float(hk), 12)
        if kk not in cache:
            cache[kk] = M.discretise(a, b, float(hk), disc)
        stages.append(cache[kk])
    w_rows, w_e = M.restrict_rows(weights.w_e, g, "wash-back")
    b_rows, box_e = M.restrict_rows(lim.box_e, g, "soft limit")
    r_rows, rate_t = M.restrict_rows(M.rate_matrix(), g, "angular-rate", columns="inputs")
    f_rows, felt_e = M.restrict_rows(plant.c[:3], g, "felt-rate")
    if not np.array_equal(f_rows, r_rows):
        raise ValueError(f"{g.name}: felt-rate rows {f_rows} are not the rate rows {r_rows}")
    leg_e = np.zeros((6, M.NX))
    leg_e[:, M.POS] = lim.leg_j[:, :3]
    leg_e[:, M.ANG] = lim.leg_j[:, 3:]
    legs = LegRows.of(leg_e[:, xs])
    lo0, hi0 = legs.bounds(np.tile(lim.leg_lo / n_groups, (1, 1)), np.tile(lim.leg_hi / n_groups, (1, 1)))
    gw = Q.QpWeights(q=weights.q[ys], w_e=w_e, w=weights.w[w_rows], s=weights.s[us], r=weights.r[us],
                     slack_l1=weights.slack_l1, slack_l2=weights.slack_l2,
                     slack_leg_l1=weights.slack_leg_l1, slack_felt_l1=weights.slack_felt_l1)
    gl = Q.QpLimits(u_lo=lim.u_lo[us], u_hi=lim.u_hi[us], node1_lo=lim.node1_lo[xs],
                    node1_hi=lim.node1_hi[xs], soft_e=box_e, soft_lo=lim.box_lo[b_rows],
                    soft_hi=lim.box_hi[b_rows], leg_e=legs.rows, leg_lo=lo0[0], leg_hi=hi0[0], rate_t=rate_t,
                    rate_step_max=lim.rate_step[r_rows], rate_abs_max=lim.rate_max[r_rows],
                    node_lo=lim.node_lo[xs], node_hi=lim.node_hi[xs],
                    felt_e=felt_e if felt_bound else None, felt_abs_max=lim.rate_max[r_rows])
    return Q.build_qp(stages, h_s, c, gw, gl, d_out=d), legs
