"""The trajectory every vehicle of the fleet currently follows, as flat arrays.

One row per vehicle so that the 50 Hz control step can look up every car's
current Hermite segment in one compiled loop over the vehicles. Merge semantics follow ``vehicle_commands.md`` and the
reference's section 3 (points in any order, repeated timestamps overwrite,
old points dropped, current segment = (newest t <= now, oldest t > now)).
"""

from __future__ import annotations

from typing import NamedTuple

import math

import numpy as np

from cpm_traffic.kernels.jit import B1W, B2, B2W, F2, F2W, F3, F3W, I1, I1W, I2, I2W, b1, i8, kernel, search_left, void
from cpm_traffic.trajectory.hermite import _NS_PER_S, HermiteSample, _sample_from, segment_coefficients  # noqa: F401 (HermiteSample)

__all__ = ["TrajectoryError", "ReceiveResult", "TrajectoryStore", "validate_points", "PAD_NS"]

#: Time stored in unused slots: sorts after every real time, so rows stay
#: sorted and a search never finds a padding slot at or before a real query.
PAD_NS = np.iinfo(np.int64).max

_FIELDS = ("px", "py", "vx", "vy")


class TrajectoryError(ValueError):
    """A trajectory message that the vehicle must reject as a whole."""


class ReceiveResult(NamedTuple):
    """What ``TrajectoryStore.receive`` did with one message."""

    received: int  # distinct points in the message
    overwritten: int  # stored points replaced by a point with the same time
    dropped_old: int  # points (old or new) older than the newest past point
    dropped_capacity: int  # latest future points that did not fit the row
    stored: int  # points in the row afterwards


def validate_points(t_ns, pv) -> tuple[np.ndarray, np.ndarray]:
    """Check one message's points, return them as (int64 (n,), float64 (n, 4)).

    Raises TrajectoryError naming the field, the point index and the value.
    Timestamps must be integers (float ns lose precision at epoch times).
    """
    t = np.asarray(t_ns)
    if t.ndim != 1:
        raise TrajectoryError(f"t_ns: expected shape (n,), got {t.shape}")
    n = t.shape[0]
    if n == 0:
        raise TrajectoryError("t_ns: empty trajectory (no points)")
    if t.dtype.kind not in "iu":
        raise TrajectoryError(f"t_ns: dtype {t.dtype} is not integer nanoseconds")
    if t.dtype.kind == "u":
        too_big = np.flatnonzero(t >= np.uint64(PAD_NS))
        if too_big.size:
            i = int(too_big[0])
            raise TrajectoryError(f"t_ns[{i}] = {int(t[i])}: timestamp beyond int64 range")
    t = t.astype(np.int64)
    bad = np.flatnonzero((t < 0) | (t == PAD_NS))
    if bad.size:
        i = int(bad[0])
        raise TrajectoryError(f"t_ns[{i}] = {int(t[i])}: timestamp must be >= 0 ns (and < int64 max)")

    p = np.asarray(pv)
    if p.dtype.kind not in "fiu":
        raise TrajectoryError(f"pv: dtype {p.dtype} is not real numbers")
    if p.shape != (n, 4):
        raise TrajectoryError(f"pv: expected shape ({n}, 4) (px, py, vx, vy per point), got {p.shape}")
    p = p.astype(np.float64)
    finite = np.isfinite(p)
    if not finite.all():
        i, j = (int(x[0]) for x in np.nonzero(~finite))
        raise TrajectoryError(f"pv[{i}].{_FIELDS[j]} = {p[i, j]}: value not finite (point {i})")
    return t, p


class TrajectoryStore:
    """Fleet trajectory arrays: ``t_ns (N, K)``, ``pv (N, K, 4)``, ``count (N,)``.

    Row r holds ``count[r]`` time-sorted points followed by padding
    (``PAD_NS`` times, zero pv). The arrays are public for reading; change
    them only through ``receive``/``clear`` so rows stay sorted.
    """

    def __init__(self, n_vehicles: int, capacity: int = 128):
        if n_vehicles < 1:
            raise ValueError(f"n_vehicles must be >= 1, got {n_vehicles}")
        if capacity < 2:
            raise ValueError(f"capacity must be >= 2 (a segment needs two points), got {capacity}")
        self.n_vehicles = int(n_vehicles)
        self.capacity = int(capacity)
        self.t_ns = np.full((n_vehicles, capacity), PAD_NS, dtype=np.int64)
        self.pv = np.zeros((n_vehicles, capacity, 4))
        self.count = np.zeros(n_vehicles, dtype=np.int64)
        # power-form coefficients of segment (r, i) in row r*K + i, kept in
        # step with the points so segment_at is one gather plus Horner; the
        # 8 coefficients of a segment share one 64-byte cache line
        self._coef = np.zeros((n_vehicles * capacity, 8))
        self._hint = None  # locate's last answer (checked before it is used again)

    def _row(self, row) -> int:
        r = int(row)
        if not 0 <= r < self.n_vehicles:
            raise IndexError(f"row {row} out of range [0, {self.n_vehicles})")
        return r

    def receive(self, row: int, t_ns, pv, t_now_ns: int) -> ReceiveResult:
        """Merge one trajectory message into a vehicle's row.

        Validation happens before anything is written, so a rejected message
        (TrajectoryError) leaves the row exactly as it was.
        """
        r = self._row(row)
        t, p = validate_points(t_ns, pv)
        t_now = int(t_now_ns)

        order = np.argsort(t, kind="stable")
        ts, ps = t[order], p[order]
        same = ts[1:] == ts[:-1]
        if same.any():
            differ = same & np.any(ps[1:] != ps[:-1], axis=1)
            if differ.any():
                k = int(np.flatnonzero(differ)[0])
                i, j = int(order[k + 1]), int(order[k])
                first, second = sorted((i, j))
                raise TrajectoryError(
                    f"t_ns[{second}] = {int(ts[k])}: timestamp repeated within the message "
                    f"(point {first}) with different values: "
                    f"pv[{first}] = {p[first].tolist()}, pv[{second}] = {p[second].tolist()}"
                )
            keep = np.concatenate(([True], ~same))
            ts, ps = ts[keep], ps[keep]

        n_old = int(self.count[r])
        old_t = self.t_ns[r, :n_old]
        old_p = self.pv[r, :n_old]
        replaced = np.isin(old_t, ts)
        mt = np.concatenate((old_t[~replaced], ts))
        mp = np.concatenate((old_p[~replaced], ps))
        o = np.argsort(mt, kind="stable")
        mt, mp = mt[o], mp[o]

        n_past = int(np.searchsorted(mt, t_now, side="right"))
        start = max(n_past - 1, 0)  # keep the newest point with t <= now
        mt, mp = mt[start:], mp[start:]
        over = max(len(mt) - self.capacity, 0)  # keep the earliest needed
        mt, mp = mt[: self.capacity], mp[: self.capacity]

        m = len(mt)
        self.t_ns[r, :m] = mt
        self.t_ns[r, m:] = PAD_NS
        self.pv[r, :m] = mp
        self.pv[r, m:] = 0.0
        self.count[r] = m
        rows = self._coef[r * self.capacity : (r + 1) * self.capacity]
        rows.fill(0.0)
        if m >= 2:
            rows[: m - 1] = segment_coefficients(mt, mp)[1].T
        return ReceiveResult(len(ts), int(replaced.sum()), start, over, m)

    def receive_window(self, rows, t_ns, pv, t_now_ns: int):
        """Merge the same-timed window into many rows at once (the fleet runner's messages).

        ``t_ns`` (m,) is shared, ``pv`` is (len(rows), m, 4). This is the
        common case of ``receive``: the window starts at or before now and,
        for a row, every stored point at or after the window's start is one
        of its times and none lies beyond its end; the merge result is then
        exactly the window. Returns ``(done, changed)``: which rows took the
        fast path (the others need :meth:`receive`, which also gives the
        precise error for bad values), and per done row which of its m - 1
        segments differ from what was stored (so only those need checking).
        Nothing is written for rows that are not done.
        """
        rows = np.asarray(rows, dtype=np.int64)
        t = np.asarray(t_ns)
        p = np.asarray(pv, dtype=np.float64)
        m = t.shape[0] if t.ndim == 1 else 0
        none = np.zeros(rows.size, dtype=bool), np.zeros((rows.size, max(m - 1, 0)), dtype=bool)
        if (t.ndim != 1 or t.dtype.kind not in "iu" or m < 2 or m > self.capacity or p.shape != (rows.size, m, 4)
                or int(t[0]) > int(t_now_ns) or int(t[0]) < 0 or not (np.diff(t) > 0).all()):
            return none
        t = t.astype(np.int64)
        done = np.empty(rows.size, dtype=bool)
        changed = np.empty((rows.size, m - 1), dtype=bool)
        _window_kernel(self.t_ns, self.pv, self.count, self._coef, self.capacity, rows, t, p, done, changed)
        return done, changed

    def clear(self, row: int) -> None:
        r = self._row(row)
        self.t_ns[r] = PAD_NS
        self.pv[r] = 0.0
        self.count[r] = 0
        self._coef[r * self.capacity : (r + 1) * self.capacity] = 0.0

    def clear_all(self) -> None:
        self.t_ns.fill(PAD_NS)
        self.pv.fill(0.0)
        self.count.fill(0)
        self._coef.fill(0.0)

    def points(self, row: int) -> tuple[np.ndarray, np.ndarray]:
        """Copies of one row's stored points (t_ns (n,), pv (n, 4))."""
        r = self._row(row)
        n = int(self.count[r])
        return self.t_ns[r, :n].copy(), self.pv[r, :n].copy()

    def _query(self, query_ns) -> np.ndarray:
        q = np.asarray(query_ns)
        if q.dtype.kind not in "iu":
            raise TypeError(f"query_ns must be integer nanoseconds, got dtype {q.dtype}")
        q = q.astype(np.int64, copy=False)
        if q.ndim not in (1, 2) or q.shape[0] != self.n_vehicles:
            raise ValueError(f"query_ns: expected shape ({self.n_vehicles},) or ({self.n_vehicles}, M), got {q.shape}")
        return q

    def _locate(self, q: np.ndarray):
        """(valid, start) for int64 queries (N,) or (N, M), and the hint for the next call."""
        hint = self._hint
        use_hint = hint is not None and hint.shape == q.shape
        start = np.empty(q.shape, dtype=np.int64)
        valid = np.empty(q.shape, dtype=np.bool_)
        q2 = q.reshape(self.n_vehicles, -1)
        _locate_kernel(self.t_ns, self.count, q2, hint.reshape(q2.shape) if use_hint else start.reshape(q2.shape),
                       use_hint, start.reshape(q2.shape), valid.reshape(q2.shape))
        self._hint = start.copy()
        return valid, start

    def locate(self, query_ns) -> tuple[np.ndarray, np.ndarray]:
        """Current segment of every vehicle: ``(valid, start_index)``.

        ``query_ns`` has shape (N,) or (N, M) (one or M times per vehicle).
        start_index i is the newest point with t <= q; the segment is
        (i, i+1) and valid means that point i+1 (t > q) exists. Where invalid,
        start_index is clipped into [0, K-2] and meaningless.

        A compiled loop over the queries; the control step asks for nearly the same times
        every tick, so each query first tries the answer of the last call (right iff
        t[i] <= q < t[i+1] in the current, sorted row), else bisects its row.
        """
        return self._locate(self._query(query_ns))

    def segment_at(self, query_ns, return_index: bool = False):
        """Hermite sample of every vehicle's current segment at ``query_ns``.

        Returns ``(valid, HermiteSample)`` (plus the start index from
        ``locate`` if ``return_index``); fields have shape (N, 2) or
        (N, M, 2). Invalid entries (no segment around q: the car must brake
        and stop) are NaN. Same cubic as ``hermite.hermite`` (power form,
        evaluated as ``hermite.evaluate`` does).
        """
        q = query_ns
        if not return_index and type(q) is np.ndarray and q.dtype == np.int64 and q.ndim == 2 \
                and q.shape[0] == self.n_vehicles:
            # the command stack's call every tick: what _locate does, without reshaping (the
            # queries are (N, M) already) and without copying the hint (nothing else holds it)
            hint = self._hint
            use_hint = hint is not None and hint.shape == q.shape
            i = np.empty(q.shape, dtype=np.int64)
            valid = np.empty(q.shape, dtype=np.bool_)
            _locate_kernel(self.t_ns, self.count, q, hint if use_hint else i, use_hint, i, valid)
            self._hint = i
            out = np.empty((4, 2, q.size))
            _sample_kernel(self.t_ns, self._coef, q, i, valid, out)
            return valid, _sample_from(out, q.shape)
        q = self._query(query_ns)
        valid, i = self._locate(q)
        out = np.empty((4, 2, q.size))
        _sample_kernel(self.t_ns, self._coef, q.reshape(self.n_vehicles, -1), i.reshape(self.n_vehicles, -1),
                       valid.reshape(self.n_vehicles, -1), out)
        sample = _sample_from(out, q.shape)
        if return_index:
            return valid, sample, i
        return valid, sample


@kernel(void(I2W, F3W, I1W, F2W, i8, I1, I1, F3, B1W, B2W))
def _window_kernel(t_store, pv_store, count, coef, capacity, rows, t, p, done, changed):
    """``receive_window``'s merge for rows whose stored points at or after the window's start all lie
    on its times (and none after its end), in two passes: every row's test against what is stored,
    then the writes of the rows that pass (window points, padding up to the old count, power-form
    coefficients as ``segment_coefficients`` computes them, zeros after). ``changed``: which of a
    row's m - 1 segments differ from what was stored (all False when no row passes)."""
    m = t.shape[0]
    any_done = False
    same = np.empty(m, dtype=np.bool_)
    for r in range(rows.shape[0]):
        row = rows[r]
        c = count[row]
        ok = True
        for k in range(m):
            for f in range(4):
                if not math.isfinite(p[r, k, f]):
                    ok = False
        last = t_store[row, c - 1] if c > 0 else -1
        if last > t[m - 1]:
            ok = False
        for j in range(m):
            same[j] = False
        for k in range(c):
            ot = t_store[row, k]
            if ot < t[0]:
                continue
            j = min(search_left(t, ot), m - 1)
            if t[j] != ot:
                ok = False
                continue
            eq = True
            for f in range(4):
                if not pv_store[row, k, f] == p[r, j, f]:
                    eq = False
            same[j] = eq
        for s in range(m - 1):
            changed[r, s] = not (same[s + 1] and same[s])
        done[r] = ok
        any_done = any_done or ok
    if not any_done:
        for r in range(rows.shape[0]):
            for s in range(m - 1):
                changed[r, s] = False
        return
    for r in range(rows.shape[0]):
        if not done[r]:
            continue
        row = rows[r]
        used = max(m, count[row])  # (columns beyond the old count are padding already)
        for k in range(m):
            t_store[row, k] = t[k]
            for f in range(4):
                pv_store[row, k, f] = p[r, k, f]
        for k in range(m, used):
            t_store[row, k] = PAD_NS
            for f in range(4):
                pv_store[row, k, f] = 0.0
        count[row] = m
        base = row * capacity
        for s in range(m - 1):
            inv = 1.0 / (float(t[s + 1] - t[s]) / 1e9)
            for a in range(2):
                p0, v0, p1, v1 = p[r, s, a], p[r, s, 2 + a], p[r, s + 1, a], p[r, s + 1, 2 + a]
                slope = (p1 - p0) * inv
                coef[base + s, a] = p0
                coef[base + s, 2 + a] = v0
                coef[base + s, 4 + a] = (3.0 * slope - 2.0 * v0 - v1) * inv
                coef[base + s, 6 + a] = (v0 + v1 - 2.0 * slope) * inv * inv
        for s in range(m - 1, used):
            for f in range(8):
                coef[base + s, f] = 0.0


@kernel(void(I2, I1, I2, I2, b1, I2W, B2W))
def _locate_kernel(t_ns, count, q, hint, use_hint, start, valid):
    """Per query (row r, column c): n_le = the number of points of row r with t <= q (the hint
    if it is right, else by bisection); valid = 1 <= n_le < count; start = n_le - 1 clipped to
    [0, K - 2]."""
    k = t_ns.shape[1]
    for r in range(q.shape[0]):
        for c in range(q.shape[1]):
            qq = q[r, c]
            h = hint[r, c]
            if use_hint and t_ns[r, h] <= qq and qq < t_ns[r, h + 1]:
                n_le = h + 1
            else:  # rows are sorted (padding PAD_NS last)
                lo, hi = 0, k
                while lo < hi:
                    mid = (lo + hi) >> 1
                    if t_ns[r, mid] <= qq:
                        lo = mid + 1
                    else:
                        hi = mid
                n_le = lo
            valid[r, c] = n_le >= 1 and n_le < count[r]
            start[r, c] = min(max(n_le - 1, 0), k - 2)


@kernel(void(I2, F2, I2, I2, B2, F3W))
def _sample_kernel(t_ns, coef, q, start, valid, out):
    """Power-form cubic of each query's segment, as ``hermite._evaluate_kernel`` evaluates it, into out (4, 2, N * M)
    (position, velocity, acceleration, jerk; x and y); NaN where invalid."""
    k, m = t_ns.shape[1], q.shape[1]
    for r in range(q.shape[0]):
        for c in range(m):
            j = r * m + c
            if not valid[r, c]:
                for f in range(4):
                    out[f, 0, j] = out[f, 1, j] = np.nan
                continue
            i = start[r, c]
            s = (q[r, c] - t_ns[r, i]) * (1.0 / _NS_PER_S)  # small exact int64 difference -> s
            s3 = s * 3.0
            s6 = s3 + s3
            row = r * k + i
            for a in range(2):  # x, y
                c0, c1, c2, c3 = coef[row, a], coef[row, 2 + a], coef[row, 4 + a], coef[row, 6 + a]
                out[0, a, j] = ((c3 * s + c2) * s + c1) * s + c0
                out[1, a, j] = (c3 * s3 + c2 + c2) * s + c1
                out[2, a, j] = c3 * s6 + c2 + c2
                out[3, a, j] = c3 * 6.0
