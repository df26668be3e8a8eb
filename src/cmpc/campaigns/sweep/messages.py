"""The errors of sweeps and how their messages show values.

A sweep file is read with the scenario loader's document helpers
(:class:`cmpc.scenarios.document.Doc`: ``"<file>: <key>: <reason>"`` on one line, suggestions
for misspelt names); this module adds the sweep's own error types and its rendering of values.
Sweep messages show a value the way Python writes it (``'cmpcc'``, ``[4.5, 5.5]``), as they
always have: scripts and tests match these messages.
"""

from __future__ import annotations

import json
import math

from cmpc.scenarios.document import Doc, ScenarioError, type_name

__all__ = ["SweepSpecError", "SweepOutputError", "SpecDoc", "show"]


class SweepSpecError(ScenarioError):
    """A problem with a sweep file: one line, ``"<file>: <key>: <reason>"``."""


class SweepOutputError(ValueError):
    """The output folder cannot be used (exists without --force/--resume, or another sweep's)."""


def show(value: object, limit: int = 60) -> str:
    """A short rendering of a value for sweep messages (at most ``limit`` characters).

    Parameters
    ----------
    value : object
        The value: booleans as ``true``/``false``, floats to 6 significant digits, arrays and
        tables as JSON, strings quoted as Python quotes them.
    limit : int
        Longer renderings are cut, ending in ``...``.
    """
    if isinstance(value, bool):
        text = "true" if value else "false"
    elif isinstance(value, float):
        text = f"{value:.6g}" if math.isfinite(value) else repr(value)
    elif isinstance(value, (dict, list)):
        text = json.dumps(value, default=str)
    else:
        text = repr(value) if isinstance(value, str) else str(value)
    return text if len(text) <= limit else text[: limit - 3] + "..."


class SpecDoc(Doc):
    """The sweep file being read: its name for messages; its failures are SweepSpecError.

    Parameters
    ----------
    source : str
        What to call the file in messages.
    """

    error = SweepSpecError

    def table(self, key: str, value: object) -> dict:
        """``value`` if it is a table, else a failure at ``key``.

        Parameters
        ----------
        key : str
            The key path of the value.
        value : object
            The parsed value.
        """
        if not isinstance(value, dict):
            self.fail(key, f"must be a table, got {show(value)} ({type_name(value)})")
        return value
