"""The registry of QP backends: which are installed, which is the default, and making one.

Probing asks the import system where a package is (``importlib.util.find_spec``) without
loading it, so the configuration and scenario floors can name and check backends without
importing any solver.
"""

from __future__ import annotations

import importlib
import importlib.util
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    from cmpc.solvers.base import QPBackend

__all__ = ["DEFAULT_BACKEND", "REFERENCE_BACKEND", "available_backends", "make_backend", "register_backend"]

REFERENCE_BACKEND = "clarabel"


@dataclass(frozen=True)
class _Entry:
    module: str  # module that defines the backend class
    cls: str
    requires: str  # the solver package that must import


_REGISTRY: dict[str, "_Entry | Callable[..., QPBackend]"] = {
    "piqp": _Entry("cmpc.solvers.piqp_backend", "PiqpBackend", "piqp"),
    "clarabel": _Entry("cmpc.solvers.clarabel_backend", "ClarabelBackend", "clarabel"),
    "osqp": _Entry("cmpc.solvers.osqp_backend", "OsqpBackend", "osqp"),
    # cmpc's own tree-structured solver; needs the C extension built by the package install.
    "riccati": _Entry("cmpc.solvers.riccati_backend", "RiccatiBackend", "cmpc.solvers._treeqp"),
}


def register_backend(name: str, factory: Callable[..., QPBackend]) -> None:
    """Make a user-supplied backend available under ``name``.

    Parameters
    ----------
    name : str
        The name a scenario's ``[controller] backend`` or ``make_backend`` uses.
    factory : callable
        ``factory(**kwargs) -> QPBackend``; ``make_backend`` passes its keyword arguments
        (``settings=``) on.
    """
    if not isinstance(name, str) or not name:
        raise ValueError(f"backend name must be a non-empty string, got {name!r}")
    _REGISTRY[name] = factory


def _importable(module: str) -> bool:
    """True if ``module`` is installed (found, not loaded)."""
    try:
        return importlib.util.find_spec(module) is not None
    except (ImportError, ValueError):  # a missing parent package
        return False


# cmpc's tree-structured solver when its C extension is built (the package install builds it
# where a C compiler is available): measured side by side by ``cmpc bench``, it solves the CMPC
# QP of the reference scenario about 1.6x faster than PIQP's sparse solver. PIQP otherwise.
DEFAULT_BACKEND = "riccati" if _importable("cmpc.solvers._treeqp") else "piqp"


def available_backends() -> list[str]:
    """Names of the backends whose solver package is installed."""
    out = []
    for name, entry in _REGISTRY.items():
        if not isinstance(entry, _Entry) or _importable(entry.requires):
            out.append(name)
    return out


def make_backend(name: str = DEFAULT_BACKEND, **kwargs) -> QPBackend:
    """A new backend instance; ``kwargs`` go to its constructor (e.g. ``settings=``)."""
    if name not in _REGISTRY:
        raise ValueError(f"unknown QP backend {name!r}; known: {sorted(_REGISTRY)}")
    entry = _REGISTRY[name]
    if not isinstance(entry, _Entry):
        return entry(**kwargs)
    if not _importable(entry.requires):
        raise ValueError(
            f"QP backend {name!r} needs the package {entry.requires!r}, which is not installed"
        )
    try:
        module = importlib.import_module(entry.module)
    except ImportError as err:
        raise ValueError(f"QP backend {name!r} is installed but does not import: {err}") from None
    return getattr(module, entry.cls)(**kwargs)
