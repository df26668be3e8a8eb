"""Tests of the simulator's rooms (cmpc.sim): plant, actuator, sensors, metrics, and their wiring.

The plant is checked against the public vehicle model ``cmpc.vehicle.derivatives`` integrated
by a classical RK4 written out here; the actuator against the closed forms of a ramp (rate
limit), of the explicit-Euler first-order lag, and of a FIFO; the sensors against the seeded
generator they document. The last tests check that a closed-loop run is exactly the composition
of these rooms.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from cmpc.config.controller import Horizon
from cmpc.config.faults import FAULT_KINDS, FaultConfig
from cmpc.physics.speed import longitudinal_force
from cmpc.physics.vehicle import derivatives_axles
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.actuator import CommandDelay, SteeringActuator
from cmpc.sim.loop import simulate
from cmpc.sim.metrics import compute_metrics, stats
from cmpc.sim.plant import Plant, rk4_step
from cmpc.sim.result import SimResult
from cmpc.sim.sensors import MeasurementFaults
from cmpc.solvers import SolveStatus
from cmpc.vehicle import VehicleParams, derivatives

ICE_START = 48.0  # the iced reference turn: ice from 2 m before the arc (s = 50 m)


def _rk4(f, y, h):
    k1 = f(y)
    k2 = f(y + h / 2 * k1)
    k3 = f(y + h / 2 * k2)
    k4 = f(y + h * k3)
    return y + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


# ============================================================================ plant
def test_rk4_step_is_fourth_order():
    """On dy/dt = -y the global error at t = 1 falls 16-fold when the step halves."""
    errors = []
    for n in (10, 20, 40):
        y = np.array([1.0])
        for _ in range(n):
            y = rk4_step(lambda z: -z, y, 1.0 / n)
        errors.append(abs(y[0] - math.exp(-1.0)))
    assert errors[0] / errors[1] == pytest.approx(16.0, rel=0.05)
    assert errors[1] / errors[2] == pytest.approx(16.0, rel=0.05)


def test_plant_is_the_vehicle_model_under_rk4():
    """On uniform snow, 300 plant steps equal derivatives() + RK4 with fx and mu held per step."""
    sc = reference_turn(ice=False)
    p, path = sc.vehicle, sc.road.path
    y = np.array([48.5, 0.4, 0.05, 4.6, 0.1, 0.05])  # drives into the arc at s = 50 m
    plant = Plant(p, sc.road, sc.speed, y)
    h = 0.002
    for k in range(300):
        delta = 0.08 * math.sin(0.05 * k)
        fx = longitudinal_force(y[0], y[3], sc.speed, p)
        y = _rk4(lambda z: derivatives(z, delta, fx, p, 0.25, float(path.curvature(z[0]))), y, h)
        assert plant.step(delta, h) == (0.25, 0.25)
        np.testing.assert_allclose(plant.state, y, rtol=1e-13, atol=1e-13)
    assert plant.state[0] > 50.0 and abs(plant.state[3] - 5.0) < 0.4  # reached the arc, tracks 5 m/s


def test_plant_takes_friction_under_each_axle_and_scales_it():
    sc = reference_turn(ice=True)
    p = sc.vehicle
    # Front axle 1.19 m ahead on the ice, rear axle 1.44 m behind on snow.
    y = np.array([ICE_START - 0.5, 0.0, 0.0, 5.0, 0.0, 0.0])
    plant = Plant(p, sc.road, sc.speed, y)
    assert plant.axle_friction() == (pytest.approx(0.10), pytest.approx(0.25))
    slick = Plant(p, sc.road, sc.speed, y, friction_scale=0.5)
    assert slick.axle_friction() == (pytest.approx(0.05), pytest.approx(0.125))
    # Heading 90 deg: both axles beside the CG, on its surface (snow at s = 47.5 m).
    assert plant.axle_friction(np.array([ICE_START - 0.5, 0.0, math.pi / 2, 5.0, 0.0, 0.0])) == (
        pytest.approx(0.25), pytest.approx(0.25))
    # A step on the boundary uses the front's ice and the rear's snow, as derivatives_axles has it.
    fx = longitudinal_force(y[0], y[3], sc.speed, p)
    want = _rk4(lambda z: derivatives_axles(z, 0.1, fx, p, 0.10, 0.25, float(sc.road.path.curvature(z[0]))), y, 0.002)
    assert plant.step(0.1, 0.002) == (pytest.approx(0.10), pytest.approx(0.25))
    np.testing.assert_allclose(plant.state, want, rtol=1e-13, atol=1e-13)


def test_plant_refuses_bad_input():
    sc = reference_turn(ice=False)
    args = (sc.vehicle, sc.road, sc.speed)
    with pytest.raises(ValueError, match=r"Plant.state must be 6 finite numbers"):
        Plant(*args, [0.0, 0.0, 0.0, 5.0, 0.0])
    with pytest.raises(ValueError, match=r"Plant.state must be 6 finite numbers"):
        Plant(*args, [0.0, math.nan, 0.0, 5.0, 0.0, 0.0])
    with pytest.raises(ValueError, match=r"Plant.friction_scale must be > 0, got 0"):
        Plant(*args, np.zeros(6), friction_scale=0.0)
    with pytest.raises(ValueError, match=r"Plant.step: dt must be > 0 s, got -0.001"):
        Plant(*args, np.zeros(6)).step(0.0, -0.001)


# ============================================================================ actuator
RATE = VehicleParams().delta_rate_max  # 20 deg/s
DT = 0.002


def test_actuator_without_lag_ramps_at_the_rate_limit_and_stops_on_the_command():
    act = SteeringActuator(RATE)
    cmd = 0.1  # rad: 0.286 s at 20 deg/s
    out = np.array([act.step(cmd, DT) for _ in range(200)])
    k = np.arange(1, 201)
    np.testing.assert_allclose(out, np.minimum(k * RATE * DT, cmd), rtol=0, atol=1e-15)
    assert out[-1] == cmd and act.delta == cmd  # no overshoot: lands on the command
    back = np.array([act.step(-cmd, DT) for _ in range(300)])
    assert np.all(np.diff(back) >= -RATE * DT - 1e-15) and back[-1] == -cmd


def test_actuator_lag_is_first_order_below_the_rate_limit():
    tau, cmd = 0.05, 0.005  # initial rate cmd/tau = 0.1 rad/s < 0.35 rad/s: the limit never acts
    act = SteeringActuator(RATE, tau=tau)
    n = np.arange(1, 101)
    out = np.array([act.step(cmd, DT) for _ in n])
    np.testing.assert_allclose(out, cmd * (1 - (1 - DT / tau) ** n), rtol=1e-12)  # explicit Euler
    assert out[24] == pytest.approx(cmd * (1 - math.exp(-1)), rel=0.03)  # t = tau: 63 %


def test_actuator_lag_saturates_at_the_rate_limit():
    act = SteeringActuator(RATE, tau=0.05, delta0=0.0)
    first = act.step(0.3, DT)  # wants 6 rad/s
    assert first == pytest.approx(RATE * DT, rel=1e-15)


def test_delay_is_a_fifo_of_whole_steps():
    delay = CommandDelay(3, initial=0.2)
    assert [delay.push(c) for c in (1.0, 2.0, 3.0, 4.0, 5.0)] == [0.2, 0.2, 0.2, 1.0, 2.0]
    through = CommandDelay(0)
    assert [through.push(c) for c in (1.0, 2.0)] == [1.0, 2.0]


def test_actuator_and_delay_refuse_bad_input():
    with pytest.raises(ValueError, match=r"SteeringActuator.rate_max must be > 0 rad/s, got 0"):
        SteeringActuator(0.0)
    with pytest.raises(ValueError, match=r"SteeringActuator.tau must be >= 0 s, got -0.1"):
        SteeringActuator(RATE, tau=-0.1)
    with pytest.raises(ValueError, match=r"SteeringActuator.step: dt must be > 0 s"):
        SteeringActuator(RATE).step(0.1, 0.0)
    with pytest.raises(ValueError, match=r"CommandDelay.steps must be an integer >= 0, got -1"):
        CommandDelay(-1)
    with pytest.raises(ValueError, match=r"CommandDelay.steps must be an integer, got 1.5"):
        CommandDelay(1.5)


# ============================================================================ sensors
STD = (0.05, 0.05, 0.01, 0.05, 0.05, 0.01)
STATE = np.array([10.0, 0.2, 0.01, 5.0, 0.1, 0.02])


def test_sensor_noise_is_the_seeded_generator_and_reproducible():
    a = MeasurementFaults(FaultConfig(noise_std=STD, seed=7))
    b = MeasurementFaults(FaultConfig(noise_std=STD, seed=7))
    c = MeasurementFaults(FaultConfig(noise_std=STD, seed=8))
    rng = np.random.default_rng(7)
    for k in range(20):
        y = a.measure(STATE, k)
        np.testing.assert_array_equal(y, STATE + np.asarray(STD) * rng.standard_normal(6))
        np.testing.assert_array_equal(b.measure(STATE, k), y)
        assert not np.array_equal(c.measure(STATE, k), y)
    assert a.counts == {"nan": 0, "jump": 0, "noise": 20}
    np.testing.assert_array_equal(STATE, [10.0, 0.2, 0.01, 5.0, 0.1, 0.02])  # the state is untouched


def test_sensor_nan_and_jump_steps_keep_the_noise_sequence():
    jump = (3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    faulty = MeasurementFaults(FaultConfig(noise_std=STD, seed=1, nan_steps=(2,), jump_steps=(4,), jump=jump))
    clean = MeasurementFaults(FaultConfig(noise_std=STD, seed=1))
    for k in range(6):
        y, ref = faulty.measure(STATE, k), clean.measure(STATE, k)
        if k == 2:
            assert np.all(np.isnan(y))
        elif k == 4:
            np.testing.assert_array_equal(y, ref + np.asarray(jump))
        else:
            np.testing.assert_array_equal(y, ref)
    assert faulty.counts == {"nan": 1, "jump": 1, "noise": 5}
    quiet = MeasurementFaults(FaultConfig())
    np.testing.assert_array_equal(quiet.measure(STATE, 0), STATE)
    assert quiet.counts == {"nan": 0, "jump": 0, "noise": 0}


# ============================================================================ metrics
def test_stats_of_a_sample():
    assert stats([]) == {"mean": 0.0, "p50": 0.0, "p95": 0.0, "max": 0.0}
    s = stats(np.arange(1.0, 101.0))
    assert s == {"mean": 50.5, "p50": 50.5, "p95": pytest.approx(95.05), "max": 100.0}


def test_metrics_of_a_made_up_run():
    sc = reference_turn(ice=False)
    half_body = 0.5 * sc.vehicle.width
    t = np.array([0.0, 0.02, 0.04])
    state = np.array([[0.0, 0.0, 0.0, 5.0, 0.0, 0.0],
                      [0.1, 3.0 - half_body + 0.25, 0.0, 5.0, 5.0, -0.3],  # body 0.25 m over the left edge
                      [0.2, -1.0, 0.0, 5.0, 0.0, 0.1]])
    statuses = [SolveStatus.SOLVED, SolveStatus.INVALID_DATA, SolveStatus.MAX_ITERATIONS]
    r = SimResult(
        scenario="x", controller="cmpc", t=t, state=state, delta=np.array([0.0, -0.2, 0.1]),
        mu_front=np.full(3, 0.25), mu_rear=np.full(3, 0.25), t_ctrl=t, delta_cmd=np.zeros(3),
        status=statuses, solve_ms=np.array([1.0, 0.0, 3.0]), step_ms=np.array([2.0, 0.1, 4.0]),
        iterations=np.array([5, 0, 7]), fallback=np.array([False, True, True]),
        slack_stab_max=np.array([0.0, 0.0, 0.5]), slack_env_max=np.array([0.1, 0.0, 0.0]),
        invalid_measurement=np.array([False, True, False]), reinitialized=np.array([False, False, True]),
        faults_injected={"nan": 1},
    )
    m = compute_metrics(r, sc)
    assert m["max_edge_excess_m"] == pytest.approx(0.25)
    assert m["max_abs_e_m"] == pytest.approx(3.0 - half_body + 0.25) and m["min_e_m"] == -1.0
    assert m["max_abs_beta_rad"] == pytest.approx(math.pi / 4) and m["max_abs_r_radps"] == 0.3
    assert m["max_abs_delta_rad"] == 0.2
    assert m["solver_failures"] == 1  # the held step attempted no solve
    assert m["fallbacks"] == 2 and m["invalid_measurements"] == 1 and m["reinitializations"] == 1
    assert m["faults_injected"] == dict.fromkeys(FAULT_KINDS, 0) | {"nan": 1}
    assert m["solve_ms"] == stats([1.0, 0.0, 3.0]) and m["iterations"]["max"] == 7.0
    assert m["max_slack_stab"] == 0.5 and m["max_slack_env"] == 0.1
    assert m["steps"] == 3 and m["duration_s"] == 0.04 and m["completed"] is False


# ============================================================================ wiring
def _short(faults=FaultConfig(), tau=0.0):
    sc = reference_turn(ice=True, approach=5.0)
    return replace(
        sc,
        sim=replace(sc.sim, t_max=1.0, actuator_tau=tau),
        controller=replace(sc.controller, horizon=Horizon.two_rate(n_short=5, n_long=15)),
        faults=faults,
    )


@pytest.mark.parametrize("delay, tau", [(0.0, 0.0), (0.04, 0.03)])
def test_a_run_is_the_composition_of_its_rooms(delay, tau):
    """Replaying the logged commands through delay, actuator and plant gives the logged run."""
    sc = _short(FaultConfig(actuator_delay=delay, friction_scale=0.9), tau=tau)
    r = simulate(sc, "cmpc")
    substeps = round(0.02 / sc.sim.dt_plant)
    assert r.t.size == r.t_ctrl.size * substeps + 1
    queue = CommandDelay(round(delay / 0.02))
    act = SteeringActuator(sc.vehicle.delta_rate_max, tau)
    plant = Plant(sc.vehicle, sc.road, sc.speed, r.state[0], options=sc.plant, friction_scale=0.9)
    i = 0
    for cmd in r.delta_cmd:
        cmd = queue.push(cmd)
        for _ in range(substeps):
            d = act.step(cmd, sc.sim.dt_plant)
            mu = plant.step(d, sc.sim.dt_plant)
            i += 1
            assert (r.delta[i], r.mu_front[i], r.mu_rear[i]) == (d, *mu)
            np.testing.assert_array_equal(r.state[i], plant.state)
    assert i == r.t.size - 1
    if delay:
        assert r.metrics["faults_injected"]["actuator_delay"] == r.t_ctrl.size
        np.testing.assert_array_equal(r.delta[1 : 2 * substeps + 1], 0.0)  # two periods late
