"""The controller's step profile (``cmpc bench --profile``): it records phases, changes nothing."""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from cmpc.mpc.controller import CMPCController
from cmpc.mpc.profile import PHASES, StepProfile
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate


def _run(profile: bool):
    sc = reference_turn(ice=True)
    sc = replace(sc, sim=replace(sc.sim, t_max=0.2, plan_every=0))
    ctrl = CMPCController(sc.controller_config("cmpc"), sc.road, sc.speed, sc.vehicle)
    prof = ctrl.enable_profile() if profile else None
    return simulate(sc, ctrl), prof, ctrl


def test_profile_records_every_phase_and_changes_no_command():
    plain, _, _ = _run(False)
    timed, prof, ctrl = _run(True)
    np.testing.assert_array_equal(timed.delta_cmd, plain.delta_cmd)
    assert len(prof.steps) == timed.t_ctrl.size
    for rec, step_ms in zip(prof.steps, timed.step_ms):
        assert all(rec[k] > 0 for k in PHASES)  # every phase ran (one solve a step after the first)
        assert rec["other"] >= 0
        assert abs(sum(rec[k] for k in PHASES) + rec["other"] - rec["step"]) < 1e-12
        assert rec["step"] * 1e3 == step_ms
        assert 0 < rec["step_cpu"] <= rec["step"] + 1e-4  # a thread's CPU time within its wall time
    p50 = prof.p50_ms()
    assert set(p50) == set(PHASES) | {"other", "step", "step_cpu"}
    ctrl.disable_profile()
    assert ctrl.profile is None and ctrl.predictor.profile is None


def test_empty_profile_has_no_medians():
    assert StepProfile().p50_ms() == {}


def test_cpu_time_is_optional_in_a_profile():
    prof = StepProfile()
    prof.add("solve", 0.001)
    prof.end_step(0.002)
    assert set(prof.p50_ms()) == set(PHASES) | {"other", "step"}
    prof.end_step(0.001, 0.0009)
    assert "step_cpu" not in prof.p50_ms()  # not every step has it
