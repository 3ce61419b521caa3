"""Compare cueing algorithms offline on the synthetic manoeuvres, with the offline optimum as the bound.

Each algorithm runs on an ideal kinematic platform (:func:`hil.analysis.evaluation.evaluate`); the MPC
gets the true future motion as preview (its reference method decides whether it uses it). An
algorithm is ``NAME`` or ``mpc:REFERENCE`` (``mpc:oracle``, ``mpc:bicycle_ramp``...); a reference a
manoeuvre cannot serve is an error before the run (:func:`hil.cueing.check_preview`). ``bound`` is
the offline optimum (:mod:`hil.cueing.bound`).

    python tools/compare_cueing.py [--manoeuvres accel_step,braking,...] [--algorithms mpc,washout,bound]
                                   [--mpc-grid "3x0.01,3x0.05,2x0.2,7x0.36"] [--json PATH] [--dt 0.01]

Prints a table (manoeuvre × algorithm: the run score (``hil.analysis.evaluation``, ``docs/metrics.md``), false-cue
seconds, mean NRMS error, per-channel NRMS, limit violations, solve p99) and with ``--json`` writes
``{"manoeuvres": {NAME: {ALGO: {"score", "false_cue_s", "mean_nrms_error", "limit_violations", ...}}}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import hil.cueing
from hil.analysis.evaluation import CHANNELS, evaluate
from hil.cueing.bound import BoundPlayback, solve_bound
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import NAMES, manoeuvre

DEFAULT_MANOEUVRES = ("accel_step", "accel_ramp", "braking", "sine_steer", "lane_change")


def _grid(text: str | None):
    if not text:
        return None
    out = []
    for part in text.split(","):
        c, _, h = part.partition("x")
        out.append([int(c), float(h)])
    return out


def _make(spec: str, cfg, dt: float, grid, source=None):
    from hil.study.suite import split_variant

    name, ref = split_variant(spec)
    params = {}
    if name == "mpc":
        if ref:
            params["reference"] = ref
        if grid:
            params["grid"] = grid
    return hil.cueing.create(name, params, cfg, dt, source=source)
SHORT = {"felt_f_x": "f_x", "felt_f_y": "f_y", "felt_f_z": "f_z",
         "felt_omega_x": "w_x", "felt_omega_y": "w_y", "felt_omega_z": "w_z"}


def _fmt(v) -> str:
    return "   -  " if v is None else f"{v:6.3f}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manoeuvres", default=",".join(DEFAULT_MANOEUVRES),
                    help=f"comma-separated, from {', '.join(NAMES)} (or 'all')")
    ap.add_argument("--algorithms", default="mpc,washout")
    ap.add_argument("--dt", type=float, default=0.01, help="cueing period, s")
    ap.add_argument("--mpc-grid", default=None, help="MPC horizon grid as COUNTxSTAGE_S,... (default: the MPC's)")
    ap.add_argument("--platform", default=None, help="platform TOML (default: the Moog 6DOF2000E config)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    names = list(NAMES) if args.manoeuvres == "all" else [n.strip() for n in args.manoeuvres.split(",") if n.strip()]
    cfg = load_platform(args.platform)
    algos = [a.strip() for a in args.algorithms.split(",") if a.strip()]
    grid = _grid(args.mpc_grid)
    results: dict[str, dict[str, dict]] = {}
    header = (f"{'manoeuvre':<13} {'algorithm':<18} {'score':>6} {'fc s':>5} {'NRMS':>6} "
              + " ".join(f"{SHORT[c]:>6}" for c in CHANNELS) + f" {'viol':>5} {'p99 ms':>7} {'run s':>6}")
    print(header)
    print("-" * len(header))
    for mname in names:
        man = manoeuvre(mname, args.dt)
        results[mname] = {}
        for aname in algos:
            t0 = time.perf_counter()
            if aname == "bound":
                res = solve_bound(man.f_mps2, man.omega_radps, args.dt, cfg)
                algo = BoundPlayback(res, args.dt)
            else:
                algo = _make(aname, cfg, args.dt, grid, source=man)
                hil.cueing.check_preview(algo, man)
            ev = evaluate(algo, man, cfg)
            wall = time.perf_counter() - t0
            m = ev.metrics
            m["wall_time_s"] = wall
            m["false_cue_s"] = (m.get("false_cue_s") or {}).get("total")   # the run score's, total
            results[mname][aname] = m
            p99 = m.get("solve_ms", {}).get("p99", float("nan")) if aname != "bound" else float("nan")
            print(f"{mname:<13} {aname:<18} {m['score']:6.3f} {m['false_cue_s']:5.2f} {_fmt(m['mean_nrms_error'])} "
                  + " ".join(_fmt(m["channels"][c]["nrms_error"]) for c in CHANNELS)
                  + f" {m['limit_violations']:>5d} {p99:7.2f} {wall:6.1f}")
    print()
    print(f"{'mean over manoeuvres':<32} {'score':>6} {'fc s':>6} {'gap to bound':>12}")
    bound_mean = (sum(results[m]["bound"]["score"] for m in names) / len(names)) if "bound" in algos else None
    for aname in algos:
        sc = sum(results[m][aname]["score"] for m in names) / len(names)
        fc = sum(results[m][aname]["false_cue_s"] for m in names) / len(names)
        gap = f"{100 * (sc / bound_mean - 1):+11.0f}%" if bound_mean else "       -"
        print(f"{aname:<32} {sc:6.3f} {fc:6.2f} {gap}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"manoeuvres": results, "dt_s": args.dt,
                                         "platform": str(cfg.source)}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
