"""The cueing-algorithm protocol: vehicle motion at the driver's head in, platform setpoint out.

Axes and frames (see ``docs/conventions.md``): x forward, y right, z down; vehicle motion is
given in the vehicle-driver frame E (at the driver's head), platform poses are those of the
simulator frame S (upper joint plane centre) relative to its neutral pose, in inertial axes.

Every algorithm has one verb, :meth:`CueingAlgorithm.step`, called once per cueing period
``dt_s``, plus :meth:`CueingAlgorithm.reset`. Implementations register by name with
:func:`hil.cueing.register` and are built with :func:`hil.cueing.create`.
"""

from __future__ import annotations

from typing import Protocol, Sequence, runtime_checkable

from hil.motion import DOF_NAMES, PlatformSetpoint, VehicleMotion

__all__ = ["DOF_NAMES", "PlatformSetpoint", "VehicleMotion", "CueingAlgorithm", "NODE_MARGIN_M"]

#: Every algorithm keeps its setpoints' legs this far inside the stroke at each end, m: the
#: platform node clamps every setpoint 5 mm inside it (``[node] stroke_margin_m``; a clamped
#: setpoint is a step of the legs off the planned path), and the link carries legs to 10 µm.
NODE_MARGIN_M = 0.0051


@runtime_checkable
class CueingAlgorithm(Protocol):
    """What the bench needs of a cueing algorithm."""

    #: Registered name (``"mpc"``, ``"washout"``...).
    name: str
    #: Cueing period, s (default 0.01, 100 Hz).
    dt_s: float

    def reset(self) -> None:
        """Back to the neutral pose with all internal states cleared."""

    def step(self, motion: VehicleMotion,
             preview: Sequence[VehicleMotion] | None = None) -> PlatformSetpoint:
        """One cueing period: the current vehicle motion (and, for an oracle reference, the
        true future motion at the cueing period, ``preview[0]`` being one period ahead) in,
        the platform setpoint for the end of this period out."""
