"""Lab-scale grid networks for large simulated fleets.

A grid of square blocks (default 2 m, a little over the CPM Lab's 1.5 m loops) with
two-way roads of 0.15 m lanes, built by netconvert from plain XML so that the
same parameters always give the same bytes (cacheable, diffable).

Why not plain ``netgenerate --grid``: its corner nodes get sharp turns
regardless of ``--default.junctions.radius`` and its Bezier turns are tighter
than the radius suggests. The 1:18 cars cannot follow more than about 3/m, so
here the four outer corners are explicit arcs (no junction) and every
junction gets a turning radius large enough that internal lanes stay below
``MAX_CURVATURE`` (checked by ``tests/test_network.py``).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

from cpm_traffic.network import _tools

__all__ = ["generate_grid", "MAX_CURVATURE", "fleet_capacity"]

MAX_CURVATURE = 3.0  # 1/m the cars can follow (cpm_lab_reference.md section 6)


def _node(r: int, c: int) -> str:
    return f"n{r}_{c}"


def fleet_capacity(rows: int, cols: int, block: float = 2.0, lanes: int = 1, gap: float = 0.5) -> int:
    """Cars that fit at one car per ``gap`` metres of lane (rough sizing aid)."""
    lane_m = 2 * lanes * block * (rows * (cols + 1) + cols * (rows + 1))
    return int(lane_m / gap)


def generate_grid(
    path: str | Path,
    rows: int,
    cols: int,
    block: float = 2.0,
    lanes: int = 1,
    speed: float = 1.0,
    lane_width: float = 0.15,
    radius: float | None = None,
    seed: int = 42,
) -> Path:
    """Write a ``rows`` x ``cols`` block grid to ``path`` (a .net.xml) and return it.

    ``radius`` is the junction turning radius (m); by default it grows with
    the road width so the right turn (the tightest) stays below 3/m.
    """
    if rows < 2 or cols < 2:  # the four corners are arcs, so a side needs an inner node
        raise ValueError(f"grid needs at least 2x2 blocks, got {rows}x{cols}")
    if lanes < 1:
        raise ValueError(f"lanes must be >= 1, got {lanes}")
    road = 2 * lanes * lane_width
    if radius is None:
        radius = 0.4 + 0.15 * lanes
    if block < 2 * radius + road + 0.2:
        raise ValueError(f"block {block} m too short for turning radius {radius} m and road width {road} m")
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    corners = {(0, 0), (0, cols), (rows, 0), (rows, cols)}
    arc_r = radius + road  # corner arcs: at least as gentle as the junctions
    with tempfile.TemporaryDirectory() as tmp:
        nod, edg = Path(tmp) / "grid.nod.xml", Path(tmp) / "grid.edg.xml"
        with open(nod, "w") as f:
            f.write("<nodes>\n")
            for r in range(rows + 1):
                for c in range(cols + 1):
                    if (r, c) not in corners:
                        f.write(f'  <node id="{_node(r, c)}" x="{c * block:.6f}" y="{r * block:.6f}" type="priority"/>\n')
            f.write("</nodes>\n")
        edges = []
        for r in range(rows + 1):
            for c in range(cols + 1):
                if (r, c) in corners:
                    continue
                if c < cols and (r, c + 1) not in corners:
                    edges.append((_node(r, c), _node(r, c + 1), None))
                if r < rows and (r + 1, c) not in corners:
                    edges.append((_node(r, c), _node(r + 1, c), None))
        # the corners: one curved edge pair per corner
        for (r, c) in sorted(corners):
            dr = 1 if r == 0 else -1
            dc = 1 if c == 0 else -1
            a, b = (r, c + dc), (r + dr, c)
            cx, cy = c * block, r * block
            ox, oy = cx + dc * arc_r, cy + dr * arc_r  # arc centre, inside the block
            pts = []
            for k in range(13):
                t = k / 12 * math.pi / 2
                # from the point on the horizontal road to the point on the vertical one
                pts.append((ox - dc * arc_r * math.sin(t), oy - dr * arc_r * math.cos(t)))
            shape = [(a[1] * block, a[0] * block)] + pts + [(b[1] * block, b[0] * block)]
            edges.append((_node(*a), _node(*b), shape))
        with open(edg, "w") as f:
            f.write("<edges>\n")
            for u, v, shape in edges:
                for frm, to, shp in ((u, v, shape), (v, u, shape[::-1] if shape else None)):
                    s = f' shape="{" ".join(f"{x:.6f},{y:.6f}" for x, y in shp)}"' if shp else ""
                    f.write(f'  <edge id="{frm}_{to}" from="{frm}" to="{to}" numLanes="{lanes}" '
                            f'speed="{speed:.6g}" width="{lane_width:.6g}"{s}/>\n')
            f.write("</edges>\n")
        _tools.run("netconvert", [
            "-n", nod, "-e", edg,
            "--offset.disable-normalization", "true",
            "--no-turnarounds", "true",
            "--default.junctions.radius", f"{radius:.6g}",
            "--junctions.corner-detail", "10",
            "--junctions.internal-link-detail", "12",
            "--junctions.limit-turn-speed", "-1",
            "--internal-junctions.vehicle-width", "0.12",
            # no waiting points inside junctions: a 0.22 m car waiting mid-turn stands rotated
            # across the neighbouring lanes of a lab-scale junction (cars wait at the stop line)
            "--default.connection.cont-pos", "0",
            "--default.lanewidth", f"{lane_width:.6g}",
            "--precision", "6",
            "--seed", str(seed),
            "--no-warnings", "true",
        ], path, f"grid {rows}x{cols}")
    return path
