"""Parameter sweeps: many closed-loop runs of variations of one scenario, in parallel.

Data flow: sweep file (TOML) -> :class:`SweepSpec` (checked key by key) -> :func:`expand` ->
:class:`Trial` s, every one's scenario validated up front with :func:`cmpc.scenarios.from_dict`
-> an :class:`Executor` (a local process pool, or a Dask cluster) runs :func:`run_trial` on each
-> one row per trial, written as its own Parquet part file the moment it arrives -> at the end
``trials.parquet`` (all rows), ``summary.json`` and PNG figures. The core (simulation) knows
nothing of sweeps; this package knows nothing of the command line.

The package is split by job: :mod:`~cmpc.campaigns.sweep.spec` (the sweep file, its key
paths in :mod:`~cmpc.campaigns.sweep.paths`, the distributions),
:mod:`~cmpc.campaigns.sweep.trials` (the expansion into trials, one trial's run and row),
:mod:`~cmpc.campaigns.sweep.executors` (a local process pool or a Dask cluster behind one
protocol), :mod:`~cmpc.campaigns.sweep.store` (Parquet parts, manifest, resume),
:mod:`~cmpc.campaigns.sweep.summary` (success rates, paired comparison, ``summary.json``) and
:mod:`~cmpc.campaigns.sweep.run` (:func:`run_sweep`). The figures are drawn by
:mod:`cmpc.report.sweep_figures`. Everything public is importable from here.
"""

from cmpc.campaigns.sweep.columns import TIMING_COLUMNS
from cmpc.campaigns.sweep.executors import DaskCluster, Executor, LocalPool
from cmpc.campaigns.sweep.messages import SweepOutputError, SweepSpecError
from cmpc.campaigns.sweep.paths import format_path, parse_path
from cmpc.campaigns.sweep.run import SweepOutcome, run_sweep, write_figures
from cmpc.campaigns.sweep.spec import (
    DEFAULT_SUCCESS_EDGE_EXCESS_M,
    MAX_TRIALS,
    Distribution,
    DistKind,
    SweepSpec,
    builtin_sweeps,
    load_spec,
    loads_spec,
)
from cmpc.campaigns.sweep.store import read_rows, rows_to_table
from cmpc.campaigns.sweep.summary import summarize
from cmpc.campaigns.sweep.trials import Trial, expand, flatten_metrics, run_trial, sweep_hash

__all__ = [
    "SweepSpecError",
    "SweepOutputError",
    "Distribution",
    "DistKind",
    "SweepSpec",
    "Trial",
    "parse_path",
    "format_path",
    "sweep_hash",
    "load_spec",
    "loads_spec",
    "builtin_sweeps",
    "expand",
    "run_trial",
    "flatten_metrics",
    "Executor",
    "LocalPool",
    "DaskCluster",
    "SweepOutcome",
    "run_sweep",
    "read_rows",
    "rows_to_table",
    "summarize",
    "write_figures",
    "TIMING_COLUMNS",
    "DEFAULT_SUCCESS_EDGE_EXCESS_M",
    "MAX_TRIALS",
]
