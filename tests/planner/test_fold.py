"""The fold's alpha ceiling (planner.fold): below the fold everywhere between its nodes,
inactive where no fold lies in the alpha range, the same row in the NLP as in NumPy."""

from __future__ import annotations

import math

import numpy as np
import pytest

from planner.fold import (
    FOLD_NODES,
    NO_FOLD,
    ceiling,
    ceiling_function,
    ceiling_values,
    inactive_values,
)
from planner.guess import branch_alpha_max
from planner.params import Limits, Patient

PATIENTS = {"default": Patient(), "small": Patient(a=0.15, b=0.10, mass=55.0),
            "large": Patient(a=0.22, b=0.13, mass=110.0)}


@pytest.mark.parametrize("name", sorted(PATIENTS))
def test_the_ceiling_lies_below_the_fold_between_the_nodes(planner, name):
    patient, limits = PATIENTS[name], Limits()
    start = np.array([0.0, 0.15, 0.0, math.radians(100.0)])
    goal = np.array([0.0, 0.19, math.radians(85.0), math.radians(50.0)])
    values = ceiling_values(planner.model, patient, limits, [start, goal])
    binding = 0
    for phi_deg in np.arange(55.0, 85.01, 0.7):      # between the nodes, not on them
        phi = math.radians(phi_deg)
        c = float(ceiling(phi, values))
        for y in (0.15, 0.19):
            fold = branch_alpha_max(planner.model, np.array([0.0, y, phi, 0.0]), patient,
                                    limits, 0.0)
            if fold < limits.alpha_max:
                binding += 1
                # below the fold between the nodes, not only at them (measured: by 2.1, 1.8
                # and 0.4 deg at the least for the default, the small and the large patient,
                # the last where the fold enters the alpha range at 65 deg and is steepest)
                assert c < fold, (phi_deg, y, math.degrees(c), math.degrees(fold))
    assert binding > 10          # the fold was there to be tested
    # well away from the fold (beyond the neighbouring node) the ceiling cannot bind
    for phi_deg in np.arange(0.0, 50.0, 2.3):
        assert float(ceiling(math.radians(phi_deg), values)) == pytest.approx(NO_FOLD)


def test_no_fold_in_range_means_an_inactive_ceiling(planner):
    start = np.array([0.0, 0.15, 0.0, math.radians(100.0)])
    goal = np.array([0.0, 0.15, math.radians(30.0), math.radians(80.0)])
    values = ceiling_values(planner.model, Patient(), Limits(), [start, goal])
    np.testing.assert_array_equal(values, inactive_values())
    assert float(ceiling(math.radians(30.0), values)) == pytest.approx(NO_FOLD)


def test_the_nlp_row_is_the_numpy_ceiling():
    rng = np.random.default_rng(3)
    values = rng.uniform(0.5, 2.0, len(FOLD_NODES))
    fn = ceiling_function()
    for phi in (*rng.uniform(-1.7, 1.7, 20), FOLD_NODES[5], -2.0, 2.0):
        alpha = 1.0
        # linear interpolation of the node values, constant beyond the end nodes
        expected = alpha - np.interp(phi, FOLD_NODES, values)
        assert float(fn(phi, alpha, values)) == pytest.approx(expected, abs=1e-12)


@pytest.mark.parametrize("patient", [Patient(), Patient(a=0.15, b=0.10, mass=55.0),
                                     Patient(a=0.22, b=0.13, mass=110.0, com_offset=(0.02, 0.0))])
def test_the_coarse_to_fine_search_finds_the_full_grids_fold(planner, patient):
    """fold_alphas searches every FOLD_COARSE-th alpha first, then between: the same alphas
    as the full grid (``coarse=1``) at every node and for several centres, folds found at
    many nodes and the whole range on the flat side at the others."""
    from planner.fold import FOLD_COARSE, fold_alphas

    assert FOLD_COARSE > 1
    centres = [(0.0, 0.15), (0.05, 0.13), (-0.04, 0.2)]
    full = fold_alphas(planner.model, patient, Limits(), centres, FOLD_NODES, coarse=1)
    fast = fold_alphas(planner.model, patient, Limits(), centres, FOLD_NODES)
    np.testing.assert_array_equal(fast, full)
    assert 0.2 < np.mean(full < Limits().alpha_max) < 1.0
