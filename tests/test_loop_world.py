"""The closed loop with road users and a longitudinal force (cmpc.sim.loop), driven by fake
controllers: what the controller is given (the observation, the applied force), what the plant
does with its force, what the run logs, and why a run ends."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.controller import ControllerConfig, Horizon
from cmpc.config.faults import FaultConfig
from cmpc.config.sim import SimConfig
from cmpc.mpc.controller import CMPCController, ControlOutput
from cmpc.physics.obstacles import Observation, body_extent
from cmpc.physics.path import Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import GRAVITY, PlantOptions
from cmpc.scenarios import load
from cmpc.scenarios.scenario import Scenario
from cmpc.sim import loop
from cmpc.sim.loop import STOP_TIME, simulate
from cmpc.sim.result import END_REASONS
from cmpc.solvers import SolveStatus


class FakeBraker:
    """Steers straight; from ``t_brake`` on commands ``fx`` (None before: the speed law)."""

    def __init__(self, config: ControllerConfig, t_brake: float, fx: float | None):
        self.config, self.t_brake, self.fx = config, t_brake, fx
        self.seen: list[tuple[float, float | None, Observation | None]] = []

    def step(self, state, t, delta_applied=None, *, fx_applied=None, observation=None):
        self.seen.append((t, fx_applied, observation))
        fx = self.fx if t >= self.t_brake - 1e-9 else None
        return ControlOutput(0.0, SolveStatus.SOLVED, (), False, 0, 0.0, 0.0, {}, fx=fx)


class SteerOnly:
    """A controller whose step takes no world keywords (as the steering-only MPC)."""

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.calls = 0

    def step(self, state, t, delta_applied=None):
        self.calls += 1
        return ControlOutput(0.0, SolveStatus.SOLVED, (), False, 0, 0.0, 0.0, {})


def _straight(mu=0.9, ux=10.0, length=120.0, t_max=12.0, pedestrians=(), lead=None, **sim) -> Scenario:
    road = Road(Path([Straight(length)]), RoadEdges(3.0, -3.0), SurfaceMap(mu))
    ctrl = ControllerConfig(nominal_mu=mu, horizon=Horizon.two_rate(n_short=2, n_long=2), longitudinal=True)
    return Scenario("straight", road, ConstantSpeed(ux), controller=ctrl,
                    plant=PlantOptions(friction_circle=True), sim=SimConfig(t_max=t_max, **sim),
                    pedestrians=tuple(pedestrians), lead=lead)


def test_the_controllers_force_brakes_the_plant_and_the_run_ends_standing():
    sc = _straight(mu=0.9, ux=10.0)
    ctrl = FakeBraker(sc.controller, t_brake=1.0, fx=-20.0 * sc.vehicle.mass)  # beyond friction
    r = simulate(sc, ctrl)
    assert r.end_reason == "stopped" and not r.completed
    assert r.metrics["end_reason"] == "stopped"
    i_brake = np.searchsorted(r.t, 1.0 + 1e-9)
    stop = r.state[-1, 0] - r.state[i_brake - 1, 0]
    assert stop == pytest.approx(100.0 / (2 * 0.9 * GRAVITY), rel=0.01)  # 5.66 m
    # Stopped at about 1 + 10 / (0.9 g) = 2.13 s; the run ends STOP_TIME later.
    standing = r.t[np.argmax(r.state[:, 3] < loop.STOP_SPEED)]
    assert r.t[-1] == pytest.approx(standing + STOP_TIME, abs=0.03)
    assert np.all(r.state[:, 3] >= 0.0)


def test_every_run_logs_force_accelerations_and_commands_in_their_shapes():
    ped = Pedestrian(s=200.0, e_start=-4.0, e_end=4.0)
    sc = _straight(t_max=0.5, pedestrians=[ped], lead=LeadVehicle(gap0=30.0, ux0=10.0))
    ctrl = FakeBraker(sc.controller, t_brake=0.2, fx=-1000.0)
    r = simulate(sc, ctrl)
    T, M = r.t.size, r.t_ctrl.size
    assert r.end_reason == "t_max"
    assert r.fx.shape == (T,) and r.accel.shape == (T, 2) and r.fx_cmd.shape == (M,)
    assert r.pedestrians.shape == (T, 1, 2) and r.lead.shape == (T, 2)
    assert np.all(np.isnan(r.fx_cmd[r.t_ctrl < 0.2 - 1e-9])) and np.all(r.fx_cmd[r.t_ctrl >= 0.2 - 1e-9] == -1000.0)
    after = r.t > 0.2 + 1e-9
    assert np.allclose(r.fx[after], -1000.0)  # within friction: applied as commanded
    assert np.allclose(r.accel[after, 0], -1000.0 / sc.vehicle.mass)
    s_rear0 = body_extent(sc.vehicle.a, sc.vehicle.b)[0] + 30.0
    assert np.allclose(r.lead[:, 0], s_rear0 + 10.0 * r.t) and np.all(r.lead[:, 1] == 10.0)
    assert np.all(r.pedestrians[:, 0] == (200.0, -4.0))


def test_a_run_without_road_users_or_force_logs_empty_arrays():
    sc = load("ice_turn")
    sc = replace(sc, sim=replace(sc.sim, t_max=0.1))
    r = simulate(sc, SteerOnly(sc.controller_config("dmpc")))
    assert r.fx_cmd.shape == (0,) and r.lead.shape == (0, 2) and r.pedestrians.shape == (0, 0, 2)
    assert r.fx.shape == r.t.shape and r.accel.shape == (r.t.size, 2)
    assert np.allclose(r.fx, 3000.0 * (5.0 - r.state[:, 3]))  # the speed law (K_x = 3000 N/(m/s))


def test_the_controller_sees_a_pedestrian_only_once_it_is_in_the_road():
    # Steps off the kerb (footprint touching the edge at -3) at 0.5 s, 1.5 m/s.
    ped = Pedestrian(s=100.0, e_start=-3.3, e_end=3.3, speed=1.5, t_cross=0.5)
    sc = _straight(t_max=1.0, pedestrians=[ped])
    ctrl = FakeBraker(sc.controller, t_brake=99.0, fx=None)
    simulate(sc, ctrl)
    for t, _, obs in ctrl.seen:
        assert isinstance(obs, Observation) and obs.lead is None
        if abs(t - 0.5) > 1e-9:  # (at 0.5 s itself the loop's summed time may be 1e-16 past it)
            assert (len(obs.obstacles) == 1) == (t > 0.5)
    assert sum(1 for t, _, obs in ctrl.seen if obs.obstacles) >= 24  # 0.52 .. 0.98 s
    last = ctrl.seen[-1][2].obstacles[0]
    assert last.e_max == pytest.approx(3.6) and last.s_start == pytest.approx(99.7)


def test_the_controller_is_given_the_force_applied_in_the_last_period():
    sc = _straight(t_max=0.3)
    ctrl = FakeBraker(sc.controller, t_brake=0.1, fx=-500.0)
    simulate(sc, ctrl)
    applied = {round(t, 6): fx for t, fx, _ in ctrl.seen}
    assert applied[0.0] == 0.0  # no step yet
    assert applied[round(0.2, 6)] == pytest.approx(-500.0)


def test_the_force_command_waits_out_the_actuator_delay():
    sc = replace(_straight(t_max=0.3), faults=FaultConfig(actuator_delay=0.04))
    ctrl = FakeBraker(sc.controller, t_brake=0.0, fx=-500.0)
    r = simulate(sc, ctrl)
    early = (r.t > 0) & (r.t <= 0.04 + 1e-9)
    assert not np.any(np.isclose(r.fx[early], -500.0))  # the speed law for two periods
    assert np.allclose(r.fx[r.t > 0.04 + 1e-9], -500.0)


def test_driving_into_a_crossing_pedestrian_ends_the_run_as_a_collision():
    sc = load("pedestrian_crossing")
    sc = replace(sc, controller=replace(sc.controller, contingencies=()))
    r = simulate(sc, SteerOnly(sc.controller))  # the speed law holds 10 m/s
    assert r.end_reason == "collision" and r.collision == "pedestrian 0"
    # The arithmetic of the file: at 3 m/s the pedestrian reaches the car's half-width 0.7 s
    # after stepping off the kerb at 4.8 s, before the car is on the crossing; the front
    # bumper (2.09 m ahead of the CG) reaches its footprint at 59.7 m after 5.761 s.
    front = sc.vehicle.a + 0.9
    assert r.t[-1] == pytest.approx((59.7 - front) / 10.0, abs=0.005)


def test_standing_behind_a_stopped_lead_ends_the_run_but_not_while_it_still_moves():
    lead = LeadVehicle(gap0=20.0, ux0=0.0)
    sc = _straight(t_max=20.0, lead=lead)
    r = simulate(sc, FakeBraker(sc.controller, t_brake=0.0, fx=-30000.0))
    assert r.end_reason == "stopped"
    creeping = LeadVehicle(gap0=40.0, ux0=0.5)  # never stops: the car's stop is not for good
    sc = _straight(t_max=6.0, lead=creeping)
    r = simulate(sc, FakeBraker(sc.controller, t_brake=0.0, fx=-30000.0))
    assert r.end_reason == "t_max"


def test_the_lead_brakes_scenario_collides_under_the_speed_law():
    sc = load("lead_brakes")
    sc = replace(sc, controller=replace(sc.controller, contingencies=()))
    r = simulate(sc, SteerOnly(sc.controller))
    assert r.end_reason == "collision" and r.collision == "lead"
    # Equal speeds, the lead brakes at 2.45 m/s^2 from 6 s: the 5 m gap closes in sqrt(2 * 5 / 2.45) s.
    assert r.t[-1] == pytest.approx(6.0 + (2 * 5.0 / 2.45) ** 0.5, abs=0.01)


def test_a_controller_without_world_keywords_is_called_without_them():
    sc = _straight(t_max=0.1, pedestrians=[Pedestrian(s=50.0, e_start=-4.0, e_end=4.0)])
    ctrl = SteerOnly(sc.controller)
    r = simulate(sc, ctrl)
    assert ctrl.calls == r.t_ctrl.size == 5


def test_bad_controllers_are_refused():
    sc = _straight(t_max=0.1)
    with pytest.raises(ValueError, match="a ControllerConfig 'config' and a 'step' method"):
        simulate(sc, object())
    faulty = replace(sc, faults=FaultConfig(solver_fail_steps=(1,)))
    with pytest.raises(ValueError, match="set_backend_wrapper"):
        simulate(faulty, SteerOnly(sc.controller))


def test_the_loop_builds_its_controller_with_the_mpc_factory():
    from cmpc.mpc.longitudinal.controller import LongitudinalController

    sc = load("ice_turn")
    assert type(loop.build_controller(sc.controller, sc)) is CMPCController
    fast = load("ice_turn_fast")
    assert fast.controller.longitudinal
    assert type(loop.build_controller(fast.controller, fast)) is LongitudinalController
    steer = replace(fast.controller, longitudinal=False)
    assert type(loop.build_controller(steer, fast)) is CMPCController


def test_end_reasons_are_the_documented_ones():
    assert set(END_REASONS) == {"completed", "stopped", "collision", "t_max", "diverged"}


@pytest.mark.slow
def test_ice_turn_fast_is_beyond_what_steering_alone_can_save():
    """Measured (AMD EPYC, one core, about 9 s each): with controller.longitudinal=false the steering
    MPC leaves the road, DMPC by 9.99 m and CMPC by 7.96 m (the issue asks at least 1 m and 0.5 m)."""
    from cmpc.cli.common import _load_scenario

    sc = _load_scenario("ice_turn_fast", overrides=["controller.longitudinal=false"])
    dmpc, cmpc_ = simulate(sc, "dmpc").metrics, simulate(sc, "cmpc").metrics
    assert dmpc["max_edge_excess_m"] >= 1.0
    assert cmpc_["max_edge_excess_m"] >= 0.5
    assert dmpc["solver_failures"] == 0 and cmpc_["solver_failures"] == 0
