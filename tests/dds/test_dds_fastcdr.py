"""The numpy VehicleState codec agrees byte for byte with Cyclone's serialiser, checks included."""

import math

from hypothesis import given, strategies as st

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds.fastcdr import decode_states, encode_states, record_of

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
unit = st.floats(-1.0, 1.0)
u64 = st.integers(0, m.UINT64_MAX)


@st.composite
def states(draw):
    return m.VehicleState(
        draw(st.integers(0, 255)), m.Header(m.TimeStamp(draw(u64)), m.TimeStamp(draw(u64))),
        m.Pose2D(draw(finite), draw(finite), draw(finite)), draw(u64),
        *[draw(finite) for _ in range(9)], draw(unit), draw(unit), draw(st.booleans()),
    )


@given(st.lists(states(), min_size=1, max_size=5))
def test_decode_and_encode_match_the_generic_serialiser(msgs):
    data = [s.serialize(use_version_2=False) for s in msgs]
    recs, ok = decode_states(data)
    assert ok.all()
    for r, s in zip(recs, msgs):
        assert r == record_of(s)
    for b, s in zip(encode_states(recs), msgs):
        assert m.VehicleState.deserialize(b) == s


def test_samples_failing_the_checks_are_left_to_the_generic_path():
    s = m.VehicleState(1, m.header(0), m.Pose2D(0, 0, 0), 0, *[0.0] * 9, 0.0, 0.0, False)
    bad_speed = m.VehicleState.deserialize(s.serialize())
    bad_speed.speed = math.nan
    bad_servo = m.VehicleState.deserialize(s.serialize())
    bad_servo.steering_servo = 1.5
    big_endian = b"\x00\x00" + s.serialize()[2:]
    _, ok = decode_states([s.serialize(), bad_speed.serialize(), bad_servo.serialize(), big_endian, b"\x00\x01"])
    assert ok.tolist() == [True, False, False, False, False]
    assert decode_states([])[1].size == 0
