"""Fleet trajectory store: merge semantics, rejection, vectorized segment lookup."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from cpm_traffic.trajectory import hermite as H
from cpm_traffic.trajectory.store import PAD_NS, TrajectoryError, TrajectoryStore

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def pts(*ms, v=0.0):
    """Points at T0 + ms; px = ms/1000 + v marks which message a point came from."""
    t = np.array([T0 + m * MS for m in ms], dtype=np.int64)
    pv = np.array([[m / 1000 + v, 0.0, 1.0, 0.0] for m in ms])
    return t, pv


def stored(store, row=0):
    t, pv = store.points(row)
    return [int((x - T0) // MS) for x in t], pv


# (name, messages [(ms list, marker, t_now ms)], expected stored ms, expected markers, capacity)
MERGE_CASES = [
    ("any order is sorted", [([400, 0, 200], 0, 0)], [0, 200, 400], [0, 0, 0], 8),
    ("append later points", [([0, 200], 0, 0), ([400, 600], 1, 0)], [0, 200, 400, 600], [0, 0, 1, 1], 8),
    ("repeated time overwrites", [([0, 200, 400], 0, 0), ([200, 600], 1, 0)], [0, 200, 400, 600], [0, 1, 0, 1], 8),
    ("old points dropped, newest past kept", [([0, 200, 400, 600], 0, 0), ([800], 1, 450)], [400, 600, 800], [0, 0, 1], 8),
    ("point exactly at now is the newest past", [([0, 200, 400], 0, 0), ([600], 1, 400)], [400, 600], [0, 1], 8),
    ("all in the past keeps one", [([0, 200], 0, 0), ([100], 1, 5000)], [200], [0], 8),
    ("old points in the new message dropped too", [([0, 200, 400, 600], 1, 300)], [200, 400, 600], [1, 1, 1], 8),
    ("identical duplicates in one message fine", [([0, 200, 200, 400], 0, 0)], [0, 200, 400], [0, 0, 0], 8),
    ("capacity keeps the earliest needed", [([0, 200, 400, 600, 800, 1000], 0, 300)], [200, 400, 600], [0, 0, 0], 3),
]


@pytest.mark.parametrize("name,messages,expect_ms,expect_marker,cap", MERGE_CASES, ids=[c[0] for c in MERGE_CASES])
def test_merge_cases(name, messages, expect_ms, expect_marker, cap):
    store = TrajectoryStore(2, capacity=cap)
    for ms, marker, now in messages:
        t, pv = pts(*ms, v=marker * 100.0)
        store.receive(0, t, pv, T0 + now * MS)
    got_ms, pv = stored(store)
    assert got_ms == expect_ms
    markers = np.round((pv[:, 0] - np.array(expect_ms) / 1000) / 100).astype(int).tolist()
    assert markers == expect_marker
    assert store.count[1] == 0 and (store.t_ns[1] == PAD_NS).all()
    assert (store.t_ns[0, len(expect_ms) :] == PAD_NS).all()


def test_receive_result_counts():
    store = TrajectoryStore(1, capacity=4)
    store.receive(0, *pts(0, 200, 400), T0)
    r = store.receive(0, *pts(400, 600, 800, 1000, 1200, 1200), T0 + 250 * MS)
    assert r.received == 5 and r.overwritten == 1
    assert r.dropped_old == 1  # point 0 (200 is the newest past point)
    assert r.dropped_capacity == 2  # 1000, 1200 do not fit after 200..800
    assert r.stored == 4 and stored(store)[0] == [200, 400, 600, 800]


def snapshot(store):
    return store.t_ns.copy(), store.pv.copy(), store.count.copy(), store._coef.copy()


BAD = [
    ("empty", np.zeros(0, np.int64), np.zeros((0, 4)), "empty"),
    ("nan", *pts(0, 200), "pv[1].vy"),
    ("inf", *pts(0, 200), "pv[0].px"),
    ("negative time", np.array([-5, T0]), np.zeros((2, 4)), "t_ns[0] = -5"),
    ("float times", np.array([1.0e18, 1.1e18]), np.zeros((2, 4)), "t_ns"),
    ("pv shape", np.array([T0, T0 + MS]), np.zeros((2, 5)), "pv"),
    ("pv rows", np.array([T0, T0 + MS]), np.zeros((3, 4)), "pv"),
    ("2-d times", np.array([[T0, T0 + MS]]), np.zeros((2, 4)), "t_ns"),
    ("string pv", np.array([T0]), np.array([["a", "b", "c", "d"]]), "pv"),
    ("repeat with other values", np.array([T0, T0 + MS, T0]), np.array([[0, 0, 1, 0], [1, 0, 1, 0], [0.5, 0, 1, 0]]), "t_ns[2]"),
]


@pytest.mark.parametrize("name,t,pv,needle", BAD, ids=[b[0] for b in BAD])
def test_rejected_messages_leave_row_unchanged(name, t, pv, needle):
    store = TrajectoryStore(2, capacity=8)
    store.receive(0, *pts(0, 200, 400), T0)
    pv = pv.copy() if pv.dtype.kind == "f" else pv
    if name == "nan":
        pv[1, 3] = np.nan
    if name == "inf":
        pv[0, 0] = np.inf
    before = snapshot(store)
    with pytest.raises(TrajectoryError) as exc:
        store.receive(0, t, pv, T0 + 100 * MS)
    assert needle in str(exc.value)
    assert isinstance(exc.value, ValueError)
    for a, b in zip(before, snapshot(store)):
        np.testing.assert_array_equal(a, b)


def test_time_zero_accepted():
    # simulated time is 0-based (reference section 1), so t = 0 is a real time
    store = TrajectoryStore(1)
    store.receive(0, np.array([0, 200 * MS]), np.zeros((2, 4)), 0)
    assert store.count[0] == 2


def test_negative_positions_and_single_point_accepted():
    store = TrajectoryStore(1)
    store.receive(0, np.array([T0]), np.array([[-1.0, -2.0, -0.5, 0.0]]), T0)
    assert store.count[0] == 1
    valid, _ = store.segment_at(np.array([T0]))
    assert not valid[0]  # a single point gives no segment


def test_clear():
    store = TrajectoryStore(3)
    for r in range(3):
        store.receive(r, *pts(0, 200, 400), T0)
    store.clear(1)
    assert store.count.tolist() == [3, 0, 3]
    valid, _ = store.segment_at(np.full(3, T0 + 100 * MS))
    assert valid.tolist() == [True, False, True]
    store.clear_all()
    assert not store.segment_at(np.full(3, T0 + 100 * MS))[0].any()
    assert (store.t_ns == PAD_NS).all()


def test_segment_boundaries():
    store = TrajectoryStore(1)
    store.receive(0, *pts(0, 200, 400), T0)
    q = np.array([[T0 - 1, T0, T0 + 200 * MS, T0 + 400 * MS - 1, T0 + 400 * MS]])
    valid, s, idx = store.segment_at(q, return_index=True)
    assert valid.tolist() == [[False, True, True, True, False]]
    assert idx[0, 1:4].tolist() == [0, 1, 1]
    np.testing.assert_allclose(s.position[0, 1], [0.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(s.position[0, 2], [0.2, 0.0], atol=1e-12)
    assert np.isnan(s.position[0, [0, 4]]).all()


def reference_segment_at(store, q):
    """Plain per-vehicle implementation of the spec, for comparison."""
    n, m = q.shape
    valid = np.zeros((n, m), bool)
    out = [np.full((n, m, 2), np.nan) for _ in range(4)]
    for r in range(n):
        t, pv = store.points(r)
        for j in range(m):
            before = [i for i in range(len(t)) if t[i] <= q[r, j]]
            after = [i for i in range(len(t)) if t[i] > q[r, j]]
            if not before or not after:
                continue
            i, k = before[-1], after[0]
            dt_ns = int(t[k] - t[i])
            s = H.hermite(pv[i, :2], pv[i, 2:], pv[k, :2], pv[k, 2:], dt_ns / 1e9, int(q[r, j] - t[i]) / dt_ns)
            valid[r, j] = True
            for f, v in zip(out, s):
                f[r, j] = v
    return valid, out


@settings(max_examples=40, deadline=None)
@given(
    st.integers(1, 6),
    st.sampled_from([2, 3, 5, 8, 16]),
    st.integers(1, 4),
    st.integers(0, 2**32 - 1),
)
def test_segment_at_equals_reference(n, cap, m, seed):
    rng = np.random.default_rng(seed)
    store = TrajectoryStore(n, capacity=cap)
    for r in range(n):
        for _ in range(rng.integers(0, 3)):  # 0..2 messages per vehicle
            k = int(rng.integers(1, 10))
            t = T0 + rng.choice(np.arange(0, 4000, 50), size=k, replace=False) * MS
            store.receive(r, t, rng.uniform(-2, 2, (k, 4)), T0 + int(rng.integers(0, 2000)) * MS)
    q = T0 + rng.integers(-200, 4200, (n, m)) * MS + rng.integers(-1, 2, (n, m))
    for r in range(n):  # some queries exactly on stored knots
        if store.count[r] and rng.random() < 0.5:
            q[r, 0] = store.t_ns[r, rng.integers(0, store.count[r])]
    valid, sample = store.segment_at(q)
    ref_valid, ref = reference_segment_at(store, q)
    np.testing.assert_array_equal(valid, ref_valid)
    for a, b in zip(sample, ref):
        np.testing.assert_allclose(a[valid], b[valid], rtol=1e-9, atol=1e-9)
        assert np.isnan(a[~valid]).all()
    v1, s1 = store.segment_at(q[:, 0])  # the (N,) form agrees with column 0
    np.testing.assert_array_equal(v1, valid[:, 0])
    np.testing.assert_allclose(s1.position[v1], sample.position[:, 0][v1])
