"""The one table of likely unit mistakes (planner/unit_mistakes.py) and the files and
options that name them from it."""

from __future__ import annotations

import math

import pytest

from planner.errors import ParameterError
from planner.unit_mistakes import UNIT_MISTAKES, unit_mistake


@pytest.mark.parametrize("value, lo, hi, unit, what, meant", [
    (30.0, 0.1, 1.0, "rad", "degrees given as radians", math.radians(30.0)),
    (0.5, 5.0, 60.0, "deg", "radians given as degrees", math.degrees(0.5)),
    (15.0, 0.002, 0.05, "m", "millimetres given as metres", 0.015),
    (20.0, 0.05, 0.4, "m", "centimetres given as metres", 0.2),
    (0.36, 20.0, 60.0, "cm", "metres given as centimetres", 36.0),
    (20.0, 0.0, 1.0, "s", "milliseconds given as seconds", 0.02),
    (1800.0, 1.0, 360.0, "min", "seconds given as minutes", 30.0),
    (75000.0, 20.0, 250.0, "kg", "grams given as kilograms", 75.0),
    (20.0, 0.05, 1.5, "fraction", "a percentage given as a fraction", 0.2),
])
def test_each_mistake_names_itself_and_the_value_meant(value, lo, hi, unit, what, meant):
    assert unit_mistake(value, lo, hi, unit) == (what, pytest.approx(meant))


def test_no_mistake_fits_a_value_no_conversion_brings_into_range():
    assert unit_mistake(1e6, 0.002, 0.05, "m") is None        # 1 km as millimetres
    assert unit_mistake(-3.0, 20.0, 250.0, "kg") is None
    assert unit_mistake(5.0, 0.0, 1.0, "-") is None           # no table: a mistyped value
    assert "-" not in UNIT_MISTAKES


def test_centimetres_are_named_before_millimetres_where_both_fit():
    """3 in a field of 0.3 mm to 30 cm (the edge margin) fits as 3 cm and as 3 mm: the
    table's order decides, centimetres first (the default edge margin is 3 cm)."""
    assert unit_mistake(3.0, 0.0003, 0.3, "m")[0] == "centimetres given as metres"


def test_a_threshold_typed_in_radians_under_its_degree_key_is_named():
    """From the one table, the configuration's thresholds given in degrees now name a
    radian typed under the degree key (before: "a mistyped value?")."""
    from runtime.supervisor import plausible

    with pytest.raises(ParameterError, match=r"radians given as degrees\? use the radian key"):
        plausible("supervisor.start_tolerance_deg", 0.05, 0.2, 10.0, "deg")
    with pytest.raises(ParameterError, match=r"degrees given as radians\? use the _deg key"):
        plausible("supervisor.start_tolerance_rad", 3.0, math.radians(0.2),
                  math.radians(10.0), "rad")
    with pytest.raises(ParameterError, match=r"a mistyped value\?"):
        plausible("supervisor.min_margin", -1.0, 0.0, 0.5, "-")
