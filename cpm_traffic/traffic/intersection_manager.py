"""Runtime intersection manager: space reservations ("movement authorities") in SUMO.

Why: on the CPM Lab map every stretch of road is a junction (lane-change X's,
merges, diverges, the centre crossing) and junctions meet at 0.1 m port
edges, shorter than a car. SUMO's own right of way then lets cars stop inside
junctions and builds yield cycles; 20 cars gridlock within half a minute.
The lab's own central routing avoids that by reserving space; this module
does the same on top of SUMO, every SUMO step:

* **Space.** Every lane (internal junction lanes and port edges) is sampled
  every ``spacing`` metres; points of different lanes closer than
  ``conflict_distance`` that are not one after the other on a path conflict
  (:class:`~cpm_traffic.traffic.conflict_map.ConflictMap`).
* **Authority.** Each vehicle owns a stretch of its path, from its rear
  (front minus length minus ``margin``) to the end of its *authority*, which
  always ends at the end of a port edge (the entry of a junction; a car
  standing there reaches back into the previous connection only). Authorities
  of different vehicles never conflict; on the *same* lane they may overlap
  (SUMO's car following keeps the cars apart there).
* **Grants.** When a vehicle's front comes within its braking distance plus
  ``horizon`` of its authority end (braking from its next action point: SUMO
  vehicles change acceleration only every action step), it asks to extend the authority by its next
  connection (the internal lanes to the next port) plus that port. Requests
  are served first come, first served (time of the first request, then vehicle
  id); a request is granted if the extension conflicts with no other
  vehicle's owned stretch. A granted car therefore always has a place to
  stand at the end of what it enters: it never has to stop where it blocks
  someone who has right of way (the "can leave it" rule, over whole chains
  of short junctions, because the next port is the only place it may stop).
* **Hold.** A vehicle whose request is denied gets a SUMO stop at the end of
  its authority (``vehicle.setStop``, far enough ahead to brake normally);
  on a later grant the stop is removed (or the car resumed). Stops do not
  interfere with ``setSpeed`` holds of other components (runner, footprint
  guard).

* **Gridlock rings.** A car that has waited ``reroute_after`` seconds for its
  next connection takes another free connection from the port it stands at
  (``vehicle.setRoute``: that connection, then the fastest route on to its old
  destination). Without this, loops fill up one car per port and lock.
* **Wait-for cycles.** Every ``cycle_every`` steps the denied requests of
  standing cars form a graph (car -> the waiting cars its extension waits
  for); in each cycle the youngest request gives way (see ``_break_cycles``).

SUMO then only does car following: the managed vehicles' speed mode drops
SUMO's right-of-way checks (``ignore_sumo_right_of_way``, default; with SUMO's
yielding left on, cars wait for held foes and the map still locks), and their
vehicle types get ``jmIgnoreKeepClearTime=0`` (SUMO otherwise refuses to
leave a junction onto a 0.1 m port that cannot take the whole car).

Deterministic: no wall clock, no randomness, all iteration sorted. Assumes
single-lane edges (as in the converted CommonRoad maps). It reads and steers SUMO through its
:class:`~cpm_traffic.traffic.provider.TrafficProvider` only.
"""

from __future__ import annotations

import itertools
import math

from dataclasses import dataclass, field

import numpy as np
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from cpm_traffic.kernels.conflicts import _conflict_kernel_f32, _conflict_last_f32
from cpm_traffic.traffic.conflict_map import ConflictMap
from cpm_traffic.traffic.provider import LANE_ID as _LANE_ID
from cpm_traffic.traffic.provider import LANE_POSITION as _LANE_POS
from cpm_traffic.traffic.provider import SPEED as _SPEED
from cpm_traffic.traffic.provider import TrafficError, TrafficProvider

__all__ = ["IntersectionManager"]

_PY_NUMBERS = (float, int)  #: the types ``_bound`` rounds to float32


def _asks(gap: float, v: float, b: float, act: float, dt: float, horizon: float, vid: str, acceleration,
          a_max: float = math.inf) -> bool:
    """Does a car ``gap`` short of its authority end, at speed ``v``, ask to extend it? Within its
    braking distance (deceleration ``b``) plus ``horizon`` and a step (``dt``) of its next action
    point: a SUMO vehicle keeps its acceleration for up to one action step (``act``) before it
    brakes for a stop set now (the runner's action step is the trajectory period, 0.2 s); ask
    early enough to stop at the authority end from there (else SUMO drops the stop and the car
    runs into the junction).

    The acceleration (``acceleration(vid)``) is read only when the answer depends on it: the bound
    grows with a >= 0 (each operation rounds monotonically for v >= 0, 0 < b, dt > 0; 2 b must not
    overflow), so a car that asks at a = 0 asks at any a (``tests/equivalence/test_im_fast_paths.py``),
    and one that does not ask at ``a_max`` (finite), the most its acceleration can be, asks at no a.
    (The manager passes the vehicle's accel plus a rounding margin: SUMO's acceleration, a speed
    difference over a step, came within 7e-16 of it on the lab map and grid:8x8.)"""
    v1, reach = v, 0.0
    if act > dt:
        if v >= 0.0 and 0.0 < b < 1e300 and dt > 0.0:
            if gap <= v * act + v * v / (2 * b) + horizon + v * dt:
                return True
            if 0.0 <= a_max < 1e300:
                v1 = v + a_max * act
                if not gap <= v * act + a_max * act * act / 2 + v1 * v1 / (2 * b) + horizon + v1 * dt:
                    return False
        a = max(acceleration(vid), 0.0)
        v1, reach = v + a * act, v * act + a * act * act / 2
    return gap <= reach + v1 * v1 / (2 * b) + horizon + v1 * dt


@dataclass(slots=True)
class _Car:
    vid: str
    length: float
    lanes: list[str] = field(default_factory=list)  #: path: lanes driven (oldest kept as long as the rear needs) + authority
    start: list[float] = field(default_factory=list)  #: path position of each lane's start
    idx: int = 0  #: index in ``lanes`` of the lane the front is on
    end_idx: int = 0  #: authority ends at the end of lanes[end_idx] (a port edge)
    front: float = 0.0  #: path position of the front
    asked_at: float | None = None  #: time of the first pending request (FCFS key)
    stop: tuple[str, float] | None = None  #: SUMO stop we set (edge, pos)
    speed_held: bool = False  #: held by setSpeed(0) (only a car first seen inside a junction)
    unchained: bool = False  #: gave way in a wait-for cycle: asks for its next connection alone
    #: SUMO's per-vehicle constants, read when the car is first seen (as ``length``): nothing in the
    #: package changes them later (the runner aligns action steps before the manager starts)
    min_gap: float = 0.0
    decel: float = 0.0
    action_step: float = 0.0
    a_max: float = math.inf  #: m/s^2, its accel with a rounding margin: its acceleration is not above it (``_asks``)
    stop_len: float = 0.0  #: 2 (length + min gap): a lane this long takes a queue (``_may_stop``)

    @property
    def end(self) -> float:
        return self.start[self.end_idx] + self._len[self.end_idx]

    _len: list[float] = field(default_factory=list)
    _next: tuple | None = field(default=None, repr=False, compare=False)  #: (key, answer) of the last _next_connection
    _plan: tuple | None = field(default=None, repr=False, compare=False)  #: (key, plan) of the last _detour


_MAPS: dict = {}  #: the last ConflictMap built in this process, by its inputs


def _conflict_map(shapes, lengths, successors, conflict_distance, follow_distance, slack) -> ConflictMap:
    """The conflict map of these lanes: built once per process for the same inputs (a ConflictMap
    is not changed after it is built), so a new run on the same network, e.g. an env's reset,
    does not rebuild it."""
    key = (tuple(sorted((l, np.asarray(xy).tobytes()) for l, xy in shapes.items())),
           tuple(sorted(lengths.items())), tuple(sorted((l, tuple(v)) for l, v in successors.items())),
           conflict_distance, follow_distance, tuple(sorted((slack or {}).items())))
    cm = _MAPS.get(key)
    if cm is None:
        _MAPS.clear()
        cm = _MAPS[key] = ConflictMap(shapes, lengths, successors, conflict_distance=conflict_distance,
                                      follow_distance=follow_distance, slack=slack)
    return cm


_TABLES: dict = {}  #: the last network's lane tables in this process, by the world's ``static_key``


def _lane_tables(world: TrafficProvider) -> tuple:
    """(length, edge_of, internal, chain, pred, successors, shapes) of the world's lanes, built once
    per process for a world whose ``static_key`` (the net and additional files it loaded, as
    :class:`~cpm_traffic.traffic.world.SumoWorld` names them) was seen before: an env's reset
    loads the same net every episode, and asking SUMO for 9000 lanes' links and shapes was
    ~0.25 s of a 500-car reset on grid:16x16. A provider without a ``static_key`` is read anew."""
    key = getattr(world, "static_key", None)
    if key is not None and key in _TABLES:
        return _TABLES[key]
    lanes = sorted(world.lane_ids())
    length = {l: world.lane_length(l) for l in lanes}
    edge_of = {l: world.lane_edge(l) for l in lanes}
    internal = {l for l in lanes if l.startswith(":")}
    succ: dict[str, list[str]] = {}
    chain: dict[tuple[str, str], list[str]] = {}
    links = {l: world.lane_links(l) for l in lanes}
    for l in lanes:
        succ[l] = [via or to for to, via in links[l]]
    for l in lanes:
        if l in internal:
            continue
        for to, via in links[l]:
            seq, nxt = [], via or to
            while nxt in internal:
                seq.append(nxt)
                nxt = succ[nxt][0]
            seq.append(nxt)
            chain.setdefault((l, edge_of[nxt]), seq)
    pred: dict[str, list[str]] = {}
    for l, ss in succ.items():
        for s in ss:
            pred.setdefault(s, []).append(l)
    tables = (length, edge_of, internal, chain, pred, succ, world.lane_shapes())
    if key is not None:
        _TABLES.clear()
        _TABLES[key] = tables
    return tables


class IntersectionManager:
    """Grants space to the vehicles of ``world`` first come, first served; call :meth:`step` after
    every step of the world."""

    def __init__(self, world: TrafficProvider, *, conflict_distance: float = 0.125, follow_distance: float = 0.35, margin: float = 0.03,
                 horizon: float = 0.15, decel: float | None = None, ignore_sumo_right_of_way: bool = True,
                 reroute_after: float | None = 2.0, vehicles=None, stop_ok=None, slack=None,
                 chain_patience: float = 10.0, cycle_every: int = 10):
        self.conflict_distance, self.follow_distance = conflict_distance, follow_distance
        #: ``slack``: lane -> how far driven paths may lie off its shape (widens its conflicts).
        #: ``stop_ok(incoming lane, port)``: may a car stand at the end of this short port when it
        #: came in on that lane? (``None``: everywhere.) Where not, grants chain on to the next port.
        self.stop_ok = stop_ok
        self.chain_patience = chain_patience
        self.rebook_after = 30.0  #: s a request without a next connection waits before the car is booked anew
        self.cycle_every = cycle_every  #: steps between looks for wait-for cycles (0: never)
        self.cycle_log: list[tuple[float, list[str]]] = []
        self._steps = 0
        self._stop_ok_cache: dict[tuple[str, str], bool] = {}
        self.margin, self.horizon, self.decel = margin, horizon, decel
        self.ignore_sumo_right_of_way = ignore_sumo_right_of_way
        self.reroute_after = reroute_after
        self.only = None if vehicles is None else set(vehicles)
        self.world = world
        #: lane -> length, lane -> edge, the internal lanes, (normal lane, next edge) -> lanes from
        #: after the lane to the next edge's lane (internal ..., next lane), lane -> predecessors
        #: (read, never changed: shared by the managers of one network in this process)
        self.length, self.edge_of, self.internal, self.chain, self.pred, succ, shapes = _lane_tables(world)
        self.map = _conflict_map(shapes, self.length, succ, conflict_distance, follow_distance, slack)
        self.cars: dict[str, _Car] = {}
        self._types: set[str] = set()
        self.stats = dict(grants=0, denials=0, stops_set=0, forced=0, detours=0)
        self.rerouted: set[str] = set()  #: vehicles whose route changed in the last step (planners re-read it)
        self._ends = self._on = None  # cars by authority end / by path lane, while requests are served (_index)
        self._indexed: dict[str, tuple] = {}  # vid -> (car, its lanes, its end lane) as they are in the index
        self._synced = False  # the index is up to date with the cars (from the requests to the end of step)
        self._dirty: set[str] = set()  # cars whose path may differ from their index record (_sync_index)
        self._blocked_by: dict[str, dict[tuple, tuple]] = {}  # vid -> {ext: (how, vehicle) that blocked it last}
        self._chain_by_lane = None  # lane -> [(next edge, chain, chain as a tuple)] in sorted(self.chain) order (_detour)
        self._lane_now: dict[str, str] = {}  # vid -> its lane, of the cars that ask, while a step runs
        self._speed_now: dict[str, float] = {}  # vid -> its speed, of the cars that ask, while a step runs
        self._rears_now: dict[str, tuple] = {}  # lane -> (its cars, their rears), while a step runs
        self._states_now: dict = {}  # the step's states, while a step runs
        self._in_step = False
        self._ext_tables = None  # (the conflict map, {extension: its lane pair table}), for _conflicts (_ext_table)

    # --- per step --------------------------------------------------------------------------

    def step(self, states: dict | None = None) -> None:
        """Update every managed vehicle's position, release passed space, serve requests.

        ``states``: vehicle id -> its row of the world's ``results`` where it is still what the
        world's getters return now (read after the last step, nothing moved since): their lane,
        position and speed are taken from there instead of asked one by one."""
        self._in_step = True
        try:
            self._step(states or {})
        finally:
            self._in_step = False

    def _step(self, states: dict) -> None:
        self.rerouted = set()
        world = self.world
        time = world.time_s
        present = sorted(world.present)
        if self.only is not None:
            present = [v for v in present if v in self.only]
        here = set(present)
        for vid in [v for v in self.cars if v not in here]:
            del self.cars[vid]
            self._blocked_by.pop(vid, None)
            self._dirty.add(vid)
        cars, length, horizon, margin = self.cars, self.length, self.horizon, self.margin
        requests, waiting = [], {}
        dt = world.delta_t
        acceleration = world.vehicle_acceleration
        decel = self.decel
        self._lane_now = lanes_now = {}  # vid -> its lane now, of the cars that ask (the edge it is on: _detour)
        self._speed_now = speeds = {}  # vid -> its speed now, of the cars that ask (a denied car standing: waiting)
        self._rears_now = {}  # lane -> (its cars, their rears), as read this step (_rears)
        self._states_now = states
        # (each car's update and request look at that car alone: one pass over the cars)
        for vid in present:
            r = states.get(vid)
            if r is not None:
                lane, pos = r[_LANE_ID], r[_LANE_POS]
            else:
                lane, pos = world.vehicle_lane(vid), world.vehicle_lane_position(vid)
            if lane not in length:  # between lanes (moved by moveToXY, teleporting): next step
                continue
            c = cars.get(vid)
            if c is None:
                self._add(vid, lane, pos)
                c = cars[vid]
            else:
                # _advance's own test inline: still on its lane, and its first lane not left behind
                # (nothing to drop, only the front moves)
                k, e = c.idx, c.end_idx
                if c.lanes[k] == lane and (not k or not e or not c.start[0] + c._len[0] < (c.start[k] + pos) - c.length - margin - 1e-9):
                    c.front = c.start[k] + pos
                else:
                    self._advance(c, lane, pos)
                    c = cars[vid]
            v = r[_SPEED] if r is not None else world.vehicle_speed(vid)
            e = c.end_idx
            gap, b, act = c.start[e] + c._len[e] - c.front, decel or c.decel, c.action_step
            # _asks's tests without the acceleration inline: within braking distance asks; not
            # within it at the most acceleration does not
            if act > dt and v >= 0.0 and 0.0 < b < 1e300 and dt > 0.0:
                if gap <= v * act + v * v / (2 * b) + horizon + v * dt:
                    asks = True
                else:
                    a_max = c.a_max
                    if 0.0 <= a_max < 1e300:
                        v1 = v + a_max * act
                        asks = gap <= v * act + a_max * act * act / 2 + v1 * v1 / (2 * b) + horizon + v1 * dt \
                            and _asks(gap, v, b, act, dt, horizon, vid, acceleration, a_max)
                    else:
                        asks = _asks(gap, v, b, act, dt, horizon, vid, acceleration, a_max)
            else:
                asks = _asks(gap, v, b, act, dt, horizon, vid, acceleration, c.a_max)
            if asks:
                if c.asked_at is None:
                    c.asked_at = time
                requests.append((c.asked_at, vid))
                lanes_now[vid], speeds[vid] = lane, v  # (what a request reads: _detour, waiting)
        self._sync_index()
        for asked, vid in sorted(requests):
            c = self.cars[vid]
            # chained through curves first; after `chain_patience` the next port will do (a car may
            # then stand in a curve, which beats waiting in a ring of chains forever)
            ext = self._next_connection(c, chain=not c.unchained and time - asked < self.chain_patience)
            if ext is None and self._arrives(c):
                continue  # its route ends on the lane it owns: SUMO takes it out there
            if ext is None and time - asked >= self.rebook_after:
                # its bookkeeping lost its route (a twin put back by moveToXY, a route changed
                # under it): start over from where it is
                c = self._rebook(c)
                c.asked_at = time  # (booked anew at most every rebook_after)
                self.stats["rebooked"] = self.stats.get("rebooked", 0) + 1
                ext = self._next_connection(c, chain=False)
            if ext is not None and self._free(c, ext):
                self._grant(c, ext)
            elif self.reroute_after is not None and time - asked >= self.reroute_after and self._detour(c):
                self.stats["detours"] += 1
            else:
                self._deny(c)
                if ext is not None and speeds[vid] < 1e-3:  # (SUMO's speed: no SUMO step since)
                    waiting[vid] = ext
        if self.cycle_every and self._steps % self.cycle_every == 0:
            self._break_cycles(waiting, time)
        self._steps += 1
        self._synced = False  # (brought up to date for the next step's requests: _sync_index)

    # --- wait-for cycles -------------------------------------------------------------------

    def wait_for(self, waiting: dict[str, list[str]]) -> dict[str, list[str]]:
        """The wait-for graph among denied requests: car -> the waiting cars its extension waits for."""
        return {vid: sorted({o for o in self._blocking(self.cars[vid], ext, among=waiting) if o != vid})
                for vid, ext in sorted(waiting.items())}

    @staticmethod
    def cycles(graph: dict[str, list[str]]) -> list[list[str]]:
        """The strongly connected parts of ``graph`` with more than one car (its wait-for cycles; a car
        never waits for itself), each sorted, in sorted order (scipy's strongly connected components:
        the parts are the graph's, whatever order a search visits it in, and sorted so is the list)."""
        nodes = sorted(set(graph).union(*graph.values()))
        if len(nodes) < 2:
            return []
        # a car in a cycle waits for someone and is waited for: fewer than two such cars, no cycle
        # (the usual case, answered without the graph's matrix)
        waits, waited_for = {v for v, ws in graph.items() if ws}, set().union(*graph.values())
        if len(waits & waited_for) < 2:
            return []
        # nor is a car that waits for no car, or that no car waits for, among those not dropped so
        # far: dropped one after the other, fewer than two left means no cycle (the usual case
        # with a queue behind a car, answered without the matrix)
        succ = {v: set(ws) for v, ws in graph.items()}
        pred: dict[str, set] = {v: set() for v in nodes}
        for v, ws in succ.items():
            for w in ws:
                pred[w].add(v)
        n_out = {v: len(succ.get(v, ())) for v in nodes}
        n_in = {v: len(pred[v]) for v in nodes}
        todo = [v for v in nodes if not n_out[v] or not n_in[v]]
        gone = set()
        while todo:
            v = todo.pop()
            if v in gone:
                continue
            gone.add(v)
            for w in succ.get(v, ()):
                n_in[w] -= 1
                if not n_in[w]:
                    todo.append(w)
            for u in pred[v]:
                n_out[u] -= 1
                if not n_out[u]:
                    todo.append(u)
        if len(nodes) - len(gone) < 2:
            return []
        index = {v: i for i, v in enumerate(nodes)}
        src = [index[v] for v, ws in graph.items() for _ in ws]
        dst = [index[w] for ws in graph.values() for w in ws]
        adjacency = csr_matrix((np.ones(len(src)), (src, dst)), shape=(len(nodes), len(nodes)))
        _, label = connected_components(adjacency, directed=True, connection="strong")
        parts: dict[int, list[str]] = {}
        for v, k in zip(nodes, label.tolist()):
            parts.setdefault(k, []).append(v)  # (nodes in sorted order: each part sorted)
        return sorted(p for p in parts.values() if len(p) > 1)

    def _break_cycles(self, waiting: dict[str, list[str]], time: float) -> None:
        """Standing cars whose requests wait for each other in a ring wait forever (first come, first
        served cannot order a ring). The youngest request of each ring gives way: a chained request
        asks for its next connection alone from now on (a curve to stand in beats the ring); a
        plain one is booked anew from where the car stands (drops bookings it no longer needs) and
        takes that connection, or another one, if it is free now."""
        if len(waiting) < 2:
            return
        for part in self.cycles(self.wait_for(waiting)):
            self.stats["cycles"] = self.stats.get("cycles", 0) + 1
            self.cycle_log.append((time, part))
            vid = max(part, key=lambda v: (self.cars[v].asked_at, v))
            c = self.cars[vid]
            if not c.unchained and waiting[vid] != self._next_connection(c, chain=False):
                c.unchained = True
                self.stats["unchained"] = self.stats.get("unchained", 0) + 1
                ext = self._next_connection(c, chain=False)
            else:
                c = self._rebook(c)
                self.stats["rebooked"] = self.stats.get("rebooked", 0) + 1
                ext = self._next_connection(c, chain=False)
            if ext is not None and self._free(c, ext):
                self._grant(c, ext)
            elif self.reroute_after is not None and self._detour(c):
                self.stats["detours"] += 1
            else:
                self._deny(c)

    def _rebook(self, c: _Car) -> _Car:
        """Start ``c`` over from where it is, keeping its place in line and a hold by speed. A SUMO
        stop not at its new authority end is removed (``_deny`` sets the right one)."""
        vid, asked, held, stop = c.vid, c.asked_at, c.speed_held, c.stop
        self._index_car(c, False)
        self._add(vid, self.world.vehicle_lane(vid), self.world.vehicle_lane_position(vid))
        c = self.cars[vid]
        c.asked_at, c.speed_held = asked, held
        lane = c.lanes[c.end_idx]
        if stop is not None and stop != (self.edge_of[lane], self.length[lane]):
            self._unstop(c, stop)
        else:
            c.stop = stop
        self._index_car(c, True)
        return c

    # --- bookkeeping -----------------------------------------------------------------------

    def _add(self, vid: str, lane: str, pos: float) -> None:
        world = self.world
        p = world.vehicle_params(vid)
        if self.ignore_sumo_right_of_way:
            world.set_speed_mode(vid, 0b100111)  # safe speed, accel, decel; no right of way
        if p.type_id not in self._types:  # SUMO must not hold cars short of a junction they cannot clear
            world.set_type_parameter(p.type_id, "junctionModel.jmIgnoreKeepClearTime", "0")
            self._types.add(p.type_id)
        c = _Car(vid, p.length, min_gap=p.min_gap, decel=p.decel, action_step=p.action_step,
                 a_max=p.accel * (1 + 1e-9) + 1e-12,
                 stop_len=2 * (p.length + p.min_gap))
        seq = [lane]
        entry = lane
        if lane in self.internal:  # first seen inside a junction (e.g. it crept off its start port)
            while entry in self.internal:
                entry = sorted(self.pred.get(entry, []))[0]
            seq = [entry]
            l = lane
            back = []
            while l != entry:
                back.append(l)
                l = sorted(self.pred[l])[0]
            seq += back[::-1]
        # the rear may reach back into the lanes before the entry: own their ends (all of them, unknown which)
        tails = sorted(self.pred.get(entry, []))
        c.lanes, c.start, c._len = [], [], []
        for p in tails:  # tails of possible predecessors, all placed just behind the entry's start
            c.lanes.append(p)
            c.start.append(-self.length[p])
            c._len.append(self.length[p])
        self._extend(c, seq, 0.0)
        c.idx = len(c.lanes) - 1
        c.end_idx = len(tails)  # authority ends at the end of the entry (behind the front if inside)
        c.front = c.start[c.idx] + pos
        self.cars[vid] = c
        if c.end < c.front:
            self.stats["forced"] += 1

    def _extend(self, c: _Car, lanes, base: float) -> None:
        """Append ``lanes`` to ``c``'s path, the first starting at path position ``base``."""
        self._dirty.add(c.vid)
        for l in lanes:
            c.lanes.append(l)
            c.start.append(base)
            c._len.append(self.length[l])
            base += self.length[l]

    def _advance(self, c: _Car, lane: str, pos: float) -> None:
        if c.lanes[c.idx] != lane:
            for k in range(c.idx + 1, len(c.lanes)):
                if c.lanes[k] == lane:
                    c.idx = k
                    break
            else:
                ext = self._next_connection(c) if c.idx >= c.end_idx else None
                if ext and lane in ext and len(c.lanes) == c.end_idx + 1:
                    # crept past the end of its authority (a stop is met a hair late): note where it is
                    self._extend(c, ext[: ext.index(lane) + 1], c.end)
                    c.idx = len(c.lanes) - 1
                    self.stats["overruns"] = self.stats.get("overruns", 0) + 1
                else:  # off its path (route changed under it): start over from here, keep its holds
                    stop, held = c.stop, c.speed_held
                    self._add(c.vid, lane, pos)
                    self.cars[c.vid].stop, self.cars[c.vid].speed_held = stop, held
                    return
        start, idx = c.start, c.idx
        c.front = front = start[idx] + pos
        rear = front - c.length - self.margin
        drop = 0  # (the lane its authority ends on stays: a car that crept past it still asks from there)
        keep = idx if idx < c.end_idx else c.end_idx
        lens = c._len
        while drop < keep and start[drop] + lens[drop] < rear - 1e-9:
            drop += 1
        if drop:
            del c.lanes[:drop], c.start[:drop], c._len[:drop]
            self._dirty.add(c.vid)
            c.idx -= drop
            c.end_idx -= drop

    def owned(self, c: _Car) -> list[tuple[str, float, float]]:
        """(lane, from, to) stretches the car owns: rear to authority end."""
        rear = c.front - c.length - self.margin
        out = []
        for k in range(max(c.end_idx, c.idx) + 1):
            a, b = c.start[k], c.start[k] + c._len[k]
            if b < rear:
                continue
            out.append((c.lanes[k], max(0.0, rear - a), c._len[k] if k <= c.end_idx else c.front - a))
        return out

    def _next_connection(self, c: _Car, chain: bool = True) -> list[str] | None:
        last = c.lanes[c.end_idx]
        if last in self.internal:
            return None
        route, ridx = self._route_at(c.vid)
        # A denied car asks again the next step, mostly with nothing changed: the answer is a function
        # of the key (its path, where it is on it, its route and the place on it, ``chain``; the maps
        # and the car's constants do not change), kept with the car for the next call.
        key = (ridx, chain, c.idx, c.end_idx, route, tuple(c.lanes))
        memo = c._next
        if memo is not None and memo[0] == key:
            return memo[1]
        ext = self._next_connection_of(c, route, ridx, last, chain)
        c._next = (key, ext)
        return ext

    def _next_connection_of(self, c: _Car, route: tuple, ridx: int, last: str, chain: bool) -> list[str] | None:
        # number of normal lanes between the front's edge and the authority end
        normal_front = c.idx
        while normal_front > 0 and c.lanes[normal_front] in self.internal:
            normal_front -= 1
        internal = self.internal
        j = ridx + 1
        for l in c.lanes[normal_front + 1 : c.end_idx + 1]:
            if l not in internal:
                j += 1
        if j >= len(route) or route[j - 1] != self.edge_of[last]:
            return None
        ext = self.chain.get((last, route[j]))
        # a car must not stand where starting again would curve too tightly: chain on through it
        while chain and ext is not None and j + 1 < len(route) and not self._may_stop(c, ext):
            more = self.chain.get((ext[-1], route[j + 1]))
            if more is None:
                break
            ext, j = ext + more, j + 1
        return ext

    def _may_stop(self, c: _Car, ext: list[str]) -> bool:
        """May ``c`` stand at the end of ``ext``? Long lanes: anywhere (a queue stops where it ends)."""
        if self.stop_ok is None or len(ext) < 2:
            return True
        if self.length[ext[-1]] >= c.stop_len:
            return True
        key = (ext[-2], ext[-1])
        ok = self._stop_ok_cache.get(key)
        if ok is None:
            ok = self._stop_ok_cache[key] = bool(self.stop_ok(*key))
        return ok

    def _arrives(self, c: _Car) -> bool:
        last = c.lanes[c.end_idx]
        if last in self.internal:
            return False
        route, ridx = self._route_at(c.vid)
        return route[-1] == self.edge_of[last] and self.edge_of[last] in route[ridx:]

    def _route_at(self, vid: str) -> tuple[tuple, int]:
        """(route edges, route index) of ``vid``: the world's ``route_at`` (kept across steps until a
        route changes; a request asks for them several times)."""
        return self.world.route_at(vid)

    def _detour(self, c: _Car) -> bool:
        """A car waiting too long takes another free connection from where it stands (breaks gridlock rings)."""
        last = c.lanes[c.end_idx]
        if last in self.internal or c.end < c.front - 1e-6:
            return False
        route, ridx = self._route_at(c.vid)
        lane_now = self._lane_now.get(c.vid) if self._in_step else None  # (the lane SUMO gave this step)
        road = self.edge_of[lane_now] if lane_now is not None else self.world.vehicle_edge(c.vid)
        # what follows up to the free test is a function of the key (as _next_connection's answer)
        key = (ridx, c.idx, c.end_idx, road, route, tuple(c.lanes))
        memo = c._plan
        if memo is None or memo[0] != key:
            memo = c._plan = (key, self._detour_plan(c, route, ridx, road, last))
        plan = memo[1]
        if plan is None:
            return False
        head, dest, alternatives = plan
        for nxt, ext, ext_key in alternatives:
            if not self._free(c, ext, ext_key):
                continue
            tail = [nxt]
            if dest != nxt:
                edges = self.world.fastest_route(nxt, dest, self.world.vehicle_type(c.vid))
                if edges:
                    tail = list(edges)
            try:
                self.world.set_route(c.vid, list(head) + tail)
                self.rerouted.add(c.vid)
            except TrafficError:
                continue
            self._grant(c, ext)
            return True
        return False

    def _detour_plan(self, c: _Car, route: tuple, ridx: int, road: str, last: str):
        """(the route's head to the authority end, its destination, the other connections from there
        as (next edge, chain, chain as a tuple)) of :meth:`_detour`, None where it cannot detour."""
        if road != route[ridx]:
            return None
        internal = self.internal
        j = ridx + 1  # (ridx + the number of normal lanes after the front's, + 1)
        for l in c.lanes[c.idx + 1 : c.end_idx + 1]:
            if l not in internal:
                j += 1
        head = route[ridx:j]
        if not head or head[-1] != self.edge_of[last]:
            return None
        planned = route[j] if j < len(route) else None
        by_lane = self._chain_by_lane
        if by_lane is None:  # the chains from each lane, in the order of sorted(self.chain) (built once)
            by_lane = self._chain_by_lane = {}
            for (lane, nxt), ext in sorted(self.chain.items()):
                by_lane.setdefault(lane, []).append((nxt, ext, tuple(ext)))
        return head, route[-1], [a for a in by_lane.get(last, ()) if a[0] != planned]

    def _index(self) -> None:
        """Cars by the lane their authority ends on and by the lanes on their path (kept up to date
        by :meth:`_grant` while requests are served), so a request looks at nearby cars only."""
        self._ends: dict[str, set[str]] = {}
        self._on: dict[str, set[str]] = {}
        self._indexed = {}
        for vid, o in self.cars.items():
            self._index_car(o, True)
        self._dirty.clear()
        self._synced = True

    def _sync_index(self) -> None:
        """The index of :meth:`_index`, kept from step to step: only the cars whose path or authority
        end changed since they were indexed (moved on, booked anew, removed) are indexed again: the
        cars the manager changed the path of or removed since (``_dirty``, noted where paths change:
        ``_extend``, ``_advance``'s drop, the removal in ``_step``), not all cars.
        The same sets as a rebuild (``tests/equivalence/test_lane_geometry_builds.py``); a rebuild every step was
        ~4 % of a 1000-car loop."""
        if self._ends is None:
            self._index()
            return
        indexed, cars = self._indexed, self.cars
        for vid in self._dirty:
            rec, o = indexed.get(vid), cars.get(vid)
            if rec is not None and rec[0] is not o:
                self._unindex(vid)
                rec = None
            if o is not None and (rec is None or rec[1] != o.lanes or rec[2] != o.lanes[o.end_idx]):
                self._index_car(o, True)
        self._dirty.clear()
        self._synced = True

    def _unindex(self, vid: str) -> None:
        _, lanes, end = self._indexed.pop(vid)
        self._ends.get(end, set()).discard(vid)
        for l in lanes:
            self._on.get(l, set()).discard(vid)

    def _index_car(self, o: _Car, add: bool) -> None:
        if self._ends is None:
            return
        if not add:
            if o.vid in self._indexed:
                self._unindex(o.vid)
            return
        if o.vid in self._indexed:
            self._unindex(o.vid)
        end = o.lanes[o.end_idx]
        self._ends.setdefault(end, set()).add(o.vid)
        for l in o.lanes:
            self._on.setdefault(l, set()).add(o.vid)
        self._indexed[o.vid] = (o, list(o.lanes), end)

    def _free(self, c: _Car, ext: list[str], key: tuple | None = None) -> bool:
        """May ``c`` extend its authority by ``ext``: a place to stand at its end, and no conflict on the way?

        A request denied is mostly asked again the next step, and kept from it by the same car: the
        blocker found last time for this car and ``ext`` is tested first (the same test that found
        it), and only when it no longer blocks are all cars looked at. The answer is the same:
        ``ext`` is free exactly when nothing blocks it."""
        memo = self._blocked_by.get(c.vid)
        if key is None:
            key = tuple(ext)
        last = memo.get(key) if memo is not None else None
        if last is not None:
            kind, oid, release = last
            if kind == "stop":  # (the most common: _still_blocks's test inline)
                if not self._synced:
                    self._sync_index()
                stop_at = ext[-1]
                if oid != c.vid and oid in self._ends.get(stop_at, ()) \
                        and self.length[stop_at] < 2 * (c.length + c.min_gap):
                    return False
            elif self._still_blocks(c, ext, kind, oid, release):
                return False
        found = next(self._blockers(c, ext, None, key), None)
        if found is None:
            if memo is not None:
                memo.pop(key, None)
            return True
        if memo is None:
            memo = self._blocked_by[c.vid] = {}
        kind, oid = found
        memo[key] = (kind, oid, self._release(ext, self.cars[oid], key) if kind == "conflict" else None)
        return False

    def _still_blocks(self, c: _Car, ext: list[str], kind: str, oid: str | None, release=None) -> bool:
        """Does ``oid`` still keep ``c`` from ``ext`` the way :meth:`_blockers` found (``kind``)?

        A conflict found with its ``release`` (:meth:`_release`) holds while the same car still owns
        one of the conflicting points noted there; where none is left it may still conflict (its
        authority grew since), and the answer False sends :meth:`_free` to look at all cars."""
        if not self._synced:
            self._sync_index()
        if kind == "conflict":  # (a conflict means oid is on a partner lane of ext: no index test needed)
            o = self.cars.get(oid)
            if o is None or oid == c.vid:
                return False
            m = self.margin
            if release is None or release[0] is not o or release[1] != m or type(m) not in _PY_NUMBERS:
                return self._conflicts(ext, o)
            rear = o.front - o.length - m
            first = o.start[0]
            for a, b, p in release[2]:  # (owned() keeps lane [a, b] from max(0, rear - a) on, with the margin,
                # while it is on the path: lanes leave it from the rear, and path positions grow along it)
                if first <= a and not b < rear and max(0.0, rear - a) - m <= p:
                    return True
            return False
        if kind == "port":
            return oid != c.vid and any(oid in self._ends.get(l, ()) for l in ext[:-1] if l not in self.internal)
        stop_at = ext[-1]
        need = c.length + c.min_gap
        short = self.length[stop_at] < 2 * need
        if kind == "stop":  # (oid in the pending cars of _blockers: ending on stop_at, not c)
            return short and oid != c.vid and oid in self._ends.get(stop_at, ())
        if short:  # "room"
            return False
        ends = self._ends.get(stop_at, ())
        return self._lacks_room(c, stop_at, need, len(ends) - (c.vid in ends))

    def _lacks_room(self, c: _Car, stop_at: str, need: float, n_pending: int) -> bool:
        """Has the long lane ``stop_at`` no room for ``c`` behind the last car on it but ``c`` (and
        ``n_pending`` cars headed there)? (Then those cars keep it from stopping there.)"""
        on, rears = self._rears(stop_at)
        if c.vid in on:
            rears = [r for v, r in zip(on, rears) if v != c.vid]
        return min(rears + [self.length[stop_at]]) < need * (n_pending + 1)

    def _rears(self, lane: str) -> tuple[list[str], list[float]]:
        """The cars on ``lane`` and their rears (lane position less length), read once per lane and
        step (nothing moves within a step). In a step, a car's position is its row of the step's
        ``states`` and a managed car's length the one read when it was first seen, where there."""
        if not self._in_step:
            world = self.world
            on = world.lane_vehicles(lane)
            return on, [world.vehicle_lane_position(v) - world.vehicle_length(v) for v in on]
        got = self._rears_now.get(lane)
        if got is None:
            world, states, cars = self.world, self._states_now, self.cars
            on = world.lane_vehicles(lane)
            rears = []
            for v in on:
                r, o = states.get(v), cars.get(v)
                rears.append((r[_LANE_POS] if r is not None else world.vehicle_lane_position(v))
                             - (o.length if o is not None else world.vehicle_length(v)))
            got = self._rears_now[lane] = (on, rears)
        return got

    def _blocking(self, c: _Car, ext: list[str], among=None):
        """The vehicles that keep ``c`` from extending its authority by ``ext``, lazily (``_free`` stops
        at the first; the wait-for graph takes them all), in no particular order, perhaps repeated;
        with ``among``, only those in it (the others' conflict tests are not done)."""
        return (oid for _, oid in self._blockers(c, ext, among))

    def _blockers(self, c: _Car, ext: list[str], among=None, key: tuple | None = None):
        """(how, vehicle) of each vehicle :meth:`_blocking` yields (``key``: ``tuple(ext)`` if known)."""
        stop_at = ext[-1]
        need = c.length + c.min_gap
        short = self.length[stop_at] < 2 * need
        if not self._synced:
            self._sync_index()
        # (every test below is a conjunction over the other cars: their order does not matter; the
        # index's sets are read as they are: a caller does not change them while it reads on)
        vid, ends, internal = c.vid, self._ends, self.internal
        for l in ext[:-1]:  # someone will stand on a port this car must drive through
            if l not in internal:
                for oid in ends.get(l, ()):
                    if oid != vid and (among is None or oid in among):
                        yield "port", oid
        pending = ends.get(stop_at, ())  # (and c, if it is among them)
        if short:  # one car per stop point on a port: the next would have to stop short, inside
            for oid in pending:
                if oid != vid and (among is None or oid in among):
                    yield "stop", oid
        elif self._lacks_room(c, stop_at, need, len(pending) - (vid in pending)):
            # a long exit lane: room behind the last car on it (and those headed there)
            for oid in itertools.chain(self._rears(stop_at)[0], pending):
                if oid != vid and (among is None or oid in among):
                    yield "room", oid
        # only lanes that conflict with a lane of ext at all can conflict (ConflictMap.partners);
        # a car owns stretches of its own lanes only
        if key is None:
            key = tuple(ext)
        tab = self._ext_table(ext, key)  # (its keys: the partner lanes of ext's lanes)
        on = self._on
        for oid in set().union(*(on.get(l, ()) for l in tab)):
            if oid != c.vid and (among is None or oid in among) and self._conflicts(ext, self.cars[oid], key):
                yield "conflict", oid

    def _ext_table(self, ext: list[str], key: tuple | None = None) -> dict:
        """Lane -> ((code, index, lane of ext), ...): the lane pairs of ``ext`` with a lane that have
        conflicts at all (code and index as ``ConflictMap`` numbers them; the keys are the lanes
        :meth:`_blockers` looks at), built once per extension (``key``: ``tuple(ext)``) and map."""
        cm = self.map
        tables = self._ext_tables
        if tables is None or tables[0] is not cm:
            tables = self._ext_tables = (cm, {})
        tables = tables[1]
        if key is None:
            key = tuple(ext)
        tab = tables.get(key)
        if tab is None:
            index, n, partners = cm._index, cm._n_lanes, cm.partners
            tab = {}
            for lane in ext:
                ka = index.get(lane)
                if ka is None:
                    continue
                for lane_o in partners.get(lane, ()):  # (lanes with a conflict with lane, never lane itself)
                    kb = index[lane_o]
                    tab.setdefault(lane_o, []).append((ka * n + kb, kb, lane))
            tab = tables[key] = {l: tuple(v) for l, v in tab.items()}
        return tab

    def _conflicts(self, ext: list[str], o: _Car, key: tuple | None = None) -> bool:
        """Does driving ``ext`` conflict with what ``o`` owns? (One compiled lookup per lane pair with
        conflicts at all: :meth:`_ext_table`.)"""
        m = self.margin
        cm, length = self.map, self.length
        if type(m) not in _PY_NUMBERS:  # (a numpy margin: compared as ConflictMap.conflict compares it)
            return any(lane != lane_o and cm.conflict(lane, -m, length[lane] + m, lane_o, b0 - m, b1 + m)
                       for lane_o, b0, b1 in self.owned(o) for lane in ext)
        # ConflictMap.conflict inline: Python numbers rounded to float32 in the kernel (as _bound does)
        tab = self._ext_table(ext, key)
        codes, starts, table, pos, lane_starts = cm._codes, cm._starts, cm._table, cm._pos, cm._lane_starts
        # owned(o) inline: (lane, max(0, rear - a), its end or the front) of the lanes not behind the rear
        rear = o.front - o.length - m
        lanes, start, lens, e = o.lanes, o.start, o._len, o.end_idx
        for k in range(max(e, o.idx) + 1):
            row = tab.get(lanes[k])
            if row is None:
                continue
            a = start[k]
            if a + lens[k] < rear:
                continue
            lo, hi = max(0.0, rear - a) - m, (lens[k] if k <= e else o.front - a) + m
            if type(lo) in _PY_NUMBERS and type(hi) in _PY_NUMBERS:
                for code, kb, lane in row:
                    if _conflict_kernel_f32(codes, starts, table, pos, lane_starts, code, kb,
                                            -m, length[lane] + m, lo, hi):
                        return True
            else:
                lane_o = lanes[k]
                for code, kb, lane in row:
                    if cm.conflict(lane, -m, length[lane] + m, lane_o, lo, hi):
                        return True
        return False

    def _release(self, ext: list[str], o: _Car, key: tuple | None = None):
        """What keeps the conflict of ``ext`` with what ``o`` owns: (o, the margin, (start, end, p) of
        each lane up to o's authority end with a conflicting point, p the last such point's position
        on the lane), None where there is none or the margin is not a Python number.

        Why: a car's owned stretch of those lanes only shrinks from its rear (its authority grows at
        the other end, and a car booked anew is a new object), so the conflict holds while one of
        those points is still owned: a comparison per lane instead of the lane pairs' lookups
        (``_still_blocks``). That test does not assume the rear only moves on (a car put back by
        moveToXY): a point counts while its lane is on the path, not behind the rear, and owned()
        bounds it as the kernel does: the stretch's start rounded to float32 is not above p, which
        holds where it is not above p before rounding (rounding is monotone and p is a float32)."""
        m = self.margin
        if type(m) not in _PY_NUMBERS:
            return None
        cm, length = self.map, self.length
        tab = self._ext_table(ext, key)
        codes, starts, table, pos, lane_starts = cm._codes, cm._starts, cm._table, cm._pos, cm._lane_starts
        rear = o.front - o.length - m
        out = []
        for k in range(o.end_idx + 1):  # (as owned(): the lanes whose stretch ends at their end)
            row = tab.get(o.lanes[k])
            if row is None:
                continue
            a = o.start[k]
            b = a + o._len[k]
            if b < rear:
                continue
            lo, hi = max(0.0, rear - a) - m, o._len[k] + m
            if type(lo) not in _PY_NUMBERS or type(hi) not in _PY_NUMBERS:
                return None
            best = -math.inf
            for code, kb, lane in row:
                p = _conflict_last_f32(codes, starts, table, pos, lane_starts, code, kb, -m, length[lane] + m, lo, hi)
                if p > best:
                    best = p
            if best > -math.inf:
                out.append((a, b, best))
        return (o, m, tuple(out)) if out else None

    def _grant(self, c: _Car, ext: list[str]) -> None:
        self._index_car(c, False)
        del c.lanes[c.end_idx + 1 :], c.start[c.end_idx + 1 :], c._len[c.end_idx + 1 :]  # (lanes it is already on)
        self._extend(c, ext, c.start[c.end_idx] + c._len[c.end_idx])
        c.end_idx = len(c.lanes) - 1
        c.asked_at = None
        c.unchained = False
        self._blocked_by.pop(c.vid, None)  # (its next requests start from a new authority end)
        self._index_car(c, True)
        self.stats["grants"] += 1
        if c.stop is not None:
            self._unstop(c, c.stop)
        if c.speed_held:
            self.world.set_speed(c.vid, -1.0)
            c.speed_held = False

    def _unstop(self, c: _Car, stop) -> None:
        try:
            self.world.cancel_stop(c.vid)  # (resumed if it stands there, else the pending stop removed)
        except TrafficError:
            pass
        c.stop = None

    def _deny(self, c: _Car) -> None:
        self.stats["denials"] += 1
        e = c.end_idx
        lane = c.lanes[e]
        if c.start[e] + c._len[e] < c.front + 0.01:  # (c.end) front already past the authority end (first seen in a junction): speed 0,
            self.world.set_speed(c.vid, 0.0)  # every step (someone else's setSpeed(-1) must not release it)
            c.speed_held = True
            return
        if c.stop is not None:
            return
        edge, pos = self.edge_of[lane], self.length[lane]
        try:
            self.world.set_stop(c.vid, edge, pos, 0, 1e7)
            c.stop = (edge, pos)
            self.stats["stops_set"] += 1
        except TrafficError:  # too close to brake (should not happen): hold it by speed instead
            self.stats["forced"] += 1
            self.world.set_speed(c.vid, 0.0)
            c.speed_held = True
