"""The columns of a sweep's table (``trials.parquet``): their order and types.

A row per trial: ``trial_id``, ``trial``, ``point``, ``sample``, ``controller``, ``status``
(``"ok"`` or ``"error"``: the run raised; ``error`` has the message), one column per varied
key (named by its path; arrays and tables as JSON text), every metric of
:func:`cmpc.sim.metrics.compute_metrics` (nested tables flattened: ``solve_ms_p50``, ...),
``wall_s`` and ``worker``. Wall-clock columns (:data:`TIMING_COLUMNS`) differ from run to run;
every other column is a deterministic function of the sweep file.
"""

from __future__ import annotations

__all__ = ["TIMING_COLUMNS", "ID_COLUMNS", "METRIC_COLUMNS", "TAIL_COLUMNS", "RESERVED"]

# Columns whose values are wall-clock measurements or places: they differ between two runs of
# the same sweep. Every other column is deterministic.
TIMING_COLUMNS = ("wall_s", "worker", "solve_ms_mean", "solve_ms_p50", "solve_ms_p95", "solve_ms_max",
                  "step_ms_mean", "step_ms_p50", "step_ms_p95", "step_ms_max")

# (name, arrow type) of the columns every row has, in table order.
ID_COLUMNS = (("trial_id", "string"), ("trial", "int64"), ("point", "int64"), ("sample", "int64"),
              ("controller", "string"), ("status", "string"), ("error", "string"))
TAIL_COLUMNS = (("wall_s", "double"), ("worker", "string"))
# The run metrics of metrics.json (flattened), typed so that a table of error rows still has them.
METRIC_COLUMNS = (
    ("completed", "bool"), ("max_edge_excess_m", "double"), ("max_abs_e_m", "double"),
    ("rms_e_m", "double"), ("min_e_m", "double"), ("max_abs_beta_rad", "double"),
    ("max_abs_r_radps", "double"), ("solver_failures", "int64"),
    *((f"{m}_{s}", "double") for m in ("solve_ms", "step_ms") for s in ("mean", "p50", "p95", "max")),
    ("steps", "int64"),
)
# Names a varied key may not have: they would collide with a column of every row.
RESERVED = frozenset(name for name, _ in ID_COLUMNS + TAIL_COLUMNS)
