"""Closed-loop outcomes of the longitudinal MPC on the built-ins of issue 15 that no other file
holds: the lead that brakes hard, and the iced turn entered too fast for steering alone
(docs/design.md, "Speed and braking"). The real loop (:func:`cmpc.sim.loop.simulate`) of each
built-in as shipped; the pedestrian scenarios are in ``tests/test_pop_out_loop.py``, the CMPC
outcome of the fast iced turn in ``tests/test_ice_turn_fast_outcome.py``.
"""

from __future__ import annotations

import pytest

from cmpc.scenarios import load
from cmpc.sim.loop import simulate
from cmpc.solvers import available_backends

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built"),
]


@pytest.fixture(scope="module")
def lead_runs():
    sc = load("lead_brakes")
    return sc, {k: simulate(sc, k).metrics for k in ("dmpc", "cmpc")}


def test_lead_brakes_cmpc_keeps_a_gap_it_can_stop_in(lead_runs):
    """The contingency assumes the lead brakes at mu g from now on and keeps its gap behind it:
    CMPC stops behind the lead (measured: smallest gap 2.00 m, the contingency's 2 m)."""
    sc, runs = lead_runs
    m = runs["cmpc"]
    assert not m["collided"] and m["end_reason"] == "stopped"
    assert m["min_gap_m"] >= 0.9 * sc.controller.contingencies[0].lead_brakes.gap
    assert m["solver_failures"] == 0


def test_lead_brakes_dmpc_with_the_same_costs_collides(lead_runs):
    """DMPC predicts the lead at its measured speed and follows at the 0.5 m clearance it keeps
    from what it sees; when the lead brakes it cannot stop in that gap (measured: collides)."""
    _, runs = lead_runs
    assert runs["dmpc"]["collided"] and runs["dmpc"]["end_reason"] == "collision"
    assert runs["dmpc"]["min_gap_m"] <= 0.0


def test_ice_turn_fast_longitudinal_dmpc_leaves_the_road():
    """DMPC models snow, on which 7 m/s holds the turn: it does not slow for the ice it is not
    prepared for (measured: 5.55 m off the road). CMPC's outcome is in
    ``tests/test_ice_turn_fast_outcome.py``."""
    m = simulate(load("ice_turn_fast"), "dmpc").metrics
    assert m["max_edge_excess_m"] >= 1.0

