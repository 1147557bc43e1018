"""The transport choice: which :class:`~cpm_traffic.vehicle.fleet_interface.Fleet` drives a scenario.

``transport = "simulated"``: the in-process :class:`~cpm_traffic.vehicle.fleet.SimulatedFleet`
(the scenario's seed and positioning noise). ``transport = "dds"``: a
:class:`~cpm_traffic.dds.link.DdsFleetLink` to spawned DDS simulated cars or real ones
(:func:`~cpm_traffic.dds.link.make_fleet_link`; Cyclone DDS, the ``dds`` extra, is imported only
then, and :func:`check_available` says at once when it is not installed). The loop then places
the cars at ``poses`` through the interface.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.extras import require
from cpm_traffic.sim.scenario import Scenario
from cpm_traffic.vehicle.command_stack import firmware_config
from cpm_traffic.vehicle.fleet import SimulatedFleet
from cpm_traffic.vehicle.fleet_interface import Fleet, require_fleet
from cpm_traffic.vehicle.positioning import NOISELESS, PositioningConfig


def check_available(scenario: Scenario) -> None:
    """Raise :class:`~cpm_traffic.extras.MissingExtra` if the scenario's transport is not installed."""
    if scenario.transport == "dds":
        require("dds", "DDS cars (transport 'dds')")


def make_fleet(scenario: Scenario, vehicle_ids: np.ndarray, poses, t0_ns: int, tracker=None) -> Fleet:
    """The scenario's fleet; ``poses`` = (x, y, yaw) arrays of the start poses, one entry per car;
    ``tracker``: the simulated cars' trajectory controller (None: the compiled default)."""
    if scenario.transport == "dds":  # DDS cars (spawned simulated ones, or real ones placed by hand) at these poses
        check_available(scenario)
        from cpm_traffic.dds.link import make_fleet_link

        return require_fleet(make_fleet_link(scenario, vehicle_ids, poses, t0_ns))
    pos = PositioningConfig() if scenario.positioning_noise else NOISELESS
    return SimulatedFleet(vehicle_ids, seed=scenario.seed, positioning=pos, t0_ns=t0_ns, tracker=tracker,
                          stack_config=firmware_config(scenario.vehicle_firmware))
