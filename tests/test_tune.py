"""hil tune: search ranges, trial tables, resume from the SQLite study, TUNED files that
`hil run --params` accepts."""

import math
import tomllib
from pathlib import Path

import pytest

from hil import REPO_ROOT as REPO
from hil.config.bench import load_bench_config
from hil.errors import ConfigError
from hil.study.tune import load_ranges, suggest, tune

#: Slow tier (tuning trials on the bench): ``pytest -m "not slow"`` skips it; .ci/run runs it.
pytestmark = pytest.mark.slow

pytest.importorskip("optuna")
pytest.importorskip("distributed")


@pytest.mark.parametrize("algo", ["mpc", "washout"])
def test_shipped_ranges_load_and_every_trial_table_builds_the_algorithm(algo):
    import optuna

    import hil.cueing
    from hil.platform.kinematics import load_platform

    defaults, space = load_ranges(algo)
    study = optuna.create_study(sampler=optuna.samplers.RandomSampler(seed=1))
    for _ in range(3):
        table = suggest(study.ask(), defaults, space)
        hil.cueing.create(algo, table, load_platform(), 0.01)     # the algorithm accepts every sample
        for key, value in table.items():
            if isinstance(defaults[key], (list, tuple)) and key != "grid":
                assert len(value) == len(defaults[key])
    keys = {sp.key for sp in space}
    if algo == "mpc":
        assert {"q_force", "q_rate", "s_acc", "r_acc", "w_pos", "tilt_rate_max_radps", "grid"} <= keys
    else:
        assert {"trans_hp_omega_radps", "force_scale", "tilt_rate_limit_radps", "tilt_angle_limit_rad"} <= keys
    tilt = [sp for sp in space if sp.key in ("tilt_rate_max_radps", "tilt_rate_limit_radps")][0]
    assert tilt.high <= 0.0524 + 1e-9           # within the 3 deg/s roll-canal threshold


def test_bad_ranges_name_file_and_key(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('params_class = "hil.cueing.washout:WashoutParams"\n[[param]]\nkey = "tilt_scal"\nlow = 0.1\nhigh = 1.0\n')
    with pytest.raises(ConfigError, match=r"r.toml.*param\[0\].key.*did you mean 'tilt_scale'"):
        load_ranges("washout", f)
    f.write_text('params_class = "hil.cueing.washout:WashoutParams"\n[[param]]\nkey = "tilt_scale"\nlow = 1.0\nhigh = 0.5\n')
    with pytest.raises(ConfigError, match="low < high"):
        load_ranges("washout", f)


def test_tune_resumes_from_sqlite_and_writes_a_params_file(tmp_path):
    from distributed import Client, LocalCluster

    suite = tmp_path / "one.toml"
    suite.write_text('[scenarios]\nrough_road = "train"\nurban_telemetry = "heldout"\n')
    out = tmp_path / "tuned.toml"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as cl:
        first = tune("washout", suite=str(suite), trials=2, out=out, client=cl, progress=False)
        assert first["complete_trials"] == 2 and first["new_trials"] == 2
        again = tune("washout", suite=str(suite), trials=3, out=out, client=cl, progress=False)
        # the same study with other ranges is refused, naming the storage, before any trial
        ranges = tmp_path / "other.toml"
        ranges.write_text(Path(REPO, "configs/tuning/washout.toml").read_text().replace("high = 1.0", "high = 1.5", 1))
        with pytest.raises(ConfigError, match=r"other search ranges.*--storage"):
            tune("washout", suite=str(suite), trials=4, out=out, client=cl, progress=False, ranges=str(ranges))
    assert again["complete_trials"] == 3 and again["new_trials"] == 1      # resumed, not restarted
    assert again["storage"].startswith("sqlite:///") and (tmp_path / "tuned.db").is_file()
    s = again["scores"]["offline"]
    assert s["tuned"]["train"] <= s["defaults"]["train"] + 1e-12          # trial 0 is the defaults
    assert all(math.isfinite(x) and x > 0.0 for x in (s["tuned"]["heldout"], s["defaults"]["heldout"]))
    data = tomllib.loads(out.read_text())
    assert set(data) == {"cueing"} and set(data["cueing"]) == {"washout"}
    cfg = load_bench_config(None, ["cueing.algorithm=washout"], params=out)
    assert cfg.cueing.table("washout") == data["cueing"]["washout"]


def _dominates(a, b) -> bool:
    return all(x <= y for x, y in zip(a, b)) and any(x < y for x, y in zip(a, b))


def test_score_and_sickness_study_writes_a_non_dominated_front(tmp_path):
    """A tiny two-objective study of the MPC (4 trials on an 8 s drive): the front in
    ``<out>_pareto/`` has one TOML per point that the bench config loads and that builds the MPC
    (with the tuned sickness weight), no point dominates another, no complete trial of the study
    dominates a point, front.csv has a row per point and the defaults', and the plot exists."""
    import csv

    import optuna
    from distributed import Client, LocalCluster

    import hil.cueing
    from hil.platform.kinematics import load_platform

    suite = tmp_path / "one.toml"
    suite.write_text('[scenarios]\nstep_steer = "train"\nemergency_brake = "heldout"\n')
    out = tmp_path / "tuned.toml"
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster, \
            Client(cluster) as cl:
        rep = tune("mpc", suite=str(suite), trials=4, out=out, client=cl, progress=False,
                   objectives="score,sickness", seed=3)
    front = rep["front"]
    folder = Path(rep["front_dir"])
    assert folder == tmp_path / "tuned_pareto" and rep["complete_trials"] == 4 and front
    assert sorted(p.name for p in folder.glob("trial*.toml")) == sorted(Path(p["file"]).name for p in front)
    for p in front:
        cfg = load_bench_config(None, ["cueing.algorithm=mpc"], params=p["file"])
        table = cfg.cueing.table("mpc")
        assert table["sickness_weight"] == p["params"]["sickness_weight"] > 0.0
        hil.cueing.create("mpc", table, load_platform(), 0.01)
        assert all(math.isfinite(v) for v in p["values"])
    for a in front:
        assert not any(_dominates(b["values"], a["values"]) for b in front if b is not a)
    study = optuna.load_study(study_name=rep["study"], storage=rep["storage"])
    done = [t.values for t in study.trials if t.state == optuna.trial.TrialState.COMPLETE]
    assert len(done) == 4
    for a in front:
        assert not any(_dominates(v, a["values"]) for v in done)
    rows = list(csv.DictReader((folder / "front.csv").open()))
    assert [r["trial"] for r in rows] == [str(p["trial"]) for p in front] + ["defaults"]
    assert (folder / "front.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    best = tomllib.loads(out.read_text())["cueing"]["mpc"]           # --out: the lowest-score point
    assert best == tomllib.loads(Path(front[0]["file"]).read_text())["cueing"]["mpc"]
