"""Units: the grammar of unit strings, conversions between them, and the name-suffix → unit table.

Declared once here (layer 0) and used by the FMU build (``hil.fmi.build``: every Float64 of a
``variables.toml`` needs a unit of this grammar, its ``<UnitDefinitions>`` are written from
:func:`unit_base`), the role mapping of third-party FMUs (``hil.fmi.mapping``: :func:`conversion`),
the signal registry (``hil.signals``: a signal's unit from its name, :func:`unit_from_name`) and
the regression (``hil.analysis.regress``: the units of a foreign CSV's columns, and conforming
its columns to a golden's units).

Grammar (:func:`unit_base`), the Modelica/FMI unit strings the FMUs declare: products with
``.``, one or more ``/``, integer exponents appended to an atom (``"m/s2"``, ``"kg.m2"``,
``"N.s/m"``, ``"1/s"``, ``"1"``), atoms from :data:`ATOMS`; the result is an SI factor and the
exponents of the FMI base units :data:`BASE` (``rad`` counted as a base unit, as FMI's
``<BaseUnit rad=...>`` does). :func:`parse` accepts in addition what foreign FMUs and traces
write: the aliases of :data:`ALIASES` (``"m/s^2"``, ``"°"``, ``"rad/sec"``, ``"-"``, ...), ``"%"``
and the offset units ``degC`` / ``°C`` (SI value = factor * value + offset).

:func:`conversion` gives ``(scale, offset)`` between two units of one dimension. Two rules on top
of the grammar: ``"g"`` (also ``"gn"``, ``"g_n"``) against an acceleration means
:data:`hil.constants.G_MPS2`, the bench's gravity (``hil.constants`` says why that value); and an
angular quantity may be declared without its ``rad`` (``"1/s"`` for ``"rad/s"``), as many tools do.

:data:`SUFFIX_UNITS` is the naming convention of ``docs/conventions.md`` (``accel_x_mps2``,
``leg1_len_m``) plus the input-file suffixes that foreign traces use (``_mm``, ``_deg``,
``_kmph``, ...): the longest matching suffix gives the unit (:func:`unit_from_name`). A name
without a unit suffix gives ``""`` ("not said"): the registry reads that as dimensionless
(``"1"``, its convention for pedals and flags), the regression as an unknown unit of a foreign
column.

Why not pint: pint (0.25, measured) reads ``"rad/s"``, ``"deg"``, ``"mm"``, ``"1"``, ``"m/s^2"``,
``"N.m"``, ``"degC"`` and ``"%"``, but not the Modelica exponent form that every FMU here and most
FMI tools write (``"m/s2"``, ``"kg.m2"``, ``"rad/s2"``: "'s2' is not defined in the unit
registry"), so it would need this grammar in front of it anyway; and importing it with its
default registry takes about 0.9 s (``python -X importtime``), against about 25 ms for the whole
``hil`` command line. The grammar FMI needs is the small table and parser below.

>>> unit_base("N.m")
(1.0, {'kg': 1, 'm': 2, 's': -2})
>>> conversion("km/h", "m/s") == (1 / 3.6, 0.0)
True
>>> unit_from_name("accel_x_mps2"), unit_from_name("torque_Nm"), unit_from_name("throttle")
('m/s2', 'N.m', '')
"""

from __future__ import annotations

import math
import re
from typing import Mapping

from hil.constants import G_MPS2

__all__ = ["BASE", "ATOMS", "ALIASES", "SUFFIX_UNITS", "UnitError", "unit_base", "parse", "conversion",
           "unit_from_name"]

#: The FMI base units (``<BaseUnit kg= m= s= A= K= mol= cd= rad=>``), in that order.
BASE = ("kg", "m", "s", "A", "K", "mol", "cd", "rad")
#: Atom -> (factor to SI, exponents of :data:`BASE`).
ATOMS: dict[str, tuple[float, dict[str, int]]] = {
    "m": (1.0, {"m": 1}), "mm": (1e-3, {"m": 1}), "cm": (1e-2, {"m": 1}), "km": (1e3, {"m": 1}),
    "s": (1.0, {"s": 1}), "ms": (1e-3, {"s": 1}), "min": (60.0, {"s": 1}), "h": (3600.0, {"s": 1}),
    "kg": (1.0, {"kg": 1}), "g": (1e-3, {"kg": 1}), "t": (1e3, {"kg": 1}),
    "rad": (1.0, {"rad": 1}), "deg": (math.pi / 180.0, {"rad": 1}),
    "rev": (2.0 * math.pi, {"rad": 1}), "rpm": (2.0 * math.pi / 60.0, {"rad": 1, "s": -1}),
    "N": (1.0, {"kg": 1, "m": 1, "s": -2}), "kN": (1e3, {"kg": 1, "m": 1, "s": -2}),
    "Hz": (1.0, {"s": -1}), "J": (1.0, {"kg": 1, "m": 2, "s": -2}),
    "W": (1.0, {"kg": 1, "m": 2, "s": -3}), "kW": (1e3, {"kg": 1, "m": 2, "s": -3}),
    "Pa": (1.0, {"kg": 1, "m": -1, "s": -2}), "bar": (1e5, {"kg": 1, "m": -1, "s": -2}),
    "A": (1.0, {"A": 1}), "V": (1.0, {"kg": 1, "m": 2, "s": -3, "A": -1}), "K": (1.0, {"K": 1}),
    "mol": (1.0, {"mol": 1}), "cd": (1.0, {"cd": 1}),
}
#: Spellings of foreign FMUs and traces -> the grammar's (:func:`parse`).
ALIASES = {"°": "deg", "degree": "deg", "degrees": "deg", "sec": "s", "°/s": "deg/s", "rad/sec": "rad/s",
           "meter": "m", "metre": "m", "-": "1", "": "1", "m/s^2": "m/s2", "rad/s^2": "rad/s2",
           "deg/s^2": "deg/s2", "N*m": "N.m", "Nm": "N.m", "kph": "km/h"}
#: Offset units: name -> (factor, offset, exponents), SI value = factor * value + offset.
_OFFSET_UNITS = {"degC": (1.0, 273.15, {"K": 1}), "°C": (1.0, 273.15, {"K": 1}), "Celsius": (1.0, 273.15, {"K": 1})}
#: Dimensionless fractions outside the FMI grammar.
_FRACTIONS = {"%": 0.01}
#: Names of the unit "g" (standard acceleration of gravity) when converted to an acceleration.
_GRAVITY_UNITS = ("g", "gn", "g_n")
_ACCELERATION = {"m": 1, "s": -2}

#: Name suffix -> unit, the one table of the naming convention (``docs/conventions.md``); the
#: longest matching suffix wins (:func:`unit_from_name`).
SUFFIX_UNITS: dict[str, str] = {
    "_s": "s", "_ms": "ms", "_m": "m", "_mm": "mm", "_km": "km", "_rad": "rad", "_deg": "deg",
    "_mps": "m/s", "_kmph": "km/h", "_mps2": "m/s2", "_radps": "rad/s", "_degps": "deg/s",
    "_radps2": "rad/s2", "_N": "N", "_Nm": "N.m", "_kg": "kg", "_kgm2": "kg.m2", "_hz": "Hz", "_Hz": "Hz",
    "_rpm": "rpm", "_W": "W", "_J": "J",
}

_TERM = re.compile(r"^([A-Za-z]+)(-?\d+)?$")


class UnitError(ValueError):
    """A unit string outside the grammar, or two units of different dimensions."""


def unit_base(unit: str) -> tuple[float, dict[str, int]]:
    """SI factor and base-unit exponents of a unit string of the FMI grammar (no aliases).

    >>> unit_base("rad/s2")
    (1.0, {'s': -2, 'rad': 1})

    Raises
    ------
    UnitError
        For an unknown atom or a malformed string (the message lists the known atoms).
    """
    factor, exps = 1.0, {b: 0 for b in BASE}
    parts = unit.split("/")
    for k, part in enumerate(parts):
        sign = 1 if k == 0 else -1
        if part == "1" and (k == 0 or len(parts) == 1):
            continue
        for term in part.split("."):
            m = _TERM.match(term)
            if not m or m.group(1) not in ATOMS:
                raise UnitError(f"unknown unit {unit!r} (term {term!r}); write products with '.', "
                                f"quotients with '/', exponents as digits (m/s2, kg.m2, N.s/m) "
                                f"from: 1, {', '.join(ATOMS)}")
            power = sign * int(m.group(2) or 1)
            f, e = ATOMS[m.group(1)]
            factor *= f ** power
            for b, n in e.items():
                exps[b] += n * power
    return factor, {b: n for b, n in exps.items() if n}


def parse(unit: str, declared: Mapping[str, tuple[float, float, dict]] | None = None
          ) -> tuple[float, float, dict[str, int]]:
    """``(factor, offset, exponents)`` of a unit as FMUs and traces write it: SI = factor * x + offset.

    ``declared``: unit name -> (factor, offset, exponents) an FMU declares itself (its
    ``<UnitDefinitions>``); those win over the grammar.

    Raises
    ------
    UnitError
        The unit is neither declared, nor an alias, nor of the grammar.
    """
    if declared and unit in declared:
        return declared[unit]
    u = ALIASES.get(unit.strip(), unit.strip())
    if u in _OFFSET_UNITS:
        return _OFFSET_UNITS[u]
    if u in _FRACTIONS:
        return _FRACTIONS[u], 0.0, {}
    try:
        f, e = unit_base(u)
    except UnitError:
        raise UnitError(f"unknown unit {unit!r}") from None
    return f, 0.0, e


def conversion(from_unit: str, to_unit: str,
               declared: Mapping[str, tuple[float, float, dict]] | None = None) -> tuple[float, float]:
    """``(scale, offset)`` with ``value_to = scale * value_from + offset``.

    ``declared`` applies to ``from_unit`` (:func:`parse`). ``"g"`` against an acceleration is
    :data:`~hil.constants.G_MPS2`; an angular unit converts to the same unit without ``rad``.

    Raises
    ------
    UnitError
        ``"unknown unit ..."`` (either side) or ``"different dimensions"``.
    """
    tf, to, te = parse(to_unit)
    ff, fo, fe = parse(from_unit, declared)
    if from_unit.strip() in _GRAVITY_UNITS and te == _ACCELERATION and not (declared and from_unit in declared):
        ff, fo, fe = G_MPS2, 0.0, dict(_ACCELERATION)
    same = fe == te
    if not same:  # angles declared dimensionless (1/s for rad/s) are accepted
        strip = lambda e: {k: v for k, v in e.items() if k != "rad"}  # noqa: E731
        same = strip(fe) == strip(te) and ("rad" not in fe or "rad" not in te)
    if not same:
        raise UnitError(f"cannot convert {from_unit!r} to {to_unit!r} (different dimensions)")
    return ff / tf, (fo - to) / tf


def unit_from_name(name: str) -> str:
    """The unit a name's suffix declares (:data:`SUFFIX_UNITS`, longest suffix), ``""`` if none."""
    best = ""
    for suffix in SUFFIX_UNITS:
        if name.endswith(suffix) and len(name) > len(suffix) and len(suffix) > len(best):
            best = suffix
    return SUFFIX_UNITS.get(best, "")
