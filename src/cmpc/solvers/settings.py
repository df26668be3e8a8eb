"""Settings common to the QP backends (each maps them to its own).

Plain configuration: this module imports no solver, so a controller or scenario configuration
can hold it without loading one.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["BackendSettings"]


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
