"""Quasi-static equilibrium of the airborne body on the sheet (thesis 2.A–2.C).

Conventions (docs/model.md): ``beta_i`` is the world direction of free segment i, from
the body towards its roller (segment 1 up-left, segment 2 up-right); the angle between
the segments is ``alpha = beta1 - beta2`` (2.15). The outward normal of the body is
``n1 = beta1 + pi/2`` at the contact extremity B1 and ``n2 = beta2 - pi/2`` at B2; the
sheet wraps the body from B1 to B2 through the angle ``pi - alpha``.

Given ``(phi, alpha)`` the moment balance (2.21) fixes ``beta1``; here it is kept as an
implicit equation ``moment_residual(phi, alpha, beta1) = 0`` so the NLP can carry ``beta1``
as a variable and numerical code can solve it (:mod:`planner.model.functions`).
All functions return CasADi expressions; ``patient`` is the vector
``(a, b, mass, mu, ox, oy)`` of :meth:`planner.params.Patient.vector`.
"""

from __future__ import annotations

import casadi as ca
import numpy as np

from ..params import GRAVITY
from .ellipse import eccentric_angle_of_normal, point_body, rotation, support


def unpack_patient(patient):
    """``(a, b, mass, mu, offset)`` from the patient vector; ``offset`` is 2x1 (body frame)."""
    return patient[0], patient[1], patient[2], patient[3], ca.vertcat(patient[4], patient[5])


def segment_direction(beta):
    """Unit vector ``(cos beta, sin beta)`` of a free segment, 2x1."""
    return ca.vertcat(ca.cos(beta), ca.sin(beta))


def cross2(u, v):
    """z-component of the planar cross product ``u x v``."""
    return u[0] * v[1] - u[1] * v[0]


def contact_angles(phi, alpha, beta1, patient):
    """Eccentric angles ``(psi1, psi2)`` of the contact extremities B1, B2 [rad].

    Branch-free normal-angle form: ``psi_i = atan2(b sin nu_i', a cos nu_i')`` with body
    normal angles ``nu_1' = beta1 + pi/2 - phi`` and ``nu_2' = beta1 - alpha - pi/2 - phi``.
    """
    a, b, _, _, _ = unpack_patient(patient)
    beta2 = beta1 - alpha
    psi1 = eccentric_angle_of_normal(a, b, beta1 + np.pi / 2 - phi)
    psi2 = eccentric_angle_of_normal(a, b, beta2 - np.pi / 2 - phi)
    return psi1, psi2


def tensions(alpha, beta1, mass, g=GRAVITY):
    """Sheet tensions from the force balance (2.1)–(2.4) [N]:
    ``T1 = m g cos(beta2) / sin(alpha)``, ``T2 = -m g cos(beta1) / sin(alpha)``."""
    beta2 = beta1 - alpha
    s = ca.sin(alpha)
    return mass * g * ca.cos(beta2) / s, -mass * g * ca.cos(beta1) / s


def moment_residual(phi, alpha, beta1, patient):
    """Moment balance about the centre of mass, scaled by ``sin(alpha) / (m g)`` [m].

    ``cos(beta2) (B1 - G) x u1 - cos(beta1) (B2 - G) x u2 = 0``: the lines of the two
    tensions meet on the vertical through G (2.21). With G at the ellipse centre this is
    ``T1 h1 = T2 h2`` with ``h_i`` the support distances of the tangent lines. Zero at the
    equilibrium ``beta1`` for the given ``(phi, alpha)``; it is negative as
    ``beta1 -> pi/2`` (T2 -> 0) and positive as ``beta1 -> pi/2 + alpha`` (T1 -> 0), with
    exactly one root between (checked over the whole domain in the tests).
    """
    a, b, _, _, offset = unpack_patient(patient)
    beta2 = beta1 - alpha
    psi1, psi2 = contact_angles(phi, alpha, beta1, patient)
    rot = rotation(phi)
    r1 = ca.mtimes(rot, point_body(a, b, psi1) - offset)
    r2 = ca.mtimes(rot, point_body(a, b, psi2) - offset)
    return (ca.cos(beta2) * cross2(r1, segment_direction(beta1))
            - ca.cos(beta1) * cross2(r2, segment_direction(beta2)))


def log_tension_ratio(alpha, beta1):
    """``ln(T1 / T2) = ln(cos beta2) - ln(-cos beta1)`` [-] (mass-free)."""
    beta2 = beta1 - alpha
    return ca.log(ca.cos(beta2)) - ca.log(-ca.cos(beta1))


def wrap_angle_of_contact(alpha):
    """Wrap angle of the sheet on the body, ``integral ds / r = pi - alpha`` (2.10) [rad]."""
    return np.pi - alpha


def friction_needed(alpha, log_ratio):
    """``|ln(T1/T2)| / (pi - alpha)`` [-]: the least friction coefficient that holds a state
    of tension ratio ``log_ratio`` and sheet angle ``alpha`` [rad] without slip ((2.44) with
    equality, two-sided). Floats and NumPy arrays alike."""
    return abs(log_ratio) / wrap_angle_of_contact(alpha)


def no_slip_inequalities(alpha, beta1, mu_eff):
    """The two-sided capstan condition as two smooth inequalities ``<= 0`` (model notes):

    ``+ln(T1/T2) - mu_eff (pi - alpha) <= 0`` and ``-ln(T1/T2) - mu_eff (pi - alpha) <= 0``,
    with ``mu_eff = mu / FoS``. The thesis's (2.44) is the second one alone (it assumes
    ``T2 >= T1``); its left side is ``2 ln(T2/T1)`` and its right side ``2 mu (pi - alpha)``.
    """
    lr = log_tension_ratio(alpha, beta1)
    wrap = mu_eff * wrap_angle_of_contact(alpha)
    return ca.vertcat(lr - wrap, -lr - wrap)


def no_slip_margin_of(alpha, log_ratio, mu_eff):
    """Two-sided no-slip margin from the tension ratio, ``g = mu_eff (pi - alpha) -
    |ln(T1/T2)|`` [-] (model notes; thesis (2.44) two-sided); slip when ``g < 0``.

    The one definition of the margin: CasADi expressions or NumPy arrays alike. ``mu_eff``
    is ``mu / FoS`` for the margin with the factor of safety, ``mu`` without it."""
    return mu_eff * wrap_angle_of_contact(alpha) - abs(log_ratio)


def no_slip_margin(alpha, beta1, mu_eff):
    """:func:`no_slip_margin_of` at the equilibrium ``beta1`` [-]; slip when < 0."""
    return no_slip_margin_of(alpha, log_tension_ratio(alpha, beta1), mu_eff)


def closed_form_candidates(phi, alpha, a, b):
    """The thesis's closed form (2.23)–(2.34): both roots ``(x, y) = (tan psi1', tan psi2')``.

    ``M = a tan(alpha) / b`` (2.25), ``K = a^2 / b^2`` (2.26),
    ``L = 2 (a/b) cot(phi) / (1 - (a/b)^2 cot^2 phi)`` (2.29),
    ``A x^2 + B x + C = 0`` with ``A = L + M``, ``B = 2 - L M (1 + 1/K)``, ``C = -L - M/K``
    (2.30)–(2.33), and ``y = (x - M/K) / (1 + M x)`` (2.34). Returns ``(x_plus, y_plus,
    x_minus, y_minus)``; the sign ambiguity of (2.30) (and the pi-ambiguity of
    ``psi = atan(x)``) is resolved by keeping the candidate whose ``beta1`` lies in the
    bracket ``(pi/2, pi/2 + alpha)`` (tests/planner/model/test_statics.py compares it with
    the branch-free form). Undefined at
    ``phi = 0``, ``alpha = pi/2`` and where ``(a/b) cot(phi) = 1``.
    """
    k = a / b
    K = k ** 2
    M = k * ca.tan(alpha)
    cot = ca.cos(phi) / ca.sin(phi)
    L = 2 * k * cot / (1 - (k * cot) ** 2)
    A = L + M
    B = 2 - L * M * (1 + 1 / K)
    C = -L - M / K
    root = ca.sqrt(B ** 2 - 4 * A * C)
    xp = (-B + root) / (2 * A)
    xm = (-B - root) / (2 * A)
    yp = (xp - M / K) / (1 + M * xp)
    ym = (xm - M / K) / (1 + M * xm)
    return xp, yp, xm, ym


def frictionless_inclinations(d, a, b):
    """Frictionless equilibria with vertical segments ``d`` apart (2.46) [rad]:
    ``cos phi = +-(1/2) sqrt((d^2 - 4 b^2) / (a^2 - b^2))``, for ``2b < d < 2a``.

    Returns the two inclinations in [0, pi) (numbers, NumPy), or an empty tuple outside
    that range, where only the horizontal and vertical positions are equilibria.
    """
    if not (2 * b < d < 2 * a):
        return ()
    c = 0.5 * np.sqrt((d ** 2 - 4 * b ** 2) / (a ** 2 - b ** 2))
    return (float(np.arccos(c)), float(np.arccos(-c)))


def vertical_tangent_gap(phi, a, b):
    """Horizontal distance between the two vertical tangents of the inclined ellipse [m]:
    ``h(pi - phi) + h(-phi)`` (supports along world -x and +x)."""
    return support(a, b, np.pi - phi) + support(a, b, -phi)
