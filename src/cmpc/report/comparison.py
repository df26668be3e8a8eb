"""CMPC against DMPC on the same scenario: what preparing for a contingency cost or saved.

:func:`comparison_rows` pairs the runs ``<scenario>/dmpc`` and ``<scenario>/cmpc`` of a
``metrics.json`` ``runs`` mapping for every scenario where either run planned its speed or met
other road users (the metrics ``longitudinal`` and ``road_users`` of
:func:`cmpc.sim.metrics.longitudinal_metrics`), and gives the travel times, their difference
and the peak decelerations (docs/design.md, "Metrics of speed, braking and road users").
:func:`comparison_markdown` writes those rows as a Markdown table; :mod:`cmpc.report.html` shows
them as a table of the report.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence

__all__ = ["comparison_rows", "comparison_markdown", "COMPARISON_COLUMNS"]

# (header, row key, decimals): the columns of the comparison table, after the scenario.
COMPARISON_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("DMPC travel time [s]", "travel_time_dmpc_s", 2),
    ("CMPC travel time [s]", "travel_time_cmpc_s", 2),
    ("CMPC \u2212 DMPC [s]", "travel_time_diff_s", 2),
    ("DMPC peak decel. [m/s\u00b2]", "max_decel_dmpc_mps2", 2),
    ("CMPC peak decel. [m/s\u00b2]", "max_decel_cmpc_mps2", 2),
    ("DMPC collided", "collided_dmpc", 0),
    ("CMPC collided", "collided_cmpc", 0),
)


def _number(run: Mapping, key: str) -> float | None:
    value = run.get(key)
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        return None
    return float(value)


def comparison_rows(runs: Mapping[str, Mapping]) -> list[dict]:
    """One row per scenario with a DMPC and a CMPC run that planned the speed or met road users.

    Parameters
    ----------
    runs : mapping
        ``"<scenario>/<controller>"`` -> that run's metrics (the ``runs`` of ``metrics.json``).

    Returns
    -------
    list of dict
        In the order of the runs' first appearance: ``scenario``, ``travel_time_dmpc_s``,
        ``travel_time_cmpc_s``, ``travel_time_diff_s`` (CMPC minus DMPC; None unless both
        completed), ``max_decel_dmpc_mps2``, ``max_decel_cmpc_mps2``, ``collided_dmpc`` and
        ``collided_cmpc`` (None where a run lacks the metric, as a result of an older cmpc does).

    Raises
    ------
    ValueError
        If ``runs`` is not a mapping of mappings.
    """
    if not isinstance(runs, Mapping):
        raise ValueError(f"comparison_rows takes the 'runs' mapping of metrics.json, got {type(runs).__name__}")
    scenarios: list[str] = []
    for name, run in runs.items():
        if not isinstance(run, Mapping):
            raise ValueError(f"runs[{name!r}] must be a mapping of metrics, got {type(run).__name__}")
        scenario, _, kind = str(name).rpartition("/")
        if kind in ("dmpc", "cmpc") and scenario and scenario not in scenarios:
            scenarios.append(scenario)
    rows = []
    for sc in scenarios:
        d, c = runs.get(f"{sc}/dmpc"), runs.get(f"{sc}/cmpc")
        if d is None or c is None:
            continue
        if not any(r.get("longitudinal") is True or (_number(r, "road_users") or 0) > 0 for r in (d, c)):
            continue
        td, tc = _number(d, "travel_time_s"), _number(c, "travel_time_s")
        rows.append({
            "scenario": sc,
            "travel_time_dmpc_s": td,
            "travel_time_cmpc_s": tc,
            "travel_time_diff_s": None if td is None or tc is None else tc - td,
            "max_decel_dmpc_mps2": _number(d, "max_decel_mps2"),
            "max_decel_cmpc_mps2": _number(c, "max_decel_mps2"),
            "collided_dmpc": d.get("collided") if isinstance(d.get("collided"), bool) else None,
            "collided_cmpc": c.get("collided") if isinstance(c.get("collided"), bool) else None,
        })
    return rows


def _cell(value: object, decimals: int) -> str:
    """A table cell: a dash for None, ``yes``/``no`` for a bool, a number with ``decimals``."""
    if value is None:
        return "\u2013"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, float):
        return f"{value:.{decimals}f}"
    return str(value)


def comparison_markdown(rows: Sequence[Mapping]) -> str:
    """The rows of :func:`comparison_rows` as a Markdown table (an empty string for none).

    Parameters
    ----------
    rows : sequence of mapping
        As :func:`comparison_rows` returns them.
    """
    if not rows:
        return ""
    head = "| scenario | " + " | ".join(h for h, _, _ in COMPARISON_COLUMNS) + " |"
    rule = "|---" * (len(COMPARISON_COLUMNS) + 1) + "|"
    lines = [head, rule]
    for row in rows:
        cells = [_cell(row.get(key), dec) for _, key, dec in COMPARISON_COLUMNS]
        lines.append(f"| {row['scenario']} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
