"""How many knot intervals the planner's NLP has unless told (a module of its own: the
command line reads it without loading CasADi)."""

DEFAULT_INTERVALS = 30
"""Knot intervals of the planner's NLP unless told (``cradle plan --knots``). With the
smoothing through the NLP's motion between its knots (:mod:`planner.refine`), 30 knots plan
as long a motion as 100 in a third of the solve time: measured side by side over the
envelope subset (147 requests, one run each), 30 knots all VALID in one attempt, durations
-10.0 to +0.1 % (median -0.2 %) of 100 knots', median solve 0.136 s against 0.483 s, median
wall 0.22 s against 0.58 s; 25 knots all in one attempt but up to +3.5 %; 20 knots median
solve 0.091 s, two requests in a second attempt, up to +6.2 %."""
