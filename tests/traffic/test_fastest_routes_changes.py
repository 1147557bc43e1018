"""FastestRoutes rebuilt when the net changes, and searched row by row on large nets (one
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


def test_nets_above_the_size_limit_search_rows_on_demand(monkeypatch):
    """Above MAX_EDGES no whole table is built: a source's row is searched when a route from it is
    first asked for, SUMO's findRoute is not asked, the routes are the whole table's, and only the
    last ROWS rows are kept."""
    w = SumoWorld(resolve_network("grid:3x3"), seed=0)
    try:
        whole = routing.FastestRoutes(w, w.edges, CONTROLLED_TYPE)
        monkeypatch.setattr(routing.FastestRoutes, "MAX_EDGES", 10)
        monkeypatch.setattr(routing.FastestRoutes, "ROWS", 3)
        w.network_changed()
        pairs = [(a, b) for a in w.edges for b in w.edges]
        w.fastest_route(*pairs[0])  # (the table is built at the first route)
        table = w._fastest[CONTROLLED_TYPE]
        assert table.pred is None and whole.pred is not None
        calls = []
        real = libsumo.simulation.findRoute
        monkeypatch.setattr(libsumo.simulation, "findRoute", lambda *a, **k: calls.append(a) or real(*a, **k))
        assert [w.fastest_route(a, b) for a, b in pairs] == [whole.route(a, b) for a, b in pairs]
        assert calls == [] and len(table._rows) == 3
        assert sorted(table._rows) == sorted(table.index[a] for a in w.edges[-3:])
        for i, row in table._rows.items():
            assert (row == whole.pred[i]).all()
    finally:
        w.close()
