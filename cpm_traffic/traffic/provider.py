"""The traffic provider boundary: what the package needs from a traffic simulation.

Why: the planner, the intersection manager, the runner and the RL env all steer and read the
same traffic simulation (SUMO, in process). Naming what they use in one :class:`TrafficProvider`
keeps SUMO's API in one module (:mod:`cpm_traffic.traffic.world`, the only one that imports
libsumo or traci; ``tests/traffic/test_gateway.py`` checks it) and gives the rest of the package
one error type, :class:`TrafficError`, instead of SUMO's. The idea is SMARTS' traffic provider:
the vehicles a provider moves, their state after each step, the network they drive on, and the
requests one may make of them.

Vehicles and lanes are named by SUMO's ids (strings). Positions are SUMO's: a vehicle's
position is its front bumper, angles are degrees clockwise from north, lane positions are
metres from the lane's start.
"""

from __future__ import annotations

import math

from dataclasses import dataclass, field
from typing import NamedTuple, Protocol, runtime_checkable

import numpy as np

from cpm_traffic.network import NetworkSpec

CONTROLLED_TYPE = "cpm_car"  #: the vehicle type of the controlled cars
BACKGROUND_TYPE = "cpm_background"  #: the vehicle type of the background traffic

#: Keys of a vehicle's row in :attr:`TrafficProvider.results` (TraCI's variable ids, so SUMO's
#: subscription results are the rows as they come).
POSITION = 0x42
ANGLE = 0x43
SPEED = 0x40
LANE_ID = 0x51
LANE_POSITION = 0x56
LANE_POSITION_LAT = 0xB8
SPEED_LAT = 0x32
ROAD_ID = 0x50
STATE_KEYS = (POSITION, ANGLE, SPEED, LANE_ID, LANE_POSITION, LANE_POSITION_LAT, SPEED_LAT, ROAD_ID)


class TrafficError(RuntimeError):
    """The traffic simulation refused a request (an unknown vehicle or lane, a route it cannot
    drive, a place it cannot put a vehicle). Callers that may be refused catch this one type."""


class RoutingError(ValueError):
    """A route cannot be found or the cars do not fit on the network (bad input: one line to the user)."""


class Route(NamedTuple):
    """A route as the simulation's own router finds it."""

    edges: tuple[str, ...]  #: () where there is none
    travel_time: float  #: s, the router's cost of the whole route


class VehicleParams(NamedTuple):
    """A vehicle's constants: nothing in the package changes them once it drives."""

    type_id: str
    length: float
    min_gap: float
    decel: float
    action_step: float  #: s between the vehicle's decisions
    #: m/s^2, the most it speeds up in a step (SUMO keeps to it while the speed mode regards it, as the
    #: intersection manager's does); inf: unknown
    accel: float = math.inf


@dataclass(frozen=True)
class VehicleType:
    """A vehicle type at lab scale (CPM car: 0.22 m x 0.108 m)."""

    length: float = 0.22
    width: float = 0.108
    min_gap: float = 0.15
    accel: float = 0.8
    decel: float = 1.2
    emergency_decel: float = 2.0
    max_speed: float = 1.2
    tau: float = 0.8
    lat_speed: float = 0.1  #: m/s, continuous lane changes (smooth lateral motion)


@dataclass
class VehicleArrays:
    """State of a set of vehicles after a step, a row per vehicle (NaN where absent)."""

    x: np.ndarray
    y: np.ndarray
    angle: np.ndarray  #: SUMO heading, degrees clockwise from north
    speed: np.ndarray
    lane_pos: np.ndarray
    lateral: np.ndarray
    lateral_speed: np.ndarray
    lane: list = field(default_factory=list)
    edge: list = field(default_factory=list)
    present: np.ndarray | None = None

    @property
    def yaw(self) -> np.ndarray:
        """Heading in the lab's convention: radians counter-clockwise from +x."""
        return np.deg2rad(90.0 - self.angle)


def empty_arrays(n: int) -> VehicleArrays:
    """The state of ``n`` absent vehicles."""
    nan = lambda: np.full(n, np.nan)  # noqa: E731
    return VehicleArrays(nan(), nan(), nan(), nan(), nan(), nan(), nan(), [""] * n, [""] * n, np.zeros(n, dtype=bool))


@runtime_checkable
class TrafficProvider(Protocol):
    """The traffic simulation as the package uses it (:class:`~cpm_traffic.traffic.world.SumoWorld`).

    Methods that name a vehicle or lane the simulation does not have, or ask what it refuses,
    raise :class:`TrafficError`.
    """

    # --- what it holds, as of the last step ----------------------------------------------------
    net: NetworkSpec
    step_s: float  #: s per step, as asked for
    delta_t: float  #: s per step, as the simulation keeps it (its clock's resolution)
    time_s: float  #: the simulation's time after the last step
    edges: list[str]  #: the drivable edges (every one reachable from every other), sorted
    controlled: list[str]  #: the controlled cars' ids, in the order of the fleet's rows
    background: list[str]  #: the background vehicles' ids
    controlled_type: VehicleType
    controlled_state: VehicleArrays  #: the controlled cars after the last step, a row per car
    background_state: VehicleArrays
    present: set[str]  #: the ids the simulation had after the last step
    results: dict  #: id -> {state key (POSITION, ..., ROAD_ID): value} as read after the last step
    traffic_lights: tuple[str, ...]  #: the net's traffic-light ids

    # --- life cycle ------------------------------------------------------------------------------
    def add_controlled(self, count: int, routes=None) -> list[str]:
        """Insert ``count`` controlled cars at rest (random or the given routes); their ids."""

    def add_background(self, count: int, routes=None) -> list[str]:
        """Insert ``count`` background vehicles at rest; their ids."""

    def step(self) -> None:
        """One simulation step, then the state of every vehicle read anew."""

    def close(self, keep_loaded: bool = False) -> None:
        """End the simulation (idempotent); ``keep_loaded``: the next one in this process reloads it."""

    def collisions(self) -> list[tuple[str, str]]:
        """(collider, victim) pairs the simulation saw in the last step."""

    def sumo_events(self) -> tuple[list[str], list[str]]:
        """Vehicles teleported and vehicles gone (arrived or removed) in the last step."""

    def remove(self, vehicle_id: str) -> None:
        """Take a vehicle out."""

    # --- network ---------------------------------------------------------------------------------
    def edge_ids(self) -> list[str]:
        """Every edge, internal (junction) edges included."""

    def lane_count(self, edge: str) -> int:
        """The number of lanes of ``edge``."""

    def successor_edges(self, edge: str) -> set[str]:
        """The edges the lanes of ``edge`` lead to."""

    def lane_ids(self) -> list[str]:
        """Every lane, internal lanes included."""

    def lane_shapes(self) -> dict[str, np.ndarray]:
        """Every lane's shape, (n, 2) points."""

    def layout(self) -> dict:
        """The network as the replay viewer draws it: lanes with widths, junction areas, light links."""

    def traffic_light_states(self) -> dict[str, str]:
        """Each traffic light's signal state string, one character per controlled link."""

    def lane_length(self, lane: str) -> float:
        """``lane``'s length as the simulation measures positions on it (may differ from its shape's)."""

    def lane_edge(self, lane: str) -> str:
        """The edge ``lane`` belongs to."""

    def lane_links(self, lane: str) -> list[tuple[str, str]]:
        """(next lane, internal lane on the way there or "") of each connection leaving ``lane``."""

    def lane_max_speed(self, lane: str) -> float:
        """``lane``'s speed limit, m/s."""

    def set_lane_max_speed(self, lane: str, speed: float, routes_follow: bool = True) -> None:
        """Change ``lane``'s speed limit (fastest routes are found anew from then on, unless
        ``routes_follow`` is false)."""

    def lane_vehicles(self, lane: str) -> list[str]:
        """The vehicles on ``lane`` in the last step."""

    def network_changed(self) -> None:
        """Edge speeds or permissions changed: fastest routes are found anew from then on."""

    def set_type_width(self, type_id: str, width: float) -> None:
        """The width of a vehicle type (the lateral gaps the simulation keeps)."""

    def set_type_parameter(self, type_id: str, key: str, value: str) -> None:
        """A model parameter of a vehicle type."""

    # --- routes ----------------------------------------------------------------------------------
    def route_at(self, vid: str) -> tuple[tuple, int]:
        """(the edges of ``vid``'s route, the index of the edge it is on)."""

    def set_route(self, vid: str, edges) -> None:
        """Give ``vid`` a new route (its first edge the one it is on)."""

    def changed(self, ids) -> None:
        """Vehicles whose route or place was changed other than through this provider."""

    def find_route(self, a: str, b: str, vtype: str = CONTROLLED_TYPE) -> Route:
        """The simulation's router: the fastest route from edge ``a`` to ``b`` (one search per call)."""

    def fastest_route(self, a: str, b: str, vtype: str = CONTROLLED_TYPE) -> tuple[str, ...]:
        """The edges of :meth:`find_route` (() if there is none), from a table where there is one."""

    def prepare_routes(self, vtypes=(CONTROLLED_TYPE,)) -> None:
        """Build what :meth:`fastest_route` needs for ``vtypes`` now, not at their first route."""

    def extend_routes(self, ids) -> int:
        """Give vehicles near the end of their route a new random destination; how many."""

    def repair_routes(self, ids) -> tuple[list[str], list[str]]:
        """Re-route vehicles whose route can no longer be driven: (rerouted, unreachable)."""

    # --- a vehicle's state -----------------------------------------------------------------------
    def vehicle_lane(self, vid: str) -> str:
        """The lane ``vid`` is on ("" between lanes)."""

    def vehicle_lane_position(self, vid: str) -> float:
        """How far ``vid``'s front is along its lane, m."""

    def vehicle_position(self, vid: str) -> tuple[float, float]:
        """``vid``'s front bumper, x and y."""

    def vehicle_speed(self, vid: str) -> float:
        """``vid``'s speed, m/s."""

    def vehicle_acceleration(self, vid: str) -> float:
        """``vid``'s acceleration in the last step, m/s^2."""

    def vehicle_edge(self, vid: str) -> str:
        """The edge ``vid`` is on."""

    def vehicle_type(self, vid: str) -> str:
        """``vid``'s vehicle type id."""

    def vehicle_length(self, vid: str) -> float:
        """``vid``'s length, m."""

    def vehicle_params(self, vid: str) -> VehicleParams:
        """``vid``'s type and constants."""

    # --- requests --------------------------------------------------------------------------------
    def hold(self, ids, hold: bool = True) -> None:
        """Stop present vehicles where they are, or hand them back to the car following."""

    def align_actions(self, ids, action_step_s: float) -> None:
        """Restart the vehicles' decision cycle now, every ``action_step_s`` from here."""

    def set_speed(self, vid: str, speed: float) -> None:
        """Drive ``vid`` at ``speed`` (as safe as the car following allows); -1: the model decides again."""

    def set_speed_mode(self, vid: str, mode: int) -> None:
        """Which of the simulation's speed checks ``vid`` obeys (SUMO's speed mode bits)."""

    def set_speed_factor(self, vid: str, factor: float) -> None:
        """``vid`` drives at ``factor`` times the speed limits."""

    def set_max_lateral_speed(self, vid: str, speed: float) -> None:
        """``vid``'s top sideways speed while changing lanes, m/s."""

    def change_lane_relative(self, vid: str, offset: int, duration: float) -> None:
        """Ask ``vid`` to change ``offset`` lanes to the left (negative: right) within ``duration`` s."""

    def set_stop(self, vid: str, edge: str, pos: float, lane_index: int, duration: float) -> None:
        """Make ``vid`` stop at ``pos`` on lane ``lane_index`` of ``edge`` for ``duration`` s."""

    def cancel_stop(self, vid: str) -> None:
        """Resume ``vid`` if it stands at a stop, else drop its next stop."""

    def move_to_xy(self, vid: str, x: float, y: float, angle: float, keep_route: int = 1) -> None:
        """Put ``vid``'s front at (x, y), heading ``angle``, on the nearest lane (``keep_route``: SUMO's
        flags; 1 on its route, 2 anywhere, taking a new route). Acts in the next step."""

    def move_to(self, vid: str, lane: str, pos: float) -> None:
        """Put ``vid`` at ``pos`` on ``lane`` (on its route)."""
