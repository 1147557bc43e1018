"""The trajectory every vehicle of the fleet currently follows, as flat arrays.

One row per vehicle so that the 50 Hz control step can look up every car's
current Hermite segment in one compiled loop over the vehicles. Merge semantics follow ``vehicle_commands.md`` and the
reference's section 3 (points in any order, repeated timestamps overwrite,
old points dropped, current segment = (newest t <= now, oldest t > now)).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from cpm_traffic.kernels.trajectory_store import PAD_NS, _locate_kernel, _sample_kernel, _window_kernel
from cpm_traffic.trajectory.hermite import HermiteSample, _sample_from, segment_coefficients  # noqa: F401 (HermiteSample)

__all__ = ["TrajectoryError", "ReceiveResult", "TrajectoryStore", "validate_points", "PAD_NS"]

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


