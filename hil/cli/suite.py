"""``hil suite`` and ``hil tune``."""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from hil.config.files import write_text


def _split_list(text: str) -> list[str]:
    return [a.strip() for a in text.split(",") if a.strip()]


def _add_cluster_args(p: argparse.ArgumentParser) -> None:
    g = p.add_mutually_exclusive_group()
    g.add_argument("--workers", type=int, default=None,
                   help="worker processes of a local Dask cluster (default: the number of cores)")
    g.add_argument("--scheduler", metavar="ADDRESS", help="an existing Dask scheduler, e.g. tcp://host:8786")


def main_suite(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="hil suite", description="Run every scenario x algorithm of a suite.")
    p.add_argument("suite", nargs="?", default=None, help="suite name in configs/suites/ or a TOML path (default: standard)")
    p.add_argument("--algorithms", default="mpc,washout", help="comma-separated (default: mpc,washout)")
    p.add_argument("--params", action="append", default=[], metavar="FILE",
                   help="TOML fragment merged over every run's config (repeatable; e.g. what `hil tune` writes)")
    _add_cluster_args(p)
    p.add_argument("--offline", action="store_true",
                   help="fast kinematic evaluation (ideal platform, no FMUs/CAN per case) instead of the full bench")
    p.add_argument("--scenarios", default=None, help="only these scenarios of the suite (comma-separated)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="config override for every run, as in `hil run --set`")
    p.add_argument("--out", default=None, help="suite folder (default runs/suite-<name>-<stamp>)")
    p.add_argument("--json", default=None, metavar="F", help="also write suite.json here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from hil.study.suite import format_table, load_suite, run_suite

    suite = load_suite(args.suite)
    out = Path(args.out) if args.out else Path("runs") / f"suite-{suite.name}-{time.strftime('%Y%m%d-%H%M%S')}"
    result = run_suite(suite, _split_list(args.algorithms), out, params_files=args.params, workers=args.workers,
                       scheduler=args.scheduler, offline=args.offline,
                       scenarios=_split_list(args.scenarios) if args.scenarios else None, sets=args.sets,
                       progress=not args.no_progress)
    print(format_table(result))
    print(f"{result['workers']} workers, {result['wall_s']:.1f} s; suite folder: {out}")
    print(f"overview: {out / 'index.html'}")
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        write_text(args.json, (out / "suite.json").read_text(encoding="utf-8"), what="JSON report")
    failed = sum(v["failed"] for v in result["summary"].values())
    return 1 if failed else 0


def main_tune(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="hil tune", description="Tune an algorithm's parameters on a suite's "
                                "training scenarios with Optuna (trials evaluated on Dask workers).")
    p.add_argument("algorithm", help="mpc or washout (search ranges: configs/tuning/<algorithm>.toml)")
    p.add_argument("--suite", default=None, help="suite name or path (default: standard)")
    p.add_argument("--ranges", default=None, help="search-range file (default configs/tuning/<algorithm>.toml)")
    p.add_argument("--trials", type=int, default=20, help="trial budget: complete trials in the study (default 20)")
    _add_cluster_args(p)
    p.add_argument("--storage", default=None,
                   help="Optuna storage URL (default sqlite:///<out>.db next to --out); a study resumes from it")
    p.add_argument("--sampler", choices=("tpe", "cmaes", "nsga2"), default="tpe",
                   help="Optuna sampler (default tpe; with --objectives score,sickness: tpe or nsga2)")
    p.add_argument("--objectives", default="score", metavar="LIST",
                   help="score (default: the mean train score) or score,sickness (a two-objective study, "
                        "the second the mean train platform MSI; the Pareto front goes to <out>_pareto/: "
                        "one TOML per point, front.csv, front.png)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--bench", action="store_true",
                   help="evaluate trials on the full bench (default: offline kinematic evaluation; the best "
                        "trial and the defaults are always re-scored in the same mode)")
    p.add_argument("--validate-bench", action="store_true",
                   help="after an offline tuning, also score defaults and best trial on the full bench")
    p.add_argument("--out", required=True, metavar="TUNED.toml", help="where to write the best parameters")
    p.add_argument("--json", default=None, metavar="F", help="write the scores as JSON here")
    p.add_argument("--no-progress", action="store_true")
    args = p.parse_args(argv)
    from hil.study.tune import parse_objectives, tune

    objectives = parse_objectives(args.objectives)          # a bad list fails before any work
    report = tune(args.algorithm, suite=args.suite, ranges=args.ranges, trials=args.trials, workers=args.workers,
                  scheduler=args.scheduler, storage=args.storage, sampler=args.sampler, seed=args.seed,
                  offline=not args.bench, out=Path(args.out), progress=not args.no_progress,
                  validate_bench=args.validate_bench, objectives=objectives)
    print(f"study {report['study']} in {report['storage']}: {report['complete_trials']} complete trials "
          f"({report['new_trials']} new)")
    for mode, block in report["scores"].items():
        print(f"[{mode}] {'':<8} {'train':>8} {'heldout':>8}")
        for who in ("defaults", "tuned"):
            r = block[who]
            print(f"[{mode}] {who:<8} {_f(r['train']):>8} {_f(r['heldout']):>8}  limit violations {r['limit_violations']}"
                  f"{'  failed ' + str(r['failed']) if r['failed'] else ''}")
    if report.get("front") is not None:
        print(f"Pareto front: {len(report['front'])} points in {report['front_dir']} (front.csv, front.png, "
              "one TOML per point); lowest train score:")
    print(f"best parameters: {args.out}")
    if args.json:
        write_text(args.json, json.dumps(report, indent=2) + "\n", what="JSON report")
    return 0


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"
