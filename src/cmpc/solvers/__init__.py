"""QP solver backends behind one protocol (:mod:`~cmpc.solvers.base`), and a registry of the
installed ones (:mod:`~cmpc.solvers.registry`).

``make_backend("piqp")`` returns a ready backend; ``available_backends()`` lists the names whose
solver package is installed. The default is chosen by measurement (``cmpc bench``).
"""

from cmpc.solvers.base import QPBackend, SolveResult, SolveStatus
from cmpc.solvers.registry import (
    DEFAULT_BACKEND,
    REFERENCE_BACKEND,
    available_backends,
    make_backend,
    register_backend,
)
from cmpc.solvers.settings import BackendSettings

__all__ = [
    "BackendSettings",
    "QPBackend",
    "SolveResult",
    "SolveStatus",
    "DEFAULT_BACKEND",
    "REFERENCE_BACKEND",
    "available_backends",
    "make_backend",
    "register_backend",
]
