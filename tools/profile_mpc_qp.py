#!/usr/bin/env python3
"""Where the MPC's QP time goes: PIQP solve time and iterations of each axis group's QP.

    python tools/profile_mpc_qp.py [--manoeuvre NAME] [--steps N] [--set KEY=VALUE ...]

Runs the MPC (default parameters, or ``--set grid=[[3,0.01],[5,0.2]]`` style overrides of
``[cueing.mpc]`` keys, values in TOML/JSON syntax) on a manoeuvre and reports, per axis group
(:func:`hil.cueing.mpc_model.axis_groups`), the QP size, the solve time p50/p99 (ms) and the
interior-point iterations p50/p99, then the same for the sum over groups and for the whole step
(references, leg budgets, vectors, limit check). This is where a faster formulation has to start
(README, "Performance"). It profiles PIQP, so the active-set hot start is off unless
``--set hot_start=true`` is given (then the times are the hot start's, the iterations PIQP's last).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.scenario import manoeuvres  # noqa: E402
from hil.cueing.base import VehicleMotion  # noqa: E402
from hil.cueing.mpc import create  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--manoeuvre", default="mixed_drive")
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE")
    args = ap.parse_args(argv)
    params = {}
    for item in args.set:
        key, _, value = item.partition("=")
        if not _:
            ap.error(f"--set: expected KEY=VALUE, found {item!r}")
        params[key.strip()] = json.loads(value)
    params.setdefault("hot_start", False)      # PIQP's cost per group QP (the hot start skips it)
    mpc = create(params, None, 0.01)
    man = manoeuvres.manoeuvre(args.manoeuvre, 0.01)
    times, iters, steps = [], [], []
    for k in range(min(args.steps, len(man.t_s))):
        spt = mpc.step(VehicleMotion(man.f_mps2[k], man.omega_radps[k]))
        if all(s.last_status is not None for s in mpc.subproblems):
            times.append([s.last_time_s for s in mpc.subproblems])
            iters.append([s.solver.result.info.iter for s in mpc.subproblems])
        steps.append(spt.solve_time_s)
    t, it = np.array(times) * 1e3, np.array(iters)
    print(f"MPC {args.manoeuvre}: {len(steps)} steps, {len(mpc.h_s)} stages over {mpc.horizon_s:.2f} s, "
          f"statuses {dict(mpc.status_counts)}")
    print(f"{'':14s}{'vars':>6s}{'eq':>6s}{'ineq':>6s}{'p50 ms':>9s}{'p99 ms':>9s}{'iter p50':>10s}{'p99':>5s}")
    for g, sub in enumerate(mpc.subproblems):
        qp = sub.qp
        print(f"{sub.group.name:14s}{qp.n_var:6d}{qp.A.shape[0]:6d}{qp.G.shape[0]:6d}"
              f"{np.median(t[:, g]):9.3f}{np.percentile(t[:, g], 99):9.3f}"
              f"{np.median(it[:, g]):10.0f}{np.percentile(it[:, g], 99):5.0f}")
    tot = t.sum(axis=1)
    print(f"{'all QPs':14s}{mpc.n_var:6d}{'':12s}{np.median(tot):9.3f}{np.percentile(tot, 99):9.3f}")
    st = np.array(steps) * 1e3
    print(f"{'whole step':14s}{'':18s}{np.median(st):9.3f}{np.percentile(st, 99):9.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
