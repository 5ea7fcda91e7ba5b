"""The repositioning NLP of :mod:`planner.nlp`, laid out stage-wise for fatrop.

The same optimisation problem as :class:`planner.nlp.RepositioningNLP` (same objective,
same constraints, same parameter vector: :meth:`FatropRepositioningNLP.pack_params` is
the same layout), re-arranged so that CasADi's fatrop interface can detect the optimal
control structure by itself (``structure_detection='auto'``):

* decision variables ordered ``x_0, u_0, x_1, u_1, ..., x_N`` with the stage state
  ``x_k = (p_k, pdot_k, pacc_k, beta1_k, T_k)`` (14; lifted: 18, with ``qd_prev_k``
  below) and the control ``u_k = (j_k, beta1_next_k)`` (5); the free final time is a
  state kept constant by its dynamics ``T_{k+1} = T_k`` and ``beta1`` a state set by a
  control, ``beta1_{k+1} = beta1_next_k``;
* constraints ordered stage by stage: the gap ``x_{k+1} - F(x_k, u_k)`` of interval ``k``
  (``x_{k+1}`` with coefficient +1, as the interface demands), then the path
  constraints of stage ``k`` (functions of ``x_k, u_k`` only), and finally the path
  constraints of the last stage ``N``. The interface (casadi ``fatrop_interface.cpp``)
  requires the very first row to be a gap-closing row, so the gap of interval ``k``
  precedes the path rows of stage ``k``;
* the joint-acceleration rows of interval ``k`` couple the knots ``k`` and ``k + 1`` in
  :mod:`planner.nlp`. Two equivalent stage-wise forms (``lift_joint_rates``):

  - lifted (default): the joint rates of the previous knot are 4 more states,
    ``qd_prev_{k+1} = qdot(x_k)`` by the dynamics (``qd_prev_0 = 0``, pinned
    and unused), and the
    rows of interval ``k`` are imposed at stage ``k + 1`` as
    ``(qdot(x_{k+1}) - qd_prev_{k+1}) / h``: the rates are evaluated once per knot;
  - substituted: the rows of interval ``k`` as functions of ``(x_k, u_k)`` through
    ``x_{k+1} = F(x_k, u_k)`` (exact wherever the gaps are closed); no extra variables,
    but every stage evaluates the joint rates twice and its Hessian block is much denser
    (about 4x slower derivatives, see the benchmark figures in the report);
* the objective ``w_time T_0 + sum_k (T_k / N) j_k^T W_jerk j_k`` is stage-wise too.

Stage path rows (``k < N``): moment balance (=), :func:`planner.constraints.stage_constraints`
(<=), joint accelerations (<=; of interval ``k - 1`` lifted, of interval ``k`` substituted),
``|j_phi| <= phi_jerk`` (<=), ``|phi| <= phi_abs_max`` (<=); stage 0 adds the start pose at
rest (=, and ``qd_prev_0 = 0`` lifted). Stage ``N``: moment balance, stage constraints,
(lifted: joint accelerations of interval ``N - 1``), ``|phi|`` rows, goal (``goal_mask``)
and rest (=). Variable bounds: ``beta1_k`` in (pi/2 + 1e-3, 3 pi/2 - 1e-3) at every knot,
``0.5 <= T_0 <= 600``.

:meth:`FatropRepositioningNLP.from_ipopt_layout` converts a decision vector of
:class:`RepositioningNLP` (e.g. :func:`planner.guess.initial_guess`) and
:meth:`to_ipopt_layout` converts back, so :meth:`solve` takes the same initial guess and
returns a :class:`planner.nlp.NLPSolution` in the same layout.

fatrop defaults here: ``tol`` 1e-8 and ``tol_acceptable`` 1e-6 (IPOPT's ``tol`` /
``acceptable_tol`` in :mod:`planner.nlp`; fatrop 1.1 rejects ``acceptable_tol``),
``max_iter`` 500, ``mu_init`` 1e-4 (18 iterations on the default turn instead of 25 with
fatrop's 0.1).
"""

from __future__ import annotations

import time

import casadi as ca
import numpy as np

from .constraints import LIMIT_FIELDS, StageConstraints, joint_acceleration_rows
from .fold import FOLD_NODES, ceiling
from .interrupts import interruptible
from .model import statics as st
from .nlp import (
    DEFAULT_INTERVALS,
    EXPAND,
    STATE,
    NLPSolution,
    nlp_parameters,
    pack_nlp_params,
    triple_integrator_step,
)
from .params import Bed

NU = 4 + 1
"""Stage control: jerk (4), beta1 at the next knot."""
I_BETA, I_T, I_QD = STATE, STATE + 1, STATE + 2
"""Indices in the stage state of beta1, T and (lifted variant) the previous joint rates."""


class FatropRepositioningNLP:
    """:class:`planner.nlp.RepositioningNLP` for fatrop: one bed geometry and
    ``n_intervals``; :meth:`solve` for each request.

    ``lift_joint_rates`` (default True) carries the joint rates of the previous knot as 4
    more states, ``qd_prev_{k+1} = qdot(x_k)`` by the dynamics and ``qd_prev_0 = 0``, and
    imposes the joint-acceleration rows of interval ``k`` at stage ``k + 1`` as
    ``(qdot(x_{k+1}) - qd_prev_{k+1}) / h``; False writes them as functions of
    ``(x_k, u_k)`` through ``x_{k+1} = F(x_k, u_k)`` instead (no extra variables, the
    joint rates at a knot evaluated twice, derivatives about 4x slower). Both are the
    NLP of :class:`RepositioningNLP` (the extra states are defined by equalities).

    ``fatrop_options`` update the defaults passed to fatrop (``max_iter`` 500, ``tol``
    1e-8, ``tol_acceptable`` 1e-6, ``mu_init`` 1e-4, ``print_level`` 0).

    ``compiled`` (True; ``"cached"``: only if already in the cache) hands fatrop the
    un-expanded (MX) NLP's functions as C compiled once per bed and cached
    (:func:`planner.nlp_codegen.compiled_library`, keyed also by this file), with the stage
    sizes given (``structure_detection = manual``: :attr:`ng` per stage, ``nx`` and ``nu``)
    since a library has no symbols to detect them in; without a compiler, or when that
    fails (:attr:`codegen_status` says why), the expanded SX NLP. Measured at 30 knots:
    12 MB of C, gcc -O1 about 50 s once.
    """

    def __init__(self, bed: Bed, n_intervals: int = DEFAULT_INTERVALS, solver_options: dict | None = None,
                 fatrop_options: dict | None = None, lift_joint_rates: bool = True,
                 compiled: bool | str = False, progress=None):
        t_build = time.perf_counter()
        self.bed = bed
        self.N = N = int(n_intervals)
        self.lifted = bool(lift_joint_rates)
        self.nx = nx = STATE + 2 + (4 if self.lifted else 0)
        self.nu = nu = NU
        self.stage = StageConstraints(bed)
        self.solver_name = "fatrop"
        nlim = len(LIMIT_FIELDS) + 1
        n_stage = self.stage.size
        self._n_stage = n_stage

        # parameters: the same layout as RepositioningNLP
        params = nlp_parameters()
        pat, mu_eff, sheet, lim, p_start, p_goal, mask, phi_abs, weights, fold = params
        self._param_sizes = [int(s.numel()) for s in params]
        P = ca.vertcat(*params)

        # decision variables x_0, u_0, ..., x_{N-1}, u_{N-1}, x_N
        Z = ca.MX.sym("Z", nx + nu, N)
        XN = ca.MX.sym("XN", nx)
        w = ca.vertcat(ca.vec(Z), XN)
        X = ca.horzcat(Z[:nx, :], XN)          # (nx, N+1)
        XK, UK = Z[:nx, :], Z[nx:, :]          # (nx, N), (nu, N)

        # ---- one stage, symbolically (SX): x_next = F(x, u) and the path rows
        xs, us = ca.SX.sym("x", nx), ca.SX.sym("u", nu)
        pats, mus, sheets = ca.SX.sym("pat", 6), ca.SX.sym("mu_eff"), ca.SX.sym("sheet", 2)
        lims, phiabs_s = ca.SX.sym("lim", nlim), ca.SX.sym("phi_abs")
        gs, masks, wjs = ca.SX.sym("p_goal", 4), ca.SX.sym("mask", 4), ca.SX.sym("wj", 4)
        folds = ca.SX.sym("fold", len(FOLD_NODES))
        pars = [pats, mus, sheets, lims, phiabs_s, folds]

        def knot(x):
            """Moment balance (1 row), stage constraints (n_stage), |phi| rows and the fold's
            alpha ceiling (3), qdot."""
            moment = st.moment_residual(x[2], x[3], x[I_BETA], pats)
            out = self.stage.fn(x[0:4], x[4:8], x[8:12], x[I_BETA], pats, mus, sheets, lims)
            phi_rows = ca.vertcat(x[2] / phiabs_s - 1, -x[2] / phiabs_s - 1,
                                  x[3] - ceiling(x[2], folds))
            return moment, out[0], phi_rows, out[2]

        js, hs = us[0:4], xs[I_T] / N
        p_, v_, a_ = xs[0:4], xs[4:8], xs[8:12]
        moment_k, g_k, phi_k, qd_k = knot(xs)
        nxt = [*triple_integrator_step(p_, v_, a_, js, hs), us[4], xs[I_T]]
        if self.lifted:
            nxt.append(qd_k)
        nxt = ca.vertcat(*nxt)
        phi_jerk = lims[LIMIT_FIELDS.index("phi_jerk")]
        jerk_k = ca.vertcat(us[2] / phi_jerk - 1, -us[2] / phi_jerk - 1)
        n_acc = 8
        if self.lifted:
            # rows of the interval ending at this knot; none at knot 0
            acc_in = joint_acceleration_rows(xs[I_QD:I_QD + 4], qd_k, hs, lims)
            path_first = ca.vertcat(moment_k, g_k, jerk_k, phi_k, xs[I_QD:I_QD + 4])
            eq_first = [True] + [False] * (n_stage + 5) + [True] * 4
            path_mid = ca.vertcat(moment_k, g_k, acc_in, jerk_k, phi_k)
            path_last = ca.vertcat(moment_k, g_k, acc_in, phi_k, masks * (xs[0:4] - gs), xs[4:12])
            eq_last = [True] + [False] * (n_stage + n_acc + 3) + [True] * 12
        else:
            # rows of the interval starting at this knot, x_{k+1} = F(x_k, u_k) substituted
            _, _, _, qd_next = knot(nxt)
            acc_out = joint_acceleration_rows(qd_k, qd_next, hs, lims)
            path_first = path_mid = ca.vertcat(moment_k, g_k, acc_out, jerk_k, phi_k)
            eq_first = [True] + [False] * (n_stage + n_acc + 5)
            path_last = ca.vertcat(moment_k, g_k, phi_k, masks * (xs[0:4] - gs), xs[4:12])
            eq_last = [True] + [False] * (n_stage + 3) + [True] * 12
        eq_mid = [True] + [False] * (n_stage + n_acc + 5)
        assert len(eq_mid) == path_mid.numel() and len(eq_first) == path_first.numel()
        cost = hs * ca.sum1(wjs * js ** 2)
        self.F = ca.Function("F", [xs, us, *pars], [nxt])
        stage_fn = ca.Function("stage", [xs, us, *pars, wjs], [nxt, path_mid, cost])
        first_fn = ca.Function("stage_0", [xs, us, *pars], [path_first])
        last_fn = ca.Function("stage_N", [xs, *pars, gs, masks], [path_last])

        # ---- over the horizon
        rep = lambda v, n=N: ca.repmat(v, 1, n)  # noqa: E731
        nxt_all, path_all, cost_all = stage_fn.map(N)(
            XK, UK, rep(pat), rep(mu_eff), rep(sheet), rep(lim), rep(phi_abs), rep(fold),
            rep(weights[1:5]))
        gaps = X[:, 1:] - nxt_all                                                # (nx, N)
        start = ca.vertcat(X[0:4, 0] - p_start, X[4:12, 0])
        if self.lifted:
            first = first_fn(XK[:, 0], UK[:, 0], pat, mu_eff, sheet, lim, phi_abs, fold)
        else:
            first = path_all[:, 0]
        last = last_fn(XN, pat, mu_eff, sheet, lim, phi_abs, fold, p_goal, mask)
        blocks = ca.vertcat(gaps[:, 1:], path_all[:, 1:])                       # (nx+n_path, N-1)
        g = ca.vertcat(gaps[:, 0], first, start, ca.vec(blocks), last)
        equality = ([True] * nx + eq_first + [True] * 12
                    + ([True] * nx + eq_mid) * (N - 1) + eq_last)
        assert len(equality) == int(g.numel())
        self.equality = equality
        self.lbg = np.where(equality, 0.0, -np.inf)
        self.ubg = np.zeros(len(equality))
        self._stage_fn = stage_fn

        f = weights[0] * X[I_T, 0] + ca.sum2(cost_all)

        fatrop = {"print_level": 0, "max_iter": 500, "tol": 1e-8, "tol_acceptable": 1e-6,
                  "mu_init": 1e-4}
        fatrop.update(fatrop_options or {})
        opts = {"expand": EXPAND, "print_time": False, "structure_detection": "auto",
                "equality": equality, "fatrop": fatrop}
        if solver_options:
            opts.update(solver_options)
        self._nlp_def = {"x": w, "p": P, "f": f, "g": g}
        # the stage sizes, as fatrop's structure detection finds them: stage 0's path rows
        # with the start pose, the middle stages', the last stage's (goal and rest)
        self.ng = [len(eq_first) + 12] + [len(eq_mid)] * (N - 1) + [len(eq_last)]
        assert N * nx + sum(self.ng) == len(equality)
        from . import nlp_codegen

        self.library: str | None = None
        self.codegen_status = "interpreted"
        if compiled:
            self.library, self.codegen_status = nlp_codegen.compiled_library(
                bed, N, self._nlp_def, int(P.numel()), progress or (lambda msg: None),
                compile_missing=compiled != "cached", solver="fatrop",
                solver_options={"structure_detection": "auto", "equality": equality})
        self.compiled = self.library is not None
        if self.compiled:
            # the library has no symbols to detect the structure in: it is given (manual)
            opts = {**{k: v for k, v in opts.items() if k != "expand"},
                    "structure_detection": "manual", "N": N, "nx": [nx] * (N + 1),
                    "nu": [nu] * N + [0], "ng": self.ng}
        self.opts = opts
        self.solver = ca.nlpsol("repositioning_fatrop", "fatrop",
                                self.library if self.compiled else self._nlp_def, opts)
        self.n_w = int(w.numel())
        self.build_time_s = time.perf_counter() - t_build

    # ------------------------------------------------------------------ packing
    def pack_params(self, *args) -> np.ndarray:
        """The parameter vector, the layout of :meth:`RepositioningNLP.pack_params`."""
        return pack_nlp_params(self._param_sizes, *args)

    def _split_params(self, params):
        sizes = np.cumsum([0] + self._param_sizes)
        return [np.asarray(params[sizes[i]:sizes[i + 1]], float) for i in range(len(sizes) - 1)]

    def pack(self, x: np.ndarray, jerk: np.ndarray, beta1: np.ndarray, duration: float,
             params: np.ndarray | None = None) -> np.ndarray:
        """Stage-wise decision vector from knots ``x`` (N+1, 12), ``jerk`` (N, 4),
        ``beta1`` (N+1,) and the duration (the lifted variant needs ``params`` to fill in
        the joint rates)."""
        N = self.N
        beta1 = np.asarray(beta1, float).ravel()
        cols = [x, beta1, np.full(N + 1, float(duration))]
        if self.lifted:
            if params is None:
                raise ValueError("the lifted variant needs params to pack a decision vector")
            qd = self.joint_rates(x, beta1, params)
            cols.append(np.vstack([np.zeros((1, 4)), qd[:-1]]))
        Xs = np.column_stack(cols)                                               # (N+1, nx)
        Us = np.column_stack([jerk, beta1[1:]])                                  # (N, nu)
        return np.concatenate([np.hstack([Xs[:N], Us]).ravel(), Xs[N]])

    def unpack(self, w: np.ndarray):
        """``(x (N+1, 12), jerk (N, 4), beta1 (N+1,), T)`` from a stage-wise vector."""
        N, nx, nu = self.N, self.nx, self.nu
        w = np.asarray(w, float).ravel()
        ZU = w[:(nx + nu) * N].reshape((N, nx + nu))
        Xs = np.vstack([ZU[:, :nx], w[(nx + nu) * N:][None, :]])
        return Xs[:, :STATE], ZU[:, nx:nx + 4], Xs[:, I_BETA], float(Xs[0, I_T])

    def from_ipopt_layout(self, w_ipopt: np.ndarray,
                          params: np.ndarray | None = None) -> np.ndarray:
        """A :class:`RepositioningNLP` decision vector (``vec(X), vec(U), B, T``) in the
        stage-wise layout."""
        N = self.N
        w_ipopt = np.asarray(w_ipopt, float).ravel()
        i = STATE * (N + 1)
        X = w_ipopt[:i].reshape((N + 1, STATE))
        U = w_ipopt[i:i + 4 * N].reshape((N, 4))
        B = w_ipopt[i + 4 * N:i + 4 * N + N + 1]
        return self.pack(X, U, B, float(w_ipopt[-1]), params)

    def to_ipopt_layout(self, w: np.ndarray) -> np.ndarray:
        """The stage-wise vector ``w`` in the :class:`RepositioningNLP` layout."""
        X, U, B, T = self.unpack(w)
        return np.concatenate([X.ravel(), U.ravel(), B, [T]])

    def bounds(self, duration_max: float = 600.0):
        """Variable bounds, those of :meth:`RepositioningNLP.bounds`: beta1 at every knot,
        ``0.5 s <= T <= duration_max`` (on ``T_0``; the others equal it)."""
        lbw = np.full(self.n_w, -np.inf)
        ubw = np.full(self.n_w, np.inf)
        for k in range(self.N + 1):
            i = k * (self.nx + self.nu) + I_BETA
            lbw[i], ubw[i] = np.pi / 2 + 1e-3, 1.5 * np.pi - 1e-3
        lbw[I_T], ubw[I_T] = 0.5, duration_max
        return lbw, ubw

    # ------------------------------------------------------------------ solve
    def solve(self, params: np.ndarray, w0: np.ndarray, ipopt_layout: bool = True) -> NLPSolution:
        """Solve from the initial guess ``w0`` (a :class:`RepositioningNLP` decision vector
        such as :func:`planner.guess.initial_guess`, unless ``ipopt_layout`` is False).
        The result's ``raw['w']`` is in the :class:`RepositioningNLP` layout,
        ``raw['w_stage']`` in the stage-wise one."""
        params = np.asarray(params, float).ravel()
        w0 = self.from_ipopt_layout(w0, params) if ipopt_layout else np.asarray(w0, float)
        lbw, ubw = self.bounds()
        t0 = time.perf_counter()
        with interruptible():
            sol = self.solver(x0=w0, p=params, lbx=lbw, ubx=ubw, lbg=self.lbg, ubg=self.ubg)
        dt = time.perf_counter() - t0
        stats = self.solver.stats()
        w = np.asarray(sol["x"]).ravel()
        X, U, B, T = self.unpack(w)
        return NLPSolution(
            t=np.linspace(0.0, T, self.N + 1), x=X, jerk=U, beta1=B, duration=T,
            success=bool(stats.get("success", False)), status=str(stats.get("return_status", "")),
            iterations=int(stats.get("iter_count", -1)), solve_time_s=dt,
            objective=float(sol["f"]), g_stage=self.stage_rows(X, B, params),
            names=list(self.stage.names),
            raw={"w": self.to_ipopt_layout(w), "w_stage": w,
                 "lam_x": np.asarray(sol["lam_x"]).ravel(),
                 "lam_g": np.asarray(sol["lam_g"]).ravel(),
                 "g": np.asarray(sol["g"]).ravel(), "stats": stats})

    def _stage_out(self, X: np.ndarray, B: np.ndarray, params: np.ndarray):
        pat, mu, sheet, lim = self._split_params(params)[:4]
        n = X.shape[0]
        tile = lambda v: np.tile(np.asarray(v, float).reshape(-1, 1), (1, n))  # noqa: E731
        return self.stage.numeric.map(n)(X[:, 0:4].T, X[:, 4:8].T, X[:, 8:12].T,
                                    np.asarray(B, float).reshape(1, -1),
                                    tile(pat), tile(mu), tile(sheet), tile(lim))

    def stage_rows(self, X: np.ndarray, B: np.ndarray, params: np.ndarray) -> np.ndarray:
        """:func:`planner.constraints.stage_constraints` at every knot, (N+1, n_rows)."""
        return np.asarray(self._stage_out(X, B, params)[0]).T

    def joint_rates(self, X: np.ndarray, B: np.ndarray, params: np.ndarray) -> np.ndarray:
        """Joint rates ``qdot`` at every knot, (N+1, 4)."""
        return np.asarray(self._stage_out(X, B, params)[2]).T

    def structure(self) -> dict:
        """The OCP structure fatrop detected (``N``, ``nx``, ``nu``, ``ng``; after a solve)."""
        s = self.solver.stats()
        return {k: s.get(k) for k in ("N", "nx", "nu", "ng")}
