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
        """Centre-line points ahead of each SUMO vehicle's centre along its path lanes, (n, len(d), 2)."""
        n = len(self.paths)
        out = np.full((n, len(distances), 2), np.nan)
        d = np.asarray(distances)
        g = self.geometry
        for i in range(n):
            path, j = self.paths[i], int(self.path_index[i])
            if not path or not state.present[i] or j >= len(path):
                continue
            key = tuple(path[j:])
            cached = self._path_cache.get(key)
            if cached is None:
                shapes = [g.shapes[l] for l in key if l in g.shapes]
                if not shapes:
                    continue
                pts = np.concatenate([shapes[0]] + [s[1:] for s in shapes[1:]])
                s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
                sumo_len = g.lengths.get(key[0], 0.0)
                ratio = (np.hypot(*np.diff(shapes[0], axis=0).T).sum() / sumo_len) if sumo_len > 0 else 1.0
                cached = self._path_cache[key] = (pts, s, ratio)
                if len(self._path_cache) > 5000:
                    self._path_cache.clear()
            pts, s, ratio = cached
            q = float(state.lane_pos[i]) * ratio - self.half_length + d
            out[i, :, 0] = np.interp(q, s, pts[:, 0])
            out[i, :, 1] = np.interp(q, s, pts[:, 1])
        return out
