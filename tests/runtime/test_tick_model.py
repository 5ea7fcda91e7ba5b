"""The tick function (runtime.tick_model) as the executor calls it, through one packed
buffer (planner.model.packed), gives the interpreted Function's results on seeded random
states."""

from __future__ import annotations

import numpy as np

from planner.constraints import limits_vector
from planner.model.packed import PackedFunction
from runtime.tick_model import build_tick_function


def test_packed_tick_function_matches_the_interpreted_one(bed, patient, limits, model, p0):
    fn, rows = build_tick_function(bed)
    packed = PackedFunction(fn)
    sheet = model.reference_sheet(p0, patient)
    q0 = model.inverse_kinematics(p0, sheet, patient)
    lim = limits_vector(limits)
    rng = np.random.default_rng(7)
    for _ in range(200):
        meas = p0[:3] + rng.normal(scale=[0.01, 0.01, 0.3])
        q = q0 + rng.normal(scale=0.2, size=4)
        args = (meas, q, 2.0 + 0.2 * rng.normal(), patient.vector(),
                patient.mu / limits.factor_of_safety, sheet, lim)
        got = packed(*args)
        ref = [np.asarray(o, float) for o in fn(*args)]
        assert len(got) == len(ref) == 7
        for g, r in zip(got, ref):
            g = np.asarray(g, float)
            assert g.size == r.size
            np.testing.assert_allclose(g.ravel(), r.reshape(g.shape).ravel(), rtol=0,
                                       atol=1e-12, equal_nan=True)
        assert got[3].shape == (len(rows),) and got[4].shape == (len(rows), 4)
