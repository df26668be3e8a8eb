"""PIQP (proximal interior point, sparse) backend: the default where the riccati backend's C
extension is not built (fastest of the sparse solvers by ``cmpc bench``)."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import piqp

from cmpc.solvers.settings import BackendSettings
from cmpc.solvers.forms import QPData
from cmpc.solvers.base import SolveResult, SolveStatus, finite_data

_STATUS = {
    piqp.PIQP_SOLVED: SolveStatus.SOLVED,
    piqp.PIQP_MAX_ITER_REACHED: SolveStatus.MAX_ITERATIONS,
    piqp.PIQP_PRIMAL_INFEASIBLE: SolveStatus.PRIMAL_INFEASIBLE,
    piqp.PIQP_DUAL_INFEASIBLE: SolveStatus.DUAL_INFEASIBLE,
    piqp.PIQP_NUMERICS: SolveStatus.NUMERICAL_ERROR,
}


class PiqpBackend:
    """PIQP's sparse solver, set up once, updated with new numbers each step.

    After ``update`` PIQP's equilibration is not the one a fresh setup computes (with
    ``preconditioner_iter = 0`` the two agree), and the iteration count depends on the history:
    a closed-loop CMPC QP that a fresh solver solves in 25 iterations took 54 after one update
    with the very same numbers, 161 after ten updates, and hit the 200-iteration limit in the
    controller (PIQP 0.7.0; once in a 1250-step run). A solve that fails after an update is therefore retried once on a fresh
    solver set up with the same numbers; the result reports the iterations and time of both.
    """

    name = "piqp"

    def __init__(self, settings: BackendSettings = BackendSettings(), kkt_solver: str | None = None):
        self.settings = settings
        self.kkt_solver = kkt_solver
        self._solver: piqp.SparseSolver | None = None
        self._qp: QPData | None = None
        self._bad_data = False
        self._updated = False  # the solver holds numbers from update(), not from setup()

    def _configure(self, solver: piqp.SparseSolver) -> None:
        s = solver.settings
        s.eps_abs = self.settings.eps_abs
        s.eps_rel = self.settings.eps_rel
        s.max_iter = self.settings.max_iter
        s.verbose = False
        if hasattr(s, "num_threads"):  # PIQP >= 0.7; small problems: threads only contend
            s.num_threads = 1
        if self.kkt_solver is not None:
            s.kkt_solver = getattr(piqp, self.kkt_solver)

    def setup(self, qp: QPData) -> None:
        """Take the first QP (see :meth:`cmpc.solvers.base.QPBackend.setup`).

        Parameters
        ----------
        qp : QPData
        """
        self._qp = qp
        self._bad_data = not finite_data(qp)
        if self._bad_data:
            return
        solver = piqp.SparseSolver()
        self._configure(solver)
        solver.setup(qp.P, qp.q, qp.A, qp.b, qp.G, qp.h_l, qp.h_u, qp.x_l, qp.x_u)
        self._solver = solver
        self._updated = False
        self._P_data = qp.P.data.copy()  # the cost Hessian rarely changes: skip resending it

    def update(self, qp: QPData) -> None:
        """Take new numbers on the same pattern (see :meth:`cmpc.solvers.base.QPBackend.update`).

        Parameters
        ----------
        qp : QPData
        """
        self._qp = qp
        self._bad_data = not finite_data(qp)
        if self._bad_data:
            return
        if self._solver is None:
            self.setup(qp)
            return
        same_P = qp.P.data.shape == self._P_data.shape and np.array_equal(qp.P.data, self._P_data)
        if not same_P:
            self._P_data = qp.P.data.copy()
        self._solver.update(
            P=None if same_P else qp.P, c=qp.q, A=qp.A, b=qp.b, G=qp.G, h_l=qp.h_l, h_u=qp.h_u,
            x_l=qp.x_l, x_u=qp.x_u,
        )
        self._updated = True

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
        if self._qp is None:
            raise RuntimeError("PiqpBackend.solve called before setup")
        if self._bad_data or self._solver is None:
            return SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message="non-finite QP data")
        result = self._solve_once()
        if result.status.ok or not self._updated:
            return result
        first = result
        self.setup(self._qp)  # fresh solver, same numbers (see the class docstring)
        result = self._solve_once()
        note = f"retried on a fresh solver after {first.status.value} ({first.iterations} iterations)"
        return replace(
            result,
            iterations=first.iterations + result.iterations,
            solve_time=first.solve_time + result.solve_time,
            message=f"{result.message}; {note}" if result.message else note,
        )

    def _solve_once(self) -> SolveResult:
        t0 = time.perf_counter()
        try:
            raw = self._solver.solve()
        except Exception as exc:  # a backend failure is a status, never a crash of the loop
            return SolveResult(SolveStatus.FAILED, None, float("nan"), 0, time.perf_counter() - t0, message=str(exc))
        elapsed = time.perf_counter() - t0
        res = self._solver.result
        status = _STATUS.get(raw, SolveStatus.FAILED)
        iters = int(res.info.iter)
        if not status.ok:
            return SolveResult(status, None, float("nan"), iters, elapsed, message=str(raw))
        z = np.array(res.x)
        y_ineq = np.array(res.z_u) - np.array(res.z_l)
        y_box = np.array(res.z_bu) - np.array(res.z_bl)
        return SolveResult(
            status, z, float(res.info.primal_obj), iters, elapsed,
            y_eq=np.array(res.y), y_ineq=y_ineq, y_box=y_box,
        )
