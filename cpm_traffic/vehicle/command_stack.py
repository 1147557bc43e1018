"""The per-vehicle command stack, for the whole fleet at once (reference section 3).

Every car keeps, per command type, one sample in force (the rule below:
highest ``create_stamp`` among the released ones); its age is now minus its
``valid_after_stamp`` and it is usable while that is below 1 s. Each 20 ms tick picks, per car, the first usable command in the
order Direct > SpeedCurvature > PathTracking > Trajectory (the order of
``vehicle_commands.md``) and runs its controller; with none usable the car
brakes actively to a stop.

The trajectory controller deactivates (the car brakes; the reason is kept
and logged) when:

- taking over, the reference at that moment is more than 0.5 m from the car
  or its heading more than 30 degrees off;
- a received trajectory *significantly* exceeds the limits, which this
  project fixes at 1.5 times the specification's limits: curvature above
  4.5/m or acceleration above 7.5 m/s^2 anywhere along the stored spline
  (the specification's 3/m and 5 m/s^2 are what a sender must respect;
  the margin lets rounding and sampling of a compliant sender through);
- the position fix is older than 3 s;
- tracking has failed: the car is more than 0.5 m from its reference.

A deactivation holds until a new trajectory is accepted; the take-over
check then applies again. A command that fails validation is not applied
and changes nothing else: the car drives on with what it had, and the
rejection is logged (once per car and reason per episode, with a repeat
count, see :meth:`CommandStack.event_repeats`) and raised to the sender.
Which sample of a type is in force: among the released samples
(``valid_after_stamp <= now``) that are not expired, the one with the
highest ``create_stamp`` (a tie: the later received); a released sample
created before the one in force is discarded with a "stale" event.
A car whose own state (pose, speed, battery voltage) is not finite stops
(steering 0, throttle 0) with a "state_not_finite" event: outputs are always
finite and in [-1, 1].

Two firmware models (``StackConfig.firmware``, the scenario key
``vehicle_firmware``); each rule cites ``cpm_lab_reference.md``:

- ``"spec"``: ``vehicle_commands.md``'s semantics: trajectory points are
  merged by timestamp (reference section 3, "Trajectory merge semantics").
- ``"cpm_lab"``: as the lab's firmware and MPC decide: only the newest
  trajectory message counts, its points must be strictly time-ordered
  (section 3, "The lab's current firmware only uses the newest message and
  needs its points time-ordered"); it drives only while that message holds
  a point at or before now and reaches now + 360 ms (section 5, "reference
  sampled from t_now + 110 ms to t_now + 360 ms"); the reference is refused
  above 20 m/s^2 or curvature 50/m (section 5, "plausibility limits of the
  firmware"); a throttle with |throttle| <= 0.05 brakes (section 3, "Throttle
  inside +-0.05 is the motor's brake deadband"); Direct values outside
  [-1, 1] are clamped (section 3, "All outputs are clamped to [-1, 1]").

Validation
happens on reception, also for a command valid only later; message objects
are checked again (their fields may have been assigned after construction),
and limits or samples that overflow count as beyond the limits (a path's
spline is sampled at reception, at most ``MAX_PATH_SAMPLES`` points).
"""

from __future__ import annotations

import heapq
import itertools
import logging
import math
import operator
from dataclasses import dataclass
from enum import IntEnum
from typing import Sequence

import numpy as np

from cpm_traffic.kernels.control import (  # noqa: F401 (the mode numbers: importable from here)
    NONE_NS, _DIRECT, _NOT_DEACTIVATED, _PATH_TRACKING, _SPEED_CURVATURE, _STOP, _TRAJECTORY, _control_kernel,
    _finish_kernel, _finite2_kernel, _finite_kernel, _usable_kernel,
)
from cpm_traffic.vehicle import FIRMWARES
from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.controllers import (
    Reference,
    Tracker,
    TrajectoryTracker,
    _gain_array,
    curvature_feedforward,
    nearest_on_path,
    speed_control,
    stanley,
    stop_throttle,
    WHEELBASE,
)
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, DT_NS, ModelParameters, model_array
from cpm_traffic.trajectory.hermite import hermite
from cpm_traffic.vehicle.positioning import wrap
from cpm_traffic.trajectory.checks import (CPM_LAB_COVERAGE_NS, CPM_LAB_MAX_ACCELERATION, CPM_LAB_MAX_CURVATURE,
                                           check_takeover, max_acceleration, max_curvature, segment_maxima)
from cpm_traffic.trajectory.store import PAD_NS, TrajectoryError, TrajectoryStore, validate_points

log = logging.getLogger(__name__)

MAX_PATH_SAMPLES = 4096  #: a longer path is sampled more coarsely than ``path_sample_spacing``
CRAWL_LOOKAHEAD_NS = 400_000_000  #: where a crawling reference goes, for the tracker's heading


class Mode(IntEnum):
    """The controller a car runs (the numbers the kernels of kernels/control.py use)."""

    STOP = _STOP
    DIRECT = _DIRECT
    SPEED_CURVATURE = _SPEED_CURVATURE
    PATH_TRACKING = _PATH_TRACKING
    TRAJECTORY = _TRAJECTORY


MODE_NAMES = tuple(mode.name.lower() for mode in Mode)


class Deactivation(IntEnum):
    NONE = _NOT_DEACTIVATED
    TAKEOVER_DISTANCE = 1
    TAKEOVER_HEADING = 2
    CURVATURE_LIMIT = 3
    ACCELERATION_LIMIT = 4
    POSITION_STALE = 5
    TRACKING_ERROR = 6




class CommandRejected(ValueError):
    """A command the stack refused; the message names vehicle, field and value."""


_KIND_OF = ((m.VehicleCommandDirect, "direct"), (m.VehicleCommandSpeedCurvature, "speed_curvature"),
            (m.VehicleCommandPathTracking, "path_tracking"), (m.VehicleCommandTrajectory, "trajectory"))


def _per_car(pv, k: int) -> np.ndarray:
    """``pv`` as an array whose rows are the cars' windows; windows of unequal shape (checked per car) as objects."""
    try:
        return np.asarray(pv)
    except ValueError as error:  # inhomogeneous
        if not isinstance(pv, (list, tuple)) or len(pv) != k:
            raise ValueError(f"pv: not one (m, 4) window per vehicle id ({error})") from None
        rows = np.empty(k, dtype=object)
        for i, row in enumerate(pv):
            rows[i] = row
        return rows


_SLOT = {"direct": 0, "speed_curvature": 1, "path_tracking": 2, "trajectory": 3}  #: rows of ``CommandStack.create``
_WHY = (("empty", "empty"), ("repeated", "repeated_time"), ("finite", "not_finite"), ("time-ordered", "not_time_ordered"),
        ("outside", "out_of_range"), ("not in [", "out_of_range"), ("beyond", "out_of_range"))


def _why(error: Exception) -> str:
    """The short reason of a rejection (an event's reason), from its error text."""
    text = str(error)
    return next((why for word, why in _WHY if word in text), "invalid")


def _create(value) -> int:
    """A create stamp as int (uint64 nanoseconds; ValueError naming it if not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= m.UINT64_MAX:
        raise ValueError(f"create_stamp = {value!r} is not uint64 nanoseconds")
    return min(int(value), INT64_MAX)


def _time_ordered(t_ns: np.ndarray) -> None:
    """cpm_lab: the firmware needs a message's points strictly time-ordered (reference section 3)."""
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise ValueError(f"t_ns[{i}] = {int(t_ns[i])} is not after t_ns[{i - 1}] = {int(t_ns[i - 1])}: points not "
                         "time-ordered (the cpm_lab firmware needs them so)")


def _clamped_direct(msg):
    """cpm_lab: a Direct command's finite values clamped to [-1, 1] as the firmware does (reference section 3)."""
    f, s = msg.motor_throttle, msg.steering_servo
    try:
        if all(isinstance(x, (int, float, np.floating, np.integer)) and not isinstance(x, bool)
               and math.isfinite(float(x)) for x in (f, s)):
            if not (-1.0 <= f <= 1.0 and -1.0 <= s <= 1.0):
                out = object.__new__(type(msg))
                out.__dict__.update(msg.__dict__)
                out.motor_throttle = min(1.0, max(-1.0, float(f)))
                out.steering_servo = min(1.0, max(-1.0, float(s)))
                return out
    except (OverflowError, TypeError):
        pass
    return msg


def _valid_after(value) -> int:
    """A valid_after stamp as int: integer nanoseconds in [0, int64 max) (ValueError naming it if not)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ValueError(f"valid_after = {value!r} is not integer nanoseconds")
    if not 0 <= value < PAD_NS:
        raise ValueError(f"valid_after = {value} ns is outside [0, 2**63 - 1)")
    return int(value)


@dataclass(frozen=True)
class StackConfig:
    timeout_ns: int = 1_000_000_000
    takeover_distance: float = 0.5
    takeover_yaw_deg: float = 30.0
    curvature_deactivate: float = 4.5  #: 1.5 x the 3/m limit
    acceleration_deactivate: float = 7.5  #: 1.5 x the 5 m/s^2 limit
    position_timeout_ns: int = 3_000_000_000
    tracking_error_deactivate: float = 0.5
    max_speed: float = 3.0  #: SpeedCurvature / PathTracking references are clamped to +-this
    max_curvature: float = 4.3  #: about the servo's reach
    path_sample_spacing: float = 0.01
    trajectory_capacity: int = 128
    firmware: str = "spec"  #: "spec" or "cpm_lab" (module docstring)
    max_pending: int = 2000  #: future samples held per car (the lab's reader buffers up to 2000)

    def __post_init__(self) -> None:
        if self.firmware not in FIRMWARES:
            raise ValueError(f"firmware = {self.firmware!r}: expected one of {', '.join(map(repr, FIRMWARES))}")


#: cpm_lab: the MPC samples its reference up to now + 360 ms, and its plausibility limits (reference
#: section 5): the values ``trajectory.checks`` checks a message against before it is sent
CPM_LAB_CURVATURE_LIMIT = CPM_LAB_MAX_CURVATURE
CPM_LAB_ACCELERATION_LIMIT = CPM_LAB_MAX_ACCELERATION
#: cpm_lab: the motor's brake deadband (reference section 3)
CPM_LAB_DEADBAND = 0.05
INT64_MAX = 2**63 - 1


def firmware_config(firmware: str, config: "StackConfig | None" = None) -> "StackConfig":
    """``config`` (default: the defaults) for a firmware model: ``cpm_lab`` uses the firmware's
    plausibility limits in place of the specification's 1.5 x margin."""
    from dataclasses import replace

    config = StackConfig() if config is None else config
    if firmware == "cpm_lab":
        return replace(config, firmware=firmware, curvature_deactivate=CPM_LAB_CURVATURE_LIMIT,
                       acceleration_deactivate=CPM_LAB_ACCELERATION_LIMIT)
    return replace(config, firmware=firmware)


@dataclass(frozen=True)
class StackEvent:
    """Something a user should read: a deactivation or a rejected command."""

    t_ns: int
    vehicle_id: int
    kind: str  #: "deactivation", "rejected", "stopped" (non-finite state, cpm_lab coverage) or "dropped"
    reason: str
    value: float
    limit: float
    message: str


class CommandStack:
    """Command reception, mode selection and control for a fleet (rows = cars)."""

    def __init__(
        self,
        vehicle_ids: Sequence[int],
        params: ModelParameters = DEFAULT_PARAMETERS,
        config: StackConfig = StackConfig(),
        tracker: Tracker | None = None,
    ):
        """``tracker``: the trajectory controller (default: the compiled delay-compensating
        :class:`TrajectoryTracker`); any other :class:`Tracker` is called for the rows in
        trajectory mode each tick. ``self.tracker`` may also be replaced later."""
        ids = [int(v) for v in vehicle_ids]
        if len(set(ids)) != len(ids):
            raise ValueError(f"vehicle ids repeat: {ids}")
        for v in ids:  # DDS ids are uint8; in-process fleets may be larger
            if not 0 <= v < 2**31:
                raise ValueError(f"vehicle id {v} is negative or too large")
        self.vehicle_ids = np.array(ids, dtype=np.int64)
        self.row_of = {v: i for i, v in enumerate(ids)}
        self._lut = np.full(max(ids, default=0) + 1, -1, dtype=np.int64)
        self._lut[ids] = np.arange(len(ids))
        n = self.n = len(ids)
        self.params, self.config = params, config
        self.tracker: Tracker = TrajectoryTracker(params) if tracker is None else tracker
        # Active sample per type: valid_after stamp (NONE_NS = none) and payload.
        self.direct_va = np.full(n, NONE_NS, dtype=np.int64)
        self.direct = np.zeros((n, 2))
        self.sc_va = np.full(n, NONE_NS, dtype=np.int64)
        self.sc = np.zeros((n, 2))
        self.path_va = np.full(n, NONE_NS, dtype=np.int64)
        self.path_speed = np.zeros(n)
        self.path_xy = np.full((n, 2, 2), np.nan)
        self.path_yaw = np.zeros((n, 2))
        self.path_len = np.zeros(n, dtype=np.int64)
        self.traj_va = np.full(n, NONE_NS, dtype=np.int64)
        # create_stamp of the sample in force per type (direct, speed-curvature, path, trajectory)
        self.create = np.full((4, n), -1, dtype=np.int64)
        self.cpm_lab = config.firmware == "cpm_lab"
        self.store = TrajectoryStore(n, capacity=config.trajectory_capacity)
        # Trajectory controller state.
        self.deactivated = np.zeros(n, dtype=np.int64)  # Deactivation per car
        self.engaged = np.zeros(n, dtype=bool)  # trajectory controller in control last tick
        self.integral = np.zeros(n)
        self.mode = np.zeros(n, dtype=np.int64)
        self.outputs = np.zeros((params.delay_steps, n, 2))  # own commands in flight, oldest first
        self.tracking_error = np.full(n, np.nan)
        self._gains_of, self._gains = None, None  # the tracker's gains, as the kernel takes them
        self._query_offsets = None  # (n, 3) times after now of step's three trajectory queries
        self.events: list[StackEvent] = []
        self._seen: dict[tuple, int] = {}  # (vehicle, kind, reason) -> repeats since its one event
        self._pending_of = np.zeros(n, dtype=np.int64)  # future samples held per car
        self._pending: list[tuple[int, int, str, int, object]] = []  # heap of future samples
        self._seq = itertools.count()
        self._t_last = 0

    # --- reception -------------------------------------------------------------------

    def _row(self, vehicle_id: int) -> int:
        try:
            if isinstance(vehicle_id, bool):
                raise TypeError
            row = self.row_of.get(operator.index(vehicle_id))
        except TypeError:
            raise CommandRejected(f"vehicle_id {vehicle_id!r} is not an integer") from None
        if row is None:
            raise CommandRejected(f"vehicle_id {vehicle_id} is not in this fleet ({len(self.row_of)} cars)")
        return row

    def _event(self, t_ns: int, row: int, kind: str, reason: str, value: float, limit: float, text: str) -> bool:
        """Record an event once per car, kind and reason per episode; later ones are counted
        (:meth:`event_repeats`). Returns whether it was recorded."""
        vid = int(self.vehicle_ids[row])
        key = (vid, kind, reason)
        if key in self._seen:
            self._seen[key] += 1
            return False
        self._seen[key] = 0
        log.warning(text)
        self.events.append(StackEvent(int(t_ns), vid, kind, reason, float(value), float(limit), text))
        return True

    def event_repeats(self) -> dict[tuple[int, str, str], int]:
        """(vehicle id, kind, reason) -> how often an event was raised again after its one record."""
        return {k: n for k, n in self._seen.items() if n}

    def new_episode(self) -> None:
        """Forget which events were recorded: each is recorded once more (the RL env's reset)."""
        self._seen.clear()

    def _reject(self, row: int, kind: str, t_now_ns: int, error: Exception, why: str = "invalid") -> CommandRejected:
        """Refuse a command: nothing changes but one event (per car, type and ``why``) and the error."""
        vid = int(self.vehicle_ids[row])
        text = f"vehicle {vid} t={t_now_ns}ns: rejected {kind} command ({why}): {error}"
        self._event(t_now_ns, row, "rejected", f"{kind}:{why}", math.nan, math.nan, text)
        return CommandRejected(text)

    def receive(self, msg, t_now_ns: int) -> None:
        """Take any command message (a ``messages`` object) addressed to a car of this fleet.

        The message's checks run again (its fields may have been assigned since it was built).
        """
        kind = next((k for cls, k in _KIND_OF if isinstance(msg, cls)), None)
        if kind is None:
            raise CommandRejected(f"not a vehicle command: {type(msg).__name__}")
        row = self._row(getattr(msg, "vehicle_id", None))
        try:
            if self.cpm_lab and kind == "direct":
                msg = _clamped_direct(msg)
            m.check(msg)
            if kind == "direct":
                payload = (msg.motor_throttle, msg.steering_servo)
            elif kind == "speed_curvature":
                payload = (msg.speed, msg.curvature)
            elif kind == "path_tracking":
                payload = (*m.path_arrays(msg), msg.speed)
            else:
                payload = m.trajectory_arrays(msg)
        except m.MessageError as error:
            raise self._reject(row, kind, t_now_ns, error, _why(error)) from None
        self._dispatch(row, kind, payload, msg.header.valid_after_stamp.nanoseconds, t_now_ns,
                       msg.header.create_stamp.nanoseconds)

    def receive_trajectory(self, vehicle_id: int, t_ns, pv, valid_after_ns: int, t_now_ns: int,
                           create_ns: int | None = None) -> None:
        """Array fast path of :meth:`receive` for trajectories (same checks, no message objects);
        ``create_ns``: the create stamp (default: now)."""
        self._dispatch(self._row(vehicle_id), "trajectory", (t_ns, pv), valid_after_ns, t_now_ns,
                       t_now_ns if create_ns is None else create_ns)

    def receive_speed_curvature(self, vehicle_id: int, speed: float, curvature: float, t_now_ns: int) -> None:
        """A SpeedCurvature command created and valid now, without a message object (so for any id of an
        in-process fleet, also beyond the message type's uint8)."""
        self._dispatch(self._row(vehicle_id), "speed_curvature", (speed, curvature), t_now_ns, t_now_ns, t_now_ns)

    def receive_trajectories(self, vehicle_ids, t_ns, pv, valid_after_ns: int, t_now_ns: int,
                             create_ns: int | None = None) -> list[CommandRejected]:
        """Fleet fast path: the same-timed trajectory window for many cars (``pv`` (k, m, 4)).

        Same semantics and checks as :meth:`receive_trajectory` per car, but
        merged and limit-checked for all cars in a few array operations; only
        segments that changed are checked again. Returns the rejections (the
        other cars are served regardless).
        """
        rows, keep, errors = self._rows_of(vehicle_ids)
        try:
            valid_after_ns = _valid_after(valid_after_ns)
            pv = _per_car(pv, keep.size)
            if pv.ndim < 1 or pv.shape[0] != keep.size:
                raise ValueError(f"pv: expected shape ({keep.size}, m, 4) (one window per vehicle id), got {pv.shape}")
        except (ValueError, TypeError) as error:  # nothing to give any car
            return errors + [self._reject(int(row), "trajectory", t_now_ns, error) for row in rows]
        pv = pv[keep]
        create_ns = int(t_now_ns) if create_ns is None else int(create_ns)
        done = np.zeros(rows.size, dtype=bool)
        try:
            t = np.asarray(t_ns)
            # the fast path takes real numbers and int64 times only (the others get the precise error below)
            fast = (t.ndim == 1 and t.size > 0 and t.dtype.kind in "iu" and int(t.max()) < PAD_NS
                    and pv.dtype.kind in "fiu")
        except (ValueError, TypeError):
            fast = False
        if fast and valid_after_ns <= t_now_ns:
            # cars holding a sample created later go the slow way (which discards this one)
            newer = self._newer_in_force(3, rows, create_ns, t_now_ns)
            if not newer.any():
                done, changed = self.store.receive_window(rows, t_ns, pv, t_now_ns)
            else:
                fast_rows = np.flatnonzero(~newer)
                done_f, changed_f = self.store.receive_window(rows[fast_rows], t_ns, pv[fast_rows], t_now_ns)
                changed = np.zeros((rows.size, changed_f.shape[1]), dtype=bool)
                done[fast_rows], changed[fast_rows] = done_f, changed_f
        for i in np.flatnonzero(~done):
            try:
                self._dispatch(int(rows[i]), "trajectory", (t_ns, pv[i]), valid_after_ns, t_now_ns, create_ns)
            except CommandRejected as exc:
                errors.append(exc)
        if not done.any():
            return errors
        d = rows[done]
        self.traj_va[d] = valid_after_ns
        self.create[3, d] = min(create_ns, INT64_MAX)
        was_deactivated = d[self.deactivated[d] != Deactivation.NONE]
        changed = changed[done]
        r_i, s_i = np.nonzero(changed)
        if r_i.size:
            t = np.asarray(t_ns, dtype=np.int64)
            pd = pv[done]
            dt = (t[s_i + 1] - t[s_i]) / 1e9
            k, a = segment_maxima(pd[r_i, s_i, :2], pd[r_i, s_i, 2:], pd[r_i, s_i + 1, :2], pd[r_i, s_i + 1, 2:], dt)
            c = self.config
            # not (<= limit): a segment whose maxima overflowed to NaN is beyond the limits too
            for j in np.flatnonzero(~((k <= c.curvature_deactivate) & (a <= c.acceleration_deactivate))):
                row = int(d[r_i[j]])
                if self.deactivated[row] in (Deactivation.CURVATURE_LIMIT, Deactivation.ACCELERATION_LIMIT):
                    continue
                if not k[j] <= c.curvature_deactivate:
                    self._deactivate(row, t_now_ns, Deactivation.CURVATURE_LIMIT, k[j], c.curvature_deactivate,
                                     f"segment starting t={int(t[s_i[j]])}ns has curvature {k[j]:.4g}/m")
                else:
                    self._deactivate(row, t_now_ns, Deactivation.ACCELERATION_LIMIT, a[j], c.acceleration_deactivate,
                                     f"segment starting t={int(t[s_i[j]])}ns has acceleration {a[j]:.4g} m/s^2")
        # a deactivated car is only released after a check of its whole stored trajectory
        for row in was_deactivated:
            self._check_limits(int(row), t_now_ns)
        return errors

    def _rows_of(self, vehicle_ids):
        """(rows of the fleet's cars among ``vehicle_ids``, mask of those ids, rejections of the others)."""
        try:
            ids = np.asarray(vehicle_ids)
        except (ValueError, TypeError):
            ids = None
        if ids is not None and ids.ndim == 1 and ids.dtype.kind in "iu":
            bad = (ids >= self._lut.size) if ids.dtype.kind == "u" else (ids < 0) | (ids >= self._lut.size)
            safe = np.where(bad, 0, ids).astype(np.int64)
            rows = np.where(bad, -1, self._lut[safe])
            keep = rows >= 0
            errors = [CommandRejected(f"vehicle_id {int(v)} is not in this fleet ({self.n} cars)") for v in ids[~keep]]
            return rows[keep], keep, errors
        if (ids is not None and ids.ndim == 1 and ids.dtype.kind == "O") or isinstance(vehicle_ids, (list, tuple)):
            rows, keep, errors = [], [], []
            for v in vehicle_ids:
                try:
                    rows.append(self._row(v))
                    keep.append(True)
                except CommandRejected as exc:
                    errors.append(exc)
                    keep.append(False)
            return np.array(rows, dtype=np.int64), np.array(keep, dtype=bool), errors
        return (np.zeros(0, dtype=np.int64), np.zeros(np.size(ids) if ids is not None else 0, dtype=bool),
                [CommandRejected(f"vehicle_ids must be a sequence of integer ids, got {vehicle_ids!r}")])

    def _newer_in_force(self, slot: int, rows, create_ns: int, t_now_ns: int) -> np.ndarray:
        """Which of ``rows`` hold a released, unexpired sample of type ``slot`` created after ``create_ns``."""
        va = (self.direct_va, self.sc_va, self.path_va, self.traj_va)[slot][rows]
        live = (va != NONE_NS) & (int(t_now_ns) - va < self.config.timeout_ns)
        return live & (self.create[slot, rows] > min(int(create_ns), INT64_MAX))

    def _dispatch(self, row: int, kind: str, payload, valid_after_ns: int, t_now_ns: int, create_ns: int) -> None:
        try:
            valid_after_ns = _valid_after(valid_after_ns)
            create_ns = _create(create_ns)
            payload = self._validate(kind, payload)
            if kind == "trajectory" and (valid_after_ns > t_now_ns or self.cpm_lab):
                payload = validate_points(*payload)  # now, so that the sender hears of it
                if self.cpm_lab:
                    _time_ordered(payload[0])
        except (ValueError, TypeError) as error:
            raise self._reject(row, kind, t_now_ns, error, _why(error)) from None
        if valid_after_ns > t_now_ns:
            if self._pending_of[row] >= self.config.max_pending:
                vid = int(self.vehicle_ids[row])
                self._event(t_now_ns, row, "dropped", f"{kind}:pending_full", self.config.max_pending,
                            self.config.max_pending,
                            f"vehicle {vid} t={t_now_ns}ns: {kind} sample valid from {valid_after_ns}ns dropped: "
                            f"{self.config.max_pending} future samples held already")
                return
            self._pending_of[row] += 1
            heapq.heappush(self._pending, (int(valid_after_ns), next(self._seq), kind, row, (create_ns, payload)))
        else:
            self._apply(row, kind, payload, int(valid_after_ns), t_now_ns, create_ns)

    def _validate(self, kind: str, payload):
        if kind == "direct":
            f, s = (float(x) for x in payload)
            for name, x in (("motor_throttle", f), ("steering_servo", s)):
                if not math.isfinite(x) or not -1.0 <= x <= 1.0:
                    raise ValueError(f"{name} = {x!r} is not in [-1, 1]")
            return f, s
        if kind == "speed_curvature":
            v, k = (float(x) for x in payload)
            for name, x in (("speed", v), ("curvature", k)):
                if not math.isfinite(x):
                    raise ValueError(f"{name} = {x!r} is not finite")
            return v, k
        if kind == "path_tracking":
            s, pose, speed = payload
            s = np.asarray(s, dtype=float)
            pose = np.asarray(pose, dtype=float)
            if s.ndim != 1 or pose.shape != (s.size, 3):
                raise ValueError(f"path has shape {pose.shape}, expected ({s.size}, 3)")
            if s.size < 2:
                raise ValueError(f"path has {s.size} point(s); at least 2 are needed")
            bad = ~np.isfinite(pose).all(axis=1) | ~np.isfinite(s)
            if bad.any():
                i = int(np.argmax(bad))
                raise ValueError(f"path[{i}] is not finite: s={s[i]!r}, pose={pose[i].tolist()}")
            with np.errstate(over="ignore", invalid="ignore"):
                ds = np.diff(s)
            if (ds <= 0).any():
                i = int(np.argmax(ds <= 0)) + 1
                raise ValueError(f"path[{i}].s = {s[i]!r} does not increase (previous {s[i - 1]!r})")
            if not math.isfinite(float(s[-1]) - float(s[0])):
                raise ValueError(f"path s runs from {s[0]!r} to {s[-1]!r}: not a finite length")
            if not math.isfinite(float(speed)):
                raise ValueError(f"speed = {speed!r} is not finite")
            xy, yaw = self._sample_path(s, pose)
            if not (np.isfinite(xy).all() and np.isfinite(yaw).all()):
                raise ValueError("path: its spline overflows (coordinates or s too large)")
            return xy, yaw, float(speed)
        arrays = []
        for name, x in zip(("t_ns", "pv"), payload):
            try:
                arrays.append(np.asarray(x))
            except (ValueError, TypeError) as error:  # e.g. ragged lists: numpy's message names no field
                raise ValueError(f"{name}: not an array ({error})") from None
        return tuple(arrays)  # the store validates the values (it must leave the row unchanged on error)

    def _apply(self, row: int, kind: str, payload, valid_after_ns: int, t_now_ns: int, create_ns: int) -> None:
        c = self.config
        slot = _SLOT[kind]
        if self._newer_in_force(slot, np.array([row]), create_ns, t_now_ns)[0]:
            raise self._reject(row, kind, t_now_ns, ValueError(
                f"create_stamp {create_ns}ns is older than the sample in force ({int(self.create[slot, row])}ns)"),
                "stale")
        if kind == "direct":
            self.direct_va[row] = valid_after_ns
            self.direct[row] = payload
        elif kind == "speed_curvature":
            v, k = payload
            self.sc_va[row] = valid_after_ns
            self.sc[row] = (np.clip(v, -c.max_speed, c.max_speed), np.clip(k, -c.max_curvature, c.max_curvature))
        elif kind == "path_tracking":
            xy, yaw, speed = payload
            self._store_path(row, xy, yaw)
            self.path_va[row] = valid_after_ns
            self.path_speed[row] = np.clip(speed, -c.max_speed, c.max_speed)
        else:
            t_ns, pv = payload
            try:
                if self.cpm_lab:  # the newest message only: what it holds replaces what was stored
                    t_ns, pv = validate_points(t_ns, pv)
                    self.store.clear(row)
                got = self.store.receive(row, t_ns, pv, t_now_ns)
            except (TrajectoryError, ValueError, TypeError) as error:
                raise self._reject(row, kind, t_now_ns, error, _why(error)) from None
            self.traj_va[row] = valid_after_ns
            self.create[slot, row] = create_ns
            if got.dropped_capacity:
                vid = int(self.vehicle_ids[row])
                self._event(t_now_ns, row, "dropped", "trajectory:capacity", got.dropped_capacity, self.store.capacity,
                            f"vehicle {vid} t={t_now_ns}ns: {got.dropped_capacity} latest trajectory point(s) dropped: "
                            f"the store holds {self.store.capacity}")
            self._check_limits(row, t_now_ns)
            return
        self.create[slot, row] = create_ns

    def _sample_path(self, s, pose):
        """The path's Hermite spline (arc length as parameter) sampled densely for the tracker: (xy, yaw)."""
        spacing = self.config.path_sample_spacing
        total = s[-1] - s[0]
        q = np.linspace(s[0], s[-1], min(MAX_PATH_SAMPLES, max(2, int(math.ceil(total / spacing)) + 1)))
        seg = np.clip(np.searchsorted(s, q, side="right") - 1, 0, s.size - 2)
        ds = s[seg + 1] - s[seg]
        tau = (q - s[seg]) / ds
        tangent = np.stack([np.cos(pose[:, 2]), np.sin(pose[:, 2])], -1)
        with np.errstate(over="ignore", invalid="ignore"):
            h = hermite(pose[seg, :2], tangent[seg], pose[seg + 1, :2], tangent[seg + 1], ds, tau)
            return h.position, np.arctan2(h.velocity[:, 1], h.velocity[:, 0])

    def _store_path(self, row: int, xy, yaw) -> None:
        need = xy.shape[0]
        if need > self.path_xy.shape[1]:
            grow = np.full((self.n, need, 2), np.nan)
            grow[:, : self.path_xy.shape[1]] = self.path_xy
            self.path_xy = grow
            gy = np.zeros((self.n, need))
            gy[:, : self.path_yaw.shape[1]] = self.path_yaw
            self.path_yaw = gy
        self.path_xy[row] = np.nan
        self.path_xy[row, :need] = xy
        self.path_yaw[row, :need] = yaw
        self.path_len[row] = need

    def _check_limits(self, row: int, t_now_ns: int) -> None:
        c = self.config
        n = int(self.store.count[row])
        t_ns, pv = self.store.t_ns[row, :n], self.store.pv[row, :n]
        if n < 2:
            self.deactivated[row] = Deactivation.NONE
            return
        kmax, kseg = max_curvature(t_ns, pv)
        amax, aseg = max_acceleration(t_ns, pv)
        # not (<= limit): maxima that overflowed to NaN are beyond the limits too
        if not kmax <= c.curvature_deactivate:
            self._deactivate(row, t_now_ns, Deactivation.CURVATURE_LIMIT, kmax, c.curvature_deactivate,
                             f"segment starting t={int(t_ns[kseg])}ns has curvature {kmax:.4g}/m")
        elif not amax <= c.acceleration_deactivate:
            self._deactivate(row, t_now_ns, Deactivation.ACCELERATION_LIMIT, amax, c.acceleration_deactivate,
                             f"segment starting t={int(t_ns[aseg])}ns has acceleration {amax:.4g} m/s^2")
        elif self.deactivated[row] != Deactivation.NONE:
            # A new trajectory within the limits lifts an earlier deactivation; take-over is checked anew.
            self.deactivated[row] = Deactivation.NONE
            self.engaged[row] = False

    def _deactivate(self, row: int, t_ns: int, reason: Deactivation, value: float, limit: float, detail: str) -> None:
        self.deactivated[row] = reason
        self.engaged[row] = False
        vid = int(self.vehicle_ids[row])
        text = f"vehicle {vid} t={t_ns}ns: trajectory controller deactivated ({reason.name.lower()}): {detail}; value {value:.4g}, limit {limit:.4g}"
        self._event(t_ns, row, "deactivation", reason.name.lower(), value, limit, text)

    def _release_pending(self, t_now_ns: int) -> None:
        while self._pending and self._pending[0][0] <= t_now_ns:
            va, _, kind, row, (create_ns, payload) = heapq.heappop(self._pending)
            self._pending_of[row] -= 1
            try:
                self._apply(row, kind, payload, va, t_now_ns, create_ns)
            except CommandRejected:
                pass  # logged and recorded as an event; the tick goes on

    # --- the 50 Hz tick ------------------------------------------------------------

    def _begin_tick(self, t_now_ns: int) -> None:
        """What a tick does first (here and in the fleet's fused tick): note its time, apply the
        commands due by now. Done twice for one tick it does nothing more."""
        self._t_last = t_now_ns
        self._release_pending(t_now_ns)

    def _tracker_gains(self) -> np.ndarray:
        """The default tracker's gains as the control kernel takes them (converted again only when
        the tracker's gains object changes)."""
        gains = self.tracker.gains
        if gains is not self._gains_of:
            self._gains_of, self._gains = gains, _gain_array(gains)
        return self._gains

    def step(self, t_now_ns: int, x, y, yaw, v, fix_age_ns, voltage):
        """One tick for every car: returns (throttle, servo, mode) arrays."""
        c, n = self.config, self.n
        self._begin_tick(t_now_ns)
        # Trajectory: the reference now and when the new inputs start to act.
        delay_ns = self.params.delay_steps * DT_NS
        offsets = self._query_offsets
        if offsets is None or offsets.shape[0] != n or (n and offsets[0, 1] != delay_ns):
            offsets = self._query_offsets = np.tile(np.array([0, delay_ns, delay_ns + CRAWL_LOOKAHEAD_NS], dtype=np.int64), (n, 1))
        q = offsets + np.int64(t_now_ns)  # (n, 3): now, when new inputs act, and the crawl's look ahead
        valid, sample = self.store.segment_at(q)
        if self.cpm_lab:
            self._coverage(t_now_ns, valid)
        x, y, yaw, v = np.asarray(x, dtype=float), np.asarray(y, dtype=float), np.asarray(yaw, dtype=float), \
            np.asarray(v, dtype=float)
        fix_age_ns = np.asarray(fix_age_ns, dtype=np.int64)
        voltage = np.asarray(voltage, dtype=float)
        if voltage.ndim == 0:
            voltage = np.full(n, float(voltage))
        broken = None
        if not (x.ndim == y.ndim == yaw.ndim == v.ndim == voltage.ndim == 1 and _finite_kernel(x, y, yaw, v, voltage)):
            finite = np.isfinite(x) & np.isfinite(y) & np.isfinite(yaw) & np.isfinite(v) & np.isfinite(voltage)
            broken = None if finite.all() else np.flatnonzero(~finite)
        if broken is not None:  # the controllers see a harmless state; these cars stop below
            x, y, yaw, v, voltage = (np.where(finite, a, 0.0) for a in (x, y, yaw, v, voltage))
            voltage[broken] = 7.8
        # ok: usable direct, speed-curvature, path, trajectory; trajectory candidate (none of the others)
        ok = np.empty((5, n), dtype=bool)
        if _usable_kernel(int(t_now_ns), c.timeout_ns, self.direct_va, self.sc_va, self.path_va, self.traj_va, valid,
                          self.deactivated, self.engaged, fix_age_ns, c.position_timeout_ns, x, y, sample.position,
                          c.tracking_error_deactivate, ok):
            self._trajectory_faults(t_now_ns, ok[4], x, y, yaw, fix_age_ns, sample)

        tracker = self.tracker
        compiled = type(tracker) is TrajectoryTracker  # the default runs inside the kernel
        gains = self._tracker_gains() if compiled else _NO_GAINS
        mode = np.empty(n, dtype=np.int64)
        throttle, servo = np.empty(n), np.empty(n)
        if _control_kernel(ok, self.deactivated, self.mode, mode, self.integral, self.engaged, self.direct, x, y, yaw,
                           v, voltage, model_array(tracker.params if compiled else self.params),
                           gains, compiled,
                           self.outputs, valid, sample.position, sample.velocity, sample.acceleration, throttle, servo,
                           self.tracking_error):
            # speed-curvature, path-tracking (numpy) and trajectory cars of another tracker, then what
            # the kernel left for them
            if not compiled:
                r = np.flatnonzero(mode == _TRAJECTORY)
                if r.size:
                    throttle[r], servo[r] = self._track(r, x, y, yaw, v, voltage, valid, sample)
            r = np.flatnonzero(mode == _SPEED_CURVATURE)
            if r.size:
                throttle[r], self.integral[r] = speed_control(self.sc[r, 0], v[r], self.integral[r])
                servo[r] = curvature_feedforward(self.sc[r, 1])
            r = np.flatnonzero(mode == _PATH_TRACKING)
            if r.size:
                throttle[r], servo[r] = self._path_control(r, x[r], y[r], yaw[r], v[r])
            _finish_kernel(throttle, servo, self.outputs)
        if broken is not None:
            self._stop_broken(t_now_ns, broken, throttle, servo, mode)
        if self.cpm_lab:  # the motor's brake deadband (reference section 3)
            dead = np.abs(throttle) <= CPM_LAB_DEADBAND
            throttle[dead] = 0.0
            if self.outputs.shape[0]:
                self.outputs[-1, dead, 0] = 0.0
        if not _finite2_kernel(throttle, servo):  # a tracker's NaN: brake, centre
            bad = ~(np.isfinite(throttle) & np.isfinite(servo))
            throttle[bad], servo[bad] = 0.0, 0.0
            if self.outputs.shape[0]:
                self.outputs[-1, bad] = 0.0
        self.mode = mode
        return throttle, servo, mode

    def _stop_broken(self, t_now_ns: int, rows, throttle, servo, mode) -> None:
        """Cars whose own state is not finite: brake (throttle 0), steering centred, mode STOP, one event."""
        throttle[rows], servo[rows], mode[rows] = 0.0, 0.0, _STOP
        self.engaged[rows] = False
        self.integral[rows] = 0.0
        self.tracking_error[rows] = np.nan
        if self.outputs.shape[0]:
            self.outputs[-1, rows] = 0.0
        for row in rows:
            vid = int(self.vehicle_ids[row])
            self._event(t_now_ns, int(row), "stopped", "state_not_finite", math.nan, math.nan,
                        f"vehicle {vid} t={t_now_ns}ns: stopped: its state (pose, speed or voltage) is not finite")

    def _coverage(self, t_now_ns: int, valid) -> None:
        """cpm_lab: the trajectory drives only while its newest message holds a point at or before now and
        reaches now + 360 ms (reference section 5); else the car stops, with one event."""
        count = self.store.count
        has = count > 0
        last = self.store.t_ns[np.arange(self.n), np.maximum(count - 1, 0)]
        ok = has & (self.store.t_ns[:, 0] <= t_now_ns) & (last >= t_now_ns + CPM_LAB_COVERAGE_NS)
        short = has & ~ok & (self.traj_va != NONE_NS) & (t_now_ns - self.traj_va < self.config.timeout_ns) \
            & (self.traj_va <= t_now_ns)
        valid[~ok, 0] = False
        valid[~ok, 1] = False
        for row in np.flatnonzero(short):
            vid = int(self.vehicle_ids[row])
            first, end = int(self.store.t_ns[row, 0]), int(last[row])
            self._event(t_now_ns, int(row), "stopped", "trajectory_coverage", (end - t_now_ns) * 1e-9,
                        CPM_LAB_COVERAGE_NS * 1e-9,
                        f"vehicle {vid} t={t_now_ns}ns: stopped (cpm_lab): its trajectory runs from {first}ns to "
                        f"{end}ns, it needs a point at or before now and one at or after now + 360 ms")

    def _track(self, r, x, y, yaw, v, voltage, valid, sample):
        """Inputs of the trajectory cars ``r`` from a tracker other than the compiled default: its
        ``control`` on the reference at the delay (with the crawl's look-ahead where known)."""
        ahead = np.where(valid[r, 2, None], sample.position[r, 2], np.nan)
        ref = Reference(sample.position[r, 1], sample.velocity[r, 1], sample.acceleration[r, 1], ahead)
        throttle, servo, _ = self.tracker.control(x[r], y[r], yaw[r], v[r], self.outputs[:, r], voltage[r], ref)
        return throttle, servo

    def _trajectory_faults(self, t_now_ns, candidate, x, y, yaw, fix_age_ns, sample) -> None:
        """Deactivate cars about to run (or running) the trajectory controller on a bad basis."""
        c = self.config
        rows = np.flatnonzero(candidate & (self.deactivated == _NOT_DEACTIVATED))
        if not rows.size:
            return
        stale = rows[fix_age_ns[rows] > c.position_timeout_ns]
        for row in stale:
            self._deactivate(row, t_now_ns, Deactivation.POSITION_STALE, fix_age_ns[row] * 1e-9,
                             c.position_timeout_ns * 1e-9, "position fix too old (s)")
        rows = rows[fix_age_ns[rows] <= c.position_timeout_ns]
        dist = np.hypot(x[rows] - sample.position[rows, 0, 0], y[rows] - sample.position[rows, 0, 1])
        starting = ~self.engaged[rows]
        for i in np.flatnonzero(starting):
            row = rows[i]
            n = int(self.store.count[row])
            bad = check_takeover(self.store.t_ns[row, :n], self.store.pv[row, :n], float(x[row]), float(y[row]),
                                 float(yaw[row]), int(t_now_ns), c.takeover_distance, c.takeover_yaw_deg)
            for vio in bad:
                reason = Deactivation.TAKEOVER_DISTANCE if "dist" in vio.check else Deactivation.TAKEOVER_HEADING
                self._deactivate(row, t_now_ns, reason, vio.value, vio.limit, vio.message)
                break
        lost = rows[~starting][dist[~starting] > c.tracking_error_deactivate]
        for row in lost:
            d = float(np.hypot(x[row] - sample.position[row, 0, 0], y[row] - sample.position[row, 0, 1]))
            self._deactivate(row, t_now_ns, Deactivation.TRACKING_ERROR, d, c.tracking_error_deactivate,
                             "car too far from its reference")

    def _path_control(self, r, x, y, yaw, v):
        fx, fy = x + WHEELBASE * np.cos(yaw), y + WHEELBASE * np.sin(yaw)
        xy = self.path_xy[r]
        # finite but huge inputs (a hostile path near 1e308, an absurd state) overflow to inf in the
        # squared distances and the speed damping; the nearest sample and the clipped servo are
        # still defined, so numpy's overflow warning would only be noise on stderr
        with np.errstate(over="ignore"):
            return self._path_commands(r, x, y, yaw, v, fx, fy, xy)

    def _path_commands(self, r, x, y, yaw, v, fx, fy, xy):
        idx = nearest_on_path(fx, fy, xy, self.path_len[r])
        k = np.arange(r.size)
        pyaw = self.path_yaw[r, idx]
        ex, ey = xy[k, idx, 0] - fx, xy[k, idx, 1] - fy
        cross = -ex * np.sin(yaw) + ey * np.cos(yaw)  # positive: the path lies to the car's left
        heading_error = wrap(pyaw - yaw)
        at_end = idx >= self.path_len[r] - 1
        v_ref = np.where(at_end, 0.0, self.path_speed[r])
        throttle, self.integral[r] = speed_control(v_ref, v, self.integral[r])
        throttle = np.where(at_end, stop_throttle(v), throttle)
        servo = stanley(heading_error, cross, v)
        return throttle, servo

    def drain_events(self) -> list[StackEvent]:
        """Events since the last call (deactivations, rejections), oldest first."""
        ev, self.events = self.events, []
        return ev


_NO_GAINS = np.zeros(9)  #: the kernel's gains argument when the tracker is not the compiled one
