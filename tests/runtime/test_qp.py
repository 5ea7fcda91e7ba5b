"""The tick QP: whatever the state, the command it leads to stays inside the joint range,
the speed and the acceleration limits; when it is solved the hard rows (no slip, torques)
hold; when it cannot be solved it answers with the hold, never with NaN."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from planner.constraints import JointBox
from planner.params import Limits
from runtime.qp import ERROR_WEIGHTS, REGULARISATION, SOFT_ROWS, TickQP, brake_factor
from runtime.tick_model import QP_ROWS

LIM = Limits()
BOX = JointBox(LIM)
VMAX, AMAX = BOX.vmax, BOX.amax
THETA = (LIM.theta_min, LIM.theta_max)
DT = 0.01
K = len(QP_ROWS)
HARD = np.array([i for i, n in enumerate(QP_ROWS) if n not in SOFT_ROWS])
NS = K - len(HARD)


@pytest.fixture(scope="module")
def qp():
    return TickQP(QP_ROWS)


def _box(base, cmd_prev, v_prev):
    """The joint box of the next command, absolute [rad], as the limits define it."""
    lo = np.maximum(cmd_prev - VMAX * DT, cmd_prev + (v_prev - AMAX * DT) * DT)
    hi = np.minimum(cmd_prev + VMAX * DT, cmd_prev + (v_prev + AMAX * DT) * DT)
    lo[:2] = np.maximum(lo[:2], THETA[0])
    hi[:2] = np.minimum(hi[:2], THETA[1])
    return lo, hi


def _random_state(seed: int, g_scale: float, near_edge: bool, violated: bool = True):
    rng = np.random.default_rng(seed)
    # J_pq = dp/dq: well conditioned (singular values 0.05 .. 1), like the bed's
    u, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    v, _ = np.linalg.qr(rng.normal(size=(4, 4)))
    J_pq = u @ np.diag(rng.uniform(0.05, 1.0, 4)) @ v.T
    error = rng.uniform(-1, 1, 4) * np.array([1e-3, 1e-3, 0.05, 0.05])
    cmd_prev = np.concatenate([rng.uniform(*THETA, 2), rng.uniform(-10, 10, 2)])
    if near_edge:  # an arm at an end of its range, moving either way
        cmd_prev[0] = THETA[int(rng.integers(2))] + rng.uniform(-1, 1) * 1e-2
        cmd_prev[0] = np.clip(cmd_prev[0], *THETA)
    v_prev = rng.uniform(-1, 1, 4) * VMAX
    base = cmd_prev + rng.uniform(-2, 2, 4) * VMAX * DT
    q_meas = base + rng.uniform(-1, 1, 4) * 1e-3
    # rows within their limits (negative), or some already violated (positive)
    g0 = rng.uniform(-1.0, 0.1 if violated else -0.01, K)
    G = rng.normal(size=(K, 4)) * g_scale
    return J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G


@settings(max_examples=80)
@given(seed=st.integers(0, 2**32 - 1), g_scale=st.sampled_from([0.1, 1.0, 5.0]),
       gain=st.sampled_from([0.05, 0.3, 1.0]), near_edge=st.booleans(), violated=st.booleans())
def test_qp_never_commands_outside_the_limits(qp, seed, g_scale, gain, near_edge, violated):
    J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(seed, g_scale, near_edge,
                                                                       violated)
    sol = qp.solve(J_pq, error, gain, base, q_meas, cmd_prev, v_prev, DT, BOX, g0, G)
    dq = sol.dq
    assert dq.shape == (4,) and np.all(np.isfinite(dq))
    assert isinstance(sol.status, str) and sol.status
    lo, hi = _box(base, cmd_prev, v_prev)
    if np.all(lo <= hi):
        q_new = base + dq
        assert np.all(q_new[:2] >= THETA[0] - 1e-9) and np.all(q_new[:2] <= THETA[1] + 1e-9)
        step = q_new - cmd_prev
        assert np.all(np.abs(step) <= VMAX * DT + 1e-9)
        assert np.all(np.abs(step / DT - v_prev) <= AMAX * DT + 1e-9)
        # consistent by construction: with a box, the hold is always a solution
        assert "infeasible" not in sol.status
    else:
        assert not sol.found
    if sol.found:
        GJ = G @ J_pq
        row_u = np.maximum(g0, 0.0) - g0 - GJ @ (base - q_meas)
        hold = np.clip(np.zeros(4), lo - base, hi - base)
        # each hard row within its bound, or no worse than at the hold
        excess = (GJ @ dq - np.maximum(row_u, GJ @ hold))[HARD]
        assert np.all(excess <= 1e-5), (sol.status, excess.max())
    else:
        # the hold: no increment, as far as the box allows
        hold = np.clip(np.zeros(4), lo - base, np.maximum(lo, hi) - base)
        assert np.allclose(dq, hold, rtol=0, atol=1e-12)


def test_an_iterate_at_the_cap_is_kept_only_if_no_worse_than_the_hold():
    """OSQP stopped after 5 iterations on random ticks: its iterate is the answer (found,
    "iterate kept") only when it is inside the box, no row is worse than both its bound and
    the hold, and its objective is no larger than the hold's; otherwise the hold."""
    qp = TickQP(QP_ROWS)
    qp.solver.update_settings(max_iter=5)
    kept = held = 0
    for seed in range(200):
        J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(seed, 1.0, False)
        lo, hi = _box(base, cmd_prev, v_prev)
        if np.any(lo > hi):
            continue
        sol = qp.solve(J_pq, error, 0.3, base, q_meas, cmd_prev, v_prev, DT, BOX, g0, G)
        hold = np.clip(np.zeros(4), lo - base, hi - base)
        if "maximum iterations" not in sol.status:
            continue
        pr = qp.problem()
        P, q = pr["P"][:4, :4], pr["q"][:4]
        GJ = G @ J_pq
        row_u = np.maximum(g0, 0.0) - g0 - GJ @ (base - q_meas)
        if sol.found:
            kept += 1
            assert "iterate kept" in sol.status
            dq = sol.dq
            assert np.all(dq >= lo - base - 1e-15) and np.all(dq <= hi - base + 1e-15)
            assert np.all(GJ @ dq <= np.maximum(row_u, GJ @ hold) + 1e-9)
            assert 0.5 * dq @ P @ dq + q @ dq <= 0.5 * hold @ P @ hold + q @ hold + 1e-15
        else:
            held += 1
            assert np.allclose(sol.dq, hold, rtol=0, atol=1e-12)
    assert kept > 20 and held > 0, (kept, held)


def test_feasible_ticks_are_never_declared_infeasible():
    """With a box that is not empty the problem is feasible by construction (the hold
    is a solution): over 480 random ticks no "infeasible" status (OSQP's default
    certificate tolerance, 1e-4, declared 5 of these primal infeasible), and every solution
    keeps each hard row within its bound or no worse than at the hold."""
    qp = TickQP(QP_ROWS)
    statuses = []
    for seed in range(60):
        for g_scale in (0.1, 5.0):
            for near_edge in (False, True):
                for violated in (False, True):
                    J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(
                        seed, g_scale, near_edge, violated)
                    lo, hi = _box(base, cmd_prev, v_prev)
                    if np.any(lo > hi):
                        continue
                    sol = qp.solve(J_pq, error, 0.05, base, q_meas, cmd_prev, v_prev, DT, BOX,
                                   g0, G)
                    statuses.append(sol.status)
                    if sol.found:
                        GJ = G @ J_pq
                        row_u = np.maximum(g0, 0.0) - g0 - GJ @ (base - q_meas)
                        hold = np.clip(np.zeros(4), lo - base, hi - base)
                        excess = (GJ @ sol.dq - np.maximum(row_u, GJ @ hold))[HARD]
                        assert np.all(excess <= 1e-5)
    assert len(statuses) > 300
    assert not [s for s in statuses if "infeasible" in s]


def _quiet_state():
    """An arm in mid-range at rest, the reference where the joints are, nothing near a
    limit: the box contains zero, every row is far from active."""
    J_pq = np.diag([0.3, 0.3, 0.5, 0.5])
    base = np.array([1.5, 1.6, 0.0, 0.0])
    return dict(J_pq=J_pq, base=base, q_meas=base.copy(), cmd_prev=base.copy(),
                v_prev=np.zeros(4), dt=DT, box=BOX,
                g0=np.full(K, -1.0), G=np.zeros((K, 4)))


def test_unconstrained_tick_is_the_weighted_least_squares_step(qp):
    s = _quiet_state()
    error = np.array([1e-4, -1e-4, 1e-3, -1e-3])
    gain = 0.05
    sol = qp.solve(error=error, gain=gain, **s)
    assert sol.found and sol.status == "solved"
    J, W = s["J_pq"], np.diag(ERROR_WEIGHTS)
    expect = np.linalg.solve(J.T @ W @ J + REGULARISATION * np.eye(4), gain * J.T @ W @ error)
    assert np.all(np.abs(expect) < VMAX * DT)   # inside the box: the QP is just this
    assert np.allclose(sol.dq, expect, rtol=1e-3, atol=1e-9)


def test_the_brake_factor_of_a_hand_worked_tick():
    # 0.01 rad left on gamma1, gain 0.05, 10 ms: the integral step is 5e-4 rad; braking at
    # a = 1 rad/s^2 the rate may be sqrt(2 a x) = 0.1414 rad/s, 1.414e-3 rad a tick: no
    # cap. At a = 0.01 rad/s^2: 1.414e-4 rad a tick, the step slowed to 0.2828 of itself
    x = np.array([0.0, 0.0, 0.01, 0.0])
    assert brake_factor(x, 0.05, DT, np.ones(4)) == 1.0
    f = brake_factor(x, 0.05, DT, np.full(4, 0.01))
    assert f == pytest.approx(DT * math.sqrt(2 * 0.01 * 0.01) / 5e-4, rel=1e-12)
    assert f == pytest.approx(0.28284, abs=1e-5)
    # the slowest joint sets the factor: 0.04 rad on gamma2 with the same brake, the sign
    # of an error does not matter
    x = np.array([0.0, 0.0, 0.01, -0.04])
    a = np.array([1.0, 1.0, 0.01, 0.01])
    assert brake_factor(x, 0.05, DT, a) == pytest.approx(
        DT * math.sqrt(2 * 0.01 * 0.04) / (0.05 * 0.04), rel=1e-12)


@settings(max_examples=300)
@given(seed=st.integers(0, 2**32 - 1), gain=st.sampled_from([0.05, 0.3, 1.0]),
       share=st.sampled_from([1e-3, 0.1, 1.0]))
def test_a_braked_step_can_always_be_stopped_within_the_remaining_error(seed, gain, share):
    """Whatever the joints' errors (up to a radian) and the free acceleration: the braked
    step ``f gain x`` of every joint is at most the step from which a stop at that
    acceleration ends on its error, ``dt sqrt(2 a |x|)``; and ``f`` is the largest such
    (one joint at the bound when ``f < 1``), so nothing is slowed more than it must be."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, 4) * 10.0 ** rng.uniform(-6, 0, 4)
    a = share * AMAX * rng.uniform(0.5, 1.0, 4)
    f = brake_factor(x, gain, DT, a)
    assert 0.0 < f <= 1.0
    bound = DT * np.sqrt(2 * a * np.abs(x))
    assert np.all(f * gain * np.abs(x) <= bound * (1 + 1e-12))
    if f < 1.0:
        assert np.max(f * gain * np.abs(x) / bound) == pytest.approx(1.0, rel=1e-12)


def test_a_hard_row_the_box_cannot_restore_is_kept_no_worse_than_the_hold(qp):
    """The no-slip row is already violated and getting it back within the linearisation
    needs a step of 0.1 rad, far outside the box (the command leads the measured joints):
    the QP is still solved (the former problem was primal infeasible), the row no worse
    than at the hold (dq_gamma1 <= 0), the pose error corrected by the other joints."""
    s = _quiet_state()
    s["q_meas"] = s["base"] - np.array([0.0, 0.0, 0.1, 0.0])  # row at q_meas; base is off
    g0 = np.full(K, -1.0)
    g0[0] = 0.05                                  # no_slip_+ violated
    G = np.zeros((K, 4))
    G[0] = [0.0, 0.0, 1.0, 0.0]                   # d(no_slip_+)/dp with J_pq picking gamma1
    s["g0"], s["G"] = g0, G
    s["J_pq"] = np.eye(4)
    error = np.array([1e-3, 0, 0, 0])
    sol = qp.solve(error=error, gain=1.0, **s)
    assert sol.found and sol.status == "solved"
    prob = qp.problem()
    assert prob["u"][4 + NS] == 0.0               # max(-0.1, value at the hold 0)
    assert sol.dq[2] <= 1e-9                      # gamma1 does not make the row worse
    lo, hi = _box(s["base"], s["cmd_prev"], s["v_prev"])
    assert np.all(s["base"] + sol.dq >= lo - 1e-12) and np.all(s["base"] + sol.dq <= hi + 1e-12)
    # the error in x (1 mm, J = I) is corrected by theta1 as far as its box allows
    assert sol.dq[0] == pytest.approx(hi[0] - s["base"][0], rel=1e-3)


def test_a_hard_row_at_the_hold_binds_when_the_box_leans_on_it(qp):
    """The box does not contain zero (the arm must keep decelerating): the hold is the
    box's nearest point, and a hard row predicted beyond its bound is bounded by its value
    there, not by an unreachable 0."""
    s = _quiet_state()
    s["v_prev"] = np.array([0.0, 0.0, 0.5, 0.0])  # gamma1 turning: the box excludes 0
    s["q_meas"] = s["base"] - np.array([0.0, 0.0, 0.1, 0.0])
    g0 = np.full(K, -1.0)
    g0[0] = 0.05
    G = np.zeros((K, 4))
    G[0] = [0.0, 0.0, 1.0, 0.0]
    s["g0"], s["G"], s["J_pq"] = g0, G, np.eye(4)
    sol = qp.solve(error=np.zeros(4), gain=1.0, **s)
    lo, hi = _box(s["base"], s["cmd_prev"], s["v_prev"])
    hold = np.clip(np.zeros(4), lo - s["base"], hi - s["base"])
    assert hold[2] > 0                             # the hold itself moves gamma1
    assert sol.found
    assert qp.problem()["u"][4 + NS] == pytest.approx(hold[2], abs=1e-15)
    assert sol.dq[2] == pytest.approx(hold[2], abs=1e-7)   # the box's lowest gamma1


def test_non_finite_data_is_refused_not_solved(qp):
    s = _quiet_state()
    s["G"] = s["G"].copy()
    s["G"][3, 1] = np.nan
    sol = qp.solve(error=np.zeros(4), gain=0.05, **s)
    assert not sol.found and "non-finite" in sol.status
    assert np.array_equal(sol.dq, np.zeros(4))
    # and the next good tick solves again
    s2 = _quiet_state()
    assert qp.solve(error=np.array([1e-4, 0, 0, 0]), gain=0.05, **s2).found


def test_empty_box_is_reported_and_answered_inside_what_the_limits_allow(qp):
    """An arm just inside its upper end moving up at full speed cannot stop inside the
    range in one tick: the box is empty, the QP is not solved."""
    s = _quiet_state()
    s["cmd_prev"] = np.array([THETA[1] - 1e-4, 1.6, 0.0, 0.0])
    s["base"] = s["cmd_prev"].copy()
    s["q_meas"] = s["cmd_prev"].copy()
    s["v_prev"] = np.array([VMAX[0], 0.0, 0.0, 0.0])
    sol = qp.solve(error=np.zeros(4), gain=0.05, **s)
    assert not sol.found and "box infeasible" in sol.status
    assert np.all(np.isfinite(sol.dq))


def _problem_after_a_solve(qp):
    s = _quiet_state()
    error = np.array([1e-4, -1e-4, 1e-3, -1e-3])
    qp.solve(error=error, gain=0.05, **s)
    return s, error, qp.problem()


def test_problem_holds_the_posed_matrices(qp):
    """The last problem: the weighted pose-error cost on dq, the slack penalty, the joint
    box, the slack bounds and the linearised rows ``G J dq - E s <= u``."""
    s, error, prob = _problem_after_a_solve(qp)
    assert set(prob) == {"P", "q", "A", "l", "u"}
    nx, m = 4 + NS, 4 + NS + K
    assert prob["P"].shape == (nx, nx) and prob["A"].shape == (m, nx)
    assert prob["q"].shape == (nx,) and prob["l"].shape == prob["u"].shape == (m,)
    J, W = s["J_pq"], np.diag(ERROR_WEIGHTS)
    assert np.allclose(prob["P"][:4, :4], J.T @ W @ J + REGULARISATION * np.eye(4))
    assert np.allclose(prob["q"][:4], -0.05 * J.T @ W @ error)
    assert np.allclose(prob["A"][:4, :4], np.eye(4))
    lo, hi = _box(s["base"], s["cmd_prev"], s["v_prev"])
    assert np.allclose(prob["l"][:4], lo - s["base"]) and np.allclose(prob["u"][:4], hi - s["base"])
    assert np.allclose(prob["A"][4 + NS:, :4], s["G"] @ J)
    assert np.allclose(prob["u"][4 + NS:], np.maximum(s["g0"], 0) - s["g0"])
    assert np.all(np.isneginf(prob["l"][4 + NS:]))
    # a copy: changing it does not change the solver's record
    prob["P"][0, 0] = -1.0
    assert qp.problem()["P"][0, 0] != -1.0


def test_problem_shapes_are_as_documented(qp):
    """``TickQP.problem`` documents ``P`` (n x n) and ``A`` ((n + k) x n) over
    ``x = (dq, slack)``, n = 4 + 5 soft rows, k = 13 rows."""
    _, _, prob = _problem_after_a_solve(qp)
    n = 4 + len(qp.soft)
    assert prob["P"].shape == (n, n)
    assert prob["A"].shape == (n + K, n)


def test_direct_solver_calls_are_the_wrappers(qp):
    """Each tick's update and solve go to OSQP's solver object directly; the same sequence
    of problems through OSQP's Python wrapper gives the same solutions, bit for bit
    (statuses, iterations and the warm starts they leave included)."""
    direct, wrapped = TickQP(QP_ROWS), TickQP(QP_ROWS)
    assert direct._core is not None
    wrapped._core = None
    for seed in range(60):
        J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(
            seed, [0.1, 1.0, 5.0][seed % 3], seed % 4 == 0, seed % 2 == 0)
        a, b = (t.solve(J_pq, error, 0.3, base, q_meas, cmd_prev, v_prev, DT, BOX, g0, G)
                for t in (direct, wrapped))
        assert (a.found, a.status, a.iterations) == (b.found, b.status, b.iterations)
        assert np.array_equal(a.dq, b.dq)


def _long_solve_interrupted(handler):
    """A tick QP whose solve runs to a 300000-iteration cap (about 0.25 s), a real SIGINT
    sent to this process 30 ms into it, ``handler`` the program's SIGINT handler:
    ``(solution, iterations cap)``."""
    import os
    import signal
    import threading

    qp = TickQP(QP_ROWS)
    cap = 300000
    qp.solver.update_settings(max_iter=cap, eps_abs=1e-300, eps_rel=0.0)  # never converges
    J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(3, 1.0, False, False)
    previous = signal.signal(signal.SIGINT, handler)
    try:
        timer = threading.Timer(0.03, os.kill, (os.getpid(), signal.SIGINT))
        timer.start()
        try:
            return qp.solve(J_pq, error, 0.3, base, q_meas, cmd_prev, v_prev, DT, BOX, g0, G), cap
        finally:
            timer.join()
    finally:
        signal.signal(signal.SIGINT, previous)


def test_a_sigint_inside_the_solve_reaches_the_programs_handler():
    """OSQP's own Ctrl-C listener takes a SIGINT that arrives inside its solve (the solve
    ends "interrupted", the program never sees it: the operator's stop was lost so in
    2 of 200 ``cradle execute`` runs). The tick QP passes it on: the program's handler runs,
    from the tick's solve, and the problem is solved again, to its own end."""
    seen = []

    def handler(signum, frame):
        seen.append(frame.f_code.co_name)

    sol, cap = _long_solve_interrupted(handler)
    # passed on by the QP, once (raised again, or released when the solve returned: which
    # one depends on the thread the kernel gave it to, :func:`..._held_back_...` below)
    assert seen in (["_solve_passing_sigint"], ["pthread_sigmask"])
    assert sol.status == "maximum iterations reached" and sol.iterations == cap  # re-solved
    assert not sol.found and np.all(sol.dq == np.clip(np.zeros(4), *_hold_box()))


def _hold_box():
    J_pq, error, base, q_meas, cmd_prev, v_prev, g0, G = _random_state(3, 1.0, False, False)
    lo, hi = BOX.tick_bounds(cmd_prev, v_prev, DT)
    return lo - base, hi - base


def test_a_sigint_inside_the_solve_is_a_keyboard_interrupt_under_pythons_handler():
    import signal

    with pytest.raises(KeyboardInterrupt):
        _long_solve_interrupted(signal.default_int_handler)


PENDING_SIGINT_SCRIPT = r"""
import json, os, signal, sys, threading
sys.path.insert(0, sys.argv[1])
from test_qp import _long_solve_interrupted
from runtime.operator_stop import leave_signals_to_the_main_thread
seen = []
start = threading.Thread.start
def start_blocked(self):            # the timer's thread leaves SIGINT to the main thread
    run = self.run
    def blocked_run():
        leave_signals_to_the_main_thread()
        run()
    self.run = blocked_run
    start(self)
threading.Thread.start = start_blocked
sol, cap = _long_solve_interrupted(lambda s, f: seen.append(f.f_code.co_name))
print(json.dumps({"seen": seen, "status": sol.status, "iterations": sol.iterations,
                  "cap": cap}))
"""


def test_a_sigint_held_back_during_the_solve_reaches_the_handler_after_it():
    """In a process whose other threads block SIGINT (as ``cradle``'s do) and with one
    BLAS thread (as ``cradle`` sets), a SIGINT sent during the solve waits until the solve
    has returned and reaches the program's handler then: OSQP never sees it (no
    "Solver interrupted" on stderr, the solve runs to its own end, not solved twice)."""
    import json
    import os
    import subprocess
    import sys
    from pathlib import Path

    here = Path(__file__).resolve().parent
    env = dict(os.environ, OPENBLAS_NUM_THREADS="1",
               PYTHONPATH=os.pathsep.join([str(here.parents[1]), str(here)]))
    proc = subprocess.run([sys.executable, "-c", PENDING_SIGINT_SCRIPT, str(here)], env=env,
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 0, proc.stderr
    out = json.loads(proc.stdout)
    assert out["seen"] == ["pthread_sigmask"]     # released by the QP's unblocking
    assert out["status"] == "maximum iterations reached" and out["iterations"] == out["cap"]
    assert "interrupted" not in proc.stderr


def test_a_no_slip_row_at_its_bound_is_reported_as_holding_the_correction_back(qp):
    """The pose error asks the joints along a direction whose no-slip row is at its bound:
    the QP holds the correction there and says so (no_slip_held); the same error with the
    row far from its bound moves freely and is not held; another hard row at its bound (a
    torque) is not the friction's margin."""
    s = _quiet_state()
    s["J_pq"] = np.eye(4)
    error = np.array([0.0, 0.0, 0.001, 0.0])     # asks gamma1 to move on
    for row, g_row, held in (("no_slip_+", 0.0, True), ("no_slip_+", -1.0, False),
                             ("arm_torque_1+", 0.0, False)):
        g0, G = np.full(K, -1.0), np.zeros((K, 4))
        i = QP_ROWS.index(row)
        g0[i], G[i] = g_row, [0.0, 0.0, 1.0, 0.0]
        sol = qp.solve(error=error, gain=1.0, **{**s, "g0": g0, "G": G})
        assert sol.found
        assert qp.no_slip_held(sol.dq) is held, (row, g_row)
        if held:
            assert sol.dq[2] == pytest.approx(0.0, abs=1e-6)


def test_the_supervisor_names_the_margin_that_held_the_correction_back():
    """A tracking error past the pose check with the QP's no-slip row holding the correction
    back in most of the last second's ticks reads as the friction's margin (not only a
    slip or a push); held less often, the reason is as before."""
    from runtime.supervisor import HELD_SHARE, Supervisor

    sup = Supervisor(LIM)
    args = (1.0, 1.0, 1.0, np.full(4, 1.5), np.full(4, 1.5), 0.1,
            np.array([0.02, 0.0, 0.0, 0.0]), 0.5)
    held = sup.check(*args, correction_held=0.8)
    assert held.startswith("tracking error 20 mm, 0.0 deg from the plan (the tick QP's "
                           "no-slip row held the correction back in 80 % of the last second")
    plain = sup.check(*args, correction_held=HELD_SHARE - 0.01)
    assert plain == ("tracking error 20 mm, 0.0 deg from the plan (the patient slipping or "
                     "pushed, or the tracker off the chest?)")
