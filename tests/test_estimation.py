"""Pose rates and accelerations from sampled poses and measured legs (hil.platform.estimation)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from hil.config.bench import load_bench_config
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


def test_leg_feedback_at_a_slower_period_gives_the_true_rate_and_acceleration():
    """A remote platform reports every 10 ms in real time: sampled at that period (and told so),
    the estimate recovers the pose's rate and acceleration, not 10x and 100x of them."""
    cfg = load_platform()
    dt = 0.01
    est = LegFeedbackPlatform(cfg, dt, bandwidth_hz=5.0)
    a, w = 0.05, 2 * math.pi * 0.5
    t = np.arange(0, 6, dt)
    out = [est.update(inverse_kinematics(cfg, np.r_[0.0, 0.0, a * math.sin(w * tt), 0.0, 0.0, 0.0])) for tt in t]
    v = np.array([o["rate"][2] for o in out])
    acc = np.array([o["accel"][2] for o in out])
    delay = 3 / (2 * math.pi * 5.0)
    tail = t > 3
    assert np.max(np.abs(v[tail] - a * w * np.cos(w * (t[tail] - delay)))) < 0.03 * a * w
    assert np.max(np.abs(acc[tail] + a * w * w * np.sin(w * (t[tail] - delay)))) < 0.06 * a * w * w
    assert est.fk_failures == 0


def test_the_remote_platform_estimator_samples_at_the_feedback_period():
    from hil.bench.builder import build, graph

    for realtime, period in ((False, 0.001), (True, 0.01)):
        cfg = load_bench_config(None, ['platform.fmu="remote"', f"run.realtime={str(realtime).lower()}",
                                       'cueing.algorithm="washout"', 'cueing.process="inline"',
                                       'run.scenario="step_steer"', "run.duration_s=0.1",
                                       "node.status_period_s=0.01"])
        parts = build(cfg)
        try:
            graph(parts)
            assert parts.remote_block.fb.dt_s == pytest.approx(period)
            assert parts.remote_block.fb.diff.dt_s == pytest.approx(period)
        finally:
            for close in reversed(parts.closers):
                close()


def test_real_time_remote_platform_splits_each_estimate_over_two_ticks():
    """In real time the remote platform block locates a feedback sample's pose in the tick it
    arrives and publishes rate, acceleration and head motion in the next tick: the values of one
    whole update of the same sample, one tick later."""
    from hil.bench.blocks import RemotePlatformBlock
    from hil.bench.state import PLAT_F, PLAT_OMEGA, BenchState
    from hil.bench.supervisor import SafetySupervisor
    from hil.can import LinkCodec
    from hil.signals import LEG_LEN, PLATFORM_OUT, POSE, POSE_RATE

    cfg = load_platform()
    codec = LinkCodec(cfg.neutral_leg_len_m)

    class Link:
        frames: list = []

        def drain(self, t_s=None):
            out, self.frames = self.frames, []
            return out

    link, state = Link(), BenchState()
    block = RemotePlatformBlock(state, link, codec, LegFeedbackPlatform(cfg, 0.01), cfg, SafetySupervisor(state),
                                10, False, 1.0)
    ref = LegFeedbackPlatform(cfg, 0.01)
    ref.update(np.asarray(cfg.neutral_leg_len_m, float))          # the block's own first sample
    pose_i, rate_i = PLATFORM_OUT.slice(POSE), PLATFORM_OUT.slice(POSE_RATE)
    for k in range(1, 6):
        pose = np.array([0.0, 0.0, 0.01 * k, 0.0, 0.002 * k, 0.0])
        link.frames = codec.encode_feedback(inverse_kinematics(cfg, pose), k)
        before = list(state.plat)
        block.do_step(10 * k, 0.01 * k, 0.001)
        assert state.plat == before                     # located only: nothing published yet
        block.do_step(10 * k + 1, 0.01 * k + 0.001, 0.001)
        legs = np.array(state.plat[PLATFORM_OUT.slice(LEG_LEN)])
        want = ref.update(legs)
        np.testing.assert_array_equal(state.plat[pose_i], want["pose"])
        np.testing.assert_array_equal(state.plat[rate_i], want["rate"])
        np.testing.assert_array_equal(state.plat[PLAT_F], want["f_head"])
        np.testing.assert_array_equal(state.plat[PLAT_OMEGA], want["omega_head"])
        assert np.max(np.abs(want["pose"] - pose)) < 1e-4          # 10 µm legs
