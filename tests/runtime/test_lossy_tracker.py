"""A lossy tracker line and a held-up controller on the virtual bed (issue 10, item 4).

The issue saw one serial run in 15 with every 37th tracker byte dropped halt for "tracking
error 17 mm" after a growing oscillation of the measured pose. On the virtual bed the same
loss (12 records in 37 lost, in the line's fixed pattern) is harmless: the run completes
as on a clean line (the tests below). What reproduces the halt, with or without the loss,
is the controller being held up (a descheduled process, a collection: on a loaded machine
the serial runs were up to 120 ms late before each such halt, on a clean line as well):
the executor used to replay the missed ticks back to back, advancing the commands several
ticks' steps at once, faster than the motors follow, and the loop then rang up to the
supervisor's following or tracking error. A late tick now delays the plan instead
(:mod:`runtime.executor`)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from runtime.sim.scenario import Scenario
from runtime.sim.tracker import RECORD_BYTES, SimTracker

DROP_EVERY = 37
"""Every 37th byte of the tracker's stream lost: the issue's line."""


def _tracker(drop_every=0, phase=0):
    t = SimTracker(50.0, 0.02, 0.0, 0.0, (0.0, 0.11), np.random.default_rng(0))
    t.set_line_loss(drop_every, phase)
    return t


def test_a_lossy_line_loses_the_records_that_lost_a_byte():
    """37 records are 444 bytes of which 12 are dropped, each in another record: 12
    records lost, 25 delivered intact and on time (never a wrong record)."""
    t = _tracker(DROP_EVERY)
    seen = []
    for k in range(1, 741):          # 1 ms steps to 0.74 s: 37 records measured, delivered
        t.update(k * 1e-3, np.array([0.01, 0.13, 0.0, 1.5]))
        if t.latest is not None and (not seen or t.latest.t != seen[-1].t):
            seen.append(t.latest)
    assert t.records_lost == 12
    assert len(seen) == 37 - 12
    stamps = np.array([s.t for s in seen])
    assert np.allclose(stamps / 0.02, np.round(stamps / 0.02), atol=1e-6)   # measurement times
    lost = sorted(set(range(37)) - set(np.round(stamps / 0.02).astype(int)))
    # record i (bytes 12 i + 1 .. 12 i + 12) is lost when a multiple of 37 falls in it
    assert lost == [i for i in range(37)
                    if (RECORD_BYTES * (i + 1)) // DROP_EVERY > (RECORD_BYTES * i) // DROP_EVERY]
    x, y, _ = t.sensor_pose(np.array([0.01, 0.13, 0.0, 1.5]))
    assert all(s.x == x and s.y == y for s in seen)


def test_a_clean_line_loses_nothing_and_bad_settings_are_refused():
    t = _tracker(0)
    for k in range(1, 1001):
        t.update(k * 1e-3, np.zeros(4))
    assert t.records_lost == 0
    for bad in (-1, 1.5, True):
        with pytest.raises(ValueError):
            t.set_line_loss(bad)
    with pytest.raises(ValueError):
        t.set_line_loss(37, -2)


def _run(make_run, seed: int, drop_every: int, hold_ups: tuple[float, ...] = (),
         hold_up_s: float = 0.1):
    """The default turn on the demo scenario (seed ``seed``), the tracker line losing every
    ``drop_every``-th byte; at each plan time in ``hold_ups`` the controller is held up for
    ``hold_up_s`` (the plant runs on, as when the process is descheduled)."""
    ex, bed = make_run(dataclasses.replace(Scenario.demo(), seed=seed))
    bed.tracker.set_line_loss(drop_every, phase=5 * seed)
    held = set(round(h, 2) for h in hold_ups)

    def hook(executor, t):
        if round(t, 2) in held:
            bed.wait_until(bed.now() + hold_up_s)

    ex.tick_hook = hook
    return ex.run(), bed


def _max_tracking_error_mm(log) -> float:
    return max(1e3 * math.hypot(r["p_meas"][0] - r["p_ref"][0], r["p_meas"][1] - r["p_ref"][1])
               for r in log if r["p_meas"] is not None)


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0])
def test_the_demo_turn_over_a_lossy_tracker_line(make_run, seed):
    """A third of the tracker's records lost: the turn completes as on a clean line (no
    halt, final error within 1 mm, no QP failure, no limit violation, no slip); the loss
    is counted in the summary."""
    run, bed = _run(make_run, seed, DROP_EVERY)
    s = run.summary
    print(f"\nseed {seed}: records lost {s['tracker_records_lost']}, max tracking error "
          f"{_max_tracking_error_mm(run.log):.2f} mm, final {s['final_error_mm']:.3f} mm")
    assert not s["halted"], s["halt_reason"]
    n_records = int(bed.t * 50.0)
    assert s["tracker_records_lost"] == bed.tracker.records_lost
    assert abs(s["tracker_records_lost"] - n_records * RECORD_BYTES / DROP_EVERY) <= 2
    assert s["final_error_mm"] <= 1.0 and s["qp_failures"] == 0
    assert s["limit_violations"] == 0 and s["max_slip_mm"] == 0.0
    assert _max_tracking_error_mm(run.log) < 11.0     # measured 8.6 to 8.9 mm, as clean


HOLD_UPS = tuple(round(1.0 + 0.37 * i, 2) for i in range(17))
"""17 hold-ups of the controller from t = 1 s, 0.37 s apart."""


@pytest.mark.slow
@pytest.mark.parametrize("drop_every", [DROP_EVERY, 0], ids=["lossy", "clean"])
def test_a_held_up_controller_delays_the_plan_instead_of_rushing_it(make_run, drop_every):
    """17 hold-ups of 100 ms during the demo turn, over the lossy line and a clean one:
    before, every run halted (following error 3.0 deg on an arm or 45 deg on a roller,
    or tracking error 14 mm; seeds 0 to 3, both lines); now each late tick delays the plan
    by its lateness, logged as a fault, and the turn completes."""
    run, _ = _run(make_run, 0, drop_every, HOLD_UPS)
    s = run.summary
    late = [r for r in run.log if any(f.endswith("ms late: the plan delayed by as much")
                                      for f in r["faults"])]
    print(f"\n{len(late)} late ticks; final {s['final_error_mm']:.3f} mm, max tracking error "
          f"{_max_tracking_error_mm(run.log):.2f} mm")
    assert not s["halted"], s["halt_reason"]
    assert len(late) == len(HOLD_UPS)
    assert s["final_error_mm"] <= 1.0
    assert s["limit_violations"] == 0 and s["max_slip_mm"] == 0.0
    # the plan took as much longer as the hold-ups: the ticks are all there
    assert s["ticks"] == len(run.log) and run.log[-1]["state"] == "tracking"
