"""What the loop shares with the live page: a ring buffer of recorded rows, a few status values,
and an inbox of operator commands.

Threading contract (no lock on the loop's side):

* the loop (one writer thread) calls :meth:`LiveSnapshot.record` once per recorded row and
  :meth:`LiveSnapshot.set_status` when a status value changes; each is O(number of signals) with
  no allocation beyond the row copy into a preallocated block, and no lock;
* the page (another thread, ~10 Hz) calls :meth:`LiveSnapshot.read`, which copies the newest rows
  and discards any row the writer may have overwritten during the copy (a sequence-count check,
  as a seqlock), so it never returns a torn row;
* the operator's buttons call :meth:`CommandInbox.request` from the page's thread; the loop calls
  :meth:`CommandInbox.drain` (a ``collections.deque``, whose append and popleft are thread-safe)
  and sends each request as the DBC's ``Command`` frame through its own sender.
"""

from __future__ import annotations

import collections
import logging
import time
from typing import Any, Iterable, Sequence

import numpy as np

from hil.errors import HilError

__all__ = ["LiveSnapshot", "CommandInbox", "OPERATOR_COMMANDS"]

log = logging.getLogger("hil.live")

#: Requests the console may send (a subset of the DBC's ``Command.Request`` values).
OPERATOR_COMMANDS = ("park", "estop")


class LiveError(HilError):
    """Bad use of the live console (names the argument and the expected value)."""


class LiveSnapshot:
    """Ring buffer of the last ``capacity`` recorded rows plus status values.

    Parameters
    ----------
    names : sequence of str
        Column names of a row, ``names[0] == "time_s"`` (the trace recorder's columns).
    capacity : int
        Rows kept (at a 100 Hz record rate, 2048 rows are 20 s).
    units : sequence of str, optional
        Units of the columns, for the page's labels.
    """

    def __init__(self, names: Sequence[str], capacity: int = 2048, units: Sequence[str] | None = None):
        names = list(names)
        if not names or names[0] != "time_s":
            raise LiveError(f"names: expected the first column 'time_s', found {names[:1]!r}")
        if isinstance(capacity, bool) or not isinstance(capacity, int) or capacity < 2:
            raise LiveError(f"capacity: expected an integer >= 2, found {capacity!r}")
        self.names = names
        self.units = list(units) if units is not None else [""] * len(names)
        self.index = {n: k for k, n in enumerate(names)}
        self.capacity = capacity
        self._block = np.zeros((capacity, len(names)))
        #: Rows written so far (the writer bumps it after the row is complete).
        self.count = 0
        #: Status values the page shows (node state, faults, CAN counters, real-time factor ...).
        self.status: dict[str, Any] = {}
        self.finished = False

    # -- the loop's side
    def record(self, row: Sequence[float] | np.ndarray) -> None:
        """Store one row (``len(names)`` floats, time first). O(row) copy, no lock, no allocation."""
        self._block[self.count % self.capacity] = row
        self.count += 1

    def set_status(self, **values: Any) -> None:
        """Update status values (``node_state="engaged"``, ``frames_sent=1234``, ...)."""
        self.status.update(values)

    # -- the page's side
    def read(self, max_rows: int | None = None) -> np.ndarray:
        """The newest rows, oldest first (a copy; at most ``max_rows``, default all kept)."""
        n1 = self.count
        k = min(n1, self.capacity, max_rows or self.capacity)
        if k == 0:
            return np.empty((0, len(self.names)))
        idx = np.arange(n1 - k, n1) % self.capacity
        rows = self._block[idx]                 # fancy indexing copies
        n2 = self.count
        # the writer may have overwritten (or be writing) the slots of rows <= n2 - capacity
        lost = max(0, n2 - self.capacity - (n1 - k) + 1)
        return rows[lost:] if lost < k else np.empty((0, len(self.names)))

    def latest(self) -> np.ndarray | None:
        """The newest complete row, or None before the first."""
        rows = self.read(1)
        return rows[-1] if len(rows) else None


class CommandInbox:
    """Operator requests from the page to the loop; every request is logged.

    The page thread calls :meth:`request`; the loop calls :meth:`drain` (cheap when empty:
    ``if inbox:`` is one length check) and sends each request as a ``Command`` frame.
    """

    def __init__(self, allowed: Iterable[str] = OPERATOR_COMMANDS):
        self.allowed = tuple(allowed)
        self._queue: collections.deque[str] = collections.deque()
        #: (wall time s, request) of every request accepted, oldest first.
        self.history: list[tuple[float, str]] = []

    def request(self, kind: str) -> None:
        """Queue ``"park"`` or ``"estop"`` (:class:`LiveError` for anything else)."""
        if kind not in self.allowed:
            raise LiveError(f"request: expected one of {', '.join(self.allowed)}, found {kind!r}")
        self.history.append((time.time(), kind))
        self._queue.append(kind)
        log.warning("operator console: %s requested", kind)

    def drain(self) -> list[str]:
        """Requests queued since the last drain, oldest first."""
        out = []
        q = self._queue
        while q:
            out.append(q.popleft())
        return out

    def __bool__(self) -> bool:
        return bool(self._queue)

    def __len__(self) -> int:
        return len(self._queue)
