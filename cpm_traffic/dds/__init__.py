"""Cyclone DDS transport to CPM Lab cars (real or simulated): topics, timing, a DDS car, the fleet link."""
