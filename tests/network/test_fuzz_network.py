"""Hostile input: the CommonRoad -> SUMO converter.

Corrupted CommonRoad XML (missing attributes and elements, NaN/huge coordinates, empty
lanelets, dangling or self references, duplicate ids, random bytes) gives either a
network or a ``NetworkError`` naming the file and the element; never a raw exception.
A small synthetic map (a fork: 1 -> {2, 3}, 2 -> 4, 3 -> 5) and mutations of it; the
pure-parsing fuzz is fast, the netconvert runs are few.
"""

from __future__ import annotations

import copy
import json
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings, strategies as st

from cpm_traffic.network import NetworkError, commonroad

SRC = Path(__file__).resolve().parents[3] / "shared" / "data" / "cpm_lab_map" / "LabMapCommonRoad.xml"
W = 0.2


def _centre(kind, n=11):
    t = np.linspace(0, 1, n)
    if kind == "s":  # S-curve from (1, 0) to (2, 0.5), heading east at both ends
        return np.c_[1 + t, 0.5 * (3 * t**2 - 2 * t**3)]
    (x0, y0), (x1, y1) = kind
    return np.c_[x0 + (x1 - x0) * t, y0 + (y1 - y0) * t]


def _bounds(c):
    d = np.gradient(c, axis=0)
    nrm = np.c_[-d[:, 1], d[:, 0]] / np.hypot(d[:, 0], d[:, 1])[:, None]
    return c + nrm * W / 2, c - nrm * W / 2


#: id: (centre line, predecessors, successors)
LANELETS = {
    1: (((0, 0), (1, 0)), [], [2, 3]),
    2: (((1, 0), (2, 0)), [1], [4]),
    3: ("s", [1], [5]),
    4: (((2, 0), (3, 0)), [2], []),
    5: (((2, 0.5), (3, 0.5)), [3], []),
}


def synthetic_xml() -> str:
    out = ['<?xml version="1.0" encoding="utf-8"?>', '<commonRoad commonRoadVersion="2018b" benchmarkID="FUZZ">']
    for i, (kind, pred, succ) in LANELETS.items():
        left, right = _bounds(_centre(kind))
        out.append(f'  <lanelet id="{i}">')
        for tag, b in (("leftBound", left), ("rightBound", right)):
            out.append(f"    <{tag}>")
            out += [f"      <point><x>{x:.9f}</x><y>{y:.9f}</y></point>" for x, y in b]
            out += ["      <lineMarking>dashed</lineMarking>", f"    </{tag}>"]
        out += [f'    <predecessor ref="{p}"/>' for p in pred] + [f'    <successor ref="{s}"/>' for s in succ]
        if i == 2:
            out.append('    <adjacentLeft drivingDir="same" ref="3"/>')
        out.append("  </lanelet>")
    out.append("</commonRoad>")
    return "\n".join(out) + "\n"


SYNTHETIC = synthetic_xml()
BASE = ET.fromstring(SYNTHETIC)

# --- mutations ---------------------------------------------------------------------------

ATTR_VALUES = st.one_of(
    st.sampled_from(["", "abc", "1.5", "-1", "99999999999999999999999", "nan", " 7 ", "0x10", "999", "1", "5", "2"]),
    st.text(max_size=5),
)
COORD_VALUES = st.one_of(
    st.sampled_from(["nan", "NaN", "inf", "-inf", "", "abc", "1e308", "-1e308", "1e400", "-0", " 1.0 ", "1,5",
                     "1e6", "-1e9", "1e10"]),
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
)
lanelet_index = st.integers(0, len(LANELETS) - 1)
bound_tag = st.sampled_from(["leftBound", "rightBound"])
mutation = st.one_of(
    st.tuples(st.just("del_attr"), lanelet_index, st.sampled_from(["id", "predecessor", "successor", "adjacentLeft"])),
    st.tuples(st.just("set_attr"), lanelet_index, st.sampled_from(["id", "predecessor", "successor", "adjacentLeft"]),
              ATTR_VALUES),
    st.tuples(st.just("coord"), lanelet_index, bound_tag, st.integers(0, 10), st.sampled_from(["x", "y"]),
              COORD_VALUES),
    st.tuples(st.just("del_coord"), lanelet_index, bound_tag, st.integers(0, 10), st.sampled_from(["x", "y"])),
    st.tuples(st.just("del_bound"), lanelet_index, bound_tag),
    st.tuples(st.just("keep_points"), lanelet_index, bound_tag, st.integers(0, 2)),
    st.tuples(st.just("dup_lanelet"), lanelet_index),
    st.tuples(st.just("del_lanelet"), lanelet_index),
    st.tuples(st.just("collapse"), lanelet_index),
    st.tuples(st.just("shift"), lanelet_index, st.floats(-1, 1), st.floats(-1, 1)),
    st.tuples(st.just("add_ref"), lanelet_index, st.sampled_from(["predecessor", "successor"]), st.integers(0, 6)),
    st.tuples(st.just("reverse"), lanelet_index),
    st.tuples(st.just("reverse_bound"), lanelet_index, bound_tag),
    st.tuples(st.just("del_all"),),
    st.tuples(st.just("rename_root"), st.sampled_from(["routes", "net", "commonroad"])),
)


def mutate(ops) -> ET.Element:
    root = copy.deepcopy(BASE)
    for op in ops:
        kind, args = op[0], op[1:]
        lanelets = root.findall("lanelet")
        if kind == "del_all":
            for la in lanelets:
                root.remove(la)
            continue
        if kind == "rename_root":
            root.tag = args[0]
            continue
        if not lanelets:
            continue
        la = lanelets[args[0] % len(lanelets)]
        if kind in ("del_attr", "set_attr"):
            el = la if args[1] == "id" else la.find(args[1])
            name = "id" if args[1] == "id" else "ref"
            if el is not None:
                if kind == "del_attr":
                    el.attrib.pop(name, None)
                else:
                    el.set(name, args[2])
        elif kind in ("coord", "del_coord"):
            b = la.find(args[1])
            pts = b.findall("point") if b is not None else []
            if pts:
                p = pts[args[2] % len(pts)]
                c = p.find(args[3])
                if c is not None:
                    if kind == "coord":
                        c.text = args[4]
                    else:
                        p.remove(c)
        elif kind == "del_bound":
            b = la.find(args[1])
            if b is not None:
                la.remove(b)
        elif kind == "keep_points":
            b = la.find(args[1])
            if b is not None:
                for p in b.findall("point")[args[2]:]:
                    b.remove(p)
        elif kind == "dup_lanelet":
            root.append(copy.deepcopy(la))
        elif kind == "del_lanelet":
            root.remove(la)
        elif kind in ("collapse", "shift", "reverse"):
            for tag in ("leftBound", "rightBound"):
                b = la.find(tag)
                if b is None:
                    continue
                pts = b.findall("point")
                for p in pts:
                    x, y = p.find("x"), p.find("y")
                    if kind == "collapse" and x is not None and y is not None:
                        x.text, y.text = pts[0].findtext("x"), pts[0].findtext("y")
                    elif kind == "shift" and x is not None and y is not None:
                        try:
                            x.text, y.text = repr(float(x.text) + args[1]), repr(float(y.text) + args[2])
                        except (TypeError, ValueError):
                            pass
                if kind == "reverse":
                    for p in pts:
                        b.remove(p)
                    for p in pts[::-1]:
                        b.append(p)
        elif kind == "reverse_bound":
            b = la.find(args[1])
            if b is not None:
                pts = b.findall("point")
                for p in pts:
                    b.remove(p)
                for p in pts[::-1]:
                    b.append(p)
        elif kind == "add_ref":
            ET.SubElement(la, args[1], ref=str(args[2]))
        elif kind == "jitter":  # move an interior point of both bounds a little
            for tag in ("leftBound", "rightBound"):
                pts = la.find(tag).findall("point") if la.find(tag) is not None else []
                if len(pts) > 2:
                    q = pts[1 + args[1] % (len(pts) - 2)]
                    for axis, d in zip("xy", args[2:]):
                        c = q.find(axis)
                        if c is not None:
                            c.text = repr(float(c.text) + d)
        elif kind == "unlink":  # drop one successor link, on both sides
            succ = la.findall("successor")
            if succ:
                ref = succ[args[1] % len(succ)].get("ref")
                la.remove(succ[args[1] % len(succ)])
                for other in lanelets:
                    if other.get("id") == ref:
                        for q in other.findall("predecessor"):
                            if q.get("ref") == la.get("id"):
                                other.remove(q)
    return root


def shift_all(root: ET.Element, dx: float, dy: float) -> ET.Element:
    for axis, d in (("x", dx), ("y", dy)):
        for c in root.iter(axis):
            try:
                c.text = repr(float(c.text) + d)
            except (TypeError, ValueError):
                pass
    return root


#: What a NetworkError must name: the file and an element (a lanelet, a tag) or say the file is no map.
NAMED = re.compile(r"lanelet \S+|<\w+>|not valid XML|cannot read")


def check_error(exc: Exception, path: Path):
    assert isinstance(exc, NetworkError), f"{type(exc).__name__}: {exc}"
    text = str(exc)
    assert str(path) in text, text
    assert NAMED.search(text), text


def read_and_plan(path: Path):
    """Parse and lay out (no netconvert): a plan, or a NetworkError naming the file and the element."""
    try:
        lanelets = commonroad.read_lanelets(path)
        p = commonroad.plan(lanelets, source=path)
    except Exception as exc:  # noqa: BLE001 - the point: only NetworkError may come out
        check_error(exc, path)
        return None
    assert set(p.lanelet_lane) == set(lanelets)  # every lanelet becomes (part of) a lane
    # bounded work for netconvert: a stray coordinate once gave junction lanes of millions of vertices
    assert all(len(c["shape"]) <= commonroad.MAX_INTERNAL_VERTICES for c in p.connections if c["shape"] is not None)
    return p


FAST = settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])


@FAST
@given(ops=st.lists(mutation, min_size=1, max_size=4))
@example(ops=[("del_attr", 0, "id")])  # int(None): TypeError
@example(ops=[("set_attr", 1, "id", "abc")])  # ValueError without the lanelet named
@example(ops=[("coord", 0, "leftBound", 3, "x", "nan")])  # NaN geometry went on into shapely
@example(ops=[("coord", 0, "leftBound", 3, "x", "1e308")])  # overflow to inf in the centre line
@example(ops=[("del_coord", 2, "rightBound", 0, "y")])  # float(None): TypeError
@example(ops=[("del_bound", 3, "leftBound")])  # None.findall: AttributeError
@example(ops=[("keep_points", 4, "leftBound", 0)])  # empty lanelet: ValueError from geometry.as_array
@example(ops=[("keep_points", 4, "rightBound", 1)])  # a bound of one point
@example(ops=[("set_attr", 0, "successor", "999")])  # dangling successor: KeyError in plan
@example(ops=[("set_attr", 1, "predecessor", "999")])  # dangling predecessor: KeyError in plan
@example(ops=[("dup_lanelet", 2)])  # the same id twice: silently overwritten
@example(ops=[("del_lanelet", 1)])  # refs to a deleted lanelet: KeyError
@example(ops=[("collapse", 2)])  # a lanelet of length 0
@example(ops=[("del_all",)])  # no lanelets: bare ValueError
@example(ops=[("set_attr", 1, "adjacentLeft", "x")])  # int("x") for the adjacency: ValueError
@example(ops=[("add_ref", 3, "successor", 3)])  # a lanelet its own successor
@example(ops=[("shift", 2, 0.5, 0.0)])  # successor ends and starts no longer meet
@example(ops=[("add_ref", 1, "predecessor", 2)])  # its own predecessor: lanelet 2 silently left out of the net
@example(ops=[("coord", 1, "leftBound", 5, "y", "1e6")])  # a junction lane of 9.5M vertices: netconvert hung
def test_corrupted_commonroad_is_parsed_or_named(tmp_path_factory, ops):
    path = tmp_path_factory.mktemp("cr") / "map.xml"
    ET.ElementTree(mutate(ops)).write(path, encoding="unicode")
    read_and_plan(path)


@settings(max_examples=150, deadline=None)
@given(data=st.one_of(
    st.binary(max_size=200),
    st.integers(0, len(SYNTHETIC)).map(lambda k: SYNTHETIC[:k].encode()),  # truncated
    st.tuples(st.integers(0, len(SYNTHETIC)), st.binary(max_size=8)).map(
        lambda a: SYNTHETIC.encode()[: a[0]] + a[1] + SYNTHETIC.encode()[a[0]:]),
))
@example(data=b"")  # ET.ParseError
@example(data=b"\xff\xfe<")
@example(data=b"<commonRoad/>")
@example(data=b'<!DOCTYPE x [<!ENTITY a "aaaaaaaaaa">]><commonRoad>&a;</commonRoad>')
def test_random_bytes_are_parsed_or_named(tmp_path_factory, data):
    path = tmp_path_factory.mktemp("cr") / "map.xml"
    path.write_bytes(data)
    read_and_plan(path)


def test_unreadable_paths_are_named(tmp_path):
    for p in (tmp_path / "missing.xml", tmp_path):
        with pytest.raises(NetworkError, match=re.escape(str(p))):
            commonroad.read_lanelets(p)


def test_the_synthetic_map_converts(tmp_path):
    src = tmp_path / "map.xml"
    src.write_text(SYNTHETIC)
    net = commonroad.convert(src, tmp_path / "out")
    assert net.exists()
    assert set(json.loads((tmp_path / "out" / "lanelet_map.json").read_text())) == {str(i) for i in LANELETS}


# milder mutations that mostly still give a plan, so that netconvert and the lane read-back run on them
gentle = st.one_of(
    st.tuples(st.just("jitter"), lanelet_index, st.integers(0, 8), st.floats(-0.05, 0.05), st.floats(-0.05, 0.05)),
    st.tuples(st.just("unlink"), lanelet_index, st.integers(0, 1)),
    mutation,
)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(ops=st.lists(gentle, max_size=3), offset=st.sampled_from([(0.0, 0.0), (3.5e5, 5.6e6), (-20.0, 7.0)]))
# lanelet 2 without exit inside the junction: bare ValueError from plan
@example(ops=[("unlink", 1, 0)], offset=(0.0, 0.0))
# lanelet 1 without exits: lanelets 2 and 3 are entered from nowhere
@example(ops=[("unlink", 0, 0), ("unlink", 0, 0)], offset=(0.0, 0.0))
# a bent bound, UTM-sized coordinates
@example(ops=[("jitter", 2, 4, 0.05, -0.05)], offset=(3.5e5, 5.6e6))
# a stray coordinate 1000 km off: 9.5M-vertex junction lane, netconvert ran for ever
@example(ops=[("coord", 1, "leftBound", 5, "y", "1e6")], offset=(0.0, 0.0))
def test_converting_mutated_maps_gives_a_network_or_names_the_problem(tmp_path_factory, ops, offset):
    tmp = tmp_path_factory.mktemp("cv")
    src = tmp / "map.xml"
    ET.ElementTree(shift_all(mutate(ops), *offset)).write(src, encoding="unicode")
    try:
        net = commonroad.convert(src, tmp / "out")
    except Exception as exc:  # noqa: BLE001
        check_error(exc, src)
        return
    lane_map = json.loads((tmp / "out" / "lanelet_map.json").read_text())
    assert net.exists() and set(lane_map) == {la.get("id") for la in ET.parse(src).getroot().iter("lanelet")}
    assert all(lane_map.values())


@pytest.mark.skipif(not SRC.exists(), reason=f"{SRC} not available")
@settings(max_examples=6, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(where=st.integers(0, 10**6), what=st.sampled_from(["nan", "", "abc", "1e400"]), tag=st.sampled_from(
    ["x", "y", "successor", "predecessor", "lanelet"]))
def test_corrupted_lab_map_is_named(tmp_path_factory, where, what, tag):
    root = ET.parse(SRC).getroot()
    els = list(root.iter(tag))
    el = els[where % len(els)]
    if tag in ("x", "y"):
        el.text = what
    else:
        el.set("ref" if tag != "lanelet" else "id", what)
    path = tmp_path_factory.mktemp("lab") / "lab.xml"
    ET.ElementTree(root).write(path, encoding="unicode")
    with pytest.raises(NetworkError) as info:
        commonroad.read_lanelets(path)
    check_error(info.value, path)
