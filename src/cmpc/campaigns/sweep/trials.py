"""The trials of a sweep: the expansion of a sweep file, and one trial run in a worker.

Trials: the grid points in order (the first key varies slowest), each with samples 0..N-1,
each with every controller: trial ``i`` is point ``i // len(controllers)``. Every key of
``[random]`` has its own random stream (``numpy.random.default_rng([seed, crc32(key)])``), so
adding or removing a key leaves the others' draws unchanged, and every grid point sees the same
N draws (common random numbers). A trial's id is its index and a digest of its scenario
document and controller; the sweep's hash is the digest of all ids. ``--resume`` refuses an
output folder written for another hash.

A trial's row is :func:`run_trial`'s result after :meth:`Trial.columns` (the columns are listed
in :mod:`cmpc.campaigns.sweep.columns`).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import os
import socket
import time
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from cmpc.campaigns.sweep.messages import SpecDoc, SweepSpecError, show
from cmpc.campaigns.sweep.paths import apply_path, parse_path
from cmpc.campaigns.sweep.spec import SweepSpec, random_stream
from cmpc.scenarios import ScenarioError, from_dict
from cmpc.scenarios.document import one_line
from cmpc.scenarios.generalization import GENERATORS
from cmpc.sim.loop import simulate

__all__ = ["Trial", "expand", "sweep_hash", "flatten_metrics", "run_trial", "cell", "digest"]



@dataclass(frozen=True)
class Trial:
    """One closed-loop run of a sweep: a scenario document and a controller.

    Attributes
    ----------
    trial_id : str
        The trial's index and a digest of its document and controller (``"0007-3fa2..."``).
    trial : int
        Its index in the sweep.
    point : int
        Its parameter point (``trial // len(controllers)``).
    sample : int
        Its random sample (0 without ``[random]``).
    controller : str
        ``"dmpc"`` or ``"cmpc"``.
    params : dict
        Each varied key's value.
    doc : dict
        The complete scenario document.
    """

    trial_id: str
    trial: int
    point: int
    sample: int
    controller: str
    params: dict[str, Any]
    doc: dict

    def columns(self) -> dict[str, Any]:
        """The identifying columns of this trial's row (parameters as table values)."""
        row: dict[str, Any] = {"trial_id": self.trial_id, "trial": self.trial, "point": self.point,
                               "sample": self.sample, "controller": self.controller}
        row.update({k: cell(v) for k, v in self.params.items()})
        return row


def cell(value: Any) -> Any:
    """A parameter value as a table cell: scalars as they are, arrays and tables as JSON.

    Parameters
    ----------
    value : object
        A value of a varied key.
    """
    if isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def digest(obj: Any) -> str:
    """The SHA-256 (hex) of the canonical JSON of ``obj`` (sorted keys, no spaces).

    Parameters
    ----------
    obj : object
        Plain data (what JSON cannot hold is written as its ``str``).
    """
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _describe(params: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {show(v, 24)}" for k, v in params.items()) or "the base scenario"


def expand(spec: SweepSpec) -> list[Trial]:
    """All trials of a sweep, in order; every point's scenario is checked first.

    Parameters
    ----------
    spec : SweepSpec
        The sweep file.

    Raises
    ------
    SweepSpecError
        If a point's scenario is invalid (``"<file>: point 7 (speed.ux = -1): speed.ux: must be
        > 0 ..."``), or a controller cannot run it (``cmpc`` without contingencies).
    """
    fail = SpecDoc(spec.source).fail
    base = copy.deepcopy(spec.base)
    for text, value in spec.fixed.items():
        apply_path(base, parse_path(text), value)
    build = GENERATORS[spec.generator][0] if spec.generator else None
    grid_keys = list(spec.grid)
    combos = list(itertools.product(*spec.grid.values()))  # [()] without a grid
    n_samples = max(spec.samples, 1)
    draws = {k: d.draw(random_stream(spec.seed, k), n_samples) for k, d in spec.random.items()}
    paths = {k: parse_path(k) for k in (spec.random if build else spec.parameters)}
    n = spec.n_trials
    width = max(4, len(str(n - 1)))
    trials: list[Trial] = []
    for g, combo in enumerate(combos):
        for j in range(n_samples):
            point = g * n_samples + j
            params = dict(zip(grid_keys, combo))
            params.update({k: v[j] for k, v in draws.items()})
            label = f"point {point} ({_describe(params)})"
            if build is None:
                doc = copy.deepcopy(base)
            else:
                try:
                    doc = build(**dict(zip(grid_keys, combo)))
                except (TypeError, ValueError) as err:
                    fail(label, f"the generator {spec.generator}: {err}")
                for text, value in spec.fixed.items():
                    apply_path(doc, parse_path(text), value)
            for k, v in params.items():
                if k in paths:
                    apply_path(doc, paths[k], v)
            try:
                scenario = from_dict(doc, source=f"{spec.source}: {label}")
            except ScenarioError as err:
                raise SweepSpecError(str(err)) from None
            for controller in spec.controllers:
                try:
                    scenario.controller_config(controller)
                except ValueError as err:
                    fail(label, f"controller {controller}: {err}")
                index = len(trials)
                short = digest({"controller": controller, "doc": doc})[:10]
                trials.append(Trial(f"{index:0{width}d}-{short}", index, point, j, controller,
                                    params, doc))
    return trials


def sweep_hash(trials: Sequence[Trial]) -> str:
    """The digest of a sweep's trials (their ids hold their documents' digests).

    Parameters
    ----------
    trials : sequence of Trial
        The trials, in order (:func:`expand`).
    """
    return digest([t.trial_id for t in trials])


# --------------------------------------------------------------------------------------------
# one trial (runs in a worker process)


def flatten_metrics(metrics: dict, prefix: str = "") -> dict[str, Any]:
    """Metrics as table columns: nested tables joined with ``_`` (``solve_ms`` -> ``solve_ms_p50``).

    Parameters
    ----------
    metrics : dict
        A run's metrics (:attr:`cmpc.sim.result.SimResult.metrics`).
    prefix : str
        Put before every column name.
    """
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, dict):
            out.update(flatten_metrics(value, name + "_"))
        elif isinstance(value, np.generic):
            out[name] = value.item()
        elif value is None or isinstance(value, (bool, int, float, str)):
            out[name] = value
        else:
            out[name] = json.dumps(value, default=str)
    return out


def run_trial(doc: dict, controller: str) -> dict[str, Any]:
    """Run one closed-loop trial; never raises for a problem of the trial itself.

    Parameters
    ----------
    doc : dict
        The trial's complete scenario document.
    controller : str
        ``"dmpc"`` or ``"cmpc"``.

    Returns
    -------
    dict
        ``status`` ``"ok"`` with the flattened metrics, or ``"error"`` with ``error`` (the
        exception's type and message); ``wall_s`` and ``worker`` (``host:pid``) in both cases.
    """
    t0 = time.perf_counter()
    try:
        scenario = from_dict(doc, source="trial")
        result = simulate(scenario, controller)
        row: dict[str, Any] = {"status": "ok", "error": None}
        row.update(flatten_metrics(result.metrics))
    except Exception as exc:  # a failed trial is a row, never a crashed sweep
        row = {"status": "error", "error": one_line(f"{type(exc).__name__}: {exc}")}
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


