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
])
def test_cli_refuses_bad_objectives_in_one_line_with_exit_2(tmp_path, capsys, argv, message):
    assert main(["tune", "mpc", *argv, "--out", str(tmp_path / "t.toml")]) == 2
    err = capsys.readouterr().err.strip()
    assert message in err and len(err.splitlines()) == 1
    assert not (tmp_path / "t.toml").exists() and not (tmp_path / "t.db").exists()
