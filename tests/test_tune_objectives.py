"""``hil tune --objectives``: what it accepts, the search space of each study, the CLI's errors
(fast; the studies themselves are in tests/test_tune.py)."""

import pytest

from hil.cli.main import main
from hil.errors import ConfigError
from hil.study.tune import load_ranges, parse_objectives


def test_objectives_accepted_and_refused():
    assert parse_objectives("score") == ("score",)
    assert parse_objectives("score, sickness") == ("score", "sickness")
    with pytest.raises(ConfigError, match=r"--objectives.*found 'sicknes'.*did you mean 'sickness'"):
        parse_objectives("score,sicknes")
    for bad in ("sickness", "sickness,score", "score,score", ""):
        with pytest.raises(ConfigError, match="--objectives"):
            parse_objectives(bad)


def test_sickness_weight_is_tuned_only_with_the_sickness_objective():
    _, score_only = load_ranges("mpc")
    _, both = load_ranges("mpc", objectives=("score", "sickness"))
    assert "sickness_weight" not in {sp.key for sp in score_only}
    sw = [sp for sp in both if sp.key == "sickness_weight"]
    assert len(sw) == 1 and sw[0].low > 0.0 and sw[0].log
    assert {sp.name for sp in both} - {sp.name for sp in score_only} == {"sickness_weight"}


def test_bad_only_with_names_file_and_key(tmp_path):
    f = tmp_path / "r.toml"
    f.write_text('params_class = "hil.cueing.mpc:MpcParams"\n[[param]]\nkey = "sickness_weight"\n'
                 'only_with = "comfort"\nlow = 0.1\nhigh = 1.0\n')
    with pytest.raises(ConfigError, match=r"r.toml.*param\[0\].only_with.*found 'comfort'"):
        load_ranges("mpc", f, objectives=("score", "sickness"))


@pytest.mark.parametrize("argv, message", [
    (["--objectives", "score,comfort"], "--objectives: expected objectives among score, sickness, found 'comfort'"),
    (["--objectives", "score,sickness", "--sampler", "cmaes"], "--sampler: expected tpe or nsga2"),
    (["--workers", "0"], "--workers: expected an integer >= 1, found 0"),     # it left t.db behind
])
def test_cli_refuses_bad_objectives_in_one_line_with_exit_2(tmp_path, capsys, argv, message):
    assert main(["tune", "mpc", *argv, "--out", str(tmp_path / "t.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t.toml").exists() and not (tmp_path / "t.db").exists()


def test_pareto_tool_rewrites_its_section_from_a_tune_report(tmp_path):
    """tools/pareto.py --json: the front's rows (lowest train score first, as the report lists
    them) and the defaults' row go into the sickness-pareto section, the text around it stays; a
    single-objective report is refused."""
    import json
    import sys

    from hil import REPO_ROOT
    sys.path.insert(0, str(REPO_ROOT / "tools"))
    import pareto

    def point(trial, weight, train):
        return {"trial": trial, "values": [train, 0.001], "params": {"sickness_weight": weight},
                "scores": {"train": train, "heldout": train + 0.01, "msi_pct_train": 0.001 / weight,
                           "msi_pct_heldout": 0.002 / weight, "limit_violations": 0}}
    report = {"objectives": ["score", "sickness"], "mode": "offline", "suite": "configs/suites/standard.toml",
              "complete_trials": 12, "front": [point(3, 0.5, 0.30), point(7, 20.0, 0.33)],
              "scores": {"offline": {"defaults": {"train": 0.31, "heldout": 0.33, "msi_pct_train": 0.004,
                                                  "msi_pct_heldout": 0.005, "limit_violations": 0}}}}
    rep = tmp_path / "tune.json"
    rep.write_text(json.dumps(report))
    doc = tmp_path / "r.md"
    doc.write_text("before\n<!-- table:sickness-pareto -->\nold\n<!-- /table:sickness-pareto -->\nafter\n")
    assert pareto.main(["--json", str(rep), "--update", str(doc)]) == 0
    text = doc.read_text()
    assert text.startswith("before\n") and text.endswith("after\n") and "old" not in text
    rows = [line for line in text.splitlines() if line.startswith("| ") and not line.startswith("| trial")]
    assert [r.split(" | ")[0] for r in rows] == ["| 3", "| 7", "| defaults"]
    assert "| 0.5 | 0.300 | 0.310 | 0.002 | 0.004 | 0 |" in rows[0]
    report["objectives"] = ["score"]
    rep.write_text(json.dumps(report))
    with pytest.raises(SystemExit):
        pareto.main(["--json", str(rep)])


def test_pareto_bench_rows_compare_with_the_default_mpc_and_the_washout(tmp_path):
    """tools/pareto.py --bench-weights: a row's changes are against the default MPC's held-out
    score and the washout's held-out MSI of the baseline suite; bad weights and a baseline that is
    not a full-bench suite with both algorithms are refused."""
    import json
    import sys

    from hil import REPO_ROOT
    sys.path.insert(0, str(REPO_ROOT / "tools"))
    import pareto

    base = {"mode": "bench", "summary": {"mpc": {"train": 0.36, "heldout": 0.40, "msi_pct_train": 0.003,
                                                 "msi_pct_heldout": 0.009, "limit_violations": 0, "failed": 0},
                                         "washout": {"train": 0.41, "heldout": 0.41, "msi_pct_train": 0.002,
                                                     "msi_pct_heldout": 0.006, "limit_violations": 0, "failed": 0}},
            "scenarios": {"a": {"mpc": {"false_cue_s": 2.0}, "washout": {"false_cue_s": 3.5}},
                          "b": {"mpc": {"false_cue_s": 1.0}, "washout": {"false_cue_s": 0.5}}}}
    run = {"mode": "bench", "summary": {"mpc": {"train": 0.37, "heldout": 0.42, "msi_pct_train": 0.001,
                                                "msi_pct_heldout": 0.003, "limit_violations": 0, "failed": 0}},
           "scenarios": {"a": {"mpc": {"false_cue_s": 1.0}}, "b": {"mpc": {"false_cue_s": 1.0}}}}
    mpc, wo = base["summary"]["mpc"], base["summary"]["washout"]
    row = pareto._bench_row("w", run, "mpc", mpc, wo)
    assert row[2:4] == ("0.420", "+5 %") and row[5:7] == ("0.003", "-50 %") and row[8] == "2"
    assert pareto._bench_row("wo", base, "washout", mpc, wo)[6] == "+0 %"
    for bad in ("0", "-1", "x", ""):
        with pytest.raises(SystemExit):
            pareto.main(["--bench-weights", bad])
    f = tmp_path / "s.json"
    f.write_text(json.dumps({**base, "mode": "offline"}))
    with pytest.raises(SystemExit):
        pareto.bench_section([1.0], 1, str(f), tmp_path / "out")


def test_cli_refuses_an_out_in_a_folder_that_does_not_exist(tmp_path, capsys):
    # a mistyped --out made its folders (at the file system's root for /nonexistent/dir/o.toml)
    out = tmp_path / "no" / "such" / "t.toml"
    assert main(["tune", "washout", "--trials", "1", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert "--out" in err and "does not exist" in err and len(err.splitlines()) == 1
    assert not (tmp_path / "no").exists()
