"""Fiala brush tire model (lateral force from slip angle).

Form used by the Stanford Dynamic Design Lab (Pacejka 2012, ch. 3; Hindiyeh & Gerdes for the
separate sliding friction), with ``t = tan(alpha)``::

    alpha_sl = atan(3 mu fz / C)
    |alpha| <  alpha_sl:  Fy = -C t + C^2/(3 mu fz) (2 - mu_s/mu) |t| t
                                - C^3/(9 mu^2 fz^2) (1 - 2 mu_s/(3 mu)) t^3
    |alpha| >= alpha_sl:  Fy = -mu_s fz sign(alpha)

With ``mu_s = mu`` (the default) this is the single-friction form of docs/design.md ("Physics"): odd in alpha, slope
``-C`` at zero, peak ``mu fz`` reached with zero slope at ``alpha_sl``.

Friction-circle derating: an axle that also carries a longitudinal force ``fx`` has
``Fy_max = sqrt((mu fz)^2 - fx^2)`` left for lateral force; the model then uses the effective
friction product ``mu fz -> Fy_max`` (and ``mu_s fz`` scaled by the same factor).

All functions broadcast over their array arguments and never divide by zero: a derated axle with
no lateral capacity left gives zero force and zero slope.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_real

__all__ = ["fiala", "fiala_slope", "saturation_slip", "useful_slip", "peak_force"]

# Smallest lateral capacity [N] treated as nonzero; below it the tire carries no lateral force.
_MIN_CAPACITY = 1e-9


def _capacity(mu: ArrayLike, fz: ArrayLike, mu_s: ArrayLike | None, fx: ArrayLike):
    """Effective peak and sliding lateral capacity [N] after friction-circle derating."""
    mu = np.asarray(mu, dtype=float)
    fz = np.asarray(fz, dtype=float)
    peak = mu * fz
    fx = np.asarray(fx, dtype=float)
    derated = np.sqrt(np.maximum(peak**2 - fx**2, 0.0))
    factor = np.where(peak > 0, derated / np.where(peak > 0, peak, 1.0), 0.0)
    if mu_s is None:
        slide_ratio = np.ones_like(peak)
    else:
        # A tire with mu = 0 has no capacity (force 0 regardless); keep its ratio finite instead
        # of evaluating 0/0, which warned and produced NaN intermediates.
        mu_s = np.asarray(mu_s, dtype=float)
        nonzero = mu != 0
        slide_ratio = np.where(nonzero, mu_s / np.where(nonzero, mu, 1.0), 1.0)
    return derated, slide_ratio, factor


def peak_force(mu: ArrayLike, fz: ArrayLike, fx: ArrayLike = 0.0) -> np.ndarray:
    """Largest lateral force magnitude [N] the tire can produce (``sqrt((mu fz)^2 - fx^2)``).

    Parameters
    ----------
    mu : array_like
        Peak friction coefficient [-].
    fz : array_like
        Normal load [N].
    fx : array_like, optional
        Longitudinal force on the same tire [N] (friction-circle derating); clipped to the circle.
    """
    return _capacity(mu, fz, None, fx)[0]


def saturation_slip(
    mu: ArrayLike, fz: ArrayLike, c_alpha: ArrayLike, fx: ArrayLike = 0.0
) -> np.ndarray:
    """Slip angle [rad] at which the Fiala force saturates: ``atan(3 Fy_max / C)``.

    Parameters
    ----------
    mu, fz, c_alpha : array_like
        Peak friction [-], normal load [N], cornering stiffness [N/rad].
    fx : array_like, optional
        Longitudinal force [N] that derates ``Fy_max`` (see :func:`peak_force`).
    """
    cap = peak_force(mu, fz, fx)
    return np.arctan(3.0 * cap / np.asarray(c_alpha, dtype=float))


def useful_slip(
    mu: ArrayLike, fz: ArrayLike, c_alpha: ArrayLike, fraction: float = 0.95, fx: ArrayLike = 0.0
) -> np.ndarray:
    """Slip angle [rad] where the single-friction Fiala force reaches ``fraction`` of its peak.

    Below saturation ``|Fy| / Fy_max = 1 - (1 - t/t_sl)^3`` with ``t_sl = 3 Fy_max / C``, so the
    slip is ``atan(t_sl (1 - (1 - fraction)^(1/3)))``. The MPC keeps its operating slip inside this
    band, where the tire still has a useful slope (docs/design.md, "Prediction model").

    Parameters
    ----------
    mu, fz, c_alpha : array_like
        Peak friction [-], normal load [N], cornering stiffness [N/rad].
    fraction : float
        Share of the peak force, in (0, 1).
    fx : array_like, optional
        Longitudinal force [N] that derates ``Fy_max`` (see :func:`peak_force`).
    """
    check_real("useful_slip", "fraction", fraction, gt=0, lt=1)
    cap = peak_force(mu, fz, fx)
    return _band(3.0 * cap / np.asarray(c_alpha, dtype=float), fraction)


def _band(t_sl: np.ndarray, fraction: float) -> np.ndarray:
    """Slip where the force reaches ``fraction`` of its peak, from ``t_sl = tan(saturation slip)``."""
    return np.arctan(t_sl * (1.0 - (1.0 - fraction) ** (1.0 / 3.0)))


# The brush model's polynomial below saturation, in t = tan(alpha), and its t-derivative; k2 and
# k3 carry the sliding/peak friction ratio (1 and 1/3 for a single friction). One expression for
# fiala, fiala_slope and the linearization's _tangent, so that they agree to the bit.
# t * t * t, not t**3: numpy's vectorized power is not exactly odd (1-ulp differences between
# t and -t), and the plant's left/right mirror symmetry should hold exactly.
def _brush_force(t, c, safe, k2, k3):
    return -c * t + c**2 / (3.0 * safe) * k2 * np.abs(t) * t - c**3 / (9.0 * safe**2) * k3 * (t * t * t)


def _brush_dfdt(t, c, safe, k2, k3):
    return -c + 2.0 * c**2 / (3.0 * safe) * k2 * np.abs(t) - c**3 / (3.0 * safe**2) * k3 * (t * t)


def fiala(
    alpha: ArrayLike,
    mu: ArrayLike,
    fz: ArrayLike,
    c_alpha: ArrayLike,
    *,
    mu_s: ArrayLike | None = None,
    fx: ArrayLike = 0.0,
) -> np.ndarray:
    """Lateral tire force [N] of the Fiala brush model.

    Parameters
    ----------
    alpha : array_like
        Slip angle [rad]; positive slip gives negative force.
    mu : array_like
        Peak friction coefficient [-].
    fz : array_like
        Normal load [N].
    c_alpha : array_like
        Cornering stiffness [N/rad] (positive).
    mu_s : array_like, optional
        Sliding friction coefficient [-]; defaults to ``mu``.
    fx : array_like, optional
        Longitudinal force on the same tire or axle [N], for friction-circle derating.

    Returns
    -------
    ndarray
        Lateral force [N], broadcast shape of the inputs.
    """
    alpha = np.asarray(alpha, dtype=float)
    c = np.asarray(c_alpha, dtype=float)
    cap, ratio, _ = _capacity(mu, fz, mu_s, fx)
    safe = np.maximum(cap, _MIN_CAPACITY)
    t = np.tan(np.clip(alpha, -1.5, 1.5))
    alpha_sl = np.arctan(3.0 * cap / c)
    k2 = 2.0 - ratio
    k3 = 1.0 - 2.0 * ratio / 3.0
    linear = _brush_force(t, c, safe, k2, k3)
    sliding = -ratio * cap * np.sign(alpha)
    force = np.where(np.abs(alpha) < alpha_sl, linear, sliding)
    return np.where(cap > _MIN_CAPACITY, force, 0.0)


def fiala_slope(
    alpha: ArrayLike,
    mu: ArrayLike,
    fz: ArrayLike,
    c_alpha: ArrayLike,
    *,
    mu_s: ArrayLike | None = None,
    fx: ArrayLike = 0.0,
) -> np.ndarray:
    """Slope ``dFy/dalpha`` [N/rad] of :func:`fiala`; ``-C`` at zero slip, zero past saturation.

    Parameters
    ----------
    alpha, mu, fz, c_alpha, mu_s, fx
        As in :func:`fiala`.
    """
    alpha = np.asarray(alpha, dtype=float)
    c = np.asarray(c_alpha, dtype=float)
    cap, ratio, _ = _capacity(mu, fz, mu_s, fx)
    safe = np.maximum(cap, _MIN_CAPACITY)
    t = np.tan(np.clip(alpha, -1.5, 1.5))
    alpha_sl = np.arctan(3.0 * cap / c)
    k2 = 2.0 - ratio
    k3 = 1.0 - 2.0 * ratio / 3.0
    dfdt = _brush_dfdt(t, c, safe, k2, k3)
    slope = dfdt * (1.0 + t * t)
    slope = np.where(np.abs(alpha) < alpha_sl, slope, 0.0)
    return np.where(cap > _MIN_CAPACITY, slope, 0.0)


def _tangent(
    alpha: np.ndarray, mu: np.ndarray, fz: np.ndarray, c: np.ndarray, fraction: float, fx
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Useful band, clipped slip, force and slope of the single-friction tire in one pass.

    The prediction model's tire linearization (:func:`cmpc.mpc.ltv.linearize`): returns ``band =
    useful_slip(mu, fz, c, fraction, fx)``, ``alpha_c = clip(alpha, -band, band)``, ``fiala`` and
    ``fiala_slope`` at ``alpha_c``, bit for bit the public functions' values (same expressions in
    the same order; a test holds them equal) but with the capacity, the saturation slip and the
    polynomial coefficients computed once instead of in each of the three functions. The
    arguments are float arrays of one shape (``fx`` may be the scalar 0.0).
    """
    check_real("linearize", "band_fraction", fraction, gt=0, lt=1)
    peak = mu * fz
    fx = np.asarray(fx, dtype=float)
    cap = np.sqrt(np.maximum(peak**2 - fx**2, 0.0))
    t_sl = 3.0 * cap / c
    band = _band(t_sl, fraction)
    alpha_c = np.minimum(np.maximum(alpha, -band), band)  # np.clip, without its overhead
    alpha_sl = np.arctan(t_sl)
    safe = np.maximum(cap, _MIN_CAPACITY)
    t = np.tan(np.minimum(np.maximum(alpha_c, -1.5), 1.5))
    # Single friction (mu_s = mu): ratio 1, so k2 = 2 - 1 and k3 = 1 - 2/3 as in fiala().
    k2 = 1.0
    k3 = 1.0 - 2.0 / 3.0
    linear = _brush_force(t, c, safe, k2, k3)
    dfdt = _brush_dfdt(t, c, safe, k2, k3)
    inside = np.abs(alpha_c) < alpha_sl
    has_cap = cap > _MIN_CAPACITY
    force = np.where(inside, linear, -cap * np.sign(alpha_c))
    force = np.where(has_cap, force, 0.0)
    slope = np.where(inside, dfdt * (1.0 + t * t), 0.0)
    slope = np.where(has_cap, slope, 0.0)
    return band, alpha_c, force, slope
