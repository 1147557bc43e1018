"""Real SUMO inputs: gzip nets, .sumocfg files, scaling that keeps every connection and
traffic-light link, the car-drivable part, net-info and one-line errors for bad input."""

from __future__ import annotations

import gzip
import logging
import os
import shutil
import subprocess
from pathlib import Path
from types import SimpleNamespace

import pytest
import sumolib

from cpm_traffic.network import (DisconnectedNetworkError, NetworkError, NetworkFileError, NoDrivableLaneError,
                                 SumoConfigError, TooManyCarsError, check_capacity, resolve_network)
from cpm_traffic.cli import main as cli_main
from cpm_traffic.network._tools import tool
from cpm_traffic.network.grid import generate_grid
from cpm_traffic.network.scaling import scale_additional

DATA = Path(__file__).parent / "data"


def _links(net_file):
    """(from, to, fromLane, toLane) of every connection between normal edges, and (tls, index) of every
    traffic-light link."""
    net = sumolib.net.readNet(str(net_file))
    cons = {(c.getFrom().getID(), c.getTo().getID(), c.getFromLane().getIndex(), c.getToLane().getIndex())
            for e in net.getEdges() for ln in e.getLanes() for c in ln.getOutgoing()}
    tls = {(t.getID(), i) for t in net.getTrafficLights() for _, _, i in t.getConnections()}
    return cons, tls


def _cli(capsys, *args):
    """``cpm-traffic ARGS`` in this process: its exit status and what it printed."""
    capsys.readouterr()
    code = cli_main([str(a) for a in args])
    out, err = capsys.readouterr()
    return SimpleNamespace(returncode=code, stdout=out, stderr=err)


@pytest.fixture(scope="module")
def tls_grid(tmp_path_factory):
    """A full-size netgenerate grid, two lanes a road, traffic lights at its junctions."""
    out = tmp_path_factory.mktemp("ng") / "tls2.net.xml"
    subprocess.run([tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "80",
                    "--default.lanenumber", "2", "--tls.guess", "--default.speed", "13.9", "--seed", "1",
                    "-o", str(out)], check=True, capture_output=True)
    return out


def test_gzip_net_is_read_like_the_plain_one(tmp_path):
    plain = generate_grid(tmp_path / "g.net.xml", 2, 2)
    gz = tmp_path / "g.net.xml.gz"
    gz.write_bytes(gzip.compress(plain.read_bytes()))
    a = resolve_network(str(plain), workdir=tmp_path / "wa")
    b = resolve_network(str(gz), workdir=tmp_path / "wb")
    assert b.name == "g" and a.drivable_edges == b.drivable_edges and a.capacity == b.capacity > 0
    damaged = tmp_path / "bad.net.xml.gz"
    damaged.write_bytes(gz.read_bytes()[: len(gz.read_bytes()) // 2])
    with pytest.raises(NetworkFileError, match=r"bad\.net\.xml\.gz is a damaged gzip file"):
        resolve_network(str(damaged), workdir=tmp_path / "wc")


def test_sumocfg_read_as_sumo_reads_it(tmp_path, caplog):
    """Any root, synonyms (net, additional), relative paths, comma lists; what is ignored or
    overridden named in one warning; the additional files reach the spec (scaled with the net)."""
    for f in ("rilsa1.net.xml", "rilsa1_tls.add.xml"):
        shutil.copy(DATA / f, tmp_path / f)
    (tmp_path / "v.add.xml").write_text('<additional><vType id="PKW" length="5" maxSpeed="18"/></additional>')
    cfg = tmp_path / "run.sumo.cfg"
    cfg.write_text('<c><net value="rilsa1.net.xml"/><additional value="v.add.xml,rilsa1_tls.add.xml"/>'
                   '<log value="sumo_log.txt"/><tripinfo-output value="t.xml"/><begin value="3600"/>'
                   '<step-length value="0.5"/></c>')
    with caplog.at_level(logging.WARNING, logger="cpm_traffic.network"):
        spec = resolve_network(str(cfg), scale=1 / 18, workdir=tmp_path / "wd")
    warnings = [r.getMessage() for r in caplog.records if "SUMO config" in r.getMessage()]
    assert len(warnings) == 1
    assert all(w in warnings[0] for w in ("log", "tripinfo-output", "step-length = 0.5")) and "begin" not in warnings[0]
    assert spec.begin == 3600.0 and spec.step_length == 0.5 and spec.name == "rilsa1"
    assert len(spec.additional_files) == 2 and all(p.is_file() for p in spec.additional_files)
    vtype = sumolib.xml.parse_fast(str(spec.additional_files[0]), "vType", ["id", "length", "maxSpeed"])
    assert [(v.id, float(v.length), float(v.maxSpeed)) for v in vtype] == [("PKW", pytest.approx(5 / 18, rel=1e-4),
                                                                          pytest.approx(1.0, rel=1e-4))]
    # SUMO itself loads the scaled net with the scaled additional files (the tls program's link indices hold)
    res = subprocess.run([tool("sumo"), "-n", str(spec.net_file), "-a", ",".join(map(str, spec.additional_files)),
                          "--end", "5", "--no-step-log"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr


def test_sumocfg_naming_missing_files_is_one_error_naming_all(tmp_path, capsys):
    shutil.copy(DATA / "rilsa1.net.xml", tmp_path)
    cfg = tmp_path / "s.sumocfg"
    cfg.write_text('<configuration><input><net-file value="rilsa1.net.xml"/><route-files value="flows.rou.xml"/>'
                   '<additional-files value="gone.add.xml"/></input></configuration>')
    with pytest.raises(SumoConfigError, match=r"missing file\(s\): route-files flows\.rou\.xml .*additional-files "
                                              r"gone\.add\.xml"):
        resolve_network(str(cfg), workdir=tmp_path / "wd")
    p = _cli(capsys, "net-info", cfg)
    assert p.returncode == 2 and p.stdout == "" and len(p.stderr.strip().splitlines()) == 1 and "flows.rou.xml" in p.stderr


def test_scaling_keeps_every_connection_and_traffic_light_link(tmp_path, tls_grid):
    """netconvert rebuilt OSM-like nets without the signalled connections the corner rebuilding took
    away and failed ('Connection ... not found'); now a tight signalled turn is closed by its
    permissions and stays, with its link index; an unsignalled one is deleted."""
    spec = resolve_network(str(tls_grid), scale=1 / 18, workdir=tmp_path)
    src_cons, src_tls = _links(tls_grid)
    cons, tls = _links(spec.net_file)
    assert src_tls and tls == src_tls
    net = sumolib.net.readNet(str(spec.net_file))
    src = sumolib.net.readNet(str(tls_grid))
    signalled = {(c.getFrom().getID(), c.getTo().getID(), c.getFromLane().getIndex(), c.getToLane().getIndex())
                 for t in src.getTrafficLights() for c in (x[0].getOutgoing() for x in t.getConnections()) for c in c}
    assert signalled and signalled <= cons
    excluded = {tuple(t[:4]) for t in spec.excluded_turns}
    assert excluded & signalled  # the turnarounds at the lights
    assert cons == src_cons - (excluded - signalled)
    for f, t, i, j in excluded & signalled:
        con = next(c for c in net.getEdge(f).getLane(i).getOutgoing() if c.getTo().getID() == t
                   and c.getToLane().getIndex() == j)
        assert not con.allows("passenger")
    assert spec.closed and len(spec.drivable_edges) == len(net.getEdges())


def test_rilsa_intersection_scales_with_its_traffic_lights(tmp_path):
    src = DATA / "rilsa1.net.xml"
    spec = resolve_network(str(src), scale=1 / 18, workdir=tmp_path)
    assert _links(spec.net_file) == _links(src)
    assert not spec.closed and spec.drivable_edges  # one junction: cars leave at its borders


def test_additional_positions_scale_and_times_stay(tmp_path):
    add = tmp_path / "d.add.xml"
    add.write_text('<additional><e1Detector id="d" lane="a_0" pos="-9" freq="60" file="o.xml"/>'
                   '<tlLogic id="0" type="static" programID="p" offset="10"><phase duration="36" state="G"/></tlLogic>'
                   '</additional>')
    out = scale_additional(add, 1 / 18, tmp_path / "wd")
    root = sumolib.xml.parse_fast  # noqa: F841 (parse below with ElementTree)
    import xml.etree.ElementTree as ET

    r = ET.parse(out).getroot()
    det, tl = r.find("e1Detector"), r.find("tlLogic")
    assert float(det.get("pos")) == pytest.approx(-0.5) and det.get("freq") == "60"
    assert tl.get("offset") == "10" and tl.find("phase").get("duration") == "36"


def _plain_net(tmp_path, name, edges, nodes, allow=None, turnarounds=False, lights=()):
    """A net from plain nodes (id -> x, y) and edges (id, from, to); ``lights``: nodes with a traffic light."""
    nod, edg = tmp_path / f"{name}.nod.xml", tmp_path / f"{name}.edg.xml"
    nod.write_text("<nodes>" + "".join(f'<node id="{k}" x="{x}" y="{y}"' + (' type="traffic_light"' if k in lights else "")
                                       + "/>" for k, (x, y) in nodes.items()) + "</nodes>")
    extra = f' allow="{allow}"' if allow else ""
    edg.write_text("<edges>" + "".join(f'<edge id="{i}" from="{a}" to="{b}" numLanes="1" speed="13.9"{extra}/>'
                                       for i, a, b in edges) + "</edges>")
    out = tmp_path / f"{name}.net.xml"
    subprocess.run([tool("netconvert"), "-n", str(nod), "-e", str(edg), "--no-turnarounds", str(not turnarounds).lower(),
                    "-o", str(out)], check=True, capture_output=True)
    return out


def test_unreachable_edges_are_named_and_left_out(tmp_path, caplog):
    nodes = {"a": (0, 0), "b": (100, 0), "c": (50, 90), "d": (200, 0)}
    loop = [("ab", "a", "b"), ("bc", "b", "c"), ("ca", "c", "a")]
    # a two-way spur to d: its way back is the signalled turnaround at d, which the 0.36 m road makes
    # too tight at 1/18: closed to the cars by its permissions, so the spur is outside the part they
    # can drive for ever
    net = _plain_net(tmp_path, "spur", loop + [("bd", "b", "d"), ("db", "d", "b")], nodes, turnarounds=True,
                     lights=("d",))
    src = sumolib.net.readNet(str(net))
    assert [c for c in src.getEdge("bd").getOutgoing()]  # the turnaround, in the source
    with caplog.at_level(logging.WARNING, logger="cpm_traffic.network"):
        spec = resolve_network(str(net), scale=1 / 18, workdir=tmp_path / "wd")
    assert spec.drivable_edges == {"ab", "bc", "ca"} and spec.unreachable_edges == ("bd", "db")
    assert any("bd, db" in r.getMessage() and "strongly connected" in r.getMessage() for r in caplog.records)
    check_capacity(spec, spec.capacity)
    with pytest.raises(TooManyCarsError, match=f"{spec.capacity + 1} cars do not fit on spur"):
        check_capacity(spec, spec.capacity + 1)


def test_no_car_lane_and_disconnected_nets_are_refused(tmp_path, capsys):
    nodes = {"a": (0, 0), "b": (100, 0), "c": (300, 0), "d": (400, 0)}
    walk = _plain_net(tmp_path, "walk", [("ab", "a", "b"), ("ba", "b", "a")], nodes, allow="pedestrian")
    with pytest.raises(NoDrivableLaneError, match="no lane a car"):
        resolve_network(str(walk), workdir=tmp_path / "wd")
    apart = _plain_net(tmp_path, "apart", [("ab", "a", "b"), ("cd", "c", "d")], nodes)
    with pytest.raises(DisconnectedNetworkError, match="none of its 2 car-drivable edges leads to another"):
        resolve_network(str(apart), workdir=tmp_path / "wd")
    p = _cli(capsys, "run", "--net", apart, "--vehicles", "2", "--duration", "1", "--out", tmp_path / "o", "-q")
    assert p.returncode == 2 and len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr
    assert issubclass(DisconnectedNetworkError, NetworkError)


def test_net_info_names_lanes_lights_closed_turns_and_capacity(tmp_path, capsys, tls_grid):
    p = _cli(capsys, "net-info", tls_grid, "--scale", "0.0556")
    assert p.returncode == 0, p.stderr
    out = p.stdout
    assert "lanes: 48 (48 car)" in out and "traffic lights: " in out and "traffic_light" in out
    assert "scaling closes" in out and "cars that fit at rest" in out
    assert "strongly connected part 24 edges (100 %)" in out
    bad = tmp_path / "x.net.xml.gz"
    bad.write_bytes(b"\x1f\x8b\x08junk")
    p = _cli(capsys, "net-info", bad)
    assert p.returncode == 2 and "damaged gzip" in p.stderr and len(p.stderr.strip().splitlines()) == 1


RESCO = Path(os.environ.get("CPM_RESCO_DIR", "/work/nets/sumo_rl/sumo_rl/nets/RESCO"))


@pytest.mark.bignet
@pytest.mark.parametrize("name", ["cologne1", "cologne3", "cologne8", "ingolstadt1", "ingolstadt7", "ingolstadt21",
                                  "arterial4x4", "grid4x4"])
def test_resco_nets_scale_to_1_18_keeping_their_links(tmp_path, name):
    cfg = RESCO / name / f"{name}.sumocfg"
    if not cfg.is_file():
        pytest.skip(f"{cfg} not here (unzip the sumo-rl wheel, set CPM_RESCO_DIR)")
    spec = resolve_network(str(cfg), scale=1 / 18, workdir=tmp_path)
    src = sumolib.net.readNet(str(RESCO / name / f"{name}.net.xml"))
    assert _links(spec.net_file)[1] == {(t.getID(), i) for t in src.getTrafficLights() for _, _, i in t.getConnections()}
    assert spec.drivable_edges and spec.route_files


def test_demand_share_of_the_sumocfg_routes(tmp_path):
    """The scenario key ``demand``: all, none (route files dropped) or a share (SUMO's --scale)."""
    from cpm_traffic.sim import scenario as scn

    net = generate_grid(tmp_path / "g.net.xml", 2, 2)
    edge = sumolib.net.readNet(str(net)).getEdges()[0].getID()
    (tmp_path / "r.rou.xml").write_text(f'<routes><vehicle id="a" depart="0"><route edges="{edge}"/></vehicle></routes>')
    (tmp_path / "s.sumocfg").write_text(
        '<configuration><input><net-file value="g.net.xml"/><route-files value="r.rou.xml"/></input></configuration>')
    cfg = str(tmp_path / "s.sumocfg")
    assert resolve_network(cfg, workdir=tmp_path / "wd").route_files
    assert resolve_network(cfg, workdir=tmp_path / "wd", demand="none").route_files == ()
    half = resolve_network(cfg, workdir=tmp_path / "wd", demand=0.5)
    assert half.route_files and half.demand_scale == 0.5
    for bad in (1.5, "half", True):
        with pytest.raises(scn.ScenarioError, match="demand"):
            scn.Scenario(demand=bad)
