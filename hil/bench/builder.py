"""The builder: a :class:`~hil.config.bench.BenchConfig` in, the bench's parts and graph out.

:func:`build` opens everything a run needs, in this order, so that a bad config or FMU fails
before any run folder exists: scenario and platform geometry, the cueing algorithm (its preview
needs checked against the scenario), the FMUs (by role, :mod:`hil.fmi.mapping`), the CAN link and
the platform node, and the fault injector with its wrappers (:mod:`hil.bench.manipulators`).
:func:`graph` then wires the blocks (:mod:`hil.bench.blocks`) in data-flow order.
"""

from __future__ import annotations

import logging
import math
import platform as host_platform
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Callable

import numpy as np

from hil import cueing as _cueing
from hil.bench import blocks
from hil.bench.faults import FaultInjector, FaultsParams
from hil.bench.manipulators import FaultyCueing, FaultyLink, FaultySlave
from hil.bench.state import BenchState
from hil.bench.supervisor import SafetySupervisor
from hil.config import from_dict
from hil.config.bench import BenchConfig, resolve_path
from hil.errors import ConfigError, FmuError, HilError
from hil.platform.kinematics import PlatformConfig, load_platform
from hil.scenario.road_preview import RoadState
from hil.signals import VEHICLE_OUT

_log = logging.getLogger("hil.bench")


def fmu_file(cfg: BenchConfig, which: str, config_dir: Path | None) -> Path:
    """The .fmu of the ``vehicle`` or ``platform`` role: built on demand for "builtin", else the path."""
    spec = getattr(cfg, which)
    if spec.fmu == "builtin":
        from hil.fmi.build import ensure_fmu
        return ensure_fmu({"vehicle": "vehicle", "platform": "stewart_platform"}[which], spec.fmi_version)
    path = resolve_path(spec.fmu, config_dir)
    if not path.is_file():
        raise FmuError(f"{cfg.source}: {which}.fmu: FMU file not found: {path}")
    file_version = fmu_file_version(path)
    if f"{which}.fmi_version" in cfg.explicit and spec.fmi_version != file_version:
        raise ConfigError(f"expected {file_version} (the fmiVersion of {path}: for a .fmu file its own "
                          f"version decides; the key selects the built-in FMU's), found {spec.fmi_version} "
                          f"(remove the key or set it to {file_version})", file=cfg.source,
                          key=f"{which}.fmi_version")
    return path


def fmu_file_version(path: Path) -> int:
    """The FMI major version (2 or 3) of the .fmu at ``path``, from its model description.

    Raises
    ------
    FmuError
        The file is not a readable FMI 2.0 or 3.0 FMU (:func:`hil.fmi.slave.read_model_description`).
    """
    from hil.fmi.slave import read_model_description

    return int(read_model_description(path).fmiVersion.split(".")[0])


def resolved_config(cfg: BenchConfig, fmus: dict[str, Any]) -> BenchConfig:
    """``cfg`` with each ``<role>.fmi_version`` of a .fmu file set to the version of the FMU the run
    opened (``fmus``: :func:`fmus_summary`), so the run's ``config.toml`` says what ran."""
    import dataclasses

    for which in ("vehicle", "platform"):
        spec, run = getattr(cfg, which), fmus.get(which)
        version = (run or {}).get("fmi_version")
        if spec.fmu == "builtin" or version not in ("2.0", "3.0") or int(version[0]) == spec.fmi_version:
            continue
        cfg = dataclasses.replace(cfg, **{which: dataclasses.replace(spec, fmi_version=int(version[0]))})
    return cfg


def fmus_summary(cfg: BenchConfig, parts: "Parts") -> dict[str, Any]:
    """``summary.json`` ``fmus``: per role, the config's ``fmu``, the file run, its FMI version and
    model name (``None`` for a role without an FMU in this process: a remote platform, a
    recorded or live vehicle motion)."""
    out: dict[str, Any] = {}
    for which in ("vehicle", "platform"):
        slave = getattr(parts, which)
        md = getattr(slave, "model_description", None)
        out[which] = None if slave is None else {
            "fmu": getattr(cfg, which).fmu, "file": str(getattr(slave, "path", "")),
            "fmi_version": getattr(slave, "fmi_version", None),
            "model_name": getattr(md, "modelName", None)}
    return out


def open_vehicle_slave(cfg: BenchConfig, config_dir: Path | None, initial_speed_mps: float = 0.0,
                       scenario_file: str | None = None):
    """The vehicle FMU of ``cfg`` by role names (hil.fmi.mapping: our FMU as is, a third-party one mapped).

    ``initial_speed_mps`` (the scenario's, from ``scenario_file``) is the FMU's parameter of that
    name when it declares one; a ``vehicle.parameters`` entry for it is a ConfigError."""
    from hil.fmi.mapping import open_role_slave

    return open_role_slave(fmu_file(cfg, "vehicle", config_dir), "vehicle", cfg.vehicle.mapping,
                           parameters=cfg.vehicle.parameters, instance_name="vehicle", file=cfg.source,
                           default_parameters={"initial_speed_mps": float(initial_speed_mps)},
                           default_keys={"initial_speed_mps": (scenario_file, "initial_speed_mps") if scenario_file
                                         else (None, "the scenario's initial_speed_mps")})


def open_platform_slave(cfg: BenchConfig, platform_cfg: PlatformConfig, config_dir: Path | None):
    """The platform FMU by role names, its geometry parameters from the geometry file; (slave, path).

    A ``platform.parameters`` entry for a parameter the bench sets from the platform file is a
    ConfigError; a platform-file value the FMU refuses names the file and its key."""
    from hil.fmi.mapping import open_role_slave

    path = fmu_file(cfg, "platform", config_dir)
    keys = {n: (f if f is not None or k != "platform.model" else cfg.source, k)
            for n, (f, k) in platform_cfg.fmu_parameter_keys().items()}
    slave = open_role_slave(path, "platform", cfg.platform.mapping, parameters=cfg.platform.parameters,
                            instance_name="platform", variant=cfg.platform.variant, platform_cfg=platform_cfg,
                            file=cfg.source, default_parameters=platform_cfg.fmu_parameters(), default_keys=keys)
    return slave, path


@dataclass
class Parts:
    """Everything one run owns (opened by :func:`build`, closed by :meth:`close`)."""

    cfg: BenchConfig
    scenario: Any
    platform_cfg: PlatformConfig
    dt_s: float
    n_ticks: int
    cue_ticks: int
    rec_ticks: int
    link_ticks: int
    telemetry: bool
    remote: bool
    state: BenchState
    supervisor: SafetySupervisor
    algorithm: Any
    codec: Any
    sender: Any
    node: Any
    link: Any                          # the bench's endpoint (wrapped by FaultyLink under faults)
    node_link: Any = None
    vehicle: Any = None
    platform: Any = None
    injector: FaultInjector | None = None
    #: Where the cueing runs and makes its plans (:mod:`hil.bench.cueing_process`).
    cueing_source: Any = None
    #: ``oracle`` reference: the future known before the run (:mod:`hil.bench.preview`).
    future: Any = None
    #: The cueing algorithm's parameter table, ``reference = "preview"`` resolved for the scenario.
    cueing_params: dict = field(default_factory=dict)
    #: None when the platform reports its drives (the trace's ``leg_force`` and ``drives`` groups),
    #: else why not.
    actuators_absent: str | None = ("remote platform: the bench records no drives across the bus, only the leg "
                                    "forces it hears in the LegForce frames")
    #: A remote platform on a DBC with the LegForce frames: the trace records the leg forces the
    #: bench hears (``state.force``, NaN until the first pair), the ``leg_force`` group alone.
    remote_leg_forces: bool = False
    #: The plan of tick k is applied from tick k + plan_delay_ticks.
    plan_delay_ticks: int = 0
    #: Real time: (loop core, worker core), None where not pinned.
    cores: tuple = (None, None)
    #: ``kind = "udp"`` scenarios: the live source's receiver (bound at build) and stream.
    udp_receiver: Any = None
    udp_stream: Any = None
    #: The live source's block (:mod:`hil.bench.udp_source`), set by :func:`graph`.
    udp_block: Any = None
    #: ``summary.json`` ``fmus``: the FMU file each role ran and its FMI version (:func:`fmus_summary`).
    fmus: dict = field(default_factory=dict)
    closers: list[Callable[[], None]] = field(default_factory=list)

    @property
    def bench_link(self):
        """The bench's own CanLink (not the fault wrapper): stats, log, drain."""
        return self.link.link if isinstance(self.link, FaultyLink) else self.link

    def close(self) -> None:
        """Run every closer, last opened first. A closer that raises does not stop the others
        and does not raise (closing must never hide the run's own outcome): it is logged on the
        ``hil.bench`` logger (warning, with the traceback) naming what it closes."""
        while self.closers:
            fn = self.closers.pop()
            try:
                fn()
            except Exception as exc:  # noqa: BLE001 - logged; the other closers still run
                owner = getattr(fn, "__self__", None)
                what = f"{owner!r} ({getattr(fn, '__qualname__', fn)!s})" if owner is not None else repr(fn)
                if isinstance(exc, (OSError, HilError)):    # a full disk, a device gone: the reason, no traceback
                    _log.warning("closing the run's parts: %s failed: %s", what,
                                 exc.strerror or exc if isinstance(exc, OSError) else exc)
                else:
                    _log.warning("closing the run's parts: %s failed", what, exc_info=True)


def cueing_process(cfg: BenchConfig) -> tuple[str, int]:
    """(``"inline"`` or ``"worker"``, plan delay in cueing periods) of ``cfg``, "auto" resolved.

    ``process = "auto"``: the worker in real time (the loop never waits for the MPC), inline as
    fast as possible (the same trace as ever, and no second process to start for a short run);
    ``plan_delay_periods = -1``: one period with a worker (its time to compute), none inline.
    """
    from hil.bench.plan_block import ORDERED_STORES

    process = cfg.cueing.process
    if process == "auto":
        process = "worker" if cfg.run.realtime and ORDERED_STORES else "inline"
    if process == "worker" and not ORDERED_STORES:
        raise ConfigError(f"cueing.process: the worker's shared-memory plans need a machine that keeps "
                          f"stores in order (x86-64), this is {host_platform.machine()!r}; expected \"inline\" "
                          f"or \"auto\", found \"worker\"", file=cfg.source, key="cueing.process")
    delay = cfg.cueing.plan_delay_periods
    if delay < 0:
        delay = 1 if process == "worker" else 0
    if process == "worker" and cfg.run.realtime and delay == 0:
        raise ConfigError("cueing.plan_delay_periods: expected >= 1 with cueing.process = 'worker' in real "
                          "time (the plan must be due after the worker had time to compute it), found 0",
                          file=cfg.source, key="cueing.plan_delay_periods")
    return process, delay


def _open_cueing_source(parts: Parts, local_algorithm, wrap) -> None:
    """The plan source of ``parts`` (inline, or the worker process started and ready)."""
    from hil.bench.cueing_process import InlineCueing, WorkerCueing, WorkerSpec
    from hil.bench.cueing_process import warm_up as warm_up_cueing
    from hil.cosim.realtime import split_cores

    cfg = parts.cfg
    process, delay = cueing_process(cfg)
    parts.plan_delay_ticks = delay * parts.cue_ticks
    rt = cfg.run.realtime
    params = dict(parts.cueing_params)
    road = parts.scenario.look_ahead if getattr(local_algorithm, "preview_needs", None) == "road" else None
    if process == "inline":
        if rt:
            warm_up_cueing(cfg.cueing.algorithm, params, parts.platform_cfg, cfg.cueing.period_s, file=cfg.source,
                           look_ahead=road)
        parts.cueing_source = InlineCueing(parts.algorithm, parts.platform_cfg, road)
        return
    parts.cores = split_cores() if rt else (None, None)
    prio = cfg.run.realtime_priority
    spec = WorkerSpec(cfg.cueing.algorithm, params, parts.platform_cfg, cfg.cueing.period_s, file=cfg.source,
                      cpu=parts.cores[1], fifo_priority=(max(1, prio - 1) if rt and prio > 0 else None),
                      lock_memory=rt and cfg.run.lock_memory, warm_up=rt, look_ahead=road)
    parts.cueing_source = WorkerCueing(spec, local_algorithm, timeout_s=cfg.cueing.worker_timeout_s, wrap=wrap)
    parts.closers.append(parts.cueing_source.close)


def warm_up(parts: "Parts", ticks: int = 40) -> None:
    """Run a scratch copy of the platform node through an engage and a few setpoints before a
    real-time run starts: its numba code is compiled (or loaded from numba's cache) on first
    call, ~0.1 s inside tick 0 otherwise, a hundred deadlines at once. The run's own node, sender
    and link are not touched."""
    from hil.can import LinkSender
    from hil.node import PlatformNode
    from hil.platform.limits import limit_legs, limit_step, safe_speed

    cfg = parts.cfg
    node = PlatformNode(parts.platform_cfg, parts.node.params, parts.codec)
    sender = LinkSender(parts.codec, base_dt_s=parts.dt_s, setpoint_rate_hz=cfg.link.setpoint_rate_hz)
    legs = [float(x) for x in parts.platform_cfg.neutral_leg_len_m]
    for tick in range(ticks):
        frames = [sender.command_frame("engage")] if tick == 0 else []
        if tick % parts.link_ticks == 0:
            frames.extend(sender.setpoint_frames(tick, legs))
        node.advance(tick, frames, legs_actual_m=legs)
        node.outbox()
    z = [0.0] * 6
    limit_legs(z, z, z, z, z, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.001)
    limit_step(0.0, 0.0, 0.0, 0.0, 0.0, -1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 0.001)
    safe_speed(1.0, 1.0, 0.001)


def build(cfg: BenchConfig) -> Parts:
    """Open every part of the bench described by ``cfg`` (module docstring).

    A :class:`ConfigError` of a part that checks a config key without knowing the config's file
    (the cueing registry's ``cueing.algorithm``, the node's ``node.park_offset_m``) is given the
    config's file here, so every config error names the file and the key path.
    """
    try:
        return _build(cfg)
    except ConfigError as exc:
        raise exc.in_file(cfg.source if cfg.source != "<defaults>" else None) from None


def actuators_absent(slave, cfg: BenchConfig, platform_cfg: PlatformConfig) -> str | None:
    """None when the platform FMU reports its drives (it offers the six leg forces and computes
    them), else the reason the run has no actuator data.

    An FMU with a ``model`` parameter (ours) computes forces only in its ``rigid_body`` model
    (:data:`hil.platform.dynamics.MODELS`); its ``kinematic`` model outputs 0, which is not a
    force. Actuator outputs other than the forces that the FMU lacks are 0 in the trace.
    """
    from hil.fmi.mapping import offered_outputs
    from hil.platform.dynamics import MODELS
    from hil.signals import LEG_FORCE

    if len(offered_outputs(slave, LEG_FORCE)) < len(LEG_FORCE):
        return "the platform FMU offers no leg forces (leg1_force_N ... leg6_force_N)"
    var = getattr(slave, "slave", slave).variables.get("model")      # a RoleSlave's FMU, or the FmuSlave
    if var is not None and var.causality == "parameter":
        model = (cfg.platform.parameters or {}).get("model", MODELS[platform_cfg.model])
        if model == MODELS["kinematic"]:
            return 'platform model "kinematic": the FMU computes no leg forces (it outputs 0)'
    return None


def _build(cfg: BenchConfig) -> Parts:
    from hil.can import CanLink, LinkCodec, LinkSender
    from hil.node import NodeParams, PlatformNode
    from hil.scenario.scenarios import load_scenario

    # every [cueing.<name>] table, the ones not in use too, before anything is opened
    _cueing.check_tables(cfg.cueing, file=cfg.source)
    config_dir = Path(cfg.source).parent if cfg.source != "<defaults>" else None
    scenario = load_scenario(cfg.run.scenario if Path(cfg.run.scenario).suffix != ".toml"
                             else resolve_path(cfg.run.scenario, config_dir))
    platform_cfg = load_platform(resolve_path(cfg.platform.geometry, config_dir), model=cfg.platform.model,
                                 payload=resolve_path(cfg.platform.payload, config_dir) if cfg.platform.payload else None)
    duration_s = cfg.run.duration_s or scenario.duration_s
    if duration_s <= 0:
        raise ConfigError(f"run.duration_s: the scenario {scenario.name!r} has no duration; "
                          "set run.duration_s > 0", file=cfg.source)
    dt = cfg.run.dt_s
    if scenario.kind == "udp" and not cfg.run.realtime:
        raise ConfigError(f"the scenario {scenario.name!r} streams its vehicle motion live over "
                          "UDP and needs a real-time run (hil run --realtime); expected true, found false",
                          file=cfg.source, key="run.realtime")
    telemetry = scenario.kind in ("telemetry", "udp")     # no vehicle FMU: the motion comes recorded or live
    remote = cfg.platform.fmu == "remote"
    link_ticks = int(round(1.0 / (cfg.link.setpoint_rate_hz * dt)))
    codec = LinkCodec(platform_cfg.neutral_leg_len_m)
    # the node's keys checked (and its park pose against the stroke) before any FMU is opened
    node_params = from_dict(NodeParams, {"dt_s": dt, "setpoint_period_s": link_ticks * dt, **cfg.node},
                            key="node", file=cfg.source)
    node = PlatformNode(platform_cfg, node_params, codec)
    cueing_params = _cueing.resolve_params(cfg.cueing.algorithm, cfg.cueing.table(cfg.cueing.algorithm),
                                           scenario, file=cfg.source)      # reference = "preview" resolved
    algorithm = _cueing.create(cfg.cueing.algorithm, cueing_params, platform_cfg, cfg.cueing.period_s,
                               file=cfg.source)
    _cueing.check_preview(algorithm, scenario)      # a reference the scenario cannot serve: an error now
    state = BenchState()
    state.neutral_legs(platform_cfg.neutral_leg_len_m)
    parts = Parts(cfg=cfg, scenario=scenario, platform_cfg=platform_cfg, dt_s=dt,
                  n_ticks=int(round(duration_s / dt)), cue_ticks=int(round(cfg.cueing.period_s / dt)),
                  rec_ticks=int(round(cfg.run.record_period_s / dt)), link_ticks=link_ticks,
                  telemetry=telemetry, remote=remote, state=state,
                  supervisor=SafetySupervisor(state, snapshots=cfg.run.fmu_snapshots), algorithm=algorithm,
                  cueing_params=cueing_params,
                  codec=codec, sender=LinkSender(codec, base_dt_s=dt, setpoint_rate_hz=cfg.link.setpoint_rate_hz),
                  node=None, link=None)
    try:
        if not telemetry:
            parts.vehicle = open_vehicle_slave(cfg, config_dir, scenario.initial_speed_mps, scenario.file)
            parts.closers.append(parts.vehicle.close)
        if scenario.kind == "udp":
            from hil.scenario.live_udp import LiveStream, UdpReceiver
            parts.udp_receiver = UdpReceiver(scenario.udp, file=scenario.file)
            parts.closers.append(parts.udp_receiver.close)
            parts.udp_stream = LiveStream(scenario.udp, cfg.cueing.period_s)
        if getattr(algorithm, "preview_needs", None) == "motion":     # oracle: the future, known now
            from hil.bench.preview import open_loop_future, telemetry_future
            if telemetry:
                parts.future = telemetry_future(scenario, parts.n_ticks, dt, parts.cue_ticks)
            else:
                parts.future = open_loop_future(
                    scenario, lambda: open_vehicle_slave(cfg, config_dir, scenario.initial_speed_mps, scenario.file),
                    parts.n_ticks, dt, parts.cue_ticks, snapshots=cfg.run.fmu_snapshots)
        if not remote:
            parts.platform, _ = open_platform_slave(cfg, platform_cfg, config_dir)
            parts.closers.append(parts.platform.close)
            parts.actuators_absent = actuators_absent(parts.platform, cfg, platform_cfg)
        elif codec.force_ids:
            parts.remote_leg_forces = True
            state.force = [math.nan] * 6
        channel = cfg.link.channel
        if cfg.link.interface == "virtual" and not remote:
            # A private in-process channel per run, so parallel benches never cross-talk.
            # (It must not end in digits: python-can's BLF writer reads trailing digits as a
            # 16-bit channel number.)
            channel = f"{channel}-{id(parts):x}-sil"
        parts.node = node
        if remote:
            feedback_timeout_s(cfg, node_params.status_period_s)     # refused now, before any folder
        parts.link = CanLink(cfg.link.interface, channel, cfg.link.bitrate)
        parts.closers.append(parts.link.close)
        if not remote:
            parts.node_link = CanLink(cfg.link.interface, channel, cfg.link.bitrate)
            parts.closers.append(parts.node_link.close)
        fp = FaultsParams.from_table(cfg.faults, cfg.source)
        if remote and not cfg.run.realtime and fp.link.setpoint_losing_keys():
            # the lock-stepped node advances only on valid setpoint pairs (hil platform-node):
            # a pair lost or corrupted on the way would stall the run until link.remote_timeout_s
            raise ConfigError("a link fault that loses, holds back or corrupts setpoint frames cannot "
                              "be lock-stepped with a remote platform node (it advances on valid "
                              "setpoint pairs only); expected run.realtime = true, found false",
                              file=cfg.source, key=f"faults.link.{fp.link.setpoint_losing_keys()[0]}")
        parts.fmus = fmus_summary(cfg, parts)
        parts.cfg = resolved_config(cfg, parts.fmus)
        if fp.enabled:
            inj = parts.injector = FaultInjector(fp, dt, codec=codec)
            parts.link = FaultyLink(parts.link, inj)
            parts.algorithm = FaultyCueing(algorithm, inj)
            if parts.vehicle is not None:
                parts.vehicle = FaultySlave(parts.vehicle, "vehicle", inj)
            if parts.platform is not None:
                parts.platform = FaultySlave(parts.platform, "platform", inj)
        if cfg.run.realtime:
            warm_up(parts)
        injector = parts.injector
        _open_cueing_source(parts, algorithm,
                            (lambda remote: FaultyCueing(remote, injector)) if injector is not None else None)
    except BaseException:
        parts.close()
        raise
    return parts


def feedback_period_s(realtime: bool, setpoint_period_s: float, status_period_s: float) -> float:
    """The period of a remote platform's leg feedback, s: the sample period of its estimator.

    Lock-stepped, the node answers every setpoint pair (``setpoint_period_s``); in real time it
    reports on its own clock every ``node.status_period_s``. The estimator's filters are
    discretised for this period: a wrong one scales the estimated rates by the ratio and the
    accelerations by its square.
    """
    return float(status_period_s if realtime else setpoint_period_s)


#: ``link.feedback_timeout_s = 0``: this many of the node's status periods.
FEEDBACK_TIMEOUT_PERIODS = 10


def feedback_timeout_s(cfg: BenchConfig, status_period_s: float) -> float:
    """The longest silence of a real-time remote platform's feedback before the run fails, s.

    ``link.feedback_timeout_s``, or for 0 :data:`FEEDBACK_TIMEOUT_PERIODS` status periods of the
    node (``node.status_period_s``: it sends a PlatformStatus and a LegFeedback pair once a
    period, so a healthy node is never silent for more than about one). A timeout shorter than
    one status period would end every run, and is refused."""
    t = float(cfg.link.feedback_timeout_s)
    if t == 0.0:
        return FEEDBACK_TIMEOUT_PERIODS * float(status_period_s)
    if t < status_period_s:
        raise ConfigError(f"expected 0 (auto: {FEEDBACK_TIMEOUT_PERIODS} status periods) "
                          f"or >= node.status_period_s = {status_period_s} s (the node reports once a period), "
                          f"found {t} s", file=cfg.source, key="link.feedback_timeout_s")
    return t


def graph(parts: Parts) -> list:
    """The blocks of one run, in data-flow order, as the master's blocks (``name``, period, step)."""
    from hil.cosim.master import FunctionBlock

    p, s, sup = parts, parts.state, parts.supervisor
    out = []
    driver_block = None
    if p.udp_stream is not None:
        from hil.bench.udp_source import UdpSourceBlock
        from hil.platform.kinematics import inverse_kinematics

        platform_cfg = p.platform_cfg
        p.udp_block = UdpSourceBlock(s, p.udp_receiver, p.udp_stream, sup, p.cue_ticks, p.n_ticks, p.dt_s,
                                     inverse_kinematics=lambda pose: inverse_kinematics(platform_cfg, pose))
        out.append(FunctionBlock("udp", 1, p.udp_block.do_step))
    elif p.telemetry:
        times = np.concatenate([[0.0], np.arange(p.n_ticks) * p.dt_s + p.dt_s])
        samples = p.scenario.telemetry.samples(times)
        cue_times = np.arange(0, p.n_ticks, p.cue_ticks) * p.dt_s + p.dt_s     # t_s + h of each cueing tick
        tele = blocks.TelemetryBlock(s, samples, p.scenario.telemetry.motion_table(cue_times), p.cue_ticks)
        s.veh[blocks.VEH_F] = samples[0, 0:3].tolist()
        s.veh[blocks.VEH_OMEGA] = samples[0, 3:6].tolist()
        s.motion = p.scenario.motion_at(0.0)
        out.append(FunctionBlock("telemetry", 1, tele.do_step))
    else:
        driver_block = blocks.DriverBlock(s, p.scenario.make_driver(), sup)
        out.append(FunctionBlock("driver", p.cue_ticks, driver_block.do_step))
        out.append(FunctionBlock("vehicle", 1, blocks.VehicleBlock(s, p.vehicle, sup).do_step))
    preview = None
    need = getattr(p.algorithm, "preview_needs", None)
    if need in ("motion", "road"):
        # preview[i] is the motion the cueing step i + 1 periods later reads (tested)
        drv = getattr(driver_block, "driver", None)
        path_driver = getattr(drv, "driver", None)         # PathDriver -> its PathFollowingDriver
        i_vx = VEHICLE_OUT.index["vel_x_mps"]
        n_preview = int(p.algorithm.preview_steps)

        def look_ahead(t_s: float):
            """The preview of this cueing period: the scenario's, never the vehicle model's future.
            The road's is its state (eight floats), expanded where the plan is made: in a worker,
            the 1 kHz loop does not pay for it."""
            if need == "road":
                return RoadState.of(path_driver, float(s.veh[i_vx]), t_s)
            return p.future.preview(t_s, n_preview)      # telemetry, or open loop run ahead
        preview = look_ahead
    cue = blocks.CueingBlock(s, p.cueing_source, sup, p.cfg.cueing.period_s, preview, p.telemetry,
                        delay_ticks=p.plan_delay_ticks, wait=not p.cfg.run.realtime,
                        max_late_plans=p.cfg.cueing.max_late_plans, dt_s=p.dt_s,
                        shaper=None if p.udp_block is None else p.udp_block.shape)
    out.append(FunctionBlock("cueing", p.cue_ticks, cue.do_step))
    if p.injector is not None and p.injector.operator_scheduled:
        out.append(FunctionBlock("operator", 1, blocks.OperatorBlock(s, p.injector).do_step))
    out.append(FunctionBlock("link_tx", 1, blocks.LinkTxBlock(s, p.sender, p.link, p.cue_ticks, p.link_ticks,
                                                         p.remote).do_step))
    if p.remote:
        from hil.platform.estimation import LegFeedbackPlatform
        period_s = feedback_period_s(p.cfg.run.realtime, p.link_ticks * p.dt_s, p.node.params.status_period_s)
        remote = blocks.RemotePlatformBlock(s, p.bench_link, p.codec, LegFeedbackPlatform(p.platform_cfg, period_s),
                                       p.platform_cfg, sup, p.link_ticks, not p.cfg.run.realtime,
                                       p.cfg.link.remote_timeout_s, sender=p.sender,
                                       silence_timeout_s=feedback_timeout_s(p.cfg, p.node.params.status_period_s))
        out.append(FunctionBlock("remote_platform", 1, remote.do_step))
        p.remote_block = remote
    else:
        node = blocks.NodeBlock(s, p.node, p.node_link, p.bench_link, sup,
                                private_bus=p.cfg.link.interface == "virtual", forces=p.actuators_absent is None,
                                codec=p.codec)
        out.append(FunctionBlock("node", 1, node.do_step))
        out.append(FunctionBlock("platform", 1, blocks.PlatformBlock(s, p.platform, sup, p.rec_ticks,
                                                                       actuators=p.actuators_absent is None).do_step))
        p.node_block = node
    p.cueing_block = cue
    return out
