"""FastestRoutes rebuilt when the net changes, and SUMO's findRoute where there is no table (one
SumoWorld per test: libsumo runs one simulation per process, test_fastest_routes.py keeps one per net)."""

from __future__ import annotations

import pytest

libsumo = pytest.importorskip("libsumo")

from cpm_traffic.traffic import routes as routing  # noqa: E402
from cpm_traffic.network import resolve_network  # noqa: E402
from cpm_traffic.traffic.world import CONTROLLED_TYPE, SumoWorld  # noqa: E402
from tests.support.routes import route_cost, sumo_route  # noqa: E402


def test_changed_speeds_rebuild_the_table_when_told():
    """A lane made very slow moves SUMO's fastest routes off it: the table built before gives the
    old route until network_changed(), then routes as fast as SUMO's new ones."""
    w = SumoWorld(resolve_network("grid:4x4"), seed=0)
    try:
        e = w.edges
        pairs = [(a, b) for a in e[:12] for b in e if a != b]
        before = {p: w.fastest_route(*p) for p in pairs}
        via = max(pairs, key=lambda p: len(before[p]))  # a long route: slow one of its middle edges
        slow = before[via][len(before[via]) // 2]
        for i in range(libsumo.edge.getLaneNumber(slow)):
            libsumo.lane.setMaxSpeed(f"{slow}_{i}", 0.001)
        assert sumo_route(*via, CONTROLLED_TYPE) != before[via]
        assert w.fastest_route(*via) == before[via]  # (stale until told)
        w.network_changed()
        for p in pairs:  # (as fast as SUMO's: equally fast routes may differ, see test_fastest_routes.py)
            assert route_cost(w.fastest_route(*p), CONTROLLED_TYPE) == pytest.approx(
                libsumo.simulation.findRoute(*p, vType=CONTROLLED_TYPE).travelTime, rel=1e-9)
        assert slow not in w.fastest_route(*via)
    finally:
        w.close()


def test_nets_above_the_size_limit_asksumo_route(monkeypatch):
    monkeypatch.setattr(routing.FastestRoutes, "MAX_EDGES", 10)
    calls = []
    real = libsumo.simulation.findRoute
    monkeypatch.setattr(libsumo.simulation, "findRoute", lambda *a, **k: calls.append(a) or real(*a, **k))
    w = SumoWorld(resolve_network("grid:3x3"), seed=0)
    try:
        calls.clear()
        a, b = w.edges[0], w.edges[-1]
        assert w.fastest_route(a, b) == tuple(real(a, b, vType=CONTROLLED_TYPE).edges)
        assert w._fastest[CONTROLLED_TYPE] is None and calls == [(a, b)]
    finally:
        w.close()
