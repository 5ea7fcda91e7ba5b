"""Re-planning the rest of a task after a slip (runtime.replan): the factor of safety the
held pose affords, the plan from the held state, the refusal, and the worker process."""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np
import pytest

from planner.planfile import plan_objects
from planner.tasks import Task
from runtime import replan
from runtime.replan import (
    MIN_REPLAN_FOS,
    SHARE,
    ReplanRefused,
    ReplanRequest,
    ReplanResult,
    ReplanWorker,
    as_tuple4,
    plan_rest,
    start_factor_of_safety,
)


@pytest.fixture(scope="module")
def shared_planner(planner, plan_doc):
    """plan_rest re-uses the session's planner (its NLP is built once) in this process."""
    assert planner.bed == plan_objects(plan_doc)[1]
    replan.use_planner(planner)
    return planner


def _held(plan_doc, fraction=0.45):
    """A mid-turn state of the plan: its pose and joints at ``fraction`` of its duration."""
    s = plan_doc["samples"]
    i = int(fraction * (len(s["t"]) - 1))
    return np.asarray(s["p"][i], float), np.asarray(s["q"][i], float)


def test_the_start_factor_of_safety_makes_the_margin_zero(shared_planner, plan_doc):
    """FoS_start = mu (pi - alpha) / |ln(T1/T2)| (2.44): with mu / FoS_start the margin at the
    pose is zero, with the plan's FoS it is what the statics say."""
    model = shared_planner.model
    patient = plan_objects(plan_doc)[0]
    p, _ = _held(plan_doc)
    fos = start_factor_of_safety(model, p, patient, patient.mu)
    assert 1.0 < fos < 50.0
    margin = model.statics(p[2], p[3], patient, mu_eff=patient.mu / fos).margin
    assert float(margin) == pytest.approx(0.0, abs=1e-12)
    # half the friction: half the factor of safety
    assert start_factor_of_safety(model, p, patient, 0.5 * patient.mu) == pytest.approx(0.5 * fos)


def _mu_for(shared_planner, plan_doc, p, fos_start):
    patient = plan_objects(plan_doc)[0]
    fos_at_mu = start_factor_of_safety(shared_planner.model, p, patient, patient.mu)
    return patient.mu * fos_start / fos_at_mu


@pytest.mark.slow
def test_the_rest_of_the_turn_is_planned_from_the_held_state(shared_planner, plan_doc):
    """From a mid-turn state of the plan, with the friction as planned (the pose affords the
    plan's FoS: the plan kept it there): a VALID plan of the same turn with the plan's FoS,
    starting at the held joints exactly and ending at the 30-degree goal."""
    p, q = _held(plan_doc)
    patient = plan_objects(plan_doc)[0]
    assert start_factor_of_safety(shared_planner.model, p, patient, patient.mu) > 1.5 / SHARE
    res = plan_rest(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), patient.mu))
    assert isinstance(res, ReplanResult) and res.goal == "task"
    assert res.factor_of_safety == 1.5
    doc = res.doc
    assert doc["summary"]["valid"] is True
    assert doc["patient"]["mu"] == pytest.approx(patient.mu)
    assert doc["limits"]["factor_of_safety"] == 1.5
    np.testing.assert_allclose(doc["samples"]["q"][0], q, atol=1e-9)
    assert doc["samples"]["p"][-1][2] == pytest.approx(math.radians(30.0), abs=1e-6)
    # the rest of the turn is shorter than the whole
    assert doc["summary"]["duration_s"] < plan_doc["summary"]["duration_s"]
    assert "mu = 0.200" in res.note and "factor of safety of 1.50" in res.note


@pytest.mark.slow
def test_a_goal_the_estimate_cannot_hold_gives_the_largest_turn_it_allows(shared_planner,
                                                                        plan_doc):
    """Early in the turn with a third of the planned friction: the 30-degree goal cannot be
    rested at with the plan's FoS, so the re-plan goes LARGEST_TURN_SHARE of the way from the
    held angle to the static turn limit (runtime.replan), further than half-way (what it did
    before), VALID, and says so."""
    p, q = _held(plan_doc, 0.1)
    patient = plan_objects(plan_doc)[0]
    mu = 0.35 * patient.mu
    res = plan_rest(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), mu))
    assert res.goal == "largest turn" and res.doc["summary"]["valid"] is True
    est, _, limits = plan_objects(res.doc)
    assert est.mu == pytest.approx(mu)
    task = Task.from_dict(res.doc["task"])
    full = dataclasses.replace(task, angle=math.radians(30.0))
    assert not shared_planner.rest.goal_rest_rows(full, est, limits, full.angle)[0]
    limit = shared_planner.rest.static_turn_limit(full, est, limits)
    held = abs(p[2])
    assert task.angle == pytest.approx(held + replan.LARGEST_TURN_SHARE * (limit - held),
                                       abs=math.radians(0.2))
    assert 0.5 * (held + math.radians(30.0)) + math.radians(3.0) < task.angle < limit
    assert res.doc["samples"]["p"][-1][2] == pytest.approx(task.angle, abs=1e-6)
    assert f"the largest turn the estimate allows, {math.degrees(task.angle):.1f} deg" in res.note


def test_a_held_pose_too_close_to_slip_is_not_replanned(shared_planner, plan_doc):
    """Where the held pose affords less than MIN_REPLAN_FOS / SHARE, nothing is planned: the
    refusal names the factor of safety and the friction."""
    p, q = _held(plan_doc)
    mu = _mu_for(shared_planner, plan_doc, p, 1.0)
    with pytest.raises(ReplanRefused) as info:
        plan_rest(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), mu))
    assert "factor of safety" in info.value.reason and f"{MIN_REPLAN_FOS:g}" in info.value.reason
    with pytest.raises(ReplanRefused, match="friction estimate"):
        plan_rest(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), float("nan")))
    # below any plausible patient's friction (a slip at 15 % of the planned 0.2): refused
    # by name, not "re-planning failed: ParameterError ... (a mistyped value?)"
    with pytest.raises(ReplanRefused, match=r"mu = 0.031, is below any plausible patient's"):
        plan_rest(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), 0.031))


def _answer_within(worker, seconds):
    """The worker's answer (:meth:`ReplanWorker.poll`) once it is there, at most ``seconds``
    [s] later (None if it is not)."""
    end = time.monotonic() + seconds
    answer = worker.poll()
    while answer is None and time.monotonic() < end:
        time.sleep(0.01)
        answer = worker.poll()
    return answer


def test_a_request_never_waits_for_a_busy_worker(plan_doc):
    """The worker reads its next message only when it is done with the one before, and a
    request (the whole plan) is larger than the pipe's buffer: with the worker stopped
    (SIGSTOP: busy, reading nothing), submit returns at once (it used to wait in the control
    loop as long as the worker was busy: 4.1 s on the serial bed, the watchdog tripped); the
    request is delivered and answered once the worker goes on."""
    import pickle
    import signal
    import threading

    p, q = _held(plan_doc)
    request = ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), float("nan"))
    assert len(pickle.dumps(request)) > 65536     # larger than a pipe's buffer (64 KiB)
    worker = ReplanWorker()
    worker.start()
    os.kill(worker._proc.pid, signal.SIGSTOP)
    try:
        done = threading.Event()

        def ask():
            for _ in range(3):
                worker.submit(request)
            done.set()

        threading.Thread(target=ask, daemon=True).start()
        assert done.wait(5.0), "submit waited for the stopped worker"
        assert worker.poll() is None                        # nothing answered yet
    finally:
        os.kill(worker._proc.pid, signal.SIGCONT)
    answer = _answer_within(worker, 60.0)
    assert isinstance(answer, ReplanRefused) and "friction estimate" in answer.reason
    worker.close()
    assert not worker.running


@pytest.mark.slow
def test_a_worker_killed_while_re_planning_leaves_the_bed_held(plan_doc):
    """The re-planning process SIGKILLed while the bed holds for its re-plan (virtual bed,
    35 % of the planned friction): the run ends stopped, naming the lost process, and
    nothing moves after the hold."""
    import signal

    from runtime.sim.scenario import Scenario
    from runtime.virtual_run import execute_on_virtual_bed

    killed = []

    def kill_the_worker(executor, t):
        worker = executor.replan_worker
        if (worker is not None and worker.pending and executor.awaiting == "re-plan"
                and not killed):
            os.kill(worker._proc.pid, signal.SIGKILL)
            killed.append(t)

    run = execute_on_virtual_bed(plan_doc, dataclasses.replace(Scenario.demo(), mu_factor=0.35),
                                 tick_hook=kill_the_worker)
    s = run.summary
    assert killed and s["slip_detected"] is True and s["replans"] == 0
    assert s["outcome"] == "stopped" and "the re-planning process ended" in s["replan_refused"]
    assert "plan the rest by hand" in s["halt_reason"] and s["limit_violations"] == 0
    q = np.array([r["q_cmd"] for r in run.log[-20:]])
    assert np.abs(q - q[0]).max() == 0.0


def test_a_closed_worker_started_again_answers(plan_doc):
    """close() ends the writer thread of that process; a submit after it starts a new
    process whose requests are delivered and answered (a refusal here: no usable estimate)."""
    p, q = _held(plan_doc)
    request = ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), float("nan"))
    worker = ReplanWorker()
    for _ in range(2):
        worker.submit(request)
        answer = _answer_within(worker, 60.0)
        assert isinstance(answer, ReplanRefused) and "friction estimate" in answer.reason
        worker.close()
        assert not worker.running


def test_the_worker_process_answers_and_its_refusals_travel_whole(plan_doc, shared_planner):
    """Through the real process (python -m runtime.replan), started ahead of need and at a
    lower scheduling priority, as on the serial bed: a refusal
    comes back as the same exception with its reason, poll() does not block (and skips the
    answer of the warm-up), and the worker closes."""
    p, q = _held(plan_doc)
    mu = _mu_for(shared_planner, plan_doc, p, 1.0)
    worker = ReplanWorker(niceness=replan.WORKER_NICENESS)     # as on the serial bed
    try:
        assert worker.poll() is None and not worker.pending
        worker.start(plan_objects(plan_doc)[1])       # its planner built ahead of need
        assert worker._proc is not None                # behind the control loop's priority
        deadline = time.monotonic() + 30.0
        while os.getpriority(os.PRIO_PROCESS, worker._proc.pid) == os.nice(0) and \
                time.monotonic() < deadline:
            time.sleep(0.01)
        assert os.getpriority(os.PRIO_PROCESS, worker._proc.pid) == \
            min(19, os.nice(0) + replan.WORKER_NICENESS)
        worker.submit(ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), mu))
        assert worker.pending
        deadline = time.monotonic() + 120.0
        answer = None
        while answer is None and time.monotonic() < deadline:
            answer = worker.poll()
            time.sleep(0.05)
        assert isinstance(answer, ReplanRefused)
        assert "factor of safety" in answer.reason
        assert answer.one_line().count("no re-plan after the slip") == 1
        assert not worker.pending and worker.running
    finally:
        worker.close()
    assert not worker.running


def test_the_relief_target_is_less_tilt_and_restores_the_margin(shared_planner, plan_doc):
    """From a pose whose margin with the estimated friction and the plan's FoS is negative,
    the relief target has that margin (RELIEF_MARGIN above zero, the model's pose being
    the measured one here), turns back (less tilt) within RELIEF_MAX_PHI, keeps the centre's
    x and the sheet angle in range; a pose that has the margin needs no relief."""
    from runtime.replan import RELIEF_MARGIN, RELIEF_MAX_PHI, relief_target

    model = shared_planner.model
    patient, _, limits = plan_objects(plan_doc)
    p, _ = _held(plan_doc, 0.6)
    fos_at_mu = start_factor_of_safety(model, p, patient, patient.mu)
    est = dataclasses.replace(patient, mu=patient.mu * 1.2 / fos_at_mu)   # affords FoS 1.2
    target = relief_target(model, p, p, est, limits, 1.5)
    assert target is not None
    margin = float(model.statics(target[2], target[3], est, mu_eff=est.mu / 1.5).margin)
    assert margin >= RELIEF_MARGIN - 1e-6
    assert 0.0 < p[2] - target[2] <= RELIEF_MAX_PHI + 1e-12      # a left turn: less tilt
    assert target[0] == p[0]
    assert limits.alpha_min <= target[3] <= limits.alpha_max
    assert relief_target(model, p, p, patient, limits, 1.5) is None   # the planned friction


def test_a_plan_is_taken_as_verified_only_if_its_check_was_verify_plans_replay(turn_plan):
    """replayed_as_verified: the default turn, just planned, was checked exactly as
    verify_plan replays its document (its samples, patient, bed, limits and rows); with other
    limits or patient, or a document whose samples are not the ones its check replayed, it
    was not (then plan_rest replays it through verify_plan)."""
    from planner.params import Bed, Limits, Patient
    from planner.plan import Plan
    from runtime.replan import replayed_as_verified

    assert replayed_as_verified(turn_plan, Patient(), Bed(), Limits())
    assert not replayed_as_verified(turn_plan, Patient(), Bed(), Limits(factor_of_safety=2.0))
    assert not replayed_as_verified(turn_plan, Patient(mu=0.1), Bed(), Limits())
    other = dict(turn_plan.doc, samples=dict(turn_plan.doc["samples"]))
    other["samples"]["p_replayed"] = other["samples"]["p_replayed"].copy()
    assert not replayed_as_verified(Plan(other, turn_plan.report), Patient(), Bed(), Limits())


@pytest.mark.slow
def test_the_rest_with_fewer_knots_warm_or_cold_is_valid_and_verified_once(shared_planner,
                                                                          plan_doc):
    """From the mid-turn state with the planned friction: the re-plan at REST_INTERVALS knots
    (the default), at 100 and warm-started from the running plan's rest are
    each VALID by a fresh replay of their document (what verify_plan does) with the FoS
    plan_rest chose, the default verified by its own check (no second replay) with the very
    figures a fresh replay gives; fewer knots (smoothed through as many segments) change the
    rest's duration by less than 5 %, and the warm start finds the same plan as the cold one
    (duration to 1e-4, the same goal pose)."""
    from planner.checker import check_document
    from runtime.replan import REST_INTERVALS
    from runtime.supervisor import verify_plan

    p, q = _held(plan_doc)
    patient = plan_objects(plan_doc)[0]
    request = ReplanRequest(plan_doc, as_tuple4(p), as_tuple4(q), patient.mu)
    cold = plan_rest(request)
    full = plan_rest(request, rest_intervals=100)
    warm = plan_rest(request, warm_start=True)
    assert cold.timings["knots"] == [REST_INTERVALS] and full.timings["knots"] == [100]
    for res in (cold, full, warm):
        assert res.goal == "task" and res.factor_of_safety == 1.5
        assert res.timings["verified_by"] == "the plan's check"
        rep = check_document(res.doc, shared_planner.model)
        assert rep.valid and res.doc["summary"]["valid"] is True
        assert res.doc["limits"]["factor_of_safety"] == 1.5
        for key, value in rep.to_dict().items():
            if key != "violations":
                assert res.doc["check"][key] == pytest.approx(value, abs=1e-9), key
        verify_plan(res.doc, shared_planner.model)
        np.testing.assert_allclose(res.doc["samples"]["q"][0], q, atol=1e-9)
    d_cold, d_full = cold.doc["summary"]["duration_s"], full.doc["summary"]["duration_s"]
    assert abs(d_cold / d_full - 1) < 0.05
    assert warm.doc["summary"]["duration_s"] == pytest.approx(d_cold, rel=1e-4)
    np.testing.assert_allclose(warm.doc["samples"]["p"][-1], cold.doc["samples"]["p"][-1],
                               atol=1e-6)


def test_the_relief_move_is_worked_out_in_the_worker_and_fed_forward(shared_planner, plan_doc):
    """A relief request (held pose and joints, the estimated friction): the move's path
    starts at the held pose and ends at relief_target's pose (from the model's pose for the
    held joints), in at least RELIEF_MIN_S, smoothly (zero speed at both ends); its joint
    increments start at zero and are the inverse kinematics along the path on the held
    sheet state. With the planned friction there is no move, and the note says why. The same
    request through the real worker process gives the same move."""
    import time

    from planner.tasks import start_of_measured
    from runtime.replan import RELIEF_MIN_S, ReliefMove, ReliefRequest, relief_move, relief_target

    model = shared_planner.model
    patient, bed, limits = plan_objects(plan_doc)
    p, q = _held(plan_doc, 0.6)
    fos_at_mu = start_factor_of_safety(model, p, patient, patient.mu)
    mu_est = patient.mu * 1.2 / fos_at_mu                        # affords FoS 1.2
    request = ReliefRequest(plan_doc, as_tuple4(p), as_tuple4(q), mu_est)
    move = relief_move(request)
    assert move.moves
    t, path, dq = (np.asarray(x, float) for x in (move.t, move.p, move.dq))
    est = dataclasses.replace(patient, mu=mu_est)
    p_model = start_of_measured(p, q, est, model).p
    assert np.allclose(path[0], p) and np.allclose(path[-1], relief_target(
        model, p, p_model, est, limits, limits.factor_of_safety), atol=1e-9)
    assert t[0] == 0.0 and t[-1] >= RELIEF_MIN_S and np.all(np.diff(t) > 0)
    span = np.abs(path[-1] - path[0]).max()
    assert np.abs(path[1] - path[0]).max() <= 2e-3 * span      # at rest at both ends
    assert np.abs(path[-1] - path[-2]).max() <= 2e-3 * span
    assert np.all(dq[0] == 0.0)
    sheet = model.sheet_for(p, q, est)
    for k in (len(t) // 2, len(t) - 1):
        assert np.allclose(q + dq[k], model.inverse_kinematics(path[k], sheet, est), atol=1e-9)
    none = relief_move(ReliefRequest(plan_doc, as_tuple4(p), as_tuple4(q), patient.mu))
    assert not none.moves and none.t is None and "margin" in none.note

    worker = ReplanWorker()
    try:
        worker.submit(request)
        deadline, answer = time.monotonic() + 120.0, None
        while answer is None and time.monotonic() < deadline:
            answer = worker.poll()
            time.sleep(0.05)
    finally:
        worker.close()
    assert isinstance(answer, ReliefMove)
    assert np.allclose(np.asarray(answer.dq, float), dq, atol=1e-12)



def test_compile_ahead_compiles_the_re_plan_nlps_the_worker_only_loads(tmp_path, monkeypatch):
    """Before a motion on the serial bed the NLPs a re-plan solves are compiled into the
    cache (the re-planning process never compiles, :func:`runtime.replan._planner`), with
    progress; a compiler that fails leaves the interpreted NLP and says why; with code
    generation off nothing is tried. (A real compile takes about 30 s whatever the knot
    count, so here the compiler fails at once: ``tests/planner/test_nlp_codegen.py``
    compiles and loads for real.) Small knot counts stand in for 50 and 100."""
    from planner.params import Bed

    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path))
    monkeypatch.setenv("CRADLE_NLP_CODEGEN", "1")
    monkeypatch.setenv("CC", "false")
    monkeypatch.setattr(replan, "REST_INTERVALS", 3)
    monkeypatch.setattr(replan, "FALLBACK_INTERVALS", 4)
    said: list[str] = []
    got = replan.compile_ahead(Bed(), said.append)
    assert sorted(got) == [3, 4]
    assert all(v.startswith("compile failed") for v in got.values())
    compiling = [m for m in said if m.startswith("compiling")]
    assert [m.split("(")[1].split(" ")[0] for m in compiling] == ["3", "4"]
    failed = [m for m in said if m.startswith("the NLP is not compiled (compile failed")]
    assert len(failed) == 2 and len(said) == 4      # each failure said, and why
    assert all(m.endswith("(for a re-plan after a slip)") for m in said)
    monkeypatch.setenv("CRADLE_NLP_CODEGEN", "0")
    assert replan.compile_ahead(Bed(), said.append) == {}
    assert len(said) == 4


def test_compile_ahead_is_done_once_per_process_when_it_succeeds(tmp_path, monkeypatch):
    """A schedule runs compile_ahead before each motion: once the NLPs are there, the later
    calls build nothing (they cost 0.3 s each otherwise)."""
    from planner.params import Bed

    monkeypatch.setenv("CRADLE_NLP_CODEGEN", "1")
    monkeypatch.setattr(replan, "_COMPILED_AHEAD", {(Bed(), replan.REST_INTERVALS,
                                                     replan.FALLBACK_INTERVALS): {50: "cache"}})
    monkeypatch.setenv("CC", "false")
    monkeypatch.setenv("CRADLE_CACHE_DIR", str(tmp_path))
    assert replan.compile_ahead(Bed(), print) == {50: "cache"}
    assert list(tmp_path.iterdir()) == []        # nothing built, nothing compiled


PARENT = """
import sys, time
from planner.params import Bed
from runtime.replan import ReplanWorker
w = ReplanWorker(niceness=10)
w.start(Bed())                      # the worker builds its planners: busy for seconds
print(w._proc.pid, flush=True)
time.sleep(60)
"""


def _alive(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie, ended but not yet reaped, does not)."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            return fh.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not os.path.isdir("/proc"), reason="reads /proc")
def test_a_worker_ends_with_the_process_it_serves():
    """The executor SIGKILLed while its re-planning worker builds its planners: the worker
    ends within a second (before, it built on orphaned, at full speed on one of the two
    cores beside the next run's control loop, for more than 12 s)."""
    import signal
    import subprocess
    import sys

    parent = subprocess.Popen([sys.executable, "-c", PARENT], stdout=subprocess.PIPE, text=True)
    try:
        assert parent.stdout is not None
        worker = int(parent.stdout.readline())
        time.sleep(0.5)
        assert _alive(worker)                     # busy building
        parent.send_signal(signal.SIGKILL)
        parent.wait(timeout=10)
        end = time.monotonic() + 3.0
        while time.monotonic() < end and _alive(worker):
            time.sleep(0.02)
        assert not _alive(worker), "the worker outlived the process it serves"
    finally:
        parent.kill()
        parent.wait()


HELD_AFTER_A_SLIDE = ((0.021761027623949596, 0.1329964885318304, 0.06042654292863513,
                       1.4728835877580124),
                      (2.1362469060929947, 1.105437993906339, -0.2695971377045975,
                       -2.564048872717172), 0.07062216044729873)
"""A held state, ``(p, q, mu_estimate)``, after a slip on the default turn (the virtual
bed, a sheet without kinetic drop at 35 % of the planned friction, the patient 10 %
smaller, seed 0): its largest turn's NLP solution has a theta1 rate 1.002 times its limit
between two of its 30 knots."""


@pytest.mark.slow
def test_a_sub_knot_above_a_rate_limit_does_not_cost_the_re_plan_its_knots(shared_planner,
                                                                          plan_doc):
    """Where the motion between the NLP's knots rides above a joint's rate limit, the
    smoothing goes through the knots alone (planner.strategies.optimal.SMOOTHING_CHOICE):
    the re-plan plans the largest turn with its first knots (REST_INTERVALS; and with 30,
    where this was found) in one attempt (through the refined motion alone it failed three
    checks at 30 knots and fell back to 100 knots, 2.2 s)."""
    from runtime.replan import REST_INTERVALS

    p, q, mu = HELD_AFTER_A_SLIDE
    for knots in dict.fromkeys((REST_INTERVALS, 30)):
        res = plan_rest(ReplanRequest(plan_doc, p, q, mu), rest_intervals=knots)
        assert res.goal == "largest turn" and res.timings["knots"] == [knots]
        assert res.doc["summary"]["attempts"] == 1 and res.doc["summary"]["valid"]
        assert res.doc["summary"]["time_scale"] < 1.2


def test_a_relief_asked_for_during_the_warm_up_is_answered_before_it_ends(shared_planner,
                                                                           plan_doc,
                                                                           monkeypatch):
    """The worker's loop (serve, over in-memory pipes): a relief that arrives while the
    worker warms up its planners is answered at once, the warm-up going on beside it, and
    "warm" comes once the warm-up is done. Before, the messages were taken in order: on
    the serial bed with the interpreted NLP the bed held 22-58 s after a slip for the
    relief, behind the building of both planners."""
    import io

    from runtime.replan import ReliefMove, ReliefRequest

    bed = plan_objects(plan_doc)[1]
    p, q = _held(plan_doc)
    events = []

    def slow_planner(b, n):                       # the warm-up's planners: taking a while
        events.append(f"planner {n}")
        time.sleep(0.5)
    monkeypatch.setattr(replan, "_planner", slow_planner)
    msgs = [("warm", bed), ("relief", ReliefRequest(plan_doc, as_tuple4(p), as_tuple4(q),
                                                    0.5 * plan_objects(plan_doc)[0].mu))]
    requests = io.BytesIO()
    for m in msgs:
        replan.write_message(requests, m)

    class Answers(io.BytesIO):
        def flush(self):
            events.append("answer")

    out = Answers()
    replan.serve(io.BytesIO(requests.getvalue()), out)
    import threading

    for th in threading.enumerate():          # the warm-up goes on beside: its end
        if th.name == "warm-up":
            th.join(10.0)
    answers = list(replan.read_messages(io.BytesIO(out.getvalue())))
    assert isinstance(answers[0], ReliefMove) and answers[1:] == ["warm"]
    assert events.index("answer") < events.index(f"planner {replan.FALLBACK_INTERVALS}")
    assert events[-1] == "answer" and events.count("answer") == 2
    assert events.count(f"planner {replan.REST_INTERVALS}") == 1


@pytest.mark.slow
def test_a_patient_held_below_the_clearance_after_a_slip_is_re_planned(plan_doc):
    """Found in session 26 on the virtual bed (the demo scenario with the centre of mass
    (1, -1) cm off): the sheet slipped 36.6 mm near the turn's end, the held body hung
    about 4 mm above the mattress by the model (the clearance 10 mm), and every re-plan,
    the return to supine too, was refused ("the start pose is infeasible; binding limits:
    clearance"): the bed held the patient tilted, "plan the rest by hand", which
    ``cradle plan --from-log`` refused as well. Now the rest is planned no lower than the
    body hangs (planner.feasibility.RestChecks.start_clearance_limits), its replay judged
    the same way, and the turn completes at its goal with no limit violated."""
    from runtime.sim.scenario import Scenario
    from runtime.virtual_run import execute_on_virtual_bed

    sc = dataclasses.replace(Scenario.demo(), com_offset=(0.01, -0.01))
    s = execute_on_virtual_bed(plan_doc, sc).summary
    assert s["slip_detected"] and s["outcome"] == "replanned", s["halt_reason"]
    assert s["replans"] == 1 and "re-planned the turn" in s["replan_notes"][0]
    assert s["final_error_mm"] < 1.0 and s["limit_violations"] == 0
    assert s["max_slip_mm"] == pytest.approx(38.6, abs=1.0)       # the onset's, no more
