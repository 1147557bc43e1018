"""The scalar compiled Hermite arithmetic (kernels/hermite.py) and the numpy one (trajectory/hermite.py) agree."""

import numpy as np
from hypothesis import given, settings, strategies as st

from cpm_traffic.kernels import hermite as K
from cpm_traffic.trajectory import hermite as H

finite = st.floats(-50.0, 50.0, allow_nan=False)
segment = st.tuples(finite, finite, finite, finite, finite, finite, finite, finite, st.floats(0.05, 2.0))
taus = st.lists(st.floats(-0.5, 1.5, allow_nan=False), min_size=1, max_size=8)


def as_arrays(seg):
    x0, y0, u0x, u0y, x1, y1, u1x, u1y, dt = seg
    return np.array([x0, y0]), np.array([u0x, u0y]), np.array([x1, y1]), np.array([u1x, u1y]), dt


@settings(max_examples=200, deadline=None)
@given(seg=segment, tau=taus)
def test_scalar_basis_form_is_numpys_bit_for_bit(seg, tau):
    p0, v0, p1, v1, dt = as_arrays(seg)
    tau = np.array(tau)
    pos, vel, acc, _ = H._hermite(p0, v0, p1, v1, dt, tau, (True, True, True, False))
    k = H._curvature(vel, acc)
    inv = 1.0 / dt
    d = p1 - p0
    for j, t in enumerate(tau):
        for a in range(2):
            assert K.hermite_position(t, dt, p0[a], p1[a], v0[a], v1[a]) == pos[j, a]
            assert K.hermite_velocity(t, inv, d[a], v0[a], v1[a]) == vel[j, a]
            assert K.hermite_acceleration(t, inv, d[a], v0[a], v1[a]) == acc[j, a]
        want = abs(k[j]) if k[j] == k[j] else np.inf
        assert K.abs_curvature_at(t, inv, d[0], d[1], v0[0], v0[1], v1[0], v1[1]) == want


@settings(max_examples=100, deadline=None)
@given(seg=segment, tau=taus)
def test_power_form_is_the_same_cubic(seg, tau):
    p0, v0, p1, v1, dt = as_arrays(seg)
    t_ns = np.array([10**18, 10**18 + int(round(dt * 1e9))], dtype=np.int64)
    dt = (t_ns[1] - t_ns[0]) / 1e9
    _, coef = H.segment_coefficients(t_ns, np.array([[*p0, *v0], [*p1, *v1]]))
    tau = np.clip(np.array(tau), 0.0, 1.0)
    basis = H._hermite(p0, v0, p1, v1, dt, tau, (True, True, True, False))
    scale = 1.0 + np.abs(np.concatenate([p0, p1, v0 * dt, v1 * dt])).max()
    for j, t in enumerate(tau):
        for a in range(2):
            got = K.power_form(coef[a, 0], coef[2 + a, 0], coef[4 + a, 0], coef[6 + a, 0], t * dt)
            for f, tol in ((0, 1e-12), (1, 1e-11 / dt), (2, 1e-10 / dt**2)):
                assert abs(got[f] - basis[f][j, a]) <= tol * scale, (f, got[f], basis[f][j, a])


def test_evaluate_and_the_store_sample_with_the_power_form():
    from cpm_traffic.trajectory.store import TrajectoryStore

    t = np.array([0, 200_000_000, 400_000_000], dtype=np.int64)
    pv = np.array([[0.0, 0.0, 1.0, 0.0], [0.2, 0.05, 1.0, 0.5], [0.35, 0.2, 0.5, 1.0]])
    q = np.array([0, 50_000_000, 250_000_000, 399_000_000], dtype=np.int64)
    _, sample = H.evaluate(t, pv, q)
    store = TrajectoryStore(1, capacity=8)
    store.receive(0, t, pv, 0)
    _, from_store = store.segment_at(q[None, :])
    _, coef = H.segment_coefficients(t, pv)
    for j, qq in enumerate(q):
        i = min(int(np.searchsorted(t, qq, side="right")) - 1, 1)
        s = (qq - t[i]) * (1.0 / 1e9)
        for a in range(2):
            want = K.power_form(coef[a, i], coef[2 + a, i], coef[4 + a, i], coef[6 + a, i], s)
            got = (sample.position[j, a], sample.velocity[j, a], sample.acceleration[j, a], sample.jerk[j, a])
            assert got == want
            assert (from_store.position[0, j, a], from_store.velocity[0, j, a]) == want[:2]
