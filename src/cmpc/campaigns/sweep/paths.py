"""Key paths into a scenario document: ``"surface.patches[0].mu"``, read, written and applied.

A key of a sweep file names one value of the base scenario document: names joined by ``.``,
array entries as ``[i]``. A missing table on the way is created; an array entry must exist in
the base.
"""

from __future__ import annotations

import copy
import re
from collections.abc import Sequence
from typing import Any

from cmpc.campaigns.sweep.messages import show
from cmpc.scenarios.document import type_name

__all__ = ["parse_path", "format_path", "apply_path"]

_PATH_PIECE = re.compile(r"([A-Za-z0-9_-]+)((?:\[[0-9]+\])*)")
_INDEX = re.compile(r"\[([0-9]+)\]")


def parse_path(text: str) -> tuple[str | int, ...]:
    """``"surface.patches[0].mu"`` -> ``("surface", "patches", 0, "mu")``.

    Parameters
    ----------
    text : str
        A key path: names joined by ``.``, array entries as ``[i]``.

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
            raise ValueError(f"not a key path (names joined by '.', array entries as [i]), got {show(text)}")
        parts.append(m.group(1))
        parts.extend(int(i) for i in _INDEX.findall(m.group(2)))
    return tuple(parts)


def format_path(path: Sequence[str | int]) -> str:
    """The text of a key path: ``("surface", "patches", 0, "mu")`` -> ``"surface.patches[0].mu"``.

    Parameters
    ----------
    path : sequence of str and int
        Names and array indices, as :func:`parse_path` gives them.
    """
    out = ""
    for part in path:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else part)
    return out


def apply_path(doc: dict, path: tuple[str | int, ...], value: Any) -> None:
    """Set ``doc[path] = value`` in place (a copy of ``value``); missing tables on the way are created.

    Parameters
    ----------
    doc : dict
        A scenario document.
    path : tuple of str and int
        Where to set (:func:`parse_path`).
    value : object
        What to set.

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
                raise ValueError(f"{here} is not an array in the base scenario ({type_name(node)})")
            if not 0 <= part < len(node):
                raise ValueError(f"{here} has {len(node)} entries in the base scenario, no [{part}]")
        else:
            if not isinstance(node, dict):
                raise ValueError(f"{here} is not a table in the base scenario ({type_name(node)})")
            if not last and part not in node:
                if isinstance(path[depth + 1], int):
                    raise ValueError(f"{format_path(path[: depth + 1])} is not in the base scenario "
                                     "(an array entry [i] needs the array)")
                node[part] = {}
        if last:
            node[part] = copy.deepcopy(value)
        else:
            node = node[part]
