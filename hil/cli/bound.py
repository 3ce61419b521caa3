"""``hil bound SCENARIO``: the offline optimum of a drive, and each algorithm's gap to it.

``SCENARIO`` is an offline manoeuvre name (``hil.scenario.manoeuvres``: accel_step, lane_change, ...),
a motion CSV (:func:`hil.scenario.manoeuvres.load_motion_csv`), a telemetry scenario, or a driven
scenario (path-following or open-loop), whose vehicle motion comes from one bench run of it
(:func:`hil.study.suite.vehicle_motion`, cached: the vehicle model does not see the platform).

The bound (:func:`hil.cueing.bound.solve_bound`) and every algorithm of ``--algorithms`` run on
the ideal platform of :func:`hil.analysis.evaluation.evaluate` and are scored alike; ``--json``
writes ``{"scenario", "bound": metrics, "algorithms": {name: metrics}}``.
"""

from __future__ import annotations

import argparse
import json
import math
from pathlib import Path

import numpy as np

from hil.config.files import write_text
from hil.errors import ConfigError


def load_drive(name: str, dt_s: float):
    """A :class:`hil.scenario.manoeuvres.Manoeuvre` for ``name`` (see the module docstring)."""
    from hil.scenario import manoeuvres

    if name in manoeuvres.NAMES:
        return manoeuvres.manoeuvre(name, dt_s)
    if name.endswith(".csv"):
        return manoeuvres.load_motion_csv(name)
    from hil.scenario.scenarios import load_scenario

    sc = load_scenario(name)
    if sc.kind == "udp":
        raise ConfigError(f"{sc.name}: a live UDP scenario has no motion to bound offline; bound the recording a "
                          "live run writes (udp_recording.csv, a telemetry file)", key="scenario")
    if sc.kind != "telemetry":
        # a driven scenario: the driver and vehicle FMU run alone (cached; the vehicle model does
        # not see the platform, so the motion is the same for every cueing algorithm)
        from hil.scenario.scenarios import scenario_path
        from hil.study.suite import motion_manoeuvre, vehicle_motion

        return motion_manoeuvre(sc.name, vehicle_motion(str(scenario_path(name))))
    n = int(math.floor(sc.duration_s / dt_s + 1e-9)) + 1
    t = np.arange(n) * dt_s
    ms = [sc.motion_at(float(tk)) for tk in t]
    return manoeuvres.Manoeuvre(sc.name, t, np.array([m.specific_force_mps2 for m in ms]),
                                np.array([m.angular_velocity_radps for m in ms]),
                                np.array([m.euler_rad for m in ms]), np.array([m.velocity_mps for m in ms]))


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="hil bound", description=__doc__.splitlines()[0])
    ap.add_argument("scenario")
    ap.add_argument("--algorithms", default="mpc,washout,optimal_washout,adaptive_washout",
                    help="comma-separated algorithms to score against the bound; mpc:METHOD is the MPC with that "
                         "reference (e.g. mpc:preview, the true future here) ('' for none)")
    ap.add_argument("--dt", type=float, default=0.01, help="cueing period, s")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)

    import hil.cueing
    from hil.study.suite import split_variant
    from hil.analysis.evaluation import evaluate
    from hil.cueing.bound import BoundPlayback, solve_bound
    from hil.platform.kinematics import load_platform

    cfg = load_platform()
    man = load_drive(args.scenario, args.dt)
    from hil.study.suite import BOUND_MAX_S
    if man.t_s[-1] - man.t_s[0] > BOUND_MAX_S:
        raise ConfigError(f"{args.scenario}: the drive is {man.t_s[-1] - man.t_s[0]:g} s long; the bound's one QP "
                          f"over the whole drive is solved for drives up to {BOUND_MAX_S:g} s", key="scenario")
    res = solve_bound(man.f_mps2, man.omega_radps, args.dt, cfg)
    bound = evaluate(BoundPlayback(res, args.dt), man, cfg).metrics
    bound["solve_time_s"] = res.solve_time_s
    bound["n_var"] = res.n_var
    out = {"scenario": args.scenario, "bound": bound, "algorithms": {}}

    def key(m):
        return m.get("score", m.get("mean_nrms_error"))

    label = "score" if "score" in bound else "mean NRMS"
    print(f"{args.scenario}: bound {label} {key(bound):.4f} ({res.n_var} variables, {res.solve_time_s:.1f} s), "
          f"limit violations {bound['limit_violations']}")
    for name in [a.strip() for a in args.algorithms.split(",") if a.strip()]:
        algo_name, ref = split_variant(name)             # "mpc:preview": the MPC with that reference
        algo = hil.cueing.create(algo_name, {"reference": ref} if ref else {}, cfg, args.dt, source=man)
        hil.cueing.check_preview(algo, man)
        m = evaluate(algo, man, cfg).metrics
        out["algorithms"][name] = m
        gap = key(m) / key(bound) - 1.0 if key(bound) else float("nan")
        flag = "  << better than the bound: a bug in the bound or the score" if key(m) < key(bound) - 1e-9 else ""
        print(f"  {name:<18} {label} {key(m):.4f}  gap to bound {100 * gap:+.0f} %  "
              f"violations {m['limit_violations']}{flag}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        write_text(args.json, json.dumps(out, indent=2, default=float), what="JSON report")
    return 0
