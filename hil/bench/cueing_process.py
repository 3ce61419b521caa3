"""Cueing off the critical path: the algorithm in its own OS process, requests and plans in shared memory.

The 1 kHz loop hands the cueing, once per cueing period, the vehicle motion of tick ``k``; what
comes back is a :class:`Plan`, time-stamped with the tick it was requested at and the tick it is
valid from, ``k + delay`` (``delay`` = ``[cueing] plan_delay_periods`` whole periods). A plan is
one period ahead: the platform pose (and its six leg lengths, inverse kinematics done by the
plan's maker) at the end of the period; the link block samples the stream through the plans'
targets at every tick (a quadratic B-spline, :meth:`hil.bench.state.BenchState.sample`). The MPC's
own predicted trajectory is not exposed: one period ahead sampled at 1 kHz is what the loop got
before the split, so the in-process and the worker bench are the same bench.

Two plan sources, one plan maker (:func:`compute_plan`):

:class:`InlineCueing`
    computes the plan in the loop's own thread at the request (the plan is then held until its
    tick). With ``delay = 0`` this is the bench as it always was.
:class:`WorkerCueing`
    a ``multiprocessing`` ``spawn`` process (on its own core, SCHED_FIFO when granted,
    :mod:`hil.cosim.realtime`) builds the same algorithm from the same config and answers each
    request. ``take(k, wait=True)`` (as fast as possible) blocks until the plan of request ``k``
    is in, up to ``timeout_s``; ``wait=False`` (real time) never blocks: a plan not in by its
    tick is *late*, and the loop goes on with the last one.

The worker's transport costs the loop a few stores and one ``write`` of one byte per period, and
reading a plan costs it no system call (through a pipe, each request and plan had cost a pickle
and a send, a poll and two receives):

* requests and plans lie in one ``multiprocessing.shared_memory`` block
  (:mod:`hil.bench.plan_block`: its layout, its sequence words written last and read twice);
* after writing request ``n`` the loop writes one byte into the worker's wake-up pipe: the worker
  sleeps on that pipe (it never spins on the loop's core) and exits when it reads end-of-file
  (the bench closed it, or is gone);
* the worker writes plan ``n`` into its slot; the loop reads it there at the due tick. A loop
  that has to wait for a plan (as fast as possible; in real time a loop catching up before the
  plan's wall-clock due time) sleeps on a second pipe, into which the worker writes one byte after
  each plan (non-blocking: a full pipe already wakes the loop);
* the rare rest travels over a ``multiprocessing.Pipe`` connection: the start-up answer, a plan's
  status other than ``"ok"`` and an exception's message (sent before the plan's sequence word is
  written, so they are there when the loop sees the plan), the counters at close, stop (counted in
  the block, so any wake-up makes the worker read them).

The block's name is unlinked as soon as the worker has mapped it (its start-up answer), so
nothing stays in ``/dev/shm`` however the run ends; :meth:`WorkerCueing.close` unlinks it on the
paths that end before that (a worker that failed to start, an interrupt during the start-up).

Both sources see the same inputs in the same order (the block carries every float exactly) and
the plan maker is the same code, so with the same delay the trace of a run is byte-identical
whichever source made the plans (tested). The fault injector's cueing faults wrap the algorithm
the source calls (:class:`RemoteAlgorithm` for the worker), so an injected failure happens at the
same request in both.

The worker ignores SIGINT and SIGHUP (a Ctrl-C at the terminal, or the terminal closing, reaches
the whole process group; the bench ends the worker itself after writing its folder) and exits when
its wake-up pipe closes, so it never outlives the bench. A SIGTERM ends the worker (the bench, if it
goes on, sees a dead worker and parks; a SIGTERM to the bench ends the run as Ctrl-C does,
:mod:`hil.cosim.interrupts`).
"""

from __future__ import annotations

import math
import multiprocessing as mp
import os
import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as mp_wait
from typing import Any

import numpy as np

from hil.bench.blocks import CueingFallback, CueingOverrun, CueingWorkerFailure
from hil.bench.plan_block import MOTION_WORDS, SKIPPED, BlockLayout, PlanBlock
from hil.bench.state import vehicle_motion
from hil.platform.kinematics import inverse_kinematics
from hil.scenario.road_preview import RoadState
from hil.signals import VEHICLE_OUT

__all__ = ["Plan", "compute_plan", "RoadExpander", "WorkerDied", "WorkerHung", "InlineCueing", "WorkerCueing",
           "RemoteAlgorithm", "WorkerSpec"]

#: What :meth:`RemoteAlgorithm.step` returns: the request went to the worker, its plan comes later.
PENDING = "pending"


@dataclass
class Plan:
    """One cueing step's result, time-stamped.

    Attributes
    ----------
    request_tick : int
        The tick whose vehicle motion it was computed from.
    valid_from_tick : int
        The tick the loop starts sampling it (``request_tick + delay``).
    kind : {"ok", "overrun", "fallback", "exception"}
        ``"ok"``: a new target; the others hold the last one (see :class:`hil.bench.blocks.CueingBlock`).
    status : str
        The algorithm's status (``"ok"``, ``"fallback:..."``, ``"overrun"``).
    pose : list of float
        Target pose at the end of the period (m, rad; :data:`hil.motion.DOF_NAMES`).
    legs_m : list of float
        Its six leg lengths, clamped to the stroke, m.
    ik_clamped : bool
        The legs had to be clamped.
    solve_time_s : float
        Wall time of the algorithm's step, s (timing only, never in the trace).
    message : str
        What went wrong (``kind = "exception"``).
    """

    request_tick: int = 0
    valid_from_tick: int = 0
    kind: str = "ok"
    status: str = "ok"
    pose: list = field(default_factory=list)
    legs_m: list = field(default_factory=list)
    ik_clamped: bool = False
    solve_time_s: float = 0.0
    message: str = ""
    t_s: float = 0.0


def as_motion(motion):
    """A :class:`~hil.motion.VehicleMotion` from what the cueing block hands over: the motion
    itself (telemetry) or the vehicle's output vector (:data:`~hil.signals.VEHICLE_OUT`, plain
    floats: the cheap thing to put in shared memory)."""
    return vehicle_motion(motion) if isinstance(motion, list) else motion


def compute_plan(algorithm, platform_cfg, motion, preview=None, *, convert: bool = True) -> Plan | None:
    """One cueing step of ``algorithm`` as a :class:`Plan` (ticks left 0 for the caller to stamp).

    ``motion`` as :func:`as_motion` takes it (``convert=False``: handed to the algorithm as is,
    for a :class:`RemoteAlgorithm` that sends it on). A failure of the step is a plan too
    (``kind`` says which); None when the algorithm passed the request on to its worker.
    """
    try:
        sp = algorithm.step(as_motion(motion) if convert else motion, preview)
        if sp is PENDING:
            return None
        pose = np.asarray(sp.pose, float)
        if pose.shape != (6,) or not all(map(math.isfinite, pose.tolist())):
            raise ValueError(f"non-finite setpoint {pose!r}")
    except CueingWorkerFailure:
        raise                                   # the worker is gone: not a failed step (the block parks)
    except CueingOverrun:
        return Plan(kind="overrun", status="overrun")
    except CueingFallback as fb:
        return Plan(kind="fallback", status=fb.status)
    except Exception as exc:  # noqa: BLE001 - a failing cueing step must never move the platform
        return Plan(kind="exception", status="fallback:exception", message=str(exc))
    legs = inverse_kinematics(platform_cfg, pose).tolist()
    lo, hi = platform_cfg.len_min_m, platform_cfg.len_max_m
    clamped = min(legs) < lo or max(legs) > hi
    if clamped:
        legs = [min(max(x, lo), hi) for x in legs]
    return Plan(kind="ok", status=sp.status, pose=pose.tolist(), legs_m=legs, ik_clamped=clamped,
                solve_time_s=float(sp.solve_time_s))


class RoadExpander:
    """Turns the :class:`~hil.scenario.road_preview.RoadState` a path scenario's loop hands over into
    the ``road`` reference's preview (``look_ahead.preview``, the algorithm's ``preview_steps``
    samples ``dt_s`` apart), where the plan is made: in the loop's thread inline, in the worker
    otherwise. Any other preview passes as it is."""

    def __init__(self, look_ahead, algorithm):
        self.look_ahead = look_ahead
        self.n, self.dt_s = int(getattr(algorithm, "preview_steps", 0)), float(algorithm.dt_s)

    def __call__(self, preview):
        if self.look_ahead is not None and isinstance(preview, RoadState):
            return self.look_ahead.preview(preview, self.n, self.dt_s)
        return preview


def warm_up(name: str, params, platform_cfg, period_s: float, *, steps: int = 20, file: str | None = None,
            look_ahead=None) -> None:
    """Step a scratch instance of the algorithm (built like the run's, then dropped) so that its
    first-call costs (lazy imports, compiled code loaded, caches) are paid before a real-time run
    starts: a washout's first step takes ~0.7 s, an MPC's first few 2-15 ms, dozens of late
    plans at once otherwise. The run's own instance is not touched."""
    from hil import cueing
    from hil.motion import VehicleMotion

    scratch = cueing.create(name, params, platform_cfg, period_s, file=file)
    if look_ahead is not None:          # the road preview's first call (its curvature), paid now
        RoadExpander(look_ahead, scratch)(RoadState((0.0, 0.0, 10.0, 0.0, 0.0, math.nan, 0.0, 10.0)))
    rest = VehicleMotion.at_rest()
    # a reference with a preview (oracle, road) is warmed with one: without, its step raises
    # before it reaches the solver, and the run's first plans paid for it (late, and parked)
    n_ahead = int(getattr(scratch, "preview_steps", 0)) if getattr(scratch, "needs_preview", False) else 0
    for k in range(steps):
        a = 0.5 * math.sin(0.3 * k)
        motion = VehicleMotion(np.array([a, 0.5 * a, rest.specific_force_mps2[2]]), np.array([0.0, 0.0, 0.1 * a]),
                               euler_rad=np.zeros(3), velocity_mps=np.array([10.0, 0.0]))
        compute_plan(scratch, platform_cfg, motion, [motion] * n_ahead if n_ahead else None)


class WorkerDied(CueingWorkerFailure):
    """The cueing worker process is gone (its exit code in the message)."""


class WorkerHung(CueingWorkerFailure):
    """The cueing worker did not answer within its timeout."""


class InlineCueing:
    """Plans computed in the loop's thread at the request, held until their tick."""

    process = "inline"

    def __init__(self, algorithm, platform_cfg, look_ahead=None):
        self.algorithm, self.platform_cfg = algorithm, platform_cfg
        self.expand = RoadExpander(look_ahead, algorithm)
        self._plans: dict[int, Plan] = {}

    def request(self, tick: int, valid_from_tick: int, t_s: float, motion, preview=None) -> None:
        plan = compute_plan(self.algorithm, self.platform_cfg, motion, self.expand(preview))
        plan.request_tick, plan.valid_from_tick, plan.t_s = tick, valid_from_tick, t_s
        self._plans[tick] = plan

    def take(self, request_tick: int, *, wait: bool, until_s: float | None = None) -> Plan | None:
        """The plan of ``request_tick`` (always there: it was computed at the request)."""
        return self._plans.pop(request_tick, None)

    def stats(self) -> dict[str, Any]:
        counts = getattr(self.algorithm, "solver_counts", None)
        return {"solver_counts": dict(counts)} if counts is not None else {}

    def close(self) -> None:
        pass


@dataclass(frozen=True)
class WorkerSpec:
    """What the worker needs to build the algorithm the bench would build (all picklable)."""

    algorithm: str
    params: dict
    platform_cfg: Any
    period_s: float
    file: str | None = None
    cpu: int | None = None
    fifo_priority: int | None = None
    lock_memory: bool = False
    #: Real time: :func:`warm_up` before reporting ready.
    warm_up: bool = False
    #: A path scenario's road ahead (:class:`~hil.scenario.road_preview.RoadPreview`): the worker
    #: expands the loop's :class:`~hil.scenario.road_preview.RoadState` into the ``road`` preview.
    look_ahead: Any = None


#: The byte of a wake-up (any byte: the block's sequence words and control count say what is new).
_WAKE = b"\0"


class _Server:  # pragma: no cover - runs in the child process
    """The worker's side: sleep on the wake-up pipe; on each wake-up read the control messages
    the block announces, then answer the requests in order, one plan each."""

    def __init__(self, conn, wake, plan_wake, block: PlanBlock, algorithm, platform_cfg, look_ahead=None):
        self.conn, self.block, self.algorithm, self.platform_cfg = conn, block, algorithm, platform_cfg
        self.expand = RoadExpander(look_ahead, algorithm)
        self.wake_fd, self.plan_fd = wake.fileno(), plan_wake.fileno()
        os.set_blocking(self.plan_fd, False)
        self.next = 0                   # the number of the next request to answer
        self.controls = 0               # control messages read

    def serve(self) -> None:
        block = self.block
        while True:
            try:
                if not os.read(self.wake_fd, 4096):
                    return                           # end of file: the bench closed its end or is gone
                if block.controls != self.controls and not self._read_control():
                    return
                while (request := block.get_request(self.next)) is not None:
                    n, self.next = self.next, self.next + 1
                    if request is not SKIPPED:       # (skipped: the loop had given up on it)
                        self._answer(n, *request)
            except (EOFError, OSError):              # the bench is gone
                return

    def _read_control(self) -> bool:
        while self.controls < self.block.controls:
            msg = self.conn.recv()
            self.controls += 1
            if msg[0] != "stats":
                return False                         # stop
            counts = getattr(self.algorithm, "solver_counts", None)
            self.conn.send(("stats", {"solver_counts": dict(counts)} if counts is not None else {}))
        return True

    def _answer(self, n: int, motion, preview, inject) -> None:
        if inject is not None:
            self.algorithm.inject_solver_status(inject)
        plan = compute_plan(self.algorithm, self.platform_cfg, motion, self.expand(preview))
        text = plan.status != "ok" or bool(plan.message)
        if text:                                     # on the connection before the plan is visible
            self.conn.send(("text", n, plan.status, plan.message))
        self.block.put_plan(n, plan.kind, plan.ik_clamped, plan.solve_time_s, text, plan.pose, plan.legs_m)
        try:
            os.write(self.plan_fd, _WAKE)
        except BlockingIOError:
            pass                                     # full: the loop has wake-ups enough waiting


def _worker_main(conn, wake, plan_wake, shm_name: str, layout: BlockLayout, spec: WorkerSpec) -> None:  # pragma: no cover
    import gc
    import signal
    from multiprocessing import shared_memory

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the bench ends the worker, not the terminal
    if hasattr(signal, "SIGHUP"):
        signal.signal(signal.SIGHUP, signal.SIG_IGN)  # (a closed terminal: the whole group gets it)
    from threadpoolctl import threadpool_limits

    from hil import cueing
    from hil.cosim.realtime import claim

    shm = shared_memory.SharedMemory(shm_name)
    block = PlanBlock(layout, shm.buf)
    try:
        # Built as the bench builds it (before the run's one-BLAS-thread limit: the set-up's matrix
        # products round as they do in the bench's process), stepped as the bench steps it.
        try:
            algorithm = cueing.create(spec.algorithm, spec.params, spec.platform_cfg, spec.period_s, file=spec.file)
            if spec.warm_up:
                warm_up(spec.algorithm, spec.params, spec.platform_cfg, spec.period_s, file=spec.file,
                        look_ahead=spec.look_ahead)
        except Exception as exc:  # noqa: BLE001 - reported to the bench, which ends the run
            conn.send(("error", f"{type(exc).__name__}: {exc}"))
            return
        grant = claim(spec.cpu, spec.fifo_priority, spec.lock_memory, who="cueing worker")
        try:
            with threadpool_limits(limits=1, user_api="blas"):
                server = _Server(conn, wake, plan_wake, block, algorithm, spec.platform_cfg, spec.look_ahead)
                gc.collect()
                gc.freeze()
                conn.send(("ready", grant.to_dict()))
                server.serve()
        finally:
            grant.restore()
    finally:
        block.release()
        try:
            shm.close()
        except BufferError:
            pass                                     # a view held by a traceback: unmapped at exit


class RemoteAlgorithm:
    """The bench's view of the algorithm in the worker: ``step`` sends the request on.

    It exposes ``inject_solver_status`` exactly when the local algorithm does, so the fault
    wrapper (:class:`hil.bench.manipulators.FaultyCueing`) treats it as it treats the algorithm;
    the injected status travels with the next request. Other attributes are the local
    algorithm's (built from the same config: ``needs_preview``, ``preview_steps``, ``name``).
    """

    def __init__(self, local, send):
        self.local, self.send = local, send
        self._inject = None
        if hasattr(local, "inject_solver_status"):
            self.inject_solver_status = self._set_inject

    def _set_inject(self, status) -> None:
        self._inject = status

    def step(self, motion, preview=None):
        inject, self._inject = self._inject, None
        self.send(motion, preview, inject)
        return PENDING

    def __getattr__(self, name: str) -> Any:
        if name in ("local", "send", "_inject"):
            raise AttributeError(name)
        return getattr(self.local, name)


class WorkerCueing:
    """Plans made by the algorithm in its own process (module docstring).

    Parameters
    ----------
    spec : WorkerSpec
    local_algorithm : CueingAlgorithm
        The same algorithm built in the bench's process (checked config, attributes, the size of
        its preview).
    timeout_s : float
        Longest wait for the start-up and, with ``wait=True``, for a plan, s (wall time).
    wrap : callable, optional
        ``wrap(RemoteAlgorithm) -> algorithm`` (the fault wrapper), applied once.
    """

    process = "worker"
    #: Request and plan slots: more than the requests in flight (``plan_delay_periods`` <= 10, + 1).
    SLOTS = 16

    def __init__(self, spec: WorkerSpec, local_algorithm, timeout_s: float = 10.0, wrap=None,
                 start_timeout_s: float = 120.0):
        from multiprocessing import shared_memory

        self.spec, self.timeout_s = spec, float(timeout_s)
        self.platform_cfg = spec.platform_cfg
        self.process_info: dict = {}
        self._final_stats: dict | None = None
        self._closed = self._ready = self._unlinked = False
        self.proc = self.conn = self._wake = self._plan_wake = None
        self._meta: dict[int, tuple[int | None, int, float]] = {}   # request tick -> (request number, valid, t_s)
        self._local: dict[int, Plan] = {}            # request tick -> plan made here (an injected failure)
        self._texts: dict[int, tuple[str, str]] = {}  # request number -> (status, message)
        self._next = 0                               # the number of the next request
        self._sent: int | None = None
        preview = 0                                  # samples of a preview (a road state: one sample's room)
        need = getattr(local_algorithm, "preview_needs", None)
        if need == "motion" or (need == "road" and spec.look_ahead is None):
            preview = int(getattr(local_algorithm, "preview_steps", 0))
        elif need == "road":
            preview = 1
        self.layout = BlockLayout(self.SLOTS, max(len(VEHICLE_OUT.names), MOTION_WORDS), preview)
        self.shm = shared_memory.SharedMemory(create=True, size=self.layout.size)
        self.block = PlanBlock(self.layout, self.shm.buf)
        try:
            ctx = mp.get_context("spawn")
            self.conn, child = ctx.Pipe(duplex=True)
            wake_r, self._wake = ctx.Pipe(duplex=False)
            self._plan_wake, plan_w = ctx.Pipe(duplex=False)
            self.proc = ctx.Process(target=_worker_main, args=(child, wake_r, plan_w, self.shm.name, self.layout, spec),
                                    name="hil-cueing-worker", daemon=True)
            self.proc.start()
            for end in (child, wake_r, plan_w):
                end.close()
            self._wake_fd, self._plan_fd = self._wake.fileno(), self._plan_wake.fileno()
            os.set_blocking(self._wake_fd, False)     # a loop never blocks on a wake-up
            os.set_blocking(self._plan_fd, False)
            self.remote = RemoteAlgorithm(local_algorithm, self._send)
            self.algorithm = wrap(self.remote) if wrap is not None else self.remote
            msg = self._recv(max(start_timeout_s, self.timeout_s), "start")
            if msg[0] == "error":
                raise RuntimeError(f"cueing worker could not build {spec.algorithm!r}: {msg[1]}")
            self.process_info = msg[1]
            self._ready = True
            self._unlink()                           # both sides have it mapped: the name is not needed
        except BaseException:
            self.close()
            raise

    @property
    def pid(self) -> int | None:
        return self.proc.pid

    def _dead(self) -> WorkerDied:
        self.proc.join(0.5)
        return WorkerDied(f"cueing worker process (pid {self.proc.pid}) died, exit code {self.proc.exitcode}")

    def _recv(self, timeout_s: float, what: str):
        ready = mp_wait([self.conn, self.proc.sentinel], timeout_s)
        if self.conn in ready:
            try:
                return self.conn.recv()
            except (EOFError, OSError):
                raise self._dead() from None
        if ready:
            raise self._dead()
        raise WorkerHung(f"cueing worker process (pid {self.proc.pid}) did not answer within "
                         f"{timeout_s:g} s ({what})")

    def _store(self, msg) -> None:
        if msg[0] == "text":
            self._texts[msg[1]] = (msg[2], msg[3])
        elif msg[0] == "stats":
            self._final_stats = msg[1]

    def _wake_up(self) -> None:
        try:
            os.write(self._wake_fd, _WAKE)
        except BlockingIOError:
            pass                                     # full: the worker has wake-ups enough waiting
        except OSError:
            raise self._dead() from None             # EPIPE: the worker is gone

    def _control(self, msg) -> None:
        """``msg`` on the connection, announced in the block and by a wake-up."""
        self.conn.send(msg)
        self.block.announce_control()
        self._wake_up()

    def _send(self, motion, preview, inject) -> None:
        """Request ``self._next`` into its slot, and wake the worker."""
        n = self._next
        if self._meta and n - self._oldest_in_flight() >= self.layout.slots:
            raise CueingWorkerFailure(f"cueing worker: more than {self.layout.slots} requests in flight "
                                      f"(plan_delay_periods must stay below {self.layout.slots - 1})")
        self.block.put_request(n, motion, preview, inject)
        self._next = n + 1
        self._sent = n
        self._wake_up()

    def _oldest_in_flight(self) -> int:
        return min((n for n, _, _ in self._meta.values() if n is not None), default=self._next)

    def request(self, tick: int, valid_from_tick: int, t_s: float, motion, preview=None) -> None:
        """Send the request of ``tick`` (an injected failure is a plan at once, made here)."""
        self._sent = None
        plan = compute_plan(self.algorithm, self.platform_cfg, motion, preview, convert=False)
        if plan is not None:
            self._local[tick] = plan
        self._meta[tick] = (self._sent, valid_from_tick, t_s)

    def _read(self, n: int) -> Plan | None:
        """Plan ``n`` from the block, or None if it is not (completely) there."""
        got = self.block.get_plan(n)
        if got is None:
            return None
        kind, ik_clamped, solve_time_s, text, pose, legs_m = got
        status, message = self._text(n) if text else ("ok", "")
        if kind != "ok":
            return Plan(kind=kind, status=status, message=message)
        return Plan(kind=kind, status=status, pose=pose, legs_m=legs_m, ik_clamped=ik_clamped,
                    solve_time_s=solve_time_s, message=message)

    def _text(self, n: int) -> tuple[str, str]:
        """Plan ``n``'s status and message (on the connection before the plan was written)."""
        while n not in self._texts:
            self._store(self._recv(self.timeout_s, f"status of plan {n}"))
        for old in [k for k in self._texts if k < n]:
            del self._texts[old]
        return self._texts.pop(n)

    def _await(self, n: int, until: float, clock) -> Plan | None:
        """Plan ``n``, waited for until ``clock() >= until``; None then.

        Raises WorkerDied when the worker exits first."""
        fds = [self._plan_wake, self.proc.sentinel]
        while True:
            try:                                     # old wake-ups out, then look: no wake-up is lost
                eof = os.read(self._plan_fd, 65536) == b""
            except BlockingIOError:
                eof = False
            plan = self._read(n)
            if plan is not None:
                return plan
            if eof:
                raise self._dead()
            left = until - clock()
            if left <= 0:
                return None
            if self.proc.sentinel in mp_wait(fds, left):
                plan = self._read(n)
                if plan is not None:
                    return plan
                raise self._dead()

    def take(self, request_tick: int, *, wait: bool, until_s: float | None = None) -> Plan | None:
        """The plan of ``request_tick``: None if not in yet (``wait=False``); older plans dropped.

        ``until_s`` (``wait=False``, ``time.perf_counter`` s): the plan's own wall-clock due time.
        A loop that reaches the due tick before it (catching up after a late tick runs ticks back
        to back) waits for the plan until then, no longer: the worker had less than its period,
        the plan is not late yet.

        Raises
        ------
        WorkerDied, WorkerHung
        """
        meta = self._meta
        if next(iter(meta), request_tick) < request_tick:
            for old in [t for t in meta if t < request_tick]:
                del meta[old]
                self._local.pop(old, None)
        entry = meta.get(request_tick)
        if entry is None:
            return None
        n, valid, t_s = entry
        plan = self._local.pop(request_tick, None)
        if plan is None:
            plan = self._read(n)
        if plan is None:
            if wait:
                plan = self._await(n, time.monotonic() + self.timeout_s, time.monotonic)
                if plan is None:
                    raise WorkerHung(f"cueing worker process (pid {self.proc.pid}) did not answer within "
                                     f"{self.timeout_s:g} s (plan of tick {request_tick})")
            else:
                if until_s is not None:
                    plan = self._await(n, until_s, time.perf_counter)
                if plan is None:
                    if not self.proc.is_alive():
                        raise self._dead()
                    return None
        del meta[request_tick]
        plan.request_tick, plan.valid_from_tick, plan.t_s = request_tick, valid, t_s
        return plan

    def stats(self) -> dict[str, Any]:
        """The algorithm's counters from the worker (asked for once, at :meth:`close` at the latest)."""
        if self._final_stats is None and self._ready and not self._closed and self.proc.is_alive():
            try:
                self._control(("stats",))
                deadline = time.monotonic() + min(self.timeout_s, 5.0)
                while self._final_stats is None:
                    self._store(self._recv(max(deadline - time.monotonic(), 0.0), "stats"))
            except (CueingWorkerFailure, OSError):
                self._final_stats = {}
        return dict(self._final_stats or {})

    def _unlink(self) -> None:
        if not self._unlinked:
            self._unlinked = True
            try:
                self.shm.unlink()
            except FileNotFoundError:
                pass

    def close(self) -> None:
        """Ask the worker to stop, then terminate or kill it; unmap and unlink the block (idempotent)."""
        if self._closed:
            return
        if self.proc is not None:
            self.stats()
        self._closed = True
        if self.proc is not None and self.proc.pid is not None:
            try:
                self._control(("stop",))
            except (CueingWorkerFailure, OSError, ValueError):
                pass
            self.proc.join(2.0)
            if self.proc.is_alive():
                self.proc.kill()                     # a hung (or stopped) worker: SIGKILL works on both
                self.proc.join(5.0)
        for end in (self.conn, self._wake, self._plan_wake):
            if end is not None:
                end.close()
        self.block.release()
        try:
            self.shm.close()
        except BufferError:
            pass                                     # a view still held somewhere: unmapped at exit
        self._unlink()                               # (after the worker is gone: it cannot map it any more)
