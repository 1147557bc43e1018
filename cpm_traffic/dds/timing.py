"""The lab's timing (reference section 8): aligned periodic timers and simulated time.

Real time: a :class:`PeriodicTimer` fires at ``k * period + offset`` of the
shared (Unix) clock, so participants on synchronised clocks are
phase-aligned. Simulated time: every participant announces its next wake-up
in ``ReadyStatus.next_start_stamp``; a :class:`Coordinator` publishes the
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
from cyclonedds.sub import DataReader
from cyclonedds.topic import Topic
from cyclonedds.util import duration

from .. import messages as m
from .topics import qos

log = logging.getLogger(__name__)

STOP_NS = m.UINT64_MAX
ANY = SampleState.Any | ViewState.Any | InstanceState.Any


class Stopped(Exception):
    """The coordinator sent uint64 max (stop), or the run was closed."""


class PeriodicTimer:
    """Wake-ups at ``k * period_ns + offset_ns`` of ``clock`` (Unix ns)."""

    def __init__(self, period_ns: int, offset_ns: int = 0, clock=time.time_ns):
        self.period_ns, self.offset_ns, self.clock = int(period_ns), int(offset_ns) % int(period_ns), clock
        self.last_ns: int | None = None

    def next_deadline(self, now_ns: int | None = None) -> int:
        now = self.clock() if now_ns is None else now_ns
        k = (now - self.offset_ns) // self.period_ns + 1
        return k * self.period_ns + self.offset_ns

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
            for trig in self._trigger.take(16):
                t = trig.next_start.nanoseconds
                if t == STOP_NS:
                    raise Stopped(f"{self.source_id}: stop trigger")
                if self.next_ns is None or t >= self.next_ns:
                    return t
            if time.monotonic() > end:
                raise TimeoutError(f"{self.source_id}: no trigger for {timeout_s} s (waiting for t={self.next_ns})")
            if self._waitset.wait(duration(milliseconds=20)) == 0 and idle is not None:
                idle()


class Coordinator:
    """Control-center side of simulated time (and of the start/stop protocol)."""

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
        for r in self._ready.take(256):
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

    def stop(self) -> None:
        self.trigger(STOP_NS)
