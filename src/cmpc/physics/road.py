"""The road: a centerline path with its edges and its friction surface.

Data flow: a scenario builds a :class:`Road`; the LTV model reads ``Path.curvature`` along the
horizon, the environment envelope reads :class:`RoadEdges`, the plant reads
:meth:`SurfaceMap.mu_at`. Path geometry (segments, projection) is in :mod:`cmpc.physics.path`.
This module knows no file formats and draws nothing.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from cmpc.checks import check_mu, check_number
from cmpc.physics.path import FloatArray, Path

__all__ = ["EdgeOverride", "FrictionPatch", "Road", "RoadEdges", "SurfaceMap"]


def _as_float_array(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


@dataclass(frozen=True)
class EdgeOverride:
    """Replaces one or both road edges over ``s_start <= s < s_end``.

    Parameters
    ----------
    s_start, s_end : float
        Progress interval [m], ``s_start < s_end``; may be infinite (open-ended), not NaN.
    left, right : float or None
        Lateral position of the replaced left/right edge [m]; None keeps that edge. At least
        one is given; if both are, ``right < left``.
    """

    s_start: float  # [m]
    s_end: float  # [m]
    left: float | None = None  # [m]
    right: float | None = None  # [m]

    def __post_init__(self) -> None:
        s_start = check_number("EdgeOverride", "s_start", self.s_start, allow_inf=True)
        s_end = check_number("EdgeOverride", "s_end", self.s_end, allow_inf=True)
        if not s_end > s_start:
            raise ValueError(
                f"EdgeOverride.s_end must be > EdgeOverride.s_start, got s_start={s_start}, "
                f"s_end={s_end}"
            )
        left = None if self.left is None else check_number("EdgeOverride", "left", self.left)
        right = None if self.right is None else check_number("EdgeOverride", "right", self.right)
        if left is None and right is None:
            raise ValueError(
                "EdgeOverride must replace at least one edge, got left=None, right=None"
            )
        if left is not None and right is not None and not right < left:
            raise ValueError(
                f"EdgeOverride.right must be < EdgeOverride.left, got right={right}, left={left}"
            )
        object.__setattr__(self, "s_start", s_start)
        object.__setattr__(self, "s_end", s_end)
        object.__setattr__(self, "left", left)
        object.__setattr__(self, "right", right)


@dataclass(frozen=True)
class RoadEdges:
    """Lateral positions of the road edges, piecewise constant in ``s``.

    Parameters
    ----------
    left : float
        ``e`` of the left edge [m].
    right : float
        ``e`` of the right edge [m], ``right < left``.
    overrides : tuple of EdgeOverride
        Local replacements; later overrides win where they overlap. The edges must not cross
        anywhere (checked on every interval the overrides create).
    """

    left: float = 3.0  # [m]
    right: float = -3.0  # [m]
    overrides: tuple[EdgeOverride, ...] = ()

    def __post_init__(self) -> None:
        left = check_number("RoadEdges", "left", self.left)
        right = check_number("RoadEdges", "right", self.right)
        if not right < left:
            raise ValueError(
                f"RoadEdges.right must be < RoadEdges.left, got right={right}, left={left}"
            )
        if isinstance(self.overrides, (str, bytes)) or not isinstance(self.overrides, Iterable):
            raise ValueError(
                f"RoadEdges.overrides must be a sequence of EdgeOverride, got {self.overrides!r}"
            )
        overrides = tuple(self.overrides)
        for i, ov in enumerate(overrides):
            if not isinstance(ov, EdgeOverride):
                raise ValueError(
                    f"RoadEdges.overrides[{i}] must be an EdgeOverride, got {ov!r}"
                )
        object.__setattr__(self, "left", left)
        object.__setattr__(self, "right", right)
        object.__setattr__(self, "overrides", overrides)
        if overrides:
            # Both edges are constant on [b_k, b_k+1) between sorted breakpoints b.
            b = np.unique([v for ov in overrides for v in (ov.s_start, ov.s_end)])
            b = b[np.isfinite(b)]
            lft, rgt = self.left_at(b), self.right_at(b)
            bad = ~(rgt < lft)
            if bad.any():
                k = int(np.argmax(bad))
                raise ValueError(
                    f"RoadEdges.overrides make the edges cross at s={b[k]}: "
                    f"right={rgt[k]}, left={lft[k]}"
                )

    def _edge_at(self, s: ArrayLike, which: str) -> FloatArray:
        s = _as_float_array(s)
        out = np.full(s.shape, getattr(self, which))
        for ov in self.overrides:
            value = getattr(ov, which)
            if value is not None:
                out[(s >= ov.s_start) & (s < ov.s_end)] = value
        out[np.isnan(s)] = np.nan
        return out

    def left_at(self, s: ArrayLike) -> FloatArray:
        """Left edge ``e`` [m] at progress ``s`` [m]; ndarray of the shape of ``s``."""
        return self._edge_at(s, "left")

    def right_at(self, s: ArrayLike) -> FloatArray:
        """Right edge ``e`` [m] at progress ``s`` [m]; ndarray of the shape of ``s``."""
        return self._edge_at(s, "right")

    def with_override(self, override: EdgeOverride) -> RoadEdges:
        """Return new edges with ``override`` appended (it wins over the existing ones)."""
        return replace(self, overrides=self.overrides + (override,))


# --------------------------------------------------------------------------------------------
# friction surface


@dataclass(frozen=True)
class FrictionPatch:
    """A region of different friction: ``s_start <= s < s_end`` and ``e_min <= e <= e_max``.

    Parameters
    ----------
    mu : float
        Friction coefficient in ``(0, 2]``.
    s_start, s_end : float
        Progress interval [m], ``s_start < s_end``; may be infinite, not NaN.
    e_min, e_max : float
        Lateral extent [m], ``e_min < e_max``; unbounded by default.
    """

    mu: float
    s_start: float  # [m]
    s_end: float  # [m]
    e_min: float = -math.inf  # [m]
    e_max: float = math.inf  # [m]

    def __post_init__(self) -> None:
        mu = check_mu("FrictionPatch", self.mu)
        s_start = check_number("FrictionPatch", "s_start", self.s_start, allow_inf=True)
        s_end = check_number("FrictionPatch", "s_end", self.s_end, allow_inf=True)
        if not s_end > s_start:
            raise ValueError(
                f"FrictionPatch.s_end must be > FrictionPatch.s_start, got s_start={s_start}, "
                f"s_end={s_end}"
            )
        e_min = check_number("FrictionPatch", "e_min", self.e_min, allow_inf=True)
        e_max = check_number("FrictionPatch", "e_max", self.e_max, allow_inf=True)
        if not e_max > e_min:
            raise ValueError(
                f"FrictionPatch.e_max must be > FrictionPatch.e_min, got e_min={e_min}, "
                f"e_max={e_max}"
            )
        for name, value in (("mu", mu), ("s_start", s_start), ("s_end", s_end),
                            ("e_min", e_min), ("e_max", e_max)):
            object.__setattr__(self, name, value)


@dataclass(frozen=True)
class SurfaceMap:
    """Tire-road friction over the road, in path coordinates.

    Parameters
    ----------
    mu : float
        Base friction coefficient everywhere, in ``(0, 2]``.
    patches : tuple of FrictionPatch
        Regions of different friction; later patches win where they overlap.
    """

    mu: float
    patches: tuple[FrictionPatch, ...] = ()

    def __post_init__(self) -> None:
        mu = check_mu("SurfaceMap", self.mu)
        if isinstance(self.patches, (str, bytes)) or not isinstance(self.patches, Iterable):
            raise ValueError(
                f"SurfaceMap.patches must be a sequence of FrictionPatch, got {self.patches!r}"
            )
        patches = tuple(self.patches)
        for i, p in enumerate(patches):
            if not isinstance(p, FrictionPatch):
                raise ValueError(f"SurfaceMap.patches[{i}] must be a FrictionPatch, got {p!r}")
        object.__setattr__(self, "mu", mu)
        object.__setattr__(self, "patches", patches)

    def mu_at(self, s: ArrayLike, e: ArrayLike) -> FloatArray:
        """Friction coefficient at path coordinates.

        Parameters
        ----------
        s, e : array_like, broadcastable
            Progress [m] and lateral offset [m].

        Returns
        -------
        ndarray, broadcast shape
            mu [-]; NaN where ``s`` or ``e`` is NaN.
        """
        s, e = np.broadcast_arrays(_as_float_array(s), _as_float_array(e))
        out = np.full(s.shape, self.mu)
        for p in self.patches:
            out[(s >= p.s_start) & (s < p.s_end) & (e >= p.e_min) & (e <= p.e_max)] = p.mu
        out[np.isnan(s) | np.isnan(e)] = np.nan
        return out

    def mu_point(self, s: float, e: float) -> float:
        """:meth:`mu_at` at one point, in plain floats (the plant asks twice per step).

        Parameters
        ----------
        s, e : float
            Progress [m] and lateral offset [m].

        Returns
        -------
        float
            mu [-]; NaN where ``s`` or ``e`` is NaN.
        """
        s, e = float(s), float(e)
        if s != s or e != e:
            return math.nan
        mu = self.mu
        for p in self.patches:
            if p.s_start <= s < p.s_end and p.e_min <= e <= p.e_max:
                mu = p.mu
        return float(mu)

    def with_patch(self, patch: FrictionPatch) -> SurfaceMap:
        """Return a new map with ``patch`` appended (it wins over the existing ones)."""
        return replace(self, patches=self.patches + (patch,))


# --------------------------------------------------------------------------------------------
# road


@dataclass(frozen=True)
class Road:
    """The road: centerline, edges and friction surface.

    Parameters
    ----------
    path : Path
    edges : RoadEdges
    surface : SurfaceMap
    """

    path: Path
    edges: RoadEdges
    surface: SurfaceMap

    def __post_init__(self) -> None:
        for name, cls in (("path", Path), ("edges", RoadEdges), ("surface", SurfaceMap)):
            value = getattr(self, name)
            if not isinstance(value, cls):
                raise ValueError(f"Road.{name} must be a {cls.__name__}, got {value!r}")

    def edge_excess(self, s: ArrayLike, e: ArrayLike, width: ArrayLike) -> FloatArray:
        """How far the vehicle body lies beyond a road edge.

        Parameters
        ----------
        s, e : array_like, broadcastable
            Progress [m] and lateral offset of the CG [m].
        width : array_like, broadcastable
            Body width [m], finite and >= 0; the body spans ``e +- width/2``.

        Returns
        -------
        ndarray, broadcast shape
            ``max(e + width/2 - left(s), right(s) - (e - width/2), 0)`` [m].
        """
        w = _as_float_array(width)
        if not np.all(np.isfinite(w) & (w >= 0.0)):
            raise ValueError(f"width must be finite and >= 0, got {width!r}")
        e = _as_float_array(e)
        half = 0.5 * w
        over_left = e + half - self.edges.left_at(s)
        over_right = self.edges.right_at(s) - (e - half)
        return np.maximum(np.maximum(over_left, over_right), 0.0)
