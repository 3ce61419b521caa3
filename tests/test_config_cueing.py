"""The config schema's ``[cueing.<name>]`` tables are the cueing registry's names (one list,
``hil.config.bench.CUEING_ALGORITHMS``), and a newly registered algorithm gets its table."""

from __future__ import annotations

import tomllib

import numpy as np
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


@pytest.mark.parametrize("sets, key, words", [
    (['cueing.washout.force_scale="abc"'], "cueing.washout.force_scale", ["expected an array"]),
    (["cueing.washout.no_such_key=1"], "cueing.washout.no_such_key", ["unknown key"]),
    (["cueing.mpc.max_iter=1e300"], "cueing.mpc.max_iter", ["1..100000"]),
    (["cueing.optimal_washout.r_rate=[0,0,0,0]"], "cueing.optimal_washout.r_rate[0]", ["expected > 0"]),
    (["cueing.adaptive_washout.g_mps2=0"], "cueing.adaptive_washout.g_mps2", ["expected >= 9.0"]),
])
@pytest.mark.parametrize("algorithm", ["mpc", "washout", "optimal_washout", "adaptive_washout"])
def test_every_algorithm_table_is_checked_whichever_is_selected(algorithm, sets, key, words):
    """check_tables checks each table that sets a key as building its algorithm would, selected
    or not: the error names the file and the key before anything runs."""
    cfg = load_bench_config(None, [f'cueing.algorithm="{algorithm}"', *sets])
    with pytest.raises(ConfigError) as exc:
        hil.cueing.check_tables(cfg.cueing, file=cfg.source)
    msg = str(exc.value)
    assert msg.startswith(f"{cfg.source}: {key}: "), msg
    for w in words:
        assert w in msg, msg


@pytest.mark.parametrize("table, words", [
    ({"grid": [[1e9, 0.01]]}, ["at most 100 stages", "found 1000000000"]),      # was killed for its memory
    ({"grid": [[2000, 0.01]]}, ["at most 100 stages", "found 2000"]),           # was a MemoryError
    ({"grid": [[int("9" * 400), 0.01]]}, ["at most 100 stages", "found an integer of 400 digits"]),
    ({"grid": [[3, 0.01], [20, 2.0]]}, ["horizon of at most 30.0 s", "found 40.03 s"]),
])
def test_an_mpc_grid_beyond_real_time_is_refused_before_anything_is_built(table, words):
    with pytest.raises(ConfigError) as exc:
        hil.cueing.check_params("mpc", table, file="bench.toml")
    msg = str(exc.value)
    assert msg.startswith("bench.toml: cueing.mpc.grid: expected "), msg
    for w in words:
        assert w in msg, msg
    hil.cueing.check_params("mpc", {"grid": [[3, 0.01], [97, 0.3]]})           # 100 stages, 29.13 s: the limits


def test_check_tables_passes_the_shipped_defaults_and_a_preview_reference():
    cfg = load_bench_config(None, ['cueing.mpc.reference="preview"', "cueing.washout.tilt_scale=0.5"])
    hil.cueing.check_tables(cfg.cueing, file=cfg.source)
    hil.cueing.check_params("mpc", {"reference": "preview", "grid": [[3, 0.01], [5, 0.5]]})


def test_a_registered_check_validates_its_table(monkeypatch):
    def check(params, *, file=None):
        if params.get("gain", 0) > 1:
            raise ConfigError(f"expected <= 1, found {params['gain']}", file=file, key="cueing.probe_algo.gain")

    monkeypatch.setattr(hil.cueing, "_CHECKS", {})
    monkeypatch.setitem(CUEING_ALGORITHMS, "probe_algo", lambda params, platform, dt_s, file=None: dict(params))
    hil.cueing.register("probe_algo", CUEING_ALGORITHMS["probe_algo"], check=check)
    cfg = load_bench_config(None, ["cueing.probe_algo.gain=2.5"])
    with pytest.raises(ConfigError, match=r"default\.toml: cueing\.probe_algo\.gain: expected <= 1, found 2\.5"):
        hil.cueing.check_tables(cfg.cueing, file=cfg.source)


@pytest.mark.parametrize("error", [ValueError("input weights must be > 0"),
                                   np.linalg.LinAlgError("Failed to find a finite solution."),
                                   FloatingPointError("overflow")])
def test_a_design_step_that_fails_is_a_config_error_naming_the_algorithm(monkeypatch, error):
    """A ValueError or ArithmeticError from building an algorithm (its parameters defeat a design
    step) is a ConfigError naming cueing.<name>, the file and the reason, not an internal error."""
    def factory(params, platform, dt_s, file=None):
        raise error

    monkeypatch.setitem(CUEING_ALGORITHMS, "probe_algo", factory)
    with pytest.raises(ConfigError) as exc:
        hil.cueing.create("probe_algo", {}, file="bench.toml")
    msg = str(exc.value)
    assert msg.startswith("bench.toml: cueing.probe_algo: the parameters cannot be used: ") and str(error) in msg, msg
    assert type(error).__name__ in msg, msg


def test_the_optimal_washout_design_backstop_names_the_channel():
    """Weights that pass the parameter checks yet defeat the LQ design (built here without them)
    are a ConfigError naming the table and the channel."""
    from hil.cueing.optimal_washout import OptimalWashoutParams, design

    def bypassing(**weights):                    # the parameters as __post_init__ would refuse them
        p = OptimalWashoutParams()
        for name, value in weights.items():
            object.__setattr__(p, name, value)
        return p

    free = bypassing(w_pos=(0.0,) * 4, w_vel=(0.0,) * 4, w_ang=(0.0,) * 4)
    with pytest.raises(ConfigError, match=r"x\.toml: cueing\.optimal_washout: the longitudinal channel's weights .* "
                                          r"give no LQ design \(LinAlgError"):
        design(free, file="x.toml")
    drifting = bypassing(w_pos=(4.0, 0.0, 10.0, 0.0))       # nothing pulls the sway position back
    with pytest.raises(ConfigError, match=r"the lateral channel's weights .* do not wash the platform out: "
                                          r"expected every closed-loop pole < 0 rad/s"):
        design(drifting, file="x.toml")


@pytest.mark.parametrize("algo", ["mpc", "washout"])
def test_the_tuning_ranges_and_the_tuned_parameters_are_inside_the_bounds(algo):
    """Both ends of every search range (configs/tuning/) and the shipped configs/tuned/ tables
    pass the algorithm's checks."""
    from hil import REPO_ROOT
    from hil.config import load_toml
    from hil.study.tune import load_ranges, suggest

    defaults, space = load_ranges(algo)

    class End:
        def __init__(self, k):
            self.k = k

        def suggest_categorical(self, name, labels):
            return labels[self.k]

        def suggest_float(self, name, lo, hi, log=False):
            return (lo, hi)[self.k]

    for k in (0, -1):
        hil.cueing.check_params(algo, suggest(End(k), defaults, space))
    hil.cueing.check_params(algo, load_toml(REPO_ROOT / "configs" / "tuned" / f"{algo}.toml")["cueing"][algo])
