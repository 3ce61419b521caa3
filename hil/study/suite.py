"""The scenario suite: every scenario x algorithm of a suite file, on the full bench or offline.

A suite file (``configs/suites/standard.toml``)::

    description = "..."
    config = "configs/default.toml"      # optional: the bench config every run starts from
    [scenarios]
    double_lane_change = "train"         # a scenario name (configs/scenarios/) or a path
    roundabout = "heldout"
    [variants]                           # optional: every scenario also runs with these overrides
    heavy_payload = ['platform.payload="configs/platform/payload_heavy_offcentre.toml"']

A variant's runs are their own result columns, ``<algorithm>@<variant>`` (``washout@heavy_payload``),
beside the plain algorithm's (the bound has none: it does not depend on the payload).

Each case is one :func:`run_case` call: the config with ``run.scenario`` and
``cueing.algorithm`` set and the ``--params`` fragments merged (``hil.config.bench``), then

* full bench (default): :func:`hil.bench.bench.run_bench` into ``<suite dir>/<scenario>__<algo>``
  (FMUs, CAN, platform node); the row's numbers are the run's ``summary.json`` metrics;
* offline: :func:`hil.analysis.evaluation.evaluate` on an ideal kinematic platform over the
  vehicle's head motion (the telemetry itself, or for FMU scenarios the driver and vehicle FMU
  run alone once per scenario, cached under ``build/suite_motion/``; the vehicle does not depend
  on the cueing or the platform, so one run serves every algorithm and trial).

Cases run as Dask tasks (:mod:`hil.study.cluster`). On a remote scheduler (``ship_back``) a
worker runs in a temporary folder and returns the run folder zipped; the client unpacks it into
the suite folder. A case that raises is one row ``{"error": reason}``; the other rows stand.

``suite.json``::

    {"suite": file, "mode": "bench"|"offline", "algorithms": [columns], "variants": {NAME: [sets]},
     "scenarios": {NAME: {"split": "train"|"heldout",
                          ALGO: {"score", "mean_nrms_error", "false_cue_s", "limit_violations",
                                 "peak_force_use", "saturated_s", "energy_J", "peak_i2t",
                                 "msi_pct", "msi_added_pct",
                                 "run_dir", "status", "error", "wall_s"}}},
     "summary": {ALGO: {"train": mean score, "heldout": mean score, "failed": n, "limit_violations",
                        "peak_force_use", "saturated_s", "peak_i2t": largest, "energy_J": mean,
                        "msi_pct_train", "msi_pct_heldout", "msi_added_pct_train",
                        "msi_added_pct_heldout": mean sickness, %}},
     "workers": int, "wall_s": float}

``false_cue_s`` in a row is the run's total false-cue seconds (``metrics.false_cue_s.total``);
the drives' columns are ``metrics.actuators``' peak force use, saturated time, motoring energy and
peak I²t load (None when the platform reports no forces);
``msi_pct`` the platform's MSI at the end of the drive and ``msi_added_pct`` its excess over the
car's (``summary.json["sickness"]``; offline: the same model on the ideal platform's head motion).
"""

from __future__ import annotations

import hashlib
import html
import io
import json
import math
import tempfile
import time
import traceback
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hil import REPO_ROOT
from hil.config import load_toml, near_miss
from hil.errors import ConfigError

__all__ = ["Suite", "load_suite", "make_cases", "run_case", "run_suite", "summarise", "write_overview",
           "SPLITS"]

SUITE_DIR = REPO_ROOT / "configs" / "suites"
MOTION_CACHE = REPO_ROOT / "build" / "suite_motion"
SPLITS = ("train", "heldout")


@dataclass(frozen=True)
class Suite:
    """A loaded suite file: ``scenarios`` is ((name, scenario path, split), ...) in file order."""

    name: str
    file: str
    description: str
    config: str | None
    scenarios: tuple[tuple[str, str, str], ...]
    #: ((name, (override, ...)), ...): every scenario also runs with each variant's config
    #: overrides (``[variants]``, e.g. a heavy payload), in the column ``<algorithm>@<name>``
    variants: tuple[tuple[str, tuple[str, ...]], ...] = ()

    def names(self, split: str | None = None) -> list[str]:
        return [n for n, _, s in self.scenarios if split is None or s == split]

    def columns(self, algorithms: Sequence[str]) -> list[str]:
        """The suite's result columns: each algorithm, then each algorithm under each variant."""
        return list(algorithms) + [variant_column(a, v) for v, _ in self.variants for a in algorithms
                                   if a != BOUND]


def variant_column(algorithm: str, variant: str | None) -> str:
    """The result column of ``algorithm`` under a suite variant: ``"washout@heavy_payload"``."""
    return algorithm if variant is None else f"{algorithm}@{variant}"


def suite_path(name_or_path: str | Path | None) -> Path:
    """A suite name (file stem in configs/suites/) or a path; ``None`` is ``standard``."""
    if name_or_path is None:
        return SUITE_DIR / "standard.toml"
    p = Path(name_or_path)
    if p.suffix == ".toml" or p.exists():
        return p
    cand = SUITE_DIR / f"{p.name}.toml"
    if cand.exists():
        return cand
    names = sorted(f.stem for f in SUITE_DIR.glob("*.toml"))
    raise ConfigError(f"unknown suite {str(name_or_path)!r}{near_miss(str(name_or_path), names)}; "
                      f"shipped: {', '.join(names)}")


def load_suite(name_or_path: str | Path | None = None) -> Suite:
    """Read and check a suite file: every scenario must load (bad ones are named with their
    error), every split must be ``train`` or ``heldout``."""
    from hil.scenario.scenarios import load_scenario, scenario_path

    path = suite_path(name_or_path)
    data = load_toml(path)
    known = {"description", "config", "scenarios", "variants"}
    for key in data:
        if key not in known:
            raise ConfigError(f"unknown key{near_miss(key, known)}; known: {', '.join(sorted(known))}",
                              file=str(path), key=key)
    table = data.get("scenarios")
    if not isinstance(table, Mapping) or not table:
        raise ConfigError("expected a [scenarios] table of name = \"train\" | \"heldout\"",
                          file=str(path), key="scenarios")
    rows = []
    for name, split in table.items():
        if split not in SPLITS:
            raise ConfigError(f"expected \"train\" or \"heldout\", found {split!r}", file=str(path),
                              key=f"scenarios.{name}")
        try:
            sp = scenario_path(name if not name.endswith(".toml") else (path.parent / name))
            load_scenario(sp)
        except ConfigError as exc:
            raise ConfigError(f"scenario does not load: {exc}", file=str(path), key=f"scenarios.{name}") from None
        stem = Path(name).stem
        same = next((n for n, _p, _s in rows if n == stem), None)
        if same is not None:
            raise ConfigError(f"a second scenario named {stem!r} (the cases and their results are keyed by the "
                              "file's name); rename one of the files", file=str(path), key=f"scenarios.{name}")
        rows.append((stem, str(sp), split))
    config = data.get("config")
    if config is not None:
        cpath = Path(config) if Path(config).is_absolute() else REPO_ROOT / config
        if not cpath.is_file():
            raise ConfigError(f"config file not found: {cpath}", file=str(path), key="config")
        config = str(cpath)
    try:                                       # the suite's config, every [cueing.<name>] table too
        check_config(config)
    except ConfigError as exc:
        raise ConfigError(f"config does not load: {exc}", file=str(path), key="config") from None
    variants = []
    vtab = data.get("variants", {})
    if not isinstance(vtab, Mapping):
        raise ConfigError(f"expected a [variants] table of name = [\"table.key=value\", ...], found {vtab!r}",
                          file=str(path), key="variants")
    for vname, sets in vtab.items():
        key = f"variants.{vname}"
        if not vname.isidentifier():
            raise ConfigError(f"expected a variant name of letters, digits and _, found {vname!r}", file=str(path),
                              key=key)
        if not (isinstance(sets, list) and sets and all(isinstance(x, str) and "=" in x for x in sets)):
            raise ConfigError(f"expected a list of config overrides \"table.key=value\", found {sets!r}",
                              file=str(path), key=key)
        try:                                   # every override must apply to the suite's config
            check_config(config, sets)
        except ConfigError as exc:
            raise ConfigError(f"override does not apply: {exc}", file=str(path), key=key) from None
        variants.append((vname, tuple(sets)))
    return Suite(path.stem, str(path), str(data.get("description", "")), config, tuple(rows), tuple(variants))


def check_config(config: str | None, sets: Sequence[str] = (), params: Sequence[Mapping[str, Any]] = ()) -> None:
    """Load the bench config ``config`` (None: the default) with ``params`` fragments and ``sets``
    as a case would, and check every ``[cueing.<name>]`` table in it
    (:func:`hil.cueing.check_tables`): a :class:`ConfigError` now rather than in every case."""
    import hil.cueing
    from hil.config.bench import load_bench_config, merge_tables

    merged: dict[str, Any] = {}
    for frag in params:
        merged = merge_tables(merged, frag)
    cfg = load_bench_config(config, list(sets), params=merged if params else None)
    hil.cueing.check_tables(cfg.cueing, file=cfg.source)


# ---------------------------------------------------------------------------------------------
# one case

def _case_config(case: Mapping[str, Any]):
    from hil.config.bench import load_bench_config, merge_tables

    params: dict[str, Any] = {}
    for frag in case.get("params", ()):
        params = merge_tables(params, frag)
    name, ref = split_variant(case["algorithm"])
    sets = [f"run.scenario={json.dumps(case['scenario_file'])}", f"cueing.algorithm={json.dumps(name)}"]
    sets += list(case.get("sets", ()))
    if ref:                                  # after --set: the variant is what the column says
        sets.append(f"cueing.{name}.reference={json.dumps(ref)}")
    return load_bench_config(case.get("config"), sets, params=params)


def split_variant(algorithm: str) -> tuple[str, str | None]:
    """``"mpc:preview"`` -> ``("mpc", "preview")``: an algorithm column with its own reference
    method (``[cueing.<name>] reference``; ``preview`` is each scenario's own preview,
    :func:`hil.cueing.resolve_params`); a plain name -> ``(name, None)``."""
    name, _, ref = algorithm.partition(":")
    return name, (ref or None)


def case_dir_name(scenario: str, algorithm: str) -> str:
    """The run folder of a case: ``<scenario>__<algorithm>`` (a variant's ``:`` becomes ``-``)."""
    return f"{scenario}__{algorithm.replace(':', '-')}"


def _peak_force_use(m: Mapping[str, Any]) -> float | None:
    """The run's overall peak leg-force use (``metrics.actuators``), None when the platform
    reported no forces (kinematic model, offline evaluation) or the platform file no force limit."""
    act = m.get("actuators")
    use = act.get("peak_force_use") if isinstance(act, Mapping) else None
    return use.get("overall") if isinstance(use, Mapping) else None


#: The drives' columns of a row besides ``peak_force_use`` (``metrics.actuators``; None without
#: forces): time with a drive at its peak torque (s), the energy the drives drew from the supply
#: (motoring, J) and the largest I²t load (1 = the continuous rating).
ACTUATOR_COLUMNS = ("saturated_s", "energy_J", "peak_i2t")


def _actuator_cols(m: Mapping[str, Any]) -> dict[str, Any]:
    act = m.get("actuators")
    act = act if isinstance(act, Mapping) else {}
    energy, i2t = act.get("energy_J"), act.get("peak_thermal_load")
    return {"saturated_s": act.get("saturated_s"),
            "energy_J": energy.get("motoring") if isinstance(energy, Mapping) else None,
            "peak_i2t": i2t.get("overall") if isinstance(i2t, Mapping) else None}


def _row_from_metrics(m: Mapping[str, Any], sickness: Mapping[str, Any] | None = None) -> dict[str, Any]:
    fc = m.get("false_cue_s") or {}
    return {"score": m.get("score"), "mean_nrms_error": m.get("mean_nrms_error"),
            "false_cue_s": fc.get("total") if isinstance(fc, Mapping) else None,
            "limit_violations": m.get("limit_violations"), "score_channels": m.get("score_channels"),
            "peak_force_use": _peak_force_use(m), **_actuator_cols(m), **_sickness_cols(sickness)}


#: The sickness columns of a row (``summary.json["sickness"]``, ``docs/metrics.md``): the MSI at the
#: end of the drive on the platform, and the platform's minus the car's (the sickness the simulator
#: adds), both in %.
SICKNESS_COLUMNS = ("msi_pct", "msi_added_pct")


def _sickness_cols(sickness: Mapping[str, Any] | None) -> dict[str, float | None]:
    s = sickness if isinstance(sickness, Mapping) else {}
    plat = s.get("platform") if isinstance(s.get("platform"), Mapping) else {}
    added = s.get("added") if isinstance(s.get("added"), Mapping) else {}
    return {"msi_pct": plat.get("msi_end_pct"), "msi_added_pct": added.get("msi_end_pct")}


def _zip_dir(folder: Path) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as zf:
        for f in sorted(folder.rglob("*")):
            if f.is_file():
                zf.write(f, f.relative_to(folder).as_posix())
    return buf.getvalue()


def run_case(case: Mapping[str, Any]) -> dict[str, Any]:
    """Run one scenario x algorithm; never raises (a failure is ``{"error": ...}``).

    ``case`` keys: ``scenario`` (row name), ``scenario_file``, ``algorithm``, ``config`` (path or
    None), ``params`` (list of fragments), ``sets``, ``mode`` ("bench" | "offline"), ``run_dir``
    (bench, shared filesystem), ``ship_back`` (bench: zip the folder into the row), ``motion``
    (offline: dict of arrays ``t_s``, ``f_mps2``, ``omega_radps``).
    """
    t0 = time.perf_counter()
    row: dict[str, Any] = {"scenario": case["scenario"], "algorithm": case.get("column", case["algorithm"]),
                           "run_dir": None, "status": "failed", "error": None}
    try:
        if case["algorithm"] == BOUND:
            row.update(_bound(case))
            return row
        cfg = _case_config(case)
        if case.get("mode", "bench") == "offline":
            row.update(_offline(cfg, case))
            row["status"] = "completed"
        else:
            from hil.bench.bench import run_bench
            if case.get("ship_back"):
                with tempfile.TemporaryDirectory(prefix="hil-suite-") as tmp:
                    run_dir, summary = run_bench(cfg, Path(tmp) / "run")
                    row["zip"] = _zip_dir(Path(run_dir))
            else:
                run_dir, summary = run_bench(cfg, case["run_dir"])
                row["run_dir"] = str(run_dir)
            m = summary.get("metrics") or {}
            row.update(_row_from_metrics(m, summary.get("sickness")))
            row["status"] = summary.get("status", "unknown")
            if row["status"] != "completed":
                row["error"] = f"run {row['status']}: {summary.get('reason', '')}"
            elif "error" in m or row["score"] is None:
                row["error"] = f"no score in summary.json: {m.get('error', 'metrics missing')}"
    except Exception as exc:  # noqa: BLE001 - a failed case is a row, never a lost suite
        row["error"] = f"{type(exc).__name__}: {exc}"
        row["traceback"] = traceback.format_exc(limit=8)
    row["wall_s"] = time.perf_counter() - t0
    return row


#: The pseudo-algorithm of the offline optimum (``--algorithms mpc,washout,bound``).
BOUND = "bound"
#: Drives longer than this get no bound row (the whole-drive QP grows with the drive), s.
BOUND_MAX_S = 120.0


def _bound(case: Mapping[str, Any]) -> dict[str, Any]:
    """The offline optimum of the scenario's vehicle motion (:func:`hil.cueing.bound.solve_bound`),
    scored by the same offline evaluation as every algorithm (``docs/metrics.md``), on the case's
    own terms: the platform file (``[platform] geometry``), the score weights (``[metrics]
    score_weights``) and the MPC's plant and margins (``[cueing.mpc]``) of the case's config, with
    its ``--params`` and ``--set``, so the gap to the bound compares like with like."""
    from hil.analysis.evaluation import CHANNELS, DEFAULT_SCORE_WEIGHTS, evaluate
    from hil.config.bench import resolve_path
    from hil.cueing.bound import BoundPlayback, solve_bound
    from hil.cueing.mpc_params import MpcParams
    from hil.platform.kinematics import load_platform

    t0 = time.perf_counter()
    mo = case["motion"]
    dt = float(mo["t_s"][1] - mo["t_s"][0])
    row: dict[str, Any] = {"status": "failed", "error": None, "mode": BOUND}
    if mo["t_s"][-1] - mo["t_s"][0] > BOUND_MAX_S:
        row.update(status="skipped", error=f"no bound: the drive is longer than {BOUND_MAX_S:g} s")
    else:
        try:
            cfg = _case_config({**case, "algorithm": "mpc"})
            man = motion_manoeuvre(case["scenario"], mo)
            platform = load_platform(resolve_path(cfg.platform.geometry))
            score_weights = cfg.metrics.score_weights or DEFAULT_SCORE_WEIGHTS
            # the bound has no reference method: the drive's whole future is its own
            params = MpcParams.from_dict({k: v for k, v in (cfg.cueing.table("mpc") or {}).items() if k != "reference"})
            res = solve_bound(man.f_mps2, man.omega_radps, dt, platform, params,
                              weights=[float(score_weights.get(c, 0.0)) for c in CHANNELS])
            row.update(_row_from_metrics(evaluate(BoundPlayback(res, dt), man, platform,
                                                  score_weights=score_weights).metrics))
            row["status"] = "completed"
        except Exception as exc:  # noqa: BLE001 - one row
            row["error"] = f"{type(exc).__name__}: {exc}"
    row["wall_s"] = time.perf_counter() - t0
    return row


def _offline(cfg, case: Mapping[str, Any]) -> dict[str, Any]:
    import hil.cueing
    from hil.analysis.evaluation import evaluate
    from hil.config.bench import resolve_path
    from hil.platform.kinematics import load_platform

    mo = case["motion"]
    man = motion_manoeuvre(case["scenario"], mo)
    platform = load_platform(resolve_path(cfg.platform.geometry))
    name = cfg.cueing.algorithm
    algo = hil.cueing.create(name, cfg.cueing.table(name), platform, cfg.cueing.period_s,
                             source=man)       # offline, "preview" is the true future (oracle)
    hil.cueing.check_preview(algo, man)          # a reference the drive cannot serve: an error now
    ev = evaluate(algo, man, platform, score_weights=cfg.metrics.score_weights or None)
    from hil.analysis.sickness import sickness_metrics, sickness_series
    params = cfg.metrics.sickness
    sick = sickness_metrics(sickness_series(ev.vehicle_f_mps2, ev.vehicle_omega_radps, ev.platform_f_mps2,
                                            ev.platform_omega_radps, algo.dt_s, params), params)
    return _row_from_metrics(ev.metrics, sick)


# ---------------------------------------------------------------------------------------------
# vehicle motion for offline cases

def motion_manoeuvre(name: str, mo: Mapping[str, np.ndarray]):
    """The :class:`~hil.scenario.manoeuvres.Manoeuvre` of a :func:`vehicle_motion` dict (the
    vehicle state, where recorded, lets the bicycle references run offline; NaN/None otherwise)."""
    from hil.scenario.manoeuvres import Manoeuvre

    n = len(mo["t_s"])
    return Manoeuvre(name, np.asarray(mo["t_s"]), np.asarray(mo["f_mps2"]), np.asarray(mo["omega_radps"]),
                     np.asarray(mo["euler_rad"]) if "euler_rad" in mo else np.full((n, 3), np.nan),
                     np.asarray(mo["velocity_mps"]) if "velocity_mps" in mo else np.full((n, 2), np.nan),
                     np.asarray(mo["road_wheel_angle_rad"]) if "road_wheel_angle_rad" in mo else None)


#: Version of the cached motion's format (part of the cache key).
MOTION_FORMAT = 2
#: What an FMU scenario's cached motion holds besides ``t_s``, ``f_mps2`` and ``omega_radps``.
VEHICLE_STATE_KEYS = ("euler_rad", "velocity_mps", "road_wheel_angle_rad")


def _motion_key(scenario_file: str, cfg) -> str:
    h = hashlib.sha256(Path(scenario_file).read_bytes())
    h.update(f"format {MOTION_FORMAT}".encode())
    h.update(json.dumps({"vehicle": cfg.to_dict()["vehicle"], "run": cfg.to_dict()["run"],
                         "period": cfg.cueing.period_s}, sort_keys=True).encode())
    return h.hexdigest()[:16]


def vehicle_motion(scenario_file: str, config: str | None = None, cache_dir: Path = MOTION_CACHE) -> dict[str, np.ndarray]:
    """Head motion of the vehicle in a scenario, sampled at the cueing period: ``t_s`` (n,),
    ``f_mps2`` (n, 3), ``omega_radps`` (n, 3).

    FMU scenarios also hold the vehicle state at the same samples (:data:`VEHICLE_STATE_KEYS`:
    Euler angles (3), body velocity (2), road-wheel angle), which the bicycle references need.
    Telemetry scenarios: the CSV interpolated at the period. FMU scenarios: the driver and the
    vehicle FMU run alone as the bench runs them (:func:`hil.bench.preview.run_vehicle`; cached
    by scenario file and vehicle/run config; the vehicle's motion does not depend on the cueing)."""
    from hil.config.bench import load_bench_config
    from hil.scenario.scenarios import load_scenario

    cfg = load_bench_config(config, [f"run.scenario={json.dumps(scenario_file)}", "cueing.algorithm=\"washout\""])
    sc = load_scenario(scenario_file)
    dt = cfg.cueing.period_s
    duration = cfg.run.duration_s or sc.duration_s
    if sc.kind == "telemetry":
        t = np.arange(0.0, duration + dt / 2, dt)
        ms = [sc.motion_at(float(x)) for x in t]
        return {"t_s": t, "f_mps2": np.array([m.specific_force_mps2 for m in ms]),
                "omega_radps": np.array([m.angular_velocity_radps for m in ms])}
    cache = Path(cache_dir) / f"{Path(scenario_file).stem}-{_motion_key(scenario_file, cfg)}.npz"
    if cache.is_file():
        with np.load(cache) as z:
            return {k: z[k] for k in ("t_s", "f_mps2", "omega_radps", *VEHICLE_STATE_KEYS)}
    from hil.bench.builder import open_vehicle_slave
    from hil.bench.preview import run_vehicle
    from hil.signals import HEAD_F, HEAD_OMEGA, VEHICLE_OUT

    # The driver and the vehicle FMU alone, as the bench steps them (the platform does not act
    # on the vehicle): the same samples as the vehicle columns of a bench run's trace, bit for bit
    # (tested), at a tenth of the cost.
    config_dir = Path(cfg.source).parent if cfg.source != "<defaults>" else None
    dt_tick = cfg.run.dt_s
    cue = int(round(dt / dt_tick))
    cols = [VEHICLE_OUT.index[n] for n in (*HEAD_F, *HEAD_OMEGA, "roll_rad", "pitch_rad", "yaw_rad",
                                           "vel_x_mps", "vel_y_mps", "road_wheel_angle_rad")]
    rows: list[list[float]] = []

    def record(tick: int, veh: list) -> None:
        if tick < 0 or (tick + 1) % cue == 0:
            rows.append([veh[i] for i in cols])

    failed = run_vehicle(sc, lambda: open_vehicle_slave(cfg, config_dir, sc.initial_speed_mps),
                         int(round(duration / dt_tick)), dt_tick, cue, record, snapshots=cfg.run.fmu_snapshots)
    if failed is not None:
        raise ConfigError(f"vehicle motion of {scenario_file}: the vehicle FMU failed at t = {failed:.3f} s")
    data = np.array(rows)
    out = {"t_s": np.arange(len(rows)) * dt, "f_mps2": data[:, 0:3], "omega_radps": data[:, 3:6],
           "euler_rad": data[:, 6:9], "velocity_mps": data[:, 9:11], "road_wheel_angle_rad": data[:, 11]}
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp_file = cache.with_suffix(f".{time.time_ns()}.tmp.npz")
    np.savez(tmp_file, **out)
    tmp_file.replace(cache)
    return out


# ---------------------------------------------------------------------------------------------
# the whole suite

def load_params(files: Sequence[str | Path]) -> list[dict[str, Any]]:
    """``--params`` fragments, read and checked in the client (errors name the file)."""
    from hil.config.bench import load_params_fragment
    return [load_params_fragment(f) for f in files]


def make_cases(suite: Suite, algorithms: Sequence[str], *, params: Sequence[Mapping[str, Any]] = (),
               mode: str = "bench", out_dir: Path | None = None, ship_back: bool = False,
               scenarios: Sequence[str] | None = None, sets: Sequence[str] = ()) -> list[dict[str, Any]]:
    """The case dicts of :func:`run_case` for every (selected) scenario x algorithm."""
    rows = [r for r in suite.scenarios if scenarios is None or r[0] in scenarios]
    cases = []
    motions: dict[str, dict] = {}
    for vname, vsets in ((None, ()), *suite.variants):
        for name, file, split in rows:
            for algo in algorithms:
                if vname is not None and algo == BOUND:
                    continue
                column = variant_column(algo, vname)
                # the variant's overrides first: --set still wins
                case = {"scenario": name, "scenario_file": file, "split": split, "algorithm": algo,
                        "column": column, "config": suite.config, "params": list(params),
                        "sets": [*vsets, *sets], "mode": mode}
                if mode == "offline" or algo == BOUND:
                    if name not in motions:
                        motions[name] = vehicle_motion(file, suite.config)
                    case["motion"] = motions[name]
                else:
                    case["ship_back"] = ship_back
                    case["run_dir"] = None if ship_back else str(Path(out_dir) / case_dir_name(name, column))
                cases.append(case)
    return cases


def summarise(rows: Sequence[Mapping[str, Any]], suite: Suite, algorithms: Sequence[str]) -> dict[str, Any]:
    """``scenarios`` and ``summary`` of suite.json from the rows (failed rows count in ``failed``
    and are left out of the means; a split with no successful row has mean ``None``)."""
    split_of = {n: s for n, _, s in suite.scenarios}
    scen: dict[str, dict[str, Any]] = {}
    for r in rows:
        entry = scen.setdefault(r["scenario"], {"split": split_of.get(r["scenario"], "train")})
        entry[r["algorithm"]] = {k: r.get(k) for k in ("score", "mean_nrms_error", "false_cue_s", "limit_violations",
                                                       "run_dir", "status", "error", "wall_s", "score_channels",
                                                       "peak_force_use", *ACTUATOR_COLUMNS, *SICKNESS_COLUMNS)}
    summary = {}
    for algo in algorithms:
        # peak_force_use, saturated_s, peak_i2t: the largest over the algorithm's runs that report
        # forces; energy_J: their mean (None: none did)
        out: dict[str, Any] = {"failed": 0, "limit_violations": 0, "peak_force_use": None, "saturated_s": None,
                               "peak_i2t": None, "energy_J": None}
        energies: list[float] = []
        for split in SPLITS:
            vals, sick = [], {k: [] for k in SICKNESS_COLUMNS}
            for name, e in scen.items():
                if e["split"] != split or algo not in e:
                    continue
                r = e[algo]
                if r.get("status") == "skipped":
                    out["skipped"] = out.get("skipped", 0) + 1
                elif r.get("error") or not isinstance(r.get("score"), (int, float)):
                    out["failed"] += 1
                else:
                    vals.append(float(r["score"]))
                    for k in SICKNESS_COLUMNS:
                        if isinstance(r.get(k), (int, float)):
                            sick[k].append(float(r[k]))
                    out["limit_violations"] += int(r.get("limit_violations") or 0)
                    for k in ("peak_force_use", "saturated_s", "peak_i2t"):
                        if isinstance(r.get(k), (int, float)):
                            out[k] = max(out[k] or 0.0, float(r[k]))
                    if isinstance(r.get("energy_J"), (int, float)):
                        energies.append(float(r["energy_J"]))
            out["energy_J"] = float(np.mean(energies)) if energies else None
            out[split] = float(np.mean(vals)) if vals else None
            out[f"n_{split}"] = len(vals)
            for k in SICKNESS_COLUMNS:          # e.g. msi_pct_train: the mean over the split's rows
                out[f"{k}_{split}"] = float(np.mean(sick[k])) if sick[k] else None
        summary[algo] = out
    if BOUND in algorithms:                # each algorithm's gap to the bound, on the scenarios with both
        for algo in algorithms:
            if algo == BOUND:
                continue
            for split in SPLITS:
                pairs = [(e[algo]["score"], e[BOUND]["score"]) for e in scen.values()
                         if e["split"] == split and isinstance((e.get(algo) or {}).get("score"), (int, float))
                         and isinstance((e.get(BOUND) or {}).get("score"), (int, float))]
                gap = None
                if pairs:
                    gap = float(np.mean([a for a, _ in pairs]) / np.mean([b for _, b in pairs]) - 1.0)
                summary[algo][f"gap_to_bound_{split}"] = gap
    order = [n for n, _, _ in suite.scenarios if n in scen]
    return {"scenarios": {n: scen[n] for n in order}, "summary": summary}


def run_suite(suite: Suite, algorithms: Sequence[str], out_dir: str | Path, *,
              params_files: Sequence[str | Path] = (), workers: int | None = None, scheduler: str | None = None,
              offline: bool = False, scenarios: Sequence[str] | None = None, sets: Sequence[str] = (),
              progress: bool = True, client: Any = None) -> dict[str, Any]:
    """Run the suite, write ``suite.json`` and ``index.html`` into ``out_dir``; returns suite.json's dict.

    ``client``: an existing ``distributed.Client`` (else one is made from ``workers``/``scheduler``)."""
    from hil.study.cluster import as_completed_with_progress, dask_client, n_workers

    out = Path(out_dir)
    if out.exists() and any(out.iterdir()):
        raise ConfigError(f"suite folder {out} exists and is not empty; choose another --out")
    if scenarios is not None:
        unknown = [s for s in scenarios if s not in suite.names()]
        if unknown:
            raise ConfigError(f"scenario {unknown[0]!r}{near_miss(unknown[0], suite.names())} is not in suite "
                              f"{suite.file}; it has {', '.join(suite.names())}")
    params = load_params(params_files)
    for vname, vsets in ((None, ()), *suite.variants):      # every case's config loads and checks
        try:
            check_config(suite.config, [*vsets, *sets], params)
        except ConfigError as exc:
            if vname is None:
                raise
            raise ConfigError(f"variant {vname!r} with --set/--params: {exc}", file=suite.file,
                              key=f"variants.{vname}") from None
    mode = "offline" if offline else "bench"
    if not offline:
        _prebuild_fmus(suite, sets)
    out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    with contextlib_nullable(client) if client is not None else dask_client(workers, scheduler) as cl:
        ship = scheduler is not None and client is None
        cases = make_cases(suite, algorithms, params=params, mode=mode, out_dir=out, ship_back=ship,
                           scenarios=scenarios, sets=sets)
        nw = n_workers(cl)
        futures = [cl.submit(run_case, c, pure=False) for c in cases]
        keyed = {f.key: c for f, c in zip(futures, cases)}
        rows = []
        for fut in as_completed_with_progress(futures, f"suite {suite.name} ({mode}, {nw} workers)", progress):
            case = keyed[fut.key]
            try:
                row = fut.result()
            except Exception as exc:  # noqa: BLE001 - the worker died: still one row
                row = {"scenario": case["scenario"], "algorithm": case["column"], "status": "failed",
                       "error": f"worker lost: {type(exc).__name__}: {exc}", "run_dir": None}
            blob = row.pop("zip", None)
            if blob is not None:
                dest = out / case_dir_name(case["scenario"], case["column"])
                with zipfile.ZipFile(io.BytesIO(blob)) as zf:
                    zf.extractall(dest)
                row["run_dir"] = str(dest)
            rows.append(row)
    wall = time.perf_counter() - t0
    columns = suite.columns(algorithms)
    result = {"suite": suite.file, "mode": mode, "algorithms": columns,
              "variants": {v: list(sets) for v, sets in suite.variants},
              "params": [str(p) for p in params_files], **summarise(rows, suite, columns),
              "workers": nw, "wall_s": wall}
    (out / "suite.json").write_text(json.dumps(_json_safe(result), indent=2) + "\n")
    write_overview(result, out)
    return result


class contextlib_nullable:
    """``with`` an object that is not a context manager (an existing client: left open)."""

    def __init__(self, obj):
        self.obj = obj

    def __enter__(self):
        return self.obj

    def __exit__(self, *exc):
        return False


def _prebuild_fmus(suite: Suite, sets: Sequence[str]) -> None:
    """Build the built-in FMUs once in the client before the workers need them."""
    from hil.config.bench import load_bench_config
    from hil.fmi.build import ensure_fmu

    cfg = load_bench_config(suite.config, list(sets))
    if cfg.vehicle.fmu == "builtin":
        ensure_fmu("vehicle", cfg.vehicle.fmi_version)
    if cfg.platform.fmu == "builtin":
        ensure_fmu("stewart_platform", cfg.platform.fmi_version)


def _json_safe(x: Any) -> Any:
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    if isinstance(x, (np.floating, float)):
        return float(x) if math.isfinite(float(x)) else None
    if isinstance(x, np.integer):
        return int(x)
    return x


# ---------------------------------------------------------------------------------------------
# reporting

def format_table(result: Mapping[str, Any]) -> str:
    """The CLI table: score, false-cue seconds, limit violations, peak leg-force use (``-``:
    the platform reported no forces) and the sickness (``MSI %``: the platform's MSI at the end,
    ``+MSI %``: its excess over the car's; ``docs/metrics.md``) per scenario and algorithm, the
    train / held-out means and each algorithm's largest force use."""
    algos = result["algorithms"]
    w = max([len(n) for n in result["scenarios"]] + [12])

    def use(v) -> str:
        return f"{'-' if not isinstance(v, (int, float)) else f'{v:.2f}':>5}"

    def pct(v, sign: str = "") -> str:
        return f"{'-' if not isinstance(v, (int, float)) else format(v, sign + '.2g'):>8}"

    head = f"{'scenario':<{w}} {'split':<7} " + " ".join(f"{a + ' score':>14} {'false s':>8} {'viol':>5} {'force':>5}"
                                                         f" {'MSI %':>8} {'+MSI %':>8}" for a in algos)
    lines = [head, "-" * len(head)]
    for name, e in result["scenarios"].items():
        cells = []
        for a in algos:
            r = e.get(a, {})
            if r.get("error") or r.get("score") is None:
                cells.append(f"{'FAILED':>14} {'':>8} {'':>5} {'':>5} {'':>8} {'':>8}")
            else:
                cells.append(f"{r['score']:14.3f} {r['false_cue_s']:8.2f} {r['limit_violations']:5d} "
                             f"{use(r.get('peak_force_use'))} {pct(r.get('msi_pct'))} {pct(r.get('msi_added_pct'), '+')}")
        lines.append(f"{name:<{w}} {e['split']:<7} " + " ".join(cells))
    lines.append("-" * len(head))
    for split in SPLITS:
        cells = []
        for a in algos:
            sa = result["summary"][a]
            v = sa[split]
            cells.append(f"{('-' if v is None else f'{v:.3f}'):>14} {'':>8} {'':>5} {'':>5} "
                         f"{pct(sa.get(f'msi_pct_{split}'))} {pct(sa.get(f'msi_added_pct_{split}'), '+')}")
        lines.append(f"{'mean ' + split:<{w}} {'':<7} " + " ".join(cells))
    lines.append(f"{'peak force use':<{w}} {'':<7} " + " ".join(
        f"{'':>14} {'':>8} {'':>5} {use(result['summary'][a].get('peak_force_use'))} {'':>8} {'':>8}" for a in algos))
    if BOUND in algos:
        for split in SPLITS:
            cells = []
            for a in algos:
                g = result["summary"][a].get(f"gap_to_bound_{split}")
                cells.append(f"{('' if g is None else f'{100 * g:+.0f} %'):>14} {'':>8} {'':>5} {'':>5} {'':>8} {'':>8}")
            lines.append(f"{'gap to bound ' + split:<{w}} {'':<7} " + " ".join(cells))
    for name, e in result["scenarios"].items():
        for a in algos:
            r = e.get(a, {})
            if r.get("status") == "skipped":
                lines.append(f"skipped {name} x {a}: {r['error']}")
            elif r.get("error"):
                lines.append(f"FAILED {name} x {a}: {r['error']}")
    return "\n".join(lines)


_COLOURS = ("#1f77b4", "#ff7f0e", "#2ca02c", "#d62728")


def write_overview(result: Mapping[str, Any], out_dir: str | Path) -> Path:
    """``index.html``: one bar chart of the scores (inline SVG) and a table linking each run's report."""
    out = Path(out_dir)
    algos = list(result["algorithms"])
    names = list(result["scenarios"])
    scores = [[(result["scenarios"][n].get(a) or {}).get("score") for a in algos] for n in names]
    top = max([s for row in scores for s in row if isinstance(s, (int, float))] + [1.0])
    bar_w, gap, h, left, bottom = 14, 12, 260, 50, 120
    width = left + len(names) * (len(algos) * bar_w + gap) + 20
    svg = [f"<svg xmlns='http://www.w3.org/2000/svg' width='{width}' height='{h + bottom}' font-size='11'>"]
    for k in range(5):
        y = h - h * k / 4
        svg.append(f"<line x1='{left}' x2='{width}' y1='{y:.1f}' y2='{y:.1f}' stroke='#ddd'/>"
                   f"<text x='{left - 6}' y='{y + 4:.1f}' text-anchor='end'>{top * k / 4:.2f}</text>")
    for i, n in enumerate(names):
        x0 = left + i * (len(algos) * bar_w + gap) + gap / 2
        for j, s in enumerate(scores[i]):
            x = x0 + j * bar_w
            if isinstance(s, (int, float)):
                bh = h * s / top
                svg.append(f"<rect x='{x:.1f}' y='{h - bh:.1f}' width='{bar_w - 2}' height='{bh:.1f}' "
                           f"fill='{_COLOURS[j % 4]}'><title>{html.escape(n)} {html.escape(algos[j])}: {s:.3f}</title></rect>")
            else:
                svg.append(f"<text x='{x + 2:.1f}' y='{h - 4}' fill='red'>x</text>")
        split = result["scenarios"][n]["split"]
        cx = x0 + len(algos) * bar_w / 2
        svg.append(f"<text transform='translate({cx:.1f},{h + 8}) rotate(50)'>{html.escape(n)}"
                   f"{' (held out)' if split == 'heldout' else ''}</text>")
    for j, a in enumerate(algos):
        svg.append(f"<rect x='{left + 10 + 90 * j}' y='2' width='10' height='10' fill='{_COLOURS[j % 4]}'/>"
                   f"<text x='{left + 24 + 90 * j}' y='11'>{html.escape(a)}</text>")
    svg.append("</svg>")
    rows = []
    for n in names:
        e = result["scenarios"][n]
        cells = []
        for a in algos:
            r = e.get(a) or {}
            if r.get("error"):
                cells.append(f"<td class='bad' colspan='3'>failed: {html.escape(str(r['error']))}</td>")
                continue
            link = ""
            if r.get("run_dir"):
                rel = Path(r["run_dir"])
                try:
                    rel = rel.relative_to(out)
                except ValueError:
                    pass
                link = f" <a href='{html.escape(rel.as_posix())}/report.html'>report</a>"
            cells.append(f"<td>{r['score']:.3f}{link}</td><td>{r['false_cue_s']:.2f}</td><td>{r['limit_violations']}</td>")
        rows.append(f"<tr><td>{html.escape(n)}</td><td>{e['split']}</td>{''.join(cells)}</tr>")
    head = "".join(f"<th>{html.escape(a)} score</th><th>false cues (s)</th><th>limit violations</th>" for a in algos)
    means = "".join(f"<li>{html.escape(a)}: train {_f(result['summary'][a]['train'])}, held out "
                    f"{_f(result['summary'][a]['heldout'])}; platform MSI (%) train "
                    f"{_f(result['summary'][a].get('msi_pct_train'))}, held out "
                    f"{_f(result['summary'][a].get('msi_pct_heldout'))}</li>" for a in algos)
    page = (f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>hil suite</title><style>"
            "body{font-family:sans-serif;margin:2em} td,th{padding:2px 8px;border-bottom:1px solid #ddd}"
            ".bad{color:#b00}</style></head><body>"
            f"<h1>hil suite: {html.escape(Path(str(result['suite'])).stem)} ({result['mode']})</h1>"
            f"<p>Score: weighted mean over the felt channels of RMS error / max(vehicle RMS, threshold); "
            f"lower is better, 1.0 is about no motion (docs/metrics.md). {result['workers']} workers, "
            f"{result['wall_s']:.1f} s.</p><ul>{means}</ul>{''.join(svg)}"
            f"<table><tr><th>scenario</th><th>split</th>{head}</tr>{''.join(rows)}</table></body></html>\n")
    path = out / "index.html"
    path.write_text(page)
    return path


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"
