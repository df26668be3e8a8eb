"""Tests of the prediction (cmpc.mpc.prediction): guesses, time shift, stage data, progress.

The reference road is the paper's turn: a 50 m straight, then an arc of radius 16.5 m (left),
at 5 m/s. Expected values come from the geometry (headings of a straight and an arc, the
progress rate ``ux / (1 - kappa e)`` at constant offset) or from the LTV model called directly
on an operating point written out here.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from cmpc.config.controller import Contingency, Horizon, Linearization
from cmpc.mpc.controller import CMPCController
from cmpc.mpc.plan import Plan
from cmpc.mpc.ltv import OperatingPoint, discretize, linearize
from cmpc.mpc.prediction import Predictor, mpc_state
from cmpc.physics.road import EdgeOverride, RoadEdges
from cmpc.scenarios.scenario import reference_turn

RADIUS = 16.5
APPROACH = 50.0
UX = 5.0


@pytest.fixture
def turn():
    return reference_turn(ice=False, radius=RADIUS, approach=APPROACH, speed=UX)


def _predictor(sc, **cfg) -> Predictor:
    config = dataclasses.replace(sc.controller_config("cmpc"), **cfg)
    n = config.horizon.n
    end_input = np.where(config.horizon.foh_mask, np.arange(n) + 1, np.arange(n))
    return Predictor(config, sc.road, sc.speed, sc.vehicle, end_input=end_input)


def _plan(pr: Predictor, t0: float, x, delta, s, mu: float) -> Plan:
    n = pr.config.horizon.n
    return Plan(t0, pr.node_times, np.array(x, float), np.array(delta, float), np.array(s, float),
                np.full(n, 0.1), np.full(n, 0.2), np.full(n, 0.3), mu)


def test_mpc_state_reorders_the_plant_state():
    np.testing.assert_array_equal(mpc_state(np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0])), [5.0, 6.0, 3.0, 2.0])


def test_trajectories_carry_their_friction_and_edges(turn):
    narrow = RoadEdges(1.0, -3.0)
    pr = _predictor(turn, contingencies=(Contingency(0.1), Contingency(0.15, edges=narrow)))
    assert pr.n_trajectories == 3 and pr.mus == (0.25, 0.1, 0.15)
    assert pr.edges[0] is turn.road.edges and pr.edges[1] is turn.road.edges and pr.edges[2] is narrow
    assert not pr.node_times.flags.writeable


def test_initial_guess_on_a_straight_is_straight_ahead(turn):
    pr = _predictor(turn)
    state = np.array([2.0, 0.3, 0.05, 3.5, 0.1, 0.02])
    x, delta, s = pr.initial_guess(state, 0.01)
    np.testing.assert_allclose(s, 2.0 + 3.5 * pr.node_times)  # at the measured speed
    assert s[-1] < APPROACH  # 12.2 s at 3.5 m/s from s = 2 m: all on the straight
    np.testing.assert_array_equal(x[0], mpc_state(state))
    np.testing.assert_array_equal(x[1:], 0.0)  # steady cornering at zero curvature: no motion
    assert delta[0] == 0.01 and np.all(delta[1:] == 0.0)


def test_initial_guess_in_the_arc_is_steady_cornering(turn):
    pr = _predictor(turn)
    p = turn.vehicle
    x, delta, s = pr.initial_guess(np.array([60.0, 0.0, 0.0, UX, 0.0, 0.0]), 0.0)
    inside = (s > APPROACH) & (s < APPROACH + RADIUS * np.pi / 2)
    assert inside[1:].sum() >= 5
    kappa = 1.0 / RADIUS
    np.testing.assert_allclose(x[1:][inside[1:], 1], kappa * UX)  # yaw rate of the arc
    ss = p.wheelbase * kappa + p.understeer_gradient * UX**2 * kappa  # steady-state steer
    np.testing.assert_allclose(delta[1:][inside[1:-1]], ss)
    assert 0 < ss < p.delta_max


def test_shift_interpolates_in_time_and_anchors_at_the_measurement(turn):
    pr = _predictor(turn)
    tn = pr.node_times
    n = tn.size - 1
    x = np.column_stack([np.sin(tn), np.cos(tn), 0.01 * tn, 0.1 * tn])  # smooth, known in time
    plan = _plan(pr, 1.0, x, 0.02 * tn[:-1], 10.0 + UX * tn, 0.25)
    state = np.array([10.3, 0.5, 0.1, UX, 0.2, 0.3])
    shifted = pr.shift(plan, 1.04, state)  # two short stages later
    assert type(shifted) is Plan and shifted.t0 == 1.04 and shifted.t is tn
    tau = 0.04 + tn
    np.testing.assert_array_equal(shifted.x[0], mpc_state(state))
    inside = tau <= tn[-1]
    np.testing.assert_allclose(shifted.x[1:][inside[1:], 3], 0.1 * tau[1:][inside[1:]], atol=1e-12)
    np.testing.assert_allclose(shifted.x[~inside], x[-1:].repeat((~inside).sum(), 0))  # held past the end
    np.testing.assert_allclose(shifted.delta[: n - 1], 0.02 * np.minimum(tau[: n - 1], tn[-2]), atol=1e-12)
    # Progress: the plan's, continued at the profile's speed past its end, starting at the measurement.
    np.testing.assert_allclose(shifted.s, 10.3 + UX * (tau - 0.04), atol=1e-9)
    for name in ("slack_stab", "slack_env", "slack_steer", "mu"):
        assert getattr(shifted, name) is getattr(plan, name)


def test_stage_curvature_is_the_mean_over_the_stage(turn):
    pr = _predictor(turn)
    s = np.array([40.0, 49.0, 51.0, 60.0, 60.0])  # straight, onto the arc, in the arc, standing still
    kappa = pr.stage_curvature(s)
    np.testing.assert_allclose(kappa, [0.0, 1.0 / RADIUS / 2, 1.0 / RADIUS, 1.0 / RADIUS], atol=1e-12)
    # Batched over trajectories.
    np.testing.assert_allclose(pr.stage_curvature(np.stack([s, s + 100.0]))[0], kappa)


def test_progress_at_constant_offset_in_the_arc(turn):
    pr = _predictor(turn)
    n1 = pr.node_times.size
    e = 0.8  # toward the centre of the left turn
    x = np.zeros((n1, 4))
    x[:, 3] = e
    s_guess = 60.0 + UX * pr.node_times
    s_guess = np.minimum(s_guess, APPROACH + RADIUS * np.pi / 2 - 0.1)  # stay in the arc
    s = pr.integrate_progress([x], [s_guess], 60.0)
    assert s.shape == (1, n1)
    np.testing.assert_allclose(s[0], 60.0 + UX * pr.node_times / (1 - e / RADIUS), rtol=1e-12)
    np.testing.assert_array_equal(pr.integrate_progress(x[None], s_guess[None], 60.0), s)


@pytest.mark.parametrize("point", list(Linearization))
def test_stages_linearize_every_trajectory_at_its_operating_point(turn, point):
    """Each trajectory's stage data equals the LTV model called on its operating point."""
    obstacle = turn.road.edges.with_override(EdgeOverride(52.0, 58.0, left=0.5))
    pr = _predictor(
        turn,
        horizon=Horizon.two_rate(n_short=3, n_long=6),
        linearization=point,
        contingencies=(Contingency(0.1), Contingency(0.15, edges=obstacle)),
    )
    cfg, p = pr.config, turn.vehicle
    n = cfg.horizon.n
    end = np.where(cfg.horizon.foh_mask, np.arange(n) + 1, np.arange(n))
    rng = np.random.default_rng(0)
    plans = []
    for j, mu in enumerate(pr.mus):
        s = 45.0 + j + UX * pr.node_times
        x = 0.05 * rng.standard_normal((n + 1, 4))
        plans.append(_plan(pr, 0.0, x, 0.02 * rng.standard_normal(n), s, mu))
    batch = pr.stages(plans)
    assert len(batch) == 3
    half = 0.5 * p.width
    for j, (plan, edges) in enumerate(zip(plans, pr.edges)):
        X, S, D = plan.x, plan.s, plan.delta
        if point is Linearization.MID:
            x_op, s_op, d_op = 0.5 * (X[1:] + X[:-1]), 0.5 * (S[1:] + S[:-1]), 0.5 * (D + D[end])
        elif point is Linearization.END:
            x_op, s_op, d_op = X[1:], S[1:], D[end]
        else:
            x_op, s_op, d_op = X[:-1], S[:-1], D
        psi = turn.road.path.heading(S)
        op = OperatingPoint(x_op, d_op, turn.speed.ux_des(s_op), np.diff(psi) / np.diff(S), np.zeros(n), np.full(n, plan.mu))
        lin = linearize(op, p, band_fraction=cfg.band_fraction, friction_circle=cfg.friction_circle,
                        small_angle_kinematics=cfg.small_angle_kinematics)
        disc = discretize(lin, cfg.horizon)
        got = batch[j]
        for f in ("A", "B", "c"):
            np.testing.assert_allclose(getattr(got.lin, f), getattr(lin, f), rtol=1e-12, atol=1e-12, err_msg=f)
        for f in disc.__dataclass_fields__:
            np.testing.assert_allclose(getattr(got.disc, f), getattr(disc, f), rtol=1e-12, atol=1e-12, err_msg=f)
        np.testing.assert_array_equal(got.mu, plan.mu)
        np.testing.assert_allclose(got.e_hi, edges.left_at(S[1:]) - half)
        np.testing.assert_allclose(got.e_lo, edges.right_at(S[1:]) + half)
    assert np.any(batch[2].e_hi < batch[0].e_hi)  # the obstacle narrows its own trajectory only
    np.testing.assert_array_equal(batch[1].e_hi, batch[0].e_hi)


def test_bad_inputs_are_refused(turn):
    config = turn.controller_config("cmpc")
    with pytest.raises(ValueError, match=r"end_input must be an integer array of shape \(50,\)"):
        Predictor(config, turn.road, turn.speed, turn.vehicle, end_input=np.arange(49))
    pr = _predictor(turn)
    x, delta, s = pr.initial_guess(np.array([0.0, 0.0, 0.0, UX, 0.0, 0.0]), 0.0)
    with pytest.raises(ValueError, match="2 trajectories, got 1 plans"):
        pr.stages([_plan(pr, 0.0, x, delta, s, 0.25)])


def test_the_controller_predicts_with_its_predictor(turn, monkeypatch):
    """The controller's QP numbers come from its predictor, about the plans it shifted."""
    ctrl = CMPCController(turn.controller_config("cmpc"), turn.road, turn.speed, turn.vehicle)
    seen = []
    real = Predictor.stages
    delta0 = []
    monkeypatch.setattr(
        Predictor, "stages",
        lambda self, plans, d0=None: (seen.append(plans), delta0.append(d0), real(self, plans, d0))[2],
    )
    state = np.array([10.0, 0.0, 0.0, UX, 0.0, 0.0])
    first = ctrl.step(state, 0.0)
    assert len(seen) == ctrl.config.init_iterations  # a first step linearizes repeatedly
    second = ctrl.step(state, 0.02, first.delta)
    assert len(seen) == ctrl.config.init_iterations + 1
    expected = tuple(ctrl.predictor.shift(p, 0.02, state) for p in first.plans)
    for got, want in zip(seen[-1], expected):
        np.testing.assert_array_equal(got.x, want.x)
        np.testing.assert_array_equal(got.s, want.s)
        np.testing.assert_array_equal(got.delta, want.delta)
    # Stage 0's steer: the applied steer until there are two commands, then their mean.
    assert delta0[0] == 0.0 and delta0[-1] == first.delta
    ctrl.step(state, 0.04, 0.3)
    assert delta0[-1] == 0.5 * (first.delta + second.delta)


def test_shift_arrays_is_shift_of_each_plan_to_the_bit(turn):
    """The batched shift (one pass over the plans of a step) gives each plan's own shift; plans
    made at different times take their own pass."""
    ctrl = CMPCController(turn.controller_config("cmpc"), turn.road, turn.speed, turn.vehicle)
    state = np.array([10.0, 0.1, 0.02, UX, 0.05, 0.01])
    out = ctrl.step(state, 0.0)
    plans = out.plans
    pr = ctrl.predictor
    later = np.array([10.4, 0.12, 0.03, UX, 0.06, 0.02])
    # this step's time, past the plans' end (the whole horizon a tail), and mixed times
    mixed = (plans[0], dataclasses.replace(plans[1], t0=-0.5, t=pr.node_times.copy()))
    for group, t in ((plans, 0.02), (plans, 30.0), (mixed, 0.06)):
        x, delta, s = pr.shift_arrays(group, t, later)
        made = pr.on_nodes(group, t, x, delta, s)
        for j, plan in enumerate(group):
            want = pr.shift(plan, t, later)
            assert type(made[j]) is type(plan) and made[j].t0 == t and made[j].t is pr.node_times
            for f in ("x", "delta", "s", "slack_stab", "slack_env", "slack_steer"):
                np.testing.assert_array_equal(getattr(made[j], f), getattr(want, f), err_msg=f)
            assert made[j].mu == want.mu
