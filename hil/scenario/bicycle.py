"""Linear single-track ("bicycle") model of Augusto & Loureiro 2009, §2.2.3, eq. 2.8–2.11: the MPC's reference predictor.

Axes as everywhere in hil: x forward, y right, z down; a positive road-wheel angle δ steers right
and gives a positive yaw rate r (turning right) and a positive lateral acceleration. Small angles,
linear tyres (thesis eq. 2.9, 2.10), per axle (the thesis's factor 2 for two tyres per axle is folded
into the axle stiffnesses here)::

    α_f = δ - (v_y + l_f r) / v_x          α_r = -(v_y - l_r r) / v_x
    F_yf = C_f α_f                          F_yr = C_r α_r                 (lateral, per axle)
    F_xf = C_lf s_f                         F_xr = C_lr s_r                (longitudinal, per axle)
    m (dv_x/dt - v_y r) = F_xf + F_xr - F_yf δ                             (eq. 2.11b)
    m (dv_y/dt + v_x r) = F_yf + F_yr                                      (eq. 2.11a)
    I_z dr/dt           = l_f F_yf - l_r F_yr                              (eq. 2.11c)

The body accelerations at the CoG are ``a_x = dv_x/dt - v_y r`` and ``a_y = dv_y/dt + v_x r``;
inertial position and heading follow thesis eq. 2.2. States: ``(v_x, v_y, r, ψ, X, Y)``; inputs
``u = (δ, s_f, s_r)`` (thesis eq. 2.8).

The stiffnesses are derived from the vehicle FMU's magic-formula tyres
(:func:`params_from_vehicle`): the slope of ``D sin(C atan(B x - E(B x - atan B x)))`` at zero slip
is ``B C D`` with ``D = μ F_z``, and the static axle loads are ``F_zf = m g l_r / L``,
``F_zr = m g l_f / L``.

Public API (stable; :mod:`hil.cueing.references` imports it): :class:`BicycleParams`,
:class:`BicycleState`, :class:`BicyclePrediction`, :data:`VEHICLE_FMU_DEFAULTS`,
:func:`params_from_vehicle`, :func:`lateral_state_space`, :func:`steady_state_yaw_rate_gain`,
:func:`understeer_gradient`, :func:`derivatives`, :func:`simulate`, :func:`predict`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Mapping

import numpy as np

from hil.config import check_range
from hil.constants import G_MPS2
from hil.errors import ConfigError

#: Start values of the vehicle FMU's parameters that the linear model depends on (a test checks
#: them against ``fmus/vehicle/variables.toml``).
VEHICLE_FMU_DEFAULTS: dict[str, float] = {
    "mass_kg": 2100.0,
    "yaw_inertia_kgm2": 4000.0,
    "cog_to_front_axle_m": 1.35,
    "cog_to_rear_axle_m": 1.50,
    "friction_coefficient": 1.0,
    "tyre_lateral_B_front": 9.0,
    "tyre_lateral_B_rear": 15.0,
    "tyre_lateral_C": 1.3,
    "tyre_longitudinal_B": 12.0,
    "tyre_longitudinal_C": 1.65,
    "gravity_mps2": G_MPS2,
}

#: Speeds below this are clamped in the slip-angle denominators (the model is singular at v_x = 0).
MIN_SPEED_MPS = 1.0


@dataclass(frozen=True)
class BicycleParams:
    """Parameters of the linear bicycle model (all per axle, SI).

    The defaults are those derived from the vehicle FMU's defaults by :func:`params_from_vehicle`
    (rounded to 0.1 N/rad); prefer :meth:`from_vehicle_fmu_defaults`.

    Attributes
    ----------
    mass_kg : vehicle mass m, kg.
    yaw_inertia_kgm2 : yaw inertia I_z about the CoG, kg m^2.
    lf_m, lr_m : CoG to front / rear axle, m.
    cornering_stiffness_front_Npr, cornering_stiffness_rear_Npr : C_f, C_r per axle, N/rad.
    longitudinal_stiffness_front_N, longitudinal_stiffness_rear_N : C_lf, C_lr per axle, N
        (force per unit slip ratio).
    """

    mass_kg: float = 2100.0
    yaw_inertia_kgm2: float = 4000.0
    lf_m: float = 1.35
    lr_m: float = 1.50
    cornering_stiffness_front_Npr: float = 126_858.8
    cornering_stiffness_rear_Npr: float = 190_288.2
    longitudinal_stiffness_front_N: float = 214_684.1
    longitudinal_stiffness_rear_N: float = 193_215.7

    def __post_init__(self):
        check_range("mass_kg", self.mass_kg, 0.0, lo_open=True, unit="kg")
        check_range("yaw_inertia_kgm2", self.yaw_inertia_kgm2, 0.0, lo_open=True, unit="kg.m2")
        check_range("lf_m", self.lf_m, 0.0, lo_open=True, unit="m")
        check_range("lr_m", self.lr_m, 0.0, lo_open=True, unit="m")
        check_range("cornering_stiffness_front_Npr", self.cornering_stiffness_front_Npr, 0.0, lo_open=True, unit="N/rad")
        check_range("cornering_stiffness_rear_Npr", self.cornering_stiffness_rear_Npr, 0.0, lo_open=True, unit="N/rad")
        check_range("longitudinal_stiffness_front_N", self.longitudinal_stiffness_front_N, 0.0, unit="N")
        check_range("longitudinal_stiffness_rear_N", self.longitudinal_stiffness_rear_N, 0.0, unit="N")

    @property
    def wheelbase_m(self) -> float:
        """L = l_f + l_r, m."""
        return self.lf_m + self.lr_m

    @classmethod
    def from_vehicle_fmu_defaults(cls, **overrides: float) -> "BicycleParams":
        """Parameters of the vehicle FMU with its default values, optionally overridden.

        ``overrides`` use the FMU's parameter names (e.g. ``mass_kg=1800.0``); see
        :func:`params_from_vehicle`.
        """
        return params_from_vehicle({**VEHICLE_FMU_DEFAULTS, **overrides})


def params_from_vehicle(values: Mapping[str, float] | None = None) -> BicycleParams:
    """Linear-model parameters from vehicle-FMU parameter values (names as in ``variables.toml``).

    Missing names take :data:`VEHICLE_FMU_DEFAULTS`. Axle cornering stiffness is the slope of the
    lateral magic formula at zero slip, ``B C D`` with ``D = μ F_z`` and the static axle load
    (``C_f = B_y,f C_y μ m g l_r / L``); the longitudinal stiffness likewise
    (``C_lf = B_x C_x μ m g l_r / L``). Unknown names raise :class:`hil.errors.ConfigError`.
    """
    vals = dict(VEHICLE_FMU_DEFAULTS)
    for key, value in (values or {}).items():
        if key not in VEHICLE_FMU_DEFAULTS:
            continue  # other FMU parameters (drive line, suspension...) do not enter the linear model
        try:
            vals[key] = float(value)
        except (TypeError, ValueError):
            raise ConfigError(f"expected a number, found {value!r}", key=key) from None
    m, g, mu = vals["mass_kg"], vals["gravity_mps2"], vals["friction_coefficient"]
    lf, lr = vals["cog_to_front_axle_m"], vals["cog_to_rear_axle_m"]
    if not (lf > 0 and lr > 0):
        raise ConfigError(f"expected positive axle distances, found lf = {lf} m, lr = {lr} m",
                          key="cog_to_front_axle_m")
    fz_f, fz_r = m * g * lr / (lf + lr), m * g * lf / (lf + lr)
    cy, cx, bx = vals["tyre_lateral_C"], vals["tyre_longitudinal_C"], vals["tyre_longitudinal_B"]
    try:
        return BicycleParams(
            mass_kg=m, yaw_inertia_kgm2=vals["yaw_inertia_kgm2"], lf_m=lf, lr_m=lr,
            cornering_stiffness_front_Npr=vals["tyre_lateral_B_front"] * cy * mu * fz_f,
            cornering_stiffness_rear_Npr=vals["tyre_lateral_B_rear"] * cy * mu * fz_r,
            longitudinal_stiffness_front_N=bx * cx * mu * fz_f,
            longitudinal_stiffness_rear_N=bx * cx * mu * fz_r)
    except ValueError as exc:
        raise ConfigError(str(exc)) from None


def _check_speed(vx_mps: float) -> float:
    vx = float(vx_mps)
    if not math.isfinite(vx) or vx <= 0.0:
        raise ValueError(f"vx_mps: expected a finite speed > 0 m/s, found {vx_mps!r}")
    return vx


def lateral_state_space(params: BicycleParams, vx_mps: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Lateral/yaw dynamics at constant forward speed: ``dx/dt = A x + B δ``, ``y = C x + D δ``.

    Parameters
    ----------
    params : the model's parameters.
    vx_mps : forward speed v_x > 0, m/s.

    Returns
    -------
    A : (2, 2) for the states ``x = (v_y [m/s], r [rad/s])``.
    B : (2, 1) for the input δ (road-wheel angle, rad).
    C : (2, 2) for the outputs ``y = (a_y [m/s^2], r [rad/s])`` (a_y = dv_y/dt + v_x r).
    D : (2, 1).
    """
    vx = _check_speed(vx_mps)
    p = params
    cf, cr, lf, lr, m, iz = (p.cornering_stiffness_front_Npr, p.cornering_stiffness_rear_Npr,
                             p.lf_m, p.lr_m, p.mass_kg, p.yaw_inertia_kgm2)
    a = np.array([[-(cf + cr) / (m * vx), -vx - (cf * lf - cr * lr) / (m * vx)],
                  [-(cf * lf - cr * lr) / (iz * vx), -(cf * lf**2 + cr * lr**2) / (iz * vx)]])
    b = np.array([[cf / m], [cf * lf / iz]])
    c = np.array([[-(cf + cr) / (m * vx), -(cf * lf - cr * lr) / (m * vx)], [0.0, 1.0]])
    d = np.array([[cf / m], [0.0]])
    return a, b, c, d


def understeer_gradient(params: BicycleParams) -> float:
    """Understeer gradient ``K = (m / L) (l_r / C_f - l_f / C_r)``, rad/(m/s^2).

    Steady state: ``δ = L / R + K a_y``. K > 0 understeer, K < 0 oversteer, K = 0 neutral.
    """
    p = params
    return p.mass_kg / p.wheelbase_m * (p.lr_m / p.cornering_stiffness_front_Npr
                                        - p.lf_m / p.cornering_stiffness_rear_Npr)


def steady_state_yaw_rate_gain(params: BicycleParams, vx_mps: float) -> float:
    """Steady-state yaw-rate gain ``r / δ = v_x / (L + K v_x^2)``, 1/s (rad/s per rad).

    Equal to the DC gain ``-C A^{-1} B`` (second output) of :func:`lateral_state_space`.
    """
    vx = _check_speed(vx_mps)
    return vx / (params.wheelbase_m + understeer_gradient(params) * vx * vx)


def _scalar_rhs(params: BicycleParams):
    """The right-hand side as a closure over plain floats (fast in the RK4 loop)."""
    p = params
    cf, cr, lf, lr = p.cornering_stiffness_front_Npr, p.cornering_stiffness_rear_Npr, p.lf_m, p.lr_m
    clf, clr, m, iz = p.longitudinal_stiffness_front_N, p.longitudinal_stiffness_rear_N, p.mass_kg, p.yaw_inertia_kgm2
    cos, sin = math.cos, math.sin

    def rhs(s, delta, sf, sr):
        vx, vy, r, psi = s[0], s[1], s[2], s[3]
        den = vx if vx > MIN_SPEED_MPS else MIN_SPEED_MPS
        fyf = cf * (delta - (vy + lf * r) / den)
        fyr = -cr * (vy - lr * r) / den
        ax = (clf * sf + clr * sr - fyf * delta) / m
        ay = (fyf + fyr) / m
        c, sn = cos(psi), sin(psi)
        return (ax + vy * r, ay - vx * r, (lf * fyf - lr * fyr) / iz, r, vx * c - vy * sn, vx * sn + vy * c), ax, ay

    return rhs


def derivatives(params: BicycleParams, state, u) -> tuple[np.ndarray, float, float]:
    """Right-hand side of eq. 2.11 + 2.2 at ``state`` (6,) ``(v_x, v_y, r, ψ, X, Y)`` and ``u`` (3,).

    Returns ``(d state / dt (6,), a_x, a_y)`` with the body accelerations in m/s^2. Speeds below
    :data:`MIN_SPEED_MPS` are clamped in the slip-angle denominators.
    """
    s = tuple(float(v) for v in np.asarray(state, dtype=float).ravel())
    d, ax, ay = _scalar_rhs(params)(s, float(u[0]), float(u[1]), float(u[2]))
    return np.array(d), ax, ay


@dataclass(frozen=True)
class BicycleState:
    """A state of the bicycle model (thesis eq. 2.3): body velocities at the CoG, yaw, position."""

    vx_mps: float
    vy_mps: float = 0.0
    yaw_rate_radps: float = 0.0
    yaw_rad: float = 0.0
    x_m: float = 0.0
    y_m: float = 0.0

    def as_array(self) -> np.ndarray:
        return np.array([self.vx_mps, self.vy_mps, self.yaw_rate_radps, self.yaw_rad, self.x_m, self.y_m], float)


@dataclass(frozen=True)
class BicyclePrediction:
    """A simulated horizon: row k is the time ``t = k dt_s``, k = 0..n (arrays of shape (n+1,)).

    Accelerations at row k are those of the state at row k with the input of step k (the last
    row uses the input extrapolated one more step, or held).
    """

    t_s: np.ndarray
    vx_mps: np.ndarray
    vy_mps: np.ndarray
    yaw_rate_radps: np.ndarray
    yaw_rad: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    accel_x_mps2: np.ndarray
    accel_y_mps2: np.ndarray
    inputs: np.ndarray  #: (n+1, 3) the inputs (δ rad, s_f, s_r) used at each row


def _as_state(state0) -> np.ndarray:
    if isinstance(state0, BicycleState):
        return state0.as_array()
    s = np.asarray(state0, dtype=float).ravel()
    if s.size == 3:
        s = np.concatenate([s, np.zeros(3)])
    if s.size != 6 or not np.all(np.isfinite(s)):
        raise ValueError(f"state0: expected finite (vx, vy, r) or (vx, vy, r, psi, X, Y), found {state0!r}")
    return s


def simulate(params: BicycleParams, state0, inputs, dt_s: float, n: int) -> BicyclePrediction:
    """Integrate the model for ``n`` steps of ``dt_s`` (classic RK4, inputs held within a step).

    Parameters
    ----------
    params : the model's parameters.
    state0 : :class:`BicycleState`, or an array ``(v_x, v_y, r)`` or ``(v_x, v_y, r, ψ, X, Y)``.
    inputs : (3,) ``(δ rad, s_f, s_r)`` held over the whole horizon, or (n+1, 3) one row per step
        (row n is used only for the accelerations of the last row).
    dt_s : step, s (> 0).
    n : number of steps (>= 0).

    Returns
    -------
    BicyclePrediction with arrays of shape (n+1,).
    """
    check_range("dt_s", dt_s, 0.0, lo_open=True, unit="s")
    n = int(n)
    if n < 0:
        raise ValueError(f"n: expected >= 0 steps, found {n}")
    u = np.asarray(inputs, dtype=float)
    if u.shape == (3,):
        u = np.tile(u, (n + 1, 1))
    if u.shape != (n + 1, 3) or not np.all(np.isfinite(u)):
        raise ValueError(f"inputs: expected finite (3,) or ({n + 1}, 3), found shape {u.shape}")
    x = _as_state(state0)
    states: list[tuple[float, ...]] = []
    acc: list[tuple[float, float]] = []
    h = float(dt_s)
    p = params
    cf, cr, lf, lr = p.cornering_stiffness_front_Npr, p.cornering_stiffness_rear_Npr, p.lf_m, p.lr_m
    clf, clr, m, iz = p.longitudinal_stiffness_front_N, p.longitudinal_stiffness_rear_N, p.mass_kg, p.yaw_inertia_kgm2
    vmin, cos, sin = MIN_SPEED_MPS, math.cos, math.sin

    def planar(vx, vy, r, delta, sf, sr):  # (dvx, dvy, dr, ax, ay): the (v_x, v_y, r) part of eq. 2.11
        den = vx if vx > vmin else vmin
        fyf = cf * (delta - (vy + lf * r) / den)
        fyr = -cr * (vy - lr * r) / den
        ax = (clf * sf + clr * sr - fyf * delta) / m
        ay = (fyf + fyr) / m
        return ax + vy * r, ay - vx * r, (lf * fyf - lr * fyr) / iz, ax, ay

    vx, vy, r, psi, px, py = (float(v) for v in x)
    h2, h6 = 0.5 * h, h / 6.0
    for k, (delta, sf, sr) in enumerate(u.tolist()):
        a1, b1, c1, ax, ay = planar(vx, vy, r, delta, sf, sr)
        states.append((vx, vy, r, psi, px, py))
        acc.append((ax, ay))
        if k == n:
            break
        a2, b2, c2, _, _ = planar(vx + h2 * a1, vy + h2 * b1, r + h2 * c1, delta, sf, sr)
        a3, b3, c3, _, _ = planar(vx + h2 * a2, vy + h2 * b2, r + h2 * c2, delta, sf, sr)
        a4, b4, c4, _, _ = planar(vx + h * a3, vy + h * b3, r + h * c3, delta, sf, sr)
        # heading and position (eq. 2.2) by the same RK4 stages (dψ/dt = r)
        r2, r3, r4 = r + h2 * c1, r + h2 * c2, r + h * c3
        q2, q3, q4 = psi + h2 * r, psi + h2 * r2, psi + h * r3
        vx2, vy2 = vx + h2 * a1, vy + h2 * b1
        vx3, vy3 = vx + h2 * a2, vy + h2 * b2
        vx4, vy4 = vx + h * a3, vy + h * b3
        c_1, s_1, c_2, s_2 = cos(psi), sin(psi), cos(q2), sin(q2)
        c_3, s_3, c_4, s_4 = cos(q3), sin(q3), cos(q4), sin(q4)
        px += h6 * ((vx * c_1 - vy * s_1) + 2.0 * (vx2 * c_2 - vy2 * s_2)
                    + 2.0 * (vx3 * c_3 - vy3 * s_3) + (vx4 * c_4 - vy4 * s_4))
        py += h6 * ((vx * s_1 + vy * c_1) + 2.0 * (vx2 * s_2 + vy2 * c_2)
                    + 2.0 * (vx3 * s_3 + vy3 * c_3) + (vx4 * s_4 + vy4 * c_4))
        psi += h6 * (r + 2.0 * r2 + 2.0 * r3 + r4)
        vx += h6 * (a1 + 2.0 * a2 + 2.0 * a3 + a4)
        vy += h6 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
        r += h6 * (c1 + 2.0 * c2 + 2.0 * c3 + c4)
    t = np.arange(n + 1) * h
    states, acc = np.array(states), np.array(acc)
    return BicyclePrediction(t, states[:, 0], states[:, 1], states[:, 2], states[:, 3], states[:, 4],
                             states[:, 5], acc[:, 0], acc[:, 1], u)


def predict(params: BicycleParams, state0, inputs0, dt_s: float, n: int, input_rates=None) -> BicyclePrediction:
    """Seed §2.2 reference methods 2 and 3: inputs held, or extrapolated at a constant rate.

    Parameters
    ----------
    params, state0, dt_s, n : as :func:`simulate`.
    inputs0 : (3,) current inputs ``(δ rad, s_f, s_r)``.
    input_rates : None (method 2: held) or (3,) rates ``(dδ/dt rad/s, ds_f/dt 1/s, ds_r/dt 1/s)``
        (method 3; e.g. a backward difference), giving ``u_k = u_0 + rate k dt_s``.

    Returns
    -------
    BicyclePrediction (see :func:`simulate`).
    """
    u0 = np.asarray(inputs0, dtype=float).reshape(3)
    if input_rates is None:
        return simulate(params, state0, u0, dt_s, n)
    rate = np.asarray(input_rates, dtype=float).reshape(3)
    u = u0 + np.outer(np.arange(int(n) + 1) * float(dt_s), rate)
    return simulate(params, state0, u, dt_s, n)
