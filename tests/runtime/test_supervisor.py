"""The safety supervisor: every breach ends in a controlled stop with its reason, the joints
come to rest and the sheet is held; a plan for another patient, or one that starts away
from the patient, is refused before anything moves.

The executor runs are shared per module (one per kind of stop)."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from planner.constraints import JointBox
from planner.params import MIN_EXECUTION_FOS, Limits, Patient
from planner.planfile import fingerprint, plan_objects
from runtime.executor import SETTLE_S, VELOCITY_WINDOW
from runtime.sim.scenario import Scenario
from runtime.supervisor import ControlledStop, PlanRefused, Supervisor, SupervisorConfig, check_start

DT = 0.01


def _after(t0, action):
    """A tick hook applying ``action(executor)`` at every tick from ``t0`` on."""
    def hook(executor, t):
        if t >= t0 - 1e-9:
            action(executor)
    return hook


def _kill_tracker(ex):
    ex.device.tracker.alive = False


def _operator(ex):
    ex.supervisor.request_stop("operator stop")


STOPS = {
    # name: (executor kwargs, scenario, expected words in the reason, stop window [s])
    "tracker": (dict(tick_hook=_after(2.0, _kill_tracker)), None, ("tracker",), (2.0, 2.25)),
    # (a motor that stalls: the scenario's motors.stall_at_s, joint 1)
    "following": ({}, Scenario(motor_stall_at_s=2.0, motor_stall_joint=1),
                  ("following error", "joint 1"), (2.0, 4.0)),
    "edge": (dict(supervisor=SupervisorConfig(min_edge_distance=0.5)), None, ("edge",),
             (0.0, 0.05)),
    "margin": (dict(supervisor=SupervisorConfig(min_margin=0.2)), None, ("margin",), (0.5, 6.0)),
    "operator": (dict(tick_hook=_after(1.5, _operator)), None, ("operator stop",), (1.49, 1.51)),
    # the turn goes on while the lying tracker says the patient stays: its reading stands
    # still while the joints move the body (runtime.tracker_watch; the slip observer must
    # not take it for slip and re-plan); before that watch, the pose check saw the body
    # "left behind" a second later (a tracker that lies: fallen off the chest onto the
    # mattress, it goes on sending the pose of that instant, each record with a fresh time:
    # nothing stale to see; noise-free here, so its readings repeat exactly)
    "frozen tracker": ({}, Scenario(tracker_freeze_at_s=2.0),
                       ("tracker repeating itself", "fallen off the chest"), (2.0, 2.5)),
}
MOVING = ("tracker", "following", "margin", "operator", "frozen tracker")
"""The stops that begin while the joints move."""


@pytest.fixture(scope="module")
def stop_runs(make_run):
    """name -> (executor, bed, result), run lazily."""
    cache = {}

    def get(name):
        if name not in cache:
            kwargs, scenario, _, _ = STOPS[name]
            ex, bed = make_run(scenario, **kwargs)
            cache[name] = (ex, bed, ex.run())
        return cache[name]

    return get


def _first_stop(log):
    return next(i for i, r in enumerate(log) if r["state"] == "stopping")


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STOPS))
def test_breach_ends_in_controlled_stop_with_reason(name, stop_runs, plan_doc):
    _, _, res = stop_runs(name)
    _, _, words, (t_lo, t_hi) = STOPS[name]
    s, log = res.summary, res.log
    assert s["halted"] is True
    for w in words:
        assert w in s["halt_reason"], s["halt_reason"]
    if name == "operator":
        assert s["halt_reason"] == "operator stop"
    k = _first_stop(log)
    assert t_lo < log[k]["t"] <= t_hi
    assert all(r["state"] == "tracking" for r in log[:k])
    assert all(r["state"] == "stopping" for r in log[k:])
    assert all(r["halt_reason"] == s["halt_reason"] for r in log[k:])
    n_full = int(round(plan_doc["samples"]["t"][-1] / DT)) + int(round(SETTLE_S / DT))
    assert s["ticks"] == len(log) < n_full   # ended early, not at the plan's end


@pytest.mark.slow
def test_a_lying_tracker_ends_in_the_stop_not_in_a_re_plan(stop_runs):
    """The frozen tracker's run: the watch of its following (runtime.tracker_watch) stops
    it; the patient did not slip (the virtual bed's truth) and the slip observer did not
    say so, so no relief move and no re-plan were made from a pose the tracker invented."""
    _, bed, res = stop_runs("frozen tracker")
    s = res.summary
    assert s["outcome"] == "stopped" and s["halted"]
    assert bed.slip_total == 0.0 and s["max_slip_mm"] == 0.0
    assert s["slip_detected"] is False and s["replans"] == 0
    assert all(r["state"] in ("tracking", "stopping") for r in res.log)


@pytest.mark.parametrize("text, words, window", [
    ("[tracker]\nnoise_pos_m = 0.0005\nnoise_phi_deg = 0.1\nfreeze_at_s = 2.0\n",
     ("tracker not following the body", "fallen off the chest"), (2.0, 2.6)),
    ("[motors]\nstall_at_s = 2.0\nstall_joint = 1\n", ("following error on joint 1",),
     (2.0, 3.0))], ids=["frozen tracker", "stalled motor"])
def test_cradle_execute_stops_a_lying_tracker_and_a_stalled_motor(turn_plan_file, tmp_path,
                                                                  text, words, window):
    """The same through the command line: a scenario whose tracker freezes 2 s into the
    turn (``[tracker] freeze_at_s``: its reading, noisy, stands still while the joints
    move the body, and the bed stops within 0.6 s, naming the tracker; the pose check
    stopped it a second later before, runtime.tracker_watch), or whose arm motor 1 stalls then (``[motors]
    stall_at_s``: the following-error check); exit 5, nothing slipped, no slip seen, no
    re-plan."""
    import contextlib
    import io
    import json

    from runtime.cli import main

    sc = tmp_path / "scenario.toml"
    sc.write_text(text)
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(["execute", str(turn_plan_file), "--scenario", str(sc), "--json",
                     "--log", str(tmp_path / "run.jsonl")])
    assert code == 5, err.getvalue()
    s = json.loads(out.getvalue())
    assert all(w in s["halt_reason"] for w in words), s["halt_reason"]
    assert s["outcome"] == "stopped" and s["max_slip_mm"] == 0.0
    assert s["slip_detected"] is False and s["replans"] == 0
    log = [json.loads(line) for line in (tmp_path / "run.jsonl").read_text().splitlines()]
    t_stop = next(r["t"] for r in log if r["state"] == "stopping")
    assert window[0] < t_stop < window[1]


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STOPS))
def test_joints_come_to_rest_after_a_stop(name, stop_runs):
    _, bed, res = stop_runs(name)
    q = np.array([r["q_cmd"] for r in res.log])
    steps = np.abs(np.diff(q[-6:], axis=0))
    assert np.all(steps < 1e-6), steps
    assert bed.motors.holding


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STOPS))
def test_stop_never_releases_the_sheet(name, stop_runs, plan_doc):
    """Through the stop the roller commands move without a jump (at most the speed limit
    per tick, from the measured joints where the stop starts), end where the stop brought
    them to rest, and the rollers are held there."""
    _, bed, res = stop_runs(name)
    vmax = JointBox(plan_objects(plan_doc)[2]).vmax
    log = res.log
    k = _first_stop(log)
    q = np.array([r["q_cmd"] for r in log])
    # from the stop's start: the measured joints (not the last command)
    seg = np.vstack([log[k]["q_meas"], q[k:]])
    gamma_steps = np.abs(np.diff(seg[:, 2:], axis=0))
    assert np.all(gamma_steps <= vmax[2:] * DT * (1 + 1e-6) + 1e-9)
    rest = q[-1, 2:]
    # the last records (the stop's final 0.2 s) all command the rest position
    assert np.all(np.abs(q[-10:, 2:] - rest) < 1e-9)
    # the device holds the rollers where they came to rest, and keeps them there
    assert np.allclose(bed.motors.q_cmd[2:], rest, atol=1e-3)
    held = bed.motors.q[2:].copy()
    bed.wait_until(bed.now() + 0.5)
    assert np.allclose(bed.motors.q[2:], held, atol=1e-6)
    assert np.allclose(bed.motors.q[2:], rest, atol=1e-3)


@pytest.mark.slow
@pytest.mark.parametrize("name", MOVING)
def test_controlled_stop_respects_the_joint_limits(name, stop_runs, plan_doc):
    """A controlled stop is a jerk-limited deceleration: no command of the stop exceeds
    the speed or acceleration limits, so the executor counts no limit violation.

    The stop starts from the measured state (the joints and their velocity, the encoders'
    difference over the last two ticks, :data:`runtime.executor.VELOCITY_WINDOW`), no
    longer from the last command: its commands are judged from that start. (The set
    point's move from the last command back onto the measured joints is not a motion.)"""
    _, _, res = stop_runs(name)
    limits = plan_objects(plan_doc)[2]
    box = JointBox(limits)
    log = res.log
    k = _first_stop(log)
    qm = np.array([r["q_meas"] for r in log[k - VELOCITY_WINDOW:k + 1]])
    q_start = qm[-1]
    v_start = np.clip((qm[-1] - qm[0]) / (VELOCITY_WINDOW * DT), -box.vmax, box.vmax)
    q = np.vstack([q_start, np.array([r["q_cmd"] for r in log[k:]])])
    v = np.vstack([v_start, np.diff(q, axis=0) / DT])
    a = np.diff(v, axis=0) / DT
    assert np.all(np.abs(v) <= box.vmax * (1 + 1e-6) + 1e-9)
    ratio = np.max(np.abs(a) / box.amax)
    assert ratio <= 1 + 1e-5, (f"peak commanded |a| / amax = {ratio:.1f} in the stop from "
                               f"t = {log[k]['t']:.2f} s, "
                               f"{res.summary['limit_violations']} limit violations")
    assert res.summary["limit_violations"] == 0


def _stopping_distance(v, box):
    """How far a joint at speed ``|v|`` travels in the fastest jerk-limited stop from zero
    acceleration that the joint box allows [rad]."""
    v = np.abs(v)
    a, j = box.amax, box.jmax
    short = v < a * a / j
    return np.where(short, v * np.sqrt(v / j), v * v / (2 * a) + v * a / (2 * j))


@pytest.mark.slow
def test_stop_after_a_following_error_starts_from_the_measured_joints(make_run, plan_doc):
    """Motor 1 stalls at t = 2 s and is free again the moment the supervisor decides to
    stop (the worst case for a stop that starts from the last command: measured 11.7 deg of
    travel of arm 1 back towards its far command, 4.6 / 10.0 / 52.1 deg on the others).
    Started from the measured joints and velocity, each joint travels after the decision at
    most what the limits imply from its measured speed (the jerk-limited stopping distance,
    plus one tick and the servo's lag at that speed, plus the speed's quantisation), the stalled arm
    does not move, and the bed ends at rest holding."""
    limits = plan_objects(plan_doc)[2]
    box = JointBox(limits)
    decided = []

    def hook(ex, t):
        if t >= 2.0 and not decided:
            ex.device.motors.vmax[0] = 0.0

    def progress(msg):
        if msg.startswith("controlled stop") and not decided:
            decided.append(msg)
            bed.motors.vmax[0] = bed.motors.vmax[1]   # the motor is free again

    ex, bed = make_run(tick_hook=hook, progress=progress)
    res = ex.run()
    assert "following error on joint 1" in res.summary["halt_reason"]
    log = res.log
    k = _first_stop(log)
    qm = np.array([r["q_meas"] for r in log])
    v_meas = (qm[k] - qm[k - 2]) / (2 * DT)
    travel = np.max(np.abs(qm[k:] - qm[k]), axis=0)
    lag = 0.03                                    # the virtual servo's lag [s]
    v_hi = np.abs(v_meas) + 2 * math.pi / 16384 / (2 * DT)   # + the encoders' quantisation
    bound = _stopping_distance(v_hi, box) + v_hi * (DT + lag) + math.radians(0.05)
    assert np.all(travel <= bound), (np.degrees(travel), np.degrees(bound))
    assert travel[0] < math.radians(0.1)          # was 11.7 deg from the last command
    assert np.all(travel[:2] < math.radians(3.0))
    # it ends at rest, holding, the command on the measured joints
    qc = np.array([r["q_cmd"] for r in log])
    assert np.all(np.abs(np.diff(qc[-6:], axis=0)) < 1e-9)
    assert np.all(np.abs(qc[-1] - qm[-1]) < math.radians(0.05))
    assert bed.motors.holding
    assert res.summary["limit_violations"] == 0


@pytest.mark.slow
def test_much_lower_friction_is_caught_by_the_supervisor(make_run):
    """A patient on a sheet with half the planned friction (below mu / FoS) slides: the
    supervisor ends that in a controlled stop. The margin it estimates uses the configured
    mu and stays positive, so the stop comes from the pose error against the plan (a
    known limit: tens of millimetres of slip happen before it; without this check, 294 mm
    of slip went unnoticed). The slip observer, which now stops such a run first
    (tests/runtime/test_slip_observer.py), is switched off here: this is the backstop."""
    ex, bed = make_run(Scenario(mu_factor=0.5), watch_slip=False)
    res = ex.run()
    s = res.summary
    assert bed.slip_total > 0.01   # the sheet really slid (the plant's truth)
    assert s["halted"] is True, (f"slip {s['max_slip_mm']:.0f} mm, final error "
                                 f"{s['final_error_mm']:.0f} mm, not halted")
    assert "tracking error" in s["halt_reason"] and "slipping" in s["halt_reason"]
    assert s["max_slip_mm"] < 60.0


# ------------------------------------------------------------------ refused before start
def test_plan_for_another_patient_is_refused(make_run):
    ex, bed = make_run(patient=Patient(mass=90))
    q0 = bed.motors.q.copy()
    with pytest.raises(PlanRefused, match="fingerprint") as info:
        ex.run()
    assert "another patient" in info.value.reason
    assert info.value.exit_code == 4
    assert np.array_equal(bed.motors.q, q0)
    assert np.array_equal(bed.motors.v, np.zeros(4))


def test_plan_starting_away_from_the_patient_is_refused(make_run, plan_doc):
    p_start = np.asarray(plan_doc["samples"]["p"][0], float) + np.array([0.03, 0.0, 0.0, 0.0])
    ex, bed = make_run(p_start=p_start)
    q0 = bed.motors.q.copy()
    with pytest.raises(PlanRefused, match="starts") as info:
        ex.run()
    assert "30.0 mm" in info.value.reason
    assert np.array_equal(bed.motors.q, q0)
    assert np.array_equal(bed.motors.v, np.zeros(4))


@pytest.mark.parametrize("fos", [1.0, 1.09, "1.5", None])
def test_a_plan_made_without_a_factor_of_safety_is_refused(make_run, plan_doc, fos):
    """A plan made with --fos 1 (at the very limit of the entered friction) passes its
    replay, which judges it with its own FoS; it is refused before anything moves, and so is
    a factor of safety that is not a number."""
    doc = copy.deepcopy(plan_doc)
    doc["limits"]["factor_of_safety"] = fos
    patient, bed_params, _ = plan_objects(plan_doc)
    p0 = np.asarray(doc["samples"]["p"][0], float)
    with pytest.raises(PlanRefused, match="factor of safety") as info:
        check_start(doc, fingerprint(patient, bed_params), p0, SupervisorConfig())
    assert f"{MIN_EXECUTION_FOS:g}" in info.value.reason and repr(fos) in info.value.reason
    doc["limits"]["factor_of_safety"] = MIN_EXECUTION_FOS      # the minimum itself moves
    check_start(doc, fingerprint(patient, bed_params), p0, SupervisorConfig())


def test_no_sensor_data_is_refused(make_run):
    """Encoders that never answer: nothing moves, and the device is named (exit 3, a
    request the bed cannot do now), not the plan (found by a hostile test: "plan refused
    ...; plan again for this patient", exit 4, for an echoing tracker port)."""
    from runtime.bed_faults import BedRequestError

    ex, bed = make_run()
    bed.encoders_alive = False
    q0 = bed.motors.q.copy()
    with pytest.raises(BedRequestError, match="no encoder reading within 1 s") as info:
        ex.run()
    assert info.value.exit_code == 3 and "cradle status" in info.value.hint
    assert np.array_equal(bed.motors.q, q0)


def test_check_start_tolerances(plan_doc):
    patient, bed, _ = plan_objects(plan_doc)
    fp = fingerprint(patient, bed)
    cfg = SupervisorConfig()
    p0 = np.asarray(plan_doc["samples"]["p"][0], float)
    check_start(plan_doc, fp, p0, cfg)                                   # exact: accepted
    check_start(plan_doc, fp, p0 + [0.009, 0, math.radians(2.9), 0.3], cfg)  # alpha not judged
    with pytest.raises(PlanRefused, match="starts"):
        check_start(plan_doc, fp, p0 + [0.0, 0.011, 0, 0], cfg)
    with pytest.raises(PlanRefused, match="deg"):
        check_start(plan_doc, fp, p0 + [0.0, 0.0, math.radians(3.1), 0], cfg)
    with pytest.raises(PlanRefused, match="fingerprint"):
        check_start(plan_doc, fingerprint(Patient(mu=0.3), bed), p0, cfg)


# ------------------------------------------------------------------ Supervisor.check alone
@pytest.fixture
def sup():
    return Supervisor(Limits())


def _ok_args():
    q = np.array([1.0, 2.0, 0.5, -0.5])
    return dict(t=10.0, tracker_t=9.95, encoder_t=9.99, q_cmd=q, q_meas=q.copy(), margin=0.1,
                pose_error=np.zeros(4), edge_distance=0.25)


def test_supervisor_passes_a_good_tick(sup):
    assert sup.check(**_ok_args()) is None


@pytest.mark.parametrize("change, words", [
    (dict(tracker_t=None), "no tracker data"),
    (dict(pose_error=np.array([0.03, 0.0, 0.0, 0.0])), "tracking error"),
    (dict(pose_error=np.array([0.0, 0.0, 0.2, 0.0])), "tracking error"),
    (dict(tracker_t=9.8), "tracker stale"),
    (dict(encoder_t=None), "encoders stale"),
    (dict(encoder_t=9.9), "encoders stale"),
    (dict(q_meas=None), "encoders stale"),
    (dict(q_meas=np.array([1.0 + math.radians(3.5), 2.0, 0.5, -0.5])), "following error on joint 1"),
    (dict(q_meas=np.array([1.0, 2.0, 0.5, -0.5 - math.radians(50)])), "following error on joint 4"),
    (dict(margin=-0.01), "no-slip margin"),
    (dict(edge_distance=0.01), "bed edge"),
    (dict(q_cmd=np.array([math.radians(170), 2.0, 0.5, -0.5]),
          q_meas=np.array([math.radians(170), 2.0, 0.5, -0.5])), "joint range"),
])
def test_supervisor_reasons(sup, change, words):
    args = _ok_args() | change
    reason = sup.check(**args)
    assert reason is not None and words in reason


def test_supervisor_roller_following_error_is_looser(sup):
    args = _ok_args()
    args["q_meas"] = args["q_cmd"] + np.array([0, 0, math.radians(40), 0])
    assert sup.check(**args) is None


def test_stop_request_comes_first(sup):
    sup.request_stop("operator stop")
    assert sup.check(**(_ok_args() | dict(tracker_t=None))) == "operator stop"


# ------------------------------------------------------------------ ControlledStop alone
def test_controlled_stop_decelerates_within_limits_to_a_hold():
    limits = Limits()
    box = JointBox(limits)
    vmax, amax = box.vmax, box.amax
    q0 = np.array([1.0, 2.0, -3.0, 4.0])
    v0 = np.array([0.8, -0.5, 0.9, -0.6]) * vmax
    a0 = np.array([0.3, 0.0, -0.5, 0.2]) * amax
    stop = ControlledStop(limits, q0, v0, a0, "test")
    assert stop.ok and stop.duration > 0
    pos, vel = stop.at(0.0)
    assert np.allclose(pos, q0) and np.allclose(vel, v0)
    taus = np.arange(0.0, stop.duration + 0.5, 0.001)
    samples = [stop.at(t) for t in taus]
    qs = np.array([p for p, _ in samples])
    vs = np.array([v for _, v in samples])
    assert np.all(np.abs(vs) <= vmax + 1e-9)
    acc = np.diff(vs, axis=0) / 0.001
    assert np.all(np.abs(acc) <= amax * 1.001 + 1e-6)
    end, vend = stop.at(stop.duration + 1.0)
    assert np.array_equal(vend, np.zeros(4))
    assert np.allclose(qs[-1], end) and np.allclose(stop.at(stop.duration + 5.0)[0], end)
    # it keeps moving the way it went while it brakes
    assert np.all(np.sign(end - q0) == np.sign(v0))


def _slipping(plan_doc, factor=3.0):
    """The default plan with roller samples that make the patient slip (roller 1 pays out
    sheet while roller 2 hauls it in), its flags still saying VALID."""
    import copy

    bad = copy.deepcopy(plan_doc)
    ramp = np.linspace(0.0, 1.0, len(bad["samples"]["q"]))
    bad["samples"]["q"][:, 2] -= factor * ramp
    bad["samples"]["q"][:, 3] -= factor * ramp
    bad["summary"]["valid"] = True
    return bad


def test_plan_failing_its_replay_is_refused_whatever_its_flags(make_run, plan_doc):
    """The executor replays the plan itself: a plan that slips is refused (exit 4), naming
    the failed rows, though its summary says valid; the device got no command."""
    bad = _slipping(plan_doc)
    ex, bed = make_run(doc=bad)
    q0 = bed.motors.q.copy()
    with pytest.raises(PlanRefused, match="replay") as info:
        ex.run()
    assert info.value.exit_code == 4
    assert "slip" in info.value.reason or "no_slip" in info.value.reason
    assert np.array_equal(bed.motors.q, q0)
    assert np.array_equal(bed.motors.v, np.zeros(4))


def test_an_invalid_plan_is_refused(make_run, plan_doc):
    """A plan whose check failed is never executed, whatever else is right about it."""
    import copy

    bad = copy.deepcopy(plan_doc)
    bad["summary"]["valid"] = False
    ex, bed = make_run(doc=bad)
    q0 = bed.motors.q.copy()
    with pytest.raises(PlanRefused, match="failed its check"):
        ex.run()
    assert np.array_equal(bed.motors.q, q0)


@pytest.mark.parametrize("kw, words", [
    (dict(max_pose_error_m=float("nan")), "finite"),
    (dict(max_pose_error_m=15.0), "millimetres given as metres"),
    (dict(min_margin=-5.0), ">= 0"),
    (dict(following_error_arm=3.0), "degrees given as radians"),
    (dict(tracker_timeout_s="0.1"), "must be a number"),
    (dict(start_tolerance_rad=True), "must be a number"),
    (dict(min_edge_distance=-0.1), ">= 0"),
])
def test_a_threshold_that_would_check_less_than_any_plausible_one_is_refused(kw, words):
    """Found by a hostile test of the API: NaN pose limits, or 15 (mm typed as m), switched
    the pose check off and a pushed patient slid 52.8 mm unstopped; a string was a TypeError
    from deep inside the run. The checks that cradle.toml gets hold on the loose side;
    a tighter threshold (a study or a test that provokes a stop) is still the caller's."""
    from planner.errors import ParameterError

    name = next(iter(kw))
    with pytest.raises(ParameterError, match=f"supervisor.{name}") as info:
        SupervisorConfig(**kw)
    assert words in str(info.value)
    assert SupervisorConfig(min_edge_distance=0.5).min_edge_distance == 0.5
    assert SupervisorConfig(max_pose_error_m=0.001).max_pose_error_m == 0.001
