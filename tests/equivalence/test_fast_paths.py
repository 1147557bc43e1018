"""Guards the fast paths of the control tick against the numpy code they replaced: the batched
positioning draws and ring buffers (against np.roll delay lines and per-tick draws), the in-place
dynamics delay line, the prediction through the delay and the tracker (against computing every
branch for every car), the trajectory store's locate hint (against bisection), the all-pairs
overlap test (against the k-d tree), Hermite evaluation and segment maxima (against the basis form).

The references are in ``tests.equivalence.oracles``. The optimised code must reproduce them
exactly (same bits) where it does the same operations. The compiled kernels
(``cpm_traffic.kernels.jit``) do the same arithmetic in the same order but call the C library's
atan2, pow, sinh where numpy may use its own SIMD versions (its AVX-512 builds): they are compared
within 1e-12 relative (bit for bit when numpy runs without them:
``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"``).
"""

import numpy as np
import pytest

from cpm_traffic.kernels.checks import _stationary_kernel
from cpm_traffic.sim import collisions as C
from cpm_traffic.trajectory import checks as TC
from cpm_traffic.trajectory import hermite as H
from cpm_traffic.trajectory.store import TrajectoryStore
from cpm_traffic.vehicle.controllers import Reference, TrajectoryTracker, predict_through_delay, wrap
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, DT_NS, FleetDynamics, ModelParameters
from cpm_traffic.vehicle.positioning import Positioning, PositioningConfig, StateEstimator
from tests.equivalence.oracles.trajectory import old_hermite
from tests.equivalence.oracles.vehicle import OldPositioning, OldTracker, old_dynamics_step, old_predict_through_delay
from tests.support.arrays import close, same



@pytest.mark.parametrize("delay", [0, 1, 3])
def test_positioning_batched_draws_and_ring_equal_per_tick_version(delay):
    n = 7
    cfg = PositioningConfig(delay_steps=delay, drop_rate=0.2)
    new, old = Positioning(n, cfg, np.random.default_rng(4)), OldPositioning(n, cfg, np.random.default_rng(4))
    rng = np.random.default_rng(9)
    for k in range(3 * Positioning.DRAW_TICKS + 7):
        x, y, yaw = rng.normal(size=(3, n)) * 3
        if k == 40:
            new.blind[2] = old.blind[2] = True
        a, b = new.observe(k * DT_NS, x, y, yaw), old.observe(k * DT_NS, x, y, yaw)
        assert same(a[0], b[0]) and same(a[1], b[1]) and a[2] == b[2]


def test_estimator_ring_equals_rolled_history():
    n, cfg = 5, PositioningConfig()
    est = StateEstimator(n, cfg)
    est.reset(np.arange(n), np.zeros(n), np.ones(n), np.zeros(n))
    hist = est._hist.copy()  # the previous layout, oldest first, kept by hand
    rng = np.random.default_rng(2)
    for k in range(30):
        v, w = rng.uniform(0, 1, n), rng.uniform(-1, 1, n)
        x0, y0, yaw0 = est.x.copy(), est.y.copy(), est.yaw.copy()
        est.predict(v, w)
        hist = np.roll(hist, -1, axis=0)
        hist[-1, :, 0], hist[-1, :, 1], hist[-1, :, 2] = est.x, est.y, est.yaw
        h = (est._head + 1) % est._hist.shape[0]
        assert same(np.roll(est._hist, -h, axis=0), hist)
        valid = rng.random(n) > 0.3
        fixes = np.stack([x0, y0, yaw0], -1) + rng.normal(0, 0.01, (n, 3))
        est.correct(valid, fixes, k * DT_NS)
        upd = valid & est.initialised
        past = hist[0, upd]
        d = np.stack([fixes[upd, 0] - past[:, 0], fixes[upd, 1] - past[:, 1], wrap(fixes[upd, 2] - past[:, 2])], -1) * 0.3
        hist[:, upd] += d[None]
        hist[:, upd, 2] = wrap(hist[:, upd, 2])
        assert same(np.roll(est._hist, -h, axis=0), hist)


@pytest.mark.parametrize("delay", [0, 4])
def test_dynamics_in_place_delay_line_equals_roll(delay):
    p = ModelParameters(delay_steps=delay)
    new, old = FleetDynamics(6, p), FleetDynamics(6, p)
    rng = np.random.default_rng(3)
    new.v[:3] = old.v[:3] = 2.3  # above the derating speed
    for _ in range(40):
        f, s = rng.uniform(-1.5, 1.5, (2, 6))
        new.step(f, s)
        old_dynamics_step(old, f, s)
        for a in ("x", "y", "yaw", "v", "odometer", "applied", "pending", "accel_forward", "yaw_rate"):
            assert close(getattr(new, a), getattr(old, a)), a


def test_predict_through_delay_equals_per_step_derivatives():
    rng = np.random.default_rng(5)
    p = DEFAULT_PARAMETERS
    for trial in range(50):
        n = int(rng.integers(1, 9))
        x, y, yaw = rng.normal(size=(3, n))
        v = rng.uniform(-0.5, 2.5, n) if trial % 2 else rng.uniform(0, 1.5, n)  # some above the derating speed
        inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
        volt = rng.uniform(7, 8.4, n)
        a = predict_through_delay(p, x, y, yaw, v, inputs, volt)
        b = old_predict_through_delay(p, x, y, yaw, v, inputs, volt)
        assert all(close(u, w) for u, w in zip(a, b))


def test_tracker_equals_previous_tracker_on_all_branches():
    rng = np.random.default_rng(6)
    p = DEFAULT_PARAMETERS
    new, old = TrajectoryTracker(p), OldTracker(p)
    for trial in range(300):
        n = int(rng.integers(1, 12))
        x, y, yaw = rng.normal(size=(3, n))
        v = rng.uniform(0, 1.2, n) * (rng.random(n) > 0.3)
        inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
        speed = rng.choice([0.0, 0.03, 0.06, 0.8], n) * (rng.random() > 0.2)  # standing, crawling, moving
        h = rng.uniform(-3, 3, n)
        pos = np.stack([x, y], -1) + rng.normal(0, rng.choice([0.001, 0.05]), (n, 2))
        vel = speed[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
        acc = rng.normal(0, 0.5, (n, 2))
        ahead = None
        if trial % 3:
            ahead = pos + rng.normal(0, rng.choice([0.001, 0.01, 0.1]), (n, 2))
            ahead[rng.random(n) < 0.2] = np.nan
        if trial % 7 == 0 and ahead is not None:
            ahead[0] = np.inf
        ref = Reference(pos, vel, acc, ahead)
        volt = np.full(n, 7.8)
        with np.errstate(over="ignore"):  # the inf case
            a = new.control(x, y, yaw, v, inputs, volt, ref)
            b = old.control(x, y, yaw, v, inputs, volt, ref)
        assert all(close(u, w) for u, w in zip(a, b)), trial


def test_locate_hint_equals_bisection():
    rng = np.random.default_rng(8)
    k = 16
    store, fresh = TrajectoryStore(5, capacity=k), None
    t0 = 10**12
    for step in range(200):
        now = t0 + step * 20_000_000
        if step % 10 == 0:
            m = int(rng.integers(2, k))
            t = now - int(rng.integers(0, 3)) * 200_000_000 + np.arange(m, dtype=np.int64) * 200_000_000
            for row in range(5):
                if rng.random() < 0.8:
                    store.receive(row, t, rng.normal(size=(m, 4)), now)
                elif rng.random() < 0.5:
                    store.clear(row)
        q = np.stack([now + np.zeros(5, np.int64), now + 80_000_000 + np.zeros(5, np.int64),
                      now + 480_000_000 + np.zeros(5, np.int64)], 1)
        for query in (q, q[:, 0]):
            valid, start = store.locate(query)
            hint = store._hint
            store._hint = None
            v2, s2 = store.locate(query)  # bisection from scratch
            store._hint = hint
            assert same(valid, v2) and same(start, s2)


def test_all_pairs_overlaps_equal_tree_overlaps():
    rng = np.random.default_rng(0)
    for trial in range(400):
        n = int(rng.integers(0, C._ALL_PAIRS_MAX + 1))
        x, y = rng.uniform(0, rng.uniform(0.2, 3), (2, n))
        yaw = rng.uniform(-4, 4, n)
        length = C.CAR_LENGTH if trial % 2 else rng.uniform(0.1, 0.6, n)
        margin = float(rng.choice([0.0, 0.05]))
        a = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        limit, C._ALL_PAIRS_MAX = C._ALL_PAIRS_MAX, -1
        try:
            b = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        finally:
            C._ALL_PAIRS_MAX = limit
        assert same(a[0], b[0]) and same(a[1], b[1])


def test_grid_overlaps_equal_tree_overlaps(monkeypatch):
    """Many boxes: the compiled grid finds the pairs the k-d tree finds (dense fleets with many
    contacts, sparse ones, mixed sizes; piles beyond its capacity and wide spreads fall back)."""
    rng = np.random.default_rng(1)
    real = C._grid_pairs_kernel
    answered = hits = 0
    for trial in range(200):
        n = int(rng.integers(C._ALL_PAIRS_MAX + 1, 1200))
        side = rng.uniform(0.5, 30) if trial % 5 else rng.uniform(200, 2000)
        x, y = rng.uniform(-side, side, (2, n))
        if trial % 7 == 0:
            x[: n // 2], y[: n // 2] = x[0], y[0]  # a pile
        yaw = rng.uniform(-4, 4, n)
        length = C.CAR_LENGTH if trial % 3 else rng.uniform(0.1, 0.6, n)
        margin = float(rng.choice([0.0, 0.05]))
        k = real(x, y, yaw, *C._sizes(C.CAR_LENGTH, C.CAR_WIDTH, margin)[:2], 0.5, np.empty((2, 8 * n), np.int64))
        answered += k >= 0
        a = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        monkeypatch.setattr(C, "_grid_pairs_kernel", lambda *args: -1)
        b = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        monkeypatch.setattr(C, "_grid_pairs_kernel", real)
        assert same(a[0], b[0]) and same(a[1], b[1]), trial
        hits += a[0].size
    assert answered > 120 and hits > 1000


def test_hermite_fields_and_segment_maxima_equal_full_evaluation():
    rng = np.random.default_rng(11)
    for trial in range(40):
        s = int(rng.integers(1, 25))
        p0, v0 = rng.normal(size=(2, s, 2))
        p1, v1 = p0 + 0.2 * v0 + rng.normal(0, 0.05, (s, 2)), v0 + rng.normal(0, 0.3, (s, 2))
        dt = rng.uniform(0.1, 0.4, s)
        tau = rng.uniform(-0.2, 1.2, (s, 7))
        new, old = H.hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau), \
            old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau)
        assert all(same(a, b) for a, b in zip(new, old))
        k, a = TC.segment_maxima(p0, v0, p1, v1, dt)
        grid = np.linspace(0.0, 1.0, 16)
        cand = np.empty((s, 5))
        _stationary_kernel(p0, v0, p1, v1, dt, cand)
        taus = np.concatenate([np.broadcast_to(grid, (s, 16)), cand], axis=1)
        smp = old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], taus)
        k_ref = np.abs(H.curvature(smp)).max(axis=1)
        ends = old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], np.array([0.0, 1.0]))
        a_ref = np.hypot(ends.acceleration[..., 0], ends.acceleration[..., 1]).max(axis=1)
        assert same(k, k_ref) and same(a, a_ref)


def test_segment_maxima_reuses_the_last_calls_rows_exactly():
    rng = np.random.default_rng(12)
    s = 30
    p0, v0 = rng.normal(size=(2, s, 2))
    p1, v1 = p0 + 0.2 * v0, v0 + rng.normal(0, 0.5, (s, 2))
    dt = np.full(s, 0.2)
    p1[3] = np.nan
    full = TC._segment_maxima(p0, v0, p1, v1, dt, 16)
    assert all(same(a, b) for a, b in zip(TC.segment_maxima(p0, v0, p1, v1, dt), full))
    pick = rng.permutation(s)[:12]
    sub = TC.segment_maxima(p0[pick], v0[pick], p1[pick], v1[pick], dt[pick])  # all remembered
    assert same(sub[0], full[0][pick]) and same(sub[1], full[1][pick])
    v1b = v1.copy()
    v1b[pick[:4]] += 1e-3  # some rows new
    mixed = TC.segment_maxima(p0[pick], v0[pick], p1[pick], v1b[pick], dt[pick])
    ref = TC._segment_maxima(p0[pick], v0[pick], p1[pick], v1b[pick], dt[pick], 16)
    assert same(mixed[0], ref[0]) and same(mixed[1], ref[1])


def test_segment_maxima_remembers_the_two_last_calls_and_computes_only_new_rows(monkeypatch):
    """The runner checks a message's newest segments, the car the changed ones, then the runner
    the next message's: rows of the two last calls are not computed again (and give the same bits)."""
    rng = np.random.default_rng(5)
    s = 9
    p0, v0 = rng.normal(size=(2, s, 2))
    p1, v1 = p0 + 0.2 * v0, v0 + rng.normal(0, 0.5, (s, 2))
    dt = np.full(s, 0.2)
    full = TC._segment_maxima(p0, v0, p1, v1, dt, 16)
    computed = []
    real = TC._segment_maxima

    def counting(*args):
        computed.append(args[0].shape[0])
        return real(*args)

    monkeypatch.setattr(TC, "_segment_maxima", counting)
    a, b, c = np.arange(0, 3), np.arange(3, 6), np.arange(6, 9)
    for rows in (a, b):
        TC.segment_maxima(p0[rows], v0[rows], p1[rows], v1[rows], dt[rows])
    assert computed == [3, 3]
    both = np.r_[a[1:], b]  # rows of the last and of the one before: nothing computed
    got = TC.segment_maxima(p0[both], v0[both], p1[both], v1[both], dt[both])
    assert computed == [3, 3] and same(got[0], full[0][both]) and same(got[1], full[1][both])
    TC.segment_maxima(p0[c], v0[c], p1[c], v1[c], dt[c])  # now the last two calls are `both` and c
    rows = np.r_[a[:1], c]  # a[0] is three calls back: forgotten, computed again
    got = TC.segment_maxima(p0[rows], v0[rows], p1[rows], v1[rows], dt[rows])
    assert computed == [3, 3, 3, 1] and same(got[0], full[0][rows]) and same(got[1], full[1][rows])
