"""``cpm-traffic net-info NET``: what a network holds and what the cars get of it at lab scale."""

from __future__ import annotations

from collections import Counter
from pathlib import Path

from cpm_traffic.network.connectivity import CAR_CLASS, drivable_part, named

__all__ = ["describe"]


def _lane_kinds(net) -> Counter:
    kinds = Counter()
    for e in net.getEdges(withInternal=False):
        for ln in e.getLanes():
            allowed = ln._allowed if hasattr(ln, "_allowed") else set()
            if ln.allows(CAR_CLASS):
                kinds["car"] += 1
            elif allowed <= {"pedestrian", "wheelchair"}:
                kinds["sidewalk"] += 1
            elif "bicycle" in allowed and not allowed & {"bus", "truck", "tram", "rail"}:
                kinds["bike"] += 1
            elif allowed & {"tram", "rail", "rail_urban", "rail_electric", "rail_fast", "subway", "light_rail"}:
                kinds["rail"] += 1
            elif allowed & {"bus", "taxi", "coach"}:
                kinds["bus/taxi"] += 1
            else:
                kinds["other"] += 1
    return kinds


def describe(spec: str, scale: float, workdir: Path | None = None) -> str:
    """Lines describing ``spec`` (a net, a .sumocfg, cpm_lab, grid:RxC) and its scaled copy."""
    import sumolib

    from cpm_traffic.network import NETWORKS_DIR, resolve_network  # noqa: F401 (package import order)
    from cpm_traffic.network.netfile import check_net

    res = resolve_network(spec, scale=scale, workdir=workdir, connectivity=False)
    src_file = res.source if res.source is not None and not res.source.name.endswith(("sumocfg", ".cfg")) else None
    lines = [f"network {res.name} ({spec}) at scale {scale:.6g}: {res.net_file}"]
    if res.route_files:
        lines.append(f"route files (background demand): {', '.join(p.name for p in res.route_files)}")
    if res.additional_files:
        lines.append(f"additional files: {', '.join(p.name for p in res.additional_files)}")
    check_net(res.net_file)
    net = sumolib.net.readNet(str(res.net_file))
    kinds = _lane_kinds(net)
    total = sum(kinds.values())
    lines.append(f"lanes: {total} ({', '.join(f'{v} {k}' for k, v in kinds.most_common())}); "
                 f"edges: {len(net.getEdges(withInternal=False))}")
    junctions = Counter(n.getType() for n in net.getNodes() if n.getType() != "internal")
    lines.append(f"junctions: {sum(junctions.values())} ({', '.join(f'{v} {k}' for k, v in junctions.most_common())})")
    tls = net.getTrafficLights()
    links = sum(len(t.getLinks()) for t in tls)
    lines.append(f"traffic lights: {len(tls)} with {links} controlled links")
    part = drivable_part(res.net_file, net=net)
    lines.append(f"drivable by the cars: {part.car_lanes} lanes on {len(part.edges)} edges; largest "
                 f"{'strongly' if part.closed else 'weakly (no closed loop)'} connected part {len(part.connected)} "
                 f"edges ({100 * part.connected_share:.0f} %)")
    if part.unreachable:
        lines.append(f"outside it: {named(part.unreachable)}")
    if res.excluded_turns:
        lines.append(f"scaling closes {len(res.excluded_turns)} turn(s) tighter than the cars can drive: "
                     + named(f"{f}_{i}->{t}_{j} ({k:.1f}/m)" for f, t, i, j, k in res.excluded_turns))
    elif src_file is not None or scale != 1.0:
        lines.append("scaling closes no turn")
    lines.append(f"cars that fit at rest (0.22 m cars, 0.15 m gaps): {part.capacity}")
    return "\n".join(lines)
