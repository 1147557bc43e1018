"""Overlap tests between oriented car boxes, for a whole fleet at once.

Candidate pairs come from a k-d tree (centres closer than the largest box
diagonal), so cost grows with the number of cars, not its square; the exact
separating-axis test then runs on all candidates in one numpy pass. For a
few dozen boxes all pairs are tested for distance instead (cheaper than a tree).
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

CAR_LENGTH = 0.22
CAR_WIDTH = 0.108

__all__ = ["CAR_LENGTH", "CAR_WIDTH", "find_overlaps", "box_corners"]


def find_overlaps(x, y, yaw, length=CAR_LENGTH, width=CAR_WIDTH, margin=0.0, group=None):
    """All pairs ``(i, j)``, ``i < j``, of boxes that touch or overlap.

    Boxes are closed rectangles centred at ``(x, y)`` with heading ``yaw``;
    touching edges count as contact. ``length`` and ``width`` are scalars or
    per-box arrays (mixed fleets: cars and larger SUMO vehicles). ``margin``
    is added to every box's length and width, so boxes closer than about
    ``margin`` are reported too. ``group`` (optional int per box, e.g. the
    tick index) restricts pairs to boxes of the same group, so many ticks can
    be checked in a single call. Returns two int64 arrays sorted by (i, j).
    """
    x = np.asarray(x, dtype=float).ravel()
    y = np.asarray(y, dtype=float).ravel()
    yaw = np.asarray(yaw, dtype=float).ravel()
    n = x.size
    if y.size != n or yaw.size != n:
        raise ValueError("x, y and yaw must have the same length")
    empty = np.empty(0, dtype=np.int64)
    # Two boxes can only touch when their centres are within the sum of
    # their half diagonals; a tiny slack keeps exact contact a candidate.
    if np.ndim(length) == 0 and np.ndim(width) == 0 and np.ndim(margin) == 0:  # one size for all: scalars
        hl = 0.5 * (float(length) + float(margin))
        hw = 0.5 * (float(width) + float(margin))
        if n < 2:
            return empty, empty.copy()
        radius = 2.0 * math.hypot(hl, hw) * (1 + 1e-9) + 1e-12
    else:
        hl = 0.5 * (np.broadcast_to(np.asarray(length, dtype=float), (n,)) + margin)
        hw = 0.5 * (np.broadcast_to(np.asarray(width, dtype=float), (n,)) + margin)
        if n < 2:
            return empty, empty.copy()
        radius = 2.0 * float(np.max(np.hypot(hl, hw))) * (1 + 1e-9) + 1e-12
    if group is None and n <= _ALL_PAIRS_MAX:
        # few boxes (a lab fleet): every pair within the radius, without building a tree;
        # pairs come in (i, j) order
        i, j = _all_pairs(n)
        dx, dy = x[j] - x[i], y[j] - y[i]
        near = np.flatnonzero(dx * dx + dy * dy <= radius * radius)
        if near.size == 0:
            return empty, empty.copy()
        i, j = i[near], j[near]
        hit = _sat(x, y, yaw, hl, hw, i, j)
        return i[hit], j[hit]
    if group is None:
        pts = np.column_stack((x, y))
    else:
        g = np.asarray(group).ravel()
        if g.size != n:
            raise ValueError("group must have one entry per box")
        _, gi = np.unique(g, return_inverse=True)
        # Groups sit on separate planes farther apart than the radius.
        pts = np.column_stack((x, y, gi * (2.0 * radius)))
    pairs = cKDTree(pts).query_pairs(radius, output_type="ndarray")
    if pairs.size == 0:
        return empty, empty.copy()
    i = pairs[:, 0].astype(np.int64)
    j = pairs[:, 1].astype(np.int64)
    hit = _sat(x, y, yaw, hl, hw, i, j)
    i, j = i[hit], j[hit]
    order = np.lexsort((j, i))
    return i[order], j[order]


#: Up to this many boxes, candidate pairs come from all pairs (cheaper than a k-d tree).
_ALL_PAIRS_MAX = 64
_PAIRS: dict[int, tuple[np.ndarray, np.ndarray]] = {}


def _all_pairs(n: int) -> tuple[np.ndarray, np.ndarray]:
    p = _PAIRS.get(n)
    if p is None:
        i, j = np.triu_indices(n, 1)
        p = _PAIRS[n] = (i.astype(np.int64), j.astype(np.int64))
    return p


def _sat(x, y, yaw, hl, hw, i, j):
    """Separating-axis test for box pairs (i, j): True where no axis separates."""
    ci, si = np.cos(yaw[i]), np.sin(yaw[i])
    cj, sj = np.cos(yaw[j]), np.sin(yaw[j])
    dx, dy = x[j] - x[i], y[j] - y[i]
    # Dot products between the unit axes of the two boxes.
    c_ll = np.abs(ci * cj + si * sj)  # long_i . long_j  == width_i . width_j
    c_lw = np.abs(-ci * sj + si * cj)  # long_i . width_j == width_i . long_j
    if np.ndim(hl):
        hli, hwi, hlj, hwj = hl[i], hw[i], hl[j], hw[j]
    else:  # one box size for all
        hli = hlj = hl
        hwi = hwj = hw
    ok = np.abs(dx * ci + dy * si) <= hli + hlj * c_ll + hwj * c_lw
    ok &= np.abs(-dx * si + dy * ci) <= hwi + hlj * c_lw + hwj * c_ll
    ok &= np.abs(dx * cj + dy * sj) <= hlj + hli * c_ll + hwi * c_lw
    ok &= np.abs(-dx * sj + dy * cj) <= hwj + hli * c_lw + hwi * c_ll
    return ok


def box_corners(x, y, yaw, length=CAR_LENGTH, width=CAR_WIDTH):
    """Corners (n, 4, 2), counter-clockwise; for drawing and for tests."""
    x, y, yaw = (np.atleast_1d(np.asarray(a, dtype=float)) for a in (x, y, yaw))
    hl = 0.5 * np.broadcast_to(np.asarray(length, dtype=float), x.shape)
    hw = 0.5 * np.broadcast_to(np.asarray(width, dtype=float), x.shape)
    c, s = np.cos(yaw), np.sin(yaw)
    sl, sw = np.array([1.0, 1.0, -1.0, -1.0]), np.array([-1.0, 1.0, 1.0, -1.0])
    lx, ly = hl[:, None] * sl, hw[:, None] * sw
    cx = x[:, None] + lx * c[:, None] - ly * s[:, None]
    cy = y[:, None] + lx * s[:, None] + ly * c[:, None]
    return np.stack((cx, cy), axis=-1)
