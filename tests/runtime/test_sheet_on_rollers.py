"""The sheet on the rollers judged from where the rollers really are
(runtime.sheet_on_rollers): by hand and in the executor (through ``cradle execute`` on the
emulated serial bed with ``cradle home``'s record: tests/runtime/test_commissioning.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.constraints import MIN_SHEET_ON_ROLLER
from planner.planfile import plan_objects
from runtime.sheet_on_rollers import (
    SheetRunsOut,
    check_sheet_on_rollers,
    sheet_on_rollers_over_plan,
)
from runtime.supervisor import PlanRefused

TURN = 2 * math.pi


def _start(plan_doc):
    return np.asarray(plan_doc["samples"]["q"][0], float)


def test_from_the_plans_own_zero_it_is_the_equation_by_hand(plan_doc, sim_model):
    """Rollers at the plan's start and homed there: the sheet on each roller at the start
    is ``W + theta1 + gamma1 - beta1 + pi/2`` and ``W - theta2 - gamma2 + beta2 + pi/2``
    (beta2 = beta1 - alpha), worked out here from the plan's numbers; the least over the
    plan is no more than that, and positive with more than a turn to spare."""
    patient, bed, _ = plan_objects(plan_doc)
    q0 = _start(plan_doc)
    p0 = np.asarray(plan_doc["samples"]["p"][0], float)
    w = sheet_on_rollers_over_plan(plan_doc, sim_model, patient, q0, q0[2:])
    b1 = float(sim_model.solve_beta1(p0[2], p0[3], patient))
    b2 = b1 - p0[3]
    by_hand = [bed.sheet_wrap + q0[0] + q0[2] - b1 + math.pi / 2,
               bed.sheet_wrap - q0[1] - q0[3] + b2 + math.pi / 2]
    np.testing.assert_allclose(w["now"], by_hand, rtol=0, atol=1e-6)   # beta1 to ~1e-8
    assert np.all(w["min"] <= w["now"] + 1e-12) and np.all(w["min"] > MIN_SHEET_ON_ROLLER)
    assert check_sheet_on_rollers(plan_doc, sim_model, patient, q0, q0[2:])["min"] == \
        pytest.approx(w["min"])


def test_rollers_turned_since_home_shift_the_whole_plan(plan_doc, sim_model):
    """gamma1 at -0.7 turn from home (unwound) and gamma2 at +0.4 turn (roller 2's sheet
    grows with -gamma2): every sample's sheet moves by -0.7 and -0.4 turn, the least too
    and at the same time."""
    patient = plan_objects(plan_doc)[0]
    q0 = _start(plan_doc)
    base = sheet_on_rollers_over_plan(plan_doc, sim_model, patient, q0, q0[2:])
    home = q0[2:] - np.array([-0.7, 0.4]) * TURN      # the encoders read q0: gamma = q0 - home
    w = sheet_on_rollers_over_plan(plan_doc, sim_model, patient, q0, home)
    np.testing.assert_allclose(w["now"] - base["now"], [-0.7 * TURN, -0.4 * TURN], atol=1e-9)
    np.testing.assert_allclose(w["min"] - base["min"], [-0.7 * TURN, -0.4 * TURN], atol=1e-9)
    np.testing.assert_array_equal(w["at_s"], base["at_s"])


def test_a_plan_that_would_leave_less_than_a_turn_is_refused_naming_the_roller(plan_doc,
                                                                                sim_model):
    """Roller 1 holding just over the one turn that must stay where the plan still unwinds
    it: refused (exit 4) naming the roller, the turns now and the least, with what to do."""
    patient = plan_objects(plan_doc)[0]
    q0 = _start(plan_doc)
    base = sheet_on_rollers_over_plan(plan_doc, sim_model, patient, q0, q0[2:])
    unwinds = base["now"][0] - base["min"][0]
    assert unwinds > 1e-3        # the default left turn unwinds roller 1 a little
    # roller 1 at 1 turn + half of what the plan unwinds: above the minimum now, below later
    lost = base["now"][0] - (MIN_SHEET_ON_ROLLER + 0.5 * unwinds)
    home = q0[2:] + np.array([lost, 0.0])
    with pytest.raises(SheetRunsOut) as info:
        check_sheet_on_rollers(plan_doc, sim_model, patient, q0, home)
    e = info.value
    assert isinstance(e, PlanRefused) and e.exit_code == 4 and e.roller == 1
    assert e.turns_now == pytest.approx(1 + 0.5 * unwinds / TURN, abs=1e-9)
    assert e.turns_min == pytest.approx(1 - 0.5 * unwinds / TURN, abs=1e-9)
    assert "roller 1" in e.message and "cradle home" in e.hint
    assert e.details()["roller"] == 1
    # NaN from a bad record is no pass either
    with pytest.raises(SheetRunsOut):
        check_sheet_on_rollers(plan_doc, sim_model, patient, q0, np.array([np.nan, 0.0]))


def test_the_executor_refuses_it_before_anything_moves(plan_doc, sim_model, make_run):
    """The executor with the rollers' zero: the same refusal before the first command (the
    virtual bed's motors never commanded); with a zero that leaves sheet enough, the run
    goes on and its summary carries the turns, judged from the encoders at the start (the
    virtual bed's sheet stretches under the tensions, so its rollers start about 56 deg
    from the plan's); with no zero known nothing is judged."""
    patient = plan_objects(plan_doc)[0]
    ex, bed = make_run()
    q_enc = bed.read_encoders().q.copy()          # where the rollers start
    ex, bed = make_run(roller_home=q_enc[2:] + np.array([3.3 * TURN, 0.0]))
    commanded = []
    bed.command = lambda q, qd: commanded.append(q)   # noqa: ARG005  (records, then nothing)
    with pytest.raises(SheetRunsOut) as info:
        ex.run()
    assert info.value.roller == 1 and commanded == []
    ex, _ = make_run(roller_home=q_enc[2:])
    s = ex.run().summary
    base = sheet_on_rollers_over_plan(plan_doc, sim_model, patient, q_enc, q_enc[2:])
    assert s["sheet_on_rollers_turns"]["now"] == pytest.approx(list(base["now"] / TURN), abs=1e-6)
    assert s["sheet_on_rollers_turns"]["least"] == pytest.approx(list(base["min"] / TURN),
                                                                 abs=1e-6)
    assert s["outcome"] == "completed"
    ex, _ = make_run()
    assert ex.run().summary["sheet_on_rollers_turns"] is None


def test_a_re_plan_is_judged_from_the_held_joints_before_the_switch(plan_doc, make_run):
    """The re-plan after a slip starts where the bed holds: the executor judges its sheet
    from the held joints and the zero (the reason a re-plan is refused, or None), and
    judges nothing where the zero is not known."""
    ex, bed = make_run()
    q_enc = bed.read_encoders().q.copy()
    ex, _ = make_run(roller_home=q_enc[2:])
    assert ex._sheet_refusal(plan_doc, q_enc) is None
    assert ex.sheet_turns["now"] == pytest.approx([4.23, 4.23], abs=0.01)
    held = q_enc - np.array([0.0, 0.0, 3.3 * TURN, 0.0])     # roller 1 unwound 3.3 turns
    why = ex._sheet_refusal(plan_doc, held)
    assert why is not None and why.startswith("roller 1 holds 0.93 turns")
    ex, _ = make_run()
    assert ex._sheet_refusal(plan_doc, held) is None
