"""Sweep files: the TOML that says which variations of a scenario to run, read and checked.

The sweep file::

    name = "ice_patch_speed"           # optional (default: the file's stem)
    description = "..."                # optional
    base = "ice_turn"                  # a built-in scenario, or a path relative to this file;
                                       # or an inline [base] table holding a scenario document
    generator = "generalization"       # instead of base: a scenario generator of
                                       # cmpc.scenarios.generalization.GENERATORS; [grid] then
                                       # names its arguments (all required ones, any optional
                                       # ones such as angle_deg), not key paths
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

A key is a path into the scenario document (:mod:`cmpc.scenarios.loader` lists its keys;
:mod:`cmpc.campaigns.sweep.paths` reads them): names joined by ``.``, array entries as ``[i]``.
Quote it (TOML reads an unquoted ``a.b`` as nested tables; that is accepted too, and a table in
``[set]`` sets its keys one by one). A missing table on the way is created; an array entry must
exist in the base. ``[set]`` applies first, then the grid, then the random draws; within the
grid and the random draws no key may contain another.

With a ``generator`` every grid point's document is the generator's output for that point's
arguments (``[grid] vehicle = ["default", "audi_tts"]``, ...); ``[set]`` and ``[random]`` then
apply to it as key paths.

A file is read key by key with the scenario loader's document helpers
(:mod:`cmpc.scenarios.document`); every problem is a :class:`SweepSpecError` with one line
``"<file>: <key>: <reason>"``. :func:`cmpc.campaigns.sweep.trials.expand` turns a
:class:`SweepSpec` into its trials.
"""

from __future__ import annotations

import copy
import math
import os
import re
import tomllib
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from enum import Enum
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np

from cmpc.campaigns.sweep.columns import RESERVED
from cmpc.campaigns.sweep.messages import SpecDoc, SweepSpecError, show
from cmpc.campaigns.sweep.paths import apply_path, format_path, parse_path
from cmpc.config.sim import CONTROLLER_KINDS
from cmpc.scenarios import ScenarioError, builtin_names, from_dict
from cmpc.scenarios.generalization import GENERATORS
from cmpc.scenarios.document import (
    FileProblem,
    did_you_mean,
    format_key,
    one_line,
    parse_toml,
    read_text,
    type_name,
)

__all__ = [
    "DistKind",
    "Distribution",
    "SweepSpec",
    "loads_spec",
    "load_spec",
    "builtin_sweeps",
    "random_stream",
    "DEFAULT_SUCCESS_EDGE_EXCESS_M",
    "MAX_TRIALS",
]

DEFAULT_SUCCESS_EDGE_EXCESS_M = 0.3  # [m] the ice outcome threshold of `cmpc reproduce` (paper Section IV)
MAX_TRIALS = 1_000_000  # trials one sweep file may expand to

_TOP_KEYS = ("name", "description", "base", "generator", "controllers", "seed", "success_edge_excess_m",
              "set", "grid", "random")
_NAME = re.compile(r"[A-Za-z0-9_-]+")



class DistKind(Enum):
    """The distributions of ``[random]``."""

    UNIFORM = "uniform"  # [low, high): floats
    NORMAL = "normal"  # [mean, standard deviation]: floats
    CHOICE = "choice"  # [v0, v1, ...]: one of the values, each equally likely
    INTEGERS = "integers"  # [low, high]: integers, both ends included


_DIST_NAMES = tuple(k.value for k in DistKind)


@dataclass(frozen=True)
class Distribution:
    """One ``[random]`` entry: what to draw for a key.

    Parameters
    ----------
    kind : DistKind
        The distribution.
    args : tuple
        Its arguments as the file gives them (see :class:`DistKind`).

    Raises
    ------
    ValueError
        If the arguments do not fit the kind (``uniform needs low < high, ...``).
    """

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
            raise ValueError(f"{kind.value} needs two finite numbers, got {show(list(args))}")
        lo, hi = args
        if kind is DistKind.UNIFORM and not lo < hi:
            raise ValueError(f"uniform needs low < high, got [{show(lo)}, {show(hi)}]")
        if kind is DistKind.NORMAL and not hi >= 0:
            raise ValueError(f"normal needs a standard deviation >= 0, got {show(hi)}")
        if kind is DistKind.INTEGERS:
            if not all(isinstance(a, int) for a in args):
                raise ValueError(f"integers needs two integers, got {show(list(args))}")
            if not lo <= hi:
                raise ValueError(f"integers needs low <= high, got [{lo}, {hi}]")

    def draw(self, rng: np.random.Generator, n: int) -> list:
        """``n`` values as plain Python objects (float, int, or the chosen values themselves).

        Parameters
        ----------
        rng : numpy.random.Generator
            The key's stream (:func:`random_stream`).
        n : int
            How many values.
        """
        if self.kind is DistKind.UNIFORM:
            return [float(v) for v in rng.uniform(self.args[0], self.args[1], size=n)]
        if self.kind is DistKind.NORMAL:
            return [float(v) for v in rng.normal(self.args[0], self.args[1], size=n)]
        if self.kind is DistKind.INTEGERS:
            return [int(v) for v in rng.integers(self.args[0], self.args[1], size=n, endpoint=True)]
        return [copy.deepcopy(self.args[int(i)]) for i in rng.integers(0, len(self.args), size=n)]

    def as_dict(self) -> dict:
        """The entry as the sweep file writes it: ``{"uniform": [low, high]}``."""
        return {self.kind.value: list(self.args)}


def _is_distribution(value: object) -> bool:
    return isinstance(value, dict) and any(k in _DIST_NAMES for k in value)


def random_stream(seed: int, key: str) -> np.random.Generator:
    """The random stream of one ``[random]`` key (independent of the other keys).

    ``numpy.random.default_rng([seed, crc32(key)])``: adding or removing a key leaves the
    other keys' draws unchanged.

    Parameters
    ----------
    seed : int
        The sweep file's ``seed``.
    key : str
        The key path text.
    """
    return np.random.default_rng([seed, zlib.crc32(key.encode("utf-8"))])


def _flatten(spec: SpecDoc, key: str, table: dict, prefix: str,
             is_leaf: Callable[[Any], bool]) -> Iterator[tuple[str, tuple[str | int, ...], Any]]:
    """``(key path text, key path, value)`` of a table of key paths; sub-tables are prefixes."""
    for name, value in table.items():
        text = f"{prefix}.{name}" if prefix else name
        shown = f"{key}.{format_key(text)}"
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
    generator: str = ""

    @property
    def parameters(self) -> tuple[str, ...]:
        """The varied keys: the grid's, then the random ones (the parameter columns)."""
        return tuple(self.grid) + tuple(self.random)

    @property
    def n_points(self) -> int:
        """Parameter points: grid combinations times random samples."""
        return math.prod(len(v) for v in self.grid.values()) * max(self.samples, 1)

    @property
    def n_trials(self) -> int:
        """Trials: every point with every controller."""
        return self.n_points * len(self.controllers)

    def as_dict(self) -> dict:
        """A plain description (for ``sweep.json``)."""
        return {
            "name": self.name,
            "description": self.description,
            "source": self.source,
            "base": self.base_source,
            "generator": self.generator,
            "controllers": list(self.controllers),
            "seed": self.seed,
            "samples": self.samples,
            "set": dict(self.fixed),
            "grid": {k: list(v) for k, v in self.grid.items()},
            "random": {k: d.as_dict() for k, d in self.random.items()},
            "success_edge_excess_m": self.success_edge_excess_m,
        }


def _read_toml_file(spec: SpecDoc, key: str, path: Path) -> dict:
    try:
        text = read_text(path, "scenario file")
    except FileProblem as err:
        spec.fail(key, str(err))
    try:
        return tomllib.loads(text.removeprefix("\ufeff"))
    except (tomllib.TOMLDecodeError, RecursionError, ValueError) as err:
        spec.fail(key, f"{path}: invalid TOML ({err})")


def _read_base(spec: SpecDoc, value: object, base_dir: Path) -> tuple[dict, str]:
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
            spec.fail("base", f"no built-in scenario or file {show(value)}"
                              f"{did_you_mean(value, names)} (built-ins: {', '.join(names)})")
        else:
            path = base_dir / value
            doc, source = _read_toml_file(spec, "base", path), str(path)
    else:
        spec.fail("base", "must be a built-in scenario name, a path or a scenario table, "
                          f"got {show(value)} ({type_name(value)})")
    try:
        from_dict(doc, source=source)
    except ScenarioError as err:
        if isinstance(value, dict):  # the message names the sweep file and base already
            raise SweepSpecError(str(err)) from None
        spec.fail("base", str(err))
    return doc, source


def _read_controllers(spec: SpecDoc, data: dict) -> tuple[str, ...]:
    controllers = data.get("controllers", list(CONTROLLER_KINDS))
    if not isinstance(controllers, list) or not controllers:
        spec.fail("controllers", f"must be a non-empty array of {', '.join(CONTROLLER_KINDS)}, "
                                 f"got {show(controllers)}")
    for i, c in enumerate(controllers):
        if c not in CONTROLLER_KINDS:
            hint = did_you_mean(c, CONTROLLER_KINDS) if isinstance(c, str) else ""
            spec.fail(f"controllers[{i}]", f"must be one of {', '.join(CONTROLLER_KINDS)}, got {show(c)}{hint}")
    if len(set(controllers)) != len(controllers):
        spec.fail("controllers", f"lists a controller twice: {show(controllers)}")
    return tuple(controllers)


def _read_scalars(spec: SpecDoc, data: dict, default_name: str) -> tuple[str, str, int, float]:
    """``name``, ``description``, ``seed`` and ``success_edge_excess_m``."""
    name = data.get("name", default_name)
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        spec.fail("name", f"must be a name of letters, digits, '_' and '-', got {show(name)}")
    description = data.get("description", "")
    if not isinstance(description, str):
        spec.fail("description", f"must be a string, got {show(description)} ({type_name(description)})")
    seed = data.get("seed", 0)
    if isinstance(seed, bool) or not isinstance(seed, int) or seed < 0:
        spec.fail("seed", f"must be an integer >= 0, got {show(seed)}")
    threshold = data.get("success_edge_excess_m", DEFAULT_SUCCESS_EDGE_EXCESS_M)
    if isinstance(threshold, bool) or not isinstance(threshold, (int, float)) or not (
            math.isfinite(threshold) and threshold >= 0):
        spec.fail("success_edge_excess_m", f"must be a number >= 0 [m], got {show(threshold)}")
    return name, description, seed, float(threshold)


def _read_set(spec: SpecDoc, data: dict) -> dict[str, Any]:
    fixed: dict[str, Any] = {}
    for text, _, value in _flatten(spec, "set", spec.table("set", data.get("set", {})), "", lambda v: False):
        if text in fixed:
            spec.fail(f"set.{format_key(text)}", "is given twice")
        fixed[text] = value
    return fixed


def _read_grid(spec: SpecDoc, data: dict) -> dict[str, tuple]:
    grid: dict[str, tuple] = {}
    for text, _, value in _flatten(spec, "grid", spec.table("grid", data.get("grid", {})), "", lambda v: False):
        key = f"grid.{format_key(text)}"
        if not isinstance(value, list) or not value:
            spec.fail(key, f"must be a non-empty array of values, got {show(value)} ({type_name(value)})")
        if text in grid:
            spec.fail(key, "is given twice")
        grid[text] = tuple(value)
    return grid


def _read_random(spec: SpecDoc, data: dict, grid: dict[str, tuple]) -> tuple[int, dict[str, Distribution]]:
    """``samples`` (0 without ``[random]``) and the distribution of each key."""
    table = spec.table("random", data.get("random", {}))
    if not table:
        return 0, {}
    samples = table.get("samples")
    if isinstance(samples, bool) or not isinstance(samples, int) or not 1 <= samples <= MAX_TRIALS:
        what = "missing required key" if samples is None else f"got {show(samples)}"
        spec.fail("random.samples", f"must be an integer in 1..{MAX_TRIALS} (draws per grid point), {what}")
    entries = {k: v for k, v in table.items() if k != "samples"}
    forms = " | ".join("{" + n + " = [...]}" for n in _DIST_NAMES)
    random: dict[str, Distribution] = {}
    for text, _, value in _flatten(spec, "random", entries, "", _is_distribution):
        key = f"random.{format_key(text)}"
        if not _is_distribution(value):
            spec.fail(key, f"must be a distribution table ({forms}), got {show(value)} ({type_name(value)})")
        if len(value) != 1:
            extra = [k for k in value if k not in _DIST_NAMES] or list(value)[1:]
            spec.fail(f"{key}.{format_key(extra[0])}",
                      "a distribution table has exactly one key, one of: " + ", ".join(_DIST_NAMES))
        kind, args = next(iter(value.items()))
        if not isinstance(args, list):
            spec.fail(f"{key}.{kind}", f"must be an array, got {show(args)} ({type_name(args)})")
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


def _check_keys(spec: SpecDoc, base: dict, fixed: dict[str, Any], grid: dict, random: dict) -> None:
    """Varied keys are distinct from each other and from [set]; every key reaches the base."""
    fixed_paths = {text: parse_path(text) for text in fixed}
    varied = {text: parse_path(text) for text in (*grid, *random)}
    for text, path in varied.items():
        where = f"{'grid' if text in grid else 'random'}.{format_key(text)}"
        if text in fixed:
            spec.fail(where, "is also in [set]: a key is either fixed or varied")
        if text in RESERVED:
            spec.fail(where, f"has the name of a result column ({text}); vary the keys inside it")
        for other_text, other in varied.items():
            if other != path and other[: len(path)] == path:
                spec.fail(where, f"contains the varied key {show(other_text)}; vary one or the other")
        for fixed_text, other in fixed_paths.items():
            if other != path and other[: len(path)] == path:
                spec.fail(where, f"contains the key {show(fixed_text)} of [set], which it would replace")
    doc = copy.deepcopy(base)
    for text, value in fixed.items():
        try:
            apply_path(doc, fixed_paths[text], value)
        except ValueError as err:
            spec.fail(f"set.{format_key(text)}", str(err))
    for text, path in varied.items():
        try:
            apply_path(copy.deepcopy(doc), path, None)
        except ValueError as err:
            spec.fail(f"{'grid' if text in grid else 'random'}.{format_key(text)}", str(err))


def _generated_base(spec: SpecDoc, generator: object, grid: dict[str, tuple]) -> tuple[dict, str]:
    """A generator sweep's first document (the base that [set] and [random] are checked on).

    The grid must name every required argument of the generator, may name its optional ones
    and nothing else; each point's own document is built (and checked) when the sweep is
    expanded.
    """
    if not isinstance(generator, str) or generator not in GENERATORS:
        hint = did_you_mean(generator, list(GENERATORS)) if isinstance(generator, str) else ""
        spec.fail("generator", f"must be one of {', '.join(GENERATORS)}, got {show(generator)}{hint}")
    build, args, optional = GENERATORS[generator]
    for key in grid:
        if key not in args and key not in optional:
            spec.fail(f"grid.{format_key(key)}", f"is not an argument of the generator {generator} "
                                                 f"(its arguments: {', '.join(args + optional)})")
    missing = [a for a in args if a not in grid]
    if missing:
        spec.fail("grid", f"the generator {generator} needs a value list for each argument; "
                          f"missing: {', '.join(missing)}")
    first = {k: v[0] for k, v in grid.items()}
    try:
        doc = build(**first)
    except (TypeError, ValueError) as err:
        spec.fail("grid", f"the generator {generator} rejects its first point ({show(first)}): {err}")
    return doc, f"generator {generator}"


def _read_values(spec: SpecDoc, data: dict, default_name: str, base_dir: Path) -> SweepSpec:
    for key in data:
        if key not in _TOP_KEYS:
            hint = did_you_mean(key, _TOP_KEYS) or "; expected one of: " + ", ".join(_TOP_KEYS)
            spec.fail(format_key(key), "unknown key" + hint)
    name, description, seed, threshold = _read_scalars(spec, data, default_name)
    generator = data.get("generator", "")
    if "generator" in data and "base" in data:
        spec.fail("generator", "give a base or a generator, not both")
    if "base" not in data and "generator" not in data:
        spec.fail("base", "missing required key (a built-in scenario name, a path, or a [base] "
                          "table; or a generator)")
    controllers = _read_controllers(spec, data)
    fixed = _read_set(spec, data)
    grid = _read_grid(spec, data)
    samples, random = _read_random(spec, data, grid)
    if generator or "generator" in data:
        base, base_source = _generated_base(spec, generator, grid)
        _check_keys(spec, base, fixed, {}, random)
    else:
        base, base_source = _read_base(spec, data["base"], base_dir)
        _check_keys(spec, base, fixed, grid, random)
    result = SweepSpec(name=name, source=spec.source, base=base, base_source=base_source,
                       controllers=controllers, seed=seed, samples=samples, fixed=fixed, grid=grid,
                       random=random, success_edge_excess_m=threshold, description=description,
                       generator=generator)
    if result.n_trials > MAX_TRIALS:
        spec.fail("grid" if grid else "random", f"expands to {result.n_trials} trials, more than the "
                                                f"limit of {MAX_TRIALS}")
    return result


def loads_spec(text: str, source: str = "<string>", base_dir: str | os.PathLike = ".") -> SweepSpec:
    """Read a sweep from TOML text; a ``base`` path is relative to ``base_dir``.

    Parameters
    ----------
    text : str
        The sweep file's text.
    source : str
        What to call it in messages (its path); its stem is the default ``name``.
    base_dir : path-like
        The folder a ``base`` path is relative to.

    Raises
    ------
    SweepSpecError
        For any problem, with one line ``"<source>: <key>: <reason>"``.
    """
    if not isinstance(text, str):
        raise TypeError(f"loads_spec() needs a str, got {type(text).__name__}")
    spec = SpecDoc(str(source))
    data = parse_toml(spec, text.removeprefix("\ufeff"))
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

    Parameters
    ----------
    path : str or path-like
        A sweep file, or the name of a shipped example.

    Raises
    ------
    SweepSpecError
        For a missing or unreadable file or any problem with the content.
    """
    if isinstance(path, str) and not os.path.exists(path) and path in builtin_sweeps():
        path = Path(str(resources.files("cmpc.scenarios") / "builtin" / "sweeps" / f"{path}.toml"))
    path = Path(path)
    try:
        text = read_text(path, "sweep file")
    except FileProblem as err:
        raise SweepSpecError(one_line(str(err))) from None
    return loads_spec(text, source=str(path), base_dir=path.parent)
