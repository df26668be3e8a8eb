"""Proof tests of cmpc.mpc.ltv: the LTV prediction model of SPEC §3.

- ``linearize`` against finite differences of the nonlinear ``mpc_dynamics`` (inside the tire
  band), and against the tangent model at the clipped slip (outside it);
- ``discretize`` against an independent ODE solver (exact ZOH/FOH for an LTI stage) and against
  one ``scipy.linalg.expm`` per stage of the SPEC §3 block matrices;
- ``Horizon`` validation and the paper's default horizon;
- the accuracy of one discrete LTV step against the nonlinear model on the reference scenario,
  with the figures measured (see ``test_one_step_linearization_accuracy``).
"""

import math

import numpy as np
import pytest
from reference_formulas import spec_fiala
import scipy.linalg
from scipy.integrate import solve_ivp
from steady_state import NoSteadyTurn, rear_branch_residual, steady_cornering

import cmpc.mpc.ltv
import cmpc.mpc.expm
from cmpc.mpc.expm import expm_batched, expm_batched_numpy
from cmpc.mpc.ltv import DiscreteModel, OperatingPoint, discretize, linearize, mpc_dynamics
from cmpc.config.controller import Hold, Horizon
from cmpc.physics.vehicle import SLIP_MIN_SPEED, VehicleParams, normal_loads, slip_angles

P = VehicleParams()
FZF, FZR = (float(v) for v in normal_loads(P))
# Reference scenario (SPEC §6): 5 m/s on snow through a 16.5 m left turn.
UX, MU_SNOW, KAPPA = 5.0, 0.25, 1.0 / 16.5


# -- helpers --------------------------------------------------------------------------------------




def spec_band(mu: float, fz: float, c: float, fraction: float = 0.95) -> float:
    """Slip where the Fiala force reaches ``fraction`` of its peak (1 - (1 - t/t_sl)^3)."""
    return math.atan(3.0 * mu * fz / c * (1.0 - (1.0 - fraction) ** (1.0 / 3.0)))


def make_op(x, delta, ux, kappa, mu, fx=0.0) -> OperatingPoint:
    x = np.atleast_2d(np.asarray(x, dtype=float))
    n = x.shape[0]
    full = lambda v: np.broadcast_to(np.asarray(v, dtype=float), (n,)).copy()  # noqa: E731
    return OperatingPoint(
        x=x, delta=full(delta), ux=full(ux), kappa=full(kappa), fx=full(fx), mu=full(mu)
    )


def fd_jacobians(fun, x, delta, h=1e-6):
    """Central-difference Jacobians of ``fun(x (N,4), delta (N,)) -> (N,4)``: (N,4,4), (N,4)."""
    n = x.shape[0]
    A = np.empty((n, 4, 4))
    for j in range(4):
        dx = np.zeros(4)
        dx[j] = h
        A[:, :, j] = (fun(x + dx, delta) - fun(x - dx, delta)) / (2 * h)
    B = (fun(x, delta + h) - fun(x, delta - h)) / (2 * h)
    return A, B


def assert_close_scaled(got, expected, rtol, atol):
    """Elementwise ``|got - expected| <= rtol |expected| + atol`` with a readable failure."""
    err = np.abs(got - expected) - rtol * np.abs(expected)
    assert np.all(err <= atol), f"worst excess {np.max(err):.3e} over atol {atol:.1e}"


X_SS, D_SS = steady_cornering(UX, MU_SNOW, KAPPA, P)


def slips(x, delta, ux=UX):
    return np.array(slip_angles(x[..., 0], x[..., 1], ux, delta, P))


# -- the steady turn the tests linearize about ----------------------------------------------------


def test_reference_steady_turn_is_the_physical_one():
    """The reference operating point is the car's steady snow turn, not just any root.

    Its slips are inside the band (computed here from the Fiala formula, independently of
    cmpc.tire), |delta| < delta_max, it yaws and steers left with r = kappa |v|, and the steer is
    the linear bicycle model's ``L kappa + K ay`` to within the tire's softening. Here
    ay = 62 % of mu g and ``L kappa = 0.159``, ``K ay = 0.0065`` rad; a tire softer than C by
    20 % on both axles raises the understeer term by 25 %, 1 % of delta: 3 % bounds it.
    Measured: delta / delta_lin - 1 = +0.92 %. The non-physical root once returned by
    ``scipy.optimize.root`` (delta = -0.59 rad) fails every one of these checks.
    """
    af, ar = slips(X_SS, D_SS)
    assert abs(af) < spec_band(MU_SNOW, FZF, P.cf) and abs(ar) < spec_band(MU_SNOW, FZR, P.cr)
    assert 0.0 < D_SS < P.delta_max
    uy, r, dpsi, e = X_SS
    v = math.hypot(UX, uy)
    assert r == pytest.approx(KAPPA * v, rel=1e-12) and e == 0.0
    assert dpsi == pytest.approx(-math.atan(uy / UX), rel=1e-12)
    assert np.max(np.abs(mpc_dynamics(X_SS, D_SS, UX, KAPPA, MU_SNOW, P))) < 1e-12
    ay = r * UX
    delta_lin = P.wheelbase * KAPPA + P.understeer_gradient * ay
    assert D_SS == pytest.approx(delta_lin, rel=0.03)
    assert D_SS > delta_lin  # the softer tire needs more steer, never less


@pytest.mark.parametrize(
    "ux, mu, kappa",
    [(UX, MU_SNOW, KAPPA), (UX, MU_SNOW, -KAPPA), (10.0, 0.9, -1 / 30), (15.0, 0.9, 1 / 200),
     (5.0, 0.1, 1 / 200), (8.0, MU_SNOW, 0.0)],
)
def test_steady_turn_equation_has_one_root_in_the_band(ux, mu, kappa):
    """The scalar equation the steady state solves is strictly monotone over the band: the
    bracketed root is the only steady turn with the rear slip inside it."""
    h, (lo, hi) = rear_branch_residual(ux, mu, kappa, P)
    grid = np.linspace(lo, hi, 2001)
    values = np.array([h(a) for a in grid])
    assert np.all(np.diff(values) < 0)
    x, delta = steady_cornering(ux, mu, kappa, P)  # asserts physicality itself
    # Mirror symmetry: the right turn is the left turn mirrored.
    xm, dm = steady_cornering(ux, mu, -kappa, P)
    np.testing.assert_allclose(xm, -x, rtol=1e-12, atol=1e-15)
    assert dm == pytest.approx(-delta, rel=1e-12, abs=1e-15)


def test_steady_turn_beyond_the_band_is_reported_not_solved():
    """A turn that needs more force than the band gives raises instead of returning a root
    with saturated tires (15 m/s on a 15 m radius on asphalt needs 1.5 g)."""
    with pytest.raises(NoSteadyTurn, match="no steady turn"):
        steady_cornering(15.0, 0.9, 1 / 15, P)


# -- linearize ------------------------------------------------------------------------------------


def _inside_band_cases():
    """Operating points across surfaces, speeds and path geometry, all slips inside the band."""
    rng = np.random.default_rng(7)
    rows = [
        # (x = [uy, r, dpsi, e], delta, ux, kappa, mu)
        (X_SS, D_SS, UX, KAPPA, MU_SNOW),  # reference: steady snow cornering
        (X_SS + [0.03, -0.02, 0.1, 1.5], D_SS + 0.004, UX, KAPPA, MU_SNOW),  # off the line
        ([0.1, -0.2, -0.05, -2.0], -0.06, 10.0, -1 / 30, 0.9),  # asphalt, right turn
        ([0.02, 0.01, 0.2, 2.5], 0.003, UX, 0.0, 0.10),  # polished ice, straight
        ([0.1, 0.15, -0.15, 0.8], 0.05, 8.0, 1 / 40, MU_SNOW),
    ]
    while len(rows) < 40:  # random states around the steady turn
        x = X_SS + rng.normal(0, 1, 4) * [0.05, 0.03, 0.1, 1.0]
        d = D_SS + rng.normal(0, 0.005)
        rows.append((x, d, UX, KAPPA, MU_SNOW))
    x = np.array([r[0] for r in rows], dtype=float)
    cols = [np.array([r[i] for r in rows], dtype=float) for i in range(1, 5)]
    delta, ux, kappa, mu = cols
    af, ar = slip_angles(x[:, 0], x[:, 1], ux, delta, P)
    band_f = np.array([spec_band(m, FZF, P.cf) for m in mu])
    band_r = np.array([spec_band(m, FZR, P.cr) for m in mu])
    keep = (np.abs(af) < 0.95 * band_f) & (np.abs(ar) < 0.95 * band_r)
    # Keep 1e-4 rad away from zero slip, where F'' jumps (spoils the central difference).
    keep &= (np.abs(af) > 1e-4) & (np.abs(ar) > 1e-4)
    assert keep[:5].all() and keep.sum() >= 15
    return x[keep], delta[keep], ux[keep], kappa[keep], mu[keep]


def test_linearize_jacobians_equal_finite_differences_inside_band():
    x, delta, ux, kappa, mu = _inside_band_cases()
    lin = linearize(make_op(x, delta, ux, kappa, mu), P)
    assert lin.A.shape == (len(x), 4, 4) and lin.B.shape == lin.c.shape == (len(x), 4)
    A_fd, B_fd = fd_jacobians(lambda xx, dd: mpc_dynamics(xx, dd, ux, kappa, mu, P), x, delta)
    # Central difference with h = 1e-6: truncation h^2 f'''/6 < 1e-9 (snow rear tire, stiffest
    # curvature), round-off 1e-16 |f| / h < 1e-9. atol 1e-7 is 1e-8 of the largest entries
    # (~14 1/s); a missing term (e.g. the kappa^2 sdot / (1 - kappa e) of d(dpsi')/de, 0.02 here)
    # is far above it.
    assert_close_scaled(lin.A, A_fd, rtol=1e-7, atol=1e-7)
    assert_close_scaled(lin.B, B_fd, rtol=1e-7, atol=1e-7)
    # The affine model is exact at the operating point (up to round-off).
    f_lin = np.einsum("nij,nj->ni", lin.A, x) + lin.B * delta[:, None] + lin.c
    assert_close_scaled(f_lin, mpc_dynamics(x, delta, ux, kappa, mu, P), rtol=1e-12, atol=1e-12)
    # Front-slip linearization alpha_f ~ alpha_f0 + ja_f . [uy, r] - delta (steering envelope).
    af, _ = slip_angles(x[:, 0], x[:, 1], ux, delta, P)
    np.testing.assert_allclose(
        lin.alpha_f0 + np.einsum("ni,ni->n", lin.ja_f, x[:, :2]) - delta, af, rtol=0, atol=1e-15
    )
    h = 1e-7
    for j in range(2):
        dx = np.zeros(4)
        dx[j] = h
        fd = (slip_angles(*(x + dx)[:, :2].T, ux, delta, P)[0]
              - slip_angles(*(x - dx)[:, :2].T, ux, delta, P)[0]) / (2 * h)
        np.testing.assert_allclose(lin.ja_f[:, j], fd, rtol=1e-7)
    np.testing.assert_allclose(lin.alpha_f_band, [spec_band(m, FZF, P.cf) for m in mu], rtol=1e-14)
    np.testing.assert_allclose(
        lin.alpha_r_peak, np.arctan(3 * mu * FZR / P.cr), rtol=1e-14
    )


def test_linearize_outside_band_is_the_tangent_at_the_clipped_slip():
    """Past the band the tire force is replaced by its tangent at the band edge.

    The slope there is nonzero, so steering keeps authority in the model (SPEC §3); the exact
    Jacobian of the nonlinear model (zero slope past saturation) would lose it.
    """
    mu = MU_SNOW
    # Stage 0: front saturated (alpha_f ~ -0.065 < -alpha_sl = -0.063), rear between band and
    # peak (-0.024). Stage 1: front between band and peak, rear saturated.
    x = np.array([[0.6, 0.5, 0.05, 0.5], [-0.2, 0.2, -0.1, -1.0]])
    delta = np.array([0.30, 0.055])
    ux, kappa = np.full(2, UX), np.full(2, KAPPA)
    af, ar = slip_angles(x[:, 0], x[:, 1], ux, delta, P)
    bf, br = spec_band(mu, FZF, P.cf), spec_band(mu, FZR, P.cr)
    assert np.all(np.abs(af) > bf) and np.all(np.abs(ar) > br)
    assert abs(af[0]) > math.atan(3 * mu * FZF / P.cf)
    assert abs(ar[1]) > math.atan(3 * mu * FZR / P.cr)
    lin = linearize(make_op(x, delta, ux, kappa, mu), P)

    def tangent_model(k):
        """Independent tangent model of stage k: Fy = Fy(a_c) + C_bar (alpha - a_c)."""
        tires = []
        for alpha0, band, fz, c in ((af[k], bf, FZF, P.cf), (ar[k], br, FZR, P.cr)):
            a_c = min(max(alpha0, -band), band)
            # C_bar: the SPEC formula differentiated by hand, dF/dt * dt/dalpha (inside band).
            t = math.tan(a_c)
            dfdt = -c + 2 * c**2 / (3 * mu * fz) * abs(t) - c**3 / (9 * mu**2 * fz**2) * t**2
            c_bar = dfdt * (1 + t**2)
            tires.append((a_c, spec_fiala(a_c, mu, fz, c), c_bar))

        def f(xx, dd):
            out = np.empty_like(xx)
            for i, (uy, r, dpsi, e) in enumerate(xx):
                alpha_f = math.atan((uy + P.a * r) / UX) - dd[i]
                alpha_r = math.atan((uy - P.b * r) / UX)
                fyf = tires[0][1] + tires[0][2] * (alpha_f - tires[0][0])
                fyr = tires[1][1] + tires[1][2] * (alpha_r - tires[1][0])
                sdot = (UX * math.cos(dpsi) - uy * math.sin(dpsi)) / (1 - KAPPA * e)
                out[i] = [
                    (fyf + fyr) / P.mass - r * UX,
                    (P.a * fyf - P.b * fyr) / P.yaw_inertia,
                    r - KAPPA * sdot,
                    UX * math.sin(dpsi) + uy * math.cos(dpsi),
                ]
            return out

        return f

    for k in range(2):
        f = tangent_model(k)
        A_fd, B_fd = fd_jacobians(f, x[k : k + 1], delta[k : k + 1])
        # FD of a smooth (tangent-tire) model with h = 1e-6: error ~1e-9; 1e-6 is generous.
        assert_close_scaled(lin.A[k], A_fd[0], rtol=1e-6, atol=1e-6)
        assert_close_scaled(lin.B[k], B_fd[0], rtol=1e-6, atol=1e-6)
        f_aff = lin.A[k] @ x[k] + lin.B[k] * delta[k] + lin.c[k]
        assert_close_scaled(f_aff, f(x[k : k + 1], delta[k : k + 1])[0], rtol=1e-11, atol=1e-11)
    # Steering authority: d(uy')/d(delta) = -C_bar_f / m > 0 (C_bar_f < 0) even with the front
    # saturated (here 8.7 m/s^2 per rad: C (1 - u)^2 / m at the 95 % band edge, u = 0.63)...
    assert lin.B[0, 0] > 1.0
    # ...where the exact nonlinear Jacobian has none (zero tire slope past saturation).
    _, B_true = fd_jacobians(lambda xx, dd: mpc_dynamics(xx, dd, ux[:1], kappa[:1], mu, P),
                             x[:1], delta[:1])
    assert abs(B_true[0, 0]) < 1e-6


def test_linearize_below_slip_floor_speed_matches_finite_differences():
    # Regression: linearize applied the standstill floor max(ux, SLIP_MIN_SPEED) to every ux,
    # so below 0.5 m/s the -r ux term and the kinematics used 0.5 m/s while mpc_dynamics (and
    # the plant) used the true speed. The floor belongs to the slip denominators only.
    ux = np.array([0.3, 0.1, 0.45])
    assert np.all(ux < SLIP_MIN_SPEED)
    x = np.array([[0.002, 0.003, 0.05, 0.4], [-0.001, 0.002, -0.1, 1.0], [0.003, -0.001, 0.0, -1]])
    delta = np.array([0.01, 0.002, -0.006])
    kappa = np.array([KAPPA, 0.0, -0.05])
    lin = linearize(make_op(x, delta, ux, kappa, MU_SNOW), P)
    A_fd, B_fd = fd_jacobians(lambda xx, dd: mpc_dynamics(xx, dd, ux, kappa, MU_SNOW, P), x, delta)
    # At these speeds the slip Jacobian is 1/0.5 per m/s and the tire terms reach C/(m 0.5) ~
    # 200 1/s: FD error scales with it, hence atol 1e-5 (still < 1e-7 relative).
    assert_close_scaled(lin.A, A_fd, rtol=1e-7, atol=1e-5)
    assert_close_scaled(lin.B, B_fd, rtol=1e-7, atol=1e-5)
    f_lin = np.einsum("nij,nj->ni", lin.A, x) + lin.B * delta[:, None] + lin.c
    assert_close_scaled(f_lin, mpc_dynamics(x, delta, ux, kappa, MU_SNOW, P), 1e-12, 1e-12)


def test_linearize_small_angle_option_is_the_jacobian_of_paper_2b_2c():
    x, delta, ux, kappa, mu = _inside_band_cases()

    def small_angle(xx, dd):
        """Paper (2b), (2c), (2e), (2f) with small-angle slips (uy + a r)/ux - delta."""
        uy, r, dpsi, e = xx.T
        fyf = np.array([spec_fiala(a, m, FZF, P.cf) for a, m in zip((uy + P.a * r) / ux - dd, mu)])
        fyr = np.array([spec_fiala(a, m, FZR, P.cr) for a, m in zip((uy - P.b * r) / ux, mu)])
        return np.column_stack(
            [(fyf + fyr) / P.mass - r * ux, (P.a * fyf - P.b * fyr) / P.yaw_inertia,
             r - kappa * ux, uy + ux * dpsi]
        )

    lin = linearize(make_op(x, delta, ux, kappa, mu), P, small_angle_kinematics=True)
    A_fd, B_fd = fd_jacobians(small_angle, x, delta)
    assert_close_scaled(lin.A, A_fd, rtol=1e-7, atol=1e-7)  # as in the exact-kinematics test
    assert_close_scaled(lin.B, B_fd, rtol=1e-7, atol=1e-7)
    f_lin = np.einsum("nij,nj->ni", lin.A, x) + lin.B * delta[:, None] + lin.c
    assert_close_scaled(f_lin, small_angle(x, delta), rtol=1e-11, atol=1e-11)


# -- discretize -----------------------------------------------------------------------------------


def _random_lti(rng, n):
    """Stages with oscillatory, stable and unstable modes, plus input and affine columns."""
    A = rng.normal(0, 3, (n, 4, 4))
    return A, rng.normal(0, 5, (n, 4)), rng.normal(0, 2, (n, 4))


def _vehicle_lti():
    x, delta, ux, kappa, mu = _inside_band_cases()
    lin = linearize(make_op(x[:3], delta[:3], ux[:3], kappa[:3], mu[:3]), P)
    return lin


@pytest.mark.parametrize("source", ["vehicle", "random"])
def test_zoh_and_foh_are_exact_for_a_linear_time_invariant_stage(source):
    rng = np.random.default_rng(11)
    lin = _vehicle_lti()
    if source == "random":
        A, B, c = _random_lti(rng, 3)
        lin = cmpc.mpc.ltv.LinearModel(A=A, B=B, c=c, alpha_f0=lin.alpha_f0, ja_f=lin.ja_f,
                                     alpha_f_band=lin.alpha_f_band, alpha_r_peak=lin.alpha_r_peak)
    # Stage 0 ZOH (20 ms), stage 1 FOH (300 ms, couples delta[1] and delta[2]), stage 2 FOH but
    # last: holds delta[2] (delta[3] is not a variable).
    horizon = Horizon((0.02, 0.3, 0.3), (Hold.ZOH, Hold.FOH, Hold.FOH))
    disc = discretize(lin, horizon)
    x0 = rng.normal(0, 1, (3, 4))
    d = np.array([0.03, -0.02, 0.05])
    inputs = [lambda t: d[0], lambda t: d[1] + (d[2] - d[1]) * t / 0.3, lambda t: d[2]]
    for k in range(3):
        dt = horizon.dts[k]
        sol = solve_ivp(
            lambda t, y: lin.A[k] @ y + lin.B[k] * inputs[k](t) + lin.c[k],
            (0.0, dt), x0[k], method="DOP853", rtol=1e-11, atol=1e-13,
        )
        d_next = d[k + 1] if k + 1 < 3 else 0.0
        x1 = disc.Phi[k] @ x0[k] + disc.Bu[k] * d[k] + disc.Bn[k] * d_next + disc.cd[k]
        # The discretization is exact; solve_ivp at rtol 1e-11 is good to ~1e-10 relative.
        scale = np.max(np.abs(sol.y[:, -1])) + 1.0
        np.testing.assert_allclose(x1, sol.y[:, -1], rtol=0, atol=1e-9 * scale)
    assert np.all(disc.Bn[[0, 2]] == 0.0) and np.any(disc.Bn[1] != 0.0)


def test_batched_discretize_equals_per_stage_expm_of_the_spec_blocks():
    rng = np.random.default_rng(12)
    horizon = Horizon.two_rate()
    n = horizon.n
    # A realistic horizon: stages along the steady turn, with perturbations.
    x = X_SS + rng.normal(0, 1, (n, 4)) * [0.02, 0.02, 0.05, 0.5]
    lin = linearize(make_op(x, D_SS + rng.normal(0, 0.003, n), UX, KAPPA, MU_SNOW), P)
    disc = discretize(lin, horizon)
    assert isinstance(disc, DiscreteModel)
    assert disc.Phi.shape == (n, 4, 4) and disc.Bu.shape == disc.Bn.shape == disc.cd.shape == (n, 4)
    foh = horizon.foh_mask
    for k in range(n):
        A, B, c, dt = lin.A[k], lin.B[k][:, None], lin.c[k][:, None], horizon.dts[k]
        # SPEC §3 blocks, one expm each.
        zoh = scipy.linalg.expm(np.block([[A, B], [np.zeros((1, 5))]]) * dt)
        M = np.zeros((6, 6))
        M[:4, :4], M[:4, 4:5], M[4, 5] = A, B, 1.0 / dt
        fo = scipy.linalg.expm(M * dt)
        aff = scipy.linalg.expm(np.block([[A, c], [np.zeros((1, 5))]]) * dt)
        phi, g1, g2, cd = zoh[:4, :4], zoh[:4, 4], fo[:4, 5], aff[:4, 4]
        np.testing.assert_allclose(fo[:4, :4], phi, rtol=0, atol=1e-13)
        bu, bn = (g1 - g2, g2) if foh[k] else (g1, np.zeros(4))
        # Same exponentials computed from different block sizes: round-off (1e-12 of the
        # entries' scale, which is <= ~3 for Bu over 300 ms).
        for got, ref in ((disc.Phi[k], phi), (disc.Bu[k], bu), (disc.Bn[k], bn), (disc.cd[k], cd)):
            atol = 1e-12 * max(1.0, np.max(np.abs(ref)))
            np.testing.assert_allclose(got, ref, rtol=1e-12, atol=atol)


@pytest.mark.parametrize("kernel", [False, True])
def test_discretize_is_one_batched_expm(monkeypatch, kernel):
    """Every stage in one call: one batched expm in numpy, or one call of the C kernel."""
    import cmpc.mpc.ckernels as ck

    if kernel and ck.discretize is None:
        pytest.skip("the C extension cmpc.mpc._step is not built")
    calls = []
    real = cmpc.mpc.ltv.expm_batched if not kernel else ck.discretize

    def spy(*args):
        calls.append(np.shape(args[0]))
        return real(*args)

    monkeypatch.setattr(cmpc.mpc.ltv, "expm_batched", spy)
    monkeypatch.setattr(ck, "discretize", spy if kernel else None)
    lin = linearize(make_op(np.tile(X_SS, (100, 1)), D_SS, UX, KAPPA, MU_SNOW), P)
    discretize(lin, Horizon.two_rate())  # two trajectories of 50 stages
    assert len(calls) == 1 and calls[0][0] == 100  # SPEC §3: vectorized, not 50 calls


def test_discretize_stacked_trajectories_equal_separate_ones():
    rng = np.random.default_rng(13)
    horizon = Horizon((0.02, 0.02, 0.3, 0.3), ("zoh", "zoh", "foh", "foh"))
    x = X_SS + rng.normal(0, 1, (8, 4)) * [0.02, 0.02, 0.05, 0.5]
    mu = np.repeat([MU_SNOW, 0.10], 4)  # nominal on snow, contingency on ice
    lin = linearize(make_op(x, D_SS, UX, KAPPA, mu), P)
    both = discretize(lin, horizon)
    for j in range(2):
        part = slice(4 * j, 4 * j + 4)
        lin_j = linearize(make_op(x[part], D_SS, UX, KAPPA, mu[part]), P)
        one = discretize(lin_j, horizon)
        for name in ("Phi", "Bu", "Bn", "cd"):
            np.testing.assert_allclose(getattr(both, name)[part], getattr(one, name),
                                       rtol=1e-12, atol=1e-14)
        assert np.all(both.Bn[part][[0, 1, 3]] == 0.0)  # the last FOH stage of each is ZOH


# The C path (where the extension is built) and numpy's, both checked against scipy.
EXPM_IMPLS = [pytest.param(expm_batched, id="default"), pytest.param(expm_batched_numpy, id="numpy")]


@pytest.mark.parametrize("expm_batched", EXPM_IMPLS)
def test_expm_batched_equals_scipy_per_matrix_over_mixed_norms(expm_batched):
    """One stack with 1-norms from 1e-6 to 1e3: each matrix is scaled and squared by its own
    count (Taylor-18 threshold 1.09), so the stack mixes unscaled and many-times-squared ones."""
    rng = np.random.default_rng(21)
    n = 60
    scale = np.logspace(-6, 2, n)
    rng.shuffle(scale)  # no ordering by norm to rely on
    M = rng.normal(0.0, 1.0, (n, 7, 7)) * scale[:, None, None]
    M[::7, 4:, :] = 0.0  # some with the structure of the discretization blocks
    E = expm_batched(M)
    for k in range(n):
        ref = scipy.linalg.expm(M[k])
        # exp of a random matrix of norm 1e3 is ill-conditioned (entries up to e^300 and
        # cancellation); relative to the largest entry the agreement is ~1e-13 below norm 5.
        norm = np.abs(M[k]).sum(axis=0).max()
        rtol = 1e-13 if norm < 5.0 else 1e-11
        np.testing.assert_allclose(E[k], ref, rtol=0, atol=rtol * np.abs(ref).max())
    # A stack of one behaves as the same matrix in any stack (no cross-talk between matrices).
    np.testing.assert_array_equal(expm_batched(M[5:6])[0], E[5])


@pytest.mark.parametrize("expm_batched", EXPM_IMPLS)
def test_expm_batched_special_inputs(expm_batched):
    assert expm_batched(np.zeros((0, 7, 7))).shape == (0, 7, 7)
    np.testing.assert_array_equal(expm_batched(np.zeros((3, 4, 4))), np.broadcast_to(np.eye(4), (3, 4, 4)))
    nil = np.zeros((1, 3, 3))
    nil[0, 0, 1], nil[0, 1, 2] = 2.0, 3.0  # nilpotent: exp = I + N + N^2/2, exactly
    np.testing.assert_allclose(expm_batched(nil)[0], np.eye(3) + nil[0] + nil[0] @ nil[0] / 2, atol=1e-15)
    with pytest.raises(ValueError, match="NaN or inf"):
        expm_batched(np.full((2, 3, 3), np.nan))
    with pytest.raises(ValueError, match="stack of square matrices"):
        expm_batched(np.zeros((2, 3, 4)))
    big = np.zeros((2, 3, 3))
    big[1, 0, 0] = big[1, 1, 0] = 1e308  # finite entries, a column sum that overflows
    with pytest.raises(ValueError, match="norm overflows"):
        expm_batched(big)
    # non-contiguous input (a strided view)
    M = np.random.default_rng(3).normal(size=(6, 5, 5))[::2]
    np.testing.assert_allclose(expm_batched(M), expm_batched_numpy(M.copy()), rtol=0, atol=1e-13)


@pytest.mark.skipif(cmpc.mpc.expm._c_expm is None, reason="the C extension cmpc.mpc._expm is not built")
def test_expm_c_path_agrees_with_numpy_on_discretization_blocks():
    """The two implementations of one algorithm on the discretization's own 7 x 7 matrices of
    the reference horizon (norms from ~0.02 to ~10), and on other sizes."""
    lin = linearize(make_op(np.tile(X_SS, (50, 1)), D_SS, UX, KAPPA, MU_SNOW), P)
    captured = []
    real = cmpc.mpc.ltv.expm_batched
    try:
        cmpc.mpc.ltv.expm_batched = lambda M: captured.append(M.copy()) or real(M)
        cmpc.mpc.ltv._discretize_numpy(lin, Horizon.two_rate())  # the path that builds M in numpy
    finally:
        cmpc.mpc.ltv.expm_batched = real
    (M,) = captured
    E_c, E_np = expm_batched(M), expm_batched_numpy(M)
    np.testing.assert_allclose(E_c, E_np, rtol=0, atol=1e-14 * np.abs(E_np).max())
    rng = np.random.default_rng(5)
    for m in (1, 2, 4, 9, 16):
        A = rng.normal(size=(4, m, m))
        np.testing.assert_allclose(expm_batched(A), expm_batched_numpy(A), rtol=0, atol=1e-12)
    A = rng.normal(size=(2, 17, 17))  # beyond the C code's size: numpy's path
    np.testing.assert_allclose(expm_batched(A), np.stack([scipy.linalg.expm(a) for a in A]), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("n", [3, 0, 49, 51])
def test_discretize_rejects_stage_count_mismatch(n):
    lin = linearize(make_op(np.tile(X_SS, (max(n, 1), 1)), D_SS, UX, KAPPA, MU_SNOW), P)
    if n == 0:
        lin = cmpc.mpc.ltv.LinearModel(*(np.asarray(v)[:0] for v in vars(lin).values()))
    with pytest.raises(ValueError, match=f"model has {n} stages"):
        discretize(lin, Horizon.two_rate())


# -- Horizon --------------------------------------------------------------------------------------


def test_two_rate_defaults_are_the_papers_horizon():
    h = Horizon.two_rate()
    assert h.n == 50
    assert h.dts == (0.02,) * 10 + (0.3,) * 40
    assert h.holds == (Hold.ZOH,) * 10 + (Hold.FOH,) * 40
    assert h.length == pytest.approx(12.2, abs=1e-12)
    assert h.node_times.shape == (51,) and h.node_times[-1] == pytest.approx(12.2, abs=1e-12)
    mask = h.foh_mask
    assert mask.shape == (50,) and not mask[:10].any() and mask[10:49].all()
    assert not mask[-1]  # the last stage holds delta[N-1]
    custom = Horizon.two_rate(n_short=5, dt_short=0.05, n_long=10, dt_long=0.2, long_hold=Hold.ZOH)
    assert custom.n == 15 and custom.length == pytest.approx(2.25) and not custom.foh_mask.any()


@pytest.mark.parametrize(
    "dts, holds, match",
    [
        ((), (), "Horizon.dts must have at least one stage"),
        ((0.1, 0.1), (Hold.ZOH,), r"Horizon.holds must have one entry per stage \(2\), got 1"),
        ((0.1, 0.0), ("zoh", "zoh"), r"Horizon.dts must all be finite and > 0, got 0.0"),
        ((-0.1,), ("zoh",), r"Horizon.dts must all be finite and > 0, got -0.1"),
        ((float("nan"),), ("zoh",), r"Horizon.dts must all be finite and > 0, got nan"),
        ((float("inf"),), ("foh",), r"Horizon.dts must all be finite and > 0, got inf"),
        # Regressions: strings and bools used to fail with float()'s message or pass as 1.0.
        (("0.1",), ("zoh",), r"Horizon.dts must be numbers, got '0.1'"),
        ((True,), ("zoh",), r"Horizon.dts must be numbers, got True"),
        ((0.1,), ("linear",), r"Horizon.holds must be Hold members .*got 'linear'"),
    ],
)
def test_horizon_validation(dts, holds, match):
    with pytest.raises(ValueError, match=match):
        Horizon(dts, holds)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        (dict(n_short=-1), r"Horizon.n_short must be an integer >= 0, got -1"),
        (dict(n_long=2.5), r"Horizon.n_long must be an integer >= 0, got 2.5"),
        (dict(n_short=True), r"Horizon.n_short must be an integer >= 0, got True"),  # regression
        (dict(n_short=0, n_long=0), r"Horizon needs n_short \+ n_long >= 1, got 0 stages"),
        (dict(dt_long=0.0), r"Horizon.dts must all be finite and > 0, got 0.0"),
        (dict(long_hold="cubic"), "'cubic' is not a valid Hold"),
    ],
)
def test_two_rate_validation(kwargs, match):
    with pytest.raises(ValueError, match=match):
        Horizon.two_rate(**kwargs)


def test_horizon_accepts_numpy_and_strings_for_holds():
    h = Horizon(np.array([0.02, 0.3]), ["zoh", Hold.FOH])
    assert h.dts == (0.02, 0.3) and h.holds == (Hold.ZOH, Hold.FOH)
    assert all(type(d) is float for d in h.dts)


# -- one-step accuracy of the LTV model against the nonlinear model ------------------------------
#
# Operating point: steady cornering of the reference scenario (5 m/s, snow mu = 0.25, 16.5 m
# left turn, e = 0): uy = 0.395 m/s, r = 0.304 rad/s, dpsi = -0.079 rad, delta = 0.167 rad;
# slips alpha_f = -0.0173, alpha_r = -0.0086 rad, both at 44 % of the tire band (0.0396, 0.0196
# rad; the snow rear tire saturates at 0.031 rad). Perturbations are sized by the slip offset
# sigma they give at the start of the step, with dpsi, e offsets of 2 sigma rad, 20 sigma m.
#
# Measured (norm of the error / norm of the state change over the step, 2-norm of
# [uy, r, dpsi, e] in SI units; three perturbation directions: more slip, less slip, mixed with
# steer; max over them):
#
#   (A) linearized at the steady point, started off it by sigma:
#       sigma [rad]        0.01       0.005      0.0025
#       ZOH 20 ms          32 %       14 %       7.3 %     (abs. error 3.8e-3, 9.4e-4, 2.3e-4)
#       FOH 300 ms         1.06 %     0.54 %     0.27 %    (abs. error 4.5e-4, 1.1e-4, 2.8e-5)
#     The error drops by 3.8-4.3 when sigma halves: first-order model, quadratic error.
#     Relative to the change it is ~30 sigma for ZOH: in 20 ms the state barely moves, so the
#     ratio is that of the second-order to the first-order tire term, 0.5 F''/F' sigma =
#     sigma / (t_sl (1 - u)) with u = tan(alpha)/t_sl = 0.28: 44 1/rad for the snow rear tire
#     (t_sl = 0.031), 22 1/rad for the front (t_sl = 0.063). Over 300 ms the lateral modes
#     (-15 and -23 1/s) settle near the linearization point, where the model is exact: ~1.1 sigma.
#   (B) linearized at a non-equilibrium point (sigma = 0.01 off the steady turn), started there
#       (input held for ZOH; ramp +5 mrad for FOH):
#       ZOH 20 ms  0.7-1.1 %;   FOH 300 ms  14-47 % (the state leaves the operating point).
#   (C) as (B) but linearized at the END of the step (the nonlinear end state and input, what
#       the controller does, SPEC §3): ZOH 0.9-2.0 %;  FOH 300 ms  0.45-0.96 %.
#
# The tolerances below are these figures with a margin of ~25-50 %.

SIGMAS = (0.01, 0.005, 0.0025)
DIRECTIONS = {  # (front slip, rear slip, steer) offsets per unit sigma
    "more slip": (-1.0, -1.0, 0.0),
    "less slip": (1.0, 1.0, 0.0),
    "mixed with steer": (-1.0, 1.0, 0.5),
}
SLIP_MAP = np.array([[1.0, P.a], [1.0, -P.b]]) / UX  # d[alpha_f + delta, alpha_r]/d[uy, r]


def _perturbation(sigma):
    """State and steer offsets (3, 4), (3,) giving slip offsets of size sigma at the start."""
    dx, dd = [], []
    for daf, dar, ddel in DIRECTIONS.values():
        uy, r = np.linalg.solve(SLIP_MAP, [sigma * (daf + ddel), sigma * dar])
        dx.append([uy, r, 2 * sigma, 20 * sigma])
        dd.append(sigma * ddel)
    return np.array(dx), np.array(dd)


def _nonlinear_step(x0, d0, d1, dt, h=2e-3):
    """Fine RK4 of mpc_dynamics (constant kappa) with delta ramping d0 -> d1 over dt."""
    steps = round(dt / h)
    h = dt / steps
    f = lambda x, t: mpc_dynamics(x, d0 + (d1 - d0) * t / dt, UX, KAPPA, MU_SNOW, P)  # noqa: E731
    x = x0.copy()
    for i in range(steps):
        t = i * h
        k1 = f(x, t)
        k2 = f(x + 0.5 * h * k1, t + 0.5 * h)
        k3 = f(x + 0.5 * h * k2, t + 0.5 * h)
        k4 = f(x + h * k3, t + h)
        x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return x


def _ltv_step(x_op, d_op, x0, d0, d1, hold, dt):
    """One discrete LTV step linearized at (x_op, d_op) per case; FOH couples d0 and d1."""
    n = x0.shape[0]
    # Each case is stage 0 of its own two-stage horizon, so a FOH stage is not the last one.
    x_ops = np.repeat(x_op, 2, axis=0)
    lin = linearize(make_op(x_ops, np.repeat(d_op, 2), UX, KAPPA, MU_SNOW), P)
    disc = discretize(lin, Horizon((dt,) * 2 * n, (hold,) * 2 * n))
    i = np.arange(0, 2 * n, 2)
    d_next = d1 if hold is Hold.FOH else np.zeros(n)
    return (np.einsum("nij,nj->ni", disc.Phi[i], x0) + disc.Bu[i] * d0[:, None]
            + disc.Bn[i] * d_next[:, None] + disc.cd[i])


def _one_step_errors(x_op, d_op, x0, d0, d1, hold, dt):
    d1 = d1 if hold is Hold.FOH else d0
    x_nl = _nonlinear_step(x0, d0, d1, dt)
    x_lin = _ltv_step(x_op, d_op, x0, d0, d1, hold, dt)
    err = np.linalg.norm(x_lin - x_nl, axis=1)
    return err, err / np.linalg.norm(x_nl - x0, axis=1), x_nl


STEPS = [(Hold.ZOH, 0.02), (Hold.FOH, 0.3)]


def test_nonlinear_reference_integration_is_converged():
    # The fine RK4 (2 ms; fastest mode -23 1/s, so lambda h = 0.05) must be far more accurate
    # than the errors it measures (>= 2e-5). Measured: 4e-12 against a 1 ms integration.
    dx, dd = _perturbation(0.0025)
    x0, d0 = X_SS + dx, D_SS + dd
    fine = _nonlinear_step(x0, d0, D_SS - dd, 0.3)
    finer = _nonlinear_step(x0, d0, D_SS - dd, 0.3, h=1e-3)
    assert np.max(np.abs(fine - finer)) < 1e-10


@pytest.mark.parametrize("hold, dt", STEPS, ids=["zoh20ms", "foh300ms"])
def test_one_step_linearization_accuracy(hold, dt):
    x_ss = np.tile(X_SS, (3, 1))
    d_ss = np.full(3, D_SS)
    print(f"\n{hold.name} {dt * 1e3:.0f} ms: relative one-step error (per direction)")
    # (A) linearized at the steady turn, started sigma off it.
    bound_a = {Hold.ZOH: 40.0, Hold.FOH: 1.5}[hold]  # rel <= bound * sigma (measured 28-32, 1.1)
    for sigma in SIGMAS:
        dx, dd = _perturbation(sigma)
        x0 = X_SS + dx
        s = slips(x0, D_SS + dd)
        bands = [spec_band(MU_SNOW, FZF, P.cf), spec_band(MU_SNOW, FZR, P.cr)]
        assert np.all(np.abs(s) < np.array(bands)[:, None])  # start inside the band
        err, rel, _ = _one_step_errors(x_ss, d_ss, x0, D_SS + dd, D_SS - dd, hold, dt)
        print(f"  (A) sigma={sigma:<7} rel={np.array2string(rel, precision=4)} abs={err.max():.2e}")
        assert np.all(rel <= bound_a * sigma)
    # (B) linearized at a non-equilibrium point and started there; (C) linearized at the end.
    dx, dd = _perturbation(0.01)
    x_op, d_op = X_SS + dx, D_SS + dd
    err_b, rel_b, x_end = _one_step_errors(x_op, d_op, x_op, d_op, d_op + 0.005, hold, dt)
    d_end = d_op + 0.005 if hold is Hold.FOH else d_op
    err_c, rel_c, _ = _one_step_errors(x_end, d_end, x_op, d_op, d_op + 0.005, hold, dt)
    print(f"  (B) at start  rel={np.array2string(rel_b, precision=4)}")
    print(f"  (C) at end    rel={np.array2string(rel_c, precision=4)}")
    if hold is Hold.ZOH:
        assert np.all(rel_b <= 0.015) and np.all(rel_c <= 0.03)  # measured <= 1.1 %, 2.0 %
    else:
        # Over 300 ms the start-of-stage point is a poor choice (measured 14-47 %), the end of the
        # stage a good one (<= 0.96 %): the reason the controller linearizes at the end.
        assert np.all(rel_c <= 0.015)
        assert np.max(rel_b) > 0.1 and np.all(rel_c < 0.2 * rel_b)


@pytest.mark.parametrize("hold, dt", STEPS, ids=["zoh20ms", "foh300ms"])
def test_one_step_error_is_quadratic_in_the_perturbation(hold, dt):
    """First-order model: halving the offset from the operating point divides the error by ~4."""
    x_ss = np.tile(X_SS, (3, 1))
    d_ss = np.full(3, D_SS)
    errs = []
    for sigma in SIGMAS:
        dx, dd = _perturbation(sigma)
        errs.append(_one_step_errors(x_ss, d_ss, X_SS + dx, D_SS + dd, D_SS - dd, hold, dt)[0])
    for coarse, fine in zip(errs[:-1], errs[1:]):
        ratio = coarse / fine
        # Measured 3.8-4.3: 4 up to the cubic terms (and F'' jumping where a slip crosses zero).
        assert np.all((ratio > 3.0) & (ratio < 5.0)), ratio
