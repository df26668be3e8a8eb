"""The other road users of a scenario, as the plant knows them (docs/design.md, 'Speed and
braking').

The plant holds the truth: whether and when a pedestrian steps into the road, whether and when
the lead vehicle brakes. The controller sees only what a car would observe
(:class:`cmpc.physics.obstacles.Observation`): a pedestrian once it is in the road, the lead's
position and speed.
"""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.checks import check_real

__all__ = ["Pedestrian", "LeadVehicle"]


@dataclass(frozen=True)
class Pedestrian:
    """A pedestrian beside the road who may walk across it.

    It stands at ``(s, e_start)`` until ``t_cross``, then walks toward ``e_end`` at ``speed``
    and stays there. ``t_cross = None``: it never crosses. Its footprint is a square of side
    ``size`` centred on it.

    Attributes
    ----------
    s : float
        Progress of its crossing line [m].
    e_start, e_end : float
        Lateral position before and after crossing [m] (different).
    speed : float
        Walking speed [m/s] (> 0).
    t_cross : float or None
        Scenario time it starts walking [s] (>= 0), or None.
    size : float
        Side of its footprint [m] (> 0).
    """

    s: float
    e_start: float
    e_end: float
    speed: float = 1.5
    t_cross: float | None = None
    size: float = 0.6

    def __post_init__(self) -> None:
        own = "Pedestrian"
        for name in ("s", "e_start", "e_end"):
            object.__setattr__(self, name, check_real(own, name, getattr(self, name), unit="m"))
        if self.e_start == self.e_end:
            raise ValueError(f"Pedestrian needs e_start != e_end, got {self.e_start:g} for both")
        object.__setattr__(self, "speed", check_real(own, "speed", self.speed, gt=0, unit="m/s"))
        if self.t_cross is not None:
            object.__setattr__(self, "t_cross", check_real(own, "t_cross", self.t_cross, ge=0, unit="s"))
        object.__setattr__(self, "size", check_real(own, "size", self.size, gt=0, unit="m"))


@dataclass(frozen=True)
class LeadVehicle:
    """A car ahead on the path, driving at a constant speed until it brakes.

    Attributes
    ----------
    gap0 : float
        Initial bumper-to-bumper distance ahead of the ego car [m] (> 0).
    ux0 : float
        Its speed until it brakes [m/s] (>= 0).
    t_brake : float or None
        Scenario time it starts braking [s] (>= 0), or None (never).
    decel : float
        Its deceleration once braking, until it stops [m/s^2] (> 0).
    length : float
        Its length [m] (> 0).
    """

    gap0: float
    ux0: float
    t_brake: float | None = None
    decel: float = 6.0
    length: float = 4.5

    def __post_init__(self) -> None:
        own = "LeadVehicle"
        object.__setattr__(self, "gap0", check_real(own, "gap0", self.gap0, gt=0, unit="m"))
        object.__setattr__(self, "ux0", check_real(own, "ux0", self.ux0, ge=0, unit="m/s"))
        if self.t_brake is not None:
            object.__setattr__(self, "t_brake", check_real(own, "t_brake", self.t_brake, ge=0, unit="s"))
        object.__setattr__(self, "decel", check_real(own, "decel", self.decel, gt=0, unit="m/s^2"))
        object.__setattr__(self, "length", check_real(own, "length", self.length, gt=0, unit="m"))
