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
from numba import njit

from hil.config import check_range, from_dict
from hil.constants import G_MPS2
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.cueing.washout import WashoutCueing, WashoutParams, clip1, clip_start, tilt_update

__all__ = ["AdaptiveWashoutParams", "AdaptiveWashoutCueing", "check_params", "create"]

Vec3 = tuple[float, float, float]

#: Upper bound of the adapted gains (``*_gain0``, ``*_gain_max``): the classical washout's bound on
#: its input scales (``force_scale``, ``omega_scale``); the defaults are 0.3-1.
MAX_GAIN = 2.0
#: Upper bound of the adaptation rates, 1/s per unit gradient (defaults 0.5, 2): at 1e3 a 100 Hz
#: step of a gradient of 1 already moves a gain by 10, across its whole range.
MAX_ADAPT_RATE = 1e3
#: Upper bound of the leaks back to the initial gains, 1/s (default 0.1): beyond it the leak's
#: explicit step (``leak * dt``) would overshoot the initial gain every 10 ms period.
MAX_LEAK_PER_S = 100.0
#: Upper bound of the cost weights (``delta_*``, ``w_*``; defaults 1-60).
MAX_WEIGHT = 1e6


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
        check_range("trans_zeta", self.trans_zeta, 0.1, 3.0)
        for kind in ("trans", "rot"):
            gmax = getattr(self, f"{kind}_gain_max")
            check_range(f"{kind}_gain_max", gmax, 0.0, MAX_GAIN)
            for i, v in enumerate(getattr(self, f"{kind}_gain0")):
                check_range(f"{kind}_gain0[{i}]", v, 0.0, MAX_GAIN)
                if v > gmax:
                    raise ValueError(f"{kind}_gain0[{i}]: expected <= {kind}_gain_max = {gmax}, found {v}")
            check_range(f"{kind}_adapt_rate", getattr(self, f"{kind}_adapt_rate"), 0.0, MAX_ADAPT_RATE)
            check_range(f"{kind}_leak_per_s", getattr(self, f"{kind}_leak_per_s"), 0.0, MAX_LEAK_PER_S, unit="1/s")
        for name in ("w_vel", "w_pos", "w_ang"):
            for i, v in enumerate(getattr(self, name)):
                check_range(f"{name}[{i}]", v, 0.0, MAX_WEIGHT)
        for name in ("delta_force", "delta_rate"):
            check_range(name, getattr(self, name), 0.0, MAX_WEIGHT)
        # the tilt channel is the classical washout's (:class:`WashoutParams`): its ranges
        check_range("tilt_lp_omega_radps", self.tilt_lp_omega_radps, 0.0, 50.0, lo_open=True, unit="rad/s")
        check_range("tilt_rate_limit_radps", self.tilt_rate_limit_radps, 0.0, 1.0, unit="rad/s")
        check_range("g_mps2", self.g_mps2, 9.0, 10.5, unit="m/s^2")


class AdaptiveWashoutCueing(WashoutCueing):
    """Adaptive washout; see the module docstring. ``gains`` (6,): the current (x, y, z, roll,
    pitch, yaw) gains; ``last_gradient`` (6,): dJ/dp of the last step."""

    name = "adaptive_washout"

    def __init__(self, params: AdaptiveWashoutParams, platform: Any, dt_s: float = 0.01):
        self.ad_params = p = params
        # Per-step constants, evaluated once here rather than in every period's update: rows d, e
        # (the translational washouts' 2 zeta w, w^2), c (the rotational break frequencies), and
        # the cost weights w_vel, w_pos, w_ang, per axis; rows p0, adaptation rate, leak and bound
        # of the gains, per gain.
        om = np.asarray(p.trans_omega_radps, float)
        self._axis_c = np.array([2.0 * p.trans_zeta * om, om * om, p.rot_omega_radps, p.w_vel, p.w_pos, p.w_ang], float)
        self._gain_c = np.array([np.concatenate([p.trans_gain0, p.rot_gain0]),
                                 np.concatenate([np.full(3, p.trans_adapt_rate), np.full(3, p.rot_adapt_rate)]),
                                 np.concatenate([np.full(3, p.trans_leak_per_s), np.full(3, p.rot_leak_per_s)]),
                                 np.concatenate([np.full(3, p.trans_gain_max), np.full(3, p.rot_gain_max)])], float)
        super().__init__(WashoutParams(tilt_lp_omega_radps=params.tilt_lp_omega_radps,
                                       tilt_rate_limit_radps=params.tilt_rate_limit_radps,
                                       g_mps2=params.g_mps2), platform, dt_s)
        self._cost_c = np.array([p.delta_force, p.delta_rate, p.g_mps2, self.dt_s], float)
        _adaptive_step(self._f_rest, np.zeros(3), self._f_rest, *self._tilt, self._xl.copy(), self._tilt_c,
                       self._tilt_rp.copy(), self._tilt_rate_prev.copy(), self.gains.copy(), self._states.copy(),
                       self._axis_c, self._gain_c, self._cost_c, np.empty(6), self._state.copy(), *self._clip_args,
                       np.zeros((5, 6)), self._work6.copy(), self._work66.copy())

    def reset(self) -> None:
        super().reset()
        p = self.ad_params
        self.gains = np.concatenate([p.trans_gain0, p.rot_gain0]).astype(float)
        #: rows: translational position, velocity, their sensitivities dx/dp, dx'/dp, the rotational
        #: angle and its sensitivity, per axis (updated in place by :func:`_adaptive_step`)
        self._states = np.zeros((6, 3))
        self._x, self._v, self._s, self._sd, self._beta, self._sigma = self._states
        self.last_gradient = np.zeros(6)

    def cost_gradient(self, u: np.ndarray, w: np.ndarray, tilt_force: np.ndarray) -> np.ndarray:
        """dJ/dp (6,) at the current state for vehicle inputs ``u`` (3,), ``w`` (3,) and the
        tilt's part of the platform's specific force ``tilt_force`` (3,) (module docstring;
        :func:`_gradient_into`, the step's own)."""
        grad = np.empty(6)
        _gradient_into(np.ascontiguousarray(u, float), np.ascontiguousarray(w, float),
                       np.ascontiguousarray(tilt_force, float), self.gains, self._states, self._axis_c,
                       self.ad_params.delta_force, self.ad_params.delta_rate, grad)
        return grad

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period (``preview`` is ignored: the adaptive washout is causal): the tilt,
        the gains' descent, the washouts and the output limiter in one compiled call
        (:func:`_adaptive_step`), then the setpoint (:meth:`_setpoint`)."""
        t0 = time.perf_counter()
        f, w, status = self._motion_in(motion)
        res, grad = np.empty((5, 6)), np.empty(6)
        code = _adaptive_step(f, w, self._f_rest, *self._tilt, self._xl, self._tilt_c, self._tilt_rp,
                              self._tilt_rate_prev, self.gains, self._states, self._axis_c, self._gain_c, self._cost_c,
                              grad, self._state, *self._clip_args, res, self._work6, self._work66)
        self.last_gradient = grad
        return self._setpoint(res, code, status, t0)


@njit(cache=True, nogil=True)
def _gradient_into(u, w, tilt_force, gains, states, axis_c, delta_force, delta_rate, grad) -> None:
    """dJ/dp (6,) into ``grad`` (:meth:`AdaptiveWashoutCueing.cost_gradient`; ``states`` and
    ``axis_c`` as :attr:`AdaptiveWashoutCueing._states` and ``_axis_c``)."""
    x, v, s, sd, beta, sigma = states[0], states[1], states[2], states[3], states[4], states[5]
    d, e, c, w_vel, w_pos, w_ang = axis_c[0], axis_c[1], axis_c[2], axis_c[3], axis_c[4], axis_c[5]
    for i in range(3):
        acc = gains[i] * u[i] - d[i] * v[i] - e[i] * x[i]
        dacc = u[i] - d[i] * sd[i] - e[i] * s[i]
        grad[i] = -delta_force * (u[i] - acc - tilt_force[i]) * dacc + w_vel[i] * v[i] * sd[i] + w_pos[i] * x[i] * s[i]
        wp = gains[3 + i] * w[i] - c[i] * beta[i]
        dwp = w[i] - c[i] * sigma[i]
        grad[3 + i] = -delta_rate * (w[i] - wp) * dwp + w_ang[i] * beta[i] * sigma[i]


@njit(cache=True, nogil=True)
def _adaptive_step(f, w, f_rest, l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate, gains, states, axis_c, gain_c, cost_c,
                   grad, state, dof_lim, env, c, platform_joints, base_joints, gc, brake_acc, com_m, inertia_kgm2, res,
                   work6, work66) -> int:
    """One period of the adaptive washout before the envelope (module docstring): the tilt
    coordination (:func:`hil.cueing.washout.tilt_update`, the classical one; ``tilt_rp``,
    ``tilt_rate`` and its filter state ``xl`` updated), the gradient (:func:`_gradient_into`,
    into ``grad``), the gains' steepest descent with the leak (within [0, bound]), then the
    washouts and their sensitivities (semi-implicit Euler, ``states`` updated). Their pose and
    rate (the washouts' translation, the rotation cue plus the tilt) go into ``res[3]``,
    ``res[4]`` and through the output limiter (:func:`hil.cueing.washout.clip_start`, whose
    result this is; the arguments from ``state`` on are its)."""
    delta_force, delta_rate, g, dt = cost_c[0], cost_c[1], cost_c[2], cost_c[3]
    pose, rate = res[3], res[4]
    u = np.empty(3)
    for i in range(3):
        u[i] = f[i] - f_rest[i]
    tilt_update(u[0], u[1], l_ab, l_cd, xl, tilt_c, tilt_rp, tilt_rate)
    t_roll, t_pitch, r_roll, r_pitch = tilt_rp[0], tilt_rp[1], tilt_rate[0], tilt_rate[1]
    tilt_force = np.empty(3)
    tilt_force[0], tilt_force[1], tilt_force[2] = g * t_pitch, -g * t_roll, 0.0
    _gradient_into(u, w, tilt_force, gains, states, axis_c, delta_force, delta_rate, grad)
    g0, adapt, leak, gmax = gain_c[0], gain_c[1], gain_c[2], gain_c[3]
    for i in range(6):                 # steepest descent on the gains, with the leak back to p0
        gains[i] = clip1(gains[i] + dt * (-adapt[i] * grad[i] - leak[i] * (gains[i] - g0[i])), 0.0, gmax[i])
    x, v, s, sd, beta, sigma = states[0], states[1], states[2], states[3], states[4], states[5]
    d, e, brk = axis_c[0], axis_c[1], axis_c[2]
    for i in range(3):
        acc = gains[i] * u[i] - d[i] * v[i] - e[i] * x[i]        # translational washout, sensitivity
        v[i] = v[i] + dt * acc
        x[i] = x[i] + dt * v[i]
        sacc = u[i] - d[i] * sd[i] - e[i] * s[i]
        sd[i] = sd[i] + dt * sacc
        s[i] = s[i] + dt * sd[i]
        wp = gains[3 + i] * w[i] - brk[i] * beta[i]             # rotational washout, sensitivity
        beta[i] = beta[i] + dt * wp
        sigma[i] = sigma[i] + dt * (w[i] - brk[i] * sigma[i])
        pose[i], rate[i] = x[i], v[i]
        rate[3 + i] = wp
    pose[3], pose[4], pose[5] = beta[0] + t_roll, beta[1] + t_pitch, beta[2] + 0.0
    rate[3], rate[4], rate[5] = rate[3] + r_roll, rate[4] + r_pitch, rate[5] + 0.0
    return clip_start(pose, rate, tilt_rp, state, dof_lim, env, c, platform_joints, base_joints, gc, brake_acc, com_m,
                      inertia_kgm2, res, work6, work66)


def check_params(params: Mapping[str, Any] | None, *, file: str | None = None) -> None:
    """Check ``[cueing.adaptive_washout]`` as :func:`create` would, without a platform: a
    :class:`~hil.errors.ConfigError` naming the key."""
    from_dict(AdaptiveWashoutParams, params or {}, key="cueing.adaptive_washout", file=file)


def create(params: Mapping[str, Any] | AdaptiveWashoutParams | None, platform: Any, dt_s: float = 0.01, *,
           file: str | None = None) -> AdaptiveWashoutCueing:
    """Factory registered as ``"adaptive_washout"``: ``params`` is ``[cueing.adaptive_washout]``."""
    p = params if isinstance(params, AdaptiveWashoutParams) else from_dict(
        AdaptiveWashoutParams, params or {}, key="cueing.adaptive_washout", file=file)
    return AdaptiveWashoutCueing(p, platform, dt_s)
