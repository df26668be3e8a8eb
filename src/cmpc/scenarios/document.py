"""Reading a document: messages that name the file and the key, the file itself, TOML text.

The scenario loader and the sweep-file reader (:mod:`cmpc.campaigns.sweep.spec`) share these
helpers, so that every problem in a file a user wrote reads the same way: one line,
``"<file>: <key path>: <reason>"``, with the offending value shown short and a suggestion when
a close name exists. Typed access to the tables is in :mod:`cmpc.scenarios.tables`. The TOML
spelling of keys and scalars (:func:`toml_string`, :func:`toml_scalar`) lives here too, since
messages quote values the way the file writes them.
"""

from __future__ import annotations

import datetime
import difflib
import math
import pathlib
import re
import tomllib
from collections.abc import Callable, Iterable, Sequence
from enum import Enum
from typing import Any, NoReturn, TypeVar

__all__ = [
    "ScenarioError",
    "FileProblem",
    "Doc",
    "LINE_BREAKS",
    "one_line",
    "format_key",
    "join_key",
    "type_name",
    "show_value",
    "got_value",
    "quote_text",
    "closest",
    "did_you_mean",
    "unknown_key",
    "core_reason",
    "read_text",
    "parse_toml",
    "toml_string",
    "toml_scalar",
    "toml_value",
]

_T = TypeVar("_T")
_BARE_KEY = re.compile(r"[A-Za-z0-9_-]+")
LINE_BREAKS = re.compile(r"[\x00-\x1f\x7f\x85\u2028\u2029]")
_TOML_POSITION = re.compile(r"\s*\(at line (\d+), column (\d+)\)\s*$")
_TOML_AT_END = re.compile(r"\s*\(at end of document\)\s*$")
_OWNER_FIELD = re.compile(r"^[A-Z][A-Za-z]*\.[a-z_][a-z0-9_]* ")


class ScenarioError(ValueError):
    """A problem with a scenario file: one line, ``"<file>: <key path>: <reason>"``."""


# --------------------------------------------------------------------------------------------
# messages


def one_line(text: str) -> str:
    """Escape control characters and line breaks, so a message is exactly one line.

    Parameters
    ----------
    text : str
        The message.
    """
    return LINE_BREAKS.sub(lambda m: m.group().encode("unicode_escape").decode("ascii"), text)


def format_key(key: str) -> str:
    """A key as a message or a TOML file writes it: bare if it can be, else a quoted string.

    Parameters
    ----------
    key : str
        One key (not a dotted path).
    """
    return key if _BARE_KEY.fullmatch(key) else toml_string(key)


def join_key(path: str, key: str | int) -> str:
    """The key path of ``key`` inside ``path``: ``"a.b"``, ``"a[2]"``, ``'a."x y"'``.

    Parameters
    ----------
    path : str
        The parent's key path (``""`` for the document).
    key : str or int
        A table key, or an array index.
    """
    if isinstance(key, int):
        return f"{path}[{key}]"
    return f"{path}.{format_key(key)}" if path else format_key(key)


def type_name(value: object) -> str:
    """The TOML name of a value's type for messages (``"float"``, ``"table"``, ...).

    Parameters
    ----------
    value : object
        Any value of a parsed document (other objects give their Python type name).
    """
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


def show_value(value: object, limit: int = 60, depth: int = 0) -> str:
    """A short TOML-like rendering of a value for messages (at most ``limit`` characters).

    Parameters
    ----------
    value : object
        The value (arrays and tables show their first four entries, two levels deep).
    limit : int
        Longer renderings are cut, ending in ``...``.
    depth : int
        The nesting level (for the recursion).
    """
    if isinstance(value, (list, dict)):
        opening, closing = ("[", "]") if isinstance(value, list) else ("{", "}")
        if depth >= 2:
            return opening + "..." + closing
        if isinstance(value, list):
            items = [show_value(v, limit, depth + 1) for v in value[:4]]
        else:
            items = [f"{format_key(k)} = {show_value(v, limit, depth + 1)}" for k, v in list(value.items())[:4]]
        if len(value) > 4:
            items.append("...")
        text = opening + ", ".join(items) + closing
    elif isinstance(value, (bool, int, float, str)):
        text = toml_scalar(value)
    elif isinstance(value, (datetime.date, datetime.time)):
        text = value.isoformat()
    else:
        text = repr(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


def got_value(value: object) -> str:
    """``"got <value> (<type>)"``, the tail of a type message.

    Parameters
    ----------
    value : object
        The offending value.
    """
    return f"got {show_value(value)} ({type_name(value)})"


def quote_text(text: str) -> str:
    """``'text'`` for messages (a TOML basic string if it holds quotes or control characters).

    Parameters
    ----------
    text : str
        A name or a value.
    """
    if "'" in text or LINE_BREAKS.search(text):
        return toml_string(text)
    return f"'{text}'"


def closest(word: str, choices: Iterable[str]) -> str | None:
    """The closest of ``choices`` to ``word`` (difflib), if any is close.

    Parameters
    ----------
    word : str
        What the file gave.
    choices : iterable of str
        The names it could have meant (compared as given, then ignoring case).
    """
    choices = list(choices)
    match = difflib.get_close_matches(word, choices, n=1, cutoff=0.6)
    if match:
        return match[0]
    lowered = {c.lower(): c for c in choices}
    low = difflib.get_close_matches(word.lower(), list(lowered), n=1, cutoff=0.6)
    return lowered[low[0]] if low else None


def did_you_mean(word: str, choices: Iterable[str], fmt: str = "; did you mean {}?") -> str:
    """A suggestion for a misspelt name, or ``""`` when no choice is close.

    Parameters
    ----------
    word : str
        What the file gave.
    choices : iterable of str
        The names it could have meant.
    fmt : str
        The suggestion's text, ``{}`` standing for the quoted choice.
    """
    match = closest(word, choices)
    return fmt.format(quote_text(match)) if match is not None else ""


def unknown_key(key: str, allowed: Sequence[str]) -> str:
    """The reason for an unknown key: a suggestion, or the keys the table takes.

    Parameters
    ----------
    key : str
        The unknown key.
    allowed : sequence of str
        The keys of the table.
    """
    hint = did_you_mean(key, allowed)
    if hint:
        return "unknown key" + hint
    if not allowed:
        return "unknown key; this table takes no keys"
    return "unknown key; expected one of: " + ", ".join(sorted(allowed))


def core_reason(err: Exception, owner: str | None = None) -> str:
    """The message of a core ValueError, without its ``Owner.field`` prefix when redundant.

    Parameters
    ----------
    err : Exception
        The error of a core constructor.
    owner : str, optional
        The class name; its ``"<owner>.<field> "`` prefix is dropped (the key path says it).
    """
    msg = str(err) or type(err).__name__
    if owner is not None and msg.startswith(owner + "."):
        msg = _OWNER_FIELD.sub("", msg, count=1)
    return msg


class Doc:
    """The file being read: its name for messages.

    Parameters
    ----------
    source : str
        What to call the document in messages (a file name).
    """

    error: type[ValueError] = ScenarioError  # what ``fail`` raises (sweep files: their own)

    def __init__(self, source: str) -> None:
        self.source = source

    def fail(self, path: str, reason: str) -> NoReturn:
        """Raise :attr:`error` with one line ``"<source>: <path>: <reason>"``.

        Parameters
        ----------
        path : str
            The key path (``""``: the document as a whole).
        reason : str
            What is wrong.
        """
        where = f"{path}: " if path else ""
        raise self.error(one_line(f"{self.source}: {where}{reason}")) from None

    def make(self, path: str, factory: Callable[..., _T], *args: Any, **kwargs: Any) -> _T:
        """Call a core constructor; its ValueError becomes a failure at ``path``.

        Parameters
        ----------
        path : str
            The key path the constructed object comes from.
        factory : callable
            The constructor (a dataclass, or a classmethod such as ``Horizon.two_rate``).
        *args, **kwargs
            Its arguments.
        """
        try:
            return factory(*args, **kwargs)
        except ValueError as err:
            self.fail(path, core_reason(err))


# --------------------------------------------------------------------------------------------
# files and TOML text


class FileProblem(ValueError):
    """A file that cannot be read as text: ``"<path>: <reason>"`` (the caller adds its context)."""


def read_text(path: pathlib.Path, what: str) -> str:
    """The UTF-8 text of a file, or a :class:`FileProblem` saying why not.

    Parameters
    ----------
    path : pathlib.Path
        The file.
    what : str
        What the file should be, for the message about a directory (``"scenario file"``).

    Raises
    ------
    FileProblem
        ``"<path>: no such file"``, ``"is a directory, not a <what>"``, ``"cannot read (...)"``
        or ``"not UTF-8 text (byte <n>)"``.
    """
    if path.is_dir():
        raise FileProblem(f"{path}: is a directory, not a {what}")
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise FileProblem(f"{path}: no such file") from None
    except IsADirectoryError:
        raise FileProblem(f"{path}: is a directory, not a {what}") from None
    except OSError as err:
        raise FileProblem(f"{path}: cannot read ({err.strerror or err})") from None
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as err:
        raise FileProblem(f"{path}: not UTF-8 text (byte {err.start})") from None

def parse_toml(doc: Doc, text: str) -> dict[str, Any]:
    """Parse TOML text; a syntax error fails at its line (``"<file>: line 3: invalid TOML (...)"``).

    Parameters
    ----------
    doc : Doc
        The document (for the message).
    text : str
        The TOML text (without a byte-order mark).
    """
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


def toml_string(text: str) -> str:
    """``text`` as a TOML basic string (quoted, with escapes).

    Parameters
    ----------
    text : str
        Any string.
    """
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


def toml_scalar(value: bool | int | float | str) -> str:
    """A scalar as TOML writes it (``true``, ``3``, ``0.1``, ``inf``, ``"text"``).

    Parameters
    ----------
    value : bool, int, float or str
        The scalar; a float is written so that it reads back exactly.
    """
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
    return toml_string(value)


def toml_value(value: Any) -> str:
    """A value as inline TOML: scalars, arrays (lists, tuples), inline tables, enums by value.

    Parameters
    ----------
    value : object
        The value.
    """
    if isinstance(value, Enum):
        return toml_string(value.value)
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(toml_value(v) for v in value) + "]"
    if isinstance(value, dict):
        return "{" + ", ".join(f"{format_key(k)} = {toml_value(v)}" for k, v in value.items()) + "}"
    return toml_scalar(value)
