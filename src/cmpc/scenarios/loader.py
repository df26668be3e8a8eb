"""Scenario files: read, validate and write the TOML form of :class:`cmpc.scenarios.scenario.Scenario`.

Data flow: TOML text -> :func:`tomllib.loads` -> plain dicts (or a dict given to
:func:`from_dict`) -> checked here, key by key -> the core's frozen dataclasses
(:mod:`cmpc.physics.road`, :mod:`cmpc.config`, ...) -> ``Scenario``.
The core knows nothing of files; this module knows nothing of simulation.

Every problem raises :class:`ScenarioError` with one line ``"<file>: <key path>: <reason>"``,
e.g. ``"my.toml: surface.patches[0].mu: must be in (0, 2], got -0.3"``. Unknown keys are errors
at every level (with a suggestion when one is close). A ``ValueError`` from a core dataclass is
caught where it is constructed and re-raised with the file and the key path.

The reading is split by job: :mod:`~cmpc.scenarios.document` (messages, the file, TOML text),
:mod:`~cmpc.scenarios.tables` (typed access), :mod:`~cmpc.scenarios.fields` (dataclass
sections), :mod:`~cmpc.scenarios.sections` (the road, surface, speed, controller and fault
tables), :mod:`~cmpc.scenarios.writer` (:func:`dumps`); this module is the entry point.

Schema (the paper's reference scenario, Section IV, plus optional extras; ``[...]`` tables,
``[[...]]`` arrays of tables)::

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
                                        # contingency_names, contingency_probability (one P_i in
                                        # (0, 1) per contingency, sum < 1), backend, scalar
                                        # ControllerConfig fields
    [controller.weights]                # any field of cmpc.config.controller.Weights
    [controller.horizon]                # n_short, dt_short, n_long, dt_long, long_hold
    [controller.backend_settings]       # any field of cmpc.solvers.settings.BackendSettings
    [[controller.contingency_edges]]    # index (0-based), s_start, s_end, left and/or right
    [[controller.contingencies]]        # instead of contingency_mu/_names/_edges (not both):
                                        # name, mu, kind = "friction" | "pop_out" | "lead_brakes",
                                        # the PopOut or LeadBraking fields, [[...edge_overrides]]
                                        # (cmpc.scenarios.contingencies)
    [controller.speed_planning]         # LongitudinalConfig fields (with longitudinal = true,
                                        # which needs [plant] friction_circle = true)
    [vehicle]                           # VehicleParams fields; delta_max_deg, delta_rate_max_deg_s
    [plant]                             # PlantOptions fields
    [simulation]                        # SimConfig fields
    [[pedestrians]]                     # s, e_start, e_end (required), speed, t_cross, size
    [lead]                              # gap0, ux0 (required), t_brake, decel, length
                                        # (cmpc.scenarios.road_users)
    [commonroad]                        # scenario_id, planning_problem_id, time_step (required);
                                        # initial_time_step, source, fit_max_error_m, lanelets, static_obstacles,
                                        # static_obstacles_off_route, dynamic_obstacles_not_used:
                                        # written by `cmpc convert` (docs/design.md, "CommonRoad")

Angles: a key named after a field is in SI units (rad); the same key with ``_deg`` is in degrees
(give one form, not both). Sizes are bounded (``MAX_PATH_LENGTH``, ``MAX_PATH_TURN``,
``MIN_SEGMENT_LENGTH``, ``MAX_START_OFFSET``, ``MAX_STAGES``, ``MIN_STAGE_DT`` and
``MAX_STAGE_DT``, ``MAX_SPEED``, ``MAX_NAME_LENGTH``; a run's plant steps
``cmpc.scenarios.scenario.MAX_PLANT_STEPS`` and the horizon rule's stages
``cmpc.config.controller.MAX_RULE_STAGES``) so that no file can make the loader or a run
allocate or compute without limit.
"""

from __future__ import annotations

import datetime
import os
import pathlib
from importlib import resources

from cmpc.scenarios.document import (
    Doc,
    FileProblem,
    ScenarioError,
    did_you_mean,
    join_key,
    one_line,
    parse_toml,
    read_text,
    show_value,
)
from cmpc.scenarios.scenario import Scenario
from cmpc.scenarios.sections import (
    MAX_PATH_LENGTH,
    MAX_PATH_TURN,
    MAX_STAGES,
    MAX_START_OFFSET,
    MIN_SEGMENT_LENGTH,
    build,
)
from cmpc.scenarios.writer import dumps

__all__ = [
    "ScenarioError",
    "load",
    "loads",
    "from_dict",
    "dumps",
    "builtin_names",
    "builtin_path",
    "builtin_text",
    "builtin_commonroad",
    "MAX_PATH_LENGTH",
    "MAX_PATH_TURN",
    "MIN_SEGMENT_LENGTH",
    "MAX_START_OFFSET",
    "MAX_STAGES",
]

_BUILTIN_PACKAGE = "cmpc.scenarios"
_BUILTIN_DIR = "builtin"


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
    doc = Doc(str(source))
    data = parse_toml(doc, text.removeprefix("\ufeff"))
    return build(doc, data)


_PLAIN_SCALARS = (str, int, float, bool)


def _check_plain(doc: Doc, path: str, value: object, depth: int = 0) -> None:
    """Reject what TOML cannot hold (non-string keys, tuples, numpy scalars, None, ...)."""
    if depth > 100:
        doc.fail(path, "nested too deeply")
    if isinstance(value, dict):
        for key, item in value.items():
            if not isinstance(key, str):
                doc.fail(path, f"keys must be strings, got {key!r} ({type(key).__name__})")
            _check_plain(doc, join_key(path, key), item, depth + 1)
    elif isinstance(value, list):
        for i, item in enumerate(value):
            _check_plain(doc, join_key(path, i), item, depth + 1)
    elif type(value) not in _PLAIN_SCALARS and not isinstance(value, (datetime.date, datetime.time)):
        doc.fail(path, f"must be a TOML value (table, array, string, number, boolean, date), "
                       f"got {type(value).__name__} {show_value(value)}")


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
    checked = Doc(str(source))
    _check_plain(checked, "", doc)
    return build(checked, doc)


# --------------------------------------------------------------------------------------------
# files and built-ins


def _builtin_dir():
    return resources.files(_BUILTIN_PACKAGE).joinpath(_BUILTIN_DIR)


def builtin_names() -> list[str]:
    """Names of the built-in scenarios, sorted (e.g. ``["ice_turn", "snow_turn"]``)."""
    return sorted(p.name[: -len(".toml")] for p in _builtin_dir().iterdir()
                  if p.name.endswith(".toml") and p.is_file())


def builtin_commonroad() -> list[pathlib.Path]:
    """The CommonRoad scenario files shipped with cmpc, sorted (empty where not on a file system)."""
    folder = _builtin_dir().joinpath("commonroad")
    if not isinstance(folder, pathlib.Path) or not folder.is_dir():
        return []
    return sorted(p for p in folder.iterdir() if p.suffix == ".xml")


def _unknown_builtin(name: str) -> ScenarioError:
    names = builtin_names()
    return ScenarioError(one_line(
        f"{name}: no such built-in scenario or file"
        f"{did_you_mean(name, names, ' (did you mean {}?)')}; built-ins: {', '.join(names)}"
    ))


def builtin_path(name: str) -> pathlib.Path:
    """The file of the built-in scenario ``name``.

    Parameters
    ----------
    name : str
        One of :func:`builtin_names`.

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


def builtin_text(name: str) -> str:
    """The TOML text of the built-in scenario ``name`` as shipped, comments included.

    Parameters
    ----------
    name : str
        One of :func:`builtin_names`.

    Raises
    ------
    ScenarioError
        If there is no such built-in.
    """
    if name not in builtin_names():
        raise _unknown_builtin(str(name))
    return _builtin_dir().joinpath(f"{name}.toml").read_text(encoding="utf-8")


def _looks_like_name(text: str) -> bool:
    separators = {"/", os.sep} | ({os.altsep} if os.altsep else set())
    return not any(sep in text for sep in separators) and not text.endswith(".toml")


def load(name_or_path: str | os.PathLike) -> Scenario:
    """Read a built-in scenario by name (e.g. ``"ice_turn"``) or a scenario file (TOML or CommonRoad).

    A string that is a built-in name is the built-in; anything else is a path. A path ending in
    ``.xml`` or ``.pb`` is read as a CommonRoad scenario with the defaults of
    :func:`cmpc.scenarios.commonroad.read_commonroad` (it needs the ``commonroad`` extra).

    Parameters
    ----------
    name_or_path : str or path-like
        A name of :func:`builtin_names`, or the path of a TOML file.

    Raises
    ------
    ScenarioError
        For a missing or unreadable file, a directory, or any problem with the content.
    """
    if isinstance(name_or_path, str) and name_or_path in builtin_names():
        res = _builtin_dir().joinpath(f"{name_or_path}.toml")
        source = str(res) if isinstance(res, pathlib.Path) else f"{name_or_path}.toml"
        return loads(builtin_text(name_or_path), source=source)
    path = pathlib.Path(os.fspath(name_or_path))
    if path.suffix.lower() in (".xml", ".pb"):
        from cmpc.scenarios.commonroad import read_commonroad

        return read_commonroad(path)
    if not path.exists():
        if isinstance(name_or_path, str) and _looks_like_name(name_or_path):
            raise _unknown_builtin(name_or_path)
        raise ScenarioError(one_line(f"{path}: no such file"))
    try:
        text = read_text(path, "scenario file")
    except FileProblem as err:
        raise ScenarioError(one_line(str(err))) from None
    return loads(text, source=str(path))


