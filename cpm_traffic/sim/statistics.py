"""A run's statistics: the counters the loop's parts add to, the live summary and the violations.

The safety monitor, the twin supervisor and the loop count into one
:class:`RunStatistics`; at the end it gives the ``live`` part of the summary
(what the loop saw, also written into ``metadata.json``) and the list of
violations that make a run fail (``RunResult.ok``).
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.vehicle.fleet_interface import FleetPoses

MIN_SPACING_MS = 100  #: the lab's trajectory points lie 100..400 ms apart
MAX_SPACING_MS = 400
MIN_LEAD_MS = 1000  #: every message reaches at least 1 s beyond the cars' time


class RunStatistics:
    """The run's counters (``counts``, a dict by name) and what is made of them."""

    def __init__(self):
        self.counts = dict(collisions=0, background_collisions=0, sumo_collisions=0, limit_violations=0,
                           emergency_stops=0, resumed=0, resume_failed=0, sumo_events={},
                           deactivations=0, rejected=0, cpm_lab_refusals=0, agent_faults=0, max_curvature=0.0, max_acceleration=0.0,
                           min_lead_ms=float("inf"), min_spacing_ms=float("inf"), max_spacing_ms=0.0,
                           tracking_error_sum=0.0, tracking_error_n=0, tracking_error_max=0.0)
        #: the cars run the cpm_lab firmware model: a message it would refuse fails the run
        self.cpm_lab = False

    def add_tracking_error(self, err: np.ndarray) -> None:
        """This tick's tracking errors (NaN for cars not following a trajectory)."""
        if not err.size:
            return
        # (every tick: the reductions ndarray.sum and .max call, without their wrappers)
        total = float(np.add.reduce(err))
        if total != total:  # some NaN (errors are >= 0: no inf - inf): the sum of the others
            err = err[err == err]
            if not err.size:
                return
            total = float(np.add.reduce(err))
        st = self.counts
        st["tracking_error_sum"] += total
        st["tracking_error_n"] += err.size
        st["tracking_error_max"] = max(st["tracking_error_max"], float(np.maximum.reduce(err)))

    def add_sumo_event(self, kind: str) -> None:
        events = self.counts["sumo_events"]
        events[kind] = events.get(kind, 0) + 1

    def live_summary(self, poses: FleetPoses) -> dict:
        """The counters, with the tracking error mean and the distances driven (``poses`` now)."""
        st = dict(self.counts)
        n = st.pop("tracking_error_n")
        s = st.pop("tracking_error_sum")
        st["tracking_error_mean"] = s / n if n else None
        odometer = poses.odometer
        st["distance_per_car_min"] = float(odometer.min()) if odometer.size else 0.0
        st["distance_per_car_mean"] = float(odometer.mean()) if odometer.size else 0.0
        st["cars"] = int(odometer.size)
        st["drives_cpm_lab"] = st["cpm_lab_refusals"] == 0  #: would the commands have driven real cars
        for k in ("min_lead_ms", "min_spacing_ms"):
            if st[k] == float("inf"):
                st[k] = None
        return st

    def violations(self) -> list[str]:
        """One line per kind of failure; empty for a run within every bound."""
        st = self.counts
        out = []
        if st["collisions"] or st["background_collisions"]:
            out.append(f"{st['collisions']} collisions between cars, {st['background_collisions']} with background vehicles")
        if st["limit_violations"]:
            out.append(f"{st['limit_violations']} trajectory segments beyond the curvature/acceleration limits")
        if self.cpm_lab and st["cpm_lab_refusals"]:
            out.append(f"{st['cpm_lab_refusals']} trajectory messages the cpm_lab firmware would refuse")
        if st["deactivations"]:
            out.append(f"{st['deactivations']} trajectory controller deactivations")
        if st["agent_faults"]:
            out.append(f"{st['agent_faults']} agent outputs refused (not finite, or not one point per car)")
        if st["min_spacing_ms"] != float("inf") and (st["min_spacing_ms"] < MIN_SPACING_MS
                                                     or st["max_spacing_ms"] > MAX_SPACING_MS):
            out.append(f"point spacing {st['min_spacing_ms']}..{st['max_spacing_ms']} ms outside 100..400 ms")
        if st["min_lead_ms"] != float("inf") and st["min_lead_ms"] < MIN_LEAD_MS:
            out.append(f"lead {st['min_lead_ms']} ms below 1000 ms")
        return out
