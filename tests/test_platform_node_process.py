"""``hil platform-node`` in a second process serves the bench over a bus that crosses processes.

The bus is python-can-remote's websocket bridge bound to 127.0.0.1 (loopback only), serving a
virtual channel; the node process and the bench are its two clients. The lock-stepped run must
give the in-process trace within the leg-feedback resolution (10 µm).
"""

from __future__ import annotations

import re
import select
import subprocess
import sys

import numpy as np
import pytest

from hil.bench.bench import run_bench
from hil.config.bench import load_bench_config
from hil.analysis.recording import read_trace

#: Slow tier (the platform node as a separate process): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

pytest.importorskip("can_remote")

# The kinematic platform on both sides: the remote bench estimates head motion from the fed-back
# legs (a filtered derivative), which follows the servos' smooth motion to 0.5 m/s^2; the remote
# rigid body's forces over the link are tests/test_force_node.py's.
SETS = ["run.duration_s=1.0", 'cueing.algorithm="washout"', 'platform.model="kinematic"']






def test_node_process_serves_the_bench_like_the_in_process_node(loopback_bus, tmp_path):
    local_dir, local = run_bench(load_bench_config(None, SETS), tmp_path / "local")
    node_cfg = tmp_path / "node.toml"
    node_cfg.write_text('[platform]\nmodel = "kinematic"\n')
    node = subprocess.Popen([sys.executable, "-m", "hil", "platform-node", "--interface", "remote",
                             "--channel", loopback_bus, "--max-idle-s", "30", str(node_cfg)],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # The node announces itself on stderr once its bus and platform FMU are up.
        ready, _, _ = select.select([node.stderr], [], [], 60.0)
        first = node.stderr.readline() if ready else ""
        assert "hil platform-node:" in first, (first, node.poll())
        cfg = load_bench_config(None, SETS + ['platform.fmu="remote"', 'link.interface="remote"',
                                              f'link.channel="{loopback_bus}"'])
        remote_dir, remote = run_bench(cfg, tmp_path / "remote")
    finally:
        node.terminate()
        out, err = node.communicate(timeout=20)
    assert remote["status"] == "completed", remote["reason"]
    assert remote["platform_node"]["final_state"] == "engaged"
    assert remote["platform_node"]["frames_rejected_total"] == 0
    assert remote["metrics"]["limit_violations"] == 0
    assert "lock-step" in first and "stopped" in err

    names, _, a = read_trace(local_dir / "trace.csv")
    names_r, _, b_all = read_trace(remote_dir / "trace.csv")
    # the remote bench records the leg forces it hears (NaN: this node's platform sends none,
    # as the local run records none); every other column is the local run's
    from hil import trace_schema

    heard = [names_r.index(n) for n in trace_schema.LEG_FORCE if n in names_r]
    assert [n for n in names_r if n not in trace_schema.LEG_FORCE] == names
    assert np.all(np.isnan(b_all[:, heard])) and "absent" in remote["metrics"]["actuators"]
    b = b_all[:, [names_r.index(n) for n in names]]
    assert a.shape == b.shape
    col = {n: k for k, n in enumerate(names)}
    legs = [col[f"leg{i}_len_m"] for i in range(1, 7)]
    pose = [col[f"platform_{n}"] for n in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")]
    assert np.ptp(a[:, legs]) > 1e-3                                   # the platform moved
    assert np.max(np.abs(a[:, legs] - b[:, legs])) <= 1e-5             # DBC feedback resolution
    assert np.max(np.abs(a[:, pose] - b[:, pose])) <= 5e-5
    # Head motion is estimated from the fed-back legs (filtered derivative): looser.
    f = [col[f"platform_f_{x}_mps2"] for x in "xyz"]
    assert np.max(np.abs(a[:, f] - b[:, f])) <= 0.5
    setpoints = [col[f"setpoint_{n}"] for n in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")]
    assert np.array_equal(a[:, setpoints], b[:, setpoints])


def _serve_one_run(bus: str, cfg, run_dir):
    """A fresh ``hil platform-node`` on ``bus`` serves one bench run: (summary, node's stderr)."""
    node = subprocess.Popen([sys.executable, "-m", "hil", "platform-node", "--interface", "remote",
                             "--channel", bus, "--max-idle-s", "30"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        ready, _, _ = select.select([node.stderr], [], [], 60.0)
        first = node.stderr.readline() if ready else ""
        assert "hil platform-node:" in first, (first, node.poll())
        run_dir, summary = run_bench(cfg, run_dir)
    finally:
        node.terminate()
        _, err = node.communicate(timeout=20)
    return run_dir, summary, err


def test_garbage_on_the_second_setpoint_id_neither_steps_the_node_process_nor_hides_in_wrapped_counts(
        loopback_bus, tmp_path):
    """The issue's two reproductions over a bus that crosses processes, lock-stepped: garbage
    frames on LegSetpoint456 (random lengths, never a valid CRC) between the bench's frames.
    The node process ticks exactly as often as the bench (it stepped on every frame of that id,
    9465 ticks against 8000), its platform's legs are bit for bit those of the run without the
    garbage, and the summary's rejection total, read from the 8-bit counters of the status
    frames, is the node's own total (it said 55 for 3127)."""
    remote = SETS + ['platform.fmu="remote"', 'link.interface="remote"', f'link.channel="{loopback_bus}"',
                     "run.report=false"]
    clean_dir, clean, _ = _serve_one_run(loopback_bus, load_bench_config(None, remote), tmp_path / "clean")
    garbage = remote + ["faults.link.forge_probability=0.6", "faults.link.forge_ids=[273]"]
    dirty_dir, dirty, err = _serve_one_run(loopback_bus, load_bench_config(None, garbage), tmp_path / "dirty")
    assert clean["status"] == dirty["status"] == "completed", (clean["reason"], dirty["reason"])
    forged = dirty["faults"]["injected"]["forge"]
    assert forged > 255
    node = dirty["platform_node"]
    rejected = node["frames_rejected"]
    assert node["frames_rejected_total"] == forged == rejected["crc"] + rejected["other"]
    # the node process's own account, printed when it stops
    ticks, total = re.search(r"; (\d+) ticks served, \d+ parking, state \w+, rejected (\d+)", err).groups()
    assert int(ticks) == round(dirty["sim_time_s"] / 0.001) == 1000
    assert int(total) == node["frames_rejected_total"]
    names, _, a = read_trace(clean_dir / "trace.csv")
    _, _, b = read_trace(dirty_dir / "trace.csv")
    legs = [names.index(f"leg{i}_len_m") for i in range(1, 7)]
    assert np.ptp(a[:, legs]) > 1e-3
    assert np.array_equal(a[:, legs], b[:, legs])
