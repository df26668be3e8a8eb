"""Tests of cmpc.scenarios.roadgen: random roads are drivable, continuous, exact in length and seeded."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest

from cmpc.scenarios.roadgen import DEFAULT_MARGIN, DEFAULT_NOISE_STD, max_sharpness, min_radius, random_road
from cmpc.scenarios import dumps, from_dict, loads
from cmpc.vehicle import GRAVITY, VehicleParams

SEEDS = range(12)


def path_of(doc: dict):
    return from_dict(doc, source="random road").road.path


def kind(segment) -> str:
    """``"Straight"``, ``"Arc"`` or ``"Clothoid"`` (by class name: the module may move)."""
    return type(segment).__name__


def arcs(path) -> list:
    return [g for g in path.segments if kind(g) == "Arc"]


def clothoids(path) -> list:
    return [g for g in path.segments if kind(g) == "Clothoid"]


@pytest.fixture(scope="module")
def roads() -> list[dict]:
    return [random_road(seed, 5000.0) for seed in SEEDS]


def test_length_is_exact_and_the_road_starts_and_ends_straight(roads):
    for seed, doc in zip(SEEDS, roads):
        path = path_of(doc)
        assert path.length == pytest.approx(5000.0, abs=1e-9)
        assert kind(path.segments[0]) == "Straight" and path.segments[0].length == 30.0
        assert kind(path.segments[-1]) == "Straight" and path.segments[-1].length >= 30.0 - 1e-9
    for length in (300.0, 1234.5, 10000.0):
        assert path_of(random_road(3, length)).length == pytest.approx(length, abs=1e-9)


def test_curvature_is_continuous_at_every_joint(roads):
    for doc in roads:
        path = path_of(doc)
        segs = path.segments
        for a, b in zip(segs[:-1], segs[1:]):
            assert a.kappa_end == b.kappa_start  # exactly: each clothoid starts where the last ended
        assert segs[0].kappa_start == 0.0 and segs[-1].kappa_end == 0.0
        # Sampled along the road: curvature changes by no more than the sharpest clothoid allows.
        s = np.linspace(0.0, path.length, 200_001)
        k = path.curvature(s)
        sharpest = max(abs(g.sharpness) for g in clothoids(path))
        assert np.max(np.abs(np.diff(k))) <= sharpest * (s[1] - s[0]) * (1 + 1e-9)


def test_every_turn_is_drivable_at_the_speed_on_the_nominal_surface(roads):
    for doc in roads:
        path = path_of(doc)
        v, mu = doc["speed"]["ux"], doc["surface"]["mu"]
        assert 5.0 <= v <= 15.0
        radii = np.array([abs(g.radius) for g in arcs(path)])
        assert radii.min() >= max(15.0, min_radius(v, mu)) and radii.max() <= 200.0
        # The largest lateral acceleration anywhere (clothoids included) stays within the margin.
        kmax = 1.0 / path.min_radius
        assert v**2 * kmax <= DEFAULT_MARGIN * mu * GRAVITY * (1 + 1e-12)
        # Clothoids change curvature slowly enough for the steering rate limit.
        limit = max_sharpness(v)
        assert all(abs(g.sharpness) <= limit * (1 + 1e-12) for g in clothoids(path))


def test_both_directions_appear_and_radii_spread_over_the_range(roads):
    radii = []
    for doc in roads:
        signed = [g.radius for g in arcs(path_of(doc))]
        assert any(r > 0 for r in signed) and any(r < 0 for r in signed)
        radii.extend(abs(r) for r in signed)
    slow = random_road(0, 5000.0, speed=5.0)  # 5 m/s on mu 0.25: every radius of 15-200 m drives
    tight = [abs(g.radius) for g in arcs(path_of(slow))]
    assert min(tight) < 20.0 and max(tight) > 150.0
    assert max(radii) > 150.0


def test_the_same_seed_gives_the_same_road_and_streams_are_separate():
    a, b = random_road(5, 3000.0), random_road(5, 3000.0)
    assert a == b
    assert random_road(6, 3000.0) != a
    fewer_patches = random_road(5, 3000.0, patches_per_km=1.0)
    assert fewer_patches["road"] == a["road"] and fewer_patches["speed"] == a["speed"]
    assert fewer_patches["surface"]["patches"] != a["surface"]["patches"]
    other_speed = random_road(5, 3000.0, speed=6.0)
    assert other_speed["surface"]["patches"] == a["surface"]["patches"]


def test_patches_noise_and_controller(roads):
    counts = []
    for seed, doc in zip(SEEDS, roads):
        patches = doc["surface"]["patches"]
        counts.append(len(patches))
        for p in patches:
            assert 0.1 <= p["mu"] <= 0.25
            assert 30.0 <= p["s_start"] <= 5000.0 - 30.0
            assert 10.0 <= p["s_end"] - p["s_start"] <= 50.0
            assert (p["e_min"], p["e_max"]) == (-5.0, 5.0)
        assert [p["s_start"] for p in patches] == sorted(p["s_start"] for p in patches)
        assert doc["faults"] == {"noise_std": list(DEFAULT_NOISE_STD), "seed": seed}
        assert doc["controller"]["nominal_mu"] == 0.25 and doc["controller"]["contingency_mu"] == [0.1]
    # 4 per km on average (Poisson): 20 per 5 km road, 240 on 12 roads (standard deviation 15.5).
    assert 240 - 4 * 15.5 <= sum(counts) <= 240 + 4 * 15.5
    quiet = random_road(1, 1000.0, noise_std=(0.0,) * 6, patches_per_km=0.0)
    assert "faults" not in quiet and quiet["surface"]["patches"] == []
    assert not from_dict(quiet).faults.noisy


def test_the_document_survives_toml():
    doc = random_road(2, 2000.0)
    scenario = from_dict(copy.deepcopy(doc))
    again = loads(dumps(scenario))
    assert again == scenario
    assert again.road.path.length == pytest.approx(2000.0, abs=1e-9)


def test_a_slippery_surface_or_high_speed_raises_the_tightest_radius():
    doc = random_road(4, 5000.0, speed=15.0, mu=0.25)
    radii = [abs(g.radius) for g in arcs(path_of(doc))]
    assert min(radii) >= 15.0**2 / (0.7 * 0.25 * GRAVITY)  # 131 m
    stiff = VehicleParams(delta_rate_max=math.radians(5.0))
    gentle = random_road(4, 5000.0, speed=15.0, vehicle=stiff)
    assert all(abs(g.sharpness) <= max_sharpness(15.0, stiff) * (1 + 1e-12)
               for g in clothoids(path_of(gentle)))


@pytest.mark.parametrize("kwargs, message", [
    ({"speed": 20.0}, r"at 20 m/s on mu 0.25 a turn needs a radius of at least 232\.99\d* m .*above radius_range"),
    ({"seed": -1}, r"seed must be an integer >= 0, got -1"),
    ({"seed": 1.5}, r"seed must be an integer >= 0"),
    ({"length": 50.0}, r"length 50 m is too short for the lead-in, a turn and the lead-out"),
    ({"length": float("nan")}, r"length must be finite"),
    ({"mu": 0.0}, r"mu must be > 0, got 0"),
    ({"radius_range": (200.0, 15.0)}, r"radius_range must have low <= high, got \(200, 15\)"),
    ({"radius_range": (2.0, 200.0)}, r"radius_range must stay above the half-width 3 m"),
    ({"radius_range": 15.0}, r"radius_range must be a pair \(low, high\)"),
    ({"margin": 1.5}, r"margin must be <= 1, got 1.5"),
    ({"noise_std": (0.1,) * 5}, r"noise_std must be 6 numbers"),
    ({"noise_std": (0.1, 0.1, -0.1, 0.1, 0.1, 0.1)}, r"noise_std\[2\] must be >= 0"),
    ({"patch_mu_range": (0.1, 3.0)}, r"patch_mu_range\[1\] must be <= 2"),
    ({"speed_range": (0.0, 10.0)}, r"speed_range\[0\] must be > 0"),
])
def test_bad_arguments_are_rejected_with_a_reason(kwargs, message):
    args = {"seed": 0, "length": 5000.0, **kwargs}
    with pytest.raises(ValueError, match=r"^random_road: " + message):
        random_road(args.pop("seed"), args.pop("length"), **args)
