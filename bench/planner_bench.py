"""Planner benchmark (issue 3): solve times, the same NLP with SLSQP, and durations.

Printed in one run on this machine:
* the optimal 30-degree turn's NLP: build time, cold solve (build excluded and included),
  warm re-solve for another patient;
* the same NLP solved with scipy's SLSQP and finite-difference gradients (values from the
  same CasADi functions, no derivatives), at a small knot count where it can finish and at
  100 knots under a time budget, and the ratio to IPOPT at the same size;
* the smoothed turn's duration against the ruckig time-optimal profile of phi alone under
  the same comfort limits (a lower bound), and against the thesis strategy's duration;
* the minimum no-slip margin with the factor of safety on the smoothed samples.
"""

from __future__ import annotations

import math
import time

import casadi as ca
import numpy as np

from planner.guess import initial_guess
from planner.params import Limits, Patient
from planner.planning import Planner
from planner.tasks import Task

SLSQP_BUDGET_S = 60.0
"""Wall-time budget for one SLSQP run [s]."""


class _Budget(Exception):
    pass


def slsqp_solve(planner: Planner, task: Task, patient: Patient, limits: Limits, budget_s: float):
    """Solve the planner's NLP with scipy's SLSQP, finite-difference gradients."""
    from scipy.optimize import minimize

    nlp = planner.nlp
    sol_ref, spec, sheet, params = planner.solve_nlp(task, patient, limits)
    w0 = initial_guess(planner.model, nlp, spec, patient, limits)
    x, p, g = nlp._nlp_def["x"], nlp._nlp_def["p"], nlp._nlp_def["g"]
    f_fn = ca.Function("f", [x, p], [nlp._nlp_def["f"]])
    # rows that depend on no variable (the goal rows of components the task leaves free,
    # 0 = 0) make SLSQP's least-squares subproblem singular: drop them
    sp = ca.jacobian(g, x).sparsity()
    rows = set(sp.row())
    live = np.array([r in rows for r in range(g.numel())])
    eq_rows = np.nonzero(live[:nlp._n_eq])[0]
    in_rows = nlp._n_eq + np.nonzero(live[nlp._n_eq:])[0]
    g_fn = ca.Function("g", [x, p], [g])
    lbw, ubw = nlp.bounds()
    bounds = [(None if not np.isfinite(lo) else lo, None if not np.isfinite(hi) else hi)
              for lo, hi in zip(lbw, ubw)]
    t0 = time.perf_counter()
    it = [0]

    def cb(_):
        it[0] += 1
        if time.perf_counter() - t0 > budget_s:
            raise _Budget()

    cons = [{"type": "eq", "fun": lambda w: np.asarray(g_fn(w, params)).ravel()[eq_rows]},
            {"type": "ineq", "fun": lambda w: -np.asarray(g_fn(w, params)).ravel()[in_rows]}]
    try:
        res = minimize(lambda w: float(f_fn(w, params)), w0, method="SLSQP", bounds=bounds,
                       constraints=cons, callback=cb, options={"maxiter": 500, "ftol": 1e-8})
        ok, T, msg = bool(res.success), float(res.x[-1]), res.message
    except _Budget:
        ok, T, msg = False, float("nan"), f"stopped at the {budget_s:.0f} s budget"
    return {"success": ok, "time_s": time.perf_counter() - t0, "iterations": it[0],
            "duration_s": T, "message": msg, "ipopt_time_s": sol_ref.solve_time_s,
            "ipopt_duration_s": sol_ref.duration}


def phi_lower_bound(angle: float, limits: Limits) -> float:
    """Time-optimal rest-to-rest profile of phi alone under the comfort limits (ruckig)."""
    from ruckig import InputParameter, Result, Ruckig, Trajectory

    inp = InputParameter(1)
    inp.current_position = [0.0]
    inp.target_position = [angle]
    inp.max_velocity = [limits.phi_rate]
    inp.max_acceleration = [limits.phi_acc]
    inp.max_jerk = [limits.phi_jerk]
    traj = Trajectory(1)
    res = Ruckig(1).calculate(inp, traj)
    assert res in (Result.Working, Result.Finished)
    return traj.duration


def run() -> dict:
    task = Task("turn", "left", math.radians(30.0))
    patient, limits = Patient(), Limits()
    print("== planner: 30-degree left turn, default patient, 100 knots ==", flush=True)
    t0 = time.perf_counter()
    planner = Planner()
    nlp = planner.nlp
    build = time.perf_counter() - t0
    sol, *_ = planner.solve_nlp(task, patient, limits)
    cold = sol.solve_time_s
    other = Patient(a=0.20, b=0.12, mass=90.0, mu=0.25)
    _, spec2, sheet2, params2 = planner.solve_nlp(task, other, limits)
    # warm re-solve: from the first patient's solution and multipliers
    nlp._warm_solver()  # build excluded
    warm = nlp.solve(params2, sol.raw["w"], warm=sol.raw)
    print(f"NLP build (once per bed)            {build:8.3f} s   ({nlp.n_w} variables)")
    print(f"cold solve, build excluded          {cold:8.3f} s   ({sol.iterations} iterations, "
          f"{sol.status}) target < 0.3 s")
    print(f"cold solve, build included          {build + cold:8.3f} s")
    print(f"warm re-solve, another patient      {warm.solve_time_s:8.3f} s   ({warm.iterations} iterations, "
          f"{warm.status}) target < 0.1 s")

    result = planner.plan(task, patient, limits)
    s = result.summary
    lb = phi_lower_bound(task.angle, limits)
    thesis = planner.plan(task, patient, limits, strategy="thesis").summary
    print(f"smoothed plan duration              {s['duration_s']:8.3f} s   (NLP {sol.duration:.3f} s, "
          f"{s['attempts']} attempt(s))")
    print(f"lower bound (ruckig, phi alone)     {lb:8.3f} s   ratio {s['duration_s'] / lb:.3f} "
          f"(target <= 1.15)")
    print(f"thesis strategy duration            {thesis['duration_s']:8.3f} s   ratio "
          f"{s['duration_s'] / thesis['duration_s']:.3f} (target < 0.7), "
          f"thesis plan valid: {thesis['valid']}")
    print(f"min margin with FoS (smoothed)      {s['min_margin_with_fos']:8.4f}     (target >= 0); "
          f"without FoS {s['min_margin']:.4f}")

    small = Planner(n_intervals=20)
    r20 = slsqp_solve(small, task, patient, limits, SLSQP_BUDGET_S)
    print(f"SLSQP + finite differences, 20 knots {r20['time_s']:8.3f} s   ({r20['iterations']} iterations, "
          f"{r20['message']}); "
          f"IPOPT same NLP {r20['ipopt_time_s']:.3f} s; ratio {r20['time_s'] / r20['ipopt_time_s']:.0f}x")
    r100 = slsqp_solve(planner, task, patient, limits, SLSQP_BUDGET_S)
    print(f"SLSQP + finite differences, 100 knots {r100['time_s']:7.3f} s   "
          f"({r100['iterations']} iterations, "
          f"{r100['message']}); "
          f"IPOPT {r100['ipopt_time_s']:.3f} s; ratio >= {r100['time_s'] / r100['ipopt_time_s']:.0f}x")
    return {"build_s": build, "cold_s": cold, "warm_s": warm.solve_time_s,
            "duration_s": s["duration_s"], "lower_bound_s": lb,
            "thesis_duration_s": thesis["duration_s"], "min_margin_with_fos": s["min_margin_with_fos"],
            "slsqp_20": r20, "slsqp_100": r100}


if __name__ == "__main__":
    run()
