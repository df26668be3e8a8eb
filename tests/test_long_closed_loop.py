"""Closed-loop checks of the longitudinal MPC with the tests' own small loop (long_driver).

A pedestrian pop-out region on a straight snowy road: the longitudinal CMPC slows so that it can
always stop before the region, no more, and never enters it; DMPC, which does not know the region, keeps
its speed. The iced turn with ``longitudinal = true``: the car keeps the road.
"""

from __future__ import annotations

import dataclasses
from types import SimpleNamespace

import numpy as np
import pytest
from long_driver import drive

from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.longitudinal import PopOut
from cmpc.mpc import make_controller
from cmpc.physics.obstacles import body_extent
from cmpc.physics.path import Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import GRAVITY, VehicleParams
from cmpc.solvers import available_backends

pytestmark = pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built")

MU = 0.3
POP = PopOut(s_start=45.0, s_end=48.0, e_min=-3.0, e_max=3.0, t_active=2.0, clearance=0.5)


def _straight(speed=10.0):
    road = Road(Path([Straight(150.0)]), RoadEdges(3.0, -3.0), SurfaceMap(MU))
    return SimpleNamespace(road=road, speed=ConstantSpeed(speed), vehicle=VehicleParams())


def _pedestrian_config(contingencies):
    return ControllerConfig(nominal_mu=MU, contingencies=contingencies, longitudinal=True, backend="riccati")


@pytest.mark.slow
def test_pop_out_region_makes_the_car_slow_so_that_it_can_stop():
    sc = _straight()
    ctrl = make_controller(_pedestrian_config((Contingency(mu=MU, pop_out=POP, name="pedestrian"),)),
                           sc.road, sc.speed, sc.vehicle)
    run = drive(ctrl, sc, 9.0)
    front, _ = body_extent(sc.vehicle.a, sc.vehicle.b)
    s, ux, t = run["x"][:, 0], run["x"][:, 3], run["t"]
    limit = POP.s_start - POP.clearance
    assert not run["fallback"].any()
    assert np.max(s + front) < limit + 0.05  # never closer than the clearance (5 cm tolerance)
    # From t_active on the car can always stop before the region at the friction's braking.
    p = sc.vehicle
    decel = 0.95 * MU * GRAVITY * min(p.b / p.wheelbase / 0.6, p.a / p.wheelbase / 0.4)  # the braking bound
    after = t >= POP.t_active
    margin = limit - (s + front) - ux**2 / (2 * decel)
    assert np.min(margin[after]) > -0.5, np.min(margin[after])
    assert np.min(margin[after]) < 1.0  # and no slower than that needs (measured: 0.0 m)
    assert ux[-1] < 0.5  # it waits before the region, which stays possibly occupied


@pytest.mark.slow
def test_without_the_contingency_the_car_keeps_its_speed():
    sc = _straight()
    ctrl = make_controller(_pedestrian_config(()), sc.road, sc.speed, sc.vehicle)
    run = drive(ctrl, sc, 6.0)
    front, _ = body_extent(sc.vehicle.a, sc.vehicle.b)
    assert np.abs(run["x"][:, 3] - 10.0).max() < 0.2
    assert run["x"][-1, 0] + front > POP.s_end  # drives through the region


@pytest.mark.slow
def test_ice_turn_longitudinal_keeps_the_road():
    from cmpc.scenarios.loader import load

    sc = load("ice_turn")
    cfg = dataclasses.replace(sc.controller, longitudinal=True)
    ctrl = make_controller(cfg, sc.road, sc.speed, sc.vehicle)
    run = drive(ctrl, sc, 26.0)
    x = run["x"]
    half = 0.5 * sc.vehicle.width
    excess = sc.road.edge_excess(x[:, 0], x[:, 1], sc.vehicle.width)
    # The bound for the longitudinal CMPC, 0.3 m (measured: 0.006 m with the shared
    # steer's proximal term, 0.0 without it; ice_turn's steering-only CMPC stays on the road).
    assert np.max(excess) <= 0.3, np.max(excess)
    assert np.abs(x[:, 1]).max() < 3.0 - half + 0.3
    assert not run["fallback"].any()
    assert x[-1, 0] > 50.0  # it went into the iced turn (from 48 m), not stopped before it


def _lead_at(t, s0=25.0, v0=12.0, t_brake=4.0, decel=4.5):
    """The lead's rear bumper and speed: 12 m/s, braking at 4.5 m/s^2 from 4 s until it stops."""
    if t <= t_brake:
        return s0 + v0 * t, v0
    tau = min(t - t_brake, v0 / decel)
    return s0 + v0 * t_brake + v0 * tau - 0.5 * decel * tau**2, max(v0 - decel * (t - t_brake), 0.0)


@pytest.mark.slow
@pytest.mark.parametrize("kind", ["cmpc", "dmpc"])
def test_lead_brakes_cmpc_keeps_its_gap_and_dmpc_collides(kind):
    """The car wants 14 m/s behind a lead at 12 m/s (mu 0.5); the lead brakes hard. With the
    lead-braking contingency the car keeps the contingency's 2 m gap; DMPC, which predicts the lead
    at its measured speed, cannot stop in time (measured: min gap 1.99 m and -3.59 m)."""
    from cmpc.config.longitudinal import LeadBraking
    from cmpc.physics.obstacles import LeadState, Observation

    mu = 0.5
    road = Road(Path([Straight(400.0)]), RoadEdges(3.0, -3.0), SurfaceMap(mu))
    sc = SimpleNamespace(road=road, speed=ConstantSpeed(14.0), vehicle=VehicleParams())
    conts = (Contingency(mu=mu, lead_brakes=LeadBraking(decel=4.5, gap=2.0)),) if kind == "cmpc" else ()
    cfg = ControllerConfig(nominal_mu=mu, contingencies=conts, longitudinal=True, backend="riccati")
    ctrl = make_controller(cfg, sc.road, sc.speed, sc.vehicle)
    run = drive(ctrl, sc, 12.0, ux0=12.0, observe=lambda t, x: Observation(lead=LeadState(*_lead_at(t))))
    front, _ = body_extent(sc.vehicle.a, sc.vehicle.b)
    gap = np.array([_lead_at(t)[0] for t in run["t"]]) - (run["x"][:, 0] + front)
    assert not run["fallback"].any()
    if kind == "cmpc":
        assert gap.min() > 2.0 - 0.05
    else:
        assert gap.min() < 0.0  # a collision
