"""Tree-structured Riccati interior-point backend (cmpc's own C solver, ``_treeqp.c``).

The contingency QP is a tree: one root (the measured state and the shared command) and one
branch of N stages per trajectory (:mod:`cmpc.solvers.forms`, declared by :mod:`cmpc.mpc.qp`). A primal-dual interior-point method
whose Newton steps are solved by a Riccati recursion along each branch, joined at the root,
costs O(N) per branch: a contingency adds one branch, not a bigger sparse factorization.

It solves a :class:`cmpc.solvers.forms.TreeQP`, given directly or carried by a flat
:class:`~cmpc.solvers.forms.QPData` (``qp.tree``, as ``ContingencyQP.update`` returns them). A
QPData of unknown structure (``qp.tree is None``) is reported as ``INVALID_DATA``: a general
sparse QP has no stages to recurse over. Its fallback solves the flat form of the same tree.
"""

from __future__ import annotations

import importlib
import time
from dataclasses import replace

import numpy as np

from cmpc.solvers.settings import BackendSettings
from cmpc.solvers.base import SolveResult, SolveStatus
from cmpc.solvers.forms import QPData, TreeQP
from cmpc.solvers.registry import make_backend

__all__ = ["RiccatiBackend", "solve_tree_arrays", "TreeSolution"]

# The C solver's return codes (enum in _treeqp.c).
_SOLVED, _MAX_ITER, _NUMERICS, _BAD_DIMS, _ACCEPTED, _BAD_DATA = range(6)
_STATUS = {
    _SOLVED: SolveStatus.SOLVED,
    _MAX_ITER: SolveStatus.MAX_ITERATIONS,
    _NUMERICS: SolveStatus.NUMERICAL_ERROR,
    _BAD_DIMS: SolveStatus.INVALID_DATA,
    _ACCEPTED: SolveStatus.SOLVED,  # within _ACCEPTABLE x the tolerances (round-off stalled the rest)
    _BAD_DATA: SolveStatus.INVALID_DATA,
}

# Fraction to the boundary of a step: 1 - mu, clipped to [_TAU_MIN, _TAU_MAX].
_TAU_MIN = 0.99
_TAU_MAX = 0.9999
# Where round-off stalls the last digits (barrier weights of strongly active rows reach 1e18-1e20,
# seen on QPs of DMPC after the car has left the iced road) or the iteration limit
# is reached, the best iterate within this factor of every tolerance is returned as SOLVED,
# with a note in the message.
_ACCEPTABLE = 100.0
# Iterative refinement of the Newton direction once mu < _REFINE x its tolerance (one more
# solve with the same factorization, in the last few iterations).
_REFINE = 1e4
# Regularization added to the input block of every stage Hessian (keeps the Riccati pivots
# positive where an input is free and uncosted, e.g. a contingency steer far from any bound).
_REG = 1e-10
# Start: every row's slack at least _T_MIN, its multiplier _MU0 / slack (initial mu ~ _MU0). The
# slack prices of the contingency QP are 50-5000, so multipliers of 1 start far from the
# central path: on 103 closed-loop QPs (t_min, mu0) = (1, 1) took 56 iterations at the median
# and failed 18 times; (0.1, 100) 11 (p95 19), no failure.
_T_MIN = 0.1
_MU0 = 100.0
# Warm start (the controller's previous plan, shifted in time, as the primal start): slacks at
# least _T_MIN_WARM, multipliers _MU0 / slack. Measured on 141 QPs of ice_turn/cmpc (every 5th
# step of 14 s): iterations p50 14 -> 12, p95 22 -> 19, solve p50 1.80 -> 1.51 ms; with the cold
# start's t_min = 0.1 the start is no better than cold (p50 15), and a smaller mu0 (10, 1) starts
# too far from the central path (p50 14-36, failures at mu0 = 1).
_T_MIN_WARM = 0.01
# With the warm start the multipliers start from the last solution's (the same tree, the same
# nodes: a shift by one node of the ten 20 ms stages changed the mean iterations by < 0.01), each
# at least _DUAL_FLOOR / slack, so that no complementarity product starts below _DUAL_FLOOR.
# Measured on the four reference runs (iterations a step on average, primal warm start alone ->
# with the multipliers): CMPC ice 10.99 -> 8.99, snow 10.79 -> 8.96, DMPC ice 8.86 -> 6.39, snow
# 7.28 -> 5.04, every outcome metric the same to 1e-4; floors 0.03 / 0.1 / 0.3 gave 9.38 / 8.99 /
# 9.13 on CMPC ice, and 1 and 10 gave 9.37 and 10.17 (slack floors 1e-3 and 0.1 were worse than
# _T_MIN_WARM at every multiplier floor).
_DUAL_FLOOR = 0.1
# Mean complementarity tolerance as a fraction of eps_abs. Measured at eps_abs 1e-8 on the QPs
# of the first 12 s of ice_turn/cmpc (every 10th) against Clarabel at 1e-10: 0.01 left u0 off by
# up to 3.1e-5 rad (PIQP at the same settings: 5.2e-6); 0.001 by 2.5e-9 (PIQP 7.1e-9), both
# objectives within 1.2e-6 (relative), 15.5 iterations on average.
_MU_FRACTION = 0.001

_lib = None


def _library():
    """The C solver's module (``cmpc.solvers._treeqp``); ImportError where it is not built."""
    global _lib
    if _lib is None:
        try:
            _lib = importlib.import_module("cmpc.solvers._treeqp")
        except ImportError as exc:
            raise ImportError(
                "the C extension cmpc.solvers._treeqp is not built (pip install -e . builds it)"
            ) from exc
    return _lib


class TreeSolution:
    """Raw output of the C solver: primal ``w`` (M, N+1, nw), dynamics multipliers ``pi``
    (M, N, nx), slacks and multipliers of the lower/upper row sides (M, N+1, nc).

    Attributes
    ----------
    status : int
        The C solver's return code.
    w, pi, tl, tu, ll, lu : ndarray
    iterations : int
    res_p, res_d, mu : float
        Final primal and stationarity residuals and mean complementarity.
    """

    def __init__(self, status: int, w, pi, tl, tu, ll, lu, info):
        self.status = status
        self.w, self.pi, self.tl, self.tu, self.ll, self.lu = w, pi, tl, tu, ll, lu
        self.iterations = int(info[0])
        self.res_p, self.res_d, self.mu = float(info[1]), float(info[2]), float(info[3])


def solve_tree_arrays(
    A, B, c, H, h, C, lo, hi, x0, *, w0=None, tol=(1e-9, 1e-9, 1e-10), max_iter=200,
    reg=_REG, tau_min=_TAU_MIN, tau_max=_TAU_MAX, t_min=_T_MIN, mu0=_MU0, acceptable=_ACCEPTABLE, refine_mu=None,
    workspace: dict | None = None, duals0=None, dual_floor=_DUAL_FLOOR,
) -> TreeSolution:
    """Solve a tree QP given as arrays (shapes as in :class:`cmpc.solvers.forms.TreeQP`, any sizes).

    ``tol`` = (primal residual, stationarity residual, mean complementarity), absolute
    infinity norms. ``w0``: primal start (M, N+1, nx+nu); zeros if None. ``workspace``: a dict
    the caller keeps between calls, where the solver's buffers are kept per problem size; the
    arrays of the returned solution are then among them, and the next call overwrites them.
    ``duals0`` = (pi, ll, lu): a start for the multipliers too (the entries of a row's absent
    side are not read), each row's raised to at least ``dual_floor`` / its slack.

    Parameters
    ----------
    A, B, c, H, h, C, lo, hi, x0 : ndarray
        The tree QP (shapes as in :class:`cmpc.solvers.forms.TreeQP`).
    w0 : ndarray, optional
        Primal start.
    tol : tuple of 3 float
        Primal, stationarity and complementarity tolerances.
    max_iter : int
        Iteration limit.
    reg, tau_min, tau_max, t_min, mu0, acceptable, refine_mu : float
        Interior-point settings; the module's constants say what each does and why its
        default was chosen.
    workspace : dict, optional
        Buffers kept between calls.
    duals0 : tuple of 3 ndarray, optional
        Multiplier start: pi (M, N, nx), ll and lu (M, N+1, nc), finite (a ``ValueError``
        otherwise); the arrays of the last solution of this workspace are used unchecked.
    dual_floor : float
        Least complementarity product of the multiplier start (> 0).

    Returns
    -------
    TreeSolution
    """
    M, N, nx, _ = A.shape
    nu = B.shape[3]
    nc = C.shape[2]
    arrs = [np.ascontiguousarray(a, dtype=float) for a in (A, B, c, H, h, C, lo, hi, x0)]
    shapes = [(M, N, nx, nx), (M, N, nx, nu), (M, N, nx), (M, N + 1, nx + nu, nx + nu), (M, N + 1, nx + nu),
              (M, N + 1, nc, nx + nu), (M, N + 1, nc), (M, N + 1, nc), (nx,)]
    for a, s, name in zip(arrs, shapes, ("A", "B", "c", "H", "h", "C", "lo", "hi", "x0")):
        if a.shape != s:
            raise ValueError(f"tree QP array {name} has shape {a.shape}, expected {s}")
    lib = _library()
    key = (M, N, nx, nu, nc)
    bufs = None if workspace is None else workspace.get(key)
    if bufs is None:
        bufs = (
            np.empty(lib.work_size(M, N, nx, nu, nc)), np.empty((M, N + 1, nx + nu)), np.empty((M, N, nx)),
            *(np.empty((M, N + 1, nc)) for _ in range(4)), np.empty(12), np.empty(4),
        )
        if workspace is not None:
            workspace[key] = bufs
    work, w, pi, tl, tu, ll, lu, settings, info = bufs
    if w0 is None:
        w.fill(0.0)  # the C solver sets the slacks, multipliers and pi itself
    elif np.shape(w0) != w.shape:
        raise ValueError(f"tree QP start w0 has shape {np.shape(w0)}, expected {w.shape}")
    else:
        w[...] = w0
    if duals0 is not None:
        if len(duals0) != 3 or not dual_floor > 0:
            raise ValueError("duals0 must be (pi, ll, lu) and dual_floor > 0")
        for buf, given, name in zip((pi, ll, lu), duals0, ("pi", "ll", "lu")):
            if given is buf:  # the last solution's own, not checked: a NaN left by a failed solve
                continue  # is raised to the floor (ll, lu) or ends in the NUMERICAL_ERROR status (pi)
            if np.shape(given) != buf.shape:
                raise ValueError(f"tree QP multiplier start {name} has shape {np.shape(given)}, expected {buf.shape}")
            if not np.all(np.isfinite(given)):
                raise ValueError(f"tree QP multiplier start {name} is not finite")
            buf[...] = given
    settings[:] = (tol[0], tol[1], tol[2], reg, tau_min, float(max_iter), t_min, mu0, tau_max, acceptable,
                   _REFINE * tol[2] if refine_mu is None else refine_mu,
                   dual_floor if duals0 is not None else 0.0)
    status = lib.solve(M, N, nx, nu, nc, *arrs, w, pi, tl, tu, ll, lu, settings, info, work)
    return TreeSolution(status, w, pi, tl, tu, ll, lu, info)


class RiccatiBackend:
    """cmpc's tree-structured interior-point solver behind the backend protocol.

    Tolerances (infinity norms): primal residual (dynamics and rows) ``<= eps_abs``;
    stationarity ``<= eps_abs + eps_rel * max|h|`` (the linear cost: slack prices up to
    thousands); mean complementarity ``<= eps_abs / 1000``.

    Parameters
    ----------
    settings : BackendSettings
    warm_start : bool
        Start the interior point from the primal point the controller passes (its previous plan,
        shifted in time) instead of zero, and its multipliers from the last solve's (see
        ``_T_MIN_WARM``, ``_DUAL_FLOOR``). On by default: it saves about four iterations a step,
        and since the contingency's tail is priced the closed loops it drives are those of the
        cold start to within the tolerances (docs/design.md, "Peers and the step profile", warm
        start). ``False`` gives the cold start.
    fallback : str or None
        Backend that solves the flat QP when the tree solver does not converge (None: report
        the failure). Measured: 34 of 15472 QPs of the four reference runs and the eight at radius
        +-10 % and speed +-5 %, all of DMPC at 18.15 m after the car had left the iced road, where
        the barrier weights of the last iterations reach 1e20 and the Newton steps lose their
        accuracy; none of CMPC. The result's message
        says when the fallback solved a QP; its iterations and time include both solvers.
    """

    name = "riccati"
    structured = True  # solves QPs in tree form only (see the module docstring)

    def __init__(
        self, settings: BackendSettings = BackendSettings(), fallback: str | None = "piqp", warm_start: bool = True
    ):
        self.settings = settings
        self.warm_start = bool(warm_start)
        self.fallback = fallback
        self._qp: TreeQP | None = None
        self._flat: QPData | None = None
        self._fallback_backend = None
        self._bad = ""
        self._workspace: dict = {}
        self._h_max: tuple = (None, 0.0)  # (h, max |h|) of the last QP
        self._var: tuple = (None, None)  # (structure, its variables as float64) for the objective
        self.fallbacks = 0  # QPs the fallback solved
        self._duals = None  # (pi, ll, lu) of the last solve that converged: the warm start's multipliers
        _library()  # fail at construction, not at the first solve, if the extension is missing

    @property
    def supports_warm_start(self) -> bool:
        """True when the backend starts from the primal point it is given (``warm_start``)."""
        return self.warm_start

    def setup(self, qp: "QPData | TreeQP") -> None:
        """Take the first QP (a tree solver has no pattern to set up: the same as :meth:`update`).

        Parameters
        ----------
        qp : QPData or TreeQP
            A tree QP, or a flat QP that carries its tree form (``qp.tree``).
        """
        self.update(qp)

    def update(self, qp: "QPData | TreeQP") -> None:
        """Take the next QP.

        Parameters
        ----------
        qp : QPData or TreeQP
            A tree QP, or a flat QP that carries its tree form (``qp.tree``); one without is
            reported as ``INVALID_DATA`` by :meth:`solve`.
        """
        tree = qp if isinstance(qp, TreeQP) else (qp.tree if isinstance(qp, QPData) else None)
        if tree is None:
            self._qp = None
            self._flat = None
            self._bad = "the riccati backend needs a QP in tree form (a TreeQP, or a QPData with its tree), got one without"
            return
        self._qp = tree
        self._flat = qp if isinstance(qp, QPData) else tree.flat()  # the fallback's QP, built only if used
        self._bad = ""  # the C solver checks the numbers (INVALID_DATA)

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
        """Solve the QP of the last :meth:`update`.

        Parameters
        ----------
        warm_start : ndarray, shape (n,), optional
            A flat primal start (the controller's shifted plan); used when the backend was made
            with ``warm_start=True``, else ignored. Its slacks are moved inside the bounds; the
            multipliers start from the last converged solve's of the same tree sizes (each
            product with its slack at least ``_DUAL_FLOOR``), else from the slacks.

        Returns
        -------
        SolveResult
            ``z`` in the flat layout (:meth:`cmpc.solvers.forms.TreeQP.to_flat`), ``objective``
            the flat QP's; a failed solve is handed to the fallback backend, if any.
        """
        if self._qp is None and not self._bad:
            raise RuntimeError("RiccatiBackend.solve called before setup")
        if self._bad:
            return SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message=self._bad)
        qp = self._qp
        s = self.settings
        if self._h_max[0] is not qp.h:  # often the assembler's own array, the same every step
            self._h_max = (qp.h, float(np.max(np.abs(qp.h))))
        tol_d = s.eps_abs + s.eps_rel * self._h_max[1]
        t0 = time.perf_counter()
        start = {}
        if self.warm_start and warm_start is not None and np.shape(warm_start) == (qp.structure.n,):
            w0 = qp.to_tree(warm_start)
            if np.isfinite(w0).all():  # else the cold start
                start = {"w0": w0, "t_min": _T_MIN_WARM}
                d = self._duals
                if d is not None and d[0].shape == qp.c.shape and d[1].shape == qp.lo.shape:
                    start["duals0"] = d
        self._duals = None
        sol = solve_tree_arrays(
            qp.A, qp.B, qp.c, qp.H, qp.h, qp.C, qp.lo, qp.hi, qp.x0,
            tol=(s.eps_abs, tol_d, _MU_FRACTION * s.eps_abs), max_iter=s.max_iter, workspace=self._workspace, **start,
        )
        elapsed = time.perf_counter() - t0
        status = _STATUS.get(sol.status, SolveStatus.FAILED)
        if status is SolveStatus.INVALID_DATA:
            return SolveResult(status, None, float("nan"), 0, elapsed, message="non-finite QP data")
        if not status.ok:
            failed = SolveResult(
                status, None, float("nan"), sol.iterations, elapsed,
                message=f"residuals: primal {sol.res_p:.2e}, dual {sol.res_d:.2e}, mu {sol.mu:.2e}",
            )
            return self._solve_fallback(failed)
        if sol.status == _SOLVED:  # the next warm start's multipliers (buffers the next solve reuses)
            self._duals = (sol.pi, sol.ll, sol.lu)
        z = qp.to_flat(sol.w)
        objective = self._objective(qp, sol.w)
        note = ""
        if sol.status == _ACCEPTED:
            note = (f"solved to {_ACCEPTABLE:g}x the tolerances: primal {sol.res_p:.1e}, dual {sol.res_d:.1e}, "
                    f"mu {sol.mu:.1e}")
        return SolveResult(status, z, objective, sol.iterations, elapsed, message=note)

    def _objective(self, qp: TreeQP, w: np.ndarray) -> float:
        """``qp.objective(qp.to_flat(w))``, in C where the extension has it (the same sum to
        round-off, without numpy's dozen array operations: some 60 us a contingency QP)."""
        lib = _library()
        if not hasattr(lib, "objective"):  # an extension built before it had one
            return qp.objective(qp.to_flat(w))
        st = qp.structure
        if self._var[0] is not st:
            self._var = (st, np.ascontiguousarray(st.variables, dtype=float))
        M, N, nx, nu, _ = st.shape
        H, h, x0 = (np.ascontiguousarray(a, dtype=float) for a in (qp.H, qp.h, qp.x0))  # no copy if they are
        return lib.objective(M, N, nx, nu, H, h, w, self._var[1], x0)

    def _solve_fallback(self, failed: SolveResult) -> SolveResult:
        if self.fallback is None or self._flat is None:
            return failed
        if self._fallback_backend is None:
            self._fallback_backend = make_backend(self.fallback, settings=self.settings)
        be = self._fallback_backend
        be.setup(self._flat)  # a fresh set-up: these QPs are the hard ones
        res = be.solve()
        note = f"riccati: {failed.status.value} after {failed.iterations} iterations ({failed.message}); " \
               f"{self.fallback}: {res.status.value}"
        if res.status.ok:
            self.fallbacks += 1
        return replace(
            res, iterations=failed.iterations + res.iterations, solve_time=failed.solve_time + res.solve_time,
            message=f"{note}; {res.message}" if res.message else note,
        )
