"""IntersectionManager: rules on a hand-made crossing, and throughput on the CPM Lab map (real libsumo)."""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

libsumo = pytest.importorskip("libsumo")

from cpm_traffic.sim.collisions import find_overlaps  # noqa: E402
from cpm_traffic.traffic.conflict_map import ConflictMap  # noqa: E402
from cpm_traffic.traffic.intersection_manager import IntersectionManager  # noqa: E402
from cpm_traffic.network import NetworkSpec, resolve_network  # noqa: E402
from cpm_traffic.traffic.world import SumoWorld  # noqa: E402


@pytest.fixture(scope="module")
def cross_net(tmp_path_factory) -> NetworkSpec:
    """Two single-lane roads crossing at C: W->C->E and S->C->N, 2 m arms, lab-scale lanes."""
    d = tmp_path_factory.mktemp("cross")
    return _plain_net(d, "cross",
                      '<nodes><node id="W" x="-3" y="0"/><node id="E" x="3" y="0"/><node id="S" x="0" y="-3"/>'
                      '<node id="N" x="0" y="3"/><node id="C" x="0" y="0" type="priority"/></nodes>',
                      '<edges><edge id="WC" from="W" to="C" numLanes="1" speed="1" width="0.15" priority="2"/>'
                      '<edge id="CE" from="C" to="E" numLanes="1" speed="1" width="0.15" priority="2"/>'
                      '<edge id="SC" from="S" to="C" numLanes="1" speed="1" width="0.15" priority="1"/>'
                      '<edge id="CN" from="C" to="N" numLanes="1" speed="1" width="0.15" priority="1"/></edges>',
                      "--junctions.corner-detail", "0")


def _plain_net(d, name: str, nodes: str, edges: str, *extra: str) -> NetworkSpec:
    """A lab-scale SUMO net (0.15 m lanes, 0.2 m junction radius) from plain node and edge XML."""
    (d / "n.nod.xml").write_text(nodes)
    (d / "n.edg.xml").write_text(edges)
    net = d / f"{name}.net.xml"
    subprocess.run(["netconvert", "-n", d / "n.nod.xml", "-e", d / "n.edg.xml", "-o", net, "--no-turnarounds", "true",
                    "--default.lanewidth", "0.15", "--default.junctions.radius", "0.2", *extra, "--no-warnings", "true"],
                   check=True, capture_output=True)
    return NetworkSpec(net, (), 1.0, name)


def _internal(lane: str) -> bool:
    return lane.startswith(":")


def run_cross(net, routes, seconds, hold_first=False, **kw):
    """Drive cars on explicit routes with the manager; returns per-step (lane, pos) of every car and the manager."""
    w = SumoWorld(net)
    try:
        ids = w.add_controlled(len(routes), routes=routes)
        m = IntersectionManager(w, **kw)
        w.hold(ids, False)
        if hold_first:
            w.hold(ids[:1])
        m.step()
        log, collisions = [], 0
        for _ in range(int(seconds / w.step_s)):
            w.step()
            m.step()
            collisions += len(w.collisions())
            present = set(libsumo.vehicle.getIDList())
            log.append({v: (libsumo.vehicle.getLaneID(v), round(libsumo.vehicle.getLanePosition(v), 6),
                            *libsumo.vehicle.getPosition(v), libsumo.vehicle.getAngle(v))
                        for v in ids if v in present})
        return ids, log, collisions, m
    finally:
        w.close()


def test_conflict_map_sees_the_crossing_not_the_successor(cross_net):
    w = SumoWorld(cross_net)
    try:
        m = IntersectionManager(w)
        straight = {libsumo.lane.getLinks(f"{e}_0")[0][4]: e for e in ("WC", "SC")}
        a, b = next(v for v, e in straight.items() if e == "WC"), next(v for v, e in straight.items() if e == "SC")
        la, lb = m.length[a], m.length[b]
        assert m.map.conflict(a, 0, la, b, 0, lb)  # the two straights cross
        assert m.map.conflict(b, 0, lb, a, 0, la)
        # each lane is not in conflict with the lanes before and after it (car following keeps those apart)
        assert not m.map.conflict("WC_0", 0, m.length["WC_0"], a, 0, la)
        assert not m.map.conflict(a, 0, la, "CE_0", 0, m.length["CE_0"])
        # the crossing point is in the middle: the first few cm of one lane do not meet the other's last cm
        assert not m.map.conflict(a, 0, 0.02, b, lb - 0.02, lb)
    finally:
        w.close()


def test_conflict_map_unit_geometry():
    # two 1 m lanes crossing at their middles, and a successor of the first
    shapes = {"a": np.array([[0, 0.0], [1, 0]]), "b": np.array([[0.5, -0.5], [0.5, 0.5]]),
              "c": np.array([[1, 0.0], [2, 0]])}
    cm = ConflictMap(shapes, {"a": 1, "b": 1, "c": 1}, {"a": ["c"]}, conflict_distance=0.1, heading_reach=0.0)
    assert cm.conflict("a", 0.4, 0.6, "b", 0.4, 0.6)
    assert not cm.conflict("a", 0.0, 0.3, "b", 0.0, 1.0)  # the first 30 cm of a are 20 cm from b
    assert not cm.conflict("a", 0, 1, "c", 0, 1)  # successor: touching, but one after the other
    assert cm.partners["a"] == ["b"]
    # crossing at right angles, a car's corner reaches half its length (default 0.11 m) further
    cm = ConflictMap(shapes, {"a": 1, "b": 1, "c": 1}, {"a": ["c"]}, conflict_distance=0.1)
    assert cm.conflict("a", 0.0, 0.3, "b", 0.0, 1.0)  # 20 cm < 0.1 + 0.11
    assert not cm.conflict("a", 0.0, 0.28, "b", 0.0, 1.0)  # 22 cm


def test_conflicts_between_side_by_side_lanes_grow_with_their_heading_difference():
    # lanes 0.13 m apart: parallel, no conflict at 0.125 m; turned 0.36 rad (a merge on the lab
    # map, where two cars' corners met), a conflict
    straight = {"a": np.array([[0, 0.0], [1, 0]]), "b": np.array([[0, 0.13], [1, 0.13]])}
    ang = 0.36
    turned = {"a": straight["a"], "b": np.array([[0.5, 0.13], [0.5 + 0.3 * np.cos(ang), 0.13 + 0.3 * np.sin(ang)]])}
    assert not ConflictMap(straight, {"a": 1, "b": 1}, {}, conflict_distance=0.125).conflict("a", 0, 1, "b", 0, 1)
    cm = ConflictMap(turned, {"a": 1, "b": 0.3}, {}, conflict_distance=0.125)
    assert cm.conflict("a", 0.3, 0.7, "b", 0.0, 0.1)  # 0.13 < 0.125 + 0.11 sin(0.36)
    assert not cm.conflict("a", 0.3, 0.7, "b", 0.2, 0.3)  # further up b, it has turned away
    # the same closest approach, counted without the heading: none
    assert not ConflictMap(turned, {"a": 1, "b": 0.3}, {}, conflict_distance=0.125, heading_reach=0.0).conflict(
        "a", 0.3, 0.7, "b", 0.0, 0.1)


def test_crossing_cars_take_turns_at_the_crossing(cross_net):
    routes = [["WC", "CE"], ["SC", "CN"]]
    ids, log, collisions, m = run_cross(cross_net, routes, 12.0)
    assert collisions == 0
    for step in log:  # the car boxes (SUMO positions are front bumpers) never come within 2 cm
        if len(step) == 2:
            (_, _, x0, y0, a0), (_, _, x1, y1, a1) = step["cpm_0"], step["cpm_1"]
            yaw = np.deg2rad(90.0 - np.array([a0, a1]))
            x = np.array([x0, x1]) - 0.11 * np.cos(yaw)
            y = np.array([y0, y1]) - 0.11 * np.sin(yaw)
            assert len(find_overlaps(x, y, yaw, margin=0.02)[0]) == 0
    inside = [sorted(v for v, st in step.items() if _internal(st[0])) for step in log]
    order = [v for s in inside for v in s]
    assert {"cpm_0", "cpm_1"} <= set(order)  # both got through, one after the other (first come, first served)
    second = "cpm_1" if order[0] == "cpm_0" else "cpm_0"
    assert m.stats["stops_set"] >= 1 and second in order
    assert m.stats["denials"] > 0 and m.stats["stops_set"] >= 1


def test_a_car_only_enters_when_it_can_leave(cross_net):
    # cpm_0 stands at the start of CE, just after the junction (held by someone else, as the runner does);
    # cpm_1 wants to go W -> E too: it could not leave the junction, so it must wait short of it.
    routes = [["CE"], ["WC", "CE"]]
    ids, log, collisions, m = run_cross(cross_net, routes, 20.0, hold_first=True, reroute_after=None)
    assert collisions == 0
    lanes1 = [step["cpm_1"][0] for step in log if "cpm_1" in step]
    assert lanes1 and all(l == "WC_0" for l in lanes1)
    import sumolib

    end = sumolib.net.readNet(str(cross_net.net_file)).getLane("WC_0").getLength()
    assert log[-1]["cpm_1"][1] > end - 0.05  # it waits at the very end of its edge ...
    assert log[-1]["cpm_1"][:2] == log[-20]["cpm_1"][:2]  # ... standing


def test_a_car_kept_waiting_takes_another_free_connection(cross_net):
    routes = [["CE"], ["WC", "CE"]]  # as above, but with detours: after 2 s cpm_1 goes W -> N instead
    ids, log, collisions, m = run_cross(cross_net, routes, 20.0, hold_first=True, reroute_after=2.0)
    assert collisions == 0 and m.stats["detours"] == 1
    assert any(st["cpm_1"][0] == "CN_0" for st in log if "cpm_1" in st) or "cpm_1" not in log[-1]


def test_manager_is_deterministic(cross_net):
    routes = [["WC", "CE"], ["SC", "CN"]]
    a = run_cross(cross_net, routes, 8.0)[1]
    b = run_cross(cross_net, routes, 8.0)[1]
    assert a == b


def test_lab_map_20_cars_10_minutes_keep_driving_without_collisions():
    """The default scenario: 20 cars, random routes, 10 simulated minutes, each >= 100 m, no SUMO collision."""
    w = SumoWorld(resolve_network("cpm_lab"), seed=0)
    try:
        ids = w.add_controlled(20)
        m = IntersectionManager(w)
        w.hold(ids, False)
        m.step()
        collisions = teleports = 0
        for k in range(6000):
            w.step()
            m.step()
            collisions += len(w.collisions())
            teleports += libsumo.simulation.getStartingTeleportNumber()
            if k % 10 == 0:
                w.extend_routes(ids)
        d = np.array([libsumo.vehicle.getDistance(v) for v in ids])
    finally:
        w.close()
    assert collisions == 0
    assert teleports == 0
    assert d.min() >= 100.0, f"min distance {d.min():.1f} m (mean {d.mean():.1f} m)"


def test_a_car_past_its_authority_end_asks_from_there(cross_net):
    # cpm_1 waits at the end of WC (cpm_0 stands on CE, where it must leave the junction), then
    # is found inside the junction, its rear already off WC (it ran past its stop: a stop SUMO
    # could not brake for, or a twin put back there). Its bookkeeping must keep WC as where its
    # authority ends, so it keeps asking and drives on once CE is free (it used to stand until
    # rebooked after rebook_after).
    w = SumoWorld(cross_net)
    try:
        ids = w.add_controlled(2, routes=[["CE"], ["WC", "CE"]])
        m = IntersectionManager(w, reroute_after=None)
        w.hold(ids, False)
        w.hold(ids[:1])
        m.step()
        for _ in range(100):
            w.step()
            m.step()
        assert libsumo.vehicle.getLaneID("cpm_1") == "WC_0" and libsumo.vehicle.getSpeed("cpm_1") < 1e-3
        inside = m.chain[("WC_0", "CE")][0]
        libsumo.vehicle.moveTo("cpm_1", inside, m.length[inside] - 0.12)
        w.hold(ids[:1], False)
        lanes = []
        for _ in range(100):  # 10 s, well before rebook_after
            w.step()
            m.step()
            lanes.append(libsumo.vehicle.getLaneID("cpm_1") if "cpm_1" in w.present else "")
        assert m.stats.get("overruns") == 1 and "rebooked" not in m.stats
        assert "CE_0" in lanes or lanes[-1] == ""
    finally:
        w.close()


def test_cars_that_decide_every_period_still_stop_at_their_authority_end():
    """The runner's SUMO vehicles change acceleration only every trajectory period (0.2 s): a car
    must ask early enough to brake for a stop set then (else SUMO drops the stop and the car runs
    into the junction; on this seed one did after 91 s)."""
    w = SumoWorld(resolve_network("cpm_lab"), step_s=0.1, action_step_s=0.2, seed=0)
    try:
        ids = w.add_controlled(20)
        w.align_actions(ids, 0.2)
        m = IntersectionManager(w)
        w.hold(ids, False)
        m.step()
        collisions = 0
        for k in range(1200):
            w.step()
            m.step()
            collisions += len(w.collisions())
            if k % 10 == 0:
                w.extend_routes(ids)
    finally:
        w.close()
    assert collisions == 0
    assert m.stats.get("overruns", 0) == 0


@pytest.fixture(scope="module")
def ring_net(tmp_path_factory) -> NetworkSpec:
    """A one-way square ring of four short single-lane edges P0 -> P1 -> P2 -> P3 -> P0 (0.6 m sides)."""
    d = tmp_path_factory.mktemp("ring")
    return _plain_net(d, "ring",
                      '<nodes><node id="N0" x="0" y="0" type="priority"/><node id="N1" x="0.6" y="0" type="priority"/>'
                      '<node id="N2" x="0.6" y="0.6" type="priority"/><node id="N3" x="0" y="0.6" type="priority"/></nodes>',
                      "<edges>" + "".join(f'<edge id="P{k}" from="N{k}" to="N{(k + 1) % 4}" numLanes="1" speed="1" '
                                          'width="0.15"/>' for k in range(4)) + "</edges>")


def _ring(net, seconds, **kw):
    w = SumoWorld(net)
    try:
        ids = w.add_controlled(2, routes=[["P0", "P1", "P2", "P3"], ["P2", "P3", "P0", "P1"]])
        # nobody may stand on P1 or P3: a car on P0 asks for P0 -> P2 at once, one on P2 for P2 -> P0
        m = IntersectionManager(w, stop_ok=lambda incoming, port: port not in ("P1_0", "P3_0"), reroute_after=None,
                                chain_patience=1e9, **kw)
        w.hold(ids, False)
        m.step()
        edges, collisions = {v: set() for v in ids}, 0
        for _ in range(int(seconds / w.step_s)):
            w.step()
            m.step()
            collisions += len(w.collisions())
            for v in ids:
                if v in w.present:
                    edges[v].add(libsumo.vehicle.getRoadID(v))
        return edges, collisions, m
    finally:
        w.close()


def test_a_ring_of_waiting_requests_is_broken(ring_net):
    # each car's chained request ends where the other one stands: a wait-for cycle that first
    # come, first served never serves (here nothing else ends it: no detours, no chain patience)
    edges, collisions, m = _ring(ring_net, 20.0, cycle_every=0)
    assert edges == {"cpm_0": {"P0"}, "cpm_1": {"P2"}} and collisions == 0
    # found every second: the younger request asks for its next connection alone, and both drive on
    edges, collisions, m = _ring(ring_net, 20.0)
    assert collisions == 0 and m.stats["cycles"] >= 1 and m.stats["unchained"] >= 1
    assert {"P2", "P3"} <= edges["cpm_0"] and {"P3", "P0"} <= edges["cpm_1"]
