"""A run's life cycle: how it ends and where it writes.

* a remote platform that falls silent ends the run ``failed``, with park and e-stop sent and the
  summary reporting only what the bench heard (the block with a node that stops answering, here;
  the node process killed mid-run, in the slow tier);
* SIGINT, SIGTERM and SIGHUP end a run as Ctrl-C does (:mod:`hil.cosim.interrupts`: in-process
  here; ``hil run`` as a process, as fast as possible and in real time, in the slow tier);
* a run folder is claimed atomically: of two runs given the same ``--out``, exactly one writes it.
"""

from __future__ import annotations

import os
import signal

import pytest

from hil.bench.bench import CLAIM_FILE, new_run_dir, release_run_dir
from hil.bench.blocks import RemotePlatformBlock
from hil.bench.builder import feedback_timeout_s
from hil.bench.state import BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.can import LinkCodec, LinkSender
from hil.config.bench import load_bench_config
from hil.cosim import interrupts
from hil.cosim.master import Execution, FunctionBlock
from hil.errors import ConfigError, HilError
from hil.node import NodeParams, PlatformNode
from hil.platform.estimation import LegFeedbackPlatform
from hil.platform.kinematics import load_platform

DT = 0.001


# ------------------------------------------------------------------------- a silent remote node

class _Link:
    """The bench's end of the bus: what the node sent this tick comes in; what the bench sends is kept."""

    def __init__(self):
        self.inbox, self.sent = [], []
        self.fail_recv: str | None = None

    def drain(self, t_s=None):
        out, self.inbox = self.inbox, []
        return out

    def recv_until(self, frame_id, timeout_s, t_s=None):
        if self.fail_recv is not None:
            raise HilError(self.fail_recv)
        return self.drain(t_s)

    def send(self, msg, t_s=None):
        self.sent.append(msg)
        return True


def _remote_bench(lockstep: bool):
    cfg = load_platform()
    codec = LinkCodec(cfg.neutral_leg_len_m)
    state = BenchState()
    state.neutral_legs(cfg.neutral_leg_len_m)
    sup = SafetySupervisor(state)
    stops = []
    sup.request_stop = lambda reason, failed=False: stops.append((reason, failed))
    link, now = _Link(), [0.0]
    block = RemotePlatformBlock(state, link, codec, LegFeedbackPlatform(cfg, 0.01), cfg, sup, 1, lockstep, 5.0,
                                sender=LinkSender(codec), silence_timeout_s=0.05, clock=lambda: now[0])
    node = PlatformNode(cfg, NodeParams(), codec, auto_status=True)
    return cfg, codec, link, now, block, node, stops


def test_a_remote_node_that_falls_silent_ends_the_run_failed_with_park_and_estop_sent():
    """The node answers every status period until t = 1.5 s, then never again (killed): the run
    ends ``failed`` one timeout after the last status, naming both streams and when they
    stopped; park and e-stop go on the bus; the summary's state is unknown, with the last one
    heard beside it."""
    cfg, codec, link, now, block, node, stops = _remote_bench(lockstep=False)
    sender = LinkSender(codec)
    legs = [float(x) for x in cfg.neutral_leg_len_m]
    tick = 0
    while not stops and tick < 3000:
        t = tick * DT
        now[0] = t
        if tick < 1500:                                # the node: alive until 1.5 s
            frames = ([sender.command_frame("engage")] if tick == 0 else []) + sender.setpoint_frames(tick, legs)
            node.advance(tick, frames)
            link.inbox = node.outbox()
        block.do_step(tick, t, DT)
        tick += 1
    assert len(stops) == 1
    reason, failed = stops[0]
    t_stop = (tick - 1) * DT
    assert failed
    assert 1.54 - 1e-9 <= t_stop <= 1.54 + 2 * DT                 # the last status was at 1.490 s
    assert "remote platform lost" in reason and "no PlatformStatus since t = 1.490 s" in reason
    assert "no LegFeedback pair since t = 1.490 s" in reason and "state engaged" in reason
    assert "park and estop sent" in reason
    requests = [codec.decode(m).values["Request"] for m in link.sent if m.arbitration_id == codec.command_id]
    assert requests == ["park", "estop"]
    summary = block.node_summary()
    assert summary["final_state"] == "unknown" and summary["last_heard_state"] == "engaged"
    assert summary["last_status_t_s"] == pytest.approx(1.49)
    assert summary["lost"]["t_s"] == pytest.approx(t_stop)
    block.do_step(tick, tick * DT, DT)                 # the tick after: nothing more is sent
    assert len(link.sent) == 2 and len(stops) == 1


def test_a_node_that_keeps_reporting_is_never_lost():
    cfg, codec, link, now, block, node, stops = _remote_bench(lockstep=False)
    sender = LinkSender(codec)
    legs = [float(x) for x in cfg.neutral_leg_len_m]
    for tick in range(2000):
        now[0] = tick * DT
        node.advance(tick, ([sender.command_frame("engage")] if tick == 0 else []) + sender.setpoint_frames(tick, legs))
        link.inbox = node.outbox()
        block.do_step(tick, tick * DT, DT)
    assert stops == [] and link.sent == []
    assert block.node_summary()["final_state"] == "engaged"
    assert block.node_summary()["last_status_t_s"] == pytest.approx(1.99)


def test_two_nodes_answering_on_one_bus_end_the_run_failed():
    """A second node on the bus (started 35 ms later): both answer every status period, and the
    bench, which cannot tell which platform it follows, ends the run ``failed`` naming the cause,
    with park and e-stop sent (both nodes hear them)."""
    cfg, codec, link, now, block, node, stops = _remote_bench(lockstep=False)
    other = PlatformNode(cfg, NodeParams(), codec, auto_status=True)
    sender = LinkSender(codec)
    legs = [float(x) for x in cfg.neutral_leg_len_m]
    tick = 0
    while not stops and tick < 2000:
        now[0] = tick * DT
        frames = ([sender.command_frame("engage")] if tick in (0, 35) else []) + sender.setpoint_frames(tick, legs)
        node.advance(tick, frames)
        link.inbox = node.outbox()
        if tick >= 35:
            other.advance(tick, frames)
            link.inbox += other.outbox()
        block.do_step(tick, tick * DT, DT)
        tick += 1
    (reason, failed), = stops
    assert failed and "more than one platform node answers on this bus" in reason, reason
    assert tick * DT < 0.2
    assert [codec.decode(m).values["Request"] for m in link.sent] == ["park", "estop"]


def test_a_node_whose_status_frames_are_sometimes_lost_or_repeated_is_not_two_nodes():
    cfg, codec, link, now, block, node, stops = _remote_bench(lockstep=False)
    sender = LinkSender(codec)
    legs = [float(x) for x in cfg.neutral_leg_len_m]
    for tick in range(3000):
        now[0] = tick * DT
        node.advance(tick, ([sender.command_frame("engage")] if tick == 0 else []) + sender.setpoint_frames(tick, legs))
        out = node.outbox()
        if tick % 700 == 0:          # a retransmitted status frame
            out += [m for m in out if m.arbitration_id == codec.status_id]
        if tick % 330 < 30:          # three status frames lost in a row
            out = [m for m in out if m.arbitration_id != codec.status_id]
        link.inbox = out
        block.do_step(tick, tick * DT, DT)
    assert stops == []


def test_a_lockstepped_node_that_does_not_answer_ends_the_run_failed_with_park_and_estop_sent():
    cfg, codec, link, now, block, node, stops = _remote_bench(lockstep=True)
    link.fail_recv = "CAN test: no frame 0x201 within 5.0 s (is the platform node running on this bus?)"
    block.do_step(0, 0.0, DT)
    (reason, failed), = stops
    assert failed and "no frame 0x201 within 5.0 s" in reason and "link.remote_timeout_s" in reason
    assert "no valid PlatformStatus heard" in reason
    assert [codec.decode(m).values["Request"] for m in link.sent] == ["park", "estop"]
    summary = block.node_summary()
    assert summary["final_state"] == "unknown" and summary["last_status_t_s"] is None


def test_the_node_process_parks_the_platform_before_it_ends():
    """``hil platform-node`` on a stop signal (:meth:`NodeProcess.park`): the engaged platform,
    legs 5 cm out, ramps back to the park pose and reports ``parked`` before the bus closes."""
    import threading

    import numpy as np

    from hil.can import CanLink
    from hil.cli.node import NodeProcess

    cfg = load_bench_config(None, [])
    proc = NodeProcess(cfg, "virtual", "hil-park-test", realtime=False)
    bench = CanLink("virtual", "hil-park-test")
    try:
        sender = LinkSender(proc.codec, base_dt_s=DT, setpoint_rate_hz=cfg.link.setpoint_rate_hz)
        legs = [x + 0.05 for x in proc.node.park_m]
        frames = [sender.command_frame("engage")]
        for tick in range(1500):
            frames += sender.setpoint_frames(tick, legs)
        served = []
        server = threading.Thread(target=lambda: served.append(proc.serve(0.3, {"flag": False})))
        server.start()
        bench.send_all(frames)
        server.join(timeout=60)
        assert served == ["idle for 0.3 s"] and proc.node.state == "engaged"
        assert np.allclose(proc.legs_actual, legs, atol=1e-3)
        bench.drain()
        said = proc.park(30.0)
        assert said.startswith("parked after") and proc.node.state == "parked"
        assert np.allclose(proc.legs_actual, proc.node.park_m, atol=1e-4)
        states = [proc.codec.decode(m).values["State"] for m in bench.drain()
                  if m.arbitration_id == proc.codec.status_id]
        assert states[0] == "parking" and states[-1] == "parked"
    finally:
        bench.close()
        proc.close()


def test_feedback_timeout_is_a_validated_key_with_a_default_from_the_status_period():
    cfg = load_bench_config(None, [])
    assert feedback_timeout_s(cfg, 0.01) == pytest.approx(0.1)
    assert feedback_timeout_s(load_bench_config(None, ["link.feedback_timeout_s=0.2"]), 0.01) == 0.2
    with pytest.raises(ConfigError, match=r"link.feedback_timeout_s: expected 0 \(auto.*>= node.status_period_s "
                                          r"= 0.01 s.*found 0.005 s"):
        feedback_timeout_s(load_bench_config(None, ["link.feedback_timeout_s=0.005"]), 0.01)
    with pytest.raises(ConfigError, match="feedback_timeout_s: expected >= 0.0 s, found -1"):
        load_bench_config(None, ["link.feedback_timeout_s=-1"])


# ----------------------------------------------------------------------------------- stop signals

@pytest.fixture
def stop_signals():
    """The command line's handlers for this test, the previous ones back after it."""
    before = {s: signal.getsignal(s) for s in interrupts.STOP_SIGNALS}
    with interrupts.handled() as ok:
        assert ok
        yield
    assert {s: signal.getsignal(s) for s in interrupts.STOP_SIGNALS} == before


@pytest.mark.parametrize("signum", interrupts.STOP_SIGNALS)
def test_a_stop_signal_ends_the_loop_after_its_tick_as_interrupted(stop_signals, signum):
    """Inside the loop the first signal ends the run where a tick ends: every completed tick is
    observed, the reason names the signal, and the signal is kept for the exit code."""
    seen = []

    def block(k, t, h):
        if k == 5:
            os.kill(os.getpid(), signum)
        seen.append(k)

    ex = Execution(DT, [FunctionBlock("b", 1, block)])
    with interrupts.stopping(ex.interrupt):
        res = ex.run(100)
    assert res.status == "interrupted" and res.ticks == 6 and seen == list(range(6))
    assert res.reason == f"interrupted by {interrupts.signal_name(signum)} after tick 5 (t = 0.006 s)"
    assert interrupts.received() == signum


def test_a_stop_signal_in_a_deferred_section_acts_when_the_next_section_opens(stop_signals):
    with interrupts.deferred():
        os.kill(os.getpid(), signal.SIGTERM)            # writing outputs: recorded, not raised
        done = True
        with pytest.raises(interrupts.StopSignal) as info:
            with interrupts.raising():                  # the set-up that follows: raised at once
                done = False
    assert done and info.value.signum == signal.SIGTERM and str(info.value) == "SIGTERM"
    with interrupts.deferred():
        os.kill(os.getpid(), signal.SIGHUP)
    with interrupts.raising():                          # a deferral that ended took its signal along
        pass


def test_a_second_stop_signal_in_the_loop_raises_at_once(stop_signals):
    def block(k, t, h):
        if k == 2:
            os.kill(os.getpid(), signal.SIGTERM)
            os.kill(os.getpid(), signal.SIGTERM)        # a tick that would block: the second ends it now

    ex = Execution(DT, [FunctionBlock("b", 1, block)])
    with interrupts.stopping(ex.interrupt):
        res = ex.run(100)
    assert res.status == "interrupted" and res.ticks == 2
    assert res.reason == "interrupted by SIGTERM at tick 2"


# ------------------------------------------------------------------------------- run folder claims

def test_an_out_folder_is_claimed_once(tmp_path):
    cfg = load_bench_config(None, [])
    out = tmp_path / "run"
    assert new_run_dir(cfg, out) == out and (out / CLAIM_FILE).is_file()
    with pytest.raises(ConfigError, match=rf"{out}: the output folder is claimed by another run "
                                          rf"\({CLAIM_FILE}, pid {os.getpid()}\)"):
        new_run_dir(cfg, out)
    release_run_dir(out)
    assert list(out.iterdir()) == []


def test_a_folder_left_claimed_by_a_killed_run_says_so(tmp_path):
    import subprocess
    import sys

    cfg = load_bench_config(None, [])
    out = tmp_path / "run"
    out.mkdir()
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True,
                          text=True, check=True).stdout.strip()
    (out / CLAIM_FILE).write_text(f"{dead}\n")            # what a SIGKILLed run leaves behind
    (out / "trace.csv").write_text("time_s\n")
    with pytest.raises(ConfigError, match=rf"{out}: the output folder holds a run that ended without releasing it "
                                          rf"\({CLAIM_FILE}, pid {dead}, no longer running"):
        new_run_dir(cfg, out)
    assert (out / "trace.csv").exists() and (out / CLAIM_FILE).exists()


def test_an_existing_empty_folder_is_claimed_and_a_folder_with_files_is_refused(tmp_path):
    cfg = load_bench_config(None, [])
    empty = tmp_path / "empty"
    empty.mkdir()
    assert new_run_dir(cfg, empty) == empty
    full = tmp_path / "full"
    full.mkdir()
    (full / "config.toml").write_text("")
    with pytest.raises(ConfigError, match=f"{full}: the output folder exists and is not empty"):
        new_run_dir(cfg, full)
    assert sorted(p.name for p in full.iterdir()) == ["config.toml"]     # the refused claim removed


def test_two_stamp_folders_in_the_same_second_never_collide(tmp_path, monkeypatch):
    import time
    cfg = load_bench_config(None, [f'run.runs_dir="{tmp_path}"'])
    monkeypatch.setattr(time, "strftime", lambda fmt, *a: "20260101-000000")
    a, b = new_run_dir(cfg, None), new_run_dir(cfg, None)
    assert a != b and b.name == a.name + "-1"
    assert (a / CLAIM_FILE).is_file() and (b / CLAIM_FILE).is_file()
