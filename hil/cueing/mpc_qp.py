"""The sparse multiple-shooting QP of the MPC cueing algorithm (build once, update vectors).

Decision vector ``z = [x_0 .. x_N | u_0 .. u_{N-1} | s_1 .. s_N]`` (states at the N+1 grid nodes,
inputs held over each of the N stages, one slack per soft-limited quantity and node), so the KKT
system stays banded and the cost of a solve grows linearly with N. In PIQP form::

    min 1/2 z'Pz + c'z   s.t.  A z = b,  h_l <= G z <= h_u,  x_l <= z <= x_u

Cost (stage length h_k, first stage h_0, node k ends stage k-1, weights scaled by duration)::

    sum_k (h_{k-1}/h_0) [ |C x_k - y_ref,k|^2_Q + |E_w x_k|^2_W ]          tracking + wash-back
  + sum_k (h_k/h_0) |u_k|^2_S + (h_0/h_k) |u_k - u_{k-1}|^2_R            (u_{-1} = applied input)
  + sum_k w1 1's_k + w2 |s_k|^2                                          soft-limit slacks

Equalities: ``x_0 = x_init``, ``x_{k+1} = A_k x_k + B_k u_k``. Inequalities: soft limits
``lo - s <= E_s x_k <= hi + s`` on position, velocity, Euler angles and linearised leg lengths at
every node; hard leg limits at node 1; angular-acceleration limits on the change of the total
Euler rates between stages. Bounds: hard input limits, hard position/velocity/angle limits at node 1,
slacks >= 0. Only ``c`` (references, previous input), ``b`` (initial state) and ``h_l``/``h_u``
(previous rates) change from step to step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from hil.cueing import mpc_model as M


@dataclass(frozen=True)
class QpLimits:
    """Limits entering the QP, SI, platform order x y z roll pitch yaw where (6,)."""

    u_lo: np.ndarray            # (8,) hard input bounds
    u_hi: np.ndarray
    node1_lo: np.ndarray        # (26,) hard state bounds at node 1 (-inf where free)
    node1_hi: np.ndarray
    soft_e: np.ndarray          # (ns, 26) soft-limited quantities E_s x
    soft_lo: np.ndarray         # (ns,)
    soft_hi: np.ndarray
    leg_e: np.ndarray           # (6, 26) linearised leg lengths minus neutral, per state
    leg_lo: np.ndarray          # (6,) hard bounds at node 1 on leg_e @ x
    leg_hi: np.ndarray
    rate_step_max: np.ndarray   # (3,) angular acceleration limit, rad/s^2


@dataclass(frozen=True)
class QpWeights:
    q: np.ndarray               # (6,) tracking weights on y - y_ref
    w_e: np.ndarray             # (nw, 26) wash-back quantities
    w: np.ndarray               # (nw,) wash-back weights
    s: np.ndarray               # (8,) input weights
    r: np.ndarray               # (8,) input-change weights
    slack_l1: float
    slack_l2: float


@dataclass(frozen=True)
class Qp:
    """The matrices (csc) and constant vectors of the QP, and where things live in ``z``."""

    P: sp.csc_matrix
    A: sp.csc_matrix
    G: sp.csc_matrix
    x_l: np.ndarray
    x_u: np.ndarray
    c_const: np.ndarray
    h_l_const: np.ndarray
    h_u_const: np.ndarray
    n_stages: int
    n_soft: int
    h_s: np.ndarray              # (N,) stage lengths
    # pieces to assemble the per-step vectors
    cq_blocks: np.ndarray        # (N, 26, 6): c_x,k = cq_blocks[k-1] @ y_ref,k
    r0: np.ndarray               # (8,) 2R for the u_{-1} term
    rate_rows0: slice            # rows of G holding the first angular-rate-change constraint
    rate_step0: np.ndarray       # (3,) allowed change in the first stage, rad/s
    q: np.ndarray                # (6,) tracking weights (for the constant of the cost)
    r: np.ndarray                # (8,) input-change weights

    def ix(self, k: int) -> int:
        return k * M.NX

    def iu(self, k: int) -> int:
        return (self.n_stages + 1) * M.NX + k * M.NU

    def is_(self, k: int) -> int:
        return (self.n_stages + 1) * M.NX + self.n_stages * M.NU + (k - 1) * self.n_soft

    @property
    def n_var(self) -> int:
        return (self.n_stages + 1) * M.NX + self.n_stages * (M.NU + self.n_soft)


def build_qp(stages: list[tuple[np.ndarray, np.ndarray]], h_s: np.ndarray, c_out: np.ndarray,
             weights: QpWeights, limits: QpLimits) -> Qp:
    """Assemble the QP for the discretised stages ``[(A_k, B_k)]`` with lengths ``h_s`` (N,)."""
    n = len(stages)
    nx, nu = M.NX, M.NU
    ns = limits.soft_e.shape[0]
    h_s = np.asarray(h_s, float)
    nvar = (n + 1) * nx + n * (nu + ns)
    ix = lambda k: k * nx                                      # noqa: E731
    iu = lambda k: (n + 1) * nx + k * nu                       # noqa: E731
    is_ = lambda k: (n + 1) * nx + n * nu + (k - 1) * ns       # noqa: E731

    # --- cost ---
    P = sp.lil_matrix((nvar, nvar))
    c = np.zeros(nvar)
    q = np.diag(weights.q)
    hxx = c_out.T @ q @ c_out + weights.w_e.T @ np.diag(weights.w) @ weights.w_e
    cq = np.zeros((n, nx, M.NY))
    for k in range(1, n + 1):
        wk = h_s[k - 1] / h_s[0]
        P[ix(k):ix(k) + nx, ix(k):ix(k) + nx] = 2.0 * wk * hxx
        cq[k - 1] = -2.0 * wk * c_out.T @ q
    r = np.asarray(weights.r, float)
    for k in range(n):
        blk = 2.0 * (h_s[k] / h_s[0]) * np.diag(weights.s)
        rk = 2.0 * (h_s[0] / h_s[k]) * r
        blk = blk + np.diag(rk)
        P[iu(k):iu(k) + nu, iu(k):iu(k) + nu] = P[iu(k):iu(k) + nu, iu(k):iu(k) + nu] + blk
        if k >= 1:
            P[iu(k - 1):iu(k - 1) + nu, iu(k - 1):iu(k - 1) + nu] = (
                P[iu(k - 1):iu(k - 1) + nu, iu(k - 1):iu(k - 1) + nu] + np.diag(rk))
            P[iu(k):iu(k) + nu, iu(k - 1):iu(k - 1) + nu] = -np.diag(rk)
            P[iu(k - 1):iu(k - 1) + nu, iu(k):iu(k) + nu] = -np.diag(rk)
    for k in range(1, n + 1):
        P[is_(k):is_(k) + ns, is_(k):is_(k) + ns] = 2.0 * weights.slack_l2 * np.eye(ns)
        c[is_(k):is_(k) + ns] = weights.slack_l1

    # --- equalities: x_0 = x_init, x_{k+1} - A_k x_k - B_k u_k = 0 ---
    Aeq = sp.lil_matrix(((n + 1) * nx, nvar))
    Aeq[0:nx, ix(0):ix(0) + nx] = np.eye(nx)
    for k, (ak, bk) in enumerate(stages):
        rows = slice((k + 1) * nx, (k + 2) * nx)
        Aeq[rows, ix(k + 1):ix(k + 1) + nx] = np.eye(nx)
        Aeq[rows, ix(k):ix(k) + nx] = -ak
        Aeq[rows, iu(k):iu(k) + nu] = -bk

    # --- inequalities ---
    t = M.rate_matrix()
    n_g = n * 2 * ns + 6 + n * 3
    G = sp.lil_matrix((n_g, nvar))
    h_l = np.full(n_g, -np.inf)
    h_u = np.full(n_g, np.inf)
    row = 0
    for k in range(1, n + 1):
        G[row:row + ns, ix(k):ix(k) + nx] = limits.soft_e
        G[row:row + ns, is_(k):is_(k) + ns] = -np.eye(ns)
        h_u[row:row + ns] = limits.soft_hi
        row += ns
        G[row:row + ns, ix(k):ix(k) + nx] = limits.soft_e
        G[row:row + ns, is_(k):is_(k) + ns] = np.eye(ns)
        h_l[row:row + ns] = limits.soft_lo
        row += ns
    G[row:row + 6, ix(1):ix(1) + nx] = limits.leg_e
    h_l[row:row + 6] = limits.leg_lo
    h_u[row:row + 6] = limits.leg_hi
    row += 6
    rate_rows0 = slice(row, row + 3)
    step = np.asarray(limits.rate_step_max, float)
    for k in range(n):
        G[row:row + 3, iu(k):iu(k) + nu] = t
        if k >= 1:
            G[row:row + 3, iu(k - 1):iu(k - 1) + nu] = -t
            h_l[row:row + 3] = -step * h_s[k]
            h_u[row:row + 3] = step * h_s[k]
        row += 3
    assert row == n_g

    # --- variable bounds ---
    x_l = np.full(nvar, -np.inf)
    x_u = np.full(nvar, np.inf)
    x_l[ix(1):ix(1) + nx] = limits.node1_lo
    x_u[ix(1):ix(1) + nx] = limits.node1_hi
    for k in range(n):
        x_l[iu(k):iu(k) + nu] = limits.u_lo
        x_u[iu(k):iu(k) + nu] = limits.u_hi
    x_l[is_(1):] = 0.0

    return Qp(P=sp.csc_matrix(P), A=sp.csc_matrix(Aeq), G=sp.csc_matrix(G), x_l=x_l, x_u=x_u,
              c_const=c, h_l_const=h_l, h_u_const=h_u, n_stages=n, n_soft=ns, h_s=h_s,
              cq_blocks=cq, r0=2.0 * r, rate_rows0=rate_rows0, rate_step0=step * h_s[0],
              q=np.asarray(weights.q, float), r=r)


def qp_vectors(qp: Qp, x_init: np.ndarray, y_ref: np.ndarray, u_prev: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Per-step vectors ``(c, b, h_l, h_u)``.

    Parameters
    ----------
    x_init : (26,) current plant state.
    y_ref : (N, 6) reference outputs at nodes 1..N (felt rad/s and m/s^2).
    u_prev : (8,) input applied in the previous period.
    """
    n, nx = qp.n_stages, M.NX
    c = qp.c_const.copy()
    cx = np.einsum("kij,kj->ki", qp.cq_blocks, y_ref)
    c[nx:(n + 1) * nx] += cx.ravel()
    iu0 = qp.iu(0)
    c[iu0:iu0 + M.NU] -= qp.r0 * u_prev
    b = np.zeros((n + 1) * nx)
    b[:nx] = x_init
    w_prev = M.total_rates(u_prev)
    h_l = qp.h_l_const.copy()
    h_u = qp.h_u_const.copy()
    h_l[qp.rate_rows0] = w_prev - qp.rate_step0
    h_u[qp.rate_rows0] = w_prev + qp.rate_step0
    return c, b, h_l, h_u


def objective(qp: Qp, z: np.ndarray, c: np.ndarray) -> float:
    """``1/2 z'Pz + c'z`` (without the constant terms of the cost)."""
    return float(0.5 * z @ (qp.P @ z) + c @ z)


def objective_constant(qp: Qp, y_ref: np.ndarray, u_prev: np.ndarray) -> float:
    """The constant of the cost left out of ``c``: sum_k w_k |y_ref,k|^2_Q + |u_prev|^2_R."""
    w = qp.h_s / qp.h_s[0]
    return float(np.sum(w * np.einsum("kj,j,kj->k", y_ref, qp.q, y_ref)) + u_prev @ (qp.r * u_prev))
