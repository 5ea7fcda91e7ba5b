"""The tracker's calibration: the transform from the Flock of Birds' sensor frame (the
transmitter's axes; inches, degrees: :mod:`runtime.drivers.bird_codec`) to the bed frame
of :class:`~runtime.interface.TrackerSample` (metres, radians).

With the in-plane sensor coordinates ``(u, v) = (s_a * a, s_b * b) * INCH`` [m] of the two
signed ``plane_axes`` ``a``, ``b``::

    (x, y) = R(rotation) (u, v) + translation             [m]
    phi    = wrap(phi_sign * radians(angle) + phi_offset)  [rad], wrapped into [-pi, pi)

where ``angle`` [deg] is the sensor angle named by ``phi_angle``. See
``docs/tracker-protocol.md`` for the sensor frame.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass

from planner.errors import ParameterError

from .bird_codec import BirdRecord

INCH = 0.0254
"""Metres per inch."""

_AXES = ("x", "y", "z")
"""The sensor's position axes (the transmitter's)."""
_ANGLES = ("azimuth", "elevation", "roll")
"""The sensor's angles: rotations about Z, Y and X."""


def _wrap(a: float) -> float:
    """Angle wrapped into [-pi, pi)."""
    return (a + math.pi) % (2.0 * math.pi) - math.pi


def _parse_axis(name: str, spec) -> tuple[str, float]:
    """``(axis, sign)`` of an optionally signed sensor axis such as ``"-z"``; ``name`` is the
    parameter reported in the :class:`~planner.errors.ParameterError`."""
    s = str(spec).strip().lower()
    sign = 1.0
    if s and s[0] in "+-":
        sign = -1.0 if s[0] == "-" else 1.0
        s = s[1:]
    if s not in _AXES:
        raise ParameterError(name, spec, "must be one of x, y, z, optionally signed ('-z')")
    return s, sign


@dataclass(frozen=True)
class Calibration:
    """The transform from the tracker's sensor frame to the bed frame.

    The bed plane is spanned by two of the transmitter's axes, ``plane_axes`` (each
    optionally signed, e.g. ``("x", "-z")``), giving in-plane coordinates ``(u, v)`` [m];
    the bed position is ``(x, y) = R(rotation) (u, v) + translation`` [m, rad]. The body
    inclination is ``phi = phi_sign * angle + phi_offset`` [rad], wrapped into [-pi, pi),
    where ``angle`` is the sensor angle ``phi_angle`` (``"azimuth"``, ``"elevation"`` or
    ``"roll"``) in radians. The default is the identity with phi from the azimuth (the
    rotation about Z, normal to the x-y plane).

    As stored in the bed configuration (:meth:`from_dict` / :meth:`to_dict`)::

        {"plane_axes": ["x", "y"], "rotation": 0.0, "translation": [0.0, 0.0],
         "phi_angle": "azimuth", "phi_sign": 1, "phi_offset": 0.0}
    """

    plane_axes: tuple[str, str] = ("x", "y")
    rotation: float = 0.0
    translation: tuple[float, float] = (0.0, 0.0)
    phi_angle: str = "azimuth"
    phi_sign: int = 1
    phi_offset: float = 0.0

    def __post_init__(self):
        axes = self.plane_axes
        if isinstance(axes, (str, bytes)) or not isinstance(axes, Iterable):
            raise ParameterError("plane_axes", axes, "needs a list of two sensor axes")
        axes = tuple(axes)
        if len(axes) != 2:
            raise ParameterError("plane_axes", self.plane_axes, "needs two sensor axes")
        (a, sa), (b, sb) = (_parse_axis("plane_axes", axes[0]),
                            _parse_axis("plane_axes", axes[1]))
        if a == b:
            raise ParameterError("plane_axes", self.plane_axes, "the two axes must differ")
        object.__setattr__(self, "plane_axes", (("-" if sa < 0 else "") + a,
                                                ("-" if sb < 0 else "") + b))
        for name in ("rotation", "phi_offset"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ParameterError(name, v, "must be a finite number [rad]")
            object.__setattr__(self, name, float(v))
        tr = self.translation
        try:
            if isinstance(tr, (str, bytes)):
                raise TypeError
            tr = tuple(float(x) for x in tr)
        except (TypeError, ValueError):
            raise ParameterError("translation", self.translation, "needs two numbers [m]") from None
        if len(tr) != 2 or not all(math.isfinite(x) for x in tr):
            raise ParameterError("translation", self.translation, "needs two finite numbers [m]")
        object.__setattr__(self, "translation", tr)
        if self.phi_angle not in _ANGLES:
            raise ParameterError("phi_angle", self.phi_angle,
                                 f"must be one of {', '.join(_ANGLES)}")
        if self.phi_sign not in (1, -1) or isinstance(self.phi_sign, bool):
            raise ParameterError("phi_sign", self.phi_sign, "must be 1 or -1")
        object.__setattr__(self, "phi_sign", int(self.phi_sign))

    @classmethod
    def from_dict(cls, d: Mapping | None) -> Calibration:
        """From the bed configuration's dict (missing keys take the defaults; unknown keys
        are refused)."""
        if d is None:
            return cls()
        if not isinstance(d, Mapping):
            raise ParameterError("tracker calibration", d, "must be a table of keys")
        known = {"plane_axes", "rotation", "translation", "phi_angle", "phi_sign", "phi_offset"}
        extra = set(d) - known
        if extra:
            raise ParameterError("tracker calibration", sorted(extra),
                                 f"unknown keys (known: {', '.join(sorted(known))})")
        return cls(**dict(d))

    def to_dict(self) -> dict:
        """The dict :meth:`from_dict` reads."""
        return {"plane_axes": list(self.plane_axes), "rotation": self.rotation,
                "translation": list(self.translation), "phi_angle": self.phi_angle,
                "phi_sign": self.phi_sign, "phi_offset": self.phi_offset}

    def _axes(self) -> tuple[tuple[str, float], tuple[str, float]]:
        return (_parse_axis("plane_axes", self.plane_axes[0]),
                _parse_axis("plane_axes", self.plane_axes[1]))

    def to_bed(self, rec: BirdRecord) -> tuple[float, float, float]:
        """Bed-frame ``(x, y, phi)`` [m, m, rad] of a record."""
        pos = {"x": rec.x_in, "y": rec.y_in, "z": rec.z_in}
        (a, sa), (b, sb) = self._axes()
        u, v = sa * pos[a] * INCH, sb * pos[b] * INCH
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        x = c * u - s * v + self.translation[0]
        y = s * u + c * v + self.translation[1]
        ang = {"azimuth": rec.azimuth_deg, "elevation": rec.elevation_deg,
               "roll": rec.roll_deg}[self.phi_angle]
        return x, y, _wrap(self.phi_sign * math.radians(ang) + self.phi_offset)

    def to_sensor(self, x: float, y: float, phi: float, out_of_plane_in: float = 0.0
                  ) -> tuple[float, float, float, float, float, float]:
        """The inverse: sensor-frame ``(x_in, y_in, z_in, az_deg, el_deg, roll_deg)`` of a
        bed-frame pose; the third axis reads ``out_of_plane_in`` [in], the two angles not
        mapped to phi read 0."""
        dx, dy = x - self.translation[0], y - self.translation[1]
        c, s = math.cos(self.rotation), math.sin(self.rotation)
        u, v = c * dx + s * dy, -s * dx + c * dy
        (a, sa), (b, sb) = self._axes()
        pos = {k: float(out_of_plane_in) for k in _AXES}
        pos[a] = sa * u / INCH
        pos[b] = sb * v / INCH
        ang = {k: 0.0 for k in _ANGLES}
        ang[self.phi_angle] = math.degrees(_wrap(self.phi_sign * (phi - self.phi_offset)))
        return (pos["x"], pos["y"], pos["z"], ang["azimuth"], ang["elevation"], ang["roll"])
