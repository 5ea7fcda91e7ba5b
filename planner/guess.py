"""The NLP's initial guess, and the statically safe sheet angle it is built on.

A guess is a minimum-jerk interpolation ``s(tau) = 10 tau^3 - 15 tau^4 + 6 tau^5`` [-] from
the start pose to a guessed goal, over a duration from the comfort limits (the peak rate,
acceleration and jerk of that profile are ``1.875 d/T``, ``5.77 d/T^2`` and ``60 d/T^3``
for a distance ``d``). The safe alpha is the largest sheet angle whose no-slip margin with
the factor of safety, ``mu/FoS (pi - alpha) - |ln(T1/T2)|`` [-] (thesis 2.B, 2.C), is at
least a margin at the body's inclination.

The fold: ``q(p)`` (inverse kinematics with the statics' ``beta1``, the start's sheet) has
a Jacobian ``J = dq/dp`` whose determinant vanishes on a surface of poses (at a large
inclination and a large alpha: about alpha 52 deg at phi 80 deg, 72 deg at phi 70 deg for
the default patient). There the quasi-static equilibrium folds: for a commanded ``q`` the
body has two hangs nearby, and a motion across the surface snaps from one to the other (the
replay's forward model loses the plan, the body's rates ``J^-1 qdot`` blow up). A plan
must stay on one side, the side of the flat pose (:func:`fold_sign`); the guess and a
supine's start are kept :data:`FOLD_ALPHA_MARGIN` below the fold
(:func:`branch_alpha_max`).
"""

from __future__ import annotations

import math

import numpy as np

from .model.functions import mapped
from .params import Limits, Patient
from .tasks import TaskSpec

SAFE_ALPHA_MARGIN = 0.02
"""No-slip margin with FoS [-] demanded of the alpha a turned patient is assumed held at."""
GUESS_ALPHA_MARGIN = 0.05
"""No-slip margin with FoS [-] of the alpha the guess ends at when the goal leaves it free."""
FOLD_ALPHA_MARGIN = math.radians(5.0)
"""How far below the fold [rad] (:func:`branch_alpha_max`) a supine's start and a guess's
free goal alpha are kept."""
FOLD_ALPHA_STEP = math.radians(0.5)
"""Grid step [rad] of the alphas :func:`branch_alpha_max` looks at."""


def fold_sign(model, p: np.ndarray, patient: Patient, sheet) -> np.ndarray:
    """``sign(det J)`` [-] of ``J = dq/dp`` at the poses ``p`` (n, 4), ``beta1`` from the
    statics, with the sheet state ``sheet`` (one (k,) state, or one per pose (n, k)): a
    motion whose sign changes crosses the fold (module docstring)."""
    p = np.atleast_2d(np.asarray(p, float))
    n = len(p)
    pv = patient.vector()
    beta = np.asarray(model.solve_beta1(p[:, 2], p[:, 3], pv), float).ravel()
    sh = np.asarray(sheet, float)
    sh = np.tile(sh[:, None], (1, n)) if sh.ndim == 1 else sh.T
    J = np.asarray(mapped(model.jac_q_p, n)(p.T, beta, sh, np.tile(pv[:, None], (1, n))))
    return np.sign(np.linalg.det(J.reshape(4, n, 4).transpose(1, 0, 2)))


def branch_alpha_max(model, p: np.ndarray, patient: Patient, limits: Limits,
                     margin: float = FOLD_ALPHA_MARGIN) -> float:
    """Largest alpha [rad] in [alpha_min, alpha_max] at the pose ``p`` (its x, y, phi)
    whose every alpha down to alpha_min lies on the flat pose's side of the fold
    (:func:`fold_sign` against the pose ``phi = 0``, ``alpha = alpha_max``, all with that
    pose's reference sheet: where the fold lies does not depend on the sheet state, to the
    0.5 deg of the grid, measured for the three envelope patients at 70 and 80 deg),
    ``margin`` [rad] below the first alpha on the other side; alpha_max if the whole range
    is on that side, alpha_min if none of it is."""
    p = np.asarray(p, float)
    pv = patient.vector()
    alphas = np.arange(limits.alpha_min, limits.alpha_max + 1e-12, FOLD_ALPHA_STEP)
    poses = np.column_stack([np.full_like(alphas, p[0]), np.full_like(alphas, p[1]),
                             np.full_like(alphas, p[2]), alphas])
    flat = np.array([p[0], p[1], 0.0, limits.alpha_max])
    sheet = model.reference_sheet(flat, pv)
    sign = fold_sign(model, flat, patient, sheet)[0]
    other = np.nonzero(fold_sign(model, poses, patient, sheet) != sign)[0]
    if not other.size:
        return float(limits.alpha_max)
    return float(max(limits.alpha_min, alphas[other[0]] - margin))


def safe_alpha(model, phi: float, patient: Patient, limits: Limits,
               margin: float = SAFE_ALPHA_MARGIN) -> float:
    """Largest alpha [rad] in [alpha_min, alpha_max] (151 candidates) whose no-slip margin
    with FoS at inclination ``phi`` [rad] is at least ``margin`` [-]; alpha_min if none is.
    ``model`` is a :class:`planner.model.functions.BedModel`."""
    alphas = np.linspace(limits.alpha_max, limits.alpha_min, 151)
    g = model.statics(np.full_like(alphas, phi), alphas, patient,
                      mu_eff=patient.mu / limits.factor_of_safety).margin
    ok = np.nonzero(g >= margin)[0]
    return float(alphas[ok[0]]) if ok.size else float(limits.alpha_min)


def safe_alpha_path(model, phi: np.ndarray, patient: Patient, limits: Limits,
                    margin: float = SAFE_ALPHA_MARGIN) -> np.ndarray:
    """:func:`safe_alpha` at each inclination of ``phi`` [rad] (vectorised, 76 candidate
    alphas) [rad]."""
    alphas = np.linspace(limits.alpha_max, limits.alpha_min, 76)
    P, A = np.meshgrid(phi, alphas, indexing="ij")
    g = model.statics(P, A, patient, mu_eff=patient.mu / limits.factor_of_safety).margin
    ok = g >= margin
    first = np.where(ok.any(axis=1), ok.argmax(axis=1), len(alphas) - 1)
    return alphas[first]


def initial_guess(model, nlp, spec: TaskSpec, patient: Patient, limits: Limits,
                  stretch: float = 1.0, safe_path: bool = False) -> np.ndarray:
    """The NLP's initial guess ``w0`` (packed by ``nlp.pack``) for ``spec``.

    Poses ``p(tau) = p_start + s(tau) (p_goal - p_start)`` on ``nlp.N + 1`` knots; free goal
    components keep the start's value except alpha, which ends at the statically safe alpha
    of the goal's phi (:data:`GUESS_ALPHA_MARGIN`, at least ``spec.alpha_min``) or below
    the fold (:func:`branch_alpha_max`), whichever is lower. Duration
    [s]::

        T = 1.1 stretch max(1.875 dphi / phi_rate, sqrt(5.77 dphi / phi_acc),
                            (60 dphi / phi_jerk)^(1/3), 1.875 dxy / com_speed,
                            sqrt(5.77 dxy / com_acc), 2 s)

    with ``dphi`` [rad] and ``dxy`` [m] the distances to go. With ``safe_path`` alpha
    follows the statically safe alpha of each phi (:func:`safe_alpha_path`) instead, so the
    guess itself respects no-slip. Rates and accelerations by finite differences (zero at
    the ends), ``beta1`` from the statics, jerk ``U`` from the accelerations' differences.
    """
    N = nlp.N
    m = spec.goal_mask.astype(bool)
    d, T = _guess_distance(model, spec, patient, limits, stretch)
    tau = np.linspace(0.0, 1.0, N + 1)
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    X = np.zeros((N + 1, 12))
    X[:, 0:4] = spec.p_start + np.outer(s, d)
    if safe_path:      # the no-slip-safe alpha of each phi (not computed when unused)
        safe = np.maximum(safe_alpha_path(model, X[:, 2], patient, limits), spec.alpha_min)
        if not m[3]:
            X[:, 3] = np.minimum(safe, np.maximum(spec.p_start[3], safe[-1]))
            X[0, 3] = spec.p_start[3]
        else:
            X[:, 3] = np.minimum(X[:, 3], np.maximum(safe, spec.alpha_min))
            X[0, 3], X[-1, 3] = spec.p_start[3], spec.p_goal[3]
    return _pack_poses(model, nlp, X, tau * T, patient)


def _guess_distance(model, spec: TaskSpec, patient: Patient, limits: Limits,
                    stretch: float = 1.0) -> tuple[np.ndarray, float]:
    """What :func:`initial_guess` moves by, ``d = goal - p_start`` [m, m, rad, rad] (a free
    goal component 0 but alpha, which ends at the guessed goal alpha), and its duration
    ``T`` [s] (the formula of :func:`initial_guess`)."""
    goal = spec.p_start.copy()
    m = spec.goal_mask.astype(bool)
    goal[m] = spec.p_goal[m]
    d = goal - spec.p_start
    dphi, dxy = abs(d[2]), math.hypot(d[0], d[1])
    T = max(1.875 * dphi / limits.phi_rate, math.sqrt(5.77 * dphi / limits.phi_acc),
            (60 * dphi / limits.phi_jerk) ** (1 / 3), 1.875 * dxy / limits.com_speed,
            math.sqrt(5.77 * dxy / limits.com_acc), 2.0) * 1.1 * stretch
    if not m[3]:
        a_goal = min(safe_alpha(model, goal[2], patient, limits, margin=GUESS_ALPHA_MARGIN),
                     branch_alpha_max(model, goal, patient, limits))
        d[3] = max(a_goal, spec.alpha_min) - spec.p_start[3]
    return d, T


def _pack_poses(model, nlp, X: np.ndarray, t: np.ndarray, patient: Patient) -> np.ndarray:
    """``w0`` from the knot poses ``X[:, 0:4]`` at the knot times ``t`` [s] (uniform): rates
    and accelerations by finite differences (zero at the ends), ``beta1`` from the statics,
    jerk ``U`` from the accelerations' differences."""
    N = nlp.N
    T = float(t[-1])
    X[:, 4:8] = np.gradient(X[:, 0:4], t, axis=0)
    X[:, 8:12] = np.gradient(X[:, 4:8], t, axis=0)
    X[[0, -1], 4:12] = 0.0
    B = model.solve_beta1(X[:, 2], X[:, 3], patient)
    U = np.diff(X[:, 8:12], axis=0) / (T / N)
    return nlp.pack(X, U, B, T)


REMAINDER_MIN_DPHI = math.radians(1.0)
"""A component of the running plan's remainder that moves at least this much [rad] (phi)
is mapped onto the new start and goal by scaling; below, by shifting."""


def remainder_guess(model, nlp, spec: TaskSpec, patient: Patient, limits: Limits,
                    knots: dict) -> np.ndarray | None:
    """The NLP's initial guess ``w0`` for ``spec`` from the rest of a running plan: its
    knots ``knots`` (``t`` [s], ``p`` (n, 4) [m, m, rad, rad], a plan document's
    ``knots``) from the knot nearest the start pose (centre distance in cm plus phi in
    degrees) to their end, resampled onto ``nlp.N + 1`` uniform knots, then mapped onto
    the new start and goal: phi affinely (its shape kept, from ``p_start`` to the goal),
    each other component shifted by the start's offset fading out and the goal's offset
    fading in (``s(tau)`` of :func:`initial_guess`; a free goal component ends where
    :func:`initial_guess` ends it). The duration is the remainder's time-rescaled to the
    remaining angle, ``T_rest sqrt(dphi_new / dphi_rest)`` (the comfort acceleration
    bounds a turn: time grows with the square root of the angle), never below
    :func:`initial_guess`'s. Rates, accelerations, ``beta1`` and jerks as in
    :func:`initial_guess`. None when less than two knots of the plan remain or its phi
    does not move towards the new goal."""
    t_o = np.asarray(knots["t"], float)
    P = np.asarray(knots["p"], float)
    ps = spec.p_start
    dist = np.hypot(P[:, 0] - ps[0], P[:, 1] - ps[1]) / 0.01 + np.abs(P[:, 2] - ps[2]) / \
        math.radians(1.0)
    k0 = int(np.argmin(dist))
    if len(P) - k0 < 3:
        return None
    d, T_min = _guess_distance(model, spec, patient, limits)
    goal = ps + d
    rest = P[k0:]
    dphi_rest = rest[-1, 2] - rest[0, 2]
    if abs(d[2]) >= REMAINDER_MIN_DPHI and (abs(dphi_rest) < REMAINDER_MIN_DPHI
                                           or np.sign(dphi_rest) != np.sign(d[2])):
        return None
    N = nlp.N
    tau = np.linspace(0.0, 1.0, N + 1)
    tau_o = (t_o[k0:] - t_o[k0]) / (t_o[-1] - t_o[k0])
    R = np.column_stack([np.interp(tau, tau_o, rest[:, i]) for i in range(4)])
    s = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    X = np.zeros((N + 1, 12))
    X[:, 0:4] = R + np.outer(1 - s, ps - R[0]) + np.outer(s, goal - R[-1])
    if abs(d[2]) >= REMAINDER_MIN_DPHI:
        X[:, 2] = ps[2] + (R[:, 2] - R[0, 2]) * (d[2] / dphi_rest)
    ratio = abs(d[2]) / abs(dphi_rest) if abs(dphi_rest) >= REMAINDER_MIN_DPHI else 1.0
    T = max(float(t_o[-1] - t_o[k0]) * math.sqrt(ratio), T_min)
    return _pack_poses(model, nlp, X, tau * T, patient)
