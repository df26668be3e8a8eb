"""The backend protocol: set up with a pattern, update numbers, solve, get a typed result.

Backends consume the problem forms of :mod:`cmpc.solvers.forms`; they know nothing of vehicles
or of the contingency QP's meaning.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum
from typing import Protocol, runtime_checkable

import numpy as np

from cmpc.solvers.forms import QPData

__all__ = ["SolveStatus", "SolveResult", "QPBackend"]


class SolveStatus(Enum):
    """Outcome of one QP solve. Only ``SOLVED`` carries a solution the controller may apply."""

    SOLVED = "solved"
    MAX_ITERATIONS = "max_iterations"
    PRIMAL_INFEASIBLE = "primal_infeasible"
    DUAL_INFEASIBLE = "dual_infeasible"
    NUMERICAL_ERROR = "numerical_error"
    INVALID_DATA = "invalid_data"  # NaN or inf where numbers must be finite
    FAILED = "failed"  # anything else a backend reports (including an exception it raised)

    @property
    def ok(self) -> bool:
        """True for ``SOLVED``, the only status with a solution to apply."""
        return self is SolveStatus.SOLVED


@dataclass(frozen=True)
class SolveResult:
    """What a backend returns.

    Attributes
    ----------
    status : SolveStatus
    z : ndarray or None
        Primal solution, shape (n,); None unless ``status.ok``.
    objective : float
        ``1/2 z'Pz + q'z`` (NaN without a solution).
    iterations : int
    solve_time : float
        Wall time of the backend's solve call [s].
    y_eq, y_ineq, y_box : ndarray or None
        Multipliers of ``A z = b``, of ``G z`` (positive on the upper side, negative on the lower)
        and of the variable bounds (same sign convention), for KKT checks.
    """

    status: SolveStatus
    z: np.ndarray | None
    objective: float
    iterations: int
    solve_time: float
    y_eq: np.ndarray | None = None
    y_ineq: np.ndarray | None = None
    y_box: np.ndarray | None = None
    message: str = ""



@runtime_checkable
class QPBackend(Protocol):
    """A QP solver behind cmpc's controller.

    ``setup`` receives the first QP (its pattern stays fixed afterwards), ``update`` new numbers
    on the same pattern, ``solve`` returns a :class:`SolveResult` and never raises for a
    numerical failure. A backend with a true ``supports_warm_start`` attribute is given the
    previous plan, shifted in time, as ``warm_start`` (interior-point backends ignore it).
    """

    name: str

    def setup(self, qp: QPData) -> None:
        """Take the first QP; its sparsity pattern stays fixed for every later :meth:`update`.

        Parameters
        ----------
        qp : QPData
            The flat QP (a structured backend reads ``qp.tree`` instead).
        """
        ...

    def update(self, qp: QPData) -> None:
        """Take new numbers on the pattern of :meth:`setup`.

        Parameters
        ----------
        qp : QPData
            Same pattern as the QP of :meth:`setup`.
        """
        ...

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
        """Solve the QP of the last :meth:`setup` or :meth:`update`.

        Parameters
        ----------
        warm_start : ndarray, shape (n,), optional
            A primal start (only for a backend with a true ``supports_warm_start``).

        Returns
        -------
        SolveResult
            Never raises for a numerical failure: that is a status.

        Raises
        ------
        RuntimeError
            If called before :meth:`setup`.
        """
        ...


def finite_data(qp: QPData) -> bool:
    """True if every number that must be finite is (bounds may be infinite).

    Parameters
    ----------
    qp : QPData

    Returns
    -------
    bool
    """
    arrays = (qp.P.data, qp.q, qp.A.data, qp.b, qp.G.data)
    if not all(np.all(np.isfinite(a)) for a in arrays):
        return False
    bounds = (qp.h_l, qp.h_u, qp.x_l, qp.x_u)
    return not any(np.any(np.isnan(a)) for a in bounds)
