"""Prediction model of the longitudinal MPC: the plant linearized per stage, speed and progress
included (docs/design.md, "Speed and braking").

MPC state ``x = [uy, r, dpsi, e, ux, s]`` (:data:`NXL` = 6), input ``u = [delta, fxs]`` with the
longitudinal force scaled, ``fxs = fx / (m g)`` (a force of order 1 keeps the QP's columns of one
size). The equations are the plant's (:func:`cmpc.physics.vehicle.derivatives`, docs/design.md
"Physics"), exact kinematics, with ``dux/dt = (fx - drag - rolling) / m + r uy`` and
``ds/dt = (ux cos dpsi - uy sin dpsi) / (1 - kappa(s) e)``: the progress is a predicted state.

Per stage, about the operating point (the middle of the stage of the shifted previous plan, as
the steering-only model):

- the curvature is affine in ``s``, ``kappa(s) ~ kappa_bar + kappa_slope (s - s_bar)``, with the
  steering model's mean curvature over the stage and the secant slope between the stage's two
  nodes (a jump of the curvature inside a stage is a finite slope over it, never an impulse);
- each axle's lateral capacity is derated by its longitudinal force of the previous plan,
  ``Fy_max = sqrt((mu Fz)^2 - Fx^2)`` (drive on the front axle, braking split
  ``brake_front_fraction``): the derating is a number of the stage, not differentiated in ``fx``
  (the friction circle is decoupled); the Fiala tangent, the tire band and the rear-slip bound
  use the derated capacity;
- the tire forces are the tangent at the slip clipped to the useful band (as
  :func:`cmpc.mpc.ltv.linearize`).

Discretization: zero-order hold on every stage, ``expm([[A, B, c], [0, 0, 0]] dt)`` over all
stages of all trajectories in one batch (:func:`cmpc.mpc.expm.expm_batched`, 9 x 9 matrices).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cmpc.mpc.expm import expm_batched
from cmpc.physics.tire import _tangent, fiala
from cmpc.physics.vehicle import (
    GRAVITY,
    KINEMATIC_MIN_DENOM,
    SLIP_MIN_SPEED,
    VehicleParams,
    normal_loads,
)

__all__ = [
    "NXL",
    "NUL",
    "LONG_STATE_INDEX",
    "LongOperatingPoint",
    "LongLinearModel",
    "LongDiscreteModel",
    "axle_longitudinal_forces",
    "linearize_long",
    "discretize_zoh",
    "long_dynamics",
]

NXL = 6  # [uy, r, dpsi, e, ux, s]
NUL = 2  # [delta, fx / (m g)]
LONG_STATE_INDEX = {"uy": 0, "r": 1, "dpsi": 2, "e": 3, "ux": 4, "s": 5}
# Rolling resistance is rolling_resistance * tanh(ux / _ROLL_SPEED) in the plant.
_ROLL_SPEED = 0.1  # [m/s]


@dataclass(frozen=True)
class LongOperatingPoint:
    """Where each stage is linearized (arrays over stages, shape (n, ...)).

    Attributes
    ----------
    x : ndarray, shape (n, 6)
        ``[uy, r, dpsi, e, ux, s]``.
    delta : ndarray, shape (n,)
        Steer [rad].
    fx : ndarray, shape (n,)
        Longitudinal force [N] (the friction-circle derating of both axles).
    kappa : ndarray, shape (n,)
        Curvature at ``x[:, 5]`` [1/m] (the stage's mean curvature).
    kappa_slope : ndarray, shape (n,)
        ``d kappa / ds`` over the stage [1/m^2] (secant).
    mu : ndarray, shape (n,)
        Friction this trajectory assumes.
    """

    x: np.ndarray
    delta: np.ndarray
    fx: np.ndarray
    kappa: np.ndarray
    kappa_slope: np.ndarray
    mu: np.ndarray


@dataclass(frozen=True)
class LongLinearModel:
    """Continuous affine stages ``dx/dt = A x + B u + c`` and the tire numbers of the envelopes."""

    A: np.ndarray  # (n, 6, 6)
    B: np.ndarray  # (n, 6, 2), input [delta, fx / (m g)]
    c: np.ndarray  # (n, 6)
    # Front slip linearization alpha_f ~ alpha_f0 + ja_f . [uy, r, ux] - delta.
    alpha_f0: np.ndarray  # (n,)
    ja_f: np.ndarray  # (n, 3)
    alpha_f_band: np.ndarray  # (n,) useful front slip of the derated capacity [rad]
    alpha_r_peak: np.ndarray  # (n,) rear saturation slip of the derated capacity [rad]


@dataclass(frozen=True)
class LongDiscreteModel:
    """Discrete stages ``x[k+1] = Phi x[k] + G u[k] + cd`` (zero-order hold)."""

    Phi: np.ndarray  # (n, 6, 6)
    G: np.ndarray  # (n, 6, 2)
    cd: np.ndarray  # (n, 6)


def axle_longitudinal_forces(fx: np.ndarray, brake_front_fraction: float) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear longitudinal force [N]: drive on the front axle, braking split.

    Parameters
    ----------
    fx : ndarray
        Total longitudinal force [N] (> 0 drive, < 0 brake).
    brake_front_fraction : float
        Share of a braking force on the front axle, in [0, 1].
    """
    fx = np.asarray(fx, dtype=float)
    brake = np.minimum(fx, 0.0)
    return np.maximum(fx, 0.0) + brake_front_fraction * brake, (1.0 - brake_front_fraction) * brake


def _resistance(ux: np.ndarray, params: VehicleParams) -> tuple[np.ndarray, np.ndarray]:
    """The plant's drag and rolling resistance [N] and its derivative in ``ux`` [N s/m]."""
    th = np.tanh(ux / _ROLL_SPEED)
    force = params.drag_coeff * ux * np.abs(ux) + params.rolling_resistance * th
    slope = 2.0 * params.drag_coeff * np.abs(ux) + params.rolling_resistance * (1.0 - th**2) / _ROLL_SPEED
    return force, slope


def linearize_long(
    op: LongOperatingPoint,
    params: VehicleParams,
    *,
    brake_front_fraction: float,
    band_fraction: float = 0.95,
) -> LongLinearModel:
    """Linearize the six-state model about ``op``, batched over stages (see the module notes).

    Parameters
    ----------
    op : LongOperatingPoint
        Per-stage state, input, curvature and its slope, friction.
    params : VehicleParams
    brake_front_fraction : float
        Share of the braking force on the front axle (derating of each axle).
    band_fraction : float
        Share of the Fiala peak that bounds the operating slip, in (0, 1).

    Returns
    -------
    LongLinearModel
    """
    x = np.asarray(op.x, dtype=float)
    uy, r, dpsi, e, ux = (x[:, i] for i in range(5))
    delta = np.asarray(op.delta, dtype=float)
    kappa = np.asarray(op.kappa, dtype=float)
    kslope = np.asarray(op.kappa_slope, dtype=float)
    mu = np.asarray(op.mu, dtype=float)
    a, b, m, iz = params.a, params.b, params.mass, params.yaw_inertia
    n = x.shape[0]

    floor = ux < SLIP_MIN_SPEED
    ux_slip = np.maximum(ux, SLIP_MIN_SPEED)
    zf, zr = uy + a * r, uy - b * r
    alpha_f = np.arctan(zf / ux_slip) - delta
    alpha_r = np.arctan(zr / ux_slip)
    # d atan(z / ux) / dz and / d ux (zero below the standstill floor, where ux is a constant).
    inv_f, inv_r = 1.0 / (ux_slip**2 + zf**2), 1.0 / (ux_slip**2 + zr**2)
    jf, jr = ux_slip * inv_f, ux_slip * inv_r
    jf_ux = np.where(floor, 0.0, -zf * inv_f)
    jr_ux = np.where(floor, 0.0, -zr * inv_r)

    fzf, fzr = normal_loads(params)
    fxf, fxr = axle_longitudinal_forces(op.fx, brake_front_fraction)
    band, alpha_c, fy0, c_ax = _tangent(
        np.concatenate((alpha_f, alpha_r)), np.concatenate((mu, mu)),
        np.concatenate((np.full(n, fzf), np.full(n, fzr))),
        np.concatenate((np.full(n, params.cf), np.full(n, params.cr))),
        band_fraction, np.concatenate((fxf, fxr)),
    )
    fy = fy0 + c_ax * (np.concatenate((alpha_f, alpha_r)) - alpha_c)
    fyf, fyr = fy[:n], fy[n:]
    cf, cr = c_ax[:n], c_ax[n:]
    daf = np.stack((jf, a * jf, jf_ux), axis=-1)  # d alpha_f / d [uy, r, ux]
    dar = np.stack((jr, -b * jr, jr_ux), axis=-1)
    cols = [0, 1, 4]

    A = np.zeros((n, 6, 6))
    B = np.zeros((n, 6, 2))
    f = np.empty((n, 6))
    # uy' = (Fyf + Fyr)/m - r ux
    A[:, 0, cols] = (cf[:, None] * daf + cr[:, None] * dar) / m
    A[:, 0, 1] -= ux
    A[:, 0, 4] -= r
    B[:, 0, 0] = -cf / m
    f[:, 0] = (fyf + fyr) / m - r * ux
    # r' = (a Fyf - b Fyr)/Iz
    A[:, 1, cols] = (a * cf[:, None] * daf - b * cr[:, None] * dar) / iz
    B[:, 1, 0] = -a * cf / iz
    f[:, 1] = (a * fyf - b * fyr) / iz
    # Kinematics: s' = num / den, dpsi' = r - kappa(s) s', e' = ux sin + uy cos.
    cos_p, sin_p = np.cos(dpsi), np.sin(dpsi)
    raw = 1.0 - kappa * e
    clipped = raw < KINEMATIC_MIN_DENOM
    den = np.maximum(raw, KINEMATIC_MIN_DENOM)
    num = ux * cos_p - uy * sin_p
    sdot = num / den
    ds = np.zeros((n, 6))  # d sdot / d x
    ds[:, 0] = -sin_p / den
    ds[:, 2] = -(ux * sin_p + uy * cos_p) / den
    ds[:, 3] = np.where(clipped, 0.0, sdot * kappa / den)
    ds[:, 4] = cos_p / den
    ds[:, 5] = np.where(clipped, 0.0, sdot * e * kslope / den)
    A[:, 5] = ds
    f[:, 5] = sdot
    A[:, 2] = -kappa[:, None] * ds
    A[:, 2, 1] += 1.0
    A[:, 2, 5] -= kslope * sdot
    f[:, 2] = r - kappa * sdot
    A[:, 3, 0] = cos_p
    A[:, 3, 2] = ux * cos_p - uy * sin_p
    A[:, 3, 4] = sin_p
    f[:, 3] = ux * sin_p + uy * cos_p
    # ux' = (fx - resistance)/m + r uy; fx = m g fxs.
    resist, dresist = _resistance(ux, params)
    A[:, 4, 0] = r
    A[:, 4, 1] = uy
    A[:, 4, 4] = -dresist / m
    B[:, 4, 1] = GRAVITY
    f[:, 4] = (np.asarray(op.fx, dtype=float) - resist) / m + r * uy

    u = np.stack((delta, np.asarray(op.fx, dtype=float) / (m * GRAVITY)), axis=-1)
    c = f - np.einsum("nij,nj->ni", A, x) - np.einsum("nij,nj->ni", B, u)
    alpha_f0 = alpha_f + delta - np.einsum("ni,ni->n", daf, x[:, cols])
    cap_r = np.sqrt(np.maximum((mu * fzr) ** 2 - fxr**2, 0.0))
    return LongLinearModel(
        A=A, B=B, c=c, alpha_f0=alpha_f0, ja_f=daf, alpha_f_band=band[:n],
        alpha_r_peak=np.arctan(3.0 * cap_r / params.cr),
    )


def discretize_zoh(model: LongLinearModel, dt: np.ndarray) -> LongDiscreteModel:
    """Exact zero-order-hold discretization of every stage in one batched matrix exponential.

    Parameters
    ----------
    model : LongLinearModel
        Continuous stages, ``(n, ...)``.
    dt : ndarray, shape (n,)
        Each stage's length [s].

    Returns
    -------
    LongDiscreteModel
    """
    n = model.A.shape[0]
    dt = np.asarray(dt, dtype=float)
    if dt.shape != (n,):
        raise ValueError(f"discretize_zoh: {n} stages but dt has shape {dt.shape}")
    M = np.zeros((n, NXL + NUL + 1, NXL + NUL + 1))
    M[:, :NXL, :NXL] = model.A * dt[:, None, None]
    M[:, :NXL, NXL : NXL + NUL] = model.B * dt[:, None, None]
    M[:, :NXL, NXL + NUL] = model.c * dt[:, None]
    E = expm_batched(M)
    return LongDiscreteModel(Phi=E[:, :NXL, :NXL], G=E[:, :NXL, NXL : NXL + NUL], cd=E[:, :NXL, NXL + NUL])


def long_dynamics(x, u, kappa, mu, params: VehicleParams, *, fx_derate=None, brake_front_fraction: float = 0.6):
    """Nonlinear derivative of ``[uy, r, dpsi, e, ux, s]`` the linear model approximates.

    The plant's equations with the derating of each axle by ``fx_derate`` (the previous plan's
    force; default the input's own force). Shapes broadcast over a leading axis.

    Parameters
    ----------
    x : ndarray, shape (..., 6)
    u : ndarray, shape (..., 2)
        ``[delta, fx / (m g)]``.
    kappa : callable or ndarray
        Curvature [1/m]; a callable is evaluated at ``x[..., 5]``.
    mu : ndarray
        Friction [-].
    params : VehicleParams
    fx_derate : ndarray, optional
        Total longitudinal force [N] that derates the axles.
    brake_front_fraction : float
        Share of a braking force on the front axle.
    """
    x = np.asarray(x, dtype=float)
    u = np.asarray(u, dtype=float)
    uy, r, dpsi, e, ux, s = (x[..., i] for i in range(6))
    delta, fx = u[..., 0], u[..., 1] * params.mass * GRAVITY
    k = kappa(s) if callable(kappa) else np.asarray(kappa, dtype=float)
    fxf, fxr = axle_longitudinal_forces(fx if fx_derate is None else fx_derate, brake_front_fraction)
    ux_slip = np.maximum(ux, SLIP_MIN_SPEED)
    alpha_f = np.arctan((uy + params.a * r) / ux_slip) - delta
    alpha_r = np.arctan((uy - params.b * r) / ux_slip)
    fzf, fzr = normal_loads(params)
    fyf = fiala(alpha_f, mu, fzf, params.cf, fx=fxf)
    fyr = fiala(alpha_r, mu, fzr, params.cr, fx=fxr)
    den = np.maximum(1.0 - k * e, KINEMATIC_MIN_DENOM)
    sdot = (ux * np.cos(dpsi) - uy * np.sin(dpsi)) / den
    resist, _ = _resistance(ux, params)
    return np.stack(np.broadcast_arrays(
        (fyf + fyr) / params.mass - r * ux,
        (params.a * fyf - params.b * fyr) / params.yaw_inertia,
        r - k * sdot,
        ux * np.sin(dpsi) + uy * np.cos(dpsi),
        (fx - resist) / params.mass + r * uy,
        sdot,
    ), axis=-1)
