"""Stop signals: SIGINT (Ctrl-C), SIGTERM and SIGHUP end a run the same way.

A process that runs a bench (``hil run``) calls :func:`install` once, in its main thread (or runs
inside :func:`handled`); from then on each of the three signals is handled by what the process is
doing when it arrives:

* **the loop runs** (inside :func:`stopping`, given the execution's
  :meth:`~hil.cosim.master.Execution.interrupt`): the first signal asks the execution to end after
  the tick under way, ``"interrupted"``, with the signal in the reason; no exception lands in the
  middle of a tick, so every completed tick is in the trace, the CAN log and the summary. A second
  signal raises :class:`StopSignal` at once (a tick that blocks on a bus or a worker), which the
  master also ends as ``"interrupted"``;
* **set-up** (inside :func:`raising`, and anywhere outside the sections below): :class:`StopSignal`
  is raised where the signal lands, as Python raises ``KeyboardInterrupt`` for Ctrl-C;
* **the run writes its outputs** (inside :func:`deferred`): the signal is recorded and the
  section goes on, so trace, CAN log, ``timing.csv`` and ``summary.json`` are complete. A signal
  recorded there acts when the next :func:`raising` or :func:`stopping` section opens (a signal
  between two sections is never lost).

:func:`received` gives the first signal's number: the command line exits with ``128 + N`` for a run
it ended (130 Ctrl-C, 129 SIGHUP, 143 SIGTERM). Without :func:`install` (a library, a test) nothing
changes: SIGINT raises ``KeyboardInterrupt`` as ever and the sections only switch a flag.

>>> StopSignal(15).signum, str(StopSignal(15)), signal_name(2)
(15, 'SIGTERM', 'SIGINT (Ctrl-C)')
"""

from __future__ import annotations

import signal
import threading
from contextlib import contextmanager
from typing import Callable, Iterator

__all__ = ["STOP_SIGNALS", "StopSignal", "signal_name", "describe", "install", "handled", "received", "raising",
           "stopping", "deferred"]

#: The signals that end a run: Ctrl-C, a service manager's stop, a closed terminal.
STOP_SIGNALS: tuple[int, ...] = tuple(int(s) for s in (getattr(signal, n, None) for n in ("SIGINT", "SIGTERM", "SIGHUP"))
                                      if s is not None)


class StopSignal(KeyboardInterrupt):
    """A stop signal raised in the main thread; a ``KeyboardInterrupt``, so every path that ends a
    run on Ctrl-C ends it on SIGTERM and SIGHUP too."""

    def __init__(self, signum: int):
        self.signum = int(signum)
        super().__init__(signal_name(self.signum))


def signal_name(signum: int) -> str:
    """``"SIGTERM"``, ``"SIGHUP"``, ``"SIGINT (Ctrl-C)"``."""
    try:
        name = signal.Signals(signum).name
    except ValueError:
        name = f"signal {signum}"
    return f"{name} (Ctrl-C)" if name == "SIGINT" else name


def describe(exc: BaseException) -> str:
    """The signal of a ``KeyboardInterrupt`` (a plain one is Ctrl-C's)."""
    return str(exc) if isinstance(exc, StopSignal) else "SIGINT (Ctrl-C)"


class _State:
    def __init__(self) -> None:
        self.installed = False
        self.mode = "raise"                          # "raise" | "stop" | "defer"
        self.target: Callable[[str], None] | None = None
        self.asked = False                           # the loop was asked to stop
        self.pending: int | None = None              # a signal recorded in a deferred section
        self.received: list[int] = []


_S = _State()


def _act(signum: int) -> None:
    if _S.mode == "stop" and not _S.asked and _S.target is not None:
        _S.asked = True
        _S.target(f"interrupted by {signal_name(signum)}")
        return
    raise StopSignal(signum)


def _handle(signum: int, frame) -> None:  # noqa: ARG001 - the signal module's signature
    _S.received.append(int(signum))
    if _S.mode == "defer":
        if _S.pending is None:
            _S.pending = int(signum)
        return
    _act(int(signum))


def install(signals: tuple[int, ...] = STOP_SIGNALS) -> bool:
    """Handle ``signals`` as the module docstring says (main thread only; False elsewhere); no
    signal received yet."""
    if threading.current_thread() is not threading.main_thread():
        return False
    for s in signals:
        signal.signal(s, _handle)
    _S.installed = True
    _S.received, _S.pending = [], None
    return True


@contextmanager
def handled(signals: tuple[int, ...] = STOP_SIGNALS) -> Iterator[bool]:
    """:func:`install` for the section, the previous handlers back after it (a command called in
    a process that goes on, such as a test); yields whether the handlers were installed."""
    before = {s: signal.getsignal(s) for s in signals}
    ok = install(signals)
    try:
        yield ok
    finally:
        if ok:
            for s, h in before.items():
                signal.signal(s, h)
            _S.installed = False


def received() -> int | None:
    """The number of the first stop signal received since :func:`install`, or None."""
    return _S.received[0] if _S.received else None


@contextmanager
def _section(mode: str, target: Callable[[str], None] | None = None) -> Iterator[None]:
    prev = (_S.mode, _S.target, _S.asked)
    _S.mode, _S.target, _S.asked = mode, target, False
    try:
        if mode != "defer" and _S.pending is not None:
            signum, _S.pending = _S.pending, None
            _act(signum)                            # a signal of the gap before this section
        yield
    finally:
        if mode == "defer" and prev[0] == "defer":
            pass                                    # a nested deferral keeps its pending signal
        elif mode == "defer":
            _S.pending = None                       # recorded (received()), the section done
        _S.mode, _S.target, _S.asked = prev


def raising() -> "contextmanager":
    """A section where a stop signal raises :class:`StopSignal` (a run's set-up)."""
    return _section("raise")


def stopping(interrupt: Callable[[str], None]) -> "contextmanager":
    """A section where the first stop signal calls ``interrupt(reason)`` (a run's loop: the
    execution's :meth:`~hil.cosim.master.Execution.interrupt`) and a second one raises."""
    return _section("stop", interrupt)


def deferred() -> "contextmanager":
    """A section a stop signal does not break (a run writing its outputs): it is recorded, and
    acts in the next :func:`raising` or :func:`stopping` section opened inside this one."""
    return _section("defer")
