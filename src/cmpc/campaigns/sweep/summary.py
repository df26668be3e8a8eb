"""What a sweep found: success rates, edge-excess statistics, the paired comparison of the
two controllers, and the grid map, as ``summary.json`` holds them.

Success: the run raised nothing, reached the end of the path (``completed``) and its body
stayed within ``success_edge_excess_m`` of the road edges (``max_edge_excess_m``).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from cmpc.campaigns.sweep.spec import SweepSpec
from cmpc.campaigns.sweep.trials import cell
from cmpc.sim.metrics import stats

__all__ = ["summarize"]



def _succeeded(row: dict, threshold: float) -> bool:
    return (row.get("status") == "ok" and bool(row.get("completed"))
            and row.get("max_edge_excess_m") is not None and row["max_edge_excess_m"] <= threshold)


def _grid_map(rows: Sequence[dict], spec: SweepSpec, keys: Sequence[str]) -> dict:
    """Mean ``max_edge_excess_m`` per controller over the grid values of ``keys``."""
    axes = [list(dict.fromkeys(cell(v) for v in spec.grid[k])) for k in keys]
    shape = tuple(len(a) for a in axes)
    out: dict[str, Any] = {"keys": list(keys), "values": axes, "mean_edge_excess_m": {},
                           "success_rate": {}, "note": "mean over the other grid keys and the random "
                                                        "samples; null where no run finished"}
    for c in spec.controllers:
        total, count, success, trials = (np.zeros(shape) for _ in range(4))
        for r in rows:
            if r["controller"] != c:
                continue
            idx = tuple(axes[i].index(r[k]) for i, k in enumerate(keys))
            trials[idx] += 1
            success[idx] += _succeeded(r, spec.success_edge_excess_m)
            if r.get("status") == "ok" and r.get("max_edge_excess_m") is not None:
                total[idx] += r["max_edge_excess_m"]
                count[idx] += 1
        with np.errstate(invalid="ignore", divide="ignore"):
            mean = np.where(count > 0, total / np.maximum(count, 1), np.nan)
            rate = np.where(trials > 0, success / np.maximum(trials, 1), np.nan)
        out["mean_edge_excess_m"][c] = mean.tolist()
        out["success_rate"][c] = rate.tolist()
    return out


def summarize(rows: Sequence[dict], spec: SweepSpec) -> dict:
    """What a sweep found: counts, success rates and edge-excess statistics per controller.

    Success: the run raised nothing, completed the path, and ``max_edge_excess_m`` stayed at
    most ``spec.success_edge_excess_m``. Rates are over all trials of the controller (errors
    count as failures); edge-excess statistics over the runs that did not raise. With two
    controllers, ``paired`` compares them point by point (the same parameters); with a grid,
    ``grid_map`` holds the mean edge excess over the first two grid keys.

    Parameters
    ----------
    rows : sequence of dict
        The finished trials' rows.
    spec : SweepSpec
        The sweep file.
    """
    thr = spec.success_edge_excess_m
    out: dict[str, Any] = {
        "name": spec.name,
        "trials": spec.n_trials,
        "done": len(rows),
        "errors": sum(r.get("status") != "ok" for r in rows),
        "success_definition": ("status ok (the run raised nothing), completed (reached the end of "
                               f"the path) and max_edge_excess_m <= {thr:g} m"),
        "success_edge_excess_m": thr,
        "parameters": list(spec.parameters),
        "controllers": {},
    }
    for c in spec.controllers:
        mine = [r for r in rows if r["controller"] == c]
        ran = [r for r in mine if r.get("status") == "ok"]
        excess = [r["max_edge_excess_m"] for r in ran if r.get("max_edge_excess_m") is not None]
        success = sum(_succeeded(r, thr) for r in mine)
        steps = [r["step_ms_p50"] for r in ran if r.get("step_ms_p50") is not None]
        out["controllers"][c] = {
            "trials": len(mine),
            "errors": len(mine) - len(ran),
            "completed": sum(bool(r.get("completed")) for r in ran),
            "success": success,
            "success_rate": success / len(mine) if mine else None,
            "edge_excess_m": stats(excess) if excess else None,
            "off_road": sum(x > 0.0 for x in excess),
            "solver_failures": int(sum(r.get("solver_failures") or 0 for r in ran)),
            "step_ms_p50_median": float(np.median(steps)) if steps else None,
        }
    if len(spec.controllers) == 2:
        a, b = spec.controllers
        by = {(r["point"], r["controller"]): r for r in rows if r.get("status") == "ok"}
        diffs = [by[(p, b)]["max_edge_excess_m"] - by[(p, a)]["max_edge_excess_m"]
                 for p in sorted({p for p, _ in by}) if (p, a) in by and (p, b) in by]
        out["paired"] = {
            "controllers": [a, b],
            "points": len(diffs),
            f"{b}_lower": sum(d < 0 for d in diffs),
            f"{a}_lower": sum(d > 0 for d in diffs),
            "equal": sum(d == 0 for d in diffs),
            "mean_difference_m": float(np.mean(diffs)) if diffs else None,
            "note": f"max_edge_excess_m of {b} minus {a} at the same point (same parameters)",
        }
    if spec.grid:
        out["grid_map"] = _grid_map(rows, spec, list(spec.grid)[:2])
    return out


