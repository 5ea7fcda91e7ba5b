"""Mirror symmetry: on the (symmetric) default bed a right turn is the mirror image of the
left one — ``x_c -> -x_c``, ``phi -> -phi`` (``y_c``, ``alpha`` kept) and, for the joints,
``theta1 <-> pi - theta2``, ``gamma1 <-> -gamma2`` — to 1e-6 (issue 11). Solved
independently they differed at 60 degrees by 1.8e-5 in alpha and 2e-4 rad in gamma (IPOPT
took 16 and 19 iterations to two points within its tolerance); a right request is now
solved as its mirror image (planner.strategies.optimal.mirror_solution), and smoothed as
the mirror image of the left one (planner.smoothing.smooth, ``mirrored``)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.params import Bed, Limits, Patient
from planner.smoothing import mirror_joints
from planner.strategies.optimal import mirror_patient, mirror_symmetric, mirror_task
from planner.tasks import Task

P_MIRROR = np.array([-1.0, 1.0, -1.0, 1.0])


def mirror_q(q: np.ndarray) -> np.ndarray:
    """Joint samples (n, 4) ``(theta1, theta2, gamma1, gamma2)`` under the bed's mirror."""
    return np.column_stack([np.pi - q[:, 1], np.pi - q[:, 0], -q[:, 3], -q[:, 2]])


@pytest.mark.parametrize("kind, angle, limits", [
    ("turn", 30.0, Limits()), ("turn", 60.0, Limits()),
    # mirrored NLP solutions whose ruckig chains were not mirror images (4.9095 s on the
    # left, 4.9009 s on the right): now smoothed through the left's knots and mirrored back
    ("supine", 20.0, Limits(factor_of_safety=2.0))])
def test_left_and_right_turns_are_mirror_images(planner, kind, angle, limits):
    make = Task.turn if kind == "turn" else Task.supine
    left = planner.plan(make("left", angle), Patient(), limits)
    right = planner.plan(make("right", angle), Patient(), limits)
    assert left.valid and right.valid
    assert abs(left.duration_s - right.duration_s) <= 1e-6
    pl, pr = left.samples["p"], right.samples["p"]
    assert pl.shape == pr.shape
    np.testing.assert_allclose(pr * P_MIRROR, pl, rtol=0, atol=1e-6)
    np.testing.assert_allclose(mirror_q(right.samples["q"]), left.samples["q"], rtol=0,
                               atol=1e-6)


def test_mirror_helpers():
    assert mirror_symmetric(Bed())
    assert not mirror_symmetric(dataclasses.replace(Bed(), arm2=0.61))
    assert not mirror_symmetric(dataclasses.replace(Bed(), pivot2=(0.56, 0.25)))
    task = Task.recenter_turn("right", 30.0, 0.05)
    m = mirror_task(task)
    assert (m.side, m.x_start, m.angle) == ("left", -0.05, task.angle)
    assert mirror_task(m) == task
    assert mirror_patient(Patient(com_offset=(0.01, 0.02))).com_offset == (-0.01, 0.02)


def test_mirror_joints_is_the_beds_mirror_and_its_own_inverse():
    q = np.random.default_rng(1).uniform(-2.0, 4.0, (7, 4))
    np.testing.assert_array_equal(mirror_joints(q), mirror_q(q))
    np.testing.assert_allclose(mirror_joints(mirror_joints(q)), q, rtol=0, atol=1e-15)
    np.testing.assert_array_equal(mirror_joints(q, rates=True),
                                  -q[:, [1, 0, 3, 2]])


@pytest.mark.parametrize("angle, patient, x_start, binds", [
    (30.0, Patient(), 0.0, False), (80.0, Patient(), 0.05, True),
    (70.0, Patient(a=0.15, b=0.10, mass=55.0, com_offset=(0.01, 0.0)), -0.03, True),
    (60.0, Patient(a=0.22, b=0.13, mass=110.0, com_offset=(0.01, 0.0)), -0.03, False)])
def test_a_right_request_takes_the_left_ones_alpha_ceiling_reversed(planner, angle, patient,
                                                                    x_start, binds):
    """A right request's NLP parameters carry the mirrored left request's alpha ceiling
    (reversed over the symmetric nodes, not computed again): it equals the ceiling
    computed for the right request itself, exactly."""
    from planner.fold import FOLD_NODES, NO_FOLD
    from planner.strategies.optimal import fold_ceiling, solve_nlp

    np.testing.assert_array_equal(FOLD_NODES[::-1], -FOLD_NODES)
    task = Task.turn("right", angle, x_start=x_start)
    params = solve_nlp(planner.context, task, patient, Limits(), max_iter=3)[3]
    spec = planner.context.spec(task, patient, Limits())
    own = fold_ceiling(planner.model, patient, Limits(), spec)
    assert np.any(own < NO_FOLD) == binds     # a fold near the motion, or none
    np.testing.assert_array_equal(params[-len(FOLD_NODES):], own)
