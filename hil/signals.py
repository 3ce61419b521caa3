"""Role contracts: the signals a "vehicle" or a "platform" FMU must (or may) provide.

Declared once here; the bench reads FMUs through these names (``hil.bench.bench``), ``hil check-fmu``
checks an FMU against them, and a config's ``mapping`` table renames a third-party FMU's
variables onto them (``hil.fmi.mapping``). Our own FMUs (``fmus/vehicle``, ``fmus/stewart_platform``)
use exactly these names and units.

Each signal is one of

``required``
    The FMU must provide it (after mapping); without it the FMU cannot fill the role.
``derivable``
    Used by the bench, but computed by :mod:`hil.fmi.mapping` when the FMU lacks it (for a platform:
    leg lengths by inverse kinematics of the pose; pose rates, leg velocities and accelerations
    and the driver-head motion from the pose trajectory; for a vehicle: speed from the velocity).
``optional``
    Used when present, otherwise a documented neutral value (0; ``limit_flags`` 0).

The platform role has two variants: ``"legs"`` (six leg-length setpoints in, as our FMU) and
``"pose"`` (a 6-DOF pose setpoint in; the bench's leg setpoints are turned into a pose by forward
kinematics). Only the pose is a mandatory platform output (``docs/swap-fmu.md``).

This module is the **signal registry**: the one place where a signal's name, unit and position are
declared. The named groups (:data:`POSE`, :data:`POSE_RATE`, :data:`LEG_LEN`, ...) and the
:class:`Layout` vectors built from them (:data:`VEHICLE_IN`, :data:`VEHICLE_OUT`,
:data:`PLATFORM_IN`, :data:`PLATFORM_OUT`) give every index and slice the bench, the mapping
adapter, the trace and the summary use; nobody else writes a numeric slice.

>>> PLATFORM_OUT.slice(LEG_LEN)
slice(12, 18, None)
>>> VEHICLE_OUT.index["speed_mps"]
11
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterable, Literal, Sequence

from hil.units import unit_from_name

__all__ = ["Signal", "Role", "VEHICLE", "PLATFORM", "PLATFORM_POSE", "ROLES", "POSE_SETPOINTS",
           "role_for", "Layout", "AXES", "POSE", "POSE_RATE", "POSE_ACC", "LEG_LEN", "LEG_VEL", "LEG_ACC",
           "LEG_SETPOINT", "HEAD_F", "HEAD_OMEGA", "HEAD", "VEHICLE_IN", "VEHICLE_OUT", "PLATFORM_IN",
           "PLATFORM_OUT", "PLATFORM_INT_OUT", "NODE_STATES", "unit_of", "LEG_FORCE", "MOTOR_TORQUE", "LEG_POWER",
           "POWER_TOTAL", "THERMAL_LOAD", "SATURATED", "ACTUATOR", "PLATFORM_ACT_OUT", "PLATFORM_SAT_OUT"]

Need = Literal["required", "derivable", "optional"]

#: Axis letters of 3-vectors, x forward, y right, z down (``docs/conventions.md``).
AXES = ("x", "y", "z")
#: Platform pose from neutral (frame S in inertial axes), role names; m and rad.
POSE = ("pos_x_m", "pos_y_m", "pos_z_m", "roll_rad", "pitch_rad", "yaw_rad")
#: Pose rates (translational velocity, Euler-angle rates), m/s and rad/s.
POSE_RATE = ("vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps", "yaw_rate_radps")
#: Pose accelerations, m/s^2 and rad/s^2 (optional platform outputs).
POSE_ACC = ("acc_x_mps2", "acc_y_mps2", "acc_z_mps2", "roll_acc_radps2", "pitch_acc_radps2", "yaw_acc_radps2")
LEG_LEN = tuple(f"leg{i}_len_m" for i in range(1, 7))
LEG_VEL = tuple(f"leg{i}_vel_mps" for i in range(1, 7))
LEG_ACC = tuple(f"leg{i}_acc_mps2" for i in range(1, 7))
LEG_SETPOINT = tuple(f"leg{i}_len_setpoint_m" for i in range(1, 7))
#: Actuator outputs of a platform that models its drives (optional; our FMU's ``rigid_body`` model):
#: leg forces (N, compression positive), motor torques (N m), electrical power per drive and in
#: total (W, motoring positive, regenerating negative), I²t thermal load (fraction of the
#: continuous rating) and a per-leg flag "drive at its peak torque" (0/1).
LEG_FORCE = tuple(f"leg{i}_force_N" for i in range(1, 7))
MOTOR_TORQUE = tuple(f"motor{i}_torque_Nm" for i in range(1, 7))
LEG_POWER = tuple(f"leg{i}_power_W" for i in range(1, 7))
POWER_TOTAL = ("power_total_W",)
THERMAL_LOAD = tuple(f"leg{i}_thermal_load" for i in range(1, 7))
SATURATED = tuple(f"leg{i}_saturated" for i in range(1, 7))
#: The Real actuator outputs, in the order the bench reads them.
ACTUATOR = LEG_FORCE + MOTOR_TORQUE + LEG_POWER + POWER_TOTAL + THERMAL_LOAD
#: Motion at the driver's head: specific force f = a - g (m/s^2) and angular velocity (rad/s).
HEAD_F = tuple(f"head_specific_force_{a}_mps2" for a in AXES)
HEAD_OMEGA = tuple(f"head_angular_velocity_{a}_radps" for a in AXES)
HEAD = HEAD_F + HEAD_OMEGA
#: States of the platform node, in the order of the DBC value table of ``PlatformStatus.State``
#: (the trace's ``node_state`` column is the index into this tuple).
NODE_STATES = ("off", "parked", "engaging", "engaged", "parking", "fault")


def unit_of(name: str) -> str:
    """The unit a signal name's suffix declares (:data:`hil.units.SUFFIX_UNITS`), ``"1"`` without one.

    A registry name without a unit suffix is dimensionless by the naming convention (pedals,
    slip ratios, flags).

    >>> unit_of("accel_x_mps2"), unit_of("leg1_len_m"), unit_of("throttle")
    ('m/s2', 'm', '1')
    """
    return unit_from_name(name) or "1"


@dataclass(frozen=True)
class Signal:
    """One role signal.

    Attributes
    ----------
    name : str
        Role name (SI unit suffix), e.g. ``"pos_x_m"``.
    causality : {"input", "output"}
        Seen from the FMU.
    unit : str
        SI unit of the role signal (Modelica-style string, ``"1"`` if dimensionless).
    description : str
    need : {"required", "derivable", "optional"}
    type : {"Real", "Integer"}
        Value type the bench expects (an Integer role signal accepts FMI Integer/Int32 variables).
    """

    name: str
    causality: Literal["input", "output"]
    unit: str
    description: str
    need: Need = "required"
    type: Literal["Real", "Integer"] = "Real"

    @property
    def required(self) -> bool:
        return self.need == "required"


def _xyz(prefix: str, suffix: str, unit: str, what: str, need: Need = "required") -> list[Signal]:
    return [Signal(f"{prefix}_{ax}_{suffix}", "output", unit, f"{what}, {ax} axis", need) for ax in "xyz"]


@dataclass(frozen=True)
class Role:
    """A named set of signals (a role contract).

    Attributes
    ----------
    name : str
        ``"vehicle"`` or ``"platform"``.
    variant : str
        ``""`` for the vehicle, ``"legs"`` or ``"pose"`` for the platform.
    signals : tuple of Signal
    """

    name: str
    signals: tuple[Signal, ...]
    variant: str = ""

    @property
    def inputs(self) -> list[Signal]:
        return [s for s in self.signals if s.causality == "input"]

    @property
    def outputs(self) -> list[Signal]:
        return [s for s in self.signals if s.causality == "output"]

    def names(self, causality: str | None = None, required_only: bool = False) -> list[str]:
        """Signal names, optionally of one causality and only the required ones."""
        return [s.name for s in self.signals
                if (causality is None or s.causality == causality) and (s.required or not required_only)]

    def signal(self, name: str) -> Signal:
        """The signal called ``name`` (KeyError if the role has none)."""
        for s in self.signals:
            if s.name == name:
                return s
        raise KeyError(name)

    def __contains__(self, name: object) -> bool:
        return any(s.name == name for s in self.signals)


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
    Signal("speed_mps", "output", "m/s", "speed over ground (derived: hypot(vel_x, vel_y))", "derivable"),
    Signal("yaw_rate_radps", "output", "rad/s", "yaw rate"),
    Signal("pos_x_m", "output", "m", "inertial X position"),
    Signal("pos_y_m", "output", "m", "inertial Y position"),
    Signal("road_wheel_angle_rad", "output", "rad", "front road-wheel angle (0 if absent)", "optional"),
    Signal("slip_ratio_front", "output", "1", "front longitudinal slip ratio (0 if absent)", "optional"),
    Signal("slip_ratio_rear", "output", "1", "rear longitudinal slip ratio (0 if absent)", "optional"),
    Signal("tyre_force_x_front_N", "output", "N", "front axle longitudinal tyre force (0 if absent)",
           "optional"),
    Signal("tyre_force_x_rear_N", "output", "N", "rear axle longitudinal tyre force (0 if absent)",
           "optional"),
    Signal("accel_x_mps2", "output", "m/s2", "body longitudinal acceleration at the CoG (0 if absent)",
           "optional"),
    Signal("accel_y_mps2", "output", "m/s2", "body lateral acceleration at the CoG (0 if absent)",
           "optional"),
]))

_LEG_SETPOINTS = [Signal(f"leg{i}_len_setpoint_m", "input", "m", f"leg {i} length setpoint") for i in range(1, 7)]

#: Pose-setpoint inputs of the "pose" platform variant (x, y, z, roll, pitch, yaw; I axes, z down).
POSE_SETPOINTS = ("pose_x_setpoint_m", "pose_y_setpoint_m", "pose_z_setpoint_m",
                  "pose_roll_setpoint_rad", "pose_pitch_setpoint_rad", "pose_yaw_setpoint_rad")
_POSE_SP_UNITS = ("m", "m", "m", "rad", "rad", "rad")
_POSE_SP = [Signal(n, "input", u, f"pose setpoint {n[5:].split('_')[0]} (from neutral)")
            for n, u in zip(POSE_SETPOINTS, _POSE_SP_UNITS)]

_PLATFORM_OUTPUTS = [
    Signal("pos_x_m", "output", "m", "surge of frame S from neutral"),
    Signal("pos_y_m", "output", "m", "sway of frame S from neutral"),
    Signal("pos_z_m", "output", "m", "heave of frame S from neutral (z down)"),
    Signal("roll_rad", "output", "rad", "platform roll"),
    Signal("pitch_rad", "output", "rad", "platform pitch"),
    Signal("yaw_rad", "output", "rad", "platform yaw"),
    *[Signal(n, "output", u, f"{n.rsplit('_', 1)[0].replace('_', ' ')} (derived from the pose trajectory)",
             "derivable")
      for n, u in (("vel_x_mps", "m/s"), ("vel_y_mps", "m/s"), ("vel_z_mps", "m/s"),
                   ("roll_rate_radps", "rad/s"), ("pitch_rate_radps", "rad/s"), ("yaw_rate_radps", "rad/s"))],
    *[Signal(f"leg{i}_len_m", "output", "m", f"leg {i} length (derived: inverse kinematics of the pose)",
             "derivable") for i in range(1, 7)],
    *[Signal(f"leg{i}_vel_mps", "output", "m/s", f"leg {i} velocity (derived from the leg trajectory)",
             "derivable") for i in range(1, 7)],
    *[Signal(f"leg{i}_acc_mps2", "output", "m/s2", f"leg {i} acceleration (derived from the leg trajectory)",
             "derivable") for i in range(1, 7)],
    *_xyz("head_specific_force", "mps2", "m/s2", "specific force at the driver's head, frame D", "derivable"),
    *_xyz("head_angular_velocity", "radps", "rad/s", "angular velocity of frame D", "derivable"),
    # Used, when present, to derive the head motion exactly instead of from the pose trajectory.
    *[Signal(n, "output", u, f"{n.rsplit('_', 1)[0].replace('_', ' ')} (used to derive head motion)",
             "optional")
      for n, u in (("acc_x_mps2", "m/s2"), ("acc_y_mps2", "m/s2"), ("acc_z_mps2", "m/s2"),
                   ("roll_acc_radps2", "rad/s2"), ("pitch_acc_radps2", "rad/s2"),
                   ("yaw_acc_radps2", "rad/s2"))],
    Signal("limit_flags", "output", "1", "bitmask: 1 stroke, 2 velocity, 4 acceleration, 8 FK failure "
           "(0 if absent)", "optional", "Integer"),
    # The drives (a platform FMU that models them): recorded only when the FMU offers the leg
    # forces (hil.bench.builder.actuators_absent); the others are 0 when absent.
    *[Signal(n, "output", "N", f"leg {i} force on the platform along the leg, compression positive",
             "optional") for i, n in enumerate(LEG_FORCE, 1)],
    *[Signal(n, "output", "N.m", f"motor {i} torque, extending positive", "optional")
      for i, n in enumerate(MOTOR_TORQUE, 1)],
    *[Signal(n, "output", "W", f"electrical power of drive {i}, motoring positive", "optional")
      for i, n in enumerate(LEG_POWER, 1)],
    Signal("power_total_W", "output", "W", "electrical power of the six drives, motoring positive", "optional"),
    *[Signal(n, "output", "1", f"I2t thermal load of drive {i} (1 = the continuous rating)", "optional")
      for i, n in enumerate(THERMAL_LOAD, 1)],
    *[Signal(n, "output", "1", f"drive {i} at its peak torque during the last step (0/1)", "optional",
             "Integer") for i, n in enumerate(SATURATED, 1)],
]

#: Platform role, variant "legs": six leg-length setpoints in (our stewart_platform FMU).
PLATFORM = Role("platform", tuple(_LEG_SETPOINTS + _PLATFORM_OUTPUTS), "legs")
#: Platform role, variant "pose": a 6-DOF pose setpoint in.
PLATFORM_POSE = Role("platform", tuple(_POSE_SP + _PLATFORM_OUTPUTS), "pose")

ROLES = {"vehicle": VEHICLE, "platform": PLATFORM}


def role_for(name: str, variant: str = "legs") -> Role:
    """The role contract ``name`` (``"vehicle"``/``"platform"``), platform ``variant`` legs|pose.

    Raises
    ------
    ValueError
        Unknown role or variant (naming the known ones).
    """
    if name == "vehicle":
        return VEHICLE
    if name == "platform":
        if variant == "legs":
            return PLATFORM
        if variant == "pose":
            return PLATFORM_POSE
        raise ValueError(f"unknown platform variant {variant!r}; expected 'legs' or 'pose'")
    raise ValueError(f"unknown role {name!r}; expected 'vehicle' or 'platform'")


class Layout:
    """An ordered vector of named signals: positions, slices and units from one list of names.

    Parameters
    ----------
    names : sequence of str
        Signal names in vector order (unique).
    units : sequence of str, optional
        Their units (default: from the role contracts, else from the name suffix).
    """

    def __init__(self, names: Sequence[str], units: Sequence[str] | None = None):
        self.names = tuple(names)
        if len(set(self.names)) != len(self.names):
            raise ValueError(f"Layout: duplicate names in {self.names}")
        self.index = {n: k for k, n in enumerate(self.names)}
        self.units = tuple(units) if units is not None else tuple(_unit(n) for n in self.names)
        if len(self.units) != len(self.names):
            raise ValueError("Layout: one unit per name")

    def __len__(self) -> int:
        return len(self.names)

    def slice(self, group: Iterable[str]) -> slice:
        """The slice of a contiguous group of names, in order (ValueError otherwise).

        >>> Layout(("a_m", "b_m", "c_m")).slice(("b_m", "c_m"))
        slice(1, 3, None)
        """
        group = tuple(group)
        start = self.index[group[0]]
        if self.names[start:start + len(group)] != group:
            raise ValueError(f"Layout: {group} is not a contiguous run of {self.names}")
        return slice(start, start + len(group))

    def indices(self, group: Iterable[str]) -> list[int]:
        """Positions of ``group`` (any order)."""
        return [self.index[n] for n in group]


def _unit(name: str) -> str:
    for role in (VEHICLE, PLATFORM, PLATFORM_POSE):
        if name in role:
            return role.signal(name).unit
    return unit_of(name)


#: Vehicle role inputs, in the order the bench writes them.
VEHICLE_IN = Layout(VEHICLE.names("input"))
#: Vehicle role outputs the bench reads, in role order.
VEHICLE_OUT = Layout(VEHICLE.names("output"))
#: Platform (legs variant) inputs.
PLATFORM_IN = Layout(LEG_SETPOINT)
#: Platform Real outputs the bench reads: pose, rates, legs (length, velocity, acceleration), head.
PLATFORM_OUT = Layout(POSE + POSE_RATE + LEG_LEN + LEG_VEL + LEG_ACC + HEAD)
#: Platform Integer outputs the bench reads.
PLATFORM_INT_OUT = Layout(("limit_flags",))
#: Platform actuator outputs the bench reads when the platform offers them (Real, then the flags).
PLATFORM_ACT_OUT = Layout(ACTUATOR)
PLATFORM_SAT_OUT = Layout(SATURATED)
