"""Reading a contingency QP's solution back as trajectories, and plans as a solution vector.

:class:`SolutionReadback` is the part of :class:`cmpc.mpc.qp.ContingencyQP` that maps between
a flat solution vector (what every backend returns) and the trajectories' arrays; it relies on
the assembler's ``N``, ``n_traj``, ``structure`` and last tree (``_last``), and on the stage
layout of :mod:`cmpc.mpc.rows`.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from cmpc.mpc.plan import Plan
from cmpc.mpc.rows import NW, SLACKS
from cmpc.mpc.rows import VAR as _VAR
from cmpc.solvers.forms import QPData, TreeQP

__all__ = ["SolutionReadback"]

_D, _DPREV = _VAR["delta"], _VAR["delta_prev"]  # stage columns of the steer and the previous steer


class SolutionReadback:
    """Solution vector <-> trajectories, for an assembler of the contingency QP's tree."""

    def _tree_of(self, qp: "QPData | TreeQP | None") -> TreeQP:
        tree = self._last if qp is None else (qp if isinstance(qp, TreeQP) else qp.tree)
        if tree is None or tree.structure is not self.structure:
            raise ValueError("not a QP of this assembler (build one with update or tree first)")
        return tree

    def unpack(self, z: np.ndarray, qp: "QPData | TreeQP | None" = None) -> dict[str, np.ndarray]:
        """The trajectories of a solution, as arrays over trajectories.

        Parameters
        ----------
        z : ndarray, shape (n,)
            A flat solution vector (what every backend returns).
        qp : QPData or TreeQP, optional
            The QP ``z`` solves (default: the last one this assembler built).

        Returns
        -------
        dict of str to ndarray
            ``"x"`` (M, N+1, 4) model states (``x[:, 0]`` the measured state,
            ``x^k = y_k + Bn_(k-1) delta^k``), ``"delta"`` (M, N) steer node values (``delta[:, 0]``
            shared), ``"slack_stab"``, ``"slack_env"``, ``"slack_steer"`` (M, N) at nodes 1..N.
            :meth:`cmpc.mpc.plan.Plan.from_solution` makes one trajectory's Plan of it.
        """
        tree = self._tree_of(qp)
        w = tree.to_tree(z)
        N = self.N
        x = w[:, :, 0:4] + tree.context.Bn_prev * w[:, :, _D, None]
        x[:, 0] = tree.x0[:4]
        return {
            "x": x,
            "delta": w[:, :N, _D].copy(),
            **{name: w[:, 1:, _VAR[s]].copy() for name, s in zip(("slack_stab", "slack_env", "slack_steer"), SLACKS)},
        }

    def warm_vector(self, plans: Sequence[Plan], qp: "QPData | TreeQP | None" = None) -> np.ndarray:
        """The flat vector of a set of plans (for warm starts; inverse of :meth:`unpack`).

        Parameters
        ----------
        plans : sequence of Plan, one per trajectory
            ``plans[0].delta[0]`` is taken as the shared input.
        qp : QPData or TreeQP, optional
            The QP to start (default: the last one this assembler built).

        Returns
        -------
        ndarray, shape (n,)
        """
        tree = self._tree_of(qp)
        if len(plans) != self.n_traj:
            raise ValueError(f"expected {self.n_traj} plans, got {len(plans)}")
        N = self.N
        w = np.zeros((self.n_traj, N + 1, NW))
        for j, p in enumerate(plans):
            w[j, :N, _D] = p.delta
            w[j, 1:, _DPREV] = p.delta
            w[j, 1:, 0:4] = p.x[1:] - tree.context.Bn_prev[j, 1:] * w[j, 1:, _D, None]
            for name, s in zip(("slack_stab", "slack_env", "slack_steer"), SLACKS):
                w[j, 1:, _VAR[s]] = getattr(p, name)
        w[:, 0, _D] = plans[0].delta[0]
        return tree.to_flat(w)
