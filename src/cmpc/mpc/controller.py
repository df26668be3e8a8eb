"""Receding-horizon CMPC/DMPC controller: one measured state in, one steer command out.

Each step (SPEC §3-§5): shift the previous plan of every trajectory by the elapsed time
(interpolating in time, not by index), linearize each stage about the shifted plan's state in
the MIDDLE of the stage (mean of its two nodes) with the mean of the stage's start and end input,
discretize (batched ZOH/FOH), update the QP's numbers and solve. ``delta^0`` is shared by all trajectories; it is the command.

A failed solve never applies garbage: the controller falls back to the previous plan's input at
this time (rate limited), counts the failure, and after ``max_consecutive_failures`` in a row
drops its plans and starts again from a fresh guess.

Hardening (nothing numerical raises out of :meth:`CMPCController.step`):

- The command is always finite, ``|delta| <= delta_max`` and within ``delta_rate_max *
  control_period`` of the previous command (and, where the two agree, of the applied steer).
- A measured state with any NaN or inf never reaches the QP: the step holds the last command,
  reports ``SolveStatus.INVALID_DATA`` and counts ``invalid_measurements``; the plans are kept
  and the next valid measurement is solved from them as usual.
- A measurement far from the plan's prediction for this instant (``|s - s_plan| >
  JUMP_S``, ``|e - e_plan| > JUMP_E`` or ``|dpsi - dpsi_plan| > JUMP_DPSI``) re-initializes the
  plans (``init_iterations`` successive linearizations from a fresh guess) instead of
  linearizing about a plan that no longer describes the car; counted in ``reinitializations``.
- Standstill: the speeds the controller divides by (the stability envelope's ``1/ux`` rows of
  the QP, the initial guess' body slip) are floored at ``SLIP_MIN_SPEED``, like the slip angles
  of the plant and of the linearization; the kinematics use the true speed.
- A backend that raises, or returns a "solved" status with non-finite numbers, counts as a
  failed solve.
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from cmpc.config.controller import ControllerConfig, Linearization
from cmpc.mpc.ltv import OperatingPoint, discretize, linearize
from cmpc.mpc.plan import Plan
from cmpc.mpc.qp import ContingencyQP, Role, StageBatch
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import SLIP_MIN_SPEED, VehicleParams, progress_rate
from cmpc.solvers import QPBackend, SolveResult, SolveStatus, make_backend

__all__ = [
    "Plan",
    "ControlOutput",
    "CMPCController",
    "JUMP_S",
    "JUMP_E",
    "JUMP_DPSI",
]

# A measurement this far from the plan's prediction for the same instant re-initializes the
# plans. One control period (20 ms at 5-30 m/s) moves the car 0.1-0.6 m along the path and at
# most centimetres sideways; the prediction error of a plan that still describes the car is far
# below these, while a relocalization, a sensor glitch or a long measurement outage exceeds them.
JUMP_S = 2.0  # progress [m]
JUMP_E = 1.0  # lateral error [m]
JUMP_DPSI = 0.35  # heading error [rad] (20 deg)



@dataclass(frozen=True)
class ControlOutput:
    """What one controller step returns."""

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


class CMPCController:
    """Contingency MPC (K >= 1 contingencies) or deterministic MPC (K = 0).

    Parameters
    ----------
    config : ControllerConfig
    road : Road
        Path (curvature) and edges the controller knows. It does not know the surface map.
    speed : SpeedProfile
        The a-priori speed profile ``ux_des(s)``.
    params : VehicleParams
    backend_wrapper : callable, optional
        ``wrapper(backend) -> backend`` applied to every backend the controller makes (fault
        injection: :class:`cmpc.sim.faults.FaultyBackend`).

    Attributes
    ----------
    failures, resets, invalid_measurements, reinitializations : int
        Failed solves, restarts after ``max_consecutive_failures``, steps held on a non-finite
        measurement, plan re-initializations after a measurement jump (since construction).
    """

    def __init__(
        self,
        config: ControllerConfig,
        road: Road,
        speed: SpeedProfile,
        params: VehicleParams,
        *,
        backend_wrapper: Callable[[QPBackend], QPBackend] | None = None,
    ):
        self.config = config
        self.backend_wrapper = backend_wrapper
        self.road = road
        self.speed = speed
        self.params = params
        roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * len(config.contingencies)
        self.qp = ContingencyQP(config.horizon, roles, config.weights, params, config.control_period)
        self.mus = (config.nominal_mu,) + tuple(c.mu for c in config.contingencies)
        self.edges = (road.edges,) + tuple(c.edges or road.edges for c in config.contingencies)
        self._t_nodes = config.horizon.node_times
        self._t_nodes.setflags(write=False)  # shared by every plan
        self._dt = config.horizon.dt  # stage lengths [s], (N,)
        self._end_input = self.qp.end_input
        # Trajectories that share an edges object get their bounds in one evaluation.
        self._edge_groups = _groups(self.edges)
        self.failures = 0
        self.consecutive_failures = 0
        self.resets = 0
        self.invalid_measurements = 0
        self.reinitializations = 0
        self.reset()

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the plans, the last command and the backend; the next step starts afresh."""
        self._plans: tuple[Plan, ...] | None = None
        self._backend = self._make_backend()
        self._backend_ready = False
        self._delta_prev: float | None = None

    def _restart(self) -> None:
        """Reset after repeated failures, keeping the last command (the rate limit's reference)."""
        last = self._delta_prev
        self.reset()
        self._delta_prev = last

    def _make_backend(self) -> QPBackend:
        backend = make_backend(self.config.backend, settings=self.config.backend_settings)
        return backend if self.backend_wrapper is None else self.backend_wrapper(backend)

    def set_backend_wrapper(self, wrapper: Callable[[QPBackend], QPBackend] | None) -> None:
        """Install (or remove, with None) a backend wrapper; takes a new backend, keeps the plans."""
        self.backend_wrapper = wrapper
        self._backend = self._make_backend()
        self._backend_ready = False

    @property
    def plans(self) -> tuple[Plan, ...] | None:
        return self._plans

    @property
    def n_trajectories(self) -> int:
        return len(self.mus)

    # ------------------------------------------------------------------ guesses and shifts
    def _initial_plans(self, state: np.ndarray, t: float, delta_now: float) -> tuple[Plan, ...]:
        """Steady-state cornering along the path at the target speed: a first operating point."""
        s0 = float(state[0])
        ux = max(float(state[3]), SLIP_MIN_SPEED)  # standstill: progress guess at the floor speed
        s = s0 + ux * self._t_nodes
        kappa = self.road.path.curvature(s)
        p = self.params
        ux_des = self.speed.ux_des(s)
        delta_ss = p.wheelbase * kappa + p.understeer_gradient * ux_des**2 * kappa
        delta_ss = np.clip(delta_ss, -p.delta_max, p.delta_max)
        # Steady-state cornering of the linear bicycle model on the path (e = 0).
        r_ss = kappa * ux_des
        fyr = p.mass * kappa * ux_des**2 * p.a / p.wheelbase
        uy_ss = p.b * r_ss - ux_des * fyr / p.cr
        x = np.zeros((s.size, 4))
        x[:, 0] = uy_ss
        x[:, 1] = r_ss
        x[:, 2] = -np.arctan(uy_ss / np.maximum(ux_des, SLIP_MIN_SPEED))  # standstill guard
        x[0] = _mpc_state(state)
        delta = delta_ss[:-1].copy()
        delta[0] = delta_now
        n = self.config.horizon.n
        return tuple(
            Plan(t, self._t_nodes, x, delta, s, np.zeros(n), np.zeros(n), np.zeros(n), mu)
            for mu in self.mus
        )

    def _shift(self, plan: Plan, t: float, state: np.ndarray) -> Plan:
        """The plan re-sampled on the horizon's nodes starting at ``t`` (hold past its end)."""
        tau = (t - plan.t0) + self._t_nodes
        x = np.column_stack([np.interp(tau, plan.t, plan.x[:, i]) for i in range(4)])
        x[0] = _mpc_state(state)
        delta = np.interp(tau[:-1], plan.t[:-1], plan.delta)
        s = np.interp(tau, plan.t, plan.s)
        beyond = tau > plan.t[-1]
        if np.any(beyond):
            s[beyond] = plan.s[-1] + (tau[beyond] - plan.t[-1]) * self.speed.ux_des(plan.s[-1])
        s = s + (float(state[0]) - s[0])  # anchor at the measured progress
        return Plan(
            t, self._t_nodes, x, delta, s, plan.slack_stab, plan.slack_env, plan.slack_steer, plan.mu
        )

    # ------------------------------------------------------------------ model
    def _stage_data(self, plans: tuple[Plan, ...]) -> StageBatch:
        """Linearize and discretize every trajectory's stages in one batch."""
        cfg = self.config
        n = cfg.horizon.n
        m = len(plans)
        # All trajectories at once: (trajectory, node, ...) arrays.
        X = _stack([p.x for p in plans])
        S = _stack([p.s for p in plans])
        D = _stack([p.delta for p in plans])
        if cfg.linearization is Linearization.END:
            x_op, s_op = X[:, 1:], S[:, 1:]
            d_op = D[:, self._end_input]
        elif cfg.linearization is Linearization.MID:
            x_op, s_op = 0.5 * (X[:, 1:] + X[:, :-1]), 0.5 * (S[:, 1:] + S[:, :-1])
            d_op = 0.5 * (D + D[:, self._end_input])
        else:
            x_op, s_op, d_op = X[:, :-1], S[:, :-1], D
        op = OperatingPoint(
            x=x_op.reshape(m * n, 4),
            delta=d_op.reshape(m * n),
            ux=self.speed.ux_des(s_op).reshape(m * n),
            kappa=self._stage_curvature(S).reshape(m * n),
            fx=np.zeros(m * n),
            mu=np.repeat([p.mu for p in plans], n),
        )
        lin = linearize(
            op,
            self.params,
            band_fraction=cfg.band_fraction,
            friction_circle=cfg.friction_circle,
            small_angle_kinematics=cfg.small_angle_kinematics,
        )
        disc = discretize(lin, cfg.horizon)
        half = 0.5 * self.params.width
        s_nodes = S[:, 1:]
        # The QP's stability rows divide by ux (mu g / ux, uy/ux - b r/ux): floored at
        # SLIP_MIN_SPEED so a profile that stops the car stays finite.
        ux_nodes = np.maximum(self.speed.ux_des(s_nodes), SLIP_MIN_SPEED)
        if len(self._edge_groups) == 1:  # every trajectory has the road's edges
            edges = self._edge_groups[0][0]
            e_lo = edges.right_at(s_nodes) + half
            e_hi = edges.left_at(s_nodes) - half
        else:
            e_lo, e_hi = np.empty((m, n)), np.empty((m, n))
            for edges, rows in self._edge_groups:
                e_lo[rows] = edges.right_at(s_nodes[rows]) + half
                e_hi[rows] = edges.left_at(s_nodes[rows]) - half
        def per_trajectory(model):  # (m n, ...) -> (m, n, ...) views
            return type(model)(*(getattr(model, f).reshape((m, n) + getattr(model, f).shape[1:])
                                 for f in model.__dataclass_fields__))

        return StageBatch(
            disc=per_trajectory(disc), lin=per_trajectory(lin), ux=ux_nodes,
            mu=op.mu.reshape(m, n), e_lo=e_lo, e_hi=e_hi,
        )

    def _stage_curvature(self, s: np.ndarray) -> np.ndarray:
        """Mean path curvature over each stage, ``(psi(s[k+1]) - psi(s[k])) / (s[k+1] - s[k])``.

        ``s`` is ``(..., N+1)`` node progress; the result ``(..., N)``.

        A 300 ms stage covers 1.5 m at 5 m/s; where the curvature jumps inside a stage (the
        start of an arc), its value at one point would turn the predicted heading by the wrong
        amount. The mean makes the stage's path heading change exact.
        """
        path = self.road.path
        psi = path.heading(s)
        ds = np.diff(s)
        tiny = np.abs(ds) < 1e-6
        if not tiny.any():  # the usual case: the car moves along every stage
            return np.diff(psi) / ds
        mid = path.curvature(0.5 * (s[..., 1:] + s[..., :-1]))
        return np.where(tiny, mid, np.diff(psi) / np.where(tiny, 1.0, ds))

    def _integrate_progress(self, x: np.ndarray, s_guess: np.ndarray, s0: float) -> np.ndarray:
        """Progress along solved plans (trapezoidal, curvature at the guessed progress).

        ``x`` is ``(..., N+1, 4)``, ``s_guess`` ``(..., N+1)``; returns ``(..., N+1)``.
        """
        ux = self.speed.ux_des(s_guess)
        kappa = self.road.path.curvature(s_guess)
        sdot = progress_rate(x[..., 3], x[..., 2], ux, x[..., 0], kappa)
        ds = 0.5 * (sdot[..., 1:] + sdot[..., :-1]) * self._dt
        s = np.empty(s_guess.shape)
        s[..., 0] = s0 + 0.0
        s[..., 1:] = s0 + np.cumsum(ds, axis=-1)
        return s

    # ------------------------------------------------------------------ step
    def _solve_once(self, plans, state, t, delta_prev):
        timings = {}
        t0 = time.perf_counter()
        stages = self._stage_data(plans)
        t1 = time.perf_counter()
        qp = self.qp.update(_mpc_state(state), delta_prev, stages)
        try:
            if self._backend_ready:
                self._backend.update(qp)
            else:
                self._backend.setup(qp)
                self._backend_ready = True
            t2 = time.perf_counter()
            warm = None
            if getattr(self._backend, "supports_warm_start", False):
                warm = self.qp.warm_vector(plans, qp)
            res = self._backend.solve(warm_start=warm)
        except Exception as exc:  # a backend is a plug-in: its exception is a failed solve
            self._backend_ready = False  # set it up afresh next time
            t2 = time.perf_counter()
            res = SolveResult(SolveStatus.FAILED, None, float("nan"), 0, 0.0, message=f"backend raised: {exc!r}")
        if res.status.ok and (res.z is None or not np.all(np.isfinite(res.z))):
            res = replace(res, status=SolveStatus.NUMERICAL_ERROR, z=None, message="non-finite solution")
        t3 = time.perf_counter()
        timings["model"] = t1 - t0
        timings["assemble"] = t2 - t1
        timings["solve"] = t3 - t2
        return res, timings

    def _plans_from(self, res, plans, state, t) -> tuple[Plan, ...]:
        sol = self.qp.unpack(res.z)  # the QP of the last update, which res solves
        s = self._integrate_progress(sol["x"], _stack([p.s for p in plans]), float(state[0]))
        return tuple(
            Plan.from_solution(sol, j, t0=t, t=self._t_nodes, s=s[j], mu=p.mu) for j, p in enumerate(plans)
        )

    def _far_from_plan(self, state: np.ndarray, t: float) -> bool:
        """True if the measurement jumped away from the nominal plan's prediction for time ``t``."""
        plan = self._plans[0]
        tau = t - plan.t0
        s_pred = float(np.interp(tau, plan.t, plan.s))
        e_pred = float(np.interp(tau, plan.t, plan.x[:, 3]))
        dpsi_pred = float(np.interp(tau, plan.t, plan.x[:, 2]))
        return (
            abs(float(state[0]) - s_pred) > JUMP_S
            or abs(float(state[1]) - e_pred) > JUMP_E
            or abs(float(state[2]) - dpsi_pred) > JUMP_DPSI
        )

    def _limit(self, command: float, delta_prev: float) -> float:
        """Rate-limit about the applied steer, then about the last command, then the steer limit."""
        p = self.params
        step_lim = p.delta_rate_max * self.config.control_period
        command = _clip(float(command), delta_prev - step_lim, delta_prev + step_lim)
        last = self._delta_prev
        if last is not None:  # the command stream itself is rate limited, whatever the actuator did
            command = _clip(command, last - step_lim, last + step_lim)
        return _clip(command, -p.delta_max, p.delta_max)

    def step(self, state: np.ndarray, t: float, delta_applied: float | None = None) -> ControlOutput:
        """One control step.

        Parameters
        ----------
        state : ndarray, shape (6,)
            Measured plant state ``[s, e, dpsi, ux, uy, r]``. Any NaN or inf: the last command is
            held and the status is ``SolveStatus.INVALID_DATA`` (see the module notes).
        t : float
            Time [s].
        delta_applied : float, optional
            The steer angle currently applied (slew reference); defaults to the last command
            (also when it is not finite).

        Raises
        ------
        ValueError
            If ``state`` does not have shape (6,) or ``t`` is not finite (caller errors, not
            measurement faults).
        """
        t_start = time.perf_counter()
        state = np.asarray(state, dtype=float)
        if state.shape != (6,):
            raise ValueError(f"state must have shape (6,), got {state.shape}")
        if not math.isfinite(t):
            raise ValueError(f"t must be a finite time [s], got {t!r}")
        p = self.params
        if delta_applied is None or not math.isfinite(delta_applied):
            delta_applied = self._delta_prev if self._delta_prev is not None else 0.0
        delta_prev = _clip(float(delta_applied), -p.delta_max, p.delta_max)

        if not np.all(np.isfinite(state)):
            return self._hold(delta_prev, t_start)

        reinitialized = False
        old = None
        if self._plans is None:
            plans = self._initial_plans(state, t, delta_prev)
            iterations = self.config.init_iterations
        else:
            old = tuple(self._shift(pl, t, state) for pl in self._plans)
            if self._far_from_plan(state, t):
                self.reinitializations += 1
                reinitialized = True
                plans = self._initial_plans(state, t, delta_prev)
                iterations = self.config.init_iterations
            else:
                plans = old
                iterations = 1

        res = None
        timings = {"model": 0.0, "assemble": 0.0, "solve": 0.0}
        total_iters = 0
        for _ in range(iterations):
            res, tm = self._solve_once(plans, state, t, delta_prev)
            for k in timings:
                timings[k] += tm[k]
            total_iters += res.iterations
            if not res.status.ok:
                break
            plans = self._plans_from(res, plans, state, t)

        if res is not None and res.status.ok:
            self._plans = plans
            self.consecutive_failures = 0
            command = float(plans[0].delta[0])
            fallback = False
        else:
            self.failures += 1
            self.consecutive_failures += 1
            fallback = True
            if old is not None:
                command = float(old[0].delta[0])
                self._plans = old
            else:
                command = delta_prev
            if self.consecutive_failures >= self.config.max_consecutive_failures:
                self.resets += 1
                self.consecutive_failures = 0
                self._restart()
        command = self._limit(command, delta_prev)
        self._delta_prev = command
        step_time = time.perf_counter() - t_start
        return ControlOutput(
            delta=command,
            status=res.status if res is not None else SolveStatus.FAILED,
            plans=self._plans or (),
            fallback=fallback,
            iterations=total_iters,
            solve_time=timings["solve"],
            step_time=step_time,
            timings=timings,
            reinitialized=reinitialized,
        )

    def _hold(self, delta_prev: float, t_start: float) -> ControlOutput:
        """The step on a non-finite measurement: hold the last command, keep the plans."""
        self.invalid_measurements += 1
        last = self._delta_prev if self._delta_prev is not None else delta_prev
        command = float(np.clip(last, -self.params.delta_max, self.params.delta_max))
        self._delta_prev = command
        return ControlOutput(
            delta=command,
            status=SolveStatus.INVALID_DATA,
            plans=self._plans or (),
            fallback=True,
            iterations=0,
            solve_time=0.0,
            step_time=time.perf_counter() - t_start,
            timings={"model": 0.0, "assemble": 0.0, "solve": 0.0},
            invalid_measurement=True,
        )


def _mpc_state(state: np.ndarray) -> np.ndarray:
    """``[uy, r, dpsi, e]`` from the plant state ``[s, e, dpsi, ux, uy, r]``."""
    return np.array([state[4], state[5], state[2], state[1]], dtype=float)


def _clip(value: float, lo: float, hi: float) -> float:
    """``float(np.clip(value, lo, hi))`` for Python floats (``lo <= hi``), without numpy's overhead.

    NaN stays NaN, as with np.clip.
    """
    return min(max(value, lo), hi)


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)``; a view (no copy) for a single array."""
    return arrays[0][None] if len(arrays) == 1 else np.stack(arrays)


def _groups(items: tuple) -> list[tuple[object, np.ndarray]]:
    """``[(item, indices)]`` for the distinct objects of ``items`` (by identity), in order."""
    groups: dict[int, tuple[object, list[int]]] = {}
    for i, item in enumerate(items):
        groups.setdefault(id(item), (item, []))[1].append(i)
    return [(item, np.array(idx)) for item, idx in groups.values()]
