"""Dask speed-up of `hil suite`: the same suite on 1 worker, then on N workers (default 2).

    python tools/bench_suite.py [--suite standard] [--scenarios a,b,...] [--workers 2] [--offline] [--json]

Prints (or with --json writes to stdout) {"speedup": serial_s / parallel_s, "serial_s", "parallel_s",
"workers", "cases"}. Wall times include the cluster start; the FMUs are built before timing.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default=None)
    ap.add_argument("--scenarios", default="double_lane_change,step_steer,sine_steer,emergency_brake",
                    help="comma-separated subset ('all' for the whole suite)")
    ap.add_argument("--algorithms", default="mpc,washout")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--offline", action="store_true")
    ap.add_argument("--json", action="store_true", help="print only the JSON result")
    args = ap.parse_args(argv)
    from hil.study.suite import _prebuild_fmus, load_suite, run_suite

    suite = load_suite(args.suite)
    scen = None if args.scenarios == "all" else [s.strip() for s in args.scenarios.split(",") if s.strip()]
    algos = [a.strip() for a in args.algorithms.split(",") if a.strip()]
    _prebuild_fmus(suite, ())
    times = {}
    with tempfile.TemporaryDirectory(prefix="hil-bench-suite-") as tmp:
        for label, n in (("serial_s", 1), ("parallel_s", args.workers)):
            t0 = time.perf_counter()
            res = run_suite(suite, algos, Path(tmp) / label, workers=n, offline=args.offline, scenarios=scen,
                            progress=not args.json)
            times[label] = time.perf_counter() - t0
            failed = sum(v["failed"] for v in res["summary"].values())
            if failed:
                print(f"warning: {failed} failed rows with {n} workers", file=sys.stderr)
    out = {"speedup": times["serial_s"] / times["parallel_s"], **times, "workers": args.workers,
           "cases": len(res["scenarios"]) * len(algos), "offline": args.offline}
    print(json.dumps(out, indent=None if args.json else 2))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
