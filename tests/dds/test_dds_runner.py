"""End to end over DDS: the fleet runner drives four DDS simulated cars, each its own process, in simulated time.

The same scenario runs in-process (``transport = "sim"``) and over DDS
(``transport = "dds"``, ``dds_spawn = true``), noiseless positioning, and
the two runs' CSVs are compared:

* ``commands.csv``, ``events.csv`` and the (t, id, mode) columns of
  ``states.csv`` are equal: SUMO and the agent never see the cars' poses
  (only whether a car is held), and simulated time makes the cars step on
  the same ticks with the same commands.
* speeds are equal too (the car processes run the same dynamics on the
  same inputs). That relies on a command written before a trigger reaching
  the car before it: true on loopback, where one participant's samples
  leave through one socket in order; a lost and retransmitted sample could
  move a command by one tick.
* positions differ by millimetres: the in-process run records the
  simulator's true pose, the DDS run what a car can publish, its own
  estimate (dead reckoning + 60 ms late fixes), predicted by the link from
  the state's stamp to the runner's clock (one tick).
"""

import time

import numpy as np
import pytest

from cpm_traffic.sim.recorder import read_csv

from cpm_traffic.sim import report
from cpm_traffic.cli import main as cli_main
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.scenario import Scenario, ScenarioError
from tests.support.dds import new_domain

SCENARIO = dict(network="grid:3x3", vehicles=4, duration=20.0, seed=1, positioning_noise=False)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    sim_dir, dds_dir = tmp_path_factory.mktemp("sim"), tmp_path_factory.mktemp("dds")
    sim = FleetRunner(Scenario(**SCENARIO), sim_dir, progress=False).run()
    domain, _ = new_domain()
    runner = FleetRunner(Scenario(**SCENARIO, transport="dds", dds_spawn=True, dds_domain=domain), dds_dir,
                         progress=False)
    t0 = time.perf_counter()
    dds = runner.run()
    wall = time.perf_counter() - t0
    link = runner.fleet
    print(f"DDS run: 4 car processes, 20 s simulated in {wall:.1f} s wall (loop {dds.summary['live']['wall_time_s']:.1f} s); "
          f"{link.ticks} ticks, {link.states_received} states, {link.stale} stale (car, tick), "
          f"{link.observations} observations")
    return sim, dds, runner


def test_four_dds_cars_follow_the_fleet_runner(runs):
    _, dds, runner = runs
    assert dds.ok, dds.violations
    s = report.summarize(dds.out_dir)
    tr = s["tracking_error"]
    print(f"DDS tracking from the CSVs: mean {tr['mean_m'] * 100:.2f} cm, max {tr['max_m'] * 100:.2f} cm "
          f"over {tr['rows']} rows")
    assert s["vehicles"] == 4 and s["ticks"] == 1000
    assert s["collisions"]["events"] == 0 and s["collisions"]["recomputed"] == 0
    assert s["deactivations"] == {} and s["events_by_kind"] == {}
    assert tr["rows_without_reference"] == 0 and tr["rows"] == 4000
    assert tr["mean_m"] < 0.02 and tr["max_m"] < 0.05
    assert min(s["distance_m"].values()) > 5.0  # they did drive
    link = runner.fleet
    assert link.stale <= 0.01 * link.ticks * link.n  # best-effort states on loopback: (almost) no loss
    assert link.launcher.returncodes == [0, 0, 0, 0]
    for vid, text in link.launcher.logs().items():
        assert "stop trigger after 1000 ticks" in text, text  # every car ran every tick, then stopped on uint64 max
        assert "deactivated" not in text and "rejected" not in text, text


def test_dds_run_csvs_equal_the_in_process_run(runs):
    sim, dds, _ = runs
    for name in ("commands.csv", "events.csv"):
        assert (sim.out_dir / name).read_bytes() == (dds.out_dir / name).read_bytes(), name
    a, b = read_csv(sim.out_dir / "states.csv"), read_csv(dds.out_dir / "states.csv")
    for col in ("t_ns", "vehicle_id", "mode"):
        assert np.array_equal(a[col], b[col]), col
    np.testing.assert_allclose(b["speed"], a["speed"], rtol=0, atol=1.5e-6)
    d_pos = np.hypot(b["x"] - a["x"], b["y"] - a["y"])
    d_yaw = np.abs(np.angle(np.exp(1j * (b["yaw"] - a["yaw"]))))
    print(f"DDS vs in-process states: position mean {d_pos.mean() * 1000:.2f} mm, max {d_pos.max() * 1000:.2f} mm; "
          f"yaw max {d_yaw.max():.2e} rad")
    assert d_pos.mean() < 0.01 and d_pos.max() < 0.02
    assert d_yaw.max() < 0.01
    # The live figures of the two runs agree as well (the link computes tracking error from the states).
    ls, ld = sim.summary["live"], dds.summary["live"]
    for k in ("collisions", "deactivations", "rejected", "limit_violations", "min_lead_ms"):
        assert ls[k] == ld[k], k
    assert abs(ld["distance_per_car_mean"] - ls["distance_per_car_mean"]) < 0.01


def test_cli_runs_a_scenario_file_over_dds(tmp_path, capsys):
    domain, _ = new_domain()
    f = tmp_path / "dds.toml"
    f.write_text(f'network = "grid:3x3"\nvehicles = 2\nduration = 3.0\ndds_spawn = true\ndds_domain = {domain}\n')
    assert cli_main(["run", str(f), "--transport", "dds", "--out", str(tmp_path / "out"), "-q"]) == 0
    out = capsys.readouterr().out
    assert "cars=2" in out and "collisions=0" in out and "deactivations=0" in out


@pytest.mark.parametrize("change, key", [
    (dict(dds_domain=233), "dds_domain"),
    (dict(dds_domain=1.5), "dds_domain"),
    (dict(dds_spawn="yes"), "dds_spawn"),
    (dict(dds_peers="10.0.0.1"), "dds_peers"),
    (dict(dds_peers=[""]), "dds_peers"),
    (dict(dds_spawn=True, dds_peers=["10.0.0.1"]), "dds_peers"),
])
def test_dds_scenario_keys_are_checked(change, key):
    with pytest.raises(ScenarioError, match=key):
        Scenario(transport="dds", **change)
    assert Scenario(transport="dds", dds_peers=["192.168.1.249"], dds_domain=21).dds_peers == ("192.168.1.249",)


@pytest.mark.realtime
def test_real_time_run_against_spawned_cars_uses_the_cars_clock(tmp_path, monkeypatch):
    """The real-car path (real time, Unix-stamped cars, cars stopped by SIGINT) with simulated cars standing in."""
    import functools

    import cpm_traffic.dds.link as link_mod

    monkeypatch.setattr(link_mod, "make_fleet_link", functools.partial(link_mod.make_fleet_link, simulated_time=False))
    domain, _ = new_domain()
    sc = Scenario(**{**SCENARIO, "vehicles": 2, "duration": 5.0}, transport="dds", dds_spawn=True, dds_domain=domain)
    runner = FleetRunner(sc, tmp_path, progress=False)
    res = runner.run()
    link = runner.fleet
    tr = report.summarize(tmp_path)["tracking_error"]
    print(f"real time, 2 cars, 5 s: tracking mean {tr['mean_m'] * 100:.2f} cm, max {tr['max_m'] * 100:.2f} cm; "
          f"{link.states_received} states for {link.ticks} ticks x 2 cars; worst tick {link.max_lag_ns / 1e6:.1f} ms late")
    assert link.time_base_ns > 10**18  # runner time 0-based, the cars' Unix time
    assert link.launcher.returncodes == [0, 0]  # SIGINT: a clean exit
    events = read_csv(tmp_path / "events.csv")
    if link.max_lag_ns > link_mod.REALTIME_LAG_NS:  # a loaded machine: real time was not kept, and the run says so
        assert (events["kind"] == "realtime_overrun").sum() == 1
        pytest.skip(f"the runner fell {link.max_lag_ns / 1e6:.0f} ms behind real time (machine loaded)")
    if link.states_received < 0.7 * link.ticks * link.n:  # the car processes missed their 20 ms deadlines
        pytest.skip(f"the cars were starved of CPU: {link.states_received} states for {link.ticks} ticks x 2 cars")
    assert res.ok, res.violations
    assert tr["rows"] == 500 and tr["mean_m"] < 0.02 and tr["max_m"] < 0.05
