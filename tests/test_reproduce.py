"""The paper's outcome in closed loop (slow): snow and ice x DMPC and CMPC, and its robustness."""

from __future__ import annotations

import itertools
import math

import pytest

from cmpc.campaigns.reproduce import REPRODUCE_RUNS, paper_checks, run_key, run_many
from cmpc.scenarios.scenario import reference_turn
from cmpc.scenarios import load

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def reproduce_runs():
    scenarios = {name: load(name) for name in {s for s, _ in REPRODUCE_RUNS}}
    results = run_many([(scenarios[s], k) for s, k in REPRODUCE_RUNS], workers=2)
    return {run_key(r.scenario, r.controller): r.metrics for r in results}


def test_every_paper_check_passes(reproduce_runs):
    checks = paper_checks(reproduce_runs)
    failed = [f"{c.name}: {c.detail}" for c in checks if not c.passed]
    assert not failed, failed
    assert len(checks) == 9


def test_all_runs_complete_the_path(reproduce_runs):
    assert all(m["completed"] for m in reproduce_runs.values())


def test_the_command_does_not_chatter(reproduce_runs):
    """Reversals (> 0.1 deg both ways) per 100 m of progress (docs/design.md, "Steering
    smoothness"). The paper's cost alone gave CMPC 178 (snow) and 83 (ice): the command
    alternated at the slew limit.

    Measured with the stage-0 operating point, the averaged linearization and the proximal
    terms (the shared input's, and DMPC's own, ``r_prox_dmpc``, included): CMPC 0.0 / 0.0,
    DMPC 0.0 / 0.0 (1.6 / 3.2 without DMPC's term). Both are held to the goal of 2 per 100 m.
    """
    per_100m = {key: m["steer_reversals_per_100m"] for key, m in reproduce_runs.items()}
    assert all(v <= 2.0 for v in per_100m.values()), per_100m
    # Smoothness is not bought with a frozen wheel: the command still turns the car. Any line
    # through the 90 deg turn needs at least the widest single arc's kinematic steer,
    # atan(L / rho) with rho = R + 5.83 w (5.2 deg here), and steering into it and out again is
    # a total variation of twice that over at most the path's length. (Measured: max |delta|
    # 6.2-14.8 deg, 18.7-68.6 deg per 100 m; DMPC on snow, which follows the centerline once,
    # 10.1 deg and 18.7 deg per 100 m.)
    sc = load("snow_turn")
    wheelbase = sc.vehicle.a + sc.vehicle.b
    rho = 16.5 + (1 + math.cos(math.pi / 4)) / (1 - math.cos(math.pi / 4)) * (3.0 - sc.vehicle.width / 2)
    least = math.degrees(math.atan(wheelbase / rho))
    for key, m in reproduce_runs.items():
        assert math.degrees(m["max_abs_delta_rad"]) >= least, (key, m["max_abs_delta_rad"])
        assert m["steer_tv_deg_per_100m"] >= 2 * least * 100 / sc.road.path.length, (key, m["steer_tv_deg_per_100m"])


def test_cmpc_swings_wide_to_the_right_then_inside(reproduce_runs):
    snow = reproduce_runs["snow_turn/cmpc"]
    # Outside-inside-outside: right of the path (e < 0) before the turn, left of it inside.
    assert snow["min_e_m"] <= -1.0
    assert snow["max_e_m"] >= 1.0


def test_ice_outcome_is_not_knife_edge():
    """Radius +-10 % and speed +-5 % (SPEC §6): CMPC's excess stays well below DMPC's."""
    jobs = []
    corners = list(itertools.product((14.85, 18.15), (4.75, 5.25)))
    for radius, speed in corners:
        sc = reference_turn(ice=True, radius=radius, speed=speed)
        jobs += [(sc, "dmpc"), (sc, "cmpc")]
    res = run_many(jobs, workers=2)
    rows = []
    for (radius, speed), d, c in zip(corners, res[0::2], res[1::2]):
        dm, cm = d.metrics["max_edge_excess_m"], c.metrics["max_edge_excess_m"]
        rows.append((radius, speed, dm, cm))
        # Off-nominal corners may hit a rare hard QP (measured: one MAX_ITERATIONS step in 1300
        # at 14.85 m / 5.25 m/s); the controller falls back to its previous plan for it.
        assert c.metrics["solver_failures"] <= 3 and d.metrics["solver_failures"] <= 3
        assert d.metrics["completed"] and c.metrics["completed"]
        # "well below": at most half of DMPC's excess, and DMPC always leaves the road.
        assert dm >= 1.0, rows
        assert cm <= 0.5 * dm, rows
    print("radius, speed, dmpc excess, cmpc excess:", rows)
