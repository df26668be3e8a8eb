"""OSQP (ADMM) backend, with tolerances tight enough for the controller (measured: at its
defaults it was wrong by up to 0.03 rad on this QP)."""

from __future__ import annotations

import time

import numpy as np
import osqp
import scipy.sparse as sp

from cmpc.solvers.settings import BackendSettings, default_settings
from cmpc.solvers.forms import QPData
from cmpc.solvers.base import SolveResult, SolveStatus, finite_data

_S = osqp.SolverStatus
# OSQP reports "inaccurate" when it stops at max_iter or the time limit with only 10x looser
# tolerances met: not a solution the controller may apply.
_STATUS = {
    _S.OSQP_SOLVED: SolveStatus.SOLVED,
    _S.OSQP_SOLVED_INACCURATE: SolveStatus.MAX_ITERATIONS,
    _S.OSQP_MAX_ITER_REACHED: SolveStatus.MAX_ITERATIONS,
    _S.OSQP_TIME_LIMIT_REACHED: SolveStatus.MAX_ITERATIONS,
    _S.OSQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    _S.OSQP_PRIMAL_INFEASIBLE_INACCURATE: SolveStatus.PRIMAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    _S.OSQP_DUAL_INFEASIBLE_INACCURATE: SolveStatus.DUAL_INFEASIBLE,
}


class OsqpBackend:
    """OSQP with ``l <= [A; G; I] z <= u``, set up once and updated in place."""

    name = "osqp"
    supports_warm_start = True  # ADMM starts from a given primal point

    def __init__(self, settings: BackendSettings = default_settings("osqp")):
        self.settings = settings
        self._solver = None
        self._qp: QPData | None = None
        self._bad = False

    def _stack(self, qp: QPData):
        eye = sp.identity(qp.n, format="csc")
        M = sp.vstack([qp.A, qp.G, eye], format="csc")
        lo = np.concatenate([qp.b, qp.h_l, qp.x_l])
        hi = np.concatenate([qp.b, qp.h_u, qp.x_u])
        return M, np.maximum(lo, -1e30), np.minimum(hi, 1e30)

    def setup(self, qp: QPData) -> None:
        """Take the first QP (see :meth:`cmpc.solvers.base.QPBackend.setup`).

        Parameters
        ----------
        qp : QPData
        """
        self._qp = qp
        self._bad = not finite_data(qp)
        if self._bad:
            return
        M, lo, hi = self._stack(qp)
        self._m = M.shape[0]
        extra = {}
        if self.settings.time_limit is not None:
            extra["time_limit"] = self.settings.time_limit
        self._solver = osqp.OSQP()
        self._solver.setup(
            qp.P, qp.q, M, lo, hi, verbose=False, eps_abs=self.settings.eps_abs,
            eps_rel=self.settings.eps_rel, max_iter=self.settings.max_iter, polishing=True, **extra,
        )

    def update(self, qp: QPData) -> None:
        """Take new numbers on the same pattern (see :meth:`cmpc.solvers.base.QPBackend.update`).

        Parameters
        ----------
        qp : QPData
        """
        if self._solver is None:
            self.setup(qp)
            return
        self._qp = qp
        self._bad = not finite_data(qp)
        if self._bad:
            return
        M, lo, hi = self._stack(qp)
        self._solver.update(q=qp.q, l=lo, u=hi, Px=sp.triu(qp.P).tocsc().data, Ax=M.data)

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
        """Solve the current QP (see :meth:`cmpc.solvers.base.QPBackend.solve`).

        Parameters
        ----------
        warm_start : ndarray, shape (n,), optional
            Primal start; None starts cold (see the comment in the code).

        Returns
        -------
        SolveResult
        """
        qp = self._qp
        if qp is None:
            raise RuntimeError("OsqpBackend.solve called before setup")
        if self._bad or self._solver is None:
            return SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message="non-finite QP data")
        # OSQP starts from its last iterate unless told otherwise. Started from the previous
        # step's solution, its relative dual criterion (scaled by multipliers of order 1e4, the
        # slack prices) was met early: "solved" with u0 off by 1.4e-3 rad on a stored DMPC QP
        # that a cold start solves to 2e-5. So start cold unless a warm start is given.
        if warm_start is not None:
            self._solver.warm_start(x=warm_start)
        else:
            self._solver.warm_start(x=np.zeros(qp.n), y=np.zeros(self._m))
        t0 = time.perf_counter()
        try:
            res = self._solver.solve(raise_error=False)
        except Exception as exc:
            return SolveResult(SolveStatus.FAILED, None, float("nan"), 0, time.perf_counter() - t0, message=str(exc))
        elapsed = time.perf_counter() - t0
        text = str(res.info.status)
        iters = int(res.info.iter)
        status = _STATUS.get(res.info.status_val, SolveStatus.FAILED)
        if not status.ok:
            return SolveResult(status, None, float("nan"), iters, elapsed, message=text)
        z = np.array(res.x)
        y = np.array(res.y)
        m_eq, m_g = qp.A.shape[0], qp.G.shape[0]
        return SolveResult(
            status, z, qp.objective(z), iters, elapsed,
            y_eq=y[:m_eq], y_ineq=y[m_eq : m_eq + m_g], y_box=y[m_eq + m_g :],
        )
