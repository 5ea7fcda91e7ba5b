"""The planner's ``cradle`` commands: ``slip-limit``, ``slip-curve``, ``compare-table``,
``plan``, ``check``, ``show``.

:func:`add_commands` adds them to a parser (the whole ``cradle`` command is assembled in
:mod:`runtime.cli`); :func:`main` runs the planner's commands alone. Errors and exit codes:
:mod:`planner.commandline`.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import math
import sys

from .commandline import (
    add_common_options,
    bounded,
    emit,
    floats,
    integer,
    number,
    progress,
    run,
    top_parser,
    write_csv,
    written_together,
)
from .errors import ParameterError, SolverError
from .knots import DEFAULT_INTERVALS


# ---------------------------------------------------------------------------- commands
def cmd_slip_limit(args) -> int:
    from . import slip
    from .params import Limits

    if not 0 < args.alpha_deg < 180:
        raise ParameterError("--alpha-deg", args.alpha_deg, "must lie strictly inside (0, 180)")
    lowest = math.degrees(Limits().alpha_min)
    if args.alpha_deg < lowest and lowest <= math.degrees(args.alpha_deg) < 180:
        # (found by a hostile test: --alpha-deg 0.7, meant as 0.7 rad = 40 deg, answered
        # "no slip for any phi up to 89.5 deg" without a word)
        logging.getLogger(__name__).warning(
            "--alpha-deg %g is below the smallest sheet angle of the nominal limits (%g "
            "deg): radians given as degrees? (%g rad = %.1f deg)", args.alpha_deg, lowest,
            args.alpha_deg, math.degrees(args.alpha_deg))
    phi = slip.phi_max(args.aspect, args.mu, math.radians(args.alpha_deg), fos=args.fos)
    value = None if math.isnan(phi) else round(math.degrees(phi), 6)
    text = (f"no slip up to phi = {value:.3f} deg at alpha = {args.alpha_deg:g} deg "
            f"(aspect a/b = {args.aspect:g}, mu = {args.mu:g}, FoS = {args.fos:g}; all three "
            "dimensionless)" if value is not None
            else f"no slip for any phi up to {slip.PHI_SEARCH_MAX_DEG} deg")
    emit({"phi_max_deg": value}, args.json, text)
    return 0


def cmd_slip_curve(args) -> int:
    import numpy as np

    from . import plots, slip

    for m in args.mu:
        if not 0.01 <= m <= 2.0:
            raise ParameterError("--mu", m, "must lie in [0.01, 2]")
    phi_deg = np.arange(0.0, 89.0 + 1e-9, args.phi_step_deg)
    alpha = np.degrees(slip.alpha_max(args.aspect, args.mu, np.radians(phi_deg), fos=args.fos))
    table = slip.load_table() if args.aspect == slip.TABLE_ASPECT else None
    with written_together(args.output, args.csv) as (png, csv):
        assert png is not None    # -o is required
        if csv:
            write_csv(csv, ["phi_deg"] + [f"alpha_max_deg_mu_{m:g}" for m in args.mu],
                      [[float(p)] + [None if math.isnan(alpha[i, j]) else round(float(alpha[i, j]), 6)
                                     for i in range(len(args.mu))] for j, p in enumerate(phi_deg)])
        plots.slip_curve_figure(phi_deg, np.array(args.mu), alpha, args.aspect, args.fos, png,
                                table=table)
    print(f"wrote {args.output}" + (f" and {args.csv}" if args.csv else ""))
    return 0


def _table_text(result: dict) -> str:
    lines = ["Table 2.1 (a/b = 2.9) against the model, largest inclination before slip [deg]",
             f"{'alpha':>6} {'measured':>9} {'model':>8} {'error':>7}"]
    for r in result["rows"]:
        lines.append(f"{r['alpha_deg']:6.0f} {r['measured_phi_max_deg']:9.1f} "
                     f"{r['model_phi_max_deg']:8.2f} {r['error_deg']:7.2f}")
    lines.append(f"RMS error at the measured mu = {result['measured_mu']} (dimensionless): "
                 f"{result['rms_deg_at_measured_mu']:.2f} deg")
    lines.append(f"best-fitting mu (a calibration, not a measurement): mu = {result['fitted_mu']} "
                 f"with RMS {result['rms_deg_at_fitted_mu']:.2f} deg")
    return "\n".join(lines)


def cmd_compare_table(args) -> int:
    from . import slip

    result = slip.compare_table()
    emit(result, args.json, _table_text(result))
    return 0


def _load_params(args):
    from .params import Bed, Limits, Patient

    patient = Patient()
    if args.patient:
        from .patient_profile import load_patient

        patient, args.patient_identity = load_patient(args.patient)
    bed = Bed.from_toml(args.bed) if args.bed else getattr(args, "bed_params", None) or Bed()
    limits = Limits.from_toml(args.limits) if args.limits else Limits()
    if args.fos is not None:
        limits = limits.replace(factor_of_safety=args.fos)
    return patient, bed, limits


def _check_log_patient(args, records: list, patient, bed) -> None:
    """``plan --from-log``: the run must have been recorded for the patient and bed planned
    for (its ``run`` record's ``patient_fingerprint``) and, when both name one, for the same
    patient id; the run's id is carried over when none is given. Before, a run of one
    patient (mu 0.15) was re-planned for the default patient (mu 0.2), and a run of one
    patient id for another patient's profile, VALID and exit 0."""
    from . import planfile

    run = next((r["run"] for r in records if isinstance(r.get("run"), dict)), None)
    if run is None:
        raise ParameterError("--from-log", args.from_log, "names no patient (its first record "
                             "has no 'run' entry): plan from a run log of cradle execute")
    run_mu = run.get("mu_configured")
    # the same patient with a lower friction (calibrated since the run) is that patient:
    # found by a hostile test, the profile calibrated from the run's own slip was refused
    # as "another patient", so that only the friction it had slipped with could be planned
    # (a higher one is not taken: the run's patient with it is another patient)
    as_run = (dataclasses.replace(patient, mu=float(run_mu))
              if isinstance(run_mu, (int, float)) and not isinstance(run_mu, bool)
              and math.isfinite(run_mu) and 0 < patient.mu < run_mu else patient)
    friction = getattr(args, "from_log_friction", None)
    if friction is not None and friction.mu_high is not None and patient.mu > friction.mu_high:
        raise ParameterError(
            "--from-log", args.from_log,
            f"records a slip of this patient (its friction estimated at most "
            f"{friction.mu_high:.3f}): planning with mu = {patient.mu:g} would repeat it; give "
            "the patient's calibrated friction (cradle calibrate-mu on the log) in --patient")
    if run.get("patient_fingerprint") != planfile.fingerprint(as_run, bed):
        raise ParameterError("--from-log", args.from_log, "was recorded for another patient or "
                             "bed than the one planned for now (its patient fingerprint "
                             f"{str(run.get('patient_fingerprint'))[:12]}): give that "
                             "patient's profile with --patient (and the bed with --bed)")
    run_id = run.get("patient_id")
    identity = getattr(args, "patient_identity", None)
    if run_id is not None and identity is not None and identity.id != run_id:
        raise ParameterError("--from-log", args.from_log, f"was recorded for patient "
                             f"{run_id!r}, not {identity.id!r}")
    if run_id is not None and identity is None:
        from .patient_profile import PatientIdentity

        args.patient_identity = PatientIdentity(run_id)


END_AT_REST_WINDOW_S = 0.1
"""A run log's last this many seconds tell whether it ends with the bed at rest [s]
(:func:`_refuse_a_moving_end`)."""
END_AT_REST_DEG_S = 2.0
"""The fastest joint speed over :data:`END_AT_REST_WINDOW_S` of what the bed was told to do
at which a run's end counts as at rest [deg/s] (:func:`_refuse_a_moving_end`): while
tracking, the plan's reference (``q_ref``: constant once the plan has ended, 20-40 deg/s on
the rollers mid-turn); in a stop, a relief or a hold, the command (``q_cmd``: the stop's
trajectory, no correction in it)."""


def _refuse_a_moving_end(path, records) -> None:
    """Refuse a run log whose last :data:`END_AT_REST_WINDOW_S` show the bed told to move
    faster than :data:`END_AT_REST_DEG_S`: it ends mid-motion (the host crashed, the file
    was cut), and where the bed then stopped is not in it (found by a hostile test: ``plan
    supine --from-log`` of the first second of a turn planned VALID from the joints' last
    reading, 44 deg/s on a roller). Judged on what the bed was told (the plan's reference,
    or the stop's command), not on the measured joints: at the end of a completed run the
    tick QP's corrections against the tracker's noise move the rollers by 2-6 deg/s (the
    demo's own log, refused so at first). A log without those records is not judged."""
    import numpy as np

    last = records[-1]
    key = "q_ref" if last.get("state") == "tracking" else "q_cmd"
    rows = [r for r in records if isinstance(r.get(key), list) and len(r[key]) == 4
            and isinstance(r.get("t"), (int, float))]
    if len(rows) < 2 or rows[-1] is not last:
        return
    t_end = float(last["t"])
    window = [r for r in rows if r["t"] >= t_end - END_AT_REST_WINDOW_S - 1e-9]
    dt = t_end - float(window[0]["t"])
    if len(window) < 2 or not dt > 0:
        return
    try:
        speed = np.degrees(np.abs(np.asarray(last[key], float)
                                  - np.asarray(window[0][key], float))) / dt
    except (TypeError, ValueError):
        return
    if float(np.max(speed)) > END_AT_REST_DEG_S:
        joint = ("theta1", "theta2", "gamma1", "gamma2")[int(np.argmax(speed))]
        told = "the plan's reference" if key == "q_ref" else "the command"
        raise ParameterError("--from-log", path, f"the run ends with the bed moving ({told} "
                             f"for {joint} at {float(np.max(speed)):.1f} deg/s at t = "
                             f"{t_end:.3f} s, state {last.get('state')!r}): the log was cut "
                             f"mid-motion, and where the bed stopped is not in it; read the "
                             f"bed (cradle status) and plan from a new run or a plan")


def _start_measured_on_the_bed(args, patient, bed):
    """``plan --from-bed``: the start state from what the bed measures now (the runtime reads
    the serial bed into ``args.from_bed_state``: the tracker's pose ``(x_c, y_c, phi)`` [m, m,
    rad] and the joints [rad], at rest): the sheet angle from the geometry
    (:func:`planner.model.kinematics.exact_alpha_estimate`, the executor's estimate), then as
    ``--from-log`` (:func:`planner.tasks.start_of_measured`). Found by following the docs:
    after a stop for a device fault (whose log ends without fresh joints) or a jog (which
    writes no log) no command could plan from where the patient lay."""
    from .model import kinematics as kin
    from .model.functions import BedModel
    from .tasks import start_of_measured

    state = getattr(args, "from_bed_state", None)
    if state is None:
        raise ParameterError("--from-bed", True, "is read by the whole cradle command "
                             "(runtime.cli), from the serial bed's ports")
    x, y, phi = (float(v) for v in state["pose"])
    q = [float(v) for v in state["q"]]
    alpha = float(kin.exact_alpha_estimate(x, y, phi, q[0], q[1], patient.vector(), bed))
    try:
        return start_of_measured((x, y, phi, alpha), q, patient, BedModel(bed), state["where"])
    except SolverError as exc:
        joints = ", ".join(f"{math.degrees(v):.1f}" for v in q)
        raise ParameterError("--from-bed", "the bed", f"the joints it reports ([{joints}] deg) "
                             f"and the tracker's pose are no configuration of this bed with "
                             f"the patient ({exc.message})") from None


def _task_from_where_the_patient_is(args, kind: str):
    """``(patient, bed, limits, task)`` for ``plan --from-plan`` / ``--from-log``: the task
    starts at the earlier plan's end, or at the last measured state of a run (the records
    the whole ``cradle`` reads into ``args.from_log_records``, :mod:`runtime.commands`).
    Without ``--patient``/``--bed``/``--limits`` a ``--from-plan`` takes the plan's own."""
    from . import planfile
    from .model.functions import BedModel
    from .params import MIN_TURN_DEG
    from .tasks import Task, start_of_measured, start_of_plan_end

    given = [name for name, v in (("--from-plan", args.from_plan), ("--from-log", args.from_log),
                                  ("--from-bed", getattr(args, "from_bed", False))) if v]
    if len(given) > 1:
        raise ParameterError(given[1], True, f"give one of --from-plan, --from-log and "
                             f"--from-bed, not {' and '.join(given)}")
    if kind not in ("supine", "turn", "recenter"):
        raise ParameterError("task", args.task, "--from-plan, --from-log and --from-bed plan "
                             "supine, turn or recenter")
    if args.from_x:
        raise ParameterError("--from-x", args.from_x,
                             f"the start comes from {given[0] if given else '--from-plan'}")
    patient, bed, limits = _load_params(args)
    if args.from_plan:
        doc = planfile.load(args.from_plan)
        if not (doc["summary"].get("valid") is True and doc["check"].get("valid") is True):
            # its end is not a state the bed reaches as planned (found by a hostile pass: a
            # plan that failed its check was chained from, VALID, without a word)
            raise ParameterError("--from-plan", args.from_plan, "is INVALID (it failed its "
                                 "check): its end is no state the bed reaches; chain from a "
                                 "VALID plan, or plan from where the patient lies (--from-bed)")
        plan_patient, plan_bed, plan_limits = planfile.plan_objects(doc)
        if not args.patient:
            patient = plan_patient
            if doc.get("patient_id") is not None and getattr(args, "patient_identity", None) is None:
                from .patient_profile import PatientIdentity

                args.patient_identity = PatientIdentity(doc["patient_id"])
        if not args.bed and getattr(args, "bed_params", None) is None:
            bed = plan_bed
        if not args.limits:
            limits = plan_limits if args.fos is None else plan_limits.replace(factor_of_safety=args.fos)
        if planfile.fingerprint(patient, bed) != doc["fingerprint"]:
            raise ParameterError("--from-plan", args.from_plan, "was made for another patient "
                                 "or bed than the one planned for now (leave out --patient/--bed "
                                 "to take the plan's)")
        identity = getattr(args, "patient_identity", None)
        if doc.get("patient_id") is not None and identity is not None \
                and identity.id != doc["patient_id"]:
            # as for --from-log (found by a hostile test: another patient's profile with the
            # same measurements chained that patient's return onto this one's turn, VALID)
            raise ParameterError("--from-plan", args.from_plan, f"was made for patient "
                                 f"{doc['patient_id']!r}, not {identity.id!r}")
        start = start_of_plan_end(doc, BedModel(bed))
        start = type(start)(start.p, start.sheet, f"end of {args.from_plan}")
    elif getattr(args, "from_bed", False):
        start = _start_measured_on_the_bed(args, patient, bed)
    else:
        records = getattr(args, "from_log_records", None)
        if records is None:
            raise ParameterError("--from-log", args.from_log, "is read by the whole cradle "
                                 "command (runtime.cli)")
        def measured(r):
            return r.get("p_meas") is not None and r.get("q_meas") is not None

        if not any(measured(r) for r in records):
            raise ParameterError("--from-log", args.from_log, "holds no record with both a "
                                 "measured pose (p_meas) and measured joints (q_meas)")
        # the run's end must be measured: after a controller or tracker fault the log repeats
        # the last good readings (marked not fresh), while the bed may have moved on
        # (found by a hostile test: joints 10 deg off what the controller then reported)
        last = records[-1]
        # fresh only when the log says so (found by a hostile test: with the flags deleted,
        # or written 0 or "false", the guard let a stale end through)
        stale = [name for name, key in (("joints", "q_meas_fresh"), ("pose", "p_meas_fresh"))
                 if last.get(key) is not True]
        if stale or not measured(last):
            what = " and ".join(stale) or "pose or joints"
            raise ParameterError("--from-log", args.from_log, f"the run ended without measured "
                                 f"{what} (t = {last.get('t', float('nan')):.3f} s: a device "
                                 f"fault?); where the patient is now is not in the log: read "
                                 f"the bed (cradle status) and plan from a new run or a plan")
        _check_log_patient(args, records, patient, bed)
        try:
            start = start_of_measured(last["p_meas"], last["q_meas"], patient, BedModel(bed),
                                      f"{args.from_log} at t = {last['t']:.3f} s")
        except SolverError as exc:    # was exit 1, naming neither the file nor the joints
            joints = ", ".join(f"{math.degrees(v):.1f}" for v in last["q_meas"])
            raise ParameterError("--from-log", args.from_log, f"its last measured joints "
                                 f"(q_meas = [{joints}] deg at t = {last['t']:.3f} s) are no "
                                 f"configuration of this bed with the patient ({exc.message})"
                                 ) from None
        _refuse_a_moving_end(args.from_log, records)   # (joints that are a configuration)
    phi = start.p[2]
    source = given[0]
    source_value = {"--from-plan": args.from_plan, "--from-log": args.from_log,
                    "--from-bed": "the bed"}[source]
    side, angle = args.side or "left", math.radians(args.angle_deg or 30.0)
    if kind == "supine":
        if args.side is not None:
            raise ParameterError("--side", args.side, f"a supine from {source} returns from "
                                 "the side the patient lies on; leave it out")
        if args.angle_deg is not None:
            raise ParameterError("--angle-deg", args.angle_deg, f"a supine from {source} "
                                 "returns from the inclination the patient is at; leave it out")
        if abs(phi) < math.radians(0.5):
            raise ParameterError(source, source_value,
                                 f"the patient already lies level (phi = {math.degrees(phi):.2f} "
                                 "deg); supine returns from a turn")
        side, angle = ("left" if phi > 0 else "right"), min(abs(phi), math.radians(80.0))
    elif kind == "turn" and abs((1.0 if side == "left" else -1.0) * angle - phi) \
            < math.radians(MIN_TURN_DEG):
        # (found by a hostile test: a turn --from-plan a 30-degree turn's end, to 30 degrees,
        # was a VALID plan of half a second in which nothing moved)
        raise ParameterError("--angle-deg", round(math.degrees(angle), 6),
                             f"the patient already lies at {math.degrees(phi):.1f} deg (the "
                             f"start of {source}); a turn moves by {MIN_TURN_DEG:g} deg or more")
    elif kind == "recenter" and abs(phi) >= math.radians(0.5):
        # (found by a hostile test: "the start pose is infeasible; binding limits:
        # alpha_min", of a start that is the end of a VALID plan)
        raise ParameterError(source, source_value,
                             f"the patient lies turned (phi = {math.degrees(phi):.1f} deg) and "
                             f"a recenter starts level: plan supine {source} first")
    return patient, bed, limits, Task(kind=kind, side=side, angle=angle, start=start)


def cmd_plan(args) -> int:
    from . import planfile
    from .params import MAX_TURN_DEG, MIN_EXECUTION_FOS, check_turn_deg
    from .planning import Planner
    from .tasks import Task

    kind = "recenter+turn" if args.task == "recenter-turn" else args.task
    from .files import output_path

    output_path(args.output, "plan")     # a device or a folder refused before the planning
    planfile.replaceable(args.output)    # and a file that is not a plan: it would be lost
    if args.angle_deg is not None:
        check_turn_deg("--angle-deg", args.angle_deg)
    if args.dx is not None and kind != "transfer":
        raise ParameterError("--dx", args.dx, f"is the shift of a transfer; a {kind} does not "
                             "use it (leave it out, or plan a transfer)")
    if args.angle_deg is not None and kind in ("recenter", "transfer"):
        raise ParameterError("--angle-deg", args.angle_deg, f"a {kind} is level; leave it out")
    if args.side is not None and kind in ("recenter", "transfer"):
        # (found by a hostile test: transfer --side left --dx 0.1 moved the patient to the
        # right, the file's task reading side "left")
        raise ParameterError("--side", args.side, f"a {kind} is level (a transfer's direction "
                             "is the sign of --dx); leave it out")
    if getattr(args, "from_plan", None) or getattr(args, "from_log", None) \
            or getattr(args, "from_bed", False):
        patient, bed, limits, task = _task_from_where_the_patient_is(args, kind)
    else:
        patient, bed, limits = _load_params(args)
        task = Task(kind=kind, side=args.side or "left",
                    angle=math.radians(args.angle_deg or 30.0),
                    dx=args.dx or 0.0, x_start=args.from_x)
    for line in limits.less_conservative():
        logging.getLogger(__name__).warning(line)
    angle_deg = getattr(args, "angle_deg", None)
    if angle_deg is not None and 1.0 <= angle_deg <= math.radians(MAX_TURN_DEG):
        # a turn of a degree or so, a number that is a turn in radians: planned as asked,
        # and said (found by a hostile test: --angle-deg 1.2, 1.2 rad meant, planned a
        # 1.2-degree turn without a word; below 1 it is refused naming radians)
        logging.getLogger(__name__).warning(
            "--angle-deg %g: a turn of %g deg; if %g rad was meant, that is %.1f deg "
            "(--angle-deg %.1f)", angle_deg, angle_deg, angle_deg, math.degrees(angle_deg),
            math.degrees(angle_deg))
    if limits.factor_of_safety < MIN_EXECUTION_FOS:
        logging.getLogger(__name__).warning(
            "a factor of safety of %g plans at the limit of the entered friction: cradle "
            "execute refuses such a plan (it needs at least %g)", limits.factor_of_safety,
            MIN_EXECUTION_FOS)
    if not args.json:
        from .show import task_label

        print(f"planning {task_label(task.to_dict())} ({args.strategy}) for a {patient.mass:g} "
              f"kg patient, "
              f"a = {patient.a:g} m, b = {patient.b:g} m, mu = {patient.mu:g}, FoS = "
              f"{limits.factor_of_safety:g}", file=sys.stderr)
    # with --json, stderr holds the one JSON line of an error and nothing else (the README)
    planner = Planner(bed, n_intervals=args.knots,
                      progress=(lambda msg: None) if args.json else progress)
    result = planner.plan(task, patient, limits, strategy=args.strategy)
    identity = getattr(args, "patient_identity", None)
    if identity is not None:
        result.doc["patient_id"] = identity.id
    out = planfile.save(result.doc, args.output)
    s = result.summary
    emit(s, args.json, plan_text(s, out))
    return 0 if s["valid"] else 4


MARGIN_MEANING = "mu (pi - alpha) - |ln T1/T2|, dimensionless, < 0 slips"
"""What the no-slip margin printed by the commands is (:func:`planner.model.statics.
no_slip_margin_of`)."""


def plan_text(s: dict, out) -> str:
    """``cradle plan``'s line about the saved plan (its summary ``s``)."""
    state = "VALID" if s["valid"] else "INVALID (see cradle check)"
    return (f"{state} plan written to {out}: duration {s['duration_s']:.2f} s, final "
            f"inclination {s['final_phi_deg']:.1f} deg, no-slip margin "
            f"with FoS {s['min_margin_with_fos']:.3f} (without {s['min_margin']:.3f}; "
            f"{MARGIN_MEANING}), peak phi rate {s['peak_phi_rate_deg_s']:.2f} deg/s, max "
            f"tension {s['max_tension_n']:.0f} N")


def violation_text(v: dict) -> str:
    """One violation of ``cradle check`` in words with its unit: a stage or joint row's
    excess is a fraction of its limit, the slip a length, a replay that did not converge
    the forward model's residual."""
    when = f" at t = {v['t_s']:.2f} s" if math.isfinite(v["t_s"]) else ""
    if v["limit"] == "slip":
        return f"slip: the replayed patient slides {1e3 * v['excess']:.2f} mm in all"
    if v["limit"] == "sample_consistency":
        from .checker import SAMPLE_CONSISTENCY_SLACK

        return (f"sample_consistency: the samples' joint rates and accelerations are not those "
                f"of their joint angles ({(1 + v['excess']) * SAMPLE_CONSISTENCY_SLACK:.3g} "
                f"times what a motion within the jerk limit allows){when}")
    if v["limit"] in ("task_start", "task_goal"):
        where = "start where the task starts" if v["limit"] == "task_start" else \
            "end at the task's goal"
        from .checker import MAX_DEVIATION_M, MAX_DEVIATION_RAD

        return (f"{v['limit']}: the replayed motion does not {where} "
                f"({1 + v['excess']:.3g} times the allowed deviation of "
                f"{1e3 * MAX_DEVIATION_M:g} mm / {math.degrees(MAX_DEVIATION_RAD):g} deg){when}")
    if v["limit"] == "sample_spacing":
        from .smoothing import CONTROL_RATE_HZ

        return (f"sample_spacing: a step between samples {1 + v['excess']:.3g} times the "
                f"plan's sampling period (at most the {1e3 / CONTROL_RATE_HZ:g} ms control "
                f"period: the replay judges the samples only){when}")
    if v["limit"] == "time_origin":
        return f"time_origin: the samples start at t = {v['t_s']:.6g} s, not at 0"
    if v["limit"] == "replay_unconverged":
        return (f"replay_unconverged: the forward model did not converge, residual "
                f"{v['excess']:.3g} (dimensionless){when}")
    return f"{v['limit']}: exceeds its limit by {100 * v['excess']:.3g} % of the limit{when}"


def _report_text(rep: dict, path) -> str:
    lines = [f"{path}: {'VALID' if rep['valid'] else 'INVALID'}",
             f"  no-slip margin ({MARGIN_MEANING}): min {rep['min_margin']:.4f} without "
             f"FoS, {rep['min_margin_with_fos']:.4f} with FoS",
             f"  deviation from plan: {rep['max_deviation_mm']:.3f} mm, {rep['max_deviation_deg']:.3f} deg",
             f"  clearance above mattress: min {rep['min_clearance_mm']:.1f} mm"
             + (f" (judged against {rep['clearance_judged_mm']:.1f} mm, not the limit: the "
                "start hangs lower)" if rep.get("clearance_judged_mm") is not None else "")
             + f"; slip {rep['max_slip_mm']:.3f} mm; max tension {rep['max_tension_n']:.0f} N"]
    for v in rep["violations"]:
        lines.append(f"  VIOLATION {violation_text(v)}")
    return "\n".join(lines)


def cmd_check(args) -> int:
    from . import planfile
    from .checker import check_document

    doc = planfile.load(args.plan)
    report = check_document(doc).to_dict()
    emit(report, args.json, _report_text(report, args.plan))
    return 0 if report["valid"] else 4


def cmd_show(args) -> int:
    """Draw the plan as its replay finds it (:func:`planner.show.as_replayed`); exit 4 when
    the replay finds it invalid (drawn all the same, in red, for the diagnosis)."""
    from . import planfile
    from .checker import check_document
    from .show import as_replayed, gif_name, plan_animation, plan_figure

    doc = planfile.load(args.plan)
    report = check_document(doc)
    shown = as_replayed(doc, report)
    with written_together(args.output, args.gif) as (png, gif):
        assert png is not None    # -o is required
        if gif:
            gif_name(args.gif)    # before anything is drawn
        plan_figure(shown, png)
        if gif:
            plan_animation(shown, gif, fps=args.fps, max_frames=args.frames)
    print(f"wrote {args.output}" + (f" and {args.gif}" if args.gif else ""))
    claimed = bool(doc.get("summary", {}).get("valid"))
    if claimed != report.valid:
        print(f"{args.plan}: the file says {'VALID' if claimed else 'INVALID'}, its replay "
              f"finds it {'VALID' if report.valid else 'INVALID'}: drawn as replayed"
              + ("" if report.valid else f" (cradle check {args.plan} says why)"),
              file=sys.stderr)
    if not report.valid:
        why = "; ".join(violation_text(v) for v in report.violations) or \
            f"no-slip margin with FoS {report.min_margin_with_fos:.3g} (below 0: slips)"
        print(f"{args.plan}: INVALID: {why}", file=sys.stderr)
        return 4
    return 0


# ---------------------------------------------------------------------------- parser
LIMITS_HELP = "limits TOML (default: the nominal limits; angles may be given as <name>_deg)"
ASPECT = bounded(1.0, 20.0)
MU = bounded(0.01, 2.0)
FOS = bounded(1.0, 10.0)


def add_commands(sub: argparse._SubParsersAction) -> None:
    """Add the planner's commands to the sub-parser action ``sub``."""

    p = sub.add_parser("slip-limit", help="largest inclination before slip at one alpha",
                       description="Largest inclination phi of an airborne elliptical cylinder "
                                   "before it slips on the sheet, at segment angle alpha.")
    p.add_argument("--aspect", type=ASPECT, required=True, help="aspect ratio a/b [-] (1 to 20)")
    p.add_argument("--mu", type=MU, required=True, help="sheet friction coefficient [-] (0.01 to 2)")
    p.add_argument("--alpha-deg", type=number, required=True,
                   help="angle between the sheet segments [deg], in (0, 180)")
    p.add_argument("--fos", type=FOS, default=1.0, help="factor of safety dividing mu [-] (1 to 10, "
                   "default 1)")
    p.add_argument("--json", action="store_true", help='print {"phi_max_deg": ...}')
    p.set_defaults(func=cmd_slip_limit)

    p = sub.add_parser("slip-curve", help="Fig. 2.5: largest permissible alpha against phi",
                       description="Draw the largest permissible alpha against phi, one curve "
                                   "per mu (the thesis's Fig. 2.5).")
    p.add_argument("--aspect", type=ASPECT, default=2.9, help="aspect ratio a/b [-] (1 to 20, "
                   "default 2.9)")
    p.add_argument("--mu", type=floats, default=[0.1 * k for k in range(1, 10)],
                   help="sheet friction coefficients [-], e.g. 0.1,0.2,...,0.9 (the default)")
    p.add_argument("--fos", type=FOS, default=1.0, help="factor of safety dividing mu [-] (1 to 10, "
                   "default 1)")
    p.add_argument("--phi-step-deg", type=bounded(0.1, 89.0, " deg"), default=1.0,
                   help="phi resolution [deg] (0.1 to 89, default 1; 0.1 takes about 10 s)")
    p.add_argument("-o", "--output", required=True, help="PNG file to write")
    p.add_argument("--csv", help="also write the curves as CSV")
    p.set_defaults(func=cmd_slip_curve)

    p = sub.add_parser("compare-table", help="the model against the thesis's Table 2.1",
                       description="Compare the model's incipient slip with Table 2.1 and fit mu.")
    p.add_argument("--json", action="store_true", help="print the comparison as JSON")
    p.set_defaults(func=cmd_compare_table)

    p = sub.add_parser("plan", help="plan a repositioning offline and save it",
                       description="Plan a comfortable, slip-free repositioning as one NLP, "
                                   "smooth it with ruckig, check it and save it. Exit 0 if the "
                                   "saved plan is valid, 3 if the request is infeasible, 4 if "
                                   "the plan fails its check.")
    p.add_argument("task", choices=["turn", "supine", "recenter", "transfer", "recenter-turn"],
                   help="turn: roll onto a side; supine: back to flat from a turn; recenter: "
                        "to the middle of the bed; transfer: sideways by --dx, level")
    p.add_argument("--side", choices=["left", "right"],
                   help="left: towards roller 1 (world -x, phi > 0); right: the other way "
                        "(a turn's or a supine's from a given tilt; default left)")
    p.add_argument("--angle-deg", type=bounded(-math.inf, math.inf, " deg"),   # check_turn_deg
                   help="turn angle, or the tilt supine starts from [deg] (default 30)")
    p.add_argument("--dx", type=bounded(-2.0, 2.0, " m"),
                   help="transfer shift [m] (+ is towards the right edge)")
    p.add_argument("--from-x", type=bounded(-2.0, 2.0, " m"), default=0.0,
                   help="where the patient's centre lies at the start, x_c [m] (+ is "
                        "towards the right edge; default 0)")
    p.add_argument("--from-plan", metavar="PLAN",
                   help="start exactly where this earlier plan ends (pose, sheet state and "
                        "roller windings; supine, turn, recenter): plans chain without a jump")
    p.add_argument("--from-log", metavar="RUN.jsonl",
                   help="start from the last measured state of a run (cradle execute --log), "
                        "e.g. after a controlled stop (supine, turn, recenter)")
    p.add_argument("--from-bed", action="store_true",
                   help="start from what the serial bed measures now (its tracker and "
                        "encoders, the bed at rest; --tracker/--motors or the configured "
                        "ports): after a device fault or a jog (supine, turn, recenter)")
    p.add_argument("--patient", help="patient file: a profile (id, chest_width_cm, "
                   "chest_depth_cm, mass_kg, mu, mu_source; examples/patient-adult.toml) or "
                   "the SI file (a, b, mass, mu, com_offset)")
    p.add_argument("--bed", help="bed TOML (pivot1, pivot2, arm1, arm2, roller1, roller2, ...)")
    p.add_argument("--limits", help=LIMITS_HELP)
    p.add_argument("--fos", type=FOS, help="factor of safety dividing mu [-] (1 to 10, default "
                   "the limits' 1.5)")
    p.add_argument("--strategy", choices=["optimal", "thesis"], default="optimal",
                   help="optimal: one NLP over the whole motion (the default); thesis: the "
                        "thesis's sequential strategy (3.2: alpha first, then the body), for "
                        "comparison")
    p.add_argument("--knots", type=integer(10, 1000), default=DEFAULT_INTERVALS,
                   help=f"number of NLP intervals [count] (10 to 1000, default "
                        f"{DEFAULT_INTERVALS}; the plan is smoothed through the NLP's motion at "
                        "100 or more points whatever the count, or through its knots alone "
                        "where that is shorter; more knots solve slower and seldom plan "
                        "shorter: make bench's 'fewer knots' table)")
    p.add_argument("-o", "--output", required=True, help="plan file to write (JSON)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON")
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("check", help="replay a plan through the forward model",
                       description="Replay the plan's sampled joints through the forward model and "
                                   "report margins, deviation, clearance and every limit "
                                   "violation. Exit 0 if valid, 4 if not.")
    p.add_argument("plan", help="plan file")
    p.add_argument("--json", action="store_true", help="print the report as JSON")
    p.set_defaults(func=cmd_check)

    p = sub.add_parser("show", help="draw a plan (and animate the cross-section)",
                       description="Draw p(t), q(t), tensions and margins of a plan; --gif also "
                                   "animates the cross-section for a caregiver to look at.")
    p.add_argument("plan", help="plan file")
    p.add_argument("-o", "--output", required=True, help="PNG to write")
    p.add_argument("--gif", help="GIF animation of the cross-section to write")
    p.add_argument("--fps", type=integer(1, 60), default=10,
                   help="animation frames per second [1/s] (1 to 60, default 10)")
    p.add_argument("--frames", type=integer(1, 600), default=120,
                   help="at most this many frames in the animation [count], evenly spread over "
                        "the plan (1 to 600, default 120; fewer: a smaller, quicker GIF)")
    p.set_defaults(func=cmd_show)


def main(argv: list[str] | None = None) -> int:
    """The planner's commands alone (``cradle`` itself is :func:`runtime.cli.main`)."""
    parser, sub = top_parser()
    add_commands(sub)
    add_common_options(parser, sub)
    return run(parser, argv)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
