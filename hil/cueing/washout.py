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
* Angular accelerations are backward differences of the rates (the 2nd-order rotational
  high-pass has no proper acceleration output).
* Output: pose, rate and acceleration are limited as one consistent trajectory into the DOF envelope of the
  :class:`hil.platform.kinematics.PlatformConfig`; a pose whose legs leave their stroke is pulled towards
  neutral (bisection on a common scale factor) until they fit. Status "ok" or "clipped".
  Filter states are not modified by clipping.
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
from scipy.linalg import block_diag
from scipy.signal import cont2discrete

from hil.config import check_range, from_dict
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.errors import CueingError

__all__ = ["WashoutParams", "WashoutCueing", "create", "translational_filter", "tilt_filter",
           "rotational_filter"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class WashoutParams:
    """Classical washout parameters (``[cueing.washout]``); per-axis tuples are (x, y, z) or
    (roll, pitch, yaw)."""

    #: Gain on the specific-force deviation from 1 g, per axis.
    force_scale: Vec3 = (0.5, 0.5, 0.5)
    #: Saturation of the scaled specific-force deviation, m/s².
    force_limit_mps2: Vec3 = (2.5, 2.5, 2.0)
    #: Gain on the angular velocity, per axis.
    omega_scale: Vec3 = (0.5, 0.5, 0.5)
    #: Saturation of the scaled angular velocity, rad/s.
    omega_limit_radps: Vec3 = (0.3, 0.3, 0.3)
    #: Translational 2nd-order high-pass natural frequency, rad/s.
    trans_hp_omega_radps: Vec3 = (3.5, 3.5, 3.5)
    #: Translational 2nd-order high-pass damping.
    trans_hp_zeta: float = 0.707
    #: Translational 1st-order high-pass break frequency, rad/s.
    trans_hp_break_radps: float = 0.5
    #: Tilt-coordination 2nd-order low-pass natural frequency, rad/s.
    tilt_lp_omega_radps: float = 1.25
    #: Tilt-coordination low-pass damping.
    tilt_lp_zeta: float = 1.0
    #: Tilt gain on the (unscaled) sustained specific force.
    tilt_scale: float = 1.0
    #: Tilt rate limit, rad/s (3 °/s).
    tilt_rate_limit_radps: float = math.radians(3.0)
    #: Tilt acceleration limit, rad/s² (10 °/s²), so the rate limiter's corners stay smooth.
    tilt_accel_limit_radps2: float = math.radians(10.0)
    #: Tilt angle limit, rad (15°).
    tilt_angle_limit_rad: float = math.radians(15.0)
    #: Rotational 2nd-order high-pass natural frequency, rad/s.
    rot_hp_omega_radps: Vec3 = (1.0, 1.0, 1.0)
    #: Rotational high-pass damping.
    rot_hp_zeta: float = 1.0
    #: Gravity, m/s².
    g_mps2: float = 9.81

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
    """Block-diagonal stack of per-axis filters, discretised with ZOH."""
    A = block_diag(*(b[0] for b in blocks))
    B = block_diag(*(b[1] for b in blocks))
    C = block_diag(*(b[2] for b in blocks))
    D = block_diag(*(b[3] for b in blocks))
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt_s, method="zoh")
    return Ad, Bd, Cd, Dd


def _envelope(platform: Any):
    env = getattr(platform, "envelope", platform)
    try:
        return tuple(np.asarray(getattr(env, n), float) for n in
                     ("pos_min", "pos_max", "vel_max", "acc_min", "acc_max"))
    except AttributeError as exc:
        raise CueingError(f"washout: platform must provide the DOF envelope "
                          f"(pos_min, pos_max, vel_max, acc_min, acc_max): {exc}") from None


class WashoutCueing:
    """Classical washout; see the module docstring. Built by :func:`create`."""

    name = "washout"

    def __init__(self, params: WashoutParams, platform: Any, dt_s: float = 0.01):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0 < dt_s <= 0.1):
            raise CueingError(f"washout dt_s: expected a period in (0, 0.1] s, found {dt_s!r}")
        if platform is None:
            from hil.platform.kinematics import load_platform
            platform = load_platform()
        self.params = params
        self.platform = platform
        self.dt_s = float(dt_s)
        p = params
        self._pos_min, self._pos_max, self._vel_max, self._acc_min, self._acc_max = _envelope(platform)
        self._trans = _zoh_blocks([translational_filter(w, p.trans_hp_zeta, p.trans_hp_break_radps)
                                   for w in p.trans_hp_omega_radps], dt_s)
        self._tilt = _zoh_blocks([tilt_filter(p.tilt_lp_omega_radps, p.tilt_lp_zeta)] * 2, dt_s)
        self._rot = _zoh_blocks([rotational_filter(w, p.rot_hp_zeta) for w in p.rot_hp_omega_radps], dt_s)
        # Output rows of the stacked systems, reordered to (pos xyz, vel xyz, acc xyz) etc.
        self._trans_rows = np.array([3 * i + j for j in range(3) for i in range(3)])
        self._rot_rows = np.array([2 * i + j for j in range(2) for i in range(3)])
        self._f_rest = np.array([0.0, 0.0, -p.g_mps2])
        self._f_scale = np.asarray(p.force_scale)
        self._f_lim = np.asarray(p.force_limit_mps2)
        self._w_scale = np.asarray(p.omega_scale)
        self._w_lim = np.asarray(p.omega_limit_radps)
        self._ik = None
        if hasattr(platform, "len_min_m"):
            try:
                from hil.platform.kinematics import inverse_kinematics
                self._ik = inverse_kinematics
            except ImportError:  # pragma: no cover - kinematics is part of hil
                self._ik = None
        self.reset()

    def reset(self) -> None:
        self._xt = np.zeros(self._trans[0].shape[0])
        self._xl = np.zeros(self._tilt[0].shape[0])
        self._xr = np.zeros(self._rot[0].shape[0])
        self._tilt_rp = np.zeros(2)            # tilt roll, pitch, rad
        self._tilt_rate_prev = np.zeros(2)
        self._rot_rate_prev = np.zeros(3)
        self._last_f = self._f_rest.copy()
        self._last_w = np.zeros(3)
        self._lim_p = np.zeros(6)              # output limiter: pose, rate, target rate
        self._lim_v = np.zeros(6)
        self._lim_tv = np.zeros(6)

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period (``preview`` is ignored: washout is causal)."""
        t0 = time.perf_counter()
        p = self.params
        f = np.asarray(motion.specific_force_mps2, float)
        w = np.asarray(motion.angular_velocity_radps, float)
        status = "ok"
        if f.shape != (3,) or w.shape != (3,):
            raise CueingError(f"washout: expected specific_force_mps2 and angular_velocity_radps of "
                              f"shape (3,), found {f.shape} and {w.shape}")
        if not (np.all(np.isfinite(f)) and np.all(np.isfinite(w))):
            f, w, status = self._last_f, self._last_w, "fallback:nan"
        else:
            self._last_f, self._last_w = f.copy(), w.copy()
        u_f = np.clip(self._f_scale * (f - self._f_rest), -self._f_lim, self._f_lim)
        u_w = np.clip(self._w_scale * w, -self._w_lim, self._w_lim)
        # Translational channel.
        Ad, Bd, Cd, Dd = self._trans
        y = (Cd @ self._xt + Dd @ u_f)[self._trans_rows]
        self._xt = Ad @ self._xt + Bd @ u_f
        pos_xyz, vel_xyz, acc_xyz = y[0:3], y[3:6], y[6:9]
        new_tilt, tilt_rate, tilt_acc = self._tilt_step(f)
        # Rotational channel.
        Ad, Bd, Cd, Dd = self._rot
        y = (Cd @ self._xr + Dd @ u_w)[self._rot_rows]
        self._xr = Ad @ self._xr + Bd @ u_w
        ang, rate = y[0:3], y[3:6]
        rot_acc = (rate - self._rot_rate_prev) / self.dt_s
        self._rot_rate_prev = rate
        pose = np.concatenate([pos_xyz, ang + np.r_[new_tilt, 0.0]])
        pose_rate = np.concatenate([vel_xyz, rate + np.r_[tilt_rate, 0.0]])
        pose_acc = np.concatenate([acc_xyz, rot_acc + np.r_[tilt_acc, 0.0]])
        pose_c, rate_c, acc_c = self._clip(pose, pose_rate, pose_acc)
        if status == "ok" and np.max(np.abs(pose_c - pose)) > 1e-9:
            status = "clipped"
        return PlatformSetpoint(pose_c, rate_c, acc_c, status, time.perf_counter() - t0)

    def _tilt_step(self, f: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Tilt coordination (x -> pitch, y -> roll) on the unsaturated sustained deviation of
        the specific force ``f`` (3,): new (roll, pitch) tilt, its rate and acceleration."""
        p = self.params
        Ad, Bd, Cd, Dd = self._tilt
        dev_xy = p.tilt_scale * (f - self._f_rest)[:2]
        f_lp = Cd @ self._xl + Dd @ dev_xy
        self._xl = Ad @ self._xl + Bd @ dev_xy
        s = np.clip(f_lp / p.g_mps2, -1.0, 1.0)
        target = np.array([-math.asin(s[1]), math.asin(s[0])])          # roll, pitch
        target = np.clip(target, -p.tilt_angle_limit_rad, p.tilt_angle_limit_rad)
        # Rate- and acceleration-limited tracking of the target (time-optimal braking curve).
        dt, a_lim = self.dt_s, p.tilt_accel_limit_radps2
        err = target - self._tilt_rp
        want = np.sign(err) * np.minimum.reduce([np.full(2, p.tilt_rate_limit_radps),
                                                 np.sqrt(2.0 * a_lim * np.abs(err)), np.abs(err) / dt])
        tilt_rate = self._tilt_rate_prev + np.clip(want - self._tilt_rate_prev, -a_lim * dt, a_lim * dt)
        tilt_rate = np.clip(tilt_rate, -p.tilt_rate_limit_radps, p.tilt_rate_limit_radps)
        tilt_acc = (tilt_rate - self._tilt_rate_prev) / dt
        new_tilt = self._tilt_rp + tilt_rate * dt
        self._tilt_rp, self._tilt_rate_prev = new_tilt, tilt_rate
        return new_tilt, tilt_rate, tilt_acc

    def _scale_into_legs(self, pose: np.ndarray) -> np.ndarray:
        """The largest fraction of ``pose`` whose legs are inside the stroke (neutral always is)."""
        lo, hi = 0.0, 1.0
        for _ in range(3):
            scales = np.linspace(lo, hi, 17)
            ok = self._legs_ok(scales[:, None] * pose)
            i = int(np.flatnonzero(ok)[-1])
            lo, hi = scales[i], scales[min(i + 1, 16)]
        return lo * pose

    #: The output limiter plans to this fraction of the DOF envelope, leaving the platform's servo
    #: room to follow without crossing the data-sheet limits.
    LIMIT_MARGIN = 0.98

    def _clip(self, pose, rate, acc):
        """Bring the filter output into the envelope as a consistent trajectory.

        The legs are checked first: an unreachable target is scaled towards neutral (which is always
        reachable). Then every DOF goes through the platform node's time-optimal limiter
        (:func:`hil.platform.limits.limit_step`) with the DOF position, velocity and acceleration
        limits: the output pose changes by at most the velocity limit per second and its velocity by
        at most the acceleration limit, with braking distance to the position limits; its rate and
        acceleration are the differences of the limited poses, so the three always agree.
        """
        from hil.platform.limits import limit_step

        if self._ik is not None and not self._legs_ok(pose[None, :])[0]:
            pose = self._scale_into_legs(pose)
        m, dt = self.LIMIT_MARGIN, self.dt_s
        out = np.empty(6)
        for i in range(6):
            a = m * min(-self._acc_min[i], self._acc_max[i])
            v = m * self._vel_max[i]
            out[i] = limit_step(self._lim_p[i], self._lim_v[i], float(pose[i]), float(rate[i]),
                                float(self._lim_tv[i]), m * self._pos_min[i], m * self._pos_max[i], v, a, v, a, dt)
        if self._ik is not None and not self._legs_ok(out[None, :])[0]:
            # The limited path cut a corner the legs cannot reach: pull it towards neutral (rare;
            # the rate and acceleration below then come from the pulled pose, clipped to the limits).
            out = self._scale_into_legs(out)
        rate_out = np.clip((out - self._lim_p) / dt, -self._vel_max, self._vel_max)
        acc_out = np.clip((rate_out - self._lim_v) / dt, self._acc_min, self._acc_max)
        self._lim_p, self._lim_v, self._lim_tv = out, rate_out, np.asarray(rate, float).copy()
        return out, rate_out, acc_out

    def _legs_ok(self, poses: np.ndarray) -> np.ndarray:
        legs = self._ik(self.platform, poses)
        return np.all((legs >= self.platform.len_min_m) & (legs <= self.platform.len_max_m), axis=-1)


def create(params: Mapping[str, Any] | None, platform: Any, dt_s: float = 0.01, *,
           file: str | None = None) -> WashoutCueing:
    """Factory registered as ``"washout"``: ``params`` is the ``[cueing.washout]`` table."""
    return WashoutCueing(from_dict(WashoutParams, params or {}, key="cueing.washout", file=file),
                         platform, dt_s)
