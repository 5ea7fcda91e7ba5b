"""Slip benchmark (issue 9): the default 30-degree left turn on the virtual bed (kinetic
friction 0.8 of static, a stretching sheet, the demo's noise, latency and push), with the
true friction at 100/85/70/50/35 % of the planned and the patient 90/100/110 % of the
planned size, over seeds: max slip, time from the onset to the detection, outcome, final
error, the friction estimated at the onset against the truth; then the false detections over
non-slipping runs
(size, mass, centre of mass and seed varied; the demo among them). The outcome of a slip is
``replanned`` when the rest of the turn was re-planned (one worker process for all runs);
the last column is how long the bed held waiting for the re-plan [s]."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from planner import Planner, Task
from runtime.replan import ReplanWorker
from runtime.sim.scenario import Scenario
from runtime.virtual_run import execute_on_virtual_bed

SEEDS = int(os.environ.get("CRADLE_BENCH_SLIP_SEEDS", "10"))
NON_SLIP_RUNS = int(os.environ.get("CRADLE_BENCH_NON_SLIP_RUNS", "200"))


def _onset(log) -> float | None:
    return next((r["t"] for r in log if r.get("slip_total", 0.0) > 1e-6), None)


def run(planner: Planner | None = None) -> dict:
    planner = planner or Planner()
    plan = planner.plan(Task.turn("left", angle_deg=30))
    mu = plan.patient.mu
    print(f"\n== slip: 30-degree left turn, planned mu {mu}, FoS "
          f"{plan.limits.factor_of_safety:g}, {SEEDS} seeds per cell ==", flush=True)
    print(f"{'mu %':>5} {'size %':>6} {'max slip mm (med/max)':>22} {'detect ms (med/max)':>20} "
          f"{'outcomes':>28} {'final mm (med)':>14} {'mu est err % (med/max)':>23} "
          f"{'re-plan s (med/max)':>20}")
    worker = ReplanWorker()      # one re-planning process for every run (planner built once)
    worker.start(plan.bed)
    cells = {}
    t0 = time.perf_counter()
    for mu_f in (1.0, 0.85, 0.7, 0.5, 0.35):
        for size in (0.9, 1.0, 1.1):
            slips, delays, outcomes, finals, errs, waits = [], [], {}, [], [], []
            for seed in range(SEEDS):
                sc = dataclasses.replace(Scenario.demo(), mu_factor=mu_f, a_factor=size,
                                         b_factor=size, seed=seed)
                run_ = execute_on_virtual_bed(plan, sc, replan_worker=worker)
                s = run_.summary
                waits += s["replan_wait_s"]
                slips.append(s["max_slip_mm"])
                finals.append(s["final_error_mm"])
                onset = _onset(run_.log)
                key = s["outcome"] + ("/slip" if s["slip_detected"] else "")
                if s["halt_reason"] and not s["slip_detected"]:
                    key += "/" + s["halt_reason"].split(" ")[0]
                outcomes[key] = outcomes.get(key, 0) + 1
                if s["slip_detected"] and onset is not None:
                    delays.append(1e3 * (s["slip_detected_at_s"] - onset))
                    errs.append(100 * abs(s["mu_estimate"] / (mu * mu_f) - 1))
            cells[(mu_f, size)] = dict(slips=slips, delays=delays, outcomes=outcomes, errs=errs)
            fmt = lambda v: "-" if not v else f"{np.median(v):.1f}/{np.max(v):.1f}"  # noqa: E731
            print(f"{100 * mu_f:5.0f} {100 * size:6.0f} {fmt(slips):>22} {fmt(delays):>20} "
                  f"{', '.join(f'{k} {v}' for k, v in sorted(outcomes.items())):>28} "
                  f"{np.median(finals):14.2f} {fmt(errs):>23} {fmt(waits):>20}", flush=True)
    worker.close()
    rng = np.random.default_rng(2026)
    false, slipped, stopped = 0, 0, 0
    for i in range(NON_SLIP_RUNS):
        size = rng.choice([0.9, 1.0, 1.1])
        base = Scenario.demo() if i == 0 or rng.random() < 0.5 else \
            dataclasses.replace(Scenario.demo(), disturbances=())
        sc = base if i == 0 else dataclasses.replace(
            base, mu_factor=1.0, a_factor=size, b_factor=size,
            mass_factor=float(rng.choice([0.8, 1.0, 1.2])),
            com_offset=tuple(float(x) for x in rng.uniform(-0.01, 0.01, 2)), seed=i)
        run_ = execute_on_virtual_bed(plan, sc, replan_on_slip=False)
        s = run_.summary
        if s["max_slip_mm"] > 0:
            slipped += 1          # not a non-slipping run after all
            continue
        false += bool(s["slip_detected"])
        if s["slip_detected"]:
            print(f"  false detection in run {i}: size {size}, mass {sc.mass_factor}, com "
                  f"{np.round(sc.com_offset, 3).tolist()}, push {bool(sc.disturbances)}: "
                  f"{s['halt_reason']}")
        stopped += bool(s["halted"])
    print(f"false detections: {false} of {NON_SLIP_RUNS - slipped} runs without slip "
          f"({slipped} runs of the sample slid and are left out; {stopped} of the others "
          f"were stopped by another check)")
    print(f"targets (issue 9): max slip <= 5 mm in every cell down to 35 %; 0 false "
          f"detections; mu estimate within 10 %  [{time.perf_counter() - t0:.0f} s]")
    return {"cells": cells, "false_detections": false}
