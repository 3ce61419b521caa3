"""The bench's blocks: one job each, stepped by the master in data-flow order.

Each block reads and writes :class:`~hil.bench.state.BenchState` fields it owns (see there) and has
one verb, ``do_step(tick, t_s, dt_block_s)``. None of them knows about fault injection: the
injector wraps the FMU slaves, the cueing algorithm and the link (:mod:`hil.bench.manipulators`),
and a wrapped part raises what the real part would.

Within one 1 ms tick (``[p]`` = period)::

    driver [cueing]      scenario driver model -> steering, throttle, brake
    vehicle [1]          vehicle FMU           -> motion at the driver's head (frame E)
    telemetry [1]        (replaces driver and vehicle) the recorded head motion
    cueing [cueing]      MPC / washout         -> platform pose setpoint (end of the period)
    link_tx [1]          pose (B-spline of the cueing targets) -> inverse kinematics
                         -> six leg lengths -> two DBC frames (counter + CRC) on the CAN bus
    node [1]             platform node: drains the bus, checks frames, watchdog, clamps and
                         rate-limits -> leg commands; status frames back on the bus
    platform [1]         platform FMU          -> pose, legs, motion at the driver's head (frame D)
    remote_platform [1]  (replaces node and platform) status and leg feedback from the bus
"""

from __future__ import annotations

import math
import time

import numpy as np

from hil.bench.state import PLAT_F, PLAT_OMEGA, VEH_F, VEH_OMEGA, BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.can.e2e import COUNTER_MODULO
from hil.cueing.base import VehicleMotion
from hil.errors import FmuStepError, HilError
from hil.signals import (LEG_ACC, LEG_FORCE, LEG_LEN, LEG_VEL, NODE_STATES, PLATFORM_ACT_OUT, PLATFORM_IN,
                         PLATFORM_INT_OUT, PLATFORM_OUT, PLATFORM_SAT_OUT, POSE,
                         POSE_RATE, VEHICLE_IN, VEHICLE_OUT)

_LEGS = PLATFORM_OUT.slice(LEG_LEN)
_POSE = PLATFORM_OUT.slice(POSE)
_RATE = PLATFORM_OUT.slice(POSE_RATE)
_LEG_VEL = PLATFORM_OUT.slice(LEG_VEL)
_LEG_ACC = PLATFORM_OUT.slice(LEG_ACC)


class CueingOverrun(Exception):
    """The cueing step missed its deadline: no new setpoint this period."""


class CueingWorkerFailure(RuntimeError):
    """The cueing worker process died or stopped answering (:mod:`hil.bench.cueing_process`)."""


class CueingFallback(Exception):
    """The cueing step has no result and no fallback of its own; ``status`` says why."""

    def __init__(self, status: str):
        super().__init__(status)
        self.status = status


def _all_finite(values: list) -> bool:
    total = sum(values)                     # finite sum <=> all finite (an overflow is re-checked)
    return -math.inf < total < math.inf or all(map(math.isfinite, values))


class DriverBlock:
    """The scenario's driver model: vehicle outputs in, clamped pedal and steering commands out."""

    def __init__(self, state: BenchState, driver, supervisor: SafetySupervisor):
        self.state, self.driver, self.supervisor = state, driver, supervisor
        self._names = VEHICLE_OUT.names

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        cmd = self.driver.step(t_s, dict(zip(self._names, s.veh)))
        s.veh_in = [float(cmd["steering_wheel_angle_rad"]), float(min(1.0, max(0.0, cmd["throttle"]))),
                    float(min(1.0, max(0.0, cmd["brake"])))]


class TelemetryBlock:
    """Recorded head motion instead of driver and vehicle: one precomputed row per tick.

    Parameters
    ----------
    samples : (n_ticks + 1, 6) array
        Head specific force and angular velocity at ``t = k dt`` (the scenario's telemetry
        resampled once onto the tick grid, :meth:`hil.scenario.scenarios.Telemetry.samples`).
    motions : tuple of arrays
        The full sample (with Euler angles and velocities) at the end of each cueing period's
        first tick, ``t = k dt + dt`` for ``k`` = 0, ``cue_ticks``, ...
        (:meth:`hil.scenario.scenarios.Telemetry.motion_table`): the motion that tick's cueing
        step reads.
    """

    def __init__(self, state: BenchState, samples: np.ndarray, motions, cue_ticks: int):
        self.state = state
        self._rows = samples.tolist()
        self._last = len(self._rows) - 1
        self._f, self._w, self._euler, self._vel = motions
        self.cue_ticks = cue_ticks

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        row = self._rows[min(tick + 1, self._last)]
        s.veh[VEH_F] = row[0:3]
        s.veh[VEH_OMEGA] = row[3:6]
        if tick % self.cue_ticks == 0:        # the motion this tick's cueing step reads
            i = tick // self.cue_ticks
            s.motion = VehicleMotion(self._f[i], self._w[i], euler_rad=self._euler[i], velocity_mps=self._vel[i])


class VehicleBlock:
    """The vehicle FMU: inputs set, one step (Discard policy of the supervisor), outputs read.

    The driver replaces its command list once per driver period; in the ticks between, the FMU
    still holds those inputs (FMI: an input keeps its value until it is set again), so they are
    set only when the list is a new one.
    """

    def __init__(self, state: BenchState, slave, supervisor: SafetySupervisor):
        self.state, self.slave, self.supervisor = state, slave, supervisor
        self._in = slave.inputs(list(VEHICLE_IN.names))
        self._set_in: list | None = None      # the command list last set (by identity)
        self._out = slave.outputs(list(VEHICLE_OUT.names))
        state.veh = [float(x) for x in self._out.get()]

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        sup = self.supervisor
        if sup.stopping:
            return
        s = self.state
        try:
            veh_in = s.veh_in
            if veh_in is not self._set_in:
                self._in.set(veh_in)
                self._set_in = veh_in
            sup.step_fmu(self.slave, "vehicle", t_s, h)
            out = self._out.get()
            if not _all_finite(out):
                bad = [n for n, v in zip(VEHICLE_OUT.names, out) if not math.isfinite(v)]
                raise FmuStepError(f"vehicle: non-finite outputs at t = {t_s + h!r} s: {', '.join(bad[:4])}")
            s.veh = out
        except FmuStepError as exc:
            sup.begin_safe_stop(tick, t_s, f"vehicle FMU failed: {exc}")


class CueingBlock:
    """The cueing once per cueing period: vehicle motion out to the plan source, the due plan in.

    At tick ``k`` the block applies the plan requested ``delay_ticks`` earlier (its
    ``valid_from_tick`` is ``k``), then requests the plan of tick ``k`` from the source
    (:mod:`hil.bench.cueing_process`: in this thread, or a worker process); with no delay the plan
    just requested is applied at once. A plan's pose (and its legs, inverse kinematics done by
    the plan's maker) is the target at the end of the period, the newest control point of the
    stream the link samples at every tick (:meth:`BenchState.sample`: a quadratic B-spline, so
    the legs see a 1 kHz stream whose velocity never steps).

    A failing step never moves the platform: the stream holds its last target; ten failures in a
    row start the safe stop. In real time (``wait=False``) a plan not in at its tick, and not in
    by the wall-clock end of its period either (a loop catching up runs ticks faster than the
    clock), is *late*:
    counted, the stream coasts on its last segment's velocity (:meth:`BenchState.coast`: the plan
    it waits for continues the same motion), and ``max_late_plans`` late periods in a row start
    the safe stop; a
    worker that died (or, as fast as possible, did not answer within its timeout) starts it at
    once, with the reason in ``summary.json``.
    """

    MAX_CONSECUTIVE_FAILURES = 10

    def __init__(self, state: BenchState, source, supervisor: SafetySupervisor, period_s: float,
                 preview=None, telemetry: bool = False, *, delay_ticks: int = 0, wait: bool = True,
                 max_late_plans: int = 5, dt_s: float = 0.001, shaper=None):
        self.state, self.source = state, source
        #: (pose, legs) -> (pose, legs) applied to every plan before it becomes the target (the
        #: live source's neutral blend, :meth:`hil.bench.udp_source.UdpSourceBlock.shape`), or None
        self.shaper = shaper
        self.supervisor, self.period_s, self.preview, self.telemetry = supervisor, period_s, preview, telemetry
        self.delay_ticks, self.wait, self.max_late_plans = int(delay_ticks), bool(wait), int(max_late_plans)
        self.dt_s = dt_s
        self.solve_ms: list[float] = []
        self.solve_times_s: list[float] = []
        self.statuses: dict[str, int] = {}
        self.deadline_misses = 0
        self.exceptions = 0
        self.ik_clamped = 0
        self.late_plans = 0
        self.max_late_in_row = 0
        self.worker_failure: str | None = None
        self._consecutive = 0
        self._late_in_row = 0
        self._asked_at_s: dict[int, float] = {}       # request tick -> wall time (real time)

    def _count(self, status: str) -> None:
        self.statuses[status] = self.statuses.get(status, 0) + 1

    def _hold(self, tick: int, status: str) -> None:
        self.state.sp_status = status
        self._count(status)
        self.state.hold(tick)

    def _stop(self, tick: int, t_s: float, reason: str) -> None:
        self.supervisor.begin_safe_stop(tick, t_s, reason)

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        if self.supervisor.stopping:
            return
        try:
            if self.delay_ticks and tick >= self.delay_ticks:
                self._apply_due(tick, t_s)
                if self.supervisor.stopping:
                    return
            s = self.state
            motion = s.motion if self.telemetry else list(s.veh)     # the source makes the VehicleMotion
            preview = self.preview(t_s) if self.preview is not None else None
            if not self.wait:
                self._asked_at_s[tick] = time.perf_counter()
            self.source.request(tick, tick + self.delay_ticks, t_s, motion, preview)
            if not self.delay_ticks:
                self._apply_due(tick, t_s)
        except CueingWorkerFailure as exc:    # the worker died or hung: park
            self.worker_failure = str(exc)
            self._stop(tick, t_s, str(exc))

    def _apply_due(self, tick: int, t_s: float) -> None:
        asked = self._asked_at_s.pop(tick - self.delay_ticks, None)
        if asked is None:
            plan = self.source.take(tick - self.delay_ticks, wait=self.wait)
        else:                                 # the plan is late only once its period has passed
            plan = self.source.take(tick - self.delay_ticks, wait=False, until_s=asked + self.delay_ticks * self.dt_s)
        if plan is None:                      # real time: not in yet; the loop goes on
            self.late_plans += 1
            self._late_in_row += 1
            self.max_late_in_row = max(self.max_late_in_row, self._late_in_row)
            self.state.sp_status = "late"     # one period more on the last segment's velocity
            self._count("late")
            self.state.coast(tick)
            if self._late_in_row >= self.max_late_plans:
                self._stop(tick, t_s, f"cueing: {self._late_in_row} plans late in a row (the last one due "
                                      f"at t = {t_s:.3f} s); cueing.max_late_plans = {self.max_late_plans}")
            return
        self._late_in_row = 0
        self.apply(tick, t_s, plan)

    def apply(self, tick: int, t_s: float, plan) -> None:
        """Take ``plan`` as the stream's target from ``tick`` (or hold, for a failed step)."""
        s = self.state
        if plan.kind == "overrun":
            self.deadline_misses += 1
            self._hold(tick, "overrun")
            return
        if plan.kind == "fallback":
            self._hold(tick, plan.status)
            return
        if plan.kind == "exception":
            self.exceptions += 1
            self._consecutive += 1
            self._hold(tick, "fallback:exception")
            if self._consecutive >= self.MAX_CONSECUTIVE_FAILURES:
                self._stop(tick, t_s, f"cueing failed {self._consecutive} times in a row (last: {plan.message})")
            return
        self._consecutive = 0
        if plan.solve_time_s > self.period_s:
            self.deadline_misses += 1                # counted; the (late) setpoint is still used
        s.sp_status = plan.status
        s.solve_ms = plan.solve_time_s * 1e3
        self.solve_ms.append(s.solve_ms)
        self.solve_times_s.append(plan.t_s)
        self._count(plan.status)
        if plan.ik_clamped:
            self.ik_clamped += 1                     # the node clamps too; counted here
        if self.shaper is None:
            s.target(tick, plan.pose, plan.legs_m)
        else:
            s.target(tick, *self.shaper(plan.pose, plan.legs_m))


class OperatorBlock:
    """Queues the operator's scheduled commands (``[faults.operator]``, :meth:`FaultInjector.operator_requests`)
    for the link block, which sends them as ``Command`` frames ahead of the tick's setpoints. The
    stream and the cueing go on: a ``reset`` and an ``engage`` after an ``estop`` re-engage."""

    def __init__(self, state: BenchState, injector):
        self.state, self.injector = state, injector

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        due = self.injector.operator_requests(tick)
        if due:
            self.state.commands.extend(due)


class LinkTxBlock:
    """Samples the setpoint stream (:meth:`BenchState.sample`) and sends it (and queued commands) as DBC frames."""

    def __init__(self, state: BenchState, sender, link, cue_ticks: int, link_ticks: int, remote: bool):
        self.state, self.sender, self.link = state, sender, link
        self.cue_ticks, self.link_ticks, self.remote = cue_ticks, link_ticks, remote

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        s.sample(min(1.0, (tick - s.sp_tick + 1) / self.cue_ticks))
        legs = s.legs_sp
        if tick == 0 or s.commands:             # commands first (engage at the first tick)
            frames = [self.sender.command_frame("engage")] if tick == 0 else []
            while s.commands:
                frames.append(self.sender.command_frame(s.commands.pop(0)))
        else:
            frames = []
        if tick % self.link_ticks == 0:
            frames += self.sender.setpoint_frames(tick, legs)
            if self.remote:
                s.legs_cmd = legs               # what was sent is all the bench knows
        self.link.send_all(frames, t_s)


class LegForceMonitor:
    """The bench's side of the LegForce frames: what it heard of the platform's leg forces.

    Takes every frame the bench receives (:meth:`take`); a LegForce frame with a wrong length or
    E2E CRC is counted as rejected, a pair (LegForce123 + LegForce456 with equal counters) is
    heard: its forces, the largest magnitude per leg and the time. :meth:`summary` is the
    ``link.leg_force`` entry of ``summary.json``.
    """

    def __init__(self, codec):
        self.codec = codec
        self._ids = frozenset(codec.force_ids)
        self._half: list = [None, None]
        self.pairs = self.rejected = 0
        self.last_N: list[float] | None = None
        self.peak_N = [0.0] * 6
        self.last_t_s: float | None = None

    def take(self, frames, t_s: float) -> int:
        """Account ``frames`` received at ``t_s`` (any frames: the others are passed over); the count."""
        ids = self._ids
        n = 0
        for msg in frames:
            n += 1
            if msg.arbitration_id in ids:
                self.take_one(msg, t_s)
        return n

    def take_one(self, msg, t_s: float) -> bool:
        """Account one LegForce frame; True if it completed a pair (then :attr:`last_N` is new)."""
        if len(msg.data) != 8:
            self.rejected += 1
            return False
        half, forces, counter, ok = self.codec.unpack_forces(msg)
        if not ok:
            self.rejected += 1
            return False
        self._half[half] = (counter, forces)
        a, b = self._half
        if a is None or b is None or a[0] != b[0]:
            return False
        self._half = [None, None]
        self.pairs += 1
        self.last_N = list(a[1] + b[1])
        self.last_t_s = t_s
        self.peak_N = [max(p, abs(f)) for p, f in zip(self.peak_N, self.last_N)]
        return True

    def summary(self) -> dict:
        if not self.pairs:
            return {"absent": "no LegForce pair heard (the platform reports no leg forces)",
                    "frames_rejected": self.rejected}
        return {"pairs": self.pairs, "frames_rejected": self.rejected, "last_t_s": self.last_t_s,
                "last_force_N": {f"leg{i + 1}": f for i, f in enumerate(self.last_N)},
                "peak_force_N": {f"leg{i + 1}": f for i, f in enumerate(self.peak_N)}}


class NodeBlock:
    """The platform node in this process: drains its bus, checks, limits, answers.

    The bench's endpoint reads the node's answers (status and leg feedback) in the tick the node
    sends them. On the run's private virtual channel nothing else can put a frame in its queue,
    so it is read only then; on any other interface (a real bus, other senders) every tick.

    ``forces``: the platform reports its leg forces (``state.force``), which the node supervises
    and sends back; the bench's :class:`LegForceMonitor` (:attr:`heard`) decodes those frames.
    """

    def __init__(self, state: BenchState, node, node_link, bench_link, supervisor: SafetySupervisor,
                 *, private_bus: bool = False, forces: bool = False, codec=None):
        self.state, self.node, self.node_link, self.bench_link = state, node, node_link, bench_link
        self.supervisor = supervisor
        self.private_bus = private_bus
        self.forces = forces
        self.status_frames = 0
        self.heard = LegForceMonitor(codec if codec is not None else node.codec)
        self._states = NODE_STATES
        state.node_state = NODE_STATES.index(node.state)

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        node = self.node
        node.advance(tick, self.node_link.drain(t_s), legs_actual_m=s.plat[_LEGS],
                     legs_force_N=s.force if self.forces else None)
        s.legs_cmd = node.p
        out = node.outbox()
        if out:
            self.node_link.send_all(out, t_s)
        if out or not self.private_bus:
            self.status_frames += self.heard.take(self.bench_link.drain(t_s), t_s)
        s.node_state = self._states.index(node.state)
        if self.supervisor.stopping:
            self.supervisor.watch(t_s, node.state)


class PlatformBlock:
    """The platform FMU: leg commands in, one step, pose/legs/head motion and limit flags out.

    The limit flags (an Integer output, one more FMU call) are only recorded, so they are read at
    the record ticks (``flags_ticks``), where the trace samples them; so are the drives' outputs
    (``actuators``: the platform reports them, :func:`hil.bench.builder.actuators_absent`) into
    ``state.act``. The leg forces, which the node supervises, are read every tick into
    ``state.force`` (non-finite forces end the run as non-finite outputs do).
    """

    def __init__(self, state: BenchState, slave, supervisor: SafetySupervisor, flags_ticks: int = 1,
                 actuators: bool = False):
        self.state, self.slave, self.supervisor = state, slave, supervisor
        self.flags_ticks = flags_ticks
        self._in = slave.inputs(list(PLATFORM_IN.names))
        self._out = slave.outputs(list(PLATFORM_OUT.names))
        self._int = slave.outputs(list(PLATFORM_INT_OUT.names))
        self._act = slave.outputs(list(PLATFORM_ACT_OUT.names)) if actuators else None
        self._sat = slave.outputs(list(PLATFORM_SAT_OUT.names)) if actuators else None
        self._force = slave.outputs(list(LEG_FORCE)) if actuators else None
        state.plat = [float(x) for x in self._out.get()]
        if actuators:
            self._read_actuators()
            state.force = [float(x) for x in self._force.get()]

    def _read_actuators(self) -> None:
        self.state.act = [float(x) for x in self._act.get()] + [float(int(x)) for x in self._sat.get()]

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        self._in.set(s.legs_cmd)
        self.supervisor.step_fmu(self.slave, "platform", t_s, h)   # Error: the run ends at once
        out = self._out.get()
        if not _all_finite(out):
            raise FmuStepError(f"platform: non-finite outputs at t = {t_s + h!r} s")
        s.plat = out
        if self._force is not None:
            force = self._force.get()
            if not _all_finite(force):
                raise FmuStepError(f"platform: non-finite leg forces at t = {t_s + h!r} s")
            s.force = force
        if (tick + 1) % self.flags_ticks == 0:
            s.limit_flags = int(self._int.get()[0])
            if self._act is not None:
                self._read_actuators()


def _when(t_s: float | None) -> str:
    """``"t = 1.490 s"``, or for None (nothing heard) ``"the run's start (none heard)"``."""
    return "the run's start (none heard)" if t_s is None else f"t = {t_s:.3f} s"


class RemotePlatformBlock:
    """The platform on the far side of the bus: status and leg feedback frames in, estimates out.

    Lock-step (not real time): at every setpoint tick it waits for that tick's feedback, and the
    estimate of a feedback sample is made in the tick it arrives. In real time the estimate is
    split over two ticks (:meth:`LegFeedbackPlatform.locate` in the tick the sample arrives,
    :meth:`~LegFeedbackPlatform.estimate` in the next): half of its ~0.3-0.6 ms each, so the tick
    holds its budget, and the platform signals are one tick (1 ms) later than the sample.

    ``status`` holds the node's state and faults from its last PlatformStatus frame and the
    node's totals of rejected frames and clamped setpoints: the frames carry each count mod 256,
    accumulated here by :class:`hil.can.codec.CounterTotals` (exact while fewer than 256 events
    happen between two status frames the bench receives).

    **Silence.** The block keeps the time of the last valid PlatformStatus and of the last
    complete LegFeedback pair (:attr:`heard_status_t_s`, :attr:`heard_feedback_t_s`, None until
    heard; the silence is counted from the run's start: a real-time run makes one round trip
    before its first tick). In real
    time, when either has not come for longer than ``silence_timeout_s`` (``link.feedback_timeout_s``)
    of wall time (``clock``: a loop catching up after a stall runs many ticks in a moment, and
    the frames of that moment are not due yet), and in
    lock-step when the feedback of a setpoint tick has not come within ``timeout_s`` (wall time),
    the node is *lost*: the block sends ``park`` and ``estop`` (a node that is alive but whose
    answers are lost parks on them, and on its own watchdog once the setpoints stop) and ends the
    run ``failed`` (:meth:`SafetySupervisor.feedback_lost`), naming the frames that stopped and
    when. The platform signals hold the last estimate; :attr:`lost` says since when they are
    not the platform's.

    **One node.** A node counts its PlatformStatus frames (the 4-bit alive counter, +1 a frame),
    so from one node the counter moves 1..8 ahead between two frames the bench hears (more would
    be a silence the timeout ends first). Two nodes answering on one bus interleave their counts,
    and every second step is then a repeat or a step back. :data:`SEQUENCE_BREAKS` such steps
    within :data:`SEQUENCE_WINDOW_S` (sim time) end the run the same way: the bench cannot tell
    which platform it follows (a CAN retransmission may repeat one frame now and then).
    """

    FAULT_NAMES = ("Crc", "Counter", "Watchdog", "Limit", "Estop", "Overforce", "I2t")
    #: Status frames out of sequence (a repeat or a step back) that end the run, ...
    SEQUENCE_BREAKS = 3
    #: ... within this long, s.
    SEQUENCE_WINDOW_S = 1.0

    def __init__(self, state: BenchState, link, codec, feedback_platform, platform_cfg, supervisor,
                 link_ticks: int, lockstep: bool, timeout_s: float, *, sender=None,
                 silence_timeout_s: float = 0.05, clock=time.perf_counter):
        self.state, self.link, self.codec, self.fb = state, link, codec, feedback_platform
        self.platform_cfg, self.supervisor = platform_cfg, supervisor
        self.link_ticks, self.lockstep, self.timeout_s = link_ticks, lockstep, timeout_s
        self.sender, self.silence_timeout_s, self.clock = sender, float(silence_timeout_s), clock
        self._heard_wall: list[float] | None = None    # wall time of the last status, feedback
        self.status = {"final_state": "unknown", "faults": [], "frames_rejected": {}, "setpoints_clamped": 0}
        self._counts = codec.status_totals()    # the status frames' 8-bit counters, accumulated
        self.rejected = 0
        #: The LegForce frames heard (a remote platform that reports its leg forces).
        self.heard = LegForceMonitor(codec)
        #: Sim time of the tick that read the last valid PlatformStatus / LegFeedback pair, s
        #: (None: none in this run).
        self.heard_status_t_s: float | None = None
        self.heard_feedback_t_s: float | None = None
        #: None, or ``{"t_s", "reason", "commands_sent"}`` once the node is lost.
        self.lost: dict | None = None
        self._half: list = [None, None]
        self._located = None            # real time: legs whose pose is located, estimate next tick
        self._status_counter: int | None = None
        self._breaks: list[float] = []  # sim times of the status frames out of sequence (recent ones)
        neutral = np.asarray(platform_cfg.neutral_leg_len_m, float)
        self.fill(feedback_platform.update(neutral), neutral)

    def fill(self, est: dict, legs) -> None:
        """The platform signals from a leg-feedback estimate."""
        p = self.state.plat
        p[_POSE] = est["pose"].tolist()
        p[_RATE] = est["rate"].tolist()
        p[_LEGS] = list(legs)
        jac = est["jacobian"]
        p[_LEG_VEL] = (jac @ est["rate"]).tolist()
        p[_LEG_ACC] = (jac @ est["accel"]).tolist()          # J̇·ṗ neglected: an estimate, documented
        p[PLAT_F] = est["f_head"].tolist()
        p[PLAT_OMEGA] = est["omega_head"].tolist()

    def _lose(self, t_s: float, what: str) -> None:
        """The node is lost (class docstring): park and e-stop on the bus, the run ends failed."""
        sent = []
        if self.sender is not None:
            for request in ("park", "estop"):
                if self.link.send(self.sender.command_frame(request), t_s):
                    sent.append(request)
        heard = (f"last valid PlatformStatus at t = {self.heard_status_t_s:.3f} s (state "
                 f"{self.status['final_state']}), last LegFeedback pair at {_when(self.heard_feedback_t_s)}"
                 if self.heard_status_t_s is not None else "no valid PlatformStatus heard in this run")
        reason = (f"remote platform lost at t = {t_s:.3f} s: {what}; {heard}; "
                  + (f"{' and '.join(sent)} sent" if sent else "no park command could be sent"))
        self.lost = {"t_s": t_s, "reason": reason, "commands_sent": sent}
        self.supervisor.feedback_lost(reason)

    def _out_of_sequence(self, counter: int, t_s: float) -> bool:
        """Book one valid status frame's alive counter; True once the frames out of sequence are
        too many (class docstring, *One node*)."""
        last, self._status_counter = self._status_counter, counter
        if last is None or 1 <= (counter - last) % COUNTER_MODULO <= COUNTER_MODULO // 2:
            return False
        breaks = self._breaks
        breaks.append(t_s)
        while breaks[0] < t_s - self.SEQUENCE_WINDOW_S:
            del breaks[0]
        return len(breaks) >= self.SEQUENCE_BREAKS

    def _silent(self, status: bool, feedback: bool) -> str | None:
        """What has been silent for longer than the timeout (real time), or None; ``status`` and
        ``feedback``: heard in this tick."""
        now = self.clock()
        heard = self._heard_wall
        if heard is None:
            heard = self._heard_wall = [now, now]
        if status:
            heard[0] = now
        if feedback:
            heard[1] = now
        timeout = self.silence_timeout_s
        if now - heard[0] <= timeout and now - heard[1] <= timeout:
            return None
        late = [(name, t) for name, t, w in (("PlatformStatus", self.heard_status_t_s, heard[0]),
                                             ("LegFeedback pair", self.heard_feedback_t_s, heard[1]))
                if now - w > timeout]
        return (" and ".join(f"no {name} since {_when(t)}" for name, t in late)
                + f" (longer than link.feedback_timeout_s = {timeout:g} s)")

    def do_step(self, tick: int, t_s: float, h: float) -> None:
        if self.lost is not None:
            return                                 # the run ends with this tick
        codec = self.codec
        if self.lockstep and tick % self.link_ticks == 0:
            try:
                frames = self.link.recv_until(codec.feedback_ids[1], self.timeout_s, t_s)
            except HilError as exc:               # the lock-stepped node did not answer
                self._lose(t_s, f"{exc} (link.remote_timeout_s)")
                return
        else:
            frames = self.link.drain(t_s)
        if self._located is not None:
            self.fill(self.fb.estimate(), self._located)
            self._located = None
        force_ids = codec.force_ids
        for msg in frames:
            fid = msg.arbitration_id
            if fid in force_ids:
                if self.heard.take_one(msg, t_s):   # a pair completed: the trace's leg forces
                    self.state.force = self.heard.last_N
            elif fid in codec.feedback_ids and len(msg.data) == 8:
                half, legs, counter, ok = codec.unpack_legs(msg)
                if not ok:
                    self.rejected += 1
                    continue
                self._half[half] = (counter, legs)
                a, b = self._half
                if a is not None and b is not None and a[0] == b[0]:
                    measured = np.array(a[1] + b[1])
                    self._half = [None, None]
                    self.heard_feedback_t_s = t_s
                    if self.lockstep:
                        self.fill(self.fb.update(measured), measured.tolist())
                        continue
                    if self._located is not None:      # two samples in one tick: the first in full
                        self.fill(self.fb.estimate(), self._located)
                    self.fb.locate(measured)
                    self._located = measured.tolist()
            elif fid == codec.status_id:
                d = codec.decode(msg)
                if d is None or not d.ok:
                    self.rejected += 1
                    continue
                if self._out_of_sequence(d.counter, t_s):
                    self._lose(t_s, f"PlatformStatus frames out of sequence ({len(self._breaks)} alive counters "
                                    f"repeated or stepping back within {self.SEQUENCE_WINDOW_S:g} s): more than one "
                                    "platform node answers on this bus")
                    return
                v = d.values
                self.heard_status_t_s = t_s
                state = str(v["State"])
                faults = [n for n in self.FAULT_NAMES if int(v[f"Fault_{n}"])]
                n = self._counts.update(v)          # totals, not the frame's values mod 256
                self.status = {"final_state": state, "active_faults": faults,
                               "frames_rejected": {"crc": n["RejectedCrc"], "counter": n["RejectedCounter"],
                                                   "other": n["RejectedOther"]},
                               "setpoints_clamped": n["ClampedSetpoints"]}
                if state in NODE_STATES:
                    self.state.node_state = NODE_STATES.index(state)
        if not self.lockstep:
            silent = self._silent(self.heard_status_t_s == t_s, self.heard_feedback_t_s == t_s)
            if silent is not None:
                self._lose(t_s, silent)
                return
        self.supervisor.watch(t_s, self.status["final_state"])

    def node_summary(self) -> dict:
        """The ``platform_node`` entry of the summary: only what the bench heard, and when.

        ``final_state`` is the state of the last PlatformStatus while the node was heard; once
        it is lost, ``"unknown"``, with the state last heard in ``last_heard_state``."""
        out = {**self.status, "source": "PlatformStatus frames", "last_status_t_s": self.heard_status_t_s,
               "last_feedback_t_s": self.heard_feedback_t_s}
        if self.lost is not None:
            out["last_heard_state"] = out["final_state"]
            out["final_state"] = "unknown"
            out["lost"] = dict(self.lost)
        return out

