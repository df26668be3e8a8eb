"""Fault injection for closed-loop tests and scenario options (robustness, not physics).

:class:`FaultConfig` says which faults a run injects; :mod:`cmpc.sim.loop` applies them:

- **measurement** faults (NaN, jump, Gaussian noise) corrupt the state handed to
  :meth:`cmpc.mpc.controller.CMPCController.step`; the plant itself stays clean;
- **solver** faults (forced failure, iteration cap) go through :class:`FaultyBackend`, a thin
  wrapper around the controller's real QP backend, driven by a :class:`SolverFaultInjector`;
- **actuator delay**: the steering command reaches the actuator a whole number of control periods
  late (a FIFO); the first-order lag is :attr:`cmpc.scenarios.scenario.SimConfig.actuator_tau`;
- **friction scale**: the plant's surface friction is multiplied by ``friction_scale`` (the ice
  is slicker than any model thinks); the controller keeps the friction it was configured with.

Steps are control-step indices, 0 being the first call of the controller in a run. Everything
here is deterministic: noise comes from ``numpy.random.default_rng(seed)``, one draw of six
numbers per control step, so two runs with the same configuration are bit-identical.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cmpc.config.faults import FaultConfig
from cmpc.mpc.qp import QPData
from cmpc.physics.vehicle import STATE_NAMES
from cmpc.solvers import (
    BackendSettings,
    QPBackend,
    SolveResult,
    SolveStatus,
    make_backend,
)

__all__ = [
    "SolverFaultInjector",
    "FaultyBackend",
    "MeasurementFaults",
]


class MeasurementFaults:
    """Corrupts the measured state, control step by control step (NaN, jump, noise).

    The noise generator draws six standard normals every step whether or not noise is added,
    so the noise sequence does not depend on the other faults. ``counts`` holds the steps on
    which each kind was applied (noise is not counted on a NaN step, which hides it).
    """

    def __init__(self, config: FaultConfig):
        self.config = config
        self._rng = np.random.default_rng(config.seed)
        self._std = np.asarray(config.noise_std)
        self._jump = np.asarray(config.jump)
        self._nan = frozenset(config.nan_steps)
        self._jumps = frozenset(config.jump_steps)
        self.counts = {"nan": 0, "jump": 0, "noise": 0}

    def measure(self, state: np.ndarray, step: int) -> np.ndarray:
        """The measurement the controller sees at control step ``step``, shape (6,)."""
        z = self._rng.standard_normal(len(STATE_NAMES))
        y = np.array(state, dtype=float)
        if step in self._nan:
            self.counts["nan"] += 1
            return np.full(len(STATE_NAMES), np.nan)
        if self.config.noisy:
            y = y + self._std * z
            self.counts["noise"] += 1
        if step in self._jumps:
            y = y + self._jump
            self.counts["jump"] += 1
        return y


class SolverFaultInjector:
    """Which control step's solves fail or are capped; shared by every backend it wraps.

    The controller makes a new backend when it resets, so the schedule lives here, not in the
    backend: install :meth:`wrap` as the controller's backend wrapper and set :attr:`step` before
    each control step.

    Parameters
    ----------
    config : FaultConfig
    backend : str
        Registry name of the real backend (to build the capped one).
    settings : BackendSettings
        The real backend's settings; the capped backend has ``max_iter = config.iteration_cap``.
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
        return self.step in self._fail

    def cap_now(self) -> bool:
        if self.config.iteration_cap is None:
            return False
        return not self._cap_steps or self.step in self._cap_steps

    def record(self, kind: str) -> None:
        self._injected[kind].add(self.step)

    @property
    def counts(self) -> dict[str, int]:
        """Control steps on which a failure was forced / a solve was capped."""
        return {k: len(v) for k, v in self._injected.items()}

    def make_capped(self) -> QPBackend:
        """A fresh real backend with the iteration cap."""
        cap = self.config.iteration_cap
        if cap is None:
            raise ValueError("SolverFaultInjector.make_capped needs FaultConfig.iteration_cap, got None")
        return make_backend(self.backend, settings=replace(self.settings, max_iter=cap))

    def wrap(self, inner: QPBackend) -> "FaultyBackend":
        return FaultyBackend(inner, self)


class FaultyBackend:
    """A QP backend that forwards to ``inner`` except on the injector's faulty steps.

    On a forced-failure step ``solve`` returns ``SolveStatus.FAILED`` without calling ``inner``;
    on a capped step it solves the same QP with a second backend whose ``max_iter`` is capped
    (so it returns ``MAX_ITERATIONS`` when the cap is too low).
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
        self._qp = qp
        self.inner.setup(qp)

    def update(self, qp: QPData) -> None:
        self._qp = qp
        self.inner.update(qp)

    def solve(self, warm_start: np.ndarray | None = None) -> SolveResult:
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
