"""Writing results so that nothing is lost or half-written.

An output folder is built in a temporary sibling folder and moved into place with one
``rename`` when complete: a run that is killed leaves either its complete results or none. An
existing folder is never overwritten silently: the caller asks for ``force`` (the old folder is
then replaced only once the new one is complete).
"""

from __future__ import annotations

import csv
import json
import math
import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["OutputExistsError", "atomic_output_dir", "write_json", "write_timeseries_csv", "to_jsonable"]


class OutputExistsError(ValueError):
    """The output folder exists and ``force`` was not given."""


def to_jsonable(obj):
    """Plain JSON types for numpy scalars/arrays, enums and non-finite floats (as null)."""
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


def write_json(path: Path, data) -> None:
    """Write JSON atomically (temporary file in the same folder, then rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", dir=path.parent)
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(to_jsonable(data), fh, indent=2, sort_keys=True)
            fh.write("\n")
            fh.flush()
            os.fsync(fh.fileno())
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


@contextmanager
def atomic_output_dir(target: Path, *, force: bool = False):
    """Yield a temporary folder that becomes ``target`` when the block completes.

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
    """Plant-rate time series of a :class:`cmpc.sim.loop.SimResult` as CSV."""
    cols = ["t", "s", "e", "dpsi", "ux", "uy", "r", "delta", "mu_front", "mu_rear"]
    data = np.column_stack([result.t, result.state, result.delta, result.mu_front, result.mu_rear])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(cols)
        for row in data:
            w.writerow([f"{v:.9g}" for v in row])
