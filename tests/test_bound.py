"""The offline optimum is a bound: on a short drive no algorithm scores better (the issue's
score, through the same offline evaluation), and it keeps every limit."""

import sys
from pathlib import Path

import numpy as np
import pytest

import hil.cueing
from hil.analysis.evaluation import evaluate
from hil.cueing.bound import BoundPlayback, solve_bound
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import Manoeuvre, manoeuvre

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tools"))
import cueing_score as S  # noqa: E402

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
    bound = S.score(ev_b.felt)
    assert bound > 0.0
    algos = {"mpc": {"grid": SMALL_GRID}, "mpc_oracle": {"grid": SMALL_GRID, "reference": "oracle"},
             "washout": {}, "optimal_washout": {}, "adaptive_washout": {}}
    scores = {}
    for label, params in algos.items():
        name = "mpc" if label.startswith("mpc") else label
        ev = evaluate(hil.cueing.create(name, params, platform, DT), man, platform)
        scores[label] = S.score(ev.felt)
    assert all(s >= bound for s in scores.values()), (bound, scores)
    # the bound is not trivially loose: the preview MPC comes within a factor 2.5 of it
    assert scores["mpc_oracle"] < 2.5 * bound


def test_bound_of_a_drive_at_rest_is_rest(platform):
    n = 200
    f = np.tile([0.0, 0.0, -9.81], (n, 1))
    res = solve_bound(f, np.zeros((n, 3)), DT, platform)
    poses = np.array([s.pose for s in res.setpoints])
    assert np.abs(poses).max() < 1e-4           # 0.1 mm: PIQP tolerances
