#!/usr/bin/env python3
"""Where the MPC loses to the bound: the gap split into horizon, prediction and formulation.

    python tools/gap.py [--suite standard] [--drives a,b,...] [--workers 2] [--solve-every 10]
                        [--check-drive NAME --check-every 5] [--no-oracle-rung]
                        [--json FILE] [--from-json FILE] [--update docs/results.md]

Offline (an ideal kinematic platform, as ``hil suite --offline``), for every drive of the suite
that has a bound (up to ``BOUND_MAX_S``), on the case's own platform, score weights and MPC
parameters (``[cueing.mpc]`` of the suite's config), the rungs from the offline optimum to the MPC:

``bound``          the whole drive as one QP (:func:`hil.cueing.bound.solve_bound`);
``rb:true``        the same QP over the MPC's horizon, receding, its future the drive's own
                   (:class:`hil.cueing.receding_bound.RecedingBound`), for the ``decay`` MPC's
                   horizon (3.08 s) and the preview MPC's (4.78 s);
``rb:decay``       the same with the ``decay`` reference's predicted future (3.08 s);
``rb:preview``     with the preview MPC's future (offline: ``oracle``, the drive's own, as
                   ``hil suite --offline`` resolves ``preview``), 4.78 s;
``mpc``, ``mpc:preview``  the MPC itself (:func:`hil.study.suite.run_case`, offline).

For each MPC the gap ``mpc - bound`` is split into **horizon** (``rb:true - bound``),
**prediction** (``rb:<its future> - rb:true``) and **formulation** (``mpc - rb:<its future>``: the
MPC's cost, its leg budgets and linearisation, its grid), in score and in % of the gap; per drive
and as train / held-out means. Writes the generated section ``cueing-gap`` (``tools/doc_tables.py``)
into every ``--update`` file; ``--json`` keeps the numbers (and is read back with ``--from-json``).

``--check-drive`` solves the receding rungs of one drive again every ``--check-every`` periods,
to show what solving every ``--solve-every`` periods (the plan applied in between) costs.
``--no-oracle-rung``: offline the preview MPC's future is the true one, and the receding QP with
the ``oracle`` prediction is the true-future rung (``tests/test_receding_bound.py``), so this
leaves that rung out and uses the true-future rung in its place (the table says so).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from doc_tables import provenance, table, update_files  # noqa: E402

#: The generated sections this command writes (tools/doc_tables.py).
SECTIONS = ("cueing-gap",)

#: The receding rungs: label -> (future, the MPC reference whose horizon the window has).
RUNGS = {"rb:true@decay": ("true", "decay"), "rb:decay": ("decay", "decay"),
         "rb:true@preview": ("true", "oracle"), "rb:preview": ("oracle", "oracle")}
#: The MPCs and their rungs: (MPC column, true-future rung, predicted-future rung).
LADDERS = (("mpc", "rb:true@decay", "rb:decay"), ("mpc:preview", "rb:true@preview", "rb:preview"))


def _case(suite, name: str):
    """(motion, manoeuvre, platform, score weights, MPC params, split) of a drive of the suite."""
    from hil.analysis.evaluation import DEFAULT_SCORE_WEIGHTS
    from hil.config.bench import load_bench_config, resolve_path
    from hil.platform.kinematics import load_platform
    from hil.study.suite import motion_manoeuvre, vehicle_motion

    file, split = {n: (f, s) for n, f, s in suite.scenarios}[name]
    mo = vehicle_motion(file, suite.config)
    cfg = load_bench_config(suite.config, [f"run.scenario={json.dumps(file)}", 'cueing.algorithm="mpc"'])
    platform = load_platform(resolve_path(cfg.platform.geometry))
    weights = cfg.metrics.score_weights or DEFAULT_SCORE_WEIGHTS
    mpc = {k: v for k, v in (cfg.cueing.table("mpc") or {}).items() if k != "reference"}
    return mo, motion_manoeuvre(name, mo), platform, weights, mpc, split, cfg.cueing.period_s


def bound_task(suite_name: str, name: str) -> dict:
    """The bound of a drive: its score and the channel weights the receding rungs use."""
    from hil.analysis.evaluation import CHANNELS, evaluate
    from hil.cueing.bound import BoundPlayback, solve_bound
    from hil.cueing.mpc_params import MpcParams
    from hil.study.suite import load_suite

    t0 = time.perf_counter()
    _mo, man, platform, weights, mpc, split, dt = _case(load_suite(suite_name), name)
    res = solve_bound(man.f_mps2, man.omega_radps, dt, platform, MpcParams.from_dict(mpc),
                      weights=[float(weights.get(c, 0.0)) for c in CHANNELS])
    m = evaluate(BoundPlayback(res, dt), man, platform, score_weights=weights).metrics
    return {"drive": name, "rung": "bound", "score": m["score"], "limit_violations": m["limit_violations"],
            "channel_costs": res.channel_weights.tolist(), "wall_s": time.perf_counter() - t0,
            "duration_s": float(man.t_s[-1] - man.t_s[0])}


def receding_task(suite_name: str, name: str, rung: str, channel_costs, solve_every: int,
                  reweight: int = 0) -> dict:
    """One receding rung of a drive (:data:`RUNGS`) with the bound's channel weights (its
    ``score``), then ``reweight`` times again with the weights of the score's IRLS at this rung's
    own error RMS (``w_c / (N_c RMS_c)``, ``RMS_c / N_c`` the run's ``score_channels``;
    ``scores_by_pass``): the bound's weights are tuned to the bound's errors, and the
    reweighted passes show how much a rung with larger errors depends on that."""
    import numpy as np

    from hil.analysis.evaluation import CHANNELS, evaluate
    from hil.cueing.bound import OUT_OF_SCORE, channel_costs as irls_costs, score_normalisation
    from hil.cueing.mpc_params import MpcParams
    from hil.cueing.receding_bound import RecedingBound
    from hil.study.suite import load_suite

    t0 = time.perf_counter()
    _mo, man, platform, weights, mpc, _split, dt = _case(load_suite(suite_name), name)
    future, ref = RUNGS[rung]
    params = MpcParams.from_dict({**mpc, "reference": ref})
    window = float(params.stage_lengths().sum())
    base = MpcParams.from_dict(mpc)
    norm = score_normalisation(man.f_mps2, man.omega_radps, dt, base.vestibular)[OUT_OF_SCORE]
    wc = np.array([float(weights.get(c, 0.0)) for c in CHANNELS])[OUT_OF_SCORE]
    costs = np.asarray(channel_costs, float)
    scores = []
    for _ in range(1 + max(0, reweight)):
        algo = RecedingBound(man.f_mps2, man.omega_radps, platform, dt, costs, base,
                             window_s=round(window / dt) * dt, future=future, solve_every=solve_every)
        m = evaluate(algo, man, platform, score_weights=weights).metrics
        scores.append(m["score"])
        ratio = np.array([m["score_channels"][c] for c in CHANNELS])[OUT_OF_SCORE]
        costs = irls_costs(wc, norm, ratio * norm)
    return {"drive": name, "rung": rung, "score": scores[0], "scores_by_pass": scores,
            "limit_violations": m["limit_violations"], "window_s": window, "solve_every": solve_every,
            "solves": algo.solves, "resolves": algo.resolves,
            "fallbacks": sum(v for k, v in algo.status_counts.items() if k != "ok"),
            "wall_s": time.perf_counter() - t0}


def mpc_task(suite_name: str, name: str, algorithm: str) -> dict:
    """The MPC on the drive, offline, through the suite's own case runner."""
    from hil.study.suite import load_suite, make_cases, run_case

    t0 = time.perf_counter()
    suite = load_suite(suite_name)
    case = make_cases(suite, [algorithm], mode="offline", scenarios=[name])[0]
    row = run_case(case)
    if row.get("error"):
        raise RuntimeError(f"{name} x {algorithm}: {row['error']}")
    return {"drive": name, "rung": algorithm, "score": row["score"], "limit_violations": row["limit_violations"],
            "wall_s": time.perf_counter() - t0}


def run(suite_name: str, drives, workers: int, solve_every: int, *, oracle_rung: bool = True,
        check_drive: str | None = None, check_every: int = 5, reweight: int = 0) -> dict:
    """Every rung of every drive; returns ``{"drives": {name: {"split", rung: row}}, ...}``."""
    from hil.study.suite import BOUND_MAX_S, load_suite, vehicle_motion

    suite = load_suite(suite_name)
    names = drives or suite.names()
    unknown = [n for n in names if n not in suite.names()]
    if check_drive is not None and check_drive not in names:
        unknown.append(check_drive)
    if unknown:
        raise SystemExit(f"gap.py: drive {unknown[0]!r} is not in suite {suite.file}; it has {', '.join(suite.names())}")
    split = {n: s for n, _f, s in suite.scenarios}
    keep = []
    for n in names:                  # the motion once here (cached), and only drives with a bound
        mo = vehicle_motion({m: f for m, f, _s in suite.scenarios}[n], suite.config)
        if mo["t_s"][-1] - mo["t_s"][0] <= BOUND_MAX_S:
            keep.append(n)
        else:
            print(f"{n}: no bound (longer than {BOUND_MAX_S:g} s), left out", flush=True)
    out = {n: {"split": split[n]} for n in keep}
    rungs = [r for r in RUNGS if oracle_rung or r != "rb:preview"]
    check: dict = {}
    checks: list = []
    failed: list = []
    t0 = time.perf_counter()
    with ProcessPoolExecutor(max_workers=workers) as ex:
        futs = [ex.submit(bound_task, suite_name, n) for n in keep]
        tasks = {f: (n, "bound") for f, n in zip(futs, keep)}
        for n in keep:
            for a in ("mpc", "mpc:preview"):
                futs.append(ex.submit(mpc_task, suite_name, n, a))
                tasks[futs[-1]] = (n, a)
        rb = []
        for f in futs[:len(keep)]:
            row = f.result()          # (a drive without its bound has no gap to split: the run stops)
            out[row["drive"]]["bound"] = row
            print(f"{row['drive']}: bound {row['score']:.3f} ({row['wall_s']:.0f} s)", flush=True)
            for r in rungs:
                rb.append(ex.submit(receding_task, suite_name, row["drive"], r, row["channel_costs"], solve_every,
                                    reweight))
                tasks[rb[-1]] = (row["drive"], r)
            if row["drive"] == check_drive:
                checks = [ex.submit(receding_task, suite_name, row["drive"], r, row["channel_costs"], check_every, reweight)
                          for r in rungs if r != "rb:preview"]
                tasks.update({f: (row["drive"], f"{r} (check)") for f, r in zip(checks, [r for r in rungs
                                                                                       if r != "rb:preview"])})
                rb += checks
        for f in futs[len(keep):] + rb:
            drive, rung = tasks[f]
            try:
                row = f.result()
            except Exception as exc:  # noqa: BLE001 - one rung that fails must not lose the others
                row = {"drive": drive, "rung": rung, "error": f"{type(exc).__name__}: {exc}"}
                print(f"{drive}: {rung} FAILED: {row['error']}", flush=True)
                failed.append(row)
                continue
            if f in checks:
                check[row["rung"]] = row
            else:
                out[row["drive"]][row["rung"]] = row
            print(f"{row['drive']}: {row['rung']} every {row.get('solve_every')} {row['score']:.3f} "
                  f"({row['wall_s']:.0f} s)", flush=True)
    return {"suite": suite.file, "drives": out, "solve_every": solve_every, "workers": workers,
            "oracle_rung": oracle_rung, "reweight": reweight, "check": {"drive": check_drive, "solve_every": check_every, "rungs": check},
            "failed": failed,
            "wall_s": time.perf_counter() - t0}


def _f(x) -> str | None:
    return None if x is None else f"{x:.3f}"


def _split_gap(d: dict, mpc: str, true_r: str, pred_r: str) -> dict | None:
    if pred_r == "rb:preview" and pred_r not in d:       # --no-oracle-rung: the oracle is the true future
        pred_r = true_r
    try:
        b, t, p, m = (d[k]["score"] for k in ("bound", true_r, pred_r, mpc))
    except KeyError:
        return None
    return {"bound": b, "true": t, "pred": p, "mpc": m, "gap": m - b,
            "horizon": t - b, "prediction": p - t, "formulation": m - p}


def tables(result: dict, command: str) -> str:
    """The ``cueing-gap`` section: per drive and train / held-out means, for each MPC; a receding
    rung's score is its first pass (the bound's channel weights)."""
    result = json.loads(json.dumps(result))
    for row in [r for d in result["drives"].values() for k, r in d.items() if k != "split"] + list(
            ((result.get("check") or {}).get("rungs") or {}).values()):
        if row.get("scores_by_pass"):
            row["score"] = row["scores_by_pass"][0]
    drives = result["drives"]
    head = ("drive", "split", "MPC", "bound", "receding, true future", "receding, predicted",
            "MPC score", "horizon", "prediction", "formulation")

    def pct(x, gap):
        return f"{x:+.3f} ({100 * x / gap:+.0f} %)" if gap > 1e-9 else f"{x:+.3f}"

    rows = []
    for mpc, true_r, pred_r in LADDERS:
        for n, d in drives.items():
            g = _split_gap(d, mpc, true_r, pred_r)
            if g is not None:
                rows.append((n, d["split"], f"`{mpc}`", _f(g["bound"]), _f(g["true"]), _f(g["pred"]), _f(g["mpc"]),
                             pct(g["horizon"], g["gap"]), pct(g["prediction"], g["gap"]),
                             pct(g["formulation"], g["gap"])))
    for mpc, true_r, pred_r in LADDERS:
        for split in ("train", "heldout"):
            gs = [g for d in drives.values() if d["split"] == split
                  for g in [_split_gap(d, mpc, true_r, pred_r)] if g is not None]
            if not gs:
                continue
            mean = {k: sum(g[k] for g in gs) / len(gs) for k in gs[0]}
            rows.append((f"**mean {split}** ({len(gs)})", split, f"`{mpc}`", _f(mean["bound"]), _f(mean["true"]),
                         _f(mean["pred"]), _f(mean["mpc"]), pct(mean["horizon"], mean["gap"]),
                         pct(mean["prediction"], mean["gap"]), pct(mean["formulation"], mean["gap"])))
    viol = sum(int(r.get("limit_violations") or 0) for d in drives.values() for k, r in d.items() if k != "split")
    fallbacks = sum(int(r.get("fallbacks") or 0) for d in drives.values() for k, r in d.items() if k != "split")
    resolves = sum(int(r.get("resolves") or 0) for d in drives.values() for k, r in d.items() if k != "split")
    walls = {k: sum(d[k]["wall_s"] for d in drives.values() if k in d) for k in ("bound", *RUNGS, "mpc", "mpc:preview")
             if any(k in d for d in drives.values())}
    dur = sum(d["bound"]["duration_s"] for d in drives.values() if "bound" in d)
    runtime = ", ".join(f"{k} {v / max(dur, 1e-9):.2f}" for k, v in walls.items())
    note = (f"Offline: an ideal kinematic platform, so the MPC's scores differ from the full-bench ones "
            f"above. Drives: {', '.join(drives)} ({dur:.0f} s in all). Receding rungs solve every "
            f"{result['solve_every']} periods. Limit violations over every row: {viol}; receding QPs "
            f"that fell back to the last plan: {fallbacks}; periods between two solves whose held "
            f"plan's move left a limit, solved again: {resolves}. Wall time per drive second (s/s, one worker"
            f"{', every reweighting pass' if result.get('reweight') else ''}): {runtime}.")
    if result.get("reweight"):
        means = []
        for r in RUNGS:
            for split in ("train", "heldout"):
                rows_r = [d[r] for d in drives.values() if d["split"] == split and r in d and d[r].get("scores_by_pass")]
                if rows_r:
                    first = sum(x["scores_by_pass"][0] for x in rows_r) / len(rows_r)
                    last = sum(x["scores_by_pass"][-1] for x in rows_r) / len(rows_r)
                    means.append(f"{r} {split} {first:.3f} → {last:.3f}")
        note += (f" The receding rungs above use the bound's final channel weights; reweighted "
                 f"{result['reweight']} time(s) at each rung's own error RMS (the score's IRLS, `--reweight`) "
                 f"their means go: {', '.join(means)}.")
    if not result.get("oracle_rung", True):
        note += (" The preview MPC's predicted rung is its true-future rung: offline its preview is the "
                 "drive's true future (`oracle`), and the receding QP with the `oracle` prediction is the "
                 "true-future rung (`tests/test_receding_bound.py`), so it was not solved twice.")
    if result.get("failed"):
        note += (" Rungs that failed (their drives are left out of the table and the means): "
                 + "; ".join(f"{r['drive']} {r['rung']}: {r['error']}" for r in result["failed"]) + ".")
    chk = result.get("check") or {}
    if chk.get("rungs"):
        d = drives[chk["drive"]]
        parts = [f"{r} {_f(d[r]['score'])} → {_f(row['score'])}" for r, row in chk["rungs"].items() if r in d]
        note += (f" Solving every {chk['solve_every']} periods instead of {result['solve_every']} on "
                 f"{chk['drive']}: {', '.join(parts)}.")
    return "\n\n".join([table(head, rows), note,
                        provenance(command, f"Wall time {result['wall_s']:.0f} s on {result['workers']} workers.")])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--suite", default="standard")
    ap.add_argument("--drives", help="comma-separated drives of the suite (default: every drive with a bound)")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--solve-every", type=int, default=10, help="periods between the receding QPs (default 10)")
    ap.add_argument("--check-drive", help="solve this drive's receding rungs again every --check-every periods")
    ap.add_argument("--check-every", type=int, default=5)
    ap.add_argument("--no-oracle-rung", action="store_true",
                    help="use the true-future rung for the preview MPC's oracle rung (identical offline)")
    ap.add_argument("--reweight", type=int, default=0,
                    help="IRLS passes of each receding rung at its own error RMS after the bound's weights (default 0)")
    ap.add_argument("--json", help="write the numbers to this file")
    ap.add_argument("--from-json", help="make the table from an earlier --json file instead of running")
    ap.add_argument("--update", action="append", default=[], metavar="FILE",
                    help="a Markdown file whose cueing-gap section to rewrite (repeatable)")
    args = ap.parse_args(argv)
    if args.from_json:
        result = json.loads(Path(args.from_json).read_text())
        cmd = result.get("command", "python tools/gap.py")
    else:
        drives = [d for d in (args.drives or "").split(",") if d]
        cmd = f"python tools/gap.py --suite {args.suite} --workers {args.workers} --solve-every {args.solve_every}"
        if drives:
            cmd += f" --drives {','.join(drives)}"
        os.environ.setdefault("OMP_NUM_THREADS", "1")
        if args.check_drive:
            cmd += f" --check-drive {args.check_drive} --check-every {args.check_every}"
        if args.no_oracle_rung:
            cmd += " --no-oracle-rung"
        if args.reweight:
            cmd += f" --reweight {args.reweight}"
        result = run(args.suite, drives, args.workers, args.solve_every, oracle_rung=not args.no_oracle_rung,
                     check_drive=args.check_drive, check_every=args.check_every, reweight=args.reweight)
        result["command"] = cmd
        if args.json:
            Path(args.json).write_text(json.dumps(result, indent=1) + "\n")
    text = tables(result, cmd)
    print(text)
    update_files(args.update, {"cueing-gap": text})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
