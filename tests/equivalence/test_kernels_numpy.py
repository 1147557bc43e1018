"""Guards the compiled kernels (``cpm_traffic.kernels.jit`` users) against the numpy code they
replaced, on random inputs: the model's derivatives and inverses, the fleet step, the prediction
through the delay, the tracker, the estimator, the positioning picture, the separating-axis overlap
test, the trajectory store's lookup, Hermite evaluation and curvature.

The references are in ``tests.equivalence.oracles``. Same arithmetic in the same order: equal within
1e-12 relative (numpy's AVX-512 atan2/pow/sinh differ from the C library's in the last bits), exactly
where only +-*/, sqrt, sin, cos and mod are involved.
"""

import numpy as np
from hypothesis import given, settings, strategies as st

from cpm_traffic.sim import collisions as C
from cpm_traffic.trajectory import hermite as H
from cpm_traffic.trajectory.store import TrajectoryStore
from cpm_traffic.vehicle import positioning as P
from cpm_traffic.vehicle.controllers import Reference, TrajectoryTracker, predict_through_delay
from cpm_traffic.vehicle.dynamics import FleetDynamics, ModelParameters, derivatives
from cpm_traffic.vehicle.positioning import PositioningConfig, StateEstimator
from tests.equivalence.oracles.collisions import numpy_sat
from tests.equivalence.oracles.trajectory import horner, numpy_curvature, numpy_evaluate
from tests.equivalence.oracles.vehicle import (
    NumpyEstimator, OldTracker, numpy_observe, old_derivatives, old_dynamics_step, old_predict_through_delay,
)
from tests.support.arrays import close, same


SEED = st.integers(0, 2**32 - 1)
CARS = st.integers(1, 40)
PARAMS = st.sampled_from([ModelParameters(), ModelParameters(derate_width=0.0), ModelParameters(delay_steps=0),
                          ModelParameters(delay_steps=2, battery_voltage=7.2, derate_speed=1.0)])
EXAMPLES = settings(max_examples=40, deadline=None)


@EXAMPLES
@given(CARS, SEED, PARAMS)
def test_derivatives_and_inverses_equal_numpy(n, seed, p):
    rng = np.random.default_rng(seed)
    yaw, f, s = rng.uniform(-4, 4, n), rng.uniform(-1.2, 1.2, n), rng.uniform(-1.2, 1.2, n)
    v, volt = rng.uniform(-1, 3, n), rng.uniform(7, 8.4, n)
    assert all(close(a, b) for a, b in zip(derivatives(p, yaw, v, f, s, volt), old_derivatives(p, yaw, v, f, s, volt)))
    k, a = rng.uniform(-5, 5, n), rng.uniform(-8, 8, n)
    disc = np.sqrt(p.p4**2 - 4.0 * (p.p1 * k) ** 2 * p.p2)
    assert close(p.servo_for_curvature(k), 2.0 * p.p1 * k / (p.p4 + disc) - p.p9)
    u = (a - p.p5 * v) / p.motor_gain
    assert close(p.throttle_for_acceleration(a, v), np.sign(u) * np.abs(u) ** (1.0 / p.p8))


@EXAMPLES
@given(CARS, SEED, PARAMS)
def test_fleet_step_equals_numpy(n, seed, p):
    rng = np.random.default_rng(seed)
    new, old = FleetDynamics(n, p), FleetDynamics(n, p)
    x, y, yaw = rng.uniform(-2, 2, (2, n)).tolist() + [rng.uniform(-4, 4, n)]
    for d in (new, old):
        d.set_pose(np.arange(n), x, y, yaw, 0.0)
    new.v[:] = old.v[:] = rng.uniform(-0.5, 2.5, n)
    for _ in range(12):
        f, s = rng.uniform(-1.5, 1.5, (2, n))
        new.step(f, s)
        old_dynamics_step(old, f, s)
    for a in ("x", "y", "yaw", "v", "odometer", "applied", "pending", "accel_forward", "yaw_rate"):
        assert close(getattr(new, a), getattr(old, a)), a


@EXAMPLES
@given(CARS, SEED, PARAMS)
def test_prediction_through_the_delay_equals_numpy(n, seed, p):
    rng = np.random.default_rng(seed)
    x, y, yaw = rng.normal(size=(3, n))
    v = rng.uniform(-0.5, 2.5, n)
    inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
    volt = rng.uniform(7, 8.4, n)
    a = predict_through_delay(p, x, y, yaw, v, inputs, volt)
    b = old_predict_through_delay(p, x, y, yaw, v, inputs, volt)
    assert all(close(u, w) for u, w in zip(a, b))


@settings(max_examples=80, deadline=None)
@given(CARS, SEED, PARAMS, st.booleans())
def test_tracker_equals_numpy(n, seed, p, with_ahead):
    rng = np.random.default_rng(seed)
    x, y, yaw = rng.normal(size=(3, n))
    v = rng.uniform(0, 1.2, n) * (rng.random(n) > 0.3)
    inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
    speed = rng.choice([0.0, 0.03, 0.06, 0.8, 1.5], n)  # standing, crawling, moving
    h = rng.uniform(-3, 3, n)
    pos = np.stack([x, y], -1) + rng.normal(0, rng.choice([0.001, 0.05, 0.3]), (n, 2))
    vel = speed[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
    acc = rng.normal(0, 1.0, (n, 2))
    ahead = None
    if with_ahead:
        ahead = pos + rng.normal(0, rng.choice([0.001, 0.01, 0.1]), (n, 2))
        ahead[rng.random(n) < 0.2] = np.nan
    ref = Reference(pos, vel, acc, ahead)
    volt = rng.uniform(7, 8.4, n)
    a = TrajectoryTracker(p).control(x, y, yaw, v, inputs, volt, ref)
    b = OldTracker(p).control(x, y, yaw, v, inputs, volt, ref)
    assert all(close(u, w) for u, w in zip(a, b))


@EXAMPLES
@given(CARS, SEED, st.integers(0, 4), st.floats(0.05, 1.0))
def test_estimator_equals_numpy(n, seed, delay, gain):
    rng = np.random.default_rng(seed)
    cfg = PositioningConfig(delay_steps=delay, fusion_gain=gain)
    new, old = StateEstimator(n, cfg), NumpyEstimator(n, cfg)
    placed = rng.random(n) < 0.5  # the others are placed by their first fix
    new.reset(np.flatnonzero(placed), *rng.uniform(-2, 2, (2, int(placed.sum()))), rng.uniform(-3, 3, int(placed.sum())))
    old.x[:], old.y[:], old.yaw[:], old.v[:] = new.x, new.y, new.yaw, new.v
    old._hist[:], old.initialised[:] = new._hist, new.initialised
    for k in range(3 * (delay + 1) + 5):
        speed, rate = rng.uniform(-0.5, 1.5, n), rng.uniform(-4, 4, n)
        new.predict(speed, rate)
        old.predict(speed, rate)
        valid = rng.random(n) < 0.7
        fixes = np.stack([new.x, new.y, new.yaw], -1) + rng.normal(0, 0.05, (n, 3))
        fixes[:, 2] += rng.choice([0.0, 2 * np.pi, -2 * np.pi], n)  # wrap-around
        new.correct(valid, fixes, k * 20_000_000)
        old.correct(valid, fixes, k * 20_000_000)
        for a in ("x", "y", "yaw", "v", "_hist", "last_fix_ns", "initialised"):
            assert same(getattr(new, a), getattr(old, a)), a  # sin, cos, mod: the same bits


@EXAMPLES
@given(CARS, SEED, st.integers(0, 4), st.floats(0.0, 0.5))
def test_positioning_picture_equals_numpy(n, seed, delay, drop):
    """The compiled picture (noise, wrapped yaw, dropped and blind cars) gives numpy's bits."""
    rng = np.random.default_rng(seed)
    cfg = PositioningConfig(delay_steps=delay, drop_rate=drop, noise_yaw=0.5)
    new, old = (P.Positioning(n, cfg, np.random.default_rng(seed + 1)) for _ in range(2))
    new.blind[:] = old.blind[:] = rng.random(n) < 0.2
    for k in range(3 * (delay + 1) + P.Positioning.DRAW_TICKS):
        x, y = rng.uniform(-3, 3, (2, n))
        yaw = rng.uniform(-3.2, 3.2, n) + rng.choice([0.0, 2 * np.pi, -2 * np.pi], n)
        got, want = new.observe(k * 20_000_000, x, y, yaw), numpy_observe(old, k * 20_000_000, x, y, yaw)
        assert same(got[0], want[0]) and same(got[1], want[1]) and got[2] == want[2]
        assert same(new._line, old._line) and same(new._valid, old._valid)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 150), SEED, st.booleans(), st.sampled_from([0.0, 0.05]))
def test_overlaps_equal_plain_all_pairs(n, seed, per_box, margin):
    rng = np.random.default_rng(seed)
    x, y = rng.uniform(0, rng.uniform(0.2, 4), (2, n))
    yaw = rng.uniform(-4, 4, n)
    length = rng.uniform(0.1, 0.6, n) if per_box else C.CAR_LENGTH
    width = rng.uniform(0.05, 0.3, n) if per_box else C.CAR_WIDTH
    hl = 0.5 * (np.asarray(length, dtype=float) + margin)
    hw = 0.5 * (np.asarray(width, dtype=float) + margin)
    pairs = [(i, j) for i in range(n) for j in range(i + 1, n)]  # every pair, no distance screen
    i = np.array([p[0] for p in pairs], dtype=np.int64)
    j = np.array([p[1] for p in pairs], dtype=np.int64)
    hit = numpy_sat(x, y, yaw, hl, hw, i, j) if pairs else np.zeros(0, bool)
    got = C.find_overlaps(x, y, yaw, length=length, width=width, margin=margin)  # all pairs up to 64, tree above
    assert same(got[0], i[hit]) and same(got[1], j[hit])
    # lists take the general argument handling (float64 arrays of one box size: the runner's fast path)
    general = C.find_overlaps(x.tolist(), y.tolist(), yaw.tolist(), length=length, width=width, margin=margin)
    assert same(general[0], got[0]) and same(general[1], got[1])


@EXAMPLES
@given(st.integers(1, 30), st.sampled_from([2, 5, 16, 33]), st.integers(1, 4), SEED)
def test_store_locate_and_segment_equal_numpy(n, cap, m, seed):
    rng = np.random.default_rng(seed)
    store = TrajectoryStore(n, capacity=cap)
    t0, ms = 10**12, 1_000_000
    for step in range(30):
        now = t0 + step * 20 * ms
        if step % 10 == 0:
            for r in range(n):
                if rng.random() < 0.8:
                    k = int(rng.integers(1, cap + 3))
                    t = now - int(rng.integers(0, 3)) * 200 * ms + np.arange(k, dtype=np.int64) * 200 * ms
                    store.receive(r, t, rng.normal(size=(k, 4)), now)
                elif rng.random() < 0.5:
                    store.clear(r)
        q = now + rng.integers(-100, 1500, (n, m)) * ms
        if step % 2:  # the command stack's path (no index returned, the hint kept without a copy) first
            fast = store.segment_at(q)
        valid, sample, start = store.segment_at(q, return_index=True)
        if not step % 2:
            fast = store.segment_at(q)
        assert same(fast[0], valid) and all(np.array_equal(a, b, equal_nan=True) for a, b in zip(fast[1], sample))
        # numpy: searchsorted per row, the previous horner over gathered coefficients
        n_le = np.array([[np.searchsorted(store.t_ns[r], q[r, c], side="right") for c in range(m)] for r in range(n)])
        assert same(valid, (n_le >= 1) & (n_le < store.count[:, None]))
        assert same(start, np.clip(n_le - 1, 0, cap - 2))
        fi = (np.arange(n)[:, None] * cap + start).reshape(-1)
        out = np.empty((4, 2, fi.size))
        with np.errstate(invalid="ignore", over="ignore"):
            horner(np.ascontiguousarray(store._coef[fi].T), q.reshape(-1) - store.t_ns.reshape(-1)[fi], out)
        out[:, :, ~valid.reshape(-1)] = np.nan
        for f, field in enumerate(sample):
            ref = np.moveaxis(out[f].reshape(2, n, m), 0, -1)
            assert np.array_equal(field, ref, equal_nan=True) and field.shape == (n, m, 2)


@EXAMPLES
@given(st.integers(2, 60), st.integers(0, 3000), SEED, st.booleans(), st.booleans())
def test_hermite_evaluate_and_curvature_equal_numpy(n, m, seed, repeated_knot, shuffled):
    rng = np.random.default_rng(seed)
    t = np.cumsum(rng.integers(1, 400_000_000, n)).astype(np.int64) + 1_700_000_000_000_000_000
    if repeated_knot and n > 2:  # an empty segment (dt = 0: infinite coefficients)
        t[n // 2] = t[n // 2 - 1]
    pv = rng.normal(0, 1, (n, 4))
    pv[rng.random(n) < 0.2, 2:] = 0.0  # standing points: speeds below the curvature threshold
    q = rng.integers(t[0] - 10**9, t[-1] + 10**9, m)
    q = np.concatenate([q, t, t - 1, t + 1])
    q = rng.permutation(q) if shuffled else np.sort(q)
    valid, s = H.evaluate(t, pv, q)
    ref_valid, ref = numpy_evaluate(t, pv, q)
    assert same(valid, ref_valid)
    for f, field in enumerate(s):
        assert np.array_equal(field, ref[f].T, equal_nan=True)
    with np.errstate(invalid="ignore", over="ignore"):
        assert np.array_equal(H.curvature(s), numpy_curvature(s.velocity, s.acceleration), equal_nan=True)
    assert same(H.segment_index(t, q), np.clip(np.searchsorted(t, q, side="right") - 1, 0, n - 2))
