"""One bench run: build the parts, wire the graph, run it, write the run folder.

Where a vehicle's motion becomes a platform setpoint (the blocks of :mod:`hil.bench.blocks`, in
data-flow order within one 1 ms tick)::

    driver -> vehicle FMU -> cueing -> link_tx (IK, DBC frames) -> CAN bus -> node -> platform FMU
    (telemetry replaces driver and vehicle; a remote platform replaces node and platform FMU)

The parts: :mod:`~hil.bench.builder` (config -> parts and graph), :mod:`~hil.bench.blocks` (one
job each), :mod:`~hil.bench.supervisor` (FMU retry, safe stop), :mod:`~hil.bench.manipulators`
(fault injection wrapping the parts), :mod:`~hil.bench.trace` (trace layout, felt signals) and
:mod:`~hil.bench.summary` (summary.json, timing.csv).
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from hil import trace_schema
from hil.analysis.recording import TraceRecorder
from hil.bench import summary as run_summary
from hil.bench.builder import Parts, build, graph
from hil.bench.builder import fmu_file, open_platform_slave, open_vehicle_slave  # noqa: F401 (public)
from hil.bench.live import LiveObserver
from hil.bench.trace import HeadSamples, felt_deriver, trace_signals
from hil.config.bench import BenchConfig
from hil.config.files import write_text
from hil.cosim import interrupts
from hil.cosim.master import AsFastAsPossible, Execution, Observer, RealTime
from hil.errors import ConfigError, HilError, OutputError

__all__ = ["Bench", "run_bench", "new_run_dir", "release_run_dir", "fmu_file", "open_platform_slave", "open_vehicle_slave"]


#: The claim of a run folder: created with O_CREAT | O_EXCL before anything is written into it.
CLAIM_FILE = ".hil-run.lock"


def _alive(pid: int) -> bool:
    """Whether a process ``pid`` runs on this machine (one we may not signal counts as running)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except (PermissionError, OverflowError, ValueError):
        return True
    return True


def _claim(path: Path) -> None:
    """Claim the folder ``path`` (it exists) for one run, atomically, or raise :class:`ConfigError`.

    The claim is :data:`CLAIM_FILE`, created with ``O_CREAT | O_EXCL``: of two runs, whichever
    made the folder, exactly one creates it. Then the folder must hold nothing else (a folder
    with files of its own is refused, and the claim removed again)."""
    try:
        fd = os.open(path / CLAIM_FILE, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
    except FileExistsError:
        try:
            pid = int((path / CLAIM_FILE).read_text())
        except (OSError, ValueError):
            pid = None                             # (being written this moment, or not ours)
        if pid is not None and not _alive(pid):
            raise ConfigError(f"{path}: the output folder holds a run that ended without releasing it ({CLAIM_FILE}, "
                              f"pid {pid}, no longer running: killed?); its files are kept, nothing was "
                              "overwritten (choose another --out)") from None
        owner = f", pid {pid}" if pid is not None else ""
        raise ConfigError(f"{path}: the output folder is claimed by another run ({CLAIM_FILE}{owner}); nothing "
                          "was overwritten (choose another --out)") from None
    except OSError as exc:
        raise ConfigError(f"{path}: cannot claim the output folder: {exc.strerror}") from None
    with os.fdopen(fd, "w") as fh:
        fh.write(f"{os.getpid()}\n")
    if any(e.name != CLAIM_FILE for e in os.scandir(path)):
        release_run_dir(path)
        raise ConfigError(f"{path}: the output folder exists and is not empty; nothing was overwritten "
                          "(choose another --out)")


def release_run_dir(path: str | Path) -> None:
    """Remove the claim of a run folder (:func:`new_run_dir`) once its run has written everything."""
    try:
        os.unlink(Path(path) / CLAIM_FILE)
    except FileNotFoundError:
        pass


def new_run_dir(cfg: BenchConfig, out: str | Path | None) -> Path:
    """The run folder, claimed for this run before anything is written into it.

    ``out``: created if it does not exist (its parents too), or an existing empty folder; claimed
    with :data:`CLAIM_FILE` (:func:`_claim`), so two runs given the same ``out`` at once never
    share it: the second gets a :class:`ConfigError` naming the folder. Without ``out``, a new
    folder ``<stamp>-<scenario>-<algorithm>[-N]`` under ``run.runs_dir``: ``os.mkdir`` of a name
    that does not exist is atomic, so two runs in the same second get ``...`` and ``...-1``.
    :meth:`Bench.run` removes the claim when the run's outputs are written."""
    if out is not None:
        path = Path(out)
        if path.exists() and not path.is_dir():
            raise ConfigError(f"{path}: the output folder exists and is not a folder; nothing was overwritten "
                              "(choose another --out)")
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise ConfigError(f"{path}: cannot create the output folder: {exc.strerror}") from None
        _claim(path)
        return path
    base = Path(cfg.run.runs_dir)
    stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{Path(cfg.run.scenario).stem}-{cfg.cueing.algorithm}"
    for i in range(1000):
        path = base / (stem if i == 0 else f"{stem}-{i}")
        try:
            path.mkdir(parents=True)
        except FileExistsError:
            continue
        _claim(path)
        return path
    raise ConfigError(f"{base}: cannot create a new run folder")  # pragma: no cover


class _Progress(Observer):
    """A one-line progress display on stderr (simulated time, real-time factor, solve p99)."""

    def __init__(self, solve_ms: list[float], total_s: float, every_s: float = 0.5):
        self.solve_ms, self.total_s, self.every_s, self.out = solve_ms, total_s, every_s, sys.stderr
        self._t0 = self._last = time.perf_counter()

    def step_complete(self, tick: int, t_s: float) -> None:
        if tick % 100:
            return
        now = time.perf_counter()
        if now - self._last < self.every_s:
            return
        self._last = now
        rtf = t_s / max(now - self._t0, 1e-9)
        p99 = float(np.percentile(self.solve_ms[-2000:], 99)) if self.solve_ms else 0.0
        frac = min(1.0, t_s / self.total_s) if self.total_s > 0 else 0.0
        self.out.write(f"\r[{'#' * int(30 * frac):<30}] {t_s:7.1f}/{self.total_s:.1f} s  RTF {rtf:5.1f}x  "
                       f"solve p99 {p99:5.2f} ms")
        self.out.flush()

    def run_finished(self, status: str, reason: str) -> None:
        self.out.write("\n")
        self.out.flush()


class Bench:
    """One bench run: :func:`~hil.bench.builder.build` at construction, :meth:`run` into a folder.

    Parameters
    ----------
    cfg : BenchConfig
    progress : bool
        Show a progress line on stderr.
    observers : sequence of Observer, optional
        Extra observers of the run (after the recorder): live views, tests.
    """

    def __init__(self, cfg: BenchConfig, *, progress: bool = False, observers=()):
        self.cfg = cfg
        self.progress = progress
        self.observers = list(observers)
        #: ``(snapshot, inbox)`` of a live console (``hil run --live``), set before :meth:`run`.
        self.live: tuple | None = None
        self._live_observer = None
        self.parts: Parts = build(cfg)       # config and FMU errors surface here, before any folder
        self.cfg = self.parts.cfg            # each .fmu file's fmi_version resolved to the file's own
        self.scenario = self.parts.scenario
        self.execution: Execution | None = None

    def run(self, run_dir: Path) -> dict[str, Any]:
        """Run the scenario, write every output into ``run_dir``, return the summary.

        BLAS (numpy/scipy's OpenBLAS) is kept to one thread during the run: the loop is
        single-core, and on the small matrices of the MPC a second BLAS thread only adds wake-up
        latency."""
        from threadpoolctl import threadpool_limits

        try:
            with threadpool_limits(limits=1, user_api="blas"):
                return self._run(Path(run_dir))
        finally:
            release_run_dir(run_dir)          # the claim of new_run_dir, if it made one

    def _warm_remote_link(self) -> None:
        """A real-time run with the platform node on the far side of a bus: one round trip before
        the clock starts (a no-op ``Command``, then the node's next status frame), so that the
        link's first-frame costs (~40 ms on python-can-remote's websocket, measured) fall before
        the run and not into its first ticks, where they tripped the node's 20 ms watchdog. A node
        that does not answer is the run's error, named, before any tick."""
        p = self.parts
        p.bench_link.send(p.sender.command_frame("none"), 0.0)
        p.bench_link.recv_until(p.codec.status_id, self.cfg.link.remote_timeout_s, 0.0)

    def _park_remote(self) -> None:
        """A remote platform after a run that did not complete (interrupted, failed): a ``park``
        command on the bus, so a live node parks now instead of on its watchdog once the setpoints
        stop (in the CAN log like every frame; a send that fails is counted by the link)."""
        p = self.parts
        try:
            p.bench_link.send(p.sender.command_frame("park"))
        except Exception:  # noqa: BLE001 - a broken bus (its error is the run's reason) must not lose the outputs
            pass

    def _run(self, run_dir: Path) -> dict[str, Any]:
        """The run and its outputs; a stop signal (:mod:`hil.cosim.interrupts`) raises during the
        set-up, ends the loop after its current tick, and never breaks the writing of the outputs."""
        with interrupts.deferred():
            return self._run_outputs(run_dir)

    def _run_outputs(self, run_dir: Path) -> dict[str, Any]:
        import tomli_w

        cfg, p = self.cfg, self.parts
        write_text(run_dir / "config.toml", tomli_w.dumps(run_summary.toml_safe(cfg.to_dict())), what="resolved config")
        result, recorder = None, None
        summary: dict[str, Any] = {}
        wall0 = time.perf_counter()
        try:
            with interrupts.raising():
                ex, recorder = self._setup(run_dir)
            with interrupts.stopping(ex.interrupt):
                result = ex.run(p.n_ticks)
        except KeyboardInterrupt as exc:
            summary = {"status": "interrupted", "reason": f"interrupted by {interrupts.describe(exc)} while setting up"}
        except HilError as exc:
            summary = {"status": "failed", "reason": str(exc)}
        finally:
            if recorder is not None:
                recorder.close()
            if p.remote and (result is None or result.status != "completed"):
                self._park_remote()
            p.close()
        if recorder is not None and cfg.run.trace_format != "csv":
            self._write_mf4(run_dir, recorder)
        if result is not None:
            summary = self._summary(run_dir, result, recorder)
        else:
            summary = {**summary, "sim_time_s": 0.0, "wall_time_s": time.perf_counter() - wall0,
                       "realtime_factor": 0.0}
        lost = recorder.write_error if recorder is not None else None
        if lost is not None and lost not in summary.get("reason", ""):
            if summary.get("status") == "completed":         # the trace's last rows did not reach the disk
                summary.update(status="failed", reason=lost)
            else:
                summary.setdefault("warnings", []).append(lost)
        summary.update({"scenario": self.scenario.name, "fmus": p.fmus, "config_hash": cfg.digest(),
                        "versions": run_summary.versions(), "config_file": cfg.source})
        run_summary.write_json(run_dir / "summary.json", summary)
        if not cfg.run.report:                 # [run] report = false: `hil report RUN_DIR` later
            return summary
        try:
            from hil.analysis.report import write_report
            write_report(run_dir)
        except Exception as exc:  # noqa: BLE001 - a report problem must not lose the run's data
            summary.setdefault("warnings", []).append(f"report not written: {exc}")
            run_summary.write_json(run_dir / "summary.json", summary)
        return summary

    def _setup(self, run_dir: Path) -> tuple[Execution, TraceRecorder]:
        """The execution of the run (clock, blocks, observers) and its trace recorder; the CAN log
        started, the remote link warmed."""
        cfg, p = self.cfg, self.parts
        p.bench_link.start_log(run_dir / f"can.{cfg.link.log_format}", realtime=cfg.run.realtime)
        ex = Execution(p.dt_s, clock=self._clock())
        self.execution = ex
        p.supervisor.request_stop = ex.request_stop
        if p.injector is not None:
            ex.add_manipulator(p.injector)
        for block in graph(p):
            ex.add_block(block)
        signals = trace_signals(p.state, telemetry=p.telemetry, actuators=p.actuators_absent is None,
                                leg_forces=p.remote_leg_forces)
        names = [trace_schema.TIME] + [n for names, _u, _g in signals for n in names]
        perc_ticks = int(round(cfg.run.perception_period_s / p.dt_s))
        head = HeadSamples(p.state, perc_ticks, cfg.run.perception_period_s, p.n_ticks // perc_ticks + 2)
        # Real time: the whole trace stays in its preallocated block and goes to the file when
        # the run ends, however it ends (a 1000-row chunk is ~40 ms of formatting and felt
        # signals inside one tick). A live console computes its felt signals on its own side.
        capacity = p.n_ticks // p.rec_ticks + 2
        flush = {"flush_every": capacity + 1} if cfg.run.realtime else {}
        recorder = TraceRecorder(run_dir / "trace.csv", signals, p.rec_ticks, capacity=capacity,
                                 derive=felt_deriver(names, head, p.rec_ticks), **flush)
        if cfg.run.realtime:               # no page faults inside the ticks
            head.commit_memory()
            recorder.commit_memory()
        ex.add_observer(head)              # before the recorder: it reads the samples
        ex.add_observer(recorder)
        if self.live:
            self._live_observer = LiveObserver(p, recorder, *self.live)
            ex.add_observer(self._live_observer)
        if self.progress:
            ex.add_observer(_Progress(p.cueing_block.solve_ms, p.n_ticks * p.dt_s))
        for o in self.observers:
            ex.add_observer(o)
        if p.remote and cfg.run.realtime:
            self._warm_remote_link()
        return ex, recorder

    def _clock(self):
        """As fast as possible, or real time: the loop on its core (the cueing worker on the
        other), SCHED_FIFO and locked memory when granted, frames logged at their wall time."""
        cfg, p = self.cfg, self.parts
        if not cfg.run.realtime:
            return AsFastAsPossible()
        link = p.bench_link
        prio = cfg.run.realtime_priority
        return RealTime(overrun=cfg.run.overrun_policy, spin_s=cfg.run.spin_s, cpu=p.cores[0],
                        fifo_priority=prio if prio > 0 else None,
                        lock_memory=cfg.run.lock_memory, on_start=link.use_wall_clock)

    def _write_mf4(self, run_dir: Path, recorder: TraceRecorder) -> None:
        """``trace.mf4`` from the recorded block (``trace_format`` mf4 or both); for mf4 alone the
        CSV written during the run (the crash-safe copy) is removed once the MDF4 file exists."""
        from hil.analysis.mdf import write_trace_mf4

        cfg = self.cfg
        write_trace_mf4(run_dir / "trace.mf4", recorder.names, recorder.units, recorder.data,
                        metadata={"config_hash": cfg.digest(), "scenario": self.scenario.name,
                                  "algorithm": cfg.cueing.algorithm, "config_file": cfg.source,
                                  "versions": run_summary.versions()})
        if cfg.run.trace_format == "mf4":
            recorder.path.unlink()
            recorder.units_path.unlink()

    def _summary(self, run_dir: Path, result, recorder: TraceRecorder) -> dict[str, Any]:
        cfg, p = self.cfg, self.parts
        cue = p.cueing_block
        try:
            run_summary.write_timing(run_dir / "timing.csv", cue.solve_times_s, cue.solve_ms)
            unwritten = []
        except OutputError as exc:          # (a full disk: the summary, smaller, is still tried)
            unwritten = [str(exc)]
        summary: dict[str, Any] = {"status": result.status, "reason": result.reason,
                                   "sim_time_s": result.sim_time_s, "wall_time_s": result.wall_time_s,
                                   "realtime_factor": result.realtime_factor}
        if unwritten:
            summary["warnings"] = unwritten
        summary["metrics"] = run_summary.trace_metrics(recorder.names, recorder.data, p.platform_cfg, cue.solve_ms,
                                             cue.statuses, score_weights=cfg.metrics.score_weights or None,
                                             actuators_absent=p.actuators_absent)
        summary["sickness"] = run_summary.trace_sickness(recorder.names, recorder.data, cfg.metrics.sickness)
        summary["cueing"] = {"algorithm": cfg.cueing.algorithm, "period_s": cfg.cueing.period_s,
                             "steps": len(cue.solve_ms), "solve_ms": run_summary.solve_summary(cue.solve_ms),
                             "status_counts": dict(cue.statuses), "setpoints_outside_stroke": cue.ik_clamped,
                             "deadline_misses": cue.deadline_misses, "exceptions": cue.exceptions,
                             **run_summary.plan_summary(p.cueing_source, cue, p.plan_delay_ticks, p.dt_s)}
        reference = getattr(getattr(p.algorithm, "params", None), "reference", None)
        if reference is not None:          # the method that ran ("preview" resolved for the scenario)
            summary["cueing"]["reference"] = reference
        counts = p.cueing_source.stats().get("solver_counts")
        if counts is not None:             # MPC: group QPs solved by the hot start and by PIQP
            summary["cueing"]["qp_solves"] = {k: int(v) for k, v in sorted(counts.items())}
        elapsed = max(result.sim_time_s, p.dt_s)
        link = p.bench_link.stats.to_dict(elapsed)
        if p.remote:
            rb = p.remote_block
            # What the remote node reported in its last PlatformStatus (its counters are 8-bit),
            # and when: a lost node's state is "unknown", the state last heard beside it.
            node = {**rb.node_summary(),
                    "frames_rejected_total": sum(rb.status["frames_rejected"].values()),
                    "faults": [{"name": f.lower(), "t_s": None} for f in rb.status.get("active_faults", [])],
                    "feedback_frames_rejected": rb.rejected, "fk_failures": rb.fb.fk_failures}
            nlink = {"frames_sent": 0, "frames_received": 0, "send_errors": 0, "bus_load": 0.0}
        else:
            node = p.node.status().to_dict()
            nlink = p.node_link.stats.to_dict(elapsed)
        summary["link"] = run_summary.link_summary(cfg, link, nlink, node)
        if summary["link"]["bus_load"] > 1.0:     # a virtual bus carries it; a real one at link.bitrate cannot
            summary.setdefault("warnings", []).append(
                f"link: the frames on the bus took {summary['link']['bus_load']:.0%} of its time at link.bitrate = "
                f"{cfg.link.bitrate} bit/s: a real CAN bus cannot carry them (more than one node answering, or "
                "link.setpoint_rate_hz too high for the bit rate)")
        # the leg forces the bench heard in the LegForce frames (absent: the platform reports none)
        summary["link"]["leg_force"] = (p.remote_block if p.remote else p.node_block).heard.summary()
        summary["platform_node"] = node
        summary["fmu_retries"] = dict(p.supervisor.fmu_retries)
        if p.supervisor.safe_stop is not None:
            summary["safe_stop"] = dict(p.supervisor.safe_stop)
        if p.injector is not None:
            summary["faults"] = p.injector.summary()
        if self._live_observer is not None:
            summary["operator_commands"] = list(self._live_observer.commands)
        udp = p.udp_block
        if udp is not None:                    # a live run: its counters, and its input as telemetry
            summary["udp"] = udp.summary()
            udp.write_recording(run_dir, self.scenario.name)
        summary["master"] = result.summary()
        if cfg.run.realtime:
            summary["realtime"] = run_summary.realtime_summary(summary["master"], summary["cueing"])
        summary["limits"] = {"pos_min": p.platform_cfg.pos_min, "pos_max": p.platform_cfg.pos_max,
                             "len_min_m": p.platform_cfg.len_min_m, "len_max_m": p.platform_cfg.len_max_m}
        return summary

    def trace_columns(self) -> tuple[list[str], list[str]]:
        """The trace's column names and units (``time_s`` first), known before the run."""
        signals = trace_signals(self.parts.state, telemetry=self.parts.telemetry,
                                actuators=self.parts.actuators_absent is None, leg_forces=self.parts.remote_leg_forces)
        names = [trace_schema.TIME] + [n for names, _u, _g in signals for n in names]
        units = [trace_schema.unit(trace_schema.TIME)] + [u for _n, units, _g in signals for u in units]
        return names, units

    def close(self) -> None:
        self.parts.close()


def run_bench(cfg: BenchConfig, out: str | Path | None = None, *, progress: bool = False) -> tuple[Path, dict]:
    """Build the bench from ``cfg``, run it into a new run folder, return (folder, summary)."""
    bench = Bench(cfg, progress=progress)
    try:
        run_dir = new_run_dir(cfg, out)
    except BaseException:
        bench.close()
        raise
    return run_dir, bench.run(run_dir)
