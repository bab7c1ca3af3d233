"""Unit conversion between connector units (no FMUs)."""
import math

import pytest

from mm_cosim.cosim.ssp import Unit
from mm_cosim.cosim.units import UnitError, conversion


@pytest.mark.parametrize("a, b, factor, offset", [
    ("m", "mm", 1000.0, 0.0),
    ("km/h", "m/s", 1 / 3.6, 0.0),
    ("deg", "rad", math.pi / 180, 0.0),
    ("rpm", "rad/s", 2 * math.pi / 60, 0.0),
    ("degC", "K", 1.0, 273.15),
    ("K", "degC", 1.0, -273.15),
    ("N.s/m", "kg/s", 1.0, 0.0),
    ("N/(m.s)", "kg.s-3", 1.0, 0.0),
    ("m/s2", "m/s^2", 1.0, 0.0),
    ("N.m", "J", 1.0, 0.0),
    ("1", "m", 1.0, 0.0),  # unspecified on one side: passed through
    (None, "N", 1.0, 0.0),
])
def test_conversions(a, b, factor, offset):
    f, o = conversion(a, b)
    assert f == pytest.approx(factor, rel=1e-12) and o == pytest.approx(offset, abs=1e-12)


@pytest.mark.parametrize("a, b", [("m", "N"), ("rad/s", "1/s"), ("m/s", "m"), ("furlong", "m"), ("m)", "m")])
def test_not_convertible(a, b):
    with pytest.raises(UnitError):
        conversion(a, b)


def test_ssd_unit_definitions_take_precedence():
    defs = {"inch": Unit("inch", (0, 1, 0, 0, 0, 0, 0, 0), 0.0254)}
    assert conversion("inch", "mm", defs)[0] == pytest.approx(25.4)
