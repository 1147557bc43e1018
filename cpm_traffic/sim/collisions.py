"""Overlap tests between oriented car boxes, for a whole fleet at once.

Candidate pairs are centres closer than the largest box diagonal, found in a
grid of cells that size (compiled; a k-d tree where the grid cannot answer, and
for many ticks checked at once), so cost grows with the number of cars, not
its square; the exact separating-axis test then runs on every candidate. For
a few hundred boxes all pairs are tested for distance instead.
"""

from __future__ import annotations

import functools
import math

import numpy as np
from scipy.spatial import cKDTree

from cpm_traffic.kernels.collisions import _all_pairs_kernel, _grid_pairs_kernel, _sat_kernel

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
    n = x.shape[0] if type(x) is np.ndarray and x.ndim == 1 else -1
    if 2 <= n <= _ALL_PAIRS_MAX and group is None and _plain(x, n) and _plain(y, n) and _plain(yaw, n) \
            and type(length) in _SCALARS and type(width) in _SCALARS and type(margin) in _SCALARS:
        # the runner's call every tick (a lab fleet, one box size): the all-pairs path below, without
        # its argument handling (the sizes' arrays and radius computed once)
        hl, hw, radius = _sizes(length, width, margin)
        out = np.empty((2, n * (n - 1) // 2), dtype=np.int64)
        k = _all_pairs_kernel(x, y, yaw, hl, hw, radius, out)
        return out[0, :k].copy(), out[1, :k].copy()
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
    hl = np.full(1, hl) if np.ndim(hl) == 0 else np.ascontiguousarray(hl)  # one size for all: one entry
    hw = np.full(1, hw) if np.ndim(hw) == 0 else np.ascontiguousarray(hw)
    if group is None and n <= _ALL_PAIRS_MAX:
        # few boxes (a lab fleet): every pair within the radius, without building a tree;
        # pairs come in (i, j) order
        out = np.empty((2, n * (n - 1) // 2), dtype=np.int64)
        k = _all_pairs_kernel(x, y, yaw, hl, hw, radius, out)
        return out[0, :k].copy(), out[1, :k].copy()
    if group is None:
        # many boxes, one plane: a grid of radius cells (compiled) finds the same pairs as the tree
        # in ~a third of its time at 1000 boxes; the tree where the grid cannot answer
        out = np.empty((2, 4 * n + 64), dtype=np.int64)
        k = _grid_pairs_kernel(x, y, yaw, hl, hw, radius, out)
        if k >= 0:
            return out[0, :k].copy(), out[1, :k].copy()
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
    i = np.ascontiguousarray(pairs[:, 0], dtype=np.int64)
    j = np.ascontiguousarray(pairs[:, 1], dtype=np.int64)
    hit = np.empty(i.size, dtype=np.bool_)
    _sat_kernel(x, y, yaw, hl, hw, i, j, hit)
    i, j = i[hit], j[hit]
    order = np.lexsort((j, i))
    return i[order], j[order]


#: Up to this many boxes, candidate pairs come from all pairs: cheaper than building and querying a
#: k-d tree every tick up to ~450 boxes at the grids' densities (100 boxes: 6 against 27 us).
_ALL_PAIRS_MAX = 384
_SCALARS = (float, int)


def _plain(a, n: int) -> bool:
    return type(a) is np.ndarray and a.dtype == np.float64 and a.shape == (n,)


@functools.lru_cache(maxsize=16)
def _sizes(length, width, margin):
    """Half sizes (one entry each, read-only) and candidate radius of one box size for all, as
    :func:`find_overlaps` computes them."""
    hl = 0.5 * (float(length) + float(margin))
    hw = 0.5 * (float(width) + float(margin))
    radius = 2.0 * math.hypot(hl, hw) * (1 + 1e-9) + 1e-12
    hl, hw = np.full(1, hl), np.full(1, hw)
    hl.setflags(write=False)
    hw.setflags(write=False)
    return hl, hw, radius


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
