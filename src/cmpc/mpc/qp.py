"""The contingency QP (paper eqs. 5a-5f), declared once, stage by stage.

One nominal trajectory and K >= 0 contingency trajectories share their first input
``delta^0`` (5f). Each trajectory has its own dynamics (4b), input and slew bounds (5c),
stability envelope (5d), steering envelope (front slip inside the tire's useful band, see
docs/design.md, 'Tire band') and environment envelope (5e); the envelopes are soft, with
per-node slacks priced linearly by W (5a-5b), optionally plus a quadratic part.

The QP is a tree (:class:`cmpc.solvers.forms.TreeQP`): one root (the measured state and
``delta^0``) and one branch of N stages per trajectory. Node k of branch j has

- the stage state ``xi_k = [y_k (4), delta^(k-1)]`` and input
  ``u_k = [delta^k, sigma_stab^k, sigma_env^k, sigma_steer^k]`` (:data:`STAGE_VARIABLES`);
- the dynamics ``y_(k+1) = Phi_k y_k + (Phi_k Bn_(k-1) + Bu_k) delta^k + cd_k``, with the
  first-order-hold substitution ``y_k = x^k - Bn_(k-1) delta^k``: a FOH stage couples
  ``delta^(k+1)`` into ``x^(k+1)``, and in ``y`` the model is causal. Every cost or row on the
  model state ``x^k`` is one on ``(y_k, delta^k)`` at node k; carrying ``delta^(k-1)`` in the
  state makes the slew terms stage-local;
- the costs of its :class:`Role` (tracking, slew, slack prices; for a contingency and for
  DMPC's nominal, with a reference given, the proximal term on its first inputs and delta^0,
  :func:`proximal_weights`, docs/design.md, "Steering smoothness");
- one row per entry of :attr:`ContingencyQP.ROW_KINDS` (:class:`RowKind`), two for a soft
  envelope (its upper and its lower side), then one ``sigma >= 0`` row per slack.

The tree form is the one the riccati backend solves; the flat form the sparse backends solve
is derived from it (:func:`cmpc.solvers.forms.flatten`), so every row is written once, here.
Adding a constraint kind is one entry of ``ROW_KINDS`` (:mod:`cmpc.mpc.rows`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from cmpc.config.controller import Horizon, Weights
from cmpc.mpc import ckernels as _ck
from cmpc.mpc.readback import SolutionReadback
from cmpc.mpc.roles import Role, proximal_weights
from cmpc.mpc.rows import MODEL_STATE as _X
from cmpc.mpc.rows import NU, NW, NX, ROW_KINDS, SLACKS, STAGE_VARIABLES, RowKind
from cmpc.mpc.rows import VAR as _VAR
from cmpc.mpc.rows import coefficient as _coef
from cmpc.mpc.rows import value_of as _value
from cmpc.mpc.slack_prices import RelativeSlackPrices
from cmpc.mpc.stages import StageBatch, StageData, StageView
from cmpc.physics.vehicle import VehicleParams
from cmpc.solvers.forms import QPData, TreeQP, TreeStructure

__all__ = [
    "Role",
    "proximal_weights",
    "StageData",
    "StageBatch",
    "StageView",
    "RowKind",
    "ROW_KINDS",
    "STAGE_VARIABLES",
    "QPData",
    "ContingencyQP",
]

_D, _DPREV = _VAR["delta"], _VAR["delta_prev"]  # stage columns of the steer and the previous steer

# The largest of the paper's slack prices (w_steer, 5000 per rad): with relative slacks a step's
# cost is divided by its largest slack price over this, so that no price exceeds the range the
# solvers' starts were set for (ContingencyQP.cost_scale).
PRICE_SCALE = 5000.0

# [rad] Narrowest interval for delta^0: a previous command outside the steer limits pins
# delta^0 to the limit (lo = hi), which an interior-point method cannot hold exactly.
_ROOT_MIN_WIDTH = 1e-9


@dataclass(frozen=True)
class _Readback:
    """What reading a solution back needs beyond the tree: ``x^k = y_k + Bn_prev[k] delta^k``."""

    Bn_prev: np.ndarray  # (M, N+1, 4), zero at the root


class ContingencyQP(SolutionReadback, RelativeSlackPrices):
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
    trajectory_weights : sequence of float, optional
        One positive weight per trajectory (``(1 - sum P, P_1, ..., P_K)``, see
        :attr:`cmpc.config.controller.ControllerConfig.trajectory_weights`) multiplying that
        trajectory's whole cost: tracking, slew and slack prices. None (the default) is the
        paper's unweighted sum.

    Attributes
    ----------
    ROW_KINDS : tuple of RowKind
        The constraint rows of every node (a subclass may extend it: one entry per kind).
    end_input : ndarray of int, shape (N,)
        Index of the steer at the end of each stage (k+1 on FOH stages, k on ZOH stages).
    cost_scale : float
        What the last update divided the whole cost by (1 unless relative slacks priced above
        :data:`PRICE_SCALE`): the QP's objective is the cost (5a) over it, its minimizer the same.
    """

    ROW_KINDS: tuple[RowKind, ...] = ROW_KINDS
    ROOT_INPUT_ROW = "steer_limit"  # the kind whose root row bounds delta^0

    def __init__(
        self,
        horizon: Horizon,
        roles: tuple[Role, ...],
        weights: Weights,
        params: VehicleParams,
        control_period: float,
        trajectory_weights: Sequence[float] | None = None,
    ):
        roles = tuple(Role(r) for r in roles)
        if trajectory_weights is not None:
            trajectory_weights = tuple(float(v) for v in trajectory_weights)
            if len(trajectory_weights) != len(roles) or not all(
                math.isfinite(v) and v > 0 for v in trajectory_weights
            ):
                raise ValueError(
                    f"trajectory_weights must be {len(roles)} finite numbers > 0 (one per trajectory), "
                    f"got {trajectory_weights}"
                )
        self.trajectory_weights = trajectory_weights
        if not roles or roles[0] is not Role.NOMINAL:
            raise ValueError(f"roles must start with Role.NOMINAL, got {roles}")
        if horizon.n < 2:
            raise ValueError(f"the QP needs a horizon of at least 2 stages, got {horizon.n}")
        if not (math.isfinite(control_period) and control_period > 0):
            raise ValueError(f"control_period must be > 0, got {control_period}")
        names = [k.name for k in self.ROW_KINDS]
        if len(set(names)) != len(names) or self.ROOT_INPUT_ROW not in names:
            raise ValueError(f"ROW_KINDS need unique names and a {self.ROOT_INPUT_ROW!r} kind, got {names}")
        self.horizon = horizon
        self.roles = roles
        self.weights = weights
        self.params = params
        self.control_period = control_period
        # The trajectories whose slacks are fractions of their bounds (Weights.slack_priority_scope).
        self._relative = np.array([weights.relative_for(r is Role.CONTINGENCY) for r in roles], dtype=bool)
        self._all_relative = bool(self._relative.all())
        self.N = horizon.n
        self._foh = horizon.foh_mask  # (N,) True on FOH stages (never the last)
        self.end_input = np.where(self._foh, np.arange(self.N) + 1, np.arange(self.N))
        # The FOH and the ZOH stages among the first n (n = N or N - 1), as slices where they are
        # runs (the usual two-rate horizon), else as indices: what boolean masks select, cheaper.
        self._holds = {n: (_selector(self._foh[:n]), _selector(~self._foh[:n])) for n in (self.N, self.N - 1)}
        self._foh_u8 = self._foh.astype(np.uint8)
        rows, r = {}, 0
        for kind in self.ROW_KINDS:
            rows[kind.name] = tuple(range(r, r + kind.n_rows))
            r += kind.n_rows
        self._rows = rows  # kind name -> its row indices at a node
        self._slack_rows = {s: r + i for i, s in enumerate(SLACKS)}
        self.NC = r + len(SLACKS)
        self._last: TreeQP | None = None
        self.cost_scale = 1.0  # what the last update divided the cost by (relative slacks only)
        self._template()

    @property
    def n_traj(self) -> int:
        """Number of trajectories (branches of the tree)."""
        return len(self.roles)

    def rows_of(self, kind: str) -> tuple[int, ...]:
        """Indices of a row kind's rows among a node's NC rows.

        Parameters
        ----------
        kind : str
            A name in :attr:`ROW_KINDS`.

        Returns
        -------
        tuple of int
        """
        return self._rows[kind]

    # ------------------------------------------------------------------ once per assembler
    def _template(self) -> None:
        """The numbers that depend only on the assembler, and the tree's structure."""
        N, M, NC = self.N, self.n_traj, self.NC
        w, prm = self.weights, self.params
        B = np.zeros((M, N, NX, NU))
        B[:, :, 4, 0] = 1.0  # the state carries the previous steer
        qd2 = 2.0 * w.q_diag
        track = np.zeros((M, N + 1))
        H = np.zeros((M, N + 1, NW, NW))
        for j, role in enumerate(self.roles):
            track[j, 1:] = 1.0 if role is Role.NOMINAL else w.q_contingency_path  # (the tail's tie-break)
            track[j, N] = 1.0
            r = w.r_slew if role is Role.NOMINAL else w.r_slew_contingency
            if r > 0:  # r (delta^k - delta^(k-1))^2, k = 0..N-1
                _add_slew(H[j, :N], r)
            if role is not Role.NOMINAL and w.r_slew_contingency_tail > 0:  # its moves k > prox_stages
                _add_slew(H[j, min(w.prox_stages + 1, N):N], w.r_slew_contingency_tail)
        H[:, :, np.arange(4), np.arange(4)] += track[..., None] * qd2  # tracking cost on y
        for s, quad in zip(SLACKS, (w.w_stab_quad, w.w_env_quad, w.w_steer_quad)):
            H[:, 1:, _VAR[s], _VAR[s]] += 2.0 * quad  # the slack prices' quadratic parts
        if self.trajectory_weights is not None:  # tracking and slew times the trajectory's weight
            p = np.asarray(self.trajectory_weights)
            H *= p[:, None, None, None]
            track *= p[:, None]
        # Unused inputs: the root's slacks and the last node's steer (they solve to zero).
        for s in SLACKS:
            H[:, 0, _VAR[s], _VAR[s]] += 1.0
        H[:, N, _D, _D] += 1.0
        h = np.zeros((M, N + 1, NW))
        for s, price in zip(SLACKS, (w.w_stab, w.w_env, w.w_steer)):
            h[:, 1:, _VAR[s]] = price
        if self.trajectory_weights is not None:  # each trajectory's whole cost times its weight
            h *= np.asarray(self.trajectory_weights)[:, None, None]

        C = np.zeros((M, N + 1, NC, NW))
        lo = np.full((M, N + 1, NC), -np.inf)
        hi = np.full((M, N + 1, NC), np.inf)
        view = StageView(prm, self.horizon)
        for kind in self.ROW_KINDS:
            if kind.fixed:
                self._write(kind, C, lo, hi, view, None)
        for s, row in self._slack_rows.items():
            C[:, 1:, row, _VAR[s]] = 1.0
            lo[:, 1:, row] = 0.0
        root = self._rows[self.ROOT_INPUT_ROW][0]
        C[0, 0, root, _D] = 1.0  # the root input's bound (its numbers change every step)
        for a in (B, H, h, C, lo, hi):
            a.flags.writeable = False
        self._B, self._H, self._h, self._C, self._lo, self._hi = B, H, h, C, lo, hi
        self._qd2, self._track = qd2, track
        # Proximal term 2 r on the inputs 1..prox_stages of the trajectories whose r > 0 (the
        # contingencies by default, DMPC's nominal, CMPC's with r_prox_nominal); added every step, so the
        # branches are a slice where they are consecutive (the usual order).
        r_traj = proximal_weights(w, self.roles)
        cont = [j for j in range(M) if r_traj[j] > 0]
        n_prox = min(w.prox_stages, N - 1) if cont else 0
        branches = slice(cont[0], M) if cont == list(range(cont[0] if cont else 0, M)) else np.array(cont, dtype=int)
        first = 0 if cont and w.r_prox_shared > 0 else 1  # node 0: the term on the shared delta^0
        self._prox_at = (branches, slice(first, n_prox + 1)) if n_prox or not first else None
        # A weighted trajectory's whole cost is scaled, its damping too: two identical
        # contingencies at P/2 are then one at P (docs/design.md, "Probability-weighted cost").
        scale = np.ones(M) if self.trajectory_weights is None else np.asarray(self.trajectory_weights)
        self._prox2 = np.repeat((2.0 * r_traj * scale)[branches][:, None], n_prox + 1 - first, axis=1)
        self._prox2[:, :1 - first] = (2.0 * w.r_prox_shared * scale)[branches][:, None]
        self._dynamic = tuple(k for k in self.ROW_KINDS if not k.fixed)
        # What the C row writer needs of each kind beyond its numbers, worked out once: the
        # terms' (column, code) and coefficients, and the slack's column (_write_c).
        self._c_terms = {
            k.name: tuple((_VAR[t], 0, a) if t in _X else (0, 1, a) if t == "delta_end" else (_VAR[t], 2, a)
                          for t, a in k.terms.items())
            for k in self.ROW_KINDS
        }
        # Relative slack prices (_relative_prices): the trajectories that take them (a slice where
        # they are a run, what the boolean mask selects), the priority factors, the floors' price
        # factors w_floor w (the first product of the floor, w_floor w b p, done once).
        self._relative_at = _selector(self._relative)
        self._absolute_at = _selector(~self._relative)  # the trajectories that keep absolute slacks
        self._price_factors = w.slack_price_factors()
        self._floor_prices = {s: w.slack_floor * p for s, p in zip(SLACKS, (w.w_stab, w.w_env, w.w_steer))}
        # The nodes 1..K up to Weights.stab_priority_start, where the stability slack keeps the
        # paper's price (K = 0: none); node k is at the end of stage k-1.
        t_node = np.cumsum(self.horizon.dts)
        self._stab_paper_nodes = int(np.count_nonzero(t_node <= w.stab_priority_start + 1e-9))
        self._tw_column = None if self.trajectory_weights is None else np.asarray(self.trajectory_weights)[:, None]
        # The C kernel's (cmpc.mpc.slack_prices): the trajectory weights, flat (ones, not read, without
        # them), and its numbers in the order _step.c's slack_prices reads them.
        tw = None if self._tw_column is None else np.ascontiguousarray(self._tw_column[:, 0], dtype=float)
        self._c_price_tw = np.ones(len(self._relative)) if tw is None else tw
        fp = self._floor_prices
        self._c_price_prm = np.array(
            [w.q_e, *self._price_factors, 1.0 if w.slack_floor > 0 else 0.0, fp["s_stab"], fp["s_env"], fp["s_steer"],
             w.w_stab, float(self._stab_paper_nodes), 0.0 if tw is None else 1.0, *(float(_VAR[s]) for s in SLACKS)])
        self._slack_columns = _selector(np.isin(np.arange(NW), [_VAR[s] for s in SLACKS]))
        self.structure = self._structure()

    def _structure(self) -> TreeStructure:
        """Which entries of the tree exist (see :class:`cmpc.solvers.forms.TreeStructure`)."""
        N, M = self.N, self.n_traj
        var = np.ones((M, N + 1, NW), dtype=bool)
        var[:, 0] = False
        var[:, 0, _D] = True
        var[:, N, _D] = False
        foh_node = np.zeros(N + 1, dtype=bool)  # Bn_(k-1) may be nonzero at node k
        foh_node[1:] = self.horizon.foh_mask
        A = np.zeros((M, N, NX, NX), dtype=bool)
        A[:, :, :4, :4] = True
        B = self._B != 0
        B[:, :, :4, 0] = True
        H = self._H != 0
        tracked = (self._track > 0) & foh_node  # where the tracking cost reaches delta^k
        H[:, :, 0:4, _D] |= tracked[..., None]
        H[:, :, _D, 0:4] |= tracked[..., None]
        H[:, :, _D, _D] |= tracked
        if self._prox_at is not None:
            H[self._prox_at + (_D, _D)] = True
        C = self._C != 0
        for kind in self._dynamic:
            nodes = slice(1, N + 1) if kind.nodes == "states" else slice(1, N)
            for r in self._rows[kind.name]:
                Ck = C[:, nodes, r]
                for t in kind.terms:
                    if t in _X:
                        Ck[..., _VAR[t]] = True
                        Ck[..., _D] |= foh_node[nodes]
                    elif t == "delta_end":
                        foh = self._foh[: Ck.shape[1]]
                        Ck[:, foh, _D] = True
                        Ck[:, ~foh, _DPREV] = True
                    else:
                        Ck[..., _VAR[t]] = True
                if kind.slack is not None:
                    Ck[..., _VAR[kind.slack]] = True
        return TreeStructure(var, A, B, H, C)

    def _write(self, kind: RowKind, C, lo, hi, view: StageView, Bn) -> None:
        """Write one row kind's coefficients and bounds at its nodes (1..N or 1..N-1).

        ``Bn`` (M, N, 4) is ``Bn_(k-1)`` of nodes 1..N: a term ``a x_i^k`` is ``a y_i`` plus
        ``a Bn_i delta^k`` (None for a fixed kind, which has no state terms).
        """
        N = self.N
        n = N if kind.nodes == "states" else N - 1
        rows = self._rows[kind.name]
        if _ck.write_rows is not None and Bn is not None and Bn.shape[-1] == 4 and C.shape[-1] == NW:
            self._write_c(kind, C, lo, hi, view, n, rows)  # the stage layout of cmpc.mpc.rows
            return
        E = C[:, 1 : n + 1, rows[0]]  # (M, n, NW): the expression's coefficients
        scale = None if kind.scale is None else kind.scale(view)[:, :n]
        sub = None
        for t, a in kind.terms.items():
            a = _value(a, view)
            if isinstance(a, np.ndarray) and a.ndim == 2:
                a = a[:, :n]
            if t in _X:
                i = _VAR[t]
                E[..., i] = a if scale is None else scale * a
                part = a * Bn[:, :n, i]
                sub = part if sub is None else sub + part
            elif t == "delta_end":
                foh, zoh = self._holds[n]
                E[:, foh, _D] += a[:, foh] if np.ndim(a) == 2 else a
                E[:, zoh, _DPREV] += a[:, zoh] if np.ndim(a) == 2 else a
            else:
                E[..., _VAR[t]] += a
        if sub is not None:
            E[..., _D] += sub if scale is None else scale * sub
        l_val = None if kind.lo is None else _value(kind.lo, view)
        h_val = None if kind.hi is None else _value(kind.hi, view)
        if kind.slack is None:
            if l_val is not None:
                lo[:, 1 : n + 1, rows[0]] = l_val
            if h_val is not None:
                hi[:, 1 : n + 1, rows[0]] = h_val
            return
        r = 0
        if h_val is not None:
            hi[:, 1 : n + 1, rows[0]] = h_val
            r = 1
        if l_val is not None:
            # The lower side: -expr - sigma <= -lo (0 - a: a zero coefficient stays +0).
            if r:
                np.subtract(0.0, E, out=C[:, 1 : n + 1, rows[1]])
            else:
                np.subtract(0.0, E, out=E)
            hi[:, 1 : n + 1, rows[r]] = -l_val
        ref = -1.0
        if self.weights.relative_slacks and kind.slack_ref is not None:
            ref = -self._slack_units(kind, view)[:, :n]
        for row in rows:
            C[:, 1 : n + 1, row, _VAR[kind.slack]] = ref

    def _write_c(self, kind: RowKind, C, lo, hi, view: StageView, n: int, rows: tuple[int, ...]) -> None:
        """:meth:`_write` by the C kernel (the same operations in the same order, :mod:`cmpc.mpc.ckernels`)."""
        terms = tuple((col, code, _coef(a, view)) for col, code, a in self._c_terms[kind.name])
        scale = None if kind.scale is None else _coef(kind.scale, view)
        l_val = None if kind.lo is None else _coef(kind.lo, view)
        h_val = None if kind.hi is None else _coef(kind.hi, view)
        relative = kind.slack is not None and self.weights.relative_slacks and kind.slack_ref is not None
        ref = self._slack_units(kind, view) if relative else None
        _ck.write_rows(
            C, lo, hi, view.bn_prev, self._foh_u8, _D, _DPREV, n, rows[0], rows[1] if len(rows) > 1 else -1, terms,
            scale, l_val, h_val, -1 if kind.slack is None else _VAR[kind.slack], ref,
        )

    def _cost_scale(self, h: np.ndarray) -> float:
        """What the step's cost is divided by: its largest slack price over :data:`PRICE_SCALE`, at least 1.

        Relative slack prices ``q_e L^2 F^rank`` reach 3.6e5 on a corridor of 18.9 m (F = 10),
        where the interior point, whose start is set for the paper's prices (50 to 5000),
        needed twice the iterations and hit its limit; a positive factor on the whole cost
        leaves the minimizer as it is (docs/design.md, "The contingency's reach").
        """
        top = float(h[:, 1:, self._slack_columns].max())
        return max(1.0, top / PRICE_SCALE)

    # ------------------------------------------------------------------ every step
    def update(
        self, x0: np.ndarray, delta_prev: float, stages: Sequence[StageData], prox_ref: np.ndarray | None = None,
        last_move: float | None = None,
    ) -> QPData:
        """The QP of one control step.

        Parameters
        ----------
        x0 : ndarray, shape (4,)
            Measured MPC state.
        delta_prev : float
            Last applied steer [rad] (slew reference ``delta^{-1}``).
        stages : sequence of StageData (or a StageBatch), one per trajectory
        prox_ref : ndarray, shape (M, N), optional
            Steer node values the stages were linearized about: the reference of the
            proximal term ``r sum_(k=1..prox_stages) (delta^k - prox_ref^k)^2``, and
            ``r_prox_shared`` at k = 0, on each trajectory with ``r > 0`` (the contingencies,
            DMPC's nominal; :func:`proximal_weights`). None: none (the paper's cost).
        last_move : float, optional
            The last move of the command, ``delta^-1 - delta^-2`` [rad]: the reference of the
            move-change cost ``r_move_change (delta^0 - delta^-1 - last_move)^2``. None: no
            such cost.

        Returns
        -------
        QPData
            The flat form, deferred (built on first access, :func:`cmpc.solvers.forms.flatten`),
            with its tree form as ``tree``. The flat matrices are the structure's own arrays,
            filled in place, so flattening another update overwrites them: copy a QPData to keep it.
        """
        return self.tree(x0, delta_prev, stages, prox_ref, last_move).flat()

    def tree(
        self, x0: np.ndarray, delta_prev: float, stages: Sequence[StageData], prox_ref: np.ndarray | None = None,
        last_move: float | None = None,
    ) -> TreeQP:
        """The tree form of the QP of one control step.

        Parameters
        ----------
        x0, delta_prev, stages, prox_ref, last_move
            As in :meth:`update`.

        Returns
        -------
        TreeQP
            Its ``h`` is the assembler's own read-only array (the slack prices do not change),
            or a copy with the proximal term's linear part.
        """
        N, M = self.N, self.n_traj
        if len(stages) != M:
            raise ValueError(f"expected {M} trajectories of stage data, got {len(stages)}")
        batch = StageBatch.of(stages)
        disc = batch.disc
        A, B, c, H, Bn_prev = self._dynamics(disc)
        Bn = Bn_prev[:, 1:]
        h = self._h if prox_ref is None else self._proximal(H, prox_ref)

        # Rows whose numbers change with the stage data.
        C, lo, hi = self._C.copy(), self._lo.copy(), self._hi.copy()
        view = StageView(self.params, self.horizon, batch)
        view.bn_prev = Bn_prev  # the C row writer reads Bn_(k-1) of node k from it
        if self.weights.relative_slacks:
            h = self._relative_prices(h, view)
        r_move = self.weights.r_move_change
        if last_move is not None and r_move > 0:
            if not math.isfinite(last_move):
                raise ValueError(f"last_move must be finite, got {last_move}")
            # r (delta^0 - c)^2 with c = delta^-1 + last_move, on the root (branch 0's block; the
            # root blocks of all branches add up).
            H[0, 0, _D, _D] += 2.0 * r_move
            h = h.copy() if h is self._h else h
            h[0, 0, _D] -= 2.0 * r_move * (float(delta_prev) + float(last_move))
        self.cost_scale = 1.0
        if self.weights.relative_slacks:
            self.cost_scale = scale = self._cost_scale(h)
            if scale > 1.0:  # the same minimizer, with slack prices in the range the solvers start from
                H *= 1.0 / scale
                h = h * (1.0 / scale)
        for kind in self._dynamic:
            self._write(kind, C, lo, hi, view, Bn)
        root = self._rows[self.ROOT_INPUT_ROW][0]
        d_lo, d_hi = self.root_bounds(delta_prev)
        if d_hi - d_lo < _ROOT_MIN_WIDTH:  # a fixed command: an interior point needs some room
            mid = 0.5 * (d_lo + d_hi)
            d_lo, d_hi = mid - 0.5 * _ROOT_MIN_WIDTH, mid + 0.5 * _ROOT_MIN_WIDTH
        lo[0, 0, root] = d_lo
        hi[0, 0, root] = d_hi

        xi0 = np.concatenate((np.asarray(x0, dtype=float), [float(delta_prev)]))
        tree = TreeQP(A=A, B=B, c=c, H=H, h=h, C=C, lo=lo, hi=hi, x0=xi0, structure=self.structure,
                      context=_Readback(Bn_prev))
        self._last = tree
        return tree

    def _dynamics(self, disc) -> tuple[np.ndarray, ...]:
        """The dynamics ``A, B, c``, the cost Hessian ``H`` and ``Bn_prev`` of the discrete stages.

        One call of the C kernel (:mod:`cmpc.mpc.ckernels`, the same sums) where it is built.
        """
        N, M = self.N, self.n_traj
        Phi, Bu, Bn_d, cd = disc.Phi, disc.Bu, disc.Bn, disc.cd  # (M, N, 4, 4), (M, N, 4) x 3
        B, H = self._B.copy(), self._H.copy()
        if _ck.assemble_dynamics is not None:
            arrs = [np.ascontiguousarray(a, dtype=float) for a in (Phi, Bu, Bn_d, cd)]
            if arrs[0].shape == (M, N, 4, 4) and all(a.shape == (M, N, 4) for a in arrs[1:]):
                A, c, Bn_prev = np.empty((M, N, NX, NX)), np.empty((M, N, NX)), np.empty((M, N + 1, 4))
                _ck.assemble_dynamics(*arrs, self._track, self._qd2, A, B, c, H, Bn_prev, _D)
                return A, B, c, H, Bn_prev
        Bn_prev = np.zeros((M, N + 1, 4))
        Bn_prev[:, 1:] = Bn_d  # Bn_(k-1) of node k; 0 on the last stage
        Bn = Bn_prev[:, 1:]
        # Dynamics.
        A = np.zeros((M, N, NX, NX))
        A[:, :, :4, :4] = Phi
        B[:, :, :4, 0] = np.einsum("mkij,mkj->mki", Phi, Bn_prev[:, :N]) + Bu
        c = np.zeros((M, N, NX))
        c[:, :, :4] = cd
        # Costs: x^k = y_k + Bn_(k-1) delta^k, so the tracking cost x'Qx adds Q Bn to the (y, delta)
        # entries and Bn'Q Bn to (delta, delta).
        qb = self._track[:, 1:, None] * Bn * self._qd2  # (M, N, 4), zero where a node has no tracking cost
        H1 = H[:, 1:]
        H1[:, :, 0:4, _D] += qb
        H1[:, :, _D, 0:4] += qb
        H1[:, :, _D, _D] += np.einsum("mka,mka->mk", qb, Bn)
        return A, B, c, H, Bn_prev

    def _proximal(self, H: np.ndarray, prox_ref: np.ndarray) -> np.ndarray:
        """Add the proximal term's quadratic part to ``H`` (in place); ``h`` with its linear part."""
        ref = np.asarray(prox_ref, dtype=float)
        if ref.shape != (self.n_traj, self.N):
            raise ValueError(f"prox_ref must have shape (trajectories, N) = {(self.n_traj, self.N)}, got {ref.shape}")
        if self._prox_at is None:
            return self._h
        branches, nodes = self._prox_at
        used = ref[branches, nodes]
        if not math.isfinite(used.sum()):
            raise ValueError("prox_ref must be finite where the proximal term applies")
        H[branches, nodes, _D, _D] += self._prox2
        h = self._h.copy()
        h[branches, nodes, _D] -= self._prox2 * used
        return h

    def root_bounds(self, delta_prev: float) -> tuple[float, float]:
        """Bounds of the shared input ``delta^0``: steer limit and one control period of slew.

        Parameters
        ----------
        delta_prev : float
            Last applied steer [rad].

        Returns
        -------
        (float, float)
            Lower and upper bound [rad]; a previous command outside the steer limits gives the
            limit as both (move toward the limits as fast as allowed).
        """
        return self.params.steer_window(float(delta_prev), self.control_period)


def _add_slew(H: np.ndarray, r: float) -> None:
    """Add ``r (delta^k - delta^(k-1))^2`` to the stage Hessians ``H`` (nodes, NW, NW), in place."""
    H[:, _D, _D] += 2.0 * r
    H[:, _DPREV, _DPREV] += 2.0 * r
    H[:, _D, _DPREV] -= 2.0 * r
    H[:, _DPREV, _D] -= 2.0 * r


def _selector(mask: np.ndarray) -> "slice | np.ndarray":
    """The entries a boolean mask selects: a slice if they are one run, else their indices."""
    idx = np.flatnonzero(mask)
    if idx.size and idx[-1] - idx[0] + 1 == idx.size:
        return slice(int(idx[0]), int(idx[-1]) + 1)
    return idx
