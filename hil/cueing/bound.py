"""The offline optimum of a drive: one large QP over the whole drive, its future known.

What the platform could do at best for a given drive (the "physical limit" every cueing algorithm
is measured against): the MPC's linear plant (:mod:`hil.cueing.mpc_model`: vestibular model of the
driver on the platform, tilt coordination, pose and velocity states) over the *whole* drive at the
cueing period, with

* the platform's hard limits as the MPC's first move has them, at every node: DOF position,
  velocity and acceleration limits (velocities and Euler rates shrunk by ``vel_margin``,
  accelerations and angular accelerations by ``accel_margin``: what the platform can follow
  without overshooting its data sheet), total Euler-rate limits, linearised leg lengths within the stroke less
  ``leg_margin_soft_m`` (no cueing design choice such as the MPC's felt-rotation bound: a bound
  for every algorithm must only know the platform);
* the run score (``docs/metrics.md``) as the cost: per felt channel ``c`` the squared error of the
  linear felt signals weighted by ``w_c / (N_c RMS_c)``, with ``N_c = max(RMS(linear felt
  vehicle), threshold)`` and ``RMS_c`` the channel's error RMS of the previous solve: iteratively
  reweighted least squares, whose fixed point minimises the weighted *sum of RMS ratios*, i.e.
  the score itself, not a sum of squares;
* the nonlinear part of the platform's head motion (lever arm of the head above the joint plane,
  cos/sin of the tilt) by successive linearisation: each pass shifts the references by what the
  exact head motion of the previous pass's trajectory adds to the linear plant's felt signals;
* no wash-back or input-change weights beyond a 1e-6 regularisation: nothing is traded for a
  future that is not there.

Solved with PIQP's sparse interface (:class:`piqp.SparseSolver`). :class:`BoundPlayback` replays
the solution as a cueing algorithm, so the bound goes through exactly the evaluation path of every
algorithm (ideal platform, nonlinear perception, the same score); its score is the bound for
that drive. The exact leg lengths of the result are checked (:func:`solve_bound` raises if a
setpoint leaves a limit).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Sequence

import numpy as np
import piqp
import scipy.sparse as sp

from hil.cueing import mpc_model
from hil.cueing.base import PlatformSetpoint, VehicleMotion
from hil.cueing.mpc import setpoint_violation
from hil.cueing.mpc_params import MpcParams, platform_limits
from hil.errors import CueingError
from hil.perception import perceive

__all__ = ["BoundResult", "BoundPlayback", "solve_bound"]


@dataclass
class BoundResult:
    """The solution: setpoints (n - 1 of them, for samples 1..n-1), inputs (n - 1, 8), PIQP
    status per reweighting pass, the solve's wall time and the per-channel weights used."""

    setpoints: list[PlatformSetpoint]
    inputs: np.ndarray
    states: np.ndarray
    statuses: list[str]
    solve_time_s: float
    channel_weights: np.ndarray
    n_var: int
    info: dict = field(default_factory=dict)


def _reference(plant: mpc_model.Plant, f: np.ndarray, w: np.ndarray, dt: float) -> np.ndarray:
    """Linear felt vehicle signals (n, 6) at samples 0..n-1 (input sample k held over [k, k+1])."""
    a, b = mpc_model.discretise(plant.a_ref, plant.b_ref, dt)
    u = np.hstack([w, f + np.array([0.0, 0.0, plant.g_mps2])])
    x = np.zeros(mpc_model.NX_REF)
    y = np.zeros((len(f), mpc_model.NY))
    for k in range(len(f) - 1):
        x = a @ x + b @ u[k]
        y[k + 1] = plant.c_ref @ x
    return y


def solve_bound(f_mps2: np.ndarray, omega_radps: np.ndarray, dt_s: float, platform,
                params: MpcParams | None = None, *, weights: Sequence[float] | None = None,
                reweight_passes: int = 4, eps: float = 1e-7) -> BoundResult:
    """The offline optimum for a drive given as vehicle head motion samples (module docstring).

    Parameters
    ----------
    f_mps2, omega_radps : (n, 3) vehicle specific force (m/s^2) and angular velocity (rad/s) at
        the head, sampled at ``dt_s`` (the cueing period), sample 0 at rest or steady.
    platform : :class:`hil.platform.kinematics.PlatformConfig`
    params : the MPC parameters whose plant, margins and felt-rate bound apply (default ones).
    weights : (6,) channel weights of the score [f_x, f_y, f_z, w_x, w_y, w_z] (default equal).
    """
    p = params or MpcParams()
    vp = p.vestibular
    f = np.asarray(f_mps2, float)
    w = np.asarray(omega_radps, float)
    n = len(f)
    if f.shape != (n, 3) or w.shape != (n, 3) or n < 2:
        raise CueingError(f"solve_bound: expected (n, 3) specific force and angular velocity with n >= 2, "
                          f"found {f.shape} and {w.shape}")
    t0 = time.perf_counter()
    plant = mpc_model.build_plant(vp)
    lim = platform_limits(p, platform, None, "cueing.mpc")
    y_ref = _reference(plant, f, w, dt_s)[1:]                 # nodes 1..N
    N = n - 1
    nx, nu = mpc_model.NX, mpc_model.NU
    a_d, b_d = mpc_model.discretise(plant.a, plant.b, dt_s)
    # --- score normalisation from the linear felt vehicle signals (as the run score) -----------
    felt_f, felt_w = perceive(f, w, dt_s, vp, dead_zone=False)
    felt = np.hstack([felt_f, felt_w])
    thr = np.concatenate([vp.thresholds_mps2, vp.thresholds_radps])
    norm = np.maximum(np.sqrt(np.mean(felt ** 2, axis=0)), thr)
    wc = np.ones(6) if weights is None else np.asarray(weights, float)
    # output order of the plant: [w_x w_y w_z | f_x f_y f_z]; the score's: [f | w]
    out_of_score = np.r_[3, 4, 5, 0, 1, 2]
    norm_y, wc_y = norm[out_of_score], wc[out_of_score]
    mask = np.ones((N, 6))                  # every sample counts, as in the run score
    # --- equalities -------------------------------------------------------------------------------
    nxs = (N + 1) * nx
    n_var = nxs + N * nu
    eye_n = sp.eye(N, format="csc")
    shift = sp.eye(N, N + 1, k=1, format="csc") - 0.0
    lower = sp.eye(N, N + 1, k=0, format="csc")
    a_dyn = sp.hstack([sp.kron(shift, sp.eye(nx)) - sp.kron(lower, sp.csc_matrix(a_d)),
                       -sp.kron(eye_n, sp.csc_matrix(b_d))])
    a_init = sp.hstack([sp.eye(nx, n_var - 0, format="csc")])
    A = sp.vstack([a_init, a_dyn]).tocsc()
    b = np.zeros(nx + N * nx)
    # --- inequalities: legs, total rates, angular acceleration --------------------------------
    leg_e = np.zeros((6, nx))
    leg_e[:, mpc_model.POS] = lim.leg_j[:, :3]
    leg_e[:, mpc_model.ANG] = lim.leg_j[:, 3:]
    g_leg = sp.hstack([sp.kron(sp.eye(N, N + 1, k=1), sp.csc_matrix(leg_e)), sp.csc_matrix((6 * N, N * nu))])
    t = mpc_model.rate_matrix()
    g_rate = sp.hstack([sp.csc_matrix((3 * N, nxs)), sp.kron(eye_n, sp.csc_matrix(t))])
    diff = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")
    g_acc = sp.hstack([sp.csc_matrix((3 * N, nxs)), sp.kron(diff, sp.csc_matrix(t))])
    G = sp.vstack([g_leg, g_rate, g_acc]).tocsc()
    leg_lo = np.tile(lim.leg_lo, N)
    leg_hi = np.tile(lim.leg_hi, N)
    rate_hi = np.tile(lim.rate_max, N)      # the platform's limits only (no cueing design choice)
    acc_hi = np.tile(lim.rate_step * dt_s, N)
    h_l = np.concatenate([leg_lo, -rate_hi, -acc_hi])
    h_u = np.concatenate([leg_hi, rate_hi, acc_hi])
    # --- variable bounds ------------------------------------------------------------------------
    x_l = np.full(n_var, -np.inf)
    x_u = np.full(n_var, np.inf)
    xs_lo = np.where(np.isfinite(lim.node1_lo), lim.node1_lo, -np.inf)
    xs_hi = np.where(np.isfinite(lim.node1_hi), lim.node1_hi, np.inf)
    x_l[nx:nxs] = np.tile(xs_lo, N)
    x_u[nx:nxs] = np.tile(xs_hi, N)
    x_l[nxs:] = np.tile(lim.u_lo, N)
    x_u[nxs:] = np.tile(lim.u_hi, N)
    # --- cost: sum_k (C x_k - y_k)' Q (C x_k - y_k) + eps |u|^2, reweighted ------------------------
    c_out = sp.csc_matrix(plant.c)
    sel = sp.kron(sp.eye(N, N + 1, k=1), c_out)                    # (6N, nxs): C x_k, k = 1..N
    y_flat = y_ref.ravel()
    err_rms = np.ones(6) * norm_y
    statuses = []
    z = None
    pose_cols = np.r_[mpc_model.POS, mpc_model.ANG]
    from hil.platform.kinematics import inverse_kinematics

    def legs_ok(zz) -> bool:
        poses = zz[:nxs].reshape(N + 1, nx)[1:, pose_cols]
        legs = inverse_kinematics(platform, poses)
        return bool(np.all(legs >= platform.len_min_m - 1e-6) and np.all(legs <= platform.len_max_m + 1e-6))

    def correct_legs(zz) -> None:
        """Shift the linearised leg rows by the exact legs' residual at the solution's poses."""
        poses = zz[:nxs].reshape(N + 1, nx)[1:, pose_cols]
        resid = inverse_kinematics(platform, poses) - lim.l0 - poses @ lim.leg_j.T       # (N, 6)
        h_l[:6 * N] = (lim.leg_lo[None, :] - resid).ravel()
        h_u[:6 * N] = (lim.leg_hi[None, :] - resid).ravel()

    from hil.platform.kinematics import head_motion

    def exact_correction(zz) -> np.ndarray:
        """Felt-signal correction (N, 6) from the exact head motion of the solution: its specific
        force and angular velocity (:func:`hil.platform.kinematics.head_motion`: lever arm,
        cos/sin of the tilt) minus the linear plant's, through the linear vestibular model."""
        xx = zz[:nxs].reshape(N + 1, nx)
        uu = zz[nxs:].reshape(N, nu)
        w_t = uu @ t.T
        pose = xx[1:, pose_cols]
        rate = np.hstack([xx[1:, mpc_model.VEL], w_t])
        acc = np.hstack([uu[:, mpc_model.U_ACC], np.diff(np.vstack([np.zeros(3), w_t]), axis=0) / dt_s])
        f_ex, w_ex = head_motion(platform, pose, rate, acc, plant.g_mps2)
        ang = xx[1:, mpc_model.ANG]
        f_lin = np.column_stack([uu[:, 0] + plant.g_mps2 * ang[:, 1], uu[:, 1] - plant.g_mps2 * ang[:, 0],
                                 uu[:, 2] - plant.g_mps2])
        d_f = np.vstack([np.zeros(3), f_ex - f_lin]) - np.array([0.0, 0.0, plant.g_mps2])
        d_w = np.vstack([np.zeros(3), w_ex - w_t])
        # sample k + 1 of the platform is driven over [k, k+1] by the inputs of stage k
        return _reference(plant, np.vstack([d_f[1:], d_f[-1:]]), np.vstack([d_w[1:], d_w[-1:]]), dt_s)[1:]

    y_lin = y_flat.copy()
    passes = max(1, reweight_passes)
    i_pass = 0
    while True:
        i_pass += 1
        qc = wc_y / (norm_y * np.maximum(err_rms, 1e-3 * norm_y))          # IRLS weights
        qd = (mask * qc[None, :]).ravel() / N
        q = sp.diags(qd)
        p_x = 2.0 * (sel.T @ q @ sel)
        P = sp.block_diag([p_x, sp.eye(N * nu) * (2.0 * eps)]).tocsc()
        P = P + sp.diags(np.r_[np.full(nxs, 2.0 * eps), np.zeros(N * nu)])
        c = np.concatenate([-2.0 * (sel.T @ (qd * y_flat)), np.zeros(N * nu)])
        solver = piqp.SparseSolver()
        solver.settings.eps_abs = 1e-7
        solver.settings.eps_rel = 1e-8
        solver.settings.max_iter = 400
        solver.settings.verbose = False
        solver.setup(P, c, A, b, G, h_l, h_u, x_l, x_u)
        status = solver.solve()
        statuses.append(_status_name(status))
        if status != piqp.PIQP_SOLVED and z is not None and legs_ok(z):
            break                         # a correction pass failed: keep the last solved pass
        if status != piqp.PIQP_SOLVED:
            raise CueingError(f"bound QP not solved: PIQP status {_status_name(status)} "
                              f"({n_var} variables, {N} stages)")
        z = np.array(solver.result.x)
        err = (sel @ z[:nxs] - y_flat).reshape(N, 6) * mask
        err_rms = np.sqrt(np.mean(err ** 2, axis=0))
        ok = legs_ok(z)
        if i_pass >= passes and (ok or i_pass >= passes + 4):
            break
        correct_legs(z)
        y_flat = y_lin - exact_correction(z).ravel()
    xs = z[:nxs].reshape(N + 1, nx)
    us = z[nxs:].reshape(N, nu)
    setpoints = []
    w_prev = np.zeros(3)
    for k in range(N):
        wk = t @ us[k]
        rate = np.concatenate([xs[k + 1, mpc_model.VEL], wk])
        accel = np.concatenate([us[k, mpc_model.U_ACC], (wk - w_prev) / dt_s])
        w_prev = wk
        sp_k = PlatformSetpoint(np.clip(xs[k + 1, pose_cols], platform.pos_min, platform.pos_max), rate, accel)
        sp_k.status = "ok"
        setpoints.append(sp_k)
        bad = setpoint_violation(platform, sp_k, us[k, mpc_model.U_TILT], math.inf, tol=1e-6)
        if bad is not None:
            raise CueingError(f"bound: setpoint {k + 1} violates the {bad} limit (linearised legs too far "
                              f"from the exact ones? raise leg_margin_soft_m)")
    return BoundResult(setpoints, us, xs, statuses, time.perf_counter() - t0, qc, n_var,
                       {"err_rms_linear": err_rms.tolist(), "norm": norm.tolist()})


def _status_name(status) -> str:
    for name in dir(piqp):
        if name.startswith("PIQP_") and getattr(piqp, name) == status:
            return name
    return str(status)


class BoundPlayback:
    """A :class:`hil.cueing.base.CueingAlgorithm` that replays a :class:`BoundResult` (step ``k``
    returns its setpoint ``k``, then holds the last), so the bound is scored like any algorithm."""

    name = "bound"

    def __init__(self, result: BoundResult, dt_s: float):
        self.result = result
        self.dt_s = float(dt_s)
        self._k = 0

    def reset(self) -> None:
        self._k = 0

    def step(self, motion: VehicleMotion, preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        sps = self.result.setpoints
        sp_k = sps[min(self._k, len(sps) - 1)]
        self._k += 1
        out = PlatformSetpoint(sp_k.pose.copy(), sp_k.rate.copy(), sp_k.accel.copy())
        out.status = "ok"
        out.solve_time_s = 0.0
        return out
