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

from cmpc.config.controller import Contingency, ControllerConfig, Hold, Horizon, Weights
from cmpc.config.estimation import EstimatorConfig
from cmpc.config.faults import FaultConfig
from cmpc.config.sim import SimConfig
from cmpc.solvers.settings import BackendSettings
from cmpc.physics.road import EdgeOverride, FrictionPatch, Road, RoadEdges, SurfaceMap
from cmpc.physics.path import Arc, Clothoid, Path, Segment, Straight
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
    read_string,
)
from cmpc.scenarios.fields import check_fields, dataclass_section, fields_of, read_fields
from cmpc.scenarios.scenario import CommonRoadOrigin, Scenario
from cmpc.solvers.registry import DEFAULT_BACKEND, available_backends

__all__ = [
    "build",
    "MAX_PATH_LENGTH",
    "MAX_PATH_TURN",
    "MIN_SEGMENT_LENGTH",
    "MAX_START_OFFSET",
    "MAX_STAGES",
    "OVERRIDE_KEYS",
    "CONTROLLER_FIELDS",
    "WEIGHTS_FIELDS",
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

# --------------------------------------------------------------------------------------------
# road


_SEGMENT_KINDS = {
    "straight": ("straight", ("straight",)),
    "arc_radius": ("arc", ("arc_radius", "angle", "angle_deg")),
    "clothoid": ("clothoid", ("clothoid", "kappa_start", "kappa_end")),
}
_SEGMENT_KEYS = tuple(dict.fromkeys(k for _, keys in _SEGMENT_KINDS.values() for k in keys))
OVERRIDE_KEYS = ("s_start", "s_end", "left", "right")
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


def _read_override(doc: Doc, t: Table) -> EdgeOverride:
    s_start = t.number("s_start", required=True, allow_inf=True)
    s_end = t.number("s_end", required=True, allow_inf=True)
    if not s_end > s_start:
        doc.fail(t.at("s_end"), f"must be > s_start ({show_value(s_start)}), got {show_value(s_end)}")
    left = t.number("left")
    right = t.number("right")
    if left is None and right is None:
        doc.fail(t.path, "an edge override needs 'left' and/or 'right'")
    if left is not None and right is not None and not right < left:
        doc.fail(t.at("right"), f"must be < left ({show_value(left)}), got {show_value(right)}")
    return doc.make(t.path, EdgeOverride, s_start, s_end, left, right)


def _inside_edge_problem(path: Path, edges: RoadEdges) -> tuple[int, str] | None:
    """The first segment whose inside road edge reaches its centre of curvature, if any.

    Both edges must satisfy ``1 - kappa e > 0`` (for an arc: ``|radius|`` larger than the
    half-width on the inside of the turn). Curvature is linear and the edges are constant
    between override breakpoints, so checking the ends of each such interval suffices.
    """
    breaks = sorted({b for ov in edges.overrides for b in (ov.s_start, ov.s_end) if math.isfinite(b)})
    starts = path.segment_starts
    for i, seg in enumerate(path.segments):
        if isinstance(seg, Straight):
            continue
        s0, s1 = float(starts[i]), float(starts[i + 1])
        cuts = [s0] + [b for b in breaks if s0 < b < s1] + [s1]
        for a, b in zip(cuts[:-1], cuts[1:]):
            sides = (("left", float(edges.left_at(a))), ("right", float(edges.right_at(a))))
            for s in (a, b):
                kappa = seg.kappa_start + (seg.kappa_end - seg.kappa_start) * (s - s0) / seg.length
                for side, edge in sides:
                    if kappa * edge < 1.0:
                        continue
                    where = f" over s in [{a:.6g}, {b:.6g}) m" if len(cuts) > 2 else ""
                    if isinstance(seg, Arc):
                        what = f"arc |radius| {abs(seg.radius):.6g} m"
                    else:
                        what = f"clothoid radius {1.0 / abs(kappa):.6g} m at s = {s:.6g} m"
                    return i, (f"{what} is not larger than the road's half-width on the inside "
                               f"of the turn ({side} edge at e = {edge:.6g} m{where})")
    return None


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
    if "heading0_deg" in road:
        heading0 = math.radians(road.number("heading0_deg"))
    path = doc.make(road.at("segments"), Path, segments, x0, y0, heading0)

    left = road.number("left_edge", required=True)
    right = road.number("right_edge", required=True)
    if not right < left:
        doc.fail(road.at("right_edge"), f"must be < left_edge ({show_value(left)}), got {show_value(right)}")
    edges = doc.make(road.path, RoadEdges, left, right)
    for t in road.tables("edge_overrides", OVERRIDE_KEYS):
        override = _read_override(doc, t)
        try:
            edges = edges.with_override(override)
        except ValueError as err:
            doc.fail(t.path, f"makes the road edges cross ({core_reason(err)})")
    problem = _inside_edge_problem(path, edges)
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
    return doc.make(speed.at("ux"), ConstantSpeed, ux)


# --------------------------------------------------------------------------------------------
# controller


_HORIZON_DEFAULTS = {
    name: p.default
    for name, p in inspect.signature(Horizon.two_rate).parameters.items()
    if p.default is not inspect.Parameter.empty
}
_CONTROLLER_OWN = ("nominal_mu", "contingencies", "horizon", "weights", "backend", "backend_settings",
                   "contingency_probability", "estimator")
CONTROLLER_FIELDS = fields_of(ControllerConfig, exclude=_CONTROLLER_OWN)
_CONTROLLER_KEYS = ("nominal_mu", "contingency_mu", "contingency_names", "backend", "weights",
                    "horizon", "backend_settings", "contingency_edges", "contingency_probability", "estimator") + tuple(
    f.key for f in CONTROLLER_FIELDS)
WEIGHTS_FIELDS = fields_of(Weights)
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
            kwargs[key] = dt
    if "long_hold" in t:
        kwargs["long_hold"] = Hold(read_choice(doc, t.at("long_hold"), t.data["long_hold"],
                                           [h.value for h in Hold]))
    n_total = kwargs.get("n_short", _HORIZON_DEFAULTS["n_short"]) + kwargs.get(
        "n_long", _HORIZON_DEFAULTS["n_long"])
    if n_total < 1:
        doc.fail(t.path, "needs at least one stage (n_short + n_long >= 1), got 0")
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
    mus_path = ctrl.at("contingency_mu")
    raw_mus = ctrl.array("contingency_mu", required=True)
    mus = [read_mu(doc, join_key(mus_path, i), v) for i, v in enumerate(raw_mus)]
    names = [""] * len(mus)
    raw_names = ctrl.array("contingency_names")
    if raw_names is not None:
        names_path = ctrl.at("contingency_names")
        names = [read_string(doc, join_key(names_path, i), v) for i, v in enumerate(raw_names)]
        if len(names) != len(mus):
            doc.fail(ctrl.at("contingency_names"),
                     f"must have one entry per contingency_mu ({len(mus)}), got {len(names)}")

    probability = _read_probability(doc, ctrl, len(mus))

    edges: dict[int, RoadEdges] = {}
    for t in ctrl.tables("contingency_edges", ("index",) + OVERRIDE_KEYS):
        index = t.integer("index", required=True)
        if not 0 <= index < len(mus):
            if not mus:
                doc.fail(t.at("index"), "there are no contingencies (contingency_mu is empty), "
                                        f"got {index}")
            doc.fail(t.at("index"), f"must be a contingency index in 0..{len(mus) - 1} (0-based, "
                                    f"one per contingency_mu), got {index}")
        override = _read_override(doc, t)
        try:
            new = edges.get(index, road.edges).with_override(override)
        except ValueError as err:
            doc.fail(t.path, f"makes the edges of contingency {index} cross ({core_reason(err)})")
        problem = _inside_edge_problem(road.path, new)
        if problem is not None:
            doc.fail(t.path, f"for contingency {index}, road.segments[{problem[0]}]: {problem[1]}")
        edges[index] = new
    contingencies = tuple(
        doc.make(join_key(mus_path, i), Contingency, mu, edges.get(i), name)
        for i, (mu, name) in enumerate(zip(mus, names))
    )

    backend = _read_backend(doc, ctrl)
    weights = dataclass_section(doc, ctrl, "weights", Weights, WEIGHTS_FIELDS)
    settings = dataclass_section(doc, ctrl, "backend_settings", BackendSettings, SETTINGS_FIELDS)
    estimator = dataclass_section(doc, ctrl, "estimator", EstimatorConfig, ESTIMATOR_FIELDS)
    horizon = _read_horizon(doc, ctrl)
    values, key_of = read_fields(ctrl, CONTROLLER_FIELDS)
    check_fields(doc, ctrl.path, ControllerConfig, values, key_of)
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
        **values,
    )


def _read_probability(doc: Doc, ctrl: Table, n_contingencies: int) -> tuple[float, ...] | None:
    """``contingency_probability``: one P_i in (0, 1) per contingency, their sum < 1."""
    raw = ctrl.array("contingency_probability")
    if raw is None:
        return None
    path = ctrl.at("contingency_probability")
    if len(raw) != n_contingencies:
        doc.fail(path, f"must have one entry per contingency_mu ({n_contingencies}), got {len(raw)}")
    probs = []
    for i, v in enumerate(raw):
        p = read_number(doc, join_key(path, i), v)
        if not 0.0 < p < 1.0:
            doc.fail(join_key(path, i), f"must be a probability in (0, 1), got {show_value(p)}")
        probs.append(p)
    if probs and not math.fsum(probs) < 1.0:
        doc.fail(path, f"must sum to < 1 (the nominal trajectory's weight is 1 - sum), "
                       f"got sum {show_value(math.fsum(probs))}")
    return tuple(probs)


# --------------------------------------------------------------------------------------------
# the document


_TOP_KEYS = ("name", "description", "road", "surface", "speed", "controller", "vehicle", "plant",
             "simulation", "faults", "commonroad")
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
    if name != name.strip() or any(c in name for c in "/\\") or LINE_BREAKS.search(name):
        doc.fail(top.at("name"), "must not contain path separators, control characters or "
                                 f"leading/trailing spaces, got {show_value(name)}")
    return name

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
    plant = dataclass_section(doc, top, "plant", PlantOptions, PLANT_FIELDS)
    sim = dataclass_section(doc, top, "simulation", SimConfig, SIM_FIELDS)
    faults = _read_faults(doc, top)
    commonroad = _read_commonroad(doc, top)
    return doc.make("", Scenario, name=name, road=road, speed=speed, controller=controller,
                    vehicle=vehicle, plant=plant, sim=sim, faults=faults, commonroad=commonroad)

