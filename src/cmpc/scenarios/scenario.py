"""A closed-loop scenario: road, surface, speed, vehicle, controller set-up and simulation settings.

This is the data model only; :mod:`cmpc.scenarios` reads it from TOML files and ships the
built-in ones. Everything is a frozen, validated dataclass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.faults import FaultConfig, delay_steps
from cmpc.config.sim import CONTROLLER_KINDS, SimConfig
from cmpc.physics.path import Arc, Path, Straight
from cmpc.physics.road import FrictionPatch, Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed, SpeedProfile
from cmpc.physics.vehicle import PlantOptions, VehicleParams

__all__ = ["Scenario", "reference_turn"]


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop run needs, apart from the choice DMPC/CMPC.

    ``controller`` holds the CMPC set-up (its contingencies); :meth:`controller_config` gives the
    DMPC baseline by dropping them. ``faults`` lists the faults a run injects (measurement,
    solver, actuator delay, plant friction; :mod:`cmpc.config.faults`); the default injects none.
    """

    name: str
    road: Road
    speed: SpeedProfile
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    plant: PlantOptions = field(default_factory=PlantOptions)
    sim: SimConfig = field(default_factory=SimConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise ValueError(f"Scenario.name must be a non-empty string, got {self.name!r}")
        for fname, typ in (
            ("road", Road),
            ("controller", ControllerConfig),
            ("vehicle", VehicleParams),
            ("plant", PlantOptions),
            ("sim", SimConfig),
            ("faults", FaultConfig),
        ):
            if not isinstance(getattr(self, fname), typ):
                raise ValueError(
                    f"Scenario.{fname} must be a {typ.__name__}, got {type(getattr(self, fname)).__name__}"
                )
        delay_steps(self.faults.actuator_delay, self.controller.control_period)  # whole periods

    def controller_config(self, kind: str) -> ControllerConfig:
        """The controller of this scenario as ``"cmpc"`` (with its contingencies) or ``"dmpc"``."""
        if kind == "dmpc":
            return replace(self.controller, contingencies=(), contingency_probability=None)
        if kind == "cmpc":
            if not self.controller.contingencies:
                raise ValueError(f"scenario {self.name!r} defines no contingency; cmpc needs at least one")
            return self.controller
        raise ValueError(f"controller must be one of {CONTROLLER_KINDS}, got {kind!r}")

    @property
    def t_max(self) -> float:
        """Time limit of a run [s]."""
        if self.sim.t_max is not None:
            return self.sim.t_max
        ux = float(self.speed.ux_des(0.0))
        return 1.5 * self.road.path.length / ux + 5.0


def reference_turn(
    *,
    ice: bool,
    radius: float = 16.5,
    speed: float = 5.0,
    approach: float = 50.0,
    exit_length: float = 50.0,
    half_width: float = 3.0,
    snow_mu: float = 0.25,
    ice_mu: float = 0.10,
    name: str | None = None,
) -> Scenario:
    """The paper's left-hand 90 deg turn on snow, optionally iced.

    Ice covers the whole width and 2 m beyond both edges, from 2 m before the arc to its end
    (docs/design.md, "Reference scenarios").

    Parameters
    ----------
    ice : bool
        Lay the ice patch over the arc.
    radius : float
        Centerline radius of the arc [m] (positive: a left turn).
    speed : float
        Constant target speed [m/s].
    approach, exit_length : float
        Straight before and after the arc [m].
    half_width : float
        Road edges at ``e = +-half_width`` [m].
    snow_mu, ice_mu : float
        Friction of the road and of the patch; CMPC's nominal and contingency assume them.
    name : str, optional
        Scenario name; ``"snow_turn"`` or ``"ice_turn"`` if not given.
    """
    path = Path([Straight(approach), Arc(radius, math.pi / 2), Straight(exit_length)])
    patches = ()
    if ice:
        arc_end = approach + radius * math.pi / 2
        patches = (FrictionPatch(ice_mu, approach - 2.0, arc_end, -half_width - 2.0, half_width + 2.0),)
    road = Road(path, RoadEdges(half_width, -half_width), SurfaceMap(snow_mu, patches))
    ctrl = ControllerConfig(nominal_mu=snow_mu, contingencies=(Contingency(ice_mu, name="ice"),))
    return Scenario(
        name=name or ("ice_turn" if ice else "snow_turn"),
        road=road,
        speed=ConstantSpeed(speed),
        controller=ctrl,
    )
