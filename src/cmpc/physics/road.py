"""Road geometry: the centerline path, the road edges and the friction surface.

The centerline is a chain of straights, circular arcs and clothoids (curvature linear in arc
length). Conventions (SPEC §1): SI units; global frame ``(x, y)`` [m] with heading ``psi`` [rad]
counter-clockwise from the x axis; path coordinates ``(s, e)`` with progress ``s`` [m] along the
centerline and lateral offset ``e`` [m] positive to the LEFT; curvature ``kappa`` [1/m] positive
for LEFT turns.

Outside ``[0, length]`` the path continues as a straight tangent line (``kappa = 0``) from the
end, and backwards from the start, so every ``s`` is valid (MPC horizons run past the end).
Curvature is right-continuous: at a joint it takes the value of the segment that starts there.

Data flow: a scenario builds a :class:`Road`; the LTV model reads ``Path.curvature`` along the
horizon, the environment envelope reads ``RoadEdges``, the plant reads ``SurfaceMap.mu_at``.
This module knows no file formats and draws nothing.
"""

from __future__ import annotations

import math
import numbers
from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

__all__ = [
    "Arc",
    "Clothoid",
    "EdgeOverride",
    "FrictionPatch",
    "Path",
    "Road",
    "RoadEdges",
    "Segment",
    "Straight",
    "SurfaceMap",
]

FloatArray = NDArray[np.float64]

# Clothoids are split into pieces that turn at most this much [rad]; on such a piece a
# 12-node Gauss-Legendre rule integrates (cos psi, sin psi) to round-off (error ~ 0.5^24/24!).
_MAX_PIECE_TURN = 0.5
_GL_NODES, _GL_WEIGHTS = np.polynomial.legendre.leggauss(12)
_GL_U = 0.5 * (_GL_NODES + 1.0)  # nodes mapped to [0, 1]
_GL_W = 0.5 * _GL_WEIGHTS  # weights for [0, 1]
_GL_U.setflags(write=False)
_GL_W.setflags(write=False)

# Projection (to_path): the seed grid's spacing [m] and turn per grid step [rad].
_GRID_MAX_STEP = 1.0
_GRID_MAX_TURN = 0.1
_NEWTON_MAX_ITER = 60
_NEWTON_TOL = 1e-11  # [m] step size at which the projection is converged


# --------------------------------------------------------------------------------------------
# validation helpers


def _real(owner: str, name: str, value: object, *, allow_inf: bool = False) -> float:
    """Return ``value`` as a float, or raise ValueError naming ``owner.name`` and the value."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{owner}.{name} must be a real number, got {value!r}")
    v = float(value)
    if math.isnan(v):
        raise ValueError(f"{owner}.{name} must not be NaN, got {v}")
    if not allow_inf and math.isinf(v):
        raise ValueError(f"{owner}.{name} must be finite, got {v}")
    return v


def _mu(owner: str, value: object) -> float:
    mu = _real(owner, "mu", value)
    if not 0.0 < mu <= 2.0:
        raise ValueError(f"{owner}.mu must be in (0, 2], got {mu}")
    return mu


def _as_float_array(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# segments


@dataclass(frozen=True)
class Straight:
    """A straight line segment.

    Parameters
    ----------
    length : float
        Arc length [m], finite and > 0.
    """

    length: float  # [m]

    def __post_init__(self) -> None:
        length = _real("Straight", "length", self.length)
        if length <= 0.0:
            raise ValueError(f"Straight.length must be > 0, got {length}")
        object.__setattr__(self, "length", length)

    @property
    def kappa_start(self) -> float:
        """Curvature at the segment start [1/m] (always 0)."""
        return 0.0

    @property
    def kappa_end(self) -> float:
        """Curvature at the segment end [1/m] (always 0)."""
        return 0.0


@dataclass(frozen=True)
class Arc:
    """A circular arc of constant curvature ``kappa = 1/radius``.

    Parameters
    ----------
    radius : float
        Signed radius [m]: > 0 turns LEFT, < 0 turns RIGHT; finite and nonzero.
    angle : float
        Magnitude of the turned angle [rad], finite and > 0 (may exceed 2 pi).
    """

    radius: float  # [m], signed: > 0 left turn
    angle: float  # [rad], > 0

    def __post_init__(self) -> None:
        radius = _real("Arc", "radius", self.radius)
        if radius == 0.0:
            raise ValueError(f"Arc.radius must be nonzero, got {radius}")
        angle = _real("Arc", "angle", self.angle)
        if angle <= 0.0:
            raise ValueError(f"Arc.angle must be > 0 (the turned angle's magnitude), got {angle}")
        object.__setattr__(self, "radius", radius)
        object.__setattr__(self, "angle", angle)

    @property
    def length(self) -> float:
        """Arc length ``|radius| * angle`` [m]."""
        return abs(self.radius) * self.angle

    @property
    def kappa(self) -> float:
        """Curvature ``1/radius`` [1/m], positive for a left turn."""
        return 1.0 / self.radius

    @property
    def kappa_start(self) -> float:
        """Curvature at the segment start [1/m]."""
        return self.kappa

    @property
    def kappa_end(self) -> float:
        """Curvature at the segment end [1/m]."""
        return self.kappa


@dataclass(frozen=True)
class Clothoid:
    """A clothoid (Euler spiral): curvature linear in arc length over the segment.

    Parameters
    ----------
    length : float
        Arc length [m], finite and > 0.
    kappa_start, kappa_end : float
        Curvature at the start and at the end [1/m], finite, positive for left turns.
    """

    length: float  # [m]
    kappa_start: float  # [1/m]
    kappa_end: float  # [1/m]

    def __post_init__(self) -> None:
        length = _real("Clothoid", "length", self.length)
        if length <= 0.0:
            raise ValueError(f"Clothoid.length must be > 0, got {length}")
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "kappa_start", _real("Clothoid", "kappa_start", self.kappa_start))
        object.__setattr__(self, "kappa_end", _real("Clothoid", "kappa_end", self.kappa_end))

    @property
    def sharpness(self) -> float:
        """Curvature rate ``d kappa / d s`` [1/m^2]."""
        return (self.kappa_end - self.kappa_start) / self.length


Segment = Straight | Arc | Clothoid
_SEGMENT_TYPES = (Straight, Arc, Clothoid)


# --------------------------------------------------------------------------------------------
# path


def _chord_offset(
    psi0: FloatArray, k0: FloatArray, ds: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Exact displacement along a constant-curvature piece (straight or arc).

    The chord of an arc is ``ds * sin(h)/h`` long with direction ``psi0 + h``, ``h = k0 ds/2``;
    this form has no cancellation for small curvature and is exact for ``k0 = 0``.
    """
    half = 0.5 * k0 * ds
    zero = half == 0.0
    chord = ds * (np.sin(half) / np.where(zero, 1.0, half))
    chord = np.where(zero, ds, chord)
    mid = psi0 + half
    return chord * np.cos(mid), chord * np.sin(mid)


def _clothoid_offset(
    psi0: FloatArray, k0: FloatArray, sig: FloatArray, ds: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Displacement along a clothoid piece, ``int_0^ds (cos, sin)(psi0 + k0 t + sig t^2/2) dt``.

    All arguments are 1-D of the same shape ``(m,)``; the piece turns at most
    ``_MAX_PIECE_TURN`` so the fixed Gauss-Legendre rule is accurate to round-off.
    """
    t = ds[:, None] * _GL_U  # (m, n_gl)
    phi = psi0[:, None] + t * (k0[:, None] + 0.5 * sig[:, None] * t)
    return ds * (np.cos(phi) @ _GL_W), ds * (np.sin(phi) @ _GL_W)


class Path:
    """A centerline made of straights, arcs and clothoids, with tangent extensions.

    Parameters
    ----------
    segments : sequence of Straight, Arc or Clothoid
        The segments in driving order; at least one.
    x0, y0 : float
        Global position of the start [m].
    heading0 : float
        Global heading at the start [rad], counter-clockwise from the x axis.

    Attributes
    ----------
    segments : tuple of Segment
    length : float
        Total arc length [m].
    segment_starts : ndarray, shape (n_seg + 1,)
        ``s`` at each segment boundary [m]: ``0, ..., length`` (read-only).

    Notes
    -----
    Heading and position are closed-form for straights and arcs; clothoids are split into
    pieces turning at most 0.5 rad, each integrated with a 12-node Gauss-Legendre rule
    (accurate to ~1e-12 m). All evaluations are vectorized: one ``searchsorted`` over the piece
    boundaries, then per-piece formulas, no Python loop over points.
    """

    __slots__ = (
        "_grid_s",
        "_has_clothoid",
        "_is_clo",
        "_k0",
        "_knots",
        "_psi0",
        "_s0",
        "_sig",
        "_tree",
        "_x0",
        "_y0",
        "heading0",
        "length",
        "segment_starts",
        "segments",
        "x0",
        "y0",
    )

    def __init__(
        self,
        segments: Iterable[Segment],
        x0: float = 0.0,
        y0: float = 0.0,
        heading0: float = 0.0,
    ) -> None:
        if isinstance(segments, (str, bytes)) or not isinstance(segments, Iterable):
            raise ValueError(
                "Path.segments must be a sequence of Straight, Arc or Clothoid, "
                f"got {segments!r}"
            )
        segs = tuple(segments)
        if not segs:
            raise ValueError(f"Path.segments must contain at least one segment, got {segments!r}")
        for i, seg in enumerate(segs):
            if not isinstance(seg, _SEGMENT_TYPES):
                raise ValueError(
                    f"Path.segments[{i}] must be a Straight, Arc or Clothoid, "
                    f"got {seg!r} ({type(seg).__name__})"
                )
        self.segments: tuple[Segment, ...] = segs
        self.x0 = _real("Path", "x0", x0)
        self.y0 = _real("Path", "y0", y0)
        self.heading0 = _real("Path", "heading0", heading0)

        # Pieces: every straight and arc is one piece, a clothoid one or more. Each piece
        # stores its start (s, x, y, psi, kappa) and its curvature rate sigma [1/m^2].
        p_s, p_x, p_y, p_psi, p_k, p_sig, p_clo = [], [], [], [], [], [], []
        starts = [0.0]
        s_seg, x, y, psi_seg = 0.0, self.x0, self.y0, self.heading0
        for seg in segs:
            length, ks, ke = seg.length, seg.kappa_start, seg.kappa_end
            sig = (ke - ks) / length
            is_clo = sig != 0.0
            n = max(1, math.ceil(max(abs(ks), abs(ke)) * length / _MAX_PIECE_TURN)) if is_clo else 1
            for i in range(n):
                t0, t1 = length * i / n, length * (i + 1) / n
                k0 = ks + sig * t0
                psi = psi_seg + t0 * (ks + 0.5 * sig * t0)
                p_s.append(s_seg + t0)
                p_x.append(x)
                p_y.append(y)
                p_psi.append(psi)
                p_k.append(k0)
                p_sig.append(sig)
                p_clo.append(is_clo)
                a = np.array([psi]), np.array([k0]), np.array([t1 - t0])
                if is_clo:
                    dx, dy = _clothoid_offset(a[0], a[1], np.array([sig]), a[2])
                else:
                    dx, dy = _chord_offset(*a)
                x, y = x + float(dx[0]), y + float(dy[0])
            s_seg += length
            psi_seg += length * (ks + 0.5 * sig * length)
            starts.append(s_seg)
        self.length = s_seg
        self.segment_starts = np.array(starts)
        self.segment_starts.setflags(write=False)

        # Lookup: searchsorted(knots, s, 'right') is 0 before the start (backward extension),
        # i + 1 on piece i, n_pieces + 1 past the end (forward extension).
        self._knots = np.array(p_s + [s_seg])
        self._s0 = np.array([0.0] + p_s + [s_seg])
        self._x0 = np.array([self.x0] + p_x + [x])
        self._y0 = np.array([self.y0] + p_y + [y])
        self._psi0 = np.array([self.heading0] + p_psi + [psi_seg])
        self._k0 = np.array([0.0] + p_k + [0.0])
        self._sig = np.array([0.0] + p_sig + [0.0])
        self._is_clo = np.array([False] + p_clo + [False])
        self._has_clothoid = bool(self._is_clo.any())
        for arr in (self._knots, self._s0, self._x0, self._y0, self._psi0, self._k0, self._sig,
                    self._is_clo):
            arr.setflags(write=False)

        # Seed grid for the projection: fine enough that the nearest grid point lies in the
        # basin of the nearest centerline point.
        grid = []
        for i in range(len(p_s)):
            a, b = self._knots[i], self._knots[i + 1]
            kmax = max(abs(p_k[i]), abs(p_k[i] + p_sig[i] * (b - a)))
            step = _GRID_MAX_STEP if kmax == 0.0 else min(_GRID_MAX_STEP, _GRID_MAX_TURN / kmax)
            n = max(1, math.ceil((b - a) / step))
            grid.append(a + (b - a) * np.arange(n) / n)
        grid.append(np.array([s_seg]))
        self._grid_s = np.concatenate(grid)
        self._grid_s.setflags(write=False)
        gx, gy, _, _ = self._state(self._grid_s)
        self._tree = cKDTree(np.column_stack([gx, gy]))

    def __repr__(self) -> str:
        return (
            f"Path(segments={list(self.segments)!r}, x0={self.x0!r}, y0={self.y0!r}, "
            f"heading0={self.heading0!r})"
        )

    def _key(self) -> tuple:
        return (self.segments, self.x0, self.y0, self.heading0)

    def __eq__(self, other: object) -> bool:
        """Two paths are equal when built from the same segments and start pose."""
        if not isinstance(other, Path):
            return NotImplemented
        return self._key() == other._key()

    def __hash__(self) -> int:
        return hash(self._key())

    @property
    def min_radius(self) -> float:
        """Smallest radius of curvature over ``[0, length]`` [m] (inf for a straight path)."""
        kmax = max(max(abs(g.kappa_start), abs(g.kappa_end)) for g in self.segments)
        return math.inf if kmax == 0.0 else 1.0 / kmax

    # -- evaluation ----------------------------------------------------------------------------

    def _state(self, s: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """Centerline ``x, y`` [m], heading [rad] and curvature [1/m] at ``s`` (any shape)."""
        shape = s.shape
        s = s.reshape(-1)
        i = np.searchsorted(self._knots, s, side="right")
        ds = s - self._s0[i]
        k0, sig, psi0 = self._k0[i], self._sig[i], self._psi0[i]
        kappa = k0 + sig * ds
        psi = psi0 + ds * (k0 + 0.5 * sig * ds)
        dx, dy = _chord_offset(psi0, k0, ds)
        if self._has_clothoid:
            m = self._is_clo[i]
            if m.any():
                dx[m], dy[m] = _clothoid_offset(psi0[m], k0[m], sig[m], ds[m])
        x = self._x0[i] + dx
        y = self._y0[i] + dy
        return x.reshape(shape), y.reshape(shape), psi.reshape(shape), kappa.reshape(shape)

    def curvature(self, s: ArrayLike) -> FloatArray:
        """Curvature of the centerline.

        Parameters
        ----------
        s : array_like, any shape
            Progress along the path [m]; any value (straight extensions outside the path).

        Returns
        -------
        ndarray, same shape as ``s``
            ``kappa(s)`` [1/m], positive for left turns, right-continuous at joints.
        """
        s = _as_float_array(s)
        i = np.searchsorted(self._knots, s, side="right")
        return self._k0[i] + self._sig[i] * (s - self._s0[i])

    def heading(self, s: ArrayLike) -> FloatArray:
        """Global heading of the centerline, the exact integral of ``kappa``.

        Parameters
        ----------
        s : array_like, any shape
            Progress along the path [m].

        Returns
        -------
        ndarray, same shape as ``s``
            ``psi(s)`` [rad], continuous (not wrapped to ``(-pi, pi]``).
        """
        s = _as_float_array(s)
        i = np.searchsorted(self._knots, s, side="right")
        ds = s - self._s0[i]
        return self._psi0[i] + ds * (self._k0[i] + 0.5 * self._sig[i] * ds)

    def position(self, s: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Centerline position.

        Parameters
        ----------
        s : array_like, any shape
            Progress along the path [m].

        Returns
        -------
        x, y : ndarray, same shape as ``s``
            Global position of the centerline point [m].
        """
        x, y, _, _ = self._state(_as_float_array(s))
        return x, y

    def to_global(
        self, s: ArrayLike, e: ArrayLike, dpsi: ArrayLike | None = None
    ) -> tuple[FloatArray, FloatArray] | tuple[FloatArray, FloatArray, FloatArray]:
        """Map path coordinates to the global frame.

        Parameters
        ----------
        s, e : array_like, broadcastable
            Progress [m] and lateral offset [m] (positive left).
        dpsi : array_like, optional
            Heading error [rad] relative to the path, broadcastable with ``s`` and ``e``.

        Returns
        -------
        x, y : ndarray, broadcast shape
            ``x = xc(s) - e sin psi(s)``, ``y = yc(s) + e cos psi(s)`` [m].
        psi : ndarray, broadcast shape
            ``psi(s) + dpsi`` [rad]; returned only when ``dpsi`` is given.
        """
        s = _as_float_array(s)
        e = _as_float_array(e)
        xc, yc, psi, _ = self._state(s)
        x = xc - e * np.sin(psi)
        y = yc + e * np.cos(psi)
        if dpsi is None:
            return x, y
        dpsi = _as_float_array(dpsi)
        shape = np.broadcast_shapes(x.shape, dpsi.shape)
        return (np.broadcast_to(x, shape).copy(), np.broadcast_to(y, shape).copy(),
                np.broadcast_to(psi + dpsi, shape).copy())

    def to_path(self, x: ArrayLike, y: ArrayLike) -> tuple[FloatArray, FloatArray]:
        """Project global points onto the centerline (nearest point, tangent extensions included).

        Parameters
        ----------
        x, y : array_like, broadcastable
            Global position [m].

        Returns
        -------
        s, e : ndarray, broadcast shape
            Progress of the nearest centerline point [m] and signed lateral offset [m]
            (positive left); NaN for non-finite input. Inverts :meth:`to_global` to round-off
            where the nearest centerline point is unique, which holds for ``|e|`` below the
            smallest radius of curvature unless the path comes back near itself.

        Notes
        -----
        Seeds from the nearest point of a grid on the centerline (spacing <= 1 m and <= 0.1 rad
        of turn), then solves ``(p - c(s)) . t(s) = 0`` by Newton's method, safeguarded by
        bisection inside the bracket of the seed's neighbours.
        """
        xb, yb = np.broadcast_arrays(_as_float_array(x), _as_float_array(y))
        shape = xb.shape
        px, py = xb.ravel(), yb.ravel()
        s_out = np.full(px.shape, np.nan)
        e_out = np.full(px.shape, np.nan)
        ok = np.isfinite(px) & np.isfinite(py)
        if ok.any():
            s_out[ok], e_out[ok] = self._project(px[ok], py[ok])
        return s_out.reshape(shape), e_out.reshape(shape)

    def _residual(
        self, s: FloatArray, px: FloatArray, py: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Tangential offset ``f = (p - c(s)) . t``, normal offset ``e`` and ``kappa`` at ``s``."""
        xc, yc, psi, kappa = self._state(s)
        dx, dy = px - xc, py - yc
        c, sn = np.cos(psi), np.sin(psi)
        return dx * c + dy * sn, dy * c - dx * sn, kappa

    def _project(self, px: FloatArray, py: FloatArray) -> tuple[FloatArray, FloatArray]:
        grid = self._grid_s
        last = grid.size - 1
        _, j = self._tree.query(np.column_stack([px, py]))
        j = np.clip(np.asarray(j), 0, last)
        lo = grid[np.maximum(j - 1, 0)]
        hi = grid[np.minimum(j + 1, last)]
        f_lo, _, _ = self._residual(lo, px, py)
        f_hi, _, _ = self._residual(hi, px, py)
        s = grid[j].astype(np.float64)

        # f decreases through the foot point: f > 0 means the foot lies ahead of s.
        back = (j == 0) & (f_lo < 0.0)  # foot on the backward extension: s = f(0), exactly
        fwd = (j == last) & (f_hi > 0.0)  # foot on the forward extension
        bracketed = (f_lo >= 0.0) & (f_hi <= 0.0) & ~back & ~fwd
        s = np.where(back, f_lo, np.where(fwd, self.length + f_hi, s))
        lo = np.where(bracketed, lo, np.where(fwd, self.length, -np.inf))
        hi = np.where(bracketed, hi, np.where(back, 0.0, np.inf))

        for _ in range(_NEWTON_MAX_ITER):
            f, e, kappa = self._residual(s, px, py)
            lo = np.where(f > 0.0, np.maximum(lo, s), lo)
            hi = np.where(f < 0.0, np.minimum(hi, s), hi)
            slope = 1.0 - kappa * e  # -df/ds
            good = slope > 1e-9
            s_new = s + f / np.where(good, slope, 1.0)
            out = ~good | (s_new < lo) | (s_new > hi)
            finite = np.isfinite(lo) & np.isfinite(hi)
            s_new = np.where(out & finite, 0.5 * (lo + hi), np.clip(s_new, lo, hi))
            step = np.abs(s_new - s)
            s = s_new
            if step.max() < _NEWTON_TOL:
                break
        _, e, _ = self._residual(s, px, py)
        return s, e


# --------------------------------------------------------------------------------------------
# road edges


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
        s_start = _real("EdgeOverride", "s_start", self.s_start, allow_inf=True)
        s_end = _real("EdgeOverride", "s_end", self.s_end, allow_inf=True)
        if not s_end > s_start:
            raise ValueError(
                f"EdgeOverride.s_end must be > EdgeOverride.s_start, got s_start={s_start}, "
                f"s_end={s_end}"
            )
        left = None if self.left is None else _real("EdgeOverride", "left", self.left)
        right = None if self.right is None else _real("EdgeOverride", "right", self.right)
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
        left = _real("RoadEdges", "left", self.left)
        right = _real("RoadEdges", "right", self.right)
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
        mu = _mu("FrictionPatch", self.mu)
        s_start = _real("FrictionPatch", "s_start", self.s_start, allow_inf=True)
        s_end = _real("FrictionPatch", "s_end", self.s_end, allow_inf=True)
        if not s_end > s_start:
            raise ValueError(
                f"FrictionPatch.s_end must be > FrictionPatch.s_start, got s_start={s_start}, "
                f"s_end={s_end}"
            )
        e_min = _real("FrictionPatch", "e_min", self.e_min, allow_inf=True)
        e_max = _real("FrictionPatch", "e_max", self.e_max, allow_inf=True)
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
        mu = _mu("SurfaceMap", self.mu)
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
