"""Adaptive washout (Nahon/Reid type): washout gains adapted online by steepest descent on a cost.

The classical structure (:mod:`hil.cueing.washout`: tilt coordination by the same low-pass and
rate limiter) with the translational and rotational high-pass channels replaced by second- and
first-order washouts whose *gains* adapt (Augusto & Loureiro, *Motion Cueing in the Chalmers
Driving Simulator: an MPC approach*, Chalmers, 2009, §2.1; Nahon & Reid's coordinated adaptive
washout). Per translational axis i, with ``u`` the vehicle's specific-force deviation from 1 g::

    platform   x'' = p u - d x' - e x                     (p adapted, d = 2 zeta w, e = w^2)
    felt       f_p = x'' + tilt part (g theta in x, -g phi in y)
    cost       J = 1/2 [ delta (u - f_p)^2 + w_v x'^2 + w_x x^2 ]
    gradient   dJ/dp = -delta (u - f_p) dx''/dp + w_v x' s' + w_x x s,
               sensitivity s = dx/dp:  s'' = u - d s' - e s,  dx''/dp = u - d s' - e s
    update     p' = -G dJ/dp - k (p - p0),  p in [0, p_max]

and per rotational axis, with ``w`` the vehicle's angular rate: ``beta' = p_r w - c beta`` (rate
``w_p = beta'``), ``J_r = 1/2 [delta_r (w - w_p)^2 + w_b beta^2]``, sensitivity ``sigma' = w - c
sigma``, ``dw_p/dp_r = w - c sigma``. The steepest descent raises a gain while the cueing error
dominates and lowers it when the platform excursion does; the leak ``k`` pulls it back to ``p0``.
The pose goes through the classical washout's envelope limiter.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from hil.config import check_range, from_dict
from hil.constants import G_MPS2
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.cueing.washout import WashoutCueing, WashoutParams

__all__ = ["AdaptiveWashoutParams", "AdaptiveWashoutCueing", "create"]

Vec3 = tuple[float, float, float]


@dataclass(frozen=True)
class AdaptiveWashoutParams:
    """``[cueing.adaptive_washout]``; 3-tuples are (x, y, z) or (roll, pitch, yaw)."""

    #: Washout natural frequency (rad/s) and damping of the translational channels.
    trans_omega_radps: Vec3 = (1.5, 1.5, 2.5)
    trans_zeta: float = 1.0
    #: Initial (and leak target) translational gains, and their upper bound.
    trans_gain0: Vec3 = (0.5, 0.5, 0.4)
    trans_gain_max: float = 1.0
    #: Cost weights: felt error 1/(m/s^2)^2, platform velocity 1/(m/s)^2, position 1/m^2.
    delta_force: float = 1.0
    w_vel: Vec3 = (2.0, 2.0, 4.0)
    w_pos: Vec3 = (20.0, 20.0, 60.0)
    #: Adaptation rate (1/s per unit gradient) and leak back to the initial gain, 1/s.
    trans_adapt_rate: float = 0.5
    trans_leak_per_s: float = 0.1
    #: Rotational washout break frequency, rad/s; initial gains and bound.
    rot_omega_radps: Vec3 = (1.0, 1.0, 0.3)
    rot_gain0: Vec3 = (0.3, 0.3, 0.6)
    rot_gain_max: float = 1.0
    #: Rotational cost weights: felt rate error 1/(rad/s)^2, angle 1/rad^2.
    delta_rate: float = 1.0
    w_ang: Vec3 = (20.0, 20.0, 2.0)
    rot_adapt_rate: float = 2.0
    rot_leak_per_s: float = 0.1
    #: The tilt-coordination channel (classical washout's).
    tilt_lp_omega_radps: float = 1.25
    tilt_rate_limit_radps: float = 0.0436
    g_mps2: float = G_MPS2

    def __post_init__(self) -> None:
        for name in ("trans_omega_radps", "rot_omega_radps"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0, 50.0, lo_open=True, unit="rad/s")
        for name in ("trans_gain0", "rot_gain0", "w_vel", "w_pos", "w_ang"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0)
        for name in ("trans_zeta", "trans_gain_max", "delta_force", "trans_adapt_rate", "trans_leak_per_s",
                     "rot_gain_max", "delta_rate", "rot_adapt_rate", "rot_leak_per_s"):
            check_range(name, getattr(self, name), 0.0)
        check_range("tilt_lp_omega_radps", self.tilt_lp_omega_radps, 0.0, 50.0, lo_open=True, unit="rad/s")
        check_range("tilt_rate_limit_radps", self.tilt_rate_limit_radps, 0.0, 1.0, unit="rad/s")


class AdaptiveWashoutCueing(WashoutCueing):
    """Adaptive washout; see the module docstring. ``gains`` (6,): the current (x, y, z, roll,
    pitch, yaw) gains; ``last_gradient`` (6,): dJ/dp of the last step."""

    name = "adaptive_washout"

    def __init__(self, params: AdaptiveWashoutParams, platform: Any, dt_s: float = 0.01):
        self.ad_params = p = params
        # Per-step constants, evaluated once here rather than in every period's update.
        self._om = np.asarray(p.trans_omega_radps)
        self._d, self._e = 2.0 * p.trans_zeta * self._om, self._om * self._om
        self._c = np.asarray(p.rot_omega_radps)
        self._w_vel_a, self._w_pos_a, self._w_ang_a = np.asarray(p.w_vel), np.asarray(p.w_pos), np.asarray(p.w_ang)
        self._g0 = np.concatenate([p.trans_gain0, p.rot_gain0])
        self._rate = np.concatenate([np.full(3, p.trans_adapt_rate), np.full(3, p.rot_adapt_rate)])
        self._leak = np.concatenate([np.full(3, p.trans_leak_per_s), np.full(3, p.rot_leak_per_s)])
        self._gmax = np.concatenate([np.full(3, p.trans_gain_max), np.full(3, p.rot_gain_max)])
        super().__init__(WashoutParams(tilt_lp_omega_radps=params.tilt_lp_omega_radps,
                                       tilt_rate_limit_radps=params.tilt_rate_limit_radps,
                                       g_mps2=params.g_mps2), platform, dt_s)

    def reset(self) -> None:
        super().reset()
        p = self.ad_params
        self.gains = np.concatenate([p.trans_gain0, p.rot_gain0]).astype(float)
        self._x = np.zeros(3)         # translational position, velocity
        self._v = np.zeros(3)
        self._s = np.zeros(3)         # sensitivities dx/dp, dx'/dp
        self._sd = np.zeros(3)
        self._beta = np.zeros(3)      # rotational angle and its sensitivity
        self._sigma = np.zeros(3)
        self.last_gradient = np.zeros(6)

    def cost_gradient(self, u: np.ndarray, w: np.ndarray, tilt_force: np.ndarray) -> np.ndarray:
        """dJ/dp (6,) at the current state for vehicle inputs ``u`` (3,), ``w`` (3,) and the
        tilt's part of the platform's specific force ``tilt_force`` (3,) (module docstring)."""
        p = self.ad_params
        d, e = self._d, self._e
        acc = self.gains[:3] * u - d * self._v - e * self._x
        dacc = u - d * self._sd - e * self._s
        g_t = -p.delta_force * (u - acc - tilt_force) * dacc + self._w_vel_a * self._v * self._sd \
            + self._w_pos_a * self._x * self._s
        c = self._c
        wp = self.gains[3:] * w - c * self._beta
        dwp = w - c * self._sigma
        g_r = -p.delta_rate * (w - wp) * dwp + self._w_ang_a * self._beta * self._sigma
        return np.concatenate([g_t, g_r])

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period (``preview`` is ignored: the adaptive washout is causal)."""
        t0 = time.perf_counter()
        p, dt = self.ad_params, self.dt_s
        f, w, status = self._motion_in(motion)
        u = f - self._f_rest
        (t_roll, t_pitch), (r_roll, r_pitch) = self._tilt_step(u)
        tilt_force = np.array([p.g_mps2 * t_pitch, -p.g_mps2 * t_roll, 0.0])
        grad = self.cost_gradient(u, w, tilt_force)
        self.last_gradient = grad
        # steepest descent on the gains, with the leak back to the initial gains
        self.gains = np.clip(self.gains + dt * (-self._rate * grad - self._leak * (self.gains - self._g0)),
                             0.0, self._gmax)
        # translational washout and its sensitivity (semi-implicit Euler)
        d, e = self._d, self._e
        acc = self.gains[:3] * u - d * self._v - e * self._x
        self._v = self._v + dt * acc
        self._x = self._x + dt * self._v
        sacc = u - d * self._sd - e * self._s
        self._sd = self._sd + dt * sacc
        self._s = self._s + dt * self._sd
        # rotational washout and its sensitivity
        c = self._c
        wp = self.gains[3:] * w - c * self._beta
        self._beta = self._beta + dt * wp
        self._sigma = self._sigma + dt * (w - c * self._sigma)
        # the rotation cue plus tilt, as floats (yaw + 0.0 as in the array form beta + (tilt, 0))
        (b_r, b_p, b_y), (w_r, w_p, w_y) = self._beta.tolist(), wp.tolist()
        pose = self._x.tolist() + [b_r + t_roll, b_p + t_pitch, b_y + 0.0]
        rate = self._v.tolist() + [w_r + r_roll, w_p + r_pitch, w_y + 0.0]
        return self._setpoint(pose, rate, status, t0)


def create(params: Mapping[str, Any] | AdaptiveWashoutParams | None, platform: Any, dt_s: float = 0.01, *,
           file: str | None = None) -> AdaptiveWashoutCueing:
    """Factory registered as ``"adaptive_washout"``: ``params`` is ``[cueing.adaptive_washout]``."""
    p = params if isinstance(params, AdaptiveWashoutParams) else from_dict(
        AdaptiveWashoutParams, params or {}, key="cueing.adaptive_washout", file=file)
    return AdaptiveWashoutCueing(p, platform, dt_s)
