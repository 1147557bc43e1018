"""Scenario files (TOML): what to run, checked key by key.

A scenario is one flat TOML table; every key is optional::

    network = "cpm_lab"          # "cpm_lab", "grid:ROWSxCOLS", or a .net.xml / .sumocfg path
    scale = 1.0                  # full-size network -> lab size (1/18 for a 1:18 lab)
    vehicles = 20                # controlled CPM cars
    background = 0               # SUMO-only vehicles sharing the roads
    demand = "all"               # a .sumocfg's own demand (its route files) as background traffic:
                                 # "all", "none", or a share 0..1 (SUMO's --scale)
    duration = 600.0             # simulated seconds
    seed = 0
    transport = "sim"            # "sim" (simulated cars) or "dds" (real cars over DDS)
    dds_domain = 0               # DDS domain id (the lab's cars use 21)
    dds_spawn = false            # dds: start DDS simulated cars here (loopback, simulated time) instead of real ones
    dds_peers = []               # dds, real cars: discovery peers, multicast off (the lab's setting); [] = multicast
    routes = "random"            # or a list of edge lists, one per controlled car
    step_length = 0.1            # SUMO step, s
    trajectory_period = 0.2      # s between trajectory points (0.1 .. 0.4)
    lead = 1.6                   # s SUMO runs ahead; the newest point leads by at least 1 s
    max_speed = 1.2              # m/s, the cars' top speed in SUMO
    lateral_accel = 1.0          # m/s^2, curve speed bound
    positioning_noise = true     # simulated positioning noise, delay and dropouts
    agent = "default"            # or "module:Class" of a cpm_traffic.planner.Agent subclass
    tracker = "cpm_lab"          # the cars' trajectory controller: a name of vehicle.controllers.TRACKERS
                                 # ("cpm_lab", "pure_pursuit") or "module:Class" of a Tracker; sim only
    vehicle_firmware = "spec"    # how the simulated cars decide: "spec" (vehicle_commands.md: trajectory points
                                 # merged by time) or "cpm_lab" (as the lab's firmware: newest message only,
                                 # 360 ms coverage, plausibility limits, deadband; vehicle/command_stack.py)
    # vehicle_ids = [1, 4, 7]    # ids of the controlled cars (unset: 0..N-1 simulated, 1..N for real DDS cars);
                                 # DDS ids are uint8 (1..255 usable by the lab's cars)
    record_states = true         # write states.csv (one row per car per 20 ms)
    plots = true                 # draw paths.png, tracking_error.png, speed.png when the run ends (false: the
                                 # summary only, a sweep's runs faster; `cpm-traffic report OUT` draws them later)
    intersection_manager = "auto" # first-come-first-served junction reservations, as the lab's
                                 # central routing does; "auto": on for nets of single-lane edges
                                 # without traffic lights (the lab map, the grids), where SUMO's own
                                 # right of way gridlocks or starves minor roads; off where traffic
                                 # lights or multi-lane roads are: SUMO's signals govern there
    time_to_teleport = -1        # SUMO's --time-to-teleport, s; -1: off. With it on, SUMO jumps a car
                                 # stuck that long; a controlled car it jumps is stopped (event "teleport")
    # trip_edges = 40            # random destinations at most this many edges away (unset: anywhere),
                                 # as randomTrips.py's --max-distance; SUMO's step costs per car in
                                 # proportion to the route ahead, so on big nets long trips cost more

Relative paths are relative to the scenario file.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, field, fields, replace
from pathlib import Path
from typing import Any


class ScenarioError(ValueError):
    """A scenario file or option that cannot be used; the message names the key."""


_AGENT = re.compile(r"[A-Za-z_][\w.]*:[A-Za-z_]\w*")  #: module:Class


@dataclass(frozen=True)
class Scenario:
    network: str = "cpm_lab"
    scale: float = 1.0
    vehicles: int = 20
    background: int = 0
    demand: Any = "all"
    duration: float = 600.0
    seed: int = 0
    transport: str = "sim"
    dds_domain: int = 0
    dds_spawn: bool = False
    dds_peers: Any = ()
    routes: Any = "random"
    step_length: float = 0.1
    trajectory_period: float = 0.2
    lead: float = 1.6
    max_speed: float = 1.2
    lateral_accel: float = 1.0
    positioning_noise: bool = True
    agent: str = "default"
    tracker: str = "cpm_lab"
    vehicle_firmware: str = "spec"
    vehicle_ids: Any = None
    record_states: bool = True
    plots: bool = True
    intersection_manager: Any = "auto"
    time_to_teleport: float = -1.0
    trip_edges: Any = None
    base_dir: Path = field(default=Path("."), compare=False)

    def __post_init__(self) -> None:
        def number(name, lo, hi, integer=False):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) or (integer and not isinstance(value, int)):
                raise ScenarioError(f"scenario key {name!r} must be {'an integer' if integer else 'a number'}, got {value!r}")
            if not (lo <= value <= hi and math.isfinite(value)):  # range first: math.isfinite(10**400) overflows
                raise ScenarioError(f"scenario key {name!r} = {value!r} is outside [{lo}, {hi}]")

        number("scale", 1e-4, 1e4)
        number("vehicles", 1, 100_000, integer=True)
        number("background", 0, 100_000, integer=True)
        number("duration", 0.0, 1e7)
        number("seed", 0, 2**31 - 1, integer=True)
        number("step_length", 0.01, 0.2)
        number("trajectory_period", 0.1, 0.4)
        number("lead", 1.1, 10.0)
        number("max_speed", 0.05, 3.0)
        number("lateral_accel", 0.1, 5.0)
        number("time_to_teleport", -1.0, 1e7)
        if self.trip_edges is not None:
            number("trip_edges", 2, 100_000, integer=True)
        if self.demand not in ("all", "none"):
            if isinstance(self.demand, bool) or not isinstance(self.demand, (int, float)):
                raise ScenarioError(f"scenario key 'demand' = {self.demand!r}; use \"all\", \"none\" or a share 0..1")
            number("demand", 0.0, 1.0)
        if self.transport not in ("sim", "dds"):
            raise ScenarioError(f"scenario key 'transport' = {self.transport!r}; use 'sim' or 'dds'")
        if self.transport == "dds" and self.vehicles > (256 if self.dds_spawn else 255):
            raise ScenarioError(f"scenario key 'vehicles' = {self.vehicles}: DDS vehicle ids are uint8, at most "
                                f"{256 if self.dds_spawn else 255} cars (real cars are 1..N)")
        number("dds_domain", 0, 232, integer=True)
        if not isinstance(self.dds_spawn, bool):
            raise ScenarioError(f"scenario key 'dds_spawn' must be true or false, got {self.dds_spawn!r}")
        if not isinstance(self.dds_peers, (list, tuple)) or not all(isinstance(p, str) and p for p in self.dds_peers):
            raise ScenarioError(f"scenario key 'dds_peers' must be a list of addresses, got {self.dds_peers!r}")
        object.__setattr__(self, "dds_peers", tuple(self.dds_peers))
        if self.dds_spawn and self.dds_peers:
            raise ScenarioError("scenario key 'dds_peers' is for real cars; spawned cars (dds_spawn = true) are on loopback")
        if not isinstance(self.network, str) or not self.network:
            raise ScenarioError(f"scenario key 'network' must be a name or a path, got {self.network!r}")
        if self.intersection_manager != "auto" and not isinstance(self.intersection_manager, bool):  # 1 == True
            raise ScenarioError(f"scenario key 'intersection_manager' = {self.intersection_manager!r}; use \"auto\", true or false")
        if not isinstance(self.agent, str) or not (self.agent == "default" or _AGENT.fullmatch(self.agent)):
            raise ScenarioError(f"scenario key 'agent' = {self.agent!r}; use \"default\" or \"module:Class\"")
        if self.tracker != "cpm_lab":
            from cpm_traffic.vehicle.controllers.registry import check_tracker_spec

            try:
                check_tracker_spec(self.tracker)
            except ValueError as exc:
                raise ScenarioError(f"scenario key {exc}") from None
            if self.transport != "sim":
                raise ScenarioError(f"scenario key 'tracker' = {self.tracker!r} is for simulated cars (transport = \"sim\")")
        from cpm_traffic.vehicle import FIRMWARES

        if self.vehicle_firmware not in FIRMWARES:
            raise ScenarioError(f"scenario key 'vehicle_firmware' = {self.vehicle_firmware!r}; use "
                                + " or ".join(map(repr, FIRMWARES)))
        if self.vehicle_ids is not None:
            ids = self.vehicle_ids
            if not isinstance(ids, (list, tuple)) or not all(isinstance(v, int) and not isinstance(v, bool) for v in ids):
                raise ScenarioError(f"scenario key 'vehicle_ids' must be a list of integer ids, got {ids!r}")
            if len(ids) != self.vehicles:
                raise ScenarioError(f"scenario key 'vehicle_ids' gives {len(ids)} ids for {self.vehicles} vehicles")
            if len(set(ids)) != len(ids):
                raise ScenarioError(f"scenario key 'vehicle_ids' repeats an id: {list(ids)}")
            hi = 255 if self.transport == "dds" else 2**31 - 1
            bad = [v for v in ids if not 0 <= v <= hi]
            if bad:
                raise ScenarioError(f"scenario key 'vehicle_ids': {bad[0]} is outside [0, {hi}]"
                                    + (" (DDS vehicle ids are uint8)" if self.transport == "dds" else ""))
            object.__setattr__(self, "vehicle_ids", tuple(ids))
        for name in ("positioning_noise", "record_states", "plots"):
            if not isinstance(getattr(self, name), bool):
                raise ScenarioError(f"scenario key {name!r} must be true or false, got {getattr(self, name)!r}")
        period_steps = self.trajectory_period / self.step_length
        if abs(period_steps - round(period_steps)) > 1e-9:
            raise ScenarioError(f"trajectory_period {self.trajectory_period} must be a multiple of step_length {self.step_length}")
        tick_steps = self.step_length / 0.02
        if abs(tick_steps - round(tick_steps)) > 1e-9:
            raise ScenarioError(f"step_length {self.step_length} must be a multiple of the cars' 20 ms tick")
        if self.lead < 1.0 + self.trajectory_period:
            raise ScenarioError(f"scenario key 'lead' = {self.lead} must be at least 1 s + trajectory_period")
        if self.routes != "random":
            if not isinstance(self.routes, list) or not all(
                isinstance(r, list) and r and all(isinstance(e, str) for e in r) for r in self.routes
            ):
                raise ScenarioError("scenario key 'routes' must be \"random\" or a list of edge-id lists")
            if len(self.routes) != self.vehicles:
                raise ScenarioError(f"scenario gives {len(self.routes)} routes for {self.vehicles} vehicles")

    def controlled_ids(self) -> tuple[int, ...]:
        """The controlled cars' ids: ``vehicle_ids``, else 1..N for real DDS cars (the lab's firmware takes
        ids from 1) and 0..N-1 for simulated ones."""
        if self.vehicle_ids is not None:
            return tuple(self.vehicle_ids)
        first = 1 if self.transport == "dds" and not self.dds_spawn else 0
        return tuple(range(first, first + self.vehicles))

    @property
    def network_path(self) -> str:
        """The network spec with a relative path resolved against the scenario file."""
        n = self.network
        if n == "cpm_lab" or n.startswith("grid:"):
            return n
        p = Path(n)
        return str(p if p.is_absolute() else (self.base_dir / p))

    def override(self, **changes) -> "Scenario":
        """A copy with the given keys changed (None values are ignored)."""
        return replace(self, **{k: v for k, v in changes.items() if v is not None})


KEYS = tuple(f.name for f in fields(Scenario) if f.name != "base_dir")


def read_toml(path: str | Path, what: str, error: type[Exception]) -> dict:
    """The table a TOML file holds; ``error`` (one line naming the ``what`` file and the problem) if
    it is missing, a folder, unreadable or not TOML. Scenario and sweep files are read by it."""
    path = Path(path)
    if path.is_dir():
        raise error(f"{what} {path} is a folder, not a TOML file")
    if not path.is_file():
        raise error(f"{what} {path} does not exist")
    try:
        return tomllib.loads(path.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise error(f"{what} {path} is not valid TOML: {exc}") from None
    except RecursionError:
        raise error(f"{what} {path} is not valid TOML: arrays or tables nested too deeply") from None
    except OSError as exc:
        raise error(f"{what} {path} cannot be read: {exc}") from None


def load(path: str | Path) -> Scenario:
    """Read and check a scenario file."""
    return from_dict(read_toml(path, "scenario file", ScenarioError), base_dir=Path(path).parent)


def from_dict(data: dict, base_dir: Path = Path(".")) -> Scenario:
    if not isinstance(data, dict):
        raise ScenarioError(f"a scenario is a table of keys, got {type(data).__name__}")
    if "scenario" in data and isinstance(data["scenario"], dict) and len(data) == 1:
        data = data["scenario"]
    unknown = sorted(set(data) - set(KEYS), key=repr)
    if unknown:
        raise ScenarioError(f"unknown scenario key(s) {', '.join(map(repr, unknown))}; known keys: {', '.join(KEYS)}")
    try:
        return Scenario(**data, base_dir=base_dir)
    except TypeError as exc:  # pragma: no cover - guarded by the key check
        raise ScenarioError(str(exc)) from None
