"""Benchmark of the MPC cueing algorithm: QP solve times, and OSQP on the identical QPs.

Runs the default MPC (100 Hz, non-uniform horizon >= 2 s) over a long manoeuvre
(``hil.scenario.manoeuvres`` "mixed_drive" by default), records every QP it solved (one per axis group
and step), reports the QP solve time per step (p50/p99/max of the QP solves alone, all groups:
the active-set hot start, and PIQP where it hands over; and of the whole step) and how many group
QPs each solved; then the same run with ``hot_start = false`` (PIQP alone) for comparison; then
re-solves a sample of the identical steps' QPs with a fresh PIQP
and with OSQP at matching accuracy (``--osqp-eps``, polishing on; checked by the objective
difference) and reports ``osqp_time_ratio`` = median OSQP time / median PIQP time per step on
those QPs, the largest difference of the full objectives (with the cost constant) relative to
the step's cost or 1, whichever is larger (at rest the cost is ~0), and each solver's largest
KKT residuals (:func:`kkt_residuals`: primal and dual feasibility, stationarity,
complementarity), which say which of two disagreeing solutions is the optimum. Timings are wall
clock on a possibly shared machine: compare ratios.

Usage::

    python tools/bench_mpc.py [--manoeuvre NAME] [--steps N] [--osqp-samples K] [--json PATH]
                              [--platform-model kinematic|rigid_body [--payload FILE]]
                              [--sickness-weight W]

``--sickness-weight`` sets ``[cueing.mpc] sickness_weight`` (the sickness term's QPs: more states
per group, the same structure).

``--platform-model`` (default: the bench's, ``[platform] model``, the rigid body) is the platform the
MPC plans for: with its actuator model (``rigid_body``) the group QPs have the force rows
(:class:`hil.cueing.mpc.ForceRows`); ``--payload`` replaces its ``[payload]``.

BLAS is kept to one thread, as in the bench (``hil.bench.bench.Bench.run``).
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np
import osqp
import piqp
import scipy.sparse as sp
from threadpoolctl import threadpool_limits

from hil.scenario import manoeuvres
from hil.cueing import mpc_qp
from hil.cueing.base import VehicleMotion
from hil.cueing.mpc import create, new_solver


def kkt_residuals(qp, c, b, h_l, h_u, x, lam) -> dict[str, float]:
    """The KKT residuals of a solution ``x`` with multipliers ``lam`` of the QP
    ``min 1/2 x'Px + c'x  s.t.  Ax = b, h_l <= Gx <= h_u, x_l <= x <= x_u``, its constraints
    stacked as ``lo <= [A; G; I] x <= hi`` with one multiplier per row (> 0: the upper bound
    pushes, < 0: the lower): primal feasibility (largest bound violation), dual feasibility
    (largest multiplier on an infinite bound), stationarity (``|Px + c + [A; G; I]' lam|_inf``) and
    complementarity (largest multiplier times its distance to the bound it pushes on)."""
    rows = sp.vstack([qp.A, qp.G, sp.eye(qp.n_var)]).tocsr()
    lo, hi = np.concatenate([b, h_l, qp.x_l]), np.concatenate([b, h_u, qp.x_u])
    ax = rows @ x
    up, down = np.maximum(lam, 0.0), np.maximum(-lam, 0.0)
    fin_hi, fin_lo = np.isfinite(hi), np.isfinite(lo)
    return {"primal": float(np.max(np.maximum(0.0, np.maximum(lo - ax, ax - hi)))),
            "dual": float(max(np.max(up[~fin_hi], initial=0.0), np.max(down[~fin_lo], initial=0.0))),
            "stationarity": float(np.max(np.abs(qp.P @ x + c + rows.T @ lam))),
            "complementarity": float(max(np.max(up[fin_hi] * (hi[fin_hi] - ax[fin_hi]), initial=0.0),
                                         np.max(down[fin_lo] * (ax[fin_lo] - lo[fin_lo]), initial=0.0)))}


def piqp_multipliers(result) -> np.ndarray:
    """PIQP's multipliers in :func:`kkt_residuals`' row order and sign (``y``; ``z_u - z_l``;
    ``z_bu - z_bl``)."""
    r = result
    return np.concatenate([np.asarray(r.y), np.asarray(r.z_u) - np.asarray(r.z_l),
                           np.asarray(r.z_bu) - np.asarray(r.z_bl)])


def _worst(acc: dict[str, float], new: dict[str, float]) -> None:
    for k, v in new.items():
        acc[k] = max(acc.get(k, 0.0), v)


def _pct(a_ms: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(a_ms, 50)), "p99": float(np.percentile(a_ms, 99)),
            "max": float(np.max(a_ms))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--manoeuvre", default="mixed_drive")
    ap.add_argument("--steps", type=int, default=0, help="limit the number of steps (0: all)")
    ap.add_argument("--osqp-samples", type=int, default=60)
    ap.add_argument("--osqp-eps", type=float, default=1e-9,
                    help="OSQP eps_abs = eps_rel (ADMM needs far tighter settings than PIQP's "
                         "1e-6 to reach the same objective; the relative difference is reported)")
    ap.add_argument("--json", dest="json_path")
    ap.add_argument("--grid", default=None,
                    help="horizon grid COUNTxSTAGE_S,... (default: the MPC's default, >= 3 s)")
    ap.add_argument("--no-piqp-only", action="store_true", help="skip the hot_start = false run")
    ap.add_argument("--sickness-weight", type=float, default=0.0,
                    help="[cueing.mpc] sickness_weight (default 0: the sickness term off)")
    from hil.config.bench import PlatformParams
    ap.add_argument("--platform-model", choices=("kinematic", "rigid_body"), default=PlatformParams().model,
                    help="the platform the MPC plans for (default: the bench's; rigid_body: with the actuator-force rows)")
    ap.add_argument("--payload", default=None, help="payload file replacing the platform's [payload]")
    args = ap.parse_args(argv)
    if args.osqp_samples < 1:
        ap.error(f"--osqp-samples: expected >= 1, found {args.osqp_samples}")
    if not (np.isfinite(args.sickness_weight) and args.sickness_weight >= 0.0):
        ap.error(f"--sickness-weight: expected a finite number >= 0, found {args.sickness_weight}")
    from hil.platform.kinematics import load_platform

    platform = load_platform(model=args.platform_model, payload=args.payload)

    threadpool_limits(limits=1, user_api="blas")
    extra = {}
    if args.grid:
        extra["grid"] = [[int(c), float(h)] for c, _, h in (part.partition("x") for part in args.grid.split(","))]
    if args.sickness_weight:
        extra["sickness_weight"] = args.sickness_weight
    man = manoeuvres.manoeuvre(args.manoeuvre, 0.01)
    n = len(man.t_s) if args.steps <= 0 else min(args.steps, len(man.t_s))
    motions = [VehicleMotion(man.f_mps2[k], man.omega_radps[k]) for k in range(n)]
    # PIQP alone first (its timings), then the default MPC with the hot start (its QPs kept)
    piqp_step_s, piqp_qp_s = [], []
    if not args.no_piqp_only:
        piqp_only = create({"hot_start": False, **extra}, platform, 0.01)
        for m in motions:
            spt = piqp_only.step(m)
            piqp_step_s.append(spt.solve_time_s)
            piqp_qp_s.append(piqp_only.last_qp_time_s)
    mpc = create(dict(extra), platform, 0.01)
    step_s, qp_s, vectors, constants = [], [], [], []
    for m in motions:
        spt = mpc.step(m)
        step_s.append(spt.solve_time_s)
        qp_s.append(mpc.last_qp_time_s)
    qp_ms, step_ms = np.array(qp_s) * 1e3, np.array(step_s) * 1e3
    # the QP vectors of the same run, recomputed (outside the timing) for the cross-check
    check = create(dict(extra), platform, 0.01)
    for m in motions:
        check.step(m)
        vectors.append([sub.last_vectors for sub in check.subproblems])
        constants.append([sub.cost_constant() for sub in check.subproblems])

    # identical QPs, PIQP again (fresh solvers, same settings) and OSQP at matching accuracy
    prm = mpc.params
    idx = [i for i in np.linspace(0, n - 1, min(args.osqp_samples, n)).astype(int)
           if all(v is not None for v in vectors[i])]
    piqp_t, osqp_t, rel, absd = [], [], [], []
    kkt_piqp: dict[str, float] = {}
    kkt_osqp: dict[str, float] = {}
    n_osqp_unsolved = 0
    solvers = []
    for g, sub in enumerate(mpc.subproblems):
        qp = sub.qp
        ps = new_solver(prm)
        c, b, h_l, h_u = vectors[idx[0]][g]
        ps.setup(qp.P, c, qp.A, b, qp.G, h_l, h_u, qp.x_l, qp.x_u)
        a_all = sp.vstack([qp.A, qp.G, sp.eye(qp.n_var)]).tocsc()
        os_ = osqp.OSQP()
        os_.setup(sp.triu(qp.P).tocsc(), c, a_all, np.concatenate([b, h_l, qp.x_l]),
                  np.concatenate([b, h_u, qp.x_u]), eps_abs=args.osqp_eps, eps_rel=args.osqp_eps,
                  max_iter=400000, polishing=True, verbose=False)
        solvers.append((qp, ps, os_))
    for i in idx:
        t_p = t_o = 0.0
        f_p = f_o = 0.0
        ok = True
        for g, (qp, ps, os_) in enumerate(solvers):
            c, b, h_l, h_u = vectors[i][g]
            ps.update(c=c, b=b, h_l=h_l, h_u=h_u)
            t0 = time.perf_counter()
            st = ps.solve()
            t_p += time.perf_counter() - t0
            if st != piqp.PIQP_SOLVED:
                ok = False
                continue
            z_p = np.array(ps.result.x)
            os_.update(q=c, l=np.concatenate([b, h_l, qp.x_l]), u=np.concatenate([b, h_u, qp.x_u]))
            t0 = time.perf_counter()
            res = os_.solve()
            t_o += time.perf_counter() - t0
            if res.info.status_val not in (1, 2):           # solved / solved inaccurate
                n_osqp_unsolved += 1
                ok = False
                continue
            _worst(kkt_piqp, kkt_residuals(qp, c, b, h_l, h_u, z_p, piqp_multipliers(ps.result)))
            _worst(kkt_osqp, kkt_residuals(qp, c, b, h_l, h_u, res.x, np.asarray(res.y)))
            k0 = constants[i][g]   # full cost = objective + constant (>= 0): the ratio is meaningful
            f_p += mpc_qp.objective(qp, z_p, c) + k0
            f_o += mpc_qp.objective(qp, res.x, c) + k0
        piqp_t.append(t_p)
        if not ok:
            continue
        osqp_t.append(t_o)
        absd.append(abs(f_p - f_o))
        # relative to the step's cost, or to 1 where the cost is below 1 (at rest, ~0: a ratio
        # to it would magnify solver noise; the absolute difference is what matters there)
        rel.append(abs(f_p - f_o) / max(f_o, 1.0))
    ratio = float(np.median(osqp_t) / np.median(piqp_t))
    counts = dict(mpc.solver_counts)
    out = {
        "solve_ms": _pct(qp_ms),
        "step_ms": _pct(step_ms),
        "qp_solves": counts,
        "hot_start_hit_rate": counts.get("hot", 0) / max(1, sum(counts.values())),
        "piqp_only_solve_ms": _pct(np.array(piqp_qp_s) * 1e3) if piqp_qp_s else {},
        "piqp_only_step_ms": _pct(np.array(piqp_step_s) * 1e3) if piqp_step_s else {},
        "osqp_time_ratio": ratio,
        "objective_rel_diff": float(np.max(rel)) if rel else float("nan"),
        "objective_abs_diff_max": float(np.max(absd)) if absd else float("nan"),
        "kkt_max": {"piqp": kkt_piqp, "osqp": kkt_osqp},
        "manoeuvre": args.manoeuvre, "steps": n, "sickness_weight": args.sickness_weight, "stages": len(mpc.h_s),
        "horizon_s": float(mpc.horizon_s), "variables": int(mpc.n_var),
        "groups": {sub.group.name: int(sub.qp.n_var) for sub in mpc.subproblems},
        "status_counts": dict(mpc.status_counts), "osqp_samples": len(idx),
        "osqp_unsolved": n_osqp_unsolved,
        "piqp_resolve_ms_p50": float(np.median(piqp_t) * 1e3),
        "osqp_ms_p50": float(np.median(osqp_t) * 1e3),
    }
    print(f"MPC {args.manoeuvre}: {n} steps, {len(mpc.h_s)} stages over {mpc.horizon_s:.2f} s, "
          f"{mpc.n_var} variables in {len(mpc.subproblems)} axis-group QPs {out['groups']}")
    print("QP solve ms    p50 {p50:.2f}  p99 {p99:.2f}  max {max:.2f}".format(**out["solve_ms"])
          + f"   (group QPs: {counts.get('hot', 0)} hot start, {counts.get('piqp', 0)} PIQP; "
          f"hit rate {out['hot_start_hit_rate']:.3f})")
    print("step ms        p50 {p50:.2f}  p99 {p99:.2f}  max {max:.2f}".format(**out["step_ms"]))
    if piqp_qp_s:
        print("PIQP alone: QP solve ms p50 {p50:.2f}  p99 {p99:.2f}  max {max:.2f}".format(**out["piqp_only_solve_ms"])
              + "; step ms p50 {p50:.2f}  p99 {p99:.2f}".format(**out["piqp_only_step_ms"]))
    print(f"OSQP/PIQP time ratio {ratio:.1f} (OSQP p50 {out['osqp_ms_p50']:.2f} ms, PIQP "
          f"{out['piqp_resolve_ms_p50']:.2f} ms, {len(idx)} QPs), objective rel diff "
          f"{out['objective_rel_diff']:.2e}")
    for name, k in out["kkt_max"].items():
        print(f"{name} KKT residuals (max over the QPs): " + ", ".join(f"{key} {v:.1e}" for key, v in k.items()))
    print(f"statuses {dict(mpc.status_counts)}")
    if args.json_path:
        with open(args.json_path, "w") as fh:
            json.dump(out, fh, indent=2)
    return 0


if __name__ == "__main__":
    sys.exit(main())
