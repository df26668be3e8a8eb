"""The sections of a scenario file, read key by key into the configuration's dataclasses.

``[road]`` (the centerline segments and the edges, checked against each other), ``[surface]``,
``[speed]``, ``[controller]`` (contingencies, horizon, backend, weights), ``[faults]`` and the
plain dataclass sections; :func:`build` reads them all. The schema is documented in
:mod:`cmpc.scenarios.loader`. Sizes are bounded (``MAX_*``) so that no file can make the loader
allocate without limit.
"""

from __future__ import annotations

import inspect
import math
from typing import Any

from cmpc.config.controller import ControllerConfig, Hold, Horizon, LongitudinalConfig, Weights
from cmpc.config.estimation import EstimatorConfig
from cmpc.config.faults import FaultConfig
from cmpc.config.sim import SimConfig
from cmpc.solvers.settings import BackendSettings, default_settings
from cmpc.physics.road import FrictionPatch, Road, RoadEdges, SurfaceMap
from cmpc.physics.path import Arc, Clothoid, Path, Segment, Straight
from cmpc.scenarios.contingencies import (
    OVERRIDE_KEYS,
    inside_edge_problem,
    read_contingencies,
    read_override,
    read_probability,
)
from cmpc.physics.speed import ConstantSpeed
from cmpc.physics.vehicle import PlantOptions, VehicleParams
from cmpc.scenarios.document import (
    LINE_BREAKS,
    Doc,
    core_reason,
    did_you_mean,
    join_key,
    show_value,
)
from cmpc.scenarios.tables import (
    Table,
    read_choice,
    read_integer,
    read_mu,
    read_number,
)
from cmpc.scenarios.fields import check_fields, dataclass_section, fields_of, read_fields
from cmpc.scenarios.road_users import read_lead, read_pedestrians
from cmpc.scenarios.scenario import CommonRoadOrigin, Scenario
from cmpc.solvers.registry import DEFAULT_BACKEND, available_backends

__all__ = [
    "build",
    "MAX_PATH_LENGTH",
    "MAX_PATH_TURN",
    "MIN_SEGMENT_LENGTH",
    "MAX_START_OFFSET",
    "MAX_STAGES",
    "MIN_STAGE_DT",
    "MAX_STAGE_DT",
    "MAX_SPEED",
    "MAX_NAME_LENGTH",
    "VEHICLE_RANGES",
    "OVERRIDE_KEYS",
    "CONTROLLER_FIELDS",
    "WEIGHTS_FIELDS",
    "SPEED_PLANNING_FIELDS",
    "SETTINGS_FIELDS",
    "VEHICLE_FIELDS",
    "PLANT_FIELDS",
    "SIM_FIELDS",
    "FAULT_KEYS",
    "COMMONROAD_KEYS",
    "COMMONROAD_ID_LISTS",
]

MAX_PATH_LENGTH = 1e5  # [m] total centerline length (the path keeps a ~1 m seed grid)
MAX_PATH_TURN = 200.0 * math.pi  # [rad] total turning, 100 full turns (seed grid: 0.1 rad)
MIN_SEGMENT_LENGTH = 1e-3  # [m]
MAX_START_OFFSET = 1e7  # [m] |x0|, |y0| of the path start (beyond it positions lose their metres)
MAX_STAGES = 10_000  # horizon stages n_short + n_long
MIN_STAGE_DT, MAX_STAGE_DT = 1e-3, 10.0  # [s] a horizon stage's length
MAX_SPEED = 100.0  # [m/s] the speed profile's target (360 km/h)
MAX_NAME_LENGTH = 100  # characters of a scenario's name (it becomes part of file names)

# --------------------------------------------------------------------------------------------
# road


_SEGMENT_KINDS = {
    "straight": ("straight", ("straight",)),
    "arc_radius": ("arc", ("arc_radius", "angle", "angle_deg")),
    "clothoid": ("clothoid", ("clothoid", "kappa_start", "kappa_end")),
}
_SEGMENT_KEYS = tuple(dict.fromkeys(k for _, keys in _SEGMENT_KINDS.values() for k in keys))
_PATCH_KEYS = ("mu", "s_start", "s_end", "e_min", "e_max")
_ROAD_KEYS = ("segments", "left_edge", "right_edge", "edge_overrides", "x0", "y0", "heading0",
              "heading0_deg")


def _segment_length(doc: Doc, path: str, length: float) -> float:
    if length <= 0.0:
        doc.fail(path, f"must be > 0 [m], got {show_value(length)}")
    if length < MIN_SEGMENT_LENGTH:
        doc.fail(path, f"must be at least {MIN_SEGMENT_LENGTH} m, got {show_value(length)}")
    return length


def _read_segment(doc: Doc, path: str, value: object) -> tuple[Segment, float]:
    """One segment and its turning measure [rad] (what the path's seed grid scales with)."""
    t = Table(doc, path, value, _SEGMENT_KEYS)
    kinds = [k for k in _SEGMENT_KINDS if k in t]
    if not kinds:
        doc.fail(path, "a segment needs one of the keys 'straight', 'arc_radius', 'clothoid'")
    if len(kinds) > 1:
        doc.fail(path, f"a segment is exactly one of straight, arc or clothoid; got both "
                       f"{kinds[0]!r} and {kinds[1]!r}")
    kind = kinds[0]
    label, keys = _SEGMENT_KINDS[kind]
    for key in t.data:
        if key not in keys:
            doc.fail(t.at(key), f"not a key of a {label} segment (its keys: {', '.join(keys)})")

    if kind == "straight":
        length = _segment_length(doc, t.at("straight"), t.number("straight", required=True))
        return doc.make(path, Straight, length), 0.0

    if kind == "arc_radius":
        radius = t.number("arc_radius", required=True)
        if radius == 0.0:
            doc.fail(t.at("arc_radius"), "must be nonzero (> 0 turns left, < 0 turns right), got 0.0")
        if "angle" in t and "angle_deg" in t:
            doc.fail(t.at("angle_deg"), "give angle [rad] or angle_deg, not both")
        if "angle" not in t and "angle_deg" not in t:
            doc.fail(t.at("angle_deg"), "missing required key (or give 'angle' in rad)")
        key = "angle_deg" if "angle_deg" in t else "angle"
        angle = t.number(key, required=True)
        if angle <= 0.0:
            doc.fail(t.at(key), f"must be > 0 (the turned angle; a negative arc_radius turns right), "
                                f"got {show_value(angle)}")
        if key == "angle_deg":
            angle = math.radians(angle)
        length = abs(radius) * angle
        if not length >= MIN_SEGMENT_LENGTH:
            doc.fail(path, f"arc length |arc_radius| * angle = {show_value(length)} m must be at least "
                           f"{MIN_SEGMENT_LENGTH} m")
        if length > MAX_PATH_LENGTH:
            doc.fail(path, f"arc length {show_value(length)} m exceeds the path length limit "
                           f"{MAX_PATH_LENGTH:g} m")
        return doc.make(path, Arc, radius, angle), angle

    length = _segment_length(doc, t.at("clothoid"), t.number("clothoid", required=True))
    k0 = t.number("kappa_start", required=True)
    k1 = t.number("kappa_end", required=True)
    return doc.make(path, Clothoid, length, k0, k1), max(abs(k0), abs(k1)) * length


def _read_road(doc: Doc, top: Table) -> tuple[Table, Path, RoadEdges]:
    """The ``[road]`` table, the centerline and the edges (checked against each other)."""
    road = top.table("road", _ROAD_KEYS, required=True)
    raw_segments = road.array("segments", required=True)
    if not raw_segments:
        doc.fail(road.at("segments"), "must contain at least one segment")
    segments, total_length, total_turn = [], 0.0, 0.0
    for i, item in enumerate(raw_segments):
        seg, turn = _read_segment(doc, join_key(road.at("segments"), i), item)
        segments.append(seg)
        total_length += seg.length
        total_turn += turn
        if total_length > MAX_PATH_LENGTH:
            doc.fail(road.at("segments"), f"the path is longer than the limit of {MAX_PATH_LENGTH:g} m "
                                          f"(reached at segment {i})")
        if total_turn > MAX_PATH_TURN:
            doc.fail(road.at("segments"), f"the path turns more than the limit of "
                                          f"{MAX_PATH_TURN:.6g} rad (sum of |kappa| * length, "
                                          f"reached at segment {i})")
    x0 = road.number("x0", default=0.0)
    y0 = road.number("y0", default=0.0)
    for key, value in (("x0", x0), ("y0", y0)):
        if abs(value) > MAX_START_OFFSET:
            doc.fail(road.at(key), f"must be within +-{MAX_START_OFFSET:g} m, got {show_value(value)}")
    if "heading0" in road and "heading0_deg" in road:
        doc.fail(road.at("heading0_deg"), "give heading0 [rad] or heading0_deg, not both")
    heading0 = road.number("heading0", default=0.0)
    if abs(heading0) > 2.0 * math.pi:
        doc.fail(road.at("heading0"), f"must be within +-2 pi [rad], got {show_value(heading0)}")
    if "heading0_deg" in road:
        heading0_deg = road.number("heading0_deg")
        if abs(heading0_deg) > 360.0:
            doc.fail(road.at("heading0_deg"), f"must be within +-360 [deg], got {show_value(heading0_deg)}")
        heading0 = math.radians(heading0_deg)
    path = doc.make(road.at("segments"), Path, segments, x0, y0, heading0)

    left = road.number("left_edge", required=True)
    right = road.number("right_edge", required=True)
    if not right < left:
        doc.fail(road.at("right_edge"), f"must be < left_edge ({show_value(left)}), got {show_value(right)}")
    edges = doc.make(road.path, RoadEdges, left, right)
    for t in road.tables("edge_overrides", OVERRIDE_KEYS):
        override = read_override(doc, t)
        try:
            edges = edges.with_override(override)
        except ValueError as err:
            doc.fail(t.path, f"makes the road edges cross ({core_reason(err)})")
    problem = inside_edge_problem(path, edges)
    if problem is not None:
        doc.fail(join_key(road.at("segments"), problem[0]), problem[1])
    return road, path, edges


def _read_surface(doc: Doc, top: Table) -> SurfaceMap:
    surf = top.table("surface", ("mu", "patches"), required=True)
    mu = read_mu(doc, surf.at("mu"), surf.raw("mu", required=True))
    patches = []
    for t in surf.tables("patches", _PATCH_KEYS):
        p_mu = read_mu(doc, t.at("mu"), t.raw("mu", required=True))
        s_start = t.number("s_start", required=True, allow_inf=True)
        s_end = t.number("s_end", required=True, allow_inf=True)
        if not s_end > s_start:
            doc.fail(t.at("s_end"), f"must be > s_start ({show_value(s_start)}), got {show_value(s_end)}")
        e_min = t.number("e_min", allow_inf=True, default=-math.inf)
        e_max = t.number("e_max", allow_inf=True, default=math.inf)
        if not e_max > e_min:
            doc.fail(t.at("e_max"), f"must be > e_min ({show_value(e_min)}), got {show_value(e_max)}")
        patches.append(doc.make(t.path, FrictionPatch, p_mu, s_start, s_end, e_min, e_max))
    return doc.make(surf.path, SurfaceMap, mu, tuple(patches))


def _read_speed(doc: Doc, top: Table) -> ConstantSpeed:
    speed = top.table("speed", ("ux",), required=True)
    ux = speed.number("ux", required=True)
    if ux <= 0.0:
        doc.fail(speed.at("ux"), f"must be > 0 [m/s], got {show_value(ux)}")
    if ux > MAX_SPEED:
        doc.fail(speed.at("ux"), f"must be at most {MAX_SPEED:g} m/s, got {show_value(ux)}")
    return doc.make(speed.at("ux"), ConstantSpeed, ux)


# --------------------------------------------------------------------------------------------
# controller


_HORIZON_DEFAULTS = {
    name: p.default
    for name, p in inspect.signature(Horizon.two_rate).parameters.items()
    if p.default is not inspect.Parameter.empty
}
_CONTROLLER_OWN = ("nominal_mu", "contingencies", "horizon", "weights", "backend", "backend_settings",
                   "contingency_probability", "estimator", "speed_planning")
CONTROLLER_FIELDS = fields_of(ControllerConfig, exclude=_CONTROLLER_OWN)
_CONTROLLER_KEYS = ("nominal_mu", "contingency_mu", "contingency_names", "backend", "weights",
                    "horizon", "backend_settings", "contingency_edges", "contingency_probability", "estimator",
                    "contingencies", "speed_planning") + tuple(
    f.key for f in CONTROLLER_FIELDS)
WEIGHTS_FIELDS = fields_of(Weights)
SPEED_PLANNING_FIELDS = fields_of(LongitudinalConfig)
ESTIMATOR_FIELDS = fields_of(EstimatorConfig)
SETTINGS_FIELDS = fields_of(BackendSettings)
VEHICLE_FIELDS = fields_of(
    VehicleParams, degrees={"delta_max": "delta_max_deg", "delta_rate_max": "delta_rate_max_deg_s"}
)
PLANT_FIELDS = fields_of(PlantOptions)
SIM_FIELDS = fields_of(SimConfig)


def _read_horizon(doc: Doc, ctrl: Table) -> Horizon:
    t = ctrl.table("horizon", ("n_short", "dt_short", "n_long", "dt_long", "long_hold"))
    if t is None:
        return Horizon.two_rate()
    kwargs: dict[str, Any] = {}
    for key in ("n_short", "n_long"):
        n = t.integer(key)
        if n is not None:
            if n < 0:
                doc.fail(t.at(key), f"must be >= 0, got {n}")
            kwargs[key] = n
    for key in ("dt_short", "dt_long"):
        dt = t.number(key)
        if dt is not None:
            if dt <= 0.0:
                doc.fail(t.at(key), f"must be > 0 [s], got {show_value(dt)}")
            if not MIN_STAGE_DT <= dt <= MAX_STAGE_DT:
                doc.fail(t.at(key), f"must be in [{MIN_STAGE_DT:g}, {MAX_STAGE_DT:g}] s, got {show_value(dt)}")
            kwargs[key] = dt
    if "long_hold" in t:
        kwargs["long_hold"] = Hold(read_choice(doc, t.at("long_hold"), t.data["long_hold"],
                                           [h.value for h in Hold]))
    n_total = kwargs.get("n_short", _HORIZON_DEFAULTS["n_short"]) + kwargs.get(
        "n_long", _HORIZON_DEFAULTS["n_long"])
    if n_total < 2:
        doc.fail(t.path, f"needs at least two stages (n_short + n_long >= 2; the QP shares the first), got {n_total}")
    if n_total > MAX_STAGES:
        doc.fail(t.path, f"n_short + n_long must be at most {MAX_STAGES}, got {n_total}")
    return doc.make(t.path, Horizon.two_rate, **kwargs)


def _read_backend(doc: Doc, ctrl: Table) -> str:
    name = ctrl.string("backend")
    if name is None:
        return DEFAULT_BACKEND
    known = sorted(available_backends())
    if name not in known:
        hint = did_you_mean(name, known, " (did you mean {}?)")
        doc.fail(ctrl.at("backend"), f"unknown or not installed QP backend {show_value(name)}{hint}; "
                                     f"available: {', '.join(known)}")
    return name


def _read_controller(doc: Doc, top: Table, road: Road) -> ControllerConfig:
    ctrl = top.table("controller", _CONTROLLER_KEYS, required=True)
    nominal_mu = read_mu(doc, ctrl.at("nominal_mu"), ctrl.raw("nominal_mu", required=True))
    values, key_of = read_fields(ctrl, CONTROLLER_FIELDS)
    check_fields(doc, ctrl.path, ControllerConfig, values, key_of)
    contingencies = read_contingencies(doc, ctrl, road, bool(values.get("longitudinal", False)))
    probability = read_probability(doc, ctrl, len(contingencies))
    backend = _read_backend(doc, ctrl)
    weights = dataclass_section(doc, ctrl, "weights", Weights, WEIGHTS_FIELDS)
    settings = dataclass_section(doc, ctrl, "backend_settings", BackendSettings, SETTINGS_FIELDS,
                                 default=default_settings(backend))
    estimator = dataclass_section(doc, ctrl, "estimator", EstimatorConfig, ESTIMATOR_FIELDS)
    speed_planning = dataclass_section(doc, ctrl, "speed_planning", LongitudinalConfig, SPEED_PLANNING_FIELDS)
    horizon = _read_horizon(doc, ctrl)
    return doc.make(
        ctrl.path,
        ControllerConfig,
        nominal_mu=nominal_mu,
        contingencies=contingencies,
        horizon=horizon,
        weights=weights,
        backend=backend,
        backend_settings=settings,
        contingency_probability=probability,
        estimator=estimator,
        speed_planning=speed_planning,
        **values,
    )


# --------------------------------------------------------------------------------------------
# the document


_TOP_KEYS = ("name", "description", "road", "surface", "speed", "controller", "vehicle", "plant",
             "simulation", "faults", "commonroad", "pedestrians", "lead")
COMMONROAD_ID_LISTS = ("lanelets", "static_obstacles", "static_obstacles_off_route", "dynamic_obstacles_not_used")
COMMONROAD_KEYS = ("scenario_id", "planning_problem_id", "time_step", "initial_time_step", "source",
                   "fit_max_error_m") + COMMONROAD_ID_LISTS


def _read_commonroad(doc: Doc, top: Table) -> CommonRoadOrigin | None:
    """The optional ``[commonroad]`` table: where a converted scenario came from."""
    table = top.table("commonroad", COMMONROAD_KEYS)
    if table is None:
        return None
    values: dict[str, Any] = {
        "scenario_id": table.string("scenario_id", required=True),
        "planning_problem_id": table.integer("planning_problem_id", required=True),
        "time_step": table.number("time_step", required=True),
    }
    if "source" in table:
        values["source"] = table.string("source")
    if "initial_time_step" in table:
        values["initial_time_step"] = table.integer("initial_time_step")
    if "fit_max_error_m" in table:
        values["fit_max_error_m"] = table.number("fit_max_error_m")
    for key in COMMONROAD_ID_LISTS:
        items = table.array(key)
        if items is not None:
            values[key] = tuple(read_integer(doc, join_key(table.at(key), i), v) for i, v in enumerate(items))
    return doc.make(table.path, CommonRoadOrigin, **values)

_FAULT_INT_LISTS = ("solver_fail_steps", "iteration_cap_steps", "nan_steps", "jump_steps")
_FAULT_VECTORS = ("jump", "noise_std")
FAULT_KEYS = _FAULT_INT_LISTS + _FAULT_VECTORS + ("iteration_cap", "seed", "actuator_delay",
                                                   "friction_scale")


def _read_faults(doc: Doc, top: Table) -> FaultConfig:
    """The optional ``[faults]`` table (fault injection for robustness studies)."""
    table = top.table("faults", FAULT_KEYS)
    if table is None:
        return FaultConfig()
    values: dict[str, Any] = {}
    for key in _FAULT_INT_LISTS:
        items = table.array(key)
        if items is not None:
            values[key] = tuple(read_integer(doc, join_key(table.at(key), i), v) for i, v in enumerate(items))
    for key in _FAULT_VECTORS:
        items = table.array(key)
        if items is not None:
            if len(items) != 6:
                doc.fail(table.at(key), f"must have 6 entries [s, e, dpsi, ux, uy, r], got {len(items)}")
            values[key] = tuple(read_number(doc, join_key(table.at(key), i), v) for i, v in enumerate(items))
    for key in ("iteration_cap", "seed"):
        v = table.integer(key)
        if v is not None:
            values[key] = v
    for key in ("actuator_delay", "friction_scale"):
        v = table.number(key)
        if v is not None:
            values[key] = v
    alone = {k: v for k, v in values.items() if k != "iteration_cap_steps"}  # needs the cap
    check_fields(doc, table.path, FaultConfig, alone, {k: k for k in alone})
    return doc.make(table.path, FaultConfig, **values)


def _read_name(doc: Doc, top: Table) -> str:
    name = top.string("name", required=True)
    if not name.strip():
        doc.fail(top.at("name"), f"must be a non-empty string, got {show_value(name)}")
    if len(name) > MAX_NAME_LENGTH:
        doc.fail(top.at("name"), f"must be at most {MAX_NAME_LENGTH} characters, got {len(name)}")
    if name in (".", ".."):
        doc.fail(top.at("name"), f"must not be {show_value(name)} (it names files)")
    if name != name.strip() or any(c in name for c in "/\\") or LINE_BREAKS.search(name):
        doc.fail(top.at("name"), "must not contain path separators, control characters or "
                                 f"leading/trailing spaces, got {show_value(name)}")
    return name


# What a scenario file's [vehicle] may say: the ranges of road vehicles, from a small car to a
# heavy truck, wide enough for any published set (the default 1868 kg, 120 / 200 kN/rad) and
# narrow enough that a typo (1e-6 kg, 1e12 kg) is an error, not a run whose plant blows up.
# (field, low, high, unit) in SI units; a field with a degree key (VEHICLE_FIELDS) is reported in
# that key's degrees.
VEHICLE_RANGES = (
    ("mass", 50.0, 1e5, "kg"),
    ("yaw_inertia", 5.0, 1e6, "kg m^2"),
    ("a", 0.1, 10.0, "m"),
    ("b", 0.1, 10.0, "m"),
    ("cf", 1e3, 1e7, "N/rad"),
    ("cr", 1e3, 1e7, "N/rad"),
    ("width", 0.3, 5.0, "m"),
    ("delta_rate_max", math.radians(0.5), math.radians(2000.0), "rad/s"),
    ("h_cg", 0.05, 5.0, "m"),
)


def _check_vehicle_plausible(doc: Doc, vehicle: VehicleParams, given: dict) -> None:
    """Each field of ``VEHICLE_RANGES`` in its range, reported in the key the file gave (``given``)."""
    degree_key = {f.field: f for f in VEHICLE_FIELDS if f.scale != 1.0}  # e.g. delta_rate_max_deg_s
    for name, lo, hi, unit in VEHICLE_RANGES:
        v = getattr(vehicle, name)
        if not lo <= v <= hi:
            f = degree_key.get(name)
            in_degrees = f is not None and f.key in given
            key, scale, unit = (f.key, f.scale, unit.replace("rad", "deg")) if in_degrees else (name, 1.0, unit)
            doc.fail(f"vehicle.{key}", f"must be in [{lo / scale:.6g}, {hi / scale:.6g}] {unit} (a road vehicle), "
                                       f"got {v / scale:.6g}")


def build(doc: Doc, data: dict[str, Any]) -> Scenario:
    """Check a parsed document key by key and build the scenario from it.

    Parameters
    ----------
    doc : Doc
        The document (its name for messages).
    data : dict
        The parsed document (:func:`tomllib.loads`).

    Raises
    ------
    ScenarioError
        At the first problem, naming its key path.
    """
    top = Table(doc, "", data, _TOP_KEYS)
    name = _read_name(doc, top)
    top.string("description")
    road_table, path, edges = _read_road(doc, top)
    surface = _read_surface(doc, top)
    road = doc.make(road_table.path, Road, path, edges, surface)
    speed = _read_speed(doc, top)
    controller = _read_controller(doc, top, road)
    vehicle = dataclass_section(doc, top, "vehicle", VehicleParams, VEHICLE_FIELDS)
    _check_vehicle_plausible(doc, vehicle, top.data.get("vehicle") or {})
    plant = dataclass_section(doc, top, "plant", PlantOptions, PLANT_FIELDS)
    sim = dataclass_section(doc, top, "simulation", SimConfig, SIM_FIELDS)
    faults = _read_faults(doc, top)
    commonroad = _read_commonroad(doc, top)
    if controller.longitudinal and not plant.friction_circle:
        doc.fail("plant.friction_circle", "must be true with controller.longitudinal = true (the plant "
                                          "limits each axle's braking and drive force by its friction)")
    pedestrians = read_pedestrians(doc, top)
    lead = read_lead(doc, top)
    return doc.make("", Scenario, name=name, road=road, speed=speed, controller=controller,
                    vehicle=vehicle, plant=plant, sim=sim, faults=faults, commonroad=commonroad,
                    pedestrians=pedestrians, lead=lead)

