"""The contingency's tail in closed loop (slow; docs/design.md, "The contingency's tail").

The default vehicle at 10 m/s on wet with a snow patch. Without the tail's two terms
(``r_slew_contingency_tail = 0``, ``q_contingency_path = 0``) CMPC's command replayed a ripple of
its contingency's plan, which the shift brings in from the contingency's free long-stage inputs:
2.9 reversals per 100 m, measured. With the defaults those inputs are determinate and the ripple
is gone (measured: 0.0 per 100 m); the price on the tail's moves alone does it as well, but lags
the nominal where the contingency is indifferent, which the path's tie-break corrects. The bounds
are the chatter and generalization proofs': at most 2 reversals per 100 m, within 0.3 m of the
road where DMPC leaves it.
"""

from __future__ import annotations

import pytest

from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case
from cmpc.sim.loop import simulate

pytestmark = pytest.mark.slow


def test_the_defaults_remove_the_replayed_ripple():
    scenario = from_dict(generalization_case("default", 10.0, "wet_snow", "left"))
    w = scenario.controller_config("cmpc").weights
    assert w.r_slew_contingency_tail > 0 and w.q_contingency_path > 0
    m = simulate(scenario, "cmpc").metrics
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= 0.3, m["max_edge_excess_m"]
    assert m["steer_reversals_per_100m"] <= 2.0, m["steer_reversals_per_100m"]
    assert simulate(scenario, "dmpc").metrics["max_edge_excess_m"] > 0.3  # the case still tests preparation
