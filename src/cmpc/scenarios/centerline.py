"""Fitting a polyline centerline with a chain of clothoids (docs/design.md, "CommonRoad").

Used by the CommonRoad reader (:mod:`cmpc.scenarios.commonroad`); it needs only numpy and scipy.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.optimize import least_squares

from cmpc.physics.path import Arc, Clothoid, Path, Straight

__all__ = ["fit_centerline", "resample", "KNOT_SPACING", "SAMPLE_SPACING", "SMOOTHING", "MIN_LENGTH"]

KNOT_SPACING = 4.0  # [m] target distance between the fit's curvature knots
SAMPLE_SPACING = 0.25  # [m] the centerline is resampled at this arc length for the fit
SMOOTHING = 3.0  # [m^2] weight of the knot curvatures' squared second difference in the fit
MIN_LENGTH = 5.0  # [m] shortest centerline the fit takes


def resample(points: np.ndarray, spacing: float) -> tuple[np.ndarray, np.ndarray]:
    """Points every ``spacing`` of chord length along a polyline, and their chord length from the start.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        The polyline [m]; repeated vertices are dropped.
    spacing : float
        Target distance between the points [m].
    """
    d = np.hypot(*np.diff(points, axis=0).T)
    keep = np.concatenate([[True], d > 1e-9])
    points = points[keep]
    t = np.concatenate([[0.0], np.cumsum(d[d > 1e-9])])
    n = max(2, int(math.ceil(t[-1] / spacing)) + 1)
    s = np.linspace(0.0, t[-1], n)
    return np.column_stack([np.interp(s, t, points[:, 0]), np.interp(s, t, points[:, 1])]), s


def _integrate(params: np.ndarray, s: np.ndarray, knots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Heading and position at ``s`` of the curve with ``[x0, y0, psi0, kappa at the knots]``."""
    x0, y0, psi0, k = params[0], params[1], params[2], params[3:]
    kappa = np.interp(s, knots, k)
    ds = np.diff(s)
    psi = psi0 + np.concatenate([[0.0], np.cumsum(0.5 * (kappa[1:] + kappa[:-1]) * ds)])
    # position: midpoint heading per sample step (second order; the Path is exact afterwards)
    mid = 0.5 * (psi[1:] + psi[:-1])
    x = x0 + np.concatenate([[0.0], np.cumsum(np.cos(mid) * ds)])
    y = y0 + np.concatenate([[0.0], np.cumsum(np.sin(mid) * ds)])
    return psi, x, y


def _merged(segments: list) -> list:
    """Neighbouring straights, and arcs of one curvature, joined into one segment each."""
    out = [segments[0]]
    for seg in segments[1:]:
        last = out[-1]
        if isinstance(seg, Straight) and isinstance(last, Straight):
            out[-1] = Straight(last.length + seg.length)
        elif isinstance(seg, Arc) and isinstance(last, Arc) and seg.radius == last.radius:
            out[-1] = Arc(last.radius, last.angle + seg.angle)
        else:
            out.append(seg)
    return out


def fit_centerline(points: np.ndarray, knot_spacing: float = KNOT_SPACING) -> tuple[Path, float]:
    """A cmpc path through a polyline: a chain of clothoids, curvature continuous.

    The curvature is piecewise linear in arc length between knots about ``knot_spacing`` apart
    (so the path is a chain of clothoids, with arcs and straights where the knots agree); its
    knot values, the start point and the start heading minimize the squared distance of the
    path from the polyline resampled every ``SAMPLE_SPACING``, plus ``SMOOTHING`` times the squared
    second difference of the knot curvatures.

    Parameters
    ----------
    points : ndarray, shape (n, 2)
        The centerline's vertices in driving order [m], n >= 2.
    knot_spacing : float
        Target knot distance [m], > 0.

    Returns
    -------
    path : Path
    max_error : float
        Largest distance [m] of a resampled polyline point from the path.
    """
    points = np.asarray(points, dtype=float)
    if points.ndim != 2 or points.shape[1] != 2 or len(points) < 2 or not np.all(np.isfinite(points)):
        raise ValueError(f"fit_centerline needs an (n, 2) array of finite points, n >= 2, got shape {points.shape}")
    if not knot_spacing > 0:
        raise ValueError(f"fit_centerline: knot_spacing must be > 0 m, got {knot_spacing!r}")
    xy, s = resample(points, SAMPLE_SPACING)
    length = float(s[-1])
    if length < MIN_LENGTH:
        raise ValueError(f"the centerline is {length:.2f} m long, shorter than {MIN_LENGTH:g} m")
    n = max(1, int(round(length / knot_spacing)))
    knots = np.linspace(0.0, length, n + 1)
    # start: a linear fit of the heading, psi(s) = psi0 + integral of the piecewise-linear
    # curvature, to the headings of the original chords at their midpoints (exact on an arc)
    keep = np.concatenate([[True], np.hypot(*np.diff(points, axis=0).T) > 1e-9])
    v = points[keep]
    chords = np.diff(v, axis=0)
    c_len = np.hypot(*chords.T)
    c_mid = np.concatenate([[0.0], np.cumsum(c_len)])[:-1] + 0.5 * c_len
    c_mid *= length / max(float(np.sum(c_len)), 1e-12)
    c_psi = np.unwrap(np.arctan2(chords[:, 1], chords[:, 0]))
    hats = np.eye(n + 1)
    basis = np.empty((len(s), n + 1))
    for j in range(n + 1):  # integral of the j-th hat function over [0, s]
        kj = np.interp(s, knots, hats[j])
        basis[:, j] = np.concatenate([[0.0], np.cumsum(0.5 * (kj[1:] + kj[:-1]) * np.diff(s))])
    a = np.column_stack([np.ones(len(c_mid)), np.array([np.interp(c_mid, s, basis[:, j]) for j in range(n + 1)]).T])
    w = math.sqrt(SMOOTHING)
    d2 = np.zeros((max(0, n - 1), n + 2))
    for i in range(n - 1):
        d2[i, i + 1:i + 4] = (w, -2 * w, w)
    sol0 = np.linalg.lstsq(np.vstack([a, d2]), np.concatenate([c_psi, np.zeros(len(d2))]), rcond=None)[0]
    p0 = np.concatenate([[xy[0, 0], xy[0, 1], sol0[0]], sol0[1:]])
    w = math.sqrt(SMOOTHING)

    def residual(p: np.ndarray) -> np.ndarray:
        _, x, y = _integrate(p, s, knots)
        k = p[3:]
        smooth = w * np.diff(k, 2) if len(k) > 2 else np.zeros(0)
        return np.concatenate([x - xy[:, 0], y - xy[:, 1], smooth])

    sol = least_squares(residual, p0, method="lm", max_nfev=100 * len(p0))
    p = sol.x
    x0, y0, psi0, k = float(p[0]), float(p[1]), float(p[2]), p[3:]
    segments = []
    for i in range(n):
        ka, kb, h = float(k[i]), float(k[i + 1]), float(knots[i + 1] - knots[i])
        if abs(ka) < 1e-9 and abs(kb) < 1e-9:
            segments.append(Straight(h))
        elif ka == kb:
            segments.append(Arc(1.0 / ka, abs(ka) * h))
        else:
            segments.append(Clothoid(h, ka, kb))
    path = Path(_merged(segments), x0, y0, psi0)
    px, py = path.position(s)
    return path, float(np.max(np.hypot(px - xy[:, 0], py - xy[:, 1])))
