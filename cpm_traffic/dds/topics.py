"""Topic names, QoS and participants of the CPM Lab (reference section 2).

Everything a DDS endpoint of this project needs to match the lab's RTI
Connext endpoints lives here: the lab's topic names with their types, the
QoS per topic (keep-last 1, best effort / reliable / reliable +
transient-local) with the data representation forced to XCDR1 (Cyclone
would otherwise offer XCDR2 for some types, which RTI's plain structs do not
match), and the participants. The domains and the generated Cyclone XML
configuration live in :mod:`cpm_traffic.dds.config` (no Cyclone import, so the
command line can offer them without the ``dds`` extra); they are re-exported here.
"""

from __future__ import annotations

from dataclasses import dataclass

from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration

from cpm_traffic.dds.config import (  # noqa: F401  (the lab's settings, read through this module too)
    DEFAULT_DOMAIN, LAB_DOMAIN, LOCAL_DOMAIN, config_xml, environment, lab_config, loopback_config,
)
from cpm_traffic.vehicle import messages as m


@dataclass(frozen=True)
class TopicSpec:
    name: str
    type: type
    reliable: bool = False
    transient_local: bool = False


_SPECS = (
    TopicSpec("vehicleCommandTrajectory", m.VehicleCommandTrajectory),
    TopicSpec("vehicleCommandPathTracking", m.VehicleCommandPathTracking),
    TopicSpec("vehicleCommandDirect", m.VehicleCommandDirect),
    TopicSpec("vehicleCommandSpeedCurvature", m.VehicleCommandSpeedCurvature),
    TopicSpec("vehicleState", m.VehicleState),
    TopicSpec("vehicleObservation", m.VehicleObservation),
    TopicSpec("vehicleStateList", m.VehicleStateList),
    TopicSpec("systemTrigger", m.SystemTrigger, reliable=True),
    TopicSpec("readyStatus", m.ReadyStatus, reliable=True, transient_local=True),
    TopicSpec("stopRequest", m.StopRequest),
)
#: topic name -> spec, in the reference's order
TOPICS: dict[str, TopicSpec] = {s.name: s for s in _SPECS}
#: command message type -> its topic name
COMMAND_TOPIC: dict[type, str] = {
    m.VehicleCommandTrajectory: "vehicleCommandTrajectory",
    m.VehicleCommandPathTracking: "vehicleCommandPathTracking",
    m.VehicleCommandDirect: "vehicleCommandDirect",
    m.VehicleCommandSpeedCurvature: "vehicleCommandSpeedCurvature",
}

#: XCDR1 only: RTI Connext's plain structs are XCDR1; offering XCDR2 too could pick XCDR2 between Cyclone peers.
XCDR1 = Policy.DataRepresentation(use_cdrv0_representation=True)


def qos(topic: str, *, depth: int | None = None, keep_all: bool = False) -> Qos:
    """The lab's QoS for ``topic``; ``depth``/``keep_all`` widen a *reader's* history only.

    History is not a requested/offered policy, so a reader may keep more than
    the lab's keep-last 1 (the coordinator must not lose one participant's
    ReadyStatus to another's on the keyless topic) and still match.
    """
    spec = TOPICS[topic]
    policies = [
        Policy.Reliability.Reliable(duration(seconds=1)) if spec.reliable else Policy.Reliability.BestEffort,
        Policy.Durability.TransientLocal if spec.transient_local else Policy.Durability.Volatile,
        Policy.History.KeepAll if keep_all else Policy.History.KeepLast(depth or 1),
        XCDR1,
    ]
    return Qos(*policies)


_domains: dict[int, tuple[object, str | None]] = {}


def participant(domain_id: int = DEFAULT_DOMAIN, config: str | None = None):
    """A participant on ``domain_id``; ``config`` (Cyclone XML) configures the domain for this process.

    Cyclone holds one configuration per domain and process, so the first
    call with a config creates the domain; later calls must agree with it.
    Without any config, ``CYCLONEDDS_URI`` (or Cyclone's defaults) applies.
    """
    from cyclonedds.domain import Domain, DomainParticipant

    if config is not None:
        known = _domains.get(domain_id)
        if known is None:
            _domains[domain_id] = (Domain(domain_id, config), config)
        elif known[1] != config:
            raise ValueError(f"domain {domain_id} is already configured differently in this process")
    return DomainParticipant(domain_id)
