"""scipy's modified Akima interpolation ("makima") of a lane context's polyline, as one compiled call.

Why: ``LaneGeometry`` resamples every new lane context's densified polyline on a 1 cm grid through
``scipy.interpolate.Akima1DInterpolator(u, pts, method="makima")``, and scipy's call costs ~300 us
of input checks and object set-up for a ~100-vertex polyline: ~10 % of a 1000-car loop, where cars
reach thousands of new contexts a minute. This is the same computation in the same order of IEEE
operations (``Akima1DInterpolator.__init__``'s slopes, ``CubicHermiteSpline``'s coefficients,
``PPoly``'s evaluation of ``c3 + c2 s + c1 s^2 + c0 s^3`` by powers of ``s``), so it gives scipy's
bits (``tests/test_akima.py`` compares them); scipy stays the reference and the fallback.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.kernels.jit import kernel

__all__ = ["makima"]

_BREAK_MULT = 1.0e-9  #: scipy's cut-off: a slope is set where f1 + f2 > 1e-9 max(f1 + f2)


@kernel("float64[:, :](float64[:], float64[:, :], float64[:])")
def _makima_kernel(x, y, xq):
    n, k = x.shape[0], y.shape[1]
    m = np.empty((n + 3, k))  # slopes between breakpoints, two more on each side
    for i in range(n - 1):
        d = x[i + 1] - x[i]
        for j in range(k):
            m[i + 2, j] = (y[i + 1, j] - y[i, j]) / d
    for j in range(k):
        m[1, j] = 2. * m[2, j] - m[3, j]
        m[0, j] = 2. * m[1, j] - m[2, j]
        m[n + 1, j] = 2. * m[n, j] - m[n - 1, j]
        m[n + 2, j] = 2. * m[n + 1, j] - m[n, j]
    t = np.empty((n, k))
    f2 = np.empty((n, k))
    f12 = np.empty((n, k))
    mmax = -np.inf
    nan = False
    for i in range(n):
        for j in range(k):
            t[i, j] = .5 * (m[i + 3, j] + m[i, j])
            f1 = abs(m[i + 3, j] - m[i + 2, j]) + 0.5 * abs(m[i + 3, j] + m[i + 2, j])
            b = abs(m[i + 1, j] - m[i, j]) + 0.5 * abs(m[i + 1, j] + m[i, j])
            f2[i, j] = b
            s = f1 + b
            f12[i, j] = s
            if s != s:
                nan = True
            elif s > mmax:
                mmax = s
    cut = _BREAK_MULT * (np.nan if nan else mmax)  # (numpy's max propagates NaN: nothing is then set)
    for i in range(n):
        for j in range(k):
            if f12[i, j] > cut:
                t[i, j] = m[i + 1, j] + ((f2[i, j] / f12[i, j]) * (m[i + 2, j] - m[i + 1, j]))
    # CubicHermiteSpline's coefficients of each interval
    c = np.empty((4, n - 1, k))
    for i in range(n - 1):
        dx = x[i + 1] - x[i]
        for j in range(k):
            slope = (y[i + 1, j] - y[i, j]) / dx
            tt = (t[i, j] + t[i + 1, j] - 2 * slope) / dx
            c[0, i, j] = tt / dx
            c[1, i, j] = (slope - t[i, j]) / dx - tt
            c[2, i, j] = t[i, j]
            c[3, i, j] = y[i, j]
    # PPoly's evaluation (no extrapolation: NaN outside [x[0], x[-1]])
    out = np.empty((xq.shape[0], k))
    for q in range(xq.shape[0]):
        v = xq[q]
        if not (x[0] <= v <= x[n - 1]):
            for j in range(k):
                out[q, j] = np.nan
            continue
        if v == x[n - 1]:
            lo = n - 2
        else:  # the last breakpoint <= v
            lo, hi = 0, n - 1
            while lo < hi - 1:
                mid = (hi + lo) // 2
                if v < x[mid]:
                    hi = mid
                else:
                    lo = mid
        s = v - x[lo]
        for j in range(k):
            res = 0.0
            z = 1.0
            res = res + c[3, lo, j] * z * 1.0
            z *= s
            res = res + c[2, lo, j] * z * 1.0
            z *= s
            res = res + c[1, lo, j] * z * 1.0
            z *= s
            res = res + c[0, lo, j] * z * 1.0
            out[q, j] = res
    return out


def makima(x: np.ndarray, y: np.ndarray, xq: np.ndarray) -> np.ndarray:
    """``Akima1DInterpolator(x, y, method="makima")(xq)`` for strictly increasing finite ``x`` (3 or
    more points) and finite 2-d ``y`` (points along axis 0); other input goes to scipy, which
    raises or handles it."""
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    xq = np.ascontiguousarray(xq, dtype=float)
    if (x.ndim == 1 and y.ndim == 2 and xq.ndim == 1 and x.shape[0] >= 3 and y.shape[0] == x.shape[0]
            and np.isfinite(x).all() and np.isfinite(y).all() and (np.diff(x) > 0).all()):
        return _makima_kernel(np.ascontiguousarray(x), np.ascontiguousarray(y), xq)
    from scipy.interpolate import Akima1DInterpolator

    return Akima1DInterpolator(x, y, method="makima")(xq)
