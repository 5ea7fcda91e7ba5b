"""The thesis's own sequential repositioning strategy (3.2), for comparison with the optimal NLP.

Thesis 3.2: first change alpha (without inclining the body further) so as to ensure no
slip, then hold alpha constant and reposition the body. The motion comes from the
patient-level controller of 3.1: the difference between the desired and the current pose
is saturated,

    sat(s) = s if |s| <= s_max,  +-s_max otherwise                                  (3.17)

with ``s_max`` = 1 mm for ``x_c, y_c`` [m] and 0.05 rad for ``phi, alpha`` [rad], and the
saturated pose step is mapped to joint steps by ``J = dq/dp`` of (2.71)-(2.72)
(:meth:`planner.model.functions.BedModel.jacobian_q_p`; rows theta1, theta2, gamma1,
gamma2 [rad]; columns x_c, y_c [m], phi, alpha [rad]), updated at each new pose (3.1.1):

    dq = J(p) dp,        qdot = J(p) pdot                                           (3.18)

The scheme is planned offline under the limits the optimal strategy obeys, smoothed
(:func:`planner.smoothing.smooth`), replayed and checked
(:func:`planner.checker.check_samples`) and saved like an optimal plan
(:func:`planner.document.build_document`):

1. Start and goal from the task (:meth:`planner.strategies.PlanContext.spec`); free goal
   components keep the start's value, except alpha, which ends held.
2. ``alpha_hold`` [rad] (:func:`hold_alpha`): the largest alpha in ``[alpha_min,
   alpha_max]`` whose no-slip margin with the factor of safety,
   ``mu/FoS (pi - alpha) - |ln(T1/T2)|`` [-], is at least :data:`HOLD_MARGIN` at every phi
   of the tilt; none: :class:`planner.feasibility.PlanInfeasible` naming the no-slip row.
3. Phases (:func:`phases`): ``alpha`` (alpha to ``alpha_hold`` at constant ``x_c, y_c,
   phi``), ``tilt`` (phi, and ``x_c`` as the goal requires, at ``alpha_hold``, ``y_c =
   hang_height(phi)``, :func:`planner.tasks.hang_height`) and, when the goal imposes alpha
   (supine), ``alpha_final``.
4. Stepping (:func:`step_phase`, :func:`jacobian_steps`): (3.17), then (3.18). The
   waypoint joints are the exact inverse kinematics of the stepped poses; the
   Jacobian-integrated joints are ``knots["q_jacobian"]``, their largest difference from
   the exact ones ``summary["jacobian_drift_rad"]`` [rad].
5. Timing (:class:`TimeLaw`, :func:`phase_time_law`): one jerk-limited rest-to-rest profile
   ``sigma(t)`` (ruckig) per phase along the phase's path ``p(sigma)``, within every rate,
   acceleration and jerk limit of the joints, of phi and of the centre; rest at each phase
   change. Waypoint rates and accelerations by the chain rule, ``pdot = p' sigma_dot``,
   ``pacc = p'' sigma_dot^2 + p' sigma_ddot``, ``qdot = J pdot`` (3.18), ``qddot`` by
   :func:`planner.model.trajectory.joint_acceleration`. Each step lasts at least
   :func:`step_bounds` (the law is slowed down otherwise).
6. Smoothing: the ruckig chain runs through the waypoints and intermediate knots on the
   same time law (:func:`substep_times`, :data:`SUBSTEP_S`), sampled at the control rate.
7. The planned pose at the samples (:func:`planned_pose`).

Why the scheme is timed and smoothed this way, and what was tried: ``docs/strategies.md``.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
from ruckig import InputParameter, Result, Ruckig, Trajectory

from ..checker import check_samples
from ..constraints import JointBox
from ..document import build_document
from ..errors import CradleError, WorkspaceError
from ..feasibility import PlanInfeasible
from ..nlp import Weights
from ..params import Limits, Patient
from ..saturation import SATURATION
from ..smoothing import smooth
from ..tasks import Task, hang_height
from . import PlanContext, PlanResult

HOLD_MARGIN = 0.01
"""No-slip margin with FoS [-] the held alpha must keep at every phi of the tilt."""
PHI_GRID = 121
"""Points of the phi grid (start to goal) on which ``alpha_hold`` is checked."""
ALPHA_GRID = 76
"""Candidate alphas (alpha_max down to alpha_min, 1 deg apart by default) that bracket
``alpha_hold``."""
ALPHA_TOL = 1e-6
"""Bisection tolerance on ``alpha_hold`` [rad]."""
LIMIT_FRACTION = 0.8
"""Fraction of each rate, acceleration and jerk limit the time law plans with: headroom
for the ruckig chain's rounding between waypoints and for the part of the joint
acceleration (``q'' sigma_dot^2``) the phase bound neglects."""
PATH_DERIVATIVE_MARGIN = 1.05
"""The largest path derivative on a :data:`DERIVATIVE_GRID`-point grid of the phase is
taken this much larger (between the grid points it may be a little larger still)."""
DERIVATIVE_GRID = 101
"""Points of the path-parameter grid on which a phase's path derivatives are bounded."""
BISECTION_STEPS = 60
"""Bisection steps for the length of a saturated step along a phase's path."""
MIN_STEP_FRACTION = 0.25
"""A phase's last step is at least this fraction of a saturated step (see
:func:`step_phase`)."""
FD_STEP = 1e-4
"""Step in the path parameter for the path's derivatives (central differences)."""
PHASE_CODES = {"alpha": 0, "tilt": 1, "alpha_final": 2}
"""``knots["phase"]`` codes: the phase of the step that ends at the waypoint (the start
gets the first phase's code)."""


@dataclass(frozen=True)
class Phase:
    """One phase of the thesis strategy: a path ``p(sigma)``, ``sigma`` in [0, 1] [-], from
    ``p_a`` to ``p_b`` (``x_c, y_c`` [m], ``phi, alpha`` [rad])."""

    name: str
    p_a: np.ndarray
    p_b: np.ndarray
    follow_hang: bool

    def at(self, sigma: float, patient: Patient, bed, limits: Limits) -> np.ndarray:
        """The pose at ``sigma``: linear from ``p_a`` to ``p_b``, except that on a
        ``follow_hang`` path ``y_c = hang_height(phi)`` (plus the ends' offsets from it,
        blended linearly; zero for every task here). Exact at the ends."""
        if sigma == 1.0:
            return self.p_b.copy()
        if sigma == 0.0:
            return self.p_a.copy()
        return self._raw(sigma, patient, bed, limits)

    def derivatives(self, sigma: float, patient: Patient, bed, limits: Limits):
        """``(dp/dsigma, d2p/dsigma2)`` at ``sigma`` (central differences of :meth:`at`,
        which is smooth and defined a little beyond [0, 1])."""
        h = FD_STEP
        f = lambda s: self._raw(s, patient, bed, limits)  # noqa: E731
        p0, pp, pm = f(sigma), f(sigma + h), f(sigma - h)
        return (pp - pm) / (2 * h), (pp - 2 * p0 + pm) / h ** 2

    def _raw(self, sigma, patient, bed, limits):
        p = self.p_a + sigma * (self.p_b - self.p_a)
        if self.follow_hang:
            off_a = self.p_a[1] - hang_height(patient, bed, limits, self.p_a[2])
            off_b = self.p_b[1] - hang_height(patient, bed, limits, self.p_b[2])
            p[1] = hang_height(patient, bed, limits, p[2]) + (1 - sigma) * off_a + sigma * off_b
        return p


# ---------------------------------------------------------------------------- the scheme
def hold_alpha(model, patient: Patient, limits: Limits, phi_a: float, phi_b: float,
               alpha_lo: float | None = None, margin: float = HOLD_MARGIN):
    """``(alpha_hold, None)`` [rad]: the largest alpha in ``[alpha_lo, alpha_max]`` whose
    no-slip margin with FoS (``model.statics(..., mu_eff=mu/FoS).margin`` [-]) is at least
    ``margin`` at every phi of a :data:`PHI_GRID`-point grid from ``phi_a`` to ``phi_b``
    [rad]; or ``(None, row)`` with ``row`` the no-slip row (``no_slip_+`` when ``T1 > T2``
    at the worst phi, else ``no_slip_-``) that fails even at ``alpha_lo`` (default
    ``limits.alpha_min``). A grid of :data:`ALPHA_GRID` alphas brackets the answer, which
    bisection then refines to :data:`ALPHA_TOL`."""
    lo = limits.alpha_min if alpha_lo is None else alpha_lo
    phis = np.linspace(phi_a, phi_b, PHI_GRID)
    mu_eff = patient.mu / limits.factor_of_safety

    def worst(alphas):
        P, A = np.meshgrid(phis, np.atleast_1d(alphas))
        stat = model.statics(P, A, patient, mu_eff=mu_eff)
        return stat.margin.min(axis=1), stat

    alphas = np.linspace(limits.alpha_max, lo, ALPHA_GRID)
    w, stat = worst(alphas)
    ok = np.nonzero(w >= margin)[0]
    if not ok.size:
        j = int(np.argmin(stat.margin[-1]))
        return None, "no_slip_+" if stat.log_ratio[-1, j] > 0 else "no_slip_-"
    if ok[0] == 0:
        return float(alphas[0]), None
    good, bad = float(alphas[ok[0]]), float(alphas[ok[0] - 1])
    while bad - good > ALPHA_TOL:
        mid = 0.5 * (good + bad)
        good, bad = (mid, bad) if worst(mid)[0][0] >= margin else (good, mid)
    return good, None


def phases(spec, alpha_hold: float) -> list[Phase]:
    """The thesis's phases (3.2) from ``spec.p_start`` to the goal: alpha first at constant
    phi, then the tilt at held alpha, then (if the goal imposes alpha, as for supine) alpha
    last. Free goal components keep the start's value (alpha: ``alpha_hold``). Phases that
    would not move are left out."""
    start = np.asarray(spec.p_start, float)
    mask = np.asarray(spec.goal_mask).astype(bool)
    goal = np.where(mask, spec.p_goal, start)
    if not mask[3]:
        goal[3] = alpha_hold
    held_start, held_goal = start.copy(), goal.copy()
    held_start[3] = held_goal[3] = alpha_hold
    out = [Phase("alpha", start, held_start, False), Phase("tilt", held_start, held_goal, True),
           Phase("alpha_final", held_goal, goal, False)]
    return [ph for ph in out if np.max(np.abs(ph.p_b - ph.p_a)) > 1e-12]


def step_phase(phase: Phase, patient: Patient, bed, limits: Limits):
    """The poses the thesis's controller steps through along ``phase`` (3.17), and their
    path parameters ``sigma``.

    From the current pose ``p = p(sigma)`` the next is ``p + dp`` with
    ``dp = sat(p(sigma') - p)`` (3.17), ``sigma'`` the farthest point of the phase's path
    the saturation does not clip (bisection, :data:`BISECTION_STEPS`). On a straight path
    (the alpha phases) this is ``dp = sat(p_target - p)``; on the tilt path it keeps
    ``x_c``, ``y_c`` and ``phi`` in step so that ``y_c`` follows the hang height. The end
    is taken when it lies within the saturation up to a relative 1e-9; a remainder of less
    than :data:`MIN_STEP_FRACTION` of a step after a full step is shared with it (two steps
    half-way along the rest of the path). Returns ``(poses, sigmas)`` after each step; the
    last is the phase's end exactly.
    """
    at = lambda s: phase.at(s, patient, bed, limits)  # noqa: E731
    ratio = lambda s0, s1: float(np.max(np.abs(at(s1) - at(s0)) / SATURATION))  # noqa: E731
    sigma = 0.0
    poses, sigmas = [], []
    while sigma < 1.0:
        if ratio(sigma, 1.0) <= 1.0 + 1e-9:
            nxt = 1.0
        else:
            lo, hi = sigma, 1.0
            for _ in range(BISECTION_STEPS):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if ratio(sigma, mid) <= 1.0 else (lo, mid)
            nxt = lo
            if nxt <= sigma:  # a continuous path always allows progress
                raise RuntimeError(f"thesis strategy: no progress on phase {phase.name}")
            if ratio(nxt, 1.0) < MIN_STEP_FRACTION:
                half = 0.5 * (sigma + 1.0)
                if ratio(sigma, half) <= 1.0 and ratio(half, 1.0) <= 1.0:
                    nxt = half
        sigma = nxt
        poses.append(at(sigma))
        sigmas.append(sigma)
    return poses, sigmas


def jacobian_steps(jacobians: np.ndarray, poses: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """The thesis's joint commands (3.18): ``q_{k+1} = q_k + J(p_k) (p_{k+1} - p_k)`` [rad],
    ``J(p_k) = dq/dp`` at the current pose (``jacobians`` (n, 4, 4)), from the exact ``q0``."""
    q = np.zeros((len(poses), 4))
    q[0] = q0
    for k in range(len(poses) - 1):
        q[k + 1] = q[k] + jacobians[k] @ (poses[k + 1] - poses[k])
    return q


# ---------------------------------------------------------------------------- timing
class TimeLawError(CradleError):
    """ruckig could not compute a phase's time law: ``result`` is its code."""

    exit_code = 3

    def __init__(self, result: str):
        self.result = result
        super().__init__(f"ruckig could not compute the thesis strategy's time law: {result}",
                         hint="check the limits (every rate, acceleration and jerk limit "
                              "must be positive)")


@dataclass(frozen=True)
class TimeLaw:
    """Time-optimal rest-to-rest move ``s(t)`` from 0 to ``length`` under ``|v| <= vmax``,
    ``|a| <= amax``, ``|j| <= jmax``: ruckig's one-degree-of-freedom ``trajectory`` (the
    seven-phase S-curve: jerk up, constant acceleration, jerk down, cruise, and the mirror
    image), run ``scale`` times slower, ``s(t) = s_ruckig(t / scale)``. Units: those of
    ``length`` per s, s^2, s^3."""

    length: float
    trajectory: Trajectory
    scale: float = 1.0

    @classmethod
    def rest_to_rest(cls, length: float, vmax: float, amax: float, jmax: float) -> TimeLaw:
        inp = InputParameter(1)
        inp.current_position, inp.current_velocity, inp.current_acceleration = [0.0], [0.0], [0.0]
        inp.target_position, inp.target_velocity, inp.target_acceleration = [length], [0.0], [0.0]
        inp.max_velocity, inp.max_acceleration, inp.max_jerk = [vmax], [amax], [jmax]
        traj = Trajectory(1)
        try:
            result = Ruckig(1).calculate(inp, traj)
        except RuntimeError as exc:  # ruckig raises on invalid input
            raise TimeLawError(str(exc)) from None
        if result not in (Result.Working, Result.Finished):
            raise TimeLawError(str(result))
        return cls(float(length), traj)

    def slowed(self, r: float) -> TimeLaw:
        """The same move ``r`` times slower: ``s(t / r)`` (rates / r, accelerations / r^2,
        jerks / r^3)."""
        return TimeLaw(self.length, self.trajectory, self.scale * r)

    @property
    def duration(self) -> float:
        return float(self.trajectory.duration * self.scale)

    @property
    def durations(self) -> tuple:
        """The durations of the profile's seven constant-jerk phases [s]."""
        return tuple(d * self.scale for d in self.trajectory.profiles[0][0].t)

    @property
    def jerks(self) -> tuple:
        """The jerk of each phase (``length`` per s^3)."""
        return tuple(j / self.scale ** 3 for j in self.trajectory.profiles[0][0].j)

    def state(self, t):
        """``(s, sdot, sddot)`` at times ``t`` [s] (clipped to the move)."""
        t = np.clip(np.asarray(t, float), 0.0, self.duration)
        r = self.scale
        out = np.array([[v[0] for v in self.trajectory.at_time(x / r)] for x in t.ravel()])
        out = out.reshape(t.shape + (3,)) if out.size else np.zeros(t.shape + (3,))
        s, v, a = out[..., 0], out[..., 1] / r, out[..., 2] / r ** 2
        # the profile ends at length up to rounding; pin the end exactly
        s = np.where(t >= self.duration, self.length, np.minimum(s, self.length))
        return s, v, a

    def time_at(self, s) -> np.ndarray:
        """Inverse of ``s(t)`` [s]: ruckig's first time at position ``s`` (``s(t)`` is
        monotone), 0 at the start and ``duration`` at the end."""
        s = np.clip(np.asarray(s, float), 0.0, self.length)
        first = self.trajectory.get_first_time_at_position
        t = np.array([0.0 if x <= 0 else self.duration if x >= self.length else
                      _or(first(0, float(x)), self.trajectory.duration) * self.scale
                      for x in s.ravel()]).reshape(s.shape)
        return t


def _or(value, default):
    return default if value is None else value


def phase_time_law(dp_dsigma: np.ndarray, dq_dsigma: np.ndarray, limits: Limits) -> TimeLaw:
    """The time law ``sigma(t)`` of one phase [-]: the rest-to-rest S-curve over
    ``sigma`` in [0, 1] with

        sigma_dot   <= min_c f v_max,c / D_c,   sigma_ddot <= min_c f a_max,c / D_c,
        sigma_dddot <= min_c f j_max,c / D_c,   f = LIMIT_FRACTION,

    ``D_c`` the largest ``|dc/dsigma|`` along the phase (times
    :data:`PATH_DERIVATIVE_MARGIN`) of each limited quantity c: the joints (``dq/dsigma =
    J dp/dsigma``, (3.18); ``theta_rate``, ``gamma_rate`` [rad/s], ``theta_acc``,
    ``gamma_acc`` [rad/s^2], ``joint_jerk`` [rad/s^3]), ``phi`` (``phi_rate``, ``phi_acc``,
    ``phi_jerk``) and the centre (``|(dx_c, dy_c)/dsigma|``: ``com_speed`` [m/s],
    ``com_acc`` [m/s^2]). So ``|c_dot| = |dc/dsigma| sigma_dot <= f v_max,c`` and likewise
    for the accelerations up to the curvature term ``c'' sigma_dot^2``, which the headroom
    ``1 - f`` covers (it is a few % of the limits at these rates)."""
    box = JointBox.for_plans(limits)
    vq, aq, jq = box.vmax, box.amax, box.jmax
    f = LIMIT_FRACTION
    m = PATH_DERIVATIVE_MARGIN
    D = [m * np.max(np.abs(dq_dsigma[:, i])) for i in range(4)]
    D += [m * np.max(np.abs(dp_dsigma[:, 2])),
          m * np.max(np.hypot(dp_dsigma[:, 0], dp_dsigma[:, 1]))]
    vmax = list(vq) + [limits.phi_rate, limits.com_speed]
    amax = list(aq) + [limits.phi_acc, limits.com_acc]
    jmax = list(jq) + [limits.phi_jerk, math.inf]
    v = min(f * vc / d for vc, d in zip(vmax, D) if d > 0)
    a = min(f * ac / d for ac, d in zip(amax, D) if d > 0)
    j = min(f * jc / d for jc, d in zip(jmax, D) if d > 0 and math.isfinite(jc))
    return TimeLaw.rest_to_rest(1.0, v, a, j)


def step_bounds(dp: np.ndarray, dq: np.ndarray, limits: Limits, rate_hz: float) -> np.ndarray:
    """Least duration of each step [s] by its rate limits alone: the largest of
    ``|dq_i| / qdot_max_i`` (``theta_rate``, ``gamma_rate`` [rad/s]), ``|dphi| / phi_rate``,
    ``|(dx_c, dy_c)| / com_speed`` [m / (m/s)] and one control period ``1 / rate_hz``."""
    vq = JointBox(limits).vmax
    return np.max(np.column_stack([np.abs(dq) / vq, np.abs(dp[:, 2]) / limits.phi_rate,
                                   np.hypot(dp[:, 0], dp[:, 1]) / limits.com_speed,
                                   np.full(len(dp), 1.0 / rate_hz)]), axis=1)


SUBSTEP_S = 0.025
"""Longest interval [s] between the knots given to the ruckig chain: a step is subdivided
on its time law so that the chain, whose jerk limit is one per joint for the whole plan
(:func:`planner.smoothing.smooth`), follows the law (see ``docs/strategies.md``)."""


def substep_times(law_t: np.ndarray, switch_t: np.ndarray, rate_hz: float) -> np.ndarray:
    """Knot times for the ruckig chain [s]: every waypoint time ``law_t``, every switching
    time of the time laws' jerk ``switch_t`` (so that each interval lies inside one
    constant-jerk piece and the knots' jerk, from which :func:`planner.smoothing.smooth`
    sets its jerk limit, is the law's), and equally spaced times between them at most
    :data:`SUBSTEP_S` apart; no two knots closer than one control period ``1 / rate_hz``
    (a switching time that close to a waypoint is dropped)."""
    dt = 1.0 / rate_hz
    keep = [float(x) for x in law_t]
    for s in np.sort(switch_t):
        if np.min(np.abs(np.array(keep) - s)) >= dt:
            keep.append(float(s))
    base = np.unique(keep)
    times = [base[0]]
    for a, b in zip(base[:-1], base[1:]):
        n = max(1, min(math.ceil((b - a) / SUBSTEP_S - 1e-9),
                       int(math.floor((b - a) * rate_hz + 1e-9))))
        times += list(a + (b - a) * np.arange(1, n) / n) + [b]
    return np.array(times)


def planned_pose(profile, t: np.ndarray, sub_t: np.ndarray, sub_step: np.ndarray,
                 law_state, knot_p: np.ndarray, sigma_from: np.ndarray,
                 sigma_to: np.ndarray) -> np.ndarray:
    """The plan's pose at the sample times ``t`` [s] (n, 4).

    Segment j of the ruckig chain maps linearly in time onto interval j of the time law
    (as :func:`planner.strategies.optimal.planned_pose` maps a segment onto its NLP
    interval): the elapsed fraction ``tau`` of the segment gives the law time
    ``t_j + tau (t_{j+1} - t_j)`` and so the path parameter ``sigma`` (``law_state``);
    interval j lies in step k, and the planned pose is the waypoints' linear
    interpolation ``p_k + lam (p_{k+1} - p_k)``, ``lam = (sigma - sigma_k) / (sigma_{k+1} -
    sigma_k)``. The straight line between waypoints differs from the path the joints
    follow (``y_c = hang_height(phi)``) by at most ``(a^2 - b^2) / b * dphi^2 / 8`` [m]
    (``a, b`` the body's semi-axes [m], ``dphi`` the step [rad]).
    """
    n_seg = len(sub_t) - 1
    j = np.clip(np.searchsorted(profile.t_knots, t, side="right") - 1, 0, n_seg - 1)
    seg = profile.t_knots[j + 1] - profile.t_knots[j]
    tau = np.clip((t - profile.t_knots[j]) / np.where(seg > 0, seg, 1.0), 0.0, 1.0)
    k = sub_step[j]
    sigma = law_state(sub_t[j] + tau * (sub_t[j + 1] - sub_t[j]), k)[0]
    dsig = sigma_to[k] - sigma_from[k]
    lam = np.clip((sigma - sigma_from[k]) / np.where(dsig > 0, dsig, 1.0), 0.0, 1.0)
    return knot_p[k] + lam[:, None] * (knot_p[k + 1] - knot_p[k])


def _joint_states(context: PlanContext, P, Pd, Pa, sheet, patient, limits):
    """Exact inverse kinematics ``q``, ``J = dq/dp``, ``qdot = J pdot`` (3.18) and
    ``qddot`` (chain rule, :func:`planner.model.trajectory.joint_acceleration`) at poses
    ``P`` with rates ``Pd`` and accelerations ``Pa``."""
    model, pv = context.model, patient.vector()
    Q = np.array([model.inverse_kinematics(p, sheet, patient, limits) for p in P])
    Js = np.array([model.jacobian_q_p(p, sheet, patient) for p in P])
    B = model.solve_beta1(P[:, 2], P[:, 3], patient)
    Qd = np.einsum("kij,kj->ki", Js, Pd)
    Qa = np.array([np.asarray(context.qacc(P[i], Pd[i], Pa[i], B[i], pv)).ravel()
                   for i in range(len(P))])
    return Q, Js, B, Qd, Qa


# ---------------------------------------------------------------------------- the plan
def plan_thesis(context: PlanContext, task: Task, patient: Patient, limits: Limits, rate_hz: float):
    """Plan ``task`` with the thesis's sequential strategy (3.2), stepped by its controller
    ((3.17), (3.18)); smoothed, checked and documented like the optimal strategy.

    ``rate_hz`` [Hz] is the sampling (control) rate. Returns a
    :class:`planner.strategies.PlanResult` (``nlp`` None, one attempt; ``timings`` with
    ``stepping_s``, ``smooth_s``, ``check_s``). Raises
    :class:`planner.feasibility.PlanInfeasible` when no alpha keeps the no-slip margin along
    the tilt, an arm cannot reach a stepped pose, or the start pose breaks a limit.

    The summary's ``solve_time_s`` is the wall time of the stepping (3.17)-(3.18) with the
    exact inverse kinematics and ``iterations`` the number of steps; it adds
    ``alpha_hold_deg``, ``steps``, ``phases``, ``jacobian_drift_rad`` (largest
    ``|q_jacobian - q_ik|`` over the waypoints [rad]), ``min_step_s`` and
    ``smoothing_knots``. The knots are the waypoints: ``t`` [s], ``p``, ``pdot``, ``pacc``,
    ``beta1``, ``q`` (exact inverse kinematics), ``qdot``, ``qddot`` (chain rule),
    ``q_jacobian`` ((3.18) integrated), ``sigma`` (path parameter, in the phase of the step
    ending there) and ``phase`` (:data:`PHASE_CODES`).
    """
    bed, model = context.bed, context.model
    spec = context.spec(task, patient, limits)
    what = (f"{task.kind} by {math.degrees(task.angle):.1f} deg (thesis strategy)"
            if task.kind in ("turn", "recenter+turn", "supine")
            else f"{task.kind} (thesis strategy)")
    try:
        sheet = model.reference_sheet(spec.p_start, patient, limits)
    except WorkspaceError as exc:
        raise PlanInfeasible(what, [f"workspace_{exc.arm}"]) from None
    context.rest.check_start(spec, patient, limits if spec.alpha_min == limits.alpha_min
                         else limits.replace(alpha_min=spec.alpha_min), sheet)
    mask = np.asarray(spec.goal_mask).astype(bool)
    phi_goal = spec.p_goal[2] if mask[2] else spec.p_start[2]
    alpha_hold, failing = hold_alpha(model, patient, limits, spec.p_start[2], phi_goal,
                                     alpha_lo=spec.alpha_min)
    if alpha_hold is None:
        raise PlanInfeasible(what, [failing])
    context.progress(f"thesis strategy: alpha held at {math.degrees(alpha_hold):.2f} deg")

    # ---- stepping (3.17), exact IK and the Jacobian steps (3.18)
    t0 = time.perf_counter()
    plist = phases(spec, alpha_hold)
    poses, sig_to, step_phase_of = [np.asarray(spec.p_start, float).copy()], [], []
    for i, ph in enumerate(plist):
        ps, ss = step_phase(ph, patient, bed, limits)
        poses += ps
        sig_to += ss
        step_phase_of += [i] * len(ps)
    P = np.array(poses)
    n_steps = len(P) - 1
    sig_to, step_phase_of = np.array(sig_to), np.array(step_phase_of, int)
    first_of_phase = np.concatenate([[True], step_phase_of[1:] != step_phase_of[:-1]])
    sig_from = np.where(first_of_phase, 0.0, np.concatenate([[0.0], sig_to[:-1]]))
    try:
        Q = np.array([model.inverse_kinematics(p, sheet, patient, limits) for p in P])
    except WorkspaceError as exc:
        raise PlanInfeasible(what, [f"workspace_{exc.arm}"]) from None
    Js = np.array([model.jacobian_q_p(p, sheet, patient) for p in P])
    Q_jac = jacobian_steps(Js, P, Q[0])
    stepping_s = time.perf_counter() - t0
    drift = float(np.max(np.abs(Q_jac - Q)))
    context.progress(f"thesis strategy: {n_steps} steps in {len(plist)} phases, "
                     f"Jacobian drift {drift:.2e} rad")

    # ---- timing: one time law per phase, at least one control period per step
    laws, offsets, law_t = [], [], np.zeros(n_steps + 1)
    dp, dq = np.diff(P, axis=0), np.diff(Q, axis=0)
    bound = step_bounds(dp, dq, limits, rate_hz)
    for i, ph in enumerate(plist):
        grid = np.linspace(0.0, 1.0, DERIVATIVE_GRID)
        d1 = np.array([ph.derivatives(s, patient, bed, limits)[0] for s in grid])
        Jg = np.array([model.jacobian_q_p(ph.at(s, patient, bed, limits), sheet, patient)
                       for s in grid])
        law = phase_time_law(d1, np.einsum("kij,kj->ki", Jg, d1), limits)
        ks = np.nonzero(step_phase_of == i)[0]
        for _ in range(3):  # slow the whole phase down if a step breaks its bound
            tk = law.time_at(np.concatenate([[0.0], sig_to[ks]]))
            r = float(np.max(bound[ks] / np.maximum(np.diff(tk), 1e-300)))
            if r <= 1.0 + 1e-9:
                break
            law = law.slowed(r * (1 + 1e-6))
        t_first = law_t[ks[0]]
        law_t[ks + 1] = t_first + tk[1:]
        laws.append(law)
        offsets.append(t_first)

    def law_state(tt, k):
        """``(sigma, sigma_dot, sigma_ddot)`` at plan times ``tt`` of steps ``k``."""
        tt, k = np.atleast_1d(np.asarray(tt, float)), np.broadcast_to(k, np.shape(tt))
        out = np.zeros((3, tt.size))
        for i, law in enumerate(laws):
            sel = step_phase_of[k] == i
            if np.any(sel):
                out[:, sel] = np.array(law.state(tt[sel] - offsets[i]))
        return out

    # ---- states at the ruckig knots: the waypoints and the substeps between them
    switch_t = np.concatenate([offsets[i] + np.cumsum(law.durations)[:-1]
                               for i, law in enumerate(laws)])
    sub_t = substep_times(law_t, switch_t, rate_hz)
    sub_step = np.clip(np.searchsorted(law_t, sub_t[:-1], side="right") - 1, 0, n_steps - 1)
    k_of = np.clip(np.searchsorted(law_t, sub_t, side="left") - 1, 0, n_steps - 1)  # the
    # step knot j lies inside or (at a waypoint) ends
    Ps, Pds, Pas = np.zeros((len(sub_t), 4)), np.zeros((len(sub_t), 4)), np.zeros((len(sub_t), 4))
    for j, (tj, k) in enumerate(zip(sub_t, k_of)):
        ph = plist[step_phase_of[k]]
        s, sd, sdd = law_state(tj, k)[:, 0]
        if j == 0:
            s = 0.0
        wp = np.nonzero(law_t == tj)[0]
        d1, d2 = ph.derivatives(s, patient, bed, limits)
        Ps[j] = P[wp[-1]] if wp.size else ph.at(s, patient, bed, limits)
        Pds[j], Pas[j] = d1 * sd, d2 * sd ** 2 + d1 * sdd
    Pds[[0, -1]] = 0.0
    Pas[[0, -1]] = 0.0
    try:
        Qs, _, Bs, Qds, Qas = _joint_states(context, Ps, Pds, Pas, sheet, patient, limits)
    except WorkspaceError as exc:
        raise PlanInfeasible(what, [f"workspace_{exc.arm}"]) from None
    wp_idx = np.searchsorted(sub_t, law_t)

    # ---- smoothing, planned pose and check
    timings = {"stepping_s": stepping_s}
    t1 = time.perf_counter()
    context.progress(f"smoothing the joint profiles (ruckig, {len(sub_t)} knots)")
    profile = smooth(sub_t, Qs, Qds, Qas, limits)
    t, q, qd, qa = profile.sample(rate_hz)
    p_plan = planned_pose(profile, t, sub_t, sub_step, law_state, P, sig_from, sig_to)
    timings["smooth_s"] = time.perf_counter() - t1
    t1 = time.perf_counter()
    context.progress(f"checking: replaying {len(t)} samples through the forward model")
    skip = () if spec.alpha_min == limits.alpha_min else ("alpha_min",)
    report = check_samples(model, patient, limits, sheet, t, q, qd, qa, p_plan,
                           context.forward, context.stage, task_rows_skip=skip)
    timings["check_s"] = time.perf_counter() - t1

    codes = np.array([PHASE_CODES[plist[i].name]
                      for i in np.concatenate([[0], step_phase_of])], float)
    knots = {"t": law_t, "p": P, "pdot": Pds[wp_idx], "pacc": Pas[wp_idx], "beta1": Bs[wp_idx],
             "q": Q, "qdot": Qds[wp_idx], "qddot": Qas[wp_idx], "q_jacobian": Q_jac,
             "sigma": np.concatenate([[0.0], sig_to]), "phase": codes}
    doc = build_document(task, patient, bed, limits, "thesis", sheet, knots,
                         (t, p_plan, q, qd, qa), report, solve_time_s=stepping_s,
                         iterations=n_steps)
    s = doc["summary"]
    s["attempts"] = 1
    s["alpha_hold_deg"] = math.degrees(alpha_hold)
    s["steps"] = n_steps
    s["phases"] = [ph.name for ph in plist]
    s["jacobian_drift_rad"] = drift
    s["min_step_s"] = float(np.min(np.diff(law_t)))
    s["smoothing_knots"] = int(len(sub_t))
    return PlanResult(doc, report, None, 1, timings)


class ThesisStrategy:
    """The thesis's sequential strategy (:func:`plan_thesis`), registered as ``thesis``;
    it has no objective, so ``weights`` are ignored."""

    name = "thesis"

    def plan(self, context: PlanContext, task: Task, patient: Patient, limits: Limits,
             rate_hz: float, weights: Weights | None = None) -> PlanResult:
        return plan_thesis(context, task, patient, limits, rate_hz)
