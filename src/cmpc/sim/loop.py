"""The closed loop: a CMPC/DMPC controller driving the plant, and the log of the run.

Every control period (20 ms by default) the loop reads the sensors
(:class:`cmpc.sim.sensors.MeasurementFaults`), steps the controller, and passes its command
through the delay queue (:class:`cmpc.sim.actuator.CommandDelay`); then, for each plant step
(``SimConfig.dt_plant``, 2 ms by default, adjusted to divide the period), the steering actuator
(:class:`cmpc.sim.actuator.SteeringActuator`) follows the command and the plant
(:class:`cmpc.sim.plant.Plant`, or :class:`cmpc.sim.std_plant.StdPlant` with
``[plant] model = "commonroad-std"``) integrates one step. Solver faults wrap the controller's
backend (:mod:`cmpc.sim.solver_faults`). A run ends at the end of the path, at ``t_max``, when
the plant state stops being finite, when the car's body hits a road user, or when the car has
stopped for good (``ux < STOP_SPEED`` for ``STOP_TIME`` while no road user will move again);
``SimResult.end_reason`` says which. See docs/design.md, "Closed loop" and "Road users and the
closed loop".

Road users (:mod:`cmpc.sim.road_users`): the plant holds the truth; each control step the loop
hands the controller an :class:`~cmpc.physics.obstacles.Observation` of what a car sees. A
controller whose output carries ``fx`` (the longitudinal MPC) sets the plant's longitudinal
force; otherwise the speed law drives. Any object with a ``config`` (a
:class:`~cmpc.config.controller.ControllerConfig`) and
``step(state, t, delta_applied=None, *, fx_applied=None, observation=None)`` can drive; one
whose ``step`` takes no ``observation`` keyword (the steering-only
:class:`~cmpc.mpc.controller.CMPCController`) is called without the two keywords.

Faults (``Scenario.faults``) enter between the plant and the controller, never inside either:
the measurement may be NaN, jumped or noisy (the plant state stays clean), chosen solves fail or
are capped, the command may reach the actuator whole control periods late, and the plant's
surface friction may be scaled. Each kind is counted in ``metrics["faults_injected"]``.
"""

from __future__ import annotations

import inspect
import math
from collections import deque
from collections.abc import Callable
from typing import Any, Protocol

import numpy as np
from threadpoolctl import threadpool_limits

from cmpc.config.controller import ControllerConfig
from cmpc.config.faults import FAULT_KINDS, delay_steps
from cmpc.mpc import make_controller
from cmpc.mpc.controller import CMPCController, ControlOutput
from cmpc.physics.obstacles import Observation
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.actuator import CommandDelay, SteeringActuator
from cmpc.sim.estimation import EstimationLoop
from cmpc.sim.metrics import compute_metrics
from cmpc.sim.plant import Plant
from cmpc.sim.result import PlanSnapshot, SimResult
from cmpc.sim.road_users import RoadUsers
from cmpc.sim.sensors import MeasurementFaults
from cmpc.sim.solver_faults import SolverFaultInjector
from cmpc.sim.std_plant import StdPlant

__all__ = ["simulate", "Controller", "build_controller", "STOP_SPEED", "STOP_TIME"]

STOP_SPEED = 0.05  # [m/s] below it the car counts as standing
STOP_TIME = 2.0  # [s] standing this long, with every road user at rest for good, ends the run


class Controller(Protocol):
    """What the loop drives with: a configuration and one step per control period."""

    config: ControllerConfig

    def step(self, state: Any, t: float, delta_applied: float | None = None, **world: Any) -> ControlOutput:
        """One control step: the command for the measured ``state`` at time ``t``.

        Parameters
        ----------
        state : ndarray, shape (6,)
            The measured ``[s, e, dpsi, ux, uy, r]``.
        t : float
            Scenario time [s].
        delta_applied : float, optional
            The steer the actuator applies now [rad].
        **world
            ``fx_applied`` (the plant's longitudinal force over the last period [N]) and
            ``observation`` (:class:`~cmpc.physics.obstacles.Observation`), for a controller
            whose ``step`` takes them.
        """


def build_controller(config: ControllerConfig, scenario: Scenario) -> Controller:
    """The controller of ``config`` for ``scenario`` (:func:`cmpc.mpc.make_controller`).

    The longitudinal MPC with ``config.longitudinal``, else the steering-only
    :class:`~cmpc.mpc.controller.CMPCController` (the speed law then holds the speed).

    Parameters
    ----------
    config : ControllerConfig
        The controller's set-up.
    scenario : Scenario
        Its road, speed profile and vehicle.
    """
    return make_controller(config, scenario.road, scenario.speed, scenario.vehicle)


def simulate(
    scenario: Scenario,
    controller: str | ControllerConfig | Controller = "cmpc",
    *,
    progress: Callable[[float], None] | None = None,
) -> SimResult:
    """Run one closed-loop experiment.

    Parameters
    ----------
    scenario : Scenario
    controller : {"dmpc", "cmpc"}, ControllerConfig or Controller
        Which controller drives; a name takes the scenario's set-up (:func:`build_controller`).
        A controller passed in (any object with ``config`` and ``step``, module docstring) keeps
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


def _controller_for(scenario: Scenario, controller: str | ControllerConfig | Controller) -> Controller:
    """The controller a run drives with: made from a name or a configuration, or the one given."""
    if isinstance(controller, str):
        return build_controller(scenario.controller_config(controller), scenario)
    if isinstance(controller, ControllerConfig):
        return build_controller(controller, scenario)
    if callable(getattr(controller, "step", None)) and isinstance(getattr(controller, "config", None), ControllerConfig):
        return controller
    raise ValueError("controller must be 'dmpc', 'cmpc', a ControllerConfig or a controller (an object "
                     f"with a ControllerConfig 'config' and a 'step' method), got {controller!r}")


def _takes_world(ctrl: Controller) -> bool:
    """Whether ``ctrl.step`` takes the ``fx_applied`` and ``observation`` keywords."""
    try:
        params = inspect.signature(ctrl.step).parameters
    except (TypeError, ValueError):
        return False
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return True
    return "observation" in params and "fx_applied" in params


def _simulate(
    scenario: Scenario,
    ctrl: Controller,
    progress: Callable[[float], None] | None,
) -> SimResult:
    """The run, with the solver-fault injector installed on the controller for its length."""
    faults = scenario.faults
    if not faults.solver_faults:
        return _run(scenario, ctrl, progress, None)
    if not callable(getattr(ctrl, "set_backend_wrapper", None)):
        raise ValueError(f"scenario {scenario.name!r} injects solver faults, which need a controller with "
                         f"set_backend_wrapper; {type(ctrl).__name__} has none")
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

    def __init__(self, n_samples: int, plan_every: int, n_pedestrians: int = 0, lead: bool = False):
        self.plan_every = plan_every
        self.n = 0
        self.t = np.empty(n_samples)
        self.state = np.empty((n_samples, 6))
        self.delta = np.empty(n_samples)
        self.mu_front = np.empty(n_samples)
        self.mu_rear = np.empty(n_samples)
        self.fx = np.empty(n_samples)
        self.accel = np.empty((n_samples, 2))
        self.peds = np.empty((n_samples if n_pedestrians else 0, n_pedestrians, 2))
        self.lead = np.empty((n_samples if lead else 0, 2))
        keys = ("t", "cmd", "status", "solve", "step", "iters", "fb", "ss", "se", "bad", "reinit", "fx")
        self.ctrl: dict[str, list] = {k: [] for k in keys}
        self.snapshots: list[PlanSnapshot] = []

    def plant(self, t: float, state: np.ndarray, delta: float, mu: tuple[float, float], fx: float,
              users: RoadUsers | None) -> None:
        """Append one plant-rate sample: time, state, applied steer and force, axle friction, road users.

        Its accelerations come with the next step (:meth:`accel`), the last one's at the end.
        """
        i = self.n
        self.t[i], self.state[i], self.delta[i] = t, state, delta
        self.mu_front[i], self.mu_rear[i] = mu
        self.fx[i] = fx
        if users is not None:
            peds, lead = users.positions(t)
            if peds:
                self.peds[i] = peds
            if lead is not None:
                self.lead[i] = lead
        self.n = i + 1

    def set_accel(self, i: int, accel: tuple[float, float]) -> None:
        """The body-frame accelerations ``(ax, ay)`` at sample ``i``."""
        self.accel[i] = accel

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
        rec["fx"].append(math.nan if out.fx is None else float(out.fx))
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
            fx=self.fx[:n],
            accel=self.accel[:n],
            fx_cmd=np.asarray(rec["fx"]) if not np.all(np.isnan(rec["fx"])) else np.zeros(0),
            pedestrians=self.peds[:n] if self.peds.size else np.zeros((0, 0, 2)),
            lead=self.lead[:n],
            **extra,
        )


def _make_plant(scenario: Scenario, ctrl: Controller) -> Plant | StdPlant:
    """The scenario's plant at its initial state (the brake split from the controller's set-up)."""
    sim = scenario.sim
    ux0 = float(scenario.speed.ux_des(0.0)) if sim.ux0 is None else sim.ux0
    args = (scenario.vehicle, scenario.road, scenario.speed, [0.0, sim.e0, sim.dpsi0, ux0, sim.uy0, sim.r0])
    if scenario.plant.model == "commonroad-std":
        return StdPlant(*args, options=scenario.plant, friction_scale=scenario.faults.friction_scale)
    return Plant(*args, options=scenario.plant, friction_scale=scenario.faults.friction_scale,
                 brake_front_fraction=scenario.controller.speed_planning.brake_front_fraction)


def _run(
    scenario: Scenario,
    ctrl: Controller,
    progress: Callable[[float], None] | None,
    injector: SolverFaultInjector | None,
) -> SimResult:
    """Wire sensors, controller, delay, actuator, plant and road users together and run the loop."""
    sim, faults, path = scenario.sim, scenario.faults, scenario.road.path
    period = ctrl.config.control_period
    substeps = max(1, int(round(period / sim.dt_plant)))
    dt = period / substeps
    n_ctrl_max = int(math.ceil(scenario.t_max / period))

    plant = _make_plant(scenario, ctrl)
    users = None
    if scenario.pedestrians or scenario.lead is not None:
        users = RoadUsers(scenario.pedestrians, scenario.lead, scenario.road.edges, scenario.vehicle)
    world = _takes_world(ctrl)
    actuator = SteeringActuator(scenario.vehicle.delta_rate_max, sim.actuator_tau, delta0=0.0)
    # The command of step k reaches the actuator at step k + n_delay; until then, the initial steer
    # (and the speed law for the force).
    delay = CommandDelay(delay_steps(faults.actuator_delay, period), initial=actuator.delta)
    fx_delay: deque[float | None] = deque([None] * delay.steps)
    sensors = MeasurementFaults(faults)
    log = _Log(n_ctrl_max * substeps + 1, sim.plan_every, len(scenario.pedestrians), scenario.lead is not None)
    log.plant(0.0, plant.state, actuator.delta, plant.axle_friction(), plant.force_now(), users)
    resets0 = getattr(ctrl, "resets", 0)
    estimation = EstimationLoop(ctrl) if ctrl.config.friction_estimation else None

    end, hit = "t_max", ""
    n_steps = 0
    t = 0.0
    standing_since: float | None = None
    for step in range(n_ctrl_max):
        n_steps += 1
        if injector is not None:
            injector.step = step
        if estimation is not None:
            estimation.step(t, plant, actuator.delta, ctrl)
        measured = sensors.measure(plant.state, step)
        if world:
            seen = users.observe(t) if users is not None else Observation()
            out = ctrl.step(measured, t, actuator.delta, fx_applied=plant.fx_applied, observation=seen)
        else:
            out = ctrl.step(measured, t, actuator.delta)
        log.control(t, step, out)
        command = delay.push(out.delta)
        fx_delay.append(None if out.fx is None else float(out.fx))
        plant.fx_command = fx_delay.popleft()
        for _ in range(substeps):
            delta = actuator.step(command, dt)
            mu = plant.step(delta, dt)
            log.set_accel(log.n - 1, plant.accel_at_start)  # the sample the step started from
            t += dt
            log.plant(t, plant.state, delta, mu, plant.fx_applied, users)
            if users is not None and (hit := users.collision(plant.state, t) or ""):
                break
        if progress is not None:
            progress(min(1.0, plant.state[0] / path.length))
        if hit:
            end = "collision"
            break
        if plant.state[0] >= path.length:
            end = "completed"
            break
        if not np.all(np.isfinite(plant.state)):
            end = "diverged"
            break
        if plant.state[3] >= STOP_SPEED:
            standing_since = None
        elif standing_since is None:
            standing_since = t
        if (standing_since is not None and t - standing_since >= STOP_TIME - 1e-9
                and (users is None or users.at_rest(t))):
            end = "stopped"
            break

    log.set_accel(log.n - 1, plant.accelerations(actuator.delta) if np.all(np.isfinite(plant.state))
                  else (math.nan, math.nan))
    injected = dict.fromkeys(FAULT_KINDS, 0)
    injected.update(sensors.counts)
    if injector is not None:
        injected.update(injector.counts)
    injected["actuator_delay"] = n_steps if delay.steps else 0
    injected["friction_scale"] = n_steps if plant.friction_scale != 1.0 else 0
    result = log.result(
        scenario.name,
        ctrl.config.kind,
        completed=end == "completed",
        resets=getattr(ctrl, "resets", 0) - resets0,
        faults_injected=injected,
        end_reason=end,
        collision=hit,
        **({} if estimation is None else estimation.arrays()),
    )
    if estimation is not None:
        ctrl.set_nominal_mu(ctrl.config.nominal_mu)  # a controller passed in leaves as it came
    result.metrics = compute_metrics(result, scenario)
    result.metrics.setdefault("end_reason", end)  # why the run ended (END_REASONS)
    return result
