"""Compiled separating-axis tests of oriented car boxes (``sim/collisions.py``)."""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels.jit import B1W, F1, I1, I2W, f8, i8, kernel, njit, void


@njit
def _sat(x, y, c, s, hl, hw, i, j):
    """Separating-axis test for boxes i and j (c, s: cos and sin of the yaws): True where no axis separates."""
    ci, si, cj, sj = c[i], s[i], c[j], s[j]
    dx, dy = x[j] - x[i], y[j] - y[i]
    # Dot products between the unit axes of the two boxes.
    c_ll = abs(ci * cj + si * sj)  # long_i . long_j  == width_i . width_j
    c_lw = abs(-ci * sj + si * cj)  # long_i . width_j == width_i . long_j
    if hl.shape[0] > 1:
        hli, hwi, hlj, hwj = hl[i], hw[i], hl[j], hw[j]
    else:  # one box size for all
        hli = hlj = hl[0]
        hwi = hwj = hw[0]
    return (abs(dx * ci + dy * si) <= hli + hlj * c_ll + hwj * c_lw
            and abs(-dx * si + dy * ci) <= hwi + hlj * c_lw + hwj * c_ll
            and abs(dx * cj + dy * sj) <= hlj + hli * c_ll + hwi * c_lw
            and abs(-dx * sj + dy * cj) <= hwj + hli * c_lw + hwi * c_ll)


@njit
def _cos_sin(yaw):
    c, s = np.empty(yaw.shape[0]), np.empty(yaw.shape[0])
    for k in range(yaw.shape[0]):
        c[k], s[k] = math.cos(yaw[k]), math.sin(yaw[k])
    return c, s


@kernel(i8(F1, F1, F1, F1, F1, f8, I2W))
def _all_pairs_kernel(x, y, yaw, hl, hw, radius, out):
    """Pairs (i, j), i < j, in (i, j) order, with centres within ``radius`` that touch: into out (2, m); their number."""
    c, s = _cos_sin(yaw)
    r2 = radius * radius
    n, k = x.shape[0], 0
    for i in range(n):
        for j in range(i + 1, n):
            dx, dy = x[j] - x[i], y[j] - y[i]
            if dx * dx + dy * dy <= r2 and _sat(x, y, c, s, hl, hw, i, j):
                out[0, k], out[1, k] = i, j
                k += 1
    return k


@kernel(void(F1, F1, F1, F1, F1, I1, I1, B1W))
def _sat_kernel(x, y, yaw, hl, hw, i, j, hit):
    c, s = _cos_sin(yaw)
    for k in range(i.shape[0]):
        hit[k] = _sat(x, y, c, s, hl, hw, i[k], j[k])



@kernel(i8(F1, F1, F1, F1, F1, f8, I2W))
def _grid_pairs_kernel(x, y, yaw, hl, hw, radius, out):
    """The pairs of ``_all_pairs_kernel`` (centres within ``radius`` that touch), in (i, j) order,
    from a grid of ``radius`` cells: each box is tested against the boxes of its own and the 8
    neighbouring cells only (a counting sort of the boxes by cell, column by column, so a
    column's three cells are one run). Returns their number, or -1 when this grid cannot
    answer (a non-finite coordinate, more than 64 cells a box, more pairs than ``out`` holds):
    the caller asks the k-d tree instead."""
    n = x.shape[0]
    if n == 0:
        return 0
    x0, y0, x1, y1 = x[0], y[0], x[0], y[0]
    for k in range(n):
        if not (math.isfinite(x[k]) and math.isfinite(y[k])):
            return -1
        x0, x1 = min(x0, x[k]), max(x1, x[k])
        y0, y1 = min(y0, y[k]), max(y1, y[k])
    inv = 1.0 / radius
    nx = math.floor((x1 - x0) * inv) + 1.0
    ny = math.floor((y1 - y0) * inv) + 1.0
    if not (nx * ny <= 64.0 * n + 1024.0):
        return -1
    rows = np.int64(ny)
    cells = np.int64(nx) * rows
    gx = np.empty(n, dtype=np.int64)
    gy = np.empty(n, dtype=np.int64)
    start = np.zeros(cells + 1, dtype=np.int64)
    for k in range(n):
        gx[k] = min(np.int64(math.floor((x[k] - x0) * inv)), np.int64(nx) - 1)
        gy[k] = min(np.int64(math.floor((y[k] - y0) * inv)), rows - 1)
        start[gx[k] * rows + gy[k] + 1] += 1
    for q in range(cells):
        start[q + 1] += start[q]
    fill = start[:-1].copy()
    order = np.empty(n, dtype=np.int64)
    for k in range(n):  # (ascending box index within a cell)
        q = gx[k] * rows + gy[k]
        order[fill[q]] = k
        fill[q] += 1
    c, s = _cos_sin(yaw)
    r2 = radius * radius
    cap = out.shape[1]
    m = 0
    for i in range(n):
        first = m
        lo_y, hi_y = max(gy[i] - 1, 0), min(gy[i] + 1, rows - 1)
        for ex in range(max(gx[i] - 1, 0), min(gx[i] + 2, np.int64(nx))):
            for a in range(start[ex * rows + lo_y], start[ex * rows + hi_y + 1]):
                j = order[a]
                if j <= i:
                    continue
                dx, dy = x[j] - x[i], y[j] - y[i]
                if dx * dx + dy * dy <= r2 and _sat(x, y, c, s, hl, hw, i, j):
                    if m == cap:
                        return -1
                    out[0, m], out[1, m] = i, j
                    m += 1
        for p in range(first + 1, m):  # this box's partners in ascending order (insertion sort)
            v = out[1, p]
            q = p - 1
            while q >= first and out[1, q] > v:
                out[1, q + 1] = out[1, q]
                q -= 1
            out[1, q + 1] = v
    return m
