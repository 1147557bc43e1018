"""Compiled kernels of the fleet's trajectory store (``trajectory/store.py``): the merge of a
same-timed window into many rows, the segment search, and the sampling of every car's segment."""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels.hermite import _NS_PER_S, power_form
from cpm_traffic.kernels.jit import B1W, B2, B2W, F2, F2W, F3, F3W, I1, I1W, I2, I2W, b1, i8, kernel, search_left, void

#: Time stored in unused slots: sorts after every real time, so rows stay
#: sorted and a search never finds a padding slot at or before a real query.
PAD_NS = np.iinfo(np.int64).max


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
    """``hermite.power_form`` of each query's segment into out (4, 2, N * M)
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
            row = r * k + i
            for a in range(2):  # x, y
                out[0, a, j], out[1, a, j], out[2, a, j], out[3, a, j] = power_form(
                    coef[row, a], coef[row, 2 + a], coef[row, 4 + a], coef[row, 6 + a], s)
