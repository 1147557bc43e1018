"""Cubic Hermite trajectories, as the CPM Lab vehicles interpret them.

A trajectory is ``t_ns`` (int64 absolute nanoseconds, shape ``(n,)``) and
``pv`` (float64, shape ``(n, 4)``: px, py, vx, vy in m and m/s). Time maths
is done in float64 *seconds relative to a knot*, computed from int64
differences: absolute epoch nanoseconds (~1.7e18) do not fit a float64 mantissa.

All functions are vectorized; nothing loops over points or segments in Python.
:func:`hermite` (basis form) is the numpy version of the Hermite arithmetic; the loops over
query times (segment search, Horner, curvature) are the compiled kernels of
``kernels/hermite.py``, whose scalar basis form has ``_hermite``'s operations in its order, so
the same bits.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpm_traffic.kernels.hermite import (  # noqa: F401 (_segment: re-exported)
    MIN_SPEED_FOR_CURVATURE, _NS_PER_S, _curvature_kernel, _evaluate_kernel, _segment, _segment_index_kernel,
)

__all__ = [
    "MIN_SPEED_FOR_CURVATURE",
    "HermiteSample",
    "hermite",
    "evaluate",
    "segment_coefficients",
    "segment_index",
    "yaw",
    "speed",
    "curvature",
    "yaw_rate",
]

#: A query count larger than any cache-sized block (the kernels need no blocking; tests sample this many).
BLOCK = 16384


class HermiteSample(NamedTuple):
    """Kinematics sampled on a Hermite spline; every field has shape (..., 2)."""

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    jerk: np.ndarray

    @property
    def yaw(self) -> np.ndarray:
        return yaw(self)

    @property
    def speed(self) -> np.ndarray:
        return speed(self)

    @property
    def curvature(self) -> np.ndarray:
        return curvature(self)

    @property
    def yaw_rate(self) -> np.ndarray:
        return yaw_rate(self)


def yaw(sample: HermiteSample) -> np.ndarray:
    """Heading of the reference velocity, atan2(vy, vx), in rad (shape (...))."""
    v = sample.velocity
    return np.arctan2(v[..., 1], v[..., 0])


def speed(sample: HermiteSample) -> np.ndarray:
    """|v| in m/s (shape (...))."""
    v = sample.velocity
    return np.hypot(v[..., 0], v[..., 1])


def curvature(sample: HermiteSample) -> np.ndarray:
    """Signed curvature k = (vx ay - vy ax) / |v|^3 in 1/m, left turn positive.

    Defined as 0 where speed < MIN_SPEED_FOR_CURVATURE (see there why).
    Large float64 inputs are processed in cache-sized blocks with reused
    scratch (the same operations element by element, so the same bits).
    """
    return _curvature(sample.velocity, sample.acceleration)


def _curvature(v: np.ndarray, a: np.ndarray) -> np.ndarray:
    """``curvature`` of velocity and acceleration arrays (..., 2), in float64."""
    v = np.asarray(v, dtype=np.float64)
    a = np.asarray(a, dtype=np.float64)
    vx, vy, ax, ay = np.broadcast_arrays(v[..., 0], v[..., 1], a[..., 0], a[..., 1])
    out = np.empty(vx.shape)
    _curvature_kernel(vx.reshape(-1), vy.reshape(-1), ax.reshape(-1), ay.reshape(-1), out.reshape(-1))
    return out


def yaw_rate(sample: HermiteSample) -> np.ndarray:
    """d(yaw)/dt = k |v| in rad/s (0 where the speed is below the threshold)."""
    return curvature(sample) * speed(sample)


def hermite(p0, v0, p1, v1, dt_s, tau) -> HermiteSample:
    """Evaluate cubic Hermite segments (reference section 4, basis form).

    ``p0, v0, p1, v1`` have shape (..., 2); ``dt_s`` (segment duration in s)
    and ``tau`` (normalised time in [0, 1], extrapolates outside) have shape
    (...). Everything broadcasts, e.g. segments (S, 1, 2) against query times
    (S, M) or (1, M). The basis form reproduces p0/v0 at tau=0 and p1/v1 at
    tau=1 exactly (the non-zero basis weight there is exactly 1).

    Works per component on (...)-shaped arrays: broadcasting against a
    trailing axis of length 2 would make numpy's inner loops 2 long (slow).
    """
    return HermiteSample(*_hermite(p0, v0, p1, v1, dt_s, tau, (True, True, True, True)))


def _hermite(p0, v0, p1, v1, dt_s, tau, fields) -> list:
    """``hermite``'s fields where ``fields`` (4 bools: position, velocity, acceleration, jerk)
    says so (None elsewhere); the same operations as for all four, so the same bits."""
    p0 = np.asarray(p0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    v1 = np.asarray(v1, dtype=np.float64)
    dt = np.asarray(dt_s, dtype=np.float64)
    t = np.asarray(tau, dtype=np.float64)
    shape = np.broadcast_shapes(p0.shape[:-1], v0.shape[:-1], p1.shape[:-1], v1.shape[:-1], dt.shape, t.shape)
    want_p, want_v, want_a, want_j = fields

    t2 = t * t
    inv = 1.0 / dt
    if want_p:
        t3 = t2 * t
        h01 = 3.0 * t2 - 2.0 * t3
        h00 = 1.0 - h01
        h10 = t3 - 2.0 * t2 + t
        h11 = t3 - t2
    # tau-derivatives of the basis; m = v dt, so dt cancels on the v0/v1 terms
    if want_v:
        dh01 = (6.0 * (t - t2)) * inv
        dh10 = 3.0 * t2 - 4.0 * t + 1.0
        dh11 = 3.0 * t2 - 2.0 * t
    if want_a:
        ddh01 = (6.0 - 12.0 * t) * (inv * inv)
        ddh10 = (6.0 * t - 4.0) * inv
        ddh11 = (6.0 * t - 2.0) * inv
    if want_j:
        j_d = -12.0 * inv * inv * inv
        j_v = 6.0 * inv * inv

    out = np.empty((4, 2) + shape)  # component-major, returned as views
    for k in range(2):  # x and y components
        x0, x1, u0, u1 = p0[..., k], p1[..., k], v0[..., k], v1[..., k]
        d = x1 - x0
        if want_p:
            out[0, k] = h00 * x0 + h01 * x1 + dt * (h10 * u0 + h11 * u1)
        if want_v:
            out[1, k] = dh01 * d + dh10 * u0 + dh11 * u1
        if want_a:
            out[2, k] = ddh01 * d + ddh10 * u0 + ddh11 * u1
        if want_j:
            out[3, k] = j_d * d + j_v * (u0 + u1)
    axes = (*range(1, len(shape) + 1), 0)  # component axis last (np.moveaxis, without its overhead)
    return [f.transpose(axes) if w else None for f, w in zip(out, fields)]


def segment_coefficients(t_ns, pv) -> tuple[np.ndarray, np.ndarray]:
    """Power-form coefficients of every segment, in seconds since its start.

    Returns ``(dt_s (n-1,), c (8, n-1))``; rows are c0x, c0y, c1x, c1y, c2x,
    c2y, c3x, c3y with p(s) = c0 + c1 s + c2 s^2 + c3 s^3 for s in [0, dt]
    (c0 = p_i, c1 = v_i). Component-major so that a gather per query yields
    contiguous rows; precomputing per segment leaves a gather plus Horner per
    query.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    pv = np.asarray(pv, dtype=np.float64)
    dt = (t_ns[1:] - t_ns[:-1]).astype(np.float64) / _NS_PER_S
    p0 = pv[:-1, 0:2]
    v0 = pv[:-1, 2:4]
    p1 = pv[1:, 0:2]
    v1 = pv[1:, 2:4]
    c = np.empty((4, 2, len(dt)))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        inv = 1.0 / dt[:, None]
        slope = (p1 - p0) * inv  # mean velocity over the segment
        c[0] = p0.T
        c[1] = v0.T
        c[2] = ((3.0 * slope - 2.0 * v0 - v1) * inv).T
        c[3] = ((v0 + v1 - 2.0 * slope) * (inv * inv)).T
    return dt, c.reshape(8, len(dt))


def segment_index(t_ns, query_ns) -> np.ndarray:
    """Index i with t_i <= q < t_(i+1), clipped to [0, n-2] (any query shape; knots in order).

    Same as ``clip(searchsorted(t, q, 'right') - 1, 0, n - 2)``, faster.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    q = np.asarray(query_ns, dtype=np.int64)
    out = np.zeros(q.shape, dtype=np.int64)
    if len(t_ns) >= 2:
        _segment_index_kernel(t_ns, q.reshape(-1), out.reshape(-1))
    return out


def evaluate(t_ns, pv, query_ns) -> tuple[np.ndarray, HermiteSample]:
    """Sample one time-ordered trajectory at many absolute times.

    ``query_ns`` is an int64 array of any shape. Returns ``(valid, sample)``;
    valid is True inside [t_0, t_last] (both inclusive; a knot time uses the
    segment starting there, t_last the last segment at tau=1). Invalid entries
    (and everything when there are fewer than two points) are NaN, so a caller
    who ignores the mask cannot drive on invented values.

    Uses the power form from ``segment_coefficients`` (mathematically the same
    cubic as ``hermite``; knot values agree to rounding, ~1e-16 relative).
    The sample arrays are views of component-major buffers (x and y each
    contiguous).

    One compiled loop over the queries: the segment search starts from the
    previous query's segment (one comparison or two for sorted queries, the
    common case of sampling a time range; bisection otherwise), then Horner.
    """
    t_ns = np.asarray(t_ns)
    if t_ns.dtype.kind not in "iu":
        raise TypeError(f"t_ns must be integer nanoseconds, got dtype {t_ns.dtype}")
    t_ns = t_ns.astype(np.int64, copy=False)
    query = np.asarray(query_ns)
    if query.dtype.kind not in "iu":
        raise TypeError(f"query_ns must be integer nanoseconds, got dtype {query.dtype}")
    query = query.astype(np.int64, copy=False)
    shape = query.shape
    m = query.size
    out = np.empty((4, 2, m))  # position, velocity, acceleration, jerk
    if len(t_ns) < 2:
        out.fill(np.nan)
        return np.zeros(shape, dtype=bool), _sample_from(out, shape)
    _, coef = segment_coefficients(t_ns, pv)
    valid = np.empty(m, dtype=bool)
    _evaluate_kernel(t_ns, coef, query.reshape(-1), out, valid)
    return valid.reshape(shape), _sample_from(out, shape)


def _sample_from(out: np.ndarray, shape: tuple) -> HermiteSample:
    """(4, 2, m) component-major buffer -> HermiteSample of (*shape, 2) views."""
    axes = (0, *range(2, len(shape) + 2), 1)  # component axis last (np.moveaxis, without its overhead)
    o = out.reshape((4, 2) + tuple(shape)).transpose(axes)  # (one reshape for all four fields)
    return HermiteSample(o[0], o[1], o[2], o[3])
