"""A virtual-bed scenario: how the true patient differs from the planned one, the sensors'
imperfections and the disturbances. Read from TOML (``--scenario``), SI units, angles as
``*_deg`` where the key says so.

Example::

    [patient]            # factors on the planned patient
    a_factor = 1.1
    b_factor = 1.1
    mu_factor = 0.9
    mass_factor = 1.0
    com_offset = [0.0, 0.0]     # body frame [m]

    [tracker]
    rate_hz = 50.0
    latency_s = 0.02
    noise_pos_m = 0.0005
    noise_phi_deg = 0.1
    mount = [0.0, 0.11]          # body-frame point of the sensor [m] (upper chest)
    # freeze_at_s = 2.0          # a sensor that lies: from this time on [s] it sends the
                                 # pose it had then (fallen off the chest), fresh times

    [motors]
    lag_s = 0.03
    encoder_counts = 16384       # per revolution
    torque_gain_error = 0.1      # roller torque sensing: gain error drawn in +-this [-]
    torque_noise_nm = 0.5        # its noise (standard deviation) [N m]
    drive_friction_nm = 0.3      # Coulomb friction of each roller drive [N m]
    drive_viscous_nms = 0.05     # viscous friction of each roller drive [N m s/rad]
    # stall_at_s = 2.0           # a motor that stalls: from this time on [s] joint
    # stall_joint = 1            # stall_joint (1-4: theta1, theta2, gamma1, gamma2) is stuck

    [sheet]
    mu_kinetic_factor = 0.8      # kinetic over static friction on the skin [-]
    stiffness_n = 20000.0        # axial stiffness EA [N]: T / EA is the strain

    [[disturbance]]
    kind = "moment_pulse"        # moment_pulse | com_shift | phi_perturbation
    t_start = 3.0
    duration = 0.5
    moment_nm = 8.0              # moment_pulse / phi_perturbation [N m]
    shift_m = 0.0                # com_shift [m], horizontal in the world
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass, field, fields
from pathlib import Path

from planner.errors import ParameterError
from planner.params import GRAVITY, Patient, read_toml

DISTURBANCE_KINDS = ("moment_pulse", "com_shift", "phi_perturbation")
SECTION_KEYS = {
    "patient": ("a_factor", "b_factor", "mu_factor", "mass_factor", "com_offset"),
    "tracker": ("rate_hz", "latency_s", "noise_pos_m", "noise_phi_deg", "mount", "freeze_at_s"),
    "motors": ("lag_s", "encoder_counts", "torque_gain_error", "torque_noise_nm", "stall_at_s",
               "stall_joint",
               "drive_friction_nm", "drive_viscous_nms"),
    "sheet": ("mu_kinetic_factor", "stiffness_n"),
}
"""The keys of each table of a scenario file (the module docstring): the reader accepts
these and no others."""


def _where_it_goes(key: str) -> str:
    """For a key found at the top of a scenario file: the table it belongs in, when it is
    one of a table's keys (``a_factor``) or a table's key prefixed with the table's name
    (``tracker_noise_pos_m``); else nothing."""
    if key == "disturbances":
        return ": a disturbance is a [[disturbance]] table"
    for table, keys in SECTION_KEYS.items():
        name = key[len(table) + 1:] if key.startswith(table + "_") else key
        if name in keys:
            return f": it belongs in the [{table}] table, as {name}"
    return ""
MAX_TIME_S = 24 * 3600.0
"""Latest start and longest duration of a disturbance [s]."""


def _number(name: str, v, lo: float = -math.inf, hi: float = math.inf, unit: str = "") -> float:
    """``v`` as a float: a finite number (never a bool or a string) in ``[lo, hi]``."""
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise ParameterError(name, v, "must be a number" + (", not a string" if isinstance(v, str)
                                                            else ", not true/false" if isinstance(v, bool)
                                                            else f", not a {type(v).__name__}"))
    if not math.isfinite(v):
        raise ParameterError(name, v, "must be a finite number")
    if not lo <= v <= hi:
        raise ParameterError(name, v, f"must lie in [{lo:g}, {hi:g}]{unit}")
    return float(v)


def _pair(name: str, v, limit: float) -> tuple[float, float]:
    if not isinstance(v, (list, tuple)) or len(v) != 2:
        raise ParameterError(name, v, "must be a pair of finite numbers [m]")
    return (_number(f"{name}[0]", v[0], -limit, limit, " m"),
            _number(f"{name}[1]", v[1], -limit, limit, " m"))


def _table(name: str, v) -> dict:
    if not isinstance(v, dict):
        raise ParameterError(name, v, f"must be a table ([{name.split('.')[-1]}]), "
                                      f"not a {type(v).__name__}")
    return v


@dataclass(frozen=True)
class Disturbance:
    """One disturbance. ``moment_pulse``: an external moment ``moment_nm`` [N m] for
    ``duration`` [s] from ``t_start`` (the patient moves); ``com_shift``: the centre of mass
    moves by ``shift_m`` [m] (world-horizontal) from ``t_start`` on and stays (the patient
    changes position); ``phi_perturbation``: the thesis's perturbation of the orientation
    during rolling (3.2), a half-sine moment pulse of peak ``moment_nm``."""

    kind: str = "moment_pulse"
    t_start: float = 0.0
    duration: float = 0.5
    moment_nm: float = 0.0
    shift_m: float = 0.0

    def __post_init__(self):
        if not isinstance(self.kind, str) or self.kind not in DISTURBANCE_KINDS:
            raise ParameterError("disturbance.kind", self.kind,
                                 f"must be one of {', '.join(DISTURBANCE_KINDS)}")
        for f in ("t_start", "duration"):
            object.__setattr__(self, f, _number(f"disturbance.{f}", getattr(self, f), 0.0,
                                                MAX_TIME_S, " s"))
        object.__setattr__(self, "moment_nm", _number("disturbance.moment_nm", self.moment_nm,
                                                      -200.0, 200.0, " N m"))
        object.__setattr__(self, "shift_m", _number("disturbance.shift_m", self.shift_m,
                                                    -0.3, 0.3, " m"))
        if self.kind != "com_shift" and self.duration == 0.0:
            # (found by a hostile test: a pulse of no duration never acted, without a word)
            raise ParameterError("disturbance.duration", self.duration,
                                 f"a {self.kind} lasts more than 0 s")

    def horizontal_offset(self, t: float, mass: float) -> float:
        """Equivalent horizontal shift of the centre of mass at time ``t`` [m]: an external
        moment M about the centre acts like the weight moved by ``M / (m g)``."""
        if t < self.t_start:
            return 0.0
        if self.kind == "com_shift":
            return self.shift_m
        if t > self.t_start + self.duration:
            return 0.0
        scale = 1.0
        if self.kind == "phi_perturbation" and self.duration > 0:
            scale = math.sin(math.pi * (t - self.t_start) / self.duration)
        return scale * self.moment_nm / (mass * GRAVITY)


@dataclass(frozen=True)
class Scenario:
    """Everything the virtual bed needs besides the plan."""

    a_factor: float = 1.0
    b_factor: float = 1.0
    mu_factor: float = 1.0
    mass_factor: float = 1.0
    com_offset: tuple[float, float] = (0.0, 0.0)
    tracker_rate_hz: float = 50.0
    tracker_latency_s: float = 0.02
    tracker_noise_pos_m: float = 0.0
    tracker_noise_phi: float = 0.0
    tracker_mount: tuple[float, float] | None = None
    tracker_freeze_at_s: float | None = None
    """A tracker that lies: from this scenario time on [s] (the motion's start is 0) each
    record carries the sensor pose of that instant, with fresh times and the tracker's
    noise, as a sensor fallen off the chest onto the mattress would (None: it never
    does). docs/safety.md H3: the pose check against the plan stops such a run."""
    motor_lag_s: float = 0.03
    motor_stall_at_s: float | None = None
    """A motor that stalls (a jammed gearbox, an overloaded drive): from this scenario time
    on [s] joint :attr:`motor_stall_joint` cannot move (its speed limit 0; it decelerates
    within its acceleration limit and stays); None: never. docs/safety.md H4: the
    supervisor's following-error check stops such a run."""
    motor_stall_joint: int = 1
    """Which joint stalls: 1-4 for ``theta1, theta2, gamma1, gamma2``."""
    encoder_counts: int = 16384
    torque_gain_error: float = 0.1
    """The roller motors' torque measurement (from their currents) has a gain error drawn
    once per run, uniformly in ``+-torque_gain_error`` per motor, from the seed [-]."""
    torque_noise_nm: float = 0.5
    """Noise of each roller torque reading (standard deviation) [N m]."""
    drive_friction_nm: float = 0.3
    """Coulomb friction of each roller drive (gearbox, bearings) [N m]."""
    drive_viscous_nms: float = 0.05
    """Viscous friction of each roller drive [N m per rad/s of the roller]."""
    mu_kinetic_factor: float = 0.8
    """Kinetic over static friction of the true patient on the sheet [-]: once the sheet
    slides it holds less (:class:`planner.model.forward.ForwardModel`)."""
    sheet_stiffness_n: float = 20000.0
    """The sheet's axial stiffness ``EA`` [N] (force per unit strain): a free segment under
    tension ``T`` is ``T / EA`` longer than its material; 20 kN stretches the default turn's
    most loaded segment by about 3 %. ``inf``: an inextensible sheet."""
    disturbances: tuple[Disturbance, ...] = field(default_factory=tuple)
    seed: int = 0

    RANGES = {"a_factor": (0.2, 5.0, ""), "b_factor": (0.2, 5.0, ""), "mu_factor": (0.1, 5.0, ""),
              "mass_factor": (0.2, 5.0, ""), "tracker_rate_hz": (1.0, 1000.0, " Hz"),
              "motor_lag_s": (1e-4, 1.0, " s"), "tracker_latency_s": (0.0, 1.0, " s"),
              "tracker_noise_pos_m": (0.0, 0.1, " m"),
              "tracker_noise_phi": (0.0, math.radians(10.0), " rad"),
              "torque_gain_error": (0.0, 0.5, ""), "torque_noise_nm": (0.0, 10.0, " N m"),
              "drive_friction_nm": (0.0, 10.0, " N m"), "drive_viscous_nms": (0.0, 10.0, " N m s")}
    """Plausible ranges: the true patient within a fifth and five times the planned one
    (friction down to a tenth), a tracker of 1 Hz to 1 kHz, up to 1 s of latency and lag, up to 10 cm
    and 10 degrees of noise; a roller torque sensor within 50 % of its gain, up to 10 N m of
    noise and of drive friction."""

    def __post_init__(self):
        for name, (lo, hi, unit) in self.RANGES.items():
            v = _number(f"scenario.{name}", getattr(self, name), lo, hi, unit)
            if v == 0 and name in ("a_factor", "b_factor", "mu_factor", "mass_factor"):
                raise ParameterError(f"scenario.{name}", v, "must be > 0")
            object.__setattr__(self, name, v)
        for name, lo, hi in (("encoder_counts", 16, 1 << 24), ("seed", 0, (1 << 32) - 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or not lo <= v <= hi:
                raise ParameterError(f"scenario.{name}", v, f"must be a whole number in [{lo}, {hi}]")
        k = self.mu_kinetic_factor
        if isinstance(k, bool) or not isinstance(k, (int, float)) or not (
                math.isfinite(k) and 0 < k <= 1):
            raise ParameterError("scenario.mu_kinetic_factor", k,
                                 "must lie in (0, 1] (kinetic friction over static)")
        ea = self.sheet_stiffness_n
        if isinstance(ea, bool) or not isinstance(ea, (int, float)) or not (
                1e3 <= ea <= 1e8 or ea == math.inf):
            raise ParameterError("scenario.sheet_stiffness_n", ea,
                                 "must lie in [1e3, 1e8] N (the sheet's EA; 1e8: practically "
                                 "inextensible)")
        object.__setattr__(self, "com_offset", _pair("scenario.com_offset", self.com_offset, 0.3))
        if self.tracker_mount is not None:
            object.__setattr__(self, "tracker_mount",
                               _pair("scenario.tracker_mount", self.tracker_mount, 0.5))
        if self.motor_stall_at_s is not None:
            object.__setattr__(self, "motor_stall_at_s", _number(
                "scenario.motors.stall_at_s", self.motor_stall_at_s, 0.0, MAX_TIME_S, " s"))
        j = self.motor_stall_joint
        if isinstance(j, bool) or not isinstance(j, int) or not 1 <= j <= 4:
            raise ParameterError("scenario.motors.stall_joint", j,
                                 "must be 1, 2, 3 or 4 (theta1, theta2, gamma1, gamma2)")
        if self.tracker_freeze_at_s is not None:
            object.__setattr__(self, "tracker_freeze_at_s", _number(
                "scenario.tracker.freeze_at_s", self.tracker_freeze_at_s, 0.0, MAX_TIME_S, " s"))
        if not isinstance(self.disturbances, tuple) or not all(
                isinstance(d, Disturbance) for d in self.disturbances):
            raise ParameterError("scenario.disturbances", self.disturbances,
                                 "must be a tuple of Disturbance")
        if len(self.disturbances) > 100:
            raise ParameterError("scenario.disturbance", len(self.disturbances), "at most 100")

    def events_after(self, t_end: float) -> list[str]:
        """The disturbances and faults of this scenario that begin at or after ``t_end``
        [s], the end of a run (each described): they never act in it."""
        out = [f"a {d.kind} at t = {d.t_start:g} s" for d in self.disturbances
               if d.t_start >= t_end]
        for name, t in (("the tracker's freeze", self.tracker_freeze_at_s),
                        ("the motor's stall", self.motor_stall_at_s)):
            if t is not None and t >= t_end:
                out.append(f"{name} at t = {t:g} s")
        return out

    @property
    def sheet_compliance(self) -> float:
        """``1 / EA`` [1/N]: 0 for an inextensible sheet."""
        return 1.0 / self.sheet_stiffness_n

    def true_patient(self, planned: Patient) -> Patient:
        """The patient the virtual bed really carries; ``b`` at most ``a`` (the minor
        semi-axis), which is said in a warning when the factors ask for more (found by a
        hostile test: ``b_factor = 3`` gave 1.64 without a word)."""
        a, b = planned.a * self.a_factor, planned.b * self.b_factor
        if b > a:
            logging.getLogger(__name__).warning(
                "the scenario's factors make the true patient's b (%.3f m) larger than its a "
                "(%.3f m); b is taken as a, a round body (an effective b_factor of %.3g)",
                b, a, a / planned.b)
        return Patient(a=a, b=min(b, a),
                       mass=planned.mass * self.mass_factor, mu=planned.mu * self.mu_factor,
                       com_offset=self.com_offset)

    def offset_at(self, t: float, phi: float, mass: float) -> tuple[float, float]:
        """Body-frame centre-of-mass offset at time ``t`` including the disturbances [m]."""
        dx = sum(d.horizontal_offset(t, mass) for d in self.disturbances)
        c, s = math.cos(phi), math.sin(phi)
        # world-horizontal shift dx expressed in the body frame: R(-phi) (dx, 0)
        return (self.com_offset[0] + c * dx, self.com_offset[1] - s * dx)

    @classmethod
    def demo(cls) -> Scenario:
        """The demo's scenario: sensor noise, 10 % mismatch in the patient's dimensions and
        friction, a perturbation of the orientation mid-turn."""
        return cls(a_factor=1.1, b_factor=1.1, mu_factor=0.9, tracker_noise_pos_m=0.0005,
                   tracker_noise_phi=math.radians(0.1),
                   disturbances=(Disturbance("phi_perturbation", t_start=3.0, duration=1.0,
                                             moment_nm=6.0),))

    @classmethod
    def from_toml(cls, path: str | Path) -> Scenario:
        """Read a scenario file (the module docstring); every table, key and value checked:
        an unknown key, a value of the wrong type (a string or true/false where a number
        goes, a number where a table goes) or out of its range is a :class:`ParameterError`
        naming it."""
        data = read_toml(path, "scenario file")

        def num(section, key, value, kind=float):
            name = f"scenario.{section}.{key}" if section else f"scenario.{key}"
            if kind is int:
                if isinstance(value, bool) or not isinstance(value, int):
                    raise ParameterError(name, value, "must be a whole number")
                return value
            if isinstance(value, bool) or not isinstance(value, (int, float)):
                _number(name, value)       # the type error, named
            return float(value)            # the range: checked under the field's name

        def pair(section, key, value):
            if not isinstance(value, list) or len(value) != 2:
                raise ParameterError(f"scenario.{section}.{key}", value,
                                     "must be a pair of finite numbers [m]")
            return tuple(num(section, key, x) for x in value)

        kw: dict = {}
        tables = {t: _table(f"scenario.{t}", data.pop(t, {})) for t in SECTION_KEYS}
        for table, entries in tables.items():       # every key of a table: SECTION_KEYS
            for k, v in entries.items():
                if k not in SECTION_KEYS[table]:
                    raise ParameterError(f"scenario.{table}.{k}", v, "unknown key")
        for k, v in tables["patient"].items():
            kw[k] = pair("patient", k, v) if k == "com_offset" else num("patient", k, v)
        for k, v in tables["tracker"].items():
            if k == "noise_phi_deg":       # judged and named as typed, in degrees (found
                # by a hostile test: "scenario.tracker_noise_phi = 0.349...: [0, 0.17] rad")
                lo, hi, _ = cls.RANGES["tracker_noise_phi"]
                deg = num("tracker", k, v)
                if not math.degrees(lo) <= deg <= math.degrees(hi):
                    raise ParameterError("scenario.tracker.noise_phi_deg", v, f"must lie in "
                                         f"[{math.degrees(lo):g}, {math.degrees(hi):g}] deg")
                kw["tracker_noise_phi"] = math.radians(deg)
            elif k == "mount":
                kw["tracker_mount"] = pair("tracker", k, v)
            else:                                   # rate_hz, latency_s, noise_pos_m,
                kw[f"tracker_{k}"] = num("tracker", k, v)     # freeze_at_s
        for k, v in tables["motors"].items():
            if k in ("lag_s", "stall_at_s", "stall_joint"):
                kw[f"motor_{k}"] = num("motors", k, v, int if k == "stall_joint" else float)
            else:                                   # encoder_counts and the torque sensing
                kw[k] = num("motors", k, v, int if k == "encoder_counts" else float)
        for k, v in tables["sheet"].items():
            if k == "stiffness_n":
                kw["sheet_stiffness_n"] = num("sheet", k, v)
                if not math.isfinite(kw["sheet_stiffness_n"]):
                    raise ParameterError("scenario.sheet.stiffness_n", v,
                                         "must be a finite number in [1e3, 1e8] N")
            else:                                   # mu_kinetic_factor
                kw[k] = num("sheet", k, v)
        dist = data.pop("disturbance", [])
        if not isinstance(dist, list):
            raise ParameterError("scenario.disturbance", dist, "must be a list of [[disturbance]] tables")
        known = {f.name for f in fields(Disturbance)}
        ds = []
        for d in dist:
            _table("scenario.disturbance", d)
            bad = set(d) - known
            if bad:
                raise ParameterError(f"scenario.disturbance.{sorted(bad)[0]}", d, "unknown key")
            ds.append(Disturbance(**{k: (v if k == "kind" else num("disturbance", k, v))
                                     for k, v in d.items()}))
        kw["disturbances"] = tuple(ds)
        if "seed" in data:
            kw["seed"] = num("", "seed", data.pop("seed"), int)
        if data:
            k = sorted(data)[0]
            raise ParameterError(f"scenario.{k}", data[k], "unknown key" + _where_it_goes(k))
        return cls(**kw)
