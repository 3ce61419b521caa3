"""Platform motion from measured leg lengths or poses alone (remote platforms, poorer FMUs).

A real platform (or a third-party FMU) often reports only leg lengths or the pose. The bench then
needs the pose's rate and acceleration to compute the motion at the driver's head. Twice
differentiating a 1 kHz signal quantised at 10 µm gives accelerations of ±10 m/s² noise, so
:class:`PoseDifferentiator` uses a state-variable filter per DOF instead: a critically damped
second-order low-pass ``ω²/(s² + 2ζω s + ω²)`` whose states are the filtered pose and its rate,
and whose state derivative is the acceleration; discretised exactly (ZOH). Its cost is a delay of
about ``2ζ/ω`` (13 ms at the default 25 Hz, ζ = 1; about 0.1 m/s² of acceleration noise from 10 µm leg quantisation) and attenuation above the bandwidth, both
documented in the run's summary when used.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg import expm

from hil.errors import KinematicsError
from hil.kinematics import PlatformConfig, forward_kinematics, head_motion


class PoseDifferentiator:
    """Filtered pose, rate and acceleration from a sampled pose (6 DOFs, independent filters).

    Parameters
    ----------
    dt_s : float
        Sample period, s.
    bandwidth_hz : float
        Natural frequency of the state-variable filter, Hz.
    damping : float
        Damping ratio (1 = critically damped, no overshoot).
    """

    def __init__(self, dt_s: float, bandwidth_hz: float = 25.0, damping: float = 1.0):
        if not (dt_s > 0 and bandwidth_hz > 0 and damping > 0):
            raise ValueError(f"PoseDifferentiator: expected dt_s, bandwidth_hz, damping > 0, found "
                             f"{dt_s}, {bandwidth_hz}, {damping}")
        if bandwidth_hz * dt_s > 0.25:
            raise ValueError(f"PoseDifferentiator: bandwidth {bandwidth_hz} Hz is too high for a "
                             f"{dt_s} s sample period (keep bandwidth * dt below 0.25)")
        w = 2 * math.pi * bandwidth_hz
        A = np.array([[0.0, 1.0], [-w * w, -2 * damping * w]])
        B = np.array([[0.0], [w * w]])
        M = expm(np.block([[A, B], [np.zeros((1, 3))]]) * dt_s)
        self._Ad, self._Bd = M[:2, :2], M[:2, 2]
        self.dt_s = dt_s
        self.x = None          # (2, 6): filtered pose, rate

    def reset(self, pose: np.ndarray | None = None) -> None:
        """Start at rest at ``pose`` (default: the first sample given to :meth:`update`)."""
        self.x = None if pose is None else np.vstack([np.asarray(pose, float), np.zeros(6)])

    def update(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One sample in; (filtered pose, rate, acceleration) out, each (6,)."""
        u = np.asarray(pose, float)
        if self.x is None:
            self.reset(u)
        v_prev = self.x[1]
        self.x = self._Ad @ self.x + np.outer(self._Bd, u)
        # The filter's mean acceleration over the step (exact for the filter, half a step behind).
        return self.x[0].copy(), self.x[1].copy(), (self.x[1] - v_prev) / self.dt_s


class LegFeedbackPlatform:
    """The platform state the bench needs, estimated from measured leg lengths.

    Forward kinematics (warm-started from the last pose) gives the pose; a
    :class:`PoseDifferentiator` gives its rate and acceleration; :func:`hil.kinematics.head_motion`
    the specific force and angular velocity at the driver's head.
    """

    def __init__(self, cfg: PlatformConfig, dt_s: float, bandwidth_hz: float = 15.0):
        self.cfg = cfg
        self.diff = PoseDifferentiator(dt_s, bandwidth_hz)
        self.pose = np.zeros(6)
        self.fk_failures = 0

    def update(self, legs_m: np.ndarray) -> dict[str, np.ndarray]:
        """Legs (6,) in; dict with ``pose``, ``rate``, ``accel`` (6,), ``f_head`` and ``omega_head`` (3,)."""
        try:
            self.pose = forward_kinematics(self.cfg, legs_m, self.pose, tol=1e-10, max_iter=20)
        except KinematicsError:
            self.fk_failures += 1        # hold the last pose; counted in the summary
        p, v, a = self.diff.update(self.pose)
        f, w = head_motion(self.cfg, p, v, a)
        return {"pose": self.pose.copy(), "rate": v, "accel": a, "f_head": f, "omega_head": w}
