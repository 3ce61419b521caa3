"""The OS side of a real-time run: the real-time clock (:class:`RealTime`, the master's pacing to
absolute deadlines, with its :class:`ClockStats`) and the set-up of one OS process (CPU pinning,
SCHED_FIFO and locked memory, restored after). :mod:`hil.cosim.master` re-exports the clock.

The 1 kHz loop and the cueing worker each call :func:`claim` for their own process (the loop on
one core, the worker on another: :func:`split_cores`). Each request is tried and, when the OS
refuses it (no privilege, no such call on this platform), the fallback is printed **once** per
process on stderr and the run goes on without it. :meth:`Grant.restore` puts back the affinity,
the scheduling policy and the memory locks as they were, so a run never leaves the process (or
the machine) in a real-time state.

What each request does (Linux):

* ``os.sched_setaffinity(0, {cpu})``: the process runs on that core only;
* ``os.sched_setscheduler(0, SCHED_FIFO, priority)``: it preempts every normal task on its core
  (the kernel's real-time throttling, ``/proc/sys/kernel/sched_rt_runtime_us``, still leaves 5 %
  to the others, so a spinning loop cannot lock the machine up);
* ``mlockall(MCL_CURRENT | MCL_FUTURE | MCL_ONFAULT)`` through libc: no page of the process is
  swapped out or faulted in from disk in the middle of a tick (``MCL_ONFAULT`` locks pages as
  they are touched rather than populating every mapping at once).

>>> g = claim(cpu=None, fifo_priority=None, lock_memory=False)
>>> g.applied, g.fallbacks
({}, [])
>>> g.restore()
"""

from __future__ import annotations

import ctypes
import ctypes.util
import gc
import math
import os
import sys
import time
from dataclasses import dataclass, field
from typing import Any, Callable

from hil.errors import ConfigError, HilError

__all__ = ["Grant", "claim", "cpu_steal_s", "split_cores", "RealTime", "RealTimeOverrun", "ClockStats"]

_MCL_CURRENT, _MCL_FUTURE, _MCL_ONFAULT = 1, 2, 4

#: Fallback messages already printed by this process (each is printed once).
_PRINTED: set[str] = set()


def _say_once(message: str) -> None:
    if message not in _PRINTED:
        _PRINTED.add(message)
        print(f"hil real time: {message}", file=sys.stderr, flush=True)


def cpu_steal_s(cpu: int | None = None, stat_path: str = "/proc/stat") -> float | None:
    """Time the hypervisor has taken from ``cpu`` (None: all cores together) since boot, s.

    The ``steal`` column of ``/proc/stat`` (Linux, in ``USER_HZ`` ticks): time a virtual CPU
    was ready to run but the host ran something else. The difference over a run says how much
    of it the VM did not get, whatever the loop did. None where ``/proc/stat`` has no such row.
    """
    name = "cpu" if cpu is None else f"cpu{int(cpu)}"
    try:
        with open(stat_path, encoding="ascii") as fh:
            for line in fh:
                fields = line.split()
                if fields and fields[0] == name and len(fields) > 8:
                    return int(fields[8]) / os.sysconf("SC_CLK_TCK")
    except (OSError, ValueError):
        return None
    return None


def split_cores() -> tuple[int | None, int | None]:
    """(loop core, cueing-worker core) among the cores this process may use.

    The loop takes the last allowed core, the worker the first one (core 0 usually serves most
    interrupts, which the loop should not share). With one allowed core, or where the OS has no
    affinity call, both are None (no pinning).
    """
    try:
        cpus = sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None, None
    if len(cpus) < 2:
        return None, None
    return cpus[-1], cpus[0]


def _libc() -> Any:
    name = ctypes.util.find_library("c")
    return ctypes.CDLL(name, use_errno=True) if name else None


@dataclass
class Grant:
    """What :func:`claim` obtained, and how to undo it.

    Attributes
    ----------
    applied : dict
        ``"cpu"`` (the core), ``"sched_fifo"`` (the priority), ``"mlockall"`` (True) for each
        request the OS granted.
    fallbacks : list of str
        One line per request that was refused (also printed once on stderr).
    """

    applied: dict[str, Any] = field(default_factory=dict)
    fallbacks: list[str] = field(default_factory=list)
    _affinity: set[int] | None = None
    _policy: tuple[int, int] | None = None
    _locked: bool = False

    def restore(self) -> None:
        """Undo every granted request (idempotent)."""
        if self._locked:
            libc = _libc()
            if libc is not None:
                libc.munlockall()
            self._locked = False
        if self._policy is not None:
            try:
                os.sched_setscheduler(0, self._policy[0], os.sched_param(self._policy[1]))
            except (AttributeError, OSError) as exc:  # pragma: no cover - it was allowed a moment ago
                _say_once(f"real time: could not restore the scheduling policy {self._policy}: {exc}")
            self._policy = None
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except (AttributeError, OSError) as exc:  # pragma: no cover
                _say_once(f"real time: could not restore the CPU affinity {sorted(self._affinity)}: {exc}")
            self._affinity = None

    def to_dict(self) -> dict[str, Any]:
        return {"applied": dict(self.applied), "fallbacks": list(self.fallbacks)}


def claim(cpu: int | None, fifo_priority: int | None = 50, lock_memory: bool = True, *,
          who: str = "loop") -> Grant:
    """Ask the OS for real-time treatment of the calling process; see the module docstring.

    Parameters
    ----------
    cpu : int or None
        Pin to this core (None: no pinning).
    fifo_priority : int or None
        SCHED_FIFO priority, 1 (lowest) to 99 (None: keep the normal policy).
    lock_memory : bool
        ``mlockall`` the process's memory.
    who : str
        Named in the fallback messages (``"loop"``, ``"cueing worker"``).

    Returns
    -------
    Grant
        Call :meth:`Grant.restore` when the run ends.
    """
    g = Grant()

    def refuse(what: str, why: Any) -> None:
        line = f"{who}: {what} not granted ({why}); running without it"
        g.fallbacks.append(line)
        _say_once(line)

    if cpu is not None:
        try:
            before = set(os.sched_getaffinity(0))
            os.sched_setaffinity(0, {int(cpu)})
            g._affinity = before
            g.applied["cpu"] = int(cpu)
        except (AttributeError, OSError, ValueError) as exc:
            refuse(f"pinning to core {cpu} (os.sched_setaffinity)", exc)
    if fifo_priority is not None:
        try:
            policy = os.sched_getscheduler(0)
            prio = os.sched_getparam(0).sched_priority
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(int(fifo_priority)))
            g._policy = (policy, prio)
            g.applied["sched_fifo"] = int(fifo_priority)
        except (AttributeError, OSError) as exc:
            refuse(f"SCHED_FIFO priority {fifo_priority} (os.sched_setscheduler)", exc)
    if lock_memory:
        libc = _libc()
        if libc is None or not hasattr(libc, "mlockall"):
            refuse("mlockall", "no libc mlockall on this platform")
        else:
            rc = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE | _MCL_ONFAULT)
            if rc != 0:                                  # kernels before 4.4 have no MCL_ONFAULT
                rc = libc.mlockall(_MCL_CURRENT | _MCL_FUTURE)
            if rc == 0:
                g._locked = True
                g.applied["mlockall"] = True
            else:
                refuse("mlockall", os.strerror(ctypes.get_errno()))
    return g


# ---------------------------------------------------------------------- the real-time clock

class RealTimeOverrun(HilError):
    """A tick started later than its deadline plus slack under the ``"stop"`` overrun policy."""


@dataclass
class ClockStats:
    """Pacing statistics of one run.

    Attributes
    ----------
    kind : str
        ``"as_fast_as_possible"`` or ``"real_time"``.
    policy : str
        Overrun policy (``""`` for as-fast-as-possible).
    overruns : int
        Ticks that started later than deadline + slack.
    overrun_ticks : list of int
        The first 100 overrun ticks.
    overrun_causes : dict of str to int
        Why each overrun tick started late (they add up to ``overruns``): ``"os_wakeup"`` (the
        loop was waiting in time and the OS woke it late), ``"loop_work"`` (the previous tick's
        own work took longer than one period; ``overrun_blocks`` says whose), ``"catch_up"`` (still
        behind after an earlier late tick, ``"continue"`` policy).
    overrun_blocks : dict of str to int
        For the ``"loop_work"`` overruns: the costliest block of the tick that ran over
        (``"cueing"`` is a cueing step late in the loop's own thread; ``"observers"``: the
        observers together, e.g. the trace recorder writing a chunk).
    jitter_p50_us, jitter_p99_us, jitter_p999_us, jitter_max_us : float
        Lateness of tick starts behind their deadlines, µs (NaN when not paced).
    wait_s : float
        Time spent sleeping/spinning to deadlines, s.
    process : dict
        The real-time treatment the OS granted the loop (:meth:`hil.cosim.realtime.Grant.to_dict`).
    steal_s : dict
        Time the hypervisor took from the virtual CPUs during the run, s (``/proc/stat``'s steal,
        :func:`hil.cosim.realtime.cpu_steal_s`): ``"loop_cpu"`` from the loop's core (when it is
        pinned), ``"all"`` from all cores together; empty where the OS does not report it.
    """

    kind: str = "as_fast_as_possible"
    policy: str = ""
    overruns: int = 0
    overrun_ticks: list[int] = field(default_factory=list)
    overrun_causes: dict[str, int] = field(default_factory=dict)
    overrun_blocks: dict[str, int] = field(default_factory=dict)
    jitter_p50_us: float = math.nan
    jitter_p99_us: float = math.nan
    jitter_p999_us: float = math.nan
    jitter_max_us: float = math.nan
    wait_s: float = 0.0
    process: dict = field(default_factory=dict)
    steal_s: dict = field(default_factory=dict)


class RealTime:
    """Real-time pacing to absolute deadlines ``t_start + (tick - tick_start)*dt_s``.

    Before each tick the clock sleeps until ``spin_s`` before the deadline, then spins on
    ``time.perf_counter`` (sleep alone is 6-11 µs late on average; sleep-then-spin ≈ 0).
    A tick that starts more than ``slack_s`` after its deadline is an *overrun*; its cause is
    counted (:attr:`ClockStats.overrun_causes`).

    Garbage collection: with ``gc_off`` the clock collects once, then ``gc.freeze()`` moves every
    object made during set-up into the permanent generation, and ``gc.disable()`` keeps the
    collector from running during the run (a full collection of a bench is milliseconds). The
    loop makes almost no reference cycles (plain lists of floats, reused), so memory stays flat;
    ``finish`` unfreezes and re-enables the collector as it was.

    Parameters
    ----------
    slack_s : float
        Lateness tolerated before a tick counts as an overrun, s (default 0.5 ms).
    overrun : {"continue", "skip", "stop"}
        ``"continue"``: keep the schedule; the following ticks run back to back until caught up.
        ``"skip"``: drop the lost time, re-anchoring the schedule at the late tick.
        ``"stop"``: end the run as ``"failed"`` (:class:`RealTimeOverrun`) before the late tick.
    spin_s : float
        Spin for the last ``spin_s`` before a deadline, s (default 0.2 ms).
    gc_off : bool
        ``gc.freeze()`` + ``gc.disable()`` during the run (restored after).
    cpu : int, optional
        Pin the loop's process to this core during the run (:func:`hil.cosim.realtime.claim`).
    fifo_priority : int, optional
        Ask for SCHED_FIFO at this priority during the run (None: the normal policy).
    lock_memory : bool
        ``mlockall`` during the run.
    on_start : callable, optional
        ``on_start(anchor_s)`` once the first deadline is fixed (``time.perf_counter`` seconds):
        what times frames against the run's wall clock (the CAN log) starts from here.
    """

    paced = True

    def __init__(self, slack_s: float = 0.0005, overrun: str = "continue", spin_s: float = 0.0002,
                 gc_off: bool = True, *, cpu: int | None = None, fifo_priority: int | None = None,
                 lock_memory: bool = False, on_start: Callable[[float], Any] | None = None):
        if overrun not in ("continue", "skip", "stop"):
            raise ConfigError(f"expected 'continue', 'skip' or 'stop', found {overrun!r}", key="overrun")
        if not (slack_s >= 0.0 and math.isfinite(slack_s)):
            raise ConfigError(f"expected a finite value >= 0 s, found {slack_s!r}", key="slack_s")
        if not (spin_s >= 0.0 and math.isfinite(spin_s)):
            raise ConfigError(f"expected a finite value >= 0 s, found {spin_s!r}", key="spin_s")
        self.slack_s = slack_s
        self.overrun = overrun
        self.spin_s = spin_s
        self.gc_off = gc_off
        self.cpu, self.fifo_priority, self.lock_memory = cpu, fifo_priority, lock_memory
        self.on_start = on_start
        self._gc_was_enabled = True
        self._grant = None

    def start(self, tick: int, dt_s: float) -> None:
        self._dt = dt_s
        self._anchor_tick = tick
        self._late_ns: list[int] = []
        self._overruns = 0
        self._overrun_ticks: list[int] = []
        self._causes = {"os_wakeup": 0, "loop_work": 0, "catch_up": 0}
        self._wait_ns = 0
        if self.cpu is not None or self.fifo_priority is not None or self.lock_memory:
            self._grant = claim(self.cpu, self.fifo_priority, self.lock_memory, who="1 kHz loop")
        self._steal0 = {"loop_cpu": cpu_steal_s(self.cpu) if self.cpu is not None else None, "all": cpu_steal_s()}
        if self.gc_off:
            self._gc_was_enabled = gc.isenabled()
            gc.collect()
            gc.freeze()
            gc.disable()
        #: The start tick's deadline, ``time.perf_counter_ns`` (the master's wall time starts here).
        self.anchor_ns = time.perf_counter_ns()
        self._anchor = self.anchor_ns * 1e-9
        self._work_from = self._anchor             # when the previous tick's work began
        if self.on_start is not None:
            self.on_start(self._anchor)

    def wait(self, tick: int) -> bool:
        """Sleep-then-spin to the deadline of ``tick``; True for a ``"loop_work"`` overrun."""
        pc = time.perf_counter
        deadline = self._anchor + (tick - self._anchor_tick) * self._dt
        now = t_enter = pc()
        if now < deadline:
            remaining = deadline - now
            if remaining > self.spin_s:
                time.sleep(remaining - self.spin_s)
            while True:
                now = pc()
                if now >= deadline:
                    break
            self._wait_ns += int((now - t_enter) * 1e9)
        late = now - deadline
        self._late_ns.append(int(late * 1e9))
        work_from, self._work_from = self._work_from, now
        over_budget = False
        if late > self.slack_s:
            self._overruns += 1
            if len(self._overrun_ticks) < 100:
                self._overrun_ticks.append(tick)
            if t_enter < deadline:
                self._causes["os_wakeup"] += 1
            elif t_enter - work_from > self._dt:
                self._causes["loop_work"] += 1
                over_budget = True
            else:
                self._causes["catch_up"] += 1
            if self.overrun == "skip":
                self._anchor = now
                self._anchor_tick = tick
            elif self.overrun == "stop":
                raise RealTimeOverrun(f"real-time overrun at tick {tick}: started {late * 1e3:.3f} ms "
                                      f"after its deadline (slack {self.slack_s * 1e3:.3f} ms)")
        return over_budget

    def finish(self) -> ClockStats:
        if self.gc_off:
            gc.unfreeze()
            if self._gc_was_enabled:
                gc.enable()
        process: dict = {}
        if self._grant is not None:
            process = self._grant.to_dict()
            self._grant.restore()
            self._grant = None
        steal = {}
        for key, before in self._steal0.items():
            after = cpu_steal_s(self.cpu) if key == "loop_cpu" else cpu_steal_s()
            if before is not None and after is not None:
                steal[key] = after - before
        stats = ClockStats(kind="real_time", policy=self.overrun, overruns=self._overruns,
                           overrun_ticks=list(self._overrun_ticks), overrun_causes=dict(self._causes),
                           wait_s=self._wait_ns * 1e-9, process=process, steal_s=steal)
        if self._late_ns:
            import numpy as np
            late_us = np.asarray(self._late_ns, dtype=float) * 1e-3
            stats.jitter_p50_us = float(np.percentile(late_us, 50))
            stats.jitter_p99_us = float(np.percentile(late_us, 99))
            stats.jitter_p999_us = float(np.percentile(late_us, 99.9))
            stats.jitter_max_us = float(late_us.max())
        return stats
