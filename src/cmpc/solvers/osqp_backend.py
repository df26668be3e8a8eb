"""OSQP (ADMM) backend, with tolerances tight enough for the controller (SPEC §8: at its
defaults it was wrong by up to 0.03 rad on this QP)."""

from __future__ import annotations

import time

import numpy as np
import osqp
import scipy.sparse as sp

from cmpc.qp import QPData
from cmpc.solvers.base import BackendSettings, SolveResult, SolveStatus, finite_data


class OsqpBackend:
    """OSQP with ``l <= [A; G; I] z <= u``, set up once and updated in place."""

    name = "osqp"

    def __init__(self, settings: BackendSettings = BackendSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)):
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
        self._qp = qp
        self._bad = not finite_data(qp)
        if self._bad:
            return
        M, lo, hi = self._stack(qp)
        self._solver = osqp.OSQP()
        self._solver.setup(
            qp.P, qp.q, M, lo, hi, verbose=False, eps_abs=self.settings.eps_abs,
            eps_rel=self.settings.eps_rel, max_iter=self.settings.max_iter, polishing=True,
        )

    def update(self, qp: QPData) -> None:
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
        qp = self._qp
        if qp is None:
            raise RuntimeError("OsqpBackend.solve called before setup")
        if self._bad or self._solver is None:
            return SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message="non-finite QP data")
        if warm_start is not None:
            self._solver.warm_start(x=warm_start)
        t0 = time.perf_counter()
        try:
            res = self._solver.solve()
        except Exception as exc:
            return SolveResult(SolveStatus.FAILED, None, float("nan"), 0, time.perf_counter() - t0, message=str(exc))
        elapsed = time.perf_counter() - t0
        text = str(res.info.status).lower()
        iters = int(res.info.iter)
        if "solved" in text and "inaccurate" not in text:
            status = SolveStatus.SOLVED
        elif "max" in text and "iter" in text:
            status = SolveStatus.MAX_ITERATIONS
        elif "primal infeasible" in text:
            status = SolveStatus.PRIMAL_INFEASIBLE
        elif "dual infeasible" in text:
            status = SolveStatus.DUAL_INFEASIBLE
        else:
            status = SolveStatus.FAILED
        if not status.ok:
            return SolveResult(status, None, float("nan"), iters, elapsed, message=text)
        z = np.array(res.x)
        y = np.array(res.y)
        m_eq, m_g = qp.A.shape[0], qp.G.shape[0]
        return SolveResult(
            status, z, qp.objective(z), iters, elapsed,
            y_eq=y[:m_eq], y_ineq=y[m_eq : m_eq + m_g], y_box=y[m_eq + m_g :],
        )
