"""The closed loop: a CMPC/DMPC controller driving the plant, and the log of the run.

Every control period (20 ms by default) the loop reads the sensors
(:class:`cmpc.sim.sensors.MeasurementFaults`), steps the controller, and passes its command
through the delay queue (:class:`cmpc.sim.actuator.CommandDelay`); then, for each plant step
(``SimConfig.dt_plant``, 2 ms by default, adjusted to divide the period), the steering actuator
(:class:`cmpc.sim.actuator.SteeringActuator`) follows the command and the plant
(:class:`cmpc.sim.plant.Plant`, or :class:`cmpc.sim.std_plant.StdPlant` with
``[plant] model = "commonroad-std"``) integrates one step. Solver faults wrap the controller's
backend (:mod:`cmpc.sim.solver_faults`). A run ends at the end of the path, at ``t_max``, or
when the plant state stops being finite. See docs/design.md, "Closed loop".

Faults (``Scenario.faults``) enter between the plant and the controller, never inside either:
the measurement may be NaN, jumped or noisy (the plant state stays clean), chosen solves fail or
are capped, the command may reach the actuator whole control periods late, and the plant's
surface friction may be scaled. Each kind is counted in ``metrics["faults_injected"]``.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from threadpoolctl import threadpool_limits

from cmpc.config.controller import ControllerConfig
from cmpc.config.faults import FAULT_KINDS, delay_steps
from cmpc.mpc.controller import CMPCController, ControlOutput
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.actuator import CommandDelay, SteeringActuator
from cmpc.sim.estimation import EstimationLoop
from cmpc.sim.metrics import compute_metrics
from cmpc.sim.plant import Plant
from cmpc.sim.result import PlanSnapshot, SimResult
from cmpc.sim.sensors import MeasurementFaults
from cmpc.sim.solver_faults import SolverFaultInjector
from cmpc.sim.std_plant import StdPlant

__all__ = ["simulate"]


def simulate(
    scenario: Scenario,
    controller: str | ControllerConfig | CMPCController = "cmpc",
    *,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Run one closed-loop experiment.

    Parameters
    ----------
    scenario : Scenario
    controller : {"dmpc", "cmpc"}, ControllerConfig or CMPCController
        Which controller drives; a name takes the scenario's set-up. A controller passed in keeps
        the plans it ends the run with, and gets its backend wrapper back.
    progress : callable, optional
        Called with the fraction of the path covered (0..1) after each control step.

    Returns
    -------
    SimResult
        With ``metrics`` filled in (:func:`cmpc.sim.metrics.compute_metrics`).

    Raises
    ------
    ValueError
        If ``controller`` is none of the accepted kinds.

    Notes
    -----
    BLAS is limited to one thread for the run: the problems are small, and several runs in
    parallel processes otherwise oversubscribe the cores (measured: 14x slower with two
    processes on two cores).
    """
    with threadpool_limits(limits=1):
        return _simulate(scenario, _controller_for(scenario, controller), progress)


def _controller_for(scenario: Scenario, controller: str | ControllerConfig | CMPCController) -> CMPCController:
    """The controller a run drives with: made from a name or a configuration, or the one given."""
    if isinstance(controller, CMPCController):
        return controller
    if isinstance(controller, str):
        controller = scenario.controller_config(controller)
    elif not isinstance(controller, ControllerConfig):
        raise ValueError(f"controller must be 'dmpc', 'cmpc', a ControllerConfig or a CMPCController, got {controller!r}")
    return CMPCController(controller, scenario.road, scenario.speed, scenario.vehicle)


def _simulate(
    scenario: Scenario,
    ctrl: CMPCController,
    progress: Callable[[float], None] | None,
) -> SimResult:
    """The run, with the solver-fault injector installed on the controller for its length."""
    faults = scenario.faults
    if not faults.solver_faults:
        return _run(scenario, ctrl, progress, None)
    injector = SolverFaultInjector(faults, ctrl.config.backend, ctrl.config.backend_settings)
    previous = ctrl.backend_wrapper
    ctrl.set_backend_wrapper(injector.wrap)
    try:
        return _run(scenario, ctrl, progress, injector)
    finally:  # a controller passed in leaves the run as it came, apart from its plans
        ctrl.set_backend_wrapper(previous)


class _Log:
    """The time series of a run: plant-rate arrays of known length, control-rate lists.

    Parameters
    ----------
    n_samples : int
        Most plant-rate samples the run can make (initial state included).
    plan_every : int
        Keep the plans of every n-th control step (0: none).
    """

    def __init__(self, n_samples: int, plan_every: int):
        self.plan_every = plan_every
        self.n = 0
        self.t = np.empty(n_samples)
        self.state = np.empty((n_samples, 6))
        self.delta = np.empty(n_samples)
        self.mu_front = np.empty(n_samples)
        self.mu_rear = np.empty(n_samples)
        keys = ("t", "cmd", "status", "solve", "step", "iters", "fb", "ss", "se", "bad", "reinit")
        self.ctrl: dict[str, list] = {k: [] for k in keys}
        self.snapshots: list[PlanSnapshot] = []

    def plant(self, t: float, state: np.ndarray, delta: float, mu: tuple[float, float]) -> None:
        """Append one plant-rate sample: time, state, applied steer, axle friction."""
        i = self.n
        self.t[i], self.state[i], self.delta[i] = t, state, delta
        self.mu_front[i], self.mu_rear[i] = mu
        self.n = i + 1

    def control(self, t: float, step: int, out: ControlOutput) -> None:
        """Append one control step's output; keep its plans every ``plan_every`` steps."""
        rec = self.ctrl
        rec["t"].append(t)
        rec["cmd"].append(out.delta)
        rec["status"].append(out.status)
        rec["solve"].append(out.solve_time * 1e3)
        rec["step"].append(out.step_time * 1e3)
        rec["iters"].append(out.iterations)
        rec["fb"].append(out.fallback)
        rec["bad"].append(out.invalid_measurement)
        rec["reinit"].append(out.reinitialized)
        if out.plans:
            rec["ss"].append(max(float(np.max(p.slack_stab)) for p in out.plans))
            rec["se"].append(max(float(np.max(p.slack_env)) for p in out.plans))
        else:
            rec["ss"].append(0.0)
            rec["se"].append(0.0)
        if self.plan_every and step % self.plan_every == 0 and out.plans:
            self.snapshots.append(PlanSnapshot(t, step, out.plans))

    def result(self, scenario: str, controller: str, **extra) -> SimResult:
        """The log as a :class:`SimResult` (metrics not yet filled in)."""
        n, rec = self.n, self.ctrl
        return SimResult(
            scenario=scenario,
            controller=controller,
            t=self.t[:n],
            state=self.state[:n],
            delta=self.delta[:n],
            mu_front=self.mu_front[:n],
            mu_rear=self.mu_rear[:n],
            t_ctrl=np.asarray(rec["t"]),
            delta_cmd=np.asarray(rec["cmd"]),
            status=rec["status"],
            solve_ms=np.asarray(rec["solve"]),
            step_ms=np.asarray(rec["step"]),
            iterations=np.asarray(rec["iters"]),
            fallback=np.asarray(rec["fb"], dtype=bool),
            slack_stab_max=np.asarray(rec["ss"]),
            slack_env_max=np.asarray(rec["se"]),
            plans=self.snapshots,
            invalid_measurement=np.asarray(rec["bad"], dtype=bool),
            reinitialized=np.asarray(rec["reinit"], dtype=bool),
            **extra,
        )


def _run(
    scenario: Scenario,
    ctrl: CMPCController,
    progress: Callable[[float], None] | None,
    injector: SolverFaultInjector | None,
) -> SimResult:
    """Wire sensors, controller, delay, actuator and plant together and run the loop."""
    sim, faults, path = scenario.sim, scenario.faults, scenario.road.path
    period = ctrl.config.control_period
    substeps = max(1, int(round(period / sim.dt_plant)))
    dt = period / substeps
    n_ctrl_max = int(math.ceil(scenario.t_max / period))

    ux0 = float(scenario.speed.ux_des(0.0)) if sim.ux0 is None else sim.ux0
    plant = (StdPlant if scenario.plant.model == "commonroad-std" else Plant)(
        scenario.vehicle,
        scenario.road,
        scenario.speed,
        [0.0, sim.e0, sim.dpsi0, ux0, sim.uy0, sim.r0],
        options=scenario.plant,
        friction_scale=faults.friction_scale,
    )
    actuator = SteeringActuator(scenario.vehicle.delta_rate_max, sim.actuator_tau, delta0=0.0)
    # The command of step k reaches the actuator at step k + n_delay; until then, the initial steer.
    delay = CommandDelay(delay_steps(faults.actuator_delay, period), initial=actuator.delta)
    sensors = MeasurementFaults(faults)
    log = _Log(n_ctrl_max * substeps + 1, sim.plan_every)
    log.plant(0.0, plant.state, actuator.delta, plant.axle_friction())
    resets0 = ctrl.resets
    estimation = EstimationLoop(ctrl) if ctrl.config.friction_estimation else None

    completed = False
    n_steps = 0
    t = 0.0
    for step in range(n_ctrl_max):
        n_steps += 1
        if injector is not None:
            injector.step = step
        if estimation is not None:
            estimation.step(t, plant, actuator.delta, ctrl)
        out = ctrl.step(sensors.measure(plant.state, step), t, actuator.delta)
        log.control(t, step, out)
        command = delay.push(out.delta)
        for _ in range(substeps):
            delta = actuator.step(command, dt)
            mu = plant.step(delta, dt)
            t += dt
            log.plant(t, plant.state, delta, mu)
        if progress is not None:
            progress(min(1.0, plant.state[0] / path.length))
        if plant.state[0] >= path.length:
            completed = True
            break
        if not np.all(np.isfinite(plant.state)):
            break

    injected = dict.fromkeys(FAULT_KINDS, 0)
    injected.update(sensors.counts)
    if injector is not None:
        injected.update(injector.counts)
    injected["actuator_delay"] = n_steps if delay.steps else 0
    injected["friction_scale"] = n_steps if plant.friction_scale != 1.0 else 0
    result = log.result(
        scenario.name,
        ctrl.config.kind,
        completed=completed,
        resets=ctrl.resets - resets0,
        faults_injected=injected,
        **({} if estimation is None else estimation.arrays()),
    )
    if estimation is not None:
        ctrl.set_nominal_mu(ctrl.config.nominal_mu)  # a controller passed in leaves as it came
    result.metrics = compute_metrics(result, scenario)
    return result
