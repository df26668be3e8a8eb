"""Parameter sweeps: many closed-loop runs of variations of one scenario, in parallel.

Data flow: sweep file (TOML) -> :class:`SweepSpec` (checked key by key) -> :func:`expand` ->
:class:`Trial` s, every one's scenario validated up front with :func:`cmpc.scenarios.from_dict`
-> an :class:`Executor` (a local process pool, or a Dask cluster) runs :func:`run_trial` on each
-> one row per trial, written as its own Parquet part file the moment it arrives -> at the end
``trials.parquet`` (all rows), ``summary.json`` and PNG figures. The core (simulation) knows
nothing of sweeps; this module knows nothing of the command line.

The sweep file::

    name = "ice_patch_speed"           # optional (default: the file's stem)
    description = "..."                # optional
    base = "ice_turn"                  # a built-in scenario, or a path relative to this file;
                                       # or an inline [base] table holding a scenario document
    controllers = ["dmpc", "cmpc"]     # optional (default both)
    seed = 1                           # optional (default 0): seeds [random]
    success_edge_excess_m = 0.3        # optional: the success threshold of the summary [m]

    [set]                              # optional: the same value in every trial
    "simulation.t_max" = 12.0
    [grid]                             # optional: every combination (cartesian product)
    "surface.patches[0].s_start" = [40.0, 44.0, 48.0]
    "speed.ux" = [4.75, 5.0, 5.25]
    [random]                           # optional: `samples` draws, crossed with the grid
    samples = 20
    "vehicle.cf" = {uniform = [100e3, 140e3]}     # [low, high)
    "simulation.e0" = {normal = [0.0, 0.1]}       # [mean, standard deviation]
    "surface.patches[0].mu" = {choice = [0.08, 0.10, 0.12]}
    "controller.horizon.n_long" = {integers = [40, 60]}   # [low, high], both included

A key is a path into the scenario document (:mod:`cmpc.scenarios.loader` lists its keys):
names joined by ``.``, array entries as ``[i]``. Quote it (TOML reads an unquoted ``a.b`` as
nested tables; that is accepted too, and a table in ``[set]`` sets its keys one by one). A
missing table on the way is created; an array entry must exist in the base. ``[set]`` applies first, then the grid, then the random draws; within
the grid and the random draws no key may contain another.

Trials: the grid points in order (the first key varies slowest), each with samples 0..N-1,
each with every controller: trial ``i`` is point ``i // len(controllers)``. Every key of
``[random]`` has its own random stream (``numpy.random.default_rng([seed, crc32(key)])``), so
adding or removing a key leaves the others' draws unchanged, and every grid point sees the same
N draws (common random numbers). A trial's id is its index and a digest of its scenario
document and controller; the sweep's hash is the digest of all ids. ``--resume`` refuses an
output folder written for another hash.

A row per trial: ``trial_id``, ``trial``, ``point``, ``sample``, ``controller``, ``status``
(``"ok"`` or ``"error"``: the run raised; ``error`` has the message), one column per varied
key (named by its path; arrays and tables as JSON text), every metric of
:func:`cmpc.closedloop.compute_metrics` (nested tables flattened: ``solve_ms_p50``, ...),
``wall_s`` and ``worker``. Wall-clock columns (``wall_s``, ``solve_ms_*``, ``step_ms_*``,
``worker``) differ from run to run; every other column is a deterministic function of the sweep
file (:data:`TIMING_COLUMNS`).

Success (summary): the run raised nothing, reached the end of the path (``completed``) and its
body stayed within ``success_edge_excess_m`` of the road edges (``max_edge_excess_m``).
"""

from __future__ import annotations

import copy
import hashlib
import itertools
import json
import math
import multiprocessing
import os
import re
import secrets
import shutil
import socket
import threading
import time
import tomllib
import zlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures import as_completed as _futures_as_completed
from dataclasses import dataclass, field
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from cmpc.scenario import CONTROLLER_KINDS
from cmpc.scenarios import ScenarioError, builtin_names, from_dict
from cmpc.scenarios.loader import _did_you_mean, _Doc, _parse_toml
from cmpc.closedloop import simulate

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

DEFAULT_SUCCESS_EDGE_EXCESS_M = 0.3  # [m] the ice outcome threshold of SPEC §6 / experiments.py
MAX_TRIALS = 1_000_000  # trials one sweep file may expand to
MANIFEST = "sweep.json"
PARTS_DIR = "trials"
TABLE = "trials.parquet"
SUMMARY = "summary.json"
_FORMAT = 1  # of the output folder

# Columns whose values are wall-clock measurements or places: they differ between two runs of
# the same sweep. Every other column is deterministic.
TIMING_COLUMNS = ("wall_s", "worker", "solve_ms_mean", "solve_ms_p50", "solve_ms_p95", "solve_ms_max",
                  "step_ms_mean", "step_ms_p50", "step_ms_p95", "step_ms_max")

# (name, arrow type) of the columns every row has, in table order.
_ID_COLUMNS = (("trial_id", "string"), ("trial", "int64"), ("point", "int64"), ("sample", "int64"),
               ("controller", "string"), ("status", "string"), ("error", "string"))
_TAIL_COLUMNS = (("wall_s", "double"), ("worker", "string"))
# The metrics of SPEC §7 (flattened), typed so that a table of error rows still has them.
_SPEC_METRICS = (
    ("completed", "bool"), ("max_edge_excess_m", "double"), ("max_abs_e_m", "double"),
    ("rms_e_m", "double"), ("min_e_m", "double"), ("max_abs_beta_rad", "double"),
    ("max_abs_r_radps", "double"), ("solver_failures", "int64"),
    *((f"{m}_{s}", "double") for m in ("solve_ms", "step_ms") for s in ("mean", "p50", "p95", "max")),
    ("steps", "int64"),
)
_RESERVED = frozenset(name for name, _ in _ID_COLUMNS + _TAIL_COLUMNS)

_SPEC_KEYS = ("name", "description", "base", "controllers", "seed", "success_edge_excess_m",
              "set", "grid", "random")
_NAME = re.compile(r"[A-Za-z0-9_-]+")
_PATH_PIECE = re.compile(r"([A-Za-z0-9_-]+)((?:\[[0-9]+\])*)")
_INDEX = re.compile(r"\[([0-9]+)\]")
_LINE_BREAKS = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")


class SweepSpecError(ScenarioError):
    """A problem with a sweep file: one line, ``"<file>: <key>: <reason>"``."""


class SweepOutputError(ValueError):
    """The output folder cannot be used (exists without --force/--resume, or another sweep's)."""


# --------------------------------------------------------------------------------------------
# messages


def _one_line(text: str) -> str:
    return _LINE_BREAKS.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def _show(value: object, limit: int = 60) -> str:
    """A short rendering of a value for messages."""
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:.6g}" if math.isfinite(value) else repr(value)
    elif isinstance(value, (dict, list)):
        text = json.dumps(value, default=str)
    else:
        text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _type_name(value: object) -> str:
    for typ, name in ((bool, "boolean"), (int, "integer"), (float, "float"), (str, "string"),
                      (list, "array"), (dict, "table")):
        if isinstance(value, typ):
            return name
    return type(value).__name__


def _fmt_key(key: str) -> str:
    return key if _NAME.fullmatch(key) else json.dumps(key)


def _suggestion(word: str, choices: Iterable[str]) -> str:
    return _did_you_mean(word, choices)


class _Spec(_Doc):
    """The sweep file being read: its name for messages (errors are SweepSpecError)."""

    error = SweepSpecError

    def table(self, key: str, value: object) -> dict:
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {_show(value)} ({_type_name(value)})")
        return value


# --------------------------------------------------------------------------------------------
# key paths into a scenario document


def parse_path(text: str) -> tuple[str | int, ...]:
    """``"surface.patches[0].mu"`` -> ``("surface", "patches", 0, "mu")``.

    Raises
    ------
    ValueError
        If ``text`` is not names (letters, digits, ``_``, ``-``) joined by dots, each followed
        by any number of ``[index]``.
    """
    parts: list[str | int] = []
    for piece in text.split("."):
        m = _PATH_PIECE.fullmatch(piece)
        if m is None:
            raise ValueError(f"not a key path (names joined by '.', array entries as [i]), got {_show(text)}")
        parts.append(m.group(1))
        parts.extend(int(i) for i in _INDEX.findall(m.group(2)))
    return tuple(parts)


def format_path(path: Sequence[str | int]) -> str:
    """The text of a key path: ``("surface", "patches", 0, "mu")`` -> ``"surface.patches[0].mu"``."""
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def _apply(doc: dict, path: tuple[str | int, ...], value: Any) -> None:
    """Set ``doc[path] = value`` in place; missing tables on the way are created.

    Raises
    ------
    ValueError
        If the path runs through something that is not a table or an array, or names an array
        entry that does not exist.
    """
    node: Any = doc
    for depth, part in enumerate(path):
        here = format_path(path[:depth]) or "the document"
        last = depth == len(path) - 1
        if isinstance(part, int):
            if not isinstance(node, list):
                raise ValueError(f"{here} is not an array in the base scenario ({_type_name(node)})")
            if not 0 <= part < len(node):
                raise ValueError(f"{here} has {len(node)} entries in the base scenario, no [{part}]")
        else:
            if not isinstance(node, dict):
                raise ValueError(f"{here} is not a table in the base scenario ({_type_name(node)})")
            if not last and part not in node:
                if isinstance(path[depth + 1], int):
                    raise ValueError(f"{format_path(path[: depth + 1])} is not in the base scenario "
                                     "(an array entry [i] needs the array)")
                node[part] = {}
        if last:
            node[part] = copy.deepcopy(value)
        else:
            node = node[part]


def _flatten(spec: _Spec, key: str, table: dict, prefix: str,
             is_leaf: Callable[[Any], bool]) -> Iterator[tuple[str, tuple[str | int, ...], Any]]:
    """``(key path text, key path, value)`` of a table of key paths; sub-tables are prefixes."""
    for name, value in table.items():
        text = f"{prefix}.{name}" if prefix else name
        shown = f"{key}.{_fmt_key(text)}"
        try:
            path = parse_path(text)
        except ValueError as err:
            spec.fail(shown, str(err))
        if isinstance(value, dict) and not is_leaf(value):
            if not value:
                spec.fail(shown, "an empty table sets nothing")
            yield from _flatten(spec, key, value, text, is_leaf)
        else:
            yield format_path(path), path, value


# --------------------------------------------------------------------------------------------
# random draws


class DistKind(Enum):
    """The distributions of ``[random]``."""

    UNIFORM = "uniform"  # [low, high): floats
    NORMAL = "normal"  # [mean, standard deviation]: floats
    CHOICE = "choice"  # [v0, v1, ...]: one of the values, each equally likely
    INTEGERS = "integers"  # [low, high]: integers, both ends included


_DIST_NAMES = tuple(k.value for k in DistKind)


@dataclass(frozen=True)
class Distribution:
    """One ``[random]`` entry: what to draw for a key."""

    kind: DistKind
    args: tuple

    def __post_init__(self) -> None:
        kind, args = DistKind(self.kind), tuple(self.args)
        object.__setattr__(self, "kind", kind)
        object.__setattr__(self, "args", args)
        if kind is DistKind.CHOICE:
            if not args:
                raise ValueError("choice needs at least one value")
            return
        if len(args) != 2:
            raise ValueError(f"{kind.value} needs two numbers, got {len(args)}")
        numbers = all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args)
        if not numbers or not all(math.isfinite(a) for a in args):
            raise ValueError(f"{kind.value} needs two finite numbers, got {_show(list(args))}")
        lo, hi = args
        if kind is DistKind.UNIFORM and not lo < hi:
            raise ValueError(f"uniform needs low < high, got [{_show(lo)}, {_show(hi)}]")
        if kind is DistKind.NORMAL and not hi >= 0:
            raise ValueError(f"normal needs a standard deviation >= 0, got {_show(hi)}")
        if kind is DistKind.INTEGERS:
            if not all(isinstance(a, int) for a in args):
                raise ValueError(f"integers needs two integers, got {_show(list(args))}")
            if not lo <= hi:
                raise ValueError(f"integers needs low <= high, got [{lo}, {hi}]")

    def draw(self, rng: np.random.Generator, n: int) -> list:
        """``n`` values as plain Python objects (float, int, or the chosen values themselves)."""
        if self.kind is DistKind.UNIFORM:
            return [float(v) for v in rng.uniform(self.args[0], self.args[1], size=n)]
        if self.kind is DistKind.NORMAL:
            return [float(v) for v in rng.normal(self.args[0], self.args[1], size=n)]
        if self.kind is DistKind.INTEGERS:
            return [int(v) for v in rng.integers(self.args[0], self.args[1], size=n, endpoint=True)]
        return [copy.deepcopy(self.args[int(i)]) for i in rng.integers(0, len(self.args), size=n)]

    def as_dict(self) -> dict:
        return {self.kind.value: list(self.args)}


def _is_distribution(value: object) -> bool:
    return isinstance(value, dict) and any(k in _DIST_NAMES for k in value)


def _rng(seed: int, key: str) -> np.random.Generator:
    """The random stream of one ``[random]`` key (independent of the other keys)."""
    return np.random.default_rng([seed, zlib.crc32(key.encode("utf-8"))])


# --------------------------------------------------------------------------------------------
# the sweep file


@dataclass(frozen=True)
class SweepSpec:
    """A checked sweep file. Build with :func:`load_spec` / :func:`loads_spec`.

    ``base`` is the base scenario document (a dict as :func:`tomllib.loads` gives it);
    ``fixed``, ``grid`` and ``random`` map key-path text to a value, to the grid's values, to a
    :class:`Distribution`, in file order.
    """

    name: str
    source: str
    base: dict
    base_source: str
    controllers: tuple[str, ...] = CONTROLLER_KINDS
    seed: int = 0
    samples: int = 0
    fixed: dict[str, Any] = field(default_factory=dict)
    grid: dict[str, tuple] = field(default_factory=dict)
    random: dict[str, Distribution] = field(default_factory=dict)
    success_edge_excess_m: float = DEFAULT_SUCCESS_EDGE_EXCESS_M
    description: str = ""

    @property
    def parameters(self) -> tuple[str, ...]:
        """The varied keys: the grid's, then the random ones (the parameter columns)."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def n_points(self) -> int:
        return math.prod(len(v) for v in self.grid.values()) * max(self.samples, 1)

    @property
    def n_trials(self) -> int:
        return self.n_points * len(self.controllers)

    def as_dict(self) -> dict:
        """A plain description (for ``sweep.json``)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "base": self.base_source,
            "controllers": list(self.controllers),
            "seed": self.seed,
            "samples": self.samples,
            "set": dict(self.fixed),
            "grid": {k: list(v) for k, v in self.grid.items()},
            "random": {k: d.as_dict() for k, d in self.random.items()},
            "success_edge_excess_m": self.success_edge_excess_m,
        }


def _read_toml_file(spec: _Spec, key: str, path: Path) -> dict:
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        spec.fail(key, f"{path}: no such file")
    except IsADirectoryError:
        spec.fail(key, f"{path}: is a directory, not a scenario file")
    except OSError as err:
        spec.fail(key, f"{path}: cannot read ({err.strerror or err})")
    except UnicodeDecodeError as err:
        spec.fail(key, f"{path}: not UTF-8 text (byte {err.start})")
    try:
        return tomllib.loads(text.removeprefix("\ufeff"))
    except (tomllib.TOMLDecodeError, RecursionError, ValueError) as err:
        spec.fail(key, f"{path}: invalid TOML ({err})")


def _read_base(spec: _Spec, value: object, base_dir: Path) -> tuple[dict, str]:
    """The base scenario document and what to call it; checked as a scenario."""
    if isinstance(value, dict):
        doc, source = copy.deepcopy(value), f"{spec.source}: base"
    elif isinstance(value, str):
        names = builtin_names()
        looks_like_name = not any(c in value for c in "/\\") and not value.endswith(".toml")
        if value in names:
            res = resources.files("cmpc.scenarios").joinpath("builtin", f"{value}.toml")
            doc, source = tomllib.loads(res.read_text(encoding="utf-8")), value
        elif looks_like_name and not (base_dir / value).exists():
            spec.fail("base", f"no built-in scenario or file {_show(value)}"
                              f"{_suggestion(value, names)} (built-ins: {', '.join(names)})")
        else:
            path = base_dir / value
            doc, source = _read_toml_file(spec, "base", path), str(path)
    else:
        spec.fail("base", "must be a built-in scenario name, a path or a scenario table, "
                          f"got {_show(value)} ({_type_name(value)})")
    try:
        from_dict(doc, source=source)
    except ScenarioError as err:
        if isinstance(value, dict):  # the message names the sweep file and base already
            raise SweepSpecError(str(err)) from None
        spec.fail("base", str(err))
    return doc, source


def _read_controllers(spec: _Spec, data: dict) -> tuple[str, ...]:
    controllers = data.get("controllers", list(CONTROLLER_KINDS))
    if not isinstance(controllers, list) or not controllers:
        spec.fail("controllers", f"must be a non-empty array of {', '.join(CONTROLLER_KINDS)}, "
                                 f"got {_show(controllers)}")
    for i, c in enumerate(controllers):
        if c not in CONTROLLER_KINDS:
            hint = _suggestion(c, CONTROLLER_KINDS) if isinstance(c, str) else ""
            spec.fail(f"controllers[{i}]", f"must be one of {', '.join(CONTROLLER_KINDS)}, got {_show(c)}{hint}")
    if len(set(controllers)) != len(controllers):
        spec.fail("controllers", f"lists a controller twice: {_show(controllers)}")
    return tuple(controllers)


def _read_scalars(spec: _Spec, data: dict, default_name: str) -> tuple[str, str, int, float]:
    """``name``, ``description``, ``seed`` and ``success_edge_excess_m``."""
    name = data.get("name", default_name)
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        spec.fail("name", f"must be a name of letters, digits, '_' and '-', got {_show(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        spec.fail("description", f"must be a string, got {_show(description)} ({_type_name(description)})")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        spec.fail("seed", f"must be an integer >= 0, got {_show(seed)}")
    threshold = data.get("success_edge_excess_m", DEFAULT_SUCCESS_EDGE_EXCESS_M)
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not (
            math.isfinite(threshold) and threshold >= 0):
        spec.fail("success_edge_excess_m", f"must be a number >= 0 [m], got {_show(threshold)}")
    return name, description, seed, float(threshold)


def _read_set(spec: _Spec, data: dict) -> dict[str, Any]:
    fixed: dict[str, Any] = {}
    for text, _, value in _flatten(spec, "set", spec.table("set", data.get("set", {})), "", lambda v: False):
        if text in fixed:
            spec.fail(f"set.{_fmt_key(text)}", "is given twice")
        fixed[text] = value
    return fixed


def _read_grid(spec: _Spec, data: dict) -> dict[str, tuple]:
    grid: dict[str, tuple] = {}
    for text, _, value in _flatten(spec, "grid", spec.table("grid", data.get("grid", {})), "", lambda v: False):
        key = f"grid.{_fmt_key(text)}"
        if not isinstance(value, list) or not value:
            spec.fail(key, f"must be a non-empty array of values, got {_show(value)} ({_type_name(value)})")
        if text in grid:
            spec.fail(key, "is given twice")
        grid[text] = tuple(value)
    return grid


def _read_random(spec: _Spec, data: dict, grid: dict[str, tuple]) -> tuple[int, dict[str, Distribution]]:
    """``samples`` (0 without ``[random]``) and the distribution of each key."""
    table = spec.table("random", data.get("random", {}))
    if not table:
        return 0, {}
    samples = table.get("samples")
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_TRIALS:
        what = "missing required key" if samples is None else f"got {_show(samples)}"
        spec.fail("random.samples", f"must be an integer in 1..{MAX_TRIALS} (draws per grid point), {what}")
    entries = {k: v for k, v in table.items() if k != "samples"}
    forms = " | ".join("{" + n + " = [...]}" for n in _DIST_NAMES)
    random: dict[str, Distribution] = {}
    for text, _, value in _flatten(spec, "random", entries, "", _is_distribution):
        key = f"random.{_fmt_key(text)}"
        if not _is_distribution(value):
            spec.fail(key, f"must be a distribution table ({forms}), got {_show(value)} ({_type_name(value)})")
        if len(value) != 1:
            extra = [k for k in value if k not in _DIST_NAMES] or list(value)[1:]
            spec.fail(f"{key}.{_fmt_key(extra[0])}",
                      "a distribution table has exactly one key, one of: " + ", ".join(_DIST_NAMES))
        kind, args = next(iter(value.items()))
        if not isinstance(args, list):
            spec.fail(f"{key}.{kind}", f"must be an array, got {_show(args)} ({_type_name(args)})")
        try:
            dist = Distribution(DistKind(kind), tuple(args))
        except ValueError as err:
            spec.fail(f"{key}.{kind}", str(err))
        if text in random or text in grid:
            spec.fail(key, "is varied twice (in [grid] and [random], or twice)")
        random[text] = dist
    if not random:
        spec.fail("random", "draws nothing: give at least one key with a distribution")
    return samples, random


def _check_keys(spec: _Spec, base: dict, fixed: dict[str, Any], grid: dict, random: dict) -> None:
    """Varied keys are distinct from each other and from [set]; every key reaches the base."""
    fixed_paths = {text: parse_path(text) for text in fixed}
    varied = {text: parse_path(text) for text in (*grid, *random)}
    for text, path in varied.items():
        where = f"{'grid' if text in grid else 'random'}.{_fmt_key(text)}"
        if text in fixed:
            spec.fail(where, "is also in [set]: a key is either fixed or varied")
        if text in _RESERVED:
            spec.fail(where, f"has the name of a result column ({text}); vary the keys inside it")
        for other_text, other in varied.items():
            if other != path and other[: len(path)] == path:
                spec.fail(where, f"contains the varied key {_show(other_text)}; vary one or the other")
        for fixed_text, other in fixed_paths.items():
            if other != path and other[: len(path)] == path:
                spec.fail(where, f"contains the key {_show(fixed_text)} of [set], which it would replace")
    doc = copy.deepcopy(base)
    for text, value in fixed.items():
        try:
            _apply(doc, fixed_paths[text], value)
        except ValueError as err:
            spec.fail(f"set.{_fmt_key(text)}", str(err))
    for text, path in varied.items():
        try:
            _apply(copy.deepcopy(doc), path, None)
        except ValueError as err:
            spec.fail(f"{'grid' if text in grid else 'random'}.{_fmt_key(text)}", str(err))


def _read_values(spec: _Spec, data: dict, default_name: str, base_dir: Path) -> SweepSpec:
    for key in data:
        if key not in _SPEC_KEYS:
            hint = _suggestion(key, _SPEC_KEYS) or "; expected one of: " + ", ".join(_SPEC_KEYS)
            spec.fail(_fmt_key(key), "unknown key" + hint)
    name, description, seed, threshold = _read_scalars(spec, data, default_name)
    if "base" not in data:
        spec.fail("base", "missing required key (a built-in scenario name, a path, or a [base] table)")
    base, base_source = _read_base(spec, data["base"], base_dir)
    controllers = _read_controllers(spec, data)
    fixed = _read_set(spec, data)
    grid = _read_grid(spec, data)
    samples, random = _read_random(spec, data, grid)
    _check_keys(spec, base, fixed, grid, random)
    result = SweepSpec(name=name, source=spec.source, base=base, base_source=base_source,
                       controllers=controllers, seed=seed, samples=samples, fixed=fixed, grid=grid,
                       random=random, success_edge_excess_m=threshold, description=description)
    if result.n_trials > MAX_TRIALS:
        spec.fail("grid" if grid else "random", f"expands to {result.n_trials} trials, more than the "
                                                f"limit of {MAX_TRIALS}")
    return result


def loads_spec(text: str, source: str = "<string>", base_dir: str | os.PathLike = ".") -> SweepSpec:
    """Read a sweep from TOML text; a ``base`` path is relative to ``base_dir``.

    Raises
    ------
    SweepSpecError
        For any problem, with one line ``"<source>: <key>: <reason>"``.
    """
    if not isinstance(text, str):
        raise TypeError(f"loads_spec() needs a str, got {type(text).__name__}")
    spec = _Spec(str(source))
    data = _parse_toml(spec, text.removeprefix("\ufeff"))
    stem = Path(str(source)).stem
    default_name = stem if _NAME.fullmatch(stem) else "sweep"
    return _read_values(spec, data, default_name, Path(base_dir))


def builtin_sweeps() -> list[str]:
    """Names of the example sweep files shipped with cmpc."""
    folder = resources.files("cmpc.scenarios") / "builtin" / "sweeps"
    return sorted(p.name[:-5] for p in folder.iterdir() if p.name.endswith(".toml"))


def load_spec(path: str | os.PathLike) -> SweepSpec:
    """Read a sweep file (TOML), or a shipped example by name (:func:`builtin_sweeps`).

    Its ``base`` path is relative to the file's folder.

    Raises
    ------
    SweepSpecError
        For a missing or unreadable file or any problem with the content.
    """
    if isinstance(path, str) and not os.path.exists(path) and path in builtin_sweeps():
        path = Path(str(resources.files("cmpc.scenarios") / "builtin" / "sweeps" / f"{path}.toml"))
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise SweepSpecError(_one_line(f"{path}: no such file")) from None
    except IsADirectoryError:
        raise SweepSpecError(_one_line(f"{path}: is a directory, not a sweep file")) from None
    except OSError as err:
        raise SweepSpecError(_one_line(f"{path}: cannot read ({err.strerror or err})")) from None
    except UnicodeDecodeError as err:
        raise SweepSpecError(_one_line(f"{path}: not UTF-8 text (byte {err.start})")) from None
    return loads_spec(text, source=str(path), base_dir=path.parent)


# --------------------------------------------------------------------------------------------
# trials


@dataclass(frozen=True)
class Trial:
    """One closed-loop run of a sweep: a scenario document and a controller.

    ``params`` maps each varied key to its value; ``doc`` is the complete scenario document.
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
        row.update({k: _cell(v) for k, v in self.params.items()})
        return row


def _cell(value: Any) -> Any:
    """A parameter value as a table cell: scalars as they are, arrays and tables as JSON."""
    if isinstance(value, (bool, int, float, str)):
        return value
    return json.dumps(value, sort_keys=True, default=str)


def _digest(obj: Any) -> str:
    text = json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str, allow_nan=True)
    return hashlib.sha256(text.encode("utf-8")).hexdigest()


def _describe(params: dict[str, Any]) -> str:
    return ", ".join(f"{k} = {_show(v, 24)}" for k, v in params.items()) or "the base scenario"


def expand(spec: SweepSpec) -> list[Trial]:
    """All trials of a sweep, in order; every point's scenario is checked first.

    Raises
    ------
    SweepSpecError
        If a point's scenario is invalid (``"<file>: point 7 (speed.ux = -1): speed.ux: must be
        > 0 ..."``), or a controller cannot run it (``cmpc`` without contingencies).
    """
    fail = _Spec(spec.source).fail
    base = copy.deepcopy(spec.base)
    for text, value in spec.fixed.items():
        _apply(base, parse_path(text), value)
    grid_keys = list(spec.grid)
    combos = list(itertools.product(*spec.grid.values()))  # [()] without a grid
    n_samples = max(spec.samples, 1)
    draws = {k: d.draw(_rng(spec.seed, k), n_samples) for k, d in spec.random.items()}
    paths = {k: parse_path(k) for k in spec.parameters}
    n = spec.n_trials
    width = max(4, len(str(n - 1)))
    trials: list[Trial] = []
    for g, combo in enumerate(combos):
        for j in range(n_samples):
            point = g * n_samples + j
            params = dict(zip(grid_keys, combo))
            params.update({k: v[j] for k, v in draws.items()})
            doc = copy.deepcopy(base)
            for k, v in params.items():
                _apply(doc, paths[k], v)
            label = f"point {point} ({_describe(params)})"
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
                digest = _digest({"controller": controller, "doc": doc})[:10]
                trials.append(Trial(f"{index:0{width}d}-{digest}", index, point, j, controller,
                                    params, doc))
    return trials


def sweep_hash(trials: Sequence[Trial]) -> str:
    """The digest of a sweep's trials (their ids hold their documents' digests)."""
    return _digest([t.trial_id for t in trials])


# --------------------------------------------------------------------------------------------
# one trial (runs in a worker process)


def flatten_metrics(metrics: dict, prefix: str = "") -> dict[str, Any]:
    """Metrics as table columns: nested tables joined with ``_`` (``solve_ms`` -> ``solve_ms_p50``)."""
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
        row = {"status": "error", "error": _one_line(f"{type(exc).__name__}: {exc}")}
    row["wall_s"] = time.perf_counter() - t0
    row["worker"] = f"{socket.gethostname()}:{os.getpid()}"
    return row


# --------------------------------------------------------------------------------------------
# where trials run


class Executor(Protocol):
    """What runs the trials: a local process pool or a Dask cluster, used the same way."""

    workers: int  # parallel trials it can run (for display)
    description: str

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        """Start ``fn(*args)``; return a future (``.result()`` gives the value or raises)."""

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any, BaseException | None]]:
        """``(future, value, None)``, or ``(future, None, error)`` if it failed, as each finishes."""

    def close(self, pending: Iterable[Any] = ()) -> None:
        """Release the workers; ``pending`` futures are cancelled."""


def _pool_context() -> multiprocessing.context.BaseContext:
    """``forkserver`` where there is one (no fork of a process with threads), else ``spawn``."""
    if "forkserver" in multiprocessing.get_all_start_methods():
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["cmpc.sweep"])  # import numpy, scipy, the solvers once
        return ctx
    return multiprocessing.get_context("spawn")


def _exit_with_driver(driver_pid: int, period: float = 1.0) -> None:
    """Pool-worker initializer: end this worker when the sweep's driver process is gone.

    A worker of a killed driver would otherwise wait for work forever (it holds both ends of
    its task queue, so it never sees the queue close).
    """
    def watch() -> None:
        while True:
            time.sleep(period)
            try:
                os.kill(driver_pid, 0)  # signal 0: only asks whether the process exists
            except ProcessLookupError:
                os._exit(1)
            except PermissionError:  # the pid now belongs to another user's process
                os._exit(1)

    threading.Thread(target=watch, name="cmpc-sweep-driver-watch", daemon=True).start()


class LocalPool:
    """Trials in processes on this machine (:class:`concurrent.futures.ProcessPoolExecutor`).

    Workers end within about a second when the driver process is killed.
    """

    def __init__(self, workers: int | None = None) -> None:
        n = (os.cpu_count() or 1) if workers is None else workers
        if isinstance(n, bool) or not isinstance(n, int) or n < 1:
            raise ValueError(f"workers must be an integer >= 1, got {workers!r}")
        self.workers = n
        self.description = f"local process pool, {n} worker{'s' if n != 1 else ''}"
        watchdog = {"initializer": _exit_with_driver, "initargs": (os.getpid(),)} if os.name == "posix" else {}
        self._pool = ProcessPoolExecutor(max_workers=n, mp_context=_pool_context(), **watchdog)

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        return self._pool.submit(fn, *args)

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any, BaseException | None]]:
        for fut in _futures_as_completed(list(futures)):
            try:
                yield fut, fut.result(), None
            except Exception as exc:  # noqa: BLE001 - e.g. BrokenProcessPool: a worker died
                yield fut, None, exc

    def close(self, pending: Iterable[Any] = ()) -> None:
        if not list(pending):
            self._pool.shutdown(wait=True)
            return
        # Stopping early (Ctrl-C): the running trials are abandoned, as a kill would; without
        # this the workers would finish them (and the queued ones) before the process can end.
        terminate = getattr(self._pool, "terminate_workers", None)  # Python >= 3.14
        if terminate is not None:
            terminate()
            return
        processes = list((getattr(self._pool, "_processes", None) or {}).values())  # no public way before
        self._pool.shutdown(wait=False, cancel_futures=True)
        for proc in processes:
            proc.terminate()


class DaskCluster:
    """Trials on a Dask distributed cluster (``distributed.Client(address)``).

    The workers need cmpc installed (the same version). One thread per worker process is the
    right set-up (``dask worker ADDRESS --nthreads 1 --nworkers N``): a trial holds the GIL.
    """

    def __init__(self, address: str, timeout: float = 30.0) -> None:
        try:
            from distributed import Client
        except ImportError as err:
            raise ImportError("a Dask scheduler needs dask[distributed] (pip install 'cmpc[sweep]')") from err
        try:
            self._client = Client(address, set_as_default=False, timeout=timeout)
        except Exception as err:  # noqa: BLE001 - OSError, TimeoutError, ValueError for a bad address, ...
            raise ConnectionError(f"cannot connect to the Dask scheduler at {address}: {err}") from None
        self.workers = max(1, sum(self._client.nthreads().values()))
        self.description = f"Dask cluster at {address}, {self.workers} worker thread{'s' if self.workers != 1 else ''}"

    def submit(self, fn: Callable, *args: Any, key: str) -> Any:
        return self._client.submit(fn, *args, key=key, pure=False)

    def as_completed(self, futures: Iterable[Any]) -> Iterator[tuple[Any, Any, BaseException | None]]:
        from distributed import as_completed

        # Results are fetched in the background as tasks finish (with_results), not one
        # round trip per result; the loop is this client's (there is no default client).
        done = as_completed(list(futures), loop=self._client.loop, with_results=True, raise_errors=False)
        for fut, value in done:
            failed = fut.status == "error"  # value: (type, exception, traceback)
            # The value is here: let the scheduler forget the task. Held to the end of the sweep,
            # a finished task whose worker dies is run again (the scheduler recomputes lost
            # results that a client still wants), taking a worker for a row already written.
            fut.release()
            if failed:
                yield fut, None, value[1]
            elif isinstance(value, BaseException):  # cancelled
                yield fut, None, value
            else:
                yield fut, value, None

    def close(self, pending: Iterable[Any] = ()) -> None:
        pending = list(pending)
        try:
            if pending:
                self._client.cancel(pending)
        finally:
            self._client.close()


# --------------------------------------------------------------------------------------------
# the output folder


def _write_atomic(path: Path, write: Callable[[Any], None], *, durable: bool = False) -> None:
    """Write a file through ``write(fileobj)`` in a temporary sibling, then rename it.

    A reader, or the next run after a killed one, sees the old file or the complete new one,
    never a part. ``durable`` also flushes it to the disk (fsync) before the rename, which only
    matters if the machine itself goes down; a part lost that way is unreadable and its trial
    runs again on ``--resume``.
    """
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


def _write_json(path: Path, data: Any, *, durable: bool = False) -> None:
    from cmpc.output import to_jsonable

    text = json.dumps(to_jsonable(data), indent=2, default=str) + "\n"
    _write_atomic(path, lambda fh: fh.write(text.encode("utf-8")), durable=durable)


def _arrow():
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

    Columns: the id columns, the parameters, the metrics of SPEC §7, the other metrics
    (sorted), ``wall_s`` and ``worker``. A missing value is null.
    """
    pa, _ = _arrow()
    rows = sorted(rows, key=lambda r: r["trial"])
    types = dict(_ID_COLUMNS + _SPEC_METRICS + _TAIL_COLUMNS)
    known = [name for name, _ in _ID_COLUMNS] + list(parameters) + [name for name, _ in _SPEC_METRICS]
    seen = set(known) | {name for name, _ in _TAIL_COLUMNS}
    extra = sorted({k for r in rows for k in r if k not in seen})
    names = known + extra + [name for name, _ in _TAIL_COLUMNS]
    return pa.table({name: _column(pa, [r.get(name) for r in rows], types.get(name)) for name in names})


def _write_part(out: Path, row: dict, parameters: Sequence[str]) -> None:
    _, pq = _arrow()
    table = rows_to_table([row], parameters)
    _write_atomic(out / PARTS_DIR / f"part-{row['trial_id']}.parquet", lambda fh: pq.write_table(table, fh))


def read_rows(out: str | os.PathLike) -> list[dict]:
    """The rows of the finished trials in an output folder (its part files), sorted by trial.

    A part that cannot be read (not written by this module) is skipped, so its trial runs
    again on ``--resume``; leftover temporary files are ignored.
    """
    _, pq = _arrow()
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


def _prepare_output(out: Path, manifest: dict, *, resume: bool, force: bool) -> None:
    """Make ``out`` ready for this sweep: new, replaced (force) or continued (resume)."""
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
    _write_json(out / MANIFEST, manifest, durable=True)


# --------------------------------------------------------------------------------------------
# summary


def _stats(values: Sequence[float]) -> dict[str, float] | None:
    if not values:
        return None
    v = np.asarray(values, dtype=float)
    return {"mean": float(v.mean()), "p50": float(np.percentile(v, 50)), "p95": float(np.percentile(v, 95)),
            "max": float(v.max())}


def _succeeded(row: dict, threshold: float) -> bool:
    return (row.get("status") == "ok" and bool(row.get("completed"))
            and row.get("max_edge_excess_m") is not None and row["max_edge_excess_m"] <= threshold)


def _grid_map(rows: Sequence[dict], spec: SweepSpec, keys: Sequence[str]) -> dict:
    """Mean ``max_edge_excess_m`` per controller over the grid values of ``keys``."""
    axes = [list(dict.fromkeys(_cell(v) for v in spec.grid[k])) for k in keys]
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
    count as failures); edge-excess statistics over the runs that did not raise.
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
            "edge_excess_m": _stats(excess),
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


# --------------------------------------------------------------------------------------------
# figures (matplotlib Figure + Agg canvas; no pyplot state)


_COLORS = {"dmpc": "#1f77b4", "cmpc": "#d62728"}


def _figure(width: float, height: float):
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(width, height), layout="constrained")
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path: Path) -> None:
    _write_atomic(path, lambda fh: fig.savefig(fh, format="png", dpi=130))


def _label(value: Any) -> str:
    return f"{value:g}" if isinstance(value, float) else str(value)


def _map_figure(summary: dict, spec: SweepSpec):
    grid = summary["grid_map"]
    keys, axes = grid["keys"], grid["values"]
    ctrls = list(spec.controllers)
    maps = [np.asarray(grid["mean_edge_excess_m"][c], dtype=float) for c in ctrls]
    finite = [m[np.isfinite(m)] for m in maps]
    vmax = max([float(f.max()) for f in finite if f.size] + [spec.success_edge_excess_m, 1e-3])
    if len(keys) == 1:
        fig = _figure(6.4, 4.0)
        ax = fig.add_subplot()
        xs = np.arange(len(axes[0]))
        for c, m in zip(ctrls, maps):
            ax.plot(xs, m, "o-", color=_COLORS.get(c), label=c.upper())
        ax.axhline(spec.success_edge_excess_m, color="grey", ls="--", lw=1, label="success threshold")
        ax.set_xticks(xs, [_label(v) for v in axes[0]])
        ax.set_xlabel(keys[0])
        ax.set_ylabel("mean max edge excess [m]")
        ax.legend()
        ax.set_title(f"{spec.name}: edge excess over {keys[0]}")
        return fig
    fig = _figure(4.2 * len(ctrls) + 1.0, 4.2)
    axs = fig.subplots(1, len(ctrls), squeeze=False)[0]
    image = None
    for ax, c, m in zip(axs, ctrls, maps):
        shown = np.ma.masked_invalid(m.T)  # rows: the second key, columns: the first
        image = ax.imshow(shown, origin="lower", aspect="auto", cmap="magma_r", vmin=0.0, vmax=vmax)
        for (j, i), v in np.ndenumerate(m.T):
            text = "n/a" if not math.isfinite(v) else f"{v:.2f}"
            dark = math.isfinite(v) and v > 0.55 * vmax
            ax.text(i, j, text, ha="center", va="center", fontsize=8, color="white" if dark else "black")
        ax.set_xticks(range(len(axes[0])), [_label(v) for v in axes[0]])
        ax.set_yticks(range(len(axes[1])), [_label(v) for v in axes[1]])
        ax.set_xlabel(keys[0])
        ax.set_ylabel(keys[1])
        ax.set_title(f"{c.upper()}: mean max edge excess [m]")
    fig.colorbar(image, ax=list(axs), label="max edge excess [m] (0 = on the road)")
    return fig


def _success_figure(summary: dict, spec: SweepSpec):
    ctrls = list(spec.controllers)
    fig = _figure(6.4, 1.2 + 0.7 * len(ctrls))
    ax = fig.add_subplot()
    parts = (("success", "#2ca02c"), ("failed (off the road or not completed)", "#ff7f0e"),
             ("error (the run raised)", "#7f7f7f"))
    for y, c in enumerate(ctrls):
        s = summary["controllers"][c]
        n = max(s["trials"], 1)
        shares = (s["success"] / n, (s["trials"] - s["success"] - s["errors"]) / n, s["errors"] / n)
        left = 0.0
        for (label, color), share in zip(parts, shares):
            ax.barh(y, share, left=left, color=color, label=label if y == 0 else None)
            if share >= 0.08:
                ax.text(left + share / 2, y, f"{100 * share:.0f}%", ha="center", va="center", color="white")
            left += share
    ax.set_yticks(range(len(ctrls)), [f"{c.upper()} ({summary['controllers'][c]['trials']})" for c in ctrls])
    ax.set_xlim(0, 1)
    ax.set_xlabel("share of trials")
    ax.set_title(f"{spec.name}: success = completed and edge excess <= {spec.success_edge_excess_m:g} m")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.35 if len(ctrls) < 3 else -0.2), ncol=3,
              fontsize=8, frameon=False)
    return fig


def _cdf_figure(rows: Sequence[dict], spec: SweepSpec):
    fig = _figure(6.4, 4.0)
    ax = fig.add_subplot()
    for c in spec.controllers:
        x = np.sort([r["max_edge_excess_m"] for r in rows
                     if r["controller"] == c and r.get("status") == "ok" and r.get("max_edge_excess_m") is not None])
        if x.size:
            ax.step(np.concatenate([[0.0], x]), np.arange(x.size + 1) / x.size, where="post",
                    color=_COLORS.get(c), label=f"{c.upper()} ({x.size} runs)")
    ax.axvline(spec.success_edge_excess_m, color="grey", ls="--", lw=1, label="success threshold")
    ax.set_xlabel("max edge excess [m]")
    ax.set_ylabel("share of runs at or below")
    ax.set_ylim(0, 1.02)
    ax.set_title(f"{spec.name}: distribution of the edge excess")
    ax.legend()
    return fig


def write_figures(out: str | os.PathLike, rows: Sequence[dict], summary: dict, spec: SweepSpec) -> dict[str, str]:
    """Write the summary figures as PNG into ``out``; returns file name -> caption."""
    out = Path(out)
    figures: dict[str, str] = {}
    if "grid_map" in summary:
        keys = summary["grid_map"]["keys"]
        _save(_map_figure(summary, spec), out / "edge_excess_map.png")
        figures["edge_excess_map.png"] = f"mean max edge excess per controller over {' x '.join(keys)}"
    _save(_success_figure(summary, spec), out / "success_rates.png")
    figures["success_rates.png"] = "share of trials that succeeded, failed, or raised, per controller"
    _save(_cdf_figure(rows, spec), out / "edge_excess_cdf.png")
    figures["edge_excess_cdf.png"] = "distribution of the max edge excess per controller"
    return figures


# --------------------------------------------------------------------------------------------
# the sweep


@dataclass(frozen=True)
class SweepOutcome:
    """What :func:`run_sweep` did. ``lost``: trials not run because their worker failed (not a
    failure of the trial: run ``--resume`` to run them); ``lost_reason``: the first such error."""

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
    _arrow()
    trials = list(expand(spec) if trials is None else trials)
    out = Path(out)
    digest = sweep_hash(trials)
    from cmpc import __version__

    manifest = {"format": _FORMAT, "cmpc_version": __version__, "sweep_hash": digest,
                "trials": len(trials), "status": "running",
                "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"), "resumed": 0, "spec": spec.as_dict()}
    _prepare_output(out, manifest, resume=resume, force=force)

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
        executor: Executor = DaskCluster(scheduler) if scheduler is not None else LocalPool(workers)
        description = executor.description
        pending: dict[Any, Trial] = {}
        try:
            for t in todo:
                fut = executor.submit(run_trial, t.doc, t.controller, key=f"cmpc-trial-{digest[:8]}-{t.trial_id}")
                pending[fut] = t
            for fut, result, failure in executor.as_completed(list(pending)):
                t = pending.pop(fut)
                if failure is not None:  # the worker, not the trial, failed: run it again on resume
                    lost.append(_one_line(f"{type(failure).__name__}: {failure}"))
                else:
                    row = {**t.columns(), **result}
                    _write_part(out, row, spec.parameters)
                    done[t.trial_id] = row
                    ran += 1
                    errors += row["status"] != "ok"
                if progress:
                    progress(len(done), errors + len(lost), len(trials))
        except BaseException:
            executor.close(pending=list(pending))
            raise
        executor.close()

    _, pq = _arrow()
    rows = list(done.values())
    table = rows_to_table(rows, spec.parameters)
    _write_atomic(out / TABLE, lambda fh: pq.write_table(table, fh))
    summary = summarize(rows, spec)
    summary["lost"] = len(lost)
    wall = time.perf_counter() - t0
    summary["wall_time_s"] = wall
    summary["executor"] = description
    written = write_figures(out, rows, summary, spec) if figures else {}
    summary["figures"] = written
    _write_json(out / SUMMARY, summary)
    manifest["status"] = "complete" if len(rows) == len(trials) else "incomplete"
    manifest["finished"] = time.strftime("%Y-%m-%dT%H:%M:%S%z")
    _write_json(out / MANIFEST, manifest, durable=True)
    return SweepOutcome(out=out, total=len(trials), skipped=skipped, ran=ran, errors=errors,
                        lost=len(lost), lost_reason=lost[0] if lost else None, summary=summary,
                        figures=written, wall_time_s=wall, executor=description)
