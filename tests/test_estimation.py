"""Pose rates and accelerations from sampled poses and measured legs (hil.platform.estimation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.platform.estimation import LegFeedbackPlatform, PoseDifferentiator
from hil.platform.kinematics import head_motion, inverse_kinematics, load_platform

DT = 0.001


def test_differentiator_recovers_the_derivatives_of_a_sine():
    d = PoseDifferentiator(DT, 25.0)
    a, w = 0.1, 2 * math.pi * 1.0
    t = np.arange(0, 3, DT)
    out = np.array([np.stack(d.update(np.r_[a * math.sin(w * tt), np.zeros(5)]))[:, 0] for tt in t])
    delay = 3 / (2 * math.pi * 25.0)                     # low-frequency group delay 3/ω
    ref_v = a * w * np.cos(w * (t - delay))
    ref_a = -a * w * w * np.sin(w * (t - delay))
    tail = slice(1500, None)
    assert np.max(np.abs(out[tail, 1] - ref_v[tail])) < 0.01 * a * w
    assert np.max(np.abs(out[tail, 2] - ref_a[tail])) < 0.02 * a * w * w


def test_leg_quantisation_noise_stays_far_below_perception_thresholds():
    d = PoseDifferentiator(DT, 25.0)
    t = np.arange(0, 3, DT)
    x = 0.1 * np.sin(2 * math.pi * t)
    exact = np.array([d.update(np.r_[v, np.zeros(5)])[2][0] for v in x])
    d.reset()
    quant = np.array([d.update(np.r_[v, np.zeros(5)])[2][0] for v in np.round(x / 1e-5) * 1e-5])
    assert np.std(quant[1500:] - exact[1500:]) < 0.05        # otolith threshold 0.17 m/s²


def test_leg_feedback_platform_at_rest_and_under_a_static_tilt():
    cfg = load_platform()
    est = LegFeedbackPlatform(cfg, DT)
    pose = np.array([0.0, 0.0, 0.0, 0.0, math.radians(5.0), 0.0])
    legs = inverse_kinematics(cfg, pose)
    for _ in range(500):
        out = est.update(legs)
    assert np.allclose(out["pose"], pose, atol=1e-9)
    f_ref, w_ref = head_motion(cfg, pose, np.zeros(6), np.zeros(6))
    assert np.allclose(out["f_head"], f_ref, atol=1e-6)      # thesis eq. 2.28: f_x = g sin θ
    assert out["f_head"][0] == pytest.approx(9.81 * math.sin(math.radians(5.0)), abs=1e-6)
    assert np.allclose(out["omega_head"], w_ref, atol=1e-9)


def test_bad_filter_settings_are_refused():
    with pytest.raises(ValueError, match="bandwidth"):
        PoseDifferentiator(0.01, 100.0)
    with pytest.raises(ValueError):
        PoseDifferentiator(0.0)
