"""The bed's configuration: one file, ``cradle.toml``, for one bed in the ward.

Found, first match wins (:meth:`BedConfig.load`):

1. the file given with ``cradle --config FILE``;
2. ``cradle.toml`` in the working directory;
3. ``$XDG_CONFIG_HOME/cradle/cradle.toml`` (``~/.config/cradle/cradle.toml`` when
   ``XDG_CONFIG_HOME`` is not set).

Without any, every value is its default (the nominal bed, no ports, no current patient).
Layout (every key optional; unknown keys are refused, naming the table)::

    patient = "patients/current.toml"  # the current patient: a profile (relative to this file)
    log_folder = "logs"                # where execution logs go (relative to this file)

    [bed]                              # the geometry: planner.params.Bed fields, SI units
    pivot1 = [-0.55, 0.25]             #   (angles may be given as <name>_deg)
    arm1 = 0.6

    [serial]
    tracker = "/dev/ttyUSB0"           # the tracker's port
    tracker_baud = 115200
    motors = "/dev/ttyUSB1"            # the motor controller's port
    motors_baud = 1000000
    motor_timeout_s = 0.05             # reply timeout [s]
    motor_retries = 2

    [tracker]
    full_scale_in = 36                 # the bird's position range: 36 or 72 inches
    latency_s = 0.0                    # subtracted from the records' arrival times [s]
    mount = [0.0, 0.11]                # the sensor on the chest, body frame [m]
    [tracker.calibration]              # runtime.drivers.bird_calibration.Calibration
    plane_axes = ["x", "y"]

    [supervisor]                       # runtime.supervisor.SupervisorConfig fields
    max_pose_error_m = 0.015           #   (angles [rad], or <name>_deg / <name minus _rad>_deg)
    start_tolerance_deg = 3.0

Relative paths are taken relative to the file's folder.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import Any

from planner.errors import DataError, ParameterError
from planner.params import Bed, one_spelling, read_toml

from .drivers.bird_calibration import Calibration
from .drivers.motor_protocol import LINE_RATE_BAUD as MOTORS_DEFAULT_BAUD
from .supervisor import SUPERVISOR_RANGES, SupervisorConfig, plausible

logger = logging.getLogger(__name__)

FILE_NAME = "cradle.toml"
TOP_KEYS = ("patient", "log_folder", "bed", "serial", "tracker", "supervisor")
TRACKER_RANGES_IN = (36, 72)
"""The bird's position ranges [in]."""


def search_paths(cwd: Path | None = None, env: Mapping[str, str] | None = None) -> list[Path]:
    """Where :meth:`BedConfig.load` looks when no file is given, in order."""
    env = os.environ if env is None else env
    base = env.get("XDG_CONFIG_HOME") or str(Path(env.get("HOME", "~")).expanduser() / ".config")
    return [(cwd or Path.cwd()) / FILE_NAME, Path(base) / "cradle" / FILE_NAME]


def _table(data: Mapping, key: str, source: str) -> Mapping:
    value = data.get(key, {})
    if not isinstance(value, Mapping):
        raise ParameterError(f"{source}.{key}", value, "must be a table ([" + key + "])")
    return value


def _refuse_unknown(table: Mapping, known, where: str) -> None:
    for key in table:
        if key not in known:
            raise ParameterError(f"{where}.{key}", table[key],
                                 f"unknown key; known keys: {', '.join(sorted(known))}")


MAX_TRACKER_LATENCY_S = 0.5
"""Largest tracker latency a configuration may state [s] (the bird's is tens of ms)."""
MAX_MOUNT_M = 0.5
"""Largest offset of the tracker's sensor from the body's centre [m] (a chest is ~0.2 m)."""
MAX_MOTOR_TIMEOUT_S = 0.5
"""Longest reply timeout of the motor controller [s]: with retries, a silent controller
is seen within a few of these (5 typed for 5 ms let a silent controller go unseen 20 s)."""


def _int(name: str, value, lo: int = 1, hi: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < lo:
        raise ParameterError(name, value, f"must be a whole number >= {lo}")
    if hi is not None and value > hi:
        raise ParameterError(name, value, f"must be a whole number <= {hi}")
    return value


MAX_BAUD = 4_000_000
"""The fastest line rate a port of the bed is configured for [baud] (found by a hostile
test: 3000000000 reached the serial driver and was an internal error, OverflowError)."""


def _float(name: str, value, lo: float = 0.0) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ParameterError(name, value, "must be a finite number")
    if value < lo:
        raise ParameterError(name, value, f"must be >= {lo:g}")
    return float(value)


@dataclass(frozen=True)
class SerialConfig:
    """The serial ports and their rates (None: not configured)."""

    tracker: str | None = None
    tracker_baud: int = 115200
    motors: str | None = None
    motors_baud: int = MOTORS_DEFAULT_BAUD
    """The motor controller's line rate [baud]: the driver's (docs/protocol.md, 1 000 000;
    found by a hostile test: this default, and the example file, said 115200, at which the
    controller does not answer)."""
    motor_timeout_s: float | None = None
    motor_retries: int | None = None

    @classmethod
    def from_mapping(cls, d: Mapping, where: str) -> SerialConfig:
        names = [f.name for f in fields(cls)]
        _refuse_unknown(d, names, where)
        out: dict[str, Any] = {}
        for key in ("tracker", "motors"):
            if key in d:
                if not isinstance(d[key], str) or not d[key]:
                    raise ParameterError(f"{where}.{key}", d[key], "must be a device path")
                out[key] = d[key]
        for key in ("tracker_baud", "motors_baud"):
            if key in d:
                out[key] = _int(f"{where}.{key}", d[key], 300, MAX_BAUD)
        if "motor_timeout_s" in d:
            out["motor_timeout_s"] = plausible(
                f"{where}.motor_timeout_s", _float(f"{where}.motor_timeout_s", d["motor_timeout_s"]),
                1e-3, MAX_MOTOR_TIMEOUT_S, "s")
        if "motor_retries" in d:
            out["motor_retries"] = _int(f"{where}.motor_retries", d["motor_retries"], 0)
        return cls(**out)

    def bed_kwargs(self) -> dict[str, Any]:
        """The keyword arguments of :class:`runtime.serial_bed.SerialBed` for the rates."""
        kw: dict[str, Any] = {"tracker_baudrate": self.tracker_baud,
                              "motor_baudrate": self.motors_baud}
        if self.motor_timeout_s is not None:
            kw["motor_timeout_s"] = self.motor_timeout_s
        if self.motor_retries is not None:
            kw["motor_retries"] = self.motor_retries
        return kw


@dataclass(frozen=True)
class TrackerConfig:
    """The tracker: its range ``full_scale_in`` [in], ``latency_s`` [s], ``mount`` on the
    chest in the body frame [m] (None: on the chest's top, ``(0, b)``) and its
    ``calibration``."""

    full_scale_in: int = 36
    latency_s: float = 0.0
    mount: tuple[float, float] | None = None
    calibration: Calibration = field(default_factory=Calibration)

    @classmethod
    def from_mapping(cls, d: Mapping, where: str) -> TrackerConfig:
        _refuse_unknown(d, [f.name for f in fields(cls)], where)
        out: dict[str, Any] = {}
        if "full_scale_in" in d:
            if d["full_scale_in"] not in TRACKER_RANGES_IN or isinstance(d["full_scale_in"], bool):
                raise ParameterError(f"{where}.full_scale_in", d["full_scale_in"],
                                     "must be 36 or 72 (the bird's position range in inches)")
            out["full_scale_in"] = int(d["full_scale_in"])
        if "latency_s" in d:
            out["latency_s"] = plausible(f"{where}.latency_s",
                                         _float(f"{where}.latency_s", d["latency_s"]),
                                         0.0, MAX_TRACKER_LATENCY_S, "s")
        if "mount" in d:
            m = d["mount"]
            if not isinstance(m, list) or len(m) != 2:
                raise ParameterError(f"{where}.mount", m, "must be [x, y] in metres")
            out["mount"] = tuple(
                plausible(f"{where}.mount[{i}]", _float(f"{where}.mount[{i}]", v, -math.inf),
                          -MAX_MOUNT_M, MAX_MOUNT_M, "m") for i, v in enumerate(m))
        if "calibration" in d:
            try:
                out["calibration"] = Calibration.from_dict(d["calibration"])
            except ParameterError as exc:
                raise ParameterError(f"{where}.calibration.{exc.name}", exc.value,
                                     exc.reason) from None
        return cls(**out)


def _supervisor(d: Mapping, where: str) -> SupervisorConfig:
    names = {f.name for f in fields(SupervisorConfig)}
    angles = {"following_error_arm", "following_error_roller", "max_pose_error_rad",
              "start_tolerance_rad"}
    deg_keys = {(n[:-4] if n.endswith("_rad") else n) + "_deg": n for n in angles}
    _refuse_unknown(d, names | set(deg_keys), where)
    for deg, rad in deg_keys.items():   # one spelling of a threshold (the last one won, and
        one_spelling(where, d, rad, deg)  # the range check read the other: a hostile test)
    kw: dict[str, float] = {}
    for key, value in d.items():
        if key in deg_keys:
            kw[deg_keys[key]] = math.radians(_float(f"{where}.{key}", value, -math.inf))
        else:
            kw[key] = _float(f"{where}.{key}", value, -math.inf)
    for key, value in kw.items():      # each threshold plausible (SUPERVISOR_RANGES)
        lo, hi, unit = SUPERVISOR_RANGES[key]
        given = next((k for k in d if deg_keys.get(k) == key), key)
        if given != key:               # given in degrees: judged and named in degrees
            # (rounded: degrees(radians(15)) is 14.999999999999998, and 15 deg, the
            # range's own end, was refused; found by a hostile test)
            plausible(f"{where}.{given}", float(d[given]), round(math.degrees(lo), 9),
                      round(math.degrees(hi), 9), "deg")
        else:
            plausible(f"{where}.{key}", value, lo, hi, unit)
    return SupervisorConfig(**kw)


@dataclass(frozen=True)
class BedConfig:
    """One bed's configuration (see the module's docstring). ``path``: the file it was read
    from (None: the defaults)."""

    bed: Bed = field(default_factory=Bed)
    serial: SerialConfig = field(default_factory=SerialConfig)
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    supervisor: SupervisorConfig = field(default_factory=SupervisorConfig)
    patient: Path | None = None
    log_folder: Path | None = None
    path: Path | None = None
    bed_configured: bool = False
    """Whether the file has a ``[bed]`` table (then plans are checked against it)."""

    @classmethod
    def from_mapping(cls, data: Mapping[str, Any], source: str = FILE_NAME,
                     folder: Path | None = None) -> BedConfig:
        """Build from the file's table; relative paths are taken relative to ``folder``."""
        _refuse_unknown(data, TOP_KEYS, source)
        folder = folder or Path.cwd()

        def path_of(key: str) -> Path | None:
            if key not in data:
                return None
            if not isinstance(data[key], str) or not data[key]:
                raise ParameterError(f"{source}.{key}", data[key], "must be a path")
            p = Path(data[key]).expanduser()
            return p if p.is_absolute() else folder / p

        bed_table = _table(data, "bed", source)
        return cls(
            bed=Bed.from_mapping(bed_table, f"{source}.bed"),
            serial=SerialConfig.from_mapping(_table(data, "serial", source), f"{source}.serial"),
            tracker=TrackerConfig.from_mapping(_table(data, "tracker", source), f"{source}.tracker"),
            supervisor=_supervisor(_table(data, "supervisor", source), f"{source}.supervisor"),
            patient=path_of("patient"), log_folder=path_of("log_folder"),
            bed_configured="bed" in data)

    @classmethod
    def load(cls, path: str | Path | None = None, cwd: Path | None = None,
             env: Mapping[str, str] | None = None) -> BedConfig:
        """The configuration from ``path``, else the first file of :func:`search_paths`,
        else the defaults. A given file that does not exist is a :class:`DataError`."""
        if path is not None:
            found = Path(path)
            if not found.exists():
                raise DataError(f"configuration file not found: {found}",
                                hint="check the path given with --config")
        else:
            candidates = search_paths(cwd, env)
            hit = next((p for p in candidates if p.exists()), None)
            if hit is not None and not hit.is_file():
                # (found by a hostile test: a folder named cradle.toml in the working
                # directory was passed over silently, and the next file or the defaults
                # used: the bed's configuration was not the one the folder suggests)
                raise DataError(f"the configuration file {hit} is not a file",
                                hint="rename it, or give the file with --config")
            if hit is None:
                logger.info("no configuration file (looked for %s): the defaults",
                          ", ".join(map(str, candidates)))
                return cls()
            found = hit
        cfg = cls.from_mapping(read_toml(found, "configuration file"), found.name,
                               found.resolve().parent)
        logger.info("configuration from %s: patient %s, log folder %s, ports %s / %s, bed %s",
                  found, cfg.patient, cfg.log_folder, cfg.serial.tracker, cfg.serial.motors,
                  "configured" if cfg.bed_configured else "nominal")
        return dataclasses.replace(cfg, path=found)

    def warn_virtual_despite_ports(self) -> None:
        """A warning when this configuration names serial ports but the command runs on the
        virtual bed (the default; the real bed is ``--device serial``, or ``--tracker`` and
        ``--motors``): found by a hostile test, a dry run and an execution that followed
        docs/hardware.md's steps with the ports in cradle.toml ran on the virtual bed, exit
        0, "execution completed", while nobody was turned."""
        ports = [p for p in (self.serial.tracker, self.serial.motors) if p]
        if ports:
            logger.warning("on the VIRTUAL bed: %s configures the serial port%s %s, but no "
                           "device is driven without --device serial",
                           self.path or FILE_NAME, "s" if len(ports) > 1 else "",
                           " and ".join(ports))


__all__ = ["BedConfig", "SerialConfig", "TrackerConfig", "search_paths", "FILE_NAME"]
