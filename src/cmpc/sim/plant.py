"""The plant: the nonlinear single-track vehicle on the road, integrated by RK4.

The vehicle model is :func:`cmpc.physics.vehicle.derivatives_axles` (the paper's (2a)-(2f) with
Fiala tires, (3a)-(3b), and the exact path kinematics; docs/design.md, "Physics"). Friction comes
from the road's surface map under each axle, the axle position approximated as
``(s + a cos dpsi, e + a sin dpsi)`` for the front and ``(s - b cos dpsi, e - b sin dpsi)`` for the
rear (the error is second order in ``a kappa``). The longitudinal force is the controller's
command when it gives one (:attr:`Plant.fx_command`, the longitudinal MPC), else the
feedforward-feedback speed law :func:`cmpc.physics.speed.longitudinal_force`. Friction and
longitudinal force are evaluated at the start of each step and held over it; the path curvature
is evaluated at every RK4 stage.

With ``PlantOptions.friction_circle`` each axle carries its share of the force (drive on the front
axle; braking split ``brake_front_fraction`` front, the rest rear), clipped to ``mu Fz`` of that
axle, and its lateral capacity is what the circle leaves, ``sqrt((mu Fz)^2 - Fx^2)``
(:func:`axle_longitudinal_forces`). Without it the whole force acts with no limit and no
derating (the paper's plant). Brakes never drive the car backwards: a braking force that would
reverse ``ux`` within the step is cut to the one that stops it.

The step runs in C where the extension ``cmpc.sim._plant`` is built (:mod:`cmpc.sim.plant_kernel`;
docs/design.md, "The plant in C"), the same arithmetic as the numpy code here.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_real
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile, longitudinal_force
from cmpc.physics.tire import _MIN_CAPACITY, fiala
from cmpc.physics.vehicle import (
    DEFAULT_OPTIONS,
    KINEMATIC_MIN_DENOM,
    SLIP_MIN_SPEED,
    STATE_NAMES,
    PlantOptions,
    VehicleParams,
    derivatives_axles,
    normal_loads,
    progress_rate,
    slip_angles,
)
from cmpc.sim.plant_kernel import rk4 as _rk4_kernel

__all__ = [
    "Plant",
    "plant_state",
    "rk4_step",
    "surface_under_axles",
    "axle_longitudinal_forces",
    "derivatives_split",
]


def rk4_step(f: Callable[[np.ndarray], np.ndarray], y: np.ndarray, h: float) -> np.ndarray:
    """One classical Runge-Kutta step of the autonomous ODE ``dy/dt = f(y)``.

    Parameters
    ----------
    f : callable
        ``f(y) -> dy/dt``, same shape as ``y``.
    y : ndarray
        State at the start of the step.
    h : float
        Step length.

    Returns
    -------
    ndarray
        State after the step (a new array).
    """
    k1 = f(y)
    k2 = f(y + 0.5 * h * k1)
    k3 = f(y + 0.5 * h * k2)
    k4 = f(y + h * k3)
    return y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def plant_state(owner: str, state: ArrayLike) -> np.ndarray:
    """``state`` as a new array of the 6 path-frame states, or a ValueError naming ``owner``.

    Parameters
    ----------
    owner : str
        The class that is given the state (for the message).
    state : array_like
        ``[s, e, dpsi, ux, uy, r]``.
    """
    state = np.array(state, dtype=float)
    if state.shape != (len(STATE_NAMES),) or not np.all(np.isfinite(state)):
        raise ValueError(f"{owner}.state must be 6 finite numbers {list(STATE_NAMES)}, got {state!r}")
    return state


def surface_under_axles(road: Road, params: VehicleParams, state: np.ndarray) -> tuple[float, float]:
    """The surface map's friction under the front and the rear axle (module docstring).

    Parameters
    ----------
    road : Road
    params : VehicleParams
    state : ndarray, shape (6,)
        ``[s, e, dpsi, ux, uy, r]``.

    Returns
    -------
    tuple of float
        ``(mu_front, mu_rear)``.
    """
    s, e, dpsi = float(state[0]), float(state[1]), float(state[2])
    c, sn = math.cos(dpsi), math.sin(dpsi)
    surface = road.surface
    return surface.mu_point(s + params.a * c, e + params.a * sn), surface.mu_point(s - params.b * c, e - params.b * sn)


def axle_longitudinal_forces(
    fx: float, mu_f: float, mu_r: float, fz_f: float, fz_r: float, brake_front_fraction: float
) -> tuple[float, float]:
    """The force on each axle: drive on the front, braking split, each clipped to ``mu Fz``.

    Parameters
    ----------
    fx : float
        Total longitudinal force [N] (> 0 drives, < 0 brakes).
    mu_f, mu_r : float
        Friction under the front and the rear axle [-].
    fz_f, fz_r : float
        Normal loads of the axles [N].
    brake_front_fraction : float
        Share of a braking force on the front axle, in [0, 1].

    Returns
    -------
    tuple of float
        ``(fx_front, fx_rear)`` [N].
    """
    if fx >= 0.0:
        front, rear = fx, 0.0
    else:
        front, rear = brake_front_fraction * fx, (1.0 - brake_front_fraction) * fx
    cap_f, cap_r = mu_f * fz_f, mu_r * fz_r
    return min(max(front, -cap_f), cap_f), min(max(rear, -cap_r), cap_r)


def derivatives_split(
    state: np.ndarray,
    delta: float,
    fx_axles: tuple[float, float],
    params: VehicleParams,
    mu_f: float,
    mu_r: float,
    kappa: float,
    options: PlantOptions,
) -> np.ndarray:
    """The plant's derivative with a longitudinal force on each axle, each derating its own tire.

    :func:`cmpc.physics.vehicle.derivatives_axles` with the front-only derating replaced by the
    friction circle of both axles (module docstring).

    Parameters
    ----------
    state : ndarray, shape (6,)
        ``[s, e, dpsi, ux, uy, r]``.
    delta : float
        Road-wheel steer [rad].
    fx_axles : tuple of float
        ``(fx_front, fx_rear)`` [N] (:func:`axle_longitudinal_forces`).
    params : VehicleParams
    mu_f, mu_r : float
        Friction under the front and the rear axle [-].
    kappa : float
        Path curvature at the car's progress [1/m].
    options : PlantOptions
        Sliding ratio, load transfer and kinematics options.

    Returns
    -------
    ndarray, shape (6,)
    """
    e, dpsi, ux, uy, r = state[1], state[2], state[3], state[4], state[5]
    fxf, fxr = fx_axles
    fx = fxf + fxr
    alpha_f, alpha_r = slip_angles(uy, r, ux, delta, params)
    fzf, fzr = normal_loads(params, fx, options)
    ratio = options.sliding_ratio
    fyf = float(fiala(alpha_f, mu_f, fzf, params.cf, mu_s=mu_f * ratio, fx=fxf))
    fyr = float(fiala(alpha_r, mu_r, fzr, params.cr, mu_s=mu_r * ratio, fx=fxr))
    if options.small_angle_kinematics:
        ds = ux - uy * dpsi
        de = uy + ux * dpsi
        ddpsi = r - kappa * ux
    else:
        ds = float(progress_rate(e, dpsi, ux, uy, kappa))
        de = ux * math.sin(dpsi) + uy * math.cos(dpsi)
        ddpsi = r - kappa * ds
    resist = params.drag_coeff * ux * abs(ux) + params.rolling_resistance * math.tanh(ux / 0.1)
    dux = (fx - resist) / params.mass + r * uy  # paper (2d)
    duy = (fyf + fyr) / params.mass - r * ux  # paper (2e)
    dr = (params.a * fyf - params.b * fyr) / params.yaw_inertia  # paper (2f)
    return np.array([ds, de, ddpsi, dux, duy, dr])


class Plant:
    """The vehicle the controller drives: its state, and one integration step at a time.

    Parameters
    ----------
    params : VehicleParams
    road : Road
        Path (curvature for the kinematics) and surface map (friction under each axle).
    speed : SpeedProfile
        Target speed the longitudinal law tracks.
    state : array_like, shape (6,)
        Initial state ``[s, e, dpsi, ux, uy, r]`` (finite).
    options : PlantOptions, optional
        Tire and kinematics options of the plant.
    friction_scale : float, optional
        Factor on the surface map's friction (a fault: the road is slicker than mapped); > 0.
    brake_front_fraction : float, optional
        Share of a braking force on the front axle, in [0, 1] (with the friction circle).

    Attributes
    ----------
    state : ndarray, shape (6,)
        The current state; each :meth:`step` replaces it with a new array.
    fx_command : float or None
        The controller's longitudinal force command [N], held until changed; None: the speed law.
    fx_applied : float
        The total longitudinal force of the last step [N], after the friction and the brakes' stop.
    accel_at_start : tuple of float
        ``(ax, ay)`` [m/s^2] at the state the last step started from, with that step's inputs
        (its first RK4 stage: no extra evaluation).
    """

    def __init__(
        self,
        params: VehicleParams,
        road: Road,
        speed: SpeedProfile,
        state: ArrayLike,
        *,
        options: PlantOptions = DEFAULT_OPTIONS,
        friction_scale: float = 1.0,
        brake_front_fraction: float = 0.6,
    ):
        state = plant_state("Plant", state)
        self.friction_scale = check_real("Plant", "friction_scale", friction_scale, gt=0)
        self.brake_front_fraction = check_real("Plant", "brake_front_fraction", brake_front_fraction,
                                               ge=0, le=1)
        self.params = params
        self.road = road
        self.speed = speed
        self.options = options
        self.state = state
        self.fx_command: float | None = None
        self.fx_applied = 0.0
        self.accel_at_start = (0.0, 0.0)
        self._kernel = None if _rk4_kernel is None else _KernelTables(params, road, options)

    def _forces(self, y: np.ndarray, mu_f: float, mu_r: float, dt: float | None) -> tuple[float, float]:
        """``(fx_front, fx_rear)`` at state ``y``: the command or the law, limited (module docstring)."""
        fx = self.fx_command
        if fx is None:
            fx = longitudinal_force(y[0], y[3], self.speed, self.params)
        if fx < 0.0 and y[3] <= 0.0:  # brakes hold a standing car; they do not reverse it
            fx = 0.0
        elif fx < 0.0 and dt is not None:  # nor within a step
            fx = max(fx, -self.params.mass * float(y[3]) / dt)
        if not self.options.friction_circle:
            return fx, 0.0
        fzf, fzr = normal_loads(self.params, fx, self.options)
        return axle_longitudinal_forces(fx, mu_f, mu_r, float(fzf), float(fzr), self.brake_front_fraction)

    def force_now(self) -> float:
        """The total longitudinal force [N] the plant would apply at its current state."""
        mu_f, mu_r = self.axle_friction()
        front, rear = self._forces(self.state, mu_f, mu_r, None)
        return front + rear

    def _derivative(self, y, delta, forces, mu_f, mu_r, kappa):
        if self.options.friction_circle:
            return derivatives_split(y, delta, forces, self.params, mu_f, mu_r, kappa, self.options)
        return derivatives_axles(y, delta, forces[0], self.params, mu_f, mu_r, kappa, self.options)

    def axle_friction(self, state: np.ndarray | None = None) -> tuple[float, float]:
        """Friction under the front and the rear axle: the surface map's, times the scale.

        Parameters
        ----------
        state : ndarray, shape (6,), optional
            Where to evaluate it; the current state by default.

        Returns
        -------
        tuple of float
            ``(mu_front, mu_rear)``.
        """
        mu_f, mu_r = surface_under_axles(self.road, self.params, self.state if state is None else state)
        return mu_f * self.friction_scale, mu_r * self.friction_scale

    def accelerations(self, delta: float) -> tuple[float, float]:
        """What an accelerometer at the CG reads now: ``(ax, ay)`` in the body frame [m/s^2].

        ``ax = dux/dt - r uy = fx/m`` and ``ay = duy/dt + r ux = (Fyf + Fyr)/m`` (2d, 2e).

        Parameters
        ----------
        delta : float
            The applied steer [rad].
        """
        y = self.state
        mu_f, mu_r = self.axle_friction(y)
        forces = self._forces(y, mu_f, mu_r, None)
        kappa = float(self.road.path.curvature(y[0]))
        d = self._derivative(y, delta, forces, mu_f, mu_r, kappa)
        return float(d[3] - y[5] * y[4]), float(d[4] + y[5] * y[3])

    def step(self, delta: float, dt: float) -> tuple[float, float]:
        """Advance the state by ``dt`` with the road-wheel steer ``delta`` held.

        Parameters
        ----------
        delta : float
            Applied steer [rad] over the step.
        dt : float
            Step length [s]; > 0.

        Returns
        -------
        tuple of float
            ``(mu_front, mu_rear)`` the step used (evaluated at its start).
        """
        if not dt > 0:
            raise ValueError(f"Plant.step: dt must be > 0 s, got {dt!r}")
        y0 = self.state
        mu_f, mu_r = self.axle_friction(y0)
        forces = self._forces(y0, mu_f, mu_r, dt)
        if self._kernel is not None:
            y1, k1 = self._kernel.step(y0, delta, forces, mu_f, mu_r, dt)
        else:
            y1, k1 = self._step_numpy(y0, delta, forces, mu_f, mu_r, dt)
        if forces[0] + forces[1] < 0.0 and y1[3] < 0.0:  # braked to a stop within the step
            y1[3] = 0.0
        self.state = y1
        self.fx_applied = forces[0] + forces[1]
        self.accel_at_start = (float(k1[3] - y0[5] * y0[4]), float(k1[4] + y0[5] * y0[3]))
        return mu_f, mu_r

    def _step_numpy(self, y0, delta, forces, mu_f, mu_r, dt):
        """The RK4 step in numpy: ``(state after dt, first stage's derivative)``."""
        path = self.road.path

        def f(y):
            return self._derivative(y, delta, forces, mu_f, mu_r, float(path.curvature(y[0])))

        k1 = f(y0)  # rk4_step written out, to keep its first stage: the accelerations at y0
        k2 = f(y0 + 0.5 * dt * k1)
        k3 = f(y0 + 0.5 * dt * k2)
        k4 = f(y0 + dt * k3)
        return y0 + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4), k1


class _KernelTables:
    """What the C step (:func:`cmpc.sim.plant_kernel.rk4`) reads besides the state: the vehicle's
    parameters, the options' flags and the path's curvature tables, packed once per plant."""

    def __init__(self, params: VehicleParams, road: Road, options: PlantOptions):
        fzf, fzr = normal_loads(params)  # the static loads; the C step adds the transfer
        self.prm = np.array([params.a, params.b, params.mass, params.yaw_inertia, params.cf, params.cr,
                             float(fzf), float(fzr), params.h_cg, params.wheelbase, params.drag_coeff,
                             params.rolling_resistance, options.sliding_ratio, SLIP_MIN_SPEED, KINEMATIC_MIN_DENOM,
                             _MIN_CAPACITY])
        self.flags = (1 if options.friction_circle else 0) | (2 if options.small_angle_kinematics else 0) | (
            4 if options.weight_transfer else 0)
        self.tables = tuple(np.ascontiguousarray(t, dtype=float) for t in road.path.curvature_pieces())
        self.u = np.empty(6)

    def step(self, y0, delta, forces, mu_f, mu_r, dt):
        """``(state after dt, first stage's derivative)``, as :meth:`Plant._step_numpy` returns them."""
        u = self.u
        u[0], u[1], u[2], u[3], u[4], u[5] = delta, forces[0], forces[1], mu_f, mu_r, dt
        out = np.empty(12)
        _rk4_kernel(np.ascontiguousarray(y0, dtype=float), u, self.prm, *self.tables, out, self.flags)
        return out[:6], out[6:]
