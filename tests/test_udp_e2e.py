"""The live UDP source end to end: ``hil send-telemetry`` in its own process against a real-time
bench on loopback (short runs). The counters of the run match what the sender injected, no limit
is violated, a gap brings the input to rest and the platform towards neutral and the stream's
return resumes the cueing, a flood of bad packets is counted, and the run's recording replays
through a telemetry scenario to the same cueing input and setpoints."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from hil import REPO_ROOT
from hil.analysis.recording import read_trace
from hil.bench.bench import Bench, run_bench
from hil.config.bench import load_bench_config
from hil.constants import G_MPS2
from hil.cosim.master import Observer
from hil.errors import ConfigError
from hil.trace_schema import PLATFORM_POSE, SETPOINT, VEHICLE_HEAD

pytestmark = pytest.mark.slow

TELEMETRY = REPO_ROOT / "configs" / "scenarios" / "data" / "telemetry_example.csv"
#: inline cueing without a plan delay: the same cueing in the live run and in its replay
CUEING = ["cueing.algorithm='washout'", "cueing.process='inline'", "cueing.plan_delay_periods=0",
          "run.report=false"]
ENV = {"PYTHONPATH": str(REPO_ROOT)}


class StartWithRun(Observer):
    """Starts processes once the run's loop has made its first tick (the source drops what
    arrived before it as stale; on a fresh machine the first tick can come late, and packets
    sent from the loop's start were then discarded before the stream began)."""

    def __init__(self):
        self.starters, self.procs = [], []

    def step_complete(self, tick: int, t_s: float) -> None:
        if tick >= 1 and not self.procs and self.starters:
            self.procs = [start() for start in self.starters]


def live_bench(tmp_path: Path, duration_s: float, udp: str = "",
               sets: tuple[str, ...] = ()) -> tuple[Bench, StartWithRun]:
    sc = tmp_path / "live.toml"
    sc.write_text(f'kind = "udp"\nduration_s = {duration_s}\n[udp]\nport = 0\n{udp}')
    cfg = load_bench_config(None, [f"run.scenario='{sc}'", "run.realtime=true", *CUEING, *sets])
    starter = StartWithRun()
    return Bench(cfg, observers=[starter]), starter


def sender(port: int, *args: str) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "hil", "send-telemetry", str(TELEMETRY), "--port", str(port),
                             *args], stdout=subprocess.PIPE, text=True, env={**os.environ, **ENV})


def finish(proc: subprocess.Popen) -> dict:
    out, _ = proc.communicate(timeout=60)
    assert proc.returncode == 0
    return json.loads(out.strip().splitlines()[-1])


def columns(run_dir: Path, names) -> tuple[np.ndarray, np.ndarray]:
    cols, _units, data = read_trace(run_dir / "trace.csv")
    return data[:, 0], data[:, [cols.index(n) for n in names]]


def test_udp_source_needs_real_time(tmp_path):
    sc = tmp_path / "live.toml"
    sc.write_text('kind = "udp"\nduration_s = 1\n[udp]\nport = 0\n')
    with pytest.raises(ConfigError, match="run.realtime"):
        Bench(load_bench_config(None, [f"run.scenario='{sc}'", *CUEING]))


def test_lossy_stream_counters_match_the_sender_and_the_recording_replays(tmp_path):
    bench, starter = live_bench(tmp_path, 7.0)
    port = bench.parts.udp_receiver.port
    starter.starters.append(lambda: sender(port, "--loss", "0.05", "--reorder", "0.01", "--jitter-ms", "5",
                                           "--duration", "2.5", "--seed", "4"))
    live = tmp_path / "live"
    live.mkdir()
    summary = bench.run(live)
    sent = finish(starter.procs[0])
    assert summary["status"] == "completed", summary["reason"]
    rx, st = summary["udp"]["receiver"], summary["udp"]["stream"]
    assert sent["dropped"] > 0 and sent["reordered"] > 0
    assert rx["kernel_drops"] == rx["discarded_before_start"] == 0
    assert rx["datagrams"] == rx["decoded"] == sent["sent"]
    assert st["lost"] == sent["dropped"]
    assert st["reordered"] == sent["reordered"]
    assert st["duplicate"] == 0
    assert st["accepted"] == sent["sent"] - sent["reordered"]
    assert summary["metrics"]["limit_violations"] == 0
    # the recording, replayed by a telemetry scenario: the same cueing input and the same setpoints
    rec = live / "udp_recording.csv"
    n = sum(1 for line in rec.read_text().splitlines() if line and not line.startswith("#")) - 1
    duration = rec.read_text().split("duration_s = ", 1)[1].split(".\n", 1)[0]    # as its header says
    assert float(duration) == pytest.approx((n - 1) * 0.001)
    sc = tmp_path / "replay.toml"
    sc.write_text(f'kind = "telemetry"\nduration_s = {duration}\n[telemetry]\ncsv = "{rec}"\n')
    replay_dir, _ = run_bench(load_bench_config(None, [f"run.scenario='{sc}'", *CUEING]), out=tmp_path / "replay")
    t_live, live_cols = columns(live, VEHICLE_HEAD + SETPOINT)
    t_rep, rep_cols = columns(replay_dir, VEHICLE_HEAD + SETPOINT)
    assert np.array_equal(t_live, t_rep)
    n_in = len(VEHICLE_HEAD)
    assert np.array_equal(live_cols[:, :n_in], rep_cols[:, :n_in])     # the cueing input: all of it
    # the setpoints: until the sender's end stopped the stream and the live run blended the
    # platform to neutral (a live-source action the recorded input does not hold)
    blends = summary["udp"]["neutral_blends_at_s"]
    assert len(blends) == st["neutral_blends"] == 1 and blends[0] > 2.5
    ran = t_live < blends[0]
    assert np.array_equal(live_cols[ran, n_in:], rep_cols[ran, n_in:])


def test_a_gap_brings_the_platform_to_neutral_and_the_stream_resumes(tmp_path):
    """The issue's 2 s gap, default [udp] timing: the input comes to rest, the stream stops after
    stop_s and the platform blends to neutral over neutral_ramp_s (1.8 s after the last packet,
    whatever the cueing's washout would take); the stream's return drives the platform again."""
    bench, starter = live_bench(tmp_path, 9.0, "resume_ramp_s = 0.5\n")
    port = bench.parts.udp_receiver.port
    # the slalom of the example file from its start at 3 s; nothing from 1.5 s to 3.5 s of the stream
    starter.starters.append(lambda: sender(port, "--start", "3.0", "--gap", "1.5:2.0", "--duration", "6.0"))
    run = tmp_path / "gap"
    run.mkdir()
    summary = bench.run(run)
    finish(starter.procs[0])
    assert summary["status"] == "completed", summary["reason"]
    st = summary["udp"]["stream"]
    # (the gap and the sender's end: each a stop, each blended to neutral)
    assert st["stops"] >= 1 and st["neutral_blends"] == st["stops"] and st["resumes"] == 1 and st["parks"] == 0
    assert summary["metrics"]["limit_violations"] == 0
    t, veh = columns(run, VEHICLE_HEAD)
    _, sp = columns(run, SETPOINT)
    _, pose = columns(run, PLATFORM_POSE)
    rest = np.array([0.0, 0.0, -G_MPS2, 0.0, 0.0, 0.0])
    off = np.abs(veh - rest).max(axis=1)
    # the sender starts after the bench (its own start-up): find the stream in the input itself
    moving = off > 0.05
    assert moving.any()
    first = t[np.argmax(moving)]
    before = t < first + 1.4
    assert np.abs(sp[before]).max() > 0.02                     # the slalom moved the platform
    # the 2 s gap leaves 0.2 s at neutral (stop_s + neutral_ramp_s = 1.8 s after the last packet):
    # the setpoint exactly neutral for at least 0.1 s of it, and the platform there
    at_neutral = (t > first) & (t < first + 4.0) & (np.abs(sp).max(axis=1) == 0.0)
    dt = t[1] - t[0]
    assert at_neutral.sum() * dt >= 0.1, f"{at_neutral.sum() * dt:.3f} s at neutral in the gap"
    # the platform there, once its drives have caught up (reference filter and servo lag, ~0.05 s)
    settled = at_neutral & (t > t[np.argmax(at_neutral)] + 0.05)
    assert settled.any() and np.abs(pose[settled]).max() < 5e-4      # m, rad
    after = t > first + 4.5
    assert (off[after] > 0.05).any()                           # the stream's return drives again
    assert np.abs(sp[after]).max() > 0.01                      # ... and the platform moves again


def test_a_flood_of_bad_packets_is_counted_and_never_reaches_the_cueing(tmp_path):
    """100 000 random and mutated packets (12 500 a second, beside a good stream) during a run:
    zero exceptions and violations, every bad packet counted (or, if the kernel's buffer
    overflowed, dropped there and counted as kernel drops)."""
    bench, starter = live_bench(tmp_path, 11.0, "max_packets_per_tick = 32\n")
    port = bench.parts.udp_receiver.port
    flood = textwrap.dedent(f"""
        import json, random, socket, time
        from hil.scenario.packets import DECODERS, LiveSample
        rng = random.Random(7)
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        good = DECODERS["hil"].encode(LiveSample(1, 0.5, False, (0.0, 0.0, -9.81, 0.0, 0.0, 0.0)))
        n = 0
        t0 = time.perf_counter()
        for i in range(100_000):
            kind = i % 4
            if kind == 0:
                b = bytes(rng.getrandbits(8) for _ in range(rng.randrange(0, 200)))
            elif kind == 1:
                b = bytearray(good); b[rng.randrange(len(b))] ^= rng.randrange(1, 256); b = bytes(b)
            elif kind == 2:
                b = good[:rng.randrange(len(good))]
            else:
                b = good + bytes(rng.randrange(1, 40))
            s.sendto(b, ("127.0.0.1", {port}))
            n += 1
            due = t0 + n / 12500.0
            while time.perf_counter() < due:
                time.sleep(0.0005)
        print(json.dumps({{"sent": n}}))
    """)
    starter.starters += [lambda: subprocess.Popen([sys.executable, "-c", flood], stdout=subprocess.PIPE, text=True,
                                                  env={**os.environ, **ENV}),
                         lambda: sender(port, "--duration", "3.0")]
    run = tmp_path / "flood"
    run.mkdir()
    summary = bench.run(run)
    bad = finish(starter.procs[0])["sent"]
    sent = finish(starter.procs[1])
    assert summary["status"] == "completed", summary["reason"]
    rx, st = summary["udp"]["receiver"], summary["udp"]["stream"]
    counted_bad = sum(rx[k] for k in ("truncated", "oversized", "bad_magic", "bad_version", "bad_crc",
                                       "malformed", "foreign_sender"))
    assert rx["datagrams"] + rx["kernel_drops"] == bad + sent["sent"]
    assert rx["decoded"] <= sent["sent"]
    assert counted_bad + rx["kernel_drops"] >= bad
    if rx["kernel_drops"] == 0:
        assert counted_bad == bad and rx["decoded"] == sent["sent"]
    assert summary["metrics"]["limit_violations"] == 0
    assert st["implausible_nonfinite"] == st["implausible_range"] == 0
    assert bad == 100_000 and summary["sim_time_s"] == pytest.approx(11.0)


def test_a_long_silence_parks_the_platform_and_ends_the_run(tmp_path):
    bench, starter = live_bench(tmp_path, 15.0, "stop_s = 0.5\npark_after_s = 2.0\n")
    port = bench.parts.udp_receiver.port
    starter.starters.append(lambda: sender(port, "--start", "3.0", "--duration", "1.0"))
    run = tmp_path / "park"
    run.mkdir()
    summary = bench.run(run)
    finish(starter.procs[0])
    assert summary["status"] == "failed"
    assert "udp stream silent for more than 2.0 s: parked" in summary["reason"]
    assert "parked" in summary["reason"].split(";")[-1]
    assert summary["udp"]["stream"]["parks"] == 1 and summary["udp"]["stream"]["stops"] == 1
    assert summary["metrics"]["limit_violations"] == 0
    assert (run / "udp_recording.csv").is_file()             # the data of the run is kept


def test_beamng_motionsim_stream_drives_the_bench(tmp_path):
    """The MotionSim format (no sequence id, stamped on arrival) at BeamNG's default 200 Hz."""
    bench, starter = live_bench(tmp_path, 6.0, 'format = "beamng"\n')
    port = bench.parts.udp_receiver.port
    starter.starters.append(lambda: sender(port, "--format", "beamng", "--rate", "200", "--start", "3.0",
                                           "--duration", "2.0"))
    run = tmp_path / "beamng"
    run.mkdir()
    summary = bench.run(run)
    sent = finish(starter.procs[0])
    assert summary["status"] == "completed", summary["reason"]
    rx, st = summary["udp"]["receiver"], summary["udp"]["stream"]
    assert rx["decoded"] == sent["sent"] and st["accepted"] == sent["sent"]
    assert summary["metrics"]["limit_violations"] == 0
    _, veh = columns(run, VEHICLE_HEAD)
    from hil.scenario.scenarios import Telemetry
    tele = Telemetry(TELEMETRY)
    fy = tele.samples(3.0 + np.arange(0, 2.0, 0.005))[:, 1]
    # the slalom's lateral specific force comes through (the ramp and the playout delay aside)
    assert np.abs(veh[:, 1]).max() == pytest.approx(np.abs(fy).max(), rel=0.15)


def test_an_operator_estop_reset_and_engage_resume_a_live_run_through_the_engage_ramp(tmp_path):
    """E-stop, reset and engage (``[faults.operator]``) while the stream drives: the live run goes
    on, the node parks and then ramps back into the live cueing over ``node.engage_ramp_s``."""
    sets = ("faults.operator.estop_at_s=2.0", "faults.operator.reset_at_s=2.6", "faults.operator.engage_at_s=3.0",
            "node.engage_ramp_s=1.0")
    bench, starter = live_bench(tmp_path, 5.0, sets=sets)
    port = bench.parts.udp_receiver.port
    starter.starters.append(lambda: sender(port, "--start", "3.0", "--duration", "4.5"))
    run = tmp_path / "resume"
    run.mkdir()
    summary = bench.run(run)
    finish(starter.procs[0])
    assert summary["status"] == "completed", summary["reason"]
    node = summary["platform_node"]
    assert [f["name"] for f in node["faults"]] == ["estop"] and node["final_state"] == "engaged"
    ramps = node["engage_ramps"]
    assert len(ramps) == 1 and ramps[0]["t_s"] == pytest.approx(3.0) and ramps[0]["duration_s"] >= 1.0
    assert summary["faults"]["injected"]["operator_engage"] == 1
    assert summary["metrics"]["limit_violations"] == 0
    assert summary["udp"]["stream"]["parks"] == 0
