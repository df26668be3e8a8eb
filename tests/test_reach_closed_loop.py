"""CMPC on a turn nine times the reference's size, in closed loop (slow; docs/design.md, "The
contingency's reach").

The default vehicle at 15 m/s on snow with an iced arc (R 148.5 m, CG limit 18.9 m): the paper's
12.2 s horizon covers 0.8 of the turn's scale ``V^2 / (mu g)`` and its absolute slack prices let
the contingency buy envelope violations rather than the wide line; the paper's formulation left
the road by 9.21 m. With the defaults (the horizon rule at k = 2, relative slacks on the
contingencies) CMPC was measured on the road (0.00 m, 1.09 reversals per 100 m); DMPC, which
models snow, leaves it. The bounds are the generalization proof's.
"""

from __future__ import annotations

import pytest

from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case
from cmpc.sim.loop import build_controller, simulate

pytestmark = pytest.mark.slow


@pytest.fixture(scope="module")
def scenario():
    return from_dict(generalization_case("default", 15.0, "snow_ice", "left"))


def test_cmpc_holds_the_15_mps_iced_turn_with_the_defaults(scenario):
    cfg = scenario.controller_config("cmpc")
    assert cfg.horizon_rule_multiple == 2.0 and cfg.weights.slack_priority == 10.0
    ctrl = build_controller(cfg, scenario)
    assert ctrl.config.horizon.n == 112  # 30.2 s: twice the patch's need of 229 m at 15 m/s
    m = simulate(scenario, ctrl).metrics
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= 0.3, m["max_edge_excess_m"]
    assert m["steer_reversals_per_100m"] <= 2.0, m["steer_reversals_per_100m"]
    assert m["min_e_m"] < -0.7 * 18.9  # the wide line: out toward the outer edge before the arc


def test_dmpc_leaves_the_15_mps_iced_turn(scenario):
    m = simulate(scenario, "dmpc").metrics
    assert m["completed"]
    assert m["max_edge_excess_m"] > 0.3, m["max_edge_excess_m"]
