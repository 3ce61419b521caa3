"""Cueing algorithms: one protocol (:mod:`hil.cueing.base`), several implementations.

Implementations register by name; the heavy ones are imported only when chosen::

    algo = hil.cueing.create("mpc", params={"horizon_s": 2.0}, platform=platform_cfg, dt_s=0.01)
    setpoint = algo.step(motion)
"""

from __future__ import annotations

import importlib
from typing import Any, Callable, Mapping

from hil.config import near_miss
from hil.cueing.base import DOF_NAMES, CueingAlgorithm, PlatformSetpoint, VehicleMotion
from hil.errors import ConfigError

__all__ = ["DOF_NAMES", "CueingAlgorithm", "PlatformSetpoint", "VehicleMotion",
           "register", "create", "available"]

#: name -> "module:factory"; the factory is called as factory(params, platform, dt_s).
_REGISTRY: dict[str, str | Callable[..., CueingAlgorithm]] = {
    "washout": "hil.cueing.washout:create",
    "mpc": "hil.cueing.mpc:create",
}


def register(name: str, factory: str | Callable[..., CueingAlgorithm]) -> None:
    """Register a cueing algorithm factory ``factory(params: Mapping, platform, dt_s)``."""
    _REGISTRY[name] = factory


def available() -> list[str]:
    return sorted(_REGISTRY)


def _resolve(name: str) -> Callable[..., CueingAlgorithm]:
    try:
        factory = _REGISTRY[name]
    except KeyError:
        raise ConfigError(f"unknown cueing algorithm {name!r}{near_miss(name, _REGISTRY)}; "
                          f"available: {', '.join(available())}", key="cueing.algorithm") from None
    if isinstance(factory, str):
        module, _, attr = factory.partition(":")
        factory = getattr(importlib.import_module(module), attr)
    return factory


def create(name: str, params: Mapping[str, Any] | None = None, platform: Any = None,
           dt_s: float = 0.01, *, file: str | None = None) -> CueingAlgorithm:
    """Build the algorithm registered as ``name``.

    ``params`` is the algorithm's parameter table (``[cueing.<name>]`` in a config; unknown keys
    are errors), ``platform`` the :class:`hil.platform.kinematics.PlatformConfig` whose limits it must
    respect, ``dt_s`` the cueing period.
    """
    return _resolve(name)(params or {}, platform, dt_s, file=file)
