"""The contingency's first stages in closed loop (slow; docs/design.md, "The contingency's first stages").

Two cases off the generalization suite's grid, a left-handed and a right-handed mirror of the
same mechanism: the car already turns at about the yaw rate the contingency's friction allows,
so the contingency's stability envelope is violated at the measured state. With its priority
price on the 20 ms stages (``stab_priority_start = 0``) that envelope made ``delta^0`` a deadbeat
feedback on the measured yaw rate and rear slip, which chattered at the slew limit: measured 7
reversals (2.87 per 100 m) on the first case and 3 (2.51 per 100 m) on the second. With the
default the stability slack keeps the paper's price there (measured: no reversal above 0.1 deg
in either; above 0.05 deg 0 and 1, DMPC's 1 and 0). The bounds are the chatter and
generalization proofs': at most 2 reversals per 100 m, CMPC within 0.3 m of the road where DMPC
leaves it, and over the two cases CMPC's reversals above 0.05 deg no more than twice DMPC's (per
case the second has 1 where DMPC has none).
"""

from __future__ import annotations

import pytest

from cmpc.scenarios import from_dict
from cmpc.scenarios.generalization import generalization_case
from cmpc.sim.loop import simulate

from chatter_proof import assert_case_holds, small_reversals

pytestmark = pytest.mark.slow

CASES = [("default", 10.41, (0.49, 0.17), "left"), ("audi_tts", 7.5, (0.7, 0.3), "right")]  # found off the grid


@pytest.fixture(scope="module")
def runs():
    out = {}
    for case in CASES:
        scenario = from_dict(generalization_case(*case))
        assert scenario.controller_config("cmpc").weights.stab_priority_start == pytest.approx(0.2)
        out[case] = (simulate(scenario, "cmpc"), simulate(scenario, "dmpc"))
    return out


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[3]}")
def test_the_contingency_does_not_chatter_where_its_envelope_is_already_violated(runs, case):
    assert_case_holds(*runs[case])


def test_small_reversals_at_most_twice_dmpcs_over_the_cases(runs):
    ours = sum(small_reversals(c) for c, _ in runs.values())
    theirs = sum(small_reversals(d) for _, d in runs.values())
    assert ours <= 2 * theirs, (ours, theirs)
