"""TrajectoryStore.receive_window in numpy, whole rows of the store read and written (``self`` = the
store): the reference for the compiled ``receive_window`` of ``cpm_traffic.trajectory.store``.

This copy stays as it is: changing it changes what the equivalence tests guard.
"""

import numpy as np

from cpm_traffic.trajectory.store import PAD_NS


def old_receive_window(self, rows, t_ns, pv, t_now_ns: int):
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
    done = np.isfinite(p).all(axis=(1, 2))
    old_t = self.t_ns[rows]
    old_p = self.pv[rows]
    cnt = self.count[rows]
    k = np.arange(self.capacity)[None, :]
    stored = k < cnt[:, None]
    last = np.where(cnt > 0, old_t[np.arange(rows.size), np.maximum(cnt - 1, 0)], -1)
    done &= last <= t[-1]
    idx = np.clip(np.searchsorted(t, old_t), 0, m - 1)
    on_grid = t[idx] == old_t
    within = stored & (old_t >= t[0])
    done &= ~(within & ~on_grid).any(axis=1)
    if not done.any():
        return done, none[1]
    # a window point is unchanged if it was stored with the same values
    same = np.zeros((rows.size, m), dtype=bool)
    r_i, k_i = np.nonzero(within & on_grid)
    j = idx[r_i, k_i]
    same[r_i, j] = (old_p[r_i, k_i] == p[r_i, j]).all(axis=1)
    changed = ~(same[:, 1:] & same[:, :-1])
    d = rows[done]
    self.t_ns[d, :m] = t
    self.t_ns[d, m:] = PAD_NS
    self.pv[d, :m] = p[done]
    self.pv[d, m:] = 0.0
    self.count[d] = m
    # power-form coefficients, as segment_coefficients computes them, for all rows at once
    dt = (t[1:] - t[:-1]).astype(np.float64) / 1e9
    pd = p[done]
    p0, v0, p1, v1 = pd[:, :-1, :2], pd[:, :-1, 2:], pd[:, 1:, :2], pd[:, 1:, 2:]
    inv = (1.0 / dt)[None, :, None]
    slope = (p1 - p0) * inv
    coef = np.zeros((d.size, self.capacity, 8))
    coef[:, : m - 1, 0:2] = p0
    coef[:, : m - 1, 2:4] = v0
    coef[:, : m - 1, 4:6] = (3.0 * slope - 2.0 * v0 - v1) * inv
    coef[:, : m - 1, 6:8] = (v0 + v1 - 2.0 * slope) * inv * inv
    self._coef.reshape(self.n_vehicles, self.capacity, 8)[d] = coef
    return done, changed
