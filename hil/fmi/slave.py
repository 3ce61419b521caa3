"""The co-simulation slave :class:`FmuSlave`: an FMI 2 / FMI 3 FMU through fmpy.

Its interface is small, so the master is tested with a pure-Python double of it as well
(``tests/mock_slave.py``)::

    slave = FmuSlave("vehicle.fmu", "vehicle", {"mass_kg": 2100.0})   # FMI version from the file
    u = slave.inputs(["steering_wheel_angle_rad", "throttle"])         # names -> value refs, once
    y = slave.outputs(["accel_x_mps2", "yaw_rate_radps"])
    u.set([0.1, 0.3]); slave.do_step(t_s, h_s); values = y.get()       # lists of float, in order
    snap = slave.get_state(); ...; slave.set_state(snap)               # rollback (if supported)
    slave.close()                                                      # or ``with FmuSlave(...)``

Failures are :class:`~hil.errors.FmuError` (unusable FMU, unknown or wrong variable, naming the file
and the variable with near misses) and :class:`~hil.errors.FmuStepError` (``Discard``, ``Error``,
``Fatal`` or a non-finite value during a run; the message carries the time and the FMU's own log
messages). A step is never retried here: the caller decides (roll back with ``set_state``, or stop).
"""

from __future__ import annotations

import difflib
import logging
import math
import shutil
import sys
import tempfile
import weakref
from collections import deque
from ctypes import byref
from pathlib import Path
from typing import Any, Mapping, Sequence

from hil.errors import ConfigError, FmuError, FmuStepError

__all__ = ["FmuSlave", "InputPort", "OutputPort", "FmuState", "read_model_description"]

_log = logging.getLogger("hil.fmi")

#: Largest modelDescription.xml read, bytes (64 MiB; a model with 100 000 variables is ~30 MB).
MAX_MODEL_DESCRIPTION_BYTES = 64 * 1024 * 1024
_FMI2_TYPES = ("Real", "Integer", "Boolean", "String", "Enumeration")
#: The variable elements of an FMI 3 ``<ModelVariables>``.
_FMI3_TYPES = ("Float64", "Float32", "Int32", "Boolean", "Int8", "UInt8", "Int16", "UInt16", "UInt32", "Int64",
               "UInt64", "String", "Binary", "Enumeration", "Clock")


def _check_model_description(path: Path) -> None:
    """The structure of an FMU's archive and model description that fmpy's reader assumes, checked
    first so a malformed file is a one-line :class:`FmuError` naming what was expected and found
    (fmpy reports a missing attribute as ``KeyError`` or ``list index out of range``)."""
    import zipfile
    import zlib
    from xml.etree import ElementTree as ET

    def bad(msg: str) -> FmuError:
        return FmuError(f"{path}: not a readable FMU: {msg}")

    if not zipfile.is_zipfile(path):
        raise bad(f"expected a zip archive (an .fmu), found {path.stat().st_size} bytes that are not one")
    try:
        with zipfile.ZipFile(path) as z:
            try:
                info = z.getinfo("modelDescription.xml")
            except KeyError:
                names = z.namelist()
                raise bad(f"expected modelDescription.xml at the top of the archive, found "
                          f"{', '.join(names[:5]) or 'an empty archive'}{' ...' if len(names) > 5 else ''}") from None
            if info.file_size > MAX_MODEL_DESCRIPTION_BYTES:
                raise bad(f"modelDescription.xml: expected at most {MAX_MODEL_DESCRIPTION_BYTES} bytes, "
                          f"found {info.file_size}")
            data = z.read(info)
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, ValueError) as exc:
        raise bad(f"a damaged zip archive ({exc})") from None
    try:
        root = ET.fromstring(data)
    except (ET.ParseError, LookupError, ValueError) as exc:     # LookupError: an unknown encoding
        raise bad(f"modelDescription.xml: expected well-formed XML, found {exc}") from None
    except RecursionError:
        raise bad("modelDescription.xml: expected well-formed XML, found elements nested too deeply") from None
    version = root.get("fmiVersion")
    if root.tag != "fmiModelDescription" or not version:
        raise bad(f"modelDescription.xml: expected a root element <fmiModelDescription fmiVersion=...>, "
                  f"found <{root.tag}{' fmiVersion=%r' % version if version else ''}>")
    if version not in ("2.0", "3.0"):
        raise FmuError(f"{path}: unsupported FMU: modelDescription.xml: fmiVersion \"{version}\": expected "
                       f"2.0 or 3.0 (the bench runs FMI 2.0 and FMI 3.0 Co-Simulation FMUs)")
    variables = root.find("ModelVariables")
    if variables is None:
        raise bad("modelDescription.xml: expected a <ModelVariables> element, found none")
    fmi2 = version == "2.0"
    items = list(variables)
    for v in items:
        if fmi2 and v.tag != "ScalarVariable":
            fmi3 = " (an FMI 3 variable element)" if v.tag in _FMI3_TYPES else ""
            raise bad(f"modelDescription.xml: fmiVersion \"2.0\" but <ModelVariables> holds <{v.tag}>{fmi3}: "
                      f"expected <ScalarVariable> elements (the FMI 2 structure)")
        if not fmi2 and v.tag not in _FMI3_TYPES:
            what = ("the structure is FMI 2 (<ScalarVariable>)" if v.tag == "ScalarVariable"
                    else f"<ModelVariables> holds <{v.tag}>")
            raise bad(f"modelDescription.xml: fmiVersion \"3.0\" but {what}: expected FMI 3 variable elements "
                      f"(<{'>, <'.join(_FMI3_TYPES[:4])}>, ...) for fmiVersion \"3.0\", or fmiVersion \"2.0\" "
                      f"for an FMI 2 model description")
    for i, v in enumerate(items, 1):
        what = f"modelDescription.xml: variable #{i} <{v.tag}{' name=%r' % v.get('name') if v.get('name') else ''}>"
        for attr in ("name", "valueReference"):
            if not v.get(attr):
                raise bad(f"{what}: expected a {attr!r} attribute, found none")
        if not v.get("valueReference", "").strip().isdigit():
            raise bad(f"{what}: expected an unsigned integer valueReference, found {v.get('valueReference')!r}")
        if fmi2 and not any(c.tag in _FMI2_TYPES for c in v):
            raise bad(f"{what}: expected one of <{'>, <'.join(_FMI2_TYPES)}> inside, found "
                      f"{', '.join('<%s>' % c.tag for c in v) or 'nothing'}")
    if fmi2:
        for u in root.iterfind("ModelStructure/*/Unknown"):
            idx = u.get("index", "")
            if not (idx.strip().isdigit() and 1 <= int(idx) <= len(items)):
                raise bad(f"modelDescription.xml: ModelStructure <Unknown index={idx!r}>: expected the "
                          f"index of a ScalarVariable, 1..{len(items)}")


def read_model_description(path: str | Path):
    """fmpy's model description of the FMU at ``path``, after :func:`_check_model_description`.

    Raises
    ------
    FmuError
        The file is missing, not a zip, has no or a malformed ``modelDescription.xml`` (the message
        names the file, what was expected and what was found), or fmpy cannot read it.
    """
    import fmpy

    path = Path(path)
    if not path.is_file():
        raise FmuError(f"{path}: FMU file not found")
    _check_model_description(path)
    try:
        return fmpy.read_model_description(str(path), validate=False)
    except Exception as exc:  # noqa: BLE001 - fmpy raises bare Exceptions
        raise FmuError(f"{path}: not a readable FMU: fmpy cannot read its modelDescription.xml "
                       f"({type(exc).__name__}: {exc})") from None

_STATUS = ["OK", "Warning", "Discard", "Error", "Fatal", "Pending"]
_INF = math.inf


def _near(name: str, choices: Sequence[str]) -> str:
    best = difflib.get_close_matches(name, list(choices), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(b) for b in best)}?)" if best else ""


def _nonfinite(owner: str, names: Sequence[str], values: Sequence[float], what: str, t_s: float) -> None:
    """Raise FmuStepError naming the non-finite values, if any (sum overflow is not an error)."""
    bad = [f"{n} = {v!r}" for n, v in zip(names, values) if not math.isfinite(v)]
    if bad:
        raise FmuStepError(f"{owner}: non-finite {what} at t = {t_s!r} s: {', '.join(bad)}")


class FmuState:
    """An opaque FMU state snapshot (see :meth:`FmuSlave.get_state`); ``time_s`` is its time."""

    __slots__ = ("handle", "time_s", "owner")

    def __init__(self, handle: Any, time_s: float, owner: Any):
        self.handle = handle
        self.time_s = time_s
        self.owner = owner


# ------------------------------------------------------------------------------------- FMU ports

class _Group:
    """One FMI type's value references and ctypes buffers within a port.

    ``call(*args)`` is fmpy's typed FMI function of the slave (``FMU2Slave.fmi2GetReal``,
    ``FMU3Slave.fmi3SetFloat64``, ...) and ``args`` its whole argument tuple, built once: instance,
    the value-reference array, the count(s) and the value buffer. fmpy checks the arguments against
    the C prototype and raises ``FMICallException`` for a status above Warning.
    """

    __slots__ = ("fname", "vrs", "buf", "pos", "n", "conv", "fmi3", "call", "args")

    def __init__(self, fn, fname, vr_type, val_type, vrs, pos, conv, fmi3, component):
        self.call = fn
        self.fname = fname
        self.n = len(vrs)
        self.vrs = (vr_type * self.n)(*vrs)
        self.buf = (val_type * self.n)()
        self.pos = pos
        self.conv = conv
        self.fmi3 = fmi3
        self.args = (component, self.vrs, self.n, self.buf) + ((self.n,) if fmi3 else ())


class _Port:
    """A fixed list of variables of a slave and their value groups, one per FMI type (the part
    :class:`InputPort` and :class:`OutputPort` share)."""

    def __init__(self, slave: "FmuSlave", names: list[str], groups: list[_Group]):
        self.names = names
        self.units = [slave.units.get(n, "") for n in names]
        self._slave = slave
        self._groups = groups
        self._single = groups[0] if len(groups) == 1 and groups[0].conv is float else None
        self._n = len(names)


class InputPort(_Port):
    """Writes a fixed list of input variables in one vectorised call per FMI type.

    Attributes
    ----------
    names : list of str
    units : list of str
    """

    def set(self, values: Sequence[float]) -> None:
        """Set the inputs, in the order of :attr:`names`; non-finite values raise FmuStepError."""
        if len(values) != self._n:
            raise FmuError(f"{self._slave.describe()}: expected {self._n} input values for "
                           f"{self.names}, found {len(values)}")
        s = sum(values)
        if not -_INF < s < _INF:
            _nonfinite(self._slave.describe(), self.names, [float(v) for v in values], "input",
                       self._slave.time_s)
        if self._slave._component is None:
            self._slave._closed_error()
        g = self._single
        try:
            if g is not None:
                g.buf[:] = values
                g.call(*g.args)
                return
            for g in self._groups:
                g.buf[:] = [g.conv(values[p]) for p in g.pos]
                g.call(*g.args)
        except self._slave._FMICallException:
            self._slave._call_failed(g.fname)

    __call__ = set


class OutputPort(_Port):
    """Reads a fixed list of variables in one vectorised call per FMI type (NaN-checked)."""

    def get(self) -> list[float]:
        """Current values, in the order of :attr:`names` (booleans and integers as float).

        Raises
        ------
        FmuStepError
            A value is NaN or infinite (named, with the slave's time).
        """
        if self._slave._component is None:
            self._slave._closed_error()
        g = self._single
        try:
            if g is not None:
                g.call(*g.args)
                out = g.buf[:]
            elif len(self._groups) == 1:        # one integer/boolean group: already in order
                g = self._groups[0]
                g.call(*g.args)
                out = [float(v) for v in g.buf]
            else:
                out = [0.0] * self._n
                for g in self._groups:
                    g.call(*g.args)
                    vals = g.buf[:]
                    for p, v in zip(g.pos, vals):
                        out[p] = float(v)
        except self._slave._FMICallException:
            self._slave._call_failed(g.fname)
        s = sum(out)
        if not -_INF < s < _INF:
            _nonfinite(self._slave.describe(), self.names, out, "output", self._slave.time_s)
        return out

    __call__ = get


# -------------------------------------------------------------------------------------- FmuSlave

class FmuSlave:
    """One co-simulation instance of an FMI 2.0 or 3.0 FMU, stepped by our master.

    Parameters
    ----------
    path : str or PathLike
        The ``.fmu`` file. Its model description decides the FMI version.
    instance_name : str, optional
        Instance name (default: the model identifier).
    parameters : dict of str to float, int or bool, optional
        Set by name before initialisation; each must have causality ``parameter``.
    start_time_s : float, optional
        Start of the experiment, s.
    logging_on : bool, optional
        Ask the FMU for debug logging (errors are always captured).
    parameter_keys : dict of str to (file, key), optional
        Where each parameter's value comes from (``"platform.parameters.gain"`` of the bench
        config, ``"legs.vel_max_mps"`` of the platform file; ``file`` None when unknown). A
        parameter the FMU refuses, before or at initialisation (its error log names it), is then a
        :class:`~hil.errors.ConfigError` naming that file and key.

    Attributes
    ----------
    fmi_version : str
        ``"2.0"`` or ``"3.0"``.
    model_description : fmpy.model_description.ModelDescription
    variables : dict of str to ModelVariable
    units : dict of str to str
        Unit (or declared type's unit) of each variable, ``""`` if none.
    can_get_set_state : bool
    time_s : float
        Time reached by the last successful step.
    log : collections.deque of (status, category, message)
        The last 200 messages the FMU logged.
    """

    def __init__(self, path: str | Path, instance_name: str | None = None,
                 parameters: Mapping[str, float | int | bool] | None = None, *,
                 start_time_s: float = 0.0, logging_on: bool = False,
                 parameter_keys: Mapping[str, tuple[str | None, str]] | None = None):
        import fmpy
        from fmpy.fmi1 import FMICallException

        self.path = Path(path)
        self._FMICallException = FMICallException
        self._component = None
        self._fmu = None
        self._closed = False
        self._states: list[FmuState] = []
        self.log: deque[tuple[str, str, str]] = deque(maxlen=200)
        self._n_logged = 0
        self._mark_step = 0
        md = read_model_description(self.path)
        self.model_description = md
        self.fmi_version = md.fmiVersion
        if md.fmiVersion not in ("2.0", "3.0"):
            raise FmuError(f"{self.path}: FMI {md.fmiVersion} is not supported (FMI 2.0 or 3.0 expected)")
        if md.coSimulation is None:
            kinds = [k for k in ("modelExchange", "scheduledExecution") if getattr(md, k, None) is not None]
            what = "Model Exchange only" if kinds == ["modelExchange"] else f"no Co-Simulation interface ({kinds})"
            raise FmuError(f"{self.path}: {what}; the master needs a Co-Simulation FMU")
        self.instance_name = instance_name or md.coSimulation.modelIdentifier
        self.variables = {v.name: v for v in md.modelVariables}
        self.units = {}
        for v in md.modelVariables:
            unit = v.unit or (v.declaredType.unit if getattr(v, "declaredType", None) is not None else None)
            self.units[v.name] = unit or ""
        self.can_get_set_state = bool(md.coSimulation.canGetAndSetFMUstate)
        self.start_time_s = float(start_time_s)
        self.time_s = self.start_time_s
        self._logging_on = logging_on
        self._parameters = dict(parameters or {})
        self._parameter_keys = dict(parameter_keys or {})
        self._check_parameters()

        self._tmpdir = tempfile.mkdtemp(prefix=f"hil-{self.path.stem}-")
        self._finalizer = weakref.finalize(self, shutil.rmtree, self._tmpdir, True)
        try:
            try:
                fmpy.extract(str(self.path), unzipdir=self._tmpdir)
            except OSError as exc:          # a full disk or a file-size limit where it unpacks
                raise FmuError(f"{self.path}: cannot unpack the FMU into {self._tmpdir}: "
                               f"{exc.strerror or exc}") from None
            self._instantiate()
            self._initialize()
        except BaseException:
            self.close()
            raise

    # -- setup
    def describe(self) -> str:
        return f"{self.path.name} ({self.instance_name})"

    def _check_parameters(self) -> None:
        for name, value in self._parameters.items():
            v = self.variables.get(name)
            if v is None:
                raise self._parameter_error(name, f"parameter {name!r} is not a variable of the FMU"
                                            + _near(name, [n for n, x in self.variables.items() if x.causality == "parameter"]
                                                    or list(self.variables)))
            if v.causality != "parameter":
                raise self._parameter_error(name, f"{name!r} has causality {v.causality!r}, expected "
                                                  f"'parameter' to be set before initialisation")
            if v.variability == "constant":
                raise self._parameter_error(name, f"parameter {name!r} is constant and cannot be set")
            if isinstance(value, bool) != (v.type == "Boolean") or not isinstance(value, (int, float)):
                raise self._parameter_error(name, f"parameter {name!r} is {v.type}, found {value!r}")
            if not abs(value) <= sys.float_info.max:     # NaN, inf, an integer too large for a float
                raise self._parameter_error(name, f"parameter {name!r} must be finite, found {value!r}")
            if v.type in ("Integer", "Int32") and not (float(value).is_integer() and -2**31 <= value < 2**31):
                raise self._parameter_error(name, f"parameter {name!r} is {v.type} (32 bits), found {value!r}")
            if v.type not in ("Real", "Float64", "Integer", "Int32", "Boolean"):
                raise self._parameter_error(name, f"parameter {name!r} has unsupported type {v.type}")

    def _parameter_error(self, name: str, message: str) -> FmuError | ConfigError:
        """``message`` about parameter ``name``: a ConfigError naming the file and key it comes from
        when known (``parameter_keys``), else an FmuError naming the FMU."""
        where = self._parameter_keys.get(name)
        if where is None:
            return FmuError(f"{self.path}: {message}")
        return ConfigError(f"{self.path}: {message}", file=where[0], key=where[1])

    def _refused_parameter(self, mark: int) -> str | None:
        """The parameter with a known origin that the FMU's error messages since ``mark`` name."""
        import re

        new = list(self.log)[-(self._n_logged - mark):] if self._n_logged > mark else []
        text = " ".join(m for status, _, m in new if status in ("Error", "Fatal"))
        for name in self._parameters:
            if name in self._parameter_keys and re.search(rf"(?<![\w.]){re.escape(name)}(?![\w])", text):
                return name
        return None

    def _log2(self, env, instance_name, status, category, message) -> None:
        self._record_log(status, category, message)

    def _log3(self, env, status, category, message) -> None:
        self._record_log(status, category, message)

    def _record_log(self, status, category, message) -> None:
        label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
        dec = (lambda b: b.decode("utf-8", "replace") if isinstance(b, bytes) else str(b))
        self.log.append((label, dec(category), dec(message)))
        self._n_logged += 1

    def _instantiate(self) -> None:
        md = self.model_description
        ident = md.coSimulation.modelIdentifier
        try:
            if self.fmi_version == "2.0":
                from fmpy import calloc, free
                from fmpy import fmi2
                from fmpy.logging import addLoggerProxy

                fmu = fmi2.FMU2Slave(guid=md.guid, unzipDirectory=self._tmpdir, modelIdentifier=ident,
                                     instanceName=self.instance_name)
                cb = fmi2.fmi2CallbackFunctions()
                self._logger_cb = fmi2.fmi2CallbackLoggerTYPE(self._log2)
                cb.logger = self._logger_cb
                cb.allocateMemory = fmi2.fmi2CallbackAllocateMemoryTYPE(calloc)
                cb.freeMemory = fmi2.fmi2CallbackFreeMemoryTYPE(free)
                addLoggerProxy(byref(cb))
                self._callbacks = cb
                self._fmu = fmu
                fmu.instantiate(callbacks=cb, loggingOn=self._logging_on)
            else:
                from fmpy import fmi3

                fmu = fmi3.FMU3Slave(guid=md.guid, unzipDirectory=self._tmpdir, modelIdentifier=ident,
                                     instanceName=self.instance_name)
                self._fmu = fmu
                fmu.instantiate(loggingOn=self._logging_on, logMessage=self._log3)
        except Exception as exc:  # noqa: BLE001
            raise FmuError(f"{self.path}: cannot instantiate {ident!r}: {exc}{self._messages(0)}") from None
        self._component = fmu.component
        self._bind()
        self._phase = "ok"

    def _bind(self) -> None:
        """The FMI functions of this version: fmpy's typed methods named after the C API."""
        fmu = self._fmu
        if self.fmi_version == "2.0":
            from fmpy import fmi2

            self._types = {"Real": ("fmi2GetReal", "fmi2SetReal", fmi2.fmi2Real, float),
                           "Integer": ("fmi2GetInteger", "fmi2SetInteger", fmi2.fmi2Integer, int),
                           "Boolean": ("fmi2GetBoolean", "fmi2SetBoolean", fmi2.fmi2Boolean, int)}
            self._vr_t = fmi2.fmi2ValueReference
            self._fmi_step = fmu.fmi2DoStep
        else:
            from ctypes import c_bool, c_double
            from fmpy import fmi3

            self._types = {"Float64": ("fmi3GetFloat64", "fmi3SetFloat64", fmi3.fmi3Float64, float),
                           "Int32": ("fmi3GetInt32", "fmi3SetInt32", fmi3.fmi3Int32, int),
                           "Boolean": ("fmi3GetBoolean", "fmi3SetBoolean", fmi3.fmi3Boolean, bool)}
            self._vr_t = fmi3.fmi3ValueReference
            self._fmi_step = fmu.fmi3DoStep
            self._flags3 = [c_bool(), c_bool(), c_bool(), c_double()]
            self._flag_refs3 = [byref(x) for x in self._flags3]
        self._no_rollback = not self.can_get_set_state

    def _closed_error(self) -> None:
        raise FmuError(f"{self.describe()}: closed (or never instantiated): cannot get or set values")

    def _call_failed(self, fname: str) -> None:
        """A get/set call returned Error/Discard/Fatal: raise with the FMU's log."""
        self._phase = "error"
        raise FmuStepError(f"{self.describe()}: {fname} failed at t = {self.time_s!r} s"
                           f"{self._messages(self._mark_step) or '; the FMU logged nothing'}")

    def _groups(self, names: Sequence[str], setter: bool) -> list[_Group]:
        by_type: dict[str, tuple[list[int], list[int]]] = {}
        for p, n in enumerate(names):
            v = self.variables[n]
            vrs, pos = by_type.setdefault(v.type, ([], []))
            vrs.append(v.valueReference)
            pos.append(p)
        groups = []
        fmi3 = self.fmi_version == "3.0"
        for tname, (vrs, pos) in by_type.items():
            try:
                get_name, set_name, val_t, conv = self._types[tname]
            except KeyError:
                raise FmuError(f"{self.path}: variable {names[pos[0]]!r} has unsupported type {tname}") from None
            fname = set_name if setter else get_name
            groups.append(_Group(getattr(self._fmu, fname), fname, self._vr_t, val_t, vrs, pos, conv, fmi3,
                                 self._component))
        return groups

    def _initialize(self) -> None:
        fmu = self._fmu
        mark = self._n_logged
        try:
            if self._parameters:
                names = list(self._parameters)
                for g in self._groups(names, setter=True):
                    g.buf[:] = [g.conv(self._parameters[names[p]]) for p in g.pos]
                    g.call(*g.args)
            if self.fmi_version == "2.0":
                fmu.setupExperiment(startTime=self.start_time_s)
                fmu.enterInitializationMode()
            else:
                fmu.enterInitializationMode(startTime=self.start_time_s)
            fmu.exitInitializationMode()
        except self._FMICallException as exc:
            self._phase = "error"
            msg = f"initialisation of {self.instance_name!r} failed: {exc}{self._messages(mark)}"
            name = self._refused_parameter(mark)
            if name is not None:
                raise self._parameter_error(name, f"the FMU refuses its parameter {name} = "
                                                  f"{self._parameters[name]!r} ({msg})") from None
            raise FmuError(f"{self.path}: {msg}") from None
        self.time_s = self.start_time_s
        self._phase = "ok"

    def _messages(self, mark: int) -> str:
        new = list(self.log)[-(self._n_logged - mark):] if self._n_logged > mark else []
        if not new:
            return ""
        return "; FMU log: " + " | ".join(f"[{s}] {m}" for s, _, m in new[-5:])

    # -- ports
    def _resolve(self, names: Sequence[str], what: str, allowed: tuple[str, ...] | None) -> list[str]:
        if isinstance(names, str):
            names = [names]
        names = list(names)
        if not names:
            raise FmuError(f"{self.describe()}: expected at least one {what} name")
        if len(set(names)) != len(names):
            raise FmuError(f"{self.describe()}: duplicate {what} names in {names}")
        for n in names:
            v = self.variables.get(n)
            if v is None:
                pool = [x for x, vv in self.variables.items() if allowed is None or vv.causality in allowed]
                raise FmuError(f"{self.path}: no variable {n!r} ({what}){_near(n, pool or list(self.variables))}")
            if allowed is not None and v.causality not in allowed:
                raise FmuError(f"{self.path}: variable {n!r} has causality {v.causality!r}, expected "
                               f"{' or '.join(repr(a) for a in allowed)} for an {what}")
        return names

    def inputs(self, names: Sequence[str]) -> InputPort:
        """A port that sets these ``input`` variables (value references resolved once)."""
        names = self._resolve(names, "input", ("input",))
        return InputPort(self, names, self._groups(names, setter=True))

    def outputs(self, names: Sequence[str]) -> OutputPort:
        """A port that reads these variables (any causality: outputs, locals, parameters...)."""
        names = self._resolve(names, "output", None)
        return OutputPort(self, names, self._groups(names, setter=False))

    # -- stepping
    def do_step(self, t_s: float, h_s: float) -> None:
        """Advance the FMU from ``t_s`` by ``h_s`` seconds.

        Raises
        ------
        FmuStepError
            ``Discard`` (with the time; the caller may roll back with :meth:`set_state`), ``Error``
            or ``Fatal`` (with the FMU's logged messages), or an FMI 3 request to terminate.
        """
        if self._phase != "ok":
            raise FmuError(f"{self.describe()}: cannot step: the FMU is {self._phase}")
        mark = self._mark_step = self._n_logged
        try:
            if self.fmi_version == "2.0":
                self._fmi_step(self._component, t_s, h_s, self._no_rollback)
            else:
                f = self._flag_refs3
                self._fmi_step(self._component, t_s, h_s, self._no_rollback, f[0], f[1], f[2], f[3])
            status = 0
        except self._FMICallException as exc:
            status = exc.status
        if status <= 1 and self.fmi_version != "2.0" and self._flags3[1].value:
            self._phase = "terminated by the FMU"
            raise FmuStepError(f"{self.describe()}: the FMU asked to terminate the simulation "
                               f"in the step from t = {t_s!r} s{self._messages(mark)}")
        if status > 1:
            label = _STATUS[status] if 0 <= status < len(_STATUS) else str(status)
            if status == 2:
                self._phase = "discarded (roll back with set_state, or reset)"
                last = self._last_successful_time()
                extra = f"; last successful time {last!r} s" if last is not None else ""
                raise FmuStepError(f"{self.describe()}: discard in the step from t = {t_s!r} s by "
                                   f"h = {h_s!r} s{extra}{self._messages(mark)}")
            self._phase = "fatal" if status == 4 else "error"
            raise FmuStepError(f"{self.describe()}: {label} in the step from t = {t_s!r} s by "
                               f"h = {h_s!r} s{self._messages(mark) or '; the FMU logged nothing'}")
        self.time_s = t_s + h_s

    def _last_successful_time(self) -> float | None:
        try:
            if self.fmi_version == "2.0":
                from fmpy.fmi2 import fmi2LastSuccessfulTime
                return float(self._fmu.getRealStatus(fmi2LastSuccessfulTime))
            return float(self._flags3[3].value)
        except Exception:  # noqa: BLE001 - optional information
            return None

    # -- state
    def _need_state(self) -> None:
        if not self.can_get_set_state:
            raise FmuError(f"{self.path}: the FMU does not support getting and setting its state "
                           f"(canGetAndSetFMUstate is false)")
        if self._closed:
            raise FmuError(f"{self.describe()}: closed")

    def get_state(self) -> FmuState:
        """Snapshot the FMU state (freed on :meth:`free_state` or :meth:`close`)."""
        self._need_state()
        h = self._fmu.getFMUstate() if self.fmi_version == "2.0" else self._fmu.getFMUState()
        st = FmuState(h, self.time_s, self)
        self._states.append(st)
        return st

    def set_state(self, state: FmuState) -> None:
        """Restore a snapshot (also recovers from a ``Discard``)."""
        self._need_state()
        if state.owner is not self or state.handle is None:
            raise FmuError(f"{self.describe()}: state does not belong to this instance or was freed")
        if self.fmi_version == "2.0":
            self._fmu.setFMUstate(state.handle)
        else:
            self._fmu.setFMUState(state.handle)
        self.time_s = state.time_s
        self._phase = "ok"

    def free_state(self, state: FmuState) -> None:
        if state.handle is None or state.owner is not self:
            return
        if not self._closed and self._fmu is not None:
            if self.fmi_version == "2.0":
                self._fmu.freeFMUstate(state.handle)
            else:
                self._fmu.freeFMUState(state.handle)
        state.handle = None
        if state in self._states:
            self._states.remove(state)

    def reset(self) -> None:
        """Back to the start: FMI reset, the same parameters, initialisation at ``start_time_s``."""
        if self._closed:
            raise FmuError(f"{self.describe()}: closed")
        if self._phase == "fatal":
            raise FmuError(f"{self.describe()}: cannot reset after a Fatal error")
        for st in list(self._states):
            self.free_state(st)
        try:
            self._fmu.reset()
        except self._FMICallException as exc:
            raise FmuError(f"{self.describe()}: reset failed: {exc}") from None
        self._initialize()

    def close(self) -> None:
        """terminate + freeInstance, remove the extracted files; idempotent.

        Closing goes on past a failing FMI call (the instance is still freed, the files still
        removed) and never raises, so it cannot hide the run's own outcome; each failure is logged
        on the ``hil.fmi`` logger (warning, with the traceback) naming the FMU, the instance and
        the call."""
        if self._closed:
            return
        self._closed = True
        fmu = self._fmu
        if fmu is not None and getattr(fmu, "component", None):
            if self._phase != "fatal":
                for st in list(self._states):
                    self._close_call("free an FMU state", self.free_state, st)
            if getattr(self, "_phase", "") == "ok":
                self._close_call("terminate", fmu.terminate)
            self._close_call("freeInstance", fmu.freeInstance)
        elif fmu is not None:
            self._close_call("freeLibrary", fmu.freeLibrary)
        self._fmu = None
        self._component = None
        self._states.clear()
        if hasattr(self, "_finalizer"):
            self._finalizer()

    def _close_call(self, what: str, fn, *args) -> None:
        try:
            fn(*args)
        except Exception:  # noqa: BLE001 - logged; closing goes on
            _log.warning("%s: closing, %s failed", self.describe(), what, exc_info=True)

    def __enter__(self) -> "FmuSlave":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()

    def __repr__(self) -> str:
        return f"FmuSlave({str(self.path)!r}, {self.instance_name!r}, fmi {self.fmi_version})"
