"""The slip observer: exact on the model's own states, silent without slip under the
mismatches of the issue, quick and right about the friction when the sheet slides."""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest

from planner.params import Limits, Patient
from planner.tasks import Task, hang_height
from runtime.sim.scenario import Scenario
from runtime.slip_observer import SlipObserver, friction_for_the_model
from runtime.virtual_run import execute_on_virtual_bed


def test_the_raw_slip_is_the_sheet_moved_between_the_sides(model, forward, patient, bed):
    """On the model's own states (no noise, no mismatch): a sheet shifted by ``delta`` from
    side 2 to side 1 (as the forward model slips) reads as ``s = delta``."""
    phi = math.radians(15.0)
    p = np.array([0.0, hang_height(patient, bed, Limits(), phi), phi, math.radians(80.0)])
    sheet = model.reference_sheet(p, patient, Limits())
    q = model.inverse_kinematics(p, sheet, patient)
    obs = SlipObserver(bed, patient.vector())
    obs.update(0.0, p, q)
    for delta in (0.002, -0.01, 0.03):
        shifted = sheet + np.array([delta, -delta])
        res = forward.solve(q, shifted, patient, p)      # where the body hangs on it
        lv = obs.observe(res.p[:3], q, obs.pv)[0]
        s = 0.5 * float((np.asarray(lv).ravel() - obs.l0) @ np.array([1.0, -1.0]))
        assert s == pytest.approx(delta, abs=1e-9)


@pytest.fixture(scope="module")
def runs(plan_doc, demo_qp_run):
    """The default turn on the virtual bed (kinetic friction 0.8, a stretching sheet) under
    the demo's noise, latency and push, for a few true patients (the demo patient's run is
    the session's demo_qp_run: the same call, tests/runtime/conftest.py)."""
    cases = {
        # the friction as planned: these patients do not slip (measured: 0.0 mm)
        # (without the push: 6 N m moves a 60 kg patient 15 mm off the plan, and the
        # supervisor's pose check stops that run; no slip)
        "smaller, lighter": dataclasses.replace(Scenario.demo(), mu_factor=1.0, a_factor=0.9,
                                                b_factor=0.9, mass_factor=0.8, seed=3,
                                                disturbances=()),
        "larger, heavier, com off": dataclasses.replace(Scenario.demo(), mu_factor=1.0,
                                                        a_factor=1.1, b_factor=1.1,
                                                        mass_factor=1.2,
                                                        com_offset=(0.01, -0.01), seed=5),
        "friction 35 %": dataclasses.replace(Scenario.demo(), mu_factor=0.35),
        "friction 50 %, larger": dataclasses.replace(Scenario.demo(), mu_factor=0.5,
                                                     a_factor=1.1, b_factor=1.1),
    }
    runs = {"demo": demo_qp_run}
    runs.update({k: execute_on_virtual_bed(plan_doc, sc) for k, sc in cases.items()})
    runs["friction 50 %, larger, no re-plan"] = execute_on_virtual_bed(
        plan_doc, cases["friction 50 %, larger"], replan_on_slip=False)
    runs["kinetic = static, friction 35 %, no re-plan"] = execute_on_virtual_bed(
        plan_doc, dataclasses.replace(Scenario.demo(), mu_factor=0.35, mu_kinetic_factor=1.0),
        replan_on_slip=False)
    runs["kinetic = static, friction 35 %, tracker 20 Hz, no re-plan"] = execute_on_virtual_bed(
        plan_doc, dataclasses.replace(Scenario.demo(), mu_factor=0.35, mu_kinetic_factor=1.0,
                                      tracker_rate_hz=20.0), replan_on_slip=False)
    runs["friction 35 %, smaller, seed 3, no re-plan"] = execute_on_virtual_bed(
        plan_doc, dataclasses.replace(Scenario.demo(), mu_factor=0.35, a_factor=0.9,
                                      b_factor=0.9, seed=3), replan_on_slip=False)

    def operator(executor, t):      # the operator's stop while the bed holds for the re-plan
        worker = executor.replan_worker
        if worker is not None and worker.pending and executor.awaiting == "re-plan":
            executor.supervisor.request_stop("operator stop (test)")

    runs["friction 35 %, operator stop while re-planning"] = execute_on_virtual_bed(
        plan_doc, cases["friction 35 %"], tick_hook=operator)
    return runs


@pytest.mark.slow
@pytest.mark.parametrize("case", ["demo", "smaller, lighter", "larger, heavier, com off"])
def test_no_detection_without_slip(runs, case):
    s = runs[case].summary
    assert s["max_slip_mm"] == 0.0
    assert s["slip_detected"] is False and s["outcome"] == "completed"
    est = [abs(r["slip_est_mm"]) for r in runs[case].log if r["slip_est_mm"] is not None]
    assert max(est) < 10.0


@pytest.mark.slow
def test_a_noisy_tracker_raises_the_step_level_instead_of_an_alarm(plan_doc):
    """Found by a hostile test: a tracker four times as noisy as the demo's (2 mm) set off
    the step test, fixed at 6 mm, in 3 of 4 seeded runs without slip (seeds 0, 2, 3): a
    friction estimated at 0.035-0.094 against the true 0.2, a relief and a re-plan that
    left the patient 2 cm off the centre line. The level now rises with the noise the
    observer measures (five standard deviations of a record's difference): none of those
    alarms; the same tracker still sees a slip at half the friction at its onset, the
    friction estimated within 10 %."""
    from runtime.slip_observer import STEP_THRESHOLD_M

    noisy = Scenario(tracker_noise_pos_m=0.002, tracker_noise_phi=math.radians(0.1))
    seen: dict = {}

    def hook(ex, t):
        seen["level"] = ex.observer.step_threshold

    for seed in (0, 2, 3):
        seen.clear()
        run = execute_on_virtual_bed(plan_doc, dataclasses.replace(noisy, seed=seed),
                                     tick_hook=hook)
        assert run.summary["slip_detected"] is False and run.summary["outcome"] == "completed"
        assert seen["level"] > 1.3 * STEP_THRESHOLD_M
    slip = execute_on_virtual_bed(plan_doc, dataclasses.replace(
        Scenario.demo(), tracker_noise_pos_m=0.002, mu_factor=0.5)).summary
    onset_run = execute_on_virtual_bed(plan_doc, dataclasses.replace(
        Scenario.demo(), mu_factor=0.5), replan_on_slip=False).summary
    assert slip["slip_detected"] is True and slip["slip_explained"] is True
    assert abs(slip["slip_detected_at_s"] - onset_run["slip_detected_at_s"]) <= 0.05
    assert slip["mu_estimate"] == pytest.approx(0.1, rel=0.1)


@pytest.mark.slow
@pytest.mark.parametrize("case, mu_factor, goal_deg, min_fos", [
    ("friction 35 %", 0.35, None, 1.40), ("friction 50 %, larger", 0.5, 30.0, 1.45)])
def test_slip_is_detected_at_once_and_the_friction_estimated(runs, plan_doc, case, mu_factor,
                                                            goal_deg, min_fos):
    """Detected within five ticks of the onset, the friction estimated within 10 %; the bed
    stops, relieves, holds, re-plans the rest of the turn with the estimate and the plan's
    FoS or what the held pose affords (runtime.replan) and completes it: at half the planned
    friction the 30-degree goal, at 35 % (30 degrees cannot be held with FoS 1.5) the
    largest turn the estimate allows (0.9 of the way to the static limit; half-way before,
    17.8-18.6 deg); within millimetres, no limit broken, no jump in the command at the
    switch. From the stop on, no more slip (the stop turned the joints towards more margin
    first, runtime.slip_stop; a relief tracked by the QP once wound the sheet against the
    push at 35 %: a second onset, 19 mm more)."""
    run = runs[case]
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["slip_detected"] is True and s["slip_explained"] is True
    assert 0.0 <= s["slip_detected_at_s"] - onset <= 0.05          # within five ticks
    mu_true = plan_doc["patient"]["mu"] * mu_factor
    assert s["mu_estimate"] == pytest.approx(mu_true, rel=0.10)
    assert s["limit_violations"] == 0
    assert s["outcome"] == "replanned" and s["replans"] == 1 and s["halted"] is False
    note = s["replan_notes"][0]
    assert "re-planned" in note
    fos = float(re.search(r"factor of safety of ([0-9.]+)", note).group(1))
    assert min_fos <= fos <= 1.5, note
    # the hold lasts as long as the re-plan really takes (wall time), so the tracker noise
    # after it is drawn differently from run to run: measured 0.1 to 1.3 mm
    assert s["final_error_mm"] < 2.5 and s["final_error_deg"] < 0.2
    if goal_deg is None:        # the largest turn the estimate allows (measured 25.7 deg)
        goal_deg = float(re.search(r"the largest turn the estimate allows, ([0-9.]+) deg",
                                   note).group(1))
        assert 24.0 < goal_deg < 28.5
    assert run.log[-1]["p_true"][2] == pytest.approx(math.radians(goal_deg), abs=math.radians(0.5))
    states = [r["state"] for r in run.log]
    # the relief move, worked out in the worker: none, because the slip's stop has already
    # turned the joints towards more margin (runtime.slip_stop) and the held pose has it
    # (with the plain stop, at 35 % the held pose lacked it and a relief move followed)
    relief = states.index("holding (relief)")
    assert states.index("stopping") < relief < states.index("holding (re-planning)")
    assert "relieving" not in states
    assert run.log[-1]["slip_total"] - run.log[relief]["slip_total"] < 1e-4
    switch = next(i for i, r in enumerate(run.log) if "replan" in r)
    assert states[switch + 1] == "tracking"
    q = np.array([r["q_cmd"] for r in run.log[switch - 5:switch + 5]])
    vmax = np.array([Limits().theta_rate] * 2 + [Limits().gamma_rate] * 2)
    assert np.all(np.abs(np.diff(q, axis=0)) <= vmax * 0.01 + 1e-9)   # within the speed limits


@pytest.mark.slow
def test_a_slip_the_mismatch_fit_absorbs_is_seen_by_the_step_test(runs):
    """Below MU_FLOOR (35 % of the planned 0.2 is 0.07) the mismatch fit runs while the
    sheet slides; for the 10 % smaller patient of seed 3 it absorbed the slip (the residual
    fell from 12.4 to 3.4 mm while the sheet slid 29 mm) and only the pose check stopped the
    run. The onset's step (11.9 mm within 30 ms) is slip at once."""
    run = runs["friction 35 %, smaller, seed 3, no re-plan"]
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["slip_detected"] is True and "slip detected" in s["halt_reason"]
    assert 0.0 <= s["slip_detected_at_s"] - onset <= 0.03
    assert s["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.10)


@pytest.mark.slow
@pytest.mark.parametrize("mu_factor", [0.15, 0.3])
def test_an_onset_whose_jump_the_fit_explains_away_is_seen_by_the_raw_step(plan_doc, mu_factor):
    """Found in session 20: at 15 to 30 % of the planned friction the onset came early in
    the turn, the fit's regressors jumped with the pose and explained most of the raw
    jump away (30 %: 10.0 of 16.6 mm; the fit-corrected step read 4.7 mm), and the 15 mm
    pose check stopped the turn first: a plain stop and no onset in the log (24 of 36 runs
    at 15-30 %, 90-110 % size, 3 seeds). The raw step is slip at once: detected within 30
    ms of the onset, the stop towards margin, the friction right. Measured on this plan:
    at 15 % 26.9 mm and not detected before, 16.0 mm now; at 30 % detected before and now
    (21.5 mm), kept as a guard."""
    sc = dataclasses.replace(Scenario.demo(), mu_factor=mu_factor)
    run = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False)
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["slip_detected"] is True and "slip detected" in s["halt_reason"]
    assert 0.0 <= s["slip_detected_at_s"] - onset <= 0.03 + 1e-9
    assert s["mu_estimate"] == pytest.approx(mu_factor * 0.2, rel=0.10)
    assert s["max_slip_mm"] < 24.0 if mu_factor == 0.3 else s["max_slip_mm"] < 19.0


@pytest.mark.slow
def test_a_slide_without_a_jump_is_seen_by_the_slide_test(runs):
    """Kinetic friction equal to static: at the onset the sheet does not jump, it slides on
    as the rollers wind (about 0.4 mm a tick at 35 % of the planned friction). The CUSUM
    alone never saw it (the pose check stopped the run at 16 mm of pose error, the sheet
    had slid 57 mm); the slide test does within a fifth of a second (measured 0.18 s, at
    8.1 mm: below MU_FLOOR the mismatch fit runs on and takes up part of the slide), with
    the friction right; the stop ends it (measured 14.3 mm in all)."""
    run = runs["kinetic = static, friction 35 %, no re-plan"]
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["slip_detected"] is True and "slip detected" in s["halt_reason"]
    assert 0.0 <= s["slip_detected_at_s"] - onset <= 0.2
    at_detection = next(r["slip_total"] for r in run.log if r["slip_detected"])
    assert at_detection < 0.012
    assert s["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.05)
    assert s["max_slip_mm"] < 20.0


@pytest.mark.slow
def test_a_slide_under_a_noisier_tracker_is_seen_by_the_long_slide_test(plan_doc):
    """Found in session 24: with the tracker's noise twice the demo's (1 mm), the short
    slide test's level (4.5 mm in 100 ms) was above what this slide rises in 100 ms (3-4
    mm), and nothing saw it until the pose check stopped the turn at 16 mm of pose error,
    the sheet having slid 49 mm, the stop naming "the patient slipping or pushed, or the
    tracker off the chest?". The long slide test (300 ms, means of five) sees it within a
    centimetre, with the friction right (measured: 13.9 mm of slip in all, median of 9
    runs, against 44.3)."""
    from runtime.slip_observer import SLIDE_LONG_WINDOW_S

    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.35, mu_kinetic_factor=1.0,
                             tracker_noise_pos_m=0.001, tracker_noise_phi=math.radians(0.2))
    run = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False)
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["halt_reason"].startswith("slip detected")
    assert 0.0 <= s["slip_detected_at_s"] - onset <= SLIDE_LONG_WINDOW_S
    at_detection = next(r["slip_total"] for r in run.log if r["slip_detected"])
    assert at_detection < 0.010
    assert s["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.05)
    assert s["max_slip_mm"] < 20.0


@pytest.mark.slow
@pytest.mark.parametrize("task, patient", [
    (Task.supine("left", 40.0), Patient()),
    (Task.recenter(0.08), Patient()),
    (Task.turn("right", 50.0), Patient(a=0.22, b=0.13, mass=110.0)),
], ids=["supine from 40", "recenter", "large patient, right 50"])
def test_no_detection_without_slip_on_other_tasks(planner, task, patient):
    """The tests were set on the default left turn; other tasks and patients under the
    demo's mismatch, noise, latency and push do not slip and raise no alarm (measured: 0 of
    66 runs of 11 tasks and patients, 6 seeds each, with and without the push)."""
    run = execute_on_virtual_bed(planner.plan(task, patient, Limits()), Scenario.demo(),
                                 replan_on_slip=False)
    s = run.summary
    assert s["max_slip_mm"] == 0.0
    assert s["slip_detected"] is False and s["outcome"] == "completed"


@pytest.mark.slow
def test_the_slide_test_runs_with_a_slower_tracker(runs):
    """At 20 Hz the 100 ms window holds two or three records, fewer than the two means of
    three need: the window then reaches back six records (250 ms). Without that the slide
    test never ran and nothing saw this slide before the pose check (measured on 5 seeds of
    each of 35 and 50 % of the planned friction: 0 of 10 detected; with it, 6.9 and 12.2 mm
    median, and 0 alarms on 40 runs without slip)."""
    s = runs["kinetic = static, friction 35 %, tracker 20 Hz, no re-plan"].summary
    assert s["slip_detected"] is True and "slip detected" in s["halt_reason"]
    log = runs["kinetic = static, friction 35 %, tracker 20 Hz, no re-plan"].log
    assert next(r["slip_total"] for r in log if r["slip_detected"]) < 0.012
    assert s["mu_estimate"] == pytest.approx(0.35 * 0.2, rel=0.05)


def test_a_record_is_paired_with_the_joints_of_its_own_time(plan_doc, bed, patient):
    """Along the planned turn (no slip, the model's own states), a pose read 20 ms late
    with the joints of its time leaves the sheet where it was; with the present joints it
    reads as a slide of a third of a millimetre (the tracker's latency on the virtual bed)."""
    samples = plan_doc["samples"]
    t, P, Q = (np.asarray(samples[k], float) for k in ("t", "p", "q"))
    lag = int(round(0.02 / (t[1] - t[0])))
    obs = SlipObserver(bed, patient.vector())

    def raw_slip(p, q):
        lv = np.asarray(obs.observe(p[:3], q, obs.pv)[0]).ravel()
        return lv

    l0 = raw_slip(P[0], Q[0])
    paired = [0.5 * abs(float((raw_slip(P[i - lag], Q[i - lag]) - l0) @ [1.0, -1.0]))
              for i in range(lag, len(t))]
    present = [0.5 * abs(float((raw_slip(P[i - lag], Q[i]) - l0) @ [1.0, -1.0]))
               for i in range(lag, len(t))]
    assert max(paired) < 1e-6
    assert max(present) > 2e-4


def test_a_record_read_twice_is_seen_once(model, patient, bed):
    phi = math.radians(10.0)
    p = np.array([0.0, hang_height(patient, bed, Limits(), phi), phi, math.radians(85.0)])
    sheet = model.reference_sheet(p, patient, Limits())
    q = model.inverse_kinematics(p, sheet, patient)
    obs = SlipObserver(bed, patient.vector())
    first = obs.update(0.00, p, q, sample_t=0.00)
    again = obs.update(0.01, p + 0.01, q, sample_t=0.00)    # the same record, a tick later
    assert again is first and obs._n == 1
    later = obs.update(0.02, p, q, sample_t=0.02)
    assert later is not first and obs._n == 2


def test_the_noise_is_measured_from_second_differences():
    """White noise of 0.3 mm on a slide of 1 mm a record and a slow drift: the estimate is
    the noise's (a steady slide or a drift cancels in the second difference)."""
    rng = np.random.default_rng(4)
    obs = SlipObserver.__new__(SlipObserver)
    obs._raw, obs._noise_n, obs._noise_var = [], 0, 0.0
    for k in range(2000):
        obs._update_noise(0.001 * k + 0.002 * math.sin(0.01 * k) + 0.0003 * rng.normal())
    assert obs.noise == pytest.approx(0.0003, rel=0.15)
    obs._update_noise(float("nan"))        # a record the geometry could not place
    obs._update_noise(0.001 * 2000)
    assert obs.noise == pytest.approx(0.0003, rel=0.15)


@pytest.mark.slow
def test_without_re_planning_a_slip_ends_in_the_controlled_stop(runs):
    s = runs["friction 50 %, larger, no re-plan"].summary
    assert s["slip_detected"] is True and s["outcome"] == "stopped" and s["replans"] == 0
    assert "slip detected" in s["halt_reason"]
    assert s["limit_violations"] == 0


@pytest.mark.slow
def test_an_operator_stop_while_re_planning_is_final(runs):
    """Stop pressed while the bed holds for the re-plan: the re-plan is not used, nothing
    moves after the hold, the stop is named."""
    run = runs["friction 35 %, operator stop while re-planning"]
    s = run.summary
    assert s["slip_detected"] is True and s["outcome"] == "stopped" and s["replans"] == 0
    assert "operator stop (test)" in s["halt_reason"] and "operator stop" in s["replan_refused"]
    states = [r["state"] for r in run.log]
    assert "holding (relief)" in states and states[-1] == "stopping"   # ends in the hold
    assert not any("replan" in r for r in run.log)
    q = np.array([r["q_cmd"] for r in run.log[-10:]])
    assert np.abs(q - q[0]).max() < 1e-12



def test_an_onset_is_explained_by_the_friction_only_at_what_was_held_and_on_its_side():
    """The friction's limit reached: the alarm's state needs at most UNEXPLAINED_NEED_FACTOR
    times the friction held before it, with the tension ratio's sign of the state that
    needed the most (a friction slip's pose jump lowers the need: 0.78-1.00 times measured
    over 90 onsets; a push's alarm needed 1.86-2.38 times, or the model put the load on the
    other side). Nothing held yet: nothing to compare, explained."""
    from runtime.slip_observer import UNEXPLAINED_NEED_FACTOR, onset_is_explained

    assert onset_is_explained(0.08, -1.0, 0.10, -1.0)
    assert onset_is_explained(UNEXPLAINED_NEED_FACTOR * 0.1, 1.0, 0.1, 1.0)
    assert not onset_is_explained(UNEXPLAINED_NEED_FACTOR * 0.1 + 1e-9, 1.0, 0.1, 1.0)
    assert not onset_is_explained(0.197, 1.0, 0.087, 1.0)
    assert not onset_is_explained(0.05, 1.0, 0.087, -1.0)       # the other side
    assert onset_is_explained(0.3, 1.0, 0.0, 0.0)               # nothing held yet


def test_the_fit_holds_the_sheets_compliance_within_its_bounds(bed, patient):
    """The mismatch fit's second coefficient, the sheet's compliance [1/N], stays within
    [0, SHEET_COMPLIANCE_MAX]; where the unconstrained least squares leave that range it
    sits at the bound and the first coefficient is fitted alone."""
    import runtime.slip_observer as so

    obs = so.SlipObserver(bed, patient.vector())
    obs._A = np.array([[2.0, 10.0], [10.0, 400.0]])
    c_free = np.array([0.1, 0.01])                      # 0.01 1/N: a 100 N sheet
    obs._b = obs._A @ c_free
    c = obs._fit()
    assert c[1] == so.SHEET_COMPLIANCE_MAX
    assert c[0] == pytest.approx((obs._b[0] - 10.0 * c[1]) / 2.0, rel=1e-6)
    obs._b = obs._A @ np.array([0.1, -0.001])           # a negative compliance
    assert obs._fit()[1] == 0.0
    inside = np.array([0.1, 0.5 * so.SHEET_COMPLIANCE_MAX])
    obs._b = obs._A @ inside
    assert obs._fit() == pytest.approx(inside, rel=1e-6)


@pytest.mark.slow
def test_a_slide_the_stretch_fit_would_absorb_is_seen(plan_doc, monkeypatch):
    """Kinetic friction equal to static at 20 % of the planned friction: the sheet slides
    on smoothly from early in the turn, below MU_FLOOR, where the mismatch fit never stops.
    With the sheet's compliance unbounded, the fit's stretch term, which grows with the
    winding as the slide does, absorbed the slide (measured: 0.0035 1/N, 70 times the
    plant's): not detected, the pose check stopped it at 33 mm. Bounded: detected about
    0.1 s after the onset, 10 mm in all."""
    import runtime.slip_observer as so

    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.2, mu_kinetic_factor=1.0)
    run = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False)
    s = run.summary
    onset = next(r["t"] for r in run.log if r["slip_total"] > 1e-6)
    assert s["slip_detected"] is True and s["slip_explained"] is True
    assert 0.0 < s["slip_detected_at_s"] - onset < 0.15
    assert s["max_slip_mm"] < 15.0 and s["limit_violations"] == 0
    monkeypatch.setattr(so, "SHEET_COMPLIANCE_MAX", math.inf)
    unbounded = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False).summary
    assert unbounded["slip_detected"] is False and unbounded["max_slip_mm"] > 25.0
    assert "tracking error" in unbounded["halt_reason"]


def test_the_friction_for_the_model_is_the_lower_of_the_two_needs():
    """The bed answers a slip with the observer's estimate, or the model's own need at the
    held states where that is lower; a need not measured (0, not finite) leaves the
    observer's."""
    assert friction_for_the_model(0.177, 0.106) == 0.106
    assert friction_for_the_model(0.1, 0.12) == 0.1
    assert friction_for_the_model(0.2, 0.0) == 0.2
    assert friction_for_the_model(0.2, math.nan) == 0.2
    assert friction_for_the_model(0.2, math.inf) == 0.2


@pytest.mark.slow
def test_a_patient_the_model_underrates_is_re_planned_with_the_models_need(plan_doc):
    """A patient 10 % smaller than entered with the centre of mass 0.9 cm off sideways and
    1.1 cm off along y' (the check at rest sees the first only and passes the plan with a
    factor of safety of 1.15: runtime.weight_check), the friction as planned: the model's
    tensions need far less than the truth, so the sheet slips (found in session 22 on 40
    such patients: answered with the observer's estimate, 0.206 here, the re-plan with FoS
    1.5 kept the *model's* need below 0.137 but the true need reached the friction again,
    the sheet jumped at a second onset and the pose check stopped it, 72 mm in all). The bed
    now answers with the model's own need at the held states (0.128): the re-planned turn
    holds, the sheet does not slide again, the turn completes."""
    sc = dataclasses.replace(Scenario.demo(), disturbances=(), mu_factor=1.0, a_factor=0.9,
                             b_factor=0.9, com_offset=(0.009, -0.011), seed=135)
    run = execute_on_virtual_bed(plan_doc, sc)
    s = run.summary
    assert 1.1 < s["weight_fos"] < 1.2 and s["weight_offset_cm"] == pytest.approx(1.0, abs=0.15)
    assert s["slip_detected"] and s["slip_explained"] and s["replans"] == 1
    assert s["mu_estimate"] == pytest.approx(0.2 * sc.mu_factor, rel=0.1)
    held = [abs(r["log_ratio_model"]) / (math.pi - r["alpha_est"]) for r in run.log
            if r["t"] < s["slip_detected_at_s"] - 1e-9 and r["log_ratio_model"] is not None]
    assert s["mu_replanned_with"] == pytest.approx(max(held), rel=1e-9)
    assert s["mu_replanned_with"] < 0.7 * s["mu_estimate"]
    note = s["replan_notes"][0]
    assert f"mu = {s['mu_replanned_with']:.3f}" in note
    assert f"the tracker's geometry estimated {s['mu_estimate']:.3f}" in note
    at_switch = next(r["slip_total"] for r in run.log if r["t"] >= s["replan_wait_s"][0] +
                     s["slip_detected_at_s"] and r["state"] == "tracking")
    assert max(r["slip_total"] for r in run.log) - at_switch < 1e-3
    assert s["outcome"] == "replanned" and s["max_slip_mm"] < 45.0
