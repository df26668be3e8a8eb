"""Per-phase step times of the controller, for ``cmpc bench --profile``.

A :class:`StepProfile` installed on a controller (:meth:`cmpc.mpc.controller.CMPCController.
enable_profile`) receives the time of each phase of every step: ``shift`` (the previous plans
moved to this step's time, or a fresh guess), ``linearize`` (the operating points and the tire
and kinematics linearization), ``discretize`` (the batched matrix exponentials and the stage
data), ``assemble`` (the QP's numbers and the backend's update), ``solve`` (the backend's solve)
and ``unpack`` (the solution read back into plans); ``other`` is the rest of the step (checks,
rate limit). Without a profile installed the controller only tests one attribute per phase.

``step_cpu`` is the thread's CPU time of the whole step: on a machine shared with other jobs a
step's wall time includes the time it waited for a core, which its CPU time does not.
"""

from __future__ import annotations

import numpy as np

__all__ = ["PHASES", "StepProfile"]

PHASES = ("shift", "linearize", "discretize", "assemble", "solve", "unpack")


class StepProfile:
    """Accumulates phase times within a step and keeps one record per step.

    Attributes
    ----------
    steps : list of dict
        Per step: seconds per phase of :data:`PHASES`, ``"other"`` and ``"step"`` (the whole step),
        and ``"step_cpu"`` (its CPU time) where the caller gave it.
    """

    def __init__(self):
        self.steps: list[dict[str, float]] = []
        self._current = dict.fromkeys(PHASES, 0.0)

    def add(self, phase: str, seconds: float) -> None:
        """Add time to a phase of the current step.

        Parameters
        ----------
        phase : str
            One of :data:`PHASES`.
        seconds : float
        """
        self._current[phase] += seconds

    def end_step(self, step_time: float, cpu_time: float | None = None) -> None:
        """Close the current step, whose whole time was ``step_time`` [s].

        Parameters
        ----------
        step_time : float
            Wall time of the whole step [s].
        cpu_time : float, optional
            The thread's CPU time of the whole step [s].
        """
        rec = dict(self._current)
        rec["other"] = step_time - sum(rec.values())
        rec["step"] = step_time
        if cpu_time is not None:
            rec["step_cpu"] = cpu_time
        self.steps.append(rec)
        self._current = dict.fromkeys(PHASES, 0.0)

    def p50_ms(self) -> dict[str, float]:
        """Median over the steps of each phase, ``"other"``, ``"step"`` and, where every step has
        it, ``"step_cpu"`` [ms] (empty: no step)."""
        if not self.steps:
            return {}
        keys = PHASES + ("other", "step") + (("step_cpu",) if all("step_cpu" in s for s in self.steps) else ())
        return {k: float(np.median([s[k] for s in self.steps]) * 1e3) for k in keys}
