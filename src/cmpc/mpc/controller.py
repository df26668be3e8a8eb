"""Receding-horizon CMPC/DMPC controller: one measured state in, one steer command out.

Each step is the receding-horizon loop (the paper's Sec. III, eqs. (4a)-(5f); docs/design.md,
"Prediction model"):

1. **Shift.** The previous plan of every trajectory is shifted to this step's time (interpolated
   in time, not by index), or a fresh guess is made on the first step, after a restart and after a
   measurement jump (:class:`cmpc.mpc.prediction.Predictor`).
2. **Predict.** Every trajectory is linearized and discretized about its guess, by default in
   the middle of each stage (mean of its two nodes, mean of its start and end input), all stages
   of all trajectories in one batch (:meth:`cmpc.mpc.prediction.Predictor.stages`). Stage 0's
   steer, one variable for all trajectories, is linearized at the mean of the last two commands
   by default (``ControllerConfig.stage0_steer``; docs/design.md, "Steering smoothness").
3. **Solve.** The contingency QP (:mod:`cmpc.mpc.qp`) takes the new numbers and the backend
   solves it; ``delta^0`` is shared by all trajectories: it is the command. The plans' steer is
   the reference of the proximal term of the contingencies (``Weights.r_prox_contingency``) and
   of DMPC's nominal (``Weights.r_prox_dmpc``). The first step
   repeats predict and solve ``init_iterations`` times, about each new solution. With
   ``ControllerConfig.sqp_iterations > 1`` every other step does too, up to that many times,
   until the plans stop changing or the step's time budget is spent (docs/design.md,
   "Sequential linearization"); the command is the last successful QP's ``delta^0``.
4. **Fall back.** A failed solve never applies garbage: the controller falls back to the previous
   plan's input at this time (rate limited), counts the failure, and after
   ``max_consecutive_failures`` in a row drops its plans and starts again from a fresh guess.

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
from dataclasses import replace

import numpy as np

from cmpc.config.controller import ControllerConfig, Stage0Steer
from cmpc.mpc.output import ControlOutput
from cmpc.mpc.plan import Plan
from cmpc.mpc.plan import plan_change as _plan_change
from cmpc.mpc.prediction import Predictor
from cmpc.mpc.prediction import mpc_state as _mpc_state
from cmpc.mpc.profile import StepProfile
from cmpc.mpc.qp import ContingencyQP, Role
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import VehicleParams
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
        injection: :class:`cmpc.sim.solver_faults.FaultyBackend`).

    Attributes
    ----------
    predictor : Predictor
        Builds the guesses and the stage data of the QP (:mod:`cmpc.mpc.prediction`).
    qp : ContingencyQP
        The contingency QP, updated with new numbers each solve.
    mus, edges : tuple
        Friction and road edges of each trajectory, nominal first.
    failures, resets, invalid_measurements, reinitializations : int
        Failed solves, restarts after ``max_consecutive_failures``, steps held on a non-finite
        measurement, plan re-initializations after a measurement jump (since construction).
    failed_passes : int
        Sequential-linearization passes after the first of a step whose solve failed (the step
        kept the pass before; since construction).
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
        config = config.with_preview_along(speed, road.path.length)  # the horizon rule at the top speed
        self.config = config
        self.backend_wrapper = backend_wrapper
        self.road = road
        self.speed = speed
        self.params = params
        roles = (Role.NOMINAL,) + (Role.CONTINGENCY,) * len(config.contingencies)
        self.qp = ContingencyQP(config.horizon, roles, config.weights, params, config.control_period,
                                trajectory_weights=config.trajectory_weights)
        self.predictor = Predictor(config, road, speed, params, end_input=self.qp.end_input)
        self.mus = self.predictor.mus
        self.edges = self.predictor.edges
        self._t_nodes = self.predictor.node_times  # read-only, shared by every plan
        self.failures = 0
        self.consecutive_failures = 0
        self.resets = 0
        self.invalid_measurements = 0
        self.reinitializations = 0
        self.failed_passes = 0
        self.profile: StepProfile | None = None  # per-phase step times (enable_profile)
        self.reset()

    def enable_profile(self, profile: "StepProfile | None" = None) -> StepProfile:
        """Record every step's phase times (``cmpc bench --profile``) from now on.

        Parameters
        ----------
        profile : StepProfile, optional
            Where to record; a new one by default.

        Returns
        -------
        StepProfile
            The profile being recorded (:meth:`disable_profile` stops it).
        """
        self.profile = StepProfile() if profile is None else profile
        self.predictor.profile = self.profile
        return self.profile

    def disable_profile(self) -> None:
        """Stop recording phase times."""
        self.profile = None
        self.predictor.profile = None

    # ------------------------------------------------------------------ state
    def reset(self) -> None:
        """Forget the plans, the last command and the backend; the next step starts afresh."""
        self._plans: tuple[Plan, ...] | None = None
        self._plans_before: tuple[Plan, ...] | None = None  # the plans of the step before
        self._backend = self._make_backend()
        self._backend_ready = False
        self._delta_prev: float | None = None
        self._delta_prev2: float | None = None  # the command before the last one

    def _restart(self) -> None:
        """Reset after repeated failures, keeping the last command (the rate limit's reference)."""
        last = self._delta_prev
        self.reset()
        self._delta_prev = last

    def _make_backend(self) -> QPBackend:
        """A fresh backend of the configured kind, wrapped if a wrapper is installed."""
        backend = make_backend(self.config.backend, settings=self.config.backend_settings)
        return backend if self.backend_wrapper is None else self.backend_wrapper(backend)

    def set_backend_wrapper(self, wrapper: Callable[[QPBackend], QPBackend] | None) -> None:
        """Install (or remove, with None) a backend wrapper; takes a new backend, keeps the plans."""
        self.backend_wrapper = wrapper
        self._backend = self._make_backend()
        self._backend_ready = False

    def set_nominal_mu(self, mu: float) -> None:
        """Model ``mu`` in the nominal trajectory from the next step on (online friction estimate).

        Parameters
        ----------
        mu : float
            Friction [-], in (0, 2]; the contingencies keep theirs.
        """
        mu = float(mu)
        if not (math.isfinite(mu) and 0.0 < mu <= 2.0):
            raise ValueError(f"set_nominal_mu: mu must be in (0, 2], got {mu!r}")
        if mu == self.mus[0]:
            return
        self.mus = (mu,) + tuple(self.mus[1:])
        if self._plans is not None:
            self._plans = (replace(self._plans[0], mu=mu),) + tuple(self._plans[1:])

    @property
    def plans(self) -> tuple[Plan, ...] | None:
        """The plans of the last successful solve (nominal first), or None before one."""
        return self._plans

    @property
    def n_trajectories(self) -> int:
        """Number of trajectories (1 + number of contingencies)."""
        return len(self.mus)

    # ------------------------------------------------------------------ shift
    def _initial_plans(self, state: np.ndarray, t: float, delta_now: float) -> tuple[Plan, ...]:
        """One fresh guess (steady-state cornering along the path) for every trajectory."""
        x, delta, s = self.predictor.initial_guess(state, delta_now)
        n = self.config.horizon.n
        return tuple(
            Plan(t, self._t_nodes, x, delta, s, np.zeros(n), np.zeros(n), np.zeros(n), mu)
            for mu in self.mus
        )

    def _guess(self, state: np.ndarray, t: float, delta_prev: float):
        """Shift: the plans to linearize about, and how many solves to run from them.

        Returns ``(shifted, plans, iterations, reinitialized)``: ``shifted`` is the previous
        plans shifted to ``t`` (None before a first solve), the fall-back of a failed step.
        ``plans`` is ``shifted``, or a fresh guess (solved ``init_iterations`` times) on the first
        step and after a measurement jump.
        """
        if self._plans is None:
            return None, self._initial_plans(state, t, delta_prev), self.config.init_iterations, False
        # All plans in one pass (Predictor.shift_arrays); the same numbers as shifting each.
        pr = self.predictor
        x, delta, s = pr.shift_arrays(self._plans, t, state)
        shifted = pr.on_nodes(self._plans, t, x, delta, s)
        if self._far_from_plan(state, t):
            self.reinitializations += 1
            self._plans = None  # nothing from before the jump is averaged in
            return shifted, self._initial_plans(state, t, delta_prev), self.config.init_iterations, True
        if self.config.average_linearization and self._plans_before is not None:
            # mean_plan of each shifted plan and the one before it, on the batch's arrays (the plans
            # before are only averaged in: no Plan of them is made)
            xb, db, sb = pr.shift_arrays(self._plans_before, t, state)
            return shifted, pr.on_nodes(shifted, t, 0.5 * (x + xb), 0.5 * (delta + db), 0.5 * (s + sb)), 1, False
        return shifted, shifted, 1, False

    # ------------------------------------------------------------------ predict and solve
    def _solve_once(self, plans, state, t, delta_prev, anchor=None):
        """Predict about ``plans``, solve once: ``(result, timings)``; never raises. The proximal
        term's reference is ``anchor``'s steer (default ``plans``', the linearization's)."""
        timings = {}
        t0 = time.perf_counter()
        try:
            stages = self.predictor.stages(plans, self._stage0_steer(delta_prev))
            t1 = time.perf_counter()
            prox_ref = np.array([p.delta for p in (plans if anchor is None else anchor)], dtype=float)  # np.stack, faster
            last_move = None
            if self._delta_prev is not None and self._delta_prev2 is not None:
                last_move = self._delta_prev - self._delta_prev2
            qp = self.qp.update(_mpc_state(state), delta_prev, stages, prox_ref, last_move)
        except (ValueError, ArithmeticError) as exc:
            # A finite measurement far outside anything physical (1e300 m/s) overflows the model:
            # the step's QP cannot be built, which is a failed solve (the caller falls back).
            t1 = t2 = time.perf_counter()
            res = SolveResult(SolveStatus.NUMERICAL_ERROR, None, float("nan"), 0, 0.0,
                              message=f"the model at this state could not be built: {exc}")
            return res, {"model": t1 - t0, "assemble": 0.0, "solve": 0.0}
        res, t2 = self._backend_solve(qp, lambda: self.qp.warm_vector(plans, qp))
        t3 = time.perf_counter()
        if self.profile is not None:
            self.profile.add("assemble", t2 - t1)
            self.profile.add("solve", t3 - t2)
        timings["model"] = t1 - t0
        timings["assemble"] = t2 - t1
        timings["solve"] = t3 - t2
        return res, timings

    def _backend_solve(self, qp, warm_start: Callable[[], np.ndarray] | None = None) -> tuple[SolveResult, float]:
        """Hand ``qp`` to the backend (set up on first use) and solve it; never raises.

        Parameters
        ----------
        qp : QPData
            The update's QP.
        warm_start : callable, optional
            Gives the primal start, called only for a backend that takes one.

        Returns
        -------
        (SolveResult, float)
            The result (``FAILED`` if the backend raised, ``NUMERICAL_ERROR`` on a non-finite
            solution) and the ``perf_counter`` time at which the backend had the numbers.
        """
        try:
            if self._backend_ready:
                self._backend.update(qp)
            else:
                self._backend.setup(qp)
                self._backend_ready = True
            t_ready = time.perf_counter()
            warm = None
            if warm_start is not None and getattr(self._backend, "supports_warm_start", False):
                warm = warm_start()
            res = self._backend.solve(warm_start=warm)
        except Exception as exc:  # a backend is a plug-in: its exception is a failed solve
            self._backend_ready = False  # set it up afresh next time
            t_ready = time.perf_counter()
            res = SolveResult(SolveStatus.FAILED, None, float("nan"), 0, 0.0, message=f"backend raised: {exc!r}")
        if res.status.ok and (res.z is None or not np.isfinite(res.z).all()):
            res = replace(res, status=SolveStatus.NUMERICAL_ERROR, z=None, message="non-finite solution")
        return res, t_ready

    def _stage0_steer(self, delta_prev: float) -> float | None:
        """The steer of the stage-0 operating point (``ControllerConfig.stage0_steer``)."""
        choice = self.config.stage0_steer
        if choice is Stage0Steer.PLAN:
            return None
        if choice is Stage0Steer.LAST_TWO and self._delta_prev is not None and self._delta_prev2 is not None:
            return 0.5 * (self._delta_prev + self._delta_prev2)
        return delta_prev

    def _plans_from(self, res, plans, state, t) -> tuple[Plan, ...]:
        """The new plans of a solved QP, with their progress integrated along the path."""
        sol = self.qp.unpack(res.z)  # the QP of the last update, which res solves
        s = self.predictor.integrate_progress(sol["x"], [p.s for p in plans], float(state[0]))
        return tuple(
            Plan.from_solution(sol, j, t0=t, t=self._t_nodes, s=s[j], mu=p.mu) for j, p in enumerate(plans)
        )

    def _solve(self, plans, state, t, delta_prev, iterations, t_start=None):
        """Predict and solve up to ``iterations`` times, each about the last solution.

        With ``t_start`` None (the first step, a re-initialization) every pass runs, and a
        failed solve ends the loop with its result. With the step's start time
        (``ControllerConfig.sqp_iterations``), the loop also ends once a pass has changed every
        plan's steer by at most ``sqp_tolerance_deg`` and its lateral position by at most
        ``sqp_tolerance_m``, or once another pass as long as the last one would end later than
        ``sqp_budget`` after ``t_start``; a failed pass after a successful one ends it with the
        successful pass's result and plans (counted in ``failed_passes``). Its passes keep the
        proximal term's reference at the first pass's point, so that the term stays a trust
        region about the step's start instead of vanishing as the passes converge.

        Returns ``(result, plans, timings, iterations, passes)``: the result that stands (None
        if none ran), the plans of the last successful solve (the guesses if none succeeded),
        the summed phase timings and backend iterations, and the number of solves run.
        """
        res = ok = None
        timings = {"model": 0.0, "assemble": 0.0, "solve": 0.0}
        total_iters = passes = 0
        cfg, anchor = self.config, (None if t_start is None else plans)
        for _ in range(iterations):
            t_pass = time.perf_counter()
            res, tm = self._solve_once(plans, state, t, delta_prev, anchor)
            passes += 1
            for k in timings:
                timings[k] += tm[k]
            total_iters += res.iterations
            if not res.status.ok:
                if ok is not None:
                    self.failed_passes += 1
                    res = ok
                break
            t0 = time.perf_counter()
            new = self._plans_from(res, plans, state, t)
            if self.profile is not None:
                self.profile.add("unpack", time.perf_counter() - t0)
            plans, old = new, plans
            if t_start is None:
                continue
            ok = res
            d_steer, d_e = _plan_change(new, old)
            now = time.perf_counter()
            if (d_steer <= math.radians(cfg.sqp_tolerance_deg) and d_e <= cfg.sqp_tolerance_m) \
                    or now - t_start + (now - t_pass) > cfg.sqp_budget:
                break
        return res, plans, timings, total_iters, passes

    # ------------------------------------------------------------------ accept or fall back
    def _accept(self, plans: tuple[Plan, ...]) -> float:
        """Keep the new plans; their shared first steer is the command."""
        self._plans_before = self._plans
        self._plans = plans
        self.consecutive_failures = 0
        return float(plans[0].delta[0])

    def _fall_back(self, shifted: tuple[Plan, ...] | None, delta_prev: float) -> float:
        """A failed step: the shifted plans' input at this time (or the applied steer); restart
        after ``max_consecutive_failures`` failures in a row."""
        self.failures += 1
        self.consecutive_failures += 1
        if shifted is not None:
            command = float(shifted[0].delta[0])
            self._plans_before = None
            self._plans = shifted
        else:
            command = delta_prev
        if self.consecutive_failures >= self.config.max_consecutive_failures:
            self.resets += 1
            self.consecutive_failures = 0
            self._restart()
        return command

    # ------------------------------------------------------------------ hardening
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
        """Keep the command in the steer window of the applied steer, then of the last command."""
        period = self.config.control_period
        command = _clip(float(command), *self.params.steer_window(delta_prev, period))
        last = self._delta_prev
        if last is not None:  # the command stream itself is rate limited, whatever the actuator did
            command = _clip(command, *self.params.steer_window(last, period))
        return command

    # ------------------------------------------------------------------ step
    def step(
        self, state: np.ndarray, t: float, delta_applied: float | None = None, *,
        fx_applied: float | None = None, observation: object = None,
    ) -> ControlOutput:
        """One control step: shift, predict, solve, fall back (see the module notes).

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
        fx_applied, observation : optional
            Ignored: this controller steers only (the speed law drives, and it sees no road
            users). Accepted so that a loop calls every controller alike
            (:class:`cmpc.mpc.longitudinal.controller.LongitudinalController` uses them).

        Raises
        ------
        ValueError
            If ``state`` does not have shape (6,) or ``t`` is not finite (caller errors, not
            measurement faults).

        Returns
        -------
        ControlOutput
            The rate-limited command and what the step did.
        """
        t_start = time.perf_counter()
        cpu_start = time.thread_time() if self.profile is not None else 0.0
        state = np.asarray(state, dtype=float)
        if state.shape != (6,):
            raise ValueError(f"state must have shape (6,), got {state.shape}")
        if not math.isfinite(t):
            raise ValueError(f"t must be a finite time [s], got {t!r}")
        p = self.params
        if delta_applied is None or not math.isfinite(delta_applied):
            delta_applied = self._delta_prev if self._delta_prev is not None else 0.0
        delta_prev = _clip(float(delta_applied), -p.delta_max, p.delta_max)

        if not np.isfinite(state).all():
            return self._hold(delta_prev, t_start)

        # Shift the plans to this time (or guess afresh), predict and solve, or fall back.
        shifted, plans, iterations, reinitialized = self._guess(state, t, delta_prev)
        if self.profile is not None:
            self.profile.add("shift", time.perf_counter() - t_start)
        if iterations == 1 and self.config.sqp_iterations > 1:  # sequential linearization
            res, plans, timings, total_iters, passes = self._solve(
                plans, state, t, delta_prev, self.config.sqp_iterations, t_start)
        else:
            res, plans, timings, total_iters, passes = self._solve(plans, state, t, delta_prev, iterations)
        if res is not None and res.status.ok:
            command, fallback = self._accept(plans), False
        else:
            command, fallback = self._fall_back(shifted, delta_prev), True
        command = self._limit(command, delta_prev)
        self._delta_prev2 = self._delta_prev
        self._delta_prev = command
        # The CPU clock is read inside the wall interval at both ends, so that a step's CPU time
        # never exceeds its wall time by the clocks' own cost.
        cpu_time = time.thread_time() - cpu_start if self.profile is not None else 0.0
        step_time = time.perf_counter() - t_start
        if self.profile is not None:
            self.profile.end_step(step_time, cpu_time)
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
            passes=passes,
        )

    def _hold(self, delta_prev: float, t_start: float) -> ControlOutput:
        """The step on a non-finite measurement: hold the last command, keep the plans."""
        self.invalid_measurements += 1
        last = self._delta_prev if self._delta_prev is not None else delta_prev
        command = float(np.clip(last, -self.params.delta_max, self.params.delta_max))
        self._delta_prev2 = self._delta_prev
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
            passes=0,
        )


def _clip(value: float, lo: float, hi: float) -> float:
    """``float(np.clip(value, lo, hi))`` for Python floats (``lo <= hi``), without numpy's overhead.

    NaN stays NaN, as with np.clip.
    """
    return min(max(value, lo), hi)
