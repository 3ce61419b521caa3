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

The QP over a number of stages from a given state is :class:`BoundQp`, one implementation for
the whole drive here and for a window of it in :class:`hil.cueing.receding_bound.RecedingBound`
(the rungs between the bound and the MPC, ``tools/gap.py``). Solved with PIQP's sparse interface
(:class:`piqp.SparseSolver`). :class:`BoundPlayback` replays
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

__all__ = ["BoundResult", "BoundPlayback", "BoundQp", "solve_bound", "score_normalisation", "channel_costs",
           "head_error", "leg_residual", "propagate_reference", "plan_setpoints", "status_name"]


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


#: Columns of the plant state holding the platform pose (x y z roll pitch yaw).
POSE_COLS = np.r_[mpc_model.POS, mpc_model.ANG]


def score_normalisation(f_mps2: np.ndarray, omega_radps: np.ndarray, dt_s: float, vp) -> np.ndarray:
    """``N_c = max(RMS(linear felt vehicle), threshold)`` per score channel [f (3) | w (3)] of a
    whole drive (``docs/metrics.md``), the normalisation of the run score and of the bound's cost."""
    felt_f, felt_w = perceive(f_mps2, omega_radps, dt_s, vp, dead_zone=False)
    felt = np.hstack([felt_f, felt_w])
    thr = np.concatenate([vp.thresholds_mps2, vp.thresholds_radps])
    return np.maximum(np.sqrt(np.mean(felt ** 2, axis=0)), thr)


#: The plant's output order [w_x w_y w_z | f_x f_y f_z] from the score's [f | w].
OUT_OF_SCORE = np.r_[3, 4, 5, 0, 1, 2]


class BoundQp:
    """The bound's QP over ``n_stages`` cueing periods from a given plant state: one
    implementation for the whole drive (:func:`solve_bound`) and for a window of it
    (:class:`hil.cueing.receding_bound.RecedingBound`).

    Variables ``z = [x_0 .. x_N (26 each) | u_0 .. u_{N-1} (8 each)]``; equalities ``x_0`` = the
    given state and the plant's zero-order-hold dynamics at ``dt_s``; at every node the DOF
    position and velocity limits (variable bounds), the linearised leg lengths within the soft
    stroke (corrected by the exact legs' residual at a linearisation trajectory), the total Euler
    rates and their change per stage within the angular-acceleration limit (the first stage's
    change from the given previous rates). Cost ``sum_k (C x_k - y_k)' Q_k (C x_k - y_k) + eps
    |z|^2`` with ``Q`` diagonal per node and output (:meth:`solve`'s ``qd``).

    ``terminal_rest``: the plan must end at rest (translational velocities and total Euler rates
    of the last stage zero). A window that ends before the drive needs it: the next window adds
    one stage, and a plan that ends at rest can always be continued (hold still), so the receding
    QPs stay feasible under hard limits; a window that reaches the drive's end (the whole-drive
    bound) has nothing after it and no such constraint.
    """

    def __init__(self, plant: mpc_model.Plant, lim, n_stages: int, dt_s: float, *, terminal_rest: bool = False,
                 eps: float = 1e-7):
        N = int(n_stages)
        if N < 1:
            raise CueingError(f"BoundQp: expected at least one stage, found {N}")
        nx, nu = mpc_model.NX, mpc_model.NU
        self.n_stages, self.dt_s, self.eps, self.lim = N, float(dt_s), float(eps), lim
        self.terminal_rest = bool(terminal_rest)
        self.a_d, self.b_d = mpc_model.discretise(plant.a, plant.b, dt_s)
        self.nxs = nxs = (N + 1) * nx
        self.n_var = n_var = nxs + N * nu
        # --- equalities ---------------------------------------------------------------------------
        eye_n = sp.eye(N, format="csc")
        shift = sp.eye(N, N + 1, k=1, format="csc") - 0.0
        lower = sp.eye(N, N + 1, k=0, format="csc")
        a_dyn = sp.hstack([sp.kron(shift, sp.eye(nx)) - sp.kron(lower, sp.csc_matrix(self.a_d)),
                           -sp.kron(eye_n, sp.csc_matrix(self.b_d))])
        a_init = sp.hstack([sp.eye(nx, n_var - 0, format="csc")])
        rows = [a_init, a_dyn]
        t = self.rate_t = mpc_model.rate_matrix()
        if self.terminal_rest:
            vel = sp.csc_matrix((np.ones(3), (np.arange(3), N * nx + np.arange(mpc_model.VEL.start, mpc_model.VEL.stop))),
                                shape=(3, n_var))
            rate = sp.hstack([sp.csc_matrix((3, nxs + (N - 1) * nu)), sp.csc_matrix(t)])
            rows += [vel, rate]
        self.A = sp.vstack(rows).tocsc()
        self.b = np.zeros(self.A.shape[0])
        # --- inequalities: legs, total rates, angular acceleration ----------------------------
        leg_e = np.zeros((6, nx))
        leg_e[:, mpc_model.POS] = lim.leg_j[:, :3]
        leg_e[:, mpc_model.ANG] = lim.leg_j[:, 3:]
        g_leg = sp.hstack([sp.kron(sp.eye(N, N + 1, k=1), sp.csc_matrix(leg_e)), sp.csc_matrix((6 * N, N * nu))])
        g_rate = sp.hstack([sp.csc_matrix((3 * N, nxs)), sp.kron(eye_n, sp.csc_matrix(t))])
        diff = sp.eye(N, format="csc") - sp.eye(N, k=-1, format="csc")
        g_acc = sp.hstack([sp.csc_matrix((3 * N, nxs)), sp.kron(diff, sp.csc_matrix(t))])
        self.G = sp.vstack([g_leg, g_rate, g_acc]).tocsc()
        rate_hi = np.tile(lim.rate_max, N)      # the platform's limits only (no cueing design choice)
        acc_hi = np.tile(lim.rate_step * dt_s, N)
        self._h_l = np.concatenate([np.tile(lim.leg_lo, N), -rate_hi, -acc_hi])
        self._h_u = np.concatenate([np.tile(lim.leg_hi, N), rate_hi, acc_hi])
        # --- variable bounds --------------------------------------------------------------------
        self.x_l = np.full(n_var, -np.inf)
        self.x_u = np.full(n_var, np.inf)
        xs_lo = np.where(np.isfinite(lim.node1_lo), lim.node1_lo, -np.inf)
        xs_hi = np.where(np.isfinite(lim.node1_hi), lim.node1_hi, np.inf)
        self.x_l[nx:nxs] = np.tile(xs_lo, N)
        self.x_u[nx:nxs] = np.tile(xs_hi, N)
        self.x_l[nxs:] = np.tile(lim.u_lo, N)
        self.x_u[nxs:] = np.tile(lim.u_hi, N)
        # --- C x_k at nodes 1..N --------------------------------------------------------------
        self.sel = sp.kron(sp.eye(N, N + 1, k=1), sp.csc_matrix(plant.c))       # (6N, nxs)
        self._solver = None
        self._qd = None

    def h_bounds(self, leg_resid: np.ndarray | None = None, w_prev: np.ndarray | None = None
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Inequality bounds: the leg rows shifted by the exact legs' residual ``leg_resid`` (N, 6)
        (``l(p) - l0 - J0 p`` at a linearisation trajectory; None: zero), the first stage's
        angular-acceleration rows by the previous total Euler rates ``w_prev`` (3,) (None: rest)."""
        N, lim = self.n_stages, self.lim
        h_l, h_u = self._h_l.copy(), self._h_u.copy()
        if leg_resid is not None:
            h_l[:6 * N] = (lim.leg_lo[None, :] - leg_resid).ravel()
            h_u[:6 * N] = (lim.leg_hi[None, :] - leg_resid).ravel()
        if w_prev is not None:
            i0 = 9 * N
            h_l[i0:i0 + 3] += w_prev
            h_u[i0:i0 + 3] += w_prev
        return h_l, h_u

    def solve(self, qd: np.ndarray, y_flat: np.ndarray, *, x0: np.ndarray | None = None,
              w_prev: np.ndarray | None = None, leg_resid: np.ndarray | None = None):
        """Solve for the node weights ``qd`` (6N,) and references ``y_flat`` (6N,) (plant output
        order, nodes 1..N) from the state ``x0`` (None: rest) and the previous total Euler rates
        ``w_prev``; returns ``(PIQP status, z or None)``. The same ``qd`` as the last call
        reuses the solver (only the vectors change)."""
        nxs, N, nu, eps = self.nxs, self.n_stages, mpc_model.NU, self.eps
        c = np.concatenate([-2.0 * (self.sel.T @ (qd * y_flat)), np.zeros(N * nu)])
        b = self.b.copy()
        if x0 is not None:
            b[:mpc_model.NX] = x0
        h_l, h_u = self.h_bounds(leg_resid, w_prev)
        if self._solver is not None and self._qd is not None and np.array_equal(qd, self._qd):
            solver = self._solver
            solver.update(c=c, b=b, h_l=h_l, h_u=h_u)
        else:
            q = sp.diags(qd)
            p_x = 2.0 * (self.sel.T @ q @ self.sel)
            P = sp.block_diag([p_x, sp.eye(N * nu) * (2.0 * eps)]).tocsc()
            P = P + sp.diags(np.r_[np.full(nxs, 2.0 * eps), np.zeros(N * nu)])
            solver = piqp.SparseSolver()
            solver.settings.eps_abs = 1e-7
            solver.settings.eps_rel = 1e-8
            solver.settings.max_iter = 400
            solver.settings.verbose = False
            solver.setup(P, c, self.A, b, self.G, h_l, h_u, self.x_l, self.x_u)
            self._solver, self._qd = solver, np.array(qd, copy=True)
        status = solver.solve()
        if status != piqp.PIQP_SOLVED:
            return status, None
        return status, np.array(solver.result.x)

    def split(self, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(states (N + 1, 26), inputs (N, 8))`` of a solution."""
        return z[:self.nxs].reshape(self.n_stages + 1, mpc_model.NX), z[self.nxs:].reshape(self.n_stages, mpc_model.NU)


def leg_residual(platform, lim, poses: np.ndarray) -> np.ndarray:
    """``l(p) - l0 - J0 p`` (n, 6): the exact legs' difference from the linearised ones at ``poses``."""
    from hil.platform.kinematics import inverse_kinematics

    return inverse_kinematics(platform, poses) - lim.l0 - poses @ lim.leg_j.T


def head_error(platform, plant: mpc_model.Plant, states: np.ndarray, inputs: np.ndarray, w_prev: np.ndarray,
               dt_s: float) -> np.ndarray:
    """What the exact head motion adds to the linear plant's, per stage (n, 6) as inputs of the
    reference model ``[w | f]``: :func:`hil.platform.kinematics.head_motion` (lever arm, cos/sin of
    the tilt) at the poses ``states`` (n, 26) of nodes 1..n, with the stage inputs ``inputs``
    (n, 8) and ``w_prev`` (3,), the total Euler rates before the first stage, minus the linear
    plant's specific force and angular velocity."""
    from hil.platform.kinematics import head_motion

    t = mpc_model.rate_matrix()
    w_t = inputs @ t.T
    pose = states[:, POSE_COLS]
    rate = np.hstack([states[:, mpc_model.VEL], w_t])
    acc = np.hstack([inputs[:, mpc_model.U_ACC], np.diff(np.vstack([w_prev, w_t]), axis=0) / dt_s])
    f_ex, w_ex = head_motion(platform, pose, rate, acc, plant.g_mps2)
    ang = states[:, mpc_model.ANG]
    f_lin = np.column_stack([inputs[:, 0] + plant.g_mps2 * ang[:, 1], inputs[:, 1] - plant.g_mps2 * ang[:, 0],
                             inputs[:, 2] - plant.g_mps2])
    return np.hstack([w_ex - w_t, f_ex - f_lin])


def propagate_reference(plant: mpc_model.Plant, dt_s: float, x0: np.ndarray, inputs: np.ndarray) -> np.ndarray:
    """Outputs (n, 6) of the linear vestibular reference model at nodes 1..n from the state ``x0``
    (15,), ``inputs`` (n, 6) ``[w | f]`` held over each period (no gravity offset: deviations)."""
    a, b = mpc_model.discretise(plant.a_ref, plant.b_ref, dt_s)
    x = np.asarray(x0, float)
    y = np.empty((len(inputs), mpc_model.NY))
    for k in range(len(inputs)):
        x = a @ x + b @ inputs[k]
        y[k] = plant.c_ref @ x
    return y


def plan_setpoints(platform, states: np.ndarray, inputs: np.ndarray, w_prev: np.ndarray,
                   dt_s: float) -> list[PlatformSetpoint]:
    """The setpoints of a plan: node ``k + 1``'s pose (clipped to the DOF limits against solver
    tolerance) and velocity, stage ``k``'s total Euler rates, accelerations and the angular
    accelerations (the rates' change over a period, from ``w_prev`` (3,) before the first stage).
    Raises :class:`CueingError` if one leaves a limit (:func:`hil.cueing.mpc.setpoint_violation`)."""
    t = mpc_model.rate_matrix()
    out = []
    w_last = np.asarray(w_prev, float)
    for k in range(len(inputs)):
        wk = t @ inputs[k]
        rate = np.concatenate([states[k, mpc_model.VEL], wk])
        accel = np.concatenate([inputs[k, mpc_model.U_ACC], (wk - w_last) / dt_s])
        w_last = wk
        sp_k = PlatformSetpoint(np.clip(states[k, POSE_COLS], platform.pos_min, platform.pos_max), rate, accel)
        sp_k.status = "ok"
        bad = setpoint_violation(platform, sp_k, inputs[k, mpc_model.U_TILT], math.inf, tol=1e-6)
        if bad is not None:
            raise CueingError(f"bound: setpoint {k + 1} violates the {bad} limit (linearised legs too far "
                              f"from the exact ones? raise leg_margin_soft_m)")
        out.append(sp_k)
    return out


def legs_inside(platform, poses: np.ndarray, tol: float = 1e-6) -> bool:
    """True when the exact leg lengths at ``poses`` (n, 6) are inside the stroke."""
    from hil.platform.kinematics import inverse_kinematics

    legs = inverse_kinematics(platform, poses)
    return bool(np.all(legs >= platform.len_min_m - tol) and np.all(legs <= platform.len_max_m + tol))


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
    qp = BoundQp(plant, lim, N, dt_s, eps=eps)
    # --- score normalisation from the linear felt vehicle signals (as the run score) -----------
    norm = score_normalisation(f, w, dt_s, vp)
    wc = np.ones(6) if weights is None else np.asarray(weights, float)
    norm_y, wc_y = norm[OUT_OF_SCORE], wc[OUT_OF_SCORE]
    # --- cost: sum_k (C x_k - y_k)' Q (C x_k - y_k) + eps |u|^2, reweighted ------------------------
    y_flat = y_ref.ravel()
    y_lin = y_flat.copy()
    err_rms = np.ones(6) * norm_y
    statuses = []
    z = None
    resid = None
    passes = max(1, reweight_passes)
    i_pass = 0
    while True:
        i_pass += 1
        qc = channel_costs(wc_y, norm_y, err_rms)
        qd = np.tile(qc, N) / N             # every sample counts, as in the run score
        status, z_new = qp.solve(qd, y_flat, leg_resid=resid)
        statuses.append(status_name(status))
        if z_new is None and z is not None and legs_inside(platform, qp.split(z)[0][1:, POSE_COLS]):
            break                         # a correction pass failed: keep the last solved pass
        if z_new is None:
            raise CueingError(f"bound QP not solved: PIQP status {status_name(status)} "
                              f"({qp.n_var} variables, {N} stages)")
        z = z_new
        xs, us = qp.split(z)
        err = (qp.sel @ z[:qp.nxs] - y_flat).reshape(N, 6)
        err_rms = np.sqrt(np.mean(err ** 2, axis=0))
        ok = legs_inside(platform, xs[1:, POSE_COLS])
        if i_pass >= passes and (ok or i_pass >= passes + 4):
            break
        resid = leg_residual(platform, lim, xs[1:, POSE_COLS])
        y_flat = y_lin - propagate_reference(plant, dt_s, np.zeros(mpc_model.NX_REF),
                                             head_error(platform, plant, xs[1:], us, np.zeros(3), dt_s)).ravel()
    xs, us = qp.split(z)
    setpoints = plan_setpoints(platform, xs[1:], us, np.zeros(3), dt_s)
    return BoundResult(setpoints, us, xs, statuses, time.perf_counter() - t0, qc, qp.n_var,
                       {"err_rms_linear": err_rms.tolist(), "norm": norm.tolist()})


def channel_costs(wc_y: np.ndarray, norm_y: np.ndarray, err_rms_y: np.ndarray) -> np.ndarray:
    """IRLS weights per output (plant order): ``w_c / (N_c RMS_c)`` (``RMS_c`` floored at 1e-3
    ``N_c``), whose fixed point minimises the weighted sum of RMS ratios, the run score."""
    return wc_y / (norm_y * np.maximum(err_rms_y, 1e-3 * norm_y))


def status_name(status) -> str:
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
