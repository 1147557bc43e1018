"""Compiled path of ``planning.geometry.LaneGeometry.locate``: points on the entries' sampled lines.

The same IEEE operations in the same order as the numpy code (``LaneGeometry._locate_numpy``), so
the same bits (``tests/equivalence/test_planner_fast_paths.py``); the heading's cosine and sine
stay numpy's (it may use its own SIMD versions), between the two kernels.
"""

from __future__ import annotations

import math

from cpm_traffic.kernels.jit import B1W, F1, F1W, F2, F2W, I1, clip, kernel, nan_to_num, void

_STUB_RATIO = 0.5  #: planning.geometry.STUB_RATIO (its one definition: a compile-time constant here)


@kernel(void(I1, F1, F1, I1, I1, F1, F1, F1, F2, F1, F1, F2W, F1W, F1W, B1W))
def _locate_kernel(entries, lane_pos, behind, offsets, counts, ratio, back_m, spacing, xy, heading, stretch,
                   out_xy, out_head, out_rate, ok):
    """Per car: the interpolated line point (before the lateral offset), heading and stretch rate
    (divided by the stub's ratio before a stub), and whether its entry is a real one (>= 0)."""
    for r in range(entries.shape[0]):
        e = entries[r]
        ok[r] = e >= 0
        if e < 0:
            e = 0
        if e >= offsets.shape[0]:
            raise IndexError("an entry beyond the geometry's entries")
        pos = nan_to_num(lane_pos[r])
        q = ratio[e]
        stub = pos < 0.0 and q < _STUB_RATIO and q > 0.0
        if not stub:
            pos = pos * q
        f = (pos - behind[r] + back_m[e]) / spacing[e]
        c = counts[e]
        f = clip(f, 0.0, c - 1.0)
        i0 = 0 if f != f else int(math.floor(f))  # (numpy's NaN -> int64 is the lowest int64, clipped to 0)
        hi = c - 2
        if hi < 0:
            hi = 0
        if i0 < 0:
            i0 = 0
        if i0 > hi:
            i0 = hi
        w = clip(f - i0, 0.0, 1.0)
        g0 = offsets[e] + i0
        g1 = g0 + 1
        last = offsets[e] + c - 1
        if last < g1:
            g1 = last
        u = 1 - w
        out_xy[r, 0] = u * xy[g0, 0] + w * xy[g1, 0]
        out_xy[r, 1] = u * xy[g0, 1] + w * xy[g1, 1]
        out_head[r] = u * heading[g0] + w * heading[g1]
        rate = u * stretch[g0] + w * stretch[g1]
        out_rate[r] = rate / q if stub else rate


@kernel(void(F2W, F1, F1, F1, B1W, F2W, F2W))
def _locate_finish_kernel(out_xy, cos_h, sin_h, lateral, ok, tangent, normal):
    """Tangents and normals from the heading's cosine and sine, the lateral offset along the normal,
    NaN points for the cars without an entry."""
    for r in range(out_xy.shape[0]):
        c, s = cos_h[r], sin_h[r]
        tangent[r, 0], tangent[r, 1] = c, s
        normal[r, 0], normal[r, 1] = -s, c
        lat = nan_to_num(lateral[r])
        if ok[r]:
            out_xy[r, 0] = out_xy[r, 0] + -s * lat
            out_xy[r, 1] = out_xy[r, 1] + c * lat
        else:
            out_xy[r, 0] = math.nan
            out_xy[r, 1] = math.nan
