"""Writing results so that nothing is lost or half-written: the one atomic writer of cmpc.

A file is written through :func:`write_atomic` (a temporary sibling, then one ``rename``): a
reader, or the next run after a killed one, sees the old file or the complete new one. An
output folder is built in a temporary sibling folder and moved into place with one
``rename`` when complete: a run that is killed leaves either its complete results or none. An
existing folder is never overwritten silently: the caller asks for ``force`` (the old folder is
then replaced only once the new one is complete).
"""

from __future__ import annotations

import csv
import json
import math
import os
import secrets
import shutil
import tempfile
from collections.abc import Callable
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

__all__ = [
    "OutputExistsError",
    "atomic_output_dir",
    "write_atomic",
    "write_json",
    "write_timeseries_csv",
    "to_jsonable",
]


class OutputExistsError(ValueError):
    """The output folder exists and ``force`` was not given."""


def to_jsonable(obj):
    """Plain JSON types for numpy scalars/arrays, enums and non-finite floats (as null).

    Parameters
    ----------
    obj : object
        A value, possibly nested in dicts, lists and tuples; dict keys become strings.
    """
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, (np.bool_, bool)):
        return bool(obj)
    if isinstance(obj, (np.integer,)):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        return f if math.isfinite(f) else None
    if hasattr(obj, "value") and hasattr(obj, "name"):  # Enum
        return obj.value
    return obj


def write_atomic(path: str | os.PathLike, write: Callable[[IO[bytes]], Any], *,
                 durable: bool = False) -> None:
    """Write a file through ``write(fileobj)`` in a temporary sibling, then rename it into place.

    A reader, or the next run after a killed one, sees the old file or the complete new one,
    never a part. A writer killed before the rename leaves a hidden ``.<name>.<pid>-<hex>.tmp``
    sibling behind (never read as a result).

    Parameters
    ----------
    path : path-like
        The file to write; its folder must exist. The file's mode is ``0o666`` less the umask.
    write : callable
        Called once with the open binary file.
    durable : bool
        Also flush the file to the disk (``fsync``) before the rename. That only matters if the
        machine itself goes down.
    """
    path = Path(path)
    tmp = str(path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp"))
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o666)  # the umask applies
    try:
        with os.fdopen(fd, "wb") as fh:
            write(fh)
            if durable:
                fh.flush()
                os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_json(path: str | os.PathLike, data: Any, *, sort_keys: bool = True, durable: bool = True) -> None:
    """Write ``data`` as indented JSON (:func:`to_jsonable` first) with :func:`write_atomic`.

    Parameters
    ----------
    path : path-like
        The file to write.
    data : object
        The content; what JSON cannot hold after :func:`to_jsonable` is written as its ``str``.
    sort_keys : bool
        Sort the keys of every table (``metrics.json``); False keeps the insertion order
        (a sweep's ``summary.json``, which reads top-down).
    durable : bool
        Flush to the disk before the rename (see :func:`write_atomic`).
    """
    text = json.dumps(to_jsonable(data), indent=2, sort_keys=sort_keys, default=str) + "\n"
    write_atomic(path, lambda fh: fh.write(text.encode("utf-8")), durable=durable)


@contextmanager
def atomic_output_dir(target: Path, *, force: bool = False):
    """Yield a temporary folder that becomes ``target`` when the block completes.

    Parameters
    ----------
    target : path-like
        The output folder.
    force : bool
        Replace ``target`` if it exists (only once the new folder is complete).

    Raises
    ------
    OutputExistsError
        If ``target`` exists (and is not empty) and ``force`` is False — checked before any work.
    """
    target = Path(target)
    if target.exists() and not target.is_dir():
        raise OutputExistsError(f"{target} exists and is not a folder")
    if target.exists() and any(target.iterdir()) and not force:
        raise OutputExistsError(f"{target} already exists; pass --force to replace it")
    target.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{target.name}.partial-", dir=target.parent))
    os.chmod(tmp, 0o755)
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    old = None
    if target.exists():
        old = target.parent / f".{target.name}.old-{os.getpid()}"
        os.replace(target, old)
    os.replace(tmp, target)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


def write_timeseries_csv(path: Path, result) -> None:
    """Plant-rate time series of a :class:`cmpc.sim.result.SimResult` as CSV.

    With friction estimation, five more columns: the estimate, its standard deviation, the
    probability of low friction, the detection (0 or 1) and the nominal friction the
    controller used, each held from its control step to the next.

    Parameters
    ----------
    path : path-like
        The file to write.
    result : SimResult
        The closed-loop run.
    """
    cols = ["t", "s", "e", "dpsi", "ux", "uy", "r", "delta", "mu_front", "mu_rear"]
    data = np.column_stack([result.t, result.state, result.delta, result.mu_front, result.mu_rear])
    if result.mu_estimate.size:
        # The friction estimator's outputs, held from each control step to the next.
        step = np.clip(np.searchsorted(result.t_ctrl, result.t, side="right") - 1, 0, result.mu_estimate.size - 1)
        cols += ["mu_estimate", "mu_sigma", "low_mu_probability", "low_mu_detected", "nominal_mu_used"]
        data = np.column_stack([data, result.mu_estimate[step], result.mu_sigma[step],
                                result.low_mu_probability[step], result.low_mu_detected[step].astype(float),
                                result.nominal_mu_used[step]])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in data:
            w.writerow([f"{v:.9g}" for v in row])
