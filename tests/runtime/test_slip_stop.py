"""The stop that answers a detected slip (runtime.slip_stop): the relief direction, the
trajectory inside the joint box, the arms' range, and on the virtual bed less slip than the
plain controlled stop."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from planner.constraints import JointBox
from planner.params import Limits
from runtime.sim.scenario import Scenario
from runtime.slip_stop import RELIEF_SPEED_FRACTION, SlipStop, relief_velocity
from runtime.supervisor import ControlledStop
from runtime.virtual_run import execute_on_virtual_bed, execute_then_hold

LIMITS = Limits()
BOX = JointBox(LIMITS)
# measured at the detection of the slip at 50 % of the planned friction (demo scenario,
# 30-degree left turn): the no-slip row's gradient dg/dq [1/rad] and the joints' velocity
# [rad/s], the rollers winding fast
GRAD = np.array([0.31640513, 0.12751323, -0.01960835, -0.02357458])
V0 = np.array([-0.07669904, 0.23009712, -0.49854376, -2.6269421])
Q0 = np.array([1.2, 1.9, 3.0, -4.0])


def sampled(stop, step=0.001):
    ts = np.arange(0.0, stop.duration + 0.2, step)
    qs = np.array([stop.at(t)[0] for t in ts])
    vs = np.array([stop.at(t)[1] for t in ts])
    return ts, qs, vs


def test_the_relief_is_the_steepest_descent_in_the_box_speeds():
    v = relief_velocity(GRAD, BOX)
    assert float(GRAD @ v) < 0.0
    assert np.max(np.abs(v) / BOX.vmax) == pytest.approx(RELIEF_SPEED_FRACTION)
    d = -(BOX.vmax ** 2) * GRAD
    assert np.allclose(v / np.linalg.norm(v), d / np.linalg.norm(d))
    # the rollers, nine times faster, take the larger part
    assert np.all(np.abs(v[2:]) > np.abs(v[:2]))
    assert relief_velocity(np.zeros(4), BOX) is None
    assert relief_velocity(np.array([np.nan, 0.0, 0.0, 1.0]), BOX) is None
    assert relief_velocity(np.ones(3), BOX) is None


def test_the_stop_starts_where_the_joints_are_stays_in_the_box_and_ends_at_rest():
    stop = SlipStop(LIMITS, Q0, V0, GRAD, "slip")
    assert stop.ok and stop.relief is not None
    ts, qs, vs = sampled(stop)
    assert np.allclose(qs[0], Q0) and np.allclose(vs[0], V0)
    v_fd = np.diff(qs, axis=0) / np.diff(ts)[:, None]
    a_fd = np.diff(vs, axis=0) / np.diff(ts)[:, None]
    assert np.all(np.abs(v_fd) <= BOX.vmax * (1 + 1e-6))
    assert np.all(np.abs(a_fd) <= BOX.amax * (1 + 1e-6))
    after = ts > stop.duration
    assert np.all(vs[after] == 0.0) and np.allclose(qs[after], qs[after][0], atol=0.0)
    # every joint reaches the relief velocity before the deceleration begins
    turn = stop._turn.duration
    assert np.allclose(stop.at(turn)[1], stop.relief, atol=1e-9)


def test_the_stop_gains_margin_where_the_plain_stop_loses_it():
    """To first order, the row's change along the stop is dg/dq (q_end - q0): negative (more
    margin) for the slip's stop, positive (the rollers winding on) for the plain one."""
    slip = SlipStop(LIMITS, Q0, V0, GRAD, "slip")
    plain = ControlledStop(LIMITS, Q0, V0, np.zeros(4), "slip")
    dg_slip = float(GRAD @ (slip.at(slip.duration + 1.0)[0] - Q0))
    dg_plain = float(GRAD @ (plain.at(plain.duration + 1.0)[0] - Q0))
    assert dg_plain > 0.0 > dg_slip
    # ... and at every instant of the turn towards the relief it is no worse than the plain one
    for t in np.arange(0.0, slip._turn.duration, 0.01):
        assert GRAD @ (slip.at(t)[0] - Q0) <= GRAD @ (plain.at(t)[0] - Q0) + 1e-12


def test_an_arm_at_the_end_of_its_range_only_decelerates():
    grad = np.array([-0.3, 0.1, -0.02, -0.02])       # the relief would raise theta1
    q0 = np.array([BOX.theta_max - 0.01, 1.5, 0.0, 0.0])
    stop = SlipStop(LIMITS, q0, np.zeros(4), grad, "slip")
    assert stop.relief is not None and stop.relief[0] == 0.0 and stop.relief[1] < 0.0
    _, qs, _ = sampled(stop)
    assert qs[:, 0].max() <= BOX.theta_max
    # both arms at their ends: no relief through the arms, the rollers' alone
    stop = SlipStop(LIMITS, np.array([BOX.theta_max - 0.01, BOX.theta_min + 0.01, 0, 0]),
                    np.zeros(4), np.array([-0.3, 0.1, 0.0, 0.0]), "slip")
    assert stop.relief is None and stop.ok
    assert np.allclose(stop.at(1.0)[0], [BOX.theta_max - 0.01, BOX.theta_min + 0.01, 0, 0])


def test_without_a_direction_it_is_the_plain_stop():
    for grad in (np.zeros(4), np.full(4, np.nan)):
        stop = SlipStop(LIMITS, Q0, V0, grad, "slip")
        plain = ControlledStop(LIMITS, Q0, V0, np.zeros(4), "slip")
        assert stop.relief is None and stop.duration == pytest.approx(plain.duration)
        for t in (0.0, 0.1, 0.3, plain.duration, plain.duration + 1.0):
            assert np.allclose(stop.at(t)[0], plain.at(t)[0])
            assert np.allclose(stop.at(t)[1], plain.at(t)[1])


@pytest.mark.slow
@pytest.mark.parametrize("mu_factor, at_most_mm", [(0.5, 45.0), (0.35, 25.0)])
def test_on_the_virtual_bed_it_slides_less_than_the_plain_stop(plan_doc, mu_factor, at_most_mm):
    """The demo's scenario (its push goes on growing after the onset) with the friction at
    50 and 35 % of the planned: measured 42.4 mm of slip against 49.5 mm with the plain stop,
    and 22.6 against 28.7 mm (the onset's jump, 22 and 15.5 mm within a tick, is the same);
    the held pose keeps more margin; no limit broken."""
    sc = dataclasses.replace(Scenario.demo(), mu_factor=mu_factor)
    runs = {rel: execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False, relieve_on_slip=rel)
            for rel in (True, False)}
    new, old = runs[True].summary, runs[False].summary
    for s in (new, old):
        assert s["slip_detected"] is True and s["outcome"] == "stopped"
        assert s["limit_violations"] == 0
    assert new["max_slip_mm"] < at_most_mm < old["max_slip_mm"]
    assert new["max_slip_mm"] < old["max_slip_mm"] - 5.0
    assert runs[True].log[-1]["margin_true"] > runs[False].log[-1]["margin_true"]


def test_the_relief_ends_where_the_measured_ratio_changes_sign():
    """After the ratio's sign change the plain stop takes over from the command reached
    (position, velocity, acceleration: no jump); before it, and after the turn, it goes on."""
    stop = SlipStop(LIMITS, Q0, V0, GRAD, "slip", side=1.0)
    tau = 0.5 * stop._turn.duration
    assert stop.after_measuring(tau, 0.2) is stop                 # still the slip's side
    assert stop.after_measuring(stop._turn.duration + 0.01, -0.2) is stop   # decelerating
    follow = stop.after_measuring(tau, -0.01)
    assert isinstance(follow, ControlledStop) and follow.reason == "slip"
    q, v, a = stop.state(tau)
    dt = 0.001
    q1, v1 = follow.at(dt)
    assert np.allclose(q1, q + v * dt, atol=1e-3 * dt) and np.allclose(v1, v + a * dt, atol=0.05)
    # from there every joint comes to rest
    assert np.allclose(follow.at(follow.duration + 0.1)[1], 0.0)
    # the other side: a slip with T2 > T1 ends when the ratio becomes positive
    other = SlipStop(LIMITS, Q0, V0, GRAD, "slip", side=-1.0)
    assert other.after_measuring(tau, -0.2) is other
    assert isinstance(other.after_measuring(tau, 0.0), ControlledStop)


@pytest.mark.slow
def test_after_the_stop_the_patient_slides_on_under_the_push_unless_relieved(plan_doc):
    """35 % of the planned friction, no re-plan, the bed holding 3 s after its run: relieved,
    the sheet slides no further (measured 22.6 mm at the run's end and 3 s later); after the
    plain stop it went on sliding under the push (28.7 mm, then 47.5 mm)."""
    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.35)
    relieved_run, relieved = execute_then_hold(plan_doc, sc)
    plain_run, plain = execute_then_hold(plan_doc, sc, relieve_on_slip=False)
    assert relieved.slip_total == pytest.approx(1e-3 * relieved_run.summary["max_slip_mm"],
                                                abs=1e-4)
    assert relieved.slip_total < 0.025
    assert plain.slip_total > 1e-3 * plain_run.summary["max_slip_mm"] + 0.010
    assert plain.slip_total > relieved.slip_total + 0.015


@pytest.mark.slow
def test_an_operators_stop_during_the_turn_towards_margin_does_not_cut_it(plan_doc):
    """The operator's stop 0.1 s into the slip's stop (35 % of the planned friction): the
    turn towards margin goes on to its end (cut there, the patient slid on under the push
    while the bed held: 41.4 mm after 3 s, against 22.6 mm relieved); the run ends stopped,
    within the limits."""
    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.35)

    def operator(executor, t):
        asked = executor.supervisor.stop_requested
        if executor.slip_detected_at is not None and t >= executor.slip_detected_at + 0.1 \
                and asked is not None and not asked.startswith("operator"):
            executor.supervisor.request_stop("operator stop (test)")

    run, bed = execute_then_hold(plan_doc, sc, tick_hook=operator)
    uncut_run, _ = execute_then_hold(plan_doc, sc, hold_s=0.0)
    assert run.summary["outcome"] == "stopped" and run.summary["limit_violations"] == 0
    assert bed.slip_total < 0.025
    commands = lambda r: np.array([x["q_cmd"] for x in r.log])  # noqa: E731
    stop_at = lambda r: next(i for i, x in enumerate(r.log) if x["state"] == "stopping")  # noqa: E731
    travel = np.ptp(commands(run)[stop_at(run):], axis=0)
    relief_travel = np.ptp(commands(uncut_run)[stop_at(uncut_run):], axis=0)
    assert travel[0] == pytest.approx(relief_travel[0], rel=0.05)     # arm 1, the whole relief


@pytest.mark.slow
def test_a_slip_that_begins_during_an_operators_stop_is_seen_and_the_stop_turns_towards_margin(
        plan_doc):
    """Found by a hostile test: the operator's stop 0.05 s before the onset (half the
    planned friction) and the sheet slid on through the stop, 45.7 mm, the log and the
    summary reading no slip (the observer's alarm was answered only while tracking). Now the
    slip is detected during the stop, named beside the operator's reason, and the stop under
    way becomes the slip's stop towards more margin: less slip than the plain stop that went
    on (measured: 40.9 against 45.7 mm); nothing is re-planned after an operator's stop."""
    sc = dataclasses.replace(Scenario.demo(), mu_factor=0.5)
    onset = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False).summary[
        "slip_detected_at_s"]
    assert onset is not None

    def operator(executor, t):
        if t >= onset - 0.05 and executor.supervisor.stop_requested is None:
            executor.supervisor.request_stop("operator stop (test)")

    run = execute_on_virtual_bed(plan_doc, sc, tick_hook=operator)
    plain = execute_on_virtual_bed(plan_doc, sc, tick_hook=operator, relieve_on_slip=False)
    s = run.summary
    assert s["slip_detected"] is True and s["slip_detected_at_s"] >= onset - 0.05
    assert s["mu_estimate"] == pytest.approx(0.1, rel=0.1)        # the truth 0.5 x 0.2
    assert s["halt_reason"].startswith("operator stop (test); during the stop, slip detected")
    assert s["replans"] == 0 and s["outcome"] == "stopped" and s["limit_violations"] == 0
    assert "nothing is re-planned" in s["replan_refused"]
    assert any(r["slip_detected"] for r in run.log) and run.log[-1]["slip_detected"]
    assert plain.summary["slip_detected"] is True
    assert s["max_slip_mm"] < plain.summary["max_slip_mm"] - 2.0
    # answered once, though the alarm stays raised (the relief's end, a plain stop after it)
    for r in (run, plain):
        assert r.summary["halt_reason"].count("during the stop") == 1


@pytest.mark.slow
def test_a_slip_the_model_does_not_explain_is_stopped_plainly_not_estimated_nor_replanned(
        plan_doc, monkeypatch):
    """A sudden 5 cm shift of the centre of mass (20 N m) on a patient 10 % smaller, the
    friction as planned: the pose jumps, the sheet slides, the observer alarms at a state
    that needs 2.3 times the friction held before it, with the model's load on the other
    side than the true one. The model's direction of more margin is then wrong: taken as a
    friction slip (the observer's verdict forced), the stop towards it slid the patient to
    67.8 mm, the plain stop 48.3 mm (measured). So: the plain stop, no friction estimate
    (the true friction is the planned one), no re-plan, the reason said."""
    import runtime.slip_observer as so
    from runtime.sim.scenario import Disturbance

    push = Disturbance("com_shift", t_start=3.0, duration=0.5, moment_nm=20.0, shift_m=0.05)
    sc = dataclasses.replace(Scenario.demo(), a_factor=0.9, b_factor=0.9, disturbances=(push,))
    run = execute_on_virtual_bed(plan_doc, sc)
    plain = execute_on_virtual_bed(plan_doc, sc, relieve_on_slip=False)
    s = run.summary
    assert s["slip_detected"] is True and s["slip_explained"] is False
    assert s["mu_estimate"] is None and s["replans"] == 0 and s["outcome"] == "stopped"
    assert "not explained by the model's tensions" in s["halt_reason"]
    assert "a push or a shifted weight" in s["halt_reason"]
    assert "not re-planned" in s["replan_refused"]
    assert s["limit_violations"] == 0
    assert "relieving" not in [r["state"] for r in run.log]
    assert s["max_slip_mm"] == pytest.approx(plain.summary["max_slip_mm"], abs=0.5)
    monkeypatch.setattr(so, "onset_is_explained", lambda *args: True)
    as_friction = execute_on_virtual_bed(plan_doc, sc, replan_on_slip=False)
    assert as_friction.summary["slip_explained"] is True
    assert as_friction.summary["max_slip_mm"] > s["max_slip_mm"] + 10.0
