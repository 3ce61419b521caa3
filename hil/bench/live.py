"""The bench side of the live console (``hil run --live``): an observer that feeds it.

Per tick the observer costs one comparison and one inbox check; it then

* hands the console's snapshot (:class:`hil.live.snapshot.LiveSnapshot`) every trace row once the
  recorder has written it (the felt columns are filled then; in live mode the recorder writes
  every 10 rows, so the page lags the loop by at most 0.1 s of sim time);
* updates the status the page shows (node state and faults, CAN counters, real-time factor,
  deadline misses) ten times per simulated second;
* hands operator requests (Park, E-stop) from the page's inbox to the safety supervisor
  (:meth:`~hil.bench.supervisor.SafetySupervisor.operator_stop`): the setpoint stream freezes, the
  link block sends the request as the DBC's ``Command`` frame on the bus at the next tick, exactly
  as an operator console on a real bus would, and the run ends once the node has parked. Every
  request is listed in ``summary.json`` (``operator_commands``).
"""

from __future__ import annotations

import time

from hil.analysis.recording import TraceRecorder
from hil.cosim.master import Observer
from hil.signals import NODE_STATES

#: Trace rows between two writes of the recorder in live mode.
LIVE_FLUSH_ROWS = 10


class LiveObserver(Observer):
    """Feeds a :class:`~hil.live.snapshot.LiveSnapshot` and drains a :class:`~hil.live.snapshot.CommandInbox`."""

    def __init__(self, parts, recorder: TraceRecorder, snapshot, inbox, status_every_ticks: int = 100):
        self.parts, self.recorder, self.snapshot, self.inbox = parts, recorder, snapshot, inbox
        self.every = int(status_every_ticks)
        self.commands: list[dict] = []
        self._sent = 0
        self._wall0 = time.perf_counter()

    def _push(self) -> None:
        rec = self.recorder
        n = rec.written
        if n > self._sent:
            record = self.snapshot.record
            for row in rec.data[self._sent:n]:
                record(row)
            self._sent = n

    def _status(self, t_s: float) -> None:
        p = self.parts
        link = p.bench_link.stats
        node = p.node.status() if not p.remote else None
        cue = p.cueing_block
        self.snapshot.set_status(
            node_state=NODE_STATES[p.state.node_state],
            faults=[f for f, _t in node.fault_log] if node is not None else [],
            frames_sent=link.frames_sent, frames_rejected=sum(node.frames_rejected.values()) if node else 0,
            bus_load=link.bus_load(max(t_s, p.dt_s)),
            realtime_factor=t_s / max(time.perf_counter() - self._wall0, 1e-9),
            deadline_misses=cue.deadline_misses, operator_commands=len(self.commands))

    def run_started(self, tick: int, t_s: float) -> None:
        self._wall0 = time.perf_counter()

    def step_complete(self, tick: int, t_s: float) -> None:
        if self.recorder.written > self._sent:
            self._push()
        if self.inbox:
            for cmd in self.inbox.drain():
                self.parts.supervisor.operator_stop(cmd, tick, t_s)
                self.commands.append({"command": cmd, "t_s": t_s})
        if tick % self.every == 0:
            self._status(t_s)

    def run_finished(self, status: str, reason: str) -> None:
        self._push()
        self.snapshot.set_status(run_status=status, reason=reason)
        self.snapshot.finished = True
