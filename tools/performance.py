#!/usr/bin/env python3
"""The performance tables: measure the MPC's QP, the bench's speed and real time, rewrite the docs.

    python tools/performance.py --update docs/performance.md --update README.md
                                [--only platform-fmu,mpc-qp,bench,realtime,soak] [--realtime-s 60]
                                [--soak-minutes 10]

Each measurement is one existing benchmark, run here in one window of the machine, and becomes one
generated section (``tools/doc_tables.py``) in every ``--update`` file that holds it:

``perf-platform-fmu`` ``tools/bench_platform_fmu.py``: the platform FMU's step, rigid body against
                   kinematic, in turns
``perf-mpc-qp``    ``tools/bench_mpc.py``: QP solve p50/p99/max, the hot start's share, PIQP alone,
                   OSQP against PIQP on the identical QPs
``perf-bench``     ``tools/bench_run.py``: as fast as possible, × real time and µs per 1 ms tick
                   (``perf-bench-blocks``: by block), for the washout, the MPC in-process and the MPC in its worker process,
                   beside the **library floor** in turns (the same FMUs and link frames through
                   fmpy and python-can with nothing else: what a Python bench cannot go below)
``perf-realtime``  ``hil run --realtime`` on the country road, and the **machine's floor** in the
                   same window: ``tools/bare_loop.c`` (the bench's clock with an empty tick, pinned
                   and at SCHED_FIFO as the loop is) for as long right before and right after
``perf-live-udp``  the live UDP source: ``hil send-telemetry`` (the urban telemetry drive, the
                   bench's own packet format, 100 Hz) into ``hil run --realtime`` with a ``udp``
                   scenario for ``--realtime-s``, between two bare loops; then the run's recording
                   replayed as fast as possible (the same cueing process and plan delay) and
                   compared with the live trace by ``hil regress``'s grid comparison and the
                   goldens' tolerances, up to the stream's end
``perf-soak``      ``tools/soak_realtime.py --mode both`` (only with ``--soak-minutes``), with the
                   bare loop's floor for as long before it

Ratios and the floor are what to read: this machine's speed moves by tens of percent between
runs, so every table says where and when it was measured, and a deadline miss is the loop's only
where the bare loop had none.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tools"))

from doc_tables import provenance, table, update_files  # noqa: E402

#: The generated sections this command writes (tools/doc_tables.py).
SECTIONS = ("perf-platform-fmu", "perf-mpc-qp", "perf-bench", "perf-bench-blocks", "perf-realtime", "perf-live-udp",
            "perf-soak")

PARTS = ("platform-fmu", "mpc-qp", "bench", "realtime", "live-udp", "soak")


def _run_json(cmd: list[str], out: Path) -> dict:
    print("$", " ".join(cmd), flush=True)
    subprocess.run(cmd, cwd=ROOT, check=True)
    return json.loads(out.read_text())


def bare_loop(seconds: float, cpu: int | None, prio: int, build: Path) -> dict:
    """Build ``tools/bare_loop.c`` (once) and run it for ``seconds``; its JSON line."""
    exe = build / "bare_loop"
    src = ROOT / "tools" / "bare_loop.c"
    if not exe.exists() or exe.stat().st_mtime < src.stat().st_mtime:
        build.mkdir(parents=True, exist_ok=True)
        subprocess.run(["gcc", "-O2", "-Wall", "-Wextra", "-o", str(exe), str(src)], check=True)
    args = [str(exe), repr(seconds), str(-1 if cpu is None else cpu), str(prio)]
    print("$", " ".join(args), flush=True)
    return json.loads(subprocess.run(args, check=True, capture_output=True, text=True).stdout)


def platform_fmu(tmp: Path) -> str:
    cmd = [sys.executable, "tools/bench_platform_fmu.py", "--repeat", "5", "--json", str(tmp / "fmu.json")]
    med = _run_json(cmd, tmp / "fmu.json")["median_us"]
    k, r = med["kinematic"], med["rigid_body"]
    rows = [("doStep(1 ms) as the bench calls it (µs)", f"{k['1ms']:.1f}", f"{r['1ms']:.1f}", f"{r['1ms'] / k['1ms']:.2f}×"),
            ("the model per simulated ms, doStep(10 ms) / 10 (µs)", f"{k['10ms']:.1f}", f"{r['10ms']:.1f}",
             f"{r['10ms'] / k['10ms']:.2f}×")]
    return "\n\n".join([table(("platform FMU (FMI 2), 4 s of sines in every DOF", "kinematic", "rigid_body",
                                "rigid_body / kinematic"), rows),
                        provenance("python tools/bench_platform_fmu.py --repeat 5")])


def mpc_qp(tmp: Path) -> str:
    cmd = [sys.executable, "tools/bench_mpc.py", "--steps", "3000", "--osqp-samples", "20",
           "--json", str(tmp / "mpc.json")]
    r = _run_json(cmd, tmp / "mpc.json")
    s, p = r["solve_ms"], r["piqp_only_solve_ms"]
    qp = r["qp_solves"]
    rows = [("QP solve per step, all groups, p50 / p99 / max (ms)", f"{s['p50']:.2f} / {s['p99']:.2f} / {s['max']:.2f}"),
            ("whole MPC step p50 / p99 (ms)", f"{r['step_ms']['p50']:.2f} / {r['step_ms']['p99']:.2f}"),
            ("group QPs solved by the hot start / by PIQP", f"{qp.get('hot', 0)} / {qp.get('piqp', 0)} "
                                                            f"({r['hot_start_hit_rate'] * 100:.2f} % hot)"),
            ("PIQP alone (`hot_start = false`): QP p50 / p99 (ms)", f"{p['p50']:.2f} / {p['p99']:.2f}"),
            ("OSQP time / PIQP time on the identical QPs", f"{r['osqp_time_ratio']:.1f}×"),
            ("largest relative objective difference, OSQP against PIQP", f"{r['objective_rel_diff']:.1e}"),
            ("horizon, stages, variables", f"{r['horizon_s']:.2f} s, {r['stages']}, {r['variables']}")]
    return "\n\n".join([table(("MPC on the mixed drive (3000 steps of 10 ms)", "value"), rows),
                        provenance("python tools/bench_mpc.py --steps 3000 --osqp-samples 20")])


def bench(tmp: Path) -> dict[str, str]:
    """``perf-bench`` (× real time and µs a tick against the library floor, for the README) and
    ``perf-bench-blocks`` (the same runs by block)."""
    algos = "floor,washout,mpc,mpc@worker"
    cmd = [sys.executable, "tools/bench_run.py", "--repeat", "3", "--algorithms", algos,
           "--json", str(tmp / "bench.json")]
    r = _run_json(cmd, tmp / "bench.json")
    names = list(r)
    keys = list(next(iter(r.values()))["breakdown"])
    head = ("double lane change, as fast as possible", *names)
    speed = [("× real time (median of 3, in turns)", *(f"{r[a]['realtime_factor']:.1f}×" for a in names)),
             ("µs per 1 ms tick", *(f"{r[a]['us_per_tick']:.0f}" for a in names))]
    rows = list(speed)
    rows += [(f"&nbsp;&nbsp;{k}", *(f"{r[a]['breakdown'][k]:.1f}" for a in names)) for k in keys]
    rows.append(("cueing step p99 (ms)", *(f"{r[a]['solve_ms']['p99']:.2f}" for a in names)))
    rows.append(("runs, × real time", *(", ".join(f"{x:.1f}" for x in r[a]["runs"]) for a in names)))
    ratio = r["mpc@worker"]["realtime_factor"] / r["washout"]["realtime_factor"] if "mpc@worker" in r else None
    extra = (f"The MPC in its worker runs at {ratio:.2f}× the washout bench's speed." if ratio else "")
    if "floor" in r:
        f, w = r["floor"], r["washout"]
        extra += (f" `floor`: the library floor, the same FMUs and link frames through fmpy and python-can with "
                  f"nothing else (no cueing, node, driver or recording; `tools/bench_run.py`): "
                  f"{f['us_per_tick']:.0f} µs a tick, {f['realtime_factor']:.1f}× real time; the washout bench's "
                  f"own work is the other {w['us_per_tick'] - f['us_per_tick']:.0f} µs a tick.")
    where = provenance(f"python tools/bench_run.py --repeat 3 --algorithms {algos}", extra)
    return {"perf-bench": "\n\n".join([table(head, speed), where]),
            "perf-bench-blocks": "\n\n".join([table(head, rows), where])}


def _rt_cells(rt: dict) -> tuple:
    causes = rt.get("overrun_causes") or {}
    return (rt["deadline_misses"], " / ".join(str(causes.get(c, 0)) for c in ("os_wakeup", "loop_work", "catch_up")),
            f"{rt['jitter_p50_us']:.1f} / {rt['jitter_p99_us']:.1f} / {rt['jitter_p999_us']:.0f} / "
            f"{rt['jitter_max_us']:.0f}")


def _between_bare_loops(before: dict, label: str, rt: dict, after: dict) -> str:
    """The table of a real-time run (``label``, its ``summary["realtime"]``) between two bare loops."""
    head = ("", "deadline misses (start > 0.5 ms late)", "causes: OS wake-up / loop work / catch-up",
            "tick lateness p50 / p99 / p99.9 / max, µs")
    return table(head, [("bare loop, before (the machine's floor)", *_floor_cells(before)), (label, *_rt_cells(rt)),
                        ("bare loop, after", *_floor_cells(after))])


def _floor_cells(f: dict) -> tuple:
    j = f["jitter_us"]
    return (f["deadline_misses"], f"{f['os_wakeup']} / – / {f['catch_up']}",
            f"{j['p50']:.1f} / {j['p99']:.1f} / {j['p999']:.0f} / {j['max']:.0f}")


def realtime(tmp: Path, seconds: float, prio: int) -> str:
    from hil.bench.bench import run_bench
    from hil.config.bench import load_bench_config
    build = ROOT / "build" / "tools"
    cfg = load_bench_config(None, ['run.scenario="country_road"', f"run.duration_s={seconds!r}",
                                   "run.realtime=true", "run.report=false"])
    before = bare_loop(seconds, None, prio, build)
    _, summary = run_bench(cfg, tmp / "realtime")
    rt = summary["realtime"]
    cpu = ((rt.get("process") or {}).get("applied") or {}).get("cpu")
    after = bare_loop(seconds, cpu, prio, build)
    node = summary.get("platform_node") or {}
    extra = (f"Bench: status {summary['status']}, late plans {rt.get('late_plans')}, node "
             f"{node.get('final_state')}, VM steal {rt.get('vm_steal_s')}, granted {rt.get('process')}.")
    return "\n\n".join([_between_bare_loops(before, f"bench, MPC, country road {seconds:.0f} s", rt, after),
                        provenance(f"hil run --realtime --set run.scenario=country_road --set run.duration_s={seconds:.0f}"
                                   f"` between two `tools/bare_loop.c` runs of {seconds:.0f} s, via "
                                   f"`python tools/performance.py --only realtime", extra)])


def live_udp(tmp: Path, seconds: float, prio: int) -> str:
    """``perf-live-udp`` (module docstring)."""
    from hil.analysis.foreign import load_trace
    from hil.analysis.regress import compare_traces
    from hil.bench.bench import Bench, run_bench
    from hil.config.bench import load_bench_config

    drive = ROOT / "configs" / "scenarios" / "data" / "urban_telemetry.csv"

    sc = tmp / "live.toml"
    sc.write_text(f'kind = "udp"\nduration_s = {seconds + 2.0!r}\n[udp]\nport = 0\n')
    cfg = load_bench_config(None, [f"run.scenario='{sc}'", "run.realtime=true", "run.report=false"])
    build = ROOT / "build" / "tools"
    before = bare_loop(seconds, None, prio, build)
    bench = Bench(cfg)
    # the sender starts from here, before the loop (a process started from inside the loop stalls
    # its tick by the fork): its first packets come while its interpreter starts, ~1 s into the
    # run; what it sent before the loop's first tick is dropped as stale (discarded_before_start)
    cmd = [sys.executable, "-m", "hil", "send-telemetry", str(drive), "--format", "hil", "--rate", "100",
           "--port", str(bench.parts.udp_receiver.port), "--duration", repr(seconds)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})
    live = tmp / "live"
    live.mkdir()
    summary = bench.run(live)
    out, _ = proc.communicate(timeout=120)
    sent = json.loads(out.strip().splitlines()[-1])
    rt = summary["realtime"]
    cpu = ((rt.get("process") or {}).get("applied") or {}).get("cpu")
    after = bare_loop(seconds, cpu, prio, build)
    # the recording replayed as fast as possible with the live run's cueing process (its plan delay)
    rec = live / "udp_recording.csv"
    duration = rec.read_text().split("duration_s = ", 1)[1].split(".\n", 1)[0]
    rsc = tmp / "replay.toml"
    rsc.write_text(f'kind = "telemetry"\nduration_s = {duration}\n[telemetry]\ncsv = "{rec}"\n')
    process = (summary.get("cueing") or {}).get("process") or "worker"
    replay_dir, _ = run_bench(load_bench_config(None, [f"run.scenario='{rsc}'", "run.report=false",
                                                       f"cueing.process='{process}'"]), tmp / "replay")
    blends = summary["udp"].get("neutral_blends_at_s") or []
    end = blends[0] if blends else float("inf")          # the stream's end: the live run then blends to neutral
    a, b = load_trace(live / "trace.csv"), load_trace(replay_dir / "trace.csv")
    n = min(len(a.data), len(b.data))
    keep = a.data[:n, 0] < end
    res = compare_traces(a._replace(data=a.data[:n][keep]), b._replace(data=b.data[:n][keep]),
                         ROOT / "tests" / "golden" / "tolerances.toml")
    st, rx = summary["udp"]["stream"], summary["udp"]["receiver"]
    replay = (f"the recording replayed (`cueing.process = \"{process}\"`) against the live trace up to the stream's "
              f"end ({keep.sum()} samples, {len(res.compared)} signals, `tests/golden/tolerances.toml`): "
              + ("PASS" if res.passed else "FAIL: " + ", ".join(f"{f.name} {f.worst_deviation:.3g} {f.unit} > "
                                                                 f"{f.tolerance:.3g}" for f in res.failures[:4])))
    extra = (f"Bench: status {summary['status']}, cueing {summary.get('cueing', {}).get('algorithm')}, late plans "
             f"{rt.get('late_plans')}, limit violations {summary['metrics'].get('limit_violations')}; sender: "
             f"{sent.get('sent')} packets; received {rx.get('datagrams')}, accepted {st.get('accepted')}, lost "
             f"{st.get('lost')}, kernel drops {rx.get('kernel_drops')}; {replay}.")
    return "\n\n".join([_between_bare_loops(before, f"bench, udp source, urban telemetry {seconds:.0f} s", rt, after),
                        provenance(f"hil send-telemetry configs/scenarios/data/urban_telemetry.csv --duration {seconds:.0f}` "
                                   f"into `hil run --realtime` (a `udp` scenario) between two `tools/bare_loop.c` runs "
                                   f"of {seconds:.0f} s, via `python tools/performance.py --only live-udp", extra)])


def soak(tmp: Path, minutes: float, prio: int) -> str:
    floor = bare_loop(minutes * 60.0, None, prio, ROOT / "build" / "tools")
    cmd = [sys.executable, "tools/soak_realtime.py", "--minutes", repr(minutes), "--mode", "both",
           "--json", str(tmp / "soak.json")]
    r = _run_json(cmd, tmp / "soak.json")
    head = ("", "deadline misses", "causes: OS wake-up / loop work / catch-up",
            "tick lateness p50 / p99 / p99.9 / max, µs", "late plans", "node at the end")
    rows = [(f"bare loop, {minutes:g} min (the machine's floor)", *_floor_cells(floor), "–", "–")]
    for key, label in (("in_process", "node in-process"), ("remote_node", "node as a process (python-can-remote)")):
        s = r[key]
        j = s["jitter_us"]
        causes = s.get("overrun_causes") or {}
        node = s["platform_node"]
        rows.append((f"bench, MPC, {label}", s["deadline_misses"],
                     " / ".join(str(causes.get(c, 0)) for c in ("os_wakeup", "loop_work", "catch_up")),
                     f"{j['p50']:.1f} / {j['p99']:.1f} / {j['p999']:.0f} / {j['max']:.0f}", s["late_plans"],
                     f"{node['final_state']}" + (f", faults {[f['name'] for f in node['faults']]}" if node["faults"] else "")))
    return "\n\n".join([table(head, rows),
                        provenance(f"python tools/soak_realtime.py --minutes {minutes:g} --mode both` after a "
                                   f"bare loop of as long, via `python tools/performance.py --only soak "
                                   f"--soak-minutes {minutes:g}")])


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--update", action="append", default=[], metavar="FILE")
    ap.add_argument("--only", default="platform-fmu,mpc-qp,bench,realtime", help=f"comma-separated of {', '.join(PARTS)}")
    ap.add_argument("--realtime-s", type=float, default=60.0, help="real-time run and each bare loop, s")
    ap.add_argument("--soak-minutes", type=float, default=10.0, help="minutes per soak mode (with --only soak)")
    ap.add_argument("--priority", type=int, default=50, help="SCHED_FIFO priority of the bare loop (the loop's)")
    args = ap.parse_args(argv)
    parts = [p.strip() for p in args.only.split(",") if p.strip()]
    bad = [p for p in parts if p not in PARTS]
    if bad:
        ap.error(f"--only: expected some of {', '.join(PARTS)}, found {bad[0]!r}")
    sections: dict[str, str] = {}
    with tempfile.TemporaryDirectory(prefix="hil-perf-") as t:
        tmp = Path(t)
        if "platform-fmu" in parts:
            sections["perf-platform-fmu"] = platform_fmu(tmp)
        if "mpc-qp" in parts:
            sections["perf-mpc-qp"] = mpc_qp(tmp)
        if "bench" in parts:
            sections.update(bench(tmp))
        if "realtime" in parts:
            sections["perf-realtime"] = realtime(tmp, args.realtime_s, args.priority)
        if "live-udp" in parts:
            sections["perf-live-udp"] = live_udp(tmp, args.realtime_s, args.priority)
        if "soak" in parts:
            sections["perf-soak"] = soak(tmp, args.soak_minutes, args.priority)
    for text in sections.values():
        print(text, end="\n\n")
    update_files(args.update, sections)
    return 0


if __name__ == "__main__":
    os.environ.setdefault("PYTHONUNBUFFERED", "1")
    raise SystemExit(main())
