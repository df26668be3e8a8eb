"""Settings common to the QP backends (each maps them to its own).

Plain configuration: this module imports no solver, so a controller or scenario configuration
can hold it without loading one.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BackendSettings", "default_settings"]


@dataclass(frozen=True)
class BackendSettings:
    """Settings common to the backends (each maps them to its own)."""

    eps_abs: float = 1e-8
    eps_rel: float = 1e-9
    max_iter: int = 200
    time_limit: float | None = None  # [s]

    def __post_init__(self) -> None:
        for name in ("eps_abs", "eps_rel"):
            v = getattr(self, name)
            if not (isinstance(v, (int, float)) and 0 < v < 1):
                raise ValueError(f"BackendSettings.{name} must be in (0, 1), got {v!r}")
        if not isinstance(self.max_iter, int) or self.max_iter < 1:
            raise ValueError(f"BackendSettings.max_iter must be an integer >= 1, got {self.max_iter!r}")
        if self.time_limit is not None and not self.time_limit > 0:
            raise ValueError(f"BackendSettings.time_limit must be > 0 or None, got {self.time_limit!r}")


# Where a backend needs other settings than the interior-point ones: OSQP (first order) takes
# thousands of iterations to 1e-7 (docs/design.md, "Solvers").
_BACKEND_DEFAULTS = {"osqp": BackendSettings(eps_abs=1e-7, eps_rel=1e-7, max_iter=20000)}


def default_settings(backend: str) -> BackendSettings:
    """The settings a controller uses with ``backend`` unless it is given others.

    Parameters
    ----------
    backend : str
        A backend name (``"riccati"``, ``"piqp"``, ``"clarabel"``, ``"osqp"``); a name without
        settings of its own gets :class:`BackendSettings`' defaults.

    Returns
    -------
    BackendSettings
    """
    return _BACKEND_DEFAULTS.get(backend, BackendSettings()) if isinstance(backend, str) else BackendSettings()
