"""Optimal washout (Sivan/Telban type): washout filters from an LQ problem on the vestibular model.

Per channel (longitudinal: surge + pitch; lateral: sway + roll; heave; yaw) the filters are the
closed loop of an infinite-horizon LQ regulator computed once with
:func:`scipy.linalg.solve_continuous_are` (Augusto & Loureiro, *Motion Cueing in the Chalmers
Driving Simulator: an MPC approach*, Chalmers, 2009, §2.1 on the optimal and adaptive
alternatives to the classical washout; Telban & Cardullo's formulation)::

    state  x = [ x_e (vestibular error states) | x_d (platform position, velocity, angle) | x_n ]
    input  u = [ a (platform acceleration, m/s^2) | w (platform angular rate, rad/s) ]

* ``x_e``: the linear vestibular model (:mod:`hil.perception`: otolith, canal) driven by the
  *difference* of platform and vehicle inputs, so its output ``e`` is felt platform minus felt
  vehicle. On the platform the otolith feels ``a + g theta`` (surge, pitch) or ``a - g phi``
  (sway, roll): tilt coordination is part of the optimum, not a separate channel.
* ``x_d``: platform position/velocity (``p' = v``, ``v' = a``) and angle (``theta' = w``).
* ``x_n``: the vehicle inputs as first-order coloured noise ``x_n' = -w_noise x_n + white``
  (the LQ design's model of what the vehicle does; at run time ``x_n`` is the measured input).

Cost ``J = int e'Qe + x_d' W x_d + u'Ru dt``, ``u = -K x``: the optimal washout filter from vehicle
input to platform motion is this closed loop with ``x_n`` the measured vehicle input. The output
goes through the classical washout's envelope limiter (:class:`hil.cueing.washout.WashoutCueing`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np
import scipy.linalg
from numba import njit

from hil.config import check_range, from_dict
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.cueing.washout import WashoutCueing, WashoutParams, clip_start
from hil.errors import ConfigError
from hil.perception import VestibularParams, canal_state_space, otolith_state_space

__all__ = ["OptimalWashoutParams", "OptimalWashoutCueing", "Channel", "channel_lq", "design", "check_params",
           "create"]

Vec4 = tuple[float, float, float, float]

#: The channels, in the order of the 4-tuples.
CHANNELS = ("longitudinal", "lateral", "heave", "yaw")
#: Upper bound of every weight (``q_*``, ``w_*``, ``r_*``): 1000 x the largest default (0.05-1000).
#: The Riccati equation of every channel still solves at 1e12 against the default weights; at
#: 1e300 it fails ("Reordering failed").
MAX_WEIGHT = 1e6


@dataclass(frozen=True)
class OptimalWashoutParams:
    """``[cueing.optimal_washout]``; 4-tuples are per channel (longitudinal, lateral, heave, yaw)."""

    #: Weight on the felt specific-force error, 1/(m/s^2)^2 (longitudinal, lateral, heave; yaw unused).
    q_force: Vec4 = (1.0, 1.0, 1.0, 0.0)
    #: Weight on the felt angular-rate error, 1/(rad/s)^2 (pitch, roll, -, yaw).
    q_rate: Vec4 = (1000.0, 1000.0, 0.0, 300.0)
    #: Weights on platform position 1/m^2, velocity 1/(m/s)^2 and angle 1/rad^2.
    w_pos: Vec4 = (4.0, 4.0, 10.0, 0.0)
    w_vel: Vec4 = (1.0, 1.0, 2.0, 0.0)
    w_ang: Vec4 = (0.5, 0.5, 0.0, 2.0)
    #: Input weights: acceleration 1/(m/s^2)^2, angular rate 1/(rad/s)^2.
    r_acc: Vec4 = (0.05, 0.05, 0.05, 0.0)
    r_rate: Vec4 = (1.0, 1.0, 0.0, 1.0)
    #: Break frequency of the vehicle-input noise model, rad/s.
    noise_omega_radps: float = 0.5
    #: Vestibular model of the design.
    vestibular: VestibularParams = VestibularParams()

    def __post_init__(self) -> None:
        for name in ("q_force", "q_rate", "w_pos", "w_vel", "w_ang", "r_acc", "r_rate"):
            vals = getattr(self, name)
            if len(vals) != 4:
                raise ValueError(f"{name}: expected 4 values (longitudinal, lateral, heave, yaw), found {len(vals)}")
            for i, v in enumerate(vals):
                check_range(f"{name}[{i}]", v, 0.0, MAX_WEIGHT)
        # the LQ design needs a positive weight on every input a channel has (u'Ru > 0), and on
        # every platform state that nothing felt depends on: the position of the translational
        # channels and the yaw angle (the otolith feels the tilt, nothing feels the position or
        # the heading), or no weight pulls it back and the closed loop keeps a pole at 0
        for name, used, what in (("r_acc", (0, 1, 2), "input weight"), ("r_rate", (0, 1, 3), "input weight"),
                                 ("w_pos", (0, 1, 2), "position weight, which washes the platform back"),
                                 ("w_ang", (3,), "angle weight, which washes the platform back")):
            for i in used:
                v = getattr(self, name)[i]
                if not v > 0.0:
                    raise ValueError(f"{name}[{i}]: expected > 0 (the {CHANNELS[i]} channel's {what}), found {v}")
        check_range("noise_omega_radps", self.noise_omega_radps, 0.0, 100.0, lo_open=True, unit="rad/s")


@dataclass(frozen=True)
class Channel:
    """One channel's LQ design: ``x' = A x + B u``, cost ``x'Qx + u'Ru``, gain ``K``, Riccati ``P``.

    ``dofs``: platform DOFs of ``[acc DOF, angle DOF]`` (-1: none); ``vehicle``: indices into
    the vehicle input ``[f_x, f_y, f_z + g, w_x, w_y, w_z]`` of the channel's ``x_n``; slices of
    the state: ``xe``, ``xd`` (pos, vel, angle as present), ``xn``.
    """

    a: np.ndarray
    b: np.ndarray
    q: np.ndarray
    r: np.ndarray
    k: np.ndarray
    p: np.ndarray
    dofs: tuple[int, int]
    vehicle: tuple[int, ...]
    xe: slice
    xd: slice
    xn: slice


def channel_lq(which: int, params: OptimalWashoutParams) -> Channel:
    """The LQ design of channel ``which`` (0 longitudinal, 1 lateral, 2 heave, 3 yaw)."""
    vp = params.vestibular
    g = vp.g_mps2
    has_acc = which in (0, 1, 2)
    has_rot = which in (0, 1, 3)
    rot_axis = {0: 1, 1: 0, 3: 2}.get(which, -1)         # pitch, roll, yaw
    tilt = {0: g, 1: -g}.get(which, 0.0)                  # f_x = a + g theta, f_y = a - g phi
    blocks_a, blocks_b, blocks_c = [], [], []
    if has_acc:
        a_o, b_o, c_o, _ = otolith_state_space(vp.k, vp.tau_l_s, vp.tau_s_s, vp.tau_a_s)
        blocks_a.append(a_o); blocks_b.append(("oto", b_o)); blocks_c.append(c_o)
    if has_rot:
        a_c, b_c, c_c, _ = canal_state_space(vp.tl_s[rot_axis], vp.ts_s, vp.ta_s)
        blocks_a.append(a_c); blocks_b.append(("scc", b_c)); blocks_c.append(c_c)
    a_e = scipy.linalg.block_diag(*blocks_a)
    c_e = scipy.linalg.block_diag(*blocks_c)
    ne = a_e.shape[0]
    nd = (2 if has_acc else 0) + (1 if has_rot else 0)
    nu = int(has_acc) + int(has_rot)
    nn = nu
    nx = ne + nd + nn
    xe, xd, xn = slice(0, ne), slice(ne, ne + nd), slice(ne + nd, nx)
    a = np.zeros((nx, nx))
    b = np.zeros((nx, nu))
    a[xe, xe] = a_e
    row = 0
    i_pos = ne if has_acc else -1
    i_ang = ne + (2 if has_acc else 0) if has_rot else -1
    for kind, b_blk in blocks_b:
        n_blk = b_blk.shape[0]
        rows = slice(row, row + n_blk)
        col = 0 if kind == "oto" else (1 if has_acc else 0)        # input and noise column
        b[rows, col] = b_blk[:, 0]                                   # platform input
        a[rows, ne + nd + col] = -b_blk[:, 0]                        # minus the vehicle input
        if kind == "oto" and has_rot and tilt != 0.0:
            a[rows, i_ang] = tilt * b_blk[:, 0]                      # gravity through the tilt angle
        row += n_blk
    if has_acc:
        a[i_pos, i_pos + 1] = 1.0
        b[i_pos + 1, 0] = 1.0
    if has_rot:
        b[i_ang, nu - 1] = 1.0
    a[xn, xn] = -params.noise_omega_radps * np.eye(nn)
    qe = np.diag(([params.q_force[which]] if has_acc else []) + ([params.q_rate[which]] if has_rot else []))
    q = np.zeros((nx, nx))
    q[xe, xe] = c_e.T @ qe @ c_e
    wd = ([params.w_pos[which], params.w_vel[which]] if has_acc else []) + ([params.w_ang[which]] if has_rot else [])
    q[xd, xd] = np.diag(wd)
    r = np.diag(([params.r_acc[which]] if has_acc else []) + ([params.r_rate[which]] if has_rot else []))
    if np.any(np.diag(r) <= 0.0):
        raise ValueError(f"channel {which}: input weights must be > 0, found {np.diag(r).tolist()}")
    p = scipy.linalg.solve_continuous_are(a, b, q, r)
    k = np.linalg.solve(r, b.T @ p)
    vehicle = tuple(([{0: 0, 1: 1, 2: 2}[which]] if has_acc else []) + ([3 + rot_axis] if has_rot else []))
    dofs = ({0: 0, 1: 1, 2: 2}[which] if has_acc else -1, 3 + rot_axis if has_rot else -1)
    return Channel(a, b, q, r, k, p, dofs, vehicle, xe, xd, xn)


def design(params: OptimalWashoutParams, *, file: str | None = None,
           key: str = "cueing.optimal_washout") -> list[Channel]:
    """The four channels' LQ designs (:func:`channel_lq`). Weights with which a channel has no
    stabilising design (the Riccati equation fails) are a :class:`ConfigError` naming ``key``, the
    channel and the reason, as is a closed loop that does not wash out (a pole at or right of 0).
    :class:`OptimalWashoutParams` refuses the weights known to do that; this is the backstop."""
    channels = []
    for i, name in enumerate(CHANNELS):
        try:
            ch = channel_lq(i, params)
        except (ValueError, ArithmeticError) as exc:     # LinAlgError is a ValueError
            raise ConfigError(f"the {name} channel's weights (q_force, q_rate, w_pos, w_vel, w_ang, r_acc, r_rate "
                              f"[{i}]) give no LQ design ({type(exc).__name__}: {str(exc).rstrip('.')})",
                              file=file, key=key) from None
        poles = np.linalg.eigvals(ch.a - ch.b @ ch.k)
        if not (np.all(np.isfinite(poles)) and np.max(poles.real) < -1e-9):
            raise ConfigError(f"the {name} channel's weights (q_force, q_rate, w_pos, w_vel, w_ang, r_acc, r_rate "
                              f"[{i}]) do not wash the platform out: expected every closed-loop pole < 0 rad/s, "
                              f"found one at {np.max(poles.real):.3g} rad/s", file=file, key=key)
        channels.append(ch)
    return channels


def check_params(params: Mapping[str, Any] | None, *, file: str | None = None) -> None:
    """Check ``[cueing.optimal_washout]`` as :func:`create` would (its keys, ranges and the LQ
    design, :func:`design`) without a platform: a :class:`ConfigError` naming the key."""
    design(from_dict(OptimalWashoutParams, params or {}, key="cueing.optimal_washout", file=file), file=file)


class OptimalWashoutCueing(WashoutCueing):
    """Optimal washout; see the module docstring. Built by :func:`create`."""

    name = "optimal_washout"

    def __init__(self, params: OptimalWashoutParams, platform: Any, dt_s: float = 0.01, *, file: str | None = None):
        super().__init__(WashoutParams(g_mps2=params.vestibular.g_mps2), platform, dt_s)
        self.opt_params = params
        self.channels = design(params, file=file)
        self._disc = []
        for ch in self.channels:
            # closed loop with x_n replaced by the measured input: x' = (A - B K) x, x_n held
            # over the period (ZOH of the [x_e | x_d] part with x_n as an input)
            acl = ch.a - ch.b @ ch.k
            keep = np.r_[np.arange(ch.xe.start, ch.xe.stop), np.arange(ch.xd.start, ch.xd.stop)]
            nin = np.arange(ch.xn.start, ch.xn.stop)
            aa, bb = acl[np.ix_(keep, keep)], acl[np.ix_(keep, nin)]
            n, m = len(keep), len(nin)
            aug = np.zeros((n + m, n + m))
            aug[:n, :n], aug[:n, n:] = aa, bb
            e = scipy.linalg.expm(aug * dt_s)
            # per step (:func:`_optimal_step`): the vehicle inputs of the channel (an index array),
            # the discrete [x_e | x_d] update, -K (negated once), whether the channel has an angle
            # DOF (whose rate is -K x), where x_d starts in the state, the acceleration and the
            # angle DOF (-1: none)
            self._disc.append((np.array(ch.vehicle, np.int64), np.ascontiguousarray(e[:n, :n]),
                               np.ascontiguousarray(e[:n, n:]), np.ascontiguousarray(-ch.k), ch.dofs[1] >= 0,
                               ch.xd.start, ch.dofs[0], ch.dofs[1]))
        self._disc = tuple(self._disc)
        self.reset()
        _optimal_step(self._f_rest, np.zeros(3), self._f_rest, self._disc, tuple(x.copy() for x in self._x),
                      self._tilt_rp.copy(), self._state.copy(), *self._clip_args, np.zeros((5, 6)), self._work6.copy(), self._work66.copy())

    def reset(self) -> None:
        super().reset()
        if hasattr(self, "channels"):
            self._x = tuple(np.zeros(ch.a.shape[0] - (ch.xn.stop - ch.xn.start)) for ch in self.channels)

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period (``preview`` is ignored: the optimal washout is causal): the four
        channels' closed loops and the output limiter in one compiled call (:func:`_optimal_step`),
        then the setpoint (:meth:`_setpoint`)."""
        t0 = time.perf_counter()
        f, w, status = self._motion_in(motion)
        res = np.empty((5, 6))
        code = _optimal_step(f, w, self._f_rest, self._disc, self._x, self._tilt_rp, self._state, *self._clip_args, res,
                             self._work6, self._work66)
        return self._setpoint(res, code, status, t0)


@njit(cache=True, nogil=True)
def _channel_step(x, u_veh, vehicle, ad, bd, neg_k, has_rate) -> float:
    """One period of one channel's closed loop: ``x`` (the [x_e | x_d] state) <- ``ad x + bd x_n``
    in place, ``x_n = u_veh[vehicle]`` the channel's vehicle inputs held over the period. Returns
    the angle DOF's rate ``u = -K [x | x_n]`` (its last entry) at the period's start when
    ``has_rate`` (0.0 otherwise)."""
    xn = u_veh[vehicle]
    u_rate = 0.0
    if has_rate:
        x_full = np.zeros(x.shape[0] + xn.shape[0])
        x_full[:x.shape[0]] = x
        x_full[x.shape[0]:] = xn
        if neg_k.shape[0] == 1:        # numpy's product of one row is a dot product, not BLAS's gemv:
            u_rate = np.dot(neg_k[0], x_full)   # summed as that, so the rate is the array form's bit for bit
        else:
            u_rate = (neg_k @ x_full)[-1]
    x[:] = ad @ x + bd @ xn
    return u_rate


@njit(cache=True, nogil=True)
def _optimal_step(f, w, f_rest, channels, xs, tilt_rp, state, dof_lim, env, c, platform_joints, base_joints, gc, brake_acc,
                  com_m, inertia_kgm2, res, work6, work66) -> int:
    """The optimal washout's period: the vehicle input ``[f - f_rest | w]``, each channel's step
    (:func:`_channel_step`; ``channels`` as :attr:`OptimalWashoutCueing._disc`, their states
    ``xs``), the platform pose (the channels' x_d: position and velocity of the acceleration
    DOF, angle of the angle DOF) and rate (the angle DOF's: ``-K x``) into ``res[3]``,
    ``res[4]``, then the output limiter (:func:`hil.cueing.washout.clip_start`, whose result
    this is; the arguments from ``tilt_rp`` on are its: the optimal washout has no tilt channel
    of its own, the limiter's shortened steps move ``tilt_rp``, the pose its pre-scaling aims at)."""
    u_veh = np.empty(6)
    for i in range(3):
        u_veh[i] = f[i] - f_rest[i]
        u_veh[3 + i] = w[i]
    pose, rate = res[3], res[4]
    pose[:] = 0.0
    rate[:] = 0.0
    for k in range(len(channels)):
        vehicle, ad, bd, neg_k, has_rate, xd, dof_acc, dof_ang = channels[k]
        x = xs[k]
        u_rate = _channel_step(x, u_veh, vehicle, ad, bd, neg_k, has_rate)
        j = xd
        if dof_acc >= 0:
            pose[dof_acc], rate[dof_acc] = x[xd], x[xd + 1]
            j = xd + 2
        if has_rate:
            pose[dof_ang], rate[dof_ang] = x[j], u_rate
    return clip_start(pose, rate, tilt_rp, state, dof_lim, env, c, platform_joints, base_joints, gc,
                      brake_acc, com_m, inertia_kgm2, res, work6, work66)


def create(params: Mapping[str, Any] | OptimalWashoutParams | None, platform: Any, dt_s: float = 0.01, *,
           file: str | None = None) -> OptimalWashoutCueing:
    """Factory registered as ``"optimal_washout"``: ``params`` is ``[cueing.optimal_washout]``."""
    p = params if isinstance(params, OptimalWashoutParams) else from_dict(
        OptimalWashoutParams, params or {}, key="cueing.optimal_washout", file=file)
    return OptimalWashoutCueing(p, platform, dt_s, file=file)
