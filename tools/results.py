#!/usr/bin/env python3
"""The cueing results: run the suites on the full bench and rewrite the tables in the docs.

    python tools/results.py --update docs/results.md --update README.md [--workers 2]
                            [--standard-json F] [--stress-json F] [--beyond-json F] [--keep DIR]

Runs ``hil suite`` (``configs/suites/standard.toml``) with every algorithm, the MPC with each
drive's own preview and the offline bound, and ``hil suite configs/suites/stress.toml`` with every
algorithm, both also under the stress suite's ``[variants]`` (the heavy off-centre payload; one
definition, in ``configs/suites/stress.toml``), and ``hil suite configs/suites/beyond.toml`` (drives
nobody tuned on, with its own payload variants), all on the full bench (FMUs, CAN, node), then
rewrites these generated sections
(``tools/doc_tables.py``) in every ``--update`` file that holds them:

``cueing-standard``   mean score per algorithm, train and held-out, gap to the bound, false cues, violations
``cueing-per-drive``  the score of every drive and algorithm
``cueing-stress``     the stress suite: violations per drive, mean score, false cues, peak force use
``cueing-payload``    what the heavy off-centre payload costs each algorithm, on both suites
``cueing-beyond``     the beyond-the-suite drives: score per drive and algorithm, against the washout

``--standard-json`` / ``--stress-json`` / ``--beyond-json`` take the numbers from an earlier ``hil suite --json`` file
instead of running that suite (the table then says so). The run folders go to a temporary folder
unless ``--keep DIR``. Nothing here is typed by hand: to change a number, rerun this command.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from doc_tables import provenance, table, update_files  # noqa: E402

#: The generated sections this command writes (tools/doc_tables.py).
SECTIONS = ("cueing-standard", "cueing-per-drive", "cueing-stress", "cueing-payload", "cueing-beyond")

STANDARD_ALGOS = ("mpc", "mpc:preview", "washout", "optimal_washout", "adaptive_washout", "bound")
STRESS_ALGOS = ("mpc", "mpc:preview", "washout", "optimal_washout", "adaptive_washout")
LABEL = {"mpc": "mpc (`decay` reference)", "mpc:preview": "mpc:preview (each drive's known future)",
         "washout": "washout (classical, tuned)", "optimal_washout": "optimal_washout",
         "adaptive_washout": "adaptive_washout", "bound": "bound (offline optimum)"}


def _f(x, digits: int = 3) -> str | None:
    return None if not isinstance(x, (int, float)) else f"{x:.{digits}f}"


def _pct(x, digits: int = 0) -> str | None:
    return None if not isinstance(x, (int, float)) else f"{x * 100:+.{digits}f} %".replace("-0 %", "0 %").replace("+0 %", "0 %")


def run_suite_json(name: str, algorithms, workers: int, out: Path) -> dict:
    """Run the suite ``name`` with the stress suite's variants (the standard suite has none of
    its own: the payload variant is defined once, for both)."""
    from dataclasses import replace

    from hil.study.suite import load_suite, run_suite
    suite = load_suite(name)
    if not suite.variants:
        suite = replace(suite, variants=load_suite("stress").variants)
    return run_suite(suite, list(algorithms), out, workers=workers, progress=True)


def _rows(result: dict, algo: str):
    return [(n, e.get("split"), e.get(algo) or {}) for n, e in result["scenarios"].items()]


def standard_tables(result: dict, command: str) -> dict[str, str]:
    algos = [a for a in result["algorithms"] if "@" not in a]
    summ = result["summary"]
    rows = []
    for a in algos:
        s = summ[a]
        fc = sum(float(r.get("false_cue_s") or 0.0) for _n, _s, r in _rows(result, a))
        gap = (None if a == "bound" else
               f"{_pct(s.get('gap_to_bound_train')) or '–'} / {_pct(s.get('gap_to_bound_heldout')) or '–'}")
        rows.append((LABEL.get(a, a), _f(s.get("train")), _f(s.get("heldout")), gap, f"{fc:.0f}",
                     s.get("limit_violations"), s.get("failed")))
    n_train = sum(1 for e in result["scenarios"].values() if e.get("split") == "train")
    n_held = sum(1 for e in result["scenarios"].values() if e.get("split") == "heldout")
    head = ("algorithm", f"train ({n_train} drives)", f"held-out ({n_held} drives)",
            "gap to the bound, train / held-out", "false-cue s (all drives)", "limit violations", "failed")
    where = "the full bench (FMUs, CAN, node)" if result.get("mode") == "bench" else "an ideal kinematic platform (offline)"
    note = (f"On {where}. Score (`docs/metrics.md`): lower is better, no motion scores 1 on every excited channel. "
            "The gap to the bound is taken on the drives that have a bound (the bound is offline: an ideal "
            "platform, the same score; drives up to `BOUND_MAX_S`).")
    summary = "\n\n".join([table(head, rows), note, provenance(command, f"Suite wall time {result['wall_s']:.0f} s.")])
    per_head = ("drive", "split") + tuple(algos)
    per_rows = [(n, e.get("split"), *(_f((e.get(a) or {}).get("score")) for a in algos))
                for n, e in result["scenarios"].items()]
    per = "\n\n".join([table(per_head, per_rows), provenance(command)])
    return {"cueing-standard": summary, "cueing-per-drive": per}


def _label(column: str) -> str:
    algo, _, variant = column.partition("@")
    return LABEL.get(algo, algo) + (f" @ {variant}" if variant else "")


def stress_tables(result: dict, command: str) -> dict[str, str]:
    algos = list(result["algorithms"])
    names = list(result["scenarios"])
    summ = result["summary"]
    rows = []
    for a in algos:
        viol = " / ".join(str((result["scenarios"][n].get(a) or {}).get("limit_violations", "–")) for n in names)
        fc = sum(float((result["scenarios"][n].get(a) or {}).get("false_cue_s") or 0.0) for n in names)
        rows.append((_label(a), viol, _f(summ[a].get("heldout")), f"{fc:.0f}", _f(summ[a].get("peak_force_use"), 2),
                     summ[a].get("failed")))
    head = ("algorithm", "limit violations (" + " / ".join(names) + ")", "mean score", "false-cue s",
            "peak force use", "failed")
    out = {"cueing-stress": "\n\n".join([table(head, rows), provenance(command)])}
    return out


def beyond_tables(result: dict, command: str) -> dict[str, str]:
    """``cueing-beyond``: each drive's score per algorithm (the default payload), the mean and its
    difference to the tuned washout's, and the limit violations and false cues over every payload."""
    algos = [a for a in result["algorithms"] if "@" not in a]
    columns = list(result["summary"])
    names = list(result["scenarios"])
    cell = {(n, c): result["scenarios"][n].get(c) or {} for n in names for c in columns}
    rows = [(n, *(_f(cell[n, a].get("score")) for a in algos)) for n in names]
    mean = {a: result["summary"][a].get("heldout") for a in algos}
    wo = mean.get("washout")
    rows.append(("**mean**", *(_f(mean[a]) for a in algos)))
    rows.append(("against the tuned washout", *((_pct(mean[a] / wo - 1.0) if isinstance(mean[a], (int, float))
                                                 and isinstance(wo, (int, float)) and wo else None) for a in algos)))
    variants = list(result.get("variants") or {})
    rows.append((f"limit violations (default{''.join(f', {v}' for v in variants)} payload)",
                 *(" / ".join(str(result["summary"].get(c, {}).get("limit_violations", "–"))
                              for c in [a] + [f"{a}@{v}" for v in variants]) for a in algos)))
    rows.append(("false-cue s", *(f"{sum(float(cell[n, a].get('false_cue_s') or 0.0) for n in names):.0f}"
                                  for a in algos)))
    head = ("drive",) + tuple(LABEL.get(a, a) for a in algos)
    note = ("On the full bench. Score: lower is better; the mean is over the six drives, and its difference to "
            "the tuned washout's is negative where an algorithm is better.")
    return {"cueing-beyond": "\n\n".join([table(head, rows), note, provenance(command)])}


def payload_rows(result: dict, suite: str) -> list[tuple]:
    """The ``cueing-payload`` rows of one suite: each algorithm against itself under each variant
    (held-out mean score, violations, peak force use and saturated time of the two)."""
    summ = result["summary"]
    rows = []
    for v in result.get("variants") or {}:
        for a in (c for c in result["algorithms"] if "@" not in c and f"{c}@{v}" in summ):
            base, var = summ.get(a) or {}, summ.get(f"{a}@{v}") or {}
            b, h = base.get("heldout"), var.get("heldout")
            cost = _pct(h / b - 1.0, 1) if isinstance(b, (int, float)) and isinstance(h, (int, float)) and b else None
            rows.append((suite, LABEL.get(a, a), v, _f(b), _f(h), cost,
                         f"{base.get('limit_violations')} / {var.get('limit_violations')}",
                         f"{_f(base.get('peak_force_use'), 2)} / {_f(var.get('peak_force_use'), 2)}",
                         f"{_f(base.get('saturated_s'), 2)} / {_f(var.get('saturated_s'), 2)}"))
    return rows


def payload_table(suites: list[tuple[str, dict]], command: str) -> dict[str, str]:
    """The ``cueing-payload`` section from ``(suite label, suite.json)`` pairs (none with variants: none)."""
    rows = [r for label, result in suites for r in payload_rows(result, label)]
    if not rows:
        return {}
    head = ("suite", "algorithm", "variant", "held-out score, default payload", "held-out score, variant",
            "score cost", "limit violations (default / variant)", "peak force use", "saturated s")
    note = ("Every drive of each suite run twice: with the platform file's default payload and with the variant "
            "(`[variants]` in `configs/suites/stress.toml`, applied to both suites). Score: lower is better, so a "
            "positive cost is a worse score. Limit violations: over all the suite's drives. Peak force use: the "
            "largest leg force over the peak force of the drives; saturated s: the longest time any drive spent "
            "at its torque limit in one run.")
    return {"cueing-payload": "\n\n".join([table(head, rows), note, provenance(command)])}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--update", action="append", default=[], metavar="FILE",
                    help="a Markdown file whose generated sections to rewrite (repeatable)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--standard-json", help="take the standard suite's numbers from this suite.json")
    ap.add_argument("--stress-json", help="take the stress suite's numbers from this suite.json")
    ap.add_argument("--skip-stress", action="store_true", help="leave the stress table as it is")
    ap.add_argument("--beyond-json", help="take the beyond-the-suite numbers from this suite.json")
    ap.add_argument("--skip-beyond", action="store_true", help="leave the beyond-the-suite table as it is")
    ap.add_argument("--keep", help="keep the suite folders here (default: a temporary folder)")
    args = ap.parse_args(argv)
    sections: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="hil-results-") as tmp:
        base = Path(args.keep) if args.keep else Path(tmp)
        cmd = f"python tools/results.py --workers {args.workers}"
        if args.standard_json:
            std = json.loads(Path(args.standard_json).read_text())
            std_cmd = f"hil suite --algorithms {','.join(std['algorithms'])}` read by `{cmd} --standard-json"
        else:
            std = run_suite_json("standard", STANDARD_ALGOS, args.workers, base / "standard")
            std_cmd = cmd
        sections.update(standard_tables(std, std_cmd))
        if not args.skip_stress:
            if args.stress_json:
                st = json.loads(Path(args.stress_json).read_text())
                st_cmd = f"hil suite configs/suites/stress.toml` read by `{cmd} --stress-json"
            else:
                st = run_suite_json("stress", STRESS_ALGOS, args.workers, base / "stress")
                st_cmd = cmd
            sections.update(stress_tables(st, st_cmd))
            read = [f"--{k}-json" for k, v in (("standard", args.standard_json), ("stress", args.stress_json)) if v]
            payload_cmd = f"hil suite` (standard, stress) read by `{cmd} {' '.join(read)}" if read else cmd
            sections.update(payload_table([("standard", std), ("stress", st)], payload_cmd))
        if not args.skip_beyond:
            if args.beyond_json:
                bey = json.loads(Path(args.beyond_json).read_text())
                bey_cmd = (f"hil suite configs/suites/beyond.toml --algorithms {','.join(STRESS_ALGOS)}` read by "
                           f"`{cmd} --beyond-json")
            else:
                bey = run_suite_json("beyond", STRESS_ALGOS, args.workers, base / "beyond")
                bey_cmd = cmd
            sections.update(beyond_tables(bey, bey_cmd))
    for text in sections.values():
        print(text, end="\n\n")
    update_files(args.update, sections)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
