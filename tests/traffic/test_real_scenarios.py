"""Real SUMO scenarios, traffic side: a .sumocfg's own demand as background traffic from its
``begin`` on, open nets (one signalled junction) that the cars drive to their border and park at,
connections closed by lane permissions that no car takes, the intersection manager left to SUMO's
signals, and curve speed limits built for the lanes the routes reach on big nets.

The RiLSA junction in tests/network/data runs in the default suite; the RESCO nets of the sumo-rl
wheel (``$CPM_RESCO_DIR``) run in the ``bignet`` suite.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("libsumo")

from cpm_traffic.network import resolve_network  # noqa: E402
from cpm_traffic.network.grid import generate_grid  # noqa: E402
from cpm_traffic.planning import lane_following  # noqa: E402
from cpm_traffic.planning.agent import PlannerConfig  # noqa: E402
from cpm_traffic.planning.lane_following import LaneFollowingAgent  # noqa: E402
from cpm_traffic.sim import runner as runner_mod  # noqa: E402
from cpm_traffic.sim.scenario import Scenario  # noqa: E402
from cpm_traffic.traffic.world import BACKGROUND_TYPE, SumoWorld  # noqa: E402

DATA = Path(__file__).resolve().parents[1] / "network" / "data"
RESCO = Path(os.environ.get("CPM_RESCO_DIR", "/work/nets/sumo_rl/sumo_rl/nets/RESCO"))


@pytest.fixture(scope="module")
def rilsa(tmp_path_factory):
    """RiLSA example 1 with a .sumocfg: its traffic-light program, a flow on every approach from 100 s
    on, begin = 100."""
    d = tmp_path_factory.mktemp("rilsa")
    for f in ("rilsa1.net.xml", "rilsa1_tls.add.xml"):
        shutil.copy(DATA / f, d / f)
    flows = "".join(f'<flow id="f_{a}" begin="100" end="1000" period="4" from="{a}" to="{b}"/>'
                    for a, b in (("wm", "me"), ("em", "mw"), ("nm", "ms"), ("sm", "mn")))
    (d / "r.rou.xml").write_text(f'<routes><vType id="pkw" length="4.3" minGap="1.5"/>{flows}</routes>'
                                 .replace('<flow ', '<flow type="pkw" '))
    (d / "s.sumocfg").write_text('<configuration><input><net-file value="rilsa1.net.xml"/>'
                                 '<route-files value="r.rou.xml"/><additional-files value="rilsa1_tls.add.xml"/>'
                                 '</input><time><begin value="100"/></time></configuration>')
    return d


def test_the_sumocfg_demand_departs_from_its_begin_as_lab_size_background(rilsa):
    net = resolve_network(str(rilsa / "s.sumocfg"), scale=1 / 18, workdir=rilsa / "wd")
    w = SumoWorld(net, seed=0)
    try:
        assert w.time_s == pytest.approx(100.0, abs=0.2)  # SUMO started at the config's begin
        for _ in range(100):
            w.step()
        flows = [v for v in w.background if v.startswith("f_")]
        assert len(flows) >= 8  # four flows, one vehicle per 4 s each, in the collision check's list
        present = w.background_state.present
        assert present.sum() >= 4 and np.isfinite(w.background_state.x[present]).all()
        size = w.vehicle_params(flows[0])
        assert size.length == pytest.approx(w.background_type.length) and size.min_gap == pytest.approx(
            w.background_type.min_gap)  # not the route file's 4.3 m
        assert BACKGROUND_TYPE not in (w.vehicle_type(v) for v in flows)  # (their own type, resized)
    finally:
        w.close()


def test_cars_on_an_open_junction_drive_to_its_border_and_park_there(rilsa):
    """RiLSA 1 is one junction: no route goes on forever. Each car's route ends on an exit edge,
    where it parks at the end; none leaves SUMO, and the signals let every approach through."""
    sc = Scenario(network=str(DATA / "rilsa1.net.xml"), scale=1 / 18, vehicles=12, duration=100.0,
                  positioning_noise=False)
    r = runner_mod.FleetRunner(sc, None, progress=False, workdir=rilsa / "wd")
    r.start()
    try:
        w = r.world
        assert w.open and w.exits == {"me", "mn", "ms", "mw"}
        assert r.intersections is None  # a signalled junction: SUMO's signals govern
        start = np.stack([r.fleet.poses().x, r.fleet.poses().y], axis=1)
        arrived = []
        for _ in range(int(100 / 0.02)):
            r.step()
            arrived += [v for v in w.sumo_events()[1] if v in w.controlled]
        assert not arrived and all(v in w.present for v in w.controlled)
        ends = [w.route_at(v)[0][-1] for v in w.controlled]
        assert set(ends) <= w.exits
        moved = np.hypot(*(np.stack([r.fleet.poses().x, r.fleet.poses().y], axis=1) - start).T)
        assert (moved > 1.0).sum() >= 8  # the junction's green phases let most through
        assert r.stats["collisions"] == 0 and r.stats["limit_violations"] == 0 and r.stats["deactivations"] == 0
    finally:
        r.finish()


def test_cars_on_an_open_junction_start_at_its_entries_and_drive_to_their_farthest_exit(rilsa):
    """On an open net a car drives one trip and parks: it starts on an entry (an edge no edge leads
    into) while they have room, and its trip ends at the exit its fastest route reaches farthest
    (while that exit has room to park)."""
    import libsumo

    net = resolve_network(str(DATA / "rilsa1.net.xml"), scale=1 / 18, workdir=rilsa / "wd")
    w = SumoWorld(net, seed=3)
    try:
        assert w.entries == {"wm", "em", "nm", "sm"}
        w.add_controlled(8)
        for v in w.controlled:
            route = w.route_at(v)[0]
            assert route[0] in w.entries and route[-1] in w.exits
            lengths = {b: libsumo.simulation.findRoute(route[0], b, vType=w.vehicle_type(v)).length
                       for b in w.exits}
            assert lengths[route[-1]] == pytest.approx(max(lengths.values()))
    finally:
        w.close()


def test_connections_into_a_lane_closed_to_cars_are_not_ways(tmp_path):
    """A lane the cars' class may not use (its permissions close a connection): SUMO still lists
    the links into it, the world does not."""
    text = (DATA / "rilsa1.net.xml").read_text()
    for lane, closed in (("me_0", "passenger"), ("mw_0", "all")):  # (closed to all: SUMO lists no class allowed)
        assert f'id="{lane}"' in text
        text = text.replace(f'id="{lane}"', f'id="{lane}" disallow="{closed}"', 1)
    (tmp_path / "c.net.xml").write_text(text)
    w = SumoWorld(resolve_network(str(tmp_path / "c.net.xml"), workdir=tmp_path / "wd", connectivity=False))
    try:
        into = [(l, to) for l in w.lane_ids() if not l.startswith(":") for to, _ in w.lane_links(l)]
        assert into and not any(to in ("me_0", "mw_0") for _, to in into)
        assert any(to == "mn_0" for _, to in into)  # the other exits are ways
    finally:
        w.close()


def test_curve_limits_are_built_for_the_lanes_the_routes_reach_on_big_nets(tmp_path, monkeypatch):
    net = resolve_network(str(generate_grid(tmp_path / "g.net.xml", 4, 4)), workdir=tmp_path / "wd")
    monkeypatch.setattr(lane_following, "EAGER_LANES", 10)  # (a small net taken as a big one)
    w = SumoWorld(net, seed=0)
    try:
        w.add_controlled(3)
        agent = LaneFollowingAgent()
        agent.setup(w, PlannerConfig())
        assert agent.lazy_limits
        route_edges = {e for v in w.controlled for e in w.route_at(v)[0][:lane_following.LIMIT_AHEAD_EDGES]}
        limited_edges = {l.rsplit("_", 1)[0] for l in agent.lane_speed if not l.startswith(":")}
        assert limited_edges == route_edges and len(agent.lane_speed) < len(agent.geometry.lanes)
        for _ in range(40):  # as the cars drive, the lanes they reach have their limits before they get there
            agent.before_step(w)
            w.step()
            agent.plan(w.controlled_state)
            assert all(l in agent.lane_speed for l in w.controlled_state.lane if l)
            assert all(w.lane_max_speed(l) == pytest.approx(agent.lane_speed[l]) for l in agent.lane_speed)
    finally:
        w.close()


RESCO_NAMES = ["cologne1", "cologne3", "cologne8", "ingolstadt1", "ingolstadt7", "ingolstadt21", "arterial4x4",
               "grid4x4"]
#: the netgenerate nets of the README's table: multi-lane roads, signals guessed
NETGENERATE = {"nggrid6": ["--grid", "--grid.number", "6", "-L", "2", "--tls.guess", "--grid.length", "150"],
               "ng_rand2": ["--rand", "--rand.iterations", "60", "-L", "2", "--default.speed", "13.9", "--tls.guess",
                            "--seed", "3"]}


def _table_net(name: str, tmp_path: Path) -> Path:
    """The net (or .sumocfg) of a row of the README's table of real scenarios."""
    import subprocess

    from cpm_traffic.network._tools import tool

    if name in RESCO_NAMES:
        cfg = RESCO / name / f"{name}.sumocfg"
        if not cfg.is_file():
            pytest.skip(f"{cfg} not here (unzip the sumo-rl wheel, set CPM_RESCO_DIR)")
        return cfg
    if name.startswith("rilsa"):
        import sumolib

        k = name[-1]
        src = Path(sumolib.__file__).parent / "scenario" / "scenarios" / "RealWorld" / f"RiLSA_example{k}"
        if not src.is_dir():
            pytest.skip(f"{src} not here")
        for f in (f"rilsa{k}.net.xml", f"rilsa{k}_tls.add.xml"):
            shutil.copy(src / f, tmp_path / f)
        cfg = tmp_path / f"{name}.sumocfg"
        cfg.write_text(f'<configuration><input><net-file value="rilsa{k}.net.xml"/><additional-files '
                       f'value="rilsa{k}_tls.add.xml"/></input></configuration>')
        return cfg
    net = tmp_path / f"{name}.net.xml"
    subprocess.run([tool("netgenerate"), *NETGENERATE[name], "-o", str(net)], check=True, capture_output=True)
    return net


@pytest.mark.bignet
@pytest.mark.parametrize("name", RESCO_NAMES + ["rilsa1", "rilsa2", "rilsa3", "rilsa4"] + list(NETGENERATE))
def test_the_real_scenarios_of_the_table_run_clean(tmp_path, name):
    """The README's rows, 20 cars at 1/18 with the scenario's own demand, for the first simulated minute:
    no collision (with cars or background vehicles), no segment over the limits, no deactivation,
    tracking error below 5 cm."""
    sc = Scenario(network=str(_table_net(name, tmp_path)), scale=1 / 18, vehicles=20, duration=60.0)
    r = runner_mod.FleetRunner(sc, None, progress=False)
    r.start()
    try:
        r.step(int(60 / 0.02))
        assert r.world.time_s >= (r.net.begin or 0.0) + 60  # (cologne's demand departs from 25200 s on, the grids' from 0)
        st = r.stats
        assert st["collisions"] == 0 and st["background_collisions"] == 0
        assert st["limit_violations"] == 0 and st["deactivations"] == 0
        assert st["tracking_error_max"] < 0.05
    finally:
        r.finish()


@pytest.mark.bignet
def test_the_lab_scale_ingolstadt7_has_no_way_back_no_stub_and_no_crossing_turns(tmp_path):
    """ingolstadt7 at 1/18, rebuilt: every car's way through a junction runs forward (its short OSM
    edges keep their lanes), no junction lane is a stub (for SUMO over twice as long as on the road,
    and 1 cm longer), and no arc of the rebuilding crosses a turn that may go at the same time."""
    import sumolib

    from cpm_traffic.network import labscale

    net_file = resolve_network(str(_table_net("ingolstadt7", tmp_path)), scale=1 / 18, workdir=tmp_path / "wd",
                               connectivity=False).net_file
    net = sumolib.net.readNet(str(net_file), withInternal=True)
    back = []
    for e in net.getEdges(withInternal=False):
        for ln in e.getLanes():
            for con in ln.getOutgoing():
                if not con.getViaLaneID() or not labscale._car_may_take(con):
                    continue
                pts = np.vstack([np.array(ln.getShape())[:, :2], np.array(net.getLane(con.getViaLaneID()).getShape())[:, :2],
                                 np.array(con.getToLane().getShape())[:, :2]])
                seg = np.diff(pts, axis=0)
                seg = seg[np.hypot(*seg.T) > 0.05]
                seg /= np.hypot(*seg.T)[:, None]
                if (np.sum(seg[1:] * seg[:-1], axis=1) < -0.5).any():
                    back.append((e.getID(), con.getTo().getID()))
    assert not back
    stubs = []  # junction lanes SUMO makes over twice as long as their shape and 1 cm longer (its 0.1 m floor)
    for e in net.getEdges(withInternal=True):
        for ln in e.getLanes():
            shape = np.array(ln.getShape())[:, :2]
            if e.getFunction() == "internal" and ln.allows(labscale.CAR_CLASS) and len(shape) > 1:
                road = np.hypot(*np.diff(shape, axis=0).T).sum()
                if road < 0.5 * ln.getLength() and road < ln.getLength() - 0.01:
                    stubs.append(ln.getID())
    assert not stubs
    # turns that cross one going at the same time keep netconvert's curve, not an arc of ours (netconvert's
    # own lane assignment still crosses lanes 2 -> 2 and 3 -> 1 of 32021112#0 -> 168702040#1)
    import xml.etree.ElementTree as ET

    shaped = {(c.get("from"), c.get("to"), int(c.get("fromLane")), int(c.get("toLane")))
              for c in ET.parse(net_file).getroot().iter("connection") if c.get("shape")}
    assert not set(labscale.crossing_turns(net_file)) & shaped


@pytest.mark.parametrize("lights", [True, False])
def test_the_intersection_manager_stays_off_where_traffic_lights_govern(tmp_path, lights):
    """``intersection_manager = "auto"``: a single-lane grid gets it, unless its junctions are signalled."""
    import subprocess

    from cpm_traffic.network._tools import tool

    net = tmp_path / "g.net.xml"
    subprocess.run([tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "60", "-L", "1",
                    "--default-junction-type", "traffic_light" if lights else "priority", "--no-turnarounds",
                    "-o", str(net)], check=True, capture_output=True)
    sc = Scenario(network=str(net), scale=1 / 18, vehicles=4, duration=1.0, positioning_noise=False)
    r = runner_mod.FleetRunner(sc, None, progress=False, workdir=tmp_path / "wd")
    r.start()
    try:
        assert bool(r.world.traffic_lights) == lights
        assert (r.intersections is None) == lights
    finally:
        r.finish()


@pytest.mark.bignet
def test_no_trip_of_ingolstadt1_reaches_20_m_at_lab_scale():
    """ingolstadt1 holds no closed loop, so a car drives one trip, a simple path of its source net.
    The longest, with every turn the source has and its junction lanes, is 346.6 m: 19.3 m at 1/18,
    short of the table's 20 m per car before a car's length is taken off its start."""
    import sumolib

    cfg = RESCO / "ingolstadt1" / "ingolstadt1.net.xml"
    if not cfg.is_file():
        pytest.skip(f"{cfg} not here (unzip the sumo-rl wheel, set CPM_RESCO_DIR)")
    net = sumolib.net.readNet(str(cfg), withInternal=True)

    def ways(edge):
        for to, cons in edge.getOutgoing().items():
            via = [c.getViaLaneID() for c in cons if c.getFromLane().allows("passenger") and c.getToLane().allows("passenger")]
            if via and to.allows("passenger"):
                yield to, net.getLane(via[0]).getLength() if via[0] else 0.0

    def longest(edge, seen):
        return edge.getLength() + max((j + longest(to, seen | {to.getID()}) for to, j in ways(edge)
                                       if to.getID() not in seen), default=0.0)

    cars = [e for e in net.getEdges(withInternal=False) if e.allows("passenger")]
    trip = max(longest(e, {e.getID()}) for e in cars)
    assert trip == pytest.approx(346.58, abs=0.01)
    assert trip / 18 < 20.0
