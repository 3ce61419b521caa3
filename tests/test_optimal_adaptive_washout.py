"""Optimal and adaptive washout against independent checks: the LQ gains are optimal (a direct
closed-loop cost evaluation, perturbed gains cost more, and the Riccati cost x0'Px0 is what the
simulated closed loop costs), the adaptive gains move down the cost's numerical gradient, and
both stay inside every platform limit."""

import numpy as np
import pytest
import scipy.linalg

import hil.cueing
from hil.analysis.evaluation import evaluate
from hil.cueing.adaptive_washout import AdaptiveWashoutCueing, AdaptiveWashoutParams
from hil.cueing.optimal_washout import OptimalWashoutParams, channel_lq
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import manoeuvre


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def _closed_loop_cost(ch, k, x0):
    """int_0^inf x'Qx + u'Ru dt of x' = (A - BK) x from x0, u = -Kx: x0' X x0 with X the
    closed loop's observability Gramian of the cost (a Lyapunov equation, no Riccati equation:
    it evaluates any gain, optimal or not)."""
    acl = ch.a - ch.b @ k
    m = ch.q + k.T @ ch.r @ k
    x = scipy.linalg.solve_continuous_lyapunov(acl.T, -m)
    return float(x0 @ x @ x0)


@pytest.mark.parametrize("which", [0, 3])
def test_optimal_washout_gains_solve_the_lq_problem(which):
    ch = channel_lq(which, OptimalWashoutParams())
    rng = np.random.default_rng(which)
    # the Riccati residual is zero and the closed loop is stable
    res = ch.a.T @ ch.p + ch.p @ ch.a - ch.p @ ch.b @ np.linalg.solve(ch.r, ch.b.T @ ch.p) + ch.q
    assert np.abs(res).max() < 1e-6 * max(1.0, np.abs(ch.q).max())
    assert np.all(np.linalg.eigvals(ch.a - ch.b @ ch.k).real < 0)
    x0 = rng.normal(size=ch.a.shape[0])
    j_opt = _closed_loop_cost(ch, ch.k, x0)
    assert j_opt == pytest.approx(float(x0 @ ch.p @ x0), rel=1e-6)
    for _ in range(4):                     # any other stabilising gain costs more
        dk = rng.normal(size=ch.k.shape) * 0.05 * (np.abs(ch.k) + 1e-3)
        if np.all(np.linalg.eigvals(ch.a - ch.b @ (ch.k + dk)).real < 0):
            assert _closed_loop_cost(ch, ch.k + dk, x0) > j_opt


def test_optimal_washout_renders_sustained_acceleration_by_tilt_and_washes_back(platform):
    algo = hil.cueing.create("optimal_washout", {}, platform, 0.01)
    ev = evaluate(algo, manoeuvre("accel_step", 0.01), platform)
    assert ev.metrics["limit_violations"] == 0
    assert ev.poses[800, 4] > 0.02                           # nose up while the step lasts (3-9 s)
    assert abs(ev.poses[800, 0]) < 0.2 * np.abs(ev.poses[:, 0]).max() + 1e-3   # surge washed back


def test_adaptive_gradient_matches_finite_differences_and_descends(platform):
    algo = AdaptiveWashoutCueing(AdaptiveWashoutParams(), platform, 0.01)
    man = manoeuvre("lane_change", 0.01)
    for k in range(150):
        algo.step(man.motion(k))
    u = man.f_mps2[150] - np.array([0.0, 0.0, -9.81])
    w = man.omega_radps[150]
    tilt_force = np.array([9.81 * algo._tilt_rp[1], -9.81 * algo._tilt_rp[0], 0.0])
    grad = algo.cost_gradient(u, w, tilt_force)
    p = algo.ad_params

    def cost(gains):
        om = np.asarray(p.trans_omega_radps)
        d, e = 2 * p.trans_zeta * om, om * om
        # the state's first-order dependence on the gains is the sensitivity states
        dg = gains - algo.gains
        x, v = algo._x + dg[:3] * algo._s, algo._v + dg[:3] * algo._sd
        acc = gains[:3] * u - d * v - e * x
        jt = 0.5 * (p.delta_force * (u - acc - tilt_force) ** 2 + np.asarray(p.w_vel) * v ** 2
                    + np.asarray(p.w_pos) * x ** 2)
        c = np.asarray(p.rot_omega_radps)
        beta = algo._beta + dg[3:] * algo._sigma
        wp = gains[3:] * w - c * beta
        jr = 0.5 * (p.delta_rate * (w - wp) ** 2 + np.asarray(p.w_ang) * beta ** 2)
        return np.concatenate([jt, jr])

    eps = 1e-6
    for i in range(6):
        e_i = np.zeros(6)
        e_i[i] = eps
        fd = (cost(algo.gains + e_i)[i] - cost(algo.gains - e_i)[i]) / (2 * eps)
        assert grad[i] == pytest.approx(fd, rel=1e-5, abs=1e-9)
    # a small step against the gradient lowers every channel's cost
    step = -1e-3 * grad
    assert np.all(cost(algo.gains + step) <= cost(algo.gains) + 1e-15)


def test_adaptive_gains_move_against_the_gradient_without_leak(platform):
    params = AdaptiveWashoutParams(trans_leak_per_s=0.0, rot_leak_per_s=0.0)
    algo = AdaptiveWashoutCueing(params, platform, 0.01)
    man = manoeuvre("sine_steer", 0.01)
    moved = 0
    for k in range(300):
        before = algo.gains.copy()
        algo.step(man.motion(k))
        d = algo.gains - before
        inside = (before > 1e-12) & (before < 1.0 - 1e-12)
        nz = inside & (np.abs(algo.last_gradient) > 1e-12)
        assert np.all(np.sign(d[nz]) == -np.sign(algo.last_gradient[nz]))
        moved += int(np.any(nz))
    assert moved > 50


@pytest.mark.parametrize("name", ["optimal_washout", "adaptive_washout"])
def test_inside_every_limit_on_a_demanding_drive(platform, name):
    ev = evaluate(hil.cueing.create(name, {}, platform, 0.01), manoeuvre("braking", 0.01), platform)
    assert ev.metrics["limit_violations"] == 0


def test_unknown_key_names_the_table(platform):
    from hil.errors import ConfigError
    with pytest.raises(ConfigError, match="cueing.optimal_washout"):
        hil.cueing.create("optimal_washout", {"q_rat": [1, 1, 1, 1]}, platform, 0.01)


def test_adaptive_washout_overflow_fails_the_step_not_the_setpoint(platform):
    """A finite but absurd input (1e308 m/s^2) overflows the adaptive washout's gradient into a
    pose that is not a number: no point towards it fits the legs, so the step raises a
    CueingError naming the algorithm (a NaN pose is never a setpoint), and the bench's plan of
    that step is a failed one, on which the platform holds."""
    from hil.bench.cueing_process import compute_plan
    from hil.cueing.base import VehicleMotion
    from hil.errors import CueingError

    algo = AdaptiveWashoutCueing(AdaptiveWashoutParams(), platform, 0.01)
    huge = VehicleMotion(np.array([1e308, -1e308, -9.81]), np.array([1e308, 0.0, 0.0]))
    assert np.all(np.isfinite(algo.step(huge).pose))
    with pytest.raises(CueingError, match=r"adaptive_washout: no step towards the pose \[nan, .* fits the legs"):
        algo.step(huge)
    plan = compute_plan(algo, platform, huge)
    assert (plan.kind, plan.status) == ("exception", "fallback:exception")
