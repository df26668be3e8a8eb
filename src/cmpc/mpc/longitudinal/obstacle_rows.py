"""Bounds on the predicted state from road edges, obstacles and the lead vehicle
(docs/design.md, "Speed and braking").

Everything here depends on the predicted progress ``s``, which the QP decides; the rules below
turn it into rows that are linear in the stage state, placed with the previous plan's ``s``
(``s_bar``):

- **Road edges** (piecewise constant in ``s``, they jump): at node k the tightest edge over the
  s-window the node may cover, ``[s_bar_(k-1), s_bar_(k+1)]``, sampled every
  :data:`EDGE_SAMPLE` metres and at both ends; slope 0 in ``s``.
- **Regions** (a pop-out region, an observed obstacle): per trajectory and region one row per
  node, in one of four modes (:class:`Mode`), against the part of the region occupied at the
  node's time (:func:`occupied_at`; a region whose obstacle enters at a speed grows from its
  onset on). ``STOP`` (front bumper ``s + front <= s_start - clearance``) and ``CLEAR`` (rear
  bumper ``s - rear >= s_end + clearance``) hold at the nodes where the occupied part reaches
  the car's lateral band, the previous plan's ``e +- (width/2 + clearance)``; ``PASS_LEFT`` /
  ``PASS_RIGHT`` keep ``e`` beyond the occupied part by ``clearance + width/2`` at the nodes
  where the previous plan's body overlaps the region's s-range widened by the clearance. The
  mode (:func:`choose_mode`): of the modes the car can still meet from the measured state, the
  one the nominal's previous plan comes closest to meeting; if none, the least infeasible.
- **Lead vehicle**: ``s + front <= s_lead(t_k) - gap`` at every node, with the lead at its
  measured speed, or braking at ``decel`` until it stops.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from enum import Enum

import numpy as np

from cmpc.physics.obstacles import LeadState, Region, braking_travel
from cmpc.physics.road import RoadEdges

__all__ = [
    "EDGE_SAMPLE",
    "MODE_TOLERANCE",
    "Mode",
    "RegionTask",
    "tight_edges",
    "occupied_at",
    "stopping_distance",
    "CarLimits",
    "feasibility_misses",
    "plan_misses",
    "MODE_ORDER",
    "choose_mode",
    "region_row",
    "lead_bound",
]

EDGE_SAMPLE = 0.5  # [m] spacing of the edge samples over a node's s-window
# [m] a previous plan within this of a mode's bound still counts as in that mode (the QP's
# interior-point solution sits a hair inside a soft bound it meets).
MODE_TOLERANCE = 0.05


class Mode(Enum):
    """How a trajectory keeps clear of a region (see the module notes)."""

    STOP = "stop"
    CLEAR = "clear"
    PASS_LEFT = "pass_left"
    PASS_RIGHT = "pass_right"


@dataclass(frozen=True)
class RegionTask:
    """A region one trajectory must keep clear of: where, from when, with what clearance.

    Attributes
    ----------
    region : Region
    t_active : float
        Absolute time from which the region may be occupied [s]; the onset of a step at ``t``
        is ``max(t, t_active)`` (:func:`occupied_at`).
    clearance : float
        Distance kept between the body and the region [m].
    """

    region: Region
    t_active: float
    clearance: float


def tight_edges(edges: RoadEdges, s_nodes: np.ndarray, s_prev: np.ndarray, s_next: np.ndarray):
    """The tightest right and left edge over each node's s-window ``[s_prev, s_next]``.

    Parameters
    ----------
    edges : RoadEdges
    s_nodes, s_prev, s_next : ndarray, shape (n,)
        Each node's progress and the two ends of its window [m].

    Returns
    -------
    (ndarray, ndarray)
        The largest right edge and the smallest left edge over each window [m].
    """
    lo = np.minimum(np.minimum(s_prev, s_next), s_nodes)
    hi = np.maximum(np.maximum(s_prev, s_next), s_nodes)
    if not edges.overrides:
        return np.full(s_nodes.shape, edges.right), np.full(s_nodes.shape, edges.left)
    count = int(np.ceil(np.max(hi - lo, initial=0.0) / EDGE_SAMPLE)) + 1
    frac = np.linspace(0.0, 1.0, max(count, 2))
    samples = lo[:, None] + (hi - lo)[:, None] * frac[None, :]
    samples = np.concatenate((samples, s_nodes[:, None]), axis=1)
    # Breakpoints of the overrides inside a window are where the edges jump: sample them too.
    right, left = edges.right_at(samples).max(axis=1), edges.left_at(samples).min(axis=1)
    for ov in edges.overrides:
        for b in (ov.s_start, ov.s_end):
            if np.isfinite(b):
                inside = (lo <= b) & (b <= hi)
                if inside.any():
                    right[inside] = np.maximum(right[inside], edges.right_at(np.array([b]))[0])
                    left[inside] = np.minimum(left[inside], edges.left_at(np.array([b]))[0])
    return right, left


def occupied_at(task: RegionTask, t: float, node_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The lateral range of the region occupied at each node: ``(lo, hi)`` [m].

    The onset is ``max(t, t_active)``: a region whose obstacle enters at a speed is assumed to
    start entering now, or at ``t_active`` if that is later; a whole region is occupied from
    ``t_active`` on. Empty (``lo = +inf``, ``hi = -inf``) before the onset.

    Parameters
    ----------
    task : RegionTask
    t : float
        This step's time [s].
    node_times : ndarray, shape (n,)
        Node times after ``t`` [s].
    """
    return task.region.occupied(t + node_times - max(t, task.t_active))


def stopping_distance(ux: float, decel: float, jerk: float, decel_now: float = 0.0) -> float:
    """Distance to a standstill from ``ux``, the deceleration ramped at ``jerk`` from ``decel_now`` up to ``decel`` [m].

    Parameters
    ----------
    ux : float
        Speed [m/s] (clipped at 0).
    decel : float
        Full deceleration [m/s^2] (> 0).
    jerk : float
        Ramp of the deceleration [m/s^3] (> 0).
    decel_now : float
        Deceleration at the start [m/s^2] (clipped to ``[0, decel]``; 0: the car may be driving).
    """
    v = max(float(ux), 0.0)
    a0 = min(max(float(decel_now), 0.0), decel)
    t_ramp = (decel - a0) / jerk
    v_ramp = a0 * t_ramp + 0.5 * jerk * t_ramp**2  # speed lost over the ramp
    if v <= v_ramp:  # stopped during the ramp: a0 t + jerk t^2 / 2 = v
        ts = (-a0 + math.sqrt(a0 * a0 + 2.0 * jerk * v)) / jerk
        return v * ts - 0.5 * a0 * ts**2 - jerk * ts**3 / 6.0
    v1 = v - v_ramp
    return v * t_ramp - 0.5 * a0 * t_ramp**2 - jerk * t_ramp**3 / 6.0 + v1 * v1 / (2.0 * decel)


@dataclass(frozen=True)
class CarLimits:
    """What the mode rule assumes the car can do (:func:`feasibility_misses`).

    Attributes
    ----------
    front, rear, width : float
        Body extent from the CG [m] and width [m].
    decel : float
        Deceleration of a stop [m/s^2] (> 0).
    jerk : float
        Ramp of that deceleration [m/s^3] (> 0).
    lateral_accel : float
        Lateral acceleration of a move aside, rest to rest [m/s^2] (> 0).
    decel_now : float
        The deceleration the ramp starts from [m/s^2] (the applied force's; 0 when driving).
    """

    front: float
    rear: float
    width: float
    decel: float
    jerk: float
    lateral_accel: float
    decel_now: float = 0.0


def _bounds(task: RegionTask, car: CarLimits) -> tuple[float, float, float]:
    """CG progress of a stop's line and of a clear pass, and half the band's width [m]."""
    r, c = task.region, task.clearance
    return r.s_start - c - car.front, r.s_end + c + car.rear, c + 0.5 * car.width


def feasibility_misses(task: RegionTask, t: float, state_s: float, state_e: float, state_ux: float,
                       car: CarLimits, edges: RoadEdges) -> dict[Mode, float]:
    """How far the car is, from the measured state, from being able to meet each mode [m].

    <= 0: the mode can still be met. ``STOP``: the stopping distance (:func:`stopping_distance`)
    beyond the stop line. ``CLEAR``: at its speed, how far the CG is short of a clear pass when
    the occupied part reaches the car's band (``e +- (width/2 + clearance)``). A pass: at its
    speed the body overlaps the region's widened s-range from ``t_in`` to ``t_out``; the CG
    must be beside the occupied part at ``t_out`` (its widest over the overlap) by ``clearance
    + width/2``: the miss is the larger of how far that is beyond the road edge (less
    ``width/2``) and how much more than a rest-to-rest move at ``lateral_accel`` in ``t_in``
    (``lateral_accel t_in^2 / 4``) it needs.

    Parameters
    ----------
    task : RegionTask
    t : float
        This step's time [s].
    state_s, state_e, state_ux : float
        Measured progress [m], lateral offset [m] and speed [m/s].
    car : CarLimits
    edges : RoadEdges
        The trajectory's road edges (at the region's middle).
    """
    r = task.region
    stop_at, clear_at, half = _bounds(task, car)
    ux = max(float(state_ux), 0.0)
    onset = max(t, task.t_active) - t  # [s] after now
    out: dict[Mode, float] = {}
    reach = onset + r.reach_time(state_e - half, state_e + half)
    if math.isinf(reach):
        out[Mode.STOP] = out[Mode.CLEAR] = -math.inf
    else:
        out[Mode.STOP] = state_s + stopping_distance(ux, car.decel, car.jerk, car.decel_now) - stop_at
        out[Mode.CLEAR] = clear_at - state_s - ux * reach
    # At its speed: when the body starts and stops overlapping the widened s-range.
    moving = ux > 1e-3
    t_in = max(stop_at - state_s, 0.0) / ux if moving else (0.0 if state_s >= stop_at else math.inf)
    t_out = max(clear_at - state_s, 0.0) / ux if moving else math.inf
    mid = np.array([0.5 * (r.s_start + r.s_end)])
    left_room = float(edges.left_at(mid)[0]) - 0.5 * car.width
    right_room = float(edges.right_at(mid)[0]) + 0.5 * car.width
    lo, hi = r.occupied(np.array([t_out - onset if math.isfinite(t_out) else math.inf]))
    move = 0.25 * car.lateral_accel * t_in * t_in if math.isfinite(t_in) else math.inf
    if state_s - car.rear > r.s_end + task.clearance or hi[0] < lo[0]:  # past it, or never occupied
        out[Mode.PASS_LEFT] = out[Mode.PASS_RIGHT] = -math.inf
    else:
        need_left = float(hi[0]) + half
        out[Mode.PASS_LEFT] = max(need_left - left_room, need_left - state_e - move)
        need_right = float(lo[0]) - half
        out[Mode.PASS_RIGHT] = max(right_room - need_right, state_e - need_right - move)
    return out


def plan_misses(task: RegionTask, t: float, node_times: np.ndarray, s_plan: np.ndarray, e_plan: np.ndarray,
                car: CarLimits) -> dict[Mode, float]:
    """How far a plan is from meeting each mode's row [m] (<= 0: it meets it), at nodes 1..N.

    The rows of :func:`region_row` placed with the plan itself: ``STOP`` by the front bumper and
    ``CLEAR`` by the rear bumper at the nodes where the occupied part reaches the plan's band, a
    pass by ``e`` at the nodes where the plan's body overlaps the region; a mode with no such
    node is met (-inf).

    Parameters
    ----------
    task : RegionTask
    t : float
        This step's time [s].
    node_times : ndarray, shape (N+1,)
        Node times after ``t`` [s].
    s_plan, e_plan : ndarray, shape (N+1,)
        The plan's progress and lateral offset [m].
    car : CarLimits
    """
    stop_at, clear_at, half = _bounds(task, car)
    lo, hi = occupied_at(task, t, node_times[1:])
    s, e = s_plan[1:], e_plan[1:]
    band = (lo <= e + half) & (hi >= e - half)
    over = _overlap_nodes(task, s, car.front, car.rear) & (hi >= lo)

    def worst(values, where):
        return float(np.max(values[where])) if where.any() else -math.inf

    return {Mode.STOP: worst(s - stop_at, band), Mode.CLEAR: worst(clear_at - s, band),
            Mode.PASS_LEFT: worst(hi + half - e, over), Mode.PASS_RIGHT: worst(e - (lo - half), over)}


def _overlap_nodes(task: RegionTask, s: np.ndarray, front: float, rear: float) -> np.ndarray:
    """Nodes where the body ``[s - rear, s + front]`` overlaps the region's s-range widened by the clearance."""
    r, c = task.region, task.clearance
    return (s + front >= r.s_start - c) & (s - rear <= r.s_end + c)


MODE_ORDER = (Mode.STOP, Mode.CLEAR, Mode.PASS_LEFT, Mode.PASS_RIGHT)


def choose_mode(task: RegionTask, t: float, node_times: np.ndarray, state_s: float, state_e: float,
                state_ux: float, s_plan: np.ndarray | None, e_plan: np.ndarray | None, *,
                car: CarLimits, edges: RoadEdges) -> Mode:
    """The mode of one region for one trajectory (docs/design.md, "Pass or stop").

    First the modes the car can still meet from the measured state
    (:func:`feasibility_misses` within :data:`MODE_TOLERANCE`); among them the one the nominal's
    previous plan (``s_plan``, ``e_plan``: where the car wants to go) comes closest to meeting
    (:func:`plan_misses`, a met row counts as 0), ties to the first of ``STOP``, ``CLEAR``,
    ``PASS_LEFT``, ``PASS_RIGHT``. If none can be met, the least infeasible. Without a plan (the
    first step) the same, with every feasible mode tied.

    Parameters
    ----------
    task : RegionTask
    t : float
        This step's time [s].
    node_times : ndarray, shape (N+1,)
        Node times after ``t`` [s].
    state_s, state_e, state_ux : float
        Measured progress [m], lateral offset [m] and speed [m/s].
    s_plan, e_plan : ndarray, shape (N+1,), or None
        The nominal's previous plan shifted to this step (None: no plan yet).
    car : CarLimits
    edges : RoadEdges
        The trajectory's road edges.
    """
    reach = feasibility_misses(task, t, state_s, state_e, state_ux, car, edges)
    feasible = [m for m in MODE_ORDER if reach[m] <= MODE_TOLERANCE]
    if not feasible:
        best = min(reach.values())
        return next(m for m in MODE_ORDER if reach[m] <= best + MODE_TOLERANCE)
    if s_plan is None or e_plan is None or len(feasible) == 1:
        return feasible[0]
    miss = plan_misses(task, t, node_times, s_plan, e_plan, car)
    score = {m: max(miss[m], 0.0) for m in feasible}
    best = min(score.values())
    return next(m for m in feasible if score[m] <= best + MODE_TOLERANCE)


def region_row(task: RegionTask, mode: Mode, t: float, node_times: np.ndarray, s_bar: np.ndarray,
               e_bar: np.ndarray, *, front: float, rear: float, width: float):
    """The row ``a_e e + a_s s <= b`` of one region at nodes 1..N.

    Parameters
    ----------
    task : RegionTask
    mode : Mode
    t : float
        This step's time [s].
    node_times : ndarray, shape (N+1,)
        Node times after ``t`` [s].
    s_bar, e_bar : ndarray, shape (N+1,)
        The trajectory's previous plan: where a pass overlaps the region, where its band is [m].
    front, rear, width : float
        Body extent from the CG [m] and width [m].

    Returns
    -------
    (ndarray, ndarray, ndarray)
        ``a_e``, ``a_s``, ``b`` at nodes 1..N, shape (N,) each; ``b = inf`` where no row holds.
    """
    r, c = task.region, task.clearance
    n = node_times.size - 1
    half = c + 0.5 * width
    lo, hi = occupied_at(task, t, node_times[1:])
    eb = e_bar[1:]
    band = (lo <= eb + half) & (hi >= eb - half)
    a_e, a_s, b = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    if mode is Mode.STOP:
        a_s[:] = 1.0
        b[band] = r.s_start - c - front
    elif mode is Mode.CLEAR:
        a_s[:] = -1.0
        b[band] = -(r.s_end + c + rear)
    else:
        over = _overlap_nodes(task, s_bar[1:], front, rear) & (hi >= lo)
        if mode is Mode.PASS_LEFT:  # e >= hi + c + w/2
            a_e[:] = -1.0
            b[over] = -(hi[over] + half)
        else:  # e <= lo - c - w/2
            a_e[:] = 1.0
            b[over] = lo[over] - half
    return a_e, a_s, b


def lead_bound(lead: LeadState, node_times: np.ndarray, *, gap: float, front: float,
               decel: float | None = None) -> np.ndarray:
    """Largest CG progress at nodes 1..N behind the lead: ``s_lead(t_k) - gap - front`` [m].

    Parameters
    ----------
    lead : LeadState
        The lead's rear bumper and speed, measured now.
    node_times : ndarray, shape (N+1,)
        Node times after now [s].
    gap : float
        Bumper-to-bumper distance kept [m].
    front : float
        CG to front bumper [m].
    decel : float, optional
        The lead brakes at this deceleration until it stops [m/s^2]; None: constant speed.
    """
    tau = node_times[1:]
    v = lead.ux
    travel = v * tau if decel is None else braking_travel(v, decel, tau)
    return lead.s_rear + travel - gap - front
