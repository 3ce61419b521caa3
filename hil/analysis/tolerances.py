"""Regression tolerances: the default table by unit, tolerance files, discrete and ignored signals.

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

Every entry must mean something for the golden it is used with (:meth:`Tolerances.check_against`,
called by the comparison; a shared file holds entries for columns only some traces have):

* a ``[signals]`` name, an ``[ignore]`` or ``[discrete]`` entry (name or glob) must match a column
  of the golden or a column of the trace schema (:func:`hil.trace_schema.columns`, the optional
  actuator columns included; and ``cueing_solve_ms``); an ``--ignore`` on the command line must
  match a column of the golden; ``time_s`` is the time base, never an entry;
* a ``[units]`` table must be the unit of a column of the golden, of the trace schema or of the
  unit table;
* no signal of the golden may be both under ``[ignore]`` and ``[discrete]``.

Otherwise the comparison stops (exit 2) naming the file and key (or the option) and the entry,
with a near miss. Magnitudes: ``atol`` at most :data:`MAX_ATOL` (in the signal's unit; no
quantity of this bench needs a looser absolute tolerance: ignore the signal instead), ``rtol`` at
most :data:`MAX_RTOL`, ``[tube] rel`` / ``--tube-rel`` at most :data:`MAX_TUBE_REL` (fmpy's 10 %
band), ``[tube] dt_s`` / ``--tube-dt`` at most a tenth of the golden's duration or one of its
sample periods, whichever is longer (checked by the tube comparison); all finite and >= 0.
"""

from __future__ import annotations

import dataclasses
import fnmatch
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from hil.config import is_finite_number, load_toml, near_miss
from hil.errors import ConfigError
from hil.trace_schema import LIMIT_FLAGS, NODE_STATE, TIME, columns, units as schema_units

__all__ = ["UNIT_TOLERANCES", "FALLBACK_TOLERANCE", "DEFAULT_IGNORE", "DEFAULT_DISCRETE", "TUBE_REL",
           "TIME_ATOL_S", "MAX_ATOL", "MAX_RTOL", "MAX_TUBE_REL", "MAX_TUBE_DT_FRACTION", "Tolerances",
           "load_tolerances"]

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
#: Largest accepted ``atol`` (in the signal's unit) and ``rtol``.
MAX_ATOL = 1e3
MAX_RTOL = 1.0
#: Largest accepted tube half-height relative to a signal's range (fmpy's validate_signal band).
MAX_TUBE_REL = 0.1
#: Largest accepted tube half-width in time, as a fraction of the golden's duration (or one
#: golden sample period, if that is longer).
MAX_TUBE_DT_FRACTION = 0.1
#: Names a tolerance entry may name besides the golden's columns: the trace schema's columns
#: (the optional ones included) and the wall-clock column older traces had.
_SCHEMA_NAMES = tuple(n for n in columns(actuators=True) if n != TIME) + DEFAULT_IGNORE
_SCHEMA_UNITS = tuple(dict.fromkeys([*schema_units(_SCHEMA_NAMES[:-1]), *UNIT_TOLERANCES]))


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
    #: ``--ignore`` entries (the command line's, checked against the golden alone).
    cli_ignore: tuple[str, ...] = ()
    #: Where ``tube_dt_s`` came from, for messages (``"--tube-dt"``; None: the file).
    tube_dt_from: str | None = None

    def with_overrides(self, *, atol: float | None = None, rtol: float | None = None,
                       ignore: Sequence[str] = (), tube_dt_s: float | None = None,
                       tube_rel: float | None = None) -> "Tolerances":
        """A copy with command-line overrides applied (``None`` keeps the current value)."""
        for name, v, hi in (("--atol", atol, MAX_ATOL), ("--rtol", rtol, MAX_RTOL), ("--tube-dt", tube_dt_s, None),
                            ("--tube-rel", tube_rel, MAX_TUBE_REL)):
            _check_nonneg(v, name, None, hi)
        return dataclasses.replace(
            self, cli_ignore=self.cli_ignore + tuple(ignore),
            tube_dt_s=self.tube_dt_s if tube_dt_s is None else tube_dt_s,
            tube_dt_from=self.tube_dt_from if tube_dt_s is None else "--tube-dt",
            tube_rel=self.tube_rel if tube_rel is None else tube_rel,
            atol=self.atol if atol is None else atol, rtol=self.rtol if rtol is None else rtol)

    def _where(self, key: str) -> dict[str, str | None]:
        return {"file": None if self.source == "<defaults>" else self.source, "key": key}

    @property
    def tube_dt_key(self) -> str:
        """The option or file key that set ``tube_dt_s``, for messages."""
        if self.tube_dt_from:
            return self.tube_dt_from
        return "tube_dt_s" if self.source == "<defaults>" else f"{self.source}: tube.dt_s"

    def check_against(self, names: Sequence[str], units: Sequence[str], golden: str) -> None:
        """Refuse entries that match nothing: ``names``/``units`` are the golden's columns (time
        first), ``golden`` its file (module docstring).

        Raises
        ------
        ConfigError
            Naming the file and key (or ``--ignore``), the entry and a near miss.
        """
        cols = [n for n in names if n != TIME]
        known = list(dict.fromkeys([*cols, *_SCHEMA_NAMES]))

        def check(entry: str, key: str, choices: list[str], what: str) -> None:
            where = {"key": key} if key == "--ignore" else self._where(key)
            if entry == TIME:
                raise ConfigError(f"expected a signal, found {TIME!r}, the time base of the comparison: it "
                                  f"cannot be {what}", **where)
            if not any(fnmatch.fnmatchcase(n, entry) for n in choices):
                scope = "" if choices is cols else " or of the trace schema"
                raise ConfigError(f"expected the name or glob of a column of the golden {golden}{scope}, found "
                                  f"{entry!r}, which matches none{near_miss(entry, choices)}", **where)

        for entry in self.signals:
            check(entry, f"signals.{entry}", known, "given a tolerance")
        for entry in self.ignore:
            check(entry, "ignore.signals", known, "ignored")
        for entry in self.discrete:
            check(entry, "discrete.signals", known, "discrete")
        for entry in self.cli_ignore:
            check(entry, "--ignore", cols, "ignored")
        have = list(dict.fromkeys([*(u for n, u in zip(names, units) if n != TIME), *_SCHEMA_UNITS]))
        for u in self.units:
            if u not in have:
                theirs = ", ".join(sorted({x for x in units[1:] if x}))
                raise ConfigError(f"expected the unit of a column of the golden {golden} ({theirs}) or of the "
                                  f"trace schema, found {u!r}, which no signal has{near_miss(u, have)}",
                                  **self._where(f"units.{u}"))
        for n in known:
            ig = next((p for p in self.ignore if fnmatch.fnmatchcase(n, p)), None)
            dc = next((p for p in self.discrete if fnmatch.fnmatchcase(n, p)), None)
            if ig is not None and dc is not None:
                raise ConfigError(f"expected a signal either ignored or compared exactly, found {n!r} under "
                                  f"both (ignore entry {ig!r}, discrete entry {dc!r})",
                                  **self._where("discrete.signals"))

    def _signal_entry(self, name: str) -> tuple[float | None, float | None] | None:
        if name in self.signals:
            return self.signals[name]
        for pattern, tol in self.signals.items():
            if fnmatch.fnmatchcase(name, pattern):
                return tol
        return None

    def is_ignored(self, name: str) -> bool:
        """Ignored: listed under ``[ignore]``/``--ignore``, or a default ignore not named under ``[signals]``."""
        if any(fnmatch.fnmatchcase(name, p) for p in self.ignore + self.cli_ignore):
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


def _check_nonneg(v: Any, key: str, file: str | None, hi: float | None = None) -> None:
    if v is None:
        return
    if not is_finite_number(v) or v < 0 or (hi is not None and v > hi):
        expected = "a finite number >= 0" if hi is None else f"a number from 0 to {hi:g}"
        raise ConfigError(f"expected {expected}, found {v!r}", file=file, key=key)


def _pair(table: Any, key: str, file: str) -> tuple[float | None, float | None]:
    if not isinstance(table, dict):
        raise ConfigError(f"expected a table with atol and/or rtol, found {table!r}", file=file, key=key)
    for k in table:
        if k not in ("atol", "rtol"):
            raise ConfigError(f"unknown key{near_miss(k, ('atol', 'rtol'))}; expected atol and/or rtol",
                              file=file, key=f"{key}.{k}")
    for k, hi in (("atol", MAX_ATOL), ("rtol", MAX_RTOL)):
        _check_nonneg(table.get(k), f"{key}.{k}", file, hi)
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
        _check_nonneg(tube[k], f"tube.{k}", file, MAX_TUBE_REL if k == "rel" else None)
    return Tolerances(signals, units, _names(data.get("ignore", {}), "ignore", file),
                      _names(data.get("discrete", {}), "discrete", file),
                      tube.get("dt_s"), tube.get("rel"), source=file)


