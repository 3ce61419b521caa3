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


def _assert_optimal(qp, vectors, z, z_ref, name):
    """``z`` satisfies the QP's constraints and its objective is the reference optimum's (the
    cost is flat in some directions: equal objectives, not equal states, are what optimality means)."""
    c, b, h_l, h_u = vectors
    np.testing.assert_allclose(qp.A @ z, b, atol=1e-9)
    gz = qp.G @ z
    assert np.all(gz >= h_l - 1e-8) and np.all(gz <= h_u + 1e-8), name
    assert np.all(z >= qp.x_l - 1e-8) and np.all(z <= qp.x_u + 1e-8), name
    f, f_ref = Q.objective(qp, z, c), Q.objective(qp, z_ref, c)
    assert abs(f - f_ref) <= 1e-8 * max(1.0, abs(f_ref)), (name, f, f_ref)
    # the input weights (1e-3) make the cost only weakly convex in the inputs: an objective equal
    # to 1e-8 relative bounds the first move to ~1e-3 (m/s^2, rad/s), far below any threshold
    np.testing.assert_allclose(Q.input_plan(qp, z)[0], Q.input_plan(qp, z_ref)[0], atol=1e-3)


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
def test_base_set_elimination_gives_the_same_solutions_as_the_full_schur_complement(platform):
    """The reduced path (slack bounds eliminated beforehand) and the full Schur complement of the
    same active sets give the same optimum, with and without slacks at work (a hard push into the
    soft limits frees some of them)."""
    mpc = create({"grid": SMALL_GRID, "hot_start": False}, platform, 0.01)
    seen_free_slack = False
    for k in range(90):
        f = (6.0, -5.5, -G - 4.0 * (k < 40))
        mpc.step(VehicleMotion(np.array(f), np.array([0.4, -0.3, 0.8])))
        if k % 10:
            continue
        for sub in mpc.subproblems:
            reduced, full = ActiveSetQp(sub.qp), ActiveSetQp(sub.qp)
            full._base = None
            for hot in (reduced, full):
                hot.learn(sub.solver.result)
            z_r, z_f = reduced.solve(*sub.last_data), full.solve(*sub.last_data)
            assert (z_r is None) == (z_f is None), sub.group.name
            if z_r is not None:
                np.testing.assert_allclose(z_r, z_f, atol=1e-8)
                seen_free_slack |= bool(np.any(z_r[reduced.n_x + reduced.n_u:] > 1e-6))
    assert seen_free_slack


def test_schur_inverse_falls_back_to_the_cholesky_factor(monkeypatch):
    """An LU inverse that meets an exact zero pivot (it raised out of the MPC on two suite drives)
    is replaced by the inverse from the Cholesky factor, never an exception."""
    rng = np.random.default_rng(3)
    m = rng.normal(size=(6, 6))
    s_a = m @ m.T + 6 * np.eye(6)
    ref = np.linalg.inv(s_a)

    def singular(_a, *args, **kwargs):
        raise np.linalg.LinAlgError("Singular matrix")

    monkeypatch.setattr(np.linalg, "inv", singular)
    np.testing.assert_allclose(ActiveSetQp._chol_inv(s_a), ref, rtol=1e-10, atol=1e-12)
