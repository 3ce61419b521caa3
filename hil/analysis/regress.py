"""Regression testing of co-simulation traces against golden traces (``hil regress``).

Files, on either side (:func:`load_trace`):

* a CSV with its ``.units.json`` sidecar (:mod:`hil.analysis.recording`) or a run folder;
* an ASAM MDF4 file ``.mf4`` (:mod:`hil.analysis.mdf`; ours or another tool's, units from the file);
* a **foreign CSV** without sidecar, as fmusim, fmpy, Dymola or pandas write them
  (:func:`read_foreign_csv`): the time column is the one named ``time_s``, ``time``, ``Time`` or
  ``t``; units come from ``--units FILE`` (TOML ``column = "unit"``), else from the column
  name's suffix (:data:`hil.units.SUFFIX_UNITS`: ``_m``, ``_rad``, ``_mps2``, ...). ``--map FILE``
  renames and converts the columns of the trace under test onto the golden's with the FMU
  role-mapping format and unit conversion of :mod:`hil.fmi.mapping`::

      platform_x_m = "platform.body.r_0[1]"                      # same unit, renamed
      platform_pitch_rad = {variable = "pitch", unit = "deg"}    # converted from degrees
      platform_z_m = {variable = "heave_up_mm", scale = -0.001}  # value = scale * x + offset

  A foreign trace is compared on the golden signals it has (the others are listed in a note);
  its columns the golden lacks are dropped (listed too). Use ``--tube`` for another tool's grid.

Two comparisons, chosen by ``mode``:

``"grid"`` (default; same-machine reruns on the same time base)
    Each signal passes where ``|y - y_ref| <= atol + rtol * |y_ref|`` at every sample. The time
    columns must agree sample for sample (within 1e-9 s); a different sample period, row count or
    start time is an error (exit 2), not a difference.

``"tube"`` (``--tube``; traces from another tool, another rate, another grid)
    In the style of Modelica's csv-compare: around every point of the reference (the golden) sits
    a box of ``±dt`` in time by ``±dy`` in value; the union of the boxes swept along the
    piecewise-linear reference is the tube, and every sample of the test trace must lie inside it::

        lower(t) = min r(tau) - dy,   upper(t) = max r(tau) + dy,   tau in [t - dt, t + dt]

    Defaults, derived so that a one-sample time shift and a 1 % offset both fail:

    * ``dt = h / 2`` with ``h`` the golden's sample period: half a sample of timing slack (which
      sample an event falls into, a resampled grid), so a signal shifted by one whole sample
      leaves the tube wherever ``|r'| * (h - dt) > dy``, i.e. ``|r'| > 2 dy / h``.
      csv-compare's default ``0.002 * time span`` would be 6 ms on a 3 s run but 0.4 s on a
      195 s run, which hides many-sample shifts; ours is tied to the sampling, not the length.
    * ``dy = max(0.002 * range(r), atol_unit)``: csv-compare's relative 0.002 of the signal's
      range, five times inside a 1 % offset (an additive ``0.01 * range`` or a gain of 1.01,
      whose peak deviation is ``0.01 * max|r| >= 0.005 * range``); the unit's ``atol`` (table
      below) is the floor for signals that hardly move (csv-compare's ``TubeYMin``).
      fmpy's ``validate_signal`` band (10 % of range, ±1 % of the span) is far looser.

    Both are overridable (``tube_dt_s``, ``tube_rel``, or ``[tube] dt_s/rel`` in the file).
    Only the test's samples are checked (as csv-compare): a test trace sampled more finely than
    the golden can leave the tube between golden samples where a signal bends sharply (leg
    accelerations at 50 Hz), so make the finer trace the golden.

Discrete signals (``node_state``, ``platform_limit_flags``, any unit-``"1"`` signal whose golden
values are all integers, and signals listed under ``[discrete]``) compare exactly: tolerance 0
in grid mode; in tube mode ``dy = 0`` and the golden state is held between its samples
(zero-order hold) instead of interpolated. ``cueing_solve_ms`` (wall-clock time) is never
compared unless the tolerance file names it under ``[signals]``.

Default tolerances by unit (:data:`UNIT_TOLERANCES`), about 1e-6 of each quantity's full scale on
this bench (positions and angles ~1 m / 1 rad, speeds ~10 m/s, specific forces ~10 m/s2): ten
orders above the rounding of repr-written floats, three or more below anything perceptible
(vestibular thresholds ~0.05 m/s2 and ~0.3 deg/s). Same-machine reruns are bit-identical; the
slack absorbs a different libm or BLAS.

========  ===========  ======
unit      atol         rtol
========  ===========  ======
m         1e-6         1e-6
rad       1e-6         1e-6
m/s       1e-5         1e-6
rad/s     1e-5         1e-6
m/s2      1e-4         1e-6
rad/s2    1e-4         1e-6
N         1e-3         1e-6
ms        1e-3         1e-6
1         1e-6         1e-6
other     1e-6         1e-6
========  ===========  ======

Tolerance file (``--tolerances FILE``)::

    [units."m/s2"]                 # replace a row of the unit table
    atol = 1e-4
    [signals.platform_x_m]         # one signal (exact name wins over patterns) ...
    atol = 1e-6
    rtol = 0.0
    [signals."leg*_acc_mps2"]      # ... or a glob pattern (first match in file order)
    atol = 1e-3
    [ignore]
    signals = ["cueing_solve_ms", "felt_*"]
    [discrete]
    signals = ["node_state", "platform_limit_flags"]
    [tube]
    dt_s = 0.005
    rel = 0.002

Precedence: ``--atol``/``--rtol`` (every continuous signal) > ``[signals]`` > ``[units]`` > the
unit table. Exit codes of :func:`main`: 0 pass, 1 differences, 2 error (unreadable file, missing
or extra signal, different units, sample period or time base, bad tolerance file).
"""

from __future__ import annotations

import argparse
import fnmatch
from array import array
import math
import os
import sys
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping, NamedTuple, Sequence

import numpy as np

from hil.config import is_finite_number, load_toml, near_miss
from hil.config.files import csv_fields, iter_lines
from hil.errors import ConfigError, HilError, OutputError, one_line
from hil.analysis.recording import read_trace
from hil.trace_schema import LIMIT_FLAGS, NODE_STATE, TIME
from hil.units import unit_from_name

__all__ = ["UNIT_TOLERANCES", "DEFAULT_IGNORE", "DEFAULT_DISCRETE", "TUBE_REL", "TIME_COLUMNS",
           "RegressError", "Trace", "Tolerances", "SignalFailure", "RegressionResult", "load_tolerances",
           "load_trace", "load_units_file", "load_mapping", "read_foreign_csv",
           "conform_trace", "config_of", "config_diff", "compare_traces", "main"]

#: unit -> (atol, rtol); see the module docstring for the reasoning.
UNIT_TOLERANCES: dict[str, tuple[float, float]] = {
    "m": (1e-6, 1e-6), "rad": (1e-6, 1e-6), "m/s": (1e-5, 1e-6), "rad/s": (1e-5, 1e-6),
    "m/s2": (1e-4, 1e-6), "rad/s2": (1e-4, 1e-6), "N": (1e-3, 1e-6), "ms": (1e-3, 1e-6),
    "1": (1e-6, 1e-6),
}
FALLBACK_TOLERANCE = (1e-6, 1e-6)
#: Signals never compared by default (wall-clock time).
DEFAULT_IGNORE = ("cueing_solve_ms",)
#: Signals always compared exactly (besides integer-valued unit-"1" signals).
DEFAULT_DISCRETE = (NODE_STATE, LIMIT_FLAGS)
#: Tube half-height relative to the golden signal's range (csv-compare's default 0.002).
TUBE_REL = 0.002
#: Grid mode: largest accepted difference of the time columns, s.
TIME_ATOL_S = 1e-9


class RegressError(HilError):
    """The two traces cannot be compared (exit 2): unreadable, other signals, other time base."""


class Trace(NamedTuple):
    """A trace in memory: ``names[0] == "time_s"``, ``data`` shape (n_rows, len(names)).

    ``foreign``: not written by hil (a CSV without units sidecar, an MDF file from another
    tool); its units may be unknown (``""``) and its columns are conformed to the golden's
    (:func:`conform_trace`). ``notes``: what reading or conforming it did.
    """

    names: list[str]
    units: list[str]
    data: np.ndarray
    source: str = "<memory>"
    foreign: bool = False
    notes: tuple[str, ...] = ()


#: Names recognised as the time column of a foreign CSV (seconds), in order of preference.
TIME_COLUMNS = (TIME, "time", "Time", "t")


def load_units_file(path: "str | os.PathLike | Mapping[str, str] | None") -> dict[str, str]:
    """Read a ``--units`` TOML file: ``column = "unit"`` lines (a mapping is returned as a dict)."""
    if path is None:
        return {}
    if isinstance(path, Mapping):
        return dict(path)
    data = load_toml(path)
    for k, v in data.items():
        if not isinstance(v, str):
            raise ConfigError(f"expected a unit string (\"m\", \"deg/s\", \"1\"), found {v!r}",
                              file=str(path), key=k)
    return dict(data)


def read_foreign_csv(path: str | os.PathLike, units: Mapping[str, str] | None = None) -> Trace:
    """Read a CSV written by another tool (fmusim, Dymola, fmpy, pandas): no units sidecar.

    One header row of names (quoted or not); the time column is the one named ``time_s``,
    ``time``, ``Time`` or ``t`` (s), in any position; it becomes ``time_s``, first. Units come
    from ``units`` (name -> unit) else from the name's suffix (:func:`unit_from_name`), else
    stay unknown (``""``). Rows repeating the previous time (the value before and after an
    event, as Dymola writes them) keep the last row. Empty fields read as nan. The file is read
    one bounded line at a time (:mod:`hil.config.files`: at most ``MAX_CSV_BYTES``, a line at most
    ``MAX_LINE_BYTES``, UTF-8 with a BOM dropped), one record a line.

    Raises
    ------
    RegressError
        No time column, a short row or a non-numeric field (file, line and column named); a file
        too large, a line too long or bytes that are not UTF-8 (the limit or the byte offset named).
    """
    path = Path(path)
    header: list[str] = []
    tcol = None
    values = array("d")
    n_rows = 0
    try:
        for lineno, text in iter_lines(path, what="CSV trace"):
            row = csv_fields(text, lineno, path)
            if not any(f.strip() for f in row):
                continue
            if not header:
                header = [h.strip() for h in row]
                tcol = next((header.index(n) for n in TIME_COLUMNS if n in header), None)
                if tcol is None:
                    raise RegressError(f"{path}: no time column: expected one named {', '.join(TIME_COLUMNS)}; "
                                       f"found columns {', '.join(header[:8])}{' ...' if len(header) > 8 else ''}")
                continue
            if len(row) != len(header):
                raise RegressError(f"{path}: line {lineno}: expected {len(header)} fields, found {len(row)}")
            for j, f in enumerate(row):
                f = f.strip()
                try:
                    values.append(float(f) if f else math.nan)
                except ValueError:
                    raise RegressError(f"{path}: line {lineno}, column {header[j]!r}: expected a number, "
                                       f"found {f!r}") from None
            n_rows += 1
    except ConfigError as exc:
        raise RegressError(str(exc)) from None
    if not header:
        raise RegressError(f"{path}: empty file, expected a header row of column names")
    data = np.frombuffer(values, dtype=np.float64).reshape(n_rows, len(header))
    order = [tcol] + [j for j in range(len(header)) if j != tcol]
    names = [TIME] + [header[j] for j in order[1:]]
    data = data[:, order]
    units = dict(units or {})
    unit_list = ["s"] + [units.get(n, unit_from_name(n)) for n in names[1:]]
    notes: list[str] = []
    t = data[:, 0]
    if t.size > 1:
        dup = np.flatnonzero(np.diff(t) == 0)
        if dup.size:
            data = np.delete(data, dup, axis=0)
            notes.append(f"{path}: {dup.size} rows repeating the previous time (events) dropped; "
                         f"the last row at each time is kept")
    if header[tcol] != TIME:
        notes.append(f"{path}: time column {header[tcol]!r} (s)")
    return Trace(names, unit_list, data, str(path), True, tuple(notes))


def load_trace(trace: "str | os.PathLike | Trace", units: "Mapping[str, str] | None" = None) -> Trace:
    """A :class:`Trace` from a path, a run folder or a Trace (returned as is).

    A path ending in ``.mf4``/``.mdf`` is read with :func:`hil.analysis.mdf.read_trace_mf4`; a CSV
    with its ``.units.json`` sidecar with :func:`hil.analysis.recording.read_trace`; a CSV without
    sidecar with :func:`read_foreign_csv` (``units``: name -> unit for its columns). A run folder
    means its ``trace.csv``, else its ``trace.mf4``.
    """
    if isinstance(trace, Trace):
        return trace
    from hil.analysis.mdf import is_mf4, read_trace_mf4
    from hil.analysis.recording import units_path

    path = Path(trace)
    if path.is_dir():
        path = path / "trace.csv" if (path / "trace.csv").is_file() or not (path / "trace.mf4").is_file() \
            else path / "trace.mf4"
    try:
        if is_mf4(path):
            m = read_trace_mf4(path, with_metadata=True)
            return Trace(m.names, m.units, m.data, str(path), not m.written_by_hil, tuple(m.notes))
        if path.is_file() and not units_path(path).is_file():
            return read_foreign_csv(path, units)
        names, unit_list, data = read_trace(path)
    except HilError as exc:
        raise RegressError(str(exc)) from None
    return Trace(names, unit_list, data, str(path))


def load_mapping(path: "str | os.PathLike | Mapping[str, Any] | None") -> tuple[dict[str, Any], str | None]:
    """Read a ``--map`` TOML file (``our_name = "their_column"`` or ``{variable, scale, offset,
    unit}``, as an FMU role mapping); returns ``(table, file)``."""
    if path is None:
        return {}, None
    if isinstance(path, Mapping):
        return dict(path), None
    return dict(load_toml(path)), str(path)


def conform_trace(foreign: Trace, golden: Trace, mapping: "Mapping[str, Any] | None" = None,
                  mapping_file: str | None = None) -> Trace:
    """Rename and convert a trace's columns onto the golden's names and units.

    Parameters
    ----------
    foreign : Trace
        The trace to conform (typically another tool's).
    golden : Trace
        Gives the target names and units.
    mapping : mapping, optional
        ``golden_name -> "column"`` or ``{variable = "column", scale, offset, unit}``, parsed by
        :func:`hil.fmi.mapping.parse_mapping` (the FMU role mapping):
        ``value = scale * column + offset``; without ``scale`` the factor comes from the column's
        unit (``unit``, else the trace's) by :func:`hil.fmi.mapping.unit_conversion`.
    mapping_file : str, optional
        For messages.

    Columns of a foreign trace that share a golden name but not its unit are converted the same
    way. Columns of a foreign trace the golden lacks are dropped (a note lists them); a
    column of unknown unit compared with a dimensionless (``"1"``) golden signal is taken as
    dimensionless.

    Raises
    ------
    ConfigError
        The mapping names an unknown golden signal (near miss given) or a missing column, or
        units do not convert (file, key, both units named).
    RegressError
        A compared column has no unit (no suffix, not in ``--units``) against a dimensional
        golden signal.
    """
    from hil.config import near_miss as _near
    from hil.fmi.mapping import parse_mapping, unit_conversion
    from hil.signals import Role, Signal

    gunits = dict(zip(golden.names, golden.units))
    role = Role("golden trace", tuple(Signal(n, "output", u, "") for n, u in gunits.items() if n != TIME))
    entries = parse_mapping(mapping or {}, role, file=mapping_file, key="map")
    col = {n: k for k, n in enumerate(foreign.names)}
    funits = dict(zip(foreign.names, foreign.units))
    names, units, cols, notes = [TIME], ["s"], [foreign.data[:, 0]], list(foreign.notes)
    used: set[str] = set()

    def convert(target: str, column: str, unit: str, scale: float | None, offset: float | None,
                key: str) -> np.ndarray:
        x = foreign.data[:, col[column]]
        gu = gunits[target]
        if scale is None:
            if not unit:
                if gu in ("1", ""):
                    scale, off0 = 1.0, 0.0
                else:
                    raise RegressError(f"{foreign.source}: column {column!r} has no unit (no unit suffix such "
                                       f"as _m, _rad, _mps2; not in --units) and the golden's {target} is in "
                                       f"{gu!r}: give it in a --units file or as unit/scale in --map")
            else:
                try:
                    scale, off0 = unit_conversion(unit, gu, signal=target)
                except ConfigError as exc:
                    raise ConfigError(f"{exc} (column {column!r} of {foreign.source})", file=mapping_file,
                                      key=key) from None
        else:
            off0 = 0.0
        if (scale, off0, offset) != (1.0, 0.0, None) and unit != gu:
            notes.append(f"{foreign.source}: {column} [{unit or '?'}] -> {target} [{gu}]: "
                         f"value = {scale:.8g} * x + {off0 + (offset or 0.0):.8g}")
        return scale * x + off0 + (offset or 0.0)

    for target, e in entries.items():
        if e.variable not in col:
            raise ConfigError(f"no column {e.variable!r} in {foreign.source}"
                              f"{_near(e.variable, foreign.names)}", file=mapping_file, key=f"map.{target}")
        cols.append(convert(target, e.variable, e.unit or funits[e.variable], e.scale, e.offset, f"map.{target}"))
        names.append(target)
        units.append(gunits[target])
        used.add(e.variable)
    dropped = []
    for n in foreign.names[1:]:
        if n in used or n in entries:
            continue
        if n not in gunits:
            if foreign.foreign:
                dropped.append(n)
                continue
            names.append(n)
            units.append(funits[n])
            cols.append(foreign.data[:, col[n]])
            continue
        u = funits[n]
        if u == gunits[n] or not foreign.foreign:
            cols.append(foreign.data[:, col[n]])
            units.append(u)
        else:
            cols.append(convert(n, n, u, None, None, n))
            units.append(gunits[n])
        names.append(n)
    if dropped:
        notes.append(f"{foreign.source}: {len(dropped)} columns not in the golden, not compared: "
                     f"{', '.join(dropped[:8])}{' ...' if len(dropped) > 8 else ''}")
    return Trace(names, units, np.column_stack(cols), foreign.source, foreign.foreign, tuple(notes))


# ----------------------------------------------------------------------------------------- tolerances
@dataclass(frozen=True)
class Tolerances:
    """What to compare and how tightly (see the module docstring for the file format).

    ``signals`` and ``units`` map a name/glob or unit to ``(atol or None, rtol or None)``; a
    ``None`` falls back to the next level. ``atol``/``rtol`` given here override every
    continuous signal (the ``--atol``/``--rtol`` flags).
    """

    signals: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    units: dict[str, tuple[float | None, float | None]] = field(default_factory=dict)
    ignore: tuple[str, ...] = ()
    discrete: tuple[str, ...] = ()
    tube_dt_s: float | None = None
    tube_rel: float | None = None
    atol: float | None = None
    rtol: float | None = None
    source: str = "<defaults>"

    def with_overrides(self, *, atol: float | None = None, rtol: float | None = None,
                       ignore: Sequence[str] = (), tube_dt_s: float | None = None,
                       tube_rel: float | None = None) -> "Tolerances":
        """A copy with command-line overrides applied (``None`` keeps the current value)."""
        for name, v in (("--atol", atol), ("--rtol", rtol), ("--tube-dt", tube_dt_s), ("--tube-rel", tube_rel)):
            _check_nonneg(v, name, None)
        return Tolerances(self.signals, self.units, self.ignore + tuple(ignore), self.discrete,
                          self.tube_dt_s if tube_dt_s is None else tube_dt_s,
                          self.tube_rel if tube_rel is None else tube_rel,
                          self.atol if atol is None else atol, self.rtol if rtol is None else rtol, self.source)

    def _signal_entry(self, name: str) -> tuple[float | None, float | None] | None:
        if name in self.signals:
            return self.signals[name]
        for pattern, tol in self.signals.items():
            if fnmatch.fnmatchcase(name, pattern):
                return tol
        return None

    def is_ignored(self, name: str) -> bool:
        """Ignored: listed under ``[ignore]``/``--ignore``, or a default ignore not named under ``[signals]``."""
        if any(fnmatch.fnmatchcase(name, p) for p in self.ignore):
            return True
        return name in DEFAULT_IGNORE and name not in self.signals

    def is_discrete(self, name: str, unit: str, ref: np.ndarray) -> bool:
        """Exact comparison: declared discrete, or unit "1" with integer-valued golden data and no
        ``[signals]`` tolerance of its own."""
        if name in DEFAULT_DISCRETE or any(fnmatch.fnmatchcase(name, p) for p in self.discrete):
            return True
        if unit != "1" or self._signal_entry(name) is not None:
            return False
        finite = ref[np.isfinite(ref)]
        return bool(np.all(finite == np.round(finite)))

    def tolerance(self, name: str, unit: str) -> tuple[float, float]:
        """``(atol, rtol)`` of a continuous signal."""
        atol, rtol = UNIT_TOLERANCES.get(unit, FALLBACK_TOLERANCE)
        for level in (self.units.get(unit), self._signal_entry(name), (self.atol, self.rtol)):
            if level is not None:
                atol = atol if level[0] is None else level[0]
                rtol = rtol if level[1] is None else level[1]
        return float(atol), float(rtol)


def _check_nonneg(v: Any, key: str, file: str | None) -> None:
    if v is None:
        return
    if not is_finite_number(v) or v < 0:
        raise ConfigError(f"expected a finite number >= 0, found {v!r}", file=file, key=key)


def _pair(table: Any, key: str, file: str) -> tuple[float | None, float | None]:
    if not isinstance(table, dict):
        raise ConfigError(f"expected a table with atol and/or rtol, found {table!r}", file=file, key=key)
    for k in table:
        if k not in ("atol", "rtol"):
            raise ConfigError(f"unknown key{near_miss(k, ('atol', 'rtol'))}; expected atol and/or rtol",
                              file=file, key=f"{key}.{k}")
    for k in ("atol", "rtol"):
        _check_nonneg(table.get(k), f"{key}.{k}", file)
    return (None if "atol" not in table else float(table["atol"]),
            None if "rtol" not in table else float(table["rtol"]))


def _names(table: Any, key: str, file: str) -> tuple[str, ...]:
    if not isinstance(table, dict) or set(table) - {"signals"}:
        extra = sorted(set(table) - {"signals"}) if isinstance(table, dict) else table
        raise ConfigError(f"expected only 'signals = [names or globs]', found {extra!r}", file=file, key=key)
    names = table.get("signals", [])
    if not isinstance(names, list) or not all(isinstance(n, str) and n for n in names):
        raise ConfigError(f"expected a list of signal names or glob patterns, found {names!r}",
                          file=file, key=f"{key}.signals")
    return tuple(names)


def load_tolerances(path: str | os.PathLike | None) -> Tolerances:
    """Read a tolerance TOML file (``None``: the defaults). Errors name the file and key."""
    if path is None:
        return Tolerances()
    file = str(path)
    data = load_toml(path)
    known = ("signals", "units", "ignore", "discrete", "tube")
    for k, v in data.items():
        if k not in known:
            raise ConfigError(f"unknown table{near_miss(k, known)}; known tables: {', '.join(known)}",
                              file=file, key=k)
        if not isinstance(v, dict):
            raise ConfigError(f"expected a table, found {v!r}", file=file, key=k)
    signals = {n: _pair(t, f"signals.{n}", file) for n, t in data.get("signals", {}).items()}
    units = {u: _pair(t, f"units.{u}", file) for u, t in data.get("units", {}).items()}
    tube = data.get("tube", {})
    for k in tube:
        if k not in ("dt_s", "rel"):
            raise ConfigError(f"unknown key{near_miss(k, ('dt_s', 'rel'))}; expected dt_s and/or rel",
                              file=file, key=f"tube.{k}")
        _check_nonneg(tube[k], f"tube.{k}", file)
    return Tolerances(signals, units, _names(data.get("ignore", {}), "ignore", file),
                      _names(data.get("discrete", {}), "discrete", file),
                      tube.get("dt_s"), tube.get("rel"), source=file)


# ------------------------------------------------------------------------------------------- results
@dataclass(frozen=True)
class SignalFailure:
    """One failing signal: where its deviation most exceeds its tolerance, and how often it does."""

    name: str
    unit: str
    #: "tolerance" (grid, atol + rtol*|ref|), "exact" (discrete) or "tube".
    kind: str
    #: |y - y_ref| at the worst sample (tube: distance to the reference envelope), in ``unit``.
    worst_deviation: float
    #: The tolerance at that sample (grid: atol + rtol*|ref|; tube: dy), in ``unit``.
    tolerance: float
    #: Sample index in the trace under test, and its time, s.
    index: int
    time_s: float
    value: float
    golden_value: float
    n_failed: int
    n_samples: int
    first_time_s: float


@dataclass
class RegressionResult:
    """The outcome of :func:`compare_traces`."""

    mode: str
    trace: str
    golden: str
    compared: list[str]
    ignored: list[str]
    failures: list[SignalFailure]
    n_samples: int
    #: Hints for a failing comparison (e.g. where the two configs differ).
    notes: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.failures

    def table(self) -> str:
        """A text summary: one line when passing, else a table of the failing signals."""
        head = (f"{'PASS' if self.passed else 'FAIL'}: {self.trace} vs golden {self.golden} ({self.mode}): "
                f"{len(self.compared)} signals, {self.n_samples} samples compared, "
                f"{len(self.failures)} failing" + (f"; ignored: {', '.join(self.ignored)}" if self.ignored else ""))
        if self.passed:
            return "\n".join([head, *(f"note: {n}" for n in self.notes)])
        cols = ("signal", "unit", "worst dev", "tolerance", "index", "t [s]", "value", "golden", "failing",
                "first t [s]")
        rows = [(f.name, f.unit, f"{f.worst_deviation:.4g}",
                 f"{f.tolerance:.4g}" + (" exact" if f.kind == "exact" else ""), str(f.index),
                 f"{f.time_s:.6g}", f"{f.value:.6g}", f"{f.golden_value:.6g}",
                 f"{f.n_failed}/{f.n_samples}", f"{f.first_time_s:.6g}") for f in self.failures]
        widths = [max(len(c), *(len(r[i]) for r in rows)) for i, c in enumerate(cols)]
        line = lambda r: "  ".join(s.ljust(w) if i < 2 else s.rjust(w) for i, (s, w) in enumerate(zip(r, widths)))
        return "\n".join([head, line(cols), line(["-" * w for w in widths]), *map(line, rows),
                          *(f"note: {n}" for n in self.notes)])

    def to_junit_xml(self, path: str | os.PathLike) -> Path:
        """Write a JUnit XML report: one testcase per signal (ignored ones skipped)."""
        suite = ET.Element("testsuite", name="hil.analysis.regress", tests=str(len(self.compared) + len(self.ignored)),
                           failures=str(len(self.failures)), errors="0", skipped=str(len(self.ignored)))
        ET.SubElement(ET.SubElement(suite, "properties"), "property", name="golden", value=self.golden)
        fails = {f.name: f for f in self.failures}
        cls = f"regress.{Path(self.golden).stem}"
        for name in self.compared:
            case = ET.SubElement(suite, "testcase", classname=cls, name=name)
            f = fails.get(name)
            if f is not None:
                msg = (f"{name}: worst deviation {f.worst_deviation:.6g} {f.unit} at t={f.time_s:.6g} s "
                       f"(index {f.index}) exceeds the {f.kind} tolerance {f.tolerance:.6g}; "
                       f"{f.n_failed} of {f.n_samples} samples fail, first at t={f.first_time_s:.6g} s")
                ET.SubElement(case, "failure", message=msg, type=f.kind).text = msg
        for name in self.ignored:
            ET.SubElement(ET.SubElement(suite, "testcase", classname=cls, name=name), "skipped", message="ignored")
        path = Path(path)
        try:
            ET.ElementTree(suite).write(path, encoding="utf-8", xml_declaration=True)
        except OSError as exc:
            raise OutputError(path, exc, "JUnit report") from None
        return path


# ----------------------------------------------------------------------------------------- comparison
def config_of(trace_path: str | os.PathLike) -> Path | None:
    """The bench config a trace came from: ``config.toml`` beside a run folder's ``trace.csv``,
    or ``NAME.toml`` beside a golden ``NAME.csv``; None if there is none."""
    p = Path(trace_path)
    for cand in ((p.parent / "config.toml") if p.name == "trace.csv" else None, p.with_suffix(".toml")):
        if cand is not None and cand.is_file():
            return cand
    return None


def config_diff(a: str | os.PathLike, b: str | os.PathLike, limit: int = 6) -> list[str]:
    """Keys where two bench configs differ after defaults are filled in, as ``key: a vs b``
    (at most ``limit``; ``run.runs_dir`` is not a difference). Unreadable configs give []."""
    from hil.config.bench import load_bench_config

    def flat(d: dict, prefix: str = "") -> dict[str, Any]:
        out: dict[str, Any] = {}
        for k, v in d.items():
            if isinstance(v, dict) and v:
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    try:
        fa, fb = (flat(load_bench_config(x).to_dict()) for x in (a, b))
    except (HilError, OSError):
        return []
    keys = [k for k in sorted(set(fa) | set(fb)) if k != "run.runs_dir" and fa.get(k) != fb.get(k)]
    lines = [f"{k}: {fa.get(k, '(unset)')!r} vs {fb.get(k, '(unset)')!r}" for k in keys[:limit]]
    if len(keys) > limit:
        lines.append(f"... and {len(keys) - limit} more")
    return lines


def _config_notes(test: Trace, ref: Trace) -> list[str]:
    ca, cb = config_of(test.source), config_of(ref.source)
    if ca is None or cb is None:
        return []
    diff = config_diff(ca, cb)
    return [f"configs differ ({ca} vs {cb}): " + "; ".join(diff)] if diff else []


def _restrict(ref: Trace, foreign: Trace) -> Trace:
    """The golden's columns a foreign trace has (another tool exports a subset); a note lists
    the others. Nothing in common is an error."""
    have = set(foreign.names)
    keep = [k for k, n in enumerate(ref.names) if n in have]
    absent = [n for n in ref.names if n not in have]
    if len(keep) < 2:
        raise RegressError(f"{foreign.source} has no column of the golden {ref.source} (columns "
                           f"{', '.join(foreign.names[1:6])}{' ...' if len(foreign.names) > 6 else ''}; golden "
                           f"{', '.join(ref.names[1:6])} ...): rename them with --map FILE")
    if not absent:
        return ref
    note = (f"{len(absent)} golden signals not in {foreign.source}, not compared: {', '.join(absent[:8])}"
            f"{' ...' if len(absent) > 8 else ''}")
    return Trace([ref.names[k] for k in keep], [ref.units[k] for k in keep], ref.data[:, keep], ref.source,
                 ref.foreign, (*ref.notes, note))


def _abs_dev(y: np.ndarray, r: np.ndarray) -> np.ndarray:
    """|y - r| with equal non-finite values (both nan, same inf) counted as 0 and others as inf."""
    with np.errstate(invalid="ignore"):
        d = np.abs(y - r)
    bad = ~np.isfinite(d)
    if bad.any():
        same = (np.isnan(y) & np.isnan(r)) | (y == r)
        d[bad] = np.where(same[bad], 0.0, np.inf)
    return d


def _period(t: np.ndarray) -> float:
    return float(np.median(np.diff(t))) if t.size > 1 else 0.0


def _check_compatible(test: Trace, ref: Trace, tol: Tolerances) -> list[str]:
    """Signals to compare; raises RegressError naming what differs."""
    tset, rset = set(test.names), set(ref.names)
    missing = [n for n in ref.names if n not in tset and not tol.is_ignored(n)]
    extra = [n for n in test.names if n not in rset and not tol.is_ignored(n)]
    if missing or extra:
        parts = []
        if missing:
            parts.append(f"missing from {test.source}: {', '.join(missing)}"
                         + (" (rename its columns with --map FILE)" if test.foreign else ""))
        if extra:
            parts.append(f"not in the golden {ref.source}: {', '.join(extra)}")
        raise RegressError("different signals (a golden from another config?): " + "; ".join(parts))
    tu, ru = dict(zip(test.names, test.units)), dict(zip(ref.names, ref.units))
    diff_units = [f"{n} ({tu[n]} vs {ru[n]})" for n in ref.names[1:] if n in tu and tu[n] != ru[n]
                  and not tol.is_ignored(n)]
    if diff_units:
        raise RegressError(f"different units in {test.source} vs the golden {ref.source}: {', '.join(diff_units)}")
    for tr in (test, ref):
        t = tr.data[:, 0]
        if t.size == 0:
            raise RegressError(f"{tr.source}: no samples")
        if not np.all(np.isfinite(t)) or np.any(np.diff(t) <= 0):
            raise RegressError(f"{tr.source}: {TIME} is not finite and strictly increasing")
    return [n for n in ref.names[1:] if not tol.is_ignored(n)]


def _grid_time_base(test: Trace, ref: Trace) -> None:
    tt, tr = test.data[:, 0], ref.data[:, 0]
    ht, hr = _period(tt), _period(tr)
    if ht and hr and abs(ht - hr) > 1e-6 * hr:
        raise RegressError(f"different sample period: {test.source} {ht:.6g} s ({1 / ht:.6g} Hz), golden "
                           f"{ref.source} {hr:.6g} s ({1 / hr:.6g} Hz) (a golden from another config? "
                           f"use --tube to compare across rates)")
    if tt.size != tr.size or np.max(np.abs(tt - tr)) > TIME_ATOL_S:
        raise RegressError(f"different time base: {test.source} has {tt.size} samples over "
                           f"[{tt[0]:.6g}, {tt[-1]:.6g}] s, golden {ref.source} {tr.size} over "
                           f"[{tr[0]:.6g}, {tr[-1]:.6g}] s (use --tube to compare across time bases)")


def _failure(name, unit, kind, dev, tol_arr, t, y, r) -> SignalFailure | None:
    excess = dev - tol_arr
    fail = excess > 0
    if not fail.any():
        return None
    k = int(np.argmax(excess))
    return SignalFailure(name, unit, kind, float(dev[k]), float(tol_arr[k]), k, float(t[k]), float(y[k]),
                         float(r[k]), int(fail.sum()), int(dev.size), float(t[int(np.argmax(fail))]))


def _envelope(tr: np.ndarray, r: np.ndarray, t: np.ndarray, dt: float,
              hold: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """min/max of the reference over [t - dt, t + dt] (clipped to the reference span) and the
    reference at t, each shape t.shape. The reference is piecewise linear, or with ``hold``
    piecewise constant (a discrete state keeps its value until the next sample)."""
    a = np.clip(t - dt, tr[0], tr[-1])
    b = np.clip(t + dt, tr[0], tr[-1])
    if hold:
        held = lambda x: r[np.searchsorted(tr, x, side="right") - 1]
        ra, rb, rt = held(a), held(b), held(np.clip(t, tr[0], tr[-1]))
    else:
        ra, rb, rt = np.interp(a, tr, r), np.interp(b, tr, r), np.interp(t, tr, r)
    lo, hi = np.minimum(ra, rb), np.maximum(ra, rb)
    j0 = np.searchsorted(tr, a, side="left")
    j1 = np.searchsorted(tr, b, side="right")
    width = int(np.max(j1 - j0)) if t.size else 0
    for w in range(width):
        idx = j0 + w
        inside = idx < j1
        v = r[np.minimum(idx, r.size - 1)]
        lo = np.where(inside, np.minimum(lo, v), lo)
        hi = np.where(inside, np.maximum(hi, v), hi)
    return lo, hi, rt


def compare_traces(trace: "str | os.PathLike | Trace", golden: "str | os.PathLike | Trace",
                   tolerances: "Tolerances | str | os.PathLike | None" = None,
                   mode: Literal["grid", "tube"] = "grid", *,
                   units: "str | os.PathLike | Mapping[str, str] | None" = None,
                   mapping: "str | os.PathLike | Mapping[str, Any] | None" = None) -> RegressionResult:
    """Compare a trace with a golden trace.

    Parameters
    ----------
    trace, golden : path, run folder or Trace
        The trace under test and the reference: CSV with a ``.units.json`` sidecar, ``.mf4``
        (either side, :func:`load_trace`), or a foreign CSV without sidecar
        (:func:`read_foreign_csv`), conformed to the other side's names and units
        (:func:`conform_trace`).
    tolerances : Tolerances, path of a tolerance TOML, or None (the unit table)
    mode : {"grid", "tube"}
        ``"grid"``: same time base, ``|y - y_ref| <= atol + rtol*|y_ref|`` per sample.
        ``"tube"``: each test sample inside the golden's ±dt × ±dy tube (module docstring).
    units : path of a TOML file or mapping, optional
        ``column = "unit"`` for the columns of a CSV without sidecar (``--units``).
    mapping : path of a TOML file or mapping, optional
        Renames (and converts) the columns of the trace under test onto the golden's
        (``--map``; format of :func:`conform_trace`).

    Returns
    -------
    RegressionResult

    Raises
    ------
    RegressError
        A file is unreadable (named), a signal is missing or extra (named), units differ, or
        (grid) the sample period or time base differs; in tube mode the time spans differ by
        more than dt.
    """
    if mode not in ("grid", "tube"):
        raise RegressError(f"mode: expected 'grid' or 'tube', found {mode!r}")
    tol = tolerances if isinstance(tolerances, Tolerances) else load_tolerances(tolerances)
    unit_map = load_units_file(units)
    table, map_file = load_mapping(mapping)
    test, ref = load_trace(trace, unit_map), load_trace(golden, unit_map)
    if ref.foreign:
        ref = conform_trace(ref, test if not test.foreign else ref)
    if test.foreign or table:
        test = conform_trace(test, ref, table, map_file)
    if test.foreign:
        ref = _restrict(ref, test)
    try:
        names = _check_compatible(test, ref, tol)
        if mode == "grid":
            _grid_time_base(test, ref)
    except RegressError as exc:
        notes = _config_notes(test, ref)
        raise RegressError("; ".join([str(exc), *notes])) from None
    tcol, rcol = {n: k for k, n in enumerate(test.names)}, {n: k for k, n in enumerate(ref.names)}
    units = dict(zip(ref.names, ref.units))
    tt, tr = test.data[:, 0], ref.data[:, 0]
    failures: list[SignalFailure] = []
    if mode == "grid":
        for name in names:
            y, r = test.data[:, tcol[name]], ref.data[:, rcol[name]]
            if tol.is_discrete(name, units[name], r):
                f = _failure(name, units[name], "exact", _abs_dev(y, r), np.zeros_like(r), tt, y, r)
            else:
                atol, rtol = tol.tolerance(name, units[name])
                with np.errstate(invalid="ignore"):
                    bound = atol + rtol * np.nan_to_num(np.abs(r), posinf=0.0)
                f = _failure(name, units[name], "tolerance", _abs_dev(y, r), bound, tt, y, r)
            if f is not None:
                failures.append(f)
    else:
        dt = tol.tube_dt_s if tol.tube_dt_s is not None else 0.5 * _period(tr)
        rel = tol.tube_rel if tol.tube_rel is not None else TUBE_REL
        span_tol = dt + TIME_ATOL_S
        if abs(tt[0] - tr[0]) > span_tol or abs(tt[-1] - tr[-1]) > span_tol:
            raise RegressError(f"different time span: {test.source} covers [{tt[0]:.6g}, {tt[-1]:.6g}] s, golden "
                               f"{ref.source} [{tr[0]:.6g}, {tr[-1]:.6g}] s (more than the tube's "
                               f"dt = {dt:.6g} s apart)")
        for name in names:
            y, r = test.data[:, tcol[name]], ref.data[:, rcol[name]]
            if not np.all(np.isfinite(r)):
                bad = int(np.argmax(~np.isfinite(r)))
                raise RegressError(f"{ref.source}: {name} is not finite at t={tr[bad]:.6g} s; the tube "
                                   f"comparison needs a finite golden (use grid mode)")
            discrete = tol.is_discrete(name, units[name], r)
            lo, hi, rt = _envelope(tr, r, tt, dt, hold=discrete)
            with np.errstate(invalid="ignore"):
                dev = np.where(np.isfinite(y), np.maximum(np.maximum(lo - y, y - hi), 0.0), np.inf)
            if discrete:
                f = _failure(name, units[name], "exact", dev, np.zeros_like(dev), tt, y, rt)
            else:
                atol, _ = tol.tolerance(name, units[name])
                dy = max(rel * float(np.ptp(r)), atol)
                f = _failure(name, units[name], "tube", dev, np.full_like(dev, dy), tt, y, rt)
            if f is not None:
                failures.append(f)
    ignored = [n for n in ref.names[1:] if tol.is_ignored(n)]
    notes = list(dict.fromkeys([*test.notes, *ref.notes, *(_config_notes(test, ref) if failures else [])]))
    return RegressionResult(mode, test.source, ref.source, names, ignored, failures, int(tt.size), notes)


# ---------------------------------------------------------------------------------------------- CLI
def main(argv: Sequence[str] | None = None) -> int:
    """``hil regress TRACE GOLDEN``: exit 0 pass, 1 differences, 2 error."""
    parser = argparse.ArgumentParser(
        prog="hil regress", description="Compare a trace with a golden trace (exit 0 pass, 1 differences, 2 error).")
    parser.add_argument("trace", help="trace under test: CSV (with or without units sidecar), .mf4, or a run folder")
    parser.add_argument("golden", help="golden trace: CSV (with or without units sidecar) or .mf4")
    parser.add_argument("--tolerances", metavar="FILE", help="tolerance TOML ([signals.NAME], [units.U], "
                        "[ignore], [discrete], [tube])")
    parser.add_argument("--atol", type=float, help="absolute tolerance for every continuous signal")
    parser.add_argument("--rtol", type=float, help="relative tolerance for every continuous signal")
    parser.add_argument("--ignore", action="append", default=[], metavar="NAME",
                        help="do not compare this signal (a glob pattern works; repeatable)")
    parser.add_argument("--tube", action="store_true", help="tube comparison (other tool, rate or grid)")
    parser.add_argument("--tube-dt", type=float, metavar="S", help="tube half-width in time, s (default: half "
                        "the golden's sample period)")
    parser.add_argument("--tube-rel", type=float, metavar="F", help="tube half-height relative to each signal's "
                        f"range (default {TUBE_REL})")
    parser.add_argument("--units", metavar="FILE", help="TOML 'column = \"unit\"' for a CSV without units "
                        "sidecar (default: the column-name suffix, _m, _rad, _mps2, ...)")
    parser.add_argument("--map", metavar="FILE", dest="mapping", help="TOML 'our_name = \"their_column\"' or "
                        "{variable, scale, offset, unit}: renames and converts the columns of TRACE")
    parser.add_argument("--junit", metavar="PATH", help="also write a JUnit XML report")
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        tol = load_tolerances(args.tolerances).with_overrides(
            atol=args.atol, rtol=args.rtol, ignore=args.ignore, tube_dt_s=args.tube_dt, tube_rel=args.tube_rel)
        result = compare_traces(args.trace, args.golden, tol, mode="tube" if args.tube else "grid",
                                units=args.units, mapping=args.mapping)
        if args.junit:
            result.to_junit_xml(args.junit)
    except (HilError, OSError) as exc:
        print(f"hil regress: error: {one_line(exc)}", file=sys.stderr)
        return 2
    print(result.table())
    return 0 if result.passed else 1
