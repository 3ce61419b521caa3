"""Platform motion from measured leg lengths or poses alone (remote platforms, poorer FMUs).

A real platform (or a third-party FMU) often reports only leg lengths or the pose. The bench then
needs the pose's rate and acceleration to compute the motion at the driver's head. Twice
differentiating a 1 kHz signal quantised at 10 µm gives accelerations of ±10 m/s² noise, so a
state-variable filter ``ω³/(s+ω)³`` (:func:`svf_matrices`) is used instead: its states are the
filtered signal and its first two derivatives, discretised exactly for a linearly interpolated
input. Its cost is a delay of about ``3/ω`` and attenuation above the bandwidth. The mapping of
poorer FMUs (:mod:`hil.fmi.mapping`, 50 Hz on exact poses) and the leg-feedback estimate of a remote
platform (:class:`LegFeedbackPlatform`, 25 Hz: 19 ms of delay and about 0.01 m/s² of acceleration
noise from the feedback's 10 µm leg resolution) share it.
"""

from __future__ import annotations

import math

import numpy as np
from hil.errors import KinematicsError
from hil.platform.kinematics import PlatformConfig, forward_kinematics, head_motion, leg_jacobian


def svf_matrices(bandwidth_hz: float, h_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Exact discretisation of the state-variable filter ``ω³/(s+ω)³`` (states y, ẏ, ÿ) for an
    input interpolated linearly between samples (first-order hold; a staircase input would make
    ÿ ripple by about ω³·Δu·h).

    Parameters
    ----------
    bandwidth_hz : float
        ``ω / 2π``; the filter's group delay at low frequency is ``3/ω``.
    h_s : float
        Step, s.

    Returns
    -------
    Ad : ndarray (3, 3)
    B0, B1 : ndarray (3,)
        ``q[k+1] = Ad q[k] + B0 u[k] + B1 u[k+1]``.
    """
    from scipy.linalg import expm

    w = 2.0 * math.pi * bandwidth_hz
    M = np.zeros((5, 5))
    M[0, 1] = M[1, 2] = 1.0
    M[2, :3] = (-w ** 3, -3.0 * w ** 2, -3.0 * w)
    M[2, 3] = w ** 3
    M[3, 4] = 1.0
    E = expm(M * h_s)
    g1, g2 = E[:3, 3], E[:3, 4] / h_s
    return E[:3, :3], g1 - g2, g2



class PoseDifferentiator:
    """Filtered pose, rate and acceleration from a sampled pose (6 DOFs, independent filters).

    The state-variable filter of :func:`svf_matrices` (``ω³/(s+ω)³``, first-order hold), one per
    DOF, stepped at a fixed period.

    Parameters
    ----------
    dt_s : float
        Sample period, s.
    bandwidth_hz : float
        ``ω / 2π``, Hz.
    """

    def __init__(self, dt_s: float, bandwidth_hz: float = 25.0):
        if not (dt_s > 0 and bandwidth_hz > 0):
            raise ValueError(f"PoseDifferentiator: expected dt_s and bandwidth_hz > 0, found {dt_s}, {bandwidth_hz}")
        if bandwidth_hz * dt_s > 0.25:
            raise ValueError(f"PoseDifferentiator: bandwidth {bandwidth_hz} Hz is too high for a "
                             f"{dt_s} s sample period (keep bandwidth * dt below 0.25)")
        self._Ad, self._B0, self._B1 = svf_matrices(bandwidth_hz, dt_s)
        self.dt_s = dt_s
        self.q = None          # (3, 6): filtered pose, rate, acceleration
        self._u = None

    def reset(self, pose: np.ndarray | None = None) -> None:
        """Start at rest at ``pose`` (default: the first sample given to :meth:`update`)."""
        if pose is None:
            self.q = self._u = None
        else:
            u = np.asarray(pose, float)
            self.q = np.vstack([u, np.zeros(6), np.zeros(6)])
            self._u = u.copy()

    def update(self, pose: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One sample in; (filtered pose, rate, acceleration) out, each (6,)."""
        u = np.asarray(pose, float)
        if self.q is None:
            self.reset(u)
        self.q = self._Ad @ self.q + np.outer(self._B0, self._u) + np.outer(self._B1, u)
        self._u = u.copy()
        return self.q[0].copy(), self.q[1].copy(), self.q[2].copy()


#: Leg-length tolerance of the estimator's forward kinematics, m: a thousandth of the feedback's
#: 10 µm resolution, so the pose is as exact as the legs; one Newton step from the extrapolated
#: start meets it almost always (1e-9 needed a second step on 20-40 % of the samples).
FK_TOL_M = 1e-8


class LegFeedbackPlatform:
    """The platform state the bench needs, estimated from measured leg lengths.

    Forward kinematics gives the pose to :data:`FK_TOL_M` of leg length, warm-started from the last two poses extrapolated over one sample:
    one Newton step where the last pose alone needs two or three, and the bench's remote loop pays
    for every one. A :class:`PoseDifferentiator` gives its rate and acceleration;
    :func:`hil.platform.kinematics.head_motion` the specific force and angular velocity at the
    driver's head.

    Parameters
    ----------
    cfg : PlatformConfig
    dt_s : float
        The period of the leg samples, s (a remote platform's feedback period, see
        :func:`hil.bench.builder.feedback_period_s`).
    bandwidth_hz : float
        The differentiator's bandwidth, Hz.
    """

    def __init__(self, cfg: PlatformConfig, dt_s: float, bandwidth_hz: float = 25.0):
        self.cfg = cfg
        self.dt_s = float(dt_s)
        self.diff = PoseDifferentiator(dt_s, bandwidth_hz)
        self.pose = np.zeros(6)
        self._last = None              # the pose one sample earlier (None: no motion known yet)
        self.jacobian = leg_jacobian(cfg, self.pose)
        self.fk_failures = 0

    def update(self, legs_m: np.ndarray) -> dict[str, np.ndarray]:
        """Legs (6,) in; dict with ``pose``, ``rate``, ``accel`` (6,), ``f_head`` and ``omega_head`` (3,)
        and ``jacobian``, the leg Jacobian (6, 6) at the pose (to the last Newton step, see
        :func:`hil.platform.kinematics.forward_kinematics`): :meth:`locate` then :meth:`estimate`."""
        self.locate(legs_m)
        return self.estimate()

    def locate(self, legs_m: np.ndarray) -> None:
        """The first half of :meth:`update`: the pose of the legs (forward kinematics). A real-time
        loop may run the second half, :meth:`estimate`, in its next tick (half the work each)."""
        last = self.pose
        start = last if self._last is None else 2.0 * last - self._last
        try:
            self.pose, self.jacobian = forward_kinematics(self.cfg, legs_m, start, tol=FK_TOL_M, max_iter=20,
                                                          jacobian=True)
        except KinematicsError:
            try:                         # the extrapolated start failed: from the last pose itself
                self.pose, self.jacobian = forward_kinematics(self.cfg, legs_m, last, tol=FK_TOL_M, max_iter=20,
                                                              jacobian=True)
            except KinematicsError:
                self.fk_failures += 1    # hold the last pose; counted in the summary
        self._last = last

    def estimate(self) -> dict[str, np.ndarray]:
        """The second half of :meth:`update`: rate, acceleration and head motion of the pose
        :meth:`locate` found (once per located sample)."""
        p, v, a = self.diff.update(self.pose)
        f, w = head_motion(self.cfg, p, v, a)
        return {"pose": self.pose.copy(), "rate": v, "accel": a, "f_head": f, "omega_head": w,
                "jacobian": self.jacobian}
