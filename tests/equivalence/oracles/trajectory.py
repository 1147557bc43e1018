"""Frozen numpy implementations of Hermite evaluation (the basis form, the power-form Horner over
gathered coefficients, curvature): the references ``cpm_traffic.trajectory.hermite``, the
trajectory store's compiled lookup and ``trajectory.checks.segment_maxima`` must reproduce bit for bit.

These copies stay as they are: changing one changes what the equivalence tests guard.
"""

import numpy as np

from cpm_traffic.trajectory import hermite as H

def old_hermite(p0, v0, p1, v1, dt_s, tau):
    """Evaluate cubic Hermite segments (reference section 4, basis form).

    ``p0, v0, p1, v1`` have shape (..., 2); ``dt_s`` (segment duration in s)
    and ``tau`` (normalised time in [0, 1], extrapolates outside) have shape
    (...). Everything broadcasts, e.g. segments (S, 1, 2) against query times
    (S, M) or (1, M). The basis form reproduces p0/v0 at tau=0 and p1/v1 at
    tau=1 exactly (the non-zero basis weight there is exactly 1).

    Works per component on (...)-shaped arrays: broadcasting against a
    trailing axis of length 2 would make numpy's inner loops 2 long (slow).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    v1 = np.asarray(v1, dtype=np.float64)
    dt = np.asarray(dt_s, dtype=np.float64)
    t = np.asarray(tau, dtype=np.float64)
    shape = np.broadcast_shapes(p0.shape[:-1], v0.shape[:-1], p1.shape[:-1], v1.shape[:-1], dt.shape, t.shape)

    t2 = t * t
    t3 = t2 * t
    h01 = 3.0 * t2 - 2.0 * t3
    h00 = 1.0 - h01
    h10 = t3 - 2.0 * t2 + t
    h11 = t3 - t2
    inv = 1.0 / dt
    # tau-derivatives of the basis; m = v dt, so dt cancels on the v0/v1 terms
    dh01 = (6.0 * (t - t2)) * inv
    dh10 = 3.0 * t2 - 4.0 * t + 1.0
    dh11 = 3.0 * t2 - 2.0 * t
    ddh01 = (6.0 - 12.0 * t) * (inv * inv)
    ddh10 = (6.0 * t - 4.0) * inv
    ddh11 = (6.0 * t - 2.0) * inv
    j_d = -12.0 * inv * inv * inv
    j_v = 6.0 * inv * inv

    out = np.empty((4, 2) + shape)  # component-major, returned as views
    for k in range(2):  # x and y components
        x0, x1, u0, u1 = p0[..., k], p1[..., k], v0[..., k], v1[..., k]
        d = x1 - x0
        out[0, k] = h00 * x0 + h01 * x1 + dt * (h10 * u0 + h11 * u1)
        out[1, k] = dh01 * d + dh10 * u0 + dh11 * u1
        out[2, k] = ddh01 * d + ddh10 * u0 + ddh11 * u1
        out[3, k] = j_d * d + j_v * (u0 + u1)
    return H.HermiteSample(*(np.moveaxis(f, 0, -1) for f in out))


def horner(g, ds_ns, out):
    """The numpy power-form Horner that hermite.evaluate and the fleet store used (g (8, m), out (4, 2, m))."""
    s = ds_ns * (1.0 / 1e9)
    s3 = s * 3.0
    s6 = s3 + s3
    c0, c1, c2, c3 = g[0:2], g[2:4], g[4:6], g[6:8]
    out[2] = c3 * s6
    out[2] += c2
    out[2] += c2
    out[1] = c3 * s3
    out[1] += c2
    out[1] += c2
    out[1] *= s
    out[1] += c1
    out[0] = c3 * s
    out[0] += c2
    out[0] *= s
    out[0] += c1
    out[0] *= s
    out[0] += c0
    out[3] = c3 * 6.0


def numpy_evaluate(t_ns, pv, q):
    """hermite.evaluate's former gather path: searchsorted, coefficient gather, horner, NaN outside."""
    n = len(t_ns)
    idx = np.clip(np.searchsorted(t_ns, q, side="right") - 1, 0, n - 2)
    _, coef = H.segment_coefficients(t_ns, pv)
    out = np.empty((4, 2, q.size))
    with np.errstate(invalid="ignore", over="ignore"):
        horner(coef[:, idx], q - t_ns[idx], out)
    valid = (q >= t_ns[0]) & (q <= t_ns[-1])
    out[:, :, ~valid] = np.nan
    return valid, out


def numpy_curvature(v, a):
    """hermite.curvature's former numpy code."""
    num = v[..., 0] * a[..., 1]
    num -= v[..., 1] * a[..., 0]
    s2 = v[..., 0] * v[..., 0]
    s2 += v[..., 1] * v[..., 1]
    den = np.sqrt(s2)
    den *= s2
    out = np.zeros_like(num)
    np.divide(num, den, out=out, where=s2 >= H.MIN_SPEED_FOR_CURVATURE**2)
    return out
