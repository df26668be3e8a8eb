"""Vehicle parameters and the nonlinear single-track (bicycle) plant.

Plant state ``[s, e, dpsi, ux, uy, r]`` (docs/design.md, "Conventions"). The force equations
are the paper's (2d)-(2f); the path kinematics are exact (docs/design.md, "Physics") rather than
the small-angle forms (2a)-(2c), which stay available through :class:`PlantOptions` for
comparison.

Low-speed guard: slip angles are computed with ``max(ux, SLIP_MIN_SPEED)`` in the denominator, so
a car at standstill has finite slips (and the tires act as a stiff damper on lateral motion). The
path-kinematics denominator ``1 - kappa e`` is kept at or above ``KINEMATIC_MIN_DENOM`` (the car at
the centre of curvature has no defined progress rate).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_nonnegative, check_positive, is_real
from cmpc.physics.tire import fiala

__all__ = [
    "GRAVITY",
    "SLIP_MIN_SPEED",
    "KINEMATIC_MIN_DENOM",
    "VehicleParams",
    "PlantOptions",
    "normal_loads",
    "slip_angles",
    "axle_forces",
    "derivatives",
    "derivatives_axles",
    "progress_rate",
    "STATE_NAMES",
    "PLANT_MODELS",
]

GRAVITY = 9.81  # [m/s^2]
SLIP_MIN_SPEED = 0.5  # [m/s] speed floor in slip-angle denominators (standstill guard)
KINEMATIC_MIN_DENOM = 0.05  # [-] floor of (1 - kappa e) in the progress rate
STATE_NAMES = ("s", "e", "dpsi", "ux", "uy", "r")
PLANT_MODELS = ("cmpc", "commonroad-std")  # cmpc's own plant; commonroad-vehicle-models' std


@dataclass(frozen=True)
class VehicleParams:
    """Single-track vehicle parameters (SI units).

    Defaults are the published parameters of the Stanford Dynamic Design Lab's VW GTI-class
    test car (docs/design.md, Physics); the body width is our choice.
    """

    mass: float = 1868.0  # [kg]
    yaw_inertia: float = 3049.0  # [kg m^2]
    a: float = 1.19  # CG to front axle [m]
    b: float = 1.44  # CG to rear axle [m]
    cf: float = 120e3  # front axle cornering stiffness [N/rad]
    cr: float = 200e3  # rear axle cornering stiffness [N/rad]
    width: float = 1.8  # body width [m] (our choice)
    delta_max: float = math.radians(27.0)  # road-wheel steer limit [rad] (hardware)
    delta_rate_max: float = math.radians(20.0)  # steer rate limit [rad/s] (hardware)
    h_cg: float = 0.55  # CG height [m], only for optional longitudinal weight transfer
    drag_coeff: float = 0.0  # aerodynamic drag F = drag_coeff * ux^2 [N s^2/m^2]
    rolling_resistance: float = 0.0  # rolling resistance force [N]

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if f.name in ("drag_coeff", "rolling_resistance"):
                check_nonnegative("VehicleParams", f.name, value)
            else:
                check_positive("VehicleParams", f.name, value)
            object.__setattr__(self, f.name, float(value))  # numpy scalars -> plain float
        if self.delta_max >= math.pi / 2:
            raise ValueError(f"VehicleParams.delta_max must be < pi/2 rad, got {self.delta_max}")

    @property
    def wheelbase(self) -> float:
        """``L = a + b`` [m]."""
        return self.a + self.b

    @property
    def understeer_gradient(self) -> float:
        """Linear understeer gradient ``K = m (b/(L cf) - a/(L cr))`` [rad/(m/s^2)]."""
        m, a, b, L = self.mass, self.a, self.b, self.wheelbase
        return m * (b / (L * self.cf) - a / (L * self.cr))

    def steer_window(self, delta_prev: float, dt: float) -> tuple[float, float]:
        """The steer angles reachable in ``dt`` from ``delta_prev`` within the rate and angle limits.

        The one statement of the steering limits that the QP's bound on ``delta^0`` and the
        controller's clamp of its command stream share.

        Parameters
        ----------
        delta_prev : float
            Steer the move starts from [rad].
        dt : float
            Time the move may take [s].

        Returns
        -------
        (float, float)
            Lower and upper steer [rad]. From outside the angle limits, more than one move away,
            both are the nearest limit (the move goes toward it as fast as allowed).
        """
        dmax = self.delta_max
        step = self.delta_rate_max * dt
        lo = max(-dmax, delta_prev - step)
        hi = min(dmax, delta_prev + step)
        if lo > hi:
            lo = hi = min(max(delta_prev, -dmax), dmax)
        return lo, hi


@dataclass(frozen=True)
class PlantOptions:
    """Modelling options of the plant and of the prediction model's tire forces.

    The defaults are the plant of docs/design.md ("Physics") exactly (single-mu Fiala, static loads, exact path
    kinematics, no derating). ``model = "commonroad-std"`` makes the closed loop drive
    commonroad-vehicle-models' single-track drift model instead (:mod:`cmpc.sim.std_plant`;
    docs/design.md, "CommonRoad"), with the rest of its parameters from the CommonRoad vehicle
    ``commonroad_vehicle``; the Fiala options above then apply to the prediction model only.
    """

    sliding_ratio: float = 1.0  # mu_s / mu of the Fiala model [-]
    friction_circle: bool = False  # derate the front (drive) axle by fx
    weight_transfer: bool = False  # longitudinal load transfer with h_cg
    small_angle_kinematics: bool = False  # paper (2a)-(2c) instead of the exact kinematics
    model: str = "cmpc"  # the closed loop's plant: one of PLANT_MODELS
    commonroad_vehicle: int = 2  # CommonRoad vehicle id (1-3) for the std plant's other parameters

    def __post_init__(self) -> None:
        if self.model not in PLANT_MODELS:
            raise ValueError(f"PlantOptions.model must be one of {PLANT_MODELS}, got {self.model!r}")
        v = self.commonroad_vehicle
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v not in (1, 2, 3):
            raise ValueError(f"PlantOptions.commonroad_vehicle must be 1, 2 or 3 (Ford Escort, BMW 320i, "
                             f"VW Vanagon), got {v!r}")
        object.__setattr__(self, "commonroad_vehicle", int(v))
        r = self.sliding_ratio
        if not is_real(r) or not math.isfinite(r) or not 0.0 < r <= 1.0:
            raise ValueError(f"PlantOptions.sliding_ratio must be in (0, 1], got {r!r}")
        for name in ("friction_circle", "weight_transfer", "small_angle_kinematics"):
            value = getattr(self, name)
            if not isinstance(value, (bool, np.bool_)):
                raise ValueError(f"PlantOptions.{name} must be a bool, got {value!r}")


DEFAULT_OPTIONS = PlantOptions()


def normal_loads(
    params: VehicleParams, fx: ArrayLike = 0.0, options: PlantOptions = DEFAULT_OPTIONS
) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear axle normal loads [N]: static, plus longitudinal transfer if enabled.

    Parameters
    ----------
    params : VehicleParams
    fx : array_like, optional
        Longitudinal force [N]; shifts load to the rear when ``options`` enables the transfer.
    options : PlantOptions
    """
    m, a, b, L = params.mass, params.a, params.b, params.wheelbase
    fzf = np.full(np.shape(fx), m * GRAVITY * b / L)
    fzr = np.full(np.shape(fx), m * GRAVITY * a / L)
    if options.weight_transfer:
        shift = params.h_cg * np.asarray(fx, dtype=float) / L
        fzf, fzr = fzf - shift, fzr + shift
    return fzf, fzr


def slip_angles(
    uy: ArrayLike, r: ArrayLike, ux: ArrayLike, delta: ArrayLike, params: VehicleParams
) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear slip angles [rad], paper eqs. (3a)-(3b), with the standstill guard.

    Parameters
    ----------
    uy, r, ux : array_like
        Lateral speed [m/s], yaw rate [rad/s], longitudinal speed [m/s] (floored at
        ``SLIP_MIN_SPEED`` in the denominators).
    delta : array_like
        Road-wheel steer [rad].
    params : VehicleParams
    """
    ux_safe = np.maximum(np.asarray(ux, dtype=float), SLIP_MIN_SPEED)
    alpha_f = np.arctan((np.asarray(uy) + params.a * np.asarray(r)) / ux_safe) - delta
    alpha_r = np.arctan((np.asarray(uy) - params.b * np.asarray(r)) / ux_safe)
    return alpha_f, alpha_r


def axle_forces(
    state: ArrayLike,
    delta: ArrayLike,
    fx: ArrayLike,
    params: VehicleParams,
    mu_f: ArrayLike,
    mu_r: ArrayLike,
    options: PlantOptions = DEFAULT_OPTIONS,
) -> tuple[np.ndarray, np.ndarray]:
    """Front and rear lateral axle forces ``(Fyf, Fyr)`` [N] of the Fiala model.

    Parameters
    ----------
    state : array_like, shape (..., 6)
        ``[s, e, dpsi, ux, uy, r]``.
    delta, fx : array_like
        Road-wheel steer [rad] and longitudinal (front, drive) force [N].
    params : VehicleParams
    mu_f, mu_r : array_like
        Friction under the front and rear axle [-].
    options : PlantOptions
    """
    state = np.asarray(state, dtype=float)
    ux, uy, r = state[..., 3], state[..., 4], state[..., 5]
    alpha_f, alpha_r = slip_angles(uy, r, ux, delta, params)
    fzf, fzr = normal_loads(params, fx, options)
    mu_f = np.asarray(mu_f, dtype=float)
    mu_r = np.asarray(mu_r, dtype=float)
    ratio = options.sliding_ratio
    fx_front = fx if options.friction_circle else 0.0
    fyf = fiala(alpha_f, mu_f, fzf, params.cf, mu_s=mu_f * ratio, fx=fx_front)
    fyr = fiala(alpha_r, mu_r, fzr, params.cr, mu_s=mu_r * ratio)
    return fyf, fyr


def progress_rate(
    e: ArrayLike, dpsi: ArrayLike, ux: ArrayLike, uy: ArrayLike, kappa: ArrayLike
) -> np.ndarray:
    """Exact progress rate ``ds/dt = (ux cos dpsi - uy sin dpsi) / (1 - kappa e)`` [m/s].

    Parameters
    ----------
    e, dpsi, ux, uy : array_like
        Lateral offset [m], heading error [rad], speeds [m/s].
    kappa : array_like
        Path curvature [1/m]; ``1 - kappa e`` is floored at ``KINEMATIC_MIN_DENOM``.
    """
    denom = np.maximum(1.0 - np.asarray(kappa) * np.asarray(e), KINEMATIC_MIN_DENOM)
    return (ux * np.cos(dpsi) - uy * np.sin(dpsi)) / denom


def derivatives_axles(
    state: ArrayLike,
    delta: ArrayLike,
    fx: ArrayLike,
    params: VehicleParams,
    mu_f: ArrayLike,
    mu_r: ArrayLike,
    kappa: ArrayLike,
    options: PlantOptions = DEFAULT_OPTIONS,
) -> np.ndarray:
    """Plant derivative with a separate friction coefficient under each axle.

    Parameters
    ----------
    state : array_like, shape (..., 6)
        ``[s, e, dpsi, ux, uy, r]``.
    delta, fx : array_like, shape (...)
        Road-wheel steer [rad] and longitudinal (front, drive) force [N].
    params : VehicleParams
    mu_f, mu_r : array_like, shape (...)
        Friction under the front and rear axle [-].
    kappa : array_like, shape (...)
        Path curvature at the vehicle's progress [1/m].
    options : PlantOptions
        Tire and load refinements (sliding friction, friction circle, load transfer).

    Returns
    -------
    ndarray, shape (..., 6)
    """
    state = np.asarray(state, dtype=float)
    e, dpsi, ux, uy, r = (state[..., i] for i in range(1, 6))
    fyf, fyr = axle_forces(state, delta, fx, params, mu_f, mu_r, options)
    if options.small_angle_kinematics:
        ds = ux - uy * dpsi
        de = uy + ux * dpsi
        ddpsi = r - kappa * ux
    else:
        ds = progress_rate(e, dpsi, ux, uy, kappa)
        de = ux * np.sin(dpsi) + uy * np.cos(dpsi)
        ddpsi = r - kappa * ds
    resist = params.drag_coeff * ux * np.abs(ux) + params.rolling_resistance * np.tanh(ux / 0.1)
    dux = (fx - resist) / params.mass + r * uy  # paper (2d)
    duy = (fyf + fyr) / params.mass - r * ux  # paper (2e)
    dr = (params.a * fyf - params.b * fyr) / params.yaw_inertia  # paper (2f)
    return np.stack(np.broadcast_arrays(ds, de, ddpsi, dux, duy, dr), axis=-1)


def derivatives(
    state: ArrayLike,
    delta: ArrayLike,
    fx: ArrayLike,
    params: VehicleParams,
    mu: ArrayLike,
    kappa: ArrayLike,
) -> np.ndarray:
    """d/dt of ``[s, e, dpsi, ux, uy, r]``: the plant with one friction coefficient.

    The equations are those of docs/design.md, "Physics".

    Single-mu Fiala tires, static normal loads, exact path kinematics, no derating.

    Parameters
    ----------
    state : array_like, shape (..., 6)
        ``[s, e, dpsi, ux, uy, r]``.
    delta, fx : array_like, shape (...)
        Road-wheel steer [rad] and longitudinal (front, drive) force [N].
    params : VehicleParams
    mu : array_like, shape (...)
        Friction under both axles [-].
    kappa : array_like, shape (...)
        Path curvature at the vehicle's progress [1/m].

    Returns
    -------
    ndarray, shape (..., 6)
        See :func:`derivatives_axles` for the options this form leaves at their defaults.
    """
    return derivatives_axles(state, delta, fx, params, mu, mu, kappa)
