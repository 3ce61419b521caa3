#!/usr/bin/env python3
"""What the live console costs the bench loop, measured on the bench itself.

    python tools/bench_live_cost.py [--repeat 5] [--duration 5] [--algorithm washout] [--no-browser]
                                    [--realtime] [--json F]

Runs the bench as fast as possible (so every microsecond of the loop shows) in three variants, in
turns, ``--repeat`` times each:

``plain``     no live console;
``observer``  the live observer feeding a snapshot (what ``hil run --live`` adds to the loop), no page;
``page``      the same with the console server running and a headless Chromium page connected,
              updating at 10 Hz (its thread competes with the loop for the GIL).

Reports the medians of the master's per-tick cost outside the blocks (observers and master,
where the live observer runs) and of the whole tick, and their differences to ``plain``: the
observer's own cost per tick, and the page's total cost per tick. With ``--realtime`` the runs are
paced to the wall clock (as ``hil run --live`` runs) and the deadline misses and tick jitter of each
variant are reported instead: what a connected page does to a real-time loop.
"""

from __future__ import annotations

import argparse
import json
import shutil
import statistics
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(REPO))

from hil.bench.bench import Bench  # noqa: E402
from hil.config.bench import load_bench_config  # noqa: E402


def one_run(cfg, variant: str, browser) -> dict:
    from hil.live.page import LivePage
    from hil.live.server import LiveServer
    from hil.live.snapshot import CommandInbox, FeltSnapshot

    bench = Bench(cfg)
    server = page = None
    with tempfile.TemporaryDirectory() as tmp:
        if variant != "plain":
            names, units = bench.trace_columns()
            snap, inbox = FeltSnapshot(names, 2048, units, cfg.run.record_period_s), CommandInbox()
            bench.live = (snap, inbox)
            if variant == "page":
                pc = bench.parts.platform_cfg
                server = LiveServer(lambda: LivePage(pc, snapshot=snap, inbox=inbox), port=0).start()
                page = browser.new_page()
                page.goto(server.url)
                page.wait_for_function("() => window.Bokeh && Bokeh.documents.length > 0", timeout=60000)
        try:
            run_dir = Path(tmp) / "run"
            run_dir.mkdir()
            s = bench.run(run_dir)
        finally:
            if page is not None:
                page.close()
            if server is not None:
                server.stop()
    m = s["master"]
    ticks = max(m["ticks"], 1)
    c = m["clock"]
    return {"us_per_tick": 1e6 * m["wall_time_s"] / ticks, "master_us_per_tick": m["overhead_us_per_tick"],
            "deadline_misses": c["overruns"], "jitter_p99_us": c["jitter_p99_us"] or 0.0,
            "jitter_max_us": c["jitter_max_us"] or 0.0, "status": s["status"]}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--algorithm", default="washout")
    ap.add_argument("--no-browser", action="store_true", help="skip the 'page' variant")
    ap.add_argument("--realtime", action="store_true", help="pace the runs to the wall clock")
    ap.add_argument("--json", help="write the numbers here")
    args = ap.parse_args(argv)
    cfg = load_bench_config(None, [f"run.duration_s={args.duration}", f'cueing.algorithm="{args.algorithm}"',
                                   f"run.realtime={'true' if args.realtime else 'false'}"])
    variants = ["plain", "observer"]
    browser = pw = None
    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if not args.no_browser and chromium:
        from playwright.sync_api import sync_playwright
        pw = sync_playwright().start()
        browser = pw.chromium.launch(executable_path=chromium, args=[
            "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
            "--disable-background-networking", "--disable-component-update", "--disable-sync"])
        variants.append("page")
    runs: dict[str, list[dict]] = {v: [] for v in variants}
    try:
        one_run(cfg, "plain", browser)                  # warm-up: FMUs built, caches filled
        for i in range(args.repeat):
            for v in variants:
                r = one_run(cfg, v, browser)
                runs[v].append(r)
                print(f"  run {i + 1}/{args.repeat} {v:<8} {r['us_per_tick']:7.1f} us/tick, "
                      f"master+observers {r['master_us_per_tick']:5.1f} us/tick, deadline misses "
                      f"{r['deadline_misses']}, jitter p99 {r['jitter_p99_us']:.0f} us", flush=True)
    finally:
        if browser is not None:
            browser.close()
        if pw is not None:
            pw.stop()
    keys = ("us_per_tick", "master_us_per_tick", "deadline_misses", "jitter_p99_us", "jitter_max_us")
    med = {v: {k: statistics.median(r[k] for r in rs) for k in keys} for v, rs in runs.items()}
    out = {"algorithm": args.algorithm, "duration_s": args.duration, "repeat": args.repeat, "median": med,
           "observer_cost_us_per_tick": med["observer"]["master_us_per_tick"] - med["plain"]["master_us_per_tick"],
           "runs": runs}
    if "page" in med:
        out["page_cost_us_per_tick"] = med["page"]["us_per_tick"] - med["plain"]["us_per_tick"]
    print(f"live observer: {out['observer_cost_us_per_tick']:+.2f} us per tick (master+observers, median "
          f"{med['observer']['master_us_per_tick']:.2f} vs {med['plain']['master_us_per_tick']:.2f})")
    if "page" in med and not args.realtime:
        print(f"live page connected: {out['page_cost_us_per_tick']:+.2f} us per tick of the whole loop "
              f"(median {med['page']['us_per_tick']:.1f} vs {med['plain']['us_per_tick']:.1f})")
    if args.realtime:
        for v in med:
            print(f"real time, {v:<8}: deadline misses {med[v]['deadline_misses']:.0f}, jitter p99 "
                  f"{med[v]['jitter_p99_us']:.0f} us, max {med[v]['jitter_max_us']:.0f} us (medians)")
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
