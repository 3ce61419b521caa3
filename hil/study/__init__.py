"""Studies over many runs: the scenario suite (:mod:`hil.study.suite`), parameter tuning with
Optuna (:mod:`hil.study.tune`), both on a Dask cluster (:mod:`hil.study.cluster`).

Sits above :mod:`hil.bench` (each suite row is one ``run_bench``) and below :mod:`hil.cli`.
"""
