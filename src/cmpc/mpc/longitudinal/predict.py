"""Prediction of the longitudinal MPC: guesses, shifts and the stage data of its QP.

The counterpart of :mod:`cmpc.mpc.prediction` for the state ``[uy, r, dpsi, e, ux, s]``: a plan
carries ``x`` (the four lateral states), ``ux`` and ``s`` at the nodes, ``delta`` and ``fx`` per
stage. :meth:`LongPredictor.stages` linearizes every trajectory in the middle of each stage of its
shifted plan (:func:`cmpc.mpc.longitudinal.model.linearize_long`, one batch), discretizes with a
zero-order hold, and places the edges, the regions and the lead
(:mod:`cmpc.mpc.longitudinal.obstacle_rows`) at the plan's progress.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from cmpc.config.controller import ControllerConfig
from cmpc.mpc.longitudinal.kernels import shift_plan, stage_models
from cmpc.mpc.longitudinal.model import LongOperatingPoint
from cmpc.mpc.longitudinal.obstacle_rows import (
    CarLimits,
    Mode,
    RegionTask,
    choose_mode,
    lead_bound,
    region_row,
    tight_edges,
)
from cmpc.mpc.longitudinal.qp import N_REGION_ROWS, LongStages
from cmpc.mpc.plan import Plan
from cmpc.physics.obstacles import Observation, Region, body_extent
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import GRAVITY, SLIP_MIN_SPEED, VehicleParams

__all__ = ["LongPredictor", "long_state"]


def long_state(state: np.ndarray) -> np.ndarray:
    """The MPC state ``[uy, r, dpsi, e, ux, s]`` of the plant state ``[s, e, dpsi, ux, uy, r]``."""
    return np.array([state[4], state[5], state[2], state[1], state[3], state[0]], dtype=float)


def plan_states(plan: Any) -> np.ndarray:
    """``[uy, r, dpsi, e, ux, s]`` at the nodes of a longitudinal plan, (N+1, 6)."""
    return np.column_stack((plan.x, plan.ux, plan.s))


class LongPredictor:
    """Guesses and stage data of every trajectory of the longitudinal MPC.

    Parameters
    ----------
    config : ControllerConfig
        Horizon, band fraction, trajectories and ``speed_planning``.
    road : Road
        Path and edges the controller knows.
    speed : SpeedProfile
        ``ux_des(s)``, the nominal's speed reference.
    params : VehicleParams

    Attributes
    ----------
    edges : tuple of RoadEdges
        Each trajectory's edges, nominal first.
    node_times : ndarray, shape (N+1,)
        Node times after a step's time [s] (read-only).
    modes : list of list of Mode
        The region modes of the last :meth:`stages` call, per trajectory.
    happened : set of int
        Contingencies whose pop-out has been seen: an observed obstacle overlapped the
        region's s-range. Their region is no longer a contingency (it has happened; the observed
        obstacle binds every trajectory), docs/design.md, "Pass or stop".
    """

    def __init__(self, config: ControllerConfig, road: Road, speed: SpeedProfile, params: VehicleParams):
        self.config, self.road, self.speed, self.params = config, road, speed, params
        self.edges = (road.edges,) + tuple(c.edges or road.edges for c in config.contingencies)
        self.node_times = config.horizon.node_times
        self.node_times.setflags(write=False)
        self._dt = config.horizon.dt
        self.front, self.rear = body_extent(params.a, params.b)
        self.modes: list[list[Mode]] = []
        self.happened: set[int] = set()
        self.profile = None  # a cmpc.mpc.profile.StepProfile receives phase times (None: off)
        self._constants = None  # (friction set, (stage lengths, force limits)) of _stage_constants

    # ------------------------------------------------------------------ guesses
    def initial_guess(self, state: np.ndarray, delta_now: float, fx_now: float):
        """A first guess: straight along the path at the measured speed, the applied inputs held.

        Parameters
        ----------
        state : ndarray, shape (6,)
            Measured plant state ``[s, e, dpsi, ux, uy, r]``.
        delta_now, fx_now : float
            Applied steer [rad] and force [N].

        Returns
        -------
        x, ux, s, delta, fx : ndarray
            Shapes (N+1, 4), (N+1,), (N+1,), (N,), (N,).
        """
        n = self.config.horizon.n
        ux0 = float(state[3])
        s = float(state[0]) + max(ux0, SLIP_MIN_SPEED) * self.node_times
        kappa = self.road.path.curvature(s)
        p = self.params
        v = max(ux0, SLIP_MIN_SPEED)
        delta_ss = np.clip(p.wheelbase * kappa + p.understeer_gradient * v**2 * kappa, -p.delta_max, p.delta_max)
        x = np.zeros((n + 1, 4))
        x[:, 1] = kappa * v
        x[0] = (state[4], state[5], state[2], state[1])
        delta = delta_ss[:-1].copy()
        delta[0] = delta_now
        return x, np.full(n + 1, ux0), s, delta, np.full(n, float(fx_now))

    def shift(self, plan: Any, t: float, state: np.ndarray) -> Any:
        """The plan re-sampled on this step's nodes (interpolated in time; held past its end).

        Node 0 becomes the measured state; the progress is moved to start at the measured one and
        continues at the last planned speed past the plan's end.

        Parameters
        ----------
        plan : Plan
            A longitudinal plan (``ux``, ``fx`` set).
        t : float
            This step's time [s].
        state : ndarray, shape (6,)
            Measured plant state.
        """
        tau = (t - plan.t0) + self.node_times
        x, ux, s, delta, fx = shift_plan(tau, plan.t, plan.x, plan.ux, plan.s, plan.delta, plan.fx, state)
        # replace(plan, ...) without dataclasses.replace's field walk (some 10 us, four a step)
        return Plan(t, self.node_times, x, delta, s, plan.slack_stab, plan.slack_env, plan.slack_steer, plan.mu,
                    ux=ux, fx=fx)

    # ------------------------------------------------------------------ model
    def stage_curvature(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Mean curvature over each stage and its secant slope in ``s``.

        Parameters
        ----------
        s : ndarray, shape (..., N+1)
            Node progress [m].

        Returns
        -------
        (ndarray, ndarray)
            ``(psi(s_(k+1)) - psi(s_k)) / ds`` [1/m] and ``(kappa(s_(k+1)) - kappa(s_k)) / ds``
            [1/m^2], shape (..., N); a stage shorter than 1 micrometre takes the curvature at its
            middle and slope 0.
        """
        path = self.road.path
        ds = np.diff(s)
        tiny = np.abs(ds) < 1e-6
        safe = np.where(tiny, 1.0, ds)
        mean = np.diff(path.heading(s)) / safe
        slope = np.diff(path.curvature(s)) / safe
        if tiny.any():
            mean = np.where(tiny, path.curvature(0.5 * (s[..., 1:] + s[..., :-1])), mean)
            slope = np.where(tiny, 0.0, slope)
        return mean, slope

    def _tasks(self, j: int, t: float, state: np.ndarray, observation: Observation | None) -> list[RegionTask]:
        """The regions trajectory ``j`` keeps clear of: its pop-out region, then observed ones."""
        tasks: list[RegionTask] = []
        if j > 0:
            pop = self.config.contingencies[j - 1].pop_out
            if pop is not None and observation is not None and any(
                    r.s_start <= pop.s_end and r.s_end >= pop.s_start for r in observation.obstacles):
                self.happened.add(j - 1)  # the obstacle it prepared for has stepped out
            if pop is not None and j - 1 not in self.happened:
                region = Region(pop.s_start, pop.s_end, pop.e_min, pop.e_max, speed=pop.speed,
                                from_side=pop.from_side)
                tasks.append(RegionTask(region, pop.t_active, pop.clearance))
        if observation is not None:
            clearance = self.config.speed_planning.obstacle_clearance
            behind = float(state[0]) - self.rear - clearance
            ahead = sorted((r for r in observation.obstacles if r.s_end >= behind), key=lambda r: r.s_start)
            for r in ahead[: N_REGION_ROWS - len(tasks)]:
                tasks.append(RegionTask(r, t, clearance))
        return tasks

    def _stage_constants(self, mus: np.ndarray):
        """Every stage's length and, with the coupling, its force limits (kept for the last
        friction set: an estimated friction changes them every step)."""
        key = (tuple(mus.tolist()), id(self.config))
        got = self._constants[1] if self._constants is not None and self._constants[0] == key else None
        if got is None:
            cfg, sp, p = self.config, self.config.speed_planning, self.params
            n = cfg.horizon.n
            fxs_limits = None
            if sp.friction_coupling:
                # The chord's far end: each trajectory's force limit on either side (the band of
                # each axle's share within its circle, and the force limits),
                # kernels.stage_models_numpy.
                fzf, fzr = p.b / p.wheelbase, p.a / p.wheelbase
                bf = sp.brake_front_fraction
                share = min(fzf / bf if bf > 0 else np.inf, fzr / (1.0 - bf) if bf < 1 else np.inf)
                fxs_limits = (
                    np.repeat(np.maximum(-sp.brake_accel_max / GRAVITY, -cfg.band_fraction * mus * share), n),
                    np.repeat(np.minimum(sp.drive_accel_max / GRAVITY, cfg.band_fraction * mus * fzf), n))
            got = (np.tile(self._dt, mus.size), fxs_limits)
            self._constants = (key, got)
        return got

    def stages(self, plans, t: float, state: np.ndarray, delta0: float | None = None,
               observation: Observation | None = None, have_plans: bool = True,
               fx0: float | None = None) -> LongStages:
        """Linearize, discretize and bound every trajectory about its plan, in one batch.

        Parameters
        ----------
        plans : sequence of Plan
            One guess per trajectory on this step's nodes, nominal first.
        t : float
            This step's time [s].
        state : ndarray, shape (6,)
            Measured plant state.
        delta0 : float, optional
            Stage 0's steer for every trajectory (the shared input's operating point).
        observation : Observation, optional
            Obstacles in the road and the lead vehicle.
        have_plans : bool
            False on a fresh guess: the region modes come from the stopping-distance test.
        fx0 : float, optional
            Stage 0's force [N] for every trajectory (the shared input's operating point).

        Returns
        -------
        LongStages
        """
        cfg, sp, p = self.config, self.config.speed_planning, self.params
        n, m = cfg.horizon.n, len(plans)
        X = np.empty((m, n + 1, 6))  # (M, N+1, 6): plan_states of each plan
        D, F = np.empty((m, n)), np.empty((m, n))
        for j, pl in enumerate(plans):
            X[j, :, :4], X[j, :, 4], X[j, :, 5] = pl.x, pl.ux, pl.s
            D[j], F[j] = pl.delta, pl.fx
        if delta0 is not None:
            D[:, 0] = delta0
        if fx0 is not None:
            F[:, 0] = fx0
        S = X[..., 5]
        mus = np.array([pl.mu for pl in plans], dtype=float)
        kappa, kslope = self.stage_curvature(S)
        x_op = 0.5 * (X[:, 1:] + X[:, :-1])
        op = LongOperatingPoint(
            x=x_op.reshape(m * n, 6), delta=D.reshape(m * n), fx=F.reshape(m * n),
            kappa=kappa.reshape(m * n), kappa_slope=kslope.reshape(m * n), mu=np.repeat(mus, n),
        )
        dt, fxs_limits = self._stage_constants(mus)
        fxs_bar = F / (p.mass * GRAVITY) if fxs_limits is not None else None
        lin, disc, band_slope = stage_models(op, p, brake_front_fraction=sp.brake_front_fraction,
                                             band_fraction=cfg.band_fraction, dt=dt, fxs_limits=fxs_limits,
                                             batch=(m, n))
        # Edges: the tightest over each node's window [s_(k-1), s_(k+1)] of the plan.
        s_next = np.concatenate((S[:, 2:], 2.0 * S[:, -1:] - S[:, -2:-1]), axis=1)
        half = 0.5 * p.width
        e_lo, e_hi = np.empty((m, n)), np.empty((m, n))
        for j in range(m):
            right, left = tight_edges(self.edges[j], S[j, 1:], S[j, :-1], s_next[j])
            e_lo[j], e_hi[j] = right + half, left - half
        # Regions and the lead.
        lead = np.full((m, n), np.inf)
        reg_e, reg_s = np.zeros((m, n, N_REGION_ROWS)), np.zeros((m, n, N_REGION_ROWS))
        reg_b = np.full((m, n, N_REGION_ROWS), np.inf)
        self.modes = []
        # The modes: what the car can still meet from the measured state, then where the nominal's
        # previous plan goes (obstacle_rows.choose_mode); without plans, the first of the feasible.
        s_nom, e_nom = (S[0], X[0, :, 3]) if have_plans else (None, None)
        for j in range(m):
            modes = []
            car = CarLimits(front=self.front, rear=self.rear, width=p.width,
                            decel=min(sp.brake_accel_max, cfg.band_fraction * mus[j] * GRAVITY),
                            jerk=sp.jerk_max, lateral_accel=cfg.band_fraction * mus[j] * GRAVITY,
                            decel_now=0.0 if fx0 is None else -float(fx0) / p.mass)
            for i, task in enumerate(self._tasks(j, t, state, observation)):
                mode = choose_mode(task, t, self.node_times, float(state[0]), float(state[1]), float(state[3]),
                                   s_nom, e_nom, car=car, edges=self.edges[j])
                reg_e[j, :, i], reg_s[j, :, i], reg_b[j, :, i] = region_row(
                    task, mode, t, self.node_times, S[j], X[j, :, 3], front=self.front, rear=self.rear,
                    width=p.width)
                modes.append(mode)
            self.modes.append(modes)
            if observation is not None and observation.lead is not None:
                kind = None if j == 0 else cfg.contingencies[j - 1].lead_brakes
                gap = sp.obstacle_clearance if kind is None else kind.gap
                lead[j] = lead_bound(observation.lead, self.node_times, gap=gap, front=self.front,
                                     decel=None if kind is None else kind.decel)
        return LongStages(
            disc=disc, lin=lin, ux_bar=X[:, 1:, 4], mu=mus, e_lo=e_lo, e_hi=e_hi,
            ux_ref=self.speed.ux_des(S[0, 1:]), lead=lead, region_e=reg_e, region_s=reg_s, region_b=reg_b,
            band_slope=band_slope, fxs_bar=fxs_bar,
        )
