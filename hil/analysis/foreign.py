"""Traces for regression: reading our traces and other tools', and conforming a foreign one to a golden.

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

  A golden signal the trace lacks is an error (exit 2, naming it and the trace's columns the
  golden lacks) unless it is ignored (``--ignore``, ``[ignore]``) or ``--common`` says to compare
  the golden signals the trace has (another tool exports a subset: a note lists the others, and
  the JUnit report skips them). The trace's columns the golden lacks are dropped (a note lists
  them). Use ``--tube`` for another tool's grid.

The comparison is :mod:`hil.analysis.regress`; the tolerances :mod:`hil.analysis.tolerances`.
"""

from __future__ import annotations

from array import array
import math
import os
from pathlib import Path
from typing import Any, Mapping, NamedTuple

import numpy as np

from hil.config import load_toml
from hil.config.files import csv_fields, iter_lines
from hil.errors import ConfigError, HilError
from hil.analysis.recording import read_trace
from hil.trace_schema import TIME
from hil.units import unit_from_name

__all__ = ["RegressError", "Trace", "TIME_COLUMNS", "load_units_file", "read_foreign_csv", "load_trace",
           "load_mapping", "conform_trace"]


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


