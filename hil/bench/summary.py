"""The summary writer: ``summary.json`` and ``timing.csv`` of a run, from what the parts counted.

``summary.json`` (every key documented in the README's "What a run writes"): status and reason,
sim/wall time and real-time factor, ``metrics`` (:func:`hil.analysis.evaluation.compute_metrics`
on the recorded trace), ``sickness`` (the SVC motion-sickness model on the trace's head motion:
:func:`trace_sickness`), ``cueing`` (solve times, status counts, deadline misses), ``link`` (CAN
counters, bus load, ``leg_force``: what the bench heard in the LegForce frames),
``platform_node`` (with ``forces``: the node's force supervision), ``fmu_retries``, ``safe_stop``,
``faults``, ``master`` (block costs, clock), ``realtime`` (deadline misses and jitter in real-time mode), ``limits``,
the scenario, config hash and versions.

``timing.csv``: one row per cueing step, ``time_s`` and ``cueing_solve_ms`` (wall clock; not in
the trace, which stays byte-identical between identical runs).
"""

from __future__ import annotations

import json
import math
import platform as _platform
from pathlib import Path
from typing import Any

import numpy as np

import hil
from hil.errors import HilError
from hil.config.files import write_text
from hil.signals import LEG_LEN

_VERSION_PACKAGES = ("numpy", "scipy", "fmpy", "piqp", "python-can", "cantools")


def versions() -> dict[str, str]:
    """Versions of hil, Python and the packages a run depends on."""
    from importlib import metadata
    out = {"hil": hil.__version__, "python": _platform.python_version()}
    for pkg in _VERSION_PACKAGES:
        try:
            out[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "missing"
    return out


def json_safe(obj: Any) -> Any:
    """Plain JSON values (NaN/inf -> None; numpy scalars/arrays -> Python)."""
    if isinstance(obj, dict):
        return {str(k): json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def toml_safe(d: Any) -> Any:
    """TOML has no null: drop None values."""
    if isinstance(d, dict):
        return {k: toml_safe(v) for k, v in d.items() if v is not None}
    if isinstance(d, (list, tuple)):
        return [toml_safe(v) for v in d]
    return d


def write_json(path: Path, summary: dict) -> None:
    """``summary.json``; a write that fails (disk full) is an :class:`~hil.errors.OutputError` naming it."""
    write_text(path, json.dumps(json_safe(summary), indent=2) + "\n", what="run summary")


def write_timing(path: Path, times_s: list[float], solve_ms: list[float]) -> None:
    """``timing.csv``: the wall time of every cueing step (a failed write names the file)."""
    write_text(path, "time_s,cueing_solve_ms\n" + "".join(f"{t!r},{v!r}\n" for t, v in zip(times_s, solve_ms)),
               what="timing CSV")


def trace_metrics(names: list[str], data: np.ndarray, platform_cfg, solve_ms: list[float],
                  statuses: dict[str, int], score_weights: dict[str, float] | None = None,
                  actuators_absent: str | None = None) -> dict[str, Any]:
    """The ``metrics`` entry from the recorded trace columns (see :mod:`hil.bench.trace`).

    ``metrics.actuators``: :func:`hil.analysis.evaluation.actuator_metrics` when the trace has the
    platform's drives (the force limit from the platform file's ``[actuator]``,
    :attr:`~hil.platform.dynamics.ActuatorConfig.force_peak_N`); on the rows with leg forces of
    a trace that has only those (a remote platform's, ``source`` ``"LegForce frames"``), the force
    metrics alone, the drives' None and ``drives_absent`` the bench's reason; else ``{"absent":
    reason}`` (``actuators_absent``, the bench's reason).
    """
    from hil import trace_schema
    from hil.analysis.evaluation import actuator_metrics, compute_metrics

    if data.shape[0] < 3:
        return {}
    col = {n: data[:, k] for k, n in enumerate(names)}

    def stack(group) -> np.ndarray:
        return np.column_stack([col[n] for n in group])

    felt = {"vehicle_f": stack(trace_schema.FELT_VEHICLE[:3]), "vehicle_omega": stack(trace_schema.FELT_VEHICLE[3:]),
            "platform_f": stack(trace_schema.FELT_PLATFORM[:3]), "platform_omega": stack(trace_schema.FELT_PLATFORM[3:])}
    status_list = [status for status, n in statuses.items() for _ in range(n)]
    try:
        metrics = compute_metrics(
            col[trace_schema.TIME], stack(trace_schema.VEHICLE_HEAD[:3]), stack(trace_schema.VEHICLE_HEAD[3:]),
            stack(trace_schema.PLATFORM_HEAD[:3]), stack(trace_schema.PLATFORM_HEAD[3:]),
            stack(trace_schema.PLATFORM_POSE), rates=stack(trace_schema.PLATFORM_RATE),
            platform_cfg=platform_cfg, legs_m=stack(LEG_LEN),
            solve_time_s=[x / 1e3 for x in solve_ms], statuses=status_list, felt=felt,
            score_weights=score_weights)
        actuator = getattr(platform_cfg, "actuator", None)
        limit = actuator.force_peak_N if actuator is not None else None
        if trace_schema.has_actuators(names):
            metrics["actuators"] = actuator_metrics(
                col[trace_schema.TIME], stack(trace_schema.LEG_FORCE), col[trace_schema.POWER_TOTAL[0]],
                stack(trace_schema.THERMAL_LOAD), stack(trace_schema.SATURATED), limit)
        elif trace_schema.has_leg_forces(names):      # a remote platform's, heard in its LegForce frames
            forces = stack(trace_schema.LEG_FORCE)
            heard = np.all(np.isfinite(forces), axis=1)
            if np.count_nonzero(heard) < 2:
                metrics["actuators"] = {"absent": "no LegForce pair heard (the remote platform reports no leg forces)"}
            else:
                metrics["actuators"] = {**actuator_metrics(col[trace_schema.TIME][heard], forces[heard], None, None,
                                                           None, limit),
                                        "source": "LegForce frames", "drives_absent": actuators_absent}
        else:
            metrics["actuators"] = {"absent": actuators_absent or "the trace has no actuator columns"}
        return metrics
    except HilError as exc:
        return {"error": str(exc)}


def trace_sickness(names: list[str], data: np.ndarray, params=None) -> dict[str, Any]:
    """The ``sickness`` entry from the recorded trace's head columns (vehicle and platform
    specific force and angular velocity, at the trace's period): the post-pass of
    :mod:`hil.analysis.sickness` (``params``: ``[metrics.sickness]``, default IN1). Empty for a
    trace of fewer than 3 rows; ``{"error": reason}`` when the model refuses the data."""
    from hil.analysis.sickness import sickness_metrics, trace_sickness_series
    from hil.config.bench import SicknessParams

    params = params or SicknessParams()
    try:
        series = trace_sickness_series({n: data[:, k] for k, n in enumerate(names)}, params)
    except HilError as exc:
        return {"error": str(exc)}
    return {} if series is None else sickness_metrics(series, params)


def solve_summary(solve_ms: list[float]) -> dict[str, float]:
    solve = np.asarray(solve_ms) if solve_ms else np.zeros(1)
    return {"p50": float(np.percentile(solve, 50)), "p99": float(np.percentile(solve, 99)), "max": float(solve.max())}


def link_summary(cfg, bench_link: dict, node_link: dict, node: dict) -> dict[str, Any]:
    """The ``link`` entry: both endpoints' counters (bench setpoints/commands + node status/feedback)."""
    return {"interface": cfg.link.interface, "bitrate": cfg.link.bitrate,
            "setpoint_rate_hz": cfg.link.setpoint_rate_hz,
            "frames_sent": bench_link["frames_sent"] + node_link["frames_sent"],
            "frames_received": bench_link["frames_received"] + node_link["frames_received"],
            "frames_rejected": node["frames_rejected_total"],
            "send_errors": bench_link["send_errors"] + node_link["send_errors"],
            # the bench endpoint counts every frame on the bus once (sent or received)
            "bus_load": bench_link["bus_load"],
            "bench": bench_link, "node": node_link}


def plan_summary(source, cue, delay_ticks: int, dt_s: float) -> dict[str, Any]:
    """The plan keys of the ``cueing`` entry: where the cueing ran, the plan delay, late plans."""
    out = {"process": source.process, "plan_delay_s": delay_ticks * dt_s, "late_plans": cue.late_plans,
           "late_plans_max_in_row": cue.max_late_in_row}
    if cue.worker_failure is not None:
        out["worker_failure"] = cue.worker_failure
    info = getattr(source, "process_info", None)
    if info is not None:
        out["worker"] = {"pid": source.pid, **info}
    return out


def realtime_summary(master: dict, cueing: dict | None = None) -> dict[str, Any]:
    """The ``realtime`` entry: deadline misses and their causes, tick jitter, late plans, and the
    real-time treatment the OS granted (``process``: the loop's; ``cueing.worker``: the worker's)."""
    clock = master["clock"]
    cueing = cueing or {}
    return {"deadline_misses": clock["overruns"], "policy": clock["policy"],
            "overrun_causes": clock.get("overrun_causes", {}), "overrun_blocks": clock.get("overrun_blocks", {}),
            "late_plans": cueing.get("late_plans", 0), "cueing_process": cueing.get("process"),
            "jitter_p50_us": clock["jitter_p50_us"], "jitter_p99_us": clock["jitter_p99_us"],
            "jitter_p999_us": clock.get("jitter_p999_us"), "jitter_max_us": clock["jitter_max_us"],
            "process": clock.get("process", {}), "vm_steal_s": clock.get("steal_s", {})}
