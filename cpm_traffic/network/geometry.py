"""Polyline helpers shared by the network builders and their tests.

Kept dependency-light (numpy + shapely) because both the converter (geometry
fidelity) and the grid generator (curvature the 1:18 cars can follow) check
SUMO lane shapes against these numbers.
"""

from __future__ import annotations

import numpy as np
from shapely.geometry import LineString, Point

__all__ = [
    "as_array",
    "arc_length",
    "resample",
    "curvature",
    "max_curvature",
    "directed_distance",
    "polyline_distance",
    "centre_line",
]


def as_array(polyline) -> np.ndarray:
    """Return an (n, 2) float array from a sequence of (x, y) (extra coords dropped)."""
    arr = np.asarray(polyline, dtype=float)
    if arr.ndim != 2 or arr.shape[1] < 2:
        raise ValueError(f"polyline must be a sequence of (x, y), got shape {arr.shape}")
    return arr[:, :2]


def arc_length(polyline) -> np.ndarray:
    """Cumulative arc length at each vertex (starts at 0)."""
    p = as_array(polyline)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])


def resample(polyline, step: float | None = None, n: int | None = None) -> np.ndarray:
    """Resample at equal arc-length spacing (``step`` metres, or ``n`` points).

    Equal spacing makes finite-difference curvature meaningful and lets two
    bounds with different vertex counts be averaged point by point.
    """
    p = as_array(polyline)
    s = arc_length(p)
    keep = np.concatenate([[True], np.diff(s) > 1e-12])
    p, s = p[keep], s[keep]
    total = s[-1]
    if n is None:
        if step is None or step <= 0:
            raise ValueError("give a positive step or a point count n")
        n = max(2, int(np.ceil(total / step)) + 1)
    if len(p) < 2 or total == 0.0:
        return np.repeat(p[:1], max(n, 1), axis=0)
    t = np.linspace(0.0, total, n)
    return np.column_stack([np.interp(t, s, p[:, 0]), np.interp(t, s, p[:, 1])])


def curvature(polyline, step: float = 0.02, smooth: float = 0.0) -> np.ndarray:
    """Signed curvature (1/m) at interior points of the polyline resampled at ``step``.

    ``smooth`` (metres) averages the resampled points with triangular weights over +-smooth
    first: netconvert joins straight pieces with corners that
    a car rounds anyway, and a light smoothing measures the path a car would
    really drive instead of the polyline's kinks.
    """
    p = resample(polyline, step=step)
    if smooth > 0:
        k = int(round(smooth / step)) | 1  # odd window, centred
        if k >= 3 and len(p) >= 3:
            kern = np.convolve(np.ones(k), np.ones(k)) / k**2  # triangle: no ripple from vertex spacing
            h = len(kern) // 2
            # extend along the end tangents so the ends are neither pulled in nor bent
            ramp = np.arange(1, h + 1)[:, None]
            head = p[0] - ramp[::-1] * (p[1] - p[0])
            tail = p[-1] + ramp * (p[-1] - p[-2])
            q = np.vstack([head, p, tail])
            p = np.column_stack([np.convolve(q[:, i], kern, mode="valid") for i in (0, 1)])
    if len(p) < 3:
        return np.zeros(0)
    d1 = np.gradient(p, axis=0)
    d2 = np.gradient(d1, axis=0)
    num = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    den = np.hypot(d1[:, 0], d1[:, 1]) ** 3
    with np.errstate(divide="ignore", invalid="ignore"):
        kappa = np.where(den > 0, num / den, 0.0)
    return kappa[1:-1]


def max_curvature(polyline, step: float = 0.01, smooth: float = 0.15) -> float:
    """Largest |curvature| (1/m) along the polyline after a light smoothing.

    The CPM Lab cars steer up to about 4/m; paths must stay below about 3/m
    (see ``cpm_lab_reference.md`` section 6). The default smoothing window is
    the cars' wheelbase (0.15 m): a car cannot resolve kinks shorter than that,
    and netconvert keeps lane vertices at least 0.1 m apart.
    """
    k = curvature(polyline, step=step, smooth=smooth)
    return float(np.max(np.abs(k))) if k.size else 0.0


def directed_distance(a, b, step: float = 0.005) -> float:
    """Max over points of ``a`` (densified every ``step``) of the distance to polyline ``b``."""
    pa = resample(a, step=step)
    lb = LineString(as_array(b)) if len(as_array(b)) > 1 else Point(as_array(b)[0])
    return float(max(lb.distance(Point(x, y)) for x, y in pa))


def polyline_distance(a, b, step: float = 0.005) -> float:
    """Symmetric Hausdorff-like distance between two polylines (both directions, densified).

    shapely's ``hausdorff_distance`` only looks at vertices; densifying both
    ways catches a long straight segment that cuts a corner.
    """
    return max(directed_distance(a, b, step), directed_distance(b, a, step))


def centre_line(left, right, n: int | None = None) -> np.ndarray:
    """Centre line of a lane from its two bounds: both resampled to ``n`` points, averaged."""
    left, right = as_array(left), as_array(right)
    n = n or max(len(left), len(right), 2)
    return (resample(left, n=n) + resample(right, n=n)) / 2.0
