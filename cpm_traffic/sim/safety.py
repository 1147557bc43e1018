"""The loop's safety monitor: collisions, trajectory-message checks and the cars' own events.

It watches what the loop does and counts what goes wrong, without steering
anything (the twin supervisor, :mod:`cpm_traffic.sim.twins`, acts on it):

* collisions: the cars' true boxes against each other and against SUMO's
  background vehicles *as they were at the cars' time* (SUMO runs the lead
  ahead, so their boxes are kept in :attr:`SafetyMonitor.bg_history`, one
  entry per SUMO step). A pair is counted once when it starts to overlap and
  again only after it was apart.
* message checks: point spacing and lead of every window sent, and the
  curvature and acceleration of the segments a new point can still reshape
  (each segment beyond a limit is reported once).
* the fleet's events (deactivations, rejected commands), counted and recorded.

Counts go into the run's :class:`~cpm_traffic.sim.statistics.RunStatistics`.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from cpm_traffic.sim.collisions import find_overlaps
from cpm_traffic.sim.statistics import RunStatistics
from cpm_traffic.trajectory.checks import (
    CPM_LAB_COVERAGE_NS, CPM_LAB_MAX_ACCELERATION, CPM_LAB_MAX_CURVATURE, segment_maxima,
)
from cpm_traffic.trajectory.shaping import JOINT_KNOTS
from cpm_traffic.traffic.provider import TrafficProvider
from cpm_traffic.vehicle.fleet_interface import FleetPoses

S_NS = 1_000_000_000
_NO_BACKGROUND = tuple(np.zeros(0) for _ in range(3))  #: a step's entry of bg_history without background vehicles
for _a in _NO_BACKGROUND:
    _a.setflags(write=False)
CURVATURE_LIMIT = 3.0  #: 1/m, the lab's trajectory controller deactivates at this curvature
ACCELERATION_LIMIT = 5.0  #: m/s^2, and at this acceleration


class SafetyMonitor:
    """Counts collisions, limit violations and the fleet's events of one run (see the module docstring)."""

    def __init__(self, world: TrafficProvider, vehicle_ids: np.ndarray, stats: RunStatistics, history: int,
                 hold_ns: int = 0):
        """``hold_ns``: how long a message is in use (the sender's period), for the cpm_lab coverage check."""
        self.hold_ns = int(hold_ns)
        self.world = world
        self.vehicle_ids = vehicle_ids
        self.stats = stats.counts
        #: background vehicles' centres and yaws, one entry per SUMO step over the lead (oldest first)
        self.bg_history: deque = deque(maxlen=history)
        self.last_pairs: set = set()  #: the overlapping pairs of the last check (rows; background after the cars)
        self._bg_of, self._bg = None, None  # bg_history's oldest entry and its present boxes, of the last check
        self._reported: set = set()  # (row, segment start) of the limit violations reported

    def record_background(self) -> None:
        """Background vehicles' centres (SUMO reports front bumpers) at SUMO's time."""
        b = self.world.background_state
        if not b.x.size:  # (none: the same empty entry every step, read-only)
            self.bg_history.append(_NO_BACKGROUND)
            return
        yaw = b.yaw
        half = self.world.controlled_type.length / 2
        self.bg_history.append((b.x - half * np.cos(yaw), b.y - half * np.sin(yaw), yaw.copy()))

    def check_collisions(self, poses: FleetPoses, rec, t: int) -> None:
        """Count and record the pairs of boxes that started to overlap since the last check."""
        n = poses.x.size
        x, y, yaw = poses.x, poses.y, poses.yaw
        present = None  # background vehicles SUMO has (their boxes follow the cars' in x, y, yaw)
        if self.bg_history and self.bg_history[0][0].size:
            entry = self.bg_history[0]
            if entry is not self._bg_of:  # (a SUMO step's entry serves the ticks until the next step)
                bx, by, byaw = entry
                mask = ~np.isnan(bx)
                self._bg_of = entry
                self._bg = (mask, (bx[mask], by[mask], byaw[mask]) if mask.any() else None)
            present, boxes = self._bg
            if boxes is not None:
                x = np.concatenate([x, boxes[0]])
                y = np.concatenate([y, boxes[1]])
                yaw = np.concatenate([yaw, boxes[2]])
        i, j = find_overlaps(x, y, yaw)
        if not i.size and not self.last_pairs:  # (no contact now nor at the last check: nothing to do)
            return
        pairs = set(zip(i.tolist(), j.tolist()))
        new = sorted(pairs - self.last_pairs)
        bg_ids = np.flatnonzero(present) if new and present is not None else None
        for a, b in new:
            if b < n:
                self.stats["collisions"] += 1
                kind, other = "collision", int(self.vehicle_ids[b])
                detail = f"cars {int(self.vehicle_ids[a])} and {other} overlap"
            elif a < n:
                self.stats["background_collisions"] += 1
                kind, other = "background_collision", -1
                detail = f"car {int(self.vehicle_ids[a])} overlaps background vehicle {self.world.background[bg_ids[b - n]]}"
            else:
                continue  # two background vehicles: SUMO's own business
            if rec is not None:
                rec.record_event(t, int(self.vehicle_ids[a]), kind, float(other), detail)
        self.last_pairs = pairs

    def check_message(self, t: int, t_w: np.ndarray, pts: np.ndarray, rec, live: np.ndarray) -> None:
        """The window ``t_w`` / ``pts`` (m, n, 4) about to be sent at ``t`` to the cars ``live``."""
        st = self.stats
        gaps = t_w[1:] - t_w[:-1]  # (np.diff's values)
        spacing = gaps / 1e6
        st["min_spacing_ms"] = min(st["min_spacing_ms"], float(spacing.min()))
        st["max_spacing_ms"] = max(st["max_spacing_ms"], float(spacing.max()))
        st["min_lead_ms"] = min(st["min_lead_ms"], (int(t_w[-1]) - t) / 1e6)
        # The segments a new point can still reshape: appending one may revise the knots sent the
        # last JOINT_KNOTS - 1 times (PlanBuffer). Older segments do not change (checking every
        # segment found the same counts). Each bad segment is reported once, for the cars the
        # message goes to (a held car's plan follows a twin that may be put back).
        cars = np.flatnonzero(live)
        n = cars.size
        if not n:
            return
        # What the cpm_lab firmware would refuse (trajectory.checks.check_cpm_lab): order, a point at or
        # before now, coverage to the next message + 360 ms (shared by every car of the window).
        refused = not ((gaps > 0).all() and int(t_w[0]) <= t
                       and int(t_w[-1]) >= t + self.hold_ns + CPM_LAB_COVERAGE_NS)
        t_w = t_w[-(JOINT_KNOTS + 1):]
        sent = pts[-(JOINT_KNOTS + 1):, cars]
        p0, p1 = sent[:-1].reshape(-1, 4), sent[1:].reshape(-1, 4)
        dt = np.repeat(gaps[-JOINT_KNOTS:] / S_NS, n)  # (the last segments' gaps: np.diff of the window's tail)
        k, a = segment_maxima(p0[:, :2], p0[:, 2:], p1[:, :2], p1[:, 2:], dt)
        # (np.nanmax's value, without its wrapper: the maxima ignoring NaN, NaN only where all are)
        st["max_curvature"] = max(st["max_curvature"], float(np.fmax.reduce(k)))
        st["max_acceleration"] = max(st["max_acceleration"], float(np.fmax.reduce(a)))
        # a car's message is refused when any of its segments is beyond (NaN included)
        beyond = (~((k < CPM_LAB_MAX_CURVATURE) & (a < CPM_LAB_MAX_ACCELERATION))).reshape(-1, n).any(axis=0)
        st["cpm_lab_refusals"] += n if refused else int(beyond.sum())
        bad = (k >= CURVATURE_LIMIT) | (a >= ACCELERATION_LIMIT)
        for row in np.flatnonzero(bad):
            j, c = divmod(int(row), n)
            i = int(cars[c])
            key = (i, int(t_w[j]))
            if key in self._reported:
                continue
            self._reported.add(key)
            st["limit_violations"] += 1
            if rec is not None:
                rec.record_event(int(t_w[j]), int(self.vehicle_ids[i]), "limit_violation",
                                 float(max(k[row] / CURVATURE_LIMIT, a[row] / ACCELERATION_LIMIT)),
                                 f"segment t={int(t_w[j])}ns: curvature {k[row]:.3f}/m (limit 3), "
                                 f"acceleration {a[row]:.3f} m/s^2 (limit 5)")

    def count_events(self, events, rec) -> None:
        """The fleet's events: deactivations and rejected commands, counted and recorded."""
        for ev in events:
            key = "deactivations" if ev.kind == "deactivation" else "rejected"
            self.stats[key] += 1
            if rec is not None:
                rec.record_event(ev.t_ns, ev.vehicle_id, ev.kind, ev.value, f"{ev.reason}: {ev.message}")
