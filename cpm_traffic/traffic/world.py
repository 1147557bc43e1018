"""SUMO, in process (libsumo): lane-level routing and traffic for many vehicles.

This module is the package's one gateway to SUMO: the only one that imports libsumo or traci
(``tests/traffic/test_gateway.py``). :class:`SumoWorld` is the
:class:`~cpm_traffic.traffic.provider.TrafficProvider` the rest of the package calls, and SUMO's
``TraCIException`` leaves it as :class:`~cpm_traffic.traffic.provider.TrafficError`.

:class:`SumoWorld` owns the one libsumo simulation of a process. It defines
the lab-scale vehicle type, inserts the controlled cars and the background
traffic on seeded random (or explicit) routes, extends routes so cars keep
driving, and after every step exposes the vehicles' state as arrays (one
row per vehicle) read through a single subscription call. A .sumocfg's own
demand departs from its ``begin`` on and joins the background as it departs;
on an open net (no closed loop) routes end at a border edge, where the car parks.

SUMO runs *ahead* of the cars by the planning lead: its vehicles are where
the cars will be, so what SUMO decides (car following, junction right of
way) becomes the trajectories the cars are sent.
"""

from __future__ import annotations

import functools
import operator

import numpy as np

try:
    import libsumo as sumo
except ImportError as exc:  # pragma: no cover - libsumo is a hard dependency
    raise ImportError("cpm_traffic needs libsumo (pip install libsumo)") from exc
import traci.constants as tc

from cpm_traffic.network import NetworkSpec, file_stamp
from cpm_traffic.traffic import provider as _p
from cpm_traffic.traffic.provider import (BACKGROUND_TYPE, CONTROLLED_TYPE, Route, RoutingError, TrafficError,
                                          VehicleArrays, VehicleParams, VehicleType, empty_arrays)
from cpm_traffic.traffic.routes import FastestRoutes

__all__ = ["SumoWorld", "BACKGROUND_TYPE", "CONTROLLED_TYPE", "FastestRoutes", "LATERAL_RESOLUTION", "RoutingError",
           "TrafficError", "VehicleArrays", "VehicleType", "has_multilane_edges"]

#: the subscribed variables: the provider's state keys, which are TraCI's ids
SUBSCRIBED = (tc.VAR_POSITION, tc.VAR_ANGLE, tc.VAR_SPEED, tc.VAR_LANE_ID, tc.VAR_LANEPOSITION,
              tc.VAR_LANEPOSITION_LAT, tc.VAR_SPEED_LAT, tc.VAR_ROAD_ID)
if SUBSCRIBED != _p.STATE_KEYS:  # pragma: no cover - TraCI's ids are part of its protocol
    raise ImportError("traci.constants' variable ids differ from cpm_traffic.traffic.provider's state keys")


LATERAL_RESOLUTION = 0.045  #: m, the sublane model's sublane width on multi-lane nets (a quarter of a 1/18 lane)


_MULTILANE: dict = {}  #: file stamp -> has_multilane_edges, for the nets read in this process


def has_multilane_edges(net_file) -> bool:
    """Does the SUMO net have a normal (not internal) edge with more than one lane? (Read once
    per process and version of the file: an env's resets load the same net every episode, and
    reading grid:16x16 was ~0.13 s of a reset.)"""
    try:
        key = file_stamp(net_file)
    except OSError:
        return _has_multilane_edges(net_file)
    got = _MULTILANE.get(key)
    if got is None:
        got = _MULTILANE[key] = _has_multilane_edges(net_file)
    return got


def _has_multilane_edges(net_file) -> bool:
    import xml.etree.ElementTree as ET

    try:
        for _, el in ET.iterparse(str(net_file), events=("end",)):
            if el.tag == "edge":
                if el.get("function") != "internal" and len(el.findall("lane")) > 1:
                    return True
                el.clear()
    except (OSError, ET.ParseError):
        pass  # (SUMO reports the file it cannot load)
    return False


def _define_type(type_id: str, t: VehicleType) -> None:
    """Define SUMO vehicle type ``type_id`` as a copy of SUMO's default with ``t``'s values."""
    vt = sumo.vehicletype
    vt.copy("DEFAULT_VEHTYPE", type_id)
    vt.setLength(type_id, t.length)
    vt.setWidth(type_id, t.width)
    vt.setMinGap(type_id, t.min_gap)
    vt.setAccel(type_id, t.accel)
    vt.setDecel(type_id, t.decel)
    vt.setEmergencyDecel(type_id, t.emergency_decel)
    vt.setApparentDecel(type_id, t.decel)
    vt.setMaxSpeed(type_id, t.max_speed)
    vt.setTau(type_id, t.tau)
    vt.setImperfection(type_id, 0.0)
    vt.setSpeedFactor(type_id, 1.0)
    vt.setSpeedDeviation(type_id, 0.0)
    vt.setMaxSpeedLat(type_id, t.lat_speed)
    vt.setMinGapLat(type_id, 0.03)


def _traffic_errors(method):
    """The gateway's getters raise the package's :class:`TrafficError` where SUMO raises its own."""
    @functools.wraps(method)
    def translated(*args, **kwargs):
        try:
            return method(*args, **kwargs)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
    return translated


_NO_VEHICLES = empty_arrays(0)  #: the state of no vehicles (read-only arrays; nothing adds to a state's lists)
for _a in (_NO_VEHICLES.x, _NO_VEHICLES.y, _NO_VEHICLES.angle, _NO_VEHICLES.speed, _NO_VEHICLES.lane_pos,
           _NO_VEHICLES.lateral, _NO_VEHICLES.lateral_speed, _NO_VEHICLES.present):
    _a.setflags(write=False)
#: the subscribed variables of a vehicle's results, as :meth:`SumoWorld._arrays` reads them
_NUMBERS = operator.itemgetter(_p.ANGLE, _p.SPEED, _p.LANE_POSITION, _p.LANE_POSITION_LAT, _p.SPEED_LAT)
_NO_ROW: dict = {}  #: the results row of a vehicle without one
_NO_LANE = object()  #: no lane id equals it
_XY, _LANE, _ROAD = operator.itemgetter(_p.POSITION), operator.itemgetter(_p.LANE_ID), operator.itemgetter(_p.ROAD_ID)


class SumoWorld:
    """The libsumo simulation: network, vehicle types, vehicles, one step at a time (a
    :class:`~cpm_traffic.traffic.provider.TrafficProvider`)."""

    _running = False
    _loaded = False  #: a closed world left SUMO loaded: the next one reloads it (libsumo ``load``) instead of starting it

    def __init__(self, net: NetworkSpec, *, step_s: float = 0.1, action_step_s: float | None = None, seed: int = 0,
                 controlled_type: VehicleType = VehicleType(), background_type: VehicleType | None = None,
                 extra_args: tuple[str, ...] = (), time_to_teleport: float = -1.0, trip_edges: int | None = None):
        if SumoWorld._running:
            raise RuntimeError("libsumo runs one simulation per process; close the other SumoWorld first "
                               "(or run this one in a worker process, as cpm_traffic.rl.env does)")
        self.net = net
        self.step_s = step_s
        self.seed = seed
        self.rng = np.random.default_rng(seed)
        #: random destinations at most this many edges away (None: anywhere on the network). SUMO's
        #: step costs time per car in proportion to the route ahead (its lane look-ahead covers a
        #: whole route at lab scale), so on big nets long trips make every car dearer.
        self.trip_edges = trip_edges
        self._near: dict[str, list[str]] = {}  # edge -> drivable edges within trip_edges (_destinations)
        self._next_edges: dict[str, list[str]] | None = None  # drivable edge -> the drivable edges it leads to
        args = ["sumo", "-n", str(net.net_file), "--step-length", f"{step_s}", "--seed", str(seed),
                "--no-step-log", "true", "--step-method.ballistic", "true",
                "--collision.action", "warn", "--collision.check-junctions", "true",
                "--time-to-teleport", f"{time_to_teleport:g}", "--default.action-step-length", f"{action_step_s or step_s}",
                ]
        # Nets with multi-lane edges run SUMO's sublane model: it places each vehicle laterally and
        # keeps lateral gaps (width, minGapLat) to every vehicle whose sublanes it shares, also while
        # changing lanes. (Its continuous lane change without sublanes, --lanechange.duration, checks
        # gaps on the lanes only: a car still half in a lane drove past a car standing in it.)
        self.sublanes = has_multilane_edges(net.net_file)
        # Nets of single-lane edges have no lane to change to: no lane-change option at all (the
        # continuous one, --lanechange.duration 2, cost ~10 % of SUMO's step there, 1000 and 3000
        # cars alike, and changed nothing: the default run's CSVs are the same bytes without it).
        if self.sublanes:
            args += ["--lateral-resolution", f"{LATERAL_RESOLUTION}"]
        if net.begin:  # a .sumocfg's begin: its own demand departs from then on (RESCO: 25200 s)
            args += ["--begin", f"{net.begin:g}"]
        if net.route_files:
            # (a trip whose edges the lab-scale net closed to cars is dropped with a warning, as
            # duarouter --ignore-errors does, rather than ending the run)
            args += ["-r", ",".join(str(p) for p in net.route_files), "--ignore-route-errors", "true"]
            if net.demand_scale != 1.0:  # a share of the scenario's own demand
                args += ["--scale", f"{net.demand_scale:g}"]
        if net.additional_files:  # a .sumocfg's traffic-light programs, detectors, vehicle types
            args += ["-a", ",".join(str(p) for p in net.additional_files)]
        args += list(extra_args) or ["--no-warnings", "true"]
        try:
            if SumoWorld._loaded:
                sumo.load(args[1:])
            else:
                sumo.start(args)
        except Exception as exc:  # libsumo raises its own error type
            SumoWorld._loaded = False
            raise RoutingError(f"SUMO could not load network {net.net_file}: {exc}") from None
        SumoWorld._running = True
        #: names what SUMO loaded that fixes its lanes (the net and additional files, each version):
        #: two worlds with the same key have the same lanes, links and shapes at the start
        self.static_key = tuple(file_stamp(f) for f in (net.net_file, *net.additional_files))
        self.delta_t = sumo.simulation.getDeltaT()  #: s per step as SUMO keeps it (a millisecond clock)
        _define_type(CONTROLLED_TYPE, controlled_type)
        _define_type(BACKGROUND_TYPE, background_type or controlled_type)
        self.controlled_type = controlled_type
        self.background_type = background_type or controlled_type
        #: the vehicle types of the route files' vehicles, set to the background type's size and dynamics
        self._scaled_types: set[str] = set()
        #: the scenario's own demand (route files; additional files may hold flows too)
        self.demand = bool(net.route_files or net.additional_files)
        if self.demand:
            self._scale_demand_types()
        self.controlled: list[str] = []
        #: SUMO-only vehicles: those inserted by :meth:`add_background` and the route files' vehicles
        #: from their departure on (append only: a row index names one vehicle for the whole run)
        self.background: list[str] = []
        self._ours: set[str] = set()  # ids inserted by add_vehicles
        self._taken_out: list[str] = []
        self.traffic_lights: tuple[str, ...] = tuple(sumo.trafficlight.getIDList())
        # the network side's strongly connected part respects connection permissions (turns closed
        # at lab scale); SUMO's links list them too
        self._allowed: dict[str, bool] = {}  # lane -> may the cars' class drive on it (_allows)
        #: an open net (one junction, a corridor: no closed loop): routes run from where a car stands
        #: to a border edge, where it parks at the end (a stop of unbounded duration) and the cars
        #: behind it queue; closed nets extend routes forever
        self.open = bool(net.drivable_edges) and not net.closed
        self.edges = sorted(net.drivable_edges) if net.drivable_edges else self._drivable_edges()
        if not self.edges:
            self.close()
            raise RoutingError(f"network {net.net_file} has no edge a car may drive on")
        #: drivable edges without a drivable successor (an open net's exits)
        self.exits: frozenset[str] = frozenset()
        self._starts = self.edges  # edges cars start on
        #: open nets: the edges no drivable edge leads into (its entries), where cars start first
        self.entries: frozenset[str] = frozenset()
        self._exit_load: dict[str, int] = {}  # open nets: cars sent to each exit
        self._parked: dict[str, int] = {}  # open nets: cars told to park on each exit
        if self.open:
            drivable = set(self.edges)
            following = {e: self.successor_edges(e) & drivable for e in self.edges}
            self.exits = frozenset(e for e in self.edges if not following[e])
            self._starts = [e for e in self.edges if e not in self.exits]
            reached = set().union(*following.values())
            self.entries = frozenset(e for e in self._starts if e not in reached)
        self.time_s = sumo.simulation.getTime()  # (the .sumocfg's begin, else 0)
        self.controlled_state = empty_arrays(0)
        self.background_state = empty_arrays(0)
        self.present: set[str] = set()  #: vehicle ids SUMO had after the last step
        self.results: dict = {}  #: the subscribed vehicles' variables as read after the last step (SUBSCRIBED), by id
        # Routes as SUMO has them, kept across steps (read ~8 times per car and step by the intersection
        # manager and extend_routes: ~3 % of a 1000-car loop). Only our own calls change a route here:
        # set_route, and changed() for what else may (moveToXY, removal, insertion).
        self._route_edges: dict[str, tuple] = {}
        self._route_index: dict[str, int] = {}  # vid -> its route index (route_at)
        self._index_lane: dict[str, str] = {}  # vid -> the lane it was on when its route index was read
        self._changed: set[str] = set()  # vids changed since the last step (read anew after it too)
        self._fastest: dict[str, FastestRoutes | None] = {}  # vehicle type -> its route table (fastest_route)

    # --- network -------------------------------------------------------------------

    def _drivable_edges(self) -> list[str]:
        """Edges a car may drive on, in the largest strongly connected part of the network
        (so every random route can be extended forever; generated and imported nets have
        dead ends and one-way pockets)."""
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import connected_components

        edges = []
        for e in sumo.edge.getIDList():
            if e.startswith(":"):
                continue
            lanes = [f"{e}_{i}" for i in range(sumo.edge.getLaneNumber(e))]
            if any("passenger" in sumo.lane.getAllowed(l) or not sumo.lane.getAllowed(l) for l in lanes):
                edges.append(e)
        edges.sort()
        if not edges:
            return edges
        index = {e: i for i, e in enumerate(edges)}
        src, dst = [], []
        for e in edges:
            for i in range(sumo.edge.getLaneNumber(e)):
                for to_lane, via in self.lane_links(f"{e}_{i}"):
                    to = sumo.lane.getEdgeID(to_lane)
                    if to in index:
                        src.append(index[e])
                        dst.append(index[to])
        graph = coo_matrix((np.ones(len(src)), (src, dst)), shape=(len(edges), len(edges)))
        _, label = connected_components(graph, directed=True, connection="strong")
        biggest = np.bincount(label).argmax()
        return [e for e, l in zip(edges, label) if l == biggest]

    def _destinations(self, origin: str) -> list[str]:
        """Random destinations from ``origin``: every drivable edge, or with ``trip_edges`` those
        reached from it within that many edges (breadth first over the connections, sorted)."""
        if self.trip_edges is None:
            return self.edges
        got = self._near.get(origin)
        if got is None:
            if self._next_edges is None:
                drivable = set(self.edges)
                self._next_edges = {e: sorted(self.successor_edges(e) & drivable) for e in self.edges}
            seen, frontier = {origin}, [origin]
            for _ in range(self.trip_edges):
                frontier = [n for e in frontier for n in self._next_edges.get(e, ()) if n not in seen and not seen.add(n)]
            got = self._near[origin] = sorted(seen - {origin}) or self.edges
        return got

    def random_route(self, origin: str | None = None, tries: int = 50, min_edges: int = 6) -> list[str]:
        """A seeded random route of at least ``min_edges`` edges (fewer if none is found) from ``origin``
        (on an open net: to one of its exits)."""
        best: list[str] = []
        exits = sorted(self.exits)
        if exits and origin is not None:
            return self._longest_trip(origin, exits, tries)
        for _ in range(tries):
            a = origin or self._starts[self.rng.integers(len(self._starts))]
            near = exits or self._destinations(a)
            b = near[self.rng.integers(len(near))]
            if a == b:
                continue
            r = sumo.simulation.findRoute(a, b, vType=CONTROLLED_TYPE)
            if r.edges and len(r.edges) >= min_edges:
                return list(r.edges)
            if r.edges and len(r.edges) > len(best):
                best = list(r.edges)
        if len(best) >= 2:
            return best
        raise RoutingError(f"no random route found from {origin or 'any edge'} after {tries} tries")

    def _longest_trip(self, origin: str, exits: list[str], tries: int) -> list[str]:
        """On an open net: the fastest route from ``origin`` to the exit it leads farthest to that
        still has room to park (a car drives one trip there and parks; the nearest exit left cars
        that started by it a metre or two to drive, and a full exit queues the cars behind it on
        the junction); exits at the same distance are drawn by the seed."""
        trips = []
        for b in exits:
            if b == origin:
                continue
            r = sumo.simulation.findRoute(origin, b, vType=CONTROLLED_TYPE)
            if len(r.edges) >= 2:
                trips.append((round(float(r.length), 6), b, list(r.edges)))
        if not trips:
            raise RoutingError(f"no random route found from {origin} to any exit after {tries} tries")
        free = [t for t in trips if self._exit_load.get(t[1], 0) < self._exit_room(t[1])] or trips
        longest = max(length for length, _, _ in free)
        far = [t for t in free if t[0] >= longest - 1e-6]
        _, exit_edge, edges = far[self.rng.integers(len(far))]
        self._exit_load[exit_edge] = self._exit_load.get(exit_edge, 0) + 1
        return edges

    def _longest_from(self, origin: str) -> float:
        """m of the longest of the fastest routes from ``origin`` to an exit (0 if none leads to one)."""
        lengths = [float(sumo.simulation.findRoute(origin, b, vType=CONTROLLED_TYPE).length)
                   for b in sorted(self.exits) if b != origin]
        return max(lengths, default=0.0)

    def _exit_room(self, edge: str) -> int:
        """How many cars park on exit ``edge`` (on its lanes the cars may use, in turn, one behind the other)."""
        vt = self.controlled_type
        spacing = vt.length + vt.min_gap + 0.05
        lanes = [f"{edge}_{i}" for i in range(sumo.edge.getLaneNumber(edge))]
        lanes = [ln for ln in lanes if self._allows(ln)] or lanes[:1]
        return sum(max(1, int((sumo.lane.getLength(ln) + vt.min_gap) // spacing)) for ln in lanes)

    def fastest_route(self, a: str, b: str, vtype: str = CONTROLLED_TYPE) -> tuple[str, ...]:
        """``simulation.findRoute(a, b, vType=vtype).edges`` (() if there is none), from the type's
        :class:`FastestRoutes` table (built on first use; SUMO's own search for edges outside it)."""
        if vtype not in self._fastest:
            self.prepare_routes((vtype,))
        table = self._fastest[vtype]
        got = table.route(a, b) if table is not None else None
        return self.find_route(a, b, vtype).edges if got is None else got

    def find_route(self, a: str, b: str, vtype: str = CONTROLLED_TYPE) -> Route:
        """``simulation.findRoute(a, b, vType=vtype)``: SUMO's own search (a Dijkstra over the net)."""
        try:
            r = sumo.simulation.findRoute(a, b, vType=vtype)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
        return Route(tuple(r.edges), r.travelTime)

    def prepare_routes(self, vtypes=(CONTROLLED_TYPE,)) -> None:
        """Build the route tables of ``vtypes`` now (start-up), not at their first route."""
        for t in vtypes:
            self._fastest[t] = FastestRoutes(self, self.edges, t)

    def network_changed(self) -> None:
        """Edge speeds or permissions changed (lane speed limits, closures): the route tables are
        built again when next used."""
        self._fastest.clear()

    def edge_ids(self) -> list[str]:
        return list(sumo.edge.getIDList())

    @_traffic_errors
    def lane_count(self, edge: str) -> int:
        return sumo.edge.getLaneNumber(edge)

    def successor_edges(self, edge: str) -> set[str]:
        """The edges the lanes of ``edge`` lead to."""
        return {sumo.lane.getEdgeID(to) for i in range(self.lane_count(edge))
                for to, _ in self.lane_links(f"{edge}_{i}")}

    def lane_ids(self) -> list[str]:
        return list(sumo.lane.getIDList())

    def lane_shapes(self) -> dict[str, np.ndarray]:
        """Every lane's shape (internal lanes included), for geometry and plots."""
        return {l: np.array(sumo.lane.getShape(l), dtype=float) for l in sumo.lane.getIDList()}

    @_traffic_errors
    def lane_length(self, lane: str) -> float:
        return sumo.lane.getLength(lane)

    @_traffic_errors
    def lane_edge(self, lane: str) -> str:
        return sumo.lane.getEdgeID(lane)

    def lane_links(self, lane: str) -> list[tuple[str, str]]:
        """(next lane, internal lane on the way or "") per connection (``lane.getLinks``' first and fifth)
        that the cars' class may use: SUMO lists a connection whose lanes its permissions close (the
        lab-scale rebuilding closes tight signalled turns so) among the links, but no car may drive it."""
        try:
            links = sumo.lane.getLinks(lane)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
        return [(link[0], link[4]) for link in links if self._allows(link[0]) and (not link[4] or self._allows(link[4]))]

    def _allows(self, lane: str) -> bool:
        """May the cars' vehicle class (passenger) drive on ``lane``?"""
        got = self._allowed.get(lane)
        if got is None:  # (an empty allowed list is a lane closed to all, disallow="all", or open to all)
            allowed = sumo.lane.getAllowed(lane)
            got = "passenger" in allowed if allowed else "passenger" not in sumo.lane.getDisallowed(lane)
            self._allowed[lane] = got
        return got

    @_traffic_errors
    def lane_max_speed(self, lane: str) -> float:
        return sumo.lane.getMaxSpeed(lane)

    def set_lane_max_speed(self, lane: str, speed: float, routes_follow: bool = True) -> None:
        """``lane.setMaxSpeed``; travel times change with it, so the route tables are dropped
        (unless ``routes_follow`` is false: routes keep the speeds they were built with)."""
        try:
            sumo.lane.setMaxSpeed(lane, speed)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
        if routes_follow:
            self.network_changed()

    @_traffic_errors
    def lane_vehicles(self, lane: str) -> list[str]:
        return list(sumo.lane.getLastStepVehicleIDs(lane))

    def set_type_width(self, type_id: str, width: float) -> None:
        try:
            sumo.vehicletype.setWidth(type_id, width)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_type_parameter(self, type_id: str, key: str, value: str) -> None:
        try:
            sumo.vehicletype.setParameter(type_id, key, value)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    # --- vehicles ------------------------------------------------------------------

    def _start_slots(self, count: int | None) -> list[tuple[str, float]]:
        """(edge, front position) start places at rest, spread over the network without overlap.

        Edges are taken in a seeded random order, each once before any gets a
        second car; on an open net its entries are filled so first (those whose longest
        trip is at least half the longest entry's before the others, each from its start),
        then the other edges. ``count=None`` lists every place there is.
        """
        vt = self.controlled_type
        spacing = vt.length + vt.min_gap + 0.05
        order = [self._starts[i] for i in self.rng.permutation(len(self._starts))]
        groups = [order]
        if self.entries:  # open nets: the entries with the longest trips first, then the other entries
            trip = {e: self._longest_from(e) for e in self.entries}
            far = max(trip.values())
            groups = [[e for e in order if e in self.entries and trip[e] >= far / 2],
                      [e for e in order if e in self.entries and trip[e] < far / 2],
                      [e for e in order if e not in self.entries]]
        slots = []
        want = count if count is not None else 10**9
        for group in groups:
            per_edge = []
            for e in group:
                length = sumo.lane.getLength(f"{e}_0")
                per_edge.append((e, length, max(1, int((length + vt.min_gap) // spacing))))
            rounds = 0
            taken: dict[str, int] = {}
            while len(slots) < want and rounds < 1000:  # fill every edge once, then again where there is room
                added = False
                for e, length, cap in per_edge:
                    j = taken.get(e, 0)
                    if j < cap and len(slots) < want:
                        # (an entry fills from its start: a car there drives all of it)
                        pos = vt.length + j * spacing if e in self.entries else length - j * spacing
                        slots.append((e, min(max(pos, min(length, vt.length)), length)))
                        taken[e] = j + 1
                        added = True
                rounds += 1
                if not added:
                    break
        return slots

    def add_vehicles(self, count: int, *, prefix: str, type_id: str, routes: list[list[str]] | None = None,
                     insert_within_s: float = 10.0) -> list[str]:
        """Insert ``count`` vehicles at rest, spread over the network; returns their SUMO ids."""
        taken = len(self.controlled) + len(self.background)
        if routes:
            plan = []
            known = set(sumo.edge.getIDList())
            for i in range(count):  # explicit routes: edges are waypoints, each leg the fastest path
                way = list(routes[i])
                for e in way:
                    if e not in known:
                        raise RoutingError(f"route of {prefix}{i}: edge {e!r} is not in {self.net.net_file}")
                edges = [way[0]]
                for a, b in zip(way, way[1:]):
                    leg = sumo.simulation.findRoute(a, b, vType=CONTROLLED_TYPE).edges
                    if not leg:
                        raise RoutingError(f"route of {prefix}{i}: no connection from edge {a!r} to {b!r}")
                    edges += list(leg[1:])
                plan.append((edges, None, None))
            # a car starts at the beginning of its first edge; cars sharing one spread over it
            firsts = [edges[0] for edges, _, _ in plan]
            plan = [(e, "free" if firsts.count(e[0]) > 1 else "base", o) for e, _, o in plan]
            spare = []
        else:
            slots = self._start_slots(None)[taken:]
            if len(slots) < count:
                raise RoutingError(f"{count} cars do not fit on {self.net.net_file}: at most {len(slots)} start "
                                   f"places ({self.controlled_type.length} m cars, {self.controlled_type.min_gap} m gaps)")
            plan = [(self.random_route(e), f"{pos:.4f}", e) for e, pos in slots[:count]]
            spare = list(slots[count:])
        ids = [f"{prefix}{i}" for i in range(count)]
        self._ours.update(ids)
        attempt = {}

        def insert(vid, edges, depart_pos, origin=None):
            for _ in range(20):
                attempt[vid] = attempt.get(vid, -1) + 1
                rid = f"route_{vid}_{attempt[vid]}"
                sumo.route.add(rid, edges)
                try:
                    sumo.vehicle.add(vid, rid, typeID=type_id, depart="now", departPos=depart_pos,
                                     departSpeed="0", departLane="best" if self.sublanes else "first")
                    return
                except sumo.TraCIException as exc:  # e.g. a lane on the route is closed to this type
                    if routes:
                        raise RoutingError(f"route of {vid} cannot be driven: {exc}") from None
                    edges = self.random_route(origin)
            raise RoutingError(f"no drivable random route for {vid} from edge {origin}")

        for vid, (edges, pos, origin) in zip(ids, plan):
            insert(vid, edges, pos, origin)
        steps = 0
        while True:
            self.step()
            steps += 1
            present = set(sumo.vehicle.getIDList())
            for v in ids:  # hold inserted ones still until everyone is in
                if v in present:
                    sumo.vehicle.setSpeed(v, 0.0)
            missing = [v for v in ids if v not in present]
            if not missing:
                break
            if steps * self.step_s >= insert_within_s or (not spare and not routes and steps > 3):
                for v in missing:
                    try:
                        sumo.vehicle.remove(v)
                    except Exception:
                        pass
                raise RoutingError(
                    f"only {count - len(missing)} of {count} {prefix.rstrip('_')} vehicles fit on "
                    f"{self.net.net_file} (SUMO could not insert {', '.join(missing[:5])}"
                    f"{' ...' if len(missing) > 5 else ''})"
                )
            if spare and steps % 2 == 0:  # SUMO refused a start place: try another one
                for v in missing:
                    if not spare:
                        break
                    sumo.vehicle.remove(v)
                    e, pos = spare.pop(0)
                    insert(v, self.random_route(e), f"{pos:.4f}", e)
        for v in ids:
            sumo.vehicle.subscribe(v, SUBSCRIBED)
        self.changed(ids)  # (an id may have been used before)
        if self.open:
            self.park_at_border(ids)
        return ids

    def add_controlled(self, count: int, routes=None) -> list[str]:
        ids = self.add_vehicles(count, prefix="cpm_", type_id=CONTROLLED_TYPE, routes=routes)
        self.controlled += ids
        self.refresh()
        return ids

    def add_background(self, count: int, routes=None) -> list[str]:
        ids = self.add_vehicles(count, prefix="bg_", type_id=BACKGROUND_TYPE, routes=routes)
        self._no_sideways_standing(ids)
        self.background += ids
        self.refresh()
        return ids

    # --- routes --------------------------------------------------------------------

    def route_at(self, vid: str) -> tuple[tuple, int]:
        """(``vehicle.getRoute``, ``vehicle.getRouteIndex``) of ``vid``, without asking SUMO where
        nothing changed since: the edges are kept until :meth:`set_route` or :meth:`changed`, the
        index as long as the car is on the lane it was read on at every step since (SUMO's route
        index moves on only as a car enters the next edge; a step of a lab car is ~0.1 m, so it
        cannot leave a lane and come back to it within one). (Not subscribed: VAR_ROUTE_INDEX in the subscription made every
        SUMO step of a 1000-car loop ~25 % dearer, 4.6 -> 5.8 s per 20 simulated s.)"""
        edges = self._route_edges.get(vid)
        if edges is None:
            edges = self._route_edges[vid] = sumo.vehicle.getRoute(vid)
        idx = self._route_index.get(vid)
        if idx is None:
            idx = self._route_index[vid] = sumo.vehicle.getRouteIndex(vid)
            lane = (self.results.get(vid) or _NO_ROW).get(_p.LANE_ID)
            if lane:
                self._index_lane[vid] = lane
            else:  # (no lane to keep it by: read again after the next step)
                self._index_lane.pop(vid, None)
        return edges, idx

    def set_route(self, vid: str, edges) -> None:
        """``vehicle.setRoute`` (a route SUMO refuses raises TrafficError), keeping :meth:`route_at` right."""
        self.changed((vid,))
        try:
            sumo.vehicle.setRoute(vid, edges)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def changed(self, ids) -> None:
        """Vehicles whose route or place SUMO was told to change other than by :meth:`set_route`
        (:meth:`move_to_xy`, :meth:`move_to`, removed, inserted, or SUMO's API called directly):
        :meth:`route_at` reads them anew, now and after the next step (a move acts in the step)."""
        for v in ids:
            self._route_edges.pop(v, None)
            self._route_index.pop(v, None)
            self._index_lane.pop(v, None)
            self._changed.add(v)

    def hold(self, ids, hold: bool = True) -> None:
        """Stop vehicles where they are (speed 0) or hand them back to SUMO's car following."""
        for v in ids:
            if v in self.present:
                sumo.vehicle.setSpeed(v, 0.0 if hold else -1.0)

    def align_actions(self, ids, action_step_s: float) -> None:
        """Restart the vehicles' decision cycle now, so they change acceleration only at
        multiples of ``action_step_s`` from here (the planner's knots: between two knots
        each car's motion is then exactly quadratic, which a Hermite segment reproduces)."""
        for v in ids:
            sumo.vehicle.setActionStepLength(v, action_step_s, True)

    # --- one vehicle: state and requests ------------------------------------------------
    # (SUMO's getters and setters, its TraCIException raised as TrafficError)

    @_traffic_errors
    def vehicle_lane(self, vid: str) -> str:
        return sumo.vehicle.getLaneID(vid)

    @_traffic_errors
    def vehicle_lane_position(self, vid: str) -> float:
        return sumo.vehicle.getLanePosition(vid)

    @_traffic_errors
    def vehicle_position(self, vid: str) -> tuple[float, float]:
        return sumo.vehicle.getPosition(vid)

    @_traffic_errors
    def vehicle_speed(self, vid: str) -> float:
        return sumo.vehicle.getSpeed(vid)

    @_traffic_errors
    def vehicle_acceleration(self, vid: str) -> float:
        return sumo.vehicle.getAcceleration(vid)

    @_traffic_errors
    def vehicle_edge(self, vid: str) -> str:
        return sumo.vehicle.getRoadID(vid)

    @_traffic_errors
    def vehicle_type(self, vid: str) -> str:
        return sumo.vehicle.getTypeID(vid)

    @_traffic_errors
    def vehicle_length(self, vid: str) -> float:
        return sumo.vehicle.getLength(vid)

    def vehicle_params(self, vid: str) -> VehicleParams:
        V = sumo.vehicle
        try:
            return VehicleParams(V.getTypeID(vid), V.getLength(vid), V.getMinGap(vid), V.getDecel(vid),
                                 V.getActionStepLength(vid), V.getAccel(vid))
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_speed(self, vid: str, speed: float) -> None:
        try:
            sumo.vehicle.setSpeed(vid, speed)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_speed_mode(self, vid: str, mode: int) -> None:
        try:
            sumo.vehicle.setSpeedMode(vid, mode)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_speed_factor(self, vid: str, factor: float) -> None:
        try:
            sumo.vehicle.setSpeedFactor(vid, factor)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_max_lateral_speed(self, vid: str, speed: float) -> None:
        try:
            sumo.vehicle.setMaxSpeedLat(vid, speed)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def change_lane_relative(self, vid: str, offset: int, duration: float) -> None:
        try:
            sumo.vehicle.changeLaneRelative(vid, offset, duration)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def set_stop(self, vid: str, edge: str, pos: float, lane_index: int, duration: float) -> None:
        try:
            sumo.vehicle.setStop(vid, edge, pos, lane_index, duration)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def cancel_stop(self, vid: str) -> None:
        """``vehicle.resume`` where it stands at its stop, else ``replaceStop(vid, 0, "")`` (drops it)."""
        try:
            if sumo.vehicle.isStopped(vid):
                sumo.vehicle.resume(vid)
            else:
                sumo.vehicle.replaceStop(vid, 0, "")
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None

    def move_to_xy(self, vid: str, x: float, y: float, angle: float, keep_route: int = 1) -> None:
        """``vehicle.moveToXY(vid, "", -1, x, y, angle, keep_route)``; :meth:`route_at` reads it anew."""
        try:
            sumo.vehicle.moveToXY(vid, "", -1, x, y, angle, keep_route)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
        self.changed((vid,))

    def move_to(self, vid: str, lane: str, pos: float) -> None:
        """``vehicle.moveTo``; :meth:`route_at` reads it anew."""
        try:
            sumo.vehicle.moveTo(vid, lane, pos)
        except sumo.TraCIException as exc:
            raise TrafficError(str(exc)) from None
        self.changed((vid,))

    def extend_routes(self, ids) -> int:
        """Give vehicles on the last edge of their route a new random destination; returns how many."""
        n = 0
        for v in ids:
            if v not in self.present:
                continue
            route, idx = self.route_at(v)
            if idx >= len(route) - 4 and route[-1] not in self.exits:
                last = route[-1]
                near = self._destinations(last)
                for _ in range(20):
                    dest = near[self.rng.integers(len(near))]
                    if dest == last:
                        continue
                    edges = self.fastest_route(last, dest)
                    if len(edges) >= 2:
                        try:  # SUMO refuses routes that clash with its stops or closed lanes
                            self.set_route(v, list(route[idx:]) + list(edges[1:]))
                        except TrafficError:
                            continue
                        n += 1
                        break
        return n

    def repair_routes(self, ids) -> tuple[list[str], list[str]]:
        """Routes that can no longer be driven (a lane closed under them): the fastest way to the
        same destination, else to another reachable one. Returns (rerouted, unreachable)."""
        rerouted, unreachable = [], []
        for v in ids:
            if v not in self.present or sumo.vehicle.isRouteValid(v):
                continue
            route, idx = self.route_at(v)
            route, idx = list(route), max(idx, 0)
            vtype = sumo.vehicle.getTypeID(v)
            dests = [route[-1]] + [self.edges[k] for k in self.rng.permutation(len(self.edges))[:20]]
            done = False
            for dest in dests:
                if dest == route[idx]:
                    continue
                try:
                    edges = list(self.find_route(route[idx], dest, vtype).edges)
                    if len(edges) < 2:
                        continue
                    self.set_route(v, edges)
                except TrafficError:
                    continue
                if sumo.vehicle.isRouteValid(v):
                    done = True
                    break
            (rerouted if done else unreachable).append(v)
        return rerouted, unreachable

    def remove(self, vehicle_id: str) -> None:
        """Take a vehicle out of SUMO. Unsubscribe first: libsumo 1.28 fails every later step
        ("Vehicle ... is not known") when a subscribed vehicle is removed through the API."""
        sumo.vehicle.unsubscribe(vehicle_id)
        sumo.vehicle.remove(vehicle_id)
        self.changed((vehicle_id,))
        self._taken_out.append(vehicle_id)  # (SUMO's arrived list does not show these)

    def sumo_events(self) -> tuple[list[str], list[str]]:
        """Vehicles SUMO teleported and vehicles it removed (or that arrived) in the last step."""
        out, self._taken_out = self._taken_out, []
        return list(sumo.simulation.getStartingTeleportIDList()), list(sumo.simulation.getArrivedIDList()) + out

    # --- stepping ------------------------------------------------------------------

    def step(self) -> None:
        """One SUMO step; then the states of controlled and background vehicles as arrays."""
        sumo.simulationStep()
        self.refresh()

    def refresh(self) -> None:
        """Read the states again without stepping (after vehicles were added)."""
        self.time_s = sumo.simulation.getTime()
        if self.demand:
            self._adopt_departed()
        for v in self._changed:  # (moveToXY takes effect in the step: their routes are read anew)
            self._route_edges.pop(v, None)
            self._route_index.pop(v, None)
        self._changed.clear()
        results = sumo.vehicle.getAllSubscriptionResults()
        self.results = results  #: the subscribed vehicles' variables as read (SUBSCRIBED), by id
        kept, at = self._route_index, self._index_lane
        if kept:  # a route index stays while its car is on the lane it was read on (see route_at)
            for v in [v for v in kept if (results.get(v) or _NO_ROW).get(_p.LANE_ID) != at.get(v, _NO_LANE)]:
                del kept[v]
                at.pop(v, None)
        self.present = set(sumo.vehicle.getIDList())
        self.controlled_state = self._arrays(self.controlled, results)
        self.background_state = self._arrays(self.background, results)

    def _scale_demand_types(self) -> None:
        """Give the vehicle types of the route files' vehicles (SUMO's default type among them) the
        background type's size and dynamics, keeping their vehicle class (bus lanes stay theirs):
        their full-size values (4.3 m cars) would not fit a lab-scale net."""
        t = self.background_type
        vt = sumo.vehicletype
        for type_id in vt.getIDList():
            if type_id in (CONTROLLED_TYPE, BACKGROUND_TYPE) or type_id in self._scaled_types:
                continue
            self._scaled_types.add(type_id)
            vt.setLength(type_id, t.length)
            vt.setWidth(type_id, t.width)
            vt.setMinGap(type_id, t.min_gap)
            vt.setAccel(type_id, t.accel)
            vt.setDecel(type_id, t.decel)
            vt.setEmergencyDecel(type_id, t.emergency_decel)
            vt.setApparentDecel(type_id, t.decel)
            vt.setMaxSpeed(type_id, t.max_speed)
            vt.setTau(type_id, t.tau)
            vt.setImperfection(type_id, 0.0)
            vt.setMaxSpeedLat(type_id, t.lat_speed)
            vt.setMinGapLat(type_id, 0.03)

    def _no_sideways_standing(self, ids) -> None:
        """Background vehicles on multi-lane nets change lanes only while moving: the sublane model
        otherwise slides a standing vehicle sideways at its type's lateral speed (17 cm in one lane
        change at 1/18), into a car passing it. (The controlled cars' twins get their bound every
        step from their speed, ``set_max_lateral_speed``.)"""
        if self.sublanes:
            for v in ids:
                sumo.vehicle.setParameter(v, "laneChangeModel.lcMaxSpeedLatStanding", "0")

    def _adopt_departed(self) -> None:
        """The route files' vehicles that departed in the last step join :attr:`background` (so they
        are in the collision check) and the subscription."""
        new = [v for v in sumo.simulation.getDepartedIDList() if v not in self._ours]
        if not new:
            return
        self._scale_demand_types()  # (types a route file defines further down)
        for v in new:
            sumo.vehicle.subscribe(v, SUBSCRIBED)
            self._ours.add(v)
        self._no_sideways_standing(new)
        self.background += new

    def park_at_border(self, ids) -> None:
        """Vehicles whose route ends on an exit of an open net stop at its end (for good) rather than
        leave the net: a controlled car has nowhere to go beyond it."""
        for v in ids:
            route, _ = self.route_at(v)
            last = route[-1]
            if last not in self.exits:
                continue
            lanes = [i for i in range(sumo.edge.getLaneNumber(last)) if self._allows(f"{last}_{i}")]
            k = self._parked.get(last, 0)  # the cars sent to an exit park on its lanes in turn
            self._parked[last] = k + 1
            lane = lanes[k % len(lanes)]
            length = sumo.lane.getLength(f"{last}_{lane}")
            try:
                sumo.vehicle.setStop(v, last, max(length - 0.01, 0.0), lane, 1e9)
            except sumo.TraCIException as exc:
                raise RoutingError(f"vehicle {v} cannot park at the end of border edge {last}: {exc}") from None

    @staticmethod
    def _arrays(ids: list[str], results: dict) -> VehicleArrays:
        if not ids:  # (no background vehicles: every step)
            return _NO_VEHICLES
        rows = list(map(results.get, ids))
        if rows and all(rows):  # (every vehicle there, as mostly: whole columns at once, the same values)
            angle, speed, lane_pos, lateral, lateral_speed = np.array(list(map(_NUMBERS, rows)), dtype=np.float64).T.copy()
            x, y = np.array(list(map(_XY, rows)), dtype=np.float64).T.copy()
            return VehicleArrays(x, y, angle, speed, lane_pos, lateral, lateral_speed, list(map(_LANE, rows)),
                                 list(map(_ROAD, rows)), np.ones(len(rows), dtype=bool))
        n = len(ids)
        a = empty_arrays(n)
        for i, v in enumerate(ids):
            r = results.get(v)
            if not r:
                continue
            a.x[i], a.y[i] = r[_p.POSITION]
            a.angle[i] = r[_p.ANGLE]
            a.speed[i] = r[_p.SPEED]
            a.lane_pos[i] = r[_p.LANE_POSITION]
            a.lateral[i] = r[_p.LANE_POSITION_LAT]
            a.lateral_speed[i] = r[_p.SPEED_LAT]
            a.lane[i] = r[_p.LANE_ID]
            a.edge[i] = r[_p.ROAD_ID]
            a.present[i] = True
        return a

    def collisions(self) -> list[tuple[str, str]]:
        """Vehicle pairs SUMO itself saw collide in the last step."""
        return [(c.collider, c.victim) for c in sumo.simulation.getCollisions()]

    def layout(self) -> dict:
        """The network as the replay viewer draws it: lane shapes (internal lanes included, with
        their widths), junction areas, and each traffic light's controlled links as the points
        where they start (the end of the incoming lane), in the order of its state string."""
        lanes = [{"id": l, "w": round(float(sumo.lane.getWidth(l)), 4),
                  "shape": [[round(x, 4), round(y, 4)] for x, y in sumo.lane.getShape(l)]}
                 for l in sumo.lane.getIDList()]
        junctions = [[[round(x, 4), round(y, 4)] for x, y in sumo.junction.getShape(j)]
                     for j in sumo.junction.getIDList() if not j.startswith(":")]
        lights = []
        for tls in sumo.trafficlight.getIDList():
            points = []
            for links in sumo.trafficlight.getControlledLinks(tls):
                x, y = sumo.lane.getShape(links[0][0])[-1] if links else (float("nan"), float("nan"))
                points.append([round(x, 4), round(y, 4)])
            lights.append({"id": tls, "links": points})
        return {"lanes": lanes, "junctions": [j for j in junctions if len(j) >= 3], "traffic_lights": lights}

    def traffic_light_states(self) -> dict[str, str]:
        """Each traffic light's signal state string (one of rRyYgGuos per controlled link)."""
        return {tls: sumo.trafficlight.getRedYellowGreenState(tls) for tls in self.traffic_lights}

    def close(self, keep_loaded: bool = False) -> None:
        """End the simulation; ``keep_loaded`` leaves SUMO loaded so that the next world in this
        process reloads it (``load``: faster than a new start, e.g. for an env's reset)."""
        if SumoWorld._running:
            if keep_loaded:
                SumoWorld._running, SumoWorld._loaded = False, True
                return
            try:
                sumo.close()
            finally:
                SumoWorld._running = SumoWorld._loaded = False

    @staticmethod
    def close_any() -> None:
        """Close the process's simulation whoever opened it (a run that raised may leave it open)."""
        try:
            sumo.close()
        except Exception:  # noqa: BLE001 - nothing open
            pass
        SumoWorld._running = SumoWorld._loaded = False

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
