"""Sequential linearization within a step (docs/design.md, "Sequential linearization"): the
passes stop on convergence or on the time budget, the command is the last successful QP's
shared delta^0, a failed later pass keeps the one before, and the option's checks and key.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from cmpc import scenarios
from cmpc.config.controller import DEFAULT_PREVIEW_MULTIPLE, Contingency, ControllerConfig
from cmpc.mpc import controller as controller_module
from cmpc.mpc.controller import CMPCController
from cmpc.physics.vehicle import GRAVITY
from cmpc.scenarios.scenario import reference_turn
from cmpc.solvers import SolveResult, SolveStatus

SCENARIO = reference_turn(ice=True)


def _controller(**options) -> CMPCController:
    cfg = dataclasses.replace(SCENARIO.controller_config("cmpc"), **options)
    return CMPCController(cfg, SCENARIO.road, SCENARIO.speed, SCENARIO.vehicle)


def _state(s: float, e: float = 0.0) -> np.ndarray:
    return np.array([s, e, 0.0, 5.0, 0.0, 0.0])


def _drive(ctrl: CMPCController, steps: int, e: float = 0.0):
    """Steps along the straight before the turn (the car where the plan puts it); the outputs."""
    outs = []
    for i in range(steps):
        outs.append(ctrl.step(_state(0.1 * i, e), 0.02 * i))
    return outs


def test_one_pass_a_step_by_default():
    assert ControllerConfig().sqp_iterations == 1
    outs = _drive(_controller(), 4)
    assert outs[0].passes == 5  # the first step runs init_iterations
    assert [o.passes for o in outs[1:]] == [1, 1, 1]


def test_passes_stop_early_once_the_plans_stop_changing():
    # The paper's slack prices, where the passes were measured to converge. With the default
    # relative contingency slacks the second step's passes did not settle within 30 here
    # (docs/design.md, "Sequential linearization and the horizon rule"): SQP stays opt-in.
    paper = dataclasses.replace(SCENARIO.controller_config("cmpc").weights, slack_priority=0.0)
    ctrl = _controller(sqp_iterations=30, sqp_budget=10.0, weights=paper)
    changes = []
    original = controller_module._plan_change

    def record(new, old):
        changes.append(original(new, old))
        return changes[-1]

    controller_module._plan_change = record
    try:
        outs = _drive(ctrl, 6, e=0.3)  # off the centerline: the plans have something to change
    finally:
        controller_module._plan_change = original
    later = [o.passes for o in outs[1:]]
    assert all(1 <= p < 30 for p in later), later
    # Each step's last pass is the one within both tolerances.
    ends = np.cumsum(later) - 1
    for i in ends:
        d_steer, d_e = changes[i]
        assert d_steer <= math.radians(ctrl.config.sqp_tolerance_deg) and d_e <= ctrl.config.sqp_tolerance_m
    # With zero tolerances every pass runs.
    zero = _controller(sqp_iterations=4, sqp_budget=10.0, sqp_tolerance_deg=0.0, sqp_tolerance_m=0.0)
    assert [o.passes for o in _drive(zero, 3, e=0.3)[1:]] == [4, 4]


def test_budget_bounds_the_passes():
    """No pass starts that would end after the budget, by the last pass's duration."""
    delay = 0.006  # [s] added to every pass, so that the budget binds whatever the machine's speed

    def slow(ctrl):
        solve_once = ctrl._solve_once

        def wrapped(*args):
            time.sleep(delay)
            return solve_once(*args)

        ctrl._solve_once = wrapped
        return ctrl

    zero = {"sqp_tolerance_deg": 0.0, "sqp_tolerance_m": 0.0}
    tight = slow(_controller(sqp_iterations=10, sqp_budget=2.5 * delay, **zero))
    outs = _drive(tight, 4, e=0.3)[1:]
    assert all(1 <= o.passes <= 2 for o in outs), [o.passes for o in outs]
    tiny = slow(_controller(sqp_iterations=10, sqp_budget=1e-6, **zero))
    assert [o.passes for o in _drive(tiny, 3, e=0.3)[1:]] == [1, 1]  # one pass always runs
    loose = slow(_controller(sqp_iterations=3, sqp_budget=10.0, **zero))
    assert [o.passes for o in _drive(loose, 3, e=0.3)[1:]] == [3, 3]


def test_the_command_is_the_last_passes_shared_first_steer():
    ctrl = _controller(sqp_iterations=6, sqp_budget=10.0)
    made = []
    plans_from = ctrl._plans_from

    def record(*args):
        made.append(plans_from(*args))
        return made[-1]

    ctrl._plans_from = record
    ctrl.step(_state(0.0, 0.3), 0.0)
    for i in range(1, 5):
        out = ctrl.step(_state(0.1 * i, 0.3), 0.02 * i)
        assert out.passes >= 1 and not out.fallback and out.status.ok
        assert out.plans is made[-1]  # the last pass's plans, nothing mixed in
        shared = {float(p.delta[0]) for p in out.plans}
        assert len(shared) == 1  # delta^0 is one variable of the QP
        assert out.delta == pytest.approx(shared.pop(), abs=1e-12)


class _FailSecond:
    """A backend that fails every second solve of a step (the later passes)."""

    def __init__(self, inner):
        self.inner, self.calls = inner, 0
        self.supports_warm_start = getattr(inner, "supports_warm_start", False)

    def setup(self, qp):
        self.inner.setup(qp)

    def update(self, qp):
        self.inner.update(qp)

    def solve(self, warm_start=None):
        self.calls += 1
        if self.calls > 5 and self.calls % 2 == 1:  # the second pass of every step after the first
            return SolveResult(SolveStatus.MAX_ITERATIONS, None, float("nan"), 1, 0.0, message="injected")
        return self.inner.solve(warm_start=warm_start)


def test_a_failed_later_pass_keeps_the_pass_before():
    ctrl = _controller(sqp_iterations=4, sqp_budget=10.0, sqp_tolerance_deg=0.0, sqp_tolerance_m=0.0)
    ctrl.set_backend_wrapper(_FailSecond)
    outs = _drive(ctrl, 4, e=0.3)[1:]
    assert all(o.passes == 2 and o.status.ok and not o.fallback for o in outs)
    assert ctrl.failed_passes == 3 and ctrl.failures == 0
    for o in outs:
        assert o.delta == pytest.approx(float(o.plans[0].delta[0]), abs=1e-12)


def test_sqp_options_are_checked_and_read_from_a_file():
    for bad, match in (({"sqp_iterations": 0}, "sqp_iterations"), ({"sqp_iterations": 2.0}, "sqp_iterations"),
                       ({"sqp_budget": 0.0}, "sqp_budget"), ({"sqp_tolerance_deg": -1.0}, "sqp_tolerance_deg"),
                       ({"sqp_tolerance_m": math.nan}, "sqp_tolerance_m")):
        with pytest.raises(ValueError, match=match):
            ControllerConfig(**bad)
    with pytest.raises(ValueError, match="sqp_iterations = 3 is for the steering MPC"):
        ControllerConfig(longitudinal=True, sqp_iterations=3)
    text = scenarios.dumps(SCENARIO).replace(
        "[controller]\n", "[controller]\nsqp_iterations = 4\nsqp_budget = 0.008\n", 1)
    cfg = scenarios.loads(text).controller
    assert cfg.sqp_iterations == 4 and cfg.sqp_budget == 0.008
    with pytest.raises(scenarios.ScenarioError, match="sqp_iterations"):
        scenarios.loads(text.replace("sqp_iterations = 4", "sqp_iterations = 0"))
    options = {"sqp_iterations": 5, "sqp_tolerance_deg": 0.02, "sqp_tolerance_m": 0.05, "sqp_budget": 0.004,
               "preview_multiple": 2.5}
    written = dataclasses.replace(SCENARIO, controller=dataclasses.replace(SCENARIO.controller, **options))
    back = scenarios.loads(scenarios.dumps(written)).controller
    assert {k: getattr(back, k) for k in options} == options


# ============================================================================ the horizon rule
def test_preview_rule_appends_long_stages_until_the_horizon_covers_k_needs():
    cfg = ControllerConfig(nominal_mu=0.25, contingencies=(Contingency(0.1),), preview_multiple=2.0)
    paper = cfg.horizon
    assert cfg.with_preview(5.0) is cfg  # 12.2 s covers 2 x 25.5 m at 5 m/s already
    for v in (10.0, 15.0):
        h = cfg.with_preview(v).horizon
        need = v * v / (0.1 * GRAVITY)  # the lowest friction of any trajectory rules
        assert v * h.length >= 2.0 * need > v * (h.length - paper.dts[-1])  # the fewest stages that do
        assert h.dts[:paper.n] == paper.dts and set(h.dts[paper.n:]) == {paper.dts[-1]}
        assert h.holds[paper.n:] == (paper.holds[-1],) * (h.n - paper.n)
    off = ControllerConfig(contingencies=(Contingency(0.1),), preview_multiple=0.0)
    assert off.with_preview(15.0).horizon == paper
    default = ControllerConfig(contingencies=(Contingency(0.1),))  # the rule with k = 2
    assert default.preview_multiple is None and default.horizon_rule_multiple == DEFAULT_PREVIEW_MULTIPLE == 2.0
    assert default.with_preview(5.0) is default  # the reference turn keeps the paper's horizon
    assert default.with_preview(15.0).horizon == cfg.with_preview(15.0).horizon
    longitudinal = ControllerConfig(contingencies=(Contingency(0.1),), longitudinal=True)
    assert longitudinal.horizon_rule_multiple == 0.0 and longitudinal.with_preview(15.0) is longitudinal
    assert dataclasses.replace(default, longitudinal=True).horizon_rule_multiple == 0.0
    with pytest.raises(ValueError, match="preview_multiple"):
        ControllerConfig(preview_multiple=-1.0)
    with pytest.raises(ValueError, match="speed"):
        cfg.with_preview(0.0)
    with pytest.raises(ValueError, match="preview_multiple = 2 is for the steering MPC"):
        ControllerConfig(longitudinal=True, preview_multiple=2.0)


def test_the_controller_applies_the_rule_at_the_top_speed():
    fast = _controller(preview_multiple=3.0)  # 3 x 25.5 m at 5 m/s needs 15.3 s
    assert fast.config.horizon.length >= 3.0 * 5.0 / (0.1 * GRAVITY) > SCENARIO.controller.horizon.length
    assert fast.qp.N == fast.config.horizon.n == len(fast.predictor.node_times) - 1
    out = _drive(fast, 2)[-1]
    assert out.status.ok and len(out.plans[1].t) == fast.config.horizon.n + 1


def test_the_passes_keep_the_proximal_reference_of_the_first():
    """The trust region stays about the step's start: every pass of a step has one reference."""
    ctrl = _controller(sqp_iterations=3, sqp_budget=10.0, sqp_tolerance_deg=0.0, sqp_tolerance_m=0.0)
    refs = []
    update = ctrl.qp.update

    def record(x0, delta_prev, stages, prox_ref=None, *rest):
        refs.append(np.array(prox_ref))
        return update(x0, delta_prev, stages, prox_ref, *rest)

    ctrl.qp.update = record
    ctrl.step(_state(0.0, 0.3), 0.0)
    refs.clear()
    out = ctrl.step(_state(0.1, 0.3), 0.02)
    assert out.passes == 3 and len(refs) == 3
    np.testing.assert_array_equal(refs[1], refs[0])
    np.testing.assert_array_equal(refs[2], refs[0])
    assert not np.allclose(refs[0], np.stack([p.delta for p in out.plans]))  # the plans did move
