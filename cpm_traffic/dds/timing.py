"""The lab's timing (reference section 8): aligned periodic timers, the start/stop protocol, simulated time.

Real time: a :class:`PeriodicTimer` fires at ``k * period + offset`` of the
shared (Unix) clock, so participants on synchronised clocks are
phase-aligned. Before it runs, every participant announces itself with
``ReadyStatus`` (its source id; ``next_start_stamp`` 0, as the lab's timer
sends it in real time, again every 2 s) and waits for a ``SystemTrigger``:
its ``next_start`` is the start time, and the first period runs at the first
``k * period + offset`` at or after it (:class:`RealTimeStart`). The control
center (:class:`Coordinator`) sends the start as "now + 1 s", as the lab's
control center does, and uint64 max to stop everyone.

Simulated time: every participant announces its next wake-up in
``ReadyStatus.next_start_stamp``; a :class:`Coordinator` publishes the
minimum as ``SystemTrigger.next_start`` and moves on only when every
participant due at that time has answered with a later wake-up; uint64 max
stops everyone. A :class:`SimulatedClock` is the participant side. Time then
advances as fast as the slowest participant computes, and a run's sequence
of steps does not depend on the machine's speed.
"""

from __future__ import annotations

import logging
import time

from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet
from cyclonedds.domain import DomainParticipant
from cyclonedds.pub import DataWriter
from cyclonedds.sub import DataReader, InvalidSample
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from cpm_traffic.vehicle import messages as m
from cpm_traffic.dds.topics import qos

log = logging.getLogger(__name__)

STOP_NS = m.UINT64_MAX
ANY = SampleState.Any | ViewState.Any | InstanceState.Any
#: Real time: the start trigger's time is this far ahead of its sending (the lab's control center: 1 s).
START_LEAD_NS = 1_000_000_000
#: Real time: a participant waiting for the start repeats its ReadyStatus this often (the lab's timer: 2 s).
ANNOUNCE_PERIOD_S = 2.0


class Stopped(Exception):
    """The coordinator sent uint64 max (stop), or the run was closed."""


def first_deadline(start_ns: int, period_ns: int, offset_ns: int = 0) -> int:
    """The first ``k * period_ns + offset_ns`` at or after ``start_ns`` (a start trigger's first period)."""
    period = int(period_ns)
    offset = int(offset_ns) % period
    k = -(-(int(start_ns) - offset) // period)  # ceiling division
    return k * period + offset


class PeriodicTimer:
    """Wake-ups at ``k * period_ns + offset_ns`` of ``clock`` (Unix ns), none before ``start_ns`` (if set)."""

    def __init__(self, period_ns: int, offset_ns: int = 0, clock=time.time_ns):
        self.period_ns, self.offset_ns, self.clock = int(period_ns), int(offset_ns) % int(period_ns), clock
        self.last_ns: int | None = None
        self.start_ns: int | None = None  #: a start trigger's time: the first wake-up is the first deadline from it

    def next_deadline(self, now_ns: int | None = None) -> int:
        now = self.clock() if now_ns is None else now_ns
        k = (now - self.offset_ns) // self.period_ns + 1
        deadline = k * self.period_ns + self.offset_ns
        if self.start_ns is not None:
            deadline = max(deadline, first_deadline(self.start_ns, self.period_ns, self.offset_ns))
        return deadline

    def wait(self) -> int:
        """Sleep to the next deadline after the previous one (skipping missed ones); returns it."""
        now = self.clock()
        deadline = self.next_deadline(now)
        if self.last_ns is not None and deadline - self.last_ns > self.period_ns:
            log.debug("timer overran: skipped %d period(s)", (deadline - self.last_ns) // self.period_ns - 1)
        while (left := deadline - self.clock()) > 0:
            time.sleep(min(left, 50_000_000) * 1e-9)
        self.last_ns = deadline
        return deadline


def _valid(samples):
    """The samples that carry data (a deleted writer of the keyless topics shows up as an invalid sample)."""
    return [s for s in samples if not isinstance(s, InvalidSample)]


def _waitset(participant, reader) -> WaitSet:
    """A waitset that wakes when ``reader`` holds unread data (blocking beats polling on 2 cores)."""
    ws = WaitSet(participant)
    ws.attach(ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any))
    return ws


class _Endpoints:
    def __init__(self, participant: DomainParticipant):
        self.dp = participant
        self.trigger_topic = Topic(participant, "systemTrigger", m.SystemTrigger, qos=qos("systemTrigger"))
        self.ready_topic = Topic(participant, "readyStatus", m.ReadyStatus, qos=qos("readyStatus"))


class SimulatedClock:
    """Participant side of simulated time: announce the next wake-up, wait for the trigger."""

    def __init__(self, participant: DomainParticipant, source_id: str):
        self.source_id = source_id
        e = _Endpoints(participant)
        self._ready = DataWriter(participant, e.ready_topic, qos=qos("readyStatus"))
        self._trigger = DataReader(participant, e.trigger_topic, qos=qos("systemTrigger"))
        self._waitset = _waitset(participant, self._trigger)
        self.next_ns: int | None = None

    def announce(self, next_ns: int) -> None:
        self.next_ns = int(next_ns)
        self._ready.write(m.ReadyStatus(self.source_id, m.TimeStamp(self.next_ns)))

    def wait(self, timeout_s: float = 30.0, idle=None) -> int:
        """Block until a trigger at or after our announced wake-up; returns its time.

        ``idle()`` is called after every 20 ms without a trigger (the car republishes
        its state then, so a late-joining coordinator sees it). Raises
        :class:`Stopped` on uint64 max and ``TimeoutError`` after ``timeout_s``.
        """
        end = time.monotonic() + timeout_s
        while True:
            for trig in _valid(self._trigger.take(16)):
                t = trig.next_start.nanoseconds
                if t == STOP_NS:
                    raise Stopped(f"{self.source_id}: stop trigger")
                if self.next_ns is None or t >= self.next_ns:
                    return t
            if time.monotonic() > end:
                raise TimeoutError(f"{self.source_id}: no trigger for {timeout_s} s (waiting for t={self.next_ns})")
            if self._waitset.wait(duration(milliseconds=20)) == 0 and idle is not None:
                idle()


class RealTimeStart:
    """Participant side of the real-time start/stop protocol (what the lab's timer does before and while it runs).

    ``wait_for_start()`` announces ``ReadyStatus(source_id, 0)`` (again every
    :data:`ANNOUNCE_PERIOD_S`), blocks until a ``SystemTrigger`` arrives and
    returns its ``next_start``; the first valid trigger counts, and uint64 max
    raises :class:`Stopped`. The ReadyStatus writer is then deleted (the lab's
    timer holds it only while waiting), so a control center joining later does
    not take a running participant for a waiting one. ``stop_requested()`` is
    checked once per period while running: start triggers repeated by the
    control center are ignored, uint64 max is a stop.
    """

    def __init__(self, participant: DomainParticipant, source_id: str):
        self.source_id = source_id
        e = _Endpoints(participant)
        self._dp = participant
        # The trigger reader exists before the first announcement, so a start sent in answer to it can reach it.
        self._trigger = DataReader(participant, e.trigger_topic, qos=qos("systemTrigger"))
        self._ready_topic = e.ready_topic
        self._ready: DataWriter | None = None
        self._waitset = _waitset(participant, self._trigger)
        self.start_ns: int | None = None
        self.announcements = 0

    def announce(self) -> None:
        if self._ready is None:
            self._ready = DataWriter(self._dp, self._ready_topic, qos=qos("readyStatus"))
        self._ready.write(m.ReadyStatus(self.source_id, m.TimeStamp(0)))
        self.announcements += 1

    def wait_for_start(self, timeout_s: float | None = None) -> int:
        """Announce and wait for the start trigger; returns its time (Unix ns). ``None``: wait for ever."""
        end = None if timeout_s is None else time.monotonic() + timeout_s
        next_announce = 0.0
        try:
            while True:
                now = time.monotonic()
                if now >= next_announce:
                    self.announce()
                    next_announce = now + ANNOUNCE_PERIOD_S
                for trig in _valid(self._trigger.take(16)):
                    t = trig.next_start.nanoseconds
                    if t == STOP_NS:
                        raise Stopped(f"{self.source_id}: stop trigger before the start")
                    self.start_ns = t
                    return t
                if end is not None and now > end:
                    raise TimeoutError(f"{self.source_id}: no start trigger within {timeout_s} s")
                # Short waits: SIGINT (KeyboardInterrupt) is handled between them.
                self._waitset.wait(duration(milliseconds=100))
        finally:
            if self._ready is not None:
                self._ready.__del__()  # dds_delete: its transient-local ReadyStatus goes with it
                self._ready = None

    def stop_requested(self) -> bool:
        """Whether a stop trigger (uint64 max) arrived since the last call (other triggers are dropped)."""
        return any(trig.next_start.nanoseconds == STOP_NS for trig in _valid(self._trigger.take(16)))


class Coordinator:
    """Control-center side of simulated time and of the real-time start/stop protocol."""

    def __init__(self, participant: DomainParticipant, source_id: str = "coordinator"):
        self.source_id = source_id
        e = _Endpoints(participant)
        self._trigger = DataWriter(participant, e.trigger_topic, qos=qos("systemTrigger"))
        # Keep-all reader: on the keyless topic one participant's answer must not overwrite another's.
        self._ready = DataReader(participant, e.ready_topic, qos=qos("readyStatus", keep_all=True))
        self._waitset = _waitset(participant, self._ready)
        self.next_of: dict[str, int] = {}  #: participant -> announced next wake-up
        self.t_ns: int | None = None

    def poll(self) -> None:
        for r in _valid(self._ready.take(256)):
            if r.source_id != self.source_id:
                self.next_of[r.source_id] = r.next_start_stamp.nanoseconds

    def wait_for(self, sources, timeout_s: float = 30.0) -> None:
        """Wait until every one of ``sources`` has announced itself."""
        sources = set(sources)
        end = time.monotonic() + timeout_s
        while True:
            self.poll()
            missing = sources - set(self.next_of)
            if not missing:
                return
            if time.monotonic() > end:
                raise TimeoutError(f"participants never announced themselves: {sorted(missing)}")
            self._waitset.wait(duration(milliseconds=20))

    def trigger(self, t_ns: int) -> None:
        self.t_ns = int(t_ns)
        self._trigger.write(m.SystemTrigger(m.TimeStamp(int(t_ns))))

    def advance(self, t_ns: int | None = None, timeout_s: float = 30.0) -> int:
        """Trigger ``t_ns`` (default: the earliest announced wake-up), wait for all due participants; returns it.

        A participant is due when its announced wake-up is at or before the
        trigger (a late joiner announcing an earlier time jumps to it).
        """
        self.poll()
        if t_ns is None:
            candidates = [t for t in self.next_of.values() if t != STOP_NS]
            if not candidates:
                raise Stopped("no participant has a next wake-up")
            t_ns = min(candidates)
        t = int(t_ns)
        due = {s for s, n in self.next_of.items() if n <= t}
        self.trigger(t)
        end = time.monotonic() + timeout_s
        while True:
            self.poll()
            waiting = [s for s in due if self.next_of[s] <= t]
            if not waiting:
                return t
            if time.monotonic() > end:
                raise TimeoutError(f"t={t}: no answer from {sorted(waiting)} within {timeout_s} s")
            self._waitset.wait(duration(milliseconds=20))

    def start(self, lead_ns: int = START_LEAD_NS) -> int:
        """Real time: trigger the start at now + ``lead_ns`` on the Unix clock (as the lab's control center); returns it."""
        t = time.time_ns() + int(lead_ns)
        self.trigger(t)
        return t

    def stop(self, wait_s: float = 0.0) -> bool:
        """Send uint64 max; with ``wait_s``, wait up to that long for every matched reader to acknowledge it."""
        self.trigger(STOP_NS)
        if wait_s <= 0:
            return False
        # The C call: cyclonedds-python 11.0.1's wait_for_acks raises AttributeError on a timeout.
        return self._trigger._wait_for_acks(self._trigger._ref, duration(seconds=wait_s)) == 0
