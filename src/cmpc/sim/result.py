"""What one closed-loop run leaves behind: its time series, kept plans and metrics.

:func:`cmpc.sim.loop.simulate` fills a :class:`SimResult`; :func:`cmpc.sim.metrics.compute_metrics`
reads one; figures, reports, sweeps and the benchmark consume them.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from cmpc.config.faults import FAULT_KINDS
from cmpc.mpc.plan import Plan
from cmpc.solvers import SolveStatus

__all__ = ["SimResult", "PlanSnapshot", "END_REASONS"]

# Why a run ends: the end of the path; stopped for good (ux < STOP_SPEED for STOP_TIME while no
# road user will move again, cmpc.sim.loop); the body hit a road user; the time limit; the plant
# state stopped being finite.
END_REASONS = ("completed", "stopped", "collision", "t_max", "diverged")


@dataclass(frozen=True)
class PlanSnapshot:
    """The plans a controller made at one control step.

    Attributes
    ----------
    t : float
        Time of the step [s].
    step : int
        Control-step index (0 is the first).
    plans : tuple of Plan
        Nominal first, then the contingencies.
    """

    t: float
    step: int
    plans: tuple[Plan, ...]


@dataclass
class SimResult:
    """Time series and metrics of one closed-loop run.

    Plant-rate arrays have length T (one sample per plant step, the initial state first),
    control-rate arrays length M (one per control step).

    Attributes
    ----------
    scenario, controller : str
        Scenario name and controller kind (``"dmpc"`` or ``"cmpc"``).
    t : ndarray, shape (T,)
        Plant time [s].
    state : ndarray, shape (T, 6)
        Plant state ``[s, e, dpsi, ux, uy, r]``.
    delta : ndarray, shape (T,)
        Applied (actuator) steer [rad].
    mu_front, mu_rear : ndarray, shape (T,)
        Friction under each axle during the plant step that ended at the sample (the initial
        state's at sample 0), friction-scale fault included.
    t_ctrl : ndarray, shape (M,)
        Control-step times [s].
    delta_cmd : ndarray, shape (M,)
        The controller's command, before any actuator delay [rad].
    status : list of SolveStatus
        Status of each control step.
    solve_ms, step_ms : ndarray, shape (M,)
        Backend solve time and whole controller step time [ms] (wall time).
    iterations : ndarray, shape (M,)
        Backend iterations per step.
    fallback : ndarray of bool, shape (M,)
        The command did not come from a new solution.
    slack_stab_max, slack_env_max : ndarray, shape (M,)
        Largest stability and environmental slack over the step's plans (0 without plans).
    plans : list of PlanSnapshot
        The plans of every ``SimConfig.plan_every``-th control step.
    metrics : dict
        :func:`cmpc.sim.metrics.compute_metrics` of the run.
    completed : bool
        The vehicle reached the end of the path.
    invalid_measurement : ndarray of bool, shape (M,)
        The controller held its command on a non-finite measurement.
    reinitialized : ndarray of bool, shape (M,)
        The controller restarted its plans after a measurement jump.
    resets : int
        Controller restarts after repeated failures during the run.
    faults_injected : dict of str to int
        Control steps on which each fault kind of :data:`cmpc.config.faults.FAULT_KINDS` was
        injected.
    mu_estimate, mu_sigma, low_mu_probability : ndarray, shape (M,)
        With friction estimation (empty without): the estimate, its standard deviation and the
        probability of low friction at each control step (:mod:`cmpc.mpc.friction`).
    low_mu_detected : ndarray of bool, shape (M,)
        Low friction declared at that step.
    nominal_mu_used : ndarray, shape (M,)
        The friction the nominal trajectory modelled at that step.
    fx : ndarray, shape (T,)
        Longitudinal force the plant applied during the step that ended at the sample [N]
        (the speed law's, or the longitudinal MPC's command; empty if not logged).
    accel : ndarray, shape (T, 2)
        Body-frame accelerations ``(ax, ay)`` at each sample [m/s^2] (empty if not logged).
    fx_cmd : ndarray, shape (M,)
        The longitudinal MPC's force command [N] (empty when the MPC steers only).
    lead : ndarray, shape (T, 2)
        The lead vehicle's rear-bumper progress and speed ``(s_rear, ux)`` (empty without one).
    pedestrians : ndarray, shape (T, P, 2)
        Each pedestrian's position ``(s, e)`` (empty without pedestrians).
    end_reason : str
        Why the run ended: one of :data:`END_REASONS` (``""``: not recorded).
    collision : str
        What the car's body hit, when ``end_reason == "collision"`` (``"pedestrian 0"``,
        ``"lead"``); ``""`` otherwise.
    """

    scenario: str
    controller: str
    t: np.ndarray
    state: np.ndarray
    delta: np.ndarray
    mu_front: np.ndarray
    mu_rear: np.ndarray
    t_ctrl: np.ndarray
    delta_cmd: np.ndarray
    status: list[SolveStatus]
    solve_ms: np.ndarray
    step_ms: np.ndarray
    iterations: np.ndarray
    fallback: np.ndarray
    slack_stab_max: np.ndarray
    slack_env_max: np.ndarray
    plans: list[PlanSnapshot] = field(default_factory=list)
    metrics: dict = field(default_factory=dict)
    completed: bool = False
    invalid_measurement: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    reinitialized: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    resets: int = 0
    faults_injected: dict[str, int] = field(default_factory=lambda: dict.fromkeys(FAULT_KINDS, 0))
    mu_estimate: np.ndarray = field(default_factory=lambda: np.zeros(0))
    mu_sigma: np.ndarray = field(default_factory=lambda: np.zeros(0))
    low_mu_probability: np.ndarray = field(default_factory=lambda: np.zeros(0))
    low_mu_detected: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    nominal_mu_used: np.ndarray = field(default_factory=lambda: np.zeros(0))
    fx: np.ndarray = field(default_factory=lambda: np.zeros(0))
    accel: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    fx_cmd: np.ndarray = field(default_factory=lambda: np.zeros(0))
    lead: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    pedestrians: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 2)))
    end_reason: str = ""
    collision: str = ""
