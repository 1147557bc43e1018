"""What a new run on the same network reads again: the net's checks and drivable part, its lanes'
multi-lane flag and the intersection manager's lane tables are read once per process and version
of the file (an env's reset loads the same net every episode); a changed file is read anew."""

from __future__ import annotations

import os

import pytest

libsumo = pytest.importorskip("libsumo")

import cpm_traffic.network as network  # noqa: E402
from cpm_traffic.traffic import intersection_manager as im  # noqa: E402
from cpm_traffic.traffic import world as routing  # noqa: E402


def _counting(monkeypatch, owner, name):
    calls = []
    real = getattr(owner, name)

    def counted(*a, **k):
        calls.append(a)
        return real(*a, **k)

    monkeypatch.setattr(owner, name, counted)
    return calls


def test_resolve_network_reads_a_net_once_per_version(tmp_path, monkeypatch):
    checks = _counting(monkeypatch, network, "check_net")
    parts = _counting(monkeypatch, network, "drivable_part")
    a = network.resolve_network("grid:3x3", workdir=tmp_path)
    b = network.resolve_network("grid:3x3", workdir=tmp_path)
    assert a == b and a.drivable_edges == b.drivable_edges and a.capacity == b.capacity > 0
    assert len(checks) == 1 and len(parts) == 1
    st = a.net_file.stat()
    os.utime(a.net_file, ns=(st.st_atime_ns, st.st_mtime_ns + 1_000_000))  # another version of the file
    network.resolve_network("grid:3x3", workdir=tmp_path)
    assert len(checks) == 2 and len(parts) == 2


def test_lane_tables_are_read_once_per_network(monkeypatch):
    spec = network.resolve_network("grid:3x3")
    links = _counting(monkeypatch, routing.SumoWorld, "lane_links")
    multilane = _counting(monkeypatch, routing, "_has_multilane_edges")
    im._TABLES.clear()
    routing._MULTILANE.clear()
    tables = []
    for _ in range(2):
        w = routing.SumoWorld(spec)
        try:
            w.add_controlled(4)
            m = im.IntersectionManager(w)
            tables.append((m.length, m.edge_of, m.internal, m.chain, m.pred))
            if len(tables) == 1:
                fresh = im._lane_tables(type("Plain", (), {n: getattr(w, n) for n in (
                    "lane_ids", "lane_length", "lane_edge", "lane_links", "lane_shapes")})())
        finally:
            w.close(keep_loaded=True)
    routing.SumoWorld.close_any()
    assert tables[0] == tables[1] == fresh[:5]
    n_lanes = len(tables[0][0])
    assert len(links) == 2 * n_lanes  # the first manager and the provider without a static_key; not the second
    assert len(multilane) == 1
