"""The bounds of the chatter and generalization proofs on one closed-loop case (docs/design.md,
"Steering smoothness"), shared by the slow tests that hold cases to them."""

from __future__ import annotations

import math

import numpy as np

from cmpc.sim.metrics import steer_reversals

SMALL_MOVE = math.radians(0.05)  # [rad] the proof's second count: reversals above 0.05 deg


def small_reversals(result) -> int:
    """Reversals of a run's command with both moves above 0.05 deg."""
    return int(steer_reversals(np.asarray(result.delta_cmd), SMALL_MOVE))


def assert_case_holds(cmpc, dmpc) -> None:
    """CMPC completes without a solver failure, within 0.3 m of the road and 2 reversals per
    100 m, on a case where DMPC leaves the road (so the case tests preparation)."""
    m = cmpc.metrics
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= 0.3, m["max_edge_excess_m"]
    assert dmpc.metrics["max_edge_excess_m"] > 0.3
    assert m["steer_reversals_per_100m"] <= 2.0, m["steer_reversals_per_100m"]
