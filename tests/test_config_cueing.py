"""The config schema's ``[cueing.<name>]`` tables are the cueing registry's names (one list,
``hil.config.bench.CUEING_ALGORITHMS``), and a newly registered algorithm gets its table."""

from __future__ import annotations

import tomllib

import pytest
import tomli_w

import hil.cueing
from hil.config.bench import CUEING_ALGORITHMS, CueingParams, load_bench_config
from hil.errors import ConfigError


def test_the_schema_has_one_table_per_registered_algorithm():
    assert set(CueingParams().tables) == set(hil.cueing.available())
    cfg = load_bench_config(None, ["cueing.washout.tilt_rate_limit_radps=0.05"])
    assert cfg.cueing.table("washout") == {"tilt_rate_limit_radps": 0.05}
    assert cfg.cueing.table("mpc") == {}


def test_a_registered_algorithm_is_accepted_with_its_table(monkeypatch):
    """register() is enough: the config then takes cueing.algorithm = the name and its table, and
    create() hands that table to the factory."""
    monkeypatch.setitem(CUEING_ALGORITHMS, "probe_algo", lambda params, platform, dt_s, file=None: dict(params))
    cfg = load_bench_config(None, ['cueing.algorithm="probe_algo"', "cueing.probe_algo.gain=2.5"])
    assert cfg.cueing.algorithm == "probe_algo" and cfg.cueing.table("probe_algo") == {"gain": 2.5}
    assert hil.cueing.create("probe_algo", cfg.cueing.table("probe_algo")) == {"gain": 2.5}


def test_register_refuses_a_name_that_cannot_be_a_table(monkeypatch):
    monkeypatch.setattr(hil.cueing, "_REGISTRY", dict(CUEING_ALGORITHMS))
    with pytest.raises(ValueError, match="identifier"):
        hil.cueing.register("my algo", lambda *a, **k: None)


def test_the_resolved_config_round_trips_through_toml(tmp_path):
    """config.toml of a run (BenchConfig.to_dict) reads back as the same config: the algorithm
    tables sit under [cueing] as the user wrote them."""
    cfg = load_bench_config(None, ['cueing.algorithm="washout"', "cueing.washout.tilt_rate_limit_radps=0.05",
                                   "cueing.mpc.horizon_s=1.5"])
    data = cfg.to_dict()
    assert data["cueing"]["washout"] == {"tilt_rate_limit_radps": 0.05} and "tables" not in data["cueing"]
    path = tmp_path / "config.toml"
    path.write_text(tomli_w.dumps(data))
    again = load_bench_config(path)
    assert again == cfg and again.digest() == cfg.digest()
    assert tomllib.loads(path.read_text())["cueing"]["mpc"] == {"horizon_s": 1.5}


@pytest.mark.parametrize("sets, key, words", [
    (["cueing.algorithm=mcp"], "cueing.algorithm", ["did you mean 'mpc'"]),
    (["cueing.optimal_washot.x=1"], "cueing.optimal_washot", ["did you mean 'optimal_washout'"]),
    (["cueing.tables.mpc.x=1"], "cueing.tables", ["known keys"]),
])
def test_unknown_names_are_errors_with_file_key_and_near_miss(sets, key, words):
    with pytest.raises(ConfigError) as exc:
        load_bench_config(None, sets)
    msg = str(exc.value)
    assert key in msg and "default.toml" in msg, msg
    for w in words:
        assert w in msg, msg


def test_a_config_written_beside_a_registered_algorithm_reads_without_it(monkeypatch, tmp_path):
    """An algorithm registered in one process (a plugin, a test's spy) does not leak an empty
    ``[cueing.<name>]`` table into the configs it writes: another process, without it, reads them."""
    import tomli_w

    plain = load_bench_config(None, []).to_dict()
    monkeypatch.setitem(CUEING_ALGORITHMS, "probe_algo", lambda params, platform, dt_s, file=None: dict(params))
    written = load_bench_config(None, []).to_dict()
    assert written == plain and "probe_algo" not in written["cueing"]
    path = tmp_path / "config.toml"
    path.write_text(tomli_w.dumps(written))
    monkeypatch.delitem(CUEING_ALGORITHMS, "probe_algo")
    assert load_bench_config(path).to_dict() == plain
    chosen = load_bench_config(None, ['cueing.algorithm="washout"']).to_dict()
    assert set(chosen["cueing"]) >= {"washout", "mpc", "optimal_washout", "adaptive_washout"}
