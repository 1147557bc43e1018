"""The fleet runner's vehicle link over DDS, to real CPM cars or DDS simulated ones.

:class:`DdsFleetLink` implements the fleet interface the loop uses
(:class:`~cpm_traffic.vehicle.fleet_interface.Fleet`, as
:class:`~cpm_traffic.vehicle.fleet.SimulatedFleet` does), so a
scenario runs unchanged against cars it cannot see inside: what it knows of
them is the newest ``vehicleState`` per id. In simulated time it is the
coordinator (``tick`` triggers the cars' step and waits for their answers);
in real time ``tick`` sleeps to the next ``k * 20 ms + offset`` of the Unix
clock.

Start and stop (reference section 8, the lab's control center): in real time
:meth:`DdsFleetLink.wait_for_vehicles` waits until every car is ready, i.e.
has announced itself with ``ReadyStatus`` (source id ``vehicle_<id>``; the
DDS simulated cars do, and publish nothing before the start) or already
publishes ``vehicleState`` (the lab's vehicle firmware runs without waiting
for a start), then sends ``SystemTrigger(next_start = now + 1 s)``, repeated
until every car has sent a state stamped at or after it (a trigger written
before the link's writer matched a car's reader would be lost otherwise).
:meth:`DdsFleetLink.close` sends uint64 max in both time modes (also when
the link closes early, e.g. on SIGINT, and at interpreter exit for a link
never closed): the DDS simulated cars brake to a stop and end, the lab's
firmware brakes and drops its commands.

Time: ``t_ns`` is the runner's clock. In simulated time that is the cars'
clock too; in real time the cars stamp Unix time and ``time_base_ns`` (see
:meth:`DdsFleetLink.start_at`) is added to everything sent and subtracted
from every stamp received.

What the runner reads, and what it means over DDS:

* ``x``, ``y``, ``yaw``, ``speed``, ``odometer``: the newest ``vehicleState``
  as published (the car's own estimate, stamped ``state_t_ns``).
* ``poses()``: those states *predicted to* ``t_ns`` (constant speed and yaw
  rate over the state's age, at most :data:`MAX_PREDICT_NS`). A car's state
  stamped t carries its estimate at t, and arrives when the link's clock is
  already t + 20 ms; the in-process fleet's ``poses()`` are the true poses at
  ``t_ns``. Without the prediction the recorded poses would lag by one tick
  (2 cm at 1 m/s, as much as the whole tracking budget).
* ``tracking_error``: computed here, the distance of each car's newest
  state to the last trajectory sent to it, evaluated at the state's stamp
  (not predicted); NaN for a car with no trajectory or no state.
* ``mode``: inferred (cars do not publish it); see :attr:`DdsFleetLink.mode`.
  A car that shows the braking signature while it is being sent trajectories
  has stopped on its own (deactivated, timed out, rejected a command): that
  is reported once as a ``deactivation`` event with reason ``inferred_stop``.
* ``deactivation_reasons``: None; the cars do not publish why they stopped.
"""

from __future__ import annotations

import atexit
import logging
import math
import time
from typing import Sequence

import numpy as np
from cyclonedds._clayer import ddspy_take
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from cpm_traffic.trajectory import hermite
from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.command_stack import CommandRejected, Mode, StackEvent
from cpm_traffic.vehicle.dynamics import DT_NS
from cpm_traffic.vehicle.fleet_interface import Fleet, FleetPoses
from cpm_traffic.dds import fastcdr, topics
from cpm_traffic.dds.fastcdr import decode_states
from cpm_traffic.dds.timing import ANY, START_LEAD_NS, Coordinator, PeriodicTimer
from cpm_traffic.dds.vehicle import source_id

log = logging.getLogger(__name__)

#: Real time: states stamped within this of the first command (after none for 1 s) may not show it yet.
COMMAND_LATENCY_NS = 200_000_000
#: Real time: a tick this late is reported once (``realtime_overrun``); the run is then not the lab's timing.
REALTIME_LAG_NS = 100_000_000
#: The longest a state is predicted forward (older states are shown where they were).
MAX_PREDICT_NS = 100_000_000
#: Two publishers of one id within this window are reported (a car started twice, or two labs on a domain).
DUPLICATE_WINDOW_NS = 1_000_000_000
#: Real time: the start trigger is repeated this often until every car has started.
START_REPEAT_S = 0.5
_MODE_OF = {
    m.VehicleCommandDirect: Mode.DIRECT,
    m.VehicleCommandSpeedCurvature: Mode.SPEED_CURVATURE,
    m.VehicleCommandPathTracking: Mode.PATH_TRACKING,
    m.VehicleCommandTrajectory: Mode.TRAJECTORY,
}


class DdsFleetLink(Fleet):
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
        start_lead_ns: int = START_LEAD_NS,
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
        self.time_base_ns = 0  #: cars' clock - runner's clock (real time only; see start_at)
        self._rebase_pending = False
        self.t_ns = int(t0_ns) if simulated_time else self.timer.next_deadline() - self.period_ns
        # Newest state per car.
        self.x, self.y, self.yaw, self.speed = (np.full(n, np.nan) for _ in range(4))
        self.yaw_rate, self.odometer = np.zeros(n), np.zeros(n)
        self.throttle, self.servo = np.zeros(n), np.zeros(n)
        self.state_t_ns = np.full(n, -1, dtype=np.int64)  #: create stamp of the newest state (-1: none yet)
        self.is_real = np.zeros(n, dtype=bool)
        self.observations = 0
        self.states_received = 0
        self.ticks = 0
        self.max_lag_ns = 0  #: real time: how far behind the wall clock a tick ran at worst
        self.stale = 0  #: (tick, car) pairs without a state of the tick just run (simulated time: a lost sample)
        self.launcher = None  #: the simulated cars' processes when this link started them (make_fleet_link)
        self._sent: list[tuple[np.ndarray, np.ndarray] | None] = [None] * n
        self._last_kind = np.full(n, Mode.STOP, dtype=np.int64)
        self._last_sent_ns = np.full(n, -(2**62), dtype=np.int64)
        self._streak_ns = np.zeros(n, dtype=np.int64)  #: when commands started again after >= 1 s without
        self.command_latency_ns = 0 if simulated_time else COMMAND_LATENCY_NS
        self._publishers: list[dict[int, int]] = [dict() for _ in range(n)]
        self._duplicate = np.zeros(n, dtype=bool)
        self._stopped_on_own = np.zeros(n, dtype=bool)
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
        # Simulated time: the clock. Real time: the start/stop protocol (the lab's control center's part).
        self.coordinator = Coordinator(dp, name)
        self.start_lead_ns = int(start_lead_ns)
        self.start_ns: int | None = None  #: real time: the start trigger's time (Unix ns), once sent
        self.ready_s: float | None = None  #: real time: monotonic time when every car was ready
        self._start_sent_s = 0.0
        atexit.register(self.close)  # a link never closed still stops the cars
        if wait_s:
            self.wait_for_vehicles(wait_s)

    # --- start-up --------------------------------------------------------------------

    @property
    def state_age_ns(self) -> np.ndarray:
        """How old each car's newest state is at ``t_ns`` (int64 max: none yet)."""
        age = self.t_ns - self.state_t_ns
        return np.where(self.state_t_ns < 0, np.iinfo(np.int64).max, age)

    def wait_for_vehicles(self, timeout_s: float = 30.0) -> None:
        """Block until every car is there: announced (simulated time) or started (real time), and sent a state.

        Real time, the start protocol: wait until every car is ready (its
        ``ReadyStatus``, or a ``vehicleState`` from a car that does not wait for
        a start), trigger the start at now + ``start_lead_ns``, and wait for a
        state at or after it from every car, repeating the trigger every
        :data:`START_REPEAT_S`. Raises ``TimeoutError`` after ``timeout_s``;
        calling it again goes on where it stopped (the trigger is sent once).
        """
        end = time.monotonic() + timeout_s
        if self.simulated_time:
            self.coordinator.wait_for([source_id(v) for v in self.vehicle_ids], timeout_s)
        elif self.start_ns is None:
            while True:
                self.coordinator.poll()
                self._read_states()
                announced = np.array([source_id(v) in self.coordinator.next_of for v in self.vehicle_ids.tolist()])
                waiting = self.vehicle_ids[~announced & (self.state_t_ns < 0)]
                if not waiting.size:
                    break
                if time.monotonic() > end:
                    raise TimeoutError(f"vehicle(s) {waiting.tolist()} neither announced themselves (ReadyStatus) "
                                       f"nor sent a vehicleState within {timeout_s} s")
                time.sleep(0.01)
            self.ready_s = time.monotonic()
            self.start_ns = self.coordinator.start(self.start_lead_ns)
            self._start_sent_s = time.monotonic()
            log.info("all %d cars ready (%d announced); start trigger for t=%d (in %.0f ms)", self.n,
                     int(announced.sum()), self.start_ns, self.start_lead_ns / 1e6)
        since = 0 if self.simulated_time else self.start_ns - self.time_base_ns
        while True:
            self._read_states()
            missing = self.vehicle_ids[self.state_t_ns < since]
            if not missing.size:
                break
            now = time.monotonic()
            if now > end:
                raise TimeoutError(f"no vehicleState from vehicle(s) {missing.tolist()} within {timeout_s} s"
                                   + ("" if self.simulated_time else " after the start trigger"))
            if not self.simulated_time and now - self._start_sent_s >= START_REPEAT_S:
                self.coordinator.trigger(self.start_ns)  # the same start; running cars ignore it
                self._start_sent_s = now
            time.sleep(0.01)
        if not self.simulated_time and not self.time_base_ns:
            self.t_ns = self.timer.next_deadline() - self.period_ns  # the clock ran on while we waited

    def start_at(self, t0_ns: int) -> None:
        """Real time: ``t_ns`` = ``t0_ns`` from now on (the runner's clock starts at SUMO's time, not Unix time).

        The Unix time ``t0_ns`` stands for is fixed again at the first command
        or tick after this call, so the runner's own start-up (SUMO's lead
        steps) does not make its first tick late.
        """
        if self.simulated_time:
            raise RuntimeError("start_at is for real time; in simulated time t0_ns is given to the constructor")
        self.t_ns = int(t0_ns)
        self._rebase()
        self._rebase_pending = True

    def _rebase(self) -> None:
        """Map ``t_ns`` onto the current period of the Unix clock (real time; see :meth:`start_at`)."""
        self._rebase_pending = False
        base = self.timer.next_deadline() - self.period_ns - self.t_ns
        delta, self.time_base_ns = base - self.time_base_ns, base
        # Stamps taken so far were converted with the old base.
        known = self.state_t_ns >= 0
        self.state_t_ns[known] = np.maximum(self.state_t_ns[known] - delta, 0)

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
        if self._rebase_pending:
            self._rebase()
        row = self._row(msg.vehicle_id)
        if self.time_base_ns:
            msg = self._to_car_clock(msg)
        writer.write(msg)
        self._mark_sent(row, _MODE_OF[type(msg)])
        if isinstance(msg, m.VehicleCommandTrajectory):
            t, pv = m.trajectory_arrays(msg)
            self._sent[row] = (t - self.time_base_ns, pv)

    def _mark_sent(self, row: int, kind: int) -> None:
        if self.t_ns - self._last_sent_ns[row] >= 1_000_000_000:
            # In real time a late tick sends after t_ns: a car's states show the command from the send on.
            sent = self.t_ns if self.simulated_time else max(self.t_ns, time.time_ns() - self.time_base_ns)
            self._streak_ns[row] = sent
        self._last_kind[row] = kind
        self._last_sent_ns[row] = self.t_ns

    def _to_car_clock(self, msg):
        """A copy of a command with every stamp moved from the runner's clock to the cars' (real time)."""
        import copy

        b = self.time_base_ns
        msg = copy.deepcopy(msg)
        h = msg.header
        h.create_stamp = m.TimeStamp(h.create_stamp.nanoseconds + b)
        h.valid_after_stamp = m.TimeStamp(h.valid_after_stamp.nanoseconds + b)
        if isinstance(msg, m.VehicleCommandTrajectory):
            for p in msg.trajectory_points:
                p.t = m.TimeStamp(p.t.nanoseconds + b)
        return msg

    def send_trajectory(self, vehicle_id: int, t_ns, pv, valid_after_ns: int | None = None) -> None:
        """Publish trajectory points (at most 100, the lab's bound) stamped ``t_ns`` now."""
        if self._rebase_pending:
            self._rebase()
        va = self.t_ns if valid_after_ns is None else int(valid_after_ns)
        b = self.time_base_ns
        msg = m.trajectory_command(vehicle_id, np.asarray(t_ns, dtype=np.int64) + b, pv, create_ns=self.t_ns + b,
                                   valid_after_ns=va + b)
        row = self._row(vehicle_id)
        self._writers[m.VehicleCommandTrajectory].write(msg)
        self._mark_sent(row, Mode.TRAJECTORY)
        self._sent[row] = (np.array(t_ns, dtype=np.int64), np.array(pv, dtype=float))

    def send_trajectories(self, vehicle_ids, t_ns, pv, valid_after_ns: int | None = None) -> list[CommandRejected]:
        """One same-timed window to many cars (``pv`` (k, m, 4)), one sample per car; returns the rejections.

        Only what the link can know is rejected here (an id not in the fleet, a
        sample that cannot be built, more than 100 points); the cars check the
        rest and report it only by braking (see :attr:`mode`).
        """
        errors = []
        pv = np.asarray(pv, dtype=float)
        if np.size(t_ns) > m.MAX_SEQUENCE_LENGTH:
            return [CommandRejected(f"{np.size(t_ns)} trajectory points; the lab's messages hold at most "
                                    f"{m.MAX_SEQUENCE_LENGTH}") for _ in np.atleast_1d(vehicle_ids)]
        for vid, p in zip(np.atleast_1d(vehicle_ids).tolist(), pv):
            try:
                self.send_trajectory(vid, t_ns, p, valid_after_ns)
            except (CommandRejected, m.MessageError, ValueError, OverflowError) as exc:
                errors.append(exc if isinstance(exc, CommandRejected) else
                              CommandRejected(f"vehicle_id {vid}: trajectory not sent: {exc}"))
        return errors

    # --- time ------------------------------------------------------------------------

    def tick(self) -> None:
        """Advance one 20 ms period and take the cars' newest states."""
        if self.simulated_time:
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
            self.stale += int((self.state_t_ns < t).sum())
        else:
            if self._rebase_pending:
                self._rebase()
            # One period per call, on the k * 20 ms + offset grid; late calls catch up instead of skipping
            # (the runner counts ticks: SUMO steps and trajectory sends are on the tick grid).
            deadline = self.t_ns + self.period_ns + self.time_base_ns
            while (left := deadline - time.time_ns()) > 0:
                time.sleep(min(left, 50_000_000) * 1e-9)
            lag = -left
            if lag > REALTIME_LAG_NS and self.max_lag_ns <= REALTIME_LAG_NS:
                self._event(-1, "realtime_overrun", "tick_late", lag / 1e6, REALTIME_LAG_NS / 1e6,
                            f"real time: tick at t={self.t_ns + self.period_ns} ns ran {lag / 1e6:.0f} ms late; the "
                            "trajectories' lead over the cars' clock shrinks by as much (machine too slow or loaded)")
            self.max_lag_ns = max(self.max_lag_ns, lag)
            self.t_ns += self.period_ns
            self._read_states()
        self.ticks += 1
        self._check_stopped()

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
            stamp -= self.time_base_ns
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
            self.yaw_rate[row], self.odometer[row] = r["imu_yaw_rate"], r["odometer_distance"]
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

    def poses(self) -> FleetPoses:
        """The cars at ``t_ns``: the newest states predicted over their age (see the module docstring)."""
        age = np.clip(self.t_ns - self.state_t_ns, 0, MAX_PREDICT_NS) * 1e-9
        age = np.where(self.state_t_ns < 0, 0.0, age)
        v, w = self.speed, self.yaw_rate
        yaw = self.yaw + w * age
        # Constant speed and turn rate; the chord of the arc, so a straight line is exact as well.
        mid = self.yaw + 0.5 * w * age
        chord = v * age * np.sinc(0.5 * w * age / np.pi)
        return FleetPoses(self.x + chord * np.cos(mid), self.y + chord * np.sin(mid),
                          np.arctan2(np.sin(yaw), np.cos(yaw)), v.copy(), self.odometer.copy())

    def _check_stopped(self) -> None:
        """Report once when a car brakes on its own while it is being sent trajectories."""
        recent = self.t_ns - self._last_sent_ns < 1_000_000_000
        on_own = recent & self._braking() & (self._last_kind == Mode.TRAJECTORY)
        for row in np.flatnonzero(on_own & ~self._stopped_on_own):
            vid = int(self.vehicle_ids[row])
            self._event(vid, "deactivation", "inferred_stop", math.nan, math.nan,
                        f"vehicle {vid} brakes (servo 0, throttle <= 0) although it is sent trajectories: "
                        "it deactivated, rejected a command or timed out (see the car's log)",
                        t_ns=int(self.state_t_ns[row]))  # the time of the state that showed it
        self._stopped_on_own = on_own

    @property
    def mode(self) -> np.ndarray:
        """Inferred per car: STOP when the car reports the braking signature, else the mode last commanded.

        A car over DDS does not publish its mode; braking (servo exactly 0,
        throttle <= 0) or no command within the 1 s timeout reads as STOP.
        In real time a state stamped less than ``command_latency_ns`` after
        commands (re)started cannot show them yet, so its braking does not count.
        """
        recent = self.t_ns - self._last_sent_ns < 1_000_000_000
        return np.where(recent & ~self._braking(), self._last_kind, Mode.STOP).astype(np.int64)

    def _braking(self) -> np.ndarray:
        """The newest state shows the braking signature and is late enough to show the commands sent."""
        settled = self.state_t_ns >= self._streak_ns + self.command_latency_ns
        return (self.servo == 0.0) & (self.throttle <= 0.0) & (self.state_t_ns >= 0) & settled

    @property
    def deactivation_reasons(self) -> None:
        """Unknown over DDS: a car stopping on its own shows only as braking (see :attr:`mode`)."""
        return None

    @property
    def tracking_error(self) -> np.ndarray:
        """Distance of each car's newest state to the last trajectory sent to it, at the state's stamp.

        NaN where there is no trajectory or no state, and where the car is not
        (inferred) in trajectory mode, as on the in-process stack.
        """
        err = np.full(self.n, np.nan)
        following = self.mode == Mode.TRAJECTORY
        for row, sent in enumerate(self._sent):
            if sent is None or self.state_t_ns[row] < 0 or not following[row]:
                continue
            valid, sample = hermite.evaluate(sent[0], sent[1], np.array([self.state_t_ns[row]]))
            if valid[0]:
                err[row] = math.hypot(self.x[row] - sample.position[0, 0], self.y[row] - sample.position[0, 1])
        return err

    def _event(self, vid, kind, reason, value, limit, text, t_ns: int | None = None) -> None:
        log.warning(text)
        t = self.t_ns if t_ns is None else int(t_ns)
        self.events.append(StackEvent(t, int(vid), kind, reason, float(value), float(limit), text))

    def drain_events(self) -> list[StackEvent]:
        ev, self.events = self.events, []
        return ev

    def close(self) -> None:
        """Send the stop trigger (uint64 max), leave the domain, stop the cars this link started."""
        atexit.unregister(self.close)
        if self.dp is not None:
            # Let the reliable stop trigger reach every car before the participant goes.
            self.coordinator.stop(wait_s=1.0)
            log.info("stop trigger sent")
        self.dp = None
        if self.launcher is not None:
            self.launcher.stop()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def make_fleet_link(scenario, vehicle_ids, poses, t0_ns: int, *, simulated_time: bool | None = None,
                    wait_s: float | None = None, log_dir=None) -> DdsFleetLink:
    """The runner's vehicle link for ``transport = "dds"``; ``poses`` = (x, y, yaw) arrays, one entry per car.

    ``dds_spawn = true``: start one DDS simulated car per id at its pose
    (:mod:`.launch`), on loopback, in simulated time (``t0_ns`` is the first
    trigger), with the scenario's positioning noise; the link stops them on
    ``close()``. ``dds_spawn = false`` (real cars): print the start poses the
    cars must be placed at and wait (``wait_s``, default 600 s) until every car
    is ready, then start them (the start protocol, see
    :meth:`DdsFleetLink.wait_for_vehicles`) and wait for their states; real
    time; discovery through ``dds_peers`` with multicast off (the lab's
    setting), or ``CYCLONEDDS_URI`` / Cyclone's defaults without peers.
    ``simulated_time`` overrides the time mode (tests: spawned cars in real time).
    """
    import sys

    from cpm_traffic.dds.launch import VehicleProcesses

    sc = scenario
    ids = [int(v) for v in vehicle_ids]
    xs, ys, yaws = (np.asarray(a, dtype=float).reshape(-1) for a in poses)
    pose_list = list(zip(xs.tolist(), ys.tolist(), yaws.tolist()))
    spawn = bool(sc.dds_spawn)
    sim_time = spawn if simulated_time is None else bool(simulated_time)
    domain = int(sc.dds_domain)
    if spawn:
        config = topics.loopback_config(domain, max_participants=max(30, len(ids) + 4))
    elif sc.dds_peers:
        config = topics.lab_config(list(sc.dds_peers), domain)
    else:
        config = None
    launcher = None
    if spawn:
        launcher = VehicleProcesses(ids, pose_list, domain=domain, config=config, simulated_time=sim_time,
                                    positioning_noise=sc.positioning_noise, seed=sc.seed, log_dir=log_dir).start()
        wait = 60.0 + 0.5 * len(ids) if wait_s is None else wait_s
    else:
        print(f"cpm-traffic: place the cars at their start poses (domain {domain}); waiting for every car to be "
              "ready (ReadyStatus or vehicleState), then the start trigger", file=sys.stderr)
        for vid, (x, y, yaw) in zip(ids, pose_list):
            print(f"  vehicle {vid}: x={x:.3f} m  y={y:.3f} m  yaw={yaw:.3f} rad ({math.degrees(yaw):.1f} deg)",
                  file=sys.stderr)
        wait = 600.0 if wait_s is None else wait_s
    link = None
    try:
        link = DdsFleetLink(ids, domain=domain, config=config, simulated_time=sim_time, t0_ns=t0_ns, wait_s=None)
        link.launcher = launcher
        end = time.monotonic() + wait
        while True:  # in short waits, so a car process that died is reported at once
            try:
                link.wait_for_vehicles(min(1.0, max(0.01, end - time.monotonic())))
                break
            except TimeoutError:
                dead = launcher.poll() if launcher is not None else []
                if dead or time.monotonic() > end:
                    logs = launcher.logs() if launcher is not None else {}
                    tail = "".join(f"\n--- vehicle {v} ---\n" + logs[v][-2000:] for v in dead)
                    raise TimeoutError(f"DDS cars not ready within {wait:.0f} s"
                                       + (f"; car process(es) {dead} ended:{tail}" if dead else "")) from None
    except BaseException:
        if link is not None:
            link.launcher = None
            link.close()
        if launcher is not None:
            launcher.kill()
        raise
    if not sim_time:
        link.start_at(t0_ns)
    return link
