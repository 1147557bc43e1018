"""Swappable trajectory controllers: the Tracker interface, the registry, the scenario key."""

import math

import numpy as np
import pytest

from cpm_traffic.cli import main as cli_main
from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.trajectory import reference as refs
from cpm_traffic.vehicle.command_stack import CommandStack, Mode
from cpm_traffic.vehicle.controllers import (
    DEFAULT_TRACKER, TRACKERS, PurePursuitTracker, Tracker, TrajectoryTracker, tracker_class,
)
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS
from cpm_traffic.vehicle.fleet import SimulatedFleet
from cpm_traffic.vehicle.positioning import NOISELESS

S = 1_000_000_000
MS = 1_000_000


class CountingPurePursuit(PurePursuitTracker):
    """The pure-pursuit tracker, counting its calls and the rows it served."""

    def __init__(self, params):
        super().__init__(params)
        self.calls = 0
        self.rows = 0

    def control(self, x, y, yaw, v, inputs_in_flight, voltage, ref):
        self.calls += 1
        self.rows += len(x)
        return super().control(x, y, yaw, v, inputs_in_flight, voltage, ref)


def drive_circle(tracker, seconds=8.0, radius=1.0, speed=0.8):
    """One car on a circle under ``tracker`` (None: the default): (fleet, servo per tick, error per tick)."""
    t, pv = refs.circle(radius=radius, speed=speed, center=(0.0, 0.0), t0_ns=S, duration_s=seconds + 3.0)
    fleet = SimulatedFleet([1], positioning=NOISELESS, t0_ns=int(t[0]), tracker=tracker)
    fleet.place([1], pv[0, 0], pv[0, 1], math.atan2(pv[0, 3], pv[0, 2]))
    servo, error = [], []
    for _ in range(int(seconds * 50)):
        if (fleet.t_ns - int(t[0])) % (200 * MS) == 0:
            tw, pw = refs.window(t, pv, fleet.t_ns, 1600 * MS)
            fleet.send_trajectory(1, tw, pw)
        fleet.tick()
        servo.append(fleet.servo[0])
        error.append(fleet.stack.tracking_error[0])
    return fleet, np.array(servo), np.array(error)


def test_registry_names_classes_that_implement_the_interface():
    assert DEFAULT_TRACKER == "cpm_lab" and TRACKERS["cpm_lab"] is TrajectoryTracker
    assert TRACKERS["pure_pursuit"] is PurePursuitTracker
    for name, cls in TRACKERS.items():
        assert cls.name == name and isinstance(cls(DEFAULT_PARAMETERS), Tracker)
    assert tracker_class("cpm_traffic.vehicle.controllers.pure_pursuit:PurePursuitTracker") is PurePursuitTracker
    for bad in ("nope", "no_such_module:X", "cpm_traffic.vehicle.controllers:Nope", 3):
        with pytest.raises(ValueError) as err:
            tracker_class(bad)
        assert "\n" not in str(err.value)


def test_swapped_tracker_drives_the_car_along_its_trajectory():
    tracker = CountingPurePursuit(DEFAULT_PARAMETERS)
    fleet, servo, error = drive_circle(tracker)
    _, servo_default, error_default = drive_circle(None)
    assert fleet.mode[0] == Mode.TRAJECTORY and not fleet.drain_events()
    assert tracker.calls == len(servo) and tracker.rows == len(servo)  # every tick, the one trajectory row
    assert np.max(np.abs(servo - servo_default)) > 0.01  # its own inputs, not the default's
    # on a 1 m circle at 0.8 m/s, after 2 s, it stays within 6 cm of its reference (measured 4.9 cm;
    # the default tracker: 0.9 cm)
    assert np.nanmax(error[100:]) < 0.06, np.nanmax(error[100:])
    assert np.nanmax(error_default[100:]) < 0.01


def test_replacing_the_stack_tracker_takes_effect():
    stack = CommandStack([1])
    stack.tracker = tracker = CountingPurePursuit(DEFAULT_PARAMETERS)
    t, pv = refs.circle(radius=1.0, speed=0.8, center=(0.0, 0.0), t0_ns=S, duration_s=3.0)
    stack.store.receive(0, t, pv, S)
    stack.traj_va[0] = S
    z = np.zeros(1)
    _, _, mode = stack.step(S, pv[:1, 0], pv[:1, 1], np.full(1, math.pi / 2), z, np.zeros(1, dtype=np.int64),
                            np.full(1, 7.8))
    assert mode[0] == Mode.TRAJECTORY and tracker.calls == 1


def run_scenario(tracker, seconds=12.0):
    """A 4-car lab scenario with the scenario key ``tracker``; the pure-pursuit tracker it makes is
    swapped for the counting one before the cars start."""
    sc = scn.from_dict({"vehicles": 4, "duration": seconds, "tracker": tracker, "record_states": False})
    runner = FleetRunner(sc, None, progress=False)
    if tracker != DEFAULT_TRACKER:
        assert type(runner.tracker) is PurePursuitTracker
        runner.tracker = CountingPurePursuit(DEFAULT_PARAMETERS)
    else:
        assert runner.tracker is None
    runner.start()
    assert runner.fleet.stack.tracker is runner.tracker or tracker == DEFAULT_TRACKER
    errors, servos = [], []
    try:
        for _ in range(int(seconds * 50)):
            runner.step()
            errors.append(runner.fleet.stack.tracking_error.copy())
            servos.append(runner.fleet.servo.copy())
    finally:
        runner.finish()
    return runner, np.array(errors), np.array(servos)


def test_scenario_key_selects_the_tracker():
    runner, errors, servos = run_scenario("pure_pursuit")
    _, _, servos_default = run_scenario("cpm_lab")
    assert runner.tracker.calls > 0 and runner.tracker.rows > 0
    assert (runner.fleet.mode == Mode.TRAJECTORY).any()
    assert np.max(np.abs(servos - servos_default)) > 0.01
    assert np.nanmax(errors[100:]) < 0.1, np.nanmax(errors[100:])  # never near the 0.5 m deactivation


@pytest.mark.parametrize("value", ["nope", "a:b:c", 7])
def test_bad_tracker_is_one_line_and_exit_2(tmp_path, capsys, value):
    f = tmp_path / "s.toml"
    f.write_text(f"tracker = {value!r}\n".replace("'", '"'))
    with pytest.raises(scn.ScenarioError):
        scn.load(f)
    assert cli_main(["run", str(f), "--duration", "1", "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "tracker" in lines[0], err


def test_tracker_that_cannot_be_loaded_is_one_line_and_exit_2(tmp_path, capsys):
    f = tmp_path / "s.toml"
    f.write_text('tracker = "no_such_module:Tracker"\nduration = 1.0\n')
    assert cli_main(["run", str(f), "--out", str(tmp_path / "out"), "-q"]) == 2
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "no_such_module" in lines[0], err
