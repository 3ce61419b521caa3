"""Vestibular perception model: semicircular canals and otoliths.

Source: Augusto & Loureiro, *Motion Cueing in the Chalmers Driving Simulator: an MPC approach*,
Chalmers, 2009, §2.4 and §2.6 (Tables 2.1/2.2, eqs. 2.23–2.26, 2.38, 2.47, 2.50); the equations,
parameters and the choices below are in ``docs/models.md`` ("Vestibular perception").

Two forms of the same model:

* **linear** state-space matrices (pure functions, continuous time) for the MPC plant:
  :func:`canal_state_space` (thesis eq. 2.38), :func:`otolith_state_space` (eq. 2.47),
  :func:`vestibular_state_space` (block diagonal) and :func:`tilt_input_matrix` (eq. 2.50);
* the **nonlinear** evaluation form with dead zones (thesis Fig. 2.7/2.8, eqs. 2.23–2.26):
  :func:`perceive`, one vectorised pass over a block of recorded head-motion samples, with an
  optional carried :class:`PerceptionState` (from :func:`steady_state`) so that a caller can run
  it block by block (a live view, a streaming observer) and get the result of one pass.

Transfer functions per axis (s in 1/s, times in s)::

    canal    ω -> ω̂ :  TL·TA·s² / ((TA s+1)(TL s+1)(TS s+1))
                     = [TL s / ((TL s+1)(TS s+1))]  ->  dead zone  ->  [TA s / (TA s+1)]
                          Block-A (cupula)                              Block-B (adaptation)
    otolith  f -> f̂ :  K(τa s+1) / ((τl s+1)(τs s+1))
                     = [K τa / ((τl s+1)(τs s+1))]  ->  dead zone  ->  [s + 1/τa]
                          Block-A (mechanics, eq. 2.25)                 Block-B (neural, eq. 2.26)

Inputs are the angular velocity ω (rad/s) and the specific force f = a − g (m/s², z down, at
rest (0, 0, −g)) at the head. The otolith model of the nonlinear form acts on the deviation of
f from the 1-g rest value (0, 0, −g), exactly as the linear form does through H, whose constant
−g in z is dropped (eq. 2.50): at rest the felt specific force is (0, 0, 0).

**Discretisation.** Block-A of both organs and the canal Block-B are discretised exactly for a
zero-order-hold input (ZOH) and run as linear filters over the series
(``scipy.signal.lfilter``); the otolith Block-B is the backward difference of eq. 2.26,
``f̂_k = (d_k − d_{k−1})/dt + d_k/τa``. No block feeds back, so the dead zone is applied
element-wise between two filter passes. Without an explicit state the series starts at the
steady state of its first sample's specific force with zero angular velocity.

**Dead-zone form (a choice; the thesis only says felt signals below threshold are zero).** Each
axis uses a *shifted* (soft-threshold) dead zone on the Block-A output y:
``dz(y) = sign(y)·max(|y| − threshold, 0)``. It is continuous, so the otolith's Block-B (a
backward-difference derivative, gain τa/dt ≈ 1320 at 100 Hz) cannot turn the jump of an
unshifted dead zone into a spike of hundreds of m/s²; the price is that a supra-threshold
signal is felt smaller by the threshold. As in the thesis, the thresholds of Tables 2.1/2.2 act
on the Block-A outputs: the canal Block-A has unit gain between 1/TL and 1/TS, so its threshold
is in felt rad/s; the otolith Block-A is that of eq. 2.25 (DC gain K·τa) followed by eq. 2.26,
so a sustained specific-force change is felt once it exceeds threshold/(K·τa) ≈ 0.03 m/s², and
a 0.5 Hz one once its amplitude exceeds ≈ 1.2 m/s² (an unshifted split with Block-A = K/(...)
would feel no lateral force at 0.5 Hz below 16 m/s²).
"""

from __future__ import annotations

import functools
import math
import numbers
from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag
from scipy.signal import cont2discrete, lfilter, lfilter_zi

from hil.config import check_range
from hil.constants import G_MPS2
from hil.errors import CueingError

__all__ = ["VestibularParams", "canal_state_space", "otolith_state_space",
           "vestibular_state_space", "tilt_input_matrix", "dead_zone", "PerceptionState", "steady_state",
           "perceive"]

StateSpace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class VestibularParams:
    """Vestibular model coefficients: thesis Table 2.1 (canals) and Table 2.2 (otoliths).

    Per-axis tuples are ordered (x, y, z) = (roll, pitch, yaw) for the canals and
    (surge, sway, heave) for the otoliths.
    """

    #: Canal long time constant TL per axis, s (Table 2.1).
    tl_s: tuple[float, float, float] = (6.1, 5.3, 10.2)
    #: Canal short time constant TS, s.
    ts_s: float = 0.1
    #: Canal adaptation time constant TA, s.
    ta_s: float = 30.0
    #: Canal thresholds per axis, rad/s (Table 2.1: 3.0, 3.6, 2.6 °/s).
    thresholds_radps: tuple[float, float, float] = tuple(math.radians(v) for v in (3.0, 3.6, 2.6))
    #: Otolith long time constant τl, s (Table 2.2).
    tau_l_s: float = 5.33
    #: Otolith short time constant τs, s.
    tau_s_s: float = 0.66
    #: Otolith lead (neural) time constant τa, s.
    tau_a_s: float = 13.2
    #: Otolith static gain K, dimensionless.
    k: float = 0.4
    #: Otolith thresholds per axis, m/s² (Table 2.2).
    thresholds_mps2: tuple[float, float, float] = (0.17, 0.17, 0.28)
    #: Gravity, m/s² (the otolith input is f − (0, 0, −g)).
    g_mps2: float = G_MPS2

    def __post_init__(self) -> None:
        for name in ("tl_s", "thresholds_radps", "thresholds_mps2"):
            if len(getattr(self, name)) != 3:
                raise ValueError(f"{name}: expected 3 values (x, y, z), found {len(getattr(self, name))}")
        for i, v in enumerate(self.tl_s):
            check_range(f"tl_s[{i}]", v, 0.5, 100.0, unit="s")
        check_range("ts_s", self.ts_s, 0.001, 5.0, unit="s")
        check_range("ta_s", self.ta_s, 1.0, 1000.0, unit="s")
        check_range("tau_l_s", self.tau_l_s, 0.1, 100.0, unit="s")
        check_range("tau_s_s", self.tau_s_s, 0.01, 10.0, unit="s")
        check_range("tau_a_s", self.tau_a_s, 0.0, 100.0, lo_open=True, unit="s")
        check_range("k", self.k, 0.0, 10.0, lo_open=True)
        check_range("g_mps2", self.g_mps2, 9.0, 10.5, unit="m/s^2")
        for i, v in enumerate(self.thresholds_radps):
            check_range(f"thresholds_radps[{i}]", v, 0.0, 1.0, unit="rad/s")
        for i, v in enumerate(self.thresholds_mps2):
            check_range(f"thresholds_mps2[{i}]", v, 0.0, 5.0, unit="m/s^2")
        for i, tl in enumerate(self.tl_s):
            if tl <= self.ts_s:
                raise ValueError(f"tl_s[{i}]: expected > ts_s = {self.ts_s} s, found {tl} s")
        if self.tau_l_s <= self.tau_s_s:
            raise ValueError(f"tau_l_s: expected > tau_s_s = {self.tau_s_s} s, found {self.tau_l_s} s")


# ---------------------------------------------------------------------------------------------
# Linear form (continuous time), for the MPC.

def canal_state_space(tl_s: float, ts_s: float, ta_s: float) -> StateSpace:
    """One semicircular canal, thesis eq. 2.38 (observer canonical form).

    ``TL·TA·s² / ((TA s+1)(TL s+1)(TS s+1)) = (1/TS)s² / (s³ + a2 s² + a1 s + a0)`` with
    a2 = 1/TA + 1/TL + 1/TS, a1 = 1/(TL TS) + 1/(TL TA) + 1/(TS TA), a0 = 1/(TL TS TA).

    Returns
    -------
    A : (3, 3), B : (3, 1), C : (1, 3), D : (1, 1)
        Input angular velocity (rad/s), output felt angular velocity (rad/s).
    """
    a2 = 1 / ta_s + 1 / tl_s + 1 / ts_s
    a1 = 1 / (tl_s * ts_s) + 1 / (tl_s * ta_s) + 1 / (ts_s * ta_s)
    a0 = 1 / (tl_s * ts_s * ta_s)
    A = np.array([[-a2, 1.0, 0.0], [-a1, 0.0, 1.0], [-a0, 0.0, 0.0]])
    B = np.array([[1 / ts_s], [0.0], [0.0]])
    C = np.array([[1.0, 0.0, 0.0]])
    return A, B, C, np.zeros((1, 1))


def otolith_state_space(k: float, tau_l_s: float, tau_s_s: float, tau_a_s: float) -> StateSpace:
    """One otolith, thesis eq. 2.47 (observer canonical form).

    ``K(τa s+1) / ((τl s+1)(τs s+1)) = (b1 s + b0) / (s² + a1 s + a0)`` with
    b1 = K τa/(τl τs), b0 = K/(τl τs), a1 = 1/τl + 1/τs, a0 = 1/(τl τs).

    Returns
    -------
    A : (2, 2), B : (2, 1), C : (1, 2), D : (1, 1)
        Input specific force (m/s²), output felt specific force (m/s²).
    """
    p = 1 / (tau_l_s * tau_s_s)
    A = np.array([[-(1 / tau_l_s + 1 / tau_s_s), 1.0], [-p, 0.0]])
    B = np.array([[k * tau_a_s * p], [k * p]])
    C = np.array([[1.0, 0.0]])
    return A, B, C, np.zeros((1, 1))


def vestibular_state_space(params: VestibularParams = VestibularParams()) -> StateSpace:
    """The whole linear vestibular model, block diagonal (thesis eqs. 2.39–2.48).

    States: 3 per canal (x, y, z), then 2 per otolith (x, y, z): 15 in all.

    Returns
    -------
    A : (15, 15), B : (15, 6), C : (6, 15), D : (6, 6)
        Inputs [ω_x ω_y ω_z f_x f_y f_z] (rad/s, m/s²); outputs [felt ω (3), felt f (3)].
    """
    blocks = [canal_state_space(tl, params.ts_s, params.ta_s) for tl in params.tl_s]
    blocks += [otolith_state_space(params.k, params.tau_l_s, params.tau_s_s, params.tau_a_s)] * 3
    A = block_diag(*(b[0] for b in blocks))
    B = block_diag(*(b[1] for b in blocks))
    C = block_diag(*(b[2] for b in blocks))
    return A, B, C, np.zeros((6, 6))


def tilt_input_matrix(g_mps2: float = G_MPS2) -> np.ndarray:
    """Small-angle specific force from Euler angles and acceleration, thesis eq. 2.50.

    ``f ≈ H·[φ θ ψ a_x a_y a_z]``: f_x = a_x + g θ, f_y = a_y − g φ, f_z = a_z (the constant
    −g of f_z dropped). Signs from eq. 2.28 (pitch up gives f_x = +g sin θ, roll right gives
    f_y = −g cos θ sin φ).

    Returns
    -------
    H : (3, 6)
    """
    return np.array([[0.0, g_mps2, 0.0, 1.0, 0.0, 0.0],
                     [-g_mps2, 0.0, 0.0, 0.0, 1.0, 0.0],
                     [0.0, 0.0, 0.0, 0.0, 0.0, 1.0]])


# ---------------------------------------------------------------------------------------------
# Nonlinear form (discrete time), for evaluation: one vectorised pass over a block of samples.

def dead_zone(y: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """Shifted dead zone per element: ``sign(y)·max(|y| − threshold, 0)`` (see module doc).

    Parameters
    ----------
    y : array
        Block-A output (rad/s for a canal, m/s² for an otolith).
    threshold : array broadcastable to ``y``
        Perception threshold, same unit as ``y``, >= 0.
    """
    return np.sign(y) * np.maximum(np.abs(y) - threshold, 0.0)


@dataclass(frozen=True)
class _Filters:
    """ZOH-exact discrete transfer functions ``(b, a)`` in z⁻¹ of the nonlinear blocks at one
    ``dt_s`` (``scipy.signal.lfilter`` coefficient convention)."""

    canal_a: tuple[tuple[np.ndarray, np.ndarray], ...]    # per axis: TL s/((TL s+1)(TS s+1))
    canal_b: tuple[np.ndarray, np.ndarray]                # TA s/(TA s+1)
    otolith_a: tuple[np.ndarray, np.ndarray]              # K τa/((τl s+1)(τs s+1)), eq. 2.25


def _zoh_tf(num: list[float], den: list[float], dt_s: float,
            strictly_proper: bool) -> tuple[np.ndarray, np.ndarray]:
    """ZOH discretisation of ``num(s)/den(s)`` as ``(b, a)`` in z⁻¹. A strictly proper transfer
    function has no feedthrough: its z⁰ numerator coefficient, zero up to rounding, is set to 0."""
    b, a, _ = cont2discrete((num, den), dt_s, method="zoh")
    b = np.array(b, float).ravel()
    a = np.array(a, float).ravel()
    if strictly_proper:
        b[0] = 0.0
    b.setflags(write=False)
    a.setflags(write=False)
    return b, a


@functools.lru_cache(maxsize=16)
def _filters(params: VestibularParams, dt_s: float) -> _Filters:
    ts = params.ts_s
    canal_a = tuple(_zoh_tf([tl, 0.0], [tl * ts, tl + ts, 1.0], dt_s, strictly_proper=True)
                    for tl in params.tl_s)
    canal_b = _zoh_tf([params.ta_s, 0.0], [params.ta_s, 1.0], dt_s, strictly_proper=False)
    tl, tsh = params.tau_l_s, params.tau_s_s
    otolith_a = _zoh_tf([params.k * params.tau_a_s], [tl * tsh, tl + tsh, 1.0], dt_s,
                        strictly_proper=True)
    return _Filters(canal_a, canal_b, otolith_a)


def _check_period(dt_s: float) -> float:
    if not (isinstance(dt_s, numbers.Real) and not isinstance(dt_s, bool) and math.isfinite(dt_s)
            and 0 < dt_s <= 0.1):
        raise CueingError(f"perception dt_s: expected a period in (0, 0.1] s, found {dt_s!r}")
    return float(dt_s)


def _zone(y: np.ndarray, threshold: np.ndarray, on: bool) -> np.ndarray:
    return dead_zone(y, threshold) if on else y


@dataclass
class PerceptionState:
    """Filter state carried by :func:`perceive` from one block of samples to the next.

    Make one with :func:`steady_state`; :func:`perceive` advances it in place. The arrays are
    the internal states of the discrete filters (``scipy.signal.lfilter`` convention, unit of
    the filter's output); treat them as opaque.

    Attributes
    ----------
    dt_s : float
        Sample period the state belongs to, s.
    params : VestibularParams
    dead_zone : bool
        Whether the state belongs to the nonlinear (True) or the linear (False) model.
    canal_a : (3, 2)
        Canal Block-A filter state per axis x, y, z.
    canal_b : (1, 3)
        Canal Block-B filter state.
    otolith_a : (2, 3)
        Otolith Block-A filter state.
    otolith_d : (3,)
        Otolith dead-zone output of the previous sample, m/s² (Block-B's backward difference).
    """

    dt_s: float
    params: VestibularParams
    dead_zone: bool
    canal_a: np.ndarray
    canal_b: np.ndarray
    otolith_a: np.ndarray
    otolith_d: np.ndarray


def steady_state(f_mps2: np.ndarray | None, dt_s: float, params: VestibularParams = VestibularParams(),
                 dead_zone: bool = True) -> PerceptionState:
    """The state at rest under a constant specific force and zero angular velocity.

    Parameters
    ----------
    f_mps2 : (3,) or None
        Constant specific force at the head, m/s²; None is the 1-g rest (0, 0, −g).
    dt_s : float
        Sample period, s, in (0, 0.1].
    params : VestibularParams
    dead_zone : bool
        False for the linear model (no thresholds).

    Returns
    -------
    PerceptionState
        Fed a constant ``f_mps2`` and ω = 0 from this state, :func:`perceive` returns a constant
        felt specific force (K times the deviation from rest, less the shifted threshold) and
        zero felt angular velocity.
    """
    dt_s = _check_period(dt_s)
    dev = np.zeros(3) if f_mps2 is None else np.asarray(f_mps2, float) - (0.0, 0.0, -params.g_mps2)
    if dev.shape != (3,) or not np.all(np.isfinite(dev)):
        raise CueingError(f"perception steady_state f_mps2: expected 3 finite values (m/s^2), "
                          f"found {f_mps2!r}")
    filt = _filters(params, dt_s)
    b, a = filt.otolith_a
    zi = np.outer(lfilter_zi(b, a), dev)
    # Block-A output in that state (K·τa·dev): with no z⁰ term it is the first filter state,
    # so the first backward difference of a constant input is exactly 0.
    y_ss = zi[0].copy()
    return PerceptionState(
        dt_s=dt_s, params=params, dead_zone=bool(dead_zone),
        canal_a=np.zeros((3, 2)), canal_b=np.zeros((1, 3)), otolith_a=zi,
        otolith_d=_zone(y_ss, np.asarray(params.thresholds_mps2, float), bool(dead_zone)))


def perceive(f_mps2: np.ndarray, omega_radps: np.ndarray, dt_s: float,
             params: VestibularParams = VestibularParams(), dead_zone: bool = True,
             state: PerceptionState | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Felt specific force and angular velocity of a block of head-motion samples.

    Per axis: Block-A (ZOH-exact discrete filter) -> shifted :func:`dead_zone` -> Block-B
    (canal: ZOH-exact ``TA s/(TA s+1)``; otolith: the backward difference of thesis eq. 2.26,
    ``f̂_k = (d_k − d_{k−1})/dt + d_k/τa``). No feedback, so each block is one vectorised
    filter pass over the series. The output at sample k depends on inputs up to k − 1 (no
    feedthrough in Block-A).

    Parameters
    ----------
    f_mps2 : (n, 3)
        Specific force at the head, m/s² (z down; (0, 0, −g) at rest).
    omega_radps : (n, 3)
        Angular velocity at the head, rad/s.
    dt_s : float
        Sample period, s, in (0, 0.1].
    params : VestibularParams
    dead_zone : bool
        False gives the linear model (same discretisation, no thresholds).
    state : PerceptionState, optional
        Start from this state and advance it in place to the end of the block, so that calling
        ``perceive`` block by block with one state gives the result of one pass over the whole
        series. None starts at :func:`steady_state` of the first sample's specific force (and
        zero angular velocity) and keeps no state.

    Returns
    -------
    felt_f : (n, 3)
        Felt specific force, m/s² (deviation from the 1-g rest).
    felt_omega : (n, 3)
        Felt angular velocity, rad/s.

    Raises
    ------
    CueingError
        Inputs not (n, 3), a non-finite row, a bad period, or a state made for another period,
        parameter set or model form.
    """
    dt_s = _check_period(dt_s)
    f = np.asarray(f_mps2, float)
    w = np.asarray(omega_radps, float)
    if f.ndim != 2 or f.shape[1] != 3 or w.shape != f.shape:
        raise CueingError(f"perceive: expected f_mps2 and omega_radps of shape (n, 3), "
                          f"found {f.shape} and {w.shape}")
    for name, arr in (("f_mps2", f), ("omega_radps", w)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        if bad.size:
            raise CueingError(f"perceive: {name} row {bad[0]} is not finite: {arr[bad[0]]!r}")
    use_zone = bool(dead_zone)
    if state is None:
        if f.shape[0] == 0:
            return np.zeros((0, 3)), np.zeros((0, 3))
        state = steady_state(f[0], dt_s, params, use_zone)
    elif (state.dt_s, state.params, state.dead_zone) != (dt_s, params, use_zone):
        raise CueingError(f"perceive state: expected one made for dt_s={dt_s} s, dead_zone={use_zone} "
                          f"and these params, found dt_s={state.dt_s} s, dead_zone={state.dead_zone}"
                          f"{'' if state.params == params else ' and other params'}")
    filt = _filters(params, dt_s)
    # Canals: Block-A per axis (TL differs), dead zone, Block-B on all three axes at once.
    th_w = np.asarray(params.thresholds_radps, float)
    y_w = np.empty_like(w)
    for i, (b, a) in enumerate(filt.canal_a):
        y_w[:, i], state.canal_a[i] = lfilter(b, a, w[:, i], zi=state.canal_a[i])
    b, a = filt.canal_b
    felt_w, state.canal_b = lfilter(b, a, _zone(y_w, th_w, use_zone), axis=0, zi=state.canal_b)
    # Otoliths: Block-A on the deviation from the 1-g rest, dead zone, backward difference.
    b, a = filt.otolith_a
    y_f, state.otolith_a = lfilter(b, a, f - (0.0, 0.0, -params.g_mps2), axis=0, zi=state.otolith_a)
    d = _zone(y_f, np.asarray(params.thresholds_mps2, float), use_zone)
    d_prev = np.vstack([state.otolith_d[None, :], d[:-1]])
    felt_f = (d - d_prev) / dt_s + d / params.tau_a_s
    if d.shape[0]:
        state.otolith_d = d[-1].copy()
    return felt_f, felt_w

