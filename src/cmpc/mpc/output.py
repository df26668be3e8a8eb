"""What one controller step returns (:class:`ControlOutput`), for both the steering and the
longitudinal MPC."""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.mpc.plan import Plan
from cmpc.solvers import SolveStatus

__all__ = ["ControlOutput"]


@dataclass(frozen=True)
class ControlOutput:
    """What one controller step returns.

    Attributes
    ----------
    delta : float
        The command [rad].
    status : SolveStatus
        Status of the step's last solve (``INVALID_DATA`` on a held step).
    plans : tuple of Plan
        The controller's plans after the step, nominal first, then the contingencies (empty
        before a first solve).
    fallback : bool
        True when the command came from the previous plan, not a new solution.
    iterations : int
        Backend iterations, summed over the step's solves.
    solve_time, step_time : float
        Backend solve time and the whole step's time (shift, predict, assemble, solve) [s].
    timings : dict of str to float
        Time per phase: ``"model"`` (prediction), ``"assemble"``, ``"solve"`` [s].
    invalid_measurement : bool
        The measured state was not finite: the command was held.
    reinitialized : bool
        The measurement jumped away from the plan: the plans started afresh.
    fx : float or None
        The longitudinal force command [N] of the longitudinal MPC; None when the MPC steers
        only (the speed law drives).
    passes : int
        QP solves (linearizations) the step ran (0 on a held step).
    """

    delta: float  # command [rad]
    status: SolveStatus
    plans: tuple[Plan, ...]  # nominal first, then the contingencies (empty before a first solve)
    fallback: bool  # True when the command came from the previous plan, not a new solution
    iterations: int
    solve_time: float  # [s] backend solve
    step_time: float  # [s] whole step: shift, linearize, discretize, assemble, solve
    timings: dict[str, float]  # [s] per phase
    invalid_measurement: bool = False  # the measured state was not finite: command held
    reinitialized: bool = False  # the measurement jumped away from the plan: plans started afresh
    fx: float | None = None  # [N] longitudinal force command (longitudinal MPC only)
    passes: int = 1  # QP solves the step ran
