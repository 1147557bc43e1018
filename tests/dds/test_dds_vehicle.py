"""A DDS simulated car and the DDS fleet link, in one process on loopback (real Cyclone DDS, simulated time)."""

import logging
import math
import threading
import time

import numpy as np
import pytest

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds.link import DdsFleetLink
from cpm_traffic.dds.vehicle import DdsVehicle
from tests.support.dds import CarThread, circle_pose, drive_circles, new_domain

S = 1_000_000_000


@pytest.fixture
def car_and_link():
    """Car 3 at rest in its own participant, and a simulated-time link (the coordinator) for it."""
    made = []

    def make(vid=3, pose=(2.0, 2.0, 0.0), link_ids=None, **kw):
        d, cfg = new_domain()
        car = CarThread(vid, d, cfg, pose, **kw)
        link = DdsFleetLink(link_ids or [vid], domain=d, config=cfg, simulated_time=True, wait_s=20)
        made.append((car, link))
        return car, link

    yield make
    for car, link in made:
        link.close()
        car.join()


def _direct(vid, t, throttle, servo=0.0):
    return m.VehicleCommandDirect(vid, m.header(t), throttle, servo)


def test_car_ignores_commands_for_other_ids(car_and_link):
    car, link = car_and_link()
    other = link._writers[m.VehicleCommandDirect]  # the link itself refuses ids outside its fleet
    for _ in range(50):
        other.write(_direct(4, link.t_ns, 0.8))
        link.tick()
    assert car.car.received == 0  # filtered on the wire id before the car saw them
    assert link.speed[0] == 0.0 and abs(link.x[0] - 2.0) < 0.01
    for _ in range(50):
        link.send(_direct(3, link.t_ns, 0.3))
        link.tick()
    assert link.speed[0] > 0.3 and link.x[0] > 2.1
    assert car.car.received == 50


def _drive_direct(link):
    link.send(_direct(3, link.t_ns, 0.4))


def _line(t0):
    """A straight line along +x from (2, 2) at 0.5 m/s, points 200 ms apart."""
    t = t0 + np.arange(60) * (S // 5)
    s = 0.5 * (t - t0) / S
    return t, np.stack([2.0 + s, np.full_like(s, 2.0), np.full_like(s, 0.5), np.zeros_like(s)], -1)


def _drive_line(link):
    if link.t_ns % (S // 5) == 0:
        t, pv = _line(0)
        k = max(int(np.searchsorted(t, link.t_ns, side="right")) - 1, 0)
        link.send_trajectory(3, t[k : k + 11], pv[k : k + 11], link.t_ns)


def _nan_direct(t):
    msg = _direct(3, t, 0.4)
    msg.motor_throttle = math.nan  # bypass the constructor's check: a foreign sender's bytes
    return msg, "motor_throttle"


def _range_direct(t):
    msg = _direct(3, t, 0.4)
    msg.steering_servo = 3.0
    return msg, "steering_servo"


def _nan_trajectory(t):
    tt, pv = _line(0)
    k = int(np.searchsorted(tt, t, side="right")) - 1
    msg = m.trajectory_command(3, tt[k : k + 11], pv[k : k + 11], t)
    msg.trajectory_points[3].px = math.nan
    return msg, "px"


@pytest.mark.parametrize("drive, bad", [(_drive_direct, _nan_direct), (_drive_direct, _range_direct),
                                        (_drive_line, _nan_trajectory)])
def test_malformed_sample_is_rejected_with_a_reason_and_the_car_drives_on(car_and_link, caplog, drive, bad):
    """A bad sample from the wire is refused, logged once naming the field, and changes nothing:
    the car drives on its last valid command, and the car drains the event."""
    car, link = car_and_link()
    for _ in range(60):
        drive(link)
        link.tick()
    assert link.speed[0] > 0.3
    msg, field = bad(link.t_ns)
    writer = link._writers[type(msg)]
    with caplog.at_level(logging.WARNING):
        writer.write(msg)
        link.tick()
        link.tick()
    assert car.car.rejected == 1
    text = " ".join(r.getMessage() for r in caplog.records)
    assert "rejected" in text and field in text, text
    for _ in range(20):
        drive(link)
        link.tick()
    assert link.speed[0] > 0.3
    assert [e.kind for e in car.car.events] == ["rejected"]
    assert car.car.fleet.drain_events() == []  # the car drained them


def test_car_keeps_tracking_a_circle_with_20_percent_of_commands_dropped(car_and_link):
    car, link = car_and_link(pose=circle_pose(0.0), drop_commands=0.2)
    errs, _ = drive_circles(link, [0.0], seconds=12.0)
    e = errs[:, 0]
    assert np.isfinite(e).all()
    assert e.mean() < 0.02 and e.max() < 0.05, (e.mean(), e.max())
    sent = car.car.received + car.car.dropped
    assert 0.1 < car.car.dropped / sent < 0.3
    assert not [ev for ev in car.car.fleet.drain_events() if ev.kind == "deactivation"]
    assert (link.mode == 4).all()


def test_simulated_time_is_deterministic_and_not_the_wall_clock(car_and_link):
    """Two runs give the same states at the same stamps, and the stamps are the simulated clock (from 0,
    one per 20 ms tick), not Unix time: nothing waits for the wall clock."""
    runs = []
    for _ in range(2):
        car, link = car_and_link(pose=circle_pose(0.0))
        drive_circles(link, [0.0], seconds=4.0, settle_s=0.0)
        runs.append((link.x.copy(), link.y.copy(), link.state_t_ns.copy(), link.t_ns))
    (x1, y1, t1, now1), (x2, y2, t2, now2) = runs
    assert (t1 == t2).all() and (x1 == x2).all() and (y1 == y2).all() and now1 == now2
    assert 4 * S <= now1 < 10 * S and (t1 == now1 - 20_000_000).all()


def test_cars_follow_a_coordinator_whose_clock_starts_later(car_and_link):
    d, cfg = new_domain()
    car = CarThread(3, d, cfg, circle_pose(0.0))  # the car's clock starts at 0
    link = DdsFleetLink([3], domain=d, config=cfg, simulated_time=True, t0_ns=7 * S, wait_s=20)
    try:
        errs, _ = drive_circles(link, [0.0], seconds=4.0)
        assert link.state_t_ns[0] == link.t_ns - 20_000_000
        assert errs.max() < 0.05 and (link.tracking_error < 0.05).all()
        assert not car.car.fleet.drain_events()
    finally:
        link.close()
        car.join()


def test_trajectory_messages_are_bounded_to_100_points(car_and_link):
    car, link = car_and_link()
    t = link.t_ns + np.arange(101) * 100_000_000
    pv = np.zeros((101, 4))
    with pytest.raises(m.MessageError, match="at most 100"):
        link.send_trajectory(3, t, pv, link.t_ns)
    link.send_trajectory(3, t[:100], pv[:100], link.t_ns)  # the bound itself goes through


def test_two_publishers_of_one_vehicle_id_are_reported():
    d, cfg = new_domain()
    cars = [DdsVehicle(5, domain=d, config=cfg, pose=(1.0 + i, 1.0, 0.0)) for i in range(2)]  # real time
    stop = threading.Event()

    def run(car):
        while not stop.is_set():
            car.fleet.t_ns = car.timer.wait()
            car.step()

    threads = [threading.Thread(target=run, args=(c,), daemon=True) for c in cars]
    for th in threads:
        th.start()
    try:
        link = DdsFleetLink([5], domain=d, config=cfg, wait_s=10)
        kinds = []
        for _ in range(25):
            link.tick()
            kinds += [e.kind for e in link.drain_events()]
        assert "duplicate_publisher" in kinds
        assert not link.is_real.any()
    finally:
        stop.set()
        for th in threads:
            th.join(2)


def test_link_reports_a_malformed_state_sample(car_and_link):
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from cpm_traffic.dds import topics

    car, link = car_and_link()
    link.tick()
    x0 = link.x[0]
    q = topics.qos("vehicleState")
    w = DataWriter(link.dp, Topic(link.dp, "vehicleState", m.VehicleState, qos=q), qos=q)
    (bad,) = car.car.fleet.vehicle_states()
    bad.vehicle_id = 9  # its own instance: keep-last 1 must not let car 3's next state overwrite it
    bad.header = m.header(link.t_ns + 10**9)
    bad.pose.x = math.nan
    w.write(bad)
    time.sleep(0.05)
    link.tick()
    events = link.drain_events()
    assert any(e.kind == "malformed" and "Pose2D.x" in e.message for e in events), events
    assert link.x[0] == x0
