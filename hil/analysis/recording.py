"""Signal traces: the :class:`TraceRecorder` observer writes a CSV; :func:`read_trace` reads it back.

File convention (one header row, units in a JSON sidecar)::

    trace.csv           time_s,speed_mps,roll_rad        <- one header row of names
                        0.0,0.0,0.0                      <- one row per recorded step, floats as repr()
                        0.01,0.12,-0.0003
    trace.units.json    {"time_s": "s", "speed_mps": "m/s", "roll_rad": "rad"}   <- same order

``time_s`` is always the first column. Floats are written with ``repr`` (shortest round-trip), so
a value reads back bit-identical and two identical runs give byte-identical files. The CSV reads
directly with ``numpy.genfromtxt(path, delimiter=",", names=True)`` or ``pandas.read_csv(path)``;
the sidecar with ``json.load``. Non-finite values are written as ``nan``/``inf``/``-inf``.

Rows are recorded at ``t0 + m*period_ticks*dt`` (the observer sees ``t_{k+1}`` after tick ``k`` and
records when ``k+1`` is a multiple of ``period_ticks``), plus the initial row at the run's start
time. Rows go into a preallocated numpy block in the loop and to the file every ``flush_every``
rows and at the end of the run, whatever ended it, so an interrupted or failed run leaves a
readable trace up to its last completed step.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from hil.config.files import read_text
from hil.errors import ConfigError, HilError
from hil.cosim.master import Observer
from hil.trace_schema import TIME, unit as column_unit

__all__ = ["TraceError", "TraceExistsError", "TraceRecorder", "read_trace", "units_path"]


class TraceError(HilError):
    """A trace file cannot be written or read (the message names the file)."""


class TraceExistsError(TraceError, FileExistsError):
    """The trace file exists already and ``overwrite`` was not given."""


def units_path(path: str | os.PathLike) -> Path:
    """The units sidecar of a trace: ``trace.csv`` -> ``trace.units.json``."""
    p = Path(path)
    return p.with_name(p.stem + ".units.json")


def _check_name(name: Any, what: str) -> str:
    if not isinstance(name, str) or not name or any(c in name for c in ',"\r\n') or name != name.strip():
        raise TraceError(f"{what}: expected a non-empty name without commas, quotes, newlines or "
                         f"surrounding spaces, found {name!r}")
    return name


class TraceRecorder(Observer):
    """Observer that records signals into a preallocated numpy block and writes it as a CSV trace.

    Each recorded row is copied into the next row of one float64 block (one slice assignment per
    signal group, no formatting in the loop); completed rows go to the CSV every ``flush_every``
    rows and at the end of the run, whatever ended it.

    Parameters
    ----------
    path : str or PathLike
        The CSV file to write (its folder must exist).
    signals : sequence of (name, unit, getter) or (names, units, getter)
        A single signal: ``getter() -> float``. A group: ``names`` and ``units`` sequences of the
        same length and ``getter() -> sequence of float`` of that length (one call per row for
        the whole group, e.g. a state vector or a slice of one). Units are non-empty strings
        (``"1"`` if dimensionless); names are unique and not ``time_s``.
    period_ticks : int
        Record every ``period_ticks`` base steps (1 = every tick).
    overwrite : bool
        Replace existing files; otherwise an existing trace raises :class:`TraceExistsError`.
    flush_every : int
        Write completed rows to the file every this many rows (and always at the end of a run).
    record_initial : bool
        Record a row at the start time of the first run.
    capacity : int
        Rows to preallocate (the block doubles when a run records more).
    derive : callable, optional
        ``derive(block, start, stop)``: fills columns of rows ``start:stop`` of the block in
        place just before they are written (for signals computed from recorded ones, such as
        the felt signals of the bench: a vectorised pass per chunk, not per tick). Its columns
        are recorded as 0.0 by the getters in the loop.

    Attributes
    ----------
    names, units : list of str
        Column names and units, ``time_s`` first.
    rows : int
        Rows recorded.
    """

    def __init__(self, path: str | os.PathLike, signals: Sequence[tuple], period_ticks: int = 1, *,
                 overwrite: bool = False, flush_every: int = 1000, record_initial: bool = True,
                 capacity: int = 1024, derive: Callable[[np.ndarray, int, int], None] | None = None):
        self.path = Path(path)
        self.units_path = units_path(self.path)
        for key, v, lo in (("period_ticks", period_ticks, 1), ("flush_every", flush_every, 1),
                           ("capacity", capacity, 1)):
            if isinstance(v, bool) or not isinstance(v, int) or v < lo:
                raise TraceError(f"{self.path}: {key}: expected an integer >= {lo}, found {v!r}")
        names, units = [TIME], [column_unit(TIME)]
        segments: list[tuple[int, int, Callable, bool]] = []
        for i, sig in enumerate(signals):
            try:
                name, unit, getter = sig
            except (TypeError, ValueError):
                raise TraceError(f"{self.path}: signal {i}: expected (name, unit, getter), found {sig!r}") from None
            group = not isinstance(name, str)
            gnames = list(name) if group else [name]
            gunits = list(unit) if group and not isinstance(unit, str) else [unit] * len(gnames)
            if len(gunits) != len(gnames):
                raise TraceError(f"{self.path}: signal group {i}: {len(gnames)} names but {len(gunits)} units")
            for nm, un in zip(gnames, gunits):
                nm = _check_name(nm, f"{self.path}: signal {i}")
                if nm in names:
                    raise TraceError(f"{self.path}: signal {i}: duplicate name {nm!r}")
                if not isinstance(un, str) or not un.strip():
                    raise TraceError(f"{self.path}: signal {nm!r}: expected a unit string ('1' if "
                                     f"dimensionless), found {un!r}")
                names.append(nm)
                units.append(un)
            if not callable(getter):
                raise TraceError(f"{self.path}: signal {gnames[0]!r}: getter is not callable: {getter!r}")
            segments.append((len(names) - len(gnames), len(names), getter, group))
        self.names = names
        self.units = units
        self._segments = segments
        self.period_ticks = period_ticks
        self.overwrite = overwrite
        self.flush_every = flush_every
        self.record_initial = record_initial
        self._derive = derive
        self._block = np.zeros((capacity, len(names)))
        self.rows = 0
        self._written = 0
        self._fh = None
        self._opened = False
        #: Bytes of the file up to its last complete row; a write that fails cuts the file back to it.
        self._complete_bytes = 0
        #: Why the file could not be written (then it holds the rows up to ``written``), else None.
        self.write_error: str | None = None
        if not overwrite:
            self._refuse_existing()

    def commit_memory(self) -> None:
        """Write every page of the preallocated block now, so no first write into a fresh page
        falls inside a tick: numpy asks for transparent huge pages for large arrays, and the
        kernel zeroes a 2 MiB page at the first write into it, over 1 ms inside the tick that
        does it (every ~35 s of a 75-column trace at 100 Hz; a real-time run calls this)."""
        self._block.fill(0.0)

    @property
    def written(self) -> int:
        """Rows written to the file so far (their derived columns are filled)."""
        return self._written

    @property
    def data(self) -> np.ndarray:
        """The recorded rows, (rows, columns) (derived columns filled up to the last write)."""
        return self._block[:self.rows]

    def _refuse_existing(self) -> None:
        for p in (self.path, self.units_path):
            if p.exists():
                raise TraceExistsError(f"{p}: exists already; choose another run folder or pass overwrite=True")

    def _open(self) -> None:
        if not self.overwrite:
            self._refuse_existing()
        mode = "w" if self.overwrite else "x"
        try:
            self._fh = open(self.path, mode + "b", buffering=0)
            with open(self.units_path, mode, encoding="utf-8") as fu:
                json.dump(dict(zip(self.names, self.units)), fu, indent=1, ensure_ascii=False)
                fu.write("\n")
        except FileExistsError:
            raise TraceExistsError(f"{self.path}: exists already; choose another run folder or pass "
                                   f"overwrite=True") from None
        except OSError as exc:
            raise TraceError(f"{self.path}: cannot write the trace: {exc.strerror or exc}") from None
        self._opened = True
        self._put((",".join(self.names) + "\n").encode("ascii"), rows=False)

    def _put(self, data: bytes, rows: bool = True) -> None:
        """Append whole lines ``data`` (rows, or the header) to the file. A write that fails (disk
        full, a device gone) cuts the file back to the last line it wrote whole, so the trace stays
        readable up to there (``written`` counts those rows), and raises :class:`TraceError` naming
        the file, the reason and how far it reaches (``write_error``)."""
        fh, view, done = self._fh, memoryview(data), 0
        try:
            while done < len(data):
                done += fh.write(view[done:])
        except OSError as exc:
            keep = data.rfind(b"\n", 0, done) + 1
            try:
                os.ftruncate(fh.fileno(), self._complete_bytes + keep)
            except OSError:
                pass
            fh.close()
            self._fh = None
            if rows:
                self._written += data.count(b"\n", 0, keep)
            n = self._written
            held = (f"it holds its first {n} rows, to t = {self._block[n - 1, 0]:.3f} s" if n else
                    "it holds no rows")
            self.write_error = f"{self.path}: cannot write the trace: {exc.strerror or exc}; {held}"
            raise TraceError(self.write_error) from None
        self._complete_bytes += len(data)

    def _record(self, t_s: float) -> None:
        k = self.rows
        if k == self._block.shape[0]:
            self._block = np.concatenate([self._block, np.zeros_like(self._block)])
        row = self._block[k]
        row[0] = t_s
        for a, b, get, group in self._segments:
            if group:
                row[a:b] = get()
            else:
                row[a] = get()
        self.rows = k + 1
        if self.rows - self._written >= self.flush_every:
            self.write()

    def write(self) -> None:
        """Write every recorded row not yet in the file (derived columns first)."""
        a, b = self._written, self.rows
        if self._fh is None or b <= a:
            return
        if self._derive is not None:
            self._derive(self._block, a, b)
        self._put("".join(",".join(map(repr, r)) + "\n" for r in self._block[a:b].tolist()).encode("ascii"))
        self._written = b

    # -- observer interface
    def run_started(self, tick: int, t_s: float) -> None:
        """Open the files on the first run (append on later runs) and record the initial row."""
        if self._fh is None:
            first = not self._opened
            if first:
                self._open()
            elif self.write_error is None:
                try:
                    self._fh = open(self.path, "ab", buffering=0)
                    self._complete_bytes = os.fstat(self._fh.fileno()).st_size
                except OSError as exc:
                    raise TraceError(f"{self.path}: cannot write the trace: {exc.strerror or exc}") from None
            if first and self.record_initial and tick % self.period_ticks == 0:
                self._record(t_s)

    def step_complete(self, tick: int, t_s: float) -> None:
        if (tick + 1) % self.period_ticks == 0:
            self._record(t_s)

    def run_finished(self, status: str, reason: str) -> None:
        """Write the rest and close the file (a later run appends)."""
        self.close()

    def close(self) -> None:
        """Write the rows not yet in the file and close it. A write that fails here does not raise
        (the run's outputs still get written): the file ends at its last complete row and
        ``write_error`` says why."""
        if self._fh is not None:
            try:
                self.write()
            except TraceError:
                return              # (_put closed the file and kept the reason)
            finally:
                if self._fh is not None:
                    self._fh.close()
                    self._fh = None


def read_trace(path: str | os.PathLike) -> tuple[list[str], list[str], np.ndarray]:
    """Read a trace written by :class:`TraceRecorder` (UTF-8, a leading BOM dropped).

    The recorder ends every row with a newline, so a last line without one is a row it never
    finished (the process killed, the disk full mid-row): it is left out, and the trace is read up
    to its last complete row.

    Returns
    -------
    names : list of str
        Column names, ``names[0] == "time_s"``.
    units : list of str
        The unit of each column (from the sidecar).
    data : ndarray, shape (n_rows, n_columns), float64

    Raises
    ------
    TraceError
        The file or its sidecar is missing or unreadable, the header and the sidecar disagree, or a
        row has the wrong number of fields or a non-numeric value (file and line named).
    """
    path = Path(path)
    upath = units_path(path)
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise TraceError(f"{path}: trace file not found") from None
    except OSError as exc:
        raise TraceError(f"{path}: cannot read the trace: {exc.strerror or exc}") from None
    try:
        text = read_text(path, what="trace", max_bytes=size + (1 << 20))    # (any size; one read)
    except ConfigError as exc:        # (unreadable, not UTF-8: the byte and line named)
        raise TraceError(f"{path}: cannot read the trace: {exc.detail}") from None
    try:
        unit_map = json.loads(upath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TraceError(f"{upath}: units sidecar not found (expected next to {path.name})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as exc:
        raise TraceError(f"{upath}: cannot read the units sidecar: {exc}") from None
    if not isinstance(unit_map, dict):
        raise TraceError(f"{upath}: expected a JSON object name -> unit, found {type(unit_map).__name__}")
    lines = text.replace("\r\n", "\n").split("\n")        # (a copy saved with CRLF line ends reads the same)
    if lines and lines[-1] == "":
        lines.pop()
    elif len(lines) > 1:
        lines.pop()                   # a row the writer never finished (a crash, a full disk)
    if not lines:
        raise TraceError(f"{path}: empty file, expected a header row starting with {TIME!r}")
    names = lines[0].split(",")
    if names[0] != TIME:
        raise TraceError(f"{path}: line 1: expected the first column {TIME!r}, found {names[0]!r}")
    if list(unit_map) != names:
        raise TraceError(f"{path}: header columns do not match the sidecar {upath.name}: "
                         f"{_column_difference(names, list(unit_map))}")
    units = [str(unit_map[n]) for n in names]
    n = len(names)
    data = np.empty((len(lines) - 1, n))
    for i, line in enumerate(lines[1:]):
        fields = line.split(",")
        if len(fields) != n:
            raise TraceError(f"{path}: line {i + 2}: expected {n} fields, found {len(fields)}")
        try:
            data[i] = [float(f) for f in fields]
        except ValueError:
            bad = next(j for j, f in enumerate(fields) if not _is_float(f))
            raise TraceError(f"{path}: line {i + 2}, column {names[bad]!r}: expected a number, "
                             f"found {fields[bad]!r}") from None
    return names, units, data


def _column_difference(header: list[str], sidecar: list[str]) -> str:
    """What differs between a trace's header and its sidecar's columns, in a few words."""
    parts = [f"{what}: {', '.join(map(repr, names[:5]))}{' ...' if len(names) > 5 else ''}"
             for what, names in (("in the header only", [n for n in header if n not in sidecar]),
                                 ("in the sidecar only", [n for n in sidecar if n not in header]),
                                 ("repeated in the header", sorted({n for n in header if header.count(n) > 1})))
             if names]
    if not parts:
        i = next(i for i, (a, b) in enumerate(zip(header, sidecar)) if a != b)
        parts.append(f"the same columns in another order (column {i + 1}: header {header[i]!r}, sidecar "
                     f"{sidecar[i]!r})")
    return "; ".join(parts)


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
