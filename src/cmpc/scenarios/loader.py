"""Scenario files: read, validate and write the TOML form of :class:`cmpc.scenario.Scenario`.

Data flow: TOML text -> :func:`tomllib.loads` -> plain dicts (or a dict given to
:func:`from_dict`) -> checked here, key by key -> the core's frozen dataclasses
(:mod:`cmpc.road`, :mod:`cmpc.controller`, ...) -> ``Scenario``.
The core knows nothing of files; this module knows nothing of simulation.

Every problem raises :class:`ScenarioError` with one line ``"<file>: <key path>: <reason>"``,
e.g. ``"my.toml: surface.patches[0].mu: must be in (0, 2], got -0.3"``. Unknown keys are errors
at every level (with a suggestion when one is close). A ``ValueError`` from a core dataclass is
caught where it is constructed and re-raised with the file and the key path.

Schema (SPEC §7 plus optional extras; ``[...]`` tables, ``[[...]]`` arrays of tables)::

    name = "ice_turn"                   # required, non-empty string
    description = "..."                 # optional free text
    [road]                              # required
    segments = [{straight = 50.0},      # required, at least one:
                {arc_radius = 16.5, angle_deg = 90.0},  # signed radius (< 0: right), angle > 0
                {clothoid = 20.0, kappa_start = 0.0, kappa_end = 0.05}]
    left_edge = 3.0                     # required [m]
    right_edge = -3.0                   # required [m], < left_edge
    x0, y0, heading0 | heading0_deg     # optional start pose [m], [rad] | [deg]
    [[road.edge_overrides]]             # s_start, s_end (may be +-inf), left and/or right
    [surface]  mu                       # required, (0, 2]
    [[surface.patches]]                 # mu, s_start, s_end; e_min, e_max optional
    [speed]    ux                       # required [m/s], > 0
    [controller]                        # nominal_mu, contingency_mu (required);
                                        # contingency_names, backend, scalar ControllerConfig fields
    [controller.weights]                # any field of cmpc.qp.Weights
    [controller.horizon]                # n_short, dt_short, n_long, dt_long, long_hold
    [controller.backend_settings]       # any field of cmpc.solvers.BackendSettings
    [[controller.contingency_edges]]    # index (0-based), s_start, s_end, left and/or right
    [vehicle]                           # VehicleParams fields; delta_max_deg, delta_rate_max_deg_s
    [plant]                             # PlantOptions fields
    [simulation]                        # SimConfig fields

Angles: a key named after a field is in SI units (rad); the same key with ``_deg`` is in degrees
(give one form, not both). Sizes are bounded (``MAX_PATH_LENGTH``, ``MAX_PATH_TURN``,
``MIN_SEGMENT_LENGTH``, ``MAX_START_OFFSET``, ``MAX_STAGES``) so that no file can make the
loader allocate without limit.
"""

from __future__ import annotations

import dataclasses
import datetime
import difflib
import inspect
import math
import os
import pathlib
import re
import tomllib
from collections.abc import Callable, Iterable, Sequence
from enum import Enum
from importlib import resources
from typing import Any, NoReturn, TypeVar

from cmpc.controller import Contingency, ControllerConfig
from cmpc.faults import FaultConfig
from cmpc.model import Hold, Horizon
from cmpc.qp import Weights
from cmpc.road import (
    Arc,
    Clothoid,
    EdgeOverride,
    FrictionPatch,
    Path,
    Road,
    RoadEdges,
    Segment,
    Straight,
    SurfaceMap,
)
from cmpc.scenario import Scenario, SimConfig
from cmpc.solvers import DEFAULT_BACKEND, BackendSettings, available_backends
from cmpc.speed import ConstantSpeed
from cmpc.vehicle import PlantOptions, VehicleParams

__all__ = [
    "ScenarioError",
    "load",
    "loads",
    "from_dict",
    "dumps",
    "builtin_names",
    "builtin_path",
    "MAX_PATH_LENGTH",
    "MAX_PATH_TURN",
    "MIN_SEGMENT_LENGTH",
    "MAX_START_OFFSET",
    "MAX_STAGES",
]

MAX_PATH_LENGTH = 1e5  # [m] total centerline length (the path keeps a ~1 m seed grid)
MAX_PATH_TURN = 200.0 * math.pi  # [rad] total turning, 100 full turns (seed grid: 0.1 rad)
MIN_SEGMENT_LENGTH = 1e-3  # [m]
MAX_START_OFFSET = 1e7  # [m] |x0|, |y0| of the path start (beyond it positions lose their metres)
MAX_STAGES = 10_000  # horizon stages n_short + n_long

_T = TypeVar("_T")
_MISSING = object()
_BUILTIN_PACKAGE = "cmpc.scenarios"
_BUILTIN_DIR = "builtin"
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
_LINE_BREAKS = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")
_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_TOML_AT_END = re.compile(r"\s*\(at end of document\)\s*$")
_OWNER_FIELD = re.compile(r"^[A-Z][A-Za-z]*\.[a-z_][a-z0-9_]* ")


class ScenarioError(ValueError):
    """A problem with a scenario file: one line, ``"<file>: <key path>: <reason>"``."""


# --------------------------------------------------------------------------------------------
# messages


def _one_line(text: str) -> str:
    """Escape control characters and line breaks, so a message is exactly one line."""
    return _LINE_BREAKS.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def _fmt_key(key: str) -> str:
    return key if _BARE_KEY.fullmatch(key) else _toml_string(key)


def _join(path: str, key: str | int) -> str:
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{_fmt_key(key)}" if path else _fmt_key(key)


def _type_name(value: object) -> str:
    if isinstance(value, bool):
        return "boolean"
    if isinstance(value, int):
        return "integer"
    if isinstance(value, float):
        return "float"
    if isinstance(value, str):
        return "string"
    if isinstance(value, list):
        return "array"
    if isinstance(value, dict):
        return "table"
    if isinstance(value, datetime.datetime):
        return "date-time"
    if isinstance(value, datetime.date):
        return "date"
    if isinstance(value, datetime.time):
        return "time"
    return type(value).__name__


def _show(value: object, limit: int = 60, depth: int = 0) -> str:
    """A short TOML-like rendering of a value for messages (at most ``limit`` characters)."""
    if isinstance(value, (list, dict)):
        opening, closing = ("[", "]") if isinstance(value, list) else ("{", "}")
        if depth >= 2:
            return opening + "..." + closing
        if isinstance(value, list):
            items = [_show(v, limit, depth + 1) for v in value[:4]]
        else:
            items = [f"{_fmt_key(k)} = {_show(v, limit, depth + 1)}" for k, v in list(value.items())[:4]]
        if len(value) > 4:
            items.append("...")
        text = opening + ", ".join(items) + closing
    elif isinstance(value, (bool, int, float, str)):
        text = _toml_scalar(value)
    elif isinstance(value, (datetime.date, datetime.time)):
        text = value.isoformat()
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def _got(value: object) -> str:
    return f"got {_show(value)} ({_type_name(value)})"


def _quote(text: str) -> str:
    """``'text'`` for messages (a TOML basic string if it holds quotes or control characters)."""
    if "'" in text or _LINE_BREAKS.search(text):
        return _toml_string(text)
    return f"'{text}'"


def _suggest(word: str, choices: Iterable[str]) -> str | None:
    """The closest of ``choices`` to ``word`` (difflib), if any is close."""
    choices = list(choices)
    match = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    if match:
        return match[0]
    lowered = {c.lower(): c for c in choices}
    low = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[low[0]] if low else None


def _did_you_mean(word: str, choices: Iterable[str], fmt: str = "; did you mean {}?") -> str:
    match = _suggest(word, choices)
    return fmt.format(_quote(match)) if match is not None else ""


def _unknown_key(key: str, allowed: Sequence[str]) -> str:
    hint = _did_you_mean(key, allowed)
    if hint:
        return "unknown key" + hint
    if not allowed:
        return "unknown key; this table takes no keys"
    return "unknown key; expected one of: " + ", ".join(sorted(allowed))


def _reason(err: Exception, owner: str | None = None) -> str:
    """The message of a core ValueError, without its ``Owner.field`` prefix when redundant."""
    msg = str(err) or type(err).__name__
    if owner is not None and msg.startswith(owner + "."):
        msg = _OWNER_FIELD.sub("", msg, count=1)
    return msg


class _Doc:
    """The file being read: its name for messages."""

    error: type[ValueError] = ScenarioError  # what ``fail`` raises (sweep files: their own)

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, reason: str) -> NoReturn:
        where = f"{path}: " if path else ""
        raise self.error(_one_line(f"{self.source}: {where}{reason}")) from None

    def make(self, path: str, factory: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
        """Call a core constructor; its ValueError becomes a ScenarioError at ``path``."""
        try:
            return factory(*args, **kwargs)
        except ValueError as err:
            self.fail(path, _reason(err))


# --------------------------------------------------------------------------------------------
# typed access to the parsed document


def _number(doc: _Doc, path: str, value: object, *, allow_inf: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        doc.fail(path, f"must be a number, {_got(value)}")
    try:
        x = float(value)
    except OverflowError:
        doc.fail(path, f"is too large, got {_show(value)}")
    if math.isnan(x):
        doc.fail(path, "must be a number, got nan")
    if math.isinf(x) and not allow_inf:
        doc.fail(path, f"must be finite, got {_show(x)}")
    return x


def _integer(doc: _Doc, path: str, value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int):
        doc.fail(path, f"must be an integer, {_got(value)}")
    return value


def _boolean(doc: _Doc, path: str, value: object) -> bool:
    if not isinstance(value, bool):
        doc.fail(path, f"must be true or false, {_got(value)}")
    return value


def _string(doc: _Doc, path: str, value: object) -> str:
    if not isinstance(value, str):
        doc.fail(path, f"must be a string, {_got(value)}")
    return value


def _choice(doc: _Doc, path: str, value: object, choices: Sequence[str]) -> str:
    text = _string(doc, path, value)
    if text not in choices:
        options = ", ".join(_quote(c) for c in choices)
        doc.fail(path, f"must be one of {options}, got {_show(text)}{_did_you_mean(text, choices)}")
    return text


def _mu(doc: _Doc, path: str, value: object) -> float:
    mu = _number(doc, path, value)
    if not 0.0 < mu <= 2.0:
        doc.fail(path, f"must be in (0, 2], got {_show(mu)}")
    return mu


class _Table:
    """A TOML table with its key path; rejects unknown keys on construction."""

    def __init__(self, doc: _Doc, path: str, value: object, allowed: Iterable[str]) -> None:
        if not isinstance(value, dict):
            doc.fail(path, f"must be a table, {_got(value)}")
        self.doc, self.path, self.data = doc, path, value
        self.allowed = tuple(allowed)
        for key in value:
            if key not in self.allowed:
                doc.fail(self.at(key), _unknown_key(key, self.allowed))

    def at(self, key: str | int) -> str:
        return _join(self.path, key)

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, required: bool = False) -> Any:
        if key in self.data:
            return self.data[key]
        if required:
            self.doc.fail(self.at(key), "missing required key")
        return _MISSING

    def number(self, key: str, *, required: bool = False, allow_inf: bool = False,
               default: float | None = None) -> float | None:
        v = self.raw(key, required)
        return default if v is _MISSING else _number(self.doc, self.at(key), v, allow_inf=allow_inf)

    def integer(self, key: str, *, required: bool = False) -> int | None:
        v = self.raw(key, required)
        return None if v is _MISSING else _integer(self.doc, self.at(key), v)

    def string(self, key: str, *, required: bool = False) -> str | None:
        v = self.raw(key, required)
        return None if v is _MISSING else _string(self.doc, self.at(key), v)

    def array(self, key: str, *, required: bool = False) -> list | None:
        v = self.raw(key, required)
        if v is _MISSING:
            return None
        if not isinstance(v, list):
            self.doc.fail(self.at(key), f"must be an array, {_got(v)}")
        return v

    def table(self, key: str, allowed: Iterable[str], *, required: bool = False) -> _Table | None:
        v = self.raw(key, False)
        if v is _MISSING:
            if required:
                self.doc.fail(self.at(key), "missing required table")
            return None
        return _Table(self.doc, self.at(key), v, allowed)

    def tables(self, key: str, allowed: Iterable[str]) -> list[_Table]:
        """An optional array of tables (``[[key]]``)."""
        v = self.raw(key, False)
        if v is _MISSING:
            return []
        if not isinstance(v, list):
            hint = f" (write [[{self.at(key)}]])" if isinstance(v, dict) else ""
            self.doc.fail(self.at(key), f"must be an array of tables{hint}, {_got(v)}")
        allowed = tuple(allowed)
        return [_Table(self.doc, _join(self.at(key), i), item, allowed) for i, item in enumerate(v)]


# --------------------------------------------------------------------------------------------
# dataclass sections: keys, kinds and defaults come from the dataclass itself


@dataclasses.dataclass(frozen=True)
class _Field:
    key: str  # key in the file
    field: str  # dataclass field it sets
    kind: str | type[Enum]  # "number", "integer", "boolean", "string" or an Enum class
    scale: float = 1.0  # file value * scale = field value (degrees -> rad)


def _kind_of(default: object) -> str | type[Enum] | None:
    if isinstance(default, bool):
        return "boolean"
    if isinstance(default, int):
        return "integer"
    if default is None or isinstance(default, float):
        return "number"
    if isinstance(default, Enum):
        return type(default)
    if isinstance(default, str):
        return "string"
    return None


def _fields_of(
    cls: type, exclude: Iterable[str] = (), degrees: dict[str, str] | None = None
) -> list[_Field]:
    """The file keys of a dataclass: one per scalar field, plus ``degrees`` aliases."""
    exclude = set(exclude)
    out = []
    for f in dataclasses.fields(cls):
        if f.name in exclude or not f.init:
            continue
        if f.default is not dataclasses.MISSING:
            default = f.default
        elif f.default_factory is not dataclasses.MISSING:
            default = f.default_factory()
        else:
            continue
        kind = _kind_of(default)
        if kind is None:
            continue
        out.append(_Field(f.name, f.name, kind))
        if degrees and f.name in degrees:
            out.append(_Field(degrees[f.name], f.name, "number", math.pi / 180.0))
    return out


def _read_fields(table: _Table, fields: Sequence[_Field]) -> tuple[dict[str, Any], dict[str, str]]:
    """Values of the given fields present in ``table``, and the file key of each field."""
    doc = table.doc
    values: dict[str, Any] = {}
    key_of: dict[str, str] = {}
    for f in fields:
        if f.key not in table:
            continue
        path = table.at(f.key)
        if f.field in values:
            doc.fail(path, f"give {key_of[f.field]} or {f.key}, not both")
        raw = table.data[f.key]
        if f.kind == "number":
            value: Any = _number(doc, path, raw) * f.scale
        elif f.kind == "integer":
            value = _integer(doc, path, raw)
        elif f.kind == "boolean":
            value = _boolean(doc, path, raw)
        elif f.kind == "string":
            value = _string(doc, path, raw)
        else:  # an Enum class
            value = f.kind(_choice(doc, path, raw, [m.value for m in f.kind]))
        values[f.field] = value
        key_of[f.field] = f.key
    return values, key_of


def _dataclass_section(
    doc: _Doc,
    parent: _Table,
    key: str,
    cls: type[_T],
    fields: Sequence[_Field],
) -> _T:
    """Read the optional table ``parent.key`` into ``cls`` (defaults for what is missing)."""
    table = parent.table(key, [f.key for f in fields])
    if table is None:
        return cls()
    values, key_of = _read_fields(table, fields)
    _check_fields(doc, table.path, cls, values, key_of)
    return doc.make(table.path, cls, **values)


def _check_fields(
    doc: _Doc, path: str, cls: type, values: dict[str, Any], key_of: dict[str, str]
) -> None:
    """Validate each field on its own, so that a core error names the key it comes from."""
    for name, value in values.items():
        try:
            cls(**{name: value})
        except ValueError as err:
            reason = _reason(err, cls.__name__)
            if key_of[name] != name:
                reason += f" ({key_of[name]} = {_show(value * 180.0 / math.pi)})"
            doc.fail(_join(path, key_of[name]), reason)


# --------------------------------------------------------------------------------------------
# road


_SEGMENT_KINDS = {
    "straight": ("straight", ("straight",)),
    "arc_radius": ("arc", ("arc_radius", "angle", "angle_deg")),
    "clothoid": ("clothoid", ("clothoid", "kappa_start", "kappa_end")),
}
_SEGMENT_KEYS = tuple(dict.fromkeys(k for _, keys in _SEGMENT_KINDS.values() for k in keys))
_OVERRIDE_KEYS = ("s_start", "s_end", "left", "right")
_PATCH_KEYS = ("mu", "s_start", "s_end", "e_min", "e_max")
_ROAD_KEYS = ("segments", "left_edge", "right_edge", "edge_overrides", "x0", "y0", "heading0",
              "heading0_deg")


def _segment_length(doc: _Doc, path: str, length: float) -> float:
    if length <= 0.0:
        doc.fail(path, f"must be > 0 [m], got {_show(length)}")
    if length < MIN_SEGMENT_LENGTH:
        doc.fail(path, f"must be at least {MIN_SEGMENT_LENGTH} m, got {_show(length)}")
    return length


def _read_segment(doc: _Doc, path: str, value: object) -> tuple[Segment, float]:
    """One segment and its turning measure [rad] (what the path's seed grid scales with)."""
    t = _Table(doc, path, value, _SEGMENT_KEYS)
    kinds = [k for k in _SEGMENT_KINDS if k in t]
    if not kinds:
        doc.fail(path, "a segment needs one of the keys 'straight', 'arc_radius', 'clothoid'")
    if len(kinds) > 1:
        doc.fail(path, f"a segment is exactly one of straight, arc or clothoid; got both "
                       f"{kinds[0]!r} and {kinds[1]!r}")
    kind = kinds[0]
    label, keys = _SEGMENT_KINDS[kind]
    for key in t.data:
        if key not in keys:
            doc.fail(t.at(key), f"not a key of a {label} segment (its keys: {', '.join(keys)})")

    if kind == "straight":
        length = _segment_length(doc, t.at("straight"), t.number("straight", required=True))
        return doc.make(path, Straight, length), 0.0

    if kind == "arc_radius":
        radius = t.number("arc_radius", required=True)
        if radius == 0.0:
            doc.fail(t.at("arc_radius"), "must be nonzero (> 0 turns left, < 0 turns right), got 0.0")
        if "angle" in t and "angle_deg" in t:
            doc.fail(t.at("angle_deg"), "give angle [rad] or angle_deg, not both")
        if "angle" not in t and "angle_deg" not in t:
            doc.fail(t.at("angle_deg"), "missing required key (or give 'angle' in rad)")
        key = "angle_deg" if "angle_deg" in t else "angle"
        angle = t.number(key, required=True)
        if angle <= 0.0:
            doc.fail(t.at(key), f"must be > 0 (the turned angle; a negative arc_radius turns right), "
                                f"got {_show(angle)}")
        if key == "angle_deg":
            angle = math.radians(angle)
        length = abs(radius) * angle
        if not length >= MIN_SEGMENT_LENGTH:
            doc.fail(path, f"arc length |arc_radius| * angle = {_show(length)} m must be at least "
                           f"{MIN_SEGMENT_LENGTH} m")
        if length > MAX_PATH_LENGTH:
            doc.fail(path, f"arc length {_show(length)} m exceeds the path length limit "
                           f"{MAX_PATH_LENGTH:g} m")
        return doc.make(path, Arc, radius, angle), angle

    length = _segment_length(doc, t.at("clothoid"), t.number("clothoid", required=True))
    k0 = t.number("kappa_start", required=True)
    k1 = t.number("kappa_end", required=True)
    return doc.make(path, Clothoid, length, k0, k1), max(abs(k0), abs(k1)) * length


def _read_override(doc: _Doc, t: _Table) -> EdgeOverride:
    s_start = t.number("s_start", required=True, allow_inf=True)
    s_end = t.number("s_end", required=True, allow_inf=True)
    if not s_end > s_start:
        doc.fail(t.at("s_end"), f"must be > s_start ({_show(s_start)}), got {_show(s_end)}")
    left = t.number("left")
    right = t.number("right")
    if left is None and right is None:
        doc.fail(t.path, "an edge override needs 'left' and/or 'right'")
    if left is not None and right is not None and not right < left:
        doc.fail(t.at("right"), f"must be < left ({_show(left)}), got {_show(right)}")
    return doc.make(t.path, EdgeOverride, s_start, s_end, left, right)


def _inside_edge_problem(path: Path, edges: RoadEdges) -> tuple[int, str] | None:
    """The first segment whose inside road edge reaches its centre of curvature, if any.

    Both edges must satisfy ``1 - kappa e > 0`` (for an arc: ``|radius|`` larger than the
    half-width on the inside of the turn). Curvature is linear and the edges are constant
    between override breakpoints, so checking the ends of each such interval suffices.
    """
    breaks = sorted({b for ov in edges.overrides for b in (ov.s_start, ov.s_end) if math.isfinite(b)})
    starts = path.segment_starts
    for i, seg in enumerate(path.segments):
        if isinstance(seg, Straight):
            continue
        s0, s1 = float(starts[i]), float(starts[i + 1])
        cuts = [s0] + [b for b in breaks if s0 < b < s1] + [s1]
        for a, b in zip(cuts[:-1], cuts[1:]):
            sides = (("left", float(edges.left_at(a))), ("right", float(edges.right_at(a))))
            for s in (a, b):
                kappa = seg.kappa_start + (seg.kappa_end - seg.kappa_start) * (s - s0) / seg.length
                for side, edge in sides:
                    if kappa * edge < 1.0:
                        continue
                    where = f" over s in [{a:.6g}, {b:.6g}) m" if len(cuts) > 2 else ""
                    if isinstance(seg, Arc):
                        what = f"arc |radius| {abs(seg.radius):.6g} m"
                    else:
                        what = f"clothoid radius {1.0 / abs(kappa):.6g} m at s = {s:.6g} m"
                    return i, (f"{what} is not larger than the road's half-width on the inside "
                               f"of the turn ({side} edge at e = {edge:.6g} m{where})")
    return None


def _read_road(doc: _Doc, top: _Table) -> tuple[_Table, Path, RoadEdges]:
    """The ``[road]`` table, the centerline and the edges (checked against each other)."""
    road = top.table("road", _ROAD_KEYS, required=True)
    raw_segments = road.array("segments", required=True)
    if not raw_segments:
        doc.fail(road.at("segments"), "must contain at least one segment")
    segments, total_length, total_turn = [], 0.0, 0.0
    for i, item in enumerate(raw_segments):
        seg, turn = _read_segment(doc, _join(road.at("segments"), i), item)
        segments.append(seg)
        total_length += seg.length
        total_turn += turn
        if total_length > MAX_PATH_LENGTH:
            doc.fail(road.at("segments"), f"the path is longer than the limit of {MAX_PATH_LENGTH:g} m "
                                          f"(reached at segment {i})")
        if total_turn > MAX_PATH_TURN:
            doc.fail(road.at("segments"), f"the path turns more than the limit of "
                                          f"{MAX_PATH_TURN:.6g} rad (sum of |kappa| * length, "
                                          f"reached at segment {i})")
    x0 = road.number("x0", default=0.0)
    y0 = road.number("y0", default=0.0)
    for key, value in (("x0", x0), ("y0", y0)):
        if abs(value) > MAX_START_OFFSET:
            doc.fail(road.at(key), f"must be within +-{MAX_START_OFFSET:g} m, got {_show(value)}")
    if "heading0" in road and "heading0_deg" in road:
        doc.fail(road.at("heading0_deg"), "give heading0 [rad] or heading0_deg, not both")
    heading0 = road.number("heading0", default=0.0)
    if "heading0_deg" in road:
        heading0 = math.radians(road.number("heading0_deg"))
    path = doc.make(road.at("segments"), Path, segments, x0, y0, heading0)

    left = road.number("left_edge", required=True)
    right = road.number("right_edge", required=True)
    if not right < left:
        doc.fail(road.at("right_edge"), f"must be < left_edge ({_show(left)}), got {_show(right)}")
    edges = doc.make(road.path, RoadEdges, left, right)
    for t in road.tables("edge_overrides", _OVERRIDE_KEYS):
        override = _read_override(doc, t)
        try:
            edges = edges.with_override(override)
        except ValueError as err:
            doc.fail(t.path, f"makes the road edges cross ({_reason(err)})")
    problem = _inside_edge_problem(path, edges)
    if problem is not None:
        doc.fail(_join(road.at("segments"), problem[0]), problem[1])
    return road, path, edges


def _read_surface(doc: _Doc, top: _Table) -> SurfaceMap:
    surf = top.table("surface", ("mu", "patches"), required=True)
    mu = _mu(doc, surf.at("mu"), surf.raw("mu", required=True))
    patches = []
    for t in surf.tables("patches", _PATCH_KEYS):
        p_mu = _mu(doc, t.at("mu"), t.raw("mu", required=True))
        s_start = t.number("s_start", required=True, allow_inf=True)
        s_end = t.number("s_end", required=True, allow_inf=True)
        if not s_end > s_start:
            doc.fail(t.at("s_end"), f"must be > s_start ({_show(s_start)}), got {_show(s_end)}")
        e_min = t.number("e_min", allow_inf=True, default=-math.inf)
        e_max = t.number("e_max", allow_inf=True, default=math.inf)
        if not e_max > e_min:
            doc.fail(t.at("e_max"), f"must be > e_min ({_show(e_min)}), got {_show(e_max)}")
        patches.append(doc.make(t.path, FrictionPatch, p_mu, s_start, s_end, e_min, e_max))
    return doc.make(surf.path, SurfaceMap, mu, tuple(patches))


def _read_speed(doc: _Doc, top: _Table) -> ConstantSpeed:
    speed = top.table("speed", ("ux",), required=True)
    ux = speed.number("ux", required=True)
    if ux <= 0.0:
        doc.fail(speed.at("ux"), f"must be > 0 [m/s], got {_show(ux)}")
    return doc.make(speed.at("ux"), ConstantSpeed, ux)


# --------------------------------------------------------------------------------------------
# controller


_HORIZON_DEFAULTS = {
    name: p.default
    for name, p in inspect.signature(Horizon.two_rate).parameters.items()
    if p.default is not inspect.Parameter.empty
}
_CONTROLLER_OWN = ("nominal_mu", "contingencies", "horizon", "weights", "backend", "backend_settings")
_CONTROLLER_FIELDS = _fields_of(ControllerConfig, exclude=_CONTROLLER_OWN)
_CONTROLLER_KEYS = ("nominal_mu", "contingency_mu", "contingency_names", "backend", "weights",
                    "horizon", "backend_settings", "contingency_edges") + tuple(
    f.key for f in _CONTROLLER_FIELDS)
_WEIGHTS_FIELDS = _fields_of(Weights)
_SETTINGS_FIELDS = _fields_of(BackendSettings)
_VEHICLE_FIELDS = _fields_of(
    VehicleParams, degrees={"delta_max": "delta_max_deg", "delta_rate_max": "delta_rate_max_deg_s"}
)
_PLANT_FIELDS = _fields_of(PlantOptions)
_SIM_FIELDS = _fields_of(SimConfig)


def _read_horizon(doc: _Doc, ctrl: _Table) -> Horizon:
    t = ctrl.table("horizon", ("n_short", "dt_short", "n_long", "dt_long", "long_hold"))
    if t is None:
        return Horizon.two_rate()
    kwargs: dict[str, Any] = {}
    for key in ("n_short", "n_long"):
        n = t.integer(key)
        if n is not None:
            if n < 0:
                doc.fail(t.at(key), f"must be >= 0, got {n}")
            kwargs[key] = n
    for key in ("dt_short", "dt_long"):
        dt = t.number(key)
        if dt is not None:
            if dt <= 0.0:
                doc.fail(t.at(key), f"must be > 0 [s], got {_show(dt)}")
            kwargs[key] = dt
    if "long_hold" in t:
        kwargs["long_hold"] = Hold(_choice(doc, t.at("long_hold"), t.data["long_hold"],
                                           [h.value for h in Hold]))
    n_total = kwargs.get("n_short", _HORIZON_DEFAULTS["n_short"]) + kwargs.get(
        "n_long", _HORIZON_DEFAULTS["n_long"])
    if n_total < 1:
        doc.fail(t.path, "needs at least one stage (n_short + n_long >= 1), got 0")
    if n_total > MAX_STAGES:
        doc.fail(t.path, f"n_short + n_long must be at most {MAX_STAGES}, got {n_total}")
    return doc.make(t.path, Horizon.two_rate, **kwargs)


def _read_backend(doc: _Doc, ctrl: _Table) -> str:
    name = ctrl.string("backend")
    if name is None:
        return DEFAULT_BACKEND
    known = sorted(available_backends())
    if name not in known:
        hint = _did_you_mean(name, known, " (did you mean {}?)")
        doc.fail(ctrl.at("backend"), f"unknown or not installed QP backend {_show(name)}{hint}; "
                                     f"available: {', '.join(known)}")
    return name


def _read_controller(doc: _Doc, top: _Table, road: Road) -> ControllerConfig:
    ctrl = top.table("controller", _CONTROLLER_KEYS, required=True)
    nominal_mu = _mu(doc, ctrl.at("nominal_mu"), ctrl.raw("nominal_mu", required=True))
    mus_path = ctrl.at("contingency_mu")
    raw_mus = ctrl.array("contingency_mu", required=True)
    mus = [_mu(doc, _join(mus_path, i), v) for i, v in enumerate(raw_mus)]
    names = [""] * len(mus)
    raw_names = ctrl.array("contingency_names")
    if raw_names is not None:
        names_path = ctrl.at("contingency_names")
        names = [_string(doc, _join(names_path, i), v) for i, v in enumerate(raw_names)]
        if len(names) != len(mus):
            doc.fail(ctrl.at("contingency_names"),
                     f"must have one entry per contingency_mu ({len(mus)}), got {len(names)}")

    edges: dict[int, RoadEdges] = {}
    for t in ctrl.tables("contingency_edges", ("index",) + _OVERRIDE_KEYS):
        index = t.integer("index", required=True)
        if not 0 <= index < len(mus):
            if not mus:
                doc.fail(t.at("index"), "there are no contingencies (contingency_mu is empty), "
                                        f"got {index}")
            doc.fail(t.at("index"), f"must be a contingency index in 0..{len(mus) - 1} (0-based, "
                                    f"one per contingency_mu), got {index}")
        override = _read_override(doc, t)
        try:
            new = edges.get(index, road.edges).with_override(override)
        except ValueError as err:
            doc.fail(t.path, f"makes the edges of contingency {index} cross ({_reason(err)})")
        problem = _inside_edge_problem(road.path, new)
        if problem is not None:
            doc.fail(t.path, f"for contingency {index}, road.segments[{problem[0]}]: {problem[1]}")
        edges[index] = new
    contingencies = tuple(
        doc.make(_join(mus_path, i), Contingency, mu, edges.get(i), name)
        for i, (mu, name) in enumerate(zip(mus, names))
    )

    backend = _read_backend(doc, ctrl)
    weights = _dataclass_section(doc, ctrl, "weights", Weights, _WEIGHTS_FIELDS)
    settings = _dataclass_section(doc, ctrl, "backend_settings", BackendSettings, _SETTINGS_FIELDS)
    horizon = _read_horizon(doc, ctrl)
    values, key_of = _read_fields(ctrl, _CONTROLLER_FIELDS)
    _check_fields(doc, ctrl.path, ControllerConfig, values, key_of)
    return doc.make(
        ctrl.path,
        ControllerConfig,
        nominal_mu=nominal_mu,
        contingencies=contingencies,
        horizon=horizon,
        weights=weights,
        backend=backend,
        backend_settings=settings,
        **values,
    )


# --------------------------------------------------------------------------------------------
# the document


_TOP_KEYS = ("name", "description", "road", "surface", "speed", "controller", "vehicle", "plant",
             "simulation", "faults")

_FAULT_INT_LISTS = ("solver_fail_steps", "iteration_cap_steps", "nan_steps", "jump_steps")
_FAULT_VECTORS = ("jump", "noise_std")
_FAULT_KEYS = _FAULT_INT_LISTS + _FAULT_VECTORS + ("iteration_cap", "seed", "actuator_delay",
                                                   "friction_scale")


def _read_faults(doc: _Doc, top: _Table) -> FaultConfig:
    """The optional ``[faults]`` table (fault injection for robustness studies)."""
    table = top.table("faults", _FAULT_KEYS)
    if table is None:
        return FaultConfig()
    values: dict[str, Any] = {}
    for key in _FAULT_INT_LISTS:
        items = table.array(key)
        if items is not None:
            values[key] = tuple(_integer(doc, _join(table.at(key), i), v) for i, v in enumerate(items))
    for key in _FAULT_VECTORS:
        items = table.array(key)
        if items is not None:
            if len(items) != 6:
                doc.fail(table.at(key), f"must have 6 entries [s, e, dpsi, ux, uy, r], got {len(items)}")
            values[key] = tuple(_number(doc, _join(table.at(key), i), v) for i, v in enumerate(items))
    for key in ("iteration_cap", "seed"):
        v = table.integer(key)
        if v is not None:
            values[key] = v
    for key in ("actuator_delay", "friction_scale"):
        v = table.number(key)
        if v is not None:
            values[key] = v
    alone = {k: v for k, v in values.items() if k != "iteration_cap_steps"}  # needs the cap
    _check_fields(doc, table.path, FaultConfig, alone, {k: k for k in alone})
    return doc.make(table.path, FaultConfig, **values)


def _read_name(doc: _Doc, top: _Table) -> str:
    name = top.string("name", required=True)
    if not name.strip():
        doc.fail(top.at("name"), f"must be a non-empty string, got {_show(name)}")
    if name != name.strip() or any(c in name for c in "/\\") or _LINE_BREAKS.search(name):
        doc.fail(top.at("name"), "must not contain path separators, control characters or "
                                 f"leading/trailing spaces, got {_show(name)}")
    return name


def _parse_toml(doc: _Doc, text: str) -> dict[str, Any]:
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as err:
        msg = str(err)
        m = _TOML_POSITION.search(msg)
        if m:
            doc.fail(f"line {m.group(1)}", f"invalid TOML ({msg[: m.start()]}, column {m.group(2)})")
        m = _TOML_AT_END.search(msg)
        if m:
            last_line = text.rstrip("\n").count("\n") + 1
            doc.fail(f"line {last_line}", f"invalid TOML ({msg[: m.start()]} at end of document)")
        doc.fail("", f"invalid TOML ({msg})")
    except RecursionError:
        doc.fail("", "invalid TOML (nested too deeply)")
    except ValueError as err:  # e.g. an integer literal with more digits than Python converts
        doc.fail("", f"invalid TOML ({err})")


def _build(doc: _Doc, data: dict[str, Any]) -> Scenario:
    """Check a parsed document key by key and build the scenario from it."""
    top = _Table(doc, "", data, _TOP_KEYS)
    name = _read_name(doc, top)
    top.string("description")
    road_table, path, edges = _read_road(doc, top)
    surface = _read_surface(doc, top)
    road = doc.make(road_table.path, Road, path, edges, surface)
    speed = _read_speed(doc, top)
    controller = _read_controller(doc, top, road)
    vehicle = _dataclass_section(doc, top, "vehicle", VehicleParams, _VEHICLE_FIELDS)
    plant = _dataclass_section(doc, top, "plant", PlantOptions, _PLANT_FIELDS)
    sim = _dataclass_section(doc, top, "simulation", SimConfig, _SIM_FIELDS)
    faults = _read_faults(doc, top)
    return doc.make("", Scenario, name=name, road=road, speed=speed, controller=controller,
                    vehicle=vehicle, plant=plant, sim=sim, faults=faults)


def loads(text: str, source: str = "<string>") -> Scenario:
    """Read a scenario from TOML text.

    Parameters
    ----------
    text : str
        The TOML document.
    source : str
        What to call the text in messages (a file name).

    Raises
    ------
    ScenarioError
        For any problem, with one line ``"<source>: <key path>: <reason>"``.
    """
    if not isinstance(text, str):
        raise TypeError(f"loads() needs a str, got {type(text).__name__}")
    doc = _Doc(str(source))
    data = _parse_toml(doc, text.removeprefix("\ufeff"))
    return _build(doc, data)


_PLAIN_SCALARS = (str, int, float, bool)


def _check_plain(doc: _Doc, path: str, value: object, depth: int = 0) -> None:
    """Reject what TOML cannot hold (non-string keys, tuples, numpy scalars, None, ...)."""
    if depth > 100:
        doc.fail(path, "nested too deeply")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                doc.fail(path, f"keys must be strings, got {key!r} ({type(key).__name__})")
            _check_plain(doc, _join(path, key), item, depth + 1)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_plain(doc, _join(path, i), item, depth + 1)
    elif type(value) not in _PLAIN_SCALARS and not isinstance(value, (datetime.date, datetime.time)):
        doc.fail(path, f"must be a TOML value (table, array, string, number, boolean, date), "
                       f"got {type(value).__name__} {_show(value)}")


def from_dict(doc: dict, source: str = "<dict>") -> Scenario:
    """Build a scenario from a parsed document: the ``dict`` that :func:`tomllib.loads` gives.

    The same checks and messages as :func:`loads`; the dict is not modified. Values must be
    what TOML holds (``dict`` with ``str`` keys, ``list``, ``str``, ``int``, ``float``,
    ``bool``, dates): a tuple or a numpy scalar is rejected, not converted.

    Parameters
    ----------
    doc : dict
        The scenario document, e.g. ``tomllib.loads(text)`` with some values changed.
    source : str
        What to call the document in messages.

    Raises
    ------
    ScenarioError
        For any problem, with one line ``"<source>: <key path>: <reason>"``.
    """
    if not isinstance(doc, dict):
        raise TypeError(f"from_dict() needs a dict, got {type(doc).__name__}")
    checked = _Doc(str(source))
    _check_plain(checked, "", doc)
    return _build(checked, doc)


# --------------------------------------------------------------------------------------------
# files and built-ins


def _builtin_dir():
    return resources.files(_BUILTIN_PACKAGE).joinpath(_BUILTIN_DIR)


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted (e.g. ``["ice_turn", "snow_turn"]``)."""
    return sorted(p.name[: -len(".toml")] for p in _builtin_dir().iterdir()
                  if p.name.endswith(".toml") and p.is_file())


def _unknown_builtin(name: str) -> ScenarioError:
    names = builtin_names()
    return ScenarioError(_one_line(
        f"{name}: no such built-in scenario or file"
        f"{_did_you_mean(name, names, ' (did you mean {}?)')}; built-ins: {', '.join(names)}"
    ))


def builtin_path(name: str) -> pathlib.Path:
    """The file of the built-in scenario ``name``.

    Raises
    ------
    ScenarioError
        If there is no such built-in, or the package is not on a file system (a zip import;
        :func:`load` still works there).
    """
    if name not in builtin_names():
        raise _unknown_builtin(str(name))
    res = _builtin_dir().joinpath(f"{name}.toml")
    if not isinstance(res, pathlib.Path):
        raise ScenarioError(
            f"{name}: the built-in scenarios are not files on this system; use load({name!r})"
        )
    return res


def _looks_like_name(text: str) -> bool:
    separators = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    return not any(sep in text for sep in separators) and not text.endswith(".toml")


def load(name_or_path: str | os.PathLike) -> Scenario:
    """Read a built-in scenario by name (e.g. ``"ice_turn"``) or a scenario file (TOML).

    A string that is a built-in name is the built-in; anything else is a path.

    Raises
    ------
    ScenarioError
        For a missing or unreadable file, a directory, or any problem with the content.
    """
    if isinstance(name_or_path, str) and name_or_path in builtin_names():
        res = _builtin_dir().joinpath(f"{name_or_path}.toml")
        source = str(res) if isinstance(res, pathlib.Path) else f"{name_or_path}.toml"
        return loads(res.read_text(encoding="utf-8"), source=source)
    path = pathlib.Path(os.fspath(name_or_path))
    if not path.exists():
        if isinstance(name_or_path, str) and _looks_like_name(name_or_path):
            raise _unknown_builtin(name_or_path)
        raise ScenarioError(_one_line(f"{path}: no such file"))
    if path.is_dir():
        raise ScenarioError(_one_line(f"{path}: is a directory, not a scenario file"))
    try:
        data = path.read_bytes()
    except OSError as err:
        raise ScenarioError(_one_line(f"{path}: cannot read ({err.strerror or err})")) from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise ScenarioError(_one_line(f"{path}: not UTF-8 text (byte {err.start})")) from None
    return loads(text, source=str(path))


# --------------------------------------------------------------------------------------------
# writing


def _toml_string(text: str) -> str:
    out = []
    for ch in text:
        if ch == '"':
            out.append('\\"')
        elif ch == "\\":
            out.append("\\\\")
        elif ch == "\n":
            out.append("\\n")
        elif ch == "\t":
            out.append("\\t")
        elif ord(ch) < 0x20 or ch == "\x7f":
            out.append(f"\\u{ord(ch):04x}")
        else:
            out.append(ch)
    return '"' + "".join(out) + '"'


def _toml_scalar(value: bool | int | float | str) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        if math.isnan(value):
            return "nan"
        if math.isinf(value):
            return "inf" if value > 0 else "-inf"
        return repr(value)
    return _toml_string(value)


def _toml_value(value: Any) -> str:
    if isinstance(value, Enum):
        return _toml_string(value.value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{_fmt_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    return _toml_scalar(value)


def _angle_entry(key: str, rad: float) -> tuple[str, float]:
    """``(key_deg, degrees)`` if that reads back to exactly ``rad``, else ``(key, rad)``."""
    deg = math.degrees(rad)
    return (f"{key}_deg", deg) if math.radians(deg) == rad else (key, rad)


def _changed(obj: Any, fields: Sequence[_Field]) -> dict[str, Any]:
    """File entries for the fields of ``obj`` that differ from the dataclass defaults.

    A field with a degree alias is written in degrees when that reads back exactly.
    """
    default = type(obj)()
    aliases = {f.field: f for f in fields if f.scale != 1.0}
    out: dict[str, Any] = {}
    for f in fields:
        if f.scale != 1.0:
            continue
        value = getattr(obj, f.field)
        if value is None or value == getattr(default, f.field):
            continue
        alias = aliases.get(f.field)
        if alias is not None and (value / alias.scale) * alias.scale == value:
            out[alias.key] = value / alias.scale
        else:
            out[f.key] = value
    return out


def _horizon_entries(h: Horizon) -> dict[str, Any]:
    if h == Horizon.two_rate():
        return {}
    n = h.n
    n_short = 0
    while n_short < n and h.holds[n_short] is Hold.ZOH and h.dts[n_short] == h.dts[0]:
        n_short += 1
    kwargs: dict[str, Any] = {"n_short": n_short, "n_long": n - n_short}
    if n_short:
        kwargs["dt_short"] = h.dts[0]
    if n - n_short:
        kwargs["dt_long"] = h.dts[n_short]
        kwargs["long_hold"] = h.holds[n_short]
    if Horizon.two_rate(**kwargs) != h:
        raise ValueError("the controller's horizon is not of the two-rate form; it cannot be written")
    if kwargs.get("long_hold") is Hold.FOH:
        del kwargs["long_hold"]
    return kwargs


def _override_entries(ov: EdgeOverride) -> dict[str, Any]:
    out: dict[str, Any] = {"s_start": ov.s_start, "s_end": ov.s_end}
    if ov.left is not None:
        out["left"] = ov.left
    if ov.right is not None:
        out["right"] = ov.right
    return out


def dumps(scenario: Scenario) -> str:
    """The TOML text of a scenario; ``loads(dumps(sc))`` gives back an equal scenario.

    Only what differs from the defaults is written for the optional tables.

    Raises
    ------
    ValueError
        If the scenario uses something the file format cannot express (a non-constant speed
        profile, a horizon not of the two-rate form, contingency edges that are not the road's
        edges plus overrides).
    """
    if not isinstance(scenario, Scenario):
        raise ValueError(f"dumps() needs a Scenario, got {type(scenario).__name__}")
    road, ctrl = scenario.road, scenario.controller
    if not isinstance(scenario.speed, ConstantSpeed):
        raise ValueError(f"only a constant speed can be written, got {type(scenario.speed).__name__}")
    lines = [f"name = {_toml_string(scenario.name)}", "", "[road]", "segments = ["]
    for seg in road.path.segments:
        if isinstance(seg, Straight):
            entry: dict[str, Any] = {"straight": seg.length}
        elif isinstance(seg, Arc):
            key, angle = _angle_entry("angle", seg.angle)
            entry = {"arc_radius": seg.radius, key: angle}
        else:
            entry = {"clothoid": seg.length, "kappa_start": seg.kappa_start, "kappa_end": seg.kappa_end}
        lines.append(f"    {_toml_value(entry)},")
    lines += [
        "]",
        f"left_edge = {_toml_scalar(road.edges.left)}",
        f"right_edge = {_toml_scalar(road.edges.right)}",
    ]
    path = road.path
    if path.x0 or path.y0 or path.heading0:
        key, heading = _angle_entry("heading0", path.heading0)
        lines += [
            f"x0 = {_toml_scalar(path.x0)}",
            f"y0 = {_toml_scalar(path.y0)}",
            f"{key} = {_toml_scalar(heading)}",
        ]

    def table(header: str, entries: dict[str, Any], *, always: bool = False,
              array: bool = False) -> None:
        if entries or always:
            lines.extend(["", f"[[{header}]]" if array else f"[{header}]"])
            lines.extend(f"{_fmt_key(k)} = {_toml_value(v)}" for k, v in entries.items())

    for ov in road.edges.overrides:
        table("road.edge_overrides", _override_entries(ov), array=True)
    table("surface", {"mu": road.surface.mu}, always=True)
    for p in road.surface.patches:
        entries = {"mu": p.mu, "s_start": p.s_start, "s_end": p.s_end}
        if p.e_min != -math.inf:
            entries["e_min"] = p.e_min
        if p.e_max != math.inf:
            entries["e_max"] = p.e_max
        table("surface.patches", entries, array=True)
    table("speed", {"ux": float(scenario.speed.ux)}, always=True)

    entries = {"nominal_mu": ctrl.nominal_mu, "contingency_mu": [c.mu for c in ctrl.contingencies]}
    if any(c.name for c in ctrl.contingencies):
        entries["contingency_names"] = [c.name for c in ctrl.contingencies]
    if ctrl.backend != DEFAULT_BACKEND:
        entries["backend"] = ctrl.backend
    entries.update(_changed(ctrl, _CONTROLLER_FIELDS))
    table("controller", entries, always=True)
    table("controller.weights", _changed(ctrl.weights, _WEIGHTS_FIELDS))
    table("controller.horizon", _horizon_entries(ctrl.horizon))
    table("controller.backend_settings", _changed(ctrl.backend_settings, _SETTINGS_FIELDS))
    base = road.edges
    for i, c in enumerate(ctrl.contingencies):
        if c.edges is None:
            continue
        n = len(base.overrides)
        own = (c.edges.left, c.edges.right, c.edges.overrides[:n])
        if own != (base.left, base.right, base.overrides):
            raise ValueError(f"contingency {i}'s edges are not the road's edges plus overrides; "
                             "they cannot be written")
        for ov in c.edges.overrides[n:]:
            table("controller.contingency_edges", {"index": i, **_override_entries(ov)}, array=True)
    table("vehicle", _changed(scenario.vehicle, _VEHICLE_FIELDS))
    table("plant", _changed(scenario.plant, _PLANT_FIELDS))
    table("simulation", _changed(scenario.sim, _SIM_FIELDS))
    no_faults = FaultConfig()
    table("faults", {k: list(v) if isinstance(v, tuple) else v for k in _FAULT_KEYS
                     if (v := getattr(scenario.faults, k)) != getattr(no_faults, k)})
    return "\n".join(lines) + "\n"
