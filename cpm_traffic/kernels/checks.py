"""Compiled paths of ``trajectory.checks._segment_maxima`` and ``sampled_maxima``, and the look-up
of ``segment_maxima``'s memory.

The same IEEE operations in the same order as the numpy code of ``trajectory/checks.py``
(``_tau_polys``, ``_polymul``, ``_polyder``, ``_curvature_candidates`` up to the quintic whose
roots are the curvature's stationary points; ``_hermite``'s velocity and acceleration,
``hermite._curvature``, the argmax), so the same bits (``tests/equivalence/test_fast_paths.py``).
The quintic's roots differ: numpy's path takes the real parts of all five companion-matrix
eigenvalues (LAPACK, ~0.4 us a segment in batches), the compiled one finds the real roots in
[0, 1] directly (:func:`_stationary_kernel`, ~0.1 us). The largest |curvature| of a segment is
at an end or at a real root, so both find the same maximum to rounding (|k| is stationary
there: a root off by e moves it by O(e^2)); ``tests/kernels/test_stationary_roots.py``. hypot
stays numpy's (numpy may use its own SIMD version).
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.kernels.hermite import abs_curvature_at, hermite_acceleration
from numba import types

from cpm_traffic.kernels.jit import B1W, F1, F1W, F2, F2W, F3W, I1, i8, kernel, njit, search_left, void

@njit
def _quintic(p0, v0, p1, v1, dt, r, n, vx, vy, d, dn, dd, p, q):
    """Row ``r``'s quintic P = 2 N' D - 3 N D' into ``q`` (ascending, scaled to a largest
    |coefficient| of 1; all zero where it overflowed), as ``_curvature_candidates`` builds it."""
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


@njit
def _horner(c, k, deg, x):
    """Row ``k`` of ``c`` (ascending coefficients of a polynomial of degree ``deg``) at ``x``."""
    v = c[k, deg]
    for i in range(deg - 1, -1, -1):
        v = v * x + c[k, i]
    return v


@njit
def _root_between(c, k, deg, lo, hi, f_lo):
    """The root in [lo, hi] of row ``k`` of ``c``, monotone there with a sign change (``f_lo`` its
    value at lo): Newton steps on its derivative (row k + 1), bisection where one leaves the
    bracket, until the bracket is a few ulp wide."""
    x = 0.5 * (lo + hi)
    for _ in range(100):
        f = _horner(c, k, deg, x)
        if f == 0.0:
            return x
        if (f < 0.0) == (f_lo < 0.0):
            lo, f_lo = x, f
        else:
            hi = x
        if hi - lo <= 4e-16 * max(1.0, abs(x)):
            break
        g = _horner(c, k + 1, deg - 1, x) * deg  # (row k + 1 is the derivative over deg)
        nx = x - f / g if g != 0.0 else lo - 1.0
        if not (lo < nx < hi):
            nx = 0.5 * (lo + hi)
        if nx == x:
            break
        x = nx
    return x


@njit
def _interior_roots(c, deg0, roots, found):
    """The real roots in (0, 1) of row 0 of ``c`` (ascending coefficients, degree ``deg0``) into
    ``roots[1:m + 1]`` ascending; returns m. Rows 1 to ``deg0`` of ``c`` are overwritten with its
    derivatives (row k: the k-th over deg0! / (deg0 - k)!, degree deg0 - k).

    Roots of each derivative bracket those of the polynomial above it: from the linear
    (deg0 - 1)-th derivative up, a polynomial is monotone between its derivative's roots, so each
    of those intervals holds one root at most, found where the sign changes."""
    for k in range(1, deg0 + 1):
        deg = deg0 - k
        for j in range(deg + 1):
            c[k, j] = c[k - 1, j + 1] * (j + 1.0) / (deg + 1.0)
    m = 0  # roots in (0, 1) of row deg0 (a constant): none
    for k in range(deg0 - 1, -1, -1):
        deg = deg0 - k
        roots[0] = 0.0
        roots[m + 1] = 1.0
        cnt = 0
        a = 0.0
        fa = _horner(c, k, deg, a)
        for i in range(m + 1):
            b = roots[i + 1]
            fb = _horner(c, k, deg, b)
            if fa == 0.0:
                if cnt == 0 or found[cnt - 1] != a:
                    found[cnt] = a
                    cnt += 1
            elif fb != 0.0 and (fa < 0.0) != (fb < 0.0):
                found[cnt] = _root_between(c, k, deg, a, b, fa)
                cnt += 1
            a, fa = b, fb
        if fa == 0.0 and (cnt == 0 or found[cnt - 1] != a):
            found[cnt] = a
            cnt += 1
        m = 0
        for i in range(cnt):  # the interior ones bound the intervals of the next degree
            if 0.0 < found[i] < 1.0:
                roots[m + 1] = found[i]
                m += 1
    return m


@kernel(void(F2, F2, F2, F2, F1, F2W))
def _stationary_kernel(p0, v0, p1, v1, dt, cand):
    """Per row: the real roots in (0, 1) of its quintic (``_quintic``: the stationary points of
    |k|), ascending, in ``cand`` (S, 5); the columns without a root hold 0 (an end, which the
    samples have anyway)."""
    n = np.zeros(3)
    vx = np.zeros(3)
    vy = np.zeros(3)
    d = np.zeros(5)
    dn = np.zeros(2)
    dd = np.zeros(4)
    p = np.zeros(6)
    q = np.zeros(6)
    c = np.zeros((6, 6))
    roots = np.zeros(7)
    found = np.zeros(7)
    for r in range(dt.shape[0]):
        _quintic(p0, v0, p1, v1, dt, r, n, vx, vy, d, dn, dd, p, q)
        for j in range(6):
            c[0, j] = q[j]
        m = _interior_roots(c, 5, roots, found)
        for j in range(5):
            cand[r, j] = roots[j + 1] if j < m else 0.0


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
