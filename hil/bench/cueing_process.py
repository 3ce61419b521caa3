"""Cueing off the critical path: the algorithm in its own OS process, plans back through a pipe.

The 1 kHz loop hands the cueing, once per cueing period, the vehicle motion of tick ``k``; what
comes back is a :class:`Plan`, time-stamped with the tick it was requested at and the tick it is
valid from, ``k + delay`` (``delay`` = ``[cueing] plan_delay_periods`` whole periods). A plan is
one period ahead: the platform pose (and its six leg lengths, inverse kinematics done by the
plan's maker) at the end of the period; the link block samples it at every tick, interpolating
from the pose commanded when the plan took over (:class:`hil.bench.blocks.LinkTxBlock`). The MPC's
own predicted trajectory is not exposed: one period ahead sampled at 1 kHz is what the loop got
before the split, so the in-process and the worker bench are the same bench.

Two plan sources, one plan maker (:func:`compute_plan`):

:class:`InlineCueing`
    computes the plan in the loop's own thread at the request (the plan is then held until its
    tick). With ``delay = 0`` this is the bench as it always was.
:class:`WorkerCueing`
    a ``multiprocessing`` ``spawn`` process (on its own core, SCHED_FIFO when granted,
    :mod:`hil.cosim.realtime`) builds the same algorithm from the same config and answers each
    request over a ``multiprocessing.Pipe``. ``take(k, wait=True)`` (as fast as possible) blocks
    until the plan of request ``k`` is in, up to ``timeout_s``; ``wait=False`` (real time) never
    blocks: a plan not in by its tick is *late*, and the loop goes on with the last one.

Both sources see the same inputs in the same order and the plan maker is the same code, so with
the same delay the trace of a run is byte-identical whichever source made the plans (tested). The
fault injector's cueing faults wrap the algorithm the source calls (:class:`RemoteAlgorithm` for
the worker), so an injected failure happens at the same request in both.

The worker ignores SIGINT (a Ctrl-C at the terminal reaches the whole process group; the bench
ends the worker itself after writing its folder) and exits when its pipe closes, so it never
outlives the bench.
"""

from __future__ import annotations

import math
import multiprocessing as mp
import time
from dataclasses import dataclass, field
from multiprocessing.connection import wait as mp_wait
from typing import Any

import numpy as np

from hil.bench.blocks import CueingFallback, CueingOverrun, CueingWorkerFailure
from hil.bench.state import vehicle_motion
from hil.platform.kinematics import inverse_kinematics

__all__ = ["Plan", "compute_plan", "WorkerDied", "WorkerHung", "InlineCueing", "WorkerCueing",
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
    floats: the cheap thing to send through a pipe)."""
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


def warm_up(name: str, params, platform_cfg, period_s: float, *, steps: int = 20, file: str | None = None) -> None:
    """Step a scratch instance of the algorithm (built like the run's, then dropped) so that its
    first-call costs (lazy imports, compiled code loaded, caches) are paid before a real-time run
    starts: a washout's first step takes ~0.7 s, an MPC's first few 2-15 ms, dozens of late
    plans at once otherwise. The run's own instance is not touched."""
    from hil import cueing
    from hil.motion import VehicleMotion

    scratch = cueing.create(name, params, platform_cfg, period_s, file=file)
    rest = VehicleMotion.at_rest()
    for k in range(steps):
        a = 0.5 * math.sin(0.3 * k)
        motion = VehicleMotion(np.array([a, 0.5 * a, rest.specific_force_mps2[2]]), np.array([0.0, 0.0, 0.1 * a]),
                               euler_rad=np.zeros(3), velocity_mps=np.array([10.0, 0.0]))
        compute_plan(scratch, platform_cfg, motion, None)


class WorkerDied(CueingWorkerFailure):
    """The cueing worker process is gone (its exit code in the message)."""


class WorkerHung(CueingWorkerFailure):
    """The cueing worker did not answer within its timeout."""


class InlineCueing:
    """Plans computed in the loop's thread at the request, held until their tick."""

    process = "inline"

    def __init__(self, algorithm, platform_cfg):
        self.algorithm, self.platform_cfg = algorithm, platform_cfg
        self._plans: dict[int, Plan] = {}

    def request(self, tick: int, valid_from_tick: int, t_s: float, motion, preview=None) -> None:
        plan = compute_plan(self.algorithm, self.platform_cfg, motion, preview)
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


def _worker_main(conn, spec: WorkerSpec) -> None:  # pragma: no cover - runs in the child process
    import gc
    import signal

    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the bench ends the worker, not the terminal
    from threadpoolctl import threadpool_limits

    from hil import cueing
    from hil.cosim.realtime import claim

    # Built as the bench builds it (before the run's one-BLAS-thread limit: the set-up's matrix
    # products round as they do in the bench's process), stepped as the bench steps it.
    try:
        algorithm = cueing.create(spec.algorithm, spec.params, spec.platform_cfg, spec.period_s, file=spec.file)
        if spec.warm_up:
            warm_up(spec.algorithm, spec.params, spec.platform_cfg, spec.period_s, file=spec.file)
    except Exception as exc:  # noqa: BLE001 - reported to the bench, which ends the run
        conn.send(("error", f"{type(exc).__name__}: {exc}"))
        return
    grant = claim(spec.cpu, spec.fifo_priority, spec.lock_memory, who="cueing worker")
    try:
        with threadpool_limits(limits=1, user_api="blas"):
            gc.collect()
            gc.freeze()
            conn.send(("ready", grant.to_dict()))
            while True:
                try:
                    msg = conn.recv()
                except (EOFError, OSError):
                    return
                what = msg[0]
                if what == "step":
                    _, seq, motion, preview, inject = msg
                    if inject is not None:
                        algorithm.inject_solver_status(inject)
                    plan = compute_plan(algorithm, spec.platform_cfg, motion, preview)
                    conn.send(("plan", seq, plan))
                elif what == "stats":
                    counts = getattr(algorithm, "solver_counts", None)
                    conn.send(("stats", {"solver_counts": dict(counts)} if counts is not None else {}))
                else:
                    return
    finally:
        grant.restore()


class RemoteAlgorithm:
    """The bench's view of the algorithm in the worker: ``step`` sends the request on.

    It exposes ``inject_solver_status`` exactly when the local algorithm does, so the fault
    wrapper (:class:`hil.bench.manipulators.FaultyCueing`) treats it as it treats the algorithm;
    the injected status travels with the next request. Other attributes are the local
    algorithm's (built from the same config: ``needs_preview``, ``preview_steps``, ``name``).
    """

    def __init__(self, local, conn):
        self.local, self.conn = local, conn
        self.seq = 0
        self._inject = None
        if hasattr(local, "inject_solver_status"):
            self.inject_solver_status = self._set_inject

    def _set_inject(self, status) -> None:
        self._inject = status

    def step(self, motion, preview=None):
        inject, self._inject = self._inject, None
        self.conn.send(("step", self.seq, motion, preview, inject))
        return PENDING

    def __getattr__(self, name: str) -> Any:
        if name in ("local", "conn"):
            raise AttributeError(name)
        return getattr(self.local, name)


class WorkerCueing:
    """Plans made by the algorithm in its own process (module docstring).

    Parameters
    ----------
    spec : WorkerSpec
    local_algorithm : CueingAlgorithm
        The same algorithm built in the bench's process (checked config, attributes).
    timeout_s : float
        Longest wait for the start-up and, with ``wait=True``, for a plan, s (wall time).
    wrap : callable, optional
        ``wrap(RemoteAlgorithm) -> algorithm`` (the fault wrapper), applied once.
    """

    process = "worker"

    def __init__(self, spec: WorkerSpec, local_algorithm, timeout_s: float = 10.0, wrap=None,
                 start_timeout_s: float = 120.0):
        self.spec, self.timeout_s = spec, float(timeout_s)
        self.platform_cfg = spec.platform_cfg
        ctx = mp.get_context("spawn")
        self.conn, child = ctx.Pipe(duplex=True)
        self.proc = ctx.Process(target=_worker_main, args=(child, spec), name="hil-cueing-worker", daemon=True)
        self.proc.start()
        child.close()
        self.remote = RemoteAlgorithm(local_algorithm, self.conn)
        self.algorithm = wrap(self.remote) if wrap is not None else self.remote
        self._plans: dict[int, Plan] = {}
        self._meta: dict[int, tuple[int, float]] = {}
        self._closed = False
        self.process_info: dict = {}
        self._final_stats: dict | None = None
        try:
            msg = self._recv(max(start_timeout_s, self.timeout_s), "start")
            if msg[0] == "error":
                raise RuntimeError(f"cueing worker could not build {spec.algorithm!r}: {msg[1]}")
            self.process_info = msg[1]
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
        if msg[0] == "plan":
            self._plans[msg[1]] = msg[2]
        elif msg[0] == "stats":
            self._final_stats = msg[1]

    def request(self, tick: int, valid_from_tick: int, t_s: float, motion, preview=None) -> None:
        """Send the request of ``tick`` (an injected failure is a plan at once, made here)."""
        self.remote.seq = tick
        try:
            plan = compute_plan(self.algorithm, self.platform_cfg, motion, preview, convert=False)
        except (BrokenPipeError, OSError):
            raise self._dead() from None
        if plan is not None:
            self._plans[tick] = plan
        self._meta[tick] = (valid_from_tick, t_s)

    def _stamp(self, tick: int, plan: Plan) -> Plan:
        valid, t_s = self._meta.pop(tick, (tick, 0.0))
        plan.request_tick, plan.valid_from_tick, plan.t_s = tick, valid, t_s
        return plan

    def collect(self) -> None:
        """Move the plans that arrived into the store, without waiting (real time: called half a
        period before a plan is due, so the due tick itself does not pay the pipe's syscalls,
        ~30-60 µs each on a VM)."""
        conn = self.conn
        try:
            if conn.poll():
                self._store(conn.recv())
        except (EOFError, OSError):
            pass                              # the due tick's take() reports the dead worker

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
        conn = self.conn
        try:                                  # (one poll when the plan is the next message: each
            while request_tick not in self._plans and conn.poll():   # syscall is ~30 µs on a VM)
                self._store(conn.recv())
        except (EOFError, OSError):
            raise self._dead() from None
        if request_tick not in self._plans:
            if not wait:
                if until_s is not None:
                    while request_tick not in self._plans:
                        left = until_s - time.perf_counter()
                        if left <= 0 or not mp_wait([conn, self.proc.sentinel], left):
                            break
                        if conn.poll():
                            try:
                                self._store(conn.recv())
                            except (EOFError, OSError):
                                raise self._dead() from None
                        elif not self.proc.is_alive():
                            raise self._dead()
                if request_tick not in self._plans:
                    if not self.proc.is_alive():
                        raise self._dead()
                    return None
            deadline = time.monotonic() + self.timeout_s
            while request_tick not in self._plans:
                self._store(self._recv(max(deadline - time.monotonic(), 0.0), f"plan of tick {request_tick}"))
        for old in [s for s in self._plans if s < request_tick]:
            del self._plans[old]
            self._meta.pop(old, None)
        return self._stamp(request_tick, self._plans.pop(request_tick))

    def stats(self) -> dict[str, Any]:
        """The algorithm's counters from the worker (asked for once, at :meth:`close` at the latest)."""
        if self._final_stats is None and not self._closed and self.proc.is_alive():
            try:
                self.conn.send(("stats",))
                deadline = time.monotonic() + min(self.timeout_s, 5.0)
                while self._final_stats is None:
                    self._store(self._recv(max(deadline - time.monotonic(), 0.0), "stats"))
            except (WorkerDied, WorkerHung, OSError):
                self._final_stats = {}
        return dict(self._final_stats or {})

    def close(self) -> None:
        """Ask the worker to stop, then terminate or kill it (idempotent)."""
        if self._closed:
            return
        self.stats()
        self._closed = True
        try:
            self.conn.send(("stop",))
        except (OSError, ValueError):
            pass
        self.proc.join(2.0)
        if self.proc.is_alive():
            self.proc.kill()                 # a hung (or stopped) worker: SIGKILL works on both
            self.proc.join(5.0)
        self.conn.close()
