"""Vestibular model: linear matrices against independently built transfer functions, dead zones."""

import math

import control
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from hil.config import from_dict
from hil.errors import ConfigError, CueingError
from hil.perception import (Perception, VestibularParams, canal_state_space, dead_zone,
                            otolith_state_space, perceive, tilt_input_matrix, vestibular_state_space)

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


def test_rotation_below_threshold_not_felt_above_felt():
    n = 600
    for axis in range(3):
        th = P.thresholds_radps[axis]
        w = np.zeros((n, 3))
        w[100:, axis] = 0.8 * th          # a step below threshold: Block-A peaks below it
        _, felt = perceive(_rest(n), w, 0.01, P)
        assert np.all(felt == 0.0)
        w[100:, axis] = 3.0 * th
        _, felt = perceive(_rest(n), w, 0.01, P)
        assert np.max(np.abs(felt[:, axis])) > 0.5 * th
        assert np.all(felt[:, [i for i in range(3) if i != axis]] == 0.0)


def test_specific_force_below_threshold_not_felt_above_felt():
    n = 3000
    f = _rest(n)
    # Sustained change below threshold/(K*tau_a): Block-A output stays below threshold.
    f[100:, 0] = 0.8 * P.thresholds_mps2[0] / (P.k * P.tau_a_s)
    felt, _ = perceive(f, np.zeros((n, 3)), 0.01, P)
    assert np.all(felt == 0.0)
    f[100:, 0] = 1.0
    felt, _ = perceive(f, np.zeros((n, 3)), 0.01, P)
    # Long after the step the felt value approaches the linear DC gain K (minus the shifted
    # threshold / tau_a), through the otolith's slow adaptation.
    expected_dc = (P.k * P.tau_a_s * 1.0 - P.thresholds_mps2[0]) / P.tau_a_s
    assert felt[-1, 0] == pytest.approx(expected_dc, rel=0.05)
    assert np.all(felt[:, 1:] == 0.0)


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


def test_rest_is_felt_as_nothing_and_reset_is_steady():
    felt_f, felt_w = perceive(_rest(500), np.zeros((500, 3)), 0.01, P)
    assert np.all(felt_f == 0.0) and np.all(felt_w == 0.0)
    m = Perception(P, 0.01)
    m.reset(np.array([1.0, 0.0, -9.81]))
    a = m.step(np.array([1.0, 0.0, -9.81]), np.zeros(3))[0]
    b = m.step(np.array([1.0, 0.0, -9.81]), np.zeros(3))[0]
    assert a[0] == pytest.approx(b[0], abs=1e-12) and a[0] > 0


def test_deterministic():
    rng = np.random.default_rng(1)
    f = _rest(300) + rng.normal(0, 1, (300, 3))
    w = rng.normal(0, 0.1, (300, 3))
    a = perceive(f, w, 0.01, P)
    b = perceive(f, w, 0.01, P)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])


def test_bad_input_and_params():
    with pytest.raises(CueingError, match="row 3"):
        f = _rest(5)
        f[3, 0] = np.nan
        perceive(f, np.zeros((5, 3)), 0.01)
    with pytest.raises(CueingError, match="shape"):
        perceive(np.zeros((5, 2)), np.zeros((5, 3)), 0.01)
    with pytest.raises(ConfigError, match="ts_s"):
        from_dict(VestibularParams, {"ts_s": -1.0}, key="perception")
    with pytest.raises(ConfigError, match="tl_s"):
        from_dict(VestibularParams, {"tl_s": [6.1, 5.3]}, key="perception")
    assert VestibularParams().thresholds_radps[1] == pytest.approx(math.radians(3.6))


def _bits(a):
    return [repr(float(x)) for x in np.ravel(a)]


def _compare_paths(f_seq, w_seq, f0=None):
    fast, ref = Perception(P, 0.01), Perception(P, 0.01)
    fast.reset(f0)
    ref.reset(f0)
    for f, w in zip(f_seq, w_seq):
        a, b = fast.step(f, w), ref._step_numpy(f, w)
        assert _bits(a[0]) == _bits(b[0]) and _bits(a[1]) == _bits(b[1])
        for name in ("_xc", "_xcb", "_xo", "_d_prev"):
            assert _bits(getattr(fast, name)) == _bits(getattr(ref, name)), name


@settings(max_examples=20, deadline=None, derandomize=True)
@given(st.integers(0, 2**32 - 1), st.sampled_from([1e-6, 1e-2, 1.0, 30.0]))
def test_scalar_step_equals_the_numpy_step_bit_for_bit(seed, scale):
    """The dead-zone model's float path is the numpy path exactly (signs of zero included)."""
    rng = np.random.default_rng(seed)
    n = 150
    f = np.array([0.0, 0.0, -9.81]) + scale * rng.standard_normal((n, 3))
    w = 0.2 * scale * rng.standard_normal((n, 3))
    f[: n // 3] = (0.0, -0.0, -9.81)               # at rest first: zeros and signed zeros
    w[: n // 3] = (-0.0, 0.0, -0.0)
    w[n // 2: n // 2 + 10, 1] = 0.0
    _compare_paths(f, w)
    _compare_paths(f[::-1], -w, f0=f[-1])
