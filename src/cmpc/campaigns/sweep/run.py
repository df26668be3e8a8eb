"""Running a sweep: expand it, hand the trials to an executor, store each row as it arrives,
and at the end write the table, ``summary.json`` and the figures.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cmpc import __version__
from cmpc.campaigns.sweep.executors import DaskCluster, Executor, LocalPool
from cmpc.campaigns.sweep.spec import SweepSpec
from cmpc.campaigns.sweep.store import (
    FORMAT,
    MANIFEST,
    SUMMARY,
    TABLE,
    arrow,
    prepare_output,
    read_rows,
    rows_to_table,
    write_part,
)
from cmpc.campaigns.sweep.summary import summarize
from cmpc.campaigns.sweep.trials import Trial, expand, run_trial, sweep_hash
from cmpc.files import write_atomic, write_json
from cmpc.report import sweep_figures
from cmpc.scenarios.document import one_line

__all__ = ["SweepOutcome", "run_sweep", "write_figures"]

# What the local pool's workers import once, before the first trial: the trial runner, and
# with it numpy, scipy, the controller and the solvers.
_PRELOAD = ("cmpc.campaigns.sweep.trials",)



def write_figures(out: str | os.PathLike, rows: Sequence[dict], summary: dict,
                  spec: SweepSpec) -> dict[str, str]:
    """Write a sweep's figures as PNG into ``out`` (:mod:`cmpc.report.sweep_figures`).

    Parameters
    ----------
    out : path-like
        The folder.
    rows : sequence of dict
        The trials' rows.
    summary : dict
        Their summary (:func:`cmpc.campaigns.sweep.summary.summarize`).
    spec : SweepSpec
        The sweep file (controllers, name, success threshold).

    Returns
    -------
    dict
        File name -> caption.
    """
    return sweep_figures.write_figures(out, rows, summary, controllers=spec.controllers, name=spec.name,
                                       threshold=spec.success_edge_excess_m)


@dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did.

    Attributes
    ----------
    out : pathlib.Path
        The output folder.
    total : int
        Trials of the sweep.
    skipped : int
        Trials found finished (``--resume``).
    ran : int
        Trials finished by this call.
    errors : int
        Rows with status ``"error"``, all of them.
    lost : int
        Trials not run because their worker failed (not a failure of the trial: run
        ``--resume`` to run them).
    lost_reason : str or None
        The first such error.
    summary : dict
        The content of ``summary.json``.
    figures : dict
        Figure file name -> caption.
    wall_time_s : float
        Wall-clock time of the call [s].
    executor : str
        Where the trials ran.
    """

    out: Path
    total: int
    skipped: int  # finished before (--resume)
    ran: int  # finished by this call
    errors: int  # rows with status "error", all of them
    lost: int
    lost_reason: str | None
    summary: dict
    figures: dict[str, str]
    wall_time_s: float
    executor: str


def run_sweep(
    spec: SweepSpec,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    resume: bool = False,
    force: bool = False,
    figures: bool = True,
    progress: Callable[[int, int, int], None] | None = None,
    trials: Sequence[Trial] | None = None,
) -> SweepOutcome:
    """Run a sweep into the folder ``out``, in parallel.

    Parameters
    ----------
    spec : SweepSpec
        The sweep file.
    out : path
        Output folder: ``sweep.json`` (manifest), ``trials/part-<trial_id>.parquet`` (one per
        finished trial, written as it arrives), and at the end ``trials.parquet``,
        ``summary.json`` and the figures.
    workers : int, optional
        Processes of the local pool (default: the number of cores).
    scheduler : str, optional
        Address of a Dask distributed scheduler; the trials then run on its workers.
    resume : bool
        Continue the sweep in ``out``: finished trials are kept, not run again.
    force : bool
        Delete ``out`` first if it exists.
    figures : bool
        Write the PNG figures.
    progress : callable, optional
        ``progress(done, failed, total)`` before the first trial and after each one.
    trials : sequence of Trial, optional
        ``expand(spec)`` if already computed.

    Raises
    ------
    SweepSpecError
        If a trial's scenario is invalid (before anything is written).
    SweepOutputError
        If ``out`` exists (without ``resume`` or ``force``) or holds another sweep.
    """
    t0 = time.perf_counter()
    if workers is not None and scheduler is not None:
        raise ValueError("workers applies to the local pool; a Dask cluster's workers are set up where it runs")
    arrow()
    trials = list(expand(spec) if trials is None else trials)
    out = Path(out)
    digest = sweep_hash(trials)
    manifest = {"format": FORMAT, "cmpc_version": __version__, "sweep_hash": digest,
                "trials": len(trials), "status": "running",
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "resumed": 0, "spec": spec.as_dict()}
    prepare_output(out, manifest, resume=resume, force=force)

    by_id = {t.trial_id: t for t in trials}
    done = {r["trial_id"]: r for r in read_rows(out) if r["trial_id"] in by_id}
    skipped = len(done)
    todo = [t for t in trials if t.trial_id not in done]
    errors = sum(r.get("status") != "ok" for r in done.values())
    lost: list[str] = []
    ran = 0
    description = "nothing to run"
    if progress:
        progress(skipped, errors, len(trials))
    if todo:
        executor: Executor = DaskCluster(scheduler) if scheduler is not None else LocalPool(workers, preload=_PRELOAD)
        description = executor.description
        pending: dict[Any, Trial] = {}
        try:
            for t in todo:
                fut = executor.submit(run_trial, t.doc, t.controller, key=f"cmpc-trial-{digest[:8]}-{t.trial_id}")
                pending[fut] = t
            for fut, result, failure in executor.as_completed(list(pending)):
                t = pending.pop(fut)
                if failure is not None:  # the worker, not the trial, failed: run it again on resume
                    lost.append(one_line(f"{type(failure).__name__}: {failure}"))
                else:
                    row = {**t.columns(), **result}
                    write_part(out, row, spec.parameters)
                    done[t.trial_id] = row
                    ran += 1
                    errors += row["status"] != "ok"
                if progress:
                    progress(len(done), errors + len(lost), len(trials))
        except BaseException:
            executor.close(pending=list(pending))
            raise
        executor.close()

    _, pq = arrow()
    rows = list(done.values())
    table = rows_to_table(rows, spec.parameters)
    write_atomic(out / TABLE, lambda fh: pq.write_table(table, fh))
    summary = summarize(rows, spec)
    summary["lost"] = len(lost)
    wall = time.perf_counter() - t0
    summary["wall_time_s"] = wall
    summary["executor"] = description
    written = write_figures(out, rows, summary, spec) if figures else {}
    summary["figures"] = written
    write_json(out / SUMMARY, summary, sort_keys=False, durable=False)
    manifest["status"] = "complete" if len(rows) == len(trials) else "incomplete"
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    write_json(out / MANIFEST, manifest, sort_keys=False, durable=True)
    return SweepOutcome(out=out, total=len(trials), skipped=skipped, ran=ran, errors=errors,
                        lost=len(lost), lost_reason=lost[0] if lost else None, summary=summary,
                        figures=written, wall_time_s=wall, executor=description)

