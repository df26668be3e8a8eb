"""The generalization suite in closed loop (slow): the issue's proof on the CI subset.

Three cases of the suite (:func:`cmpc.scenarios.generalization.ci_subset`: every vehicle, speed
and friction pair once, both directions), DMPC and CMPC. The proof asks, in every case: DMPC
leaves the road (the case tests preparation), CMPC stays within 0.3 m of it, and neither
reverses its command more than 2 times per 100 m. The bounds are the issue's. Where today's
controller does not meet one, the test is a strict xfail with the measured number (docs/design.md,
"The generalization suite"): it fails the day the controller meets the bound, so that the mark
is removed then.
"""

from __future__ import annotations

import pytest

from cmpc.campaigns.reproduce import run_many
from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import ci_subset, generalization_case

pytestmark = pytest.mark.slow

EDGE_BOUND_M = 0.3  # [m] CMPC within 0.3 m of the road (the proof)
REVERSAL_BOUND = 2.0  # reversals per 100 m (the proof)

CASES = {f"{c['vehicle']}-{c['speed']:g}-{c['pair']}-{c['direction']}": c for c in ci_subset()}

# Measured on the controller of this branch (shared 2-core AMD EPYC; docs/design.md, "The
# generalization suite"): where the proof does not hold yet.
_EDGE_FAILS: dict[str, str] = {}
_REVERSAL_FAILS: dict[tuple[str, str], str] = {}


@pytest.fixture(scope="module")
def runs():
    jobs = [(from_dict(generalization_case(**c)), k) for c in CASES.values() for k in ("dmpc", "cmpc")]
    results = run_many(jobs, workers=2)
    keys = [(name, k) for name in CASES for k in ("dmpc", "cmpc")]
    return {key: r.metrics for key, r in zip(keys, results)}


def _mark(reason: str | None):
    return () if reason is None else (pytest.mark.xfail(strict=True, reason=f"measured: {reason}"),)


@pytest.mark.parametrize("name", list(CASES))
def test_dmpc_leaves_the_road(runs, name):
    m = runs[(name, "dmpc")]
    assert m["completed"]
    assert m["max_edge_excess_m"] > EDGE_BOUND_M, m["max_edge_excess_m"]


@pytest.mark.parametrize("name", [pytest.param(n, marks=_mark(_EDGE_FAILS.get(n))) for n in CASES])
def test_cmpc_stays_within_0_3_m_of_the_road(runs, name):
    m = runs[(name, "cmpc")]
    assert m["completed"] and m["solver_failures"] == 0
    assert m["max_edge_excess_m"] <= EDGE_BOUND_M, m["max_edge_excess_m"]


@pytest.mark.parametrize("name, controller", [
    pytest.param(n, k, marks=_mark(_REVERSAL_FAILS.get((n, k)))) for n in CASES for k in ("dmpc", "cmpc")
])
def test_at_most_2_reversals_per_100_m(runs, name, controller):
    m = runs[(name, controller)]
    assert m["steer_reversals_per_100m"] <= REVERSAL_BOUND, m["steer_reversals_per_100m"]


def test_the_widened_hairpin_has_a_line_cmpc_takes_and_dmpc_misses():
    """The 5 m/s dry/wet turn (R 3.7 m), whose road the steer-rate rule widens: before the rule
    no line the 20 deg/s steer allows fitted it and CMPC left it by 0.72 m (this vehicle)."""
    doc = generalization_case("me227_gti", 5.0, "dry_wet", "right")
    assert "widened for the steer rate" in doc["description"]
    dmpc, cmpc = (r.metrics for r in run_many([(from_dict(doc), k) for k in ("dmpc", "cmpc")], workers=2))
    assert dmpc["completed"] and dmpc["max_edge_excess_m"] > EDGE_BOUND_M, dmpc["max_edge_excess_m"]
    assert cmpc["completed"] and cmpc["solver_failures"] == 0
    assert cmpc["max_edge_excess_m"] <= EDGE_BOUND_M, cmpc["max_edge_excess_m"]
    for m in (dmpc, cmpc):
        assert m["steer_reversals_per_100m"] <= REVERSAL_BOUND, m["steer_reversals_per_100m"]


# Turns of other angles by the same rule (docs/design.md, "Turns of other angles"): CMPC holds
# 60 and 110 deg on snow/ice; at 135 deg it leaves the road (a strict xfail with the measured
# number: it fails the day the controller holds the turn).
ANGLE_CASES = {
    "60deg": (("default", 5.0, "snow_ice", "left", 60.0), None),
    "110deg": (("audi_tts", 5.0, "snow_ice", "right", 110.0), None),
    "135deg": (("default", 10.0, "snow_ice", "left", 135.0), "2.08 m past the edge on 2026-12-25 (1.64 m with r_prox_shared 1e5)"),
}


@pytest.fixture(scope="module")
def angle_runs():
    jobs = [(from_dict(generalization_case(*args)), k) for args, _ in ANGLE_CASES.values() for k in ("dmpc", "cmpc")]
    results = run_many(jobs, workers=2)
    keys = [(name, k) for name in ANGLE_CASES for k in ("dmpc", "cmpc")]
    return {key: r.metrics for key, r in zip(keys, results)}


@pytest.mark.parametrize("name", [pytest.param(n, marks=_mark(fail)) for n, (_, fail) in ANGLE_CASES.items()])
def test_turns_of_other_angles_dmpc_leaves_and_cmpc_holds(angle_runs, name):
    dmpc, cmpc = angle_runs[(name, "dmpc")], angle_runs[(name, "cmpc")]
    assert dmpc["completed"] and dmpc["max_edge_excess_m"] > EDGE_BOUND_M, dmpc["max_edge_excess_m"]
    assert cmpc["completed"] and cmpc["solver_failures"] == 0
    assert cmpc["max_edge_excess_m"] <= EDGE_BOUND_M, cmpc["max_edge_excess_m"]
