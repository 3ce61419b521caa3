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
time. The file is flushed every ``flush_every`` rows and at the end of the run, whatever ended it,
so an interrupted or failed run leaves a readable trace up to its last completed step.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, Callable, Sequence

import numpy as np

from hil.errors import HilError
from hil.cosim.master import Observer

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
    """Observer that records signals to a CSV trace with a units sidecar.

    Parameters
    ----------
    path : str or PathLike
        The CSV file to write (its folder must exist).
    signals : sequence of (name, unit, getter)
        ``getter() -> float`` is called at each recorded step; ``unit`` is a non-empty string
        (``"1"`` for dimensionless). Names are unique and not ``time_s``.
    period_ticks : int
        Record every ``period_ticks`` base steps (1 = every tick).
    overwrite : bool
        Replace existing files; otherwise an existing trace raises :class:`TraceExistsError`.
    flush_every : int
        Flush to disk every this many rows (and always at the end of a run).
    record_initial : bool
        Record a row at the start time of the first run.
    row : callable, optional
        ``row() -> sequence of float``: every signal's value at once, in the order of ``signals``
        (one call per row instead of one getter call per signal). The first row of each run is
        checked against the getters (same ``repr`` per value, else :class:`TraceError`); later rows
        use ``row`` alone.
    """

    def __init__(self, path: str | os.PathLike, signals: Sequence[tuple[str, str, Callable[[], float]]],
                 period_ticks: int = 1, *, overwrite: bool = False, flush_every: int = 100,
                 record_initial: bool = True, row: Callable[[], Sequence[float]] | None = None):
        self.path = Path(path)
        self.units_path = units_path(self.path)
        if isinstance(period_ticks, bool) or not isinstance(period_ticks, int) or period_ticks < 1:
            raise TraceError(f"{self.path}: period_ticks: expected an integer >= 1, found {period_ticks!r}")
        if isinstance(flush_every, bool) or not isinstance(flush_every, int) or flush_every < 1:
            raise TraceError(f"{self.path}: flush_every: expected an integer >= 1, found {flush_every!r}")
        names, units, getters = ["time_s"], ["s"], []
        for i, sig in enumerate(signals):
            try:
                name, unit, getter = sig
            except (TypeError, ValueError):
                raise TraceError(f"{self.path}: signal {i}: expected (name, unit, getter), found {sig!r}") from None
            name = _check_name(name, f"{self.path}: signal {i}")
            if name in names:
                raise TraceError(f"{self.path}: signal {i}: duplicate name {name!r}")
            if not isinstance(unit, str) or not unit.strip():
                raise TraceError(f"{self.path}: signal {name!r}: expected a unit string ('1' if "
                                 f"dimensionless), found {unit!r}")
            if not callable(getter):
                raise TraceError(f"{self.path}: signal {name!r}: getter is not callable: {getter!r}")
            names.append(name)
            units.append(unit)
            getters.append(getter)
        self.names = names
        self.units = units
        self._getters = getters
        self.period_ticks = period_ticks
        self.overwrite = overwrite
        self.flush_every = flush_every
        self.record_initial = record_initial
        if row is not None and not callable(row):
            raise TraceError(f"{self.path}: row: expected a callable, found {row!r}")
        self._row = row
        self._row_checked = False
        self.rows = 0
        self._fh = None
        self._opened = False
        self._unflushed = 0
        if not overwrite:
            self._refuse_existing()

    def _refuse_existing(self) -> None:
        for p in (self.path, self.units_path):
            if p.exists():
                raise TraceExistsError(f"{p}: exists already; choose another run folder or pass overwrite=True")

    def _open(self) -> None:
        if not self.overwrite:
            self._refuse_existing()
        mode = "w" if self.overwrite else "x"
        try:
            self._fh = open(self.path, mode, encoding="ascii", newline="\n")
            with open(self.units_path, mode, encoding="utf-8") as fu:
                json.dump(dict(zip(self.names, self.units)), fu, indent=1, ensure_ascii=False)
                fu.write("\n")
        except FileExistsError:
            raise TraceExistsError(f"{self.path}: exists already; choose another run folder or pass "
                                   f"overwrite=True") from None
        except OSError as exc:
            raise TraceError(f"{self.path}: cannot write the trace: {exc}") from None
        self._fh.write(",".join(self.names) + "\n")
        self._opened = True

    def _values(self) -> list[str]:
        row = self._row
        if row is None:
            return [repr(float(g())) for g in self._getters]
        values = [repr(float(v)) for v in row()]
        if not self._row_checked:
            ref = [repr(float(g())) for g in self._getters]
            if values != ref:
                bad = next((n, a, b) for n, a, b in zip(self.names[1:], values, ref) if a != b) \
                    if len(values) == len(ref) else (f"{len(values)} values", "", f"{len(ref)} signals")
                raise TraceError(f"{self.path}: row() disagrees with the getters: {bad[0]}: {bad[1]} != {bad[2]}")
            self._row_checked = True
        return values

    def _write_row(self, t_s: float) -> None:
        values = self._values()
        self._fh.write(repr(float(t_s)) + "," + ",".join(values) + "\n")
        self.rows += 1
        self._unflushed += 1
        if self._unflushed >= self.flush_every:
            self._fh.flush()
            self._unflushed = 0

    # -- observer interface
    def run_started(self, tick: int, t_s: float) -> None:
        """Open the files on the first run (append on later runs) and record the initial row."""
        self._row_checked = False
        if self._fh is None:
            first = not self._opened
            if first:
                self._open()
            else:
                self._fh = open(self.path, "a", encoding="ascii", newline="\n")
            if first and self.record_initial and tick % self.period_ticks == 0:
                self._write_row(t_s)

    def step_complete(self, tick: int, t_s: float) -> None:
        if (tick + 1) % self.period_ticks == 0:
            self._write_row(t_s)

    def run_finished(self, status: str, reason: str) -> None:
        """Flush and close the file (a later run appends)."""
        self.close()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.flush()
            self._fh.close()
            self._fh = None
            self._unflushed = 0


def read_trace(path: str | os.PathLike) -> tuple[list[str], list[str], np.ndarray]:
    """Read a trace written by :class:`TraceRecorder`.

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
        text = path.read_text(encoding="ascii")
    except FileNotFoundError:
        raise TraceError(f"{path}: trace file not found") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise TraceError(f"{path}: cannot read the trace: {exc}") from None
    try:
        unit_map = json.loads(upath.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise TraceError(f"{upath}: units sidecar not found (expected next to {path.name})") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise TraceError(f"{upath}: cannot read the units sidecar: {exc}") from None
    if not isinstance(unit_map, dict):
        raise TraceError(f"{upath}: expected a JSON object name -> unit, found {type(unit_map).__name__}")
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    if not lines:
        raise TraceError(f"{path}: empty file, expected a header row starting with 'time_s'")
    names = lines[0].split(",")
    if names[0] != "time_s":
        raise TraceError(f"{path}: line 1: expected the first column 'time_s', found {names[0]!r}")
    if list(unit_map) != names:
        raise TraceError(f"{path}: header columns {names} do not match the sidecar {upath.name} "
                         f"columns {list(unit_map)}")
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


def _is_float(s: str) -> bool:
    try:
        float(s)
    except ValueError:
        return False
    return True
