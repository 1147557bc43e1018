"""A simulated CPM car as its own DDS participant (``cpm-traffic vehicle --id N``).

A one-car :class:`~cpm_traffic.vehicle.fleet.SimulatedFleet` behind the lab's
topics: it takes the four command topics (only samples for its own id,
filtered on the wire bytes before deserialisation), validates them (a
malformed sample is rejected with a logged reason and clears that command
type, so the car falls back to braking), and publishes ``vehicleState`` every
20 ms and ``vehicleObservation`` for every simulated positioning fix, with
``is_real = false``, like the lab's own simulated vehicles.

Time is either real or simulated (see :mod:`.timing`). Real time: the car
announces itself (``ReadyStatus``, source id ``vehicle_<id>``), publishes and
drives nothing until a ``SystemTrigger`` gives the start time, then ticks at
``k * 20 ms + offset`` of the Unix clock from the first such instant at or
after it. On a stop trigger (uint64 max) it drops every command, brakes to a
stop (still publishing its state, commands received meanwhile are ignored)
and ends; a stop before the start ends it at once. Simulated time: it steps
on the coordinator's triggers and ends on uint64 max.
"""

from __future__ import annotations

import logging
from collections import deque

import numpy as np
from cyclonedds._clayer import ddspy_take
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic

from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.command_stack import NONE_NS, CommandRejected, StackEvent, _why, firmware_config
from cpm_traffic.vehicle.dynamics import DT_NS
from cpm_traffic.vehicle.positioning import NOISELESS, PositioningConfig
from cpm_traffic.vehicle.fleet import STATE_VALID_AFTER_NS, SimulatedFleet
from cpm_traffic.dds import topics
from cpm_traffic.dds.timing import ANY, PeriodicTimer, RealTimeStart, SimulatedClock, Stopped

log = logging.getLogger(__name__)

#: command topic -> (type, command-stack kind)
COMMANDS = {
    "vehicleCommandDirect": (m.VehicleCommandDirect, "direct"),
    "vehicleCommandSpeedCurvature": (m.VehicleCommandSpeedCurvature, "speed_curvature"),
    "vehicleCommandPathTracking": (m.VehicleCommandPathTracking, "path_tracking"),
    "vehicleCommandTrajectory": (m.VehicleCommandTrajectory, "trajectory"),
}
#: XCDR1 encapsulation header is 4 bytes; every command type starts with its uint8 vehicle_id.
ID_OFFSET = 4
#: samples taken per command topic and tick: one per car at most (keep-last 1 per vehicle_id, a uint8)
TAKE_MAX = 256
#: After a stop trigger: brake at least this many ticks (the 80 ms input delay, then one braking tick) ...
STOP_MIN_TICKS = 5
#: ... until the car is slower than this (m/s) ...
STOPPED_SPEED = 0.01
#: ... or for at most this many ticks (2 s); then the car process ends.
STOP_MAX_TICKS = 100


#: Events a DDS car keeps for inspection (the newest; all are logged).
EVENTS_KEPT = 256


def source_id(vehicle_id: int) -> str:
    """The ReadyStatus source id of a vehicle."""
    return f"vehicle_{int(vehicle_id)}"


def _drop_commands(stack) -> None:
    """Forget every command the stack holds (all four types, and those not yet valid): it brakes (STOP mode)."""
    for name in ("direct_va", "sc_va", "path_va", "traj_va"):
        getattr(stack, name)[:] = NONE_NS
    stack.store.clear_all()
    stack._pending.clear()
    stack._pending_of[:] = 0
    stack.create[:] = -1


class DdsVehicle:
    """One simulated car on DDS. ``step()`` is one 20 ms period; ``run()`` loops it."""

    def __init__(
        self,
        vehicle_id: int,
        *,
        domain: int = topics.DEFAULT_DOMAIN,
        config: str | None = None,
        pose: tuple[float, float, float] = (2.25, 2.0, 0.0),
        simulated_time: bool = False,
        t0_ns: int = 0,
        seed: int | None = None,
        offset_ns: int = 0,
        drop_commands: float = 0.0,
        positioning: PositioningConfig = PositioningConfig(),
        firmware: str = "spec",
        start_trigger: bool = True,
    ):
        """``firmware``: the command stack's model (``StackConfig.firmware``: "spec" or "cpm_lab").
        ``start_trigger``: real time, wait for the control center's start trigger (the start protocol);
        False: drive from power-up as the lab's firmware does (state published, commands taken at once)."""
        if not 0 <= int(vehicle_id) <= 255:
            raise ValueError(f"vehicle id {vehicle_id} is not a uint8")
        self.vehicle_id = vid = int(vehicle_id)
        self.simulated_time = simulated_time
        self.timer = None if simulated_time else PeriodicTimer(DT_NS, offset_ns)
        t0 = int(t0_ns) if simulated_time else self.timer.next_deadline()
        self.start_trigger = bool(start_trigger)
        self.fleet = SimulatedFleet([vid], seed=vid if seed is None else seed, t0_ns=t0, positioning=positioning,
                                    stack_config=firmware_config(firmware))
        #: the stack's latest events (each also logged once by the stack), drained every tick
        self.events: deque[StackEvent] = deque(maxlen=EVENTS_KEPT)
        self.events_seen = 0
        self.fleet.place([vid], *pose)
        self._estimate_ns = t0  #: time of the estimate the next state carries
        self._fix = None
        observe = self.fleet.positioning.observe

        def record_fix(*args):  # keep the fix of this tick for vehicleObservation
            self._fix = observe(*args)
            return self._fix

        self.fleet.positioning.observe = record_fix
        self.drop_commands = float(drop_commands)
        self._drop_rng = np.random.default_rng(1000 + vid)
        self.received = self.rejected = self.dropped = 0

        self.dp = dp = topics.participant(domain, config)
        # Other cars' commands are skipped on their serialised id byte after the take, before they are
        # deserialised. (Not with a topic filter: cyclonedds-python runs it as a ctypes callback in
        # Cyclone's receive thread, under the reader's lock, where it waits for the GIL, while this
        # thread's take holds the GIL and waits for that lock. Both cars of
        # tests/test_dds_start_stop.py froze so, in about one run in five; gdb showed the receive
        # thread in content_filter_accepts -> PyGILState_Ensure and the main thread in ddspy_take.)
        self.readers = {}
        for name, (cls, kind) in COMMANDS.items():
            topic = Topic(dp, name, cls, qos=topics.qos(name))
            self.readers[name] = (DataReader(dp, topic, qos=topics.qos(name)), cls, kind)
        self._state = DataWriter(dp, Topic(dp, "vehicleState", m.VehicleState, qos=topics.qos("vehicleState")),
                                 qos=topics.qos("vehicleState"))
        self._obs = DataWriter(dp, Topic(dp, "vehicleObservation", m.VehicleObservation,
                                         qos=topics.qos("vehicleObservation")), qos=topics.qos("vehicleObservation"))
        self.clock = SimulatedClock(dp, source_id(vid)) if simulated_time else None
        self.start = None if simulated_time else RealTimeStart(dp, source_id(vid))
        self.braking_ticks = 0  #: real time: ticks braked after the stop trigger

    @property
    def t_ns(self) -> int:
        return self.fleet.t_ns

    @property
    def events_dropped(self) -> int:
        """Events no longer in ``events`` (the oldest beyond ``EVENTS_KEPT``; each was logged)."""
        return self.events_seen - len(self.events)

    # --- commands in -----------------------------------------------------------------

    def poll_commands(self) -> None:
        """Hand every newly received command sample to the command stack, rejecting bad ones."""
        t = self.fleet.t_ns
        vid = self.vehicle_id
        for name, (reader, cls, kind) in self.readers.items():
            got = ddspy_take(reader._ref, ANY, TAKE_MAX)
            if isinstance(got, int):
                log.error("vehicle %d: take on %s failed (%d)", self.vehicle_id, name, got)
                continue
            for data, info in got:
                if not info.valid_data or len(data) <= ID_OFFSET or data[ID_OFFSET] != vid:
                    continue  # (another car's: vehicle_id is the key, keep-last 1 each, so it takes no place of ours)
                if self.drop_commands and self._drop_rng.random() < self.drop_commands:
                    self.dropped += 1
                    continue
                self.received += 1
                try:
                    msg = cls.deserialize(data)
                except Exception as error:  # MessageError, or bytes that are not a sample at all
                    self.rejected += 1
                    # refused like a stack rejection: nothing changes but the (once per reason) event
                    why = _why(error) if isinstance(error, m.MessageError) else "malformed"
                    self.fleet.stack._reject(0, kind, t, ValueError(f"bad {name} sample: {error}"), why)
                    continue
                try:
                    self.fleet.send(msg)
                except CommandRejected:
                    self.rejected += 1  # logged by the stack with its reason

    # --- states out ------------------------------------------------------------------

    def publish(self) -> None:
        """Write the car's state, stamped with the time of the estimate it carries.

        ``SimulatedFleet.vehicle_states()`` stamps the estimate made at the
        start of the last tick with the time after it (20 ms late, 2 cm along
        track at 1 m/s); the DDS car restamps it.
        """
        (state,) = self.fleet.vehicle_states()
        t = self._estimate_ns
        state.header = m.header(t, t + STATE_VALID_AFTER_NS)
        self._state.write(state)
        if self._fix is not None:
            valid, poses, stamp = self._fix
            if valid[0]:
                x, y, yaw = (float(v) for v in poses[0])
                self._obs.write(m.VehicleObservation(self.vehicle_id, m.header(stamp, stamp), m.Pose2D(x, y, yaw)))

    # --- the loop --------------------------------------------------------------------

    def step(self, commands: bool = True) -> None:
        """One period at ``t_ns``: commands, estimate + control + dynamics, then the state (stamped ``t_ns``)."""
        if commands:
            self.poll_commands()
        self._estimate_ns = self.fleet.t_ns
        self.fleet.tick()
        got = self.fleet.drain_events()
        self.events_seen += len(got)
        self.events.extend(got)
        self.publish()  # in simulated time before we answer the coordinator, so it has the state

    def brake_to_stop(self) -> int:
        """Real time, after the stop trigger: drop all commands, brake on the timer until standing; returns ticks."""
        _drop_commands(self.fleet.stack)
        n = 0
        while n < STOP_MAX_TICKS and (n < STOP_MIN_TICKS or abs(float(self.fleet.dynamics.v[0])) >= STOPPED_SPEED):
            self.fleet.t_ns = self.timer.wait()
            self.step(commands=False)  # commands arriving now are not taken
            n += 1
        self.braking_ticks = n
        return n

    def run(self, duration_s: float | None = None, max_ticks: int | None = None,
            start_timeout_s: float | None = None) -> int:
        """Loop until stopped (trigger uint64 max), ``duration_s`` or ``max_ticks``; returns ticks run.

        ``start_timeout_s``: how long to wait for the first trigger (default:
        60 s in simulated time; in real time for ever, as the lab's timer).
        """
        ticks = 0
        t_end = None if duration_s is None else self.fleet.t_ns + int(duration_s * 1e9)
        try:
            if self.simulated_time:
                self.clock.announce(self.fleet.t_ns)
                timeout = 60.0 if start_timeout_s is None else start_timeout_s
                while (max_ticks is None or ticks < max_ticks) and (t_end is None or self.fleet.t_ns < t_end):
                    t = self.clock.wait(timeout, idle=self.publish)
                    timeout = 30.0
                    if t > self.fleet.t_ns:  # the coordinator's clock is ahead (its t0, or we joined late): jump
                        if ticks == 0:  # where we were put is a fresh fix at the coordinator's start
                            self.fleet.estimate.last_fix_ns[:] = t
                        self.fleet.t_ns = t
                    self.step()
                    ticks += 1
                    self.clock.announce(self.fleet.t_ns)
            else:
                if self.start_trigger:
                    start = self.start.wait_for_start(start_timeout_s)
                    self.timer.start_ns = start
                    first = self.timer.next_deadline()
                    log.info("vehicle %d: start trigger for t=%d; first tick at %d (%+.0f ms from now)",
                             self.vehicle_id, start, first, (first - self.timer.clock()) / 1e6)
                else:  # from power-up, as the lab's firmware: no start trigger
                    first = self.timer.next_deadline()
                    log.info("vehicle %d: running from power-up; first tick at %d", self.vehicle_id, first)
                t_end = None if duration_s is None else first + int(duration_s * 1e9)
                while (max_ticks is None or ticks < max_ticks) and (t_end is None or self.fleet.t_ns < t_end):
                    t = self.timer.wait()
                    if ticks == 0:  # where we were put is a fresh fix at the start
                        self.fleet.estimate.last_fix_ns[:] = t
                    self.fleet.t_ns = t  # real time: the clock, not our tick count
                    self.step()
                    ticks += 1
                    if self.start.stop_requested():
                        n = self.brake_to_stop()
                        log.info("vehicle %d: stop trigger after %d ticks; braked %d ticks to %.4f m/s",
                                 self.vehicle_id, ticks, n, float(self.fleet.dynamics.v[0]))
                        break
        except Stopped as stop:
            if self.simulated_time:
                log.info("vehicle %d: stop trigger after %d ticks", self.vehicle_id, ticks)
            else:
                log.info("vehicle %d: %s", self.vehicle_id, stop)
        except KeyboardInterrupt:
            log.info("vehicle %d: interrupted after %d ticks", self.vehicle_id, ticks)
        return ticks

    def close(self) -> None:
        """Delete the participant (peers see the car leave at once rather than at lease expiry)."""
        if self.clock is not None:
            try:
                self.clock.announce(m.UINT64_MAX)
            except Exception:  # pragma: no cover - closing anyway
                pass
        self.dp = None
        self.readers.clear()


def run_vehicle(
    vehicle_id: int,
    *,
    domain: int = topics.DEFAULT_DOMAIN,
    config: str | None = None,
    x: float = 2.25,
    y: float = 2.0,
    yaw: float = 0.0,
    simulated_time: bool = False,
    duration_s: float | None = None,
    seed: int | None = None,
    offset_ns: int = 0,
    drop_commands: float = 0.0,
    positioning_noise: bool = True,
    firmware: str = "spec",
    start_trigger: bool = True,
) -> int:
    """Run one simulated car until stopped; the ``cpm-traffic vehicle`` entry point. Returns ticks run."""
    car = DdsVehicle(vehicle_id, domain=domain, config=config, pose=(x, y, yaw), simulated_time=simulated_time,
                     seed=seed, offset_ns=offset_ns, drop_commands=drop_commands,
                     positioning=PositioningConfig() if positioning_noise else NOISELESS, firmware=firmware,
                     start_trigger=start_trigger)
    log.info("vehicle %d on domain %d (%s time) at (%.3f, %.3f, %.3f)", vehicle_id, domain,
             "simulated" if simulated_time else "real", x, y, yaw)
    try:
        return car.run(duration_s=duration_s)
    finally:
        car.close()
