"""The C kernels of the control step (cmpc.mpc.ckernels) against the numpy code they replace.

The kernels (``_step.c``, ``_expm.c``) follow the numpy expressions term for term: the
linearization within 1e-12 (the transcendental functions may differ from numpy's by an ulp), the
discretization and the plan interpolation to the bit. Checked on the stage data of a closed-loop
run of the iced turn (the operating points the controller really linearizes about) and on
operating points far outside it (slips past saturation, the kinematic floor, standstill, friction
circle, small-angle kinematics); then the closed loop itself, with and without the kernels.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys

import numpy as np
import pytest

from cmpc.mpc import ckernels, ltv, prediction
from cmpc.mpc.controller import CMPCController
from cmpc.mpc.ltv import OperatingPoint
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate

needs_c = pytest.mark.skipif(
    not all(ckernels.available().values()),
    reason="the C extension cmpc.mpc._step is not built (or CMPC_PURE_NUMPY is set): only numpy runs",
)

REL = 1e-12


def _rel_err(a, b) -> float:
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape
    return float(np.max(np.abs(a - b) / np.maximum(1.0, np.abs(b)), initial=0.0))


def _no_kernels(monkeypatch):
    for name in ("linearize", "discretize", "interp_plan", "assemble_dynamics", "write_rows", "slack_prices"):
        monkeypatch.setattr(ckernels, name, None)


@pytest.fixture(scope="module")
def closed_loop_data():
    """Operating points and plans of 9 s of CMPC on the iced turn (straight, arc entry, ice)."""
    sc = reference_turn(ice=True)
    ctrl = CMPCController(sc.controller_config("cmpc"), sc.road, sc.speed, sc.vehicle)
    ops, shifts, updates = [], [], []
    lin, shift, update = prediction.linearize, ctrl.predictor.shift_arrays, ctrl.qp.update

    def record_lin(op, params, **kw):
        if len(ops) % 4 == 0 or ops[-1] is None:
            ops.append((op, kw))
        else:
            ops.append(None)
        return lin(op, params, **kw)

    def record_shift(plans, t, state):  # the controller shifts all plans of a step in one call
        shifts.extend((plan, t) for plan in plans)
        return shift(plans, t, state)

    def record_update(*args):
        updates.append(args)
        return update(*args)

    prediction.linearize = record_lin
    ctrl.predictor.shift_arrays = record_shift
    ctrl.qp.update = record_update
    try:
        simulate(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=9.0, plan_every=0)), ctrl)
    finally:
        prediction.linearize = lin
    return sc, ctrl, [o for o in ops if o is not None], shifts[::4], updates[::4]


def _wide_points(n: int, seed: int) -> OperatingPoint:
    """Operating points well outside the closed loop's: large slips, both signs, the kinematic floor."""
    rng = np.random.default_rng(seed)
    x = np.column_stack([rng.normal(0, 2.0, n), rng.normal(0, 1.5, n), rng.normal(0, 0.6, n), rng.normal(0, 3.0, n)])
    ux = rng.uniform(0.0, 30.0, n)
    ux[:3] = (0.0, 0.3, 0.5)  # standstill, below and at the slip floor
    kappa = rng.normal(0, 0.1, n)
    kappa[3:6] = (0.5, -0.5, 1.0)  # with |e| of metres: 1 - kappa e below the kinematic floor
    x[3:6, 3] = (3.0, -3.0, 2.0)
    return OperatingPoint(x=x, delta=rng.normal(0, 0.3, n), ux=ux, kappa=kappa,
                          fx=rng.uniform(-6000, 6000, n), mu=rng.uniform(0.05, 1.2, n))


def _compare_models(a, b, rel=REL):
    for f in a.__dataclass_fields__:
        err = _rel_err(getattr(a, f), getattr(b, f))
        assert err <= rel, f"{f}: relative difference {err:.2e}"


@needs_c
@pytest.mark.parametrize("small_angle", [False, True])
@pytest.mark.parametrize("circle", [False, True])
def test_linearize_kernel_matches_numpy_far_from_the_closed_loop(small_angle, circle):
    sc = reference_turn(ice=True)
    op = _wide_points(400, seed=7 + 2 * small_angle + circle)
    kw = dict(band_fraction=0.9, friction_circle=circle, small_angle_kinematics=small_angle)
    c_model = ltv.linearize(op, sc.vehicle, **kw)
    n_model = ltv._linearize_numpy(op, sc.vehicle, **kw)
    _compare_models(c_model, n_model)
    # the cases are there: saturated slips (clipped to the band) and the kinematic floor
    assert np.any(np.abs(n_model.alpha_f_band) < np.abs(n_model.alpha_f0 + n_model.ja_f[:, 0] * op.x[:, 0]))
    if not small_angle:
        assert np.any(n_model.A[:, 2, 3] == 0.0)


@needs_c
def test_step_kernels_match_numpy_on_closed_loop_stage_data(closed_loop_data):
    sc, ctrl, ops, _, _ = closed_loop_data
    horizon = ctrl.config.horizon
    assert len(ops) > 50
    kappas = np.concatenate([op.kappa for op, _ in ops])
    assert kappas.max() > 0.05  # the data reach the arc
    for op, kw in ops:
        c_model = ltv.linearize(op, sc.vehicle, **kw)
        n_model = ltv._linearize_numpy(op, sc.vehicle, **kw)
        _compare_models(c_model, n_model)
        c_disc = ltv.discretize(n_model, horizon)
        n_disc = ltv._discretize_numpy(n_model, horizon)
        for f in c_disc.__dataclass_fields__:  # the same augmented matrices and exponential
            np.testing.assert_array_equal(getattr(c_disc, f), getattr(n_disc, f), err_msg=f)


def _numpy_interp(tau, plan):
    x = np.column_stack([np.interp(tau, plan.t, plan.x[:, i]) for i in range(4)])
    return x, np.interp(tau[:-1], plan.t[:-1], plan.delta), np.interp(tau, plan.t, plan.s)


@needs_c
def test_plan_interpolation_is_numpys_to_the_bit(closed_loop_data):
    _, ctrl, _, shifts, _ = closed_loop_data
    nodes = ctrl.predictor.node_times
    assert len(shifts) > 50
    for plan, t in shifts:
        # this step's nodes, a step on the node grid (exact node hits), before the plan, past its end
        for tau in ((t - plan.t0) + nodes, nodes + 0.3, nodes - 0.05, nodes + 11.0, nodes[::-1] * 0.5):
            for got, want in zip(prediction._interp_plan(tau, plan), _numpy_interp(tau, plan)):
                np.testing.assert_array_equal(got, want)
    plan = shifts[0][0]
    tau = nodes.copy()
    tau[[3, 7]] = np.nan
    for got, want in zip(prediction._interp_plan(tau, plan), _numpy_interp(tau, plan)):
        np.testing.assert_array_equal(got, want)


@needs_c
def test_qp_kernels_are_numpys_to_the_bit(closed_loop_data, monkeypatch):
    _, ctrl, _, _, updates = closed_loop_data
    assert len(updates) > 50
    with_c = [ctrl.qp.tree(*args) for args in updates]
    monkeypatch.setattr(ckernels, "assemble_dynamics", None)
    monkeypatch.setattr(ckernels, "write_rows", None)
    monkeypatch.setattr(ckernels, "slack_prices", None)
    for args, tree in zip(updates, with_c):
        ref = ctrl.qp.tree(*args)
        for f in ("A", "B", "c", "H", "h", "C", "lo", "hi", "x0"):
            np.testing.assert_array_equal(getattr(tree, f), getattr(ref, f), err_msg=f)
        np.testing.assert_array_equal(tree.context.Bn_prev, ref.context.Bn_prev)


@needs_c
def test_row_writer_matches_numpy_on_every_kind_of_row(closed_loop_data, monkeypatch):
    """Relative slacks, a scaled lower-only soft row, a hard row on the inputs with 1-D bounds."""
    from cmpc.config.controller import Weights
    from cmpc.mpc.qp import ContingencyQP, Role
    from cmpc.mpc.rows import RowKind

    sc, ctrl, _, _, updates = closed_loop_data

    class ExtendedQP(ContingencyQP):
        ROW_KINDS = ContingencyQP.ROW_KINDS + (
            RowKind("steer_band", {"delta": 1.0, "delta_prev": 0.5}, lo=lambda v: -10.0 * v.slew_max,
                    hi=lambda v: 10.0 * v.slew_max, nodes="inputs"),
            RowKind("min_e", {"e": 1.0, "uy": lambda v: 0.1 * v.inv_ux}, lo=lambda v: v.batch.e_lo - 1.0,
                    slack="s_env", scale=lambda v: v.inv_ux, slack_ref=lambda v: v.corridor),
        )

    cfg = ctrl.config
    qp = ExtendedQP(cfg.horizon, (Role.NOMINAL, Role.CONTINGENCY), Weights(slack_priority=10.0), sc.vehicle,
                    cfg.control_period)
    with_c = [qp.tree(*args) for args in updates[::5]]
    monkeypatch.setattr(ckernels, "write_rows", None)
    for args, tree in zip(updates[::5], with_c):
        ref = qp.tree(*args)
        for f in ("C", "lo", "hi", "h"):
            np.testing.assert_array_equal(getattr(tree, f), getattr(ref, f), err_msg=f)
    assert np.isfinite(ref.lo).sum() > 0 and (ref.C != 0).sum() > (ctrl.qp.tree(*updates[0]).C != 0).sum()


@needs_c
@pytest.mark.parametrize(
    "weights, roles, trajectory_weights",
    [
        ({}, "NCC", (1.0, 0.7, 0.3)),  # trajectory weights: every price times its trajectory's
        ({"slack_floor": 0.0}, "NC", None),  # no floor
        ({"stab_priority_start": 0.0}, "NCC", None),  # no node at the paper's price
        ({"slack_floor": 0.0, "stab_priority_start": 0.0}, "NC", None),  # no bound read at all
        ({"slack_priority_scope": "all"}, "NC", (2.0, 0.5)),  # the nominal's relative too
    ],
)
def test_slack_price_kernel_is_numpys_to_the_bit(closed_loop_data, monkeypatch, weights, roles, trajectory_weights):
    """The relative slack prices (cmpc.mpc.slack_prices) in C and in numpy, on the closed loop's
    stage data, with and without trajectory weights, floors and the paper's first-stage price."""
    from cmpc.config.controller import Weights
    from cmpc.mpc.qp import ContingencyQP, Role
    from cmpc.mpc.stages import StageBatch

    sc, ctrl, _, _, updates = closed_loop_data
    cfg = ctrl.config
    role_of = {"N": Role.NOMINAL, "C": Role.CONTINGENCY}
    qp = ContingencyQP(cfg.horizon, tuple(role_of[r] for r in roles), Weights(**weights), sc.vehicle,
                       cfg.control_period, trajectory_weights=trajectory_weights)
    M = len(roles)

    def widen(args):  # the closed loop's two trajectories, the contingency's repeated to M
        x0, delta_prev, stages, prox_ref, last_move = args
        batch = StageBatch.of(stages)
        pick = [0] + [1] * (M - 1)
        take = lambda model: type(model)(*(getattr(model, f)[pick] for f in model.__dataclass_fields__))
        wide = StageBatch(take(batch.disc), take(batch.lin), *(a[pick] for a in (batch.ux, batch.mu, batch.e_lo,
                                                                                batch.e_hi)))
        return x0, delta_prev, wide, None if prox_ref is None else prox_ref[pick], last_move

    cases = [widen(a) for a in updates[::7]]
    with_c = [qp.tree(*a).h.copy() for a in cases]
    monkeypatch.setattr(ckernels, "slack_prices", None)
    for a, h in zip(cases, with_c):
        np.testing.assert_array_equal(h, qp.tree(*a).h)


@needs_c
def test_discretize_kernel_rejects_non_finite_stages_like_numpy():
    sc = reference_turn(ice=True)
    horizon = sc.controller_config("cmpc").horizon
    op = _wide_points(horizon.n, seed=1)
    model = ltv._linearize_numpy(op, sc.vehicle)
    A = model.A.copy()
    A[4, 1, 1] = np.nan
    bad = dataclasses.replace(model, A=A)
    with pytest.raises(ValueError, match="NaN or inf") as c_err:
        ltv.discretize(bad, horizon)
    with pytest.raises(ValueError, match="NaN or inf") as n_err:
        ltv._discretize_numpy(bad, horizon)
    assert str(c_err.value) == str(n_err.value)


@needs_c
def test_kernels_check_their_arguments():
    from cmpc.mpc import _step

    x, out = np.zeros((10, 4)), np.empty(29 * 10)
    col = np.zeros(10)
    prm = np.zeros(12)
    with pytest.raises(ValueError, match="linearize: ux has 9 entries, expected 10"):
        _step.linearize(x, col, col[:9].copy(), col, col, col, prm, out, 0)
    with pytest.raises(ValueError, match="out has 10 entries"):
        _step.linearize(x, col, col, col, col, col, prm, np.empty(10), 0)
    with pytest.raises(TypeError, match="float64"):
        _step.linearize(x, col.astype(np.float32), col, col, col, col, prm, out, 0)
    with pytest.raises(ValueError, match="contiguous"):
        _step.linearize(x, col, col, col, col, col, prm, out[::2], 0)
    with pytest.raises(ValueError, match="interp_plan: delta has 5 entries, expected 9"):
        _step.interp_plan(col, col, x, col[:5].copy(), col, np.empty(40), np.empty(9), np.empty(10))
    with pytest.raises(TypeError, match="bool or uint8"):
        _step.discretize(np.zeros(32), np.zeros(8), np.zeros(8), np.ones(2), np.zeros(2), np.empty(56))
    M, N = 2, 3
    good = [np.zeros((M, N, 4, 4)), *(np.zeros((M, N, 4)) for _ in range(3)), np.zeros((M, N + 1)), np.zeros(4),
            np.empty((M, N, 5, 5)), np.zeros((M, N, 5, 4)), np.empty((M, N, 5)), np.zeros((M, N + 1, 9, 9)),
            np.empty((M, N + 1, 4))]
    _step.assemble_dynamics(*good, 5)
    with pytest.raises(ValueError, match="assemble_dynamics: H has"):
        _step.assemble_dynamics(*good[:9], np.zeros((M, N, 9, 9)), good[10], 5)
    with pytest.raises(ValueError, match="steer column 9"):
        _step.assemble_dynamics(*good, 9)
    C, lo, hi = np.zeros((M, N + 1, 13, 9)), np.zeros((M, N + 1, 13)), np.zeros((M, N + 1, 13))
    bn, foh = np.zeros((M, N + 1, 4)), np.zeros(N, dtype=np.uint8)
    _step.write_rows(C, lo, hi, bn, foh, 5, 4, N, 0, 1, ((1, 0, 1.0),), None, -1.0, 1.0, 6, None)
    assert C[0, 1, 0, 1] == 1.0 and C[0, 1, 1, 1] == -1.0 and C[0, 1, 0, 6] == -1.0 and hi[1, N, 1] == 1.0
    with pytest.raises(ValueError, match=r"a term's coefficient has shape \(3, 3\)"):
        _step.write_rows(C, lo, hi, bn, foh, 5, 4, N, 0, 1, ((1, 0, np.ones((3, 3))),), None, -1.0, 1.0, 6, None)
    with pytest.raises(TypeError, match="terms must be a tuple"):
        _step.write_rows(C, lo, hi, bn, foh, 5, 4, N, 0, 1, [(1, 0, 1.0)], None, -1.0, 1.0, 6, None)
    with pytest.raises(ValueError, match="out of range"):
        _step.write_rows(C, lo, hi, bn, foh, 5, 4, N, 0, 1, ((7, 0, 1.0),), None, -1.0, 1.0, 6, None)
    h, mn, ones, rel = np.zeros((M, N + 1, 9)), np.ones((M, N)), np.ones(M), np.ones(M, dtype=bool)
    prm = np.array([1.0, 100.0, 1000.0, 10.0, 1.0, 1.0, 1.0, 1.0, 50.0, 1.0, 0.0, 6.0, 7.0, 8.0])
    _step.slack_prices(h, mn, mn, mn, mn, ones, rel, prm)
    assert h[1, 1, 6] == 50.0 and h[1, 2, 6] == 100.0 and h[0, 3, 7] == 1000.0 and not h[:, 0].any()
    with pytest.raises(ValueError, match="slack_prices: a slack bound has 3 entries"):
        _step.slack_prices(h, mn, mn, mn[0].copy(), mn, ones, rel, prm)
    with pytest.raises(TypeError, match="bool or uint8"):
        _step.slack_prices(h, mn, mn, mn, mn, ones, ones, prm)
    bad = prm.copy()
    bad[12] = 9.0
    with pytest.raises(ValueError, match="slack column out of range"):
        _step.slack_prices(h, mn, mn, mn, mn, ones, rel, bad)


def test_the_numpy_path_is_what_runs_without_the_kernels(monkeypatch):
    sc = reference_turn(ice=True)
    horizon = sc.controller_config("cmpc").horizon
    op = _wide_points(horizon.n, seed=3)
    reference = ltv._linearize_numpy(op, sc.vehicle)
    _no_kernels(monkeypatch)
    model = ltv.linearize(op, sc.vehicle)
    for f in model.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(model, f), getattr(reference, f))
    disc = ltv.discretize(model, horizon)
    ref_disc = ltv._discretize_numpy(model, horizon)
    for f in disc.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(disc, f), getattr(ref_disc, f))


def test_pure_numpy_environment_variable_turns_the_kernels_off():
    env = dict(os.environ, CMPC_PURE_NUMPY="1")
    code = "from cmpc.mpc import ckernels; print(sorted(ckernels.available().values()))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[False, False, False, False, False, False]"


@needs_c
@pytest.mark.slow
def test_closed_loop_is_the_same_with_and_without_the_kernels(monkeypatch):
    """8 s of CMPC on the iced turn: the same commands and iterations.

    Where numpy sums in the kernels' order (einsum's two lanes, as on x86-64 and aarch64 builds)
    the stage data are equal to the bit and so is the closed loop. A last-ulp difference in
    the stage data would move the commands by up to the solver's tolerance (the QP is flat in the
    later contingency inputs, docs/design.md, "Peers and the step profile"): 1e-6 rad bounds that.
    """
    sc = reference_turn(ice=True)
    sc = dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=8.0, plan_every=0))

    def run():
        ctrl = CMPCController(sc.controller_config("cmpc"), sc.road, sc.speed, sc.vehicle)
        return simulate(sc, ctrl)

    with_c = run()
    _no_kernels(monkeypatch)
    without = run()
    assert with_c.t_ctrl.size == without.t_ctrl.size > 300
    np.testing.assert_allclose(with_c.delta_cmd, without.delta_cmd, rtol=0, atol=1e-6)
    assert abs(int(with_c.iterations.sum()) - int(without.iterations.sum())) <= 0.02 * without.iterations.sum()
