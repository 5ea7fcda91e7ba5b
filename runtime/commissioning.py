"""Commissioning the real bed (``docs/hardware.md``): ``cradle status``, ``cradle home``,
``cradle jog``, ``cradle clear-faults``; ``cradle execute --dry-run`` and the confirmation
before the serial bed moves (:func:`dry_run`, :func:`confirm`).

Every command opens the bed on its serial ports (``--tracker``/``--motors``, else the
configured ``[serial]`` ports: :mod:`runtime.config`) with the real drivers, and closes them
at the end (drives disabled, brakes on, only once the joints are at rest).

Homing. The controller's protocol (``docs/protocol.md``) has no message that zeroes an
encoder, so ``cradle home`` defines the zero in software: with the sheet wound (four turns
on each roller: ``gamma = 0``) it records the present roller angles as the offset in
``homing.json`` in the state folder (:func:`state_folder`), written atomically (a temporary
file renamed over the old one). ``cradle status`` and ``cradle jog`` then report and limit
the rollers relative to that zero; the executor needs no offset (a plan's rollers are
relative to where they are at its start).

Clearing faults. The protocol has no message that clears a latched fault either: the fault
bits are cleared at the controller once their cause is gone. ``cradle clear-faults`` reads
the status; with no fault bit latched it clears the host-side latches (WATCHDOG_TRIPPED,
STOPPED) with ENABLE followed at once by DISABLE (the drives hold, then brake; nothing
moves); with fault bits latched it names them and exits 3.
"""

from __future__ import annotations

import json
import logging
import math
import os
import sys
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from planner.cli import LIMITS_HELP
from planner.commandline import emit, number, progress
from planner.errors import CradleError, DataError, ParameterError

from .bed_faults import BedRequestError, refuse_latched_faults
from .bed_faults import flag_names as _flag_names

logger = logging.getLogger(__name__)

JOINT_NAMES = ("theta1", "theta2", "gamma1", "gamma2")
HOMING_FILE = "homing.json"
JOG_FRACTION = 0.25
"""A jog moves at this fraction of the joint's speed, acceleration and jerk limits."""
JOG_MAX_ROLLER_DEG = 360.0
"""The longest roller jog [deg] (one turn)."""
JOG_BODY_MOTION_M = 0.05
"""The most a jog may move the patient's centre, by the tracker [m]: a jog is for small
adjustments, not for moving a patient (measured on the virtual bed, the default turn's
start: an arm jogged 8 deg moves the centre 22-28 mm, a roller 90 deg 43-44 mm, one turn
166 mm; found by an audit: three roller jogs of -360 deg lowered the centre by 26 cm with
no word). Beyond it, or beyond :data:`JOG_BODY_TURN_RAD`, the jog stops (exit 5)."""
JOG_BODY_TURN_RAD = math.radians(10.0)
"""The most a jog may turn the patient, by the tracker [rad]."""
JOG_TICK_S = 0.01
JOG_TRACKER_WAIT_S = 0.3
"""How long a jog waits for the tracker's first record before it goes on unwatched [s]."""


class NotConfirmed(CradleError):
    """The operator did not confirm the move (or could not be asked): exit 2."""

    exit_code = 2


class StoppedBeforeTheMotion(NotConfirmed):
    """The operator's stop (Ctrl-C, SIGTERM) came before the drives were enabled: nothing
    moved; exit 130, as for any command such a stop ends outside a motion (found by a
    hostile test: it was exit 2, the code of a bad argument, while a few milliseconds
    earlier the same signal gave 130)."""

    exit_code = 130


# ------------------------------------------------------------------ folders and state
def state_folder(cfg) -> Path:
    """The configured log folder, else ``$XDG_STATE_HOME/cradle/logs`` (default
    ``~/.local/state/cradle/logs``): where execution logs, ``audit.jsonl`` and
    ``homing.json`` go."""
    if cfg.log_folder is not None:
        return Path(cfg.log_folder)
    base = os.environ.get("XDG_STATE_HOME") or str(Path.home() / ".local" / "state")
    return Path(base) / "cradle" / "logs"


def write_atomic(path: Path, text: str) -> None:
    """Write ``text`` to ``path`` through a temporary file in the same folder renamed over
    it (a reader sees the old file or the new one, never half of one):
    :func:`planner.planfile.write_atomically`, with this folder's hint."""
    from planner.planfile import write_atomically

    try:
        write_atomically(path, text, "the state file")
    except DataError as exc:
        raise DataError(exc.message, hint="set log_folder in cradle.toml to a writable "
                                          "folder") from None


MAX_ROLLER_OFFSET_RAD = 1e4
"""The largest roller offset a homing record may hold [rad] (about 1600 turns)."""


def read_homing(cfg) -> dict | None:
    """The recorded zero (``{"roller_offset_rad": [g1, g2], ...}``) or None if not homed."""
    path = state_folder(cfg) / HOMING_FILE
    if not path.is_file():
        return None
    try:
        d = json.loads(path.read_text())
        # two real numbers, no larger than any encoder reads (found by a hostile test: true
        # was read as an offset of 1 rad and a roller jogged with it, "0" as 0, 1e300 taken;
        # a list for the record gave "list indices must be integers or slices, not str")
        if not isinstance(d, dict) or "roller_offset_rad" not in d:
            raise ValueError("it holds no roller_offset_rad")
        raw = d["roller_offset_rad"]
        if not (isinstance(raw, list) and len(raw) == 2 and all(
                isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)
                and abs(x) <= MAX_ROLLER_OFFSET_RAD for x in raw)):
            raise ValueError(f"roller_offset_rad = {str(raw)[:40]} is not two numbers of at "
                             f"most {MAX_ROLLER_OFFSET_RAD:g} rad")
        off = [float(x) for x in raw]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise DataError(f"{path} is not a homing record: {exc}",
                        hint="run cradle home again with the sheet wound") from None
    d["roller_offset_rad"] = off
    d["path"] = str(path)
    return d


def roller_home(cfg) -> np.ndarray | None:
    """The encoders' roller angles at ``gamma = 0`` [rad] from ``cradle home``'s record
    (:func:`read_homing`), for the executor's check of the sheet on the rollers
    (:mod:`runtime.sheet_on_rollers`); None when the rollers were never homed (the run
    says so: :data:`runtime.sheet_on_rollers.NOT_HOMED_NOTE`). A record that is not one
    raises :class:`DataError`."""
    homing = read_homing(cfg)
    return None if homing is None else np.asarray(homing["roller_offset_rad"], float)


# ------------------------------------------------------------------ the bed
def ports(args, cfg) -> tuple[str, str]:
    """``--tracker``/``--motors``, else the configured ports (both needed)."""
    tracker = getattr(args, "tracker", None) or cfg.serial.tracker
    motors = getattr(args, "motors", None) or cfg.serial.motors
    if not (tracker and motors):
        raise ParameterError("--motors" if tracker else "--tracker", None,
                             "the serial bed needs both --tracker and --motors (or "
                             "[serial] tracker and motors in cradle.toml)")
    given = [bool(getattr(args, d, None)) for d in ("tracker", "motors")]
    if not all(given) and os.path.realpath(tracker) == os.path.realpath(motors):
        # one of them configured: named where each came from (found by a hostile test:
        # "--tracker X" with X the configured motors port was told "invalid --motors", an
        # option not given); two given ones are refused as they are opened
        def source(device):
            return (f"--{device}" if getattr(args, device, None)
                    else f"[serial] {device} in {cfg.path or 'cradle.toml'}")
        raise ParameterError(source("motors"), motors, f"is the tracker's port too "
                             f"({source('tracker')} = {tracker}): the tracker and the motor "
                             "controller are on two ports (cradle emulate prints both)")
    return tracker, motors


def open_bed(args, cfg):
    """The :class:`~runtime.serial_bed.SerialBed` on the given or configured ports."""
    from .serial_bed import SerialBed

    tracker, motors = ports(args, cfg)
    logger.info("opening the tracker on %s and the motor controller on %s (%s)", tracker, motors,
              cfg.serial.bed_kwargs())
    return SerialBed(tracker, motors, cfg.tracker.calibration,
                     full_scale_in=cfg.tracker.full_scale_in,
                     tracker_latency_s=cfg.tracker.latency_s,
                     progress=None if getattr(args, "json", False) else progress,
                     **cfg.serial.bed_kwargs())


def _config(args):
    from .config import BedConfig

    return BedConfig.load(getattr(args, "config", None))


def read_state(bed, cfg) -> dict:
    """What the bed reports now: controller status and faults, joints (and the rollers
    relative to the recorded zero), one tracker record and the pose it gives."""

    from .drivers.motor_protocol import FaultBit, NackReason, StateFlag
    from .interface import chest_to_centre

    st = bed.motors.read_status()
    enc = bed.motors.read_encoders()
    q = np.asarray(enc.q, float)
    try:
        last_nack = NackReason(st.last_nack).name if st.last_nack else None
    except ValueError:
        last_nack = f"0x{st.last_nack:02X}"
    out: dict = {
        "tracker_port": bed.tracker.port_name if hasattr(bed.tracker, "port_name") else None,
        "motors_port": bed.motors.port,
        # the version HELLO told when the ports opened (found by following the docs: status
        # said "the controller reports no version" of a version-2 controller)
        "motor_protocol": "docs/protocol.md (framed binary, CRC-16/CCITT-FALSE; " + (
            "version not asked)" if getattr(bed.motors, "info", None) is None else
            f"version {bed.motors.info.version}"
            + (", roller torques measured)" if bed.motors.info.roller_torque else
               ", no roller torques)" if bed.motors.info.version >= 2 else
               ": it does not know HELLO, no roller torques)")),
        "motor_protocol_version": (None if getattr(bed.motors, "info", None) is None
                                   else int(bed.motors.info.version)),
        "tracker_protocol": "docs/tracker-protocol.md (Flock of Birds POSITION/ANGLES; "
                            "no version query used)",
        "controller_state": _flag_names(StateFlag, st.state),
        "controller_faults": _flag_names(FaultBit, st.faults),
        "fault_bits": int(st.faults),
        "last_nack": last_nack,
        "watchdog_ms": int(st.watchdog_ms),
        "watchdog_trips": int(st.watchdog_trips),
        "rx_frames": int(st.rx_frames),
        "rx_errors": int(st.rx_errors),
        "controller_clock_s": st.t_us * 1e-6,
        "joints_deg": dict(zip(JOINT_NAMES, np.degrees(q).round(4).tolist())),
    }
    homing = read_homing(cfg)
    if homing is not None:
        g = q[2:] - np.asarray(homing["roller_offset_rad"])
        out["rollers_from_home_deg"] = dict(zip(JOINT_NAMES[2:], np.degrees(g).round(4).tolist()))
        out["homed_at"] = homing.get("time")
    else:
        out["rollers_from_home_deg"] = None
        out["homed_at"] = None
    try:
        s = bed.tracker.point()
    except CradleError as exc:
        out["tracker"] = None
        out["tracker_error"] = exc.message
        out["pose"] = None
        return out
    out["tracker"] = {"x_m": s.x, "y_m": s.y, "phi_deg": math.degrees(s.phi)}
    mount = tracker_mount(cfg)
    c = chest_to_centre(s, mount)
    out["pose"] = {"x_c_m": float(c[0]), "y_c_m": float(c[1]), "phi_deg": math.degrees(c[2]),
                   "mount_m": list(mount)}
    return out


def _status_text(d: dict) -> str:
    j = d["joints_deg"]
    lines = [f"motors on {d['motors_port']} (protocol version "
             f"{d.get('motor_protocol_version') or 'unknown'}): state "
             f"{', '.join(d['controller_state']) or 'DISABLED'}; "
             f"faults {', '.join(d['controller_faults']) or 'none'}; last NACK "
             f"{d['last_nack'] or 'none'}; watchdog {d['watchdog_ms']} ms, "
             f"{d['watchdog_trips']} trips; {d['rx_frames']} frames received, "
             f"{d['rx_errors']} received with errors",
             "joints [deg]: " + ", ".join(f"{k} = {v:.2f}" for k, v in j.items())]
    r = d["rollers_from_home_deg"]
    lines.append("rollers from home [deg]: " + ", ".join(f"{k} = {v:.2f}" for k, v in r.items())
                 if r else "rollers: not homed (cradle home, with the sheet wound)")
    if d["tracker"] is None:
        lines.append(f"tracker: no record ({d.get('tracker_error')})")
    else:
        t, p = d["tracker"], d["pose"]
        lines.append(f"tracker on {d['tracker_port']}: sensor x = {t['x_m']:.4f} m, y = "
                     f"{t['y_m']:.4f} m, phi = {t['phi_deg']:.2f} deg; patient centre x_c = "
                     f"{p['x_c_m']:.4f} m, y_c = {p['y_c_m']:.4f} m")
    return "\n".join(lines)


def cmd_status(args) -> int:
    cfg = _config(args)
    with open_bed(args, cfg) as bed:
        d = read_state(bed, cfg)
    emit(d, args.json, _status_text(d))
    return 0


def cmd_home(args) -> int:
    cfg = _config(args)
    from .drivers.motor_protocol import FaultBit

    with open_bed(args, cfg) as bed:
        st = bed.motors.read_status()
        if st.enabled and not st.holding:
            raise BedRequestError("the drives are moving", hint="wait for them to hold")
        # an encoder fault above all: its angles are no zero to keep
        refuse_latched_faults(_flag_names(FaultBit, st.faults), "then home again",
                              "no zero recorded")
        enc = bed.motors.read_encoders()
    q = np.asarray(enc.q, float)
    import getpass

    record = {"roller_offset_rad": q[2:].tolist(),
              "roller_offset_deg": np.degrees(q[2:]).tolist(),
              "meaning": "roller encoder angles read with the sheet wound (four turns on each "
                         "roller): gamma = encoder - offset",
              "time": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "user": getpass.getuser(),
              "motors_port": bed.motors.port}
    path = state_folder(cfg) / HOMING_FILE
    write_atomic(path, json.dumps(record, indent=2) + "\n")
    record["path"] = str(path)
    emit(record, args.json,
         f"homed: gamma1 = 0 at encoder {math.degrees(q[2]):.2f} deg, gamma2 = 0 at "
         f"{math.degrees(q[3]):.2f} deg (the controller has no zeroing message: the offset "
         f"is recorded in {path})")
    return 0


def cmd_clear_faults(args) -> int:
    from .drivers.motor_protocol import FaultBit, StateFlag

    cfg = _config(args)
    with open_bed(args, cfg) as bed:
        st = bed.motors.read_status()
        faults = _flag_names(FaultBit, st.faults)
        refuse_latched_faults(faults, "then run cradle clear-faults again")
        before = _flag_names(StateFlag, st.state)
        cleared = [f for f in before if f in ("WATCHDOG_TRIPPED", "STOPPED")]
        if cleared:
            bed.motors.enable()       # clears WATCHDOG_TRIPPED and STOPPED; holds position
            bed.motors.disable()      # brakes on at once
        after = _flag_names(StateFlag, bed.motors.read_status().state)
    d = {"cleared": cleared, "state_before": before, "state_after": after, "faults": []}
    emit(d, args.json, f"cleared: {', '.join(cleared) or 'nothing to clear'}; state now "
                       f"{', '.join(after) or 'DISABLED'}; no faults latched")
    return 0


# ------------------------------------------------------------------ jog
def jog_profile(q0: float, target: float, vmax: float, amax: float, jmax: float):
    """A one-joint ruckig profile from rest at ``q0`` to rest at ``target``."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    otg = Ruckig(1)
    inp = InputParameter(1)
    inp.current_position, inp.current_velocity, inp.current_acceleration = [q0], [0.0], [0.0]
    inp.target_position, inp.target_velocity, inp.target_acceleration = [target], [0.0], [0.0]
    inp.max_velocity, inp.max_acceleration, inp.max_jerk = [vmax], [amax], [jmax]
    traj = Trajectory(1)
    res = otg.calculate(inp, traj)
    if res not in (Result.Working, Result.Finished):
        raise BedRequestError(f"no jog profile: ruckig {res}")
    return traj


def jog_target(joint: int, q: np.ndarray, by: float, limits, homing: dict | None,
               bed=None) -> float:
    """The target of a jog of ``joint`` by ``by`` [rad] from ``q``; refused beyond the
    joint's range: the arms' ``theta_min``..``theta_max`` (:class:`~planner.constraints.
    JointBox`), the rollers only once homed (:func:`read_homing`), one turn at a time and
    within the sheet wound
    (``bed.sheet_wrap`` less the turn that must stay; ``bed`` the configured
    :class:`~planner.params.Bed`, default the nominal one) from the zero. Before, the
    nominal bed's four turns were allowed on a bed configured with two (found by a hostile
    test: a roller jogged 900 degrees from home)."""
    from planner.constraints import JointBox
    from planner.params import Bed

    box = JointBox(limits)
    target = float(q[joint] + by)
    name = JOINT_NAMES[joint]
    if joint < 2:
        if not box.theta_min <= target <= box.theta_max:
            raise BedRequestError(
                f"{name} would go to {math.degrees(target):.6g} deg, outside its range "
                f"{math.degrees(box.theta_min):.0f}..{math.degrees(box.theta_max):.0f} deg")
        return target
    if abs(by) > math.radians(JOG_MAX_ROLLER_DEG):
        raise BedRequestError(f"a roller jog of {math.degrees(by):.6g} deg is more than "
                              f"one turn ({JOG_MAX_ROLLER_DEG:.0f} deg)", hint="jog in steps")
    if homing is None:
        # how much sheet is on an unhomed roller is not known: before, it jogged one turn
        # at a time with no overall limit (found by an audit), so repeated jogs could
        # unwind the sheet off the roller or wind it tight under the patient
        raise BedRequestError(f"{name} is not homed: how much sheet is on the roller is not "
                              "known, so it is not jogged",
                              hint="wind the sheet by hand (four turns on each roller) and "
                                   "run cradle home first (docs/hardware.md, section 4)")
    from planner.constraints import MIN_SHEET_ON_ROLLER

    reach = (bed or Bed()).sheet_wrap - MIN_SHEET_ON_ROLLER
    g = target - homing["roller_offset_rad"][joint - 2]
    if abs(g) > reach:
        raise BedRequestError(f"{name} would be {math.degrees(g):.0f} deg from home, "
                              f"beyond the +-{math.degrees(reach):.0f} deg of sheet")
    return target


def body_moved(start, now) -> tuple[float, float]:
    """How far the patient's centre moved [m] and how much they turned [rad] from the pose
    ``start`` to ``now`` (``(x_c, y_c, phi)``, :func:`runtime.interface.chest_to_centre`)."""
    return (float(math.hypot(now[0] - start[0], now[1] - start[1])),
            float(abs(now[2] - start[2])))


def run_jog(bed, joint: int, by: float, limits, supervisor_cfg, homing,
            say=lambda m: None, bed_params=None, stop=lambda: None,
            mount: tuple[float, float] | None = None) -> dict:
    """Jog ``joint`` by ``by`` [rad] on ``bed`` (a :class:`~runtime.serial_bed.SerialBed`):
    a ruckig profile at :data:`JOG_FRACTION` of the joint's limits, commanded every
    :data:`JOG_TICK_S` with the supervisor's checks each tick (device faults, stale
    encoders, following error, the arms' range) and ``stop()`` (the operator's stop: its
    reason, or None); any of them is a STOP (hold). ``bed_params``: the configured
    :class:`~planner.params.Bed` (:func:`jog_target`). The result: ``{"completed",
    "halt_reason", "q_start_deg", "q_end_deg", "duration_s"`` (the profile's),
    ``"moved_for_s"`` (how long it ran: the whole profile, or to the stop)}``."""
    from planner.constraints import JointBox

    from .interface import chest_to_centre
    from .supervisor import Supervisor

    box = JointBox(limits)
    enc0 = bed.read_encoders()
    if enc0 is None:
        raise BedRequestError(f"no encoder reading: {bed.fault_reason}")
    q0 = enc0.q.copy()
    # the patient, when the tracker sees them: watched so that a jog does not move them
    tr0 = None
    if mount is not None:        # the stream's first record: within a few of its periods
        give_up = bed.now() + JOG_TRACKER_WAIT_S
        while True:
            tr0 = bed.read_tracker()
            fresh = tr0 is not None and bed.now() - tr0.t <= supervisor_cfg.tracker_timeout_s
            if fresh or bed.now() >= give_up or not getattr(bed, "tracker_ok", True):
                break
            bed.wait_until(bed.now() + JOG_TICK_S)
    pose0 = None
    if tr0 is not None and mount is not None \
            and bed.now() - tr0.t <= supervisor_cfg.tracker_timeout_s:
        pose0 = chest_to_centre(tr0, mount)
    moved = (0.0, 0.0)
    if mount is not None and pose0 is None:
        say("no fresh tracker record: the patient is not watched during the jog")
    target = jog_target(joint, q0, by, limits, homing, bed_params)
    f = JOG_FRACTION
    traj = jog_profile(float(q0[joint]), target, f * box.vmax[joint], f * box.amax[joint],
                       f * box.jmax[joint])
    sup = Supervisor(limits, supervisor_cfg)
    say(f"jog {JOINT_NAMES[joint]} by {math.degrees(by):.2f} deg in {traj.duration:.2f} s")
    reason = None
    t0 = bed.now()
    n = int(math.ceil(traj.duration / JOG_TICK_S)) + 1
    q_cmd = q0.copy()
    k = 0
    for k in range(1, n + 1):
        t = min(k * JOG_TICK_S, traj.duration)
        bed.wait_until(t0 + k * JOG_TICK_S)
        pos, vel, _ = traj.at_time(t)
        q_cmd = q0.copy()
        q_cmd[joint] = pos[0]
        v = np.zeros(4)
        v[joint] = vel[0]
        bed.command(q_cmd, v)
        enc = bed.read_encoders()
        now = bed.now()
        c = sup.cfg
        if stop() is not None:
            reason = stop()
        elif bed.faults:
            reason = bed.fault_reason
        elif enc is None or now - enc.t > c.encoder_timeout_s:
            reason = "encoders stale"
        else:
            err = np.abs(q_cmd - enc.q)
            lim = np.array([c.following_error_arm] * 2 + [c.following_error_roller] * 2)
            if np.any(err > lim):
                reason = (f"following error on {JOINT_NAMES[joint]}: "
                          f"{math.degrees(err[joint]):.1f} deg")
            elif box.violated(q=q_cmd, tolerance=c.limit_tolerance):
                reason = "arm command outside the joint range"
            elif pose0 is not None:
                reason, moved = _watch_body(bed, pose0, mount, c.tracker_timeout_s, moved)
        if reason:
            break
    if reason:
        bed.hold()
    else:   # hold the end until the joint is at rest (the watchdog is fed meanwhile)
        end = bed.now() + 1.0
        while bed.now() < end and not bed.faults:
            bed.command(q_cmd, np.zeros(4))
            enc = bed.read_encoders()
            if enc is not None and abs(enc.q[joint] - target) < 1e-3:
                break
            bed.wait_until(bed.now() + JOG_TICK_S)
        reason = bed.fault_reason
    enc = bed.read_encoders()
    q1 = enc.q if enc is not None else q0
    if pose0 is not None and mount is not None and reason is None:
        tr = bed.read_tracker()
        if tr is not None:
            moved = body_moved(pose0, chest_to_centre(tr, mount))
    return {"joint": JOINT_NAMES[joint], "by_deg": math.degrees(by),
            "completed": reason is None, "halt_reason": reason,
            "patient_moved_mm": None if pose0 is None else 1e3 * moved[0],
            "patient_turned_deg": None if pose0 is None else math.degrees(moved[1]),
            "q_start_deg": float(math.degrees(q0[joint])),
            "q_end_deg": float(math.degrees(q1[joint])),
            "target_deg": math.degrees(target), "duration_s": float(traj.duration),
            # what ran: to the stop's tick, or the whole profile (found by a hostile test:
            # a jog cut 0.8 s in by a pulled cable reported the profile's 2.12 s)
            "moved_for_s": float(min(k * JOG_TICK_S, traj.duration))}


def tracker_mount(cfg, b: float | None = None) -> tuple[float, float]:
    """Where the tracker sits on the chest (body frame [m]): the configured mount, else the
    upper chest ``(0, b)`` of the patient's half-depth ``b`` [m] (default: the default
    patient's), as ``cradle status``, the dry run and the jog take it."""
    from planner.params import Patient

    if cfg.tracker.mount:
        return (float(cfg.tracker.mount[0]), float(cfg.tracker.mount[1]))
    return (0.0, Patient().b if b is None else float(b))


def _watch_body(bed, pose0, mount, timeout_s: float, moved) -> tuple[str | None, tuple]:
    """During a jog: the reason to stop (the tracker stale, or the patient moved more than
    :data:`JOG_BODY_MOTION_M` or turned more than :data:`JOG_BODY_TURN_RAD` since the
    jog's start) or None, and how far they have moved (``moved`` if no fresh record)."""
    from .interface import chest_to_centre

    tr = bed.read_tracker()
    if tr is None or bed.now() - tr.t > timeout_s:
        return "tracker stale during the jog (the patient is watched)", moved
    moved = body_moved(pose0, chest_to_centre(tr, mount))
    if moved[0] > JOG_BODY_MOTION_M or moved[1] > JOG_BODY_TURN_RAD:
        return (f"the patient moved {1e3 * moved[0]:.0f} mm and turned "
                f"{math.degrees(moved[1]):.1f} deg during the jog (a jog moves them at most "
                f"{1e3 * JOG_BODY_MOTION_M:.0f} mm and {math.degrees(JOG_BODY_TURN_RAD):.0f} "
                f"deg: move a patient with a planned task, cradle plan)"), moved
    return None, moved


def cmd_jog(args) -> int:
    from planner.params import Limits

    cfg = _config(args)
    limits = Limits.from_toml(args.limits) if getattr(args, "limits", None) else Limits()
    joint = JOINT_NAMES.index(args.joint)
    by = math.radians(args.by_deg)
    say = (lambda m: None) if args.json else progress
    # SIGINT, SIGTERM, SIGHUP and Ctrl-Z are the operator's stop, as for cradle execute:
    # the joint held, exit 5 (before, SIGTERM and SIGHUP killed the jog with the drives
    # enabled, Ctrl-Z suspended it mid-motion holding the ports, found by a hostile test)
    from .drivers.motor_protocol import FaultBit
    from .operator_stop import OperatorStop

    with OperatorStop(say) as operator, open_bed(args, cfg) as bed:
        # refused before anything moves (the controller would refuse ENABLE; found by a
        # hostile test: the jog was not refused up front)
        refuse_latched_faults(_flag_names(FaultBit, bed.motors.read_status().faults))
        homing = read_homing(cfg)
        jog_target(joint, np.asarray(bed.motors.read_encoders().q, float), by, limits,
                   homing, cfg.bed)     # refused before anything moves
        d = run_jog(bed, joint, by, limits, cfg.supervisor, homing, say, cfg.bed,
                    stop=lambda: operator.reason, mount=tracker_mount(cfg))
    state = "done" if d["completed"] else f"STOPPED ({d['halt_reason']})"
    emit(d, args.json, f"jog {d['joint']} by {d['by_deg']:.2f} deg {state}: "
                       f"{d['q_start_deg']:.2f} -> {d['q_end_deg']:.2f} deg "
                       f"(target {d['target_deg']:.2f} deg, {d['duration_s']:.2f} s)")
    return 0 if d["completed"] else 5


# ------------------------------------------------------------------ execute: dry run, confirmation
def plan_summary_text(doc: dict, model=None) -> str:
    """One line about a plan: its task, and the duration and no-slip margin of its replay
    (:func:`runtime.supervisor.verified_figures`: the plan is replayed here, or its verdict
    of this process reused; a plan that fails it raises
    :class:`~runtime.supervisor.PlanRefused`). The file's ``summary`` is not read."""
    from .supervisor import verified_figures

    figures = verified_figures(doc, model)
    task = doc.get("task", {})
    what = " ".join(str(task.get(k)) for k in ("kind", "side") if task.get(k)) or "plan"
    if task.get("angle") is not None:
        what += f" {math.degrees(float(task['angle'])):.0f} deg"
    margin = figures["min_margin_with_fos"]
    return (f"{what}: VALID (replayed), duration {figures['duration_s']:.2f} s"
            + (f", no-slip margin with FoS {margin:.3f} (dimensionless, < 0 slips)"
               if margin is not None else ""))


def confirm(doc: dict, plan_path, args, stdin=None, out=None) -> None:
    """Before the serial bed moves: show the plan's summary and ask ``Proceed? [y/N]`` on a
    TTY; ``--yes`` skips it; no TTY and no ``--yes``: :class:`NotConfirmed` (exit 2)."""
    confirm_text(f"about to move the bed: {plan_path}: {plan_summary_text(doc)}", args, stdin, out)


def confirm_text(what: str, args, stdin=None, out=None) -> None:
    """:func:`confirm` with the line ``what`` shown (``cradle schedule``: the programme)."""
    stdin = stdin or sys.stdin
    out = out or sys.stderr
    if getattr(args, "yes", False):
        return
    isatty = getattr(stdin, "isatty", lambda: False)
    if not isatty():
        raise NotConfirmed("will not move the bed without a confirmation",
                           hint="pass --yes (no terminal to ask on)")
    answer = _answer(stdin, lambda: (print(what, file=out),
                                     print("Proceed? [y/N] ", end="", file=out, flush=True)))
    if answer not in ("y", "yes"):
        raise NotConfirmed("not confirmed: nothing moved")


def _answer(stdin, ask: Callable[[], object] = lambda: None) -> str:
    """The line typed at the question that ``ask()`` shows; Ctrl-C or SIGTERM while it is
    shown or waits is a "no" at once (found by a hostile test: the operator's stop handler
    took the Ctrl-C, printed "stopping the bed" and the question waited on; a "y" typed then
    started the motion). The refusal is in place before the question is shown (a second
    hostile test: a SIGINT sent as soon as ``Proceed?`` appeared reached the operator's stop
    handler in 3 of 5 tries, and a "y" then enabled the drives)."""
    import signal
    import threading

    def refuse(signum, frame):
        raise StoppedBeforeTheMotion(f"{signal.Signals(signum).name} at the question: "
                                     "nothing moved")

    sigs = (signal.SIGINT, signal.SIGTERM)
    main = threading.current_thread() is threading.main_thread()
    previous = {sig: signal.signal(sig, refuse) for sig in sigs} if main else {}
    try:
        ask()
        return stdin.readline().strip().lower()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


def _weight_at_rest(doc: dict, patient, bed_params, meas, state: dict):
    """Where the patient's weight lies and what it leaves of the plan's factor of safety
    (:func:`runtime.weight_check.check_at_rest`, as the executor checks it before its first
    tick), from the tracker's ``meas`` and the joints the bed reported (``state``)."""
    from planner.constraints import limits_vector
    from planner.model.functions import BedModel
    from planner.planfile import plan_objects

    from .slip_observer import cached_observation
    from .tick_model import cached_tick_function
    from .weight_check import check_at_rest

    limits = plan_objects(doc)[2]
    model = BedModel(bed_params)
    p = np.asarray(doc["samples"]["p"], float)
    q = np.radians([state["joints_deg"][name] for name in JOINT_NAMES])
    beta = float(model.solve_beta1(p[0][2], p[0][3], patient))
    return check_at_rest(model, cached_tick_function(bed_params)[0],
                         cached_observation(bed_params), p, patient, limits,
                         np.asarray(doc["sheet"], float), limits_vector(limits), meas, q, beta)


def dry_run(doc: dict, plan_path, args, cfg, patient) -> dict:
    """``cradle execute --dry-run``: the plan replayed and checked (:func:`~runtime.
    supervisor.verify_plan`), the devices read (serial bed) and the plan's start checked
    against where the patient is (:func:`~runtime.supervisor.check_start`); the motors are
    not driven. A refusal raises (exit 4)."""
    from planner.planfile import fingerprint, plan_objects

    from .interface import chest_to_centre
    from .supervisor import check_start

    p_plan, bed_params, _ = plan_objects(doc)
    d: dict = {"plan": str(plan_path), "plan_summary": plan_summary_text(doc),   # replayed
               "verified": True, "motors_driven": False}
    pat = patient[0] if patient else p_plan
    if getattr(args, "tracker", None) or getattr(args, "motors", None) or args.device == "serial":
        with open_bed(args, cfg) as bed:
            state = read_state(bed, cfg)
            s = bed.tracker.point()
            tau = bed.motors.read_sensors().tau     # None from a controller without torques
        mount = tracker_mount(cfg, pat.b)
        meas = chest_to_centre(s, mount)
        check_start(doc, fingerprint(pat, bed_params), meas, cfg.supervisor)
        p0 = np.asarray(doc["samples"]["p"][0], float)
        d.update(bed="serial", controller_faults=state["controller_faults"],
                 joints_deg=state["joints_deg"],
                 start_offset_mm=float(1e3 * np.hypot(*(p0[:2] - meas[:2]))),
                 start_offset_deg=float(math.degrees(abs(p0[2] - meas[2]))))
        refuse_latched_faults(state["controller_faults"])
        q_now = np.radians([state["joints_deg"][name] for name in JOINT_NAMES])
        home = roller_home(cfg)
        from .sheet_on_rollers import require_homed

        # RollersNotHomed: 4, as the run itself would refuse it
        require_homed(home, getattr(args, "rollers_not_homed", False), "plan")
        d["sheet_on_rollers_turns"] = None       # not known: never homed (and allowed)
        if home is not None:        # SheetRunsOut: 4, as the run itself would refuse it
            from planner.model.functions import BedModel

            from .sheet_on_rollers import check_sheet_on_rollers, in_turns

            w = check_sheet_on_rollers(doc, BedModel(bed_params), pat, q_now, home)
            d["sheet_on_rollers_turns"] = in_turns(w)
        from .weight_check import check_mass

        d["mass_measured_kg"] = check_mass(bed_params, meas, q_now, pat, tau)  # MassOffThePlan: 4
        weight = _weight_at_rest(doc, pat, bed_params, meas, state)   # WeightOffThePlan: 4
        d.update(weight_offset_cm=None if weight.offset_m is None else 100 * weight.offset_m,
                 weight_fos=weight.fos)
    else:
        cfg.warn_virtual_despite_ports()
        d["bed"] = "sim"
    d["would"] = (f"execute {Path(plan_path).name} ({d['plan_summary']}) on the "
                  + ("virtual (sim) bed, no device read" if d["bed"] == "sim" else "serial bed"))
    return d


def add_commands(sub) -> None:
    """``status``, ``home``, ``jog``, ``clear-faults``."""
    def serial_args(p):
        p.add_argument("--tracker", help="serial port of the tracker (default: [serial] "
                       "tracker in cradle.toml)")
        p.add_argument("--motors", help="serial port of the motor controller (default: "
                       "[serial] motors in cradle.toml)")
        p.add_argument("--json", action="store_true", help="print the result as JSON")

    p = sub.add_parser("status", help="what the real bed reports: faults, joints, pose",
                       description="Open the bed's serial ports and report the controller's "
                                   "state and latched faults, the joints (and the rollers "
                                   "from home), one tracker record and the patient's pose. "
                                   "Nothing moves.")
    serial_args(p)
    p.set_defaults(func=cmd_status)

    p = sub.add_parser("home", help="record gamma = 0 (sheet wound) for the rollers",
                       description="With the sheet wound four turns on each roller, record "
                                   "the present roller angles as gamma = 0 in homing.json in "
                                   "the log folder (the controller has no zeroing message). "
                                   "Nothing moves.")
    serial_args(p)
    p.set_defaults(func=cmd_home)

    p = sub.add_parser("jog", help="move one joint slowly under the supervisor",
                       description="Move one joint by an angle along a jerk-limited profile "
                                   f"at {JOG_FRACTION:g} of its limits; refused (exit 3) beyond "
                                   "the joint's range; stopped (exit 5) on any fault.")
    serial_args(p)
    p.add_argument("--joint", required=True, choices=JOINT_NAMES,
                   help="theta1, theta2: the arms; gamma1, gamma2: the rollers")
    p.add_argument("--by-deg", required=True, type=number,
                   help="the move [deg], signed (the rollers at most one turn, 360 deg)")
    p.add_argument("--limits", help=LIMITS_HELP)
    p.set_defaults(func=cmd_jog)

    p = sub.add_parser("clear-faults", help="clear the controller's stop and watchdog latches",
                       description="Read the controller's status; clear STOPPED and "
                                   "WATCHDOG_TRIPPED (ENABLE then DISABLE: nothing moves). "
                                   "Latched fault bits are named, exit 3: they are cleared at "
                                   "the controller.")
    serial_args(p)
    p.set_defaults(func=cmd_clear_faults)


# ------------------------------------------------------------------ records
def serial_log_path(cfg, plan_path) -> Path:
    """The per-run log of an execution on the serial bed: a new file in the state folder
    (:func:`state_folder`)."""
    stamp = time.strftime("%Y%m%d-%H%M%S")
    return state_folder(cfg) / f"{Path(plan_path).stem}-{stamp}.jsonl"


def audit(cfg, plan_path, outcome: str, halt_reason: str | None = None,
          log: Path | None = None, folder: Path | None = None, command: str = "execute") -> Path:
    """Append one line to ``audit.jsonl`` in the state folder: who (the login name), which
    command, which plan or schedule (path and SHA-256 of the file), when (ISO time), the
    outcome and the halt reason; ``started`` is the outcome of the line written before the
    drives are enabled (a run killed, or the power lost, leaves that line)."""
    import datetime
    import getpass
    import hashlib

    try:
        sha = hashlib.sha256(Path(plan_path).read_bytes()).hexdigest()
    except OSError:
        sha = None
    rec = {"user": getpass.getuser(), "command": command,
           "time": datetime.datetime.now(datetime.UTC).astimezone().isoformat(
               timespec="seconds"),
           "plan": str(Path(plan_path).resolve()), "plan_sha256": sha, "outcome": outcome,
           "halt_reason": halt_reason,
           # resolved (found by a hostile test: a relative --log could not be found later)
           "log": None if log is None else str(Path(log).resolve())}
    path = (folder or state_folder(cfg)) / "audit.jsonl"
    logger.debug("audit line to %s: %s", path, rec)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with path.open("a") as fh:
            fh.write(json.dumps(rec) + "\n")
            fh.flush()
            os.fsync(fh.fileno())
    except OSError as exc:
        raise DataError(f"cannot append to {path}: {exc}",
                        hint="set log_folder in cradle.toml to a writable folder") from None
    return path
