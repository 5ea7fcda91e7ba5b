"""What the executor evaluates of the model each tick, as one ``casadi.Function``.

From the measured ``(x_c, y_c, phi)`` and the arm encoders it gives, in one call:
the exact alpha estimate (:func:`planner.model.kinematics.exact_alpha_estimate`), the
equilibrium ``beta1`` (Newton steps on the moment balance from the last tick's value), the
Jacobian ``dq/dp`` (:func:`planner.model.trajectory.joint_motion`'s chain rule), and the
static rows of :func:`planner.constraints.stage_constraints` that the tick QP linearises
(no slip, torques, alpha range, clearance, edges) with their total derivative ``dg/dp``
(through ``beta1(p)``). No physics is written here: it is the planner's model and rows.
"""

from __future__ import annotations

import casadi as ca

from planner.constraints import LIMIT_FIELDS, stage_constraints
from planner.model import kinematics as kin
from planner.model import statics as st
from planner.model import trajectory as tr
from planner.params import Bed

QP_ROWS = ("no_slip_+", "no_slip_-", "arm_torque_1+", "arm_torque_1-", "arm_torque_2+",
           "arm_torque_2-", "roller_torque_1", "roller_torque_2", "alpha_min", "alpha_max",
           "clearance", "edge_left", "edge_right")
"""Stage rows the tick QP keeps, linearised about the measured state."""
BETA_NEWTON_STEPS = 3


def build_tick_function(bed: Bed) -> tuple[ca.Function, list[str]]:
    """``tick(meas[3], q[4], beta_guess, pat[6], mu_eff, sheet[2], lim) ->
    (alpha, beta1, J = dq/dp [4x4], g [k], G = dg/dp [k x 4], log_ratio, edges[2])`` (only
    the arm angles of ``q`` are used); ``log_ratio`` is ``ln(T1/T2)`` [-] for the no-slip
    margin (:func:`planner.model.statics.no_slip_margin_of`), ``edges`` the distances from
    the body to the left and right bed edges [m] (:func:`planner.model.trajectory.edge_distances`)."""
    meas = ca.SX.sym("meas", 3)
    qm = ca.SX.sym("q", 4)
    theta = qm[0:2]
    bguess = ca.SX.sym("beta_guess")
    pat = ca.SX.sym("pat", 6)
    mu_eff = ca.SX.sym("mu_eff")
    sheet = ca.SX.sym("sheet", 2)
    lim = ca.SX.sym("lim", len(LIMIT_FIELDS) + 1)
    alpha = kin.exact_alpha_estimate(meas[0], meas[1], meas[2], theta[0], theta[1], pat, bed)
    b = ca.SX.sym("b")
    F = st.moment_residual(meas[2], alpha, b, pat)
    Fb = ca.jacobian(F, b)
    beta = bguess
    for _ in range(BETA_NEWTON_STEPS):
        beta = ca.substitute(b - F / Fb, b, beta)
    # rows and Jacobian as functions of (p, beta1); evaluated at the estimate
    p = ca.SX.sym("p", 4)
    b1 = ca.SX.sym("b1")
    zero = ca.DM.zeros(4)
    g, names, _ = stage_constraints(p, zero, zero, b1, pat, mu_eff, sheet, lim, bed)
    idx = [names.index(n) for n in QP_ROWS]
    gs = g[idx]
    Fp = st.moment_residual(p[2], p[3], b1, pat)
    dbeta = -ca.jacobian(Fp, p) / ca.jacobian(Fp, b1)
    G = ca.jacobian(gs, p) + ca.mtimes(ca.jacobian(gs, b1), dbeta)
    qv, _ = kin.joint_angles(p, b1, sheet, pat, bed)
    J = ca.jacobian(qv, p) + ca.mtimes(ca.jacobian(qv, b1), dbeta)
    lr = st.log_tension_ratio(p[3], b1)
    edges = tr.edge_distances(p, pat, bed)
    inner = ca.Function("inner", [p, b1, pat, mu_eff, sheet, lim], [J, gs, G, lr, edges])
    pe = ca.vertcat(meas[0], meas[1], meas[2], alpha)
    Jv, gv, Gv, lrv, ev = inner(pe, beta, pat, mu_eff, sheet, lim)
    fn = ca.Function("tick", [meas, qm, bguess, pat, mu_eff, sheet, lim],
                     [alpha, beta, Jv, gv, Gv, lrv, ev],
                     ["meas", "q", "beta_guess", "pat", "mu_eff", "sheet", "lim"],
                     ["alpha", "beta1", "J", "g", "G", "log_ratio", "edges"])
    return fn.expand(), list(QP_ROWS)


def cached_tick_function(bed: Bed) -> tuple[ca.Function, list[str]]:
    """:func:`build_tick_function`, read from the cache of an earlier process when it is
    there (:func:`planner.function_cache.cached_functions`, keyed also by this file)."""
    from planner.function_cache import cached_functions

    fn = cached_functions("tick", bed, lambda: {"tick": build_tick_function(bed)[0]},
                          sources=(__file__,), compiled=True)["tick"]
    return fn, list(QP_ROWS)
