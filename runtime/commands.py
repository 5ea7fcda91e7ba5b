"""The runtime's ``cradle`` commands: ``execute``, ``emulate``, ``schedule``, ``replay``,
``demo``. :func:`add_commands` adds them to a parser; :mod:`runtime.cli` assembles the
whole command. Errors and exit codes: :mod:`planner.commandline`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
from pathlib import Path

from planner.cli import LIMITS_HELP
from planner.commandline import bounded, emit, progress
from planner.commandline import say as say_line
from planner.errors import CradleError

from .run_result import max_slip_mm, slip_text

logger = logging.getLogger(__name__)

SUMMARY_KEYS = ("final_error_mm", "final_error_deg", "max_slip_mm", "limit_violations",
                "halted", "halt_reason", "ticks", "tick_p50_ms", "tick_p99_ms",
                "realtime_factor", "qp_failures", "qp_failures_by_status",
                "tracker_records_lost", "slip_detected", "slip_detected_at_s", "slip_explained",
                "weight_offset_cm", "weight_fos", "mass_measured_kg", "sheet_on_rollers_turns",
                "mu_estimate", "mu_replanned_with",
                "replans", "replan_notes", "replan_wait_s", "replan_refused", "outcome")


def _turns(w: dict) -> str:
    """``sheet_on_rollers_turns`` in words: the turns on each roller now and the least."""
    return (f"{w['now'][0]:.2f} / {w['now'][1]:.2f} turns now, at least {w['least'][0]:.2f} / "
            f"{w['least'][1]:.2f} over the plan")


def _summary_text(s: dict) -> str:
    state = f"HALTED ({s['halt_reason']})" if s["halted"] else "completed"
    if s.get("outcome") == "replanned":
        state = (f"completed after a slip at t = {s['slip_detected_at_s']:.2f} s (friction "
                 f"estimated mu = {s['mu_estimate']:.3f}): {'; '.join(s['replan_notes'])}")
    # a device that failed: the figures are its last readings, and the controller's own
    # stop was not seen (found by a hostile test: a controller stalled mid-turn read as a
    # plain halt, 16.5 mm "final error" from stale readings, no word of the bed's state)
    reason = str(s.get("halt_reason") or "")
    stale = ""
    if reason.startswith("motors fault") and "unavailable" in reason:
        stale = (" (from the last readings: the controller stopped answering, so its stop was "
                 "not seen; its watchdog holds the joints: cradle status for where the bed is)")
    elif reason.startswith("motors fault"):
        # answering, but refusing (its own stop button, a latched fault): not a silent line
        # (found by following the docs: a refusal read "stopped answering")
        stale = (" (from the last readings: the controller refused the bed's command, its own "
                 "stop or a fault; cradle status for its state and where the bed is)")
    elif reason.startswith("tracker fault"):
        stale = " (the pose from the tracker's last record before its fault)"
    return (f"execution {state}: final error {s['final_error_mm']:.2f} mm and "
            f"{s['final_error_deg']:.2f} deg from the plan's goal{stale}, "
            f"{slip_text(s['max_slip_mm'])}, "
            f"{s['limit_violations']} limit violations, {s['ticks']} control ticks, tick "
            f"computation p50 {s['tick_p50_ms']:.3f} ms / p99 {s['tick_p99_ms']:.3f} ms, "
            f"{s['realtime_factor']:.1f} times real time")


def cmd_execute(args) -> int:
    """SIGINT and SIGTERM during the run are the operator's stop, Ctrl-Z (SIGTSTP) and
    SIGHUP (the terminal closed; unless it is ignored: nohup) too (:mod:`runtime.operator_stop`): a controlled
    stop, exit 5."""
    from .operator_stop import OperatorStop

    with OperatorStop(None if args.json else progress) as operator:
        return _execute(args, operator)


def _execute(args, operator) -> int:
    from planner import planfile
    from planner.errors import CradleError, ParameterError

    args.device = chosen_device(args)
    cfg, patient = _configured_patient(args)
    _require_patient_on_serial(args, patient, "execute")
    doc = planfile.load(args.plan)
    # the plan's limits are the run's (the supervisor's joint box too): any looser than the
    # defaults said here as at planning (found by a hostile test: a plan of ten loosened
    # limits ran without a word, its "0 limit violations" judged against them)
    for line in planfile.plan_objects(doc)[2].less_conservative():
        logger.warning("the plan's limits: %s", line)
    # the bed the plan is checked against: the configured one, and on the serial bed always
    # (the nominal bed when none is configured: that is the geometry the drivers assume);
    # before, without a configured patient, a plan for another bed geometry ran on the
    # serial bed (found by a hostile test)
    bed = cfg.bed if cfg.bed_configured or _serial_requested(args) else None
    if patient is not None or bed is not None:   # refused before any device is opened
        from .supervisor import check_patient

        if patient is not None:
            check_patient(doc, patient[0], bed, patient[1].id if patient[1] is not None else None)
        else:
            check_patient(doc, planfile.plan_objects(doc)[0], bed)
    if _serial_requested(args) and args.scenario:
        # before the dry run too (found by a hostile test: --dry-run said it would execute
        # a command that the run itself then refused)
        raise ParameterError("--scenario", args.scenario, "is for the virtual bed; "
                             "give it to cradle emulate")
    if getattr(args, "dry_run", False):    # devices read, the plan checked; nothing moves
        from .commissioning import dry_run

        d = dry_run(doc, args.plan, args, cfg, patient)
        emit(d, args.json, f"dry run: would {d['would']}" + (
            f"; the patient is {d['start_offset_mm']:.1f} mm and {d['start_offset_deg']:.1f} "
            "deg from the plan's start" if "start_offset_mm" in d else "")
            + (f"; the patient's weight {d['weight_offset_cm']:+.1f} cm along the chest from "
               f"where the plan puts it, which keeps a factor of safety of "
               f"{d['weight_fos']:.2f}" if d.get("weight_fos") is not None else "")
            + (f"; the sheet's tensions weigh the patient at about {d['mass_measured_kg']:.0f} kg"
               if d.get("mass_measured_kg") is not None else "")
            + (f"; the sheet on the rollers {_turns(d['sheet_on_rollers_turns'])}"
               if d.get("sheet_on_rollers_turns") else "")
            + ("; the rollers were never homed (cradle home): the sheet on them is not known"
               if d.get("bed") == "serial" and d.get("sheet_on_rollers_turns") is None else "")
            + "; motors not driven")
        return 0
    log = args.log or _default_log(cfg, args.plan)
    if log is not None:     # refused, or the previous log kept, before anything moves
        log = _prepared_log(log, args.plan)
    if _serial_requested(args):   # the bed on its serial ports (given, else configured)
        from .commissioning import ports

        args.tracker, args.motors = ports(args, cfg)
        from planner.planfile import plan_objects

        from .commissioning import audit, confirm, roller_home, serial_log_path
        from .replan import compile_ahead
        from .sheet_on_rollers import require_homed

        # the rollers' zero (a record that is not one: exit 2 before the question; none:
        # exit 4 unless --rollers-not-homed)
        home = roller_home(cfg)
        require_homed(home, getattr(args, "rollers_not_homed", False), "plan")
        compile_ahead(plan_objects(doc)[1], None if args.json else progress)  # before asking
        _refuse_if_stopped(operator)     # a stop asked for meanwhile: no question, no motion
        confirm(doc, args.plan, args)    # the real bed moves only when confirmed
        _refuse_if_stopped(operator)
        log = log or _prepared_log(serial_log_path(cfg, args.plan), args.plan)  # always one
        # before the drives are enabled (found by a hostile test: a run killed with kill -9,
        # or the power lost, left no trace in the audit of a run that had moved the bed)
        audit(cfg, args.plan, "started", None, log)
        logger.debug("serial execution of %s on %s / %s, log %s", args.plan, args.tracker,
                   args.motors, log)
        try:
            result = _run_serial(doc, args, operator, log, patient, cfg, home)
        except CradleError as exc:
            audit(cfg, args.plan, "refused" if exc.exit_code == 4 else "error",
                  exc.one_line(), log)
            raise
        s = {k: result.summary[k] for k in SUMMARY_KEYS}
        audit(cfg, args.plan, "halted" if s["halted"] else "completed", s["halt_reason"], log)
        emit(s, args.json, _summary_text(s))
        return 5 if s["halted"] else 0
    if args.device != "sim":
        raise ParameterError("--device", args.device, "must be sim or serial")
    cfg.warn_virtual_despite_ports()
    return _execute_virtual(doc, args, operator, log, patient, cfg)


def _refuse_if_stopped(operator) -> None:
    """Before the serial bed's drives are enabled: an operator's stop already asked for (a
    signal before the question, or in the moment before its own refusal was in place) is a
    "no" (exit 130, nothing moved); before, the question was asked anyway and a "y" enabled
    the drives for the stop's few ticks (found by a hostile test)."""
    from .commissioning import StoppedBeforeTheMotion

    if operator is not None and operator.reason is not None:
        raise StoppedBeforeTheMotion(f"{operator.reason} before the motion: nothing moved")


def _run_serial(doc, args, operator, log, patient, cfg, home=None):
    from .serial_bed import execute_on_serial

    return execute_on_serial(doc, args.tracker, args.motors,
                             args.mode, log, None if args.json else progress,
                             tick_hook=operator.tick_hook,
                             patient=patient[0] if patient else None,
                             supervisor=cfg.supervisor, tracker_mount=cfg.tracker.mount,
                             roller_home=home,
                             calibration=cfg.tracker.calibration,
                             full_scale_in=cfg.tracker.full_scale_in,
                             tracker_latency_s=cfg.tracker.latency_s,
                             **cfg.serial.bed_kwargs())


def _execute_virtual(doc, args, operator, log, patient, cfg) -> int:
    from .sim.scenario import Scenario
    from .virtual_run import execute_on_virtual_bed

    scenario = Scenario.from_toml(args.scenario) if args.scenario else Scenario()
    result = execute_on_virtual_bed(doc, scenario, args.mode, log,
                                    None if args.json else progress,
                                    tick_hook=operator.tick_hook,
                                    patient=patient[0] if patient else None,
                                    supervisor=cfg.supervisor)
    s = {k: result.summary[k] for k in SUMMARY_KEYS}
    emit(s, args.json, _summary_text(s))
    return 5 if s["halted"] else 0


class PatientNotGiven(CradleError):
    """The serial bed was asked to move a patient it was not told of (exit 2)."""

    exit_code = 2

    def __init__(self, command: str):
        self.command = command
        super().__init__(
            f"cradle {command} on the serial bed needs to know who is on it: no patient "
            "given and none configured",
            hint="give the patient's file with --patient FILE, or name it in cradle.toml "
                 "(patient = \"FILE\")")


def _configured_patient(args):
    """The bed's configuration (``cradle --config``, :meth:`runtime.config.BedConfig.load`)
    and the patient on the bed: ``--patient``, else the configured current patient, as
    ``(Patient, identity or None)``; None when neither is given. A ``--patient`` whose id
    differs from the configured current patient's is taken, with a warning naming both
    (found by a hostile test: a plan refused for the configured patient ran, without a
    word, once another patient's file was given)."""
    from planner.patient_profile import load_patient

    from .config import BedConfig

    cfg = BedConfig.load(getattr(args, "config", None))
    for line in cfg.supervisor.less_conservative():
        logger.warning(line)
    given = getattr(args, "patient", None)
    path = given or cfg.patient
    patient = load_patient(path) if path else None
    if given and cfg.patient is not None and patient is not None:
        try:
            configured = load_patient(cfg.patient)
        except CradleError as exc:      # not in the way of the patient given
            logger.warning("the configured current patient %s cannot be read (%s): the run is "
                           "checked against --patient %s", cfg.patient, exc.one_line(), given)
            return cfg, patient
        ids = (patient[1].id if patient[1] else None, configured[1].id if configured[1] else None)
        if ids[0] != ids[1] or patient[0] != configured[0]:
            logger.warning(
                "--patient %s (%s) is not the configured current patient, %s (%s): the run is "
                "checked against --patient", given, ids[0] or "no id", cfg.patient,
                ids[1] or "no id")
    return cfg, patient


def _require_patient_on_serial(args, patient, command: str) -> None:
    """Refuse (:class:`PatientNotGiven`) a serial-bed command given no patient: the plan
    would otherwise be checked against the patient it was made for, itself (found by a
    hostile test: a plan for a patient of mu 0.5 ran on an emulated patient of mu 0.2, the
    dry run saying it kept a factor of safety of 1.5; the sheet slid 64 mm)."""
    if patient is None and _serial_requested(args):
        raise PatientNotGiven(command)


def _logged_friction(path, records):
    """``cradle plan --from-log``: the friction interval the run's own records give
    (:func:`runtime.calibrate_mu.friction_interval`: a detected onset bounds mu from above),
    None where they give none (a log the calibration cannot read is refused by the plan's
    own checks of it)."""
    from .calibrate_mu import friction_interval

    try:
        return friction_interval([(path, records)])
    except CradleError:
        return None


def noting_the_configured_patient(func):
    """``func`` (``cradle check``, ``cradle show``) saying, as a warning, when the plan is
    not for the configured current patient or bed (:func:`runtime.supervisor.plan_differences`):
    their verdict is for the plan's own patient, and ``cradle execute`` would refuse it.
    Found by a hostile test: with cradle.toml's patient of mu 0.2, a plan for mu 0.5 was
    checked "VALID" and drawn, its margins those of mu 0.5, without a word."""
    def noted(args):
        from planner import planfile
        from planner.patient_profile import load_patient

        from .config import BedConfig
        from .supervisor import plan_differences

        try:
            cfg = BedConfig.load(getattr(args, "config", None))
            if cfg.patient is not None or cfg.bed_configured:
                doc = planfile.load(args.plan)
                patient, identity = (load_patient(cfg.patient) if cfg.patient is not None
                                     else (planfile.plan_objects(doc)[0], None))
                diff = plan_differences(doc, patient, cfg.bed if cfg.bed_configured else None,
                                        identity.id if identity is not None else None)
                if diff:
                    logger.warning("%s is not for the configured current patient and bed "
                                   "(%s): the verdict is for the plan's own; cradle execute "
                                   "refuses it", args.plan, "; ".join(diff))
        except CradleError:
            pass       # the command itself reports what is wrong with its inputs
        return func(args)
    return noted


BED_AT_REST_DEG = 0.2
"""``cradle plan --from-bed``: the largest joint motion between two encoder readings
:data:`BED_AT_REST_WAIT_S` apart at which the bed counts as at rest [deg]."""
BED_AT_REST_WAIT_S = 0.1


def read_bed_at_rest(args, cfg, b: float) -> dict:
    """What the serial bed measures now, for ``cradle plan --from-bed``: the pose of the
    patient's centre ``(x_c, y_c, phi)`` [m, m, rad] from a fresh tracker record and the
    mount (the configured one, else the upper chest of the patient's half-depth ``b`` [m]:
    :func:`runtime.commissioning.tracker_mount`), the joints [rad] from the encoders; the drives are not
    enabled. Refused (:class:`runtime.bed_faults.BedRequestError`, exit 3) when a joint
    moves more than :data:`BED_AT_REST_DEG` in :data:`BED_AT_REST_WAIT_S` (the bed is being
    driven) or the tracker gives no record."""
    import time

    import numpy as np

    from .bed_faults import BedRequestError
    from .commissioning import open_bed, tracker_mount
    from .interface import chest_to_centre

    with open_bed(args, cfg) as bed:
        q0 = np.asarray(bed.motors.read_encoders().q, float)
        try:
            s = bed.tracker.point()
        except CradleError as exc:
            raise BedRequestError(f"the tracker gives no record ({exc.message}): where the "
                                  "patient lies is not known", hint="check the tracker; "
                                  "cradle status") from None
        time.sleep(BED_AT_REST_WAIT_S)
        q1 = np.asarray(bed.motors.read_encoders().q, float)
    moved = float(np.degrees(np.max(np.abs(q1 - q0))))
    if moved > BED_AT_REST_DEG:
        raise BedRequestError(f"the bed is moving (a joint turned {moved:.2f} deg in "
                              f"{BED_AT_REST_WAIT_S:g} s): a plan starts from the bed at rest",
                              hint="wait until it stops; cradle status")
    pose = chest_to_centre(s, tracker_mount(cfg, b))
    return {"pose": [float(v) for v in pose], "q": q1.tolist(),
            "where": f"the bed as measured at {time.strftime('%H:%M:%S')}"}


def with_bed_config(func):
    """``func`` (``cradle plan``) taking the configured current patient and the configured
    bed geometry (:mod:`runtime.config`) when ``--patient`` / ``--bed`` are not given, and
    the records of ``--from-log`` (:func:`runtime.recorder.read_log`)."""
    def planned(args):
        from .config import BedConfig

        cfg = BedConfig.load(getattr(args, "config", None))
        if args.patient is None and cfg.patient is not None:
            args.patient = str(cfg.patient)
        if args.bed is None and cfg.bed_configured:
            args.bed_params = cfg.bed
        if getattr(args, "from_log", None):
            from .recorder import read_log

            # as an execution's log, tick by tick (found by a hostile test: two runs'
            # logs concatenated planned from the second run's joints with the first run's
            # patient, VALID; a string as the last time was an internal error)
            args.from_log_records = read_log(args.from_log, ticks=True)
            args.from_log_friction = _logged_friction(args.from_log, args.from_log_records)
        if getattr(args, "from_bed", False):
            if args.patient is None:      # the start is this patient's, on this bed
                raise PatientNotGiven("plan --from-bed")
            from planner.patient_profile import load_patient

            args.from_bed_state = read_bed_at_rest(args, cfg, load_patient(args.patient)[0].b)
        elif getattr(args, "tracker", None) or getattr(args, "motors", None):
            from planner.errors import ParameterError

            raise ParameterError("--tracker" if args.tracker else "--motors",
                                 args.tracker or args.motors, "is read by cradle plan only "
                                 "with --from-bed")
        return func(args)

    return planned


def _prepared_log(path, plan_path, option: str = "--log") -> Path:
    """``path`` checked for a new run log (:func:`runtime.recorder.prepare_log`): not the
    plan, nor a device, nor another file; a previous run's log there moved aside, in one
    line on stderr. ``option``: the command-line option that names it, in a refusal."""
    from .recorder import prepare_log

    return prepare_log(path, plan_path, say_line, option)


def _default_log(cfg, plan_path) -> Path | None:
    """A per-run log in the configured log folder (None without one)."""
    if cfg.log_folder is None:
        return None
    import time

    stamp = time.strftime("%Y%m%d-%H%M%S")
    return cfg.log_folder / f"{Path(plan_path).stem}-{stamp}.jsonl"


def cmd_emulate(args) -> int:
    from .emulate import serve

    return serve(args.scenario, args.plan)


def _demo_folder(name: str) -> Path:
    """The demo's output folder, made, and its outputs checked before the planning (found by
    a hostile test: an empty name wrote into the current folder, a folder that cannot be
    made failed only after the plan, and a ``plan.json`` there that is not a plan was
    replaced by the demo's plan)."""
    from planner import planfile
    from planner.errors import DataError, ParameterError
    from planner.files import output_path

    if not str(name).strip():
        raise ParameterError("--output-dir", name, "is empty: give a folder (or leave it out "
                             "for demo-output)")
    out = Path(name)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise DataError(f"cannot make the demo's folder {name}: {exc.strerror or exc}",
                        hint="choose a writable --output-dir") from None
    for file in ("plan.json", "plan.png", "execution.png"):
        output_path(out / file, "the demo's output")
    planfile.replaceable(out / "plan.json", "--output-dir")
    return out


def cmd_demo(args) -> int:
    from planner import planfile
    from planner.planning import Planner
    from planner.show import plan_figure
    from planner.tasks import Task

    from .plots import execution_figure
    from .sim.scenario import Scenario
    from .virtual_run import execute_on_virtual_bed

    out = _demo_folder(args.output_dir)
    log = _prepared_log(out / "run.jsonl", None, "--output-dir")   # a previous demo's log kept
    say = (lambda m: None) if args.json else say_line
    say("cradle demo: plan a 30-degree left turn for the default patient (75 kg, a = 0.18 m, "
        "b = 0.11 m, mu = 0.2, FoS 1.5), then execute it on the virtual bed")
    planner = Planner(progress=None if args.json else progress)
    result = planner.plan(Task("turn", "left", math.radians(30.0)))
    s = result.summary
    plan_path = planfile.save(result.doc, out / "plan.json")
    say(f"plan: {'VALID' if s['valid'] else 'INVALID'}, duration {s['duration_s']:.2f} s, no-slip "
        f"margin with FoS >= {s['min_margin_with_fos']:.3f} (dimensionless, < 0 slips); saved to "
        f"{plan_path}")
    scenario = Scenario.demo()
    say("virtual bed: the true patient is 10 % larger and its friction 10 % lower than planned; "
        "tracker noise 0.5 mm / 0.1 deg, 20 ms latency; the patient is pushed mid-turn "
        "(a 6 N m pulse from t = 3 s to 4 s)")
    doc = planfile.load(plan_path)
    # Ctrl-C (or SIGTERM, SIGHUP, Ctrl-Z) during the run is the operator's stop, as in
    # cradle execute: a controlled stop, the figures of the run so far, exit 5
    from .operator_stop import OperatorStop

    with OperatorStop(None if args.json else progress) as operator:
        run = execute_on_virtual_bed(doc, scenario, "qp", log,
                                     None if args.json else progress,
                                     tick_hook=operator.tick_hook)
    summary = {k: run.summary[k] for k in SUMMARY_KEYS}
    plan_figure(doc, out / "plan.png")
    execution_figure(run.log, run.summary, out / "execution.png",
                     title="30-degree left turn on the virtual bed:")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_summary_text(summary))
        print(f"pictures: {out / 'plan.png'}, {out / 'execution.png'}; per-tick log: {log}")
    return 5 if summary["halted"] else 0


def cmd_calibrate_mu(args) -> int:
    from .calibrate_mu import MU_LOWEST, friction_interval
    from .recorder import read_log

    result = friction_interval([(path, read_log(path, ticks=True)) for path in args.logs]).to_dict()
    n_out = len(result["unexplained_onsets"])
    if result["mu_high"] is not None:
        hi = f"mu <= {result['mu_high']:.3f} (slip onsets)"
    elif n_out:
        slips = "slip" if n_out == 1 else f"{n_out} slips"
        hi = (f"no upper bound (the {slips} in these runs not explained by the model's "
              f"tensions, not counted)")
    else:
        hi = "no upper bound (no slip in these runs)"
    lo = (f"mu >= {result['mu_low']:.3f} (states held)" if result["bounded_below"] else
          f"no lower bound (no state held needed more than the lowest plausible friction, "
          f"{MU_LOWEST:g}: runs too short or too gentle)")
    who = ("this patient" if result["patient_id"] is None
           else f"patient {result['patient_id']}")
    text = (f"friction of {who} from {result['runs']} run(s): {lo}, {hi}"
            + ("" if result["mu_estimate"] is None else f"; estimate mu = {result['mu_estimate']:.3f}")
            + f" (mu: the sheet's friction coefficient, dimensionless; each bound widened by "
              f"{100 * result['tolerance']:g} % for the measurement)")
    emit(result, args.json, text)
    return 0


def cmd_replay(args) -> int:
    import numpy as np

    from .plots import execution_figure
    from .recorder import read_log

    first = read_log(args.log)
    if first and "programme" in first[0]:     # a schedule's event log: its timeline
        from .schedule_plot import schedule_figure, schedule_timeline

        tl = schedule_timeline(first)
        out = schedule_figure(first, args.output, title=f"{args.log}:", timeline=tl)
        steps = sum(1 for r in first if "step" in r and "position" in r)
        print(f"wrote {out} (a programme's {steps} steps over {tl['start_h']:.2f} to "
              f"{tl['end_h']:.2f} h: {tl['ended']})")
        return 0
    log = read_log(args.log, ticks=True)
    # the recorder writes a true margin it could not compute (NaN) as null: drawn as a gap
    log = [{**r, "margin_true": math.nan} if "margin_true" in r and r["margin_true"] is None
           else r for r in log]
    last = log[-1]
    end = np.asarray(last.get("p_true") or last["p_meas"] or last["p_ref"], float)
    ref = np.asarray(last["p_ref"], float)
    # the run's end is its last record's (found by a hostile test: a slip re-planned and
    # completed was titled "HALTED: slip detected", from a record before the re-plan)
    reason = last.get("halt_reason") or None
    # a log whose last record is not the run's last was cut (found by a hostile test: a run
    # killed mid-turn, kill -9, was titled "completed"); logs of before the flag read as
    # before
    run = log[0].get("run")
    if isinstance(run, dict) and run.get("end_flagged") is True and not last.get("run_ended"):
        reason = (f"the log ends at {last['t']:.2f} s without the run's end (the process "
                  "was killed, or the power lost?)")
    replans = sum(1 for r in log if r.get("replan"))
    summary = {"halted": reason is not None, "halt_reason": reason,
               "final_error_mm": float(1e3 * np.hypot(*(end[:2] - ref[:2]))),
               "final_error_deg": float(np.degrees(abs(end[2] - ref[2]))),
               "max_slip_mm": max_slip_mm(log)}
    replanned = f" after {replans} re-plan{'s' if replans > 1 else ''}" if replans else ""
    out = execution_figure(log, summary, args.output, title=f"replay of {args.log}:",
                           ended=replanned)
    print(f"wrote {out} ({len(log)} control ticks over {log[-1]['t']:.2f} s"
          + (f", halted{replanned}: {reason}" if reason else
             f", completed{replanned}" if replanned else "") + ")")
    return 0


def chosen_device(args) -> str:
    """The bed a command runs on: ``--device`` as given, else ``serial`` where a port is
    given (``--tracker``/``--motors``), else ``sim``. ``--device sim`` with a port is
    refused (:class:`~planner.errors.ParameterError`): found by a hostile test, it ran on
    the serial bed and then asked for the other port."""
    from planner.errors import ParameterError

    ports = [f"--{name}" for name in ("tracker", "motors") if getattr(args, name, None)]
    if args.device == "sim" and ports:
        what = " and ".join(ports) + (" are ports" if len(ports) > 1 else " is a port")
        raise ParameterError("--device", "sim", f"runs the virtual bed, but {what} of the "
                             "serial bed: leave the port out, or use --device serial")
    return args.device or ("serial" if ports else "sim")


def _serial_requested(args) -> bool:
    """Whether the command runs on the serial bed: ``--device serial``, or a port given."""
    return bool(getattr(args, "tracker", None) or getattr(args, "motors", None)
                or args.device == "serial")


def cmd_schedule(args) -> int:
    """SIGINT and SIGTERM are the operator's stop, SIGHUP too unless ignored
    (:mod:`runtime.operator_stop`): a
    motion under way ends in its controlled stop, a dwell ends at once; the reason in the
    report and the log, exit 5. On the serial bed (``--tracker``/``--motors``, else the
    configured ports): real time, the programme confirmed before anything moves (``--yes``
    skips it), the plans, runs and the schedule's log in a new folder of the state folder
    by default, and one audit line."""
    from planner.errors import CradleError, ParameterError
    from planner.params import Limits
    from planner.planning import Planner

    from .operator_stop import OperatorStop
    from .schedule import Schedule, ScheduleRunner, SerialSession
    from .sim.scenario import Scenario

    args.device = chosen_device(args)
    cfg, configured = _configured_patient(args)
    _require_patient_on_serial(args, configured, "schedule")
    schedule = Schedule.from_toml(args.schedule)
    if args.log_dir is not None:
        _check_schedule_log_dir(args.log_dir, args.schedule)
    patient, identity = configured if configured else (None, None)
    limits = Limits.from_toml(args.limits) if args.limits else Limits()
    for line in limits.less_conservative():
        logging.getLogger(__name__).warning(line)
    say = None if args.json else progress
    session = None
    log_dir = args.log_dir
    resume = _resume_point(args, schedule, patient, cfg,    # exit 2 before the question
                           identity.id if identity is not None else None)
    if _serial_requested(args):
        from .commissioning import audit, confirm_text, ports, state_folder

        tracker, motors = ports(args, cfg)
        if args.scenario:
            raise ParameterError("--scenario", args.scenario, "is for the virtual bed; "
                                 "give it to cradle emulate")
        if args.time_scale is not None and args.time_scale != 1.0:
            raise ParameterError("--time-scale", args.time_scale, "the serial bed runs in real "
                                 "time: leave it out")
        from .commissioning import roller_home
        from .sheet_on_rollers import require_homed

        home = roller_home(cfg)     # a record that is not one: exit 2 before the question
        require_homed(home, getattr(args, "rollers_not_homed", False), "programme")   # none: exit 4
        confirm_text(f"about to {'resume' if resume else 'run'} the schedule {args.schedule} "
                     f"on the serial bed: {schedule_summary_text(schedule)}"
                     + (_resume_text(resume, schedule) if resume else ""), args)
        import time

        log_dir = log_dir or (state_folder(cfg) / f"{Path(args.schedule).stem}-"
                                                  f"{time.strftime('%Y%m%d-%H%M%S')}")
        from planner.params import Patient

        session = SerialSession(tracker, motors, cfg.tracker.mount or (0.0, (patient or Patient()).b),
                                supervisor=cfg.supervisor, progress=say,
                                roller_home=home,
                                calibration=cfg.tracker.calibration,
                                full_scale_in=cfg.tracker.full_scale_in,
                                tracker_latency_s=cfg.tracker.latency_s, **cfg.serial.bed_kwargs())
        time_scale = 1.0
    else:
        if args.device != "sim":
            raise ParameterError("--device", args.device, "must be sim or serial")
        cfg.warn_virtual_despite_ports()
        log_dir = log_dir or (cfg.log_folder / "schedule" if cfg.log_folder else "schedule-logs")
        time_scale = 600.0 if args.time_scale is None else args.time_scale
    if args.log_dir is None:      # the default folder too (a given one was checked first)
        _check_schedule_log_dir(str(log_dir), args.schedule)
    scenario = Scenario.from_toml(args.scenario) if args.scenario else Scenario()
    planner = Planner(cfg.bed if cfg.bed_configured else None, progress=say)
    if session is not None:        # before anything moves (a killed programme leaves it)
        audit(cfg, args.schedule, "started", None, Path(log_dir) / "schedule.jsonl",
              command="schedule")
    with OperatorStop(say) as operator:
        runner = ScheduleRunner(schedule, patient, limits, scenario, time_scale, log_dir,
                                planner=planner, progress=say, tick_hook=operator.tick_hook,
                                session=session,
                                patient_id=identity.id if identity is not None else None,
                                resume=resume)
        operator.on_stop = runner.request_stop
        try:
            report = runner.run()
        except CradleError as exc:
            if session is not None:
                audit(cfg, args.schedule, "error", exc.one_line(), Path(log_dir) / "schedule.jsonl",
                      command="schedule")
            raise
    d = report.to_dict()
    d["log_dir"] = str(log_dir)
    outcome = ("stopped" if d["stopped"] else "halted" if d["halted"] else "completed")
    if session is not None:
        audit(cfg, args.schedule, outcome, d["stop_reason"] or d["halt_reason"],
              Path(log_dir) / "schedule.jsonl", command="schedule")
    emit(d, args.json, schedule_text(d))
    return 5 if d["halted"] or d["stop_reason"] else 0


def _resume_point(args, schedule, patient, cfg, patient_id=None):
    """``--resume DIR``: where the interrupted programme goes on
    (:func:`runtime.schedule_resume.resume_point`, a refusal exit 2), said on stderr; None
    without it."""
    if not getattr(args, "resume", None):
        return None
    import time

    from planner import planfile
    from planner.params import Bed, Patient

    from .schedule_resume import resume_point

    bed = cfg.bed if cfg.bed_configured else Bed()
    point = resume_point(args.resume, schedule, planfile.fingerprint(patient or Patient(), bed),
                         "serial" if _serial_requested(args) else "sim", time.time(),
                         patient_id)
    if not args.json:
        progress(f"the programme of {point.log} goes on{_resume_text(point, schedule)}")
    return point


def _resume_text(point, schedule) -> str:
    """``: at step 5 (left 30 deg) at 2.20 h of the programme, 12 min of its 30 min left``
    (its timetable's due end; the step may begin up to a minute early)."""
    from .schedule import duration_text, step_label

    step = schedule.steps[point.step % len(schedule.steps)]
    left = min(point.due_s + step.dwell - point.elapsed_s, step.dwell)
    missed = point.steps_missed
    return (f": at step {point.step + 1} ({step_label(step)}) at "
            f"{point.elapsed_s / 3600:.2f} h of the programme, {duration_text(left)} of its "
            f"{step.dwell / 60:.0f} min left"
            + (f"; {missed} step{'s' if missed > 1 else ''} of the timetable passed while it "
               "was interrupted (the patient stayed where they were)" if missed else ""))


def _check_schedule_log_dir(log_dir: str, programme: str) -> None:
    """Refuse an empty ``--log-dir`` (it fell back to the default folder silently), a folder
    that cannot be written (the folder or, not there yet, the nearest folder above it), and
    a folder in which the programme file itself bears a name the schedule writes (given as
    ``schedule.jsonl`` in it, it was replaced by the event log)."""
    import os

    from planner.errors import ParameterError
    from planner.files import folder_refusing_files

    from .schedule import earlier_outputs

    if not str(log_dir).strip():
        raise ParameterError("--log-dir", log_dir, "is empty: give a folder (or leave it out "
                             "for the default)")
    folder = Path(log_dir)
    refused = folder_refusing_files(folder)
    if refused is not None and refused[1] is not None:
        # (found by a hostile test: a read-only folder was found only when the first plan
        # was saved, and refused as a programme that cannot be planned)
        raise ParameterError("--log-dir", log_dir, f"cannot be written (the folder "
                             f"{refused[0]} takes no new file): choose a writable folder")
    if folder.is_dir():
        for p in earlier_outputs(folder):
            try:
                same = os.path.samefile(p, programme)
            except OSError:
                same = False
            if same:
                raise ParameterError("--log-dir", log_dir, f"holds the programme file itself "
                                     f"as {p.name}, a name the schedule writes its logs under: "
                                     "keep the programme in another folder")


def schedule_text(d: dict) -> str:
    """``cradle schedule``'s report (:meth:`~runtime.schedule.ScheduleReport.to_dict` and
    ``log_dir``) in words."""
    state = (f"stopped: {d['stop_reason'] or d['halt_reason'] or 'on request'}" if d["stopped"] else
             f"HALTED: {d['halt_reason']}" if d["halted"] else "completed")
    slip = ("max slip not measured on the real bed" if d["max_slip_mm"] is None
            else f"max slip {d['max_slip_mm']:.3f} mm")
    missed = d.get("steps_missed") or 0
    resumed = (f" (resumed at step {d['resumed_at_step']}"
               + (f"; {missed} step{'s' if missed > 1 else ''} of the timetable passed while it "
                  "was interrupted" if missed else "") + ")" if d.get("resumed_at_step") else "")
    return (f"schedule {state}{resumed}"
            f" after {d['bed_time_h']:.2f} h of bed time on the {d['bed']} bed: {d['turns_done']} "
            f"of {d['turns_due']} turns done ({d['overdue']} overdue), {d['recenterings']} "
            f"re-centrings, {slip}, {d['limit_violations']} limit violations, "
            f"{d['log_lines']} log lines in {d['log_dir']}")


def schedule_summary_text(schedule) -> str:
    """One line about a programme: its steps and how long it repeats."""
    steps = ", ".join(f"{st.position}" + (f" {math.degrees(st.angle):.0f} deg" if st.position != "supine"
                                          else "") + f" for {st.dwell / 60:.0f} min"
                      for st in schedule.steps)
    return f"{len(schedule.steps)} step(s) ({steps}) repeated for {schedule.duration / 3600:g} h"


PATIENT_HELP = ("the patient on the bed: a patient profile or SI patient file (default: the "
                "configured current patient); a plan made for another patient or bed is "
                "refused, exit 4, naming what differs")


def device_args(p) -> None:
    """The options that choose the bed: ``--device``, ``--tracker``, ``--motors``,
    ``--scenario`` (``--bed sim|serial``: the former name of ``--device``, hidden; ``--bed``
    is the bed's geometry file in ``cradle plan``)."""
    p.add_argument("--device", choices=["sim", "serial"],     # chosen_device
                   help="which bed: sim (the virtual bed, the default) or serial (the real "
                        "bed, or cradle emulate; implied by --tracker/--motors)")
    p.add_argument("--bed", dest="device", choices=["sim", "serial"], default=argparse.SUPPRESS,
                   help=argparse.SUPPRESS)
    add_port_options(p)
    p.add_argument("--scenario", help="virtual-bed scenario TOML (mismatch, noise, disturbances)")


def add_port_options(p) -> None:
    """``--tracker`` and ``--motors``, the serial bed's ports, on the parser ``p`` (every
    command that reads the serial bed, ``cradle plan --from-bed`` among them)."""
    p.add_argument("--tracker", help="serial port of the tracker (default: [serial] tracker "
                   "in cradle.toml)")
    p.add_argument("--motors", help="serial port of the motor controller (default: [serial] "
                   "motors in cradle.toml)")


def not_homed_arg(p) -> None:
    """``--rollers-not-homed``: the serial bed moves although its rollers were never homed
    (:func:`runtime.sheet_on_rollers.require_homed`)."""
    from .sheet_on_rollers import NOT_HOMED_OPTION

    p.add_argument(NOT_HOMED_OPTION, action="store_true",
                   help="move the serial bed although its rollers were never homed (cradle "
                        "home): the sheet left on them is then not checked (default: refused, "
                        "exit 4)")


def add_commands(sub) -> None:
    """Add the runtime's commands to the sub-parser action ``sub``."""
    p = sub.add_parser("execute", help="execute a plan on the bed (virtual, or serial)",
                       description="Replay the plan through the forward model (refused, exit "
                                   "4, if anything fails, whatever its flags say), then track "
                                   "it with the OSQP correction each tick under the safety "
                                   "supervisor. SIGINT or SIGTERM is the operator's stop: a "
                                   "controlled stop to a hold; so are Ctrl-Z (SIGTSTP: the "
                                   "bed stops, the program is not suspended) and SIGHUP (its "
                                   "terminal closed) unless started under nohup. Exit 0 when it completes, 5 "
                                   "when it ended in a controlled stop, 4 if the plan was "
                                   "refused.")
    p.add_argument("plan", help="plan file")
    device_args(p)
    p.add_argument("--mode", choices=["qp", "open", "thesis"], default="qp",
                   help="qp: this closed loop; open: the plan fed forward; thesis: inverse Jacobian")
    p.add_argument("--log", help="per-tick JSON-lines log to write (default: a new file in "
                   "the configured log_folder; on the serial bed always one, in the state folder)")
    p.add_argument("--patient", help=PATIENT_HELP)
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--dry-run", action="store_true", help="read the devices, verify the "
                   "plan and check it against where the patient is; drive no motor (exit 0 "
                   "with what would happen)")
    p.add_argument("--yes", action="store_true", help="move the serial bed without asking "
                   "'Proceed? [y/N]' (needed when there is no terminal)")
    not_homed_arg(p)
    p.set_defaults(func=cmd_execute)

    p = sub.add_parser("emulate", help="serve the virtual bed on two serial ports",
                       description="Run the virtual bed in real time behind the tracker's "
                                   "and the motor controller's serial protocols on two "
                                   "pseudo-terminals; print 'tracker=PATH motors=PATH' first, "
                                   "serve until SIGINT or SIGTERM (SIGUSR1 pulls the tracker "
                                   "cable, SIGUSR2 silences the controller). SIGINT and "
                                   "SIGTERM are the operator's stop: the emulated controller "
                                   "stops the motors within their limits and holds (STOPPED), "
                                   "the ports are served until they are at rest, the reason "
                                   "and the stop are in the final JSON line; exit 5 if the "
                                   "motors were moving, 0 if they were at rest.")
    p.add_argument("--scenario", help="virtual-bed scenario TOML (mismatch, noise, disturbances)")
    p.add_argument("--plan", help="plan file: the patient hangs at its start (default: the "
                                  "default turn's start)")
    p.set_defaults(func=cmd_emulate)

    p = sub.add_parser("schedule", help="run a repeating turning programme (virtual, or serial)",
                       description="Plan and execute a repeating programme of positions and "
                                   "dwell times (thesis 3.1.2 C), watching the patient during "
                                   "each dwell. SIGINT or SIGTERM are the operator's stop "
                                   "(Ctrl-Z and SIGHUP too, SIGHUP unless under nohup): "
                                   "the motion under way "
                                   "ends in its controlled stop, exit 5. "
                                   "On the serial bed the programme runs in real time, is "
                                   "confirmed before anything moves and keeps its logs and "
                                   "an audit line by default.")
    p.add_argument("schedule", help="schedule TOML: duration_h, [[step]] position, angle_deg, dwell_min")
    device_args(p)
    p.add_argument("--time-scale", type=bounded(0.0, 1e6, lo_open=True), default=None,
                   help="bed time runs this many times faster than the wall clock [-] "
                        "(virtual bed only; default 600)")
    p.add_argument("--patient", help="the patient on the bed, planned for: a patient profile "
                   "or SI patient file (default: the configured current patient, else the "
                   "nominal patient)")
    p.add_argument("--limits", help=LIMITS_HELP)
    p.add_argument("--log-dir", help="folder for the plans and logs (default: schedule-logs, "
                   "or schedule in the configured log_folder; on the serial bed a new folder "
                   "in the state folder)")
    p.add_argument("--resume", metavar="DIR", help="go on with the programme whose log folder "
                   "is DIR (a crash, a pulled plug or the operator's stop ended it) at the step "
                   "its timetable holds now; the patient, the programme and the bed must be "
                   "the same (runtime/schedule_resume.py)")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.add_argument("--yes", action="store_true", help="start on the serial bed without asking "
                   "'Proceed? [y/N]' (needed when there is no terminal)")
    not_homed_arg(p)
    p.set_defaults(func=cmd_schedule)

    p = sub.add_parser("calibrate-mu", help="the patient's friction from run logs",
                       description="The interval of the friction coefficient mu consistent with "
                                   "run logs of one patient (cradle execute --log): every state "
                                   "held without slip is a lower bound, every slip onset an "
                                   "estimate and an upper bound.")
    p.add_argument("logs", nargs="+", help="JSON-lines run logs of one patient")
    p.add_argument("--json", action="store_true",
                   help="print mu_low, mu_high, mu_estimate as JSON")
    p.set_defaults(func=cmd_calibrate_mu)

    p = sub.add_parser("replay", help="draw what happened in a run from its log",
                       description="Draw a flight-recorder log (cradle execute --log), or a "
                                   "turning programme's event log (schedule.jsonl in its log "
                                   "folder): the tilt held over its hours against its "
                                   "timetable.")
    p.add_argument("log", help="JSON-lines log")
    p.add_argument("-o", "--output", required=True, help="PNG to write")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("demo", help="the main job on the virtual bed",
                       description="Plan a 30-degree left turn for the default patient and "
                                   "execute it on the virtual bed with sensor noise, a 10 % "
                                   "mismatch and a push mid-turn; write pictures.")
    p.add_argument("--output-dir", default="demo-output", help="folder for the pictures and log")
    p.add_argument("--json", action="store_true", help="print the execution summary as JSON")
    p.set_defaults(func=cmd_demo)

    from .commissioning import add_commands as add_commissioning

    add_commissioning(sub)
