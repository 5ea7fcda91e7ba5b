"""The NLP's guess from the rest of a running plan (planner.guess.remainder_guess)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from planner.guess import initial_guess, remainder_guess
from planner.params import Limits, Patient
from planner.tasks import Task, start_of_measured


def test_the_rest_of_the_turn_is_mapped_onto_the_new_start_and_goal(planner, plan_doc):
    """From the default turn held at 0.45 of its duration, for the rest of the turn and for a
    smaller turn: the guess starts at the held pose at rest, ends at the goal's x, y and phi
    at rest, turns monotonically, and lasts at least the minimum-jerk guess's duration; from
    the turn's end nothing remains (None)."""
    patient, limits = Patient(), Limits()
    s, knots = plan_doc["samples"], plan_doc["knots"]
    i = int(0.45 * (len(s["t"]) - 1))
    start = start_of_measured(s["p"][i], s["q"][i], patient, planner.model, "test",
                              planner.forward)
    nlp = planner.nlp
    for angle in (math.radians(30.0), math.radians(20.0)):
        task = dataclasses.replace(Task("turn", "left", angle), start=start)
        spec = planner.spec(task, patient, limits)
        w0 = remainder_guess(planner.model, nlp, spec, patient, limits, knots)
        assert w0 is not None
        X, _, B, T = nlp.unpack(w0)
        np.testing.assert_allclose(X[0, 0:4], spec.p_start, atol=1e-12)
        np.testing.assert_allclose(X[-1, 0:3], spec.p_goal[0:3], atol=1e-12)
        assert np.all(X[[0, -1], 4:12] == 0.0)
        assert np.all(np.diff(X[:, 2]) >= -1e-12)
        assert np.all((np.pi / 2 < B) & (B < np.pi / 2 + X[:, 3]))
        assert T >= nlp.unpack(initial_guess(planner.model, nlp, spec, patient, limits))[3] - 1e-12
    end = start_of_measured(s["p"][-1], s["q"][-1], patient, planner.model, "test",
                            planner.forward)
    spec = planner.spec(dataclasses.replace(Task("turn", "left", math.radians(30.0)),
                                            start=end), patient, limits)
    assert remainder_guess(planner.model, nlp, spec, patient, limits, knots) is None
