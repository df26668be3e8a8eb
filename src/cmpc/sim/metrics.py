"""Metrics of closed-loop runs: the one place runs, sweeps and the benchmark compute them.

:func:`compute_metrics` turns a :class:`cmpc.sim.result.SimResult` into the flat-ish dict written
to ``metrics.json`` (its keys are part of the public contract); :func:`stats` is the summary
``{"mean", "p50", "p95", "max"}`` of a sample used for the timing entries and everywhere else a
sample is summarized. :func:`steer_reversals` counts the direction changes of a command series
(docs/design.md, "Steering smoothness"). :func:`longitudinal_metrics` measures speed, braking,
friction use and the distance to other road users (docs/design.md, "Metrics of speed, braking and
road users"); :func:`body_accelerations` gives the body-frame accelerations it reads.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cmpc.config.faults import FAULT_KINDS
from cmpc.physics.obstacles import body_extent
from cmpc.physics.vehicle import GRAVITY
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = [
    "compute_metrics",
    "stats",
    "steer_reversals",
    "REVERSAL_FRACTION",
    "longitudinal_metrics",
    "body_accelerations",
    "box_distance",
    "pedestrian_footprints",
    "friction_under_car",
]

# A steering reversal counts where both moves around it exceed this share of the slew limit per
# control period (20 deg/s x 20 ms / 4 = 0.1 deg for the default vehicle): a period-2 chatter at
# the slew limit draws a solid band of such reversals in the command trace, smaller wiggles are
# below what a steering actuator resolves.
REVERSAL_FRACTION = 0.25


def stats(values: ArrayLike) -> dict[str, float]:
    """Mean, median, 95th percentile and maximum of a sample.

    Parameters
    ----------
    values : array_like
        The sample (flattened); may be empty.

    Returns
    -------
    dict
        ``{"mean", "p50", "p95", "max"}`` as floats (linear-interpolated percentiles); all zeros
        for an empty sample.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return {"mean": 0.0, "p50": 0.0, "p95": 0.0, "max": 0.0}
    return {
        "mean": float(np.mean(v)),
        "p50": float(np.percentile(v, 50)),
        "p95": float(np.percentile(v, 95)),
        "max": float(np.max(v)),
    }


def steer_reversals(command: ArrayLike, threshold: float) -> int:
    """Steps where a command series changes direction with both moves larger than ``threshold``.

    Step ``i`` counts when ``d_i = c_i - c_(i-1)`` and ``d_(i+1) = c_(i+1) - c_i`` have opposite
    signs and ``|d_i| > threshold`` and ``|d_(i+1)| > threshold``.

    Parameters
    ----------
    command : array_like, shape (n,)
        One command per control step.
    threshold : float
        Move size, in the command's unit (finite, >= 0).

    Returns
    -------
    int

    Raises
    ------
    ValueError
        If ``command`` is not one-dimensional or ``threshold`` is not a finite number >= 0.
    """
    c = np.asarray(command, dtype=float)
    if c.ndim != 1:
        raise ValueError(f"command must be a 1-D series, got shape {c.shape}")
    if not (isinstance(threshold, (int, float)) and math.isfinite(threshold) and threshold >= 0):
        raise ValueError(f"threshold must be a finite move size >= 0, got {threshold!r}")
    d = np.diff(c)
    before, after = d[:-1], d[1:]
    return int(np.sum((before * after < 0) & (np.abs(before) > threshold) & (np.abs(after) > threshold)))


def _per_step(flags: np.ndarray, n: int) -> np.ndarray:
    """A per-control-step flag array of length n (zeros if the result predates the field)."""
    flags = np.asarray(flags, dtype=bool)
    return flags if flags.size == n else np.zeros(n, dtype=bool)


def compute_metrics(result: SimResult, scenario: Scenario) -> dict:
    """The metrics of one run.

    Parameters
    ----------
    result : SimResult
        The run's time series.
    scenario : Scenario
        The scenario it ran (road edges and vehicle width for the edge excess).

    Returns
    -------
    dict
        Tracking and handling: ``completed`` (reached the end of the path),
        ``max_edge_excess_m`` (largest distance by which the body, CG -/+ half the width, lay
        beyond a road edge; 0 if never), ``max_abs_e_m``, ``rms_e_m``, ``min_e_m``, ``max_e_m``,
        ``max_abs_beta_rad`` (body slip ``atan2(uy, ux)``), ``max_abs_r_radps``,
        ``max_abs_delta_rad`` (applied steer), ``max_slack_stab``, ``max_slack_env``, ``steps``
        (control steps) and ``duration_s``.

        Steering smoothness of the command (:func:`steer_reversals`, threshold
        ``REVERSAL_FRACTION`` of the slew limit per control period): ``steer_reversals``,
        ``steer_reversals_per_100m`` (per 100 m of progress; NaN without progress) and
        ``steer_tv_deg_per_100m`` (total variation ``sum |c_i - c_(i-1)|`` in degrees per 100 m).

        Robustness: ``solver_failures`` (solves that did not return ``SOLVED``, forced ones
        included; a step held on a non-finite measurement attempts no solve and is not one),
        ``fallbacks`` (steps whose command did not come from a new solution, held steps
        included), ``invalid_measurements``, ``reinitializations`` (plans restarted after a
        measurement jump), ``resets`` (controller restarts after repeated failures) and
        ``faults_injected`` (control steps per fault kind, every kind of
        :data:`cmpc.config.faults.FAULT_KINDS` present).

        Cost: ``solve_ms``, ``step_ms`` and ``iterations``, each a :func:`stats` dict.
        Everything but ``solve_ms`` and ``step_ms`` (wall time) is a deterministic function of
        the scenario.

        With friction estimation (:func:`estimation_metrics`): ``detection_delay_s`` and
        ``false_alarms``.

        Speed, braking and road users, for every run (:func:`longitudinal_metrics`):
        ``collided``, ``collision_time_s``, ``min_clearance_m``, ``min_gap_m``,
        ``min_speed_mps``, ``max_abs_ax_mps2``, ``max_decel_mps2``, ``travel_time_s``,
        ``max_friction_use``, ``accel_source``, ``longitudinal`` and ``road_users``.
    """
    st = result.state
    s, e = st[:, 0], st[:, 1]
    excess = scenario.road.edge_excess(s, e, scenario.vehicle.width)
    beta = np.arctan2(st[:, 4], np.maximum(st[:, 3], 1e-3))
    n_ctrl = len(result.status)
    invalid = _per_step(result.invalid_measurement, n_ctrl)
    reinit = _per_step(result.reinitialized, n_ctrl)
    # A held step on a non-finite measurement is not a solver failure (no solve was attempted).
    failures = int(sum(1 for x, bad in zip(result.status, invalid) if not x.ok and not bad))
    injected = dict.fromkeys(FAULT_KINDS, 0)
    injected.update(result.faults_injected)
    cmd = np.asarray(result.delta_cmd, dtype=float)
    veh = scenario.vehicle
    reversals = steer_reversals(cmd, REVERSAL_FRACTION * veh.delta_rate_max * scenario.controller.control_period)
    travelled = float(s[-1] - s[0]) if s.size else 0.0
    per_100m = 100.0 / travelled if travelled > 0 else math.nan
    tv_deg = math.degrees(float(np.sum(np.abs(np.diff(cmd))))) if cmd.size > 1 else 0.0
    return {
        "completed": bool(result.completed),
        "max_edge_excess_m": float(np.max(excess)) if excess.size else 0.0,
        "max_abs_e_m": float(np.max(np.abs(e))),
        "rms_e_m": float(np.sqrt(np.mean(e**2))),
        "min_e_m": float(np.min(e)),
        "max_e_m": float(np.max(e)),
        "max_abs_beta_rad": float(np.max(np.abs(beta))),
        "max_abs_r_radps": float(np.max(np.abs(st[:, 5]))),
        "max_abs_delta_rad": float(np.max(np.abs(result.delta))),
        "steer_reversals": reversals,
        "steer_reversals_per_100m": reversals * per_100m,
        "steer_tv_deg_per_100m": tv_deg * per_100m,
        "solver_failures": failures,
        "fallbacks": int(np.sum(result.fallback)),
        "invalid_measurements": int(np.sum(invalid)),
        "reinitializations": int(np.sum(reinit)),
        "resets": int(result.resets),
        "faults_injected": {k: int(v) for k, v in injected.items()},
        "solve_ms": stats(result.solve_ms),
        "step_ms": stats(result.step_ms),
        "iterations": stats(result.iterations),
        "max_slack_stab": float(np.max(result.slack_stab_max)) if result.slack_stab_max.size else 0.0,
        "max_slack_env": float(np.max(result.slack_env_max)) if result.slack_env_max.size else 0.0,
        "steps": int(result.t_ctrl.size),
        "duration_s": float(result.t[-1]),
        **(estimation_metrics(result, scenario) if result.low_mu_detected.size else {}),
        **longitudinal_metrics(result, scenario),
    }


def estimation_metrics(result: SimResult, scenario: Scenario) -> dict:
    """How the friction estimator did against the friction the plant's axles met.

    An axle is on low friction where its friction is below ``low_fraction * nominal_mu`` (the
    estimator's own threshold, :class:`cmpc.config.estimation.EstimatorConfig`).

    Parameters
    ----------
    result : SimResult
        A run with friction estimation.
    scenario : Scenario
        Its scenario.

    Returns
    -------
    dict
        ``detection_delay_s``: from the first plant sample with an axle on low friction to the
        first control step at or after it that declares low friction (None if none does, or if
        no axle ever is on low friction); ``false_alarms``: detections (steps where the
        declaration switches on) while no axle is on low friction.
    """
    ctrl = scenario.controller
    threshold = ctrl.estimator.low_fraction * ctrl.nominal_mu
    low = np.minimum(result.mu_front, result.mu_rear) < threshold  # plant rate
    n = min(result.t_ctrl.size, result.low_mu_detected.size)
    det = result.low_mu_detected[:n]
    t_ctrl = result.t_ctrl[:n]
    idx = np.clip(np.searchsorted(result.t, t_ctrl - 1e-9), 0, result.t.size - 1)
    low_at_step = low[idx]
    onsets = np.flatnonzero(det & ~np.concatenate(([False], det[:-1])))
    delay = None
    if np.any(low):
        t_low = float(result.t[np.argmax(low)])
        after = np.flatnonzero(det & (t_ctrl >= t_low - 1e-9))
        if after.size:
            delay = float(t_ctrl[after[0]] - t_low)
    return {"detection_delay_s": delay, "false_alarms": int(np.sum(~low_at_step[onsets]))}


# --------------------------------------------------------------------------------------------
# Speed, braking, friction use and the other road users (docs/design.md, "Metrics of speed,
# braking and road users")


def box_distance(a: ArrayLike, b: ArrayLike) -> np.ndarray:
    """Euclidean distance between axis-aligned boxes in path coordinates (0 where they touch or overlap).

    Parameters
    ----------
    a, b : array_like, shape (..., 4), broadcastable
        Boxes ``[s_lo, s_hi, e_lo, e_hi]`` [m].

    Returns
    -------
    ndarray, the broadcast shape without the last axis
        ``hypot(gap_s, gap_e)``, each gap ``max(0, b_lo - a_hi, a_lo - b_hi)`` along its axis.
    """
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    gap_s = np.maximum(0.0, np.maximum(b[..., 0] - a[..., 1], a[..., 0] - b[..., 1]))
    gap_e = np.maximum(0.0, np.maximum(b[..., 2] - a[..., 3], a[..., 2] - b[..., 3]))
    return np.hypot(gap_s, gap_e)


def _overlap(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Boxes ``[s_lo, s_hi, e_lo, e_hi]`` that share an area (touching is not overlapping)."""
    return (a[..., 0] < b[..., 1]) & (b[..., 0] < a[..., 1]) & (a[..., 2] < b[..., 3]) & (b[..., 2] < a[..., 3])


def body_accelerations(result: SimResult) -> tuple[np.ndarray, np.ndarray, str]:
    """The body-frame accelerations ``(ax, ay)`` of a run and the plant samples they belong to.

    The logged ``SimResult.accel`` where the run has it (one row per plant sample); otherwise
    (a steering-only run of an older loop) from the state by backward differences over each
    plant step, ``ax = dux/dt - r uy`` and ``ay = duy/dt + r ux`` (2d, 2e) with ``r``, ``ux``
    and ``uy`` the step's midpoint means, at the samples 1..T-1: the step that ends at sample
    ``i`` is the one whose friction ``mu_front[i]``, ``mu_rear[i]`` records.

    Parameters
    ----------
    result : SimResult
        The run.

    Returns
    -------
    index : ndarray of int, shape (n,)
        The plant samples of the rows.
    accel : ndarray, shape (n, 2)
        ``(ax, ay)`` [m/s^2].
    source : {"logged", "state", "none"}
        Where they come from (``"none"``: fewer than two samples and no log; ``n = 0``).
    """
    n = result.t.size
    acc = np.asarray(result.accel, dtype=float)
    if n and acc.shape == (n, 2):
        return np.arange(n), acc, "logged"
    if n < 2:
        return np.zeros(0, dtype=int), np.zeros((0, 2)), "none"
    st = np.asarray(result.state, dtype=float)
    dt = np.diff(result.t)
    mid = 0.5 * (st[1:] + st[:-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        ax = np.diff(st[:, 3]) / dt - mid[:, 5] * mid[:, 4]
        ay = np.diff(st[:, 4]) / dt + mid[:, 5] * mid[:, 3]
    return np.arange(1, n), np.column_stack([ax, ay]), "state"


def friction_under_car(result: SimResult, scenario: Scenario) -> np.ndarray:
    """The friction of the whole car at each plant sample: ``(b mu_front + a mu_rear) / L``.

    The mean of the two axles' friction weighted by their static loads, so that ``mu m g`` is the
    sum of the axles' capacities ``mu_f fz_f + mu_r fz_r``. The plain mean misstates the
    capacity while the axles straddle a patch edge: with it, DMPC on ``ice_turn`` used 1.024 of
    the friction, with the weights 1.001 (the plant's friction circle is off by default, so the
    speed law's force comes on top of a saturated lateral force).

    Parameters
    ----------
    result : SimResult
        The run (``mu_front`` and ``mu_rear``).
    scenario : Scenario
        Its vehicle (``a`` and ``b``).

    Returns
    -------
    ndarray, shape (T,)
    """
    veh = scenario.vehicle
    mu_f = np.asarray(result.mu_front, dtype=float)
    mu_r = np.asarray(result.mu_rear, dtype=float)
    return (veh.b * mu_f + veh.a * mu_r) / (veh.a + veh.b)


def _finite_min(values: np.ndarray) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.min(v)) if v.size else None


def _finite_max(values: np.ndarray) -> float | None:
    v = np.asarray(values, dtype=float)
    v = v[np.isfinite(v)]
    return float(np.max(v)) if v.size else None


def _pedestrian_log(result: SimResult, scenario: Scenario) -> np.ndarray:
    """``result.pedestrians`` checked against the scenario's pedestrians: shape (T, P, 2)."""
    n, expected = result.t.size, len(scenario.pedestrians)
    ped = np.asarray(result.pedestrians, dtype=float)
    logged = ped.ndim == 3 and ped.shape[1] > 0 and ped.shape[0] > 0
    if not expected and not logged:
        return np.zeros((n, 0, 2))
    if ped.shape != (n, expected, 2):
        raise ValueError(
            f"run {result.scenario}/{result.controller}: SimResult.pedestrians must hold the position of each of "
            f"the scenario's {expected} pedestrian(s) at each of its {n} samples, shape ({n}, {expected}, 2), "
            f"got shape {ped.shape}"
        )
    return ped


def pedestrian_footprints(result: SimResult, scenario: Scenario) -> tuple[np.ndarray, np.ndarray]:
    """Each pedestrian's footprint at each plant sample, and whether it is on the road.

    The footprint is the square of side ``Pedestrian.size`` centred on the logged ``(s, e)``; it
    is on the road where it overlaps the band between the road edges at its ``s``.

    Parameters
    ----------
    result : SimResult
        The run (``pedestrians`` of shape (T, P, 2), or empty without pedestrians).
    scenario : Scenario
        Its scenario (the pedestrians' sizes, the road edges).

    Returns
    -------
    foot : ndarray, shape (T, P, 4)
        ``[s_lo, s_hi, e_lo, e_hi]`` [m] (P = 0 without pedestrians).
    on_road : ndarray of bool, shape (T, P)

    Raises
    ------
    ValueError
        If the log does not hold one position per pedestrian of the scenario and per sample.
    """
    ped = _pedestrian_log(result, scenario)
    if not ped.shape[1]:
        return np.zeros((ped.shape[0], 0, 4)), np.zeros((ped.shape[0], 0), dtype=bool)
    half = 0.5 * np.array([p.size for p in scenario.pedestrians])[None, :]  # (1, P)
    ps, pe = ped[..., 0], ped[..., 1]
    foot = np.stack([ps - half, ps + half, pe - half, pe + half], axis=-1)
    edges = scenario.road.edges
    on_road = (foot[..., 2] < edges.left_at(ps)) & (foot[..., 3] > edges.right_at(ps))
    return foot, on_road


def _lead_log(result: SimResult, scenario: Scenario) -> np.ndarray | None:
    """``result.lead`` checked against the scenario's lead vehicle: shape (T, 2), or None without one."""
    n = result.t.size
    lead = np.asarray(result.lead, dtype=float)
    if scenario.lead is None and lead.size == 0:
        return None
    if scenario.lead is None:
        raise ValueError(f"run {result.scenario}/{result.controller}: SimResult.lead holds a lead vehicle's log "
                         f"(shape {lead.shape}), but the scenario has no lead vehicle")
    if lead.shape != (n, 2):
        raise ValueError(f"run {result.scenario}/{result.controller}: SimResult.lead must hold the lead's "
                         f"(s_rear, ux) at each of the {n} samples, shape ({n}, 2), got shape {lead.shape}")
    return lead


def _travel_time(result: SimResult, length: float) -> float | None:
    """Time the CG first reaches progress ``length`` (linear between samples); None if not completed."""
    s = np.asarray(result.state[:, 0], dtype=float)
    if not result.completed or s.size == 0:
        return None
    reached = np.flatnonzero(s >= length)
    if reached.size == 0:
        return None
    i = int(reached[0])
    if i == 0:
        return float(result.t[0])
    s0, s1, t0, t1 = s[i - 1], s[i], result.t[i - 1], result.t[i]
    return float(t0 + (t1 - t0) * (length - s0) / (s1 - s0))


def longitudinal_metrics(result: SimResult, scenario: Scenario) -> dict:
    """Speed, braking, friction use and the distances to the other road users of a run.

    Geometry in path coordinates: the car's body is the box ``[s - rear, s + front]`` by
    ``[e - w/2, e + w/2]`` (``(front, rear) = body_extent(a, b)``, ``w`` the vehicle width; the
    heading error is neglected, 0.5 m of body at 0.1 rad moves 5 cm), a pedestrian's footprint
    the square of side ``size`` centred on its logged ``(s, e)``, the lead's body the box from
    its rear bumper ``lead[:, 0]`` over its ``length``, on the centerline and as wide as the car
    (a :class:`~cmpc.config.actors.LeadVehicle` has no width). Every plant sample counts.

    Parameters
    ----------
    result : SimResult
        The run (any: a steering-only run without road users or logged accelerations too).
    scenario : Scenario
        Its scenario: vehicle, road edges, path length, pedestrians and lead.

    Returns
    -------
    dict
        ``collided`` (bool): the body overlapped a pedestrian's footprint or the lead's body
        (sharing an area; touching is not a collision) at some sample; ``collision_time_s``:
        the first such sample's time (None if none). ``min_clearance_m``: the smallest
        distance between the body and a pedestrian's footprint while the footprint is on the
        road (overlaps the band between the edges at its ``s``), 0 in contact; None without
        pedestrians or if none is ever on the road. ``min_gap_m``: the smallest
        ``s_rear_lead - (s + front)``, negative once the bumpers overlap; None without a lead.
        ``min_speed_mps``: the smallest ``ux``. ``max_abs_ax_mps2`` and ``max_decel_mps2``:
        the largest ``|ax|`` and ``-ax`` (0 if the car never slows) of
        :func:`body_accelerations`. ``travel_time_s``: when the CG reached the end of the path
        (linear between samples; None if the run did not complete). ``max_friction_use``: the
        peak of ``sqrt(ax^2 + ay^2) / (mu g)``, ``mu`` the two axles' friction at the sample
        weighted by their static loads (:func:`friction_under_car`). ``accel_source``: ``"logged"``, ``"state"`` or ``"none"``
        (:func:`body_accelerations`; with ``"none"`` the acceleration metrics are None).
        ``longitudinal``: the controller commanded the force (``fx_cmd`` logged: it planned
        the speed); ``road_users``: the scenario's pedestrians, plus one for a lead vehicle.
        Non-finite samples (a run that diverged) are left out.

    Raises
    ------
    ValueError
        If the logged pedestrians or lead do not match the scenario's road users.
    """
    veh = scenario.vehicle
    front, rear = body_extent(veh.a, veh.b)
    half = 0.5 * veh.width
    st = np.asarray(result.state, dtype=float)
    s, e = st[:, 0], st[:, 1]
    body = np.column_stack([s - rear, s + front, e - half, e + half])  # (T, 4)
    hit = np.zeros(s.size, dtype=bool)

    foot, on_road = pedestrian_footprints(result, scenario)
    clearance = None
    if foot.shape[1]:
        dist = box_distance(body[:, None, :], foot)
        hit |= np.any(_overlap(body[:, None, :], foot), axis=1)
        clearance = _finite_min(dist[on_road])

    lead = _lead_log(result, scenario)
    gap = None
    if lead is not None:
        s_rear = lead[:, 0]
        lead_box = np.column_stack([s_rear, s_rear + scenario.lead.length, np.full_like(s_rear, -half),
                                    np.full_like(s_rear, half)])
        hit |= _overlap(body, lead_box)
        gap = _finite_min(s_rear - (s + front))

    idx, acc, source = body_accelerations(result)
    mu = friction_under_car(result, scenario)
    ax, ay = acc[:, 0], acc[:, 1]
    use = np.hypot(ax, ay) / (mu[idx] * GRAVITY) if idx.size and mu.size == s.size else np.zeros(0)
    decel = _finite_max(-ax)
    collision = np.flatnonzero(hit)
    return {
        "collided": bool(collision.size),
        "collision_time_s": float(result.t[collision[0]]) if collision.size else None,
        "min_clearance_m": clearance,
        "min_gap_m": gap,
        "min_speed_mps": _finite_min(st[:, 3]),
        "max_abs_ax_mps2": _finite_max(np.abs(ax)),
        "max_decel_mps2": None if decel is None else max(0.0, decel),
        "travel_time_s": _travel_time(result, scenario.road.path.length),
        "max_friction_use": _finite_max(use),
        "accel_source": source,
        "longitudinal": bool(np.asarray(result.fx_cmd).size),
        "road_users": len(scenario.pedestrians) + (scenario.lead is not None),
    }
