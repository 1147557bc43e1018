"""The fleet interface: what the closed loop needs of the cars, in-process or over DDS.

The loop (:class:`~cpm_traffic.sim.runner.FleetRunner`) and its safety
monitor and twin supervisor talk to the cars only through :class:`Fleet`:
they place the cars at their start poses, send them command messages and
trajectory windows, advance time one 20 ms tick at a time, and read back
poses, modes, deactivation reasons, tracking errors and events. Two classes
implement it: :class:`~cpm_traffic.vehicle.fleet.SimulatedFleet` (the command
stack and dynamics in this process) and
:class:`~cpm_traffic.dds.link.DdsFleetLink` (cars over DDS, whose insides the
link cannot see). Everything is one array row per car, in the order of
``vehicle_ids``.

``Fleet`` is an abstract base class, so a class that misses a member cannot
be instantiated (Python names the missing members); :func:`require_fleet`
also checks the two data members, for objects handed to the loop.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import NamedTuple

import numpy as np

from cpm_traffic.vehicle.command_stack import StackEvent


class FleetPoses(NamedTuple):
    """The cars at the fleet's ``t_ns``, one entry per car (arrays the fleet owns: do not write)."""

    x: np.ndarray  #: m, centre of the car
    y: np.ndarray  #: m
    yaw: np.ndarray  #: rad
    speed: np.ndarray  #: m/s, forward
    odometer: np.ndarray  #: m driven since the start


class Fleet(ABC):
    """The cars the loop drives. Data members every fleet sets in its constructor:

    * ``vehicle_ids``: int64 array, the car of each row;
    * ``t_ns``: int, the fleet's clock (the cars' time of the poses; :meth:`tick` adds 20 ms).
    """

    vehicle_ids: np.ndarray
    t_ns: int

    @abstractmethod
    def place(self, vehicle_ids, x, y, yaw) -> None:
        """The cars' start poses (simulated cars are put there; real ones are checked against them)."""

    @abstractmethod
    def send(self, msg) -> None:
        """Deliver one command message now (raises ``CommandRejected`` where the fleet can tell it is bad)."""

    def send_stop(self, vehicle_id: int) -> None:
        """Stop one car where it is: a SpeedCurvature command (speed 0, curvature 0) created and valid now.
        A fleet whose ids do not fit the message type (uint8) overrides this."""
        from cpm_traffic.vehicle import messages as m

        self.send(m.VehicleCommandSpeedCurvature(int(vehicle_id), m.header(self.t_ns), 0.0, 0.0))

    @abstractmethod
    def send_trajectories(self, vehicle_ids, t_ns, pv, valid_after_ns: int | None = None) -> list:
        """One same-timed trajectory window to many cars (``pv`` (k, m, 4)); returns the rejections."""

    @abstractmethod
    def tick(self) -> None:
        """Advance the cars by one 20 ms tick (``t_ns`` += 20 ms)."""

    @abstractmethod
    def poses(self) -> FleetPoses:
        """Where the cars are at ``t_ns``."""

    @property
    @abstractmethod
    def mode(self) -> np.ndarray:
        """Each car's command mode (:class:`~cpm_traffic.vehicle.command_stack.Mode` values, int64)."""

    @property
    @abstractmethod
    def deactivation_reasons(self) -> np.ndarray | None:
        """Why each car's trajectory controller deactivated (``Deactivation`` values, 0: it did not),
        or None when the fleet cannot know (cars over DDS do not publish it)."""

    @property
    @abstractmethod
    def tracking_error(self) -> np.ndarray:
        """m, each car's distance to its trajectory now; NaN for a car not following one."""

    @abstractmethod
    def drain_events(self) -> list[StackEvent]:
        """The events (deactivations, rejections, link faults) since the last call."""

    @abstractmethod
    def close(self) -> None:
        """Release what the fleet holds (DDS: stop the cars, leave the domain); safe to call twice."""


#: Data members a fleet sets in its constructor (abstract methods cover the rest).
FLEET_DATA = ("vehicle_ids", "t_ns")


def require_fleet(fleet) -> Fleet:
    """``fleet`` if it implements :class:`Fleet`; else a ``TypeError`` naming what is missing."""
    if not isinstance(fleet, Fleet):
        missing = [name for name in (*sorted(Fleet.__abstractmethods__), *FLEET_DATA) if not hasattr(fleet, name)]
        raise TypeError(f"{type(fleet).__name__} is not a cpm_traffic Fleet (subclass "
                        f"cpm_traffic.vehicle.fleet_interface.Fleet)" + (f"; it lacks {', '.join(missing)}" if missing else ""))
    missing = [name for name in FLEET_DATA if not hasattr(fleet, name)]
    if missing:
        raise TypeError(f"{type(fleet).__name__} does not set {', '.join(missing)} (the Fleet interface's data members)")
    return fleet
