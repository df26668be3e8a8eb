"""The shared input's proximal term at its default size in closed loop (slow; docs/design.md,
"The shared input's proximal term", its size).

Two suite turns on snow/ice where, with the term at 1e5 /rad^2, the command dipped by 0.08-0.30
deg for one step whenever the contingency's front-slip slack at its first long node switched off:
measured 2 and 3 reversals above 0.05 deg where DMPC has none. At the default, 1e6, measured 0 in
both. The bounds are the chatter proof's: CMPC within 0.3 m of the road where DMPC leaves it, at
most 2 reversals per 100 m, and its reversals above 0.05 deg no more than twice DMPC's, per case.
"""

from __future__ import annotations

import pytest

from cmpc.campaigns.reproduce import run_many
from cmpc.config.controller import Weights
from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case

from chatter_proof import assert_case_holds, small_reversals

pytestmark = pytest.mark.slow

CASES = [("audi_tts", 10.0, "snow_ice", "left"), ("default", 15.0, "snow_ice", "right")]


@pytest.fixture(scope="module")
def runs():
    jobs = []
    for case in CASES:
        scenario = from_dict(generalization_case(*case))
        assert scenario.controller_config("cmpc").weights.r_prox_shared == Weights().r_prox_shared == 1e6
        jobs += [(scenario, "cmpc"), (scenario, "dmpc")]
    results = run_many(jobs, workers=2)
    return {case: (results[2 * i], results[2 * i + 1]) for i, case in enumerate(CASES)}


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]:g}-{c[3]}")
def test_no_single_step_dips_where_a_contingency_slack_switches(runs, case):
    cmpc, dmpc = runs[case]
    assert_case_holds(cmpc, dmpc)
    assert small_reversals(cmpc) <= 2 * small_reversals(dmpc), (small_reversals(cmpc), small_reversals(dmpc))
