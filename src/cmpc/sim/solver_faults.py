"""Solver faults: forced failures and iteration caps, injected around the controller's backend.

The controller makes a new backend whenever it resets, so the schedule lives in a
:class:`SolverFaultInjector` shared by every backend it wraps: the closed loop installs
:meth:`SolverFaultInjector.wrap` as the controller's backend wrapper and sets
:attr:`SolverFaultInjector.step` before each control step. Each wrapped backend is a
:class:`FaultyBackend`. Steps are control-step indices, 0 being the first call of the controller
in a run.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cmpc.config.faults import FaultConfig
from cmpc.solvers.forms import QPData
from cmpc.solvers import BackendSettings, QPBackend, SolveResult, SolveStatus, make_backend

__all__ = ["SolverFaultInjector", "FaultyBackend"]


class SolverFaultInjector:
    """Which control step's solves fail or are capped; shared by every backend it wraps.

    Parameters
    ----------
    config : FaultConfig
        ``solver_fail_steps``, ``iteration_cap`` and ``iteration_cap_steps`` are used.
    backend : str
        Registry name of the real backend (to build the capped one).
    settings : BackendSettings
        The real backend's settings; the capped backend has ``max_iter = config.iteration_cap``.

    Attributes
    ----------
    step : int
        The current control step (-1 before the first); set by the closed loop.
    """

    def __init__(self, config: FaultConfig, backend: str, settings: BackendSettings = BackendSettings()):
        self.config = config
        self.backend = backend
        self.settings = settings
        self.step = -1  # current control step
        self._fail = frozenset(config.solver_fail_steps)
        self._cap_steps = frozenset(config.iteration_cap_steps)
        self._injected: dict[str, set[int]] = {"solver_fail": set(), "iteration_cap": set()}

    def fail_now(self) -> bool:
        """True if solves of the current step are forced to fail."""
        return self.step in self._fail

    def cap_now(self) -> bool:
        """True if solves of the current step run with the iteration cap (every step when
        ``iteration_cap_steps`` is empty)."""
        if self.config.iteration_cap is None:
            return False
        return not self._cap_steps or self.step in self._cap_steps

    def record(self, kind: str) -> None:
        """Note that a fault of ``kind`` (``"solver_fail"`` or ``"iteration_cap"``) hit the current step."""
        self._injected[kind].add(self.step)

    @property
    def counts(self) -> dict[str, int]:
        """Control steps on which a failure was forced / a solve was capped."""
        return {k: len(v) for k, v in self._injected.items()}

    def make_capped(self) -> QPBackend:
        """A fresh real backend with the iteration cap.

        Raises
        ------
        ValueError
            If the configuration has no iteration cap.
        """
        cap = self.config.iteration_cap
        if cap is None:
            raise ValueError("SolverFaultInjector.make_capped needs FaultConfig.iteration_cap, got None")
        return make_backend(self.backend, settings=replace(self.settings, max_iter=cap))

    def wrap(self, inner: QPBackend) -> FaultyBackend:
        """The backend wrapper to install on the controller: ``inner`` behind this schedule."""
        return FaultyBackend(inner, self)


class FaultyBackend:
    """A QP backend that forwards to ``inner`` except on the injector's faulty steps.

    On a forced-failure step ``solve`` returns ``SolveStatus.FAILED`` without calling ``inner``;
    on a capped step it solves the same QP with a second backend whose ``max_iter`` is capped
    (so it returns ``MAX_ITERATIONS`` when the cap is too low).

    Parameters
    ----------
    inner : QPBackend
        The real backend.
    injector : SolverFaultInjector
        The schedule.
    """

    def __init__(self, inner: QPBackend, injector: SolverFaultInjector):
        self.inner = inner
        self.injector = injector
        self.name = f"faulty:{inner.name}"
        self.supports_warm_start = getattr(inner, "supports_warm_start", False)
        self._qp: QPData | None = None
        self._capped: QPBackend | None = None
        self._capped_ready = False

    def setup(self, qp: QPData) -> None:
        """Set up the real backend with ``qp`` (kept for a capped solve)."""
        self._qp = qp
        self.inner.setup(qp)

    def update(self, qp: QPData) -> None:
        """Update the real backend with ``qp``'s numbers (kept for a capped solve)."""
        self._qp = qp
        self.inner.update(qp)

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
        """Solve, unless this step's solves fail; capped on a capped step.

        Parameters
        ----------
        warm_start : ndarray, optional
            Passed on to the backend that solves.

        Returns
        -------
        SolveResult
        """
        inj = self.injector
        if inj.fail_now():
            inj.record("solver_fail")
            return SolveResult(
                SolveStatus.FAILED, None, float("nan"), 0, 0.0, message=f"injected failure at step {inj.step}"
            )
        if inj.cap_now() and self._qp is not None:
            inj.record("iteration_cap")
            if self._capped is None:
                self._capped = inj.make_capped()
            if self._capped_ready:
                self._capped.update(self._qp)
            else:
                self._capped.setup(self._qp)
                self._capped_ready = True
            return self._capped.solve(warm_start)
        return self.inner.solve(warm_start)
