"""hil.units: the one unit grammar, its conversions and the one name-suffix -> unit table."""

from __future__ import annotations

import math

import pytest

from hil import signals, units
from hil.constants import G_MPS2
from hil.units import SUFFIX_UNITS, UnitError, conversion, parse, unit_base, unit_from_name


@pytest.mark.parametrize("src, dst, scale, offset", [
    ("mm", "m", 1e-3, 0.0), ("deg", "rad", math.pi / 180, 0.0), ("km/h", "m/s", 1 / 3.6, 0.0),
    ("g", "m/s2", G_MPS2, 0.0), ("g", "m/s^2", G_MPS2, 0.0), ("deg/s", "rad/s", math.pi / 180, 0.0),
    ("rpm", "rad/s", 2 * math.pi / 60, 0.0), ("N.m", "kg.m2/s2", 1.0, 0.0), ("%", "1", 0.01, 0.0),
    ("degC", "K", 1.0, 273.15), ("m/s^2", "m/s2", 1.0, 0.0), ("1", "1", 1.0, 0.0),
    ("1/s", "rad/s", 1.0, 0.0), ("m", "mm", 1e3, 0.0)])
def test_conversions_against_known_factors(src, dst, scale, offset):
    s, o = conversion(src, dst)
    assert s == pytest.approx(scale, rel=1e-12) and o == pytest.approx(offset, abs=1e-12)


def test_g_is_a_gram_unless_converted_to_an_acceleration():
    assert conversion("g", "kg") == (1e-3, 0.0)
    assert conversion("g", "m/s2") == (G_MPS2, 0.0)


@pytest.mark.parametrize("unit", ["m/s2", "rad/s", "deg", "mm", "1", "m/s^2", "N.m", "degC", "%", "rad/s2",
                                  "kg.m2", "N.s/m", "°", "-"])
def test_parses_what_fmus_and_foreign_traces_write(unit):
    factor, offset, exps = parse(unit)
    assert factor > 0 and math.isfinite(offset)


@pytest.mark.parametrize("src, dst", [("s", "m"), ("m", "rad"), ("kg", "m/s2"), ("N", "m/s2")])
def test_different_dimensions_do_not_convert(src, dst):
    with pytest.raises(UnitError, match="different dimensions"):
        conversion(src, dst)


def test_an_unknown_unit_names_itself_and_the_grammar():
    with pytest.raises(UnitError, match=r"'m/sec'.*products with '\.'"):
        unit_base("m/sec")
    with pytest.raises(UnitError, match="unknown unit 'furlong'"):
        conversion("furlong", "m")


def test_declared_unit_wins_over_the_grammar():
    assert conversion("g", "m/s2", {"g": (9.80665, 0.0, {"m": 1, "s": -2})}) == (9.80665, 0.0)


@pytest.mark.parametrize("suffix, unit", sorted(SUFFIX_UNITS.items()))
def test_every_suffix_names_a_unit_of_the_grammar(suffix, unit):
    unit_base(unit)
    assert unit_from_name(f"some_signal{suffix}") == unit


def test_longest_suffix_wins_and_a_bare_suffix_is_no_name():
    assert unit_from_name("accel_x_mps2") == "m/s2" and unit_from_name("roll_acc_radps2") == "rad/s2"
    assert unit_from_name("heave_mm") == "mm" and unit_from_name("torque_Nm") == "N.m"
    assert unit_from_name("throttle") == "" and unit_from_name("_m") == ""


def _registry_signals():
    return [s for role in (signals.VEHICLE, signals.PLATFORM, signals.PLATFORM_POSE) for s in role.signals]


@pytest.mark.parametrize("sig", _registry_signals(), ids=lambda s: s.name)
def test_every_registry_signal_unit_is_its_name_suffix_unit(sig):
    assert sig.unit == (unit_from_name(sig.name) or "1")
    assert signals.unit_of(sig.name) == sig.unit


def test_units_is_the_only_unit_table():
    """build, mapping, the registry and regression use hil.units' functions, not copies."""
    from hil.analysis import foreign
    from hil.fmi import build, mapping

    assert build.unit_base is units.unit_base and foreign.unit_from_name is units.unit_from_name
    assert signals.unit_from_name is units.unit_from_name and mapping.units is units
