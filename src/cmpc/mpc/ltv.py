"""Linear time-varying prediction model of the MPC (paper Section III; docs/design.md,
"Prediction model").

MPC state ``x = [uy, r, dpsi, e]`` and input ``delta``; speed ``ux``, longitudinal force ``fx``
and progress ``s`` along the horizon are a known profile. The tire forces and the exact path
kinematics of the plant (docs/design.md, "Physics") are linearized about an operating point per
stage, batched over all stages, then discretized with a zero- or first-order hold on each
stage's own step length.

Array conventions: stage quantities are ``(N, ...)``; node quantities ``(N+1, ...)``.
Continuous model ``dx/dt = A x + B delta + c`` with ``A (N, 4, 4)``, ``B (N, 4)``, ``c (N, 4)``.
Discrete stage ``x[k+1] = Phi[k] x[k] + Bu[k] delta[k] + Bn[k] delta[k+1] + cd[k]``: a ZOH stage
has ``Bn = 0``; a FOH stage ramps the input linearly from ``delta[k]`` to ``delta[k+1]``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from cmpc.checks import check_real
from cmpc.config.controller import Horizon
from cmpc.mpc import ckernels as _ck
from cmpc.mpc.expm import _NONFINITE, _OVERFLOW, expm_batched
from cmpc.physics.tire import _MIN_CAPACITY, _tangent
from cmpc.physics.vehicle import (
    KINEMATIC_MIN_DENOM,
    SLIP_MIN_SPEED,
    VehicleParams,
    axle_forces,
    normal_loads,
    progress_rate,
)

__all__ = [
    "NX",
    "STATE_INDEX",
    "LinearModel",
    "DiscreteModel",
    "OperatingPoint",
    "linearize",
    "discretize",
    "mpc_dynamics",
]

NX = 4
STATE_INDEX = {"uy": 0, "r": 1, "dpsi": 2, "e": 3}



@dataclass(frozen=True)
class OperatingPoint:
    """Where each stage is linearized.

    Attributes
    ----------
    x : ndarray, shape (N, 4)
        MPC state ``[uy, r, dpsi, e]``.
    delta : ndarray, shape (N,)
        Steer angle [rad].
    ux : ndarray, shape (N,)
        Longitudinal speed [m/s].
    kappa : ndarray, shape (N,)
        Path curvature at the stage's predicted progress [1/m].
    fx : ndarray, shape (N,)
        Longitudinal (front axle) force [N]; used only with friction-circle derating.
    mu : ndarray, shape (N,)
        Friction coefficient this trajectory assumes.
    """

    x: np.ndarray
    delta: np.ndarray
    ux: np.ndarray
    kappa: np.ndarray
    fx: np.ndarray
    mu: np.ndarray


@dataclass(frozen=True)
class LinearModel:
    """Continuous affine model per stage, plus the tire linearization it came from."""

    A: np.ndarray  # (N, 4, 4)
    B: np.ndarray  # (N, 4)
    c: np.ndarray  # (N, 4)
    # Front slip linearization alpha_f ~ alpha_f0 + ja_f . [uy, r] - delta (used by the steering
    # envelope of the QP).
    alpha_f0: np.ndarray  # (N,)
    ja_f: np.ndarray  # (N, 2)
    alpha_f_band: np.ndarray  # (N,) useful front slip [rad]
    alpha_r_peak: np.ndarray  # (N,) rear saturation slip [rad]

    def take(self, sl: "slice | int") -> "LinearModel":
        """Index every array by ``sl``: stages of a batch, or one trajectory of (M, N, ...) arrays."""
        return LinearModel(*(getattr(self, f)[sl] for f in self.__dataclass_fields__))


@dataclass(frozen=True)
class DiscreteModel:
    """Discrete affine stages: ``x[k+1] = Phi x[k] + Bu delta[k] + Bn delta[k+1] + cd``."""

    Phi: np.ndarray  # (N, 4, 4)
    Bu: np.ndarray  # (N, 4)
    Bn: np.ndarray  # (N, 4)
    cd: np.ndarray  # (N, 4)

    def take(self, sl: "slice | int") -> "DiscreteModel":
        """Index every array by ``sl`` (as :meth:`LinearModel.take`)."""
        return DiscreteModel(*(getattr(self, f)[sl] for f in self.__dataclass_fields__))


def _slip_jacobian(z_num, ux):
    """d atan(z_num/ux) / d z_num for the slip angles."""
    return 1.0 / (ux * (1.0 + (z_num / ux) ** 2))


def linearize(
    op: OperatingPoint,
    params: VehicleParams,
    *,
    band_fraction: float = 0.95,
    friction_circle: bool = False,
    small_angle_kinematics: bool = False,
) -> LinearModel:
    """Linearize tire forces and exact path kinematics about ``op``, batched over stages.

    The operating slips are clipped to the tire's useful band (the slip at which the Fiala
    force reaches ``band_fraction`` of its peak): past the peak the slope is zero and steering
    would lose all authority in the model (docs/design.md, "Prediction model"). The affine tire
    model is the tangent at the clipped slip.

    Parameters
    ----------
    op : OperatingPoint
        Per-stage state, steer, speed, curvature, longitudinal force and friction, shape (N, ...).
    params : VehicleParams
    band_fraction : float
        Share of the Fiala peak that bounds the operating slip, in (0, 1).
    friction_circle : bool
        Derate the front axle's lateral capacity by its longitudinal force.
    small_angle_kinematics : bool
        Use the paper's small-angle forms (2a)-(2c) instead of the exact kinematics.

    Returns
    -------
    LinearModel
        ``dx/dt = A x + B delta + c`` per stage, with the front-slip model and envelopes.
        The arrays are views of one buffer where the C kernel ran (``_step.c``; the same
        expressions as the numpy code, see :mod:`cmpc.mpc.ckernels`).
    """
    if _ck.linearize is not None:
        model = _linearize_c(op, params, band_fraction, friction_circle, small_angle_kinematics)
        if model is not None:
            return model
    return _linearize_numpy(
        op, params, band_fraction=band_fraction, friction_circle=friction_circle,
        small_angle_kinematics=small_angle_kinematics,
    )


_prm_cache: list = [None, None, None]  # (params, band_fraction, packed parameters) of the last call


def _linearize_c(op: OperatingPoint, params: VehicleParams, band_fraction: float, friction_circle: bool,
                 small_angle_kinematics: bool) -> "LinearModel | None":
    """:func:`linearize` by the C kernel; None where the operating point is not plain (N, ...) arrays."""
    x = np.ascontiguousarray(op.x, dtype=float)
    if x.ndim != 2 or x.shape[1] != NX:
        return None
    n = x.shape[0]
    cols = []
    for v in (op.delta, op.ux, op.kappa, op.mu, op.fx):
        v = np.ascontiguousarray(v, dtype=float)
        if v.shape != (n,):
            return None  # broadcasting and shape errors: the numpy code's behaviour
        cols.append(v)
    if _prm_cache[0] is not params or _prm_cache[1] != band_fraction:
        check_real("linearize", "band_fraction", band_fraction, gt=0, lt=1)
        fzf, fzr = normal_loads(params)
        prm = np.array([
            params.a, params.b, params.mass, params.yaw_inertia, params.cf, params.cr, float(fzf), float(fzr),
            1.0 - (1.0 - band_fraction) ** (1.0 / 3.0), KINEMATIC_MIN_DENOM, SLIP_MIN_SPEED, _MIN_CAPACITY,
        ])
        _prm_cache[:] = (params, band_fraction, prm)
    prm = _prm_cache[2]
    flags = (1 if friction_circle else 0) | (2 if small_angle_kinematics else 0)
    out = np.empty(29 * n)
    _ck.linearize(x, *cols, prm, out, flags)
    return LinearModel(
        A=out[: 16 * n].reshape(n, NX, NX), B=out[16 * n : 20 * n].reshape(n, NX),
        c=out[20 * n : 24 * n].reshape(n, NX), alpha_f0=out[24 * n : 25 * n], ja_f=out[25 * n : 27 * n].reshape(n, 2),
        alpha_f_band=out[27 * n : 28 * n], alpha_r_peak=out[28 * n :],
    )


def _linearize_numpy(
    op: OperatingPoint,
    params: VehicleParams,
    *,
    band_fraction: float = 0.95,
    friction_circle: bool = False,
    small_angle_kinematics: bool = False,
) -> LinearModel:
    """:func:`linearize` in numpy (the reference of the C kernel, and its stand-in where it is not built)."""
    x = np.asarray(op.x, dtype=float)
    uy, r, dpsi, e = x[:, 0], x[:, 1], x[:, 2], x[:, 3]
    ux = np.asarray(op.ux, dtype=float)
    # The standstill floor belongs to the slip-angle denominators only (as in the plant and in
    # mpc_dynamics); the kinematics and the -r ux term use the true speed.
    ux_slip = np.maximum(ux, SLIP_MIN_SPEED)
    delta = np.asarray(op.delta, dtype=float)
    kappa = np.asarray(op.kappa, dtype=float)
    mu = np.asarray(op.mu, dtype=float)
    fx = np.asarray(op.fx, dtype=float)
    a, b, m, iz = params.a, params.b, params.mass, params.yaw_inertia
    n = x.shape[0]

    fzf, fzr = normal_loads(params)  # static loads, the same for every stage
    zf, zr = uy + a * r, uy - b * r
    if small_angle_kinematics:
        alpha_f = zf / ux_slip - delta
        alpha_r = zr / ux_slip
        jf = 1.0 / ux_slip
        jr = 1.0 / ux_slip
    else:
        alpha_f = np.arctan(zf / ux_slip) - delta
        alpha_r = np.arctan(zr / ux_slip)
        jf = _slip_jacobian(zf, ux_slip)
        jr = _slip_jacobian(zr, ux_slip)

    # Both axles in one pass of the tire model: front stages first, then rear.
    fx_axles = np.concatenate((fx, np.zeros(n))) if friction_circle else 0.0
    alpha = np.concatenate((alpha_f, alpha_r))
    fz_axles, c_axles = np.repeat(((fzf, fzr), (params.cf, params.cr)), n, axis=1)
    band, alpha_c, fy0, c_axles = _tangent(
        alpha, np.concatenate((mu, mu)), fz_axles, c_axles, band_fraction, fx_axles
    )
    # Affine force model evaluated at the operating point (tangent at the clipped slip).
    fy = fy0 + c_axles * (alpha - alpha_c)
    band_f = band[:n]
    fyf, fyr = fy[:n], fy[n:]
    cf, cr = c_axles[:n], c_axles[n:]

    # d alpha / d [uy, r]
    daf = jf[:, None] * (1.0, a)
    dar = jr[:, None] * (1.0, -b)

    A = np.zeros((n, NX, NX))
    B = np.zeros((n, NX))
    # uy' = (Fyf + Fyr)/m - r ux
    A[:, 0, 0:2] = (cf[:, None] * daf + cr[:, None] * dar) / m
    A[:, 0, 1] -= ux
    B[:, 0] = -cf / m
    # r' = (a Fyf - b Fyr)/Iz
    A[:, 1, 0:2] = (a * cf[:, None] * daf - b * cr[:, None] * dar) / iz
    B[:, 1] = -a * cf / iz
    f = np.empty((n, NX))
    f[:, 0] = (fyf + fyr) / m - r * ux
    f[:, 1] = (a * fyf - b * fyr) / iz

    cos_p, sin_p = np.cos(dpsi), np.sin(dpsi)
    if small_angle_kinematics:
        # paper (2b)-(2c): e' = uy + ux dpsi, dpsi' = r - kappa ux
        f[:, 2] = r - kappa * ux
        f[:, 3] = uy + ux * dpsi
        A[:, 2, 1] = 1.0
        A[:, 3, 0] = 1.0
        A[:, 3, 2] = ux
    else:
        raw = 1.0 - kappa * e
        clipped = raw < KINEMATIC_MIN_DENOM
        denom = np.maximum(raw, KINEMATIC_MIN_DENOM)
        num = ux * cos_p - uy * sin_p
        sdot = num / denom
        f[:, 2] = r - kappa * sdot
        f[:, 3] = ux * sin_p + uy * cos_p
        A[:, 2, 0] = kappa * sin_p / denom
        A[:, 2, 1] = 1.0
        A[:, 2, 2] = kappa * (ux * sin_p + uy * cos_p) / denom
        A[:, 2, 3] = np.where(clipped, 0.0, -(kappa**2) * sdot / denom)
        A[:, 3, 0] = cos_p
        A[:, 3, 2] = ux * cos_p - uy * sin_p

    c = f - np.einsum("nij,nj->ni", A, x) - B * delta[:, None]
    alpha_f0 = alpha_f + delta - np.einsum("ni,ni->n", daf, x[:, 0:2])
    alpha_r_peak = np.arctan(3.0 * mu * fzr / params.cr)
    return LinearModel(
        A=A, B=B, c=c, alpha_f0=alpha_f0, ja_f=daf, alpha_f_band=band_f, alpha_r_peak=alpha_r_peak
    )


def discretize(model: LinearModel, horizon: Horizon) -> DiscreteModel:
    """Exact ZOH/FOH discretization of every stage in one batched matrix exponential.

    ``model`` may hold several trajectories' stages back to back (a multiple of ``horizon.n``).

    The augmented matrix ``[[A, B, 0, c], [0, 0, 1/dt, 0], [0, 0, 0, 0], [0, 0, 0, 0]] dt``
    (state, input, input ramp, affine term held constant) gives ``Phi``, ``G1`` (input held),
    ``G2`` (input ramp) and the discrete affine term at once; a ZOH stage uses ``G1`` alone, a
    FOH stage ``(G1 - G2) delta[k] + G2 delta[k+1]`` (docs/design.md, "Prediction model").

    Parameters
    ----------
    model : LinearModel
        Continuous stages, ``(n * horizon.n, ...)``.
    horizon : Horizon
        Stage lengths and holds (repeated for each trajectory).

    Returns
    -------
    DiscreteModel
        The arrays are views of one buffer where the C kernel ran (``_expm.c``: the same
        augmented matrices and exponential as the numpy code).
    """
    n = model.A.shape[0]
    if n == 0 or n % horizon.n:
        raise ValueError(
            f"model has {n} stages: not a whole number of horizons of {horizon.n} stages"
        )
    if _ck.discretize is not None:
        A = np.ascontiguousarray(model.A, dtype=float)
        B = np.ascontiguousarray(model.B, dtype=float)
        c = np.ascontiguousarray(model.c, dtype=float)
        if A.shape == (n, NX, NX) and B.shape == (n, NX) and c.shape == (n, NX):
            dt = np.ascontiguousarray(horizon._dt, dtype=float)
            foh = np.ascontiguousarray(horizon._foh, dtype=np.uint8)
            out = np.empty(28 * n)
            code = _ck.discretize(A, B, c, dt, foh, out)
            if code:
                raise ValueError(_NONFINITE if code == 1 else _OVERFLOW)
            return DiscreteModel(
                Phi=out[: 16 * n].reshape(n, NX, NX), Bu=out[16 * n : 20 * n].reshape(n, NX),
                Bn=out[20 * n : 24 * n].reshape(n, NX), cd=out[24 * n :].reshape(n, NX),
            )
    return _discretize_numpy(model, horizon)


def _discretize_numpy(model: LinearModel, horizon: Horizon) -> DiscreteModel:
    """:func:`discretize` in numpy around :func:`cmpc.mpc.expm.expm_batched` (the C kernel's reference)."""
    n = model.A.shape[0]
    reps = n // horizon.n  # several trajectories discretized in one batch
    N = horizon.n
    dt = horizon._dt
    M = np.zeros((n, NX + 3, NX + 3))
    Mr = M.reshape(reps, N, NX + 3, NX + 3)  # view: (trajectory, stage, ...)
    Mr[..., :NX, :NX] = model.A.reshape(reps, N, NX, NX) * dt[:, None, None]
    Mr[..., :NX, NX] = model.B.reshape(reps, N, NX) * dt[:, None]
    M[:, NX, NX + 1] = 1.0  # (1/dt) * dt
    Mr[..., :NX, NX + 2] = model.c.reshape(reps, N, NX) * dt[:, None]
    E = expm_batched(M)
    Phi = E[:, :NX, :NX]
    g1 = E[:, :NX, NX]
    g2 = E[:, :NX, NX + 1]
    cd = E[:, :NX, NX + 2]
    foh = horizon._foh[:, None]
    Bu = np.where(foh, (g1 - g2).reshape(reps, N, NX), g1.reshape(reps, N, NX)).reshape(n, NX)
    Bn = np.where(foh, g2.reshape(reps, N, NX), 0.0).reshape(n, NX)
    return DiscreteModel(Phi=Phi, Bu=Bu, Bn=Bn, cd=cd)


def mpc_dynamics(
    x: np.ndarray,
    delta: np.ndarray,
    ux: np.ndarray,
    kappa: np.ndarray,
    mu: np.ndarray,
    params: VehicleParams,
    fx: np.ndarray | float = 0.0,
) -> np.ndarray:
    """Nonlinear MPC-state derivative ``d[uy, r, dpsi, e]/dt`` (exact kinematics, Fiala tires).

    The function the LTV model approximates; shapes broadcast over a leading stage axis.

    Parameters
    ----------
    x : ndarray, shape (N, 4)
        ``[uy, r, dpsi, e]``.
    delta, ux, kappa, mu : ndarray, shape (N,)
        Steer [rad], speed [m/s], curvature [1/m], friction [-].
    params : VehicleParams
    fx : ndarray or float
        Longitudinal force [N] (friction-circle derating of the front axle when nonzero).
    """
    x = np.asarray(x, dtype=float)
    uy, r, dpsi, e = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
    state6 = np.stack(np.broadcast_arrays(np.zeros_like(uy), e, dpsi, ux, uy, r), axis=-1)
    fyf, fyr = axle_forces(state6, delta, fx, params, mu, mu)
    sdot = progress_rate(e, dpsi, ux, uy, kappa)
    out = np.stack(
        np.broadcast_arrays(
            (fyf + fyr) / params.mass - r * ux,
            (params.a * fyf - params.b * fyr) / params.yaw_inertia,
            r - kappa * sdot,
            ux * np.sin(dpsi) + uy * np.cos(dpsi),
        ),
        axis=-1,
    )
    return out
