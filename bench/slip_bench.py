"""Slip benchmark (issue 9): the default 30-degree left turn on the virtual bed (kinetic
friction 0.8 of static, a stretching sheet, the demo's noise, latency and push), with the
true friction at 100/85/70/50/35 % of the planned and the patient 90/100/110 % of the
planned size, over seeds: max slip, time from the onset to the detection, outcome, final
error, the friction estimated at the onset against the truth; the same table again for a
sheet whose kinetic friction equals its static one (no jump at the onset: a slide); then the
false detections over non-slipping runs
(size, mass, centre of mass and seed varied; the demo among them). The outcome of a slip is
``replanned`` when the rest of the turn was re-planned (one worker process for all runs);
the last column is how long the bed held waiting for the re-plan [s]. First, the re-plan of
the rest of the turn itself (:func:`replan_timing`): CPU and wall time of
:func:`runtime.replan.plan_rest` on the held states of the slip tests, cold and warm-started,
at 100 and 50 knots, side by side; then the stop of a detected slip, the plain one against
the one that turns the joints towards more margin first (:func:`stop_comparison`)."""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from planner import Planner, Task
from runtime.replan import (
    REST_INTERVALS,
    ReliefRequest,
    ReplanRefused,
    ReplanRequest,
    ReplanWorker,
    as_tuple4,
    relief_move,
)
from runtime.sim.scenario import Scenario
from runtime.virtual_run import execute_on_virtual_bed, execute_then_hold
from runtime.weight_check import WeightOffThePlan

SEEDS = int(os.environ.get("CRADLE_BENCH_SLIP_SEEDS", "10"))
NON_SLIP_RUNS = int(os.environ.get("CRADLE_BENCH_NON_SLIP_RUNS", "200"))


def _onset(log) -> float | None:
    return next((r["t"] for r in log if r.get("slip_total", 0.0) > 1e-6), None)


class _Capture:
    """A re-planning worker that answers a relief request in this process
    (:func:`runtime.replan.relief_move`), keeps a re-plan request and refuses it at once
    (the run ends in the hold): the held state after a slip, for :func:`replan_timing`."""

    def __init__(self):
        self.requests: list = []
        self._pending = False
        self._answer: object = None

    def start(self, bed=None) -> None:
        pass

    def prepare_relief(self, bed) -> None:
        pass

    def submit(self, request) -> None:
        if isinstance(request, ReliefRequest):
            self._answer = relief_move(request)
        else:
            self.requests.append(request)
            self._answer = ReplanRefused("captured for the benchmark")
        self._pending = True

    @property
    def pending(self) -> bool:
        return self._pending

    @property
    def running(self) -> bool:
        return True

    def poll(self):
        if not self._pending:
            return None
        self._pending = False
        return self._answer

    def close(self) -> None:
        pass


def replan_cases(doc: dict) -> dict:
    """The re-plan requests of the slip tests (tests/runtime/test_replan.py,
    tests/runtime/test_slip_observer.py) for the plan document ``doc``: held mid-turn (at
    0.45 of the plan) with the planned friction, and held after the relief move that
    follows a slip at 50 % (the planned patient, and 10 % smaller) and 35 % of the planned
    friction on the virtual bed (the demo's noise, latency and push)."""
    s = doc["samples"]
    i = int(0.45 * (len(s["t"]) - 1))
    cases = {"mid-turn, mu as planned": ReplanRequest(doc, as_tuple4(s["p"][i]),
                                                      as_tuple4(s["q"][i]), doc["patient"]["mu"])}
    for name, sc in (("slip at 50 % mu", dataclasses.replace(Scenario.demo(), mu_factor=0.5)),
                     ("slip at 50 % mu, smaller", dataclasses.replace(
                         Scenario.demo(), mu_factor=0.5, a_factor=0.9, b_factor=0.9)),
                     ("slip at 35 % mu", dataclasses.replace(Scenario.demo(), mu_factor=0.35))):
        capture = _Capture()
        execute_on_virtual_bed(doc, sc, replan_worker=capture)  # type: ignore[arg-type]  # duck-typed
        if capture.requests:
            cases[name] = capture.requests[0]
    return cases


REPLAN_VARIANTS = {"cold, 100 knots": {"rest_intervals": 100},
                   "warm, 100 knots": {"rest_intervals": 100, "warm_start": True},
                   "cold, 50 knots": {"rest_intervals": 50},
                   "cold, 30 knots": {"rest_intervals": 30},
                   f"cold, {REST_INTERVALS} knots": {},
                   f"warm, {REST_INTERVALS} knots": {"warm_start": True}}
"""The ways :func:`runtime.replan.plan_rest` is timed side by side: knots of the first NLP,
and the NLP's guess (cold: minimum-jerk; warm: the running plan's rest,
:func:`planner.guess.remainder_guess`). ``cold, 20 knots`` (:data:`runtime.replan.REST_INTERVALS`) is
the re-plan's default; every variant's NLP is compiled (the re-plan's own by
:func:`runtime.replan.compile_ahead`, the others here), so that they compare alike."""


def replan_timing(planner: Planner, doc: dict, repeats: int = 5) -> dict:
    """The re-plan of the rest of the turn, :func:`runtime.replan.plan_rest` in this process
    (planners built beforehand, as in the warmed worker), on :func:`replan_cases`, each
    variant of :data:`REPLAN_VARIANTS`: CPU and wall time [s] (the median of ``repeats``, the
    variants interleaved repeat by repeat),
    IPOPT iterations, the NLP knots used, the plan's duration [s], VALID (its document
    replayed again by :func:`planner.checker.check_document`)."""
    from planner.checker import check_document
    from runtime import replan

    replan.use_planner(planner)
    # the re-plan's NLPs compiled, as on the serial bed before a motion
    # (runtime.replan.compile_ahead): the re-planning process never compiles, so after an
    # update of the model's sources it would otherwise time the interpreted 50-knot NLP
    print(f"re-plan NLPs: {replan.compile_ahead(planner.bed, progress=print)}", flush=True)
    cases = replan_cases(doc)
    from planner.nlp import RepositioningNLP
    from planner.nlp_codegen import codegen_default

    for n in sorted({v.get("rest_intervals", replan.REST_INTERVALS)
                     for v in REPLAN_VARIANTS.values()}):
        if codegen_default():      # into the cache, where _planner finds it
            RepositioningNLP(planner.bed, n, compiled=True, progress=print)
        _ = replan._planner(planner.bed, n).nlp
    print(f"\n== re-plan of the rest of the turn (runtime.replan.plan_rest, in process, "
          f"median of {repeats}; load average {os.getloadavg()[0]:.1f}) ==", flush=True)
    print(f"{'case':26s} {'variant':16s} {'CPU s':>7s} {'wall s':>7s} {'IPOPT it':>9s} "
          f"{'knots':>7s} {'goal':>13s} {'duration s':>10s} {'valid':>6s}")
    rows: dict = {}
    for name, request in cases.items():
        # the variants interleaved, repeat by repeat (this machine's speed drifts by up to
        # half within minutes: measured in session 25)
        cpu: dict = {v: [] for v in REPLAN_VARIANTS}
        wall: dict = {v: [] for v in REPLAN_VARIANTS}
        last: dict = {}
        for _ in range(repeats):
            for variant, kw in REPLAN_VARIANTS.items():
                c0, w0 = time.process_time(), time.perf_counter()
                last[variant] = replan.plan_rest(request, **kw)
                cpu[variant].append(time.process_time() - c0)
                wall[variant].append(time.perf_counter() - w0)
        for variant in REPLAN_VARIANTS:
            res = last[variant]
            sm = res.doc["summary"]
            valid = bool(sm["valid"]) and check_document(res.doc, planner.model).valid
            row = {"cpu_s": float(np.median(cpu[variant])),
                   "wall_s": float(np.median(wall[variant])),
                   "iterations": int(sm["iterations"]), "knots": res.timings["knots"],
                   "goal": res.goal, "duration_s": float(sm["duration_s"]), "valid": valid}
            rows[(name, variant)] = row
            print(f"{name:26s} {variant:16s} {row['cpu_s']:7.3f} {row['wall_s']:7.3f} "
                  f"{row['iterations']:9d} {'/'.join(map(str, row['knots'])):>7s} "
                  f"{res.goal:>13s} {row['duration_s']:10.3f} {str(valid):>6s}", flush=True)
    print("re-plan of the rest of the turn, over the cases (median / max CPU s):")
    for variant in REPLAN_VARIANTS:
        c = [rows[(n, variant)]["cpu_s"] for n in cases]
        w = [rows[(n, variant)]["wall_s"] for n in cases]
        print(f"  {variant:16s} CPU {np.median(c):.3f} / {np.max(c):.3f}   wall "
              f"{np.median(w):.3f} / {np.max(w):.3f}", flush=True)
    mid = [rows[("mid-turn, mu as planned", v)]["cpu_s"] for v in REPLAN_VARIANTS
           if v.startswith("warm")]
    print(f"targets: re-plan of the rest of the turn <= 0.1 s median (issue 9); a warm re-plan "
          f"from a mid-turn state <= 0.03 s (issue 11; here {min(mid):.3f} s CPU)")
    return rows


STOP_SEEDS = int(os.environ.get("CRADLE_BENCH_STOP_SEEDS", "5"))


def stop_comparison(plan, seeds: int = STOP_SEEDS, hold_s: float = 3.0) -> dict:
    """The stop of a detected slip side by side: the plain controlled stop against the stop
    that turns the joints towards more margin first (:mod:`runtime.slip_stop`), same seeds,
    the planned patient, without re-plan (the run ends in the hold): max slip [mm] (median /
    max over the seeds) at the run's end and after the bed has held ``hold_s`` [s] more (the
    demo's push goes on to t = 4 s), and the true no-slip margin held at the end."""
    print(f"\n== the slip's stop, plain against towards more margin first (runtime.slip_stop; "
          f"{seeds} seeds, no re-plan, then {hold_s:g} s of hold) ==", flush=True)
    print(f"{'mu %':>5} {'stop':>22} {'slip at the end mm':>19} {'after the hold mm':>18} "
          f"{'margin held (med)':>18} {'violations':>10}")
    rows = {}
    for mu_f in (0.5, 0.35):
        for relieve in (False, True):
            slips, held, margins, viol = [], [], [], 0
            for seed in range(seeds):
                sc = dataclasses.replace(Scenario.demo(), mu_factor=mu_f, seed=seed)
                run_, bed = execute_then_hold(plan, sc, hold_s, relieve_on_slip=relieve)
                slips.append(run_.summary["max_slip_mm"])
                viol += run_.summary["limit_violations"]
                held.append(1e3 * bed.slip_total)
                margins.append(bed.margin_true)
            rows[(mu_f, relieve)] = {"end": slips, "held": held}
            print(f"{100 * mu_f:5.0f} {'towards margin first' if relieve else 'plain':>22} "
                  f"{np.median(slips):9.1f}/{np.max(slips):<9.1f} "
                  f"{np.median(held):8.1f}/{np.max(held):<9.1f} {np.median(margins):18.3f} "
                  f"{viol:10d}", flush=True)
    return rows


def run(planner: Planner | None = None) -> dict:
    planner = planner or Planner()
    plan = planner.plan(Task.turn("left", angle_deg=30))
    replan_timing(planner, plan.doc)
    stop_comparison(plan)
    worker = ReplanWorker()      # one re-planning process for every run (planner built once)
    worker.start(plan.bed)
    t0 = time.perf_counter()
    cells = slip_table(plan, worker, Scenario.demo().mu_kinetic_factor)
    # a sheet whose kinetic friction is its static one: no jump at the onset, a slide
    cells_static = slip_table(plan, worker, 1.0)
    worker.close()
    false = false_detections(plan)
    print(f"targets (issue 9): max slip <= 5 mm in every cell down to 35 %; 0 false "
          f"detections; mu estimate within 10 %  [{time.perf_counter() - t0:.0f} s]")
    return {"cells": cells, "cells_kinetic_static": cells_static, "false_detections": false}


def slip_table(plan, worker: ReplanWorker, kinetic_factor: float) -> dict:
    """The table over true friction x patient size x :data:`SEEDS` seeds with the sheet's
    kinetic friction ``kinetic_factor`` of its static one."""
    mu = plan.patient.mu
    print(f"\n== slip: 30-degree left turn, planned mu {mu}, FoS "
          f"{plan.limits.factor_of_safety:g}, kinetic friction {kinetic_factor:g} of static, "
          f"{SEEDS} seeds per cell ==", flush=True)
    print(f"{'mu %':>5} {'size %':>6} {'max slip mm (med/max)':>22} {'detect ms (med/max)':>20} "
          f"{'outcomes':>28} {'final mm (med)':>14} {'mu est err % (med/max)':>23} "
          f"{'re-plan s (med/max)':>20}")
    cells = {}
    for mu_f in (1.0, 0.85, 0.7, 0.5, 0.35):
        for size in (0.9, 1.0, 1.1):
            slips, delays, outcomes, finals, errs, waits = [], [], {}, [], [], []
            for seed in range(SEEDS):
                sc = dataclasses.replace(Scenario.demo(), mu_factor=mu_f, a_factor=size,
                                         b_factor=size, seed=seed,
                                         mu_kinetic_factor=kinetic_factor)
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
    return cells


def false_detections(plan) -> int:
    """Slip detections over :data:`NON_SLIP_RUNS` seeded runs that do not slip (size, mass,
    centre of mass, push and seed varied; the demo among them), printed with the count."""
    rng = np.random.default_rng(2026)
    false, slipped, stopped, refused = 0, 0, 0, 0
    for i in range(NON_SLIP_RUNS):
        size = rng.choice([0.9, 1.0, 1.1])
        base = Scenario.demo() if i == 0 or rng.random() < 0.5 else \
            dataclasses.replace(Scenario.demo(), disturbances=())
        sc = base if i == 0 else dataclasses.replace(
            base, mu_factor=1.0, a_factor=size, b_factor=size,
            mass_factor=float(rng.choice([0.8, 1.0, 1.2])),
            com_offset=tuple(float(x) for x in rng.uniform(-0.01, 0.01, 2)), seed=i)
        try:
            run_ = execute_on_virtual_bed(plan, sc, replan_on_slip=False)
        except WeightOffThePlan as exc:     # refused before anything moved: no run
            refused += 1
            print(f"  run {i} refused before moving: size {size}, mass {sc.mass_factor}, com "
                  f"{np.round(sc.com_offset, 3).tolist()}: {exc.one_line()}")
            continue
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
    print(f"false detections: {false} of {NON_SLIP_RUNS - slipped - refused} runs without "
          f"slip ({slipped} runs of the sample slid and are left out, {refused} were refused "
          f"before moving by the weight check; {stopped} of the others were stopped by "
          f"another check)")
    return false
