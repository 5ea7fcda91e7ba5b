"""The patient file a clinician writes: who the patient is and the measurements in the units
of the ward (centimetres, kilograms), checked for plausibility.

A profile (TOML)::

    id = "W3-B2-0417"               # required: the patient's identity on this bed
    name = "J. Doe"                 # optional
    bed_label = "ward 3, bed 2"     # optional
    chest_width_cm = 36.0           # full width of the chest, side to side [cm]
    chest_depth_cm = 22.0           # full depth of the chest, back to front [cm]
    mass_kg = 75.0                  # mass carried by the sheet [kg]
    mu = 0.2                        # friction coefficient skin/garment on sheet [-]
    mu_source = "table"             # entered | table | calibrated
    com_offset_cm = [0.0, 0.0]      # optional: centre of mass from the chest centre [cm]

The model's semi-axes are derived: ``a = chest_width_cm / 200``, ``b = chest_depth_cm / 200``
[m] (:meth:`PatientProfile.patient`). A value outside the plausible range of an adult's or a
child's chest (:data:`CHEST_WIDTH_CM`, :data:`CHEST_DEPTH_CM`, :data:`MASS_KG`, :data:`MU`)
is a :class:`~planner.errors.ParameterError` (exit 2) that names the likely mistake:
millimetres for centimetres, metres for centimetres, the semi-axis for the full width, width
and depth swapped.

The older SI patient file (``a``, ``b``, ``mass``, ``mu``, ``com_offset``;
:meth:`planner.params.Patient.from_toml`) is still read: :func:`load_patient` tells the two
apart by the profile's ``id`` or ``chest_width_cm``, and refuses an SI file that does not
give each of :data:`~planner.params.PATIENT_FILE_KEYS` (an empty file is no patient).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from .errors import ParameterError
from .params import PATIENT_FILE_KEYS, PATIENT_RANGES, Patient, _check_finite, read_toml
from .unit_mistakes import unit_mistake

CHEST_WIDTH_CM = (200.0 * PATIENT_RANGES["a"][0], 200.0 * PATIENT_RANGES["a"][1])
"""Plausible full chest width, a child to a large adult [cm]: twice the model's semi-axis
``a`` (:data:`planner.params.PATIENT_RANGES`, which a plan's patient must lie in)."""
CHEST_DEPTH_CM = (200.0 * PATIENT_RANGES["b"][0], 200.0 * PATIENT_RANGES["b"][1])
"""Plausible full chest depth [cm]: twice the model's semi-axis ``b``."""
MASS_KG = PATIENT_RANGES["mass"]
"""Plausible mass carried by the sheet [kg]."""
MU = PATIENT_RANGES["mu"]
"""Plausible friction coefficient between skin or garment and the sheet [-]."""
MU_SOURCES = ("entered", "table", "calibrated")
"""Where mu came from: entered by hand, read from a table of sheets and garments, or
calibrated from logs."""

KEYS = ("id", "name", "bed_label", "chest_width_cm", "chest_depth_cm", "mass_kg", "mu",
        "mu_source", "com_offset_cm")
REQUIRED = ("id", "chest_width_cm", "chest_depth_cm", "mass_kg", "mu", "mu_source")


def _number(name: str, value) -> float:
    """A finite number, strictly: true/false or a string (``"120"``) is refused."""
    return _check_finite(name, value)


def _length_cm(name: str, value, rng: tuple[float, float], what: str) -> float:
    """A chest measurement [cm], with the likely mistake named when it is implausible."""
    v = _number(name, value)
    lo, hi = rng
    if lo <= v <= hi:
        return v
    why = f"outside the plausible range {lo:g} to {hi:g} cm of {what}"
    if v > hi:
        why += f"; did you give millimetres? ({v:g} mm = {v / 10:g} cm)"
    elif found := unit_mistake(v, lo, hi, "cm"):
        why += f"; {found[0]}? ({v:g} m = {found[1]:g} cm)"
    elif lo <= v * 2.54 <= hi or lo <= v * 2.0 <= hi:
        # (found by a hostile test: inches were never suggested, and the hint read "write
        # the full an adult's or a child's chest depth")
        dimension = what.split()[-1]
        guesses = ([f"inches? ({v:g} in = {v * 2.54:.1f} cm)"] if lo <= v * 2.54 <= hi else []) \
            + ([f"half the {dimension}? (the whole {dimension} would be {v * 2:g} cm)"]
               if lo <= v * 2.0 <= hi else [])
        why += "; " + ", or ".join(guesses)
    elif v <= 0:
        why = f"must be > 0 cm ({what})"
    raise ParameterError(name, value, why)


@dataclass(frozen=True)
class PatientIdentity:
    """Who the patient is: ``id`` (required), ``name`` and ``bed_label`` (optional)."""

    id: str
    name: str = ""
    bed_label: str = ""

    def to_dict(self) -> dict[str, str]:
        return {"id": self.id, "name": self.name, "bed_label": self.bed_label}


@dataclass(frozen=True)
class PatientProfile:
    """A clinician's patient file: identity, chest measurements [cm], mass [kg], ``mu`` with
    its ``mu_source`` and the centre-of-mass offset [cm]. Every constructor validates."""

    identity: PatientIdentity
    chest_width_cm: float
    chest_depth_cm: float
    mass_kg: float
    mu: float
    mu_source: str
    com_offset_cm: tuple[float, float] = (0.0, 0.0)
    source: str = "patient profile"

    def __post_init__(self):
        pid = self.identity.id
        if not isinstance(pid, str) or not pid.strip():
            raise ParameterError(f"{self.source}.id", pid, "must be a non-empty string")
        for key in ("name", "bed_label"):
            if not isinstance(getattr(self.identity, key), str):
                raise ParameterError(f"{self.source}.{key}", getattr(self.identity, key),
                                     "must be a string")
        w = _length_cm(f"{self.source}.chest_width_cm", self.chest_width_cm, CHEST_WIDTH_CM,
                       "an adult's or a child's chest width")
        d = _length_cm(f"{self.source}.chest_depth_cm", self.chest_depth_cm, CHEST_DEPTH_CM,
                       "an adult's or a child's chest depth")
        if d > w:
            raise ParameterError(f"{self.source}.chest_depth_cm", self.chest_depth_cm,
                                 f"exceeds chest_width_cm = {w:g}; width and depth swapped? "
                                 "(width is side to side, depth back to front)")
        m = _number(f"{self.source}.mass_kg", self.mass_kg)
        if not MASS_KG[0] <= m <= MASS_KG[1]:
            why = f"outside the plausible range {MASS_KG[0]:g} to {MASS_KG[1]:g} kg"
            if MASS_KG[0] <= m / 1000.0 <= MASS_KG[1]:
                why += f"; did you give grams? ({m:g} g = {m / 1000:g} kg)"
            raise ParameterError(f"{self.source}.mass_kg", self.mass_kg, why)
        mu = _number(f"{self.source}.mu", self.mu)
        if not MU[0] <= mu <= MU[1]:
            raise ParameterError(f"{self.source}.mu", self.mu,
                                 f"outside the plausible range {MU[0]:g} to {MU[1]:g} of a "
                                 "skin or garment on a sheet")
        if self.mu_source not in MU_SOURCES:
            raise ParameterError(f"{self.source}.mu_source", self.mu_source,
                                 f"must be one of {', '.join(MU_SOURCES)}")
        try:
            ox, oy = self.com_offset_cm
        except (TypeError, ValueError):
            raise ParameterError(f"{self.source}.com_offset_cm", self.com_offset_cm,
                                 "must be a pair [x, y] in cm") from None
        for name, value in (("chest_width_cm", w), ("chest_depth_cm", d), ("mass_kg", m),
                            ("mu", mu)):
            object.__setattr__(self, name, value)
        object.__setattr__(self, "com_offset_cm",
                           (_number(f"{self.source}.com_offset_cm[0]", ox),
                            _number(f"{self.source}.com_offset_cm[1]", oy)))
        ox, oy = self.com_offset_cm
        if math.hypot(ox / (w / 2), oy / (d / 2)) >= 1.0:    # named in the profile's units
            raise ParameterError(f"{self.source}.com_offset_cm", [ox, oy],
                                 f"must lie inside the chest ({w:g} cm wide, {d:g} cm deep), "
                                 "in cm from its centre")
        self.patient().check_plausible()  # the model's own checks and a plan's ranges

    # ------------------------------------------------------------------ constructors
    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = "patient profile") -> PatientProfile:
        """Build from a mapping of :data:`KEYS`; unknown or missing keys are refused."""
        for key in data:
            if key not in KEYS:
                raise ParameterError(f"{source}.{key}", data[key],
                                     f"unknown key; known keys: {', '.join(KEYS)}")
        missing = [k for k in REQUIRED if k not in data]
        if missing:
            raise ParameterError(f"{source}.{missing[0]}", None,
                                 f"missing (a patient profile needs {', '.join(REQUIRED)})")
        offset = data.get("com_offset_cm", (0.0, 0.0))
        return cls(PatientIdentity(data["id"], data.get("name", ""), data.get("bed_label", "")),
                   data["chest_width_cm"], data["chest_depth_cm"], data["mass_kg"], data["mu"],
                   data["mu_source"],
                   tuple(offset) if isinstance(offset, list) else offset, source)

    @classmethod
    def from_toml(cls, path: str | Path) -> PatientProfile:
        """Read a profile file (see the module's docstring)."""
        return cls.from_mapping(read_toml(path, "patient file"), source=Path(path).name)

    # ------------------------------------------------------------------ the model
    @property
    def id(self) -> str:
        return self.identity.id

    def patient(self) -> Patient:
        """The model's patient in SI units: ``a = width / 2``, ``b = depth / 2`` [m]."""
        ox, oy = self.com_offset_cm
        return Patient(a=self.chest_width_cm / 200.0, b=self.chest_depth_cm / 200.0,
                       mass=self.mass_kg, mu=self.mu, com_offset=(ox / 100.0, oy / 100.0))

    def to_dict(self) -> dict[str, Any]:
        return {**self.identity.to_dict(), "chest_width_cm": self.chest_width_cm,
                "chest_depth_cm": self.chest_depth_cm, "mass_kg": self.mass_kg, "mu": self.mu,
                "mu_source": self.mu_source, "com_offset_cm": list(self.com_offset_cm)}


def is_profile(data: Mapping[str, Any]) -> bool:
    """Whether a patient file's table is a profile (it has ``id`` or ``chest_width_cm``)
    rather than the SI patient file (``a``, ``b``, ``mass``, ``mu``)."""
    return "id" in data or "chest_width_cm" in data


def load_patient(path: str | Path) -> tuple[Patient, PatientIdentity | None]:
    """The patient of a patient file, either kind, and its identity (None for an SI file)."""
    data = read_toml(path, "patient file")
    source = Path(path).name
    tables = [k for k, v in data.items() if isinstance(v, dict)]
    if len(data) == 1 and tables and (is_profile(data[tables[0]])
                                      or set(PATIENT_FILE_KEYS) & set(data[tables[0]])):
        # (found by a hostile test: a profile under [patient] was told it missed the SI
        # file's a, b, mass and mu)
        raise ParameterError(f"{source}.{tables[0]}", f"[{tables[0]}]",
                             "a patient file's keys stand at its top level, not in a table: "
                             f"remove the line [{tables[0]}]")
    if is_profile(data):
        profile = PatientProfile.from_mapping(data, source=source)
        return profile.patient(), profile.identity
    missing = [k for k in PATIENT_FILE_KEYS if k not in data]
    if missing:     # no default patient: an empty file planned for 75 kg
        raise ParameterError(f"{source}.{missing[0]}", None,
                             f"missing {', '.join(missing)}: an SI patient file gives "
                             f"{', '.join(PATIENT_FILE_KEYS)} (or write a patient profile: "
                             f"{', '.join(REQUIRED)})")
    return Patient.from_mapping(data, source=source), None


__all__ = ["PatientIdentity", "PatientProfile", "is_profile", "load_patient", "MU_SOURCES"]
