"""The offline optimum is a bound: on a short drive no algorithm scores better (the run score of
hil.analysis.evaluation, through the same offline evaluation), and it keeps every limit."""

import numpy as np
import pytest

import hil.cueing
from hil.analysis.evaluation import evaluate
from hil.cueing.bound import BoundPlayback, solve_bound
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import Manoeuvre, manoeuvre

#: Slow tier (whole-drive QPs): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

DT = 0.01
SMALL_GRID = ((10, 0.01), (5, 0.05), (6, 0.2))


def _short(name: str, t_end_s: float) -> Manoeuvre:
    m = manoeuvre(name, DT)
    n = int(round(t_end_s / DT))
    return Manoeuvre(m.name, m.t_s[:n], m.f_mps2[:n], m.omega_radps[:n], m.euler_rad[:n],
                     m.velocity_mps[:n], None if m.road_wheel_angle_rad is None else m.road_wheel_angle_rad[:n])


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def test_no_algorithm_scores_better_than_the_bound(platform):
    man = _short("lane_change", 5.0)
    res = solve_bound(man.f_mps2, man.omega_radps, DT, platform)
    ev_b = evaluate(BoundPlayback(res, DT), man, platform)
    assert ev_b.metrics["limit_violations"] == 0
    bound = ev_b.metrics["score"]
    assert bound > 0.0
    algos = {"mpc": {"grid": SMALL_GRID}, "mpc_oracle": {"grid": SMALL_GRID, "reference": "oracle"},
             "washout": {}, "optimal_washout": {}, "adaptive_washout": {}}
    scores = {}
    for label, params in algos.items():
        name = "mpc" if label.startswith("mpc") else label
        ev = evaluate(hil.cueing.create(name, params, platform, DT), man, platform)
        scores[label] = ev.metrics["score"]
    assert all(s >= bound for s in scores.values()), (bound, scores)
    # the bound is not trivially loose: the preview MPC comes within a factor 4 of it
    assert scores["mpc_oracle"] < 4.0 * bound


def test_bound_of_a_drive_at_rest_is_rest(platform):
    n = 200
    f = np.tile([0.0, 0.0, -9.81], (n, 1))
    res = solve_bound(f, np.zeros((n, 3)), DT, platform)
    poses = np.array([s.pose for s in res.setpoints])
    assert np.abs(poses).max() < 1e-3           # 1 mm, 0.06 deg: PIQP tolerances on a tiny cost


def test_the_bound_of_a_live_udp_scenario_is_a_one_line_error(capsys):
    # it ran PIQP on 6000 stages of nothing and reported PIQP_MAX_ITER_REACHED
    from hil.cli.main import main

    assert main(["bound", "udp_live"]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "a live UDP scenario has no motion to bound offline" in err, err
