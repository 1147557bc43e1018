"""The real-time start/stop protocol (reference section 8) with DDS simulated cars in their own processes.

Every car announces itself with ReadyStatus (source id ``vehicle_<id>``,
``next_start_stamp`` 0 as the lab's timer sends it in real time), publishes
and drives nothing until a SystemTrigger gives the start time, ticks from
the first ``k * 20 ms`` at or after it, and on uint64 max brakes to a stop
and exits 0. Real Cyclone DDS on loopback. The checks are on the cars' own
stamps (a state's stamp is the tick that made it), so they hold on a loaded
machine too; the exact first-tick timing is behind ``-m realtime``.
"""

import functools
import os
import signal
import threading
import time

import numpy as np
import pytest
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader, InvalidSample
from cyclonedds.topic import Topic

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds import topics
from cpm_traffic.dds.link import DdsFleetLink
from cpm_traffic.dds.timing import Coordinator, PeriodicTimer, first_deadline
from cpm_traffic.dds.vehicle import STOP_MAX_TICKS, STOPPED_SPEED
from cpm_traffic.vehicle.dynamics import DT_NS
from tests.support.dds import car_process, finish, new_domain

MS = 1_000_000


def test_first_tick_is_the_first_period_at_or_after_the_start():
    assert first_deadline(1_000 * MS, 20 * MS) == 1_000 * MS  # on the grid: that instant
    assert first_deadline(1_000 * MS + 1, 20 * MS) == 1_020 * MS
    assert first_deadline(1_003 * MS, 20 * MS, 5 * MS) == 1_005 * MS
    assert first_deadline(1_006 * MS, 20 * MS, 5 * MS) == 1_025 * MS
    now = [990 * MS]
    timer = PeriodicTimer(20 * MS, clock=lambda: now[0])
    assert timer.next_deadline() == 1_000 * MS
    timer.start_ns = 1_050 * MS + 1  # before the start: its first period, not the next one
    assert timer.next_deadline() == 1_060 * MS
    now[0] = 2_000 * MS  # a start in the past: the next period from now
    assert timer.next_deadline() == 2_020 * MS


class _Lab:
    """The test's control-center side: ReadyStatus in, SystemTrigger out, states in, direct commands out."""

    def __init__(self, domain, cfg):
        self.dp = dp = topics.participant(domain, cfg)
        self.lcc = Coordinator(dp, "test_control_center")
        self.announcements = DataReader(dp, Topic(dp, "readyStatus", m.ReadyStatus, qos=topics.qos("readyStatus")),
                                        qos=topics.qos("readyStatus", keep_all=True))
        self._states = DataReader(dp, Topic(dp, "vehicleState", m.VehicleState, qos=topics.qos("vehicleState")),
                                  qos=topics.qos("vehicleState", depth=1000))
        q = topics.qos("vehicleCommandDirect")
        self._direct = DataWriter(dp, Topic(dp, "vehicleCommandDirect", m.VehicleCommandDirect, qos=q), qos=q)
        self.states: dict[int, list] = {}
        self.sources: list[str] = []

    def drive(self, vid, throttle=0.5):
        self._direct.write(m.VehicleCommandDirect(vid, m.header(time.time_ns()), throttle, 0.0))

    def collect(self):
        for s in self._states.take(1000):
            if not isinstance(s, InvalidSample):
                self.states.setdefault(s.vehicle_id, []).append(
                    (s.header.create_stamp.nanoseconds, s.speed, s.motor_throttle, s.steering_servo,
                     s.odometer_distance))
        self.sources += [r.source_id for r in self.announcements.take(64) if not isinstance(r, InvalidSample)]

    def track(self, vid) -> np.ndarray:
        """(stamp, speed, throttle, servo, odometer) rows of one car, by stamp."""
        return np.array(sorted(self.states.get(vid, [])), dtype=object).reshape(-1, 5)


def _run_start_stop(lead_ns=500 * MS):
    """Two real-time cars: commands before the start, start, car 1 driven, stop, commands after the stop."""
    d, cfg = new_domain()
    cars = [car_process(1, d, cfg, (1.0, 1.0, 0.0)), car_process(2, d, cfg, (1.0, 2.0, 0.0))]
    lab = _Lab(d, cfg)
    try:
        lab.lcc.wait_for(["vehicle_1", "vehicle_2"], timeout_s=60)
        announced = dict(lab.lcc.next_of)
        for _ in range(20):  # a second of commands before the start: the car does not act on them
            lab.drive(1)
            time.sleep(0.05)
        lab.collect()
        before = {vid: len(rows) for vid, rows in lab.states.items()}
        start = lab.lcc.start(lead_ns)
        sent = time.monotonic()
        end = time.monotonic() + 30
        while time.monotonic() < end:
            lab.drive(1)
            lab.collect()
            if len(lab.states) < 2 and time.monotonic() - sent > 0.5:
                lab.lcc.trigger(start)  # as the link does: a repeat for a car whose reader was not matched yet
                sent = time.monotonic()
            if sum(1 for row in lab.states.get(1, []) if row[1] > 0.5) >= 10 and 2 in lab.states:
                break
            time.sleep(0.05)
        lab.lcc.stop(wait_s=1.0)
        for _ in range(10):  # commands after the stop: ignored, the car brakes
            lab.drive(1)
            time.sleep(0.05)
        codes = []
        for p in cars:
            try:
                codes.append(p.wait(45))  # (a loaded 2-core machine: 15 s was not always enough)
            except Exception:
                codes.append(None)
        lab.collect()
    finally:
        logs = finish(cars)
    return announced, before, start, lab, codes, logs


def test_real_time_cars_wait_for_the_start_trigger_and_brake_to_a_stop_on_uint64_max():
    t0 = time.perf_counter()
    announced, before, start, lab, codes, logs = _run_start_stop()
    wall = time.perf_counter() - t0
    assert announced == {"vehicle_1": 0, "vehicle_2": 0}  # real time: next_start_stamp 0, as the lab's timer
    assert before == {}, "a car published before the start"
    assert codes == [0, 0], logs
    first = first_deadline(start, DT_NS)
    car1, car2 = lab.track(1), lab.track(2)
    for rows in (car1, car2):
        stamps = rows[:, 0].astype(np.int64)
        assert stamps.min() >= first  # nothing stamped before the start
        assert (stamps % DT_NS == 0).all()  # on the k * 20 ms grid (offset 0)
    # Car 1 had been sent commands for a second before the start: it starts standing, then drives.
    assert car1[0, 4] == 0.0 and car1[0, 1] == 0.0
    moving = car1[:, 1].astype(float) > 0
    assert car1[np.argmax(moving), 0] > start and car1[:, 1].max() > 0.5
    # Car 2 got no commands: it stays put.
    assert (car2[:, 1] == 0.0).all() and (car2[:, 4] == 0.0).all()
    # The stop: braked (servo 0, throttle <= 0) to below 1 cm/s despite the commands that kept coming, then ended.
    fastest = int(np.argmax(car1[:, 1].astype(float)))
    tail = car1[fastest + 1 :]
    braking = (tail[:, 3] == 0.0) & (tail[:, 2] <= 0.0)
    assert braking.any()
    k = int(np.argmax(braking))
    assert braking[k:].all() and (np.diff(tail[k:, 1].astype(float)) <= 1e-9).all()
    assert tail[-1, 1] < STOPPED_SPEED
    assert len(tail) - k <= STOP_MAX_TICKS + 5
    for text in logs:
        assert "start trigger for t=%d" % start in text, text
        assert "stop trigger after" in text and "braked" in text, text
    print(f"start/stop, 2 car processes: {wall:.1f} s wall; car 1 {len(car1)} states, "
          f"{len(tail) - k} braking, last speed {tail[-1, 1]:.4f} m/s")


@pytest.mark.realtime
def test_real_time_cars_tick_from_the_first_period_of_the_start_without_gaps():
    _, _, start, lab, codes, logs = _run_start_stop(lead_ns=1_000 * MS)
    assert codes == [0, 0], logs
    for vid in (1, 2):
        stamps = lab.track(vid)[:, 0].astype(np.int64)
        assert stamps[0] == first_deadline(start, DT_NS)
        assert (np.diff(stamps) == DT_NS).all()  # every period ran (no overrun on an idle machine)


def test_a_car_that_misses_the_start_trigger_stays_put_until_the_link_closes():
    d, cfg = new_domain()
    link = DdsFleetLink([3], domain=d, config=cfg, wait_s=None)  # real time: the control center's side
    lab = _Lab(d, cfg)
    link.coordinator.start(0)  # the trigger goes out before the car exists (volatile: it never sees it)
    car = car_process(3, d, cfg, (2.0, 2.0, 0.0))
    try:
        link.coordinator.wait_for(["vehicle_3"], timeout_s=60)
        end = time.monotonic() + 6.0
        while time.monotonic() < end and lab.sources.count("vehicle_3") < 2:  # until it announced itself again
            lab.drive(3)
            lab.collect()
            time.sleep(0.05)
        for _ in range(10):
            lab.drive(3)
            time.sleep(0.05)
        lab.collect()
        alive = car.poll() is None
        link.close()  # the stop trigger: a car waiting for its start ends at once
        code = car.wait(10)
    finally:
        (log,) = finish([car])
    assert lab.sources.count("vehicle_3") >= 2  # it announced itself again while it waited (every 2 s)
    assert alive and not lab.states, "the car published or drove without a start"
    assert code == 0, log
    assert "stop trigger before the start" in log, log


def test_real_time_run_starts_spawned_cars_on_the_trigger_and_stops_them_on_sigint(tmp_path, monkeypatch):
    """The runner's real-car path (real time, the start protocol) with simulated cars standing in; SIGINT ends it."""
    import cpm_traffic.dds.link as link_mod
    from cpm_traffic.sim.runner import FleetRunner
    from cpm_traffic.sim.scenario import Scenario

    if threading.current_thread() is not threading.main_thread():
        pytest.skip("the runner's SIGINT handler needs the main thread")
    monkeypatch.setattr(link_mod, "make_fleet_link", functools.partial(link_mod.make_fleet_link, simulated_time=False))
    domain, _ = new_domain()
    sc = Scenario(network="grid:3x3", vehicles=2, duration=60.0, seed=1, positioning_noise=False, transport="dds",
                  dds_spawn=True, dds_domain=domain)
    runner = FleetRunner(sc, tmp_path, progress=False)
    interrupt = threading.Timer(0.0, os.kill, (os.getpid(), signal.SIGINT))

    def start_then_interrupt():
        FleetRunner.start(runner)
        interrupt.interval = 2.0  # two seconds into the loop
        interrupt.start()

    monkeypatch.setattr(runner, "start", start_then_interrupt)
    t0 = time.perf_counter()
    try:
        res = runner.run()
    finally:
        interrupt.cancel()
    wall = time.perf_counter() - t0
    link = runner.fleet
    assert res.summary["live"]["interrupted"] and link.ticks < 60 * 50
    # The link waited for both cars' ReadyStatus (they publish nothing before the start), then started them.
    assert link.start_ns is not None and link.ready_s is not None
    assert link.time_base_ns > 10**18  # the runner's clock mapped onto the cars' Unix clock
    assert link.launcher.returncodes == [0, 0]  # they ended on the stop trigger, not on a signal
    for vid, text in link.launcher.logs().items():
        assert f"start trigger for t={link.start_ns}" in text, text
        assert "stop trigger after" in text and "braked" in text and "interrupted" not in text, text
    print(f"real-time run interrupted after {link.ticks} ticks, {wall:.1f} s wall")


def test_real_time_link_maps_the_runners_clock_at_its_first_command_not_at_start_at():
    """The runner's start-up after ``start_at`` (SUMO's lead steps) must not make its first tick late."""
    d, cfg = new_domain()
    links = [DdsFleetLink([1], domain=d, config=cfg, wait_s=None) for _ in range(2)]  # real time; no car needed
    try:
        link = links[0]
        link.start_at(200 * MS)
        base = link.time_base_ns
        time.sleep(0.3)  # the runner's own start-up
        link.send(m.VehicleCommandDirect(1, m.header(link.t_ns), 0.0, 0.0))
        assert link.t_ns == 200 * MS and link.time_base_ns - base >= 280 * MS
        link.tick()
        assert link.t_ns == 220 * MS and not [e for e in link.drain_events() if e.kind == "realtime_overrun"]
        # The first command from a late tick: the car's states can show it only from when it left, not from t_ns.
        late = links[1]
        late.start_at(0)
        late.tick()
        time.sleep(0.3)
        late.send(m.VehicleCommandDirect(1, m.header(late.t_ns), 0.0, 0.0))
        assert late.t_ns == 20 * MS and late._streak_ns[0] >= late.t_ns + 250 * MS
    finally:
        for link in links:
            link.close()
