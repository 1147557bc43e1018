"""Network stage: CommonRoad conversion, lab grids, resolve_network (real SUMO tools, no mocks)."""

from __future__ import annotations

import itertools
import json
import random
import subprocess
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
import sumolib
from shapely.geometry import LineString, Point
from shapely.ops import substring

from cpm_traffic.network import CPM_LAB_NET, LAB_TURN_RADIUS_MAX, NetworkError, NetworkSpec, resolve_network
from cpm_traffic.network import commonroad, geometry as geo
from cpm_traffic.network._tools import tool
from cpm_traffic.network.grid import MAX_CURVATURE, generate_grid

ROOT = Path(__file__).resolve().parents[2]
SRC = ROOT.parent / "shared" / "data" / "cpm_lab_map" / "LabMapCommonRoad.xml"
LANELET_MAP = CPM_LAB_NET.parent / "lanelet_map.json"
needs_src = pytest.mark.skipif(not SRC.exists(), reason=f"{SRC} not available")

# netconvert orders the edges around a junction by angle; at the centre crossing
# the parallel in/out edges tie and the four inner left turns lose their foes
# with the two opposing straights they cross. Pinned so that any change shows.
KNOWN_MISSING_FOES = {(36, 40), (36, 42), (78, 82), (78, 84), (120, 124), (120, 126), (162, 166), (162, 168)}


@contextmanager
def sumo(net: Path, *extra: str):
    import libsumo

    libsumo.start(["sumo", "-n", str(net), "--no-step-log", "true", "--no-warnings", "true", *extra])
    try:
        yield libsumo
    finally:
        libsumo.close()


# ---------------------------------------------------------------- geometry


def test_resample_and_curvature_of_a_circle():
    t = np.linspace(0, np.pi, 40)
    arc = np.c_[0.5 * np.cos(t), 0.5 * np.sin(t)]
    r = geo.resample(arc, step=0.01)
    seg = np.hypot(*np.diff(r, axis=0).T)
    assert np.allclose(seg, seg[0], rtol=1e-2)
    assert geo.max_curvature(arc) == pytest.approx(2.0, rel=0.05)
    assert geo.max_curvature([(0, 0), (1, 0), (2, 0)]) == pytest.approx(0.0, abs=1e-9)


def test_polyline_distance_is_symmetric_and_sees_cut_corners():
    a = [(0, 0), (1, 0), (1, 1)]
    b = [(0, 0), (1, 1)]  # cuts the corner: vertex Hausdorff would say 0
    assert geo.polyline_distance(a, b) == pytest.approx(np.sqrt(0.5), abs=1e-3)
    assert geo.polyline_distance(a, b) == pytest.approx(geo.polyline_distance(b, a))
    assert geo.polyline_distance(a, a) == pytest.approx(0.0, abs=1e-12)


def test_centre_line_averages_bounds_with_different_vertex_counts():
    c = geo.centre_line([(0, 1), (2, 1)], [(0, 0), (1, 0), (2, 0)], n=5)
    assert np.allclose(c[:, 1], 0.5) and c[0, 0] == 0 and c[-1, 0] == 2


# ---------------------------------------------------------------- CPM Lab map


@pytest.fixture(scope="module")
def lanelets():
    if not SRC.exists():
        pytest.skip(f"{SRC} not available")
    return commonroad.read_lanelets(SRC)


@pytest.fixture(scope="module")
def lab_net():
    return sumolib.net.readNet(str(CPM_LAB_NET), withInternal=True)


@pytest.fixture(scope="module")
def lane_map():
    return {int(k): v for k, v in json.loads(LANELET_MAP.read_text()).items()}


def _chains(net):
    """Every connection as the lanes a car passes: from lane, internal lanes, to lane."""
    out = []
    for e in net.getEdges(withInternal=False):
        for ln in e.getLanes():
            for con in ln.getOutgoing():
                seq, via = [ln], con.getViaLaneID()
                while via:
                    il = net.getLane(via)
                    seq.append(il)
                    nxt = [c for c in il.getOutgoing() if c.getViaLaneID()]
                    via = nxt[0].getViaLaneID() if nxt else None
                out.append((con, seq + [con.getToLane()]))
    return out


def _points(seq):
    pts: list = []
    for ln in seq:
        s = [tuple(p) for p in ln.getShape()]
        pts.extend(s[1:] if pts and np.hypot(s[0][0] - pts[-1][0], s[0][1] - pts[-1][1]) < 1e-6 else s)
    return np.array(pts)


def test_every_lanelet_is_a_lane_within_1cm(lanelets, lab_net, lane_map):
    assert sorted(lane_map) == sorted(lanelets)
    chains = _chains(lab_net)
    worst = {}
    for lid, la in lanelets.items():
        lane = lane_map[lid]
        lab_net.getLane(lane)  # exists
        best = np.inf
        for _, seq in chains:
            if lane not in [ln.getID() for ln in seq]:
                continue
            line = LineString(_points(seq))
            a, b = line.project(Point(la.centre[0])), line.project(Point(la.centre[-1]))
            part = np.array(substring(line, a, b).coords)
            best = min(best, geo.polyline_distance(part, la.centre))
        worst[lid] = best
    assert max(worst.values()) < 0.01, sorted(worst.items(), key=lambda kv: -kv[1])[:5]
    # and each mapped lane itself lies on its lanelets (a straight through the centre
    # crossing is one internal lane carrying two consecutive lanelets)
    on_lane: dict[str, list] = {}
    for lid, lane in lane_map.items():
        on_lane.setdefault(lane, []).append(LineString(lanelets[lid].centre))
    for lane, lines in on_lane.items():
        pts = geo.resample(lab_net.getLane(lane).getShape(), step=0.005)
        assert max(min(ln.distance(Point(p)) for ln in lines) for p in pts) < 0.01, lane


def test_lanes_have_lab_width_and_speed(lab_net):
    lanes = [ln for e in lab_net.getEdges() for ln in e.getLanes()]
    assert all(abs(ln.getWidth() - 0.15) < 0.005 for ln in lanes)
    assert all(ln.getSpeed() == pytest.approx(1.0) for ln in lanes)


def test_connections_are_the_successor_relation(lanelets, lab_net, lane_map):
    on_lane: dict[str, list[int]] = {}
    for lid, lane in lane_map.items():
        on_lane.setdefault(lane, []).append(lid)
    for lane, ids in on_lane.items():  # order along the lane
        line = LineString(lab_net.getLane(lane).getShape())
        ids.sort(key=lambda i: line.project(Point(lanelets[i].centre[len(lanelets[i].centre) // 2])))

    def first_lanelets_after(lane_id):
        found, stack, seen = set(), [lane_id], set()
        while stack:
            cur = lab_net.getLane(stack.pop())
            for con in cur.getOutgoing():
                nxt = con.getViaLaneID() or con.getToLane().getID()
                if nxt in seen:
                    continue
                seen.add(nxt)
                if nxt in on_lane:
                    found.add(on_lane[nxt][0])
                else:
                    stack.append(nxt)
        return found

    for lid, la in lanelets.items():
        ids = on_lane[lane_map[lid]]
        k = ids.index(lid)
        sumo_succ = {ids[k + 1]} if k + 1 < len(ids) else first_lanelets_after(lane_map[lid])
        assert sumo_succ == set(la.succ), lid


def test_crossing_and_merging_lanelets_are_junction_foes(lanelets, lab_net, lane_map):
    con_of = {}
    for con, seq in _chains(lab_net):
        for ln in seq[1:-1]:
            con_of[ln.getID()] = con
    checked, missing = 0, set()
    for a, b in itertools.combinations(sorted(lanelets), 2):
        la, lb = lanelets[a], lanelets[b]
        if b in la.succ or a in lb.succ:
            continue
        same_start = np.hypot(*(la.centre[0] - lb.centre[0])) < 1e-3
        same_end = np.hypot(*(la.centre[-1] - lb.centre[-1])) < 1e-3
        crossing = not same_start and not same_end and LineString(la.centre).intersects(LineString(lb.centre))
        if not (crossing or same_end):
            continue
        ca, cb = con_of[lane_map[a]], con_of[lane_map[b]]
        if ca is cb:
            continue
        j = ca.getJunction()
        assert j is cb.getJunction(), (a, b)
        checked += 1
        if not j.areFoes(j.getLinkIndex(ca), j.getLinkIndex(cb)):
            missing.add((a, b))
        assert not (j.forbids(ca, cb) and j.forbids(cb, ca)), f"mutual yield {a} {b}"
    assert checked > 200
    assert missing == KNOWN_MISSING_FOES


def test_lab_net_is_routable_between_random_edges(lab_net):
    edges = [e.getID() for e in lab_net.getEdges(withInternal=False)]
    rng = random.Random(7)
    with sumo(CPM_LAB_NET) as t:
        for _ in range(300):
            a, b = rng.sample(edges, 2)
            assert t.simulation.findRoute(a, b).edges, (a, b)


def test_lab_net_traffic_runs_without_collisions_or_teleports():
    rng = random.Random(3)
    with sumo(CPM_LAB_NET, "--collision.check-junctions", "true", "--collision.action", "warn",
              "--time-to-teleport", "60", "--step-length", "0.05") as t:
        t.vehicletype.copy("DEFAULT_VEHTYPE", "cpm")
        for k, v in dict(setLength=0.22, setWidth=0.108, setMinGap=0.05, setAccel=0.8, setDecel=1.5,
                         setMaxSpeed=1.0, setEmergencyDecel=3.0).items():
            getattr(t.vehicletype, k)("cpm", v)
        edges = [e for e in t.edge.getIDList() if not e.startswith(":")]
        for i in range(20):
            a, b = rng.sample(edges, 2)
            t.route.add(f"r{i}", t.simulation.findRoute(a, b).edges)
            t.vehicle.add(f"v{i}", f"r{i}", typeID="cpm", depart=str(i * 1.0))
        collisions = teleports = arrived = 0
        for _ in range(int(60 / 0.05)):
            t.simulationStep()
            collisions += t.simulation.getCollidingVehiclesNumber()
            teleports += t.simulation.getStartingTeleportNumber()
            arrived += t.simulation.getArrivedNumber()
    assert teleports == 0
    assert collisions == 0
    assert arrived >= 10  # traffic flows: most cars reach their destination within the minute


@needs_src
def test_regenerated_net_matches_committed(tmp_path):
    commonroad.convert(SRC, tmp_path)
    new = sumolib.net.readNet(str(tmp_path / "cpm_lab.net.xml"), withInternal=True)
    old = sumolib.net.readNet(str(CPM_LAB_NET), withInternal=True)
    lanes = lambda n: {ln.getID(): np.array(ln.getShape()) for e in n.getEdges() for ln in e.getLanes()}  # noqa: E731
    a, b = lanes(new), lanes(old)
    assert a.keys() == b.keys()
    for k in a:
        assert a[k].shape == b[k].shape and np.abs(a[k] - b[k]).max() < 1e-3, k
    assert json.loads((tmp_path / "lanelet_map.json").read_text()) == json.loads(LANELET_MAP.read_text())


# ---------------------------------------------------------------- grid


@pytest.fixture(scope="module")
def grid_net(tmp_path_factory):
    return generate_grid(tmp_path_factory.mktemp("grid") / "g.net.xml", 3, 4)


def test_grid_turns_are_drivable_by_the_cars(grid_net):
    net = sumolib.net.readNet(str(grid_net), withInternal=True)
    internal = [ln for e in net.getEdges() if e.getFunction() == "internal" for ln in e.getLanes()]
    assert len(internal) > 50
    worst = max(geo.max_curvature(ln.getShape()) for e in net.getEdges() for ln in e.getLanes())
    assert worst < MAX_CURVATURE
    turns = [ln for ln in internal if geo.max_curvature(ln.getShape()) > 1.0]
    assert turns, "expected curved turns"
    for e in net.getEdges():
        for ln in e.getLanes():
            assert 0.5 <= ln.getSpeed() <= 1.4 and ln.getWidth() == pytest.approx(0.15)


def test_grid_two_lanes_also_below_curvature_bound(tmp_path):
    net = sumolib.net.readNet(str(generate_grid(tmp_path / "g2.net.xml", 2, 2, lanes=2, block=2.5)), withInternal=True)
    assert max(geo.max_curvature(ln.getShape()) for e in net.getEdges() for ln in e.getLanes()) < MAX_CURVATURE
    assert max(len(e.getLanes()) for e in net.getEdges(withInternal=False)) == 2


def test_grid_is_deterministic_and_routable(tmp_path, grid_net):
    again = generate_grid(tmp_path / "g.net.xml", 3, 4)
    assert again.read_bytes() == grid_net.read_bytes()
    net = sumolib.net.readNet(str(grid_net))
    edges = [e.getID() for e in net.getEdges()]
    rng = random.Random(1)
    with sumo(grid_net) as t:
        for _ in range(100):
            a, b = rng.sample(edges, 2)
            assert t.simulation.findRoute(a, b).edges


def test_grid_rejects_blocks_too_small_for_the_turns(tmp_path):
    with pytest.raises(ValueError, match="too short"):
        generate_grid(tmp_path / "g.net.xml", 2, 2, block=0.8)
    with pytest.raises(ValueError, match="2x2"):
        generate_grid(tmp_path / "g.net.xml", 1, 5)


# ---------------------------------------------------------------- resolve_network


def test_resolve_cpm_lab_and_grid(tmp_path):
    lab = resolve_network("cpm_lab")
    assert isinstance(lab, NetworkSpec) and lab.net_file == CPM_LAB_NET.resolve() and lab.name == "cpm_lab"
    g = resolve_network("grid:2x3", workdir=tmp_path)
    assert g.net_file.parent == tmp_path.resolve() and g.name == "grid_2x3"
    mtime = g.net_file.stat().st_mtime_ns
    assert resolve_network("grid:2x3", workdir=tmp_path).net_file.stat().st_mtime_ns == mtime  # cached


@pytest.mark.parametrize("kind", ["spider", "rand"])
def test_netgenerate_nets_scale_to_lab_size(tmp_path, kind):
    src = tmp_path / f"{kind}.net.xml"
    args = ["--spider", "--spider.arm-number", "5", "--spider.circle-number", "3"] if kind == "spider" else \
        ["--rand", "--rand.iterations", "40"]
    subprocess.run([tool("netgenerate"), *args, "--seed", "5", "--default.speed", "13.9", "-o", str(src)],
                   check=True, capture_output=True)
    spec = resolve_network(str(src), scale=1 / 18, workdir=tmp_path / "wd")
    assert spec.scale == pytest.approx(1 / 18) and spec.net_file != src
    full, lab = sumolib.net.readNet(str(src)), sumolib.net.readNet(str(spec.net_file))
    assert {e.getID() for e in full.getEdges()} == {e.getID() for e in lab.getEdges()}
    (x0, y0), (x1, y1) = full.getBBoxXY()
    (u0, v0), (u1, v1) = lab.getBBoxXY()
    assert (u1 - u0) == pytest.approx((x1 - x0) / 18, rel=0.02)
    e = next(iter(full.getEdges()))
    f = lab.getEdge(e.getID())
    assert f.getSpeed() == pytest.approx(e.getSpeed() / 18, rel=1e-3)
    # junctions get the lab's turning radius, up to LAB_TURN_RADIUS_MAX on long roads, instead of
    # 4 m / 18, so an edge loses up to 2 x (LAB_TURN_RADIUS_MAX - 0.22) m at its ends
    lost = 2 * (LAB_TURN_RADIUS_MAX - 0.22) + 0.01
    assert e.getLength() / 18 - lost <= f.getLength() <= e.getLength() / 18 * 1.05 + 0.1
    assert f.getLane(0).getWidth() == pytest.approx(e.getLane(0).getWidth() / 18, rel=1e-3)
    with sumo(spec.net_file) as t:
        assert len([x for x in t.edge.getIDList() if not x.startswith(":")]) == len(full.getEdges())


NETGENERATE = {  # full-size nets as a user brings them: 60 m blocks, or netgenerate's random net
    "grid": ["--grid", "--grid.number", "3", "--grid.length", "60"],
    "rand": ["--rand", "--rand.iterations", "40"],
    "spider": ["--spider", "--spider.arm-number", "5", "--spider.circle-number", "3"],
}


@pytest.mark.parametrize("kind", sorted(NETGENERATE))
def test_netgenerate_net_at_1_18_is_drivable_by_the_fleet(tmp_path, kind, caplog):
    """Bends (two-road nodes), turnarounds and netconvert's Bezier turns are each about 10/m at
    1/18; scaled, every lane and every connection a car can drive stays below 3/m, the lanes
    join without gaps (SUMO's positions would jump), and a short run keeps the invariants."""
    import logging

    from cpm_traffic.sim import scenario as scn
    from cpm_traffic.network import labscale
    from cpm_traffic.sim.runner import run

    src = tmp_path / f"{kind}.net.xml"
    subprocess.run([tool("netgenerate"), *NETGENERATE[kind], "--seed", "5", "--default.speed", "13.9",
                    "-o", str(src)], check=True, capture_output=True)
    with caplog.at_level(logging.WARNING, logger="cpm_traffic.network"):
        spec = resolve_network(str(src), scale=1 / 18, workdir=tmp_path / "wd")
    warned = " ".join(r.getMessage() for r in caplog.records)
    assert "taken from the cars" in warned and f"{src.stem.removesuffix('.net')}" in warned  # the turnarounds, by name
    net = sumolib.net.readNet(str(spec.net_file), withInternal=True)
    cons = [c for e in net.getEdges(withInternal=False) for ln in e.getLanes() for c in ln.getOutgoing()]
    assert cons and not [c for c in cons if c.getDirection() == "t" and c.allows("passenger")]
    assert labscale.tight_connections(spec.net_file, limit=3.0) == []
    lanes = [ln for e in net.getEdges() for ln in e.getLanes() if ln.allows("passenger")]  # closed turns aside
    worst = max(lanes, key=lambda ln: geo.max_curvature(ln.getShape()))
    assert geo.max_curvature(worst.getShape()) < 3.0, worst.getID()
    for ln in lanes:  # SUMO's length is the shape's: a car's speed along its points is SUMO's
        assert LineString(ln.getShape()).length == pytest.approx(ln.getLength(), rel=0.01, abs=0.005), ln.getID()
        for c in ln.getOutgoing():
            if not c.allows("passenger"):
                continue
            nxt = net.getLane(c.getViaLaneID()) if c.getViaLaneID() else c.getToLane()
            assert np.hypot(*np.subtract(nxt.getShape()[0], ln.getShape()[-1])) < 0.01, (ln.getID(), nxt.getID())
    sc = scn.Scenario(network=str(src), scale=1 / 18, vehicles=6, duration=40.0, seed=2)
    live = run(sc, tmp_path / "out", progress=False, workdir=tmp_path / "wd").summary["live"]
    assert live["collisions"] == 0 and live["limit_violations"] == 0 and live["deactivations"] == 0
    assert live["max_curvature"] < 3.0 and live["max_acceleration"] < 5.0
    assert live["tracking_error_mean"] < 0.02 and live["tracking_error_max"] < 0.05
    assert live["distance_per_car_min"] > 5.0  # every car keeps driving (0.77 m/s at most)


def test_sumocfg_gives_net_and_routes(tmp_path):
    net = generate_grid(tmp_path / "g.net.xml", 2, 2)
    edge = sumolib.net.readNet(str(net)).getEdges()[0].getID()
    (tmp_path / "r.rou.xml").write_text(f'<routes><vehicle id="a" depart="0"><route edges="{edge}"/></vehicle></routes>')
    (tmp_path / "s.sumocfg").write_text(
        '<configuration><input><net-file value="g.net.xml"/><route-files value="r.rou.xml"/></input></configuration>')
    spec = resolve_network(str(tmp_path / "s.sumocfg"), workdir=tmp_path / "wd")
    assert spec.source == (tmp_path / "s.sumocfg").resolve() and spec.name == "g"
    assert spec.route_files == ((tmp_path / "r.rou.xml").resolve(),)
    # a user's net is rebuilt for the cars' corners at scale 1 too: same edges
    assert {e.getID() for e in sumolib.net.readNet(str(spec.net_file)).getEdges()} == \
        {e.getID() for e in sumolib.net.readNet(str(net)).getEdges()}


def test_bad_inputs_raise_network_error_naming_the_file(tmp_path):
    missing = tmp_path / "nope.net.xml"
    with pytest.raises(NetworkError, match="nope.net.xml"):
        resolve_network(str(missing))
    junk = tmp_path / "junk.net.xml"
    junk.write_text("this is not xml <")
    with pytest.raises(NetworkError, match=r"junk\.net\.xml.*not valid XML"):
        resolve_network(str(junk))
    other = tmp_path / "other.net.xml"
    other.write_text("<routes/>")
    with pytest.raises(NetworkError, match=r"other\.net\.xml is not a SUMO network"):
        resolve_network(str(other))
    empty = tmp_path / "empty.net.xml"
    empty.write_text('<net version="1.20"><location netOffset="0,0" convBoundary="0,0,0,0"/></net>')
    with pytest.raises(NetworkError, match="no drivable edges"):
        resolve_network(str(empty))
    cfg = tmp_path / "bad.sumocfg"
    cfg.write_text('<configuration><input><net-file value="gone.net.xml"/></input></configuration>')
    with pytest.raises(NetworkError, match="gone.net.xml"):
        resolve_network(str(cfg))
    with pytest.raises(NetworkError, match="grid:ROWSxCOLS"):
        resolve_network("grid:axb")
    assert issubclass(NetworkError, ValueError)


def test_trips_of_at_most_n_edges_stay_that_near():
    """trip_edges: random destinations (first routes and each extension) lie within that many edges
    of the origin, breadth first over the connections; SUMO routes the fastest way there."""
    from collections import deque

    import libsumo

    from cpm_traffic.traffic.world import SumoWorld

    with SumoWorld(resolve_network("grid:8x8"), trip_edges=4) as w:
        nxt = {e: {libsumo.lane.getEdgeID(l[0]) for i in range(libsumo.edge.getLaneNumber(e))
                   for l in libsumo.lane.getLinks(f"{e}_{i}")} for e in w.edges}

        def hops(a, b):  # fewest edges from a to b
            seen, q = {a: 0}, deque([a])
            while q:
                e = q.popleft()
                for n in nxt[e]:
                    if n in nxt and n not in seen:
                        seen[n] = seen[e] + 1
                        q.append(n)
            return seen.get(b)

        far = 0
        for origin in w.edges[::7]:
            r = w.random_route(origin, min_edges=2)
            assert r[0] == origin and 1 <= hops(origin, r[-1]) <= 4
            far = max(far, hops(origin, r[-1]))
        assert far == 4  # (destinations do reach the bound)
        assert all(1 <= hops(w.edges[0], d) <= 4 for d in w._destinations(w.edges[0]))
        # each extension: a destination within 4 edges of the route's last edge
        ids = w.add_controlled(6)
        for v in ids:
            route = libsumo.vehicle.getRoute(v)
            libsumo.vehicle.setRoute(v, route[libsumo.vehicle.getRouteIndex(v):][:2])
        w.step()
        before = {v: libsumo.vehicle.getRoute(v)[-1] for v in ids}
        assert w.extend_routes(ids) == len(ids)
        for v in ids:
            assert 1 <= hops(before[v], libsumo.vehicle.getRoute(v)[-1]) <= 4
    with SumoWorld(resolve_network("grid:8x8")) as w:  # unset: anywhere
        assert w._destinations(w.edges[0]) is w.edges
