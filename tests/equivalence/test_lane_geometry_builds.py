"""Guards the fast paths of the SUMO-step side against the code they replaced, the same bits or the same
decisions: LaneGeometry's length and window caches (against ``oracles.planning.OldLengths``), the
conflict map's index, the trajectory checks' compiled segment maxima (against their numpy version)
and TrajectoryStore.receive_window (against ``oracles.store.old_receive_window``)."""

import numpy as np
import pytest

from cpm_traffic.planning import geometry
from tests.equivalence.oracles.planning import OldLengths
from tests.equivalence.oracles.store import old_receive_window
from tests.support.arrays import same
from tests.support.lanes import chained_lanes


def test_lane_geometry_fast_paths_equal_the_previous_code():
    rng = np.random.default_rng(5)
    shapes, lengths, succ = chained_lanes(rng)
    new = geometry.LaneGeometry(shapes, lengths, succ, sigma=0.03)
    new._META_ROWS = 4  # the per-entry arrays grow several times
    old = OldLengths(shapes, lengths, succ, sigma=0.03)
    old_entries = {}
    for lane in old.lanes:
        for key in old._contexts(lane):
            old_entries[key] = old.entry(key)
    keys = list(old_entries)
    rng.shuffle(keys)
    ctx = [(p2, *k[1:4], n2) for k in keys[:40] for p2 in (None, keys[0][2]) for n2 in (None, keys[1][2])]
    for key in ctx:
        old_entries[key] = old.entry(key)
    old_window = {(key, s0, s1): old.window_curvature(key, s0, s1) for key in old_entries
                  for s0, s1 in ((-0.05, 0.15), (0.0, 0.2), (0.07, 0.27), (-1.0, 0.02), (0.05, 3.0),
                                 (old._len(key[2]) - 0.14, old._len(key[2]) + 0.09))}
    old._arrays()
    for key in old_entries:  # the same entries in another order, flushed to the arrays in between
        new.entry(key)
        if rng.uniform() < 0.3:
            new._arrays()
    new._arrays()
    assert new._window  # short lanes' contexts kept their curvature
    for key, e in old_entries.items():
        f = new.keys[key]
        for attr in ("_xy", "_heading", "_kappa", "_stretch"):
            assert same(getattr(new, attr)[f], getattr(old, attr)[e]), (key, attr)
        assert (new._offsets[f] - new.offsets[f], new._counts[f], new._ratio[f], new._back[f], new._h[f]) == \
            (0, old._counts[e], old._ratio[e], old._back[e], old._h[e])
    for attr in ("offsets", "counts", "ratio", "back_m", "spacing"):
        ref = np.array(getattr(new, "_" + {"offsets": "offsets", "counts": "counts", "ratio": "ratio",
                                           "back_m": "back", "spacing": "h"}[attr]))
        assert same(getattr(new, attr), ref), attr
    for (key, s0, s1), k in old_window.items():
        assert new.window_curvature(key, s0, s1) == k
    # locate reads the grown arrays the same way
    ids = np.array([new.keys[k] for k in old_entries])
    pos = rng.uniform(0, 0.5, ids.size)
    lat = rng.normal(0, 0.01, ids.size)
    a = new.locate(ids, pos, lat, 0.11, with_rate=True)
    b = old.locate(np.array([old_entries[k] for k in old_entries]), pos, lat, 0.11, with_rate=True)
    assert all(same(x, y) for x, y in zip(a, b))


def _index_from_scratch(m):
    ends, on = {}, {}
    for vid, o in m.cars.items():
        ends.setdefault(o.lanes[o.end_idx], set()).add(vid)
        for l in o.lanes:
            on.setdefault(l, set()).add(vid)
    return ends, on


def _nonempty(index):
    return {l: v for l, v in index.items() if v}


@pytest.mark.parametrize("net, cars, steps", [("cpm_lab", 20, 900), ("grid:4x4", 60, 400)])
def test_intersection_index_kept_between_steps_equals_a_rebuild(net, cars, steps):
    """The cars-by-lane index is kept from step to step (only changed cars indexed again): after
    every step (and so at every step's requests) it holds what a rebuild from the cars holds."""
    import libsumo

    from cpm_traffic.traffic.intersection_manager import IntersectionManager
    from cpm_traffic.network import resolve_network
    from cpm_traffic.traffic.world import SumoWorld

    w = SumoWorld(resolve_network(net), seed=1)
    try:
        ids = w.add_controlled(cars)
        m = IntersectionManager(w)
        w.hold(ids, False)
        m.step()
        changed = 0
        for k in range(steps):
            w.step()
            before = {v: (list(o.lanes), o.end_idx) for v, o in m.cars.items()}
            m.step()
            changed += sum(before.get(v) != (list(o.lanes), o.end_idx) for v, o in m.cars.items())
            m._sync_index()
            ends, on = _index_from_scratch(m)
            assert _nonempty(m._ends) == ends and _nonempty(m._on) == on, k
            assert set(m._indexed) == set(m.cars)
            if k % 10 == 0:
                w.extend_routes(ids)
            if k == steps // 2:  # a car taken out: it leaves the index
                gone = sorted(m.cars)[0]
                w.remove(gone)
        assert changed > steps  # (paths did change: the sync had work to do)
        assert m.stats["grants"] > 0 and m.stats["denials"] > 0
    finally:
        w.close()


@pytest.mark.parametrize("net, cars, steps", [("cpm_lab", 20, 900), ("grid:4x4", 60, 400)])
def test_intersection_requests_tested_against_their_last_blocker_first_give_the_same_answers(net, cars, steps):
    """``_free`` tests the car that blocked the same request last time first; every answer equals
    the full look at all cars (and many answers came from the remembered blocker)."""
    from cpm_traffic.traffic.intersection_manager import IntersectionManager
    from cpm_traffic.network import resolve_network
    from cpm_traffic.traffic.world import SumoWorld

    answers = {"memo": 0, "all": 0, "free": 0, "conflict": 0, "no conflict": 0}

    class Checked(IntersectionManager):
        def _free(self, c, ext, key=None):
            assert key is None or key == tuple(ext)
            last = self._blocked_by.get(c.vid, {}).get(tuple(ext))
            got = super()._free(c, ext, key)
            assert got == (next(self._blockers(c, ext), None) is None)
            answers["free" if got else "memo" if last is not None and self._still_blocks(c, ext, *last) else "all"] += 1
            return got

        def _route_at(self, vid):  # a route (and index) read once per step is the route SUMO has now
            import libsumo

            got = super()._route_at(vid)
            assert got == (libsumo.vehicle.getRoute(vid), libsumo.vehicle.getRouteIndex(vid))
            answers["routes"] = answers.get("routes", 0) + 1
            return got

        def _conflicts(self, ext, o, key=None):  # against ConflictMap.conflict lane pair by lane pair
            assert key is None or key == tuple(ext)
            got = super()._conflicts(ext, o, key)
            m = self.margin
            ref = any(lane != lane_o and self.map.conflict(lane, -m, self.length[lane] + m, lane_o, b0 - m, b1 + m)
                      for lane_o, b0, b1 in self.owned(o) for lane in ext)
            assert got == ref
            answers["conflict" if got else "no conflict"] += 1
            return got

    w = SumoWorld(resolve_network(net), seed=2)
    try:
        ids = w.add_controlled(cars)
        m = Checked(w)
        w.hold(ids, False)
        m.step()
        for k in range(steps):
            w.step()
            m.step(states=w.results)
            if k % 10 == 0:
                w.extend_routes(ids)
    finally:
        w.close()
    assert answers["memo"] > answers["all"] > 0 and answers["free"] > 0, answers
    assert answers["conflict"] > 0 and answers["no conflict"] > 0 and answers["routes"] > 0, answers
    assert m.stats["detours"] > 0, m.stats  # (routes were changed within steps)


def test_intersection_manager_with_subscribed_states_decides_as_with_getters():
    """``step(states=world.results)`` (lane, position, speed from the subscription) runs the
    same simulation as ``step()`` (asking the world for each)."""
    import libsumo

    from cpm_traffic.traffic.intersection_manager import IntersectionManager
    from cpm_traffic.network import resolve_network
    from cpm_traffic.traffic.world import SumoWorld

    def run(use_states):
        w = SumoWorld(resolve_network("cpm_lab"), seed=4)
        try:
            ids = w.add_controlled(20)
            m = IntersectionManager(w)
            w.hold(ids, False)
            m.step()
            for k in range(600):
                w.step()
                m.step(states=w.results if use_states else None)
                if k % 10 == 0:
                    w.extend_routes(ids)
            return dict(m.stats), [(libsumo.vehicle.getLaneID(v), libsumo.vehicle.getLanePosition(v)) for v in ids]
        finally:
            w.close()

    a, b = run(True), run(False)
    assert a == b and a[0]["grants"] > 0


def _segments(rng, s):
    p0, v0 = rng.normal(size=(2, s, 2))
    p1 = p0 + 0.2 * v0 + rng.normal(0, 0.05, (s, 2))
    v1 = v0 + rng.normal(0, 0.3, (s, 2))
    dt = rng.uniform(0.1, 0.4, s)
    kind = rng.integers(0, 8, s)
    v0[kind == 1] = 0.0  # starting from rest
    v1[kind == 2] = 0.0  # coming to rest
    v0[kind == 3], v1[kind == 3], p1[kind == 3] = 0.0, 0.0, p0[kind == 3]  # standing
    p1[kind == 4] = p0[kind == 4] + 1e-4 * rng.normal(size=(int((kind == 4).sum()), 2))  # a crawl
    v1[kind == 5] = -v0[kind == 5]  # a cusp
    p1[kind == 6] *= 1e100  # absurd: overflow to inf/NaN in the polynomials
    return p0, v0, p1, v1, dt


def _roots(p0, v0, p1, v1, dt):
    """The compiled path's taus of the curvature's stationary points."""
    from cpm_traffic.kernels.checks import _stationary_kernel

    cand = np.empty((dt.size, 5))
    _stationary_kernel(*(np.ascontiguousarray(a, dtype=np.float64) for a in (p0, v0, p1, v1, dt)), cand)
    return cand


def test_compiled_segment_maxima_and_sampled_maxima_equal_numpy_bit_for_bit():
    from cpm_traffic.trajectory import checks as TC

    rng = np.random.default_rng(21)
    for trial in range(60):
        s = int(rng.integers(1, 60))
        p0, v0, p1, v1, dt = _segments(rng, s)
        if trial % 10 == 0:
            v1[0] = np.nan
        if trial % 10 == 1:
            p1[-1] = np.inf
        for samples in (16, 2, 5):
            got = TC._segment_maxima(p0, v0, p1, v1, dt, samples)
            ref = TC._segment_maxima_numpy(p0, v0, p1, v1, dt, samples, _roots(p0, v0, p1, v1, dt))
            assert same(got[0], ref[0]) and same(got[1], ref[1]), (trial, samples)
        for samples in (17, 9, 2):
            got = TC.sampled_maxima(p0, v0, p1, v1, dt, samples)
            ref = TC._sampled_maxima_numpy(p0, v0, p1, v1, dt, samples)
            assert same(got[0], ref[0]) and same(got[1], ref[1]), (trial, samples)
    # views (the planner's and the runner's slices) and the empty case
    p0, v0, p1, v1, dt = _segments(rng, 40)
    pv = np.concatenate([p0, v0], axis=1)
    got = TC._segment_maxima(pv[::2, :2], pv[::2, 2:], p1[::2], v1[::2], dt[::2], 16)
    ref = TC._segment_maxima_numpy(pv[::2, :2], pv[::2, 2:], p1[::2], v1[::2], dt[::2], 16,
                                   _roots(p0[::2], v0[::2], p1[::2], v1[::2], dt[::2]))
    assert same(got[0], ref[0]) and same(got[1], ref[1])
    e = np.zeros((0, 2))
    assert all(x.size == 0 for x in TC._segment_maxima(e, e, e, e, np.zeros(0), 16))


def test_receive_window_on_occupied_columns_equals_whole_rows():
    """Random windows (shifting, revised, some rows slow-pathed, cleared, non-finite) into two stores:
    the same stored arrays and the same (done, changed) after every call."""
    from cpm_traffic.trajectory.store import TrajectoryStore

    rng = np.random.default_rng(8)
    n, cap = 12, 16
    a, b = TrajectoryStore(n, capacity=cap), TrajectoryStore(n, capacity=cap)
    t0 = 1_000_000_000
    for step in range(300):
        m = int(rng.integers(2, 12))
        start = t0 + 200_000_000 * int(rng.integers(0, 3))
        t = start + 200_000_000 * np.arange(m, dtype=np.int64)
        if rng.uniform() < 0.1:
            t = t[rng.permutation(m)[: m // 2 + 1]]
            t.sort()
        rows = rng.permutation(n)[: int(rng.integers(1, n + 1))]
        pv = rng.normal(size=(rows.size, t.size, 4))
        if rng.uniform() < 0.5:  # mostly the points stored already, a few revised
            for i, r in enumerate(rows):
                cnt = int(a.count[r])
                for j, tj in enumerate(t):
                    hit = np.flatnonzero(a.t_ns[r, :cnt] == tj)
                    if hit.size and rng.uniform() < 0.8:
                        pv[i, j] = a.pv[r, hit[0]]
        if rng.uniform() < 0.05:
            pv[0, -1, 0] = np.nan
        now = int(t[0]) + int(rng.integers(0, 300_000_000)) if rng.uniform() < 0.9 else int(t[0]) - 1
        got = a.receive_window(rows, t, pv, now)
        ref = old_receive_window(b, rows, t, pv, now)
        assert same(got[0], ref[0]) and same(got[1], ref[1]), step
        for r in np.flatnonzero(~got[0]):  # the slow path for the others, in both
            a.receive(int(rows[r]), t, pv[r], now) if np.isfinite(pv[r]).all() and (np.diff(t) > 0).all() else None
            b.receive(int(rows[r]), t, pv[r], now) if np.isfinite(pv[r]).all() and (np.diff(t) > 0).all() else None
        if rng.uniform() < 0.05:
            r = int(rng.integers(n))
            a.clear(r), b.clear(r)
        t0 += 200_000_000 * int(rng.integers(0, 2))
        for attr in ("t_ns", "pv", "count", "_coef"):
            assert same(getattr(a, attr), getattr(b, attr)), (step, attr)


def test_runner_gives_the_manager_only_states_sumo_still_has(tmp_path, monkeypatch):
    """The runner hands the intersection manager the subscription results, without the twins it
    put back this step (``_check_moves``): every state handed over is what SUMO's getters say at
    that moment. The scenario of ``test_runner``'s stopped leader puts twins back."""
    import libsumo
    import sumolib

    from cpm_traffic.sim import scenario as scn
    from cpm_traffic.traffic.intersection_manager import IntersectionManager
    from cpm_traffic.network import resolve_network
    from cpm_traffic.sim.runner import FleetRunner

    seen = {"states": 0, "moved_steps": 0}
    step = IntersectionManager.step

    def checked(self, states=None):
        for vid, r in (states or {}).items():
            assert r[0x51] == libsumo.vehicle.getLaneID(vid)  # VAR_LANE_ID
            assert r[0x56] == libsumo.vehicle.getLanePosition(vid)  # VAR_LANEPOSITION
            assert r[0x40] == libsumo.vehicle.getSpeed(vid)  # VAR_SPEED
            seen["states"] += 1
        if states is not None and len(states) < len(self.world.results):
            seen["moved_steps"] += 1
        return step(self, states)

    monkeypatch.setattr(IntersectionManager, "step", checked)
    net = sumolib.net.readNet(str(resolve_network("grid:3x3").net_file))
    route = [sorted(e.getID() for e in net.getEdges())[0]]
    for _ in range(3):
        route.append(sorted(net.getEdge(route[-1]).getOutgoing(), key=lambda e: e.getID())[0].getID())
    sc = scn.Scenario(network="grid:3x3", vehicles=2, duration=30.0, routes=[route, route], seed=0)
    r = FleetRunner(sc, tmp_path, progress=False)
    r.start()
    r.step(150)
    r.fleet.positioning.blind[int(np.argmax(r.fleet.dynamics.odometer))] = True
    r.step(900)
    r.finish()
    assert seen["states"] > 0 and seen["moved_steps"] > 0, seen
