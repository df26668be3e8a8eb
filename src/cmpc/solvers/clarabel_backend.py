"""Clarabel (interior point, conic) backend: the independent reference used in tests."""

from __future__ import annotations

import time

import clarabel
import numpy as np
import scipy.sparse as sp

from cmpc.solvers.settings import BackendSettings
from cmpc.solvers.forms import QPData
from cmpc.solvers.base import SolveResult, SolveStatus, finite_data

_S = clarabel.SolverStatus
_STATUS = {
    _S.Solved: SolveStatus.SOLVED,
    _S.MaxIterations: SolveStatus.MAX_ITERATIONS,
    _S.PrimalInfeasible: SolveStatus.PRIMAL_INFEASIBLE,
    _S.DualInfeasible: SolveStatus.DUAL_INFEASIBLE,
    _S.NumericalError: SolveStatus.NUMERICAL_ERROR,
}


class ClarabelBackend:
    """Clarabel with the QP written in conic form: one zero cone, one nonnegative cone.

    ``A z + s = b`` with ``s = 0`` for the equalities and ``s >= 0`` for each finite side of the
    two-sided rows and of the variable bounds. A new solver is built each step (Clarabel
    factorizes from scratch anyway).
    """

    name = "clarabel"

    def __init__(self, settings: BackendSettings = BackendSettings()):
        self.settings = settings
        self._qp: QPData | None = None

    def setup(self, qp: QPData) -> None:
        """Take the first QP (see :meth:`cmpc.solvers.base.QPBackend.setup`).

        Parameters
        ----------
        qp : QPData
        """
        self._qp = qp

    def update(self, qp: QPData) -> None:
        """Take the next QP (Clarabel is built afresh each solve: the same as :meth:`setup`).

        Parameters
        ----------
        qp : QPData
        """
        self._qp = qp

    def _conic(self, qp: QPData):
        n = qp.n
        eye = sp.identity(n, format="csc")
        gu = np.isfinite(qp.h_u)
        gl = np.isfinite(qp.h_l)
        xu = np.isfinite(qp.x_u)
        xl = np.isfinite(qp.x_l)
        blocks = [qp.A, qp.G[gu], -qp.G[gl], eye[xu], -eye[xl]]
        rhs = [qp.b, qp.h_u[gu], -qp.h_l[gl], qp.x_u[xu], -qp.x_l[xl]]
        A = sp.vstack(blocks, format="csc")
        b = np.concatenate(rhs)
        cones = [clarabel.ZeroConeT(qp.A.shape[0]), clarabel.NonnegativeConeT(int(b.size - qp.A.shape[0]))]
        return A, b, cones, (gu, gl, xu, xl)

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
        """Solve the current QP (see :meth:`cmpc.solvers.base.QPBackend.solve`).

        Parameters
        ----------
        warm_start : ndarray, shape (n,), optional
            Ignored (an interior-point method starts from its own point).

        Returns
        -------
        SolveResult
        """
        qp = self._qp
        if qp is None:
            raise RuntimeError("ClarabelBackend.solve called before setup")
        if not finite_data(qp):
            return SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message="non-finite QP data")
        A, b, cones, masks = self._conic(qp)
        st = clarabel.DefaultSettings()
        st.verbose = False
        st.max_iter = self.settings.max_iter
        st.tol_gap_abs = self.settings.eps_abs
        st.tol_gap_rel = self.settings.eps_rel
        st.tol_feas = self.settings.eps_abs
        st.tol_ktratio = 1e-7
        if self.settings.time_limit is not None:
            st.time_limit = self.settings.time_limit
        t0 = time.perf_counter()
        try:
            solver = clarabel.DefaultSolver(qp.P, qp.q, A, b, cones, st)
            sol = solver.solve()
        except Exception as exc:
            return SolveResult(SolveStatus.FAILED, None, float("nan"), 0, time.perf_counter() - t0, message=str(exc))
        elapsed = time.perf_counter() - t0
        status = _STATUS.get(sol.status, SolveStatus.FAILED)
        if not status.ok:
            return SolveResult(status, None, float("nan"), int(sol.iterations), elapsed, message=str(sol.status))
        z = np.array(sol.x)
        y = np.array(sol.z)
        gu, gl, xu, xl = masks
        m_eq = qp.A.shape[0]
        parts = np.cumsum([m_eq, gu.sum(), gl.sum(), xu.sum(), xl.sum()])
        y_eq = y[: parts[0]]
        y_ineq = np.zeros(qp.G.shape[0])
        y_ineq[gu] += y[parts[0] : parts[1]]
        y_ineq[gl] -= y[parts[1] : parts[2]]
        y_box = np.zeros(qp.n)
        y_box[xu] += y[parts[2] : parts[3]]
        y_box[xl] -= y[parts[3] : parts[4]]
        return SolveResult(
            status, z, qp.objective(z), int(sol.iterations), elapsed, y_eq=y_eq, y_ineq=y_ineq, y_box=y_box
        )
