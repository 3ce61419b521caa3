"""End-to-end fault tests of the bench: one bench run per fault of the docs/faults.md table.

Each test injects one fault through the ``[faults]`` table (``--set`` values, as ``hil run``) into a
short bench run and checks the documented outcome twice: on ``summary.json`` (status, reason,
``faults.injected``, the rejections the independent model receiver of tests/fault_model.py expects
from the run's CAN log against ``platform_node.frames_rejected``, node
state and faults, link send errors, cueing statuses, FMU retries, safe stop) and on the trace
(legs inside the stroke and the leg limits at every sample, the ``node_state`` transitions, the
park pose and the bounded park ramp after a latched fault, the held setpoint after a cueing fault).

Runs: the ``accel_brake`` scenario (the platform is moving at about 0.09 m/s when the faults fire
at T = 1.5 s, so a park has real work to do), washout cueing (fast); the MPC only for the QP
faults, and ``configs/faults.toml`` as shipped (10 s). The HTML report is not written (the
report is tested elsewhere and costs more than the run itself).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

import hil.analysis.report
from hil.bench.bench import run_bench
from hil.signals import NODE_STATES
from hil.config.bench import load_bench_config
from hil.bench.faults import KINDS
from hil.platform.kinematics import load_platform
from hil.node import REJECT_REASONS, NodeParams
from hil.platform.limits import SMOOTH_TICKS
from hil.analysis.recording import read_trace

from fault_model import bench_frames_of_log, expected_rejections

#: Slow tier (end-to-end bench runs, one per fault): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[1]
PLATFORM = load_platform()
NODE = NodeParams()
DT_S = 0.001
REC_S = 0.01                     # the default record period (one trace row per 10 ms)
CUE_S = 0.01                     # the default cueing period
T_S = 1.5                        # fault time: the platform is moving then (accel_brake)
RANDOM_FROM_S = 0.5              # probability faults from here (the engage at t = 0 stays clean)
BASE = ['run.scenario="accel_brake"', 'cueing.algorithm="washout"']
PARK_M = np.asarray(PLATFORM.neutral_leg_len_m, float) + NODE.park_offset_m
FRAMES_PER_TICK = 2              # LegSetpoint123 + LegSetpoint456 at 1 kHz


# ---------------------------------------------------------------------------------------------
# Runs (each configuration runs once per module; tests share it)
# ---------------------------------------------------------------------------------------------

@dataclass
class Run:
    """One bench run: its summary and trace columns."""

    dir: Path
    s: dict[str, Any]
    col: dict[str, np.ndarray]
    _expected: dict[str, int] | None = None

    @property
    def t(self) -> np.ndarray:
        return self.col["time_s"]

    def legs(self, kind: str = "len") -> np.ndarray:
        """(rows, 6) leg columns: ``len`` (m), ``vel`` (m/s), ``acc`` (m/s²), ``len_cmd`` (m)."""
        unit = {"len": "m", "len_cmd": "m", "vel": "mps", "acc": "mps2"}[kind]
        return np.column_stack([self.col[f"leg{i}_{kind}_{unit}"] for i in range(1, 7)])

    def states(self) -> list[tuple[str, float]]:
        """The node_state column collapsed to (state, time of the first row in it)."""
        ns = self.col["node_state"].astype(int)
        return [(NODE_STATES[ns[k]], float(self.t[k])) for k in range(len(ns)) if k == 0 or ns[k] != ns[k - 1]]

    def state_names(self) -> list[str]:
        return [n for n, _ in self.states()]

    def injected(self) -> dict[str, int]:
        return self.s["faults"]["injected"]

    def expected_rejections(self) -> dict[str, int]:
        """What a correct node rejects of the frames the bench put on the bus (its CAN log)."""
        if self._expected is None:
            self._expected = expected_rejections(bench_frames_of_log(self.dir / "can.blf"))
        return self._expected


@pytest.fixture(scope="module", autouse=True)
def _no_html_report():
    with pytest.MonkeyPatch.context() as mp:
        mp.setattr(hil.analysis.report, "write_report", lambda run_dir: run_dir)
        yield


@pytest.fixture(scope="module")
def bench(tmp_path_factory):
    """``bench(*sets, duration_s=2.0, base=BASE, config=None)`` -> :class:`Run` (cached)."""
    runs: dict[tuple, Run] = {}

    def run(*sets: str, duration_s: float | None = 2.0, base: tuple[str, ...] = tuple(BASE),
            config: Path | None = None) -> Run:
        key = (config, base, duration_s, sets)
        if key not in runs:
            extra = [] if duration_s is None else [f"run.duration_s={duration_s}"]
            cfg = load_bench_config(config, [*base, *extra, *sets])
            run_dir, summary = run_bench(cfg, tmp_path_factory.mktemp("fault") / "run")
            names, _, data = read_trace(run_dir / "trace.csv")
            runs[key] = Run(run_dir, summary, {n: data[:, k] for k, n in enumerate(names)})
        return runs[key]

    return run


# ---------------------------------------------------------------------------------------------
# Checks every fault shares
# ---------------------------------------------------------------------------------------------

def assert_safe(r: Run) -> None:
    """Legs inside the stroke and the leg limits at every sample, no limit violation, finite trace."""
    assert r.s["metrics"]["limit_violations"] == 0, r.s["metrics"]
    for name, c in r.col.items():
        assert np.all(np.isfinite(c)), f"non-finite values in trace column {name}"
    legs, vel, acc = r.legs("len"), r.legs("vel"), r.legs("acc")
    assert legs.min() >= PLATFORM.len_min_m and legs.max() <= PLATFORM.len_max_m, (legs.min(), legs.max())
    assert np.abs(vel).max() <= PLATFORM.vel_max_mps, np.abs(vel).max()
    assert np.abs(acc).max() <= PLATFORM.acc_max_mps2, np.abs(acc).max()
    cmd = r.legs("len_cmd")
    assert cmd.min() >= PLATFORM.len_min_m + NODE.stroke_margin_m - 1e-12
    assert cmd.max() <= PLATFORM.len_max_m - NODE.stroke_margin_m + 1e-12


def assert_only(r: Run, **expected: int | None) -> dict[str, int]:
    """Only the given kinds were injected (an int: exactly that many; None: at least one)."""
    inj = r.injected()
    assert set(inj) == set(KINDS)
    for kind, n in inj.items():
        if kind not in expected:
            assert n == 0, f"{kind} injected {n} times, expected none"
        elif expected[kind] is None:
            assert n > 0, f"{kind} was never injected"
        else:
            assert n == expected[kind], f"{kind}: injected {n}, expected {expected[kind]}"
    return inj


def assert_rejections_as_expected(r: Run, **counts: int) -> dict[str, int]:
    """The node rejected, per reason, what the injector's model receiver expected (and ``counts``)."""
    exp = r.expected_rejections()
    got = r.s["platform_node"]["frames_rejected"]
    assert set(exp) == set(got) == set(REJECT_REASONS)
    assert got == exp, f"node rejected {got}, the model receiver expected {exp}"
    assert sum(exp.values()) == r.s["platform_node"]["frames_rejected_total"]
    for reason in REJECT_REASONS:
        want = counts.get(reason, 0)
        assert got[reason] == want, f"{reason}: rejected {got[reason]}, expected {want}"
    return got


def assert_stays_engaged(r: Run, duration_s: float = 2.0) -> None:
    """Completed, the node engaged all along (after the engage at t = 0) and at the end."""
    assert r.s["status"] == "completed", r.s["reason"]
    assert r.s["sim_time_s"] == pytest.approx(duration_s)
    node = r.s["platform_node"]
    assert node["final_state"] == "engaged" and node["faults"] == [] and node["active_faults"] == []
    names = r.state_names()
    assert names[0] == "off" and names[-1] == "engaged" and names.count("engaged") == 1, r.states()
    assert set(names) <= {"off", "parked", "engaging", "engaged"}, r.states()
    assert "safe_stop" not in r.s


def assert_latched_and_parked(r: Run, fault: str, t_fault_s: float, t_last_valid_s: float,
                              duration_s: float, min_travel_m: float = 0.01) -> None:
    """The documented latched-fault outcome: fault at ``t_fault_s``, ramp to the park pose, parked.

    ``t_last_valid_s``: the last setpoint the node accepted (the stale-setpoint brake starts there);
    ``min_travel_m``: the park must have moved a leg at least this far (else the test is vacuous).
    """
    s = r.s
    assert s["status"] == "completed", s["reason"]
    assert s["sim_time_s"] == pytest.approx(duration_s)
    node = s["platform_node"]
    assert node["final_state"] == "fault"
    assert node["active_faults"] == [fault]
    assert [f["name"] for f in node["faults"]] == [fault]
    assert node["faults"][0]["t_s"] == pytest.approx(t_fault_s, abs=1e-9)
    # trace: engaged -> fault (no other state after the engage), first fault row right after the latch
    states = r.states()
    names = [n for n, _ in states]
    k = names.index("engaged")
    assert names[k:] == ["engaged", "fault"], states
    t_first_fault = states[k + 1][1]
    assert t_fault_s < t_first_fault <= t_fault_s + REC_S + 1e-9, states
    # at the park pose at the end (commanded exactly, the servos within a micrometre)
    cmd, legs, vel = r.legs("len_cmd"), r.legs("len"), r.legs("vel")
    np.testing.assert_allclose(cmd[-1], PARK_M, atol=1e-9)
    np.testing.assert_allclose(legs[-1], PARK_M, atol=1e-6)
    assert np.abs(vel[-1]).max() < 1e-5
    # bounded motion from the last valid setpoint on: commanded legs brake at <= brake_acc, then
    # ramp at <= ramp_vel / ramp_acc (finite differences of the 10 ms rows bound the mean rate)
    t = r.t
    after = t >= t_last_valid_s - 1e-9
    v_cmd = np.diff(cmd[after], axis=0) / REC_S
    a_cmd = np.diff(cmd[after], n=2, axis=0) / REC_S**2
    assert np.abs(a_cmd).max() <= NODE.brake_acc_mps2 + 1e-6, np.abs(a_cmd).max()
    v_fault = np.abs(vel[np.searchsorted(t, t_fault_s)]).max()
    brake_s = max(v_fault - NODE.ramp_vel_mps, 0.0) / NODE.brake_acc_mps2
    ramp = t[after][1:] >= t_fault_s + brake_s + 2 * REC_S
    assert np.abs(v_cmd[ramp]).max() <= NODE.ramp_vel_mps + 1e-9, np.abs(v_cmd[ramp]).max()
    assert np.abs(a_cmd[ramp[1:]]).max() <= NODE.ramp_acc_mps2 + 1e-6, np.abs(a_cmd[ramp[1:]]).max()
    moved = np.abs(cmd[after] - PARK_M).max()
    assert moved >= min_travel_m, f"the platform was only {moved} m from the park pose: the park test is vacuous"


def assert_vehicle_safe_stop(r: Run, t_fault_s: float, reason_part: str) -> None:
    """The documented vehicle-failure outcome: hold, park, end ``failed`` once parked."""
    s = r.s
    assert s["status"] == "failed"
    reason = s["reason"]
    assert "vehicle" in reason and reason_part in reason and "platform parked at t = " in reason, reason
    stop = s["safe_stop"]
    assert stop["t_s"] == pytest.approx(t_fault_s) and "vehicle" in stop["reason"]
    t_parked = float(reason.rsplit("platform parked at t = ", 1)[1].split(" s")[0])
    assert t_fault_s < t_parked <= t_fault_s + 5.0
    assert s["sim_time_s"] == pytest.approx(t_parked + DT_S, abs=1e-9)   # ended with the parked tick
    node = s["platform_node"]
    assert node["final_state"] == "parked"
    assert node["faults"] == [] and node["active_faults"] == [], "the held stream must keep the watchdog quiet"
    # trace readable up to then: rows every 10 ms up to the end of the run, all finite
    t = r.t
    assert t[-1] <= s["sim_time_s"] + 1e-9 and s["sim_time_s"] - t[-1] < REC_S
    assert np.allclose(np.diff(t), REC_S)
    names = [n for n, _ in r.states()]
    k = names.index("engaged")
    assert names[k:] in (["engaged", "parking"], ["engaged", "parking", "parked"]), r.states()
    # the setpoint stream holds the last setpoint from the failure on (nothing of the NaN passed on)
    hold = t > t_fault_s + DT_S
    for n in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad"):
        sp = r.col[f"setpoint_{n}"][hold]
        assert np.all(sp == sp[0]), f"setpoint_{n} moved during the safe stop"
    # the legs ramp to the park pose (the last row is at most one record period before "parked")
    cmd = r.legs("len_cmd")
    np.testing.assert_allclose(cmd[-1], PARK_M, atol=NODE.ramp_vel_mps * REC_S)
    v_cmd = np.diff(cmd[hold], axis=0) / REC_S
    assert np.abs(v_cmd).max() <= max(NODE.ramp_vel_mps, np.abs(r.legs("vel")[hold][0]).max()) + 1e-9
    assert np.abs(cmd[hold] - PARK_M).max() > 0.01, "the park test is vacuous: the legs were at park"


# ---------------------------------------------------------------------------------------------
# Link faults
# ---------------------------------------------------------------------------------------------

def _random_frames(duration_s: float = 2.0) -> int:
    """Setpoint frames inside the probability window."""
    return int(round((duration_s - RANDOM_FROM_S) / DT_S)) * FRAMES_PER_TICK


def _within_binomial(n: int, trials: int, p: float, sigmas: float = 5.0) -> bool:
    mean, sd = trials * p, (trials * p * (1 - p)) ** 0.5
    return abs(n - mean) <= sigmas * sd


def test_one_percent_bit_flip_corruption_is_detected_every_time(bench):
    r = bench("faults.link.corrupt_probability=0.01", f"faults.link.random_from_s={RANDOM_FROM_S}")
    inj = assert_only(r, corrupt=None)["corrupt"]
    crc = r.s["platform_node"]["frames_rejected"]["crc"]
    assert crc == inj, f"the node detected {crc} of {inj} corrupted frames"
    assert_rejections_as_expected(r, crc=inj)
    assert _within_binomial(inj, _random_frames(), 0.01), inj
    assert_stays_engaged(r)
    assert_safe(r)


def test_drop_probability_is_absorbed(bench):
    r = bench("faults.link.drop_probability=0.01", f"faults.link.random_from_s={RANDOM_FROM_S}")
    inj = assert_only(r, drop=None)["drop"]
    assert _within_binomial(inj, _random_frames(), 0.01), inj
    exp = r.expected_rejections()
    assert_rejections_as_expected(r, sequence=exp["sequence"])
    assert exp["sequence"] < inj            # only a gap of > 2 counter steps costs a rejection
    assert_stays_engaged(r)
    assert_safe(r)


def test_short_drop_burst_is_absorbed(bench):
    dur = 0.012                              # < the 20 ms watchdog
    r = bench(f"faults.link.drop_bursts=[{{start_s={T_S}, duration_s={dur}}}]")
    assert_only(r, drop_burst=int(round(dur / DT_S)) * FRAMES_PER_TICK)
    assert_rejections_as_expected(r, sequence=2)    # the first frame of each id after the gap
    assert_stays_engaged(r)
    assert_safe(r)


def test_long_drop_burst_trips_the_watchdog_and_parks(bench):
    dur = 0.05                               # > the 20 ms watchdog
    r = bench(f"faults.link.drop_bursts=[{{start_s={T_S}, duration_s={dur}}}]", duration_s=2.8)
    assert_only(r, drop_burst=int(round(dur / DT_S)) * FRAMES_PER_TICK)
    # the frames after the burst reach a node in fault: the counters jumped, one sequence per id
    assert_rejections_as_expected(r, sequence=2)
    assert_latched_and_parked(r, "watchdog", T_S + NODE.watchdog_s, T_S - DT_S, 2.8)
    assert_safe(r)


def test_short_delay_is_absorbed(bench):
    r = bench("faults.link.delay_ms=10", f"faults.link.delay_start_s={T_S}", "faults.link.delay_duration_s=0.2")
    assert_only(r, delay=int(round(0.2 / DT_S)) * FRAMES_PER_TICK)     # every frame of the window held
    assert_rejections_as_expected(r)                                     # late but valid counters
    assert_stays_engaged(r)
    assert_safe(r)


def test_delay_longer_than_the_watchdog_parks(bench):
    r = bench("faults.link.delay_ms=30", f"faults.link.delay_start_s={T_S}", "faults.link.delay_duration_s=0.2",
              duration_s=2.8)
    assert_only(r, delay=int(round(0.2 / DT_S)) * FRAMES_PER_TICK)
    assert_rejections_as_expected(r)
    assert_latched_and_parked(r, "watchdog", T_S + NODE.watchdog_s, T_S - DT_S, 2.8)
    assert_safe(r)


def test_duplicates_are_rejected_as_repeated(bench):
    r = bench("faults.link.duplicate_probability=0.01", f"faults.link.random_from_s={RANDOM_FROM_S}")
    inj = assert_only(r, duplicate=None)["duplicate"]
    assert _within_binomial(inj, _random_frames(), 0.01), inj
    assert_rejections_as_expected(r, repeated=inj)
    assert_stays_engaged(r)
    assert_safe(r)


def test_reorder_within_pair_is_harmless(bench):
    r = bench("faults.link.reorder_probability=0.02", f"faults.link.random_from_s={RANDOM_FROM_S}")
    inj = assert_only(r, reorder=None)["reorder"]
    assert _within_binomial(inj, _random_frames() // FRAMES_PER_TICK, 0.02), inj
    assert_rejections_as_expected(r)
    assert r.s["platform_node"]["setpoints_received"] == int(round(2.0 / DT_S))   # every pair assembled
    assert_stays_engaged(r)
    assert_safe(r)


def test_reorder_with_previous_pair_rejects_the_late_pair(bench):
    r = bench("faults.link.reorder_probability=0.02", f"faults.link.random_from_s={RANDOM_FROM_S}",
              'faults.link.reorder_mode="with_previous_pair"')
    inj = assert_only(r, reorder=None)["reorder"]
    seq = r.expected_rejections()["sequence"]
    # one per id for the late pair; a pair reordered right after another costs one more per id
    assert seq >= 2 * inj, (seq, inj)
    assert_rejections_as_expected(r, sequence=seq)
    assert r.s["platform_node"]["setpoints_received"] == int(round(2.0 / DT_S)) - inj
    assert_stays_engaged(r)
    assert_safe(r)


def test_short_stuck_counter_is_rejected_as_repeated_then_one_sequence(bench):
    n = 5                                    # ticks stuck (< e2e_error_limit and < the watchdog)
    r = bench(f"faults.link.stuck_counter_start_s={T_S}", f"faults.link.stuck_counter_duration_s={n * DT_S}")
    rewritten = FRAMES_PER_TICK * (n - 1)    # the first frame of each id in the window goes out as is
    assert_only(r, stuck_counter=rewritten)
    assert_rejections_as_expected(r, repeated=rewritten, sequence=FRAMES_PER_TICK)   # jump back by n > 2
    assert_stays_engaged(r)
    assert_safe(r)


def test_long_stuck_counter_latches_counter_and_parks(bench):
    # 10 repeated counters in a row on one id latch "counter" (e2e_error_limit), before the watchdog
    r = bench(f"faults.link.stuck_counter_start_s={T_S}", "faults.link.stuck_counter_duration_s=0.05",
              duration_s=2.8)
    assert_only(r, stuck_counter=FRAMES_PER_TICK * 49)
    exp = r.expected_rejections()
    assert_rejections_as_expected(r, repeated=FRAMES_PER_TICK * 49, sequence=exp["sequence"])
    t_latch = T_S + NODE.e2e_error_limit * DT_S
    assert_latched_and_parked(r, "counter", t_latch, T_S, 2.8)
    assert_safe(r)


def test_silence_trips_the_watchdog_and_parks_with_bounded_motion(bench):
    r = bench(f"faults.link.silence_from_s={T_S}", duration_s=2.8)
    assert_only(r, silence=int(round((2.8 - T_S) / DT_S)) * FRAMES_PER_TICK)
    assert_rejections_as_expected(r)
    node = r.s["platform_node"]
    assert node["faults"] == [{"name": "watchdog", "t_s": pytest.approx(T_S + 0.02, abs=1e-9)}]
    assert_latched_and_parked(r, "watchdog", T_S + 0.02, T_S - DT_S, 2.8)
    assert_safe(r)


def test_bus_errors_are_counted_and_lose_the_frame(bench):
    r = bench("faults.link.bus_error_probability=0.01", f"faults.link.random_from_s={RANDOM_FROM_S}",
              f"faults.link.bus_error_bursts=[{{start_s={T_S}, duration_s=0.005}}]")
    inj = assert_only(r, bus_error=None)["bus_error"]
    link = r.s["link"]
    assert link["send_errors"] == inj and link["bench"]["send_errors"] == inj and link["node"]["send_errors"] == 0
    assert inj >= 5 * FRAMES_PER_TICK
    assert _within_binomial(inj - 5 * FRAMES_PER_TICK, _random_frames(), 0.01, sigmas=6.0), inj
    # every frame the bench put out was either sent or failed: 2 per tick plus the engage command
    assert link["bench"]["frames_sent"] + inj == int(round(2.0 / DT_S)) * FRAMES_PER_TICK + 1
    exp = r.expected_rejections()
    assert exp["sequence"] >= FRAMES_PER_TICK    # the burst's 5-step counter gap
    assert_rejections_as_expected(r, sequence=exp["sequence"])
    assert_stays_engaged(r)
    assert_safe(r)


# ---------------------------------------------------------------------------------------------
# FMU faults
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("key, reason_part", [("error_at_s", "Error"), ("nan_at_s", "non-finite")])
def test_vehicle_error_or_nan_holds_parks_and_fails(bench, key, reason_part):
    r = bench(f"faults.vehicle.{key}={T_S}", duration_s=3.0)
    assert_only(r, **{f"vehicle_{key.removesuffix('_at_s')}": 1})
    assert_rejections_as_expected(r)
    assert r.s["fmu_retries"] == {"vehicle": 0, "platform": 0}
    assert_vehicle_safe_stop(r, T_S, reason_part)
    assert_safe(r)


def test_vehicle_discard_retry_succeeds(bench):
    r = bench(f"faults.vehicle.discard_at_s={T_S}", "faults.vehicle.discard_attempts=1")
    assert_only(r, vehicle_discard=1)
    assert r.s["fmu_retries"] == {"vehicle": 1, "platform": 0}
    assert_stays_engaged(r)
    assert_safe(r)
    # the vehicle went on: the speed keeps rising through the retried step (accelerating)
    speed = r.col["speed_mps"]
    k = np.searchsorted(r.t, T_S)
    assert np.all(np.diff(speed[k - 5:k + 5]) > 0)


def test_vehicle_discard_twice_is_an_error(bench):
    r = bench(f"faults.vehicle.discard_at_s={T_S}", "faults.vehicle.discard_attempts=2", duration_s=3.0)
    assert_only(r, vehicle_discard=1)
    assert r.s["fmu_retries"] == {"vehicle": 1, "platform": 0}
    assert_vehicle_safe_stop(r, T_S, "Discard again")
    assert_safe(r)


@pytest.mark.parametrize("key, reason_part", [("error_at_s", "Error"), ("nan_at_s", "non-finite"),
                                              ("discard_at_s", "Discard again")])
def test_platform_error_nan_or_double_discard_fails_at_once(bench, key, reason_part):
    sets = [f"faults.platform.{key}={T_S}"] + (["faults.platform.discard_attempts=2"] if "discard" in key else [])
    r = bench(*sets)
    assert_only(r, **{f"platform_{key.removesuffix('_at_s')}": 1})
    s = r.s
    assert s["status"] == "failed"
    assert "platform" in s["reason"] and reason_part in s["reason"], s["reason"]
    assert s["sim_time_s"] == pytest.approx(T_S)          # at once: the failing tick is not completed
    assert "safe_stop" not in s
    # the trace is flushed up to the failure
    assert r.t[-1] == pytest.approx(T_S) and np.allclose(np.diff(r.t), REC_S)
    assert r.state_names()[-1] == "engaged"
    assert_rejections_as_expected(r)
    assert_safe(r)


def test_platform_discard_retry_succeeds(bench):
    r = bench(f"faults.platform.discard_at_s={T_S}")
    assert_only(r, platform_discard=1)
    assert r.s["fmu_retries"] == {"vehicle": 0, "platform": 1}
    assert_stays_engaged(r)
    assert_safe(r)


# ---------------------------------------------------------------------------------------------
# Cueing faults
# ---------------------------------------------------------------------------------------------

#: Fault runs whose setpoint stream is checked tick by tick.
EVERY_TICK = "run.record_period_s=0.001"


def assert_setpoint_comes_to_rest_in_one_period(r: Run, t_s: float) -> None:
    """Over the faulted period the pose setpoint stream comes to rest on the last target (its
    velocity falls linearly to zero, no step), and it moves before and after it (a run with
    :data:`EVERY_TICK`)."""
    t = r.t
    assert np.diff(t[:3]) == pytest.approx(DT_S), "expected a trace of every tick"
    k = int(np.searchsorted(t, t_s - 1e-9))          # the row at t_s: end of the period before
    per = int(round(CUE_S / DT_S))
    sp = np.column_stack([r.col[f"setpoint_{n}"] for n in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad",
                                                           "yaw_rad")])
    step = np.linalg.norm(np.diff(sp, axis=0), axis=1)        # step[j]: from row j to row j + 1
    before, held, after = step[k - per:k], step[k:k + per], step[k + per:k + 2 * per]
    assert before.min() > 0 and after.max() > 0, "the setpoint does not move around the fault: the test is vacuous"
    assert np.all(np.diff(held) <= 1e-12), f"the stream did not slow down steadily: {held}"
    assert held[0] <= before[-1] + 1e-12 and held[-1] <= 0.1 * held[0], \
        f"the stream did not come to rest in the faulted period: {held}"


def test_cueing_exception_brings_the_stream_to_rest_on_the_last_target(bench):
    r = bench(f"faults.cueing.exception_at_s={T_S}", EVERY_TICK)
    assert_only(r, cueing_exception=1)
    cue = r.s["cueing"]
    assert cue["status_counts"].get("fallback:exception") == 1 and cue["exceptions"] == 1
    assert sum(cue["status_counts"].values()) == int(round(2.0 / CUE_S))
    assert cue["steps"] == int(round(2.0 / CUE_S)) - 1
    assert_setpoint_comes_to_rest_in_one_period(r, T_S)
    assert_stays_engaged(r)
    assert_safe(r)


def test_cueing_overrun_counts_a_deadline_miss_and_brings_the_stream_to_rest(bench):
    r = bench(f"faults.cueing.overrun_at_s={T_S}", EVERY_TICK)
    assert_only(r, cueing_overrun=1)
    cue = r.s["cueing"]
    assert cue["status_counts"].get("overrun") == 1
    assert cue["deadline_misses"] >= 1          # the injected one (+ any real one on a busy machine)
    assert cue["steps"] == int(round(2.0 / CUE_S)) - 1
    assert_setpoint_comes_to_rest_in_one_period(r, T_S)
    assert_stays_engaged(r)
    assert_safe(r)


@pytest.mark.parametrize("kind", ["qp_infeasible", "qp_status"])
def test_qp_fault_with_washout_brings_the_stream_to_rest(bench, kind):
    r = bench(f"faults.cueing.{kind}_at_s={T_S}", EVERY_TICK)
    assert_only(r, **{f"cueing_{kind}": 1})
    cue = r.s["cueing"]
    assert cue["status_counts"].get(f"fallback:{kind}") == 1, cue["status_counts"]
    assert cue["steps"] == int(round(2.0 / CUE_S)) - 1
    assert_setpoint_comes_to_rest_in_one_period(r, T_S)
    assert_stays_engaged(r)
    assert_safe(r)


MPC = ('run.scenario="accel_brake"', 'cueing.algorithm="mpc"')
MPC_QP = {"qp_infeasible": "fallback:solver-primal_infeasible", "qp_status": "fallback:solver-max_iter_reached"}


@pytest.mark.parametrize("kind", sorted(MPC_QP))
def test_qp_fault_with_the_mpc_stays_within_limits(bench, kind):
    r = bench(f"faults.cueing.{kind}_at_s=1.2", base=MPC, duration_s=1.5)
    assert_only(r, **{f"cueing_{kind}": 1})
    assert sum(r.s["cueing"]["status_counts"].values()) == int(round(1.5 / CUE_S))
    assert_stays_engaged(r, 1.5)
    assert_safe(r)


@pytest.mark.parametrize("kind", sorted(MPC_QP))
def test_qp_fault_with_the_mpc_takes_its_solver_fallback(bench, kind):
    r = bench(f"faults.cueing.{kind}_at_s=1.2", base=MPC, duration_s=1.5)
    counts = r.s["cueing"]["status_counts"]
    assert counts.get(MPC_QP[kind]) == 1, counts
    assert r.s["cueing"]["steps"] == int(round(1.5 / CUE_S))       # the MPC stepped (its fallback)


# ---------------------------------------------------------------------------------------------
# The shipped example configs/faults.toml
# ---------------------------------------------------------------------------------------------

SHIPPED = REPO / "configs" / "faults.toml"
#: docs/faults.md, "Detection against injection": the shipped link faults over 10 s.
SHIPPED_INJECTED = {"drop_burst": 24, "corrupt": 126}
SHIPPED_REJECTED = {"crc": 127, "repeated": 35, "sequence": 4}


def _check_shipped(r: Run) -> None:
    s = r.s
    assert s["status"] == "completed", s["reason"]
    assert s["sim_time_s"] == pytest.approx(10.0)
    inj = assert_only(r, corrupt=None, duplicate=None, drop_burst=None, stuck_counter=None, silence=None)
    for kind, n in SHIPPED_INJECTED.items():
        assert inj[kind] == n, (kind, inj[kind])
    assert inj["stuck_counter"] == FRAMES_PER_TICK * 4
    assert inj["silence"] == int(round(3.0 / DT_S)) * FRAMES_PER_TICK
    assert_rejections_as_expected(r, **SHIPPED_REJECTED)
    assert_latched_and_parked(r, "watchdog", 7.0 + NODE.watchdog_s, 7.0 - DT_S, 10.0, min_travel_m=0.0)
    assert_safe(r)


def test_shipped_fault_config_with_washout_completes_and_parks_after_the_silence(bench):
    r = bench(base=('cueing.algorithm="washout"',), duration_s=None, config=SHIPPED)
    _check_shipped(r)


def test_shipped_fault_config_as_shipped_with_the_mpc(bench):
    r = bench(base=(), duration_s=None, config=SHIPPED)
    assert r.s["cueing"]["algorithm"] == "mpc"
    _check_shipped(r)


# ---------------------------------------------------------------------------------------------
# Forged frames from another sender on the bus (faults.link.forge_*)
# ---------------------------------------------------------------------------------------------

@pytest.mark.parametrize("crc", ["wrong", "valid"])
def test_forged_frames_on_every_id_break_no_limit_and_are_counted_exactly(bench, crc):
    """Garbage (any id, any length) or CRC-valid forgeries (setpoint and command ids, random
    counters and values) between the bench's frames, about one every 3 ms from 0.5 s: no limit
    is broken, and the node's rejections per reason (over 255 of them) are the model receiver's
    on the frames of the CAN log. A CRC-valid forged command may park or e-stop the platform."""
    ids = "[]" if crc == "wrong" else "[256, 272, 273]"      # command, setpoint ids
    r = bench("faults.link.forge_probability=0.3", f"faults.link.forge_crc=\"{crc}\"",
              f"faults.link.forge_ids={ids}", f"faults.link.random_from_s={RANDOM_FROM_S}")
    assert r.s["status"] == "completed", r.s["reason"]
    inj = assert_only(r, forge=None)
    assert inj["forge"] > 255
    assert_safe(r)
    got = r.s["platform_node"]["frames_rejected"]
    assert got == r.expected_rejections()
    assert r.s["platform_node"]["frames_rejected_total"] > 255
    if crc == "wrong":                    # garbage only: the bench's own stream goes on, engaged
        assert_stays_engaged(r)
        assert r.s["platform_node"]["frames_rejected_total"] + r.s["platform_node"]["frames_ignored"] \
            == inj["forge"]


# ---------------------------------------------------------------------------------------------
# The operator's commands (faults.operator): E-stop, reset, engage again through the engage ramp
# ---------------------------------------------------------------------------------------------

def test_operator_estop_reset_engage_resumes_through_the_engage_ramp(bench):
    """An E-stop while driving, a reset, an engage: the bench keeps cueing and streaming, the node
    parks, then blends the legs from the park pose into the moving setpoints over
    ``node.engage_ramp_s`` (3 s here: the [node] key reaches the node; the washout holds the legs
    up to 13 cm from park then, which 3 s blend inside the ramp's 0.1 m/s) and is engaged again."""
    from hil.node.node import engage_blend
    from hil.platform.kinematics import inverse_kinematics

    ramp_s, T0 = 3.0, 2.8
    r = bench("faults.operator.estop_at_s=1.5", "faults.operator.reset_at_s=2.3",
              "faults.operator.engage_at_s=2.8", f"node.engage_ramp_s={ramp_s}", duration_s=6.3)
    assert r.s["status"] == "completed", r.s["reason"]
    assert_only(r, operator_estop=1, operator_reset=1, operator_engage=1)
    assert_safe(r)
    node = r.s["platform_node"]
    assert [f["name"] for f in node["faults"]] == ["estop"] and node["active_faults"] == []
    assert node["final_state"] == "engaged"
    assert node["engage_ramps"] == [{"t_s": pytest.approx(T0), "duration_s": pytest.approx(ramp_s),
                                     "limited": False}]
    names = r.state_names()
    after = [n for n in names[names.index("engaged"):] if n != "parking"]     # (parking: under a row at park)
    assert after == ["engaged", "fault", "parked", "engaging", "engaged"], r.states()
    t_engaged = next(t for n, t in r.states()[::-1] if n == "engaged")
    assert T0 + ramp_s <= t_engaged <= T0 + ramp_s + REC_S + 1e-9
    # the ramp: park + s(t)·(legs of the setpoint − park), to the link's quanta
    t = r.t
    ramp = (t >= T0) & (t < T0 + ramp_s)
    sp = np.column_stack([r.col[f"setpoint_{n}"] for n in ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad",
                                                            "yaw_rad")])
    # (the node's trajectory is the setpoints' through its de-quantising FIR: SMOOTH_TICKS - 1 ticks late)
    late = t[ramp] - (SMOOTH_TICKS - 1) * NodeParams().dt_s
    traj = np.array([inverse_kinematics(PLATFORM, [np.interp(x, t, c) for c in sp.T]) for x in late])
    s = np.array([engage_blend((x - T0) / ramp_s) for x in t[ramp]])[:, None]
    cmd = r.legs("len_cmd")[ramp]
    assert np.abs(cmd - (PARK_M + s * (traj - PARK_M))).max() < 1e-5      # the link's quantum
    assert np.abs(traj - PARK_M).max() > 5e-3             # the setpoints were away from park: not vacuous
    np.testing.assert_allclose(r.legs("len_cmd")[t >= T0 + ramp_s + REC_S][0],
                               inverse_kinematics(PLATFORM, sp[t >= T0 + ramp_s + REC_S][0]), atol=5e-5)
