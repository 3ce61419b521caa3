"""The sickness models (hil/sickness.py) against published results and their limit cases.

References (docs/references.md): O'Hanlon & McCauley (1974), the MSI of vertical sinusoids at 2 h,
as the formula MSI = 100·Φ((log10(a/g) − μ)/0.4), μ = −0.819 + 2.32·(log10 ω)², a the mean |a_z|
and ω in rad/s; Bos & Bles (1998) the 1-DOF model; IN1 (Inoue, Liu & Wada 2023) the 6-DOF defaults.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.stats import norm

from hil.config.bench import load_bench_config
from hil.constants import G_MPS2
from hil.errors import ConfigError, CueingError
from hil.sickness import (SicknessParams, VerticalParams, misc_estimate, msi_from_conflict, sickness_summary, svc_sickness,
                          vertical_sickness)

TWO_HOURS_S = 7200.0


def ohanlon_msi_pct(freq_hz: float, rms_g: float) -> float:
    """O'Hanlon & McCauley's 2 h MSI of a vertical sinusoid (rms in g, mean |a| = rms·√2·2/π)."""
    mean_abs_g = rms_g * math.sqrt(2.0) * 2.0 / math.pi
    mu = -0.819 + 2.32 * math.log10(2 * math.pi * freq_hz) ** 2
    return 100.0 * norm.cdf((math.log10(mean_abs_g) - mu) / 0.4)


def vertical_sine(freq_hz: float, rms_g: float, dt_s: float, duration_s: float = TWO_HOURS_S):
    """Head motion of a vertical sinusoid: f (n, 3) with z down (−g at rest), ω = 0."""
    t = np.arange(0.0, duration_s + dt_s / 2, dt_s)
    a_up = rms_g * G_MPS2 * math.sqrt(2.0) * np.sin(2 * np.pi * freq_hz * t)
    f = np.zeros((len(t), 3))
    f[:, 2] = -G_MPS2 - a_up
    return f, np.zeros_like(f)


#: The O'Hanlon grid: 0.08–0.7 Hz, 0.05–0.3 g RMS, where the formula gives 2–80 % (beyond 80 % the
#: model's asymptote P = 85 % and the probit's 100 % part by construction).
GRID = [(fr, a) for fr in (0.08, 0.1, 0.15, 0.2, 0.3, 0.5, 0.7) for a in (0.05, 0.1, 0.2, 0.3)
        if 2.0 < ohanlon_msi_pct(fr, a) < 80.0]


def test_vertical_model_reproduces_ohanlon_mccauley():
    """1-DOF Bos & Bles model, 2 h of each vertical sinusoid of the grid, against the formula.

    Tolerance: RMS error <= 7 percentage points and every point within 15. Justification: the
    formula is a probit fit to groups of about 20–30 subjects per condition (the binomial standard
    error at 50 % with 25 subjects is 10 points), and the model's Hill function (n = 2) is a
    logistic, not a probit, in log conflict, so the two shapes part most at the grid's edges
    (0.7 Hz, 0.3 g: the largest deviation)."""
    errs = []
    for fr, a in GRID:
        f, _ = vertical_sine(fr, a, 0.02)
        msi = vertical_sickness(f[:, 2], 0.02).msi_pct
        errs.append(msi[-1] - ohanlon_msi_pct(fr, a))
    errs = np.array(errs)
    assert len(errs) >= 20
    assert np.sqrt(np.mean(errs ** 2)) <= 7.0, errs.round(1)
    assert np.max(np.abs(errs)) <= 15.0, errs.round(1)


def test_vertical_model_peaks_where_ohanlon_does():
    """At a fixed 0.1 g RMS the 2 h MSI over frequency peaks within 0.1–0.3 Hz and falls off on
    both sides, as the data do (their peak is near 0.16 Hz)."""
    freqs = np.geomspace(0.05, 1.0, 13)
    msi = [vertical_sickness(vertical_sine(fr, 0.1, 0.02)[0][:, 2], 0.02).msi_pct[-1] for fr in freqs]
    peak = freqs[int(np.argmax(msi))]
    assert 0.1 <= peak <= 0.3
    assert msi[0] < 0.5 * max(msi) and msi[-1] < 0.5 * max(msi)


#: The 6-DOF parameters that make its translational loop the 1-DOF model's (module docstring).
AS_VERTICAL = SicknessParams(k_a=0.0, k_a_c_per_s=0.0, tau_a_s=1e6, k_v_c_per_s=VerticalParams().k_per_s,
                             tau_lp_s=VerticalParams().tau_lp_s, b_mps2=VerticalParams().b_mps2)


@pytest.mark.parametrize("freq_hz, rms_g", [(0.1, 0.1), (0.2, 0.234), (0.5, 0.2)])
def test_6dof_on_pure_vertical_motion_is_the_1dof_model(freq_hz, rms_g):
    """With the 1-DOF parameters mapped, the 6-DOF model (RK4) and the 1-DOF one (exact ZOH) agree
    on the whole 2 h MSI curve within 0.01 percentage points (the two discretisations differ by
    the input's interpolation: linear against held)."""
    f, w = vertical_sine(freq_hz, rms_g, 0.01)
    six = svc_sickness(f, w, 0.01, AS_VERTICAL).msi_pct
    one = vertical_sickness(f[:, 2], 0.01).msi_pct
    assert np.max(np.abs(six - one)) <= 0.01
    assert one[-1] > 5.0


def test_rotation_gains_do_not_act_on_pure_vertical_motion():
    """On pure vertical motion the verticals stay parallel and the canals see nothing: the
    rotational gains K_ω and K_ωc and τd change nothing (bit for bit)."""
    f, w = vertical_sine(0.2, 0.2, 0.01, 600.0)
    base = svc_sickness(f, w, 0.01).msi_pct
    other = svc_sickness(f, w, 0.01, SicknessParams(k_omega=2.0, k_omega_c_per_s=0.5, tau_d_s=3.0)).msi_pct
    np.testing.assert_array_equal(base, other)


def test_in1_vertical_sinusoid_at_0p2hz_0p234g_two_hours():
    """The published 6-DOF case: a vertical sinusoid at 0.2 Hz and 0.234 g RMS for 2 h. O'Hanlon &
    McCauley's formula gives 61.8 %; the 6-DOF model with IN1 must land within 15 points of it
    (IN1 was fitted to car and lateral-motion data, not to this curve) and the 1-DOF one within 8."""
    target = ohanlon_msi_pct(0.2, 0.234)
    assert target == pytest.approx(61.8, abs=0.1)
    f, w = vertical_sine(0.2, 0.234, 0.01)
    six = svc_sickness(f, w, 0.01)
    assert abs(six.msi_pct[-1] - target) <= 15.0
    assert abs(vertical_sickness(f[:, 2], 0.01).msi_pct[-1] - target) <= 8.0
    # MSI rises monotonically towards its plateau over the 2 h (the second-order lag of 720 s).
    assert six.msi_pct[-1] == pytest.approx(six.msi_pct.max(), rel=1e-3)
    assert six.msi_pct[len(six.msi_pct) // 4] < six.msi_pct[-1]


def test_no_motion_and_constant_gravity_give_no_sickness():
    """At rest, and in any constant specific force (a head tilted in gravity, a steady
    acceleration), with no rotation: conflict and MSI are exactly 0 throughout."""
    n = 20_000
    for f0 in ((0.0, 0.0, -G_MPS2), (G_MPS2 * math.sin(0.3), 0.0, -G_MPS2 * math.cos(0.3)), (2.0, -1.0, -G_MPS2)):
        f = np.tile(f0, (n, 1))
        r = svc_sickness(f, np.zeros((n, 3)), 0.01)
        assert np.all(r.conflict_mps2 == 0.0) and np.all(r.msi_pct == 0.0)
        assert np.all(vertical_sickness(f[:, 2], 0.01).msi_pct == 0.0)


def test_yaw_about_the_vertical_gives_no_conflict_but_roll_does():
    """A yaw rotation about gravity leaves the vertical where it is (no conflict); a roll
    oscillation tilts it (conflict, sickness)."""
    dt, t = 0.01, np.arange(0.0, 600.0, 0.01)
    n = len(t)
    f = np.tile((0.0, 0.0, -G_MPS2), (n, 1))
    w = np.zeros((n, 3))
    w[:, 2] = 0.5 * np.sin(2 * np.pi * 0.2 * t)
    yaw = svc_sickness(f, w, dt)
    assert np.max(yaw.conflict_mps2) < 1e-9
    roll = 0.1 * np.sin(2 * np.pi * 0.2 * t)
    f_roll = np.column_stack([np.zeros(n), -G_MPS2 * np.sin(roll), -G_MPS2 * np.cos(roll)])
    w_roll = np.column_stack([0.1 * 2 * np.pi * 0.2 * np.cos(2 * np.pi * 0.2 * t), np.zeros(n), np.zeros(n)])
    r = svc_sickness(f_roll, w_roll, dt)
    assert r.conflict_mps2.max() > 0.05 and r.msi_pct[-1] > 0.1


def test_lateral_motion_left_and_right_are_equally_sickening():
    """Mirror symmetry: a lateral sinusoid and its mirror image give the same MSI."""
    dt, t = 0.01, np.arange(0.0, 900.0, 0.01)
    a = 2.0 * np.sin(2 * np.pi * 0.2 * t)
    f = np.column_stack([np.zeros_like(t), a, -G_MPS2 * np.ones_like(t)])
    fm = f * (1.0, -1.0, 1.0)
    w = np.zeros_like(f)
    right, left = svc_sickness(f, w, dt).msi_pct, svc_sickness(fm, w, dt).msi_pct
    assert right[-1] > 1.0
    np.testing.assert_allclose(left, right, rtol=1e-9, atol=1e-12)


def test_rk4_step_is_converged_at_100hz():
    """Halving the step (the input resampled linearly) moves the MSI of a 10 min mixed lateral,
    roll and yaw drive by < 1e-3 percentage points: 100 Hz resolves the model."""
    def drive(dt):
        t = np.arange(0.0, 600.0 + dt / 2, dt)
        roll = 0.05 * np.sin(2 * np.pi * 0.3 * t)
        ay = 3.0 * np.sin(2 * np.pi * 0.15 * t) + 1.0 * np.sin(2 * np.pi * 0.9 * t)
        f = np.column_stack([0.5 * np.sin(2 * np.pi * 0.05 * t), ay - G_MPS2 * np.sin(roll), -G_MPS2 * np.cos(roll)])
        w = np.column_stack([0.05 * 2 * np.pi * 0.3 * np.cos(2 * np.pi * 0.3 * t), np.zeros_like(t),
                             0.3 * np.sin(2 * np.pi * 0.15 * t)])
        return svc_sickness(f, w, dt).msi_pct
    coarse, fine = drive(0.01), drive(0.005)
    assert coarse[-1] > 0.5
    assert np.max(np.abs(coarse - fine[::2])) < 1e-3
    # A 50 Hz series (a trace at record_period_s = 0.02) is integrated in 10 ms substeps: the same
    # MSI up to the linear interpolation of its input (< 0.01 points).
    assert np.max(np.abs(drive(0.02) - coarse[::2])) < 1e-2


def test_summary_and_misc_estimate():
    f, w = vertical_sine(0.2, 0.2, 0.01, 1200.0)
    car = svc_sickness(f, w, 0.01)
    rest = svc_sickness(np.tile((0.0, 0.0, -G_MPS2), (len(f), 1)), w, 0.01)
    s = sickness_summary(car, rest)
    assert s["car"]["msi_end_pct"] == pytest.approx(car.msi_pct[-1])
    assert s["car"]["msi_peak_pct"] >= s["car"]["msi_end_pct"] > 0
    assert s["platform"]["msi_peak_pct"] == 0.0
    assert s["added"]["msi_end_pct"] == pytest.approx(-car.msi_pct[-1])
    assert s["car"]["misc_estimate"] == pytest.approx(car.msi_pct[-1] / 10)
    np.testing.assert_array_equal(misc_estimate([-1.0, 50.0, 150.0]), [0.0, 5.0, 10.0])


def test_a_head_motion_beyond_the_models_range_is_no_number_and_says_why():
    # a 1e12 m/s^2 telemetry overflowed the SVC states: the summary read "car nan %"
    n = 300
    f = np.tile((0.0, 0.0, -G_MPS2), (n, 1))
    f[100:, 0] = 1e12
    w = np.zeros((n, 3))
    w[150:, 2] = 1e12
    car = svc_sickness(f, w, 0.01)
    rest = svc_sickness(np.tile((0.0, 0.0, -G_MPS2), (n, 1)), np.zeros((n, 3)), 0.01)
    s = sickness_summary(car, rest)
    assert not np.all(np.isfinite(car.msi_pct))
    assert s["car"]["msi_end_pct"] is None and "overflows the SVC model" in s["car"]["error"]
    assert s["added"]["msi_end_pct"] is None and s["platform"]["msi_end_pct"] == 0.0


def test_an_overflowing_conflict_saturates_the_hill_function_not_the_run():
    # hostile telemetry (a yaw-rate step of 1900 rad/s) gives conflicts whose Hill power overflows:
    # the MSI is then that of a saturated Hill function (1), not NaN for the rest of the run
    kw = dict(p_pct=85.0, tau_i_s=720.0, b_mps2=0.7, hill_n=2.0)
    huge = msi_from_conflict(np.full(500, 1e200), 0.01, **kw)
    big = msi_from_conflict(np.full(500, 1e6), 0.01, **kw)
    assert np.all(np.isfinite(huge))
    np.testing.assert_allclose(huge, big, rtol=1e-9)
    assert msi_from_conflict(np.zeros(10), 0.01, **kw).max() == 0.0


def test_bad_input_is_a_clear_error():
    f = np.tile((0.0, 0.0, -G_MPS2), (10, 1))
    with pytest.raises(CueingError, match=r"f_mps2: expected shape \(n, 3\)"):
        svc_sickness(f[:, :2], np.zeros((10, 3)), 0.01)
    bad = f.copy()
    bad[4, 1] = np.nan
    with pytest.raises(CueingError, match="f_mps2: row 4 is not finite"):
        svc_sickness(bad, np.zeros((10, 3)), 0.01)
    with pytest.raises(CueingError, match="dt_s"):
        svc_sickness(f, np.zeros((10, 3)), 0.0)
    with pytest.raises(CueingError, match="differ in shape"):
        svc_sickness(f, np.zeros((9, 3)), 0.01)


def test_config_table_is_checked_when_read():
    """``[metrics.sickness]``: IN1 by default; a key can be set; an unknown key or a value out of
    range is a one-line ConfigError naming ``metrics.sickness.<key>``."""
    assert load_bench_config().metrics.sickness == SicknessParams()
    assert SicknessParams() == SicknessParams(k_a=0.1, k_omega=0.1, k_omega_c_per_s=10.0, k_v_c_per_s=5.0,
                                              k_a_c_per_s=0.5, tau_d_s=7.0, tau_a_s=190.0, tau_lp_s=2.0,
                                              p_pct=85.0, tau_i_s=720.0, b_mps2=0.5)
    assert load_bench_config(sets=["metrics.sickness.b_mps2=0.7"]).metrics.sickness.b_mps2 == 0.7
    with pytest.raises(ConfigError, match=r"metrics\.sickness\.k_aa: unknown key.*did you mean 'k_a'") as e:
        load_bench_config(sets=["metrics.sickness.k_aa=1"])
    assert "\n" not in str(e.value)
    with pytest.raises(ConfigError, match=r"metrics\.sickness\.tau_i_s: expected > 0"):
        load_bench_config(sets=["metrics.sickness.tau_i_s=0"])


def test_block_by_block_equals_one_pass():
    """A carried SvcState (the live console's use) gives the one-pass result, block sizes mixed."""
    from hil.sickness import SvcState

    dt, t = 0.01, np.arange(0.0, 120.0, 0.01)
    roll = 0.05 * np.sin(2 * np.pi * 0.3 * t)
    f = np.column_stack([np.sin(t), 2.0 * np.sin(0.7 * t) - G_MPS2 * np.sin(roll), -G_MPS2 * np.cos(roll)])
    w = np.column_stack([0.1 * np.cos(2 * np.pi * 0.3 * t), 0.02 * np.sin(t), 0.2 * np.sin(0.5 * t)])
    whole = svc_sickness(f, w, dt)
    state = SvcState.start(f[0], dt)
    parts, a = [], 0
    for size in (1, 7, 500, 3, 4000, len(t)):
        parts.append(svc_sickness(f[a:a + size], w[a:a + size], dt, state=state).msi_pct)
        a += size
        if a >= len(t):
            break
    np.testing.assert_allclose(np.concatenate(parts), whole.msi_pct, rtol=1e-12, atol=1e-15)
    with pytest.raises(CueingError, match="sickness state"):
        svc_sickness(f[:5], w[:5], 0.02, state=state)


def test_linear_model_is_the_jacobian_of_the_nonlinear_one():
    """svc_linear_model against central differences of the 6-DOF model's right-hand side at rest
    (upright and tilted by 0.2 rad: the rest state of any constant specific force)."""
    from hil.sickness import _svc_rhs, svc_linear_model, svc_rest_state

    p = SicknessParams()
    k = np.array([p.k_a, p.k_omega, p.k_omega_c_per_s, p.k_v_c_per_s, p.k_a_c_per_s, p.tau_d_s, p.tau_a_s,
                  p.tau_lp_s, 1.0 / G_MPS2 ** 2])

    def rhs(x, f, w):
        dx = np.zeros(18)
        _svc_rhs(x, f, w, k, np.zeros(3), dx)
        return dx

    for f0 in (np.array([0.0, 0.0, -G_MPS2]), G_MPS2 * np.array([math.sin(0.2), 0.0, -math.cos(0.2)])):
        a, b, c = svc_linear_model(p, f0)
        x0, w0, h = svc_rest_state(f0), np.zeros(3), 1e-5
        assert np.abs(rhs(x0, f0, w0)).max() == 0.0                  # an equilibrium
        for i in range(18):
            e = np.zeros(18)
            e[i] = h
            assert np.abs((rhs(x0 + e, f0, w0) - rhs(x0 - e, f0, w0)) / (2 * h) - a[:, i]).max() < 1e-7
        for i in range(6):
            e = np.zeros(6)
            e[i] = h
            fd = (rhs(x0, f0 + e[:3], w0 + e[3:]) - rhs(x0, f0 - e[:3], w0 - e[3:])) / (2 * h)
            assert np.abs(fd - b[:, i]).max() < 1e-7
        assert np.array_equal(c @ x0, np.zeros(3))


def test_linear_conflict_is_the_nonlinear_one_to_second_order():
    """Feed a mixed motion (surge, sway and heave, roll and pitch tilt of gravity, yaw rate) of
    amplitude eps to the nonlinear model (svc_advance sample by sample) and to the linear model
    (scipy's lsim, whose input is linear between samples as the RK4 loop's). The terms the
    linearisation drops are the verticals' tilt from upright times the conflict, so the
    difference is at most the largest tilt of the specific force (rad) times the peak conflict;
    and halving eps quarters it (3..5x: the error of a linearisation is second order)."""
    from scipy.signal import lsim

    from hil.sickness import SvcState, svc_advance, svc_linear_model

    dt = 0.01
    t = np.arange(0.0, 20.0, dt)
    a, b, c = svc_linear_model()

    def motion(eps):
        roll, pitch = eps * np.sin(2 * math.pi * 0.2 * t), eps * np.sin(2 * math.pi * 0.13 * t + 1.0)
        f = np.column_stack([G_MPS2 * np.sin(pitch) + 20 * eps * np.sin(2 * math.pi * 0.3 * t),
                             -G_MPS2 * np.sin(roll) + 15 * eps * np.cos(2 * math.pi * 0.25 * t) - 15 * eps,
                             -G_MPS2 * np.cos(roll) * np.cos(pitch) + 10 * eps * np.sin(2 * math.pi * 0.5 * t)])
        w = np.column_stack([np.gradient(roll, dt), np.gradient(pitch, dt), 10 * eps * np.sin(2 * math.pi * 0.1 * t)])
        return f, w

    def diff(eps):
        f, w = motion(eps)
        state = SvcState.start(np.array([0.0, 0.0, -G_MPS2]), dt)
        svc_advance(state, np.array([0.0, 0.0, -G_MPS2]), np.zeros(3))     # at rest before the motion
        nl = np.array([svc_advance(state, fi, wi) for fi, wi in zip(f, w)])
        u = np.vstack([np.zeros(6), np.hstack([f - (0.0, 0.0, -G_MPS2), w])])
        _, lin, _ = lsim((a, b, c, np.zeros((3, 6))), u, np.arange(len(u)) * dt)
        tilt = np.max(np.arctan2(np.hypot(f[:, 0], f[:, 1]), -f[:, 2]))
        return np.abs(nl - lin[1:]).max(), np.abs(lin).max(), tilt

    e1, peak, tilt = diff(0.02)
    e2, _, _ = diff(0.01)
    assert peak > 0.1
    assert e1 < tilt * peak
    assert 3.0 < e1 / e2 < 5.0
