"""The co-simulation master: scheduling, time, observers, manipulators, failures, clocks."""

from __future__ import annotations

import gc
import math
import time
from fractions import Fraction

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from hil.errors import ConfigError, HilError
from hil.cosim.master import (AsFastAsPossible, Execution, FunctionBlock, FunctionManipulator,
                        FunctionObserver, Observer, RealTime, RealTimeOverrun, SlaveBlock)


def _logger(log, name):
    return lambda k, t, h: log.append((name, k))


# -------------------------------------------------------------------- scheduling and data flow

@settings(max_examples=40, deadline=None, derandomize=True)
@given(blocks=st.lists(st.integers(1, 7).flatmap(lambda p: st.tuples(st.just(p), st.integers(0, p - 1))),
                       min_size=1, max_size=4),
       n=st.integers(0, 60))
def test_block_runs_exactly_on_its_ticks_in_registration_order(blocks, n):
    log = []
    ex = Execution(0.001, [FunctionBlock(f"b{i}", p, _logger(log, i), offset_ticks=o)
                           for i, (p, o) in enumerate(blocks)])
    res = ex.run(n)
    # independent expectation: enumerate ticks, then blocks in registration order
    expected = [(i, k) for k in range(n) for i, (p, o) in enumerate(blocks) if k >= o and (k - o) % p == 0]
    assert log == expected
    assert res.status == "completed" and res.ticks == n and ex.tick == n
    for i, (p, o) in enumerate(blocks):
        assert res.block_costs[f"b{i}"].calls == sum(1 for k in range(n) if k >= o and (k - o) % p == 0)


def test_data_flow_within_a_tick_and_zero_order_hold_between_rates():
    # producer (1 kHz) -> consumer (1 kHz) sees the same tick's value; slow block (100 Hz) holds.
    state = {"x": None, "seen": [], "slow_seen": [], "dt": []}

    def producer(k, t, h):
        state["x"] = k

    def consumer(k, t, h):
        state["seen"].append(state["x"])

    def slow(k, t, h):
        state["slow_seen"].append(state["x"])
        state["dt"].append(h)

    ex = Execution(0.001, [FunctionBlock("producer", 1, producer), FunctionBlock("consumer", 1, consumer),
                           FunctionBlock("slow", 10, slow, offset_ticks=3)])
    ex.run(35)
    assert state["seen"] == list(range(35))
    assert state["slow_seen"] == [3, 13, 23, 33]
    assert state["dt"] == pytest.approx([0.01] * 4, rel=0, abs=1e-15)


def test_bad_blocks_are_config_errors():
    f = lambda k, t, h: None  # noqa: E731
    with pytest.raises(ConfigError, match="offset_ticks"):
        Execution(0.001, [FunctionBlock("a", 10, f, offset_ticks=10)])
    with pytest.raises(ConfigError, match="period_ticks"):
        Execution(0.001, [FunctionBlock("a", 0, f)])
    with pytest.raises(ConfigError, match="period_ticks"):
        Execution(0.001, [FunctionBlock("a", 2.0, f)])
    with pytest.raises(ConfigError, match="duplicate"):
        Execution(0.001, [FunctionBlock("a", 1, f), FunctionBlock("a", 2, f)])
    with pytest.raises(ConfigError, match="dt_s"):
        Execution(0.0)
    with pytest.raises(ConfigError, match="tick grid"):
        Execution(0.001).run(stop_time_s=0.0105)
    with pytest.raises(ConfigError, match="overrun"):
        RealTime(overrun="drop")


def test_large_hyperperiod_falls_back_to_per_tick_schedule():
    log = []
    ex = Execution(0.001, [FunctionBlock("p", 997, _logger(log, "p"), offset_ticks=5),
                           FunctionBlock("q", 1009, _logger(log, "q"), offset_ticks=1)])
    assert math.lcm(997, 1009) > 100_000
    ex.run(2100)
    assert log == [("q", 1), ("p", 5), ("p", 1002), ("q", 1010), ("p", 1999), ("q", 2019)]


# ------------------------------------------------------------------------------- integer time

def test_integer_tick_time_has_no_drift_over_a_million_ticks():
    dt, t0 = 0.001, 12.5
    seen = []
    ex = Execution(dt, [FunctionBlock("probe", 1000, lambda k, t, h: seen.append((k, t)))], t0_s=t0)
    res = ex.run(1_000_000)
    assert res.ticks == 1_000_000 and len(seen) == 1000
    exact_dt = Fraction(dt)  # the binary double 0.001, exactly
    for k, t in seen:
        exact = Fraction(t0) + k * exact_dt
        assert abs(Fraction(t) - exact) <= Fraction(math.ulp(float(exact)))
    assert res.t_end_s == t0 + 1_000_000 * dt
    # the accumulated alternative drifts far beyond one ulp: the check above can fail
    acc = t0
    for _ in range(1_000_000):
        acc += dt
    assert abs(Fraction(acc) - (Fraction(t0) + 1_000_000 * exact_dt)) > 100 * Fraction(math.ulp(1012.5))


def test_stop_time_and_continuation_share_the_tick_grid():
    ts = []
    ex = Execution(0.01, [FunctionBlock("b", 1, lambda k, t, h: ts.append(t))], t0_s=1.0)
    r1 = ex.run(stop_time_s=1.05)
    r2 = ex.run(3)
    assert (r1.ticks, r1.end_tick, r2.start_tick, r2.end_tick) == (5, 5, 5, 8)
    assert ts == [1.0 + k * 0.01 for k in range(8)]
    assert r2.t_end_s == 1.0 + 8 * 0.01 and r2.sim_time_s == pytest.approx(0.03)


# --------------------------------------------------------------------- observers, manipulators

class _Spy(Observer):
    def __init__(self, log):
        self.log = log

    def run_started(self, tick, t_s):
        self.log.append(("started", tick, t_s))

    def step_complete(self, tick, t_s):
        self.log.append(("step", tick, t_s))

    def run_finished(self, status, reason):
        self.log.append(("finished", status, reason))


def test_observers_see_every_step_with_the_time_reached_and_manipulators_run_first():
    log = []
    ex = Execution(0.5, [FunctionBlock("b", 2, _logger(log, "block"))],
                   observers=[_Spy(log)], manipulators=[FunctionManipulator(lambda k, t: log.append(("manip", k, t)))])
    res = ex.run(3)
    assert log == [("started", 0, 0.0),
                   ("manip", 0, 0.0), ("block", 0), ("step", 0, 0.5),
                   ("manip", 1, 0.5), ("step", 1, 1.0),
                   ("manip", 2, 1.0), ("block", 2), ("step", 2, 1.5),
                   ("finished", "completed", res.reason)]


def test_manipulator_changes_an_input_before_blocks_read_it():
    # fault injection: from tick 5 an input is forced to 1.0; the block must see it on tick 5 itself
    inp = {"u": 0.0}
    seen = []

    def force(k, t):
        if k >= 5:
            inp["u"] = 1.0

    ex = Execution(0.001, [FunctionBlock("reader", 1, lambda k, t, h: seen.append(inp["u"]))],
                   manipulators=[FunctionManipulator(force)])
    ex.run(8)
    assert seen == [0.0] * 5 + [1.0] * 3


def test_request_stop_ends_after_the_current_tick():
    log = []
    ex = Execution(0.001)
    ex.add_block(FunctionBlock("first", 1, lambda k, t, h: ex.request_stop("scenario ended") if k == 4 else None))
    ex.add_block(FunctionBlock("second", 1, _logger(log, "second")))
    spy = ex.add_observer(_Spy([]))
    res = ex.run(100)
    assert res.status == "completed" and res.reason == "scenario ended"
    assert res.ticks == 5 and log[-1] == ("second", 4)          # the tick was finished
    assert spy.log[-2] == ("step", 4, pytest.approx(0.005)) and spy.log[-1][1] == "completed"
    ex.add_block(FunctionBlock("fatal", 1, lambda k, t, h: ex.request_stop("e-stop latched", failed=True)))
    res2 = ex.run(10)
    assert (res2.status, res2.reason, res2.ticks) == ("failed", "e-stop latched", 1)


# ------------------------------------------------------------------------------------ failures

def test_exception_in_a_block_fails_the_run_and_observers_are_finished():
    log = []

    def bad(k, t, h):
        if k == 7:
            raise ValueError("leg 3 out of range")

    spy = _Spy(log)
    ex = Execution(0.001, [FunctionBlock("ok", 1, lambda k, t, h: None), FunctionBlock("bad", 1, bad)],
                   observers=[spy])
    res = ex.run(20)
    assert res.status == "failed" and res.ticks == 7 and ex.tick == 7
    assert "leg 3 out of range" in res.reason and "'bad'" in res.reason and "tick 7" in res.reason
    assert isinstance(res.exception, ValueError)
    assert [e for e in log if e[0] == "step"][-1][1] == 6          # tick 7 never completed
    assert log[-1] == ("finished", "failed", res.reason)
    assert res.block_costs["bad"].calls == 8 and res.block_costs["ok"].calls == 8


def test_keyboard_interrupt_from_a_block_is_interrupted():
    def ctrl_c(k, t, h):
        if k == 3:
            raise KeyboardInterrupt

    log = []
    res = Execution(0.001, [FunctionBlock("user", 1, ctrl_c)], observers=[_Spy(log)]).run(10)
    assert res.status == "interrupted" and res.ticks == 3
    assert log[-1][:2] == ("finished", "interrupted")


def test_observer_failure_fails_the_run():
    def boom(k, t):
        raise RuntimeError("disk full")

    res = Execution(0.001, observers=[FunctionObserver(boom)]).run(5)
    assert res.status == "failed" and "disk full" in res.reason and res.ticks == 0


def test_slave_block_steps_a_slave_with_its_period():
    calls = []

    class Slave:
        def do_step(self, t_s, h_s):
            calls.append(("step", t_s, h_s))

    blk = SlaveBlock("s", Slave(), period_ticks=2, before=lambda k, t: calls.append(("in", k, t)),
                     after=lambda k, t: calls.append(("out", k, t)))
    Execution(0.25, [blk]).run(4)
    assert calls == [("in", 0, 0.0), ("step", 0.0, 0.5), ("out", 0, 0.5),
                     ("in", 2, 0.5), ("step", 0.5, 0.5), ("out", 2, 1.0)]


def test_run_result_accounts_costs_and_summary_is_json_ready():
    import json

    res = Execution(0.001, [FunctionBlock("sleepy", 5, lambda k, t, h: time.sleep(0.0005))]).run(20)
    c = res.block_costs["sleepy"]
    assert c.calls == 4 and c.total_s >= 4 * 0.0005 and c.mean_us == pytest.approx(c.total_s * 1e6 / 4)
    assert res.clock.kind == "as_fast_as_possible" and res.clock.overruns == 0
    assert json.loads(json.dumps(res.summary()))["block_costs"]["sleepy"]["calls"] == 4


# ---------------------------------------------------------------------------------- real time

def _overrun_run(policy, sleep_at=50, n=200):
    # one injected 25 ms stall; a 10 ms slack keeps ordinary VM hiccups from counting
    def sleepy(k, t, h):
        if k == sleep_at:
            time.sleep(0.025)

    clock = RealTime(slack_s=0.010, overrun=policy)
    ex = Execution(0.001, [FunctionBlock("sleepy", 1, sleepy)], clock=clock)
    return ex.run(n)


def test_real_time_paces_and_counts_an_injected_overrun_continue():
    gc_enabled = gc.isenabled()
    res = _overrun_run("continue")
    assert res.status == "completed" and res.ticks == 200
    assert res.clock.kind == "real_time" and res.clock.policy == "continue"
    # tick 51 starts >= 24 ms late; catching up back to back, tick 52 is still >= 23 ms late
    assert 51 in res.clock.overrun_ticks and 52 in res.clock.overrun_ticks
    assert res.clock.overruns >= 2
    # paced: the run cannot finish before its last deadline (199 ms after the start)
    assert res.wall_time_s >= 0.199
    assert gc.isenabled() == gc_enabled


def test_real_time_skip_reanchors_after_an_overrun():
    res = _overrun_run("skip")
    assert res.status == "completed" and res.ticks == 200
    assert 51 in res.clock.overrun_ticks and 52 not in res.clock.overrun_ticks
    # the lost ~24 ms were dropped, not caught up: the schedule moved by at least that much
    assert res.wall_time_s >= 0.199 + 0.024


def test_real_time_stop_policy_fails_before_the_late_tick():
    res = _overrun_run("stop")
    assert res.status == "failed" and isinstance(res.exception, RealTimeOverrun)
    assert isinstance(res.exception, HilError)
    # stops at the first overrun, which is tick 51 at the latest (a VM stall may come first)
    assert res.clock.overruns == 1 and res.ticks == res.clock.overrun_ticks[0] <= 51
    assert f"tick {res.ticks}" in res.reason


def test_as_fast_as_possible_is_the_default():
    assert isinstance(Execution().clock, AsFastAsPossible)


def test_realtime_overruns_are_counted_by_cause_and_blamed_on_the_block_that_ran_over():
    import time as _time

    def slow(k, t, h):
        if k == 20:
            _time.sleep(0.004)                   # four periods of work in one tick

    ex = Execution(0.001, [FunctionBlock("fast", 1, lambda k, t, h: None), FunctionBlock("slow", 1, slow)],
                   clock=RealTime(slack_s=0.0005))
    r = ex.run(60)
    c = r.clock
    assert r.ok and c.overruns >= 1
    assert 21 in c.overrun_ticks                 # the tick after the long one started late ...
    assert c.overrun_causes["loop_work"] >= 1 and c.overrun_blocks.get("slow", 0) >= 1   # ... because of it
    assert sum(c.overrun_causes.values()) == c.overruns
    assert c.jitter_p50_us <= c.jitter_p99_us <= c.jitter_p999_us <= c.jitter_max_us
    s = r.summary()["clock"]
    assert set(s) >= {"overrun_causes", "overrun_blocks", "jitter_p999_us", "process", "steal_s"}
    # the hypervisor's steal over the run: a share of the run's wall time on each core, no more
    # (/proc/stat counts in clock ticks: one tick of rounding per core at each end)
    import os
    hz, cores = os.sysconf("SC_CLK_TCK"), os.cpu_count()
    assert set(s["steal_s"]) <= {"all"}                  # no pinned core: no loop_cpu entry
    if os.path.exists("/proc/stat"):
        assert "all" in s["steal_s"]
    for v in s["steal_s"].values():
        assert 0.0 <= v <= r.wall_time_s * cores + 2.0 * cores / hz


def test_vm_steal_time_is_read_from_the_steal_column_of_proc_stat(tmp_path):
    import os

    from hil.cosim.realtime import cpu_steal_s

    stat = tmp_path / "stat"
    stat.write_text("cpu  100 0 50 9000 10 0 5 300 0 0\ncpu0 60 0 20 4500 5 0 3 120 0 0\n"
                    "cpu1 40 0 30 4500 5 0 2 180 0 0\nintr 12345\n")
    hz = os.sysconf("SC_CLK_TCK")
    assert cpu_steal_s(None, str(stat)) == 300 / hz
    assert cpu_steal_s(1, str(stat)) == 180 / hz
    assert cpu_steal_s(7, str(stat)) is None                     # no such core
    assert cpu_steal_s(0, str(tmp_path / "missing")) is None     # no /proc/stat (not Linux)


def test_realtime_on_start_gets_the_first_deadline_and_process_setup_is_restored():
    import os

    seen = []
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    cpu = min(before) if before else None
    ex = Execution(0.001, [FunctionBlock("b", 1, lambda k, t, h: None)],
                   clock=RealTime(cpu=cpu, on_start=seen.append))
    r = ex.run(5)
    assert r.ok and len(seen) == 1 and seen[0] == ex.clock.anchor_ns * 1e-9
    if before:
        assert r.clock.process["applied"].get("cpu") == cpu
        assert os.sched_getaffinity(0) == before       # restored after the run
