#!/usr/bin/env python3
"""Where the MPC's QP time goes: PIQP solve time with constraint groups removed, on identical QPs.

    python tools/profile_mpc_qp.py [--steps N]

Runs the default MPC on the mixed drive, keeps every 10th QP (after a warm-up of 300 steps), and
re-solves those QPs with PIQP (same settings) in variants of the inequality set:

    all           the MPC's QP as it is
    box only      soft DOF position/velocity/angle rows, no soft linearised leg-length rows
    no soft rows  only the hard leg rows at node 1 and the angular-acceleration rows

Reported: solve time p50/p99 (ms) and interior-point iterations. The variants are not valid MPCs
(they drop constraints); they show what each constraint group costs, which is where a faster
formulation has to start (README, "Performance").
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np
import piqp
import scipy.sparse as sp

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil import manoeuvres  # noqa: E402
from hil.cueing.base import VehicleMotion  # noqa: E402
from hil.cueing.mpc import create  # noqa: E402

N_BOX = 9          # soft rows per node: position (3), velocity (3), Euler angles (3), then 6 legs


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--steps", type=int, default=800)
    args = ap.parse_args(argv)
    mpc = create({}, None, 0.01)
    man = manoeuvres.manoeuvre("mixed_drive", 0.01)
    vecs = []
    for k in range(min(args.steps, len(man.t_s))):
        mpc.step(VehicleMotion(man.f_mps2[k], man.omega_radps[k]))
        if k >= 300 and k % 10 == 0:
            vecs.append(mpc.last_vectors)
    qp = mpc.qp
    n, ns = qp.n_stages, qp.n_soft
    G = sp.csr_matrix(qp.G)
    tail = list(range(2 * ns * n, G.shape[0]))

    def rows_for(keep: range | None) -> np.ndarray:
        if keep is None:
            return np.arange(G.shape[0])
        r = [2 * ns * k + o + j for k in range(n) for o in (0, ns) for j in keep]
        return np.array(sorted(r) + tail)

    print(f"QP: {qp.P.shape[0]} variables, {qp.A.shape[0]} equalities, {G.shape[0]} inequality rows, "
          f"{n} stages, {len(vecs)} QPs")
    for label, keep in (("all", None), ("box only", range(N_BOX)), ("no soft rows", range(0))):
        rows = rows_for(keep)
        s = piqp.SparseSolver()
        s.settings.eps_abs, s.settings.eps_rel = mpc.params.eps_abs, mpc.params.eps_rel
        s.settings.max_iter = mpc.params.max_iter
        c, b, hl, hu = vecs[0]
        s.setup(qp.P, c, qp.A, b, sp.csc_matrix(G[rows]), hl[rows], hu[rows], qp.x_l, qp.x_u)
        ts, its = [], []
        for c, b, hl, hu in vecs:
            s.update(c=c, b=b, h_l=hl[rows], h_u=hu[rows])
            t = time.perf_counter()
            s.solve()
            ts.append(time.perf_counter() - t)
            its.append(s.result.info.iter)
        print(f"{label:14s} {len(rows):5d} rows  solve p50 {np.median(ts) * 1e3:6.2f} ms  "
              f"p99 {np.percentile(ts, 99) * 1e3:6.2f} ms  iterations {np.median(its):.0f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
