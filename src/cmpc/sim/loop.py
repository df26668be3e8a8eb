"""Closed-loop simulation: the nonlinear plant of SPEC §2 driven by a CMPC/DMPC controller.

The plant is integrated with fixed-step RK4 (``SimConfig.dt_plant``, default 2 ms); the
controller runs every ``control_period`` (20 ms). Friction is taken from the surface map under
each axle (axle position approximated as ``(s + a cos dpsi, e + a sin dpsi)`` for the front and
``(s - b cos dpsi, e - b sin dpsi)`` for the rear; the error is second order in
``a kappa``), held over one RK4 step. The steering actuator belongs to the plant: it follows the
command with the rate limit of the vehicle and an optional first-order lag.

Faults (``Scenario.faults``, :mod:`cmpc.sim.faults`) enter between the plant and the controller:
the measurement the controller sees may be NaN, jumped or noisy (the plant state stays clean),
chosen solves fail or are capped through a backend wrapper, the command may reach the actuator
whole control periods late, and the plant's surface friction may be scaled. Each kind is counted
in ``metrics["faults_injected"]``.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from threadpoolctl import threadpool_limits

from cmpc.config.controller import ControllerConfig
from cmpc.config.faults import FAULT_KINDS, FaultConfig, delay_steps
from cmpc.mpc.controller import CMPCController, Plan
from cmpc.physics.speed import longitudinal_force
from cmpc.physics.vehicle import PlantOptions, VehicleParams, derivatives_axles
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.faults import MeasurementFaults, SolverFaultInjector
from cmpc.solvers import SolveStatus

__all__ = ["SimResult", "PlanSnapshot", "simulate", "compute_metrics", "rk4_step", "stats"]


@dataclass(frozen=True)
class PlanSnapshot:
    """The plans a controller made at time ``t`` (nominal first)."""

    t: float
    step: int
    plans: tuple[Plan, ...]


@dataclass
class SimResult:
    """Time series and metrics of one closed-loop run.

    Plant-rate arrays (length T): ``t``, ``state`` (T, 6), ``delta`` (applied steer), ``mu_front``,
    ``mu_rear``. Control-rate arrays (length M): ``t_ctrl``, ``delta_cmd``, ``status``,
    ``solve_ms``, ``step_ms``, ``iterations``, ``fallback``, ``slack_stab_max``,
    ``slack_env_max``, ``invalid_measurement`` (the controller held on a non-finite measurement),
    ``reinitialized`` (it restarted its plans after a measurement jump). ``delta_cmd`` is the
    controller's command, before any actuator delay. ``resets`` counts the controller's restarts
    after repeated failures during the run; ``faults_injected`` the control steps on which each
    fault kind of :data:`cmpc.sim.faults.FAULT_KINDS` was injected.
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


def rk4_step(f: Callable[[np.ndarray], np.ndarray], y: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of ``dy/dt = f(y)``."""
    k1 = f(y)
    k2 = f(y + 0.5 * h * k1)
    k3 = f(y + 0.5 * h * k2)
    k4 = f(y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def stats(values: np.ndarray) -> dict[str, float]:
    """``{"mean", "p50", "p95", "max"}`` of a sample (zeros when empty)."""
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"mean": 0.0, "p50": 0.0, "p95": 0.0, "max": 0.0}
    return {
        "mean": float(np.mean(v)),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
    }


def _axle_mu(scenario: Scenario, state: np.ndarray, scale: float = 1.0) -> tuple[float, float]:
    """Plant friction under the front and rear axle (the surface map's, times ``scale``)."""
    s, e, dpsi = state[0], state[1], state[2]
    p = scenario.vehicle
    c, sn = math.cos(dpsi), math.sin(dpsi)
    mu = scenario.road.surface.mu_at(
        np.array([s + p.a * c, s - p.b * c]), np.array([e + p.a * sn, e - p.b * sn])
    )
    return float(mu[0]) * scale, float(mu[1]) * scale


def _per_step(flags: np.ndarray, n: int) -> np.ndarray:
    """A per-control-step flag array of length n (zeros if the result predates the field)."""
    flags = np.asarray(flags, dtype=bool)
    return flags if flags.size == n else np.zeros(n, dtype=bool)


def compute_metrics(result: SimResult, scenario: Scenario) -> dict:
    """The run metrics of SPEC §7 (plus a few more).

    Robustness entries: ``solver_failures`` (solves that did not return ``SOLVED``, forced ones
    included; a step held on a non-finite measurement attempts no solve and is not one),
    ``fallbacks`` (steps whose command did not come from a new solution, held steps included),
    ``invalid_measurements``, ``reinitializations`` (plans restarted after a measurement jump),
    ``resets`` (controller restarts after repeated failures) and ``faults_injected`` (control
    steps per fault kind, every kind of :data:`cmpc.sim.faults.FAULT_KINDS` present). Everything but
    ``solve_ms`` and ``step_ms`` (wall time) is a deterministic function of the scenario.
    """
    st = result.state
    s, e = st[:, 0], st[:, 1]
    excess = scenario.road.edge_excess(s, e, scenario.vehicle.width)
    beta = np.arctan2(st[:, 4], np.maximum(st[:, 3], 1e-3))
    n_ctrl = len(result.status)
    invalid = _per_step(result.invalid_measurement, n_ctrl)
    reinit = _per_step(result.reinitialized, n_ctrl)
    # A held step on a non-finite measurement is not a solver failure (no solve was attempted).
    failures = int(sum(1 for x, bad in zip(result.status, invalid) if not x.ok and not bad))
    injected = dict.fromkeys(FAULT_KINDS, 0)
    injected.update(result.faults_injected)
    return {
        "completed": bool(result.completed),
        "max_edge_excess_m": float(np.max(excess)) if excess.size else 0.0,
        "max_abs_e_m": float(np.max(np.abs(e))),
        "rms_e_m": float(np.sqrt(np.mean(e**2))),
        "min_e_m": float(np.min(e)),
        "max_e_m": float(np.max(e)),
        "max_abs_beta_rad": float(np.max(np.abs(beta))),
        "max_abs_r_radps": float(np.max(np.abs(st[:, 5]))),
        "max_abs_delta_rad": float(np.max(np.abs(result.delta))),
        "solver_failures": failures,
        "fallbacks": int(np.sum(result.fallback)),
        "invalid_measurements": int(np.sum(invalid)),
        "reinitializations": int(np.sum(reinit)),
        "resets": int(result.resets),
        "faults_injected": {k: int(v) for k, v in injected.items()},
        "solve_ms": stats(result.solve_ms),
        "step_ms": stats(result.step_ms),
        "iterations": stats(result.iterations),
        "max_slack_stab": float(np.max(result.slack_stab_max)) if result.slack_stab_max.size else 0.0,
        "max_slack_env": float(np.max(result.slack_env_max)) if result.slack_env_max.size else 0.0,
        "steps": int(result.t_ctrl.size),
        "duration_s": float(result.t[-1]),
    }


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
        Which controller drives; a name takes the scenario's set-up.
    progress : callable, optional
        Called with the fraction of the path covered (0..1) after each control step.

    Returns
    -------
    SimResult
        With ``metrics`` filled in.

    Notes
    -----
    BLAS is limited to one thread for the run: the problems are small, and several runs in
    parallel processes otherwise oversubscribe the cores (measured: 14x slower with two
    processes on two cores).
    """
    with threadpool_limits(limits=1):
        return _simulate(scenario, controller, progress)


def _simulate(
    scenario: Scenario,
    controller: str | ControllerConfig | CMPCController,
    progress: Callable[[float], None] | None,
) -> SimResult:
    if isinstance(controller, str):
        cfg = scenario.controller_config(controller)
        ctrl = CMPCController(cfg, scenario.road, scenario.speed, scenario.vehicle)
    elif isinstance(controller, ControllerConfig):
        ctrl = CMPCController(controller, scenario.road, scenario.speed, scenario.vehicle)
    elif isinstance(controller, CMPCController):
        ctrl = controller
    else:
        raise ValueError(f"controller must be 'dmpc', 'cmpc', a ControllerConfig or a CMPCController, got {controller!r}")
    faults: FaultConfig = scenario.faults
    n_delay = delay_steps(faults.actuator_delay, ctrl.config.control_period)
    if not faults.solver_faults:
        return _run(scenario, ctrl, progress, None, n_delay)
    injector = SolverFaultInjector(faults, ctrl.config.backend, ctrl.config.backend_settings)
    previous = ctrl.backend_wrapper
    ctrl.set_backend_wrapper(injector.wrap)
    try:
        return _run(scenario, ctrl, progress, injector, n_delay)
    finally:  # a controller passed in leaves the run as it came, apart from its plans
        ctrl.set_backend_wrapper(previous)


def _run(
    scenario: Scenario,
    ctrl: CMPCController,
    progress: Callable[[float], None] | None,
    injector: SolverFaultInjector | None,
    n_delay: int,
) -> SimResult:
    kind = ctrl.config.kind
    params: VehicleParams = scenario.vehicle
    options: PlantOptions = scenario.plant
    sim = scenario.sim
    faults = scenario.faults
    path = scenario.road.path
    dt = sim.dt_plant
    period = ctrl.config.control_period
    substeps = max(1, int(round(period / dt)))
    dt = period / substeps
    t_max = scenario.t_max
    n_ctrl_max = int(math.ceil(t_max / period))

    ux0 = float(scenario.speed.ux_des(0.0))
    state = np.array([0.0, sim.e0, sim.dpsi0, ux0, 0.0, 0.0])
    delta = 0.0
    rate = params.delta_rate_max
    tau = sim.actuator_tau
    mu_scale = faults.friction_scale
    sensor = MeasurementFaults(faults)
    # Actuator delay: the command of step k reaches the actuator at step k + n_delay; until
    # then it sees the initial steer.
    fifo: deque[float] = deque([delta] * n_delay)
    resets0 = ctrl.resets
    n_steps = 0

    T = n_ctrl_max * substeps + 1
    ts = np.empty(T)
    states = np.empty((T, 6))
    deltas = np.empty(T)
    mus_f = np.empty(T)
    mus_r = np.empty(T)
    keys = ("t", "cmd", "status", "solve", "step", "iters", "fb", "ss", "se", "bad", "reinit")
    ctrl_rec: dict[str, list] = {k: [] for k in keys}
    snapshots: list[PlanSnapshot] = []

    i = 0
    ts[0], states[0], deltas[0] = 0.0, state, delta
    mus_f[0], mus_r[0] = _axle_mu(scenario, state, mu_scale)
    completed = False
    t = 0.0
    for step in range(n_ctrl_max):
        n_steps += 1
        if injector is not None:
            injector.step = step
        measured = sensor.measure(state, step)
        out = ctrl.step(measured, t, delta)
        cmd = out.delta
        ctrl_rec["t"].append(t)
        ctrl_rec["cmd"].append(cmd)
        ctrl_rec["status"].append(out.status)
        ctrl_rec["solve"].append(out.solve_time * 1e3)
        ctrl_rec["step"].append(out.step_time * 1e3)
        ctrl_rec["iters"].append(out.iterations)
        ctrl_rec["fb"].append(out.fallback)
        ctrl_rec["bad"].append(out.invalid_measurement)
        ctrl_rec["reinit"].append(out.reinitialized)
        if out.plans:
            ctrl_rec["ss"].append(max(float(np.max(p.slack_stab)) for p in out.plans))
            ctrl_rec["se"].append(max(float(np.max(p.slack_env)) for p in out.plans))
        else:
            ctrl_rec["ss"].append(0.0)
            ctrl_rec["se"].append(0.0)
        if sim.plan_every and step % sim.plan_every == 0 and out.plans:
            snapshots.append(PlanSnapshot(t, step, out.plans))
        if n_delay:
            fifo.append(cmd)
            cmd = fifo.popleft()

        for _ in range(substeps):
            mu_f, mu_r = _axle_mu(scenario, state, mu_scale)
            fx = longitudinal_force(state[0], state[3], scenario.speed, params)
            # Steering actuator: first-order lag (optional) under the rate limit.
            want = (cmd - delta) / tau if tau > 0 else (cmd - delta) / dt
            delta = delta + dt * float(np.clip(want, -rate, rate))

            def f(y, _d=delta, _fx=fx, _mf=mu_f, _mr=mu_r):
                kappa = float(path.curvature(y[0]))
                return derivatives_axles(y, _d, _fx, params, _mf, _mr, kappa, options)

            state = rk4_step(f, state, dt)
            t += dt
            i += 1
            ts[i], states[i], deltas[i] = t, state, delta
            mus_f[i], mus_r[i] = mu_f, mu_r
        if progress is not None:
            progress(min(1.0, state[0] / path.length))
        if state[0] >= path.length:
            completed = True
            break
        if not np.all(np.isfinite(state)):
            break

    injected = dict.fromkeys(FAULT_KINDS, 0)
    injected.update(sensor.counts)
    if injector is not None:
        injected.update(injector.counts)
    injected["actuator_delay"] = n_steps if n_delay else 0
    injected["friction_scale"] = n_steps if mu_scale != 1.0 else 0
    n = i + 1
    result = SimResult(
        scenario=scenario.name,
        controller=kind,
        t=ts[:n],
        state=states[:n],
        delta=deltas[:n],
        mu_front=mus_f[:n],
        mu_rear=mus_r[:n],
        t_ctrl=np.asarray(ctrl_rec["t"]),
        delta_cmd=np.asarray(ctrl_rec["cmd"]),
        status=ctrl_rec["status"],
        solve_ms=np.asarray(ctrl_rec["solve"]),
        step_ms=np.asarray(ctrl_rec["step"]),
        iterations=np.asarray(ctrl_rec["iters"]),
        fallback=np.asarray(ctrl_rec["fb"], dtype=bool),
        slack_stab_max=np.asarray(ctrl_rec["ss"]),
        slack_env_max=np.asarray(ctrl_rec["se"]),
        plans=snapshots,
        completed=completed,
        invalid_measurement=np.asarray(ctrl_rec["bad"], dtype=bool),
        reinitialized=np.asarray(ctrl_rec["reinit"], dtype=bool),
        resets=ctrl.resets - resets0,
        faults_injected=injected,
    )
    result.metrics = compute_metrics(result, scenario)
    return result
