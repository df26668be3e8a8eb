"""Closed-loop outcomes of the pop-out contingency in the built-in pedestrian scenarios
(docs/design.md, "Pass or stop: obstacles that enter at a speed", Measured).

Each run is the real loop (:func:`cmpc.sim.loop.simulate`) of a built-in, or of its text with a
few values changed: the pedestrian from the left kerb, or walking instead of running.
"""

from __future__ import annotations

import pytest

from cmpc import scenarios
from cmpc.campaigns.reproduce import run_many
from cmpc.physics.obstacles import body_extent
from cmpc.solvers import available_backends

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built"),
]


def _variant(name: str, *changes: tuple[str, str]):
    text = scenarios.builtin_text(name)
    for old, new in changes:
        assert old in text, old
        text = text.replace(old, new)
    return scenarios.loads(text)


FROM_LEFT = (("e_min = -3.0", "e_min = -3.6"), ("e_max = 3.6", "e_max = 3.0"),
             ('from_side = "right"', 'from_side = "left"'),
             ("e_start = -3.3", "e_start = 3.3"), ("e_end = 3.3", "e_end = -3.3"))
WALKING = (("speed = 3.0        # [m/s] entering", "speed = 1.4        # [m/s] entering"),
           ("speed = 3.0        # [m/s] running", "speed = 1.4        # [m/s] walking"))


@pytest.fixture(scope="module")
def runs():
    """The file's eight runs, two at a time (about 5-15 s each on one core)."""
    cases = {
        ("from-right", "cmpc"): _variant("pedestrian_crossing"),
        ("from-right", "dmpc"): _variant("pedestrian_crossing"),
        ("from-left", "cmpc"): _variant("pedestrian_crossing", *FROM_LEFT),
        ("from-left", "dmpc"): _variant("pedestrian_crossing", *FROM_LEFT),
        ("stays", "dmpc"): scenarios.load("pedestrian_stays"),
        ("stays", "cmpc"): scenarios.load("pedestrian_stays"),
        ("stays-walking", "cmpc"): _variant("pedestrian_stays", *WALKING),
    }
    results = run_many([(sc, kind) for (_, kind), sc in cases.items()], workers=2)
    # the metrics, and where the front bumper ended (body_extent: CG to the front bumper)
    return {key: dict(r.metrics, front_end_s=float(r.state[-1, 0]) + body_extent(sc.vehicle.a, sc.vehicle.b)[0])
            for (key, sc), r in zip(cases.items(), results)}


@pytest.mark.parametrize("side", ["from-right", "from-left"])
def test_pedestrian_crossing_cmpc_stops_short_and_dmpc_collides(runs, side):
    cmpc = runs[(side, "cmpc")]
    assert not cmpc["collided"]
    assert cmpc["min_clearance_m"] >= 0.3  # measured: 0.763 m from either side
    # Once its pedestrian has stepped out the contingency has happened: the car waits for the
    # pedestrian to cross, then drives on (measured: completed in 15.7 s, DMPC's plan 12 s).
    assert cmpc["end_reason"] == "completed" and cmpc["travel_time_s"] > 12.5
    assert runs[(side, "dmpc")]["collided"]


def test_pedestrian_stays_dmpc_completes_at_its_speed(runs):
    m = runs[("stays", "dmpc")]
    assert m["end_reason"] == "completed" and m["travel_time_s"] == pytest.approx(12.0, abs=0.05)


def test_pedestrian_stays_cmpc_waits_before_a_runner_who_may_step_out_at_any_time(runs):
    """What preparing for this contingency costs when nothing happens: the car stops before the
    crossing and waits, for as long as the runner may step out. No speed lets a car both stop
    before the region and clear it before a pedestrian running at 3 m/s reaches its band
    (docs/design.md, "Pass or stop": 1.23 v - d_stop(v) is at most 3.0 m against the 6.03 m to
    clear), and DMPC, which ignores the kerb, keeps its 10 m/s."""
    m = runs[("stays", "cmpc")]
    assert m["end_reason"] == "stopped" and m["min_speed_mps"] == pytest.approx(0.0, abs=1e-6)
    assert not m["collided"] and m["travel_time_s"] is None
    # it stops short of the footprint (s 59.7 m) by at least the 0.3 m clearance the crossing
    # keeps (measured: 0.38 m, the contingency's 0.5 m less 0.12 m of overshoot at the line)
    assert m["front_end_s"] <= 59.7 - 0.3, m["front_end_s"]
    assert m["max_abs_ax_mps2"] <= 8.0 + 0.1  # within the brake limit ([controller.speed_planning])


def test_a_walking_pedestrian_who_stays_costs_cmpc_little(runs):
    """At 1.4 m/s a stop and a pass overlap: the car moves over and passes at about its speed
    (measured: 12.02 s against 12.00 s, 9.89 m/s at the slowest)."""
    m = runs[("stays-walking", "cmpc")]
    assert m["end_reason"] == "completed" and not m["collided"]
    assert m["travel_time_s"] < 12.0 * 1.05
