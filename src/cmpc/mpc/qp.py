"""The contingency QP (paper eqs. 5a-5f, SPEC §4) with a fixed sparsity pattern.

One nominal trajectory and K >= 0 contingency trajectories share their first input
``delta^0`` (5f): the shared input is a single decision variable, so (5f) holds exactly. Each
trajectory has its own dynamics (4b), input and slew bounds (5c), stability envelope (5d),
steering envelope (front slip inside the tire's useful band, SPEC §3) and environment envelope
(5e), the state envelopes soft with per-node slacks ``sigma_stab``, ``sigma_env`` priced linearly
by W (5a-5b).

Decision vector ``z`` (the layout is fixed by the horizon and K)::

    z = [delta0, traj_0, traj_1, ..., traj_K]
    traj_j = [x_j^1..x_j^N (4N), delta_j^1..delta_j^(N-1) (N-1), sigma_stab_j^1..N (N),
              sigma_env_j^1..N (N), sigma_steer_j^1..N (N)]

QP form: ``min 1/2 z'Pz + q'z  s.t.  A z = b,  h_l <= G z <= h_u,  x_l <= z <= x_u`` with P
upper triangular. The structure (and P) is built once; :meth:`ContingencyQP.update` only
computes numbers.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from enum import Enum

import numpy as np
import scipy.sparse as sp

from cmpc.config.controller import Horizon, Weights
from cmpc.mpc.ltv import DiscreteModel, LinearModel
from cmpc.mpc.sparse import FixedPattern
from cmpc.mpc.tree import TreeQP, build_tree
from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = [
    "Role",
    "StageData",
    "StageBatch",
    "QPData",
    "TrajectorySolution",
    "ContingencyQP",
]


class Role(Enum):
    """What a trajectory is for, which decides its cost."""

    NOMINAL = "nominal"  # tracking cost at every node, slew cost (5a)
    CONTINGENCY = "contingency"  # terminal tracking cost only (5a)



@dataclass(frozen=True)
class StageData:
    """Numbers of one trajectory for one QP update.

    Attributes
    ----------
    disc : DiscreteModel
        Discrete stages (N).
    lin : LinearModel
        The linearization behind ``disc`` (front-slip model and envelopes per stage).
    ux : ndarray, shape (N,)
        Speed at nodes 1..N [m/s].
    mu : ndarray, shape (N,)
        Friction this trajectory assumes at nodes 1..N.
    e_lo, e_hi : ndarray, shape (N,)
        Bounds on the CG's lateral error at nodes 1..N [m] (road edge +- half width).
    """

    disc: DiscreteModel
    lin: LinearModel
    ux: np.ndarray
    mu: np.ndarray
    e_lo: np.ndarray
    e_hi: np.ndarray


class StageBatch(Sequence):
    """The stage data of every trajectory of one update, kept as (M, N, ...) arrays.

    The controller linearizes and discretizes all trajectories at once. Kept batched, the tree
    form reads them without stacking copies; as a sequence it is one :class:`StageData` (views)
    per trajectory, so it goes wherever a list of StageData does.

    Parameters
    ----------
    disc, lin : DiscreteModel, LinearModel
        Arrays with a leading (trajectory, stage) pair of axes, ``(M, N, ...)``.
    ux, mu, e_lo, e_hi : ndarray, shape (M, N)
    """

    def __init__(self, disc: DiscreteModel, lin: LinearModel, ux, mu, e_lo, e_hi):
        self.disc, self.lin = disc, lin
        self.ux, self.mu, self.e_lo, self.e_hi = ux, mu, e_lo, e_hi
        shape = np.shape(ux)
        for name, a in (("ux", ux), ("mu", mu), ("e_lo", e_lo), ("e_hi", e_hi), ("disc.Phi", disc.Phi), ("lin.A", lin.A)):
            if len(shape) != 2 or np.shape(a)[:2] != shape:
                raise ValueError(f"StageBatch: {name} has shape {np.shape(a)}, expected (M, N, ...) = {shape}")

    def __len__(self) -> int:
        return self.ux.shape[0]

    def __getitem__(self, j):
        if not isinstance(j, (int, np.integer)):
            raise TypeError(f"StageBatch indices are integers, got {type(j).__name__}")
        if not -len(self) <= j < len(self):
            raise IndexError(f"trajectory {j} out of range for {len(self)}")
        return StageData(
            disc=self.disc.take(j), lin=self.lin.take(j),
            ux=self.ux[j], mu=self.mu[j], e_lo=self.e_lo[j], e_hi=self.e_hi[j],
        )


@dataclass
class QPData:
    """A QP ``min 1/2 z'Pz + q'z, A z = b, h_l <= G z <= h_u, x_l <= z <= x_u`` (P upper).

    A QP assembled by :meth:`ContingencyQP.update` also knows its stage-wise tree form
    (:attr:`tree`, built on first use), which structure-exploiting backends solve instead; its
    flat arrays are built on first access (:meth:`deferred`), so a tree solver never pays for them.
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
    tree_source: Callable[[], TreeQP] | None = field(default=None, repr=False, compare=False)

    @classmethod
    def deferred(cls, build: Callable[[], "QPData"], tree_source: Callable[[], TreeQP] | None = None) -> "QPData":
        """A QPData whose flat arrays are those of ``build()``, called once, on first access."""
        qp = object.__new__(cls)
        qp.__dict__["_build"] = build
        qp.tree_source = tree_source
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
        return int(self.q.size)

    @property
    def tree(self) -> TreeQP | None:
        """The same QP in tree form (:mod:`cmpc.mpc.tree`), or None for a QP of unknown structure."""
        if self.tree_source is None:
            return None
        cached = self.__dict__.get("_tree")
        if cached is None:
            cached = self.__dict__["_tree"] = self.tree_source()
        return cached

    def objective(self, z: np.ndarray) -> float:
        """``1/2 z'Pz + q'z`` with the upper-triangular P."""
        Pz = self.P @ z + self.P.T @ z - self.P.diagonal() * z
        return float(0.5 * z @ Pz + self.q @ z)

    def full_P(self) -> sp.csc_matrix:
        """The symmetric Hessian."""
        return (self.P + self.P.T - sp.diags(self.P.diagonal())).tocsc()


_FLAT_FIELDS = ("P", "q", "A", "b", "G", "h_l", "h_u", "x_l", "x_u")


@dataclass(frozen=True)
class TrajectorySolution:
    """One trajectory of a QP solution.

    Attributes
    ----------
    x : ndarray, shape (N+1, 4)
        MPC states, ``x[0]`` the measured state.
    delta : ndarray, shape (N,)
        Steer node values [rad]; ``delta[0]`` is shared by all trajectories.
    slack_stab, slack_env, slack_steer : ndarray, shape (N,)
        Slacks at nodes 1..N of the stability, environment and steering envelopes.
    """

    x: np.ndarray
    delta: np.ndarray
    slack_stab: np.ndarray
    slack_env: np.ndarray
    slack_steer: np.ndarray


@dataclass
class _Layout:
    N: int
    n_traj: int
    per: int = field(init=False)

    def __post_init__(self) -> None:
        self.per = 4 * self.N + (self.N - 1) + 3 * self.N

    @property
    def n(self) -> int:
        return 1 + self.n_traj * self.per

    def off(self, j: int) -> int:
        return 1 + j * self.per

    def x(self, j: int, k: np.ndarray, i) -> np.ndarray:
        """Column of state i at node k (1..N)."""
        return self.off(j) + (np.asarray(k) - 1) * 4 + np.asarray(i)

    def d(self, j: int, k: np.ndarray) -> np.ndarray:
        """Column of input at node k (0..N-1); k = 0 is the shared input."""
        k = np.asarray(k)
        return np.where(k == 0, 0, self.off(j) + 4 * self.N + (k - 1))

    def ss(self, j: int, k: np.ndarray) -> np.ndarray:
        return self.off(j) + 4 * self.N + (self.N - 1) + (np.asarray(k) - 1)

    def se(self, j: int, k: np.ndarray) -> np.ndarray:
        return self.off(j) + 4 * self.N + (self.N - 1) + self.N + (np.asarray(k) - 1)

    def sf(self, j: int, k: np.ndarray) -> np.ndarray:
        return self.off(j) + 4 * self.N + (self.N - 1) + 2 * self.N + (np.asarray(k) - 1)


# Rows of the node inequality block, per node: r+, r-, beta+, beta-, steer+, steer-, e+, e-
_NODE_ROWS = 8


class ContingencyQP:
    """Assembler of the CMPC/DMPC QP for a fixed horizon and set of trajectory roles.

    Parameters
    ----------
    horizon : Horizon
    roles : sequence of Role
        ``roles[0]`` must be NOMINAL; one entry per trajectory (1 = DMPC, 2 = the paper's CMPC).
    weights : Weights
    params : VehicleParams
        Supplies the steer and steer-rate limits and ``b``.
    control_period : float
        Time between two applied commands [s] (the slew bound of ``delta^0``).
    """

    def __init__(
        self,
        horizon: Horizon,
        roles: tuple[Role, ...],
        weights: Weights,
        params: VehicleParams,
        control_period: float,
    ):
        roles = tuple(Role(r) for r in roles)
        if not roles or roles[0] is not Role.NOMINAL:
            raise ValueError(f"roles must start with Role.NOMINAL, got {roles}")
        if horizon.n < 2:
            raise ValueError(f"the QP needs a horizon of at least 2 stages, got {horizon.n}")
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be > 0, got {control_period}")
        self.horizon = horizon
        self.roles = roles
        self.weights = weights
        self.params = params
        self.control_period = control_period
        self.N = N = horizon.n
        self.layout = _Layout(N, len(roles))
        self.end_input = np.where(horizon.foh_mask, np.arange(N) + 1, np.arange(N))
        self._build_equalities()
        self._build_inequalities()
        self._build_cost()
        self._build_bounds()

    # ------------------------------------------------------------------ structure
    @property
    def n_traj(self) -> int:
        return len(self.roles)

    def _build_equalities(self) -> None:
        N, L = self.N, self.layout
        foh = np.nonzero(self.horizon.foh_mask)[0]
        rows, cols = [], []
        for j in range(self.n_traj):
            r0 = j * 4 * N
            k = np.arange(N)
            i = np.arange(4)
            # +I on x^{k+1}
            rows.append((r0 + 4 * k[:, None] + i).ravel())
            cols.append(L.x(j, k[:, None] + 1, i).ravel())
            # -Phi_k on x^k, k >= 1
            kk = np.arange(1, N)
            rr = r0 + 4 * kk[:, None, None] + i[None, :, None]
            cc = L.x(j, kk[:, None, None], i[None, None, :])
            rr, cc = np.broadcast_arrays(rr, cc)
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            # -Bu_k on delta^k
            rows.append((r0 + 4 * k[:, None] + i).ravel())
            cols.append(np.broadcast_to(L.d(j, k)[:, None], (N, 4)).ravel())
            # -Bn_k on delta^{k+1} (FOH stages)
            rows.append((r0 + 4 * foh[:, None] + i).ravel())
            cols.append(np.broadcast_to(L.d(j, foh + 1)[:, None], (foh.size, 4)).ravel())
        self._foh = foh
        self._A = FixedPattern(np.concatenate(rows), np.concatenate(cols), (4 * N * self.n_traj, L.n))

    def _build_inequalities(self) -> None:
        N, L = self.N, self.layout
        per_rows = _NODE_ROWS * N + (N - 1)
        k = np.arange(1, N + 1)
        rows, cols = [], []

        def add(r, c):
            r, c = np.broadcast_arrays(r, c)
            rows.append(np.asarray(r).ravel())
            cols.append(np.asarray(c).ravel())

        for j in range(self.n_traj):
            base = j * per_rows + _NODE_ROWS * (k - 1)
            uy, r, e = L.x(j, k, 0), L.x(j, k, 1), L.x(j, k, 3)
            ss, se, sf = L.ss(j, k), L.se(j, k), L.sf(j, k)
            dend = L.d(j, self.end_input)  # input at the end of stage k-1
            # r+, r-
            add(base + 0, r); add(base + 0, ss)
            add(base + 1, r); add(base + 1, ss)
            # beta+, beta- (rear slip, small angle)
            add(base + 2, uy); add(base + 2, r); add(base + 2, ss)
            add(base + 3, uy); add(base + 3, r); add(base + 3, ss)
            # steer envelope +, -
            add(base + 4, uy); add(base + 4, r); add(base + 4, dend); add(base + 4, sf)
            add(base + 5, uy); add(base + 5, r); add(base + 5, dend); add(base + 5, sf)
            # environment
            add(base + 6, e); add(base + 6, se)
            add(base + 7, e); add(base + 7, se)
            # slew rows k = 1..N-1
            ks = np.arange(1, N)
            srow = j * per_rows + _NODE_ROWS * N + (ks - 1)
            add(srow, L.d(j, ks)); add(srow, L.d(j, ks - 1))
        self._per_rows = per_rows
        self._G = FixedPattern(np.concatenate(rows), np.concatenate(cols), (per_rows * self.n_traj, L.n))
        # Constant part of h_l (node rows are one-sided).
        self._h_l = np.full(per_rows * self.n_traj, -np.inf)
        self._h_u = np.zeros(per_rows * self.n_traj)
        dt = self.horizon.dt
        v = self.params.delta_rate_max
        for j in range(self.n_traj):
            s0 = j * per_rows + _NODE_ROWS * N
            self._h_l[s0 : s0 + N - 1] = -v * dt[: N - 1]
            self._h_u[s0 : s0 + N - 1] = v * dt[: N - 1]

    def _build_cost(self) -> None:
        N, L, w = self.N, self.layout, self.weights
        rows, cols, vals = [], [], []
        qd = w.q_diag
        k = np.arange(1, N + 1)
        diag = np.zeros(L.n)
        for j, role in enumerate(self.roles):
            nodes = k if role is Role.NOMINAL else np.array([N])
            for i in range(4):
                if qd[i] > 0:
                    diag[L.x(j, nodes, i)] += 2.0 * qd[i]
            r = w.r_slew if role is Role.NOMINAL else w.r_slew_contingency
            if r > 0:
                kd = np.arange(N)
                dcol = L.d(j, kd)
                diag[dcol] += 2.0 * r  # (delta^k - delta^{k-1})^2, k = 0..N-1
                diag[dcol[:-1]] += 2.0 * r
                rows.append(dcol[:-1])
                cols.append(dcol[1:])
                vals.append(np.full(N - 1, -2.0 * r))
        nzd = np.nonzero(diag)[0]
        rows.append(nzd); cols.append(nzd); vals.append(diag[nzd])
        rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
        upper_r = np.minimum(rows, cols)
        upper_c = np.maximum(rows, cols)
        self.P = sp.csc_matrix((vals, (upper_r, upper_c)), shape=(L.n, L.n))
        self.P.sum_duplicates()
        self.P.sort_indices()
        q = np.zeros(L.n)
        for j in range(self.n_traj):
            q[L.ss(j, k)] = w.w_stab
            q[L.se(j, k)] = w.w_env
            q[L.sf(j, k)] = w.w_steer
        self._q0 = q
        # Coefficient of delta_prev in q (from the slew terms at k = 0).
        self._q_prev = -2.0 * sum(
            (w.r_slew if role is Role.NOMINAL else w.r_slew_contingency) for role in self.roles
        )

    def _build_bounds(self) -> None:
        N, L = self.N, self.layout
        x_l = np.full(L.n, -np.inf)
        x_u = np.full(L.n, np.inf)
        dmax = self.params.delta_max
        k = np.arange(1, N + 1)
        for j in range(self.n_traj):
            d = L.d(j, np.arange(1, N))
            x_l[d], x_u[d] = -dmax, dmax
            x_l[L.ss(j, k)] = 0.0
            x_l[L.se(j, k)] = 0.0
            x_l[L.sf(j, k)] = 0.0
        self._x_l, self._x_u = x_l, x_u

    # ------------------------------------------------------------------ numbers
    def update(self, x0: np.ndarray, delta_prev: float, stages: list[StageData]) -> QPData:
        """QP numbers for one control step.

        Parameters
        ----------
        x0 : ndarray, shape (4,)
            Measured MPC state.
        delta_prev : float
            Last applied steer [rad] (slew reference ``delta^{-1}``).
        stages : list of StageData, one per trajectory

        Returns
        -------
        QPData
            Deferred (:meth:`QPData.deferred`): its tree form and its flat arrays are built on
            first use. The flat ``P``, ``A``, ``G`` and ``h_l`` are this assembler's own arrays
            (the fixed patterns are filled in place), so building another QP's overwrites them:
            copy a QPData to keep it.
        """
        if len(stages) != self.n_traj:
            raise ValueError(f"expected {self.n_traj} trajectories of stage data, got {len(stages)}")
        x0_kept = np.array(x0, dtype=float)
        stages_kept = stages if isinstance(stages, StageBatch) else list(stages)
        delta_prev = float(delta_prev)
        return QPData.deferred(
            lambda: self._flat(x0_kept, delta_prev, stages_kept),
            tree_source=lambda: self.tree(x0_kept, delta_prev, stages_kept),
        )

    def _flat(self, x0: np.ndarray, delta_prev: float, stages: list[StageData]) -> QPData:
        """The flat QP of :meth:`update`."""
        N = self.N
        x0 = np.asarray(x0, dtype=float)
        a_vals, b_parts, g_vals = [], [], []
        h_u = self._h_u.copy()
        b_rear = self.params.b
        for j, st in enumerate(stages):
            d = st.disc
            a_vals.append(np.ones(4 * N))
            a_vals.append(-d.Phi[1:].ravel())
            a_vals.append(-d.Bu.ravel())
            a_vals.append(-d.Bn[self._foh].ravel())
            bj = d.cd.copy()
            bj[0] += d.Phi[0] @ x0
            b_parts.append(bj.ravel())
            inv_ux = 1.0 / st.ux
            ja = st.lin.ja_f  # (N, 2)
            ones = np.ones(N)
            # Per node, in the order of _build_inequalities.
            block = np.stack(
                [
                    ones, -ones,
                    -ones, -ones,
                    inv_ux, -b_rear * inv_ux, -ones,
                    -inv_ux, b_rear * inv_ux, -ones,
                    ja[:, 0], ja[:, 1], -ones, -ones,
                    -ja[:, 0], -ja[:, 1], ones, -ones,
                    ones, -ones,
                    -ones, -ones,
                ],
                axis=1,
            )
            g_vals.append(_node_major(block))
            # Slew rows: +1 on delta^k (all k), then -1 on delta^(k-1), in the group-major COO
            # order of _build_inequalities (interleaving them made the rows delta^k + delta^(k-1)
            # whenever N - 1 was even).
            g_vals.append(np.concatenate([np.ones(N - 1), -np.ones(N - 1)]))
            base = j * self._per_rows + _NODE_ROWS * np.arange(N)
            rmax = st.mu * GRAVITY * inv_ux
            h_u[base + 0] = rmax
            h_u[base + 1] = rmax
            h_u[base + 2] = st.lin.alpha_r_peak
            h_u[base + 3] = st.lin.alpha_r_peak
            h_u[base + 4] = st.lin.alpha_f_band - st.lin.alpha_f0
            h_u[base + 5] = st.lin.alpha_f_band + st.lin.alpha_f0
            h_u[base + 6] = st.e_hi
            h_u[base + 7] = -st.e_lo
        A = self._A.fill(np.concatenate(a_vals))
        G = self._G.fill(np.concatenate(g_vals))
        q = self.linear_cost(delta_prev)
        x_l, x_u = self._x_l.copy(), self._x_u.copy()
        x_l[0], x_u[0] = self.root_bounds(delta_prev)
        return QPData(P=self.P, q=q, A=A, b=np.concatenate(b_parts), G=G, h_l=self._h_l, h_u=h_u, x_l=x_l, x_u=x_u)

    def tree(self, x0: np.ndarray, delta_prev: float, stages: list[StageData]) -> TreeQP:
        """The QP of :meth:`update`, stage by stage for a tree solver (:mod:`cmpc.mpc.tree`)."""
        return build_tree(self, x0, delta_prev, stages)

    @property
    def full_P(self) -> sp.csr_matrix:
        """The symmetric cost Hessian (``P`` holds its upper triangle); built once."""
        full = self.__dict__.get("_full_P")
        if full is None:
            full = self.__dict__["_full_P"] = (self.P + self.P.T - sp.diags(self.P.diagonal())).tocsr()
        return full

    def linear_cost(self, delta_prev: float) -> np.ndarray:
        """The linear cost ``q`` (slack prices, and the slew term of ``delta^0``)."""
        q = self._q0.copy()
        q[0] += self._q_prev * delta_prev
        return q

    def root_bounds(self, delta_prev: float) -> tuple[float, float]:
        """Bounds of the shared input ``delta^0``: steer limit and one control period of slew."""
        dmax = self.params.delta_max
        step = self.params.delta_rate_max * self.control_period
        lo = max(-dmax, delta_prev - step)
        hi = min(dmax, delta_prev + step)
        if lo > hi:  # previous command outside the limits: move toward them as fast as allowed
            lo = hi = float(np.clip(delta_prev, -dmax, dmax))
        return lo, hi

    def unpack(self, z: np.ndarray, x0: np.ndarray) -> list[TrajectorySolution]:
        """Split a solution vector into one :class:`TrajectorySolution` per trajectory."""
        N, L = self.N, self.layout
        out = []
        k = np.arange(1, N + 1)
        for j in range(self.n_traj):
            o = L.off(j)
            x = np.vstack([np.asarray(x0, dtype=float)[None, :], z[o : o + 4 * N].reshape(N, 4)])
            delta = z[L.d(j, np.arange(N))]
            out.append(
                TrajectorySolution(
                    x=x,
                    delta=delta,
                    slack_stab=z[L.ss(j, k)],
                    slack_env=z[L.se(j, k)],
                    slack_steer=z[L.sf(j, k)],
                )
            )
        return out

    def warm_vector(self, trajs: list[TrajectorySolution]) -> np.ndarray:
        """Inverse of :meth:`unpack` (for warm starts)."""
        N, L = self.N, self.layout
        z = np.zeros(L.n)
        z[0] = trajs[0].delta[0]
        k = np.arange(1, N + 1)
        for j, t in enumerate(trajs):
            o = L.off(j)
            z[o : o + 4 * N] = t.x[1:].ravel()
            z[L.d(j, np.arange(1, N))] = t.delta[1:]
            z[L.ss(j, k)] = t.slack_stab
            z[L.se(j, k)] = t.slack_env
            z[L.sf(j, k)] = t.slack_steer
        return z


def _node_major(block: np.ndarray) -> np.ndarray:
    """Reorder per-node coefficient columns into the COO order of ``_build_inequalities``.

    ``_build_inequalities`` adds, for each entry group (row type, variable), all N nodes at
    once, so the COO order is group-major: group g's N entries, then group g+1's.
    """
    return block.T.ravel()
