"""Frozen, validated parameters of the patient, the bed and the limits.

SI units throughout: metres, radians, kilograms, newtons, seconds. Degrees appear only at
the interface: a mapping (TOML file, CLI) may give an angle field ``foo`` as ``foo_deg``.
Every constructor validates; a bad value raises :class:`~planner.errors.ParameterError`
naming the field, the value and the reason.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import math
import re
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np

from .errors import DataError, ImplausibleValue, ParameterError
from .files import TOML_MAX_BYTES, TOML_MAX_DEPTH, read_input_text
from .unit_mistakes import unit_mistake

GRAVITY = 9.81
"""Gravitational acceleration [m/s^2]."""


def _check_finite(name: str, value) -> float:
    """A finite number, strictly: a bool (TOML ``true``) or a string (``"0.2"``) is refused,
    not converted."""
    if isinstance(value, bool):
        raise ParameterError(name, value, "must be a number, not true/false")
    if isinstance(value, str):
        raise ParameterError(name, value, "must be a number, not a string (write it without quotes)")
    if not isinstance(value, (int, float, np.integer, np.floating)):
        raise ParameterError(name, value, f"must be a number, not a {type(value).__name__}")
    v = float(value)
    if not math.isfinite(v):
        raise ParameterError(name, value, "must be finite (not NaN or infinite)")
    return v


def _positive(name: str, value) -> float:
    v = _check_finite(name, value)
    if v <= 0.0:
        raise ParameterError(name, value, "must be > 0")
    return v


def _point(name: str, value) -> tuple[float, float]:
    if not isinstance(value, (list, tuple, np.ndarray)) or len(value) != 2:
        raise ParameterError(name, value, "must be a pair (x, y) in metres")
    x, y = value
    return (_check_finite(f"{name}[0]", x), _check_finite(f"{name}[1]", y))


_DOTTED_KEY = re.compile(r"""(?:(?:[A-Za-z0-9_-]+|"[^"\n]*"|'[^'\n]*')[ \t]*\.[ \t]*)"""
                         f"{{{TOML_MAX_DEPTH}}}")
"""A key of more than :data:`~planner.files.TOML_MAX_DEPTH` dotted parts (``x.x.x...``)."""


def _depth(obj) -> int:
    """How deep tables and arrays nest in ``obj`` (0: a scalar), without recursion."""
    deepest, stack = 0, [(obj, 0)]
    while stack:
        o, d = stack.pop()
        if isinstance(o, dict):
            o = list(o.values())
        if isinstance(o, list):
            deepest = max(deepest, d + 1)
            if deepest > TOML_MAX_DEPTH:
                break
            stack.extend((v, d + 1) for v in o)
    return deepest


def read_toml(path: str | Path, what: str = "file") -> dict:
    """The table of a TOML file; a missing or malformed file is a :class:`DataError` that
    names it (``what`` says which kind of file, e.g. "scenario file")."""
    p = Path(path)
    text = read_input_text(p, what, TOML_MAX_BYTES)
    too_deep = DataError(f"{p} nests tables, arrays or dotted keys more than {TOML_MAX_DEPTH} "
                         f"deep: not a {what}", hint=f"check that this is a {what}")
    if _DOTTED_KEY.search(text):     # tomllib's memory grows with the square of a key's parts
        raise too_deep
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise DataError(f"{p} is not valid TOML: {exc}", hint="fix the file") from None
    except RecursionError:           # arrays or inline tables nested thousands deep
        raise too_deep from None
    except ValueError:               # an integer of more digits than Python converts (4300)
        raise DataError(f"{p} holds a number of thousands of digits: not a {what}",
                        hint=f"check that this is a {what}") from None
    if _depth(data) > TOML_MAX_DEPTH:
        raise too_deep
    return data


def one_spelling(source: str, data: Mapping[str, Any], rad_key: str, deg_key: str) -> None:
    """Refuse (:class:`ParameterError`) a mapping that gives an angle both as ``rad_key``
    [rad] and as ``deg_key`` [deg]: one would silently win over the other."""
    if rad_key in data and deg_key in data:
        raise ParameterError(f"{source}.{deg_key}", data[deg_key],
                             f"{rad_key} = {data[rad_key]!r:.40} is given too: give one of "
                             f"{rad_key} [rad] and {deg_key} [deg], not both")


class _Params:
    """Shared helpers: construction from a mapping (with ``*_deg``), dict, fingerprint."""

    _angle_fields: tuple[str, ...] = ()

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "parameters"):
        """Build from a mapping of field names (angles may be given as ``<field>_deg``).

        Unknown keys are refused so that a misspelt key is never silently ignored. What a
        mapping brings in (a file a user wrote, a plan file) must also be plausible
        (:meth:`check_plausible`): a value far outside what a bed or a patient can be is
        refused with the likely mistake named (centimetres as metres, degrees as radians).
        """
        if not isinstance(data, Mapping):
            raise ParameterError(source, data, f"must be a table of keys and values, not a "
                                               f"{type(data).__name__}")
        names = {f.name for f in fields(cls)}  # type: ignore[arg-type]  # subclasses are dataclasses
        kwargs: dict[str, Any] = {}
        for key, value in data.items():
            if key.endswith("_deg") and key[:-4] in cls._angle_fields:
                one_spelling(source, data, key[:-4], key)
            if key.endswith("_deg") and key[:-4] in cls._angle_fields:
                kwargs[key[:-4]] = math.radians(_check_finite(key, value))
            elif key in names:
                kwargs[key] = tuple(value) if isinstance(value, list) else value
            else:
                raise ParameterError(f"{source}.{key}", value,
                                     f"unknown key; known keys: {', '.join(sorted(names))}")
        try:
            obj = cls(**kwargs)
            obj.check_plausible()
        except ParameterError as exc:
            field = exc.name.rsplit(".", 1)[-1]
            if field not in cls._angle_fields or f"{field}_deg" not in data:
                raise
            raise cls._as_typed_in_degrees(exc, field, data[f"{field}_deg"]) from None
        return obj

    @classmethod
    def _as_typed_in_degrees(cls, exc: ParameterError, field: str, typed) -> ParameterError:
        """``exc`` about angle ``field``, which was given as ``<field>_deg = typed``, said
        of what was typed: its key and value, and a plausible range in degrees (found by a
        hostile test: ``theta_max_deg = 1000`` was refused as ``limits.theta_max =
        17.453292519943297``, a number the user never wrote)."""
        reason = exc.reason
        if isinstance(exc, ImplausibleValue):
            reason = (f"implausible: expected {math.degrees(exc.low):.3g} to "
                      f"{math.degrees(exc.high):.3g} deg{cls._rate_suffix(field)} "
                      f"({exc.mistake})")
        return ParameterError(f"{exc.name}_deg", typed, reason)

    @staticmethod
    def _rate_suffix(field: str) -> str:
        """``/s``, ``/s^2``, ``/s^3`` for a rate, acceleration or jerk field, else ""."""
        return {"rate": "/s", "acc": "/s^2", "jerk": "/s^3"}.get(field.split("_")[-1], "")

    _prefix = "parameters"
    _plausible: dict[str, tuple[float, float]] = {}
    _units: dict[str, str] = {}
    """Plausible range ``(low, high)`` of each scalar field, in SI units."""

    def _mistake(self, name: str, value: float, lo: float, hi: float) -> str:
        """The likely mistake behind an implausible ``value`` of field ``name``
        (:func:`planner.unit_mistakes.unit_mistake`): an angle typed in degrees, or typed
        in radians under its ``_deg`` key (judged in degrees, as it was typed), a length in
        millimetres or centimetres."""
        if name in self._angle_fields:
            if found := unit_mistake(value, lo, hi, "rad"):
                return f"{found[0]}? write {name}_deg = {value:g}"
            typed = math.degrees(value)      # as typed under the _deg key
            if found := unit_mistake(typed, math.degrees(lo), math.degrees(hi), "deg"):
                return (f"{found[0]}? write {name} = {typed:g} or "
                        f"{name}_deg = {found[1]:.3g}")
        elif self._length(name) and (found := unit_mistake(value, lo, hi, "m")):
            return f"{found[0]}?"
        return "a mistyped value?"

    def _length(self, name: str) -> bool:
        return False

    def check_plausible(self) -> None:
        """Refuse a value outside :attr:`_plausible` (a :class:`ParameterError` that names
        the field, the range and the likely mistake). The constructor checks only what the
        model needs (finite, positive, ordered), so that the model can work with
        normalised bodies; what a user enters is checked here as well."""
        for name, (lo, hi) in self._plausible.items():
            v = getattr(self, name)
            if not lo <= v <= hi:
                unit = self._units.get(name, "")
                if name in self._angle_fields:
                    unit += f" ({math.degrees(lo):.3g} to {math.degrees(hi):.3g} in degrees)"
                mistake = self._mistake(name, v, lo, hi)
                raise ImplausibleValue(f"{self._prefix}.{name}", v, lo, hi,
                                       self._units.get(name, ""), mistake,
                                       f"implausible: expected {lo:g} to {hi:g}{unit} "
                                       f"({mistake})")

    @classmethod
    def from_toml(cls, path: str | Path):
        """Read a TOML file of field names and values (see :meth:`from_mapping`), at its top
        level or in one table named as in ``cradle.toml`` (``[limits]``, ``[bed]``): before,
        a limits file that began with ``[limits]`` was refused as "limits = {...}: unknown
        key" while listing the very keys it held (found by a hostile test)."""
        data = read_toml(path)
        source = Path(path).name
        if isinstance(data.get(cls._prefix), Mapping):
            if set(data) != {cls._prefix}:
                others = sorted(set(data) - {cls._prefix})
                raise ParameterError(f"{source}.{others[0]}", data[others[0]],
                                     f"beside the table [{cls._prefix}]: give every key in "
                                     f"[{cls._prefix}] or all at the top level")
            return cls.from_mapping(data[cls._prefix], source=f"{source}.{cls._prefix}")
        return cls.from_mapping(data, source=source)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON dictionary of the fields (SI units)."""
        out = {}
        for f in fields(self):  # type: ignore[arg-type]
            v = getattr(self, f.name)
            out[f.name] = list(v) if isinstance(v, tuple) else v
        return out

    def fingerprint(self) -> str:
        """SHA-256 of the canonical JSON of the fields: identifies this parameter set."""
        blob = json.dumps(self.to_dict(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(blob.encode()).hexdigest()

    def replace(self, **changes):
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]


PATIENT_RANGES = {"a": (0.05, 0.4), "b": (0.05, 0.4), "mass": (20.0, 250.0), "mu": (0.05, 1.5)}
"""The plausible patient, defined once [SI]: an adult or a child, semi-axes 5 to 40 cm, 20
to 250 kg, friction 0.05 (satin) to 1.5 (rubber). What a patient file or a plan brings in
must lie in it (:meth:`Patient.check_plausible`); a patient profile's ranges in centimetres
and kilograms are these (:mod:`planner.patient_profile`)."""
PATIENT_FILE_KEYS = ("a", "b", "mass", "mu")
"""What an SI patient file must give: the quantities without a safe default (the centre of
mass offset may be left out: the chest's centre)."""


@dataclass(frozen=True)
class Patient(_Params):
    """The patient's cross-section: an ellipse on the sheet (thesis 2.C).

    Defaults: an adult chest, a = 0.18 m, b = 0.11 m, 75 kg, cotton sheet mu = 0.2.
    """

    a: float = 0.18
    """Semi-axis along the body axis x' (half the chest width) [m]."""
    b: float = 0.11
    """Semi-axis across the body axis (half the chest depth) [m]."""
    mass: float = 75.0
    """Mass carried by the sheet [kg]."""
    mu: float = 0.2
    """Static friction coefficient between skin/garment and sheet [-]."""
    com_offset: tuple[float, float] = (0.0, 0.0)
    """Centre of mass relative to the ellipse centre, in the body frame (x', y') [m]."""

    _prefix = "patient"
    _plausible = PATIENT_RANGES
    _units = {"a": " m", "b": " m", "mass": " kg"}

    def _length(self, name: str) -> bool:
        return name in ("a", "b")

    def _mistake(self, name: str, value: float, lo: float, hi: float) -> str:
        unit = {"mass": "kg", "mu": "fraction"}.get(name)
        if unit is not None and (found := unit_mistake(value, lo, hi, unit)):
            return f"{found[0]}?"
        if name in ("a", "b") and lo <= value / 2 <= hi:
            return "the full width given for the semi-axis (half of it)?"
        return super()._mistake(name, value, lo, hi)

    def __post_init__(self):
        a = _positive("patient.a", self.a)
        b = _positive("patient.b", self.b)
        if b > a:
            raise ParameterError("patient.b", self.b,
                                 f"must be <= patient.a = {a} (a is the major semi-axis)")
        _positive("patient.mass", self.mass)
        _positive("patient.mu", self.mu)
        ox, oy = _point("patient.com_offset", self.com_offset)
        if math.hypot(ox / a, oy / b) >= 1.0:
            raise ParameterError("patient.com_offset", self.com_offset,
                                 "must lie inside the ellipse")
        object.__setattr__(self, "com_offset", (ox, oy))
        for name in ("a", "b", "mass", "mu"):
            object.__setattr__(self, name, float(getattr(self, name)))

    @property
    def aspect(self) -> float:
        """Aspect ratio a/b [-]."""
        return self.a / self.b

    def vector(self) -> np.ndarray:
        """The model's patient parameter vector ``(a, b, mass, mu, ox, oy)``."""
        return np.array([self.a, self.b, self.mass, self.mu, *self.com_offset], dtype=float)


@dataclass(frozen=True)
class Bed(_Params):
    """Geometry of the bed: two arms pivoting at M_i, each carrying a roller (thesis 1.2, 2.D).

    Roller centre ``R_i = M_i + l_i (cos theta_i, sin theta_i)`` [m]. World frame: x across
    the bed, y up, origin on the mattress top at the centre line.
    """

    pivot1: tuple[float, float] = (-0.55, 0.25)
    """Pivot M_1 of the left arm [m]."""
    pivot2: tuple[float, float] = (0.55, 0.25)
    """Pivot M_2 of the right arm [m]."""
    arm1: float = 0.6
    """Length l_1 of the left arm [m]."""
    arm2: float = 0.6
    """Length l_2 of the right arm [m]."""
    roller1: float = 0.03
    """Radius r_1 of the left roller [m]."""
    roller2: float = 0.03
    """Radius r_2 of the right roller [m]."""
    mattress_y: float = 0.0
    """Height of the mattress top [m]."""
    width: float = 0.9
    """Width of the bed between its edges, centred on x = 0 [m]."""
    sheet_wrap: float = 8.0 * math.pi
    """Sheet wound on each roller when gamma_i = 0, as a roller angle [rad] (4 turns). Every
    plan assumes this much on both rollers at its start; a 30-degree turn winds about 1.4
    turns onto one roller and the way back unwinds them again, leaving 2.6 of the 4 turns
    the back-plan assumes (at least one turn must stay: MIN_SHEET_ON_ROLLER)."""

    _angle_fields = ("sheet_wrap",)
    _prefix = "bed"
    _plausible = {"arm1": (0.1, 2.0), "arm2": (0.1, 2.0), "roller1": (0.005, 0.2),
                  "roller2": (0.005, 0.2), "mattress_y": (-0.5, 0.5), "width": (0.4, 2.5),
                  "sheet_wrap": (2 * math.pi, 40 * math.pi)}
    _units = {"arm1": " m", "arm2": " m", "roller1": " m", "roller2": " m", "mattress_y": " m",
              "width": " m", "sheet_wrap": " rad"}
    """A hospital bed: arms of 10 cm to 2 m, rollers of 5 mm to 20 cm radius, 40 cm to
    2.5 m wide, 1 to 20 turns of sheet on each roller; pivots within 2 m of the centre."""

    def _length(self, name: str) -> bool:
        return name != "sheet_wrap"

    def check_plausible(self) -> None:
        super().check_plausible()
        for name in ("pivot1", "pivot2"):
            for i, v in enumerate(getattr(self, name)):
                if abs(v) > 2.0:
                    raise ParameterError(f"bed.{name}[{i}]", v, "implausible: expected -2 to 2 m ("
                                         + ("centimetres given as metres?)" if abs(v) <= 200
                                            else "a mistyped value?)"))

    def __post_init__(self):
        p1 = _point("bed.pivot1", self.pivot1)
        p2 = _point("bed.pivot2", self.pivot2)
        if p1[0] >= p2[0]:
            raise ParameterError("bed.pivot1", self.pivot1,
                                 f"the left pivot must lie left of the right pivot {p2}")
        object.__setattr__(self, "pivot1", p1)
        object.__setattr__(self, "pivot2", p2)
        for name in ("arm1", "arm2", "roller1", "roller2", "width", "sheet_wrap"):
            object.__setattr__(self, name, _positive(f"bed.{name}", getattr(self, name)))
        object.__setattr__(self, "mattress_y", _check_finite("bed.mattress_y", self.mattress_y))

    def vector(self) -> np.ndarray:
        """``(M1x, M1y, M2x, M2y, l1, l2, r1, r2, mattress_y, width, sheet_wrap)``."""
        return np.array([*self.pivot1, *self.pivot2, self.arm1, self.arm2, self.roller1,
                         self.roller2, self.mattress_y, self.width, self.sheet_wrap])


MIN_EXECUTION_FOS = 1.1
"""Smallest no-slip factor of safety [-] of a plan that moves a patient: the executor
refuses a plan made with less (``cradle plan --fos 1`` plans at the very limit of the
entered friction, for analysis), and a re-plan after a slip never demands less
(:data:`runtime.replan.MIN_REPLAN_FOS`). The thesis recommends 1.5 to 2."""


MIN_TURN_DEG, MAX_TURN_DEG = 1.0, 80.0
"""The turns a user may ask for [deg] (``cradle plan --angle-deg``, a schedule's
``angle_deg``): below a degree it is no repositioning, and 0.5236 is 30 degrees typed in
radians; above 80 the quasi-static model no longer holds (:class:`planner.tasks.Task`)."""


def check_turn_deg(name: str, value: float) -> float:
    """``value`` [deg] within :data:`MIN_TURN_DEG` and :data:`MAX_TURN_DEG`, else a
    :class:`ParameterError` naming ``name`` (and, below a degree, the likely mistake:
    radians given as degrees)."""
    if not (isinstance(value, (int, float)) and math.isfinite(value)
            and MIN_TURN_DEG <= value <= MAX_TURN_DEG):
        found = (unit_mistake(value, MIN_TURN_DEG, MAX_TURN_DEG, "deg")
                 if isinstance(value, (int, float)) and math.isfinite(value) else None)
        hint = f" ({found[0]}? {value:g} rad is {found[1]:.4g} deg)" if found else ""
        raise ParameterError(name, value, f"must lie in [{MIN_TURN_DEG:g}, {MAX_TURN_DEG:g}] "
                             f"degrees{hint}")
    return float(value)


@dataclass(frozen=True)
class Limits(_Params):
    """Every limit, defined once: the planner's NLP and the executor's QP both read these.

    Angles in rad, rates in rad/s, rad/s^2, rad/s^3; lengths in m; torques in N m.
    """

    factor_of_safety: float = 1.5
    """No-slip factor of safety: the model uses mu / FoS (thesis recommends 1.5 to 2) [-]."""
    alpha_min: float = math.radians(25.0)
    """Smallest angle between the sheet segments while rolling (thesis 3.2) [rad]."""
    alpha_max: float = math.radians(100.0)
    """Largest angle between the sheet segments (thesis 3.2) [rad]."""
    theta_min: float = math.radians(20.0)
    """Lower end of both arm joint ranges [rad]."""
    theta_max: float = math.radians(160.0)
    """Upper end of both arm joint ranges [rad]."""
    theta_rate: float = math.radians(20.0)
    """Arm joint speed limit [rad/s]."""
    theta_acc: float = math.radians(40.0)
    """Arm joint acceleration limit [rad/s^2]."""
    gamma_rate: float = math.radians(180.0)
    """Roller joint speed limit [rad/s]."""
    gamma_acc: float = math.radians(360.0)
    """Roller joint acceleration limit [rad/s^2]."""
    joint_jerk: float = math.radians(2000.0)
    """Jerk limit of every joint used when smoothing [rad/s^3]."""
    arm_torque: float = 400.0
    """Arm motor torque limit about its pivot [N m]."""
    roller_torque: float = 40.0
    """Roller motor torque limit [N m]."""
    phi_rate: float = math.radians(6.0)
    """Comfort: body angular rate limit [rad/s]."""
    phi_acc: float = math.radians(6.0)
    """Comfort: body angular acceleration limit [rad/s^2]."""
    phi_jerk: float = math.radians(12.0)
    """Comfort: body angular jerk limit [rad/s^3]."""
    com_speed: float = 0.05
    """Comfort: centre-of-mass speed limit [m/s]."""
    com_acc: float = 0.05
    """Comfort: centre-of-mass acceleration limit [m/s^2]."""
    clearance: float = 0.01
    """Least gap between the body and the mattress while airborne [m]."""
    edge_margin: float = 0.03
    """Least distance between the body and either bed edge [m]."""
    workspace_margin: float = 0.01
    """Least distance by which the arm circle must cut the sheet line [m]."""

    _angle_fields = ("alpha_min", "alpha_max", "theta_min", "theta_max", "theta_rate",
                     "theta_acc", "gamma_rate", "gamma_acc", "joint_jerk", "phi_rate",
                     "phi_acc", "phi_jerk")

    _prefix = "limits"

    @property
    def _plausible(self) -> dict[str, tuple[float, float]]:  # type: ignore[override]
        """Each positive limit within a hundredth and ten times its default (a degree given as
        a radian is 57 times too large); the arm range's ends on either side of the vertical,
        ``theta_min`` in [10, 90] deg and ``theta_max`` in [90, 170] deg (a radian given as
        a degree, 0.349 for 20 deg, opened the range down to 0.35 deg without a word: found
        by a hostile test); the sheet's angle limits from a tenth of their default to pi (a
        radian given as a degree, 0.436 for 25 deg, is 57 times too small); FoS 1 to 10."""
        out = {"factor_of_safety": (1.0, 10.0),
               "theta_min": (math.radians(10.0), math.radians(90.0)),
               "theta_max": (math.radians(90.0), math.radians(170.0)),
               "alpha_min": (math.radians(2.5), math.pi), "alpha_max": (math.radians(10.0), math.pi)}
        for f in fields(self):
            if f.name not in out and f.name not in ("alpha_min", "alpha_max"):
                out[f.name] = (f.default / 100, f.default * 10)  # type: ignore[operator]
        return out

    def _length(self, name: str) -> bool:
        return name in ("clearance", "edge_margin", "workspace_margin")

    _SAFER_LOW = ("factor_of_safety", "alpha_min", "theta_min", "clearance", "edge_margin",
                  "workspace_margin")
    """The limits whose smaller value is the less conservative one (every other field:
    the larger)."""

    def less_conservative(self) -> list[str]:
        """One line for each limit less conservative than its default (a rate, acceleration,
        jerk, torque or range above it; the factor of safety, a margin or a range's lower
        end below it), with its value and the default in SI and, for an angle, in degrees,
        and how many times the default it is: what ``cradle plan`` warns of. A value within
        the plausible range can still be a unit mistake the range does not catch (found by a
        hostile test: ``gamma_rate = 18``, meant as 18 deg/s, is 18 rad/s, 1031 deg/s, 5.7
        times the default, and planned VALID without a word)."""
        out = []
        for f in fields(self):
            v, d = float(getattr(self, f.name)), float(f.default)  # type: ignore[arg-type]
            low = f.name in self._SAFER_LOW
            if not ((v < d) if low else (v > d)) or math.isclose(v, d, rel_tol=1e-9):
                continue
            unit = _limit_unit(f.name)
            shown = f"{v:.4g}{unit}"
            default = f"{d:.4g}{unit}"
            if f.name in self._angle_fields:
                deg = unit.replace(" rad", " deg")
                shown += f" ({math.degrees(v):.4g}{deg})"
                default += f" ({math.degrees(d):.4g}{deg})"
            line = (f"limits.{f.name} = {shown} is {'below' if low else 'above'} its default "
                    f"{default}, {v / d:.3g} times it: the plan is less conservative")
            if f.name in self._angle_fields and not low and round(v, 3) == v:
                # a value as typed (a converted <name>_deg is seldom a short decimal)
                line += f" (if {v:g} was meant in degrees, write {f.name}_deg = {v:g})"
            out.append(line)
        return out

    def __post_init__(self):
        fos = _check_finite("limits.factor_of_safety", self.factor_of_safety)
        if fos < 1.0:
            raise ParameterError("limits.factor_of_safety", self.factor_of_safety,
                                 "must be >= 1 (it divides mu)")
        for f in fields(self):
            if f.name in ("factor_of_safety",):
                continue
            _positive(f"limits.{f.name}", getattr(self, f.name))
            object.__setattr__(self, f.name, float(getattr(self, f.name)))
        object.__setattr__(self, "factor_of_safety", fos)
        if not (0.0 < self.alpha_min < self.alpha_max < math.pi):
            self.check_plausible()     # a unit mistake named first (found by a hostile test:
            # alpha_max = 100 or alpha_max_deg = 1.745 said only that the order was wrong)
            raise ParameterError("limits.alpha_max", self.alpha_max,
                                 f"need 0 < alpha_min ({self.alpha_min:.4g}) < alpha_max < pi")
        if not self.theta_min < self.theta_max:
            self.check_plausible()     # a unit mistake named first, as for alpha
            raise ParameterError("limits.theta_max", self.theta_max,
                                 f"must exceed theta_min = {self.theta_min:.4g} rad "
                                 f"({math.degrees(self.theta_min):.4g} deg)")


def _limit_unit(name: str) -> str:
    """The SI unit of a :class:`Limits` field, with a leading space ("" if dimensionless)."""
    if name == "factor_of_safety":
        return ""
    if name in Limits._angle_fields:
        return " rad" + {"rate": "/s", "acc": "/s^2", "jerk": "/s^3"}.get(name.split("_")[-1], "")
    if name.endswith("torque"):
        return " N m"
    return {"com_speed": " m/s", "com_acc": " m/s^2"}.get(name, " m")


def check_alpha(alpha, name: str = "alpha") -> np.ndarray:
    """Validate angles between the sheet segments: finite and inside (0, pi) [rad]."""
    arr = np.asarray(alpha, dtype=float)
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, alpha, "must be finite (not NaN)")
    if np.any(arr <= 0.0) or np.any(arr >= math.pi):
        raise ParameterError(name, alpha, "must lie strictly inside (0, pi) rad, i.e. (0, 180) deg")
    return arr


def check_finite_array(values, name: str) -> np.ndarray:
    """Validate that every entry is a finite number."""
    try:
        arr = np.asarray(values, dtype=float)
    except (TypeError, ValueError):
        raise ParameterError(name, values, "must be numbers") from None
    if not np.all(np.isfinite(arr)):
        raise ParameterError(name, values, "must be finite (not NaN or infinite)")
    return arr


__all__ = ["GRAVITY", "PATIENT_RANGES", "PATIENT_FILE_KEYS", "Patient", "Bed", "Limits",
           "check_alpha", "check_finite_array"]
