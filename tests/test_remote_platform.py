"""The bench with no platform FMU (``platform.fmu = "remote"``): it reads the platform's status and
leg-feedback frames and records the platform's own fault states.

A stand-in for real hardware answers on an in-process virtual bus from a thread: the same
PlatformNode the bench would use, its legs following the node's commands exactly (an ideal servo),
reporting after each setpoint pair. At 1.5 s it latches an e-stop, as a real platform would when its
operator presses the button.
"""

from __future__ import annotations

import threading

import numpy as np
import pytest

from hil.bench.bench import run_bench
from hil.config.bench import load_bench_config
from hil.platform.kinematics import load_platform
from hil.can import CanLink, LinkCodec
from hil.node import NodeParams, PlatformNode
from hil.analysis.recording import read_trace

#: Slow tier (the platform node as a separate process over python-can-remote): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

CHANNEL = "hil-remote-test-bus"


class FakePlatform(threading.Thread):
    def __init__(self, estop_tick: int | None):
        super().__init__(daemon=True)
        cfg = load_platform()
        self.codec = LinkCodec(cfg.neutral_leg_len_m)
        self.node = PlatformNode(cfg, NodeParams(), self.codec, auto_status=False)
        self.link = CanLink("virtual", CHANNEL)
        self.estop_tick = estop_tick
        self.stop = threading.Event()
        self.tick = 0

    def run(self) -> None:
        while not self.stop.is_set():
            msg = self.link.bus.recv(timeout=0.05)
            if msg is None:
                continue
            # lock-step as `hil platform-node`: one tick per valid setpoint pair the node accepts
            if not self.node.receive(self.tick, [msg]):
                continue
            if self.estop_tick is not None and self.tick == self.estop_tick:
                # the operator's e-stop reaches the node as the next command on the bus
                self.node.receive(self.tick, [self.codec.encode_command("estop", 1)])
            legs = self.node.step(self.tick)
            self.node.emit_status(legs)
            self.link.send_all(self.node.outbox())
            self.tick += 1

    def close(self) -> None:
        self.stop.set()
        self.join(timeout=5)
        self.link.close()


@pytest.mark.parametrize("estop_tick", [None, 1500])
def test_remote_platform_status_and_fault_states_are_recorded(tmp_path, estop_tick):
    fake = FakePlatform(estop_tick)
    fake.start()
    try:
        cfg = load_bench_config(None, ["run.duration_s=2.0", 'cueing.algorithm="washout"',
                                       'run.scenario="accel_brake"', 'platform.fmu="remote"',
                                       f'link.channel="{CHANNEL}"'])
        run_dir, s = run_bench(cfg, tmp_path / "run")
    finally:
        fake.close()
    assert s["status"] == "completed", s["reason"]
    node = s["platform_node"]
    names, _, data = read_trace(run_dir / "trace.csv")
    col = {n: data[:, k] for k, n in enumerate(names)}
    legs = np.column_stack([col[f"leg{i}_len_m"] for i in range(1, 7)])
    cfg_p = load_platform()
    assert np.all(legs >= cfg_p.len_min_m) and np.all(legs <= cfg_p.len_max_m)
    assert np.ptp(legs) > 1e-3                                          # the fed-back legs moved
    if estop_tick is None:
        assert node["final_state"] == "engaged" and node["frames_rejected_total"] == 0
        assert set(col["node_state"][50:]) == {3.0}                    # engaged throughout
    else:
        assert node["final_state"] == "fault" and node["active_faults"] == ["Estop"]
        assert node["faults"] == [{"name": "estop", "t_s": None}]
        t_fault = col["time_s"][np.argmax(col["node_state"] == 5.0)]
        assert t_fault == pytest.approx(1.5, abs=0.02)                 # as the platform reported it
        # the platform parks itself: after braking, the fed-back legs head back to neutral at no
        # more than the node's park ramp speed (0.1 m/s)
        k = int(np.argmax(col["time_s"] >= 1.75))
        speed = np.abs(np.diff(legs[k:], axis=0)) / 0.01
        assert speed.max() <= 0.1 + 2e-3
        off = np.abs(legs - np.asarray(cfg_p.neutral_leg_len_m)).max(axis=1)
        assert off[-1] < off[k] or off[-1] < 1e-4


def test_realtime_run_with_a_silent_remote_node_fails_before_any_tick(tmp_path):
    """Real time with the node on the far side: the bench first makes one round trip (a no-op
    Command, the node's next status) so the link's first-frame costs fall before the clock; a
    node that never answers is a named error and the run has no ticks."""
    cfg = load_bench_config(None, ['platform.fmu="remote"', 'link.channel="hil-silent-node"', "run.realtime=true",
                                   "run.duration_s=0.2", "link.remote_timeout_s=0.3", 'cueing.algorithm="washout"'])
    run_dir, summary = run_bench(cfg, tmp_path / "run")
    assert summary["status"] == "failed"
    assert "platform node running on this bus" in summary["reason"]
    assert summary["sim_time_s"] == 0.0
    assert (run_dir / "summary.json").is_file()
