#!/usr/bin/env python3
"""The score-and-sickness Pareto front of the MPC: run the two-objective study and rewrite its table.

    python tools/pareto.py --update docs/results.md [--suite standard] [--trials 64] [--workers 2]
                           [--seed 0] [--out DIR] [--image docs/img/sickness-pareto.png]
                           [--json F | --save-json F]
    python tools/pareto.py --bench-weights 3,10,30 --update docs/results.md [--workers 2]
                           [--baseline-json suite.json]

Runs ``hil tune mpc --objectives score,sickness`` (offline, :func:`hil.study.tune.tune`) on the
suite, which re-scores every point of the front and the defaults on train and held-out, then
rewrites the generated section ``sickness-pareto`` (``tools/doc_tables.py``) in every
``--update`` file that holds it: per point of the front its sickness weight, train and held-out
mean score and platform MSI, and the defaults' row; ``--image`` copies the study's
``front.png`` there. ``--json F`` takes the numbers from an earlier ``hil tune mpc --objectives
score,sickness --json F`` instead of running the study (the table then says so). The study and
its Pareto TOMLs go to ``--out`` (default: a temporary folder). Nothing here is typed by hand: to
change a number, rerun this command.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from doc_tables import provenance, table, update_files  # noqa: E402

#: The generated section this command writes (tools/doc_tables.py).
SECTIONS = ("sickness-pareto", "sickness-bench")


def _f(x, digits: int = 3) -> str | None:
    return None if not isinstance(x, (int, float)) else f"{x:.{digits}f}"


def _g(x) -> str | None:
    return None if not isinstance(x, (int, float)) else f"{x:.3g}"


def pareto_section(report: dict, command: str, note: str = "") -> str:
    """The ``sickness-pareto`` section of a two-objective ``tune`` report (its ``front`` and the
    defaults' ``scores``)."""
    mode = report["mode"]
    rows = []
    for p in report["front"]:
        s = p["scores"]
        rows.append((p["trial"], _g(p["params"].get("sickness_weight")), _f(s["train"]), _f(s["heldout"]),
                     _g(s.get("msi_pct_train")), _g(s.get("msi_pct_heldout")), s.get("limit_violations")))
    d = report["scores"][mode]["defaults"]
    rows.append(("defaults", "0 (off)", _f(d["train"]), _f(d["heldout"]), _g(d.get("msi_pct_train")),
                 _g(d.get("msi_pct_heldout")), d.get("limit_violations")))
    head = ("trial", "`sickness_weight`", "train score", "held-out score", "train MSI %", "held-out MSI %",
            "violations")
    text = (f"Pareto front of `hil tune mpc --objectives score,sickness` ({mode}, suite `{Path(report['suite']).stem}`, "
            f"{report['complete_trials']} trials, lowest train score first; the front is non-dominated on the "
            "train objectives, the held-out columns are the points re-scored on the held-out drives). Score: "
            "lower is better; MSI: the platform's at the end of each drive, mean over the split (it builds up "
            "over minutes: on drives of seconds it is small in absolute terms, and compares the points).")
    if Path(report["suite"]).stem != "standard":
        text += (f" The `{Path(report['suite']).stem}` suite: a check of this command, not a result; the "
                 "result is `python tools/pareto.py --suite standard`.")
    text += "\n\n"
    return text + table(head, rows) + "\n\n" + provenance(command, note)


def _pct(x) -> str | None:
    return None if not isinstance(x, (int, float)) else f"{100 * x:+.0f} %"


def _bench_row(label: str, result: dict, column: str, mpc: dict, washout: dict) -> tuple:
    s = result["summary"][column]
    fc = sum(float((e.get(column) or {}).get("false_cue_s") or 0.0) for e in result["scenarios"].values())
    held, msi = s.get("heldout"), s.get("msi_pct_heldout")
    d_score = held / mpc["heldout"] - 1.0 if isinstance(held, (int, float)) and mpc.get("heldout") else None
    d_msi = msi / washout["msi_pct_heldout"] - 1.0 if isinstance(msi, (int, float)) and washout.get("msi_pct_heldout") else None
    return (label, _f(s.get("train")), _f(held), _pct(d_score), _g(s.get("msi_pct_train")), _g(msi), _pct(d_msi),
            s.get("limit_violations"), f"{fc:.0f}", s.get("failed"))


def bench_section(weights: list[float], workers: int, baseline_json: str | None, out: Path) -> str:
    """The ``sickness-bench`` section (module docstring): the standard suite on the full bench."""
    from hil.study.suite import load_suite, run_suite

    suite = load_suite("standard")
    if baseline_json:
        base = json.loads(Path(baseline_json).read_text(encoding="utf-8"))
        for a in ("mpc", "washout"):
            if a not in base.get("summary", {}) or base.get("mode") != "bench":
                raise SystemExit(f"--baseline-json: expected a full-bench suite.json with mpc and washout, "
                                 f"found {sorted(base.get('summary', {}))} ({base.get('mode')}) in {baseline_json}")
    else:
        base = run_suite(suite, ["mpc", "washout"], out / "baseline", workers=workers, progress=True)
    mpc, washout = base["summary"]["mpc"], base["summary"]["washout"]
    rows = [_bench_row("washout (classical, tuned)", base, "washout", mpc, washout),
            _bench_row("mpc, sickness term off (default)", base, "mpc", mpc, washout)]
    for w in weights:
        r = run_suite(suite, ["mpc"], out / f"w{w:g}", workers=workers, progress=True,
                      sets=[f"cueing.mpc.sickness_weight={w!r}"])
        rows.append(_bench_row(f"mpc, `sickness_weight = {w:g}`", r, "mpc", mpc, washout))
    head = ("algorithm", "train score", "held-out score", "vs default MPC", "train MSI %", "held-out MSI %",
            "vs washout", "limit violations", "false-cue s (all drives)", "failed")
    text = ("The standard suite on the full bench (FMUs, CAN, node), the MPC at each sickness weight (its other "
            "parameters the defaults). MSI: the platform's predicted motion sickness incidence at the end of each "
            "drive, mean over the split (`docs/metrics.md`; the drives last seconds to minutes, so it is small in "
            "absolute terms and compares the rows). Score: lower is better.\n\n")
    cmd = (f"python tools/pareto.py --bench-weights {','.join(f'{w:g}' for w in weights)} --workers {workers}"
           + (" --baseline-json" if baseline_json else ""))
    note = ("(the default MPC and the washout read from an earlier `hil suite` of the same tree)"
            if baseline_json else "")
    return text + table(head, rows) + "\n\n" + provenance(cmd, note)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--update", action="append", default=[], metavar="FILE",
                    help="a Markdown file whose sickness-pareto section is rewritten (repeatable)")
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--trials", type=int, default=64)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--sampler", choices=("tpe", "nsga2"), default="tpe")
    ap.add_argument("--out", default=None, metavar="DIR", help="keep the study and the Pareto TOMLs here")
    ap.add_argument("--image", default=None, metavar="PNG", help="copy the front's plot here")
    ap.add_argument("--json", default=None, metavar="F", help="read an earlier `hil tune ... --json F` report")
    ap.add_argument("--save-json", default=None, metavar="F", help="write the study's report here (for --json)")
    ap.add_argument("--bench-weights", default=None, metavar="W,W",
                    help="the full-bench check at these sickness weights instead of the study (sickness-bench)")
    ap.add_argument("--baseline-json", default=None, metavar="F",
                    help="with --bench-weights: the default MPC and the washout from this full-bench suite.json")
    args = ap.parse_args(argv)
    if args.bench_weights is not None:
        try:
            weights = [float(w) for w in args.bench_weights.split(",") if w.strip()]
        except ValueError:
            ap.error(f"--bench-weights: expected comma-separated numbers, found {args.bench_weights!r}")
        if not weights or any(not w > 0 for w in weights):
            ap.error(f"--bench-weights: expected weights > 0, found {args.bench_weights!r}")
        with tempfile.TemporaryDirectory(prefix="hil-sickness-bench-") as tmp:
            section = bench_section(weights, args.workers, args.baseline_json, Path(args.out or tmp))
        print(section)
        if args.update:
            update_files(args.update, {"sickness-bench": section})
        return 0
    if args.trials < 1:
        ap.error(f"--trials: expected >= 1, found {args.trials}")
    note = ""
    if args.json:
        report = json.loads(Path(args.json).read_text(encoding="utf-8"))
        if report.get("objectives") != ["score", "sickness"] or "front" not in report:
            ap.error(f"--json: expected the report of `hil tune ALGO --objectives score,sickness --json`, found "
                     f"objectives {report.get('objectives')!r} in {args.json}")
        command = f"hil tune mpc --objectives score,sickness --json {Path(args.json).name}"
        note = f"(read by `python tools/pareto.py --json {Path(args.json).name}`)"
    else:
        from hil.study.tune import tune

        tmp = None if args.out else tempfile.TemporaryDirectory(prefix="hil-pareto-")
        folder = Path(args.out or tmp.name)
        report = tune("mpc", suite=args.suite, trials=args.trials, workers=args.workers, seed=args.seed,
                      sampler=args.sampler, objectives=("score", "sickness"), out=folder / "mpc_sickness.toml")
        command = (f"python tools/pareto.py --suite {args.suite} --trials {args.trials} --seed {args.seed}"
                   f"{' --sampler ' + args.sampler if args.sampler != 'tpe' else ''}")
        if args.image:
            shutil.copyfile(Path(report["front_dir"]) / "front.png", args.image)
            print(f"{args.image}: the front's plot")
        if args.save_json:
            Path(args.save_json).write_text(json.dumps(report, indent=2) + "\n", encoding="utf-8")
        if tmp is not None:
            tmp.cleanup()
    section = pareto_section(report, command, note)
    print(section)
    if args.update:
        update_files(args.update, {"sickness-pareto": section})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
