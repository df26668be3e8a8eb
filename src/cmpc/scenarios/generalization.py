"""The generalization suite: turns built by a rule from a vehicle, a speed and a friction pair.

The reference turn is one point. This module builds the others from the geometry of a prepared
line (docs/design.md, "The generalization suite"): for a vehicle, a speed ``V``, a friction pair
``(mu_n, mu_c)`` (the surface and the low-friction patch the contingency models) and a
direction, :func:`turn_geometry` chooses the centerline radius ``R`` and the CG limit ``w`` so
that a controller holding the centerline must fail on the patch while a prepared line exists
with margin, and :func:`generalization_case` writes the scenario document (the patch placed
like the reference ``ice_turn``: over the whole width and 2 m beyond both edges, from 2 m
before the arc to its end).

The rule, with ``need = V^2 / (mu_c g)`` the smallest radius the patch can hold at ``V``: every
case is the reference turn (radius 16.5 m, CG limit 2.1 m, where ice at 5 m/s needs 25.48 m)
scaled by ``need / 25.48 m``, so that every case poses the same geometric problem:

- ``R = need / 1.544``: the centerline needs 54 % more friction than the patch gives, so DMPC
  (which follows it) cannot hold it (the rule's first condition is ``need > R``);
- the widest single arc of a 90 deg turn, ``rho = R + w (1 + cos(theta/2)) / (1 - cos(theta/2))
  = R + 5.83 w``, is ``1.128 need``: a prepared line exists with 12.8 % margin (the second
  condition is ``need <= rho / 1.1``).

The straight before the arc is the reference's 50 m scaled the same way (at least 50 m): a
point mass that swings out to the edge before the turn then needs the same lateral
acceleration, relative to the patch's friction, as in the reference (lengths scale with
``need``, accelerations with ``V^2 / need``). The straight after it is 50 m. The road's edges
are at ``+-(w + width / 2)`` (the reference's body width, 1.8 m).The controller keeps the paper's
horizon (10 x 20 ms + 40 x 300 ms) in every case: stretching its long stages with the time the
turn takes (``need / V``) was measured and made the large turns worse, and appending stages of
the paper's length (``[controller] preview_multiple``) lets the plans see the turn but was not
enough (docs/design.md, "Sequential linearization and the horizon rule"). A case whose
widest line needs more steer than the vehicle has (kinematically, ``atan(L / rho)``) is rejected:
it would test the steer limit, not the friction.

>>> from cmpc.scenarios.generalization import turn_geometry
>>> g = turn_geometry(10.0, 0.25)
>>> round(g.need, 1), round(g.radius, 1), round(g.cg_limit, 2), round(g.margin, 3)
(40.8, 26.4, 3.36, 1.128)
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = [
    "VEHICLES",
    "FRICTION_PAIRS",
    "SPEEDS",
    "DIRECTIONS",
    "TurnGeometry",
    "turn_geometry",
    "generalization_case",
    "suite_cases",
    "ci_subset",
    "latin_square_cases",
    "REFERENCE_RADIUS",
    "REFERENCE_CG_LIMIT",
    "REFERENCE_NEED",
    "REFERENCE_SPEED",
    "GENERATORS",
]

# The published vehicles (docs/design.md, "The generalization suite"): VehicleParams fields as
# the scenario file's [vehicle] table writes them. "default": the DDL's VW GTI-class test car
# (VehicleParams' defaults); "audi_tts": the lab's Audi TTS "Shelley" (Kapania's Wolverine
# library, utils/vehicles.py); "me227_gti": the ME227 teaching set for the GTI with four
# passengers (Fiala Cf 120k / Cr 200k, steer limit 30 deg).
VEHICLES: dict[str, dict[str, float]] = {
    "default": {},
    "audi_tts": {"mass": 1512.4, "yaw_inertia": 2250.0, "a": 1.0441, "b": 1.4248,
                 "cf": 160e3, "cr": 180e3},
    "me227_gti": {"mass": 1926.2, "yaw_inertia": 2763.49, "a": 1.264, "b": 1.367,
                  "cf": 120e3, "cr": 200e3, "delta_max_deg": 30.0},
}
# (surface, patch) friction pairs: snow/ice, wet/snow, dry/wet.
FRICTION_PAIRS: dict[str, tuple[float, float]] = {
    "snow_ice": (0.25, 0.10),
    "wet_snow": (0.5, 0.25),
    "dry_wet": (0.9, 0.45),
}
SPEEDS: tuple[float, ...] = (5.0, 10.0, 15.0)  # [m/s]
DIRECTIONS: tuple[str, ...] = ("left", "right")

# The reference turn (docs/design.md, "Reference scenarios"): ice at 5 m/s in a 16.5 m turn
# whose CG may use +-2.1 m (edges +-3 m, body 1.8 m).
REFERENCE_RADIUS = 16.5  # [m]
REFERENCE_CG_LIMIT = 2.1  # [m]
REFERENCE_SPEED = 5.0  # [m/s]
REFERENCE_NEED = REFERENCE_SPEED**2 / (0.10 * GRAVITY)  # [m] ice at 5 m/s: 25.48 m
_ANGLE_DEG = 90.0
_APPROACH = 50.0  # [m] straight before (at least) and after the arc, as in the reference turn
_PATCH_LEAD = 2.0  # [m] the patch starts this far before the arc and reaches this far past the edges


def _wide_arc_factor(angle_deg: float) -> float:
    c = math.cos(math.radians(angle_deg) / 2.0)
    return (1.0 + c) / (1.0 - c)


@dataclass(frozen=True)
class TurnGeometry:
    """The turn the rule chooses for one speed and patch friction (SI units).

    Attributes
    ----------
    speed : float
        ``V`` [m/s].
    mu_contingency : float
        The patch's friction.
    need : float
        ``V^2 / (mu_c g)``, the smallest radius the patch holds at ``V`` [m].
    radius : float
        The centerline radius ``R`` [m].
    cg_limit : float
        ``w``, the CG's limit either side of the centerline [m].
    rho : float
        The radius of the widest single arc, ``R + 5.83 w`` [m].
    """

    speed: float
    mu_contingency: float
    need: float
    radius: float
    cg_limit: float
    rho: float

    @property
    def margin(self) -> float:
        """``rho / need``: how much wider than needed the widest line is (>= 1.1)."""
        return self.rho / self.need


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def turn_geometry(speed: float, mu_contingency: float) -> TurnGeometry:
    """The centerline radius and CG limit of the suite's 90 deg turn for ``V`` and ``mu_c``.

    The reference turn scaled by ``need / 25.48 m`` with ``need = V^2 / (mu_c g)``:
    ``R = 16.5 m need / 25.48 m`` (DMPC's need exceeds ``R`` by 54 %) and
    ``w = 2.1 m need / 25.48 m``, so that the widest line ``rho = R + 5.83 w = 1.128 need``
    (a prepared line with 12.8 % margin, at least the 10 % asked for).

    Parameters
    ----------
    speed : float
        ``V`` [m/s], > 0.
    mu_contingency : float
        The patch's friction, in (0, 2].

    Raises
    ------
    ValueError
        For a speed or friction that is not a positive finite number, or a friction above 2.
    """
    v = _positive("speed", speed)
    mu = _positive("mu_contingency", mu_contingency)
    if mu > 2.0:
        raise ValueError(f"mu_contingency must be in (0, 2], got {mu}")
    need = v * v / (mu * GRAVITY)
    scale = need / REFERENCE_NEED
    radius, w = REFERENCE_RADIUS * scale, REFERENCE_CG_LIMIT * scale
    return TurnGeometry(speed=v, mu_contingency=mu, need=need, radius=radius, cg_limit=w,
                        rho=radius + _wide_arc_factor(_ANGLE_DEG) * w)


def _pair(pair: str | tuple[float, float] | list[float]) -> tuple[str, float, float]:
    if isinstance(pair, str):
        if pair not in FRICTION_PAIRS:
            raise ValueError(f"unknown friction pair {pair!r}; known: {', '.join(FRICTION_PAIRS)}")
        mu_n, mu_c = FRICTION_PAIRS[pair]
        return pair, mu_n, mu_c
    if not isinstance(pair, (tuple, list)) or len(pair) != 2:
        raise ValueError(f"a friction pair is a name or (mu_nominal, mu_contingency), got {pair!r}")
    mu_n = _positive("mu_nominal", pair[0])
    mu_c = _positive("mu_contingency", pair[1])
    if not mu_c < mu_n <= 2.0:
        raise ValueError(f"a friction pair needs mu_contingency < mu_nominal <= 2, got {mu_n}/{mu_c}")
    return f"{mu_n:g}_{mu_c:g}", mu_n, mu_c


def generalization_case(vehicle: str, speed: float, pair: str | tuple[float, float],
                        direction: str) -> dict:
    """The scenario document of one case of the suite (what :func:`cmpc.scenarios.from_dict` reads).

    A straight of ``50 m max(1, need / 25.48 m)``, a 90 deg arc of the rule's radius
    (:func:`turn_geometry`), a 50 m straight;
    the surface at ``mu_nominal`` with a patch at ``mu_contingency`` over the whole width and 2 m
    beyond both edges, from 2 m before the arc to its end; DMPC models ``mu_nominal``, CMPC's
    contingency ``mu_contingency`` (neither is told where the patch is).

    Parameters
    ----------
    vehicle : str
        A name of :data:`VEHICLES`.
    speed : float
        ``V`` [m/s].
    pair : str or (float, float)
        A name of :data:`FRICTION_PAIRS`, or ``(mu_nominal, mu_contingency)`` with
        ``mu_contingency < mu_nominal``.
    direction : str
        ``"left"`` or ``"right"``.

    Raises
    ------
    ValueError
        For an unknown vehicle, pair or direction, a speed or friction :func:`turn_geometry`
        rejects, or a turn whose widest line needs more steer than the vehicle has.
    """
    if vehicle not in VEHICLES:
        raise ValueError(f"unknown vehicle {vehicle!r}; known: {', '.join(VEHICLES)}")
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    pair_name, mu_n, mu_c = _pair(pair)
    geo = turn_geometry(speed, mu_c)
    vehicle_table = dict(VEHICLES[vehicle])
    defaults = VehicleParams()
    wheelbase = vehicle_table.get("a", defaults.a) + vehicle_table.get("b", defaults.b)
    steer_max = math.radians(vehicle_table.get("delta_max_deg", math.degrees(defaults.delta_max)))
    if math.atan(wheelbase / geo.rho) >= steer_max:
        raise ValueError(
            f"{vehicle} at {geo.speed:g} m/s on mu {mu_c:g}: the widest line (radius {geo.rho:.2f} m) "
            f"needs {math.degrees(math.atan(wheelbase / geo.rho)):.1f} deg of steer, more than the "
            f"vehicle's {math.degrees(steer_max):.1f} deg")
    half_body = 0.5 * defaults.width
    edge = geo.cg_limit + half_body
    arc_length = geo.radius * math.radians(_ANGLE_DEG)
    approach = _APPROACH * max(1.0, geo.need / REFERENCE_NEED)
    sign = 1.0 if direction == "left" else -1.0
    name = f"{vehicle}-{geo.speed:g}mps-{pair_name}-{direction}"
    doc: dict = {
        "name": name,
        "description": (f"{vehicle}, {geo.speed:g} m/s, {direction} 90 deg turn of radius "
                        f"{geo.radius:.1f} m on mu {mu_n:g} with a mu {mu_c:g} patch; the patch "
                        f"needs a line of {geo.need:.1f} m, the widest is {geo.rho:.1f} m"),
        "road": {
            "segments": [{"straight": approach},
                         {"arc_radius": sign * geo.radius, "angle_deg": _ANGLE_DEG},
                         {"straight": _APPROACH}],
            "left_edge": edge,
            "right_edge": -edge,
        },
        "surface": {
            "mu": mu_n,
            "patches": [{"mu": mu_c, "s_start": approach - _PATCH_LEAD,
                         "s_end": approach + arc_length,
                         "e_min": -edge - _PATCH_LEAD, "e_max": edge + _PATCH_LEAD}],
        },
        "speed": {"ux": geo.speed},
        "controller": {"nominal_mu": mu_n, "contingency_mu": [mu_c],
                       "contingency_names": ["patch"]},
    }
    if vehicle_table:
        doc["vehicle"] = vehicle_table
    return doc


def suite_cases() -> list[dict]:
    """Every case of the suite: vehicles x speeds x pairs x directions, in that order (54).

    Each is ``{"vehicle", "speed", "pair", "direction"}``, the arguments of
    :func:`generalization_case`.
    """
    return [{"vehicle": v, "speed": s, "pair": p, "direction": d}
            for v, s, p, d in itertools.product(VEHICLES, SPEEDS, FRICTION_PAIRS, DIRECTIONS)]


def latin_square_cases() -> list[dict]:
    """Nine cases of :func:`suite_cases`: every (speed, pair) once, each vehicle meeting each.

    The vehicle is ``(i + j) mod 3`` for speed ``i`` and pair ``j`` (a Latin square) and the
    direction alternates, so each vehicle meets each speed and each pair, and both directions
    occur.
    """
    vehicles, pairs = list(VEHICLES), list(FRICTION_PAIRS)
    out = []
    for i, speed in enumerate(SPEEDS):
        for j, pair in enumerate(pairs):
            out.append({"vehicle": vehicles[(i + j) % len(vehicles)], "speed": speed,
                        "pair": pair, "direction": DIRECTIONS[(3 * i + j) % 2]})
    return out


def ci_subset() -> list[dict]:
    """The three cases the slow tests run: every level of every factor at least once.

    Each vehicle, speed and pair once (the diagonal of :func:`latin_square_cases`, with the
    vehicles in the order default, ME227 GTI, Audi TTS), both directions.
    """
    return [
        {"vehicle": "default", "speed": 5.0, "pair": "snow_ice", "direction": "left"},
        {"vehicle": "me227_gti", "speed": 10.0, "pair": "wet_snow", "direction": "right"},
        {"vehicle": "audi_tts", "speed": 15.0, "pair": "dry_wet", "direction": "left"},
    ]


# Scenario generators a sweep file may name (``generator = "..."``): the function and its
# argument names, which the sweep's [grid] lists.
GENERATORS = {
    "generalization": (generalization_case, ("vehicle", "speed", "pair", "direction")),
}
