"""The runtime's ``cradle`` commands: ``execute``, ``emulate``, ``schedule``, ``replay``,
``demo``. :func:`add_commands` adds them to a parser; :mod:`runtime.cli` assembles the
whole command. Errors and exit codes: :mod:`planner.commandline`.
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

from planner.commandline import bounded, emit, progress

SUMMARY_KEYS = ("final_error_mm", "final_error_deg", "max_slip_mm", "limit_violations",
                "halted", "halt_reason", "ticks", "tick_p50_ms", "tick_p99_ms",
                "realtime_factor", "qp_failures", "qp_failures_by_status",
                "tracker_records_lost", "slip_detected", "slip_detected_at_s", "mu_estimate",
                "replans", "outcome")


def _summary_text(s: dict) -> str:
    state = f"HALTED ({s['halt_reason']})" if s["halted"] else "completed"
    return (f"execution {state}: final error {s['final_error_mm']:.2f} mm and "
            f"{s['final_error_deg']:.2f} deg, slip {s['max_slip_mm']:.3f} mm, "
            f"{s['limit_violations']} limit violations, {s['ticks']} ticks, tick "
            f"p50 {s['tick_p50_ms']:.3f} ms / p99 {s['tick_p99_ms']:.3f} ms, "
            f"{s['realtime_factor']:.1f}x real time")


def cmd_execute(args) -> int:
    """SIGINT and SIGTERM during the run are the operator's stop
    (:mod:`runtime.operator_stop`): a controlled stop, exit 5."""
    from .operator_stop import OperatorStop

    with OperatorStop(None if args.json else progress) as operator:
        return _execute(args, operator)


def _execute(args, operator) -> int:
    from planner import planfile
    from planner.errors import CradleError, ParameterError

    cfg, patient = _configured_patient(args)
    doc = planfile.load(args.plan)
    if patient is not None:      # refused before any device is opened, nothing moves
        from .supervisor import check_patient

        check_patient(doc, patient[0], cfg.bed if cfg.bed_configured else None,
                      patient[1].id if patient[1] is not None else None)
    if getattr(args, "dry_run", False):    # devices read, the plan checked; nothing moves
        from .commissioning import dry_run

        d = dry_run(doc, args.plan, args, cfg, patient)
        emit(d, args.json, f"dry run: would {d['would']}" + (
            f"; the patient is {d['start_offset_mm']:.1f} mm and {d['start_offset_deg']:.1f} "
            "deg from the plan's start" if "start_offset_mm" in d else "")
            + "; motors not driven")
        return 0
    log = args.log or _default_log(cfg, args.plan)
    if args.tracker or args.motors or args.bed == "serial":   # ports not given: configured
        args.tracker = args.tracker or cfg.serial.tracker
        args.motors = args.motors or cfg.serial.motors
    if args.tracker or args.motors or args.bed == "serial":   # the bed on its serial ports
        if not (args.tracker and args.motors):
            raise ParameterError("--motors" if args.tracker else "--tracker", None,
                                 "the serial bed needs both --tracker and --motors")
        if args.scenario:
            raise ParameterError("--scenario", args.scenario, "is for the virtual bed; "
                                 "give it to cradle emulate")
        from .commissioning import audit, confirm, serial_log_path

        confirm(doc, args.plan, args)    # the real bed moves only when confirmed
        log = log or serial_log_path(cfg, args.plan)    # the real bed always keeps a log
        try:
            result = _run_serial(doc, args, operator, log, patient, cfg)
        except CradleError as exc:
            audit(cfg, args.plan, "refused" if exc.exit_code == 4 else "error",
                  exc.one_line(), log)
            raise
        s = {k: result.summary[k] for k in SUMMARY_KEYS}
        audit(cfg, args.plan, "halted" if s["halted"] else "completed", s["halt_reason"], log)
        emit(s, args.json, _summary_text(s))
        return 5 if s["halted"] else 0
    if args.bed != "sim":
        raise ParameterError("--bed", args.bed, "only the virtual bed 'sim' is available here")
    return _execute_virtual(doc, args, operator, log, patient, cfg)


def _run_serial(doc, args, operator, log, patient, cfg):
    from .serial_bed import execute_on_serial

    return execute_on_serial(doc, args.tracker, args.motors,
                             args.mode, log, None if args.json else progress,
                             tick_hook=operator.tick_hook,
                             patient=patient[0] if patient else None,
                             supervisor=cfg.supervisor, tracker_mount=cfg.tracker.mount,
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


def _configured_patient(args):
    """The bed's configuration (``cradle --config``, :meth:`runtime.config.BedConfig.load`)
    and the patient on the bed: ``--patient``, else the configured current patient, as
    ``(Patient, identity or None)``; None when neither is given."""
    from planner.patient_profile import load_patient

    from .config import BedConfig

    cfg = BedConfig.load(getattr(args, "config", None))
    path = getattr(args, "patient", None) or cfg.patient
    return cfg, (load_patient(path) if path else None)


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

            args.from_log_records = read_log(args.from_log)
        return func(args)

    return planned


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


def cmd_demo(args) -> int:
    from planner import planfile
    from planner.planning import Planner
    from planner.show import plan_figure
    from planner.tasks import Task

    from .plots import execution_figure
    from .sim.scenario import Scenario
    from .virtual_run import execute_on_virtual_bed

    out = Path(args.output_dir)
    say = (lambda m: None) if args.json else (lambda m: print(m, file=sys.stderr, flush=True))
    say("cradle demo: plan a 30-degree left turn for the default patient (75 kg, a = 0.18 m, "
        "b = 0.11 m, mu = 0.2, FoS 1.5), then execute it on the virtual bed")
    planner = Planner(progress=None if args.json else progress)
    result = planner.plan(Task("turn", "left", math.radians(30.0)))
    s = result.summary
    plan_path = planfile.save(result.doc, out / "plan.json")
    say(f"plan: {'VALID' if s['valid'] else 'INVALID'}, {s['duration_s']:.2f} s, no-slip margin "
        f"with FoS >= {s['min_margin_with_fos']:.3f}; saved to {plan_path}")
    scenario = Scenario.demo()
    say("virtual bed: the true patient is 10 % larger and its friction 10 % lower than planned; "
        "tracker noise 0.5 mm / 0.1 deg, 20 ms latency; the patient is pushed mid-turn "
        "(a 6 N m pulse from t = 3 s to 4 s)")
    doc = planfile.load(plan_path)
    run = execute_on_virtual_bed(doc, scenario, "qp", out / "run.jsonl", None if args.json else progress)
    summary = {k: run.summary[k] for k in SUMMARY_KEYS}
    plan_figure(doc, out / "plan.png")
    execution_figure(run.log, run.summary, out / "execution.png",
                     title="30-degree left turn on the virtual bed:")
    if args.json:
        print(json.dumps(summary, indent=2))
    else:
        print(_summary_text(summary))
        print(f"pictures: {out / 'plan.png'}, {out / 'execution.png'}; per-tick log: {out / 'run.jsonl'}")
    return 5 if summary["halted"] else 0


def cmd_calibrate_mu(args) -> int:
    from .calibrate_mu import friction_interval
    from .recorder import read_log

    result = friction_interval([(path, read_log(path)) for path in args.logs]).to_dict()
    hi = "none seen (no slip in these runs)" if result["mu_high"] is None else f"{result['mu_high']:.3f}"
    text = (f"friction of this patient from {result['runs']} run(s): mu >= {result['mu_low']:.3f} "
            f"(states held), mu <= {hi} (slip onsets)"
            + ("" if result["mu_estimate"] is None else f"; estimate {result['mu_estimate']:.3f}"))
    emit(result, args.json, text)
    return 0


def cmd_replay(args) -> int:
    import numpy as np

    from .plots import execution_figure
    from .recorder import read_log

    log = read_log(args.log, ticks=True)
    last = log[-1]
    end = np.asarray(last.get("p_true") or last["p_meas"] or last["p_ref"], float)
    ref = np.asarray(last["p_ref"], float)
    reason = next((r["halt_reason"] for r in log if r.get("halt_reason")), None)
    summary = {"halted": reason is not None, "halt_reason": reason,
               "final_error_mm": float(1e3 * np.hypot(*(end[:2] - ref[:2]))),
               "final_error_deg": float(np.degrees(abs(end[2] - ref[2]))),
               "max_slip_mm": float(1e3 * max(r.get("slip_total", 0.0) or 0.0 for r in log))}
    out = execution_figure(log, summary, args.output, title=f"replay of {args.log}:")
    print(f"wrote {out} ({len(log)} ticks, {log[-1]['t']:.2f} s"
          + (f", halted: {reason}" if reason else "") + ")")
    return 0


def cmd_schedule(args) -> int:
    """SIGINT and SIGTERM are the operator's stop (:mod:`runtime.operator_stop`): a
    motion under way ends in its controlled stop, a dwell ends at once; the reason in the
    report and the log, exit 5."""
    from planner.errors import ParameterError
    from planner.params import Limits, Patient

    from .operator_stop import OperatorStop
    from .schedule import Schedule, ScheduleRunner
    from .sim.scenario import Scenario

    if args.bed != "sim":
        raise ParameterError("--bed", args.bed, "only the virtual bed 'sim' is available here")
    schedule = Schedule.from_toml(args.schedule)
    patient = Patient.from_toml(args.patient) if args.patient else Patient()
    limits = Limits.from_toml(args.limits) if args.limits else Limits()
    scenario = Scenario.from_toml(args.scenario) if args.scenario else Scenario()
    with OperatorStop(None if args.json else progress) as operator:
        runner = ScheduleRunner(schedule, patient, limits, scenario, args.time_scale, args.log_dir,
                                progress=None if args.json else progress,
                                tick_hook=operator.tick_hook)
        operator.on_stop = runner.request_stop
        report = runner.run()
    d = report.to_dict()
    state = (f"stopped: {d['stop_reason'] or d['halt_reason'] or 'on request'}" if d["stopped"] else
             f"HALTED: {d['halt_reason']}" if d["halted"] else "completed")
    text = (f"schedule {state}"
            f" after {d['bed_time_h']:.2f} h of bed time: {d['turns_done']} of {d['turns_due']} turns "
            f"done ({d['overdue']} overdue), {d['recenterings']} re-centrings, max slip "
            f"{d['max_slip_mm']:.3f} mm, {d['limit_violations']} limit violations, "
            f"{d['log_lines']} log lines in {args.log_dir}")
    emit(d, args.json, text)
    return 5 if d["halted"] or d["stop_reason"] else 0


def add_commands(sub) -> None:
    """Add the runtime's commands to the sub-parser action ``sub``."""
    p = sub.add_parser("execute", help="execute a plan on the bed (the virtual bed: --bed sim)",
                       description="Replay the plan through the forward model (refused, exit "
                                   "4, if anything fails, whatever its flags say), then track "
                                   "it with the OSQP correction each tick under the safety "
                                   "supervisor. SIGINT or SIGTERM is the operator's stop: a "
                                   "controlled stop to a hold. Exit 0 when it completes, 5 "
                                   "when it ended in a controlled stop, 4 if the plan was "
                                   "refused.")
    p.add_argument("plan", help="plan file")
    p.add_argument("--bed", default="sim", help="which bed: sim (the virtual bed); "
                   "serial (implied by --tracker/--motors)")
    p.add_argument("--tracker", help="serial port of the tracker (with --motors: the real "
                   "bed, or cradle emulate)")
    p.add_argument("--motors", help="serial port of the motor controller")
    p.add_argument("--scenario", help="virtual-bed scenario TOML (mismatch, noise, disturbances)")
    p.add_argument("--mode", choices=["qp", "open", "thesis"], default="qp",
                   help="qp: this closed loop; open: the plan fed forward; thesis: inverse Jacobian")
    p.add_argument("--log", help="per-tick JSON-lines log to write (default: a new file in "
                   "the configured log_folder, if any)")
    p.add_argument("--patient", help="the patient on the bed: a patient profile or SI patient "
                   "file (default: the configured current patient); a plan made for another "
                   "patient or bed is refused, exit 4, naming what differs")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.add_argument("--dry-run", action="store_true", help="read the devices, verify the "
                   "plan and check it against where the patient is; drive no motor (exit 0 "
                   "with what would happen)")
    p.add_argument("--yes", action="store_true", help="move the serial bed without asking "
                   "'Proceed? [y/N]' (needed when there is no terminal)")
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

    p = sub.add_parser("schedule", help="run a repeating turning programme",
                       description="Plan and execute a repeating programme of positions and "
                                   "dwell times (thesis 3.1.2 C), watching the patient during "
                                   "each dwell. SIGINT or SIGTERM are the operator's stop: "
                                   "the motion under way ends in its controlled stop, exit 5.")
    p.add_argument("schedule", help="schedule TOML: duration_h, [[step]] position, angle_deg, dwell_min")
    p.add_argument("--bed", default="sim", help="which bed: sim (the virtual bed)")
    p.add_argument("--time-scale", type=bounded(0.0, 1e6, lo_open=True), default=600.0,
                   help="bed time runs this many times faster than the wall clock (default 600)")
    p.add_argument("--patient", help="patient TOML")
    p.add_argument("--limits", help="limits TOML")
    p.add_argument("--scenario", help="virtual-bed scenario TOML")
    p.add_argument("--log-dir", default="schedule-logs", help="folder for plans and logs")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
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
                       description="Draw a flight-recorder log (cradle execute --log).")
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
