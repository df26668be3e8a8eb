"""Scenario files (TOML) and the built-in scenarios shipped with cmpc.

>>> from cmpc import scenarios
>>> scenarios.builtin_names()[:3]
['ice_turn', 'ice_turn_fast', 'ice_unknown']
>>> sc = scenarios.load("ice_turn")          # a built-in name, or a path to a .toml file
>>> sc.road.surface.patches[0].mu
0.1

:func:`from_dict` builds a scenario from an already-parsed document (the ``dict`` of
:func:`tomllib.loads`, e.g. with some values changed by a parameter sweep) with the same checks.

Every problem with a file raises :class:`ScenarioError` (a ``ValueError``) with one line
``"<file>: <key path>: <reason>"``. The schema is documented in :mod:`cmpc.scenarios.loader`.
"""

from cmpc.scenarios.loader import (
    ScenarioError,
    builtin_names,
    builtin_path,
    builtin_text,
    dumps,
    from_dict,
    load,
    loads,
)

__all__ = ["ScenarioError", "load", "loads", "from_dict", "dumps", "builtin_names", "builtin_path",
           "builtin_text"]
