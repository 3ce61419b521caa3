"""Active-set hot start of the MPC's group QPs: its step vectors are the QP's, every solution it
accepts is the QP's optimum (checked against a tight PIQP solve), a wrong guess is never accepted,
and the MPC with the hot start drives the platform as the PIQP-only MPC does."""

import numpy as np
import piqp
import pytest

from hil.scenario import manoeuvres
from hil.cueing import mpc_qp as Q
from hil.cueing.base import VehicleMotion
from hil.cueing.mpc import MpcParams, create, new_solver
from hil.cueing.mpc_active import ActiveSetQp
from hil.cueing.mpc_factor import (factor_rows, fixed_maps, fixed_solve, independent_rows, prefer, preferred_first,
                                   spd_inverse)
from hil.platform.kinematics import load_platform

G = 9.81
SMALL_GRID = ((10, 0.01), (5, 0.05), (6, 0.2))


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def _drive(mpc, n, f=(-4.0, 3.0, -G), w=(0.0, 0.0, 0.3)):
    for _ in range(n):
        spt = mpc.step(VehicleMotion(np.array(f), np.array(w)))
    return spt


def _tight_piqp(qp, vectors):
    s = new_solver(MpcParams(eps_abs=1e-11, eps_rel=1e-12, max_iter=500, check_duality_gap=True))
    c, b, h_l, h_u = vectors
    s.setup(qp.P, c, qp.A, b, qp.G, h_l, h_u, qp.x_l, qp.x_u)
    assert s.solve() == piqp.PIQP_SOLVED
    return np.array(s.result.x)


def _assert_optimal(qp, vectors, z, z_ref, name, tol=1e-8):
    """``z`` satisfies the QP's constraints and its objective is the reference optimum's (the
    cost is flat in some directions: equal objectives, not equal states, are what optimality means),
    both to ``tol`` (absolute on the rows, relative on the objective)."""
    c, b, h_l, h_u = vectors
    np.testing.assert_allclose(qp.A @ z, b, atol=1e-9)
    gz = qp.G @ z
    assert np.all(gz >= h_l - tol) and np.all(gz <= h_u + tol), name
    assert np.all(z >= qp.x_l - tol) and np.all(z <= qp.x_u + tol), name
    f, f_ref = Q.objective(qp, z, c), Q.objective(qp, z_ref, c)
    assert abs(f - f_ref) <= tol * max(1.0, abs(f_ref)), (name, f, f_ref)
    # the input weights (1e-3) make the cost only weakly convex in the inputs: an objective equal
    # to 1e-8 relative bounds the first move to ~1e-3 (m/s^2, rad/s), far below any threshold
    # (the bound grows with the square root of the objective's tolerance)
    np.testing.assert_allclose(Q.input_plan(qp, z)[0], Q.input_plan(qp, z_ref)[0], atol=1e-3 * np.sqrt(tol / 1e-8))


def test_step_vectors_are_the_condensed_qp_vectors(platform):
    """The probed affine map from a step's data to (gradient, row bounds) equals condensing the
    vectors qp_vectors builds for PIQP, for arbitrary data."""
    mpc = create({"grid": SMALL_GRID}, platform, 0.01)
    rng = np.random.default_rng(3)
    for sub in mpc.subproblems:
        hot, qp = sub.hot, sub.qp
        n, m = qp.n_stages, qp.leg_rows_hi.shape[1]
        for _ in range(3):
            x0 = rng.normal(size=qp.nx)
            y = rng.normal(size=(n, qp.cq_blocks.shape[2]))
            u = rng.normal(size=qp.nu)
            lo, hi = -rng.uniform(0.1, 0.3, (n, m)), rng.uniform(0.1, 0.3, (n, m))
            c, b, h_l, h_u = Q.qp_vectors(qp, x0, y, u, lo, hi)
            want = hot.condensed(c, b[:qp.nx], h_l, h_u)
            got = hot.vectors(x0, y, u, lo, hi)
            # the gradient passes through P^-1 and back (round-off), the bounds are exact maps
            np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9 * np.abs(want[0]).max())
            for g_, w_ in zip(got[1:], want[1:]):
                np.testing.assert_allclose(g_, w_, rtol=1e-12, atol=1e-12)


def test_condensed_qp_has_the_same_objective_and_constraints(platform):
    """z = Z w + L x0 maps a feasible w to a z satisfying the dynamics, the rows of G and the
    bounds exactly as the condensed rows say."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    _drive(mpc, 40)
    for sub in mpc.subproblems:
        qp = sub.qp
        hot = ActiveSetQp(qp)
        c, b, h_l, h_u = sub.last_vectors
        z = sub.last_z
        w = z[hot.n_x:]
        _, lo, hi = hot.condensed(c, b[:qp.nx], h_l, h_u)
        rows = hot._c @ w
        z_rows = np.concatenate([qp.G @ z, z[hot._rows1], w])
        np.testing.assert_allclose(rows - lo, z_rows - np.concatenate([h_l, qp.x_l[hot._rows1], qp.x_l[hot.n_x:]]),
                                   atol=1e-8)          # rounding of the long condensed products
        np.testing.assert_allclose(qp.A @ z, b, atol=1e-9)


def test_accepted_solutions_are_the_optimum(platform):
    """Over a drive with active limits (sustained braking and turning: tilt-rate, soft box and
    leg rows active), every QP the hot start solves equals a tight PIQP solve of the same QP."""
    mpc = create({"grid": SMALL_GRID}, platform, 0.01)
    hits = 0
    active = 0
    for k in range(120):
        f = (-4.0 if k < 80 else 2.0, 3.0 * np.sin(0.05 * k), -G)
        mpc.step(VehicleMotion(np.array(f), np.array([0.0, 0.0, 0.3])))
        if k % 7:
            continue
        for sub in mpc.subproblems:
            if sub.last_solver != "hot":
                continue
            hits += 1
            active += int(np.count_nonzero(sub.hot.act[:sub.hot.n_rows - sub.hot.n_w - sub.hot.n_u]))
            z_ref = _tight_piqp(sub.qp, sub.last_vectors)
            _assert_optimal(sub.qp, sub.last_vectors, sub.last_z, z_ref, sub.group.name)
    assert hits >= 30 and active > 0          # the check saw hot solutions with active rows


def test_a_wrong_guess_is_never_accepted(platform):
    """With active constraints at the optimum, the guess 'nothing active' fails the optimality
    check when no active-set step is allowed; allowing steps, what it returns is the optimum."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    _drive(mpc, 60)
    sub = mpc.subproblems[0]                  # longitudinal: braking at the felt-rate bound
    qp = sub.qp
    hot = ActiveSetQp(qp, max_changes=0)
    hot.learn(sub.solver.result)
    assert np.count_nonzero(hot.act) > 0
    data = sub.last_data
    hot.act[:] = 0
    assert hot.solve(*data) is None and hot.stats.misses == 1
    hot.max_changes = 20
    hot.act[:] = 0
    z = hot.solve(*data)
    if z is not None:
        _assert_optimal(qp, sub.last_vectors, z, _tight_piqp(qp, sub.last_vectors), "longitudinal")


@pytest.mark.slow   # many QPs
def test_learned_active_set_solves_the_same_qp_at_once(platform):
    """PIQP's duals name the active set: re-solving the same QP from it takes at most a step or
    two (PIQP's tolerance can leave a weakly active constraint misclassified)."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    _drive(mpc, 30, f=(-2.0, 1.0, -G), w=(0.0, 0.0, 0.1))
    for sub in mpc.subproblems:
        hot = ActiveSetQp(sub.qp, max_changes=2)
        assert hot.solve(*sub.last_data) is None          # no guess yet: a miss
        hot.learn(sub.solver.result)
        z = hot.solve(*sub.last_data)
        assert z is not None and hot.last_changes <= 2, sub.group.name
        _assert_optimal(sub.qp, sub.last_vectors, z, _tight_piqp(sub.qp, sub.last_vectors), sub.group.name)


@pytest.mark.slow   # many QPs
def test_mpc_with_hot_start_drives_as_the_piqp_only_mpc(platform):
    """Same setpoints (to PIQP's tolerance) on a lane change, nearly every QP solved hot, and
    identical results when repeated (deterministic, cache included)."""
    man = manoeuvres.manoeuvre("lane_change", 0.01)
    runs = {}
    for name, hot in (("hot", True), ("piqp", False), ("hot2", True)):
        mpc = create({"hot_start": hot}, platform, 0.01)
        poses = []
        for k in range(0, 500):
            spt = mpc.step(VehicleMotion(man.f_mps2[k], man.omega_radps[k]))
            assert spt.status == "ok"
            poses.append(spt.pose)
        runs[name] = np.array(poses)
        if hot:
            assert mpc.solver_counts["hot"] >= 0.95 * sum(mpc.solver_counts.values())
        else:
            assert set(mpc.solver_counts) == {"piqp"}
    np.testing.assert_allclose(runs["hot"], runs["piqp"], atol=1e-3)
    assert np.array_equal(runs["hot"], runs["hot2"])


@pytest.mark.slow   # many QPs
def test_base_set_elimination_gives_the_optimum_with_and_without_free_slacks(platform):
    """The base-set paths (every slack at its bound: the reduced Schur complement; some slacks
    free: the QP of the free variables with the others fixed) give the optimum of a tight PIQP
    solve, with and without slacks at work (a hard push into the soft limits frees some of them),
    and are never less accurate than the full Schur complement of the same active sets. The push
    holds inputs at their limits with slacks at 1e5 weight in the same solve, so the condensed
    range-space form's rounding reaches ~1e-6 here (m/s^2 on a limit of 5.3 m/s^2; the hard node-1
    limits sit 1e-4 inside the envelope): the tolerance of this check."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    seen_free_slack = seen_full = False
    for k in range(90):
        f = (6.0, -5.5, -G - 4.0 * (k < 40))
        mpc.step(VehicleMotion(np.array(f), np.array([0.4, -0.3, 0.8])))
        if k % 10:
            continue
        for sub in mpc.subproblems:
            based, full = ActiveSetQp(sub.qp), ActiveSetQp(sub.qp)
            full._base = None
            for hot in (based, full):
                hot.learn(sub.solver.result)
            z_b, z_f = based.solve(*sub.last_data), full.solve(*sub.last_data)
            if z_b is None:
                continue
            z_ref = _tight_piqp(sub.qp, sub.last_vectors)
            _assert_optimal(sub.qp, sub.last_vectors, z_b, z_ref, sub.group.name, tol=1e-6)
            seen_free_slack |= bool(np.any(z_b[based.n_x + based.n_u:] > 1e-6))
            if z_f is not None:
                seen_full = True
                c = sub.last_vectors[0]
                f_b, f_f, f_ref = (Q.objective(sub.qp, z, c) for z in (z_b, z_f, z_ref))
                assert abs(f_b - f_ref) <= abs(f_f - f_ref) + 1e-8 * max(1.0, abs(f_ref)), sub.group.name
    assert seen_free_slack and seen_full


def test_free_slacks_are_solved_on_the_free_variables(platform):
    """An active set that frees some slacks (the others at their bound 0) is solved as the QP of
    the inputs and the free slacks: its solution satisfies the QP's KKT conditions (optimum of a
    tight PIQP solve) and its fixed slacks are exactly 0."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    for _ in range(25):
        mpc.step(VehicleMotion(np.array([6.0, -5.5, -G - 4.0]), np.array([0.4, -0.3, 0.8])))
    checked = 0
    for sub in mpc.subproblems:
        hot = ActiveSetQp(sub.qp)
        hot.learn(sub.solver.result)
        z = hot.solve(*sub.last_data)
        if z is None:
            continue
        e = hot._entry(hot.act)
        if not e.fixed:
            continue
        checked += 1
        assert np.all(z[hot.n_x + e.k_var] == 0.0)
        assert np.any(z[hot.n_x + e.f_var[e.f_var >= hot.n_u]] > 1e-6)     # a free slack at work
        _assert_optimal(sub.qp, sub.last_vectors, z, _tight_piqp(sub.qp, sub.last_vectors), sub.group.name)
    assert checked >= 1


def test_compiled_spd_inverse_against_lapack_and_its_rejections():
    """The compiled inverse of a new active set's Schur complement equals LAPACK's for symmetric
    positive definite matrices (small and ~70 rows, ill-conditioned too), and rejects what the
    hot start must not factorise: an indefinite matrix, dependent rows (singular), and a nearly
    dependent set below the pivot ratio."""
    rng = np.random.default_rng(3)
    for n in (1, 6, 33, 70):
        m = rng.normal(size=(n, n))
        s_a = m @ m.T + n * np.eye(n)
        out = np.empty((n, n))
        assert spd_inverse(s_a, out)
        np.testing.assert_allclose(out, np.linalg.inv(s_a), rtol=1e-10, atol=1e-12)
    q, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    s_ill = q @ np.diag(np.logspace(0, -10, 8)) @ q.T             # condition 1e10, still accepted
    out = np.empty((8, 8))
    assert spd_inverse(s_ill, out)
    np.testing.assert_allclose(out @ s_ill, np.eye(8), atol=1e-5)
    v = rng.normal(size=(4, 2))
    for bad in (np.diag([1.0, -1.0, 2.0]), v @ v.T, np.diag([1.0, 1e-15])):
        assert not spd_inverse(bad, np.empty(bad.shape))
    # the gathers: rows of a Schur complement and the columns the solves read
    m = rng.normal(size=(9, 9))
    s_full = m @ m.T + 9 * np.eye(9)
    pc_t, extra = rng.normal(size=(5, 9)), rng.normal(size=(3, 9))
    rows = np.array([7, 2, 4])
    ok, inv, pc, sc, ex = factor_rows(s_full, pc_t, extra, rows)
    assert ok
    np.testing.assert_allclose(inv, np.linalg.inv(s_full[np.ix_(rows, rows)]), rtol=1e-10)
    assert np.array_equal(pc, pc_t[:, rows]) and np.array_equal(sc, s_full[:, rows]) and np.array_equal(ex, extra[:, rows])


def test_independent_rows_keep_a_basis_and_leave_out_the_dependent_ones():
    """Of rows with duplicates and combinations among them (a degenerate vertex), the kept ones
    are the first independent rows in their order: as many as the rank, full rank, and every row
    left out is a combination of the kept ones; an independent set is kept whole."""
    rng = np.random.default_rng(5)
    n_w = 12
    base = rng.normal(size=(6, n_w))
    c = np.vstack([base[0], base[1], base[0], base[2], base[1] - 2.0 * base[2], base[3], -base[3], base[4]])
    m = rng.normal(size=(n_w, n_w))
    p_inv = np.linalg.inv(m @ m.T + n_w * np.eye(n_w))
    s_full = c @ p_inv @ c.T
    rows = np.arange(len(c))
    kept = independent_rows(s_full, rows)
    assert list(kept) == [0, 1, 3, 5, 7]
    assert np.linalg.matrix_rank(c) == len(kept) == np.linalg.matrix_rank(c[kept])
    assert spd_inverse(s_full[np.ix_(kept, kept)], np.empty((len(kept), len(kept))))
    indep = np.array([7, 3, 0])
    assert list(independent_rows(s_full, indep)) == [7, 3, 0]


def test_independent_rows_leave_out_a_row_dependent_to_round_off_so_the_kept_set_factorises():
    """A projected Schur complement carries absolute round-off of 1e-13..1e-12 of its largest entries
    (1e-10 asymmetry on a 190-diagonal on the bench's double lane change): a row that is a
    combination of others at a large scale then has a pivot of that noise, a little positive.
    It is left out (relative to its own diagonal, and to the set's largest), and the kept rows are
    a set :func:`spd_inverse` accepts; the same set without the noise keeps the same rows."""
    rng = np.random.default_rng(7)
    n_w = 10
    base = rng.normal(size=(4, n_w))
    c = np.vstack([1e-2 * base[0], base[1], 10.0 * base[2], 10.0 * (base[1] + base[2]), base[3]])
    m = rng.normal(size=(n_w, n_w))
    s_full = c @ np.linalg.inv(m @ m.T + n_w * np.eye(n_w)) @ c.T
    noise = rng.normal(size=s_full.shape) * 1e-13 * np.abs(s_full).max()
    noisy = s_full + 0.5 * (noise + noise.T)
    rows = np.arange(len(c))
    for s in (s_full, noisy):
        kept = independent_rows(s, rows)
        assert list(kept) == [0, 1, 2, 4]
        assert spd_inverse(s[np.ix_(kept, kept)], np.empty((len(kept), len(kept))))


def test_a_dependent_row_the_solution_violates_is_kept_first_in_the_next_basis():
    """Two copies of one constraint row with different bounds (a degenerate vertex: the tighter
    one left out of the basis as dependent, so the solution sits on the looser bound and crosses
    the tighter one). The active-set step cannot add it (it is active already); preferred_first
    names it, and the basis with it first keeps it and leaves the looser copy out."""
    rng = np.random.default_rng(8)
    n_w = 6
    r = rng.normal(size=n_w)
    c = np.vstack([rng.normal(size=n_w), r, r, rng.normal(size=n_w)])
    s_full = c @ c.T
    act = np.array([1, 1, 1, 0], np.int8)
    kept = independent_rows(s_full, np.flatnonzero(act))
    assert list(kept) == [0, 1]                         # the copy (row 2) left out
    cw = np.array([0.0, 1.0, 1.0, 0.0])                 # on row 1's bound 1.0, above row 2's 0.5
    lo, hi = np.full(4, -5.0), np.array([0.0, 1.0, 0.5, 5.0])
    first = preferred_first(act, cw, lo, hi, kept, 1e-9)
    assert list(first) == [2]
    assert list(preferred_first(act, cw, lo, np.array([0.0, 1.0, 1.0, 5.0]), kept, 1e-9)) == []
    order = prefer(np.flatnonzero(act), first)
    assert list(order) == [2, 0, 1]
    assert list(independent_rows(s_full, order)) == [2, 0]


def test_fixed_maps_of_dependent_rows_are_the_maps_of_their_independent_rows():
    """A free-variable active set with a duplicated row: the maps are those of the set without
    the duplicate, and ``kept`` names the rows they belong to."""
    rng = np.random.default_rng(6)
    n_u, n_s = 5, 3
    m = rng.normal(size=(n_u, n_u))
    p_uu_inv = np.linalg.inv(m @ m.T + n_u * np.eye(n_u))
    slack_diag = rng.uniform(1.0, 3.0, n_s)
    c = rng.normal(size=(7, n_u + n_s))
    c[4] = c[1]                                # row 4 repeats row 1
    f_var, k_var = np.array([0, 1, 2, 3, 4, 6]), np.array([5, 7])
    ok, *maps, kept = fixed_maps(p_uu_inv, slack_diag, c, f_var, np.array([1, 2, 4]), k_var)
    assert ok and list(kept) == [0, 1]
    ok2, *maps2, kept2 = fixed_maps(p_uu_inv, slack_diag, c, f_var, np.array([1, 2]), k_var)
    assert ok2 and list(kept2) == [0, 1]
    for a, b in zip(maps, maps2):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    # the maps themselves: P_FF^-1, C[:, F], C_RF, P_FF^-1 C_RF', S_R^-1, C_RK'
    p_ff_inv = np.zeros((6, 6))
    p_ff_inv[:5, :5] = p_uu_inv
    p_ff_inv[5, 5] = 1.0 / slack_diag[1]
    c_rf = c[np.ix_([1, 2], f_var)]
    expected = (p_ff_inv, c[:, f_var], c_rf, p_ff_inv @ c_rf.T, np.linalg.inv(c_rf @ p_ff_inv @ c_rf.T),
                c[np.ix_([1, 2], k_var)].T)
    for a, b in zip(maps2, expected):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


def test_compiled_fixed_solve_is_the_kkt_point_of_the_free_variables_and_nan_fails_it():
    """The free-variable solve: stationary on the free variables, the active rows at their
    bounds, the fixed variables' multipliers from stationarity; a NaN in the data makes every
    worst value NaN, so the hot start's check fails."""
    rng = np.random.default_rng(8)
    n_u, n_s, n_rows = 4, 3, 9
    m = rng.normal(size=(n_u, n_u))
    p_c = np.zeros((n_u + n_s, n_u + n_s))
    p_c[:n_u, :n_u] = m @ m.T + n_u * np.eye(n_u)
    slack_diag = rng.uniform(1.0, 2.0, n_s)
    p_c[n_u:, n_u:] = np.diag(slack_diag)
    c = rng.normal(size=(n_rows, n_u + n_s))
    f_var, k_var, rows = np.array([0, 1, 2, 3, 5]), np.array([4, 6]), np.array([2, 7])
    ok, p_inv, c_f, c_rf, mm, s_inv, c_rk_t, kept = fixed_maps(np.linalg.inv(p_c[:n_u, :n_u]), slack_diag, c, f_var,
                                                               rows, k_var)
    assert ok
    grad, lo, hi = rng.normal(size=n_u + n_s), -np.ones(n_rows), np.ones(n_rows)
    h_cat = np.concatenate([lo, hi])
    act, sgn = rows, np.array([1.0, -1.0])                  # row 2 at its upper bound, row 7 at its lower
    h_idx = np.array([2 + n_rows, 7])
    w_f, cw, lam, worst_d, slack, worst_hi, worst_lo = fixed_solve(grad, h_cat, p_inv, f_var, k_var, 2, act, h_idx, sgn,
                                                                   s_inv, c_rf, mm, c_rk_t, c_f)
    w = np.zeros(n_u + n_s)
    w[f_var] = w_f
    lam_rows = np.zeros(n_rows)
    lam_rows[rows] = lam[:2]
    # stationarity of the whole QP: P w + g + C' lam_rows + (bound multipliers on K) = 0
    resid = p_c @ w + grad + c.T @ lam_rows
    np.testing.assert_allclose(resid[f_var], 0.0, atol=1e-12)
    np.testing.assert_allclose(resid[k_var] + lam[2:], 0.0, atol=1e-12)    # and the bound rows of K
    np.testing.assert_allclose(cw, c @ w, atol=1e-12)
    np.testing.assert_allclose(cw[rows], [hi[2], lo[7]], atol=1e-12)
    assert slack < 1e-12
    assert worst_d == pytest.approx(min(lam[0], -lam[1], -lam[2], -lam[3]))
    assert worst_hi == pytest.approx(max(cw - hi)) and worst_lo == pytest.approx(max(lo - cw))
    grad[0] = np.nan
    out = fixed_solve(grad, h_cat, p_inv, f_var, k_var, 2, act, h_idx, sgn, s_inv, c_rf, mm, c_rk_t, c_f)
    assert all(np.isnan(v) for v in out[3:])


def test_a_degenerate_vertex_is_solved_hot_and_is_the_optimum(platform):
    """Over a lane change the yaw and lateral groups meet degenerate vertices (dependent active
    rows: a rate input at its bound whose total-rate row is the same row). Each one the hot start
    accepts, with the dependent rows left out of its factorisation, is the optimum of a tight
    PIQP solve; before such sets were handed to PIQP."""
    man = manoeuvres.manoeuvre("lane_change", 0.01)
    mpc = create({}, platform, 0.01)
    checked = 0
    sets = set()
    for k in range(420):
        mpc.step(VehicleMotion(man.f_mps2[k], man.omega_radps[k]))
        for sub in mpc.subproblems:
            hot = sub.hot
            if sub.last_solver != "hot" or hot is None:
                continue
            e = hot._entry(hot.act, hot._first)           # the accepted set on its basis (cached)
            if len(e.act) == np.count_nonzero(hot.act):
                continue
            checked += 1
            sets.add((sub.group.name, hot.act.tobytes(), hot._first.tobytes()))
            _assert_optimal(sub.qp, sub.last_vectors, sub.last_z, _tight_piqp(sub.qp, sub.last_vectors),
                            sub.group.name)
    assert checked >= 10
    # each accepted degenerate set was factorised on its independent rows (at least once: the cache)
    assert sum(s.hot.stats.degenerate for s in mpc.subproblems) >= len(sets)


@pytest.fixture(scope="module")
def weak_heavy(tmp_path_factory):
    """The rigid-body platform with the heavy off-centre payload on a weak motor: the MPC's
    force rows bind."""
    from hil import REPO_ROOT
    from hil.platform.kinematics import DEFAULT_PLATFORM

    f = tmp_path_factory.mktemp("weak") / "weak.toml"
    f.write_text(DEFAULT_PLATFORM.read_text().replace("motor_torque_peak_Nm = 37.8", "motor_torque_peak_Nm = 14.0"))
    return load_platform(f, model="rigid_body", payload=REPO_ROOT / "configs/platform/payload_heavy_offcentre.toml")


@pytest.fixture(scope="module")
def force_mpc(weak_heavy):
    return create({"grid": SMALL_GRID}, weak_heavy, 0.01)


def test_hot_start_maps_the_force_rows_bounds(force_mpc):
    """With the actuator-force rows: the probed map takes the force bounds (and stage 0's shift by
    the applied input) as ``qp_vectors`` does."""
    mpc = force_mpc
    rng = np.random.default_rng(5)
    sub = mpc.subproblems[0]
    qp, hot = sub.qp, sub.hot
    n, m, mf = qp.n_stages, qp.leg_rows_hi.shape[1], qp.force_rows_hi.shape[1]
    assert mf > 0
    x0, y, u = rng.normal(size=qp.nx), rng.normal(size=(n, qp.cq_blocks.shape[2])), rng.normal(size=qp.nu)
    lo, hi = -rng.uniform(0.1, 0.3, (n, m)), rng.uniform(0.1, 0.3, (n, m))
    f_lo, f_hi = -rng.uniform(0.1, 0.3, (n, mf)), rng.uniform(0.1, 0.3, (n, mf))
    c, b, h_l, h_u = Q.qp_vectors(qp, x0, y, u, lo, hi, force_lo=f_lo, force_hi=f_hi)
    want = hot.condensed(c, b[:qp.nx], h_l, h_u)
    got = hot.vectors(x0, y, u, lo, hi, force_lo=f_lo, force_hi=f_hi)
    np.testing.assert_allclose(got[0], want[0], rtol=1e-9, atol=1e-9 * np.abs(want[0]).max())
    for g_, w_ in zip(got[1:], want[1:]):
        np.testing.assert_allclose(g_, w_, rtol=1e-12, atol=1e-12)


@pytest.mark.slow
def test_hot_start_with_binding_force_rows_accepts_only_the_optimum(force_mpc):
    """Every hot solution over a hard braking turn whose force rows bind is the optimum of a
    tight PIQP solve."""
    mpc = force_mpc
    mpc.reset()
    hits = binding = 0
    for k in range(100):
        f = (-5.0 if k < 70 else 3.0, 4.0 * np.sin(0.06 * k), -G)
        mpc.step(VehicleMotion(np.array(f), np.array([0.0, 0.0, 0.3])))
        for sub in mpc.subproblems:
            c, b, h_l, h_u = sub.last_vectors
            gz = sub.qp.G @ sub.last_z
            rows = np.concatenate([sub.qp.force_rows_hi.ravel(), sub.qp.force_rows_lo.ravel()])
            binding += int(np.any(np.minimum(h_u[rows] - gz[rows], gz[rows] - h_l[rows]) < 1e-7))
            if k % 5 or sub.last_solver != "hot":
                continue
            hits += 1
            _assert_optimal(sub.qp, sub.last_vectors, sub.last_z, _tight_piqp(sub.qp, sub.last_vectors), sub.group.name)
    assert hits >= 20 and binding > 0
