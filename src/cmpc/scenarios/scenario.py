"""A closed-loop scenario: road, surface, speed, vehicle, controller set-up and simulation settings.

This is the data model only; :mod:`cmpc.scenarios` reads it from TOML files and ships the
built-in ones. Everything is a frozen, validated dataclass.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.config.controller import Contingency, ControllerConfig
from cmpc.config.faults import FaultConfig, delay_steps
from cmpc.config.sim import CONTROLLER_KINDS, SimConfig
from cmpc.physics.path import Arc, Path, Straight
from cmpc.physics.road import FrictionPatch, Road, RoadEdges, SurfaceMap
from cmpc.physics.speed import ConstantSpeed, SpeedProfile
from cmpc.physics.vehicle import PlantOptions, VehicleParams

__all__ = ["CommonRoadOrigin", "Scenario", "reference_turn", "MAX_PLANT_STEPS"]

# Plant steps one run may take: its log keeps about 100 bytes a step (200 MB here), and at the
# default 2 ms step it is 4000 s of driving, far past any scenario's need.
MAX_PLANT_STEPS = 2_000_000


def _ids(owner: str, name: str, value) -> tuple[int, ...]:
    items = tuple(value)
    for v in items:
        if isinstance(v, bool) or not isinstance(v, int) or v < 0:
            raise ValueError(f"{owner}.{name} must be CommonRoad ids (integers >= 0), got {v!r}")
    return items


@dataclass(frozen=True)
class CommonRoadOrigin:
    """Where a scenario imported from a CommonRoad file came from, and what of it cmpc did not use.

    Written as the ``[commonroad]`` table of a converted file (docs/design.md, "CommonRoad"); the
    export of a run (:mod:`cmpc.report.commonroad`) names the same scenario and planning problem.
    """

    scenario_id: str  # CommonRoad benchmark id, e.g. "ZAM_CmpcTurn-1_1_T-1"
    planning_problem_id: int
    time_step: float  # [s] the CommonRoad scenario's dt (the export's sampling)
    initial_time_step: int = 0  # the planning problem's initial time step (the export's first)
    source: str = ""  # the file it was read from
    lanelets: tuple[int, ...] = ()  # the route, in driving order
    static_obstacles: tuple[int, ...] = ()  # static obstacles that narrow the road
    static_obstacles_off_route: tuple[int, ...] = ()  # static obstacles clear of the route
    dynamic_obstacles_not_used: tuple[int, ...] = ()  # dynamic obstacles cmpc does not model yet
    fit_max_error_m: float = 0.0  # [m] largest distance of the fitted path from the route's centerline

    def __post_init__(self) -> None:
        if not isinstance(self.scenario_id, str) or not self.scenario_id:
            raise ValueError(f"CommonRoadOrigin.scenario_id must be a non-empty string, got {self.scenario_id!r}")
        if not isinstance(self.source, str):
            raise ValueError(f"CommonRoadOrigin.source must be a string, got {self.source!r}")
        pp = self.planning_problem_id
        if isinstance(pp, bool) or not isinstance(pp, int) or pp < 0:
            raise ValueError(f"CommonRoadOrigin.planning_problem_id must be an integer >= 0, got {pp!r}")
        if not isinstance(self.time_step, (int, float)) or not 0 < self.time_step <= 10:
            raise ValueError(f"CommonRoadOrigin.time_step must be in (0, 10] s, got {self.time_step!r}")
        object.__setattr__(self, "time_step", float(self.time_step))
        k0 = self.initial_time_step
        if isinstance(k0, bool) or not isinstance(k0, int) or k0 < 0:
            raise ValueError(f"CommonRoadOrigin.initial_time_step must be an integer >= 0, got {k0!r}")
        e = self.fit_max_error_m
        if not isinstance(e, (int, float)) or not 0 <= e < math.inf:
            raise ValueError(f"CommonRoadOrigin.fit_max_error_m must be finite and >= 0, got {e!r}")
        object.__setattr__(self, "fit_max_error_m", float(e))
        for name in ("lanelets", "static_obstacles", "static_obstacles_off_route", "dynamic_obstacles_not_used"):
            object.__setattr__(self, name, _ids("CommonRoadOrigin", name, getattr(self, name)))


@dataclass(frozen=True)
class Scenario:
    """Everything one closed-loop run needs, apart from the choice DMPC/CMPC.

    ``controller`` holds the CMPC set-up (its contingencies); :meth:`controller_config` gives the
    DMPC baseline by dropping them. ``faults`` lists the faults a run injects (measurement,
    solver, actuator delay, plant friction; :mod:`cmpc.config.faults`); the default injects none.
    ``pedestrians`` and ``lead`` are the other road users, as the plant knows them
    (:mod:`cmpc.config.actors`); the controller sees them only as a car would.
    """

    name: str
    road: Road
    speed: SpeedProfile
    controller: ControllerConfig = field(default_factory=ControllerConfig)
    vehicle: VehicleParams = field(default_factory=VehicleParams)
    plant: PlantOptions = field(default_factory=PlantOptions)
    sim: SimConfig = field(default_factory=SimConfig)
    faults: FaultConfig = field(default_factory=FaultConfig)
    commonroad: CommonRoadOrigin | None = None  # set when the scenario was read from a CommonRoad file
    pedestrians: tuple[Pedestrian, ...] = ()
    lead: LeadVehicle | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "pedestrians", tuple(self.pedestrians))
        for p in self.pedestrians:
            if not isinstance(p, Pedestrian):
                raise ValueError(f"Scenario.pedestrians must hold Pedestrian objects, got {p!r}")
        if self.lead is not None and not isinstance(self.lead, LeadVehicle):
            raise ValueError(f"Scenario.lead must be a LeadVehicle or None, got {self.lead!r}")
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
        if self.commonroad is not None and not isinstance(self.commonroad, CommonRoadOrigin):
            raise ValueError(f"Scenario.commonroad must be a CommonRoadOrigin or None, got {self.commonroad!r}")
        delay_steps(self.faults.actuator_delay, self.controller.control_period)  # whole periods
        edges = self.road.edges
        if not edges.left - edges.right > self.vehicle.width:
            raise ValueError(f"the road (edges {edges.right:g} to {edges.left:g} m) must be wider than the vehicle "
                             f"({self.vehicle.width:g} m)")
        lo, hi = float(edges.right_at(0.0)), float(edges.left_at(0.0))
        if not lo < self.sim.e0 < hi:
            raise ValueError(f"simulation.e0 ({self.sim.e0:g} m) must start the car between the road's edges "
                             f"({lo:g} to {hi:g} m at s = 0)")
        self._check_run_size()

    def _check_run_size(self) -> None:
        """A run this scenario asks for fits in memory and time: at most :data:`MAX_PLANT_STEPS`
        plant steps, a control period of at least one plant step, and a horizon rule that stays
        within :data:`cmpc.config.controller.MAX_RULE_STAGES` (ValueError otherwise)."""
        period, dt = self.controller.control_period, self.sim.dt_plant
        if period < dt * (1.0 - 1e-9):
            raise ValueError(f"controller.control_period ({period:g} s) must be at least one plant step "
                             f"(simulation.dt_plant {dt:g} s)")
        substeps = max(1, int(round(period / dt)))
        t_max = self.t_max
        if not math.isfinite(t_max):
            raise ValueError(f"the run's time limit must be finite, got {t_max!r}")
        steps = math.ceil(t_max / period) * substeps
        if steps > MAX_PLANT_STEPS:
            raise ValueError(
                f"a run of up to {t_max:.6g} s at a plant step of {period / substeps:g} s is {steps:.3g} plant "
                f"steps, more than {MAX_PLANT_STEPS:,}: set a shorter simulation.t_max, a larger "
                f"simulation.dt_plant, or a higher speed")
        self.controller.with_preview_along(self.speed, self.road.path.length)  # raises where the rule is too long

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
