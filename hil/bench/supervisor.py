"""The safety supervisor: FMU Discard handling and the safe stop, testable without a bench.

Two jobs, both independent of what the blocks compute:

* :meth:`SafetySupervisor.step_fmu` steps an FMU and handles ``Discard``: roll back to the FMU state
  taken before the step (when ``[run] fmu_snapshots`` is on, or when the Discard says the step was
  not taken) and retry once as two half steps; a second Discard, an ``Error`` or a Discard that
  cannot be rolled back propagates (the run then ends, parked). Never retried forever.
* the **safe stop**: once the vehicle side is gone (its FMU failed, the cueing failed repeatedly),
  :meth:`begin_safe_stop` freezes the setpoint stream where it is and queues a ``park`` command;
  :meth:`watch` ends the run once the node reports ``parked``, or after
  :attr:`SAFE_STOP_TIMEOUT_S` with the node's state in the reason.

A platform on the far side of the bus that falls silent (:meth:`feedback_lost`) ends the run
``failed`` at once: nothing it could report would be heard.

>>> from hil.bench.state import BenchState
>>> sup = SafetySupervisor(BenchState())
>>> sup.begin_safe_stop(5, 0.005, "vehicle FMU failed")
>>> sup.state.commands, sup.stopping
(['park'], True)
"""

from __future__ import annotations

from typing import Any, Callable

from hil.bench.state import BenchState
from hil.errors import FmuStepError


def is_discard(exc: BaseException) -> bool:
    """An FMU ``Discard`` (the slave's FmuStepError says so, or an injected one)."""
    return bool(getattr(exc, "discard", False)) or "discard" in str(exc).lower()


class SafetySupervisor:
    """FMU retries and the safe stop of one run.

    Parameters
    ----------
    state : BenchState
        The bench state (the safe stop freezes its setpoint stream and queues ``park``).
    snapshots : bool
        Take an FMU state before every step so that any Discard can be rolled back.
    """

    #: After a vehicle-side failure: longest wait for the node to report parked, s (sim time).
    SAFE_STOP_TIMEOUT_S = 5.0

    def __init__(self, state: BenchState, *, snapshots: bool = False):
        self.state = state
        self.snapshots = bool(snapshots)
        self.fmu_retries: dict[str, int] = {"vehicle": 0, "platform": 0}
        self.safe_stop: dict[str, Any] | None = None
        #: ``request_stop(reason, failed=True)`` of the running execution (set by the bench).
        self.request_stop: Callable[..., None] | None = None

    @property
    def stopping(self) -> bool:
        """A safe stop is under way (the vehicle side and the cueing no longer step)."""
        return self.safe_stop is not None

    def step_fmu(self, slave, name: str, t_s: float, h: float) -> None:
        """``slave.do_step(t_s, h)`` with the Discard policy of the module docstring."""
        snap = slave.get_state() if self.snapshots and slave.can_get_set_state else None
        try:
            try:
                slave.do_step(t_s, h)
            except FmuStepError as exc:
                if not is_discard(exc):
                    raise
                taken = getattr(exc, "step_taken", True)
                if snap is None and taken:
                    raise                   # no snapshot to roll back to: the run ends
                self.fmu_retries[name] = self.fmu_retries.get(name, 0) + 1
                if snap is not None:
                    slave.set_state(snap)
                try:
                    slave.do_step(t_s, h / 2)
                    slave.do_step(t_s + h / 2, h / 2)
                except FmuStepError as again:
                    if is_discard(again):
                        raise FmuStepError(f"{name}: Discard again in the retry (two half steps) from "
                                           f"t = {t_s!r} s") from None
                    raise
        finally:
            if snap is not None:
                slave.free_state(snap)

    def begin_safe_stop(self, tick: int, t_s: float, reason: str) -> None:
        """The vehicle side is gone: hold the setpoint where it is, command park (once)."""
        if self.safe_stop is not None:
            return
        self.safe_stop = {"tick": tick, "t_s": t_s, "reason": reason}
        self.state.freeze(tick)
        self.state.commands.append("park")

    def operator_stop(self, command: str, tick: int, t_s: float) -> None:
        """An operator's Park or E-stop (the live console): the same stop, commanded by a person.

        The setpoint stream freezes, the command goes to the node as its ``Command`` frame, and the
        run ends (``completed``) once the node reports ``parked`` (after an E-stop: ``fault``, the
        node's latched e-stop state, or ``parked``)."""
        if self.safe_stop is not None:
            self.state.commands.append(command)     # e.g. an E-stop during a park: sent all the same
            return
        self.safe_stop = {"tick": tick, "t_s": t_s, "reason": f"operator {command} from the live console",
                          "operator": command}
        self.state.freeze(tick)
        self.state.commands.append(command)

    def feedback_lost(self, reason: str) -> None:
        """The platform on the far side of the bus fell silent (:class:`~hil.bench.blocks.RemotePlatformBlock`
        sent park and e-stop): the run ends ``failed`` after this tick with ``reason``. No safe
        stop waits for ``parked``: nothing more will be heard from the platform."""
        if self.request_stop is not None:
            self.request_stop(reason, failed=True)

    def watch(self, t_s: float, node_state: str) -> None:
        """During a safe stop: end the run once parked, or after the timeout."""
        stop = self.safe_stop
        if stop is None or self.request_stop is None:
            return
        operator = stop.get("operator")
        if node_state == "parked" or (operator == "estop" and node_state == "fault"):
            self.request_stop(f"{stop['reason']}; platform {node_state} at t = {t_s:.3f} s",
                              failed=operator is None)
        elif t_s - stop["t_s"] > self.SAFE_STOP_TIMEOUT_S:
            self.request_stop(f"{stop['reason']}; the platform did NOT report parked within "
                              f"{self.SAFE_STOP_TIMEOUT_S} s (node state {node_state})", failed=True)
