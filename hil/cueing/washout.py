"""Classical washout motion cueing (Augusto & Loureiro, *Motion Cueing in the Chalmers Driving Simulator: an MPC approach*, Chalmers, 2009, §2.1; Reid & Nahon structure).

Data flow per cueing period (all filters per axis, discretised exactly with ZOH)::

    f (3) ──► f + (0,0,g) ──► scale, saturate ──┬─► HP2(ωn,ζ)·HP1(ωb) ──► a_p ──∫∫──► x, y, z
    (at rest f = (0,0,−g))                       └─► LP2(ωt,ζt) (x, y) ──► θ = asin(f_x/g),
                                                       φ = −asin(f_y/g) ──► angle limit ──►
                                                       rate (3 °/s), accel limit ──► tilt φ, θ ──┐
    ω (3) ──► scale, saturate ──► HP2(ωr,ζr) ──► rate ──∫──► φ, θ, ψ (rotation cue) ────(+)──► roll, pitch, yaw

* The translational channel acts on the deviation of the specific force from the 1-g rest
  (platform acceleration a = f + g in small-angle form), so gravity is removed exactly; the
  3rd-order high-pass with double integration gives position ``s/((s²+2ζωn s+ωn²)(s+ωb))``,
  which has zero DC gain: a sustained acceleration washes the platform back to neutral.
* The tilt channel renders the sustained part by gravity: pitch θ > 0 gives f_x = +g sin θ and
  roll φ > 0 gives f_y = −g cos θ sin φ (Augusto & Loureiro 2009, eq. 2.28). Its rate is limited (default 3 °/s,
  below the tilt-rate perception threshold, Groen & Bles) so tilting is not felt as rotation.
* The rotational channel's angle ``s/(s²+2ζr ωr s+ωr²)·ω`` also has zero DC gain.
* Output: the filters' pose and rate are limited as one consistent trajectory into the DOF envelope of the
  :class:`hil.platform.kinematics.PlatformConfig`; a pose whose legs leave their stroke is pulled towards
  neutral (bisection on a common scale factor) until they fit. The setpoint's rate and acceleration
  are the backward differences of the limited poses (so the filters' own accelerations are not
  needed). Status "ok" or "clipped". Filter states are not modified by clipping.
* NaN or infinite input: the last valid motion is held, status ``"fallback:nan"``.
* Lever-arm terms (head 1 m above the joint plane) are not compensated.

Default filter values (sources in ``docs/references.md``): the Reid–Nahon
structure with ζ = 0.707 as in the open-source implementation, but stiffer, since its
ωn = 1.25 rad/s and ωb = 0.125 rad/s drive a 0.24 m surge envelope far out on any braking (the
CVS-tuned filters are stiffer still): input scaled by 0.5 and saturated at 2.5 m/s² (2 in
heave), ωn = 3.5 rad/s, ωb = 0.5 rad/s. On the manoeuvres of :mod:`hil.scenario.manoeuvres` the peak use
of any DOF position limit is then ≤ 0.71, of velocity ≤ 0.87, with no clipping. Tilt low-pass
ωt 1.25 rad/s (Reid & Nahon, ``docs/references.md``), ζt 1.0, rate limit 3 °/s, acceleration limit 10 °/s², angle
limit 15°. Rotational high-pass 2nd order ωr 1.0 rad/s, ζr 1.0 (the quoted 5 rad/s passes
almost no vehicle roll or yaw rate), gain 0.5.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
from numba import njit
from scipy.linalg import block_diag
from scipy.signal import cont2discrete

from hil.config import check_range, from_dict
from hil.constants import G_MPS2
from hil.cueing.base import NODE_MARGIN_M, PlatformSetpoint, VehicleMotion
from hil.cueing.leg_guard import KEEP, SOLVE_FORCES, LegGuard, force_acceleration_caps, guard_check
from hil.errors import CueingError
from hil.platform.kinematics import inverse_kinematics, leg_lengths_into, load_platform
from hil.platform.limits import limit_step

__all__ = ["WashoutParams", "WashoutCueing", "check_params", "create", "translational_filter", "tilt_filter",
           "rotational_filter"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class WashoutParams:
    """Classical washout parameters (``[cueing.washout]``); per-axis tuples are (x, y, z) or
    (roll, pitch, yaw).

    The defaults are the best of 32 trials of ``hil tune washout`` on the standard suite's train
    drives (full bench, mean score: train 0.607 -> 0.432, held out 0.536 -> 0.422 against the
    literature-style values they replace, which ``docs/models.md`` lists; 0 limit violations).
    """

    #: Gain on the specific-force deviation from 1 g, per axis.
    force_scale: Vec3 = (0.292, 0.292, 0.586)
    #: Saturation of the scaled specific-force deviation, m/s².
    force_limit_mps2: Vec3 = (2.5, 2.5, 2.0)
    #: Gain on the angular velocity, per axis.
    omega_scale: Vec3 = (0.953, 0.953, 0.953)
    #: Saturation of the scaled angular velocity, rad/s.
    omega_limit_radps: Vec3 = (0.3, 0.3, 0.3)
    #: Translational 2nd-order high-pass natural frequency, rad/s.
    trans_hp_omega_radps: Vec3 = (1.27, 1.27, 0.683)
    #: Translational 2nd-order high-pass damping.
    trans_hp_zeta: float = 0.707
    #: Translational 1st-order high-pass break frequency, rad/s.
    trans_hp_break_radps: float = 0.164
    #: Tilt-coordination 2nd-order low-pass natural frequency, rad/s.
    tilt_lp_omega_radps: float = 3.46
    #: Tilt-coordination low-pass damping.
    tilt_lp_zeta: float = 1.0
    #: Tilt gain on the (unscaled) sustained specific force.
    tilt_scale: float = 0.386
    #: Tilt rate limit, rad/s (1.44 °/s).
    tilt_rate_limit_radps: float = 0.0251
    #: Tilt acceleration limit, rad/s² (10 °/s²), so the rate limiter's corners stay smooth.
    tilt_accel_limit_radps2: float = math.radians(10.0)
    #: Tilt angle limit, rad (5.5°).
    tilt_angle_limit_rad: float = 0.0962
    #: Rotational 2nd-order high-pass natural frequency, rad/s.
    rot_hp_omega_radps: Vec3 = (0.214, 0.214, 0.214)
    #: Rotational high-pass damping.
    rot_hp_zeta: float = 1.0
    #: Gravity, m/s².
    g_mps2: float = G_MPS2

    def __post_init__(self) -> None:
        for name in ("force_scale", "omega_scale"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0, 2.0)
        for i, v in enumerate(self.force_limit_mps2):
            check_range(f"force_limit_mps2[{i}]", v, 0.0, 20.0, unit="m/s^2")
        for i, v in enumerate(self.omega_limit_radps):
            check_range(f"omega_limit_radps[{i}]", v, 0.0, 5.0, unit="rad/s")
        for i, v in enumerate(self.trans_hp_omega_radps):
            check_range(f"trans_hp_omega_radps[{i}]", v, 0.0, 50.0, lo_open=True, unit="rad/s")
        for i, v in enumerate(self.rot_hp_omega_radps):
            check_range(f"rot_hp_omega_radps[{i}]", v, 0.0, 50.0, lo_open=True, unit="rad/s")
        check_range("trans_hp_zeta", self.trans_hp_zeta, 0.1, 3.0)
        check_range("trans_hp_break_radps", self.trans_hp_break_radps, 0.0, 10.0, lo_open=True, unit="rad/s")
        check_range("tilt_lp_omega_radps", self.tilt_lp_omega_radps, 0.0, 50.0, lo_open=True, unit="rad/s")
        check_range("tilt_lp_zeta", self.tilt_lp_zeta, 0.1, 3.0)
        check_range("tilt_scale", self.tilt_scale, 0.0, 2.0)
        check_range("tilt_rate_limit_radps", self.tilt_rate_limit_radps, 0.0, 1.0, unit="rad/s")
        check_range("tilt_accel_limit_radps2", self.tilt_accel_limit_radps2, 0.0, 10.0, lo_open=True,
                    unit="rad/s^2")
        check_range("tilt_angle_limit_rad", self.tilt_angle_limit_rad, 0.0, 0.6, unit="rad")
        check_range("rot_hp_zeta", self.rot_hp_zeta, 0.1, 3.0)
        check_range("g_mps2", self.g_mps2, 9.0, 10.5, unit="m/s^2")


# ---------------------------------------------------------------------------------------------
# Filter matrices (continuous time, one axis).

def translational_filter(omega_n_radps: float, zeta: float, omega_b_radps: float):
    """Translational channel: acceleration in, (position, velocity, acceleration) out.

    ``a_p = s²/(s²+2ζωn s+ωn²) · s/(s+ωb) · u``; position ``s/(D(s))·u`` with
    ``D = (s²+2ζωn s+ωn²)(s+ωb)``. States (z, z', z'') of ``z''' = u − d0 z − d1 z' − d2 z''``.

    Returns
    -------
    A : (3, 3), B : (3, 1), C : (3, 3), D : (3, 1)
    """
    wn, wb = omega_n_radps, omega_b_radps
    d2, d1, d0 = 2 * zeta * wn + wb, wn * wn + 2 * zeta * wn * wb, wn * wn * wb
    A = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-d0, -d1, -d2]])
    B = np.array([[0.0], [0.0], [1.0]])
    C = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-d0, -d1, -d2]])
    D = np.array([[0.0], [0.0], [1.0]])
    return A, B, C, D


def tilt_filter(omega_radps: float, zeta: float):
    """Tilt low-pass ``ω²/(s²+2ζωs+ω²)``, one axis. Returns A (2, 2), B (2, 1), C (1, 2), D (1, 1)."""
    w = omega_radps
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    return A, np.array([[0.0], [w * w]]), np.array([[1.0, 0.0]]), np.zeros((1, 1))


def rotational_filter(omega_radps: float, zeta: float):
    """Rotational channel: angular rate in, (angle, rate) out; rate ``s²/(s²+2ζωs+ω²)·u``.

    Returns A (2, 2), B (2, 1), C (2, 2), D (2, 1).
    """
    w = omega_radps
    A = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    B = np.array([[0.0], [1.0]])
    C = np.array([[0.0, 1.0], [-w * w, -2 * zeta * w]])
    return A, B, C, np.array([[0.0], [1.0]])


def _zoh_blocks(blocks, dt_s: float):
    """Block-diagonal stack of per-axis filters, discretised with ZOH: ``([A B], [C D])``, the
    state update and the output as one matrix each on ``[x; u]`` (:func:`_state_space`)."""
    A = block_diag(*(b[0] for b in blocks))
    B = block_diag(*(b[1] for b in blocks))
    C = block_diag(*(b[2] for b in blocks))
    D = block_diag(*(b[3] for b in blocks))
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt_s, method="zoh")
    return np.hstack([Ad, Bd]).astype(float), np.hstack([Cd, Dd]).astype(float)


def _envelope(platform: Any):
    env = getattr(platform, "envelope", platform)
    try:
        return tuple(np.asarray(getattr(env, n), float) for n in
                     ("pos_min", "pos_max", "vel_max", "acc_min", "acc_max"))
    except AttributeError as exc:
        raise CueingError(f"washout: platform must provide the DOF envelope "
                          f"(pos_min, pos_max, vel_max, acc_min, acc_max): {exc}") from None


class WashoutCueing:
    """Classical washout; see the module docstring. Built by :func:`create`.

    The step runs at 100 Hz on vectors of 2 to 9 entries, where a numpy call costs more than its
    arithmetic: a period is one compiled call (:func:`_classical_step`): the three channels
    (:func:`_classical_filters`: scaling and saturation, the state-space filters, the tilt
    coordination, the pose assembly; the tilt alone, :func:`tilt_update`, serves the adaptive
    washout too), then the output limiter the family shares (:func:`clip_start`; a second call,
    :func:`clip_finish`, after the leg guard's QP: :meth:`_setpoint`). Where a numpy function
    has a tie or NaN rule of its own (``np.minimum`` / ``np.maximum`` return the second operand
    on ties, ``np.sign(-0.0)`` is ``+0.0``, ``np.max`` propagates NaN, Python's ``min`` and
    ``max`` keep the entry so far unless one compares less or greater) the compiled code follows
    it, so that the setpoints are those of the array form bit for bit (``tests/test_washout.py``
    checks the filters against their transfer functions).
    """

    name = "washout"

    def __init__(self, params: WashoutParams, platform: Any, dt_s: float = 0.01):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0 < dt_s <= 0.1):
            raise CueingError(f"washout dt_s: expected a period in (0, 0.1] s, found {dt_s!r}")
        if platform is None:
            platform = load_platform()
        self.params = params
        self.platform = platform
        self.dt_s = float(dt_s)
        p = params
        self._pos_min, self._pos_max, self._vel_max, self._acc_min, self._acc_max = _envelope(platform)
        # Output limiter constants, per DOF (lists of floats: the limiter works on Python floats).
        m, mv, ma = self.LIMIT_SHARE, self.VEL_SHARE, self.ACCEL_SHARE       # planned inside the envelope
        acc = [ma * float(min(-self._acc_min[i], self._acc_max[i])) for i in range(6)]
        # on a platform with an actuator model, what the actuators give each DOF at neutral and
        # at its planned position limits (the braking towards them must not need more)
        ends = [np.zeros(6)]
        for i in range(6):
            for lim in (self._pos_min[i], self._pos_max[i]):
                e = np.zeros(6)
                e[i] = m * float(lim)
                ends.append(e)
        caps = force_acceleration_caps(platform, self.FORCE_SHARE, ends)
        if caps is not None:               # the actuators' acceleration, where it is less
            acc = [min(a, float(c)) for a, c in zip(acc, caps)]
        self._dof_limits = [(m * float(self._pos_min[i]), m * float(self._pos_max[i]), mv * float(self._vel_max[i]),
                             acc[i]) for i in range(6)]
        #: rows: velocity (lo, hi), acceleration (lo, hi), per DOF
        self._env = np.vstack([-self._vel_max, self._vel_max, self._acc_min, self._acc_max]).astype(float)
        self._trans = _zoh_blocks([translational_filter(w, p.trans_hp_zeta, p.trans_hp_break_radps)
                                   for w in p.trans_hp_omega_radps], dt_s)
        self._tilt = _zoh_blocks([tilt_filter(p.tilt_lp_omega_radps, p.tilt_lp_zeta)] * 2, dt_s)
        self._rot = _zoh_blocks([rotational_filter(w, p.rot_hp_zeta) for w in p.rot_hp_omega_radps], dt_s)
        self._f_rest = np.array([0.0, 0.0, -p.g_mps2])
        f_lim, w_lim = np.asarray(p.force_limit_mps2, float), np.asarray(p.omega_limit_radps, float)
        #: rows: the rest specific force, the force gain, its saturation (lo, hi), the angular
        #: velocity gain, its saturation (lo, hi), per axis
        self._io = np.array([self._f_rest, p.force_scale, -f_lim, f_lim, p.omega_scale, -w_lim, w_lim], float)
        #: the tilt coordination: gain, gravity, angle limit, period, acceleration and rate limits
        self._tilt_c = np.array([p.tilt_scale, p.g_mps2, p.tilt_angle_limit_rad, self.dt_s, p.tilt_accel_limit_radps2,
                                 p.tilt_rate_limit_radps], float)
        legs = hasattr(platform, "len_min_m")            # a platform with legs, not a bare DOF envelope
        self._guard = (LegGuard(platform, self._dof_limits, self.dt_s, self.LEG_RATE_SHARE, self.NODE_MARGIN_M,
                                self.BRAKE_SHARE, self.FORCE_SHARE) if legs else None)
        # the compiled limiter's constants (:func:`clip_start`): per DOF (lo, hi, vel, acc); the
        # DOF velocity and acceleration limits; the period, the margins, the stroke, whether there
        # are legs and the neutral height; the geometry and the leg guard's constants
        # (:attr:`hil.cueing.leg_guard.LegGuard.check_args`; placeholders without legs)
        pj, bj, nh, gc, brake_acc, com, inertia = (self._guard.check_args if legs else
                                                   (np.zeros((6, 3)), np.zeros((6, 3)), 0.0, np.zeros(15), np.zeros(6),
                                                    np.zeros(3), np.zeros((3, 3))))
        clip_c = np.array([self.dt_s, self.LEG_MARGIN_M, self.NODE_MARGIN_M, platform.len_min_m if legs else 0.0,
                           platform.len_max_m if legs else 0.0, 1.0 if legs else 0.0, nh], float)
        self._clip_args = (np.array(self._dof_limits, float), self._env, clip_c, pj, bj, gc, brake_acc, com, inertia)
        #: the leg guard's outputs (rows legs, up, down, fc0; jac, fm), read by its QP in the same step
        self._work6, self._work66 = np.empty((4, 6)), np.empty((2, 6, 6))
        self.reset()
        self._warm_up()

    def _warm_up(self) -> None:
        """Pay the first-call costs now rather than in the first step of a run (compiled code
        loaded from its on-disk cache, or compiled): the period (:func:`_classical_step`: the
        channels and the output limiter, on copies of the states), the limiter's end after the
        QP (:func:`clip_finish`) and the leg guard's (:meth:`hil.cueing.leg_guard.LegGuard.warm_up`)."""
        res = np.zeros((5, 6))
        _classical_step(self._f_rest, np.zeros(3), self._io, *self._trans, self._xt.copy(), *self._rot,
                        self._xr.copy(), *self._tilt, self._xl.copy(), self._tilt_c, self._tilt_rp.copy(),
                        self._tilt_rate_prev.copy(), self._state.copy(), *self._clip_args, res, self._work6.copy(),
                        self._work66.copy())
        clip_finish(res[3], res[4], res[0].copy(), True, self._tilt_rp.copy(), self._state.copy(),
                    *self._clip_args[1:5], res, self._state[3].copy())
        if self._guard is not None:
            self._guard.warm_up()

    def reset(self) -> None:
        self._xt = np.zeros(self._trans[0].shape[0])
        self._xl = np.zeros(self._tilt[0].shape[0])
        self._xr = np.zeros(self._rot[0].shape[0])
        self._tilt_rp = np.zeros(2)            # tilt roll, pitch, rad
        self._tilt_rate_prev = np.zeros(2)
        self._last_f = self._f_rest.copy()
        self._last_w = np.zeros(3)
        #: the output limiter's state, rows: the last pose, its rate, the last target rate, the
        #: last pose's legs (m; zeros on a platform without legs)
        self._state = np.zeros((4, 6))
        if self._guard is not None:
            self._state[3] = inverse_kinematics(self.platform, np.zeros(6))

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period (``preview`` is ignored: washout is causal): the three channels and the
        output limiter in one compiled call (:func:`_classical_step`), then the setpoint
        (:meth:`_setpoint`)."""
        t0 = time.perf_counter()
        f, w, status = self._motion_in(motion)
        res = np.empty((5, 6))
        code = _classical_step(f, w, self._io, *self._trans, self._xt, *self._rot, self._xr, *self._tilt, self._xl,
                               self._tilt_c, self._tilt_rp, self._tilt_rate_prev, self._state, *self._clip_args, res,
                               self._work6, self._work66)
        return self._setpoint(res, code, status, t0)

    def _motion_in(self, motion: VehicleMotion) -> tuple[np.ndarray, np.ndarray, str]:
        """The step's specific force and angular velocity, checked: a non-finite sample is replaced
        by the last finite one (status ``"fallback:nan"``), a wrong shape is a CueingError."""
        f = np.asarray(motion.specific_force_mps2, float)
        w = np.asarray(motion.angular_velocity_radps, float)
        if f.shape != (3,) or w.shape != (3,):
            raise CueingError(f"{self.name}: expected specific_force_mps2 and angular_velocity_radps of "
                              f"shape (3,), found {f.shape} and {w.shape}")
        if not all(map(math.isfinite, f.tolist() + w.tolist())):
            return self._last_f, self._last_w, "fallback:nan"
        self._last_f, self._last_w = f.copy(), w.copy()
        return f, w, "ok"

    def _setpoint(self, res: np.ndarray, code: int, status: str, t0: float) -> PlatformSetpoint:
        """The step's setpoint from the output limiter's start: ``code``, the result of
        :func:`clip_start` (each washout's compiled period ends in it), and ``res`` (5, 6) with the
        filters' pose and rate in rows 3 and 4; the leg guard's QP
        (:meth:`hil.cueing.leg_guard.LegGuard.solve`) and :func:`clip_finish` when ``code`` asks
        for them, ``"clipped"`` when the limiter moved the pose, with the step's wall time since
        ``t0``.

        The limiter brings the filters' output into the envelope as a consistent trajectory (the
        setpoint: the limited pose, its rate and its acceleration, rows 0-2 of ``res``). The legs
        are checked first: a target outside the stroke less :attr:`LEG_MARGIN_M` is scaled
        towards the tilt-coordination pose (or neutral, which is always inside). Then every DOF
        goes through the platform node's time-optimal limiter
        (:func:`hil.platform.limits.limit_step`) with the DOF position, velocity and acceleration
        limits: the output pose changes by at most the velocity limit per second and its velocity
        by at most the acceleration limit, with braking distance to the position limits; its rate
        and acceleration are the differences of the limited poses, so the three always agree.
        Should the limited step move a leg faster than :attr:`LEG_RATE_SHARE` of its limit, or
        the limited path come nearer than :attr:`NODE_MARGIN_M` to a stroke end, the step from
        the last pose is shortened (never a jump of the pose towards neutral, which no rate limit
        would bound). The limiter's state (:attr:`_state`: last pose, its rate, the last target
        rate, the last pose's legs) and the tilt (:attr:`_tilt_rp`) are updated in place.

        Raises
        ------
        CueingError
            When no point between the start of a scaling and the pose it scales fits the legs
            (a pose that is not finite).
        """
        if code >= _QP:
            st, w6, w66 = self._state, self._work6, self._work66
            short, legs = self._guard.solve(code == _QP_FORCES, st[0], st[1], st[3], res[0], w6[0], w66[0], w6[1],
                                            w6[2], w66[1], w6[3])
            code = clip_finish(res[3], res[4], np.asarray(short, float), True, self._tilt_rp, st,
                               *self._clip_args[1:5], res, np.ascontiguousarray(legs, float))
        if code == _NO_FIT:
            raise CueingError(f"{self.name}: no step towards the pose {np.round(res[3], 6).tolist()} fits the legs")
        if status == "ok" and code == _MOVED:
            status = "clipped"
        return PlatformSetpoint(res[0], res[1], res[2], status, time.perf_counter() - t0)

    #: The output limiter plans positions to this fraction of the DOF envelope, leaving the
    #: platform's servo room to follow without crossing the data-sheet limits ...
    LIMIT_SHARE = 0.98
    #: ... velocities to this fraction: with a linearly interpolated setpoint stream the legs'
    #: velocity stepped every 10 ms and the node's limiter caught each step up a little faster
    #: than the trajectory moved (4 % over a commanded rate on the FMU; the MPC's
    #: ``vel_margin``). On the B-spline stream, planned at 100 %, the
    #: stress suite's S-bends and slalom give the washouts 1-3 samples each over a velocity or
    #: acceleration limit: the servo still overshoots a path at its limit ...
    VEL_SHARE = 0.95
    #: ... and accelerations to this fraction: the leg servos lag a change of the commanded
    #: acceleration and briefly overshoot it (the MPC's ``accel_margin``, 5 % seen on the FMU).
    ACCEL_SHARE = 0.9
    #: An unreachable target is scaled into the stroke less this margin at each end, m: the limited
    #: path lags the target and does not move along a straight line, and at the DOF velocity limit
    #: it needs about v^2 / (2 a) = 2 cm to brake (the MPC's ``leg_margin_soft_m``).
    LEG_MARGIN_M = 0.02
    #: The limited path itself stays this far inside the stroke at each end, m
    #: (:data:`hil.cueing.base.NODE_MARGIN_M`: the node's clamp).
    NODE_MARGIN_M = NODE_MARGIN_M
    #: The legs' rate over a period (the bench's setpoint stream between targets is a B-spline
    #: whose velocity at any tick lies between two consecutive periods' rates, so the largest of
    #: these is the fastest the node sees) is kept within this fraction of the leg
    #: velocity limit: DOF rates each inside their limits can add up to more in one leg, and the
    #: node then clips that leg while the others go on; the platform leaves the commanded path and
    #: its DOF velocity overshoots its limit as the clipped leg catches up (0.55 m/s against
    #: 0.5 m/s in sway on fast S-bends).
    LEG_RATE_SHARE = 0.98
    #: A leg heading for a stroke end is slowed so that this share of its best braking (every DOF
    #: at its planned acceleration in the leg's favour) stops it in time: the rest is for the
    #: DOFs the path still moves towards that end (:class:`hil.cueing.leg_guard.LegGuard`).
    BRAKE_SHARE = 0.5
    #: On a platform with an actuator model (``model = "rigid_body"``) no step needs more than this
    #: share of an actuator's peak force (:class:`hil.cueing.leg_guard.LegGuard`): the rest is for
    #: the drives' feedback while the legs lag (as the MPC's ``force_share``).
    FORCE_SHARE = 0.8


# Scalar forms of numpy functions, with numpy's rules for ties (the second operand) and NaN
# (propagated); compiled, so that the compiled channels below and the limiter's Python use them
# alike.

@njit(cache=True, nogil=True)
def clip1(x: float, lo: float, hi: float) -> float:
    """``np.minimum(np.maximum(x, lo), hi)`` of one float (``lo``, ``hi`` not NaN)."""
    x = lo if x <= lo else x
    return hi if x >= hi else x


@njit(cache=True, nogil=True)
def _min2(x: float, y: float) -> float:
    """``np.minimum(x, y)`` of two floats."""
    return x if x < y or x != x else y


@njit(cache=True, nogil=True)
def _sign(x: float) -> float:
    """``np.sign(x)`` of one float (+0.0 for either zero, NaN for NaN)."""
    return 1.0 if x > 0.0 else -1.0 if x < 0.0 else 0.0 if x == 0.0 else x


# The step's arithmetic, compiled (numba, ``cache=True``: loaded when the washout is built). The
# vectors hold 2 to 9 entries, where a numpy call costs more than its arithmetic; one compiled
# call does the period's three channels.

@njit(cache=True, nogil=True)
def _state_space(ab, cd, x, u, y) -> None:
    """One step of a discrete state space, its matrices as ``[A B]`` and ``[C D]`` on ``[x; u]``:
    ``y = C x + D u`` (into ``y``), then ``x <- A x + B u`` (one running sum per row, over ``x``
    then ``u``)."""
    n = x.shape[0]
    xu = np.empty(n + u.shape[0])
    xu[:n] = x
    xu[n:] = u
    for i in range(y.shape[0]):
        t = 0.0
        for j in range(xu.shape[0]):
            t += cd[i, j] * xu[j]
        y[i] = t
    for i in range(n):
        t = 0.0
        for j in range(xu.shape[0]):
            t += ab[i, j] * xu[j]
        x[i] = t


@njit(cache=True, nogil=True)
def _rate_and_acc(pose, pose_prev, rate_prev, env, dt):
    """The limited pose's rate and acceleration (6,) each: backward differences over ``dt``,
    within the velocity and acceleration limits ``env`` (rows: velocity lo, hi, acceleration
    lo, hi, per DOF)."""
    rate = np.empty(6)
    acc = np.empty(6)
    for i in range(6):
        rate[i] = clip1((pose[i] - pose_prev[i]) / dt, env[0, i], env[1, i])
        acc[i] = clip1((rate[i] - rate_prev[i]) / dt, env[2, i], env[3, i])
    return rate, acc


#: :func:`clip_start`'s and :func:`clip_finish`'s results: the setpoint is made, not moved from
#: the filters' pose by more than 1e-9 ...
_KEPT = 0
#: ... made, and moved (``"clipped"``) ...
_MOVED = 1
#: ... the leg guard's QP must shorten the step first, without or with the force rows
#: (:meth:`hil.cueing.leg_guard.LegGuard.solve`, then :func:`clip_finish`) ...
_QP, _QP_FORCES = 2, 3
#: ... no point of a scaling fits the legs (its start does whenever the pose is finite).
_NO_FIT = -1


@njit(cache=True, nogil=True)
def _legs_fit(platform_joints, base_joints, neutral_height_m, pose, lo, hi) -> bool:
    """Every leg of one pose in [``lo``, ``hi``]: the shortest >= ``lo`` and the longest <= ``hi``,
    found as Python's ``min`` and ``max`` find them over the legs (an entry replaces the one so far
    only when it compares less, or greater)."""
    legs = np.empty((1, 6))
    leg_lengths_into(platform_joints, base_joints, neutral_height_m, pose.reshape(1, 6), legs)
    shortest = longest = legs[0, 0]
    for i in range(1, 6):
        x = legs[0, i]
        if x < shortest:
            shortest = x
        if x > longest:
            longest = x
    return shortest >= lo and longest <= hi


@njit(cache=True, nogil=True)
def _scale_into_legs(platform_joints, base_joints, neutral_height_m, pose, base, lo, hi, out) -> bool:
    """``out`` = the point ``base + s (pose - base)`` with the largest ``s`` in [0, 1] (to 1/4096)
    whose legs are all in [``lo``, ``hi``]: three rounds of 17 evenly spaced ``s`` (as
    ``np.linspace``: ``k step + s_lo``, the last one ``s_hi``) between the last fitting one and the
    next. False (``out`` untouched) when none fits (``base`` outside, or a pose not finite)."""
    diff = pose - base
    poses = np.empty((17, 6))
    legs = np.empty((17, 6))
    scales = np.empty(17)
    s_lo, s_hi = 0.0, 1.0
    for _ in range(3):
        delta = s_hi - s_lo
        step = delta / 16.0
        for k in range(16):
            scales[k] = (k / 16.0 * delta if step == 0.0 else k * step) + s_lo
        scales[16] = s_hi
        for k in range(17):
            for j in range(6):
                poses[k, j] = base[j] + scales[k] * diff[j]
        leg_lengths_into(platform_joints, base_joints, neutral_height_m, poses, legs)
        best = -1
        for k in range(17):
            fits = True
            for i in range(6):
                if not (legs[k, i] >= lo and legs[k, i] <= hi):
                    fits = False
            if fits:
                best = k
        if best < 0:
            return False
        s_lo, s_hi = scales[best], scales[min(best + 1, 16)]
    for j in range(6):
        out[j] = base[j] + s_lo * diff[j]
    return True


@njit(cache=True, nogil=True)
def clip_start(pose, rate, tilt_rp, state, dof_lim, env, c, platform_joints, base_joints, gc, brake_acc, com_m,
               inertia_kgm2, res, work6, work66) -> int:
    """The output limiter (:meth:`WashoutCueing._setpoint`) up to the leg guard's QP: a ``pose`` whose legs leave the stroke
    less the leg margin scaled towards the tilt pose ``(0, 0, 0, tilt_rp, 0)`` (towards neutral
    if that is out too, :func:`_scale_into_legs`), every DOF through the limiter
    (:func:`hil.platform.limits.limit_step`, limits ``dof_lim`` rows (lo, hi, vel, acc)) into
    ``res[0]``, then the leg guard's checks (:func:`hil.cueing.leg_guard.guard_check`: its
    constants ``gc`` to ``inertia_kgm2``, its outputs the rows of ``work6`` (legs, up, down,
    fc0) and ``work66`` (jac, fm)) and, when it keeps the step, :func:`clip_finish`. ``state``:
    the limiter's last pose, rate, target rate and legs (rows); ``env``: the DOF velocity and
    acceleration limits (:func:`_rate_and_acc`); ``c``: period, leg margin, node margin, stroke
    (min, max), 1 for a platform with legs, neutral height. Returns :data:`_KEPT` or
    :data:`_MOVED` (done), :data:`_QP` or :data:`_QP_FORCES` (the QP next), :data:`_NO_FIT`."""
    dt, margin, has_legs, neutral_height_m = c[0], c[1], c[5] != 0.0, c[6]
    lo, hi = c[3] + margin, c[4] - margin
    target = pose
    if has_legs and not _legs_fit(platform_joints, base_joints, neutral_height_m, pose, lo, hi):
        # towards the tilt-coordination pose (neutral but for the tilt), so that the tilt keeps
        # its rate limit below the perception threshold; towards neutral if even that is out
        base = np.zeros(6)
        base[3], base[4] = tilt_rp[0], tilt_rp[1]
        if not _legs_fit(platform_joints, base_joints, neutral_height_m, base, lo, hi):
            base[3], base[4] = 0.0, 0.0
        target = np.empty(6)
        if not _scale_into_legs(platform_joints, base_joints, neutral_height_m, pose, base, lo, hi, target):
            return _NO_FIT
    out = res[0]
    for i in range(6):
        p_lo, p_hi, v, a = dof_lim[i, 0], dof_lim[i, 1], dof_lim[i, 2], dof_lim[i, 3]
        out[i] = limit_step(state[0, i], state[1, i], target[i], rate[i], state[2, i], p_lo, p_hi, v, a, v, a, dt)
    if has_legs:
        verdict = guard_check(platform_joints, base_joints, neutral_height_m, gc, brake_acc, com_m, inertia_kgm2,
                              state[0], state[1], state[3], out, work6[0], work66[0], work6[1], work6[2], work66[1],
                              work6[3])
        if verdict != KEEP:
            return _QP_FORCES if verdict == SOLVE_FORCES else _QP
    return clip_finish(pose, rate, out, False, tilt_rp, state, env, c, platform_joints, base_joints, res, work6[0])


@njit(cache=True, nogil=True)
def clip_finish(pose, rate, short, shortened, tilt_rp, state, env, c, platform_joints, base_joints, res, legs) -> int:
    """The output limiter (:meth:`WashoutCueing._setpoint`) after the leg guard: ``res[0]`` (the limiter's pose) becomes
    the guard's ``short`` when it was ``shortened`` (the tilt ``tilt_rp`` moves back with the
    attitude, or the limiter would catch the rest of the step up next period at the DOF rate
    limit: a rotation the driver feels); on a platform with legs a pose whose ``legs`` come nearer
    than the node margin to a stroke end (the limited path cut a corner the legs cannot reach:
    rare, the margin is for this) is scaled back towards the last pose (which is inside) in the
    same way. Then its rate and acceleration (:func:`_rate_and_acc`) into ``res[1]``, ``res[2]``,
    and the limiter's ``state`` moves on (its target rate: ``rate``). Returns :data:`_MOVED` when
    the pose ends more than 1e-9 from the filters' ``pose`` in some DOF (none NaN), :data:`_KEPT`
    otherwise, :data:`_NO_FIT` (``state`` not moved) when the scaling found no point. The
    arguments as :func:`clip_start`'s."""
    out, neutral_height_m = res[0], c[6]
    if shortened:
        tilt_rp[0] = tilt_rp[0] + (short[3] - out[3])
        tilt_rp[1] = tilt_rp[1] + (short[4] - out[4])
        out[:] = short
    if c[5] != 0.0:
        m = c[2]
        lo, hi = c[3] + m, c[4] - m
        inside = True
        for i in range(6):
            if not (legs[i] >= lo and legs[i] <= hi):
                inside = False
        if not inside:
            back = np.empty(6)
            if not _scale_into_legs(platform_joints, base_joints, neutral_height_m, out, state[0], lo, hi, back):
                return _NO_FIT
            tilt_rp[0] = tilt_rp[0] + (back[3] - out[3])
            tilt_rp[1] = tilt_rp[1] + (back[4] - out[4])
            out[:] = back
            leg_lengths_into(platform_joints, base_joints, neutral_height_m, out.reshape(1, 6), legs.reshape(1, 6))
        state[3] = legs
    rate_out, acc_out = _rate_and_acc(out, state[0], state[1], env, c[0])
    res[1] = rate_out
    res[2] = acc_out
    state[0] = out
    state[1] = rate_out
    state[2] = rate
    big, nan = False, False
    for j in range(6):
        d = abs(out[j] - pose[j])
        nan = nan or d != d
        big = big or d > 1e-9
    return _MOVED if big and not nan else _KEPT


@njit(cache=True, nogil=True)
def tilt_update(dev_x, dev_y, l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate) -> None:
    """Tilt coordination of one period: the low-passed gain x (deviation x, y) (state ``xl``,
    updated; ``tilt_c``: gain, gravity, angle limit, period, acceleration and rate limits) gives
    the target roll ``-asin(f_y/g)`` and pitch ``asin(f_x/g)`` within the angle limit; each angle
    follows its target at most at the rate and acceleration limits, braking in time
    (time-optimal: the rate ``sqrt(2 a |err|)``, at most ``|err| / dt``). The new (roll, pitch)
    and their rates go into ``tilt_rp`` and ``tilt_rate`` (where the last ones are read)."""
    tilt_scale, g, ang_lim, dt, a_lim, r_lim = tilt_c[0], tilt_c[1], tilt_c[2], tilt_c[3], tilt_c[4], tilt_c[5]
    u = np.empty(2)
    u[0] = tilt_scale * dev_x
    u[1] = tilt_scale * dev_y
    y = np.empty(2)
    _state_space(l_ab, l_cd, xl, u, y)
    fx, fy = y[0], y[1]
    targets = (clip1(-math.asin(clip1(fy / g, -1.0, 1.0)), -ang_lim, ang_lim),
               clip1(math.asin(clip1(fx / g, -1.0, 1.0)), -ang_lim, ang_lim))
    prev_ang = (tilt_rp[0], tilt_rp[1])
    prev_rate = (tilt_rate[0], tilt_rate[1])
    da = a_lim * dt
    for k in range(2):
        err = targets[k] - prev_ang[k]
        mag = _min2(_min2(r_lim, math.sqrt(2.0 * a_lim * abs(err))), abs(err) / dt)
        want = _sign(err) * mag
        rate = clip1(prev_rate[k] + clip1(want - prev_rate[k], -da, da), -r_lim, r_lim)
        tilt_rp[k] = prev_ang[k] + rate * dt
        tilt_rate[k] = rate


@njit(cache=True, nogil=True)
def _classical_filters(f, w, io, t_ab, t_cd, xt, r_ab, r_cd, xr, l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate, pose,
                       rate) -> None:
    """The classical washout's period before the envelope: the specific force's deviation from
    rest and the angular velocity scaled and saturated (``io``: :attr:`WashoutCueing._io`), the
    translational high-pass (states ``xt``; outputs per axis ``3i + (position, velocity,
    acceleration)``), the tilt coordination (:func:`tilt_update`, states ``xl``, ``tilt_rp``,
    ``tilt_rate``), the rotational high-pass (states ``xr``; outputs per axis ``2i + (angle,
    rate)``). Writes the pose and its rate (6,) each (rotation cue plus tilt); the states are
    updated in place."""
    dev = np.empty(3)
    u_f = np.empty(3)
    u_w = np.empty(3)
    for i in range(3):
        dev[i] = f[i] - io[0, i]
        u_f[i] = clip1(io[1, i] * dev[i], io[2, i], io[3, i])
        u_w[i] = clip1(io[4, i] * w[i], io[5, i], io[6, i])
    y = np.empty(9)
    _state_space(t_ab, t_cd, xt, u_f, y)
    tilt_update(dev[0], dev[1], l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate)
    z = np.empty(6)
    _state_space(r_ab, r_cd, xr, u_w, z)
    for i in range(3):
        pose[i] = y[3 * i]
        rate[i] = y[3 * i + 1]
    pose[3], pose[4], pose[5] = z[0] + tilt_rp[0], z[2] + tilt_rp[1], z[4] + 0.0
    rate[3], rate[4], rate[5] = z[1] + tilt_rate[0], z[3] + tilt_rate[1], z[5] + 0.0


@njit(cache=True, nogil=True)
def _classical_step(f, w, io, t_ab, t_cd, xt, r_ab, r_cd, xr, l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate, state,
                    dof_lim, env, c, platform_joints, base_joints, gc, brake_acc, com_m, inertia_kgm2, res, work6,
                    work66) -> int:
    """The classical washout's period: the channels (:func:`_classical_filters`, their pose and
    rate into ``res[3]``, ``res[4]``), then the output limiter (:func:`clip_start`, whose
    result this is; the arguments from ``state`` on are its)."""
    _classical_filters(f, w, io, t_ab, t_cd, xt, r_ab, r_cd, xr, l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate, res[3],
                       res[4])
    return clip_start(res[3], res[4], tilt_rp, state, dof_lim, env, c, platform_joints, base_joints, gc, brake_acc,
                      com_m, inertia_kgm2, res, work6, work66)


def check_params(params: Mapping[str, Any] | None, *, file: str | None = None) -> None:
    """Check ``[cueing.washout]`` as :func:`create` would, without a platform: a
    :class:`~hil.errors.ConfigError` naming the key."""
    from_dict(WashoutParams, params or {}, key="cueing.washout", file=file)


def create(params: Mapping[str, Any] | None, platform: Any, dt_s: float = 0.01, *,
           file: str | None = None) -> WashoutCueing:
    """Factory registered as ``"washout"``: ``params`` is the ``[cueing.washout]`` table."""
    return WashoutCueing(from_dict(WashoutParams, params or {}, key="cueing.washout", file=file),
                         platform, dt_s)
