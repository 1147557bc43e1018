"""Fastest routes between every pair of drivable edges, read off one all-pairs search."""

from __future__ import annotations

import numpy as np

from cpm_traffic.traffic.provider import TrafficProvider


class FastestRoutes:
    """SUMO's fastest routes between the drivable edges of a net, from one all-pairs search.

    Why: ``simulation.findRoute`` is a Dijkstra over the whole net per call, and its cost grows
    with the net (0.24 ms a call on grid:16x16, 0.66-0.88 ms on grid:28x28): the detours and
    route extensions of a fleet made it the one term of the loop that grows with cars x net
    size. Here each connection's cost is SUMO's own (the router's route of the two edges, less
    the first one's), scipy's Dijkstra finds every pair once, and a route is read off the
    predecessor table in microseconds. The weights are those of the moment it is built: the
    world drops it when told the net's speeds or permissions changed (``network_changed``).
    """

    MAX_EDGES = 6000  #: larger nets keep findRoute (the table is edges^2 entries: 72 MB at 6000)
    _CHUNK = 256  #: sources per Dijkstra call (bounds the distance rows held at once)

    def __init__(self, provider: TrafficProvider, edges: list[str], vtype: str):
        from scipy.sparse import csr_matrix
        from scipy.sparse.csgraph import dijkstra

        self.edges = list(edges)
        self.index = {e: i for i, e in enumerate(self.edges)}
        n = len(self.edges)
        own = {}
        for e in self.edges:  # (a route's cost counts its first edge: a connection's cost is the rest)
            r = provider.find_route(e, e, vtype)
            if list(r.edges) == [e]:
                own[e] = r.travel_time
        src, dst, w = [], [], []
        for e in self.edges:
            if e not in own:
                continue
            for f in sorted(provider.successor_edges(e) & own.keys()):
                r = provider.find_route(e, f, vtype)
                if list(r.edges) == [e, f]:
                    src.append(self.index[e])
                    dst.append(self.index[f])
                    w.append(max(r.travel_time - own[e], 1e-12))  # (csgraph drops explicit zeros)
        graph = csr_matrix((w, (src, dst)), shape=(n, n))
        dtype = np.int16 if n < 2**15 else np.int32
        self.pred = np.empty((n, n), dtype=dtype)
        for a in range(0, n, self._CHUNK):
            _, pred = dijkstra(graph, directed=True, indices=np.arange(a, min(n, a + self._CHUNK)),
                               return_predecessors=True)
            self.pred[a:a + pred.shape[0]] = pred  # (-9999 where unreachable: fits int16)
        self._known = np.array([e in own for e in self.edges])

    def route(self, a: str, b: str) -> tuple[str, ...] | None:
        """The fastest route from edge ``a`` to edge ``b`` (both included), () if there is none,
        None if either edge is not in the table (ask SUMO)."""
        i, j = self.index.get(a), self.index.get(b)
        if i is None or j is None or not (self._known[i] and self._known[j]):
            return None
        if i == j:
            return (a,)
        row, edges = self.pred[i], self.edges
        out = [j]
        k = j
        while k != i:
            k = int(row[k])
            if k < 0:
                return ()
            out.append(k)
        return tuple(edges[k] for k in reversed(out))
