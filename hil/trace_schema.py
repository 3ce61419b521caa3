"""The trace schema: every column of a run's trace (``trace.csv`` / ``trace.mf4``), its unit and group.

Declared once here (layer 0, from the signal registry :mod:`hil.signals`) and used by whoever
writes or reads a trace: the bench's recorder (``hil.bench.trace`` adds only the getters over the
bench state), the trace writer and reader (``hil.analysis.recording``), the metrics of a run
(``hil.bench.summary``), the report (``hil.analysis.report``), the regression
(``hil.analysis.regress``) and the live page (``hil.live.page``, ``hil.live.snapshot``). No other
module spells a column name (``tests/test_trace_schema.py`` scans them).

Columns, in trace order, group by group (:data:`GROUPS`)::

    time_s                                                   TIME
    steering_wheel_angle_rad, throttle, brake                DRIVER (the vehicle role's inputs) ┐ not in a
    speed_mps, vehicle_pos_x_m, vehicle_pos_y_m              VEHICLE_STATE                      ┘ telemetry replay
    vehicle_f_{x,y,z}_mps2, vehicle_omega_{x,y,z}_radps      VEHICLE_HEAD (frame E)
    setpoint_{x_m, ..., yaw_rad}                             SETPOINT (pose setpoint sent)
    platform_{x_m, ..., yaw_rad}, platform_{vel_x_mps, ...}  PLATFORM_POSE, PLATFORM_RATE
    leg{i}_len_cmd_m                                         LEG_CMD (leg commands of the node)
    leg{i}_len_m, leg{i}_vel_mps, leg{i}_acc_mps2            LEGS (the registry's names)
    platform_f_{x,y,z}_mps2, platform_omega_{x,y,z}_radps    PLATFORM_HEAD (frame D)
    felt_{vehicle,platform}_f_{x,y,z}_mps2,                  FELT (the nonlinear vestibular model)
    felt_{vehicle,platform}_omega_{x,y,z}_radps
    platform_limit_flags, node_state                         DISCRETE (node_state: index into
                                                             :data:`hil.signals.NODE_STATES`)
    leg{i}_force_N                                           LEG_FORCE   ┐ ACTUATORS (the registry's
    motor{i}_torque_Nm, leg{i}_power_W, power_total_W,       DRIVES      ┘ names; only when the
    leg{i}_thermal_load, leg{i}_saturated                                    platform reports them)

The optional groups (:data:`OPTIONAL_GROUPS`) are in a trace only when the run has them. A
platform FMU that offers leg forces and computes them (our FMU's ``rigid_body`` model; its
``kinematic`` model outputs 0 and is not recorded) gives both, the *actuators*
(:func:`columns` takes ``actuators``). A remote platform (``platform.fmu = "remote"``) on a DBC
with the LegForce frames gives the leg forces alone (``leg_forces``): those it sends with its
status, sample-and-hold from the tick the bench hears a pair, NaN before the first.

Units (``trace.units.json``): ``"1"`` for the discrete columns, else the unit the name's suffix
declares (:func:`hil.signals.unit_of`).

>>> columns()[:4]
('time_s', 'steering_wheel_angle_rad', 'throttle', 'brake')
>>> PLATFORM_POSE[3], unit(PLATFORM_POSE[3]), unit(NODE_STATE)
('platform_roll_rad', 'rad', '1')
"""

from __future__ import annotations

from hil.signals import (ACTUATOR, AXES, LEG_ACC, LEG_FORCE, LEG_LEN, LEG_POWER, LEG_VEL, MOTOR_TORQUE, POSE,
                         POSE_RATE, POWER_TOTAL, SATURATED, THERMAL_LOAD, VEHICLE_IN, unit_of)

__all__ = ["TIME", "DRIVER", "VEHICLE_STATE", "VEHICLE_STATE_SOURCES", "DOF", "VEHICLE_HEAD", "PLATFORM_HEAD",
           "SETPOINT", "PLATFORM_POSE", "PLATFORM_RATE", "LEG_CMD", "LEGS", "FELT_VEHICLE", "FELT_PLATFORM", "FELT",
           "FELT_PAIRS", "HEAD_PAIRS", "LIMIT_FLAGS", "NODE_STATE", "DISCRETE", "GROUPS", "TELEMETRY_ABSENT",
           "ACTUATORS", "LEG_FORCE", "MOTOR_TORQUE", "LEG_POWER", "POWER_TOTAL", "THERMAL_LOAD", "SATURATED",
           "DRIVES", "OPTIONAL_GROUPS", "has_actuators", "has_leg_forces",
           "head_columns", "felt_columns", "columns", "unit", "units"]

#: The time column, s (always first).
TIME = "time_s"
#: Driver inputs: the vehicle role's inputs, under their role names.
DRIVER = VEHICLE_IN.names
#: The vehicle outputs the trace records (role names), and their trace names (same order).
VEHICLE_STATE_SOURCES = ("speed_mps", "pos_x_m", "pos_y_m")
VEHICLE_STATE = ("speed_mps", "vehicle_pos_x_m", "vehicle_pos_y_m")
#: The pose DOF without the role's ``pos_`` (``x_m``, ..., ``yaw_rad``), the stem of the pose columns.
DOF = tuple(n.replace("pos_", "") for n in POSE)


def head_columns(who: str) -> tuple[str, ...]:
    """Head motion of ``who`` (``"vehicle"``/``"platform"``): f x, y, z (m/s²), then ω x, y, z (rad/s)."""
    return tuple(f"{who}_f_{a}_mps2" for a in AXES) + tuple(f"{who}_omega_{a}_radps" for a in AXES)


def felt_columns(who: str) -> tuple[str, ...]:
    """Felt signals of ``who``: felt f x, y, z (m/s²), then felt ω x, y, z (rad/s)."""
    return tuple(f"felt_{n}" for n in head_columns(who))


VEHICLE_HEAD = head_columns("vehicle")
PLATFORM_HEAD = head_columns("platform")
#: Pose setpoint sent (interpolated to the tick).
SETPOINT = tuple(f"setpoint_{n}" for n in DOF)
#: Platform pose and pose rates (the platform FMU's outputs).
PLATFORM_POSE = tuple(f"platform_{n}" for n in DOF)
PLATFORM_RATE = tuple(f"platform_{n}" for n in POSE_RATE)
#: Leg commands the platform receives from the node, m.
LEG_CMD = tuple(n.replace("_len_m", "_len_cmd_m") for n in LEG_LEN)
#: Platform legs: lengths, velocities, accelerations (the registry's names).
LEGS = LEG_LEN + LEG_VEL + LEG_ACC
FELT_VEHICLE = felt_columns("vehicle")
FELT_PLATFORM = felt_columns("platform")
#: The felt columns in trace order: vehicle f, platform f, vehicle ω, platform ω.
FELT = FELT_VEHICLE[:3] + FELT_PLATFORM[:3] + FELT_VEHICLE[3:] + FELT_PLATFORM[3:]
#: Felt channel (``felt_f_x`` ... ``felt_omega_z``, the score's channels) -> its vehicle and platform column.
FELT_PAIRS = tuple((f"felt_{q}_{a}", v, p) for (q, a), v, p in
                   zip([(q, a) for q in ("f", "omega") for a in AXES], FELT_VEHICLE, FELT_PLATFORM))
#: Head channel (``head_f_x`` ... ``head_omega_z``) -> its vehicle and platform column.
HEAD_PAIRS = tuple((f"head_{q}_{a}", v, p) for (q, a), v, p in
                   zip([(q, a) for q in ("f", "omega") for a in AXES], VEHICLE_HEAD, PLATFORM_HEAD))
#: Platform limit bitmask and node state (integers, unit "1").
LIMIT_FLAGS = "platform_limit_flags"
NODE_STATE = "node_state"
DISCRETE = (LIMIT_FLAGS, NODE_STATE)
#: The platform's drives (registry names): leg forces, motor torques, powers, I²t loads, then the
#: per-leg saturation flags (0/1, unit "1").
ACTUATORS = ACTUATOR + SATURATED
#: The drives' columns after the leg forces (a trace has them when the platform FMU reports its
#: drives; a remote platform's trace has the leg forces alone, as heard in its LegForce frames).
DRIVES = ACTUATORS[len(LEG_FORCE):]

#: The trace's groups in column order: (group, columns).
GROUPS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("time", (TIME,)),
    ("driver", DRIVER),
    ("vehicle_state", VEHICLE_STATE),
    ("vehicle_head", VEHICLE_HEAD),
    ("setpoint", SETPOINT),
    ("platform_pose", PLATFORM_POSE + PLATFORM_RATE),
    ("leg_cmd", LEG_CMD),
    ("platform_legs_head", LEGS + PLATFORM_HEAD),
    ("felt", FELT),
    ("discrete", DISCRETE),
    ("leg_force", LEG_FORCE),
    ("drives", DRIVES),
)
#: Groups in a trace only when the run has them: ``leg_force`` when the platform reports its leg
#: forces (its FMU, or a remote platform's LegForce frames), ``drives`` when its FMU reports its
#: drives (with the leg forces: the ``actuators`` of :func:`columns`).
OPTIONAL_GROUPS = ("leg_force", "drives")
#: Groups a telemetry replay does not record (it has no vehicle model).
TELEMETRY_ABSENT = ("driver", "vehicle_state")


def columns(*, telemetry: bool = False, actuators: bool = False, leg_forces: bool | None = None) -> tuple[str, ...]:
    """Every column of a trace, in order (``telemetry``: a telemetry replay's trace; ``actuators``:
    the platform reports its drives, leg forces included; ``leg_forces`` (default: ``actuators``):
    the leg forces alone, a remote platform's)."""
    have = {"leg_force": actuators if leg_forces is None else (leg_forces or actuators), "drives": actuators}
    return tuple(n for g, names in GROUPS if not (telemetry and g in TELEMETRY_ABSENT)
                 and have.get(g, True) for n in names)


def has_actuators(names) -> bool:
    """Whether a trace with the columns ``names`` records the platform's drives."""
    return all(n in names for n in ACTUATORS)


def has_leg_forces(names) -> bool:
    """Whether a trace with the columns ``names`` records the platform's leg forces (with its
    drives, or alone: a remote platform's, heard in its LegForce frames)."""
    return all(n in names for n in LEG_FORCE)


def unit(name: str) -> str:
    """The unit of a trace column: ``"1"`` for :data:`DISCRETE` and :data:`SATURATED`, else its name suffix's."""
    return "1" if name in DISCRETE or name in SATURATED else unit_of(name)


def units(names) -> tuple[str, ...]:
    """:func:`unit` of each name."""
    return tuple(unit(n) for n in names)
