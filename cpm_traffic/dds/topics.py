"""Topic names, QoS and Cyclone configuration of the CPM Lab (reference section 2).

Everything a DDS endpoint of this project needs to match the lab's RTI
Connext endpoints lives here: the lab's topic names with their types, the
QoS per topic (keep-last 1, best effort / reliable / reliable +
transient-local) with the data representation forced to XCDR1 (Cyclone
would otherwise offer XCDR2 for some types, which RTI's plain structs do not
match), and a generated Cyclone XML configuration (``CYCLONEDDS_URI``
style) for domain, multicast and discovery peers.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Iterable, Sequence
from xml.sax.saxutils import quoteattr

from cyclonedds.qos import Policy, Qos
from cyclonedds.util import duration

from cpm_traffic.vehicle import messages as m

LAB_DOMAIN = 21  #: the lab's vehicle domain
DEFAULT_DOMAIN = 0  #: the lab code's default
LOCAL_DOMAIN = 1  #: middleware <-> high-level controller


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


def config_xml(
    domain_id: int = DEFAULT_DOMAIN,
    *,
    multicast: bool = True,
    peers: Iterable[str] = (),
    interface: str | None = None,
    max_participants: int = 30,
    lease_s: float | None = None,
) -> str:
    """A Cyclone XML configuration (what ``CYCLONEDDS_URI`` may hold) for one domain.

    Without multicast, discovery goes to ``peers`` only; Cyclone then probes
    the unicast ports of participant indices 0..``max_participants`` on each
    peer, so every participant needs an index ("auto").
    """
    peers = list(peers)
    general = []
    if interface:
        general.append(f"<Interfaces><NetworkInterface address={quoteattr(interface)}/></Interfaces>")
    general.append(f"<AllowMulticast>{'true' if multicast else 'false'}</AllowMulticast>")
    disc = []
    if not multicast or peers:
        disc.append("<ParticipantIndex>auto</ParticipantIndex>")
        disc.append(f"<MaxAutoParticipantIndex>{int(max_participants)}</MaxAutoParticipantIndex>")
    if peers:
        disc.append("<Peers>" + "".join(f"<Peer address={quoteattr(p)}/>" for p in peers) + "</Peers>")
    if lease_s is not None:
        disc.append(f"<LeaseDuration>{lease_s}s</LeaseDuration>")
    return (
        f'<CycloneDDS><Domain id="{int(domain_id)}"><General>{"".join(general)}</General>'
        f"<Discovery>{''.join(disc)}</Discovery></Domain></CycloneDDS>"
    )


def lab_config(peers: Sequence[str], domain_id: int = LAB_DOMAIN, interface: str | None = None) -> str:
    """The lab's setting: multicast off, discovery through explicit peers."""
    if not peers:
        raise ValueError("the lab runs with multicast off: give at least one discovery peer")
    return config_xml(domain_id, multicast=False, peers=peers, interface=interface)


def loopback_config(domain_id: int, max_participants: int = 30) -> str:
    """Tests and benchmarks: everything on 127.0.0.1, no multicast, nothing on other interfaces."""
    return config_xml(domain_id, multicast=False, peers=["127.0.0.1"], interface="127.0.0.1",
                      max_participants=max_participants)


def environment(config: str) -> dict[str, str]:
    """A copy of ``os.environ`` with ``CYCLONEDDS_URI`` set (for child processes and Cyclone's CLI)."""
    env = dict(os.environ)
    env["CYCLONEDDS_URI"] = config
    return env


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
