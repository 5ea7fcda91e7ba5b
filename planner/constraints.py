"""Every limit of a motion, defined once, as named inequalities ``g(stage) <= 0``.

A *stage* is the body's state at one instant: pose ``p = (x_c, y_c, phi, alpha)``, its
rate ``pdot`` and acceleration ``pacc`` (jerk is limited separately, it is the NLP's
control), the implicit ``beta1``, the patient vector, ``mu_eff = mu / FoS`` and the sheet
state. :func:`stage_constraints` returns the stacked inequalities (each scaled by its own
limit so that every row is dimensionless: ``value / limit - 1 <= 0``) and their names.

Two views use it: the planner's NLP imposes the rows at every knot (symbolically), and the
plan checker and the executor evaluate or linearise the very same rows
(:class:`StageConstraints` wraps them as one ``casadi.Function``). The limit values come
from :class:`planner.params.Limits` through :func:`limits_vector`, so they can be NLP
parameters: changing a limit re-uses the built solver.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import casadi as ca
import numpy as np

from .model import kinematics as kin
from .model import statics as st
from .model import trajectory as tr
from .params import GRAVITY, Bed, Limits

LIMIT_FIELDS = tuple(f.name for f in fields(Limits))
"""Order of the limit vector given to :func:`stage_constraints`."""

MIN_TENSION_FRACTION = 0.02
"""Each tension must carry at least this fraction of the weight (a taut sheet) [-]."""
MIN_FREE_LENGTH = 0.05
"""Least free length of sheet between body and roller [m]."""
MIN_SHEET_ON_ROLLER = 2 * np.pi
"""Least sheet wound on a roller: one full turn stays on it [rad]."""


CORRECTION_ACC_SHARE = 0.1
"""Share of each joint's acceleration limit (``theta_acc``, ``gamma_acc``) that a plan leaves
to the executor's correction [-]: a plan is made, smoothed and checked with the rest,
``(1 - share)`` of the limit (:func:`planning_limits`), and the tick brakes its correction
with the share (:mod:`runtime.qp`), so that the correction can always be stopped, whatever
the plan's own acceleration is at that moment. Without it a plan of slow joints (theta_acc
2 deg/s^2, 1/20 of the default) used 95 % of the limit, the correction's rate built up at
the box's limit and could not be braked: on the virtual bed the arms' command swung at
+-2 deg/s^2, the motors fell 3 deg behind and the 80-degree turn stopped mid-way, exit 5."""


def planning_limits(limits: Limits) -> Limits:
    """The limits a plan is made, smoothed and checked with: ``limits`` with the joints'
    accelerations ``(1 - CORRECTION_ACC_SHARE)`` of theirs (the rest is the executor's:
    :data:`CORRECTION_ACC_SHARE`); every other limit as it is."""
    keep = 1.0 - CORRECTION_ACC_SHARE
    return limits.replace(theta_acc=keep * limits.theta_acc, gamma_acc=keep * limits.gamma_acc)


def limits_vector(limits: Limits, slip_tightening: float = 0.0) -> np.ndarray:
    """The limits as a vector in :data:`LIMIT_FIELDS` order, plus the no-slip tightening
    (an extra margin [-] demanded of the capstan condition when re-planning)."""
    return np.array([getattr(limits, n) for n in LIMIT_FIELDS] + [slip_tightening], dtype=float)


def _lim(vec, name: str):
    return vec[LIMIT_FIELDS.index(name)]


def stage_constraints(p, pdot, pacc, beta1, patient, mu_eff, sheet, lim, bed: Bed):
    """Stacked inequalities ``g <= 0`` for one stage, and their names.

    Rows (each normalised by its limit):
      * ``no_slip_+``, ``no_slip_-``: ``+-ln(T1/T2) <= mu_eff (pi - alpha) - tightening``
        (the two-sided capstan condition, model notes; thesis (2.44) is the second row);
      * ``tension_1``, ``tension_2``: ``T_i >= 2 % of m g`` (the sheet cannot push);
      * ``alpha_min``, ``alpha_max``: thesis 3.2, 25 to 100 degrees while rolling;
      * ``theta_min_i``, ``theta_max_i``: arm joint ranges;
      * ``theta_rate_i``, ``gamma_rate_i``: joint speeds, ``|qdot| <= limit`` as two rows
        each (accelerations: :func:`joint_acceleration_rows`, over an interval);
      * ``arm_torque_i``, ``roller_torque_i``: from the tensions;
      * ``phi_rate``, ``phi_acc``: comfort, two rows each; ``com_speed``, ``com_acc``:
        ``|v_c|^2 <= limit^2``;
      * ``clearance``: above the mattress; ``edge_left``, ``edge_right``: inside the bed;
      * ``workspace_i``: the line–circle discriminant above
        :func:`planner.model.kinematics.workspace_min_discriminant`; ``free_length_i``;
        ``sheet_on_roller_i``.
    """
    q, qdot, geo = tr.joint_motion(p, pdot, beta1, sheet, patient, bed)
    tau, T = tr.motor_torques(p, beta1, geo, patient, bed)
    alpha = p[3]
    weight = patient[2] * GRAVITY
    tightening = lim[len(LIMIT_FIELDS)]
    rows: list = []
    names: list[str] = []

    def add(name, expr):
        rows.append(expr)
        names.append(name)

    lr = st.log_tension_ratio(alpha, beta1)
    wrap = mu_eff * st.wrap_angle_of_contact(alpha) - tightening
    add("no_slip_+", lr - wrap)
    add("no_slip_-", -lr - wrap)
    for i in range(2):
        add(f"tension_{i + 1}", 1 - T[i] / (MIN_TENSION_FRACTION * weight))
    add("alpha_min", 1 - alpha / _lim(lim, "alpha_min"))
    add("alpha_max", alpha / _lim(lim, "alpha_max") - 1)
    for name, expr in joint_range_rows(q, lim) + joint_rate_rows(qdot, lim):
        add(name, expr)
    for i in range(2):
        for sgn, tag in ((1, "+"), (-1, "-")):
            add(f"arm_torque_{i + 1}{tag}", sgn * tau[i] / _lim(lim, "arm_torque") - 1)
        add(f"roller_torque_{i + 1}", tau[2 + i] / _lim(lim, "roller_torque") - 1)
    for sgn, tag in ((1, "+"), (-1, "-")):
        add(f"phi_rate{tag}", sgn * pdot[2] / _lim(lim, "phi_rate") - 1)
        add(f"phi_acc{tag}", sgn * pacc[2] / _lim(lim, "phi_acc") - 1)
    add("com_speed", (pdot[0] ** 2 + pdot[1] ** 2) / _lim(lim, "com_speed") ** 2 - 1)
    add("com_acc", (pacc[0] ** 2 + pacc[1] ** 2) / _lim(lim, "com_acc") ** 2 - 1)
    add("clearance", 1 - tr.clearance(p, patient, bed) / _lim(lim, "clearance"))
    edges = tr.edge_distances(p, patient, bed)
    add("edge_left", 1 - edges[0] / _lim(lim, "edge_margin"))
    add("edge_right", 1 - edges[1] / _lim(lim, "edge_margin"))
    for i, arm in enumerate((bed.arm1, bed.arm2)):
        dmin = kin.workspace_min_discriminant(arm, _lim(lim, "workspace_margin"))
        add(f"workspace_{i + 1}", 1 - geo["disc"][i] / dmin)
        add(f"free_length_{i + 1}", 1 - geo["L"][i] / MIN_FREE_LENGTH)
    on_roller = kin.sheet_on_rollers(q, beta1, alpha, bed)
    for i in range(2):
        add(f"sheet_on_roller_{i + 1}", 1 - on_roller[i] / MIN_SHEET_ON_ROLLER)
    return ca.vertcat(*rows), names, {"q": q, "qdot": qdot, "tau": tau, "T": T}


JOINTS = (("theta", 1), ("theta", 2), ("gamma", 1), ("gamma", 2))
"""The joints of ``q = (theta1, theta2, gamma1, gamma2)``: kind and side."""


def joint_range_rows(q, lim) -> list[tuple[str, Any]]:
    """The arm joint ranges ``theta_min <= theta_i <= theta_max`` as rows ``<= 0``:
    ``theta_min_i: 1 - theta_i / theta_min``, ``theta_max_i: theta_i / theta_max - 1``.

    ``q`` is indexable by joint (a CasADi 4-vector, or a ``(4, n)`` array of samples) and
    ``lim`` the vector of :func:`limits_vector` (symbolic in the NLP, numeric elsewhere).
    The rollers turn without end stops (their sheet is limited by ``sheet_on_roller_i``).
    """
    rows = []
    for i in range(2):
        rows.append((f"theta_min_{i + 1}", 1 - q[i] / _lim(lim, "theta_min")))
        rows.append((f"theta_max_{i + 1}", q[i] / _lim(lim, "theta_max") - 1))
    return rows


def _signed_rows(values, lim, what: str) -> list[tuple[str, Any]]:
    rows = []
    for i, (kind, side) in enumerate(JOINTS):
        for sgn, tag in ((1, "+"), (-1, "-")):
            rows.append((f"{kind}_{what}_{side}{tag}", sgn * values[i] / _lim(lim, f"{kind}_{what}") - 1))
    return rows


def joint_rate_rows(qdot, lim) -> list[tuple[str, Any]]:
    """Joint speeds ``|qdot_i| <= theta_rate`` (arms) or ``gamma_rate`` (rollers) [rad/s],
    two rows each, ``+-qdot_i / limit - 1 <= 0``, named ``theta_rate_1+`` ... ``gamma_rate_2-``.
    Same argument conventions as :func:`joint_range_rows`."""
    return _signed_rows(qdot, lim, "rate")


def joint_acc_rows(qddot, lim) -> list[tuple[str, Any]]:
    """Joint accelerations ``|qddot_i| <= theta_acc`` or ``gamma_acc`` [rad/s^2], named
    ``theta_acc_1+`` ... ``gamma_acc_2-``. Same conventions as :func:`joint_rate_rows`."""
    return _signed_rows(qddot, lim, "acc")


def joint_jerk_rows(qdddot, lim) -> list[tuple[str, Any]]:
    """Joint jerks ``|qdddot_i| <= joint_jerk`` [rad/s^3] (the smoothing's limit), named
    ``joint_jerk_1+`` for theta1 ... ``joint_jerk_4-`` for gamma2."""
    rows = []
    for i in range(4):
        for sgn, tag in ((1, "+"), (-1, "-")):
            rows.append((f"joint_jerk_{i + 1}{tag}", sgn * qdddot[i] / _lim(lim, "joint_jerk") - 1))
    return rows


JOINT_ACC_NAMES = tuple(name for name, _ in joint_acc_rows(np.zeros(4), np.ones(len(LIMIT_FIELDS) + 1)))


def joint_acceleration_rows(qdot_a, qdot_b, h, lim):
    """Joint accelerations over an interval of ``h`` seconds, ``|qdot_b - qdot_a| / h <=
    theta_acc`` (arms) or ``gamma_acc`` (rollers): :func:`joint_acc_rows` of the mean
    acceleration, rows ``<= 0`` named :data:`JOINT_ACC_NAMES`. The NLP limits the mean
    acceleration of every interval; the executor limits each control tick's change of the
    commanded rate the same way (:meth:`JointBox.tick_bounds`)."""
    return ca.vertcat(*(expr for _, expr in joint_acc_rows((qdot_b - qdot_a) / h, lim)))


@dataclass(frozen=True)
class JointBox:
    """The joint limits of one :class:`~planner.params.Limits`, as numbers, for the views
    that are not the NLP: the plan checker's sampled profile, the tick QP's box, the
    executor's violation count, the supervisor's test, ruckig's limits and the virtual bed's
    motors. Every row is :func:`joint_range_rows`, :func:`joint_rate_rows`,
    :func:`joint_acc_rows` or :func:`joint_jerk_rows`, evaluated with the numbers of
    :func:`limits_vector`: nothing about a joint limit is written anywhere else.

    ``vmax``, ``amax``, ``jmax``: per joint ``(theta1, theta2, gamma1, gamma2)`` speed
    [rad/s], acceleration [rad/s^2] and jerk [rad/s^3] limits; ``theta_min``,
    ``theta_max``: the arm range [rad].
    """

    limits: Limits
    vmax: np.ndarray = field(init=False, repr=False, compare=False)
    amax: np.ndarray = field(init=False, repr=False, compare=False)
    jmax: np.ndarray = field(init=False, repr=False, compare=False)
    theta_min: float = field(init=False, repr=False, compare=False)
    theta_max: float = field(init=False, repr=False, compare=False)
    _vec: np.ndarray = field(init=False, repr=False, compare=False)
    _affine_cache: dict = field(init=False, repr=False, compare=False)

    def __post_init__(self):
        lim = self.limits
        object.__setattr__(self, "_vec", limits_vector(lim))
        object.__setattr__(self, "_affine_cache", {})
        object.__setattr__(self, "vmax", np.array([lim.theta_rate] * 2 + [lim.gamma_rate] * 2))
        object.__setattr__(self, "amax", np.array([lim.theta_acc] * 2 + [lim.gamma_acc] * 2))
        object.__setattr__(self, "jmax", np.full(4, lim.joint_jerk))
        object.__setattr__(self, "theta_min", lim.theta_min)
        object.__setattr__(self, "theta_max", lim.theta_max)

    @classmethod
    def for_plans(cls, limits: Limits) -> JointBox:
        """The box a plan is made, smoothed and checked in: that of
        :func:`planning_limits` (the executor's tick, supervisor and motors use the
        whole of ``limits``)."""
        return cls(planning_limits(limits))

    def _affine(self, which: tuple[bool, bool, bool]):
        """``(names, C, d)`` of the rows of the selected inputs (``q``, ``qdot``, ``qddot``):
        every joint row is affine, so evaluating the definitions at zero and at the unit
        vectors gives them exactly."""
        key = which
        cache = self._affine_cache
        if key not in cache:
            lim = self._vec
            fns = [fn for fn, sel in zip((joint_range_rows, joint_rate_rows, joint_acc_rows), which) if sel]
            names = [name for fn in fns for name, _ in fn(np.zeros(4), lim)]

            def evaluate(x):          # x: (4 * len(fns),) -> rows
                return np.array([float(v) for k, fn in enumerate(fns)
                                 for _, v in fn(x[4 * k:4 * k + 4], lim)])

            n_in = 4 * len(fns)
            d = evaluate(np.zeros(n_in))
            C = np.column_stack([evaluate(np.eye(n_in)[j]) - d for j in range(n_in)])
            cache[key] = (names, C, d)
        return cache[key]

    def rows(self, q=None, qdot=None, qddot=None) -> tuple[list[str], np.ndarray]:
        """The rows for samples ``q``, ``qdot``, ``qddot`` (each ``(n, 4)`` or ``(4,)``, any
        may be None to skip its rows): ``(names, G)`` with ``G`` of shape ``(n, rows)``.

        Evaluated as ``G = d + C x`` with ``C, d`` taken once from :func:`joint_range_rows`,
        :func:`joint_rate_rows` and :func:`joint_acc_rows` (each is affine), so the control
        tick pays one matrix product."""
        given = [a for a in (q, qdot, qddot) if a is not None]
        names, C, d = self._affine((q is not None, qdot is not None, qddot is not None))
        x = np.hstack([np.atleast_2d(np.asarray(a, float)) for a in given])
        return names, x @ C.T + d

    def worst(self, q=None, qdot=None, qddot=None) -> tuple[str, float]:
        """The most violated row and its value (``> 0`` is a violation)."""
        names, G = self.rows(q, qdot, qddot)
        j = int(np.argmax(np.max(G, axis=0)))
        return names[j], float(np.max(G[:, j]))

    def violated(self, q=None, qdot=None, qddot=None, tolerance: float = 0.0) -> bool:
        """True when any row exceeds ``tolerance`` (a fraction of its limit)."""
        return self.worst(q, qdot, qddot)[1] > tolerance

    def tick_bounds(self, q_prev: np.ndarray, v_prev: np.ndarray, dt: float):
        """Bounds ``(lo, hi)`` [rad] on the next command ``q`` one tick of ``dt`` seconds
        after ``q_prev`` with rate ``v_prev``: the rows of :meth:`rows` at ``q``, ``v = (q -
        q_prev) / dt``, ``a = (v - v_prev) / dt`` are all ``<= 0`` exactly when ``lo <= q <=
        hi`` (each row is linear in ``q``). The arm range applies to the arms only."""
        lo = np.maximum(q_prev - self.vmax * dt, q_prev + (v_prev - self.amax * dt) * dt)
        hi = np.minimum(q_prev + self.vmax * dt, q_prev + (v_prev + self.amax * dt) * dt)
        lo[:2] = np.maximum(lo[:2], self.theta_min)
        hi[:2] = np.minimum(hi[:2], self.theta_max)
        return lo, hi


def _build_stage_functions(bed: Bed) -> dict[str, ca.Function]:
    """``fn``: :func:`stage_constraints` as a function of its inputs; ``names``: a function
    without inputs whose outputs are named after the rows, in order."""
    p, pdot, pacc = ca.SX.sym("p", 4), ca.SX.sym("pdot", 4), ca.SX.sym("pacc", 4)
    beta1, mu_eff = ca.SX.sym("beta1"), ca.SX.sym("mu_eff")
    pat, sheet = ca.SX.sym("pat", 6), ca.SX.sym("sheet", 2)
    lim = ca.SX.sym("lim", len(LIMIT_FIELDS) + 1)
    g, names, extra = stage_constraints(p, pdot, pacc, beta1, pat, mu_eff, sheet, lim, bed)
    fn = ca.Function("stage_constraints", [p, pdot, pacc, beta1, pat, mu_eff, sheet, lim],
                     [g, extra["q"], extra["qdot"], extra["tau"], extra["T"]],
                     ["p", "pdot", "pacc", "beta1", "pat", "mu_eff", "sheet", "lim"],
                     ["g", "q", "qdot", "tau", "T"])
    labels = ca.Function("stage_row_names", [], [ca.SX(1, 1) for _ in names], [], list(names))
    return {"fn": fn, "names": labels}


@dataclass
class StageConstraints:
    """:func:`stage_constraints` as one ``casadi.Function`` for a bed, with its row names.

    ``fn(p, pdot, pacc, beta1, pat, mu_eff, sheet, lim) -> (g, q, qdot, tau, T)``
    (symbolic: the NLP's); ``numeric`` the same, compiled where a C compiler is found, for
    evaluating at numbers.
    """

    bed: Bed

    def __post_init__(self):
        # built, or read from the cache of an earlier process (planner.function_cache); the
        # row names travel as a function without inputs whose output names they are
        from .function_cache import cached_functions

        fns = cached_functions("stage", self.bed, lambda: _build_stage_functions(self.bed))
        self.fn = fns["fn"]
        self.names = list(fns["names"].name_out())
        # the same function compiled, for numeric evaluation (planner.function_codegen);
        # ``fn`` stays symbolic: the NLP is built from it and differentiates it
        self.numeric = cached_functions("stage", self.bed,
                                        lambda: _build_stage_functions(self.bed),
                                        compiled=True)["fn"]

    @property
    def size(self) -> int:
        return len(self.names)
