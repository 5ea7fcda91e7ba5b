"""The tick QP: the joint correction that best reduces the pose error, within every limit.

Decision: the increment ``dq`` [rad] of the accumulated correction ``c`` (the commanded
joints are ``q_cmd = q_ref + c + dq``; the thesis's closed loop likewise keeps updating
the desired actuator angles "till the difference goes to zero", 3.1.2 C).

    minimise   || J_pq dq - f k e_sat ||^2_W + rho ||dq||^2
    subject to theta_min <= q_cmd_theta <= theta_max                   (joint ranges)
               |q_cmd - q_cmd_prev| <= v_max dt                         (joint speeds)
               |(q_cmd - q_cmd_prev)/dt - v_prev| <= a_max dt            (accelerations)
                   (the joint box: :meth:`planner.constraints.JointBox.tick_bounds`)
               g0 + G J_pq (q_cmd - q_meas) <= max(g0, 0)                (no slip, torques,
                                                                         alpha, clearance, edges;
                                                                         hard rows: or no worse
                                                                         than at the hold)

``J_pq = (dq/dp)^-1`` at the measured state, ``e_sat`` the pose error saturated as (3.17),
``f`` in (0, 1] the brake factor (:func:`brake_factor`: no joint's correction faster
than it can stop within its remaining error with the acceleration the plan leaves free),
``g0, G`` the planner's stage rows and their derivative (:mod:`runtime.tick_model`): the
same limits as the NLP's. A row already violated may not get worse.

Consistent by construction: the rows are predicted at the command, which leads the measured
joints (motor lag) and moves by at most ``a_max dt^2`` from one tick to the next (the box).
A hard row whose prediction at the command lies beyond its bound by more than the box can
take back in one tick would make the problem infeasible (measured on the demo scenario:
38 ticks of 866, all in the settling at the final pose, where the ``no_slip_-`` row is
active by design; the tracker's noise put its prediction 0.4e-4 to 3.7e-4 beyond the bound
while the box could lower it by at most 0.56e-4 a tick). So each hard row's bound is
relaxed to its value at the hold ``dq_hold = clip(0, lo, hi)`` (no increment, as far as
the box allows) when that is larger: ``G J dq <= max(u, G J dq_hold)``. The hold is then
always a solution, and any solution is at least as good as the hold on every hard row
(the hold being what a failed solve would command anyway); the QP is infeasible only for
an empty box.

One OSQP object for the whole run, fixed sparsity (dense blocks), ``update`` + warm start
each tick; the problem of every tick is inspectable (:meth:`TickQP.problem`) and a failed
solve returns its status, not garbage.

OSQP's settings, tried side by side on the 866 ticks of one demo run (their problems
recorded and solved again in sequence, warm-started as in the loop; session 9): as set here
75 iterations median, 250 at the 99th percentile, 71-73 us / 211-228 us a solve;
``check_termination`` 5, ``alpha`` 1.8, ``rho`` 1 or 0.01, ``scaling`` 25,
``adaptive_rho_interval`` 10, and the variables scaled by the box and the rows normalised
by hand, all took as long or longer at the 99th percentile (232-860 us); ``eps`` 1e-5 took
fewer iterations (175 at p99) but no less time at p99 (232 us) and moved the answer by 1 %.
So OSQP alone takes about 0.2 ms of a hard tick here. Session 26, the 1734 problems of two
demo runs (seeds 0 and 1) solved again in sequence: as set 50 iterations median, 250 at
p99, 46 / 222 us; posed in whitened variables (``P = L L^T``, ``z = L^T x``: the objective a
plain distance, the box's rows then dense) 50 / 925 iterations, 43 / 692 us, and as long
or longer without OSQP's scaling, with ``check_termination`` 5 or ``adaptive_rho_interval``
25. So issue 11's 0.2 ms at the 99th percentile for the whole tick is out of reach with
OSQP on this problem: its own 99th percentile is above it. Session 27, OSQP's polishing
(the KKT system of the active set the ADMM found, solved directly), the same 1734 problems,
four repeats interleaved, against the exact answers: ``eps`` 1e-5 polished 55.9 / 181 us
(median / p99) against 60.8 / 224 us as set, exact at the median and p99 (the polish failed
on about 1 % of the ticks, their answers within 3.7e-5 rad); but in the loop (the demo
scenario, at half the planned friction and with the centre of mass (1, -1) cm off, three
seeds each, both ways interleaved) the tick's p50 / p99 did not change beyond the
machine's drift (0.35-0.47 / 0.64-1.12 ms either way), the same slip and final errors, and
the ticks answered by the hold rose on one seed of the last case (31 -> 44) and fell on two
(22 -> 17, 25 -> 14): not kept.

OSQP's Ctrl-C listener (compiled into the wheel, no run-time setting) replaces the process's
SIGINT handler during each ``solve`` and restores it afterwards: a SIGINT that arrives
inside a solve ends it as ``interrupted`` and never reaches the program. Measured on
``cradle execute --bed sim`` with two SIGINTs at tick 150: 2 runs of 200 ran the whole plan
to exit 0, the operator's stop lost, the log's one ``interrupted`` tick the only trace. So
the main thread holds SIGINT back during each solve (``pthread_sigmask``; a signal that
arrives meanwhile stays pending and is delivered to the program's own handler, e.g. the
operator's stop, as soon as the solve returns and OSQP has put that handler back). That
is the whole cure when no other thread of the process takes SIGINT (``cradle`` gives NumPy's
BLAS one thread, and its own threads block it:
:func:`runtime.operator_stop.leave_signals_to_the_main_thread`); where one does (a
notebook's BLAS workers), OSQP's listener may still take the signal: an interrupted solve
then passes it on (:data:`signal.SIGINT` raised again) and is solved again
(:data:`INTERRUPT_RESOLVES` times at most). One arriving at such a thread after the
solve's last check would still be lost there.
"""

from __future__ import annotations

import signal
import time
from dataclasses import dataclass

import numpy as np
import osqp
import scipy.sparse as sp

from planner.constraints import JointBox

ERROR_WEIGHTS = np.array([1e3, 1e3, 20.0, 20.0]) ** 2
"""W: 1 mm of centre error weighs as 0.05 rad of phi or of alpha (alpha keeps the no-slip
margin the plan counted on) [1/m^2, 1/m^2, 1/rad^2, 1/rad^2]."""
REGULARISATION = 1e-4
"""rho: keeps the correction small where the error does not need it [1/rad^2]."""
SLACK_WEIGHT = 1e6
"""Penalty on the slack of the soft rows (alpha range, clearance, edges): they may bend by
a little when the linearised prediction and the box disagree; no slip and torques are hard
(the supervisor watches all of them independently)."""
MAX_ITER = 1000
"""OSQP iteration cap per tick (bounded tick time: about 1 us an iteration for this
problem, so the cap is about 1 ms of the 10 ms tick). Measured on the demo scenario: half
the ticks need at most 75 iterations, the hardest 400 (the former cap of 200 failed 6 to 7
ticks a run, all of them solved in 225 to 400); a tick that would need more is answered by
the hold."""
EPS_PRIMAL_INFEASIBLE = 1e-9
"""OSQP's tolerance for a certificate of primal infeasibility (its default 1e-4). The problem
is feasible by construction (the module docstring) whenever the box is not empty, which is
checked before the solve; with the default, OSQP issued false certificates on these badly
scaled problems (increments of 1e-4 rad against rows of order 1): 247 of 30000 random
feasible ticks of the property test's kind were answered "primal infeasible", 0 with 1e-9."""
SOFT_ROWS = ("alpha_min", "alpha_max", "clearance", "edge_left", "edge_right")
NO_SLIP_ROWS = ("no_slip_+", "no_slip_-")
HELD_TOLERANCE = 1e-3
"""A no-slip row holds the correction back when the increment takes it within this much of
its bound [-, the row's units: ln(T1/T2) against mu_eff (pi - alpha)]
(:meth:`TickQP.no_slip_held`)."""
OK_STATUSES = (osqp.SolverStatus.OSQP_SOLVED, osqp.SolverStatus.OSQP_SOLVED_INACCURATE)
INTERRUPTED = osqp.SolverStatus.OSQP_SIGINT
MAX_ITER_REACHED = osqp.SolverStatus.OSQP_MAX_ITER_REACHED
_SIGINT = {signal.SIGINT}
INTERRUPT_RESOLVES = 3
"""How many times a solve that a SIGINT interrupted is solved again (each SIGINT passed on
first); a tick still interrupted then is answered by the hold, as any failed solve."""


def brake_factor(joint_error: np.ndarray, gain: float, dt: float,
                 brake_acc: np.ndarray) -> float:
    """The factor ``f`` in (0, 1] of a tick's integral step ``gain e`` [-]: 1 unless a
    joint's share of it, ``s_j = gain |x_j|`` with ``x = J e`` (``joint_error`` [rad], ``J =
    dq/dp``) the joint's remaining error, is faster than the joint can brake within ``x_j``
    at ``a_j = brake_acc_j`` [rad/s^2] (the acceleration the plan leaves free); then the
    largest ``f`` with ``f s_j <= dt sqrt(2 a_j |x_j|)`` for every joint (the step from
    which a stop at ``a_j`` ends at ``x_j``): the step keeps its direction and slows down.
    With the box's whole acceleration free the cap binds only beyond ``|x_j| = 2 a_j /
    (gain / dt)^2``: 3 deg for the arms and 29 deg for the rollers at the default limits
    and gain; with a tenth of it (:data:`planner.constraints.CORRECTION_ACC_SHARE`), 0.3
    and 2.9 deg.

    Why: the correction is an integrator whose rate the box lets grow by the free
    acceleration each tick; an integral step that the joint cannot brake in time
    overshoots, and with slow joints the overshoot grew into a limit cycle (theta_acc 2
    deg/s^2: the arms' command swung at +-2 deg/s^2, the motors fell 3 deg behind and the
    80-degree turn stopped, following error, exit 5)."""
    x = np.abs(joint_error)
    cap = dt * np.sqrt(2.0 * brake_acc * x)
    s = gain * x
    over = s > cap
    if not over.any():
        return 1.0
    return float(np.min(cap[over] / s[over]))


@dataclass
class TickSolution:
    """``found``: OSQP solved it; ``dq`` the increment (zeros when not found);
    ``status`` OSQP's text; ``solve_time_s``; ``iterations``."""

    found: bool
    dq: np.ndarray
    status: str
    solve_time_s: float
    iterations: int


class TickQP:
    """One OSQP problem for the whole run over ``row_names`` linearised limit rows;
    decision ``(dq, slack of the soft rows)``."""

    def __init__(self, row_names: list[str] | tuple[str, ...]):
        self.row_names = list(row_names)
        self.n_rows = k = len(self.row_names)
        self.soft = [i for i, n in enumerate(self.row_names) if n in SOFT_ROWS]
        self._hard = np.array([i not in self.soft for i in range(k)])
        self._no_slip = [i for i, n in enumerate(self.row_names) if n in NO_SLIP_ROWS]
        ns = len(self.soft)
        self.nx = nx = 4 + ns
        m = 4 + ns + k
        self._E = np.zeros((k, ns))
        for j, i in enumerate(self.soft):
            self._E[i, j] = 1.0
        self._P_pattern = sp.csc_matrix(np.triu(np.ones((nx, nx))))
        self._A_pattern = sp.csc_matrix(np.ones((m, nx)))
        self._P_mask = np.triu(np.ones((nx, nx))) > 0
        # the problem's arrays, allocated once: the fixed blocks (slack penalty, the box's
        # and the slacks' identity rows, -E, the slacks' and rows' infinite bounds) are
        # written here, each tick writes only what changes. P and A are column-major so
        # that their dense csc data (A) is a view; P's upper triangle in csc order is
        # gathered through fixed indices
        self._P = np.zeros((nx, nx), order="F")
        self._P[4:, 4:] = SLACK_WEIGHT * np.eye(ns)
        self._P_idx = np.flatnonzero(self._P_mask.T.ravel())   # csc order of the triangle
        self._P_flat = self._P.ravel(order="F")                # a view (column-major)
        self._q = np.zeros(nx)
        self._A = np.zeros((m, nx), order="F")
        self._A[:4, :4] = np.eye(4)
        self._A[4:4 + ns, 4:] = np.eye(ns)
        self._A[4 + ns:, 4:] = -self._E
        self._Ax = self._A.ravel(order="F")                    # a view (column-major)
        self._l = np.concatenate([np.zeros(4), np.zeros(ns), np.full(k, -np.inf)])
        self._u = np.concatenate([np.zeros(4), np.full(ns, np.inf), np.zeros(k)])
        self._reg = REGULARISATION * np.eye(4)
        self.solver = osqp.OSQP()
        self.solver.setup(P=self._P_pattern, q=np.zeros(nx), A=self._A_pattern,
                          l=-np.ones(m), u=np.ones(m), verbose=False, warm_starting=True,
                          eps_abs=1e-6, eps_rel=1e-6, max_iter=MAX_ITER, polishing=False,
                          eps_prim_inf=EPS_PRIMAL_INFEASIBLE)
        self._last: dict = {}
        # the solver's own object under the OSQP wrapper, when it is there: each tick's
        # update and solve go to it directly (the wrapper's bookkeeping for derivatives and
        # its result namespace cost about as much as the solve); the same calls with the
        # same data as the wrapper's (bounds clipped to +-OSQP_INFTY first, as it does)
        core = getattr(self.solver, "_solver", None)
        self._core = core if all(hasattr(core, a) for a in (
            "update_data_vec", "update_data_mat", "solve", "info", "solution")) else None
        self._infty = float(osqp.constant("OSQP_INFTY"))
        self._l_os, self._u_os = np.empty(m), np.empty(m)

    def problem(self) -> dict:
        """The last problem posed over ``x = (dq, slack)`` of size ``n = 4 + s`` (``s`` soft
        rows): ``P`` (n x n), ``q`` (n,), ``A`` ((n + k) x n: the joint box, the slacks'
        bounds, the k linearised rows), ``l``, ``u`` (n + k,)."""
        return {k: v.copy() for k, v in self._last.items()}

    def solve(self, J_pq: np.ndarray, error: np.ndarray, gain: float, base: np.ndarray,
              q_meas: np.ndarray, cmd_prev: np.ndarray, v_prev: np.ndarray, dt: float,
              box: JointBox, g0: np.ndarray, G: np.ndarray) -> TickSolution:
        """Pose one tick's QP (see the module docstring) and solve it. ``base`` is
        ``q_ref + c`` [rad]; ``box`` the joint limits (:meth:`planner.constraints.JointBox.tick_bounds`
        gives the range, speed and acceleration rows as bounds on this tick's command);
        ``gain`` the share of the error corrected this tick (the executor's, times its
        :func:`brake_factor`)."""
        # P = [J^T W J + rho I, 0; 0, SLACK_WEIGHT I], q = [-k J^T W e; 0] (W diagonal:
        # J^T W is J^T scaled by columns, the same numbers as the product with diag(W))
        JW = np.multiply(J_pq.T, ERROR_WEIGHTS, order="C")   # C order: the same BLAS path
        P, qv, A, lower, upper = self._P, self._q, self._A, self._l, self._u
        P[:4, :4] = JW @ J_pq + self._reg
        qv[:4] = -gain * (JW @ error)
        lo, hi = box.tick_bounds(cmd_prev, v_prev, dt)
        lo, hi = lo - base, hi - base
        GJ = G @ J_pq
        r0 = self.nx            # the linearised rows follow the box's 4 and the slacks' rows
        A[r0:, :4] = GJ
        lower[:4] = lo
        upper[:4] = hi
        upper[r0:] = np.maximum(g0, 0.0) - g0 - GJ @ (base - q_meas)
        # the hold (no increment, as far as the box allows) is always admissible: a hard row
        # the box cannot bring back to its bound at this tick may be no worse than the hold
        hold = np.clip(np.zeros(4), lo, np.maximum(lo, hi))
        hard_u = upper[r0:]                      # a view: written in place
        np.maximum(hard_u, np.where(self._hard, GJ @ hold, -np.inf), out=hard_u)
        self._last = {"P": P, "q": qv, "A": A, "l": lower, "u": upper}   # problem() copies
        if np.any(lo > hi + 1e-12) or not (np.isfinite(P[:4, :4]).all() and np.isfinite(GJ).all()
                                           and np.isfinite(qv[:4]).all()):
            return TickSolution(False, hold, "box infeasible or non-finite data", 0.0, 0)
        Px = self._P_flat[self._P_idx]   # upper triangle in csc (column-major) order
        Ax = self._Ax                    # column-major (csc) order of the dense block
        t0 = time.perf_counter()
        info, x_all = self._solve_passing_sigint(Px, Ax, qv, lower, upper)
        dt_s = time.perf_counter() - t0
        ok = info.status_val in OK_STATUSES
        status = str(info.status)
        x = np.array(x_all[:4], float) if ok else np.zeros(4)
        if ok and not np.all(np.isfinite(x)):
            ok, x = False, np.zeros(4)
        if info.status_val == MAX_ITER_REACHED:
            # the iterate at the cap, when it is no worse than the hold on every row and on
            # the objective, rather than the hold itself
            it = np.clip(np.array(x_all[:4], float), lo, hi)
            if self._no_worse_than_hold(it, hold, GJ, upper[r0:]):
                ok, x, status = True, it, f"{status} (its iterate kept: no worse than the hold)"
        # the joint box is exact (OSQP's tolerance, divided by dt^2, would show as an
        # acceleration excess); a failed solve holds the correction as far as the box allows
        x = np.clip(x, lo, hi)
        return TickSolution(ok, x, status, dt_s, int(info.iter))

    def no_slip_held(self, dq: np.ndarray) -> bool:
        """Whether a no-slip row of the last problem is active at the increment ``dq``
        [rad] (within :data:`HELD_TOLERANCE` of its bound): the correction the pose error
        asks for is held back by the friction's margin."""
        last = self._last
        if last is None:
            return False
        A, upper, r0 = last["A"], last["u"], self.nx
        for i in self._no_slip:
            if float(A[r0 + i, :4] @ dq) >= float(upper[r0 + i]) - HELD_TOLERANCE:
                return True
        return False

    def _no_worse_than_hold(self, x: np.ndarray, hold: np.ndarray, GJ: np.ndarray,
                            row_upper: np.ndarray) -> bool:
        """Whether the increment ``x`` (inside the box) is as admissible as the hold: finite,
        every linearised row (hard and soft, without slack) within its bound or no worse than
        at the hold, and the objective ``1/2 x' P x + q' x`` over ``dq`` no larger than the
        hold's. Measured (session 17, the demo scenario, plans of slow joints): OSQP reached
        its cap on 16 and 57 ticks of two runs, in bursts (a held correction made the next
        ticks' problems harder); with this test the first run's first such iterate was kept
        and no other tick reached the cap; the second's iterates were all worse than the
        hold on the objective and held as before (57); the same largest tracking error."""
        if not np.all(np.isfinite(x)):
            return False
        rows, rows_hold = GJ @ x, GJ @ hold
        if np.any(rows > np.maximum(row_upper, rows_hold) + 1e-12):
            return False
        P, q = self._P[:4, :4], self._q[:4]
        return bool(0.5 * x @ P @ x + q @ x <= 0.5 * hold @ P @ hold + q @ hold)

    def _solve_passing_sigint(self, Px, Ax, qv, lower, upper):
        """The data given to OSQP and solved, ``(info, x)``; a solve a SIGINT interrupted
        raises that SIGINT again in this process (the program's handler runs) and is posed
        and solved again (posed: OSQP marks a problem unsolved only when its data is
        updated; a second solve of the same problem that ends at its iteration cap still
        reports "interrupted"), at most :data:`INTERRUPT_RESOLVES` times (the module
        docstring)."""
        core = self._core
        for _ in range(INTERRUPT_RESOLVES + 1):
            if core is not None:
                lower_os = np.maximum(lower, -self._infty, out=self._l_os)
                upper_os = np.minimum(upper, self._infty, out=self._u_os)
                core.update_data_vec(q=qv, l=lower_os, u=upper_os)
                core.update_data_mat(P_x=Px, P_i=None, A_x=Ax, A_i=None)
            else:
                self.solver.update(Px=Px, Ax=Ax, q=qv, l=lower, u=upper)
            held = signal.pthread_sigmask(signal.SIG_BLOCK, _SIGINT)
            try:
                if core is not None:
                    core.solve()
                    info, x_all = core.info, core.solution.x
                else:
                    res = self.solver.solve(raise_error=False)
                    info, x_all = res.info, res.x
            finally:    # a SIGINT held back meanwhile reaches the program's handler here
                if signal.SIGINT not in held:
                    signal.pthread_sigmask(signal.SIG_UNBLOCK, _SIGINT)
            if info.status_val != INTERRUPTED:
                break
            signal.raise_signal(signal.SIGINT)   # the handler runs here, before the re-solve
        return info, x_all
