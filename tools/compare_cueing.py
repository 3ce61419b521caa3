"""Compare cueing algorithms (MPC vs classical washout) offline on the synthetic manoeuvres.

Each algorithm runs on an ideal kinematic platform (:func:`hil.analysis.evaluation.evaluate`); the MPC
gets the true future motion as preview (its reference method decides whether it uses it).

    python tools/compare_cueing.py [--manoeuvres accel_step,braking,...] [--algorithms mpc,washout]
                                   [--json PATH] [--dt 0.01]

Prints a table (manoeuvre × algorithm: mean NRMS error, per-channel NRMS, limit violations,
solve p99) and with ``--json`` writes
``{"manoeuvres": {NAME: {ALGO: {"mean_nrms_error", "limit_violations", "channels", ...}}}}``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import hil.cueing
from hil.analysis.evaluation import CHANNELS, evaluate
from hil.platform.kinematics import load_platform
from hil.scenario.manoeuvres import NAMES, manoeuvre

DEFAULT_MANOEUVRES = ("accel_step", "accel_ramp", "braking", "sine_steer", "lane_change")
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
    ap.add_argument("--platform", default=None, help="platform TOML (default: the Moog 6DOF2000E config)")
    ap.add_argument("--json", type=Path, default=None, help="write the results as JSON here")
    args = ap.parse_args(argv)
    names = list(NAMES) if args.manoeuvres == "all" else [n.strip() for n in args.manoeuvres.split(",") if n.strip()]
    cfg = load_platform(args.platform)
    algos = []
    for name in [a.strip() for a in args.algorithms.split(",") if a.strip()]:
        try:
            hil.cueing.create(name, {}, cfg, args.dt)
            algos.append(name)
        except ImportError as exc:
            print(f"note: cueing algorithm {name!r} is not importable ({exc}); skipped", file=sys.stderr)
    results: dict[str, dict[str, dict]] = {}
    header = (f"{'manoeuvre':<13} {'algorithm':<8} {'meanNRMS':>8} "
              + " ".join(f"{SHORT[c]:>6}" for c in CHANNELS) + f" {'viol':>5} {'p99 ms':>7} {'run s':>6}")
    print(header)
    print("-" * len(header))
    for mname in names:
        man = manoeuvre(mname, args.dt)
        results[mname] = {}
        for aname in algos:
            algo = hil.cueing.create(aname, {}, cfg, args.dt)
            t0 = time.perf_counter()
            ev = evaluate(algo, man, cfg)
            wall = time.perf_counter() - t0
            m = ev.metrics
            m["wall_time_s"] = wall
            results[mname][aname] = m
            print(f"{mname:<13} {aname:<8} {_fmt(m['mean_nrms_error']):>8} "
                  + " ".join(_fmt(m["channels"][c]["nrms_error"]) for c in CHANNELS)
                  + f" {m['limit_violations']:>5d} {m.get('solve_ms', {}).get('p99', float('nan')):7.2f}"
                  + f" {wall:6.1f}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps({"manoeuvres": results, "dt_s": args.dt,
                                         "platform": str(cfg.source)}, indent=2))
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
