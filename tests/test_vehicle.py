"""Proof tests of cmpc.physics.vehicle: parameters, validation and the nonlinear plant.

The plant is checked against its equations (paper (2d)-(2f) with exact path kinematics;
docs/design.md, "Physics") written out independently here, against the linear bicycle model in
steady cornering, and against its symmetries.
"""

import math
import re

import numpy as np
import pytest
from reference_formulas import spec_fiala

from cmpc.sim.plant import rk4_step
from cmpc.physics.vehicle import (
    GRAVITY,
    SLIP_MIN_SPEED,
    PlantOptions,
    VehicleParams,
    axle_forces,
    derivatives,
    derivatives_axles,
    normal_loads,
)

P = VehicleParams()




def spec_derivatives(state, delta, fx, mu, kappa, small_angle=False):
    """The plant (paper (2d)-(2f), exact kinematics; or paper (2a)-(2c)), scalar."""
    s, e, dpsi, ux, uy, r = (float(v) for v in state)
    m, iz, a, b = 1868.0, 3049.0, 1.19, 1.44
    L = a + b
    alpha_f = math.atan((uy + a * r) / ux) - delta
    alpha_r = math.atan((uy - b * r) / ux)
    fyf = spec_fiala(alpha_f, mu, m * 9.81 * b / L, 120e3)
    fyr = spec_fiala(alpha_r, mu, m * 9.81 * a / L, 200e3)
    if small_angle:
        ds = ux - uy * dpsi
        de = uy + ux * dpsi
        ddpsi = r - kappa * ux
    else:
        ds = (ux * math.cos(dpsi) - uy * math.sin(dpsi)) / (1.0 - kappa * e)
        de = ux * math.sin(dpsi) + uy * math.cos(dpsi)
        ddpsi = r - kappa * ds
    return np.array(
        [ds, de, ddpsi, fx / m + r * uy, (fyf + fyr) / m - r * ux, (a * fyf - b * fyr) / iz]
    )


def assert_close_scaled(got, expected, rtol, scale):
    """``|got - expected| <= rtol * (|expected| + scale)`` elementwise, scale per component."""
    err = np.abs(got - expected) / (np.abs(expected) + scale)
    assert np.all(err <= rtol), f"worst relative error {np.max(err):.3e}"


def random_states(rng, n):
    """States, inputs and road data spanning linear and saturated tires, |kappa e| < 0.5."""
    state = np.column_stack(
        [
            rng.uniform(0, 100, n),  # s
            rng.uniform(-3, 3, n),  # e
            rng.uniform(-0.3, 0.3, n),  # dpsi
            rng.uniform(2, 30, n),  # ux
            rng.uniform(-2, 2, n),  # uy
            rng.uniform(-1, 1, n),  # r
        ]
    )
    delta = rng.uniform(-0.4, 0.4, n)
    fx = rng.uniform(-3000, 3000, n)
    mu = rng.uniform(0.1, 1.0, n)
    kappa = rng.uniform(-0.15, 0.15, n)
    return state, delta, fx, mu, kappa


# -- parameters -------------------------------------------------------------------------------


def test_default_vehicle_is_spec():
    assert (P.mass, P.yaw_inertia, P.a, P.b) == (1868.0, 3049.0, 1.19, 1.44)
    assert (P.cf, P.cr, P.width) == (120e3, 200e3, 1.8)
    assert P.delta_max == pytest.approx(math.radians(27.0), rel=1e-15)
    assert P.delta_rate_max == pytest.approx(math.radians(20.0), rel=1e-15)
    assert P.wheelbase == pytest.approx(2.63, rel=1e-15)
    # K = m (b/cf - a/cr) / L: positive (understeer) for this car.
    assert P.understeer_gradient == pytest.approx(1868 * (1.44 / 120e3 - 1.19 / 200e3) / 2.63)
    assert P.understeer_gradient > 0
    fzf, fzr = normal_loads(P)
    assert fzf == pytest.approx(1868 * GRAVITY * 1.44 / 2.63, rel=1e-15)
    assert fzr == pytest.approx(1868 * GRAVITY * 1.19 / 2.63, rel=1e-15)
    with pytest.raises(AttributeError):
        P.mass = 1.0  # frozen


@pytest.mark.parametrize(
    "field, value, shown",
    [
        ("mass", -1.0, "-1.0"),
        ("mass", 0.0, "0.0"),
        ("a", 0.0, "0.0"),
        ("b", -1.44, "-1.44"),
        ("yaw_inertia", float("nan"), "nan"),
        ("cf", float("inf"), "inf"),
        ("cr", float("-inf"), "-inf"),
        ("b", "1.44", "'1.44'"),
        ("cr", None, "None"),
        ("width", True, "True"),
        ("delta_max", math.pi / 2, str(math.pi / 2)),
        ("delta_max", 2.0, "2.0"),
        ("delta_rate_max", 0.0, "0.0"),
        ("drag_coeff", -0.1, "-0.1"),
        ("rolling_resistance", float("nan"), "nan"),
        # Regression: drag_coeff / rolling_resistance accepted bools (True is an int).
        ("drag_coeff", True, "True"),
        ("rolling_resistance", False, "False"),
    ],
)
def test_bad_vehicle_field_is_rejected_naming_field_and_value(field, value, shown):
    with pytest.raises(ValueError, match=rf"VehicleParams\.{field} .*got {re.escape(shown)}$"):
        VehicleParams(**{field: value})


def test_numpy_scalars_are_accepted_as_numbers():
    # Regression: np.int64 is not a Python int, and was rejected as "must be a number".
    p = VehicleParams(mass=np.int64(1500), cf=np.float64(1e5), drag_coeff=np.int32(0))
    assert p.mass == 1500.0 and type(p.mass) is float
    assert p.cf == 1e5 and p.drag_coeff == 0.0


@pytest.mark.parametrize(
    "value, shown",
    [(0.0, "0.0"), (-0.5, "-0.5"), (1.5, "1.5"), (float("nan"), "nan"), (True, "True"),
     ("0.5", "'0.5'"), (None, "None")],
)
def test_bad_sliding_ratio_is_rejected(value, shown):
    with pytest.raises(
        ValueError,
        match=rf"PlantOptions\.sliding_ratio must be in \(0, 1\], got {re.escape(shown)}$",
    ):
        PlantOptions(sliding_ratio=value)


@pytest.mark.parametrize("field", ["friction_circle", "weight_transfer", "small_angle_kinematics"])
@pytest.mark.parametrize("value", ["no", 1, None])
def test_plant_option_flags_must_be_bools(field, value):
    # Regression: any truthy object (e.g. the string "no") silently switched an option on.
    with pytest.raises(ValueError, match=rf"PlantOptions\.{field} must be a bool, got"):
        PlantOptions(**{field: value})


# -- equations of motion ----------------------------------------------------------------------


def test_derivatives_match_independent_spec_equations():
    rng = np.random.default_rng(3)
    state, delta, fx, mu, kappa = random_states(rng, 300)
    got = derivatives(state, delta, fx, P, mu, kappa)
    assert got.shape == (300, 6)
    expected = np.array([spec_derivatives(*args) for args in zip(state, delta, fx, mu, kappa)])
    # Same equations in a different order of operations: round-off only. Scale per component by
    # its typical size so that near-zero entries are compared absolutely.
    assert_close_scaled(got, expected, 1e-12, np.max(np.abs(expected), axis=0))
    # Vectorized and scalar calls agree.
    for i in (0, 17, 299):
        np.testing.assert_array_equal(
            derivatives(state[i], delta[i], fx[i], P, mu[i], kappa[i]), got[i]
        )


def test_small_angle_kinematics_option_is_paper_2a_to_2c():
    rng = np.random.default_rng(4)
    state, delta, fx, mu, kappa = random_states(rng, 200)
    opts = PlantOptions(small_angle_kinematics=True)
    got = derivatives_axles(state, delta, fx, P, mu, mu, kappa, opts)
    expected = np.array(
        [spec_derivatives(*args, small_angle=True) for args in zip(state, delta, fx, mu, kappa)]
    )
    assert_close_scaled(got, expected, 1e-12, np.max(np.abs(expected), axis=0))
    # The force rows do not depend on the kinematics option.
    exact = derivatives(state, delta, fx, P, mu, kappa)
    np.testing.assert_array_equal(got[:, 3:], exact[:, 3:])
    # ...and the kinematics really differ (off by several % at these angles).
    assert np.max(np.abs(got[:, 1] - exact[:, 1])) > 0.05


def test_steady_state_cornering_matches_linear_bicycle_model():
    """Constant small steer on asphalt at 10 m/s: yaw rate r = ux delta / (L + K ux^2).

    The speed is held by zeroing d ux/dt in a wrapper around the plant (the car is driven
    at constant ux, as the linear bicycle model assumes); the path states are irrelevant
    to the lateral dynamics (kappa = 0).
    """
    ux, delta, mu = 10.0, 0.01, 0.9

    def f(y):
        d = derivatives(y, delta, 0.0, P, mu, 0.0)
        d[3] = 0.0  # hold ux constant
        return d

    y = np.array([0.0, 0.0, 0.0, ux, 0.0, 0.0])
    for _ in range(1200):  # 6 s at 5 ms: the lateral modes decay in well under 1 s
        y = rk4_step(f, y, 0.005)
    dy = f(y)
    assert abs(dy[4]) < 1e-9 and abs(dy[5]) < 1e-9  # steady
    L, K = P.wheelbase, P.understeer_gradient
    r_lin = ux * delta / (L + K * ux**2)
    # Linear model: uy = r (b - m a ux^2 / (L cr)) (rear slip balance).
    uy_lin = r_lin * (P.b - P.mass * P.a * ux**2 / (L * P.cr))
    # Tolerances. At these slips (0.002-0.004 rad) the Fiala tire is softer than C by up to
    # C|t|/(3 mu fz) ~ 2 % on both axles; scaling both stiffnesses raises K by that much, and K ux^2
    # is 14 % of L + K ux^2, so r drops by ~0.2-0.3 %: 1 % bounds it. uy = b r + ux alpha_r is a
    # difference of two similar terms and takes the rear softening ~2x amplified: 2 %.
    # Measured: r/r_lin - 1 = -1.75e-3, uy/uy_lin - 1 = -7.0e-3 (delta = 0.02: -3.5e-3, -1.4e-2).
    assert y[5] == pytest.approx(r_lin, rel=0.01)
    assert y[4] == pytest.approx(uy_lin, rel=0.02)
    assert y[5] < r_lin  # both axles soften alike, which scales K up: r lies below r_lin


def test_straight_driving_stays_straight():
    def f(y):
        return derivatives(y, 0.0, 0.0, P, 0.9, 0.0)

    y = np.array([0.0, 0.0, 0.0, 12.0, 0.0, 0.0])
    for _ in range(500):
        y = rk4_step(f, y, 0.01)
    assert np.all(np.abs(y[[1, 2, 4, 5]]) <= 1e-12)
    assert y[3] == 12.0 and y[0] == pytest.approx(60.0, rel=1e-12)


def test_left_right_mirror_symmetry_is_exact():
    rng = np.random.default_rng(5)
    state, delta, fx, mu, kappa = random_states(rng, 200)
    flip = np.array([1.0, -1.0, -1.0, 1.0, -1.0, -1.0])
    d = derivatives(state, delta, fx, P, mu, kappa)
    d_m = derivatives(state * flip, -delta, fx, P, mu, -kappa)
    # Every operation is odd or even exactly in IEEE arithmetic: no tolerance.
    np.testing.assert_array_equal(d_m, d * flip)
    # And along a trajectory (a tight left turn against its mirrored right turn).
    y = np.array([0.0, 1.2, 0.1, 8.0, 0.3, -0.2])
    y_m = y * flip
    for _ in range(200):
        y = rk4_step(lambda z: derivatives(z, 0.05, 500.0, P, 0.25, 1 / 15), y, 0.002)
        y_m = rk4_step(lambda z: derivatives(z, -0.05, 500.0, P, 0.25, -1 / 15), y_m, 0.002)
    np.testing.assert_array_equal(y_m, y * flip)


@pytest.mark.parametrize("ux", [0.0, 1e-12, -0.3, 0.5 * SLIP_MIN_SPEED])
def test_standstill_guard_gives_finite_derivatives(ux):
    state = np.array(
        [[0.0, 0.5, 0.1, ux, 0.2, -0.1], [0.0, 20.0, -0.2, ux, 0.0, 0.3], [1.0, 0.0, 0.0, ux, 0, 0]]
    )
    kappa = np.array([0.05, 0.06, 0.0])  # second row: kappa e = 1.2, past the centre of curvature
    with np.errstate(all="raise"):
        d = derivatives(state, np.array([0.1, -0.3, 0.0]), 0.0, P, 0.25, kappa)
    assert np.all(np.isfinite(d))
    # No lateral motion, no steer, straight road: only s moves (at ux).
    np.testing.assert_array_equal(d[2], [ux, 0.0, 0.0, 0.0, 0.0, 0.0])


def test_friction_circle_option_derates_the_front_axle_only():
    fx = 0.8 * 0.25 * normal_loads(P)[0]
    state = np.array([0.0, 0.0, 0.0, 5.0, 0.5, 0.6])  # both axles past saturation
    plain = axle_forces(state, -0.2, fx, P, 0.25, 0.25)
    derated = axle_forces(state, -0.2, fx, P, 0.25, 0.25, PlantOptions(friction_circle=True))
    fzf, fzr = normal_loads(P)
    assert abs(plain[0]) == pytest.approx(0.25 * fzf, rel=1e-14)
    assert abs(derated[0]) == pytest.approx(0.6 * 0.25 * fzf, rel=1e-12)  # sqrt(1 - 0.8^2)
    assert derated[1] == plain[1]  # rear axle carries no drive force (front-wheel drive)


def test_weight_transfer_option_conserves_total_load():
    fx = np.array([-4000.0, 0.0, 3000.0])
    fzf, fzr = normal_loads(P, fx, PlantOptions(weight_transfer=True))
    np.testing.assert_allclose(fzf + fzr, P.mass * GRAVITY, rtol=1e-14)
    np.testing.assert_allclose(fzf, P.mass * GRAVITY * P.b / P.wheelbase - P.h_cg * fx / 2.63)
