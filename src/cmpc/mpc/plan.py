"""The plan: one trajectory's predicted states and inputs, the controller's memory between steps.

A plan is what a QP solution means to the controller (:meth:`Plan.from_solution` reads one
trajectory of :meth:`cmpc.mpc.qp.ContingencyQP.unpack`), what the next step shifts and
linearizes about, and what the simulator logs. It imports numpy only.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, replace

import numpy as np

__all__ = ["Plan", "mean_plan", "plan_change"]


@dataclass(frozen=True)
class Plan:
    """One trajectory's plan, relative to the time it was made.

    Attributes
    ----------
    t0 : float
        Time the plan was made [s].
    t : ndarray, shape (N+1,)
        Node times after ``t0`` [s].
    x : ndarray, shape (N+1, 4)
        MPC states ``[uy, r, dpsi, e]``.
    delta : ndarray, shape (N,)
        Steer node values [rad].
    s : ndarray, shape (N+1,)
        Predicted progress [m].
    slack_stab, slack_env, slack_steer : ndarray, shape (N,)
        Slacks of the stability, environment and steering envelopes at nodes 1..N.
    mu : float
        Friction this trajectory assumes.
    ux : ndarray, shape (N+1,) or None
        Predicted speed [m/s] (longitudinal MPC; None when the speed is a known profile).
    fx : ndarray, shape (N,) or None
        Longitudinal force node values [N] (longitudinal MPC; None otherwise).
    """

    t0: float
    t: np.ndarray
    x: np.ndarray
    delta: np.ndarray
    s: np.ndarray
    slack_stab: np.ndarray
    slack_env: np.ndarray
    slack_steer: np.ndarray
    mu: float
    ux: np.ndarray | None = None
    fx: np.ndarray | None = None

    @classmethod
    def from_solution(
        cls, solution: Mapping[str, np.ndarray], j: int, *, t0: float, t: np.ndarray, s: np.ndarray, mu: float
    ) -> "Plan":
        """Trajectory ``j`` of a QP solution as a plan.

        Parameters
        ----------
        solution : mapping of str to ndarray
            Arrays over trajectories: ``"x"`` (M, N+1, 4), ``"delta"``, ``"slack_stab"``,
            ``"slack_env"``, ``"slack_steer"`` (M, N) (:meth:`cmpc.mpc.qp.ContingencyQP.unpack`).
        j : int
            Trajectory index.
        t0 : float
            Time the plan is made [s].
        t : ndarray, shape (N+1,)
            Node times after ``t0`` [s].
        s : ndarray, shape (N+1,)
            Predicted progress [m] (the solution does not contain it).
        mu : float
            Friction the trajectory assumes.

        Returns
        -------
        Plan
        """
        return cls(
            t0, t, solution["x"][j], solution["delta"][j], s,
            solution["slack_stab"][j], solution["slack_env"][j], solution["slack_steer"][j], mu,
        )


def mean_plan(a: Plan, b: Plan) -> Plan:
    """The plan halfway between two plans on the same nodes (states, steer and progress).

    Parameters
    ----------
    a, b : Plan
        Plans shifted to the same time; ``a`` gives everything else.
    """
    return replace(a, x=0.5 * (a.x + b.x), delta=0.5 * (a.delta + b.delta), s=0.5 * (a.s + b.s))


def plan_change(new: tuple[Plan, ...], old: tuple[Plan, ...]) -> tuple[float, float]:
    """The largest steer change [rad] and lateral-position change [m] of any plan, any node.

    Parameters
    ----------
    new, old : tuple of Plan
        Plans on the same nodes: a pass's solution and what it was linearized about.
    """
    d_steer = max(float(np.max(np.abs(a.delta - b.delta))) for a, b in zip(new, old))
    d_e = max(float(np.max(np.abs(a.x[:, 3] - b.x[:, 3]))) for a, b in zip(new, old))
    return d_steer, d_e
