"""Active-set hot start of a group QP: re-use the last step's active set, verify optimality.

Between two MPC periods (10 ms) the set of constraints that hold with equality at the optimum
(the *active set*) rarely changes. Given a guess of that set, the optimum is the solution of one
linear system (the KKT system with the active constraints as equalities), and the guess is right
exactly when that solution satisfies the remaining KKT conditions: every other constraint holds
and every multiplier has the right sign. For a convex QP these conditions are *sufficient*: a
point that passes them is the optimum, however the guess was made. So each period:

1. guess = the active set of the last solve (this module's, or PIQP's duals via :meth:`learn`);
2. solve the equality-constrained QP of the guess in range-space form: with the Hessian's inverse
   ``P^-1`` (computed once) and the Schur complement ``S_A = C_A P^-1 C_A'`` of the active rows
   (inverted in one compiled call, :mod:`hil.cueing.mpc_factor`, and cached per active set),
   ``lam = -S_A^-1 (h_A + C_A P^-1 g)`` and ``w = -P^-1 (g + C_A' lam)``, stationary by
   construction. The slacks' bounds (``s >= 0``), active at nearly every optimum, are a base set
   eliminated once at set-up: an active set that contains them factorises only its other rows (a
   handful, not ~60). One that frees a few slacks
   (a soft limit at work) fixes the others at 0 and solves the QP of the free variables (inputs
   and free slacks, :class:`_Fixed`): a Schur complement of its other rows on a Hessian of ~30
   variables, not one of ~70 rows;
3. check that the active rows hold with equality, every other row and bound holds, and every
   multiplier has the right sign; when a check fails, take one primal-dual active-set step
   (every violated row joins the set, every wrong-signed multiplier leaves it) and go to 2, at
   most ``max_changes`` times;
4. no verified optimum: the caller solves the QP with PIQP and hands its duals to :meth:`learn`.

A guess whose rows are linearly dependent (a degenerate vertex: the yaw-rate input at its bound,
whose total-rate row is the same row; a rate step between two rates at their bounds) has no
unique multipliers and no invertible ``S_A``. Its independent rows
(:func:`hil.cueing.mpc_factor.independent_rows`) are factorised instead and the rows left out are
checked as inactive ones: at a consistent degenerate vertex they hold with equality and the
multipliers of the others satisfy the KKT conditions, so the check passes; otherwise it fails as
for any wrong guess. When the solution crosses the bound of a row left out (two dependent rows
with different bounds: the kept one the looser), the active-set step cannot add it, it is in the
set already: the next try is the same set on a basis that keeps the crossed rows first
(:func:`hil.cueing.mpc_factor.preferred_first`, :func:`~hil.cueing.mpc_factor.prefer`), so the
tighter row holds and the looser one is checked as inactive; a verified optimum keeps that basis
for the next period's guess. Such sets had been ~3/4 of the hand-overs to PIQP on the mixed drive.

It works in the condensed variables ``w = [u_0 .. u_{N-1} | s_1 .. s_N]`` (inputs and slacks; the
states follow from ``x = T x_0 + Gamma u``). Constraints on ``w``: the rows of ``G``, the finite
node-1 state bounds and the bounds of ``w`` itself, all as rows ``lo <= C w <= hi``.

The vectors of a step (gradient and row bounds) are affine in the step's data ``(x_0, y_ref,
u_prev, leg budgets, felt-rate bounds)``; the map is obtained at set-up by probing :func:`hil.cueing.mpc_qp.qp_vectors`
(so it cannot drift from the QP PIQP solves) and checked in ``tests/test_mpc_active.py``.

The result is the QP's optimum to round-off, where PIQP's is within its tolerances (the two agree
to those tolerances; a tight PIQP solve agrees with this to ~1e-9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from hil.cueing import mpc_qp
from hil.cueing.mpc_factor import (ENTRY_FIXED, ENTRY_REDUCED, active_solve, active_split, active_step, factor_rows,
                                   fixed_maps, fixed_solve, independent_rows, prefer, preferred_first, signed_rows)


#: :func:`active_solve`'s base-set arguments for an entry without a base set.
_NO_BASE = np.zeros(0)
_NO_Q = np.zeros((0, 0))
_NO_ROWS = np.zeros(0, np.int64)


def _index(idx: np.ndarray) -> np.ndarray | slice:
    """A slice for a contiguous ascending index array (cheaper to apply), else the array."""
    idx = np.asarray(idx, dtype=int)
    if idx.size and np.array_equal(idx, np.arange(idx[0], idx[0] + idx.size)):
        return slice(int(idx[0]), int(idx[0]) + idx.size)
    return idx


@dataclass
class HotStats:
    """How the hot start fared: ``hits`` verified optima (after ``changes`` active-set steps in
    all), ``misses`` handed to PIQP, ``factorisations`` Schur complements factorised (cache misses),
    ``degenerate`` of them with dependent rows left out."""

    hits: int = 0
    misses: int = 0
    changes: int = 0
    factorisations: int = 0
    degenerate: int = 0

    @property
    def hit_rate(self) -> float:
        n = self.hits + self.misses
        return self.hits / n if n else 0.0


@dataclass(slots=True)
class _Entry:
    """One active set ``A`` (rows of ``C``) in range-space form: with ``S_A = C_A P^-1 C_A'``,
    ``lam = -S_A^-1 (h_A + C_A P^-1 grad)`` and ``w = -P^-1 grad - (P^-1 C_A') lam``.

    A *reduced* entry holds every slack at its bound (the base set ``B``, the usual case): its
    rows ``R`` are the other active rows, solved against the base-set optimum with the projected
    Schur complement; ``q = S_BB^-1 S_BR`` then gives the base rows' multipliers."""

    act: np.ndarray              # (n_a,) indices of the active rows of C (reduced: R, then B)
    sgn: np.ndarray              # (n_a,) +1 upper, -1 lower
    h_idx: np.ndarray            # (n_a,) where each active row's bound is in [lo | hi]
    s_inv: np.ndarray            # S_A^-1, or (reduced) S~_RR^-1
    pc_t: np.ndarray             # (n_w, n) P^-1 C_A', or (reduced) P~ C_R'
    s_cols: np.ndarray           # (n_rows, n) S[:, A], or (reduced) S~[:, R]: C w = C w_0 - s_cols lam
    reduced: bool = False
    n_r: int = 0                 # (reduced) number of rows R
    q: np.ndarray | None = None  # (reduced) (n_B, n_r) S_BB^-1 S_BR
    act_r: np.ndarray | None = None     # (reduced) act[:n_r], h_idx[:n_r], sgn[:n_r]
    h_idx_r: np.ndarray | None = None
    sgn_r: np.ndarray | None = None
    fixed = False                # (class attribute, not a field) not a _Fixed entry


@dataclass(slots=True)
class _Fixed:
    """An active set that holds the slacks' bounds ``K`` (a part of the base set) and rows ``R``.

    ``K`` fixes its slacks at 0, so the optimum is that of the free variables ``F`` (the inputs
    and the free slacks): ``w_F = -P_FF^-1 (g_F + C_RF' lam_R)`` with ``lam_R = S_R^-1 (C_RF w0 -
    h_R)``, ``w0 = -P_FF^-1 g_F``, ``S_R = C_RF P_FF^-1 C_RF'``; the fixed slacks' multipliers
    follow from stationarity, ``lam_K = -(g_K + C_RK' lam_R)`` (``P_KF = 0``: the Hessian couples
    no slack with another variable, checked when the hot start is built). Every quantity the
    checks read (``w``, ``C w``, the multipliers) comes from these, so the checks verify the KKT
    conditions of the QP itself."""

    act: np.ndarray              # (n_a,) active rows of C: R, then K
    sgn: np.ndarray              # (n_a,) +1 upper, -1 lower
    h_idx: np.ndarray            # (n_a,) where each active row's bound is in [lo | hi]
    n_r: int
    f_var: np.ndarray            # free variables F
    k_var: np.ndarray            # variables fixed at 0 (the slacks of K)
    p_inv: np.ndarray            # P_FF^-1
    c_f: np.ndarray              # (n_rows, n_F) C[:, F]
    c_rf: np.ndarray             # (n_r, n_F) C_RF
    m: np.ndarray                # (n_F, n_r) P_FF^-1 C_RF'
    s_inv: np.ndarray            # (n_r, n_r) S_R^-1
    c_rk_t: np.ndarray           # (n_K, n_r) C_RK'
    reduced = False
    fixed = True


class ActiveSetQp:
    """The condensed form of one group QP (:class:`hil.cueing.mpc_qp.Qp`) and its active-set
    hot start (module docstring). ``max_changes``: active-set steps tried per solve before
    handing over; ``cache_size``: active sets whose factorisation is kept (then the cache starts
    afresh)."""

    #: Absolute tolerance of the primal checks (SI units of the rows) and of the multiplier signs.
    TOL_PRIMAL = 1e-9
    TOL_DUAL = 1e-9

    def __init__(self, qp: mpc_qp.Qp, *, max_changes: int = 5, cache_size: int = 512):
        n, nx, nu = qp.n_stages, qp.nx, qp.nu
        n_x = (n + 1) * nx
        a = qp.A.toarray()
        if a.shape[0] != n_x or np.any(a[:, n_x + n * nu:] != 0.0):
            raise ValueError("ActiveSetQp: expected the dynamics as the only equalities, on states and inputs")
        t = np.linalg.solve(a[:, :n_x], np.eye(n_x))
        gam = -t @ a[:, n_x:n_x + n * nu]                # states of the inputs
        n_w = qp.n_var - n_x
        z = np.zeros((qp.n_var, n_w))                    # z = Z w + L x_0
        z[:n_x, :n * nu] = gam
        z[n_x:, :] = np.eye(n_w)
        l_z = np.zeros((qp.n_var, nx))
        l_z[:n_x] = t[:, :nx]
        p = qp.P.toarray()
        g = qp.G.toarray()
        rows1 = np.flatnonzero(np.isfinite(qp.x_l[:n_x]) | np.isfinite(qp.x_u[:n_x]))
        self.qp = qp
        self.n_x, self.n_w, self.n_u, self.nx = n_x, n_w, n * nu, nx
        self.gam, self.t0 = gam, t[:, :nx]
        p_c = z.T @ p @ z
        self.p_c = 0.5 * (p_c + p_c.T)
        self._p_inv = np.linalg.inv(self.p_c)             # P is positive definite (input and slack weights)
        err = float(np.abs(self.p_c @ self._p_inv - np.eye(n_w)).max())
        if not err < 1e-8:
            raise ValueError(f"ActiveSetQp: the condensed Hessian is too ill-conditioned to invert "
                             f"accurately (|P P^-1 - I| = {err:.1e}); use hot_start = false")
        self._z_t = np.ascontiguousarray(z.T)
        self._c_x0 = z.T @ p @ l_z
        self._c = np.vstack([g @ z, z[rows1], np.eye(n_w)])     # all constraint rows on w
        cp = self._c @ self._p_inv                                # C P^-1
        self._s_full = cp @ self._c.T                             # C P^-1 C'
        self._pc_full_t = np.ascontiguousarray(cp.T)              # P^-1 C'
        self._g_x0 = np.vstack([g @ l_z, l_z[rows1], np.zeros((n_w, nx))])
        self._rows1 = rows1
        self._bound_lo = qp.x_l[n_x:]
        self._bound_hi = qp.x_u[n_x:]
        self.n_rows = self._c.shape[0]
        self.max_changes = int(max_changes)
        self.cache_size = int(cache_size)
        self._cache: dict[bytes, _Entry | None] = {}
        self.act = np.zeros(self.n_rows, np.int8)       # +1 upper, -1 lower, 0 inactive
        self._first = _NO_ROWS                          # rows of act its basis keeps first (_entry)
        self.have_guess = False
        self.stats = HotStats()
        self.last_changes = 0
        self._no_rows = np.zeros((0, self.n_rows))
        self._probe()
        # compiled (or loaded from numba's cache) at set-up, not in the first step meeting a new set
        factor_rows(self._s_full, self._pc_full_t, self._no_rows, np.zeros(1, np.int64))
        independent_rows(self._s_full, np.zeros(1, np.int64))
        signed_rows(self.act, _NO_ROWS, _NO_ROWS, self.n_rows)
        active_split(self.act, self._base_rows, self.n_rows - self.n_w, self.n_u)
        rows0 = np.zeros(self.n_rows)
        active_step(self.act, rows0, rows0, rows0, _NO_ROWS, np.zeros(0), np.zeros(0), 1e-9, 1e-9)
        preferred_first(self.act, rows0, rows0, rows0, _NO_ROWS, 1e-9)
        prefer(_NO_ROWS, _NO_ROWS)
        # the Hessian is block diagonal: the inputs' block, and a diagonal for the slacks (the
        # free-slack solves rely on it: _fixed_entry)
        n_u = n * nu
        none = np.zeros(0, np.int64)
        off = self.p_c[n_u:].copy()
        off[:, n_u:] -= np.diag(np.diag(self.p_c[n_u:, n_u:]))
        if np.any(off != 0.0):
            raise ValueError("ActiveSetQp: expected a Hessian that couples no slack with another variable")
        self._p_uu_inv = np.linalg.inv(self.p_c[:n_u, :n_u])
        self._slack_diag = np.ascontiguousarray(np.diag(self.p_c[n_u:, n_u:]))
        f_var = np.arange(min(n_u + 1, n_w))
        maps = fixed_maps(self._p_uu_inv, self._slack_diag, self._c, f_var, np.zeros(1, np.int64), none)
        fixed_solve(np.zeros(n_w), np.zeros(2 * self.n_rows), maps[1], f_var, none, 1, np.zeros(1, np.int64),
                    np.zeros(1, np.int64), np.ones(1), maps[5], maps[3], maps[4], maps[6], maps[2])
        active_solve(np.zeros(n_w), np.zeros(self.n_rows), _NO_BASE, np.zeros(2 * self.n_rows), np.zeros((0, 0)),
                     np.zeros((n_w, 0)), np.zeros((self.n_rows, 0)), _NO_Q, none, none, np.zeros(0))

    # -- the step's vectors ------------------------------------------------------------------------
    def condensed(self, c: np.ndarray, x_init: np.ndarray, h_l: np.ndarray, h_u: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Gradient (n_w,) and row bounds ``lo``, ``hi`` (n_rows,) of the condensed QP for the
        vectors of :func:`hil.cueing.mpc_qp.qp_vectors` (the reference form)."""
        x0 = np.asarray(x_init, float)
        grad = self._z_t @ c + self._c_x0 @ x0
        shift = self._g_x0 @ x0
        lo = np.concatenate([h_l, self.qp.x_l[self._rows1], self._bound_lo]) - shift
        hi = np.concatenate([h_u, self.qp.x_u[self._rows1], self._bound_hi]) - shift
        return grad, lo, hi

    def _probe(self) -> None:
        """The affine map from the step's data to ``(grad, lo, hi)``, by probing ``qp_vectors``."""
        qp = self.qp

        def evaluate(v):
            c, b, h_l, h_u = mpc_qp.qp_vectors(qp, *mpc_qp.split_data(qp, v))
            return self.condensed(c, b[:self.nx], h_l, h_u)

        dim = sum(mpc_qp.data_sizes(qp))
        base = evaluate(np.zeros(dim))
        cols = [[], [], []]
        for i in range(dim):
            e = np.zeros(dim)
            e[i] = 1.0
            for j, (v1, v0) in enumerate(zip(evaluate(e), base)):
                finite = np.isfinite(v0)
                if np.any(np.isfinite(v1) != finite):
                    raise ValueError("ActiveSetQp: a step input makes an infinite bound finite")
                d = np.zeros_like(v0)
                d[finite] = v1[finite] - v0[finite]
                cols[j].append(d)
        self._probe_base = base
        self._maps = [np.column_stack(c) for c in cols]
        self._compact()

    def _compact(self) -> None:
        """The fast path's maps: the unconstrained optimum ``w_free = -P^-1 grad`` and its rows
        ``C w_free`` straight from the data columns the gradient depends on; the row bounds as a
        dense part (columns that move many rows: the initial state, the previous input) plus a
        scatter of the columns that set one row each (the leg budgets). Far less memory than the
        full maps, so the per-step data stay in cache."""
        g0, lo0, hi0 = self._probe_base
        j_g, j_lo, j_hi = self._maps
        cols_g = np.flatnonzero(np.any(j_g != 0.0, axis=0))
        w_map = -self._p_inv @ j_g[:, cols_g]
        w0 = -self._p_inv @ g0
        self._f_w, self._f_w0 = w_map, w0
        self._f_cw, self._f_cw0 = self._c @ w_map, self._c @ w0
        # the row bounds [lo | hi] stacked: one dense product and one scatter per step
        base = np.concatenate([lo0, hi0])
        jac = np.vstack([j_lo, j_hi])
        nz = jac != 0.0
        count = nz.sum(axis=0)
        unit = (count == 1) & (jac.sum(axis=0) == 1.0) & (np.abs(jac).sum(axis=0) == 1.0)
        u_cols = np.flatnonzero(unit)
        u_rows = np.argmax(nz[:, u_cols], axis=0) if len(u_cols) else np.zeros(0, int)
        # a row fed by two unit columns (roll rotation and roll tilt into one rate row) stays
        # dense, so the scatter below never writes one row twice
        rows_u, counts = np.unique(u_rows, return_counts=True)
        single = np.isin(u_rows, rows_u[counts == 1])
        u_cols, u_rows = u_cols[single], u_rows[single]
        d_cols = np.setdiff1d(np.flatnonzero(count > 0), u_cols)
        self._hb = (base, _index(d_cols), np.ascontiguousarray(jac[:, d_cols]), u_rows, _index(u_cols))
        self._f_cols = _index(cols_g)
        self._g0, self._g_map = g0, np.ascontiguousarray(j_g[:, cols_g])     # the gradient itself
        self._f_all0 = np.concatenate([w0, self._f_cw0])
        self._f_all = np.vstack([w_map, self._f_cw])
        del self._maps                                  # what the fast path does not need
        self._base_set(cols_g)

    def _base_set(self, cols_g: np.ndarray) -> None:
        """Maps of the base active set B (every slack at its lower bound 0): the optimum with B
        active, ``w~ = w_free - P^-1 C_B' t`` with ``t = S_BB^-1 (C_B w_free - h_B)``, its rows
        ``C w~``, and ``t`` itself, all straight from the data; the projected ``P~ = P^-1 - P^-1
        C_B' S_BB^-1 C_B P^-1`` as ``S~ = C P~ C'`` and ``P~ C'``. An active set containing B then
        factorises only its other rows (a handful instead of ~60)."""
        n_s = self.n_w - self.n_u
        base = self.n_rows - n_s + np.arange(n_s)       # bound rows of the slacks
        hb0, _, jac, u_rows, _ = self._hb
        lo0 = hb0[:self.n_rows]
        fixed_bound = (not np.any(jac[base] != 0.0) and not np.any(np.isin(u_rows, base))
                       and np.all(lo0[base] == 0.0) and n_s > 0)
        self._base = base if fixed_bound else None
        self._base_rows = np.ascontiguousarray(base if fixed_bound else np.zeros(0), np.int64)
        if self._base is None:
            return
        s_bb = self._s_full[np.ix_(base, base)]
        s_bb_inv = np.linalg.inv(s_bb)
        s_xb = self._s_full[:, base]
        pc_b = self._pc_full_t[:, base]
        h_b = lo0[base]
        cw_b0, cw_b = self._f_cw0[base], self._f_cw[base]
        t0 = s_bb_inv @ (cw_b0 - h_b)
        t_map = s_bb_inv @ cw_b
        self._b_t0, self._b_t = t0, t_map
        self._b_w0, self._b_w = self._f_w0 - pc_b @ t0, self._f_w - pc_b @ t_map
        self._b_cw0, self._b_cw = self._f_cw0 - s_xb @ t0, self._f_cw - s_xb @ t_map
        self._b_all0 = np.concatenate([self._b_w0, self._b_cw0, t0])     # [w~ | C w~ | t], stacked
        self._b_all = np.vstack([self._b_w, self._b_cw, t_map])
        self._b_s = self._s_full - s_xb @ s_bb_inv @ s_xb.T              # C P~ C'
        self._b_pc_t = self._pc_full_t - pc_b @ s_bb_inv @ s_xb.T         # P~ C'
        self._b_sbb_inv_s_bx = s_bb_inv @ s_xb.T                          # (n_B, n_rows)

    def _data(self, x_init, y_ref, u_prev, leg_lo, leg_hi, rate_lo=None, rate_hi=None,
              felt_lo=None, felt_hi=None, force_lo=None, force_hi=None) -> np.ndarray:
        qp = self.qp
        if rate_hi is None:
            rate_hi = qp.h_u_const[qp.felt_rows]
        if rate_lo is None:
            rate_lo = qp.h_l_const[qp.felt_rows]
        if felt_hi is None:
            felt_hi = qp.h_u_const[qp.felt_x_hi]
        if felt_lo is None:
            felt_lo = qp.h_l_const[qp.felt_x_lo]
        if force_hi is None:
            force_hi = qp.h_u_const[qp.force_rows_hi]
        if force_lo is None:
            force_lo = qp.h_l_const[qp.force_rows_lo]
        return np.concatenate([x_init, np.asarray(y_ref).reshape(-1), u_prev, np.asarray(leg_lo).reshape(-1),
                               np.asarray(leg_hi).reshape(-1), np.asarray(rate_lo).reshape(-1),
                               np.asarray(rate_hi).reshape(-1), np.asarray(felt_lo).reshape(-1),
                               np.asarray(felt_hi).reshape(-1), np.asarray(force_lo).reshape(-1),
                               np.asarray(force_hi).reshape(-1)])

    def _bounds(self, v: np.ndarray) -> np.ndarray:
        """The row bounds ``[lo | hi]`` (2 n_rows,) of a step's data vector ``v``."""
        base, d_cols, jac, u_rows, u_cols = self._hb
        hb = base + jac @ v[d_cols]
        hb[u_rows] += v[u_cols]
        return hb

    def vectors(self, x_init, y_ref, u_prev, leg_lo, leg_hi, rate_lo=None, rate_hi=None,
                felt_lo=None, felt_hi=None, force_lo=None, force_hi=None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(grad, lo, hi)`` of a step's data (same arguments as :func:`qp_vectors`)."""
        v = self._data(x_init, y_ref, u_prev, leg_lo, leg_hi, rate_lo, rate_hi, felt_lo, felt_hi, force_lo, force_hi)
        w_free = self._f_w0 + self._f_w @ v[self._f_cols]
        hb = self._bounds(v)
        return -(self.p_c @ w_free), hb[:self.n_rows], hb[self.n_rows:]

    # -- active set ----------------------------------------------------------------------------------
    def reset(self) -> None:
        """Forget the guess (the next :meth:`solve` is a miss)."""
        self.act = np.zeros(self.n_rows, np.int8)
        self._first = _NO_ROWS
        self.have_guess = False

    def learn(self, qp_result, rel: float = 1e-6) -> None:
        """Take the active set of a PIQP solution of the same QP (its dual variables above
        ``rel`` times the largest one)."""
        z_l, z_u = np.asarray(qp_result.z_l), np.asarray(qp_result.z_u)
        z_bl, z_bu = np.asarray(qp_result.z_bl), np.asarray(qp_result.z_bu)
        up = np.concatenate([z_u, z_bu[self._rows1], z_bu[self.n_x:]])
        dn = np.concatenate([z_l, z_bl[self._rows1], z_bl[self.n_x:]])
        thr = rel * max(1.0, float(up.max(initial=0.0)), float(dn.max(initial=0.0)))
        act = np.zeros(self.n_rows, np.int8)
        act[up > thr] = 1
        act[dn > thr] = -1
        self.act, self._first, self.have_guess = act, _NO_ROWS, True

    def solve(self, x_init, y_ref, u_prev, leg_lo, leg_hi, rate_lo=None, rate_hi=None,
              felt_lo=None, felt_hi=None, force_lo=None, force_hi=None) -> np.ndarray | None:
        """The QP's optimum ``z`` for a step's data (as :func:`qp_vectors`) if the hot start
        verifies one, else None (the guess is kept; call :meth:`learn` after PIQP)."""
        return self.solve_vector(self._data(x_init, y_ref, u_prev, leg_lo, leg_hi, rate_lo, rate_hi, felt_lo,
                                            felt_hi, force_lo, force_hi))

    def solve_vector(self, v: np.ndarray) -> np.ndarray | None:
        """:meth:`solve` for the step's data as one vector ``v`` (the arguments of
        :func:`qp_vectors` after ``qp``, concatenated: :func:`hil.cueing.mpc_qp.split_data`)."""
        self.last_changes = 0
        if not self.have_guess:
            self.stats.misses += 1
            return None
        return self._solve(v[self._f_cols], None, self._bounds(v), v[:self.nx])

    def solve_condensed(self, grad, lo, hi, x_init) -> np.ndarray | None:
        """:meth:`solve` for the condensed vectors (:meth:`condensed` or :meth:`vectors`)."""
        self.last_changes = 0
        if not self.have_guess:
            self.stats.misses += 1
            return None
        w_free = -(self._p_inv @ grad)
        return self._solve(None, (w_free, self._c @ w_free), np.concatenate([lo, hi]), x_init, grad)

    def _solve(self, vg, free, h_cat, x_init, grad=None) -> np.ndarray | None:
        """The active-set loop. ``vg``: the data the gradient depends on (then the unconstrained
        and base-set optima come from the compact maps, each only when needed), or ``free`` =
        (unconstrained optimum ``w_free``, its rows ``C w_free``) and ``grad``; ``h_cat`` =
        ``[lo | hi]``."""
        n_w, n_rows = self.n_w, self.n_rows
        lo, hi = h_cat[:n_rows], h_cat[n_rows:]
        act = self.act
        tol_p, tol_d = self.TOL_PRIMAL, self.TOL_DUAL
        based = None                                       # (w~, C w~, t) of the base set
        tried = set()                                      # sets met in this solve (a cycle ends it)
        first = self._first                                # rows the set's basis keeps first
        for change in range(self.max_changes + 1):
            e = self._entry(act, first)
            if e is None:
                break
            slack = 0.0
            if e.fixed:
                if grad is None:
                    grad = self._g0 + self._g_map @ vg
                w_f, cw, lam, worst_d, slack, worst_hi, worst_lo = fixed_solve(
                    grad, h_cat, e.p_inv, e.f_var, e.k_var, e.n_r, e.act, e.h_idx, e.sgn, e.s_inv, e.c_rf, e.m,
                    e.c_rk_t, e.c_f)
                w = np.zeros(n_w)
                w[e.f_var] = w_f
            elif e.reduced:
                if based is None:
                    if vg is not None:
                        b_all = self._b_all0 + self._b_all @ vg
                        based = (b_all[:n_w], b_all[n_w:n_w + n_rows], b_all[n_w + n_rows:])
                    else:
                        w_f, cw_f = free
                        t = np.linalg.solve(self._s_full[np.ix_(self._base, self._base)],
                                            cw_f[self._base] - h_cat[self._base])
                        based = (w_f - self._pc_full_t[:, self._base] @ t,
                                 cw_f - self._s_full[:, self._base] @ t, t)
                w_b, cw_b, t_b = based
                w, cw, lam_r, lam_b, worst_d, slack, worst_hi, worst_lo = active_solve(
                    w_b, cw_b, t_b, h_cat, e.s_inv, e.pc_t, e.s_cols, e.q, e.act_r, e.h_idx_r, e.sgn_r)
            else:
                if free is None:
                    f_all = self._f_all0 + self._f_all @ vg
                    free = (f_all[:n_w], f_all[n_w:])
                w_f, cw_f = free
                w, cw, lam, _, worst_d, slack, worst_hi, worst_lo = active_solve(
                    w_f, cw_f, _NO_BASE, h_cat, e.s_inv, e.pc_t, e.s_cols, _NO_Q, e.act, e.h_idx, e.sgn)
            if slack <= tol_p and worst_hi <= tol_p and worst_lo <= tol_p and worst_d >= -tol_d:
                self.act, self._first = act, first
                self.stats.hits += 1
                self.stats.changes += change
                self.last_changes = change
                z = np.empty(self.qp.n_var)
                z[:self.n_x] = self.t0 @ np.asarray(x_init, float) + self.gam @ w[:self.n_u]
                z[self.n_x:] = w
                return z
            if change == self.max_changes or slack > tol_p:
                break                                      # an inaccurate solve: no guesswork
            # one primal-dual active-set step (all at once): every violated row becomes active at
            # the bound it crosses, every wrong-signed multiplier's row inactive (active rows sit
            # at their bound, so they are never among the violated ones)
            if e.reduced:
                lam = np.concatenate([lam_r, lam_b])
            tried.add(act.tobytes() + first.tobytes())
            new = active_step(act, cw, lo, hi, e.act, lam, e.sgn, tol_p, tol_d)
            # a violated row already in the set was left out of its basis as dependent: the same
            # set on a basis that keeps it (and leaves out another row it depends on)
            first = preferred_first(act, cw, lo, hi, e.act, tol_p) if np.array_equal(new, act) else _NO_ROWS
            act = new
            if act.tobytes() + first.tobytes() in tried:
                break                                      # the steps cycle: no optimum this way
        self.stats.misses += 1
        return None

    def _entry(self, act: np.ndarray, first: np.ndarray = _NO_ROWS) -> _Entry | _Fixed | None:
        """The maps of an active set (cached), or None if they cannot be factorised. Rows that
        depend on the others (a degenerate vertex) are left out of the maps: the entry's ``act``
        then lists fewer rows than ``act``, and the KKT check treats the ones left out as
        inactive rows (they must hold; their multipliers are 0). Which rows are kept follows the
        rows' order, ``first`` (active rows) ahead of the others (:func:`prefer`)."""
        key = act.tobytes() + first.tobytes()
        try:
            return self._cache[key]
        except KeyError:
            pass
        self.stats.factorisations += 1
        entry = None
        kind, rows, k_rows, f_var = active_split(act, self._base_rows, self.n_rows - self.n_w, self.n_u)
        if first.size:
            rows = prefer(rows, first)
        if kind == ENTRY_FIXED:
            entry = self._fixed_entry(act, rows, k_rows, f_var)
            if entry is None:                       # dependent rows on F: the full complement decides
                entry = self._full_entry(act, first)
        elif kind == ENTRY_REDUCED:
            ok, inv, pc, sc, q = factor_rows(self._b_s, self._b_pc_t, self._b_sbb_inv_s_bx, rows)
            if not ok:                              # a degenerate vertex: leave the dependent rows out
                rows = independent_rows(self._b_s, rows)
                ok, inv, pc, sc, q = factor_rows(self._b_s, self._b_pc_t, self._b_sbb_inv_s_bx, rows)
                self.stats.degenerate += ok
            if ok:
                n_r = len(rows)
                idx, sgn, h_idx = signed_rows(act, rows, k_rows, self.n_rows)      # (k_rows: all of B)
                entry = _Entry(idx, sgn, h_idx, inv, pc, sc, True, n_r, q, rows, h_idx[:n_r].copy(), sgn[:n_r].copy())
        else:
            entry = self._full_entry(act, first)
        if len(self._cache) >= self.cache_size:
            self._cache.clear()
        self._cache[key] = entry
        return entry

    def _full_entry(self, act: np.ndarray, first: np.ndarray = _NO_ROWS) -> _Entry | None:
        """The entry of ``act`` from the Schur complement of all its rows; of its independent rows
        (:func:`independent_rows`, ``first`` ahead) when they are dependent (None: even those are
        rejected)."""
        idx = np.flatnonzero(act)
        if first.size:
            idx = prefer(idx, first)
        ok = len(idx) <= self.n_w
        if ok:
            ok, inv, pc, sc, _ = factor_rows(self._s_full, self._pc_full_t, self._no_rows, idx)
        if not ok:                                  # a degenerate vertex: leave the dependent rows out
            idx = independent_rows(self._s_full, idx)
            ok, inv, pc, sc, _ = factor_rows(self._s_full, self._pc_full_t, self._no_rows, idx)
            if not ok:
                return None
            self.stats.degenerate += 1
        idx, sgn, h_idx = signed_rows(act, idx, _NO_ROWS, self.n_rows)
        return _Entry(idx, sgn, h_idx, inv, pc, sc)

    def _fixed_entry(self, act: np.ndarray, rows: np.ndarray, k_rows: np.ndarray, f_var: np.ndarray
                     ) -> _Fixed | None:
        """The :class:`_Fixed` entry of ``act`` (:func:`active_split`: its rows outside the base
        set, the base rows ``k_rows`` that fix their slacks, the free variables ``f_var``), None
        if ``S_R`` of its independent rows is not clearly positive definite."""
        k_var = k_rows - (self.n_rows - self.n_w)        # the bound row of variable j is first + j
        ok, p_inv, c_f, c_rf, m, s_inv, c_rk_t, kept = fixed_maps(self._p_uu_inv, self._slack_diag, self._c, f_var,
                                                                 rows, k_var)
        if not ok:
            return None
        if len(kept) < len(rows):                   # a degenerate vertex: dependent rows left out
            rows = rows[kept]
            self.stats.degenerate += 1
        idx, sgn, h_idx = signed_rows(act, rows, k_rows, self.n_rows)
        return _Fixed(idx, sgn, h_idx, len(rows), f_var, k_var, p_inv, c_f, c_rf, m, s_inv, c_rk_t)
