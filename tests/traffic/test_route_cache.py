"""SumoWorld.route_at keeps routes across steps: every answer against SUMO's getters, in the runner
(detours, extended and repaired routes, twins moved back) and in the env's low mode (moveToXY with
keepRoute 2 every step, which may give a car another route)."""

from __future__ import annotations

import numpy as np
import pytest

libsumo = pytest.importorskip("libsumo")

from cpm_traffic.traffic import world as routing  # noqa: E402
from cpm_traffic.vehicle.dynamics import DT_NS  # noqa: E402
from cpm_traffic.sim.scenario import Scenario  # noqa: E402


@pytest.fixture
def checked(monkeypatch):
    """route_at checked on every call; counts answers taken from the kept edges / index."""
    counts = {"calls": 0, "kept edges": 0, "kept index": 0, "set": 0}
    real_route_at, real_set_route = routing.SumoWorld.route_at, routing.SumoWorld.set_route

    def route_at(self, vid):
        kept = vid in self._route_edges
        kept_index = vid in self._route_index
        got = real_route_at(self, vid)
        assert got == (libsumo.vehicle.getRoute(vid), libsumo.vehicle.getRouteIndex(vid)), vid
        counts["calls"] += 1
        counts["kept edges"] += kept
        counts["kept index"] += kept_index
        return got

    def set_route(self, vid, edges):
        counts["set"] += 1
        return real_set_route(self, vid, edges)

    monkeypatch.setattr(routing.SumoWorld, "route_at", route_at)
    monkeypatch.setattr(routing.SumoWorld, "set_route", set_route)
    return counts


@pytest.mark.parametrize("net, cars, seconds", [("cpm_lab", 20, 40), ("grid:4x4", 60, 20)])
def test_kept_routes_equal_sumo_getters_in_the_runner(checked, net, cars, seconds):
    from cpm_traffic.sim.runner import FleetRunner

    r = FleetRunner(Scenario(network=net, vehicles=cars, duration=seconds, seed=0, record_states=False), None,
                    progress=False)
    r.start()
    try:
        r.step(int(round(seconds * 1e9 / DT_NS)))
        detours = r.intersections.stats["detours"]
    finally:
        r.finish()
    # most answers come from what is kept, and routes were changed under it (extended, detoured)
    assert checked["calls"] > 1000 and checked["set"] > 0, checked
    assert checked["kept edges"] > 0.9 * checked["calls"] and checked["kept index"] > 0.2 * checked["calls"], checked
    if net == "cpm_lab":
        assert detours > 0


def test_kept_routes_equal_sumo_getters_with_cars_moved_by_move_to_xy(checked):
    """Low mode: each SUMO twin is put on its car by moveToXY (keepRoute 2) before every SUMO step."""
    from cpm_traffic.rl.simulation import EnvRunner

    r = EnvRunner(Scenario(vehicles=4, background=3, seed=1, record_states=False), "low")
    r.start()
    try:
        for _ in range(40):
            r.env_step(np.tile([0.4, 0.6], (4, 1)))
        for v in r.loop.sumo_ids:  # and what is kept at the end, read once more
            if v in r.world.present:
                r.world.route_at(v)
    finally:
        r.close()
    assert checked["calls"] > 0, checked


def test_set_route_and_changed_read_anew():
    """After set_route the kept route is SUMO's new one; after changed() too; removal forgets."""
    from cpm_traffic.network import resolve_network

    w = routing.SumoWorld(resolve_network("cpm_lab"), seed=2)
    try:
        ids = w.add_controlled(3)
        w.hold(ids, False)
        for _ in range(5):
            w.step()
        v = ids[0]
        route, idx = w.route_at(v)
        tail = libsumo.simulation.findRoute(route[-1], w.edges[7]).edges
        w.set_route(v, list(route[idx:]) + list(tail[1:]))
        assert w.route_at(v) == (libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteIndex(v)) != (route, idx)
        # a change made behind its back is seen once it is told (changed)
        route, idx = w.route_at(v)
        libsumo.vehicle.changeTarget(v, w.edges[11])
        w.changed([v])
        assert w.route_at(v) == (libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteIndex(v)) != (route, idx)
        # moveToXY acts in the next step: a car marked changed and read before it is read anew after it
        w.step()
        w.route_at(v)
        w.changed([ids[2]])
        w.route_at(ids[2])
        w.step()
        assert ids[2] not in w._route_edges and v in w._route_edges
        assert w.route_at(v) == (libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteIndex(v))
        w.remove(ids[1])
        assert ids[1] not in w._route_edges
    finally:
        w.close()


def test_route_index_is_kept_while_its_car_stays_on_its_lane():
    """SUMO's route index moves on only as a car enters the next edge: kept across steps while the
    car's lane is the one it was read on, read anew (and right) once it is on another."""
    from cpm_traffic.network import resolve_network

    w = routing.SumoWorld(resolve_network("grid:4x4"), seed=3)
    try:
        ids = w.add_controlled(6)
        w.step()
        for v in ids:
            w.route_at(v)
        for _ in range(3):  # held: nobody moves
            w.step()
            assert all(v in w._route_index for v in ids)
        w.hold(ids, False)
        dropped = set()
        for _ in range(100):
            lanes = {v: w.results[v][libsumo.constants.VAR_LANE_ID] for v in ids}
            w.step()
            for v in ids:
                moved = w.results[v][libsumo.constants.VAR_LANE_ID] != lanes[v]
                assert (v in w._route_index) == (not moved), v
                dropped |= {v} if moved else set()
                assert w.route_at(v) == (libsumo.vehicle.getRoute(v), libsumo.vehicle.getRouteIndex(v))
        assert len(dropped) == len(ids)
    finally:
        w.close()
