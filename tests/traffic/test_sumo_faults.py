"""SUMO-side faults mid-run (real libsumo): the affected car replans or stops, the run goes on,
and the summary counts each event."""

import libsumo
import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner

TICKS_PER_S = 50


@pytest.fixture
def runner(tmp_path):
    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=6, background=3, duration=60.0, seed=4),
                    tmp_path, progress=False)
    r.start()
    r.step(2 * TICKS_PER_S)
    yield r
    if r.world is not None:
        try:
            r.finish()
        except Exception:
            pass


def _close(edge):
    for k in range(libsumo.edge.getLaneNumber(edge)):
        libsumo.lane.setDisallowed(f"{edge}_{k}", ["all"])


def test_a_lane_closed_ahead_of_a_car_reroutes_it(runner):
    vid = runner.sumo_ids[0]
    route, idx = libsumo.vehicle.getRoute(vid), libsumo.vehicle.getRouteIndex(vid)
    ahead = [e for e in route[idx + 2:] if not e.startswith(":")]
    closed = ahead[0]
    _close(closed)
    odo = runner.fleet.dynamics.odometer.copy()
    runner.step(6 * TICKS_PER_S)
    assert runner.stats["sumo_events"].get("reroute", 0) >= 1
    now = libsumo.vehicle.getRoute(vid)[libsumo.vehicle.getRouteIndex(vid):]
    assert closed not in now
    assert libsumo.vehicle.isRouteValid(vid)
    assert runner.fleet.dynamics.odometer[0] > odo[0] + 0.5  # it drives on
    res = runner.finish()
    assert res.summary["events_by_kind"].get("reroute", 0) >= 1
    assert res.summary["collisions"]["events"] == 0


def test_cars_with_no_way_out_stop_and_the_run_goes_on(runner):
    here = {libsumo.vehicle.getRoadID(v) for v in runner.sumo_ids}
    for e in libsumo.edge.getIDList():
        if not e.startswith(":") and e not in here:
            _close(e)
    runner.step(4 * TICKS_PER_S)
    assert runner.stats["sumo_events"].get("unreachable", 0) >= 1
    stopped = runner.held.copy()
    assert stopped.any()
    runner.step(2 * TICKS_PER_S)  # stopped within 1 s plus a tick of the stop command; then stands
    assert np.all(runner.fleet.dynamics.v[stopped] < 1e-3)
    res = runner.finish()
    assert res.summary["events_by_kind"]["unreachable"] == runner.stats["sumo_events"]["unreachable"]
    assert res.summary["collisions"]["events"] == 0


@pytest.mark.parametrize("how", ["arrives", "removed"])
def test_a_background_car_that_leaves_is_counted(runner, tmp_path, how):
    bg = runner.world.background[0]
    if how == "arrives":  # SUMO removes it at the end of the edge it is on
        while libsumo.vehicle.getRoadID(bg).startswith(":"):  # (not inside a junction)
            runner.step(1)
        libsumo.vehicle.setRoute(bg, [libsumo.vehicle.getRoute(bg)[libsumo.vehicle.getRouteIndex(bg)]])
    else:
        runner.world.remove(bg)
    for _ in range(20):
        if bg not in runner.world.present:
            break
        runner.step(TICKS_PER_S)
    runner.step(1)
    assert runner.stats["sumo_events"].get("removed", 0) >= 1
    assert not runner.held.any()  # it was not one of ours: nobody stops
    odo = runner.fleet.dynamics.odometer.copy()
    runner.step(TICKS_PER_S)
    assert (runner.fleet.dynamics.odometer > odo).all()  # the run goes on
    res = runner.finish()
    with open(tmp_path / "events.csv") as f:
        assert any(line.split(",")[2] == "removed" and f"{bg}:" in line for line in f)
    assert res.ok


def test_a_background_car_sumo_teleports_is_counted_and_the_run_goes_on(tmp_path):
    # SUMO's teleports are off by default; a user's time_to_teleport turns them on. A background car
    # stopped in the road is then jumped on by SUMO after that time.
    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=4, background=3, duration=60.0, seed=4,
                                 time_to_teleport=3.0), tmp_path, progress=False)
    r.start()
    r.step(2 * TICKS_PER_S)
    bg = r.world.background[0]
    libsumo.vehicle.setSpeed(bg, 0.0)
    for _ in range(30):
        r.step(TICKS_PER_S)
        if r.stats["sumo_events"].get("teleport", 0):
            break
    assert r.stats["sumo_events"].get("teleport", 0) >= 1
    odo = r.fleet.dynamics.odometer.copy()
    r.step(2 * TICKS_PER_S)
    moving = ~r.held
    assert moving.any() and (r.fleet.dynamics.odometer[moving] > odo[moving]).all()  # the run goes on
    res = r.finish()
    assert res.summary["events_by_kind"]["teleport"] == r.stats["sumo_events"]["teleport"]
    assert res.summary["collisions"]["events"] == 0
    with open(tmp_path / "events.csv") as f:
        rows = [line for line in f if line.split(",")[2] == "teleport"]
    assert any(f"{bg}:" in line for line in rows)
