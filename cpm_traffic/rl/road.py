"""Where a car is on the road: signed progress along the lane centre, off-road and wrong way.

The lane centres (SUMO's lane shapes, internal junction lanes included) are sampled every
``SPACING`` metres with their unit tangents. For a car, the lane it drives on is the nearest
sampled lane point within ``OFF_ROAD_DISTANCE`` of its centre whose tangent is within 45
degrees of the car's heading (or, with none, the best aligned one); its progress over a step
is the step's displacement projected on that tangent (so reversing, or standing still while turning on the spot, earns nothing or less than
nothing, where an odometer counts every metre). A car with no lane centre within
``OFF_ROAD_DISTANCE`` is off the road; a car whose heading is more than
``WRONG_WAY_ANGLE`` off every lane within that distance drives the wrong way.

:meth:`RoadFrame.place` also tells the lane (by name) the car drives on and its signed lateral
offset from that lane's centre (m, left positive), which the tasks' observations and metrics
read (:mod:`cpm_traffic.rl.tasks`).
"""

from __future__ import annotations

import numpy as np

SPACING = 0.02  #: m between sampled lane-centre points
OFF_ROAD_DISTANCE = 0.15  #: m from the nearest lane centre (one lab lane width): beyond it, off the road
WRONG_WAY_ANGLE = np.deg2rad(120.0)  #: heading this far off every lane near the car: wrong way
COS_SAME_LANE = float(np.cos(np.deg2rad(45.0)))  #: lanes this well aligned with the heading compete by distance
_NEAREST = 48  #: sampled points looked at per car (the lanes within OFF_ROAD_DISTANCE of it)


class RoadFrame:
    """Lane-centre samples of one network; :meth:`locate` tells a car's lane tangent, off-road and wrong way."""

    def __init__(self, lane_shapes: dict[str, np.ndarray], off_road_distance: float = OFF_ROAD_DISTANCE,
                 wrong_way_angle: float = WRONG_WAY_ANGLE):
        from scipy.spatial import cKDTree

        pts, tangents, owners = [], [], []
        self.lanes = sorted(lane_shapes)
        for li, lane in enumerate(self.lanes):
            shape = np.asarray(lane_shapes[lane], dtype=float)
            if len(shape) < 2:
                continue
            seg = np.diff(shape, axis=0)
            length = np.hypot(seg[:, 0], seg[:, 1])
            for p, d, ln in zip(shape[:-1], seg, length):
                if ln <= 1e-9:
                    continue
                k = max(int(np.ceil(ln / SPACING)), 1)
                u = np.arange(k)[:, None] / k
                pts.append(p + u * d)
                tangents.append(np.tile(d / ln, (k, 1)))
                owners.append(np.full(k, li))
        self.points = np.concatenate(pts) if pts else np.zeros((0, 2))
        self.tangents = np.concatenate(tangents) if tangents else np.zeros((0, 2))
        self.point_lane = np.concatenate(owners) if owners else np.zeros(0, dtype=np.int64)
        self.off_road_distance = off_road_distance
        self.cos_wrong_way = float(np.cos(wrong_way_angle))
        self._tree = cKDTree(self.points) if len(self.points) else None

    def locate(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray):
        """Per car: the unit tangent of its lane (n, 2; zero off the road), off-road and wrong-way flags."""
        tangent, off_road, wrong_way, _, _ = self.place(x, y, yaw)
        return tangent, off_road, wrong_way

    def place(self, x: np.ndarray, y: np.ndarray, yaw: np.ndarray):
        """Per car: lane tangent (n, 2), off-road and wrong-way flags, the lane's index in
        :attr:`lanes` (-1 off the road) and the signed lateral offset from its centre (m, left
        positive; 0 off the road)."""
        x, y, yaw = np.atleast_1d(x), np.atleast_1d(y), np.atleast_1d(yaw)
        n = np.size(x)
        tangent = np.zeros((n, 2))
        if self._tree is None or n == 0:
            return tangent, np.ones(n, dtype=bool), np.zeros(n, dtype=bool), np.full(n, -1), np.zeros(n)
        k = min(_NEAREST, len(self.points))
        dist, idx = self._tree.query(np.column_stack([x, y]), k=k, distance_upper_bound=self.off_road_distance)
        dist, idx = dist.reshape(n, k), idx.reshape(n, k)
        near = np.isfinite(dist)
        j = np.where(near, idx, 0)
        heading = np.stack([np.cos(yaw), np.sin(yaw)], -1)
        t = self.tangents[j]  # (n, k, 2)
        align = np.where(near, np.einsum("nkc,nc->nk", t, heading), -np.inf)
        best_align = align.max(axis=1)
        off_road = ~near.any(axis=1)
        wrong_way = ~off_road & (best_align < self.cos_wrong_way)
        # the car's lane: the nearest point whose lane runs within SAME_LANE_ANGLE of the
        # heading (a parallel or crossing lane close by may align a little better), else the
        # best aligned one
        aligned = near & (align >= COS_SAME_LANE)
        best = np.where(aligned.any(axis=1), np.argmin(np.where(aligned, dist, np.inf), axis=1),
                        np.argmax(align, axis=1))
        tangent = np.where(off_road[:, None], 0.0, t[np.arange(n), best])
        point = j[np.arange(n), best]
        lane = np.where(off_road, -1, self.point_lane[point])
        off = np.column_stack([x, y]) - self.points[point]
        lateral = np.where(off_road, 0.0, tangent[:, 0] * off[:, 1] - tangent[:, 1] * off[:, 0])
        return tangent, off_road, wrong_way, lane, lateral

    def progress(self, x0, y0, x1, y1, yaw1):
        """Signed progress (m) from (x0, y0) to (x1, y1) along the lane at the end, and its flags."""
        progress, off_road, wrong_way, _, _ = self.step(x0, y0, x1, y1, yaw1)
        return progress, off_road, wrong_way

    def step(self, x0, y0, x1, y1, yaw1):
        """:meth:`progress` and, at the end, the lane index and lateral offset of :meth:`place`."""
        tangent, off_road, wrong_way, lane, lateral = self.place(x1, y1, yaw1)
        step = np.column_stack([np.asarray(x1) - x0, np.asarray(y1) - y0])
        return np.einsum("nc,nc->n", step, tangent), off_road, wrong_way, lane, lateral
