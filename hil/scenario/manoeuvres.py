"""Synthetic vehicle-motion time series at the driver's head, and a telemetry CSV reader.

Each manoeuvre is built from a longitudinal acceleration a_x(t) and a yaw rate r(t) of a
point-mass vehicle, plus body roll and pitch as second-order sprung-mass modes driven by the
lateral and longitudinal accelerations (roll outwards in a turn, nose up under traction, nose
down under braking). Physics, in the thesis's axes (x forward, y right, z down):

* speed v' = a_x, lateral (centripetal) acceleration a_y = v·r, heading ψ' = r;
* roll φ → −k_roll·a_y and pitch θ → k_pitch·a_x through ω_n = 2π·1.5 rad/s, ζ = 0.5 modes;
* specific force at the head f = Rx(φ)·Ry(θ)·((a_x, a_y, 0) − (0, 0, g)) (thesis eq. 2.28), so at
  rest f = (0, 0, −g) and pitching up by θ adds +g·sin θ to f_x;
* body angular velocity from the Euler rates (thesis eq. 2.20):
  p = φ' − ψ' sin θ, q = θ' cos φ + ψ' sin φ cos θ, r_b = −θ' sin φ + ψ' cos φ cos θ.

Lever-arm terms (head above the roll axis) are neglected; they are below 0.1 m/s² here.
Time is ``t_s = k·dt_s``. :func:`manoeuvre` builds one by name, :data:`NAMES` lists them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np
from scipy.signal import cont2discrete

from hil.config.files import csv_fields, iter_lines
from hil.constants import G_MPS2
from hil.motion import VehicleMotion
from hil.errors import ConfigError

__all__ = ["Manoeuvre", "NAMES", "manoeuvre", "all_manoeuvres", "from_profiles", "load_motion_csv"]

#: Roll gradient, rad per m/s² of lateral acceleration (≈ 5°/g, a mid-size SUV).
K_ROLL_RAD_PER_MPS2 = math.radians(5.0) / G_MPS2
#: Pitch gradient, rad per m/s² of longitudinal acceleration (≈ 2°/g).
K_PITCH_RAD_PER_MPS2 = math.radians(2.0) / G_MPS2
BODY_MODE_OMEGA_RADPS = 2 * math.pi * 1.5
BODY_MODE_ZETA = 0.5


@dataclass
class Manoeuvre:
    """A vehicle-motion time series at the head (the fields of :class:`VehicleMotion` as arrays).

    Attributes
    ----------
    name : str
    t_s : (n,) s, ``k·dt_s``
    f_mps2 : (n, 3) specific force, frame E, m/s²
    omega_radps : (n, 3) angular velocity (p, q, r), rad/s
    euler_rad : (n, 3) roll, pitch, yaw, rad (NaN when unknown)
    velocity_mps : (n, 2) body velocity (vx, vy), m/s (NaN when unknown)
    """

    name: str
    t_s: np.ndarray
    f_mps2: np.ndarray
    omega_radps: np.ndarray
    euler_rad: np.ndarray
    velocity_mps: np.ndarray
    #: (n,) road-wheel angle, rad (None: unknown; the bicycle references then cannot run).
    road_wheel_angle_rad: np.ndarray | None = None

    @property
    def dt_s(self) -> float:
        return float(self.t_s[1] - self.t_s[0]) if len(self.t_s) > 1 else 0.0

    def __len__(self) -> int:
        return len(self.t_s)

    def motion(self, k: int) -> VehicleMotion:
        """Sample ``k`` as a :class:`VehicleMotion`."""
        delta = float("nan") if self.road_wheel_angle_rad is None else float(self.road_wheel_angle_rad[k])
        return VehicleMotion(self.f_mps2[k].copy(), self.omega_radps[k].copy(),
                             euler_rad=self.euler_rad[k].copy(),
                             velocity_mps=self.velocity_mps[k].copy(), road_wheel_angle_rad=delta)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    """0 for x ≤ 0, 1 for x ≥ 1, cosine in between (finite jerk)."""
    x = np.clip(x, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(np.pi * x)


def _pulse(t: np.ndarray, t_on: float, t_off: float, rise_s: float) -> np.ndarray:
    """A smooth plateau of height 1 between t_on and t_off, with cosine edges of rise_s."""
    return _smoothstep((t - t_on) / rise_s) - _smoothstep((t - t_off) / rise_s)


def _body_mode(target: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Angle and angle rate of a 2nd-order mode following ``target`` (exact ZOH)."""
    w, z = BODY_MODE_OMEGA_RADPS, BODY_MODE_ZETA
    A = np.array([[0.0, 1.0], [-w * w, -2 * z * w]])
    B = np.array([[0.0], [w * w]])
    Ad, Bd, *_ = cont2discrete((A, B, np.eye(2), np.zeros((2, 1))), dt_s, method="zoh")
    x = np.zeros(2)
    out = np.empty((len(target), 2))
    for k, u in enumerate(target):
        out[k] = x
        x = Ad @ x + Bd[:, 0] * u
    return out[:, 0], out[:, 1]


def from_profiles(name: str, t_s: np.ndarray, accel_x_mps2: np.ndarray, yaw_rate_radps: np.ndarray,
                  v0_mps: float) -> Manoeuvre:
    """Build a :class:`Manoeuvre` from a longitudinal-acceleration and a yaw-rate profile.

    Parameters
    ----------
    t_s : (n,) uniform time, s
    accel_x_mps2 : (n,) longitudinal acceleration, m/s²
    yaw_rate_radps : (n,) yaw rate ψ', rad/s (positive = turning right)
    v0_mps : initial speed, m/s (the speed is kept ≥ 0: accelerations that would reverse the
        vehicle are cut to zero at standstill)
    """
    dt = float(t_s[1] - t_s[0])
    n = len(t_s)
    v = np.empty(n)
    ax = np.array(accel_x_mps2, float)
    vk = v0_mps
    for k in range(n):
        if vk <= 0.0 and ax[k] < 0.0:
            ax[k] = 0.0
        v[k] = vk
        vk = max(vk + ax[k] * dt, 0.0)
    r = np.asarray(yaw_rate_radps, float) * (v > 0.0)
    ay = v * r
    psi = np.concatenate([[0.0], np.cumsum(r[:-1]) * dt])
    phi, dphi = _body_mode(-K_ROLL_RAD_PER_MPS2 * ay, dt)
    theta, dtheta = _body_mode(K_PITCH_RAD_PER_MPS2 * ax, dt)
    # f = Rx(φ)·Ry(θ)·((a_x, a_y, 0) − (0, 0, g)).
    cphi, sphi, cth, sth = np.cos(phi), np.sin(phi), np.cos(theta), np.sin(theta)
    u = np.stack([ax, ay, -np.full(n, G_MPS2)], axis=1)
    fy_ = np.stack([cth * u[:, 0] - sth * u[:, 2], u[:, 1], sth * u[:, 0] + cth * u[:, 2]], axis=1)
    f = np.stack([fy_[:, 0], cphi * fy_[:, 1] + sphi * fy_[:, 2],
                  -sphi * fy_[:, 1] + cphi * fy_[:, 2]], axis=1)
    p = dphi - r * sth
    q = dtheta * cphi + r * sphi * cth
    rb = -dtheta * sphi + r * cphi * cth
    # road-wheel angle of the steady-state linear bicycle (delta = L/R + K a_y, R = v / r) of the
    # vehicle FMU's defaults: what the driver would steer for this yaw rate
    from hil.scenario.bicycle import BicycleParams, understeer_gradient
    bike = BicycleParams.from_vehicle_fmu_defaults()
    delta = np.where(v > 0.0, bike.wheelbase_m * r / np.maximum(v, 1e-9), 0.0) + understeer_gradient(bike) * ay
    return Manoeuvre(name, np.asarray(t_s, float), f, np.stack([p, q, rb], axis=1),
                     np.stack([phi, theta, psi], axis=1), np.stack([v, np.zeros(n)], axis=1), delta)


def _time(duration_s: float, dt_s: float) -> np.ndarray:
    return np.arange(int(round(duration_s / dt_s)) + 1) * dt_s


def _accel_step(dt_s: float) -> Manoeuvre:
    t = _time(14.0, dt_s)
    return from_profiles("accel_step", t, 2.0 * _pulse(t, 2.0, 8.0, 0.2), np.zeros_like(t), 10.0)


def _accel_ramp(dt_s: float) -> Manoeuvre:
    t = _time(14.0, dt_s)
    ax = 3.0 * (np.clip((t - 2.0) / 3.0, 0, 1) - np.clip((t - 7.0) / 3.0, 0, 1))
    return from_profiles("accel_ramp", t, ax, np.zeros_like(t), 5.0)


def _braking(dt_s: float) -> Manoeuvre:
    t = _time(12.0, dt_s)
    return from_profiles("braking", t, -6.0 * _pulse(t, 2.0, 5.5, 0.3), np.zeros_like(t), 25.0)


def _sine_steer(dt_s: float) -> Manoeuvre:
    t = _time(12.0, dt_s)
    v = 20.0
    r = (4.0 / v) * np.sin(2 * np.pi * 0.5 * (t - 2.0)) * ((t >= 2.0) & (t <= 8.0))
    return from_profiles("sine_steer", t, np.zeros_like(t), r, v)


def _lane_change(dt_s: float) -> Manoeuvre:
    """A 3.5 m single lane change in 3 s at 20 m/s: a_y = A·sin(2πt/T), A = 2π·3.5/T²."""
    t = _time(10.0, dt_s)
    v, T = 20.0, 3.0
    A = 2 * np.pi * 3.5 / T ** 2
    r = (A / v) * np.sin(2 * np.pi * (t - 2.0) / T) * ((t >= 2.0) & (t <= 2.0 + T))
    return from_profiles("lane_change", t, np.zeros_like(t), r, v)


def _mixed_drive(dt_s: float) -> Manoeuvre:
    """150 s of country road: pull away, cruise, curves both ways, overtakes, brake to stop."""
    t = _time(150.0, dt_s)
    ax = (2.5 * _pulse(t, 2.0, 10.0, 1.0) + 1.0 * _pulse(t, 40.0, 46.0, 1.5)
          - 2.0 * _pulse(t, 60.0, 64.0, 1.0) + 1.5 * _pulse(t, 80.0, 85.0, 1.0)
          - 1.0 * _pulse(t, 110.0, 113.0, 1.0) - 3.5 * _pulse(t, 140.0, 146.0, 0.8))
    r = (0.12 * _pulse(t, 15.0, 22.0, 2.0) - 0.10 * _pulse(t, 25.0, 33.0, 2.0)
         + 0.06 * np.sin(2 * np.pi * 0.2 * t) * _pulse(t, 48.0, 58.0, 2.0)
         - 0.15 * _pulse(t, 66.0, 72.0, 1.5) + 0.08 * _pulse(t, 90.0, 100.0, 2.5)
         + 0.09 * np.sin(2 * np.pi * 0.33 * (t - 115.0)) * _pulse(t, 115.0, 124.0, 0.5)
         - 0.07 * _pulse(t, 127.0, 136.0, 2.0))
    return from_profiles("mixed_drive", t, ax, r, 0.0)


_BUILDERS: dict[str, Callable[[float], Manoeuvre]] = {
    "accel_step": _accel_step, "accel_ramp": _accel_ramp, "braking": _braking,
    "sine_steer": _sine_steer, "lane_change": _lane_change, "mixed_drive": _mixed_drive,
}
#: Names of the synthetic manoeuvres.
NAMES = tuple(_BUILDERS)


def manoeuvre(name: str, dt_s: float = 0.01) -> Manoeuvre:
    """The synthetic manoeuvre ``name`` (one of :data:`NAMES`) sampled at ``dt_s``."""
    try:
        builder = _BUILDERS[name]
    except KeyError:
        from hil.config import near_miss
        raise ConfigError(f"unknown manoeuvre {name!r}{near_miss(name, NAMES)}; "
                          f"available: {', '.join(NAMES)}", key="manoeuvre") from None
    return builder(dt_s)


def all_manoeuvres(dt_s: float = 0.01) -> dict[str, Manoeuvre]:
    return {name: manoeuvre(name, dt_s) for name in NAMES}


_CSV_REQUIRED = ("time_s",
                 "specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
                 "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
_CSV_OPTIONAL = ("roll_rad", "pitch_rad", "yaw_rad", "velocity_x_mps", "velocity_y_mps")


def load_motion_csv(path: str | Path) -> Manoeuvre:
    """Read recorded vehicle telemetry at the head from a CSV file with a header row.

    Required columns: ``time_s``, ``specific_force_{x,y,z}_mps2``,
    ``angular_velocity_{x,y,z}_radps``; optional: ``roll_rad``, ``pitch_rad``, ``yaw_rad``,
    ``velocity_x_mps``, ``velocity_y_mps`` (NaN when absent). Time must be uniform and
    increasing. Every problem is a :class:`ConfigError` naming the file and the column or row.
    """
    path = Path(path)
    # bounded, UTF-8, BOM dropped (hil.config.files); row i is line i + 1
    rows = [csv_fields(text, n, path) for n, text in iter_lines(path, what="telemetry CSV")]
    if not rows:
        raise ConfigError("empty telemetry file, expected a header row", file=str(path))
    header = [h.strip() for h in rows[0]]
    missing = [c for c in _CSV_REQUIRED if c not in header]
    if missing:
        raise ConfigError(f"missing column(s) {', '.join(missing)}; found {', '.join(header)}",
                          file=str(path))
    cols = {c: header.index(c) for c in _CSV_REQUIRED + _CSV_OPTIONAL if c in header}
    data = np.full((len(rows) - 1, len(_CSV_REQUIRED + _CSV_OPTIONAL)), np.nan)
    for i, row in enumerate(rows[1:]):
        line = i + 2
        for j, c in enumerate(_CSV_REQUIRED + _CSV_OPTIONAL):
            if c not in cols:
                continue
            try:
                data[i, j] = float(row[cols[c]])
            except IndexError:
                raise ConfigError(f"line {line}: column {c} missing (row has {len(row)} fields)",
                                  file=str(path)) from None
            except ValueError:
                raise ConfigError(f"line {line}: column {c}: expected a number, found {row[cols[c]]!r}",
                                  file=str(path)) from None
            if c in _CSV_REQUIRED and not math.isfinite(data[i, j]):
                raise ConfigError(f"line {line}: column {c}: expected a finite number, found {row[cols[c]]!r}",
                                  file=str(path))
    if len(data) < 2:
        raise ConfigError(f"expected at least 2 data rows, found {len(data)}", file=str(path))
    t = data[:, 0]
    dt = np.diff(t)
    if np.any(dt <= 0):
        k = int(np.flatnonzero(dt <= 0)[0])
        raise ConfigError(f"line {k + 3}: column time_s: expected increasing time, found {t[k + 1]} after {t[k]}",
                          file=str(path))
    if np.max(np.abs(dt - dt[0])) > 1e-6 * max(1.0, abs(dt[0])) + 1e-9:
        k = int(np.argmax(np.abs(dt - dt[0])))
        raise ConfigError(f"line {k + 3}: column time_s: expected a uniform step of {dt[0]} s, "
                          f"found {dt[k]} s", file=str(path))
    return Manoeuvre(path.stem, t, data[:, 1:4], data[:, 4:7], data[:, 7:10], data[:, 10:12])
