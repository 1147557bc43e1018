"""The CPM Lab's DDS domains and the Cyclone XML configuration (``CYCLONEDDS_URI`` style).

Plain text and numbers, no Cyclone import: the ``vehicle`` subcommand's options (domain,
``--loopback``, ``--peers``) are built and checked from these without the ``dds`` extra,
which is needed only once a participant is created (:mod:`cpm_traffic.dds.topics`).
"""

from __future__ import annotations

import os
from typing import Iterable, Sequence
from xml.sax.saxutils import quoteattr

LAB_DOMAIN = 21  #: the lab's vehicle domain
DEFAULT_DOMAIN = 0  #: the lab code's default
LOCAL_DOMAIN = 1  #: middleware <-> high-level controller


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
