"""Cueing off the critical path (hil.bench.cueing_process): plans from a worker process.

What a user depends on: as fast as possible the worker gives the very trace of in-process
cueing at the same plan delay; in real time a late plan is counted and the loop goes on; a worker
that dies or hangs ends the run in a safe park with the reason in summary.json; Ctrl-C of a
real-time run leaves a readable trace, CAN log and summary, and no worker behind. No timing is
asserted: the mechanisms are driven (a killed or stopped worker, a source with no plan).
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import can
import numpy as np
import pytest

from hil.analysis.recording import read_trace
from hil.bench.bench import Bench, run_bench
from hil.bench.blocks import CueingBlock
from hil.bench.builder import cueing_process
from hil.bench.cueing_process import Plan, WorkerDied
from hil.bench.state import BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.config.bench import load_bench_config
from hil.cosim.master import Observer
from hil.errors import ConfigError


def _cfg(*sets):
    return load_bench_config(None, ["run.duration_s=1.0", "run.report=false", *sets])


@pytest.mark.parametrize("algorithm, sets", [
    pytest.param("mpc", (), marks=pytest.mark.slow),
    pytest.param("washout", (), marks=pytest.mark.slow),
    # A VehicleMotion (telemetry) and a preview of them through the shared block.
    pytest.param("mpc", ('run.scenario="telemetry_replay"', 'cueing.mpc.reference="oracle"'), marks=pytest.mark.slow),
    # The road preview's state through the block, expanded in the worker.
    pytest.param("mpc", ('cueing.mpc.reference="road"',), marks=pytest.mark.slow),
], ids=["mpc", "washout", "mpc-telemetry-oracle-preview", "mpc-road-state"])
def test_worker_trace_is_byte_identical_to_inline_cueing_at_the_same_plan_delay(tmp_path, algorithm, sets):
    traces = {}
    for process in ("inline", "worker", "worker"):
        d = tmp_path / f"{process}-{len(traces)}"
        _, s = run_bench(_cfg(f'cueing.algorithm="{algorithm}"', f'cueing.process="{process}"',
                              "cueing.plan_delay_periods=1", *sets), d)
        assert s["status"] == "completed", s["reason"]
        assert s["cueing"]["process"] == process and s["cueing"]["plan_delay_s"] == pytest.approx(0.01)
        assert s["cueing"]["late_plans"] == 0           # as fast as possible the loop waits
        traces[d.name] = (d / "trace.csv").read_bytes()
        assert not (d / "report.html").exists() and not (d / "report").exists()     # [run] report = false
    first, *others = traces.values()
    assert all(t == first for t in others)
    names, _, data = read_trace(tmp_path / "inline-0" / "trace.csv")
    assert np.ptp(data[:, names.index("leg1_len_m")]) > 1e-4       # the platform moved


@pytest.mark.slow   # two bench runs
def test_the_plan_delay_shifts_the_setpoint_stream_by_whole_periods(tmp_path):
    """Delay 1: the setpoint of tick k is the no-delay setpoint of tick k - 10 (same algorithm)."""
    _, s0 = run_bench(_cfg('cueing.algorithm="washout"', "run.record_period_s=0.001"), tmp_path / "d0")
    _, s1 = run_bench(_cfg('cueing.algorithm="washout"', 'cueing.process="inline"', "cueing.plan_delay_periods=1",
                           "run.record_period_s=0.001"), tmp_path / "d1")
    assert s0["cueing"]["plan_delay_s"] == 0.0 and s1["cueing"]["plan_delay_s"] == pytest.approx(0.01)
    n0, _, a = read_trace(tmp_path / "d0" / "trace.csv")
    n1, _, b = read_trace(tmp_path / "d1" / "trace.csv")
    # Open loop (telemetry-free, but the washout only sees the vehicle, which the platform does not
    # feed back), so the stream is the same stream 10 ticks later.
    col = n0.index("setpoint_x_m")
    assert np.ptp(a[:, col]) > 1e-4
    np.testing.assert_array_equal(b[10:, col], a[:-10, col])


def test_process_auto_is_the_worker_in_real_time_and_inline_as_fast_as_possible():
    assert cueing_process(_cfg()) == ("inline", 0)
    assert cueing_process(_cfg("run.realtime=true")) == ("worker", 1)
    assert cueing_process(_cfg('cueing.process="worker"')) == ("worker", 1)
    with pytest.raises(ConfigError, match="plan_delay_periods"):
        cueing_process(_cfg("run.realtime=true", "cueing.plan_delay_periods=0"))


class _NoPlans:
    """A plan source whose plans never arrive (a worker that stopped answering, in real time)."""

    process = "fake"

    def __init__(self):
        self.requests = []

    def request(self, tick, valid_from_tick, t_s, motion, preview=None):
        self.requests.append(tick)

    def take(self, request_tick, *, wait, until_s=None):
        assert wait is False
        return None


def test_a_late_plan_is_counted_the_stream_coasts_and_enough_of_them_park():
    state = BenchState()
    sup = SafetySupervisor(state)
    src = _NoPlans()
    block = CueingBlock(state, src, sup, 0.01, delay_ticks=10, wait=False, max_late_plans=3)
    state.sp_to = [0.1, 0, 0, 0, 0, 0]
    for k in range(0, 60, 10):
        block.do_step(k, k * 0.001, 0.01)
        if k == 20:                            # two periods late: counted, coasting, still running
            assert block.late_plans == 2 and not sup.stopping
            assert state.sp_status == "late" and state.sp_tick == 20
    assert block.late_plans == 3 and src.requests == [0, 10, 20]   # the loop kept asking
    assert sup.stopping and "3 plans late in a row" in sup.safe_stop["reason"]
    assert state.commands == ["park"]


def test_a_late_plan_coasts_the_stream_on_its_last_segment():
    """A late period continues the stream at its last segment's end velocity, for poses and legs
    alike (the plan it waits for continues the same motion): no step in velocity, none in
    position, and the next plan's segment starts where the coasting one ends."""
    state = BenchState()
    state.target(0, [0.10, 0.0, 0.0, 0.0, 0.0, 0.01], [1.20] * 6)
    state.target(10, [0.12, 0.0, 0.0, 0.0, 0.0, 0.0], [1.21] * 6)
    state.sample(1.0)                                   # the segment is done
    end, v_end = state.pose_cmd[0], state.sp_to[0] - state.sp_from[0]     # per period
    state.coast(20)
    assert state.sp_tick == 20
    np.testing.assert_allclose(state.sp_to, [0.14, 0, 0, 0, 0, -0.01], atol=1e-15)
    np.testing.assert_allclose(state.legs_to, [1.22] * 6, atol=1e-15)
    xs, legs = [], []
    for k in range(1, 11):
        state.sample(k / 10)
        xs.append(state.pose_cmd[0])
        legs.append(state.legs_sp[0])
    np.testing.assert_allclose(np.diff([end] + xs), v_end / 10, atol=1e-15)       # constant velocity
    np.testing.assert_allclose(np.diff([1.205] + legs), 0.001, atol=1e-15)


@pytest.mark.slow   # three bench runs
@pytest.mark.parametrize("late_periods", [1, 2, 4])
def test_late_plans_in_the_fastest_part_of_the_lane_change_stay_inside_the_limits(monkeypatch, tmp_path,
                                                                                  late_periods):
    """Plans that miss their period where the platform moves fastest (sway at 95 % of its rate
    limit): the stream coasts and the platform stays inside every limit. When the stream held
    instead, one late plan here made 1-4 limit violations (the next plan covered two periods'
    motion in one)."""
    import hil.bench.cueing_process as cp

    take = cp.InlineCueing.take
    first = 5500

    def late(self, request_tick, *, wait, until_s=None):
        plan = take(self, request_tick, wait=wait, until_s=until_s)
        return None if first <= request_tick < first + 10 * late_periods else plan

    monkeypatch.setattr(cp.InlineCueing, "take", late)
    _, s = run_bench(load_bench_config(None, ["run.report=false"]), tmp_path / "run")
    assert s["status"] == "completed"
    assert s["cueing"]["late_plans"] == late_periods
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


def test_a_plan_that_comes_in_time_resets_the_late_count():
    state = BenchState()
    sup = SafetySupervisor(state)

    class Sometimes(_NoPlans):
        def take(self, request_tick, *, wait, until_s=None):
            return None if request_tick % 20 else Plan(request_tick, request_tick + 10, pose=[0.01] + [0.0] * 5,
                                                       legs_m=[1.0] * 6)

    block = CueingBlock(state, Sometimes(), sup, 0.01, delay_ticks=10, wait=False, max_late_plans=2)
    for k in range(0, 200, 10):
        block.do_step(k, k * 0.001, 0.01)
    assert block.late_plans == 9 and block.max_late_in_row == 1 and not sup.stopping
    assert state.sp_to[0] == 0.01


class _SignalWorker(Observer):
    """Sends ``sig`` to the bench's cueing worker at ``tick``."""

    def __init__(self, bench, tick, sig):
        self.bench, self.tick, self.sig = bench, tick, sig

    def step_complete(self, tick, t_s):
        if tick == self.tick:
            os.kill(self.bench.parts.cueing_source.pid, self.sig)


@pytest.mark.parametrize("sig, realtime, expect", [
    pytest.param(signal.SIGKILL, False, "died", marks=pytest.mark.slow),        # a worker process
    pytest.param(signal.SIGSTOP, False, "did not answer", marks=pytest.mark.slow),     # waits out the timeout
    pytest.param(signal.SIGSTOP, True, "40 plans late in a row", marks=pytest.mark.slow),
])
def test_a_worker_that_dies_or_hangs_ends_in_a_safe_park_with_the_reason(tmp_path, sig, realtime, expect):
    cfg = load_bench_config(None, ["run.duration_s=4.0", "run.report=false", 'cueing.algorithm="washout"',
                                   'cueing.process="worker"', "cueing.worker_timeout_s=2.0", "cueing.max_late_plans=40",
                                   f"run.realtime={str(realtime).lower()}",
                                   "run.lock_memory=false", "run.realtime_priority=0"])
    bench = Bench(cfg)
    bench.observers.append(_SignalWorker(bench, 500, sig))
    pid = bench.parts.cueing_source.pid
    try:
        (tmp_path / "run").mkdir()
        s = bench.run(tmp_path / "run")
    finally:
        bench.close()
    assert s["status"] == "failed"
    assert expect in s["reason"] and "platform parked" in s["reason"], s["reason"]
    assert expect in s["safe_stop"]["reason"] and s["safe_stop"]["t_s"] >= 0.5
    assert s["platform_node"]["final_state"] == "parked" and s["metrics"]["limit_violations"] == 0
    on_disk = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert on_disk["reason"] == s["reason"]
    names, _, data = read_trace(tmp_path / "run" / "trace.csv")
    assert data.shape[0] > 50
    with pytest.raises(ProcessLookupError):       # the hung worker was killed, the dead one reaped
        os.kill(pid, 0)


@pytest.mark.slow   # seconds of real time in a subprocess
def test_ctrl_c_of_a_realtime_run_leaves_trace_can_log_summary_and_no_worker(tmp_path):
    out = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-m", "hil", "run", "--realtime", "--set", "run.duration_s=60",
                             "--set", "run.lock_memory=false", "--out", str(out), "--no-progress"],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True,
                            # SIGINT at its default, as in a terminal, even under a background job
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and not (out / "trace.csv").exists():
        time.sleep(0.2)
    time.sleep(3.0)                                   # a few seconds of real time
    os.killpg(proc.pid, signal.SIGINT)                # as the terminal does: the whole process group
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 130, err               # 128 + SIGINT: interrupted, the folder complete
    summary = json.loads((out / "summary.json").read_text())
    assert summary["status"] == "interrupted" and "interrupt" in summary["reason"].lower()
    assert summary["cueing"]["process"] == "worker"
    assert set(summary["realtime"]) >= {"deadline_misses", "late_plans", "overrun_causes", "jitter_p999_us"}
    names, _, data = read_trace(out / "trace.csv")
    assert 10 < data.shape[0] and np.all(np.isfinite(data[:, 0]))
    with can.BLFReader(str(out / "can.blf")) as reader:
        stamps = np.array([m.timestamp for m in reader])
    assert stamps.size > 1000 and np.all(np.diff(stamps) >= 0)
    # Wall-clock stamps (s since the run's start), not the 1 ms sim-time grid.
    assert np.mean(np.abs(stamps * 1e3 - np.round(stamps * 1e3)) > 1e-6) > 0.5
    with pytest.raises(ProcessLookupError):
        os.kill(summary["cueing"]["worker"]["pid"], 0)


@pytest.mark.slow   # a worker process
def test_a_plan_not_yet_due_on_the_wall_clock_is_waited_for_and_stamped():
    """A loop catching up reaches the due tick early: the plan is awaited until its wall-clock
    due time (here far ahead), then comes with its request and validity ticks."""
    from hil import cueing
    from hil.bench.cueing_process import WorkerCueing, WorkerSpec
    from hil.motion import VehicleMotion
    from hil.platform.kinematics import load_platform
    from hil.config.bench import resolve_path

    cfg = _cfg('cueing.algorithm="washout"')
    pc = load_platform(resolve_path(cfg.platform.geometry, None))
    src = WorkerCueing(WorkerSpec("washout", {}, pc, 0.01), cueing.create("washout", {}, pc, 0.01))
    try:
        src.request(40, 50, 0.04, VehicleMotion.at_rest())
        plan = src.take(40, wait=False, until_s=time.perf_counter() + 60.0)
        assert plan is not None and plan.kind == "ok"
        assert (plan.request_tick, plan.valid_from_tick, plan.t_s) == (40, 50, 0.04)
        assert len(plan.legs_m) == 6 and all(pc.len_min_m <= x <= pc.len_max_m for x in plan.legs_m)
    finally:
        src.close()
    assert not src.proc.is_alive()


@pytest.mark.slow   # a worker process and two bench runs
def test_injected_cueing_faults_hit_the_same_requests_inline_and_in_the_worker(tmp_path):
    """The fault wrapper stands in front of the worker as in front of the algorithm: an exception
    and an overrun at once, the MPC's QP statuses carried to the worker with the request."""
    faults = ["faults.cueing.exception_at_s=0.3", "faults.cueing.overrun_at_s=0.5",
              "faults.cueing.qp_infeasible_at_s=0.7", "faults.cueing.qp_status_at_s=0.9"]
    out = {}
    for process in ("inline", "worker"):
        _, s = run_bench(_cfg(*faults, f'cueing.process="{process}"', "cueing.plan_delay_periods=1"),
                         tmp_path / process)
        assert s["status"] == "completed", s["reason"]
        out[process] = s
    a, b = out["inline"]["cueing"], out["worker"]["cueing"]
    assert a["exceptions"] == b["exceptions"] == 1 and a["deadline_misses"] >= 1
    assert a["status_counts"] == b["status_counts"] and len(a["status_counts"]) >= 3
    assert a["qp_solves"] == b["qp_solves"]
    assert (tmp_path / "inline" / "trace.csv").read_bytes() == (tmp_path / "worker" / "trace.csv").read_bytes()


# -- the shared-memory transport ----------------------------------------------------------------

SHM_DIR = Path("/dev/shm")


@pytest.fixture
def made_blocks(monkeypatch):
    """The names of the shared-memory blocks the bench's side makes during the test."""
    from multiprocessing import shared_memory

    names, real = [], shared_memory.SharedMemory

    class Recorded(real):
        def __init__(self, *args, **kw):
            super().__init__(*args, **kw)
            names.append(self.name)

    monkeypatch.setattr(shared_memory, "SharedMemory", Recorded)
    return names


def _worker(algorithm="washout", spec_algorithm=None, **kw):
    from hil import cueing
    from hil.bench.cueing_process import WorkerCueing, WorkerSpec
    from hil.config.bench import resolve_path
    from hil.platform.kinematics import load_platform

    pc = load_platform(resolve_path(_cfg().platform.geometry, None))
    return pc, WorkerCueing(WorkerSpec(spec_algorithm or algorithm, {}, pc, 0.01), cueing.create(algorithm, {}, pc, 0.01),
                            **kw)


def _vehicle_vector(ax=0.0):
    from hil.signals import VEHICLE_OUT

    v = [0.0] * len(VEHICLE_OUT.names)
    v[VEHICLE_OUT.index["head_specific_force_x_mps2"]] = ax
    v[VEHICLE_OUT.index["head_specific_force_z_mps2"]] = -9.81
    return v


def test_a_motion_crosses_the_shared_block_bit_for_bit():
    from hil.bench.plan_block import MOTION_WORDS, motion_from_words, motion_words
    from hil.motion import VehicleMotion

    m = VehicleMotion(np.array([0.1, -0.0, -9.81]), np.array([1e-310, 3.0, -2.5]), euler_rad=np.array([np.nan, 0.2, 1.0]),
                      velocity_mps=np.array([10.0 / 3.0, 0.0]), road_wheel_angle_rad=0.1 + 0.2)
    words = motion_words(m)
    assert words.shape == (MOTION_WORDS,) and words.dtype == np.float64
    back = motion_from_words(words.tolist())
    for name in m.__dataclass_fields__:
        a, b = np.asarray(getattr(m, name)), np.asarray(getattr(back, name))
        assert a.dtype == b.dtype and a.tobytes() == b.tobytes(), name


def test_plans_and_requests_in_neighbouring_slots_read_back_exactly():
    """Every field of a plan and a request slot comes back as written, and writing slot 1 leaves
    slot 0 as it was (a field wider or narrower than its room would spill into the next slot or
    the next region); a full block's regions do not overlap (the last slot's words end at size)."""
    from hil.bench.plan_block import KINDS, BlockLayout, PlanBlock

    layout = BlockLayout(2, len(_vehicle_vector()), 3)
    buf = bytearray(layout.size)
    block = PlanBlock(layout, buf)
    plans = {0: ("fallback", True, 0.25, True, [0.1 * i for i in range(1, 7)], [1.0 + 0.01 * i for i in range(6)]),
             1: ("exception", False, 1.5e-3, False, [-0.2 * i for i in range(1, 7)], [1.3 - 0.02 * i for i in range(6)])}
    block.put_plan(0, *plans[0])
    block.put_request(0, _vehicle_vector(1.0), None, "PIQP_MAX_ITER_REACHED")
    block.put_plan(1, *plans[1])
    block.put_request(1, _vehicle_vector(2.0), None, None)
    for n, plan in plans.items():
        assert block.get_plan(n) == plan
    motion0, preview0, inject0 = block.get_request(0)
    assert motion0 == _vehicle_vector(1.0) and preview0 is None and inject0 == "PIQP_MAX_ITER_REACHED"
    assert block.get_request(1) == (_vehicle_vector(2.0), None, None)
    assert set(KINDS) >= {plans[0][0], plans[1][0]}
    block.put_plan(3, *plans[0])                     # slot 1 again: plan 1 is gone, plan 0 stays
    assert block.get_plan(1) is None and block.get_plan(3) == plans[0] and block.get_plan(0) == plans[0]
    block.announce_control()
    assert block.controls == 1 and block.get_plan(0) == plans[0] and block.get_request(0)[2] == "PIQP_MAX_ITER_REACHED"


def test_a_preview_with_its_words_crosses_the_block_as_the_plain_list_does():
    """A :class:`PreviewWords` (the known future's samples converted once) is written into the
    request exactly as the list of motions it holds: the worker reads the same preview, bit for bit."""
    from hil.bench.plan_block import BlockLayout, PlanBlock
    from hil.motion import PreviewWords, motion_words
    from hil.motion import VehicleMotion

    rng = np.random.default_rng(3)
    ahead = [VehicleMotion(rng.normal(size=3), rng.normal(size=3), velocity_mps=rng.normal(size=2))
             for _ in range(7)]
    layout = BlockLayout(4, len(_vehicle_vector()), 8)
    got = []
    words = np.stack([motion_words(m) for m in ahead])
    for preview in (ahead, PreviewWords(words, ahead), PreviewWords(words)):
        block = PlanBlock(layout, bytearray(layout.size))
        block.put_request(0, _vehicle_vector(1.0), preview)
        got.append(block.get_request(0)[1])
    assert len(got[0]) == len(got[1]) == len(got[2]) == 7
    for other in got[1:]:
        for a, b in zip(got[0], other):
            assert motion_words(a).tobytes() == motion_words(b).tobytes()
    for a, b in zip(ahead, got[0]):                  # and what the worker reads is what was sent
        assert motion_words(a).tobytes() == motion_words(b).tobytes()
    with pytest.raises(ValueError, match="shape"):
        PreviewWords(np.zeros((6, 16)), ahead)


@pytest.mark.slow   # worker processes
@pytest.mark.skipif(not SHM_DIR.is_dir(), reason="no /dev/shm to look into")
def test_the_shared_block_is_unlinked_once_the_worker_has_it_and_on_every_failure(made_blocks):
    _, src = _worker()
    try:
        assert made_blocks and not (SHM_DIR / made_blocks[0]).exists()    # unlinked at the start-up answer
        src.request(0, 10, 0.0, _vehicle_vector(0.5))                      # (still mapped on both sides)
        assert src.take(0, wait=True).kind == "ok"
        os.kill(src.pid, signal.SIGKILL)                  # the worker dies: the loop says so, nothing leaks
        src.request(10, 20, 0.01, _vehicle_vector(0.5))
        with pytest.raises(WorkerDied, match="died"):
            src.take(10, wait=True)
    finally:
        src.close()
    with pytest.raises(RuntimeError, match="could not build"):   # the worker fails before its answer
        _worker(spec_algorithm="no-such-algorithm")
    assert len(made_blocks) == 2 and not any((SHM_DIR / name).exists() for name in made_blocks)


@pytest.mark.slow   # a worker process
def test_a_failed_step_in_the_worker_comes_back_as_the_inline_plan_with_its_message():
    from hil import cueing
    from hil.bench.cueing_process import InlineCueing

    pc, src = _worker()
    inline = InlineCueing(cueing.create("washout", {}, pc, 0.01), pc)
    nan = [float("nan")] * len(_vehicle_vector())
    short = [0.0, 0.0, -9.81]                         # not a vehicle output vector: the step raises
    try:
        for k, motion in enumerate([_vehicle_vector(0.3), nan, short]):
            src.request(10 * k, 10 * k + 10, 0.01 * k, motion)
            inline.request(10 * k, 10 * k + 10, 0.01 * k, motion)
            a, b = inline.take(10 * k, wait=True), src.take(10 * k, wait=True)
            assert (a.kind, a.status, a.message, a.pose, a.legs_m) == (b.kind, b.status, b.message, b.pose, b.legs_m)
        assert b.kind == "exception" and b.status == "fallback:exception" and b.message
    finally:
        src.close()


@pytest.mark.slow   # a worker process
def test_a_stalled_worker_skips_the_requests_overwritten_meanwhile_and_answers_the_next():
    """Real time: the loop goes on asking while the worker is stopped, more requests than the
    block has slots; the worker, going on, answers what is still there and then the new one."""
    _, src = _worker()
    try:
        os.kill(src.pid, signal.SIGSTOP)
        for k in range(2 * src.layout.slots + 3):
            if k:
                assert src.take(10 * (k - 1), wait=False) is None       # late
            src.request(10 * k, 10 * k + 10, 0.01 * k, _vehicle_vector(0.2))
        os.kill(src.pid, signal.SIGCONT)
        src.request(1000, 1010, 1.0, _vehicle_vector(0.2))
        plan = src.take(1000, wait=True)
        assert plan.kind == "ok" and (plan.request_tick, plan.valid_from_tick, plan.t_s) == (1000, 1010, 1.0)
        assert len(src._meta) == 0
    finally:
        src.close()
    assert not src.proc.is_alive()


def test_worker_needs_ordered_stores(monkeypatch):
    """On a machine without x86-64's store order the lock-free plans are unsafe: "auto" runs the
    cueing inline there, an explicit "worker" is a clear error naming the key."""
    import hil.bench.plan_block
    from hil.bench.builder import cueing_process
    from hil.config.bench import load_bench_config
    from hil.errors import ConfigError

    monkeypatch.setattr(hil.bench.plan_block, "ORDERED_STORES", False)
    assert cueing_process(load_bench_config(None, ["run.realtime=true"]))[0] == "inline"
    with pytest.raises(ConfigError, match="cueing.process.*x86-64"):
        cueing_process(load_bench_config(None, ['cueing.process="worker"']))
    monkeypatch.setattr(hil.bench.plan_block, "ORDERED_STORES", True)
    assert cueing_process(load_bench_config(None, ["run.realtime=true"]))[0] == "worker"
