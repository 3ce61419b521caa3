"""Regression testing of co-simulation traces against golden traces (``hil regress``).

What it compares: traces read and conformed by :mod:`hil.analysis.foreign` (ours, MDF4, another
tool's CSV), with the tolerances of :mod:`hil.analysis.tolerances`; the command line is
:mod:`hil.cli.regress`.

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
    accelerations at 50 Hz), so make the finer trace the golden. ``dt`` is at most a tenth of the
    golden's duration (or one sample period, if longer); a wider tube is an error naming
    ``--tube-dt`` or ``[tube] dt_s`` (``dt`` of the whole run compares only the signal's range).

A comparison that cannot fail is an error (exit 2), not a pass: every golden signal ignored
(``--ignore '*'``), a golden signal missing from the trace and not ignored (``common`` /
``--common`` compares a foreign trace on the signals it has), a tolerance entry or ``--ignore``
that matches no signal (:meth:`~hil.analysis.tolerances.Tolerances.check_against`). NaN at the
same sample of both traces counts as equal (a remote platform's leg forces are NaN before its
first LegForce pair); a golden signal that is NaN throughout is compared only as being NaN, and
a note names it.
"""

from __future__ import annotations

import os
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Mapping

import numpy as np

from hil.errors import HilError, OutputError
from hil.trace_schema import TIME
from hil.analysis.foreign import RegressError, Trace, conform_trace, load_mapping, load_trace, load_units_file
from hil.analysis.tolerances import MAX_TUBE_DT_FRACTION, TIME_ATOL_S, TUBE_REL, Tolerances, load_tolerances

__all__ = ["SignalFailure", "RegressionResult", "config_of", "config_diff", "compare_traces",
           # the trace readers and the tolerances, for callers of one module
           "RegressError", "Trace", "Tolerances", "load_tolerances", "load_trace", "TUBE_REL"]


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
    #: Golden signals a foreign trace lacks, not compared (``common``).
    absent: list[str] = field(default_factory=list)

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
        """Write a JUnit XML report: one testcase per signal (ignored ones and, with ``common``,
        those the trace lacks skipped)."""
        skipped = len(self.ignored) + len(self.absent)
        suite = ET.Element("testsuite", name="hil.analysis.regress", tests=str(len(self.compared) + skipped),
                           failures=str(len(self.failures)), errors="0", skipped=str(skipped))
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
        for name in self.absent:
            ET.SubElement(ET.SubElement(suite, "testcase", classname=cls, name=name), "skipped",
                          message="not in the trace (--common)")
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
    (at most ``limit``; ``run.runs_dir`` is not a difference). Configs that cannot be read give one
    line saying why, so a hint is never dropped in silence."""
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
    except (HilError, OSError) as exc:
        return [f"(not compared: {type(exc).__name__}: {exc})"]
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


def _columns(names: list[str], limit: int = 5) -> str:
    return ", ".join(names[:limit]) + (" ..." if len(names) > limit else "") if names else "none"


def _restrict(ref: Trace, foreign: Trace, raw: Trace, mapped: set[str], tol: Tolerances,
              common: bool) -> tuple[Trace, list[str]]:
    """The golden's columns a trace has, and the golden signals it lacks (``raw``: the trace as
    read, ``mapped`` its columns renamed by ``--map``, for messages). Nothing in common is an
    error; a golden signal the trace lacks is one too, unless ignored, or with ``common`` (another
    tool exports a subset: a note lists them)."""
    have = set(foreign.names)
    keep = [k for k, n in enumerate(ref.names) if n in have]
    absent = [n for n in ref.names[1:] if n not in have and not tol.is_ignored(n)]
    if len(keep) < 2:
        raise RegressError(f"{foreign.source} has no column of the golden {ref.source} (columns "
                           f"{_columns(raw.names[1:])}; golden {_columns(ref.names[1:])}): rename them with "
                           f"--map FILE")
    if absent and not common:
        extra = [n for n in raw.names[1:] if n not in have and n not in mapped]
        raise RegressError(f"{len(absent)} golden signals missing from {foreign.source}: {_columns(absent, 8)}"
                           + (f" (its columns not in the golden: {_columns(extra, 8)})" if extra else "")
                           + ": rename its columns with --map FILE, ignore them with --ignore NAME, or compare "
                           "only the signals both have with --common")
    if len(keep) == len(ref.names):
        return ref, absent
    note = (f"{len(absent)} golden signals not in {foreign.source}, not compared (--common): "
            f"{_columns(absent, 8)}") if absent else None
    return (Trace([ref.names[k] for k in keep], [ref.units[k] for k in keep], ref.data[:, keep], ref.source,
                  ref.foreign, (*ref.notes, *([note] if note else []))), absent)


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
    """Signals to compare; raises RegressError naming what differs (also: nothing left to compare)."""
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
    names = [n for n in ref.names[1:] if not tol.is_ignored(n)]
    if not names:
        by = [*(["--ignore " + " ".join(tol.cli_ignore)] if tol.cli_ignore else []),
              *([f"[ignore] of {tol.source}"] if tol.ignore else [])]
        raise RegressError(f"nothing to compare: expected at least one signal compared, found every signal of the "
                           f"golden {ref.source} ({len(ref.names) - 1}) ignored (by {' and '.join(by) or 'default'})")
    return names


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
                   mapping: "str | os.PathLike | Mapping[str, Any] | None" = None,
                   common: bool = False) -> RegressionResult:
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
    common : bool
        ``--common``: compare a foreign trace on the golden signals it has; the others are
        listed (a note; skipped in the JUnit report). Without it a golden signal missing from the
        trace is an error unless ignored.

    Returns
    -------
    RegressionResult

    Raises
    ------
    RegressError
        A file is unreadable (named), a signal is missing or extra (named), units differ, every
        signal is ignored, or (grid) the sample period or time base differs; in tube mode the
        time spans differ by more than dt, or dt is longer than
        :data:`~hil.analysis.tolerances.MAX_TUBE_DT_FRACTION` of the golden's duration (and than
        one of its sample periods).
    ConfigError
        A tolerance entry or ``--ignore`` matches no signal (:meth:`Tolerances.check_against`).
    """
    if mode not in ("grid", "tube"):
        raise RegressError(f"mode: expected 'grid' or 'tube', found {mode!r}")
    tol = tolerances if isinstance(tolerances, Tolerances) else load_tolerances(tolerances)
    unit_map = load_units_file(units)
    table, map_file = load_mapping(mapping)
    test, ref = load_trace(trace, unit_map), load_trace(golden, unit_map)
    raw = test
    if ref.foreign:
        ref = conform_trace(ref, test if not test.foreign else ref)
    tol.check_against(ref.names, ref.units, ref.source)
    if test.foreign or table:
        test = conform_trace(test, ref, table, map_file)
    absent: list[str] = []
    golden_names = ref.names
    if test.foreign or common:
        mapped = {v if isinstance(v, str) else v.get("variable") for v in table.values() if isinstance(v, (str, dict))}
        ref, absent = _restrict(ref, test, raw, mapped, tol, common)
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
    notes: list[str] = []
    if mode == "grid":
        all_nan = [n for n in names if np.isnan(ref.data[:, rcol[n]]).all()]
        if all_nan:
            notes.append(f"{len(all_nan)} golden signals NaN throughout in {ref.source}, so compared only as "
                         f"being NaN: {_columns(all_nan, 8)}")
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
        dt_max = max(MAX_TUBE_DT_FRACTION * float(tr[-1] - tr[0]), _period(tr))
        if dt > dt_max:
            raise RegressError(f"{tol.tube_dt_key}: expected a tube half-width of at most {dt_max:.6g} s (a tenth "
                               f"of the golden's {float(tr[-1] - tr[0]):.6g} s, or one sample period), found "
                               f"{dt:.6g} s")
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
    ignored = [n for n in golden_names[1:] if tol.is_ignored(n)]
    notes = list(dict.fromkeys([*test.notes, *ref.notes, *notes, *(_config_notes(test, ref) if failures else [])]))
    return RegressionResult(mode, test.source, ref.source, names, ignored, failures, int(tt.size), notes, absent)


