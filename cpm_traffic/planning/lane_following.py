"""The default agent: trajectory points on the smoothed centre line of each car's lane.

It does not use SUMO's x, y directly: it places the car on the smoothed centre
line of its lane (:class:`~cpm_traffic.planning.geometry.LaneGeometry`), at SUMO's lane
position and lateral offset, with the velocity along the smoothed tangent, and tells SUMO each
lane's top speed so cars slow down before curves. On nets with lane changes it bounds SUMO's
lateral speed by the car's speed and filters SUMO's lateral offset along the distance driven.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.planning import geometry_cache
from cpm_traffic.planning.agent import Agent, PlannerConfig
from cpm_traffic.planning.geometry import LaneGeometry
from cpm_traffic.traffic.provider import CONTROLLED_TYPE, TrafficProvider, VehicleArrays


LAT_SPEED_FACTOR = 0.15  #: a lane-changing car's lateral speed at most this times its speed (8.5 deg off)
LAT_SPEED_STANDING = 0.0  #: m/s; a standing car cannot move sideways, so neither does its twin (a twin creeping
#: sideways while its car stands leaves room in SUMO that the car does not: a car beside it drives into it)
LANE_CHANGE_LENGTH = 0.08  #: m; distance over which the points follow SUMO's lateral offset (lag <= 2 x this x LAT_SPEED_FACTOR)
LANE_CHANGE_CARRY = 0.25  #: m; distance over which a lane change's longitudinal offset between the two lanes' lines fades
#: (SUMO keeps the lane position across a lane change, but the same position lies up to several cm further back on a
#: lane whose start is skewed or whose shape is shorter; fading it over this distance changes the speed by <= 0.37 x
#: offset / this, e.g. 10 % for 7 cm)
#: nets with at most this many lanes (internal ones included) get every lane's curve speed limit at
#: set-up, and SUMO's fastest routes know them all; larger nets get them for the edges of the cars'
#: routes as the routes reach them (the smoothed geometry of a lane costs ~30 ms: a 10,000-lane net
#: spent minutes on lanes no car drives), and routes are found on the net's own speeds
EAGER_LANES = 1500
LIMIT_AHEAD_EDGES = 6  #: lazy nets: the edges of a route ahead of a car that have their limits (a car's path is re-read every 2-3 edges)


class LaneFollowingAgent(Agent):
    """The default agent: turns SUMO's state of the controlled cars into one trajectory point each per period.

    Subclass it and override :meth:`plan` to change what is sent, :meth:`before_step` to
    steer SUMO (speeds, lanes, targets). Both see the whole fleet as arrays.
    It follows the lanes each car's route actually uses (internal
    junction lanes included), smoothed in that context (:class:`LaneGeometry`),
    and refers every point to the car's centre (SUMO positions are front bumpers).
    """

    def setup(self, world: TrafficProvider, config: PlannerConfig) -> None:
        """Called once after the vehicles are inserted."""
        self.world = world
        self.config = config
        shapes = world.lane_shapes()
        lengths = {l: world.lane_length(l) for l in shapes}
        self._links = {l: world.lane_links(l) for l in shapes}
        self._edge_of: dict[str, str] = {}  # lane -> its edge, asked once per lane (the net does not change)
        successors = {l: [via or to for to, via in links] for l, links in self._links.items()}
        self.geometry = self.make_geometry(shapes, lengths, successors, config)
        self.half_length = world.controlled_type.length / 2
        n = len(world.controlled)
        self.paths: list[list[str]] = [[] for _ in range(n)]
        self.path_index = np.zeros(n, dtype=np.int64)
        self.lane_now = [""] * n
        self.entries = np.full(n, -1, dtype=np.int64)
        # the lane before, for points (the car's centre) that still lie on it
        self.prev_entries = np.full(n, -1, dtype=np.int64)
        self.prev_length = np.zeros(n)
        self._lengths = lengths
        # the lateral offset the points use: SUMO's, filtered along the distance driven (SUMO's
        # continuous lane change moves sideways at a constant speed, even standing: a kink in
        # heading the cars cannot drive)
        self.lat = np.zeros(n)
        self.dlat = np.zeros(n)  # d lat / d s
        self.lat_sumo = np.zeros(n)  # SUMO's offset at the last plan, on ``lat_lane``
        self.lat_lane = [""] * n
        # the longitudinal offset the points carry after a lane change (m along the lane), and its
        # rate per metre driven: continuity with the old lane's line, faded over LANE_CHANGE_CARRY
        self.lon = np.zeros(n)
        self.dlon = np.zeros(n)
        self._limit_lane_speeds(world, config)
        self.lane_changes = any(world.lane_count(e) > 1 for e in world.edge_ids() if not e.startswith(":"))
        if self.lane_changes:  # SUMO keeps lateral gaps for a box that does not turn: a car changing
            # lanes is yawed by up to atan(LAT_SPEED_FACTOR), its corners that much further out
            t = world.controlled_type
            world.set_type_width(CONTROLLED_TYPE, t.width + t.length * LAT_SPEED_FACTOR)
            for v in world.controlled:  # they stand until released: the bound of a standing car from now
                # (the runner steps SUMO over the planning lead before the first before_step; at the
                # type's lateral speed a held twin slid a whole lane away from its car)
                world.set_max_lateral_speed(v, LAT_SPEED_STANDING)

    def make_geometry(self, shapes: dict, lengths: dict, successors: dict, config: PlannerConfig) -> LaneGeometry:
        """The lane geometry of the network (a subclass may reuse one across runs on the same network),
        with the entries earlier runs on the same network built (:mod:`~cpm_traffic.planning.geometry_cache`)."""
        geometry = LaneGeometry(shapes, lengths, successors, sigma=config.smoothing_sigma)
        geometry_cache.load(geometry)
        return geometry

    def _limit_lane_speeds(self, world: TrafficProvider, config: PlannerConfig) -> None:
        """Tell SUMO each lane's top speed so that v^2 kappa stays below the lateral bound (its
        fastest routes are found with these speeds from then on); on nets of more than
        ``EAGER_LANES`` lanes only for the lanes of the controlled cars' routes, and for the others
        as their routes reach them (:meth:`_limit_route`)."""
        self.lane_speed = {}
        self.lazy_limits = len(self.geometry.lanes) > EAGER_LANES
        self._limited_edges: set[str] = set()
        if not self.lazy_limits:
            for lane in self.geometry.lanes:
                self._limit_lane(lane, True)
            return
        self._edge_lanes: dict[str, list[str]] = {}
        for lane in self.geometry.lanes:
            if not lane.startswith(":"):
                self._edge_lanes.setdefault(lane.rsplit("_", 1)[0], []).append(lane)
        for v in world.controlled:
            self._limit_route(*world.route_at(v))

    def _limit_lane(self, lane: str, routes_follow: bool) -> None:
        k = self.geometry.max_curvature(lane)
        limit = self.world.lane_max_speed(lane)
        if k > 1e-6:
            limit = min(limit, float(np.sqrt(self.config.lateral_accel / k)))
        limit = max(limit, 0.1)
        self.world.set_lane_max_speed(lane, limit, routes_follow=routes_follow)
        self.lane_speed[lane] = limit

    def _limit_route(self, route, index: int = 0) -> None:
        """The curve speed limits of the lanes of ``route``'s next ``LIMIT_AHEAD_EDGES`` edges from
        ``index`` and of the junction lanes they lead into (lazy nets; each lane once)."""
        if not self.lazy_limits:
            return
        for edge in route[max(index, 0): max(index, 0) + LIMIT_AHEAD_EDGES]:
            if edge in self._limited_edges:
                continue
            self._limited_edges.add(edge)
            todo = list(self._edge_lanes.get(edge, ()))
            while todo:
                lane = todo.pop()
                if lane not in self.lane_speed and lane in self.geometry.shapes:
                    self._limit_lane(lane, False)
                todo += [via for _, via in self._links.get(lane, ()) if via and via not in self.lane_speed]

    def _lanes_ahead(self, lane: str, route: tuple, route_index: int, count: int = 8) -> list[str]:
        """The lanes a car on ``lane`` drives next along its route (internal lanes included)."""
        out, cur, r = [], lane, route_index  # r: route index of the edge `cur` is on, or came from
        while len(out) < count:
            links = self._links.get(cur, [])
            if cur.startswith(":"):
                if not links:
                    break
                to, via = links[0]
                if not via:  # leaving the junction onto the next edge of the route
                    r += 1
                cur = via or to
            else:
                if r + 1 >= len(route):
                    break
                edge_of = self._edge_of
                for to, _ in links:
                    if to not in edge_of:
                        edge_of[to] = self.world.lane_edge(to)
                match = [(to, via) for to, via in links if edge_of[to] == route[r + 1]]
                if not match:
                    break  # a lane change comes first; the path is rebuilt when it happens
                to, via = match[0]
                if not via:
                    r += 1
                cur = via or to
            out.append(cur)
        return out

    def route_changed(self, vehicle_ids) -> None:
        """Vehicles whose SUMO route was changed (a detour): their lanes ahead are re-read."""
        index = {v: i for i, v in enumerate(self.world.controlled)}
        for v in vehicle_ids:
            i = index.get(v)
            if i is not None:
                # drop the old lanes ahead; the current lane keeps its geometry (switching it
                # under a moving car would jump its points), the next lane starts the new path
                self.paths[i] = self.paths[i][: int(self.path_index[i]) + 1]

    def moved(self, vehicle_ids) -> None:
        """Vehicles put elsewhere in SUMO (``moveToXY``): their paths are rebuilt from where they are."""
        index = {v: i for i, v in enumerate(self.world.controlled)}
        for v in vehicle_ids:
            i = index.get(v)
            if i is not None:
                self.paths[i], self.path_index[i], self.lane_now[i] = [], 0, ""
                self.prev_entries[i] = -1
                self.lat_lane[i] = ""
                self.lon[i] = self.dlon[i] = 0.0

    def _update_paths(self, state: VehicleArrays) -> None:
        changed = []  # (car, key of its lane, key of the lane before or None)
        for i, lane in enumerate(state.lane):
            if lane == self.lane_now[i] or not lane:
                continue
            path = self.paths[i]
            j0 = int(self.path_index[i])
            try:
                j = path.index(lane, j0, j0 + 8)
            except ValueError:
                j = -1
            if j < 0 or j + 3 >= len(path):
                vid = self.world.controlled[i]
                route, r = self.world.route_at(vid)
                self._limit_route(route, r)
                if j >= 0:
                    behind = path[max(0, j - 2): j]
                else:  # not on the path: it skipped past its end (short lanes) or changed lanes
                    old = path[max(0, j0 - 1):]
                    connected = old and lane in self.geometry.successors.get(old[-1], [])
                    successor = self.lane_now[i] and lane in self.geometry.successors.get(self.lane_now[i], [])
                    behind = old[-2:] if connected else ([self.lane_now[i]] if successor else [])
                    if not behind:  # changed lanes (or moved here): a lane that leads into this one, not
                        # the one beside it (chained end to start, the two made a path doubling back)
                        behind = sorted(self.geometry.predecessors.get(lane, []))[:1]
                path = behind + [lane] + self._lanes_ahead(lane, route, max(r, 0))
                j = len(behind)
                self.paths[i] = path
            self.path_index[i] = j
            self.lane_now[i] = lane
            key = _context(path, j - 2)
            if j >= 1:
                prev = _context(path, j - 3)
                self.prev_length[i] = self._lengths.get(path[j - 1], 0.0)
                changed.append((i, key, prev))
            else:
                changed.append((i, key, None))
        if changed:  # the new contexts of all cars built together (LaneGeometry.entries)
            keys = [k for _, key, prev in changed for k in (key, prev) if k is not None]
            ids = iter(self.geometry.entries(keys))
            for i, key, prev in changed:
                self.entries[i] = next(ids)
                self.prev_entries[i] = -1 if prev is None else next(ids)

    def before_step(self, world: TrafficProvider) -> None:
        """Called before every SUMO step. The default leaves SUMO to its own models, except that
        on nets with lane changes a car may move sideways only as fast as its heading allows
        (SUMO's continuous lane change moves at a constant lateral speed, standing too)."""
        if not self.lane_changes:
            return
        speed = _finite(world.controlled_state.speed)
        for i, v in enumerate(world.controlled):
            if v in world.present:
                world.set_max_lateral_speed(v, max(LAT_SPEED_STANDING, LAT_SPEED_FACTOR * float(speed[i])))

    def _centre(self, state: VehicleArrays):
        """Each car's centre on its path: on the lane its centre is on (the one before its front's,
        right after a lane change of the front), so a point never switches smoothings mid-lane.
        A car that changed to the lane beside it carries the longitudinal offset between the two
        lanes' lines at its position (``lon``), so its points do not jump along the road."""
        if self.lane_changes:
            old = (self.entries.copy(), self.prev_entries.copy(), self.prev_length.copy(), list(self.lane_now))
        self._update_paths(state)
        pos = _finite(state.lane_pos)
        if self.lane_changes:
            side = [i for i, lane in enumerate(state.lane)  # (to another lane of the same edge)
                    if lane and old[3][i] and lane != old[3][i] and old[0][i] >= 0 and self.entries[i] >= 0
                    and lane.rsplit("_", 1)[0] == old[3][i].rsplit("_", 1)[0]]
            if side:
                c = np.array(side)
                was, _, _, _ = self._locate(old[0][c], old[1][c], old[2][c], pos[c], np.zeros(c.size), self.lon[c])
                now, tangent, _, _ = self._locate(self.entries[c], self.prev_entries[c], self.prev_length[c], pos[c],
                                                  np.zeros(c.size), self.lon[c])
                self.lon[c] += np.einsum("ij,ij->i", was - now, tangent)
        return self._locate(self.entries, self.prev_entries, self.prev_length, pos, self.lat, self.lon)

    def _locate(self, entries, prev_entries, prev_length, pos, lat, lon):
        """Points at SUMO lane positions ``pos`` + ``lon`` on ``entries`` (on ``prev_entries`` where
        the centre is still on the lane before), ``lat`` to the side."""
        back = (pos < self.half_length) & (prev_entries >= 0)
        entries = np.where(back, prev_entries, entries)
        at = np.where(back, prev_length + pos - self.half_length, pos) + lon
        behind = np.where(back, 0.0, self.half_length)
        return self.geometry.locate(entries, at, lat, behind, with_rate=True)

    def _follow_lateral(self, state: VehicleArrays) -> None:
        """Move the points' lateral offset towards SUMO's, as a critically damped response over the
        distance driven (length ``LANE_CHANGE_LENGTH``). SUMO's lateral speed is bounded by the
        speed (:meth:`before_step`), so its offset changes at most ``LAT_SPEED_FACTOR`` per metre:
        the response rounds the kinks at the start and end of a lane change to well below 1/m and
        lags SUMO by at most 2 x length x factor (2.4 cm; a longer filter left cars that stopped
        mid-change across the lane boundary their twins had crossed, and a car on the other lane
        hit them). Standing, it stays. A lane change re-refers SUMO's offset to the new lane;
        the filter's state is re-referred with it. (Nets without lane changes: always 0.)"""
        if not self.lane_changes:
            return
        lat = _finite(state.lateral)
        dt = self.config.period_ns * 1e-9
        for i, lane in enumerate(state.lane):
            old = self.lat_lane[i]
            if lane == old or not lane:
                continue
            if not old:  # new, or put elsewhere: start where SUMO is
                self.lat[i], self.dlat[i] = lat[i], 0.0
            elif lane not in self.geometry.successors.get(old, []) and old not in self.geometry.successors.get(lane, []):
                self.lat[i] += lat[i] - self.lat_sumo[i] - np.nan_to_num(state.lateral_speed[i]) * dt
            self.lat_lane[i] = lane
        self.lat_sumo = lat
        ds = _finite(state.speed) * dt
        error, self.dlat = _critically_damped(self.lat - lat, self.dlat, ds, LANE_CHANGE_LENGTH)
        self.lat = lat + error
        if self.lon.any():  # the same response towards 0 for a lane change's longitudinal offset
            self.lon, self.dlon = _critically_damped(self.lon, self.dlon, ds, LANE_CHANGE_CARRY)
            small = np.abs(self.lon) < 1e-6
            self.lon[small] = self.dlon[small] = 0.0

    def plan(self, state: VehicleArrays) -> np.ndarray:
        """One point (px, py, vx, vy) per controlled car, at its centre, at SUMO's current time, (n, 4)."""
        self._follow_lateral(state)
        xy, tangent, normal, rate = self._centre(state)
        speed = _finite(state.speed) * rate
        v = tangent * (speed * (1.0 + self.dlon))[:, None] + normal * (self.dlat * speed)[:, None]
        return np.concatenate([xy, v], axis=1)

    def heading(self, state: VehicleArrays) -> np.ndarray:
        """Heading (rad) of each car's path at its centre."""
        _, tangent, _, _ = self._centre(state)
        return np.arctan2(tangent[:, 1], tangent[:, 0])


def _context(path: list, first: int) -> tuple:
    """The five lanes of ``path`` from index ``first`` on, None where the path has none (the key
    of a lane in its context, :meth:`LaneGeometry.entry`)."""
    if first >= 0 and first + 5 <= len(path):
        return tuple(path[first:first + 5])
    return tuple(path[k] if 0 <= k < len(path) else None for k in range(first, first + 5))


def _finite(values) -> np.ndarray:
    """``np.nan_to_num(values)`` (a copy, the same dtype and values): where every value is finite,
    as for the cars SUMO has, one check instead of nan_to_num's steps (~4 us a call, up to six
    calls a period)."""
    out = np.array(values)
    if out.dtype.kind == "f" and np.isfinite(out).all():
        return out
    return np.nan_to_num(out, copy=False)


def _critically_damped(error: np.ndarray, rate: np.ndarray, ds: np.ndarray, length: float):
    """An offset ``error`` (and its rate per metre) after ``ds`` metres of a critically damped
    response towards 0 with length ``length``: smooth in position and heading."""
    decay = np.exp(-ds / length)
    c = rate + error / length
    return (error + c * ds) * decay, (rate - c * ds / length) * decay
