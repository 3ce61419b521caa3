"""The MPC's sickness term (``[cueing.mpc] sickness_weight``): off it changes nothing, its
linearised conflict is the nonlinear SVC model's (:mod:`hil.sickness`) on the planned head motion,
and on it trades felt-motion tracking for less sickness on the platform's head motion."""

import copy
import math

import numpy as np
import pytest

from hil import perception, sickness
from hil.cueing import mpc_model
from hil.cueing.mpc import MpcParams, create
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import manoeuvre

DT = 0.01


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def test_sickness_weight_is_validated():
    for bad in (-1.0, math.nan, math.inf):
        with pytest.raises(ValueError, match="sickness_weight: expected"):
            MpcParams(sickness_weight=bad)


@pytest.mark.slow
def test_weight_zero_builds_the_qps_of_the_plant_alone(platform):
    """Off (the default), the group QPs have the plant's states and outputs only, no SVC model
    runs, and the matrices are those of an explicit 0 (the goldens hold the plans bit for bit)."""
    off, zero = create({}, platform, DT), create({"sickness_weight": 0.0}, platform, DT)
    assert off.svc is None and off.svc_state is None
    for a, b in zip(off.subproblems, zero.subproblems):
        assert a.qp.nx == len(a.group.states) and a.qp.cq_blocks.shape[2] == len(a.group.outputs)
        for m in ("P", "A", "G"):
            assert (getattr(a.qp, m) != getattr(b.qp, m)).nnz == 0
    on = create({"sickness_weight": 1.0}, platform, DT)
    for gi, sub in enumerate(on.subproblems):
        assert sub.qp.nx == len(sub.group.states) + len(on.svc.group_states[gi])
        assert sub.qp.cq_blocks.shape[2] == len(sub.group.outputs) + len(on.svc.group_axes[gi])


@pytest.mark.slow
def test_a_vanishing_weight_plans_as_weight_zero(platform):
    """The SVC states added to the QPs are free (no limit, no cost but the term's): with a weight
    of 1e-9 every plan of a lane change is the weight-0 plan to the solvers' tolerance, so the term
    changes a plan through its penalty alone."""
    man = manoeuvre("lane_change")
    off = create({"sickness_weight": 0.0}, platform, DT)
    tiny = create({"sickness_weight": 1e-9}, platform, DT)
    for k in range(0, 600):
        a, b = off.step(man.motion(k)), tiny.step(man.motion(k))
        assert a.status == b.status == "ok"
        assert np.abs(a.pose - b.pose).max() <= 1e-7
    assert np.abs(off._plan - tiny._plan).max() <= 1e-5


def _planned_head_motion(mpc, u_prev, sub: int):
    """The head motion the MPC's last plan commands over its horizon, in ``sub`` samples per
    period (the plant's own small-angle head motion: tilt of gravity, translational acceleration,
    the lever arm's force of each rate change, total Euler rates), and the node sample indices."""
    t = mpc_model.rate_matrix()
    h_ang = perception.tilt_input_matrix(mpc.g_mps2)[:, :3]
    lever = mpc_model.lever_matrix(mpc.plant.head_height_m)
    h = mpc.dt_s / sub
    fs, ws, w_prev = [], [], t @ u_prev
    for s, (n_t, u) in enumerate(zip(np.rint(mpc.h_s / h).astype(int), mpc._plan)):
        w = t @ u
        for j in range(n_t):
            f = h_ang @ (mpc._xplan[s, mpc_model.ANG] + w * (j + 1) * h) + u[mpc_model.U_ACC]
            if j == 0:
                f = f + lever @ (w - w_prev) / h
            f[2] -= mpc.g_mps2
            fs.append(f)
            ws.append(w)
        w_prev = w
    return np.array(fs), np.array(ws), np.cumsum(np.rint(mpc.h_s / h).astype(int)) - 1


@pytest.mark.slow
def test_predicted_conflict_is_the_nonlinear_models_on_the_planned_motion(platform):
    """Every 0.5 s of a lane change, the conflict the QPs predict at the horizon's nodes against
    the nonlinear 6-DOF model (hil.sickness, RK4) fed the planned head motion from the state the
    QP started from. The linearisation about rest drops products of the verticals' tilt from
    upright with the conflict (``v_s x v̂_s``, ``ω̂ x ĝ``: ``hil.sickness.svc_linear_model``), so
    its error is at most about that tilt (rad) times the conflict: the tolerance is the largest
    tilt of the planned specific force times the largest predicted conflict, plus 1e-4 m/s^2 for
    feeding the plan's input steps to the model as 1 ms ramps."""
    man = manoeuvre("lane_change")
    mpc = create({"sickness_weight": 10.0}, platform, DT)
    sub, compared = 10, 0
    for k in range(700):
        before, u_prev = copy.deepcopy(mpc.svc_state), mpc.u_prev.copy()
        assert mpc.step(man.motion(k)).status == "ok"
        if k % 50 or k < 250:
            continue
        pred = mpc.predicted_conflict()
        f, w, nodes = _planned_head_motion(mpc, u_prev, sub)
        state = sickness.SvcState(DT / sub, before.params, before.x.copy(), before.prev.copy(),
                                  before.msi_zi.copy(), True)
        nl = np.array([sickness.svc_advance(state, fi, wi) for fi, wi in zip(f, w)])[nodes]
        tilt = float(np.max(np.arctan2(np.hypot(f[:, 0], f[:, 1]), -f[:, 2])))
        assert np.abs(pred).max() > 0.01                          # a conflict worth the check
        assert np.abs(nl - pred).max() <= tilt * np.abs(pred).max() + 1e-4
        compared += 1
    assert compared >= 8


def _platform_msi_and_error(platform, man, weight):
    from hil.analysis.evaluation import evaluate

    ev = evaluate(create({"sickness_weight": weight}, platform, DT), man, platform)
    sick = sickness.svc_sickness(ev.platform_f_mps2, ev.platform_omega_radps, DT)
    return sick.msi_pct[-1], float(np.mean(sick.conflict_mps2 ** 2)), ev.metrics


@pytest.mark.slow
def test_sickness_weight_trades_tracking_for_less_platform_sickness(platform):
    """A lane change at sickness weights 0, 3, 10, 30: the platform's MSI (the nonlinear model on
    the platform's exact head motion, lever arm and all) and its mean squared conflict fall with
    every step of the weight, and the felt-motion tracking error (the run's score) rises: the
    trade the term makes (the mean normalised RMS error of the felt signals rises too). No limit
    is violated."""
    man = manoeuvre("lane_change")
    rows = [_platform_msi_and_error(platform, man, w) for w in (0.0, 3.0, 10.0, 30.0)]
    msi = [r[0] for r in rows]
    dose = [r[1] for r in rows]
    score = [r[2]["score"] for r in rows]
    nrms = [r[2]["mean_nrms_error"] for r in rows]
    assert all(r[2]["limit_violations"] == 0 for r in rows)
    assert msi[0] > 0.0
    assert all(b < a for a, b in zip(msi, msi[1:])), msi
    assert all(b < a for a, b in zip(dose, dose[1:])), dose
    assert all(b > a for a, b in zip(score, score[1:])), score
    assert all(b > a for a, b in zip(nrms, nrms[1:])), nrms
    assert dose[-1] < 0.3 * dose[0]                  # the term does what it is for


def test_svc_term_is_separable_and_keeps_only_the_conflicts_states(platform):
    """The linearised SVC model about rest splits into the plant's axis groups (checked on the
    augmented matrices), and the yaw canal states, which the conflict does not depend on at first
    order, are left out."""
    plant = mpc_model.build_plant(head_height_m=platform.head_height_m)
    groups = mpc_model.axis_groups()
    term = mpc_model.svc_term(plant, groups)
    mpc_model.check_svc_separable(plant, term, groups)
    assert 2 not in term.states and 8 not in term.states            # x_w_z, x_w_hat_z
    assert sorted(np.concatenate(term.group_states).tolist()) == list(range(len(term.states)))
