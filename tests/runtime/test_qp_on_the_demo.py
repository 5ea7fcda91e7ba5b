"""The tick QP on the demo scenario (the default turn, ``Scenario.demo()``): every tick's
problem is solved. Before the hard rows were made consistent with the joint box
(:mod:`runtime.qp`) and the iteration cap raised, the same run failed 45 ticks (38 primal
infeasible in the settling, the no-slip row beyond what one tick's box can take back; 7
at the iteration cap of 200)."""

from __future__ import annotations

import pytest


@pytest.mark.slow
def test_demo_run_has_no_qp_failure_and_keeps_its_figures(demo_qp_run):
    run = demo_qp_run      # execute_on_virtual_bed(plan_doc, Scenario.demo(), "qp"), once per session
    s = run.summary
    assert s["qp_failures"] == 0, s["qp_failures_by_status"]
    assert not any(f.startswith("qp ") for r in run.log for f in r["faults"])
    assert all(r["qp"] in ("solved", "solved inaccurate") for r in run.log)
    assert s["halted"] is False
    assert s["final_error_mm"] <= 1.0
    assert s["limit_violations"] == 0
    assert s["max_slip_mm"] == 0.0
