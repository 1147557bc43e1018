"""CommonRoad (2018b) lanelet map -> SUMO network, built by netconvert from plain XML.

Why this shape of network: in the CPM Lab map almost every stretch of road is
a pair of parallel lanelets plus two explicit lane-change lanelets that cross
them (an "X"), and consecutive X's touch end to start. Every place where
lanelets cross, merge or diverge must be a SUMO junction (so SUMO's
right-of-way keeps cars apart), so the lanelets are grouped:

* lanelets that overlap (other than predecessor/successor), that start at the
  same point or end at the same point form one group = one SUMO junction; each
  lanelet of a group becomes the internal lane of a connection (consecutive
  lanelets inside one group, e.g. the two halves of a straight through the
  centre crossing, form one connection);
* a lanelet that overlaps nothing and shares no end point is a normal edge;
* where two junction groups touch (a "port": the point where lanelets end and
  others start), a short single-lane "port edge" of ``port_length`` (4 cm)
  straddles the point, so SUMO has an edge between the two junctions. Its
  shape is the mean of the lanelets meeting there (they share their tangent
  at ports, the spread is below 1 mm).

Lane changes are therefore not SUMO lane changes on multi-lane edges but the
map's own lane-change lanelets, chosen by the route (edges are single-lane).

CLI: ``python -m cpm_traffic.network.commonroad SRC OUTDIR [--speed 1.0]``
writes ``OUTDIR/cpm_lab.net.xml`` and ``OUTDIR/lanelet_map.json``.
"""

from __future__ import annotations

import json
import math
import sys
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from shapely.geometry import LineString, Polygon
from shapely.ops import unary_union

from cpm_traffic.argparsing import OneLineParser
from cpm_traffic.network import NetworkError, _tools, geometry as geo

__all__ = ["Lanelet", "read_lanelets", "convert", "main"]

PORT_TOL = 1e-3  # lanelet end points closer than this are the same port
OVERLAP_AREA = 2e-4
MIN_SPACING = 0.105  # just above SUMO's POSITION_EPS (0.1 m), see _sparse  # m^2; lanelets sharing only a border overlap far less
MAX_COORD = 1e9  # m; larger coordinates are no map (and overflow the geometry)
MAX_INTERNAL_VERTICES = 2000  # a longer junction lane gets vertices further apart than MIN_SPACING
MIN_BOUND_LENGTH = 1e-6  # m


@dataclass
class Lanelet:
    """One CommonRoad lanelet with the derived centre line."""

    id: int
    left: np.ndarray
    right: np.ndarray
    pred: list[int]
    succ: list[int]
    adj_left: tuple[int, str] | None = None
    adj_right: tuple[int, str] | None = None
    centre: np.ndarray = field(init=False)
    width: float = field(init=False)

    def __post_init__(self) -> None:
        n = max(len(self.left), len(self.right), 2)
        left, right = geo.resample(self.left, n=n), geo.resample(self.right, n=n)
        self.centre = (left + right) / 2.0
        self.width = float(np.mean(np.hypot(*(left - right).T)))

    @property
    def polygon(self) -> Polygon:
        return Polygon(np.vstack([self.left, self.right[::-1]])).buffer(0)


def read_lanelets(path: str | Path) -> dict[int, Lanelet]:
    """Parse the lanelets of a CommonRoad 2018b XML file.

    Raises :class:`NetworkError` naming the file and the element for anything
    that is no usable lanelet map: XML errors, missing or non-integer ids and
    references, references to lanelets the file does not have or that the other
    lanelet does not return (successor / predecessor), ids used twice,
    bounds with fewer than two points or of length 0, coordinates that are not
    finite numbers (or beyond ``MAX_COORD``).
    """
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise NetworkError(f"CommonRoad file {path} is not valid XML: {exc}") from None
    except OSError as exc:
        raise NetworkError(f"cannot read CommonRoad file {path}: {exc}") from None

    def integer(el, attr: str, where: str) -> int:
        text = el.get(attr)
        try:
            return int(text)
        except (TypeError, ValueError):
            raise NetworkError(f"{where}: {attr}={text!r} is not a lanelet id") from None

    def coordinate(point, axis: str, where: str) -> float:
        text = point.findtext(axis)
        try:
            value = float(text)
        except (TypeError, ValueError):
            raise NetworkError(f"{where}: <{axis}> is {text!r}, not a number") from None
        if not (math.isfinite(value) and abs(value) <= MAX_COORD):
            raise NetworkError(f"{where}: <{axis}> = {text!r} is not a coordinate within +-{MAX_COORD:g} m")
        return value

    def bound(la, tag: str, where: str) -> np.ndarray:
        el = la.find(tag)
        if el is None:
            raise NetworkError(f"{where} has no <{tag}>")
        points = el.findall("point")
        if len(points) < 2:
            raise NetworkError(f"{where}: <{tag}> has {len(points)} <point>(s), at least 2 are needed")
        xy = np.array([[coordinate(p, axis, f"{where} <{tag}> <point> {k}") for axis in ("x", "y")]
                       for k, p in enumerate(points)])
        if geo.arc_length(xy)[-1] < MIN_BOUND_LENGTH:
            raise NetworkError(f"{where}: <{tag}> has length 0")
        return xy

    def adj(el, where: str):
        return None if el is None else (integer(el, "ref", f"{where} <{el.tag}>"), el.get("drivingDir"))

    out: dict[int, Lanelet] = {}
    for la in root.iter("lanelet"):
        i = integer(la, "id", f"{path}: <lanelet>")
        where = f"{path}: lanelet {i}"
        if i in out:
            raise NetworkError(f"{where} is defined twice")
        out[i] = Lanelet(
            id=i,
            left=bound(la, "leftBound", where),
            right=bound(la, "rightBound", where),
            pred=[integer(p, "ref", f"{where} <predecessor>") for p in la.findall("predecessor")],
            succ=[integer(p, "ref", f"{where} <successor>") for p in la.findall("successor")],
            adj_left=adj(la.find("adjacentLeft"), where),
            adj_right=adj(la.find("adjacentRight"), where),
        )
    if not out:
        raise NetworkError(f"CommonRoad file {path} has no <lanelet> elements")
    for i, la in out.items():
        for what, refs in (("predecessor", la.pred), ("successor", la.succ)):
            for r in refs:
                if r not in out:
                    raise NetworkError(f"{path}: lanelet {i}: <{what}> {r} is not a lanelet of the file")
        for s in la.succ:  # the converter follows both directions: they must agree
            if i not in out[s].pred:
                raise NetworkError(f"{path}: lanelet {i}: <successor> {s} does not name {i} as its <predecessor>")
        for q in la.pred:
            if i not in out[q].succ:
                raise NetworkError(f"{path}: lanelet {i}: <predecessor> {q} does not name {i} as its <successor>")
    return out


class _UnionFind:
    def __init__(self, items):
        self.p = {i: i for i in items}

    def find(self, i):
        while self.p[i] != i:
            self.p[i] = self.p[self.p[i]]
            i = self.p[i]
        return i

    def union(self, a, b):
        ra, rb = self.find(a), self.find(b)
        if ra != rb:
            self.p[max(ra, rb)] = min(ra, rb)


def _fmt(points) -> str:
    return " ".join(f"{x:.6f},{y:.6f}" for x, y in points)


def _head(line: np.ndarray, length: float) -> np.ndarray:
    """The first ``length`` metres of a polyline, resampled to 3 points."""
    s = geo.arc_length(line)
    t = np.linspace(0.0, min(length, s[-1]), 3)
    return np.column_stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])])


def _sparse(line: np.ndarray, spacing: float) -> np.ndarray:
    """Resample to vertices at least ``spacing`` apart, ends kept exactly.

    netconvert drops internal-lane vertices closer than POSITION_EPS (0.1 m),
    which at lab scale would cut corners; evenly spaced vertices survive. At
    most ``MAX_INTERNAL_VERTICES`` (a stray coordinate made millions, on which
    netconvert ran for ever).
    """
    s = geo.arc_length(line)
    n = min(MAX_INTERNAL_VERTICES, max(2, int(s[-1] // spacing) + 1))
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, line[:, 0]), np.interp(t, s, line[:, 1])])


def _trim(line: np.ndarray, start: float, end: float) -> np.ndarray:
    """Polyline without its first ``start`` and last ``end`` metres (vertices kept)."""
    s = geo.arc_length(line)
    a, b = start, s[-1] - end
    inner = line[(s > a + 1e-6) & (s < b - 1e-6)]
    pa = np.array([np.interp(a, s, line[:, 0]), np.interp(a, s, line[:, 1])])
    pb = np.array([np.interp(b, s, line[:, 0]), np.interp(b, s, line[:, 1])])
    return np.vstack([pa, inner, pb])


@dataclass
class _Plan:
    """Everything netconvert needs, plus the lanelet -> lane bookkeeping."""

    nodes: dict[str, dict]
    edges: dict[str, dict]
    connections: list[dict]
    lanelet_lane: dict[int, tuple[str, str]]  # lanelet -> (from edge, to edge) or (edge, "")


def plan(lanelets: dict[int, Lanelet], speed: float = 1.0, port_length: float = 0.1,
         source: str | Path = "") -> _Plan:
    """Group lanelets into junctions and lay out nodes, edges and connections.

    Raises :class:`NetworkError` naming the lanelet (and ``source``, the file, if given).
    """
    try:
        return _plan(lanelets, speed, port_length)
    except NetworkError as exc:
        raise NetworkError(f"{source}: {exc}" if source else str(exc)) from None


def _plan(lanelets: dict[int, Lanelet], speed: float, port_length: float) -> _Plan:
    ids = sorted(lanelets)
    # ports: shared end points
    ports: list[np.ndarray] = []

    def port_of(p):
        for k, q in enumerate(ports):
            if np.hypot(*(p - q)) < PORT_TOL:
                return k
        ports.append(p)
        return len(ports) - 1

    start = {i: port_of(lanelets[i].centre[0]) for i in ids}
    end = {i: port_of(lanelets[i].centre[-1]) for i in ids}
    for i in ids:
        for s in lanelets[i].succ:
            if start[s] != end[i]:
                raise NetworkError(f"lanelet {i} -> successor {s}: end and start do not meet")

    uf = _UnionFind(ids)
    polys = {i: lanelets[i].polygon for i in ids}
    lines = {i: LineString(lanelets[i].centre) for i in ids}
    for n, a in enumerate(ids):
        for b in ids[n + 1 :]:
            if start[a] == start[b] or end[a] == end[b]:
                uf.union(a, b)
                continue
            if b in lanelets[a].succ or a in lanelets[a].succ or a in lanelets[b].succ:
                continue
            if not polys[a].intersects(polys[b]):
                continue
            if lines[a].intersects(lines[b]) or polys[a].intersection(polys[b]).area > OVERLAP_AREA:
                uf.union(a, b)
    groups: dict[int, list[int]] = {}
    for i in ids:
        groups.setdefault(uf.find(i), []).append(i)
    group_of = {i: uf.find(i) for i in ids}

    def is_junction(g):
        members = groups[g]
        if len(members) > 1:
            return True
        i = members[0]  # a lone lanelet is a junction only if it meets itself
        return start[i] == end[i]

    # name groups by their smallest lanelet id
    gname = {g: (f"J{g}" if is_junction(g) else f"l{g}") for g in groups}
    in_lanes = {k: [i for i in ids if end[i] == k] for k in range(len(ports))}
    out_lanes = {k: [i for i in ids if start[i] == k] for k in range(len(ports))}

    nodes: dict[str, dict] = {}
    edges: dict[str, dict] = {}
    # A port is interior if lanelets ending and starting there are in one junction group;
    # a port edge is needed where two junction groups meet.
    port_edge: dict[int, str] = {}
    port_node: dict[int, str] = {}  # ports without port edge where a plain node is needed
    for k in range(len(ports)):
        gin = {group_of[i] for i in in_lanes[k]}
        gout = {group_of[i] for i in out_lanes[k]}
        gi, go = (next(iter(gin)) if gin else None), (next(iter(gout)) if gout else None)
        if gi is not None and gi == go and is_junction(gi):
            continue  # interior
        jin = gi is not None and is_junction(gi)
        jout = go is not None and is_junction(go)
        if jin and jout:
            port_edge[k] = f"p{k}"
        elif not jin and not jout:
            port_node[k] = f"n{k}"

    # junction nodes: position = centroid of the group's lanelets, shape = their union
    for g, members in groups.items():
        if not is_junction(g):
            continue
        area = unary_union([polys[i] for i in members])
        c = area.centroid
        nodes[gname[g]] = dict(x=c.x, y=c.y, type="priority")
    for k, name in port_node.items():
        nodes[name] = dict(x=ports[k][0], y=ports[k][1], type="priority")
    half = port_length / 2.0

    def node_at_end(i):  # node where lanelet i ends
        k = end[i]
        if k in port_node:
            return port_node[k]
        gs = {group_of[j] for j in out_lanes[k]}
        return gname[next(iter(gs))]

    def node_at_start(i):
        k = start[i]
        if k in port_node:
            return port_node[k]
        gs = {group_of[j] for j in in_lanes[k]}
        return gname[next(iter(gs))]

    # port edges
    for k, name in port_edge.items():
        back = np.mean([_head(lanelets[i].centre[::-1], half)[::-1] for i in in_lanes[k]], axis=0)
        fwd = np.mean([_head(lanelets[i].centre, half) for i in out_lanes[k]], axis=0)
        shape = np.vstack([back[:-1], (back[-1] + fwd[0]) / 2.0, fwd[1:]])
        width = float(np.mean([lanelets[i].width for i in in_lanes[k] + out_lanes[k]]))
        g_in = group_of[in_lanes[k][0]]
        g_out = group_of[out_lanes[k][0]]
        edges[name] = dict(
            frm=gname[g_in], to=gname[g_out], shape=shape, width=width, speed=speed,
            lanelets=sorted(in_lanes[k] + out_lanes[k]),
        )
    lanelet_lane: dict[int, tuple[str, str]] = {}
    # normal edges
    for g, members in groups.items():
        if is_junction(g):
            continue
        i = members[0]
        edges[gname[g]] = dict(
            frm=node_at_start(i), to=node_at_end(i), shape=lanelets[i].centre,
            width=lanelets[i].width, speed=speed, lanelets=[i],
        )
        lanelet_lane[i] = (gname[g], "")

    connections: list[dict] = []
    # junction connections: paths through each group from an entry port to an exit port
    for g, members in groups.items():
        if not is_junction(g):
            continue
        mset = set(members)
        entries = [i for i in members if not (set(lanelets[i].pred) & mset) or start[i] in port_edge]
        for first in sorted(entries):
            stack = [[first]]
            while stack:
                path = stack.pop()
                last = path[-1]
                inner = [s for s in lanelets[last].succ if s in mset and end[last] not in port_edge]
                if inner:
                    for s in inner:
                        if s in path:
                            raise NetworkError(f"lanelet cycle inside junction {gname[g]}: {path + [s]}")
                        stack.append(path + [s])
                    continue
                frm = port_edge.get(start[first]) or _single(
                    [gname[group_of[p]] for p in lanelets[first].pred], first, "predecessor")
                to = port_edge.get(end[last]) or _single(
                    [gname[group_of[s]] for s in lanelets[last].succ], last, "successor")
                line = np.vstack([lanelets[path[0]].centre] + [lanelets[j].centre[1:] for j in path[1:]])
                line = _trim(line, half if start[first] in port_edge else 0.0,
                             half if end[last] in port_edge else 0.0)
                if frm in edges:
                    line[0] = edges[frm]["shape"][-1]
                if to in edges:
                    line[-1] = edges[to]["shape"][0]
                line = _sparse(line, MIN_SPACING)
                connections.append(dict(frm=frm, to=to, shape=line, lanelets=path))
                for j in path:
                    lanelet_lane.setdefault(j, (frm, to))
    # plain connections between normal edges / port edges at plain nodes and junction-less ports
    for k, name in port_node.items():
        for i in in_lanes[k]:
            for s in lanelets[i].succ:
                connections.append(dict(frm=gname[group_of[i]], to=gname[group_of[s]], shape=None, lanelets=[]))
    lost = sorted(set(ids) - set(lanelet_lane))
    if lost:  # e.g. inside a junction and on no path from an entry to an exit
        raise NetworkError(f"lanelet {lost[0]} is on no lane of the network (lanelets without one: {lost})")
    return _Plan(nodes=nodes, edges=edges, connections=connections, lanelet_lane=lanelet_lane)


def _single(names: list[str], lanelet: int, what: str) -> str:
    names = sorted(set(names))
    if len(names) != 1:
        raise NetworkError(f"lanelet {lanelet}: expected one {what} edge, found {names}")
    return names[0]


NETCONVERT_OPTIONS = [
    "--offset.disable-normalization", "true",
    "--no-turnarounds", "true",
    "--junctions.endpoint-shape", "true",
    "--internal-junctions.vehicle-width", "0.12",
    "--default.lanewidth", "0.15",
    "--geometry.min-dist", "0.0005",
    "--junctions.limit-turn-speed", "-1",
    "--precision", "6",
    "--no-warnings", "true",
]


def write_plain(p: _Plan, prefix: Path) -> tuple[Path, Path, Path]:
    """Write plain-XML nodes, edges and connections files for netconvert."""
    nod, edg, con = (prefix.with_suffix(s) for s in (".nod.xml", ".edg.xml", ".con.xml"))
    with open(nod, "w") as f:
        f.write("<nodes>\n")
        for n, a in sorted(p.nodes.items()):
            f.write(f'  <node id="{n}" x="{a["x"]:.6f}" y="{a["y"]:.6f}" type="{a["type"]}"/>\n')
        f.write("</nodes>\n")
    with open(edg, "w") as f:
        f.write("<edges>\n")
        for e, a in sorted(p.edges.items()):
            f.write(f'  <edge id="{e}" from="{a["frm"]}" to="{a["to"]}" numLanes="1" priority="1" spreadType="center" '
                    f'speed="{a["speed"]:.6g}" width="{a["width"]:.4f}" shape="{_fmt(a["shape"])}">\n')
            f.write(f'    <param key="lanelets" value="{" ".join(map(str, a["lanelets"]))}"/>\n')
            f.write("  </edge>\n")
        f.write("</edges>\n")
    with open(con, "w") as f:
        f.write("<connections>\n")
        for c in p.connections:
            shape = f' shape="{_fmt(c["shape"])}"' if c["shape"] is not None else ""
            f.write(f'  <connection from="{c["frm"]}" to="{c["to"]}" fromLane="0" toLane="0"{shape}/>\n')
        f.write("</connections>\n")
    return nod, edg, con


def convert(src: str | Path, outdir: str | Path, *, speed: float = 1.0, port_length: float = 0.1,
            name: str = "cpm_lab") -> Path:
    """Convert ``src`` (CommonRoad XML) into ``outdir/NAME.net.xml`` + ``lanelet_map.json``.

    Raises :class:`NetworkError` naming ``src`` (and the lanelet where known) if it cannot.
    """
    src, outdir = Path(src), Path(outdir)
    lanelets = read_lanelets(src)
    p = plan(lanelets, speed=speed, port_length=port_length, source=src)
    outdir.mkdir(parents=True, exist_ok=True)
    net = outdir / f"{name}.net.xml"
    try:
        with tempfile.TemporaryDirectory() as tmp:
            nod, edg, con = write_plain(p, Path(tmp) / name)
            _tools.run("netconvert", ["-n", nod, "-e", edg, "-x", con, *NETCONVERT_OPTIONS], net, str(src))
        lane_map = _lane_ids(net, p)
    except RuntimeError as exc:  # netconvert failed, or dropped a connection of the plan
        raise NetworkError(f"{src}: {exc}") from exc
    (outdir / "lanelet_map.json").write_text(json.dumps(lane_map, indent=1, sort_keys=True) + "\n")
    return net


def _lane_ids(net: Path, p: _Plan) -> dict[str, str]:
    """lanelet id -> id of the SUMO lane carrying most of it (read back from the built net)."""
    import sumolib

    n = sumolib.net.readNet(str(net), withInternal=True)
    out: dict[str, str] = {}
    for lid, (frm, to) in sorted(p.lanelet_lane.items()):
        if not to:
            out[str(lid)] = f"{frm}_0"
            continue
        out[str(lid)] = None  # filled below
    # internal lanes: match each lanelet to the nearest internal lane of its connection
    return _match_internal(n, p, out)


def _match_internal(n, p: _Plan, out: dict) -> dict:
    from shapely.geometry import LineString as LS

    for c in p.connections:
        if not c["lanelets"]:
            continue
        conns = n.getEdge(c["frm"]).getLane(0).getOutgoing()
        via = [x for x in conns if x.getTo().getID() == c["to"]]
        if not via:
            raise RuntimeError(f"netconvert dropped connection {c['frm']} -> {c['to']} (lanelets {c['lanelets']})")
        chain = _via_chain(n, via[0].getViaLaneID())
        for lid in c["lanelets"]:
            if out.get(str(lid)):
                continue
            # lane of the chain that is closest to the lanelet's middle
            mid = c["shape"][len(c["shape"]) // 2]
            best = min(chain, key=lambda ln: LS(ln.getShape()).distance(LS([mid, mid])))
            out[str(lid)] = best.getID()
    return out


def _via_chain(n, lane_id: str):
    """The internal lanes a connection runs through (split at internal junctions)."""
    chain = []
    while lane_id:
        lane = n.getLane(lane_id)
        chain.append(lane)
        nxt = [c for c in lane.getOutgoing() if c.getViaLaneID()]
        lane_id = nxt[0].getViaLaneID() if nxt else None
        if lane_id and not lane_id.startswith(":"):
            break
    return chain


def main(argv: list[str] | None = None) -> int:
    ap = OneLineParser(prog="python -m cpm_traffic.network.commonroad", description=__doc__.splitlines()[0])
    ap.add_argument("src", type=Path, help="CommonRoad 2018b XML")
    ap.add_argument("outdir", type=Path)
    ap.add_argument("--speed", type=float, default=1.0, help="lane speed limit in m/s (default 1.0)")
    ap.add_argument("--name", default="cpm_lab")
    a = ap.parse_args(argv)
    net = convert(a.src, a.outdir, speed=a.speed, name=a.name)
    print(net)
    return 0


if __name__ == "__main__":
    sys.exit(main())
