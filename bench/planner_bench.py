"""Planner benchmark (issue 3): solve times, the same NLP with SLSQP, and durations.

Printed in one run on this machine:
* the optimal 30-degree turn's NLP: build time, cold solve (build excluded and included),
  warm re-solve for another patient;
* the same NLP solved with scipy's SLSQP and finite-difference gradients (values from the
  same CasADi functions, no derivatives), at a small knot count where it can finish and at
  the planner's default knots under a time budget, and the ratio to IPOPT at the same size;
* the smoothed turn's duration against the ruckig time-optimal profile of phi alone under
  the same comfort limits (a lower bound), and against the thesis strategy's duration;
* the minimum no-slip margin with the factor of safety on the smoothed samples;
* the NLP interpreted (expanded SX, the reference) against compiled (generated C, cached per
  bed): build or cache load, cold solve, the same plan (:func:`compiled_vs_interpreted`);
* the envelope (issue 11, :func:`envelope`): turns of 5 to 80 degrees, both sides, three
  patients, two friction coefficients (and two factors of safety with
  ``CRADLE_BENCH_ENVELOPE=full``), supine from each valid turn, recenter, transfer and
  recenter-turn: outcome, attempts, solve time and duration of each request;
* the whole ``cradle plan`` as a user runs it, one process per request (:func:`cli_timing`).
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import os
import time

import casadi as ca
import numpy as np

from planner.feasibility import PlanInfeasible
from planner.guess import initial_guess
from planner.knots import DEFAULT_INTERVALS
from planner.params import Limits, Patient
from planner.planning import Planner
from planner.tasks import Task

ENVELOPE_PATIENTS = {"default": Patient(), "small": Patient(a=0.15, b=0.10, mass=55.0),
                     "large": Patient(a=0.22, b=0.13, mass=110.0)}
"""The envelope's patients (issue 11)."""
ENVELOPE_MU = (0.2, 0.35)
ENVELOPE_FULL = {"angles": (5, 10, 20, 30, 40, 50, 60, 70, 80), "fos": (1.5, 2.0)}
"""The whole envelope of issue 11 (``CRADLE_BENCH_ENVELOPE=full``: 216 turns and their supines)."""
ENVELOPE_SUBSET = {"angles": (5, 10, 30, 50, 70, 80), "fos": (1.5,)}
"""The envelope of one ``make bench`` run: the full grid takes well over ten minutes here, so
every patient, side and friction coefficient, the angles 5/10/30/50/70/80 and FoS 1.5 only."""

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
    x, p, g = nlp._nlp_def["x"], nlp._nlp_def["p"], nlp.g_full     # every row one-sided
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


def _slsqp_ratio(r: dict) -> str:
    """SLSQP's time over IPOPT's, only for an SLSQP run that solved the NLP (a run that
    stopped, e.g. "Singular matrix C in LSQ subproblem" after one iteration, is no
    comparison: its ratio was printed as if it were, sessions 11 to 14)."""
    if not r["success"]:
        return "SLSQP did not solve it: no ratio"
    return f"ratio {r['time_s'] / r['ipopt_time_s']:.0f}x"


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


def _attempt(planner: Planner, task: Task, patient: Patient, limits: Limits) -> dict:
    """Plan ``task``; its outcome: VALID, INVALID (a plan that failed its check), INFEASIBLE
    (with the binding limits and the largest angle) or ERROR (any other exception)."""
    t0 = time.perf_counter()
    row: dict = {"attempts": None, "solve_s": None, "duration_s": None, "detail": ""}
    try:
        s = planner.plan(task, patient, limits).summary
        row.update(outcome="VALID" if s["valid"] else "INVALID", attempts=s["attempts"],
                   solve_s=s["solve_time_s"], duration_s=s["duration_s"])
    except PlanInfeasible as exc:
        largest = ("none" if exc.largest_angle is None
                   else f"{math.degrees(exc.largest_angle):.1f} deg")
        row.update(outcome="INFEASIBLE",
                   detail=f"{','.join(exc.binding) or 'unknown'}; largest {largest}")
    except Exception as exc:  # noqa: BLE001 - reported as a bug
        row.update(outcome="ERROR", detail=f"{type(exc).__name__}: {exc}")
    row["wall_s"] = time.perf_counter() - t0
    return row


def _fmt(x, spec: str) -> str:
    return "-" if x is None else format(x, spec)


def envelope(planner: Planner | None = None, full: bool | None = None) -> list[dict]:
    """Plan the envelope and print one line per request; returns the rows. ``full``
    (default ``$CRADLE_BENCH_ENVELOPE == "full"``): :data:`ENVELOPE_FULL`, else
    :data:`ENVELOPE_SUBSET`."""
    if full is None:
        full = os.environ.get("CRADLE_BENCH_ENVELOPE", "") == "full"
    grid = ENVELOPE_FULL if full else ENVELOPE_SUBSET
    planner = planner or Planner()
    print(f"== envelope ({'full' if full else 'subset'}: angles {grid['angles']} deg, "
          f"FoS {grid['fos']}, mu {ENVELOPE_MU}, patients {', '.join(ENVELOPE_PATIENTS)}) ==",
          flush=True)
    print(f"{'request':<44} {'outcome':<10} {'att':>3} {'solve s':>8} {'dur s':>7} {'wall s':>7}  "
          "detail", flush=True)
    rows = []

    def one(label: str, task: Task, patient: Patient, limits: Limits) -> dict:
        row = {"request": label, **_attempt(planner, task, patient, limits)}
        print(f"{label:<44} {row['outcome']:<10} {_fmt(row['attempts'], '3d')} "
              f"{_fmt(row['solve_s'], '8.3f')} {_fmt(row['duration_s'], '7.3f')} "
              f"{row['wall_s']:7.2f}  {row['detail']}", flush=True)
        rows.append(row)
        return row

    t_start = time.perf_counter()
    for pname, base in ENVELOPE_PATIENTS.items():
        for mu in ENVELOPE_MU:
            patient = dataclasses.replace(base, mu=mu)
            for fos in grid["fos"]:
                limits = Limits(factor_of_safety=fos)
                for angle in grid["angles"]:
                    for side in ("left", "right"):
                        tag = f"{pname} mu {mu} FoS {fos}"
                        r = one(f"turn {side} {angle} ({tag})", Task.turn(side, angle),
                                patient, limits)
                        if r["outcome"] == "VALID":
                            one(f"supine {side} {angle} ({tag})", Task.supine(side, angle),
                                patient, limits)
    patient, limits = Patient(), Limits()
    one("recenter from x = 0.10", Task.recenter(0.10), patient, limits)
    one("transfer by +0.10", Task.transfer(0.10), patient, limits)
    one("recenter+turn left 30 from x = -0.10", Task.recenter_turn("left", 30.0, -0.10),
        patient, limits)
    counts: dict[str, int] = {}
    for r in rows:
        counts[r["outcome"]] = counts.get(r["outcome"], 0) + 1
    valid = [r for r in rows if r["outcome"] == "VALID"]

    def med(key: str) -> float:
        xs = [r[key] for r in valid]
        return float(np.median(xs)) if xs else float("nan")

    print(f"envelope: {len(rows)} requests, {counts}; valid: median solve {med('solve_s'):.3f} s, "
          f"median attempts {med('attempts'):.0f}, median wall {med('wall_s'):.2f} s; "
          f"total {time.perf_counter() - t_start:.0f} s", flush=True)
    return rows


CLI_REQUESTS = (
    ("turn left 30 (default)", ["turn", "--side", "left", "--angle-deg", "30"], None),
    ("turn right 30 (default)", ["turn", "--side", "right", "--angle-deg", "30"], None),
    ("turn left 10 (default)", ["turn", "--side", "left", "--angle-deg", "10"], None),
    ("turn left 50 (default)", ["turn", "--side", "left", "--angle-deg", "50"], None),
    ("turn right 70 (default, mu 0.35)", ["turn", "--side", "right", "--angle-deg", "70"],
     Patient(mu=0.35)),
    ("turn left 30 (small)", ["turn", "--side", "left", "--angle-deg", "30"], "small"),
    ("turn right 50 (small)", ["turn", "--side", "right", "--angle-deg", "50"], "small"),
    ("turn left 30 (large)", ["turn", "--side", "left", "--angle-deg", "30"], "large"),
    ("supine left 30 (default)", ["supine", "--side", "left", "--angle-deg", "30"], None),
    ("recenter from x = 0.10", ["recenter", "--from-x", "0.10"], None),
    ("transfer by +0.10", ["transfer", "--dx", "0.10"], None),
)
"""The requests :func:`cli_timing` runs through the whole ``cradle plan`` (a patient: a
:class:`Patient`, a name of :data:`ENVELOPE_PATIENTS`, or None for the default)."""


CLI_VARIANTS = {"as installed": {},
                "model functions interpreted": {"CRADLE_FUNCTION_CODEGEN": "0"}}
"""The ways :func:`cli_timing` runs each request, interleaved: the variables set for the child."""


def cli_timing(repeats: int = 3, variants: dict | None = None) -> dict:
    """The whole ``cradle plan`` (issue 11: start-up, model and NLP from the caches, solve,
    smoothing, check, save) for each of :data:`CLI_REQUESTS`, each a new process: CPU
    (user + system of the child) and wall time [s], the median of ``repeats``, after one run
    that fills the caches (a first run after an installation compiles the NLP: about 30 s,
    not counted here); each of ``variants`` (:data:`CLI_VARIANTS`) in turn for every repeat,
    so that they share the machine's drift. Returns ``{variant: {request: row}}``."""
    import resource
    import subprocess
    import sys
    import tempfile
    from pathlib import Path

    variants = CLI_VARIANTS if variants is None else variants
    cradle = str(Path(sys.executable).with_name("cradle"))
    base = dict(os.environ)
    base.pop("PYTHONDONTWRITEBYTECODE", None)      # as installed: the byte code is kept
    envs = {name: dict(base, **extra) for name, extra in variants.items()}
    names = list(variants)
    print(f"\n== the whole cradle plan, one process per request (median of {repeats}, the "
          f"variants interleaved; load average {os.getloadavg()[0]:.1f}) ==", flush=True)
    print(f"{'request':<36} {'exit':>4} " + " ".join(f"{'CPU s ' + str(k + 1):>8} "
                                                      f"{'wall s ' + str(k + 1):>8}"
                                                      for k in range(len(names))), flush=True)
    print("  " + "; ".join(f"{k + 1}: {n}" for k, n in enumerate(names)), flush=True)
    rows: dict = {n: {} for n in names}
    with tempfile.TemporaryDirectory() as tmp:
        for label, args, who in CLI_REQUESTS:
            patient = ENVELOPE_PATIENTS.get(who, None) if isinstance(who, str) else who
            argv = [cradle, "plan", *args, "-o", str(Path(tmp) / "plan.json")]
            if patient is not None:
                pfile = Path(tmp) / "patient.toml"
                pfile.write_text("".join(f"{k} = {v!r}\n" for k, v in (
                    ("a", patient.a), ("b", patient.b), ("mass", patient.mass), ("mu", patient.mu))))
                argv += ["--patient", str(pfile)]
            for name in names:
                subprocess.run(argv, env=envs[name], stdout=subprocess.DEVNULL,
                               stderr=subprocess.DEVNULL)
            cpu: dict = {n: [] for n in names}
            wall: dict = {n: [] for n in names}
            codes = {n: 0 for n in names}
            for _ in range(repeats):
                for name in names:
                    r0, t0 = resource.getrusage(resource.RUSAGE_CHILDREN), time.perf_counter()
                    codes[name] = subprocess.run(argv, env=envs[name], stdout=subprocess.DEVNULL,
                                                 stderr=subprocess.DEVNULL).returncode
                    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
                    wall[name].append(time.perf_counter() - t0)
                    cpu[name].append(r1.ru_utime - r0.ru_utime + r1.ru_stime - r0.ru_stime)
            for name in names:
                rows[name][label] = {"exit": codes[name], "cpu_s": float(np.median(cpu[name])),
                                     "wall_s": float(np.median(wall[name]))}
            code = max(codes.values(), key=abs)
            print(f"{label:<36} {code:>4d} " + " ".join(
                f"{rows[n][label]['cpu_s']:8.3f} {rows[n][label]['wall_s']:8.3f}" for n in names),
                flush=True)
    for name in names:
        cpus = [r["cpu_s"] for r in rows[name].values()]
        print(f"whole cradle plan, {name}: median CPU {np.median(cpus):.3f} s, max "
              f"{np.max(cpus):.3f} s over {len(cpus)} requests (target: median <= 1 s)",
              flush=True)
    return rows


KNOT_REQUESTS = (
    ("turn left 30 (default)", Task("turn", "left", math.radians(30.0)), Patient()),
    ("turn left 10 (default)", Task("turn", "left", math.radians(10.0)), Patient()),
    ("turn left 60 (default)", Task("turn", "left", math.radians(60.0)), Patient()),
    ("turn right 70 (default, mu 0.35)", Task("turn", "right", math.radians(70.0)),
     Patient(mu=0.35)),
    ("turn left 50 (small)", Task("turn", "left", math.radians(50.0)), "small"),
    ("turn left 30 (large)", Task("turn", "left", math.radians(30.0)), "large"),
)
"""The requests :func:`knots_side_by_side` plans at each knot count."""
KNOT_VARIANTS = ((100, True), (50, True), (30, True), (50, False), (30, False))
"""The knot counts :func:`knots_side_by_side` plans at, each smoothed through at least
:data:`planner.refine.SMOOTHING_SEGMENTS` segments (True) or through the NLP's knots alone
(False, as before session 12)."""


def knots_side_by_side(variants: tuple[tuple[int, bool], ...] = KNOT_VARIANTS) -> dict:
    """Fewer knots, weighed (issue 11): each of :data:`KNOT_REQUESTS` planned at each of
    ``variants`` (knots, refined; the NLP compiled, in this process): IPOPT's time [s] and
    iterations, the NLP solves used, the smoothed duration [s] and the smoothing's time
    scale (unrefined, a coarser plan is stretched more: its profile overshoots the limits
    more between knots), VALID."""
    from planner import refine

    print(f"\n== fewer knots (in process, the NLP compiled; load average "
          f"{os.getloadavg()[0]:.1f}) ==", flush=True)
    print(f"{'request':<36} {'knots':>5} {'refined':>7} {'solve s':>8} {'it':>4} {'att':>3} "
          f"{'dur s':>7} {'scale':>6} {'valid':>6}", flush=True)
    rows: dict = {}
    segments = refine.SMOOTHING_SEGMENTS
    planners: dict = {}
    try:
        for n, refined in variants:
            refine.SMOOTHING_SEGMENTS = segments if refined else 1
            planner = planners.setdefault(n, Planner(n_intervals=n, progress=lambda msg: None))
            _ = planner.nlp
            for label, task, who in KNOT_REQUESTS:
                patient = ENVELOPE_PATIENTS[who] if isinstance(who, str) else who
                s = planner.plan(task, patient, Limits()).summary
                rows[(label, n, refined)] = s
                print(f"{label:<36} {n:5d} {str(refined):>7} {s['solve_time_s']:8.3f} "
                      f"{s['iterations']:4d} {s['attempts']:3d} {s['duration_s']:7.3f} "
                      f"{s.get('time_scale', 1.0):6.3f} {str(s['valid']):>6}", flush=True)
    finally:
        refine.SMOOTHING_SEGMENTS = segments
    first = variants[0]
    for n, refined in variants:
        solve = [rows[(label, n, refined)]["solve_time_s"] for label, *_ in KNOT_REQUESTS]
        longer = [rows[(label, n, refined)]["duration_s"]
                  / rows[(label, *first)]["duration_s"] - 1 for label, *_ in KNOT_REQUESTS]
        print(f"{n:3d} knots{'' if refined else ', unrefined'}: median solve "
              f"{np.median(solve):.3f} s, duration {100 * min(longer):+.1f} to "
              f"{100 * max(longer):+.1f} % against {first[0]} knots", flush=True)
    return rows


def fatrop_side_by_side(n_intervals: int = DEFAULT_INTERVALS) -> dict:
    """fatrop against IPOPT on the same NLP (the default 30-degree turn, ``n_intervals``
    knots, the same guess and parameters): solve time [s], iterations, the time in the NLP's
    functions [s] and the optimum's duration [s]. IPOPT's functions are the compiled
    library; fatrop's both interpreted (its structure detected in the expanded NLP) and
    compiled (the un-expanded NLP's functions as C, cached, its stage sizes given:
    :class:`planner.nlp_fatrop.FatropRepositioningNLP` with ``compiled=True``). Returns also
    the compiled fatrop NLP (``fatrop_nlp``) for :func:`fatrop_over_envelope`."""
    from planner.guess import initial_guess
    from planner.nlp_fatrop import FatropRepositioningNLP

    planner = Planner(n_intervals=n_intervals, progress=lambda msg: None)
    task, patient, limits = Task("turn", "left", math.radians(30.0)), Patient(), Limits()
    sol, spec, _, params = planner.solve_nlp(task, patient, limits)
    w0 = initial_guess(planner.model, planner.nlp, spec, patient, limits)
    again = planner.nlp.solve(params, w0)
    fns = sum(v for k, v in planner.nlp.solver.stats().items()
              if k.startswith("t_proc_nlp") and isinstance(v, float))
    line = (f"\nIPOPT (compiled) against fatrop, {n_intervals} knots, 30-degree turn: "
            f"IPOPT {again.solve_time_s:.3f} s ({again.iterations} it, functions {fns:.3f} s, "
            f"duration {again.duration:.4f} s)")
    out = {"ipopt_s": again.solve_time_s, "ipopt_functions_s": fns}
    t0 = time.perf_counter()
    compiled = FatropRepositioningNLP(planner.bed, n_intervals, compiled=True,
                                      progress=lambda msg: print(msg, flush=True))
    out["fatrop_compiled_build_s"] = time.perf_counter() - t0
    for name, fat in (("interpreted", FatropRepositioningNLP(planner.bed, n_intervals)),
                      (f"compiled ({compiled.codegen_status}, "
                       f"{out['fatrop_compiled_build_s']:.1f} s)", compiled)):
        fs = min((fat.solve(params, w0) for _ in range(2)), key=lambda r: r.solve_time_s)
        fat_fns = sum(v for k, v in fs.raw["stats"].items()
                      if k.startswith("t_proc_nlp") and isinstance(v, float))
        line += (f"; fatrop {name} {fs.solve_time_s:.3f} s ({fs.iterations} it, functions "
                 f"{fat_fns:.3f} s, its own {fs.solve_time_s - fat_fns:.3f} s, duration "
                 f"{fs.duration:.4f} s)")
        key = "fatrop" if fat is not compiled else "fatrop_compiled"
        out.update({f"{key}_s": fs.solve_time_s, f"{key}_functions_s": fat_fns})
    print(line, flush=True)
    out["fatrop_nlp"] = compiled
    return out


@contextlib.contextmanager
def recording_solves(nlp):
    """Within the block, every cold solve of ``nlp`` (:meth:`planner.nlp.RepositioningNLP.solve`
    without multipliers, every row imposed) appends ``(params, w0, max_iter)`` to the yielded
    list: the NLP problems a pipeline posed, to be solved again by another solver."""
    problems: list = []
    solve = nlp.solve

    def recorded(params, w0, warm=None, max_iter=None, free_rows=()):
        if warm is None and not free_rows:   # (fatrop's NLP has no rows to leave free)
            problems.append((np.array(params, float), np.array(w0, float), max_iter))
        return solve(params, w0, warm=warm, max_iter=max_iter, free_rows=free_rows)

    nlp.solve = recorded
    try:
        yield problems
    finally:
        del nlp.solve       # the method again


def fatrop_over_envelope(planner: Planner, fatrop_nlp, problems: list) -> dict:
    """Every NLP problem the envelope posed (:func:`recording_solves`) solved again by IPOPT
    (``planner.nlp``, compiled) and by fatrop (``fatrop_nlp``, compiled), interleaved, from
    the same guess: per solver the solves that succeeded, the median, 90th percentile and
    largest solve time [s] and iteration count, and how many reached IPOPT's optimum
    (objective within 1e-6 relative)."""
    ip, fa = [], []
    for params, w0, max_iter in problems:
        a = planner.nlp.solve(params, w0, max_iter=max_iter)
        b = fatrop_nlp.solve(params, w0)
        ip.append((a.solve_time_s, a.iterations, a.success, a.objective))
        fa.append((b.solve_time_s, b.iterations, b.success, b.objective))
    out: dict = {"problems": len(problems)}
    for name, rows in (("IPOPT", ip), ("fatrop", fa)):
        r = np.array(rows, float).reshape(-1, 4)
        same = np.abs(r[:, 3] - np.array([x[3] for x in ip])) <= 1e-6 * np.abs(r[:, 3])
        out[name] = {"succeeded": int(r[:, 2].sum()), "same_optimum": int((same & (r[:, 2] > 0)).sum()),
                     "median_s": float(np.median(r[:, 0])), "p90_s": float(np.percentile(r[:, 0], 90)),
                     "max_s": float(r[:, 0].max()), "median_it": float(np.median(r[:, 1])),
                     "max_it": int(r[:, 1].max()), "total_s": float(r[:, 0].sum())}
    print(f"\n== IPOPT against fatrop (both compiled), the envelope's {len(problems)} NLP solves "
          f"posed again, interleaved, the same guesses ==", flush=True)
    print(f"{'solver':8} {'succeeded':>9} {'same opt':>8} {'median s':>8} {'p90 s':>7} "
          f"{'max s':>7} {'total s':>7} {'med it':>6} {'max it':>6}")
    for name in ("IPOPT", "fatrop"):
        o = out[name]
        print(f"{name:8} {o['succeeded']:9d} {o['same_optimum']:8d} {o['median_s']:8.3f} "
              f"{o['p90_s']:7.3f} {o['max_s']:7.3f} {o['total_s']:7.1f} {o['median_it']:6.0f} "
              f"{o['max_it']:6d}", flush=True)
    return out


LIBRARY_ANGLES = (10.0, 30.0, 50.0, 70.0)
"""The turns of the warm-start library [deg] (:func:`library_warm_starts`)."""


def _param_part(nlp, params, name: str) -> np.ndarray:
    """The part ``name`` of an NLP parameter vector (:data:`planner.nlp.PARAMETER_LAYOUT`,
    :func:`planner.nlp.split_parameters`)."""
    from planner.nlp import PARAMETER_LAYOUT, split_parameters

    parts = split_parameters(ca.DM(np.asarray(params, float)), nlp._param_sizes)
    return np.asarray(parts[[n for n, _ in PARAMETER_LAYOUT].index(name)], float).ravel()


def library_warm_starts(planner: Planner, problems: list,
                        angles: tuple[float, ...] = LIBRARY_ANGLES) -> dict:
    """Warm starts from a small library of solved turns, against the cold start, on every NLP
    problem the envelope posed (:func:`recording_solves`): the library is the envelope's own
    solutions of the default patient's turns from supine at ``angles`` [deg] with its first
    friction (primal and dual); each other problem is solved from the library turn nearest
    in angle (``|phi_goal - phi_start|``): ``library``, IPOPT's warm start (primal and dual,
    ``warm_start_init_point``, :meth:`planner.nlp.RepositioningNLP.solve` with ``warm``);
    ``library primal``, that turn's solution as the guess of the cold solver; ``cold``, from
    its own guess; interleaved. Returns per start the solves that succeeded, how many reached the cold
    optimum (objective within 1e-6 relative), the median and largest time [s] and iterations."""
    nlp = planner.nlp
    default = Patient().vector()
    mu_first = min(float(_param_part(nlp, p, "mu_eff")[0]) for p, _, _ in problems)
    library: dict[float, object] = {}
    for params, w0, max_iter in problems:
        start, goal = _param_part(nlp, params, "p_start"), _param_part(nlp, params, "p_goal")
        turn = abs(math.degrees(goal[2] - start[2]))
        if (np.allclose(_param_part(nlp, params, "pat"), default) and abs(start[2]) < 1e-9
                and float(_param_part(nlp, params, "mu_eff")[0]) == mu_first):
            for a in angles:
                if abs(turn - a) < 1e-6 and a not in library:
                    sol = nlp.solve(params, w0, max_iter=max_iter)
                    if sol.success:
                        library[a] = sol
    rows: dict[str, list] = {"cold": [], "library": [], "library primal": []}
    for params, w0, max_iter in problems if library else ():
        start, goal = _param_part(nlp, params, "p_start"), _param_part(nlp, params, "p_goal")
        turn = abs(math.degrees(goal[2] - start[2]))
        if (np.allclose(_param_part(nlp, params, "pat"), default) and abs(start[2]) < 1e-9
                and float(_param_part(nlp, params, "mu_eff")[0]) == mu_first
                and any(abs(turn - a) < 1e-6 for a in library)):
            continue          # a library turn itself: not compared
        near = library[min(library, key=lambda a: abs(a - turn))]
        cold = nlp.solve(params, w0, max_iter=max_iter)
        warm = nlp.solve(params, near.raw["w"], warm=near.raw)
        primal = nlp.solve(params, near.raw["w"], max_iter=max_iter)
        for name, sol in (("cold", cold), ("library", warm), ("library primal", primal)):
            same = sol.success and cold.success and abs(sol.objective - cold.objective) <= \
                1e-6 * abs(cold.objective)
            rows[name].append((sol.solve_time_s, sol.iterations, sol.success, same))
    out: dict = {"library": sorted(library), "problems": len(rows["cold"])}
    print(f"\n== warm starts from a library of solved turns ({', '.join(f'{a:g}' for a in sorted(library))}"
          f" deg, the default patient), against the cold start: the envelope's other "
          f"{len(rows['cold'])} NLP solves, interleaved ==", flush=True)
    print(f"{'start':14} {'succeeded':>9} {'same opt':>8} {'median s':>8} {'max s':>7} "
          f"{'med it':>6} {'max it':>6}")
    for name, r in rows.items():
        a = np.array(r, float).reshape(-1, 4)
        if not len(a):
            continue
        out[name] = {"succeeded": int(a[:, 2].sum()), "same_optimum": int(a[:, 3].sum()),
                     "median_s": float(np.median(a[:, 0])), "max_s": float(a[:, 0].max()),
                     "median_it": float(np.median(a[:, 1])), "max_it": int(a[:, 1].max())}
        o = out[name]
        print(f"{name:8} {o['succeeded']:9d} {o['same_optimum']:8d} {o['median_s']:8.3f} "
              f"{o['max_s']:7.3f} {o['median_it']:6.0f} {o['max_it']:6d}", flush=True)
    return out


def check_side_by_side(planner: Planner, doc: dict, repeats: int = 5) -> dict:
    """The replay check of one plan with the model's functions compiled and interpreted
    (:mod:`planner.function_codegen`), interleaved: CPU medians [s] and whether the two
    reports are the same."""
    from planner.checker import check_document
    from planner.constraints import StageConstraints
    from planner.model.forward import ForwardModel
    from planner.model.functions import BedModel

    def parts():
        model = BedModel(planner.bed)
        return model, ForwardModel(model), StageConstraints(planner.bed)

    compiled = parts()
    saved = os.environ.get("CRADLE_FUNCTION_CODEGEN")
    os.environ["CRADLE_FUNCTION_CODEGEN"] = "0"
    try:
        interpreted = parts()
    finally:
        if saved is None:
            del os.environ["CRADLE_FUNCTION_CODEGEN"]
        else:
            os.environ["CRADLE_FUNCTION_CODEGEN"] = saved
    times: dict = {"compiled": [], "interpreted": []}
    reports = {}
    for _ in range(repeats):
        for name, fns in (("compiled", compiled), ("interpreted", interpreted)):
            c0 = time.process_time()
            reports[name] = check_document(doc, *fns)
            times[name].append(time.process_time() - c0)
    same = bool(np.array_equal(reports["compiled"].p_replayed, reports["interpreted"].p_replayed))
    n = len(reports["compiled"].p_replayed)
    print(f"\nreplay check of the 60-degree turn ({n} samples): model functions compiled "
          f"{np.median(times['compiled']):.3f} s, interpreted {np.median(times['interpreted']):.3f} s "
          f"CPU (medians of {repeats}, interleaved); the same replay: {same}", flush=True)
    return {k: float(np.median(v)) for k, v in times.items()} | {"same": same}


def compiled_vs_interpreted(task: Task, patient: Patient, limits: Limits) -> dict:
    """The NLP interpreted (expanded SX) and compiled (cached C), side by side: build or
    cache load [s], cold solve [s], and the largest difference of the solutions."""
    out = {}
    sols = {}
    for compiled in (False, True):
        t0 = time.perf_counter()
        pl = Planner(compiled=compiled)
        nlp = pl.nlp
        build = time.perf_counter() - t0
        sol, *_ = pl.solve_nlp(task, patient, limits)
        sols[compiled] = sol
        out[compiled] = {"build_s": build, "cold_s": sol.solve_time_s, "how": nlp.codegen_status,
                         "iterations": sol.iterations}
    diff = float(np.max(np.abs(sols[True].raw["w"] - sols[False].raw["w"])))
    for compiled, name in ((False, "interpreted (SX)"), (True, "compiled (C)    ")):
        o = out[compiled]
        print(f"NLP {name}  build/load {o['build_s']:7.3f} s   cold solve {o['cold_s']:7.3f} s   "
              f"({o['iterations']} iterations; {o['how']})")
    print(f"largest difference of the two solutions  {diff:.2e}")
    return {"interpreted": out[False], "compiled": out[True], "max_diff": diff}


def run() -> dict:
    task = Task("turn", "left", math.radians(30.0))
    patient, limits = Patient(), Limits()
    t0 = time.perf_counter()
    planner = Planner()
    print(f"== planner: 30-degree left turn, default patient, {planner.n_intervals} knots ==",
          flush=True)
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

    codegen = compiled_vs_interpreted(task, patient, limits)
    check = check_side_by_side(planner, planner.plan(Task("turn", "left", math.radians(60.0)),
                                                     patient, limits).doc)
    with recording_solves(planner.nlp) as problems:
        env = envelope(planner)
    cli = cli_timing()
    knots = knots_side_by_side()
    fatrop = fatrop_side_by_side()
    fatrop["envelope"] = fatrop_over_envelope(planner, fatrop.pop("fatrop_nlp"), problems)
    library = library_warm_starts(planner, problems)

    small = Planner(n_intervals=20)
    r20 = slsqp_solve(small, task, patient, limits, SLSQP_BUDGET_S)
    print(f"SLSQP + finite differences, 20 knots {r20['time_s']:8.3f} s   ({r20['iterations']} iterations, "
          f"{r20['message']}); IPOPT same NLP {r20['ipopt_time_s']:.3f} s; {_slsqp_ratio(r20)}")
    r_def = slsqp_solve(planner, task, patient, limits, SLSQP_BUDGET_S)
    print(f"SLSQP + finite differences, {planner.n_intervals} knots {r_def['time_s']:8.3f} s   "
          f"({r_def['iterations']} iterations, {r_def['message']}); "
          f"IPOPT {r_def['ipopt_time_s']:.3f} s; {_slsqp_ratio(r_def)}")
    return {"build_s": build, "cold_s": cold, "warm_s": warm.solve_time_s,
            "duration_s": s["duration_s"], "lower_bound_s": lb,
            "thesis_duration_s": thesis["duration_s"], "min_margin_with_fos": s["min_margin_with_fos"],
            "slsqp_20": r20, "slsqp_default": r_def, "codegen": codegen, "envelope": env,
            "library_warm_starts": library,
            "cli": cli, "check": check, "knots": knots,
            "fatrop": fatrop}


if __name__ == "__main__":
    run()
