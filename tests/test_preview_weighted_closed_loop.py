"""The horizon rule with the contingency weighted, in closed loop (slow; docs/design.md,
"Sequential linearization and the horizon rule").

One 10 m/s snow/ice turn of the generalization suite (the Audi TTS, right), where the default
controller leaves the road by 1.08 m with 26.9 reversals per 100 m: with ``preview_multiple = 2``
and ``contingency_probability = [0.9]`` CMPC was measured on the road with 1.1. The bounds are the
generalization proof's (0.3 m, 2 reversals per 100 m); the horizon must have grown for the test
to mean anything.
"""

from __future__ import annotations

import dataclasses

import pytest

from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case
from cmpc.sim.loop import build_controller, simulate

pytestmark = pytest.mark.slow


def test_audi_10_mps_snow_ice_stays_on_the_road_with_the_longer_horizon_and_the_weight():
    sc = from_dict(generalization_case("audi_tts", 10.0, "snow_ice", "right"))
    base = sc.controller_config("cmpc")
    # The combination as measured: the paper's absolute slack prices (the contingencies' relative
    # slacks, now the default, are docs/design.md's "The contingency's reach").
    cfg = dataclasses.replace(base, preview_multiple=2.0, contingency_probability=(0.9,),
                              weights=dataclasses.replace(base.weights, slack_priority=0.0))
    ctrl = build_controller(cfg, sc)
    assert ctrl.config.horizon.n > sc.controller.horizon.n  # 12.2 s covers 1.2 of the need here
    m = simulate(sc, ctrl).metrics
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= 0.3, m["max_edge_excess_m"]
    assert m["steer_reversals_per_100m"] <= 2.0, m["steer_reversals_per_100m"]
