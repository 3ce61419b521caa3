"""The bench side of the live console (``hil run --live``): an observer that feeds it.

Per tick the observer costs one comparison and one inbox check; it then

* hands the console's snapshot (:class:`hil.live.snapshot.FeltSnapshot`) every trace row as it is
  recorded (a row copy; the snapshot's reader, the page's thread, computes the felt signals);
* updates the status the page shows (node state and faults, CAN counters, real-time factor,
  deadline misses) ten times per simulated second;
* hands operator requests (Park, E-stop) from the page's inbox to the safety supervisor
  (:meth:`~hil.bench.supervisor.SafetySupervisor.operator_stop`): the setpoint stream freezes, the
  link block sends the request as the DBC's ``Command`` frame on the bus at the next tick, exactly
  as an operator console on a real bus would, and the run ends once the node has parked. Every
  request is listed in ``summary.json`` (``operator_commands``).
"""

from __future__ import annotations

import sys
import time

from hil.analysis.recording import TraceRecorder
from hil.cosim.master import Observer
from hil.signals import NODE_STATES

#: While a live console runs beside the loop, the interpreter asks a thread holding the GIL to
#: release it after this long (default 5 ms): the page's thread cannot hold the loop up for more.
LIVE_SWITCH_INTERVAL_S = 0.0002


class LiveObserver(Observer):
    """Feeds a :class:`~hil.live.snapshot.LiveSnapshot` and drains a :class:`~hil.live.snapshot.CommandInbox`."""

    def __init__(self, parts, recorder: TraceRecorder, snapshot, inbox, status_every_ticks: int = 100):
        self.parts, self.recorder, self.snapshot, self.inbox = parts, recorder, snapshot, inbox
        self.every = int(status_every_ticks)
        self.commands: list[dict] = []
        self._sent = 0
        self._wall0 = time.perf_counter()
        self._switch = None

    def _push(self) -> None:
        rec = self.recorder
        n = rec.rows
        if n > self._sent:
            data, record = rec.data, self.snapshot.record
            for k in range(self._sent, n):
                record(data[k])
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
        self._switch = sys.getswitchinterval()
        sys.setswitchinterval(LIVE_SWITCH_INTERVAL_S)
        self._push()

    def step_complete(self, tick: int, t_s: float) -> None:
        if self.recorder.rows > self._sent:
            self._push()
        if self.inbox:
            for cmd in self.inbox.drain():
                self.parts.supervisor.operator_stop(cmd, tick, t_s)
                self.commands.append({"command": cmd, "t_s": t_s})
        if tick % self.every == 0:
            self._status(t_s)

    def run_finished(self, status: str, reason: str) -> None:
        if self._switch is not None:
            sys.setswitchinterval(self._switch)
        self._push()
        self.snapshot.set_status(run_status=status, reason=reason)
        self.snapshot.finished = True
