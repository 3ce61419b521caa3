"""Vestibular model: linear matrices against independently built transfer functions; the
nonlinear form against python-control's ZOH discretisation of the same tables, analytic DC
values, exact zeros below threshold, chunked runs and the previous implementation's output."""

import math
from pathlib import Path

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil.config import from_dict
from hil.errors import ConfigError, CueingError
from hil.perception import (PerceptionState, VestibularParams, canal_state_space, dead_zone,
                            otolith_state_space, perceive, steady_state, tilt_input_matrix,
                            vestibular_state_space)

P = VestibularParams()
FREQS_RADPS = np.array([0.01, 0.1, 0.5, 1.0, 3.0, 10.0, 50.0])


def _freqresp(A, B, C, D, w):
    return np.array([(C @ np.linalg.solve(1j * wk * np.eye(len(A)) - A, B) + D)[0, 0] for wk in w])


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_canal_matches_published_transfer_function(axis):
    tl, ts, ta = P.tl_s[axis], P.ts_s, P.ta_s
    s = control.tf("s")
    tf = tl * ta * s**2 / ((ta * s + 1) * (tl * s + 1) * (ts * s + 1))
    expected = np.array([complex(tf(1j * w)) for w in FREQS_RADPS])
    got = _freqresp(*canal_state_space(tl, ts, ta), FREQS_RADPS)
    np.testing.assert_allclose(got, expected, rtol=1e-10, atol=1e-14)
    assert abs(control.dcgain(control.ss(*canal_state_space(tl, ts, ta)))) < 1e-12


def test_otolith_matches_published_transfer_function_and_dc_gain_is_k():
    s = control.tf("s")
    tf = P.k * (P.tau_a_s * s + 1) / ((P.tau_l_s * s + 1) * (P.tau_s_s * s + 1))
    expected = np.array([complex(tf(1j * w)) for w in FREQS_RADPS])
    mats = otolith_state_space(P.k, P.tau_l_s, P.tau_s_s, P.tau_a_s)
    np.testing.assert_allclose(_freqresp(*mats, FREQS_RADPS), expected, rtol=1e-10)
    assert control.dcgain(control.ss(*mats)) == pytest.approx(P.k, rel=1e-12)


def test_vestibular_block_diagonal_channels_are_decoupled():
    sys = control.ss(*vestibular_state_space(P))
    assert sys.nstates == 15 and sys.ninputs == 6 and sys.noutputs == 6
    H = sys(1j * 1.0)
    off = H - np.diag(np.diag(H))
    assert np.max(np.abs(off)) == 0.0
    np.testing.assert_allclose(np.diag(control.dcgain(sys)), [0, 0, 0, P.k, P.k, P.k], atol=1e-12)
    # Yaw canal (z) equals its own single-axis model.
    single = _freqresp(*canal_state_space(P.tl_s[2], P.ts_s, P.ta_s), [1.0])[0]
    assert H[2, 2] == pytest.approx(single)


def test_tilt_matrix_signs_follow_eq_2_28():
    g = 9.81
    H = tilt_input_matrix(g)
    small = 1e-3
    # Pitch up: f_x = +g sin(theta); roll right: f_y = -g cos(theta) sin(phi).
    assert (H @ [0, small, 0, 0, 0, 0])[0] == pytest.approx(g * math.sin(small), rel=1e-6)
    assert (H @ [small, 0, 0, 0, 0, 0])[1] == pytest.approx(-g * math.sin(small), rel=1e-6)
    np.testing.assert_array_equal(H @ [0, 0, 0, 1.0, 2.0, 3.0], [1.0, 2.0, 3.0])


def _rest(n):
    return np.tile([0.0, 0.0, -9.81], (n, 1))


DT = 0.01
REST = np.array([0.0, 0.0, -9.81])
REFERENCE = Path(__file__).parent / "data" / "perception_reference.npz"


def _zoh_response(num, den, u, dt=DT):
    """Zero-state response of num(s)/den(s), ZOH-discretised by python-control, to u (n,)."""
    sysd = control.sample_system(control.tf(num, den), dt, method="zoh")
    t = np.arange(len(u)) * dt
    return np.asarray(control.forced_response(sysd, t, u).outputs).ravel()


def _bumps(n, amp, seed):
    """Smooth random signal (n, 3): a sum of sines at 0.05–1 Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    out = np.zeros((n, 3))
    for _ in range(4):
        fr, ph = rng.uniform(0.05, 1.0, 3), rng.uniform(0, 2 * np.pi, 3)
        out += np.sin(2 * np.pi * fr * t[:, None] + ph) - np.sin(ph)   # 0 at t = 0
    return amp * out / 4


@pytest.mark.parametrize("dt", [0.01, 0.002])
def test_canals_equal_zoh_block_a_dead_zone_zoh_block_b_of_the_tables(dt):
    """Felt rotation = Block-B(dz(Block-A(ω))) with Block-A = TL s/((TL s+1)(TS s+1)) and
    Block-B = TA s/(TA s+1), each discretised by python-control, per axis (TL differs)."""
    n = int(20.0 / dt)
    w = _bumps(n, 0.3, seed=3)
    _, felt = perceive(np.tile(REST, (n, 1)), w, dt, P)
    for i in range(3):
        tl = P.tl_s[i]
        y = _zoh_response([tl, 0.0], np.polymul([tl, 1.0], [P.ts_s, 1.0]), w[:, i], dt)
        th = P.thresholds_radps[i]
        u = np.sign(y) * np.maximum(np.abs(y) - th, 0.0)
        assert np.mean(u != 0.0) > 0.3                     # the dead zone is crossed often
        expected = _zoh_response([P.ta_s, 0.0], [P.ta_s, 1.0], u, dt)
        np.testing.assert_allclose(felt[:, i], expected, rtol=0, atol=1e-10 * np.max(np.abs(expected)))


def test_otoliths_equal_zoh_block_a_dead_zone_and_eq_2_26():
    """Felt force = eq. 2.26 applied to dz(Block-A(f − f_rest)), Block-A = K τa/((τl s+1)(τs s+1))
    discretised by python-control; from rest, so the zero initial state is the steady state."""
    n = 2000
    dev = _bumps(n, 2.0, seed=5)
    felt, _ = perceive(REST + dev, np.zeros((n, 3)), DT, P)
    den = np.polymul([P.tau_l_s, 1.0], [P.tau_s_s, 1.0])
    for i in range(3):
        y = _zoh_response([P.k * P.tau_a_s], den, dev[:, i])
        th = P.thresholds_mps2[i]
        d = np.sign(y) * np.maximum(np.abs(y) - th, 0.0)
        assert np.mean(d != 0.0) > 0.3
        d_prev = np.concatenate([[0.0], d[:-1]])
        expected = (d - d_prev) / DT + d / P.tau_a_s
        np.testing.assert_allclose(felt[:, i], expected, rtol=0, atol=1e-9 * np.max(np.abs(expected)))


def test_supra_threshold_otolith_is_the_linear_model_shifted_by_threshold_over_tau_a():
    """While Block-A stays above threshold the shifted dead zone subtracts a constant, which
    Block-B maps to threshold/τa: nonlinear = linear − threshold/τa, sample for sample."""
    n = 3000
    dev = np.array([1.0, -1.5, 2.0]) + 0.3 * _bumps(n, 1.0, seed=7)   # |K τa dev| >> threshold
    f = REST + dev
    nl, _ = perceive(f, np.zeros((n, 3)), DT, P)
    lin, _ = perceive(f, np.zeros((n, 3)), DT, P, dead_zone=False)
    shift = np.sign(dev[0]) * np.asarray(P.thresholds_mps2) / P.tau_a_s
    np.testing.assert_allclose(nl, lin - shift, rtol=0, atol=1e-9)
    assert np.max(np.abs(nl - lin)) > 0.01     # the shift is real (0.013–0.021 m/s²)


def test_steady_state_dc_values_are_analytic():
    """At the steady state of a constant specific force the otolith feels K·Δf (linear) or
    K·Δf − threshold/τa (shifted dead zone); the canals (zero DC gain) feel nothing."""
    dev = np.array([1.0, -0.5, 0.3])
    n = 400
    f = np.tile(REST + dev, (n, 1))
    lin_f, lin_w = perceive(f, np.zeros((n, 3)), DT, P, dead_zone=False)
    np.testing.assert_allclose(lin_f, np.tile(P.k * dev, (n, 1)), rtol=1e-10)
    nl_f, nl_w = perceive(f, np.zeros((n, 3)), DT, P)
    expected = np.sign(dev) * np.maximum(P.k * np.abs(dev) - np.asarray(P.thresholds_mps2) / P.tau_a_s, 0)
    np.testing.assert_allclose(nl_f, np.tile(expected, (n, 1)), rtol=1e-10)
    assert np.all(lin_w == 0.0) and np.all(nl_w == 0.0)


@pytest.mark.parametrize("dead_zone_on", [True, False])
def test_canal_dc_gain_is_zero_and_otolith_step_approaches_k(dead_zone_on):
    """A sustained rotation fades (canal DC gain 0: Block-A and Block-B are both high-pass); a
    sustained specific-force step is felt towards K·Δf (minus threshold/τa with the dead zone)."""
    n = int(400.0 / DT)
    w = np.zeros((n, 3))
    w[100:] = 0.5
    f = np.tile(REST, (n, 1))
    f[100:, 0] += 1.0
    felt_f, felt_w = perceive(f, w, DT, P, dead_zone=dead_zone_on)
    assert np.all(np.max(np.abs(felt_w), axis=0) > 0.1)
    assert np.all(np.abs(felt_w[-1]) < 1e-3 * np.max(np.abs(felt_w), axis=0))
    shift = P.thresholds_mps2[0] / P.tau_a_s if dead_zone_on else 0.0
    assert felt_f[-1, 0] == pytest.approx(P.k * 1.0 - shift, rel=1e-3)


def test_rotation_below_threshold_not_felt_above_felt():
    n = 600
    for axis in range(3):
        th = P.thresholds_radps[axis]
        w = np.zeros((n, 3))
        w[100:, axis] = 0.8 * th          # a step below threshold: Block-A peaks below it
        _, felt = perceive(_rest(n), w, DT, P)
        assert np.all(felt == 0.0)
        w[100:, axis] = 3.0 * th
        _, felt = perceive(_rest(n), w, DT, P)
        assert np.max(np.abs(felt[:, axis])) > 0.5 * th
        assert np.all(felt[:, [i for i in range(3) if i != axis]] == 0.0)


def test_specific_force_below_threshold_not_felt_above_felt():
    n = 3000
    f = _rest(n)
    # Sustained change below threshold/(K*tau_a): Block-A output stays below threshold.
    f[100:, 0] = 0.8 * P.thresholds_mps2[0] / (P.k * P.tau_a_s)
    felt, _ = perceive(f, np.zeros((n, 3)), DT, P)
    assert np.all(felt == 0.0)
    # A 0.5 Hz lateral sine of 1 m/s² (ramped in over 5 s: no start transient) is below the
    # amplitude the otolith feels at 0.5 Hz, threshold/|Block-A(j·π)| ≈ 1.24 m/s².
    t = np.arange(n) * DT
    sine = np.sin(2 * np.pi * 0.5 * t) * np.minimum(t / 5.0, 1.0)
    f = _rest(n)
    f[:, 1] = 1.0 * sine
    felt, _ = perceive(f, np.zeros((n, 3)), DT, P)
    assert np.all(felt == 0.0)
    f[:, 1] = 2.0 * sine
    felt, _ = perceive(f, np.zeros((n, 3)), DT, P)
    assert np.max(np.abs(felt[:, 1])) > 0.1 and np.all(felt[:, [0, 2]] == 0.0)


def test_shifted_dead_zone_is_continuous():
    y = np.array([-2.0, -1.0, -0.5, 0.0, 0.5, 1.0, 2.0])
    np.testing.assert_array_equal(dead_zone(y, 1.0), [-1.0, 0, 0, 0, 0, 0, 1.0])


def test_linear_perception_matches_continuous_model():
    """Without dead zones the discrete evaluation form reproduces the linear model."""
    dt, n = 0.01, 2000
    t = np.arange(n) * dt
    w = np.zeros((n, 3))
    w[:, 2] = 0.2 * np.sin(2 * np.pi * 0.3 * t)
    f = _rest(n)
    f[:, 1] = 2.0 * np.sin(2 * np.pi * 0.2 * t)
    felt_f, felt_w = perceive(f, w, dt, P, dead_zone=False)
    A, B, C, D = vestibular_state_space(P)
    u = np.hstack([w, f + [0, 0, 9.81]]).T
    resp = control.forced_response(control.ss(A, B, C, D), t, u)
    y = resp.outputs
    assert np.max(np.abs(felt_w[:, 2] - y[2])) < 0.02 * np.max(np.abs(y[2]))
    assert np.max(np.abs(felt_f[:, 1] - y[4])) < 0.02 * np.max(np.abs(y[4]))


def test_rest_is_felt_as_nothing():
    felt_f, felt_w = perceive(_rest(500), np.zeros((500, 3)), DT, P)
    assert np.all(felt_f == 0.0) and np.all(felt_w == 0.0)
    st = steady_state(None, DT, P)
    felt_f, felt_w = perceive(_rest(500), np.zeros((500, 3)), DT, P, state=st)
    assert np.all(felt_f == 0.0) and np.all(felt_w == 0.0)


@settings(max_examples=25, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_chunked_equals_one_pass(seed, dead_zone_on):
    """Block by block with a carried state (blocks of 0, 1 and more rows) is one pass, exactly."""
    rng = np.random.default_rng(seed)
    n = 700
    f = REST + _bumps(n, 3.0, seed) + 0.05 * rng.standard_normal((n, 3))
    w = _bumps(n, 0.4, seed + 1)
    whole = perceive(f, w, DT, P, dead_zone=dead_zone_on)
    state = steady_state(f[0], DT, P, dead_zone_on)
    cuts = np.unique(np.concatenate([[0, 1, 1, 2], rng.integers(0, n, 12), [n]]))
    parts = [perceive(f[a:b], w[a:b], DT, P, dead_zone_on, state) for a, b in zip(cuts[:-1], cuts[1:])]
    parts.append(perceive(f[n:], w[n:], DT, P, dead_zone_on, state))        # empty block
    for k in range(2):
        np.testing.assert_array_equal(np.vstack([p[k] for p in parts]), whole[k])
    # Sample by sample (a 1-row block at a time) too.
    state = steady_state(f[0], DT, P, dead_zone_on)
    rows = [perceive(f[i:i + 1], w[i:i + 1], DT, P, dead_zone_on, state) for i in range(120)]
    np.testing.assert_array_equal(np.vstack([r[0] for r in rows]), whole[0][:120])


@pytest.mark.parametrize("who", ["platform", "vehicle"])
def test_equals_the_previous_per_sample_implementation(who):
    """Against the felt signals the per-sample model of commit 397a574 computed on bench-like
    head motion (tests/data/README.md): the same discretisation, so equal to rounding."""
    ref = np.load(REFERENCE)
    f = ref[f"{who}_f_mps2"].astype(float)
    w = ref[f"{who}_omega_radps"].astype(float)
    felt_f, felt_w = perceive(f, w, DT, P)
    exp_f, exp_w = ref[f"{who}_felt_f_mps2"], ref[f"{who}_felt_omega_radps"]
    assert np.count_nonzero(exp_f) > 1000 and np.count_nonzero(exp_w) > 1000
    np.testing.assert_allclose(felt_f, exp_f, rtol=0, atol=1e-9 * np.max(np.abs(exp_f)))
    np.testing.assert_allclose(felt_w, exp_w, rtol=0, atol=1e-9 * np.max(np.abs(exp_w)))
    np.testing.assert_array_equal(felt_f == 0.0, exp_f == 0.0)          # the same samples felt


def test_deterministic():
    rng = np.random.default_rng(1)
    f = _rest(300) + rng.normal(0, 1, (300, 3))
    w = rng.normal(0, 0.1, (300, 3))
    a = perceive(f, w, DT, P)
    b = perceive(f, w, DT, P)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_bad_input_and_params():
    with pytest.raises(CueingError, match="row 3"):
        f = _rest(5)
        f[3, 0] = np.nan
        perceive(f, np.zeros((5, 3)), DT)
    with pytest.raises(CueingError, match="omega_radps row 1"):
        w = np.zeros((5, 3))
        w[1, 2] = np.inf
        perceive(_rest(5), w, DT)
    with pytest.raises(CueingError, match="shape"):
        perceive(np.zeros((5, 2)), np.zeros((5, 3)), DT)
    with pytest.raises(CueingError, match=r"dt_s: expected a period in \(0, 0.1\] s, found 0.5"):
        perceive(_rest(5), np.zeros((5, 3)), 0.5)
    with pytest.raises(CueingError, match="steady_state f_mps2"):
        steady_state([0.0, np.nan, -9.81], DT)
    st10 = steady_state(None, 0.01, P)
    with pytest.raises(CueingError, match="dt_s=0.02 s.*found dt_s=0.01 s"):
        perceive(_rest(5), np.zeros((5, 3)), 0.02, P, state=st10)
    with pytest.raises(CueingError, match="dead_zone=False.*found.*dead_zone=True"):
        perceive(_rest(5), np.zeros((5, 3)), 0.01, P, dead_zone=False, state=st10)
    with pytest.raises(CueingError, match="other params"):
        perceive(_rest(5), np.zeros((5, 3)), 0.01, VestibularParams(k=0.5), state=st10)
    assert isinstance(st10, PerceptionState)
    with pytest.raises(ConfigError, match="ts_s"):
        from_dict(VestibularParams, {"ts_s": -1.0}, key="perception")
    with pytest.raises(ConfigError, match="tl_s"):
        from_dict(VestibularParams, {"tl_s": [6.1, 5.3]}, key="perception")
    assert VestibularParams().thresholds_radps[1] == pytest.approx(math.radians(3.6))
