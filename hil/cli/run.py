"""``hil run``, ``hil report`` and ``hil scenarios``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def main_run(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="hil run", description="Run the bench on a config.",
        epilog="Exit status: 0 completed, 1 failed, 2 bad input (one line on stderr), 128+N interrupted by "
               "signal N (130 Ctrl-C, 129 SIGHUP, 143 SIGTERM; the run folder is complete all the same).")
    parser.add_argument("config", nargs="?", help="bench config TOML (default: the built-in configs/default.toml)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a config key with a TOML value, e.g. --set cueing.algorithm=washout")
    parser.add_argument("--params", metavar="FILE",
                        help="TOML fragment merged over the config (e.g. what `hil tune` writes); --set still wins")
    parser.add_argument("--out", help="run folder to create (must not exist or be empty); default runs/<stamp>")
    parser.add_argument("--realtime", action="store_true", help="pace the run to the wall clock")
    parser.add_argument("--no-progress", action="store_true", help="no progress line")
    parser.add_argument("--live", action="store_true",
                        help="serve the live console (3-D hexapod, legs, felt signals, status, Park and E-stop) "
                             "while the run goes on; implies --realtime")
    parser.add_argument("--port", type=int, default=8050, help="--live: TCP port (default 8050; 0 = any free port)")
    parser.add_argument("--host", default="127.0.0.1",
                        help="--live: listen address (default 127.0.0.1 only; any other needs the printed one-time token)")
    args = parser.parse_args(argv)

    from hil.cosim import interrupts

    with interrupts.handled():      # SIGINT, SIGTERM, SIGHUP: the run ends interrupted, outputs written
        return _main_run(args)


def _main_run(args) -> int:
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config
    from hil.cosim import interrupts

    live = args.live
    sets = list(args.sets) + (["run.realtime=true"] if args.realtime or live else [])
    try:
        cfg = load_bench_config(args.config, sets, params=args.params)
        progress = not args.no_progress and sys.stderr.isatty()
        if live:
            run_dir, summary = _run_live(cfg, args.out, args.host, args.port, progress)
        else:
            run_dir, summary = run_bench(cfg, args.out, progress=progress)
    except interrupts.StopSignal as exc:    # before the run folder was claimed: nothing written
        print(f"hil run: interrupted by {exc} before the run started; no run folder was written",
              file=sys.stderr, flush=True)
        return 128 + exc.signum
    with interrupts.deferred():          # the run is written: a signal now is only recorded
        print_run(run_dir, summary)
    return run_exit_code(summary, interrupts.received())


def run_exit_code(summary: dict, signum: int | None) -> int:
    """The exit code of ``hil run``: 0 completed; ``128 + N`` interrupted by signal N (the shell's
    convention: 130 Ctrl-C, 129 SIGHUP, 143 SIGTERM; the run folder is complete all the same);
    1 failed."""
    import signal

    status = summary.get("status")
    if status == "completed":
        return 0
    if status == "interrupted":
        return 128 + int(signum if signum is not None else signal.SIGINT)
    return 1


def _run_live(cfg, out, host: str, port: int, progress: bool):
    """The run with the live console served beside it (the page reads a snapshot in its own thread)."""
    from hil.bench.bench import Bench, new_run_dir, release_run_dir
    from hil.live.page import LivePage
    from hil.live.server import LiveServer
    from hil.live.snapshot import CommandInbox, FeltSnapshot

    bench = Bench(cfg, progress=progress)
    run_dir = None
    try:
        run_dir = new_run_dir(cfg, out)
        names, units = bench.trace_columns()
        snapshot, inbox = FeltSnapshot(names, 2048, units, cfg.run.record_period_s, cfg.metrics.sickness), CommandInbox()
        platform_cfg = bench.parts.platform_cfg
        title = f"hil run --live: {bench.scenario.name}, {cfg.cueing.algorithm}"
        server = LiveServer(lambda: LivePage(platform_cfg, snapshot=snapshot, inbox=inbox, title=title),
                            host=host, port=port).start()
    except BaseException:
        bench.close()
        if run_dir is not None:
            release_run_dir(run_dir)
        raise
    print(f"hil run: live console at {server.url}", flush=True)
    if server.token:
        print(f"hil run: one-time token {server.token} (required from other machines)", flush=True)
    bench.live = (snapshot, inbox)
    try:
        summary = bench.run(run_dir)
    finally:
        server.stop()
    return run_dir, summary


def _num(value, fmt: str, missing: str = "n/a") -> str:
    """``value`` formatted, or ``missing`` when it is absent or not a number (a run that failed early)."""
    return format(value, fmt) if isinstance(value, (int, float)) and not isinstance(value, bool) else missing


def _node_state(node: dict) -> str:
    """The node's final state, or for a remote node that was lost the state last heard and when."""
    state = node.get("final_state", "unknown")
    if node.get("last_heard_state") is not None:
        state += f" (lost; last heard {node['last_heard_state']} at t = {_num(node.get('last_status_t_s'), '.3f')} s)"
    return state


def print_run(run_dir: Path, summary: dict) -> None:
    """The run's lines on stdout: every field may be missing (a run that failed before any metric)."""
    m = summary.get("metrics") or {}
    print(f"run folder: {run_dir}")
    print(f"status: {summary.get('status', 'unknown')} ({summary.get('reason', '')})")
    print(f"simulated {_num(summary.get('sim_time_s'), '.2f')} s in {_num(summary.get('wall_time_s'), '.2f')} s "
          f"(real-time factor {_num(summary.get('realtime_factor'), '.1f')}x)")
    rt = summary.get("realtime")
    if rt:
        causes = ", ".join(f"{k} {v}" for k, v in (rt.get("overrun_causes") or {}).items() if v)
        print(f"real time: {rt.get('deadline_misses')} deadline misses (policy {rt.get('policy')}"
              + (f"; {causes}" if causes else "") + f"), late plans {rt.get('late_plans', 0)}, "
              f"jitter p50 {_num(rt.get('jitter_p50_us'), '.0f')} us, p99 {_num(rt.get('jitter_p99_us'), '.0f')} us, "
              f"p99.9 {_num(rt.get('jitter_p999_us'), '.0f')} us, max {_num(rt.get('jitter_max_us'), '.0f')} us"
              + (f", VM steal {1e3 * rt['vm_steal_s']['all']:.0f} ms" if (rt.get("vm_steal_s") or {}).get("all")
                 is not None else ""))
    cue, link = summary.get("cueing") or {}, summary.get("link") or {}
    if m and "error" not in m:
        fc = (m.get("false_cue_s") or {}).get("total")
        print(f"cueing: {cue.get('algorithm', '?')}  score {_num(m.get('score'), '.3f')}  "
              f"false cues {_num(fc, '.2f')} s  mean NRMS error {_num(m.get('mean_nrms_error'), '.3f')}  "
              f"limit violations {m.get('limit_violations', 'n/a')}  "
              f"solve p99 {_num((cue.get('solve_ms') or {}).get('p99'), '.2f')} ms")
    elif m.get("error"):
        print(f"metrics: not computed ({m['error']})")
    sick = summary.get("sickness") or {}
    if sick.get("car") and sick.get("platform"):
        car, plat = sick["car"], sick["platform"]
        print(f"sickness (SVC, MSI at the end): car {_num(car.get('msi_end_pct'), '.3g')} %  "
              f"platform {_num(plat.get('msi_end_pct'), '.3g')} %  "
              f"added {_num((sick.get('added') or {}).get('msi_end_pct'), '+.3g')} %  "
              f"MISC estimate platform {_num(plat.get('misc_estimate'), '.2g')}")
    elif sick.get("error"):
        print(f"sickness: not computed ({sick['error']})")
    if link:
        print(f"CAN: {link.get('frames_sent', 0)} frames sent, {link.get('frames_rejected', 0)} rejected, "
              f"bus load {_num(100 * link['bus_load'] if isinstance(link.get('bus_load'), (int, float)) else None, '.1f')} %"
              f"  node: {_node_state(summary.get('platform_node') or {})}")
    udp = summary.get("udp")
    if udp:                                 # a live run: what arrived and what was dropped
        rx, st = udp.get("receiver", {}), udp.get("stream", {})
        bad = sum(rx.get(k, 0) for k in ("truncated", "oversized", "bad_magic", "bad_version", "bad_crc",
                                         "malformed", "foreign_sender"))
        implausible = sum(v for k, v in st.items() if k.startswith("implausible_"))
        print(f"udp: {rx.get('datagrams', 0)} datagrams, {st.get('accepted', 0)} accepted, {bad} bad, "
              f"{st.get('lost', 0)} lost, {st.get('reordered', 0)} reordered, {st.get('duplicate', 0)} duplicate, "
              f"{implausible} implausible, kernel drops {rx.get('kernel_drops')}, "
              f"{rx.get('discarded_before_start', 0)} from before the run dropped; stops {st.get('stops', 0)}, "
              f"pauses {st.get('pauses', 0)}, parks {st.get('parks', 0)}; recording {run_dir / udp['recording']}")
    for w in summary.get("warnings") or []:
        print(f"warning: {w}")
    if (run_dir / "report.html").exists():
        print(f"report: {run_dir / 'report.html'}")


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
