"""The output folder of a sweep: Parquet parts written as trials finish, the manifest, resume.

``<out>/sweep.json`` (the manifest: the sweep file, its hash, the status),
``<out>/trials/part-<trial_id>.parquet`` (one per finished trial, written atomically the
moment it arrives, so a killed sweep loses at most the trials that were running), and at the
end ``trials.parquet`` (all rows) and ``summary.json``. ``--resume`` reads the parts back and
runs only the trials without one. Every file goes through the one atomic writer,
:func:`cmpc.files.write_atomic`.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path

from cmpc.campaigns.sweep.columns import ID_COLUMNS, METRIC_COLUMNS, TAIL_COLUMNS
from cmpc.campaigns.sweep.messages import SweepOutputError
from cmpc.files import write_atomic, write_json

__all__ = ["MANIFEST", "PARTS_DIR", "TABLE", "SUMMARY", "FORMAT", "arrow", "rows_to_table",
           "write_part", "read_rows", "prepare_output"]

MANIFEST = "sweep.json"
PARTS_DIR = "trials"
TABLE = "trials.parquet"
SUMMARY = "summary.json"
FORMAT = 1  # of the output folder



def arrow():
    """``(pyarrow, pyarrow.parquet)``, or an ImportError that says how to install them."""
    try:
        import pyarrow
        import pyarrow.parquet
    except ImportError as err:
        raise ImportError("cmpc sweep needs pyarrow (pip install 'cmpc[sweep]')") from err
    return pyarrow, pyarrow.parquet


def _column(pa, values: list, type_name: str | None):
    if type_name is not None:
        return pa.array(values, type=pa.type_for_alias(type_name))
    try:
        return pa.array(values)
    except (pa.ArrowInvalid, pa.ArrowTypeError):  # mixed kinds: keep them as text
        return pa.array([None if v is None else (v if isinstance(v, str) else json.dumps(v)) for v in values])


def rows_to_table(rows: Sequence[dict], parameters: Sequence[str]):
    """A :class:`pyarrow.Table` of result rows, sorted by trial, in a fixed column order.

    Columns: the id columns, the parameters, the run metrics of ``metrics.json``, the other
    metrics (sorted), ``wall_s`` and ``worker`` (:mod:`cmpc.campaigns.sweep.columns`). A missing
    value is null.

    Parameters
    ----------
    rows : sequence of dict
        Result rows.
    parameters : sequence of str
        The sweep's varied keys (their columns follow the id columns).
    """
    pa, _ = arrow()
    rows = sorted(rows, key=lambda r: r["trial"])
    types = dict(ID_COLUMNS + METRIC_COLUMNS + TAIL_COLUMNS)
    known = [name for name, _ in ID_COLUMNS] + list(parameters) + [name for name, _ in METRIC_COLUMNS]
    seen = set(known) | {name for name, _ in TAIL_COLUMNS}
    extra = sorted({k for r in rows for k in r if k not in seen})
    names = known + extra + [name for name, _ in TAIL_COLUMNS]
    return pa.table({name: _column(pa, [r.get(name) for r in rows], types.get(name)) for name in names})


def write_part(out: Path, row: dict, parameters: Sequence[str]) -> None:
    """Write one finished trial's row as ``trials/part-<trial_id>.parquet`` (atomically).

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    row : dict
        The trial's row.
    parameters : sequence of str
        The sweep's varied keys.
    """
    _, pq = arrow()
    table = rows_to_table([row], parameters)
    write_atomic(out / PARTS_DIR / f"part-{row['trial_id']}.parquet", lambda fh: pq.write_table(table, fh))


def read_rows(out: str | os.PathLike) -> list[dict]:
    """The rows of the finished trials in an output folder (its part files), sorted by trial.

    A part that cannot be read (not written by this module) is skipped, so its trial runs
    again on ``--resume``; leftover temporary files are ignored.

    Parameters
    ----------
    out : path-like
        The output folder.
    """
    _, pq = arrow()
    rows = []
    folder = Path(out) / PARTS_DIR
    if not folder.is_dir():
        return rows
    for part in sorted(folder.glob("part-*.parquet")):
        try:
            got = pq.read_table(part).to_pylist()
        except Exception:  # noqa: BLE001 - any unreadable part is a trial to run again
            continue
        if len(got) == 1 and f"part-{got[0].get('trial_id')}.parquet" == part.name:
            rows.append(got[0])
    return sorted(rows, key=lambda r: r["trial"])


def prepare_output(out: Path, manifest: dict, *, resume: bool, force: bool) -> None:
    """Make ``out`` ready for this sweep: new, replaced (force) or continued (resume).

    Writes the manifest; on resume, ``manifest`` takes the old start time and resume count.

    Parameters
    ----------
    out : pathlib.Path
        The output folder.
    manifest : dict
        This sweep's ``sweep.json`` (its ``sweep_hash`` must match the folder's on resume).
    resume : bool
        Continue the sweep in ``out``.
    force : bool
        Delete ``out`` first if it exists.

    Raises
    ------
    SweepOutputError
        If ``out`` cannot be used this way.
    """
    if resume and force:
        raise SweepOutputError("give --resume or --force, not both")
    if out.exists() and not out.is_dir():
        raise SweepOutputError(f"{out} exists and is not a folder")
    exists = out.exists() and any(out.iterdir())
    if exists and resume:
        try:
            old = json.loads((out / MANIFEST).read_text(encoding="utf-8"))
        except (OSError, ValueError):
            raise SweepOutputError(f"{out} is not a sweep's output folder (no readable {MANIFEST}); "
                                   "choose another --out") from None
        if old.get("sweep_hash") != manifest["sweep_hash"]:
            raise SweepOutputError(
                f"{out} holds another sweep (hash {str(old.get('sweep_hash'))[:12]}, this one "
                f"{manifest['sweep_hash'][:12]}): the sweep file or its base scenario changed; "
                "use a new --out, or --force to start over")
        manifest["started"] = old.get("started", manifest["started"])
        manifest["resumed"] = int(old.get("resumed", 0)) + 1
    elif exists and not force:
        raise SweepOutputError(f"{out} already exists; pass --resume to continue it or --force to replace it")
    elif exists:
        shutil.rmtree(out)
    (out / PARTS_DIR).mkdir(parents=True, exist_ok=True)
    for stale in (out / PARTS_DIR).glob(".*.tmp"):  # a killed writer's, never renamed
        stale.unlink(missing_ok=True)
    write_json(out / MANIFEST, manifest, sort_keys=False, durable=True)


