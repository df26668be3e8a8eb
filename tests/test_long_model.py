"""Tests of the longitudinal MPC's prediction model (cmpc.mpc.longitudinal.model).

Layers: the Jacobians against central finite differences of the plant's own derivative
(cmpc.physics.vehicle.derivatives_axles); a one-step prediction of the discretized model against
the plant integrated with RK4 for small deviations; the straight-line braking distance of the
model against v^2 / (2 a); the friction-circle derating of both axles; bad input.
"""

from __future__ import annotations

import numpy as np
import pytest

from cmpc.mpc.longitudinal.model import (
    LongOperatingPoint,
    axle_longitudinal_forces,
    discretize_zoh,
    linearize_long,
    long_dynamics,
)
from cmpc.physics.tire import useful_slip
from cmpc.physics.vehicle import GRAVITY, PlantOptions, VehicleParams, derivatives_axles, normal_loads
from cmpc.sim.plant import rk4_step

P = VehicleParams()
MG = P.mass * GRAVITY
ORDER = [4, 5, 2, 1, 3, 0]  # plant [s, e, dpsi, ux, uy, r] -> MPC [uy, r, dpsi, e, ux, s]


def _op(rng, n, *, mu=0.3, fx=None, kappa=0.02, kslope=1e-3):
    x = np.column_stack([
        rng.normal(0, 0.05, n), rng.normal(0, 0.05, n), rng.normal(0, 0.1, n), rng.normal(0, 0.5, n),
        rng.uniform(3, 20, n), rng.uniform(0, 50, n),
    ])
    delta = rng.normal(0, 0.005, n)
    fx = rng.uniform(0, 3000, n) if fx is None else np.full(n, fx)
    return LongOperatingPoint(x, delta, fx, np.full(n, kappa), np.full(n, kslope), np.full(n, mu))


def _plant6(x, u, kappa_of_s, mu):
    """The plant's derivative (friction circle on: drive derates the front axle) in MPC order."""
    x = np.atleast_2d(x)
    u = np.atleast_2d(u)
    state = x[:, [5, 3, 2, 4, 0, 1]]
    d = derivatives_axles(state, u[:, 0], u[:, 1] * MG, P, mu, mu, kappa_of_s(x[:, 5]),
                          PlantOptions(friction_circle=True))
    return d[:, ORDER]


def test_affine_model_is_the_plant_at_the_operating_point_and_its_jacobian():
    """At drive forces (where the plant derates the front axle exactly as the model) the affine
    model equals the plant at the operating point, and A is the plant's Jacobian in x (finite
    differences), with the curvature affine in s."""
    rng = np.random.default_rng(1)
    op = _op(rng, 6)
    lin = linearize_long(op, P, brake_front_fraction=0.6, band_fraction=0.999999)
    s_bar = op.x[:, 5].copy()

    def kappa_of(s):
        return op.kappa + op.kappa_slope * (s - s_bar)

    u = np.column_stack((op.delta, op.fx / MG))
    # The plant derates by its own fx; the model by the operating point's, the same here.
    f0 = _plant6(op.x, u, kappa_of, 0.3)
    affine = np.einsum("nij,nj->ni", lin.A, op.x) + np.einsum("nij,nj->ni", lin.B, u) + lin.c
    np.testing.assert_allclose(affine, f0, atol=1e-9)
    h = 1e-6
    for i in range(6):
        dx = np.zeros(6)
        dx[i] = h
        fd = (_plant6(op.x + dx, u, kappa_of, 0.3) - _plant6(op.x - dx, u, kappa_of, 0.3)) / (2 * h)
        np.testing.assert_allclose(lin.A[:, :, i], fd, atol=2e-6 * max(1.0, np.abs(fd).max()))
    # Inputs: steer on the lateral rows, the scaled force on dux/dt only (g per unit of m g).
    fd_delta = (_plant6(op.x, u + [h, 0], kappa_of, 0.3) - _plant6(op.x, u - [h, 0], kappa_of, 0.3)) / (2 * h)
    np.testing.assert_allclose(lin.B[:, :, 0], fd_delta, atol=1e-4)
    np.testing.assert_allclose(lin.B[:, 4, 1], GRAVITY)
    assert np.all(lin.B[:, [0, 1, 2, 3, 5], 1] == 0)


def test_jacobian_with_drag_and_rolling_resistance():
    """The resistance's slope in ux enters A[ux, ux] (finite differences of the same model)."""
    p = VehicleParams(drag_coeff=0.4, rolling_resistance=150.0)
    rng = np.random.default_rng(2)
    op = _op(rng, 4, fx=-2000.0)
    lin = linearize_long(op, p, brake_front_fraction=0.6, band_fraction=0.999999)
    u = np.column_stack((op.delta, op.fx / (p.mass * GRAVITY)))
    h = 1e-6
    dx = np.zeros(6)
    dx[4] = h
    kw = dict(fx_derate=op.fx, brake_front_fraction=0.6)
    fd = (long_dynamics(op.x + dx, u, op.kappa, op.mu, p, **kw) - long_dynamics(op.x - dx, u, op.kappa, op.mu, p, **kw))
    np.testing.assert_allclose(lin.A[:, 4, 4], fd[:, 4] / (2 * h), rtol=1e-6)
    assert np.all(lin.A[:, 4, 4] < 0)


def _one_step_error(dt, eps, fx, rng_seed=3):
    """Largest error of the discrete model's one-step prediction against the plant (RK4, 1 ms),
    from a deviation of size ``eps`` about straight driving under a constant drive force."""
    rng = np.random.default_rng(rng_seed)
    x_op = np.array([0.0, 0.0, 0.0, 0.0, 12.0, 10.0])
    op = LongOperatingPoint(x_op[None], np.zeros(1), np.array([fx]), np.zeros(1), np.zeros(1), np.array([0.9]))
    disc = discretize_zoh(linearize_long(op, P, brake_front_fraction=0.6), np.array([dt]))
    worst = 0.0
    for _ in range(4):
        dev = rng.normal(size=6) * np.array([1.0, 0.5, 0.1, 1.0, 1.0, 1.0]) * eps
        x0 = x_op + dev
        u = np.array([rng.normal() * 0.1 * eps, fx / MG])
        pred = disc.Phi[0] @ x0 + disc.G[0] @ u + disc.cd[0]
        y = x0[[5, 3, 2, 4, 0, 1]]
        for _ in range(int(round(dt / 1e-3))):
            y = rk4_step(lambda s: derivatives_axles(s, u[0], u[1] * MG, P, 0.9, 0.9, 0.0,
                                                     PlantOptions(friction_circle=True)), y, 1e-3)
        worst = max(worst, float(np.abs(pred - y[ORDER]).max()))
    return worst


@pytest.mark.parametrize("dt", [0.02, 0.3])
def test_one_step_prediction_matches_the_plant(dt):
    """A 20 ms and a 300 ms stage from small deviations about straight driving at constant speed:
    the discrete model against the plant integrated with RK4. The error is the linearization's,
    second order in the deviation; under a drive force the speed changes along the stage and the
    lateral rows see it to first order (measured 7.5e-5 at a 1 cm deviation over 300 ms)."""
    e1, e2 = _one_step_error(dt, 1e-2, 0.0), _one_step_error(dt, 5e-3, 0.0)
    assert e1 < 3e-4  # measured 1.6e-4 (20 ms) and 2.8e-5 (300 ms)
    assert e2 < 0.3 * e1  # halving the deviation quarters the error
    assert _one_step_error(dt, 1e-2, 900.0) < 2e-4


def test_straight_line_braking_distance_is_v2_over_2a():
    """The discrete model, driven with a constant braking force on a straight road, stops in
    v^2 / (2 a) (exact for the ZOH model: ux is linear in time)."""
    v0, decel = 15.0, 6.0
    dt = np.full(40, 0.1)
    x = np.array([0.0, 0.0, 0.0, 0.0, v0, 0.0])
    fxs = -decel / GRAVITY
    t_stop = v0 / decel
    for k in range(40):
        if k * 0.1 >= t_stop - 1e-9:
            break
        op = LongOperatingPoint(x[None], np.zeros(1), np.array([fxs * MG]), np.zeros(1), np.zeros(1), np.ones(1))
        d = discretize_zoh(linearize_long(op, P, brake_front_fraction=0.6), dt[:1])
        x = d.Phi[0] @ x + d.G[0] @ [0.0, fxs] + d.cd[0]
    assert x[4] == pytest.approx(0.0, abs=1e-9)
    assert x[5] == pytest.approx(v0**2 / (2 * decel), rel=1e-9)


def test_braking_derates_both_axles_and_drive_the_front():
    """Drive on the front axle; braking split; the front band of the derated capacity."""
    f, r = axle_longitudinal_forces(np.array([1000.0, -1000.0]), 0.6)
    np.testing.assert_allclose(f, [1000.0, -600.0])
    np.testing.assert_allclose(r, [0.0, -400.0])
    fzf, fzr = normal_loads(P)
    mu = 0.5
    n = 3
    x = np.zeros((n, 6))
    x[:, 4] = 10.0
    fx = np.array([0.0, 0.5 * mu * fzf, -0.8 * mu * fzf / 0.6])
    op = LongOperatingPoint(x, np.zeros(n), fx, np.zeros(n), np.zeros(n), np.full(n, mu))
    lin = linearize_long(op, P, brake_front_fraction=0.6, band_fraction=0.95)
    fxf, fxr = axle_longitudinal_forces(fx, 0.6)
    np.testing.assert_allclose(lin.alpha_f_band, useful_slip(mu, fzf, P.cf, 0.95, fx=fxf))
    cap_r = np.sqrt((mu * fzr) ** 2 - fxr**2)
    np.testing.assert_allclose(lin.alpha_r_peak, np.arctan(3 * cap_r / P.cr))
    assert lin.alpha_f_band[0] > lin.alpha_f_band[1] > lin.alpha_f_band[2]
    assert lin.alpha_r_peak[2] < lin.alpha_r_peak[0] == lin.alpha_r_peak[1]


def test_discretize_rejects_mismatched_stage_lengths():
    rng = np.random.default_rng(0)
    lin = linearize_long(_op(rng, 3), P, brake_front_fraction=0.6)
    with pytest.raises(ValueError, match="3 stages but dt has shape"):
        discretize_zoh(lin, np.full(2, 0.1))
