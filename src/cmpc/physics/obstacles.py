"""What the controller observes of other road users at one control step (docs/design.md, 'Speed
and braking').

Path coordinates throughout: progress ``s`` and lateral offset ``e`` (positive left). The car's
body spans ``[s - rear, s + front]`` by ``[e - width/2, e + width/2]`` with the overhangs of
:func:`body_extent`.
"""

from __future__ import annotations

from dataclasses import dataclass

from cmpc.checks import check_real

__all__ = ["Region", "LeadState", "Observation", "body_extent", "BODY_OVERHANG"]

BODY_OVERHANG = 0.9  # [m] bumper beyond each axle (a compact car's; cmpc's choice)


def body_extent(a: float, b: float) -> tuple[float, float]:
    """Distances from the CG to the front and to the rear bumper [m]: ``(a + 0.9, b + 0.9)``.

    Parameters
    ----------
    a, b : float
        CG to front and to rear axle [m].
    """
    return a + BODY_OVERHANG, b + BODY_OVERHANG


@dataclass(frozen=True)
class Region:
    """A box in path coordinates that an obstacle occupies.

    Attributes
    ----------
    s_start, s_end : float
        Progress range [m], ``s_start <= s_end``.
    e_min, e_max : float
        Lateral range [m], ``e_min <= e_max``.
    """

    s_start: float
    s_end: float
    e_min: float
    e_max: float

    def __post_init__(self) -> None:
        for name in ("s_start", "s_end", "e_min", "e_max"):
            object.__setattr__(self, name, check_real("Region", name, getattr(self, name), unit="m"))
        if self.s_start > self.s_end or self.e_min > self.e_max:
            raise ValueError(f"Region needs s_start <= s_end and e_min <= e_max, got {self}")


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
