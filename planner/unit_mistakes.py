"""The likely unit mistake behind an implausible value, for every file and option a user
writes (limits, patient and bed files, ``cradle.toml``, a schedule, a patient profile, the
turn angle): one table, so that a new mistake is added in one place.

A value ``v`` of a field in unit ``u`` that lies outside its plausible range ``[lo, hi]``
(in ``u``) was probably typed in another unit when, converted as that mistake implies, it
lies inside: e.g. a field in metres holding 110 is ``110 mm = 0.11 m``. The mistakes of
each unit are tried in the order of :data:`UNIT_MISTAKES`; the first that fits names it.
The callers word the advice (which key to write, the corrected value) for their file.
"""

from __future__ import annotations

import math
from collections.abc import Callable

UNIT_MISTAKES: dict[str, tuple[tuple[str, Callable[[float], float]], ...]] = {
    "rad": (("degrees given as radians", math.radians),),
    "deg": (("radians given as degrees", math.degrees),),
    "m": (("centimetres given as metres", lambda v: v / 100.0),
          ("millimetres given as metres", lambda v: v / 1000.0)),
    "cm": (("metres given as centimetres", lambda v: v * 100.0),),
    "s": (("milliseconds given as seconds", lambda v: v / 1000.0),),
    "min": (("seconds given as minutes", lambda v: v / 60.0),),
    "kg": (("grams given as kilograms", lambda v: v / 1000.0),),
    "fraction": (("a percentage given as a fraction", lambda v: v / 100.0),),
}
"""For each unit a field is written in: the mistakes tried, each ``(what was done, the
value as it was meant, in the field's unit)``. ``fraction``: a dimensionless share (a
friction coefficient) that a percentage may have been typed for."""


def unit_mistake(value: float, lo: float, hi: float, unit: str) -> tuple[str, float] | None:
    """The first mistake of :data:`UNIT_MISTAKES` ``[unit]`` that brings ``value`` into
    ``[lo, hi]`` (all in ``unit``): ``(what was done, the value as meant)``; None when none
    does (or the unit has no table: a mistyped value)."""
    for what, meant in UNIT_MISTAKES.get(unit, ()):
        corrected = meant(value)
        if lo <= corrected <= hi:
            return what, corrected
    return None
