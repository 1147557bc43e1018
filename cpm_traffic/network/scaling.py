"""Scaling a network to lab size, keeping every road, connection and traffic-light link.

``scale`` maps a full-size network to lab size: coordinates, lane widths, junction
radii and speed limits are all multiplied by it, so travel times stay the same while
the cars see a miniature road. A 1:18 lab is ``scale=1/18``: a 13.9 m/s (50 km/h)
urban road becomes 0.77 m/s and a 3.2 m lane 0.18 m. The scaled copy is written
(netconvert plain output -> scaled -> netconvert) into ``workdir``, named by a hash of
the source and the recipe, so it is built once.

The corners netconvert leaves sharp are then made drivable (:mod:`.labscale`): bends
at two-road nodes and inside edges become arcs, every turn a circular arc, and turns
that stay tighter than the cars can drive (turnarounds, sharp turns) are taken from
the cars, named in a warning: a signalled one is closed to every vehicle class by its
permissions and stays with its traffic-light link, any other is deleted. The same rebuilding applies at ``scale = 1`` to a
user's net (a lab-size net with tight corners); the package's own nets (the lab map,
``grid:RxC``) are built drivable and used as they are.

Additional files are scaled with the net (:func:`scale_additional`): positions and
lengths on lanes (detectors, stops), shapes, and vehicle types' sizes, speeds and
accelerations; times (phase durations, program offsets, detector periods) stay.
Route files need no change: they name edges, which keep their ids.
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from cpm_traffic.network import _tools, cache, labscale
from cpm_traffic.network.connectivity import named
from cpm_traffic.network.errors import ScalingError
from cpm_traffic.network.netfile import net_stem, parse_xml, read_bytes

__all__ = ["ScaledNet", "scale_net", "scale_additional", "LAB_TURN_RADIUS", "LAB_TURN_RADIUS_MAX"]

_log = logging.getLogger("cpm_traffic.network")

# attributes that are lengths (scaled) or speeds (scaled) in netconvert's plain XML
_LENGTH_ATTRS = {"x", "y", "z", "width", "length", "radius", "endOffset", "contPos", "visibility",
                 "startPos", "endPos", "pos", "offset"}
_SHAPE_ATTRS = {"shape", "customShape", "outlineShape"}
_SPEED_ATTRS = {"speed"}
#: elements whose ``offset`` is a time (a traffic-light program's start), not a length
_TIME_OFFSET_TAGS = {"tlLogic", "WAUT", "wautSwitch"}
#: vehicle-type attributes that are lengths, speeds or accelerations: all scale with the net
_VTYPE_ATTRS = {"length", "minGap", "width", "height", "maxSpeed", "desiredMaxSpeed", "accel", "decel",
                "emergencyDecel", "apparentDecel", "minGapLat", "maxSpeedLat"}

LAB_TURN_RADIUS = 0.45  #: m; with the lane offsets it keeps junction turns below 3/m
#: m; junctions whose roads are long enough get up to this radius: their right turns (the tightest)
#: then fit arcs below labscale.DRIVABLE_CURVATURE (at 0.45 m netgenerate's spider and random nets
#: lose 35 and 37 right turns to the check, at 0.75 m 0 and 6), while short blocks keep room
LAB_TURN_RADIUS_MAX = 0.75
_RADIUS_SHARE = 0.25  #: the most of its shortest road a junction's radius may take
#: part of the cache key of scaled nets
_SCALE_RECIPE = "v4: lab turn radius by road length, no internal junctions, bends rounded, arc turns, " \
                "tight turns deleted or (signalled) closed by permissions, tlLogic offsets kept"


@dataclass(frozen=True)
class ScaledNet:
    """A scaled (or rebuilt) net and what the rebuilding took from the cars."""

    net_file: Path
    #: turns closed to the cars: (from edge, to edge, from lane, to lane, curvature 1/m)
    excluded_turns: tuple[tuple, ...]
    #: seconds netconvert and the corner rebuilding took (0 when the cached copy was used)
    build_s: float


def _scale_tree(path: Path, f: float, default_width: float) -> None:
    tree = ET.parse(path)
    for el in tree.iter():
        for k, v in list(el.attrib.items()):
            if k in _SHAPE_ATTRS and v:
                pts = [tuple(float(c) * f for c in p.split(",")) for p in v.split()]
                el.set(k, " ".join(",".join(f"{c:.6f}" for c in p) for p in pts))
            elif (k in _LENGTH_ATTRS or k in _SPEED_ATTRS) and el.tag != "param" and not (
                    k == "offset" and el.tag in _TIME_OFFSET_TAGS):
                try:
                    x = float(v)
                except ValueError:
                    continue
                if x > 0 or k in ("x", "y", "z"):  # -1 means "default", keep it
                    el.set(k, f"{x * f:.6f}")
        if el.tag in ("edge", "lane", "type") and path.name.endswith((".edg.xml", ".typ.xml")):
            if el.tag != "lane" and float(el.get("width", "-1")) <= 0:
                el.set("width", f"{default_width * f:.6f}")
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def _clamp_node_radius(path: Path, radius: float, edges: Path | None = None, most: float | None = None) -> None:
    """Raise per-node junction radii of a scaled plain node file to at least ``radius``.

    With ``edges`` (the plain edge file), nodes without a radius of their own get
    ``_RADIUS_SHARE`` of their shortest road's length, between ``radius`` and ``most``.
    """
    tree = ET.parse(path)
    shortest: dict[str, float] = {}
    if edges is not None and most is not None:
        nodes = {el.get("id"): (float(el.get("x")), float(el.get("y"))) for el in tree.getroot().iter("node")}
        for e in ET.parse(edges).getroot().iter("edge"):
            a, b = nodes.get(e.get("from")), nodes.get(e.get("to"))
            if a is None or b is None:
                continue
            length = float(e.get("length", "-1"))
            if length <= 0:
                length = math.dist(a, b)
            for n in (e.get("from"), e.get("to")):
                shortest[n] = min(shortest.get(n, math.inf), length)
    for el in tree.getroot().iter("node"):
        r = el.get("radius")
        if r is not None and 0 <= float(r) < radius:
            el.set("radius", f"{radius:.6g}")
        elif r is None and el.get("id") in shortest:
            el.set("radius", f"{min(max(_RADIUS_SHARE * shortest[el.get('id')], radius), most):.6g}")
    tree.write(path, encoding="UTF-8", xml_declaration=True)


def _netconvert(args: list, output: Path, what: str) -> None:
    try:
        _tools.run("netconvert", args, output, what)
    except RuntimeError as exc:
        lines = [ln for ln in str(exc).splitlines()[1:] if ln.strip()]
        errors = [ln for ln in lines if ln.startswith("Error")] or lines or ["no output"]
        more = f" (and {len(errors) - 3} more errors)" if len(errors) > 3 else ""
        raise ScalingError(f"netconvert failed {what}: {' | '.join(errors[:3])}{more}") from None


def _cache_name(net: Path, scale: float, rebuild: bool) -> tuple[str, str]:
    recipe = f"{_SCALE_RECIPE} r={LAB_TURN_RADIUS}..{LAB_TURN_RADIUS_MAX} k={labscale.DRIVABLE_CURVATURE} " \
             f"rebuild={rebuild}"
    digest = hashlib.sha1(net.read_bytes() + recipe.encode()).hexdigest()[:12]
    return f"{net_stem(net)}_x{scale:.6g}_{digest}", digest


def scale_net(net: Path, scale: float, workdir: Path, *, rebuild: bool = True) -> ScaledNet:
    """A copy of ``net`` (plain or gzip) scaled by ``scale`` and, with ``rebuild``, its corners made
    drivable (see the module doc); cached in ``workdir``. Raises ScalingError if netconvert fails."""
    import time

    stem, _ = _cache_name(net, scale, rebuild)
    out = workdir / f"{stem}.net.xml"
    notes = workdir / f"{stem}.json"  # what the rebuilding excluded, for a cached copy's callers
    if out.exists() and notes.exists():
        return ScaledNet(out, tuple(tuple(t) for t in json.loads(notes.read_text())["excluded_turns"]), 0.0)
    t0 = time.perf_counter()
    workdir.mkdir(parents=True, exist_ok=True)
    excluded: list[tuple] = []
    what = f"scaling {net} by {scale:.6g}"
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        prefix = Path(tmp) / "plain"
        _netconvert(["-s", net, "--plain-output-prefix", prefix], Path(tmp) / "copy.net.xml", f"reading {net}")
        files = {s: Path(f"{prefix}{s}") for s in (".nod.xml", ".edg.xml", ".con.xml", ".tll.xml", ".typ.xml")}
        for p in files.values():
            if p.exists():
                _scale_tree(p, scale, default_width=3.2)
        args = ["-n", files[".nod.xml"], "-e", files[".edg.xml"], "-x", files[".con.xml"]]
        if files[".tll.xml"].exists():
            args += ["-i", files[".tll.xml"]]
        if files[".typ.xml"].exists():
            args += ["-t", files[".typ.xml"]]
        radius = min(max(4.0 * scale, LAB_TURN_RADIUS), LAB_TURN_RADIUS_MAX) if rebuild else 4.0 * scale
        args += ["--offset.disable-normalization", "true", "--precision", "6",
                 "--default.lanewidth", f"{3.2 * scale:.6g}",
                 # junction turns no tighter than the cars can drive (3/m), and no waiting points
                 # inside junctions, where a waiting car stands rotated across the lanes beside it
                 "--default.junctions.radius", f"{radius:.6g}",
                 "--junctions.internal-link-detail", "12",
                 "--default.connection.cont-pos", "0",
                 "--internal-junctions.vehicle-width", f"{1.8 * scale:.6g}",
                 # plain output writes every edge's own attributes, but not every type it names
                 # (OSM's highway.primary.tunnel): the names are labels then
                 "--ignore-errors.edge-type", "true",
                 "--no-warnings", "true"]
        tmp_out = Path(tmp) / out.name
        if rebuild:
            _clamp_node_radius(files[".nod.xml"], LAB_TURN_RADIUS, files[".edg.xml"], LAB_TURN_RADIUS_MAX)
            labscale.round_corners(files[".nod.xml"], files[".edg.xml"], LAB_TURN_RADIUS)
            args += ["--no-turnarounds", "true"]
            _netconvert(args, tmp_out, what)
            signals = labscale.signalled(files[".tll.xml"])
            excluded = labscale.shape_connections(tmp_out, files[".con.xml"], signalled_links=signals)
            for attempt in range(4):  # an exclusion can change its junction's other turns
                _netconvert(args, tmp_out, what)
                tight = labscale.tight_connections(tmp_out)
                if not tight or attempt == 3:
                    break
                excluded += tight
                tree = ET.parse(files[".con.xml"])
                labscale.exclude_connections(tree, tight, signals)
                tree.write(files[".con.xml"], encoding="UTF-8", xml_declaration=True)
            if tight:
                _log.warning("%s at scale %.6g: %d turn(s) still tighter than %.3g/m: %s", net.name, scale,
                             len(tight), labscale.DRIVABLE_CURVATURE,
                             named(f"{f}_{i}->{t}_{j} ({k:.1f}/m)" for f, t, i, j, k in tight))
        else:
            _netconvert(args, tmp_out, what)
        tmp_out.replace(out)
    excluded = sorted(excluded)
    cache.write_text(notes, json.dumps({"source": str(net), "scale": scale, "excluded_turns": excluded}))
    return ScaledNet(out, tuple(tuple(t) for t in excluded), time.perf_counter() - t0)


def warn_excluded(name: str, scale: float, excluded) -> None:
    if excluded:
        _log.warning("%s at scale %.6g: %d turn(s) tighter than %.3g/m taken from the cars (SUMO routes around "
                     "them): %s", name, scale, len(excluded), labscale.DRIVABLE_CURVATURE,
                     named(f"{f}_{i}->{t}_{j} ({k:.1f}/m)" for f, t, i, j, k in excluded))


def scale_additional(path: Path, scale: float, workdir: Path) -> Path:
    """A copy of additional file ``path`` with its lengths and speeds scaled (see the module doc),
    cached in ``workdir``; ``path`` itself at ``scale = 1``. Negative positions (counted from a
    lane's end) scale too."""
    if scale == 1.0:
        return path
    data = read_bytes(path, "additional file")
    digest = hashlib.sha1(data + f"{_SCALE_RECIPE} x{scale:.6g}".encode()).hexdigest()[:12]
    out = workdir / f"{path.name.removesuffix('.gz').removesuffix('.xml')}_x{scale:.6g}_{digest}.xml"
    if out.exists():
        return out
    tree = parse_xml(path, "additional file")
    for el in tree.iter():
        if el.tag == "param":
            continue
        for k, v in list(el.attrib.items()):
            if k in _SHAPE_ATTRS and v:
                try:
                    pts = [tuple(float(c) * scale for c in p.split(",")) for p in v.split()]
                except ValueError:
                    continue
                el.set(k, " ".join(",".join(f"{c:.6f}" for c in p) for p in pts))
                continue
            if el.tag == "vType":
                if k not in _VTYPE_ATTRS:
                    continue
            elif k not in _LENGTH_ATTRS and k not in _SPEED_ATTRS or (k == "offset" and el.tag in _TIME_OFFSET_TAGS):
                continue
            try:
                x = float(v)
            except ValueError:
                continue
            el.set(k, f"{x * scale:.6g}")
    with cache.building(out) as tmp:
        tree.write(tmp, encoding="UTF-8", xml_declaration=True)
    return out
