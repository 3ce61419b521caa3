"""``hil regress TRACE GOLDEN``: compare a trace with a golden trace (:mod:`hil.analysis.regress`).

Exit codes: 0 pass, 1 differences, 2 error (unreadable file, missing or extra signal, different
units, sample period or time base, bad tolerance file, a tolerance entry or ``--ignore`` that
matches no signal, nothing left to compare).
"""

from __future__ import annotations

import argparse
import sys
from typing import Sequence

from hil.analysis.regress import TUBE_REL, compare_traces, load_tolerances
from hil.errors import HilError, one_line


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
    parser.add_argument("--common", action="store_true", help="compare only the golden signals the trace has "
                        "(another tool's export; the others are listed, not compared); without it a golden "
                        "signal missing from the trace is an error unless ignored")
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
                                units=args.units, mapping=args.mapping, common=args.common)
        if args.junit:
            result.to_junit_xml(args.junit)
    except (HilError, OSError) as exc:
        print(f"hil regress: error: {one_line(exc)}", file=sys.stderr)
        return 2
    print(result.table())
    return 0 if result.passed else 1

