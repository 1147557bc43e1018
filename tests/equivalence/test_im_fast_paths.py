"""Guards the intersection manager's fast paths against what they replace: the request test that reads
SUMO's acceleration only when the answer depends on it (against ``oracles.intersections.old_asks``), the
values the manager keeps instead of asking SUMO (against SUMO's getters, in the runner), the
float32 conflict lookup (against bounding then the float64 kernel), and the wait-for graph built
from the waiting cars' tests alone (against all blockers filtered)."""

from __future__ import annotations

import math

import pytest
from hypothesis import example, given, settings
from hypothesis import strategies as st

libsumo = pytest.importorskip("libsumo")

from cpm_traffic.traffic import conflict_map as CM  # noqa: E402
from cpm_traffic.traffic import intersection_manager as I  # noqa: E402
from cpm_traffic.network import resolve_network  # noqa: E402
from cpm_traffic.traffic.world import SumoWorld  # noqa: E402
from tests.equivalence.oracles.intersections import old_asks  # noqa: E402


_num = st.floats(allow_nan=False, allow_infinity=False)
_small = st.floats(-50.0, 50.0)


@settings(max_examples=3000)
@given(gap=st.one_of(_num, _small), v=st.one_of(_num, _small, st.just(0.0), st.just(-0.0)),
       b=st.one_of(_num, st.floats(0.01, 10.0)), act=st.one_of(_num, st.sampled_from([0.1, 0.2, 0.3])),
       dt=st.one_of(st.floats(1e-9, 1e300), st.sampled_from([0.1, 0.05])),
       horizon=st.one_of(_num, st.just(0.15)), accel=st.one_of(_num, _small, st.just(0.0), st.just(-0.0)))
@example(gap=0.1, v=-1.0, b=1.2, act=0.2, dt=0.1, horizon=0.15, accel=5.0)  # backwards: a brings v1 to 0
@example(gap=0.1, v=0.0, b=1e308, act=0.2, dt=0.1, horizon=0.15, accel=1e308)  # 2 b overflows: inf / inf
def test_request_test_reads_the_acceleration_only_when_it_matters(gap, v, b, act, dt, horizon, accel):
    reads = []

    def get_acceleration(vid):
        reads.append(vid)
        return accel

    try:
        want = old_asks(gap, v, b, act, dt, horizon, accel)
    except ZeroDivisionError:
        with pytest.raises(ZeroDivisionError):
            I._asks(gap, v, b, act, dt, horizon, "car", get_acceleration)
        return
    assert I._asks(gap, v, b, act, dt, horizon, "car", get_acceleration) == want
    if act <= dt:
        assert not reads


@settings(max_examples=3000)
@given(gap=st.one_of(_num, _small), v=st.one_of(_num, _small, st.just(0.0)), b=st.one_of(_num, st.floats(0.01, 10.0)),
       act=st.one_of(_num, st.sampled_from([0.1, 0.2, 0.3])), dt=st.one_of(st.floats(1e-9, 1e300), st.sampled_from([0.1, 0.05])),
       horizon=st.one_of(_num, st.just(0.15)), a_max=st.one_of(st.floats(0.0, 1e6), st.just(0.8)),
       share=st.one_of(st.floats(0.0, 1.0), st.just(1.0), st.floats(-5.0, 0.0)))
@example(gap=0.5, v=0.5, b=1.2, act=0.2, dt=0.1, horizon=0.15, a_max=0.8, share=1.0)  # asks at a_max only
def test_request_test_with_the_most_acceleration_equals_reading_it(gap, v, b, act, dt, horizon, a_max, share):
    """A car that does not ask at ``a_max`` is not asked about its acceleration; where the
    acceleration is at most ``a_max`` the answer is the one of reading it."""
    accel = a_max * share if share >= 0 else share
    try:
        want = old_asks(gap, v, b, act, dt, horizon, accel)
    except ZeroDivisionError:
        return
    assert I._asks(gap, v, b, act, dt, horizon, "car", lambda vid: accel, a_max) == want


def test_request_test_with_the_most_acceleration_near_the_bound():
    """The lab's numbers, gaps around where the answer turns, accelerations up to the car's accel."""
    import numpy as np

    for a_max in (0.8, 0.8 * (1 + 1e-9) + 1e-12, 2.0):
        for gap in np.linspace(0.3, 0.7, 401):
            for v in (0.0, 0.3, 0.5, 0.9):
                for accel in (0.0, 0.4 * a_max, a_max, -1.0):
                    want = old_asks(float(gap), v, 1.2, 0.2, 0.1, 0.15, accel)
                    assert I._asks(float(gap), v, 1.2, 0.2, 0.1, 0.15, "x", lambda vid: accel, a_max) == want


def test_request_test_on_the_lab_numbers_mostly_skips_the_read():
    """(0.2 s action steps, 0.1 s steps, 1.2 m/s^2: a car close to its authority end asks at a = 0.)"""
    calls = []
    acceleration = lambda v: calls.append(v) or 0.5  # noqa: E731
    assert I._asks(0.1, 0.5, 1.2, 0.2, 0.1, 0.15, "x", acceleration) and not calls
    assert not I._asks(3.0, 0.5, 1.2, 0.2, 0.1, 0.15, "x", acceleration) and calls == ["x"]
    # (far from its authority end even at the car's accel, 0.8 m/s^2: not read either)
    assert not I._asks(3.0, 0.5, 1.2, 0.2, 0.1, 0.15, "x", acceleration, 0.8) and calls == ["x"]
    assert I._asks(0.45, 0.5, 1.2, 0.2, 0.1, 0.15, "x", acceleration, 0.8) and calls == ["x", "x"]


def test_route_ids_are_reused_so_routes_are_read_every_step():
    """Why routes are not kept across steps keyed by the route id (SumoWorld.route_at keeps them until
    told of a change instead): SUMO names a changed route
    ``!vid!var#k`` with the least k not in use, so two changes give back the first id with other
    edges (a car that did not ask in between would keep a stale route)."""
    w = SumoWorld(resolve_network("cpm_lab"), seed=1)
    try:
        ids = w.add_controlled(2)
        w.hold(ids, False)
        v = ids[0]
        seen = {}
        reused = 0
        for k in range(6):
            route, rid = libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteID(v)
            reused += rid in seen and seen[rid] != route
            seen[rid] = route
            idx = libsumo.vehicle.getRouteIndex(v)
            if k % 2:
                libsumo.vehicle.changeTarget(v, w.edges[(k * 13) % len(w.edges)])
            else:
                tail = libsumo.simulation.findRoute(route[-1], w.edges[(k * 7) % len(w.edges)]).edges
                libsumo.vehicle.setRoute(v, list(route[idx:]) + list(tail[1:]))
        assert reused > 0
    finally:
        w.close()


class _Checked(I.IntersectionManager):
    """The manager with every value it keeps instead of asking SUMO checked against SUMO's getters."""

    checks: dict = {}

    def _count(self, what):
        self.checks[what] = self.checks.get(what, 0) + 1

    def _step(self, states):
        super()._step(states)
        V = libsumo.vehicle
        for vid, c in self.cars.items():  # constants read when the car was first seen
            assert (c.min_gap, c.decel, c.action_step, c.length) == \
                (V.getMinGap(vid), V.getDecel(vid), V.getActionStepLength(vid), V.getLength(vid)), vid
            assert c.stop_len == 2 * (V.getLength(vid) + V.getMinGap(vid))
            self._count("constants")

    def _route_at(self, vid):
        got = super()._route_at(vid)
        assert got == (libsumo.vehicle.getRoute(vid), libsumo.vehicle.getRouteIndex(vid))
        self._count("routes")
        return got

    def _next_connection(self, c, chain=True):  # the answer kept with the car: the answer computed anew
        before = c._next
        got = super()._next_connection(c, chain)
        last = c.lanes[c.end_idx]
        if last not in self.internal:
            route, ridx = libsumo.vehicle.getRoute(c.vid), libsumo.vehicle.getRouteIndex(c.vid)
            assert got == self._next_connection_of(c, route, ridx, last, chain)
            self._count("kept answers" if c._next is before else "new answers")
        return got

    def _detour(self, c):
        if self._in_step and c.vid in self._lane_now:
            assert self.edge_of[self._lane_now[c.vid]] == libsumo.vehicle.getRoadID(c.vid)
            self._count("roads")
        last, before = c.lanes[c.end_idx], c._plan
        fresh = planned = False
        if last not in self.internal and not c.end < c.front - 1e-6:  # (else it plans nothing)
            V = libsumo.vehicle
            fresh = self._detour_plan(c, V.getRoute(c.vid), V.getRouteIndex(c.vid), V.getRoadID(c.vid), last)
            planned = True
        got = super()._detour(c)
        if planned:  # the plan it used (kept or new) is the plan computed anew
            assert c._plan[1] == fresh
            self._count("kept plans" if c._plan is before else "new plans")
        return got

    def _deny(self, c):
        super()._deny(c)
        assert self._speed_now[c.vid] == libsumo.vehicle.getSpeed(c.vid)  # (after its setSpeed / setStop)
        self._count("speeds")

    def _still_blocks(self, c, ext, kind, oid, release=None):  # a conflict held by its last points is one
        got = super()._still_blocks(c, ext, kind, oid, release)
        if kind == "conflict":
            o = self.cars.get(oid)
            held = o is not None and oid != c.vid and self._conflicts(ext, o)
            assert held or not got, (c.vid, ext, oid)
            if release is not None and release[0] is o:
                self._count("held by their points" if got else "let go" if not held else "grown past its points")
        return got

    def _rears(self, lane):  # the cars and rears kept for the step are SUMO's now
        kept = self._in_step and lane in self._rears_now
        got = super()._rears(lane)
        V = libsumo.vehicle
        assert got == (list(libsumo.lane.getLastStepVehicleIDs(lane)),
                       [V.getLanePosition(v) - V.getLength(v) for v in libsumo.lane.getLastStepVehicleIDs(lane)])
        self._count("kept rears" if kept else "new rears")
        return got


@pytest.mark.parametrize("net, cars, seconds", [("cpm_lab", 20, 40), ("grid:4x4", 60, 30)])
def test_values_the_manager_keeps_equal_sumo_getters_in_the_runner(monkeypatch, net, cars, seconds):
    """In the runner (action steps aligned before the manager starts, routes extended and repaired,
    detours): constants, routes, roads and speeds the manager keeps are what SUMO's getters say."""
    from cpm_traffic.sim import runner as R
    from cpm_traffic.vehicle.dynamics import DT_NS
    from cpm_traffic.sim.scenario import Scenario

    monkeypatch.setattr(R, "IntersectionManager", _Checked)
    _Checked.checks = {}
    r = R.FleetRunner(Scenario(network=net, vehicles=cars, duration=seconds, seed=0, record_states=False), None,
                      progress=False)
    r.start()
    try:
        r.step(int(round(seconds * 1e9 / DT_NS)))
        stats = dict(r.intersections.stats)
    finally:
        r.finish()
    checks = _Checked.checks
    assert checks.get("constants", 0) > 0 and checks.get("routes", 0) > 0 and checks.get("speeds", 0) > 0, checks
    assert checks.get("kept answers", 0) > checks.get("new answers", 0) > 0, checks
    assert stats["grants"] > 0 and stats["denials"] > 0, stats
    assert checks.get("held by their points", 0) > checks.get("let go", 0) > 0, checks
    if net == "grid:4x4":  # (long exit lanes: the room test)
        assert checks.get("kept rears", 0) > 0 and checks.get("new rears", 0) > 0, checks
    if net == "cpm_lab":
        assert checks.get("roads", 0) > 0 and stats["detours"] > 0, (checks, stats)
        assert checks.get("kept plans", 0) > checks.get("new plans", 0) > 0, checks


@pytest.fixture(scope="module")
def conflict_map():
    import numpy as np

    from tests.support.lanes import chained_lanes

    shapes, lengths, succ = chained_lanes(np.random.default_rng(11))
    return CM.ConflictMap(shapes, lengths, succ, conflict_distance=0.125, follow_distance=0.35, spacing=0.02)


@settings(max_examples=2000)
@given(data=st.data())
def test_conflict_kernel_rounding_python_floats_equals_bound_then_kernel(conflict_map, data):
    """``_conflict_kernel_f32`` (the manager's lookup) == ``_conflict_kernel`` after ``_bound``."""
    from cpm_traffic.kernels.conflicts import _bound, _conflict_kernel, _conflict_kernel_f32

    cm = conflict_map
    pairs = cm.lane_pairs()
    a, b = data.draw(st.sampled_from(pairs + [(pairs[0][0], pairs[-1][0])]))
    ka, kb = cm._index[a], cm._index[b]
    pb = [float(x) for x in cm.positions(b)]
    near = st.sampled_from(pb).flatmap(lambda x: st.sampled_from([x, math.nextafter(x, 1.0), math.nextafter(x, -1.0),
                                                                   x + 5e-9, x - 5e-9, (x + 1e-3)]))
    ends = st.one_of(st.floats(-0.1, 2.0), near, st.integers(-1, 2))
    a0, a1, b0, b1 = (data.draw(ends) for _ in range(4))
    args = (cm._codes, cm._starts, cm._table, cm._pos, cm._lane_starts, ka * cm._n_lanes + kb, kb)
    want = _conflict_kernel(*args, _bound(a0), _bound(a1), _bound(b0), _bound(b1))
    assert _conflict_kernel_f32(*args, a0, a1, b0, b1) == want == cm.conflict(a, a0, a1, b, b0, b1)


@settings(max_examples=2000)
@given(data=st.data())
def test_last_conflicting_point_is_where_the_conflict_ends(conflict_map, data):
    """``_conflict_last_f32`` (what a remembered conflict is re-tested by) is -inf exactly where
    ``_conflict_kernel_f32`` finds no conflict; else it is a point of lane b in the stretch that
    conflicts (the stretch [p, p] conflicts) and the last one (a stretch starting after it does not)."""
    import numpy as np

    from cpm_traffic.kernels.conflicts import _conflict_kernel_f32, _conflict_last_f32

    cm = conflict_map
    pairs = cm.lane_pairs()
    a, b = data.draw(st.sampled_from(pairs + [(pairs[0][0], pairs[-1][0])]))
    ka, kb = cm._index[a], cm._index[b]
    pb = [float(x) for x in cm.positions(b)]
    near = st.sampled_from(pb).flatmap(lambda x: st.sampled_from([x, math.nextafter(x, 1.0), math.nextafter(x, -1.0),
                                                                   x + 5e-9, x - 5e-9, (x + 1e-3)]))
    ends = st.one_of(st.floats(-0.1, 2.0), near)
    a0, a1, b0, b1 = (data.draw(ends) for _ in range(4))
    args = (cm._codes, cm._starts, cm._table, cm._pos, cm._lane_starts, ka * cm._n_lanes + kb, kb)
    p = _conflict_last_f32(*args, a0, a1, b0, b1)
    assert (p != -math.inf) == _conflict_kernel_f32(*args, a0, a1, b0, b1)
    if p != -math.inf:
        assert p in pb and float(np.float32(b0)) <= p <= float(np.float32(b1))
        assert _conflict_kernel_f32(*args, a0, a1, p, p)
        after = float(np.nextafter(np.float32(p), np.float32(np.inf)))  # (the next float32: stretch ends are rounded)
        assert not _conflict_kernel_f32(*args, a0, a1, after, b1)


def test_remembered_conflict_is_not_held_by_a_lane_behind_the_path():
    """A remembered conflict's points count while their lane is on the blocker's path: a blocker put
    back (its rear behind a lane it has dropped) holds by them only as far as the lookups say."""
    w = SumoWorld(resolve_network("cpm_lab"), seed=3)
    try:
        ids = w.add_controlled(20)
        im = I.IntersectionManager(w)
        w.hold(ids, False)
        tried = 0
        for _ in range(400):
            w.step()
            im.step()
            for vid, memo in sorted(im._blocked_by.items()):
                for ext, (kind, oid, release) in sorted(memo.items()):
                    if kind != "conflict" or release is None or im.cars.get(oid) is not release[0]:
                        continue
                    o, c = release[0], im.cars[vid]
                    a, b, _ = max(release[2])
                    k = o.start.index(a)
                    if k == 0 or k > min(o.idx, o.end_idx):
                        continue
                    saved = (list(o.lanes), list(o.start), list(o._len), o.idx, o.end_idx, o.front)
                    drop = k + 1  # the lane with the last points leaves the path, the rear goes back onto it
                    del o.lanes[:drop], o.start[:drop], o._len[:drop]
                    o.idx, o.end_idx = o.idx - drop, o.end_idx - drop
                    if o.idx < 0 or o.end_idx < 0:
                        o.lanes[:], o.start[:], o._len[:], o.idx, o.end_idx, o.front = saved
                        continue
                    o.front = b + o.length + im.margin - 1e-6
                    got = im._still_blocks(c, list(ext), kind, oid, release)
                    assert not got or im._conflicts(list(ext), o), (vid, ext, oid)
                    tried += 1
                    o.lanes[:], o.start[:], o._len[:], o.idx, o.end_idx, o.front = saved
        assert tried > 0
    finally:
        w.close()


def test_manager_conflicts_equal_conflict_map_lookups():
    """``_conflicts`` (kernel called inline) == ``ConflictMap.conflict`` lane pair by lane pair, with
    the margin a Python float and a numpy float (numpy scalars are not rounded to float32: that
    margin takes ConflictMap.conflict's path)."""
    import numpy as np

    w = SumoWorld(resolve_network("cpm_lab"), seed=3)
    try:
        ids = w.add_controlled(20)
        im = I.IntersectionManager(w)
        w.hold(ids, False)
        for _ in range(60):
            w.step()
            im.step()
        seen = {}
        for m in (0.03, np.float64(0.03), 0.0, np.float64(0.01)):
            im.margin = m
            for c in im.cars.values():
                ext = im._next_connection(c, chain=False) or c.lanes[-2:]
                for o in im.cars.values():
                    if o is c:
                        continue
                    ref = any(lane != lane_o and im.map.conflict(lane, -m, im.length[lane] + m, lane_o, b0 - m, b1 + m)
                              for lane_o, b0, b1 in im.owned(o) for lane in ext)
                    assert im._conflicts(ext, o) == ref
                    seen[ref] = seen.get(ref, 0) + 1
        assert seen.get(True, 0) > 0 and seen.get(False, 0) > 0, seen
    finally:
        w.close()


def test_wait_for_graph_tests_only_waiting_cars_and_finds_the_same_edges():
    """``wait_for`` asks ``_blocking`` for the waiting cars only (the others' conflict tests are not
    done): the same edges as every blocker filtered to the waiting cars afterwards."""
    w = SumoWorld(resolve_network("cpm_lab"), seed=3)
    try:
        ids = w.add_controlled(20)
        im = I.IntersectionManager(w)
        w.hold(ids, False)
        edges = 0
        for step in range(200):
            w.step()
            im.step()
            if step % 20:
                continue
            cars = sorted(im.cars)
            for waiting in ({v: im._next_connection(im.cars[v], chain=False) for v in cars[k::2]} for k in (0, 1)):
                waiting = {v: ext for v, ext in waiting.items() if ext is not None}
                want = {v: sorted({o for o in im._blocking(im.cars[v], ext) if o in waiting and o != v})
                        for v, ext in sorted(waiting.items())}
                assert im.wait_for(waiting) == want
                edges += sum(map(len, want.values()))
        assert edges > 0
    finally:
        w.close()


def _tarjan_cycles(graph):
    """The wait-for cycles as a hand-written Tarjan search finds them (the oracle of ``cycles``)."""
    index, low, on, stack, out = {}, {}, set(), [], []
    for root in sorted(graph):
        if root in index:
            continue
        work = [(root, iter(graph.get(root, ())))]
        index[root] = low[root] = len(index)
        stack.append(root)
        on.add(root)
        while work:
            v, it = work[-1]
            for w in it:
                if w not in index:
                    index[w] = low[w] = len(index)
                    stack.append(w)
                    on.add(w)
                    work.append((w, iter(graph.get(w, ()))))
                    break
                if w in on:
                    low[v] = min(low[v], index[w])
            else:
                work.pop()
                if work:
                    low[work[-1][0]] = min(low[work[-1][0]], low[v])
                if low[v] == index[v]:
                    part = []
                    while True:
                        w = stack.pop()
                        on.discard(w)
                        part.append(w)
                        if w == v:
                            break
                    if len(part) > 1:
                        out.append(sorted(part))
    return sorted(out)


def _reach(graph, v):
    seen, todo = {v}, [v]
    while todo:
        for w in graph.get(todo.pop(), ()):
            if w not in seen:
                seen.add(w)
                todo.append(w)
    return seen


_cars = st.sampled_from([f"cpm_{k}" for k in range(12)] + ["bg_0", "bg_1"])


@settings(max_examples=1500)
@given(graph=st.dictionaries(_cars, st.lists(_cars, max_size=4)))
def test_wait_for_cycles_are_the_strongly_connected_parts(graph):
    """``cycles`` (scipy's strongly connected components) gives the hand-written Tarjan's list, and
    each part is a largest set of cars that all reach each other (more than one car)."""
    graph = {v: sorted({w for w in ws if w != v}) for v, ws in graph.items()}  # (wait_for: nobody waits for itself)
    got = I.IntersectionManager.cycles(graph)
    assert got == _tarjan_cycles(graph)
    reach = {v: _reach(graph, v) for v in set(graph).union(*graph.values())}
    for part in got:
        assert part == sorted(part) and len(part) > 1
        assert all(w in reach[v] for v in part for w in part)
        assert not any(v in reach[o] and o in reach[v] for v in part for o in reach if o not in part)
    assert sorted(v for p in got for v in p) == sorted(v for v in reach if any(v in reach[w] for w in reach[v] - {v}))
