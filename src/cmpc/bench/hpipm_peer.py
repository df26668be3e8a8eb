"""HPIPM as a peer: the tree QP mapped to one stage-wise optimal control problem.

HPIPM solves a stage-wise QP (an optimal control problem, OCP): at each stage k a state
``X_k`` and an input ``U_k``, dynamics ``X_(k+1) = A_k X_k + B_k U_k + b_k``, a stage cost and
stage rows, and no input at the last stage. The contingency QP is a tree
(:class:`cmpc.solvers.forms.TreeQP`): one root and M branches that share the root's input. The
mapping stacks the branches (docs/design.md, "Peers"):

* stage 0: ``X_0`` is the root's fixed state (one copy, held by equal bounds), ``U_0`` the
  root's shared input entries: the sharing of ``u_0`` (eq. 5f) is exact by construction, no
  equality rows are needed;
* stages 1..N-1: ``X_k`` is the branches' node-k states side by side (M x nx), ``U_k`` their
  inputs (M x nu); the dynamics, costs and rows are block diagonal over the branches, and
  stage 0's dynamics map the one root to every branch's node 1;
* stage N has no input in HPIPM, but the tree's last node has input entries that are variables
  (the slacks of the last node's rows): they become extra inputs of stage N-1 copied by the
  dynamics into extra state entries of stage N, where the last node's costs and rows see them.

A row with a single variable entry becomes a bound of that variable (HPIPM's box constraints),
one with more a general stage row, one with none is dropped (a row of the root's fixed state);
the root's fixed state moves to the bounds of the root's rows. The variables are ordered stage
by stage ``[X_0, U_0, X_1, U_1, ..., X_N]`` and the rows ``[dynamics_0, rows_0, dynamics_1, ...,
rows_N]``, as casadi's ``conic(..., "hpipm", ...)`` plugin requires; infinite bounds are replaced
by a finite ``inf`` (1e4: the plugin's default 1e8 keeps the interior point from converging).

The index maps are computed once per :class:`~cmpc.solvers.forms.TreeStructure`; each solve
gathers the tree's numbers into fixed sparsity patterns. Needs the ``peers`` extra (casadi).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np

from cmpc.solvers.base import SolveResult, SolveStatus
from cmpc.solvers.forms import TreeQP, TreeStructure, rows_as_bounds

__all__ = ["HPIPM_INF", "StageMap", "HpipmSolve", "HpipmPeer", "require_casadi"]

HPIPM_INF = 1e4  # finite stand-in for an infinite bound (see the module docstring)


def require_casadi():
    """Import casadi, or raise ImportError naming the extra that installs it."""
    try:
        import casadi
    except ImportError as err:
        raise ImportError(
            "the HPIPM and do-mpc peers need the optional extra 'peers': pip install 'cmpc[peers]'"
        ) from err
    if not casadi.has_conic("hpipm"):
        raise ImportError("this casadi build has no 'hpipm' conic plugin (the PyPI wheels have it)")
    return casadi


class StageMap:
    """Index maps from a tree's arrays to the stacked stage-wise QP (one per tree structure).

    Parameters
    ----------
    structure : TreeStructure

    Attributes
    ----------
    nx, nu, ng : list of int
        HPIPM's dimensions per stage (``nu[N] = 0``).
    n : int
        Number of variables of the stage-wise QP.
    col : ndarray of int, shape (M, N+1, nw)
        Column of every tree entry (-1: not a variable; the root's state entries of every
        branch share the columns of ``X_0``).
    """

    def __init__(self, structure: TreeStructure):
        st = structure
        M, N, nx, nu, nc = st.shape
        var = st.variables.copy()
        var[:, 0, :nx] = True  # the root's fixed state is a variable held by its bounds here
        self.structure = st
        col = np.full(var.shape, -1, dtype=np.int64)
        extra = np.full((M, nu), -1, dtype=np.int64)  # stage N-1 inputs that carry node N's inputs
        root_in = np.flatnonzero(st.variables[0, 0, nx:])
        last_in = [np.flatnonzero(var[j, N, nx:]) for j in range(M)]
        n = 0
        self.nx, self.nu = [], []
        # Stage 0.
        col[:, 0, :nx] = np.arange(nx)
        col[:, 0, nx + root_in] = nx + np.arange(root_in.size)
        n = nx + root_in.size
        self.nx.append(nx)
        self.nu.append(int(root_in.size))
        for k in range(1, N):
            for j in range(M):
                col[j, k, :nx] = n + np.arange(nx)
                n += nx
            n_in = 0
            for j in range(M):
                ins = np.flatnonzero(var[j, k, nx:])
                col[j, k, nx + ins] = n + np.arange(ins.size)
                n += ins.size
                n_in += ins.size
            if k == N - 1:
                for j in range(M):
                    extra[j, last_in[j]] = n + np.arange(last_in[j].size)
                    n += last_in[j].size
                    n_in += last_in[j].size
            self.nx.append(M * nx)
            self.nu.append(n_in)
        n_last = 0
        for j in range(M):
            col[j, N, :nx] = n + np.arange(nx)
            n += nx
            n_last += nx
        for j in range(M):
            col[j, N, nx + last_in[j]] = n + np.arange(last_in[j].size)
            n += last_in[j].size
            n_last += last_in[j].size
        self.nx.append(n_last)
        self.nu.append(0)
        self.n = n
        self.col = col
        self.shape = st.shape

        # Cost: every structural entry of every stage Hessian between two variables (both
        # triangles); the root's blocks of all branches land on the same columns and add up.
        hi_ = np.nonzero(st.H & var[:, :, :, None] & var[:, :, None, :])
        ra, cb = col[hi_[0], hi_[1], hi_[2]], col[hi_[0], hi_[1], hi_[3]]
        key = ra * n + cb
        ukey, inv = np.unique(key, return_inverse=True)
        self.h_src = np.ravel_multi_index(hi_, st.H.shape)
        self.h_inv, self.h_nnz = inv.ravel(), ukey.size
        self.h_rows, self.h_cols = ukey // n, ukey % n
        lin = np.flatnonzero(var.reshape(-1))
        self.q_src, self.q_cols = lin, col.reshape(-1)[lin]

        # Rows, stage by stage: the dynamics into stage k+1, then stage k's general rows.
        ci = st.C & st.variables[:, :, None, :]  # only true variables count (the root's state is fixed)
        count = ci.sum(axis=3)
        g_mask, b_mask = count >= 2, count == 1
        rows_r, rows_c, src_kind, src_idx = [], [], [], []  # kind 0: -1, 1: A, 2: B, 3: C, 4: +1
        self.dyn_rows, self.g_rows = [], []  # row indices in the stacked constraint matrix
        self.g_src = []  # flat index into (M, N+1, nc) of each general row, in order
        r = 0
        for k in range(N + 1):
            if k < N:
                base = r
                for j in range(M):
                    for i in range(nx):
                        rr = r
                        rows_r.append(rr); rows_c.append(col[j, k + 1, i]); src_kind.append(0); src_idx.append(0)
                        for s in np.flatnonzero(st.A[j, k, i]):
                            rows_r.append(rr); rows_c.append(col[j, k, s]); src_kind.append(1)
                            src_idx.append(np.ravel_multi_index((j, k, i, s), st.A.shape))
                        for t in np.flatnonzero(st.B[j, k, i]):
                            if col[j, k, nx + t] < 0:
                                continue  # an input that is not a variable is decoupled (zero)
                            rows_r.append(rr); rows_c.append(col[j, k, nx + t]); src_kind.append(2)
                            src_idx.append(np.ravel_multi_index((j, k, i, t), st.B.shape))
                        r += 1
                if k == N - 1:  # carry node N's inputs: extra input - extra state = 0
                    for j in range(M):
                        for t in last_in[j]:
                            rows_r.append(r); rows_c.append(extra[j, t]); src_kind.append(4); src_idx.append(0)
                            rows_r.append(r); rows_c.append(col[j, N, nx + t]); src_kind.append(0); src_idx.append(0)
                            r += 1
                self.dyn_rows.append(np.arange(base, r))
            base = r
            for j in range(M):
                for q in np.flatnonzero(g_mask[j, k]):
                    for e in np.flatnonzero(ci[j, k, q]):
                        rows_r.append(r); rows_c.append(col[j, k, e]); src_kind.append(3)
                        src_idx.append(np.ravel_multi_index((j, k, q, e), st.C.shape))
                    self.g_src.append(np.ravel_multi_index((j, k, q), count.shape))
                    r += 1
            self.g_rows.append(np.arange(base, r))
        self.ng = [int(g.size) for g in self.g_rows]
        self.m = r
        self.dyn_all = np.concatenate(self.dyn_rows)
        self.g_all = np.concatenate(self.g_rows)
        self.g_src = np.asarray(self.g_src, dtype=np.int64)
        rows_r, rows_c = np.asarray(rows_r), np.asarray(rows_c)
        key = rows_c * r + rows_r  # column-major order, as casadi stores
        order = np.argsort(key, kind="stable")
        self.a_rows, self.a_cols = rows_r[order], rows_c[order]
        self.a_kind = np.asarray(src_kind)[order]
        self.a_idx = np.asarray(src_idx, dtype=np.int64)[order]
        # Dynamics constants: row (j, k, i) of b_k is -c_jk[i]; carry rows are 0.
        dyn_c = []
        for k in range(N):
            dyn_c.append(np.ravel_multi_index(
                (np.repeat(np.arange(M), nx), np.full(M * nx, k), np.tile(np.arange(nx), M)), (M, N, nx)))
            if k == N - 1:
                dyn_c.append(np.full(sum(x.size for x in last_in), -1))
        self.dyn_c = np.concatenate(dyn_c)
        # Bounds from the single-entry rows.
        bi = np.nonzero(ci & b_mask[..., None])
        self.b_rows = np.ravel_multi_index(bi[:3], count.shape)
        self.b_src = np.ravel_multi_index(bi, st.C.shape)
        self.b_cols = col[bi[0], bi[1], bi[3]]
        self.root_state = st.C[:, 0, :, :nx].any(axis=2).any()

    def gather(self, tree: TreeQP) -> dict:
        """The stage-wise QP's numbers of one tree, as dense/sparse arrays for the conic call.

        Parameters
        ----------
        tree : TreeQP
            A tree of this map's structure.

        Returns
        -------
        dict
            ``h_data`` (nonzeros of the Hessian in the map's pattern), ``g``, ``a_data``,
            ``lba``, ``uba``, ``lbx``, ``ubx``.
        """
        M, N, nx, nu, nc = self.shape
        h_data = np.bincount(self.h_inv, weights=tree.H.reshape(-1)[self.h_src], minlength=self.h_nnz)
        g = np.zeros(self.n)
        np.add.at(g, self.q_cols, tree.h.reshape(-1)[self.q_src])
        vals = np.empty(self.a_kind.size)
        k = self.a_kind
        vals[k == 0] = -1.0
        vals[k == 4] = 1.0
        vals[k == 1] = tree.A.reshape(-1)[self.a_idx[k == 1]]
        vals[k == 2] = tree.B.reshape(-1)[self.a_idx[k == 2]]
        vals[k == 3] = tree.C.reshape(-1)[self.a_idx[k == 3]]
        lo, hi = tree.lo, tree.hi
        if self.root_state:
            shift = np.einsum("mrj,j->mr", tree.C[:, 0, :, :nx], tree.x0)
            lo, hi = lo.copy(), hi.copy()
            lo[:, 0] -= shift
            hi[:, 0] -= shift
        lo, hi = lo.reshape(-1), hi.reshape(-1)
        lba = np.empty(self.m)
        uba = np.empty(self.m)
        cvec = np.where(self.dyn_c >= 0, tree.c.reshape(-1)[np.maximum(self.dyn_c, 0)], 0.0)
        lba[self.dyn_all] = -cvec
        uba[self.dyn_all] = -cvec
        lba[self.g_all] = lo[self.g_src]
        uba[self.g_all] = hi[self.g_src]
        lbx, ubx = rows_as_bounds(lo, hi, tree.C.reshape(-1)[self.b_src], self.b_rows, self.b_cols, self.n)
        lbx[:nx] = ubx[:nx] = tree.x0
        return {"h_data": h_data, "g": g, "a_data": vals, "lba": lba, "uba": uba, "lbx": lbx, "ubx": ubx}

    def to_tree(self, x: np.ndarray, tree: TreeQP) -> np.ndarray:
        """The tree point ``w`` (M, N+1, nw) of a stage-wise solution vector ``x``.

        Parameters
        ----------
        x : ndarray, shape (n,)
        tree : TreeQP
            The tree the solution solves (its root state).

        Returns
        -------
        ndarray, shape (M, N+1, nw)
            Entries that are not variables are zero; the root's state is ``tree.x0``.
        """
        w = np.where(self.col >= 0, np.asarray(x)[np.maximum(self.col, 0)], 0.0)
        w[:, 0, : self.shape[2]] = tree.x0
        return w


@dataclass
class HpipmSolve:
    """One HPIPM solve of a tree QP.

    Attributes
    ----------
    result : SolveResult
        ``z`` in the tree's flat layout (:meth:`TreeQP.to_flat`), None unless solved.
    w : ndarray or None
        The tree point (M, N+1, nw).
    gather_time : float
        Time to gather the tree's numbers into the stage-wise arrays [s] (not in ``solve_time``).
    """

    result: SolveResult
    w: np.ndarray | None
    gather_time: float


class HpipmPeer:
    """Solve tree QPs with HPIPM through casadi's ``conic(..., "hpipm", ...)`` plugin.

    Parameters
    ----------
    structure : TreeStructure
        The structure of every tree this peer will solve.
    tol : float
        HPIPM's equality and inequality residual tolerances (``res_b_max``, ``res_d_max``).
    tol_stat : float
        Its stationarity tolerance (``res_g_max``). Measured on 150 closed-loop DMPC QPs of the
        iced turn: at 1e-6 HPIPM's ``u_0`` was up to 1.6e-4 rad from the reference (Clarabel at
        1e-10) on QPs nearly flat in ``u_0`` (objectives within 2e-10), at 1e-8 within 4e-7, for
        one more iteration at the median (13 against 12).
    tol_comp : float
        Its complementarity tolerance (``res_m_max``).
    max_iter : int
        HPIPM's iteration limit.
    """

    def __init__(
        self, structure: TreeStructure, tol: float = 1e-8, tol_stat: float = 1e-8, tol_comp: float = 1e-10,
        max_iter: int = 200,
    ):
        ca = require_casadi()
        self._ca = ca
        self.map = sm = StageMap(structure)
        self._h_sp = ca.Sparsity.triplet(sm.n, sm.n, sm.h_rows.tolist(), sm.h_cols.tolist())
        self._a_sp = ca.Sparsity.triplet(sm.m, sm.n, sm.a_rows.tolist(), sm.a_cols.tolist())
        # casadi may reorder triplets: check the patterns store entries in our order.
        h_r, h_c = self._h_sp.get_triplet()
        a_r, a_c = self._a_sp.get_triplet()
        self._h_perm = _permutation(sm.h_rows, sm.h_cols, np.asarray(h_r), np.asarray(h_c), sm.n)
        self._a_perm = _permutation(sm.a_rows, sm.a_cols, np.asarray(a_r), np.asarray(a_c), sm.m)
        opts = {
            "N": structure.shape[1], "nx": sm.nx, "nu": sm.nu, "ng": sm.ng, "inf": HPIPM_INF,
            "error_on_fail": False, "print_time": False,
            "hpipm": {"mode": "robust", "iter_max": int(max_iter), "res_g_max": tol_stat, "res_b_max": tol,
                      "res_d_max": tol, "res_m_max": tol_comp, "warm_start": 0},
        }
        self.solver = ca.conic("cmpc_hpipm", "hpipm", {"h": self._h_sp, "a": self._a_sp}, opts)

    def solve(self, tree: TreeQP) -> HpipmSolve:
        """Solve one tree QP.

        Parameters
        ----------
        tree : TreeQP
            Of the structure given at construction.

        Returns
        -------
        HpipmSolve
            A failure is a status (HPIPM's code mapped to ``MAX_ITERATIONS``, ``NUMERICAL_ERROR``,
            ``PRIMAL_INFEASIBLE``, else ``FAILED``), never an exception.
        """
        if tree.structure is not self.map.structure:
            raise ValueError("HpipmPeer.solve: the tree has another structure than the peer was built for")
        ca = self._ca
        t0 = time.perf_counter()
        d = self.map.gather(tree)
        H = ca.DM(self._h_sp, d["h_data"][self._h_perm])
        A = ca.DM(self._a_sp, d["a_data"][self._a_perm])
        args = {"h": H, "g": d["g"], "a": A, "lba": d["lba"], "uba": d["uba"], "lbx": d["lbx"], "ubx": d["ubx"]}
        t1 = time.perf_counter()
        try:
            out = self.solver(**args)
        except Exception as err:  # noqa: BLE001 - a failed solve is a status
            elapsed = time.perf_counter() - t1
            res = SolveResult(SolveStatus.FAILED, None, float("nan"), 0, elapsed, message=f"hpipm: {err}")
            return HpipmSolve(res, None, t1 - t0)
        elapsed = time.perf_counter() - t1
        stats = self.solver.stats()
        iters = int(stats.get("iter_count", stats.get("iter", 0)) or 0)
        ret = stats.get("return_status", "")  # HPIPM's return code
        status = _status(bool(stats.get("success", False)), str(ret))
        if not status.ok:
            res = SolveResult(status, None, float("nan"), iters, elapsed, message=f"hpipm: return code {ret}")
            return HpipmSolve(res, None, t1 - t0)
        x = np.asarray(out["x"]).ravel()
        if not np.all(np.isfinite(x)):
            res = SolveResult(SolveStatus.NUMERICAL_ERROR, None, float("nan"), iters, elapsed, message="hpipm: non-finite solution")
            return HpipmSolve(res, None, t1 - t0)
        w = self.map.to_tree(x, tree)
        z = tree.to_flat(w)
        res = SolveResult(SolveStatus.SOLVED, z, tree.objective(z), iters, elapsed)
        return HpipmSolve(res, w, t1 - t0)


def _permutation(rows, cols, sp_rows, sp_cols, n_rows) -> np.ndarray:
    """Index into our entry list of each of casadi's stored entries (same set, maybe reordered)."""
    ours = np.asarray(cols) * n_rows + np.asarray(rows)
    theirs = sp_cols * n_rows + sp_rows
    order = np.argsort(ours)
    pos = np.searchsorted(ours[order], theirs)
    perm = order[pos]
    if theirs.size != ours.size or not np.array_equal(ours[perm], theirs):
        raise RuntimeError("casadi's sparsity pattern differs from the stage-wise map's")
    return perm


# HPIPM's return codes (hpipm_common.h): 0 success, 1 iteration limit, 2 minimum step length,
# 3 NaN in the solution, 4 inconsistent equality constraints.
_HPIPM_STATUS = {
    0: SolveStatus.SOLVED,
    1: SolveStatus.MAX_ITERATIONS,
    2: SolveStatus.NUMERICAL_ERROR,
    3: SolveStatus.NUMERICAL_ERROR,
    4: SolveStatus.PRIMAL_INFEASIBLE,
}


def _status(success: bool, ret: str) -> SolveStatus:
    try:
        code = int(ret)
    except ValueError:
        return SolveStatus.SOLVED if success else SolveStatus.FAILED
    status = _HPIPM_STATUS.get(code, SolveStatus.FAILED)
    return status if (status.ok == success) else SolveStatus.FAILED
