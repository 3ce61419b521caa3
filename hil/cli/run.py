"""``hil run``, ``hil report`` and ``hil scenarios``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main_run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil run", description="Run the bench on a config.")
    parser.add_argument("config", nargs="?", help="bench config TOML (default: the built-in configs/default.toml)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key with a TOML value, e.g. --set cueing.algorithm=washout")
    parser.add_argument("--params", metavar="FILE",
                        help="TOML fragment merged over the config (e.g. what `hil tune` writes); --set still wins")
    parser.add_argument("--out", help="run folder to create (must not exist or be empty); default runs/<stamp>")
    parser.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    parser.add_argument("--no-progress", action="store_true", help="no progress line")
    args = parser.parse_args(argv)

    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config

    sets = list(args.sets) + (["run.realtime=true"] if args.realtime else [])
    cfg = load_bench_config(args.config, sets, params=args.params)
    run_dir, summary = run_bench(cfg, args.out, progress=not args.no_progress and sys.stderr.isatty())
    m = summary.get("metrics", {}) or {}
    print(f"run folder: {run_dir}")
    print(f"status: {summary['status']} ({summary.get('reason', '')})")
    print(f"simulated {summary.get('sim_time_s', 0):.2f} s in {summary.get('wall_time_s', 0):.2f} s "
          f"(real-time factor {summary.get('realtime_factor', 0):.1f}x)")
    if "realtime" in summary:
        rt = summary["realtime"]
        print(f"real time: {rt['deadline_misses']} deadline misses (policy {rt['policy']}), "
              f"jitter p50 {rt['jitter_p50_us']:.0f} us, p99 {rt['jitter_p99_us']:.0f} us")
    if m and "mean_nrms_error" in m:
        cue = summary["cueing"]
        link = summary["link"]
        score = f"score {m['score']:.3f}  " if isinstance(m.get("score"), (int, float)) else ""
        fc = (m.get("false_cue_s") or {}).get("total")
        false_cues = f"false cues {fc:.2f} s  " if isinstance(fc, (int, float)) else ""
        print(f"cueing: {cue['algorithm']}  {score}{false_cues}mean NRMS error {m['mean_nrms_error']:.3f}  "
              f"limit violations {m['limit_violations']}  solve p99 {cue['solve_ms']['p99']:.2f} ms")
        print(f"CAN: {link['frames_sent']} frames sent, {link['frames_rejected']} rejected, "
              f"bus load {100 * link['bus_load']:.1f} %  node: {summary['platform_node']['final_state']}")
    print(f"report: {run_dir / 'report.html'}")
    return 0 if summary["status"] == "completed" else 1


def main_report(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil report", description="(Re)write the report of a run folder.")
    parser.add_argument("run_dir")
    args = parser.parse_args(argv)
    from hil.errors import ConfigError
    from hil.analysis.report import write_report

    run_dir = Path(args.run_dir)
    if not (run_dir / "trace.csv").is_file():
        raise ConfigError(f"{run_dir}: not a run folder (no trace.csv)")
    print(write_report(run_dir))
    return 0


def main_scenarios(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(prog="hil scenarios", description="List the shipped scenarios.")
    parser.add_argument("--json", action="store_true", help="print as JSON")
    args = parser.parse_args(argv)
    from hil.scenario.scenarios import list_scenarios

    rows = list_scenarios()
    if args.json:
        print(json.dumps([{"name": n, "description": d, "duration_s": t} for n, d, t in rows], indent=2))
        return 0
    width = max(len(n) for n, _, _ in rows)
    for name, desc, dur in rows:
        print(f"{name:<{width}}  {dur:7.1f} s  {desc}")
    return 0
