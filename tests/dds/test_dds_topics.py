"""DDS topics, QoS and the generated Cyclone configuration (reference section 2)."""

import xml.etree.ElementTree as ET

import pytest
from cyclonedds.qos import Policy

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds import topics
from tests.support.dds import new_domain

EXPECTED = {  # the reference's section 2 table
    "vehicleCommandTrajectory": (m.VehicleCommandTrajectory, "best effort"),
    "vehicleCommandPathTracking": (m.VehicleCommandPathTracking, "best effort"),
    "vehicleCommandDirect": (m.VehicleCommandDirect, "best effort"),
    "vehicleCommandSpeedCurvature": (m.VehicleCommandSpeedCurvature, "best effort"),
    "vehicleState": (m.VehicleState, "best effort"),
    "vehicleObservation": (m.VehicleObservation, "best effort"),
    "vehicleStateList": (m.VehicleStateList, "best effort"),
    "systemTrigger": (m.SystemTrigger, "reliable"),
    "readyStatus": (m.ReadyStatus, "reliable, transient-local"),
    "stopRequest": (m.StopRequest, "best effort"),
}


def _kind(q):
    rel = q[Policy.Reliability]
    dur = q[Policy.Durability]
    text = "reliable" if isinstance(rel, Policy.Reliability.Reliable) else "best effort"
    return text + (", transient-local" if dur == Policy.Durability.TransientLocal else "")


@pytest.mark.parametrize("name", list(EXPECTED))
def test_topic_names_types_and_qos_follow_the_reference(name):
    cls, kind = EXPECTED[name]
    assert topics.TOPICS[name].type is cls
    q = topics.qos(name)
    assert _kind(q) == kind
    assert q[Policy.History] == Policy.History.KeepLast(1)
    # XCDR1 only, so RTI Connext's plain structs match.
    assert q[Policy.DataRepresentation] == Policy.DataRepresentation(use_cdrv0_representation=True)


def test_reader_history_can_widen_without_changing_the_matching_policies():
    q = topics.qos("readyStatus", keep_all=True)
    assert q[Policy.History] == Policy.History.KeepAll
    assert _kind(q) == "reliable, transient-local"


def _parse(xml):
    root = ET.fromstring(xml)
    return root.find("Domain")


def test_lab_config_is_multicast_off_with_explicit_peers():
    dom = _parse(topics.lab_config(["192.168.1.249", "192.168.1.10"]))
    assert dom.get("id") == "21"
    assert dom.find("General/AllowMulticast").text == "false"
    assert [p.get("address") for p in dom.findall("Discovery/Peers/Peer")] == ["192.168.1.249", "192.168.1.10"]
    assert dom.find("Discovery/ParticipantIndex").text == "auto"
    with pytest.raises(ValueError):
        topics.lab_config([])


def test_config_switches_multicast_and_domain():
    on = _parse(topics.config_xml(7))
    assert on.get("id") == "7" and on.find("General/AllowMulticast").text == "true"
    assert on.find("Discovery/Peers") is None
    lo = _parse(topics.loopback_config(42))
    assert lo.find("General/Interfaces/NetworkInterface").get("address") == "127.0.0.1"
    assert lo.find("General/AllowMulticast").text == "false"


def test_cyclone_accepts_the_generated_config_and_the_writers_offer_xcdr1():
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    d, cfg = new_domain()
    dp = topics.participant(d, cfg)
    for name, spec in topics.TOPICS.items():
        w = DataWriter(dp, Topic(dp, name, spec.type, qos=topics.qos(name)), qos=topics.qos(name))
        assert w.get_qos()[Policy.DataRepresentation] == topics.XCDR1, name
    with pytest.raises(ValueError):
        topics.participant(d, topics.config_xml(d))  # one configuration per domain and process
