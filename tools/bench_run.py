#!/usr/bin/env python3
"""Benchmark the whole bench: real-time factor and per-tick cost breakdown, MPC and washout in one run.

    python tools/bench_run.py [--scenario NAME] [--duration S] [--json PATH] [--algorithms mpc,washout]
                              [--repeat N]

Runs the built-in default configuration (configs/default.toml: 1 kHz FMUs, 100 Hz cueing, 1 kHz
setpoint frames over the virtual CAN bus) once with ``cueing.algorithm = "mpc"`` and once with
``"washout"``, as fast as possible, and reports for each the real-time factor (simulated time /
wall time of the run loop) and the mean cost per 1 ms tick of each part of the loop, from the
master's per-block accounting:

    fmu_vehicle, fmu_platform   FMU set + doStep + get (through hil.fmi.slave)
    cueing                      the algorithm's step (MPC solve) + inverse kinematics, per tick
    can_tx                      setpoint interpolation, DBC encode + CRC, python-can send, log
    node                        python-can drain, frame checks, node state machine and limiter
    perception                  nonlinear vestibular model of vehicle and platform (100 Hz)
    driver                      driver model (100 Hz)
    recording_and_master        trace recorder and the master's own loop

``--algorithms washout`` (or ``mpc``) runs only the named ones (the slow MPC run can be skipped while
working on the rest of the loop); the JSON then holds only those keys. ``ALGO@worker`` runs the
algorithm in its own process (``cueing.process = "worker"``, its plans one period ahead), so
the loop only hands it the motion and takes the plan: ``--algorithms mpc,mpc@worker,washout``
compares the in-process MPC bench, the MPC beside the loop and the washout bench in one run;
``cueing`` is then the loop's side of it (request, plan, any wait for a late plan).

``floor`` (in ``--algorithms``) is the library floor of that tick: the bench's own FMUs, built
from the default configuration, stepped with the bench's reads and writes (vehicle inputs and
outputs; platform legs in, pose, legs and head motion out, leg forces), and the link's frames
(the two setpoint frames a tick, the five status, feedback and force frames every status period,
pre-encoded) through python-can's virtual bus and into a BLF log, with nothing else: no cueing,
node, driver, perception or recording. A Python bench built on fmpy and python-can cannot tick
faster than this on the machine; its row ``library calls`` is the whole tick.

Each algorithm runs ``--repeat`` times (default 3), the algorithms taking turns, and the run with
the median real-time factor is reported (its breakdown too); the JSON keeps every run's factor
under ``runs``. Shared VMs change speed by tens of percent from one second to the next: one run
alone can land anywhere in that range, the median of a few taken in turns is what to compare.

Target (README.md, "Performance"): the MPC bench at least 5x faster than real time on one core (BLAS is kept
to one thread during a run, see ``hil.bench.bench.Bench.run``).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.bench.bench import run_bench  # noqa: E402
from hil.config.bench import load_bench_config  # noqa: E402

GROUPS = {"fmu_vehicle": ("vehicle",), "fmu_platform": ("platform",), "cueing": ("cueing",),
          "can_tx": ("link_tx",), "node": ("node",), "perception": ("perception",),
          "driver": ("driver", "telemetry")}


#: The ``--algorithms`` entry of the library floor (:func:`measure_floor`).
FLOOR = "floor"


def measure(entry: str, scenario: str | None, duration_s: float | None, out: Path) -> dict:
    algorithm, _, process = entry.partition("@")
    sets = [f'cueing.algorithm="{algorithm}"']
    if process:
        sets.append(f'cueing.process="{process}"')
    if scenario:
        sets.append(f'run.scenario="{scenario}"')
    if duration_s:
        sets.append(f"run.duration_s={duration_s}")
    cfg = load_bench_config(None, sets)
    _, summary = run_bench(cfg, out / entry.replace("@", "-"))
    master = summary["master"]
    ticks = max(master["ticks"], 1)
    costs = master["block_costs"]
    breakdown = {}
    for group, blocks in GROUPS.items():
        breakdown[group] = sum(costs[b]["total_s"] for b in blocks if b in costs) / ticks * 1e6
    breakdown["recording_and_master"] = master["overhead_us_per_tick"]
    return {"realtime_factor": summary["realtime_factor"], "sim_time_s": summary["sim_time_s"],
            "wall_time_s": summary["wall_time_s"], "status": summary["status"], "reason": summary["reason"],
            "us_per_tick": master["wall_time_s"] / ticks * 1e6,
            "solve_ms": summary["cueing"]["solve_ms"], "breakdown": breakdown,
            "mean_nrms_error": summary["metrics"].get("mean_nrms_error"),
            "limit_violations": summary["metrics"].get("limit_violations")}


def measure_floor(duration_s: float | None, out: Path) -> dict:
    """The library floor (module docstring): the default bench's FMUs and link frames, nothing else."""
    import time

    import can

    from hil.bench.builder import build
    from hil.signals import LEG_FORCE, PLATFORM_IN, PLATFORM_OUT, VEHICLE_IN, VEHICLE_OUT

    cfg = load_bench_config(None, ['cueing.algorithm="washout"'] + ([f"run.duration_s={duration_s}"] if duration_s else []))
    parts = build(cfg)
    try:
        dt = parts.dt_s
        n = parts.n_ticks
        veh_in, veh_out = parts.vehicle.inputs(list(VEHICLE_IN.names)), parts.vehicle.outputs(list(VEHICLE_OUT.names))
        plat = parts.platform
        plat_in, plat_out = plat.inputs(list(PLATFORM_IN.names)), plat.outputs(list(PLATFORM_OUT.names))
        plat_force = plat.outputs(list(LEG_FORCE))
        u = [0.0] * len(VEHICLE_IN.names)      # (the FMUs cost the same per step at rest)
        legs = [float(x) for x in parts.node.park_m]
        setpoints = parts.sender.setpoint_frames(0, legs)
        parts.node.advance(0, [], legs_actual_m=legs, legs_force_N=[0.0] * 6)
        parts.node.emit_status(legs)
        status = parts.node.outbox()
        status_ticks = parts.node.status_ticks
        channel = f"hil-floor-{os.getpid()}"
        bench_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        node_bus = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
        log = can.BLFWriter(out / "floor.blf")
        try:
            clock = time.perf_counter
            cost = dict.fromkeys(("fmu_vehicle", "can_tx", "node", "fmu_platform"), 0.0)
            t0 = clock()
            for k in range(n):
                t = k * dt
                a = clock()
                veh_in.set(u)
                parts.vehicle.do_step(t, dt)
                veh_out.get()
                b = clock()
                for m in setpoints:
                    bench_bus.send(m, 0)
                    log.on_message_received(m)
                c = clock()
                while node_bus.recv(0) is not None:
                    pass
                if k % status_ticks == 0:
                    for m in status:
                        node_bus.send(m, 0)
                    while True:
                        m = bench_bus.recv(0)
                        if m is None:
                            break
                        log.on_message_received(m)
                d = clock()
                plat_in.set(legs)
                plat.do_step(t, dt)
                plat_out.get()
                plat_force.get()
                e = clock()
                cost["fmu_vehicle"] += b - a
                cost["can_tx"] += c - b
                cost["node"] += d - c
                cost["fmu_platform"] += e - d
            wall = time.perf_counter() - t0
        finally:
            log.stop()
            bench_bus.shutdown()
            node_bus.shutdown()
    finally:
        parts.close()
    per_tick = wall / n * 1e6
    breakdown = {g: cost.get(g, 0.0) / n * 1e6 for g in GROUPS}      # can_tx: the bench's sends; node: the node's side
    breakdown["recording_and_master"] = per_tick - sum(breakdown.values())     # the loop and the clock reads
    return {"realtime_factor": n * dt / wall, "sim_time_s": n * dt, "wall_time_s": wall, "status": "completed",
            "reason": None, "us_per_tick": per_tick, "solve_ms": {"p99": 0.0}, "breakdown": breakdown,
            "mean_nrms_error": None, "limit_violations": None}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", help="scenario (default: the default config's double lane change)")
    ap.add_argument("--duration", type=float, help="simulated seconds (default: the scenario's)")
    ap.add_argument("--json", help="write the results as JSON here")
    ap.add_argument("--algorithms", default="mpc,washout",
                    help="comma-separated cueing algorithms to run (default: mpc,washout)")
    ap.add_argument("--repeat", type=int, default=3,
                    help="runs per algorithm, taken in turns; the median one is reported (default 3)")
    args = ap.parse_args(argv)
    if args.repeat < 1:
        ap.error(f"--repeat: expected at least 1, found {args.repeat}")
    algorithms = [a.strip() for a in args.algorithms.split(",") if a.strip()]
    if not algorithms:
        ap.error("--algorithms: expected at least one algorithm")
    with tempfile.TemporaryDirectory(prefix="hil-bench-run-") as tmp:
        runs: dict[str, list[dict]] = {algo: [] for algo in algorithms}
        for i in range(args.repeat):
            for algo in algorithms:
                where = Path(tmp) / str(i)
                if algo == FLOOR:
                    where.mkdir(parents=True, exist_ok=True)
                    runs[algo].append(measure_floor(args.duration, where))
                else:
                    runs[algo].append(measure(algo, args.scenario, args.duration, where))
    results = {}
    for algo, rs in runs.items():
        ordered = sorted(rs, key=lambda r: r["realtime_factor"])
        median = dict(ordered[len(ordered) // 2])
        median["runs"] = [r["realtime_factor"] for r in rs]
        results[algo] = median
    keys = list(GROUPS) + ["recording_and_master"]
    print(f"{'':22s}" + "".join(f"{a:>12s}" for a in results))
    print(f"{'real-time factor':22s}" + "".join(f"{r['realtime_factor']:11.2f}x" for r in results.values()))
    print(f"{'us per 1 ms tick':22s}" + "".join(f"{r['us_per_tick']:12.1f}" for r in results.values()))
    for k in keys:
        print(f"  {k:20s}" + "".join(f"{r['breakdown'][k]:12.1f}" for r in results.values()))
    print(f"{'solve p99 (ms)':22s}" + "".join(f"{r['solve_ms']['p99']:12.2f}" for r in results.values()))
    print(f"{'mean NRMS error':22s}" + "".join(f"{r['mean_nrms_error']:12.3f}" if r["mean_nrms_error"] is not None
                                                else f"{'-':>12s}" for r in results.values()))
    print(f"{'status':22s}" + "".join(f"{r['status']:>12s}" for r in results.values()))
    for algo, r in results.items():
        print(f"{algo} runs (x real time, in order): " + ", ".join(f"{x:.2f}" for x in r["runs"]))
    for algo, r in results.items():
        if r["status"] != "completed":
            print(f"{algo}: {r['reason']}")
    print(f"(cpu count {os.cpu_count()}; single-threaded loop; load average {os.getloadavg()[0]:.2f})")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
