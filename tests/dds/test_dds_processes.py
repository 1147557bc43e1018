"""DDS cars in their own processes on loopback: typeof, a four-car run, a killed sender."""

import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds import topics
from cpm_traffic.dds.link import DdsFleetLink
from tests.support.dds import car_environment, car_process, circle_pose, drive_circles, finish, new_domain
from tests.support.messages import REFERENCE_FIELDS

ROOT = Path(__file__).resolve().parents[2]
S = 1_000_000_000


def _structs(idl: str) -> dict[str, list[tuple[str, str]]]:
    """struct name -> [(declaration, field name)] from reconstructed IDL."""
    out = {}
    for name, body in re.findall(r"struct\s+(\w+)\s*\{(.*?)\};", idl, re.S):
        fields = []
        for line in body.split(";"):
            line = " ".join(line.split())
            if line:
                decl, _, fname = line.rpartition(" ")
                fields.append((decl, fname))
        out.setdefault(name, fields)
    return out


def test_cyclone_typeof_reconstructs_the_reference_field_lists():
    d, cfg = new_domain()
    car = car_process(7, d, cfg, (2.0, 2.0, 0.0), "--simulated-time")
    try:
        # This process publishes the two topics neither the car nor the link use.
        dp = topics.participant(d, cfg)
        from cyclonedds.pub import DataWriter

        keep = [DataWriter(dp, Topic(dp, n, topics.TOPICS[n].type, qos=topics.qos(n)), qos=topics.qos(n))
                for n in ("vehicleStateList", "stopRequest")]
        link = DdsFleetLink([7], domain=d, config=cfg, simulated_time=True, wait_s=30)
        res = subprocess.run(["cyclonedds", "typeof", ".*", "-i", str(d), "-r", "2s", "--suppress-progress-bar",
                              "--color", "none"], env=car_environment(cfg), capture_output=True, text=True, timeout=60)
        link.close()
    finally:
        finish([car])
    structs = _structs(res.stdout)
    assert {name: [f for _, f in fs] for name, fs in structs.items()} == REFERENCE_FIELDS, res.stdout
    decl = {(s, f): dcl for s, fs in structs.items() for dcl, f in fs}
    assert decl[("VehicleCommandTrajectory", "vehicle_id")] == "@key octet"
    assert decl[("VehicleState", "IPS_update_age_nanoseconds")] == "unsigned long long"
    assert decl[("VehicleCommandTrajectory", "trajectory_points")] == "sequence<TrajectoryPoint>"
    assert decl[("VehicleStateList", "active_vehicle_ids")] == "sequence<long>"
    assert decl[("ReadyStatus", "source_id")] == "string"
    assert res.stdout.count("@final") >= len(REFERENCE_FIELDS)
    assert "@appendable" not in res.stdout and "@mutable" not in res.stdout


def test_four_dds_cars_in_their_own_processes_follow_circles():
    d, cfg = new_domain()
    phases = [0.0, np.pi / 2, np.pi, 3 * np.pi / 2]
    cars = [car_process(i + 1, d, cfg, circle_pose(ph), "--simulated-time") for i, ph in enumerate(phases)]
    try:
        link = DdsFleetLink([1, 2, 3, 4], domain=d, config=cfg, simulated_time=True, wait_s=60)
        t0 = time.perf_counter()
        errs, poses = drive_circles(link, phases, seconds=12.0)
        wall = time.perf_counter() - t0
        link.close()
    finally:
        logs = finish(cars)
    assert np.isfinite(errs).all()
    mean, worst = errs.mean(axis=0), errs.max(axis=0)
    print(f"4 cars, 12 s simulated in {wall:.1f} s: tracking mean {mean.round(4)} max {worst.round(4)} m")
    assert (mean < 0.02).all() and (worst < 0.05).all()
    gaps = [np.hypot(*(poses[:, i] - poses[:, j]).T).min() for i in range(4) for j in range(i + 1, 4)]
    assert min(gaps) > 0.3  # no two cars (0.22 m x 0.108 m) ever close
    for text in logs:
        assert "deactivated" not in text and "rejected" not in text, text
        assert "stop trigger" in text  # every car stopped on uint64 max


def _sender(domain, cfg, vid):
    return subprocess.Popen([sys.executable, str(ROOT / "tests" / "support" / "dds_procs.py"), "sender", "--domain", str(domain),
                             "--id", str(vid)], env=car_environment(cfg), stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
                            text=True)


def test_car_brakes_to_a_stop_within_one_second_plus_a_tick_when_the_sender_is_killed():
    d, cfg = new_domain()
    pose = circle_pose(0.0)
    car = car_process(1, d, cfg, pose)  # real time
    sender = _sender(d, cfg, 1)
    dp = topics.participant(d, cfg)
    states = DataReader(dp, Topic(dp, "vehicleState", m.VehicleState, qos=topics.qos("vehicleState")),
                        qos=topics.qos("vehicleState", depth=200))
    cmds = DataReader(dp, Topic(dp, "vehicleCommandTrajectory", m.VehicleCommandTrajectory,
                                qos=topics.qos("vehicleCommandTrajectory")),
                      qos=topics.qos("vehicleCommandTrajectory", depth=50))
    seen, last_va = [], None
    try:
        end = time.monotonic() + 30
        while time.monotonic() < end:  # drive until the car has been going fast for a while
            seen += [(s.header.create_stamp.nanoseconds, s.speed, s.motor_throttle, s.steering_servo)
                     for s in states.take(200)]
            if sum(1 for s in seen if s[1] > 0.9) > 100:
                break
            time.sleep(0.05)
        assert seen and max(s[1] for s in seen) > 0.9, "the car never got going"
        sender.send_signal(signal.SIGKILL)
        sender.wait(5)
        killed = time.time_ns()
        time.sleep(2.0)
        seen += [(s.header.create_stamp.nanoseconds, s.speed, s.motor_throttle, s.steering_servo)
                 for s in states.take(200)]
        got = cmds.take(50)
        last_va = max(c.header.valid_after_stamp.nanoseconds for c in got)
    finally:
        car.terminate()
        sender.kill()
        finish([car, sender])
    st = np.array(sorted(seen))
    t, v, thr, servo = st.T
    t = t.astype(np.int64)
    assert last_va < killed
    after = t > last_va
    braking = after & (servo == 0.0) & (thr <= 0.0)
    t_brake = t[np.argmax(braking)]
    slow = after & (v < 0.05)
    t_slow = t[np.argmax(slow)]
    t_stop = t[np.argmax(after & (v < 0.01))]
    print(f"last command valid from {last_va}; braking after {(t_brake - last_va) / 1e6:.0f} ms, "
          f"< 5 cm/s after {(t_slow - last_va) / 1e6:.0f} ms, < 1 cm/s after {(t_stop - last_va) / 1e6:.0f} ms")
    assert braking.any() and slow.any()
    # Usable while age < 1 s: the first car tick at or past valid_after + 1 s brakes (on time that
    # is within 1 s plus one 20 ms tick; on a loaded machine the tick itself may run late).
    first_tick = t[after & (t >= last_va + S)].min()
    assert t_brake <= max(last_va + S + 20_000_000, first_tick)
    # Still on the trajectory (servo steering the circle) until then.
    assert (servo[after & (t < last_va + S - 40_000_000)] != 0.0).all()
    # From 1 m/s, active braking (throttle -0.5 v, 80 ms input delay) is below 5 cm/s half a second later
    # (the proportional law then creeps to rest).
    assert t_slow - last_va <= S + 500_000_000
    assert (np.diff(v[t >= t_brake + 100_000_000]) <= 1e-9).all()  # and never speeds up again
