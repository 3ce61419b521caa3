"""The MPC hot start's arithmetic on small matrices, compiled: factorising a new active set, and
evaluating one.

When the hot start (:mod:`hil.cueing.mpc_active`) meets an active set it has not factorised, it
gathers the Schur complement of the set's rows, inverts it through its Cholesky factor and copies
the columns the solves read. Each of these is a handful of small-matrix numpy calls whose call
overhead, not their arithmetic, is the cost (~0.3-0.8 ms per set on a 2-core VM, the tail of the
QP's solve times); here they are one compiled call. So are the steps around it that numpy made
a dozen calls each: sorting a set's rows into the base set, the fixed slacks and the free
variables (:func:`active_split`), the sides and bound indices of its rows (:func:`signed_rows`),
and the primal-dual active-set step to the next guess (:func:`active_step`). The inverse of a symmetric positive definite
``S`` is Gauss-Jordan elimination without pivoting (stable for such matrices; its inner loops are
contiguous row updates the compiler vectorises). Its pivots are the squared diagonal of the
Cholesky factor ``S = L L'``, so ``S`` is rejected (the rows are dependent, or ``S`` is not
positive definite) exactly when a pivot is not positive or the smallest diagonal of ``L`` is below
``1e-7`` (:data:`PIVOT_RATIO`) times the largest.

Every period, each group's QP is then evaluated on its cached set: the multipliers, the solution,
its rows and the worst violation of each KKT condition (:func:`active_solve`; for a set that frees
slacks, :func:`fixed_solve`), one compiled call where numpy took some twenty. A set whose rows are dependent (a degenerate vertex) is factorised on
the rows :func:`independent_rows` keeps.

The functions are in this file because numba's cache (``cache=True``) checks only the file of
the function it caches.
"""

from __future__ import annotations

import numpy as np
from numba import njit

__all__ = ["spd_inverse", "independent_rows", "factor_rows", "fixed_maps", "active_solve", "fixed_solve",
           "active_split", "signed_rows", "active_step", "preferred_first", "prefer", "ENTRY_FULL", "ENTRY_REDUCED", "ENTRY_FIXED", "PIVOT_RATIO",
           "DEPENDENT_RATIO", "NOISE_RATIO"]

#: Smallest diagonal of the Cholesky factor, relative to its largest, of an accepted matrix.
PIVOT_RATIO = 1e-7
#: :func:`independent_rows` leaves a row out as dependent on the rows kept before it when its
#: pivot (the squared Cholesky diagonal: the part of its own diagonal the kept rows do not
#: explain) is at most ``DEPENDENT_RATIO**2`` of its own diagonal (its direction within 1e-5 of
#: theirs) or at most :data:`NOISE_RATIO` of the set's largest diagonal (round-off: the projected
#: Schur complements are formed with absolute errors of ~1e-12 of their largest entries, so a row
#: whose true pivot is 0 can come out a little positive, and :func:`spd_inverse`, another order of
#: the same elimination, then rejected the set it was kept in).
DEPENDENT_RATIO = 1e-5
NOISE_RATIO = 1e-12


#: The kinds of an active set (:func:`active_split`): factorised on all its rows, on its rows
#: beside the base set, or on the free variables of a set that frees some slacks.
ENTRY_FULL, ENTRY_REDUCED, ENTRY_FIXED = 0, 1, 2


@njit(cache=True, nogil=True)
def active_split(act: np.ndarray, base: np.ndarray, first: int, n_u: int):
    """How an active set ``act`` (n_rows,) of int8 (+1 upper, -1 lower, 0 inactive) is factorised,
    and its index sets: ``(kind, rows, k_rows, f_var)``.

    ``base`` holds the bound rows of the slacks (the base set B; empty: no base set) and ``first``
    the row of the first variable's bound (the bound row of variable ``j`` is ``first + j``);
    ``n_u`` inputs come before the slacks. ``rows`` are the active rows outside B, ``k_rows`` the
    base rows at their lower bound (slacks fixed at 0) and ``f_var`` the free variables (the
    inputs, then the slacks whose rows are inactive). ``kind`` is :data:`ENTRY_REDUCED` when every
    base row is at its lower bound, :data:`ENTRY_FIXED` when some are inactive and none at its
    upper bound, else (no base set, or a slack at an upper bound) :data:`ENTRY_FULL`."""
    n_rows, n_b = act.shape[0], base.shape[0]
    in_base = np.zeros(n_rows, np.bool_)
    n_low = 0
    n_free = 0
    up = False
    for j in range(n_b):
        r = base[j]
        in_base[r] = True
        a = act[r]
        if a > 0:
            up = True
        elif a < 0:
            n_low += 1
        else:
            n_free += 1
    n_rest = 0
    for r in range(n_rows):
        if act[r] != 0 and not in_base[r]:
            n_rest += 1
    rows = np.empty(n_rest, np.int64)
    i = 0
    for r in range(n_rows):
        if act[r] != 0 and not in_base[r]:
            rows[i] = r
            i += 1
    k_rows = np.empty(n_low, np.int64)
    f_var = np.empty(n_u + n_free, np.int64)
    for j in range(n_u):
        f_var[j] = j
    i_k, i_f = 0, n_u
    for j in range(n_b):
        a = act[base[j]]
        if a < 0:
            k_rows[i_k] = base[j]
            i_k += 1
        elif a == 0:
            f_var[i_f] = base[j] - first
            i_f += 1
    if n_b == 0 or up:
        kind = ENTRY_FULL
    elif n_free == 0:
        kind = ENTRY_REDUCED
    else:
        kind = ENTRY_FIXED
    return kind, rows, k_rows, f_var


@njit(cache=True, nogil=True)
def signed_rows(act: np.ndarray, head: np.ndarray, tail: np.ndarray, n_rows: int):
    """The rows ``idx = [head | tail]`` of an active set ``act``, their sides ``sgn`` (+1.0 upper,
    -1.0 lower) and where each row's bound is in ``[lo | hi]`` (``h_idx``: ``idx + n_rows`` for an
    upper bound)."""
    n_h, n = head.shape[0], head.shape[0] + tail.shape[0]
    idx = np.empty(n, np.int64)
    sgn = np.empty(n)
    h_idx = np.empty(n, np.int64)
    for a in range(n):
        r = head[a] if a < n_h else tail[a - n_h]
        idx[a] = r
        if act[r] > 0:
            sgn[a] = 1.0
            h_idx[a] = r + n_rows
        else:
            sgn[a] = -1.0
            h_idx[a] = r
    return idx, sgn, h_idx


@njit(cache=True, nogil=True, inline="always")
def violated(cw: np.ndarray, lo: np.ndarray, hi: np.ndarray, r: int, tol_p: float) -> int:
    """Which bound row ``r`` of ``cw`` crosses by more than ``tol_p``: -1 below ``lo``, 1 above
    ``hi``, 0 inside (below wins if both, i.e. ``lo > hi``)."""
    if lo[r] - cw[r] > tol_p:
        return -1
    if cw[r] - hi[r] > tol_p:
        return 1
    return 0


@njit(cache=True, nogil=True)
def active_step(act: np.ndarray, cw: np.ndarray, lo: np.ndarray, hi: np.ndarray, e_act: np.ndarray,
                lam: np.ndarray, e_sgn: np.ndarray, tol_p: float, tol_d: float) -> np.ndarray:
    """One primal-dual active-set step from ``act``, as a new array: every row of ``cw`` above
    ``hi`` (below ``lo``) by more than ``tol_p`` becomes active at that bound, then every active
    row ``e_act[a]`` whose multiplier ``lam[a]`` has the wrong sign (``lam[a] * e_sgn[a] <
    -tol_d``) inactive."""
    out = act.copy()
    for r in range(cw.shape[0]):
        side = violated(cw, lo, hi, r, tol_p)
        if side != 0:
            out[r] = side
    for a in range(e_act.shape[0]):
        if lam[a] * e_sgn[a] < -tol_d:
            out[e_act[a]] = 0
    return out


@njit(cache=True, nogil=True)
def preferred_first(act: np.ndarray, cw: np.ndarray, lo: np.ndarray, hi: np.ndarray, e_act: np.ndarray,
                    tol_p: float) -> np.ndarray:
    """The rows of ``act`` that are active yet violated by more than ``tol_p`` (``cw`` outside
    ``[lo, hi]``) and not among the factorised rows ``e_act``: rows left out of a degenerate set
    as dependent on the others, whose bound the solution crosses. The active-set step cannot add
    them (they are in the set already); a basis of the same set that keeps them can hold them."""
    in_e = np.zeros(act.shape[0], np.bool_)
    for a in range(e_act.shape[0]):
        in_e[e_act[a]] = True
    n = 0
    for r in range(act.shape[0]):
        if act[r] != 0 and not in_e[r] and violated(cw, lo, hi, r, tol_p) != 0:
            n += 1
    out = np.empty(n, np.int64)
    i = 0
    for r in range(act.shape[0]):
        if act[r] != 0 and not in_e[r] and violated(cw, lo, hi, r, tol_p) != 0:
            out[i] = r
            i += 1
    return out


@njit(cache=True, nogil=True)
def prefer(rows: np.ndarray, first: np.ndarray) -> np.ndarray:
    """``rows`` reordered with those in ``first`` at the front (each group in its order), so that
    :func:`independent_rows` keeps them and leaves out others they depend on."""
    n_max = 0
    for a in range(rows.shape[0]):
        n_max = max(n_max, rows[a])
    for a in range(first.shape[0]):
        n_max = max(n_max, first[a])
    mark = np.zeros(n_max + 1, np.bool_)
    for a in range(first.shape[0]):
        mark[first[a]] = True
    out = np.empty(rows.shape[0], np.int64)
    i = 0
    for a in range(rows.shape[0]):
        if mark[rows[a]]:
            out[i] = rows[a]
            i += 1
    for a in range(rows.shape[0]):
        if not mark[rows[a]]:
            out[i] = rows[a]
            i += 1
    return out


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def spd_inverse(a: np.ndarray, out: np.ndarray) -> bool:
    """Write the inverse of the symmetric ``a`` (n, n) into ``out``; False (``out`` undefined)
    unless ``a`` is clearly positive definite (module docstring)."""
    n = a.shape[0]
    for i in range(n):
        for k in range(n):
            out[i, k] = a[i, k]
    p_max = 0.0
    p_min = np.inf
    for j in range(n):
        p = out[j, j]                          # = L_jj^2 of the Cholesky factor
        if not p > 0.0:
            return False
        p_max = max(p_max, p)
        p_min = min(p_min, p)
        inv_p = 1.0 / p
        out[j, j] = 1.0
        for k in range(n):
            out[j, k] *= inv_p
        for i in range(n):
            if i != j:
                f = out[i, j]
                if f != 0.0:
                    out[i, j] = 0.0
                    for k in range(n):
                        out[i, k] -= f * out[j, k]
    return n == 0 or p_min > PIVOT_RATIO * PIVOT_RATIO * p_max


@njit(cache=True, nogil=True)
def independent_rows(s: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """The rows of ``rows`` (in their order) that are independent of the ones kept before them,
    in the metric of the Schur complement ``s`` (n_rows, n_rows) symmetric positive semidefinite.

    A greedy Cholesky factorisation of ``s[rows, rows]``: row ``a`` is kept when its pivot (the
    part of ``s[a, a]`` the kept rows do not explain) exceeds both ``DEPENDENT_RATIO**2`` times
    ``s[a, a]`` and :data:`NOISE_RATIO` times the largest diagonal of ``s[rows, rows]``, else left
    out. The kept rows' pivots are those of the Cholesky
    factor of their own Schur complement, and the largest of them is at most that diagonal, so
    :func:`spd_inverse` accepts the kept set (to round-off). Dependent active rows are the
    degenerate vertices of the QP (a yaw-rate input at its bound whose total-rate row is the same
    row, a rate step between two bounded rates): the rows left out hold at the solution whenever
    the kept ones do and their bounds are consistent, and the hot start's KKT check verifies that.
    """
    n = rows.shape[0]
    d_max = 0.0
    for a in range(n):
        d_max = max(d_max, s[rows[a], rows[a]])
    floor = NOISE_RATIO * d_max
    rel = DEPENDENT_RATIO * DEPENDENT_RATIO
    fac = np.zeros((n, n))                     # the Cholesky factor of the kept rows, row by row
    kept = np.empty(n, np.int64)
    n_k = 0
    col = np.empty(n)
    for a in range(n):
        ra = rows[a]
        for b in range(n_k):                   # forward substitution: L col = s[kept, ra]
            t = s[rows[kept[b]], ra]
            for c in range(b):
                t -= fac[b, c] * col[c]
            col[b] = t / fac[b, b]
        p = s[ra, ra]
        for b in range(n_k):
            p -= col[b] * col[b]
        if p > floor and p > rel * s[ra, ra]:
            for b in range(n_k):
                fac[n_k, b] = col[b]
            fac[n_k, n_k] = np.sqrt(p)
            kept[n_k] = a
            n_k += 1
    out = np.empty(n_k, rows.dtype)
    for b in range(n_k):
        out[b] = rows[kept[b]]
    return out


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def factor_rows(s: np.ndarray, pc_t: np.ndarray, extra: np.ndarray, rows: np.ndarray):
    """The maps of the active rows ``rows`` of a Schur complement ``s`` (n_rows, n_rows):
    ``(ok, s[rows, rows]^-1, pc_t[:, rows], s[:, rows], extra[:, rows])``, each C-contiguous;
    ``ok`` is False when :func:`spd_inverse` rejects ``s[rows, rows]``."""
    n = rows.shape[0]
    sub = np.empty((n, n))
    for a in range(n):
        ra = rows[a]
        for b in range(n):
            sub[a, b] = s[ra, rows[b]]
    inv = np.empty((n, n))
    pc = np.empty((pc_t.shape[0], n))
    sc = np.empty((s.shape[0], n))
    ex = np.empty((extra.shape[0], n))
    if not spd_inverse(sub, inv):
        return False, inv, pc, sc, ex
    for i in range(pc_t.shape[0]):
        for a in range(n):
            pc[i, a] = pc_t[i, rows[a]]
    for i in range(s.shape[0]):
        for a in range(n):
            sc[i, a] = s[i, rows[a]]
    for i in range(extra.shape[0]):
        for a in range(n):
            ex[i, a] = extra[i, rows[a]]
    return True, inv, pc, sc, ex


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def fixed_maps(p_uu_inv: np.ndarray, slack_diag: np.ndarray, c: np.ndarray, f_var: np.ndarray, rows: np.ndarray,
               k_var: np.ndarray):
    """The maps of an active set that fixes some slacks at 0 and holds the rows ``rows`` of ``c``
    (n_rows, n_w), on the QP of the free variables ``F = f_var``: the ``n_u`` inputs first (``f_var[:n_u]
    = 0 .. n_u - 1``), then the free slacks. The condensed Hessian is block diagonal, the inputs'
    block ``P_uu`` (its inverse ``p_uu_inv``, computed once) and the slacks' diagonal
    ``slack_diag`` (no term couples a slack with an input or another slack), so ``P_FF^-1`` is
    ``P_uu^-1`` beside ``1 / slack_diag`` of the free slacks, and ``P_KF = 0``.

    Returns ``(ok, P_FF^-1, C[:, F], C_RF, P_FF^-1 C_RF', S_R^-1, C_RK', kept)`` with ``S_R =
    C_RF P_FF^-1 C_RF'`` and ``K = k_var`` the fixed variables, each C-contiguous. When ``S_R`` is singular (dependent rows, a degenerate
    vertex) the maps are those of the rows ``rows[kept]`` that :func:`independent_rows` keeps
    (else ``kept`` is every index); ``ok`` is False when :func:`spd_inverse` rejects even those."""
    n_u, n_f, n_r = p_uu_inv.shape[0], f_var.shape[0], rows.shape[0]
    p_inv = np.zeros((n_f, n_f))
    for a in range(n_u):
        for b in range(n_u):
            p_inv[a, b] = p_uu_inv[a, b]
    for a in range(n_u, n_f):
        p_inv[a, a] = 1.0 / slack_diag[f_var[a] - n_u]
    c_f = np.empty((c.shape[0], n_f))
    for i in range(c.shape[0]):
        for a in range(n_f):
            c_f[i, a] = c[i, f_var[a]]
    c_rf = np.empty((n_r, n_f))
    for r in range(n_r):
        for a in range(n_f):
            c_rf[r, a] = c[rows[r], f_var[a]]
    m = np.empty((n_f, n_r))                   # m = P_FF^-1 C_RF'
    for a in range(n_u):
        for r in range(n_r):
            t = 0.0
            for b in range(n_u):
                t += p_uu_inv[a, b] * c_rf[r, b]
            m[a, r] = t
    for a in range(n_u, n_f):
        for r in range(n_r):
            m[a, r] = p_inv[a, a] * c_rf[r, a]
    s_r = np.empty((n_r, n_r))
    for r in range(n_r):                       # S_R = C_RF m
        for q in range(n_r):
            t = 0.0
            for a in range(n_f):
                t += c_rf[r, a] * m[a, q]
            s_r[r, q] = t
    s_inv = np.empty((n_r, n_r))
    kept = np.arange(n_r)
    ok = spd_inverse(s_r, s_inv)
    if not ok:                                 # dependent rows on F: keep the independent ones
        kept = independent_rows(s_r, kept)
        n_k = kept.shape[0]
        sub = np.empty((n_k, n_k))
        for r in range(n_k):
            for q in range(n_k):
                sub[r, q] = s_r[kept[r], kept[q]]
        s_inv = np.empty((n_k, n_k))
        ok = spd_inverse(sub, s_inv)
        c_k = np.empty((n_k, n_f))
        m_k = np.empty((n_f, n_k))
        for r in range(n_k):
            for a in range(n_f):
                c_k[r, a] = c_rf[kept[r], a]
                m_k[a, r] = m[a, kept[r]]
        c_rf, m = c_k, m_k
    n_k = kept.shape[0]
    c_rk_t = np.empty((k_var.shape[0], n_k))
    for j in range(k_var.shape[0]):
        for r in range(n_k):
            c_rk_t[j, r] = c[rows[kept[r]], k_var[j]]
    return ok, p_inv, c_f, c_rf, m, s_inv, c_rk_t, kept


@njit(cache=True, nogil=True)
def _sticky_max(worst: float, v: float) -> float:
    """``max(worst, v)`` where a NaN, once met, stays (so it fails every later check)."""
    if v > worst or v != v:
        return v
    return worst


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def _rows_checked(base: np.ndarray, sign: float, m: np.ndarray, x: np.ndarray, h_cat: np.ndarray):
    """The rows ``C w = base + sign m x`` (n_rows,) and their worst violations of ``h_cat = [lo |
    hi]``: ``(C w, max(C w - hi), max(lo - C w))``, NaN-sticky."""
    n_rows, n = m.shape
    cw = np.empty(n_rows)
    worst_hi = -np.inf
    worst_lo = -np.inf
    for i in range(n_rows):
        t = 0.0
        for a in range(n):
            t += m[i, a] * x[a]
        c = base[i] + sign * t
        cw[i] = c
        worst_hi = _sticky_max(worst_hi, c - h_cat[n_rows + i])
        worst_lo = _sticky_max(worst_lo, h_cat[i] - c)
    return cw, worst_hi, worst_lo


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def active_solve(w0: np.ndarray, cw0: np.ndarray, t_b: np.ndarray, h_cat: np.ndarray, s_inv: np.ndarray,
                 pc_t: np.ndarray, s_cols: np.ndarray, q: np.ndarray, act: np.ndarray, h_idx: np.ndarray,
                 sgn: np.ndarray):
    """One evaluation of an active set in range-space form, with what the KKT check reads.

    ``w0`` (n_w,), ``cw0`` (n_rows,): the optimum its rows are solved against (unconstrained, or
    the base set's) and its rows ``C w0``; ``t_b`` (n_B,): the base rows' multipliers there
    (empty without a base set); ``h_cat`` = ``[lo | hi]``; the entry's ``S^-1`` (n, n), ``P^-1
    C_A'`` (n_w, n), ``S[:, A]`` (n_rows, n), ``q`` (n_B, n) and its rows ``act`` with their bound
    positions ``h_idx`` and signs ``sgn``. Returns ``(w, C w, lam, lam_b, worst multiplier sign,
    worst active-row residual, worst upper violation, worst lower violation)`` with ``lam = S^-1
    (C_A w0 - h_A)``, ``w = w0 - P^-1 C_A' lam``, ``lam_b = t_b - q lam``; a NaN anywhere makes the
    worst values NaN (the check then fails)."""
    n = act.shape[0]
    n_w, n_b = w0.shape[0], t_b.shape[0]
    r = np.empty(n)
    for a in range(n):
        r[a] = cw0[act[a]] - h_cat[h_idx[a]]
    lam = np.empty(n)
    for a in range(n):
        t = 0.0
        for b in range(n):
            t += s_inv[a, b] * r[b]
        lam[a] = t
    w = np.empty(n_w)
    for i in range(n_w):
        t = 0.0
        for a in range(n):
            t += pc_t[i, a] * lam[a]
        w[i] = w0[i] - t
    cw, worst_hi, worst_lo = _rows_checked(cw0, -1.0, s_cols, lam, h_cat)
    lam_b = np.empty(n_b)
    neg_d = -np.inf                                   # -(worst multiplier sign)
    for j in range(n_b):
        t = 0.0
        for a in range(n):
            t += q[j, a] * lam[a]
        lam_b[j] = t_b[j] - t
        neg_d = _sticky_max(neg_d, lam_b[j])           # base rows are lower bounds: lam_b <= 0
    slack = 0.0
    for a in range(n):
        neg_d = _sticky_max(neg_d, -(lam[a] * sgn[a]))
        slack = _sticky_max(slack, abs(cw[act[a]] - h_cat[h_idx[a]]))
    return w, cw, lam, lam_b, -neg_d, slack, worst_hi, worst_lo


@njit(cache=True, nogil=True, fastmath={"reassoc", "contract"})
def fixed_solve(grad: np.ndarray, h_cat: np.ndarray, p_inv: np.ndarray, f_var: np.ndarray, k_var: np.ndarray,
                n_r: int, act: np.ndarray, h_idx: np.ndarray, sgn: np.ndarray, s_inv: np.ndarray, c_rf: np.ndarray,
                m: np.ndarray, c_rk_t: np.ndarray, c_f: np.ndarray):
    """One evaluation of a free-variable active set (the maps of :func:`fixed_maps`), with what
    the KKT check reads: the rows ``act[:n_r]`` (bounds at ``h_idx``, signs ``sgn``) on the free
    variables ``f_var``, the variables ``k_var`` fixed at 0 (their bound rows ``act[n_r:]``, lower).

    ``w_F = -P_FF^-1 g_F`` moved by ``lam_R = S_R^-1 (C_RF w_F - h_R)`` to ``w_F - m lam_R``; the
    fixed variables' multipliers ``lam_K = -(g_K + C_RK' lam_R)`` (stationarity, ``P_KF = 0``).
    Returns ``(w_F, C w, [lam_R | lam_K], worst multiplier sign, worst active-row residual, worst
    upper violation, worst lower violation)``; a NaN anywhere makes the worst values NaN."""
    n_f, n_k, n_rows = f_var.shape[0], k_var.shape[0], c_f.shape[0]
    w = np.empty(n_f)
    for a in range(n_f):
        t = 0.0
        for b in range(n_f):
            t += p_inv[a, b] * grad[f_var[b]]
        w[a] = -t
    h_r = np.empty(n_r)
    r = np.empty(n_r)
    for i in range(n_r):
        h_r[i] = h_cat[h_idx[i]]
        t = 0.0
        for a in range(n_f):
            t += c_rf[i, a] * w[a]
        r[i] = t - h_r[i]
    lam = np.empty(n_r + n_k)
    for i in range(n_r):
        t = 0.0
        for j in range(n_r):
            t += s_inv[i, j] * r[j]
        lam[i] = t
    for a in range(n_f):
        t = 0.0
        for i in range(n_r):
            t += m[a, i] * lam[i]
        w[a] -= t
    neg_d = -np.inf                                   # -(worst multiplier sign)
    for i in range(n_r):
        neg_d = _sticky_max(neg_d, -(lam[i] * sgn[i]))
    for j in range(n_k):
        t = grad[k_var[j]]
        for i in range(n_r):
            t += c_rk_t[j, i] * lam[i]
        lam[n_r + j] = -t
        neg_d = _sticky_max(neg_d, -t)                 # fixed at their lower bound: lam_K <= 0
    cw, worst_hi, worst_lo = _rows_checked(np.zeros(n_rows), 1.0, c_f, w, h_cat)
    slack = 0.0
    for i in range(n_r):
        slack = _sticky_max(slack, abs(cw[act[i]] - h_r[i]))
    return w, cw, lam, -neg_d, slack, worst_hi, worst_lo
