"""The env's agent: the default lane-following agent, with SUMO steered by the high-level actions.

Imported in the env's worker process only (it drives SUMO through the world).
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.planning.geometry import LaneGeometry
from cpm_traffic.planning.lane_following import LaneFollowingAgent
from cpm_traffic.traffic.provider import TrafficError

LANE_CHANGE_SPEED = 0.5  #: m/s; slower cars ignore lane requests (their lateral motion is a tight curve)


class PolicyAgent(LaneFollowingAgent):
    """Lane following with a per-car speed factor and lane request set by the policy.

    ``speed_factor`` and ``lane_request`` (one row per car) are applied before each SUMO
    step to the cars marked in ``steer``. The lane geometry is kept across episodes on the
    same network (it depends only on the network and the smoothing), so a reset does not
    smooth every lane again.
    """

    _geometries: dict = {}  #: (lane shapes, smoothing) -> LaneGeometry, for this process

    def make_geometry(self, shapes, lengths, successors, config) -> LaneGeometry:
        key = (tuple(sorted((lane, s.tobytes()) for lane, s in shapes.items())), config.smoothing_sigma)
        geometry = self._geometries.get(key)
        if geometry is None:
            self._geometries.clear()  # one network per env
            geometry = self._geometries[key] = super().make_geometry(shapes, lengths, successors, config)
        return geometry

    def setup(self, world, config):
        super().setup(world, config)
        n = len(world.controlled)
        self.speed_factor = np.ones(n)
        self._applied = np.full(n, np.nan)
        self.lane_request = np.zeros(n, dtype=np.int64)
        self.steer = np.zeros(n, dtype=bool)  # cars whose actions are applied
        self._path_cache: dict = {}
        self._row_path = None  # the lane-ahead polylines of each car (_refresh_lanes)

    def before_step(self, world):
        super().before_step(world)  # (multi-lane nets: the lateral speed bound)
        ids = world.controlled
        change = self.steer & (self.speed_factor != self._applied)
        for i in np.flatnonzero(change):
            try:
                world.set_speed_factor(ids[i], float(self.speed_factor[i]))
            except TrafficError:
                pass
            self._applied[i] = self.speed_factor[i]
        # Lateral motion of a slow car is a tight curve (the cars cannot move sideways): only
        # cars at LANE_CHANGE_SPEED or faster (in SUMO) may start a lane change.
        fast = np.nan_to_num(world.controlled_state.speed) >= LANE_CHANGE_SPEED
        for i in np.flatnonzero(self.steer & (self.lane_request != 0) & fast):
            try:
                world.change_lane_relative(ids[i], int(self.lane_request[i]), 1.0)
            except TrafficError:
                pass  # no lane there
        self.lane_request[:] = 0

    def lane_ahead(self, state, distances):
        """Centre-line points ahead of each SUMO vehicle's centre along its path lanes, (n, len(d), 2)
        (NaN for a car that is absent or has no path).

        Each car's polyline (its path from its current lane on) is rebuilt only when its path or
        path index changes (a new lane); the points of all cars are then interpolated at once,
        as ``numpy.interp`` does per car."""
        self._refresh_lanes()
        d = np.asarray(distances, dtype=float)
        ok = self._row_ok & np.asarray(state.present, dtype=bool)
        q = (np.asarray(state.lane_pos, dtype=float) * self._row_ratio - self.half_length)[:, None] + d
        s, length = self._row_s, self._row_len
        rows = np.arange(s.shape[0])[:, None]
        k = (s[:, None, :] <= q[:, :, None]).sum(axis=2) - 1  # the last point at or before q (inf padding never)
        last = np.maximum(length - 1, 0)[:, None]
        below, above = k < 0, k >= last
        k0 = np.clip(k, 0, np.maximum(last - 1, 0))
        k1 = np.minimum(k0 + 1, last)
        s0, s1 = s[rows, k0], s[rows, k1]
        out = np.empty(q.shape + (2,))
        for c, f in enumerate((self._row_x, self._row_y)):
            f0, f1 = f[rows, k0], f[rows, k1]
            with np.errstate(divide="ignore", invalid="ignore"):
                v = (f1 - f0) / (s1 - s0) * (q - s0) + f0
            v = np.where(q == s0, f0, v)
            v = np.where(below, f[:, :1], np.where(above, f[rows, last], v))
            out[:, :, c] = v
        out[~ok | np.isnan(q[:, 0])] = np.nan
        return out

    def _refresh_lanes(self) -> None:
        """The polyline rows of the cars whose path or path index changed since the last call."""
        n = len(self.paths)
        seen = self.__dict__.get("_row_path")
        if seen is None or len(seen) != n:
            seen = self._row_path = [None] * n
            self._row_j = np.full(n, -1)
            self._row_ok = np.zeros(n, dtype=bool)
            self._row_ratio = np.ones(n)
            self._row_len = np.zeros(n, dtype=np.int64)
            self._row_s = np.full((n, 2), np.inf)
            self._row_x, self._row_y = np.zeros((n, 2)), np.zeros((n, 2))
        j_now = np.asarray(self.path_index, dtype=np.int64)
        stale = [i for i, (p, q) in enumerate(zip(self.paths, seen)) if p is not q]
        stale = np.union1d(stale, np.flatnonzero(j_now != self._row_j)).astype(np.int64)
        for i in stale:
            path, j = self.paths[i], int(j_now[i])
            seen[i], self._row_j[i] = path, j
            cached = self._polyline(path, j)
            self._row_ok[i] = cached is not None
            if cached is None:
                continue
            pts, s, ratio = cached
            m = len(s)
            if m > self._row_s.shape[1]:  # a longer polyline than any so far: widen the rows
                extra = m - self._row_s.shape[1]
                self._row_s = np.pad(self._row_s, ((0, 0), (0, extra)), constant_values=np.inf)
                self._row_x = np.pad(self._row_x, ((0, 0), (0, extra)))
                self._row_y = np.pad(self._row_y, ((0, 0), (0, extra)))
            self._row_s[i, :m], self._row_s[i, m:] = s, np.inf
            self._row_x[i, :m], self._row_y[i, :m] = pts[:, 0], pts[:, 1]
            self._row_len[i], self._row_ratio[i] = m, ratio

    def _polyline(self, path, j):
        """The centre line of ``path[j:]``: points, their arc length and the first lane's
        smoothed / SUMO length ratio (None without a path or shapes)."""
        if not path or j >= len(path):
            return None
        key = tuple(path[j:])
        cached = self._path_cache.get(key)
        if cached is None:
            g = self.geometry
            shapes = [g.shapes[l] for l in key if l in g.shapes]
            if not shapes:
                return None
            pts = np.concatenate([shapes[0]] + [s[1:] for s in shapes[1:]])
            s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
            sumo_len = g.lengths.get(key[0], 0.0)
            ratio = (np.hypot(*np.diff(shapes[0], axis=0).T).sum() / sumo_len) if sumo_len > 0 else 1.0
            cached = self._path_cache[key] = (pts, s, ratio)
            if len(self._path_cache) > 5000:
                self._path_cache.clear()
        return cached
