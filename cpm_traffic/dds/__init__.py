"""Cyclone DDS transport to CPM Lab cars (real or simulated): topics, timing, a DDS car, the fleet link.

Needs the ``dds`` extra (cyclonedds), except :mod:`~cpm_traffic.dds.config` and :mod:`~cpm_traffic.dds.cli`,
which build and check the options without it and name the extra when it is missing.
"""
