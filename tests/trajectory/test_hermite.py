"""Hermite spline maths: exact knots, known shapes, continuity, derivatives."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpm_traffic.trajectory import hermite as H

T0 = 1_700_000_000_000_000_000  # epoch-sized ns: float seconds would lose precision


def ns_linspace(a, b, n):
    """Integer times from a to b inclusive (float linspace of epoch ns would round)."""
    return a + np.linspace(0, b - a, n).astype(np.int64)


def trajectory(n, seed, dt_lo=100_000_000, dt_hi=400_000_000):
    rng = np.random.default_rng(seed)
    t = T0 + np.concatenate(([0], np.cumsum(rng.integers(dt_lo, dt_hi, n - 1))))
    pv = rng.uniform(-2, 2, (n, 4))
    return t.astype(np.int64), pv


def test_endpoints_and_velocities_exact_hermite():
    p0, v0, p1, v1 = np.array([1.3, -2.1]), np.array([0.7, 0.2]), np.array([1.9, -1.4]), np.array([-0.3, 1.1])
    s = H.hermite(p0, v0, p1, v1, 0.237, np.array([0.0, 1.0]))
    np.testing.assert_allclose(s.position[0], p0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.position[1], p1, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.velocity[0], v0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.velocity[1], v1, rtol=0, atol=1e-12)


def test_endpoints_exact_evaluate_at_knots():
    t, pv = trajectory(20, 1)
    valid, s = H.evaluate(t, pv, t)
    assert valid.all()
    np.testing.assert_allclose(s.position, pv[:, :2], rtol=0, atol=1e-12)
    np.testing.assert_allclose(s.velocity, pv[:, 2:], rtol=0, atol=1e-12)


def test_validity_window_and_nan_outside():
    t, pv = trajectory(5, 2)
    q = np.array([t[0] - 1, t[0], t[-1], t[-1] + 1])
    valid, s = H.evaluate(t, pv, q)
    assert valid.tolist() == [False, True, True, False]
    assert np.isnan(s.position[[0, 3]]).all() and np.isfinite(s.position[[1, 2]]).all()
    valid1, s1 = H.evaluate(t[:1], pv[:1], t[:1])
    assert not valid1.any()


def test_nanosecond_resolution_at_epoch_times():
    # one segment moving at 1 m/s: 1 ns later must be 1e-9 m further
    t = np.array([T0, T0 + 200_000_000])
    pv = np.array([[0.0, 0, 1, 0], [0.2, 0, 1, 0]])
    _, s = H.evaluate(t, pv, np.array([T0 + 1, T0 + 100_000_001]))
    np.testing.assert_allclose(s.position[:, 0], [1e-9, 0.100000001], rtol=0, atol=1e-15)


def test_constant_velocity_straight_line():
    t = np.array([T0, T0 + 300_000_000])
    pv = np.array([[1.0, 2.0, 0.6, -0.8], [1.18, 1.76, 0.6, -0.8]])
    _, s = H.evaluate(t, pv, ns_linspace(t[0], t[1], 50))
    np.testing.assert_allclose(s.acceleration, 0, atol=1e-12)
    np.testing.assert_allclose(s.jerk, 0, atol=1e-9)
    np.testing.assert_allclose(H.curvature(s), 0, atol=1e-12)
    np.testing.assert_allclose(H.speed(s), 1.0, atol=1e-12)
    np.testing.assert_allclose(H.yaw(s), np.arctan2(-0.8, 0.6), atol=1e-12)


@pytest.mark.parametrize("r", [0.5, 1.0, 2.0])
def test_quarter_circle_curvature_close_to_one_over_r(r):
    th = np.linspace(0, np.pi / 2, 9)  # 8 segments per quarter
    speed = 1.0
    dt_ns = int(round(r * (th[1] - th[0]) / speed * 1e9))
    t = T0 + np.arange(9) * dt_ns
    pv = np.stack([r * np.cos(th), r * np.sin(th), -speed * np.sin(th), speed * np.cos(th)], axis=1)
    _, s = H.evaluate(t, pv, ns_linspace(t[0], t[-1], 400))
    k = H.curvature(s)
    np.testing.assert_allclose(k, 1 / r, rtol=0.01)
    np.testing.assert_allclose(H.yaw_rate(s), speed / r, rtol=0.01)


def test_curvature_zero_below_speed_threshold():
    s = H.HermiteSample(
        np.zeros((2, 2)), np.array([[1e-4, 0], [1.0, 0]]), np.array([[0, 1.0], [0, 1.0]]), np.zeros((2, 2))
    )
    assert H.curvature(s).tolist() == [0.0, 1.0]
    assert s.curvature.tolist() == [0.0, 1.0]


def test_evaluate_matches_basis_form_and_query_shapes():
    t, pv = trajectory(30, 3)
    q = np.sort(np.random.default_rng(0).integers(t[0], t[-1], (7, 11)))
    valid, s = H.evaluate(t, pv, q)
    assert valid.shape == (7, 11) and s.position.shape == (7, 11, 2)
    i = np.clip(np.searchsorted(t, q, side="right") - 1, 0, len(t) - 2)
    dt = (t[i + 1] - t[i]) / 1e9
    ref = H.hermite(pv[i, :2], pv[i, 2:], pv[i + 1, :2], pv[i + 1, 2:], dt, (q - t[i]) / (t[i + 1] - t[i]))
    for a, b in zip(s, ref):
        np.testing.assert_allclose(a, b, rtol=1e-9, atol=1e-9)


def test_segment_index_fast_path_equals_searchsorted():
    rng = np.random.default_rng(5)
    for n in (2, 3, 50):
        t, _ = trajectory(n, n)
        q = np.concatenate([rng.integers(t[0] - 10**9, t[-1] + 10**9, 5000), t, t - 1, t + 1])
        ref = np.clip(np.searchsorted(t, q, side="right") - 1, 0, n - 2)
        np.testing.assert_array_equal(H.segment_index(t, q), ref)



def test_sorted_and_shuffled_queries_equal_bitwise():
    # sorted queries find their segment from the previous query's, shuffled ones mostly by bisection: same bits
    rng = np.random.default_rng(7)
    for n in (2, 3, 40):
        t, pv = trajectory(n, n)
        t = np.insert(t, n // 2, t[n // 2])  # a repeated knot time (an empty segment)
        pv = np.insert(pv, n // 2, pv[n // 2], axis=0)
        q = np.sort(np.concatenate([rng.integers(t[0] - 10**9, t[-1] + 10**9, 3 * H.BLOCK + 17), t, t - 1, t + 1]))
        perm = rng.permutation(q.size)
        v1, s1 = H.evaluate(t, pv, q)
        v2, s2 = H.evaluate(t, pv, q[perm])
        assert np.array_equal(v1[perm], v2)
        for a, b in zip(s1, s2):
            assert np.array_equal(a[perm], b, equal_nan=True)
        k1, k2 = H.curvature(s1), H.curvature(s2)  # large inputs vs slices of 1000
        k_small = np.concatenate([H.curvature(H.HermiteSample(*(f[i : i + 1000] for f in s1)))
                                  for i in range(0, q.size, 1000)])
        assert np.array_equal(k1[perm], k2, equal_nan=True) and np.array_equal(k1, k_small, equal_nan=True)

knot_sets = st.integers(2, 12).flatmap(
    lambda n: st.tuples(
        st.lists(st.integers(50_000_000, 500_000_000), min_size=n - 1, max_size=n - 1),
        st.lists(
            st.lists(st.floats(-3, 3, allow_nan=False), min_size=4, max_size=4), min_size=n, max_size=n
        ),
    )
)


def _arrays(ks):
    dts, pts = ks
    t = T0 + np.concatenate(([0], np.cumsum(dts))).astype(np.int64)
    return t, np.array(pts, dtype=float)


@settings(max_examples=60, deadline=None)
@given(knot_sets)
def test_c1_continuity_across_knots(ks):
    t, pv = _arrays(ks)
    inner = t[1:-1]
    if inner.size == 0:
        return
    eps = 1000  # 1 us either side of each inner knot
    _, before = H.evaluate(t, pv, inner - eps)
    _, after = H.evaluate(t, pv, inner + eps)
    _, at = H.evaluate(t, pv, inner)
    np.testing.assert_allclose(at.position, pv[1:-1, :2], atol=1e-12)
    np.testing.assert_allclose(at.velocity, pv[1:-1, 2:], atol=1e-12)
    # a jump would leave a gap; continuity leaves only the mean-value drift
    e = eps / 1e9
    gap_p = np.linalg.norm(after.position - before.position, axis=-1)
    gap_v = np.linalg.norm(after.velocity - before.velocity, axis=-1)
    bound_p = e * (np.linalg.norm(before.velocity, axis=-1) + np.linalg.norm(after.velocity, axis=-1))
    bound_a = e * (np.linalg.norm(before.acceleration, axis=-1) + np.linalg.norm(after.acceleration, axis=-1))
    bound_j = e * (np.linalg.norm(before.jerk, axis=-1) + np.linalg.norm(after.jerk, axis=-1))
    assert (gap_p <= 1.01 * (bound_p + e * bound_a) + 1e-12).all()
    assert (gap_v <= 1.01 * (bound_a + e * bound_j) + 1e-9).all()
    # and exactly: segment i-1 at tau=1 equals segment i at tau=0
    dt = (t[1:] - t[:-1]) / 1e9
    left = H.hermite(pv[:-2, :2], pv[:-2, 2:], pv[1:-1, :2], pv[1:-1, 2:], dt[:-1], np.ones(len(inner)))
    right = H.hermite(pv[1:-1, :2], pv[1:-1, 2:], pv[2:, :2], pv[2:, 2:], dt[1:], np.zeros(len(inner)))
    np.testing.assert_allclose(left.position, right.position, atol=1e-12)
    np.testing.assert_allclose(left.velocity, right.velocity, atol=1e-12)


@settings(max_examples=60, deadline=None)
@given(knot_sets, st.floats(0.05, 0.95))
def test_derived_quantities_agree_with_finite_differences(ks, frac):
    t, pv = _arrays(ks)
    seg = len(t) // 2 - (len(t) % 2 == 0 and len(t) > 2)
    seg = min(max(seg, 0), len(t) - 2)
    dt = int(t[seg + 1] - t[seg])
    q = int(t[seg] + frac * dt)
    h = max(dt // 10000, 1)  # ns step, stays inside the segment
    qs = np.array([q - h, q, q + h])
    _, s = H.evaluate(t, pv, qs)
    hs = h / 1e9
    # velocity = d position / dt, acceleration = d velocity / dt (central differences)
    np.testing.assert_allclose(
        (s.position[2] - s.position[0]) / (2 * hs), s.velocity[1], rtol=1e-4, atol=1e-4 * (1 + np.abs(s.acceleration[1]).max())
    )
    np.testing.assert_allclose(
        (s.velocity[2] - s.velocity[0]) / (2 * hs), s.acceleration[1], rtol=1e-4, atol=1e-4 * (1 + np.abs(s.jerk[1]).max())
    )
    sp = H.speed(s)
    if sp.min() < 0.05:
        return  # yaw is ill-conditioned near standstill
    yaw = np.unwrap(H.yaw(s))
    yaw_rate_fd = (yaw[2] - yaw[0]) / (2 * hs)
    scale = 1 + abs(H.yaw_rate(s)[1]) + np.abs(s.jerk[1]).max() / sp[1] * 1e-3
    assert abs(yaw_rate_fd - H.yaw_rate(s)[1]) <= 1e-3 * scale
    # curvature = d yaw / d arc length
    assert abs(yaw_rate_fd / sp[1] - H.curvature(s)[1]) <= 1e-3 * scale / sp[1]


@settings(max_examples=40, deadline=None)
@given(st.integers(1, 8), st.integers(1, 6), st.integers(0, 10**6))
def test_many_segments_at_once_equal_one_by_one(n_seg, n_tau, seed):
    rng = np.random.default_rng(seed)
    p0, v0, p1, v1 = rng.uniform(-3, 3, (4, n_seg, 2))
    dt = rng.uniform(0.05, 0.5, n_seg)
    tau = rng.uniform(-0.2, 1.2, (n_seg, n_tau))
    allat = H.hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau)
    for i in range(n_seg):
        for j in range(n_tau):
            one = H.hermite(p0[i], v0[i], p1[i], v1[i], dt[i], tau[i, j])
            for a, b in zip(allat, one):
                np.testing.assert_allclose(a[i, j], b, rtol=1e-13, atol=1e-13)


def _plain(t, pv, q):
    """One query in plain Python floats: the segment by linear search, the Hermite basis (not the
    power form the kernel evaluates), curvature; None outside [t_0, t_last]."""
    if not t[0] <= q <= t[-1]:
        return None
    i = max(k for k in range(len(t) - 1) if t[k] <= q) if q < t[-1] else len(t) - 2
    dt = (t[i + 1] - t[i]) / 1e9
    tau = (q - t[i]) / 1e9 / dt
    (x0, y0, u0, w0), (x1, y1, u1, w1) = pv[i], pv[i + 1]
    t2, t3 = tau * tau, tau ** 3
    h = (2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2, t3 - 2 * t2 + tau, t3 - t2)
    d = ((6 * t2 - 6 * tau) / dt, (-6 * t2 + 6 * tau) / dt, 3 * t2 - 4 * tau + 1, 3 * t2 - 2 * tau)
    e = ((12 * tau - 6) / dt**2, (-12 * tau + 6) / dt**2, (6 * tau - 4) / dt, (6 * tau - 2) / dt)
    j = (12 / dt**3, -12 / dt**3, 6 / dt**2, 6 / dt**2)
    px, py = (h[0] * a + h[1] * b + dt * (h[2] * u + h[3] * w) for a, b, u, w in ((x0, x1, u0, u1), (y0, y1, w0, w1)))
    vx, vy, ax, ay, jx, jy = (c[0] * a + c[1] * b + c[2] * u + c[3] * w
                              for c in (d, e, j) for a, b, u, w in ((x0, x1, u0, u1), (y0, y1, w0, w1)))
    s2 = vx * vx + vy * vy
    k = (vx * ay - vy * ax) / s2**1.5 if s2 >= H.MIN_SPEED_FOR_CURVATURE**2 else 0.0
    return (px, py), (vx, vy), (ax, ay), (jx, jy), k


@settings(max_examples=60, deadline=None)
@given(knot_sets, st.lists(st.floats(-0.1, 1.1), min_size=1, max_size=40), st.booleans())
def test_evaluate_and_curvature_equal_the_plain_formula(ks, fracs, shuffle):
    t, pv = _arrays(ks)
    span = int(t[-1] - t[0])
    q = np.array([int(t[0]) + int(f * span) for f in fracs] + list(t), dtype=np.int64)
    if not shuffle:
        q = np.sort(q)
    valid, s = H.evaluate(t, pv, q)
    k = H.curvature(s)
    for n, qq in enumerate(q.tolist()):
        ref = _plain(t.tolist(), pv.tolist(), qq)
        assert valid[n] == (ref is not None)
        if ref is None:
            assert all(np.isnan(f[n]).all() for f in s) and k[n] == 0.0
            continue
        for field, want in zip(s, ref[:4]):
            scale = 1 + np.abs(want).max()
            np.testing.assert_allclose(field[n], want, rtol=1e-9, atol=1e-9 * scale * (1 + 1e9 / np.diff(t).min()))
        if abs(ref[4]) > 0 or H.speed(s)[n] >= 2 * H.MIN_SPEED_FOR_CURVATURE:
            v, a = np.hypot(*s.velocity[n]), np.hypot(*s.acceleration[n])
            assert abs(k[n] - ref[4]) <= 1e-7 * (1 + abs(ref[4]) + a / max(v, 1e-3) ** 2)
