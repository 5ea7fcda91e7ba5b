"""The executor logs the tension ratio the roller torques measure (issue 9, item 2): on the
virtual bed with the torque model (gain error within +-10 % drawn from the seed, drive
friction, 0.5 N m noise) the torque-measured ``ln(T1/T2)`` agrees with the true one within
its stated uncertainty on at least 95 % of the ticks of the demo turn; without torques the
fields are None and the run is the same."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from runtime.interface import EncoderSample
from runtime.sim.scenario import Scenario

SEEDS = (0, 1, 2, 3)


def agreement(log):
    rows = [r for r in log if r["log_ratio_torque"] is not None]
    err = np.array([r["log_ratio_torque"] - r["log_ratio_true"] for r in rows])
    unc = np.array([r["log_ratio_torque_unc"] for r in rows])
    return rows, err, unc


@pytest.fixture(scope="module")
def demo_runs(make_run):
    out = {}
    for seed in SEEDS:
        ex, bed = make_run(dataclasses.replace(Scenario.demo(), seed=seed))
        out[seed] = (ex.run(), bed)
    return out


@pytest.mark.parametrize("seed", SEEDS)
def test_torque_ratio_agrees_with_the_truth_on_95_percent_of_ticks(demo_runs, seed):
    res, bed = demo_runs[seed]
    rows, err, unc = agreement(res.log)
    assert len(rows) >= 0.95 * len(res.log)           # measured on (almost) every tick
    inside = float(np.mean(np.abs(err) <= unc))
    g = bed.torque_sensor.gain
    print(f"\nseed {seed}: gains {g[0]:.3f} {g[1]:.3f} (ln g1/g2 {np.log(g[0] / g[1]):+.3f}); "
          f"{len(rows)}/{len(res.log)} ticks; |err| p50 {np.median(np.abs(err)):.3f} "
          f"p95 {np.percentile(np.abs(err), 95):.3f} max {np.abs(err).max():.3f}; "
          f"uncertainty p50 {np.median(unc):.3f}; inside {100 * inside:.1f} %; "
          f"true |ln T1/T2| max {max(abs(r['log_ratio_true']) for r in rows):.3f}")
    assert inside >= 0.95
    # the bias is the gain error's, the rest is noise: without it the error is small
    assert np.median(np.abs(err - np.log(g[0] / g[1]))) < 0.05


def test_margin_from_the_torques_is_logged(demo_runs):
    res, _ = demo_runs[0]
    r = next(r for r in res.log if r["log_ratio_torque"] is not None and r["p_meas"])
    assert r["margin_torque"] == pytest.approx(
        r["p_meas"] and (res.log[0]["run"]["mu_configured"] * (np.pi - r["alpha_est"])
                         - abs(r["log_ratio_torque"])))
    assert r["log_ratio_model"] is not None


class NoTorque:
    """A bed whose controller does not measure the torques (version 1)."""

    def __init__(self, bed):
        self._bed = bed

    def __getattr__(self, name):
        return getattr(self._bed, name)

    def read_encoders(self):
        e = self._bed.read_encoders()
        return None if e is None else EncoderSample(e.t, e.q)


def test_without_torques_the_fields_are_none_and_the_run_the_same(make_run, demo_runs, plan_doc,
                                                                  sim_model):
    from runtime.executor import Executor

    _, bed = make_run(Scenario.demo())
    res = Executor(plan_doc, NoTorque(bed), model=sim_model).run()
    assert all(r["log_ratio_torque"] is None and r["margin_torque"] is None for r in res.log)
    ref, _ = demo_runs[0]
    assert [r["q_cmd"] for r in res.log] == [r["q_cmd"] for r in ref.log]
    assert res.summary["slip_detected"] == ref.summary["slip_detected"]
