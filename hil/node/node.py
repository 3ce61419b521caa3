"""The platform node: the guarding receiver between the CAN link and the leg servos.

It behaves like a motion controller's front end. Driven once per master tick::

    frames (CAN, this tick) --> PlatformNode.step(tick, frames) --> legs_cmd_m (6,) --> platform servos
                                         |
                                         +--> outbox(): PlatformStatus + LegFeedback (+ LegForce) frames

States (``PlatformStatus.State``)::

    off --power-up (first step)--> parked --engage--> engaging --caught up--> engaged
    engaged/engaging --park--> parking --at park pose--> parked      (engage from parking: engaging)
    any --estop / watchdog / E2E error limit / limit / overforce / i2t--> fault (latched, ramps to park)
    fault --reset--> parking/parked   (then an explicit engage is needed)

**Engage ramp** (:meth:`PlatformNode._engage_ramp_target`): every engage after the first one since
power-up (so after an operator park, or an E-stop or any fault and a reset) blends the legs from
where they are (the park pose, once parked) into the setpoint trajectory over ``engage_ramp_s``:
the target is ``from + σ(t)·(trajectory(t) − from)``, σ the quintic smoothstep
:func:`engage_blend` of ``t / engage_ramp_s`` run through the limiter (:func:`limit_step` on σ)
so that the blend's own leg velocity and acceleration stay inside ``ramp_vel_mps`` and the
ramp's acceleration (``ramp_acc_mps2``, the park's force bound); then the node is engaged on the
trajectory itself. The first engage after power-up joins the trajectory as it always did (the
bench engages at its first tick, the trajectory at rest at neutral).

**Frame checks** (each rejection is counted by reason, see :data:`REJECT_REASONS`): error, remote,
extended-id or FD frames (``format``); ids the node does not receive (``unknown_id``); not 8 bytes
(``length``); E2E CRC wrong (``crc``); alive counter: with ``d = (counter - last accepted) mod 16``
per message, ``d == 0`` is ``repeated`` and ``d > counter_max_delta`` is ``sequence`` (stale or too
many frames lost; the frame is dropped and the receiver resynchronises to its counter, AUTOSAR
"wrong sequence"); the first frame after power-up is accepted; a ``Request`` outside the value table
is ``value``. A setpoint is the pair LegSetpoint123 + LegSetpoint456 with equal counters.

**Motion** (the safety core): every setpoint is clamped into the stroke
``[len_min + margin, len_max - margin]``; the commanded legs follow the clamped setpoints
(first-order hold over one setpoint period, de-quantised by a triangular FIR of
:data:`~hil.platform.limits.SMOOTH_TICKS` (:func:`~hil.platform.limits.smooth_target`: 4 ms of
delay; the link's 10 µm quanta otherwise step the legs' acceleration by ±10 m/s² at the tick
rate, which a stiff drive partly follows) through a per-leg limiter that keeps, at every tick,
``|v| <= vel_max``, ``|Δv| <= acc_max·dt`` and the exact discrete braking distance to both stroke
ends, so no input sequence can push a leg past its stroke or limits (:func:`limit_step`). Engaging,
parking and fault ramps use the slower ``ramp_vel_mps``/``ramp_acc_mps2`` where the state allows,
and never less braking than the full limits. Engaging onto a moving trajectory, what the hard
limits made the legs lag of the trajectory's own motion is shed at ``acc_max``, not at the ramp's
acceleration (docs/models.md §7).

**DOF guard** (a node built on a platform config; bare :class:`LegLimits` guard the legs only):
behind the leg limiter, the pose of the commanded legs is kept inside the DOF envelope (position
box less ``dof_margin``, velocity and acceleration limits less ``dof_rate_margin``, braking
distance to the position limits) by a reference trajectory inside that box which the legs pass
through unchanged while their pose stays within :data:`DOF_TUBE` of it (rounding); otherwise the
guard takes over from the commanded pose and its reference tracks the setpoint trajectory's pose
with the leg limiter's law inside the DOF box (the trajectory's own motion wherever the box
allows it, the rest returned by a braking-aware correction), its legs, inside the legs' own
limits, commanded, until it is back on the trajectory (:meth:`PlatformNode._guard_dofs`): no
step at the takeover, none at the hand-back. The legs' limits are never given up for the DOFs'.

**Force supervision** (a platform that reports its leg forces, ``step(..., legs_force_N=...)``;
limits from ``[node]`` or, by default, the platform file's ``[actuator]``): a leg force whose
magnitude stays above ``force_limit_N`` on more than ``over_force_s`` worth of consecutive ticks
latches ``overforce``; each leg's I²t thermal state, the first-order model
``θ' = ((F/force_cont_N)² - θ) / thermal_time_constant_s`` from θ = 0 (integrated exactly for a
force held over each tick, as the drives' I²t), crossing ``i2t_limit`` latches ``i2t``
(:class:`ForceSupervisor`). Both park the platform under power like any fault: never a drop. A
reset clears the faults, not the supervision's state: a leg still above its limit, or still hot,
latches again. The node sends the forces back in the LegForce frames with its status.

**Park inside the forces** (a platform config with ``[payload]`` and ``[actuator]``): the park
ramp's and the braking acceleration are bounded by :func:`hil.platform.dynamics.park_acc_bound`
so that the forces a park needs stay below ``park_force_fraction`` of the force limit.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Iterable, Sequence

import can
import numpy as np

from hil.config import check_range
from hil.errors import ConfigError
from hil.can import REQUESTS, LinkCodec
from hil.can.frame import data_frame
from hil.platform import limits as limiter
from hil.platform.kinematics import (forward_kinematics, inverse_kinematics, leg_jacobian_inverse_into,
                                     newton_pose_into)
from hil.platform.limits import (dof_box_into, dof_track_into, guard_pass, guard_rates_into, guard_tick, leg_box_into,
                                 legs_brake_ok, limit_step, segment_target, smooth_target, start_segment,
                                 track_segment)

#: How far (m in x y z, rad in roll pitch yaw) the pose of the commanded legs may be from the DOF
#: guard's reference before the guard takes over (:meth:`PlatformNode._guard_dofs`): rounding
#: only (a hundredth of the link's leg quantum). The de-quantised stream
#: (:func:`~hil.platform.limits.smooth_target`) inside the envelope is inside the DOF box tick
#: by tick, so the guard takes over exactly where it leaves it, before a pose off the reference
#: could build up an excess the bench's 10 ms samples see.
DOF_TUBE = np.full(6, 1e-7)

#: Reasons a received frame is rejected.
REJECT_REASONS = ("crc", "repeated", "sequence", "length", "unknown_id", "format", "value")

#: Peaks of the engage blend's derivatives (:func:`engage_blend`): ``max ds/du = 15/8`` (at
#: u = 1/2) and ``max |d²s/du²| = 10/√3 ≈ 5.77`` (at u = 1/2 ∓ √3/6). A blend of amplitude ``A``
#: (m) over ``T`` (s) adds at most ``15/8·A/T`` to a leg's velocity and ``10/√3·A/T²`` to its
#: acceleration (the C1 smoothstep 3u² − 2u³: 3/2·A/T and 6·A/T², with acceleration steps at
#: both ends).
ENGAGE_BLEND_PEAK_RATE = 15.0 / 8.0
ENGAGE_BLEND_PEAK_ACC = 10.0 / math.sqrt(3.0)


def engage_blend(u: float) -> float:
    """The engage ramp's blend ``s(u) = 10u³ − 15u⁴ + 6u⁵`` for ``u`` clipped into [0, 1].

    The quintic smoothstep: s(0) = 0, s(1) = 1, and its first and second derivatives vanish at
    both ends (C2), so the legs leave the park pose and join the trajectory without a step of
    velocity or acceleration; its derivatives' peaks are :data:`ENGAGE_BLEND_PEAK_RATE` and
    :data:`ENGAGE_BLEND_PEAK_ACC`."""
    u = 0.0 if u < 0.0 else (1.0 if u > 1.0 else u)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


@dataclass(frozen=True)
class LegLimits:
    """Leg stroke and rate limits, SI.

    No defaults: the one source of these numbers is the platform file's ``[legs]`` table (and
    its geometry for the neutral lengths); build them with :meth:`from_platform` from
    ``hil.platform.kinematics.load_platform(...)``, as the bench builder and ``hil node`` do.

    Attributes
    ----------
    len_min_m, len_max_m : float
        Leg length range, m.
    vel_max_mps : float
        Leg speed limit, m/s.
    acc_max_mps2 : float
        Leg acceleration limit, m/s².
    neutral_leg_len_m : tuple of 6 float
        Leg lengths at the neutral pose, m.
    """

    len_min_m: float
    len_max_m: float
    vel_max_mps: float
    acc_max_mps2: float
    neutral_leg_len_m: tuple[float, ...]

    def __post_init__(self):
        check_range("len_min_m", self.len_min_m, 0.0, lo_open=True, unit="m")
        check_range("len_max_m", self.len_max_m, self.len_min_m, lo_open=True, unit="m")
        check_range("vel_max_mps", self.vel_max_mps, 0.0, lo_open=True, unit="m/s")
        check_range("acc_max_mps2", self.acc_max_mps2, 0.0, lo_open=True, unit="m/s^2")
        if len(self.neutral_leg_len_m) != 6:
            raise ValueError(f"neutral_leg_len_m: expected 6 lengths, found {len(self.neutral_leg_len_m)}")
        for i, n in enumerate(self.neutral_leg_len_m):
            check_range(f"neutral_leg_len_m[{i}]", n, self.len_min_m, self.len_max_m, unit="m")

    @classmethod
    def from_platform(cls, cfg) -> "LegLimits":
        """From anything with ``len_min_m, len_max_m, vel_max_mps, acc_max_mps2, neutral_leg_len_m``
        (e.g. ``hil.platform.kinematics.load_platform()``)."""
        return cls(float(cfg.len_min_m), float(cfg.len_max_m), float(cfg.vel_max_mps),
                   float(cfg.acc_max_mps2), tuple(float(x) for x in np.broadcast_to(cfg.neutral_leg_len_m, (6,))))


#: Longest accepted ``node.watchdog_s``, s (see :class:`NodeParams`): legs braking from 0.6 m/s
#: at a few m/s^2 stop within ~0.2 s; a silent bench noticed after a second at most.
WATCHDOG_MAX_S = 1.0


#: Longest accepted ``node.over_force_s``, s: an actuator above its peak force for seconds is
#: being overpowered (or is not the actuator the limit describes).
OVER_FORCE_MAX_S = 5.0


@dataclass(frozen=True)
class NodeParams:
    """Parameters of the platform node (TOML table ``[node]``, via :func:`hil.config.from_dict`).

    Attributes
    ----------
    dt_s : float
        Node tick, s (the master's base step; ``step`` is called every tick).
    setpoint_period_s : float
        Expected setpoint period, s (first-order hold length; a whole number of ticks).
    watchdog_s : float
        No valid setpoint pair for this long while engaging/engaged latches ``watchdog``, s: at
        least one setpoint period and at most :data:`WATCHDOG_MAX_S`. The watchdog is what parks
        the platform when the bench goes silent (a dead process, a cut cable); it must fire within
        a few setpoint periods, long before legs braking from their top speed could run through the
        stroke, so a watchdog of seconds (or 1e9 s: none) is refused, not accepted.
    park_offset_m : float
        Park pose: every leg at neutral + this, m (0: neutral; negative: a low park position).
    ramp_vel_mps, ramp_acc_mps2 : float
        Speed and acceleration limits of the engage, park and fault ramps.
    brake_acc_mps2 : float
        Leg deceleration towards the last setpoint when setpoints go stale while engaged, and of a
        leg still faster than ``ramp_vel_mps`` when parking or after a fault, m/s². This and
        ``ramp_acc_mps2`` are further bounded by the actuators at the payload
        (:func:`~hil.platform.dynamics.park_acc_bound`, :attr:`PlatformNode.ramp_acc_mps2`).
    extrapolate_s : float
        A setpoint that does not arrive in time (lost or rejected frame) is bridged for up to this
        long by continuing the last setpoint segment at its velocity; after that the setpoints
        count as stale and the legs brake to rest (0: brake at once), s.
    counter_max_delta : int
        Largest accepted alive-counter step (1..15); 1 tolerates no lost frame.
    stroke_margin_m : float
        Setpoints are clamped into ``[len_min + margin, len_max - margin]``, m.
    e2e_error_limit : int
        This many consecutive CRC (counter) failures of a setpoint frame while engaging/engaged
        latch the ``crc`` (``counter``) fault; 0 never latches (the watchdog still does).
    latch_limit_fault : bool
        A setpoint outside the stroke latches ``limit`` (otherwise it is only clamped and counted).
    engage_tol_m : float
        Engaging becomes engaged when every leg is within this of the setpoint trajectory, m.
    engage_ramp_s : float
        Duration of the engage ramp of every engage after the first since power-up (after a park,
        or a fault and a reset), s, in [1, 5]: the legs blend from where they are into the
        setpoint trajectory (module docstring); longer when the blend's own leg velocity or
        acceleration would exceed the ramp limits.
    status_period_s : float
        Period of the PlatformStatus and LegFeedback frames, s.
    force_limit_N : float or None
        Over-force threshold on a leg force's magnitude, N; None: the platform file's peak leg
        force (``[actuator]``: ``motor_torque_peak_Nm · 2π gear_ratio / ballscrew_pitch_m``).
    over_force_s : float
        A leg force above ``force_limit_N`` on more consecutive ticks than this (whole ticks of
        ``dt_s``) latches ``overforce``, s.
    force_cont_N : float or None
        The I²t reference (the drives' continuous leg force), N; None: the platform file's.
    thermal_time_constant_s : float or None
        Time constant of the I²t model, s; None: the platform file's ``[actuator]``.
    i2t_limit : float
        I²t level (1 = the steady state of a leg at its continuous force) that latches ``i2t``.
    park_force_fraction : float
        The park's accelerations keep the leg forces they need below this fraction of
        ``force_limit_N`` (:func:`park_acc_bound`; a platform config with payload and actuators).
    """

    dt_s: float = 0.001
    setpoint_period_s: float = 0.001
    watchdog_s: float = 0.02
    park_offset_m: float = 0.0
    ramp_vel_mps: float = 0.1
    ramp_acc_mps2: float = 0.5
    counter_max_delta: int = 2
    stroke_margin_m: float = 0.005
    e2e_error_limit: int = 10
    latch_limit_fault: bool = False
    engage_tol_m: float = 1e-4
    status_period_s: float = 0.01
    #: Leg deceleration when setpoints go stale (none for a setpoint period while engaged): the
    #: legs come to rest at the last setpoint at this rate instead of the hard limit, so a silent
    #: link never jolts the platform past its DOF acceleration envelope, m/s².
    brake_acc_mps2: float = 3.0
    #: Bridge a lost or rejected setpoint (1 % corrupted frames at 1 kHz: one every ~0.1 s) by
    #: extrapolating the last segment for up to 3 ms, as motion controllers do: stopping the target
    #: for one tick and catching up the next jerks the platform past its acceleration envelope.
    extrapolate_s: float = 0.003
    #: The DOF guard (a node built on a platform config: geometry and DOF envelope) keeps the
    #: pose of the commanded legs this fraction inside the DOF position limits ...
    dof_margin: float = 0.005
    #: ... and this fraction inside the DOF velocity and acceleration limits: the leg servos
    #: follow a path at its limits with a small overshoot (0.15 % of a step at damping 0.9).
    dof_rate_margin: float = 0.01
    force_limit_N: float | None = None
    #: 50 ms (five status periods): a drive at its torque limit that the load still overpowers,
    #: not the peaks of a drive's current loop catching a step.
    over_force_s: float = 0.05
    force_cont_N: float | None = None
    thermal_time_constant_s: float | None = None
    i2t_limit: float = 1.0
    park_force_fraction: float = 0.8
    #: 2 s: the blend of a leg offset A from park then adds at most 0.94·A m/s and 1.44·A m/s² to
    #: the legs (:data:`ENGAGE_BLEND_PEAK_RATE`, :data:`ENGAGE_BLEND_PEAK_ACC`), inside the
    #: default ramp limits (0.1 m/s, 0.5 m/s²) for offsets up to 0.107 m, more than a cueing's
    #: usual excursion of a leg from neutral; at 1 s that is 0.053 m, the rest is ramp-limited.
    engage_ramp_s: float = 2.0

    def __post_init__(self):
        # Every key bounded to what a motion platform's controller can mean (a magnitude of 1e12,
        # a negative rate or a tick of hours is a typo, never a setting).
        check_range("dt_s", self.dt_s, 0.0, 0.01, lo_open=True, unit="s")
        for name in ("setpoint_period_s", "status_period_s"):
            check_range(name, getattr(self, name), 0.0, 1.0, lo_open=True, unit="s")
            ticks = getattr(self, name) / self.dt_s
            if ticks < 1 - 1e-9 or abs(ticks - round(ticks)) > 1e-6:
                raise ValueError(f"{name}: expected a whole number of dt_s = {self.dt_s} s ticks, "
                                 f"found {getattr(self, name)} s")
        check_range("watchdog_s", self.watchdog_s, self.setpoint_period_s, max(WATCHDOG_MAX_S, self.setpoint_period_s),
                    unit="s")
        check_range("park_offset_m", self.park_offset_m, -1.0, 1.0, unit="m")
        check_range("ramp_vel_mps", self.ramp_vel_mps, 0.0, 10.0, lo_open=True, unit="m/s")
        check_range("ramp_acc_mps2", self.ramp_acc_mps2, 0.0, 100.0, lo_open=True, unit="m/s^2")
        check_range("counter_max_delta", self.counter_max_delta, 1, 15)
        check_range("stroke_margin_m", self.stroke_margin_m, 0.0, 1.0, unit="m")
        check_range("e2e_error_limit", self.e2e_error_limit, 0, 100_000)
        check_range("engage_tol_m", self.engage_tol_m, 0.0, 0.1, lo_open=True, unit="m")
        check_range("engage_ramp_s", self.engage_ramp_s, 1.0, 5.0, unit="s")
        check_range("brake_acc_mps2", self.brake_acc_mps2, 0.0, 100.0, lo_open=True, unit="m/s^2")
        check_range("extrapolate_s", self.extrapolate_s, 0.0, self.watchdog_s, unit="s")
        check_range("dof_margin", self.dof_margin, 0.0, 0.5, hi_open=True)
        check_range("dof_rate_margin", self.dof_rate_margin, 0.0, 0.5, hi_open=True)
        for name in ("force_limit_N", "force_cont_N"):
            if getattr(self, name) is not None:
                check_range(name, getattr(self, name), 0.0, 1e7, lo_open=True, unit="N")
        ticks = self.over_force_s / self.dt_s
        check_range("over_force_s", self.over_force_s, 0.0, OVER_FORCE_MAX_S, unit="s")
        if abs(ticks - round(ticks)) > 1e-6:
            raise ValueError(f"over_force_s: expected a whole number of dt_s = {self.dt_s} s ticks, "
                             f"found {self.over_force_s} s")
        if self.thermal_time_constant_s is not None:
            check_range("thermal_time_constant_s", self.thermal_time_constant_s, 0.0, 1e5, lo_open=True, unit="s")
        check_range("i2t_limit", self.i2t_limit, 0.0, 100.0, lo_open=True)
        check_range("park_force_fraction", self.park_force_fraction, 0.0, 1.0, lo_open=True)


class ForceSupervisor:
    """Over-force and I²t supervision of the six leg forces a platform reports, one sample a tick.

    Parameters
    ----------
    dt_s : float
        The node's tick, s.
    force_limit_N : float or None
        Over-force threshold on ``|F|``, N (None: no over-force check).
    over_force_ticks : int
        A leg above the limit on more consecutive samples (ticks) than this is an over-force.
    force_cont_N, thermal_time_constant_s : float or None
        The I²t reference force (N) and time constant (s); either None: no I²t check.
    i2t_limit : float
        The I²t level of an overload.

    The thermal state of each leg is ``θ' = ((F / force_cont_N)² - θ) / τ`` from θ = 0, each
    sample held over the ticks since the previous one and integrated exactly:
    ``θ ← θ e^(-n dt/τ) + (F/F_c)² (1 - e^(-n dt/τ))``. A constant overload ``F`` from the first
    sample on crosses ``i2t_limit`` after ``t = -τ ln(1 - i2t_limit / (F/F_c)²)``, on the sample
    ``ceil(t / dt)`` (counting the first as 1); never when ``(F/F_c)² <= i2t_limit``.
    """

    def __init__(self, dt_s: float, force_limit_N: float | None, over_force_ticks: int,
                 force_cont_N: float | None, thermal_time_constant_s: float | None, i2t_limit: float):
        self.dt_s = float(dt_s)
        self.force_limit_N = None if force_limit_N is None else float(force_limit_N)
        self.over_force_ticks = int(over_force_ticks)
        self.i2t = force_cont_N is not None and thermal_time_constant_s is not None
        self.force_cont_N = float(force_cont_N) if self.i2t else None
        self.thermal_time_constant_s = float(thermal_time_constant_s) if self.i2t else None
        self.i2t_limit = float(i2t_limit)
        self._inv_cont2 = 1.0 / self.force_cont_N ** 2 if self.i2t else 0.0
        self._decay = math.exp(-self.dt_s / self.thermal_time_constant_s) if self.i2t else 1.0
        self.thermal = [0.0] * 6
        self._above_since: list[int | None] = [None] * 6
        self._above = False             # some leg above the limit at the last sample
        self._tick: int | None = None
        #: Samples taken, the largest |F| per leg (N) and the largest thermal state of any leg.
        self.samples = 0
        self.peak_force_N = [0.0] * 6
        self.peak_thermal = 0.0

    def update(self, tick: int, forces_N: Sequence[float]) -> tuple[bool, bool]:
        """Take the sample ``forces_N`` (6 finite forces, N) at ``tick``: (over-force, I²t overload)."""
        n = 1 if self._tick is None else tick - self._tick
        self._tick = tick
        self.samples += 1
        mag = [abs(f) for f in forces_N]
        self.peak_force_N = list(map(max, self.peak_force_N, mag))
        over = heat = False
        limit = self.force_limit_N
        if limit is not None:
            since = self._above_since
            if max(mag) > limit:
                for i in range(6):
                    if mag[i] > limit:
                        if since[i] is None:
                            since[i] = tick
                        if tick - since[i] >= self.over_force_ticks:
                            over = True
                    else:
                        since[i] = None
            elif self._above:
                since[:] = [None] * 6
            self._above = max(mag) > limit
        if self.i2t:
            decay = self._decay if n == 1 else self._decay ** n
            gain = self._inv_cont2 * (1.0 - decay)
            th = self.thermal = [t * decay + f * f * gain for t, f in zip(self.thermal, mag)]
            hot = max(th)
            if hot > self.peak_thermal:
                self.peak_thermal = hot
            heat = hot >= self.i2t_limit
        return over, heat

    def to_dict(self) -> dict:
        """The supervision's limits and what it saw (the ``forces`` entry of ``platform_node``)."""
        return {"force_limit_N": self.force_limit_N, "over_force_s": self.over_force_ticks * self.dt_s,
                "force_cont_N": self.force_cont_N, "thermal_time_constant_s": self.thermal_time_constant_s,
                "i2t_limit": self.i2t_limit, "samples": self.samples,
                "peak_force_N": {f"leg{i + 1}": v for i, v in enumerate(self.peak_force_N)},
                "peak_i2t": self.peak_thermal if self.i2t else None}


@dataclass
class NodeStatus:
    """A snapshot of the node for ``summary.json`` (:meth:`to_dict`)."""

    state: str
    active_faults: tuple[str, ...]
    fault_log: tuple[tuple[str, float], ...]
    frames_accepted: int
    frames_rejected: dict[str, int]
    frames_ignored: int
    setpoints_received: int
    setpoints_clamped: int
    commands_refused: int
    #: The force supervision (:meth:`ForceSupervisor.to_dict` with the fault counts and the park's
    #: acceleration bound), or ``{"absent": reason}`` when the platform reported no forces.
    forces: dict | None = None
    #: The engage ramps run to their end (:meth:`PlatformNode._engage_ramp_target`): start ``t_s``,
    #: ``duration_s`` and whether the ramp limits clipped the blend (``limited``: then it may take longer).
    engage_ramps: tuple[dict, ...] = ()
    #: The DOF guard (a node built on a platform config; None: legs only): ticks on which it
    #: changed the commanded legs, and of those the ticks on which the legs' own limits kept them
    #: off its reference (the legs' stroke and braking win over the DOF envelope).
    dof_guard: dict | None = None

    def to_dict(self) -> dict:
        out = {"final_state": self.state, "active_faults": list(self.active_faults),
               "faults": [{"name": n, "t_s": t} for n, t in self.fault_log],
               "frames_accepted": self.frames_accepted, "frames_rejected": dict(self.frames_rejected),
               "frames_rejected_total": sum(self.frames_rejected.values()),
               "frames_ignored": self.frames_ignored, "setpoints_received": self.setpoints_received,
               "setpoints_clamped": self.setpoints_clamped, "commands_refused": self.commands_refused}
        if self.forces is not None:
            out["forces"] = dict(self.forces)
        out["engage_ramps"] = [dict(r) for r in self.engage_ramps]
        if self.dof_guard is not None:
            out["dof_guard"] = dict(self.dof_guard)
        return out


@dataclass
class _EngageRamp:
    """The state of one engage ramp (:meth:`PlatformNode._engage_ramp_target`): its first tick,
    the legs there (m), the blend σ and its rate (1/s), the last target (m), and whether the ramp
    limits clipped the blend."""

    k0: int | None = None
    from_m: np.ndarray | None = None
    prev_m: np.ndarray | None = None
    sigma: float = 0.0
    rate: float = 0.0
    limited: bool = False
    done: bool = False


# ---------------------------------------------------------------------------------------------
# The node
# ---------------------------------------------------------------------------------------------

class PlatformNode:
    """The guarding receiver; see the module docstring for states, checks and the limiter.

    Parameters
    ----------
    limits : LegLimits or a platform config
        Leg limits (a ``hil.platform.kinematics.PlatformConfig`` is converted with ``LegLimits.from_platform``).
    params : NodeParams
    codec : LinkCodec, optional
        Frame codec (default: the packaged DBC around ``limits.neutral_leg_len_m``).
    """

    def __init__(self, limits, params: NodeParams | None = None, codec: LinkCodec | None = None,
                 *, auto_status: bool = True):
        self.auto_status = auto_status
        self.limits = limits if isinstance(limits, LegLimits) else LegLimits.from_platform(limits)
        self.params = params or NodeParams()
        self.codec = codec or LinkCodec(self.limits.neutral_leg_len_m)
        lim, par = self.limits, self.params
        self.lo = lim.len_min_m + par.stroke_margin_m
        self.hi = lim.len_max_m - par.stroke_margin_m
        if self.lo >= self.hi:
            raise ConfigError(f"expected stroke_margin_m < half the stroke, found {par.stroke_margin_m} m",
                              key="node.stroke_margin_m")
        self.park_m = [n + par.park_offset_m for n in lim.neutral_leg_len_m]
        if not all(self.lo <= x <= self.hi for x in self.park_m):
            raise ConfigError(f"park pose {self.park_m} m is outside the clamped stroke [{self.lo}, {self.hi}] m",
                              key="node.park_offset_m")
        self.dt = par.dt_s
        self.wd_ticks = int(round(par.watchdog_s / par.dt_s))
        self.sp_ticks = int(round(par.setpoint_period_s / par.dt_s))
        self.extrap_ticks = int(round(par.extrapolate_s / par.dt_s))
        self.status_ticks = int(round(par.status_period_s / par.dt_s))
        c = self.codec
        self._setpoint_half = {fid: h for h, fid in enumerate(c.setpoint_ids)}
        self._own_ids = frozenset((c.status_id,) + c.feedback_ids + c.force_ids)
        self.state = "off"
        #: Commanded leg lengths of the last tick (a list of 6 floats, m, replaced every tick).
        self.p = list(self.park_m)
        #: The legs' motion state (commanded legs, target, setpoint segment, ...): the rows
        #: ``ROW_*`` of :func:`hil.platform.limits.tracker_state`, changed in place each tick.
        self._legs = limiter.tracker_state(self.park_m)
        self._p_row = self._legs[limiter.ROW_P]            # commanded legs, m (a view)
        self._seg_from = self._legs[limiter.ROW_SEG_FROM]  # the setpoint segment, m (views)
        self._seg_to = self._legs[limiter.ROW_SEG_TO]
        self._source = "park"
        self._tick: int | None = None
        self._last_counter: dict[int, int] = {}
        self._bad_run: dict[int, tuple[str, int]] = {}
        self._pending: list[tuple[int, tuple] | None] = [None, None]
        self._seg_k0 = 0
        self._last_valid_tick: int | None = None
        self._engage_tick = 0
        self.active_faults: set[str] = set()
        self.fault_log: list[tuple[str, float]] = []
        self.rejected = {r: 0 for r in REJECT_REASONS}
        self.accepted = self.ignored = self.setpoints = self.clamped = self.refused = 0
        self._clamped_since_status = False
        self._tx_counter = {c.status_id: 0, c.feedback_ids[0]: 0}   # the feedback pair shares a counter
        if c.force_ids:
            self._tx_counter[c.force_ids[0]] = 0                     # so does the force pair
        self._outbox: list[can.Message] = []
        # per-tick constants (limits and params are frozen)
        self._counter_max_delta = par.counter_max_delta
        # (floats: each numba call of a tick then has the argument types of the warm-up)
        self._vmax, self._amax = float(lim.vel_max_mps), float(lim.acc_max_mps2)
        self._ramp = (float(min(par.ramp_vel_mps, lim.vel_max_mps)), float(min(par.ramp_acc_mps2, lim.acc_max_mps2)))
        self._brake = float(min(par.brake_acc_mps2, lim.acc_max_mps2))
        self._engage_tol = float(par.engage_tol_m)
        self._setup_forces(None if isinstance(limits, LegLimits) else limits)
        self._setup_dof_guard(None if isinstance(limits, LegLimits) else limits)
        self._setup_engage_ramp()
        self._status_key: tuple | None = None       # PlatformStatus values of _status_data
        self._status_data = b""
        self._check_status_layout()
        self._warm_up()

    # -- public ---------------------------------------------------------------------------------

    def step(self, tick: int, frames: Iterable[can.Message] = (), legs_actual_m: Sequence[float] | None = None,
             legs_force_N: Sequence[float] | None = None) -> np.ndarray:
        """Advance the node to ``tick`` after handling ``frames`` received since the last call.

        Parameters
        ----------
        tick : int
            Sim time in ticks of ``params.dt_s``; strictly increasing (a gap is integrated tick by tick).
        frames : iterable of can.Message
        legs_actual_m : array_like (6,), optional
            Measured leg lengths for the feedback frames (default: the commanded ones), m.
        legs_force_N : array_like (6,), optional
            The leg forces the platform reports (compression positive), N: supervised
            (:class:`ForceSupervisor`) and sent in the LegForce frames; None: the platform
            reports none.

        Returns
        -------
        legs_cmd_m : ndarray (6,)
            Commanded leg lengths, m, always inside the clamped stroke and rate limits (and,
            built on a platform config, with their pose inside the DOF envelope).
        """
        self.advance(tick, frames, legs_actual_m, legs_force_N)
        return np.array(self.p)

    def advance(self, tick: int, frames: Iterable[can.Message] = (),
                legs_actual_m: Sequence[float] | None = None, legs_force_N: Sequence[float] | None = None) -> None:
        """:meth:`step` without building its return array: the commanded legs are then
        :attr:`p` (a list of 6 floats, m, replaced, never modified in place, by each tick)."""
        tick = int(tick)
        if legs_actual_m is not None:
            legs_actual_m = [float(x) for x in legs_actual_m]
            total = sum(legs_actual_m)      # finite sum <=> all finite (an overflow is re-checked)
            if len(legs_actual_m) != 6 or (not -math.inf < total < math.inf
                                           and not all(map(math.isfinite, legs_actual_m))):
                raise ValueError(f"PlatformNode.step: legs_actual_m: expected 6 finite lengths in m, "
                                 f"found {legs_actual_m}")
        if legs_force_N is not None:
            legs_force_N = [float(x) for x in legs_force_N]
            if len(legs_force_N) != 6 or not all(map(math.isfinite, legs_force_N)):
                raise ValueError(f"PlatformNode.step: legs_force_N: expected 6 finite forces in N, "
                                 f"found {legs_force_N}")
        self._check_tick(tick, "step")
        first = tick if self._tick is None else self._tick + 1
        for msg in frames:
            self._receive(msg, tick)
        if legs_force_N is not None:
            self._force = legs_force_N
            over, heat = self.forces.update(tick, legs_force_N)
            if over:
                self._latch("overforce", tick)
            if heat:
                self._latch("i2t", tick)
        self._supervise(tick)
        for k in range(first, tick + 1):
            self._move(k)
        self._tick = tick
        if self.auto_status and tick % self.status_ticks == 0:
            self.emit_status(legs_actual_m)

    def receive(self, tick: int, frames: Iterable[can.Message]) -> int:
        """Handle ``frames`` as received at ``tick`` without moving: the number of valid setpoint
        pairs they completed.

        ``receive(k, frames)`` then ``advance(k)`` is ``advance(k, frames)``. A lock-stepped node
        process uses it to advance only on the bench's valid setpoint pairs: a rejected frame
        (garbage, a forged frame with a wrong CRC or counter) never moves the node's clock.
        ``tick`` is the tick the next :meth:`advance` moves to (after the last one advanced).
        """
        tick = int(tick)
        self._check_tick(tick, "receive")
        n = self.setpoints
        for msg in frames:
            self._receive(msg, tick)
        return self.setpoints - n

    def _check_tick(self, tick: int, name: str) -> None:
        if self._tick is None:
            if self.state == "off":
                self.state = "parked"        # power-up
        elif tick <= self._tick:
            raise ValueError(f"PlatformNode.{name}: tick must increase, got {tick} after {self._tick}")

    def outbox(self) -> list[can.Message]:
        """The status and feedback frames produced since the last call (then emptied)."""
        out, self._outbox = self._outbox, []
        return out

    def status(self) -> NodeStatus:
        """A snapshot of state, faults and counters."""
        if self._force is None:
            forces = {"absent": "the platform reported no leg forces"}
        else:
            forces = {**self.forces.to_dict(), "park_acc_bound_mps2": self.park_acc_bound_mps2,
                      "overforce_faults": sum(n == "overforce" for n, _ in self.fault_log),
                      "i2t_faults": sum(n == "i2t" for n, _ in self.fault_log)}
        guard = (None if self._dof is None else
                 {"guarded_ticks": self.dof_guarded, "leg_limited_ticks": self.dof_leg_clipped})
        return NodeStatus(self.state, tuple(sorted(self.active_faults)), tuple(self.fault_log), self.accepted,
                          dict(self.rejected), self.ignored, self.setpoints, self.clamped, self.refused, forces,
                          tuple(dict(r) for r in self.engage_ramps), guard)

    @property
    def ramp_acc_mps2(self) -> float:
        """The engage, park and fault ramps' leg acceleration, m/s² (``ramp_acc_mps2``, the legs'
        limit and the park's force bound, whichever is least)."""
        return self._ramp[1]

    @property
    def brake_acc_mps2(self) -> float:
        """The braking of stale setpoints and of a leg faster than the ramp when parking, m/s²
        (``brake_acc_mps2``, the legs' limit and the park's force bound, whichever is least)."""
        return self._brake

    @property
    def legs_cmd_m(self) -> np.ndarray:
        """Commanded leg lengths of the last tick, m (6,)."""
        return np.array(self.p)

    # -- receiving --------------------------------------------------------------------------------

    def _reject(self, reason: str, fid: int | None = None) -> None:
        self.rejected[reason] += 1
        if fid in self._setpoint_half and reason in ("crc", "repeated", "sequence"):
            kind = "crc" if reason == "crc" else "counter"
            prev, n = self._bad_run.get(fid, (kind, 0))
            n = n + 1 if prev == kind else 1
            self._bad_run[fid] = (kind, n)
            limit = self.params.e2e_error_limit
            if limit and n >= limit and self.state in ("engaging", "engaged"):
                self._latch(kind, self._now)

    def _receive(self, msg: can.Message, tick: int) -> None:
        self._now = tick
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id or msg.is_fd:
            return self._reject("format")
        fid = msg.arbitration_id
        if fid in self._own_ids:
            self.ignored += 1
            return None
        half = self._setpoint_half.get(fid)
        codec = self.codec
        if half is None and fid != codec.command_id:
            return self._reject("unknown_id")
        data = msg.data
        if len(data) != 8:
            return self._reject("length", fid)
        if half is None:
            crc_ok, counter = data[0] == codec.crc(fid, data), data[1] & 0x0F
        else:                                         # one call: CRC check, counter and legs
            _, legs, counter, crc_ok = codec.unpack_legs(msg)
        if not crc_ok:
            return self._reject("crc", fid)
        last = self._last_counter.get(fid)
        if last is not None:
            d = (counter - last) & 0x0F
            if d == 0:
                return self._reject("repeated", fid)
            if d > self._counter_max_delta:
                self._last_counter[fid] = counter      # resynchronise, drop this frame
                return self._reject("sequence", fid)
        if half is None:
            request = data[2]
            if request >= len(REQUESTS):
                self._last_counter[fid] = counter
                return self._reject("value", fid)
        self._last_counter[fid] = counter
        self._bad_run.pop(fid, None)
        self.accepted += 1
        if half is None:
            self._command(REQUESTS[data[2]], tick)
        else:
            self._pending[half] = (counter, legs)
            a, b = self._pending
            if a is not None and b is not None and a[0] == b[0]:
                self._pending = [None, None]
                self._new_setpoint(a[1] + b[1], tick)

    def _new_setpoint(self, legs: tuple, tick: int) -> None:
        """A valid setpoint pair ``legs`` (6 floats decoded from the frames, m) at ``tick``: the
        next segment, from the trajectory's position now to ``legs`` clamped into the stroke."""
        self.setpoints += 1
        if start_segment(self._legs, tick, self._seg_k0, self.sp_ticks, self.extrap_ticks, self.dt, legs,
                         self.lo, self.hi):
            self.clamped += 1
            self._clamped_since_status = True
            if self.params.latch_limit_fault:
                self._latch("limit", tick)
        self._seg_k0 = tick
        self._last_valid_tick = tick

    def _command(self, request: str, tick: int) -> None:
        st = self.state
        if request == "estop":
            self._latch("estop", tick)
        elif request == "engage":
            if st in ("parked", "parking"):
                self.state = "engaging"
                self._engage_tick = tick
                self._begin_engage_ramp()
            elif st == "fault":
                self.refused += 1
        elif request == "park":
            if st in ("engaging", "engaged"):
                self.state = "parking"
        elif request == "reset":
            if st == "fault":
                self.active_faults.clear()
                self._bad_run.clear()
                self.state = "parking"

    def _latch(self, fault: str, tick: int) -> None:
        if fault not in self.active_faults:
            self.active_faults.add(fault)
            self.fault_log.append((fault, tick * self.dt))
        self.state = "fault"

    # -- supervising and moving -------------------------------------------------------------------

    def _fresh(self, tick: int) -> bool:
        return self._last_valid_tick is not None and tick - self._last_valid_tick <= self.wd_ticks

    def _supervise(self, tick: int) -> None:
        if self.state in ("engaging", "engaged"):
            ref = max(self._engage_tick, self._last_valid_tick or self._engage_tick)
            if tick - ref > self.wd_ticks:
                self._latch("watchdog", tick)

    def _target_pos(self, k: int) -> list[float]:
        """The setpoint trajectory's position at tick ``k``, m (see :func:`segment_target`)."""
        return self._target(k)[0]

    def _target(self, k: int) -> tuple[list[float], list[float]]:
        """Setpoint trajectory at tick ``k``: positions (m) and velocities (m/s), see
        :func:`segment_target`."""
        pos, vel = np.empty(6), np.empty(6)
        segment_target(k, self._seg_k0, self.sp_ticks, self.extrap_ticks, self.dt, self._seg_from, self._seg_to,
                       pos, vel)
        return pos.tolist(), vel.tolist()

    def _move(self, k: int) -> None:
        """One tick of the legs: pick the target (setpoint trajectory, hold or park pose) and its
        ramp limits by state, then one :func:`track_segment` call (target + limiter)."""
        st = self.state
        vmax, amax = self._vmax, self._amax
        rv, ra = self._ramp
        shrink = 0.0
        if st == "engaged" or (st == "engaging" and self._fresh(k)):
            source, kind = "setpoint", limiter.TARGET_SEGMENT
            # engaging onto a moving trajectory: the legs approach it at the ramp limits, but what
            # the hard limits made them lag of its own motion is shed at the hard acceleration
            # (at the ramp's it would be carried on: a leg 0.3 m/s behind a stopping target ran
            # 8 cm past it, see hil.platform.limits.limit_step)
            shrink = amax
            if st == "engaged":
                rv, ra = vmax, amax
                if k - self._seg_k0 + 1 > self.sp_ticks + self.extrap_ticks:
                    # stale: come to rest gently, from the legs' own velocity (a new source, so
                    # the target's velocity drop is not applied at once)
                    source, ra, shrink = "stale", self._brake, 0.0
            elif self._ramp_run is not None and not self._ramp_run.done:
                # the engage ramp: the blend into the trajectory (it ends on the trajectory itself,
                # at its velocity: the same source from there on). It starts where the legs are, at
                # rest, and moves at the ramp's rates plus σ times the trajectory's own motion: a
                # leg still moving (an engage during a park) joins it at the ramp's acceleration,
                # not the hard one
                kind, shrink = limiter.TARGET_GIVEN, 0.0
                self._engage_ramp_target(k)
        elif st == "engaging":                 # waiting for a first setpoint: hold
            source, kind = "hold", limiter.TARGET_HOLD
        else:                                  # parked, parking, fault: to the park pose
            # (a leg still faster than the park ramp, a fault while moving, first slows down at
            # brake_acc: firm, but inside the DOF acceleration envelope; then the gentle ramp)
            source, kind = "park", limiter.TARGET_PARK
        # caught up: engaging is engaged within engage_tol_m of the trajectory, parking parked at rest
        if st == "parking":
            tol_p, tol_v = 1e-7, 1e-6
        else:
            tol_p, tol_v = self._engage_tol, ra * self.dt + 1e-9
        # the target's velocity history counts only while its source is unchanged
        if self._dof is not None:
            self._prev[:] = self._legs[limiter.ROW_P:limiter.ROW_V + 1]     # the legs before this tick
            p_prev, v_prev = self._prev
        # (stale: never, so the de-quantised target's own slowing down is taken at brake_acc too)
        same = source == self._source != "stale"
        caught_up = track_segment(self._legs, kind, same, k, self._seg_k0, self.sp_ticks, self.extrap_ticks, self.dt,
                                  self.lo, self.hi, vmax, amax, rv, ra, self._brake, tol_p, tol_v, shrink)
        self._source = source
        if self._dof is not None and not self._guard_dofs(p_prev, v_prev, source == "setpoint"
                                                          and kind == limiter.TARGET_SEGMENT):
            caught_up = False           # the guard moved the legs off the tracker's target
        self.p = self._p_row.tolist()
        if caught_up:
            if st == "engaging" and kind == limiter.TARGET_SEGMENT:
                self.state = "engaged"
            elif st == "parking":
                self.state = "parked"

    # -- the engage ramp ----------------------------------------------------------------------------

    def _setup_engage_ramp(self) -> None:
        """The engage ramp's constants and state (module docstring, :meth:`_engage_ramp_target`)."""
        self._ramp_ticks = max(1, int(round(self.params.engage_ramp_s / self.dt)))
        self._engages = 0                       # engage commands obeyed since power-up
        self._ramp_run: _EngageRamp | None = None
        #: The engage ramps run to their end (``NodeStatus.engage_ramps``).
        self.engage_ramps: list[dict] = []

    def _begin_engage_ramp(self) -> None:
        """An engage obeyed: every one after the first since power-up ramps (the ramp's clock
        starts at the first tick with fresh setpoints, where it takes the legs' position)."""
        self._ramp_run = _EngageRamp() if self._engages else None
        self._engages += 1

    def _engage_ramp_target(self, k: int) -> None:
        """Write tick ``k``'s engage-ramp target into the tracker's ``ROW_TGT`` / ``ROW_TVEL``.

        The target is ``from + σ·(trajectory(k) − from)``, ``from`` the legs at the ramp's first
        tick ``k0``, and σ the blend :func:`engage_blend` of ``u = (k − k0 + 1) / N`` (N ticks of
        ``engage_ramp_s``) taken through :func:`limit_step` on the interval [0, 1] with the
        speed and acceleration limits ``ramp_vel / A`` and ``ramp_acc / A``, ``A`` the largest
        leg offset ``|trajectory(k) − from|``: while the blend's own leg motion
        (``σ'·A``, ``σ''·A``; peaks :data:`ENGAGE_BLEND_PEAK_RATE`·A/T and
        :data:`ENGAGE_BLEND_PEAK_ACC`·A/T²) is inside the node's ramp limits
        (:attr:`ramp_acc_mps2` includes the park's force bound) σ is the blend exactly, otherwise
        the limiter clips it and the ramp takes longer, ending at σ = 1 at rest. The target's
        velocity is its difference over the tick; the leg limiter and the DOF guard then act as
        on any target. The ramp ends on the tick σ reaches 1: from then on the target is the
        trajectory itself and the node is engaged once the legs are within ``engage_tol_m``."""
        r, legs, dt = self._ramp_run, self._legs, self.dt
        tgt, tvel = legs[limiter.ROW_TGT], legs[limiter.ROW_TVEL]
        smooth_target(legs, k, self._seg_k0, self.sp_ticks, self.extrap_ticks, dt)
        if r.k0 is None:
            r.k0 = k
            r.from_m = self._p_row.copy()
            r.prev_m = r.from_m.copy()
        n, j = self._ramp_ticks, k - r.k0 + 1
        s, s1, s2 = engage_blend(j / n), engage_blend((j - 1) / n), engage_blend((j - 2) / n)
        span = tgt - r.from_m
        amp = max(float(np.max(np.abs(span))), 1e-9)
        vb, ab = self._ramp[0] / amp, self._ramp[1] / amp
        sigma = limit_step(r.sigma, r.rate, s, (s - s1) / dt, (s1 - s2) / dt, 0.0, 1.0, vb, ab, vb, ab, dt, ab)
        if abs(sigma - s) > 1e-9:
            r.limited = True
        done = j >= n and sigma >= 1.0 - 1e-12
        if done:
            sigma = 1.0
        r.rate, r.sigma = (sigma - r.sigma) / dt, sigma
        pos = r.from_m + sigma * span
        tvel[:] = (pos - r.prev_m) / dt
        tgt[:] = pos
        r.prev_m = pos
        if done:
            r.done = True
            self.engage_ramps.append({"t_s": r.k0 * dt, "duration_s": j * dt, "limited": r.limited})

    def _setup_forces(self, platform) -> None:
        """The force supervision's limits (``[node]`` keys, else the platform's ``[actuator]``)
        and, for a platform config with ``[payload]`` and ``[actuator]``, the park's
        acceleration bound (:func:`~hil.platform.dynamics.park_acc_bound`): the park and fault
        ramps and the braking of stale setpoints never ask for more."""
        par = self.params
        act = getattr(platform, "actuator", None)
        payload = getattr(platform, "payload", None)
        limit = par.force_limit_N if par.force_limit_N is not None else getattr(act, "force_peak_N", None)
        cont = par.force_cont_N if par.force_cont_N is not None else getattr(act, "force_cont_N", None)
        tau = (par.thermal_time_constant_s if par.thermal_time_constant_s is not None
               else getattr(act, "thermal_time_constant_s", None))
        self.forces = ForceSupervisor(self.dt, limit, int(round(par.over_force_s / self.dt)), cont, tau,
                                      par.i2t_limit)
        self._force: list[float] | None = None      # the last leg forces the platform reported, N
        #: The park's acceleration bound, m/s² (None: no payload and actuator data).
        self.park_acc_bound_mps2: float | None = None
        if payload is None or act is None or limit is None or not hasattr(platform, "pos_min"):
            return
        from hil.platform.dynamics import envelope_poses, park_acc_bound

        poses = np.vstack([envelope_poses(platform, 1.0 - par.dof_margin), forward_kinematics(platform, self.park_m)])
        bound = park_acc_bound(platform, payload, act, par.park_force_fraction * limit, poses)
        if not bound > 0.0:
            raise ConfigError(f"the payload's weight alone needs more than park_force_fraction x force limit = "
                              f"{par.park_force_fraction * limit:.0f} N on a leg inside the DOF envelope: "
                              f"expected a larger fraction or force limit, found {par.park_force_fraction}",
                              key="node.park_force_fraction")
        self.park_acc_bound_mps2 = bound
        self._ramp = (self._ramp[0], float(min(self._ramp[1], bound)))
        self._brake = float(min(self._brake, bound))

    def _setup_dof_guard(self, platform) -> None:
        """The DOF guard's limits and state for a node built on a platform config (``platform``:
        geometry and DOF envelope); None (legs only) for bare :class:`LegLimits`."""
        self._dof = None
        if platform is None or not hasattr(platform, "pos_min"):
            return
        par = self.params
        keep, rate_keep = 1.0 - par.dof_margin, 1.0 - par.dof_rate_margin
        lo, hi = np.asarray(platform.pos_min, float) * keep, np.asarray(platform.pos_max, float) * keep
        pose = forward_kinematics(platform, self.park_m)
        if np.any(pose < lo) or np.any(pose > hi):
            raise ConfigError(f"park pose {np.round(pose, 4).tolist()} (m, rad) is outside the DOF envelope "
                              f"less dof_margin {par.dof_margin}", key="node.park_offset_m")
        # the guard's limits and state (rows BOX_* and G_* of hil.platform.limits), the state
        # changed in place each tick (guard_tick, compiled)
        self._guard_box = np.stack([lo, hi, np.asarray(platform.vel_max, float) * rate_keep,
                                    np.asarray(platform.acc_min, float) * rate_keep,
                                    np.asarray(platform.acc_max, float) * rate_keep, DOF_TUBE])
        box = self._guard_box
        self._dof = (platform, box[limiter.BOX_LO], box[limiter.BOX_HI], box[limiter.BOX_VEL_MAX],
                     box[limiter.BOX_ACC_MIN], box[limiter.BOX_ACC_MAX])
        self._guard = np.zeros((6, 6))
        g = self._guard
        self._pose = g[limiter.G_POSE]              # pose of the commanded legs, m and rad
        self._pose_v = g[limiter.G_POSE_VEL]        # its rate over the last tick
        self._ref, self._ref_v = g[limiter.G_REF], g[limiter.G_REF_VEL]     # the guard's reference and its rate
        self._pose_new = g[limiter.G_POSE_NEW]      # the pose of this tick's legs
        self._ref_out = g[limiter.G_REF_OUT]        # the reference's next step
        self._pose[:] = pose
        self._ref[:] = pose
        self._guarding = False
        self._guard_on_stream = False        # the guard's target was the setpoint trajectory's pose
        self._tgt_pose = np.zeros(6)         # the guard's target pose and its rate (_guard_dofs)
        self._tgt_v = np.zeros(6)
        self._rate_des = np.empty(6)
        self._jac3 = np.empty((1, 6, 6))     # the kept leg Jacobian (one pose of leg_jacobian's)
        self._jac = self._jac3[0]
        self._jac_inv = np.empty((6, 6))
        self._jac_pose = np.empty(6)         # where it was taken
        self._jacobian_at(pose)
        self._scratch = np.empty((3, 6))
        self._prev = np.empty((2, 6))        # the legs' position and velocity before a tick (_move)
        self._legs_out = np.empty(6)
        self._rate_out = np.empty(6)
        # the least braking the guard plans any leg with: every leg's unit vector has components
        # adding up to at least 1, so the DOFs give it at least the weakest translation's
        self._leg_brake = min(limiter.GUARD_BRAKE_SHARE * float(np.min(np.minimum(-self._dof[4][:3], self._dof[5][:3]))),
                              self._amax)
        self.dof_guarded = 0                 # ticks on which the guard changed the legs
        self.dof_leg_clipped = 0             # ... and the legs could not follow its reference

    def _jacobian_at(self, pose: np.ndarray) -> None:
        """The leg Jacobian at ``pose`` and its inverse, kept for :meth:`_pose_of` and :func:`guard_tick`."""
        cfg = self._dof[0]
        leg_jacobian_inverse_into(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, pose, self._jac3,
                                  self._jac_inv, self._jac_pose)

    def _pose_of(self, legs: np.ndarray, start: np.ndarray) -> np.ndarray:
        """The pose of ``legs`` by Newton steps of the forward kinematics from ``start`` (a pose
        within a tick's motion of it; :func:`~hil.platform.kinematics.newton_pose_into`, to a
        residual of :data:`~hil.platform.limits.POSE_TOL_M` in at most
        :data:`~hil.platform.limits.POSE_MAX_STEPS` steps), with the Jacobian kept from within
        :data:`~hil.platform.limits.JACOBIAN_REUSE` of ``start`` (as :func:`guard_tick`)."""
        if np.max(np.abs(start - self._jac_pose)) > limiter.JACOBIAN_REUSE:
            self._jacobian_at(start)
        cfg, pose = self._dof[0], np.empty(6)
        newton_pose_into(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, legs, start, self._jac_inv,
                         limiter.POSE_TOL_M, limiter.POSE_MAX_STEPS, self._scratch[1:3], pose)
        return pose

    def _guard_dofs(self, p_prev: np.ndarray, v_prev: np.ndarray, on_stream: bool) -> bool:
        """The DOF guard after the leg limiter; True if it left this tick's legs as they are.

        The guard keeps a *reference*: a pose trajectory inside the DOF hard box
        (:func:`hil.platform.limits.dof_box_into`: position, velocity and acceleration limits
        less the margins, braking distance to the position limits), which follows the pose of
        the commanded legs wherever that box allows. The legs pass unchanged while their pose
        stays within :data:`DOF_TUBE` of the reference and no leg heads for a stroke end faster
        than the guard's leg braking stops it (:func:`hil.platform.limits.legs_brake_ok`).

        Otherwise the guard takes over, and keeps the legs until its reference is back on its
        target: at the takeover the reference continues from the commanded pose at its rate (no
        step of the legs); each tick it moves towards its target by the leg limiter's tracking
        law in the DOF box (:func:`hil.platform.limits.dof_track_into`: the target's own motion
        followed wherever the box allows, the rest returned at a gentle, braking-aware
        correction); the target is the pose of the setpoint trajectory's legs when the legs
        track it (``on_stream``; then the DOFs the stream does not move stay still, whatever
        the leg limiter's per-leg corrections would do), else the pose of this tick's legs. The
        rate is then moved to the nearest one inside the legs' own box too
        (:func:`hil.platform.limits.guard_rates_into`), and the reference's legs, clipped into
        the legs' hard box from ``p_prev`` moving at ``v_prev`` (the legs' limits are never
        given up for the DOFs'), become the commanded legs. The guard hands back on the tick its
        reference has caught up with the target; the legs then continue on the trajectory from
        where they are, with nothing left to correct."""
        cfg, lo, hi, vmax, amin, amax = self._dof
        dt = self.dt
        legs = self._p_row
        ref, ref_v, nxt = self._ref, self._ref_v, self._ref_out
        verdict = guard_tick(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, legs, p_prev, self._guard,
                             self._guard_box, self._jac3, self._jac_inv, self._jac_pose, self.lo, self.hi,
                             self._leg_brake, dt, self._guarding, self._scratch)
        if not verdict & 1:
            return True                 # (guard_tick moved the reference and the pose on)
        tvel = self._legs[limiter.ROW_TVEL]
        if on_stream and not np.all(np.abs(tvel) <= self._vmax):
            on_stream = False           # the setpoints jump: no motion to follow (limit_step)
        history = self._guarding and self._guard_on_stream == on_stream
        if not self._guarding:
            # a takeover: the reference continues from the commanded pose, at its rate
            ref[:] = self._pose
            ref_v[:] = self._pose_v
            self._guarding = True
        self.dof_guarded += 1
        tgt, tgt_v = self._tgt_pose, self._tgt_v
        if on_stream:
            # the pose of the trajectory's legs, by Newton steps from where it was a tick ago
            # (at the takeover: from this tick's legs, which were on it)
            legs_tgt = self._legs[limiter.ROW_TGT]
            tgt[:] = self._pose_of(legs_tgt, tgt + tgt_v * dt if history else self._pose_new)
            if np.max(np.abs(inverse_kinematics(cfg, tgt) - legs_tgt)) > 1e-9:
                on_stream = history = False     # not reached from there: follow the legs instead
        self._guard_on_stream = on_stream
        self._jacobian_at(ref)
        jac = self._jac
        if on_stream:
            tv = self._jac_inv @ tvel           # the trajectory's pose rate (linearised at the reference)
        else:
            tgt[:] = self._pose_new
            tv = (self._pose_new - self._pose) / dt
        rate = self._rate_des
        caught = dof_track_into(ref, ref_v, tgt, tv, tgt_v if history else tv, lo, hi, vmax, amin, amax, dt,
                                limiter.GUARD_CAUGHT_UP, rate)
        tgt_v[:] = tv
        # the legs' second-order part over this tick, at the reference's step
        offset = (inverse_kinematics(cfg, ref + rate * dt) - p_prev) / dt - jac @ rate
        guard_rates_into(ref, ref_v, rate, jac, self._jac_inv, offset, lo, hi, vmax, amin, amax, p_prev, v_prev,
                         self.lo, self.hi, self._vmax, self._amax, dt, 50, self._rate_out)
        if np.max(np.abs(self._rate_out - rate)) > 1e-12:
            caught = False
        nxt[:] = ref + self._rate_out * dt
        if leg_box_into(p_prev, v_prev, inverse_kinematics(cfg, nxt), self.lo, self.hi, self._vmax, self._amax,
                        dt, self._legs_out):
            legs[:] = self._legs_out
            pose = self._pose_of(legs, nxt)
        else:
            # the legs could not follow the reference: it restarts from where they are
            legs[:] = self._legs_out
            pose = self._pose_of(legs, nxt)
            nxt[:] = pose
            ref = self._pose.copy()              # (the rate below is then the legs' own)
            self.dof_leg_clipped += 1
            caught = False
        if caught:
            self._guarding = False      # back on the target: the legs continue from here
        self._legs[limiter.ROW_V] = (self._legs_out - p_prev) / dt
        self._ref_v[:] = (nxt - ref) / dt
        self._ref[:] = nxt
        self._pose_v[:] = (pose - self._pose) / dt
        self._pose[:] = pose
        return False

    def _warm_up(self) -> None:
        """Compile (or load from numba's cache) this node's numba calls now, with the argument types
        of the ticks, on a scratch state: otherwise the first tick of a run pays for it (~0.1-0.3 s)."""
        scratch = self._legs.copy()
        legs = tuple(float(x) for x in self.park_m)
        start_segment(scratch, 1, 0, self.sp_ticks, self.extrap_ticks, self.dt, legs, self.lo, self.hi)
        smooth_target(scratch, 1, 0, self.sp_ticks, self.extrap_ticks, self.dt)
        for kind in (limiter.TARGET_SEGMENT, limiter.TARGET_HOLD, limiter.TARGET_PARK):
            track_segment(scratch, kind, True, 1, 0, self.sp_ticks, self.extrap_ticks, self.dt, self.lo, self.hi,
                          self._vmax, self._amax, *self._ramp, self._brake, 1e-7, 1e-6, self._amax)
        if self._dof is not None:
            _, lo, hi, vmax, amin, amax = self._dof
            out = np.empty(6)
            dof_box_into(self._pose, self._pose_v, self._pose, lo, hi, vmax, amin, amax, self.dt, out)
            legs_brake_ok(scratch[limiter.ROW_P], scratch[limiter.ROW_P], self.lo, self.hi, self._leg_brake, self.dt)
            legs = scratch[limiter.ROW_P]
            guard_pass(self._pose, legs, self._ref, self._ref_v, lo, hi, vmax, amin, amax, DOF_TUBE, legs, self.lo,
                       self.hi, self._leg_brake, self.dt, False, out)
            leg_box_into(scratch[limiter.ROW_P], scratch[limiter.ROW_V], scratch[limiter.ROW_P], self.lo, self.hi,
                         self._vmax, self._amax, self.dt, out)
            guard_rates_into(self._pose, self._pose_v, self._pose_v, self._jac, self._jac_inv, np.zeros(6), lo, hi,
                             vmax, amin, amax, scratch[limiter.ROW_P], scratch[limiter.ROW_V], self.lo, self.hi, self._vmax,
                             self._amax, self.dt, 50, out)
            cfg = self._dof[0]
            jac3, jac_inv, jac_pose = self._jac3.copy(), self._jac_inv.copy(), self._jac_pose.copy()
            guard_tick(cfg.platform_joints_m, cfg.base_joints_m, cfg.neutral_height_m, legs, legs, self._guard.copy(),
                       self._guard_box, jac3, jac_inv, jac_pose, self.lo, self.hi, self._leg_brake, self.dt, False,
                       np.empty((3, 6)))
            self._pose_of(legs, self._pose)
            dof_track_into(self._pose, self._pose_v, self._pose, self._pose_v, self._pose_v, lo, hi, vmax, amin, amax,
                           self.dt, limiter.GUARD_CAUGHT_UP, out)
        limit_step(0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 1.0, 1.0, self.dt, 1.0)

    # -- sending ----------------------------------------------------------------------------------

    def _next(self, fid: int) -> int:
        c = self._tx_counter[fid]
        self._tx_counter[fid] = (c + 1) & 0x0F
        return c

    def emit_status(self, legs_actual_m: Sequence[float] | None = None) -> None:
        """Queue a PlatformStatus and the LegFeedback pair now (``legs_actual_m``: measured legs, m),
        and, when the platform has reported leg forces, the LegForce pair with the last of them.

        ``step`` does this by itself every ``status_period_s`` unless the node was built with
        ``auto_status=False`` (a lock-stepped node process reports after stepping its platform)."""
        c = self.codec
        r = self.rejected
        other = r["length"] + r["unknown_id"] + r["format"] + r["value"]
        values = (self.state, frozenset(self.active_faults), r["crc"], r["repeated"] + r["sequence"], other,
                  self.clamped, self._clamped_since_status)
        self._outbox.append(self._status_frame(values, self._next(c.status_id)))
        self._clamped_since_status = False
        if legs_actual_m is None:
            legs = self.p
        else:
            legs = legs_actual_m
        n = c.neutral_leg_len_m
        legs = [n[i] + min(max(legs[i] - n[i], -0.32768), 0.32767) for i in range(6)]   # DBC range
        self._outbox.extend(c.encode_feedback(legs, self._next(c.feedback_ids[0])))
        if self._force is not None and c.force_ids:
            self._outbox.extend(c.encode_forces(self._force, self._next(c.force_ids[0])))

    def _status_frame(self, values: tuple, counter: int) -> can.Message:
        """The PlatformStatus frame of ``values`` (the arguments of :meth:`LinkCodec.encode_status`
        before the counter) with the alive ``counter`` (0..15).

        Encoded by the codec (cantools, strict range check) whenever ``values`` differ from those
        of the last frame; otherwise (a status that did not change, most of the time) that frame's
        bytes with ``counter`` in byte 1 bits 0-3 and the E2E CRC of byte 0 recomputed, the layout
        of every frame of the DBC (:mod:`hil.can.e2e`; :meth:`_check_status_layout` checks it
        against the codec). Every value is range-checked by the encoder before it is first sent.
        """
        c = self.codec
        if values != self._status_key:
            frame = c.encode_status(*values, counter)
            self._status_key, self._status_data = values, bytes(frame.data)
            return frame
        data = bytearray(self._status_data)
        data[1] = (data[1] & 0xF0) | counter
        data[0] = c.crc(c.status_id, data)
        return data_frame(c.status_id, data)

    def _check_status_layout(self) -> None:
        """Refuse a DBC whose PlatformStatus does not carry the alive counter in byte 1 bits 0-3
        (then :meth:`_status_frame` could not re-stamp a frame with a new counter)."""
        values = ("off", frozenset(), 0, 0, 0, 0, False)
        self._status_frame(values, 0)
        restamped = bytes(self._status_frame(values, 15).data)
        self._status_key = None
        if restamped != bytes(self.codec.encode_status(*values, 15).data):
            raise ConfigError("PlatformStatus: expected the CRC in byte 0 and the alive counter in byte 1 "
                              "bits 0-3 (E2E layout of the link)", key="node")
