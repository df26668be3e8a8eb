"""Proof tests of cmpc.physics.tire: the Fiala brush tire of SPEC §2 and its refinements.

Every check is against an independent statement of the physics (the SPEC §2 formula written out
here with ``math``, finite differences, closed-form peak values), never against the module itself.
"""

import math
import warnings

import numpy as np
import pytest
from reference_formulas import spec_fiala

from cmpc.physics.tire import fiala, fiala_slope, peak_force, saturation_slip, useful_slip

# Default vehicle's axle data (SPEC §2): static front load m g b / L and the cornering stiffnesses.
FZ_F = 1868.0 * 9.81 * 1.44 / 2.63  # [N]
C_F = 120e3  # [N/rad]
C_R = 200e3  # [N/rad]
SURFACES = (0.9, 0.25, 0.10)  # asphalt, snow, polished ice (paper)




@pytest.fixture
def no_warnings():
    """Turn every warning (0/0, overflow, invalid value) into an error inside the test."""
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        yield


# -- single-friction Fiala --------------------------------------------------------------------


@pytest.mark.parametrize("mu", SURFACES)
def test_odd_symmetry(mu):
    alpha = np.linspace(-0.6, 0.6, 2001)
    # Exact: tan, abs, sign and products are odd in IEEE arithmetic, so no tolerance.
    # Regression: the cubic term was computed with t**3, whose vectorized numpy power differs by
    # one ulp between t and -t on some inputs, which broke exact left/right mirror symmetry.
    np.testing.assert_array_equal(fiala(-alpha, mu, FZ_F, C_F), -fiala(alpha, mu, FZ_F, C_F))
    np.testing.assert_array_equal(
        fiala_slope(-alpha, mu, FZ_F, C_F), fiala_slope(alpha, mu, FZ_F, C_F)
    )
    assert fiala(0.0, mu, FZ_F, C_F) == 0.0


@pytest.mark.parametrize("mu", SURFACES)
@pytest.mark.parametrize("c", (C_F, C_R))
def test_slope_at_zero_is_minus_c(mu, c):
    assert fiala_slope(0.0, mu, FZ_F, c) == pytest.approx(-c, rel=1e-15)
    # Central difference. F'' jumps at 0 (the |t| t term is odd, it does not cancel), so the
    # quotient is -C (1 - C h / (3 mu fz)) + O(h^2): relative error C h/(3 mu fz) <= 4e-8 for
    # h = 1e-9 on ice; round-off 1e-16 |F(h)| / h is 1e-16 relative. Tolerance 1e-7.
    h = 1e-9
    fd = (fiala(h, mu, FZ_F, c) - fiala(-h, mu, FZ_F, c)) / (2.0 * h)
    assert fd == pytest.approx(-c, rel=1e-7)


@pytest.mark.parametrize("mu", SURFACES)
def test_peak_reached_at_saturation_slip_and_constant_beyond(mu):
    peak = mu * FZ_F
    alpha_sl = saturation_slip(mu, FZ_F, C_F)
    assert alpha_sl == pytest.approx(math.atan(3.0 * mu * FZ_F / C_F), rel=1e-15)
    assert peak_force(mu, FZ_F) == pytest.approx(peak, rel=1e-15)
    # At alpha_sl the polynomial equals -mu fz up to round-off of terms of size 3 mu fz.
    assert fiala(alpha_sl, mu, FZ_F, C_F) == pytest.approx(-peak, rel=1e-12)
    beyond = np.linspace(alpha_sl, 1.5, 500)
    np.testing.assert_array_equal(fiala(beyond, mu, FZ_F, C_F), -peak)
    np.testing.assert_array_equal(fiala(-beyond, mu, FZ_F, C_F), peak)
    np.testing.assert_array_equal(fiala_slope(beyond, mu, FZ_F, C_F), 0.0)
    # No slip gives more than the peak (the curve rises monotonically to it).
    grid = np.linspace(-3 * alpha_sl, 3 * alpha_sl, 20001)
    force = fiala(grid, mu, FZ_F, C_F)
    assert np.max(np.abs(force)) <= peak * (1.0 + 1e-12)
    inside = (grid > 0) & (grid < alpha_sl)
    assert np.all(np.diff(force[inside]) < 0)


@pytest.mark.parametrize("mu", SURFACES)
def test_force_and_slope_continuous_at_saturation(mu):
    alpha_sl = float(saturation_slip(mu, FZ_F, C_F))
    peak = mu * FZ_F
    eps = 1e-7
    below, above = fiala(alpha_sl - eps, mu, FZ_F, C_F), fiala(alpha_sl + eps, mu, FZ_F, C_F)
    # The slope is zero at alpha_sl, so F(alpha_sl - eps) = -peak + O(F'' eps^2); with
    # F'' ~ 2C/alpha_sl <= 1e8 N/rad^2 that is < 1e-6 N. A jump would be of order peak.
    assert abs(below - above) <= 1e-9 * peak + 1e-6
    # Slope below alpha_sl is ~F'' eps <= 10 N/rad, against C = 1.2e5 N/rad at zero slip.
    assert abs(fiala_slope(alpha_sl - eps, mu, FZ_F, C_F)) <= 1e-4 * C_F
    assert fiala_slope(alpha_sl + eps, mu, FZ_F, C_F) == 0.0
    # One-sided difference quotients from both sides tend to the same (zero) slope.
    h = 1e-6
    left = (fiala(alpha_sl, mu, FZ_F, C_F) - fiala(alpha_sl - h, mu, FZ_F, C_F)) / h
    assert abs(left) <= 1e-3 * C_F


@pytest.mark.parametrize("mu", SURFACES)
def test_slope_equals_central_difference(mu):
    rng = np.random.default_rng(1)
    alpha_sl = float(saturation_slip(mu, FZ_F, C_F))
    alpha = rng.uniform(-2.5 * alpha_sl, 2.5 * alpha_sl, 400)
    # F is C^1 everywhere but F'' jumps at 0 (|t| t) and at +-alpha_sl: keep the points 1e-5
    # away from both, more than the difference step h = 1e-7.
    keep = (np.abs(alpha) > 1e-5) & (np.abs(np.abs(alpha) - alpha_sl) > 1e-5)
    alpha = alpha[keep]
    h = 1e-7
    fd = (fiala(alpha + h, mu, FZ_F, C_F) - fiala(alpha - h, mu, FZ_F, C_F)) / (2.0 * h)
    # Truncation h^2 F''' / 6 < 1e-6 N/rad, round-off 1e-16 * 1e4 N / 1e-7 = 1e-5 N/rad:
    # 1e-6 C = 0.12 N/rad bounds both; a wrong chain-rule factor (1 + t^2) would miss by
    # ~t^2 C > 10 N/rad already at 0.01 rad.
    np.testing.assert_allclose(fiala_slope(alpha, mu, FZ_F, C_F), fd, rtol=0, atol=1e-6 * C_F)


def test_fiala_matches_independent_spec_formula():
    rng = np.random.default_rng(2)
    n = 500
    alpha = rng.uniform(-0.3, 0.3, n)
    mu = rng.uniform(0.05, 1.2, n)
    fz = rng.uniform(2e3, 1.5e4, n)
    c = rng.uniform(5e4, 3e5, n)
    expected = np.array([spec_fiala(*args) for args in zip(alpha, mu, fz, c)])
    # Same formula, different grouping of the terms: differences are round-off of terms of size
    # <= 3 mu fz, so 1e-12 relative to the peak.
    err = np.abs(fiala(alpha, mu, fz, c) - expected)
    assert np.all(err <= 1e-12 * mu * fz), float(np.max(err / (mu * fz)))
    assert np.mean(np.abs(alpha) < np.arctan(3 * mu * fz / c)) > 0.2  # both branches covered
    assert np.mean(np.abs(alpha) >= np.arctan(3 * mu * fz / c)) > 0.2


def test_broadcasting_over_alpha_mu_fz():
    alpha = np.linspace(-0.2, 0.2, 7).reshape(7, 1, 1)
    mu = np.array(SURFACES).reshape(1, 3, 1)
    fz = np.array([4e3, FZ_F]).reshape(1, 1, 2)
    force = fiala(alpha, mu, fz, C_F)
    slope = fiala_slope(alpha, mu, fz, C_F)
    assert force.shape == slope.shape == (7, 3, 2)
    assert saturation_slip(mu, fz, C_F).shape == (1, 3, 2)
    for i, j, k in np.ndindex(7, 3, 2):
        args = (alpha[i, 0, 0], mu[0, j, 0], fz[0, 0, k], C_F)
        assert force[i, j, k] == pytest.approx(spec_fiala(*args), rel=1e-12, abs=1e-9)
        assert slope[i, j, k] == fiala_slope(*args)
    # Stiffness broadcasts too.
    assert fiala(0.01, 0.9, FZ_F, np.array([C_F, C_R])).shape == (2,)


# -- separate sliding friction ----------------------------------------------------------------


@pytest.mark.parametrize("mu, ratio", [(0.9, 0.5), (0.25, 0.8), (0.1, 0.95)])
def test_sliding_friction_continuous_and_slides_at_mu_s(mu, ratio):
    mu_s = ratio * mu
    alpha_sl = float(saturation_slip(mu, FZ_F, C_F))  # same alpha_sl, set by the peak mu
    eps = 1e-7
    below = fiala(alpha_sl - eps, mu, FZ_F, C_F, mu_s=mu_s)
    above = fiala(alpha_sl + eps, mu, FZ_F, C_F, mu_s=mu_s)
    # Continuity: same argument as the single-mu case (zero slope at alpha_sl), < 1e-6 N.
    assert abs(below - above) <= 1e-9 * mu * FZ_F + 1e-6
    assert abs(fiala_slope(alpha_sl - eps, mu, FZ_F, C_F, mu_s=mu_s)) <= 1e-4 * C_F
    beyond = np.linspace(alpha_sl, 1.2, 200)
    np.testing.assert_allclose(fiala(beyond, mu, FZ_F, C_F, mu_s=mu_s), -mu_s * FZ_F, rtol=1e-15)
    np.testing.assert_allclose(fiala(-beyond, mu, FZ_F, C_F, mu_s=mu_s), mu_s * FZ_F, rtol=1e-15)
    # Still stiffness C at zero, and the curve rises above the sliding value before alpha_sl.
    assert fiala_slope(0.0, mu, FZ_F, C_F, mu_s=mu_s) == pytest.approx(-C_F, rel=1e-15)
    # With u = tan(alpha)/tan(alpha_sl) the form is |F|/(mu fz) = 3u - 3(2-q)u^2 + (3-2q)u^3
    # (q = mu_s/mu): its maximum is (4-3q)/(3-2q)^2 at u = 1/(3-2q), above q for q < 1.
    u = np.linspace(0.0, 1.0, 20001)
    grid = np.arctan(u * math.tan(alpha_sl))
    peak = (4 - 3 * ratio) / (3 - 2 * ratio) ** 2 * mu * FZ_F
    top = np.max(np.abs(fiala(grid, mu, FZ_F, C_F, mu_s=mu_s)))
    assert top == pytest.approx(peak, rel=1e-8)  # grid step 5e-5 in u: error ~ F'' du^2 < 1e-8
    assert top > mu_s * FZ_F
    # Slope agrees with a central difference in the interior (tolerance as above).
    a = np.linspace(0.05, 0.95, 19) * alpha_sl
    h = 1e-7
    fd = (fiala(a + h, mu, FZ_F, C_F, mu_s=mu_s) - fiala(a - h, mu, FZ_F, C_F, mu_s=mu_s)) / (2 * h)
    np.testing.assert_allclose(fiala_slope(a, mu, FZ_F, C_F, mu_s=mu_s), fd, atol=1e-6 * C_F)


def test_sliding_equal_to_peak_is_the_single_friction_model():
    alpha = np.linspace(-0.3, 0.3, 301)
    np.testing.assert_allclose(
        fiala(alpha, 0.25, FZ_F, C_F, mu_s=0.25), fiala(alpha, 0.25, FZ_F, C_F), rtol=1e-14
    )


def test_zero_friction_gives_zero_force_without_warnings(no_warnings):
    # Regression: mu = mu_s = 0 used to evaluate 0/0 for the sliding ratio (RuntimeWarning).
    alpha = np.array([-0.1, 0.0, 0.05])
    np.testing.assert_array_equal(fiala(alpha, 0.0, FZ_F, C_F, mu_s=0.0), 0.0)
    np.testing.assert_array_equal(fiala_slope(alpha, 0.0, FZ_F, C_F, mu_s=0.0), 0.0)


# -- friction-circle derating -----------------------------------------------------------------


@pytest.mark.parametrize("mu", SURFACES)
@pytest.mark.parametrize("share", (0.3, 0.6, -0.8))
def test_friction_circle_derates_the_peak(mu, share):
    fx = share * mu * FZ_F
    derated = math.sqrt((mu * FZ_F) ** 2 - fx**2)
    assert peak_force(mu, FZ_F, fx) == pytest.approx(derated, rel=1e-14)
    alpha_sl = float(saturation_slip(mu, FZ_F, C_F, fx))
    assert alpha_sl == pytest.approx(math.atan(3 * derated / C_F), rel=1e-14)
    assert fiala(alpha_sl, mu, FZ_F, C_F, fx=fx) == pytest.approx(-derated, rel=1e-12)
    beyond = np.linspace(alpha_sl, 1.0, 50)
    np.testing.assert_allclose(fiala(beyond, mu, FZ_F, C_F, fx=fx), -derated, rtol=1e-14)
    grid = np.linspace(-1.0, 1.0, 4001)
    assert np.max(np.abs(fiala(grid, mu, FZ_F, C_F, fx=fx))) <= derated * (1 + 1e-12)
    # The derated tire is the Fiala tire with mu fz replaced by the remaining capacity.
    np.testing.assert_allclose(
        fiala(grid, mu, FZ_F, C_F, fx=fx), fiala(grid, derated / FZ_F, FZ_F, C_F), rtol=1e-12
    )
    assert fiala_slope(0.0, mu, FZ_F, C_F, fx=fx) == pytest.approx(-C_F, rel=1e-15)


@pytest.mark.parametrize("share", (1.0, 1.5, -2.0))
def test_friction_circle_exhausted_gives_zero_lateral_force(share, no_warnings):
    mu = 0.25
    fx = share * mu * FZ_F
    alpha = np.linspace(-0.5, 0.5, 101)
    force = fiala(alpha, mu, FZ_F, C_F, fx=fx)
    slope = fiala_slope(alpha, mu, FZ_F, C_F, fx=fx)
    assert np.all(np.isfinite(force)) and np.all(np.isfinite(slope))
    np.testing.assert_array_equal(force, 0.0)
    np.testing.assert_array_equal(slope, 0.0)
    assert peak_force(mu, FZ_F, fx) == 0.0
    assert saturation_slip(mu, FZ_F, C_F, fx) == 0.0


# -- useful band --------------------------------------------------------------------------------


@pytest.mark.parametrize("fraction", (0.5, 0.9, 0.95))
@pytest.mark.parametrize("mu", SURFACES)
@pytest.mark.parametrize("share", (0.0, 0.5))
def test_useful_slip_reaches_the_fraction_of_the_peak(fraction, mu, share):
    fx = share * mu * FZ_F
    peak = peak_force(mu, FZ_F, fx)
    alpha_u = useful_slip(mu, FZ_F, C_F, fraction, fx=fx)
    assert 0.0 < alpha_u < saturation_slip(mu, FZ_F, C_F, fx)
    # Closed-form inverse of the cubic: exact up to round-off (1e-12 relative).
    assert fiala(alpha_u, mu, FZ_F, C_F, fx=fx) == pytest.approx(-fraction * peak, rel=1e-12)
    assert fiala(-alpha_u, mu, FZ_F, C_F, fx=fx) == pytest.approx(fraction * peak, rel=1e-12)


@pytest.mark.parametrize("fraction", (0.0, 1.0, -0.1, 1.5, float("nan")))
def test_useful_slip_rejects_fraction_outside_open_unit_interval(fraction):
    # NaN is named as not finite (cmpc.checks.check_real), a number outside as out of range.
    with pytest.raises(ValueError, match=r"useful_slip\.fraction must be (in \(0, 1\)|finite), got"):
        useful_slip(0.25, FZ_F, C_F, fraction)


# -- the prediction model's one-pass evaluation -------------------------------------------------


@pytest.mark.parametrize("fraction", (0.5, 0.95))
def test_one_pass_tangent_is_bit_identical_to_the_public_functions(fraction):
    """cmpc.mpc.ltv.linearize uses tire._tangent; it must give exactly what the public functions
    give (a consistency check, not physics: the closed loop must not change by a single bit)."""
    from cmpc.physics.tire import _tangent

    rng = np.random.default_rng(5)
    n = 4000
    mu = rng.choice(SURFACES, n)
    fz = rng.choice((FZ_F, 1868.0 * 9.81 * 1.19 / 2.63), n)
    c = rng.choice((C_F, C_R), n)
    # Slips inside and far beyond the band; drive forces from none to more than the capacity.
    alpha = rng.normal(0.0, 0.2, n)
    fx = rng.choice((0.0, 1.0), n) * rng.uniform(0.0, 1.2, n) * mu * fz
    band, alpha_c, force, slope = _tangent(alpha, mu, fz, c, fraction, fx)
    np.testing.assert_array_equal(band, useful_slip(mu, fz, c, fraction, fx=fx))
    np.testing.assert_array_equal(alpha_c, np.clip(alpha, -band, band))
    np.testing.assert_array_equal(force, fiala(alpha_c, mu, fz, c, fx=fx))
    np.testing.assert_array_equal(slope, fiala_slope(alpha_c, mu, fz, c, fx=fx))
    assert np.any(alpha_c != alpha) and np.any(band == 0.0)  # the cases above were all exercised
    band0, _, force0, slope0 = _tangent(alpha, mu, fz, c, fraction, 0.0)  # scalar fx: no derating
    np.testing.assert_array_equal(band0, useful_slip(mu, fz, c, fraction))
    np.testing.assert_array_equal(slope0, fiala_slope(np.clip(alpha, -band0, band0), mu, fz, c))
