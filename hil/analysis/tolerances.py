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
"""

from __future__ import annotations

import fnmatch
import os
from dataclasses import dataclass, field
from typing import Any, Sequence

import numpy as np

from hil.config import is_finite_number, load_toml, near_miss
from hil.errors import ConfigError
from hil.trace_schema import LIMIT_FLAGS, NODE_STATE

__all__ = ["UNIT_TOLERANCES", "FALLBACK_TOLERANCE", "DEFAULT_IGNORE", "DEFAULT_DISCRETE", "TUBE_REL",
           "TIME_ATOL_S", "Tolerances", "load_tolerances"]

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


