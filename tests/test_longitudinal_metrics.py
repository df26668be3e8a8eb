"""Metrics of speed, braking and road users (cmpc.sim.metrics.longitudinal_metrics) on synthetic
runs whose answers are known in closed form (tests/longitudinal_runs.py)."""

import math
from dataclasses import replace

import numpy as np
import pytest

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.physics.obstacles import body_extent
from cmpc.physics.vehicle import GRAVITY
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.metrics import (
    body_accelerations,
    box_distance,
    compute_metrics,
    friction_under_car,
    longitudinal_metrics,
)
from cmpc.sim.result import SimResult
from cmpc.solvers import SolveStatus

from longitudinal_runs import DT, straight_scenario, synthetic_run

FRONT, REAR = body_extent(1.19, 1.44)  # the default vehicle's a and b
HALF = 0.9  # half the default body width [m]


def test_box_distance_is_euclidean_between_boxes():
    a = np.array([0.0, 2.0, 0.0, 1.0])
    assert box_distance(a, [5.0, 6.0, 0.5, 0.7]) == pytest.approx(3.0)  # ahead, overlapping in e
    assert box_distance(a, [5.0, 6.0, 5.0, 6.0]) == pytest.approx(5.0)  # diagonal: hypot(3, 4)
    assert box_distance(a, [1.0, 3.0, -2.0, 0.5]) == 0.0  # overlapping
    assert box_distance(a, [2.0, 3.0, 0.0, 1.0]) == 0.0  # touching


def test_passing_a_pedestrian_at_a_known_gap():
    """The car at e = 0 passes a pedestrian standing in the road at e = 2.0: the gap between the
    body (e <= 0.9) and the footprint (e >= 1.7) is 0.8 m. 100 m at 10 m/s take 10 s."""
    sc = straight_scenario(pedestrians=(Pedestrian(s=50.0, e_start=2.0, e_end=-4.0),))
    m = compute_metrics(synthetic_run(sc, t_end=10.2), sc)
    assert m["min_clearance_m"] == pytest.approx(2.0 - 0.3 - HALF)
    assert m["collided"] is False and m["collision_time_s"] is None
    assert m["travel_time_s"] == pytest.approx(10.0)
    assert m["min_speed_mps"] == pytest.approx(10.0) and m["min_gap_m"] is None
    assert m["max_abs_ax_mps2"] == 0.0 and m["max_decel_mps2"] == 0.0 and m["max_friction_use"] == 0.0
    assert m["accel_source"] == "logged"


def test_a_pedestrian_beside_the_road_does_not_count_for_the_clearance():
    """The car at e = 1.5 (body 0.6..2.4) passes one pedestrian on the kerb at e = 3.5 (footprint
    3.2..3.8, beyond the edge at 3: 0.8 m away) and one in the road at e = -1.5 (1.8 m away)."""
    beside = Pedestrian(s=30.0, e_start=3.5, e_end=-4.0)
    inside = Pedestrian(s=60.0, e_start=-1.5, e_end=-4.0)
    sc = straight_scenario(pedestrians=(beside, inside))
    assert compute_metrics(synthetic_run(sc, t_end=10.2, e=1.5), sc)["min_clearance_m"] == pytest.approx(1.8)
    only_beside = straight_scenario(pedestrians=(beside,))
    m = compute_metrics(synthetic_run(only_beside, t_end=10.2, e=1.5), only_beside)
    assert m["min_clearance_m"] is None and m["collided"] is False


@pytest.mark.parametrize("log_accel", [True, False])
def test_stopping_before_a_crossing_pedestrian(log_accel):
    """The pedestrian at s = 40 walks from the kerb (e = 4) across at 1.5 m/s from t = 1 s; the
    car brakes from 10 m/s at 5 m/s^2 from t = 1 s and stops at s = 10 + 10 = 20 m, its front
    bumper 39.7 - 20 - front short of the footprint while the pedestrian crosses in front of it.
    Without a logged acceleration the metrics read it from the speed (exact: the speed is
    piecewise linear between samples)."""
    sc = straight_scenario(pedestrians=(Pedestrian(s=40.0, e_start=4.0, e_end=-4.0, t_cross=1.0),))
    r = synthetic_run(sc, t_end=8.0, t_brake=1.0, decel=5.0, log_accel=log_accel)
    m = compute_metrics(r, sc)
    assert m["min_clearance_m"] == pytest.approx(39.7 - 20.0 - FRONT)
    assert m["collided"] is False and m["completed"] is False and m["travel_time_s"] is None
    assert m["min_speed_mps"] == pytest.approx(0.0, abs=1e-9)
    assert m["max_decel_mps2"] == pytest.approx(5.0) and m["max_abs_ax_mps2"] == pytest.approx(5.0)
    assert m["max_friction_use"] == pytest.approx(5.0 / (0.9 * GRAVITY))
    assert m["accel_source"] == ("logged" if log_accel else "state")


def test_driving_into_a_pedestrian_is_a_collision():
    """A pedestrian stands in the middle of the lane at s = 50: the front bumper reaches its
    footprint (s = 49.7) at t = (49.7 - front) / 10."""
    sc = straight_scenario(pedestrians=(Pedestrian(s=50.0, e_start=0.0, e_end=-4.0),))
    m = compute_metrics(synthetic_run(sc, t_end=6.0), sc)
    assert m["collided"] is True and m["min_clearance_m"] == 0.0
    assert m["collision_time_s"] == pytest.approx((49.7 - FRONT) / 10.0, abs=DT)


def test_a_lead_at_a_known_distance():
    """A lead 5 m ahead at the car's speed: the gap stays 5 m."""
    sc = straight_scenario(lead=LeadVehicle(gap0=5.0, ux0=10.0))
    m = compute_metrics(synthetic_run(sc, t_end=5.0), sc)
    assert m["min_gap_m"] == pytest.approx(5.0) and m["collided"] is False and m["min_clearance_m"] is None


def test_a_braking_lead_the_car_stops_behind():
    """Both at 10 m/s; the lead brakes at 6 m/s^2 from t = 1 s, the car at 8 m/s^2 from 1.5 s. Both
    stop (the lead after 100/12 m, the car 5 m later in reaction plus 100/16 m), and the gap is
    smallest at rest: 5 + 100/12 - 5 - 100/16 = 2.083 m."""
    sc = straight_scenario(lead=LeadVehicle(gap0=5.0, ux0=10.0, t_brake=1.0, decel=6.0))
    m = compute_metrics(synthetic_run(sc, t_end=5.0, t_brake=1.5, decel=8.0), sc)
    assert m["min_gap_m"] == pytest.approx(5.0 + 100 / 12 - 5.0 - 100 / 16, abs=1e-6)
    assert m["collided"] is False and m["max_decel_mps2"] == pytest.approx(8.0)


def test_a_braking_lead_the_car_runs_into():
    """The same from a 2 m gap: with u = t - 1 the gap is u^2 - 4u + 3 while both move, zero at
    t = 2 s, and -0.917 m at rest."""
    sc = straight_scenario(lead=LeadVehicle(gap0=2.0, ux0=10.0, t_brake=1.0, decel=6.0))
    m = compute_metrics(synthetic_run(sc, t_end=5.0, t_brake=1.5, decel=8.0), sc)
    assert m["collided"] is True
    assert m["collision_time_s"] == pytest.approx(2.0, abs=1.5 * DT)
    assert m["min_gap_m"] == pytest.approx(2.0 + 100 / 12 - 5.0 - 100 / 16, abs=1e-6)


def test_a_car_beside_the_lead_does_not_collide_with_it():
    """The lead drives on the centerline: a car 2 m to the left (body 1.1..2.9) overlaps it in s
    (a negative gap) without touching it."""
    sc = straight_scenario(lead=LeadVehicle(gap0=1.0, ux0=5.0))
    m = compute_metrics(synthetic_run(sc, t_end=3.0, e=2.0), sc)
    assert m["min_gap_m"] < 0 and m["collided"] is False


def _steering_only_result(t, state, mu):
    n = t.size
    return SimResult(
        scenario="old", controller="dmpc", t=t, state=state, delta=np.zeros(n), mu_front=np.full(n, mu),
        mu_rear=np.full(n, mu), t_ctrl=t[:1], delta_cmd=np.zeros(1), status=[SolveStatus.SOLVED],
        solve_ms=np.ones(1), step_ms=np.ones(1), iterations=np.ones(1), fallback=np.zeros(1, dtype=bool),
        slack_stab_max=np.zeros(1), slack_env_max=np.zeros(1),
    )


def test_an_old_steering_only_result():
    """A result as the steering-only loop leaves it (no accelerations, force or road users): 1 s on
    the arc of the snow turn at 5 m/s and the arc's yaw rate. The accelerations come from the
    state: ay = r ux = 25/16.5 m/s^2, ax = 0, so the friction use is ay / (0.25 g)."""
    sc = reference_turn(ice=False)
    t = DT * np.arange(501)
    r = 5.0 / 16.5
    state = np.column_stack([60.0 + 5.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 5.0),
                             np.zeros_like(t), np.full_like(t, r)])
    m = compute_metrics(_steering_only_result(t, state, 0.25), sc)
    assert m["accel_source"] == "state"
    assert m["max_friction_use"] == pytest.approx(5.0 * r / (0.25 * GRAVITY))
    assert m["max_abs_ax_mps2"] == pytest.approx(0.0, abs=1e-9) and m["max_decel_mps2"] == 0.0
    assert m["collided"] is False and m["min_clearance_m"] is None and m["min_gap_m"] is None
    assert m["min_speed_mps"] == 5.0 and m["travel_time_s"] is None
    assert m["longitudinal"] is False and m["road_users"] == 0
    _, acc, _ = body_accelerations(_steering_only_result(t, state, 0.25))
    np.testing.assert_allclose(acc[:, 1], 5.0 * r)


def test_a_result_with_one_sample_or_a_diverged_end():
    sc = reference_turn(ice=False)
    one = _steering_only_result(np.zeros(1), np.array([[0.0, 0.0, 0.0, 5.0, 0.0, 0.0]]), 0.25)
    m = longitudinal_metrics(one, sc)
    assert m["accel_source"] == "none" and m["max_abs_ax_mps2"] is None and m["max_friction_use"] is None
    assert m["min_speed_mps"] == 5.0
    t = DT * np.arange(4)
    state = np.array([[0, 0, 0, 5, 0, 0], [0.01, 0, 0, 4.99, 0, 0], [0.02, 0, 0, 4.98, 0, 0],
                      [np.nan] * 6], dtype=float)
    m = longitudinal_metrics(_steering_only_result(t, state, 0.25), sc)
    assert m["min_speed_mps"] == pytest.approx(4.98) and m["max_decel_mps2"] == pytest.approx(5.0)


def test_the_friction_under_the_car_weights_the_axles_by_their_loads():
    """Front axle on snow (0.25), rear on ice (0.10): the capacity is mu_f fz_f + mu_r fz_r, so the
    car's friction is (b 0.25 + a 0.10) / L, 0.182 for the default car, not the plain mean 0.175.
    A car at 0.9 of that capacity uses 0.9 of it."""
    sc = reference_turn(ice=True)
    t = DT * np.arange(11)
    mu = (1.44 * 0.25 + 1.19 * 0.10) / 2.63
    r = 0.9 * mu * GRAVITY / 5.0
    state = np.column_stack([50.0 + 5.0 * t, np.zeros_like(t), np.zeros_like(t), np.full_like(t, 5.0),
                             np.zeros_like(t), np.full_like(t, r)])
    res = _steering_only_result(t, state, 0.25)
    res.mu_rear = np.full(t.size, 0.10)
    np.testing.assert_allclose(friction_under_car(res, sc), mu)
    assert longitudinal_metrics(res, sc)["max_friction_use"] == pytest.approx(0.9)


def test_travel_time_is_interpolated_between_samples():
    """At 7 m/s the end of 100 m falls between samples: 100/7 s."""
    sc = replace(straight_scenario(), speed=straight_scenario(speed=7.0).speed)
    m = compute_metrics(synthetic_run(sc, t_end=14.4, plans=False), sc)
    assert m["completed"] is True and m["travel_time_s"] == pytest.approx(100.0 / 7.0, abs=1e-9)


def test_logs_that_do_not_match_the_scenario_are_rejected():
    ped = Pedestrian(s=50.0, e_start=4.0, e_end=-4.0)
    sc = straight_scenario(pedestrians=(ped,))
    r = synthetic_run(sc, t_end=1.0)
    with pytest.raises(ValueError, match=r"pedestrians must hold the position of each of the scenario's 1"):
        longitudinal_metrics(replace(r, pedestrians=np.zeros((0, 0, 2))), sc)
    with pytest.raises(ValueError, match=r"pedestrians must hold .* shape \(501, 1, 2\)"):
        longitudinal_metrics(replace(r, pedestrians=r.pedestrians[:-1]), sc)
    with pytest.raises(ValueError, match="the scenario has no lead vehicle"):
        longitudinal_metrics(replace(r, lead=np.zeros((r.t.size, 2))), sc)
    with_lead = straight_scenario(lead=LeadVehicle(gap0=5.0, ux0=10.0))
    with pytest.raises(ValueError, match=r"SimResult.lead must hold the lead's \(s_rear, ux\)"):
        longitudinal_metrics(replace(synthetic_run(with_lead, t_end=1.0), lead=np.zeros((0, 2))), with_lead)


def test_metrics_are_json_numbers_or_null():
    sc = straight_scenario(pedestrians=(Pedestrian(s=40.0, e_start=4.0, e_end=-4.0, t_cross=1.0),),
                           lead=LeadVehicle(gap0=50.0, ux0=10.0))
    m = longitudinal_metrics(synthetic_run(sc, t_end=3.0, t_brake=1.0), sc)
    assert m["road_users"] == 2 and m["longitudinal"] is True
    for key, value in m.items():
        assert value is None or isinstance(value, (bool, int, float, str)), key
        if isinstance(value, float):
            assert math.isfinite(value), key
