#!/usr/bin/env python3
"""Soak the real-time bench: N minutes of the country road at 1 kHz on the wall clock.

    python tools/soak_realtime.py --minutes 10 [--algorithm mpc] [--mode local|remote|both] --json F

The country road (configs/scenarios/country_road.toml, 3.7 km, ~195 s) is driven as many laps
as the minutes need (the laps joined end to end into one road, a junction stop per lap), with the
default bench in real time: the cueing in its own process (``cueing.process = "auto"``), the
1 kHz loop and the cueing worker on different cores, SCHED_FIFO and locked memory where the OS
grants them (printed once when not).

``--mode local``: the platform node and the platform FMU in the bench's process (SIL).
``--mode remote``: the node as a process of its own (``hil platform-node --realtime``) over
python-can-remote's websocket bus bound to 127.0.0.1, as the README's "Swapping in another FMU,
or real hardware" documents; the bench runs with ``platform.fmu = "remote"``.
``--mode both`` runs one after the other.

The JSON (one mode: this object; both: ``{"in_process": ..., "remote_node": ...}``)::

    {"ticks", "deadline_misses", "jitter_us": {"p50", "p99", "p999", "max"}, "late_plans",
     "platform_node": {"final_state", "faults"}, "overrun_causes", "vm_steal_s", "status", "reason",
     "load_avg_1min": [before, after], "run_dir"}

The run folders are kept under ``--out`` (default: a temporary folder, deleted).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import subprocess
import sys
import tempfile
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil.bench.bench import run_bench  # noqa: E402
from hil.config.bench import load_bench_config  # noqa: E402
from hil.loopback import free_port, wait_port

LAP_S = 195.0


def soak_scenario(minutes: float, folder: Path) -> Path:
    """The country road repeated end to end for ``minutes``, as a scenario file in ``folder``."""
    spec = tomllib.loads((ROOT / "configs" / "scenarios" / "country_road.toml").read_text())
    laps = max(1, math.ceil(minutes * 60.0 / LAP_S))
    path = spec["path"]
    lap_m = sum(seg[0] for seg in path["segments"])
    segments = [seg for _ in range(laps) for seg in path["segments"]]
    stops = [[s + i * lap_m, dwell] for i in range(laps) for s, dwell in path["stops"]]
    lines = [f'description = "Country road, {laps} laps end to end (soak)"', 'kind = "path"',
             f"duration_s = {minutes * 60.0!r}", "initial_speed_mps = 0.0", "", "[path]"]
    for key, value in path.items():
        if key not in ("segments", "stops"):
            lines.append(f"{key} = {json.dumps(value)}")
    lines.append(f"segments = {json.dumps(segments)}")
    lines.append(f"stops = {json.dumps(stops)}")
    out = folder / "soak_country_road.toml"
    out.write_text("\n".join(lines) + "\n")
    return out




def result(summary: dict, run_dir: Path, load: list[float]) -> dict:
    rt = summary.get("realtime") or {}
    node = summary.get("platform_node") or {}
    return {"ticks": (summary.get("master") or {}).get("ticks", 0),
            "deadline_misses": rt.get("deadline_misses"),
            "jitter_us": {"p50": rt.get("jitter_p50_us"), "p99": rt.get("jitter_p99_us"),
                          "p999": rt.get("jitter_p999_us"), "max": rt.get("jitter_max_us")},
            "late_plans": rt.get("late_plans"),
            "platform_node": {"final_state": node.get("final_state"), "faults": node.get("faults", [])},
            "overrun_causes": rt.get("overrun_causes"), "overrun_blocks": rt.get("overrun_blocks"),
            "vm_steal_s": rt.get("vm_steal_s"),
            "process": {"loop": rt.get("process"), "cueing": (summary.get("cueing") or {}).get("worker")},
            "status": summary.get("status"), "reason": summary.get("reason"),
            "solve_ms": (summary.get("cueing") or {}).get("solve_ms"),
            "load_avg_1min": load, "run_dir": str(run_dir)}


def soak(mode: str, minutes: float, algorithm: str, out: Path, extra_sets: list[str]) -> dict:
    scenario = soak_scenario(minutes, out)
    sets = [f'run.scenario="{scenario}"', f"run.duration_s={minutes * 60.0!r}", "run.realtime=true",
            f'cueing.algorithm="{algorithm}"', *extra_sets]
    run_dir = out / mode
    procs: list[subprocess.Popen] = []
    load0 = os.getloadavg()[0]
    try:
        if mode == "remote":
            port = free_port()
            channel = f"ws://127.0.0.1:{port}"
            procs.append(subprocess.Popen([sys.executable, "-m", "can_remote", "--interface", "virtual",
                                           "--channel", f"hil-soak-{port}", "--host", "127.0.0.1", "--port",
                                           str(port)], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            wait_port(port)
            node = subprocess.Popen([sys.executable, "-m", "hil", "platform-node", "--interface", "remote",
                                     "--channel", channel, "--realtime", "--max-idle-s", "30"],
                                    stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=ROOT)
            procs.append(node)
            ready, _, _ = select.select([node.stderr], [], [], 120.0)
            line = node.stderr.readline() if ready else ""
            if "hil platform-node:" not in line:
                raise RuntimeError(f"the platform node did not start: {line!r} (exit {node.poll()})")
            sets += ['platform.fmu="remote"', 'link.interface="remote"', f'link.channel="{channel}"']
        _, summary = run_bench(load_bench_config(None, sets), run_dir)
    finally:
        for p in reversed(procs):
            p.terminate()
            try:
                p.communicate(timeout=20)
            except subprocess.TimeoutExpired:
                p.kill()
    return result(summary, run_dir, [load0, os.getloadavg()[0]])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, required=True, help="wall-clock minutes of driving per mode")
    ap.add_argument("--algorithm", default="mpc", help="cueing algorithm (default mpc)")
    ap.add_argument("--mode", choices=("local", "remote", "both"), default="local",
                    help="platform node in the bench's process, as a separate process, or both (default local)")
    ap.add_argument("--json", help="write the results here")
    ap.add_argument("--out", help="keep the run folders here (default: a temporary folder)")
    ap.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                    help="extra config overrides (as hil run --set)")
    args = ap.parse_args(argv)
    if not args.minutes > 0:
        ap.error(f"--minutes: expected > 0, found {args.minutes}")
    modes = ["local", "remote"] if args.mode == "both" else [args.mode]
    with tempfile.TemporaryDirectory(prefix="hil-soak-") as tmp:
        out = Path(args.out) if args.out else Path(tmp)
        out.mkdir(parents=True, exist_ok=True)
        results = {m: soak(m, args.minutes, args.algorithm, out, args.sets) for m in modes}
    for m, r in results.items():
        j = r["jitter_us"]
        fmt = lambda v: "n/a" if v is None else f"{v:.1f}"  # noqa: E731
        print(f"{m:7s} {r['status']}: {r['ticks']} ticks, {r['deadline_misses']} deadline misses "
              f"({r['overrun_causes']}), jitter p50/p99/p99.9/max {fmt(j['p50'])}/{fmt(j['p99'])}/"
              f"{fmt(j['p999'])}/{fmt(j['max'])} us, {r['late_plans']} late plans, node "
              f"{r['platform_node']['final_state']} faults {r['platform_node']['faults']}, "
              f"load {r['load_avg_1min'][0]:.2f} -> {r['load_avg_1min'][1]:.2f}, VM steal (s) {r['vm_steal_s']}")
    if args.json:
        doc = results[modes[0]] if len(modes) == 1 else {"in_process": results["local"],
                                                         "remote_node": results["remote"]}
        Path(args.json).write_text(json.dumps(doc, indent=2) + "\n")
    ok = all(r["status"] == "completed" for r in results.values())
    return 0 if ok else 1


if __name__ == "__main__":
    raise SystemExit(main())
