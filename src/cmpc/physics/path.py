"""The centerline path: a chain of straights, circular arcs and clothoids, and its projection.

Conventions (docs/design.md, "Conventions"): SI units; global frame ``(x, y)`` [m] with heading
``psi`` [rad] counter-clockwise from the x axis; path coordinates ``(s, e)`` with progress ``s``
[m] along the centerline and lateral offset ``e`` [m] positive to the LEFT; curvature ``kappa``
[1/m] positive for LEFT turns. A clothoid's curvature is linear in arc length.

Outside ``[0, length]`` the path continues as a straight tangent line (``kappa = 0``) from the
end, and backwards from the start, so every ``s`` is valid (MPC horizons run past the end).
Curvature is right-continuous: at a joint it takes the value of the segment that starts there.

This module knows no file formats and draws nothing; :mod:`cmpc.physics.road` adds the edges
and the friction surface.
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from cmpc.checks import check_number

__all__ = ["Arc", "Clothoid", "Path", "Segment", "Straight", "FloatArray"]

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
        length = check_number("Straight", "length", self.length)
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
        radius = check_number("Arc", "radius", self.radius)
        if radius == 0.0:
            raise ValueError(f"Arc.radius must be nonzero, got {radius}")
        angle = check_number("Arc", "angle", self.angle)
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
        length = check_number("Clothoid", "length", self.length)
        if length <= 0.0:
            raise ValueError(f"Clothoid.length must be > 0, got {length}")
        object.__setattr__(self, "length", length)
        object.__setattr__(self, "kappa_start", check_number("Clothoid", "kappa_start", self.kappa_start))
        object.__setattr__(self, "kappa_end", check_number("Clothoid", "kappa_end", self.kappa_end))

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
        self.x0 = check_number("Path", "x0", x0)
        self.y0 = check_number("Path", "y0", y0)
        self.heading0 = check_number("Path", "heading0", heading0)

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

    def curvature_pieces(self) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
        """The tables behind :meth:`curvature`, for code that evaluates it elsewhere (the plant's C step).

        Returns
        -------
        tuple of ndarray
            ``(knots, k0, sig, s0)``, read-only: with ``i = searchsorted(knots, s, "right")``,
            ``kappa(s) = k0[i] + sig[i] (s - s0[i])``; ``knots`` has one entry fewer than the others.
        """
        return self._knots, self._k0, self._sig, self._s0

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
