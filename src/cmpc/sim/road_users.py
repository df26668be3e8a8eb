"""The other road users as the plant knows them, and what the car observes of them.

Pure functions of time (docs/design.md, "Road users and the closed loop"):

- a :class:`~cmpc.config.actors.Pedestrian` stands at ``(s, e_start)`` until ``t_cross``, then
  walks straight across at ``speed`` to ``e_end`` and stays there;
- a :class:`~cmpc.config.actors.LeadVehicle` drives on the path at ``ux0`` until ``t_brake``,
  then brakes at ``decel`` to a stop and stays stopped. Its rear bumper starts ``gap0`` ahead of
  the ego car's front bumper.

What the car sees (:func:`observe`): a pedestrian only once any part of its footprint is
inside the road edges, as the region of the rest of its crossing (its footprint swept from
where it is to ``e_end``), which, while it walks, it enters at its speed (:func:`seen_region`);
the lead always, as its rear bumper's progress and its speed.

Bodies in path coordinates: the ego car spans ``[s - rear, s + front]`` by
``[e - width/2, e + width/2]`` (:func:`cmpc.physics.obstacles.body_extent`; the heading error
is neglected, a few centimetres at the small angles of these scenarios); a pedestrian is a square
of side ``size`` about its position; the lead is ``length`` long from its rear bumper, on the
path (``|e| <= width/2``, the ego car's width).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from cmpc.config.actors import LeadVehicle, Pedestrian
from cmpc.physics.obstacles import LeadState, Observation, Region, body_extent
from cmpc.physics.road import RoadEdges
from cmpc.physics.vehicle import VehicleParams

__all__ = [
    "pedestrian_position",
    "pedestrian_done",
    "pedestrian_footprint",
    "lead_motion",
    "lead_region",
    "lead_start",
    "ego_box",
    "seen_region",
    "observe",
    "overlaps",
    "RoadUsers",
]


def pedestrian_position(p: Pedestrian, t: float) -> tuple[float, float]:
    """Where the pedestrian is at time ``t``: ``(s, e)`` [m].

    Parameters
    ----------
    p : Pedestrian
        The pedestrian.
    t : float
        Scenario time [s].
    """
    if p.t_cross is None or t <= p.t_cross:
        return p.s, p.e_start
    d = p.e_end - p.e_start
    walked = min(p.speed * (t - p.t_cross), abs(d))
    return p.s, p.e_start + math.copysign(walked, d)


def pedestrian_done(p: Pedestrian, t: float) -> bool:
    """The pedestrian will not move again after ``t`` (it never crosses, or has arrived).

    Parameters
    ----------
    p : Pedestrian
        The pedestrian.
    t : float
        Scenario time [s].
    """
    return p.t_cross is None or t >= p.t_cross + abs(p.e_end - p.e_start) / p.speed


def pedestrian_footprint(p: Pedestrian, t: float) -> Region:
    """The square the pedestrian occupies at ``t``.

    Parameters
    ----------
    p : Pedestrian
        The pedestrian.
    t : float
        Scenario time [s].
    """
    s, e = pedestrian_position(p, t)
    h = 0.5 * p.size
    return Region(s - h, s + h, e - h, e + h)


def seen_region(p: Pedestrian, t: float, edges: RoadEdges) -> Region | None:
    """What the car sees of a pedestrian at ``t``: the rest of its crossing, or None.

    None while no part of its footprint is inside the road edges (at its ``s``). Else its
    footprint swept from where it is to ``e_end``; while it walks, as a region it enters at its
    speed from the side it comes from, its footprint occupied now (``Region.depth0``): at
    ``tau`` seconds later the footprint swept over ``tau``, clipped at ``e_end``. Standing in the
    road before it walks, or arrived, the whole swept box.

    Parameters
    ----------
    p : Pedestrian
        The pedestrian.
    t : float
        Scenario time [s].
    edges : RoadEdges
        The road's edges.
    """
    box = pedestrian_footprint(p, t)
    s = p.s
    if box.e_min >= float(edges.left_at(s)) or box.e_max <= float(edges.right_at(s)):
        return None
    h = 0.5 * p.size
    e_min, e_max = min(box.e_min, p.e_end - h), max(box.e_max, p.e_end + h)
    walking = p.t_cross is not None and t > p.t_cross and not pedestrian_done(p, t)
    if not walking:
        return Region(box.s_start, box.s_end, e_min, e_max)
    side = "right" if p.e_end > p.e_start else "left"
    return Region(box.s_start, box.s_end, e_min, e_max, speed=p.speed, from_side=side,
                  depth0=min(p.size, e_max - e_min))


def lead_start(lead: LeadVehicle, params: VehicleParams, s0: float = 0.0) -> float:
    """The lead's rear-bumper progress at ``t = 0``: ``gap0`` ahead of the ego car's front bumper.

    Parameters
    ----------
    lead : LeadVehicle
        The lead vehicle.
    params : VehicleParams
        The ego car (its front overhang).
    s0 : float
        The ego car's initial progress [m].
    """
    return s0 + body_extent(params.a, params.b)[0] + lead.gap0


def lead_motion(lead: LeadVehicle, t: float, s_rear0: float) -> tuple[float, float]:
    """The lead's rear-bumper progress and speed at ``t``: ``(s_rear, ux)``.

    Parameters
    ----------
    lead : LeadVehicle
        The lead vehicle.
    t : float
        Scenario time [s] (>= 0).
    s_rear0 : float
        Its rear bumper's progress at ``t = 0`` [m] (:func:`lead_start`).
    """
    v, tb = lead.ux0, lead.t_brake
    if tb is None or t <= tb:
        return s_rear0 + v * t, v
    s_b = s_rear0 + v * tb
    t_stop = v / lead.decel
    if t - tb >= t_stop:  # stopped: exactly at rest (v - decel t_stop rounds to a few 1e-15)
        return s_b + 0.5 * v * t_stop, 0.0
    tau = t - tb  # braking time so far
    return s_b + v * tau - 0.5 * lead.decel * tau * tau, max(v - lead.decel * tau, 0.0)


def lead_region(lead: LeadVehicle, s_rear: float, width: float) -> Region:
    """The box the lead occupies: ``length`` from its rear bumper, ``width`` wide about the path.

    Parameters
    ----------
    lead : LeadVehicle
        The lead vehicle.
    s_rear : float
        Its rear bumper's progress [m].
    width : float
        Its width [m] (the ego car's: the scenario gives none).
    """
    return Region(s_rear, s_rear + lead.length, -0.5 * width, 0.5 * width)


def ego_box(state, params: VehicleParams) -> Region:
    """The ego car's body in path coordinates (module docstring).

    Parameters
    ----------
    state : array_like, shape (6,)
        ``[s, e, dpsi, ux, uy, r]``.
    params : VehicleParams
        Axle distances and width.
    """
    front, rear = body_extent(params.a, params.b)
    s, e = float(state[0]), float(state[1])
    w = 0.5 * params.width
    return Region(s - rear, s + front, e - w, e + w)


def overlaps(a: Region, b: Region) -> bool:
    """Whether two boxes share interior points (touching is not overlapping).

    Parameters
    ----------
    a, b : Region
        The boxes.
    """
    return a.s_start < b.s_end and b.s_start < a.s_end and a.e_min < b.e_max and b.e_min < a.e_max


def observe(
    pedestrians: tuple[Pedestrian, ...],
    lead: LeadVehicle | None,
    t: float,
    edges: RoadEdges,
    s_rear0: float = 0.0,
) -> Observation:
    """What the car observes at ``t`` (module docstring).

    Parameters
    ----------
    pedestrians : tuple of Pedestrian
        The scenario's pedestrians.
    lead : LeadVehicle or None
        The scenario's lead vehicle.
    t : float
        Scenario time [s].
    edges : RoadEdges
        The road's edges (a pedestrian is seen once it is inside them).
    s_rear0 : float
        The lead's rear-bumper progress at ``t = 0`` (:func:`lead_start`).
    """
    regions = tuple(r for p in pedestrians if (r := seen_region(p, t, edges)) is not None)
    state = None
    if lead is not None:
        s_rear, ux = lead_motion(lead, t, s_rear0)
        state = LeadState(s_rear, ux)
    return Observation(obstacles=regions, lead=state)


@dataclass(frozen=True)
class RoadUsers:
    """A scenario's road users with the ego car's geometry: what the loop asks of them each step.

    Parameters
    ----------
    pedestrians : tuple of Pedestrian
    lead : LeadVehicle or None
    edges : RoadEdges
        The road's edges.
    params : VehicleParams
        The ego car.
    s0 : float
        The ego car's initial progress [m].
    """

    pedestrians: tuple[Pedestrian, ...]
    lead: LeadVehicle | None
    edges: RoadEdges
    params: VehicleParams
    s0: float = 0.0

    @property
    def s_rear0(self) -> float:
        """The lead's rear bumper at ``t = 0`` [m] (0 without a lead)."""
        return 0.0 if self.lead is None else lead_start(self.lead, self.params, self.s0)

    def observe(self, t: float) -> Observation:
        """What the car sees at ``t`` (:func:`observe`).

        Parameters
        ----------
        t : float
            Scenario time [s].
        """
        return observe(self.pedestrians, self.lead, t, self.edges, self.s_rear0)

    def positions(self, t: float) -> tuple[list[tuple[float, float]], tuple[float, float] | None]:
        """Every pedestrian's ``(s, e)`` and the lead's ``(s_rear, ux)`` (None without one) at ``t``.

        Parameters
        ----------
        t : float
            Scenario time [s].
        """
        peds = [pedestrian_position(p, t) for p in self.pedestrians]
        return peds, None if self.lead is None else lead_motion(self.lead, t, self.s_rear0)

    def collision(self, state, t: float) -> str | None:
        """What the ego car's body overlaps at ``t`` (``"pedestrian 0"``, ``"lead"``), or None.

        Parameters
        ----------
        state : array_like, shape (6,)
            The ego car's state.
        t : float
            Scenario time [s].
        """
        ego = ego_box(state, self.params)
        for i, p in enumerate(self.pedestrians):
            if overlaps(ego, pedestrian_footprint(p, t)):
                return f"pedestrian {i}"
        if self.lead is not None:
            s_rear, _ = lead_motion(self.lead, t, self.s_rear0)
            if overlaps(ego, lead_region(self.lead, s_rear, self.params.width)):
                return "lead"
        return None

    def at_rest(self, t: float) -> bool:
        """Nobody will move again after ``t``: every pedestrian arrived (or never walks), the lead stopped.

        Parameters
        ----------
        t : float
            Scenario time [s].
        """
        if not all(pedestrian_done(p, t) for p in self.pedestrians):
            return False
        return self.lead is None or lead_motion(self.lead, t, self.s_rear0)[1] == 0.0
