"""What the controller observes of other road users at one control step (docs/design.md, 'Speed
and braking').

Path coordinates throughout: progress ``s`` and lateral offset ``e`` (positive left). The car's
body spans ``[s - rear, s + front]`` by ``[e - width/2, e + width/2]`` with the overhangs of
:func:`body_extent`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from cmpc.checks import check_real

__all__ = ["SIDES", "Region", "LeadState", "Observation", "body_extent", "braking_travel", "BODY_OVERHANG"]

BODY_OVERHANG = 0.9  # [m] bumper beyond each axle (a compact car's; cmpc's choice)


def body_extent(a: float, b: float) -> tuple[float, float]:
    """Distances from the CG to the front and to the rear bumper [m]: ``(a + 0.9, b + 0.9)``.

    Parameters
    ----------
    a, b : float
        CG to front and to rear axle [m].
    """
    return a + BODY_OVERHANG, b + BODY_OVERHANG


SIDES = ("right", "left")


def braking_travel(ux: float, decel: float, tau: np.ndarray) -> np.ndarray:
    """Distance a vehicle at ``ux`` covers in ``tau`` braking at ``decel`` until it stops [m].

    Parameters
    ----------
    ux : float
        Its speed now [m/s] (>= 0).
    decel : float
        Its deceleration [m/s^2] (> 0).
    tau : ndarray
        Times from now [s] (>= 0).
    """
    tt = np.minimum(tau, ux / decel)
    return ux * tt - 0.5 * decel * tt**2


@dataclass(frozen=True)
class Region:
    """A box in path coordinates that an obstacle occupies, whole or entering it from one side.

    Without ``speed`` the whole box is occupied from the onset on. With ``speed`` the obstacle
    enters from ``from_side`` and moves across: from the right (``"right"``) the occupied part at
    ``tau`` seconds after the onset is ``[e_min, min(e_max, e_min + depth0 + speed tau)]``; from
    the left its mirror ``[max(e_min, e_max - depth0 - speed tau), e_max]`` (:meth:`occupied`).
    Nothing is occupied before the onset, which the user of the region sets (a pop-out
    contingency's, an observation's time).

    Attributes
    ----------
    s_start, s_end : float
        Progress range [m], ``s_start <= s_end``.
    e_min, e_max : float
        Lateral range [m], ``e_min <= e_max``: all the obstacle may occupy.
    speed : float or None
        Lateral speed at which the occupied part grows [m/s] (> 0); None: whole at once.
    from_side : {"right", "left"}
        The side it enters from ("right": at ``e_min``, moving toward ``e_max``).
    depth0 : float
        Lateral extent occupied at the onset [m], in ``[0, e_max - e_min]`` (a pedestrian
        already in the road: its footprint).
    """

    s_start: float
    s_end: float
    e_min: float
    e_max: float
    speed: float | None = None
    from_side: str = "right"
    depth0: float = 0.0

    def __post_init__(self) -> None:
        for name in ("s_start", "s_end", "e_min", "e_max"):
            object.__setattr__(self, name, check_real("Region", name, getattr(self, name), unit="m"))
        if self.s_start > self.s_end or self.e_min > self.e_max:
            raise ValueError(f"Region needs s_start <= s_end and e_min <= e_max, got {self}")
        if self.speed is not None:
            object.__setattr__(self, "speed", check_real("Region", "speed", self.speed, gt=0, unit="m/s"))
        if self.from_side not in SIDES:
            raise ValueError(f"Region.from_side must be 'right' or 'left', got {self.from_side!r}")
        object.__setattr__(self, "depth0", check_real("Region", "depth0", self.depth0, ge=0,
                                                      le=self.e_max - self.e_min, unit="m"))

    def occupied(self, tau) -> tuple[np.ndarray, np.ndarray]:
        """The lateral range occupied ``tau`` seconds after the onset: ``(lo, hi)`` [m].

        Where nothing is occupied (``tau < 0``) ``lo = +inf`` and ``hi = -inf``, so that no
        interval overlaps it.

        Parameters
        ----------
        tau : array_like
            Time since the onset [s].
        """
        tau = np.asarray(tau, dtype=float)
        lo, hi = np.full(tau.shape, self.e_min), np.full(tau.shape, self.e_max)
        if self.speed is not None:
            reach = self.depth0 + self.speed * np.maximum(tau, 0.0)
            if self.from_side == "right":
                hi = np.minimum(self.e_max, self.e_min + reach)
            else:
                lo = np.maximum(self.e_min, self.e_max - reach)
        before = tau < 0.0
        return np.where(before, np.inf, lo), np.where(before, -np.inf, hi)

    def reach_time(self, e_lo: float, e_hi: float) -> float:
        """Seconds after the onset when the occupied part first meets ``[e_lo, e_hi]`` [s].

        0 when it meets it at the onset, ``inf`` when it never does.

        Parameters
        ----------
        e_lo, e_hi : float
            The lateral band [m], ``e_lo <= e_hi``.
        """
        if e_hi < self.e_min or e_lo > self.e_max:
            return math.inf
        if self.speed is None:
            return 0.0
        if self.from_side == "right":
            gap = e_lo - (self.e_min + self.depth0)
        else:
            gap = (self.e_max - self.depth0) - e_hi
        return max(gap, 0.0) / self.speed


@dataclass(frozen=True)
class LeadState:
    """The lead vehicle as measured: its rear bumper's progress and its speed.

    Attributes
    ----------
    s_rear : float
        Progress of its rear bumper [m].
    ux : float
        Its speed along the path [m/s] (>= 0).
    """

    s_rear: float
    ux: float

    def __post_init__(self) -> None:
        object.__setattr__(self, "s_rear", check_real("LeadState", "s_rear", self.s_rear, unit="m"))
        object.__setattr__(self, "ux", check_real("LeadState", "ux", self.ux, ge=0, unit="m/s"))


@dataclass(frozen=True)
class Observation:
    """Other road users as the car sees them now.

    Attributes
    ----------
    obstacles : tuple of Region
        Regions occupied in the road now (a pedestrian once it has stepped in: the rest of its
        crossing), which every trajectory must avoid.
    lead : LeadState or None
        The car ahead, if there is one.
    """

    obstacles: tuple[Region, ...] = ()
    lead: LeadState | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        for r in self.obstacles:
            if not isinstance(r, Region):
                raise ValueError(f"Observation.obstacles must hold Region objects, got {r!r}")
        if self.lead is not None and not isinstance(self.lead, LeadState):
            raise ValueError(f"Observation.lead must be a LeadState or None, got {self.lead!r}")
