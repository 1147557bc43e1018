"""Vehicle ids and the firmware model of a scenario: ids the lab's cars take, and fleets beyond the message type's range."""

import json

import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import run
from cpm_traffic.vehicle.command_stack import Mode
from cpm_traffic.vehicle.fleet import SimulatedFleet


def test_default_ids_simulated_from_0_real_dds_cars_from_1():
    assert scn.Scenario(vehicles=3).controlled_ids() == (0, 1, 2)
    assert scn.Scenario(vehicles=3, transport="dds").controlled_ids() == (1, 2, 3)
    assert scn.Scenario(vehicles=3, transport="dds", dds_spawn=True).controlled_ids() == (0, 1, 2)
    assert scn.from_dict({"vehicles": 3, "vehicle_ids": [1, 4, 7]}).controlled_ids() == (1, 4, 7)


@pytest.mark.parametrize("data, words", [
    ({"vehicles": 2, "vehicle_ids": [1, 2, 3]}, "3 ids for 2 vehicles"),
    ({"vehicles": 2, "vehicle_ids": [4, 4]}, "repeats"),
    ({"vehicles": 1, "vehicle_ids": [300], "transport": "dds"}, "uint8"),
    ({"vehicles": 1, "vehicle_ids": [-1]}, "outside"),
    ({"vehicles": 1, "vehicle_ids": ["a"]}, "integer ids"),
    ({"vehicles": 256, "transport": "dds"}, "at most 255"),
    ({"vehicle_firmware": "lab"}, "vehicle_firmware"),
])
def test_bad_ids_and_firmware_are_refused_up_front(data, words):
    with pytest.raises(scn.ScenarioError, match=words):
        scn.from_dict(data)


def test_a_simulated_fleet_beyond_uint8_ids_can_stop_any_car():
    ids = list(range(300))
    fleet = SimulatedFleet(ids)
    fleet.send_stop(278)  # no message object: ids beyond 255 stay in process
    fleet.tick()
    assert fleet.mode[278] == Mode.SPEED_CURVATURE and fleet.mode[0] == Mode.STOP


def test_a_run_uses_the_scenario_ids_and_counts_cpm_lab_refusals(tmp_path):
    sc = scn.from_dict({"network": "grid:3x3", "vehicles": 3, "vehicle_ids": [1, 4, 300], "duration": 6.0,
                        "vehicle_firmware": "cpm_lab"})
    res = run(sc, tmp_path, progress=False)
    meta = json.loads((tmp_path / "run.json").read_text())
    live = meta["live"]
    assert live["cpm_lab_refusals"] == 0 and live["drives_cpm_lab"] and live["rejected"] == 0
    states = np.loadtxt(tmp_path / "states.csv", delimiter=",", skiprows=1, usecols=1, dtype=np.int64)
    assert set(states.tolist()) == {1, 4, 300}
    assert res.ok
