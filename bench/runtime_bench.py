"""Executor benchmark (issue 4): on the same disturbed scenario (the demo's: 10 % larger
patient, 10 % lower friction, tracker noise and latency, a push mid-turn), side by side:
this closed loop (QP), the plan fed forward (open loop, thesis 3.1.1), and the thesis's
closed loop (inverse Jacobian on the saturated error, no QP, no margin constraint)."""

from __future__ import annotations

import math

from planner import planfile
from planner.planning import Planner
from planner.tasks import Task
from runtime.sim.scenario import Scenario
from runtime.virtual_run import execute_on_virtual_bed


def run(planner: Planner | None = None) -> dict:
    planner = planner or Planner()
    print("\n== executor: demo scenario, 30-degree left turn ==", flush=True)
    result = planner.plan(Task("turn", "left", math.radians(30.0)))
    doc = planfile.load(planfile.save(result.doc, "demo-output/bench_plan.json"))
    rows = {}
    print(f"{'mode':8} {'final mm':>9} {'final deg':>9} {'slip mm':>8} {'violations':>10} "
          f"{'halted':>7} {'tick p50 ms':>11} {'tick p99 ms':>11} {'plant ms/tick':>13} "
          f"{'x real time':>11}  halt reason")
    for mode in ("qp", "open", "thesis"):
        s = execute_on_virtual_bed(doc, Scenario.demo(), mode).summary
        rows[mode] = s
        print(f"{mode:8} {s['final_error_mm']:9.3f} {s['final_error_deg']:9.3f} "
              f"{s['max_slip_mm']:8.3f} {s['limit_violations']:10d} {str(s['halted']):>7} "
              f"{s['controller_tick_p50_ms']:11.3f} {s['controller_tick_p99_ms']:11.3f} "
              f"{s.get('plant_time_per_tick_ms', float('nan')):13.3f} {s['realtime_factor']:11.1f}  "
              f"{s['halt_reason'] or ''}")
    print("tick: the controller's own work (measurement, QP, supervisor, command); plant: "
          "the virtual bed's motors, body and tracker inside wait_until")
    print("targets (qp): final error < 5 mm and < 1 deg, slip < 0.5 mm, 0 violations, "
          "controller tick p99 <= 0.2 ms, >= 100x real time (issue 11)")
    return rows


if __name__ == "__main__":
    run()
