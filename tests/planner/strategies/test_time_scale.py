"""The time-scaled smoothing of the optimal strategy: a uniformly slower ruckig profile
meets every rate-type limit on its samples, keeps the path (every pose-only row), and the
turns plan valid in one NLP solve."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.checker import ROW_TOLERANCE
from planner.constraints import JointBox
from planner.params import Limits, Patient
from planner.smoothing import CONTROL_RATE_HZ, smooth
from planner.strategies.optimal import joint_knots, planned_pose, scaled_planned_pose, solve_nlp, time_scale
from planner.tasks import Task


def test_time_scale_equation():
    assert time_scale({"rate": 0.5, "acc": 0.5, "jerk": 0.5}) == 1.0
    assert time_scale({"rate": 1.2, "acc": 0.0, "jerk": 0.0}, 0.0) == pytest.approx(1.2)
    assert time_scale({"rate": 0.0, "acc": 1.21, "jerk": 0.0}, 0.0) == pytest.approx(1.1)
    assert time_scale({"rate": 0.0, "acc": 0.0, "jerk": 1.331}, 0.0) == pytest.approx(1.1)
    s = time_scale({"rate": 1.0, "acc": 1.1, "jerk": 1.0}, 0.01)
    assert s == pytest.approx(math.sqrt(1.1 * 1.01))


@pytest.fixture(scope="module")
def turn30(planner):
    """The NLP of the default 30-degree turn, its knots and smoothed profile."""
    ctx = planner.context
    patient, limits = Patient(), Limits()
    sol, _, sheet, _ = solve_nlp(ctx, Task.turn("left", 30), patient, limits)
    assert sol.success
    knots = joint_knots(ctx, sol, patient, sheet)
    profile = smooth(knots["t"], knots["q"], knots["qdot"], knots["qddot"], limits)
    return sol, profile


def test_time_scaling_keeps_the_path(turn30):
    """The slower profile at time ``s t`` is the original at ``t``: same joints and same
    planned pose (so every pose-only row is unchanged), rates / s, accelerations / s^2,
    jerk / s^3; its last sample is exactly at the end."""
    sol, profile = turn30
    s = 1.07
    t, q, qd, qa = profile.sample(CONTROL_RATE_HZ)
    ts, qs, qds, qas = profile.sample(CONTROL_RATE_HZ, s)
    assert ts[-1] == pytest.approx(s * profile.duration, abs=1e-12)
    assert qs[-1] == pytest.approx(q[-1], abs=1e-12)
    # evaluate the original at the scaled samples' own times
    tau = profile.original_time(ts, s)
    assert tau[-1] == profile.duration
    p, pd, pa, j = planned_pose(sol, profile, tau)
    ps, pds, pas, js = scaled_planned_pose(sol, profile, ts, s)
    assert np.array_equal(ps, p)
    assert pds == pytest.approx(pd / s, abs=1e-12)
    assert pas == pytest.approx(pa / s ** 2, abs=1e-12)
    assert js == pytest.approx(j / s ** 3, abs=1e-12)
    for i in range(0, len(ts), 37):
        k = int(np.clip(np.searchsorted(profile.t_knots, tau[i], side="left") - 1, 0,
                        len(profile.segments) - 1))
        pos, vel, acc = profile.segments[k].at_time(
            min(max(tau[i] - profile.t_knots[k], 0.0), profile.segments[k].duration))
        assert qs[i] == pytest.approx(pos, abs=1e-9)
        assert qds[i] == pytest.approx(np.asarray(vel) / s, abs=1e-9)
        assert qas[i] == pytest.approx(np.asarray(acc) / s ** 2, abs=1e-9)
    # the unscaled sampling is unchanged by the new argument
    assert np.array_equal(profile.sample(CONTROL_RATE_HZ, 1.0)[1], q)


@pytest.mark.parametrize("deg", [10, 30, 60])
def test_time_scaled_turn_meets_every_rate_limit_in_one_attempt(planner, deg):
    """The plan is valid in one NLP solve and its samples meet every JointBox row and the
    body's phi_rate, phi_acc, com_speed and com_acc rows as the checker computes them
    (``pdot = J^-1 qdot`` at the replayed pose, its finite-difference acceleration)."""
    limits = Limits()
    patient = Patient()
    result = planner.plan(Task.turn("left", deg), patient, limits)
    s = result.summary
    assert s["valid"] is True and s["attempts"] == 1, result.report.violations
    assert s["time_scale"] >= 1.0
    smp = result.doc["samples"]
    t, q, qd, qa = (np.asarray(smp[k]) for k in ("t", "q", "qdot", "qddot"))
    assert t[-1] == pytest.approx(s["duration_s"])
    assert np.allclose(np.diff(t)[:-1], 1.0 / CONTROL_RATE_HZ)
    _, G = JointBox(limits).rows(q, qd, qa)
    assert np.max(G) <= ROW_TOLERANCE
    model = planner.model
    pv = patient.vector()
    p_rep = np.asarray(smp["p_replayed"])
    n = len(t)
    beta = np.asarray(model.solve_beta1(p_rep[:, 2], p_rep[:, 3], pv)).ravel()
    J = np.asarray(model.jac_q_p.map(n)(p_rep.T, beta,
                                        np.tile(np.asarray(result.doc["sheet"])[:, None], (1, n)),
                                        np.tile(pv[:, None], (1, n))))
    pdot = np.array([np.linalg.solve(J[:, 4 * i:4 * i + 4], qd[i]) for i in range(n)])
    pacc = np.gradient(pdot, t, axis=0)
    tol = 1 + ROW_TOLERANCE
    assert np.max(np.abs(pdot[:, 2])) <= tol * limits.phi_rate
    assert np.max(np.abs(pacc[:, 2])) <= tol * limits.phi_acc
    assert np.max(np.hypot(pdot[:, 0], pdot[:, 1]) ** 2) <= tol * limits.com_speed ** 2
    assert np.max(np.hypot(pacc[:, 0], pacc[:, 1]) ** 2) <= tol * limits.com_acc ** 2


def test_a_re_plan_widens_a_gap_that_was_not_kept_between_knots():
    """tighten(): a clearance or bed-edge row that failed the check by ``excess`` widens its
    limit to ``limit (1 + excess + 0.01)`` (at most MAX_GAP_WIDENING times) for the re-plan's
    NLP, beside the rate-type limits' tightening; other gaps are left as they are."""
    from planner.strategies.optimal import MAX_GAP_WIDENING, RATE_TIGHTENING, tighten

    lim = Limits()
    t = tighten(lim, [{"limit": "clearance", "excess": 0.0047},
                      {"limit": "edge_right", "excess": 0.02}, {"limit": "edge_left", "excess": 0.01}])
    assert t.clearance == pytest.approx(lim.clearance * 1.0147)
    assert t.edge_margin == pytest.approx(lim.edge_margin * 1.03)     # the larger of the two
    assert t.workspace_margin == lim.workspace_margin
    assert t.phi_rate == pytest.approx(lim.phi_rate * RATE_TIGHTENING)
    assert tighten(lim, [{"limit": "clearance", "excess": 5.0}]).clearance == \
        pytest.approx(lim.clearance * MAX_GAP_WIDENING)
    assert tighten(lim, [{"limit": "phi_acc+", "excess": 0.1}]).clearance == lim.clearance
    # over several re-plans the gap stays within MAX_GAP_WIDENING times the request's
    # (the task's start and goal hang 1.5 times the request's clearance above the mattress)
    once = tighten(lim, [{"limit": "clearance", "excess": 0.3}], lim)
    assert once.clearance == pytest.approx(lim.clearance * 1.31)
    twice = tighten(once, [{"limit": "clearance", "excess": 0.3}], lim)
    assert twice.clearance == pytest.approx(lim.clearance * MAX_GAP_WIDENING)
    assert tighten(once, [{"limit": "clearance", "excess": 0.3}]).clearance == \
        pytest.approx(lim.clearance * 1.31 ** 2)                  # without it: 1.72 times


def test_a_looser_comfort_rate_does_not_make_a_turn_infeasible(planner):
    """Found by a hostile sweep: at twice the default phi_rate (12 deg/s) the 80-degree turn
    was refused (0.05 mm short of the 10 mm clearance between two knots in both attempts),
    although the default limits plan it VALID and that plan meets the looser limit. With the
    clearance reserve the NLP keeps at its knots (clearance_reserve) in one attempt; without
    it in two (the next test)."""
    plan = planner.plan(Task.turn("left", 80), Patient(), Limits(phi_rate=math.radians(12.0)))
    assert plan.valid and plan.attempts == 1
    assert plan.summary["final_phi_deg"] == pytest.approx(80.0, abs=0.1)


def test_a_profile_too_fast_between_knots_for_a_comfort_limit_is_slowed_down_not_refused(planner):
    """Found by a hostile sweep: at a twentieth of the default phi_acc (0.3 deg/s^2) the
    30-degree turn's smoothed profile at the time scale 1.5 (the most the knots' estimate
    may slow it) still had phi_acc and com_acc beyond their limits, both attempts failed and
    the request was refused after 17 s of CPU. Slowed further by the check's own measure of
    the excess (up to MAX_RESCALED_TIME_SCALE), it plans VALID in one attempt, its profile
    played more than 1.5 times slower than the NLP's motion."""
    from planner.strategies import optimal

    plan = planner.plan(Task.turn("left", 30), Patient(),
                        Limits(phi_acc=math.radians(0.3)))
    assert plan.valid and plan.attempts == 1
    MAX_TIME_SCALE, MAX_RESCALED_TIME_SCALE = optimal.MAX_TIME_SCALE, optimal.MAX_RESCALED_TIME_SCALE
    assert MAX_TIME_SCALE < plan.summary["time_scale"] <= MAX_RESCALED_TIME_SCALE
    assert plan.summary["final_phi_deg"] == pytest.approx(30.0, abs=0.1)


def test_a_re_plan_that_widens_the_clearance_still_ends_at_the_tasks_goal(planner, monkeypatch):
    """The re-plan of the 80-degree turn at twice the default phi_rate widens the NLP's
    clearance (its first profile dipped 0.05 mm below it between knots). Widened 1.4 times,
    the task's start and goal heights (hang_height: 1.5 times the clearance) rose with it
    when they were worked out from the tightened limits: the plan ended 6 mm above the
    task's goal, VALID for the planner and refused by the executor's replay of the document
    ("task_goal"). They come from the request's own limits."""
    from planner.checker import check_document
    from planner.strategies import optimal

    original = optimal.tighten

    def widening(limits, violations, *request):
        out = original(limits, violations, *request)
        return out.replace(clearance=1.4 * Limits().clearance)

    monkeypatch.setattr(optimal, "tighten", widening)
    # without the reserve at the knots the first profile dips below the clearance (the re-plan)
    monkeypatch.setattr(optimal, "CLEARANCE_RESERVE", 0.0)
    plan = planner.plan(Task.turn("left", 80), Patient(), Limits(phi_rate=math.radians(12.0)))
    assert plan.valid and plan.attempts >= 2
    report = check_document(plan.doc, planner.model, planner.forward, planner.stage)
    assert report.valid, report.violations


def test_a_re_plan_lowers_a_ceiling_that_was_not_kept_between_knots():
    """tighten(): an alpha_max row that failed the check by ``excess`` lowers the re-plan's
    alpha_max to ``limit / (1 + excess + CEILING_MARGIN)``, never below MIN_CEILING_FACTOR
    times the request's; the start (and a goal that fixes alpha) are then not held to the
    lowered row (ceiling_free_rows), being the request's."""
    from planner.params import Bed
    from planner.strategies.optimal import CEILING_MARGIN, MIN_CEILING_FACTOR, ceiling_free_rows, tighten
    from planner.tasks import task_spec

    lim = Limits()
    over = [{"limit": "alpha_max", "excess": 0.0015}]
    assert tighten(lim, over, lim).alpha_max == lim.alpha_max   # not named: the rates only
    t = tighten(lim, over, lim, {"alpha_max"})
    assert t.alpha_max == pytest.approx(lim.alpha_max / (1.0015 + CEILING_MARGIN))
    assert t.alpha_min == lim.alpha_min and t.clearance == lim.clearance
    deep = tighten(lim, [{"limit": "alpha_max", "excess": 0.5}], lim, {"alpha_max"})
    assert deep.alpha_max == pytest.approx(MIN_CEILING_FACTOR * lim.alpha_max)
    assert tighten(deep, [{"limit": "alpha_max", "excess": 0.5}], lim, {"alpha_max"}
                   ).alpha_max == pytest.approx(MIN_CEILING_FACTOR * lim.alpha_max)   # again
    assert tighten(lim, [{"limit": "phi_acc+", "excess": 0.1}], lim, {"alpha_max"}
                   ).alpha_max == lim.alpha_max
    turn = task_spec(Task.turn("left", 30), Patient(), Bed(), lim)
    supine = task_spec(Task("supine", "left", math.radians(30)), Patient(), Bed(), lim)
    assert ceiling_free_rows(lim, lim, turn, 30) == []
    assert ceiling_free_rows(t, lim, turn, 30) == [("alpha_max", 0)]       # alpha free at the goal
    assert ceiling_free_rows(t, lim, supine, 30) == [("alpha_max", 0), ("alpha_max", 30)]


@pytest.mark.slow
def test_a_turn_riding_along_alpha_max_with_slow_rollers_plans_valid(planner):
    """Found by a hostile sweep: with the rollers at a tenth of their rate (18 deg/s) the
    30-degree turn rides along alpha_max, and between two knots its motion bulged 0.146
    degrees above it; the re-plan lowered only the rates (0.13 degrees), and the request was
    refused as infeasible after 18 s of CPU, naming alpha_max. A second re-plan along a
    slightly lower ceiling plans it VALID, the start still on the request's alpha_max."""
    limits = Limits(gamma_rate=math.radians(18.0))
    plan = planner.plan(Task.turn("left", 30), Patient(), limits)
    assert plan.valid and plan.attempts == 3
    p = np.asarray(plan.samples["p"])
    assert p[0, 3] == pytest.approx(limits.alpha_max, abs=1e-9)
    assert np.max(p[:, 3]) <= limits.alpha_max + 1e-9
    assert plan.summary["final_phi_deg"] == pytest.approx(30.0, abs=0.1)


def test_more_knots_is_the_stretch_times_the_knots_rounded_and_capped():
    """The knot count a refusal suggests (planner.strategies.optimal.more_knots)."""
    from planner.strategies.optimal import MAX_SUGGESTED_KNOTS, more_knots

    assert more_knots(30, 8.4) == 250                # 252 to the nearest 50
    assert more_knots(30, 9.0) == 250                # 270: 250, not 300
    assert more_knots(30, 0.5) == 50                 # never fewer than one step
    assert more_knots(30, 100.0) == MAX_SUGGESTED_KNOTS


def test_a_motion_too_fast_between_knots_for_slow_arms_is_refused_at_once_naming_more_knots(planner):
    """Found by a hostile sweep: with the arms at a twentieth of their rate (1 deg/s) the
    80-degree turn's 30-knot NLP solved a 77 s motion whose theta rate between knots was 8
    times the limit; the profile through its knots alone was 1.98 times as long as the
    motion and left the plan by 2 cm, and three attempts of it were replayed (22 000
    samples each) before the request was refused naming deviation_from_plan and com_acc (40
    s of CPU). Now the first attempt's smoothing refuses it, naming the arm's rate, and the
    refusal says how many knots to try (with 250 the whole turn plans VALID: not run here,
    that NLP takes a compile)."""
    from planner.feasibility import PlanInfeasible
    from planner.strategies.optimal import plan_optimal

    task = Task.turn("left", 80)
    limits = Limits(theta_rate=math.radians(1.0))
    with pytest.raises(PlanInfeasible) as exc:
        plan_optimal(planner.context.for_task(task), task, Patient(), limits, search=False)
    assert exc.value.binding == ["smoothing", "theta_rate"]
    # (250 before the NLP kept a clearance reserve at its knots, 300 with it: the 77 s
    # motion of 2.5 s intervals moves a little differently between them)
    from planner.strategies.optimal import MAX_SUGGESTED_KNOTS, MORE_KNOTS_STEP

    assert 250 <= exc.value.more_knots <= MAX_SUGGESTED_KNOTS
    assert exc.value.more_knots % MORE_KNOTS_STEP == 0
    assert exc.value.details()["more_knots"] == exc.value.more_knots
    assert f"--knots {exc.value.more_knots}" in exc.value.hint


def test_the_nlp_keeps_a_clearance_reserve_at_its_knots_larger_at_fewer_knots():
    """clearance_reserve(N) = CLEARANCE_RESERVE (100 / N), never less than at 100 knots; the
    NLP's clearance is the limit times 1 + it, every other limit as it is."""
    from planner.strategies.optimal import CLEARANCE_RESERVE, clearance_reserve, with_clearance_reserve

    assert clearance_reserve(100) == pytest.approx(CLEARANCE_RESERVE)
    assert clearance_reserve(200) == pytest.approx(CLEARANCE_RESERVE)
    assert clearance_reserve(20) == pytest.approx(5 * CLEARANCE_RESERVE)
    lim = Limits()
    r = with_clearance_reserve(lim, 30)
    assert r.clearance == pytest.approx(lim.clearance * (1 + CLEARANCE_RESERVE * 100 / 30))
    assert r.replace(clearance=lim.clearance) == lim
    # never above the cap (where the task's start and goal hang), nor below the limit
    assert with_clearance_reserve(lim, 30, 1.005 * lim.clearance).clearance == \
        pytest.approx(1.005 * lim.clearance)
    assert with_clearance_reserve(lim, 30, 0.5 * lim.clearance).clearance == lim.clearance


def test_a_given_start_just_above_the_clearance_is_not_held_to_the_knots_reserve(planner):
    """A measured start (a re-plan's held pose) may hang just above the request's clearance,
    below the reserve the NLP keeps at its knots: the start is the task's, judged with the
    limit itself (its clearance row at knot 0 is not imposed, as its no-slip rows), and the
    turn from it plans VALID."""
    from planner.model import trajectory as tr
    from planner.strategies.optimal import clearance_reserve
    from planner.tasks import StartState, task_spec

    patient, limits = Patient(), Limits()
    spec = task_spec(Task.turn("left", 10), patient, planner.bed, limits)
    p = np.array(spec.p_start, float)
    gap = float(tr.clearance(p, patient.vector(), planner.bed))
    p[1] += limits.clearance * (1.0 + 0.1 * clearance_reserve(30)) - gap   # below the reserve
    start = StartState(tuple(map(float, p)))
    plan = planner.plan(Task("turn", "left", math.radians(10.0), start=start), patient, limits)
    assert plan.valid and plan.attempts == 1
    assert plan.report.min_clearance_m < limits.clearance * (1.0 + clearance_reserve(30))


def test_a_start_hung_below_the_clearance_plans_no_lower_than_it_hangs(planner, tmp_path):
    """Found on the virtual bed (session 26): after a slip the held body hung 3.9 mm above
    the mattress, below the 10 mm clearance, and every re-plan, the return to supine too,
    was "infeasible (the start pose; clearance)": the patient stayed tilted. A given start
    that hangs lower is planned and judged with the clearance lowered to 0.9 of its own
    (worked out here from the hang height: y_c - sqrt(a^2 sin^2 phi + b^2 cos^2 phi)); the
    goal still hangs where the request's clearance puts it; the document keeps the
    request's limits and its replay judges it the same way (VALID); a start under 2 mm,
    or one clear of the limit, is not lowered."""
    from planner import planfile
    from planner.checker import check_document
    from planner.feasibility import MIN_START_CLEARANCE_M, START_CLEARANCE_SHARE
    from planner.tasks import StartState, hang_height, task_spec

    patient, limits = Patient(), Limits()
    phi = math.radians(20.0)
    spec = task_spec(Task.supine("left", 20), patient, planner.bed, limits)
    p = np.array(spec.p_start, float)                       # turned 20 deg
    p[3] = math.radians(60.0)      # a sheet angle that holds there (alpha_max 100 deg does not)
    low = math.sqrt(patient.a ** 2 * math.sin(phi) ** 2 + patient.b ** 2 * math.cos(phi) ** 2)
    p[1] = planner.bed.mattress_y + low + 0.004             # 4 mm above the mattress
    task = Task("supine", "left", phi, start=StartState(tuple(map(float, p))))
    rest = planner.context.rest
    lowered, c = rest.start_clearance_limits(task, patient, limits)
    assert c == pytest.approx(0.004, abs=1e-9)
    assert lowered.clearance == pytest.approx(START_CLEARANCE_SHARE * 0.004, abs=1e-9)
    plan = planner.plan(task, patient, limits)
    assert plan.valid and plan.doc["summary"]["start_clearance_m"] == pytest.approx(0.004)
    assert plan.doc["limits"]["clearance"] == limits.clearance      # the request's
    assert plan.report.min_clearance_m >= START_CLEARANCE_SHARE * 0.004 - 1e-9
    y_goal = plan.doc["samples"]["p_replayed"][-1][1]
    assert y_goal == pytest.approx(hang_height(patient, planner.bed, limits, 0.0), abs=1e-3)
    doc = planfile.load(planfile.save(plan.doc, tmp_path / "low.json"))
    rep = check_document(doc, planner.model)
    assert rep.valid and rep.clearance_judged_m == pytest.approx(0.0036, abs=1e-9)
    for above in (MIN_START_CLEARANCE_M - 0.0005, 0.012):
        p[1] = planner.bed.mattress_y + low + above
        t = Task("supine", "left", phi, start=StartState(tuple(map(float, p))))
        assert rest.start_clearance_limits(t, patient, limits) == (limits, None)


def test_the_clearance_reserve_never_lifts_the_nlps_clearance_above_the_tasks_hang(planner,
                                                                                  monkeypatch):
    """A re-plan that widens the NLP's clearance to its cap (MAX_GAP_WIDENING, 1.5 times the
    request's: where the task's start and goal hang, LIFT_CLEARANCE_FACTOR) gets no reserve
    above it: with one the pinned start and goal lay below the NLP's clearance and the
    re-plan could not be solved. The 80-degree turn at twice the default phi_rate, its
    first profile dipping below the clearance between knots (the reserve off for that
    first attempt), the re-plan's clearance at the cap: VALID, ending at the task's goal."""
    from planner.checker import check_document
    from planner.strategies import optimal
    from planner.tasks import LIFT_CLEARANCE_FACTOR

    assert optimal.MAX_GAP_WIDENING == LIFT_CLEARANCE_FACTOR
    original, calls = optimal.tighten, []

    def to_the_cap(limits, violations, *request):
        calls.append(1)
        monkeypatch.setattr(optimal, "CLEARANCE_RESERVE", 0.003)     # on for the re-plan
        out = original(limits, violations, *request)
        return out.replace(clearance=optimal.MAX_GAP_WIDENING * Limits().clearance)

    monkeypatch.setattr(optimal, "tighten", to_the_cap)
    monkeypatch.setattr(optimal, "CLEARANCE_RESERVE", 0.0)     # the first attempt dips
    plan = planner.plan(Task.turn("left", 80), Patient(), Limits(phi_rate=math.radians(12.0)))
    assert calls and plan.valid and plan.attempts >= 2
    assert plan.summary["final_phi_deg"] == pytest.approx(80.0, abs=0.1)
    assert check_document(plan.doc, planner.model, planner.forward, planner.stage).valid
