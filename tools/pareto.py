#!/usr/bin/env python3
"""The score-and-sickness Pareto front of the MPC: run the two-objective study and rewrite its table.

    python tools/pareto.py --update docs/results.md [--suite standard] [--trials 64] [--workers 2]
                           [--seed 0] [--out DIR] [--image docs/img/sickness-pareto.png]
                           [--json F | --save-json F]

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
SECTIONS = ("sickness-pareto",)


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
    args = ap.parse_args(argv)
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
