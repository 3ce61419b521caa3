"""The preview the bench hands a cueing algorithm: the scenario's own preview, aligned in time.

* ``oracle`` on an open-loop scenario: the vehicle model run ahead on the scheduled inputs
  (:mod:`hil.bench.preview`); on telemetry: the file. Either way ``preview[i]`` at a cueing
  period must be exactly the motion the cueing reads ``i + 1`` periods later.
* ``reference = "preview"``: resolved per scenario (oracle where the future is known, road on
  path scenarios), reported in ``summary.json``; an error where neither exists.
"""

from __future__ import annotations

import types

import numpy as np
import pytest

import hil.cueing
from hil.bench.bench import run_bench
from hil.config.bench import load_bench_config
from hil.cueing.base import PlatformSetpoint
from hil.errors import ConfigError

pytestmark = pytest.mark.slow

SEEN: list[tuple[np.ndarray, list[np.ndarray] | None]] = []


class PreviewSpy:
    """A cueing algorithm that asks for the true future and records what it gets (neutral pose out)."""

    name = "preview_spy"
    preview_needs = "motion"
    preview_steps = 7

    def __init__(self, dt_s: float):
        self.dt_s = dt_s
        self.params = types.SimpleNamespace(reference="oracle")

    def reset(self) -> None:
        SEEN.clear()

    def step(self, motion, preview=None):
        vec = lambda m: np.r_[m.specific_force_mps2, m.angular_velocity_radps]  # noqa: E731
        SEEN.append((vec(motion), None if preview is None else [vec(m) for m in preview]))
        return PlatformSetpoint.neutral()


hil.cueing.register("preview_spy", lambda params, platform, dt_s, file=None: PreviewSpy(dt_s))


@pytest.mark.parametrize("scenario", ["step_steer", "telemetry_replay"])
def test_oracle_preview_is_the_motion_the_cueing_reads_later(tmp_path, scenario):
    """preview[i] handed at period j == the motion handed at period j + 1 + i (bit for bit on the
    open-loop scenario, whose future is the vehicle model run ahead; to interpolation on telemetry)."""
    SEEN.clear()
    cfg = load_bench_config(None, [f'run.scenario="{scenario}"', "run.duration_s=1.5",
                                   'cueing.algorithm="preview_spy"'])
    _, s = run_bench(cfg, tmp_path / "run")
    assert s["status"] == "completed", s.get("reason")
    motions = [m for m, _ in SEEN]
    n = len(motions)
    assert n >= 140
    checked = 0
    for j, (_, preview) in enumerate(SEEN):
        assert preview is not None and len(preview) <= PreviewSpy.preview_steps
        if j + PreviewSpy.preview_steps < n - 1:
            assert len(preview) == PreviewSpy.preview_steps
        for i, future in enumerate(preview):
            if j + 1 + i < n:
                np.testing.assert_allclose(future, motions[j + 1 + i], rtol=0, atol=1e-12)
                checked += 1
    assert checked > 100 * PreviewSpy.preview_steps
    # nothing beyond the run's known future is invented (no last sample held in its place)
    assert len(SEEN[-1][1]) < PreviewSpy.preview_steps
    # the future is not the present: the vehicle does move over the manoeuvre
    assert max(np.abs(motions[-1] - motions[0])) > 0.1


@pytest.mark.parametrize("scenario, method", [("step_steer", "oracle"), ("double_lane_change", "road"),
                                              ("telemetry_replay", "oracle")])
def test_reference_preview_resolves_to_the_scenarios_own_look_ahead(tmp_path, scenario, method):
    cfg = load_bench_config(None, [f'run.scenario="{scenario}"', "run.duration_s=0.5",
                                   'cueing.mpc.reference="preview"'])
    _, s = run_bench(cfg, tmp_path / "run")
    assert s["status"] == "completed" and s["cueing"]["reference"] == method
    assert s["cueing"]["status_counts"].get("ok", 0) > 0


def test_reference_preview_without_a_scenario_is_a_clear_error():
    with pytest.raises(ConfigError, match="cueing.mpc.reference.*preview.*resolved against the scenario"):
        hil.cueing.create("mpc", {"reference": "preview"})


@pytest.mark.parametrize("scenario", ["double_lane_change", "step_steer"])
def test_offline_vehicle_motion_is_the_bench_runs_bit_for_bit(tmp_path, scenario):
    """The offline suite's vehicle motion (driver + vehicle FMU alone, hil.bench.preview.run_vehicle)
    equals the vehicle columns of a full bench run's trace: the platform never acts on the vehicle."""
    from hil.analysis.recording import read_trace
    from hil.scenario.scenarios import scenario_path
    from hil.study.suite import vehicle_motion

    config = tmp_path / "short.toml"
    config.write_text("[run]\nduration_s = 3.0\n")
    got = vehicle_motion(str(scenario_path(scenario)), str(config), cache_dir=tmp_path / "cache")
    cfg = load_bench_config(config, [f'run.scenario="{scenario}"', 'cueing.algorithm="washout"',
                                     "run.record_period_s=0.01"])
    run_dir, s = run_bench(cfg, tmp_path / "run")
    assert s["status"] == "completed"
    names, _, data = read_trace(run_dir / "trace.csv")
    col = {n: data[:, k] for k, n in enumerate(names)}
    want_f = np.column_stack([col[f"vehicle_f_{a}_mps2"] for a in "xyz"])
    want_w = np.column_stack([col[f"vehicle_omega_{a}_radps"] for a in "xyz"])
    assert got["f_mps2"].shape == want_f.shape == (301, 3)
    np.testing.assert_array_equal(got["f_mps2"], want_f)
    np.testing.assert_array_equal(got["omega_radps"], want_w)
    np.testing.assert_array_equal(got["t_s"], col["time_s"] - col["time_s"][0])
    assert np.abs(want_f[:, :2]).max() > 0.1 and np.ptp(want_w[:, 2]) > 0.0   # the vehicle moved


def test_bicycle_references_run_offline_on_a_driven_scenario(tmp_path):
    """The offline motion of an FMU scenario carries the vehicle state (speed, road-wheel angle),
    so the bicycle references run offline as they do in the bench; a telemetry drive without it
    is a clear error before the run."""
    from hil.analysis.evaluation import evaluate
    from hil.platform.kinematics import load_platform
    from hil.scenario.scenarios import scenario_path
    from hil.study.suite import motion_manoeuvre, vehicle_motion

    config = tmp_path / "short.toml"
    config.write_text("[run]\nduration_s = 3.0\n")
    mo = vehicle_motion(str(scenario_path("step_steer")), str(config), cache_dir=tmp_path / "cache")
    man = motion_manoeuvre("step_steer", mo)
    assert np.all(np.isfinite(man.road_wheel_angle_rad)) and np.ptp(man.road_wheel_angle_rad) > 0.01
    platform = load_platform()
    algo = hil.cueing.create("mpc", {"reference": "bicycle_hold"}, platform, 0.01, source=man)
    hil.cueing.check_preview(algo, man)
    ev = evaluate(algo, man, platform)
    assert ev.metrics["limit_violations"] == 0 and set(ev.statuses) == {"ok"}
    tele = vehicle_motion(str(scenario_path("telemetry_replay")), str(config), cache_dir=tmp_path / "cache")
    algo = hil.cueing.create("mpc", {"reference": "bicycle_hold"}, platform, 0.01)
    with pytest.raises(ConfigError, match="cueing.mpc.reference.*bicycle_hold.*road-wheel"):
        hil.cueing.check_preview(algo, motion_manoeuvre("telemetry_replay", tele))
