"""The whole repositioning as one nonlinear program over the trajectory of ``p``.

Decision variables, on ``N`` intervals of equal length ``h = T / N``:

* the state at each knot ``x_k = (p_k, pdot_k, pacc_k)``, shape (N + 1, 12), with
  ``p = (x_c, y_c, phi, alpha)`` [m, m, rad, rad];
* the jerk ``j_k`` on each interval, shape (N, 4) (a triple integrator, so ``p`` is C^2):
  ``p+ = p + h pdot + h^2/2 pacc + h^3/6 j``, ``pdot+ = pdot + h pacc + h^2/2 j``,
  ``pacc+ = pacc + h j`` (exact for piecewise-constant jerk);
* ``beta1_k`` at each knot, with the moment balance ``F(phi_k, alpha_k, beta1_k) = 0`` as an
  equality (the equilibrium as an implicit variable: no root-finding inside the solver);
* the free final time ``T`` [s].

Constraints at every knot: :func:`planner.constraints.stage_constraints` (no slip with
``mu / FoS``, tensions, alpha range, joint ranges, speeds and accelerations, torques,
comfort, clearance, bed edges, workspace), the comfort jerk ``|j_phi| <= phi_jerk`` on
every interval, ``|phi| <= phi_abs_max`` (keeps a transfer level), the alpha ceiling of
the fold ``alpha <= c(phi)`` (:mod:`planner.fold`), the start pose at rest and the goal
(the components selected by ``goal_mask``) at rest.

Objective: ``w_time T + sum_k h (j_k^T W_jerk j_k)`` — time plus comfort (the integral of
squared jerk), weights :class:`Weights`, exposed as NLP parameters.

Built once per bed geometry and knot count; the patient, ``mu_eff``, sheet state, limits,
task and weights are parameters, so re-planning re-uses the solver and warm-starts.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from .constraints import LIMIT_FIELDS, StageConstraints, joint_acceleration_rows
from .fold import FOLD_NODES, ceiling_function, inactive_values
from .interrupts import interruptible
from .knots import DEFAULT_INTERVALS
from .model import statics as st
from .params import Bed

EXPAND = True
"""Expand the NLP to SX (exact derivatives, IPOPT evaluates a flat expression graph)."""

STATE = 12
"""Per-knot state size: p, pdot, pacc."""
MUMPS_PIVOT_ORDER = 2
"""MUMPS's fill-reducing ordering of IPOPT's KKT systems: 2 is approximate minimum fill
(AMF). IPOPT's default (7, MUMPS's automatic choice) is slower on these systems at 100
knots (measured side by side, one BLAS thread, medians of three, IPOPT wall time of four
requests — 30 deg left, 60 deg right, 10 deg small patient, 50 deg large patient: automatic
0.73/0.89/0.87/0.82 s, AMD 0.67/0.70/0.50/0.55 s, AMF 0.45/0.56/0.50/0.53 s), with the same
iterations and the same durations; at 50 knots the three are alike (0.20-0.30 s)."""
MAX_ITER = 150
"""IPOPT iteration cap: solvable requests converge in 15 to 40 iterations here; a request
that needs more is treated as infeasible (and the planner tries its other guesses)."""

IPOPT_OPTIONS = {"print_level": 0, "sb": "yes", "max_iter": MAX_ITER, "tol": 1e-6,
                 "acceptable_tol": 1e-6, "mu_strategy": "adaptive",
                 "adaptive_mu_globalization": "never-monotone-mode",
                 "alpha_for_y": "min-dual-infeas",
                 "linear_solver": "mumps", "mumps_pivot_order": MUMPS_PIVOT_ORDER}
"""IPOPT's options for every solve. Besides the adaptive barrier strategy, three differ from
IPOPT's defaults:
``tol = 1e-6`` (IPOPT's 1e-8: the scaled optimality error at which it stops; the constraint
violation is still held to ``constr_viol_tol``, 1e-4 absolute, and every plan is replayed
and checked against its limits whatever the solver says). Measured in session 22 on the
envelope subset (147 requests, 100 knots, compiled, one BLAS thread), the two tolerances
interleaved twice: all 147 VALID either way, median cold solve 0.098 and 0.107 s with 1e-8,
0.089 and 0.088 s with 1e-6 (issue 11's target 0.1 s); on 16 turns (10-70 deg, both sides,
the default and the large patient) median iterations 15.5 -> 13 and the NLP durations equal
to 1e-4 s.
``adaptive_mu_globalization = never-monotone-mode`` (the adaptive barrier update is not
switched to the monotone mode when a step makes too little progress) and ``alpha_for_y =
min-dual-infeas`` (the multipliers' step the one that least leaves the dual infeasible).
Measured side by side on the envelope subset (147 requests, 100 knots, one run each, one
BLAS thread): all VALID either way, IPOPT iterations per plan median 18 -> 17, 90th
percentile 50 -> 29, largest 106 -> 56; the slowest solve 2.46 -> 1.27 s; durations within
-0.001 to +0.059 s. At 50 knots: 90th percentile 35 -> 28, largest 86 -> 58, all VALID. On
the 70- and 80-degree left turns (default patient): 39 and 67 iterations with IPOPT's
defaults, 23 and 41 with never-monotone-mode alone, 40 and 32 with alpha_for_y alone, 24 and
25 with both."""


def triple_integrator_step(p, v, a, j, h):
    """The state after ``h`` seconds of constant jerk ``j`` from ``(p, v, a)``, exactly:
    ``p + h v + h^2/2 a + h^3/6 j``, ``v + h a + h^2/2 j``, ``a + h j``. Works on CasADi
    symbols (the NLPs' dynamics) and on NumPy arrays (sampling a solution)."""
    return (p + h * v + h ** 2 / 2 * a + h ** 3 / 6 * j, v + h * a + h ** 2 / 2 * j, a + h * j)


PARAMETER_LAYOUT = (("pat", 6), ("mu_eff", 1), ("sheet", 2), ("lim", None), ("p_start", 4),
                    ("p_goal", 4), ("goal_mask", 4), ("phi_abs_max", 1), ("weights", 5),
                    ("fold", len(FOLD_NODES)))
"""The NLP parameter vector, in order (``lim`` has ``len(LIMIT_FIELDS) + 1`` entries;
``fold`` the alpha ceiling's node values, :mod:`planner.fold`)."""


def nlp_parameters() -> list:
    """The NLP's parameter symbols (MX) in :data:`PARAMETER_LAYOUT` order."""
    return [ca.MX.sym(name, len(LIMIT_FIELDS) + 1 if size is None else size)
            for name, size in PARAMETER_LAYOUT]


def pack_nlp_params(sizes, pat, mu_eff, sheet, lim, p_start, p_goal, goal_mask, phi_abs_max,
                    weights, fold=None) -> np.ndarray:
    """The parameter vector of :data:`PARAMETER_LAYOUT`; ``sizes`` are the symbols' sizes;
    ``fold`` default: a ceiling that never binds (:func:`planner.fold.inactive_values`)."""
    fold = inactive_values() if fold is None else fold
    parts = [np.atleast_1d(np.asarray(v, float)).ravel() for v in
             (pat, mu_eff, sheet, lim, p_start, p_goal, goal_mask, phi_abs_max, weights, fold)]
    for (name, _), part, size in zip(PARAMETER_LAYOUT, parts, sizes):
        if part.size != size:
            raise ValueError(f"NLP parameter {name} of size {part.size}, expected {size}")
    return np.concatenate(parts)


def split_parameters(P, sizes) -> list:
    """The parts of the parameter vector ``P`` (:data:`PARAMETER_LAYOUT`), ``sizes`` theirs."""
    return ca.vertsplit(P, np.concatenate([[0], np.cumsum(sizes)]).astype(int).tolist())


def signed_pairs(names) -> list[tuple[int, int]]:
    """``(i, j)`` of the rows ``x+`` and ``x-`` among ``names`` that are one quantity's two
    sides, ``v / L - 1 <= 0`` and ``-v / L - 1 <= 0`` (every ``+``/``-`` pair but the no-slip
    rows, whose two sides are not each other's negative): the NLP poses each pair as one
    two-sided row (:class:`TwoSidedRows`)."""
    names = list(names)
    return [(i, names.index(n[:-1] + "-")) for i, n in enumerate(names)
            if n.endswith("+") and n[:-1] + "-" in names and not n.startswith("no_slip")]


class TwoSidedRows:
    """The NLP's constraint vector with each pair of one-sided rows ``a = v / L - 1 <= u_a``,
    ``b = -v / L - 1 <= u_b`` posed as one two-sided row ``m = a + 1 = v / L`` in ``[-(1 +
    u_b), 1 + u_a]``: the same feasible set, and the same barrier terms for IPOPT (one slack
    with two bounds instead of two with one), with a KKT system smaller by a row and a slack
    per pair. ``n_full`` rows ``g_full`` (the one-sided layout every other part of the
    planner reads: the stage rows' names, :meth:`RepositioningNLP.solve`'s ``g_stage``,
    :meth:`RepositioningNLP.violation`), ``pairs`` ``(a, b)`` indices into it. Measured
    (session 19), the 30-knot NLP's 2017 rows to 1588 (429 pairs: the joints' rates, torques
    and accelerations, the tilt's rate, acceleration, jerk and range), on four captured
    re-plan problems, interpreted, minimum of seven: IPOPT's own time (without the function
    evaluations) 94-112 ms to 73-90 ms, the same iterations and objectives (to 1e-9)."""

    def __init__(self, n_full: int, pairs):
        pairs = sorted((int(a), int(b)) for a, b in pairs)
        self.n_full = int(n_full)
        self.plus = np.array([a for a, _ in pairs], dtype=np.int64)
        self.minus = np.array([b for _, b in pairs], dtype=np.int64)
        dropped = np.zeros(self.n_full, bool)
        dropped[self.minus] = True
        self.keep = np.flatnonzero(~dropped)          # rows of the NLP, in g_full's order
        self.offset = np.zeros(len(self.keep))
        pos = np.full(self.n_full, -1, dtype=np.int64)
        pos[self.keep] = np.arange(len(self.keep))
        self.plus_pos = pos[self.plus]                 # where each pair's row is in the NLP
        self.offset[self.plus_pos] = 1.0
        self.n = len(self.keep)
        sel = ca.Sparsity.triplet(self.n, self.n_full, list(range(self.n)), self.keep.tolist())
        self.select = ca.DM(sel, 1.0)                  # g = select g_full + offset

    def rows(self, g_full):
        """The NLP's rows from the one-sided ``g_full`` (an expression or an array)."""
        if isinstance(g_full, np.ndarray):
            return g_full[self.keep] + self.offset
        return ca.mtimes(self.select, g_full) + ca.DM(self.offset)

    def full(self, g: np.ndarray) -> np.ndarray:
        """The one-sided rows from the NLP's ``g`` (values)."""
        out = np.empty(self.n_full)
        out[self.keep] = g - self.offset
        out[self.minus] = -g[self.plus_pos] - 1.0
        return out

    def bounds(self, lbg_full: np.ndarray, ubg_full: np.ndarray):
        """The NLP's ``(lbg, ubg)`` from the one-sided rows' bounds (each ``-inf`` below)."""
        lbg = lbg_full[self.keep].astype(float)
        ubg = ubg_full[self.keep] + self.offset
        lbg[self.plus_pos] = -(1.0 + ubg_full[self.minus])
        return lbg, ubg


def block_groups(stage: StageConstraints, N: int, sizes) -> list:
    """The NLP's rows and jerk cost as :class:`planner.nlp_blocks.BlockGroup` s over the
    decision vector ``w = (vec X, vec U, vec B, T)`` (:class:`RepositioningNLP`), in the
    order of ``g``: the equalities (the dynamics defect of each interval, the moment balance
    of each knot, the start and the goal at rest), then the inequalities (the stage rows of
    each knot, the joint accelerations and the ``phi`` jerk rows of each interval, the
    ``|phi|`` and fold rows of each knot); last the jerk cost of each interval, ``h j^T
    W_jerk j``. ``sizes``: the parameter parts' sizes."""
    from .nlp_blocks import BlockGroup, block_function

    n_p = int(sum(sizes))
    oU = STATE * (N + 1)
    oB, oT = oU + 4 * N, oU + 5 * N + 1
    knots, intervals = np.arange(N + 1), np.arange(N)
    iX = knots[:, None] * STATE + np.arange(STATE)[None, :]          # (N + 1, 12)
    iU = oU + intervals[:, None] * 4 + np.arange(4)[None, :]           # (N, 4)
    iB = (oB + knots)[:, None]                                         # (N + 1, 1)
    iT = np.full((N, 1), oT)
    z = np.hstack([iX, iB])                                            # a knot: x, beta1

    def parts(P):
        pat, mu_eff, sheet, lim, p_start, p_goal, mask, phi_abs, weights, fold = \
            split_parameters(P, sizes)
        return dict(pat=pat, mu_eff=mu_eff, sheet=sheet, lim=lim, p_start=p_start,
                    p_goal=p_goal, mask=mask, phi_abs=phi_abs, weights=weights, fold=fold)

    def qdot(v, P):    # the joint rates at a knot block's (x, beta1)
        q = parts(P)
        return stage.fn(v[0:4], v[4:8], v[8:12], v[12], q["pat"], q["mu_eff"], q["sheet"],
                        q["lim"])[2]

    def defect(v, P):       # v = (x_k, j_k, x_k+1, T)
        x, j, x1, h = v[0:12], v[12:16], v[16:28], v[28] / N
        return ca.vertcat(*triple_integrator_step(x[0:4], x[4:8], x[8:12], j, h)) - x1

    def moment(v, P):       # v = (phi, alpha, beta1)
        return st.moment_residual(v[0], v[1], v[2], parts(P)["pat"])

    def start(v, P):        # v = x_0
        return ca.vertcat(v[0:4] - parts(P)["p_start"], v[4:12])

    def goal(v, P):         # v = x_N
        q = parts(P)
        return ca.vertcat(q["mask"] * (v[0:4] - q["p_goal"]), v[4:12])

    def stage_rows(v, P):   # v = (x_k, beta1_k)
        q = parts(P)
        return stage.fn(v[0:4], v[4:8], v[8:12], v[12], q["pat"], q["mu_eff"], q["sheet"],
                        q["lim"])[0]

    def joint_acc(v, P):    # v = (x_k, beta1_k, x_k+1, beta1_k+1, T)
        return joint_acceleration_rows(qdot(v[0:13], P), qdot(v[13:26], P), v[26] / N,
                                       parts(P)["lim"])

    def jerk_rows(v, P):    # v = j_phi of an interval
        pj = parts(P)["lim"][LIMIT_FIELDS.index("phi_jerk")]
        return ca.vertcat(v[0] / pj - 1, -v[0] / pj - 1)

    def phi_rows(v, P):     # v = phi
        pa = parts(P)["phi_abs"]
        return ca.vertcat(v[0] / pa - 1, -v[0] / pa - 1)

    def fold_rows(v, P):    # v = (phi, alpha)
        return ceiling_function()(v[0], v[1], parts(P)["fold"])

    def jerk_cost(v, P):    # v = (j_k, T)
        wj = parts(P)["weights"][1:5]
        return v[4] / N * ca.dot(wj, v[0:4] ** 2)

    def group(name, rows, index, objective=False):
        index = np.asarray(index)
        return BlockGroup(name, block_function(name, index.shape[1], n_p, rows), index,
                          objective)

    return [group("defects", defect, np.hstack([iX[:N], iU, iX[1:], iT])),
            group("moment", moment, np.hstack([iX[:, 2:4], iB])),
            group("start", start, iX[:1]),
            group("goal", goal, iX[N:]),
            group("stage", stage_rows, z),
            group("joint_acc", joint_acc, np.hstack([z[:N], z[1:], iT])),
            group("jerk", jerk_rows, iU[:, 2:3]),
            group("phi", phi_rows, iX[:, 2:3]),
            group("fold", fold_rows, iX[:, 2:4]),
            group("jerk_cost", jerk_cost, np.hstack([iU, iT]), objective=True)]


@dataclass(frozen=True)
class Weights:
    """Objective weights: ``w_time`` [1/s] on the duration, ``w_jerk`` on the integral of the
    squared jerk of (x_c, y_c, phi, alpha) [s^5/m^2, s^5/m^2, s^5/rad^2, s^5/rad^2]."""

    w_time: float = 1.0
    w_jerk: tuple[float, float, float, float] = (10.0, 10.0, 1.0, 0.05)

    def vector(self) -> np.ndarray:
        return np.array([self.w_time, *self.w_jerk], dtype=float)


@dataclass
class NLPSolution:
    """Raw NLP result: knots ``t`` (N+1,), ``x`` (N+1, 12), ``jerk`` (N, 4), ``beta1`` (N+1,),
    ``duration`` [s], IPOPT ``status``/``success``/``iterations``, ``solve_time_s`` and the
    constraint values ``g_stage`` (N+1, n_rows) with their ``names``."""

    t: np.ndarray
    x: np.ndarray
    jerk: np.ndarray
    beta1: np.ndarray
    duration: float
    success: bool
    status: str
    iterations: int
    solve_time_s: float
    objective: float
    g_stage: np.ndarray
    names: list[str]
    raw: dict = field(repr=False, default_factory=dict)


class RepositioningNLP:
    """The NLP for one bed geometry and ``n_intervals``; :meth:`solve` for each request."""

    def __init__(self, bed: Bed, n_intervals: int = DEFAULT_INTERVALS, solver: str = "ipopt",
                 solver_options: dict | None = None, compiled: bool | str | None = None,
                 progress=None):
        """``compiled``: the NLP's functions as C compiled once per bed and cached
        (:mod:`planner.nlp_codegen`; ``None``: :func:`planner.nlp_codegen.codegen_default`;
        ``"cached"``: the compiled library only if it is already in the cache, nothing is
        compiled), else (or when that fails: :attr:`codegen_status` says why) the expanded
        SX NLP, the reference. ``progress(msg)`` reports a compile."""
        t_build = time.perf_counter()
        self.bed = bed
        self.N = N = int(n_intervals)
        self.stage = StageConstraints(bed)
        self.solver_name = solver
        nlim = len(LIMIT_FIELDS) + 1
        params = nlp_parameters()
        pat, mu_eff, sheet, lim, p_start, p_goal, mask, phi_abs, weights, fold = params
        self._param_sizes = [int(s.numel()) for s in params]
        P = ca.vertcat(*params)

        X = ca.MX.sym("X", STATE, N + 1)
        U = ca.MX.sym("U", 4, N)
        B = ca.MX.sym("B", 1, N + 1)
        T = ca.MX.sym("T")
        h = T / N
        self._layout = {"X": (STATE, N + 1), "U": (4, N), "B": (1, N + 1)}
        w = ca.vertcat(ca.vec(X), ca.vec(U), ca.vec(B), T)

        # dynamics, mapped over intervals
        xs, js, hs = ca.SX.sym("x", STATE), ca.SX.sym("j", 4), ca.SX.sym("h")
        nxt = ca.vertcat(*triple_integrator_step(xs[0:4], xs[4:8], xs[8:12], js, hs))
        step = ca.Function("step", [xs, js, hs], [nxt]).map(N)
        defects = step(X[:, :N], U, ca.repmat(h, 1, N)) - X[:, 1:]

        # moment balance and stage constraints, mapped over knots
        bs = ca.SX.sym("b")
        pats = ca.SX.sym("pat", 6)
        moment = ca.Function("moment", [xs, bs, pats],
                             [st.moment_residual(xs[2], xs[3], bs, pats)]).map(N + 1)
        F = moment(X, B, ca.repmat(pat, 1, N + 1))
        stage = self.stage.fn.map(N + 1)
        stage_out = stage(X[0:4, :], X[4:8, :], X[8:12, :], B, ca.repmat(pat, 1, N + 1),
                          ca.repmat(mu_eff, 1, N + 1), ca.repmat(sheet, 1, N + 1),
                          ca.repmat(lim, 1, N + 1))
        G = stage_out[0]
        Qd = stage_out[2]
        qa, qb, hh = ca.SX.sym("qa", 4), ca.SX.sym("qb", 4), ca.SX.sym("hh")
        lims = ca.SX.sym("lim", nlim)
        acc_fn = ca.Function("joint_acc", [qa, qb, hh, lims],
                             [joint_acceleration_rows(qa, qb, hh, lims)]).map(N)
        A = acc_fn(Qd[:, :N], Qd[:, 1:], ca.repmat(h, 1, N), ca.repmat(lim, 1, N))
        phi_jerk = lim[LIMIT_FIELDS.index("phi_jerk")]
        jerk_rows = ca.vertcat(U[2, :] / phi_jerk - 1, -U[2, :] / phi_jerk - 1)
        phi_rows = ca.vertcat(X[2, :] / phi_abs - 1, -X[2, :] / phi_abs - 1)
        fold_rows = ceiling_function().map(N + 1)(X[2, :], X[3, :], ca.repmat(fold, 1, N + 1))

        eq = [ca.vec(defects), ca.vec(F), X[0:4, 0] - p_start, X[4:12, 0],
              mask * (X[0:4, N] - p_goal), X[4:12, N]]
        ineq = [ca.vec(G), ca.vec(A), ca.vec(jerk_rows), ca.vec(phi_rows), ca.vec(fold_rows)]
        g_full = ca.vertcat(*eq, *ineq)
        n_eq = int(sum(e.numel() for e in eq))
        n_ineq = int(sum(e.numel() for e in ineq))
        self._n_eq, self._n_ineq = n_eq, n_ineq
        self._n_stage = self.stage.size
        self.two_sided = TwoSidedRows(n_eq + n_ineq, self._row_pairs())
        self.g_full = g_full
        """The constraint vector with every row one-sided (``g_full <= 0`` for the
        inequalities): the layout of :attr:`lbg`, :attr:`ubg`, :meth:`violation` and the
        solution's ``g``; the solver's own rows are :attr:`two_sided`'s."""
        g = self.two_sided.rows(g_full)

        wj = ca.diag(weights[1:5])
        jerk_cost = ca.sum2(ca.sum1(U * ca.mtimes(wj, U))) * h
        f = weights[0] * T + jerk_cost

        from . import nlp_codegen

        if compiled is None:
            compiled = solver == "ipopt" and nlp_codegen.codegen_default()
        self.library: str | None = None
        self.codegen_status = "interpreted"
        self._nlp_def = {"x": w, "p": P, "f": f, "g": g}
        if compiled:
            self.library, self.codegen_status = nlp_codegen.compiled_library(
                bed, N, self._nlp_def, int(P.numel()), progress or (lambda msg: None),
                compile_missing=compiled != "cached",
                own_functions=self.structured_derivatives)
            if self.library is None and compiled != "cached" and progress is not None:
                progress(f"the NLP is not compiled ({self.codegen_status}): interpreted, "
                         "about 4 s to build in every process")
        self.compiled = self.library is not None

        opts = {"expand": EXPAND and not self.compiled, "print_time": False}
        if solver == "ipopt":
            opts["ipopt"] = dict(IPOPT_OPTIONS)
        else:
            from .errors import ParameterError

            raise ParameterError("solver", solver, "must be ipopt (fatrop needs the stage-wise "
                                 "layout of planner.nlp_fatrop.FatropRepositioningNLP)")
        if solver_options:
            opts.update(solver_options)
        if self.compiled:
            opts.pop("expand", None)
        self.solver = ca.nlpsol("repositioning", solver, self._nlp_source(), opts)
        self.opts = opts
        self.lbg = np.concatenate([np.zeros(n_eq), np.full(n_ineq, -np.inf)])
        self.ubg = np.zeros(n_eq + n_ineq)
        self.n_w = int(w.numel())
        self.build_time_s = time.perf_counter() - t_build
        self._warm: dict | None = None

    def _row_pairs(self) -> list[tuple[int, int]]:
        """The pairs of :func:`signed_pairs` in the one-sided layout of ``g``: of the stage
        rows of each knot, the joint-acceleration rows of each interval, the phi-jerk rows of
        each interval and the ``|phi|`` rows of each knot (:meth:`__init__`'s order)."""
        from .constraints import JOINT_ACC_NAMES

        N, ns, off = self.N, self._n_stage, self._n_eq
        out = [(off + k * ns + a, off + k * ns + b) for k in range(N + 1)
               for a, b in signed_pairs(self.stage.names)]
        off += ns * (N + 1)
        na = len(JOINT_ACC_NAMES)
        out += [(off + k * na + a, off + k * na + b) for k in range(N)
                for a, b in signed_pairs(JOINT_ACC_NAMES)]
        off += na * N
        out += [(off + 2 * k, off + 2 * k + 1) for k in range(N)]          # phi jerk
        off += 2 * N
        out += [(off + 2 * k, off + 2 * k + 1) for k in range(N + 1)]      # |phi|
        return out

    def structured_derivatives(self) -> dict:
        """``nlpsol`` options ``jac_g`` and ``hess_lag``: the constraint Jacobian and the
        Lagrangian's Hessian assembled block by block (:mod:`planner.nlp_blocks`, over the
        one-sided rows, then :attr:`two_sided`'s selection: its rows are a selection of
        those plus constants), what the compiled library holds."""
        from .nlp_blocks import hessian_function, jacobian_function

        groups = block_groups(self.stage, self.N, self._param_sizes)
        w, P, g = self._nlp_def["x"], self._nlp_def["p"], self._nlp_def["g"]
        jac_full = jacobian_function(groups, w, P, self.g_full)
        hess_full = hessian_function(groups, w, P)
        sel = self.two_sided.select
        jac = ca.Function("nlp_jac_g", [w, P], [g, ca.mtimes(sel, jac_full(w, P)[1])],
                          ["x", "p"], ["g", "jac_g_x"])
        lam_f, lam_g = ca.MX.sym("lam_f"), ca.MX.sym("lam_g", self.two_sided.n)
        hess = ca.Function("nlp_hess_l", [w, P, lam_f, lam_g],
                           [hess_full(w, P, lam_f, ca.mtimes(sel.T, lam_g))],
                           ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
        return {"jac_g": jac, "hess_lag": hess}

    # ------------------------------------------------------------------ packing
    def pack_params(self, *args) -> np.ndarray:
        """The parameter vector (:func:`pack_nlp_params`)."""
        return pack_nlp_params(self._param_sizes, *args)

    def pack(self, x: np.ndarray, jerk: np.ndarray, beta1: np.ndarray, duration: float) -> np.ndarray:
        """Decision vector from knots ``x`` (N+1, 12), ``jerk`` (N, 4), ``beta1`` (N+1,), T."""
        return np.concatenate([x.T.ravel(order="F"), jerk.T.ravel(order="F"),
                               np.asarray(beta1).ravel(), [duration]])

    def unpack(self, w: np.ndarray):
        N = self.N
        i = 0
        X = w[i:i + STATE * (N + 1)].reshape((N + 1, STATE))
        i += STATE * (N + 1)
        U = w[i:i + 4 * N].reshape((N, 4))
        i += 4 * N
        B = w[i:i + N + 1]
        i += N + 1
        return X, U, B, float(w[i])

    def bounds(self, duration_max: float = 600.0):
        """Variable bounds: beta1 in (pi/2, pi) (segment 1 points up-left) and
        ``0.5 s <= T <= duration_max``; everything else is bounded by constraints."""
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        nb0 = STATE * (self.N + 1) + 4 * self.N
        lbw[nb0:nb0 + self.N + 1] = np.pi / 2 + 1e-3
        ubw[nb0:nb0 + self.N + 1] = 1.5 * np.pi - 1e-3
        lbw[-1], ubw[-1] = 0.5, duration_max
        return lbw, ubw

    # ------------------------------------------------------------------ solve
    def stage_row_index(self, name: str, knot: int) -> int:
        """The index in ``g`` of the stage row ``name`` at ``knot`` (0 to N)."""
        if not 0 <= knot <= self.N:
            raise ValueError(f"knot {knot} outside 0..{self.N}")
        return self._n_eq + knot * self._n_stage + list(self.stage.names).index(name)

    def solve(self, params: np.ndarray, w0: np.ndarray, warm: dict | None = None,
              max_iter: int | None = None, free_rows=()) -> NLPSolution:
        """Solve from the initial guess ``w0``; ``warm`` (multipliers of an earlier solve)
        turns on IPOPT's warm start; ``max_iter`` (IPOPT only, not with ``warm``) caps the
        iterations below :data:`MAX_ITER` (a solver built once per cap, from the same NLP
        or compiled library). ``free_rows``: ``(name, knot)`` stage rows not imposed in this
        solve (for a knot whose pose the task pins, where the row is a constant: a re-plan
        that lowers a ceiling below the start's own, :func:`planner.strategies.optimal.tighten`)."""
        lbw, ubw = self.bounds()
        ubg = self.ubg
        if free_rows:
            ubg = ubg.copy()
            ubg[[self.stage_row_index(n, k) for n, k in free_rows]] = np.inf
        lbg_n, ubg_n = self.two_sided.bounds(self.lbg, ubg)
        args = dict(x0=w0, p=params, lbx=lbw, ubx=ubw, lbg=lbg_n, ubg=ubg_n)
        if warm is not None:
            args.update(lam_x0=warm["lam_x"], lam_g0=warm["lam_g"])
        t0 = time.perf_counter()
        if warm is not None and self.solver_name == "ipopt":
            solver = self._warm_solver()
        elif max_iter is not None and max_iter != MAX_ITER and self.solver_name == "ipopt":
            solver = self._capped_solver(int(max_iter))
        else:
            solver = self.solver
        with interruptible():     # a Ctrl-C inside IPOPT is not taken for a failed solve
            sol = solver(**args)
        dt = time.perf_counter() - t0
        stats = solver.stats()
        w = np.asarray(sol["x"]).ravel()
        X, U, B, T = self.unpack(w)
        g = self.two_sided.full(np.asarray(sol["g"]).ravel())
        n_rows = self._n_stage
        G = g[self._n_eq:self._n_eq + n_rows * (self.N + 1)].reshape((self.N + 1, n_rows))
        return NLPSolution(
            t=np.linspace(0.0, T, self.N + 1), x=X, jerk=U, beta1=B, duration=T,
            success=bool(stats.get("success", False)), status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)), solve_time_s=dt,
            objective=float(sol["f"]), g_stage=G, names=list(self.stage.names),
            raw={"w": w, "lam_x": np.asarray(sol["lam_x"]).ravel(),
                 "lam_g": np.asarray(sol["lam_g"]).ravel(), "g": g})

    def solution_at(self, w: np.ndarray, params: np.ndarray, like: NLPSolution) -> NLPSolution:
        """The :class:`NLPSolution` at the decision vector ``w`` for ``params``: its constraint
        values evaluated here, the solver figures (status, iterations, time) of ``like``.
        Its ``raw`` has ``w`` and ``g`` but no multipliers (no warm start from it)."""
        if not hasattr(self, "_fg"):
            d = self._nlp_def
            self._fg = ca.Function("fg", [d["x"], d["p"]], [d["f"], self.g_full])
        f, g = (np.asarray(v).ravel() for v in self._fg(w, params))
        X, U, B, T = self.unpack(w)
        n_rows = self._n_stage
        G = g[self._n_eq:self._n_eq + n_rows * (self.N + 1)].reshape((self.N + 1, n_rows))
        return NLPSolution(
            t=np.linspace(0.0, T, self.N + 1), x=X, jerk=U, beta1=B, duration=T,
            success=like.success, status=like.status, iterations=like.iterations,
            solve_time_s=like.solve_time_s, objective=float(f[0]), g_stage=G,
            names=list(self.stage.names), raw={"w": w, "g": g})

    def violation(self, g: np.ndarray) -> float:
        """Largest violation of the constraints ``lbg <= g <= ubg`` [-]."""
        return float(np.max(np.maximum(self.lbg - g, g - self.ubg), initial=0.0))

    def _capped_solver(self, max_iter: int):
        """The solver with IPOPT's iterations capped at ``max_iter`` (built once per cap)."""
        capped = self.__dict__.setdefault("_capped", {})
        if max_iter not in capped:
            opts = {k: (dict(v, max_iter=max_iter) if k == "ipopt" else v)
                    for k, v in self.opts.items()}
            capped[max_iter] = ca.nlpsol(f"repositioning_{max_iter}", "ipopt",
                                         self._nlp_source(), opts)
        return capped[max_iter]

    def _warm_solver(self):
        if self._warm is None:
            opts = {"print_time": False,
                    "ipopt": {**IPOPT_OPTIONS, "warm_start_init_point": "yes",
                              "warm_start_bound_push": 1e-8, "warm_start_mult_bound_push": 1e-8,
                              "warm_start_slack_bound_push": 1e-8, "mu_init": 1e-5}}
            if not self.compiled:
                opts["expand"] = True
            self._warm = {"solver": ca.nlpsol("repositioning_warm", "ipopt", self._nlp_source(),
                                              opts)}
        return self._warm["solver"]

    def _nlp_dict(self):
        return self._nlp_def

    def _nlp_source(self):
        """What ``nlpsol`` is built on: the compiled library's path, else the NLP dict."""
        return self.library if self.compiled else self._nlp_def
