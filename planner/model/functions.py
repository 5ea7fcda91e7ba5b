"""The model, built once per bed geometry as ``casadi.Function`` objects, with numerical
wrappers for the simulator, the plan checker and the CLI.

Symbolic users (the planner's NLP, the runtime's QP) take the expressions from
:mod:`planner.model.statics` and :mod:`planner.model.kinematics` directly or call these
Functions on symbols; numerical users call the wrappers below, which validate their input,
solve the implicit moment balance for ``beta1`` and raise project errors.

Function signatures (``pat`` is the 6-vector of :meth:`planner.params.Patient.vector`,
``p = (x_c, y_c, phi, alpha)``, ``sheet = (l_side_1, l_side_2)``):

* ``moment(phi, alpha, beta1, pat) -> residual`` and its derivative ``dmoment_dbeta1``
* ``statics(phi, alpha, beta1, pat, mu_eff) -> [beta2, T1, T2, psi1, psi2, margin, ln(T1/T2)]``
* ``ik(p, beta1, sheet, pat) -> [q, disc(2), L(2)]``
* ``jac_q_p(p, beta1, sheet, pat) -> dq/dp`` (4x4, including ``d beta1 / d p`` by the
  implicit function theorem on the moment balance)
* ``sheet(p, beta1, q, pat) -> sheet``
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache

import casadi as ca
import numpy as np

from ..errors import ParameterError, SolverError, WorkspaceError
from ..params import Bed, Limits, Patient, check_alpha, check_finite_array
from . import kinematics as kin
from . import statics as st

BETA_BISECTION_STEPS = 16
"""Bisection steps for beta1 on (pi/2, pi/2 + alpha): bracket the root to ``alpha / 2^16``
(below 5e-5 rad), from where the Newton steps converge. Measured on 200 000 random
``(phi, alpha)`` in (-1.55, 1.55) x (0.05, 3.1) rad for the small, default and large
patients: the root of 30 steps (~3e-9 rad, the former count) to 3.5e-14 rad, every
residual at machine precision (below 1.7e-16), in 2327 operations against 3475 (12 steps
gave the same; 16 keep a margin); each solve of beta1 (the rest checks, the fold, the
replay check, a re-plan's rates) a third cheaper."""
BETA_NEWTON_STEPS = 4
"""Newton polish steps after bisection (quadratic: to machine precision)."""


def beta1_root(moment: ca.Function, dmoment: ca.Function, phi, alpha, pat):
    """The root ``beta1`` [rad] of ``moment(phi, alpha, beta1, pat) = 0`` on the bracket
    ``(pi/2, pi/2 + alpha)`` as one SX expression: :data:`BETA_BISECTION_STEPS` bisection
    steps (keeping the end whose residual has the sign of the lower end's), then
    :data:`BETA_NEWTON_STEPS` Newton steps, each kept only inside the bracket (a zero
    derivative: no step). Built once, evaluated in one call for any number of points
    (before, each step was a call from Python: 38 calls per solve)."""
    lo = math.pi / 2 + 1e-12
    hi = math.pi / 2 + alpha - 1e-12
    f_lo = moment(phi, alpha, lo, pat)
    lo = lo + 0 * alpha          # symbolic from here on
    for _ in range(BETA_BISECTION_STEPS):
        mid = 0.5 * (lo + hi)
        f_mid = moment(phi, alpha, mid, pat)
        same = ca.sign(f_mid) == ca.sign(f_lo)
        lo = ca.if_else(same, mid, lo)
        f_lo = ca.if_else(same, f_mid, f_lo)
        hi = ca.if_else(same, hi, mid)
    beta = 0.5 * (lo + hi)
    for _ in range(BETA_NEWTON_STEPS):
        f = moment(phi, alpha, beta, pat)
        df = dmoment(phi, alpha, beta, pat)
        step = ca.if_else(ca.fabs(df) > 1e-300, f / ca.if_else(df == 0, 1, df), 0)
        cand = beta - step
        ok = ca.logic_and(cand > math.pi / 2, cand < math.pi / 2 + alpha)
        beta = ca.if_else(ok, cand, beta)
    return beta


@lru_cache(maxsize=256)
def mapped(fun: ca.Function, n: int) -> ca.Function:
    """``fun.map(n)``, built once per function and ``n`` (building a map costs about 0.25 ms:
    18 maps a re-plan, each built anew, took 4.4 ms of it)."""
    return fun.map(n)


@dataclass(frozen=True)
class Statics:
    """Equilibrium of the airborne body at ``(phi, alpha)`` (arrays of equal shape).

    ``beta1, beta2`` [rad]; ``T1, T2`` [N]; ``psi1, psi2`` eccentric angles of the contact
    extremities [rad]; ``margin`` the two-sided no-slip margin with ``mu_eff`` [-];
    ``log_ratio`` = ln(T1/T2) [-].
    """

    beta1: np.ndarray
    beta2: np.ndarray
    T1: np.ndarray
    T2: np.ndarray
    psi1: np.ndarray
    psi2: np.ndarray
    margin: np.ndarray
    log_ratio: np.ndarray


def _build_functions(bed: Bed) -> dict[str, ca.Function]:
    """:class:`BedModel`'s functions for ``bed``, by name: ``moment`` (the moment balance, 2.21), its
    ``dmoment_dbeta1``, ``beta1_fn`` (the root in beta1), ``statics_fn``, ``ik`` (the joints
    of a pose), ``jac_q_p`` (dq/dp with beta1 on the moment balance), ``dbeta1_dp``,
    ``sheet_fn``, ``gamma_rates``, ``geometry_fn``."""
    phi, alpha, beta1, mu_eff = (ca.SX.sym(n) for n in ("phi", "alpha", "beta1", "mu_eff"))
    pat = ca.SX.sym("pat", 6)
    p = ca.SX.sym("p", 4)
    sheet = ca.SX.sym("sheet", 2)
    q = ca.SX.sym("q", 4)
    out: dict[str, ca.Function] = {}

    F = st.moment_residual(phi, alpha, beta1, pat)
    out["moment"] = moment = ca.Function("moment", [phi, alpha, beta1, pat], [F])
    out["dmoment_dbeta1"] = dmoment = ca.Function("dmoment_dbeta1", [phi, alpha, beta1, pat],
                                                  [ca.jacobian(F, beta1)])
    out["beta1_fn"] = ca.Function("beta1", [phi, alpha, pat],
                                  [beta1_root(moment, dmoment, phi, alpha, pat)])
    T1, T2 = st.tensions(alpha, beta1, pat[2])
    psi1, psi2 = st.contact_angles(phi, alpha, beta1, pat)
    out["statics_fn"] = ca.Function(
        "statics", [phi, alpha, beta1, pat, mu_eff],
        [ca.vertcat(beta1 - alpha, T1, T2, psi1, psi2,
                    st.no_slip_margin(alpha, beta1, mu_eff),
                    st.log_tension_ratio(alpha, beta1))])

    qv, geo = kin.joint_angles(p, beta1, sheet, pat, bed)
    out["ik"] = ca.Function("ik", [p, beta1, sheet, pat],
                            [qv, ca.vertcat(*geo["disc"]), ca.vertcat(*geo["L"])])
    Fp = st.moment_residual(p[2], p[3], beta1, pat)
    dbeta_dp = -ca.jacobian(Fp, p) / ca.jacobian(Fp, beta1)
    J = ca.jacobian(qv, p) + ca.mtimes(ca.jacobian(qv, beta1), dbeta_dp)
    out["jac_q_p"] = ca.Function("jac_q_p", [p, beta1, sheet, pat], [J])
    out["dbeta1_dp"] = ca.Function("dbeta1_dp", [p, beta1, pat], [dbeta_dp])
    out["sheet_fn"] = ca.Function("sheet", [p, beta1, q, pat],
                                  [kin.sheet_lengths(p, beta1, q, pat, bed)])
    pdot = ca.SX.sym("pdot", 4)
    thdot = ca.SX.sym("thdot", 2)
    out["gamma_rates"] = ca.Function(
        "gamma_rates", [p, pdot, beta1, thdot, pat],
        [kin.gamma_rates_from_velocity(p, pdot, beta1, thdot, pat, bed)])
    geo_fn_out = [ca.horzcat(*geo[k]) for k in ("B", "R", "E")]
    out["geometry_fn"] = ca.Function("geometry", [p, beta1, sheet, pat], geo_fn_out,
                                     ["p", "beta1", "sheet", "pat"], ["B", "R", "E"])
    return out


class BedModel:
    """The body–sheet–bed model for one bed geometry (patients are parameters)."""

    moment: ca.Function
    dmoment_dbeta1: ca.Function
    beta1_fn: ca.Function
    statics_fn: ca.Function
    ik: ca.Function
    jac_q_p: ca.Function
    dbeta1_dp: ca.Function
    sheet_fn: ca.Function
    gamma_rates: ca.Function
    geometry_fn: ca.Function

    def __init__(self, bed: Bed | None = None):
        """The functions below, for ``bed`` (default :class:`Bed`): built, or read from the
        cache of an earlier process (:func:`planner.function_cache.cached_functions`)."""
        self.bed = bed if bed is not None else Bed()
        from ..function_cache import cached_functions

        for name, fn in cached_functions("bed-model", self.bed,
                                         lambda: _build_functions(self.bed),
                                         compiled=True).items():
            setattr(self, name, fn)

    # ------------------------------------------------------------------ numerics
    @staticmethod
    def _mapped(fun: ca.Function, n: int) -> ca.Function:
        return mapped(fun, n)

    def _eval_vec(self, fun: ca.Function, n: int, *args):
        """Evaluate a scalar-input Function on ``n`` columns; args are (k, n) arrays."""
        out = self._mapped(fun, n)(*args)
        return out

    def solve_beta1(self, phi, alpha, patient: Patient | np.ndarray) -> np.ndarray:
        """Equilibrium direction of segment 1 for each ``(phi, alpha)`` [rad].

        Solves ``moment(phi, alpha, beta1) = 0`` on the bracket ``(pi/2, pi/2 + alpha)``,
        where both tensions are positive and the residual changes sign (see
        :func:`planner.model.statics.moment_residual`): bisection, then Newton.
        """
        phi_a = check_finite_array(phi, "phi")
        alpha_a = check_alpha(alpha)
        phi_a, alpha_a = np.broadcast_arrays(phi_a, alpha_a)
        shape = phi_a.shape
        phi_f = phi_a.ravel().astype(float)
        alpha_f = alpha_a.ravel().astype(float)
        n = phi_f.size
        pat = np.tile(_patient_vector(patient)[:, None], (1, n))
        beta = np.asarray(self._eval_vec(self.beta1_fn, n, phi_f, alpha_f, pat)).ravel()
        return beta.reshape(shape)

    def statics(self, phi, alpha, patient: Patient | np.ndarray, mu_eff: float | None = None,
                beta1=None) -> Statics:
        """Equilibrium, tensions and no-slip margin at each ``(phi, alpha)``.

        ``mu_eff`` defaults to the patient's ``mu`` (no factor of safety).
        """
        pv = _patient_vector(patient)
        mu = float(pv[3] if mu_eff is None else mu_eff)
        if not (math.isfinite(mu) and mu > 0):
            raise ParameterError("mu_eff", mu_eff, "must be a finite number > 0")
        phi_a = check_finite_array(phi, "phi")
        alpha_a = check_alpha(alpha)
        phi_a, alpha_a = np.broadcast_arrays(phi_a, alpha_a)
        shape = phi_a.shape
        beta = self.solve_beta1(phi_a, alpha_a, pv) if beta1 is None else np.broadcast_to(
            np.asarray(beta1, float), shape)
        n = max(phi_a.size, 1)
        out = np.asarray(self._eval_vec(
            self.statics_fn, n, phi_a.ravel(), alpha_a.ravel(), beta.ravel(),
            np.tile(pv[:, None], (1, n)), np.full(n, mu)))
        rows = [out[k].reshape(shape) for k in range(7)]
        return Statics(beta.reshape(shape), rows[0], rows[1], rows[2], rows[3], rows[4],
                       rows[5], rows[6])

    def inverse_kinematics(self, p, sheet, patient: Patient | np.ndarray,
                           limits: Limits | None = None, beta1: float | None = None) -> np.ndarray:
        """Joint angles ``q = (theta1, theta2, gamma1, gamma2)`` [rad] for pose ``p`` and sheet
        state ``sheet`` [m]. Raises :class:`WorkspaceError` if an arm cannot reach with the
        workspace margin of ``limits``."""
        pv = _patient_vector(patient)
        p = _check_pose(p)
        b1 = float(self.solve_beta1(p[2], p[3], pv)) if beta1 is None else float(beta1)
        q, disc, _ = self.ik(p, b1, check_finite_array(sheet, "sheet"), pv)
        _check_workspace(np.asarray(disc).ravel(), limits, self.bed)
        return np.asarray(q).ravel()

    def sheet_for(self, p, q, patient: Patient | np.ndarray) -> np.ndarray:
        """Sheet state ``(l_side_1, l_side_2)`` [m] consistent with pose ``p`` and joints ``q``."""
        pv = _patient_vector(patient)
        p = _check_pose(p)
        b1 = float(self.solve_beta1(p[2], p[3], pv))
        return np.asarray(self.sheet_fn(p, b1, check_finite_array(q, "q"), pv)).ravel()

    def reference_sheet(self, p, patient: Patient | np.ndarray,
                        limits: Limits | None = None) -> np.ndarray:
        """Sheet state that puts both rollers at ``gamma = 0`` with the arms where pose ``p``
        needs them: the bed's zero, taken at the start of a repositioning."""
        pv = _patient_vector(patient)
        p = _check_pose(p)
        b1 = float(self.solve_beta1(p[2], p[3], pv))
        q0, disc, _ = self.ik(p, b1, np.zeros(2), pv)
        _check_workspace(np.asarray(disc).ravel(), limits, self.bed)
        q0 = np.asarray(q0).ravel()
        q0[2:] = 0.0
        return np.asarray(self.sheet_fn(p, b1, q0, pv)).ravel()

    def jacobian_q_p(self, p, sheet, patient: Patient | np.ndarray) -> np.ndarray:
        """``dq/dp`` (2.71)–(2.72) by automatic differentiation, 4x4."""
        pv = _patient_vector(patient)
        p = _check_pose(p)
        b1 = float(self.solve_beta1(p[2], p[3], pv))
        return np.asarray(self.jac_q_p(p, b1, check_finite_array(sheet, "sheet"), pv))

    def jacobian_p_q(self, p, sheet, patient: Patient | np.ndarray) -> np.ndarray:
        """``dp/dq``: the inverse of :meth:`jacobian_q_p`, 4x4 (the forward model's Jacobian)."""
        return np.linalg.inv(self.jacobian_q_p(p, sheet, patient))

    def geometry(self, p, sheet, patient: Patient | np.ndarray) -> dict[str, np.ndarray]:
        """World points for drawing: ``B`` (contacts), ``R`` (roller centres), ``E`` (tangent
        points), each 2x2 with one column per side [m]."""
        pv = _patient_vector(patient)
        p = _check_pose(p)
        b1 = float(self.solve_beta1(p[2], p[3], pv))
        out = self.geometry_fn(p=p, beta1=b1, sheet=check_finite_array(sheet, "sheet"), pat=pv)
        return {k: np.asarray(v) for k, v in out.items()}


def _patient_vector(patient) -> np.ndarray:
    if isinstance(patient, Patient):
        return patient.vector()
    v = check_finite_array(patient, "patient")
    if v.shape != (6,):
        raise ParameterError("patient", patient, "must be a Patient or a 6-vector (a, b, m, mu, ox, oy)")
    return v


def _check_pose(p) -> np.ndarray:
    arr = check_finite_array(p, "p")
    if arr.shape != (4,):
        raise ParameterError("p", p, "must be (x_c, y_c, phi, alpha)")
    check_alpha(arr[3], "p.alpha")
    return arr


def _check_workspace(disc: np.ndarray, limits: Limits | None, bed: Bed) -> None:
    margin = (limits or Limits()).workspace_margin
    for i, (d, arm) in enumerate(zip(disc, (bed.arm1, bed.arm2))):
        required = kin.workspace_min_discriminant(arm, margin)
        if not d >= required:
            raise WorkspaceError(i + 1, d, required)


__all__ = ["BedModel", "Statics", "SolverError"]
