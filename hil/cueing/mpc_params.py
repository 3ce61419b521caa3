"""The MPC's parameters and what follows from them alone: the horizon grids, the QP's weights and
the platform's envelope as the QP sees it (:class:`PlatformLimits`). The algorithm is
:mod:`hil.cueing.mpc`; the offline bound (:mod:`hil.cueing.bound`) uses the same limits."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal, Mapping

import numpy as np

from hil.config import check_range, from_dict
from hil.cueing import mpc_model
from hil.cueing import mpc_qp
from hil.cueing import references
from hil.errors import ConfigError
from hil.perception import VestibularParams

__all__ = ["GRID", "PREVIEW_GRID", "HARD_INSET", "MpcParams", "PlatformLimits", "platform_limits", "qp_weights",
           "cfg_checker"]

#: Hard node-1 limits are this far inside the envelope, so solver tolerances cannot cross it.
HARD_INSET = 1e-4

#: Most stages a ``grid`` may have in all. The QPs' size, their set-up (the hot start's
#: factorisations) and their solves grow with the stage count: 13 stages (the default) build in
#: seconds and solve in well under a millisecond; 100 stages take ~1 GB and 10-20 s to build, and a
#: solve may already miss a 10 ms cueing period; 200 took 3.5 GB, 100 s, and 56 ms a solve; 2000
#: ran out of memory.
MAX_STAGES = 100
#: Longest horizon a ``grid`` may span, s (the defaults plan 3.08 and 4.78 s ahead; a tilt returns
#: at sub-threshold rates within seconds). The preview the references read is this long too.
MAX_HORIZON_S = 30.0
#: Upper bound of every tracking, input, input-change and wash-back weight (``q_*``, ``s_*``,
#: ``r_*``, ``w_*``): about 30 x the largest of the tuning ranges (``configs/tuning/mpc.toml``:
#: 3e4). Towards it the QPs are so badly scaled that PIQP stops at ``max_iter`` (``q_force`` = 1e5
#: already fails some solves, ``w_pos`` = 1e300 every one), and the run falls back throughout.
MAX_WEIGHT = 1e6
#: Upper bound of the slack weights (``slack_*``; defaults 1e3-1e5): an L1 slack weight is an exact
#: penalty only above the soft limit's multiplier, and solves stay clean up to 1e12; 1e9 leaves
#: the margin.
MAX_SLACK_WEIGHT = 1e9
#: Most PIQP iterations per solve (``max_iter``; default 100, a solve takes 10-30).
MAX_ITER = 100_000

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
    bicycle_blend_s: float = references.BICYCLE_BLEND_S
    #: Saturation of the vehicle's vestibular inputs before they enter the reference, per axis:
    #: angular velocity (roll, pitch, yaw), rad/s, and specific force less its value at rest
    #: (x, y, z: ``f + (0, 0, g)``), m/s^2. A road vehicle's head motion stays well inside
    #: (3 g, 5 rad/s); a telemetry spike of 1e3 m/s^2 and more made the felt references so
    #: large against the platform's centimetres that PIQP declared the (slacked, always
    #: feasible) QPs primal infeasible, as a lab's MCA saturates its input for the same reason.
    input_omega_limit_radps: Vec3 = (5.0, 5.0, 5.0)
    input_force_limit_mps2: Vec3 = (30.0, 30.0, 30.0)
    #: Tracking weights on felt angular rate error, 1/(rad/s)^2.
    q_rate: Vec3 = (3000.0, 3000.0, 3000.0)
    #: Tracking weights on felt specific force error, 1/(m/s^2)^2.
    q_force: Vec3 = (1.0, 1.0, 1.0)
    #: The score's normalisation in the cost, per force channel (x, y, z): the run score divides
    #: each channel's error RMS by ``max(RMS(felt vehicle), threshold)``, so a channel the drive
    #: does not excite weighs ``(N / threshold)^2`` more than one excited at ``N``. On, the MPC
    #: estimates each felt force's RMS as the drive goes on (the linear felt vehicle force of the
    #: past periods and of the reference over the horizon, as one mean square over
    #: ``[0, t + horizon]``) and weights a channel whose estimate is below ``excited_ratio`` x its
    #: threshold with ``q_force_unexcited`` instead of ``q_force`` (each axis group has one force
    #: channel, so each group has a QP per weight, built once). Off by default: measured offline
    #: only (the full-bench standard suite, ``tools/results.py``, has not run with it; the
    #: preview MPC is where it helped). Standard suite offline (13 drives), mean score train / held out /
    #: false-cue s: preview (``oracle``) off 0.290 / 0.326 / 88, on 0.281 / 0.319 / 83;
    #: ``decay`` off 0.356 / 0.380 / 104, on 0.349 / 0.381 / 103 (not better held out).
    #: ``docs/results.md``, "The preview MPC's formulation, term by term".
    score_force_weights: bool = False
    q_force_unexcited: Vec3 = (291.0, 291.0, 107.0)
    excited_ratio: float = 1.5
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
    #: Hard limits on translational velocities and Euler rates sit this fraction inside the
    #: envelope: with the setpoints linearly interpolated between the 100 Hz targets (the stream
    #: before the B-spline of docs/models.md §5a), the legs' velocity stepped every 10 ms and the
    #: node's limiter caught each step up a little faster than the trajectory moved (a platform
    #: commanded at its 40 deg/s yaw-rate limit, as the MPC started a drive already in motion,
    #: reached 41.6 deg/s on the platform FMU). On the B-spline stream a margin of 0 gives the
    #: stress suite no violation and the same scores to the third decimal (the velocity limits
    #: seldom bind in the MPC's plans); the margin is kept for the leg servos.
    vel_margin: float = 0.05
    #: Margin of the (soft) linearised leg-length limits inside the stroke, m; it also covers the
    #: linearisation error (the first move is checked on the exact leg lengths).
    leg_margin_soft_m: float = 0.02
    #: Share of each actuator's peak force (the drive's torque limit, ``[actuator]``) the planned
    #: accelerations may use, on a platform with an actuator model (``[platform] model =
    #: "rigid_body"``): per stage, the motor forces the plan's DOF accelerations need (inverse
    #: dynamics linearised at the current pose and rates, :func:`hil.platform.dynamics.force_map`)
    #: stay within ``+-force_share`` of the peak force, softly (one slack per node, L1 weight
    #: ``slack_force_l1`` per unit of share). The rest is for the drives' feedback, which pushes
    #: harder than the feed-forward while the legs lag a heavier payload, and for the
    #: linearisation. On the kinematic model there are no force rows.
    force_share: float = 0.8
    slack_force_l1: float = 1e5
    #: PIQP settings. ``kkt_solver``: PIQP's KKT factorisation (``sparse_ldlt_cond`` condenses
    #: equalities and inequalities into one LDL of the size of z: ~10 % faster here than
    #: ``sparse_ldlt``). ``check_duality_gap``: PIQP's stop test on the duality gap, on. Off, a
    #: solve stopped on the primal/dual residuals alone about three iterations earlier, short of
    #: complementarity (up to 0.1 on the mixed drive's QPs, where OSQP's solutions meet every KKT
    #: condition to 1e-5), so its plans' objective was up to 2.5 % above the optimum (700x on a
    #: step at rest); on, it agrees with OSQP to 1e-5 relative at the same solve time
    #: (``tools/bench_mpc.py`` reports both solvers' KKT residuals and the difference).
    eps_abs: float = 1e-6
    eps_rel: float = 1e-7
    max_iter: int = 100
    kkt_solver: Literal["sparse_ldlt", "sparse_ldlt_eq_cond", "sparse_ldlt_ineq_cond",
                        "sparse_ldlt_cond"] = "sparse_ldlt_cond"
    check_duality_gap: bool = True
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
    #: Weight of the motion-sickness term, 1/(m/s^2)^2 per unit of stage time as the tracking
    #: weights (0: off, the QPs as without it). On, each group's QP also penalises
    #: ``sickness_weight * |conflict|^2`` at every node: the subjective-vertical conflict of the
    #: driver on the platform (the 6-DOF SVC model of :mod:`hil.sickness`, IN1 parameters),
    #: linearised about rest and started every period from the nonlinear model's state on the
    #: platform's head motion (:class:`hil.cueing.mpc_model.SvcTerm`, ``docs/metrics.md``
    #: "The MPC's sickness term"). As in the sickness-aware MPC of Kotian, Happee & Shyrokau
    #: (2025): the conflict competes with the felt-force tracking (``q_force``, same units).
    sickness_weight: float = 0.0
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
            stages = sum(count for count, _ in self.grid)
            if stages > MAX_STAGES:
                raise ValueError(f"grid: expected at most {MAX_STAGES} stages in all (what the MPC builds and "
                                 f"solves in real time), found {_shown(stages)}")
            horizon = sum(count * h for count, h in self.grid)
            if horizon > MAX_HORIZON_S:
                raise ValueError(f"grid: expected a horizon of at most {MAX_HORIZON_S} s, found {horizon:.6g} s")
        check_range("excited_ratio", self.excited_ratio, 0.0, 1e3, lo_open=True)
        for name in ("q_rate", "q_force", "q_force_unexcited", "s_acc", "s_rot", "s_tilt", "r_acc", "r_rot", "r_tilt",
                     "w_pos", "w_vel", "w_ang", "w_tilt"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0, MAX_WEIGHT)
        for i, v in enumerate(self.input_omega_limit_radps):
            check_range(f"input_omega_limit_radps[{i}]", v, 0.0, 100.0, lo_open=True, unit="rad/s")
        for i, v in enumerate(self.input_force_limit_mps2):
            check_range(f"input_force_limit_mps2[{i}]", v, 0.0, 1000.0, lo_open=True, unit="m/s^2")
        check_range("slack_l1", self.slack_l1, 0.0, MAX_SLACK_WEIGHT)
        check_range("slack_l2", self.slack_l2, 0.0, MAX_SLACK_WEIGHT, lo_open=True)
        check_range("slack_leg_l1", self.slack_leg_l1, 0.0, MAX_SLACK_WEIGHT)
        check_range("slack_felt_l1", self.slack_felt_l1, 0.0, MAX_SLACK_WEIGHT)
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
        check_range("vel_margin", self.vel_margin, 0.0, 0.5, hi_open=True)
        check_range("leg_margin_soft_m", self.leg_margin_soft_m, 0.0, 0.5, unit="m")
        check_range("force_share", self.force_share, 0.0, 1.0, lo_open=True)
        check_range("sickness_weight", self.sickness_weight, 0.0, 1e6, unit="1/(m/s^2)^2")
        check_range("slack_force_l1", self.slack_force_l1, 0.0, MAX_SLACK_WEIGHT)
        check_range("eps_abs", self.eps_abs, 0.0, 1.0, lo_open=True)
        check_range("eps_rel", self.eps_rel, 0.0, 1.0)
        if not 1 <= self.max_iter <= MAX_ITER:
            raise ValueError(f"max_iter: expected an integer in 1..{MAX_ITER}, found {_shown(self.max_iter)}")
        if not 0 <= self.hot_start_max_changes <= 100:
            raise ValueError(f"hot_start_max_changes: expected 0..100, found {self.hot_start_max_changes}")

    @property
    def horizon_grid(self) -> tuple[tuple[int, float], ...]:
        """The grid the MPC plans on: ``grid`` if set, else :data:`PREVIEW_GRID` for the
        references with a preview (``"oracle"``, ``"road"``) and :data:`GRID` for the others."""
        if self.grid is not None:
            return tuple(tuple(g) for g in self.grid)
        return PREVIEW_GRID if self.reference in ("oracle", "road") else GRID

    @property
    def uses_score_force_weights(self) -> bool:
        """Whether the MPC weights its force channels by their estimated excitation (``score_force_weights``)."""
        return bool(self.score_force_weights)

    def input_limits(self) -> np.ndarray:
        """(6,) saturation of the vestibular inputs ``[w_x, w_y, w_z, f_x, f_y, f_z + g]``."""
        return np.concatenate([self.input_omega_limit_radps, self.input_force_limit_mps2]).astype(float)

    def stage_lengths(self) -> np.ndarray:
        """(N,) stage lengths of :attr:`horizon_grid`, s."""
        return np.concatenate([np.full(c, h) for c, h in self.horizon_grid])

    @staticmethod
    def from_dict(data: Mapping | None, *, key: str = "cueing.mpc", file: str | None = None) -> "MpcParams":
        return from_dict(MpcParams, data, key=key, file=file)


def _shown(n: int) -> str:
    """An integer as a message shows it: in full up to 15 digits, else as ``1e+300`` (or its
    number of digits, beyond a float)."""
    if abs(n) < 10**15:
        return str(n)
    digits = len(str(abs(n)))
    return f"{float(n):.6g}" if digits <= 308 else f"an integer of {digits} digits"


def cfg_checker(file, key):
    def check(name, value, lo=None, hi=None):
        try:
            check_range(name, value, lo, hi)
        except ValueError as exc:
            raise ConfigError(str(exc), file=file, key=key) from None
    return check


def qp_weights(p: MpcParams) -> mpc_qp.QpWeights:
    w_e = np.zeros((11, mpc_model.NX))
    w_e[0:3, mpc_model.POS] = np.eye(3)
    w_e[3:6, mpc_model.VEL] = np.eye(3)
    w_e[6:9, mpc_model.ANG] = np.eye(3)
    w_e[6, mpc_model.TILT.start] = -1.0          # rotation-cue part of roll = roll - roll tilt
    w_e[7, mpc_model.TILT.start + 1] = -1.0
    w_e[9:11, mpc_model.TILT] = np.eye(2)
    w = np.concatenate([p.w_pos, p.w_vel, p.w_ang, p.w_tilt])
    return mpc_qp.QpWeights(q=np.concatenate([p.q_rate, p.q_force]), w_e=w_e, w=w,
                       s=np.concatenate([p.s_acc, p.s_rot, p.s_tilt]),
                       r=np.concatenate([p.r_acc, p.r_rot, p.r_tilt]),
                       slack_l1=p.slack_l1, slack_l2=p.slack_l2, slack_leg_l1=p.slack_leg_l1,
                       slack_felt_l1=p.slack_felt_l1, slack_force_l1=p.slack_force_l1)


@dataclass(frozen=True)
class PlatformLimits:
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


def platform_limits(p: MpcParams, platform, file, key) -> PlatformLimits:
    """QP limits from the platform envelope; raise ConfigError when neutral would be infeasible."""
    from hil.platform.kinematics import inverse_kinematics, leg_jacobian

    pos_min, pos_max = np.asarray(platform.pos_min, float), np.asarray(platform.pos_max, float)
    vel_max = np.asarray(platform.vel_max, float)
    acc_min, acc_max = np.asarray(platform.acc_min, float), np.asarray(platform.acc_max, float)
    src = getattr(platform, "source", None) or file
    for i in range(6):
        if not (pos_min[i] + HARD_INSET < 0.0 < pos_max[i] - HARD_INSET):
            raise ConfigError(f"neutral pose is outside the envelope in DOF {i}: [{pos_min[i]}, {pos_max[i]}]",
                              file=src, key="envelope.pos_min/pos_max")
        if not vel_max[i] > 0.0:
            raise ConfigError(f"velocity limit of DOF {i} must be > 0, found {vel_max[i]}", file=src,
                              key="envelope.vel_max")
        if not (acc_min[i] < 0.0 < acc_max[i]):
            raise ConfigError(f"acceleration limits of DOF {i} must bracket 0, found [{acc_min[i]}, {acc_max[i]}]",
                              file=src, key="envelope.acc_min/acc_max")
    vel_hard = vel_max * (1.0 - p.vel_margin)          # the planned velocity and rate limits
    for i in range(3):
        if not p.felt_rate_max_radps[i] < vel_hard[3 + i]:
            raise ConfigError(f"expected < the rate limit {vel_max[3 + i]:.4g} rad/s of DOF {3 + i} less "
                              f"vel_margin, found {p.felt_rate_max_radps[i]}", file=file,
                              key=f"{key}.felt_rate_max_radps")
    tilt = p.tilt_rate_max_radps
    if not tilt < min(vel_hard[3], vel_hard[4]):
        raise ConfigError(f"expected < the roll/pitch rate limits {vel_max[3]:.4g}, {vel_max[4]:.4g} rad/s less "
                          f"vel_margin, found {tilt}", file=file, key=f"{key}.tilt_rate_max_radps")
    acc_keep = 1.0 - p.accel_margin
    u_lo = np.concatenate([acc_min[:3] * acc_keep, -(vel_hard[3:5] - tilt), [-vel_hard[5]], [-tilt, -tilt]])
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
    box_e = np.zeros((9, mpc_model.NX))
    box_e[0:3, mpc_model.POS] = np.eye(3)
    box_e[3:6, mpc_model.VEL] = np.eye(3)
    box_e[6:9, mpc_model.ANG] = np.eye(3)
    box_lo = np.concatenate([pos_min[:3] * shrink, -vel_max[:3] * shrink, pos_min[3:] * shrink])
    box_hi = np.concatenate([pos_max[:3] * shrink, vel_max[:3] * shrink, pos_max[3:] * shrink])
    ms = p.leg_margin_soft_m
    node1_lo = np.full(mpc_model.NX, -np.inf)
    node1_hi = np.full(mpc_model.NX, np.inf)
    node1_lo[mpc_model.POS], node1_hi[mpc_model.POS] = pos_min[:3] + HARD_INSET, pos_max[:3] - HARD_INSET
    node1_lo[mpc_model.VEL], node1_hi[mpc_model.VEL] = -vel_hard[:3] + HARD_INSET, vel_hard[:3] - HARD_INSET
    node1_lo[mpc_model.ANG], node1_hi[mpc_model.ANG] = pos_min[3:] + HARD_INSET, pos_max[3:] - HARD_INSET
    rate_step = acc_keep * np.minimum(-acc_min[3:], acc_max[3:])
    node_lo = np.full(mpc_model.NX, -np.inf)
    node_hi = np.full(mpc_model.NX, np.inf)
    node_lo[mpc_model.ANG], node_hi[mpc_model.ANG] = node1_lo[mpc_model.ANG], node1_hi[mpc_model.ANG]
    return PlatformLimits(u_lo=u_lo, u_hi=u_hi, node1_lo=node1_lo, node1_hi=node1_hi, box_e=box_e,
                   box_lo=box_lo, box_hi=box_hi, leg_j=j, l0=l0, leg_lo=platform.len_min_m + ms - l0,
                   leg_hi=platform.len_max_m - ms - l0, rate_step=rate_step,
                   rate_max=vel_hard[3:] - HARD_INSET, node_lo=node_lo, node_hi=node_hi)
