"""Synthetic runs with speed, braking and road users, built in closed form for the tests of the
metrics and figures of the longitudinal MPC (no controller involved).

The car drives along a straight road at a constant speed and, optionally, brakes at a constant
deceleration from a time on until it stops; a pedestrian stands beside the road and may walk
across it; a lead vehicle drives ahead and may brake. Every position is an exact function of
time, so the tests know the answers.
"""

from __future__ import annotations

import numpy as np

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.longitudinal import LeadBraking, PopOut
from cmpc.mpc.plan import Plan
from cmpc.physics.obstacles import body_extent
from cmpc.physics.path import Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import PlanSnapshot, SimResult
from cmpc.solvers import SolveStatus

DT = 0.002  # [s] plant step
SUBSTEPS = 10  # plant steps per control step (20 ms)
PLAN_EVERY = 10  # control steps per kept plan snapshot (0.2 s)
# Node times of the default horizon after the plan's t0: 10 x 20 ms, then 40 x 300 ms.
NODE_T = np.concatenate([0.02 * np.arange(11), 0.2 + 0.3 * np.arange(1, 41)])


def brake_profile(t, v0: float, t_brake: float | None, decel: float, v_end: float = 0.0):
    """Progress from 0, speed and acceleration of a body at ``v0`` that brakes at ``decel`` from
    ``t_brake`` (None: never) down to ``v_end`` and then keeps that speed."""
    t = np.asarray(t, dtype=float)
    if t_brake is None:
        return v0 * t, np.full_like(t, v0), np.zeros_like(t)
    t_stop = (v0 - v_end) / decel
    tau = np.clip(t - t_brake, 0.0, t_stop)
    after = np.maximum(t - t_brake - t_stop, 0.0)
    s = v0 * np.minimum(t, t_brake) + v0 * tau - 0.5 * decel * tau**2 + v_end * after
    ux = v0 - decel * tau
    ax = np.where((t > t_brake) & (t <= t_brake + t_stop + 1e-12), -decel, 0.0)
    return s, ux, ax


def straight_scenario(
    *,
    length: float = 100.0,
    speed: float = 10.0,
    mu: float = 0.9,
    half_width: float = 3.0,
    pedestrians: tuple[Pedestrian, ...] = (),
    lead: LeadVehicle | None = None,
    pop_out: PopOut | None = None,
    lead_brakes: LeadBraking | None = None,
    name: str = "straight",
) -> Scenario:
    """A straight road with edges at ``+-half_width``, the longitudinal controller and its road users."""
    road = Road(Path([Straight(length)]), RoadEdges(half_width, -half_width), SurfaceMap(mu))
    cont = Contingency(mu, name="obstacle", pop_out=pop_out, lead_brakes=lead_brakes)
    ctrl = ControllerConfig(nominal_mu=mu, contingencies=(cont,), longitudinal=True)
    return Scenario(name=name, road=road, speed=ConstantSpeed(speed), controller=ctrl,
                    pedestrians=pedestrians, lead=lead)


def pedestrian_position(p: Pedestrian, t) -> np.ndarray:
    """``(s, e)`` of a pedestrian at times ``t``: shape (T, 2)."""
    t = np.asarray(t, dtype=float)
    e = np.full_like(t, p.e_start)
    if p.t_cross is not None:
        step = np.sign(p.e_end - p.e_start) * p.speed * np.maximum(t - p.t_cross, 0.0)
        e = p.e_start + np.clip(step, -abs(p.e_end - p.e_start), abs(p.e_end - p.e_start))
    return np.column_stack([np.full_like(t, p.s), e])


def lead_position(scenario: Scenario, t) -> np.ndarray:
    """``(s_rear, ux)`` of the scenario's lead, its rear bumper ``gap0`` ahead of the car's front
    bumper at ``s = 0``: shape (T, 2)."""
    ld = scenario.lead
    front, _ = body_extent(scenario.vehicle.a, scenario.vehicle.b)
    s, ux, _ = brake_profile(t, ld.ux0, ld.t_brake, ld.decel)
    return np.column_stack([front + ld.gap0 + s, ux])


def _plans(t0: float, s0: float, ux0: float, e: float, mu: float, mass: float, brake: float) -> tuple[Plan, ...]:
    """A nominal plan that keeps the speed and a contingency that brakes at ``brake`` from ``t0``."""
    n = NODE_T.size - 1
    plans = []
    for decel in (None, brake):
        ds, ux, _ = brake_profile(NODE_T, ux0, None if decel is None else 0.0, brake)
        fx = np.where((ux[:-1] > 0) & (decel is not None), -mass * brake, 0.0)  # stage k's force
        x = np.zeros((n + 1, 4))
        x[:, 3] = e
        z = np.zeros(n)
        plans.append(Plan(t0, NODE_T.copy(), x, z.copy(), s0 + ds, z.copy(), z.copy(), z.copy(), mu,
                          ux=ux, fx=fx))
    return tuple(plans)


def synthetic_run(
    scenario: Scenario,
    *,
    t_end: float,
    t_brake: float | None = None,
    decel: float = 5.0,
    v_end: float = 0.0,
    e: float = 0.0,
    log_accel: bool = True,
    plans: bool = True,
    controller: str = "cmpc",
) -> SimResult:
    """A run of ``scenario``: the car from ``s = 0`` at the target speed, braking at ``decel`` from
    ``t_brake`` down to ``v_end``, at the lateral offset ``e``, with the road users' logs, the applied and
    commanded force, and (``plans``) a snapshot every 0.2 s whose nominal keeps the speed and
    whose contingency brakes at 8 m/s^2. ``log_accel = False`` leaves ``accel`` empty, as a
    steering-only loop does."""
    v0 = float(scenario.speed.ux_des(0.0))
    mass = scenario.vehicle.mass
    n_ctrl = int(round(t_end / (DT * SUBSTEPS)))
    t = DT * np.arange(n_ctrl * SUBSTEPS + 1)
    s, ux, ax = brake_profile(t, v0, t_brake, decel, v_end)
    state = np.column_stack([s, np.full_like(s, e), np.zeros_like(s), ux, np.zeros_like(s), np.zeros_like(s)])
    length = scenario.road.path.length
    t_ctrl = t[:-1:SUBSTEPS]
    mu = float(scenario.road.surface.mu)
    snaps = []
    if plans:
        for k in range(0, n_ctrl, PLAN_EVERY):
            i = k * SUBSTEPS
            snaps.append(PlanSnapshot(float(t[i]), k, _plans(float(t[i]), s[i], ux[i], e, mu, mass, 8.0)))
    zeros = np.zeros(n_ctrl)
    return SimResult(
        scenario=scenario.name, controller=controller, t=t, state=state, delta=np.zeros_like(t),
        mu_front=np.full_like(t, mu), mu_rear=np.full_like(t, mu), t_ctrl=t_ctrl, delta_cmd=zeros.copy(),
        status=[SolveStatus.SOLVED] * n_ctrl, solve_ms=np.full(n_ctrl, 1.0), step_ms=np.full(n_ctrl, 2.0),
        iterations=np.full(n_ctrl, 10), fallback=np.zeros(n_ctrl, dtype=bool), slack_stab_max=zeros.copy(),
        slack_env_max=zeros.copy(), plans=snaps, completed=bool(s[-1] >= length),
        fx=mass * ax,
        accel=np.column_stack([ax, np.zeros_like(ax)]) if log_accel else np.zeros((0, 2)),
        fx_cmd=mass * ax[:-1:SUBSTEPS],
        lead=lead_position(scenario, t) if scenario.lead is not None else np.zeros((0, 2)),
        pedestrians=(np.stack([pedestrian_position(p, t) for p in scenario.pedestrians], axis=1)
                     if scenario.pedestrians else np.zeros((0, 0, 2))),
    )
