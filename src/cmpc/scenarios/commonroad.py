"""Reading a CommonRoad scenario (commonroad-io) into a cmpc scenario (docs/design.md, "CommonRoad").

Data flow: the file -> ``CommonRoadFileReader(path).open()`` -> the planning problem's initial
state and goal -> the lanelet it starts on -> the route (its successors merged by
``Lanelet.all_lanelets_by_merging_successors_from_lanelet``, the one that reaches the goal) ->
the centerline fitted by clothoids (:func:`fit_centerline`) -> edges from the lanelet
boundaries, widened over adjacent same-direction lanes unless a solid line separates them ->
static obstacles narrow the edges for every trajectory -> a scenario document (the dict of a TOML
file), checked key by key like any scenario file (:func:`cmpc.scenarios.sections.build`). Dynamic obstacles are listed
as not used, with a warning.

commonroad-io is an optional dependency (the ``commonroad`` extra); it is imported inside
:func:`read_commonroad`, never with this module. The fit needs only numpy and scipy.
"""

from __future__ import annotations

import math
import os
import pathlib
import warnings
from collections.abc import Sequence

import numpy as np
from scipy.optimize import least_squares

from cmpc.config.controller import ControllerConfig
from cmpc.physics.path import Arc, Clothoid, Path, Straight
from cmpc.physics.vehicle import VehicleParams
from cmpc.scenarios.document import Doc, ScenarioError, one_line
from cmpc.scenarios.scenario import Scenario
from cmpc.scenarios.sections import build

__all__ = [
    "COMMONROAD_SUFFIXES",
    "DynamicObstaclesNotUsed",
    "KNOT_SPACING",
    "OBSTACLE_MARGIN",
    "fit_centerline",
    "is_commonroad_file",
    "read_commonroad",
    "scenario_document",
]

COMMONROAD_SUFFIXES = (".xml", ".pb")  # what `cmpc run` and `cmpc convert` read as CommonRoad
KNOT_SPACING = 4.0  # [m] target distance between the fit's curvature knots
SAMPLE_SPACING = 0.25  # [m] the centerline is resampled at this arc length for the fit
SMOOTHING = 3.0  # [m] weight of the curvature's second difference in the fit (m^2 per 1/m)
EDGE_BIN = 1.0  # [m] the edges are piecewise constant over bins of this length
EDGE_TOLERANCE = 0.02  # [m] neighbouring bins closer than this share one override
OBSTACLE_MARGIN = 1.0  # [m] body overhang beyond the axles, added to a static obstacle's extent
# A static obstacle's extent also grows by the distance the car covers in the horizon's longest
# stage (0.3 s by default) at the target speed: the road edges bind only at the horizon's nodes,
# so a plan can cut a step in an edge by up to one node spacing.
MIN_ROUTE_LENGTH = 5.0  # [m] shortest route cmpc drives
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
# the path fit


def _resample(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` of chord length along a polyline, and their arc length."""
    d = np.hypot(*np.diff(points, axis=0).T)
    keep = np.concatenate([[True], d > 1e-9])
    points = points[keep]
    t = np.concatenate([[0.0], np.cumsum(d[d > 1e-9])])
    n = max(2, int(math.ceil(t[-1] / spacing)) + 1)
    s = np.linspace(0.0, t[-1], n)
    return np.column_stack([np.interp(s, t, points[:, 0]), np.interp(s, t, points[:, 1])]), s


def _integrate(params: np.ndarray, s: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading and position at ``s`` of the curve with ``[x0, y0, psi0, kappa at the knots]``."""
    x0, y0, psi0, k = params[0], params[1], params[2], params[3:]
    kappa = np.interp(s, knots, k)
    ds = np.diff(s)
    psi = psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    # position: midpoint heading per sample step (second order; the Path is exact afterwards)
    mid = 0.5 * (psi[1:] + psi[:-1])
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    return psi, x, y


def _merged(segments: list) -> list:
    """Neighbouring straights, and arcs of one curvature, joined into one segment each."""
    out = [segments[0]]
    for seg in segments[1:]:
        last = out[-1]
        if isinstance(seg, Straight) and isinstance(last, Straight):
            out[-1] = Straight(last.length + seg.length)
        elif isinstance(seg, Arc) and isinstance(last, Arc) and seg.radius == last.radius:
            out[-1] = Arc(last.radius, last.angle + seg.angle)
        else:
            out.append(seg)
    return out


def fit_centerline(points: np.ndarray, knot_spacing: float = KNOT_SPACING) -> tuple[Path, float]:
    """A cmpc path through a polyline: a chain of clothoids, curvature continuous.

    The curvature is piecewise linear in arc length between knots about ``knot_spacing`` apart
    (so the path is a chain of clothoids, with arcs and straights where the knots agree); its
    knot values, the start point and the start heading minimize the squared distance of the
    path from the polyline resampled every ``SAMPLE_SPACING``, plus ``SMOOTHING`` times the squared
    second difference of the knot curvatures.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        The centerline's vertices in driving order [m], n >= 2.
    knot_spacing : float
        Target knot distance [m], > 0.

    Returns
    -------
    path : Path
    max_error : float
        Largest distance [m] of a resampled polyline point from the path.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2 or not np.all(np.isfinite(points)):
        raise ValueError(f"fit_centerline needs an (n, 2) array of finite points, n >= 2, got shape {points.shape}")
    if not knot_spacing > 0:
        raise ValueError(f"fit_centerline: knot_spacing must be > 0 m, got {knot_spacing!r}")
    xy, s = _resample(points, SAMPLE_SPACING)
    length = float(s[-1])
    if length < MIN_ROUTE_LENGTH:
        raise ValueError(f"the centerline is {length:.2f} m long, shorter than {MIN_ROUTE_LENGTH:g} m")
    n = max(1, int(round(length / knot_spacing)))
    knots = np.linspace(0.0, length, n + 1)
    # start: a linear fit of the heading, psi(s) = psi0 + integral of the piecewise-linear
    # curvature, to the headings of the original chords at their midpoints (exact on an arc)
    keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-9])
    v = points[keep]
    chords = np.diff(v, axis=0)
    c_len = np.hypot(*chords.T)
    c_mid = np.concatenate([[0.0], np.cumsum(c_len)])[:-1] + 0.5 * c_len
    c_mid *= length / max(float(np.sum(c_len)), 1e-12)
    c_psi = np.unwrap(np.arctan2(chords[:, 1], chords[:, 0]))
    hats = np.eye(n + 1)
    basis = np.empty((len(s), n + 1))
    for j in range(n + 1):  # integral of the j-th hat function over [0, s]
        kj = np.interp(s, knots, hats[j])
        basis[:, j] = np.concatenate([[0.0], np.cumsum(0.5 * (kj[1:] + kj[:-1]) * np.diff(s))])
    a = np.column_stack([np.ones(len(c_mid)), np.array([np.interp(c_mid, s, basis[:, j]) for j in range(n + 1)]).T])
    w = math.sqrt(SMOOTHING)
    d2 = np.zeros((max(0, n - 1), n + 2))
    for i in range(n - 1):
        d2[i, i + 1:i + 4] = (w, -2 * w, w)
    sol0 = np.linalg.lstsq(np.vstack([a, d2]), np.concatenate([c_psi, np.zeros(len(d2))]), rcond=None)[0]
    p0 = np.concatenate([[xy[0, 0], xy[0, 1], sol0[0]], sol0[1:]])
    w = math.sqrt(SMOOTHING)

    def residual(p: np.ndarray) -> np.ndarray:
        _, x, y = _integrate(p, s, knots)
        k = p[3:]
        smooth = w * np.diff(k, 2) if len(k) > 2 else np.zeros(0)
        return np.concatenate([x - xy[:, 0], y - xy[:, 1], smooth])

    sol = least_squares(residual, p0, method="lm", max_nfev=100 * len(p0))
    p = sol.x
    x0, y0, psi0, k = float(p[0]), float(p[1]), float(p[2]), p[3:]
    segments = []
    for i in range(n):
        ka, kb, h = float(k[i]), float(k[i + 1]), float(knots[i + 1] - knots[i])
        if abs(ka) < 1e-9 and abs(kb) < 1e-9:
            segments.append(Straight(h))
        elif ka == kb:
            segments.append(Arc(1.0 / ka, abs(ka) * h))
        else:
            segments.append(Clothoid(h, ka, kb))
    path = Path(_merged(segments), x0, y0, psi0)
    px, py = path.position(s)
    return path, float(np.max(np.hypot(px - xy[:, 0], py - xy[:, 1])))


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


def _route(source: str, network, start, goal, length_limit: float):
    """The merged lanelet and its lanelet ids that reach the goal (the longest if no goal position)."""
    from commonroad.scenario.lanelet import Lanelet

    merged, jobs = Lanelet.all_lanelets_by_merging_successors_from_lanelet(start, network, max_length=length_limit)
    goal_lanelets = set()
    if goal.lanelets_of_goal_position:
        for ids in goal.lanelets_of_goal_position.values():
            goal_lanelets.update(ids)
    polygons = _goal_polygons(goal)
    if not goal_lanelets and not polygons:
        k = int(np.argmax([m.distance[-1] for m in merged]))
        return merged[k], list(jobs[k]), None
    import shapely

    for m, ids in zip(merged, jobs):
        if goal_lanelets & set(ids):
            return m, list(ids), polygons
        line = shapely.LineString(m.center_vertices)
        if any(line.intersects(p) for p in polygons):
            return m, list(ids), polygons
    raise _fail(source, f"no route along the successors of lanelet {start.lanelet_id} reaches the goal "
                        f"(routes tried: {[list(j) for j in jobs]})")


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
    dense, _ = _resample(pts, 0.5 * EDGE_BIN)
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
    merged, route_ids, goal_polys = _route(source, network, start, problem.goal, 10_000.0)

    # the centerline from the initial position's foot point to the goal's far end (or the route's end)
    c, cs = _resample(np.asarray(merged.center_vertices, dtype=float), SAMPLE_SPACING)
    pos = np.asarray(init.position, dtype=float)
    i0 = int(np.argmin(np.hypot(*(c - pos).T)))
    i1 = len(c)
    if goal_polys:
        import shapely

        inside = [i for i in range(i0, len(c)) if any(p.covers(shapely.Point(c[i])) for p in goal_polys)]
        if not inside:
            raise _fail(source, f"the route's centerline (lanelets {route_ids}) does not pass through the goal")
        i1 = inside[-1] + 1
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
    widened: list[int] = []
    for lid in route_ids:
        ll = network.find_lanelet_by_id(lid)
        for side, arr in (("left", left), ("right", right)):
            pts, extra = _bound(network, ll, side, adjacent_lanes)
            widened += extra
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
        ring, _ = _resample(ring, 0.25)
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
            "time_step": float(cr.dt), "source": path.name, "lanelets": [int(i) for i in route_ids],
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
