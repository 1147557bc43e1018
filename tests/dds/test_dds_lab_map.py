"""End to end on the CPM Lab map over DDS: the fleet runner drives four DDS simulated cars, each its own process.

The default scenario's network (``cpm_traffic/network/data/cpm_lab/``) and seed, four cars,
positioning noise on, simulated time (deterministic: the same run every
time). The same scenario also runs in-process: SUMO and the agent never see
the cars' poses, so both runs send the same trajectories (``commands.csv``
equal), and what the trajectories themselves break (the limit check on the
sent segments) is the planner's, not the DDS path's.
"""

import time

import pytest

from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.scenario import Scenario
from tests.support.dds import new_domain

LAB = dict(network="cpm_lab", vehicles=4, duration=25.0, seed=0)  # 12.7 m or more per car (the bound below: 10)
TICKS = int(LAB["duration"] * 50)


@pytest.fixture(scope="module")
def lab_runs(tmp_path_factory):
    sim = FleetRunner(Scenario(**LAB), tmp_path_factory.mktemp("lab_sim"), progress=False).run()
    domain, _ = new_domain()
    runner = FleetRunner(Scenario(**LAB, transport="dds", dds_spawn=True, dds_domain=domain),
                         tmp_path_factory.mktemp("lab_dds"), progress=False)
    t0 = time.perf_counter()
    dds = runner.run()
    wall = time.perf_counter() - t0
    s, link = dds.summary, runner.fleet
    tr = s["tracking_error"]
    print(f"\nlab map over DDS: 4 car processes, {LAB['duration']:.0f} s simulated in {wall:.1f} s wall; "
          f"tracking mean {tr['mean_m'] * 100:.2f} cm, max {tr['max_m'] * 100:.2f} cm; "
          f"limit violations {s['live']['limit_violations']} (in-process {sim.summary['live']['limit_violations']}); "
          f"{link.stale} stale (car, tick)")
    return sim, dds, runner


def test_four_dds_cars_follow_the_fleet_runner_on_the_lab_map(lab_runs):
    sim, dds, runner = lab_runs
    s, live = dds.summary, dds.summary["live"]
    assert s["vehicles"] == 4 and s["ticks"] == TICKS
    assert s["collisions"]["events"] == 0 and s["collisions"]["recomputed"] == 0 and live["collisions"] == 0
    assert s["deactivations"] == {} and live["deactivations"] == 0 and live["rejected"] == 0
    tr = s["tracking_error"]
    assert tr["rows_without_reference"] == 0 and tr["rows"] == 4 * TICKS
    assert tr["mean_m"] < 0.02 and tr["max_m"] < 0.05
    assert min(s["distance_m"].values()) > 10.0  # they did drive
    link = runner.fleet
    assert link.stale <= 0.01 * link.ticks * link.n
    assert link.launcher.returncodes == [0, 0, 0, 0]
    for text in link.launcher.logs().values():
        assert f"stop trigger after {TICKS} ticks" in text, text
        assert "deactivated" not in text and "rejected" not in text, text
    # The DDS path sent what the in-process run sent: any limit violation is the trajectories' own.
    assert (sim.out_dir / "commands.csv").read_bytes() == (dds.out_dir / "commands.csv").read_bytes()
    assert live["limit_violations"] == sim.summary["live"]["limit_violations"]


def test_lab_map_trajectories_stay_within_the_limits(lab_runs):
    _, dds, _ = lab_runs
    assert dds.summary["live"]["limit_violations"] == 0, dds.violations
