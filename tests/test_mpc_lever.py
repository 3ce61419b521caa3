"""The head's lever arm in the MPC's plant: an angular acceleration of the platform is a specific
force at the driver's head, 1 m above the centre of rotation.

Checked against the exact head kinematics (:func:`hil.platform.kinematics.head_motion`) through the
evaluation's linear vestibular model (python-control transfer functions), both independent of the
plant's state-space form, and on a drive where it matters (pitch from the road, no surge)."""

import math

import numpy as np
import pytest

from hil.analysis.evaluation import evaluate, linear_felt_signals
from hil.cueing import mpc_model as M
from hil.cueing.mpc import create
from hil.platform.kinematics import head_motion, load_platform
from hil.scenario.manoeuvres import Manoeuvre

DT = 0.001
G = 9.81


@pytest.fixture(scope="module")
def platform():
    return load_platform()


def _rate_pulse(t: np.ndarray, amp: float) -> np.ndarray:
    """A raised-cosine rate pulse of 0.4 s from t = 0.1 s (rad/s)."""
    s = np.clip((t - 0.1) / 0.4, 0.0, 1.0)
    return amp * 0.5 * (1.0 - np.cos(2.0 * np.pi * s)) * ((t >= 0.1) & (t <= 0.5))


@pytest.mark.parametrize("axis, force_axis", [(1, 0), (0, 1)])   # pitch -> f_x, roll -> f_y
def test_plant_felt_force_of_a_rotation_matches_the_head_kinematics(platform, axis, force_axis):
    """Rotation cue alone, no translation: the plant's felt force (``C x + D u``) equals the
    linear otolith response to the exact specific force at the head (lever arm and gravity tilt)."""
    t = np.arange(0.0, 2.0, DT)
    w = _rate_pulse(t, math.radians(6.0))
    plant = M.build_plant(head_height_m=platform.head_height_m)
    a, b = M.discretise(plant.a, plant.b, DT)
    u = np.zeros((len(t), M.NU))
    u[:, M.U_ROT.start + axis] = w
    x = np.zeros(M.NX)
    y = np.zeros((len(t), M.NY))
    for k in range(len(t) - 1):            # input k held over [t_k, t_k+1]; output at t_k+1 sees u_k
        x = a @ x + b @ u[k]
        y[k + 1] = plant.c @ x + plant.d @ u[k]
    # the exact head motion of the same rotation (pose integrated, rate held over each step)
    pose = np.zeros((len(t), 6))
    rate = np.zeros((len(t), 6))
    acc = np.zeros((len(t), 6))
    rate[1:, 3 + axis] = w[:-1]
    pose[:, 3 + axis] = np.cumsum(rate[:, 3 + axis]) * DT
    acc[1:, 3 + axis] = np.diff(rate[:, 3 + axis]) / DT
    f, om = head_motion(platform, pose, rate, acc, G)
    rest = np.tile([0.0, 0.0, -G], (len(t), 1))
    felt = linear_felt_signals(rest, np.zeros((len(t), 3)), f, om, DT)["platform_f"][:, force_axis]
    peak = np.abs(felt).max()
    assert peak > 0.1                        # the lever arm is felt: above the 0.17 m/s^2 * K scale
    np.testing.assert_allclose(y[:, 3 + force_axis], felt, atol=0.015 * peak)
    # without the lever arm the plant misses most of it
    plant0 = M.build_plant()
    a0, b0 = M.discretise(plant0.a, plant0.b, DT)
    x, y0 = np.zeros(M.NX), np.zeros(len(t))
    for k in range(len(t) - 1):
        x = a0 @ x + b0 @ u[k]
        y0[k + 1] = (plant0.c @ x)[3 + force_axis]
    assert np.abs(y0 - felt).max() > 0.3 * peak


@pytest.mark.slow   # two 6 s MPC drives
def test_lever_arm_keeps_the_mpc_from_feeling_its_own_pitch_cue(platform):
    """Pitch from the road (1.2 Hz, 4 deg/s at the head, no surge): with the lever arm in its plant
    the MPC cancels the surge force its pitch cue makes at the head, and the felt f_x error falls."""
    t = np.arange(0.0, 6.0, 0.01)
    n = len(t)
    omega = np.zeros((n, 3))
    omega[:, 1] = math.radians(4.0) * np.sin(2 * np.pi * 1.2 * t) * np.clip(t / 0.5, 0, 1)
    f = np.tile([0.0, 0.0, -G], (n, 1))
    man = Manoeuvre("road_pitch", t, f, omega, np.full((n, 3), np.nan), np.full((n, 2), np.nan), None)
    grid = ((10, 0.01), (5, 0.05), (6, 0.2))
    scores = {}
    for lever in (True, False):
        mpc = create({"grid": grid, "lever_arm": lever, "reference": "oracle"}, platform, 0.01)
        ev = evaluate(mpc, man, platform)
        assert ev.metrics["limit_violations"] == 0
        scores[lever] = ev.metrics["score_channels"]
    assert scores[True]["felt_f_x"] < 0.6 * scores[False]["felt_f_x"]
    assert scores[True]["felt_omega_y"] < scores[False]["felt_omega_y"] + 0.05
