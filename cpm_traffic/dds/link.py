"""The fleet runner's vehicle link over DDS, to real CPM cars or DDS simulated ones.

:class:`DdsFleetLink` has the interface the runner uses on
:class:`~cpm_traffic.vehicle_sim.SimulatedFleet` (``send``,
``send_trajectory``, ``tick``, ``t_ns``, ``place``, ``dynamics``, ``mode``,
``drain_events``), so a scenario runs unchanged against cars it cannot see
inside: what it knows of them is the newest ``vehicleState`` per id. In
simulated time it is the coordinator (``tick`` triggers the cars' step and
waits for their answers); in real time ``tick`` sleeps to the next
``k * 20 ms + offset`` of the Unix clock.
"""

from __future__ import annotations

import logging
import math
import time
from types import SimpleNamespace
from typing import Sequence

import numpy as np
from cyclonedds._clayer import ddspy_take
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from .. import hermite
from .. import messages as m
from ..command_stack import CommandRejected, Mode, StackEvent
from ..dynamics import DT_NS
from . import fastcdr, topics
from .fastcdr import decode_states
from .timing import ANY, Coordinator, PeriodicTimer
from .vehicle import source_id

log = logging.getLogger(__name__)

#: Two publishers of one id within this window are reported (a car started twice, or two labs on a domain).
DUPLICATE_WINDOW_NS = 1_000_000_000
_MODE_OF = {
    m.VehicleCommandDirect: Mode.DIRECT,
    m.VehicleCommandSpeedCurvature: Mode.SPEED_CURVATURE,
    m.VehicleCommandPathTracking: Mode.PATH_TRACKING,
    m.VehicleCommandTrajectory: Mode.TRAJECTORY,
}


class DdsFleetLink:
    """Commands to vehicle ids over DDS; the cars' states back as arrays (one row per car)."""

    def __init__(
        self,
        vehicle_ids: Sequence[int],
        *,
        domain: int = topics.DEFAULT_DOMAIN,
        config: str | None = None,
        simulated_time: bool = False,
        t0_ns: int = 0,
        offset_ns: int = 5_000_000,
        name: str = "cpm_traffic",
        wait_s: float | None = 30.0,
    ):
        ids = [int(v) for v in vehicle_ids]
        if len(set(ids)) != len(ids) or not all(0 <= v <= 255 for v in ids):
            raise ValueError(f"vehicle ids must be distinct uint8 values: {ids}")
        self.vehicle_ids = np.array(ids, dtype=np.int64)
        self.row_of = {v: i for i, v in enumerate(ids)}
        n = self.n = len(ids)
        self.simulated_time = simulated_time
        self.period_ns = DT_NS
        self.timer = None if simulated_time else PeriodicTimer(DT_NS, offset_ns)
        self.t_ns = int(t0_ns) if simulated_time else self.timer.next_deadline() - self.period_ns
        # Newest state per car.
        self.x, self.y, self.yaw, self.speed = (np.full(n, np.nan) for _ in range(4))
        self.throttle, self.servo = np.zeros(n), np.zeros(n)
        self.state_t_ns = np.full(n, -1, dtype=np.int64)  #: create stamp of the newest state (-1: none yet)
        self.is_real = np.zeros(n, dtype=bool)
        self.dynamics = SimpleNamespace(x=self.x, y=self.y, yaw=self.yaw, v=self.speed)  # runner compatibility
        self.observations = 0
        self.states_received = 0
        self._sent: list[tuple[np.ndarray, np.ndarray] | None] = [None] * n
        self._last_kind = np.full(n, Mode.STOP, dtype=np.int64)
        self._last_sent_ns = np.full(n, -(2**62), dtype=np.int64)
        self._publishers: list[dict[int, int]] = [dict() for _ in range(n)]
        self._duplicate = np.zeros(n, dtype=bool)
        self.events: list[StackEvent] = []

        self.dp = dp = topics.participant(domain, config)
        self._writers = {}
        for cls, name_ in topics.COMMAND_TOPIC.items():
            q = topics.qos(name_)
            self._writers[cls] = DataWriter(dp, Topic(dp, name_, cls, qos=q), qos=q)
        # One sample per car per read: keep-last 1 per instance (vehicle_id is the key).
        self._states = DataReader(dp, Topic(dp, "vehicleState", m.VehicleState, qos=topics.qos("vehicleState")),
                                  qos=topics.qos("vehicleState"))
        self._obs = DataReader(dp, Topic(dp, "vehicleObservation", m.VehicleObservation,
                                         qos=topics.qos("vehicleObservation")), qos=topics.qos("vehicleObservation"))
        self.coordinator = Coordinator(dp, name) if simulated_time else None
        if wait_s:
            self.wait_for_vehicles(wait_s)

    # --- start-up --------------------------------------------------------------------

    @property
    def state_age_ns(self) -> np.ndarray:
        """How old each car's newest state is at ``t_ns`` (int64 max: none yet)."""
        age = self.t_ns - self.state_t_ns
        return np.where(self.state_t_ns < 0, np.iinfo(np.int64).max, age)

    def wait_for_vehicles(self, timeout_s: float = 30.0) -> None:
        """Block until every car has announced itself (simulated time) and sent a state."""
        end = time.monotonic() + timeout_s
        if self.coordinator is not None:
            self.coordinator.wait_for([source_id(v) for v in self.vehicle_ids], timeout_s)
        while True:
            self._read_states()
            missing = self.vehicle_ids[self.state_t_ns < 0]
            if not missing.size:
                return
            if time.monotonic() > end:
                raise TimeoutError(f"no vehicleState from vehicle(s) {missing.tolist()} within {timeout_s} s")
            time.sleep(0.01)

    def place(self, vehicle_ids, x, y, yaw, tolerance: float = 0.5) -> None:
        """Cars over DDS are where they are: report any car farther than ``tolerance`` from the pose asked."""
        rows = np.array([self._row(v) for v in np.atleast_1d(vehicle_ids)])
        d = np.hypot(self.x[rows] - np.asarray(x, float), self.y[rows] - np.asarray(y, float))
        for r, dist in zip(rows.tolist(), np.atleast_1d(d).tolist()):
            if not dist <= tolerance:
                self._event(int(self.vehicle_ids[r]), "placement", "off_start_pose", dist, tolerance,
                            f"vehicle {int(self.vehicle_ids[r])} is {dist:.3f} m from its start pose")

    # --- commands out ----------------------------------------------------------------

    def _row(self, vehicle_id: int) -> int:
        row = self.row_of.get(int(vehicle_id))
        if row is None:
            raise CommandRejected(f"vehicle_id {vehicle_id} is not in this fleet ({self.n} cars)")
        return row

    def send(self, msg) -> None:
        """Publish any command message on its topic (raises CommandRejected for an id not in the fleet)."""
        writer = self._writers.get(type(msg))
        if writer is None:
            raise CommandRejected(f"not a vehicle command: {type(msg).__name__}")
        row = self._row(msg.vehicle_id)
        writer.write(msg)
        self._last_kind[row] = _MODE_OF[type(msg)]
        self._last_sent_ns[row] = self.t_ns
        if isinstance(msg, m.VehicleCommandTrajectory):
            self._sent[row] = m.trajectory_arrays(msg)

    def send_trajectory(self, vehicle_id: int, t_ns, pv, valid_after_ns: int | None = None) -> None:
        """Publish trajectory points (at most 100, the lab's bound) stamped ``t_ns`` now."""
        va = self.t_ns if valid_after_ns is None else int(valid_after_ns)
        msg = m.trajectory_command(vehicle_id, t_ns, pv, create_ns=self.t_ns, valid_after_ns=va)
        self.send(msg)

    # --- time ------------------------------------------------------------------------

    def tick(self) -> None:
        """Advance one 20 ms period and take the cars' newest states."""
        if self.coordinator is not None:
            t = self.t_ns
            self.coordinator.advance(t)
            self.t_ns = t + self.period_ns
            # The cars wrote their state (stamped t) before answering; give a lost best-effort sample a moment.
            end = time.monotonic() + 0.05
            while True:
                self._read_states()
                if (self.state_t_ns >= t).all() or time.monotonic() > end:
                    break
                time.sleep(0.0002)
        else:
            self.t_ns = self.timer.wait()
            self._read_states()

    def _read_states(self) -> None:
        got = ddspy_take(self._states._ref, ANY, 4 * self.n + 16)
        if isinstance(got, int):
            log.error("take on vehicleState failed (%d)", got)
            return
        got = [(data, info) for data, info in got if info.valid_data]
        recs, ok = decode_states([data for data, _ in got])
        for i, (data, info) in enumerate(got):
            if ok[i]:
                r = recs[i]
                vid, stamp = int(r["vehicle_id"]), int(r["create_ns"])
            else:  # not plain little-endian XCDR1, or failing the checks: the generic path says why
                try:
                    s = m.VehicleState.deserialize(data)
                except Exception as error:
                    self._event(-1, "malformed", "vehicle_state", math.nan, math.nan, f"malformed vehicleState: {error}")
                    continue
                r = fastcdr.record_of(s)
                vid, stamp = s.vehicle_id, s.header.create_stamp.nanoseconds
            row = self.row_of.get(vid)
            if row is None:
                continue
            self.states_received += 1
            self._check_publisher(row, info.publication_handle)
            if stamp < self.state_t_ns[row]:
                continue  # an older sample (another publisher, or reordering)
            self.state_t_ns[row] = stamp
            self.x[row], self.y[row], self.yaw[row] = r["x"], r["y"], r["yaw"]
            self.speed[row] = r["speed"]
            self.throttle[row], self.servo[row] = r["motor_throttle"], r["steering_servo"]
            self.is_real[row] = bool(r["is_real"])
        obs = ddspy_take(self._obs._ref, ANY, 4 * self.n + 16)
        if not isinstance(obs, int):
            self.observations += len(obs)

    def _check_publisher(self, row: int, handle: int) -> None:
        now = time.monotonic_ns()
        pubs = self._publishers[row]
        pubs[handle] = now
        for h in [h for h, seen in pubs.items() if now - seen > DUPLICATE_WINDOW_NS]:
            del pubs[h]
        dup = len(pubs) > 1
        if dup and not self._duplicate[row]:
            vid = int(self.vehicle_ids[row])
            self._event(vid, "duplicate_publisher", "vehicle_state", len(pubs), 1,
                        f"vehicle {vid}: {len(pubs)} publishers of vehicleState for this id")
        self._duplicate[row] = dup

    # --- what the runner reads -------------------------------------------------------

    @property
    def mode(self) -> np.ndarray:
        """Inferred per car: STOP when the car reports the braking signature, else the mode last commanded.

        A car over DDS does not publish its mode; braking (servo exactly 0,
        throttle <= 0) or no command within the 1 s timeout reads as STOP.
        """
        recent = self.t_ns - self._last_sent_ns < 1_000_000_000
        braking = (self.servo == 0.0) & (self.throttle <= 0.0)
        return np.where(recent & ~braking, self._last_kind, Mode.STOP).astype(np.int64)

    @property
    def stack(self) -> "DdsFleetLink":
        """The runner reads ``fleet.stack.tracking_error``; over DDS the link computes it (see below)."""
        return self

    @property
    def tracking_error(self) -> np.ndarray:
        """Distance of each car's newest state to the last trajectory sent to it, at the state's stamp."""
        err = np.full(self.n, np.nan)
        for row, sent in enumerate(self._sent):
            if sent is None or self.state_t_ns[row] < 0:
                continue
            valid, sample = hermite.evaluate(sent[0], sent[1], np.array([self.state_t_ns[row]]))
            if valid[0]:
                err[row] = math.hypot(self.x[row] - sample.position[0, 0], self.y[row] - sample.position[0, 1])
        return err

    def _event(self, vid, kind, reason, value, limit, text) -> None:
        log.warning(text)
        self.events.append(StackEvent(self.t_ns, int(vid), kind, reason, float(value), float(limit), text))

    def drain_events(self) -> list[StackEvent]:
        ev, self.events = self.events, []
        return ev

    def close(self) -> None:
        """Stop the cars' simulated time (uint64 max) and leave the domain."""
        if self.coordinator is not None:
            self.coordinator.stop()
            time.sleep(0.05)  # let the reliable stop trigger go out before the participant goes
        self.dp = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
