"""``hil tune``: Optuna search of a cueing algorithm's parameters on a suite's training scenarios.

* Search ranges: ``configs/tuning/<algo>.toml`` (format in that file's header): each ``[[param]]``
  is a float in [low, high] (optionally log) or a categorical ``choices``; vector keys set the
  elements in ``index`` (others keep the algorithm's defaults, read from ``params_class``).
* Objective: the mean **score** (``docs/metrics.md``) over the suite's ``train`` scenarios; a
  trial with a failed case or any limit violation is penalised (score + 1 per failed case or
  violating scenario), so the tuner never prefers a configuration that breaks the platform limits.
* Trials run in batches of one per worker with Optuna's ask-and-tell interface; every scenario of
  every trial in a batch is one Dask task (:func:`hil.study.suite.run_case`).
* The study lives in an Optuna storage (default an SQLite file next to ``--out``); running the same
  command again loads it and runs only the trials still missing from ``--trials`` (complete
  trials count; trials of an interrupted batch stay RUNNING in the storage and are not counted).
* At the end the untuned defaults and the best trial are scored on train **and** held-out, and the
  best parameters are written as a TOML fragment ``[cueing.<algo>]`` that ``hil run --params`` and
  ``hil suite --params`` accept.

**Multi-objective** (``objectives=("score", "sickness")``, ``hil tune ALGO --objectives
score,sickness``): the study minimises two objectives together (Optuna ``directions``, the TPE or
NSGA-II sampler with the seed): the penalised mean train score as above, and the mean over the
train scenarios of the **platform's MSI at the end of the drive** (``msi_pct`` of a suite row,
``summary.json["sickness"]["platform"]["msi_end_pct"]``, %; a failed or violating case adds 100,
the largest MSI). The platform's MSI, not the added one: the car's MSI on a drive is the same for
every parameter set, so both give the same front, and the platform's is the sickness a driver on it
has; at the end, not the peak: the MSI's 720 s lag makes it grow through a drive of minutes, so the
end is the whole drive's dose. Range entries with ``only_with = "sickness"`` (the MPC's
``sickness_weight``) join the search space only in this study. At the end every point of the Pareto
front (Optuna's ``best_trials``: the complete trials no other trial beats in both) and the
defaults are scored on train and held-out, and :func:`write_front` writes, next to ``--out``, a
folder ``<out>_pareto/`` with one ``[cueing.<algo>]`` TOML per point (``trialNNNN.toml``, loadable
with ``--params``), ``front.csv`` (the table) and ``front.png`` (the plot); ``--out`` itself gets
the front's point with the lowest train score.
"""

from __future__ import annotations

import importlib
import io
import json
import time
from dataclasses import asdict, dataclass, is_dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

from hil import REPO_ROOT
from hil.config import is_finite_number, load_toml, near_miss
from hil.config.files import write_text
from hil.errors import ConfigError

__all__ = ["SearchParam", "load_ranges", "suggest", "tune", "write_tuned", "write_front", "parse_objectives",
           "OBJECTIVES"]

TUNING_DIR = REPO_ROOT / "configs" / "tuning"

#: What ``--objectives`` accepts, in the order the study's values are: the penalised mean train
#: score, and with it the mean train platform MSI (module docstring).
OBJECTIVES = ("score", "sickness")
#: The penalty of a failed or violating case on the sickness objective, % (the largest MSI).
MSI_PENALTY_PCT = 100.0


def parse_objectives(text: str | Sequence[str]) -> tuple[str, ...]:
    """``"score"`` or ``"score,sickness"`` (a comma-separated list or a sequence) as a tuple; a
    ConfigError naming ``--objectives`` for anything else."""
    names = tuple(x.strip() for x in (text.split(",") if isinstance(text, str) else text))
    for n in names:
        if n not in OBJECTIVES:
            raise ConfigError(f"expected objectives among {', '.join(OBJECTIVES)}, found {n!r}"
                              f"{near_miss(n, OBJECTIVES)}", key="--objectives")
    if names not in (("score",), ("score", "sickness")):
        raise ConfigError(f"expected 'score' or 'score,sickness', found {','.join(names)!r}", key="--objectives")
    return names


@dataclass(frozen=True)
class SearchParam:
    key: str
    index: tuple[int, ...] | None
    low: float | None = None
    high: float | None = None
    log: bool = False
    choices: tuple | None = None
    only_with: str | None = None      # an objective the param is tuned with only (``only_with``)

    @property
    def name(self) -> str:
        return self.key if self.index is None else f"{self.key}[{','.join(map(str, self.index))}]"


def load_ranges(algorithm: str, path: str | Path | None = None, objectives: Sequence[str] = ("score",)
                ) -> tuple[dict[str, Any], list[SearchParam]]:
    """(defaults of the algorithm's parameter table, search params) from a range file; every key
    must be a field of ``params_class`` and every range well-formed (errors name file and key).
    An entry with ``only_with = "<objective>"`` is left out unless ``objectives`` holds it."""
    path = Path(path) if path else TUNING_DIR / f"{algorithm}.toml"
    if not path.is_file():
        shipped = sorted(p.stem for p in TUNING_DIR.glob("*.toml"))
        raise ConfigError(f"no search ranges for {algorithm!r}{near_miss(algorithm, shipped)}; shipped: "
                          f"{', '.join(shipped)}", file=str(path))
    data = load_toml(path)
    target = data.get("params_class", "")
    module, _, attr = str(target).partition(":")
    if not (module == "hil" or module.startswith("hil.")) or not attr.isidentifier():
        # only hil's own parameter classes: importing any module a file names would run its code
        raise ConfigError(f"expected 'hil.<module>:DataclassName', found {target!r}", file=str(path),
                          key="params_class")
    try:
        cls = getattr(importlib.import_module(module), attr)
        if not (isinstance(cls, type) and is_dataclass(cls)):
            raise TypeError(f"{attr} is not a dataclass")
        defaults = asdict(cls())
    except (ImportError, AttributeError, ValueError, TypeError) as exc:
        raise ConfigError(f"expected 'module:DataclassName', found {target!r} ({exc})",
                          file=str(path), key="params_class") from None
    params = []
    entries = data.get("param", [])
    if not isinstance(entries, list) or not all(isinstance(e, dict) for e in entries):
        raise ConfigError("expected [[param]] tables", file=str(path), key="param")
    for i, entry in enumerate(entries):
        where = f"param[{i}]"
        key = entry.get("key")
        if not isinstance(key, str) or key not in defaults:
            raise ConfigError(f"key {key!r}{near_miss(str(key), defaults)} is not a parameter of {attr}",
                              file=str(path), key=f"{where}.key")
        only = entry.get("only_with")
        if only is not None and only not in OBJECTIVES:
            raise ConfigError(f"expected one of {', '.join(OBJECTIVES)}, found {only!r}", file=str(path),
                              key=f"{where}.only_with")
        if only is not None and only not in objectives:
            continue
        base = defaults[key]
        index = entry.get("index")
        if index is not None:
            if (not isinstance(base, (list, tuple)) or not isinstance(index, list)
                    or any(isinstance(j, bool) or not isinstance(j, int) or not 0 <= j < len(base) for j in index)):
                raise ConfigError(f"index {index!r} does not fit {key} = {base!r}", file=str(path),
                                  key=f"{where}.index")
            index = tuple(index)
        if "choices" in entry:
            if not isinstance(entry["choices"], list) or not entry["choices"]:
                raise ConfigError(f"expected a non-empty array of choices, found {entry['choices']!r}",
                                  file=str(path), key=f"{where}.choices")
            params.append(SearchParam(key, index, choices=tuple(_freeze(c) for c in entry["choices"]), only_with=only))
            continue
        lo, hi = entry.get("low"), entry.get("high")
        if not (is_finite_number(lo) and is_finite_number(hi) and lo < hi):
            raise ConfigError(f"expected finite numbers low < high, found low={lo!r}, high={hi!r}",
                              file=str(path), key=where)
        if entry.get("log") and lo <= 0:
            raise ConfigError(f"log = true needs low > 0, found {lo}", file=str(path), key=f"{where}.low")
        params.append(SearchParam(key, index, float(lo), float(hi), bool(entry.get("log", False)), only_with=only))
    if not params:
        raise ConfigError("no [[param]] entries", file=str(path))
    return defaults, params


def _freeze(x):
    return tuple(_freeze(v) for v in x) if isinstance(x, (list, tuple)) else x


def _thaw(x):
    return [_thaw(v) for v in x] if isinstance(x, (list, tuple)) else x


def suggest(trial: Any, defaults: Mapping[str, Any], space: Sequence[SearchParam]) -> dict[str, Any]:
    """The parameter table of one Optuna trial (only the tuned keys, vectors complete)."""
    table: dict[str, Any] = {}
    for sp in space:
        if sp.choices is not None:
            labels = [json.dumps(_thaw(c)) for c in sp.choices]
            value = json.loads(trial.suggest_categorical(sp.name, labels))
        else:
            value = trial.suggest_float(sp.name, sp.low, sp.high, log=sp.log)
        if sp.index is None:
            table[sp.key] = value
        else:
            vec = list(table.get(sp.key, _thaw(defaults[sp.key])))
            for j in sp.index:
                vec[j] = value
            table[sp.key] = vec
    return table


def table_from_params(params: Mapping[str, Any], defaults: Mapping[str, Any],
                      space: Sequence[SearchParam]) -> dict[str, Any]:
    """:func:`suggest`'s table from a finished trial's ``params`` dict."""
    class _Fixed:
        def suggest_categorical(self, name, labels):
            return params[name]

        def suggest_float(self, name, lo, hi, log=False):
            return params[name]
    return suggest(_Fixed(), defaults, space)


def write_tuned(path: Path, algorithm: str, table: Mapping[str, Any], header: str) -> None:
    """Write ``[cueing.<algorithm>]`` with ``table`` as a TOML fragment (for ``--params``)."""
    import tomli_w

    text = tomli_w.dumps({"cueing": {algorithm: {k: _thaw(v) for k, v in table.items()}}})
    path.parent.mkdir(parents=True, exist_ok=True)
    write_text(path, "".join(f"# {line}\n" for line in header.splitlines()) + text, what="tuned parameters")


def _penalised(rows: Sequence[Mapping[str, Any]]) -> tuple[float, dict[str, Any]]:
    scores, bad = [], 0
    for r in rows:
        if r.get("error") or not isinstance(r.get("score"), (int, float)):
            bad += 1
            continue
        scores.append(float(r["score"]))
        if r.get("limit_violations"):
            bad += 1
    mean = sum(scores) / len(scores) if scores else 10.0
    return mean + bad, {"mean_score": mean if scores else None, "penalties": bad}


def _penalised_msi(rows: Sequence[Mapping[str, Any]]) -> tuple[float, dict[str, Any]]:
    """The sickness objective: mean platform MSI (%) over the rows, plus :data:`MSI_PENALTY_PCT`
    per failed or violating case (one without an MSI counts as failed)."""
    msi, bad = [], 0
    for r in rows:
        v = r.get("msi_pct")
        if r.get("error") or not isinstance(v, (int, float)):
            bad += 1
            continue
        msi.append(float(v))
        if r.get("limit_violations"):
            bad += 1
    mean = sum(msi) / len(msi) if msi else MSI_PENALTY_PCT
    return mean + MSI_PENALTY_PCT * bad, {"mean_msi_pct": mean if msi else None}


def _score_split(client, suite, algorithm, table, mode, out_dir, progress, label) -> dict[str, Any]:
    """Mean score per split of one parameter table (all scenarios of the suite)."""
    from hil.study.cluster import as_completed_with_progress
    from hil.study.suite import make_cases, run_case, summarise

    frag = [{"cueing": {algorithm: _thaw(table)}}] if table else []
    cases = make_cases(suite, [algorithm], params=frag, mode=mode, out_dir=out_dir)
    futures = [client.submit(run_case, c, pure=False) for c in cases]
    rows = [f.result() for f in as_completed_with_progress(futures, label, progress)]
    res = summarise(rows, suite, [algorithm])
    s = res["summary"][algorithm]
    return {"train": s["train"], "heldout": s["heldout"], "failed": s["failed"],
            "limit_violations": s["limit_violations"],
            "msi_pct_train": s.get("msi_pct_train"), "msi_pct_heldout": s.get("msi_pct_heldout"),
            "scenarios": {n: e[algorithm].get("score") for n, e in res["scenarios"].items()}}


def tune(algorithm: str, *, suite: str | None = None, ranges: str | Path | None = None, trials: int = 20,
         workers: int | None = None, scheduler: str | None = None, storage: str | None = None,
         sampler: str = "tpe", seed: int = 0, offline: bool = True, out: Path, progress: bool = True,
         validate_bench: bool = False, client: Any = None, objectives: str | Sequence[str] = ("score",)
         ) -> dict[str, Any]:
    """Run (or resume) the study and write the best parameters to ``out``; returns a report dict:
    ``study``, ``storage``, ``complete_trials``, ``new_trials``, ``best_params``, ``best_value``,
    ``scores`` = {mode: {"defaults": {...}, "tuned": {...}}} with train/heldout means.

    With ``objectives=("score", "sickness")`` (module docstring) the study has two objectives;
    ``best_*`` and ``scores["tuned"]`` are the front's point with the lowest train score, and
    ``front`` lists every point (``trial``, ``values``, ``params``, ``file``, ``scores``) and
    ``front_dir`` the folder :func:`write_front` wrote."""
    import optuna

    from hil.study.cluster import dask_client, n_workers
    from hil.study.suite import contextlib_nullable, load_suite, make_cases, run_case, _prebuild_fmus

    if not (isinstance(trials, int) and trials >= 1):
        raise ConfigError(f"--trials: expected an integer >= 1, found {trials!r}")
    if workers is not None and not (isinstance(workers, int) and workers >= 1):   # before the storage is made
        raise ConfigError(f"expected an integer >= 1, found {workers!r}", key="--workers")
    if workers is not None and scheduler is not None:
        raise ConfigError("--workers and --scheduler exclude each other: an existing cluster has its own workers")
    objectives = parse_objectives(objectives)
    multi = len(objectives) > 1
    if sampler not in ("tpe", "cmaes", "nsga2"):
        raise ConfigError(f"expected tpe, cmaes or nsga2, found {sampler!r}", key="--sampler")
    if multi and sampler == "cmaes":
        raise ConfigError("expected tpe or nsga2 with --objectives score,sickness (CMA-ES has one objective), "
                          "found cmaes", key="--sampler")
    st = load_suite(suite)
    defaults, space = load_ranges(algorithm, ranges, objectives)
    out = Path(out)
    if not out.parent.is_dir():         # (it made /nonexistent/dir at the root for a mistyped --out)
        raise ConfigError(f"{out.parent}: the folder of --out does not exist", key="--out")
    storage = storage or f"sqlite:///{out.with_suffix('.db').resolve()}"
    study_name = (f"hil-{algorithm}-{st.name}-{'offline' if offline else 'bench'}"
                  + ("-" + "-".join(objectives) if multi else ""))

    def make_sampler(s: int):
        if sampler == "cmaes":
            return optuna.samplers.CmaEsSampler(seed=s, warn_independent_sampling=False)
        if sampler == "nsga2":
            return optuna.samplers.NSGAIISampler(seed=s)
        return optuna.samplers.TPESampler(seed=s, multivariate=True, constant_liar=True)
    optuna.logging.set_verbosity(optuna.logging.WARNING)
    try:
        study = optuna.create_study(study_name=study_name, storage=storage, sampler=make_sampler(seed),
                                    load_if_exists=True,
                                    **({"directions": ["minimize"] * len(objectives)} if multi
                                       else {"direction": "minimize"}))
    except Exception as exc:  # noqa: BLE001 - any storage error is the user's URL
        raise ConfigError(f"cannot open the Optuna storage {storage!r}: {exc}", key="--storage") from None
    # The search space and the defaults are part of the study: resuming one that was made with
    # other ranges or defaults would mix objectives (Optuna itself fails on changed choices).
    # (``only_with`` enters only where set, so a study made before the key existed still resumes)
    fingerprint = json.dumps({"space": [{k: v for k, v in asdict(sp).items() if k != "only_with" or v is not None}
                                        for sp in space],
                              "defaults": {sp.key: defaults[sp.key] for sp in space}}, sort_keys=True, default=str)
    stored = study.user_attrs.get("search_space")
    if study.trials and stored is not None and stored != fingerprint:
        raise ConfigError(f"the study {study_name!r} in {storage} was made with other search ranges or "
                          "defaults than the current ones; give a new --storage (or --out) to start afresh",
                          key="--storage")
    if stored is None:
        study.set_user_attr("search_space", fingerprint)
    if study.trials:     # resumed: a fresh seed, or the random start-up trials would repeat
        study.sampler = make_sampler(seed + len(study.trials))
    mode = "offline" if offline else "bench"
    if not offline or validate_bench:
        _prebuild_fmus(st, ())
    work = out.parent / f"{out.stem}_runs"
    t0 = time.perf_counter()
    new = 0
    with contextlib_nullable(client) if client is not None else dask_client(workers, scheduler) as cl:
        nw = max(n_workers(cl), 1)
        train = st.names("train")

        def complete() -> int:
            return sum(t.state == optuna.trial.TrialState.COMPLETE for t in study.get_trials(deepcopy=False))
        if complete() == 0:
            study.enqueue_trial({sp.name: _default_value(sp, defaults) for sp in space}, skip_if_exists=True)
        while complete() < trials:
            batch = [study.ask() for _ in range(min(nw, trials - complete()))]
            jobs = []
            for tr in batch:
                table = suggest(tr, defaults, space)
                cases = make_cases(st, [algorithm], params=[{"cueing": {algorithm: table}}], mode=mode,
                                   out_dir=work / f"trial{tr.number:04d}", scenarios=train,
                                   sets=["run.report=false"])          # a trial's run: its score, no report
                jobs.append((tr, [cl.submit(run_case, c, pure=False) for c in cases]))
            for tr, futs in jobs:
                rows = [f.result() for f in futs]
                value, info = _penalised(rows)
                values = [value]
                if multi:
                    msi, msi_info = _penalised_msi(rows)
                    values.append(msi)
                    info.update(msi_info)
                for k, v in info.items():
                    tr.set_user_attr(k, v)
                study.tell(tr, values if multi else value)
                new += 1
                if progress:
                    if multi:
                        print(f"tune {algorithm}: trial {tr.number} score {value:.4f} MSI {values[1]:.3f} % "
                              f"({len(study.best_trials)} on the front; {complete()}/{trials} complete)", flush=True)
                    else:
                        print(f"tune {algorithm}: trial {tr.number} objective {value:.4f} "
                              f"(best {study.best_value:.4f}; {complete()}/{trials} complete)", flush=True)
        front = sorted(study.best_trials, key=lambda t: (t.values[0], t.number)) if multi else None
        best = front[0] if multi else study.best_trial
        best_table = table_from_params(best.params, defaults, space)
        scores = {mode: {"defaults": _score_split(cl, st, algorithm, {}, mode, work / "defaults", progress,
                                                  f"score defaults ({mode})"),
                         "tuned": _score_split(cl, st, algorithm, best_table, mode, work / "best", progress,
                                               f"score best trial ({mode})")}}
        points = []
        if multi:
            for tr in front:
                table = table_from_params(tr.params, defaults, space)
                points.append({"trial": tr.number, "values": list(tr.values), "params": table,
                               "scores": (scores[mode]["tuned"] if tr.number == best.number else
                                          _score_split(cl, st, algorithm, table, mode, work / f"front{tr.number:04d}",
                                                       progress, f"score front trial {tr.number} ({mode})"))})
        if offline and validate_bench:
            scores["bench"] = {"defaults": _score_split(cl, st, algorithm, {}, "bench", work / "bench_defaults",
                                                        progress, "score defaults (bench)"),
                               "tuned": _score_split(cl, st, algorithm, best_table, "bench", work / "bench_best",
                                                     progress, "score best trial (bench)")}
    best_value = best.values[0] if multi else best.value
    header = (f"hil tune {algorithm}: {'the lowest-score Pareto point' if multi else 'best'} of {complete()} trials "
              f"(study {study_name}, {storage}), "
              f"objective {best_value:.4f} = mean train score{' + penalties' if best.user_attrs.get('penalties') else ''}"
              + (f", mean train platform MSI {best.values[1]:.4f} %" if multi else "") + "\n"
              + "\n".join(f"{m}: defaults train {_f(s['defaults']['train'])} heldout {_f(s['defaults']['heldout'])};"
                          f" tuned train {_f(s['tuned']['train'])} heldout {_f(s['tuned']['heldout'])}"
                          for m, s in scores.items()))
    write_tuned(out, algorithm, best_table, header)
    report = {"algorithm": algorithm, "study": study_name, "storage": storage, "suite": st.file, "mode": mode,
              "objectives": list(objectives), "complete_trials": complete(), "new_trials": new, "workers": nw,
              "wall_s": time.perf_counter() - t0, "best_value": best_value, "best_trial": best.number,
              "best_params": best_table, "scores": scores}
    if multi:
        trials_all = [t for t in study.get_trials(deepcopy=False) if t.state == optuna.trial.TrialState.COMPLETE]
        report["front_dir"] = str(write_front(out, algorithm, study_name, points, scores[mode]["defaults"],
                                              [list(t.values) for t in trials_all], mode))
        report["front"] = points
    return report


def write_front(out: Path, algorithm: str, study_name: str, points: Sequence[Mapping[str, Any]],
                defaults: Mapping[str, Any], all_values: Sequence[Sequence[float]], mode: str) -> Path:
    """Write the Pareto front of a score-and-sickness study into ``<out>_pareto/`` (emptied of an
    earlier front's files first): ``trialNNNN.toml`` per point (``[cueing.<algorithm>]``, as
    :func:`write_tuned`), ``front.csv`` (one row per point, lowest train score first: trial, the two
    objectives, train and held-out score and platform MSI, the file; then the defaults' row) and
    ``front.png`` (every complete trial's two objectives, the front joined, the defaults marked).
    Sets each point's ``file``; returns the folder."""
    import csv

    folder = out.parent / f"{out.stem}_pareto"
    folder.mkdir(parents=True, exist_ok=True)
    for old in list(folder.glob("trial*.toml")) + [folder / "front.csv", folder / "front.png"]:
        old.unlink(missing_ok=True)
    for p in points:
        path = folder / f"trial{p['trial']:04d}.toml"
        write_tuned(path, algorithm, p["params"],
                    f"hil tune {algorithm} --objectives score,sickness: Pareto point, trial {p['trial']} of study "
                    f"{study_name}\nobjectives: mean train score {p['values'][0]:.4f}, mean train platform MSI "
                    f"{p['values'][1]:.4f} %")
        p["file"] = str(path)
    cols = ["trial", "objective_score", "objective_msi_pct", "train_score", "heldout_score", "train_msi_pct",
            "heldout_msi_pct", "limit_violations", "file"]
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(cols)

    def row(label, values, sc, file):
        return [label, *(("" if v is None else f"{v:.6g}") for v in values),
                *(("" if sc.get(k) is None else f"{sc[k]:.6g}") for k in
                  ("train", "heldout", "msi_pct_train", "msi_pct_heldout")), sc.get("limit_violations", ""), file]
    for p in points:
        w.writerow(row(p["trial"], p["values"], p["scores"], Path(p["file"]).name))
    w.writerow(row("defaults", (None, None), defaults, ""))
    write_text(folder / "front.csv", buf.getvalue(), what="Pareto front table")
    _plot_front(folder / "front.png", algorithm, points, defaults, all_values, mode)
    return folder


def _plot_front(path: Path, algorithm: str, points, defaults, all_values, mode: str) -> None:
    """The front's PNG (matplotlib's object API, no global backend)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.4), dpi=110)
    FigureCanvasAgg(fig)
    ax = fig.add_subplot(1, 1, 1)
    vals = [v for v in all_values if all(isinstance(x, (int, float)) for x in v)]
    if vals:
        ax.scatter([v[0] for v in vals], [v[1] for v in vals], s=14, color="0.7", label="trials")
    xs = [p["values"][0] for p in points]
    ys = [p["values"][1] for p in points]
    ax.plot(xs, ys, "o-", color="tab:blue", label="Pareto front")
    for p in points:
        ax.annotate(str(p["trial"]), (p["values"][0], p["values"][1]), textcoords="offset points", xytext=(4, 4),
                    fontsize=7)
    if isinstance(defaults.get("train"), (int, float)) and isinstance(defaults.get("msi_pct_train"), (int, float)):
        ax.plot([defaults["train"]], [defaults["msi_pct_train"]], "s", color="tab:red", label="defaults")
    ax.set_xlabel("mean train score (lower is better)")
    ax.set_ylabel("mean train platform MSI, % (lower is better)")
    ax.set_title(f"hil tune {algorithm} --objectives score,sickness ({mode})")
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    tmp = path.with_suffix(".tmp.png")
    fig.savefig(tmp, format="png")
    tmp.replace(path)


def _default_value(sp: SearchParam, defaults: Mapping[str, Any]):
    """The default's value of a search param (the first trial evaluates the untuned defaults,
    clipped into the range)."""
    base = defaults[sp.key]
    v = base if sp.index is None else base[sp.index[0]]
    if sp.choices is not None:
        label = json.dumps(_thaw(v))
        labels = [json.dumps(_thaw(c)) for c in sp.choices]
        return label if label in labels else labels[0]
    return min(max(float(v), sp.low), sp.high)


def _f(v) -> str:
    return "-" if v is None else f"{v:.3f}"
