"""The trajectories' roles (:class:`Role`) and what each role's cost carries that depends on the
whole set of trajectories (:func:`proximal_weights`); :mod:`cmpc.mpc.qp` states the costs."""

from __future__ import annotations

from collections.abc import Sequence
from enum import Enum

import numpy as np

from cmpc.config.controller import Weights

__all__ = ["Role", "proximal_weights"]


class Role(Enum):
    """What a trajectory is for, which decides its cost."""

    NOMINAL = "nominal"  # tracking cost at every node, slew cost (5a)
    CONTINGENCY = "contingency"  # terminal tracking cost only (5a)


def proximal_weights(weights: Weights, roles: Sequence[Role]) -> np.ndarray:
    """The proximal term's weight r of each trajectory [1/rad^2] (0: no term on it).

    A contingency has ``r_prox_contingency``; the nominal ``r_prox_nominal`` next to
    contingencies and ``r_prox_dmpc`` when it is the only trajectory (DMPC). Every trajectory
    with ``r > 0`` also carries ``r_prox_shared`` on ``delta^0`` (docs/design.md, "Steering
    smoothness").

    Parameters
    ----------
    weights : Weights
        The cost weights.
    roles : sequence of Role
        The trajectories, nominal first.

    Returns
    -------
    ndarray, shape (len(roles),)
    """
    alone = len(roles) == 1
    nominal = weights.r_prox_dmpc if alone else weights.r_prox_nominal
    return np.array([nominal if role is Role.NOMINAL else weights.r_prox_contingency for role in roles], dtype=float)
