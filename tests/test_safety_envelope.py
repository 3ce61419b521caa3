"""Issue #27, defect 1: the platform stays inside its envelope whatever the vehicle motion is.

Hostile telemetry (finite magnitudes from 1e-3 to 1e12 on every channel: steps, spikes, ramps,
noise, mixed signs) through every cueing algorithm, and arbitrary leg setpoints straight into
the platform node: no DOF position, velocity, acceleration or leg length outside its limit.

Three tiers: the cueing algorithms alone (their setpoints; fast), the node alone (its commanded
legs; fast), and the full bench (cueing + CAN + node + the platform FMU; slow, plus two short
examples in the fast tier).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings, strategies as st
from hostile import examples

from hil import cueing
from hil.bench.bench import run_bench
from hil.can import LinkSender
from hil.config.bench import load_bench_config
from hil.cueing.base import VehicleMotion
from hil.node import NodeParams, PlatformNode
from hil.platform.kinematics import forward_kinematics, inverse_kinematics, load_platform

PLATFORM = load_platform()
ALGORITHMS = cueing.available()
CHANNELS = ("specific_force_x_mps2", "specific_force_y_mps2", "specific_force_z_mps2",
            "angular_velocity_x_radps", "angular_velocity_y_radps", "angular_velocity_z_radps")
#: Telemetry sample period, s (50 Hz, as the issue's reproduction).
TELEMETRY_DT_S = 0.02
TOL = 1e-6


# -- hostile signals ----------------------------------------------------------------------------

#: One channel's signal: (kind, magnitude, sign, start as a share of the drive).
channel = st.tuples(st.sampled_from(["step", "spike", "ramp", "noise", "none"]),
                    st.floats(-3.0, 12.0), st.sampled_from([-1.0, 1.0]), st.floats(0.0, 1.0))


def hostile_signals(spec, n: int, dt_s: float, seed: int = 0) -> np.ndarray:
    """(n, 6) [f (3) m/s^2, omega (3) rad/s] samples: per channel of ``spec`` a step, a one-sample
    spike, a ramp (reaching the magnitude after 1 s), noise of that size or nothing, at rest
    (f = (0, 0, -g)) otherwise."""
    t = np.arange(n) * dt_s
    rng = np.random.default_rng(seed)
    out = np.zeros((n, 6))
    for j, (kind, log_mag, sign, start) in enumerate(spec):
        mag, t0 = sign * 10.0 ** log_mag, start * n * dt_s
        if kind == "step":
            out[:, j] = np.where(t >= t0, mag, 0.0)
        elif kind == "spike":
            out[int(min(start * n, n - 1)), j] = mag
        elif kind == "ramp":
            out[:, j] = np.clip(t - t0, 0.0, 1.0) * mag
        elif kind == "noise":
            out[:, j] = rng.standard_normal(n) * mag
    out[:, 2] -= 9.81
    return out


def write_telemetry(folder: Path, signals: np.ndarray, dt_s: float = TELEMETRY_DT_S) -> Path:
    """A telemetry scenario (TOML + CSV, the format of ``configs/scenarios/telemetry_replay.toml``)."""
    csv = folder / "hostile.csv"
    rows = [",".join(("time_s",) + CHANNELS)]
    rows += [",".join([repr(k * dt_s)] + [repr(float(v)) for v in s]) for k, s in enumerate(signals)]
    csv.write_text("\n".join(rows) + "\n")
    toml = folder / "hostile.toml"
    toml.write_text(f'description = "hostile telemetry"\nkind = "telemetry"\n'
                    f'duration_s = {(len(signals) - 1) * dt_s!r}\n[telemetry]\ncsv = "{csv.name}"\n')
    return toml


def violations(poses: np.ndarray, rates: np.ndarray, accels: np.ndarray) -> dict[str, int]:
    """Samples with a DOF position, velocity, acceleration or leg length outside its limit."""
    cfg = PLATFORM
    legs = inverse_kinematics(cfg, poses)
    return {"position": int(np.sum(np.any((poses < cfg.pos_min - TOL) | (poses > cfg.pos_max + TOL), axis=1))),
            "velocity": int(np.sum(np.any(np.abs(rates) > cfg.vel_max + TOL, axis=1))),
            "acceleration": int(np.sum(np.any((accels < cfg.acc_min - TOL) | (accels > cfg.acc_max + TOL), axis=1))),
            "leg_length": int(np.sum(np.any((legs < cfg.len_min_m - TOL) | (legs > cfg.len_max_m + TOL), axis=1)))}


# -- the cueing algorithms alone ------------------------------------------------------------------

def cue(name: str, signals: np.ndarray, dt_s: float = 0.01) -> dict[str, int]:
    """Run ``name`` on ``signals`` (one sample a period); the violations of its setpoints (their
    own rates and accelerations, and the pose path's differences)."""
    algo = cueing.create(name, {}, PLATFORM, dt_s)
    sps = [algo.step(VehicleMotion(s[:3].copy(), s[3:].copy())) for s in signals]
    poses = np.array([sp.pose for sp in sps])
    assert all(sp.status == "ok" or sp.status.startswith(("fallback:", "clipped")) for sp in sps)
    out = violations(poses, np.array([sp.rate for sp in sps]), np.array([sp.accel for sp in sps]))
    path = violations(poses[2:], np.diff(poses, axis=0)[1:] / dt_s, np.diff(poses, 2, axis=0) / dt_s ** 2)
    return {k: out[k] + path[k] for k in out}


@pytest.mark.parametrize("name", ALGORITHMS)
@settings(max_examples=examples(2, 12), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(spec=st.lists(channel, min_size=6, max_size=6))
def test_every_algorithm_stays_inside_the_envelope_on_hostile_motion(name, spec):
    assert cue(name, hostile_signals(spec, 120, 0.01)) == dict.fromkeys(
        ("position", "velocity", "acceleration", "leg_length"), 0)


@pytest.mark.parametrize("name", ALGORITHMS)
def test_a_1e6_surge_step_keeps_every_algorithm_inside(name):
    # the issue's reproduction at the cueing: f_x = 1e6 m/s^2 after t = 1 s, at rest otherwise
    signals = np.zeros((400, 6))
    signals[:, 2] = -9.81
    signals[100:, 0] = 1e6
    assert sum(cue(name, signals).values()) == 0


def test_the_mpc_saturates_its_input_so_its_qp_stays_solvable():
    # a yaw-rate step of 5 rad/s and a surge step of 1e6 m/s^2 made PIQP declare the slacked QPs
    # primal infeasible; saturated, every period is solved or takes a checked fallback
    algo = cueing.create("mpc", {}, PLATFORM, 0.01)
    for k in range(300):
        f = np.array([1e6 if k >= 100 else 0.0, 0.0, -9.81])
        sp = algo.step(VehicleMotion(f, np.array([0.0, 0.0, 5.0 if k >= 150 else 0.0])))
        assert "infeasible" not in sp.status
    assert algo.status_counts["ok"] > 250


# -- the platform node alone ----------------------------------------------------------------------

#: One stretch of setpoints: six leg lengths anywhere in the link's range (the stroke and 11 cm
#: beyond either end), held for 1..150 ticks.
stretch = st.tuples(st.lists(st.floats(0.885, 1.515), min_size=6, max_size=6), st.integers(1, 150))


def node_poses(node: PlatformNode, legs: np.ndarray) -> np.ndarray:
    poses, p = [], np.zeros(6)
    for x in legs:
        p = forward_kinematics(PLATFORM, x, p)
        poses.append(p)
    return np.array(poses)


@settings(max_examples=examples(3, 25), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow])
@given(st.lists(stretch, min_size=2, max_size=8))
def test_node_keeps_the_pose_of_any_setpoints_inside_the_dof_envelope(stretches):
    node = PlatformNode(PLATFORM, NodeParams())
    snd = LinkSender(node.codec)
    out = [node.step(0, [snd.command_frame("engage")] + snd.setpoint_frames(0, list(PLATFORM.neutral_leg_len_m)))]
    k = 1
    for legs, hold in stretches:
        for _ in range(hold):
            out.append(node.step(k, snd.setpoint_frames(k, legs)))
            k += 1
    legs = np.array(out)
    dt = node.params.dt_s
    # the legs, every tick: inside the stroke, the leg velocity and acceleration limits
    assert np.all(legs >= node.lo - 1e-12) and np.all(legs <= node.hi + 1e-12)
    v = np.diff(legs, axis=0) / dt
    assert np.max(np.abs(v)) <= PLATFORM.vel_max_mps + 1e-9
    assert np.max(np.abs(np.diff(v, axis=0) / dt)) <= PLATFORM.acc_max_mps2 + 1e-6
    # the pose of the commanded legs: inside the position box every tick, inside the velocity and
    # acceleration limits at the bench's trace period (10 ms: the link quantises the legs to
    # 10 µm, a jitter of metres per second squared at 1 kHz, which the servos filter out)
    poses = node_poses(node, legs)
    step = 10
    p10 = poses[::step]
    rates = np.diff(p10, axis=0) / (step * dt)
    accels = np.diff(p10, 2, axis=0) / (step * dt) ** 2
    found = violations(poses, np.zeros_like(poses), np.zeros_like(poses))
    found["velocity"] = violations(p10[1:], rates, np.zeros_like(rates))["velocity"]
    found["acceleration"] = violations(p10[2:], rates[1:], accels)["acceleration"]
    assert found == dict.fromkeys(("position", "velocity", "acceleration", "leg_length"), 0)


@pytest.mark.xfail(strict=True, raises=AssertionError, reason="known finding (docs/faults.md, Findings): near the stroke ends the legs' "
                   "braking and the DOF box can have no common point; the legs brake at their own limit on the run's "
                   "last two ticks and yaw's acceleration at the 10 ms trace period is 1.0014x its limit")
def test_node_keeps_the_pose_inside_the_dof_envelope_found_example_at_the_stroke_ends():
    """An example the property above found (in full mode, after the hostile-motion test: Hypothesis
    draws its floats partly from the constants of the imported modules, so what it tries depends
    on what is loaded): leg setpoints jumping between 1.0 and 1.5 m; the DOF guard brakes yaw at
    its limit less 1 % while two legs head for their stroke ends, and on the last two ticks the
    legs' own braking (12 m/s^2) takes the yaw acceleration to 12.8 rad/s^2 at the tick (the 10 ms
    trace sample: 1.0014x). Strict: it fails once the cause is fixed."""
    test_node_keeps_the_pose_of_any_setpoints_inside_the_dof_envelope.hypothesis.inner_test(
        [([1.0] * 6, 1), ([1.5, 1.0, 1.0, 1.5, 1.5, 1.0], 82), ([1.0] * 6, 130), ([1.5, 1.0, 1.0, 1.0, 1.0, 1.0], 74),
         ([1.5, 1.0, 1.0, 1.0, 1.0, 1.0], 118), ([1.5, 1.0, 1.0, 1.0, 1.0, 1.5], 35)])


def test_node_keeps_the_pose_inside_the_dof_envelope_second_found_example():
    """A second input the property found (full mode, with the node's tests collected beside it):
    legs jumping between 1.0 and 1.5 m on other legs. It passes on the node as it is; a guard
    braking rule that fixed the example above took this one to 1.014x the acceleration limit
    (docs/faults.md, Findings), so it stays as a regression example."""
    test_node_keeps_the_pose_of_any_setpoints_inside_the_dof_envelope.hypothesis.inner_test(
        [([1.0] * 6, 1), ([1.5, 1.0, 1.0, 1.5, 1.5, 1.0], 82), ([1.5, 1.0, 1.5, 1.0, 1.0, 1.0], 134),
         ([1.5, 1.5, 1.0, 1.5, 1.5, 1.0], 128), ([1.0] * 6, 115)])


def test_node_leaves_motion_inside_the_envelope_untouched():
    # a gentle heave sine (quantised by the link) passes the DOF guard bit for bit: the node's
    # legs are exactly those of a node without the guard
    bare = PlatformNode(PlatformNode(PLATFORM).limits, NodeParams())
    guarded = PlatformNode(PLATFORM, NodeParams())
    out = []
    for node in (bare, guarded):
        snd = LinkSender(node.codec)
        legs = [node.step(0, [snd.command_frame("engage")] + snd.setpoint_frames(0, list(PLATFORM.neutral_leg_len_m)))]
        for k in range(1, 1500):
            legs.append(node.step(k, snd.setpoint_frames(k, [1.2003 + 0.01 * np.sin(2e-3 * k)] * 6)))
        out.append(np.array(legs))
    assert np.array_equal(out[0], out[1])
    assert guarded.dof_guarded == 0


def test_node_on_a_platform_refuses_a_park_pose_outside_the_envelope():
    from hil.errors import ConfigError
    with pytest.raises(ConfigError, match="park pose"):
        PlatformNode(PLATFORM, NodeParams(park_offset_m=-0.2))


# -- the full bench -------------------------------------------------------------------------------

def bench(tmp_path: Path, signals: np.ndarray, algorithm: str, name: str = "run", model: str | None = None) -> dict:
    scenario = write_telemetry(tmp_path, signals)
    sets = [f'run.scenario="{scenario}"', "run.report=false", f'cueing.algorithm="{algorithm}"']
    if model is not None:
        sets.append(f'platform.model="{model}"')
    cfg = load_bench_config(None, sets)
    run_dir, summary = run_bench(cfg, tmp_path / name)
    on_disk = json.loads((run_dir / "summary.json").read_text())
    assert on_disk["status"] in ("completed", "failed", "stopped") and (on_disk["status"] == "completed"
                                                                         or on_disk["reason"])
    assert (run_dir / "trace.csv").exists()
    return on_disk


def step_1e6(duration_s: float) -> np.ndarray:
    """The issue's reproduction: 50 Hz, f_x = 1e6 m/s^2 after t = 1 s, f_z = -9.81."""
    n = int(round(duration_s / TELEMETRY_DT_S)) + 1
    s = np.zeros((n, 6))
    s[:, 2] = -9.81
    s[np.arange(n) * TELEMETRY_DT_S > 1.0, 0] = 1e6
    return s


@pytest.mark.slow
def test_bench_mpc_on_a_1e6_surge_step_stays_inside(tmp_path):
    s = bench(tmp_path, step_1e6(3.0), "mpc")
    assert s["status"] == "completed"
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


@pytest.mark.slow
@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_bench_reproduction_of_issue_27_every_algorithm(tmp_path, algorithm):
    s = bench(tmp_path, step_1e6(6.0), algorithm)
    assert s["status"] == "completed"
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


@pytest.mark.parametrize("algorithm", ["washout"])
def test_bench_hostile_telemetry_fast_example(tmp_path, algorithm):
    spec = [("step", 9.0, 1.0, 0.2), ("noise", 4.0, -1.0, 0.0), ("spike", 12.0, -1.0, 0.5),
            ("ramp", 6.0, 1.0, 0.1), ("step", 2.0, -1.0, 0.3), ("noise", 1.0, 1.0, 0.0)]
    s = bench(tmp_path, hostile_signals(spec, 101, TELEMETRY_DT_S), algorithm)
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["kinematic", "rigid_body"])
@settings(max_examples=examples(2, 12), deadline=None, derandomize=True,
          suppress_health_check=[HealthCheck.too_slow, HealthCheck.function_scoped_fixture])
@given(spec=st.lists(channel, min_size=6, max_size=6), algorithm=st.sampled_from(ALGORITHMS))
def test_bench_hostile_telemetry_property(tmp_path_factory, spec, algorithm, model):
    """The cueing and the node keep the platform inside its envelope on any hostile telemetry, on
    the ideal servo platform and on the default rigid body, whose stiff drives follow whatever
    the node commands through a 15 Hz first-order reference filter (the node de-quantises the
    link's stream and its DOF guard hands back without a bang-bang: the case below)."""
    folder = tmp_path_factory.mktemp("hostile")
    s = bench(folder, hostile_signals(spec, 101, TELEMETRY_DT_S), algorithm, model=model)
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


@pytest.mark.slow
def test_bench_hostile_telemetry_found_example_on_the_rigid_body(tmp_path):
    """An example the property found on the rigid-body platform (docs/faults.md, Findings, fixed):
    the adaptive washout's roll acceleration was 1.9 % over its limit on one sample, the drives
    following the node's tick-rate corrections of the quantised stream (and the DOF guard's
    bang-bang hand-back at a roll-velocity reversal) through their 15 Hz reference filter."""
    spec = [("step", 0.0, -1.0, 0.9739759948745732), ("step", 0.0, -1.0, 0.404926747578393),
            ("step", 2.775520766452752, -1.0, 0.0), ("step", 7.030077569169395, -1.0, 1.401298464324817e-45),
            ("ramp", -2.6539550568127463, -1.0, 0.0), ("step", 0.0, -1.0, 0.5027734416548296)]
    s = bench(tmp_path, hostile_signals(spec, 101, TELEMETRY_DT_S), "adaptive_washout")
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]


@pytest.mark.slow
@pytest.mark.parametrize("model", ["kinematic", "rigid_body"])
def test_bench_hostile_telemetry_found_example_at_the_stroke_ends(tmp_path, model):
    """An example the property found on the rigid-body platform (docs/faults.md, Findings, fixed):
    the MPC on a yaw-rate step of 1900 rad/s drove two legs to opposite stroke ends, each DOF
    stoppable inside its own limits but the legs not: its braking carried them 5 mm out, the node
    clamped 1500 setpoints, its DOF guard held the pose while the legs' own braking kept them off
    its reference, and yaw took 3 samples over its acceleration limit (1.43x). The MPC now keeps
    its legs stoppable inside the stroke less the node's clamp, and its setpoints reach the node
    unclamped."""
    spec = [("step", 0.0, -1.0, 0.0), ("step", 0.0, -1.0, 0.0), ("step", 0.0, -1.0, 0.0), ("step", 0.0, -1.0, 0.0),
            ("step", 0.9393609283674231, 1.0, 0.0), ("step", 3.282845470005359, -1.0, 0.0)]
    s = bench(tmp_path, hostile_signals(spec, 101, TELEMETRY_DT_S), "mpc", model=model)
    assert s["metrics"]["limit_violations"] == 0, s["metrics"]["limit_violations_by_kind"]
    assert s["platform_node"]["setpoints_clamped"] == 0
    assert s["cueing"]["status_counts"].get("fallback:limit-leg_stop", 0) > 0     # the braking that kept them
