"""Which part of a network the cars can drive, and whether they can drive it forever.

A car needs a closed road system: from every edge it starts on it must reach every
destination and come back (routes are extended as the run goes on). That is the
largest strongly connected component of the edge graph restricted to the car class:
edges with a lane the class may use, joined by the connections the class may take
(lanes and connections other classes keep, such as sidewalks, bike lanes, rail or
turns excluded at lab scale, are left out by their permissions). The rest of the
drivable edges are unreachable for a car, or dead ends it could not leave; they are
reported by name.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from cpm_traffic.network.errors import DisconnectedNetworkError, NoDrivableLaneError

__all__ = ["CAR_CLASS", "CAR_LENGTH", "CAR_MIN_GAP", "Drivable", "drivable_part", "start_places"]

CAR_CLASS = "passenger"  #: SUMO vehicle class of the controlled cars and, by default, the background
CAR_LENGTH = 0.22  #: m, a CPM Lab car (traffic.world.VehicleType's default)
CAR_MIN_GAP = 0.15  #: m, standstill gap between two cars (traffic.world.VehicleType's default)


@dataclass(frozen=True)
class Drivable:
    """The car-drivable part of a network."""

    #: ids of the edges with a lane the car class may use
    edges: tuple[str, ...]
    #: the largest strongly connected set of them: where a car can drive forever; on an open net
    #: (``closed`` false: a single junction, a corridor) the largest weakly connected set instead
    connected: frozenset[str]
    #: whether ``connected`` holds a closed loop
    closed: bool
    #: drivable edges outside ``connected``, sorted
    unreachable: tuple[str, ...]
    #: lanes the car class may use, and all lanes (internal ones excluded)
    car_lanes: int
    lanes: int
    #: start places at rest at the lab's spacing over ``connected``
    capacity: int

    @property
    def connected_share(self) -> float:
        return len(self.connected) / len(self.edges) if self.edges else 0.0


def start_places(length: float, car_length: float = CAR_LENGTH, min_gap: float = CAR_MIN_GAP) -> int:
    """Cars that stand on a lane of ``length`` m, as traffic.world's start places count them."""
    spacing = car_length + min_gap + 0.05
    return max(1, int((length + min_gap) // spacing))


def drivable_part(net_file: Path, net=None, vclass: str = CAR_CLASS) -> Drivable:
    """The car-drivable part of ``net_file`` (read with sumolib unless ``net`` is given).

    Raises NoDrivableLaneError if no lane allows ``vclass`` and DisconnectedNetworkError
    if no drivable edge leads to another (nothing to drive beyond one edge).
    """
    import sumolib
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components

    if net is None:
        net = sumolib.net.readNet(str(net_file))
    lanes = car_lanes = 0
    edges = []
    for e in net.getEdges(withInternal=False):
        if e.getFunction() in ("internal", "walkingarea", "crossing"):
            continue
        ok = [ln.allows(vclass) for ln in e.getLanes()]
        lanes += len(ok)
        car_lanes += sum(ok)
        if any(ok):
            edges.append(e.getID())
    edges.sort()
    if not edges:
        raise NoDrivableLaneError(f"{net_file} has no lane a car ({vclass}) may drive on ({lanes} lanes, "
                                  "all for other vehicle classes)")
    index = {e: i for i, e in enumerate(edges)}
    src, dst = [], []
    for e in edges:
        for ln in net.getEdge(e).getLanes():
            if not ln.allows(vclass):
                continue
            for c in ln.getOutgoing():
                to = c.getTo().getID()
                if to in index and c.allows(vclass) and c.getToLane().allows(vclass):
                    src.append(index[e])
                    dst.append(index[to])
    graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(len(edges), len(edges)))
    _, label = connected_components(graph, directed=True, connection="strong")
    sizes = np.bincount(label)
    biggest = int(sizes.argmax())
    closed = bool(sizes[biggest] >= 2 or any(s == d for s, d in zip(src, dst)))
    if not closed:
        if not any(s != d for s, d in zip(src, dst)):
            raise DisconnectedNetworkError(f"{net_file}: none of its {len(edges)} car-drivable edges leads to another "
                                           "(no connection a car may take)")
        _, label = connected_components(graph, directed=True, connection="weak")
        biggest = int(np.bincount(label).argmax())
    connected = frozenset(e for e, lab in zip(edges, label) if lab == biggest)
    capacity = sum(start_places(net.getEdge(e).getLane(0).getLength()) for e in sorted(connected))
    return Drivable(edges=tuple(edges), connected=connected, closed=closed,
                    unreachable=tuple(e for e in edges if e not in connected),
                    car_lanes=car_lanes, lanes=lanes, capacity=capacity)


def named(items, most: int = 20) -> str:
    """``a, b, c`` for at most ``most`` items, then ``and N more``."""
    items = list(items)
    text = ", ".join(items[:most])
    return text + (f" and {len(items) - most} more" if len(items) > most else "")
