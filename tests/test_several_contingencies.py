"""Several contingencies on the iced turn (slow; docs/design.md, "Several contingencies").

Copies of a contingency weigh its cost more (three copies: three times) but hardly move the
line, which its constraints decide: the ice contingency three times drives within 1e-3 m of it
once in min e (measured; the commands within 1.0e-3 rad). A milder second contingency should not undo
the preparation for the first; today it does (docs/design.md: 1.90 m past the edge with 0.1 and
0.2), which the strict expected failure keeps in view.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmpc.config.controller import Contingency
from cmpc.mpc.factory import make_controller
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate

pytestmark = pytest.mark.slow


def _run(mus):
    scenario = reference_turn(ice=True)
    base = scenario.controller_config("cmpc")
    config = dataclasses.replace(base, contingencies=tuple(Contingency(mu=m, name=f"c{i}") for i, m in enumerate(mus)))
    return simulate(scenario, make_controller(config, scenario.road, scenario.speed, scenario.vehicle))


def test_copies_of_a_contingency_drive_as_one():
    one, three = _run((0.1,)), _run((0.1, 0.1, 0.1))
    for r in (one, three):
        assert r.metrics["completed"] and r.metrics["solver_failures"] == 0
    assert three.metrics["min_e_m"] == pytest.approx(one.metrics["min_e_m"], abs=0.01)
    assert three.metrics["max_edge_excess_m"] == pytest.approx(one.metrics["max_edge_excess_m"], abs=0.01)
    n = min(one.delta_cmd.size, three.delta_cmd.size)
    assert np.max(np.abs(one.delta_cmd[:n] - three.delta_cmd[:n])) < 5e-3  # rad (measured 1.0e-3)


@pytest.mark.xfail(strict=True, reason="a milder second contingency weakens the swing (docs/design.md, 'Several contingencies')")
def test_a_milder_second_contingency_keeps_the_preparation_for_ice():
    r = _run((0.1, 0.2))
    assert r.metrics["max_edge_excess_m"] <= 0.3
