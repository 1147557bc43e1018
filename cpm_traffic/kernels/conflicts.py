"""Compiled lookup of the ConflictMap's table (``traffic.conflict_map.ConflictMap.conflict``)."""

from __future__ import annotations

import numpy as np
from numba import types

from cpm_traffic.kernels.jit import b1, f8, i8, kernel, njit, search_left


def _bound(x) -> float:
    """A stretch end as numpy compares it with the float32 table: a Python float or int is rounded
    to float32 first (NumPy 2's weak scalars), a numpy float64 is compared in float64."""
    return float(np.float32(x)) if type(x) in (float, int) else float(x)


_F4_1, _F4_2 = (types.Array(types.float32, d, "A", readonly=True) for d in (1, 2))
_I8_1 = types.Array(types.int64, 1, "A", readonly=True)


@njit
def _pair(codes, code):
    """Index of ``code`` in the ascending ``codes``, -1 if absent."""
    lo = search_left(codes, code)
    return lo if lo < codes.shape[0] and codes[lo] == code else -1


@njit
def _lookup(codes, starts, table, pos, lane_starts, code, kb, a0, a1, b0, b1):
    """A run of lane pair ``code`` with its point of a in [a0, a1] that starts at or before b1 and
    ends at or after b0 (a run's points lie in order along b), if [b0, b1] holds a point of lane
    ``kb`` at all (a stretch between two neighbouring points holds none)."""
    k = _pair(codes, code)
    if k < 0:
        return False
    for r in range(starts[k], starts[k + 1]):
        if table[r, 0] >= a0 and table[r, 0] <= a1 and table[r, 1] <= b1 and table[r, 2] >= b0:
            for j in range(lane_starts[kb], lane_starts[kb + 1]):
                if pos[j] >= b0 and pos[j] <= b1:
                    return True
            return False
    return False


@kernel(b1(_I8_1, _I8_1, _F4_2, _F4_1, _I8_1, i8, i8, f8, f8, f8, f8))
def _conflict_kernel(codes, starts, table, pos, lane_starts, code, kb, a0, a1, b0, b1):
    """``ConflictMap.conflict``: :func:`_lookup`. The comparisons are numpy's point-by-point ones on
    the same float32 positions (in float64: exact; ``_bound`` rounds the stretch ends as numpy would)."""
    return _lookup(codes, starts, table, pos, lane_starts, code, kb, a0, a1, b0, b1)


@kernel(b1(_I8_1, _I8_1, _F4_2, _F4_1, _I8_1, i8, i8, f8, f8, f8, f8))
def _conflict_kernel_f32(codes, starts, table, pos, lane_starts, code, kb, a0, a1, b0, b1):
    """:func:`_conflict_kernel` with the stretch ends rounded to float32 here: ``_bound`` of Python
    floats (the intersection manager's stretches), without four Python calls."""
    return _lookup(codes, starts, table, pos, lane_starts, code, kb, np.float64(np.float32(a0)),
                   np.float64(np.float32(a1)), np.float64(np.float32(b0)), np.float64(np.float32(b1)))


@kernel(f8(_I8_1, _I8_1, _F4_2, _F4_1, _I8_1, i8, i8, f8, f8, f8, f8))
def _conflict_last_f32(codes, starts, table, pos, lane_starts, code, kb, a0, a1, b0, b1):
    """The largest position of a point of lane ``kb`` in [b0, b1] that conflicts with a point of lane
    a in [a0, a1] (the stretch ends rounded as :func:`_conflict_kernel_f32` rounds them), -inf if
    none: ``_conflict_kernel_f32`` is True exactly when this is not -inf. A point of b stays in a
    stretch [b0', b1] whose start b0' only grows while b0' <= that position, so the intersection
    manager tests that alone to know a conflict holds."""
    a0, a1 = np.float64(np.float32(a0)), np.float64(np.float32(a1))
    b0, b1 = np.float64(np.float32(b0)), np.float64(np.float32(b1))
    best = -np.inf
    k = _pair(codes, code)
    if k < 0:
        return best
    first, last = lane_starts[kb], lane_starts[kb + 1]
    for r in range(starts[k], starts[k + 1]):
        if table[r, 0] >= a0 and table[r, 0] <= a1 and table[r, 1] <= b1 and table[r, 2] >= b0:
            hi = min(np.float64(table[r, 2]), b1)
            lo = max(np.float64(table[r, 1]), b0)
            j = last - 1  # (the run's points are consecutive points of b: the last one up to hi is in it)
            while j >= first and pos[j] > hi:
                j -= 1
            if j >= first and pos[j] >= lo and pos[j] > best:
                best = np.float64(pos[j])
    return best
