"""FastestRoutes (the all-pairs route table) against SUMO's own findRoute, which it stands in for."""

from __future__ import annotations

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

libsumo = pytest.importorskip("libsumo")

from cpm_traffic.network import resolve_network  # noqa: E402
from cpm_traffic.planning.agent import PlannerConfig  # noqa: E402
from cpm_traffic.planning.lane_following import LaneFollowingAgent  # noqa: E402
from cpm_traffic.traffic.world import BACKGROUND_TYPE, CONTROLLED_TYPE, SumoWorld, VehicleType  # noqa: E402
from tests.support.routes import route_cost, sumo_route  # noqa: E402


@pytest.fixture(scope="module", params=["cpm_lab", "grid:6x6"])
def world(request):
    """A world as the runner has it: cars in, the agent's lane speed limits set, a slower background type."""
    w = SumoWorld(resolve_network(request.param), seed=0, background_type=VehicleType(max_speed=0.3))
    try:
        w.add_controlled(4)
        LaneFollowingAgent().setup(w, PlannerConfig())
        w.prepare_routes((CONTROLLED_TYPE, BACKGROUND_TYPE))
        yield w
    finally:
        w.close()


@settings(max_examples=400, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(data=st.data())
def test_table_routes_are_sumo_fastest_routes(world, data):
    """The table's route is as fast as SUMO's findRoute's, and the same route unless two are
    equally fast (SUMO's Dijkstra and scipy's break ties their own ways: the lab map has no ties for
    the cars' type, a grid at one speed has many)."""
    edges = world.edges
    a, b = data.draw(st.sampled_from(edges)), data.draw(st.sampled_from(edges))
    vtype = data.draw(st.sampled_from([CONTROLLED_TYPE, BACKGROUND_TYPE]))
    got, want = world._fastest[vtype].route(a, b), sumo_route(a, b, vtype)
    assert got is not None and got[0] == a and got[-1] == b
    assert all(f in {libsumo.lane.getEdgeID(l[0]) for l in libsumo.lane.getLinks(f"{e}_0")} for e, f in zip(got, got[1:]))
    assert route_cost(got, vtype) == pytest.approx(libsumo.simulation.findRoute(a, b, vType=vtype).travelTime, rel=1e-9)
    if world.net.net_file.name.startswith("cpm_lab") and vtype == CONTROLLED_TYPE:
        assert got == want
    assert world.fastest_route(a, b, vtype) == got


def test_edges_outside_the_table_asksumo_route(world):
    inner = [e for e in libsumo.edge.getIDList() if e.startswith(":")][0]  # (a junction's internal edge)
    assert world._fastest[CONTROLLED_TYPE].route(inner, world.edges[0]) is None
    assert world.fastest_route(inner, world.edges[0]) == sumo_route(inner, world.edges[0], CONTROLLED_TYPE)
