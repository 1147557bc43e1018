"""The closed loop with real SUMO (libsumo): invariants, outputs, determinism, bad input."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.network import NetworkError
from cpm_traffic.sim.recorder import read_csv
from cpm_traffic.traffic.world import RoutingError
from cpm_traffic.sim.runner import FleetRunner, run

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def grid_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("grid_run")
    sc = scn.Scenario(network="grid:4x4", vehicles=40, background=6, duration=60.0, seed=1)
    return run(sc, out, progress=False), out


def test_grid_fleet_keeps_every_invariant(grid_run):
    result, out = grid_run
    live = result.summary["live"]
    assert result.ok, result.violations
    assert live["collisions"] == 0 and live["background_collisions"] == 0
    assert live["limit_violations"] == 0 and live["deactivations"] == 0 and live["rejected"] == 0
    assert live["max_curvature"] < 3.0 and live["max_acceleration"] < 5.0
    assert 100 <= live["min_spacing_ms"] <= live["max_spacing_ms"] <= 400
    assert live["min_lead_ms"] >= 1000
    assert live["tracking_error_mean"] < 0.02 and live["tracking_error_max"] < 0.05
    assert live["distance_per_car_min"] > 0.5  # nobody stuck for the whole minute (no deadlock)


def test_outputs_agree_with_the_live_figures(grid_run):
    result, out = grid_run
    s = json.loads((out / "summary.json").read_text())
    assert s["collisions"]["recomputed"] == 0 == s["collisions"]["events"]
    # the car measures against its own estimate (positioning noise up to +-2 mm on x and y, so up to
    # 2.8 mm off), the report against where the car was
    assert s["tracking_error"]["max_m"] == pytest.approx(result.summary["live"]["tracking_error_max"], abs=3e-3)
    assert s["tracking_error"]["mean_m"] < 0.02
    states = read_csv(out / "states.csv")
    assert set(states) == {"t_ns", "vehicle_id", "x", "y", "yaw", "speed", "mode"}
    assert np.unique(states["vehicle_id"]).size == 40
    assert np.all(np.diff(np.unique(states["t_ns"])) == 20_000_000)
    commands = read_csv(out / "commands.csv")
    assert set(commands) == {"send_time_ns", "vehicle_id", "t_ns", "px", "py", "vx", "vy"}
    per_msg = np.unique(np.stack([commands["send_time_ns"], commands["vehicle_id"]], 1), axis=0, return_counts=True)[1]
    assert per_msg.max() <= 100
    for png in ("paths.png", "tracking_error.png", "speed.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_same_seed_gives_byte_identical_csvs(tmp_path):
    sc = scn.Scenario(network="grid:3x3", vehicles=8, duration=6.0, seed=4)
    for name in ("a", "b"):
        run(sc, tmp_path / name, progress=False)
    run(sc.override(seed=5), tmp_path / "c", progress=False)
    for f in ("commands.csv", "states.csv", "events.csv"):
        assert (tmp_path / "a" / f).read_bytes() == (tmp_path / "b" / f).read_bytes()
    assert (tmp_path / "a" / "states.csv").read_bytes() != (tmp_path / "c" / "states.csv").read_bytes()


def test_every_sent_message_leads_and_is_spaced(tmp_path):
    res = run(scn.Scenario(network="grid:3x3", vehicles=6, duration=8.0, seed=2), tmp_path, progress=False)
    c = read_csv(tmp_path / "commands.csv")
    for (send, vid) in np.unique(np.stack([c["send_time_ns"], c["vehicle_id"]], 1), axis=0)[::7]:
        m = (c["send_time_ns"] == send) & (c["vehicle_id"] == vid)
        t = c["t_ns"][m]
        assert (np.diff(t) > 0).all() and t[-1] - send >= 1_000_000_000 and t[0] <= send
        assert np.all((np.diff(t) >= 100_000_000) & (np.diff(t) <= 400_000_000))
    assert res.ok


@pytest.mark.parametrize("period", [0.1, 0.4])
def test_trajectory_period_sets_the_spacing(tmp_path, period):
    """The spacing follows the scenario's period at both ends of the lab's range (0.1 s used to
    crash: SUMO was already on the grid, so the cars' states were never read before planning)."""
    res = run(scn.Scenario(network="grid:3x3", vehicles=6, duration=6.0, seed=2, trajectory_period=period,
                           lead=1.0 + 2 * period), tmp_path, progress=False)
    c = read_csv(tmp_path / "commands.csv")
    assert set(np.unique(np.diff(np.unique(c["t_ns"])))) == {int(period * 1e9)}
    assert res.summary["trajectory"]["spacing_min_ms"] == res.summary["trajectory"]["spacing_max_ms"] == period * 1e3
    assert res.ok


def test_explicit_routes_are_driven(tmp_path):
    import sumolib

    from cpm_traffic.network import resolve_network

    net = sumolib.net.readNet(str(resolve_network("grid:3x3").net_file))
    edge = sorted(e.getID() for e in net.getEdges())[0]
    nxt = sorted(e.getID() for e in net.getEdge(edge).getOutgoing())[0]
    sc = scn.Scenario(network="grid:3x3", vehicles=1, duration=4.0, routes=[[edge, nxt]])
    r = FleetRunner(sc, None, progress=False)
    r.start()
    import libsumo

    assert list(libsumo.vehicle.getRoute(r.sumo_ids[0]))[:2] == [edge, nxt]
    r.step(100)
    assert r.finish().ok


# --- bad input ------------------------------------------------------------------------

def test_missing_network_is_named(tmp_path):
    with pytest.raises(NetworkError, match="nope.net.xml"):
        FleetRunner(scn.Scenario(network=str(tmp_path / "nope.net.xml")), None)


def test_corrupt_network_is_named(tmp_path):
    bad = tmp_path / "bad.net.xml"
    bad.write_text("<net><edge id=")
    with pytest.raises(NetworkError, match="bad.net.xml"):
        FleetRunner(scn.Scenario(network=str(bad)), None)


def test_unknown_route_edge_is_named():
    sc = scn.Scenario(network="grid:3x3", vehicles=1, routes=[["n0_1_n0_2", "no_such_edge"]])
    with pytest.raises(RoutingError, match="no_such_edge"):
        FleetRunner(sc, None).run()


def test_route_waypoints_are_joined_by_fastest_paths():
    sc = scn.Scenario(network="grid:3x3", vehicles=1, duration=1.0, routes=[["n0_1_n0_2", "n3_2_n3_1"]])
    r = FleetRunner(sc, None, progress=False)
    r.start()
    import libsumo

    route = list(libsumo.vehicle.getRoute(r.sumo_ids[0]))
    assert route[0] == "n0_1_n0_2" and "n3_2_n3_1" in route and len(route) > 2
    r.finish()


def test_more_cars_than_fit_is_refused():
    from cpm_traffic.network.errors import TooManyCarsError

    with pytest.raises(TooManyCarsError, match="do not fit"):
        FleetRunner(scn.Scenario(network="grid:2x2", vehicles=200, duration=1.0), None).run()


@pytest.mark.parametrize(
    "text, pattern",
    [
        ("vehicles = 20\nspeed_of_light = 3", "unknown scenario key.*speed_of_light"),
        ("vehicles = -3", "vehicles"),
        ("vehicles = 2.5", "vehicles"),
        ("duration = nan", "duration"),
        ('transport = "carrier pigeon"', "transport"),
        ("trajectory_period = 0.5", "trajectory_period"),
        ("lead = 0.9", "lead"),
        ('routes = [["a"]]\nvehicles = 2', "routes"),
        ("vehicles = [", "not valid TOML"),
    ],
)
def test_bad_scenario_files_name_the_key(tmp_path, text, pattern):
    f = tmp_path / "s.toml"
    f.write_text(text)
    with pytest.raises(scn.ScenarioError, match=pattern):
        scn.load(f)


def test_scenario_paths_are_relative_to_the_file(tmp_path):
    (tmp_path / "sub").mkdir()
    f = tmp_path / "sub" / "s.toml"
    f.write_text('network = "nets/x.net.xml"\nvehicles = 3')
    assert scn.load(f).network_path == str(tmp_path / "sub" / "nets" / "x.net.xml")


def cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "cpm_traffic.cli", *args], capture_output=True, text=True,
                          cwd=cwd, timeout=300)


def test_cli_reports_bad_input_and_exits_2(tmp_path, capsys):
    """Checked before SUMO starts: in this process (the exit status of a real process: test_cli_usage)."""
    from cpm_traffic.cli import main

    assert main(["run", "--net", str(tmp_path / "missing.net.xml"), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "missing.net.xml" in capsys.readouterr().err
    assert main(["run", str(tmp_path / "none.toml"), "--out", str(tmp_path / "o"), "-q"]) == 2
    assert "none.toml" in capsys.readouterr().err
    assert main(["report", str(tmp_path)]) == 2
    assert "no run" in capsys.readouterr().err


def test_cli_runs_a_scenario_and_rebuilds_its_report(tmp_path):
    out = tmp_path / "o"
    p = cli("run", "--net", "grid:3x3", "--vehicles", "4", "--duration", "4", "--out", str(out), "-q")
    assert p.returncode == 0, p.stderr
    assert "collisions=0" in p.stdout and (out / "summary.json").is_file()
    first = json.loads((out / "summary.json").read_text())
    (out / "summary.json").unlink()
    (out / "paths.png").unlink()
    p = cli("report", str(out))
    assert p.returncode == 0, p.stderr
    again = json.loads((out / "summary.json").read_text())
    assert again["tracking_error"] == first["tracking_error"] and (out / "paths.png").is_file()


def _run_until_csv_grows(out, args):
    import signal as _signal  # noqa: F401
    import time

    p = subprocess.Popen([sys.executable, "-m", "cpm_traffic.cli", "run", *args, "--out", str(out), "-q"],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        f = out / "states.csv"
        if f.is_file() and f.stat().st_size > 60_000:  # a few simulated seconds, more than one flush
            return p
        time.sleep(0.2)
    p.kill()
    raise AssertionError("the run never got going")


def test_sigint_stops_the_run_and_writes_the_summary(tmp_path):
    import signal

    p = _run_until_csv_grows(tmp_path, ["--net", "grid:3x3", "--vehicles", "6", "--duration", "3600"])
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=120)
    assert p.returncode == 130, stderr  # an interrupted run is not a success
    assert "stopped by SIGINT" in stderr and "Traceback" not in stderr
    meta = json.loads((tmp_path / "run.json").read_text())
    assert meta["interrupted"] is True and meta["signal"] == "SIGINT" and 0 < meta["simulated_s"] < 3600
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["vehicles"] == 6 and summary["sim_duration_s"] > 0
    assert summary["interrupted"] is True and summary["simulated_s"] == meta["simulated_s"]
    ticks = np.unique(read_csv(tmp_path / "states.csv")["t_ns"]).size  # no row lost on the way out
    assert abs(ticks - meta["simulated_s"] / 0.02) <= 1


class _CallersSignal(Exception):
    pass


@pytest.mark.parametrize("name", ["SIGINT", "SIGTERM"])
def test_a_signal_while_start_up_opens_the_outputs_is_the_callers_and_leaves_nothing_open(tmp_path, monkeypatch, name):
    """The run's handlers are in place from before start-up: a signal as the outputs are being
    opened does what the caller's handler does (Ctrl-C: KeyboardInterrupt), and SUMO, the files
    and the folder's lock are closed; the next run in this process starts (one SUMO per process)."""
    import os
    import signal

    from cpm_traffic.sim import recorder as rec_mod
    from cpm_traffic.sim.outputs import OutputFolder

    sig = getattr(signal, name)
    expected = KeyboardInterrupt if name == "SIGINT" else _CallersSignal

    def callers(signum, frame):
        raise _CallersSignal

    write_network = rec_mod.Recorder.write_network

    def signalled(self, layout):
        write_network(self, layout)
        os.kill(os.getpid(), sig)

    monkeypatch.setattr(rec_mod.Recorder, "write_network", signalled)
    previous = signal.signal(signal.SIGTERM, callers)
    try:
        sc = scn.Scenario(network="grid:3x3", vehicles=2, duration=2.0)
        runner = FleetRunner(sc, tmp_path / "a", progress=False)
        with pytest.raises(expected):
            runner.run()
        assert signal.getsignal(signal.SIGTERM) is callers and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    finally:
        signal.signal(signal.SIGTERM, previous)
    assert runner.recorder._closed
    OutputFolder.open(tmp_path / "a").release()  # the lock went with the failed start-up
    monkeypatch.undo()
    assert run(sc, tmp_path / "b", progress=False).summary["ticks"] == 100


def test_sigkill_leaves_csvs_that_parse_and_a_report_can_be_rebuilt(tmp_path):
    p = _run_until_csv_grows(tmp_path, ["--net", "grid:3x3", "--vehicles", "6", "--duration", "3600"])
    p.kill()
    p.wait(timeout=30)
    states = read_csv(tmp_path / "states.csv")
    assert states["t_ns"].size > 1000 and np.isfinite(states["x"]).all()
    r = cli("report", str(tmp_path))
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "summary.json").read_text())["collisions"]["recomputed"] == 0


def test_background_vehicles_drive():
    import libsumo

    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=2, background=4, duration=10.0, seed=3), None,
                    progress=False)
    r.start()
    r.step(500)
    try:
        assert all(libsumo.vehicle.getDistance(v) > 0.5 for v in r.world.background)
    finally:
        r.finish()


def test_a_car_that_stops_on_its_own_stops_the_cars_behind_it(tmp_path):
    """The leader loses its position fix and deactivates after 3 s; SUMO runs ahead, so the
    follower's trajectory already leads into where the leader really stands: it must be
    stopped, and nobody may collide."""
    import sumolib

    from cpm_traffic.network import resolve_network

    net = sumolib.net.readNet(str(resolve_network("grid:3x3").net_file))
    route = [sorted(e.getID() for e in net.getEdges())[0]]
    for _ in range(3):  # straight on where possible: the two cars share every lane
        nxt = sorted(net.getEdge(route[-1]).getOutgoing(), key=lambda e: e.getID())
        route.append(nxt[0].getID())
    sc = scn.Scenario(network="grid:3x3", vehicles=2, duration=30.0, routes=[route, route], seed=0)
    r = FleetRunner(sc, tmp_path, progress=False)
    r.start()
    r.step(150)  # both cars under way, the second behind the first on the same lanes
    lead = int(np.argmax(r.fleet.dynamics.odometer))
    r.fleet.positioning.blind[lead] = True
    r.step(300)
    stopped_at = r.fleet.dynamics.odometer[1 - lead]
    r.step(600)
    assert r.fleet.dynamics.odometer[1 - lead] > stopped_at + 0.2  # resumed, it queued up behind
    result = r.finish()
    live = result.summary["live"]
    assert live["deactivations"] == 1 and live["collisions"] == 0
    events = read_csv(tmp_path / "events.csv")
    assert list(events["kind"][:2]) == ["deactivation", "emergency_stop"]
    assert "position_stale" in events["detail"][0]
    # the blind leader stays held (its twin put back where it stands); the follower, stopped
    # behind it, drives on after standing 2 s and SUMO queues it behind the leader: no new stop
    assert list(events["kind"][2:]) == ["resumed"] and int(events["vehicle_id"][2]) != lead
    assert r.held[lead] and not r.held[1 - lead]
    # the leader stands; the follower is kept out of the junction the leader holds and, after
    # waiting there, takes another free connection around it (intersection manager detour)
    assert abs(r.fleet.dynamics.v[lead]) < 0.02
    assert r.intersections.stats["detours"] >= 1


def test_a_car_overlapping_a_background_vehicle_is_counted_once_and_named():
    """The runner's box check covers SUMO's background vehicles too (their boxes from the lead's
    history): a new overlap with one is a background collision naming it, counted once while it lasts."""
    sc = scn.Scenario(network="grid:3x3", vehicles=2, background=1, duration=5.0, seed=2)
    r = FleetRunner(sc, None, progress=False)
    r.start()
    try:
        r.step(5)
        d = r.fleet.dynamics
        r.last_pairs = set()
        r.stats["background_collisions"] = r.stats["collisions"] = 0
        far = np.full(1, 1e3)
        r.bg_history.appendleft((far, far, np.zeros(1)))  # the background vehicle far away: nothing
        r._check_collisions(None, r.fleet.t_ns)
        assert r.stats["background_collisions"] == 0 and not r.last_pairs
        on_car = (d.x[:1] + 0.05, d.y[:1].copy(), d.yaw[:1].copy())  # half a car from car 0
        r.bg_history.appendleft(on_car)
        for _ in range(3):  # an overlap that lasts is one collision
            r._check_collisions(None, r.fleet.t_ns)
        assert r.stats["background_collisions"] == 1 and r.stats["collisions"] == 0
        assert r.last_pairs == {(0, 2)}
        r.bg_history.appendleft((np.full(1, np.nan),) * 3)  # gone from SUMO: no box
        r._check_collisions(None, r.fleet.t_ns)
        assert not r.last_pairs
    finally:
        r.finish()


def test_start_up_objects_are_left_out_of_the_loops_collections():
    """Start-up's objects are frozen out of garbage collection while the loop runs, handed back at finish."""
    import gc

    before = gc.get_freeze_count()  # (a runner an earlier test left unfinished may hold some)
    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=2, duration=1.0), None, progress=False)
    r.start()
    try:
        assert gc.get_freeze_count() > before + 10_000  # the network, its lane geometry, SUMO's wrappers
        r.step(10)
    finally:
        r.finish()
    assert gc.get_freeze_count() == 0
