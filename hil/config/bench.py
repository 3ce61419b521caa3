"""The bench configuration: one TOML file (``configs/default.toml`` when none is given).

Tables and their keys are the dataclasses below; unknown keys are errors that suggest the near
miss, every value is type-checked, and ``--set key.path=value`` overrides a key with a TOML value
(``--set cueing.algorithm=washout``, ``--set run.duration_s=5``).
"""

from __future__ import annotations

import copy
import hashlib
import json
import tomllib
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any, Literal, Mapping

from hil import REPO_ROOT
from hil.config import check_range, from_dict, load_toml, near_miss, to_dict
from hil.errors import ConfigError

DEFAULT_CONFIG = REPO_ROOT / "configs" / "default.toml"


@dataclass(frozen=True)
class RunParams:
    """``[run]``: what to run and how the master steps."""

    #: Scenario name (a file in configs/scenarios/) or a path to a scenario TOML.
    scenario: str = "double_lane_change"
    #: Simulated duration, s; 0 = the scenario's own duration.
    duration_s: float = 0.0
    #: Master base step, s (vehicle and platform FMUs step at this rate).
    dt_s: float = 0.001
    #: Trace sample period, s (a multiple of dt_s).
    record_period_s: float = 0.01
    #: Step of the nonlinear perception model (felt signals), s: fixed, so the felt signals do not
    #: depend on the trace rate.
    perception_period_s: float = 0.01
    #: Pace the run to the wall clock (``--realtime``).
    realtime: bool = False
    #: What to do when a real-time tick misses its deadline.
    overrun_policy: Literal["continue", "skip", "stop"] = "continue"
    #: Real time: SCHED_FIFO priority asked for the loop (the cueing worker one below); 0 = the
    #: normal policy. Refused without the privilege: printed once, the run goes on.
    realtime_priority: int = 50
    #: Real time: ``mlockall`` the loop's and the worker's memory during the run.
    lock_memory: bool = True
    #: Real time: the loop sleeps until this long before each tick's deadline, then spins to it, s
    #: (``docs/realtime.md``: a longer spin tolerates later OS wake-ups; at least 5 % of each
    #: period must stay asleep, or the kernel's SCHED_FIFO throttling stalls the loop 50 ms a second).
    spin_s: float = 0.0002
    #: Folder under which each run gets its own folder (``--out`` overrides the whole path).
    runs_dir: str = "runs"
    #: Snapshot each FMU's state before every step so that a real ``Discard`` can be rolled back
    #: and retried (costs a get/free of the FMU state per step; injected discards always work).
    fmu_snapshots: bool = False
    #: Trace file format of the run folder: ``trace.csv`` (+ units sidecar), ``trace.mf4``
    #: (ASAM MDF4: every signal with its unit, the config hash and versions in the header), or both.
    trace_format: Literal["csv", "mf4", "both"] = "csv"
    #: Write ``report.html`` and its plots into the run folder after the run (about 2 s of
    #: matplotlib a run); false skips them (batch runs, tests), ``hil report RUN_DIR`` writes them
    #: later from the trace.
    report: bool = True

    def __post_init__(self) -> None:
        for key in ("scenario", "runs_dir"):
            if not getattr(self, key).strip():
                raise ValueError(f"{key}: expected a name or a path, found an empty string")
        check_range("duration_s", self.duration_s, 0.0, 36000.0, unit="s")
        check_range("dt_s", self.dt_s, 1e-4, 0.01, unit="s")
        check_range("realtime_priority", self.realtime_priority, 0, 99)
        check_range("spin_s", self.spin_s, 0.0, self.dt_s, unit="s")
        check_range("record_period_s", self.record_period_s, self.dt_s, 1.0, unit="s")
        _check_multiple("record_period_s", self.record_period_s, self.dt_s)
        check_range("perception_period_s", self.perception_period_s, self.dt_s, 0.05, unit="s")
        _check_multiple("perception_period_s", self.perception_period_s, self.dt_s)


@dataclass(frozen=True)
class VehicleParams:
    """``[vehicle]``: the vehicle FMU."""

    #: "builtin" (fmus/vehicle, built on demand) or a path to a .fmu.
    fmu: str = "builtin"
    #: The FMI version of the built-in FMU to build and run. A .fmu file's own fmiVersion decides
    #: for it: the run resolves this key to it, and refuses it set (in the config or by --set)
    #: to another version.
    fmi_version: Literal[2, 3] = 2
    #: FMU parameter overrides, name -> value.
    parameters: dict[str, Any] = field(default_factory=dict)
    #: Role signal -> FMU variable for a third-party FMU (see hil.fmi.mapping); empty: our own names.
    mapping: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class PlatformParams:
    """``[platform]``: the platform FMU and the geometry file shared with the kinematics."""

    #: "builtin" (fmus/stewart_platform), a path to a .fmu, or "remote": no platform FMU in this
    #: process; the platform (``hil platform-node`` or real hardware) answers on the CAN bus.
    fmu: str = "builtin"
    #: As ``vehicle.fmi_version``: the built-in FMU's version; a .fmu file's own decides for it.
    fmi_version: Literal[2, 3] = 2
    #: Geometry and limits file (relative paths are relative to the repository root).
    geometry: str = "configs/platform/moog_6dof2000e.toml"
    parameters: dict[str, Any] = field(default_factory=dict)
    #: Role signal -> FMU variable for a third-party FMU (see hil.fmi.mapping); empty: our own names.
    mapping: dict[str, Any] = field(default_factory=dict)
    #: What the platform FMU takes: six leg-length setpoints ("legs") or a 6-DOF pose ("pose").
    variant: Literal["legs", "pose"] = "legs"
    #: Our platform FMU's model (its ``model`` parameter): "rigid_body" (the payload as a rigid
    #: body driven by six electric cylinders under cascade drives; needs the geometry file's
    #: [payload] and [actuator]) or "kinematic" (ideal leg servos with stroke, velocity and
    #: acceleration limits: no forces, faster).
    model: Literal["kinematic", "rigid_body"] = "rigid_body"
    #: A payload file whose [payload] replaces the geometry file's (e.g.
    #: "configs/platform/payload_heavy_offcentre.toml"); empty: the geometry file's own.
    payload: str = ""

    def __post_init__(self) -> None:
        for key in ("fmu", "geometry"):
            if not getattr(self, key).strip():
                raise ValueError(f"{key}: expected a path{' or builtin' if key == 'fmu' else ''}, found an empty string")


#: The cueing algorithms, declared once: name -> factory, a ``"module:attribute"`` string or a callable
#: ``factory(params, platform, dt_s, *, file)``. This dict *is* the registry of :mod:`hil.cueing`
#: (``hil.cueing.register`` adds to it, ``hil.cueing.create`` builds from it) and the list of the
#: config's ``[cueing.<name>]`` tables. It is declared here, in layer 0, because the schema needs the
#: names and ``hil.config`` may not import ``hil.cueing`` (layer 2): the factories are named as data
#: and imported only by ``hil.cueing`` when an algorithm is built. Each table is validated by its
#: algorithm's own parameter class (errors name ``cueing.<name>.<key>`` and the file): every table
#: that sets a key, in use or not, by :func:`hil.cueing.check_tables`, which the bench's builder
#: and the suite loader call on a loaded config before anything runs; here the schema checks the
#: algorithm name and that each table is a table.
CUEING_ALGORITHMS: dict[str, Any] = {
    "washout": "hil.cueing.washout:create",
    "mpc": "hil.cueing.mpc:create",
    "optimal_washout": "hil.cueing.optimal_washout:create",
    "adaptive_washout": "hil.cueing.adaptive_washout:create",
}
#: The algorithms every installation has: their tables are always written (an algorithm registered
#: at run time writes its table only when it is set or chosen, so a config.toml stays readable by
#: a process that does not register it).
BUILTIN_ALGORITHMS = tuple(CUEING_ALGORITHMS)


def unknown_algorithm(name: str) -> str:
    """The error text for an algorithm name not in :data:`CUEING_ALGORITHMS` (with the near miss)."""
    return (f"unknown cueing algorithm {name!r}{near_miss(name, CUEING_ALGORITHMS)}; "
            f"available: {', '.join(sorted(CUEING_ALGORITHMS))}")


@dataclass(frozen=True)
class CueingParams:
    """``[cueing]``: which algorithm, its period, and each algorithm's own table.

    The algorithm tables (``[cueing.mpc]``, ``[cueing.washout]``, ...) are one per registered
    algorithm (:data:`CUEING_ALGORITHMS`), kept in :attr:`tables` and read with :meth:`table`;
    :meth:`from_table` reads the TOML table, where they sit beside the scalar keys.
    """

    algorithm: str = "mpc"
    #: Cueing period, s (100 Hz by default; a multiple of run.dt_s).
    period_s: float = 0.01
    #: Where the algorithm runs: "inline" (in the 1 kHz loop's thread), "worker" (its own OS
    #: process, on its own core where there are two) or "auto" (worker in real time, inline as
    #: fast as possible; docs/realtime.md).
    process: Literal["auto", "inline", "worker"] = "auto"
    #: The plan computed from the motion of tick k is applied from tick k + plan_delay_periods *
    #: (period ticks); -1 = auto: one period with a worker (its time to compute), none inline.
    plan_delay_periods: int = -1
    #: Real time: consecutive cueing periods whose plan was late before the bench commands park.
    max_late_plans: int = 5
    #: Longest wait for the worker's plan (as fast as possible) or its start-up, s (wall time);
    #: longer ends the run in a safe park (a hung worker).
    worker_timeout_s: float = 10.0
    #: ``[cueing.<name>]`` of every registered algorithm, name -> its parameter table (empty: the
    #: algorithm's defaults). Not a TOML key: the tables are ``cueing``'s sub-tables.
    tables: dict[str, dict[str, Any]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        check_range("period_s", self.period_s, 0.001, 0.1, unit="s")
        check_range("plan_delay_periods", self.plan_delay_periods, -1, 10)
        check_range("max_late_plans", self.max_late_plans, 1, 10_000)
        check_range("worker_timeout_s", self.worker_timeout_s, 0.01, 600.0, unit="s")
        if self.algorithm not in CUEING_ALGORITHMS:
            raise ValueError(f"algorithm: {unknown_algorithm(self.algorithm)}")
        for name in self.tables:
            if name not in CUEING_ALGORITHMS:
                raise ValueError(f"{name}: {unknown_algorithm(name)}")
        object.__setattr__(self, "tables", {name: dict(self.tables.get(name, {})) for name in CUEING_ALGORITHMS})

    def table(self, name: str) -> dict[str, Any]:
        """``[cueing.<name>]`` (empty when the file has none)."""
        return dict(self.tables.get(name, {}))

    @classmethod
    def from_table(cls, data: Mapping[str, Any] | None, *, key: str = "cueing",
                   file: str | None = None) -> "CueingParams":
        """Read the ``[cueing]`` TOML table: its scalar keys and one sub-table per registered
        algorithm. An unknown key names ``cueing.<key>`` and the file, with the near miss among the
        scalar keys and the algorithm names."""
        scalars = [f.name for f in fields(cls) if f.name != "tables"]
        known = sorted([*scalars, *CUEING_ALGORITHMS])
        flat, tables = {}, {}
        for name, value in (data or {}).items():
            if name in CUEING_ALGORITHMS:
                if not isinstance(value, Mapping):
                    raise ConfigError(f"expected a table (the parameters of algorithm {name!r}), found {value!r}",
                                      file=file, key=f"{key}.{name}")
                tables[name] = dict(value)
            elif name in scalars:
                flat[name] = value
            else:
                raise ConfigError(f"unknown key{near_miss(name, known)}; known keys: {', '.join(known)}",
                                  file=file, key=f"{key}.{name}")
        return from_dict(cls, {**flat, "tables": tables}, key=key, file=file)

    def to_table(self) -> dict[str, Any]:
        """The TOML shape :meth:`from_table` reads (the algorithm tables beside the scalar keys)."""
        d = {f.name: to_dict(getattr(self, f.name)) for f in fields(self) if f.name != "tables"}
        tables = {k: v for k, v in self.tables.items() if v or k in BUILTIN_ALGORITHMS or k == self.algorithm}
        return {**d, **to_dict(tables)}


@dataclass(frozen=True)
class LinkParams:
    """``[link]``: the CAN bus between the bench and the platform node."""

    #: Any python-can interface: "virtual" (default, in-process), "socketcan", "pcan", ...
    interface: str = "virtual"
    channel: str = "hil"
    bitrate: int = 1_000_000
    #: Setpoint frame rate (two frames per setpoint), Hz; a divisor of 1/run.dt_s.
    setpoint_rate_hz: float = 1000.0
    #: CAN log format of the run folder: Vector BLF or ASC (python-can writers), or an ASAM MDF4
    #: bus-logging file (``can.mf4``, CAN_DataFrame channel group with the DBC attached).
    log_format: Literal["blf", "asc", "mf4"] = "blf"
    #: ``platform.fmu = "remote"``, lock-stepped: longest wait for the node's feedback, s (wall time).
    remote_timeout_s: float = 5.0
    #: ``platform.fmu = "remote"`` in real time: the run ends ``failed`` (park and e-stop sent)
    #: when no valid PlatformStatus, or no LegFeedback pair, has come for longer than this, s;
    #: 0 = ten of the node's status periods (``node.status_period_s``, 100 ms by default).
    feedback_timeout_s: float = 0.0

    def __post_init__(self) -> None:
        check_range("bitrate", self.bitrate, 10_000, 8_000_000, unit="bit/s")
        check_range("setpoint_rate_hz", self.setpoint_rate_hz, 1.0, 10_000.0, unit="Hz")
        check_range("remote_timeout_s", self.remote_timeout_s, 0.01, 600.0, unit="s")
        check_range("feedback_timeout_s", self.feedback_timeout_s, 0.0, 60.0, unit="s")


#: Felt channel names (the score's channels; hil.analysis.evaluation.CHANNELS is this tuple).
FELT_CHANNELS = ("felt_f_x", "felt_f_y", "felt_f_z", "felt_omega_x", "felt_omega_y", "felt_omega_z")


@dataclass(frozen=True)
class SicknessParams:
    """``[metrics.sickness]``: the 6-DOF subjective-vertical-conflict (SVC) sickness model
    (:mod:`hil.sickness`, ``docs/metrics.md`` "Motion sickness").

    Defaults: the parameter set IN1 of Inoue, Liu & Wada (SAE 2023-01-0176). Declared here, in
    layer 0, because the config schema validates the table when the file is read (an unknown key
    or a value out of range names ``metrics.sickness.<key>`` and the file); :mod:`hil.sickness`
    uses this class as its parameter set. The role of each gain in the model's equations is in
    :mod:`hil.sickness`.
    """

    #: K_a: otolith-conflict gain of the acceleration estimate (proportional), dimensionless.
    k_a: float = 0.1
    #: K_ω: canal-conflict gain of the angular-velocity estimate, dimensionless.
    k_omega: float = 0.1
    #: K_ωc: vertical-conflict gain of the angular-velocity estimate, 1/s.
    k_omega_c_per_s: float = 10.0
    #: K_vc: vertical-conflict gain of the acceleration estimate (integral), 1/s.
    k_v_c_per_s: float = 5.0
    #: K_ac: otolith-conflict gain of the acceleration estimate (integral), 1/s.
    k_a_c_per_s: float = 0.5
    #: τ_d: semicircular-canal time constant, s (canals and their internal model).
    tau_d_s: float = 7.0
    #: τ_a: leak time constant of the integral part of the acceleration estimate, s.
    tau_a_s: float = 190.0
    #: τ: low-pass time constant that separates the vertical from the specific force, s.
    tau_lp_s: float = 2.0
    #: P: the MSI the conflict tends to when it is large and lasts, %.
    p_pct: float = 85.0
    #: τ_I: time constant of the second-order lag from the conflict to the MSI, s.
    tau_i_s: float = 720.0
    #: b: conflict at which the Hill function is 1/2, m/s².
    b_mps2: float = 0.5
    #: n: exponent of the Hill function.
    hill_n: float = 2.0

    def __post_init__(self) -> None:
        for name in ("k_a", "k_omega", "k_omega_c_per_s", "k_v_c_per_s", "k_a_c_per_s"):
            check_range(name, getattr(self, name), 0.0, 1e3)
        check_range("tau_d_s", self.tau_d_s, 0.0, 1e3, lo_open=True, unit="s")
        check_range("tau_a_s", self.tau_a_s, 0.0, 1e6, lo_open=True, unit="s")
        check_range("tau_lp_s", self.tau_lp_s, 0.0, 1e3, lo_open=True, unit="s")
        check_range("p_pct", self.p_pct, 0.0, 100.0, lo_open=True, unit="%")
        check_range("tau_i_s", self.tau_i_s, 0.0, 1e5, lo_open=True, unit="s")
        check_range("b_mps2", self.b_mps2, 0.0, 100.0, lo_open=True, unit="m/s^2")
        check_range("hill_n", self.hill_n, 0.5, 10.0)


@dataclass(frozen=True)
class MetricsParams:
    """``[metrics]``: how a run is scored (``docs/metrics.md``)."""

    #: Felt channel -> weight of the score's weighted mean (felt_f_x ... felt_omega_z); channels
    #: left out weigh 0. Empty: every channel weighs 1 (hil.analysis.evaluation.DEFAULT_SCORE_WEIGHTS).
    score_weights: dict[str, float] = field(default_factory=dict)
    #: ``[metrics.sickness]``: the sickness model's parameters (defaults: IN1).
    sickness: SicknessParams = field(default_factory=SicknessParams)

    def __post_init__(self) -> None:
        for name, w in self.score_weights.items():
            if name not in FELT_CHANNELS:
                raise ValueError(f"score_weights: unknown channel {name!r}{near_miss(name, FELT_CHANNELS)}; "
                                 f"channels: {', '.join(FELT_CHANNELS)}")
            if not (isinstance(w, (int, float)) and not isinstance(w, bool) and 0 <= w <= 1e6):
                raise ValueError(f"score_weights.{name}: expected a number in [0, 1e6], found {w!r}")
        if self.score_weights and not sum(self.score_weights.values()) > 0:
            raise ValueError("score_weights: expected at least one weight > 0")


@dataclass(frozen=True)
class BenchConfig:
    """The whole bench configuration."""

    run: RunParams = field(default_factory=RunParams)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    platform: PlatformParams = field(default_factory=PlatformParams)
    cueing: CueingParams = field(default_factory=CueingParams)
    link: LinkParams = field(default_factory=LinkParams)
    metrics: MetricsParams = field(default_factory=MetricsParams)
    #: ``[node]``: platform-node parameters (hil.node.node.NodeParams).
    node: dict[str, Any] = field(default_factory=dict)
    #: ``[faults]``: fault injection (empty: none).
    faults: dict[str, Any] = field(default_factory=dict)
    #: Where the config came from (not a key).
    source: str = field(default="<defaults>", compare=False)
    #: The dotted keys the user set: in the config file given, a ``--params`` fragment or by
    #: ``--set`` (not a key; the built-in default file's keys are not among them).
    explicit: frozenset[str] = field(default=frozenset(), compare=False, repr=False)

    def __post_init__(self) -> None:
        try:
            _check_multiple("cueing.period_s", self.cueing.period_s, self.run.dt_s)
            _check_multiple("1/link.setpoint_rate_hz", 1.0 / self.link.setpoint_rate_hz, self.run.dt_s)
        except ValueError as exc:
            raise ConfigError(str(exc), file=self.source) from None

    def to_dict(self) -> dict[str, Any]:
        d = to_dict(self)
        d.pop("source", None)
        d.pop("explicit", None)
        d["cueing"] = self.cueing.to_table()
        return d

    def digest(self) -> str:
        """SHA-256 of the resolved config (for summary.json)."""
        return hashlib.sha256(json.dumps(self.to_dict(), sort_keys=True).encode()).hexdigest()


def _check_multiple(name: str, value: float, base: float) -> None:
    n = round(value / base)
    if n < 1 or abs(n * base - value) > 1e-9 * max(1.0, value):
        raise ValueError(f"{name}: expected a whole multiple of the base step {base} s, found {value}")


def parse_set(item: str) -> tuple[list[str], Any]:
    """``"a.b=value"`` -> (["a", "b"], value), the value read as TOML (a bare word is a string)."""
    if "=" not in item:
        raise ConfigError(f"--set expects key.path=value, found {item!r}")
    key, _, raw = item.partition("=")
    key = key.strip()
    if not key:
        raise ConfigError(f"--set expects key.path=value, found {item!r}")
    try:
        value = tomllib.loads(f"v = {raw}")["v"]
    except tomllib.TOMLDecodeError:
        value = raw
    return key.split("."), value


def apply_sets(data: dict[str, Any], sets: list[str]) -> dict[str, Any]:
    data = copy.deepcopy(data)
    for item in sets:
        path, value = parse_set(item)
        node = data
        for part in path[:-1]:
            node = node.setdefault(part, {})
            if not isinstance(node, dict):
                raise ConfigError(f"--set {item}: {part!r} is not a table")
        node[path[-1]] = value
    return data


def merge_tables(base: Mapping[str, Any], over: Mapping[str, Any]) -> dict[str, Any]:
    """``base`` with ``over`` merged in, table by table (a value of ``over`` replaces the one in
    ``base``; nested tables merge recursively)."""
    out = copy.deepcopy(dict(base))
    for key, value in over.items():
        if isinstance(value, Mapping) and isinstance(out.get(key), Mapping):
            out[key] = merge_tables(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def load_params_fragment(path: str | Path) -> dict[str, Any]:
    """Read a ``--params`` TOML fragment (e.g. what ``hil tune`` writes: ``[cueing.mpc]`` keys).

    Only the config's tables may appear; ``[cueing]``, ``[metrics]`` and ``[node]`` are the usual
    ones. A missing file, bad TOML or unknown table is a :class:`ConfigError` naming the file.
    """
    path = Path(path)
    data = load_toml(path)
    _check_tables(data, path)
    return data


_TABLES = {"run", "vehicle", "platform", "cueing", "link", "metrics", "node", "faults"}


def _check_tables(data: Mapping[str, Any], path: Path) -> None:
    """Every top-level key of ``data`` is one of the config's tables, and a table."""
    for key, value in data.items():
        if key not in _TABLES:
            raise ConfigError(f"unknown table{near_miss(key, _TABLES)}; known tables: {', '.join(sorted(_TABLES))}",
                              file=str(path), key=key)
        if not isinstance(value, Mapping):
            raise ConfigError(f"expected a table, found {value!r}", file=str(path), key=key)


def load_bench_config(path: str | Path | None = None, sets: list[str] | None = None,
                      params: str | Path | Mapping[str, Any] | None = None) -> BenchConfig:
    """Read a bench config (``None``: the built-in default), merge a ``--params`` fragment (a
    TOML file or a mapping, see :func:`load_params_fragment`), apply ``--set`` overrides (in that
    order: file < params < sets), validate."""
    given = path is not None
    path = Path(path) if path is not None else DEFAULT_CONFIG
    data = load_toml(path)
    explicit = set(_dotted_keys(data)) if given else set()
    if isinstance(params, (str, Path)):
        path = Path(f"{path} (with --params {params})")
    if params is not None:
        fragment = params if isinstance(params, Mapping) else load_params_fragment(params)
        explicit |= set(_dotted_keys(fragment))
        data = merge_tables(data, fragment)
    for item in sets or []:
        keys, value = parse_set(item)
        explicit |= set(_dotted_keys({".".join(keys): value}))
    data = apply_sets(data, sets or [])
    _check_tables(data, path)
    typed = {"run": RunParams, "vehicle": VehicleParams, "platform": PlatformParams,
             "link": LinkParams, "metrics": MetricsParams}
    tables = {k: (CueingParams.from_table(v, key=k, file=str(path)) if k == "cueing" else
                  from_dict(typed[k], v, key=k, file=str(path)) if k in typed else dict(v))
              for k, v in data.items()}
    return BenchConfig(**tables, source=str(path), explicit=frozenset(explicit))


def _dotted_keys(data: Mapping[str, Any], prefix: str = ""):
    """Every key of a TOML table tree, dotted (``vehicle.fmi_version``), tables included."""
    for k, v in data.items():
        yield f"{prefix}{k}"
        if isinstance(v, Mapping):
            yield from _dotted_keys(v, f"{prefix}{k}.")


def resolve_path(p: str, relative_to: Path | None = None) -> Path:
    """A config path: absolute as is; relative to the config's folder if it exists there, else the repo."""
    path = Path(p)
    if path.is_absolute():
        return path
    if relative_to is not None and (relative_to / path).exists():
        return relative_to / path
    return REPO_ROOT / path
