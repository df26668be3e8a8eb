"""Steering smoothness (docs/design.md, "Steering smoothness"): the reversal count of the run
metrics, the contingencies' proximal term in both QP forms and in the CVXPY statement, the
stage-0 operating point option, and their scenario-file keys.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cmpc import scenarios
from cmpc.config.controller import ControllerConfig, Horizon, Stage0Steer, Weights
from cmpc.mpc.qp import ContingencyQP, Role
from cmpc.physics.vehicle import VehicleParams
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.sim.metrics import steer_reversals
from cmpc.solvers import BackendSettings, available_backends, make_backend

STEP = math.radians(0.1)  # the reversal threshold of the default vehicle [rad]
HORIZON = Horizon.two_rate()
PARAMS = VehicleParams()
PERIOD = 0.02
TIGHT = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)


# ============================================================================ counting rule
def test_alternating_command_reverses_at_every_interior_step():
    cmd = np.radians(0.2) * (np.arange(12) % 2)  # +-0.2 deg every step
    assert steer_reversals(cmd, STEP) == 10


def test_small_wiggles_ramps_and_holds_do_not_count():
    wiggle = np.radians(0.09) * (np.arange(20) % 2)  # both moves below 0.1 deg
    ramp = np.radians(0.4) * np.arange(20)  # never changes direction
    hold = np.concatenate([np.zeros(5), np.full(5, 0.01), np.zeros(5)])  # a move, a hold, a move
    assert steer_reversals(wiggle, STEP) == 0
    assert steer_reversals(ramp, STEP) == 0
    assert steer_reversals(hold, STEP) == 0  # a hold between two moves breaks the pair


def test_one_spike_is_one_reversal_and_needs_both_moves_large():
    spike = np.zeros(10)
    spike[5] = np.radians(0.3)
    assert steer_reversals(spike, STEP) == 1
    lopsided = np.array([0.0, np.radians(0.3), np.radians(0.25)])  # back by only 0.05 deg
    assert steer_reversals(lopsided, STEP) == 0
    edge = np.array([0.0, STEP, 0.0])  # a move exactly at the threshold is not larger than it
    assert steer_reversals(edge, STEP) == 0
    assert steer_reversals(edge, 0.999 * STEP) == 1


def test_short_series_and_bad_input():
    assert steer_reversals(np.array([]), STEP) == 0
    assert steer_reversals(np.array([0.1, 0.2]), STEP) == 0
    with pytest.raises(ValueError, match="1-D"):
        steer_reversals(np.zeros((3, 2)), STEP)
    with pytest.raises(ValueError, match="threshold"):
        steer_reversals(np.zeros(4), -1.0)
    with pytest.raises(ValueError, match="threshold"):
        steer_reversals(np.zeros(4), math.nan)


def test_run_metrics_count_the_command_series():
    """compute_metrics counts reversals of delta_cmd at a quarter of the slew limit per period,
    per 100 m of progress, and the command's total variation in degrees per 100 m."""
    sc = reference_turn(ice=False)
    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=1.0))
    res = simulate(sc, "dmpc")
    m = res.metrics
    cmd = np.asarray(res.delta_cmd)
    thr = 0.25 * sc.vehicle.delta_rate_max * sc.controller.control_period
    travelled = res.state[-1, 0] - res.state[0, 0]
    assert m["steer_reversals"] == steer_reversals(cmd, thr)
    assert m["steer_reversals_per_100m"] == pytest.approx(m["steer_reversals"] * 100.0 / travelled)
    tv = math.degrees(np.sum(np.abs(np.diff(cmd)))) * 100.0 / travelled
    assert m["steer_tv_deg_per_100m"] == pytest.approx(tv, rel=1e-12)
    assert m["steer_tv_deg_per_100m"] > 0


# ============================================================================ QP term
def _qp(weights: Weights) -> ContingencyQP:
    return ContingencyQP(HORIZON, (Role.NOMINAL, Role.CONTINGENCY), weights, PARAMS, PERIOD)


def _turn(stage_builder):
    return [stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5), stage_builder(HORIZON, PARAMS, mu=0.1, kappa=1 / 16.5)]


def _solve(backend: str, data):
    be = make_backend(backend, settings=TIGHT)
    be.setup(data)
    res = be.solve()
    assert res.status.ok, res.message
    return res


X0 = np.array([0.05, 0.02, -0.01, 0.6])
DPREV = 0.03


@pytest.mark.skipif("riccati" not in available_backends(), reason="the C extension is not built")
@pytest.mark.parametrize("weights", [Weights(), Weights(r_prox_contingency=300.0, prox_stages=3)])
def test_tree_and_flat_forms_reach_the_same_optimum_with_the_term(stage_builder, weights):
    """The riccati backend (tree form) and PIQP (the flat form derived from it) agree."""
    qp = _qp(weights)
    prox_ref = np.random.default_rng(3).normal(scale=0.03, size=(2, HORIZON.n))
    tree = _solve("riccati", qp.update(X0, DPREV, _turn(stage_builder), prox_ref))
    flat = _solve("piqp", qp.update(X0, DPREV, _turn(stage_builder), prox_ref))
    assert abs(tree.z[0] - flat.z[0]) < 1e-6
    assert tree.objective == pytest.approx(flat.objective, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(tree.z, flat.z, atol=1e-4)


def test_cvxpy_statement_agrees_with_the_term(stage_builder):
    """The independent CVXPY statement, with and without the proximal reference, reaches the
    same shared input as cmpc's QP."""
    pytest.importorskip("cvxpy")
    _cvxpy_agrees(stage_builder, Weights(r_prox_contingency=3000.0, prox_stages=5))


def test_cvxpy_statement_agrees_with_the_contingency_tail_price(stage_builder):
    """The same with a price on the contingency's moves past the proximal window."""
    pytest.importorskip("cvxpy")
    _cvxpy_agrees(stage_builder, Weights(r_prox_contingency=3000.0, prox_stages=5, r_slew_contingency_tail=2.0),
                  compare=HORIZON.n)  # the price makes every input determinate: all of them agree


def _cvxpy_agrees(stage_builder, w, compare=6):
    from cmpc.bench.cvxpy_baseline import CvxpyContingencyQP

    qp = _qp(w)
    cq = CvxpyContingencyQP(HORIZON, qp.roles, w, PARAMS, PERIOD)
    stages = _turn(stage_builder)
    prox_ref = np.random.default_rng(5).normal(scale=0.03, size=(2, HORIZON.n))
    d0 = {}
    for ref in (None, prox_ref):
        ours = _solve("piqp", qp.update(X0, DPREV, stages, ref))
        cq.set(X0, DPREV, stages, ref)
        status, theirs, _ = cq.solve()
        assert status == "optimal"
        assert theirs == pytest.approx(ours.z[0], abs=1e-6)
        contingency = qp.unpack(ours.z)["delta"][1]
        d_cvx = np.concatenate(([theirs], cq.problem.var_dict["d1"].value))
        np.testing.assert_allclose(d_cvx[:compare], contingency[:compare], atol=1e-5)
        d0[ref is None] = ours.z[0]
    assert abs(d0[True] - d0[False]) > 1e-4  # the reference made a difference to delta^0


def test_the_term_holds_the_contingency_inputs_at_the_reference(stage_builder):
    """A heavy proximal term pins contingency inputs 1..prox_stages to the reference; the
    contingency's later inputs re-plan around it; without a reference it is absent."""
    stages = _turn(stage_builder)
    x0 = np.zeros(4)
    ref = np.zeros((2, HORIZON.n))
    ref[1, 1:4] = 0.004 + 0.003 * np.arange(3)  # reachable within the slew limit
    free = _qp(Weights(slack_priority=0.0, r_prox_contingency=0.0))  # the paper's prices: slacks as in the setup
    pinned = _qp(Weights(slack_priority=0.0, r_prox_contingency=1e6, prox_stages=3))
    d_free = free.unpack(_solve("piqp", free.update(x0, 0.0, stages, ref)).z)["delta"][1]
    d_pin = pinned.unpack(_solve("piqp", pinned.update(x0, 0.0, stages, ref)).z)["delta"][1]
    np.testing.assert_allclose(d_pin[1:4], ref[1, 1:4], atol=1e-4)
    assert np.max(np.abs(d_free[1:4] - ref[1, 1:4])) > 1e-3  # the term made the difference
    assert np.max(np.abs(d_pin[5:] - d_free[5:])) > 1e-4
    d_none = pinned.unpack(_solve("piqp", pinned.update(x0, 0.0, stages)).z)["delta"][1]
    np.testing.assert_allclose(d_none, d_free, atol=1e-5)  # no reference: the paper's QP


def test_the_term_leaves_dmpc_and_the_nominal_alone(stage_builder):
    """With ``r_prox_dmpc = 0`` (the paper's DMPC) the reference changes nothing of DMPC's QP
    (its term by default: tests/test_shared_prox.py)."""
    dq = ContingencyQP(HORIZON, (Role.NOMINAL,), Weights(r_prox_dmpc=0.0), PARAMS, PERIOD)
    st = [stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5)]
    with_ref = dq.tree(X0, DPREV, st, np.full((1, HORIZON.n), 0.1))
    without = dq.tree(X0, DPREV, st)
    np.testing.assert_array_equal(with_ref.H, without.H)
    np.testing.assert_array_equal(with_ref.h, without.h)


def test_bad_reference_and_weights_are_rejected(stage_builder):
    qp = _qp(Weights())
    with pytest.raises(ValueError, match="prox_ref"):
        qp.update(X0, DPREV, _turn(stage_builder), np.zeros((2, HORIZON.n - 1)))
    bad = np.zeros((2, HORIZON.n))
    bad[1, 3] = np.nan
    with pytest.raises(ValueError, match="prox_ref"):
        qp.update(X0, DPREV, _turn(stage_builder), bad)
    with pytest.raises(ValueError, match="prox_stages"):
        Weights(prox_stages=2.5)
    with pytest.raises(ValueError, match="r_prox_contingency"):
        Weights(r_prox_contingency=-1.0)


# ============================================================================ configuration
def test_stage0_steer_option():
    assert ControllerConfig().stage0_steer is Stage0Steer.LAST_TWO
    assert ControllerConfig(stage0_steer="plan").stage0_steer is Stage0Steer.PLAN
    with pytest.raises(ValueError, match="stage0_steer must be one of 'last_two', 'applied', 'plan'"):
        ControllerConfig(stage0_steer="middle")


def test_scenario_files_read_and_write_the_new_keys():
    sc = reference_turn(ice=True)
    text = scenarios.dumps(sc)
    assert "stage0_steer" not in text and "r_prox" not in text  # defaults are not written
    text = text.replace("[controller]\n", '[controller]\nstage0_steer = "applied"\n', 1)
    text += "\n[controller.weights]\nr_prox_contingency = 300.0\nprox_stages = 4\n"
    read = scenarios.loads(text)
    assert read.controller.stage0_steer is Stage0Steer.APPLIED
    assert (read.controller.weights.r_prox_contingency, read.controller.weights.prox_stages) == (300.0, 4)
    assert scenarios.loads(scenarios.dumps(read)) == read
    with pytest.raises(scenarios.ScenarioError, match="stage0_steer"):
        scenarios.loads(text.replace('"applied"', '"middle"'))
    with pytest.raises(scenarios.ScenarioError, match="prox_stages"):
        scenarios.loads(text.replace("prox_stages = 4", "prox_stages = 2.5"))


def test_cvxpy_statement_refuses_options_it_does_not_write():
    pytest.importorskip("cvxpy")
    from cmpc.bench.cvxpy_baseline import CvxpyContingencyQP

    for kwargs in ({"r_move_change": 1.0},):
        name = next(iter(kwargs))
        with pytest.raises(ValueError, match=f"Weights.{name} must be 0 here"):
            CvxpyContingencyQP(HORIZON, (Role.NOMINAL, Role.CONTINGENCY), Weights(**kwargs), PARAMS, PERIOD)


# ============================================================================ averaged linearization
def _spy_on_stages(ctrl):
    """Record the plans every predict step linearizes about."""
    seen = []
    original = ctrl.predictor.stages

    def stages(plans, delta0=None):
        seen.append(tuple(plans))
        return original(plans, delta0)

    ctrl.predictor.stages = stages
    return seen


@pytest.mark.parametrize("average", [True, False])
def test_linearization_point_is_the_mean_of_the_last_two_plans_shifted(average):
    """With ``average_linearization`` the stages of step k are linearized about the mean of the
    plans of steps k-1 and k-2, both shifted to step k's time; without, about step k-1's."""
    from cmpc.mpc.controller import CMPCController

    sc = reference_turn(ice=True)
    cfg = dataclasses.replace(sc.controller, average_linearization=average)
    ctrl = CMPCController(cfg, sc.road, sc.speed, sc.vehicle)
    seen = _spy_on_stages(ctrl)
    state = np.array([40.0, 0.3, 0.01, 5.0, 0.02, 0.01])
    kept = []
    for k in range(3):
        t = 0.02 * k
        state = state + np.array([0.1, 0.0, 0.0, 0.0, 0.0, 0.0])
        ctrl.step(state, t)
        kept.append(ctrl.plans)
    used = seen[-1]  # the third step's one linearization
    shift = lambda plans: [ctrl.predictor.shift(p, 0.04, state) for p in plans]  # noqa: E731
    last, before = shift(kept[1]), shift(kept[0])
    for j, p in enumerate(used):
        want_x = 0.5 * (last[j].x + before[j].x) if average else last[j].x
        want_d = 0.5 * (last[j].delta + before[j].delta) if average else last[j].delta
        np.testing.assert_allclose(p.x, want_x, rtol=0, atol=1e-14)
        np.testing.assert_allclose(p.delta, want_d, rtol=0, atol=1e-14)
    if average:  # the two plans differ, so the mean is not either of them
        assert np.max(np.abs(last[1].delta - before[1].delta)) > 1e-6


def test_averaging_is_constant_on_a_period_two_alternation():
    """The mean of two alternating plans is the same at every step: the loop plan ->
    linearization -> plan of docs/design.md, "Steering smoothness", has nothing to feed on."""
    from cmpc.mpc.plan import mean_plan as _mean_plan
    from cmpc.mpc.plan import Plan

    n = 5
    t = np.linspace(0, 1, n + 1)

    def plan(sign):
        return Plan(0.0, t, sign * np.ones((n + 1, 4)), sign * np.ones(n), np.arange(n + 1.0),
                    np.zeros(n), np.zeros(n), np.zeros(n), 0.25)

    a, b = plan(1.0), plan(-1.0)
    np.testing.assert_array_equal(_mean_plan(a, b).x, _mean_plan(b, a).x)
    np.testing.assert_array_equal(_mean_plan(a, b).delta, np.zeros(n))


def test_average_linearization_option():
    assert ControllerConfig().average_linearization is True
    with pytest.raises(ValueError, match="average_linearization must be true or false"):
        ControllerConfig(average_linearization=1)
    text = scenarios.dumps(reference_turn(ice=False)).replace(
        "[controller]\n", "[controller]\naverage_linearization = false\n", 1)
    assert scenarios.loads(text).controller.average_linearization is False
