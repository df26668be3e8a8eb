"""The longitudinal contingency's progress price, its standstill rows and the averaged
linearization point (docs/design.md, "Speed and braking", "Why the contingency braked")."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from test_long_qp import HORIZON, P, PERIOD, SP, random_stages

from cmpc.config.controller import Weights
from cmpc.config.longitudinal import LongitudinalConfig
from cmpc.mpc.longitudinal.qp import R, V, LongitudinalQP
from cmpc.physics.vehicle import SLIP_MIN_SPEED

N = HORIZON.n
STILL_ROWS = ("yaw_hi", "yaw_lo", "rear_hi", "rear_lo", "front_hi", "front_lo")


def _tree(speed: LongitudinalConfig, stages, M=2, weights=(1.0, 0.5)):
    qp = LongitudinalQP(HORIZON, M, Weights(), speed, P, PERIOD, trajectory_weights=weights)
    return qp.tree(np.array([0, 0, 0, 0, 8.0, 0]), 0.0, 0.0, stages)


def test_progress_price_is_on_the_contingencies_last_progress_only():
    stages = random_stages(np.random.default_rng(0), 2)
    with_price = _tree(dataclasses.replace(SP, q_progress=2.0), stages)
    without = _tree(dataclasses.replace(SP, q_progress=0.0), stages)
    diff = with_price.h - without.h
    assert diff[1, N, V["s"]] == pytest.approx(-2.0 * 0.5)  # scaled by the trajectory weight
    diff[1, N, V["s"]] = 0.0
    assert np.all(diff == 0.0)  # nothing else, and nothing on the nominal
    np.testing.assert_array_equal(with_price.H, without.H)


def test_progress_price_moves_the_contingency_farther():
    """The same QP solved with and without the price: the contingency gets farther, the rows hold."""
    from cmpc.solvers import available_backends, make_backend

    name = next((b for b in ("riccati", "clarabel", "piqp") if b in available_backends()), None)
    if name is None:
        pytest.skip("no QP backend is installed")
    stages = random_stages(np.random.default_rng(1), 2, lead=False, region=False)
    ends = []
    for q in (0.0, 5.0):
        qp = LongitudinalQP(HORIZON, 2, Weights(), dataclasses.replace(SP, q_progress=q), P, PERIOD)
        data = qp.update(np.array([0, 0, 0, 0, 8.0, 0]), 0.0, 0.0, stages)
        be = make_backend(name)
        be.setup(data)
        res = be.solve()
        assert res.status.ok, res.message
        ends.append(qp.unpack(res.z)["x"][1, -1, 5])
    assert ends[1] > ends[0] + 1.0, ends


def test_standstill_nodes_drop_the_slip_and_yaw_rows_only_there():
    stages = random_stages(np.random.default_rng(2), 2)
    ux_bar = stages.ux_bar.copy()
    ux_bar[1, 30:] = 0.0  # the contingency's plan stands still from node 31 on
    ux_bar[1, 29] = SLIP_MIN_SPEED  # at the floor: the rows stay
    stages = dataclasses.replace(stages, ux_bar=ux_bar)
    on = _tree(dataclasses.replace(SP, standstill_rows_off=True), stages)
    off = _tree(dataclasses.replace(SP, standstill_rows_off=False), stages)
    for name in STILL_ROWS:
        r = R[name]
        assert np.all(np.isinf(on.hi[1, 31:, r])), name
        assert np.all(np.isfinite(off.hi[1, 31:, r])), name
        np.testing.assert_array_equal(on.hi[:, :31, r], off.hi[:, :31, r])
        np.testing.assert_array_equal(on.hi[0, :, r], off.hi[0, :, r])
    others = [i for i, n in enumerate(R) if n not in STILL_ROWS]
    np.testing.assert_array_equal(on.hi[..., others], off.hi[..., others])


@pytest.mark.parametrize("field", ["standstill_rows_off", "friction_coupling"])
def test_flags_must_be_booleans(field):
    with pytest.raises(ValueError, match=f"LongitudinalConfig.{field} must be true or false"):
        LongitudinalConfig(**{field: 1})


def test_progress_price_must_be_non_negative():
    with pytest.raises(ValueError, match="q_progress"):
        LongitudinalConfig(q_progress=-1.0)


@pytest.mark.parametrize("average", [True, False])
def test_linearization_point_is_the_mean_of_the_last_two_plans_shifted(average):
    """With ``average_linearization`` step k is linearized about the mean of the plans of steps
    k-1 and k-2, both shifted to step k's time; without, about step k-1's."""
    from cmpc.mpc.longitudinal.controller import LongitudinalController
    from cmpc.scenarios import load
    from cmpc.solvers import available_backends

    sc = load("ice_turn_fast")
    cfg = sc.controller_config("cmpc")
    if cfg.backend not in available_backends():
        pytest.skip(f"the {cfg.backend} backend is not available")
    cfg = dataclasses.replace(cfg, average_linearization=average)
    ctrl = LongitudinalController(cfg, sc.road, sc.speed, sc.vehicle)
    seen = []
    original = ctrl.predictor.stages

    def stages(plans, *args, **kwargs):
        seen.append(tuple(plans))
        return original(plans, *args, **kwargs)

    ctrl.predictor.stages = stages
    state = np.array([20.0, 0.3, 0.01, 7.0, 0.02, 0.01])
    kept = []
    for k in range(3):
        state = state + np.array([0.14, 0.0, 0.0, 0.0, 0.0, 0.0])
        ctrl.step(state, 0.02 * k, fx_applied=0.0)
        kept.append(ctrl.plans)
    used = seen[-1]
    last = [ctrl.predictor.shift(p, 0.04, state) for p in kept[1]]
    before = [ctrl.predictor.shift(p, 0.04, state) for p in kept[0]]
    for j, p in enumerate(used):
        for f in ("x", "delta", "s", "ux", "fx"):
            a, b = getattr(last[j], f), getattr(before[j], f)
            np.testing.assert_allclose(getattr(p, f), 0.5 * (a + b) if average else a, rtol=0, atol=1e-12)
    assert np.max(np.abs(last[1].fx - before[1].fx)) > 1e-6  # the two plans differ


# ============================================================================ friction coupling
def _stages_of_a_braking_plan(monkeypatch, fx_g):
    """Stage data of ice_turn_fast's controller about its first guess with every force at
    ``fx_g`` (units of m g), and the operating point the predictor linearized about."""
    import cmpc.mpc.longitudinal.predict as predict
    from cmpc.mpc.longitudinal.controller import LongitudinalController
    from cmpc.scenarios import load

    sc = load("ice_turn_fast")
    ctrl = LongitudinalController(sc.controller_config("cmpc"), sc.road, sc.speed, sc.vehicle)
    state = np.array([40.0, 0.2, 0.01, 7.0, 0.05, 0.1])
    fx = fx_g * sc.vehicle.mass * 9.81
    plans = ctrl._initial_plans(state, 0.0, 0.02, fx)
    from cmpc.mpc.longitudinal.model import linearize_long

    seen = []
    original = predict.stage_models  # linearizes, couples and discretizes the stages of one operating point

    def spy(op, *args, **kwargs):
        seen.append(op)
        return original(op, *args, **kwargs)

    monkeypatch.setattr(predict, "stage_models", spy)
    stages = ctrl.predictor.stages(plans, 0.0, state, fx0=fx)
    return ctrl, stages, seen[0], linearize_long


@pytest.mark.parametrize("fx_g", [-0.05, 0.03])
def test_coupled_bands_are_chords_below_the_friction_circle(monkeypatch, fx_g):
    """The slip band's line in the force lies below the band itself between the operating force
    and the force limit on its side (braking shrinks the band, and so does drive)."""
    ctrl, stages, op, linearize = _stages_of_a_braking_plan(monkeypatch, fx_g)
    sp, cfg, p = ctrl.config.speed_planning, ctrl.config, ctrl.params
    M, n = stages.fxs_bar.shape
    assert stages.band_slope.shape == (M, n, 2)
    slope = stages.band_slope.reshape(M * n, 2)
    fbar = stages.fxs_bar.reshape(M * n)
    assert np.all(np.sign(slope[:, 0]) == -np.sign(fx_g))  # the band shrinks away from zero force
    lin0 = linearize(op, p, brake_front_fraction=sp.brake_front_fraction, band_fraction=cfg.band_fraction)
    fzf, fzr = p.b / p.wheelbase, p.a / p.wheelbase  # each axle's share of m g
    bf = sp.brake_front_fraction
    if fx_g < 0:  # braking: the axle whose circle the split fills first
        per = -np.maximum(-sp.brake_accel_max / 9.81, -cfg.band_fraction * stages.mu * min(fzf / bf, fzr / (1 - bf)))
        limit = np.repeat(-per, n)
    else:  # drive, on the front axle
        limit = np.repeat(np.minimum(sp.drive_accel_max / 9.81, cfg.band_fraction * stages.mu * fzf), n)
    for frac in (0.25, 0.5, 0.75, 1.0):
        f = fbar + frac * (limit - fbar)  # between the operating force and the limit on its side
        true = linearize(replace_fx(op, f * p.mass * 9.81), p, brake_front_fraction=sp.brake_front_fraction,
                         band_fraction=cfg.band_fraction)
        line = lin0.alpha_f_band + slope[:, 0] * (f - fbar)
        assert np.all(line <= true.alpha_f_band + 1e-9), np.max(line - true.alpha_f_band)


def replace_fx(op, fx):
    return dataclasses.replace(op, fx=fx)


def test_without_coupling_the_stages_carry_no_slopes(monkeypatch):
    from cmpc.mpc.longitudinal.controller import LongitudinalController
    from cmpc.scenarios import load

    sc = load("ice_turn_fast")
    cfg = sc.controller_config("cmpc")
    cfg = dataclasses.replace(cfg, speed_planning=dataclasses.replace(cfg.speed_planning, friction_coupling=False))
    ctrl = LongitudinalController(cfg, sc.road, sc.speed, sc.vehicle)
    state = np.array([40.0, 0.2, 0.01, 7.0, 0.05, 0.1])
    stages = ctrl.predictor.stages(ctrl._initial_plans(state, 0.0, 0.02, -500.0), 0.0, state, fx0=-500.0)
    assert stages.band_slope is None and stages.fxs_bar is None
