"""Steady cornering of the MPC model on its physical branch, by bracketed 1-D solves.

A steady turn on a path of constant curvature ``kappa`` with the car on the line (``e = 0``) has
``d[uy, r, dpsi, e]/dt = 0``. Written out (``mpc_dynamics``, exact kinematics):

- ``de/dt = ux sin(dpsi) + uy cos(dpsi) = 0``  gives  ``dpsi = -atan(uy / ux)``;
- ``d dpsi/dt = r - kappa sdot = 0`` with that ``dpsi`` gives  ``r = kappa sqrt(ux^2 + uy^2)``;
- ``dr/dt = 0`` and ``duy/dt = 0`` give the axle forces  ``Fyf = m ux r b / L``,
  ``Fyr = m ux r a / L``.

Given the rear slip ``alpha_r`` the rear force fixes ``r`` and then ``uy = ux tan(alpha_r) + b r``
(eq. 3b), so the whole turn is one scalar equation in ``alpha_r``, ``r(alpha_r) = kappa |v|``. On
the tire's useful band the Fiala force is strictly monotone in slip, so that equation has at most
one root there; :func:`steady_cornering` finds it by bisection (Brent) between the band's ends and
the front slip likewise, then checks the result is the car's turn and not merely a root.

A Newton-type ``scipy.optimize.root`` of the four residuals from a nearby guess has no such
guarantee: with numpy 2.4 / scipy 1.17 it converged to ``uy = -6.4 m/s, delta = -0.59 rad``, a
state that satisfies the equations with both tires saturated far past the band.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import brentq

from cmpc.mpc.ltv import mpc_dynamics
from cmpc.physics.tire import fiala, useful_slip
from cmpc.physics.vehicle import VehicleParams, normal_loads

BAND_FRACTION = 0.95  # of the peak force: the edge of the band the MPC keeps its slips in
_XTOL = 1e-15  # [rad]


class NoSteadyTurn(ValueError):
    """The turn needs more lateral force than the tire's useful band gives."""


def _rear_branch(ux: float, mu: float, kappa: float, p: VehicleParams, fzr: float):
    """``(r(alpha_r), uy(alpha_r), h(alpha_r))`` with ``h = r - kappa |v|`` (zero at the turn)."""
    m, a, b, L = p.mass, p.a, p.b, p.wheelbase

    def yaw_rate(alpha_r: float) -> float:
        return float(fiala(alpha_r, mu, fzr, p.cr)) * L / (m * a * ux)

    def lateral_velocity(alpha_r: float) -> float:
        return ux * math.tan(alpha_r) + b * yaw_rate(alpha_r)

    def h(alpha_r: float) -> float:
        return yaw_rate(alpha_r) - kappa * math.hypot(ux, lateral_velocity(alpha_r))

    return yaw_rate, lateral_velocity, h


def rear_branch_residual(ux: float, mu: float, kappa: float, p: VehicleParams | None = None):
    """The scalar function of the rear slip whose root is the turn, and the band ``(lo, hi)``.

    Exposed so that a test can show it is strictly monotone over the band (one root at most).
    """
    p = p or VehicleParams()
    fzf, fzr = (float(v) for v in normal_loads(p))
    band_r = float(useful_slip(mu, fzr, p.cr, BAND_FRACTION))
    return _rear_branch(ux, mu, kappa, p, fzr)[2], (-band_r, band_r)


def steady_cornering(
    ux: float, mu: float, kappa: float, p: VehicleParams | None = None
) -> tuple[np.ndarray, float]:
    """Steady state ``(x = [uy, r, dpsi, 0], delta)`` of ``mpc_dynamics`` on the physical branch.

    Raises :class:`NoSteadyTurn` if the turn is not possible with both slips inside the band;
    ``AssertionError`` if the solution is not the physical one (it always should be).
    """
    p = p or VehicleParams()
    if not (ux > 0 and mu > 0 and math.isfinite(kappa)):
        raise ValueError(f"need ux > 0, mu > 0 and a finite kappa, got {ux}, {mu}, {kappa}")
    m, a, b, L = p.mass, p.a, p.b, p.wheelbase
    fzf, fzr = (float(v) for v in normal_loads(p))
    band_f = float(useful_slip(mu, fzf, p.cf, BAND_FRACTION))
    band_r = float(useful_slip(mu, fzr, p.cr, BAND_FRACTION))
    yaw_rate, lateral_velocity, h = _rear_branch(ux, mu, kappa, p, fzr)

    lo, hi = -band_r, band_r
    h_lo, h_hi = h(lo), h(hi)
    if kappa == 0.0:
        alpha_r = 0.0
    elif h_lo > 0.0 > h_hi:
        alpha_r = brentq(h, lo, hi, xtol=_XTOL, rtol=4 * np.finfo(float).eps)
    else:
        raise NoSteadyTurn(
            f"no steady turn at ux = {ux} m/s, mu = {mu}, kappa = {kappa} 1/m with the rear slip "
            f"inside +-{band_r:.4f} rad (h = {h_lo:.3g} .. {h_hi:.3g})"
        )
    r = yaw_rate(alpha_r)
    uy = lateral_velocity(alpha_r)

    fyf = m * ux * r * b / L
    front = lambda alpha: float(fiala(alpha, mu, fzf, p.cf)) - fyf  # noqa: E731
    if not front(-band_f) > 0.0 > front(band_f) and fyf != 0.0:
        raise NoSteadyTurn(
            f"the front axle cannot carry {fyf:.0f} N with its slip inside +-{band_f:.4f} rad"
        )
    alpha_f = brentq(front, -band_f, band_f, xtol=_XTOL, rtol=4 * np.finfo(float).eps) if fyf else 0.0
    delta = math.atan((uy + a * r) / ux) - alpha_f
    x = np.array([uy, r, -math.atan2(uy, ux), 0.0])

    assert_physical_turn(x, delta, ux, mu, kappa, p)
    return x, delta


def assert_physical_turn(
    x: np.ndarray, delta: float, ux: float, mu: float, kappa: float, p: VehicleParams
) -> None:
    """``(x, delta)`` is the car's steady turn: an equilibrium with slips inside the band, the
    steer inside its limit and turning the way the road does at ``r = kappa |v|``."""
    residual = mpc_dynamics(x, delta, ux, kappa, mu, p)
    # Rows are [m/s^2, rad/s^2, rad/s, m/s] of order ux |r| <= mu g; 1e-11 is ~1e4 roundoffs.
    assert np.all(np.abs(residual) <= 1e-11), f"not an equilibrium: {residual}"
    fzf, fzr = (float(v) for v in normal_loads(p))
    uy, r = float(x[0]), float(x[1])
    alpha_f = math.atan((uy + p.a * r) / ux) - delta
    alpha_r = math.atan((uy - p.b * r) / ux)
    assert abs(alpha_f) < float(useful_slip(mu, fzf, p.cf, BAND_FRACTION)), alpha_f
    assert abs(alpha_r) < float(useful_slip(mu, fzr, p.cr, BAND_FRACTION)), alpha_r
    assert abs(delta) < p.delta_max, delta
    assert math.isclose(r, kappa * math.hypot(ux, uy), rel_tol=1e-12, abs_tol=1e-15), r
    if kappa == 0.0:
        assert r == 0.0 and delta == 0.0 and uy == 0.0
    else:
        # Yaw and steer into the turn (a left turn, kappa > 0, has r > 0 and delta > 0).
        assert np.sign(r) == np.sign(kappa) == np.sign(delta), (r, delta, kappa)
