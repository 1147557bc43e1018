"""Compiled paths of ``trajectory.checks._segment_maxima`` and ``sampled_maxima``, and the look-up
of ``segment_maxima``'s memory.

The same IEEE operations in the same order as the numpy code of ``trajectory/checks.py``
(``_tau_polys``, ``_polymul``, ``_polyder``, ``_curvature_candidates`` up to the eigenvalues;
``_hermite``'s velocity and acceleration, ``hermite._curvature``, the argmax), so the same bits
(``tests/equivalence/test_fast_paths.py``); the eigenvalues stay numpy's (LAPACK), and so does
hypot (numpy may use its own SIMD version).
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.kernels.hermite import abs_curvature_at, hermite_acceleration
from numba import types

from cpm_traffic.kernels.jit import B1W, F1, F1W, F2, F3W, I1, i8, kernel, search_left, void

_TINY_LEAD = 1e-9


@kernel(void(F2, F2, F2, F2, F1, F3W))
def _companion_kernel(p0, v0, p1, v1, dt, comp):
    """Companion matrices (S, 5, 5) of the quintics whose roots are the curvature's stationary points."""
    n = np.zeros(3)
    vx = np.zeros(3)
    vy = np.zeros(3)
    d = np.zeros(5)
    dn = np.zeros(2)
    dd = np.zeros(4)
    p = np.zeros(6)
    q = np.zeros(6)
    for r in range(dt.shape[0]):
        h = dt[r]
        c1x, c1y = v0[r, 0] * h, v0[r, 1] * h  # m0
        m1x, m1y = v1[r, 0] * h, v1[r, 1] * h
        dx, dy = p1[r, 0] - p0[r, 0], p1[r, 1] - p0[r, 1]
        c2x, c2y = 3.0 * dx - 2.0 * c1x - m1x, 3.0 * dy - 2.0 * c1y - m1y
        c3x, c3y = c1x + m1x - 2.0 * dx, c1y + m1y - 2.0 * dy
        n[0] = 2.0 * (c1x * c2y - c1y * c2x)
        n[1] = 6.0 * (c1x * c3y - c1y * c3x)
        n[2] = 6.0 * (c2x * c3y - c2y * c3x)
        vx[0], vx[1], vx[2] = c1x, 2.0 * c2x, 3.0 * c3x
        vy[0], vy[1], vy[2] = c1y, 2.0 * c2y, 3.0 * c3y
        for j in range(5):  # _polymul(vx, vx) + _polymul(vy, vy)
            ax = 0.0
            ay = 0.0
            for i in range(3):
                if 0 <= j - i < 3:
                    ax += vx[i] * vx[j - i]
                    ay += vy[i] * vy[j - i]
            d[j] = ax + ay
        dn[0], dn[1] = n[1] * 1.0, n[2] * 2.0
        for i in range(4):
            dd[i] = d[i + 1] * (i + 1.0)
        finite = True
        for j in range(6):  # 2 _polymul(dn, d) - 3 _polymul(n, dd)
            a = 0.0
            for i in range(2):
                if 0 <= j - i < 5:
                    a += dn[i] * d[j - i]
            b = 0.0
            for i in range(3):
                if 0 <= j - i < 4:
                    b += n[i] * dd[j - i]
            p[j] = 2.0 * a - 3.0 * b
            if not (p[j] - p[j] == 0.0):  # inf or NaN
                finite = False
        scale = 0.0
        for j in range(6):
            if not finite:
                p[j] = 0.0
            a = abs(p[j])
            if a > scale:
                scale = a
        if scale == 0.0:
            scale = 1.0
        for j in range(6):
            q[j] = p[j] / scale
        lead = q[5]
        if abs(lead) < _TINY_LEAD:
            lead = -_TINY_LEAD if lead < 0 else _TINY_LEAD
        for i in range(5):
            for j in range(5):
                comp[r, i, j] = 0.0
        for i in range(1, 5):
            comp[r, i, i - 1] = 1.0
        for i in range(5):
            comp[r, i, 4] = -q[i] / lead



@kernel(void(F2, F2, F2, F2, F1, F1, F2, F1W, F1W, F3W))
def _maxima_kernel(p0, v0, p1, v1, dt, grid, cand, k_out, tau_out, acc_ends):
    """Per segment: the largest |curvature| at the taus ``grid`` then ``cand[r]`` (NaN counts as
    inf, the first largest wins) and its tau; the acceleration at tau 0 and 1 (S, 2, 2)."""
    ng, nc = grid.shape[0], cand.shape[1]
    for r in range(dt.shape[0]):
        inv = 1.0 / dt[r]
        dx, dy = p1[r, 0] - p0[r, 0], p1[r, 1] - p0[r, 1]
        ux0, uy0, ux1, uy1 = v0[r, 0], v0[r, 1], v1[r, 0], v1[r, 1]
        best = -1.0
        best_t = 0.0
        for m in range(ng + nc):
            t = grid[m] if m < ng else cand[r, m - ng]
            k = abs_curvature_at(t, inv, dx, dy, ux0, uy0, ux1, uy1)
            if m == 0 or k > best:
                best, best_t = k, t
        k_out[r] = best
        tau_out[r] = best_t
        for e in range(2):
            acc_ends[r, e, 0] = hermite_acceleration(float(e), inv, dx, ux0, ux1)
            acc_ends[r, e, 1] = hermite_acceleration(float(e), inv, dy, uy0, uy1)


_U1, _U2 = (types.Array(types.uint64, d, "A", readonly=True) for d in (1, 2))


@kernel(i8(_U2, _U1, _U2, _U1, I1, F1, F1, F1W, F1W, B1W))
def _recall_kernel(bits, h, seen_bits, seen_h, order, seen_k, seen_a, k, a, miss):
    """``segment_maxima``'s look-up in one remembered call: for each row still ``miss``, the first
    remembered row of its hash (``seen_h`` ascending, ``order`` their rows) gives its values when
    its bits are the same; that row is no longer ``miss``. Returns the rows still missing."""
    left = 0
    n_seen = seen_h.shape[0]
    for r in range(h.shape[0]):
        if not miss[r]:
            continue
        at = search_left(seen_h, h[r])
        if at > n_seen - 1:
            at = n_seen - 1
        hit = n_seen > 0 and seen_h[at] == h[r]
        if hit:
            j = order[at]
            for c in range(bits.shape[1]):
                if seen_bits[j, c] != bits[r, c]:
                    hit = False
                    break
        if hit:
            k[r] = seen_k[order[at]]
            a[r] = seen_a[order[at]]
            miss[r] = False
        else:
            left += 1
    return left
