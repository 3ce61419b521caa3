"""Map a third-party FMU onto a role (:mod:`hil.signals`): renaming, unit conversion, derived outputs.

A config's ``[vehicle.mapping]`` / ``[platform.mapping]`` table maps role signals to FMU variables::

    pos_x_m = "surge_mm"                                   # unit conversion from the FMU's unit
    pos_z_m = {variable = "heave_up_mm", scale = -0.001}   # value_SI = scale * value_fmu + offset
    leg1_len_setpoint_m = {variable = "act1_stroke_mm", offset = 1.2}   # mm from mid-stroke
    roll_rad = {variable = "roll", unit = "deg"}           # the FMU declares no unit: say which

``value_SI = scale * value_fmu + offset`` (``offset`` in the role's SI unit). Without ``scale``
the factor comes from the FMU variable's unit (its ``<BaseUnit factor offset>`` in the model
description when declared, else the unit grammar of :mod:`hil.units`, where ``g`` against an
acceleration is the bench's gravity :data:`hil.constants.G_MPS2`) against the role unit. Role
signals not in the table use the same name in the FMU.

:func:`open_role_slave` returns a slave with :class:`~hil.fmi.slave.FmuSlave`'s interface in role
names and SI units: the FmuSlave itself when the FMU already fills the role as is (our FMUs), else
a :class:`RoleSlave` that converts, and derives what a poorer platform FMU lacks (``docs/swap-fmu.md``):

* leg lengths by inverse kinematics of the pose;
* pose rates, leg velocities and accelerations, pose accelerations from a third-order
  state-variable filter ``ω³/(s+ω)³`` on the pose and leg trajectories (exact ZOH discretisation;
  group delay ``3/ω``, 9.5 ms at the default 50 Hz);
* the driver-head specific force and angular velocity with :func:`hil.platform.kinematics.head_motion`;
* ``limit_flags`` 0, vehicle ``speed_mps = hypot(vel_x, vel_y)``, other optional signals 0.

Platform variant ``"pose"``: the bench writes leg-length setpoints; the adapter turns them into a
pose setpoint by forward kinematics (warm-started from the last one) and writes the pose inputs.
"""

from __future__ import annotations

import difflib
import math
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Mapping, Sequence

import numpy as np

from hil.platform.estimation import svf_matrices

from hil import units
from hil.errors import ConfigError, FmuError, KinematicsError
from hil.signals import (HEAD, LEG_ACC, LEG_LEN, LEG_SETPOINT, LEG_VEL, POSE, POSE_ACC, POSE_RATE,
                         Role, Signal, role_for)

__all__ = ["MapEntry", "Binding", "parse_mapping", "unit_conversion", "bind_role", "shared_references",
           "RoleSlave", "open_role_slave", "offered_outputs", "check_bench_parameters"]

_REAL_TYPES = ("Real", "Float64", "Float32", "Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32",
               "Int64", "UInt64", "Enumeration")
_FLOAT_TYPES = ("Real", "Float64", "Float32")
_INT_TYPES = ("Integer", "Int8", "UInt8", "Int16", "UInt16", "Int32", "UInt32", "Int64", "UInt64",
              "Enumeration", "Boolean")


# ---- units --------------------------------------------------------------------------------------

def declared_units(model_description) -> dict[str, tuple[float, float, dict[str, int]]]:
    """Unit name -> (factor, offset, exponents) from a model description's ``<UnitDefinitions>``."""
    out = {}
    for u in getattr(model_description, "unitDefinitions", None) or []:
        b = u.baseUnit
        if u.name and b is not None:
            exps = {k: int(getattr(b, k)) for k in units.BASE if getattr(b, k)}
            out[u.name] = (float(b.factor), float(b.offset), exps)
    return out


def unit_conversion(fmu_unit: str, role_unit: str, signal: str = "?",
                    declared: Mapping[str, tuple[float, float, dict]] | None = None) -> tuple[float, float]:
    """``(scale, offset)`` with ``value_role = scale * value_fmu + offset``.

    Parameters
    ----------
    fmu_unit, role_unit : str
        Unit strings (``"mm"``, ``"deg/s"``, ``"m/s2"``; ``"g"`` against an acceleration means
        :data:`hil.constants.G_MPS2`), converted by :func:`hil.units.conversion`.
    signal : str
        Role signal name, for messages.
    declared : dict, optional
        :func:`declared_units` of the FMU: its own BaseUnit factor/offset win over the table.

    Raises
    ------
    ConfigError
        The units are unknown or of different dimensions (naming the signal and both units).
    """
    try:
        units.parse(role_unit)
    except units.UnitError as exc:
        raise ConfigError(f"role signal {signal!r}: {exc}") from None
    try:
        units.parse(fmu_unit, declared)
    except units.UnitError:
        raise ConfigError(f"role signal {signal!r}: cannot convert the FMU's unit {fmu_unit!r} to {role_unit!r}: "
                          f"unknown unit (give scale/offset in the mapping)") from None
    try:
        return units.conversion(fmu_unit, role_unit, declared)
    except units.UnitError:
        raise ConfigError(f"role signal {signal!r}: cannot convert the FMU's unit {fmu_unit!r} to the role "
                          f"unit {role_unit!r} (different dimensions)") from None


# ---- mapping table ------------------------------------------------------------------------------

@dataclass(frozen=True)
class MapEntry:
    """One mapping entry: FMU ``variable`` and optional ``scale``, ``offset`` (SI), ``unit``."""

    variable: str
    scale: float | None = None
    offset: float | None = None
    unit: str | None = None


def _finite(v: Any, key: str, file: str | None) -> float:
    # abs(v) <= max float: NaN, inf and an integer too large for a float (OverflowError) fail here
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not abs(v) <= sys.float_info.max:
        raise ConfigError(f"expected a finite number, found {v!r}", file=file, key=key)
    return float(v)


def parse_mapping(raw: Mapping[str, Any] | None, role: Role, *, file: str | None = None,
                  key: str | None = None) -> dict[str, MapEntry]:
    """Validate a mapping table against ``role``.

    Raises
    ------
    ConfigError
        An unknown role signal (with a near miss), a malformed entry, a zero scale.
    """
    from hil.config import near_miss

    key = key or f"{role.name}.mapping"
    out: dict[str, MapEntry] = {}
    accepted = [s.name for s in role.signals]
    for name, entry in dict(raw or {}).items():
        k = f"{key}.{name}"
        if name not in accepted:
            raise ConfigError(f"not a signal of the {role.name} role{near_miss(name, accepted)}; role signals: "
                              f"{', '.join(s.name for s in role.signals)}", file=file, key=k)
        if isinstance(entry, str):
            entry = {"variable": entry}
        if not isinstance(entry, Mapping):
            raise ConfigError(f"expected \"fmu_variable\" or {{variable = ..., scale = ..., offset = ..., "
                              f"unit = ...}}, found {entry!r}", file=file, key=k)
        for sub in entry:
            if sub not in ("variable", "scale", "offset", "unit"):
                raise ConfigError(f"unknown key{near_miss(sub, ('variable', 'scale', 'offset', 'unit'))}; "
                                  "known keys: variable, scale, offset, unit", file=file, key=f"{k}.{sub}")
        var = entry.get("variable")
        if not isinstance(var, str) or not var:
            raise ConfigError(f"expected the FMU variable name (a string), found {var!r}", file=file,
                              key=f"{k}.variable")
        scale = _finite(entry["scale"], f"{k}.scale", file) if "scale" in entry else None
        if scale == 0.0:
            raise ConfigError("scale must not be 0", file=file, key=f"{k}.scale")
        offset = _finite(entry["offset"], f"{k}.offset", file) if "offset" in entry else None
        unit = entry.get("unit")
        if unit is not None and not isinstance(unit, str):
            raise ConfigError(f"expected a unit string, found {unit!r}", file=file, key=f"{k}.unit")
        if unit is not None and scale is not None:
            raise ConfigError("give either unit or scale, not both", file=file, key=k)
        out[name] = MapEntry(var, scale, offset, unit)
    return out


# ---- binding a role onto an FMU's variables -----------------------------------------------------

@dataclass(frozen=True)
class Binding:
    """A role signal bound to an FMU variable: ``value_SI = scale * value_fmu + offset``."""

    signal: Signal
    variable: str
    scale: float
    offset: float
    fmu_unit: str


def _var_unit(v) -> str:
    unit = getattr(v, "unit", None)
    if not unit and getattr(v, "declaredType", None) is not None:
        unit = v.declaredType.unit
    return unit or ""


def _near_misses(name: str, signal: Signal, variables: Mapping[str, Any], declared) -> str:
    """Close names, and the FMU's variables of the right causality whose unit converts."""
    want = ("input",) if signal.causality == "input" else ("output", "local")
    pool = [n for n, v in variables.items() if v.causality in want]
    close = difflib.get_close_matches(name, pool, n=3, cutoff=0.55)
    convertible = []
    for n in pool:
        if n in close or not _var_unit(variables[n]):
            continue
        try:
            unit_conversion(_var_unit(variables[n]) or "1", signal.unit, signal.name, declared)
        except ConfigError:
            continue
        convertible.append(f"{n} [{_var_unit(variables[n]) or 'no unit'}]")
    parts = []
    if close:
        parts.append("near misses: " + ", ".join(repr(c) for c in close))
    if convertible:
        more = f" (+{len(convertible) - 8} more)" if len(convertible) > 8 else ""
        parts.append(f"FMU {want[0]}s with a convertible unit: " + ", ".join(convertible[:8]) + more)
    return ("; " + "; ".join(parts)) if parts else f"; the FMU has no {want[0]} with a unit convertible to {signal.unit}"


def bind_role(role: Role, entries: Mapping[str, MapEntry], variables: Mapping[str, Any],
              declared: Mapping[str, tuple] | None = None, path: str = "FMU",
              file: str | None = None) -> tuple[dict[str, Binding], list[tuple[str, Exception]]]:
    """Bind every role signal (and mapped extras) to the FMU's variables.

    Parameters
    ----------
    role : Role
    entries : dict
        :func:`parse_mapping` result.
    variables : dict of str to fmpy ModelVariable
    declared : dict, optional
        :func:`declared_units`.
    path, file : str
        FMU path and config file, for messages.

    Returns
    -------
    bindings : dict of role signal name -> Binding
        Present signals.
    problems : list of (role signal name, FmuError or ConfigError)
        A missing required or explicitly mapped signal (FmuError naming the role signal, the
        variable looked for and near misses), a wrong causality or type (FmuError), an impossible
        unit conversion (ConfigError naming the signal and both units).
    """
    bindings: dict[str, Binding] = {}
    problems: list[tuple[str, Exception]] = []
    signals = list(role.signals)
    for sig in signals:
        entry = entries.get(sig.name)
        var_name = entry.variable if entry else sig.name
        how = f"mapped to {var_name!r}" if entry else f"looked for {var_name!r} (same name; no mapping entry)"
        v = variables.get(var_name)
        if v is None:
            if sig.required or entry is not None:
                problems.append((sig.name, FmuError(
                    f"{path}: role signal {sig.name!r} ({sig.causality}, {sig.unit}) of the {role.name} role: "
                    f"no FMU variable {var_name!r}; {how}{_near_misses(var_name, sig, variables, declared)}")))
            continue
        want = ("input",) if sig.causality == "input" else ("output", "local")
        if v.causality not in want:
            problems.append((sig.name, FmuError(
                f"{path}: role signal {sig.name!r}: FMU variable {var_name!r} has causality {v.causality!r}, "
                f"expected {' or '.join(repr(w) for w in want)}")))
            continue
        if sig.type == "Integer":
            ok_types = _INT_TYPES
        elif entry is not None and (entry.scale is not None or entry.unit is not None):
            ok_types = _REAL_TYPES          # an integer FMU variable, its conversion given in the mapping
        else:
            ok_types = _FLOAT_TYPES
        if v.type not in ok_types:
            hint = (" (an integer variable fills a real role signal only through a mapping entry with "
                    "scale or unit)" if sig.type != "Integer" and v.type in _REAL_TYPES else "")
            problems.append((sig.name, FmuError(
                f"{path}: role signal {sig.name!r}: FMU variable {var_name!r} is {v.type}, expected "
                f"{'an integer' if sig.type == 'Integer' else 'Real'} ({sig.unit}){hint}")))
            continue
        fmu_unit = (entry.unit if entry and entry.unit is not None else _var_unit(v)) or ""
        try:
            if entry is not None and entry.scale is not None:
                scale, offset = entry.scale, (entry.offset or 0.0)
            else:
                if not fmu_unit and sig.unit != "1" and v.type in ("Real", "Float64", "Float32"):
                    raise ConfigError(f"role signal {sig.name!r}: FMU variable {var_name!r} declares no unit; "
                                      f"the role unit is {sig.unit!r}: add unit = \"...\" or scale/offset to "
                                      f"the mapping entry", file=file)
                scale, offset = unit_conversion(fmu_unit or "1", sig.unit, sig.name, declared)
                if entry is not None and entry.offset is not None:
                    offset = entry.offset
        except ConfigError as exc:
            problems.append((sig.name, ConfigError(f"{path}: FMU variable {var_name!r}: {exc}", file=file)))
            continue
        bindings[sig.name] = Binding(sig, var_name, scale, offset, fmu_unit)
    problems += shared_references(role, {n: b.variable for n, b in bindings.items()}, variables, entries,
                                  path, file)
    return bindings, problems


def shared_references(role: Role, resolved: Mapping[str, str], variables: Mapping[str, Any],
                      entries: Mapping[str, MapEntry], path: str = "FMU",
                      file: str | None = None) -> list[tuple[str, Exception]]:
    """Distinct role signals that resolve to one FMU value (the same value reference and type).

    One FMU value read as two role outputs feeds one signal into both (a lateral force equal to
    the longitudinal one); written as two role inputs, the second overwrites the first. Aliases
    (several FMU variables on one value reference) are fine for one role signal.

    Parameters
    ----------
    resolved : dict of role signal -> FMU variable name
        The signals bound (or, for an FMU that fills the role natively, present under their names).
    entries : dict
        :func:`parse_mapping` result: a clash that a mapping entry makes names its key.

    Returns
    -------
    list of (role signal name, ConfigError or FmuError)
        One per clash: a ConfigError naming ``<role>.mapping.<signal>`` and the config file when a
        mapping entry is involved, else an FmuError naming the FMU (its own variables share a
        value reference).
    """
    first: dict[tuple[str, int], str] = {}
    problems: list[tuple[str, Exception]] = []
    for sig in role.signals:
        var_name = resolved.get(sig.name)
        v = variables.get(var_name) if var_name is not None else None
        if v is None:
            continue
        ref = (v.type, int(v.valueReference))
        other = first.setdefault(ref, sig.name)
        if other == sig.name:
            continue
        ov = resolved[other]
        on = (f"both on FMU variable {var_name!r}" if ov == var_name else
              f"on FMU variables {ov!r} and {var_name!r}")
        msg = (f"{path}: role signals {other!r} and {sig.name!r} resolve to the same value: {on}, "
               f"valueReference {ref[1]} ({ref[0]}); expected a value of its own for each role signal")
        mapped = [n for n in (other, sig.name) if n in entries]
        if mapped:
            also = f" (and {role.name}.mapping.{mapped[0]})" if len(mapped) > 1 else ""
            problems.append((sig.name, ConfigError(f"{msg}{also}", file=file,
                                                   key=f"{role.name}.mapping.{mapped[-1]}")))
        else:
            problems.append((sig.name, FmuError(msg)))
    return problems


def _raise_first(problems: list[tuple[str, Exception]]) -> None:
    if not problems:
        return
    exc = problems[0][1]
    rest = [str(e) for _, e in problems[1:]]
    if rest:
        msg = str(exc) + f" [and {len(rest)} more: " + " | ".join(rest) + "]"
        if isinstance(exc, ConfigError):
            raise ConfigError(msg) from None
        raise FmuError(msg) from None
    raise exc

# ---- the adapter --------------------------------------------------------------------------------

FLAG_FK = 8


class _RoleInputPort:
    def __init__(self, owner: "RoleSlave", names: list[str], target: str, pos: np.ndarray):
        self.names = names
        self.units = [owner.units.get(n, "") for n in names]
        self._owner, self._target, self._pos, self._n = owner, target, pos, len(names)

    def set(self, values: Sequence[float]) -> None:
        """Set the inputs (role units, SI), in the order of :attr:`names`."""
        if len(values) != self._n:
            raise FmuError(f"{self._owner.describe()}: expected {self._n} input values for {self.names}, "
                           f"found {len(values)}")
        o = self._owner
        if self._target == "legs":
            o._legs_sp[self._pos] = values
            o._pose_from_legs()
        else:
            o._u_si[self._pos] = values
        o._write_inputs()

    __call__ = set


class _RoleOutputPort:
    def __init__(self, owner: "RoleSlave", names: list[str], idx: np.ndarray):
        self.names = names
        self.units = [owner.units.get(n, "") for n in names]
        self._owner, self._idx = owner, idx

    def get(self) -> list[float]:
        """Current values in role units (SI), in the order of :attr:`names`."""
        return self._owner._values[self._idx].tolist()

    __call__ = get


class RoleSlave:
    """An FMU seen through a role: role names, SI units, derived outputs (module docstring).

    Parameters
    ----------
    slave : FmuSlave
        The opened FMU (closed by :meth:`close`).
    role : {"vehicle", "platform"} or Role
    mapping : dict, optional
        The config's mapping table (see :func:`parse_mapping`).
    platform_cfg : PlatformConfig, optional
        Geometry for inverse/forward kinematics and head motion (default: the shipped one).
    variant : {"legs", "pose"}
        Platform inputs.
    file : str, optional
        Config file, for messages.
    derive_bandwidth_hz : float
        Bandwidth of the filter that derives rates and accelerations from the pose and legs.

    Raises
    ------
    FmuError
        A required or mapped role signal is missing, or has the wrong causality or type.
    ConfigError
        A malformed mapping, or a unit that cannot be converted.
    """

    def __init__(self, slave, role: str | Role, mapping: Mapping[str, Any] | None = None,
                 platform_cfg=None, variant: str = "legs", file: str | None = None,
                 derive_bandwidth_hz: float = 50.0):
        self.slave = slave
        self.role = role if isinstance(role, Role) else role_for(role, variant)
        self.variant = self.role.variant
        self.path = getattr(slave, "path", Path("FMU"))
        self.fmi_version = slave.fmi_version
        self.model_description = getattr(slave, "model_description", None)
        self.can_get_set_state = slave.can_get_set_state
        entries = parse_mapping(mapping, self.role, file=file)
        declared = declared_units(self.model_description) if self.model_description is not None else {}
        self.bindings, problems = bind_role(self.role, entries, slave.variables, declared, str(self.path), file)
        _raise_first(problems)
        self.units = {s.name: s.unit for s in self.role.signals}
        if self.role.name == "platform":
            self.units.update({n: "m" for n in LEG_SETPOINT})
            if platform_cfg is None:
                from hil.platform.kinematics import load_platform
                platform_cfg = load_platform()
        self.platform_cfg = platform_cfg
        self.bandwidth_hz = float(derive_bandwidth_hz)
        self.derived = [s.name for s in self.role.outputs if s.name not in self.bindings]
        # inputs: every role input, written together
        self._in_names = [s.name for s in self.role.inputs]
        inb = [self.bindings[n] for n in self._in_names]
        self._in_port = slave.inputs([b.variable for b in inb])
        self._in_scale = np.array([b.scale for b in inb])
        self._in_offset = np.array([b.offset for b in inb])
        # outputs: every present one, read together after each step
        self._out_names = [s.name for s in self.role.outputs]
        self._index = {n: k for k, n in enumerate(self._out_names)}
        outb = [b for b in self.bindings.values() if b.signal.causality == "output"]
        self._raw_port = slave.outputs([b.variable for b in outb]) if outb else None
        self._raw_idx = np.array([self._index[b.signal.name] for b in outb], dtype=int)
        self._raw_scale = np.array([b.scale for b in outb])
        self._raw_offset = np.array([b.offset for b in outb])
        self._int_idx = [self._index[s.name] for s in self.role.outputs if s.type == "Integer"]
        self._svf: dict[float, tuple[np.ndarray, np.ndarray]] = {}
        self._init_state()

    # -- set-up and derivation
    def _init_state(self) -> None:
        self._values = np.zeros(len(self._out_names))
        self._flags = 0
        self.fk_failures = 0
        starts = []
        for n in self._in_names:
            v = self.slave.variables[self.bindings[n].variable]
            start = getattr(v, "start", None)
            try:
                starts.append(float(start) * self.bindings[n].scale + self.bindings[n].offset)
            except (TypeError, ValueError):
                starts.append(0.0)
        self._u_si = np.array(starts)
        if self.role.name == "platform":
            self._legs_sp = np.asarray(self.platform_cfg.neutral_leg_len_m, float).copy()
            self._fk_pose = np.zeros(6)
            if self.variant == "pose":
                self._u_si[:] = 0.0
                self._write_inputs()
        self._q = None
        self._refresh(None)

    def _pose_from_legs(self) -> None:
        """Pose variant: the pose setpoint for the leg setpoints (forward kinematics, warm start)."""
        from hil.platform.kinematics import forward_kinematics

        if self.variant != "pose":
            self._u_si[: 6] = self._legs_sp
            return
        try:
            self._fk_pose = forward_kinematics(self.platform_cfg, self._legs_sp, self._fk_pose)
        except KinematicsError:
            self.fk_failures += 1
            self._flags |= FLAG_FK       # hold the last pose setpoint
        self._u_si[:] = self._fk_pose

    def _write_inputs(self) -> None:
        self._in_port.set(((self._u_si - self._in_offset) / self._in_scale).tolist())

    def _col(self, names: Sequence[str]) -> np.ndarray:
        return np.array([self._index[n] for n in names], dtype=int)

    def _refresh(self, h_s: float | None) -> None:
        vals = self._values
        if self._raw_port is not None:
            vals[self._raw_idx] = np.asarray(self._raw_port.get(), float) * self._raw_scale + self._raw_offset
        if self.role.name == "platform":
            self._derive_platform(h_s)
        else:
            self._derive_vehicle()
        for k in self._int_idx:
            vals[k] = float(int(round(vals[k])))

    def _fill(self, names: Sequence[str], values: np.ndarray) -> None:
        for n, v in zip(names, values):
            if n not in self.bindings:
                self._values[self._index[n]] = v

    def _derive_vehicle(self) -> None:
        i = self._index
        if "speed_mps" not in self.bindings:
            self._values[i["speed_mps"]] = math.hypot(self._values[i["vel_x_mps"]], self._values[i["vel_y_mps"]])

    def _derive_platform(self, h_s: float | None) -> None:
        from hil.platform.kinematics import head_motion, inverse_kinematics

        b, cfg, vals = self.bindings, self.platform_cfg, self._values
        pose = vals[self._col(POSE)]
        if not all(n in b for n in LEG_LEN):
            self._fill(LEG_LEN, inverse_kinematics(cfg, pose))
        legs = vals[self._col(LEG_LEN)]
        u = np.concatenate([pose, legs])
        if self._q is None:
            self._q = np.vstack([u, np.zeros(12), np.zeros(12), u])   # row 3: the last input
        elif h_s is not None:
            key = round(h_s, 12)
            if key not in self._svf:
                self._svf[key] = svf_matrices(self.bandwidth_hz, h_s)
            Ad, B0, B1 = self._svf[key]
            q = self._q
            q[:3] = Ad @ q[:3] + np.outer(B0, q[3]) + np.outer(B1, u)
            q[3] = u
        q = self._q
        self._fill(POSE_RATE, q[1, :6])
        self._fill(POSE_ACC, q[2, :6])
        self._fill(LEG_VEL, q[1, 6:])
        self._fill(LEG_ACC, q[2, 6:])
        if not all(n in b for n in HEAD):
            f, w = head_motion(cfg, pose, vals[self._col(POSE_RATE)], vals[self._col(POSE_ACC)], cfg.gravity_mps2)
            self._fill(HEAD, np.concatenate([f, w]))
        if "limit_flags" not in b:
            vals[self._index["limit_flags"]] = self._flags
        self._flags = 0

    # -- the FmuSlave interface
    def describe(self) -> str:
        return f"{self.slave.describe()} as {self.role.name}" + (f" ({self.variant})" if self.variant else "")

    @property
    def time_s(self) -> float:
        return self.slave.time_s

    def inputs(self, names: Sequence[str]) -> _RoleInputPort:
        """A port setting role inputs (SI); the platform takes leg setpoints in either variant."""
        names = [names] if isinstance(names, str) else list(names)
        if self.role.name == "platform" and names and all(n in LEG_SETPOINT for n in names):
            return _RoleInputPort(self, names, "legs", np.array([LEG_SETPOINT.index(n) for n in names], dtype=int))
        for n in names:
            if n not in self._in_names:
                raise FmuError(f"{self.describe()}: {n!r} is not an input of the {self.role.name} role"
                               f"{_suggest(n, self._in_names)}")
        return _RoleInputPort(self, names, "u", np.array([self._in_names.index(n) for n in names], dtype=int))

    def outputs(self, names: Sequence[str]) -> _RoleOutputPort:
        """A port reading role outputs (SI; derived ones included)."""
        names = [names] if isinstance(names, str) else list(names)
        for n in names:
            if n not in self._index:
                raise FmuError(f"{self.describe()}: {n!r} is not an output of the {self.role.name} role"
                               f"{_suggest(n, self._out_names)}")
        return _RoleOutputPort(self, names, np.array([self._index[n] for n in names], dtype=int))

    def do_step(self, t_s: float, h_s: float) -> None:
        """Step the FMU, then convert its outputs and update the derived ones."""
        self.slave.do_step(t_s, h_s)
        self._refresh(h_s)

    def _snapshot(self):
        pl = self.role.name == "platform"
        return (None if self._q is None else self._q.copy(), self._values.copy(), self._u_si.copy(),
                self._legs_sp.copy() if pl else None, self._fk_pose.copy() if pl else None, self._flags)

    def get_state(self):
        """Snapshot the FMU state and the adapter's own (filter, last inputs, FK warm start)."""
        from hil.fmi.slave import FmuState

        inner = self.slave.get_state()
        return FmuState((inner, self._snapshot()), inner.time_s, self)

    def set_state(self, state) -> None:
        if getattr(state, "owner", None) is not self or state.handle is None:
            raise FmuError(f"{self.describe()}: state does not belong to this instance or was freed")
        inner, (q, vals, u, legs, fk, flags) = state.handle
        self.slave.set_state(inner)
        self._q = None if q is None else q.copy()
        self._values, self._u_si, self._flags = vals.copy(), u.copy(), flags
        if legs is not None:
            self._legs_sp, self._fk_pose = legs.copy(), fk.copy()

    def free_state(self, state) -> None:
        if state.handle is not None:
            self.slave.free_state(state.handle[0])
            state.handle = None

    def reset(self) -> None:
        self.slave.reset()
        self._init_state()

    def close(self) -> None:
        self.slave.close()

    def __enter__(self) -> "RoleSlave":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()


def _suggest(name: str, pool: Sequence[str]) -> str:
    best = difflib.get_close_matches(name, list(pool), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(b) for b in best)}?)" if best else ""


def fills_role_natively(variables: Mapping[str, Any], role: Role) -> bool:
    """True when every role signal exists under its own name, causality, type and exact unit."""
    for s in role.signals:
        v = variables.get(s.name)
        if v is None or v.causality != ("input" if s.causality == "input" else "output"):
            return False
        if s.type == "Integer":
            if v.type not in _INT_TYPES:
                return False
        elif v.type not in ("Real", "Float64") or (_var_unit(v) or "1") != s.unit:
            return False
    return True


def offered_outputs(slave, names: Sequence[str]) -> list[str]:
    """The role outputs among ``names`` that the FMU itself provides (mapped or under their own
    name), not the derived ones or the neutral values of absent optional signals.

    ``slave`` is what :func:`open_role_slave` returned: a :class:`RoleSlave` provides its bound
    signals, an FmuSlave (an FMU that fills the role natively) its output variables.
    """
    if isinstance(slave, RoleSlave):
        return [n for n in names if n in slave.bindings]
    return [n for n in names if n in slave.variables and slave.variables[n].causality in ("output", "local")]


#: The vehicle FMU parameters the bench sets itself (from the scenario), name -> where from.
VEHICLE_BENCH_PARAMETERS = {"initial_speed_mps": "the scenario's initial_speed_mps"}


def check_bench_parameters(role: str, parameters: Mapping[str, Any], bench_set: Sequence[str] | Mapping[str, Any],
                           origins: Mapping[str, tuple[str | None, str]] | None = None,
                           file: str | None = None) -> None:
    """Refuse a ``<role>.parameters`` entry for a parameter the bench sets itself (``bench_set``:
    the platform geometry and limits from the platform file, the vehicle's initial speed from
    the scenario): the FMU would then differ from what the bench's kinematics and node use.

    Raises
    ------
    ConfigError
        Naming ``<role>.parameters.<name>`` and ``file``, and where the bench takes the value
        from (``origins``: name -> (file, key)).
    """
    for name, value in parameters.items():
        if name not in bench_set:
            continue
        origin = (origins or {}).get(name)
        src = (f"{origin[1]} in {origin[0]}" if origin[0] else origin[1]) if origin else "its own settings"
        raise ConfigError(f"expected no entry: the bench sets the FMU parameter {name!r} itself, from {src}, "
                          f"so that the FMU and the bench agree; found {value!r} (change {src} instead)",
                          file=file, key=f"{role}.parameters.{name}")


def open_role_slave(path: str | Path, role: str, mapping: Mapping[str, Any] | None = None,
                    parameters: Mapping[str, Any] | None = None, instance_name: str | None = None,
                    variant: str = "legs", platform_cfg=None, file: str | None = None, *,
                    default_parameters: Mapping[str, Any] | None = None, derive_bandwidth_hz: float = 50.0,
                    default_keys: Mapping[str, tuple[str | None, str]] | None = None):
    """Open an FMU for a role: the plain FmuSlave when it fills the role as is, else a RoleSlave.

    Parameters
    ----------
    path : path
        The ``.fmu``.
    role : {"vehicle", "platform"}
    mapping : dict, optional
        Role signal -> FMU variable table (empty: our names).
    parameters : dict, optional
        FMU parameters, set strictly (an unknown name is an FmuError).
    instance_name : str, optional
    variant : {"legs", "pose"}
    platform_cfg : PlatformConfig, optional
    file : str, optional
        Config file for messages.
    default_parameters : dict, optional
        The parameters the bench sets itself (our platform geometry from the platform file, the
        vehicle's initial speed from the scenario), set only for the names the FMU declares as
        parameters (a third-party FMU usually fixes them inside). ``parameters`` may not name
        one of them: that is a ConfigError naming ``<role>.parameters.<name>`` (the FMU would
        then differ from the file the bench's kinematics and node use).
    default_keys : dict of str to (file, key), optional
        Where each default parameter comes from (``"legs.vel_max_mps"`` of the platform file),
        for the messages: a value the FMU refuses names that file and key.

    Returns
    -------
    FmuSlave or RoleSlave

    Raises
    ------
    ConfigError
        A parameter the bench sets itself; a parameter the FMU refuses (naming the config's
        ``<role>.parameters.<name>``, or the file and key a default comes from); a malformed
        mapping, two role signals on one value reference through the mapping.
    FmuError
        The FMU is unusable or does not fill the role.
    """
    from hil.fmi.slave import FmuSlave

    r = role_for(role, variant)
    params = dict(parameters or {})
    default_keys = dict(default_keys or {})
    check_bench_parameters(r.name, params, default_parameters or {}, default_keys, file)
    keys = {**default_keys, **{n: (file, f"{r.name}.parameters.{n}") for n in params}}
    if default_parameters:
        import fmpy
        try:
            md = fmpy.read_model_description(str(path), validate=False)
            declared = {v.name for v in md.modelVariables if v.causality == "parameter"}
        except Exception:  # noqa: BLE001 - FmuSlave reports an unreadable FMU below
            declared = set()
        params = {**{k: v for k, v in default_parameters.items() if k in declared}, **params}
    slave = FmuSlave(path, instance_name, params, parameter_keys=keys)
    try:
        if not mapping and fills_role_natively(slave.variables, r):
            _raise_first(shared_references(r, {s.name: s.name for s in r.signals}, slave.variables, {},
                                           str(slave.path), file))
            return slave
        return RoleSlave(slave, r, mapping, platform_cfg, variant, file, derive_bandwidth_hz)
    except BaseException:
        slave.close()
        raise
