"""The message types without Cyclone DDS (the ``dds`` extra): the same checks, no wire format.

Outcomes of every case of :mod:`tests.support.message_cases` (each field of each type set to
NaN, infinities, values at and beyond its bounds, wrong types) are compared as text between
this process (Cyclone's ``IdlStruct``) and a fresh one where ``cyclonedds`` does not import
(the stand-in of :mod:`cpm_traffic.vehicle.idl`).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest
from hypothesis import given
from hypothesis import strategies as st

from tests.support import blocked, message_cases

NO_DDS = ("cyclonedds",)


def test_construction_checks_are_the_same_without_cyclonedds(tmp_path):
    res = blocked.run(tmp_path, NO_DDS, "-m", "tests.support.message_cases")
    assert res.returncode == 0, res.stderr
    without = json.loads(res.stdout)
    with_dds = message_cases.outcomes()
    assert sum(o.startswith("MessageError") for o in with_dds) > 800
    assert sum(o.startswith("ok") for o in with_dds) > 400
    assert without == with_dds


@pytest.fixture(scope="module")
def without_dds(tmp_path_factory):
    """A process without Cyclone answering cases (``message_cases --serve``)."""
    env = blocked.environment(tmp_path_factory.mktemp("blocked"), NO_DDS)
    with subprocess.Popen([sys.executable, "-m", "tests.support.message_cases", "--serve"], cwd=blocked.ROOT,
                          env=env, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True) as proc:

        def ask(case):
            proc.stdin.write(json.dumps(case) + "\n")
            proc.stdin.flush()
            return json.loads(proc.stdout.readline())

        yield ask
        proc.stdin.close()
        proc.wait(timeout=30)


NUMBERS = st.one_of(st.floats(), st.integers(min_value=-(2**70), max_value=2**70), st.booleans())


@given(where=st.sampled_from(message_cases.numeric_fields()), value=NUMBERS)
def test_number_fields_validate_the_same_without_cyclonedds(without_dds, where, value):
    case = (*where, value)
    assert without_dds(case) == message_cases.outcome(*case)


WIRE = r"""
from cpm_traffic.extras import MissingExtra
from cpm_traffic.vehicle import messages as m
state = m.VehicleStateList(5, 20, [], [], [1])
for call in (state.serialize, lambda: m.VehicleStateList.deserialize(b"\x00\x01\x00\x00" + bytes(24))):
    try:
        call()
    except MissingExtra as exc:
        print(type(exc).__name__, exc)
try:
    m.VehicleStateList.deserialize(b"")
except m.MessageError as exc:
    print(type(exc).__name__, exc)
"""


def test_serializing_without_cyclonedds_names_the_dds_extra(tmp_path):
    res = blocked.run(tmp_path, NO_DDS, "-c", WIRE)
    assert res.returncode == 0, res.stderr
    assert res.stdout.splitlines() == [
        "MissingExtra serialising a VehicleStateList needs cyclonedds (the 'dds' extra): pip install 'cpm_traffic[dds]'",
        "MissingExtra deserialising a VehicleStateList needs cyclonedds (the 'dds' extra): pip install 'cpm_traffic[dds]'",
        "MessageError VehicleStateList encapsulation header: an empty sample is not a VehicleStateList",
    ]
