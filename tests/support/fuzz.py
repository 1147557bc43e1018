"""Hypothesis strategies for the hostile-input fuzz tests (tests/test_fuzz_*.py).

``valid(cls)`` draws a well-formed message of any type of :mod:`cpm_traffic.vehicle.messages`;
``field_values(cls)`` draws the keyword arguments of a constructor call in which some
fields (returned as ``perturbed``) hold hostile values: NaN, +-inf, 1e308, negative
and huge integers (beyond uint64), wrong types (str, None, list, dict, bytes, objects),
empty and over-long sequences.
"""

from __future__ import annotations

import math

import numpy as np
from hypothesis import strategies as st

from cpm_traffic.vehicle import messages as m

U64 = m.UINT64_MAX


def weighted(*options):
    """One of the strategies, each as likely as listed (st.one_of flattens nested one_ofs, so a
    strategy made of many alternatives would otherwise crowd out a single one)."""
    return st.sampled_from(range(len(options))).flatmap(lambda i: options[i])

#: Numbers that break naive code: non-finite, extreme, just outside integer ranges.
EXTREME_NUMBERS = st.sampled_from([
    math.nan, math.inf, -math.inf, 1e308, -1e308, 1.7976931348623157e308, 5e-324, -0.0, 1e19, -1.0,
    -1, 0, 256, 2**31, 2**32, 2**63 - 1, 2**63, U64, U64 + 1, -(2**63) - 1, 2**70, 10**400, -(10**400),
    np.float64(math.nan), np.float32(math.inf), np.int64(-5), np.uint64(U64), np.int8(-1),
])
NUMBERS = st.one_of(
    EXTREME_NUMBERS,
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(2**80), 2**80),
)
WRONG_TYPES = st.one_of(
    st.none(), st.booleans(), st.text(max_size=4), st.binary(max_size=4), st.complex_numbers(max_magnitude=1e3),
    st.text(st.characters(blacklist_categories=()), max_size=4),  # lone surrogates too
    st.just("\x00"), st.just("id\udcff"), st.text(min_size=256, max_size=300),
    st.lists(st.integers(0, 3), max_size=3), st.dictionaries(st.text(max_size=2), st.integers(), max_size=2),
    st.just(object()), st.just(np.zeros(2)), st.just("nan"), st.just("1.0"),
)
HOSTILE = weighted(EXTREME_NUMBERS, EXTREME_NUMBERS, NUMBERS, WRONG_TYPES, WRONG_TYPES)

finite = st.floats(allow_nan=False, allow_infinity=False)
unit = st.floats(-1.0, 1.0)
u64 = st.integers(0, U64)
u8 = st.integers(0, 255)

time_stamp = st.builds(m.TimeStamp, u64)
header = st.builds(m.Header, time_stamp, time_stamp)
pose = st.builds(m.Pose2D, finite, finite, finite)
trajectory_point = st.builds(m.TrajectoryPoint, time_stamp, finite, finite, finite, finite)
path_point = st.builds(m.PathPoint, pose, finite)
# CDR strings end at the first NUL; the lab's are short ASCII-ish names
source_id = st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=30)


def _state_fields():
    return dict(
        vehicle_id=u8, header=header, pose=pose, IPS_update_age_nanoseconds=u64,
        **{k: finite for k in ("odometer_distance", "imu_acceleration_forward", "imu_acceleration_left",
                                "imu_acceleration_up", "imu_yaw", "imu_yaw_rate", "speed", "battery_voltage",
                                "motor_current")},
        motor_throttle=unit, steering_servo=unit, is_real=st.booleans(),
    )


vehicle_state = st.builds(m.VehicleState, **_state_fields())
observation = st.builds(m.VehicleObservation, u8, header, pose)

#: Per type: a strategy per field drawing a valid value.
VALID_FIELDS = {
    m.TimeStamp: dict(nanoseconds=u64),
    m.Header: dict(create_stamp=time_stamp, valid_after_stamp=time_stamp),
    m.Pose2D: dict(x=finite, y=finite, yaw=finite),
    m.TrajectoryPoint: dict(t=time_stamp, px=finite, py=finite, vx=finite, vy=finite),
    m.VehicleCommandTrajectory: dict(vehicle_id=u8, header=header,
                                     trajectory_points=st.lists(trajectory_point, max_size=6)),
    m.PathPoint: dict(pose=pose, s=finite),
    m.VehicleCommandPathTracking: dict(vehicle_id=u8, header=header, path=st.lists(path_point, max_size=6),
                                       speed=finite),
    m.VehicleCommandDirect: dict(vehicle_id=u8, header=header, motor_throttle=unit, steering_servo=unit),
    m.VehicleCommandSpeedCurvature: dict(vehicle_id=u8, header=header, speed=finite, curvature=finite),
    m.VehicleState: _state_fields(),
    m.VehicleObservation: dict(vehicle_id=u8, header=header, pose=pose),
    m.VehicleStateList: dict(t_now=u64, period_ms=u64, state_list=st.lists(vehicle_state, max_size=3),
                             vehicle_observation_list=st.lists(observation, max_size=3),
                             active_vehicle_ids=st.lists(st.integers(-(2**31), 2**31 - 1), max_size=5)),
    m.SystemTrigger: dict(next_start=time_stamp),
    m.ReadyStatus: dict(source_id=source_id, next_start_stamp=time_stamp),
    m.StopRequest: dict(vehicle_id=u8),
}
assert set(VALID_FIELDS) == set(m.ALL_TYPES)

#: Element type of each sequence field (hostile sequences: empty, > 100, wrong elements).
SEQUENCE_ELEMENT = {
    "trajectory_points": trajectory_point, "path": path_point, "state_list": vehicle_state,
    "vehicle_observation_list": observation, "active_vehicle_ids": st.integers(-(2**31), 2**31 - 1),
}


def valid(cls):
    return st.builds(cls, **VALID_FIELDS[cls])


def hostile_sequence(element):
    """Sequences the lab cannot take, or containers that are not lists."""
    return st.one_of(
        st.lists(element, min_size=101, max_size=130),  # beyond the RTI bound (for bounded fields)
        st.lists(st.one_of(element, HOSTILE), min_size=1, max_size=5),
        st.tuples(element, HOSTILE),
        st.just(np.arange(3)), st.just({}), st.just("abc"), st.just(b"\x00"), st.none(), st.integers(),
        st.builds(lambda xs: iter(xs), st.lists(element, max_size=2)),
    )


def hostile_for(cls, name):
    if name in SEQUENCE_ELEMENT:
        return st.one_of(hostile_sequence(SEQUENCE_ELEMENT[name]), HOSTILE)
    if name == "source_id":  # strings the wire cannot carry, too long, or not strings
        return weighted(st.text(st.characters(blacklist_categories=()), min_size=1, max_size=6),
                        st.builds(lambda a, b: a + "\x00" + b, st.text(max_size=3), st.text(max_size=3)),
                        st.text(min_size=256, max_size=300), HOSTILE)
    nested = {c for c in VALID_FIELDS}
    alt = st.sampled_from(sorted(nested, key=lambda c: c.__name__)).flatmap(valid)  # a message of another type
    return st.one_of(HOSTILE, alt)


@st.composite
def field_values(draw, cls):  # noqa: D103 - see the module docstring
    """(kwargs, perturbed field names): a constructor call with some fields hostile."""
    spec = VALID_FIELDS[cls]
    names = list(spec)
    k = min(draw(st.sampled_from([1, 1, 1, 2, 3])), len(names))  # mostly one: each hostile value on its own
    perturbed = draw(st.sets(st.sampled_from(names), min_size=1, max_size=k))
    kwargs = {}
    for name in names:
        kwargs[name] = draw(hostile_for(cls, name) if name in perturbed else spec[name])
    return kwargs, perturbed


#: (cls, kwargs, perturbed) for any message type.
constructor_calls = st.sampled_from(list(m.ALL_TYPES)).flatmap(lambda c: field_values(c).map(lambda kp: (c, *kp)))
