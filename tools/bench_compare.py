#!/usr/bin/env python3
"""Compare the bench's speed with an older commit: both trees measured in one run, in turns.

    python tools/bench_compare.py --old REV [--repeat N] [--duration S]
                                  [--algorithms washout,mpc] [--json PATH] [--keep DIR]

Exports the old commit with ``git archive`` into a temporary folder (its FMUs are built there on
first use, by its own build code), then runs ``tools/bench_run.py --repeat 1`` of the old tree and
of this tree alternately, ``--repeat`` times each (after one short warm-up run per tree that builds
the FMUs and fills numba's cache; it is not counted). Each run is a fresh process with the same
Python (this one) and the tree's own ``hil`` first on ``sys.path``, so both use the same installed
packages. Taking turns spreads the drift of a shared machine over both sides; the median per side
is compared.

Prints, per algorithm, the median µs per 1 ms tick and real-time factor of each side, the speed-up
``old µs / new µs`` (> 1: this tree is faster), and the per-block medians; ``--json`` writes all of
it with every run's numbers.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
BLOCKS = ("fmu_vehicle", "fmu_platform", "cueing", "can_tx", "node", "perception", "driver",
          "recording_and_master")


def export_commit(commit: str, dest: Path) -> str:
    """Write the tree of ``commit`` into ``dest`` (git archive); the full commit id."""
    full = subprocess.run(["git", "-C", str(REPO), "rev-parse", "--verify", f"{commit}^{{commit}}"],
                          capture_output=True, text=True)
    if full.returncode != 0:
        raise SystemExit(f"--old: {commit!r} is not a commit of {REPO}: {full.stderr.strip()}")
    dest.mkdir(parents=True)
    archive = dest.parent / f"{dest.name}.tar"
    with archive.open("wb") as out:
        subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", full.stdout.strip()], stdout=out,
                       check=True)
    with tarfile.open(archive) as tar:
        tar.extractall(dest, filter="data")
    archive.unlink()
    return full.stdout.strip()


def run_tree(tree: Path, algorithms: str, duration_s: float | None, out_json: Path) -> dict:
    """One ``tools/bench_run.py --repeat 1`` of ``tree`` in a fresh process; its JSON."""
    cmd = [sys.executable, str(tree / "tools" / "bench_run.py"), "--repeat", "1", "--algorithms", algorithms,
           "--json", str(out_json)]
    if duration_s:
        cmd += ["--duration", str(duration_s)]
    env = dict(os.environ, PYTHONPATH=str(tree))
    env.pop("HIL_FMU_DIR", None)                 # each tree builds and uses its own FMUs
    proc = subprocess.run(cmd, cwd=tree, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise SystemExit(f"bench_run.py in {tree} failed ({proc.returncode}):\n{proc.stdout}\n{proc.stderr}")
    return json.loads(out_json.read_text())


def median_run(runs: list[dict]) -> dict:
    """Medians over runs of one side and algorithm: µs per tick, real-time factor, each block."""
    return {"us_per_tick": statistics.median(r["us_per_tick"] for r in runs),
            "realtime_factor": statistics.median(r["realtime_factor"] for r in runs),
            "breakdown": {b: statistics.median(r["breakdown"][b] for r in runs) for b in BLOCKS
                          if all(b in r["breakdown"] for r in runs)},
            "status": sorted({r["status"] for r in runs})}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--old", required=True, metavar="REV", help="the commit (or any git revision) to compare with")
    ap.add_argument("--repeat", type=int, default=5, help="runs per tree and algorithm, in turns (default 5)")
    ap.add_argument("--duration", type=float, help="simulated seconds per run (default: the scenario's)")
    ap.add_argument("--algorithms", default="washout,mpc", help="comma-separated (default washout,mpc)")
    ap.add_argument("--json", help="write the comparison here")
    ap.add_argument("--keep", help="export the old tree here and keep it (default: a temporary folder)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat: expected at least 1, found {args.repeat}")
    algorithms = [a.strip() for a in args.algorithms.split(",") if a.strip()]
    if not algorithms:
        ap.error("--algorithms: expected at least one algorithm")
    with tempfile.TemporaryDirectory(prefix="hil-bench-compare-") as tmp:
        tmp = Path(tmp)
        old_tree = Path(args.keep) if args.keep else tmp / "old"
        old_id = export_commit(args.old, old_tree)
        trees = {"old": old_tree, "new": REPO}
        print(f"old: {old_id} in {old_tree}\nnew: {REPO} (working tree)", flush=True)
        for side, tree in trees.items():              # warm-up: FMU builds, numba cache; not counted
            run_tree(tree, algorithms[0], 0.2, tmp / f"warm-{side}.json")
        runs: dict[str, dict[str, list[dict]]] = {s: {a: [] for a in algorithms} for s in trees}
        for i in range(args.repeat):
            for side in (("old", "new") if i % 2 == 0 else ("new", "old")):
                res = run_tree(trees[side], ",".join(algorithms), args.duration, tmp / f"{side}-{i}.json")
                for a in algorithms:
                    runs[side][a].append(res[a])
                print(f"  run {i + 1}/{args.repeat} {side}: "
                      + ", ".join(f"{a} {res[a]['us_per_tick']:.1f} us/tick" for a in algorithms), flush=True)
    result = {"old_commit": old_id, "repeat": args.repeat, "duration_s": args.duration, "cpu_count": os.cpu_count(),
              "algorithms": {}}
    for a in algorithms:
        old, new = median_run(runs["old"][a]), median_run(runs["new"][a])
        speedup = old["us_per_tick"] / new["us_per_tick"]
        result["algorithms"][a] = {"old": old, "new": new, "speedup": speedup,
                                   "runs": {s: [{"us_per_tick": r["us_per_tick"], "breakdown": r["breakdown"]}
                                                for r in runs[s][a]] for s in trees}}
        print(f"\n{a}: {old['us_per_tick']:.1f} -> {new['us_per_tick']:.1f} us per tick, "
              f"speed-up {speedup:.2f}x (real-time factor {old['realtime_factor']:.2f} -> "
              f"{new['realtime_factor']:.2f}; median of {args.repeat} runs each, in turns)")
        print(f"  {'block (us/tick)':22s}{'old':>9s}{'new':>9s}{'old/new':>9s}")
        for b in BLOCKS:
            if b in old["breakdown"] and b in new["breakdown"]:
                o, n = old["breakdown"][b], new["breakdown"][b]
                print(f"  {b:22s}{o:9.1f}{n:9.1f}{(o / n if n > 0 else float('inf')):9.2f}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
