"""Vestibular perception model: semicircular canals and otoliths (seed §2.4, §2.6).

Two forms of the same model (DESIGN.md §3.3):

* **linear** state-space matrices (pure functions, continuous time) for the MPC plant:
  :func:`canal_state_space` (seed eq. 2.38), :func:`otolith_state_space` (eq. 2.47),
  :func:`vestibular_state_space` (block diagonal) and :func:`tilt_input_matrix` (eq. 2.50);
* the **nonlinear** evaluation form with dead zones (seed Fig. 2.7/2.8, eqs. 2.23–2.26):
  the stateful :class:`Perception` and the whole-series :func:`perceive`.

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
−g in z is dropped (seed eq. 2.50): at rest the felt specific force is (0, 0, 0).

**Dead-zone form (a choice; the seed only says felt signals below threshold are zero).** Each
axis uses a *shifted* (soft-threshold) dead zone on the Block-A output y:
``dz(y) = sign(y)·max(|y| − threshold, 0)``. It is continuous, so the otolith's Block-B (a
backward-difference derivative, gain τa/dt ≈ 1320 at 100 Hz) cannot turn the jump of an
unshifted dead zone into a spike of hundreds of m/s²; the price is that a supra-threshold
signal is felt smaller by the threshold. As in the seed, the thresholds of Tables 2.1/2.2 act
on the Block-A outputs: the canal Block-A has unit gain between 1/TL and 1/TS, so its threshold
is in felt rad/s; the otolith Block-A is that of eq. 2.25 (input-matrix entry K·τa/(τl τs),
DC gain K·τa) followed by eq. 2.26, ``f̂_k = (d_k − d_{k−1})/dt + d_k/τa``, so a sustained
specific-force change is felt once it exceeds threshold/(K·τa) ≈ 0.03 m/s², and a 0.5 Hz one
once it exceeds ≈ 1.2 m/s² (an unshifted split with Block-A = K/(...) would feel no lateral
force at 0.5 Hz below 16 m/s²).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.linalg import block_diag
from scipy.signal import cont2discrete

from hil.config import check_range
from hil.errors import CueingError

__all__ = ["VestibularParams", "canal_state_space", "otolith_state_space",
           "vestibular_state_space", "tilt_input_matrix", "dead_zone", "Perception", "perceive"]

StateSpace = tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]


@dataclass(frozen=True)
class VestibularParams:
    """Vestibular model coefficients: seed Table 2.1 (canals) and Table 2.2 (otoliths).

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
    g_mps2: float = 9.81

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
    """One semicircular canal, seed eq. 2.38 (observer canonical form).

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
    """One otolith, seed eq. 2.47 (observer canonical form).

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
    """The whole linear vestibular model, block diagonal (seed eqs. 2.39–2.48).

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


def tilt_input_matrix(g_mps2: float = 9.81) -> np.ndarray:
    """Small-angle specific force from Euler angles and acceleration, seed eq. 2.50.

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
# Nonlinear form (discrete time), for evaluation.

def dead_zone(y: np.ndarray, threshold: np.ndarray) -> np.ndarray:
    """Shifted dead zone per element: ``sign(y)·max(|y| − threshold, 0)`` (see module doc)."""
    return np.sign(y) * np.maximum(np.abs(y) - threshold, 0.0)


def _finite_inputs(f_mps2, omega_radps):
    """``(f, w, f as list, w as list)`` of one perception sample; CueingError unless both are
    finite (3,) vectors. A finite sum <=> all finite (an overflow to inf is re-checked exactly):
    ~4 µs cheaper than ``np.all(np.isfinite(...))`` on 3-vectors."""
    f = np.asarray(f_mps2, float)
    w = np.asarray(omega_radps, float)
    if f.shape != (3,) or w.shape != (3,):
        raise CueingError(f"Perception.step: expected finite (3,) f_mps2 and omega_radps, "
                          f"found {f!r} and {w!r}")
    fl, wl = f.tolist(), w.tolist()
    total = fl[0] + fl[1] + fl[2] + wl[0] + wl[1] + wl[2]
    if not -math.inf < total < math.inf and not all(map(math.isfinite, fl + wl)):
        raise CueingError(f"Perception.step: expected finite (3,) f_mps2 and omega_radps, "
                          f"found {f!r} and {w!r}")
    return f, w, fl, wl


def _dz(y: float, threshold: float) -> float:
    """:func:`dead_zone` of one float, with numpy's semantics: ``sign(±0.0) = +0.0``, NaN kept."""
    m = abs(y) - threshold
    if not m > 0.0:
        if m != m:
            return m
        m = 0.0
    if y > 0.0:
        return m
    if y < 0.0:
        return -1.0 * m
    return y if y != y else 0.0 * m


def _zoh(A: np.ndarray, B: np.ndarray, C: np.ndarray, D: np.ndarray, dt_s: float) -> StateSpace:
    Ad, Bd, Cd, Dd, _ = cont2discrete((A, B, C, D), dt_s, method="zoh")
    return Ad, Bd, Cd, Dd


class Perception:
    """Nonlinear vestibular model for evaluation, stepped at ``dt_s``.

    Block-A and the canal Block-B are discretised exactly (ZOH); the otolith Block-B
    ``s + 1/τa`` uses the backward difference of seed eq. 2.26,
    ``f̂_k = (d_k − d_{k−1})/dt + d_k/τa``. Deterministic.

    Parameters
    ----------
    params : VestibularParams
    dt_s : float
        Sample period, s.
    dead_zone : bool
        False gives the linear model (same discretisation, no thresholds).
    """

    def __init__(self, params: VestibularParams = VestibularParams(), dt_s: float = 0.01,
                 *, dead_zone: bool = True):
        if not (isinstance(dt_s, (int, float)) and math.isfinite(dt_s) and 0 < dt_s <= 0.1):
            raise CueingError(f"Perception dt_s: expected a period in (0, 0.1] s, found {dt_s!r}")
        self.params = params
        self.dt_s = float(dt_s)
        self.use_dead_zone = bool(dead_zone)
        self._th_omega = np.asarray(params.thresholds_radps, float)
        self._th_f = np.asarray(params.thresholds_mps2, float)
        self._f_rest = np.array([0.0, 0.0, -params.g_mps2])
        # Canal Block-A per axis: TL s/((TL s+1)(TS s+1)) = (1/TS) s / (s² + a1 s + a0).
        self._canal_a = []
        for tl in params.tl_s:
            ts = params.ts_s
            A = np.array([[-(1 / tl + 1 / ts), 1.0], [-1 / (tl * ts), 0.0]])
            B = np.array([[1 / ts], [0.0]])
            self._canal_a.append(_zoh(A, B, np.array([[1.0, 0.0]]), np.zeros((1, 1)), dt_s))
        # Canal Block-B: TA s/(TA s+1) = 1 − (1/TA)/(s + 1/TA).
        ta = params.ta_s
        self._canal_b = _zoh(np.array([[-1 / ta]]), np.array([[1 / ta]]), np.array([[-1.0]]),
                             np.array([[1.0]]), dt_s)
        # Otolith Block-A (eq. 2.25): K τa/((τl s+1)(τs s+1)) = (K τa/(τl τs)) / (s² + a1 s + a0).
        p = 1 / (params.tau_l_s * params.tau_s_s)
        A = np.array([[-(1 / params.tau_l_s + 1 / params.tau_s_s), 1.0], [-p, 0.0]])
        b0 = params.k * params.tau_a_s * p
        self._oto_a = _zoh(A, np.array([[0.0], [b0]]), np.array([[1.0, 0.0]]), np.zeros((1, 1)), dt_s)
        # Stack per-axis discrete matrices for vectorised stepping.
        self._ca_A = np.stack([m[0] for m in self._canal_a])          # (3, 2, 2)
        self._ca_B = np.stack([m[1][:, 0] for m in self._canal_a])    # (3, 2)
        self._ca_C = np.stack([m[2][0] for m in self._canal_a])       # (3, 2)
        # The same coefficients as plain floats for the per-sample scalar path of step()
        self._l_ca_A = self._ca_A.tolist()
        self._l_ca_B = self._ca_B.tolist()
        self._l_ca_C = self._ca_C.tolist()
        Ab, Bb, Cb, Db = self._canal_b
        self._l_canal_b = (float(Ab[0, 0]), float(Bb[0, 0]), float(Cb[0, 0]), float(Db[0, 0]))
        self._l_th_omega = self._th_omega.tolist()
        self._l_th_f = self._th_f.tolist()
        self.reset()

    def reset(self, f_mps2: np.ndarray | None = None) -> None:
        """Clear all states: the steady state for a constant specific force ``f_mps2``
        (default the 1-g rest (0, 0, −g)) and zero angular velocity."""
        self._xc = np.zeros((3, 2))      # canal Block-A states
        self._xcb = np.zeros(3)          # canal Block-B states
        self._xo = np.zeros((3, 2))      # otolith Block-A states
        dev = np.zeros(3) if f_mps2 is None else np.asarray(f_mps2, float) - self._f_rest
        if not np.all(np.isfinite(dev)) or dev.shape != (3,):
            raise CueingError(f"Perception.reset f_mps2: expected 3 finite values, found {f_mps2!r}")
        # Steady state of the otolith Block-A for constant input u: x = (I − A)^-1 B u.
        Ad, Bd = self._oto_a[0], self._oto_a[1]
        xss = np.linalg.solve(np.eye(2) - Ad, Bd[:, 0])
        self._xo = np.outer(dev, xss)
        d = self._zone(self._xo[:, 0], self._th_f)
        self._d_prev = d

    def _zone(self, y: np.ndarray, th: np.ndarray) -> np.ndarray:
        return dead_zone(y, th) if self.use_dead_zone else y

    def step(self, f_mps2: np.ndarray, omega_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One sample: specific force (3,) m/s² and angular velocity (3,) rad/s at the head in,
        felt specific force (3,) m/s² (deviation from the 1-g rest) and felt angular velocity
        (3,) rad/s out. The output at sample k depends on inputs up to k − 1 (ZOH, no
        feedthrough in Block-A).

        The dead-zone model runs its 3-element arithmetic on plain floats, operation for
        operation what :meth:`_step_numpy` (the linear model's path) does with numpy — including
        einsum's sum from +0.0 — and keeps numpy (BLAS) for the otolith state update, whose
        matrix product plain floats would not reproduce bit for bit; ``tests/test_perception.py``
        checks the two paths agree exactly."""
        if not self.use_dead_zone:
            return self._step_numpy(f_mps2, omega_radps)
        f, w, fl, wl = _finite_inputs(f_mps2, omega_radps)
        # Canals.
        A, B, C = self._l_ca_A, self._l_ca_B, self._l_ca_C
        ab, bb, cb, db = self._l_canal_b
        th = self._l_th_omega
        xc, xcb = self._xc.tolist(), self._xcb.tolist()
        felt_w, new_xcb, new_xc = [], [], []
        for i in range(3):
            x0, x1 = xc[i]
            c = C[i]
            u = _dz(0.0 + c[0] * x0 + c[1] * x1, th[i])        # einsum "ij,ij->i"
            felt_w.append(cb * xcb[i] + db * u)
            new_xcb.append(ab * xcb[i] + bb * u)
            a0, a1 = A[i]
            bi, wi = B[i], wl[i]
            new_xc.append([(0.0 + a0[0] * x0 + a0[1] * x1) + bi[0] * wi,      # einsum "ijk,ik->ij"
                           (0.0 + a1[0] * x0 + a1[1] * x1) + bi[1] * wi])
        self._xcb = np.array(new_xcb)
        self._xc = np.array(new_xc)
        # Otoliths.
        Ao, Bo = self._oto_a[0], self._oto_a[1]
        th = self._l_th_f
        y = self._xo[:, 0].tolist()
        d = [_dz(y[0], th[0]), _dz(y[1], th[1]), _dz(y[2], th[2])]
        dp = self._d_prev.tolist()
        dt, tau_a = self.dt_s, self.params.tau_a_s
        felt_f = np.array([(d[i] - dp[i]) / dt + d[i] / tau_a for i in range(3)])
        self._d_prev = np.array(d)
        self._xo = self._xo @ Ao.T + np.outer(f - self._f_rest, Bo[:, 0])
        return felt_f, np.array(felt_w)

    def _step_numpy(self, f_mps2: np.ndarray, omega_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`step` on numpy arrays throughout (the linear model's path, and the reference)."""
        f, w, _, _ = _finite_inputs(f_mps2, omega_radps)
        # Canals.
        ya = np.einsum("ij,ij->i", self._ca_C, self._xc)
        u_b = self._zone(ya, self._th_omega)
        Ab, Bb, Cb, Db = self._canal_b
        felt_w = Cb[0, 0] * self._xcb + Db[0, 0] * u_b
        self._xcb = Ab[0, 0] * self._xcb + Bb[0, 0] * u_b
        self._xc = np.einsum("ijk,ik->ij", self._ca_A, self._xc) + self._ca_B * w[:, None]
        # Otoliths.
        Ao, Bo = self._oto_a[0], self._oto_a[1]
        d = self._zone(self._xo[:, 0], self._th_f)
        felt_f = (d - self._d_prev) / self.dt_s + d / self.params.tau_a_s
        self._d_prev = d
        self._xo = self._xo @ Ao.T + np.outer(f - self._f_rest, Bo[:, 0])
        return felt_f, felt_w


def perceive(f_mps2: np.ndarray, omega_radps: np.ndarray, dt_s: float,
             params: VestibularParams = VestibularParams(), dead_zone: bool = True
             ) -> tuple[np.ndarray, np.ndarray]:
    """Run :class:`Perception` over a whole series, starting at the steady state of the
    first sample's specific force.

    Parameters
    ----------
    f_mps2, omega_radps : (n, 3)
        Specific force (m/s²) and angular velocity (rad/s) at the head.

    Returns
    -------
    felt_f : (n, 3)
        Felt specific force, m/s² (deviation from the 1-g rest).
    felt_omega : (n, 3)
        Felt angular velocity, rad/s.
    """
    f = np.asarray(f_mps2, float)
    w = np.asarray(omega_radps, float)
    if f.ndim != 2 or f.shape[1] != 3 or w.shape != f.shape:
        raise CueingError(f"perceive: expected f_mps2 and omega_radps of shape (n, 3), "
                          f"found {f.shape} and {w.shape}")
    for name, arr in (("f_mps2", f), ("omega_radps", w)):
        bad = np.flatnonzero(~np.all(np.isfinite(arr), axis=1))
        if bad.size:
            raise CueingError(f"perceive: {name} row {bad[0]} is not finite: {arr[bad[0]]!r}")
    model = Perception(params, dt_s, dead_zone=dead_zone)
    n = f.shape[0]
    felt_f = np.empty((n, 3))
    felt_w = np.empty((n, 3))
    if n:
        model.reset(f[0])
    for k in range(n):
        felt_f[k], felt_w[k] = model.step(f[k], w[k])
    return felt_f, felt_w


class perceive_chunks:  # noqa: N801 - used like a function that returns a running pass
    """A pass of :func:`perceive` over a series that arrives in chunks (state carried between them).

    ``run = perceive_chunks(f0_mps2, dt_s)`` starts at the steady state of the specific force
    ``f0_mps2``; each ``run.step(f, omega)`` with (n, 3) blocks returns the felt (n, 3) blocks, the
    same numbers as one pass over the concatenated series.
    """

    def __init__(self, f0_mps2, dt_s: float, params: VestibularParams = VestibularParams(),
                 dead_zone: bool = True):
        self._model = Perception(params, dt_s, dead_zone=dead_zone)
        self._model.reset(np.asarray(f0_mps2, float))

    def step(self, f_mps2: np.ndarray, omega_radps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        f = np.asarray(f_mps2, float)
        w = np.asarray(omega_radps, float)
        n = f.shape[0]
        felt_f, felt_w = np.empty((n, 3)), np.empty((n, 3))
        for k, (fk, wk) in enumerate(zip(f.tolist(), w.tolist())):
            felt_f[k], felt_w[k] = self._model.step(fk, wk)
        return felt_f, felt_w
