"""The problem forms the solvers consume: a stage-wise tree QP and the flat sparse QP derived from it.

This module is the bottom of the solver layer: it knows QPs, not vehicles (it imports numpy and
scipy only). A problem with stages and one shared first input is stated once, as a
:class:`TreeQP`: one root (a fixed state ``xi_0`` and a shared input ``u_0``) and one branch of N
stages per trajectory,

    min  sum_j sum_k 1/2 w_jk' H_jk w_jk + h_jk' w_jk,     w_jk = [xi_jk; u_jk]   (k = 0..N)
    s.t. xi_j,k+1 = A_jk xi_jk + B_jk u_jk + c_jk,  lo_jk <= C_jk w_jk <= hi_jk,
         xi_j0 = x0 and u_j0 = u_0 for every branch j.

A tree solver (:mod:`cmpc.solvers.riccati_backend`) solves it as it is. :func:`flatten` derives
the flat QP that general sparse solvers take,

    min 1/2 z'Pz + q'z  s.t.  A z = b,  h_l <= G z <= h_u,  x_l <= z <= x_u     (P upper triangular)

from the tree's :class:`TreeStructure` (which stage entries are variables, which matrix entries
are structurally nonzero): the rows are written once, in the tree, and the flat QP is their
image. Its variables are the root's shared input once, then each branch's stage variables at
nodes 1..N (``[xi_jk, u_jk]`` without the entries that are not variables); the equalities are the
dynamics; a row with a single variable entry becomes a bound of that variable; the root's fixed
state moves to the right-hand sides and the linear cost. The pattern is computed once per
structure; each update only gathers numbers into it (:class:`~cmpc.solvers.sparse.FixedPattern`).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from cmpc.solvers.sparse import FixedPattern

__all__ = ["QPData", "TreeStructure", "TreeQP", "flatten", "rows_as_bounds"]


@dataclass
class QPData:
    """A flat QP ``min 1/2 z'Pz + q'z, A z = b, h_l <= G z <= h_u, x_l <= z <= x_u`` (P upper).

    A QP derived from a tree (:meth:`TreeQP.flat`) knows that tree (:attr:`tree`), which
    structure-exploiting backends solve instead, and builds its flat arrays on first access
    (:meth:`deferred`), so a tree solver never pays for them.

    Attributes
    ----------
    P : scipy.sparse.csc_matrix, shape (n, n)
        Upper triangle of the cost Hessian.
    q : ndarray, shape (n,)
    A : scipy.sparse.csc_matrix, shape (m_eq, n)
    b : ndarray, shape (m_eq,)
    G : scipy.sparse.csc_matrix, shape (m_in, n)
    h_l, h_u : ndarray, shape (m_in,)
        Row bounds (infinite: no bound).
    x_l, x_u : ndarray, shape (n,)
        Variable bounds (infinite: no bound).
    tree : TreeQP or None
        The same QP in tree form, or None for a QP of unknown structure.
    """

    P: sp.csc_matrix
    q: np.ndarray
    A: sp.csc_matrix
    b: np.ndarray
    G: sp.csc_matrix
    h_l: np.ndarray
    h_u: np.ndarray
    x_l: np.ndarray
    x_u: np.ndarray
    tree: "TreeQP | None" = field(default=None, repr=False, compare=False)

    @classmethod
    def deferred(cls, build: Callable[[], "QPData"], tree: "TreeQP | None" = None) -> "QPData":
        """A QPData whose flat arrays are those of ``build()``, called once, on first access.

        Parameters
        ----------
        build : callable
            Returns the QPData whose flat arrays this one takes.
        tree : TreeQP, optional
            The tree form of the same QP.

        Returns
        -------
        QPData
        """
        qp = object.__new__(cls)
        qp.__dict__["_build"] = build
        qp.tree = tree
        return qp

    def __getattr__(self, name: str):
        # Only reached for an attribute not set: the flat arrays of a deferred QPData.
        build = self.__dict__.get("_build")
        if build is None or name not in _FLAT_FIELDS:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute {name!r}")
        flat = build()
        for f in _FLAT_FIELDS:
            self.__dict__[f] = getattr(flat, f)
        del self.__dict__["_build"]
        return self.__dict__[name]

    @property
    def n(self) -> int:
        """Number of variables."""
        return int(self.q.size)

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z'Pz + q'z`` with the upper-triangular P.

        Parameters
        ----------
        z : ndarray, shape (n,)

        Returns
        -------
        float
        """
        Pz = self.P @ z + self.P.T @ z - self.P.diagonal() * z
        return float(0.5 * z @ Pz + self.q @ z)

    def full_P(self) -> sp.csc_matrix:
        """The symmetric Hessian."""
        return (self.P + self.P.T - sp.diags(self.P.diagonal())).tocsc()


_FLAT_FIELDS = ("P", "q", "A", "b", "G", "h_l", "h_u", "x_l", "x_u")


class TreeStructure:
    """Which entries of a tree QP exist: fixed for a problem, shared by all its updates.

    Parameters
    ----------
    variables : ndarray of bool, shape (M, N+1, nw)
        Which stage entries ``w_jk`` are variables. At the root (k = 0) the state entries are
        fixed (``x0``) and must be False, and the input entries must agree over the branches;
        at nodes 1..N every state entry must be a variable. An entry that is not a variable must
        be decoupled: no dynamics, row or off-diagonal cost entry (it solves to zero, and the
        flat QP leaves it out).
    A, B, H, C : ndarray of bool
        Structurally nonzero entries of the arrays of the same names, shapes (M, N, nx, nx),
        (M, N, nx, nu), (M, N+1, nw, nw) (symmetric) and (M, N+1, nc, nw). The flat QP's
        pattern holds exactly these entries (explicit zeros included), so an entry that may be
        nonzero in any update must be marked.

    Raises
    ------
    ValueError
        On inconsistent shapes or an entry that is not a variable but is coupled.
    """

    def __init__(self, variables, A, B, H, C):
        self.variables = np.array(variables, dtype=bool)
        self.A, self.B, self.H, self.C = (np.array(a, dtype=bool) for a in (A, B, H, C))
        M, N1, nw = self.variables.shape
        N = N1 - 1
        nx = self.A.shape[2]
        nu = nw - nx
        nc = self.C.shape[2]
        want = {"A": (M, N, nx, nx), "B": (M, N, nx, nu), "H": (M, N1, nw, nw), "C": (M, N1, nc, nw)}
        for name, shape in want.items():
            if getattr(self, name).shape != shape:
                raise ValueError(f"TreeStructure: {name} has shape {getattr(self, name).shape}, expected {shape}")
        if self.variables[:, 0, :nx].any():
            raise ValueError("TreeStructure: the root's state entries are fixed, they cannot be variables")
        if not (self.variables[:, 0, nx:] == self.variables[:1, 0, nx:]).all():
            raise ValueError("TreeStructure: the root's input entries must be the same in every branch")
        if not self.variables[:, 1:, :nx].all():
            raise ValueError("TreeStructure: every state entry at nodes 1..N must be a variable")
        fixed = ~self.variables  # (M, N+1, nw); the root's states are fixed, not unused
        fixed[:, 0, :nx] = False
        offdiag = self.H & ~np.eye(nw, dtype=bool)
        if (
            (self.B & fixed[:, :N, None, nx:]).any()
            or (self.C & fixed[:, :, None, :]).any()
            or (offdiag & fixed[:, :, :, None]).any()
        ):
            raise ValueError("TreeStructure: an entry that is not a variable has dynamics, row or cross-cost entries")
        self.shape = (M, N, nx, nu, nc)
        self._flat: _FlatPattern | None = None

    @property
    def n(self) -> int:
        """Number of variables of the flat QP."""
        return self.flat_pattern.n

    @property
    def columns(self) -> np.ndarray:
        """Flat column of every stage entry, (M, N+1, nw) int (-1: not a variable; read-only)."""
        return self.flat_pattern.col

    @property
    def flat_pattern(self) -> "_FlatPattern":
        """The flat QP's pattern and index maps (computed on first use, then kept)."""
        if self._flat is None:
            self._flat = _FlatPattern(self)
        return self._flat


@dataclass
class TreeQP:
    """One QP in tree form (arrays row-major, branch-major); see the module docstring.

    Attributes
    ----------
    A : ndarray, shape (M, N, nx, nx)
    B : ndarray, shape (M, N, nx, nu)
    c : ndarray, shape (M, N, nx)
    H : ndarray, shape (M, N+1, nw, nw)
        Symmetric stage Hessians, ``nw = nx + nu``.
    h : ndarray, shape (M, N+1, nw)
    C : ndarray, shape (M, N+1, nc, nw)
    lo, hi : ndarray, shape (M, N+1, nc)
        Row bounds; an infinite bound is no constraint.
    x0 : ndarray, shape (nx,)
        The root's fixed state.
    structure : TreeStructure
        Which entries exist (the flat form's pattern).
    context : object
        Whatever the problem's owner needs to read a solution back (opaque here).
    """

    A: np.ndarray
    B: np.ndarray
    c: np.ndarray
    H: np.ndarray
    h: np.ndarray
    C: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    x0: np.ndarray
    structure: TreeStructure
    context: object = None

    @property
    def shape(self) -> tuple[int, int]:
        """(branches M, stages N)."""
        return self.A.shape[0], self.A.shape[1]

    def finite(self) -> bool:
        """True if every number that must be finite is (bounds may be infinite, never NaN)."""
        for a in (self.A, self.B, self.c, self.H, self.h, self.C, self.x0):
            if not np.all(np.isfinite(a)):
                return False
        return not (np.any(np.isnan(self.lo)) or np.any(np.isnan(self.hi)))

    def flat(self) -> QPData:
        """The flat form (:func:`flatten`), deferred: its arrays are built on first access.

        Returns
        -------
        QPData
            With ``tree`` set to this tree.
        """
        return QPData.deferred(lambda: flatten(self), tree=self)

    def to_flat(self, w: np.ndarray) -> np.ndarray:
        """The flat vector ``z`` of a tree point.

        Parameters
        ----------
        w : ndarray, shape (M, N+1, nw)

        Returns
        -------
        ndarray, shape (n,)
            The root's input from branch 0, then each branch's variables at nodes 1..N.
        """
        return np.asarray(w, dtype=float).reshape(-1)[self.structure.flat_pattern.source]

    def to_tree(self, z: np.ndarray) -> np.ndarray:
        """The tree point of a flat vector (inverse of :meth:`to_flat`).

        Parameters
        ----------
        z : ndarray, shape (n,)

        Returns
        -------
        ndarray, shape (M, N+1, nw)
            The root's state is ``x0`` and its input ``z``'s in every branch; entries that are not
            variables are zero.
        """
        fp = self.structure.flat_pattern
        z = np.asarray(z, dtype=float)
        if z.shape != (fp.n,):
            raise ValueError(f"flat vector has shape {z.shape}, expected ({fp.n},)")
        w = np.zeros(self.H.shape[:3])
        w[:, 0, : self.A.shape[2]] = self.x0
        w.reshape(-1)[fp.targets] = z[fp.target_cols]
        return w

    def objective(self, z: np.ndarray) -> float:
        """The flat QP's objective ``1/2 z'Pz + q'z`` at a flat vector ``z``.

        The sum of the stage costs of ``to_tree(z)`` without the constant terms of the root's
        fixed state (which the flat QP leaves out).

        Parameters
        ----------
        z : ndarray, shape (n,)

        Returns
        -------
        float
        """
        w = self.to_tree(z)
        nx = self.A.shape[2]
        flat = w.reshape(-1)
        # Two matrix products instead of a three-operand einsum (which loops in Python-free but
        # unblocked C: 40 us on the contingency QP, against 10 us this way).
        Hw = np.matmul(self.H, w[..., None]).reshape(-1)
        cost = 0.5 * (flat @ Hw) + self.h.reshape(-1) @ flat
        x0 = self.x0
        H0 = self.H[:, 0, :nx, :nx].sum(axis=0)
        const = 0.5 * (x0 @ (H0 @ x0)) + self.h[:, 0, :nx].sum(axis=0) @ x0
        return float(cost - const)


class _FlatPattern:
    """Index maps from a tree's arrays to the flat QP of :func:`flatten` (one per structure)."""

    def __init__(self, st: TreeStructure):
        M, N, nx, nu, nc = st.shape
        var = st.variables
        # Column of every stage entry (-1: not a variable); the root's inputs are shared.
        col = np.full(var.shape, -1, dtype=np.int64)
        root = np.nonzero(var[0, 0])[0]
        col[:, 0, root] = np.arange(root.size)
        rest = var.copy()
        rest[:, 0] = False
        col[rest] = root.size + np.arange(int(rest.sum()))  # C order: branch, node, entry
        self.n = n = root.size + int(rest.sum())
        col.flags.writeable = False
        self.col = col
        self.source = np.concatenate([root, np.flatnonzero(rest)])  # flat column -> index of w
        targets = np.flatnonzero(var.reshape(-1))
        self.targets, self.target_cols = targets, col.reshape(-1)[targets]
        self.h_src = np.flatnonzero(rest)  # linear cost of nodes 1..N
        self.h_cols = col[rest]

        # Equalities: xi_{j,k+1} - A xi_jk - B u_jk = c_jk (the root's A x0 moves to b).
        rows_eq = np.arange(M * N * nx).reshape(M, N, nx)
        ai = np.nonzero(st.A)  # (j, k, r, s)
        keep = ai[1] > 0
        a_rows = rows_eq[ai[0][keep], ai[1][keep], ai[2][keep]]
        a_cols = col[ai[0][keep], ai[1][keep], ai[3][keep]]
        self.a_src = np.ravel_multi_index(tuple(x[keep] for x in ai), st.A.shape)
        bi = np.nonzero(st.B)
        b_rows = rows_eq[bi[0], bi[1], bi[2]]
        b_cols = col[bi[0], bi[1], nx + bi[3]]
        self.b_src = np.ravel_multi_index(bi, st.B.shape)
        eye_rows = rows_eq.reshape(-1)
        eye_cols = col[:, 1:, :nx].reshape(-1)
        self.n_eye = eye_rows.size
        self.A = FixedPattern(
            np.concatenate([eye_rows, a_rows, b_rows]), np.concatenate([eye_cols, a_cols, b_cols]), (M * N * nx, n)
        )

        # Cost: the upper triangle of every stage's variable block; the root's blocks of all
        # branches land on the same columns and add up. The root's state-input block times x0
        # is linear cost of the root's inputs.
        hi_ = np.nonzero(st.H)
        ra, cb = col[hi_[0], hi_[1], hi_[2]], col[hi_[0], hi_[1], hi_[3]]
        ok = (ra >= 0) & (cb >= 0) & (ra <= cb)
        key = ra[ok] * n + cb[ok]
        ukey, inverse = np.unique(key, return_inverse=True)
        self.p_src = np.ravel_multi_index(tuple(x[ok] for x in hi_), st.H.shape)
        self.p_inverse, self.p_nnz = inverse.ravel(), ukey.size
        self.P = FixedPattern(ukey // n, ukey % n, (n, n))
        self.root_cols = np.arange(root.size)
        self.root_inputs = root

        # Rows: a row with one variable entry bounds that variable, one with more is a row of G,
        # one with none (only the root's fixed state) is dropped. The root's state part moves to
        # the bounds.
        ci = st.C & var[:, :, None, :]
        count = ci.sum(axis=3)  # (M, N+1, nc)
        g_mask, x_mask = count >= 2, count == 1
        self.g_rows = np.flatnonzero(g_mask)
        grow = np.full(count.shape, -1, dtype=np.int64)
        grow[g_mask] = np.arange(self.g_rows.size)
        gi = np.nonzero(ci & g_mask[..., None])
        self.g_src = np.ravel_multi_index(gi, st.C.shape)
        self.G = FixedPattern(grow[gi[:3]], col[gi[0], gi[1], gi[3]], (self.g_rows.size, n))
        bi_ = np.nonzero(ci & x_mask[..., None])
        self.x_rows = np.ravel_multi_index(bi_[:3], count.shape)
        self.x_src = np.ravel_multi_index(bi_, st.C.shape)
        self.x_cols = col[bi_[0], bi_[1], bi_[3]]
        # Rows at the root that touch its fixed state: their state part shifts the bounds.
        self.root_state = st.C[:, 0, :, :nx].any(axis=2)  # (M, nc)
        self.any_root_state = bool(self.root_state.any())


def rows_as_bounds(lo: np.ndarray, hi: np.ndarray, coef: np.ndarray, rows: np.ndarray, cols: np.ndarray,
                   n: int) -> tuple[np.ndarray, np.ndarray]:
    """Bounds on ``n`` variables from rows that each act on one variable, ``lo <= coef x <= hi``.

    Several rows on one variable intersect; a variable with no row is unbounded.

    Parameters
    ----------
    lo, hi : ndarray
        Row bounds (flat); ``rows`` indexes them.
    coef : ndarray
        Each such row's one nonzero coefficient.
    rows, cols : ndarray of int
        Each such row's index in ``lo``/``hi`` and its variable's index.
    n : int
        Number of variables.

    Returns
    -------
    tuple of ndarray
        ``(x_lower, x_upper)``, each of shape ``(n,)``.
    """
    with np.errstate(divide="ignore", invalid="ignore"):
        bl, bu = lo[rows] / coef, hi[rows] / coef
    neg = coef < 0
    bl[neg], bu[neg] = bu[neg], bl[neg]
    x_l = np.full(n, -np.inf)
    x_u = np.full(n, np.inf)
    np.maximum.at(x_l, cols, bl)
    np.minimum.at(x_u, cols, bu)
    return x_l, x_u


def flatten(tree: TreeQP) -> QPData:
    """The flat QP of a tree QP (see the module docstring for the layout).

    Parameters
    ----------
    tree : TreeQP

    Returns
    -------
    QPData
        Its sparse matrices are the structure's own (the fixed patterns are filled in place),
        so flattening another tree of the same structure overwrites them: copy them to keep them.
        ``tree`` is set to ``tree``.
    """
    st = tree.structure
    fp = st.flat_pattern
    M, N, nx, nu, nc = st.shape
    x0 = np.asarray(tree.x0, dtype=float)
    # Equalities.
    A = fp.A.fill(np.concatenate([np.ones(fp.n_eye), -tree.A.reshape(-1)[fp.a_src], -tree.B.reshape(-1)[fp.b_src]]))
    b = tree.c.copy()
    b[:, 0] += np.einsum("mij,j->mi", tree.A[:, 0], x0)
    # Cost.
    P = fp.P.fill(np.bincount(fp.p_inverse, weights=tree.H.reshape(-1)[fp.p_src], minlength=fp.p_nnz))
    q = np.zeros(fp.n)
    q[fp.h_cols] = tree.h.reshape(-1)[fp.h_src]
    ri = fp.root_inputs
    root_q = tree.h[:, 0, ri] + np.einsum("mij,j->mi", tree.H[:, 0][:, ri, :nx], x0)
    q[fp.root_cols] = root_q.sum(axis=0)
    # Rows and bounds.
    lo, hi = tree.lo, tree.hi
    if fp.any_root_state:
        shift = np.einsum("mrj,j->mr", tree.C[:, 0, :, :nx], x0)
        lo, hi = lo.copy(), hi.copy()
        lo[:, 0] -= shift
        hi[:, 0] -= shift
    lo, hi = lo.reshape(-1), hi.reshape(-1)
    G = fp.G.fill(tree.C.reshape(-1)[fp.g_src])
    x_l, x_u = rows_as_bounds(lo, hi, tree.C.reshape(-1)[fp.x_src], fp.x_rows, fp.x_cols, fp.n)
    return QPData(P=P, q=q, A=A, b=b.reshape(-1), G=G, h_l=lo[fp.g_rows], h_u=hi[fp.g_rows], x_l=x_l, x_u=x_u, tree=tree)
