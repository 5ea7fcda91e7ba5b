"""Forward model ``q -> p``: where the body hangs for given actuator angles (model notes).

Quasi-static: for joints ``q`` and sheet state ``sheet = (l_side_1, l_side_2)`` the body's
pose ``p`` and the equilibrium direction ``beta1`` satisfy the five equations

    ik(p, beta1, sheet) - q = 0        (4: inverse kinematics of planner.model.kinematics)
    moment(phi, alpha, beta1) = 0      (1: moment balance, planner.model.statics)

i.e. the inverse kinematics is inverted, not rewritten. If the true friction cannot hold
that pose, ``|ln(T1/T2)| > mu (pi - alpha)`` (no factor of safety), the sheet slips:
sheet moves from one side to the other by ``delta`` (``l_side_1 + delta``,
``l_side_2 - delta``: the total length is conserved) until the capstan relation holds with
equality, ``s ln(T1/T2) = mu (pi - alpha)`` with ``s`` the sign of the excess. The slip
``delta`` [m] is the distance the sheet slid over the skin: the harm the bed must prevent.

Solved by damped Newton from the previous pose (quasi-static stepping); Jacobians by AD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import SolverError
from ..params import Patient, check_finite_array
from . import kinematics as kin
from . import statics as st
from .functions import BedModel, _check_pose, _patient_vector
from .packed import PackedFunction

NEWTON_TOL = 1e-11
"""Residual tolerance (rad for joints, m for the moment balance, - for the capstan)."""
NEWTON_MAX_ITER = 60


@dataclass(frozen=True)
class ForwardResult:
    """Where the body hangs: pose ``p`` (x_c, y_c [m], phi, alpha [rad]), ``beta1`` [rad],
    the sheet state after any slip [m], the slip of this step ``slip`` [m] (signed, sheet
    moved to side 1 when positive), ``margin`` (true-mu no-slip margin [-], 0 while
    slipping) and the Newton ``iterations``."""

    p: np.ndarray
    beta1: float
    sheet: np.ndarray
    slip: float
    slipped: bool
    margin: float
    iterations: int


class ForwardModel:
    """Solves the quasi-static pose for given joints, with stick–slip, for one bed."""

    def __init__(self, model: BedModel):
        self.model = model
        bed = model.bed
        z = ca.SX.sym("z", 6)  # x_c, y_c, phi, alpha, beta1, delta
        q = ca.SX.sym("q", 4)
        sheet = ca.SX.sym("sheet", 2)
        pat = ca.SX.sym("pat", 6)
        sign = ca.SX.sym("sign")
        p, beta1, delta = z[0:4], z[4], z[5]
        shifted = sheet + ca.vertcat(delta, -delta)
        qv, _ = kin.joint_angles(p, beta1, shifted, pat, bed)
        moment = st.moment_residual(p[2], p[3], beta1, pat)
        stick = ca.vertcat(qv - q, moment)
        log_ratio = st.log_tension_ratio(p[3], beta1)
        capstan = sign * log_ratio - pat[3] * st.wrap_angle_of_contact(p[3])
        slip = ca.vertcat(stick, capstan)
        zs = z[0:5]
        margin = st.no_slip_margin(p[3], beta1, pat[3])
        self._stick = ca.Function("forward_stick", [z, q, sheet, pat],
                                  [stick, ca.jacobian(stick, zs), margin, log_ratio])
        self._slip = ca.Function("forward_slip", [z, q, sheet, pat, sign],
                                 [slip, ca.jacobian(slip, z)])
        # the same Functions called through one packed buffer each (no DM conversions)
        self._stick_packed = PackedFunction(self._stick)
        self._slip_packed = PackedFunction(self._slip)

    def solve(self, q, sheet, patient: Patient | np.ndarray, guess_p,
              guess_beta1: float | None = None) -> ForwardResult:
        """Pose for joints ``q`` [rad] and sheet state ``sheet`` [m], starting from
        ``guess_p`` (the previous pose) and ``guess_beta1`` [rad] (the previous step's
        beta1; None: solved for ``guess_p`` by the bracketed bisection of
        :meth:`BedModel.solve_beta1`). A warm start outside the bracket
        ``(pi/2, pi/2 + alpha)`` or whose Newton fails falls back to the bisection. The
        patient's ``mu`` is the true friction."""
        pv = _patient_vector(patient)
        q = check_finite_array(q, "q")
        sheet = check_finite_array(sheet, "sheet")
        p0 = _check_pose(guess_p)
        stick = self._stick_packed.bind(q, sheet, pv)   # stick(z): residual, Jacobian, ...
        warm = guess_beta1 is not None and math.isfinite(guess_beta1) and \
            math.pi / 2 < guess_beta1 < math.pi / 2 + p0[3]
        z = None
        if warm:       # the previous step's beta1: no bisection; fall back to it on failure
            try:
                z, it, extra = self._newton(stick, np.concatenate([p0, [guess_beta1, 0.0]]), 5,
                                            "forward model")
            except SolverError:
                z = None
        if z is None:
            b0 = float(self.model.solve_beta1(p0[2], p0[3], pv))
            z, it, extra = self._newton(stick, np.concatenate([p0, [b0, 0.0]]), 5,
                                        "forward model")
        margin, log_ratio = float(np.ravel(extra[0])[0]), float(np.ravel(extra[1])[0])
        if margin >= 0.0:
            return ForwardResult(z[:4].copy(), float(z[4]), sheet.copy(), 0.0, False, margin, it)
        sign = float(np.sign(log_ratio))
        z, it2, _ = self._newton(self._slip_packed.bind(q, sheet, pv, sign), z, 6,
                                 "forward model (slipping)")
        delta = float(z[5])
        new_sheet = sheet + np.array([delta, -delta])
        return ForwardResult(z[:4].copy(), float(z[4]), new_sheet, delta, True, 0.0, it + it2)

    @staticmethod
    def _newton(fun, z0: np.ndarray, n: int, what: str):
        """Damped Newton on the first ``n`` unknowns; one evaluation per accepted step
        (residual and Jacobian together). Returns ``(z, iterations, extra_outputs)``."""
        z = z0.copy()
        out = fun(z)
        r = np.asarray(out[0], float).ravel()
        norm = float(np.abs(r).max())
        for it in range(NEWTON_MAX_ITER + 1):
            if norm < NEWTON_TOL:
                return z, it, [np.asarray(o) for o in out[2:]]
            if it == NEWTON_MAX_ITER:
                break
            try:
                step = np.linalg.solve(np.asarray(out[1]), -r)
            except np.linalg.LinAlgError:
                raise SolverError(what, it, norm) from None
            # backtrack: keep alpha in (0, pi), beta1 in its bracket, and the residual falling
            t = 1.0
            for _ in range(30):
                cand = z.copy()
                cand[:n] += t * step
                alpha, beta1 = cand[3], cand[4]
                if 0 < alpha < math.pi and math.pi / 2 < beta1 < math.pi / 2 + alpha:
                    out_c = fun(cand)
                    rc = np.asarray(out_c[0], float).ravel()
                    nc = float(np.abs(rc).max())
                    if math.isfinite(nc) and nc < (1 - 1e-4 * t) * norm + 1e-14:
                        break
                t *= 0.5
            else:
                raise SolverError(what, it + 1, norm)
            z, out, r, norm = cand, out_c, rc, nc
        raise SolverError(what, NEWTON_MAX_ITER, norm)
