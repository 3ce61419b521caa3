"""The bench: the one place that wires the co-simulation graph.

Data flow within one 1 ms tick (blocks in this order; ``[p]`` = period)::

    driver [cueing]      scenario driver model -> steering, throttle, brake
    vehicle [1]          vehicle FMU           -> motion at the driver's head (frame E)
    cueing [10]          MPC / washout         -> platform pose setpoint (end of the period)
    link_tx [link]       pose (interpolated over the cueing period) -> inverse kinematics
                         -> six leg lengths -> two DBC frames (counter + CRC) on the CAN bus
    node [1]             platform node: drains the bus, checks frames, watchdog, clamps and
                         rate-limits -> leg commands; status frames back on the bus
    platform [1]         platform FMU          -> pose, legs, motion at the driver's head (frame D)
    perception [record]  nonlinear vestibular model of vehicle and platform head motion
    (observer)           trace recorder at the record period

A telemetry scenario replaces ``driver`` and ``vehicle`` by the recorded head motion.
The bench-side cueing output is interpolated linearly from the previous to the new setpoint over
the cueing period, so the legs see a smooth 1 kHz setpoint stream (one cueing period of delay).
"""

from __future__ import annotations

import json
import math
import platform as _platform
import shutil
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

import hil
from hil import cueing as _cueing
from hil.config.bench import BenchConfig, resolve_path
from hil.motion import VehicleMotion
from hil.errors import ConfigError, FmuError, FmuStepError, HilError
from hil.bench.faults import QP_FAULT_STATUS, FaultInjector, FaultsParams
from hil.platform.kinematics import PlatformConfig, inverse_kinematics, leg_jacobian, load_platform
from hil.cosim.master import AsFastAsPossible, Execution, FunctionBlock, Observer, RealTime
from hil.perception import Perception, VestibularParams
from hil.analysis.recording import TraceRecorder, read_trace

G_MPS2 = 9.81
AXES = "xyz"
#: Vehicle FMU outputs the bench reads (role names, hil.signals.VEHICLE).
VEHICLE_OUTPUTS = (
    "head_specific_force_x_mps2", "head_specific_force_y_mps2", "head_specific_force_z_mps2",
    "head_angular_velocity_x_radps", "head_angular_velocity_y_radps", "head_angular_velocity_z_radps",
    "roll_rad", "pitch_rad", "yaw_rad", "vel_x_mps", "vel_y_mps", "speed_mps", "yaw_rate_radps",
    "pos_x_m", "pos_y_m", "road_wheel_angle_rad", "slip_ratio_front", "slip_ratio_rear",
    "tyre_force_x_front_N", "tyre_force_x_rear_N", "accel_x_mps2", "accel_y_mps2",
)
VEHICLE_INPUTS = ("steering_wheel_angle_rad", "throttle", "brake")
PLATFORM_INPUTS = tuple(f"leg{i}_len_setpoint_m" for i in range(1, 7))
PLATFORM_OUTPUTS = (
    "pos_x_m", "pos_y_m", "pos_z_m", "roll_rad", "pitch_rad", "yaw_rad",
    "vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps", "yaw_rate_radps",
    *[f"leg{i}_len_m" for i in range(1, 7)], *[f"leg{i}_vel_mps" for i in range(1, 7)],
    *[f"leg{i}_acc_mps2" for i in range(1, 7)],
    "head_specific_force_x_mps2", "head_specific_force_y_mps2", "head_specific_force_z_mps2",
    "head_angular_velocity_x_radps", "head_angular_velocity_y_radps", "head_angular_velocity_z_radps",
)
PLATFORM_INT_OUTPUTS = ("limit_flags",)
POSE_NAMES = ("x_m", "y_m", "z_m", "roll_rad", "pitch_rad", "yaw_rad")


def _units(name: str) -> str:
    for suffix, unit in (("_mps2", "m/s2"), ("_radps", "rad/s"), ("_mps", "m/s"), ("_rad", "rad"),
                         ("_ms", "ms"), ("_m", "m"), ("_N", "N"), ("_s", "s")):
        if name.endswith(suffix):
            return unit
    return "1"


@dataclass
class BenchState:
    """Every signal of the current tick (one object, written by the block that owns it).

    The 1 kHz blocks keep their vectors as plain lists of float (``veh_in``, ``veh``, ``pose_cmd``,
    ``legs_sp``, ``legs_cmd``, ``plat`` once the FMUs are open): numpy costs about 1 µs per
    operation on 3- to 36-element vectors, several times the arithmetic itself. Readers index them
    (``float(s.veh[k])``) or convert with ``np.asarray``; the defaults below are only placeholders.
    """

    veh_in: np.ndarray = field(default_factory=lambda: np.zeros(3))
    veh: np.ndarray = field(default_factory=lambda: np.zeros(len(VEHICLE_OUTPUTS)))
    motion: VehicleMotion = field(default_factory=VehicleMotion.at_rest)
    sp_from: np.ndarray = field(default_factory=lambda: np.zeros(6))
    sp_to: np.ndarray = field(default_factory=lambda: np.zeros(6))
    sp_tick: int = 0
    sp_status: str = "ok"
    solve_ms: float = 0.0
    pose_cmd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    legs_sp: np.ndarray = field(default_factory=lambda: np.zeros(6))
    legs_cmd: np.ndarray = field(default_factory=lambda: np.zeros(6))
    plat: np.ndarray = field(default_factory=lambda: np.zeros(len(PLATFORM_OUTPUTS)))
    limit_flags: int = 0
    felt_veh_f: np.ndarray = field(default_factory=lambda: np.zeros(3))
    felt_veh_w: np.ndarray = field(default_factory=lambda: np.zeros(3))
    felt_plat_f: np.ndarray = field(default_factory=lambda: np.zeros(3))
    felt_plat_w: np.ndarray = field(default_factory=lambda: np.zeros(3))


def _versions() -> dict[str, str]:
    import importlib.metadata as md
    out = {"hil": hil.__version__, "python": _platform.python_version()}
    for pkg in ("numpy", "scipy", "fmpy", "piqp", "python-can", "cantools"):
        try:
            out[pkg] = md.version(pkg)
        except md.PackageNotFoundError:  # pragma: no cover
            out[pkg] = "missing"
    return out


def _json_safe(obj: Any) -> Any:
    """Plain JSON values (NaN/inf -> None; numpy scalars/arrays -> Python)."""
    if isinstance(obj, dict):
        return {str(k): _json_safe(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [_json_safe(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _json_safe(obj.tolist())
    if isinstance(obj, (np.floating, float)):
        return float(obj) if math.isfinite(obj) else None
    if isinstance(obj, np.integer):
        return int(obj)
    return obj


def new_run_dir(cfg: BenchConfig, out: str | Path | None) -> Path:
    """The run folder: ``out`` (must not exist or be empty), or a fresh one under ``run.runs_dir``."""
    if out is not None:
        path = Path(out)
        if path.exists() and (not path.is_dir() or any(path.iterdir())):
            raise ConfigError(f"{path}: the output folder exists and is not empty; nothing was overwritten "
                              "(choose another --out)")
        path.mkdir(parents=True, exist_ok=True)
        return path
    base = Path(cfg.run.runs_dir)
    stem = f"{time.strftime('%Y%m%d-%H%M%S')}-{Path(cfg.run.scenario).stem}-{cfg.cueing.algorithm}"
    for i in range(1000):
        path = base / (stem if i == 0 else f"{stem}-{i}")
        try:
            path.mkdir(parents=True)
            return path
        except FileExistsError:
            continue
    raise ConfigError(f"{base}: cannot create a new run folder")  # pragma: no cover


class _Progress(Observer):
    """A one-line progress display on stderr (simulated time, real-time factor, solve p99)."""

    def __init__(self, bench: "Bench", total_s: float, every_s: float = 0.5):
        import sys
        self.bench, self.total_s, self.every_s, self.out = bench, total_s, every_s, sys.stderr
        self._t0 = self._last = time.perf_counter()

    def step_complete(self, tick: int, t_s: float) -> None:
        if tick % 100:
            return
        now = time.perf_counter()
        if now - self._last < self.every_s:
            return
        self._last = now
        rtf = t_s / max(now - self._t0, 1e-9)
        solves = self.bench.solve_ms
        p99 = float(np.percentile(solves[-2000:], 99)) if solves else 0.0
        frac = min(1.0, t_s / self.total_s) if self.total_s > 0 else 0.0
        bar = "#" * int(30 * frac)
        self.out.write(f"\r[{bar:<30}] {t_s:7.1f}/{self.total_s:.1f} s  RTF {rtf:5.1f}x  "
                       f"solve p99 {p99:5.2f} ms")
        self.out.flush()

    def run_finished(self, status: str, reason: str) -> None:
        self.out.write("\n")
        self.out.flush()


class _Discard(Exception):
    """An injected FMU Discard (the step was not taken)."""


class Bench:
    """One bench run: builds every component from a :class:`BenchConfig`, runs, writes outputs.

    Parameters
    ----------
    cfg : BenchConfig
    progress : bool
        Show a progress line on stderr.
    """

    #: After a vehicle-side failure: longest wait for the node to report parked, s (sim time).
    SAFE_STOP_TIMEOUT_S = 5.0

    def __init__(self, cfg: BenchConfig, *, progress: bool = False):
        from hil.scenario.scenarios import load_scenario

        self.cfg = cfg
        self.progress = progress
        self.config_dir = Path(cfg.source).parent if cfg.source != "<defaults>" else None
        self.scenario = load_scenario(cfg.run.scenario if Path(cfg.run.scenario).suffix != ".toml"
                                      else resolve_path(cfg.run.scenario, self.config_dir))
        self.platform_cfg: PlatformConfig = load_platform(resolve_path(cfg.platform.geometry, self.config_dir))
        self.duration_s = cfg.run.duration_s or self.scenario.duration_s
        if self.duration_s <= 0:
            raise ConfigError(f"run.duration_s: the scenario {self.scenario.name!r} has no duration; "
                              "set run.duration_s > 0", file=cfg.source)
        dt = cfg.run.dt_s
        self.dt_s = dt
        self.n_ticks = int(round(self.duration_s / dt))
        self.cue_ticks = int(round(cfg.cueing.period_s / dt))
        self.rec_ticks = int(round(cfg.run.record_period_s / dt))
        self.perc_ticks = int(round(cfg.run.perception_period_s / dt))
        self.link_ticks = int(round(1.0 / (cfg.link.setpoint_rate_hz * dt)))
        self.telemetry = self.scenario.kind == "telemetry"
        self._fmu_snapshots = bool(cfg.run.fmu_snapshots)
        #: No platform FMU in this process: the platform answers over the CAN bus (hil platform-node
        #: lock-stepped, or real hardware in real time).
        self.remote = cfg.platform.fmu == "remote"
        self.lockstep = self.remote and not cfg.run.realtime
        self.state = BenchState()
        self.solve_ms: list[float] = []
        self.statuses: dict[str, int] = {}
        self.ik_clamped = 0
        self.feedback_rejected = 0
        self.deadline_misses = 0
        self.cueing_exceptions = 0
        self._consecutive_exceptions = 0
        self.safe_stop: dict[str, Any] | None = None
        self.fmu_retries = {"vehicle": 0, "platform": 0}
        self._commands: list[str] = []
        self.execution: Execution | None = None
        self._remote_state_index = 0
        self._closers: list[Callable[[], None]] = []
        self.vehicle = None
        self.platform = None
        self.link = None
        self.node_link = None
        self.algorithm = _cueing.create(cfg.cueing.algorithm,
                                        getattr(cfg.cueing, cfg.cueing.algorithm, None)
                                        if cfg.cueing.algorithm in ("mpc", "washout") else {},
                                        self.platform_cfg, cfg.cueing.period_s, file=cfg.source)
        if getattr(self.algorithm, "needs_preview", False) and not self.telemetry:
            raise ConfigError("cueing.mpc.reference = 'oracle' needs the true future motion, which only a "
                              "telemetry scenario has; use 'hold', 'bicycle_hold' or 'bicycle_ramp'",
                              file=cfg.source, key="cueing.mpc.reference")
        self._open_fmus()
        self._open_link()
        self.faults = None
        fp = FaultsParams.from_table(cfg.faults, cfg.source)
        if fp.enabled:
            self.faults = FaultInjector(fp, self.dt_s, codec=self.codec,
                                        counter_max_delta=self.node.params.counter_max_delta)

    # ------------------------------------------------------------------ building
    def _open_fmus(self) -> None:
        cfg = self.cfg
        if not self.telemetry:
            self.vehicle = open_vehicle_slave(cfg, self.config_dir, self.scenario.initial_speed_mps)
            self._closers.append(self.vehicle.close)
            self._veh_in = self.vehicle.inputs(list(VEHICLE_INPUTS))
            self._veh_out = self.vehicle.outputs(list(VEHICLE_OUTPUTS))
            self.state.veh = [float(x) for x in self._veh_out.get()]
        neutral = np.asarray(self.platform_cfg.neutral_leg_len_m, float)
        if self.remote:
            from hil.platform.estimation import LegFeedbackPlatform
            self.feedback_platform = LegFeedbackPlatform(self.platform_cfg, self.dt_s)
            self._fill_platform(self.feedback_platform.update(neutral), neutral)
            self.remote_status: dict[str, Any] = {"final_state": "unknown", "faults": [], "frames_rejected": {}}
            self._fb_half: list[Any] = [None, None]
        else:
            self.platform, _ = open_platform_slave(cfg, self.platform_cfg, self.config_dir)
            self._closers.append(self.platform.close)
            self._plat_in = self.platform.inputs(list(PLATFORM_INPUTS))
            self._plat_out = self.platform.outputs(list(PLATFORM_OUTPUTS))
            self._plat_int = self.platform.outputs(list(PLATFORM_INT_OUTPUTS))
            self.state.plat = [float(x) for x in self._plat_out.get()]
        self.state.veh_in = [0.0, 0.0, 0.0]
        self.state.pose_cmd = [0.0] * 6
        self.state.sp_from = [0.0] * 6
        self.state.sp_to = [0.0] * 6
        self.state.legs_sp = neutral.tolist()
        self.state.legs_cmd = neutral.tolist()
        self._legs_from = neutral.tolist()
        self._legs_to = neutral.tolist()

    def _open_link(self) -> None:
        from hil.can import CanLink, LinkCodec, LinkSender
        from hil.node import NodeParams, PlatformNode
        from hil.config import from_dict

        cfg = self.cfg
        codec = LinkCodec(self.platform_cfg.neutral_leg_len_m)
        channel = cfg.link.channel
        if cfg.link.interface == "virtual" and not self.remote:
            # A private in-process channel per run, so parallel benches never cross-talk.
            # (It must not end in digits: python-can's BLF writer reads trailing digits as a
            # 16-bit channel number.)
            channel = f"{channel}-{id(self):x}-sil"
        node_params = from_dict(NodeParams, {"dt_s": self.dt_s, "setpoint_period_s": self.link_ticks * self.dt_s,
                                             **cfg.node}, key="node", file=cfg.source)
        self.node = PlatformNode(self.platform_cfg, node_params, codec)
        self.link = CanLink(cfg.link.interface, channel, cfg.link.bitrate)
        self._closers.append(self.link.close)
        if not self.remote:
            self.node_link = CanLink(cfg.link.interface, channel, cfg.link.bitrate)
            self._closers.append(self.node_link.close)
        self.codec = codec
        self.sender = LinkSender(codec, base_dt_s=self.dt_s, setpoint_rate_hz=cfg.link.setpoint_rate_hz)

    # ------------------------------------------------------------------ blocks
    def _driver(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        outputs = dict(zip(VEHICLE_OUTPUTS, s.veh))
        cmd = self._driver_model.step(t_s, outputs)
        s.veh_in = [float(cmd["steering_wheel_angle_rad"]), float(min(1.0, max(0.0, cmd["throttle"]))),
                    float(min(1.0, max(0.0, cmd["brake"])))]

    def _telemetry(self, tick: int, t_s: float, h: float) -> None:
        m = self.scenario.motion_at(t_s + h)
        v = self.state.veh                   # stays an ndarray: no vehicle FMU writes it
        v[0:3] = m.specific_force_mps2
        v[3:6] = m.angular_velocity_radps
        self.state.motion = m

    def _motion(self) -> VehicleMotion:
        if self.telemetry:
            return self.state.motion
        v = self.state.veh                   # a list of float: fresh arrays from its slices
        i = VEHICLE_INDEX
        return VehicleMotion(np.array(v[0:3], float), np.array(v[3:6], float), euler_rad=np.array(v[6:9], float),
                             velocity_mps=np.array(v[9:11], float),
                             road_wheel_angle_rad=float(v[i["road_wheel_angle_rad"]]),
                             slip_ratio=np.array([v[i["slip_ratio_front"]], v[i["slip_ratio_rear"]]], float),
                             tyre_force_x_N=np.array([v[i["tyre_force_x_front_N"]], v[i["tyre_force_x_rear_N"]]],
                                                     float))

    def _count(self, status: str) -> None:
        self.statuses[status] = self.statuses.get(status, 0) + 1

    def _hold(self, tick: int, status: str) -> None:
        """No new setpoint this period: the stream goes on to the last target and stays there."""
        s = self.state
        s.sp_status = status
        self._count(status)
        s.sp_from = list(s.pose_cmd)
        s.sp_tick = tick
        self._legs_from = list(s.legs_sp)

    def _cueing(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        fault = self.faults.cueing_fault(tick) if self.faults is not None else None
        if self.safe_stop is not None:
            return
        if fault == "overrun":                       # the step missed its deadline: hold
            self.deadline_misses += 1
            self._hold(tick, "overrun")
            return
        if fault in ("qp_infeasible", "qp_status"):
            inject = getattr(self.algorithm, "inject_solver_status", None)
            if inject is None:                       # no QP (washout): hold the last setpoint
                self._hold(tick, f"fallback:{fault}")
                return
            inject(QP_FAULT_STATUS[fault])           # the MPC takes its documented fallback
        preview = None
        if getattr(self.algorithm, "needs_preview", False):
            preview = self.scenario.preview(t_s + self.cue_ticks * self.dt_s,
                                            int(getattr(self.algorithm, "preview_steps", 300)),
                                            self.cfg.cueing.period_s)
        try:
            if fault == "exception":
                raise RuntimeError(f"injected cueing exception at t = {t_s:.3f} s")
            sp = self.algorithm.step(self._motion(), preview)
            pose = np.asarray(sp.pose, float)
            if pose.shape != (6,) or not all(map(math.isfinite, pose.tolist())):
                raise ValueError(f"non-finite setpoint {pose!r}")
        except Exception as exc:  # noqa: BLE001 - a failing cueing step must never move the platform
            self.cueing_exceptions += 1
            self._consecutive_exceptions += 1
            self._hold(tick, "fallback:exception")
            if self._consecutive_exceptions >= 10:
                self._begin_safe_stop(tick, t_s, f"cueing failed 10 times in a row (last: {exc})")
            return
        self._consecutive_exceptions = 0
        if sp.solve_time_s > self.cfg.cueing.period_s:
            self.deadline_misses += 1                # counted; the (late) setpoint is still used
        s.sp_status = sp.status
        s.solve_ms = sp.solve_time_s * 1e3
        self.solve_ms.append(s.solve_ms)
        self._count(sp.status)
        s.sp_from = list(s.pose_cmd)
        s.sp_to = pose.tolist()
        s.sp_tick = tick
        # Legs at the new setpoint once per cueing period; the 1 kHz stream interpolates legs.
        legs = inverse_kinematics(self.platform_cfg, pose).tolist()
        lo, hi = self.platform_cfg.len_min_m, self.platform_cfg.len_max_m
        if min(legs) < lo or max(legs) > hi:
            self.ik_clamped += 1                     # the node clamps too; counted here
            legs = [min(max(x, lo), hi) for x in legs]
        self._legs_from = list(s.legs_sp)
        self._legs_to = legs

    def _link_tx(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        alpha = min(1.0, (tick - s.sp_tick + 1) / self.cue_ticks)
        # x + alpha*(y - x) per element: the same float operations numpy did on the vectors
        s.pose_cmd = [x + alpha * (y - x) for x, y in zip(s.sp_from, s.sp_to)]
        s.legs_sp = legs = [x + alpha * (y - x) for x, y in zip(self._legs_from, self._legs_to)]
        frames = []
        if tick == 0:
            frames.append(self.sender.command_frame("engage"))
        while self._commands:
            frames.append(self.sender.command_frame(self._commands.pop(0)))
        if tick % self.link_ticks == 0:
            frames.extend(self.sender.setpoint_frames(tick, legs))
            if self.remote:
                s.legs_cmd = legs               # what was sent is all the bench knows
        faults = self.faults
        if faults is None:
            send = self.link.send
            for msg in frames:
                send(msg, t_s)
            return
        for msg in faults.tx_frames(tick, frames):   # every tick: delayed frames come out on time
            if faults.bus_error(tick):
                self.link.stats.send_errors += 1     # as a python-can CanError from send: frame lost
            else:
                self.link.send(msg, t_s)

    # ------------------------------------------------------------------ FMU steps and faults
    def _step_fmu(self, slave, name: str, tick: int, t_s: float, h: float, fault: str | None) -> None:
        """One FMU step with Discard handling: roll back (FMU state) and retry as two half steps once."""
        if fault is None and not self._fmu_snapshots:
            slave.do_step(t_s, h)           # no snapshot: an FmuStepError (even a Discard) propagates
            return
        snap = None
        if (fault == "discard" or self.cfg.run.fmu_snapshots) and slave.can_get_set_state:
            snap = slave.get_state()
        try:
            try:
                if fault == "error":
                    raise FmuStepError(f"{name}: Error (injected) in the step from t = {t_s!r} s")
                if fault == "discard":
                    raise _Discard()
                slave.do_step(t_s, h)
            except (FmuStepError, _Discard) as exc:
                injected = isinstance(exc, _Discard)
                if not injected and ("discard" not in str(exc) or snap is None):
                    raise
                self.fmu_retries[name] += 1
                if snap is not None:
                    slave.set_state(snap)
                again = self.faults.fmu_fault(name, tick, attempt=1) if self.faults is not None else None
                if again == "discard":
                    raise FmuStepError(f"{name}: Discard again in the retry (two half steps) from "
                                       f"t = {t_s!r} s") from None
                slave.do_step(t_s, h / 2)
                slave.do_step(t_s + h / 2, h / 2)
        finally:
            if snap is not None:
                slave.free_state(snap)

    def _vehicle_step(self, tick: int, t_s: float, h: float) -> None:
        if self.safe_stop is not None:
            return
        s = self.state
        fault = self.faults.fmu_fault("vehicle", tick) if self.faults is not None else None
        try:
            self._veh_in.set(s.veh_in)
            self._step_fmu(self.vehicle, "vehicle", tick, t_s, h, fault)
            out = self._veh_out.get()
            if fault == "nan":
                out = [math.nan] * len(out)
            total = sum(out)                # finite sum <=> all finite (an overflow is re-checked)
            if not -math.inf < total < math.inf and not all(map(math.isfinite, out)):
                bad = [n for n, v in zip(VEHICLE_OUTPUTS, out) if not math.isfinite(v)]
                raise FmuStepError(f"vehicle: non-finite outputs at t = {t_s + h!r} s: {', '.join(bad[:4])}")
            s.veh = out
        except FmuStepError as exc:
            self._begin_safe_stop(tick, t_s, f"vehicle FMU failed: {exc}")

    def _platform_step(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        fault = self.faults.fmu_fault("platform", tick) if self.faults is not None else None
        self._plat_in.set(s.legs_cmd)
        self._step_fmu(self.platform, "platform", tick, t_s, h, fault)   # Error: the run ends at once
        out = self._plat_out.get()
        if fault == "nan":
            out = [math.nan] * len(out)
        total = sum(out)                    # finite sum <=> all finite (an overflow is re-checked)
        if not -math.inf < total < math.inf and not all(map(math.isfinite, out)):
            raise FmuStepError(f"platform: non-finite outputs at t = {t_s + h!r} s")
        s.plat = out
        s.limit_flags = int(self._plat_int.get()[0])

    def _begin_safe_stop(self, tick: int, t_s: float, reason: str) -> None:
        """The vehicle side is gone: hold the last setpoint, command park, end once parked."""
        if self.safe_stop is not None:
            return
        s = self.state
        self.safe_stop = {"tick": tick, "t_s": t_s, "reason": reason}
        s.sp_from = list(s.pose_cmd)
        s.sp_to = list(s.pose_cmd)
        s.sp_tick = tick
        self._legs_from = list(s.legs_sp)
        self._legs_to = list(s.legs_sp)
        self._commands.append("park")

    def _watch_safe_stop(self, tick: int, t_s: float, state: str) -> None:
        stop = self.safe_stop
        if stop is None:
            return
        if state == "parked":
            self.execution.request_stop(f"{stop['reason']}; platform parked at t = {t_s:.3f} s", failed=True)
        elif t_s - stop["t_s"] > self.SAFE_STOP_TIMEOUT_S:
            self.execution.request_stop(f"{stop['reason']}; the platform did NOT report parked within "
                                        f"{self.SAFE_STOP_TIMEOUT_S} s (node state {state})", failed=True)

    def _node(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        node = self.node
        frames = self.node_link.drain(t_s)
        node.advance(tick, frames, legs_actual_m=s.plat[LEG_SLICE])
        s.legs_cmd = node.p                 # the list step() would return as an ndarray copy
        out = node.outbox()
        if out:
            self.node_link.send_all(out, t_s)
        self._status_frames += len(self.link.drain(t_s))
        if self.safe_stop is not None:
            self._watch_safe_stop(tick, t_s, node.state)

    def _fill_platform(self, est: dict[str, np.ndarray], legs: np.ndarray) -> None:
        """The platform signals from a leg-feedback estimate (remote platform)."""
        p = self.state.plat
        p[0:6] = est["pose"]
        p[6:12] = est["rate"]
        p[LEG_SLICE] = legs
        jac = leg_jacobian(self.platform_cfg, est["pose"])
        p[18:24] = jac @ est["rate"]
        p[24:30] = jac @ est["accel"]          # J̇·ṗ neglected: an estimate, documented
        p[HEAD_SLICE] = est["f_head"]
        p[HEAD_SLICE.stop:HEAD_SLICE.stop + 3] = est["omega_head"]

    def _remote_platform(self, tick: int, t_s: float, h: float) -> None:
        """Read the remote platform's status and leg feedback (lock-step: wait for this tick's)."""
        codec = self.codec
        if self.lockstep and tick % self.link_ticks == 0:
            frames = self.link.recv_until(codec.feedback_ids[1], self.cfg.link.remote_timeout_s, t_s)
        else:
            frames = self.link.drain(t_s)
        for msg in frames:
            fid = msg.arbitration_id
            if fid in codec.feedback_ids and len(msg.data) == 8:
                half, legs, counter, ok = codec.unpack_legs(msg)
                if not ok:
                    self.feedback_rejected += 1
                    continue
                self._fb_half[half] = (counter, legs)
                a, b = self._fb_half
                if a is not None and b is not None and a[0] == b[0]:
                    measured = np.array(a[1] + b[1])
                    self._fill_platform(self.feedback_platform.update(measured), measured)
                    self._fb_half = [None, None]
            elif fid == codec.status_id:
                d = codec.decode(msg)
                if d is None or not d.ok:
                    self.feedback_rejected += 1
                    continue
                v = d.values
                state = str(v["State"])
                faults = [name for name in ("Crc", "Counter", "Watchdog", "Limit", "Estop") if int(v[f"Fault_{name}"])]
                self.remote_status = {"final_state": state, "active_faults": faults,
                                      "frames_rejected": {"crc": int(v["RejectedCrc"]),
                                                          "counter": int(v["RejectedCounter"]),
                                                          "other": int(v["RejectedOther"])}}
                if state in NODE_STATES:
                    self._remote_state_index = NODE_STATES.index(state)
        self._watch_safe_stop(tick, t_s, self.remote_status["final_state"])

    def _perception(self, tick: int, t_s: float, h: float) -> None:
        s = self.state
        v, p = s.veh, s.plat
        s.felt_veh_f, s.felt_veh_w = self._perc_veh.step(v[0:3], v[3:6])
        s.felt_plat_f, s.felt_plat_w = self._perc_plat.step(p[HEAD_SLICE], p[HEAD_SLICE.stop:HEAD_SLICE.stop + 3])

    # ------------------------------------------------------------------ recording
    def _signals(self) -> list[tuple[str, str, Callable[[], float]]]:
        s = self.state
        sig: list[tuple[str, str, Callable[[], float]]] = []

        def add(name: str, getter: Callable[[], float], unit: str | None = None) -> None:
            sig.append((name, unit or _units(name), getter))

        if not self.telemetry:
            for k, name in enumerate(VEHICLE_INPUTS):
                add(name, lambda k=k: float(s.veh_in[k]))
            add("speed_mps", lambda: float(s.veh[VEHICLE_INDEX["speed_mps"]]))
            add("vehicle_pos_x_m", lambda: float(s.veh[VEHICLE_INDEX["pos_x_m"]]))
            add("vehicle_pos_y_m", lambda: float(s.veh[VEHICLE_INDEX["pos_y_m"]]))
        for k, a in enumerate(AXES):
            add(f"vehicle_f_{a}_mps2", lambda k=k: float(s.veh[k]))
        for k, a in enumerate(AXES):
            add(f"vehicle_omega_{a}_radps", lambda k=k: float(s.veh[3 + k]))
        for k, n in enumerate(POSE_NAMES):
            add(f"setpoint_{n}", lambda k=k: float(s.pose_cmd[k]))
        for k, n in enumerate(POSE_NAMES):
            add(f"platform_{n}", lambda k=k: float(s.plat[k]))
        for k, n in enumerate(("vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps",
                               "yaw_rate_radps")):
            add(f"platform_{n}", lambda k=k: float(s.plat[6 + k]))
        for i in range(6):
            add(f"leg{i + 1}_len_cmd_m", lambda i=i: float(s.legs_cmd[i]))
        for i in range(6):
            add(f"leg{i + 1}_len_m", lambda i=i: float(s.plat[LEG_SLICE.start + i]))
        for i in range(6):
            add(f"leg{i + 1}_vel_mps", lambda i=i: float(s.plat[LEG_SLICE.start + 6 + i]))
        for i in range(6):
            add(f"leg{i + 1}_acc_mps2", lambda i=i: float(s.plat[LEG_SLICE.start + 12 + i]))
        for k, a in enumerate(AXES):
            add(f"platform_f_{a}_mps2", lambda k=k: float(s.plat[HEAD_SLICE.start + k]))
        for k, a in enumerate(AXES):
            add(f"platform_omega_{a}_radps", lambda k=k: float(s.plat[HEAD_SLICE.start + 3 + k]))
        for k, a in enumerate(AXES):
            add(f"felt_vehicle_f_{a}_mps2", lambda k=k: float(s.felt_veh_f[k]))
        for k, a in enumerate(AXES):
            add(f"felt_platform_f_{a}_mps2", lambda k=k: float(s.felt_plat_f[k]))
        for k, a in enumerate(AXES):
            add(f"felt_vehicle_omega_{a}_radps", lambda k=k: float(s.felt_veh_w[k]))
        for k, a in enumerate(AXES):
            add(f"felt_platform_omega_{a}_radps", lambda k=k: float(s.felt_plat_w[k]))
        add("cueing_solve_ms", lambda: float(s.solve_ms), "ms")
        add("platform_limit_flags", lambda: float(s.limit_flags), "1")
        if self.remote:
            add("node_state", lambda: float(self._remote_state_index), "1")
        else:
            add("node_state", lambda: float(NODE_STATES.index(self.node.state)), "1")
        return sig

    def _row(self) -> list:
        """Every value of :meth:`_signals` at once, in its order (the recorder's ``row``; the
        recorder checks it against the getters on the first row of the run)."""
        s = self.state
        veh, plat = s.veh, s.plat
        row: list = []                      # extend(), not +=: a list += ndarray would broadcast
        if not self.telemetry:
            row.extend(s.veh_in)
            row.extend((veh[_I_SPEED], veh[_I_POS_X], veh[_I_POS_Y]))
        row.extend(veh[0:6])                # head specific force, angular velocity
        row.extend(s.pose_cmd)
        row.extend(plat[0:12])              # pose, rates
        row.extend(s.legs_cmd)
        row.extend(plat[12:36])             # leg lengths, velocities, accelerations; head f, omega
        row.extend(s.felt_veh_f)
        row.extend(s.felt_plat_f)
        row.extend(s.felt_veh_w)
        row.extend(s.felt_plat_w)
        row.append(s.solve_ms)
        row.append(s.limit_flags)
        row.append(self._remote_state_index if self.remote else NODE_STATES.index(self.node.state))
        return row

    # ------------------------------------------------------------------ running
    def run(self, run_dir: Path) -> dict[str, Any]:
        """Run the scenario, write every output into ``run_dir``, return the summary.

        The run keeps BLAS (numpy/scipy's OpenBLAS) to one thread: the bench is a single-core
        loop (DESIGN.md §4), and on the small matrices of the MPC a second BLAS thread only
        adds wake-up latency (a 36x36 LU back-substitution: ~10x slower with two threads)."""
        from threadpoolctl import threadpool_limits

        with threadpool_limits(limits=1, user_api="blas"):
            return self._run(run_dir)

    def _run(self, run_dir: Path) -> dict[str, Any]:
        import tomli_w

        cfg = self.cfg
        run_dir = Path(run_dir)
        (run_dir / "config.toml").write_text(tomli_w.dumps(_json_safe_toml(cfg.to_dict())))
        self._status_frames = 0
        result = None
        summary: dict[str, Any] = {}
        wall0 = time.perf_counter()
        try:
            self.link.start_log(run_dir / f"can.{cfg.link.log_format}")
            self._perc_veh = Perception(VestibularParams(), cfg.run.perception_period_s)
            self._perc_plat = Perception(VestibularParams(), cfg.run.perception_period_s)
            self._perc_veh.reset(self.state.veh[0:3] if np.all(np.isfinite(self.state.veh[0:3])) else None)
            self._perc_plat.reset(self.state.plat[HEAD_SLICE])
            ex = Execution(self.dt_s, clock=(RealTime(overrun=cfg.run.overrun_policy) if cfg.run.realtime
                                             else AsFastAsPossible()))
            self.execution = ex
            if self.faults is not None:
                ex.add_manipulator(self.faults)
            if self.telemetry:
                self.state.motion = self.scenario.motion_at(0.0)
                self._telemetry(0, -self.dt_s, self.dt_s)
                ex.add_block(FunctionBlock("telemetry", 1, self._telemetry))
            else:
                self._driver_model = self.scenario.make_driver()
                ex.add_block(FunctionBlock("driver", self.cue_ticks, self._driver))
                ex.add_block(FunctionBlock("vehicle", 1, self._vehicle_step))
            self._perc_veh.reset(self.state.veh[0:3])
            ex.add_block(FunctionBlock("cueing", self.cue_ticks, self._cueing))
            ex.add_block(FunctionBlock("link_tx", 1, self._link_tx))
            if self.remote:
                ex.add_block(FunctionBlock("remote_platform", 1, self._remote_platform))
            else:
                ex.add_block(FunctionBlock("node", 1, self._node))
                ex.add_block(FunctionBlock("platform", 1, self._platform_step))
            ex.add_block(FunctionBlock("perception", self.perc_ticks, self._perception,
                                       offset_ticks=self.perc_ticks - 1))
            recorder = TraceRecorder(run_dir / "trace.csv", self._signals(), self.rec_ticks, row=self._row)
            ex.add_observer(recorder)
            if self.progress:
                ex.add_observer(_Progress(self, self.duration_s))
            result = ex.run(self.n_ticks)
        except KeyboardInterrupt:
            summary = {"status": "interrupted", "reason": "interrupted (Ctrl-C) while setting up"}
        except HilError as exc:
            summary = {"status": "failed", "reason": str(exc)}
        finally:
            self.close()
        wall = time.perf_counter() - wall0
        if result is not None:
            summary = self._summary(run_dir, result)
        else:
            summary = {**summary, "sim_time_s": 0.0, "wall_time_s": wall, "realtime_factor": 0.0}
        summary.update({"scenario": self.scenario.name, "config_hash": cfg.digest(), "versions": _versions(),
                        "config_file": cfg.source})
        (run_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2, sort_keys=False) + "\n")
        try:
            from hil.analysis.report import write_report
            write_report(run_dir)
        except Exception as exc:  # noqa: BLE001 - a report problem must not lose the run's data
            summary.setdefault("warnings", []).append(f"report not written: {exc}")
            (run_dir / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2) + "\n")
        return summary

    def _summary(self, run_dir: Path, result) -> dict[str, Any]:
        from hil.analysis.evaluation import compute_metrics

        cfg = self.cfg
        summary: dict[str, Any] = {"status": result.status, "reason": result.reason,
                                   "sim_time_s": result.sim_time_s, "wall_time_s": result.wall_time_s,
                                   "realtime_factor": result.realtime_factor}
        metrics: dict[str, Any] = {}
        try:
            names, units, data = read_trace(run_dir / "trace.csv")
            col = {n: data[:, k] for k, n in enumerate(names)}
            if data.shape[0] >= 3:
                def stack(fmt: str, keys=AXES) -> np.ndarray:
                    return np.column_stack([col[fmt.format(a)] for a in keys])
                felt = {"vehicle_f": stack("felt_vehicle_f_{}_mps2"), "vehicle_omega": stack("felt_vehicle_omega_{}_radps"),
                        "platform_f": stack("felt_platform_f_{}_mps2"),
                        "platform_omega": stack("felt_platform_omega_{}_radps")}
                rate_names = ("vel_x_mps", "vel_y_mps", "vel_z_mps", "roll_rate_radps", "pitch_rate_radps",
                              "yaw_rate_radps")
                metrics = compute_metrics(
                    col["time_s"], stack("vehicle_f_{}_mps2"), stack("vehicle_omega_{}_radps"),
                    stack("platform_f_{}_mps2"), stack("platform_omega_{}_radps"),
                    stack("platform_{}", POSE_NAMES), rates=stack("platform_{}", rate_names),
                    platform_cfg=self.platform_cfg,
                    legs_m=np.column_stack([col[f"leg{i}_len_m"] for i in range(1, 7)]),
                    solve_time_s=[x / 1e3 for x in self.solve_ms], statuses=list(self._status_list()),
                    felt=felt)
        except HilError as exc:
            metrics = {"error": str(exc)}
        summary["metrics"] = metrics
        solve = np.asarray(self.solve_ms) if self.solve_ms else np.zeros(1)
        summary["cueing"] = {"algorithm": cfg.cueing.algorithm, "period_s": cfg.cueing.period_s,
                             "steps": len(self.solve_ms),
                             "solve_ms": {"p50": float(np.percentile(solve, 50)),
                                          "p99": float(np.percentile(solve, 99)), "max": float(solve.max())},
                             "status_counts": dict(self.statuses), "setpoints_outside_stroke": self.ik_clamped,
                             "deadline_misses": self.deadline_misses, "exceptions": self.cueing_exceptions}
        counts = getattr(self.algorithm, "solver_counts", None)
        if counts is not None:             # MPC: group QPs solved by the hot start and by PIQP
            summary["cueing"]["qp_solves"] = {k: int(v) for k, v in sorted(counts.items())}
        elapsed = max(result.sim_time_s, self.dt_s)
        link = self.link.stats.to_dict(elapsed)
        if self.remote:
            # What the remote node reported in its last PlatformStatus (its counters are 8-bit).
            node = {**self.remote_status, "source": "PlatformStatus frames",
                    "frames_rejected_total": sum(self.remote_status["frames_rejected"].values()),
                    "faults": [{"name": f.lower(), "t_s": None} for f in self.remote_status.get("active_faults", [])],
                    "feedback_frames_rejected": self.feedback_rejected,
                    "fk_failures": self.feedback_platform.fk_failures}
            nlink = {"frames_sent": 0, "frames_received": 0, "send_errors": 0, "bus_load": 0.0}
        else:
            node = self.node.status().to_dict()
            nlink = self.node_link.stats.to_dict(elapsed)
        summary["link"] = {"interface": cfg.link.interface, "bitrate": cfg.link.bitrate,
                           "setpoint_rate_hz": cfg.link.setpoint_rate_hz,
                           # frames put on the bus (bench setpoints/commands + node status/feedback)
                           "frames_sent": link["frames_sent"] + nlink["frames_sent"],
                           "frames_received": link["frames_received"] + nlink["frames_received"],
                           "frames_rejected": node["frames_rejected_total"],
                           "send_errors": link["send_errors"] + nlink["send_errors"],
                           # the bench endpoint counts every frame on the bus once (sent or received)
                           "bus_load": link["bus_load"],
                           "bench": link, "node": nlink}
        summary["platform_node"] = node
        summary["fmu_retries"] = dict(self.fmu_retries)
        if self.safe_stop is not None:
            summary["safe_stop"] = dict(self.safe_stop)
        if self.faults is not None:
            summary["faults"] = self.faults.summary()
        summary["master"] = result.summary()
        if cfg.run.realtime:
            clock = summary["master"]["clock"]
            summary["realtime"] = {"deadline_misses": clock["overruns"], "policy": clock["policy"],
                                   "jitter_p50_us": clock["jitter_p50_us"], "jitter_p99_us": clock["jitter_p99_us"],
                                   "jitter_max_us": clock["jitter_max_us"]}
        summary["limits"] = {"pos_min": self.platform_cfg.pos_min, "pos_max": self.platform_cfg.pos_max,
                             "len_min_m": self.platform_cfg.len_min_m, "len_max_m": self.platform_cfg.len_max_m}
        return summary

    def _status_list(self):
        for status, n in self.statuses.items():
            for _ in range(n):
                yield status

    def close(self) -> None:
        while self._closers:
            fn = self._closers.pop()
            try:
                fn()
            except Exception:  # noqa: BLE001 - closing must never hide the run's own outcome
                pass


def _json_safe_toml(d: Any) -> Any:
    """TOML has no null: drop None values."""
    if isinstance(d, dict):
        return {k: _json_safe_toml(v) for k, v in d.items() if v is not None}
    if isinstance(d, (list, tuple)):
        return [_json_safe_toml(v) for v in d]
    return d


VEHICLE_INDEX = {n: k for k, n in enumerate(VEHICLE_OUTPUTS)}
_I_SPEED, _I_POS_X, _I_POS_Y = VEHICLE_INDEX["speed_mps"], VEHICLE_INDEX["pos_x_m"], VEHICLE_INDEX["pos_y_m"]
LEG_SLICE = slice(12, 18)
HEAD_SLICE = slice(30, 33)
NODE_STATES = ("off", "parked", "engaging", "engaged", "parking", "fault")


def fmu_file(cfg: BenchConfig, which: str, config_dir: Path | None) -> Path:
    """The .fmu of the ``vehicle`` or ``platform`` role: built on demand for "builtin", else the path."""
    spec = getattr(cfg, which)
    if spec.fmu == "builtin":
        from hil.fmi.build import ensure_fmu
        return ensure_fmu({"vehicle": "vehicle", "platform": "stewart_platform"}[which], spec.fmi_version)
    path = resolve_path(spec.fmu, config_dir)
    if not path.is_file():
        raise FmuError(f"{cfg.source}: {which}.fmu: FMU file not found: {path}")
    return path


def open_vehicle_slave(cfg: BenchConfig, config_dir: Path | None, initial_speed_mps: float = 0.0):
    """The vehicle FMU of ``cfg`` by role names (hil.fmi.mapping: our FMU as is, a third-party one mapped)."""
    from hil.fmi.mapping import open_role_slave

    return open_role_slave(fmu_file(cfg, "vehicle", config_dir), "vehicle", cfg.vehicle.mapping,
                           parameters=cfg.vehicle.parameters, instance_name="vehicle", file=cfg.source,
                           default_parameters={"initial_speed_mps": float(initial_speed_mps)})


def open_platform_slave(cfg: BenchConfig, platform_cfg: PlatformConfig, config_dir: Path | None):
    """The platform FMU by role names, its geometry parameters from the geometry file; (slave, path)."""
    from hil.fmi.mapping import open_role_slave

    path = fmu_file(cfg, "platform", config_dir)
    slave = open_role_slave(path, "platform", cfg.platform.mapping, parameters=cfg.platform.parameters,
                            instance_name="platform", variant=cfg.platform.variant, platform_cfg=platform_cfg,
                            file=cfg.source, default_parameters=platform_cfg.fmu_parameters())
    return slave, path


def run_bench(cfg: BenchConfig, out: str | Path | None = None, *, progress: bool = False) -> tuple[Path, dict]:
    """Build the bench from ``cfg``, run it into a new run folder, return (folder, summary)."""
    bench = Bench(cfg, progress=progress)      # config and FMU errors surface here, before any folder
    try:
        run_dir = new_run_dir(cfg, out)
    except BaseException:
        bench.close()
        raise
    summary = bench.run(run_dir)
    return run_dir, summary
