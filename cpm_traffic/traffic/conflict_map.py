"""Geometric conflicts between the lanes of a network, point by point (the intersection manager's space).

Every lane (internal junction lanes and port edges) is sampled every ``spacing`` metres. Two
points on different lanes *conflict* when they are closer than ``conflict_distance`` (car width
plus margin, plus how far a turned car's corner reaches and how far driven paths may lie off the
lane shapes) and are not simply one after the other on a path (a point reachable from the other
within ``follow_distance`` along the lanes: car following keeps those apart). Crossings, merges,
diverges and the lab map's X lanes all become conflicts, whatever netconvert marked as foes.
The table is built from shapes, lengths and successors alone: no simulation is needed.
"""

from __future__ import annotations

import itertools

import numpy as np
from scipy.spatial import cKDTree

from cpm_traffic.kernels.conflicts import _bound, _conflict_kernel, _pair

__all__ = ["ConflictMap", "HALF_LENGTH"]

HALF_LENGTH = 0.11  #: m, half a CPM car's length (how far its corner reaches past its side when turned)
_POINT_BLOCK = 4096  #: points whose neighbours are found at once while building a ConflictMap (bounds its temporaries)


class ConflictMap:
    """Geometric conflicts between points of different lanes (see module docstring)."""

    def __init__(self, shapes: dict[str, np.ndarray], lengths: dict[str, float],
                 successors: dict[str, list[str]], *, conflict_distance: float = 0.125,
                 follow_distance: float = 0.35, spacing: float = 0.02, slack: dict[str, float] | None = None,
                 heading_reach: float = HALF_LENGTH):
        self.lanes = sorted(shapes)
        self.lengths = {l: float(lengths[l]) for l in self.lanes}
        self.successors = {l: sorted(set(successors.get(l, []))) for l in self.lanes}
        pts, lane_idx, pos, heading, counts_per_lane = [], [], [], [], []
        for k, l in enumerate(self.lanes):
            shape = np.asarray(shapes[l], dtype=float)
            seg = np.hypot(*np.diff(shape, axis=0).T)
            s = np.concatenate([[0.0], np.cumsum(seg)])
            total = s[-1] if s[-1] > 0 else 1.0
            n = max(2, int(np.ceil(total / spacing)) + 1)
            t = np.linspace(0.0, total, n)
            xy = np.column_stack([np.interp(t, s, shape[:, 0]), np.interp(t, s, shape[:, 1])])
            pts.append(xy)
            d = np.gradient(xy, axis=0) if n > 1 else np.zeros_like(xy)
            heading.append(np.arctan2(d[:, 1], d[:, 0]))
            lane_idx.append(np.full(n, k))
            counts_per_lane.append(n)
            pos.append(t * self.lengths[l] / total)  # lane positions (SUMO length may differ from shape)
        pts, lane_idx, heading = np.vstack(pts), np.concatenate(lane_idx), np.concatenate(heading)
        # positions in the table as float32 (a micrometre at 10 m)
        pos = np.concatenate(pos).astype(np.float32)
        # slack: how far the paths cars drive may lie from a lane's shape (smoothing cuts corners)
        lane_slack = np.array([float((slack or {}).get(l, 0.0)) for l in self.lanes])
        point_slack = lane_slack[lane_idx]
        # two cars side by side at a heading difference: the corner of one reaches
        # heading_reach x |sin| further towards the other than its side does
        radius = conflict_distance + heading_reach + 2 * lane_slack.max(initial=0.0)
        tree = cKDTree(pts)
        reach = {l: self._reach(l, follow_distance) for l in self.lanes}
        # Vectorised over the point pairs (the same decisions as ``_follows`` pair by pair), a
        # block of points at a time, each block's conflicts kept as runs (below): lane pairs as
        # codes a * L + b, reach offsets looked up by code.
        n_lanes = len(self.lanes)
        index = {l: k for k, l in enumerate(self.lanes)}
        r_code = np.array([index[a] * n_lanes + index[b] for a in self.lanes for b in reach[a]], dtype=np.int64)
        r_off = np.array([off for a in self.lanes for off in reach[a].values()], dtype=float)
        order = np.argsort(r_code, kind="stable")
        r_code, r_off = r_code[order], r_off[order]

        def follows(code, s_from, s_to):  # _follows: b reachable from a with off + sb - sa in [-1e-6, limit]
            if not r_code.size:
                return np.zeros(code.shape, dtype=bool)
            k = np.minimum(np.searchsorted(r_code, code), r_code.size - 1)
            d = r_off[k] + s_to - s_from
            return (r_code[k] == code) & (-1e-6 <= d) & (d <= follow_distance)

        def point_pairs():  # (i, j) within radius, both orders: a block of points i at a time, so
            # that the pair list never exists whole; j ascending for each i (the runs below need it)
            for c0 in range(0, len(pts), _POINT_BLOCK):
                nb = tree.query_ball_point(pts[c0 : c0 + _POINT_BLOCK], radius, return_sorted=True)
                counts = np.fromiter((len(x) for x in nb), dtype=np.int64, count=len(nb))
                j = np.fromiter(itertools.chain.from_iterable(nb), dtype=np.int64, count=int(counts.sum()))
                i = np.repeat(np.arange(c0, c0 + len(nb), dtype=np.int64), counts)
                yield i, j

        kept = []
        for i, j in point_pairs():
            m = lane_idx[i] != lane_idx[j]
            i, j = i[m], j[m]
            if lane_slack.any() or heading_reach:
                lo, hi = np.minimum(i, j), np.maximum(i, j)  # the pair's test in one order for both directions
                d = np.hypot(*(pts[lo] - pts[hi]).T)
                m = d <= conflict_distance + point_slack[lo] + point_slack[hi] \
                    + heading_reach * np.abs(np.sin(heading[lo] - heading[hi]))
                i, j = i[m], j[m]
            la, lb = lane_idx[i].astype(np.int64), lane_idx[j].astype(np.int64)
            sa, sb = pos[i], pos[j]
            m = ~(follows(la * n_lanes + lb, sa, sb) | follows(lb * n_lanes + la, sb, sa))
            i, j = i[m], j[m]
            if not i.size:
                continue
            # runs: the points j of one lane that conflict with point i, one after the other
            new = np.ones(i.size, dtype=bool)
            new[1:] = (i[1:] != i[:-1]) | (j[1:] != j[:-1] + 1) | (lane_idx[j[1:]] != lane_idx[j[:-1]])
            first = np.flatnonzero(new)
            last = np.r_[first[1:] - 1, i.size - 1].astype(np.int64)
            i, j0, j1 = i[first], j[first], j[last]
            kept.append((lane_idx[i].astype(np.int64) * n_lanes + lane_idx[j0],
                         np.column_stack([pos[i], pos[j0], pos[j1]])))
        del tree
        code = np.concatenate([c for c, _ in kept]) if kept else np.zeros(0, np.int64)
        runs = np.concatenate([r for _, r in kept]) if kept else np.zeros((0, 3), np.float32)
        del kept
        # One table in CSR form, no object per lane pair (60 000 at grid:28x28): the runs sorted by
        # lane pair code a * L + b (then the point on a), the codes present and where their runs start.
        order = np.argsort(code, kind="stable")
        code, self._table = code[order], runs[order]
        del runs, order
        first = np.flatnonzero(np.r_[True, code[1:] != code[:-1]]) if code.size else np.zeros(0, np.int64)
        self._codes = code[first]  #: lane pair codes with conflicts, ascending
        self._starts = np.r_[first, code.size].astype(np.int64)  #: their runs: _table[_starts[k]:_starts[k + 1]]
        del code
        #: rows of _table: (position of a point on lane a, first and last position of a run of
        #: consecutive points of lane b it conflicts with), float32
        self._index = index
        self._n_lanes = n_lanes
        self._pos = pos  #: float32 positions of every lane's points, lane after lane
        self._lane_starts = np.r_[0, np.cumsum(counts_per_lane)].astype(np.int64)
        self.partners: dict[str, list[str]] = {}
        for c in self._codes.tolist():  # ascending codes: partners in lane (name) order
            self.partners.setdefault(self.lanes[c // n_lanes], []).append(self.lanes[c % n_lanes])

    def positions(self, lane: str) -> np.ndarray:
        """The float32 positions of ``lane``'s points (the table's positions on it)."""
        k = self._index[lane]
        return self._pos[self._lane_starts[k] : self._lane_starts[k + 1]]

    def lane_pairs(self) -> list[tuple[str, str]]:
        """The (lane a, lane b) pairs with conflicts (both orders), sorted."""
        n = self._n_lanes
        return [(self.lanes[c // n], self.lanes[c % n]) for c in self._codes.tolist()]

    def runs(self, a: str, b: str) -> np.ndarray:
        """(n, 3) float32 rows of lane pair (a, b): a point of a, the first and last point of a run of
        consecutive points of b it conflicts with (positions along the lanes); n = 0 without conflicts."""
        ka, kb = self._index.get(a), self._index.get(b)
        k = -1 if ka is None or kb is None else _pair(self._codes, ka * self._n_lanes + kb)
        return self._table[self._starts[k] : self._starts[k + 1]] if k >= 0 else self._table[:0]

    def _reach(self, lane: str, limit: float) -> dict[str, float]:
        """Lanes reachable from ``lane`` (offset of their start from ``lane``'s start), within ``limit`` of its end."""
        out: dict[str, float] = {}
        frontier = [(s, self.lengths[lane]) for s in self.successors[lane]]
        while frontier:
            l, off = frontier.pop()
            if l in out and out[l] <= off:
                continue
            out[l] = off
            if off - self.lengths[lane] < limit:
                frontier += [(s, off + self.lengths[l]) for s in self.successors.get(l, [])]
        return out

    @staticmethod
    def _follows(reach, a, sa, b, sb, limit) -> bool:
        off = reach[a].get(b)
        return off is not None and -1e-6 <= off + sb - sa <= limit

    def conflict(self, a: str, a0: float, a1: float, b: str, b0: float, b1: float) -> bool:
        """Do the stretch [a0, a1] of lane ``a`` and [b0, b1] of lane ``b`` conflict?"""
        ka, kb = self._index.get(a), self._index.get(b)
        if ka is None or kb is None:
            return False
        return _conflict_kernel(self._codes, self._starts, self._table, self._pos, self._lane_starts,
                                ka * self._n_lanes + kb, kb, _bound(a0), _bound(a1), _bound(b0), _bound(b1))
