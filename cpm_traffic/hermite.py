"""Cubic Hermite trajectories, as the CPM Lab vehicles interpret them.

A trajectory is ``t_ns`` (int64 absolute nanoseconds, shape ``(n,)``) and
``pv`` (float64, shape ``(n, 4)``: px, py, vx, vy in m and m/s). Time maths
is done in float64 *seconds relative to a knot*, computed from int64
differences: absolute epoch nanoseconds (~1.7e18) do not fit a float64 mantissa.

All functions are vectorized; nothing loops over points or segments in Python.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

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

#: Below this speed (m/s) curvature (and so yaw rate) is reported as 0: the
#: formula divides by |v|^3 and the heading of a (nearly) standing reference is
#: meaningless, so a stop would otherwise produce arbitrary huge values.
MIN_SPEED_FOR_CURVATURE = 1e-3

_NS_PER_S = 1e9

#: Queries are processed in blocks of this many so that the ~20 temporaries
#: of a block stay in the CPU cache (measured ~1.5x faster than whole-array
#: numpy on 1e6 queries). Each block is fully vectorized; blocks are chunks
#: of queries, not a loop over points.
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
    """``curvature`` of velocity and acceleration arrays (..., 2)."""
    vx = v[..., 0]
    vy = v[..., 1]
    if vx.size > BLOCK and v.shape == a.shape and v.dtype == np.float64 and a.dtype == np.float64:
        return _curvature_blocked(vx, vy, a[..., 0], a[..., 1])
    num = vx * a[..., 1]
    num -= vy * a[..., 0]
    s2 = vx * vx
    s2 += vy * vy
    ok = s2 >= MIN_SPEED_FOR_CURVATURE**2
    den = np.sqrt(s2)
    den *= s2
    out = np.zeros_like(num)
    np.divide(num, den, out=out, where=ok)
    return out


def _curvature_blocked(vx, vy, ax, ay) -> np.ndarray:
    """``curvature`` on float64 arrays of one shape, BLOCK queries at a time."""
    shape = vx.shape
    vx, vy, ax, ay = (x.reshape(-1) for x in (vx, vy, ax, ay))
    m = vx.size
    out = np.zeros(m)
    w = np.empty((3, BLOCK))
    ok = np.empty(BLOCK, dtype=bool)
    lim = MIN_SPEED_FOR_CURVATURE**2
    for a in range(0, m, BLOCK):
        b = min(a + BLOCK, m)
        num, s2, tmp, o = w[0, : b - a], w[1, : b - a], w[2, : b - a], ok[: b - a]
        x, y = vx[a:b], vy[a:b]
        np.multiply(x, ay[a:b], out=num)
        np.multiply(y, ax[a:b], out=tmp)
        num -= tmp
        np.multiply(x, x, out=s2)
        np.multiply(y, y, out=tmp)
        s2 += tmp
        np.greater_equal(s2, lim, out=o)
        np.sqrt(s2, out=tmp)
        tmp *= s2
        np.divide(num, tmp, out=out[a:b], where=o)
    return out.reshape(shape)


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


class _Locator:
    """Finds the segment of many query times on one sorted knot array.

    With a uniform bucket table of width min(dt) each bucket holds at most one
    knot, so its stored guess needs one comparison to fix. That is a cache-
    friendly gather instead of a branchy binary search (~3x faster on random
    queries). Falls back to searchsorted when knots are too unevenly spaced,
    and for few queries (the table is built on the first call that uses it).
    """

    def __init__(self, t_ns: np.ndarray):
        self.t = t_ns
        self.table = None
        self._built = False

    def _build(self) -> None:
        self._built = True
        t_ns = self.t
        n = len(t_ns)
        if n >= 2:
            w = int(np.min(t_ns[1:] - t_ns[:-1]))
            span = int(t_ns[-1] - t_ns[0])
            if w > 0 and span // w + 2 <= 16 * n + 4096:
                starts = t_ns[0] + np.arange(span // w + 2, dtype=np.int64) * w
                base = np.searchsorted(t_ns, starts, side="right") - 1
                t_next = np.empty(n + 1, dtype=np.int64)
                t_next[:n] = t_ns
                t_next[n] = np.iinfo(np.int64).max
                self.table = (w, base, t_next)

    def __call__(self, q: np.ndarray) -> np.ndarray:
        t = self.t
        n = len(t)
        if q.size > 8 * n and not self._built:
            self._build()
        if self.table is not None and q.size > 8 * n:
            w, base, t_next = self.table
            rel = np.clip(q, t[0], t[-1])
            rel -= t[0]
            rel //= w
            idx = np.take(base, rel, mode="clip")  # rel is in range: "clip" only skips the bounds check
            idx += np.take(t_next, idx + 1, mode="clip") <= q
            np.minimum(idx, n - 2, out=idx)
            return idx
        idx = np.searchsorted(t, q, side="right")
        idx -= 1
        np.clip(idx, 0, max(n - 2, 0), out=idx)
        return idx


def segment_index(t_ns, query_ns) -> np.ndarray:
    """Index i with t_i <= q < t_(i+1), clipped to [0, n-2] (any query shape).

    Same as ``clip(searchsorted(t, q, 'right') - 1, 0, n - 2)``, faster.
    """
    t_ns = np.asarray(t_ns, dtype=np.int64)
    q = np.asarray(query_ns, dtype=np.int64)
    return _Locator(t_ns)(q.reshape(-1)).reshape(q.shape)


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
    contiguous), which keeps the arithmetic on contiguous memory.

    Queries go in blocks of BLOCK. A sorted block (the common case: sampling
    a time range) needs no per-query search: one searchsorted of the knots
    into the block gives each segment's run of queries, and ``np.repeat``
    lays out the coefficients. Other blocks use the bucket locator and a
    gather. Both give the same bits.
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
    q_all = query.reshape(-1)
    n = len(t_ns)
    m = q_all.size
    out = np.empty((4, 2, m))  # position, velocity, acceleration, jerk
    if n < 2:
        out.fill(np.nan)
        return np.zeros(shape, dtype=bool), _sample_from(out, shape)

    _, coef = segment_coefficients(t_ns, pv)
    t_first, t_last = t_ns[0], t_ns[-1]
    valid = np.empty(m, dtype=bool)
    any_invalid = False
    locate = _Locator(t_ns)
    runs = m > 1 and bool((t_ns[1:] >= t_ns[:-1]).all())  # knots in order: sorted blocks take the run path
    scratch = np.empty((11, min(BLOCK, m)))  # reused by every block
    ds = np.empty(min(BLOCK, m), dtype=np.int64)
    for a in range(0, m, BLOCK):  # blocks of queries, for cache locality
        b = min(a + BLOCK, m)
        k = b - a
        q = q_all[a:b]
        d = ds[:k]
        v = valid[a:b]
        if runs and k > 1 and bool((q[1:] >= q[:-1]).all()):
            if q[0] >= t_first and q[-1] <= t_last:  # sorted: the ends tell
                v.fill(True)
            else:
                np.greater_equal(q, t_first, out=v)
                v &= q <= t_last
                any_invalid = True
            # sorted queries: each segment's queries are one run; find the runs with one
            # searchsorted of the knots into the block and repeat each segment's coefficients
            lo, hi = np.searchsorted(t_ns, (q[0], q[-1]), side="right") - 1
            lo, hi = min(max(int(lo), 0), n - 2), min(max(int(hi), 0), n - 2)
            cuts = np.searchsorted(q, t_ns[lo + 1 : hi + 1], side="left")
            counts = np.diff(cuts, prepend=0, append=k)
            g = np.repeat(coef[:, lo : hi + 1], counts, axis=1)
            np.subtract(q, np.repeat(t_ns[lo : hi + 1], counts), out=d)
        else:
            np.greater_equal(q, t_first, out=v)
            v &= q <= t_last
            any_invalid = True  # (maybe: checked below)
            idx = locate(q)
            g = scratch[3:11, :k]
            np.take(coef, idx, axis=1, out=g, mode="clip")  # one gather for all coefficients (idx in range)
            np.subtract(q, np.take(t_ns, idx, mode="clip"), out=d)
        horner(g, d, out[:, :, a:b], scratch)

    if any_invalid and not valid.all():
        out[:, :, ~valid] = np.nan
    return valid.reshape(shape), _sample_from(out, shape)


def horner(g: np.ndarray, ds_ns: np.ndarray, out: np.ndarray, scratch=None) -> None:
    """Kernel shared with the fleet store: power-form cubics at given offsets.

    ``g`` (8, m): each query's segment coefficients (rows as returned by
    ``segment_coefficients``), ``ds_ns`` (m,) int64 offset from the segment
    start, ``out`` (4, 2, m) receives position, velocity, acceleration, jerk
    (x, y rows). ``scratch`` (>= 3, m) avoids re-allocating temporaries.
    """
    m = ds_ns.shape[0]
    if scratch is None:
        scratch = np.empty((3, m))
    s, s3, s6 = scratch[0, :m], scratch[1, :m], scratch[2, :m]
    np.multiply(ds_ns, 1.0 / _NS_PER_S, out=s)  # small exact int64 diff -> s
    np.multiply(s, 3.0, out=s3)
    np.add(s3, s3, out=s6)
    c0, c1, c2, c3 = g[0:2], g[2:4], g[4:6], g[6:8]  # x and y rows together
    acc = out[2]
    np.multiply(c3, s6, out=acc)
    acc += c2
    acc += c2
    vel = out[1]
    np.multiply(c3, s3, out=vel)
    vel += c2
    vel += c2
    vel *= s
    vel += c1
    pos = out[0]
    np.multiply(c3, s, out=pos)
    pos += c2
    pos *= s
    pos += c1
    pos *= s
    pos += c0
    np.multiply(c3, 6.0, out=out[3])


def _sample_from(out: np.ndarray, shape: tuple) -> HermiteSample:
    """(4, 2, m) component-major buffer -> HermiteSample of (*shape, 2) views."""
    axes = (*range(1, len(shape) + 1), 0)  # component axis last (np.moveaxis, without its overhead)
    fields = [f.reshape((2,) + shape).transpose(axes) for f in out]
    return HermiteSample(*fields)
