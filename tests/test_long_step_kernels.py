"""Tests of the longitudinal step's speed work (docs/design.md, "The longitudinal step in C").

- The C kernels (``cmpc.mpc.longitudinal._longstep``) against the numpy code they replace
  (``kernels.stage_models_numpy``, ``kernels.shift_plan_numpy``, ``LongitudinalQP._assemble_numpy``), within 1e-12, on the stage data
  and plans of a real closed loop and on operating points far outside it (standstill floor,
  kinematic floor, slips past saturation, zero force, forces at the limit), with and without
  the friction circle's coupling; bad arguments are errors, not reads out of bounds.
- The QP in the speed offset (``ux`` measured from the measured speed, ``SpeedOffset``) is the
  same QP: on closed-loop QPs of the iced turn, the untranslated statement and the translated one
  give the same plans (Clarabel at 1e-10), and the tree solver takes fewer iterations on it.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

import cmpc.mpc.longitudinal.predict as predict
from cmpc.mpc.factory import make_controller
from cmpc.mpc.longitudinal import kernels
from cmpc.mpc.longitudinal.model import LongOperatingPoint
from cmpc.mpc.longitudinal.qp import V, LongitudinalQP, SpeedOffset, _offset_speed
from cmpc.scenarios.scenario import reference_turn
from cmpc.sim.loop import simulate
from cmpc.solvers import BackendSettings, available_backends, make_backend

needs_riccati = pytest.mark.skipif("riccati" not in available_backends(), reason="the C tree solver is not built")
needs_kernels = pytest.mark.skipif(not kernels.available(),
                                   reason="cmpc.mpc.longitudinal._longstep is not built (or CMPC_PURE_NUMPY is set)")


@pytest.fixture(scope="module")
def closed_loop():
    """Every tree QP of 8 s of the iced turn (its approach and the ice) with ``longitudinal = true`` (the real loop)."""
    sc = reference_turn(ice=True)
    cfg = dataclasses.replace(sc.controller_config("cmpc"), longitudinal=True)
    ctrl = make_controller(cfg, sc.road, sc.speed, sc.vehicle)
    trees = []
    tree = ctrl.qp.tree

    def keep(*args, **kwargs):
        out = tree(*args, **kwargs)
        trees.append(dataclasses.replace(out, **{f: getattr(out, f).copy() for f in ("c", "H", "h", "C", "lo", "hi", "x0")}))
        return out

    ctrl.qp.tree = keep
    ctrl.tree_calls = calls = []

    def keep_call(*args, **kwargs):
        calls.append((args, kwargs))
        return keep(*args, **kwargs)

    ctrl.qp.tree = keep_call
    models, shifts = [], []
    stage_models, shift_plan = predict.stage_models, predict.shift_plan

    def keep_models(op, params, **kwargs):
        models.append((op, params, kwargs))
        return stage_models(op, params, **kwargs)

    def keep_shift(*args):
        shifts.append(tuple(np.array(a) for a in args))
        return shift_plan(*args)

    mp = pytest.MonkeyPatch()
    mp.setattr(predict, "stage_models", keep_models)
    mp.setattr(predict, "shift_plan", keep_shift)
    try:
        simulate(dataclasses.replace(sc, sim=dataclasses.replace(sc.sim, t_max=8.0, plan_every=0)), ctrl)
    finally:
        mp.undo()
    ctrl.models, ctrl.shifts = models, shifts
    return ctrl, trees


def _assert_close(a, b, what):
    """Equal within 1e-12, relative to the size of each stage's numbers (absolute below 1).

    The scale of an entry of a stage's matrix is the largest entry of that stage's matrix: an
    entry formed by cancellation of terms of that size carries their rounding. numpy's SIMD
    transcendental functions and libm's can differ in the last ulp (measured on an AVX-512
    machine: a B entry of 0.0053 in a matrix whose largest is 30.6 differed by 2.2e-12).
    """
    a, b = np.asarray(a), np.asarray(b)
    assert a.shape == b.shape, what
    scale = np.abs(b)
    if b.ndim >= 2:  # (stages, ...): the stage's largest entry
        scale = np.maximum(scale, np.abs(b).reshape(b.shape[0], -1).max(axis=1).reshape((-1,) + (1,) * (b.ndim - 1)))
    err = np.abs(a - b) / np.maximum(1.0, scale)
    assert np.all(err <= 1e-12), (what, float(np.max(err)))


def _compare_models(op, params, kwargs):
    """The C kernel against numpy, both as the predictor calls them (stages split per trajectory)."""
    plain = {k: v for k, v in kwargs.items() if k != "batch"}
    want = kernels.stage_models_numpy(op, params, **plain)
    for got in (kernels.stage_models(op, params, **kwargs), kernels.stage_models(op, params, **plain)):
        for model_c, model_np in zip(got[:2], want[:2]):
            for f in model_np.__dataclass_fields__:
                _assert_close(np.reshape(getattr(model_c, f), getattr(model_np, f).shape), getattr(model_np, f), f)
        if want[2] is None:
            assert got[2] is None
        else:
            _assert_close(np.reshape(got[2], want[2].shape), want[2], "band_slope")
    if kwargs.get("batch") is not None:  # the split: trajectory-major, as the predictor reshapes
        m, n = kwargs["batch"]
        got = kernels.stage_models(op, params, **kwargs)
        assert got[0].A.shape == (m, n, 6, 6) and got[1].G.shape == (m, n, 6, 2)
        np.testing.assert_array_equal(got[0].alpha_f0[1], kernels.stage_models(op, params, **plain)[0].alpha_f0[n:2 * n])


@needs_kernels
def test_stage_kernel_equals_numpy_on_closed_loop_stages(closed_loop):
    ctrl, _ = closed_loop
    assert len(ctrl.models) > 300
    for op, params, kwargs in ctrl.models[::7]:
        assert kwargs["fxs_limits"] is not None  # the coupling is on by default
        _compare_models(op, params, kwargs)
        _compare_models(op, params, dict(kwargs, fxs_limits=None))


@needs_kernels
def test_stage_kernel_equals_numpy_far_outside_the_loop(closed_loop):
    """Standstill and reversing, the kinematic floor, slips past saturation, zero force, forces
    at and near the limit on both sides, zero friction."""
    ctrl, _ = closed_loop
    op, params, kwargs = ctrl.models[-1]
    rng = np.random.default_rng(3)
    n = op.x.shape[0]
    x = op.x.copy()
    x[:, 0] = rng.normal(0.0, 3.0, n)  # lateral speeds far past saturation at low ux
    x[:, 1] = rng.normal(0.0, 1.5, n)
    x[:, 3] = rng.normal(0.0, 30.0, n)  # 1 - kappa e below the floor somewhere
    x[:, 4] = rng.choice([-1.0, 0.0, 0.2, 0.5, 3.0, 12.0], n)
    lo, hi = kwargs["fxs_limits"]
    mg = params.mass * 9.81
    fx = rng.choice([0.0, 1e-5, -1e-5, 1.0, -1.0], n) * mg
    fx[::4] = lo[::4] * mg  # at the braking limit
    fx[1::4] = (hi[1::4] - 5e-4) * mg  # within 1e-3 g of the drive limit
    mu = op.mu.copy()
    mu[::9] = 0.0
    kappa = rng.normal(0.0, 0.1, n)
    far = LongOperatingPoint(x, rng.normal(0.0, 0.3, n), fx, kappa, rng.normal(0.0, 0.05, n), mu)
    _compare_models(far, params, kwargs)
    _compare_models(far, params, dict(kwargs, fxs_limits=None))


def test_the_numpy_path_splits_the_stages_as_the_kernel_does(closed_loop, monkeypatch):
    ctrl, _ = closed_loop
    op, params, kwargs = ctrl.models[-1]
    assert kwargs["batch"] == (2, ctrl.config.horizon.n)
    monkeypatch.setattr(kernels, "_ext", None)
    lin, disc, slope = kernels.stage_models(op, params, **kwargs)
    plain = kernels.stage_models_numpy(op, params, **{k: v for k, v in kwargs.items() if k != "batch"})
    np.testing.assert_array_equal(lin.A, plain[0].A.reshape(lin.A.shape))
    np.testing.assert_array_equal(disc.cd, plain[1].cd.reshape(2, -1, 6))
    np.testing.assert_array_equal(slope, plain[2].reshape(2, -1, 2))


@needs_kernels
def test_shift_kernel_equals_numpy(closed_loop):
    ctrl, _ = closed_loop
    assert len(ctrl.shifts) > 300
    for args in ctrl.shifts[::11]:
        for got, want in zip(kernels.shift_plan(*args), kernels.shift_plan_numpy(*args)):
            _assert_close(got, want, "shift")
    tau, t, x, ux, s, delta, fx, state = ctrl.shifts[-1]
    for moved in (tau + 20.0, tau - 1.0, np.where(np.arange(tau.size) == 7, t[7], tau)):  # past the end, before, on a node
        for got, want in zip(kernels.shift_plan(moved, t, x, ux, s, delta, fx, state),
                             kernels.shift_plan_numpy(moved, t, x, ux, s, delta, fx, state)):
            _assert_close(got, want, "shift")
    stopped = ux.copy()
    stopped[-1] = -0.5  # held past the end at no speed, not backwards
    got = kernels.shift_plan(tau + 20.0, t, x, stopped, s, delta, fx, state)
    want = kernels.shift_plan_numpy(tau + 20.0, t, x, stopped, s, delta, fx, state)
    _assert_close(got[2], want[2], "progress past the end")


@needs_kernels
def test_kernels_reject_bad_arguments(closed_loop):
    ctrl, _ = closed_loop
    op, params, kwargs = ctrl.models[-1]
    short = dataclasses.replace(op, mu=op.mu[:-1])
    with pytest.raises(ValueError, match="mu"):
        kernels.stage_models(short, params, **kwargs)
    bad = dataclasses.replace(op, x=np.where(np.arange(op.x.size).reshape(op.x.shape) == 5, np.nan, op.x))
    with pytest.raises(ValueError, match="NaN or inf"):
        kernels.stage_models(bad, params, **kwargs)
    tau, t, x, ux, s, delta, fx, state = ctrl.shifts[-1]
    with pytest.raises(ValueError, match="delta"):
        kernels.shift_plan(tau, t, x, ux, s, delta[:-1], fx, state)
    with pytest.raises(TypeError, match="float64"):
        kernels._ext.shift(tau.astype(np.float32), t, x, ux, s, delta, fx, state, *kernels.shift_plan(tau, t, x, ux, s, delta, fx, state))


def _untranslated(tree):
    """The same QP with the speed variable in m/s again (offset 0)."""
    arrays = {f: getattr(tree, f).copy() for f in ("c", "h", "lo", "hi", "x0")}
    _offset_speed(tree.A, arrays["c"], tree.H, arrays["h"], tree.C, arrays["lo"], arrays["hi"], arrays["x0"],
                  -tree.context.ux)
    return dataclasses.replace(tree, context=None, **arrays)


def test_the_speed_offset_is_the_same_qp(closed_loop):
    """Same shared input, same optimal cost (less the translation's constant), same nominal plan.

    The later contingency inputs are nearly free (terminal cost only), so two solutions within
    the tolerances differ there (docs/design.md, warm start); the test holds what is unique.
    """
    if "clarabel" not in available_backends():
        pytest.skip("Clarabel is not installed")
    ctrl, trees = closed_loop
    settings = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)
    for tree in trees[::40]:
        assert isinstance(tree.context, SpeedOffset) and tree.context.ux > 1.0
        assert tree.x0[V["ux"]] == 0.0  # the root's speed is the offset itself
        plain = _untranslated(tree)
        sols, results = [], []
        for qp in (tree, plain):
            be = make_backend("clarabel", settings=settings)
            be.setup(qp.flat())
            res = be.solve()
            assert res.status.ok, res.message
            results.append(res)
            sols.append(ctrl.qp.unpack(res.z, qp))
        # The objectives differ by a constant: the same point's cost in both statements.
        w = plain.to_tree(results[1].z)
        w[..., V["ux"]] -= tree.context.ux
        constant = tree.objective(tree.to_flat(w)) - plain.objective(results[1].z)
        gap = results[0].objective - results[1].objective - constant
        assert abs(gap) <= 1e-7 * max(1.0, abs(results[1].objective)), gap
        a, b = sols
        assert abs(a["delta"][0, 0] - b["delta"][0, 0]) < 1e-5  # [rad]; some QPs are flat in u0 too
        assert abs(a["fx"][0, 0] - b["fx"][0, 0]) < 5.0  # [N] (3e-4 m g): flat within the jerk window
        np.testing.assert_allclose(a["x"][0], b["x"][0], atol=1e-3)  # the nominal plan


@needs_riccati
def test_the_speed_offset_saves_interior_point_iterations(closed_loop):
    """Started at zero, the solver starts at the car's own speed rather than at rest."""
    _, trees = closed_loop
    counts = {True: [], False: []}
    for tree in trees[::4]:
        for translated, qp in ((True, tree), (False, _untranslated(tree))):
            be = make_backend("riccati")
            be.setup(qp)
            res = be.solve()
            assert res.status.ok
            counts[translated].append(res.iterations)
    # Measured on this loop: 19.0 against 20.6 on average (every QP), 19 against 20 at the median.
    assert np.mean(counts[True]) <= np.mean(counts[False]) - 1.0, counts


def _trees_both_ways(qp, args, kwargs, monkeypatch):
    import cmpc.mpc.longitudinal.qp as qp_module

    with_c = LongitudinalQP.tree(qp, *args, **kwargs)
    monkeypatch.setattr(qp_module, "_ASSEMBLE", None)
    with_numpy = LongitudinalQP.tree(qp, *args, **kwargs)
    monkeypatch.undo()
    return with_c, with_numpy


@needs_kernels
def test_assembly_kernel_equals_numpy_on_closed_loop_qps(closed_loop, monkeypatch):
    import cmpc.mpc.longitudinal.qp as qp_module

    assert qp_module._ASSEMBLE is not None  # the layout check passed
    ctrl, _ = closed_loop
    for args, kwargs in ctrl.tree_calls[::25]:
        got, want = _trees_both_ways(ctrl.qp, args, kwargs, monkeypatch)
        for f in ("A", "B", "c", "H", "h", "C", "lo", "hi", "x0"):
            a, b = getattr(got, f), getattr(want, f)
            np.testing.assert_array_equal(np.isinf(a), np.isinf(b), f)
            fin = np.isfinite(b)
            _assert_close(a[fin], b[fin], f)


@needs_kernels
def test_assembly_kernel_equals_numpy_with_obstacles_standstill_and_without_coupling(closed_loop, monkeypatch):
    """Region and lead rows, nodes at standstill, no band slopes, a contingency at rest."""
    ctrl, _ = closed_loop
    args, kwargs = ctrl.tree_calls[-1]
    x0, delta_prev, fx_prev, stages = args[:4]
    M, N = stages.ux_bar.shape
    rng = np.random.default_rng(4)
    ux_bar = stages.ux_bar.copy()
    ux_bar[1, N // 2:] = rng.choice([0.0, 0.3, 0.5, 1.0], N - N // 2)
    variants = [
        dataclasses.replace(stages, ux_bar=ux_bar, lead=np.full((M, N), 80.0),
                            region_e=rng.normal(size=(M, N, 4)), region_s=rng.normal(size=(M, N, 4)),
                            region_b=np.where(rng.random((M, N, 4)) < 0.5, np.inf, 40.0)),
        dataclasses.replace(stages, band_slope=None, fxs_bar=None),
    ]
    for st in variants:
        for speed in (float(x0[4]), 0.0):  # with and without the speed offset
            x = np.array(x0, dtype=float)
            x[4] = speed
            got, want = _trees_both_ways(ctrl.qp, (x, delta_prev, fx_prev, st) + tuple(args[4:]), kwargs, monkeypatch)
            for f in ("A", "B", "c", "H", "h", "C", "lo", "hi", "x0"):
                a, b = getattr(got, f), getattr(want, f)
                np.testing.assert_array_equal(np.isinf(a), np.isinf(b), f)
                fin = np.isfinite(b)
                _assert_close(a[fin], b[fin], f)


@needs_riccati
def test_bench_profiles_the_longitudinal_step_next_to_the_steering_one():
    """``cmpc bench --profile``: both controllers of the interleaved comparison record their phases
    and CPU time on the same states (a short run)."""
    from cmpc.bench.run import _closed_loop, _interleaved
    from cmpc.mpc.profile import PHASES

    sc = reference_turn(ice=True)
    result, _, _ = _closed_loop(sc, "cmpc", "riccati", 0.4, 10**9)
    inter = _interleaved(sc, "riccati", result, profile=True)
    for name in ("steering", "longitudinal"):
        r = inter[name]
        assert r["steps"] == result.t_ctrl.size
        assert set(r["profile"]) == set(PHASES) | {"other", "step", "step_cpu"}
        assert r["profile"]["solve"] > 0 and r["profile"]["linearize"] > 0 and r["profile"]["assemble"] > 0
        assert 0 < r["step_cpu_ms"]["p50"] <= r["step_ms"]["max"] * 1.5
    assert inter["longitudinal"]["profile"]["discretize"] == 0.0  # one C call with the linearization
    assert "profile" not in _interleaved(sc, "riccati", result)["longitudinal"]


def test_unused_slacks_are_held_at_zero_and_the_qp_is_the_same(closed_loop, monkeypatch):
    """A slack none of whose rows is present at a node (no obstacle, no lead) has no row of its
    own there and a unit cost: the same optimum as with its row s >= 0 and its price."""
    if "clarabel" not in available_backends():
        pytest.skip("Clarabel is not installed")
    import cmpc.mpc.longitudinal.qp as qp_module
    from cmpc.mpc.longitudinal.qp import R

    ctrl, _ = closed_loop
    settings = BackendSettings(eps_abs=1e-10, eps_rel=1e-10, max_iter=500)
    for args, kwargs in ctrl.tree_calls[::80]:
        held = LongitudinalQP.tree(ctrl.qp, *args, **kwargs)
        obstacle_rows = [R["ux_min"], R["lead"]] + [R[f"region{i}"] for i in range(4)]
        none = np.all(np.isinf(held.hi[:, 1:, obstacle_rows]), axis=-1)  # no obstacle, no lead, not near a stop
        assert none.sum() > 50
        np.testing.assert_array_equal(np.isinf(held.lo[:, 1:, R["s_obs_pos"]]), none)
        assert np.all(held.lo[:, 1:, R["s_env_pos"]] == 0.0)  # the edges are always rows
        monkeypatch.setattr(qp_module, "_ASSEMBLE", None)
        monkeypatch.setattr(qp_module, "_hold_unused_slacks", lambda *a: None)
        plain = LongitudinalQP.tree(ctrl.qp, *args, **kwargs)
        monkeypatch.undo()
        assert np.all(plain.lo[:, 1:, R["s_obs_pos"]] == 0.0)
        results = []
        for qp in (held, plain):
            be = make_backend("clarabel", settings=settings)
            be.setup(qp.flat())
            res = be.solve()
            assert res.status.ok, res.message
            results.append((res, ctrl.qp.unpack(res.z, qp)))
        (a, sa), (b, sb) = results
        assert abs(a.objective - b.objective) <= 1e-7 * max(1.0, abs(b.objective))
        assert np.max(np.abs(sa["slack_obs"])) < 1e-9 and np.max(np.abs(sb["slack_obs"])) < 1e-6
        assert abs(sa["delta"][0, 0] - sb["delta"][0, 0]) < 1e-5
        np.testing.assert_allclose(sa["x"][0], sb["x"][0], atol=1e-3)
