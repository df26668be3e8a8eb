"""Typed access to a parsed document: values and tables that fail at their key path.

Each getter returns the value in the type the file must give, or raises the document's error
(:meth:`cmpc.scenarios.document.Doc.fail`) with the key path and what was found.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence
from typing import Any

from cmpc.scenarios.document import (
    Doc,
    did_you_mean,
    got_value,
    join_key,
    quote_text,
    show_value,
    unknown_key,
)

__all__ = [
    "MISSING",
    "Table",
    "read_number",
    "read_integer",
    "read_boolean",
    "read_string",
    "read_choice",
    "read_mu",
]

MISSING = object()  # what Table.raw returns for a missing key




def read_number(doc: Doc, path: str, value: object, *, allow_inf: bool = False) -> float:
    """``value`` as a float (an integer is accepted), or a failure at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    allow_inf : bool
        Accept ``inf`` and ``-inf`` (NaN never).
    """
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        doc.fail(path, f"must be a number, {got_value(value)}")
    try:
        x = float(value)
    except OverflowError:
        doc.fail(path, f"is too large, got {show_value(value)}")
    if math.isnan(x):
        doc.fail(path, "must be a number, got nan")
    if math.isinf(x) and not allow_inf:
        doc.fail(path, f"must be finite, got {show_value(x)}")
    return x


def read_integer(doc: Doc, path: str, value: object) -> int:
    """``value`` as an integer (not a boolean), or a failure at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    """
    if isinstance(value, bool) or not isinstance(value, int):
        doc.fail(path, f"must be an integer, {got_value(value)}")
    return value


def read_boolean(doc: Doc, path: str, value: object) -> bool:
    """``value`` as a boolean, or a failure at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    """
    if not isinstance(value, bool):
        doc.fail(path, f"must be true or false, {got_value(value)}")
    return value


def read_string(doc: Doc, path: str, value: object) -> str:
    """``value`` as a string, or a failure at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    """
    if not isinstance(value, str):
        doc.fail(path, f"must be a string, {got_value(value)}")
    return value


def read_choice(doc: Doc, path: str, value: object, choices: Sequence[str]) -> str:
    """``value`` as one of the strings ``choices``, or a failure (with a suggestion) at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    choices : sequence of str
        The allowed strings.
    """
    text = read_string(doc, path, value)
    if text not in choices:
        options = ", ".join(quote_text(c) for c in choices)
        doc.fail(path, f"must be one of {options}, got {show_value(text)}{did_you_mean(text, choices)}")
    return text


def read_mu(doc: Doc, path: str, value: object) -> float:
    """``value`` as a friction coefficient in (0, 2], or a failure at ``path``.

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    path : str
        The key path of the value.
    value : object
        The parsed value.
    """
    mu = read_number(doc, path, value)
    if not 0.0 < mu <= 2.0:
        doc.fail(path, f"must be in (0, 2], got {show_value(mu)}")
    return mu


class Table:
    """A TOML table with its key path; rejects unknown keys on construction.

    The typed getters (:meth:`number`, :meth:`integer`, ...) return ``None`` (or ``default``)
    for a missing optional key and fail at the key's path for a missing required one.

    Parameters
    ----------
    doc : Doc
        The document (for messages).
    path : str
        The table's key path.
    value : object
        The parsed value, which must be a table.
    allowed : iterable of str
        The keys the table may hold.
    """

    def __init__(self, doc: Doc, path: str, value: object, allowed: Iterable[str]) -> None:
        if not isinstance(value, dict):
            doc.fail(path, f"must be a table, {got_value(value)}")
        self.doc, self.path, self.data = doc, path, value
        self.allowed = tuple(allowed)
        for key in value:
            if key not in self.allowed:
                doc.fail(self.at(key), unknown_key(key, self.allowed))

    def at(self, key: str | int) -> str:
        """The key path of ``key`` in this table.

        Parameters
        ----------
        key : str or int
            A key, or an array index.
        """
        return join_key(self.path, key)

    def __contains__(self, key: str) -> bool:
        return key in self.data

    def raw(self, key: str, required: bool = False) -> Any:
        """The value of ``key`` as parsed, or :data:`MISSING`.

        Parameters
        ----------
        key : str
            The key.
        required : bool
            Fail if the key is missing.
        """
        if key in self.data:
            return self.data[key]
        if required:
            self.doc.fail(self.at(key), "missing required key")
        return MISSING

    def number(self, key: str, *, required: bool = False, allow_inf: bool = False,
               default: float | None = None) -> float | None:
        """The number at ``key`` (see :func:`read_number`), or ``default`` if it is missing.

        Parameters
        ----------
        key : str
            The key.
        required : bool
            Fail if the key is missing.
        allow_inf : bool
            Accept an infinite value.
        default : float, optional
            The value of a missing key.
        """
        v = self.raw(key, required)
        return default if v is MISSING else read_number(self.doc, self.at(key), v, allow_inf=allow_inf)

    def integer(self, key: str, *, required: bool = False) -> int | None:
        """The integer at ``key``, or None if it is missing.

        Parameters
        ----------
        key : str
            The key.
        required : bool
            Fail if the key is missing.
        """
        v = self.raw(key, required)
        return None if v is MISSING else read_integer(self.doc, self.at(key), v)

    def string(self, key: str, *, required: bool = False) -> str | None:
        """The string at ``key``, or None if it is missing.

        Parameters
        ----------
        key : str
            The key.
        required : bool
            Fail if the key is missing.
        """
        v = self.raw(key, required)
        return None if v is MISSING else read_string(self.doc, self.at(key), v)

    def array(self, key: str, *, required: bool = False) -> list | None:
        """The array at ``key`` (its entries unchecked), or None if it is missing.

        Parameters
        ----------
        key : str
            The key.
        required : bool
            Fail if the key is missing.
        """
        v = self.raw(key, required)
        if v is MISSING:
            return None
        if not isinstance(v, list):
            self.doc.fail(self.at(key), f"must be an array, {got_value(v)}")
        return v

    def table(self, key: str, allowed: Iterable[str], *, required: bool = False) -> Table | None:
        """The sub-table at ``key``, checked for unknown keys, or None if it is missing.

        Parameters
        ----------
        key : str
            The key.
        allowed : iterable of str
            The keys the sub-table may hold.
        required : bool
            Fail if the table is missing.
        """
        v = self.raw(key, False)
        if v is MISSING:
            if required:
                self.doc.fail(self.at(key), "missing required table")
            return None
        return Table(self.doc, self.at(key), v, allowed)

    def tables(self, key: str, allowed: Iterable[str]) -> list[Table]:
        """An optional array of tables (``[[key]]``), each checked for unknown keys.

        Parameters
        ----------
        key : str
            The key.
        allowed : iterable of str
            The keys each table may hold.
        """
        v = self.raw(key, False)
        if v is MISSING:
            return []
        if not isinstance(v, list):
            hint = f" (write [[{self.at(key)}]])" if isinstance(v, dict) else ""
            self.doc.fail(self.at(key), f"must be an array of tables{hint}, {got_value(v)}")
        allowed = tuple(allowed)
        return [Table(self.doc, join_key(self.at(key), i), item, allowed) for i, item in enumerate(v)]
