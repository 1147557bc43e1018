"""A DDS car against a controller written only from the IDL, real Cyclone DDS on loopback.

The controller below declares its own types from the lab's IDL (reference section 1), not this
package's message classes, and uses Cyclone's own QoS. The car runs in real time from power-up
(no start trigger), as the lab's firmware does. While the car drives on a valid trajectory the
controller sends a stale duplicate (an earlier message again), a message with a NaN point and an
out-of-order copy (an earlier message arriving after a later one): the car keeps driving, and each
bad sample is logged once by reason.
"""

import logging
import math
import threading
import time
from dataclasses import dataclass

import pytest
from cyclonedds.core import Policy, Qos
from cyclonedds.domain import DomainParticipant
from cyclonedds.idl import IdlStruct
from cyclonedds.idl import annotations as annotate
from cyclonedds.idl import types
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from cpm_traffic.dds.vehicle import DdsVehicle
from cpm_traffic.vehicle.positioning import NOISELESS
from tests.support.dds import new_domain

MS = 1_000_000


@dataclass
@annotate.final
class TimeStamp(IdlStruct, typename="TimeStamp"):
    nanoseconds: types.uint64


@dataclass
@annotate.final
class Header(IdlStruct, typename="Header"):
    create_stamp: TimeStamp
    valid_after_stamp: TimeStamp


@dataclass
@annotate.final
class Pose2D(IdlStruct, typename="Pose2D"):
    x: types.float64
    y: types.float64
    yaw: types.float64


@dataclass
@annotate.final
class TrajectoryPoint(IdlStruct, typename="TrajectoryPoint"):
    t: TimeStamp
    px: types.float64
    py: types.float64
    vx: types.float64
    vy: types.float64


@dataclass
@annotate.final
class VehicleCommandTrajectory(IdlStruct, typename="VehicleCommandTrajectory"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    trajectory_points: types.sequence[TrajectoryPoint]


@dataclass
@annotate.final
class VehicleState(IdlStruct, typename="VehicleState"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    pose: Pose2D
    IPS_update_age_nanoseconds: types.uint64
    odometer_distance: types.float64
    imu_acceleration_forward: types.float64
    imu_acceleration_left: types.float64
    imu_acceleration_up: types.float64
    imu_yaw: types.float64
    imu_yaw_rate: types.float64
    speed: types.float64
    battery_voltage: types.float64
    motor_current: types.float64
    motor_throttle: types.float64
    steering_servo: types.float64
    is_real: bool


BEST_EFFORT = Qos(Policy.Reliability.BestEffort, Policy.History.KeepLast(1))
CAR, X0, Y0, SPEED = 7, 1.0, 2.0, 0.6


def line_message(t_start, now, create, valid_after=None, nan=False):
    """The newest past point and 1.6 s of future points (200 ms apart) of a line at SPEED along x."""
    first = t_start + max(0, (now - t_start) // (200 * MS)) * 200 * MS
    pts = []
    for k in range(10):
        t = first + k * 200 * MS
        x = X0 + SPEED * (t - t_start) / 1e9
        pts.append(TrajectoryPoint(TimeStamp(t), math.nan if nan and k == 3 else x, Y0, SPEED, 0.0))
    va = create if valid_after is None else valid_after
    return VehicleCommandTrajectory(CAR, Header(TimeStamp(create), TimeStamp(va)), pts)


@pytest.mark.parametrize("firmware", ["spec", "cpm_lab"])
def test_car_drives_on_through_bad_samples_from_an_idl_only_controller(firmware, caplog):
    caplog.set_level(logging.WARNING, logger="cpm_traffic.vehicle.command_stack")
    domain, cfg = new_domain()
    car = DdsVehicle(CAR, domain=domain, config=cfg, pose=(X0, Y0, 0.0), simulated_time=False,
                     firmware=firmware, start_trigger=False, positioning=NOISELESS)
    ticks = {}
    thread = threading.Thread(target=lambda: ticks.setdefault("n", car.run(duration_s=7.0)), daemon=True)
    thread.start()
    dp = DomainParticipant(domain)
    writer = DataWriter(dp, Topic(dp, "vehicleCommandTrajectory", VehicleCommandTrajectory, qos=BEST_EFFORT),
                        qos=BEST_EFFORT)
    reader = DataReader(dp, Topic(dp, "vehicleState", VehicleState, qos=BEST_EFFORT), qos=BEST_EFFORT)
    try:
        time.sleep(0.5)  # discovery
        t_start = time.time_ns()
        sent, states = [], []
        bad_at = {15: "stale", 18: "nan", 21: "out_of_order"}  # send slots (every 200 ms)
        for slot in range(30):
            now = time.time_ns()
            msg = line_message(t_start, now, now)
            writer.write(msg)
            sent.append(msg)
            time.sleep(0.01)
            what = bad_at.get(slot)
            if what == "stale":
                writer.write(sent[slot - 5])  # the message of 1 s ago once more
            elif what == "nan":
                writer.write(line_message(t_start, now, time.time_ns(), nan=True))
            elif what == "out_of_order":
                writer.write(sent[slot - 2])  # a copy of an earlier message after a later one
            states += [s for s in reader.take(N=50) if isinstance(s, VehicleState)]
            time.sleep(max(0.0, (t_start + (slot + 1) * 200 * MS - time.time_ns()) / 1e9))
        states += [s for s in reader.take(N=50) if isinstance(s, VehicleState)]
    finally:
        thread.join(10)
        car.close()
    assert not thread.is_alive()
    late = [s for s in states if s.header.create_stamp.nanoseconds > t_start + 3_000 * MS]
    assert late, "no states from the car after the bad samples"
    assert min(s.speed for s in late) > 0.4, "the car did not keep driving"
    x_ref = X0 + SPEED * (late[-1].header.create_stamp.nanoseconds - t_start) / 1e9
    assert abs(late[-1].pose.x - x_ref) < 0.15 and abs(late[-1].pose.y - Y0) < 0.05
    reasons = [e.reason for e in car.events if e.kind == "rejected"]
    assert sorted(reasons) == ["trajectory:not_finite", "trajectory:stale"], reasons
    stale_repeats = car.fleet.stack.event_repeats().get((CAR, "rejected", "trajectory:stale"), 0)
    assert stale_repeats == 1  # the out-of-order copy: the same reason, counted, not logged again
    logged = [r.getMessage() for r in caplog.records if "rejected" in r.getMessage()]
    assert len(logged) == 2, logged
