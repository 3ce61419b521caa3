"""The receding bound (hil.cueing.receding_bound): the bound's own QP over a moving window.

A window covering the whole drive is the bound; a shorter window with the drive's own future
is never better than the bound (it solves the same problem with less of the future); with the
``oracle`` prediction it is the true-future rung; and every rung keeps every limit. Scored by the
offline evaluation every algorithm goes through."""

import numpy as np
import pytest

from hil.analysis.evaluation import evaluate
from hil.cueing import mpc_model as M
from hil.cueing.bound import BoundPlayback, solve_bound
from hil.cueing.receding_bound import RecedingBound
from hil.errors import CueingError
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import Manoeuvre, manoeuvre

DT = 0.01


def _short(name: str, t_end_s: float, t_start_s: float = 1.5) -> Manoeuvre:
    """``t_start_s .. t_end_s`` of a synthetic manoeuvre (at rest before 2 s), time from 0."""
    m = manoeuvre(name, DT)
    s = slice(int(round(t_start_s / DT)), int(round(t_end_s / DT)))
    return Manoeuvre(m.name, m.t_s[s] - m.t_s[s.start], m.f_mps2[s], m.omega_radps[s], m.euler_rad[s],
                     m.velocity_mps[s], None if m.road_wheel_angle_rad is None else m.road_wheel_angle_rad[s])


@pytest.fixture(scope="module")
def platform():
    return load_platform()


@pytest.fixture(scope="module")
def lane_change(platform):
    """2.5 s of a lane change (its first half-wave and the reversal) and its bound."""
    man = _short("lane_change", 4.0)
    # eight passes: the reweighting and the successive linearisation converged to ~0.2 % (four,
    # the default, stop 2 % above the optimum on this drive)
    res = solve_bound(man.f_mps2, man.omega_radps, DT, platform, reweight_passes=8)
    ev = evaluate(BoundPlayback(res, DT), man, platform)
    assert ev.metrics["limit_violations"] == 0
    return man, res, ev.metrics["score"]


def _receding(man, res, platform, **kw):
    algo = RecedingBound(man.f_mps2, man.omega_radps, platform, DT, res.channel_weights, **kw)
    return algo, evaluate(algo, man, platform).metrics


@pytest.mark.slow
def test_a_window_over_the_whole_drive_is_the_bound(platform, lane_change):
    man, res, bound = lane_change
    algo, m = _receding(man, res, platform, window_s=(len(man) - 1) * DT, solve_every=len(man))
    assert algo.solves >= 1 and m["limit_violations"] == 0
    # the bound's own cost (its last IRLS weights) from the same start: the same plan, up to the
    # bound's convergence (the receding QP does not reweight)
    assert m["score"] == pytest.approx(bound, rel=0.01)


@pytest.mark.slow
def test_a_short_window_with_the_true_future_is_never_better_than_the_bound(platform, lane_change):
    man, res, bound = lane_change
    algo, m = _receding(man, res, platform, window_s=1.0, solve_every=10, future="true")
    assert m["limit_violations"] == 0
    assert set(algo.status_counts) == {"ok"}
    assert m["score"] >= bound * (1 - 0.01)          # optimality, within the convergence above


@pytest.mark.slow
def test_the_oracle_prediction_is_the_true_future_and_decay_costs(platform, lane_change):
    man, res, bound = lane_change
    _, true = _receding(man, res, platform, window_s=1.0, solve_every=10, future="true")
    _, oracle = _receding(man, res, platform, window_s=1.0, solve_every=10, future="oracle")
    _, decay = _receding(man, res, platform, window_s=1.0, solve_every=10, future="decay")
    assert oracle["score"] == pytest.approx(true["score"], rel=1e-6)
    assert decay["score"] > true["score"]            # a predicted future is worth less than the true one
    assert true["limit_violations"] == oracle["limit_violations"] == decay["limit_violations"] == 0


def test_the_oracle_reference_reproduces_the_true_future_outputs(platform):
    """Quick form of the rung equality: the first plan from the ``oracle`` prediction through the
    reference model kept on the past motion is the plan from the drive's own felt signal."""
    man = _short("sine_steer", 3.0, t_start_s=1.9)      # the vehicle turns from 0.1 s on
    w = np.array([1.0, 1.0, 1.0, 20.0, 20.0, 20.0])
    plans = {}
    for future in ("true", "oracle"):
        algo = RecedingBound(man.f_mps2, man.omega_radps, platform, DT, w, window_s=0.2, future=future,
                             solve_every=5)
        motions = [man.motion(k) for k in range(len(man))]
        for k in range(25):
            algo.step(motions[k], motions[k + 1:k + 22])
        plans[future] = algo.x.copy()
    assert np.abs(plans["true"][np.r_[M.POS, M.ANG]]).max() > 1e-3           # the platform moved
    # the same QP data to rounding; PIQP's iterates then agree to its tolerance (1e-7)
    assert np.abs(plans["true"] - plans["oracle"]).max() < 1e-6


def test_bad_arguments_are_named(platform):
    man = _short("lane_change", 2.5)
    w = np.ones(6)
    with pytest.raises(CueingError, match="future"):
        RecedingBound(man.f_mps2, man.omega_radps, platform, DT, w, window_s=1.0, future="road")
    with pytest.raises(CueingError, match="window_s"):
        RecedingBound(man.f_mps2, man.omega_radps, platform, DT, w, window_s=0.005)
    with pytest.raises(CueingError, match="channel_costs"):
        RecedingBound(man.f_mps2, man.omega_radps, platform, DT, np.ones(5), window_s=1.0)


def test_a_held_plans_move_that_leaves_a_limit_is_planned_again_not_a_failure(platform):
    """Between two solves the plan's later moves are checked as they come: a held move that would
    leave a limit (here the plan's next acceleration made far too large) makes the period solve
    again from the current state, counted in ``resolves``, and the setpoint stays inside every
    limit; a plan that cannot be replaced is still an error, never a setpoint outside a limit."""
    from hil.cueing.mpc import setpoint_violation

    man = _short("sine_steer", 3.0, t_start_s=1.9)
    w = np.array([1.0, 1.0, 1.0, 20.0, 20.0, 20.0])
    algo = RecedingBound(man.f_mps2, man.omega_radps, platform, DT, w, window_s=0.2, solve_every=10)
    motions = [man.motion(k) for k in range(len(man))]
    for k in range(13):
        algo.step(motions[k])
    assert algo.solves >= 2 and algo.resolves == 0
    algo._plan_u[algo._pos, M.U_ACC] = 50.0            # the held move: 50 m/s² in every axis
    solves = algo.solves
    sp = algo.step(motions[13])
    assert algo.resolves == 1 and algo.solves > solves
    assert setpoint_violation(platform, sp, np.zeros(2), np.inf, tol=1e-6) is None
    assert np.all(np.abs(sp.accel[:3]) < 50.0)
