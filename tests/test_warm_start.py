"""The solver's warm start in closed loop (slow; docs/design.md, "Peers and the step profile", warm start).

The riccati backend starts each solve from the controller's previous plan shifted in time and
from the last solve's multipliers. Two
solutions within the solver's tolerances differ by about 1e-8 rad in the shared command, and the
warm start is the default only because the formulation leaves no direction flat enough for that
to move the next step's linearization: the iced turn, DMPC and CMPC, driven with the cold and the
warm start must give the same outcome (measured: every metric within 1e-4), and the warm start
must save iterations (measured on CMPC: 12.8 against 9.0 a step on average, DMPC 12.3 against 6.4).
"""

from __future__ import annotations

import numpy as np
import pytest

from cmpc.mpc.factory import make_controller
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.solvers.riccati_backend import RiccatiBackend

pytestmark = pytest.mark.slow


def _cold(backend):
    assert isinstance(backend, RiccatiBackend) and backend.supports_warm_start  # the default
    backend.warm_start = False
    return backend


@pytest.fixture(scope="module", params=["cmpc", "dmpc"])
def runs(request):
    scenario = reference_turn(ice=True)
    config = scenario.controller_config(request.param)
    assert config.backend == "riccati"
    warm = simulate(scenario, make_controller(config, scenario.road, scenario.speed, scenario.vehicle))
    cold = simulate(
        scenario, make_controller(config, scenario.road, scenario.speed, scenario.vehicle, backend_wrapper=_cold)
    )
    return request.param, warm, cold


def test_the_warm_start_keeps_the_outcome(runs):
    kind, warm, cold = runs
    for m in (warm.metrics, cold.metrics):
        assert m["completed"] and m["solver_failures"] == 0
    for key in ("max_edge_excess_m", "max_abs_e_m", "min_e_m"):
        assert warm.metrics[key] == pytest.approx(cold.metrics[key], abs=1e-3), key
    assert warm.metrics["steer_reversals"] == cold.metrics["steer_reversals"]
    assert warm.metrics["steer_tv_deg_per_100m"] == pytest.approx(cold.metrics["steer_tv_deg_per_100m"], rel=1e-3)
    n = min(warm.delta_cmd.size, cold.delta_cmd.size)
    assert np.max(np.abs(np.asarray(warm.delta_cmd[:n]) - np.asarray(cold.delta_cmd[:n]))) < 1e-5  # rad (measured 7.8e-7)
    if kind == "dmpc":
        assert warm.metrics["max_edge_excess_m"] > 1.0  # DMPC still leaves the iced road


def test_the_warm_start_saves_iterations(runs):
    _, warm, cold = runs
    assert np.mean(warm.iterations) < np.mean(cold.iterations) - 2.0, (np.mean(warm.iterations), np.mean(cold.iterations))
