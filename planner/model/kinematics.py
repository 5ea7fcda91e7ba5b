"""Bed kinematics (thesis 2.D): from the body pose to the four actuators, and back to alpha.

Arm i pivots at ``M_i``; its roller centre is ``R_i = M_i + l_i (cos theta_i, sin theta_i)``;
``gamma_i`` is the roller's rotation relative to its arm, counter-clockwise positive like
every angle here (the thesis measures gamma_2 the other way: its (2.64), (2.66) read with
``gamma_2 -> -gamma_2``).

Free segment i leaves the body at ``B_i`` in direction ``u_i = (cos beta_i, sin beta_i)``
and is tangent to roller i at ``E_i``; the roller lies outside the segment's line, on the
side of the body's outward normal ``n_i``:

    R_i = B_i + r_i n_i + L_i u_i,       E_i = R_i - r_i n_i,       L_i = |B_i E_i|.

``theta_i`` is the line–circle intersection ``|R_i - M_i| = l_i`` (the thesis's (2.49)–(2.54)
with a general pivot), taking the far root so that the roller is above the body:
``L_i = -(P_i . u_i) + sqrt(disc_i)``, ``P_i = B_i + r_i n_i - M_i``,
``disc_i = l_i^2 - (P_i x u_i)^2``. No intersection (``disc_i < 0``) is outside the
workspace, reported by the numerical wrappers as :class:`~planner.errors.WorkspaceError`.

``gamma_i`` comes from the sheet-length balance (model notes): the sheet is inextensible,
so the material length ``l_side_i`` from roller i's attachment to the body's reference
point (eccentric angle -pi/2, arc length S = 0) is constant while nothing slips:

    l_side_1 = r1 (W + theta1 + gamma1 - beta1 + pi/2) + L1 - S(psi1)
    l_side_2 = r2 (W - theta2 - gamma2 + beta2 + pi/2) + L2 + S(psi2)

where ``W`` is the sheet wound on a roller at ``gamma = 0`` and the brackets are the angles
of sheet on each roller (roller 1 winds counter-clockwise, roller 2 clockwise). Slip by
``delta`` moves sheet from one side to the other: ``l_side_1 += delta``, ``l_side_2 -= delta``.
The time derivative of this balance is the velocity constraint (2.55)–(2.66)
(:func:`gamma_rates_from_velocity`, tested against each other).
"""

from __future__ import annotations

from typing import Any

import casadi as ca
import numpy as np

from ..params import Bed
from .ellipse import arc_length, point_world, support, wrap_angle
from .statics import contact_angles, cross2, segment_direction, unpack_patient


def workspace_min_discriminant(arm_length: float, margin: float) -> float:
    """Least line–circle discriminant for arm ``arm_length`` [m^2]: the sheet line must pass
    at most ``arm_length - margin`` from the pivot, ``disc >= l^2 - (l - margin)^2``. The
    one definition of the workspace limit, used by the NLP and by the numerical checks."""
    return arm_length ** 2 - (arm_length - margin) ** 2


def arm_angle(pivot, roller_centre):
    """Arm angle of ``R - M`` measured from +x, continuous for every direction but straight
    down: ``pi/2 + atan2(-d_x, d_y)`` (the branch cut points into the mattress) [rad]."""
    d = roller_centre - pivot
    return np.pi / 2 + ca.atan2(-d[0], d[1])


def side_geometry(p, beta1, patient, bed: Bed):
    """Per-side geometry of the sheet for pose ``p = (x_c, y_c, phi, alpha)`` and ``beta1``.

    Returns a dict of CasADi expressions: ``beta`` (beta1, beta2), ``n`` (outward normals),
    ``psi``, ``B`` (contact points, 2x1 each), ``disc`` (line–circle discriminants [m^2]),
    ``L`` (free lengths [m]), ``R`` (roller centres), ``E`` (tangent points on rollers),
    ``theta`` (arm angles [rad]).
    """
    xc, yc, phi, alpha = p[0], p[1], p[2], p[3]
    a, b, _, _, _ = unpack_patient(patient)
    centre = ca.vertcat(xc, yc)
    beta2 = beta1 - alpha
    psi1, psi2 = contact_angles(phi, alpha, beta1, patient)
    out: dict[str, Any] = {"beta": (beta1, beta2), "psi": (psi1, psi2), "n": [], "B": [], "disc": [],
           "L": [], "R": [], "E": [], "theta": []}
    pivots = (ca.DM(bed.pivot1), ca.DM(bed.pivot2))
    arms = (bed.arm1, bed.arm2)
    radii = (bed.roller1, bed.roller2)
    for i, (beta, normal_angle, psi) in enumerate(
            ((beta1, beta1 + np.pi / 2, psi1), (beta2, beta2 - np.pi / 2, psi2))):
        u = segment_direction(beta)
        n = segment_direction(normal_angle)
        B = point_world(centre, phi, a, b, psi)
        P = B + radii[i] * n - pivots[i]
        pu = ca.dot(P, u)
        disc = arms[i] ** 2 - cross2(P, u) ** 2
        # Clamp only guards the solver against NaN outside the workspace; inside it
        # (disc >= workspace_margin^2 > 1e-12) the clamp is inactive.
        L = -pu + ca.sqrt(ca.fmax(disc, 1e-12))
        R = B + radii[i] * n + L * u
        out["n"].append(n)
        out["B"].append(B)
        out["disc"].append(disc)
        out["L"].append(L)
        out["R"].append(R)
        out["E"].append(R - radii[i] * n)
        out["theta"].append(arm_angle(pivots[i], R))
    return out


def joint_angles(p, beta1, sheet, patient, bed: Bed):
    """Inverse kinematics ``q = (theta1, theta2, gamma1, gamma2)`` [rad] for pose ``p``,
    equilibrium ``beta1`` and sheet state ``sheet = (l_side_1, l_side_2)`` [m].

    Returns ``(q, geometry)`` with ``geometry`` from :func:`side_geometry`.
    """
    g = side_geometry(p, beta1, patient, bed)
    a, b, _, _, _ = unpack_patient(patient)
    beta1_, beta2 = g["beta"]
    psi1, psi2 = g["psi"]
    th1, th2 = g["theta"]
    L1, L2 = g["L"]
    W = bed.sheet_wrap
    gamma1 = (sheet[0] - L1 + arc_length(a, b, psi1)) / bed.roller1 - W - th1 + beta1_ - np.pi / 2
    gamma2 = W - th2 + beta2 + np.pi / 2 - (sheet[1] - L2 - arc_length(a, b, psi2)) / bed.roller2
    return ca.vertcat(th1, th2, gamma1, gamma2), g


def sheet_lengths(p, beta1, q, patient, bed: Bed):
    """The sheet state ``(l_side_1, l_side_2)`` [m] that puts the joints at ``q`` for pose
    ``p`` (the inverse of the gamma relation in :func:`joint_angles`)."""
    g = side_geometry(p, beta1, patient, bed)
    a, b, _, _, _ = unpack_patient(patient)
    beta1_, beta2 = g["beta"]
    psi1, psi2 = g["psi"]
    L1, L2 = g["L"]
    W = bed.sheet_wrap
    l1 = bed.roller1 * (W + q[0] + q[2] - beta1_ + np.pi / 2) + L1 - arc_length(a, b, psi1)
    l2 = bed.roller2 * (W - q[1] - q[3] + beta2 + np.pi / 2) + L2 + arc_length(a, b, psi2)
    return ca.vertcat(l1, l2)


def sheet_on_rollers(q, beta1, alpha, bed: Bed):
    """Angle of sheet wound on each roller [rad]: ``W + theta1 + gamma1 - beta1 + pi/2`` and
    ``W - theta2 - gamma2 + beta2 + pi/2``; must stay positive (the sheet's end)."""
    beta2 = beta1 - alpha
    W = bed.sheet_wrap
    return ca.vertcat(W + q[0] + q[2] - beta1 + np.pi / 2, W - q[1] - q[3] + beta2 + np.pi / 2)


def gamma_rates_from_velocity(p, pdot, beta1, theta_dot, patient, bed: Bed):
    """Roller rates from the velocity constraint (2.55)–(2.66) [rad/s].

    Inextensible, taut, non-slipping sheet: the body's material velocity at ``B_i`` and the
    roller's surface velocity at ``E_i`` have the same component along the segment (2.58):
    ``u_i . v_B = u_i . v_R + s_i r_i (theta_i' + gamma_i')`` with ``s_1 = +1``, ``s_2 = -1``,
    ``v_B = v_C + phi' k x (B_i - C)`` (2.59), ``v_R = l_i theta_i' (-sin theta_i, cos theta_i)``.
    For side 1 this is the thesis's (2.65) term by term; for side 2 it is (2.66) with
    ``gamma_2 -> -gamma_2``. ``beta1`` here must be the equilibrium value for ``p``.
    """
    g = side_geometry(p, beta1, patient, bed)
    vc = ca.vertcat(pdot[0], pdot[1])
    centre = ca.vertcat(p[0], p[1])
    rates = []
    arms = (bed.arm1, bed.arm2)
    radii = (bed.roller1, bed.roller2)
    for i, sign in enumerate((1.0, -1.0)):
        u = segment_direction(g["beta"][i])
        rel = g["B"][i] - centre
        vB = vc + pdot[2] * ca.vertcat(-rel[1], rel[0])
        th = g["theta"][i]
        vR = arms[i] * theta_dot[i] * ca.vertcat(-ca.sin(th), ca.cos(th))
        rates.append(sign * ca.dot(u, vB - vR) / radii[i] - theta_dot[i])
    return ca.vertcat(*rates)


def roller_tangent_residual(phi_meas, centre, roller_centre, radius, normal_angle, patient):
    """Residual of the exact common tangent of roller circle and ellipse [m]:
    ``n . (R - C) - h(n - phi) - r``, zero when the line with outward normal ``n`` touches
    the ellipse and passes at distance ``r`` from the roller centre on the normal's side.
    With ``r = 0`` this is the thesis's approximation (tangent through the roller centre)."""
    a, b, _, _, _ = unpack_patient(patient)
    n = segment_direction(normal_angle)
    return ca.dot(n, roller_centre - centre) - support(a, b, normal_angle - phi_meas) - radius


def _roller_centres(theta1, theta2, bed: Bed):
    """Roller centres from the encoders (3.1)–(3.3), with general pivots [m]."""
    return [ca.DM(pivot) + arm * ca.vertcat(ca.cos(th), ca.sin(th))
            for pivot, arm, th in ((bed.pivot1, bed.arm1, theta1), (bed.pivot2, bed.arm2, theta2))]


def thesis_segment_directions(xc, yc, phi, theta1, theta2, patient, bed: Bed):
    """``(beta1, beta2)`` by the thesis's approximation (3.1)–(3.15): the free segments
    taken as the tangents from the roller *centres* to the ellipse.

    Roller centres from the encoders, moved to the body frame by
    ``x' = (x - x_c) cos phi + (y - y_c) sin phi``, ``y' = -(x - x_c) sin phi + (y - y_c) cos phi``
    (the printed (3.4), (3.5) drop the rotation of the centre). The two tangent slopes from
    each centre are (3.10), (3.11). Of each pair the thesis keeps the one whose
    intersection passes its quadrant test (3.16); that test (and "A above C") does not hold
    for our sheet, whose segments spread upwards and whose lines cross *below* the body, so
    the choice here is by side, which is what (3.16) is for: the body lies to the right of
    segment 1 (pointing from the body to roller 1) and to the left of segment 2.
    """
    a, b, _, _, _ = unpack_patient(patient)
    centre = ca.vertcat(xc, yc)
    c, s = ca.cos(phi), ca.sin(phi)
    betas = []
    for i, R in enumerate(_roller_centres(theta1, theta2, bed)):
        d = R - centre
        xp = d[0] * c + d[1] * s
        yp = -d[0] * s + d[1] * c
        root = ca.sqrt(ca.fmax((xp * yp) ** 2 - (yp ** 2 - b ** 2) * (xp ** 2 - a ** 2), 0))
        chosen: Any = None
        for sign in (1.0, -1.0):
            m = (xp * yp + sign * root) / (xp ** 2 - a ** 2)          # (3.10), (3.11)
            ang = ca.atan(m)                                           # body-frame direction
            # orient the line from the body towards the roller
            along = ca.cos(ang) * xp + ca.sin(ang) * yp
            ang = ca.if_else(along < 0, ang + np.pi, ang)
            # side of the body (the centre, at the body-frame origin) relative to the line
            side = ca.cos(ang) * (-yp) - ca.sin(ang) * (-xp)             # u x (C - R)
            good = side < 0 if i == 0 else side > 0
            beta = ang + phi
            chosen = beta if chosen is None else ca.if_else(good, beta, chosen)
        betas.append(chosen)
    beta1 = np.pi / 2 + wrap_angle(betas[0] - np.pi / 2)   # in (-pi/2, 3pi/2)
    beta2 = wrap_angle(betas[1])
    return beta1, beta2


def thesis_alpha_estimate(xc, yc, phi, theta1, theta2, patient, bed: Bed):
    """The thesis's estimate of alpha (3.1)–(3.16) [rad]: the angle between the tangents
    from the roller centres, ``alpha = beta1 - beta2`` (3.8), (3.9); see
    :func:`thesis_segment_directions`. Biased by the roller radius."""
    beta1, beta2 = thesis_segment_directions(xc, yc, phi, theta1, theta2, patient, bed)
    return beta1 - beta2


EXACT_TANGENT_NEWTON_STEPS = 5
"""Newton steps from the thesis's approximation to the exact roller tangent (converges
quadratically; the approximation is within a few degrees for 3 cm rollers)."""


def exact_segment_directions(xc, yc, phi, theta1, theta2, patient, bed: Bed):
    """The directions ``(beta1, beta2)`` [rad] of the two free sheet segments from the
    measured ``(x_c, y_c, phi)`` and the arm encoders: the exact common tangent of each
    roller *circle* and the ellipse (geometry only: no moment balance).

    Starting from the thesis's directions, a fixed number of Newton steps solves
    :func:`roller_tangent_residual` ``= 0`` for each outward normal ``n_i`` (``n1 = beta1 +
    pi/2``, ``n2 = beta2 - pi/2``); unrolled, so the result is one differentiable CasADi
    expression.
    """
    centre = ca.vertcat(xc, yc)
    beta1, beta2 = thesis_segment_directions(xc, yc, phi, theta1, theta2, patient, bed)
    rollers = _roller_centres(theta1, theta2, bed)
    normals = [beta1 + np.pi / 2, beta2 - np.pi / 2]
    radii = (bed.roller1, bed.roller2)
    nsym = ca.SX.sym("n")
    out = []
    for i in range(2):
        n = normals[i]
        for _ in range(EXACT_TANGENT_NEWTON_STEPS):
            res = roller_tangent_residual(phi, centre, rollers[i], radii[i], n, patient)
            dres = ca.substitute(ca.jacobian(
                roller_tangent_residual(phi, centre, rollers[i], radii[i], nsym, patient), nsym),
                nsym, n)
            n = n - res / dres
        out.append(n)
    return out[0] - np.pi / 2, out[1] + np.pi / 2


def exact_alpha_estimate(xc, yc, phi, theta1, theta2, patient, bed: Bed):
    """Alpha from the measured ``(x_c, y_c, phi)`` and the arm encoders,
    ``beta1 - beta2`` of :func:`exact_segment_directions` [rad] (its Jacobian serves the
    executor's QP)."""
    beta1, beta2 = exact_segment_directions(xc, yc, phi, theta1, theta2, patient, bed)
    return beta1 - beta2


__all__ = ["arm_angle", "side_geometry", "joint_angles", "sheet_lengths", "sheet_on_rollers",
           "gamma_rates_from_velocity", "roller_tangent_residual", "thesis_alpha_estimate",
           "thesis_segment_directions", "exact_segment_directions", "exact_alpha_estimate",
           "wrap_angle"]
