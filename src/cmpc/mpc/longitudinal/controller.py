"""Receding-horizon controller of the longitudinal MPC: one measured state in, a steer and a
longitudinal force out (docs/design.md, "Speed and braking").

The step is the steering-only controller's (:mod:`cmpc.mpc.controller`): shift the previous plans
in time (or guess afresh), predict about them, solve the tree QP, accept the shared first input
``(delta^0, fx^0)`` or fall back to the shifted plan's input with a typed status, and restart
after ``max_consecutive_failures``. The hardening is the same: a non-finite measurement holds
the last commands, a jump away from the plan re-initializes, a backend that raises is a failed
solve. The force command is kept within its limits and within one control period of jerk of
the applied force and of the last command.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import replace

import numpy as np

from cmpc.config.controller import ControllerConfig
from cmpc.mpc.controller import CMPCController, _clip
from cmpc.mpc.output import ControlOutput
from cmpc.mpc.longitudinal.predict import LongPredictor, long_state
from cmpc.mpc.longitudinal.qp import LongitudinalQP
from cmpc.mpc.plan import Plan
from cmpc.physics.obstacles import Observation
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import VehicleParams
from cmpc.solvers import QPBackend, SolveResult, SolveStatus

__all__ = ["LongitudinalController"]


class LongitudinalController(CMPCController):
    """Contingency MPC that plans steer and longitudinal force (``ControllerConfig.longitudinal``).

    Parameters
    ----------
    config : ControllerConfig
        With ``longitudinal = True``; ``speed_planning`` holds the force limits and costs.
    road : Road
        Path and edges the controller knows.
    speed : SpeedProfile
        The nominal's speed reference ``ux_des(s)``.
    params : VehicleParams
    backend_wrapper : callable, optional
        ``wrapper(backend) -> backend`` for every backend made (fault injection).

    Attributes
    ----------
    qp : LongitudinalQP
    predictor : LongPredictor
    failures, resets, invalid_measurements, reinitializations : int
        As for :class:`cmpc.mpc.controller.CMPCController`.
    """

    def __init__(self, config: ControllerConfig, road: Road, speed: SpeedProfile, params: VehicleParams, *,
                 backend_wrapper: Callable[[QPBackend], QPBackend] | None = None):
        if not config.longitudinal:
            raise ValueError("LongitudinalController needs ControllerConfig.longitudinal = true")
        self.config, self.backend_wrapper = config, backend_wrapper
        self.road, self.speed, self.params = road, speed, params
        self.qp = LongitudinalQP(
            config.horizon, 1 + len(config.contingencies), config.weights, config.speed_planning, params,
            config.control_period, band_fraction=config.band_fraction,
            trajectory_weights=config.trajectory_weights,
        )
        self.predictor = LongPredictor(config, road, speed, params)
        self.mus = (config.nominal_mu,) + tuple(c.mu for c in config.contingencies)
        self.edges = self.predictor.edges
        self._t_nodes = self.predictor.node_times
        self.failures = self.consecutive_failures = self.resets = 0
        self.invalid_measurements = self.reinitializations = 0
        self.profile = None
        m = params.mass
        sp = config.speed_planning
        self._fx_bounds = (-m * sp.brake_accel_max, m * sp.drive_accel_max)
        self._fx_step = m * sp.jerk_max * config.control_period
        self.reset()

    def reset(self) -> None:
        """Forget the plans, the last commands and the backend."""
        super().reset()
        self._fx_prev: float | None = None
        self._plans_before = None  # the plans of the step before the last accepted one

    def _restart(self) -> None:
        last_d, last_f = self._delta_prev, self._fx_prev
        self.reset()
        self._delta_prev, self._fx_prev = last_d, last_f

    # ------------------------------------------------------------------ plans
    def _initial_plans(self, state, t, delta_now, fx_now=0.0):
        x, ux, s, delta, fx = self.predictor.initial_guess(state, delta_now, fx_now)
        n = self.config.horizon.n
        z = np.zeros(n)
        return tuple(Plan(t, self._t_nodes, x, delta, s, z, z, z, mu, ux=ux, fx=fx) for mu in self.mus)

    def _guess_long(self, state, t, delta_prev, fx_prev):
        if self._plans is None:
            return None, self._initial_plans(state, t, delta_prev, fx_prev), self.config.init_iterations, False, False
        shifted = tuple(self.predictor.shift(pl, t, state) for pl in self._plans)
        if self._far_from_plan(state, t):
            self.reinitializations += 1
            self._plans_before = None
            fresh = self._initial_plans(state, t, delta_prev, fx_prev)
            return shifted, fresh, self.config.init_iterations, True, False
        if self.config.average_linearization and self._plans_before is not None:
            before = (self.predictor.shift(pl, t, state) for pl in self._plans_before)
            return shifted, tuple(_mean_plan(a, b) for a, b in zip(shifted, before)), 1, False, True
        return shifted, shifted, 1, False, True

    def _accept(self, plans):
        self._plans_before = self._plans
        return super()._accept(plans)

    def _fall_back(self, shifted, delta_prev):
        command = super()._fall_back(shifted, delta_prev)
        self._plans_before = None
        return command

    def _solve_long(self, plans, state, t, delta_prev, fx_prev, observation, have_plans, iterations):
        res = None
        timings = {"model": 0.0, "assemble": 0.0, "solve": 0.0}
        total = 0
        for i in range(iterations):
            t0 = time.perf_counter()
            try:
                stages = self.predictor.stages(plans, t, state, self._stage0_steer(delta_prev), observation,
                                               have_plans=have_plans or i > 0, fx0=fx_prev)
                t_stages = time.perf_counter()
                prox = np.stack([p.delta for p in plans])
                prox_fx = np.stack([p.fx for p in plans])
                qp = self.qp.update(long_state(state), delta_prev, fx_prev, stages, prox, prox_fx)
            except ValueError as exc:  # non-finite numbers in the model (a broken plan)
                res = SolveResult(SolveStatus.INVALID_DATA, None, float("nan"), 0, 0.0, message=f"model: {exc}")
                break
            t1 = time.perf_counter()
            res, t2 = self._backend_solve(qp)
            t3 = time.perf_counter()
            timings["model"] += t1 - t0
            timings["assemble"] += t2 - t1
            timings["solve"] += t3 - t2
            total += res.iterations
            if not res.status.ok:
                break
            plans = self._plans_of(res, plans, t)
            if self.profile is not None:  # linearize and discretize are one phase (one C call) here
                self.profile.add("linearize", t_stages - t0)
                self.profile.add("assemble", t2 - t_stages)
                self.profile.add("solve", t3 - t2)
                self.profile.add("unpack", time.perf_counter() - t3)
        return res, plans, timings, total

    def _plans_of(self, res, plans, t):
        sol = self.qp.unpack(res.z)
        out = []
        for j, p in enumerate(plans):
            x6 = sol["x"][j]
            out.append(Plan(t, self._t_nodes, x6[:, :4].copy(), sol["delta"][j], x6[:, 5].copy(),
                            sol["slack_stab"][j], sol["slack_env"][j], sol["slack_tire"][j], p.mu,
                            ux=x6[:, 4].copy(), fx=sol["fx"][j]))
        return tuple(out)

    def _limit_fx(self, fx: float, fx_applied: float) -> float:
        fx = _clip(float(fx), *self._fx_bounds)
        fx = _clip(fx, fx_applied - self._fx_step, fx_applied + self._fx_step)
        if self._fx_prev is not None:
            fx = _clip(fx, self._fx_prev - self._fx_step, self._fx_prev + self._fx_step)
        return fx

    # ------------------------------------------------------------------ step
    def step(self, state: np.ndarray, t: float, delta_applied: float | None = None, *,
             fx_applied: float | None = None, observation: Observation | None = None) -> ControlOutput:
        """One control step: shift, predict, solve, fall back; returns steer and force.

        Parameters
        ----------
        state : ndarray, shape (6,)
            Measured plant state ``[s, e, dpsi, ux, uy, r]`` (NaN or inf: commands held).
        t : float
            Time [s].
        delta_applied : float, optional
            Applied steer [rad] (default: the last command).
        fx_applied : float, optional
            Applied longitudinal force [N] (default: the last command, 0 before one).
        observation : Observation, optional
            Obstacles in the road and the lead vehicle, as seen now.

        Returns
        -------
        ControlOutput
            With ``fx`` set [N]; the plans carry ``ux`` and ``fx``.
        """
        t_start = time.perf_counter()
        cpu_start = time.thread_time() if self.profile is not None else 0.0
        state = np.asarray(state, dtype=float)
        if state.shape != (6,):
            raise ValueError(f"state must have shape (6,), got {state.shape}")
        if not math.isfinite(t):
            raise ValueError(f"t must be a finite time [s], got {t!r}")
        if observation is not None and not isinstance(observation, Observation):
            raise ValueError(f"observation must be an Observation or None, got {type(observation).__name__}")
        p = self.params
        if delta_applied is None or not math.isfinite(delta_applied):
            delta_applied = self._delta_prev if self._delta_prev is not None else 0.0
        delta_prev = _clip(float(delta_applied), -p.delta_max, p.delta_max)
        if fx_applied is None or not math.isfinite(fx_applied):
            fx_applied = self._fx_prev if self._fx_prev is not None else 0.0
        fx_prev = _clip(float(fx_applied), *self._fx_bounds)
        if not np.all(np.isfinite(state)):
            out = self._hold(delta_prev, t_start)
            fx = self._fx_prev if self._fx_prev is not None else fx_prev
            self._fx_prev = fx
            return _with_fx(out, fx)

        shifted, plans, iterations, reinit, have = self._guess_long(state, t, delta_prev, fx_prev)
        if self.profile is not None:
            self.profile.add("shift", time.perf_counter() - t_start)
        res, plans, timings, iters = self._solve_long(plans, state, t, delta_prev, fx_prev, observation, have,
                                                      iterations)
        if res is not None and res.status.ok:
            command, fallback = self._accept(plans), False
            fx = float(plans[0].fx[0])
        else:
            command, fallback = self._fall_back(shifted, delta_prev), True
            fx = float(shifted[0].fx[0]) if shifted is not None else fx_prev
        command = self._limit(command, delta_prev)
        fx = self._limit_fx(fx, fx_prev)
        self._delta_prev2, self._delta_prev = self._delta_prev, command
        self._fx_prev = fx
        cpu_time = time.thread_time() - cpu_start if self.profile is not None else 0.0  # inside the wall interval
        step_time = time.perf_counter() - t_start
        if self.profile is not None:
            self.profile.end_step(step_time, cpu_time)
        return ControlOutput(
            delta=command, status=res.status if res is not None else SolveStatus.FAILED, plans=self._plans or (),
            fallback=fallback, iterations=iters, solve_time=timings["solve"], step_time=step_time,
            timings=timings, reinitialized=reinit, fx=fx,
        )


def _mean_plan(a: Plan, b: Plan) -> Plan:
    """The plan halfway between two longitudinal plans on the same nodes (``a`` gives the rest).

    Parameters
    ----------
    a, b : Plan
        Plans shifted to the same time.
    """
    return Plan(a.t0, a.t, 0.5 * (a.x + b.x), 0.5 * (a.delta + b.delta), 0.5 * (a.s + b.s), a.slack_stab,
                a.slack_env, a.slack_steer, a.mu, ux=0.5 * (a.ux + b.ux), fx=0.5 * (a.fx + b.fx))


def _with_fx(out: ControlOutput, fx: float) -> ControlOutput:
    return replace(out, fx=fx)
