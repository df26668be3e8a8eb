"""Metrics of closed-loop runs: the one place runs, sweeps and the benchmark compute them.

:func:`compute_metrics` turns a :class:`cmpc.sim.result.SimResult` into the flat-ish dict written
to ``metrics.json`` (its keys are part of the public contract); :func:`stats` is the summary
``{"mean", "p50", "p95", "max"}`` of a sample used for the timing entries and everywhere else a
sample is summarized. :func:`steer_reversals` counts the direction changes of a command series
(docs/design.md, "Steering smoothness").
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from cmpc.config.faults import FAULT_KINDS
from cmpc.scenarios.scenario import Scenario
from cmpc.sim.result import SimResult

__all__ = ["compute_metrics", "stats", "steer_reversals", "REVERSAL_FRACTION"]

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
