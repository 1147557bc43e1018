"""Scalar compiled cubic Hermite arithmetic, the one the kernels share.

Two forms of the same cubic, each written once:

- the basis form (``hermite_velocity``, ``hermite_acceleration``, ``hermite_position``,
  ``abs_curvature_at``): the operations of ``trajectory.hermite._hermite``, the vectorised numpy
  version, in its order, so the same bits (``tests/kernels/test_hermite_kernels.py``); used by
  the limit checks (``kernels/checks.py``) and the plan shaping screen (``kernels/plan_shaping.py``);
- the power form in seconds since the segment's start (``power_form``, coefficients as
  ``trajectory.hermite.segment_coefficients`` computes them): what a car samples its reference
  with (``evaluate``, ``TrajectoryStore.segment_at``).
"""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.kernels.jit import B1W, F1, F1W, F2, F3W, I1, I1W, kernel, njit, void

#: Below this speed (m/s) curvature (and so yaw rate) is reported as 0: the
#: formula divides by |v|^3 and the heading of a (nearly) standing reference is
#: meaningless, so a stop would otherwise produce arbitrary huge values.
MIN_SPEED_FOR_CURVATURE = 1e-3
_MIN_S2 = MIN_SPEED_FOR_CURVATURE**2

_NS_PER_S = 1e9


# --- basis form: tau in [0, 1], chord d = p1 - p0, end velocities u0, u1, inv = 1 / duration ---


@njit
def hermite_position(t, dt, x0, x1, u0, u1):
    """One component of the position at tau ``t`` (``dt`` the segment's duration in s)."""
    t2 = t * t
    t3 = t2 * t
    h01 = 3.0 * t2 - 2.0 * t3
    h00 = 1.0 - h01
    h10 = t3 - 2.0 * t2 + t
    h11 = t3 - t2
    return h00 * x0 + h01 * x1 + dt * (h10 * u0 + h11 * u1)


@njit
def hermite_velocity(t, inv, d, u0, u1):
    """One component of the velocity at tau ``t``; m = v dt, so dt cancels on the u0/u1 terms."""
    t2 = t * t
    dh01 = (6.0 * (t - t2)) * inv
    dh10 = 3.0 * t2 - 4.0 * t + 1.0
    dh11 = 3.0 * t2 - 2.0 * t
    return dh01 * d + dh10 * u0 + dh11 * u1


@njit
def hermite_acceleration(t, inv, d, u0, u1):
    """One component of the acceleration at tau ``t`` (affine in tau)."""
    ddh01 = (6.0 - 12.0 * t) * (inv * inv)
    ddh10 = (6.0 * t - 4.0) * inv
    ddh11 = (6.0 * t - 2.0) * inv
    return ddh01 * d + ddh10 * u0 + ddh11 * u1


@njit
def curvature_of(vx, vy, ax, ay):
    """Signed curvature (vx ay - vy ax) / (sqrt(s2) s2), s2 = |v|^2; 0 below the speed threshold
    (also for NaN)."""
    num = vx * ay
    num -= vy * ax
    s2 = vx * vx
    s2 += vy * vy
    if s2 >= _MIN_S2:
        den = math.sqrt(s2)
        den *= s2
        return num / den
    return 0.0


@njit
def abs_curvature_at(t, inv, dx, dy, ux0, uy0, ux1, uy1):
    """|curvature| at tau ``t`` of a segment (0 below the speed threshold, NaN as inf)."""
    k = abs(curvature_of(hermite_velocity(t, inv, dx, ux0, ux1), hermite_velocity(t, inv, dy, uy0, uy1),
                         hermite_acceleration(t, inv, dx, ux0, ux1), hermite_acceleration(t, inv, dy, uy0, uy1)))
    if k != k:
        k = np.inf
    return k


@kernel(void(F1, F1, F1, F1, F1W))
def _curvature_kernel(vx, vy, ax, ay, out):
    """``curvature_of`` element by element."""
    for j in range(out.shape[0]):
        out[j] = curvature_of(vx[j], vy[j], ax[j], ay[j])


# --- power form: p(s) = c0 + c1 s + c2 s^2 + c3 s^3, s in seconds since the segment's start ----


@njit
def power_form(c0, c1, c2, c3, s):
    """One component's (position, velocity, acceleration, jerk) at s, by Horner."""
    s3 = s * 3.0
    s6 = s3 + s3
    return ((c3 * s + c2) * s + c1) * s + c0, (c3 * s3 + c2 + c2) * s + c1, c3 * s6 + c2 + c2, c3 * 6.0


@njit
def _segment(t_ns, q, i):
    """The segment of query time q: i with t_i <= q < t_(i+1), clipped to [0, n - 2] (numpy's
    ``clip(searchsorted(t, q, 'right') - 1, 0, n - 2)`` on sorted knots). ``i`` is a guess (the
    previous query's segment): kept if right, else its successor if right, else bisection."""
    last = t_ns.shape[0] - 2
    if (i == 0 or t_ns[i] <= q) and (i == last or q < t_ns[i + 1]):
        return i
    if i < last and t_ns[i + 1] <= q and (i + 1 == last or q < t_ns[i + 2]):
        return i + 1
    lo, hi = 0, last + 2  # the number of knots <= q
    while lo < hi:
        mid = (lo + hi) >> 1
        if t_ns[mid] <= q:
            lo = mid + 1
        else:
            hi = mid
    return min(max(lo - 1, 0), last)


@kernel(void(I1, I1, I1W))
def _segment_index_kernel(t_ns, q, out):
    i = 0
    for j in range(q.shape[0]):
        i = _segment(t_ns, q[j], i)
        out[j] = i


@kernel(void(I1, F2, I1, F3W, B1W))
def _evaluate_kernel(t_ns, coef, q, out, valid):
    """Per query: valid = t_0 <= q <= t_last; its segment's ``power_form`` (rows of ``coef`` as
    ``segment_coefficients`` returns them) at s = (q - t_i) / 1e9 into out (4, 2, m): position,
    velocity, acceleration, jerk of x and y; NaN where invalid."""
    t_first, t_last = t_ns[0], t_ns[t_ns.shape[0] - 1]
    i = 0
    for j in range(q.shape[0]):
        qq = q[j]
        ok = t_first <= qq and qq <= t_last
        valid[j] = ok
        if not ok:
            for f in range(4):
                out[f, 0, j] = out[f, 1, j] = np.nan
            continue
        i = _segment(t_ns, qq, i)
        s = (qq - t_ns[i]) * (1.0 / _NS_PER_S)  # small exact int64 difference -> s
        for a in range(2):  # x, y
            out[0, a, j], out[1, a, j], out[2, a, j], out[3, a, j] = power_form(
                coef[a, i], coef[2 + a, i], coef[4 + a, i], coef[6 + a, i], s)
