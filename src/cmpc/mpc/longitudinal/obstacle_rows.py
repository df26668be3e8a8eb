"""Bounds on the predicted state from road edges, obstacles and the lead vehicle
(docs/design.md, "Speed and braking").

Everything here depends on the predicted progress ``s``, which the QP decides; the rules below
turn it into rows that are linear in the stage state, placed with the previous plan's ``s``
(``s_bar``):

- **Road edges** (piecewise constant in ``s``, they jump): at node k the tightest edge over the
  s-window the node may cover, ``[s_bar_(k-1), s_bar_(k+1)]``, sampled every
  :data:`EDGE_SAMPLE` metres and at both ends; slope 0 in ``s``.
- **Regions** (a pop-out region, an observed obstacle): per trajectory and region one row per
  node, in one of three modes chosen from that trajectory's previous plan (:func:`choose_mode`):
  ``STOP`` (front bumper ``s + front <= s_start - clearance``), ``CLEAR`` (the car is past the
  region before it becomes active: rear bumper ``s - rear >= s_end + clearance``) or ``PASS_LEFT``
  / ``PASS_RIGHT`` (``e`` beyond the region's side by ``clearance + width/2`` at the nodes where
  the previous plan's body overlaps the region's s-range widened by the clearance). Rows hold at
  nodes whose absolute time is at least the region's activation time. The mode is the one the
  previous plan comes closest to meeting (:func:`choose_mode`).
- **Lead vehicle**: ``s + front <= s_lead(t_k) - gap`` at every node, with the lead at its
  measured speed, or braking at ``decel`` until it stops.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import Enum

import numpy as np

from cmpc.physics.obstacles import LeadState, Region
from cmpc.physics.road import RoadEdges

__all__ = [
    "EDGE_SAMPLE",
    "MODE_TOLERANCE",
    "Mode",
    "RegionTask",
    "tight_edges",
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
        Absolute time from which the region may be occupied [s].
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


def _side_room(task: RegionTask, left_edge: float, right_edge: float, width: float):
    """Whether the car fits left and right of the region: ``(left_ok, right_ok)``."""
    need = task.clearance + width
    r = task.region
    return left_edge - r.e_max >= need, r.e_min - right_edge >= need


def choose_mode(
    task: RegionTask,
    t: float,
    node_times: np.ndarray,
    s_plan: np.ndarray | None,
    e_plan: np.ndarray | None,
    state_s: float,
    state_ux: float,
    *,
    front: float,
    rear: float,
    width: float,
    decel: float,
    edges: RoadEdges,
) -> Mode:
    """The mode of one region for one trajectory (docs/design.md, "Pass or stop").

    With a previous plan: the mode whose row the plan comes closest to meeting (its largest
    miss over the nodes from ``t_active`` on, in metres: ``STOP`` by the front bumper, ``CLEAR`` by
    the rear bumper, a pass by ``e`` where the body overlaps the region; a pass only on a side
    with room), preferring ``STOP``, then ``CLEAR``, then a pass among modes within
    :data:`MODE_TOLERANCE` of the closest. A plan that meets a mode's row keeps that mode.
    Without one (the first step): ``STOP`` if the car can stop
    before the region at ``decel``, else ``CLEAR`` if at its speed it is past before
    ``t_active``, else a pass on the side with more room, else ``STOP``.

    Parameters
    ----------
    task : RegionTask
    t : float
        This step's time [s].
    node_times : ndarray, shape (N+1,)
        Node times after ``t`` [s].
    s_plan, e_plan : ndarray, shape (N+1,), or None
        The trajectory's previous plan shifted to this step (None: no plan yet).
    state_s, state_ux : float
        Measured progress [m] and speed [m/s].
    front, rear, width : float
        Body extent from the CG [m] and width [m].
    decel : float
        Deceleration of the stopping-distance test [m/s^2] (> 0).
    edges : RoadEdges
        The trajectory's road edges (room beside the region).
    """
    r, c = task.region, task.clearance
    stop_at = r.s_start - c - front  # largest CG progress of a stop
    clear_at = r.s_end + c + rear  # smallest CG progress of a clear pass
    mid = np.array([0.5 * (r.s_start + r.s_end)])
    left_ok, right_ok = _side_room(task, float(edges.left_at(mid)[0]), float(edges.right_at(mid)[0]), width)
    active = t + node_times >= task.t_active
    if s_plan is not None:
        if not active.any():
            return Mode.STOP
        # How far the previous plan is from meeting each mode's row [m]; the closest mode wins,
        # in the order STOP, CLEAR, PASS where they are within MODE_TOLERANCE of each other.
        miss = {Mode.STOP: float(np.max(s_plan[active] - stop_at)),
                Mode.CLEAR: float(np.max(clear_at - s_plan[active]))}
        over = active & (s_plan + front >= r.s_start - c) & (s_plan - rear <= r.s_end + c)
        half = c + 0.5 * width
        e_over = e_plan[over] if over.any() else np.zeros(1)
        if left_ok:
            miss[Mode.PASS_LEFT] = float(np.max(r.e_max + half - e_over))
        if right_ok:
            miss[Mode.PASS_RIGHT] = float(np.max(e_over - (r.e_min - half)))
        best = min(miss.values())
        for mode in (Mode.STOP, Mode.CLEAR, Mode.PASS_LEFT, Mode.PASS_RIGHT):
            if mode in miss and miss[mode] <= max(best, 0.0) + MODE_TOLERANCE:
                return mode
    ux = max(float(state_ux), 0.0)
    if stop_at - state_s >= ux * ux / (2.0 * decel):
        return Mode.STOP
    if state_s + ux * max(task.t_active - t, 0.0) >= clear_at:
        return Mode.CLEAR
    if left_ok or right_ok:
        room_left = float(edges.left_at(mid)[0]) - r.e_max
        room_right = r.e_min - float(edges.right_at(mid)[0])
        return Mode.PASS_LEFT if (left_ok and (room_left >= room_right or not right_ok)) else Mode.PASS_RIGHT
    return Mode.STOP


def region_row(task: RegionTask, mode: Mode, t: float, node_times: np.ndarray, s_bar: np.ndarray, *,
               front: float, rear: float, width: float):
    """The row ``a_e e + a_s s <= b`` of one region at nodes 1..N.

    Parameters
    ----------
    task : RegionTask
    mode : Mode
    t : float
        This step's time [s].
    node_times : ndarray, shape (N+1,)
        Node times after ``t`` [s].
    s_bar : ndarray, shape (N+1,)
        The previous plan's progress (where a pass overlaps the region) [m].
    front, rear, width : float
        Body extent from the CG [m] and width [m].

    Returns
    -------
    (ndarray, ndarray, ndarray)
        ``a_e``, ``a_s``, ``b`` at nodes 1..N, shape (N,) each; ``b = inf`` where no row holds.
    """
    r, c = task.region, task.clearance
    n = node_times.size - 1
    active = (t + node_times[1:]) >= task.t_active
    a_e, a_s, b = np.zeros(n), np.zeros(n), np.full(n, np.inf)
    if mode is Mode.STOP:
        a_s[:] = 1.0
        b[active] = r.s_start - c - front
    elif mode is Mode.CLEAR:
        a_s[:] = -1.0
        b[active] = -(r.s_end + c + rear)
    else:
        sb = s_bar[1:]
        over = active & (sb + front >= r.s_start - c) & (sb - rear <= r.s_end + c)
        if mode is Mode.PASS_LEFT:  # e >= e_max + c + w/2
            a_e[:] = -1.0
            b[over] = -(r.e_max + c + 0.5 * width)
        else:  # e <= e_min - c - w/2
            a_e[:] = 1.0
            b[over] = r.e_min - c - 0.5 * width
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
    if decel is None:
        travel = v * tau
    else:
        t_stop = v / decel
        tt = np.minimum(tau, t_stop)
        travel = v * tt - 0.5 * decel * tt**2
    return lead.s_rear + travel - gap - front
