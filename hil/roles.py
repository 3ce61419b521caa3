"""Role contracts: the signals a "vehicle" or a "platform" FMU must (or may) provide.

Declared once here; the bench reads FMUs through these names, ``hil check-fmu`` checks an FMU
against them, and a config's mapping renames a third-party FMU's variables onto them.
Our own FMUs (``fmus/vehicle``, ``fmus/stewart_platform``) use exactly these names.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal


@dataclass(frozen=True)
class Signal:
    name: str
    causality: Literal["input", "output"]
    unit: str
    description: str
    required: bool = True


def _xyz(prefix: str, suffix: str, unit: str, what: str, causality="output", required=True):
    return [Signal(f"{prefix}_{ax}_{suffix}", causality, unit, f"{what}, {ax} axis", required) for ax in "xyz"]


@dataclass(frozen=True)
class Role:
    name: str
    signals: tuple[Signal, ...]

    @property
    def inputs(self) -> list[Signal]:
        return [s for s in self.signals if s.causality == "input"]

    @property
    def outputs(self) -> list[Signal]:
        return [s for s in self.signals if s.causality == "output"]

    def names(self, causality: str | None = None, required_only: bool = False) -> list[str]:
        return [s.name for s in self.signals
                if (causality is None or s.causality == causality) and (s.required or not required_only)]

    def signal(self, name: str) -> Signal:
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)


VEHICLE = Role("vehicle", tuple([
    Signal("steering_wheel_angle_rad", "input", "rad", "steering-wheel angle, > 0 steers right"),
    Signal("throttle", "input", "1", "accelerator pedal 0..1"),
    Signal("brake", "input", "1", "brake pedal 0..1"),
    *_xyz("head_specific_force", "mps2", "m/s2", "specific force at the driver's head, frame E"),
    *_xyz("head_angular_velocity", "radps", "rad/s", "angular velocity of frame E"),
    Signal("roll_rad", "output", "rad", "body roll angle"),
    Signal("pitch_rad", "output", "rad", "body pitch angle"),
    Signal("yaw_rad", "output", "rad", "heading"),
    Signal("vel_x_mps", "output", "m/s", "body longitudinal velocity at the CoG"),
    Signal("vel_y_mps", "output", "m/s", "body lateral velocity at the CoG"),
    Signal("speed_mps", "output", "m/s", "speed over ground"),
    Signal("yaw_rate_radps", "output", "rad/s", "yaw rate"),
    Signal("pos_x_m", "output", "m", "inertial X position"),
    Signal("pos_y_m", "output", "m", "inertial Y position"),
    Signal("road_wheel_angle_rad", "output", "rad", "front road-wheel angle", required=False),
    Signal("slip_ratio_front", "output", "1", "front longitudinal slip ratio", required=False),
    Signal("slip_ratio_rear", "output", "1", "rear longitudinal slip ratio", required=False),
    Signal("tyre_force_x_front_N", "output", "N", "front axle longitudinal tyre force", required=False),
    Signal("tyre_force_x_rear_N", "output", "N", "rear axle longitudinal tyre force", required=False),
]))

PLATFORM = Role("platform", tuple([
    *[Signal(f"leg{i}_len_setpoint_m", "input", "m", f"leg {i} length setpoint") for i in range(1, 7)],
    Signal("pos_x_m", "output", "m", "surge of frame S from neutral"),
    Signal("pos_y_m", "output", "m", "sway of frame S from neutral"),
    Signal("pos_z_m", "output", "m", "heave of frame S from neutral (z down)"),
    Signal("roll_rad", "output", "rad", "platform roll"),
    Signal("pitch_rad", "output", "rad", "platform pitch"),
    Signal("yaw_rad", "output", "rad", "platform yaw"),
    *[Signal(f"leg{i}_len_m", "output", "m", f"leg {i} length", required=False) for i in range(1, 7)],
    *_xyz("head_specific_force", "mps2", "m/s2", "specific force at the driver's head, frame D", required=False),
    *_xyz("head_angular_velocity", "radps", "rad/s", "angular velocity of frame D", required=False),
    Signal("limit_flags", "output", "1", "bitmask: 1 stroke, 2 velocity, 4 acceleration, 8 FK failure",
           required=False),
]))

ROLES = {"vehicle": VEHICLE, "platform": PLATFORM}
