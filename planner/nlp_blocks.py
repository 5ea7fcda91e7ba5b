"""The NLP as blocks, and its derivatives assembled block by block.

Every constraint row and every objective term of :class:`planner.nlp.RepositioningNLP`
depends on a few decision variables only: those of one knot (the moment balance, the
stage constraints, the ``|phi|`` and fold rows), of one interval (its dynamics defect, its
joint accelerations, its jerk rows and jerk cost) or of the ends (start and goal at rest).
A :class:`BlockGroup` is one such kind of block: a small SX function
``rows = fn(v, P)`` of its local variables ``v`` (gathered from the decision vector ``w``
by an index table, one row of it per block) and the whole parameter vector ``P``, applied
to every block. The groups lay out the NLP's constraint vector, each group block by block
(:func:`constraint_vector`: ``vec`` of a ``rows x blocks`` matrix, the order the NLP builds
``g`` in; a test compares the two to the bit, and each load of the compiled library checks
the Jacobian against central differences of the NLP's own ``g``), and its objective's
non-linear terms (the objective groups, summed).

The derivatives IPOPT asks for each iteration are assembled from the blocks' own:

* the constraint Jacobian ``dg/dw``: each group's ``d rows / d v`` (symbolic, on the SX
  block), mapped over its blocks, and its nonzeros scattered to their rows and columns
  (:func:`jacobian_function`);
* the Hessian of the Lagrangian ``lam_f f + lam_g^T g`` (upper triangle): each group's
  ``d^2 (lam_b^T rows_b) / d v^2`` with that block's multipliers ``lam_b``, mapped, and
  the blocks' entries summed where they share variables (a knot's state is in the two
  intervals next to it and in its own knot block; the duration ``T`` in every interval)
  (:func:`hessian_function`).

The same numbers as CasADi's own derivatives of the whole MX graph (a test compares them
to 1e-9), computed in far fewer operations: CasADi differentiates the MX NLP by coloured
forward-over-reverse sweeps through every block, one sweep per colour (measured at 30
knots, compiled: its Hessian 2.5 ms and Jacobian 1.9 ms a call; the stage block's own
Hessian, 22 000 operations, mapped over 31 knots, 0.8 ms). They are what the compiled NLP
(:mod:`planner.nlp_codegen`) hands IPOPT; the interpreted path keeps CasADi's derivatives
of the expanded NLP, the reference.
"""

from __future__ import annotations

from dataclasses import dataclass

import casadi as ca
import numpy as np


@dataclass(frozen=True)
class BlockGroup:
    """One kind of block: ``fn(v [n_local], P [n_p]) -> rows [r]`` (SX), applied to the
    local variables ``w[index[b]]`` of each block ``b`` (``index``: (blocks, n_local) into
    the decision vector). ``objective``: the rows (one per block) are terms of the
    objective, summed, not constraint rows."""

    name: str
    fn: ca.Function
    index: np.ndarray
    objective: bool = False

    def __post_init__(self):
        idx = np.asarray(self.index, dtype=np.int64)
        if idx.ndim != 2 or idx.shape[1] != self.fn.size1_in(0):
            raise ValueError(f"block group {self.name}: index of shape {idx.shape}, "
                             f"expected (blocks, {self.fn.size1_in(0)})")
        if any(len(set(r)) != len(r) for r in idx.tolist()):
            raise ValueError(f"block group {self.name}: a block names one variable twice")
        object.__setattr__(self, "index", idx)

    @property
    def blocks(self) -> int:
        return int(self.index.shape[0])

    @property
    def rows(self) -> int:
        """Rows of one block."""
        return int(self.fn.size1_out(0))

    def mapped(self, fn: ca.Function) -> ca.Function:
        """``fn`` (of ``v``, ``P`` and more) over every block, ``P`` shared."""
        return fn.map(f"{fn.name()}_{self.blocks}", "serial", self.blocks, [1], [])

    def local(self, w: ca.MX) -> ca.MX:
        """The local variables of every block, (n_local, blocks)."""
        return ca.reshape(w[self.index.ravel().tolist()], self.index.shape[1], self.blocks)


def block_function(name: str, n_local: int, n_p: int, rows) -> ca.Function:
    """The SX block function ``name(v [n_local], P [n_p]) -> rows(v, P)``; ``rows`` a
    callable of the two SX symbols."""
    v, P = ca.SX.sym("v", n_local), ca.SX.sym("P", n_p)
    return ca.Function(name, [v, P], [ca.vec(rows(v, P))])


def constraint_groups(groups) -> list[BlockGroup]:
    return [g for g in groups if not g.objective]


def row_offsets(groups) -> list[int]:
    """The first row of each constraint group in ``g``."""
    out, n = [], 0
    for g in constraint_groups(groups):
        out.append(n)
        n += g.rows * g.blocks
    return out


def constraint_vector(groups, w: ca.MX, P: ca.MX) -> ca.MX:
    """``g``: each constraint group's rows, block by block, in the order of ``groups``."""
    return ca.vertcat(*(ca.vec(g.mapped(g.fn)(g.local(w), P)) for g in constraint_groups(groups)))


def objective_terms(groups, w: ca.MX, P: ca.MX) -> ca.MX:
    """The sum of the objective groups' terms over their blocks."""
    terms = [ca.sum2(g.mapped(g.fn)(g.local(w), P)) for g in groups if g.objective]
    return ca.sum1(ca.vertcat(*terms)) if terms else ca.MX(0)


def _nonzeros(expr: ca.SX) -> ca.SX:
    return ca.vertcat(*expr.nonzeros()) if expr.nnz() else ca.SX(0, 1)


def jacobian_function(groups, w: ca.MX, P: ca.MX, g: ca.MX) -> ca.Function:
    """``nlp_jac_g(x, p) -> (g, dg/dx)`` in IPOPT's calling convention (the ``jac_g`` option
    of ``nlpsol``): ``g`` the NLP's own constraint vector, its Jacobian assembled from the
    blocks' (the module docstring). The blocks must lay out ``g``'s rows
    (:func:`constraint_vector`); the compiled library's check compares this Jacobian with
    central differences of that ``g`` (:func:`planner.nlp_codegen.derivatives_agree`)."""
    n_w = int(w.numel())
    offsets = row_offsets(groups)
    rows, cols, parts = [], [], []
    for grp, off in zip(constraint_groups(groups), offsets):
        v, Ps = ca.SX.sym("v", grp.fn.size1_in(0)), ca.SX.sym("P", grp.fn.size1_in(1))
        jac = ca.jacobian(grp.fn(v, Ps), v)
        ri, ci = (np.asarray(a, dtype=np.int64) for a in jac.sparsity().get_triplet())
        if not len(ri):
            continue
        jf = ca.Function(f"jac_{grp.name}", [v, Ps], [_nonzeros(jac)])
        b = np.arange(grp.blocks)[:, None]
        rows.append((off + grp.rows * b + ri[None, :]).ravel())
        cols.append(grp.index[:, ci].ravel())     # block-major, as vec(nnz x blocks) is
        parts.append(ca.vec(grp.mapped(jf)(grp.local(w), P)))
    r, c = np.concatenate(rows), np.concatenate(cols)
    order = np.lexsort((r, c))                  # CasADi's column-major nonzero order
    n_g = sum(b.rows * b.blocks for b in constraint_groups(groups))
    if n_g != g.numel():
        raise ValueError(f"the blocks lay out {n_g} rows, the NLP has {g.numel()}")
    sp = ca.Sparsity.triplet(n_g, n_w, r[order].tolist(), c[order].tolist())
    if sp.nnz() != len(r):
        raise ValueError("two blocks claim one entry of the constraint Jacobian")
    vals = ca.vertcat(*parts)
    jac = ca.MX(sp, vals[order.tolist()])
    return ca.Function("nlp_jac_g", [w, P], [g, jac], ["x", "p"], ["g", "jac_g_x"])


def hessian_function(groups, w: ca.MX, P: ca.MX) -> ca.Function:
    """``nlp_hess_l(x, p, lam_f, lam_g) -> triu(d^2/dx^2 (lam_f f + lam_g^T g))``, assembled
    from the blocks' (the module docstring), in IPOPT's calling convention (the
    ``hess_lag`` option of ``nlpsol``). The objective's linear terms have no Hessian."""
    n_w = int(w.numel())
    lam_f = ca.MX.sym("lam_f")
    n_g = sum(g.rows * g.blocks for g in constraint_groups(groups))
    lam_g = ca.MX.sym("lam_g", n_g)
    offsets = dict(zip((g.name for g in constraint_groups(groups)), row_offsets(groups)))
    rows, cols, parts = [], [], []
    for g in groups:
        v, Ps = ca.SX.sym("v", g.fn.size1_in(0)), ca.SX.sym("P", g.fn.size1_in(1))
        lam = ca.SX.sym("lam", g.rows)
        hess = ca.hessian(ca.dot(lam, g.fn(v, Ps)), v)[0]
        ri, ci = (np.asarray(a, dtype=np.int64) for a in hess.sparsity().get_triplet())
        gi, gj = g.index[:, ri], g.index[:, ci]          # (blocks, entries), global
        upper = gi[0] <= gj[0]
        if not np.all((gi <= gj) == upper[None, :]):
            raise ValueError(f"block group {g.name}: its blocks order their variables "
                             "differently")
        if not upper.any():
            continue
        keep = np.flatnonzero(upper)
        sel = ca.vertcat(*[hess[int(ri[e]), int(ci[e])] for e in keep])
        hf = ca.Function(f"hess_{g.name}", [v, Ps, lam], [sel])
        if g.objective:
            lam_blocks = ca.repmat(lam_f, g.rows, g.blocks)
        else:
            off = offsets[g.name]
            lam_blocks = ca.reshape(lam_g[off:off + g.rows * g.blocks], g.rows, g.blocks)
        mapped = hf.map(f"hess_{g.name}_{g.blocks}", "serial", g.blocks, [1], [])
        parts.append(ca.vec(mapped(g.local(w), P, lam_blocks)))
        rows.append(gi[:, keep].ravel())
        cols.append(gj[:, keep].ravel())
    r, c = np.concatenate(rows), np.concatenate(cols)
    pairs, inverse = np.unique(np.stack([c, r], axis=1), axis=0, return_inverse=True)
    inverse = np.asarray(inverse).ravel()
    # pairs sorted by (column, row): CasADi's nonzero order; S sums the entries of each
    sp = ca.Sparsity.triplet(n_w, n_w, pairs[:, 1].tolist(), pairs[:, 0].tolist())
    S = ca.DM(ca.Sparsity.triplet(len(pairs), len(r), inverse.tolist(),
                                  list(range(len(r)))), 1.0)
    hess = ca.MX(sp, ca.mtimes(S, ca.vertcat(*parts)))
    return ca.Function("nlp_hess_l", [w, P, lam_f, lam_g], [hess],
                       ["x", "p", "lam_f", "lam_g"], ["triu_hess_gamma_x_x"])
