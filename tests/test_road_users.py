"""Road users as the plant knows them (cmpc.sim.road_users): analytic positions, what the car
observes (a pedestrian only once it is in the road), collisions, and the plant's braking with
the friction circle on both axles (stop distances against v^2 / (2 mu g))."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.physics.obstacles import Region, body_extent
from cmpc.physics.path import Path, Straight
from cmpc.physics.road import Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import GRAVITY, PlantOptions, VehicleParams, normal_loads
from cmpc.sim.plant import Plant, axle_longitudinal_forces, derivatives_split
from cmpc.sim.road_users import (
    RoadUsers,
    ego_box,
    lead_motion,
    lead_start,
    observe,
    overlaps,
    pedestrian_done,
    pedestrian_position,
    seen_region,
)

EDGES = RoadEdges(3.0, -3.0)
P = VehicleParams()


# --------------------------------------------------------------------------------------------
# truth: positions as functions of time


def test_pedestrian_stands_walks_at_its_speed_and_stays():
    p = Pedestrian(s=40.0, e_start=-4.0, e_end=4.0, speed=2.0, t_cross=1.0)
    assert pedestrian_position(p, 0.0) == (40.0, -4.0)
    assert pedestrian_position(p, 1.0) == (40.0, -4.0)
    assert pedestrian_position(p, 2.5) == pytest.approx((40.0, -1.0))  # 1.5 s at 2 m/s
    assert pedestrian_position(p, 5.0) == (40.0, 4.0)  # arrived after 4 s
    assert pedestrian_position(p, 50.0) == (40.0, 4.0)
    assert not pedestrian_done(p, 4.9) and pedestrian_done(p, 5.0)


def test_pedestrian_walks_either_way_and_one_who_never_crosses_stands():
    right = Pedestrian(s=10.0, e_start=4.0, e_end=-4.0, speed=1.0, t_cross=0.0)
    assert pedestrian_position(right, 3.0) == pytest.approx((10.0, 1.0))
    stays = Pedestrian(s=10.0, e_start=-4.0, e_end=4.0)
    assert pedestrian_position(stays, 100.0) == (10.0, -4.0)
    assert pedestrian_done(stays, 0.0)


def test_lead_drives_brakes_to_a_stop_and_stays():
    lead = LeadVehicle(gap0=10.0, ux0=12.0, t_brake=2.0, decel=3.0)
    s0 = 7.0
    assert lead_motion(lead, 0.0, s0) == (7.0, 12.0)
    assert lead_motion(lead, 2.0, s0) == (31.0, 12.0)
    s, v = lead_motion(lead, 3.0, s0)  # 1 s of braking
    assert s == pytest.approx(31.0 + 12.0 - 1.5) and v == pytest.approx(9.0)
    s_stop = 31.0 + 12.0**2 / (2 * 3.0)  # stops after 4 s of braking
    assert lead_motion(lead, 6.0, s0) == pytest.approx((s_stop, 0.0))
    assert lead_motion(lead, 60.0, s0) == pytest.approx((s_stop, 0.0))
    never = LeadVehicle(gap0=10.0, ux0=5.0)
    assert lead_motion(never, 100.0, 0.0) == (500.0, 5.0)


def test_lead_starts_gap0_ahead_of_the_front_bumper():
    lead = LeadVehicle(gap0=5.0, ux0=10.0)
    assert lead_start(lead, P) == pytest.approx(P.a + 0.9 + 5.0)
    assert lead_start(lead, P, s0=3.0) == pytest.approx(3.0 + P.a + 0.9 + 5.0)


# --------------------------------------------------------------------------------------------
# what the car observes


def test_a_pedestrian_is_unseen_until_its_footprint_enters_the_road():
    # Stands with its footprint just touching the right edge (-3.3 + 0.3 = -3.0): not in the road.
    p = Pedestrian(s=50.0, e_start=-3.3, e_end=3.3, speed=1.5, t_cross=2.0)
    assert seen_region(p, 0.0, EDGES) is None
    assert seen_region(p, 2.0, EDGES) is None
    seen = seen_region(p, 2.1, EDGES)  # 0.15 m walked: 0.15 m of its footprint inside
    assert (seen.s_start, seen.s_end, seen.e_min, seen.e_max) == pytest.approx((49.7, 50.3, -3.45, 3.6))


def test_the_seen_region_is_the_rest_of_the_crossing_and_shrinks_as_it_walks():
    p = Pedestrian(s=50.0, e_start=-4.0, e_end=4.0, speed=1.0, t_cross=0.0)
    assert seen_region(p, 0.5, EDGES) is None  # footprint up to -3.2
    r = seen_region(p, 2.0, EDGES)  # at -2.0
    assert (r.s_start, r.s_end) == pytest.approx((49.7, 50.3))
    assert (r.e_min, r.e_max) == pytest.approx((-2.3, 4.3))
    r = seen_region(p, 6.0, EDGES)  # at 2.0
    assert (r.e_min, r.e_max) == pytest.approx((1.7, 4.3))


def test_a_walking_pedestrian_is_seen_as_a_region_it_enters_at_its_speed():
    p = Pedestrian(s=50.0, e_start=-4.0, e_end=4.0, speed=1.0, t_cross=0.0)
    r = seen_region(p, 2.0, EDGES)  # at -2.0, walking left
    assert r.speed == 1.0 and r.from_side == "right" and r.depth0 == pytest.approx(p.size)
    lo, hi = r.occupied([0.0, 1.0, 10.0])  # its footprint now, swept, clipped at e_end + size/2
    np.testing.assert_allclose(lo, -2.3)
    np.testing.assert_allclose(hi, [-1.7, -0.7, 4.3])
    back = Pedestrian(s=50.0, e_start=4.0, e_end=-4.0, speed=2.0, t_cross=0.0)
    r = seen_region(back, 2.0, EDGES)  # at 0.0, walking right
    assert r.from_side == "left" and (r.e_min, r.e_max) == pytest.approx((-4.3, 0.3))
    lo, hi = r.occupied([0.0, 1.0])
    np.testing.assert_allclose(lo, [-0.3, -2.3])
    np.testing.assert_allclose(hi, 0.3)
    standing = Pedestrian(s=50.0, e_start=-2.0, e_end=2.0, speed=1.0, t_cross=5.0)
    r = seen_region(standing, 1.0, EDGES)  # in the road before it walks: the whole rest, at once
    assert r.speed is None and (r.e_min, r.e_max) == pytest.approx((-2.3, 2.3))


def test_a_region_rejects_a_bad_speed_side_or_depth():
    with pytest.raises(ValueError, match="Region.speed must be > 0 m/s"):
        Region(0.0, 1.0, -1.0, 1.0, speed=-1.0)
    with pytest.raises(ValueError, match="Region.from_side must be 'right' or 'left', got 'up'"):
        Region(0.0, 1.0, -1.0, 1.0, speed=1.0, from_side="up")
    with pytest.raises(ValueError, match=r"Region.depth0 must be in \[0, 2\] m"):
        Region(0.0, 1.0, -1.0, 1.0, speed=1.0, depth0=3.0)


def test_a_pedestrian_leaving_the_road_is_unseen_again():
    p = Pedestrian(s=50.0, e_start=-4.0, e_end=4.0, speed=1.0, t_cross=0.0)
    assert seen_region(p, 7.0, EDGES) is not None  # at 3.0, footprint 2.7 .. 3.3
    assert seen_region(p, 7.4, EDGES) is None  # at 3.4, footprint 3.1 .. 3.7


def test_a_pedestrian_who_stops_in_the_road_stays_seen_as_its_footprint():
    p = Pedestrian(s=50.0, e_start=-4.0, e_end=0.0, speed=2.0, t_cross=0.0)
    r = seen_region(p, 10.0, EDGES)
    assert (r.e_min, r.e_max) == pytest.approx((-0.3, 0.3))


def test_the_edges_at_the_pedestrians_progress_decide():
    from cmpc.physics.road import EdgeOverride

    edges = EDGES.with_override(EdgeOverride(45.0, 55.0, right=-5.0))  # a lay-by
    p = Pedestrian(s=50.0, e_start=-4.0, e_end=4.0)
    assert seen_region(p, 0.0, EDGES) is None
    assert seen_region(p, 0.0, edges) is not None


def test_observation_holds_the_seen_pedestrians_and_the_lead():
    peds = (Pedestrian(s=50.0, e_start=-4.0, e_end=4.0, t_cross=0.0),
            Pedestrian(s=80.0, e_start=-4.0, e_end=4.0))
    lead = LeadVehicle(gap0=10.0, ux0=8.0)
    obs = observe(peds, lead, 2.0, EDGES, s_rear0=12.0)
    assert len(obs.obstacles) == 1 and obs.obstacles[0].s_start == pytest.approx(49.7)
    assert obs.lead.s_rear == pytest.approx(28.0) and obs.lead.ux == 8.0
    empty = observe((), None, 1.0, EDGES)
    assert empty.obstacles == () and empty.lead is None


# --------------------------------------------------------------------------------------------
# collisions and rest


def test_ego_box_and_overlap():
    front, rear = body_extent(P.a, P.b)
    box = ego_box([10.0, 0.5, 0.0, 5.0, 0.0, 0.0], P)
    assert box == Region(10.0 - rear, 10.0 + front, 0.5 - 0.9, 0.5 + 0.9)
    assert overlaps(box, Region(12.0, 13.0, 1.0, 2.0))
    assert not overlaps(box, Region(10.0 + front, 20.0, -1.0, 1.0))  # touching is not hitting
    assert not overlaps(box, Region(11.0, 12.0, 1.4, 2.0))


def test_collision_with_a_pedestrian_and_with_the_lead():
    front, _ = body_extent(P.a, P.b)
    p = Pedestrian(s=20.0, e_start=-4.0, e_end=4.0, speed=1.0, t_cross=0.0)
    lead = LeadVehicle(gap0=5.0, ux0=0.0)
    users = RoadUsers((p,), lead, EDGES, P)
    at = [20.0 - front + 0.1, 0.0, 0.0, 5.0, 0.0, 0.0]  # front bumper 0.1 m past the crossing's start
    assert users.collision(at, 0.0) is None  # it stands at -4
    assert users.collision(at, 4.0) == "pedestrian 0"  # at 0
    assert users.collision([0.0, 0.0, 0.0, 5.0, 0.0, 0.0], 0.0) is None  # 5 m behind the lead
    assert users.collision([5.1, 0.0, 0.0, 5.0, 0.0, 0.0], 0.0) == "lead"
    assert users.collision([5.1, 2.5, 0.0, 5.0, 0.0, 0.0], 0.0) is None  # beside it


def test_at_rest_when_nobody_will_move_again():
    walker = Pedestrian(s=20.0, e_start=-4.0, e_end=4.0, speed=2.0, t_cross=1.0)
    lead = LeadVehicle(gap0=5.0, ux0=10.0, t_brake=1.0, decel=5.0)
    users = RoadUsers((walker,), lead, EDGES, P)
    assert not users.at_rest(0.0)
    assert not users.at_rest(4.0)  # the lead has stopped (at 3 s), the walker has not arrived
    assert users.at_rest(5.0)
    assert RoadUsers((), None, EDGES, P).at_rest(0.0)
    assert not RoadUsers((), LeadVehicle(gap0=5.0, ux0=10.0), EDGES, P).at_rest(100.0)


# --------------------------------------------------------------------------------------------
# the plant's braking with the friction circle


def _straight_plant(mu: float, ux: float, split: float = 0.6, circle: bool = True) -> Plant:
    road = Road(Path([Straight(500.0)]), EDGES, SurfaceMap(mu))
    return Plant(P, road, ConstantSpeed(ux), [0.0, 0.0, 0.0, ux, 0.0, 0.0],
                 options=PlantOptions(friction_circle=circle), brake_front_fraction=split)


def _stop(plant: Plant, fx: float, dt: float = 0.01) -> tuple[float, float]:
    """Brake with ``fx`` until standing; the distance and the time."""
    plant.fx_command = fx
    t = 0.0
    while plant.state[3] > 0.0 and t < 60.0:
        plant.step(0.0, dt)
        t += dt
    return float(plant.state[0]), t


@pytest.mark.parametrize("mu, ux", [(0.9, 10.0), (0.25, 12.0), (0.10, 5.0)])
def test_full_braking_stops_in_v2_over_2_mu_g(mu, ux):
    # A command beyond both axles' friction: each axle gives mu Fz, the car mu m g.
    s, t = _stop(_straight_plant(mu, ux), -10.0 * P.mass * GRAVITY)
    assert s == pytest.approx(ux**2 / (2 * mu * GRAVITY), rel=2e-3, abs=0.02)
    assert t == pytest.approx(ux / (mu * GRAVITY), abs=0.011)  # to one step of 10 ms


def test_braking_below_the_friction_is_the_commanded_deceleration():
    plant = _straight_plant(0.9, 10.0)
    s, _ = _stop(plant, -4.0 * P.mass)  # 4 m/s^2 < 0.9 g on each axle's share
    assert s == pytest.approx(100.0 / 8.0, rel=2e-3)
    assert plant.fx_applied == pytest.approx(-4.0 * P.mass, rel=1e-9) or plant.state[3] == 0.0


def test_the_brake_split_clips_the_front_axle_first():
    # mu m g commanded at 0.6 front: the front asks 0.6 mu m g > its mu Fz_f = 0.548 mu m g.
    mu, ux = 0.25, 12.0
    fzf, fzr = normal_loads(P)
    front, rear = axle_longitudinal_forces(-mu * P.mass * GRAVITY, mu, mu, float(fzf), float(fzr), 0.6)
    assert front == pytest.approx(-mu * float(fzf)) and rear == pytest.approx(-0.4 * mu * P.mass * GRAVITY)
    decel = -(front + rear) / P.mass
    s, _ = _stop(_straight_plant(mu, ux), -mu * P.mass * GRAVITY)
    assert decel < mu * GRAVITY
    assert s == pytest.approx(ux**2 / (2 * decel), rel=2e-3)
    # All on the rear axle: it alone gives mu Fz_r.
    s_rear, _ = _stop(_straight_plant(mu, ux, split=0.0), -mu * P.mass * GRAVITY)
    assert s_rear == pytest.approx(ux**2 / (2 * mu * float(fzr) / P.mass), rel=2e-3)


def test_drive_goes_to_the_front_axle_and_is_clipped_there():
    fzf, fzr = normal_loads(P)
    assert axle_longitudinal_forces(1e6, 0.3, 0.3, float(fzf), float(fzr), 0.6) == (
        pytest.approx(0.3 * float(fzf)), 0.0)
    assert axle_longitudinal_forces(1000.0, 0.3, 0.3, float(fzf), float(fzr), 0.6) == (1000.0, 0.0)


def test_a_locked_front_axle_has_no_lateral_force_left():
    mu = 0.25
    fzf, _ = normal_loads(P)
    y = np.array([0.0, 0.0, 0.0, 10.0, 0.0, 0.0])
    steer = 0.1
    free = derivatives_split(y, steer, (0.0, 0.0), P, mu, mu, 0.0, PlantOptions(friction_circle=True))
    half = derivatives_split(y, steer, (-0.5 * mu * float(fzf), 0.0), P, mu, mu, 0.0,
                             PlantOptions(friction_circle=True))
    locked = derivatives_split(y, steer, (-mu * float(fzf), 0.0), P, mu, mu, 0.0,
                               PlantOptions(friction_circle=True))
    assert free[5] > half[5] > 0.0  # the steer turns the car, less so while braking
    assert locked[5] == pytest.approx(0.0, abs=1e-12) and locked[4] == pytest.approx(-0.0, abs=1e-12)


def test_brakes_stop_the_car_and_never_drive_it_backwards():
    plant = _straight_plant(0.9, 3.0)
    plant.fx_command = -5.0 * P.mass
    for _ in range(1000):  # 2 s
        plant.step(0.0, 0.002)
        assert plant.state[3] >= 0.0
    s_stop = plant.state[0]
    assert s_stop == pytest.approx(9.0 / 10.0, rel=5e-3)
    for _ in range(500):
        plant.step(0.0, 0.002)
    assert plant.state[0] == s_stop and plant.state[3] == 0.0
    assert plant.fx_applied == 0.0 and plant.accel_at_start[0] == pytest.approx(0.0, abs=1e-9)


def test_without_the_friction_circle_the_force_is_neither_split_nor_limited():
    plant = _straight_plant(0.1, 10.0, circle=False)
    plant.fx_command = -8.0 * P.mass  # far beyond 0.1 g
    plant.step(0.0, 0.002)
    assert plant.fx_applied == -8.0 * P.mass
    assert plant.accel_at_start[0] == pytest.approx(-8.0)


def test_the_speed_law_drives_when_there_is_no_command():
    plant = _straight_plant(0.9, 10.0)
    plant.state = np.array([0.0, 0.0, 0.0, 9.0, 0.0, 0.0])
    assert plant.force_now() == pytest.approx(3000.0)  # K_x (10 - 9)
    plant.fx_command = -100.0
    assert plant.force_now() == -100.0
    assert math.isfinite(plant.accelerations(0.0)[0])


def test_a_lead_that_has_stopped_is_exactly_at_rest():
    """12 m/s at 2.45 m/s^2: v - decel * (v / decel) rounds to 1.8e-15, which is not at rest."""
    from cmpc.config.actors import LeadVehicle
    from cmpc.sim.road_users import lead_motion

    lead = LeadVehicle(gap0=5.0, ux0=12.0, t_brake=6.0, decel=2.45)
    s_stop, v_stop = lead_motion(lead, 6.0 + 12.0 / 2.45 + 1e-9, 0.0)
    s_late, v_late = lead_motion(lead, 30.0, 0.0)
    assert v_stop == 0.0 and v_late == 0.0
    assert s_late == s_stop == 12.0 * 6.0 + 12.0**2 / (2 * 2.45)
