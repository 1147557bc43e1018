"""The compiled limit check's stationary points of the curvature (``kernels.checks._stationary_kernel``):
the real roots in (0, 1) of the quintic P = 2 N' D - 3 N D', found directly instead of from the
eigenvalues of its companion matrix, give the maxima numpy's eigenvalue path gives."""

import numpy as np

from cpm_traffic.kernels.checks import _stationary_kernel
from cpm_traffic.trajectory import checks as TC
from cpm_traffic.trajectory.hermite import MIN_SPEED_FOR_CURVATURE


def _segments(rng, s, scale=0.3, speed=1.0):
    p0 = rng.normal(size=(s, 2))
    v0, v1 = rng.normal(size=(2, s, 2)) * speed
    p1 = p0 + rng.normal(size=(s, 2)) * scale
    return p0, v0, p1, v1, rng.uniform(0.1, 0.4, s)


def _quintic(p0, v0, p1, v1, dt):
    """P's ascending coefficients (S, 6), as ``_curvature_candidates`` builds them."""
    c = TC._tau_polys(p0, v0, p1, v1, dt)
    c1, c2, c3 = c[:, 1], c[:, 2], c[:, 3]

    def cross(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    n = np.stack([2 * cross(c1, c2), 6 * cross(c1, c3), 6 * cross(c2, c3)], axis=-1)
    vx = np.stack([c1[:, 0], 2 * c2[:, 0], 3 * c3[:, 0]], axis=-1)
    vy = np.stack([c1[:, 1], 2 * c2[:, 1], 3 * c3[:, 1]], axis=-1)
    d = TC._polymul(vx, vx) + TC._polymul(vy, vy)
    return 2 * TC._polymul(TC._polyder(n), d) - 3 * TC._polymul(n, TC._polyder(d))


def test_roots_are_the_quintics_real_roots_in_the_unit_interval():
    rng = np.random.default_rng(3)
    p0, v0, p1, v1, dt = _segments(rng, 3000)
    cand = np.empty((dt.size, 5))
    _stationary_kernel(p0, v0, p1, v1, dt, cand)
    checked = 0
    for r, coef in enumerate(_quintic(p0, v0, p1, v1, dt)):
        z = np.roots(coef[::-1])
        real = np.sort(z.real[z.imag == 0])
        if np.diff(real).min(initial=1.0) < 1e-3 or np.abs(z.imag[z.imag != 0]).min(initial=1.0) < 1e-3 \
                or (np.abs(real) < 1e-6).any() or (np.abs(real - 1) < 1e-6).any():
            continue  # (close or nearly real roots, roots at an end: conditioning, not the method, decides)
        want = real[(real > 0) & (real < 1)]
        got = cand[r, : want.size]
        assert np.allclose(got, want, rtol=0, atol=1e-9), (r, got, want)
        assert (cand[r, want.size:] == 0).all(), (r, cand[r], want)
        checked += 1
    assert checked > 2000


def test_maxima_equal_the_eigenvalue_path_where_the_speed_stays_up():
    """Where a segment's speed stays above the curvature's speed threshold, |k| is smooth and its
    largest value is at an end or a real stationary point: both paths find it, to rounding (it
    is stationary there). Where the speed drops below the threshold inside a segment the maximum
    sits at the threshold, which neither path looks for."""
    rng = np.random.default_rng(4)
    tau = np.linspace(0.0, 1.0, 2001)
    for scale, speed in ((0.3, 1.0), (0.05, 0.3), (0.02, 0.05)):
        p0, v0, p1, v1, dt = _segments(rng, 4000, scale, speed)
        k, a = TC._segment_maxima(p0, v0, p1, v1, dt, 16)
        k_eig, a_eig = TC._segment_maxima_numpy(p0, v0, p1, v1, dt, 16)
        vel = TC._hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau,
                          (False, True, False, False))[1]
        up = np.hypot(vel[..., 0], vel[..., 1]).min(axis=1) > 2 * MIN_SPEED_FOR_CURVATURE
        assert up.mean() > 0.9
        assert np.allclose(k[up], k_eig[up], rtol=1e-9, atol=0)
        assert (a == a_eig).all()
        # and a stationary point matters: the samples alone fall short on many segments
        k_samples, _ = TC.sampled_maxima(p0, v0, p1, v1, dt, 16)
        assert (k_samples[up] < k_eig[up] * (1 - 1e-6)).mean() > 0.2
