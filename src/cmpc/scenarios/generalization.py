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

The steer *rate* limits the line too: a car turns its curvature up only as fast as its steer
rate allows, so its line enters and leaves the arc on ramps of curvature (clothoids), and in a
small turn at a high friction those ramps eat the width the arc had. Given the vehicle,
:func:`turn_geometry` widens ``w`` where the scaled one is too narrow for a *rate-limited* line
with the rule's margin (12.8 %): a curvature ramp, arc, ramp line from the outer edge over the inner
apex to the outer edge, whose peak curvature is ``1 / (1.128 need)`` and whose ramps take the
time the steer needs to reach ``atan(L kappa) + alpha_f`` at the rate limit (``alpha_f`` the
front tire's full-slide slip on the patch, ``atan(3 mu_c Fz_f / C_f)``: at the limit the front
tire slips that much more than the kinematic steer); this is done only where that line's
margin is below the 10 % the suite requires, so every other case keeps the scaled geometry.
``R`` is unchanged, so DMPC still cannot hold the centerline. Of the 54 cases only the 5 m/s dry/wet ones (R 3.7 m) are widened: their
scaled ``w`` of 0.47 m leaves no rate-limited 90 deg line at all for two of the vehicles.

>>> from cmpc.scenarios.generalization import turn_geometry
>>> g = turn_geometry(10.0, 0.25)
>>> round(g.need, 1), round(g.radius, 1), round(g.cg_limit, 2), round(g.margin, 3)
(40.8, 26.4, 3.36, 1.128)
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

from cmpc.physics.tire import saturation_slip
from cmpc.physics.vehicle import GRAVITY, VehicleParams, normal_loads

__all__ = [
    "VEHICLES",
    "FRICTION_PAIRS",
    "SPEEDS",
    "DIRECTIONS",
    "TurnGeometry",
    "turn_geometry",
    "rate_limited_cg_limit",
    "vehicle_params",
    "MIN_MARGIN",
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
MIN_MARGIN = 1.1  # a prepared line with at least 10 % margin: the suite's requirement
_ANGLE_DEG = 90.0  # the suite's turn; generalization_case(angle_deg=...) builds others
_APPROACH = 50.0  # [m] straight before (at least) and after the arc, as in the reference turn
_PATCH_LEAD = 2.0  # [m] the patch starts this far before the arc and reaches this far past the edges


def _wide_arc_factor(angle_deg: float) -> float:
    c = math.cos(math.radians(angle_deg) / 2.0)
    return (1.0 + c) / (1.0 - c)


def _angle(angle_deg: object) -> float:
    """A turn angle [deg] in (0, 180), as a float (the rule's single arc needs both)."""
    a = _positive("angle_deg", angle_deg)
    if not a < 180.0:
        raise ValueError(f"angle_deg must be in (0, 180) (a single turn), got {a:g}")
    return a


def _single_arc_lead(radius: float, cg_limit: float, rho: float, angle_deg: float) -> float:
    """How far before the centerline's arc the widest single arc leaves the approach's outer
    edge (and, by symmetry, after the arc's end it meets the exit's): ``(rho - R - w) tan(theta / 2)``
    [m]. Its centre is on the turn's bisector, ``(rho - R - w) / cos(theta / 2)`` beyond the
    centerline's centre."""
    return (rho - radius - cg_limit) * math.tan(math.radians(angle_deg) / 2.0)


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
        The radius of the widest single arc, ``R + w (1 + cos(theta/2)) / (1 - cos(theta/2))``
        (``R + 5.83 w`` at 90 deg) [m].
    rate_widened : bool
        ``w`` was widened beyond the scaled reference's so that a steer-rate-limited line has
        the rule's margin (only with a vehicle given).
    angle_deg : float
        The turn's angle ``theta`` [deg].
    """

    speed: float
    mu_contingency: float
    need: float
    radius: float
    cg_limit: float
    rho: float
    rate_widened: bool = False
    angle_deg: float = _ANGLE_DEG

    @property
    def margin(self) -> float:
        """``rho / need``: how much wider than needed the widest line is (>= 1.1)."""
        return self.rho / self.need


def _positive(name: str, value: object) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
            or value <= 0:
        raise ValueError(f"{name} must be a finite number > 0, got {value!r}")
    return float(value)


def turn_geometry(speed: float, mu_contingency: float,
                  vehicle: VehicleParams | None = None, angle_deg: float = _ANGLE_DEG) -> TurnGeometry:
    """The centerline radius and CG limit of the suite's turn for ``V`` and ``mu_c``.

    The reference turn scaled by ``need / 25.48 m`` with ``need = V^2 / (mu_c g)``:
    ``R = 16.5 m need / 25.48 m`` (DMPC's need exceeds ``R`` by 54 %) and
    ``w = 2.1 m need / 25.48 m``, so that the widest line ``rho = R + 5.83 w = 1.128 need``
    (a prepared line with 12.8 % margin, at least the 10 % asked for). With a vehicle, where
    its steer rate leaves a rate-limited line less than the 10 % (:data:`MIN_MARGIN`), ``w`` is
    widened until that line has the rule's 12.8 % (:func:`rate_limited_cg_limit`).

    A turn of another angle ``theta`` keeps ``R`` and the widest line's ``rho = 1.128 need``:
    its ``w`` is the 90 deg one times ``5.83 / f(theta)``, ``f(theta) = (1 + cos(theta/2)) /
    (1 - cos(theta/2))`` (wider roads for larger angles, narrower for smaller).

    Parameters
    ----------
    speed : float
        ``V`` [m/s], > 0.
    mu_contingency : float
        The patch's friction, in (0, 2].
    vehicle : VehicleParams, optional
        The car whose steer rate the line must respect (None: a point mass's line only).

    angle_deg : float
        The turn's angle ``theta`` [deg], in (0, 180); the suite's is 90.

    Raises
    ------
    ValueError
        For a speed or friction that is not a positive finite number, a friction above 2, an
        angle outside (0, 180), or a turn in which no rate-limited line fits inside the radius.
    """
    v = _positive("speed", speed)
    mu = _positive("mu_contingency", mu_contingency)
    angle = _angle(angle_deg)
    if mu > 2.0:
        raise ValueError(f"mu_contingency must be in (0, 2], got {mu}")
    need = v * v / (mu * GRAVITY)
    scale = need / REFERENCE_NEED
    factor = _wide_arc_factor(angle)
    # rho - R = f(theta) w is the reference's f(90) w_ref, scaled (x 1.0 exactly at 90 deg)
    radius, w = REFERENCE_RADIUS * scale, REFERENCE_CG_LIMIT * scale * (_wide_arc_factor(_ANGLE_DEG) / factor)
    widened = False
    if vehicle is not None and rate_limited_cg_limit(vehicle, v, mu, radius, need * MIN_MARGIN, angle) > w:
        # the rate-limited line has less than the 10 % margin: widen to the rule's margin
        w = rate_limited_cg_limit(vehicle, v, mu, radius, radius + factor * w, angle)
        widened = True
        if w + 0.5 * vehicle.width >= radius:
            raise ValueError(f"no steer-rate-limited line fits a turn of radius {radius:.2f} m at {v:g} m/s "
                             f"on mu {mu:g}: its road would need a CG limit of {w:.2f} m, past the inner "
                             f"edge's centre")
    return TurnGeometry(speed=v, mu_contingency=mu, need=need, radius=radius, cg_limit=w,
                        rho=radius + factor * w, rate_widened=widened, angle_deg=angle)


def _ramp_arc_ramp(kappa: float, ramp: float, angle_deg: float = _ANGLE_DEG,
                   n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """Points of a left line turning ``angle_deg`` from the origin (heading +x): curvature ramps
    up linearly over ``ramp`` metres to ``kappa``, holds, and ramps down (no arc where the ramps
    alone turn the angle: then the curvature peaks lower, at ``sqrt(kappa / ramp * theta)``)."""
    theta = math.radians(angle_deg)
    sharpness = kappa / ramp  # [1/m^2]
    peak = min(kappa, math.sqrt(sharpness * theta))
    ramp = peak / sharpness
    arc = (theta - peak * ramp) / peak
    total = 2.0 * ramp + arc
    s = np.linspace(0.0, total, n + 1)
    k = np.minimum(np.minimum(sharpness * s, peak), sharpness * (total - s))
    ds = np.diff(s)
    psi = np.concatenate(([0.0], np.cumsum(0.5 * (k[1:] + k[:-1]) * ds)))
    x = np.concatenate(([0.0], np.cumsum(0.5 * (np.cos(psi[1:]) + np.cos(psi[:-1])) * ds)))
    y = np.concatenate(([0.0], np.cumsum(0.5 * (np.sin(psi[1:]) + np.sin(psi[:-1])) * ds)))
    return x, y


def rate_limited_cg_limit(vehicle: VehicleParams, speed: float, mu_contingency: float,
                          radius: float, line_radius: float, angle_deg: float = _ANGLE_DEG) -> float:
    """The smallest CG limit ``w`` in which a steer-rate-limited line of peak radius
    ``line_radius`` fits the turn of centerline radius ``radius`` [m] and angle ``angle_deg``.

    The line (module docstring): curvature ramp, arc of radius ``line_radius``, ramp, from the
    outer edge of the approach over the inner edge's apex to the outer edge of the exit; each
    ramp lasts the time the steer needs, at ``delta_rate_max``, to reach
    ``atan(L / line_radius) + atan(3 mu_c Fz_f / C_f)``. With ``w`` the outer edge is ``w``
    outside the centerline and the inner edge two lines joined by an arc of radius
    ``radius - w``; the line fits when no point of it is inside the inner edge (``w`` found by
    bisection).

    Parameters
    ----------
    vehicle : VehicleParams
        Wheelbase, front load, front cornering stiffness and steer rate limit.
    speed : float
        ``V`` [m/s].
    mu_contingency : float
        The friction the line is driven at.
    radius : float
        The centerline radius ``R`` [m].
    line_radius : float
        The peak radius of the line [m] (``margin x need``).
    angle_deg : float
        The turn's angle [deg], in (0, 180) (the suite's: 90).

    Raises
    ------
    ValueError
        If no ``w < radius`` fits the line, or the angle is outside (0, 180).
    """
    angle = _angle(angle_deg)
    fz_front = float(normal_loads(vehicle)[0])
    slide = float(saturation_slip(mu_contingency, fz_front, vehicle.cf))  # the front's full-slide slip
    steer = math.atan(vehicle.wheelbase / line_radius) + slide
    x, y = _ramp_arc_ramp(1.0 / line_radius, speed * steer / vehicle.delta_rate_max, angle)
    # The line starts on the approach's outer edge (y = 0, heading +x) and ends on the exit's,
    # the line through its end point (xe, ye) at heading theta; n = (-sin, cos) points inward
    # from it. The centerline's centre is R + w inside both outer edges; the inner edge is the
    # line y = 2 w up to the arc, the arc of radius R - w about that centre over the turn's
    # sector, and the line 2 w inside the exit's outer edge after it. The line fits when none
    # of its points is inside the inner edge.
    c, s = _cos_sin(angle)
    xe, ye = x[-1], y[-1]
    # Written so that at 90 deg (c = 0, s = 1) every test is the plain one (x < xe - 2 w, ...)
    # to the bit.
    exit_shift = s * xe + c * (y - ye)  # s x below this - 2 w: more than 2 w inside the exit's edge

    def fits(w: float) -> bool:
        cy = radius + w
        cx = xe - radius / s - w / s + c * (cy - ye) / s
        inside = (y > 2.0 * w) & (s * x < exit_shift - 2.0 * w)
        # the turn's sector about the centre: past its first radius (x > cx), short of its last
        sector = (x > cx) & (-c * (x - cx) - s * (y - cy) > 0.0)
        corner = sector & (np.hypot(x - cx, y - cy) > radius - w)
        return not np.any(inside & ~corner)

    lo, hi = 0.0, radius
    if not fits(hi):
        raise ValueError(f"no steer-rate-limited line of radius {line_radius:.2f} m fits a turn "
                         f"of radius {radius:.2f} m at {speed:g} m/s")
    if fits(lo):
        return 0.0
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (lo, mid) if fits(mid) else (mid, hi)
    return hi


def _cos_sin(angle_deg: float) -> tuple[float, float]:
    """``cos`` and ``sin`` of an angle in degrees, with the round-off of a zero (90 deg) set to 0."""
    a = math.radians(angle_deg)
    c, s = math.cos(a), math.sin(a)
    return (0.0 if abs(c) < 1e-15 else c), (0.0 if abs(s) < 1e-15 else s)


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
                        direction: str, angle_deg: float = _ANGLE_DEG) -> dict:
    """The scenario document of one case of the suite (what :func:`cmpc.scenarios.from_dict` reads).

    A straight of ``50 m max(1, need / 25.48 m)``, a 90 deg arc of the rule's radius
    (:func:`turn_geometry`), a 50 m straight; a turn of another angle lengthens both straights
    by as much as its widest line's lead onto the arc exceeds the 90 deg one's (the tangent
    distance ``(rho - R - w) tan(theta / 2)``), so that the line has the same room before and
    after it;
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
    angle_deg : float
        The turn's angle [deg], in (0, 180); the suite's turns are 90 deg (the default). The
        case's name ends in ``-<angle>deg`` where it is not 90.

    Raises
    ------
    ValueError
        For an unknown vehicle, pair or direction, a speed, friction or angle
        :func:`turn_geometry` rejects, or a turn whose widest line needs more steer than the
        vehicle has.
    """
    if vehicle not in VEHICLES:
        raise ValueError(f"unknown vehicle {vehicle!r}; known: {', '.join(VEHICLES)}")
    if direction not in DIRECTIONS:
        raise ValueError(f"direction must be one of {', '.join(DIRECTIONS)}, got {direction!r}")
    pair_name, mu_n, mu_c = _pair(pair)
    vehicle_table = dict(VEHICLES[vehicle])
    params = vehicle_params(vehicle)
    angle = _angle(angle_deg)
    scaled = turn_geometry(speed, mu_c, angle_deg=angle)
    wheelbase = params.wheelbase
    if math.atan(wheelbase / scaled.rho) >= params.delta_max:
        raise ValueError(
            f"{vehicle} at {scaled.speed:g} m/s on mu {mu_c:g}: the widest line (radius {scaled.rho:.2f} m) "
            f"needs {math.degrees(math.atan(wheelbase / scaled.rho)):.1f} deg of steer, more than the "
            f"vehicle's {math.degrees(params.delta_max):.1f} deg")
    geo = turn_geometry(speed, mu_c, params, angle)
    half_body = 0.5 * params.width
    edge = geo.cg_limit + half_body
    arc_length = geo.radius * math.radians(angle)
    approach = _APPROACH * max(1.0, geo.need / REFERENCE_NEED)
    exit_length = _APPROACH
    if angle != _ANGLE_DEG:  # the widest line's extra lead onto the arc, before it and after it
        right = turn_geometry(speed, mu_c)
        extra = max(0.0, _single_arc_lead(scaled.radius, scaled.cg_limit, scaled.rho, angle)
                    - _single_arc_lead(right.radius, right.cg_limit, right.rho, _ANGLE_DEG))
        approach += extra
        exit_length += extra
    sign = 1.0 if direction == "left" else -1.0
    name = f"{vehicle}-{geo.speed:g}mps-{pair_name}-{direction}" + ("" if angle == _ANGLE_DEG else f"-{angle:g}deg")
    doc: dict = {
        "name": name,
        "description": (f"{vehicle}, {geo.speed:g} m/s, {direction} {angle:g} deg turn of radius "
                        f"{geo.radius:.1f} m on mu {mu_n:g} with a mu {mu_c:g} patch; the patch "
                        f"needs a line of {geo.need:.1f} m, the widest is {geo.rho:.1f} m"
                        + ("; widened for the steer rate" if geo.rate_widened else "")),
        "road": {
            "segments": [{"straight": approach},
                         {"arc_radius": sign * geo.radius, "angle_deg": angle},
                         {"straight": exit_length}],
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


def vehicle_params(vehicle: str) -> VehicleParams:
    """The :class:`VehicleParams` of a name of :data:`VEHICLES`."""
    if vehicle not in VEHICLES:
        raise ValueError(f"unknown vehicle {vehicle!r}; known: {', '.join(VEHICLES)}")
    table = VEHICLES[vehicle]
    kwargs = {k: v for k, v in table.items() if k != "delta_max_deg"}
    if "delta_max_deg" in table:
        kwargs["delta_max"] = math.radians(table["delta_max_deg"])
    return VehicleParams(**kwargs)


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


# Scenario generators a sweep file may name (``generator = "..."``): the function, the argument
# names the sweep's [grid] must list, and those it may list (else their defaults).
GENERATORS = {
    "generalization": (generalization_case, ("vehicle", "speed", "pair", "direction"), ("angle_deg",)),
}
