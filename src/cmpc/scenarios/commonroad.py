"""Reading a CommonRoad scenario (commonroad-io) into a cmpc scenario (docs/design.md, "CommonRoad").

Data flow: the file -> ``CommonRoadFileReader(path).open()`` -> the planning problem's initial
state and goal -> the lanelet it starts on -> the route (the shortest chain of successors to the
goal, merged with ``Lanelet.merge_lanelets``) -> the centerline fitted by clothoids
(:func:`cmpc.scenarios.centerline.fit_centerline`) -> edges from the lanelet boundaries, widened
over adjacent same-direction lanes unless a solid line separates them -> static obstacles narrow
the edges for every trajectory -> a scenario document (the dict of a TOML file), checked key by
key like any scenario file (:func:`cmpc.scenarios.sections.build`). Dynamic obstacles are listed
as not used, with a warning.

commonroad-io is an optional dependency (the ``commonroad`` extra); it is imported inside
:func:`read_commonroad`, never with this module.
"""

from __future__ import annotations

import math
import os
import pathlib
import warnings
from collections.abc import Sequence

import numpy as np

from cmpc.config.controller import ControllerConfig
from cmpc.physics.path import Arc, Path, Straight
from cmpc.physics.vehicle import VehicleParams
from cmpc.scenarios.centerline import SAMPLE_SPACING, fit_centerline, resample
from cmpc.scenarios.document import Doc, ScenarioError, one_line
from cmpc.scenarios.scenario import Scenario
from cmpc.scenarios.sections import build

__all__ = [
    "COMMONROAD_SUFFIXES",
    "DynamicObstaclesNotUsed",
    "OBSTACLE_MARGIN",
    "is_commonroad_file",
    "read_commonroad",
    "scenario_document",
]

COMMONROAD_SUFFIXES = (".xml", ".pb")  # what `cmpc run` and `cmpc convert` read as CommonRoad
EDGE_BIN = 1.0  # [m] the edges are piecewise constant over bins of this length
EDGE_TOLERANCE = 0.02  # [m] neighbouring bins closer than this share one override
OBSTACLE_MARGIN = 1.0  # [m] body overhang beyond the axles, added to a static obstacle's extent
# A static obstacle's extent also grows by the distance the car covers in the horizon's longest
# stage (0.3 s by default) at the target speed: the road edges bind only at the horizon's nodes,
# so a plan can cut a step in an edge by up to one node spacing.
MIN_ROUTE_LENGTH = 5.0  # [m] shortest route cmpc drives
ROUTE_WITHOUT_GOAL = 1000.0  # [m] how far the route goes straight on when the goal has no position
DEFAULT_MU = 0.9  # surface and nominal friction when the file says none (dry asphalt)
DEFAULT_CONTINGENCY_MU = (0.25,)  # contingency friction by default (snow)
_SOLID = ("solid", "broad_solid")


class DynamicObstaclesNotUsed(UserWarning):
    """The scenario has dynamic obstacles; cmpc does not model them yet (they are listed)."""


def is_commonroad_file(path: str | os.PathLike) -> bool:
    """True for a file name cmpc reads as CommonRoad (``.xml`` or ``.pb``).

    Parameters
    ----------
    path : str or path-like
    """
    return pathlib.Path(os.fspath(path)).suffix.lower() in COMMONROAD_SUFFIXES


# --------------------------------------------------------------------------------------------
# the file


def _fail(source: str, reason: str) -> ScenarioError:
    return ScenarioError(one_line(f"{source}: {reason}"))


def _open(path: pathlib.Path):
    """``(scenario, planning_problem_set)`` of a CommonRoad file, or a ScenarioError."""
    source = str(path)
    if not path.exists():
        raise _fail(source, "no such file")
    if not path.is_file():
        raise _fail(source, "is not a file")
    if path.suffix.lower() == ".xml":
        with path.open("rb") as f:
            head = f.read(4096)
        if b"<commonRoad" not in head:
            raise _fail(source, "not a CommonRoad file (no <commonRoad> element at its start)")
    try:
        from commonroad.common.file_reader import CommonRoadFileReader
    except ImportError:
        raise _fail(source, "reading CommonRoad files needs commonroad-io: pip install 'cmpc[commonroad]'") from None
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return CommonRoadFileReader(str(path)).open()
    except Exception as exc:  # the reader raises many kinds; all mean the same to the user
        raise _fail(source, f"not a readable CommonRoad scenario ({type(exc).__name__}: {exc})") from None


def _planning_problem(source: str, pps, wanted: int | None):
    problems = pps.planning_problem_dict
    if not problems:
        raise _fail(source, "has no planning problem (cmpc needs one for the start and the goal)")
    if wanted is None:
        return problems[min(problems)]
    if wanted not in problems:
        raise _fail(source, f"has no planning problem {wanted}; it has {sorted(problems)}")
    return problems[wanted]


def _start_lanelet(source: str, network, state):
    pos = np.asarray(state.position, dtype=float)
    found = network.find_lanelet_by_position([pos])[0]
    if not found:
        raise _fail(source, f"the initial position ({pos[0]:g}, {pos[1]:g}) is on no lanelet")
    best, best_err = None, math.inf
    for lid in found:  # where lanelets overlap: the one whose direction matches the heading
        ll = network.find_lanelet_by_id(lid)
        c = ll.center_vertices
        i = int(np.argmin(np.hypot(*(c - pos).T)))
        j = min(i + 1, len(c) - 1)
        i = j - 1
        heading = math.atan2(c[j, 1] - c[i, 1], c[j, 0] - c[i, 0])
        err = abs(math.remainder(heading - float(state.orientation), math.tau))
        if err < best_err:
            best, best_err = ll, err
    if best_err > math.pi / 2:
        raise _fail(source, f"the initial heading points against lanelet {best.lanelet_id}'s direction")
    return best


def _goal_polygons(goal):
    """Shapely polygons of the goal's positions (empty if the goal has none)."""
    out = []
    for st in goal.state_list:
        pos = getattr(st, "position", None)
        if pos is not None and hasattr(pos, "shapely_object"):
            out.append(pos.shapely_object)
    return out


def _goal_lanelets(network, goal, polygons) -> set[int]:
    """Ids of the lanelets the goal names, or whose area meets the goal's position shape."""
    ids: set[int] = set()
    if goal.lanelets_of_goal_position:
        for v in goal.lanelets_of_goal_position.values():
            ids.update(int(i) for i in v)
    for ll in network.lanelets:
        shape = ll.polygon.shapely_object
        if any(shape.intersects(p) for p in polygons):
            ids.add(int(ll.lanelet_id))
    return ids


def _reachable_goal(network, ll, goal_ids: set[int], widen: bool) -> bool:
    """The lanelet is a goal lanelet, or one the road widens over from it is."""
    if ll.lanelet_id in goal_ids:
        return True
    return any(i in goal_ids for side in ("left", "right") for i in _bound(network, ll, side, widen)[1])


def _route(source: str, network, start, goal, widen: bool):
    """The route's lanelet ids and merged lanelet, and the goal's polygons (None without a position).

    With a goal position: the shortest chain of successors (by centerline length) from the start
    to a goal lanelet, or to a lanelet the road widens over to one. Without: straight on (the
    successor that turns least) for up to ``ROUTE_WITHOUT_GOAL`` metres.
    """
    import heapq

    from commonroad.scenario.lanelet import Lanelet

    polygons = _goal_polygons(goal)
    has_position = bool(polygons or goal.lanelets_of_goal_position)
    goal_ids = _goal_lanelets(network, goal, polygons) if has_position else set()
    if has_position and not goal_ids:
        raise _fail(source, "the goal's position lies on no lanelet")
    if goal_ids:
        dist = {start.lanelet_id: 0.0}
        prev: dict[int, int] = {}
        heap = [(0.0, start.lanelet_id)]
        found = None
        while heap:
            d, lid = heapq.heappop(heap)
            if d > dist.get(lid, math.inf):
                continue
            ll = network.find_lanelet_by_id(lid)
            if _reachable_goal(network, ll, goal_ids, widen):
                found = lid
                break
            for nxt in ll.successor or ():
                succ = network.find_lanelet_by_id(nxt)
                if succ is None:
                    continue
                nd = d + float(succ.distance[-1])
                if nd < dist.get(nxt, math.inf):
                    dist[nxt], prev[nxt] = nd, lid
                    heapq.heappush(heap, (nd, nxt))
        if found is None:
            raise _fail(source, f"no route along the successors of lanelet {start.lanelet_id} reaches the goal "
                                f"(goal lanelets {sorted(goal_ids)})")
        ids = [found]
        while ids[-1] in prev:
            ids.append(prev[ids[-1]])
        ids.reverse()
    else:
        ids, length = [start.lanelet_id], float(start.distance[-1])
        ll = start
        while ll.successor and length < ROUTE_WITHOUT_GOAL:
            end = ll.center_vertices[-1] - ll.center_vertices[-2]
            heading = math.atan2(end[1], end[0])

            def turn(lid: int) -> float:
                c = network.find_lanelet_by_id(lid).center_vertices
                h = math.atan2(c[1, 1] - c[0, 1], c[1, 0] - c[0, 0])
                return abs(math.remainder(h - heading, math.tau))

            nxt = min((i for i in ll.successor if network.find_lanelet_by_id(i) is not None and i not in ids),
                      key=turn, default=None)
            if nxt is None:
                break
            ll = network.find_lanelet_by_id(nxt)
            ids.append(nxt)
            length += float(ll.distance[-1])
    merged = network.find_lanelet_by_id(ids[0])
    for lid in ids[1:]:
        merged = Lanelet.merge_lanelets(merged, network.find_lanelet_by_id(lid))
    if not polygons and goal_ids:
        polygons = [network.find_lanelet_by_id(i).polygon.shapely_object for i in goal_ids]
    return merged, [int(i) for i in ids], polygons or None


def _corners(shape) -> np.ndarray:
    """The vertices of a shapely polygon (or of each polygon of a multipolygon)."""
    geoms = getattr(shape, "geoms", [shape])
    return np.concatenate([np.asarray(g.exterior.coords) for g in geoms if hasattr(g, "exterior")])


def _bound(network, lanelet, side: str, widen: bool) -> tuple[np.ndarray, list[int]]:
    """The outer boundary on ``side`` ("left"/"right"), walking adjacent same-direction lanes."""
    ids = []
    ll = lanelet
    while widen:
        adj = getattr(ll, f"adj_{side}")
        same = getattr(ll, f"adj_{side}_same_direction")
        marking = getattr(ll, f"line_marking_{side}_vertices", None)
        if adj is None or not same or (marking is not None and str(marking.value).lower() in _SOLID):
            break
        nxt = network.find_lanelet_by_id(adj)
        if nxt is None or nxt.lanelet_id in ids:
            break
        ll = nxt
        ids.append(ll.lanelet_id)
    return np.asarray(getattr(ll, f"{side}_vertices"), dtype=float), ids


def _binned_edges(path: Path, pts: np.ndarray, side: str, n_bins: int) -> np.ndarray:
    """Per ``EDGE_BIN`` of progress: the innermost offset of a boundary polyline (NaN where none)."""
    dense, _ = resample(pts, 0.5 * EDGE_BIN)
    s, e = path.to_path(dense[:, 0], dense[:, 1])
    out = np.full(n_bins, np.nan)
    idx = np.floor(s / EDGE_BIN).astype(int)
    ok = (idx >= 0) & (idx < n_bins)
    for i, v in zip(idx[ok], e[ok]):
        if np.isnan(out[i]) or (v < out[i] if side == "left" else v > out[i]):
            out[i] = v
    return out


def _fill(values: np.ndarray, what: str, source: str) -> np.ndarray:
    good = ~np.isnan(values)
    if not good.any():
        raise _fail(source, f"the route's {what} boundary could not be placed along the path")
    idx = np.arange(len(values))
    return np.interp(idx, idx[good], values[good])


def _runs(values: np.ndarray) -> list[tuple[int, int]]:
    """``(first bin, last bin + 1)`` of the runs of bins within ``EDGE_TOLERANCE`` of their first."""
    runs, start = [], 0
    for i in range(1, len(values) + 1):
        if i == len(values) or abs(values[i] - values[start]) > EDGE_TOLERANCE:
            runs.append((start, i))
            start = i
    return runs


def _obstacle_polygon(obstacle, time_step: int):
    occ = obstacle.occupancy_at_time(time_step)
    if occ is None:
        return None
    shape = getattr(occ, "shapely_object", None)
    if shape is None:
        shape = getattr(getattr(occ, "shape", None), "shapely_object", None)
    return shape


def scenario_document(
    path: str | os.PathLike,
    *,
    planning_problem_id: int | None = None,
    mu: float = DEFAULT_MU,
    contingency_mu: Sequence[float] = DEFAULT_CONTINGENCY_MU,
    adjacent_lanes: bool = True,
    vehicle: VehicleParams | None = None,
) -> dict:
    """The scenario document (the dict of a TOML file) of a CommonRoad file; see :func:`read_commonroad`.

    Parameters
    ----------
    path : str or path-like
    planning_problem_id, mu, contingency_mu, adjacent_lanes, vehicle
        As for :func:`read_commonroad`.
    """
    path = pathlib.Path(os.fspath(path))
    source = str(path)
    vehicle = vehicle or VehicleParams()
    cr, pps = _open(path)
    problem = _planning_problem(source, pps, planning_problem_id)
    init = problem.initial_state
    network = cr.lanelet_network
    start = _start_lanelet(source, network, init)
    merged, route_ids, goal_polys = _route(source, network, start, problem.goal, adjacent_lanes)

    # the centerline from the initial position's foot point to the goal's far end (or the route's end)
    c, cs = resample(np.asarray(merged.center_vertices, dtype=float), SAMPLE_SPACING)
    pos = np.asarray(init.position, dtype=float)
    i0 = int(np.argmin(np.hypot(*(c - pos).T)))
    i1 = len(c)
    if goal_polys:  # up to the goal's far end along the route (the goal may lie on a lane beside it)
        import shapely

        line = shapely.LineString(c)
        far = max(line.project(shapely.Point(xy)) for p in goal_polys for xy in _corners(p))
        if far <= cs[i0]:
            raise _fail(source, f"the goal lies behind the initial position along the route (lanelets {route_ids})")
        i1 = min(len(c), max(i0 + 2, int(np.searchsorted(cs, far - 1e-6)) + 1))
    if cs[i1 - 1] - cs[i0] < MIN_ROUTE_LENGTH:
        raise _fail(source, f"the route from the initial position to the goal is {cs[i1 - 1] - cs[i0]:.2f} m "
                            f"long; cmpc needs at least {MIN_ROUTE_LENGTH:g} m")
    try:
        fitted, fit_error = fit_centerline(c[i0:i1])
    except ValueError as exc:
        raise _fail(source, f"the route's centerline cannot be fitted: {exc}") from None
    L = fitted.length

    # edges: the route's lanelet boundaries, widened over adjacent same-direction lanes
    n_bins = int(math.ceil(L / EDGE_BIN))
    left = np.full(n_bins, np.nan)
    right = np.full(n_bins, np.nan)
    for lid in route_ids:
        ll = network.find_lanelet_by_id(lid)
        for side, arr in (("left", left), ("right", right)):
            pts, _ = _bound(network, ll, side, adjacent_lanes)
            b = _binned_edges(fitted, pts, side, n_bins)
            take = ~np.isnan(b) & (np.isnan(arr) | ((b < arr) if side == "left" else (b > arr)))
            arr[take] = b[take]
    left = _fill(left, "left", source)
    right = _fill(right, "right", source)
    s_init, e_init = (float(v) for v in fitted.to_path(pos[0], pos[1]))

    # speed: the goal's, else the initial one
    speed = None
    for st in problem.goal.state_list:
        v = getattr(st, "velocity", None)
        if v is not None:
            lo, hi = (float(v.start), float(v.end)) if hasattr(v, "start") else (float(v), float(v))
            speed = 0.5 * (lo + hi)
            break
    v_init = float(getattr(init, "velocity", 0.0) or 0.0)
    if speed is None or not speed > 0:
        speed = v_init
    if not speed > 0:
        raise _fail(source, "neither the goal nor the initial state has a positive speed")

    # static obstacles narrow the road for every trajectory
    used, off_route = [], []
    obstacle_overrides = []
    t0 = int(getattr(init, "time_step", 0) or 0)
    for ob in cr.static_obstacles:
        poly = _obstacle_polygon(ob, t0)
        if poly is None:
            off_route.append(int(ob.obstacle_id))
            continue
        ring = np.asarray(poly.exterior.coords, dtype=float)
        ring, _ = resample(ring, 0.25)
        s_ob, e_ob = fitted.to_path(ring[:, 0], ring[:, 1])
        reach = speed * max(ControllerConfig().horizon.dts)  # the horizon's node spacing at the speed
        s_lo = float(np.min(s_ob)) - vehicle.a - OBSTACLE_MARGIN - reach
        s_hi = float(np.max(s_ob)) + vehicle.b + OBSTACLE_MARGIN + reach
        e_lo, e_hi = float(np.min(e_ob)), float(np.max(e_ob))
        bins = np.arange(max(0, int(math.floor(s_lo / EDGE_BIN))), min(n_bins, int(math.ceil(s_hi / EDGE_BIN))))
        if s_hi < 0 or s_lo > L or not len(bins) or e_lo >= np.max(left[bins]) or e_hi <= np.min(right[bins]):
            off_route.append(int(ob.obstacle_id))
            continue
        gap_left = float(np.min(left[bins])) - e_hi
        gap_right = e_lo - float(np.max(right[bins]))
        if max(gap_left, gap_right) < vehicle.width:
            raise _fail(source, f"static obstacle {ob.obstacle_id} leaves {max(gap_left, gap_right, 0.0):.2f} m "
                                f"of road beside it at s = {s_lo:.1f}..{s_hi:.1f} m, less than the car's width "
                                f"({vehicle.width:g} m)")
        used.append(int(ob.obstacle_id))
        if gap_left >= gap_right:  # pass on the left: the right edge moves to the obstacle's left side
            obstacle_overrides.append({"s_start": s_lo, "s_end": s_hi, "right": e_hi})
        else:
            obstacle_overrides.append({"s_start": s_lo, "s_end": s_hi, "left": e_lo})

    dynamic = [int(ob.obstacle_id) for ob in cr.dynamic_obstacles]
    if dynamic:
        warnings.warn(f"{source}: {len(dynamic)} dynamic obstacle(s) not used (cmpc does not model moving "
                      f"obstacles yet): {dynamic}", DynamicObstaclesNotUsed, stacklevel=3)

    # the edges as a base value and overrides over runs of bins
    overrides = []
    for values, side in ((left, "left"), (right, "right")):
        runs = _runs(values)
        for k, (a, b) in enumerate(runs):
            v = float(np.min(values[a:b])) if side == "left" else float(np.max(values[a:b]))
            s_a = -math.inf if k == 0 else a * EDGE_BIN
            s_b = math.inf if k == len(runs) - 1 else min(b * EDGE_BIN, L)
            if k == 0:  # the first run is the base value
                continue
            overrides.append({"s_start": s_a, "s_end": s_b, side: v})
    base_left = float(np.min(left[: _runs(left)[0][1]]))
    base_right = float(np.max(right[: _runs(right)[0][1]]))

    psi_path = float(fitted.heading(s_init))
    dpsi0 = math.remainder(float(init.orientation) - psi_path, math.tau)
    sim: dict = {"e0": e_init, "dpsi0": dpsi0}
    if v_init > 0:
        beta = float(getattr(init, "slip_angle", 0.0) or 0.0)
        sim.update(ux0=v_init * math.cos(beta), uy0=v_init * math.sin(beta),
                   r0=float(getattr(init, "yaw_rate", 0.0) or 0.0))
    segs = []
    for seg in fitted.segments:
        if isinstance(seg, Straight):
            segs.append({"straight": seg.length})
        elif isinstance(seg, Arc):
            segs.append({"arc_radius": seg.radius, "angle": seg.angle})
        else:
            segs.append({"clothoid": seg.length, "kappa_start": seg.kappa_start, "kappa_end": seg.kappa_end})
    sid = str(cr.scenario_id)
    mus = [float(m) for m in contingency_mu]
    return {
        "name": sid if problem.planning_problem_id == min(pps.planning_problem_dict) else
        f"{sid}_pp{problem.planning_problem_id}",
        "description": f"Imported from the CommonRoad scenario {sid} (planning problem "
                       f"{problem.planning_problem_id}): lanelets {route_ids}.",
        "road": {"segments": segs, "left_edge": base_left, "right_edge": base_right,
                 "x0": fitted.x0, "y0": fitted.y0, "heading0": fitted.heading0,
                 "edge_overrides": overrides + obstacle_overrides},
        "surface": {"mu": float(mu)},
        "speed": {"ux": speed},
        "controller": {"nominal_mu": float(mu), "contingency_mu": mus},
        "simulation": sim,
        "commonroad": {
            "scenario_id": sid, "planning_problem_id": int(problem.planning_problem_id),
            "time_step": float(cr.dt), "initial_time_step": t0, "source": path.name,
            "lanelets": [int(i) for i in route_ids],
            "static_obstacles": used, "static_obstacles_off_route": off_route,
            "dynamic_obstacles_not_used": dynamic, "fit_max_error_m": fit_error,
        },
    }


def read_commonroad(
    path: str | os.PathLike,
    *,
    planning_problem_id: int | None = None,
    mu: float = DEFAULT_MU,
    contingency_mu: Sequence[float] = DEFAULT_CONTINGENCY_MU,
    adjacent_lanes: bool = True,
    vehicle: VehicleParams | None = None,
) -> Scenario:
    """Read a CommonRoad scenario file (``.xml`` or ``.pb``) as a cmpc scenario.

    Parameters
    ----------
    path : str or path-like
        The CommonRoad file.
    planning_problem_id : int, optional
        Which planning problem; the lowest id by default.
    mu : float
        Surface friction and the nominal trajectory's (CommonRoad has none); dry asphalt by default.
    contingency_mu : sequence of float
        The contingencies' friction (snow by default).
    adjacent_lanes : bool
        Widen the road over adjacent same-direction lanes not separated by a solid line.
    vehicle : VehicleParams, optional
        The car (its width, ``a`` and ``b`` size the static obstacles' clearance); cmpc's default.

    Returns
    -------
    Scenario
        With ``commonroad`` set (:class:`cmpc.scenarios.scenario.CommonRoadOrigin`).

    Raises
    ------
    ScenarioError
        For a missing file, one that is not CommonRoad, no planning problem, a start off the
        lanelets, no route to the goal, a static obstacle that closes the road, and so on.
    """
    doc = scenario_document(path, planning_problem_id=planning_problem_id, mu=mu, contingency_mu=contingency_mu,
                            adjacent_lanes=adjacent_lanes, vehicle=vehicle)
    return build(Doc(str(path)), doc)  # the checks and messages of a scenario file
