"""Cueing algorithms: one protocol (:mod:`hil.cueing.base`), several implementations.

Implementations register by name; the heavy ones are imported only when chosen::

    algo = hil.cueing.create("mpc", params={"horizon_s": 2.0}, platform=platform_cfg, dt_s=0.01)
    setpoint = algo.step(motion)
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping

from hil.config.bench import CUEING_ALGORITHMS, unknown_algorithm
from hil.cueing.base import DOF_NAMES, CueingAlgorithm, PlatformSetpoint, VehicleMotion
from hil.errors import ConfigError

__all__ = ["DOF_NAMES", "CueingAlgorithm", "PlatformSetpoint", "VehicleMotion",
           "register", "create", "available", "check_params", "check_tables", "check_preview", "scenario_preview",
           "resolve_params", "PREVIEW"]

#: name -> "module:factory" or a callable; the factory is called as factory(params, platform, dt_s,
#: file=...). The one registry, declared in layer 0 (:data:`hil.config.bench.CUEING_ALGORITHMS`) so
#: that the config schema's ``[cueing.<name>]`` tables are its names.
_REGISTRY: dict[str, str | Callable[..., CueingAlgorithm]] = CUEING_ALGORITHMS
#: name -> ``check(params, *, file)`` of an algorithm registered with one (:func:`register`); a
#: factory named as ``"module:attribute"`` is checked by its module's ``check_params`` if it has one.
_CHECKS: dict[str, Callable[..., None]] = {}


def register(name: str, factory: str | Callable[..., CueingAlgorithm],
             check: Callable[..., None] | None = None) -> None:
    """Register a cueing algorithm factory ``factory(params: Mapping, platform, dt_s, *, file)``;
    from then on the bench config accepts ``cueing.algorithm = name`` and a ``[cueing.<name>]``
    table (its parameters, handed to the factory). ``check(params, *, file)``, if given, validates
    that table without building the algorithm (:func:`check_tables`: raise :class:`ConfigError`)."""
    if not name.isidentifier():
        raise ValueError(f"register: an algorithm name is a TOML bare key and identifier, found {name!r}")
    _REGISTRY[name] = factory
    if check is not None:
        _CHECKS[name] = check
    else:
        _CHECKS.pop(name, None)


def available() -> list[str]:
    return sorted(_REGISTRY)


def _resolve(name: str) -> Callable[..., CueingAlgorithm]:
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(unknown_algorithm(name), key="cueing.algorithm") from None
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory


#: ``reference = "preview"``: the preview the scenario itself offers, resolved before the
#: algorithm is built (:func:`resolve_params`): ``oracle`` where the future motion is known
#: (telemetry, open-loop scenarios, offline manoeuvres), ``road`` on path-following scenarios.
PREVIEW = "preview"


def resolve_params(name: str, params: Mapping[str, Any] | None, source: Any,
                   file: str | None = None) -> dict[str, Any]:
    """``params`` of algorithm ``name`` with ``reference = "preview"`` resolved for ``source`` (a
    :class:`~hil.scenario.scenarios.Scenario` or a :class:`~hil.scenario.manoeuvres.Manoeuvre`).

    The mapping is fixed and reported (the run's ``summary.json`` shows the algorithm's
    parameters): the true future where the source has one, else the road ahead. A source with
    neither is a :class:`ConfigError` naming the key; no other method is ever put in its place.
    """
    out = dict(params or {})
    if out.get("reference") != PREVIEW:
        return out
    offers, what, sfile = _offers(source)
    if offers.get("future_motion"):
        out["reference"] = "oracle"
    elif offers.get("road"):
        out["reference"] = "road"
    else:
        raise ConfigError(f"reference 'preview' needs a preview (the future motion or the road ahead), "
                          f"which {what} does not give", key=f"cueing.{name}.reference", file=file or sfile)
    return out


def _checker(name: str) -> Callable[..., None] | None:
    check = _CHECKS.get(name)
    if check is None:
        factory = _REGISTRY.get(name)
        if factory is None:
            raise ConfigError(unknown_algorithm(name), key="cueing.algorithm")
        if isinstance(factory, str):
            check = getattr(importlib.import_module(factory.partition(":")[0]), "check_params", None)
    return check


def check_params(name: str, params: Mapping[str, Any] | None, *, file: str | None = None) -> None:
    """Validate ``[cueing.<name>]`` as building the algorithm would, without building it: its keys,
    types and ranges, and what follows from them alone (the optimal washout's LQ design); the
    checks against the platform and the cueing period come when it is built (:func:`create`). A
    :class:`ConfigError` names ``cueing.<name>.<key>`` and ``file``. ``reference = "preview"`` is
    accepted here: it is resolved against the scenario when the algorithm is built."""
    check = _checker(name)
    if check is None:
        return
    table = {k: v for k, v in (params or {}).items() if not (k == "reference" and v == PREVIEW)}
    try:
        check(table, file=file)
    except ConfigError:
        raise
    except (ValueError, ArithmeticError) as exc:
        raise ConfigError(f"the parameters cannot be used: {exc}", key=f"cueing.{name}", file=file) from None


def check_tables(cueing: Any, *, file: str | None = None) -> None:
    """Validate every algorithm table of a bench config's ``[cueing]``
    (:class:`hil.config.bench.CueingParams`): the selected algorithm's and every other table that
    sets a key (:func:`check_params`), so that a bad value in a table not in use is an error when
    the config is loaded, as it would be once that algorithm is chosen."""
    for name in sorted(cueing.tables):
        table = cueing.table(name)
        if table or name == cueing.algorithm:
            check_params(name, table, file=file)


def create(name: str, params: Mapping[str, Any] | None = None, platform: Any = None,
           dt_s: float = 0.01, *, file: str | None = None, source: Any = None) -> CueingAlgorithm:
    """Build the algorithm registered as ``name``.

    ``params`` is the algorithm's parameter table (``[cueing.<name>]`` in a config; unknown keys
    are errors), ``platform`` the :class:`hil.platform.kinematics.PlatformConfig` whose limits it must
    respect, ``dt_s`` the cueing period. ``source`` (a scenario or manoeuvre) resolves
    ``reference = "preview"`` (:func:`resolve_params`); without one that value is an error.
    A ``ValueError`` or ``ArithmeticError`` of the algorithm's construction (a design step that
    the parameters defeat: a Riccati equation, a factorisation) is a :class:`ConfigError` naming
    ``cueing.<name>`` and ``file``, with the reason.
    """
    params = params or {}
    if params.get("reference") == PREVIEW:
        if source is None:
            raise ConfigError("reference 'preview' is resolved against the scenario it runs on, and none "
                              "was given (hil.cueing.resolve_params)", key=f"cueing.{name}.reference", file=file)
        params = resolve_params(name, params, source, file=file)
    factory = _resolve(name)
    try:
        return factory(params, platform, dt_s, file=file)
    except ConfigError:
        raise
    except (ValueError, ArithmeticError) as exc:     # the algorithm's design step (LinAlgError is a ValueError)
        raise ConfigError(f"the parameters cannot be used: {type(exc).__name__}: {exc}", key=f"cueing.{name}",
                          file=file) from None


def _offers(source: Any) -> tuple[dict[str, bool], str, str | None]:
    """What a scenario (:class:`hil.scenario.scenarios.Scenario`) or an offline manoeuvre
    (:class:`hil.scenario.manoeuvres.Manoeuvre`) offers in advance, its description, its file."""
    offers = getattr(source, "offers", None)
    if offers is not None:
        return dict(offers), f"scenario {source.name!r} ({source.kind})", getattr(source, "file", None)
    if hasattr(source, "f_mps2") and hasattr(source, "omega_radps"):           # a Manoeuvre
        return ({"future_motion": True, "road": False,
                 "vehicle_state": getattr(source, "road_wheel_angle_rad", None) is not None},
                f"manoeuvre {source.name!r}", None)
    raise TypeError(f"check_preview: expected a Scenario or a Manoeuvre, found {type(source).__name__}")


def check_preview(algorithm: CueingAlgorithm, source: Any) -> None:
    """Raise :class:`ConfigError` before a run when ``algorithm`` cannot work on ``source``.

    ``algorithm.preview_needs`` (absent: nothing) says what its reference needs: ``"motion"``
    (the true future head motion: telemetry, offline manoeuvres), ``"road"`` (a road preview:
    path scenarios) or ``"vehicle_state"`` (speed and road-wheel angle in every sample). A method
    the source cannot serve is an error naming the key and the methods that would work, never a
    silent fallback.
    """
    from hil.cueing import references

    method = getattr(getattr(algorithm, "params", None), "reference", None)
    if method is None or getattr(algorithm, "preview_needs", None) is None:
        return
    offers, what, file = _offers(source)
    references.check_method(method, what=what, file=file, key=f"cueing.{algorithm.name}.reference", **offers)


def scenario_preview(algorithm: CueingAlgorithm, scenario: Any, t_s: float, *,
                     s_m: float | None = None, speed_mps: float | None = None, driver: Any = None) -> list | None:
    """The ``preview`` argument of ``algorithm.step`` for the cueing period starting at ``t_s``.

    ``"motion"``: the scenario's true future (``scenario.preview``, telemetry); ``"road"``: the
    road preview from the vehicle's current arc length ``s_m`` on the path (the path driver's
    ``s_m``) and forward speed ``speed_mps``, with the path driver's speed plan (``driver``,
    ``scenario.road_preview``); otherwise None. Call
    :func:`check_preview` once before the run.
    """
    need = getattr(algorithm, "preview_needs", None)
    n = int(getattr(algorithm, "preview_steps", 0))
    dt = float(algorithm.dt_s)
    if need == "motion":
        return scenario.preview(t_s, n, dt)
    if need == "road":
        if s_m is None or speed_mps is None:
            raise ValueError("scenario_preview: the road preview needs s_m and speed_mps")
        return scenario.road_preview(s_m, speed_mps, n, dt, t_s=t_s, driver=driver)
    return None
