"""Dataclass sections of a scenario file: their keys, kinds and defaults come from the dataclass.

A section such as ``[vehicle]`` or ``[controller.weights]`` takes one key per scalar field of
its dataclass, so a field added to the configuration is a key of the file without an edit
here. The reader (:mod:`cmpc.scenarios.sections`) and the writer (:mod:`cmpc.scenarios.writer`)
both use these lists.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterable, Sequence
from enum import Enum
from typing import Any, TypeVar

from cmpc.scenarios.document import (
    Doc,
    core_reason,
    join_key,
    show_value,
)
from cmpc.scenarios.tables import (
    Table,
    read_boolean,
    read_choice,
    read_integer,
    read_number,
    read_string,
)

__all__ = ["Field", "fields_of", "read_fields", "dataclass_section", "check_fields", "record_keys", "read_record",
           "record_entries"]

_T = TypeVar("_T")



@dataclasses.dataclass(frozen=True)
class Field:
    """One key of a dataclass section: the key in the file and the field it sets."""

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


def fields_of(
    cls: type, exclude: Iterable[str] = (), degrees: dict[str, str] | None = None
) -> list[Field]:
    """The file keys of a dataclass: one per scalar field, plus ``degrees`` aliases.

    Parameters
    ----------
    cls : type
        A dataclass whose fields all have defaults.
    exclude : iterable of str
        Fields the section does not take as plain keys.
    degrees : dict, optional
        Field name -> the name of its key in degrees (``{"delta_max": "delta_max_deg"}``).
    """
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
        out.append(Field(f.name, f.name, kind))
        if degrees and f.name in degrees:
            out.append(Field(degrees[f.name], f.name, "number", math.pi / 180.0))
    return out


def read_fields(table: Table, fields: Sequence[Field]) -> tuple[dict[str, Any], dict[str, str]]:
    """Values of the given fields present in ``table``, and the file key of each field.

    Parameters
    ----------
    table : Table
        The section.
    fields : sequence of Field
        Its keys (:func:`fields_of`).
    """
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
            value: Any = read_number(doc, path, raw) * f.scale
        elif f.kind == "integer":
            value = read_integer(doc, path, raw)
        elif f.kind == "boolean":
            value = read_boolean(doc, path, raw)
        elif f.kind == "string":
            value = read_string(doc, path, raw)
        else:  # an Enum class
            value = f.kind(read_choice(doc, path, raw, [m.value for m in f.kind]))
        values[f.field] = value
        key_of[f.field] = f.key
    return values, key_of


def dataclass_section(
    doc: Doc,
    parent: Table,
    key: str,
    cls: type[_T],
    fields: Sequence[Field],
    default: _T | None = None,
) -> _T:
    """Read the optional table ``parent.key`` into ``cls`` (defaults for what is missing).

    Parameters
    ----------
    doc : Doc
        The document.
    parent : Table
        The table that holds the section.
    key : str
        The section's key.
    cls : type
        The dataclass to build.
    fields : sequence of Field
        The section's keys (:func:`fields_of`).
    default : cls, optional
        What a missing table or key takes (None: ``cls()``).
    """
    base = cls() if default is None else default
    table = parent.table(key, [f.key for f in fields])
    if table is None:
        return base
    values, key_of = read_fields(table, fields)
    check_fields(doc, table.path, cls, values, key_of)
    given = {f.name: getattr(base, f.name) for f in dataclasses.fields(cls) if f.init}
    return doc.make(table.path, cls, **{**given, **values})


def check_fields(
    doc: Doc, path: str, cls: type, values: dict[str, Any], key_of: dict[str, str]
) -> None:
    """Validate each field on its own, so that a core error names the key it comes from.

    A section whose fields are valid together passes, even where one of them alone, with the
    others at their defaults, would not (``q_e = 0`` with ``slack_priority = 0``); an error that
    only the combination makes is the whole section's, reported when it is built.

    Parameters
    ----------
    doc : Doc
        The document.
    path : str
        The section's key path.
    cls : type
        The dataclass.
    values : dict
        Field name -> value, as read.
    key_of : dict
        Field name -> the key in the file it was read from.
    """
    try:
        cls(**values)
        return
    except (TypeError, ValueError):
        pass
    for name, value in values.items():
        try:
            cls(**{name: value})
        except ValueError as err:
            reason = core_reason(err, cls.__name__)
            if key_of[name] != name:
                reason += f" ({key_of[name]} = {show_value(value * 180.0 / math.pi)})"
            doc.fail(join_key(path, key_of[name]), reason)



def record_keys(cls: type, required: Sequence[str]) -> tuple[str, ...]:
    """The file keys of a record table: the ``required`` fields, then those with defaults.

    Parameters
    ----------
    cls : type
        A dataclass (e.g. :class:`cmpc.config.actors.Pedestrian`).
    required : sequence of str
        Its fields without a default (numbers, required in the file).
    """
    return tuple(required) + tuple(f.key for f in fields_of(cls) if f.key not in required)


def read_record(doc: Doc, table: Table, cls: type[_T], required: Sequence[str]) -> _T:
    """A dataclass with required fields from a table: ``required`` numbers, the rest optional.

    A core error that names a field (``"Pedestrian.speed must be > 0 ..."``) fails at that
    field's key; any other (``"PopOut needs s_start < s_end ..."``) at the table.

    Parameters
    ----------
    doc : Doc
        The document.
    table : Table
        The record's table (its unknown keys already rejected).
    cls : type
        The dataclass to build.
    required : sequence of str
        Its fields without a default.
    """
    values: dict[str, Any] = {name: table.number(name, required=True) for name in required}
    optional, _ = read_fields(table, [f for f in fields_of(cls) if f.key not in required])
    values.update(optional)
    try:
        return cls(**values)
    except ValueError as err:
        msg = str(err)
        prefix = f"{cls.__name__}."
        if msg.startswith(prefix):
            name, _, reason = msg[len(prefix):].partition(" ")
            if name in values:
                doc.fail(table.at(name), reason)
        doc.fail(table.path, core_reason(err))


def record_entries(obj: Any, required: Sequence[str]) -> dict[str, Any]:
    """The file entries of a record: its ``required`` fields, then those that differ from the default.

    Parameters
    ----------
    obj : dataclass instance
        The record (e.g. a :class:`cmpc.config.actors.Pedestrian`).
    required : sequence of str
        Its fields without a default (always written).
    """
    out: dict[str, Any] = {name: getattr(obj, name) for name in required}
    for f in dataclasses.fields(obj):
        if f.name in out or not f.init:
            continue
        value = getattr(obj, f.name)
        if value is not None and value != f.default:
            out[f.name] = value
    return out
