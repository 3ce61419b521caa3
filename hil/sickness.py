"""Motion sickness from head motion: the subjective-vertical-conflict (SVC) models.

Two models, both from the head's specific force f (m/s²) and angular velocity ω (rad/s):

* :func:`svc_sickness`, the **6-DOF SVC model** (Bos & Bles 1998 structure, extended to six
  degrees of freedom by Kamiji et al. 2007 and Wada et al. 2018), parameters
  :class:`SicknessParams` (defaults: IN1 of Inoue, Liu & Wada, SAE 2023-01-0176; the bench
  config's ``[metrics.sickness]``);
* :func:`vertical_sickness`, the **1-DOF vertical model** of Bos & Bles (1998), parameters
  :class:`VerticalParams`, the reference of the validation against O'Hanlon & McCauley (1974).

Both give the conflict (m/s²), the motion sickness incidence MSI(t) (%, the share of people who
would vomit) and a MISC estimate (:func:`misc_estimate`). Equations, sources and limits:
``docs/metrics.md`` "Motion sickness"; sources in ``docs/references.md``.

**Conventions.** The inputs are the bench's head signals: specific force ``f = a − g`` in the
head frame, z down, so at rest ``f = (0, 0, −g)`` (the reaction to gravity, pointing up); ω in
rad/s in the same right-handed frame. The SVC papers write the otolith input as the
gravito-inertial acceleration "f = a + g" with g the upward 1-g vector (z up): the same physical
vector (the upward reaction at rest). The 6-DOF equations are written on vectors (differences,
norms, cross products of a right-handed frame), so they hold in our frame as they stand; the
internal gravity estimate ĝ is the *gravity part of the specific force* (at rest (0, 0, −g)),
and the model starts adapted to the first sample (ĝ = v_s = v̂_s = f₀, no conflict).

**6-DOF equations** (continuous time, head frame; no efference copy: a passive passenger)::

    sense organs      f_s = f                          (otoliths, unity)
                      ω_s = SCC(ω),  SCC = τd s/(τd s + 1)
                      v_s = LP(f_s), LP  = 1/(τ s + 1)  (sensed vertical)
    internal model    f̂ = ĝ + â,  v̂_s = LP(f̂),  ω̂_s = SCC(ω̂)
    conflicts         Δf = f_s − f̂,  Δω = ω_s − ω̂_s,  Δv = v_s − v̂_s
    estimates         ω̂  = K_ω Δω + K_ωc (v_s × v̂_s)/g²
                      dĝ/dt = −ω̂ × ĝ                    (a world-fixed vector in the head frame)
                      â  = K_a Δf + z,   dz/dt = K_ac Δf + K_vc Δv − z/τa
    sickness          h = (|Δv|/b)ⁿ / (1 + (|Δv|/b)ⁿ),   MSI = P·h/(τI s + 1)²

The algebraic loops (ω̂ through SCC(ω̂), â through Δf) are solved exactly
(``ω̂ = (K_ω(ω_s + x̂) + K_ωc X)/(1 + K_ω)`` with x̂ the internal canal's low-pass state,
``Δf = (f − ĝ − z)/(1 + K_a)``). On pure vertical motion Δv, ĝ and ω̂ stay vertical and zero,
and the translational loop is the 1-DOF one with ``â = K_a Δf + (K_ac Δf + K_vc Δv)/(s + 1/τa)``;
with K_a = K_ac = 0 and τa → ∞ it *is* the 1-DOF model with K = K_vc. Three choices are this
module's reading of the IN1 structure from its parameter names (the published equations were not
at hand; ``docs/metrics.md`` "Limits" says so): the roles of K_ac and τa (an integral
otolith-conflict feedback and its leak), and the vertical-alignment term's scale, the cross
product taken in units of g² so that K_ωc is a rate (1/s).

**1-DOF equations** (Bos & Bles 1998 structure as read here: the vertical conflict is fed back,
integrated, into the internal model's acceleration)::

    v_s = LP(g + a),  v̂_s = LP(g + â),  dâ/dt = K Δv,  Δv = v_s − v̂_s
    =>  Δv = s / (τ s² + s + K) · a

then the same Hill function and second-order lag as above.

**Discretisation.** The 6-DOF model is nonlinear (cross products): classical Runge–Kutta 4 at the
sample period (in substeps of at most 10 ms for a coarser series) with the input linearly
interpolated between samples, compiled with numba; at 100 Hz its step is converged (the test
halves it: the MSI of a 10 min mixed drive moves by < 1e-3 percentage points). The 1-DOF conflict transfer
function and the MSI lag are linear: exact zero-order-hold discretisations
(``scipy.signal.cont2discrete``, ``lfilter``), one vectorised pass each. The conflict at sample k
is a function of the state at k (no feedthrough).
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from numba import njit
from scipy.signal import cont2discrete, lfilter

from hil.config import check_range
from hil.config.bench import SicknessParams
from hil.constants import G_MPS2
from hil.errors import CueingError

__all__ = ["SicknessParams", "VerticalParams", "SicknessResult", "SvcState", "svc_sickness", "vertical_sickness",
           "msi_from_conflict", "misc_estimate", "sickness_summary", "params_from_dict", "warm_up",
           "svc_advance", "svc_rest_state", "svc_linear_model", "MISC_PER_MSI_PCT", "SVC_STATE_NAMES"]

#: The 6-DOF model's 18 states in their order (3 each: x, y, z): the canal's low-pass state x_ω,
#: the sensed vertical v_s, the internal canal's state x̂_ω, the expected vertical v̂_s, the
#: gravity estimate ĝ and the integral part z of the acceleration estimate.
SVC_STATE_NAMES = ("x_w", "v_s", "x_w_hat", "v_s_hat", "g_hat", "z")

#: Longest RK4 step of the 6-DOF model, s: a coarser series is integrated in substeps of at most
#: this (its input interpolated linearly), so the result does not depend on the trace rate.
MAX_STEP_S = 0.01
#: MISC estimate per MSI percentage point (see :func:`misc_estimate`).
MISC_PER_MSI_PCT = 0.1


@dataclass(frozen=True)
class VerticalParams:
    """Parameters of the 1-DOF vertical model (Bos & Bles 1998 structure).

    The defaults are fitted *here* (least squares, frequency domain) to O'Hanlon & McCauley's
    formula at 2 h over 0.08–0.7 Hz and 0.05–0.3 g RMS where it gives 2–80 %, with P, τI and n as
    in the paper's family (85 %, 720 s, 2): Bos & Bles fitted their own values to the same data,
    which were not at hand; ``docs/metrics.md`` says so.
    """

    #: K: gain of the integrated conflict feedback, 1/s.
    k_per_s: float = 1.23
    #: τ: low-pass time constant of the vertical, s.
    tau_lp_s: float = 1.31
    #: b: conflict at which the Hill function is 1/2, m/s².
    b_mps2: float = 0.98
    #: P: asymptotic MSI, %.
    p_pct: float = 85.0
    #: τI: time constant of the second-order lag conflict -> MSI, s.
    tau_i_s: float = 720.0
    #: n: Hill exponent.
    hill_n: float = 2.0
    #: g: gravity, m/s² (the vertical's rest value).
    g_mps2: float = G_MPS2

    def __post_init__(self) -> None:
        check_range("k_per_s", self.k_per_s, 0.0, 1e3, lo_open=True, unit="1/s")
        check_range("tau_lp_s", self.tau_lp_s, 0.0, 1e3, lo_open=True, unit="s")
        check_range("b_mps2", self.b_mps2, 0.0, 100.0, lo_open=True, unit="m/s^2")
        check_range("p_pct", self.p_pct, 0.0, 100.0, lo_open=True, unit="%")
        check_range("tau_i_s", self.tau_i_s, 0.0, 1e5, lo_open=True, unit="s")
        check_range("hill_n", self.hill_n, 0.5, 10.0)


@dataclass(frozen=True)
class SicknessResult:
    """The sickness of one head-motion series, sampled as its input.

    Attributes
    ----------
    conflict_mps2 : (n,)
        |Δv|, the norm of the vertical conflict, m/s².
    msi_pct : (n,)
        Motion sickness incidence, %.
    misc : (n,)
        MISC estimate (0–10; :func:`misc_estimate`).
    """

    conflict_mps2: np.ndarray
    msi_pct: np.ndarray
    misc: np.ndarray = field(repr=False)


def _check_period(dt_s: float) -> float:
    if not (isinstance(dt_s, numbers.Real) and not isinstance(dt_s, bool) and math.isfinite(dt_s)
            and 0 < dt_s <= 1.0):
        raise CueingError(f"sickness dt_s: expected a period in (0, 1] s, found {dt_s!r}")
    return float(dt_s)


def _check_series(name: str, x: np.ndarray, cols: int | None) -> np.ndarray:
    x = np.asarray(x, float)
    shape_ok = x.ndim == 2 and x.shape[1] == cols if cols else x.ndim == 1
    if not shape_ok:
        want = f"(n, {cols})" if cols else "(n,)"
        raise CueingError(f"sickness {name}: expected shape {want}, found {x.shape}")
    bad = np.flatnonzero(~np.isfinite(x).reshape(len(x), -1).all(axis=1))
    if bad.size:
        raise CueingError(f"sickness {name}: row {bad[0]} is not finite: {x[bad[0]]!r}")
    return x


def misc_estimate(msi_pct: np.ndarray | float) -> np.ndarray:
    """A MISC estimate from the MSI: ``MISC ≈ MSI/10``, clipped to [0, 10].

    No published mapping from MSI to the MISC rating (0 no symptoms … 6 light nausea … 10
    vomiting) is known to this module: the SVC literature that predicts MISC refits the model's
    output gain P to MISC ratings instead. This linear rescaling (100 % MSI, everyone vomits, to
    MISC 10, vomiting) is an **estimate** for ordering runs, not a calibrated rating.
    """
    return np.clip(MISC_PER_MSI_PCT * np.asarray(msi_pct, float), 0.0, 10.0)


def msi_from_conflict(conflict_mps2: np.ndarray, dt_s: float, *, p_pct: float, tau_i_s: float,
                      b_mps2: float, hill_n: float, zi: np.ndarray | None = None) -> np.ndarray:
    """MSI (%) from the conflict norm: Hill function, then ``P/(τI s + 1)²`` (exact ZOH), from 0
    (or from the filter state ``zi`` (2,), advanced in place: block-by-block use)."""
    c = np.abs(np.asarray(conflict_mps2, float)) / b_mps2
    with np.errstate(over="ignore", invalid="ignore"):
        cn = c ** hill_n
        # (a conflict so large that c**n overflows is the Hill function's saturation, 1, not inf/inf)
        h = np.where(np.isinf(cn), 1.0, cn / (1.0 + cn))
    b, a = _msi_lag(float(dt_s), float(p_pct), float(tau_i_s))
    if zi is None:
        return lfilter(b, a, h)
    y, zi[:] = lfilter(b, a, h, zi=zi)
    return y


@functools.lru_cache(maxsize=16)
def _msi_lag(dt_s: float, p_pct: float, tau_i_s: float) -> tuple[np.ndarray, np.ndarray]:
    """ZOH of ``P/(τI s + 1)²`` as ``(b, a)`` in z⁻¹ (no feedthrough), read-only."""
    b, a, _ = cont2discrete(([p_pct], [tau_i_s ** 2, 2 * tau_i_s, 1.0]), dt_s, method="zoh")
    b = np.array(b, float).ravel()
    b[0] = 0.0                                   # strictly proper: no feedthrough
    a = np.array(a, float).ravel()
    b.setflags(write=False)
    a.setflags(write=False)
    return b, a


def warm_up() -> None:
    """Compile (or load from numba's on-disk cache) the 6-DOF model's loop now: a caller about to
    run it next to a real-time loop (the live console's reader) pays this before the run, not
    while the loop needs the interpreter."""
    f = np.tile((0.0, 0.0, -G_MPS2), (2, 1))
    svc_sickness(f, np.zeros((2, 3)), MAX_STEP_S)


@njit(cache=True, nogil=True)
def _svc_rhs(x, f, w, k, wh, dx):
    """Time derivative of the 18 states [x_ω, v_s, x̂_ω, v̂_s, ĝ, z] (3 each) into ``dx``, for the
    input ``f``, ``w`` (3,); ``k`` the gains and time constants; ``wh`` (3,) scratch for ω̂. No
    allocation per call."""
    ka, kw, kwc, kvc, kac = k[0], k[1], k[2], k[3], k[4]
    tau_d, tau_a, tau, inv_g2 = k[5], k[6], k[7], k[8]
    # ω̂ needs the cross product v_s × v̂_s (in units of g²).
    vs0, vs1, vs2 = x[3], x[4], x[5]
    vh0, vh1, vh2 = x[9], x[10], x[11]
    c0, c1, c2 = vs1 * vh2 - vs2 * vh1, vs2 * vh0 - vs0 * vh2, vs0 * vh1 - vs1 * vh0
    for j in range(3):
        xw, vs, xwh, vh, gh, z = x[j], x[3 + j], x[6 + j], x[9 + j], x[12 + j], x[15 + j]
        cj = c0 if j == 0 else (c1 if j == 1 else c2)
        e = (f[j] - gh - z) / (1.0 + ka)
        fh = gh + ka * e + z
        wh[j] = (kw * (w[j] - xw + xwh) + kwc * inv_g2 * cj) / (1.0 + kw)
        dx[j] = (w[j] - xw) / tau_d
        dx[3 + j] = (f[j] - vs) / tau
        dx[6 + j] = (wh[j] - xwh) / tau_d
        dx[9 + j] = (fh - vh) / tau
        dx[15 + j] = kac * e + kvc * (vs - vh) - z / tau_a
    g0, g1, g2 = x[12], x[13], x[14]
    dx[12] = -(wh[1] * g2 - wh[2] * g1)
    dx[13] = -(wh[2] * g0 - wh[0] * g2)
    dx[14] = -(wh[0] * g1 - wh[1] * g0)


@njit(cache=True, nogil=True)
def _svc_conflict(f, w, dt, substeps, k, x, prev, has_prev):
    """Advance the state ``x`` (18, in place) over the series and return the vertical conflict
    vector Δv (n, 3) at each sample. Sample i is reached from the previous one (``prev`` = its
    input [f, ω], updated in place; ``has_prev`` False for the very first sample, where the
    state is taken as it is) by ``substeps`` RK4 steps of ``dt/substeps`` with the input
    interpolated linearly; the conflict is read from the state at the sample (no feedthrough)."""
    n = f.shape[0]
    out = np.empty((n, 3))
    xt = np.empty(18)
    k1, k2, k3, k4 = np.empty(18), np.empty(18), np.empty(18), np.empty(18)
    fa, fm, fb = np.empty(3), np.empty(3), np.empty(3)
    wa, wm, wb = np.empty(3), np.empty(3), np.empty(3)
    wh = np.empty(3)
    h = dt / substeps
    for i in range(n):
        if has_prev:
            for s in range(substeps):
                u0, um, u1 = s / substeps, (s + 0.5) / substeps, (s + 1.0) / substeps
                for c in range(3):
                    df, dw = f[i, c] - prev[c], w[i, c] - prev[3 + c]
                    fa[c], fm[c], fb[c] = prev[c] + u0 * df, prev[c] + um * df, prev[c] + u1 * df
                    wa[c], wm[c], wb[c] = prev[3 + c] + u0 * dw, prev[3 + c] + um * dw, prev[3 + c] + u1 * dw
                _svc_rhs(x, fa, wa, k, wh, k1)
                for m in range(18):
                    xt[m] = x[m] + 0.5 * h * k1[m]
                _svc_rhs(xt, fm, wm, k, wh, k2)
                for m in range(18):
                    xt[m] = x[m] + 0.5 * h * k2[m]
                _svc_rhs(xt, fm, wm, k, wh, k3)
                for m in range(18):
                    xt[m] = x[m] + h * k3[m]
                _svc_rhs(xt, fb, wb, k, wh, k4)
                for m in range(18):
                    x[m] += h / 6.0 * (k1[m] + 2.0 * k2[m] + 2.0 * k3[m] + k4[m])
        has_prev = True
        for c in range(3):
            prev[c] = f[i, c]
            prev[3 + c] = w[i, c]
        out[i, 0] = x[3] - x[9]
        out[i, 1] = x[4] - x[10]
        out[i, 2] = x[5] - x[11]
    return out


@dataclass
class SvcState:
    """State of :func:`svc_sickness` carried from one block of samples to the next.

    Make one with :meth:`start` (or let :func:`svc_sickness` make it from the first sample);
    :func:`svc_sickness` advances it in place, so that feeding a series block by block gives the
    result of one pass. Treat the arrays as opaque.

    Attributes
    ----------
    dt_s : float
        Sample period it belongs to, s.
    params : SicknessParams
    x : (18,)
        The model's states [x_ω, v_s, x̂_ω, v̂_s, ĝ, z] (SI).
    prev : (6,)
        The last sample's input [f (m/s²), ω (rad/s)].
    msi_zi : (2,)
        The MSI lag's filter state (``lfilter`` convention, %).
    """

    dt_s: float
    params: SicknessParams
    x: np.ndarray
    prev: np.ndarray
    msi_zi: np.ndarray
    started: bool = False

    @classmethod
    def start(cls, f0_mps2, dt_s: float, params: SicknessParams = SicknessParams()) -> "SvcState":
        """Adapted to a constant specific force ``f0_mps2`` (3,) with no rotation: no conflict."""
        f0 = np.asarray(f0_mps2, float)
        if f0.shape != (3,) or not np.all(np.isfinite(f0)):
            raise CueingError(f"sickness start f0_mps2: expected 3 finite values (m/s^2), found {f0_mps2!r}")
        x = np.zeros(18)
        x[3:6] = x[9:12] = x[12:15] = f0
        return cls(_check_period(dt_s), params, x, np.zeros(6), np.zeros(2))


def svc_rest_state(f0_mps2=(0.0, 0.0, -G_MPS2)) -> np.ndarray:
    """The 18 states (:data:`SVC_STATE_NAMES`) adapted to a constant specific force ``f0_mps2``
    with no rotation (no conflict): the equilibrium :func:`svc_linear_model` linearises about."""
    x = np.zeros(18)
    x[3:6] = x[9:12] = x[12:15] = np.asarray(f0_mps2, float)
    return x


def _skew(v: np.ndarray) -> np.ndarray:
    """(3, 3) matrix of ``a -> v × a``."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def svc_linear_model(params: SicknessParams = SicknessParams(), f0_mps2=(0.0, 0.0, -G_MPS2)
                     ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The 6-DOF model (module docstring) linearised about its rest state adapted to ``f0_mps2``
    (:func:`svc_rest_state`; default upright at rest): ``δx' = A δx + B [δf, ω]``, ``Δv = C δx``.

    The deviations from rest are ``δx = x − x_rest`` (18 states, :data:`SVC_STATE_NAMES`) and
    ``δf = f − f0``, ω (rad/s). At rest ``v_s = v̂_s = ĝ = f0`` and ω̂ = 0, so the two products
    of the model are to first order ``v_s × v̂_s ≈ (δv_s − δv̂_s) × f0`` and
    ``−ω̂ × ĝ ≈ f0 × ω̂``; every other equation is linear already. The rest state is an
    equilibrium (no affine term); the neglected terms are quadratic in the deviations (the
    tilt of ĝ and of the verticals times ω̂ or the conflict), so the linear conflict's relative
    error grows with the tilt of the subjective vertical away from ``f0`` (a few percent per
    degree; ``tests/test_sickness.py`` checks it against the nonlinear model).

    Returns
    -------
    A : (18, 18), B : (18, 6) (columns δf then ω), C : (3, 18) (the conflict vector Δv, m/s²)
    """
    p = params
    f0 = np.asarray(f0_mps2, float)
    i3 = np.eye(3)
    xw, vs, xwh, vh, gh, zz = (slice(3 * i, 3 * i + 3) for i in range(6))
    ka, kw, kwc, kvc, kac = p.k_a, p.k_omega, p.k_omega_c_per_s, p.k_v_c_per_s, p.k_a_c_per_s
    td, ta, tau = p.tau_d_s, p.tau_a_s, p.tau_lp_s
    # the algebraic parts as rows on [x (18) | f (3) | w (3)]
    e = np.zeros((3, 24))                        # Δf = (f − ĝ − z) / (1 + K_a)
    e[:, 18:21] = i3 / (1 + ka)
    e[:, gh] = e[:, zz] = -i3 / (1 + ka)
    fh = ka * e                                  # f̂ = ĝ + K_a Δf + z
    fh[:, gh] += i3
    fh[:, zz] += i3
    cross = np.zeros((3, 24))                    # v_s × v̂_s ≈ (δv_s − δv̂_s) × f0 = −f0 × (δv_s − δv̂_s)
    cross[:, vs] = -_skew(f0)
    cross[:, vh] = _skew(f0)
    wh = kwc / G_MPS2 ** 2 * cross               # ω̂ = (K_ω (ω − x_ω + x̂_ω) + K_ωc X / g²) / (1 + K_ω)
    wh[:, 21:24] += kw * i3
    wh[:, xw] -= kw * i3
    wh[:, xwh] += kw * i3
    wh /= 1 + kw
    d = np.zeros((18, 24))
    d[xw, 21:24] = i3 / td
    d[xw, xw] -= i3 / td
    d[vs, 18:21] = i3 / tau
    d[vs, vs] -= i3 / tau
    d[xwh] = wh / td
    d[xwh, xwh] -= i3 / td
    d[vh] = fh / tau
    d[vh, vh] -= i3 / tau
    d[gh] = _skew(f0) @ wh                       # dĝ/dt = −ω̂ × ĝ ≈ f0 × ω̂
    d[zz] = kac * e
    d[zz, vs] += kvc * i3
    d[zz, vh] -= kvc * i3
    d[zz, zz] -= i3 / ta
    c = np.zeros((3, 18))
    c[:, vs] = i3
    c[:, vh] = -i3
    return d[:, :18], d[:, 18:], c


def svc_advance(state: SvcState, f_mps2: np.ndarray, omega_radps: np.ndarray) -> np.ndarray:
    """Advance ``state`` (in place) by one sample of head motion (``f_mps2``, ``omega_radps``,
    (3,) each) and return the conflict vector Δv (3,) at it: :func:`svc_sickness` for one sample
    without the MSI and the checks of a series (for a caller that feeds the model every period,
    the MPC's sickness term). The inputs must be finite (not checked)."""
    p = state.params
    k = np.array([p.k_a, p.k_omega, p.k_omega_c_per_s, p.k_v_c_per_s, p.k_a_c_per_s, p.tau_d_s,
                  p.tau_a_s, p.tau_lp_s, 1.0 / G_MPS2 ** 2])
    substeps = max(1, math.ceil(state.dt_s / MAX_STEP_S - 1e-9))
    f = np.asarray(f_mps2, float).reshape(1, 3)
    w = np.asarray(omega_radps, float).reshape(1, 3)
    dv = _svc_conflict(f, w, state.dt_s, substeps, k, state.x, state.prev, state.started)
    state.started = True
    return dv[0]


def svc_sickness(f_mps2: np.ndarray, omega_radps: np.ndarray, dt_s: float,
                 params: SicknessParams = SicknessParams(), state: SvcState | None = None) -> SicknessResult:
    """The 6-DOF SVC model (module docstring) over a whole head-motion series.

    Parameters
    ----------
    f_mps2 : (n, 3)
        Specific force at the head, m/s² (z down; (0, 0, −g) at rest).
    omega_radps : (n, 3)
        Angular velocity at the head, rad/s.
    dt_s : float
        Sample period, s, in (0, 1] (integrated in RK4 steps of at most :data:`MAX_STEP_S`).
    params : SicknessParams
    state : SvcState, optional
        Go on from this state and advance it in place (block-by-block use, e.g. the live
        console: the same result as one pass). None starts adapted to the first sample.

    Returns
    -------
    SicknessResult
        Started adapted to the first sample, a series constant from the start (at rest, or in
        any constant specific force) has zero conflict and MSI throughout.
    """
    dt = _check_period(dt_s)
    f = _check_series("f_mps2", f_mps2, 3)
    w = _check_series("omega_radps", omega_radps, 3)
    if w.shape != f.shape:
        raise CueingError(f"sickness: f_mps2 {f.shape} and omega_radps {w.shape} differ in shape")
    if len(f) == 0:
        empty = np.zeros(0)
        return SicknessResult(empty, empty, empty)
    if state is None:
        state = SvcState.start(f[0], dt, params)
    elif (state.dt_s, state.params) != (dt, params):
        raise CueingError(f"sickness state: expected one made for dt_s={dt} s and these params, found "
                          f"dt_s={state.dt_s} s{'' if state.params == params else ' and other params'}")
    p = params
    k = np.array([p.k_a, p.k_omega, p.k_omega_c_per_s, p.k_v_c_per_s, p.k_a_c_per_s, p.tau_d_s,
                  p.tau_a_s, p.tau_lp_s, 1.0 / G_MPS2 ** 2])
    substeps = max(1, math.ceil(dt / MAX_STEP_S - 1e-9))
    dv = _svc_conflict(np.ascontiguousarray(f), np.ascontiguousarray(w), dt, substeps, k, state.x, state.prev,
                       state.started)
    state.started = True
    with np.errstate(over="ignore", invalid="ignore"):
        c = np.sqrt(np.sum(dv * dv, axis=1))
    msi = msi_from_conflict(c, dt, p_pct=p.p_pct, tau_i_s=p.tau_i_s, b_mps2=p.b_mps2, hill_n=p.hill_n,
                            zi=state.msi_zi)
    return SicknessResult(c, msi, misc_estimate(msi))


def vertical_sickness(f_z_mps2: np.ndarray, dt_s: float, params: VerticalParams = VerticalParams()) -> SicknessResult:
    """The 1-DOF vertical model (module docstring) over a series of vertical specific force.

    Parameters
    ----------
    f_z_mps2 : (n,)
        Specific force along the head's z axis (down), m/s²: −g at rest; the model's upward
        vertical is ``−f_z``, its acceleration the deviation ``−(f_z − f_z[0])`` (it starts
        adapted to the first sample).
    dt_s : float
        Sample period, s, in (0, 1].
    """
    dt = _check_period(dt_s)
    fz = _check_series("f_z_mps2", f_z_mps2, None)
    if len(fz) == 0:
        empty = np.zeros(0)
        return SicknessResult(empty, empty, empty)
    p = params
    a_up = -(fz - fz[0])
    b, a, _ = cont2discrete(([1.0, 0.0], [p.tau_lp_s, 1.0, p.k_per_s]), dt, method="zoh")
    b = np.asarray(b, float).ravel()
    b[0] = 0.0
    c = np.abs(lfilter(b, np.asarray(a, float).ravel(), a_up))
    msi = msi_from_conflict(c, dt, p_pct=p.p_pct, tau_i_s=p.tau_i_s, b_mps2=p.b_mps2, hill_n=p.hill_n)
    return SicknessResult(c, msi, misc_estimate(msi))


def params_from_dict(values: Mapping[str, Any] | None) -> SicknessParams:
    """The parameters a run wrote (``summary.json["sickness"]["params"]``), or IN1 when they are
    absent or unreadable (an older or edited summary): for plots of a finished run."""
    if isinstance(values, Mapping):
        try:
            return SicknessParams(**values)
        except (TypeError, ValueError):
            pass
    return SicknessParams()


def sickness_summary(car: SicknessResult, platform: SicknessResult) -> dict:
    """The ``sickness`` entry of ``summary.json``: per head (``car``, ``platform``) the MSI at the
    end and its peak (%), the MISC estimate at the end and the peak conflict (m/s²); ``added``
    the platform's minus the car's (the sickness the simulator adds; negative: it takes away)."""
    def one(r: SicknessResult) -> dict:
        if len(r.msi_pct) == 0:
            return {"msi_end_pct": None, "msi_peak_pct": None, "misc_estimate": None, "conflict_peak_mps2": None}
        if not np.all(np.isfinite(r.msi_pct)):
            # a head motion far beyond any vehicle's (hostile telemetry of 1e12 m/s^2) overflows the
            # model's states: no number, and the reason, instead of NaN
            return {"msi_end_pct": None, "msi_peak_pct": None, "misc_estimate": None, "conflict_peak_mps2": None,
                    "error": "the head motion overflows the SVC model (its conflict is not finite)"}
        return {"msi_end_pct": float(r.msi_pct[-1]), "msi_peak_pct": float(np.max(r.msi_pct)),
                "misc_estimate": float(r.misc[-1]), "conflict_peak_mps2": float(np.max(r.conflict_mps2))}

    c, p = one(car), one(platform)
    added = {k: (None if c[k] is None or p[k] is None else p[k] - c[k])
             for k in ("msi_end_pct", "msi_peak_pct", "misc_estimate")}
    return {"car": c, "platform": p, "added": added}
