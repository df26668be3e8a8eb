"""A plant cmpc was not designed on: commonroad-vehicle-models' single-track drift model (``std``).

``[plant] model = "commonroad-std"`` makes the closed loop drive this plant instead of
:class:`cmpc.sim.plant.Plant`. The equations are the package's own
(``vehiclemodels.vehicle_dynamics_std``: Pacejka tires with combined slip, wheel spin dynamics,
longitudinal load transfer), called unchanged; this module only maps cmpc's scenario onto it and
its state back onto the path (docs/design.md, "CommonRoad"):

- **Vehicle.** Mass, yaw inertia and the axle distances ``a``, ``b`` come from the scenario's
  :class:`~cmpc.physics.vehicle.VehicleParams`; the steer limits from its ``delta_max`` and
  ``delta_rate_max``. Everything else (tire file, wheel radius and inertia, sprung-mass CG
  height for the load transfer, brake split, acceleration limits) is the CommonRoad vehicle
  ``PlantOptions.commonroad_vehicle`` (1 Ford Escort, 2 BMW 320i, 3 VW Vanagon), except the drive
  split: the engine torque goes to the front axle (``T_se = 1``), as on cmpc's front-driven
  vehicle.
- **Friction.** The package's vehicles share one tire file whose peak lateral friction is
  ``p_dy1`` (1.0489). A surface of friction ``mu`` scales ``p_dx1`` and ``p_dy1`` by
  ``mu / MU_REF`` with ``MU_REF`` the file's ``p_dy1``: the pure-slip lateral peak becomes
  ``mu F_z``, the longitudinal one ``mu F_z p_dx1/p_dy1``, and the slopes at zero slip
  (``p_ky1 F_z``, ``p_kx1 F_z``) do not change, so the peak slip shrinks with ``mu`` as in cmpc's
  Fiala tire. The model has one tire for both axles, so each step uses one friction: the
  load-weighted mean ``(b mu_f + a mu_r) / L`` of the surface under the two axles (the total
  lateral capacity is right; while the axles straddle a patch edge, the split between them is
  not).
- **Inputs.** The model takes the steering velocity and a longitudinal acceleration. Over each
  plant step the steering velocity is the one that brings the model's steer to the actuator's
  output at the end of the step; the acceleration is cmpc's speed law
  (:func:`cmpc.physics.speed.longitudinal_force`) net of the resistances, over the mass.
- **State.** The model's ``[x, y, delta, v, psi, r, beta, omega_f, omega_r]`` maps to cmpc's
  ``[s, e, dpsi, ux, uy, r]`` by projecting ``(x, y)`` on the path, ``dpsi = psi - psi_path(s)``,
  ``ux = v cos beta``, ``uy = v sin beta``.
- **Integration.** RK4 with substeps of at most ``MAX_SUBSTEP`` (0.5 ms): the wheel-spin mode is
  stiff (its rate is about ``R_w^2 p_kx1 F_z / (I_y_w v)``, 3100 /s for the front wheel of cmpc's
  default car at 5 m/s), and RK4's stability limit of 2.8/rate is 0.9 ms there.

commonroad-vehicle-models is an optional dependency (the ``commonroad`` extra); it is imported
when a plant is made, not with this module.
"""

from __future__ import annotations

import copy
import math

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_real
from cmpc.physics.road import Road
from cmpc.physics.speed import SpeedProfile, longitudinal_force
from cmpc.physics.vehicle import PlantOptions, VehicleParams
from cmpc.sim.plant import plant_state, surface_under_axles

__all__ = ["StdPlant", "MAX_SUBSTEP", "MU_REF", "std_parameters", "import_vehiclemodels"]

MAX_SUBSTEP = 5e-4  # [s] longest RK4 substep of the std model (its wheel-spin mode is stiff)
MU_REF = 1.0489  # [-] the package's tire file's p_dy1, its peak lateral friction (checked at load)
FRONT_DRIVE = 1.0  # T_se: share of the engine torque on the front axle (cmpc's vehicle is front-driven)


def import_vehiclemodels():
    """The ``vehiclemodels`` package, or an ImportError that says which extra to install."""
    try:
        import vehiclemodels.vehicle_dynamics_std as std
        from vehiclemodels.vehicle_parameters import setup_vehicle_parameters
    except ImportError as exc:
        raise ImportError(
            "[plant] model = \"commonroad-std\" needs commonroad-vehicle-models: "
            "pip install 'cmpc[commonroad]'"
        ) from exc
    return std, setup_vehicle_parameters


def std_parameters(params: VehicleParams, vehicle_id: int = 2):
    """The std model's parameters for cmpc's vehicle: CommonRoad vehicle ``vehicle_id``, remapped.

    Parameters
    ----------
    params : VehicleParams
        Supplies mass, yaw inertia, ``a``, ``b`` and the steer limits.
    vehicle_id : int
        CommonRoad vehicle (1, 2 or 3) for everything else.

    Returns
    -------
    vehiclemodels.vehicle_parameters.VehicleParameters
        A new object; the tire's ``p_dy1`` is checked to be ``MU_REF``.
    """
    _, setup = import_vehiclemodels()
    p = setup(vehicle_id=vehicle_id)
    if not math.isclose(p.tire.p_dy1, MU_REF, rel_tol=1e-6):
        raise ValueError(f"commonroad-vehicle-models' tire file has p_dy1 = {p.tire.p_dy1}, cmpc's "
                         f"friction mapping assumes {MU_REF}; this version is not supported")
    p.m, p.I_z, p.a, p.b = params.mass, params.yaw_inertia, params.a, params.b
    p.steering.min, p.steering.max = -params.delta_max, params.delta_max
    p.steering.v_min, p.steering.v_max = -params.delta_rate_max, params.delta_rate_max
    p.T_se = FRONT_DRIVE
    return p


class StdPlant:
    """commonroad-vehicle-models' ``std`` model driving along cmpc's road (the same interface as :class:`cmpc.sim.plant.Plant`).

    Parameters
    ----------
    params : VehicleParams
    road : Road
        Path (for the state mapping) and surface map (friction under the axles).
    speed : SpeedProfile
        Target speed of the longitudinal law.
    state : array_like, shape (6,)
        Initial ``[s, e, dpsi, ux, uy, r]``; the wheels start rolling without slip.
    options : PlantOptions, optional
        ``commonroad_vehicle`` selects the CommonRoad vehicle for the parameters cmpc lacks.
    friction_scale : float, optional
        Factor on the surface map's friction (a fault); > 0.

    Attributes
    ----------
    std_state : list of float
        The model's 9 states ``[x, y, delta, v, psi, r, beta, omega_f, omega_r]``.
    """

    def __init__(
        self,
        params: VehicleParams,
        road: Road,
        speed: SpeedProfile,
        state: ArrayLike,
        *,
        options: PlantOptions | None = None,
        friction_scale: float = 1.0,
    ):
        state = plant_state("StdPlant", state)
        self.friction_scale = check_real("StdPlant", "friction_scale", friction_scale, gt=0)
        options = options or PlantOptions(model="commonroad-std")
        self._std, _ = import_vehiclemodels()
        self._base = std_parameters(params, options.commonroad_vehicle)
        self._tires: dict[float, object] = {}
        self.params, self.road, self.speed, self.options = params, road, speed, options
        s, e, dpsi, ux, uy, r = (float(v) for v in state)
        x, y, psi = (float(v) for v in road.path.to_global(s, e, dpsi))
        v = math.hypot(ux, uy)
        beta = math.atan2(uy, ux)
        rw = self._base.R_w
        self.std_state = [x, y, 0.0, v, psi, r, beta, v * math.cos(beta) / rw, v * math.cos(beta) / rw]
        self._s_hint = s
        self._cache: np.ndarray | None = state
        self.fx_command: float | None = None  # [N] the controller's, held; None: the speed law
        self.fx_applied = 0.0  # [N] the last step's longitudinal force (the model limits it itself)
        self.accel_at_start = (0.0, 0.0)  # [m/s^2] (ax, ay) where the last step started, its inputs

    # ------------------------------------------------------------------ state mapping
    @property
    def state(self) -> np.ndarray:
        """``[s, e, dpsi, ux, uy, r]`` of the model's state (a new array each step)."""
        if self._cache is None:
            self._cache = self._path_state(self.std_state)
        return self._cache

    def _path_state(self, z: list[float]) -> np.ndarray:
        x, y, _, v, psi, r, beta = z[:7]
        path = self.road.path
        s, e = path.to_path(x, y)
        s, e = float(s), float(e)
        dpsi = math.remainder(psi - float(path.heading(s)), math.tau)
        return np.array([s, e, dpsi, v * math.cos(beta), v * math.sin(beta), r])

    # ------------------------------------------------------------------ friction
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

    def model_params(self, mu: float):
        """The std parameters with the tire scaled to the friction ``mu`` (cached per value).

        Parameters
        ----------
        mu : float
            Surface friction [-], > 0.
        """
        p = self._tires.get(mu)
        if p is None:
            p = copy.deepcopy(self._base)
            p.tire.p_dx1 = self._base.tire.p_dx1 * mu / MU_REF
            p.tire.p_dy1 = self._base.tire.p_dy1 * mu / MU_REF
            if len(self._tires) > 64:
                self._tires.clear()
            self._tires[mu] = p
        return p

    def _mu(self, mu_f: float, mu_r: float) -> float:
        p = self.params
        return round((p.b * mu_f + p.a * mu_r) / p.wheelbase, 12)

    def _accel_input(self, y: np.ndarray) -> float:
        p = self.params
        fx = self.fx_command
        if fx is None:
            fx = longitudinal_force(y[0], y[3], self.speed, p)
        elif fx < 0.0 and y[3] <= 0.0:  # brakes hold a stopped car; they do not reverse it
            fx = 0.0
        self.fx_applied = fx
        resist = p.drag_coeff * y[3] * abs(y[3]) + p.rolling_resistance * math.tanh(y[3] / 0.1)
        return (fx - resist) / p.mass

    def force_now(self) -> float:
        """The longitudinal force [N] the plant would apply now: the command, or the speed law's."""
        y = self.state
        return longitudinal_force(y[0], y[3], self.speed, self.params) if self.fx_command is None \
            else self.fx_command

    # ------------------------------------------------------------------ stepping
    def accelerations(self, delta: float) -> tuple[float, float]:
        """What an accelerometer at the CG reads now: ``(ax, ay)`` in the body frame [m/s^2].

        Parameters
        ----------
        delta : float
            The applied steer [rad] (the model's own steer state is used; they agree after a step).
        """
        y = self.state
        p = self.model_params(self._mu(*self.axle_friction(y)))
        z = list(self.std_state)
        d = self._std.vehicle_dynamics_std(z, [0.0, self._accel_input(y)], p)
        v, r, beta = z[3], z[5], z[6]
        dv, dbeta = d[3], d[6]
        dux = dv * math.cos(beta) - v * math.sin(beta) * dbeta
        duy = dv * math.sin(beta) + v * math.cos(beta) * dbeta
        return dux - r * v * math.sin(beta), duy + r * v * math.cos(beta)

    def step(self, delta: float, dt: float) -> tuple[float, float]:
        """Advance by ``dt``, the model's steer moving linearly to ``delta`` over the step.

        Parameters
        ----------
        delta : float
            Steer [rad] at the end of the step (the actuator's output).
        dt : float
            Step length [s]; > 0.

        Returns
        -------
        tuple of float
            ``(mu_front, mu_rear)`` under the axles at the start of the step.
        """
        if not dt > 0:
            raise ValueError(f"StdPlant.step: dt must be > 0 s, got {dt!r}")
        y0 = self.state
        accel = self.accelerations(delta)
        mu_f, mu_r = self.axle_friction(y0)
        p = self.model_params(self._mu(mu_f, mu_r))
        u = [(float(delta) - self.std_state[2]) / dt, self._accel_input(y0)]
        f = self._std.vehicle_dynamics_std
        n = max(1, math.ceil(dt / MAX_SUBSTEP - 1e-9))
        h = dt / n
        z = np.array(self.std_state, dtype=float)

        def rhs(w: np.ndarray) -> np.ndarray:
            return np.array(f(list(w), u, p))

        for _ in range(n):
            k1 = rhs(z)
            k2 = rhs(z + 0.5 * h * k1)
            k3 = rhs(z + 0.5 * h * k2)
            k4 = rhs(z + h * k3)
            z = z + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            z[7], z[8] = max(0.0, z[7]), max(0.0, z[8])  # the model forbids negative wheel spin
        self.std_state = [float(v) for v in z]
        self._cache = None
        self.accel_at_start = accel
        return mu_f, mu_r
