"""Lane changes on a two-lane net (real netgenerate, netconvert and libsumo; SUMO's sublane model):
SUMO would move a car sideways even standing; its twin moves sideways only as fast as its heading allows,
and smoothly, and SUMO keeps them apart."""

import subprocess

import libsumo
import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.network import resolve_network
from cpm_traffic.network._tools import tool
from cpm_traffic.planning.lane_following import LAT_SPEED_FACTOR
from cpm_traffic.sim.runner import FleetRunner

TICKS_PER_S = 50


@pytest.fixture(scope="module")
def two_lane_net(tmp_path_factory):
    d = tmp_path_factory.mktemp("lanes")
    src = d / "grid2.net.xml"
    subprocess.run([tool("netgenerate"), "--grid", "--grid.number", "3", "--grid.length", "60", "--default.lanenumber",
                    "2", "--seed", "5", "--default.speed", "13.9", "-o", str(src)], check=True, capture_output=True)
    resolve_network(str(src), scale=1 / 18, workdir=d / "wd")  # (scaled once, cached)
    return src, d / "wd"


@pytest.fixture(scope="module")
def lane_change_run(two_lane_net, tmp_path_factory):
    src, wd = two_lane_net
    sc = scn.Scenario(network=str(src), scale=1 / 18, vehicles=8, duration=60.0, seed=2)
    r = FleetRunner(sc, tmp_path_factory.mktemp("run"), progress=False, workdir=wd)
    r.start()
    assert r.agent.lane_changes
    changes, ratio = 0, []
    lanes = {v: libsumo.vehicle.getLaneID(v) for v in r.sumo_ids}
    speed = {v: libsumo.vehicle.getSpeed(v) for v in r.sumo_ids}
    for _ in range(40 * 10):  # 40 s, one SUMO step (0.1 s) at a time
        r.step(TICKS_PER_S // 10)
        for v in r.sumo_ids:
            lane = libsumo.vehicle.getLaneID(v)
            if lane and lanes[v] and lane != lanes[v] and lane.rsplit("_", 1)[0] == lanes[v].rsplit("_", 1)[0]:
                changes += 1  # same edge, other lane
            lanes[v] = lane
            # the bound for a step comes from the speed before it
            ratio.append((speed[v], abs(libsumo.vehicle.getLateralSpeed(v))))
            speed[v] = libsumo.vehicle.getSpeed(v)
    return changes, np.array(ratio).T, r.finish().summary["live"]


def test_cars_change_lanes_smoothly_and_never_sideways_standing(lane_change_run):
    changes, (s, lat), live = lane_change_run
    assert changes >= 2
    assert (lat <= LAT_SPEED_FACTOR * s + 1e-9).all()  # SUMO's twins: sideways only while driving
    assert (lat[s == 0.0] == 0.0).all()  # (a standing car cannot move sideways, nor does its twin)
    # (before: SUMO's twins slid sideways standing and the points doubled back across a lane
    # change: 16 segments above the limits, 10 deactivations, curvature up to 21/m in 60 s)
    assert live["deactivations"] == 0 and live["max_curvature"] < 4.5
    assert live["tracking_error_max"] < 0.06


def test_lane_changes_keep_the_cars_apart(lane_change_run):
    # multi-lane nets run SUMO's sublane model, which keeps lateral gaps to a car still half in a
    # lane (before, SUMO's continuous lane change drove car 1 past car 2 standing in the lane it was
    # leaving: a collision at 21.3 s, and SUMO itself saw 9 steps of overlap)
    _, _, live = lane_change_run
    assert live["collisions"] == 0 and live["sumo_collisions"] == 0
    assert live["distance_per_car_min"] > 12.0  # 19.3 m in these 40 s (before: 3.0 m; cars stood up to 24 s mid-change)


def test_only_multi_lane_nets_use_sublanes(two_lane_net):
    from cpm_traffic.network import CPM_LAB_NET
    from cpm_traffic.traffic.world import has_multilane_edges

    src, wd = two_lane_net
    assert has_multilane_edges(next(wd.glob("*.net.xml"))) and not has_multilane_edges(CPM_LAB_NET)


@pytest.mark.parametrize("multi", [False, True])
def test_sumo_runs_a_lane_change_model_only_where_there_are_lanes_to_change_to(two_lane_net, multi):
    """Multi-lane nets: the sublane model; single-lane nets: no lane-change option (the continuous
    lane change cost ~10 % of SUMO's step on them for nothing)."""
    from cpm_traffic.network import resolve_network
    from cpm_traffic.traffic.world import LATERAL_RESOLUTION, SumoWorld

    src, wd = two_lane_net
    net = resolve_network(str(src), scale=1 / 18) if multi else resolve_network("cpm_lab")
    w = SumoWorld(net, seed=0)
    try:
        assert w.sublanes == multi
        assert float(libsumo.simulation.getOption("lateral-resolution")) == (LATERAL_RESOLUTION if multi else -1.0)
        assert float(libsumo.simulation.getOption("lanechange.duration")) == 0.0
    finally:
        w.close()


def test_the_env_agent_bounds_lateral_speed_as_the_runner_does(two_lane_net):
    # The PettingZoo env's agent steers SUMO itself; its lateral bound must still follow the speed
    # (else a car keeps the standing bound set at insertion, 0 m/s, for good)
    from cpm_traffic.rl.simulation import EnvRunner

    src, wd = two_lane_net
    env_runner = EnvRunner(scn.Scenario(network=str(src), scale=1 / 18, vehicles=8, duration=20.0, seed=2), "high")
    env_runner.start()
    runner = env_runner.loop
    try:
        bounds = []
        for _ in range(10 * 10):
            speed = {v: libsumo.vehicle.getSpeed(v) for v in runner.sumo_ids}
            runner.step(TICKS_PER_S // 10)
            bounds += [(speed[v], libsumo.vehicle.getMaxSpeedLat(v)) for v in runner.sumo_ids]
        s, lat = np.array(bounds).T
        assert lat.max() > 0.02  # it follows the speed ...
        assert (lat <= LAT_SPEED_FACTOR * np.maximum(s, 0.0) + 1.1e-3 + LAT_SPEED_FACTOR * 0.5 * 0.1).all()  # ... within a step's speed change
    finally:
        runner.finish()


def test_standing_background_vehicles_do_not_slide_into_the_next_lane(two_lane_net):
    """SUMO's sublane model would move a standing vehicle sideways into the lane it wants (at its
    type's lateral speed); a background vehicle changes lanes only while it moves."""
    from cpm_traffic.traffic.world import SumoWorld

    src, wd = two_lane_net
    w = SumoWorld(resolve_network(str(src), scale=1 / 18, workdir=wd), seed=0)
    try:
        assert w.sublanes
        (v,) = w.add_background(1)
        for _ in range(10):
            w.step()
        w.hold([v])
        for _ in range(30):
            w.step()
        assert libsumo.vehicle.getSpeed(v) == 0.0
        lane, lat = libsumo.vehicle.getLaneIndex(v), libsumo.vehicle.getLateralLanePosition(v)
        libsumo.vehicle.changeLane(v, 1 - lane, 5.0)
        for _ in range(20):
            w.step()
        assert libsumo.vehicle.getLaneIndex(v) == lane
        assert libsumo.vehicle.getLateralLanePosition(v) == pytest.approx(lat, abs=1e-9)
    finally:
        w.close()
