"""Write the suites' telemetry drives from vehicle models that are not the bench's own.

    python tools/make_suite_telemetry.py [--out configs/scenarios/data]

* ``rough_road.csv`` (20 s): a **half-car** (heave and pitch of the sprung mass, one unsprung
  mass and one tyre spring per axle) driving straight at 50 km/h over an ISO 8608 class C random
  road (displacement PSD ``G_d(n) = 256e-6 m³ (n / 0.1 m⁻¹)^-2``, sum of cosines with fixed
  random phases, seed 8608), then over a 5 cm x 4 m cosine speed bump at s = 200 m.
* ``urban_telemetry.csv`` (60 s): a **point mass** with a prescribed speed and yaw-rate schedule
  (stop and go, a 90° junction turn, a roundabout, a highway merge with a lane change), body
  roll and pitch as second-order modes (1.2 Hz, ζ = 0.7, 4°/g roll, 1.7°/g pitch; the bench's
  own manoeuvres use 1.5 Hz, ζ = 0.5, 5°/g, 2°/g) and a class A random road for heave.

* ``offroad.csv`` (30 s): **band-limited random** motion rich in heave, roll and pitch (RMS 2 m/s²
  heave up to 8 Hz, 20 °/s roll rate), at 100 Hz as written: rough ground for the beyond-the-suite
  drives (``configs/suites/beyond.toml``).
* ``stress_random.csv`` (20 s): **band-limited random** accelerations and rates far beyond what a
  platform renders (RMS 2.5 / 3.0 m/s² surge / sway, 0.6 m/s² heave, 14° /s yaw rate; sums of
  cosines with fixed random phases, seed 7401), already in motion at the first sample: a
  stress drive for the limits (``configs/suites/stress.toml``), not a realistic one.

None of them uses hil: they are independent of the vehicle FMU, the bench's bicycle model and
``hil.scenario.manoeuvres``. Axes as in hil (x forward, y right, z down; specific force
f = a − g, at rest (0, 0, −g)); small angles: f_x = a_x + g θ, f_y = a_y − g φ, f_z = −g − a_up.
Deterministic (fixed seeds): rerunning rewrites the same files.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

G = 9.81
HEADER = ("time_s,specific_force_x_mps2,specific_force_y_mps2,specific_force_z_mps2,"
          "angular_velocity_x_radps,angular_velocity_y_radps,angular_velocity_z_radps,"
          "roll_rad,pitch_rad,yaw_rad,vel_x_mps,vel_y_mps")
DT = 0.001          # integration step, s
RATE_HZ = 100.0     # written sample rate


def iso8608_road(length_m: float, gd_n0_m3: float, seed: int, dn: float = 0.005):
    """Road height h(s) (m) as a function: sum of cosines matching the ISO 8608 PSD
    ``G_d(n) = gd_n0 (n/0.1)^-2`` for spatial frequencies 0.011 ... 2.83 cycles/m."""
    rng = np.random.default_rng(seed)
    n = np.arange(0.011, 2.83, dn)
    amp = np.sqrt(2.0 * gd_n0_m3 * (n / 0.1) ** -2 * dn)
    phase = rng.uniform(0.0, 2 * math.pi, n.size)

    def h(s: np.ndarray) -> np.ndarray:
        s = np.atleast_1d(s)
        return np.sum(amp[None, :] * np.cos(2 * math.pi * n[None, :] * s[:, None] + phase[None, :]), axis=1)
    return h


class HalfCar:
    """Pitch-plane half-car: sprung mass m (heave z up, pitch θ nose up), unsprung masses per
    axle, linear suspension springs/dampers and tyre springs. Semi-implicit Euler at DT."""

    def __init__(self, m=1800.0, iy=3000.0, lf=1.3, lr=1.5, mu=(90.0, 80.0), ks=(60e3, 55e3),
                 cs=(5e3, 4.5e3), kt=(400e3, 400e3)):
        self.m, self.iy, self.lf, self.lr = m, iy, lf, lr
        self.mu, self.ks, self.cs, self.kt = mu, ks, cs, kt
        self.x = np.zeros(8)       # z, θ, zu_f, zu_r, and their rates

    def step(self, road_f: float, road_r: float) -> tuple[float, float]:
        z, th, zf, zr, vz, vth, vf, vr = self.x
        # suspension deflections (body point minus wheel), front at +lf, rear at -lr
        df, dr = (z + self.lf * th) - zf, (z - self.lr * th) - zr
        vdf, vdr = (vz + self.lf * vth) - vf, (vz - self.lr * vth) - vr
        Ff = -self.ks[0] * df - self.cs[0] * vdf
        Fr = -self.ks[1] * dr - self.cs[1] * vdr
        az = (Ff + Fr) / self.m
        ath = (self.lf * Ff - self.lr * Fr) / self.iy
        af = (-Ff + self.kt[0] * (road_f - zf)) / self.mu[0]
        ar = (-Fr + self.kt[1] * (road_r - zr)) / self.mu[1]
        acc = np.array([az, ath, af, ar])
        self.x[4:] += acc * DT
        self.x[:4] += self.x[4:] * DT
        return az, ath


def second_order(target: np.ndarray, wn: float, zeta: float) -> tuple[np.ndarray, np.ndarray]:
    """x'' = wn² (target − x) − 2 ζ wn x', from rest; returns (x, x')."""
    x = v = 0.0
    xs, vs = np.empty_like(target), np.empty_like(target)
    for k, u in enumerate(target):
        v += (wn * wn * (u - x) - 2 * zeta * wn * v) * DT
        x += v * DT
        xs[k], vs[k] = x, v
    return xs, vs


def rough_road() -> np.ndarray:
    t = np.arange(0.0, 20.0 + DT / 2, DT)
    v = 13.9
    s = 5.0 + v * t
    road = iso8608_road(400.0, 256e-6, seed=8608)
    car = HalfCar()
    wheelbase = car.lf + car.lr

    def height(si: np.ndarray) -> np.ndarray:
        bump = np.where((si > 200.0) & (si < 204.0), 0.025 * (1 - np.cos(2 * math.pi * (si - 200.0) / 4.0)), 0.0)
        return road(si) - road(np.zeros(1))[0] + bump
    hf, hr = height(s + car.lf), height(s - car.lr)
    # let the suspension settle on the first sample's road: start from the static state there
    car.x[:4] = [0.5 * (hf[0] + hr[0]), (hf[0] - hr[0]) / wheelbase, hf[0], hr[0]]
    az, ath = np.empty_like(t), np.empty_like(t)
    th, q = np.empty_like(t), np.empty_like(t)
    for k in range(t.size):
        az[k], ath[k] = car.step(hf[k], hr[k])
        th[k], q[k] = car.x[1], car.x[5]
    x_head = 0.3      # head 0.3 m ahead of the CoG: a_up = z'' + x θ''
    a_up = az + x_head * ath
    out = np.column_stack([t, G * np.sin(th), np.zeros_like(t), -G * np.cos(th) - a_up,
                           np.zeros_like(t), q, np.zeros_like(t), np.zeros_like(t), th,
                           np.zeros_like(t), np.full_like(t, v), np.zeros_like(t)])
    return out


def _smooth(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return 0.5 - 0.5 * np.cos(math.pi * u)


def urban() -> np.ndarray:
    t = np.arange(0.0, 60.0 + DT / 2, DT)
    # speed schedule: (t_start, t_end, v_start, v_end) with half-cosine transitions
    v = np.zeros_like(t)
    for t0, t1, v0, v1 in ((1, 8, 0, 13.9), (8, 12, 13.9, 13.9), (12, 17.5, 13.9, 0), (17.5, 20, 0, 0),
                           (20, 24, 0, 5.5), (24, 29, 5.5, 5.5), (29, 33, 5.5, 11.0), (33, 36, 11.0, 7.0),
                           (36, 51, 7.0, 7.0), (51, 60, 7.0, 25.0)):
        m = (t >= t0) & (t <= t1)
        v[m] = v0 + (v1 - v0) * _smooth((t[m] - t0) / (t1 - t0))
    ax = np.gradient(v, DT)
    # yaw-rate schedule: sin² pulses turning a given angle; (t_start, duration, angle rad); + right
    r = np.zeros_like(t)

    def turn(t0: float, dur: float, angle: float) -> None:
        m = (t >= t0) & (t <= t0 + dur)
        r[m] += (2 * angle / dur) * np.sin(math.pi * (t[m] - t0) / dur) ** 2
    turn(24.0, 5.0, -math.pi / 2)                 # 90° left junction turn at 20 km/h
    turn(36.0, 2.0, math.radians(30))             # roundabout entry (right)
    # 150° of the circle to the left (radius 16 m at 7 m/s): the exit is the third, a net 90° left
    m = (t >= 38.0) & (t <= 45.0)
    r[m] += -(7.0 / 16.0) * (_smooth((t[m] - 38.0) / 1.0) * (1 - _smooth((t[m] - 44.0) / 1.0)))
    turn(45.0, 2.0, math.radians(30))             # exit (right)
    # highway merge: lane change to the left, lateral accel A sin(2π τ/T) over T = 4 s
    m = (t >= 55.0) & (t <= 59.0)
    ay_lc = np.zeros_like(t)
    ay_lc[m] = -(3.5 * 2 * math.pi / 16.0) * np.sin(2 * math.pi * (t[m] - 55.0) / 4.0)
    r += np.where(v > 1.0, ay_lc / np.maximum(v, 1.0), 0.0)
    ay = v * r
    psi = np.cumsum(r) * DT
    phi, p = second_order(-math.radians(4.0) / G * ay, 2 * math.pi * 1.2, 0.7)
    theta, q = second_order(-math.radians(1.7) / G * ax, 2 * math.pi * 1.2, 0.7)   # nose down braking
    # heave from a class A road through the half-car at the current speed
    s = np.cumsum(v) * DT
    road = iso8608_road(1000.0, 16e-6, seed=2024)
    car = HalfCar()
    hf, hr = road(s + car.lf), road(np.maximum(s - car.lr, 0.0) - car.lr * (s < car.lr))
    car.x[:4] = [0.5 * (hf[0] + hr[0]), (hf[0] - hr[0]) / (car.lf + car.lr), hf[0], hr[0]]
    a_up, q_road = np.empty_like(t), np.empty_like(t)
    for k in range(t.size):
        az, ath = car.step(hf[k], hr[k])
        a_up[k], q_road[k] = az + 0.3 * ath, car.x[5]
    th_all = theta
    out = np.column_stack([t, ax + G * np.sin(th_all), ay - G * np.cos(th_all) * np.sin(phi),
                           -G * np.cos(th_all) * np.cos(phi) - a_up, p, q + q_road, r, phi, th_all,
                           psi, v, np.zeros_like(t)])
    return out


def band_noise(t: np.ndarray, rms: float, f_lo_hz: float, f_hi_hz: float, rng) -> np.ndarray:
    """A sum of 40 equal cosines between ``f_lo_hz`` and ``f_hi_hz`` with random phases, scaled to
    ``rms``."""
    freqs = np.linspace(f_lo_hz, f_hi_hz, 40)
    phases = rng.uniform(0.0, 2.0 * math.pi, len(freqs))
    x = np.cos(2.0 * math.pi * freqs[None, :] * t[:, None] + phases[None, :]).sum(axis=1)
    return rms * x / np.sqrt(np.mean(x ** 2))


def stress_random() -> np.ndarray:
    t = np.arange(0.0, 20.0 + DT / 2, DT)
    rng = np.random.default_rng(7401)
    ax, ay = band_noise(t, 2.5, 0.05, 0.8, rng), band_noise(t, 3.0, 0.05, 0.6, rng)
    a_up = band_noise(t, 0.6, 0.5, 3.0, rng)
    p, q = band_noise(t, 0.05, 0.2, 1.5, rng), band_noise(t, 0.04, 0.2, 1.5, rng)
    r = band_noise(t, 0.25, 0.05, 0.4, rng)
    phi, theta, psi = (np.concatenate([[0.0], np.cumsum(w[:-1]) * DT]) for w in (p, q, r))
    v = np.maximum(15.0 + np.concatenate([[0.0], np.cumsum(ax[:-1]) * DT]), 1.0)
    return np.column_stack([t, ax + G * np.sin(theta), ay - G * np.cos(theta) * np.sin(phi),
                            -G * np.cos(theta) * np.cos(phi) - a_up, p, q, r, phi, theta, psi, v,
                            np.zeros_like(t)])


def offroad() -> np.ndarray:
    """30 s at 100 Hz (already at the written rate): band-limited random motion rich in heave,
    roll and pitch (RMS 1.5 / 2.0 / 2.0 m/s² surge / sway / heave up to 8 Hz, 20 / 15 / 10 °/s
    roll / pitch / yaw rate), faded in over 0.5 s, 12 m/s: rough ground off the road. Sums of 40
    cosines of random frequency and phase (seed 31337), each scaled to its standard deviation."""
    dt = 1.0 / RATE_HZ
    t = np.arange(0.0, 30.0, dt)
    rng = np.random.default_rng(31337)

    def band(rms: float, f0: float, f1: float) -> np.ndarray:
        f, ph = rng.uniform(f0, f1, 40), rng.uniform(0.0, 2.0 * np.pi, 40)
        x = np.sum(np.cos(2 * np.pi * f[:, None] * t[None, :] + ph[:, None]), axis=0)
        return x / np.std(x) * rms

    ramp = np.clip(t / 0.5, 0.0, 1.0)
    fx, fy, az = band(1.5, 0.05, 2.0) * ramp, band(2.0, 0.1, 3.0) * ramp, band(2.0, 0.8, 8.0) * ramp
    wx, wy, wz = (band(np.radians(a), lo, hi) * ramp for a, lo, hi in ((20, 0.3, 4.0), (15, 0.3, 4.0), (10, 0.05, 1.0)))
    roll, pitch, yaw = (np.cumsum(w) * dt for w in (wx, wy, wz))
    return np.column_stack([t, fx + G * pitch, fy - G * roll, -G - az, wx, wy, wz, roll, pitch, yaw,
                            np.full_like(t, 12.0), np.zeros_like(t)])


def write(path: Path, rows: np.ndarray, comment: str, *, every: int | None = None, fmt: str = ".6g") -> None:
    every = int(round(1.0 / (RATE_HZ * DT))) if every is None else every
    rows = rows[::every]
    lines = [f"# {line}" for line in comment.splitlines()] + [HEADER]
    lines += [",".join(f"{x:{fmt}}" for x in row) for row in rows]
    path.write_text("\n".join(lines) + "\n")
    print(f"wrote {path} ({rows.shape[0]} rows)")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--out", type=Path, default=Path(__file__).resolve().parents[1] / "configs" / "scenarios" / "data")
    args = ap.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    write(args.out / "rough_road.csv", rough_road(),
          "Half-car at 50 km/h on an ISO 8608 class C road + a 5 cm speed bump (tools/make_suite_telemetry.py).\n"
          "Frame E, SI units, x fwd, y right, z down.")
    write(args.out / "urban_telemetry.csv", urban(),
          "Point mass: stop and go, 90-degree junction, roundabout, highway merge (tools/make_suite_telemetry.py).\n"
          "Frame E, SI units, x fwd, y right, z down.")
    write(args.out / "stress_random.csv", stress_random(),
          "Band-limited random motion beyond any platform, in motion from t = 0 (tools/make_suite_telemetry.py).\n"
          "Frame E, SI units, x fwd, y right, z down.")
    write(args.out / "offroad.csv", offroad(),
          "Band-limited random motion rich in heave, roll and pitch: rough ground (tools/make_suite_telemetry.py).\n"
          "Frame E, SI units, x fwd, y right, z down.", every=1, fmt=".6f")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
