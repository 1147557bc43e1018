"""Finding, generating and scaling the SUMO networks the fleet drives on.

``resolve_network(spec)`` accepts

* ``"cpm_lab"``: the CPM Lab map converted from CommonRoad, committed in
  ``cpm_traffic/network/data/cpm_lab/`` (see its README for how it was made);
* ``"grid:ROWSxCOLS"``: a lab-scale block grid (:mod:`.grid`), generated into
  ``workdir`` once and reused;
* a path to a ``.net.xml``, or to a ``.sumocfg`` (its net-file and
  route-files are used).

``scale`` maps a full-size network to lab size: coordinates, lane widths,
junction radii and speed limits are all multiplied by it, so travel times
stay the same while the cars see a miniature road. A 1:18 lab is
``scale=1/18``: a 13.9 m/s (50 km/h) urban road becomes 0.77 m/s and a
3.2 m lane 0.18 m. The scaled copy is written (netconvert plain output ->
scaled -> netconvert) into ``workdir``, named by a hash of the source, so it
is built once.
"""

from __future__ import annotations

import hashlib
import logging
import math
import re
import tempfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from importlib import resources
from pathlib import Path

from cpm_traffic.network import _tools, labscale

_log = logging.getLogger(__name__)

__all__ = ["NetworkSpec", "NetworkError", "resolve_network", "NETWORKS_DIR", "CPM_LAB_NET"]

#: The networks shipped with the package (package data, so a wheel install has them too).
NETWORKS_DIR = Path(str(resources.files("cpm_traffic.network") / "data"))
CPM_LAB_NET = NETWORKS_DIR / "cpm_lab" / "cpm_lab.net.xml"
_GRID = re.compile(r"grid:(\d+)x(\d+)$")


class NetworkError(ValueError):
    """A network spec that cannot be used; the message names the file and the reason."""


@dataclass(frozen=True)
class NetworkSpec:
    """A ready-to-load network: what ``sumo -n ... -r ...`` needs, plus its lab scale."""

    net_file: Path
    route_files: tuple[Path, ...]
    scale: float
    name: str


def default_workdir() -> Path:
    return Path(tempfile.gettempdir()) / "cpm_traffic_networks"


def resolve_network(spec: str, *, scale: float = 1.0, workdir: Path | None = None) -> NetworkSpec:
    """Turn a network spec (see module doc) into files SUMO can load; raise NetworkError if unusable."""
    if not (scale > 0):
        raise NetworkError(f"scale must be > 0, got {scale}")
    workdir = Path(workdir) if workdir is not None else default_workdir()
    routes: tuple[Path, ...] = ()
    m = _GRID.match(spec)
    if spec == "cpm_lab":
        net, name = CPM_LAB_NET, "cpm_lab"
        if not net.exists():
            raise NetworkError(f"committed CPM Lab network missing: {net}")
    elif m:
        from cpm_traffic.network.grid import generate_grid

        rows, cols = int(m.group(1)), int(m.group(2))
        name = f"grid_{rows}x{cols}"
        net = workdir / f"{name}.net.xml"
        if not net.exists():
            workdir.mkdir(parents=True, exist_ok=True)
            tmp = net.with_suffix(".tmp.xml")
            try:
                generate_grid(tmp, rows, cols)
            except ValueError as exc:
                raise NetworkError(f"{spec}: {exc}") from exc
            tmp.replace(net)  # atomic: parallel runs never see half a file
    elif spec.startswith("grid:"):
        raise NetworkError(f"bad grid spec {spec!r}: expected grid:ROWSxCOLS, e.g. grid:12x12")
    else:
        path = Path(spec).expanduser()
        if not path.exists():
            raise NetworkError(f"network file not found: {path}")
        if path.suffix == ".sumocfg" or spec.endswith(".sumocfg"):
            net, routes = _read_sumocfg(path)
        else:
            net = path
        name = net.name.removesuffix(".gz").removesuffix(".xml").removesuffix(".net")
    _check_net(net)
    if scale != 1.0:
        net = _scaled(net, scale, workdir)
    return NetworkSpec(net_file=net.resolve(), route_files=tuple(r.resolve() for r in routes), scale=scale, name=name)


def _parse(path: Path, what: str) -> ET.Element:
    try:
        return ET.parse(path).getroot()
    except ET.ParseError as exc:
        raise NetworkError(f"{what} {path} is not valid XML: {exc}") from exc
    except OSError as exc:
        raise NetworkError(f"cannot read {what} {path}: {exc}") from exc


def _read_sumocfg(cfg: Path) -> tuple[Path, tuple[Path, ...]]:
    root = _parse(cfg, "SUMO config")
    if root.tag != "configuration" and root.tag != "sumoConfiguration":
        raise NetworkError(f"SUMO config {cfg}: root element is <{root.tag}>, expected <configuration>")
    netel = root.find(".//net-file")
    if netel is None or not netel.get("value"):
        raise NetworkError(f"SUMO config {cfg} has no <net-file value=...>")
    net = (cfg.parent / netel.get("value")).resolve()
    if not net.exists():
        raise NetworkError(f"network file not found: {net} (net-file of {cfg})")
    routes = []
    rel = root.find(".//route-files")
    if rel is not None and rel.get("value"):
        for r in re.split(r"[,\s]+", rel.get("value").strip()):
            rp = (cfg.parent / r).resolve()
            if not rp.exists():
                raise NetworkError(f"route file not found: {rp} (route-files of {cfg})")
            routes.append(rp)
    return net, tuple(routes)


def _check_net(net: Path) -> None:
    root = _parse(net, "network")
    if root.tag != "net":
        raise NetworkError(f"{net} is not a SUMO network: root element is <{root.tag}>, expected <net>")
    drivable = [e for e in root.iter("edge") if e.get("function") not in ("internal", "walkingarea", "crossing")
                and e.find("lane") is not None]
    if not drivable:
        raise NetworkError(f"{net} has no drivable edges")


# attributes that are lengths (scaled) or speeds (scaled) in netconvert's plain XML
_LENGTH_ATTRS = {"x", "y", "z", "width", "length", "radius", "endOffset", "contPos", "visibility",
                 "startPos", "endPos", "pos", "offset"}
_SHAPE_ATTRS = {"shape", "customShape", "outlineShape"}
_SPEED_ATTRS = {"speed"}


def _scale_tree(path: Path, f: float, default_width: float) -> None:
    tree = ET.parse(path)
    for el in tree.iter():
        for k, v in list(el.attrib.items()):
            if k in _SHAPE_ATTRS and v:
                pts = [tuple(float(c) * f for c in p.split(",")) for p in v.split()]
                el.set(k, " ".join(",".join(f"{c:.6f}" for c in p) for p in pts))
            elif (k in _LENGTH_ATTRS or k in _SPEED_ATTRS) and el.tag != "param":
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


LAB_TURN_RADIUS = 0.45  #: m; with the lane offsets it keeps junction turns below 3/m
#: m; junctions whose roads are long enough get up to this radius: their right turns (the tightest)
#: then fit arcs below labscale.DRIVABLE_CURVATURE (at 0.45 m netgenerate's spider and random nets
#: lose 35 and 37 right turns to the check, at 0.75 m 0 and 6), while short blocks keep room
LAB_TURN_RADIUS_MAX = 0.75
_RADIUS_SHARE = 0.25  #: the most of its shortest road a junction's radius may take
#: part of the cache key of scaled nets
_SCALE_RECIPE = "v3: lab turn radius by road length, no internal junctions, bends rounded, arc turns, " \
                "tight turns deleted"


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


def _scaled(net: Path, scale: float, workdir: Path) -> Path:
    """A copy of ``net`` with all lengths and speeds multiplied by ``scale`` (cached in workdir).

    Scaled down (``scale < 1``), the corners netconvert leaves sharp are made drivable
    (:mod:`.labscale`): bends at two-road nodes and inside edges become arcs, every
    turn becomes a circular arc, and turns that stay tighter than the cars can drive
    (turnarounds, sharp turns) are deleted with a warning naming them, so that SUMO
    routes around them.
    """
    recipe = f"{_SCALE_RECIPE} r={LAB_TURN_RADIUS}..{LAB_TURN_RADIUS_MAX} k={labscale.DRIVABLE_CURVATURE}"
    digest = hashlib.sha1(net.read_bytes() + recipe.encode()).hexdigest()[:12]
    out = workdir / f"{net.name.removesuffix('.net.xml')}_x{scale:.6g}_{digest}.net.xml"
    if out.exists():
        return out
    workdir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=workdir) as tmp:
        prefix = Path(tmp) / "plain"
        _tools.run("netconvert", ["-s", net, "--plain-output-prefix", prefix], Path(tmp) / "copy.net.xml", str(net))
        files = {s: Path(f"{prefix}{s}") for s in (".nod.xml", ".edg.xml", ".con.xml", ".tll.xml", ".typ.xml")}
        for p in files.values():
            if p.exists():
                _scale_tree(p, scale, default_width=3.2)
        args = ["-n", files[".nod.xml"], "-e", files[".edg.xml"], "-x", files[".con.xml"]]
        if files[".tll.xml"].exists():
            args += ["-i", files[".tll.xml"]]
        if files[".typ.xml"].exists():
            args += ["-t", files[".typ.xml"]]
        args += ["--offset.disable-normalization", "true", "--precision", "6",
                 "--default.lanewidth", f"{3.2 * scale:.6g}",
                 # junction turns no tighter than the cars can drive (3/m), and no waiting points
                 # inside junctions, where a waiting car stands rotated across the lanes beside it
                 "--default.junctions.radius", f"{max(4.0 * scale, LAB_TURN_RADIUS) if scale < 1 else 4.0 * scale:.6g}",
                 "--junctions.internal-link-detail", "12",
                 "--default.connection.cont-pos", "0",
                 "--internal-junctions.vehicle-width", f"{1.8 * scale:.6g}",
                 "--no-warnings", "true"]
        tmp_out = Path(tmp) / out.name
        if scale < 1:
            _clamp_node_radius(files[".nod.xml"], LAB_TURN_RADIUS, files[".edg.xml"], LAB_TURN_RADIUS_MAX)
            labscale.round_corners(files[".nod.xml"], files[".edg.xml"], LAB_TURN_RADIUS)
            # netconvert guesses the connections of an edge left with none: no turnarounds then
            args += ["--no-turnarounds", "true"]
            _tools.run("netconvert", args, tmp_out, f"scaling {net} by {scale}")
            deleted = labscale.shape_connections(tmp_out, files[".con.xml"])
            for attempt in range(4):  # a deletion can change its junction's other turns
                _tools.run("netconvert", args, tmp_out, f"scaling {net} by {scale}")
                tight = labscale.tight_connections(tmp_out)
                if not tight or attempt == 3:
                    break
                deleted += tight
                tree = ET.parse(files[".con.xml"])
                labscale.delete_connections(tree, tight)
                tree.write(files[".con.xml"], encoding="UTF-8", xml_declaration=True)
            if tight:
                _log.warning("%s at scale %.6g: %d turn(s) still tighter than %.3g/m: %s", net.name, scale,
                             len(tight), labscale.DRIVABLE_CURVATURE,
                             ", ".join(f"{f}_{i}->{t}_{j} ({k:.1f}/m)" for f, t, i, j, k in tight))
            if deleted:
                _log.warning("%s at scale %.6g: %d turn(s) tighter than %.3g/m deleted (SUMO routes around them): %s",
                             net.name, scale, len(deleted), labscale.DRIVABLE_CURVATURE,
                             ", ".join(f"{f}_{i}->{t}_{j} ({k:.1f}/m)" for f, t, i, j, k in sorted(deleted)))
        else:
            _tools.run("netconvert", args, tmp_out, f"scaling {net} by {scale}")
        tmp_out.replace(out)
    return out
