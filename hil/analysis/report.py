"""The run report: PNG plots and one static ``report.html`` from a run folder.

``write_report(run_dir)`` reads ``run_dir/trace.csv`` (with :func:`hil.analysis.recording.read_trace`,
so the units sidecar ``trace.units.json`` is used when present; a bare CSV with a header row
also works) and ``run_dir/summary.json``, writes ``run_dir/report/*.png`` and
``run_dir/report.html`` (relative image links, no scripts, opens from disk). Missing columns are
listed in the report, never an error; an interrupted (even one-row) trace still gives a report.

Page order: the status line, then the plots (felt signals vehicle vs platform, the motion sickness
incidence of car and platform (the SVC model on the head columns), platform DOF
against limits, leg lengths against stroke, the solve-time histogram, the head signals before
perception, the driver inputs), then every table (run, per-channel metrics, limit violations,
false cues, workspace use, solve time, CAN link, other values) each in a collapsible
``<details>`` section, closed by default.

Trace column names the bench records (SI, axes x forward, y right, z down)
-------------------------------------------------------------------------
=====================================================  ==========================================
column                                                 meaning
=====================================================  ==========================================
``time_s``                                             simulation time (first column)
``felt_vehicle_f_{x,y,z}_mps2``                        felt specific force, vehicle (frame E),
                                                       nonlinear perception model (thesis Figs.
                                                       3.13-3.15)
``felt_platform_f_{x,y,z}_mps2``                       same, platform driver (frame D)
``felt_vehicle_omega_{x,y,z}_radps``                   felt angular velocity, vehicle (Figs.
                                                       3.16-3.18)
``felt_platform_omega_{x,y,z}_radps``                  same, platform driver
``vehicle_f_{x,y,z}_mps2``, ``platform_f_..._mps2``    specific force at the head before
                                                       perception (optional)
``vehicle_omega_{x,y,z}_radps``, ``platform_omega_..`` angular velocity at the head (optional)
``platform_{x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad}``  platform pose (platform FMU / feedback),
                                                       relative to neutral (thesis App. A)
``setpoint_{x_m,y_m,z_m,roll_rad,pitch_rad,yaw_rad}``  pose commanded by the cueing algorithm
``leg{1..6}_len_m``                                    leg lengths (platform FMU / feedback)
``leg{1..6}_len_cmd_m``                                leg lengths sent over CAN
``cueing_solve_ms`` (``timing.csv``)                  cueing step wall time (MPC solve), ms
``steering_wheel_angle_rad``, ``throttle``, ``brake``  driver inputs to the vehicle FMU
``speed_mps``                                          vehicle speed
=====================================================  ==========================================

Limits drawn on the DOF and leg plots come from ``summary.json["limits"]`` when present
(``{"pos_min": [6], "pos_max": [6], "len_min_m": .., "len_max_m": ..}``, SI), else from the
platform geometry file named in ``summary.json["config"]["platform"]["geometry"]``; with neither
(or an unreadable file) none are drawn. The page says which (never another platform's limits).

``summary.json`` keys shown (all optional): ``status``, ``reason``, ``scenario``, ``cueing``,
``config_hash``, ``versions``; ``metrics.channels`` = {channel: {rms, nrms, correlation,
delay_s, ...}} as a table; ``metrics.limit_violations``, ``metrics.false_cues``,
``metrics.workspace_use``, ``metrics.solve_time_ms`` (p50/p99/max), ``can`` (frame counters,
bus load), ``node_state``; every other key appears flattened in a last table.
"""

from __future__ import annotations

import html
import json
import math
from pathlib import Path
from typing import Any, Mapping

import numpy as np

from hil.config.files import MAX_CSV_BYTES, read_text, write_text
from hil import trace_schema
from hil.errors import ConfigError, HilError
from hil.signals import AXES, LEG_LEN


def _plots(pairs, force_title: str, rate_title: str) -> tuple:
    """(file stem, title, vehicle column, platform column, unit label) of each channel of ``pairs``."""
    return tuple((stem, f"{force_title if k < 3 else rate_title} {AXES[k % 3]}", v, p, "m/s²" if k < 3 else "deg/s")
                 for k, (stem, v, p) in enumerate(pairs))


#: Felt-signal plots: (file stem, title, vehicle column, platform column, unit label).
FELT_PLOTS = _plots(trace_schema.FELT_PAIRS, "Felt specific force", "Felt angular velocity")
HEAD_PLOTS = _plots(trace_schema.HEAD_PAIRS, "Specific force at the head", "Angular velocity at the head")
LEG_COLUMNS = LEG_LEN
LEG_CMD_COLUMNS = trace_schema.LEG_CMD
DRIVER_COLUMNS = trace_schema.DRIVER + trace_schema.VEHICLE_STATE[:1]


class ReportError(HilError):
    """A run folder cannot be reported on (no trace, unreadable trace); the message names the file."""


# ----------------------------------------------------------------------------------------- input

def _solve_times(run_dir: Path, cols: dict) -> np.ndarray | None:
    """The cueing solve times, ms: ``timing.csv`` of the run (a trace of an older run may carry
    them as its ``cueing_solve_ms`` column); None if neither has them."""
    timing = run_dir / "timing.csv"
    if timing.is_file():
        try:
            rows = read_text(timing, what="timing CSV", max_bytes=MAX_CSV_BYTES).splitlines()[1:]
            data = np.array([[float(x) for x in r.split(",")] for r in rows if r.strip()]).reshape(-1, 2)
        except (ConfigError, ValueError) as exc:
            raise ReportError(f"{timing}: cannot read the cueing timings: {exc}") from None
        return data[:, 1]
    return cols.get("cueing_solve_ms")


def _read_trace(path: Path) -> tuple[list[str], np.ndarray]:
    mf4 = path.with_suffix(".mf4")
    if not path.exists() and mf4.exists():       # [run] trace_format = "mf4"
        from hil.analysis.mdf import read_trace_mf4
        try:
            names, _units, data = read_trace_mf4(mf4)
        except HilError as exc:
            raise ReportError(str(exc)) from None
        return list(names), data
    try:
        from hil.analysis.recording import read_trace
    except ImportError:  # pragma: no cover - recording is part of hil
        read_trace = None
    sidecar = path.with_name(path.stem + ".units.json")
    if read_trace is not None and sidecar.exists():
        try:
            names, _units, data = read_trace(path)
            return names, data
        except HilError as exc:
            raise ReportError(str(exc)) from None
    try:
        lines = [ln for ln in read_text(path, what="CSV trace", max_bytes=MAX_CSV_BYTES).splitlines() if ln.strip()]
    except ConfigError as exc:
        raise ReportError(str(exc)) from None
    if not lines:
        raise ReportError(f"{path}: empty trace, expected a header row starting with {trace_schema.TIME!r}")
    names = [n.strip() for n in lines[0].split(",")]
    if names[0] != trace_schema.TIME:
        raise ReportError(f"{path}: line 1: expected the first column {trace_schema.TIME!r}, found {names[0]!r}")
    rows = []
    for i, ln in enumerate(lines[1:], start=2):
        fields = ln.split(",")
        if len(fields) != len(names):  # a torn last line of an interrupted run: stop there
            break
        try:
            rows.append([float(f) for f in fields])
        except ValueError:
            raise ReportError(f"{path}: line {i}: expected numbers, found {ln[:60]!r}") from None
    return names, np.array(rows, dtype=float).reshape(len(rows), len(names))


def _read_summary(path: Path) -> dict[str, Any]:
    if not path.exists():
        return {}
    try:
        data = json.loads(read_text(path, what="JSON file"))
    except (ConfigError, json.JSONDecodeError, RecursionError) as exc:
        return {"summary_error": f"{path.name}: {exc}"}
    return data if isinstance(data, dict) else {"summary_error": f"{path.name}: not a JSON object"}


def _limits(summary: Mapping[str, Any]) -> tuple[dict[str, Any], str]:
    """The limits drawn on the DOF and leg plots and where they came from (shown on the page).

    ``summary.json["limits"]`` (what the run itself used), else the geometry file the run's
    config names (``config.platform.geometry``, relative to the repository). No other platform
    is ever put in their place: without either, or when that file cannot be read, no limits are
    drawn and the page says why."""
    lim = summary.get("limits")
    if isinstance(lim, Mapping) and "pos_min" in lim:
        return dict(lim), "the run's summary.json (limits)"
    geo = ((summary.get("config") or {}).get("platform") or {}).get("geometry")
    if not geo:
        return {}, "none drawn: summary.json has neither limits nor config.platform.geometry"
    from hil import REPO_ROOT
    from hil.errors import ConfigError
    from hil.platform.kinematics import load_platform
    path = Path(geo) if Path(geo).is_absolute() else REPO_ROOT / geo
    try:
        cfg = load_platform(path)
    except ConfigError as exc:
        return {}, f"none drawn: the run's platform geometry cannot be read ({exc})"
    return ({"pos_min": list(cfg.pos_min), "pos_max": list(cfg.pos_max), "len_min_m": cfg.len_min_m,
             "len_max_m": cfg.len_max_m, "neutral_leg_len_m": list(cfg.neutral_leg_len_m)},
            f"{path} (summary.json config.platform.geometry)")


# ----------------------------------------------------------------------------------------- plots

def _figure(nrows: int = 1, height: float = 3.0):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, axes = plt.subplots(nrows, 1, figsize=(9.0, height * nrows), sharex=True, squeeze=False)
    return plt, fig, axes[:, 0]


#: Fixed margins of every plot, inches: room for a title, the y tick labels and label, the x tick
#: labels and label, and between stacked axes (their inner x tick labels are hidden). A layout
#: engine (``tight_layout``) measured every text of a figure twice and was half the report's time.
_MARGIN_IN = {"top": 0.4, "bottom": 0.55, "left": 0.95, "right": 0.2, "gap": 0.12}


def _save(plt, fig, out: Path) -> None:
    w, h = fig.get_size_inches()
    m = _MARGIN_IN
    n = len(fig.axes)
    ax_h = (h - m["top"] - m["bottom"] - m["gap"] * (n - 1)) / n
    fig.subplots_adjust(left=m["left"] / w, right=1.0 - m["right"] / w, top=1.0 - m["top"] / h,
                        bottom=m["bottom"] / h, hspace=m["gap"] / ax_h)
    fig.savefig(out, dpi=80)
    plt.close(fig)


def _deg(unit: str, y: np.ndarray) -> np.ndarray:
    return np.degrees(y) if unit.startswith("deg") else y


def _pair_plot(out: Path, t: np.ndarray, title: str, veh: np.ndarray | None, plat: np.ndarray | None,
               unit: str) -> None:
    plt, fig, (ax,) = _figure(1, 3.0)
    if veh is not None:
        ax.plot(t, _deg(unit, veh), color="k", lw=1.2, label="vehicle")
    if plat is not None:
        ax.plot(t, _deg(unit, plat), color="tab:red", lw=1.0, ls="--", label="platform")
    ax.set_title(title)
    ax.set_ylabel(unit)
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    _save(plt, fig, out)


def _dof_plot(out: Path, t: np.ndarray, cols: Mapping[str, np.ndarray], limits: Mapping[str, Any]) -> list[str]:
    plt, fig, axes = _figure(6, 1.7)
    drawn = []
    for i, (ax, dof) in enumerate(zip(axes, trace_schema.DOF)):
        is_angle = dof.endswith("_rad")
        conv = np.degrees if is_angle else (lambda v: v)
        for col, style in ((trace_schema.PLATFORM_POSE[i], dict(color="tab:blue", lw=1.1, label="platform")),
                           (trace_schema.SETPOINT[i], dict(color="tab:orange", lw=0.9, ls="--", label="setpoint"))):
            if col in cols:
                ax.plot(t, conv(cols[col]), **style)
                drawn.append(col)
        if "pos_min" in limits:
            for v in (limits["pos_min"][i], limits["pos_max"][i]):
                ax.axhline(conv(float(v)), color="tab:red", lw=0.8, ls=":")
        ax.set_ylabel(dof.replace("_rad", " (deg)").replace("_m", " (m)"))
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Platform DOF against the envelope (red dotted)")
    axes[0].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time (s)")
    _save(plt, fig, out)
    return drawn


def _leg_plot(out: Path, t: np.ndarray, cols: Mapping[str, np.ndarray], limits: Mapping[str, Any]) -> None:
    plt, fig, (ax,) = _figure(1, 3.5)
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:cyan")
    for i, c in enumerate(colours):
        if LEG_COLUMNS[i] in cols:
            ax.plot(t, cols[LEG_COLUMNS[i]], color=c, lw=1.0, label=f"leg {i + 1}")
        if LEG_CMD_COLUMNS[i] in cols:
            ax.plot(t, cols[LEG_CMD_COLUMNS[i]], color=c, lw=0.8, ls="--")
    if "len_min_m" in limits:
        for v in (limits["len_min_m"], limits["len_max_m"]):
            ax.axhline(float(v), color="tab:red", lw=0.8, ls=":")
    ax.set_title("Leg lengths (solid: measured, dashed: commanded) against the stroke (red dotted)")
    ax.set_ylabel("m")
    ax.set_xlabel("time (s)")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    _save(plt, fig, out)


def _actuator_plot(out: Path, t: np.ndarray, cols: Mapping[str, np.ndarray], force_limit_N: float | None) -> None:
    """Leg forces against the peak force (±, red dotted) and, when the trace has it, the drives'
    total electrical power (a remote platform's trace has the leg forces alone)."""
    power = trace_schema.POWER_TOTAL[0] in cols
    plt, fig, axes = _figure(2 if power else 1, 3.4)
    ax = axes[0]
    colours = ("tab:blue", "tab:orange", "tab:green", "tab:purple", "tab:brown", "tab:cyan")
    for i, c in enumerate(colours):
        ax.plot(t, cols[trace_schema.LEG_FORCE[i]] / 1e3, color=c, lw=1.0, label=f"leg {i + 1}")
    if force_limit_N:
        for v in (-force_limit_N, force_limit_N):
            ax.axhline(v / 1e3, color="tab:red", lw=0.8, ls=":")
    ax.set_title("Leg forces (compression positive) against the peak force (red dotted)")
    ax.set_ylabel("kN")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right", fontsize=7, ncol=3)
    if not power:
        ax.set_xlabel("time (s)")
        _save(plt, fig, out)
        return
    axp = axes[1]
    axp.plot(t, cols[trace_schema.POWER_TOTAL[0]], color="k", lw=1.0)
    axp.axhline(0.0, color="0.5", lw=0.6)
    axp.set_title("Electrical power of the six drives (motoring positive, regenerating negative)")
    axp.set_ylabel("W")
    axp.set_xlabel("time (s)")
    axp.grid(True, alpha=0.3)
    _save(plt, fig, out)


def _solve_plot(out: Path, solve_ms: np.ndarray) -> dict[str, float]:
    v = solve_ms[np.isfinite(solve_ms)]
    stats = {"n": int(v.size)}
    if v.size:
        stats.update(p50=float(np.percentile(v, 50)), p99=float(np.percentile(v, 99)), max=float(v.max()))
    plt, fig, (ax,) = _figure(1, 3.0)
    if v.size:
        ax.hist(v, bins=min(60, max(5, int(math.sqrt(v.size)))), color="tab:blue")
        for k, ls in (("p50", "--"), ("p99", ":")):
            ax.axvline(stats[k], color="k", ls=ls, lw=0.9, label=f"{k} {stats[k]:.3g} ms")
        ax.legend(fontsize=8)
    ax.set_title("Cueing solve time per step")
    ax.set_xlabel("ms")
    ax.set_ylabel("steps")
    _save(plt, fig, out)
    return stats


def _driver_plot(out: Path, t: np.ndarray, cols: Mapping[str, np.ndarray]) -> None:
    present = [c for c in DRIVER_COLUMNS if c in cols]
    plt, fig, axes = _figure(len(present), 1.8)
    for ax, c in zip(axes, present):
        y = np.degrees(cols[c]) if c.endswith("_rad") else cols[c]
        ax.plot(t, y, color="k", lw=1.0)
        ax.set_ylabel(c.replace("_rad", " (deg)"), fontsize=8)
        ax.grid(True, alpha=0.3)
    axes[0].set_title("Driver inputs and vehicle speed")
    axes[-1].set_xlabel("time (s)")
    _save(plt, fig, out)


# ------------------------------------------------------------------------------------------ html

def _fmt(v: Any) -> str:
    if isinstance(v, float):
        return "nan" if not math.isfinite(v) else f"{v:.4g}"
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_fmt(x) for x in v) + "]"
    return html.escape(str(v))


def _flatten(d: Mapping[str, Any], prefix: str = "") -> list[tuple[str, Any]]:
    out = []
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        if isinstance(v, Mapping) and v:
            out.extend(_flatten(v, key))
        else:
            out.append((key, v))
    return out


def _kv_table(title: str, items: list[tuple[str, Any]]) -> str:
    if not items:
        return ""
    rows = "".join(f"<tr><td>{html.escape(k)}</td><td>{_fmt(v)}</td></tr>" for k, v in items)
    return _section(title, f"<table>{rows}</table>")


def _section(title: str, body: str, open_: bool = False) -> str:
    """A collapsible section (``<details>``) with ``title`` as its heading."""
    return (f"<details class='tables'{' open' if open_ else ''}><summary>{html.escape(title)}</summary>\n"
            f"{body}\n</details>\n")


def _channel_table(channels: Mapping[str, Any]) -> str:
    if not isinstance(channels, Mapping) or not channels:
        return ""
    keys: list[str] = []
    for m in channels.values():
        if isinstance(m, Mapping):
            keys += [k for k in m if k not in keys]
    head = "".join(f"<th>{html.escape(k)}</th>" for k in keys)
    body = ""
    for name, m in channels.items():
        m = m if isinstance(m, Mapping) else {"value": m}
        body += f"<tr><td>{html.escape(str(name))}</td>" + "".join(
            f"<td>{_fmt(m.get(k, ''))}</td>" for k in keys) + "</tr>"
    return _section("Per-channel metrics (felt signals)", f"<table><tr><th>channel</th>{head}</tr>{body}</table>")


#: The live UDP source's counters (``summary.json`` ``udp``, docs/live-source.md) in the report's
#: groups: (group, where, counters). A counter the summary has beyond these is listed under
#: "other", so none is hidden.
UDP_GROUPS = (
    ("received", "receiver", ("datagrams", "decoded")),
    ("received", "stream", ("accepted",)),
    ("dropped: malformed", "receiver", ("truncated", "oversized", "bad_magic", "bad_version", "malformed")),
    ("dropped: CRC", "receiver", ("bad_crc",)),
    ("dropped: foreign sender", "receiver", ("foreign_sender",)),
    ("dropped: before the run", "receiver", ("discarded_before_start",)),
    ("dropped: order", "stream", ("duplicate", "reordered", "stale_stamp")),
    ("dropped: implausible", "stream", ("implausible_nonfinite", "implausible_range", "implausible_spike")),
    ("gaps", "stream", ("lost", "held_periods", "decay_periods", "resyncs")),
    ("pauses", "stream", ("pauses", "paused_packets")),
    ("stops and parks", "stream", ("stops", "neutral_blends", "resumes", "parks")),
    ("kernel and reads", "receiver", ("kernel_drops", "read_capped_ticks")),
)


def _udp_table(udp: Mapping[str, Any]) -> str:
    """The live source's section: where it listened and every counter of ``summary.json`` ``udp``
    by group (:data:`UDP_GROUPS`), nonzero drops and losses in bold. Only a live run's summary has
    ``udp``."""
    tables = {w: udp.get(w) if isinstance(udp.get(w), Mapping) else {} for w in ("receiver", "stream")}
    listed: set[tuple[str, str]] = set()
    rows: dict[str, list[str]] = {}
    for group, where, names in UDP_GROUPS:
        cells = rows.setdefault(group, [])
        for n in names:
            if n in tables[where]:
                listed.add((where, n))
                v = tables[where][n]
                bad = ((group.startswith("dropped") or n in ("lost", "kernel_drops"))
                       and isinstance(v, (int, float)) and v > 0)
                cells.append(f"{html.escape(n)} <b>{_fmt(v)}</b>" if bad else f"{html.escape(n)} {_fmt(v)}")
    rows["other"] = [f"{html.escape(w)}.{html.escape(str(n))} {_fmt(v)}" for w, t in tables.items()
                     for n, v in t.items() if (w, n) not in listed]
    where = (f"format {_fmt(udp.get('format', '?'))}, {_fmt(udp.get('address', '?'))}:{_fmt(udp.get('port', '?'))}"
             + (f", recording {_fmt(udp['recording'])}" if udp.get("recording") else ""))
    body = "".join(f"<tr><td>{html.escape(g)}</td><td>{', '.join(c)}</td></tr>" for g, c in rows.items() if c)
    return _section("Live UDP source (docs/live-source.md)",
                    f"<table><tr><th>events</th><th>counts</th></tr><tr><td>source</td><td>{where}</td></tr>"
                    f"{body}</table>")


_CSS = ("body{font-family:sans-serif;max-width:980px;margin:1em auto;color:#222}"
        "table{border-collapse:collapse;margin-bottom:1em}td,th{border:1px solid #bbb;padding:2px 8px;"
        "font-size:13px;text-align:left}th{background:#eee}img{max-width:100%;border:1px solid #ddd}"
        ".bad{color:#b00;font-weight:bold}.ok{color:#070;font-weight:bold}"
        "details.tables{margin:.4em 0}details.tables>summary{font-size:1.2em;font-weight:bold;cursor:pointer}")


def write_report(run_dir: str | Path) -> Path:
    """Write ``run_dir/report.html`` and ``run_dir/report/*.png``; returns the HTML path.

    Raises :class:`ReportError` when the trace (``run_dir/trace.csv``, else ``trace.mf4``) is
    missing or unreadable (a missing ``summary.json`` is reported on the page, not raised).
    """
    run_dir = Path(run_dir)
    trace = run_dir / "trace.csv"
    if not trace.exists() and not trace.with_suffix(".mf4").exists():
        raise ReportError(f"{trace}: no trace in the run folder (no trace.csv or trace.mf4)")
    names, data = _read_trace(trace)
    summary = _read_summary(run_dir / "summary.json")
    cols = {n: data[:, i] for i, n in enumerate(names)}
    t = cols[trace_schema.TIME]
    img_dir = run_dir / "report"
    img_dir.mkdir(parents=True, exist_ok=True)
    images: list[tuple[str, str]] = []
    missing: list[str] = []
    limits, limits_source = _limits(summary)

    # Plots in the order a reader wants them: felt signals, platform DOF and legs, solve times,
    # then the head signals before perception and the driver inputs.
    def pairs(group, report_missing: bool) -> None:
        nonlocal missing
        for stem, title, vcol, pcol, unit in group:
            veh, plat = cols.get(vcol), cols.get(pcol)
            if report_missing:
                missing += [c for c in (vcol, pcol) if c not in cols]
            if veh is None and plat is None:
                continue
            _pair_plot(img_dir / f"{stem}.png", t, title, veh, plat, unit)
            images.append((f"report/{stem}.png", title))

    pairs(FELT_PLOTS, True)
    from hil.analysis.sickness import run_msi
    msi = run_msi(cols, summary)
    if msi is not None:
        _pair_plot(img_dir / "sickness.png", t, "Motion sickness incidence, SVC model (docs/metrics.md)", *msi, "MSI (%)")
        images.append(("report/sickness.png", "Motion sickness incidence over time, car vs platform"))
    dof_cols = trace_schema.PLATFORM_POSE + trace_schema.SETPOINT
    missing += [c for c in dof_cols[:6] if c not in cols]
    if any(c in cols for c in dof_cols):
        _dof_plot(img_dir / "platform_dof.png", t, cols, limits)
        images.append(("report/platform_dof.png", "Platform DOF against limits"))
    missing += [c for c in LEG_COLUMNS if c not in cols]
    if any(c in cols for c in LEG_COLUMNS + LEG_CMD_COLUMNS):
        _leg_plot(img_dir / "leg_lengths.png", t, cols, limits)
        images.append(("report/leg_lengths.png", "Leg lengths against stroke"))
    metrics = summary.get("metrics") if isinstance(summary.get("metrics"), Mapping) else {}
    actuators = metrics.get("actuators") if isinstance(metrics.get("actuators"), Mapping) else {}
    actuators_absent = None
    if trace_schema.has_actuators(names):
        _actuator_plot(img_dir / "actuators.png", t, cols, actuators.get("force_limit_N"))
        images.append(("report/actuators.png", "Leg forces against their limit, drive power"))
    elif trace_schema.has_leg_forces(names):      # a remote platform's, heard in its LegForce frames
        _actuator_plot(img_dir / "actuators.png", t, cols, actuators.get("force_limit_N"))
        images.append(("report/actuators.png", "Leg forces against their limit (heard in the LegForce frames)"))
    else:
        actuators_absent = str(actuators.get("absent") or "the trace has no actuator columns")
    solve_stats: dict[str, float] = {}
    solve = _solve_times(run_dir, cols)
    if solve is not None:
        solve_stats = _solve_plot(img_dir / "solve_time.png", solve)
        images.append(("report/solve_time.png", "Cueing solve-time histogram"))
    else:
        missing.append("cueing_solve_ms")
    pairs(HEAD_PLOTS, False)
    if any(c in cols for c in DRIVER_COLUMNS):
        _driver_plot(img_dir / "driver.png", t, cols)
        images.append(("report/driver.png", "Driver inputs"))

    status = str(summary.get("status", "unknown"))
    css_class = "ok" if status == "completed" else "bad"
    parts = [f"<!DOCTYPE html>\n<html><head><meta charset='utf-8'><title>hil run {html.escape(run_dir.name)}"
             f"</title><style>{_CSS}</style></head><body>",
             f"<h1>hil run: {html.escape(run_dir.name)}</h1>",
             f"<p>Status: <span class='{css_class}'>{html.escape(status)}</span>"
             + (f" — {html.escape(str(summary['reason']))}" if summary.get("reason") else "") + "</p>",
             f"<p>Trace: {data.shape[0]} rows, {len(names)} columns, t = "
             + (f"{t[0]:.3f} … {t[-1]:.3f} s" if t.size else "(no rows)") + "</p>"]
    for src, title in images:
        parts.append(f"<h2>{html.escape(title)}</h2>\n<img src='{src}' alt='{html.escape(title)}'>")
    if actuators_absent is not None:
        parts.append(f"<h2>Leg forces</h2>\n<p>Absent: {html.escape(actuators_absent)}</p>")
    parts.append(f"<p>Limits on the plots: {html.escape(limits_source)}</p>")
    if missing:
        parts.append("<h2>Missing trace columns</h2><p>" + ", ".join(html.escape(c) for c in missing) + "</p>")
    parts.append("<h2>Tables</h2>")
    head = [(k, summary[k]) for k in ("scenario", "cueing", "config_hash", "sim_time_s", "wall_time_s",
                                      "realtime_factor", "node_state") if k in summary]
    parts.append(_kv_table("Run", head))
    if "score" in metrics:
        rows = [("score (weighted mean, lower is better; docs/metrics.md)", metrics["score"])]
        rows += [(f"score {c}", v) for c, v in (metrics.get("score_channels") or {}).items()]
        parts.append(_kv_table("Score", rows))
    if isinstance(metrics.get("false_cue_s"), Mapping):
        parts.append(_kv_table("False cues (s)", list(metrics["false_cue_s"].items())))
    parts.append(_channel_table(metrics.get("channels", {})))
    for key, title in (("limit_violations", "Limit violations (must be 0)"), ("false_cues", "False cues"),
                       ("workspace_use", "Workspace use (fraction of each limit)"),
                       ("actuators", "Actuators (docs/metrics.md)"),
                       ("solve_time_ms", "Solve time (ms)")):
        if key in metrics:
            v = metrics[key]
            parts.append(_kv_table(title, _flatten(v) if isinstance(v, Mapping) else [(key, v)]))
    if solve_stats and "solve_time_ms" not in metrics:
        parts.append(_kv_table("Solve time from the trace (ms)", list(solve_stats.items())))
    if isinstance(summary.get("can"), Mapping):
        parts.append(_kv_table("CAN link", _flatten(summary["can"])))
    if isinstance(summary.get("udp"), Mapping):
        parts.append(_udp_table(summary["udp"]))
    if isinstance(summary.get("sickness"), Mapping):
        parts.append(_kv_table("Motion sickness (SVC model; MISC is an estimate, docs/metrics.md)", _flatten(summary["sickness"])))
    shown = {"status", "reason", "metrics", "sickness", "can", "scenario", "cueing", "config_hash", "sim_time_s",
             "wall_time_s", "realtime_factor", "node_state", "udp"}
    rest = {k: v for k, v in summary.items() if k not in shown}
    rest_metrics = {k: v for k, v in metrics.items()
                    if k not in ("channels", "limit_violations", "false_cues", "workspace_use", "actuators",
                                 "solve_time_ms")}
    parts.append(_kv_table("Other summary values", _flatten(rest) + _flatten(rest_metrics, "metrics")))
    if not summary:
        parts.append("<p class='bad'>summary.json missing: no metrics.</p>")
    parts.append("</body></html>\n")
    out = run_dir / "report.html"
    write_text(out, "\n".join(p for p in parts if p), what="report")
    return out
