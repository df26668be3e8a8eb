"""The plant: the nonlinear single-track vehicle on the road, integrated by RK4.

The vehicle model is :func:`cmpc.physics.vehicle.derivatives_axles` (the paper's (2a)-(2f) with
Fiala tires, (3a)-(3b), and the exact path kinematics; docs/design.md, "Physics"). Friction comes
from the road's surface map under each axle, the axle position approximated as
``(s + a cos dpsi, e + a sin dpsi)`` for the front and ``(s - b cos dpsi, e - b sin dpsi)`` for the
rear (the error is second order in ``a kappa``). The speed is held by the feedforward-feedback law
:func:`cmpc.physics.speed.longitudinal_force`. Friction and drive force are evaluated at the start
of each step and held over it; the path curvature is evaluated at every RK4 stage.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_real
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile, longitudinal_force
from cmpc.physics.vehicle import DEFAULT_OPTIONS, STATE_NAMES, PlantOptions, VehicleParams, derivatives_axles

__all__ = ["Plant", "plant_state", "rk4_step", "surface_under_axles"]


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
    s, e, dpsi = state[0], state[1], state[2]
    c, sn = math.cos(dpsi), math.sin(dpsi)
    mu = road.surface.mu_at(
        np.array([s + params.a * c, s - params.b * c]), np.array([e + params.a * sn, e - params.b * sn])
    )
    return float(mu[0]), float(mu[1])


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

    Attributes
    ----------
    state : ndarray, shape (6,)
        The current state; each :meth:`step` replaces it with a new array.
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
    ):
        state = plant_state("Plant", state)
        self.friction_scale = check_real("Plant", "friction_scale", friction_scale, gt=0)
        self.params = params
        self.road = road
        self.speed = speed
        self.options = options
        self.state = state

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
        fx = longitudinal_force(y[0], y[3], self.speed, self.params)
        kappa = float(self.road.path.curvature(y[0]))
        d = derivatives_axles(y, delta, fx, self.params, mu_f, mu_r, kappa, self.options)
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
        fx = longitudinal_force(y0[0], y0[3], self.speed, self.params)
        params, options, path = self.params, self.options, self.road.path

        def f(y):
            kappa = float(path.curvature(y[0]))
            return derivatives_axles(y, delta, fx, params, mu_f, mu_r, kappa, options)

        self.state = rk4_step(f, y0, dt)
        return mu_f, mu_r
