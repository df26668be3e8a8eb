"""Online tire-road friction estimation from what a car measures (docs/design.md, 'Friction
estimation').

The method is the force-versus-slip one of Hsu, Laws and Gerdes, "Estimation of Tire Slip Angle
and Friction Limits Using Steering Torque", IEEE Trans. Control Systems Technology 18(4), 2010:
the axle's lateral force and slip angle, read against the brush (Fiala) tire model, tell the
friction once the tire leaves its linear region; in the linear region they say nothing. Here the
slip comes from a measured lateral speed (an inertial navigation system) instead of the steering
torque, and the axle forces from the accelerometers and the yaw rate:

    m ay = Fyf + Fyr,   Iz dr/dt = a Fyf - b Fyr      (the paper's 2e, 2f)
    alpha_f = atan((uy + a r)/ux) - delta,   alpha_r = atan((uy - b r)/ux)    (3a, 3b)

For the Fiala force at slip ``t = tan(alpha)`` and friction mu, with ``theta = C |t| / (3 mu fz)``,
``|Fy| / (C |t|) = 1 - theta + theta^2 / 3`` while ``theta < 1`` and ``|Fy| = mu fz`` past it:
the ratio rho of the measured force to the linear one gives theta, and theta gives mu in closed
form (:func:`invert_fiala`).

Confidence and detection. Since ``|Fy|`` grows with mu at a fixed slip, "the friction is below
mu_low" is "the measured force is below the Fiala force at mu_low and the measured slip". Its
probability, with the measurement noise carried through the filter (force noise, and slip noise
times the slope of that force), is the estimator's confidence measure ``p_low``; the estimate's
own standard deviation ``sigma`` comes from the same noise. Each axle gives its test; the axle
whose test is the more decisive (larger ``|z|``) speaks. The detection rule is
:class:`cmpc.config.estimation.EstimatorConfig`'s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cmpc.config.estimation import EstimatorConfig
from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = ["FrictionEstimate", "FrictionEstimator", "invert_fiala", "fiala_force"]

_T_MIN = 1e-4  # [-] below this |tan(alpha)| an axle carries no usable information
_MU_MAX = 2.0  # the estimate is capped here (in the linear region it is unbounded)
_INFO_SIGMAS = 3.0  # an axle speaks only where its slip is this many noise deviations from zero


def fiala_force(t: float, mu: float, fz: float, c: float) -> float:
    """``|Fy|`` of the Fiala tire at ``|tan(alpha)| = t`` (docs/design.md, 'Physics').

    Parameters
    ----------
    t : float
        ``|tan(alpha)|`` [-], >= 0.
    mu, fz, c : float
        Friction [-], normal load [N], cornering stiffness [N/rad].
    """
    theta = c * t / (3.0 * mu * fz)
    if theta >= 1.0:
        return mu * fz
    return mu * fz * (1.0 - (1.0 - theta) ** 3)


def invert_fiala(t: float, force: float, fz: float, c: float) -> float:
    """The friction for which the Fiala tire gives ``force`` at ``|tan(alpha)| = t``.

    Parameters
    ----------
    t : float
        ``|tan(alpha)|`` [-].
    force : float
        ``|Fy|`` [N] (the component that opposes the slip).
    fz, c : float
        Normal load [N], cornering stiffness [N/rad].

    Returns
    -------
    float
        mu, capped at 2: where the force is the linear one (rho >= 1) any friction fits.
    """
    if t < _T_MIN or force <= 0.0:
        return _MU_MAX if force > 0.0 or t < _T_MIN else 0.0
    rho = force / (c * t)
    if rho >= 1.0:
        return _MU_MAX
    if rho <= 1.0 / 3.0:
        return force / fz  # saturated: the force is the friction limit
    theta = (3.0 - math.sqrt(12.0 * rho - 3.0)) / 2.0
    return min(_MU_MAX, c * t / (3.0 * fz * theta))


@dataclass(frozen=True)
class FrictionEstimate:
    """What the estimator says after one measurement.

    Attributes
    ----------
    mu : float
        Estimated friction [-] (capped at 2 where the tires say nothing).
    sigma : float
        Its standard deviation from the measurement noise [-] (capped at 2).
    p_low : float
        Probability that the friction is below ``mu_low`` (0.5: no information).
    detected : bool
        Low friction is declared (the detection rule).
    """

    mu: float
    sigma: float
    p_low: float
    detected: bool


def _filter_gains(a: float, n: int = 400) -> tuple[float, float]:
    """Noise variance gains of ``y += a (x - y)``: for white input, and for its first difference."""
    h = a * (1.0 - a) ** np.arange(n)
    dh = np.diff(np.concatenate(([0.0], h)))
    return float(np.sum(h**2)), float(np.sum(dh**2))


class FrictionEstimator:
    """Friction estimator and low-friction detector (see the module notes).

    Parameters
    ----------
    config : EstimatorConfig
    params : VehicleParams
    nominal_mu : float
        The friction the controller assumes; "low" is below ``config.low_fraction`` of it.
    period : float
        Time between two measurements [s].
    """

    def __init__(self, config: EstimatorConfig, params: VehicleParams, nominal_mu: float, period: float):
        self.config = config
        self.params = params
        self.period = float(period)
        self.mu_low = config.low_fraction * nominal_mu
        self.nominal_mu = nominal_mu
        self._a = 1.0 if config.filter_tau == 0 else period / (config.filter_tau + period)
        self._g_white, self._g_diff = _filter_gains(self._a)
        self._z_detect = _normal_quantile(config.p_detect)
        m, a, b, L, iz = params.mass, params.a, params.b, params.wheelbase, params.yaw_inertia
        self._fz = (m * GRAVITY * b / L, m * GRAVITY * a / L)
        self._c = (params.cf, params.cr)
        # Force noise of each axle (variance): ay through m b/L (m a/L), dr/dt through Iz/L.
        var_ay, var_rdot = config.noise_ay**2 * self._g_white, (config.noise_r / period) ** 2 * self._g_diff
        self._var_f = ((m * b / L) ** 2 * var_ay + (iz / L) ** 2 * var_rdot,
                       (m * a / L) ** 2 * var_ay + (iz / L) ** 2 * var_rdot)
        self._y: np.ndarray | None = None  # filtered [Fyf, Fyr, alpha_f, alpha_r, fx]
        self._samples = 0
        # The first three filter time constants say nothing (the filter settles).
        self._warmup = int(math.ceil(3.0 * config.filter_tau / period - 1e-9))
        self._r_prev: float | None = None
        self._run = 0  # signed: steps in a row that said "low" (> 0) or "not low" (< 0)
        self._last_low = -math.inf
        self.detected = False

    def _raw(self, ux, uy, r, ax, ay, delta) -> np.ndarray:
        p = self.params
        rdot = 0.0 if self._r_prev is None else (r - self._r_prev) / self.period
        self._r_prev = r
        fyf = (p.mass * p.b * ay + p.yaw_inertia * rdot) / p.wheelbase
        fyr = (p.mass * p.a * ay - p.yaw_inertia * rdot) / p.wheelbase
        v = max(ux, 1.0)
        alpha_f = math.atan((uy + p.a * r) / v) - delta
        alpha_r = math.atan((uy - p.b * r) / v)
        return np.array([fyf, fyr, alpha_f, alpha_r, p.mass * ax])

    def _slip_var(self, axle: int, ux: float, uy: float, r: float) -> float:
        c, p = self.config, self.params
        v = max(ux, 1.0)
        arm = p.a if axle == 0 else -p.b
        var = (c.noise_uy**2 + arm**2 * c.noise_r**2 + ((uy + arm * r) / v) ** 2 * c.noise_ux**2) / v**2
        if axle == 0:
            var += c.noise_delta**2
        return var * self._g_white

    def _axle(self, axle: int, fy: float, alpha: float, fx: float, slip_var: float):
        """``(z, mu, sigma)`` of one axle: the test statistic, the estimate and its deviation."""
        fz, c = self._fz[axle], self._c[axle]
        t = abs(math.tan(alpha))
        if t < _INFO_SIGMAS * math.sqrt(slip_var):
            # The slip is within the noise: its sign and size are unknown, the test says nothing
            # (|noise| would bias the force at mu_low upward: measured, p_low ~ 0.9 on a straight).
            return 0.0, _MU_MAX, _MU_MAX
        force = -fy * math.copysign(1.0, alpha) if t > 0 else abs(fy)  # Fy opposes the slip
        # The front axle drives: its lateral capacity is sqrt((mu fz)^2 - fx^2) (friction circle).
        share = min(abs(fx) / fz, 0.99 * self.mu_low) if axle == 0 else 0.0
        mu_thr = math.sqrt(self.mu_low**2 - share**2)
        f_thr = fiala_force(t, mu_thr, fz, c)
        theta = c * t / (3.0 * mu_thr * fz)
        slope = c * (1.0 - theta) ** 2 if theta < 1.0 else 0.0
        # floored at 1e-9 of the load: noise-free measurements (every noise 0) give a sharp test, not 0 / 0
        sd = max(math.sqrt(self._var_f[axle] + slope**2 * slip_var), 1e-9 * fz)
        z = (f_thr - force) / sd
        mu_eff = invert_fiala(t, force, fz, c)
        mu_hi = invert_fiala(t, force + sd, fz, c)
        mu_lo = invert_fiala(t, max(force - sd, 0.0), fz, c)
        mu = min(_MU_MAX, math.hypot(mu_eff, share))
        return z, mu, min(_MU_MAX, 0.5 * (mu_hi - mu_lo))

    def update(self, t: float, ux: float, uy: float, r: float, ax: float, ay: float, delta: float) -> FrictionEstimate:
        """Take one measurement; return the estimate and the detection state.

        Parameters
        ----------
        t : float
            Time [s].
        ux, uy, r : float
            Measured speeds [m/s] and yaw rate [rad/s].
        ax, ay : float
            Measured longitudinal and lateral accelerations [m/s^2].
        delta : float
            Measured road-wheel steer [rad].
        """
        raw = self._raw(ux, uy, r, ax, ay, delta)
        if not np.all(np.isfinite(raw)):
            return FrictionEstimate(self.nominal_mu, _MU_MAX, 0.5, self.detected)
        self._y = raw if self._y is None else self._y + self._a * (raw - self._y)
        self._samples += 1
        fyf, fyr, af, ar, fx = self._y
        front = self._axle(0, fyf, af, fx, self._slip_var(0, ux, uy, r))
        rear = self._axle(1, fyr, ar, 0.0, self._slip_var(1, ux, uy, r))
        z = front[0] if abs(front[0]) >= abs(rear[0]) else rear[0]
        if self._samples <= self._warmup:
            # The filter starts from one raw sample: its noise is not yet the settled one the test
            # assumes (measured: a false alarm 0.4 m after the start with seed 3).
            z = 0.0
        mu, sigma = min((front[1:], rear[1:]), key=lambda ms: ms[1])
        self._decide(t, z)
        return FrictionEstimate(mu, sigma, _normal_cdf(z), self.detected)

    def _decide(self, t: float, z: float) -> None:
        """The detection rule: n_detect steps in a row beyond the threshold, and the hold time."""
        zd = self._z_detect
        if z > zd:
            self._run = max(self._run, 0) + 1
            self._last_low = t
        elif z < -zd:
            self._run = min(self._run, 0) - 1
        else:
            self._run = 0
        n = self.config.n_detect
        if not self.detected and self._run >= n:
            self.detected = True
        elif self.detected and (self._run <= -n or t - self._last_low > self.config.hold_s):
            self.detected = False


def _normal_cdf(z: float) -> float:
    return 0.5 * math.erfc(-z / math.sqrt(2.0))


def _normal_quantile(p: float) -> float:
    lo, hi = -10.0, 10.0
    for _ in range(80):  # bisection: erfc has no inverse in the standard library
        mid = 0.5 * (lo + hi)
        if _normal_cdf(mid) < p:
            lo = mid
        else:
            hi = mid
    return 0.5 * (lo + hi)
