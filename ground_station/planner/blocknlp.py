"""A block-structured NLP for IPOPT, with derivatives generated per block, not per problem.

Direct transcription gives thousands of copies of one small function (an RK2 step, a cost
term). CasADi's default route (one big expression, ``expand``, then Jacobian and Hessian of
the whole graph) costs tens of seconds of set-up at N = 1000 and scales with N. Here each
*group* is one small SX function of a local variable vector ``z`` (gathered from the global
vector ``w`` by a constant index table) and a per-instance constant ``c``. Its residual,
Jacobian nonzeros and Hessian-of-λᵀr nonzeros are generated once, symbolically, on the small
function, then ``map``-ped over the instances; the global sparse Jacobian and upper-triangular
Hessian are assembled with constant index permutations. Set-up is then independent of N
(≈ 0.1 s) and evaluation is a serial loop over small compiled-in-VM functions.

The result is handed to IPOPT through ``nlpsol``'s ``grad_f``, ``jac_g`` and ``hess_lag``
options, so everything else (bounds, warm starts, status) is the ordinary CasADi interface.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from ground_station.planner import codegen

Expr = Callable[[ca.SX, ca.SX], ca.SX]


@dataclass
class _Group:
    name: str
    idx: np.ndarray  # (M, n_local) global variable index of each local entry
    const: np.ndarray  # (n_c, M)
    f_val: ca.Function
    f_jac: ca.Function
    f_hess: ca.Function
    jac_rows: np.ndarray  # local (row, col) of the Jacobian nonzeros, CCS order
    jac_cols: np.ndarray
    hess_rows: np.ndarray  # local (row, col) of the triu Hessian nonzeros
    hess_cols: np.ndarray
    n_out: int
    row0: int = 0  # first global constraint row (constraint groups)
    # Fast (compiled) versions used in the derivative callbacks; the plain f_val stays in the
    # f/g expressions so CasADi can still differentiate them where it wants to (nlp_grad).
    fast: tuple[ca.Function, ca.Function, ca.Function] | None = None

    @property
    def m(self) -> int:
        return self.idx.shape[0]


def _make_group(name: str, expr: Expr, n_local: int, idx: np.ndarray, const: np.ndarray | None,
                objective: bool) -> _Group:
    idx = np.asarray(idx, dtype=np.int64)
    if idx.ndim != 2 or idx.shape[1] != n_local:
        raise ValueError(f"group {name}: idx must be (M, {n_local})")
    for row in (idx[0], idx[-1]):
        if len(set(row.tolist())) != n_local:
            raise ValueError(f"group {name}: a variable appears twice in one instance")
    m = idx.shape[0]
    if const is None:
        const = np.zeros((1, m))
    const = np.asarray(const, dtype=float).reshape(-1, m)
    z = ca.SX.sym("z", n_local)
    c = ca.SX.sym("c", const.shape[0])
    r = ca.vec(expr(z, c))
    if objective and r.numel() != 1:
        raise ValueError(f"objective group {name} must return a scalar")
    n_out = r.numel()
    lam = ca.SX.sym("lam", n_out)
    jac = ca.jacobian(r, z)
    hess = ca.triu(ca.hessian(ca.dot(lam, r), z)[0])
    jr, jc = jac.sparsity().get_triplet()
    hr, hc = hess.sparsity().get_triplet()
    f_val = ca.Function(f"{name}_r", [z, c], [r])
    f_jac = ca.Function(f"{name}_j", [z, c], [jac.nz[:] if jac.nnz() else ca.SX(0, 1)])
    f_hess = ca.Function(f"{name}_h", [z, c, lam], [hess.nz[:] if hess.nnz() else ca.SX(0, 1)])
    return _Group(name, idx, const, f_val, f_jac, f_hess, np.array(jr), np.array(jc), np.array(hr),
                  np.array(hc), n_out)


def _assemble(n_rows: int, n_cols: int, rows: np.ndarray, cols: np.ndarray, vals: ca.MX,
              allow_duplicates: bool) -> ca.MX:
    """Sparse MX matrix from triplets whose values are the entries of ``vals`` (duplicates summed)."""
    if rows.size == 0:
        return ca.MX(n_rows, n_cols)
    keys = cols.astype(np.int64) * n_rows + rows.astype(np.int64)
    ukeys, inverse = np.unique(keys, return_inverse=True)
    sp = ca.Sparsity.triplet(n_rows, n_cols, (ukeys % n_rows).tolist(), (ukeys // n_rows).tolist())
    if ukeys.size == keys.size:
        order = np.argsort(inverse)
        nz = vals[order.tolist()]
    else:
        if not allow_duplicates:
            raise ValueError("duplicate Jacobian entries")
        summ = ca.DM(ca.Sparsity.triplet(ukeys.size, keys.size, inverse.tolist(), list(range(keys.size))),
                     np.ones(keys.size))
        nz = ca.mtimes(summ, vals)
    return ca.MX(sp, nz)


@dataclass
class BlockNLP:
    """Collects constraint and objective groups over a global variable vector of size ``n_w``."""

    n_w: int
    constraints: list[_Group] = field(default_factory=list)
    objectives: list[_Group] = field(default_factory=list)
    n_g: int = 0
    compile_note: str = "interpreted"

    def add_constraints(self, name: str, expr: Expr, n_local: int, idx: np.ndarray,
                        const: np.ndarray | None = None) -> slice:
        """Add M residual blocks r(z_i, c_i) = 0 (bounds on them are set at solve time)."""
        grp = _make_group(name, expr, n_local, idx, const, objective=False)
        grp.row0 = self.n_g
        self.n_g += grp.m * grp.n_out
        self.constraints.append(grp)
        return slice(grp.row0, self.n_g)

    def add_objective(self, name: str, expr: Expr, n_local: int, idx: np.ndarray,
                      const: np.ndarray | None = None) -> None:
        """Add Σ_i o(z_i, c_i) to the objective."""
        self.objectives.append(_make_group(name, expr, n_local, idx, const, objective=True))

    # -- assembly -------------------------------------------------------------------------
    @staticmethod
    def _local(w: ca.MX, grp: _Group) -> ca.MX:
        return ca.reshape(w[grp.idx.ravel().tolist()], grp.idx.shape[1], grp.m)

    def compile(self, signature: tuple | None = None) -> str:
        """Replace every group's functions by compiled ones (see :mod:`codegen`); returns a note.

        ``signature``: a key that determines the group functions completely (not their instance
        counts); a second NLP with the same signature reuses the loaded library at once.
        """
        groups = self.constraints + self.objectives
        fns = [f for g in groups for f in (g.f_val, g.f_jac, g.f_hess)]
        new, note = codegen.compiled(fns, signature)
        for i, g in enumerate(groups):
            g.fast = (new[3 * i], new[3 * i + 1], new[3 * i + 2])
        self.compile_note = note
        return note

    def functions(self) -> dict:
        """The MX expressions f, g and the derivative Functions nlpsol takes as options."""
        w = ca.MX.sym("w", self.n_w)
        p = ca.MX.sym("p", 0)
        lam_f = ca.MX.sym("lam_f")
        lam_g = ca.MX.sym("lam_g", self.n_g)

        g_parts, j_vals, j_rows, j_cols = [], [], [], []
        h_vals, h_rows, h_cols = [], [], []

        def add_hess(grp: _Group, vals: ca.MX) -> None:
            if grp.hess_rows.size == 0:
                return
            a = grp.idx[:, grp.hess_rows]  # (M, nnz_h)
            b = grp.idx[:, grp.hess_cols]
            h_rows.append(np.minimum(a, b).ravel())
            h_cols.append(np.maximum(a, b).ravel())
            h_vals.append(ca.vec(vals))

        g_fast = []
        for grp in self.constraints:
            z = self._local(w, grp)
            c = ca.DM(grp.const)
            f_val, f_jac, f_hess = grp.fast or (grp.f_val, grp.f_jac, grp.f_hess)
            g_parts.append(ca.vec(grp.f_val.map(grp.m, "serial")(z, c)))
            g_fast.append(ca.vec(f_val.map(grp.m, "serial")(z, c)))
            if grp.jac_rows.size:
                j_vals.append(ca.vec(f_jac.map(grp.m, "serial")(z, c)))
                inst = np.arange(grp.m).reshape(-1, 1)
                j_rows.append((grp.row0 + inst * grp.n_out + grp.jac_rows.reshape(1, -1)).ravel())
                j_cols.append(grp.idx[:, grp.jac_cols].ravel())
            lam = ca.reshape(lam_g[grp.row0:grp.row0 + grp.m * grp.n_out], grp.n_out, grp.m)
            add_hess(grp, f_hess.map(grp.m, "serial")(z, c, lam))

        f_terms, f_fast, gr_vals, gr_idx = [], [], [], []
        for grp in self.objectives:
            z = self._local(w, grp)
            c = ca.DM(grp.const)
            f_val, f_jac, f_hess = grp.fast or (grp.f_val, grp.f_jac, grp.f_hess)
            f_terms.append(ca.sum2(grp.f_val.map(grp.m, "serial")(z, c)))
            f_fast.append(ca.sum2(f_val.map(grp.m, "serial")(z, c)))
            if grp.jac_rows.size:
                gr_vals.append(ca.vec(f_jac.map(grp.m, "serial")(z, c)))
                gr_idx.append(grp.idx[:, grp.jac_cols].ravel())
            add_hess(grp, f_hess.map(grp.m, "serial")(z, c, ca.repmat(lam_f, 1, grp.m)))

        f = ca.sum1(ca.vertcat(*f_terms)) if f_terms else ca.MX(0)
        g = ca.vertcat(*g_parts) if g_parts else ca.MX(0, 1)
        ff = ca.sum1(ca.vertcat(*f_fast)) if f_fast else ca.MX(0)
        gf = ca.vertcat(*g_fast) if g_fast else ca.MX(0, 1)
        if gr_vals:
            gi = np.concatenate(gr_idx)
            grad = ca.densify(_assemble(self.n_w, 1, gi, np.zeros_like(gi), ca.vertcat(*gr_vals), True))
        else:
            grad = ca.MX(self.n_w, 1)
        jac = _assemble(self.n_g, self.n_w, np.concatenate(j_rows), np.concatenate(j_cols),
                        ca.vertcat(*j_vals), allow_duplicates=False)
        if h_vals:
            hess = _assemble(self.n_w, self.n_w, np.concatenate(h_rows), np.concatenate(h_cols),
                             ca.vertcat(*h_vals), allow_duplicates=True)
        else:
            hess = ca.MX(self.n_w, self.n_w)
        return {
            "w": w, "f": f, "g": g,
            "grad_f": ca.Function("grad_f", [w, p], [ff, grad]),
            "jac_g": ca.Function("jac_g", [w, p], [gf, jac]),
            "hess_lag": ca.Function("hess_lag", [w, p, lam_f, lam_g], [hess]),
        }

    def nlpsol(self, name: str, opts: dict) -> ca.Function:
        """An IPOPT solver for this NLP with the block derivatives."""
        fns = self.functions()
        all_opts = dict(opts)
        all_opts.update({"grad_f": fns["grad_f"], "jac_g": fns["jac_g"], "hess_lag": fns["hess_lag"]})
        return ca.nlpsol(name, "ipopt", {"x": fns["w"], "f": fns["f"], "g": fns["g"]}, all_opts)
