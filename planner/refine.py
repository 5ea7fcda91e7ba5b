"""The NLP's solution evaluated between its knots, for smoothing through more points than
the NLP has.

The NLP's trajectory is exact between its knots: on interval ``i`` the jerk ``j_i`` is
constant, so the state ``tau`` seconds after knot ``i`` is the triple integrator's

    p(t_i + tau) = p_i + tau pdot_i + tau^2/2 pacc_i + tau^3/6 j_i     (and its rates;
                                                   :func:`planner.nlp.triple_integrator_step`)

with no approximation. :func:`refined` evaluates it at ``m`` equally spaced points of each
interval and gives each the equilibrium ``beta1`` of the moment balance ``F(phi, alpha,
beta1) = 0`` (:meth:`planner.model.functions.BedModel.solve_beta1`; the NLP imposes it at
its knots only). The result is the same motion with ``m`` times the knots: ruckig then
chains one segment per sub-interval (:mod:`planner.smoothing`), as it would through an
NLP with that many knots.

Why: ruckig's jerk-limited segments leave the NLP's motion between knots by more the longer
they are, and the joint profile then exceeds the comfort acceleration between knots; the
uniform time scale that answers it (:func:`planner.strategies.optimal.time_scale`) made
plans of 50 knots 1 to 16 % longer than plans of 100 knots (30 knots: 3 to 33 %). Smoothed
through :data:`SMOOTHING_SEGMENTS` sub-intervals (measured side by side, IPOPT as in
:data:`planner.nlp.IPOPT_OPTIONS`): the turns of 10, 30, 50, 70 and 80 degrees and the
supine from 40 took -0.0 to +1.2 % of 100 knots' durations at 50 knots and -2.6 to +0.1 %
at 30 knots, each in one attempt (the 30-degree turn at 30 knots: 6.666 s, against 7.104 s
unrefined and 6.659 s at 100 knots); over the envelope subset (147 requests) 30 knots
planned every request VALID in one attempt, -10.0 to +0.1 % (median -0.2 %) of 100 knots'
durations.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .nlp import NLPSolution, triple_integrator_step

SMOOTHING_SEGMENTS = 100
"""ruckig segments [-] the refined motion has at least: an NLP of ``N`` intervals is refined
``ceil(SMOOTHING_SEGMENTS / N)`` times (4 at the planner's default 30, none at 100). The
planner smooths through it, or through the NLP's knots alone where that needs the smaller
time scale (:data:`planner.strategies.optimal.SMOOTHING_CHOICE`)."""


def refinement(n_intervals: int, segments: int | None = None) -> int:
    """Sub-intervals per NLP interval, ``ceil(segments / n_intervals)``, at least 1
    (``segments`` default: :data:`SMOOTHING_SEGMENTS`)."""
    segments = SMOOTHING_SEGMENTS if segments is None else segments
    return max(1, -(-int(segments) // int(n_intervals)))


def refined(sol: NLPSolution, solve_beta1, m: int) -> NLPSolution:
    """``sol``'s motion at ``m`` equally spaced points of each of its ``N`` intervals (the
    module docstring): knots ``t`` (N m + 1,) [s], states ``x`` (N m + 1, 12), the interval
    jerks repeated ``m`` times, ``beta1`` [rad] the NLP's at its own knots and
    ``solve_beta1(phi, alpha)`` between them. ``sol`` itself when ``m`` is 1. The solver
    figures (status, iterations, time, constraint values) are ``sol``'s."""
    if m <= 1:
        return sol
    N = len(sol.jerk)
    h = sol.duration / N
    tau = (h * np.arange(m) / m)[None, :, None]               # (1, m, 1)
    X = sol.x[:N, None, :]                                    # (N, 1, 12)
    p, v, a = triple_integrator_step(X[..., 0:4], X[..., 4:8], X[..., 8:12],
                                     sol.jerk[:, None, :], tau)
    x = np.concatenate([np.concatenate([p, v, a], axis=2).reshape(N * m, 12), sol.x[-1:]])
    x[::m] = sol.x           # the knots themselves exactly (tau = 0 is the identity)
    beta1 = np.asarray(solve_beta1(x[:, 2], x[:, 3]), float).ravel()
    beta1[::m] = sol.beta1
    return dataclasses.replace(sol, t=np.linspace(0.0, sol.duration, N * m + 1), x=x,
                               jerk=np.repeat(sol.jerk, m, axis=0), beta1=beta1)


def time_scaled(sol: NLPSolution, scale: float) -> NLPSolution:
    """``sol`` played ``scale`` ``s >= 1`` times slower: knots at ``s t`` [s], the same poses,
    rates ``/ s``, accelerations ``/ s^2``, jerks ``/ s^3`` (the triple integrator's motion of
    duration ``s T``: ``p_s(t) = p(t / s)``). The model is quasi-static, so every pose-only
    row (no-slip, clearance, edges, tensions) is unchanged and every rate-type one divided by
    a power of ``s`` (:func:`planner.strategies.optimal.time_scale`). ``sol`` itself when
    ``scale`` is 1."""
    s = float(scale)
    if s == 1.0:
        return sol
    if not (np.isfinite(s) and s > 1.0):
        raise ValueError(f"scale must be a finite number >= 1, not {scale!r}")
    x = sol.x.copy()
    x[:, 4:8] /= s
    x[:, 8:12] /= s ** 2
    return dataclasses.replace(sol, t=sol.t * s, x=x, jerk=sol.jerk / s ** 3,
                               duration=sol.duration * s)
