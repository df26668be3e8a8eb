"""The price on a contingency's moves past the proximal window, in closed loop (slow;
docs/design.md, "The contingency's tail").

The default vehicle at 10 m/s on wet with a snow patch: with the defaults CMPC's command replays
a ripple of its contingency's plan (2.9 reversals per 100 m, 10 above 0.05 deg, measured), which
the shift brings in from the contingency's free long-stage inputs. With
``r_slew_contingency_tail`` those inputs are determinate and the ripple is gone (measured: 0
reversals, 0 above 0.05 deg, steer TV 12.8 -> 7.9 deg/100 m). The bounds are the chatter proof's:
at most 2 per 100 m, and reversals above 0.05 deg at most twice DMPC's.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case
from cmpc.sim.loop import simulate
from cmpc.sim.metrics import steer_reversals

pytestmark = pytest.mark.slow


def _small_reversals(result) -> int:
    return int(steer_reversals(np.asarray(result.delta_cmd), math.radians(0.05)))


def test_the_tail_price_removes_the_replayed_ripple():
    doc = generalization_case("default", 10.0, "wet_snow", "left")
    doc.setdefault("controller", {}).setdefault("weights", {})["r_slew_contingency_tail"] = 1.0
    scenario = from_dict(doc)
    assert scenario.controller_config("cmpc").weights.r_slew_contingency_tail == 1.0
    cmpc = simulate(scenario, "cmpc")
    dmpc = simulate(scenario, "dmpc")
    m = cmpc.metrics
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= 0.3, m["max_edge_excess_m"]
    assert m["steer_reversals_per_100m"] <= 2.0, m["steer_reversals_per_100m"]
    assert _small_reversals(cmpc) <= 2 * _small_reversals(dmpc), (_small_reversals(cmpc), _small_reversals(dmpc))
    assert dmpc.metrics["max_edge_excess_m"] > 0.3  # the case still tests preparation
