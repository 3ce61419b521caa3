"""Real-time set-up of one OS process: CPU pinning, SCHED_FIFO and locked memory, restored after.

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
import os
import sys
from dataclasses import dataclass, field
from typing import Any

__all__ = ["Grant", "claim", "cpu_steal_s", "split_cores"]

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
            except (AttributeError, OSError):  # pragma: no cover - it was allowed a moment ago
                pass
            self._policy = None
        if self._affinity is not None:
            try:
                os.sched_setaffinity(0, self._affinity)
            except (AttributeError, OSError):  # pragma: no cover
                pass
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
