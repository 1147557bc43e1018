"""Making a scaled-down or lab-size network drivable by the 1:18 cars (used by :mod:`.scaling`).

netconvert rounds the turns inside junctions to the junction radius, but not
every corner a car drives is such a turn. At 1/18 the others are far tighter
than the cars' 3/m:

* a node joining just two roads (a bend: netgenerate's grid corners, most
  bends of a random net) gets a junction no wider than the road, so its
  internal lane turns on a radius of half a lane, about 0.09 m;
* a kink inside an edge's geometry is a corner of radius 0;
* a turnaround crosses a 0.36 m road, a radius of 0.09 m.

netconvert's turns are Bezier curves, tighter in the middle than the circle
that fits between the same lane ends (on netgenerate's spider net at 1/18, with
the lab's turning radius: 4.2-6.2/m where the circles have 3.1/m).

:func:`round_corners` turns bends and kinks into junction turns and arcs in the
plain XML before netconvert builds the net; :func:`shape_connections` gives every
turn of the built net a circular arc as its custom shape, and excludes the turns
whose arc is still too tight (turnarounds, sharp turns); :func:`tight_connections`
then checks each connection's path (the end of the lane before, the junction
lanes, the start of the lane after) as the cars would drive it, so that
:mod:`.scaling` can exclude what is left and SUMO routes around it.

A turn a traffic light controls is excluded by its permissions (``disallow="all"``
on the connection), not deleted: the connection, its internal lane and its
traffic-light link stay, so the net keeps every link index its traffic-light programs
(also those in additional files) refer to (deleting one made netconvert stop with
``Connection from=... not found`` on OSM imports). Other excluded turns are deleted:
a closed connection still stands in SUMO's link lists, which the intersection
manager's detours and the planner's lane successors read. Only the turns a car may take are looked at; sidewalks, bike lanes
and rail keep what netconvert made.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np

from cpm_traffic.network import geometry as geo

__all__ = ["round_corners", "shape_connections", "tight_connections", "exclude_connections", "DRIVABLE_CURVATURE",
           "CAR_CLASS"]

CAR_CLASS = "passenger"  #: the vehicle class whose turns are shaped and checked

#: 1/m; a connection whose path is tighter (measured with geometry.max_curvature) is excluded.
#: Below the cars' 3/m so that what the planner smooths and the cars track stays below it too.
DRIVABLE_CURVATURE = 2.5
_MIN_DEFLECTION = math.radians(4.0)  #: bends below this are left to the planner's smoothing
_MAX_DEFLECTION = math.radians(170.0)  #: hairpins: no arc fits; tight_connections deals with them
_ARC_STEP = math.radians(7.5)  #: largest angle between the points of an arc
_ARC_CHORD = 0.12  #: m, least distance between the points of an arc in an edge (netconvert drops
#: lane points closer than about 0.1 m)
_SHARE = 0.45  #: the most of a segment one arc may use (the arc at its other end gets the rest)


def _fillet(prev: np.ndarray, v: np.ndarray, nxt: np.ndarray, radius: float, room_in: float, room_out: float,
            chord: float = 0.0):
    """Arc replacing the corner at ``v`` between the directions from ``prev`` and to ``nxt``:
    (points from the tangent point before v to the one after, index of the arc's middle point),
    or None if the bend is too slight or too sharp. The radius shrinks where the segments
    are too short for it (``room_*``: how much of each segment the arc may use); the
    points are ``chord`` m apart or more."""
    u1, u2 = v - prev, nxt - v
    l1, l2 = float(np.hypot(*u1)), float(np.hypot(*u2))
    if l1 < 1e-9 or l2 < 1e-9:
        return None
    u1, u2 = u1 / l1, u2 / l2
    cross, dot = u1[0] * u2[1] - u1[1] * u2[0], float(np.clip(u1 @ u2, -1.0, 1.0))
    theta = math.atan2(abs(cross), dot)  # deflection, 0 = straight on
    if theta < _MIN_DEFLECTION or theta > _MAX_DEFLECTION:
        return None
    t = min(radius * math.tan(theta / 2), room_in, room_out)
    r = t / math.tan(theta / 2)
    p1 = v - u1 * t
    side = 1.0 if cross > 0 else -1.0  # left turn: centre on the left
    normal = side * np.array([-u1[1], u1[0]])
    centre = p1 + normal * r
    n = max(2, min(int(math.ceil(theta / _ARC_STEP)), int(r * theta / chord) if chord > 0 else 10**6))
    n += n % 2  # an even count: the middle of the arc is one of its points
    a0 = math.atan2(*(p1 - centre)[::-1])
    angles = a0 + side * theta * np.arange(n + 1) / n
    pts = centre + r * np.stack([np.cos(angles), np.sin(angles)], -1)
    return pts, n // 2


def _round_polyline(pts: np.ndarray, radius: float) -> np.ndarray:
    """``pts`` with every interior vertex replaced by an arc of (at most) ``radius``."""
    if len(pts) < 3:
        return pts
    seg = np.hypot(*np.diff(pts, axis=0).T)
    out = [pts[0]]
    for i in range(1, len(pts) - 1):
        got = _fillet(pts[i - 1], pts[i], pts[i + 1], radius, seg[i - 1] * _SHARE, seg[i] * _SHARE, _ARC_CHORD)
        out.extend(got[0] if got is not None else [pts[i]])
    out.append(pts[-1])
    return np.array(out)


def _xy(s: str) -> np.ndarray:
    return np.array([[float(c) for c in p.split(",")[:2]] for p in s.split()])


def round_corners(nod_file: Path, edg_file: Path, turn_radius: float) -> list[str]:
    """Round the corners netconvert leaves sharp, in scaled plain node and edge files.

    At a node with exactly two neighbouring nodes, no traffic light and a bend, its
    edges end where an arc around the bend would begin (edge shapes may end at the
    junction's border), leaving the whole arc to the junction, whose turns
    :func:`shape_connections` then makes circular; the node moves to the arc's middle.
    A vertex inside an edge's geometry becomes an arc. The arcs' radius on the edge
    line is ``turn_radius`` plus the road's width, so that the innermost lane still
    turns on ``turn_radius`` or more. Edge ids and connections stay as they are.
    Returns the ids of the nodes moved.
    """
    ntree, etree = ET.parse(nod_file), ET.parse(edg_file)
    nodes = {n.get("id"): n for n in ntree.getroot().iter("node")}
    pos = {k: np.array([float(n.get("x")), float(n.get("y"))]) for k, n in nodes.items()}
    edges = [e for e in etree.getroot().iter("edge") if e.get("from") in pos and e.get("to") in pos]
    lines: dict[str, np.ndarray] = {}
    for e in edges:
        shape = e.get("shape")
        line = _xy(shape) if shape else np.array([pos[e.get("from")], pos[e.get("to")]])
        if len(line) < 2:
            line = np.array([pos[e.get("from")], pos[e.get("to")]])
        lines[e.get("id")] = line
    width: dict[str, float] = {}
    for e in edges:
        lanes = e.findall("lane")
        n = max(int(e.get("numLanes", "1")), len(lanes), 1)
        w = [float(ln.get("width", e.get("width", "-1"))) for ln in lanes] or [float(e.get("width", "-1"))] * n
        width[e.get("id")] = sum(x if x > 0 else 0.0 for x in w) or 0.2 * n
    at: dict[str, list] = {}
    for e in edges:
        at.setdefault(e.get("from"), []).append(e)
        at.setdefault(e.get("to"), []).append(e)
    moved = []
    new_pos = {}
    ends: dict[tuple[str, str], np.ndarray] = {}  # (edge, "from"/"to") -> points replacing that end
    for nid, inc in sorted(at.items()):
        node = nodes[nid]
        if node.get("tl") or node.get("type", "").startswith("traffic_light") or any(
                e.get("from") == e.get("to") for e in inc):
            continue
        other = sorted({e.get("to") if e.get("from") == nid else e.get("from") for e in inc})
        if len(other) != 2:
            continue
        # the direction away from the node along each side, and how much of the end segment may be used
        side_dir, room, road = {}, {}, {}
        ok = True
        for e in inc:
            line = lines[e.get("id")]
            o, d = (e.get("to"), line[1] - line[0]) if e.get("from") == nid else (e.get("from"), line[-2] - line[-1])
            length = float(np.hypot(*d))
            if length < 1e-9 or (o in side_dir and float(side_dir[o] @ (d / length)) < math.cos(math.radians(2.0))):
                ok = False  # the two directions of a road leave differently: not a plain bend
                break
            side_dir.setdefault(o, d / length)
            room[o] = min(room.get(o, np.inf), length * _SHARE)
            road[o] = max(road.get(o, 0.0), width[e.get("id")])
        if not ok:
            continue
        a, b = other
        v = pos[nid]
        got = _fillet(v + side_dir[a], v, v + side_dir[b], turn_radius + max(road.values()), room[a], room[b])
        if got is None:
            continue
        arc, mid = got  # from side a to side b
        new_pos[nid] = arc[mid]
        for e in inc:
            o = e.get("to") if e.get("from") == nid else e.get("from")
            ends[(e.get("id"), "from" if e.get("from") == nid else "to")] = arc[:1] if o == a else arc[-1:]
        moved.append(nid)
    for e in edges:
        eid = e.get("id")
        line = lines[eid]
        start = ends.get((eid, "from"))
        end = ends.get((eid, "to"))
        body = line[1:-1]
        first = start if start is not None else line[:1]
        last = end if end is not None else line[-1:]
        inner = np.vstack([first[-1:], body, last[:1]]) if len(body) else np.vstack([first[-1:], last[:1]])
        inner = _round_polyline(inner, turn_radius + width[eid])
        new = _spaced(np.vstack([first[:-1], inner, last[1:]]))
        if start is None and end is None and len(line) == len(new) and np.allclose(line, new):
            continue
        e.set("shape", " ".join(f"{x:.6f},{y:.6f}" for x, y in new))
    for nid, p in new_pos.items():
        nodes[nid].set("x", f"{p[0]:.6f}")
        nodes[nid].set("y", f"{p[1]:.6f}")
    ntree.write(nod_file, encoding="UTF-8", xml_declaration=True)
    etree.write(edg_file, encoding="UTF-8", xml_declaration=True)
    return moved


def _chain(net, lane, con, lead: float):
    """Points a car passes on connection ``con`` of ``lane``: the last ``lead`` m of the lane,
    the junction's internal lanes, the first ``lead`` m of the lane after."""
    from shapely.geometry import LineString
    from shapely.ops import substring

    def part(shape, a, b):  # the piece of ``shape`` from a to b m along it
        ls = LineString(shape)
        return np.array(substring(ls, max(0.0, a), min(ls.length, b)).coords)

    shape = lane.getShape()
    pts = [part(shape, LineString(shape).length - lead, np.inf)]
    via = con.getViaLaneID()
    seen = set()
    while via and via not in seen:
        seen.add(via)
        il = net.getLane(via)
        pts.append(np.array(il.getShape()))
        nxt = [c for c in il.getOutgoing() if c.getViaLaneID()]
        via = nxt[0].getViaLaneID() if nxt else None
    pts.append(part(con.getToLane().getShape(), 0.0, lead))
    out = [pts[0]]
    for p in pts[1:]:
        # the lanes at a rounded bend overlap by a centimetre or two: a spike, not a turn
        end = out[-1][-1]
        heading = end - (out[-1][-2] if len(out[-1]) >= 2 else out[-2][-1])
        heading = heading / max(float(np.hypot(*heading)), 1e-12)
        while len(p) and (np.hypot(*(p[0] - end)) < 0.005 or float((p[0] - end) @ heading) <= 0.0):
            p = p[1:]
        if len(p):
            out.append(p)
    return np.vstack(out)


def _car_may_take(con) -> bool:
    return con.allows(CAR_CLASS) and con.getFromLane().allows(CAR_CLASS) and con.getToLane().allows(CAR_CLASS)


def tight_connections(net_file: Path, limit: float = DRIVABLE_CURVATURE, lead: float = 0.3) -> list[tuple]:
    """Connections of ``net_file`` whose path a car cannot drive: (from edge, to edge, from lane index,
    to lane index, curvature 1/m) for each whose path (see :func:`_chain`) is above ``limit``
    after the wheelbase smoothing of :func:`geometry.max_curvature`. Only connections a car
    may take (``CAR_CLASS`` on both lanes and on the connection) are looked at."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    out = []
    for e in net.getEdges(withInternal=False):
        for ln in e.getLanes():
            for con in ln.getOutgoing():
                if not _car_may_take(con):
                    continue
                k = geo.max_curvature(_chain(net, ln, con, lead))
                if k > limit:
                    out.append((e.getID(), con.getTo().getID(), ln.getIndex(), con.getToLane().getIndex(), k))
    return sorted(out)


def _arc_path(p0, u1, p1, u2):
    """The path of largest radius from ``p0`` heading ``u1`` to ``p1`` heading ``u2`` made of a
    straight, one circular arc and a straight (the arc touches the nearer of the two tangent
    lines' ends): (points, radius), or None where the two headings do not meet ahead."""
    cross = u1[0] * u2[1] - u1[1] * u2[0]
    theta = math.atan2(abs(cross), float(np.clip(u1 @ u2, -1.0, 1.0)))
    if abs(cross) < 1e-9:
        return None
    # p0 + u1 d1 = p1 - u2 d2
    d1, d2 = np.linalg.solve(np.array([u1, u2]).T, p1 - p0)
    if d1 <= 1e-6 or d2 <= 1e-6:
        return None
    v = p0 + u1 * d1
    t = min(d1, d2)
    r = t / math.tan(theta / 2)
    got = _fillet(v - u1 * d1, v, v + u2 * d2, r, t, t)
    if got is None:
        return None
    arc = got[0]
    return _spaced(np.vstack([p0, arc, p1])), r


def _spaced(pts: np.ndarray, least: float = 0.11) -> np.ndarray:
    """``pts`` without the points closer than ``least`` to its ends (netconvert drops the end of
    a custom shape whose first or last segment is shorter than 0.1 m, leaving a gap between
    the lanes), and without repeated points."""
    d0 = np.hypot(*(pts - pts[0]).T)
    d1 = np.hypot(*(pts - pts[-1]).T)
    inner = pts[1:-1][(d0[1:-1] >= least) & (d1[1:-1] >= least)]
    if len(inner):
        step = np.hypot(*np.diff(inner, axis=0).T)
        inner = inner[np.concatenate([[True], step > 1e-6])]
    return np.vstack([pts[:1], inner, pts[-1:]])


def shape_connections(net_file: Path, con_file: Path, limit: float = DRIVABLE_CURVATURE,
                      min_deflection: float = math.radians(10.0), min_gap: float = 0.1,
                      signalled_links: set | None = None) -> list[tuple]:
    """Give the turns of ``net_file`` circular arcs, in its plain connection file ``con_file``.

    netconvert's turns are Bezier curves, tighter in the middle than the circle that
    fits between the same lane ends (see the module doc); a turn whose circle is still
    tighter than ``limit`` (turnarounds, sharp turns) is excluded instead (see the module
    doc), so that SUMO routes around it. Connections that already have a custom shape, turn by
    less than ``min_deflection`` or bridge less than ``min_gap`` m keep theirs.
    Returns the excluded connections as (from edge, to edge, from lane, to lane,
    curvature of the best arc 1/m).
    """
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    tree = ET.parse(con_file)
    root = tree.getroot()
    excluded = []
    for el in list(root.iter("connection")):
        if el.get("shape") or el.get("disallow") == "all":
            continue
        try:
            frm, to = net.getEdge(el.get("from")), net.getEdge(el.get("to"))
            a = frm.getLane(int(el.get("fromLane", "0")))
            b = to.getLane(int(el.get("toLane", "0")))
        except (KeyError, IndexError, ValueError):
            continue
        con = next((c for c in a.getOutgoing() if c.getToLane() is b), None)
        if con is None or not _car_may_take(con):
            continue
        sa, sb = np.array(a.getShape())[:, :2], np.array(b.getShape())[:, :2]
        u1, u2 = sa[-1] - sa[-2], sb[1] - sb[0]
        u1, u2 = u1 / np.hypot(*u1), u2 / np.hypot(*u2)
        theta = math.atan2(abs(u1[0] * u2[1] - u1[1] * u2[0]), float(np.clip(u1 @ u2, -1.0, 1.0)))
        if theta < min_deflection or np.hypot(*(sb[0] - sa[-1])) < min_gap:
            continue  # straight on, or a rounded bend (the lanes' last segments are chords of its arc)
        got = _arc_path(sa[-1], u1, sb[0], u2)
        if got is None:
            if theta < math.radians(150.0):
                continue  # an S-bend or a lane shift: netconvert's curve, checked afterwards
            # a turnaround: at best a half circle across the gap
            k = 2.0 / max(float(np.hypot(*(sb[0] - sa[-1]))), 1e-9)
            if k <= limit:
                continue  # a road wide enough to turn on: netconvert's curve, checked afterwards
        else:
            pts, r = got
            k = 1.0 / r
            if k <= limit:
                el.set("shape", " ".join(f"{x:.6f},{y:.6f}" for x, y in pts))
                continue
        excluded.append((el.get("from"), el.get("to"), int(el.get("fromLane", "0")), int(el.get("toLane", "0")), k))
    exclude_connections(tree, excluded, signalled_links)
    tree.write(con_file, encoding="UTF-8", xml_declaration=True)
    return sorted(excluded)


def signalled(tll_file: Path | None) -> set[tuple]:
    """(from, to, fromLane, toLane) of the connections a plain traffic-light file controls."""
    if tll_file is None or not Path(tll_file).exists():
        return set()
    return {(el.get("from"), el.get("to"), int(el.get("fromLane", "0")), int(el.get("toLane", "0")))
            for el in ET.parse(tll_file).getroot().iter("connection")}


def exclude_connections(tree: ET.ElementTree, connections, signalled_links: set | None = None) -> None:
    """Take ``connections`` (from, to, fromLane, toLane, ...) from the cars in a plain connection
    file's tree: one a traffic light controls (in ``signalled_links``) is closed to every vehicle
    class (``disallow="all"``) and stays, with its link index; any other is deleted (and a
    ``<delete>`` keeps netconvert from guessing it again)."""
    root = tree.getroot()
    shut = {(f, t, int(i), int(j)) for f, t, i, j, *_ in connections}
    keep = shut & (signalled_links or set())
    drop = shut - keep
    seen = set()
    for el in list(root.iter("connection")):
        key = (el.get("from"), el.get("to"), int(el.get("fromLane", "0")), int(el.get("toLane", "0")))
        if key in keep:
            el.set("disallow", "all")
            el.attrib.pop("allow", None)
            seen.add(key)
        elif key in drop:
            root.remove(el)
    for f, t, i, j in sorted(keep - seen):
        ET.SubElement(root, "connection", {"from": f, "to": t, "fromLane": str(i), "toLane": str(j), "disallow": "all"})
    for f, t, i, j in sorted(drop):
        ET.SubElement(root, "delete", {"from": f, "to": t, "fromLane": str(i), "toLane": str(j)})


#: m; SUMO gives a junction lane at least this length (POSITION_EPS), whatever its shape
SUMO_LEAST_LENGTH = 0.1
_LEAST_CUSTOM_LENGTH = 0.001  #: m; the shortest length a junction lane is given (a car passes it in one step)


def short_junction_lanes(net_file: Path) -> list[tuple]:
    """Car connections whose junction lane SUMO makes longer than its shape: (from edge, to edge,
    from lane, to lane, shape length m).

    netconvert gives a junction lane at least ``SUMO_LEAST_LENGTH`` (0.1 m, two metres at 1/18),
    also where the lanes on both sides meet: SUMO's cars then drive 0.1 m where the road has
    none, and a car's points, placed on the road, stand while its twin drives it and then jump
    (accelerations beyond the limit). Given its shape's length as its own ``length``, the lane is
    as long for SUMO as on the road."""
    import sumolib

    net = sumolib.net.readNet(str(net_file), withInternal=True)
    out = []
    for e in net.getEdges(withInternal=False):
        for ln in e.getLanes():
            for con in ln.getOutgoing():
                via = con.getViaLaneID()
                if not via or not _car_may_take(con):
                    continue
                il = net.getLane(via)
                if any(c.getViaLaneID() for c in il.getOutgoing()):
                    continue  # (a way through two junction lanes: left as it is)
                shape = np.array(il.getShape())[:, :2]
                length = float(np.hypot(*np.diff(shape, axis=0).T).sum()) if len(shape) > 1 else 0.0
                if il.getLength() <= SUMO_LEAST_LENGTH + 1e-6 and length < il.getLength() - 0.005:
                    out.append((e.getID(), con.getTo().getID(), ln.getIndex(), con.getToLane().getIndex(),
                                max(length, _LEAST_CUSTOM_LENGTH)))
    return sorted(out)


def set_connection_lengths(tree: ET.ElementTree, connections) -> int:
    """Give ``connections`` (from, to, fromLane, toLane, length) their ``length`` in a plain
    connection file's tree; returns how many were found there."""
    want = {(f, t, int(i), int(j)): length for f, t, i, j, length in connections}
    found = 0
    for el in tree.getroot().iter("connection"):
        key = (el.get("from"), el.get("to"), int(el.get("fromLane", "0")), int(el.get("toLane", "0")))
        if key in want and el.get("disallow") != "all":
            el.set("length", f"{want[key]:.6f}")
            found += 1
    return found


CROSSING_GAP = 0.12  #: m; junction lanes closer than this (a car's width and a margin) cross


def _together(node, net, ia: int, ib: int, ca, cb) -> bool:
    """May links ``ia`` and ``ib`` of ``node`` go at once without either yielding: not foes, or
    both with a protected green (``G``) in one phase of a signal program of the net."""
    try:
        if not node.areFoes(ia, ib):
            return True
    except KeyError:  # (a junction without right-of-way rows for its links: none yields)
        return True
    ta, tb = ca.getTLLinkIndex(), cb.getTLLinkIndex()
    tls = ca.getTLSID()
    if not tls or tls != cb.getTLSID() or ta < 0 or tb < 0:
        return False
    for program in net.getTLS(tls).getPrograms().values():
        for phase in program.getPhases():
            state = phase.state
            if max(ta, tb) < len(state) and state[ta] == "G" and state[tb] == "G":
                return True
    return False


def crossing_turns(net_file: Path, gap: float = CROSSING_GAP) -> list[tuple]:
    """Car connections whose junction lanes cross (come closer than ``gap``) another's that SUMO
    lets go at the same time (:func:`_together`): (from edge, to edge, from lane, to lane) of each.

    netconvert decides which links may go together by their directions, and its curves keep
    such turns apart (opposite left turns pass each other); the circular arcs of
    :func:`shape_connections` can make them cross (cologne3's opposite left turns, green
    together, drove through each other). Such connections go back to netconvert's curves."""
    import sumolib
    from shapely.geometry import LineString
    from shapely.ops import substring

    net = sumolib.net.readNet(str(net_file), withInternal=True, withPrograms=True)
    out = set()
    for node in net.getNodes():
        cons = []
        for con in node.getConnections():
            if not con.getViaLaneID() or not _car_may_take(con):
                continue
            index = node.getLinkIndex(con)
            if index < 0:
                continue
            shape = LineString([p[:2] for p in net.getLane(con.getViaLaneID()).getShape()])
            if shape.length > 0.05:
                shape = substring(shape, 0.02, shape.length - 0.02)  # not the ends the lanes around share
            cons.append((index, con, shape))
        for a in range(len(cons)):
            ia, ca, sa = cons[a]
            for b in range(a + 1, len(cons)):
                ib, cb, sb = cons[b]
                if ca.getFromLane() is cb.getFromLane() or ca.getToLane() is cb.getToLane():
                    continue  # a split or a merge: SUMO's own order
                if sa.distance(sb) >= gap or not _together(node, net, ia, ib, ca, cb):
                    continue
                for c in (ca, cb):
                    out.add((c.getFrom().getID(), c.getTo().getID(), c.getFromLane().getIndex(),
                             c.getToLane().getIndex()))
    return sorted(out)


def drop_shapes(tree: ET.ElementTree, connections) -> int:
    """Take the custom shapes off ``connections`` (from, to, fromLane, toLane) in a plain connection
    file's tree (netconvert's curves again); returns how many had one."""
    want = {(f, t, int(i), int(j)) for f, t, i, j in connections}
    dropped = 0
    for el in tree.getroot().iter("connection"):
        key = (el.get("from"), el.get("to"), int(el.get("fromLane", "0")), int(el.get("toLane", "0")))
        if key in want and el.get("shape"):
            del el.attrib["shape"]
            dropped += 1
    return dropped
