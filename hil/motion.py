"""The motion samples every layer exchanges: vehicle motion at the driver's head, platform setpoints.

Axes and frames (see ``docs/conventions.md``): x forward, y right, z down; vehicle motion is
given in the vehicle-driver frame E (at the driver's head), platform poses are those of the
simulator frame S (upper joint plane centre) relative to its neutral pose, in inertial axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

#: Order of the six pose degrees of freedom everywhere in hil.
DOF_NAMES = ("x", "y", "z", "roll", "pitch", "yaw")


@dataclass
class VehicleMotion:
    """Vehicle motion at the driver's head (frame E), one sample.

    The first two fields are what a cueing algorithm must render; the rest feed the
    reference predictors (Augusto & Loureiro 2009, §2.2) and are NaN when the source (e.g. telemetry replay)
    does not provide them.
    """

    #: Specific force f = a - g at the head, frame E, m/s^2 (at rest: (0, 0, -9.81)).
    specific_force_mps2: np.ndarray
    #: Angular velocity (p, q, r) of frame E, rad/s.
    angular_velocity_radps: np.ndarray
    #: Euler angles (roll, pitch, yaw) of the vehicle body, rad.
    euler_rad: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))
    #: Body-frame velocity (vx, vy) at the CoG, m/s.
    velocity_mps: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    #: Road-wheel (front) steering angle, rad, positive = turn right.
    road_wheel_angle_rad: float = float("nan")
    #: Longitudinal slip ratios (front, rear), dimensionless.
    slip_ratio: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))
    #: Longitudinal tyre forces per axle (front, rear), N.
    tyre_force_x_N: np.ndarray = field(default_factory=lambda: np.full(2, np.nan))

    @staticmethod
    def at_rest(g_mps2: float = 9.81) -> "VehicleMotion":
        return VehicleMotion(np.array([0.0, 0.0, -g_mps2]), np.zeros(3),
                             euler_rad=np.zeros(3), velocity_mps=np.zeros(2))


@dataclass
class PlatformSetpoint:
    """A platform pose setpoint with its first two time derivatives (order :data:`DOF_NAMES`).

    ``pose`` is in m and rad; ``rate`` in m/s and rad/s (Euler-angle rates);
    ``accel`` in m/s^2 and rad/s^2. ``status`` is ``"ok"`` when the algorithm computed it
    normally, anything else (e.g. ``"fallback:<reason>"``) when a documented fallback was used.
    """

    pose: np.ndarray
    rate: np.ndarray
    accel: np.ndarray
    status: str = "ok"
    #: Wall-clock time the algorithm spent on this step (s); filled by the algorithm.
    solve_time_s: float = 0.0

    @staticmethod
    def neutral() -> "PlatformSetpoint":
        return PlatformSetpoint(np.zeros(6), np.zeros(6), np.zeros(6))
