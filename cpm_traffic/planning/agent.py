"""The agent interface: an agent turns SUMO's plan of its cars into timed trajectory points.

SUMO decides where every controlled car goes (lane-level route, car following, right of way)
and runs ahead of the cars by the planning lead. Every trajectory period the loop asks the
agent for one trajectory point per car from its cars' SUMO state at SUMO's time; it streams
the newest past point plus all points up to the lead to each car.

:class:`Agent` is the interface: :meth:`~Agent.setup`, :meth:`~Agent.plan` and
:meth:`~Agent.heading` must be written, :meth:`~Agent.before_step` (to steer SUMO),
:meth:`~Agent.route_changed` and :meth:`~Agent.moved` may be. The default agent is
:class:`~cpm_traffic.planning.lane_following.LaneFollowingAgent`; a user agent that only
changes a little subclasses it (see ``agents/platoon.py``), one that plans on its own
subclasses :class:`Agent`.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass

import numpy as np

from cpm_traffic.planning.geometry import LaneGeometry
from cpm_traffic.traffic.provider import TrafficProvider, VehicleArrays


@dataclass(frozen=True)
class PlannerConfig:
    period_ns: int = 200_000_000  #: time between trajectory points (100..400 ms)
    lead_ns: int = 1_600_000_000  #: how far SUMO (and the newest point) runs ahead of the cars
    lateral_accel: float = 1.0  #: m/s^2, bound on v^2 kappa used for lane speed limits
    smoothing_sigma: float = 0.03  #: m, Gaussian smoothing of lane centre lines (LaneGeometry)
    max_points: int = 100

    def __post_init__(self) -> None:
        if not 100_000_000 <= self.period_ns <= 400_000_000:
            raise ValueError(f"trajectory period {self.period_ns / 1e6:g} ms is outside 100..400 ms")
        if self.lead_ns < 1_000_000_000 + self.period_ns:
            raise ValueError(f"planning lead {self.lead_ns / 1e9:g} s must be at least 1 s plus one period "
                             f"({(1_000_000_000 + self.period_ns) / 1e9:g} s) so every message leads by 1 s")
        if self.lateral_accel <= 0:
            raise ValueError("lateral_accel must be > 0")


class Agent(ABC):
    """What the loop asks of an agent. Every call sees the whole fleet as arrays, one row per car
    in the order of ``world.controlled``.

    ``geometry`` (declared member): the lanes the cars drive, as a
    :class:`~cpm_traffic.planning.geometry.LaneGeometry`, set by :meth:`setup`. The loop's
    intersection manager reads it (how far each lane's smoothed path deviates from SUMO's
    polyline, and where a car may stand at a stop line and still start within the curvature
    limit), so a car waits clear of the crossing lanes. The loop refuses an agent whose
    ``geometry`` is still None after :meth:`setup`, with one line naming the agent.
    """

    geometry: LaneGeometry | None = None

    @abstractmethod
    def setup(self, world: TrafficProvider, config: PlannerConfig) -> None:
        """Called once after the vehicles are inserted, before SUMO drives them; sets ``geometry``."""

    def before_step(self, world: TrafficProvider) -> None:
        """Called before every SUMO step, to steer SUMO (speeds, lanes, targets); the default does nothing."""

    @abstractmethod
    def plan(self, state: VehicleArrays) -> np.ndarray:
        """One point (px, py, vx, vy) per controlled car at SUMO's current time, (n, 4), referred to the
        car's centre (SUMO positions are front bumpers); NaN rows for cars SUMO does not have."""

    @abstractmethod
    def heading(self, state: VehicleArrays) -> np.ndarray:
        """Heading (rad) of each car's path at its centre: how the standing cars are placed at the start."""

    def route_changed(self, vehicle_ids) -> None:
        """SUMO ids whose route the loop changed (a detour, a repair); the default does nothing."""

    def moved(self, vehicle_ids) -> None:
        """SUMO ids the loop put elsewhere in SUMO (``moveToXY``); the default does nothing."""
