"""The proximal term on the shared input and the quadratic parts of the slack prices
(docs/design.md, "Steering smoothness", "The shared input's proximal term"): both QP forms,
the CVXPY statement, what each term does to a solution, DMPC's own term, and the file keys.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from cmpc import scenarios
from cmpc.config.controller import Horizon, Weights
from cmpc.mpc.qp import ContingencyQP, Role
from cmpc.physics.vehicle import VehicleParams
from cmpc.scenarios.scenario import reference_turn
from cmpc.solvers import BackendSettings, available_backends, make_backend

HORIZON = Horizon.two_rate()
PARAMS = VehicleParams()
PERIOD = 0.02
TIGHT = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)
X0 = np.array([0.05, 0.02, -0.01, 0.6])
DPREV = 0.03
# A yaw rate far above the ice's mu g / ux (0.196 rad/s at 5 m/s): the stability slack is active.
SPINNING = np.array([0.0, 0.4, 0.0, 0.0])


def _qp(weights: Weights, roles=(Role.NOMINAL, Role.CONTINGENCY)) -> ContingencyQP:
    return ContingencyQP(HORIZON, roles, weights, PARAMS, PERIOD)


def _turn(stage_builder):
    return [stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5), stage_builder(HORIZON, PARAMS, mu=0.1, kappa=1 / 16.5)]


def _solve(backend: str, data):
    be = make_backend(backend, settings=TIGHT)
    be.setup(data)
    res = be.solve()
    assert res.status.ok, res.message
    return res


def _ref(seed: int) -> np.ndarray:
    return np.random.default_rng(seed).normal(scale=0.03, size=(2, HORIZON.n))


@pytest.mark.skipif("riccati" not in available_backends(), reason="the C extension is not built")
@pytest.mark.parametrize("weights", [
    Weights(r_prox_shared=1e5),
    Weights(r_prox_shared=3e4, prox_stages=0),
    Weights(w_stab_quad=1e3, w_env_quad=1e3, w_steer_quad=1e6),
    Weights(slack_priority=10.0, slack_priority_scope="contingencies", slack_floor=1.0),
])
@pytest.mark.parametrize("x0", [X0, SPINNING])
def test_tree_and_flat_forms_reach_the_same_optimum(stage_builder, weights, x0):
    """The riccati backend (tree form) and the flat form derived from it agree. The flat form is
    solved by PIQP and Clarabel and the one with the lower objective is the reference: with the
    default shared proximal term (1e6 /rad^2) PIQP stops 3e-6 above the optimum Riccati and
    Clarabel reach on one of these QPs, 1.3e-4 away in three slack entries."""
    qp = _qp(weights)
    tree = _solve("riccati", qp.update(x0, DPREV, _turn(stage_builder), _ref(3)))
    flats = [_solve(be, qp.update(x0, DPREV, _turn(stage_builder), _ref(3)))
             for be in ("piqp", "clarabel") if be in available_backends()]
    flat = min(flats, key=lambda r: r.objective)
    assert abs(tree.z[0] - flat.z[0]) < 1e-6
    assert tree.objective == pytest.approx(flat.objective, rel=1e-6, abs=1e-6)
    np.testing.assert_allclose(tree.z, flat.z, atol=1e-4)


REACH = Weights(slack_priority=10.0, slack_priority_scope="contingencies", slack_floor=1.0)  # docs/design.md


@pytest.mark.parametrize("weights", [Weights(r_prox_shared=1e5), Weights(w_stab_quad=1e3, w_steer_quad=1e6), REACH,
                                     Weights(slack_priority=10.0, slack_priority_scope="all")],
                         ids=["shared", "quadratic", "reach", "relative-all"])
def test_cvxpy_statement_agrees(stage_builder, weights):
    """The independent CVXPY statement writes both terms and reaches the same shared input."""
    pytest.importorskip("cvxpy")
    from cmpc.bench.cvxpy_baseline import CvxpyContingencyQP

    qp = _qp(weights)
    cq = CvxpyContingencyQP(HORIZON, qp.roles, weights, PARAMS, PERIOD)
    stages = _turn(stage_builder)
    for x0, ref in ((X0, None), (X0, _ref(5)), (SPINNING, _ref(6))):
        ours = _solve("piqp", qp.update(x0, DPREV, stages, ref))
        cq.set(x0, DPREV, stages, ref)
        status, theirs, _ = cq.solve()
        assert status == "optimal"
        assert theirs == pytest.approx(ours.z[0], abs=1e-6)


def test_the_shared_term_pulls_delta0_to_the_contingency_reference(stage_builder):
    """A heavy term holds delta^0 at the contingency's reference (inside the slew window); the
    nominal's reference is not it; without a reference or a weight it is the QP without it."""
    stages = _turn(stage_builder)
    step = PARAMS.delta_rate_max * PERIOD
    ref = np.zeros((2, HORIZON.n))
    ref[0, 0] = DPREV - 0.9 * step  # the nominal's own: not the term's reference
    ref[1, 0] = DPREV + 0.6 * step  # inside the window [DPREV - step, DPREV + step]
    free = _qp(Weights(r_prox_shared=0.0))
    pinned = _qp(Weights(r_prox_shared=1e9))
    d_free = _solve("piqp", free.update(X0, DPREV, stages, ref)).z[0]
    d_pin = _solve("piqp", pinned.update(X0, DPREV, stages, ref)).z[0]
    assert d_pin == pytest.approx(ref[1, 0], abs=1e-6)
    assert abs(d_free - ref[1, 0]) > 1e-4  # the term made the difference
    without_ref, plain = pinned.tree(X0, DPREV, stages), free.tree(X0, DPREV, stages)
    np.testing.assert_array_equal(without_ref.H, plain.H)
    np.testing.assert_array_equal(without_ref.h, plain.h)


def test_dmpc_carries_its_own_proximal_term_and_cmpc_nominal_none(stage_builder):
    """DMPC's nominal, the only trajectory, carries the proximal term (``r_prox_dmpc`` on its
    first inputs, ``r_prox_shared`` on delta^0), toward its own reference; CMPC's nominal does
    not (``r_prox_nominal`` 0), whatever ``r_prox_dmpc`` is."""
    st = [stage_builder(HORIZON, PARAMS, mu=0.25, kappa=1 / 16.5)]
    ref = np.full((1, HORIZON.n), 0.1)
    D = 5  # the steer's column of a stage (cmpc.mpc.rows.VAR["delta"])
    on = _qp(Weights(r_prox_dmpc=3e4, r_prox_shared=1e5), (Role.NOMINAL,)).tree(X0, DPREV, st, ref)
    off = _qp(Weights(r_prox_dmpc=0.0), (Role.NOMINAL,)).tree(X0, DPREV, st, ref)
    assert on.H[0, 0, D, D] - off.H[0, 0, D, D] == pytest.approx(2 * 1e5)
    assert on.h[0, 0, D] - off.h[0, 0, D] == pytest.approx(-2 * 1e5 * 0.1)
    n = Weights().prox_stages
    np.testing.assert_allclose(on.H[0, 1:n + 1, D, D] - off.H[0, 1:n + 1, D, D], 2 * 3e4)
    np.testing.assert_allclose(on.h[0, 1:n + 1, D] - off.h[0, 1:n + 1, D], -2 * 3e4 * 0.1)
    np.testing.assert_array_equal(on.H[0, n + 1:], off.H[0, n + 1:])
    # A heavy term holds DMPC's delta^0 at its reference inside the slew window.
    step = PARAMS.delta_rate_max * PERIOD
    ref[0, 0] = DPREV + 0.6 * step
    pinned = _qp(Weights(r_prox_dmpc=1.0, r_prox_shared=1e9), (Role.NOMINAL,))
    assert _solve("piqp", pinned.update(X0, DPREV, st, ref)).z[0] == pytest.approx(ref[0, 0], abs=1e-6)
    stages, ref2 = _turn(stage_builder), _ref(9)
    a = _qp(Weights(r_prox_dmpc=3e4)).tree(X0, DPREV, stages, ref2)
    b = _qp(Weights(r_prox_dmpc=0.0)).tree(X0, DPREV, stages, ref2)
    np.testing.assert_array_equal(a.H, b.H)
    np.testing.assert_array_equal(a.h, b.h)


@pytest.mark.parametrize("weights", [Weights(), Weights(r_prox_dmpc=0.0), Weights(r_prox_dmpc=1e5, prox_stages=3)])
def test_cvxpy_statement_agrees_for_dmpc(stage_builder, weights):
    """The CVXPY statement writes DMPC's proximal term too and reaches the same input."""
    pytest.importorskip("cvxpy")
    from cmpc.bench.cvxpy_baseline import CvxpyContingencyQP

    qp = _qp(weights, (Role.NOMINAL,))
    cq = CvxpyContingencyQP(HORIZON, qp.roles, weights, PARAMS, PERIOD)
    stages = _turn(stage_builder)[:1]
    ref = _ref(10)[:1]
    for x0, r in ((X0, None), (X0, ref), (SPINNING, ref)):
        ours = _solve("piqp", qp.update(x0, DPREV, stages, r))
        cq.set(x0, DPREV, stages, r)
        status, theirs, _ = cq.solve()
        assert status == "optimal"
        assert theirs == pytest.approx(ours.z[0], abs=1e-6)


def test_the_shared_term_scales_with_the_trajectory_weight(stage_builder):
    """With probability weights the contingency's term is times its weight, like the rest of its
    cost: the root's curvature grows by 2 r P."""
    stages, ref = _turn(stage_builder), _ref(7)
    kw = dict(trajectory_weights=(0.75, 0.25))
    a = ContingencyQP(HORIZON, (Role.NOMINAL, Role.CONTINGENCY), Weights(r_prox_shared=1e5), PARAMS, PERIOD, **kw)
    b = ContingencyQP(HORIZON, (Role.NOMINAL, Role.CONTINGENCY), Weights(r_prox_shared=0.0), PARAMS, PERIOD, **kw)
    ta, tb = a.tree(X0, DPREV, stages, ref), b.tree(X0, DPREV, stages, ref)
    D = 5  # the steer's column of a stage (cmpc.mpc.rows.VAR["delta"])
    assert ta.H[1, 0, D, D] - tb.H[1, 0, D, D] == pytest.approx(2 * 1e5 * 0.25)
    assert ta.h[1, 0, D] - tb.h[1, 0, D] == pytest.approx(-2 * 1e5 * 0.25 * ref[1, 0])


def test_quadratic_prices_shrink_the_largest_slack_and_leave_a_feasible_plan_alone(stage_builder):
    """The quadratic part makes a large violation dearer, so the largest stability slack shrinks
    (the violation spreads over more nodes); where the linear prices keep every slack at zero
    the first unit still costs w, and the optimum is the same (the contingency's later inputs,
    which only its terminal cost prices, need not be unique)."""
    def solve(w, x0, stages):
        qp = _qp(w)
        res = _solve("piqp", qp.update(x0, DPREV, stages, _ref(8)))
        return res, qp.unpack(res.z)

    turn = _turn(stage_builder)
    paper = Weights(slack_priority=0.0)  # the quadratic parts are of the absolute prices
    (_, lin), (_, quad) = solve(paper, SPINNING, turn), solve(Weights(slack_priority=0.0, w_stab_quad=1e4), SPINNING, turn)
    assert lin["slack_stab"].max() > 1e-2  # active
    assert quad["slack_stab"].max() < 0.9 * lin["slack_stab"].max()
    assert (quad["slack_stab"] ** 2).sum() < (lin["slack_stab"] ** 2).sum()
    straight = [stage_builder(HORIZON, PARAMS, mu=0.9), stage_builder(HORIZON, PARAMS, mu=0.45)]
    heavy = Weights(slack_priority=0.0, w_stab_quad=1e4, w_env_quad=1e4, w_steer_quad=1e6)
    (r_lin, calm_lin), (r_quad, calm_quad) = solve(paper, X0, straight), solve(heavy, X0, straight)
    for sol in (calm_lin, calm_quad):
        assert max(sol[s].max() for s in ("slack_stab", "slack_env", "slack_steer")) < 1e-7
    assert r_quad.objective == pytest.approx(r_lin.objective, rel=1e-7, abs=1e-8)
    assert r_quad.z[0] == pytest.approx(r_lin.z[0], abs=1e-7)


def test_weights_and_scenario_keys():
    for name in ("r_prox_shared", "w_stab_quad", "w_env_quad", "w_steer_quad", "r_prox_dmpc"):
        with pytest.raises(ValueError, match=f"Weights.{name}"):
            Weights(**{name: -1.0})
        with pytest.raises(ValueError, match=f"Weights.{name}"):
            Weights(**{name: math.inf})
    sc = reference_turn(ice=True)
    text = scenarios.dumps(sc)
    w = dataclasses.replace(sc.controller.weights, r_prox_shared=3e4, w_steer_quad=2e5, r_prox_dmpc=5e3)
    changed = dataclasses.replace(sc, controller=dataclasses.replace(sc.controller, weights=w))
    read = scenarios.loads(scenarios.dumps(changed))
    got = read.controller.weights
    assert (got.r_prox_shared, got.w_steer_quad, got.r_prox_dmpc) == (3e4, 2e5, 5e3)
    assert scenarios.loads(text).controller.weights == sc.controller.weights
