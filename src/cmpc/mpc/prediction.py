"""Prediction: the LTV model of every trajectory about its guessed plan, in one batch.

One control step of :class:`cmpc.mpc.controller.CMPCController` asks three things of a
:class:`Predictor`:

1. **A guess on this step's nodes.** Either the previous plan shifted in time
   (:meth:`Predictor.shift`: interpolated at the elapsed time, not moved by an index; see
   docs/design.md, "Shift in time, not by index"), or, on the first step and after a restart,
   steady-state cornering along the path (:meth:`Predictor.initial_guess`).
2. **The stage data of the QP** about those guesses (:meth:`Predictor.stages`): per trajectory
   and stage the operating point (the middle of the stage by default; docs/design.md,
   "Linearization point: the middle of the stage"), the mean path curvature over the stage, the
   linearized and discretized model (:func:`cmpc.mpc.ltv.linearize`,
   :func:`cmpc.mpc.ltv.discretize`, all stages of all trajectories at once), the speed the
   stability envelope divides by, and the lateral bounds from each trajectory's road edges at its
   predicted progress. The result is a :class:`cmpc.mpc.qp.StageBatch`.
3. **Progress along a solved plan** (:meth:`Predictor.integrate_progress`), which places the
   next step's linearization along the path.

Plans are any frozen dataclass with the fields of :class:`cmpc.mpc.controller.Plan` (``t0, t, x,
delta, s, mu`` and the slacks); the predictor reads them and :meth:`Predictor.shift` returns a
copy of the same type. Arrays are ``(trajectory, node or stage, ...)``; the MPC state is
``x = [uy, r, dpsi, e]``, the plant state ``[s, e, dpsi, ux, uy, r]``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import numpy as np

from cmpc.config.controller import ControllerConfig, Linearization
from cmpc.mpc import ckernels as _ck
from cmpc.mpc.ltv import OperatingPoint, discretize, linearize
from cmpc.mpc.plan import Plan
from cmpc.mpc.qp import StageBatch
from cmpc.physics.road import Road, RoadEdges
from cmpc.physics.speed import SpeedProfile
from cmpc.physics.vehicle import SLIP_MIN_SPEED, VehicleParams, progress_rate

__all__ = ["Predictor", "mpc_state"]


def mpc_state(state: np.ndarray) -> np.ndarray:
    """The MPC state ``[uy, r, dpsi, e]`` of the plant state ``[s, e, dpsi, ux, uy, r]``."""
    return np.array([state[4], state[5], state[2], state[1]], dtype=float)


class Predictor:
    """The prediction model of every trajectory of a contingency MPC, about its guessed plan.

    Trajectory 0 is the nominal one, with ``config.nominal_mu`` and the road's edges; trajectory
    ``j >= 1`` is contingency ``j - 1``, with its friction and its own edges if it has them.

    Parameters
    ----------
    config : ControllerConfig
        Horizon, linearization point, tire band, friction-circle and kinematics options, and the
        trajectories (nominal friction and contingencies).
    road : Road
        Path (curvature and heading) and edges the controller knows.
    speed : SpeedProfile
        The a-priori speed profile ``ux_des(s)`` along the horizon.
    params : VehicleParams
    end_input : ndarray of int, shape (N,)
        For each stage, the index of the steer node at its end, as the QP defines its inputs
        (``k + 1`` on a first-order-hold stage, ``k`` on a zero-order-hold stage).

    Attributes
    ----------
    mus : tuple of float
        Friction each trajectory assumes, nominal first.
    edges : tuple of RoadEdges
        Road edges each trajectory keeps to, nominal first.
    node_times : ndarray, shape (N+1,)
        Node times of the horizon after the step's time [s] (read-only; shared by every plan).
    """

    def __init__(
        self,
        config: ControllerConfig,
        road: Road,
        speed: SpeedProfile,
        params: VehicleParams,
        *,
        end_input: np.ndarray,
    ):
        n = config.horizon.n
        end_input = np.asarray(end_input)
        if end_input.shape != (n,) or end_input.dtype.kind not in "iu":
            raise ValueError(
                f"Predictor: end_input must be an integer array of shape ({n},), got "
                f"{end_input.dtype} {end_input.shape}"
            )
        self.config = config
        self.road = road
        self.speed = speed
        self.params = params
        self.mus: tuple[float, ...] = (config.nominal_mu,) + tuple(c.mu for c in config.contingencies)
        self.edges: tuple[RoadEdges, ...] = (road.edges,) + tuple(
            c.edges or road.edges for c in config.contingencies
        )
        self.node_times = config.horizon.node_times
        self.node_times.setflags(write=False)
        self._dt = config.horizon.dt  # stage lengths [s], (N,)
        self._end_input = end_input
        # Trajectories that share an edges object get their bounds in one evaluation.
        self._edge_groups = _groups(self.edges)
        self.profile = None  # a cmpc.mpc.profile.StepProfile receives the phase times (None: off)
        self._cache: dict = {}  # arrays that depend on the frictions or sizes only (_zeros, _stage_mu)

    @property
    def n_trajectories(self) -> int:
        """Number of trajectories (1 + number of contingencies)."""
        return len(self.mus)

    # ------------------------------------------------------------------ guesses
    def initial_guess(self, state: np.ndarray, delta_now: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Steady-state cornering along the path at the target speed: a first operating point.

        The car is assumed on the path (``e = 0``) at the profile's speed, with the states and
        steer of the linear bicycle model in steady cornering at each node's curvature; node 0
        is the measured state and steer node 0 the applied steer. Every trajectory starts from
        this one guess.

        Parameters
        ----------
        state : ndarray, shape (6,)
            Measured plant state ``[s, e, dpsi, ux, uy, r]`` (finite).
        delta_now : float
            Applied steer [rad]: the guess' first steer node.

        Returns
        -------
        x : ndarray, shape (N+1, 4)
            MPC states at the nodes.
        delta : ndarray, shape (N,)
            Steer node values [rad].
        s : ndarray, shape (N+1,)
            Progress at the nodes [m], at the measured speed (floored at ``SLIP_MIN_SPEED``).
        """
        s0 = float(state[0])
        ux = max(float(state[3]), SLIP_MIN_SPEED)  # standstill: progress guess at the floor speed
        s = s0 + ux * self.node_times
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
        x[0] = mpc_state(state)
        delta = delta_ss[:-1].copy()
        delta[0] = delta_now
        return x, delta, s

    def shift(self, plan: Any, t: float, state: np.ndarray) -> Any:
        """The plan re-sampled on the horizon's nodes starting at ``t``.

        States, steer and progress are interpolated in time at ``t - plan.t0`` plus the node
        times; past the plan's end the states and steer are held and the progress continues at
        the profile's speed. Node 0 becomes the measured state, and the progress is moved so that
        it starts at the measured progress. Slacks and friction are kept.

        Parameters
        ----------
        plan : Plan
            A plan made at ``plan.t0`` (see the module notes for what a plan is).
        t : float
            The time of this step [s].
        state : ndarray, shape (6,)
            Measured plant state ``[s, e, dpsi, ux, uy, r]`` (finite).

        Returns
        -------
        Plan
            A copy of ``plan`` (same type) with ``t0 = t`` and the shifted ``x``, ``delta``, ``s``.
        """
        return self.on_nodes((plan,), t, *self.shift_arrays((plan,), t, state))[0]

    def shift_arrays(
        self, plans: Sequence[Any], t: float, state: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`shift` of several plans at once, as arrays over the plans.

        The controller shifts every plan of the last step (and, for the averaged
        linearization, of the step before) each step; plans made at the same time on the same
        node times (all plans of one solve) share the interpolation times, the tail's nodes and
        every array operation, so one pass does them all, with the same arithmetic per entry
        as :meth:`shift` of each.

        Parameters
        ----------
        plans : sequence of Plan
            At least one.
        t, state
            As in :meth:`shift`.

        Returns
        -------
        x : ndarray, shape (P, N+1, 4)
        delta : ndarray, shape (P, N)
        s : ndarray, shape (P, N+1)
            The shifted states, steer and progress of each plan, in the order given
            (:meth:`on_nodes` makes plans of them).
        """
        n_nodes = self.node_times.size
        m = len(plans)
        x, delta, s = np.empty((m, n_nodes, 4)), np.empty((m, n_nodes - 1)), np.empty((m, n_nodes))
        first = plans[0]
        if not all(p.t0 == first.t0 and p.t is first.t for p in plans):  # made at different times
            for j, plan in enumerate(plans):
                x[j : j + 1], delta[j : j + 1], s[j : j + 1] = self.shift_arrays((plan,), t, state)
            return x, delta, s
        tau = (t - first.t0) + self.node_times
        _interp_plans(tau, plans, x, delta, s)
        x[:, 0] = mpc_state(state)
        t_end = first.t[-1]
        if tau[-1] > t_end:  # the node times increase: the nodes past the plans' end are a tail
            k = int(np.searchsorted(tau, t_end, side="right"))
            s_end = np.array([p.s[-1] for p in plans], dtype=float)
            ux_end = self.speed.ux_des(s_end)  # entry by entry, as for each plan alone
            s[:, k:] = s_end[:, None] + (tau[k:] - t_end) * ux_end[:, None]
        s += float(state[0]) - s[:, :1]  # anchor at the measured progress
        return x, delta, s

    def on_nodes(self, plans: Sequence[Any], t: float, x: np.ndarray, delta: np.ndarray, s: np.ndarray) -> tuple:
        """Copies of ``plans`` made at ``t`` on the horizon's nodes, with row ``j`` of ``x``,
        ``delta``, ``s`` (as :meth:`shift_arrays` gives them) for plan ``j``; the rest is kept.

        Parameters
        ----------
        plans : sequence of Plan
            The plans the rows belong to (slacks, friction and the rest are taken from them).
        t : float
            The time of this step [s], the copies' ``t0``.
        x : ndarray, shape (P, N+1, 4)
        delta : ndarray, shape (P, N)
        s : ndarray, shape (P, N+1)
            States, steer and progress on this step's nodes, one row per plan.

        Returns
        -------
        tuple of Plan
            Views of the arrays' rows, one plan of the same type per plan given.
        """
        nodes = self.node_times
        out = []
        for j, p in enumerate(plans):
            if type(p) is Plan:  # the usual type: its constructor, without replace's walk over the fields
                out.append(Plan(t, nodes, x[j], delta[j], s[j], p.slack_stab, p.slack_env, p.slack_steer, p.mu,
                                p.ux, p.fx))
            else:
                out.append(replace(p, t0=t, t=nodes, x=x[j], delta=delta[j], s=s[j]))
        return tuple(out)

    # ------------------------------------------------------------------ model
    def stages(self, plans: Sequence[Any], delta0: float | None = None) -> StageBatch:
        """Linearize and discretize every trajectory's stages about its plan, in one batch.

        Parameters
        ----------
        plans : sequence of Plan
            One guess per trajectory, nominal first (``len(plans) == n_trajectories``), on this
            step's nodes (``x (N+1, 4)``, ``delta (N,)``, ``s (N+1,)``, ``mu``).
        delta0 : float, optional
            The steer of every trajectory's stage-0 operating point in place of each plan's
            own ``delta[0]`` (``delta^0`` is one variable; the controller chooses it by
            ``ControllerConfig.stage0_steer``, see docs/design.md, "Steering smoothness").
            None: each plan's own.

        Returns
        -------
        StageBatch
            Per trajectory and stage: the continuous and discrete models, the speed at the end
            node (floored at ``SLIP_MIN_SPEED``: the stability rows divide by it), the friction,
            and the bounds on ``e`` at the end node (the trajectory's edges at its predicted
            progress, minus half the vehicle width).
        """
        prof = self.profile
        if prof is not None:
            t_start = time.perf_counter()
        cfg = self.config
        n = cfg.horizon.n
        m = len(plans)
        if m != self.n_trajectories:
            raise ValueError(f"Predictor.stages: {self.n_trajectories} trajectories, got {m} plans")
        # All trajectories at once: (trajectory, node, ...) arrays.
        X = _stack([p.x for p in plans])
        S = _stack([p.s for p in plans])
        D = _stack([p.delta for p in plans])
        if delta0 is not None:
            D = D.copy()  # a single plan's stack is a view of its array
            D[:, 0] = delta0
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
            kappa=self.stage_curvature(S).reshape(m * n),
            fx=self._zeros(m * n),
            mu=self._stage_mu(tuple(p.mu for p in plans)),
        )
        lin = linearize(
            op,
            self.params,
            band_fraction=cfg.band_fraction,
            friction_circle=cfg.friction_circle,
            small_angle_kinematics=cfg.small_angle_kinematics,
        )
        if prof is not None:
            t_lin = time.perf_counter()
            prof.add("linearize", t_lin - t_start)
        disc = discretize(lin, cfg.horizon)
        s_nodes = S[:, 1:]
        # The QP's stability rows divide by ux (mu g / ux, uy/ux - b r/ux): floored at
        # SLIP_MIN_SPEED so a profile that stops the car stays finite.
        ux_nodes = np.maximum(self.speed.ux_des(s_nodes), SLIP_MIN_SPEED)
        e_lo, e_hi = self._lateral_bounds(s_nodes)
        batch = StageBatch(
            disc=_per_trajectory(disc, m, n),
            lin=_per_trajectory(lin, m, n),
            ux=ux_nodes,
            mu=op.mu.reshape(m, n),
            e_lo=e_lo,
            e_hi=e_hi,
        )
        if prof is not None:
            prof.add("discretize", time.perf_counter() - t_lin)
        return batch

    def _zeros(self, size: int) -> np.ndarray:
        """A read-only array of ``size`` zeros, made once (the stages' longitudinal force)."""
        z = self._cache.get(("zeros", size))
        if z is None:
            z = self._cache[("zeros", size)] = np.zeros(size)
            z.setflags(write=False)
        return z

    def _stage_mu(self, mus: tuple[float, ...]) -> np.ndarray:
        """``np.repeat(mus, N)``, read-only, made once per set of frictions (they rarely change)."""
        key = ("mu", mus)
        mu = self._cache.get(key)
        if mu is None:
            if len(self._cache) > 64:  # a friction estimate moves the nominal's: keep the cache small
                self._cache.clear()
            mu = self._cache[key] = np.repeat(mus, self.config.horizon.n)
            mu.setflags(write=False)
        return mu

    def _lateral_bounds(self, s_nodes: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Bounds on the CG's lateral error at ``s_nodes (M, N)``: each trajectory's edges -/+ half the width."""
        half = 0.5 * self.params.width
        if len(self._edge_groups) == 1:  # every trajectory has the road's edges
            edges = self._edge_groups[0][0]
            return edges.right_at(s_nodes) + half, edges.left_at(s_nodes) - half
        e_lo, e_hi = np.empty(s_nodes.shape), np.empty(s_nodes.shape)
        for edges, rows in self._edge_groups:
            e_lo[rows] = edges.right_at(s_nodes[rows]) + half
            e_hi[rows] = edges.left_at(s_nodes[rows]) - half
        return e_lo, e_hi

    def stage_curvature(self, s: np.ndarray) -> np.ndarray:
        """Mean path curvature over each stage, ``(psi(s[k+1]) - psi(s[k])) / (s[k+1] - s[k])``.

        A 300 ms stage covers 1.5 m at 5 m/s; where the curvature jumps inside a stage (the start
        of an arc), its value at one point would turn the predicted heading by the wrong amount.
        The mean makes the stage's path heading change exact (docs/design.md, "Mean curvature
        per stage"). A stage shorter than 1 micrometre takes the curvature at its middle.

        Parameters
        ----------
        s : ndarray, shape (..., N+1)
            Node progress [m].

        Returns
        -------
        ndarray, shape (..., N)
            Curvature per stage [1/m].
        """
        path = self.road.path
        s = np.asarray(s, dtype=float)
        psi = path.heading(s)
        ds = s[..., 1:] - s[..., :-1]  # np.diff's subtraction, without its Python layer
        dpsi = psi[..., 1:] - psi[..., :-1]
        tiny = np.abs(ds) < 1e-6
        if not tiny.any():  # the usual case: the car moves along every stage
            return dpsi / ds
        mid = path.curvature(0.5 * (s[..., 1:] + s[..., :-1]))
        return np.where(tiny, mid, dpsi / np.where(tiny, 1.0, ds))

    def integrate_progress(
        self,
        x: np.ndarray | Sequence[np.ndarray],
        s_guess: np.ndarray | Sequence[np.ndarray],
        s0: float,
    ) -> np.ndarray:
        """Progress along solved plans: the trapezoidal rule on the exact progress rate.

        The speed and curvature are taken at the guessed progress ``s_guess`` (the plan the QP
        was linearized about).

        Parameters
        ----------
        x : ndarray, shape (..., N+1, 4), or a sequence of (N+1, 4) arrays
            Solved MPC states, one trajectory per leading index.
        s_guess : ndarray, shape (..., N+1), or a sequence of (N+1,) arrays
            Progress of the guesses the solution was linearized about [m].
        s0 : float
            Measured progress [m]: node 0 of every trajectory.

        Returns
        -------
        ndarray, shape (..., N+1)
            Progress at the nodes [m].
        """
        x = x if isinstance(x, np.ndarray) else _stack(list(x))
        s_guess = s_guess if isinstance(s_guess, np.ndarray) else _stack(list(s_guess))
        ux = self.speed.ux_des(s_guess)
        kappa = self.road.path.curvature(s_guess)
        sdot = progress_rate(x[..., 3], x[..., 2], ux, x[..., 0], kappa)
        ds = 0.5 * (sdot[..., 1:] + sdot[..., :-1]) * self._dt
        s = np.empty(s_guess.shape)
        s[..., 0] = s0 + 0.0
        s[..., 1:] = s0 + np.cumsum(ds, axis=-1)
        return s


def _interp_plan(tau: np.ndarray, plan: Any, out: tuple | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.interp`` of the plan's states, steer and progress at ``tau`` (steer at ``tau[:-1]``).

    One call of the C kernel (:mod:`cmpc.mpc.ckernels`; numpy's formula) where it is built and
    the plan's arrays have the shapes of a plan, numpy's six calls otherwise. ``out``, three
    contiguous arrays of the results' shapes, receives them in place of new arrays.
    """
    m = np.shape(tau)[0] if np.ndim(tau) == 1 else -1
    if out is None and m >= 1:
        out = (np.empty((m, 4)), np.empty(m - 1), np.empty(m))
    t = plan.t
    nt = np.shape(t)[0] if np.ndim(t) == 1 else -1
    if _ck.interp_plan is not None and nt >= 1 and m >= 1:
        t = np.ascontiguousarray(t, dtype=float)
        x = np.ascontiguousarray(plan.x, dtype=float)
        delta = np.ascontiguousarray(plan.delta, dtype=float)
        s = np.ascontiguousarray(plan.s, dtype=float)
        if x.shape == (nt, 4) and delta.shape == (nt - 1,) and s.shape == (nt,) and nt >= 2:
            _ck.interp_plan(np.ascontiguousarray(tau, dtype=float), t, x, delta, s, *out)
            return out
    x = np.column_stack([np.interp(tau, plan.t, plan.x[:, i]) for i in range(4)])
    delta = np.interp(tau[:-1], plan.t[:-1], plan.delta)
    s = np.interp(tau, plan.t, plan.s)
    if out is None:
        return x, delta, s
    out[0][...], out[1][...], out[2][...] = x, delta, s
    return out


def _interp_plans(tau: np.ndarray, plans: Sequence[Any], x_out: np.ndarray, delta_out: np.ndarray,
                  s_out: np.ndarray) -> None:
    """:func:`_interp_plan` of plans on one node-time array, into rows ``j`` of the outputs."""
    for j, plan in enumerate(plans):
        _interp_plan(tau, plan, (x_out[j], delta_out[j], s_out[j]))


def _per_trajectory(model: Any, m: int, n: int) -> Any:
    """A batched model of ``m n`` stages as (m, n, ...) views, one field at a time."""
    return type(model)(
        *(getattr(model, f).reshape((m, n) + getattr(model, f).shape[1:]) for f in model.__dataclass_fields__)
    )


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    """``np.stack(arrays)``; a view (no copy) for a single array.

    Several arrays are stacked by ``np.array`` (the same copy; a mismatch of shapes is a
    ``ValueError`` too), without np.stack's Python layer: some 3 us a call, five calls a step.
    """
    return arrays[0][None] if len(arrays) == 1 else np.array(arrays, dtype=float)


def _groups(items: tuple) -> list[tuple[object, np.ndarray]]:
    """``[(item, indices)]`` for the distinct objects of ``items`` (by identity), in order."""
    groups: dict[int, tuple[object, list[int]]] = {}
    for i, item in enumerate(items):
        groups.setdefault(id(item), (item, []))[1].append(i)
    return [(item, np.array(idx)) for item, idx in groups.values()]
