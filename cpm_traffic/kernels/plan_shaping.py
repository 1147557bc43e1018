"""Compiled screen of ``trajectory.shaping.PlanBuffer._search``: which cars' segments beside a knot are near a limit.

The guard levels are arguments, not constants compiled in, since they are the shaping module's
tuning.

The screen is the numpy code it replaces, car by car, in the same IEEE operations in the same
order: ``sampled_maxima`` (17 samples, the loop of ``kernels/checks.py``'s ``_maxima_kernel``) of the
segments left-knot-right, with the knot's velocity as it is and positions as ``_search``'s score
places them. ``hypot`` is the C library's, as numpy's (``tests/equivalence/test_plan_buffer_fast_paths.py``
compares them bit for bit).
"""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels.jit import B1W, F1, F2, F2W, I1, b1, f8, kernel, maximum, njit, void
from cpm_traffic.kernels.hermite import abs_curvature_at, hermite_acceleration


@njit
def _sampled_ratio(p0x, p0y, u0x, u0y, p1x, p1y, u1x, u1y, dt, grid, gk, ga):
    """max(k / gk, a / ga) of one segment: k the largest |curvature| at ``grid`` (NaN as inf), a
    the larger |acceleration| at its ends (NaN as inf): ``sampled_maxima`` then the ratios."""
    inv = 1.0 / dt
    dx, dy = p1x - p0x, p1y - p0y
    best = -1.0
    for m in range(grid.shape[0]):
        k = abs_curvature_at(grid[m], inv, dx, dy, u0x, u0y, u1x, u1y)
        if m == 0 or k > best:
            best = k
    a = -1.0
    nan = False
    for e in range(2):
        ax = hermite_acceleration(float(e), inv, dx, u0x, u1x)
        ay = hermite_acceleration(float(e), inv, dy, u0y, u1y)
        h = math.hypot(ax, ay)
        if h != h:
            nan = True
        elif h > a:
            a = h
    if nan:
        a = np.inf
    rk, ra = best / gk, a / ga
    return rk if rk >= ra else ra


@kernel(void(F2, F2, F2, I1, f8, f8, b1, F1, f8, f8, f8, B1W, B1W, F2W))
def _screen_kernel(left, knot, right, rows, dt1, dt2, stop_follow, grid, gk, ga, screen, ok_out, near_out, pos_out):
    """Per row ``rows[j]``: ``ok_out[j]`` whether ``_search`` takes it (moving knot, finite points,
    ``stop_follow`` or a moving right knot); ``near_out[j]`` whether its sampled score (the larger
    ratio of its two segments) is above ``screen``; ``pos_out[j]`` the positions of knot and right
    as the score places them (x1, y1, x2, y2), where ok."""
    for j in range(rows.shape[0]):
        r = rows[j]
        near_out[j] = False
        sl = math.hypot(left[r, 2], left[r, 3])
        sk = math.hypot(knot[r, 2], knot[r, 3])
        sr = math.hypot(right[r, 2], right[r, 3])
        ok = sk > 0.0 and (stop_follow or sr > 0.0)
        for c in range(4):
            if not (np.isfinite(left[r, c]) and np.isfinite(knot[r, c]) and np.isfinite(right[r, c])):
                ok = False
        ok_out[j] = ok
        if not ok:
            continue
        vx, vy = knot[r, 2], knot[r, 3]
        n = sk if sk >= 1e-12 else 1e-12
        ux, uy = vx / n, vy / n
        if sl == 0.0:  # knot turns about its rest point
            d0 = math.hypot(knot[r, 0] - left[r, 0], knot[r, 1] - left[r, 1])
            p1x, p1y = left[r, 0] + d0 * ux, left[r, 1] + d0 * uy
        else:
            p1x, p1y = knot[r, 0], knot[r, 1]
        if sr == 0.0:  # right is a rest point on knot's tangent
            d = math.hypot(right[r, 0] - knot[r, 0], right[r, 1] - knot[r, 1])
            p2x, p2y = p1x + d * ux, p1y + d * uy
        else:
            p2x, p2y = right[r, 0], right[r, 1]
        s1 = _sampled_ratio(left[r, 0], left[r, 1], left[r, 2], left[r, 3], p1x, p1y, vx, vy, dt1, grid, gk, ga)
        s2 = _sampled_ratio(p1x, p1y, vx, vy, p2x, p2y, right[r, 2], right[r, 3], dt2, grid, gk, ga)
        near_out[j] = (s1 if s1 >= s2 else s2) > screen
        pos_out[j, 0], pos_out[j, 1], pos_out[j, 2], pos_out[j, 3] = p1x, p1y, p2x, p2y


@kernel(void(F2, I1, I1, F1, F1, F1, F2W))
def _joint_velocities_kernel(v_base, turns, scales, x, cos_t, sin_t, v):
    """``PlanBuffer._joint``'s knot velocities for its parameters ``x`` (the turns' cosines and sines
    numpy's): knots ``turns`` turned by x[i] and scaled by 1 + x[nt + i], knots ``scales`` scaled by
    1 + x[2 nt + j], the others as ``v_base``; the numpy expressions' operations in their order."""
    nt = turns.shape[0]
    for r in range(v_base.shape[0]):
        v[r, 0] = v_base[r, 0]
        v[r, 1] = v_base[r, 1]
    for i in range(nt):
        r = turns[i]
        a, b = v_base[r, 0], v_base[r, 1]
        f = 1.0 + x[nt + i]
        v[r, 0] = (cos_t[i] * a - sin_t[i] * b) * f
        v[r, 1] = (sin_t[i] * a + cos_t[i] * b) * f
    for j in range(scales.shape[0]):
        r = scales[j]
        f = 1.0 + x[2 * nt + j]
        v[r, 0] = v_base[r, 0] * f
        v[r, 1] = v_base[r, 1] * f


@kernel(f8(F1, F2, f8, f8))
def _window_ratio_kernel(k, acc_norm, gk, ga):
    """The largest max(k / gk, a / ga) over the segments, a the larger |acceleration| at a segment's
    ends (NaN as inf), as numpy's maximum and max take them (NaN propagates)."""
    out = 0.0
    for r in range(k.shape[0]):
        a = maximum(acc_norm[r, 0], acc_norm[r, 1])
        if a != a:
            a = math.inf
        q = maximum(k[r] / gk, a / ga)
        out = q if r == 0 else maximum(out, q)
    return out
