"""Hostile input: every message constructor and ``deserialize`` of arbitrary bytes.

Outcome is always either a valid message (it serializes and round-trips) or a
``MessageError`` naming the field; never another exception type.
"""

import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from cpm_traffic.vehicle import messages as m
from tests.support.fuzz import VALID_FIELDS, constructor_calls, valid

TYPES = list(m.ALL_TYPES)
#: "Type.field" for every field of every type: what an error must name.
FIELD_NAMES = {f"{c.__name__}.{f}" for c in TYPES for f in m.field_names(c)}


def assert_valid(msg):
    """An accepted message holds only values the lab can use, and survives the wire."""
    cls = type(msg)
    for name in m.field_names(cls):
        value = getattr(msg, name)
        if isinstance(value, float):
            assert math.isfinite(value), (name, value)
        elif isinstance(value, int) and not isinstance(value, bool):
            assert -(2**63) <= value <= m.UINT64_MAX, (name, value)
    back = cls.deserialize(msg.serialize())
    assert back == msg


@settings(max_examples=600, deadline=None)
@given(case=constructor_calls)
# float(10**400) overflowed: an OverflowError, not a MessageError
@example(case=(m.Pose2D, dict(x=10**400, y=0.0, yaw=0.0), {"x"}))
@example(case=(m.VehicleCommandSpeedCurvature, dict(vehicle_id=1, header=m.header(0), speed=-(10**400), curvature=0.0),
               {"speed"}))
# strings the wire cannot carry: serialize raised UnicodeEncodeError; a NUL cut the id short on the wire
@example(case=(m.ReadyStatus, dict(source_id="car\ud800", next_start_stamp=m.TimeStamp(0)), {"source_id"}))
@example(case=(m.ReadyStatus, dict(source_id="car\x00_7", next_start_stamp=m.TimeStamp(0)), {"source_id"}))
def test_constructor_gives_a_valid_message_or_names_the_field(case):
    cls, kwargs, perturbed = case
    try:
        msg = cls(**kwargs)
    except m.MessageError as exc:
        named = [n for n in perturbed if f"{cls.__name__}.{n}" in str(exc)]
        assert named, f"{exc} names none of the hostile fields {sorted(perturbed)}"
    else:
        assert_valid(msg)


def _mutations(data: bytes):
    n = len(data)
    return st.one_of(
        st.integers(0, n).map(lambda k: data[:k]),  # truncated
        st.binary(min_size=1, max_size=64).map(lambda extra: data + extra),  # trailing garbage
        st.lists(st.tuples(st.integers(0, max(n - 1, 0)), st.integers(0, 255)), min_size=1, max_size=6).map(
            lambda flips: bytes(_flip(data, flips))),  # corrupted bytes
        st.binary(max_size=200),  # anything
        st.tuples(st.integers(0, n), st.binary(max_size=16)).map(lambda a: data[: a[0]] + a[1] + data[a[0]:]),
    )


def _flip(data, flips):
    b = bytearray(data)
    for i, v in flips:
        if b:
            b[i % len(b)] = v
    return b


@st.composite
def corrupted_samples(draw):
    cls = draw(st.sampled_from(TYPES))
    original = draw(valid(cls))
    return cls, draw(_mutations(original.serialize()))


_TRAJ = m.trajectory_command(3, np.array([1, 2, 3]) * 10**9, np.arange(12.0).reshape(3, 4), 10**9).serialize()
_READY = m.ReadyStatus("abc", m.TimeStamp(1)).serialize()


@settings(max_examples=800, deadline=None)
@given(case=corrupted_samples())
# b"" decoded as an all-zero sample (cyclonedds allocates a zeroed buffer of its own for empty data)
@example(case=(m.VehicleCommandDirect, b""))
# truncated: struct.error
@example(case=(m.VehicleCommandTrajectory, _TRAJ[:-10]))
@example(case=(m.TimeStamp, b"\x00"))
# not UTF-8: UnicodeDecodeError
@example(case=(m.ReadyStatus, _READY[:8] + b"\xff" + _READY[9:]))
# a sequence length far beyond the data
@example(case=(m.VehicleCommandTrajectory, _TRAJ[:28] + (2**32 - 1).to_bytes(4, "little") + _TRAJ[32:]))
def test_deserialize_of_corrupted_bytes_gives_a_valid_message_or_names_the_field(case):
    cls, raw = case
    try:
        msg = cls.deserialize(raw)
    except m.MessageError as exc:
        text = str(exc)  # names the field it could not decode or that holds a bad value
        assert any(f in text for f in FIELD_NAMES) or f"{cls.__name__} encapsulation header" in text, text
    else:
        assert isinstance(msg, cls)
        assert_valid(msg)


@pytest.mark.parametrize("cls", TYPES, ids=lambda c: c.__name__)
def test_deserialize_of_non_bytes_and_empty_bytes_is_a_message_error(cls):
    for junk in (None, "abc", 12, [1, 2], b"", bytearray()):
        with pytest.raises(m.MessageError, match=cls.__name__):
            cls.deserialize(junk)


def test_valid_field_tables_cover_every_field():
    for cls in TYPES:
        assert list(VALID_FIELDS[cls]) == m.field_names(cls)
