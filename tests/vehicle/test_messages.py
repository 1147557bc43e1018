"""Message types: the lab's names, fields and order, validation, XCDR1 round trips."""

import math

import numpy as np
import pytest
from hypothesis import given, strategies as st

from cpm_traffic.vehicle import messages as m
from tests.support.messages import REFERENCE_FIELDS


def test_every_type_has_the_lab_name_and_field_order():
    assert [t.__name__ for t in m.ALL_TYPES] == list(REFERENCE_FIELDS)
    for cls in m.ALL_TYPES:
        assert cls.__idl_typename__ == cls.__name__  # bare name, no module
        assert m.field_names(cls) == REFERENCE_FIELDS[cls.__name__]


def test_keyed_types_mark_vehicle_id():
    for cls in m.ALL_TYPES:
        keyed = [name for name, ann in cls.__idl_field_annotations__.items() if ann.get("key")]
        expected = ["vehicle_id"] if "vehicle_id" in m.field_names(cls) else []
        assert keyed == expected, cls.__name__


def test_types_are_final_and_serialize_as_xcdr1():
    msg = m.VehicleCommandDirect(7, m.header(10, 20), 0.25, -0.5)
    data = msg.serialize()
    assert data[:2] in (b"\x00\x01", b"\x00\x00")  # CDR_LE / CDR_BE: XCDR version 1
    assert m.VehicleCommandDirect.deserialize(data) == msg
    for cls in m.ALL_TYPES:
        assert cls.__idl_annotations__.get("extensibility") == "final", cls.__name__


def _state(**over):
    args = dict(
        vehicle_id=1, header=m.header(0), pose=m.Pose2D(0.0, 0.0, 0.0), IPS_update_age_nanoseconds=0,
        odometer_distance=0.0, imu_acceleration_forward=0.0, imu_acceleration_left=0.0,
        imu_acceleration_up=9.81, imu_yaw=0.0, imu_yaw_rate=0.0, speed=0.0, battery_voltage=7.8,
        motor_current=0.0, motor_throttle=0.0, steering_servo=0.0, is_real=False,
    )
    args.update(over)
    return m.VehicleState(**args)


def test_round_trip_of_nested_and_sequence_types():
    traj = m.trajectory_command(3, np.array([1, 2, 3]) * 10**9, np.arange(12.0).reshape(3, 4), 10**9)
    assert m.VehicleCommandTrajectory.deserialize(traj.serialize()) == traj
    lst = m.VehicleStateList(5, 200, [_state()], [m.VehicleObservation(1, m.header(0), m.Pose2D(1, 2, 3))], [1, 2])
    assert m.VehicleStateList.deserialize(lst.serialize()) == lst
    ready = m.ReadyStatus("vehicle_3", m.TimeStamp(2**64 - 1))
    assert m.ReadyStatus.deserialize(ready.serialize()) == ready
    assert m.SystemTrigger(m.TimeStamp(m.UINT64_MAX)).is_stop


@pytest.mark.parametrize(
    "make, field",
    [
        (lambda: m.VehicleCommandDirect(256, m.header(0), 0.0, 0.0), "vehicle_id"),
        (lambda: m.VehicleCommandDirect(-1, m.header(0), 0.0, 0.0), "vehicle_id"),
        (lambda: m.VehicleCommandDirect(1, m.header(0), 1.5, 0.0), "motor_throttle"),
        (lambda: m.VehicleCommandDirect(1, m.header(0), 0.0, -1.01), "steering_servo"),
        (lambda: m.VehicleCommandDirect(1, m.header(0), math.nan, 0.0), "motor_throttle"),
        (lambda: m.VehicleCommandSpeedCurvature(1, m.header(0), math.inf, 0.0), "speed"),
        (lambda: m.Pose2D(0.0, math.nan, 0.0), "y"),
        (lambda: m.TimeStamp(-5), "nanoseconds"),
        (lambda: m.TimeStamp(2**64), "nanoseconds"),
        (lambda: m.TimeStamp(1.5), "nanoseconds"),
        (lambda: m.TrajectoryPoint(m.TimeStamp(0), 0.0, 0.0, "fast", 0.0), "vx"),
        (lambda: _state(steering_servo=2.0), "steering_servo"),
        (lambda: _state(is_real=1), "is_real"),
        (lambda: m.VehicleCommandTrajectory(1, m.header(0), [m.TrajectoryPoint(m.TimeStamp(i), 0, 0, 0, 0) for i in range(101)]), "trajectory_points"),
        (lambda: m.VehicleCommandTrajectory(1, m.header(0), [1, 2]), "trajectory_points"),
        (lambda: m.ReadyStatus("x" * 256, m.TimeStamp(0)), "source_id"),
    ],
)
def test_construction_rejects_what_the_lab_would_choke_on(make, field):
    with pytest.raises(m.MessageError, match=field):
        make()


def test_deserializing_a_corrupted_sample_is_rejected_too():
    data = bytearray(m.VehicleCommandDirect(3, m.header(0), 0.5, 0.0).serialize())
    nan = np.array([math.nan]).tobytes()
    i = bytes(data).find(np.array([0.5]).tobytes())
    data[i : i + 8] = nan
    with pytest.raises(m.MessageError, match="motor_throttle"):
        m.VehicleCommandDirect.deserialize(bytes(data))


@given(
    vid=st.integers(-1000, 1000),
    f=st.floats(allow_nan=True, allow_infinity=True),
    s=st.floats(allow_nan=True, allow_infinity=True),
)
def test_direct_command_accepts_exactly_the_valid_range(vid, f, s):
    valid = 0 <= vid <= 255 and math.isfinite(f) and math.isfinite(s) and abs(f) <= 1 and abs(s) <= 1
    if valid:
        msg = m.VehicleCommandDirect(vid, m.header(0), f, s)
        assert m.VehicleCommandDirect.deserialize(msg.serialize()) == msg
    else:
        with pytest.raises(m.MessageError):
            m.VehicleCommandDirect(vid, m.header(0), f, s)


def test_trajectory_arrays_round_trip():
    t = np.array([5, 7, 9], dtype=np.int64) * 10**8
    pv = np.random.default_rng(0).normal(size=(3, 4))
    msg = m.trajectory_command(9, t, pv, 0)
    t2, pv2 = m.trajectory_arrays(msg)
    assert t2.dtype == np.int64 and (t2 == t).all() and np.array_equal(pv2, pv)
