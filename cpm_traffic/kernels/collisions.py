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

