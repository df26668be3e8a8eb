"""Random roads: long scenario documents for soak runs and robustness studies.

:func:`random_road` draws, from one seed, a road of arcs joined by clothoids (both turn
directions), random low-friction patches, measurement noise and a constant speed, and returns a
scenario document: the ``dict`` that :func:`cmpc.scenarios.from_dict` loads (and that a sweep's
``[base]`` table or a TOML file can hold).

>>> from cmpc.scenarios.roadgen import random_road
>>> from cmpc.scenarios import from_dict
>>> doc = random_road(seed=7, length=1000.0)
>>> scenario = from_dict(doc, source="random road 7")
>>> round(scenario.road.path.length, 6)
1000.0

The geometry is one the car can drive on the nominal surface:

- **Radii.** Every arc's radius is at least ``v^2 / (margin * mu * g)``: the lateral
  acceleration of the turn is at most ``margin`` (default 0.7) of what the nominal friction
  ``mu`` holds, and within ``radius_range``. A speed for which no radius of the range qualifies
  is an error. On a patch of lower friction the turn may need more than the tires give; the car
  then slides wide, as it would.
- **Continuous curvature.** Curvature never jumps: each arc is entered and left through a
  clothoid (curvature linear in arc length) from the curvature before it. Two arcs in a row are
  joined by one clothoid (an S-bend if they turn opposite ways).
- **Steering rate.** A clothoid is long enough that following it needs at most
  ``steer_rate_fraction`` (default 0.5) of the steering rate limit:
  ``(L + K v^2) |d kappa / ds| v <= fraction * delta_rate_max``, with wheelbase ``L`` and
  understeer gradient ``K`` of the vehicle (steady-state steer ``delta = (L + K v^2) kappa``).

The road starts and ends with a straight (``lead_in``, at least ``lead_out``) and is exactly
``length`` long. The path is laid out in path coordinates; it may cross itself in the plane, which
changes nothing for the simulation (the plant, the friction and the edges live in ``(s, e)``).

Randomness: separate streams for the speed, the geometry and the patches
(``numpy.random.default_rng([seed, stream])``), so changing, e.g., the patch density leaves the
geometry of the same seed unchanged; the measurement noise uses ``faults.seed = seed``.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Sequence

import numpy as np

from cmpc.physics.vehicle import GRAVITY, VehicleParams

__all__ = [
    "DEFAULT_NOISE_STD",
    "DEFAULT_MARGIN",
    "min_radius",
    "max_sharpness",
    "random_road",
]

# Measurement noise [s, e, dpsi, ux, uy, r] in [m, m, rad, m/s, m/s, rad/s]: a few centimetres
# of position, about 0.3 deg of heading and 0.3 deg/s of yaw rate (an RTK-GNSS/INS grade of
# localization).
DEFAULT_NOISE_STD = (0.05, 0.05, 0.005, 0.05, 0.05, 0.005)
DEFAULT_MARGIN = 0.7  # share of the nominal friction a turn may use (v^2 / R <= margin mu g)
DEFAULT_STEER_RATE_FRACTION = 0.5  # share of the steering rate limit a clothoid may need

_SPEED, _GEOMETRY, _PATCHES = 0, 1, 2  # random streams
_PATCH_BEYOND_EDGE = 2.0  # [m] a patch covers the road and this much beyond both edges


def _number(name: str, value: object, *, gt: float | None = None, ge: float | None = None,
            le: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"random_road: {name} must be a number, got {value!r}")
    v = float(value)
    if not math.isfinite(v):
        raise ValueError(f"random_road: {name} must be finite, got {v}")
    if gt is not None and not v > gt:
        raise ValueError(f"random_road: {name} must be > {gt:g}, got {v:g}")
    if ge is not None and not v >= ge:
        raise ValueError(f"random_road: {name} must be >= {ge:g}, got {v:g}")
    if le is not None and not v <= le:
        raise ValueError(f"random_road: {name} must be <= {le:g}, got {v:g}")
    return v


def _range(name: str, value: object, *, gt: float | None = None, ge: float | None = None,
           le: float | None = None) -> tuple[float, float]:
    if isinstance(value, (str, bytes)) or not isinstance(value, Sequence) or len(value) != 2:
        raise ValueError(f"random_road: {name} must be a pair (low, high), got {value!r}")
    lo = _number(f"{name}[0]", value[0], gt=gt, ge=ge, le=le)
    hi = _number(f"{name}[1]", value[1], gt=gt, ge=ge, le=le)
    if not lo <= hi:
        raise ValueError(f"random_road: {name} must have low <= high, got ({lo:g}, {hi:g})")
    return lo, hi


def _uniform(rng: np.random.Generator, bounds: tuple[float, float]) -> float:
    lo, hi = bounds
    return lo if lo == hi else float(rng.uniform(lo, hi))


def min_radius(speed: float, mu: float, margin: float = DEFAULT_MARGIN) -> float:
    """The smallest turn radius [m] driven with lateral acceleration at most ``margin mu g``.

    Parameters
    ----------
    speed : float
        Speed [m/s].
    mu : float
        Friction of the surface [-].
    margin : float
        Share of the friction the turn may use.

    Returns
    -------
    float
        ``speed^2 / (margin mu g)``.
    """
    return speed**2 / (margin * mu * GRAVITY)


def max_sharpness(speed: float, vehicle: VehicleParams | None = None,
                  fraction: float = DEFAULT_STEER_RATE_FRACTION) -> float:
    """The largest curvature rate ``|d kappa / ds|`` [1/m^2] whose steady-state steer the car follows.

    Parameters
    ----------
    speed : float
        Speed [m/s].
    vehicle : VehicleParams, optional
        The car (default: the default vehicle); its wheelbase and understeer gradient give the
        steady-state steer per curvature.
    fraction : float
        Share of the steering rate limit the change of steer may use.
    """
    p = VehicleParams() if vehicle is None else vehicle
    gain = p.wheelbase + p.understeer_gradient * speed**2  # d delta / d kappa [rad m]
    return fraction * p.delta_rate_max / (abs(gain) * speed)


def random_road(
    seed: int,
    length: float = 5000.0,
    *,
    speed: float | None = None,
    speed_range: tuple[float, float] = (5.0, 15.0),
    mu: float = 0.25,
    radius_range: tuple[float, float] = (15.0, 200.0),
    margin: float = DEFAULT_MARGIN,
    arc_angle_deg_range: tuple[float, float] = (20.0, 120.0),
    clothoid_length_range: tuple[float, float] = (10.0, 40.0),
    straight_probability: float = 0.4,
    straight_length_range: tuple[float, float] = (10.0, 80.0),
    lead_in: float = 30.0,
    lead_out: float = 30.0,
    patches_per_km: float = 4.0,
    patch_length_range: tuple[float, float] = (10.0, 50.0),
    patch_mu_range: tuple[float, float] = (0.1, 0.25),
    noise_std: Sequence[float] = DEFAULT_NOISE_STD,
    half_width: float = 3.0,
    vehicle: VehicleParams | None = None,
    steer_rate_fraction: float = DEFAULT_STEER_RATE_FRACTION,
    name: str | None = None,
) -> dict:
    """A random road as a scenario document (see the module notes for what it guarantees).

    Parameters
    ----------
    seed : int
        Seed (>= 0): the same seed and arguments give the same document.
    length : float
        Path length [m].
    speed : float, optional
        Constant speed [m/s]; default: drawn uniformly from ``speed_range``.
    mu : float
        Nominal friction of the surface (and the controller's nominal model).
    radius_range : (float, float)
        Arc radii [m]; the low end is raised to :func:`min_radius` of the speed. Radii are drawn
        log-uniformly, the turn direction with equal odds.
    margin : float
        In (0, 1]: share of the nominal friction a turn may use.
    arc_angle_deg_range, clothoid_length_range : (float, float)
        Turned angle of an arc [deg]; length of a clothoid [m] (lengthened where the steering
        rate needs it).
    straight_probability, straight_length_range
        After an arc: the chance of returning to a straight (through a clothoid), and its length
        [m]; otherwise the next arc follows at once.
    lead_in, lead_out : float
        Straight at the start [m]; least straight at the end [m] (the end straight takes up
        what is left of ``length``).
    patches_per_km : float
        Mean number of friction patches per km (Poisson), placed uniformly over the road
        between the lead-in and the lead-out; each covers the road's width and 2 m beyond.
    patch_length_range, patch_mu_range : (float, float)
        Length [m] and friction of a patch, uniform. The controller's contingency assumes the
        low end of ``patch_mu_range`` (it is told how slippery it may get, not where).
    noise_std : 6 floats
        Measurement noise ``[s, e, dpsi, ux, uy, r]`` (``faults.noise_std``).
    half_width : float
        Road edges at ``+-half_width`` [m].
    vehicle : VehicleParams, optional
        The car whose steering rate limits the clothoids (default ``VehicleParams()``); the
        document does not set the vehicle.
    steer_rate_fraction : float
        In (0, 1]: share of the steering rate limit a clothoid may need.
    name : str, optional
        Scenario name (default ``random_road_<seed>``).

    Returns
    -------
    dict
        A scenario document (plain Python values).

    Raises
    ------
    ValueError
        For an argument out of its range, or a speed too fast for every radius of
        ``radius_range`` on ``mu``.
    """
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
        raise ValueError(f"random_road: seed must be an integer >= 0, got {seed!r}")
    seed = int(seed)
    length = _number("length", length, gt=0.0)
    mu = _number("mu", mu, gt=0.0, le=2.0)
    margin = _number("margin", margin, gt=0.0, le=1.0)
    steer_rate_fraction = _number("steer_rate_fraction", steer_rate_fraction, gt=0.0, le=1.0)
    r_lo, r_hi = _range("radius_range", radius_range, gt=0.0)
    angles = _range("arc_angle_deg_range", arc_angle_deg_range, gt=0.0, le=360.0)
    clo_lo, clo_hi = _range("clothoid_length_range", clothoid_length_range, gt=0.0)
    straight_p = _number("straight_probability", straight_probability, ge=0.0, le=1.0)
    straights = _range("straight_length_range", straight_length_range, gt=0.0)
    lead_in = _number("lead_in", lead_in, gt=0.0)
    lead_out = _number("lead_out", lead_out, gt=0.0)
    density = _number("patches_per_km", patches_per_km, ge=0.0)
    patch_lengths = _range("patch_length_range", patch_length_range, gt=0.0)
    patch_mus = _range("patch_mu_range", patch_mu_range, gt=0.0, le=2.0)
    half_width = _number("half_width", half_width, gt=0.0)
    if isinstance(noise_std, (str, bytes)) or not isinstance(noise_std, Sequence) or len(noise_std) != 6:
        raise ValueError(f"random_road: noise_std must be 6 numbers [s, e, dpsi, ux, uy, r], got {noise_std!r}")
    noise = [_number(f"noise_std[{i}]", v, ge=0.0) for i, v in enumerate(noise_std)]
    if r_lo <= half_width:
        raise ValueError(f"random_road: radius_range must stay above the half-width {half_width:g} m "
                         f"(the inside edge would reach the centre of the turn), got low {r_lo:g}")

    if speed is None:
        v_lo, v_hi = _range("speed_range", speed_range, gt=0.0)
        speed = _uniform(np.random.default_rng([seed, _SPEED]), (v_lo, v_hi))
    speed = _number("speed", speed, gt=0.0)
    tightest = min_radius(speed, mu, margin)
    if tightest > r_hi:
        raise ValueError(f"random_road: at {speed:.6g} m/s on mu {mu:g} a turn needs a radius of at least "
                         f"{tightest:.6g} m (v^2 / ({margin:g} mu g)), above radius_range's high end "
                         f"{r_hi:g} m; lower the speed, or raise mu or the radii")
    r_lo = max(r_lo, tightest)
    sharpness = max_sharpness(speed, vehicle, steer_rate_fraction)

    def clothoid_length(k0: float, k1: float, drawn: float) -> float:
        return max(drawn, abs(k1 - k0) / sharpness)

    # The end: a clothoid back to zero curvature (at most this long) and the lead-out.
    longest_close = clothoid_length(0.0, 1.0 / r_lo, clo_hi)
    if lead_in + longest_close + lead_out > length:
        raise ValueError(f"random_road: length {length:g} m is too short for the lead-in, a turn and the "
                         f"lead-out (at least {lead_in + longest_close + lead_out:.6g} m)")

    rng = np.random.default_rng([seed, _GEOMETRY])
    segments: list[dict] = [{"straight": lead_in}]
    used = lead_in
    kappa = 0.0
    while True:
        radius = math.exp(_uniform(rng, (math.log(r_lo), math.log(r_hi))))
        turn = 1.0 if rng.random() < 0.5 else -1.0
        k_new = turn / radius
        entry = clothoid_length(kappa, k_new, _uniform(rng, (clo_lo, clo_hi)))
        angle = math.radians(_uniform(rng, angles))
        arc = radius * angle
        back_to_straight = rng.random() < straight_p
        exit_ = clothoid_length(k_new, 0.0, _uniform(rng, (clo_lo, clo_hi)))
        straight = _uniform(rng, straights)
        unit = entry + arc + (exit_ + straight if back_to_straight else 0.0)
        if used + unit + longest_close + lead_out > length:
            break
        segments.append({"clothoid": entry, "kappa_start": kappa, "kappa_end": k_new})
        segments.append({"arc_radius": turn * radius, "angle": angle})
        used += entry + arc
        kappa = k_new
        if back_to_straight:
            segments.append({"clothoid": exit_, "kappa_start": k_new, "kappa_end": 0.0})
            segments.append({"straight": straight})
            used += exit_ + straight
            kappa = 0.0
    if kappa != 0.0:  # no longer than longest_close: |kappa| <= 1 / r_lo
        close = clothoid_length(kappa, 0.0, _uniform(rng, (clo_lo, clo_hi)))
        segments.append({"clothoid": close, "kappa_start": kappa, "kappa_end": 0.0})
        used += close
    segments.append({"straight": length - used})  # >= lead_out by the check in the loop

    prng = np.random.default_rng([seed, _PATCHES])
    n_patches = int(prng.poisson(density * length / 1000.0))
    patches = []
    span = (lead_in, max(lead_in, length - lead_out))
    for _ in range(n_patches):
        start = _uniform(prng, span)
        extent = _uniform(prng, patch_lengths)
        patches.append({"mu": _uniform(prng, patch_mus), "s_start": start, "s_end": start + extent,
                        "e_min": -half_width - _PATCH_BEYOND_EDGE, "e_max": half_width + _PATCH_BEYOND_EDGE})
    patches.sort(key=lambda p: p["s_start"])

    controller: dict = {"nominal_mu": mu, "contingency_mu": [patch_mus[0]], "contingency_names": ["low_friction"]}
    doc: dict = {
        "name": name if name is not None else f"random_road_{seed}",
        "description": (f"Random road (seed {seed}): {length:g} m of arcs (radii {r_lo:.4g}-{r_hi:g} m, both "
                        f"directions) joined by clothoids, {len(patches)} friction patches "
                        f"(mu {patch_mus[0]:g}-{patch_mus[1]:g}) on mu {mu:g}, at {speed:.4g} m/s, "
                        "with measurement noise."),
        "road": {"segments": segments, "left_edge": half_width, "right_edge": -half_width},
        "surface": {"mu": mu, "patches": patches},
        "speed": {"ux": speed},
        "controller": controller,
    }
    if any(noise):
        doc["faults"] = {"noise_std": noise, "seed": seed}
    return doc
