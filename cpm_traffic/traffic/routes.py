"""Fastest routes between the drivable edges of a net, read off scipy Dijkstra searches over SUMO's costs."""

from __future__ import annotations

from collections import OrderedDict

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

    Above ``MAX_EDGES`` edges the whole table would not fit (edges^2 entries), and findRoute costs
    more still (7.6 ms a call on grid:51x51, whose 10,000 cars detour ~850 times a simulated second
    while they are inserted). There a source's row of the table is searched when a route from it
    is first asked for (one scipy Dijkstra from that edge, the same row the whole table has) and
    the last ``ROWS`` rows asked for are kept: detours start from the few edges where cars wait.
    """

    MAX_EDGES = 6000  #: larger nets search rows on demand (the whole table is edges^2 entries: 72 MB at 6000)
    ROWS = 2048  #: rows kept above MAX_EDGES (an int16 row of 10,000 edges is 20 kB)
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
        self._dtype = np.int16 if n < 2**15 else np.int32
        self._known = np.array([e in own for e in self.edges])
        self._graph, self._dijkstra = graph, dijkstra
        self.pred = None  #: the whole table (MAX_EDGES edges or fewer), else rows in ``_rows``
        self._rows: OrderedDict[int, np.ndarray] = OrderedDict()
        if n > self.MAX_EDGES:
            return
        self.pred = np.empty((n, n), dtype=self._dtype)
        for a in range(0, n, self._CHUNK):
            self.pred[a:a + min(self._CHUNK, n - a)] = self._search(np.arange(a, min(n, a + self._CHUNK)))

    def _search(self, sources: np.ndarray) -> np.ndarray:
        """The predecessor rows of ``sources`` (-9999 where unreachable: fits int16)."""
        _, pred = self._dijkstra(self._graph, directed=True, indices=sources, return_predecessors=True)
        return pred.astype(self._dtype, copy=False)

    def _row(self, i: int) -> np.ndarray:
        if self.pred is not None:
            return self.pred[i]
        row = self._rows.get(i)
        if row is None:
            row = self._rows[i] = self._search(np.array([i]))[0]
            if len(self._rows) > self.ROWS:
                self._rows.popitem(last=False)
        else:
            self._rows.move_to_end(i)
        return row

    def route(self, a: str, b: str) -> tuple[str, ...] | None:
        """The fastest route from edge ``a`` to edge ``b`` (both included), () if there is none,
        None if either edge is not in the table (ask SUMO)."""
        i, j = self.index.get(a), self.index.get(b)
        if i is None or j is None or not (self._known[i] and self._known[j]):
            return None
        if i == j:
            return (a,)
        row, edges = self._row(i), self.edges
        out = [j]
        k = j
        while k != i:
            k = int(row[k])
            if k < 0:
                return ()
            out.append(k)
        return tuple(edges[k] for k in reversed(out))
