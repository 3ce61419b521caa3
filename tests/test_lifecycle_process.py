"""A run's life cycle with real processes (slow tier): stop signals on ``hil run``, a remote node
killed or stopped mid-run, two runs given the same ``--out``.

Every wait polls for a file or a marker; no assertion is on a wall time.
"""

from __future__ import annotations

import json
import os
import re
import select
import signal
import subprocess
import sys
import time

import can
import numpy as np
import pytest

from hil.analysis.recording import read_trace
from hil.bench.bench import CLAIM_FILE, Bench, new_run_dir
from hil.can import LinkCodec
from hil.config.bench import load_bench_config
from hil.cosim.master import FunctionObserver
from hil.platform.kinematics import load_platform
from hil.signals import NODE_STATES

pytestmark = pytest.mark.slow

HIL = [sys.executable, "-m", "hil"]


def _wait_for(predicate, what: str, proc=None, timeout_s: float = 180.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if proc is not None and proc.poll() is not None:
            raise AssertionError(f"the process ended before {what}: {proc.communicate()}")
        if time.monotonic() > deadline:
            raise AssertionError(f"no {what} within {timeout_s} s")
        time.sleep(0.05)


def _size(path) -> int:
    try:
        return path.stat().st_size
    except FileNotFoundError:
        return 0


def _can_log(path) -> list[can.Message]:
    with can.BLFReader(str(path)) as reader:
        return list(reader)


# -------------------------------------------------------------------------- SIGTERM, SIGHUP

@pytest.mark.parametrize("realtime", [False, True], ids=["as_fast_as_possible", "realtime"])
@pytest.mark.parametrize("signum", [signal.SIGTERM, signal.SIGHUP], ids=["SIGTERM", "SIGHUP"])
def test_a_stop_signal_ends_hil_run_as_ctrl_c_does(tmp_path, signum, realtime):
    """``hil run`` stopped by SIGTERM or SIGHUP: exit 128 + N, summary ``interrupted`` naming the
    signal, the trace up to the last completed step and ending where the CAN log ends, timing.csv,
    no claim left, no cueing worker left."""
    out = tmp_path / "run"
    cmd = HIL + ["run", "--set", "run.duration_s=120", "--set", 'cueing.algorithm="washout"',
                 "--set", "run.report=false", "--out", str(out), "--no-progress"]
    if realtime:       # (late plans on a busy machine must not end the run before the signal)
        cmd += ["--realtime", "--set", "run.lock_memory=false", "--set", "cueing.max_late_plans=10000"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        # running: as fast as possible the trace's first 1000 rows are on disk; in real time the
        # trace stays in memory, and the CAN log's first containers are
        marker = out / ("can.blf" if realtime else "trace.csv")
        _wait_for(lambda: _size(marker) > 64_000, f"{marker.name} of a running run", proc)
        proc.send_signal(signum)
        _, err = proc.communicate(timeout=120)
    finally:
        if proc.poll() is None:
            proc.kill()
    name = signal.Signals(signum).name
    assert proc.returncode == 128 + signum, err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted"
    assert summary["reason"].startswith(f"interrupted by {name} after tick ")
    names, _, data = read_trace(out / "trace.csv")
    assert data.shape[0] > 10 and np.all(np.isfinite(data))
    t_end = data[-1, 0]
    assert 0.0 <= summary["sim_time_s"] - t_end < 0.0105               # the last completed step
    frames = _can_log(out / "can.blf")
    can_end = frames[-1].timestamp
    if realtime:                       # frames at their wall time since the start: the loop's pace
        assert abs(can_end - t_end) < 0.25
    else:                              # frames at the sim time of their tick's start (a row: the time reached)
        assert t_end - 0.001 - 1e-9 <= can_end <= summary["sim_time_s"]
    timing = (out / "timing.csv").read_text().splitlines()
    assert timing[0] == "time_s,cueing_solve_ms" and len(timing) > 10
    assert float(timing[-1].split(",")[0]) <= summary["sim_time_s"]
    assert not (out / CLAIM_FILE).exists()
    if realtime:
        assert summary["cueing"]["process"] == "worker"
        with pytest.raises(ProcessLookupError):
            os.kill(summary["cueing"]["worker"]["pid"], 0)


# ----------------------------------------------------------------------- two runs, one --out

def test_two_runs_started_together_on_one_out_folder_one_wins_the_other_exits_2(tmp_path):
    out = tmp_path / "shared"
    procs = [subprocess.Popen(HIL + ["run", "--set", f"run.duration_s={d}", "--set", 'cueing.algorithm="washout"',
                                     "--set", "run.report=false", "--out", str(out), "--no-progress"],
                              stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for d in (0.5, 0.6)]
    results = [p.communicate(timeout=300) for p in procs]
    codes = sorted(p.returncode for p in procs)
    assert codes == [0, 2], results
    winner = 0 if procs[0].returncode == 0 else 1
    err = results[1 - winner][1].strip().splitlines()
    # the loser finds the winner's claim, or (started late on a busy machine) the winner's files
    assert len(err) == 1 and str(out) in err[0], err
    assert "claimed by another run" in err[0] or "exists and is not empty" in err[0], err
    summary = json.loads((out / "summary.json").read_text())
    assert summary["sim_time_s"] == pytest.approx((0.5, 0.6)[winner])          # the winner's own files
    assert f"duration_s = {(0.5, 0.6)[winner]}" in (out / "config.toml").read_text()
    assert not (out / CLAIM_FILE).exists()


# --------------------------------------------------------------------- the remote node process

pytest.importorskip("can_remote")




def _start_node(bus: str) -> subprocess.Popen:
    node = subprocess.Popen(HIL + ["platform-node", "--interface", "remote", "--channel", bus, "--realtime",
                                   "--max-idle-s", "30"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ready, _, _ = select.select([node.stderr], [], [], 120.0)
    first = node.stderr.readline() if ready else ""
    assert "hil platform-node:" in first, (first, node.poll())
    return node


def _remote_run(bus: str, tmp_path, at_tick: int, act):
    """An 8 s real-time run against the node on ``bus``; ``act()`` at ``at_tick`` (from the loop).

    The feedback timeout is 1 s, not the default 100 ms: on a shared machine the websocket bus
    stalls for longer now and then (the node's own 20 ms watchdog trips then too), and this test
    is about a node that is gone, not about a slow bus."""
    cfg = load_bench_config(None, ["run.duration_s=8", 'cueing.algorithm="washout"', 'platform.fmu="remote"',
                                   'link.interface="remote"', f'link.channel="{bus}"', "run.realtime=true",
                                   "run.lock_memory=false", "run.report=false", "cueing.max_late_plans=10000",
                                   "link.feedback_timeout_s=1.0"])
    done = []

    def step(tick, t_s):
        if tick == at_tick and not done:
            done.append(t_s)
            act()

    bench = Bench(cfg, observers=[FunctionObserver(step)])
    run_dir = new_run_dir(cfg, tmp_path / "run")
    return run_dir, bench.run(run_dir)


def _check_lost(run_dir, summary, t_act: float) -> dict:
    """A run that lost its node after ``t_act``: failed, named, ended before the 8 s, outputs
    kept; the summary's node entry."""
    assert summary["status"] == "failed", summary["reason"]
    # (whichever stream stopped first is named; a kill between the frames of one report: one)
    assert re.match(r"remote platform lost at t = \S+ s: no (PlatformStatus|LegFeedback pair) since t = ",
                    summary["reason"]), summary["reason"]
    assert "longer than link.feedback_timeout_s = 1 s" in summary["reason"]
    node = summary["platform_node"]
    assert t_act < node["lost"]["t_s"] < 7.0 and summary["sim_time_s"] < 7.5
    assert node["final_state"] == "unknown" and node["lost"]["reason"] == summary["reason"]
    assert node["last_status_t_s"] <= node["lost"]["t_s"] <= summary["sim_time_s"]
    names, _, data = read_trace(run_dir / "trace.csv")
    assert data[-1, 0] == pytest.approx(summary["sim_time_s"], abs=0.0105)
    # the trace's node state is the state last heard
    assert NODE_STATES[int(data[-1, names.index("node_state")])] == node["last_heard_state"]
    codec = LinkCodec(load_platform().neutral_leg_len_m)
    commands = [codec.decode(m).values["Request"] for m in _can_log(run_dir / "can.blf")
                if m.arbitration_id == codec.command_id and not m.is_rx]
    assert commands[-3:] == ["park", "estop", "park"]                   # the block's, then the run's end
    return node


def test_a_realtime_bench_whose_node_process_is_killed_ends_failed_and_keeps_its_outputs(loopback_bus, tmp_path):
    node = _start_node(loopback_bus)
    try:
        run_dir, summary = _remote_run(loopback_bus, tmp_path, 1500, node.kill)
    finally:
        node.kill()
        node.communicate(timeout=20)
    info = _check_lost(run_dir, summary, 1.5)
    assert info["last_heard_state"] != "unknown"
    assert 1.0 < info["last_status_t_s"] < summary["sim_time_s"]
    assert (run_dir / "summary.json").is_file() and (run_dir / "timing.csv").is_file()


def test_a_node_process_stopped_by_sigterm_parks_before_it_exits(loopback_bus, tmp_path):
    """SIGTERM to ``hil platform-node`` mid-run: it parks (the bench hears ``parked``), exits 143;
    the bench then finds it silent and ends failed with ``parked`` as the state last heard."""
    node = _start_node(loopback_bus)
    try:
        run_dir, summary = _remote_run(loopback_bus, tmp_path, 1500, lambda: node.send_signal(signal.SIGTERM))
        _, err = node.communicate(timeout=60)
    finally:
        if node.poll() is None:
            node.kill()
    assert node.returncode == 128 + signal.SIGTERM, err
    assert "stopped (SIGTERM; parked after" in err, err
    info = _check_lost(run_dir, summary, 1.5)
    # parked: the state last heard is parked (or fault, where the busy machine's bus had tripped
    # the node's watchdog before: it parks the same way), and the legs the node reported went
    # from where the drive had them (~5 mm out at 1.5 s) to the park pose (the servo's residual)
    assert info["last_heard_state"] in ("parked", "fault")
    neutral = np.asarray(load_platform().neutral_leg_len_m)
    codec = LinkCodec(neutral)
    halves, samples = {}, []
    for m in _can_log(run_dir / "can.blf"):
        if m.arbitration_id in codec.feedback_ids and m.is_rx:
            half, legs, counter, ok = codec.unpack_legs(m)
            if ok:
                halves[half] = (counter, legs)
                if len(halves) == 2 and halves[0][0] == halves[1][0]:
                    samples.append((m.timestamp, np.abs(np.array(halves[0][1] + halves[1][1]) - neutral).max()))
    at_signal = max(dev for t, dev in samples if 1.4 <= t <= 1.5)
    assert at_signal > 2e-3 and samples[-1][1] < 5e-4, (at_signal, samples[-1])


def test_a_trace_that_cannot_be_written_whole_ends_at_its_last_complete_row(tmp_path):
    """A full disk, as the operating system's file-size limit makes it (RLIMIT_FSIZE: every write
    past 100 KiB fails, EFBIG, as ENOSPC does): the run ends ``failed`` naming the trace, the
    trace file is cut back to its last complete row (readable, as many rows as the reason says),
    the summary and the CAN log are written, and nothing prints a traceback."""
    import resource

    limit = 100 * 1024

    def small_files():
        resource.setrlimit(resource.RLIMIT_FSIZE, (limit, resource.getrlimit(resource.RLIMIT_FSIZE)[1]))

    subprocess.run(HIL + ["fmus", "build"], check=True, capture_output=True)      # (unpacked below the limit)
    out = tmp_path / "run"
    proc = subprocess.run(HIL + ["run", "--set", "run.duration_s=2", "--set", "run.report=false", "--set",
                                 'cueing.algorithm="washout"', "--out", str(out)],
                          capture_output=True, text=True, preexec_fn=small_files, timeout=300)
    assert proc.returncode == 1 and "Traceback" not in proc.stderr, proc.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "failed" and f"{out / 'trace.csv'}: cannot write the trace" in summary["reason"]
    rows = int(re.search(r"its first (\d+) rows", summary["reason"]).group(1))
    names, _units, data = read_trace(out / "trace.csv")
    assert data.shape[0] == rows > 10 and (out / "trace.csv").stat().st_size <= limit
    assert (out / "can.blf").stat().st_size > 0
