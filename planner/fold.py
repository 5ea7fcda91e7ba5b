"""The fold of the quasi-static equilibrium as a row of the NLP: a ceiling on alpha over phi.

Where ``det(dq/dp)`` vanishes (:func:`planner.guess.fold_sign`; at a large inclination and
a large alpha: about alpha 52 deg at phi 80 deg, 72 deg at phi 70 deg for the default
patient) a commanded motion snaps the body from one hang to another. A plan must stay on
the flat pose's side, which is the side of the smaller alphas (the alphas below the fold,
:func:`planner.guess.branch_alpha_max`). Without a row for it, the minimum-time NLP is free
to cross it wherever the no-slip rows leave alpha free (a large friction): then the request
was refused as infeasible although a valid plan exists (measured: the 80 deg turn of the
default patient at mu 0.35, refused with "largest 72.5 deg", while the plan for mu 0.2 is
valid for mu 0.35 as well).

The row, at every knot: ``alpha - c(phi) <= 0`` [rad], ``c`` the piecewise-linear
interpolation of its values ``v_i`` at the nodes :data:`FOLD_NODES` (every
:data:`FOLD_NODE_STEP` from -90 to 90 deg of phi), the values an NLP parameter. Each
``v_i`` is the fold's alpha at the node less :data:`FOLD_ROW_MARGIN`
(:func:`ceiling_values`); the fold's alpha falls with ``|phi|`` and flattens (convex), so
the chord between two nodes lies above the fold's own curve and eats into the margin
(measured between the nodes: still 2.1, 1.8 and 0.4 deg below the fold at the least for
the default, the small and the large patient of the envelope, the last where the fold
enters the alpha range near 65 deg and is steepest). Where no fold lies in the alpha
range the value is ``alpha_max`` next to a node with a fold (the fold lies above the range
there) and :data:`NO_FOLD` elsewhere (the row cannot bind). The fold is located at the
start's and the goal's centre (it moves by about 2.5 deg for 10 cm of ``y_c``, 0.5 deg for 5 cm of
``x_c``; the margin covers that). The replay check and the fold test of the solution's
knots (:func:`planner.strategies.optimal.crosses_fold`) stay as they were: this row steers
the solver, it does not replace them.
"""

from __future__ import annotations

import math

import casadi as ca
import numpy as np

from .params import Limits, Patient

FOLD_NODE_STEP = math.radians(2.5)
"""Spacing [rad] of the nodes of the alpha ceiling."""
FOLD_NODES = np.arange(-36, 37) * FOLD_NODE_STEP
"""The ceiling's nodes in phi [rad]: -90 to 90 deg."""
FOLD_ROW_MARGIN = math.radians(3.0)
"""How far below the fold [rad] the ceiling lies at its nodes, less the grid step: the
fold's alpha is located as the first alpha of a :data:`FOLD_GRID_STEP` grid beyond it."""
FOLD_GRID_STEP = math.radians(1.0)
"""Step [rad] of the alphas at which the fold is looked for."""
FOLD_COARSE = 4
"""Every how many grid alphas the coarse pass of :func:`fold_alphas` looks."""
NO_FOLD = 10.0
"""The ceiling [rad] where no fold lies in the alpha range: far above any alpha."""


def ceiling(phi, values):
    """The alpha ceiling [rad] at ``phi`` [rad]: ``sum_i v_i hat_i(phi)`` with the hat
    functions of :data:`FOLD_NODES` (linear interpolation, constant beyond the end
    nodes). ``phi`` a CasADi scalar (SX/MX) or a float; ``values`` (len(FOLD_NODES),)."""
    h = FOLD_NODE_STEP
    lo, hi = float(FOLD_NODES[0]), float(FOLD_NODES[-1])
    x = ca.fmin(ca.fmax(phi, lo), hi)
    total = 0
    for i, node in enumerate(FOLD_NODES):
        total = total + values[i] * ca.fmax(0.0, 1.0 - ca.fabs(x - float(node)) / h)
    return total


def ceiling_function() -> ca.Function:
    """``fold_ceiling(phi, alpha, v) -> alpha - c(phi)`` [rad] (SX, one knot): the row."""
    phi, alpha = ca.SX.sym("phi"), ca.SX.sym("alpha")
    v = ca.SX.sym("fold", len(FOLD_NODES))
    return ca.Function("fold_ceiling", [phi, alpha, v], [alpha - ceiling(phi, v)])


def inactive_values() -> np.ndarray:
    """Ceiling values that never bind (:data:`NO_FOLD` everywhere)."""
    return np.full(len(FOLD_NODES), NO_FOLD)


def fold_alphas(model, patient: Patient, limits: Limits, centres, phis,
                coarse: int | None = None) -> np.ndarray:
    """At each inclination of ``phis`` [rad] (n,) and each centre of ``centres`` (a
    sequence of ``(x_c, y_c)`` [m]): the first alpha [rad] of the grid from ``alpha_min``
    up (step :data:`FOLD_GRID_STEP`) on the other side of the fold than the flat pose
    ``(x_c, y_c, 0, alpha_max)`` (:func:`planner.guess.fold_sign`, that pose's reference
    sheet), ``alpha_max`` where the whole range is on the flat side, (len(centres), n):
    :func:`planner.guess.branch_alpha_max` without its margin (on a coarser grid).

    The grid is searched coarse to fine: every ``coarse``-th alpha (default
    :data:`FOLD_COARSE`) and the last first, then the alphas between the first coarse one on
    the other side and the coarse one before it (the fold crosses each inclination's alphas
    once, so this is the full grid's answer at a third of its statics solves; ``coarse=1``:
    the full grid). Each pass is one solve of the statics for every point (``beta1`` does not
    depend on the centre) and one evaluation of ``dq/dp`` per centre."""
    from .guess import fold_sign

    step = FOLD_COARSE if coarse is None else int(coarse)
    phis = np.atleast_1d(np.asarray(phis, float))
    centres = [(float(c[0]), float(c[1])) for c in centres]
    out = np.full((len(centres), phis.size), float(limits.alpha_max))
    if phis.size == 0:
        return out
    alphas = np.arange(limits.alpha_min, limits.alpha_max + 1e-12, FOLD_GRID_STEP)
    pv = patient.vector()
    signs = []
    for x, y in centres:
        flat = np.array([x, y, 0.0, limits.alpha_max])
        sheet = model.reference_sheet(flat, pv)
        signs.append((fold_sign(model, flat, patient, sheet)[0], np.asarray(sheet, float)))

    def other_side(i_phi, i_alpha):
        """Whether each point ``(phis[i_phi], alphas[i_alpha])`` lies on the other side of
        the fold than the flat pose, per centre: (len(centres), len(i_phi))."""
        ph, al = phis[i_phi], alphas[i_alpha]
        n = ph.size
        if n == 0:
            return np.zeros((len(centres), 0), bool)
        beta = np.asarray(model.solve_beta1(ph, al, pv), float).ravel()
        jac = model._mapped(model.jac_q_p, n)
        pats = np.tile(pv[:, None], (1, n))
        rows = []
        for (x, y), (sign, sheet) in zip(centres, signs):
            poses = np.vstack([np.full(n, x), np.full(n, y), ph, al])
            J = np.asarray(jac(poses, beta, np.tile(sheet[:, None], (1, n)), pats))
            rows.append(np.sign(np.linalg.det(J.reshape(4, n, 4).transpose(1, 0, 2))) != sign)
        return np.array(rows)

    coarse_idx = np.unique(np.r_[np.arange(0, alphas.size, max(step, 1)), alphas.size - 1])
    ii, jj = np.meshgrid(np.arange(phis.size), coarse_idx, indexing="ij")
    other = other_side(ii.ravel(), jj.ravel()).reshape(len(centres), phis.size,
                                                       coarse_idx.size)
    first = np.full((len(centres), phis.size), -1)      # index into alphas, -1: none
    below = np.full((len(centres), phis.size), -1)      # the coarse index before it
    for k in range(len(centres)):
        for i in range(phis.size):
            hit = np.flatnonzero(other[k, i])
            if hit.size:
                first[k, i] = coarse_idx[hit[0]]
                below[k, i] = coarse_idx[hit[0] - 1] if hit[0] > 0 else first[k, i]
    pts = sorted({(i, a) for k in range(len(centres)) for i in range(phis.size)
                  for a in range(below[k, i] + 1, first[k, i])})
    if pts:
        idx = np.array(pts)
        fine = other_side(idx[:, 0], idx[:, 1])
        for k in range(len(centres)):
            for (i, a), hit in zip(pts, fine[k]):      # ascending alpha per inclination
                if hit and below[k, i] < a < first[k, i]:
                    first[k, i] = a
    found = first >= 0
    out[found] = alphas[first[found]]
    return out


def ceiling_values(model, patient: Patient, limits: Limits, poses,
                   margin: float = FOLD_ROW_MARGIN) -> np.ndarray:
    """The ceiling's node values [rad] for a motion between ``poses`` (a sequence of
    ``(x_c, y_c, phi, alpha)``, e.g. its start and goal): at each node whose phi lies
    within two node steps of the motion's phi range, the smallest fold alpha
    (:func:`fold_alphas`) over the poses' centres, less ``margin``; ``alpha_max`` at a
    node without a fold in ``[alpha_min, alpha_max]`` next to one with a fold;
    :data:`NO_FOLD` at the others."""
    return ceiling_and_folds(model, patient, limits, poses, margin)[0]


def ceiling_and_folds(model, patient: Patient, limits: Limits, poses,
                      margin: float = FOLD_ROW_MARGIN) -> tuple[np.ndarray, dict]:
    """:func:`ceiling_values` and the fold alphas it was made from: ``{(x_c, y_c): (n,)}``
    per centre of ``poses``, :func:`fold_alphas` at every node (``inf`` at a node not
    computed, far from the motion), from the same one solve of the statics."""
    poses = np.atleast_2d(np.asarray(poses, float))
    phi_lo = min(0.0, float(poses[:, 2].min())) - 2 * FOLD_NODE_STEP
    phi_hi = max(0.0, float(poses[:, 2].max())) + 2 * FOLD_NODE_STEP
    n = len(FOLD_NODES)
    near = (FOLD_NODES >= phi_lo - FOLD_NODE_STEP - 1e-12) & \
        (FOLD_NODES <= phi_hi + FOLD_NODE_STEP + 1e-12)
    fold = np.full(n, np.inf)
    centres = sorted({(float(p[0]), float(p[1])) for p in poses})
    table = fold_alphas(model, patient, limits, centres, FOLD_NODES[near])
    per_centre = {}
    for c, row in zip(centres, table):
        per_centre[c] = np.full(n, np.inf)
        per_centre[c][near] = row
    a = table.min(axis=0)
    fold[near] = np.where(a < limits.alpha_max, a, np.inf)   # inf: no fold inside the range
    values = inactive_values()
    for i in range(n):
        if not phi_lo <= FOLD_NODES[i] <= phi_hi:
            continue
        if np.isfinite(fold[i]):
            values[i] = float(fold[i]) - margin
        elif np.isfinite(fold[max(0, i - 1):i + 2]).any():
            values[i] = float(limits.alpha_max)     # the fold lies above the range here
    return values, per_centre
