"""Forward model ``q -> p``: where the body hangs for given actuator angles (model notes).

Quasi-static: for joints ``q`` and sheet state ``sheet = (l_side_1, l_side_2)`` the body's
pose ``p`` and the equilibrium direction ``beta1`` satisfy the five equations

    ik(p, beta1, sheet) - q = 0        (4: inverse kinematics of planner.model.kinematics)
    moment(phi, alpha, beta1) = 0      (1: moment balance, planner.model.statics)

i.e. the inverse kinematics is inverted, not rewritten. A plant may give the sheet a
compliance ``c = 1 / EA`` [1/N]: each free segment of length ``L_i`` under tension ``T_i``
is then longer by ``T_i L_i c`` than its material (linear elasticity), so the joints of the
stretched sheet are ``ik(p, beta1, sheet + c (T1 L1, T2 L2))`` (``c = 0``: inextensible, the
planner's model). If the true friction cannot hold that pose,
``|ln(T1/T2)| > mu (pi - alpha)`` (no factor of safety), the sheet slips:
sheet moves from one side to the other by ``delta`` (``l_side_1 + delta``,
``l_side_2 - delta``: the total length is conserved) until the capstan relation holds with
equality, ``s ln(T1/T2) = mu (pi - alpha)`` with ``s`` the sign of the excess. The slip
``delta`` [m] is the distance the sheet slid over the skin: the harm the bed must prevent.
Kinetic friction may be below static (``mu_kinetic_factor`` k <= 1): a sheet at rest on
the skin starts to slide when ``|ln(T1/T2)| > mu (pi - alpha)``, slides until
``|ln(T1/T2)| = k mu (pi - alpha)`` and, while sliding, sticks again only where
``|ln(T1/T2)| <= k mu (pi - alpha)`` (``was_slipping``).

Solved by damped Newton from the previous pose (quasi-static stepping); Jacobians by AD.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import casadi as ca
import numpy as np

from ..errors import ParameterError, SolverError
from ..params import Patient, check_finite_array
from . import kinematics as kin
from . import statics as st
from .functions import BedModel, _check_pose, _patient_vector
from .packed import PackedFunction

NEWTON_TOL = 1e-11
"""Residual tolerance (rad for joints, m for the moment balance, - for the capstan)."""
NEWTON_MAX_ITER = 60
BATCH_MAX_ITER = 8
"""Newton iterations :meth:`ForwardModel.solve_stuck` takes before it gives up (from poses
within millimetres of the answer it needs two or three)."""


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


def _build_functions(bed) -> dict[str, ca.Function]:
    """:class:`ForwardModel`'s functions for ``bed``: ``stick`` (the stuck equations: the
    joints of the pose on the shifted, stretched sheet equal ``q``, and the moment balance;
    their Jacobian in ``(p, beta1)``, the margin and ``ln(T1/T2)``), ``slip`` (the same
    with the capstan condition (2.44) at equality, in ``z = (p, beta1, delta)``) and
    ``joints`` (the stretched inverse kinematics)."""
    z = ca.SX.sym("z", 6)  # x_c, y_c, phi, alpha, beta1, delta
    q = ca.SX.sym("q", 4)
    sheet = ca.SX.sym("sheet", 2)
    pat = ca.SX.sym("pat", 6)
    sign = ca.SX.sym("sign")
    compliance = ca.SX.sym("compliance")
    p, beta1, delta = z[0:4], z[4], z[5]
    shifted = sheet + ca.vertcat(delta, -delta)
    qv = stretched_joint_angles(p, beta1, shifted, pat, bed, compliance)
    moment = st.moment_residual(p[2], p[3], beta1, pat)
    stick = ca.vertcat(qv - q, moment)
    log_ratio = st.log_tension_ratio(p[3], beta1)
    capstan = sign * log_ratio - pat[3] * st.wrap_angle_of_contact(p[3])
    slip = ca.vertcat(stick, capstan)
    zs = z[0:5]
    margin = st.no_slip_margin(p[3], beta1, pat[3])
    pose, b1 = ca.SX.sym("pose", 4), ca.SX.sym("b1")
    return {"stick": ca.Function("forward_stick", [z, q, sheet, pat, compliance],
                                 [stick, ca.jacobian(stick, zs), margin, log_ratio]),
            "slip": ca.Function("forward_slip", [z, q, sheet, pat, sign, compliance],
                                [slip, ca.jacobian(slip, z)]),
            "joints": ca.Function("stretched_ik", [pose, b1, sheet, pat, compliance],
                                  [stretched_joint_angles(pose, b1, sheet, pat, bed, compliance)])}


class ForwardModel:
    """Solves the quasi-static pose for given joints, with stick–slip, for one bed."""

    def __init__(self, model: BedModel):
        """The solver's functions for ``model``'s bed: built, or read from the cache of an
        earlier process (:func:`planner.function_cache.cached_functions`)."""
        from ..function_cache import cached_functions

        self.model = model
        fns = cached_functions("forward", model.bed, lambda: _build_functions(model.bed),
                               compiled=True)
        self._stick, self._slip, self._joints = fns["stick"], fns["slip"], fns["joints"]
        # the same Functions called through one packed buffer each (no DM conversions)
        self._stick_packed = PackedFunction(self._stick)
        self._slip_packed = PackedFunction(self._slip)
        self._stick_maps: dict[int, ca.Function] = {}    # _stick mapped over n samples

    def joints(self, p, beta1: float, sheet, patient: Patient | np.ndarray,
               compliance: float = 0.0) -> np.ndarray:
        """The joints [rad] that hang the body at ``p`` with ``beta1`` on a sheet of
        material state ``sheet`` [m] and compliance ``compliance`` [1/N] (the inverse
        kinematics of the stretched sheet)."""
        return np.asarray(self._joints(p, beta1, sheet, _patient_vector(patient), compliance)).ravel()

    def solve(self, q, sheet, patient: Patient | np.ndarray, guess_p,
              guess_beta1: float | None = None, compliance: float = 0.0,
              mu_kinetic_factor: float = 1.0, was_slipping: bool = False) -> ForwardResult:
        """Pose for joints ``q`` [rad] and sheet state ``sheet`` [m], starting from
        ``guess_p`` (the previous pose) and ``guess_beta1`` [rad] (the previous step's
        beta1; None: solved for ``guess_p`` by the bracketed bisection of
        :meth:`BedModel.solve_beta1`). A warm start outside the bracket
        ``(pi/2, pi/2 + alpha)`` or whose Newton fails falls back to the bisection. The
        patient's ``mu`` is the true (static) friction; ``compliance`` [1/N] the sheet's
        ``1 / EA`` (0: inextensible); ``mu_kinetic_factor`` the ratio of kinetic to static
        friction and ``was_slipping`` whether the sheet was sliding at the previous step
        (see the module docstring)."""
        pv = _patient_vector(patient)
        q = check_finite_array(q, "q")
        sheet = check_finite_array(sheet, "sheet")
        p0 = _check_pose(guess_p)
        if not 0.0 < mu_kinetic_factor <= 1.0:
            raise ParameterError("mu_kinetic_factor", mu_kinetic_factor, "must lie in (0, 1]")
        if not (math.isfinite(compliance) and compliance >= 0.0):
            raise ParameterError("compliance", compliance, "must be a finite number >= 0 [1/N]")
        stick = self._stick_packed.bind(q, sheet, pv, compliance)   # stick(z): residual, ...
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
        holds = margin >= 0.0 if not was_slipping else \
            float(st.no_slip_margin_of(z[3], log_ratio, mu_kinetic_factor * pv[3])) >= 0.0
        if holds:
            return ForwardResult(z[:4].copy(), float(z[4]), sheet.copy(), 0.0, False, margin, it)
        sign = float(np.sign(log_ratio))
        pk = pv.copy()
        pk[3] *= mu_kinetic_factor       # sliding: the capstan holds with kinetic friction
        z, it2, _ = self._newton(self._slip_packed.bind(q, sheet, pk, sign, compliance), z, 6,
                                 "forward model (slipping)")
        delta = float(z[5])
        new_sheet = sheet + np.array([delta, -delta])
        return ForwardResult(z[:4].copy(), float(z[4]), new_sheet, delta, True, 0.0, it + it2)

    def solve_stuck(self, q: np.ndarray, sheet, patient: Patient | np.ndarray,
                    guess_p: np.ndarray, guess_beta1: np.ndarray,
                    max_iter: int = BATCH_MAX_ITER):
        """Where the body hangs for each of the joint states ``q`` (n, 4) [rad] on the one
        sheet state ``sheet`` [m] (inextensible), all at once: the stick equations of
        :meth:`solve` (no slip) solved by Newton for every sample together, from the poses
        ``guess_p`` (n, 4) and ``guess_beta1`` (n,) [rad]; full steps, at most ``max_iter``.
        Returns ``(p (n, 4), beta1 (n,), margin (n,))``, the margin the true-friction
        no-slip margin [-] of each (negative where the sheet would slip: then :meth:`solve`
        slips and this answer does not apply), or None when some sample does not converge to
        :data:`NEWTON_TOL` or leaves the bracket of :meth:`_newton` (alpha in (0, pi),
        beta1 in (pi/2, pi/2 + alpha)): the caller then solves sample by sample."""
        pv = _patient_vector(patient)
        q = np.asarray(q, float)
        n = len(q)
        if n == 0:
            return None
        fn = self._stick_maps.get(n)
        if fn is None:
            if len(self._stick_maps) > 8:
                self._stick_maps.clear()
            fn = self._stick_maps[n] = self._stick.map(n)
        Q = q.T
        S = np.tile(np.asarray(sheet, float)[:, None], (1, n))
        Pv = np.tile(pv[:, None], (1, n))
        Z = np.vstack([np.asarray(guess_p, float).T, np.asarray(guess_beta1, float)[None, :],
                       np.zeros((1, n))])
        for _ in range(max_iter + 1):
            out = fn(Z, Q, S, Pv, 0.0)
            r = np.asarray(out[0], float)
            if not np.all(np.isfinite(r)):
                return None
            if float(np.abs(r).max()) < NEWTON_TOL:
                return (Z[0:4].T.copy(), Z[4].copy(), np.asarray(out[2], float).ravel())
            J = np.asarray(out[1], float).reshape(5, n, 5).transpose(1, 0, 2)
            try:
                step = np.linalg.solve(J, -r.T[:, :, None])[:, :, 0]
            except np.linalg.LinAlgError:
                return None
            Z[0:5] += step.T
            alpha, beta1 = Z[3], Z[4]
            if not (np.all((0 < alpha) & (alpha < math.pi)) and
                    np.all((math.pi / 2 < beta1) & (beta1 < math.pi / 2 + alpha))):
                return None
        return None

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


_SHARED: dict = {}


def shared_forward_model(model: BedModel) -> ForwardModel:
    """One :class:`ForwardModel` per bed for this process (building one takes a few tenths
    of a second: too long inside a control loop), built on first use."""
    fm = _SHARED.get(model.bed)
    if fm is None:
        if len(_SHARED) > 8:
            _SHARED.clear()
        fm = _SHARED[model.bed] = ForwardModel(model)
    return fm


def stretched_joint_angles(p, beta1, sheet, patient, bed, compliance):
    """Joints [rad] of a sheet of material state ``sheet`` [m] stretched by its tensions:
    ``ik(p, beta1, sheet + c (T1 L1, T2 L2))`` with the free lengths ``L_i`` [m]
    (:func:`planner.model.kinematics.side_geometry`), the tensions ``T_i`` [N] (2.1)–(2.4)
    and the compliance ``c = 1 / EA`` [1/N]."""
    L1, L2 = kin.side_geometry(p, beta1, patient, bed)["L"]
    T1, T2 = st.tensions(p[3], beta1, patient[2])
    qv, _ = kin.joint_angles(p, beta1, sheet + compliance * ca.vertcat(T1 * L1, T2 * L2),
                             patient, bed)
    return qv
