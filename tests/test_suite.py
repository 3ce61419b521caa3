"""hil suite: suite files, a two-scenario suite on a LocalCluster of 2 workers, failed rows."""

import json

import pytest

from hil import REPO_ROOT
from hil.scenario.scenarios import SCENARIO_DIR
from hil.errors import ConfigError
from hil.study.suite import SPLITS, load_suite, run_suite, summarise

#: Slow tier (a suite on a Dask LocalCluster of two workers): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

pytest.importorskip("distributed")


@pytest.fixture(scope="module")
def client():
    from distributed import Client, LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as cl:
        yield cl


def test_standard_suite_covers_the_issue_and_holds_out_other_kinds():
    s = load_suite("standard")
    assert len(s.scenarios) >= 12
    held = s.names("heldout")
    assert len(held) >= 4 and set(s.names("train")).isdisjoint(held)
    for needed in ("urban_stop_and_go", "roundabout", "highway_merge", "emergency_brake", "rough_road",
                   "country_road", "double_lane_change", "slalom", "step_steer", "urban_telemetry"):
        assert needed in s.names()
    assert {split for _, _, split in s.scenarios} == set(SPLITS)


def test_bad_suite_files_name_file_and_key(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text('[scenarios]\nslalom = "training"\n')
    with pytest.raises(ConfigError, match=r"bad.toml.*scenarios.slalom.*\"train\" or \"heldout\", found 'training'"):
        load_suite(bad)
    bad.write_text('[scenarios]\nslalomm = "train"\n')
    with pytest.raises(ConfigError, match=r"scenarios.slalomm.*did you mean 'slalom'"):
        load_suite(bad)
    # a shipped name and a file of the same name: one row lost its results before
    (tmp_path / "step_steer.toml").write_text((SCENARIO_DIR / "step_steer.toml").read_text())
    bad.write_text('[scenarios]\nstep_steer = "train"\n"step_steer.toml" = "heldout"\n')
    with pytest.raises(ConfigError, match=r"scenarios.step_steer.toml: a second scenario named 'step_steer'"):
        load_suite(bad)


def test_two_scenario_suite_on_two_workers_full_bench_with_one_failing_row(client, tmp_path):
    """Full bench (FMUs, CAN, node) on a LocalCluster: each row has its own run folder and the
    numbers of its summary.json; a case that fails (a --params grid the MPC refuses when it is
    built: its first stage is not the cueing period) is one failed row and the other rows stand.
    A value out of its range fails the whole suite before it starts (every table is checked)."""
    suite_file = tmp_path / "two.toml"
    suite_file.write_text('[scenarios]\nstep_steer = "train"\nemergency_brake = "heldout"\n')
    suite = load_suite(suite_file)
    out_of_range = tmp_path / "range.toml"
    out_of_range.write_text("[cueing.washout]\ntilt_angle_limit_rad = 5.0\n")   # outside 0..0.6 rad
    with pytest.raises(ConfigError, match="cueing.washout.tilt_angle_limit_rad"):
        run_suite(suite, ["mpc", "washout"], tmp_path / "refused", params_files=[out_of_range], client=client,
                  progress=False)
    bad = tmp_path / "bad_params.toml"
    bad.write_text("[cueing.mpc]\ngrid = [[10, 0.02], [5, 0.5]]\n")         # a first stage of 20 ms, not 10
    out = tmp_path / "suite"
    res = run_suite(suite, ["washout", "mpc"], out, params_files=[bad], client=client, progress=False,
                    sets=["run.duration_s=3.0"])
    assert res["workers"] == 2 and res["mode"] == "bench"
    on_disk = json.loads((out / "suite.json").read_text())
    assert set(on_disk["scenarios"]) == {"step_steer", "emergency_brake"}
    assert on_disk["scenarios"]["emergency_brake"]["split"] == "heldout"
    for name in ("step_steer", "emergency_brake"):
        wo = on_disk["scenarios"][name]["washout"]
        assert wo["error"] is None and wo["limit_violations"] == 0
        summary = json.loads((out / f"{name}__washout" / "summary.json").read_text())
        assert wo["score"] == pytest.approx(summary["metrics"]["score"])
        assert wo["false_cue_s"] == pytest.approx(summary["metrics"]["false_cue_s"]["total"])
        assert 0.0 < wo["score"] < 2.0
        mpc = on_disk["scenarios"][name]["mpc"]
        assert mpc["score"] is None and "cueing.mpc.grid" in mpc["error"]
    assert on_disk["summary"]["washout"]["train"] == pytest.approx(on_disk["scenarios"]["step_steer"]["washout"]["score"])
    assert on_disk["summary"]["mpc"]["failed"] == 2 and on_disk["summary"]["mpc"]["train"] is None
    page = (out / "index.html").read_text()
    assert "<svg" in page and "step_steer__washout/report.html" in page and "failed" in page


def test_offline_suite_scores_telemetry_like_the_kinematic_evaluation(client, tmp_path):
    """--offline: the same score as hil.analysis.evaluation.evaluate on the telemetry."""
    import numpy as np

    import hil.cueing
    from hil.analysis.evaluation import evaluate
    from hil.platform.kinematics import load_platform
    from hil.scenario.manoeuvres import Manoeuvre
    from hil.study.suite import vehicle_motion

    suite_file = tmp_path / "tel.toml"
    suite_file.write_text('[scenarios]\nrough_road = "heldout"\n')
    suite = load_suite(suite_file)
    res = run_suite(suite, ["washout"], tmp_path / "out", offline=True, client=client, progress=False)
    got = res["scenarios"]["rough_road"]["washout"]["score"]
    mo = vehicle_motion(suite.scenarios[0][1])
    n = len(mo["t_s"])
    cfg = load_platform()
    ev = evaluate(hil.cueing.create("washout", {}, cfg, 0.01),
                  Manoeuvre("r", mo["t_s"], mo["f_mps2"], mo["omega_radps"], np.full((n, 3), np.nan),
                            np.full((n, 2), np.nan)), cfg)
    assert got == pytest.approx(ev.metrics["score"])
    assert res["summary"]["washout"]["heldout"] == pytest.approx(got)


def test_summarise_leaves_failed_rows_out_of_the_means():
    suite = load_suite("standard")
    rows = [{"scenario": "slalom", "algorithm": "mpc", "score": 0.4, "limit_violations": 0, "error": None},
            {"scenario": "step_steer", "algorithm": "mpc", "score": 0.6, "limit_violations": 0, "error": None},
            {"scenario": "roundabout", "algorithm": "mpc", "score": None, "error": "boom"}]
    s = summarise(rows, suite, ["mpc"])["summary"]["mpc"]
    assert s["train"] == pytest.approx(0.5) and s["heldout"] is None and s["failed"] == 1


def test_the_bound_column_is_below_every_algorithm(tmp_path):
    """``--algorithms ...,bound``: the offline optimum of each scenario's vehicle motion, scored
    like the algorithms; no algorithm beats it, and the gap to it is in the summary."""
    from hil.study.suite import load_suite, run_suite

    suite = load_suite("standard")
    res = run_suite(suite, ["washout", "mpc", "bound"], tmp_path / "s", offline=True,
                    scenarios=["telemetry_replay"], workers=1, progress=False)
    row = res["scenarios"]["telemetry_replay"]
    assert row["bound"]["status"] == "completed" and row["bound"]["limit_violations"] == 0
    for algo in ("washout", "mpc"):
        assert row[algo]["score"] >= row["bound"]["score"]
        assert res["summary"][algo]["gap_to_bound_train"] >= 0.0


def test_the_bound_row_is_on_the_case_own_platform_and_weights(tmp_path):
    """The bound row uses the case's platform file and score weights, as the algorithms' rows do:
    a platform with half the stroke and a score of the lateral channels only give the bound that
    solve_bound gives for that platform and those weights, not the default one."""
    import numpy as np

    from hil import REPO_ROOT
    from hil.analysis.evaluation import CHANNELS, evaluate
    from hil.cueing.bound import BoundPlayback, solve_bound
    from hil.platform.kinematics import load_platform
    from hil.study.suite import make_cases, motion_manoeuvre, run_case

    src = (REPO_ROOT / "configs" / "platform" / "moog_6dof2000e.toml").read_text()
    geo = tmp_path / "short_stroke.toml"
    geo.write_text(src.replace("len_min_m = 0.99", "len_min_m = 1.095").replace("len_max_m = 1.41", "len_max_m = 1.305"))
    assert geo.read_text() != src
    weights = {"felt_f_y": 1.0, "felt_omega_x": 1.0}
    sets = [f'platform.geometry="{geo}"', "metrics.score_weights={felt_f_y = 1.0, felt_omega_x = 1.0}"]
    suite = load_suite("standard")
    case, = make_cases(suite, ["bound"], scenarios=["telemetry_replay"], sets=sets)
    row = run_case(case)
    assert row["status"] == "completed", row
    man = motion_manoeuvre("telemetry_replay", case["motion"])
    dt = float(case["motion"]["t_s"][1] - case["motion"]["t_s"][0])
    platform = load_platform(geo)
    res = solve_bound(man.f_mps2, man.omega_radps, dt, platform, weights=[weights.get(c, 0.0) for c in CHANNELS])
    expected = evaluate(BoundPlayback(res, dt), man, platform, score_weights=weights).metrics["score"]
    assert row["score"] == pytest.approx(expected, rel=1e-9)
    default_case, = make_cases(suite, ["bound"], scenarios=["telemetry_replay"])
    assert not np.isclose(run_case(default_case)["score"], row["score"], rtol=1e-3)


def test_suite_variants_are_their_own_columns_with_their_overrides(tmp_path):
    """A ``[variants]`` table runs every scenario again with its overrides (before --set, which
    still wins), in the column ``<algorithm>@<variant>``; the bound has no variant column."""
    from hil.study.suite import make_cases

    f = tmp_path / "v.toml"
    f.write_text('[scenarios]\nstep_steer = "train"\nemergency_brake = "heldout"\n'
                 '[variants]\nheavy = [\'platform.payload="configs/platform/payload_heavy_offcentre.toml"\']\n')
    suite = load_suite(f)
    assert suite.variants == (("heavy", ('platform.payload="configs/platform/payload_heavy_offcentre.toml"',)),)
    assert suite.columns(["mpc", "washout", "bound"]) == ["mpc", "washout", "bound", "mpc@heavy", "washout@heavy"]
    cases = make_cases(suite, ["mpc", "bound"], out_dir=tmp_path, sets=["run.duration_s=3.0"])
    cols = [(c["scenario"], c["column"]) for c in cases]
    assert cols == [("step_steer", "mpc"), ("step_steer", "bound"), ("emergency_brake", "mpc"),
                    ("emergency_brake", "bound"), ("step_steer", "mpc@heavy"), ("emergency_brake", "mpc@heavy")]
    heavy = cases[4]
    assert heavy["algorithm"] == "mpc" and heavy["sets"][-1] == "run.duration_s=3.0"
    assert heavy["run_dir"].endswith("step_steer__mpc@heavy")
    from hil.study.suite import _case_config
    assert _case_config(heavy).platform.payload.endswith("payload_heavy_offcentre.toml")
    assert _case_config(cases[0]).platform.payload in (None, "")
    rows = [{"scenario": s, "algorithm": c, "score": 0.5 if "@" in c else 0.4, "limit_violations": 1 if "@" in c else 0,
             "status": "completed", "error": None} for s, c in cols if c != "bound"]
    summ = summarise(rows, suite, ["mpc", "mpc@heavy"])["summary"]
    assert summ["mpc"]["train"] == 0.4 and summ["mpc@heavy"]["heldout"] == 0.5
    assert summ["mpc"]["limit_violations"] == 0 and summ["mpc@heavy"]["limit_violations"] == 2


@pytest.mark.parametrize("body, words", [
    ('[variants]\nheavy = "platform.payload=x"\n', "expected a list of config overrides"),
    ('[variants]\n"heavy load" = ["run.duration_s=3.0"]\n', "expected a variant name"),
    ('[variants]\nheavy = ["platform.payloadd=\\"x\\""]\n', "override does not apply"),
    # the algorithm tables are checked too, the ones not selected as well: not once per case at run time
    ('[variants]\nfast = ["cueing.mpc.max_iter=1e300"]\n', "cueing.mpc.max_iter: expected an integer in 1..100000"),
    ('[variants]\nfast = ["cueing.mpc.grid=[[2000, 0.01]]"]\n', "cueing.mpc.grid: expected at most 100 stages"),
    ('[variants]\nsoft = [\'cueing.washout.force_scale="abc"\']\n', "cueing.washout.force_scale: expected an array"),
])
def test_bad_suite_variants_name_file_and_key(tmp_path, body, words):
    f = tmp_path / "v.toml"
    f.write_text('[scenarios]\nstep_steer = "train"\n' + body)
    with pytest.raises(ConfigError) as exc:
        load_suite(f)
    assert str(f) in str(exc.value) and "variants." in str(exc.value) and words in str(exc.value)


def test_a_suite_config_with_a_bad_algorithm_table_names_it(tmp_path):
    bench = tmp_path / "bench.toml"
    bench.write_text((REPO_ROOT / "configs" / "default.toml").read_text()
                     + "\n[cueing.adaptive_washout]\ntrans_adapt_rate = 1e300\n")
    f = tmp_path / "s.toml"
    f.write_text(f'config = "{bench}"\n[scenarios]\nstep_steer = "train"\n')
    with pytest.raises(ConfigError) as exc:
        load_suite(f)
    msg = str(exc.value)
    assert msg.startswith(f"{f}: config: config does not load: {bench}: cueing.adaptive_washout.trans_adapt_rate: "
                          "expected <= 1000.0"), msg


def test_a_bad_table_set_for_every_case_fails_before_any_case_runs(tmp_path):
    """--set (and --params) over every case: the configs of the suite and of each variant with
    them are checked before the cluster starts, a variant's error naming the variant."""
    f = tmp_path / "s.toml"
    f.write_text('[scenarios]\nstep_steer = "train"\n[variants]\nbold = ["cueing.adaptive_washout.trans_gain_max=2.0", '
                 '"cueing.adaptive_washout.trans_gain0=[1.5, 1.5, 1.5]"]\n')
    suite = load_suite(f)
    with pytest.raises(ConfigError, match=r"cueing\.washout\.force_scale: expected an array of 3 values, found 2"):
        run_suite(suite, ["mpc"], tmp_path / "out", sets=["cueing.washout.force_scale=[1,1]"], workers=1)
    with pytest.raises(ConfigError, match=r"variants\.bold: variant 'bold' with --set/--params: .*cueing\."
                                          r"adaptive_washout\.trans_gain0\[0\]: expected <= trans_gain_max = 1\.0"):
        run_suite(suite, ["mpc"], tmp_path / "out", sets=["cueing.adaptive_washout.trans_gain_max=1.0"], workers=1)
    assert not (tmp_path / "out").exists()


def test_the_stress_suite_runs_the_heavy_off_centre_payload_too():
    s = load_suite("stress")
    (name, sets), = s.variants
    assert name == "heavy_payload" and sets == ('platform.payload="configs/platform/payload_heavy_offcentre.toml"',)


def test_suite_means_and_table_carry_the_sickness_columns():
    """Per algorithm the train and held-out means of the platform's MSI and of the MSI the
    simulator adds; the CLI table shows them per row and per split; rows without sickness
    (an older summary.json) leave the means None, not an error."""
    from hil.study.suite import format_table

    suite = load_suite("standard")
    rows = [{"scenario": "slalom", "algorithm": "mpc", "score": 0.4, "limit_violations": 0, "false_cue_s": 1.0,
             "msi_pct": 0.2, "msi_added_pct": -0.1, "error": None},
            {"scenario": "step_steer", "algorithm": "mpc", "score": 0.6, "limit_violations": 0, "false_cue_s": 1.0,
             "msi_pct": 0.4, "msi_added_pct": 0.3, "error": None},
            {"scenario": "roundabout", "algorithm": "mpc", "score": 0.5, "limit_violations": 0, "false_cue_s": 1.0,
             "error": None}]
    res = summarise(rows, suite, ["mpc"])
    s = res["summary"]["mpc"]
    assert s["msi_pct_train"] == pytest.approx(0.3) and s["msi_added_pct_train"] == pytest.approx(0.1)
    assert s["msi_pct_heldout"] is None and s["heldout"] == pytest.approx(0.5)
    table = format_table({**res, "algorithms": ["mpc"]})
    head, *body = table.splitlines()
    assert "MSI %" in head and "+MSI %" in head
    slalom = next(line for line in body if line.startswith("slalom"))
    assert slalom.split()[-2:] == ["0.2", "-0.1"]
    train = next(line for line in body if line.startswith("mean train"))
    assert train.split()[-2:] == ["0.3", "+0.1"]


def test_suite_rows_and_summary_carry_the_drives_figures():
    """Per row the run's peak force use, saturated time, motoring energy and peak I²t load; per
    algorithm the largest of each (the energy's mean); rows without forces leave them None."""
    from hil.study.suite import _row_from_metrics

    act = {"peak_force_use": {"overall": 0.4}, "saturated_s": 0.02, "energy_J": {"motoring": 900.0, "net": 1.0},
           "peak_thermal_load": {"overall": 0.05}}
    row = _row_from_metrics({"score": 0.5, "actuators": act})
    assert (row["peak_force_use"], row["saturated_s"], row["energy_J"], row["peak_i2t"]) == (0.4, 0.02, 900.0, 0.05)
    bare = _row_from_metrics({"score": 0.5})
    assert all(bare[k] is None for k in ("peak_force_use", "saturated_s", "energy_J", "peak_i2t"))
    suite = load_suite("standard")
    a, b = suite.names("train")[:2]
    rows = [{"scenario": a, "algorithm": "mpc", "status": "completed", "error": None, **row},
            {"scenario": b, "algorithm": "mpc", "status": "completed", "error": None,
             **_row_from_metrics({"score": 0.3, "actuators": {**act, "saturated_s": 0.0,
                                                              "energy_J": {"motoring": 100.0}}})}]
    s = summarise(rows, suite, ["mpc"])["summary"]["mpc"]
    assert (s["peak_force_use"], s["saturated_s"], s["energy_J"], s["peak_i2t"]) == (0.4, 0.02, 500.0, 0.05)
