"""A pure-Python co-simulation slave with :class:`hil.fmi.slave.FmuSlave`'s interface, for tests:
the master and the supervisor's policies are exercised on plain functions, without an FMU.

    slave = MockSlave(step, inputs={"u": 0.0}, outputs={"y": 0.0})
"""

from __future__ import annotations

import copy
import difflib
import math
from collections import deque
from typing import Any, Callable, Mapping, Sequence

from hil.errors import FmuError, FmuStepError
from hil.fmi.slave import FmuState


def _near(name: str, choices: Sequence[str]) -> str:
    best = difflib.get_close_matches(name, list(choices), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(repr(b) for b in best)}?)" if best else ""


def _nonfinite(owner: str, names: Sequence[str], values: Sequence[float], what: str, t_s: float) -> None:
    bad = [f"{n} = {v!r}" for n, v in zip(names, values) if not math.isfinite(v)]
    if bad:
        raise FmuStepError(f"{owner}: non-finite {what} at t = {t_s!r} s: {', '.join(bad)}")


class _MockInputPort:
    def __init__(self, slave: "MockSlave", names: list[str]):
        self.names = names
        self.units = [slave.units.get(n, "") for n in names]
        self._slave = slave

    def set(self, values: Sequence[float]) -> None:
        if len(values) != len(self.names):
            raise FmuError(f"{self._slave.describe()}: expected {len(self.names)} input values for "
                           f"{self.names}, found {len(values)}")
        vals = [float(v) for v in values]
        _nonfinite(self._slave.describe(), self.names, vals, "input", self._slave.time_s)
        self._slave.values.update(zip(self.names, vals))

    __call__ = set


class _MockOutputPort:
    def __init__(self, slave: "MockSlave", names: list[str]):
        self.names = names
        self.units = [slave.units.get(n, "") for n in names]
        self._slave = slave

    def get(self) -> list[float]:
        v = self._slave.values
        out = [float(v[n]) for n in self.names]
        _nonfinite(self._slave.describe(), self.names, out, "output", self._slave.time_s)
        return out

    __call__ = get


class MockSlave:
    """A pure-Python slave from plain functions, with :class:`FmuSlave`'s interface.

    Parameters
    ----------
    step : callable
        ``step(t_s, h_s, values) -> None | "ok" | "discard" | "error" | ("error", message)``;
        ``values`` is a dict of every variable (parameters, inputs, outputs and any state the
        function keeps there); update outputs in place. The statuses map as an FMU's do.
    inputs, outputs, parameters : dict of str to float
        Variables and their start values.
    parameter_values : dict of str to float, optional
        Values set over the parameters' start values (as ``FmuSlave``'s ``parameters``).
    instance_name : str
    init : callable, optional
        ``init(values)`` at initialisation (after parameters are set), like exitInitializationMode.
    units : dict of str to str, optional
    can_get_set_state : bool
    start_time_s : float
    """

    def __init__(self, step: Callable[[float, float, dict], Any], *, inputs: Mapping[str, float] = (),
                 outputs: Mapping[str, float] = (), parameters: Mapping[str, float] | None = None,
                 instance_name: str = "mock", init: Callable[[dict], Any] | None = None,
                 units: Mapping[str, str] | None = None, can_get_set_state: bool = True,
                 start_time_s: float = 0.0, parameter_values: Mapping[str, float] | None = None):
        self._step = step
        self._init = init
        self.instance_name = instance_name
        self.fmi_version = "mock"
        self.causality = {**{n: "parameter" for n in dict(parameters or {})},
                          **{n: "input" for n in dict(inputs)}, **{n: "output" for n in dict(outputs)}}
        self._start = {**dict(parameters or {}), **dict(inputs), **dict(outputs)}
        self.units = dict(units or {})
        self.can_get_set_state = can_get_set_state
        self.start_time_s = float(start_time_s)
        self._overrides = dict(parameter_values or {})
        for n in self._overrides:
            if self.causality.get(n) != "parameter":
                raise FmuError(f"{self.describe()}: parameter {n!r} is not a parameter of the mock"
                               + _near(n, [k for k, c in self.causality.items() if c == "parameter"]))
        self.log: deque = deque(maxlen=200)
        self._closed = False
        self._initialize()

    def describe(self) -> str:
        return f"mock ({self.instance_name})"

    def _initialize(self) -> None:
        self.values = copy.deepcopy(self._start)
        self.values.update(self._overrides)
        if self._init is not None:
            self._init(self.values)
        self.time_s = self.start_time_s
        self._phase = "ok"

    def _resolve(self, names: Sequence[str], what: str, allowed: tuple[str, ...] | None) -> list[str]:
        names = [names] if isinstance(names, str) else list(names)
        for n in names:
            c = self.causality.get(n)
            if c is None:
                raise FmuError(f"{self.describe()}: no variable {n!r} ({what}){_near(n, list(self.causality))}")
            if allowed is not None and c not in allowed:
                raise FmuError(f"{self.describe()}: variable {n!r} has causality {c!r}, expected "
                               f"{' or '.join(repr(a) for a in allowed)} for an {what}")
        return names

    def inputs(self, names: Sequence[str]) -> _MockInputPort:
        return _MockInputPort(self, self._resolve(names, "input", ("input",)))

    def outputs(self, names: Sequence[str]) -> _MockOutputPort:
        return _MockOutputPort(self, self._resolve(names, "output", None))

    def do_step(self, t_s: float, h_s: float) -> None:
        if self._closed:
            raise FmuError(f"{self.describe()}: closed")
        if self._phase != "ok":
            raise FmuError(f"{self.describe()}: cannot step: the slave is {self._phase}")
        status = self._step(t_s, h_s, self.values)
        message = ""
        if isinstance(status, tuple):
            status, message = status
        if status in (None, "ok"):
            self.time_s = t_s + h_s
            return
        if message:
            self.log.append((status.capitalize(), "mock", message))
            message = f"; FMU log: [{status.capitalize()}] {message}"
        if status == "discard":
            self._phase = "discarded (roll back with set_state, or reset)"
            raise FmuStepError(f"{self.describe()}: discard in the step from t = {t_s!r} s by "
                               f"h = {h_s!r} s{message}")
        if status == "error":
            self._phase = "error"
            raise FmuStepError(f"{self.describe()}: Error in the step from t = {t_s!r} s by "
                               f"h = {h_s!r} s{message or '; the FMU logged nothing'}")
        raise FmuError(f"{self.describe()}: step function returned {status!r}, expected None, 'ok', "
                       f"'discard' or 'error'")

    def get_state(self) -> FmuState:
        if not self.can_get_set_state:
            raise FmuError(f"{self.describe()}: the slave does not support getting and setting its state")
        return FmuState(copy.deepcopy(self.values), self.time_s, self)

    def set_state(self, state: FmuState) -> None:
        if not self.can_get_set_state:
            raise FmuError(f"{self.describe()}: the slave does not support getting and setting its state")
        if state.owner is not self or state.handle is None:
            raise FmuError(f"{self.describe()}: state does not belong to this instance or was freed")
        self.values = copy.deepcopy(state.handle)
        self.time_s = state.time_s
        self._phase = "ok"

    def free_state(self, state: FmuState) -> None:
        state.handle = None

    def reset(self) -> None:
        self._initialize()

    def close(self) -> None:
        self._closed = True

    def __enter__(self) -> "MockSlave":
        return self

    def __exit__(self, *exc: Any) -> None:
        self.close()
