"""The bench's shared state: every signal of the current tick, one object, one owner per field.

The vectors are laid out by the signal registry (:mod:`hil.signals`): ``veh`` in the order of
:data:`~hil.signals.VEHICLE_OUT`, ``plat`` in the order of :data:`~hil.signals.PLATFORM_OUT`.
The 1 kHz blocks keep them as plain lists of float: numpy costs about 1 µs per operation on 3- to
36-element vectors, several times the arithmetic itself.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from hil.motion import VehicleMotion
from hil.signals import HEAD_F, HEAD_OMEGA, PLATFORM_ACT_OUT, PLATFORM_OUT, PLATFORM_SAT_OUT, VEHICLE_IN, VEHICLE_OUT

#: Slices of the head motion in the vehicle and platform vectors (registry-generated).
VEH_F = VEHICLE_OUT.slice(HEAD_F)
VEH_OMEGA = VEHICLE_OUT.slice(HEAD_OMEGA)
PLAT_F = PLATFORM_OUT.slice(HEAD_F)
PLAT_OMEGA = PLATFORM_OUT.slice(HEAD_OMEGA)


def _zeros(n: int) -> list[float]:
    return [0.0] * n


@dataclass
class BenchState:
    """Every signal of the current tick (each field written by the block that owns it).

    Attributes
    ----------
    veh_in : list of float
        Vehicle inputs (:data:`~hil.signals.VEHICLE_IN`), written by the driver.
    veh : list of float
        Vehicle outputs (:data:`~hil.signals.VEHICLE_OUT`), written by the vehicle FMU block or
        the telemetry replay (head motion only).
    motion : VehicleMotion
        Telemetry replay only: the recorded motion of this cueing period.
    sp_prev, sp_from, sp_to : list of float
        The last three targets of the pose setpoint stream (m, rad, order
        :data:`~hil.motion.DOF_NAMES`), ``sp_to`` the newest, taken at tick ``sp_tick``: the
        control points of the stream's segment over the cueing period from ``sp_tick``
        (:meth:`sample`).
    legs_prev, legs_from, legs_to : list of float
        The same for the leg lengths of those poses, m (the stream the link sends).
    pose_cmd, legs_sp : list of float
        This tick's interpolated pose and leg setpoints (what the link sends).
    legs_cmd : list of float
        Leg commands the platform receives from the node (m).
    plat : list of float
        Platform outputs (:data:`~hil.signals.PLATFORM_OUT`).
    limit_flags : int
        Platform limit bitmask.
    act : list of float
        The platform's drives (:data:`~hil.signals.PLATFORM_ACT_OUT`) then their saturation flags
        (:data:`~hil.signals.PLATFORM_SAT_OUT`); 0 unless the platform reports them.
    force : list of float
        The leg forces the platform reported after its last step (N, every tick; 0 unless the
        platform reports its drives): the node supervises them. A remote platform's: those of the
        last LegForce pair the bench heard (NaN before the first; :class:`~hil.bench.blocks.RemotePlatformBlock`).
    node_state : int
        Index of the node's state in :data:`~hil.signals.NODE_STATES`.
    sp_status : str
        Status of the last cueing step (``"ok"``, ``"fallback:..."``, ``"overrun"``...).
    solve_ms : float
        Wall time of the last cueing step, ms (timing only: never in the trace).
    commands : list of str
        Node commands (``"park"``, ``"estop"``...) the link sends at its next tick.
    """

    veh_in: list = field(default_factory=lambda: _zeros(len(VEHICLE_IN)))
    veh: list = field(default_factory=lambda: _zeros(len(VEHICLE_OUT)))
    motion: VehicleMotion = field(default_factory=VehicleMotion.at_rest)
    sp_prev: list = field(default_factory=lambda: _zeros(6))
    sp_from: list = field(default_factory=lambda: _zeros(6))
    sp_to: list = field(default_factory=lambda: _zeros(6))
    sp_tick: int = 0
    legs_prev: list = field(default_factory=lambda: _zeros(6))
    legs_from: list = field(default_factory=lambda: _zeros(6))
    legs_to: list = field(default_factory=lambda: _zeros(6))
    pose_cmd: list = field(default_factory=lambda: _zeros(6))
    legs_sp: list = field(default_factory=lambda: _zeros(6))
    legs_cmd: list = field(default_factory=lambda: _zeros(6))
    plat: list = field(default_factory=lambda: _zeros(len(PLATFORM_OUT)))
    limit_flags: int = 0
    act: list = field(default_factory=lambda: _zeros(len(PLATFORM_ACT_OUT) + len(PLATFORM_SAT_OUT)))
    force: list = field(default_factory=lambda: _zeros(6))
    node_state: int = 0
    sp_status: str = "ok"
    solve_ms: float = 0.0
    commands: list = field(default_factory=list)

    def neutral_legs(self, legs_m) -> None:
        """Start every leg vector at ``legs_m`` (the neutral leg lengths)."""
        legs = [float(x) for x in legs_m]
        self.legs_sp, self.legs_cmd = list(legs), list(legs)
        self.legs_prev, self.legs_from, self.legs_to = list(legs), list(legs), list(legs)

    def target(self, tick: int, pose, legs) -> None:
        """A new target of the stream from ``tick``: the pose (6,) and its legs (6,) at the end of
        the cueing period, the newest control point of :meth:`sample`."""
        self.sp_prev, self.sp_from, self.sp_to = self.sp_from, self.sp_to, list(pose)
        self.legs_prev, self.legs_from, self.legs_to = self.legs_from, self.legs_to, list(legs)
        self.sp_tick = tick

    def sample(self, u: float) -> None:
        """This tick's ``pose_cmd`` and ``legs_sp`` at the fraction ``u`` in (0, 1] of the cueing
        period from ``sp_tick``.

        The stream is the uniform quadratic B-spline of the targets: over the period from
        ``sp_tick`` it runs from the midpoint of ``sp_prev`` and ``sp_from`` to the midpoint of
        ``sp_from`` and ``sp_to``, with the velocity going linearly from ``(sp_from − sp_prev)/T``
        to ``(sp_to − sp_from)/T`` and the acceleration the targets' second difference over T²,
        constant over the period. So the stream's position, velocity and acceleration stay
        within the hull of the targets' (each leg inside the stroke, no faster and no harder than
        the targets' differences), and the velocity never steps: the legs follow it without the
        node's acceleration limit cutting the corners of a linearly interpolated stream (whose
        velocity steps every period, 90 m/s² for one 1 ms tick at 0.09 m/s per step). The price is
        half a period (5 ms at 100 Hz) of lag behind linear interpolation.
        """
        w0 = 0.5 * (1.0 - u) * (1.0 - u)
        w2 = 0.5 * u * u
        w1 = 1.0 - w0 - w2
        self.pose_cmd = [w0 * a + w1 * b + w2 * c for a, b, c in zip(self.sp_prev, self.sp_from, self.sp_to)]
        self.legs_sp = [w0 * a + w1 * b + w2 * c for a, b, c in zip(self.legs_prev, self.legs_from, self.legs_to)]

    def hold(self, tick: int) -> None:
        """No new setpoint: the stream goes on to the last target and stays there."""
        self.target(tick, self.sp_to, self.legs_to)

    def coast(self, tick: int) -> None:
        """No new setpoint in time (a late plan): the stream goes on for one more period at the
        velocity of its last segment's end, as the cueing's own trajectory does, and the next
        plan continues from there. Holding instead stopped the stream, and the next plan covered
        two periods' motion in one: twice the velocity and a step in acceleration, which took the
        platform past its limits (one late plan on the lane change, 1-4 violations)."""
        self.target(tick, [2.0 * b - a for a, b in zip(self.sp_from, self.sp_to)],
                    [2.0 * b - a for a, b in zip(self.legs_from, self.legs_to)])

    def freeze(self, tick: int) -> None:
        """Stop the stream where it is now (safe stop: the pose held until the node parks)."""
        self.sp_prev, self.sp_from, self.sp_to = list(self.pose_cmd), list(self.pose_cmd), list(self.pose_cmd)
        self.legs_prev, self.legs_from, self.legs_to = list(self.legs_sp), list(self.legs_sp), list(self.legs_sp)
        self.sp_tick = tick


def vehicle_motion(veh: list) -> VehicleMotion:
    """The :class:`VehicleMotion` of a vehicle output vector (:data:`~hil.signals.VEHICLE_OUT`)."""
    return VehicleMotion(np.array(veh[VEH_F], float), np.array(veh[VEH_OMEGA], float),
                         euler_rad=np.array(veh[_EULER], float), velocity_mps=np.array(veh[_VEL], float),
                         road_wheel_angle_rad=float(veh[_RWA]),
                         slip_ratio=np.array([veh[_SLIP_F], veh[_SLIP_R]], float),
                         tyre_force_x_N=np.array([veh[_FX_F], veh[_FX_R]], float))


_EULER = VEHICLE_OUT.slice(("roll_rad", "pitch_rad", "yaw_rad"))
_VEL = VEHICLE_OUT.slice(("vel_x_mps", "vel_y_mps"))
_RWA, _SLIP_F, _SLIP_R, _FX_F, _FX_R = VEHICLE_OUT.indices(
    ("road_wheel_angle_rad", "slip_ratio_front", "slip_ratio_rear", "tyre_force_x_front_N", "tyre_force_x_rear_N"))
