"""The CPM Lab's message types (reference section 1), one class per IDL struct.

The same classes serve the in-process simulation and Cyclone DDS: each is a
final (XCDR1) ``IdlStruct`` whose type name is the lab's bare IDL name, with
the ``vehicle_id`` key marked, fields in the lab's order. Construction
validates what the lab's firmware would choke on (non-finite numbers,
throttle/servo outside [-1, 1], ids outside 0..255, timestamps outside
uint64, trajectories longer than the RTI default bound) and raises
:class:`MessageError` naming the field and the value. ``deserialize`` of
bytes that are not a sample of the type (truncated, corrupted, not bytes at
all) raises :class:`MessageError` too, naming the field it could not read.

Without Cyclone DDS (the ``dds`` extra) the base is the stand-in of
:mod:`cpm_traffic.vehicle.idl`: construction and validation are the same,
and ``serialize``/``deserialize`` raise :class:`~cpm_traffic.extras.MissingExtra`.
"""

import math
from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from cpm_traffic.extras import MissingExtra
from cpm_traffic.vehicle.idl import IdlStruct
from cpm_traffic.vehicle.idl import annotations as annotate
from cpm_traffic.vehicle.idl import types

UINT64_MAX = 2**64 - 1
#: The lab's RTI build bounds unbounded sequences (believed 100 elements).
MAX_SEQUENCE_LENGTH = 100


class MessageError(ValueError):
    """A message field holds a value the lab cannot use."""


def _where(obj: Any, name: str) -> str:
    return f"{type(obj).__name__}.{name}"


def _check_float(obj: Any, name: str, lo: float = -math.inf, hi: float = math.inf) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, float, np.floating, np.integer)):
        raise MessageError(f"{_where(obj, name)} must be a number, got {value!r}")
    try:
        value = float(value)
    except OverflowError:  # an int beyond the float range
        raise MessageError(f"{_where(obj, name)} = {value!r} is beyond the float64 range") from None
    if not math.isfinite(value):
        raise MessageError(f"{_where(obj, name)} must be finite, got {value!r}")
    if not lo <= value <= hi:
        raise MessageError(f"{_where(obj, name)} = {value!r} is outside [{lo}, {hi}]")
    object.__setattr__(obj, name, value)


def _check_int(obj: Any, name: str, lo: int, hi: int) -> None:
    value = getattr(obj, name)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise MessageError(f"{_where(obj, name)} must be an integer, got {value!r}")
    value = int(value)
    if not lo <= value <= hi:
        raise MessageError(f"{_where(obj, name)} = {value} is outside [{lo}, {hi}]")
    object.__setattr__(obj, name, value)


def _check_type(obj: Any, name: str, cls: type) -> None:
    value = getattr(obj, name)
    if not isinstance(value, cls):
        raise MessageError(f"{_where(obj, name)} must be a {cls.__name__}, got {value!r}")


def _check_sequence(obj: Any, name: str, cls: type, max_len: int | None = MAX_SEQUENCE_LENGTH) -> None:
    value = getattr(obj, name)
    if not isinstance(value, (list, tuple)):
        raise MessageError(f"{_where(obj, name)} must be a list of {cls.__name__}, got {type(value).__name__}")
    if max_len is not None and len(value) > max_len:
        raise MessageError(f"{_where(obj, name)} has {len(value)} elements; the lab accepts at most {max_len}")
    for i, item in enumerate(value):
        if not isinstance(item, cls):
            raise MessageError(f"{_where(obj, name)}[{i}] must be a {cls.__name__}, got {item!r}")
    object.__setattr__(obj, name, list(value))


def _vehicle_id(obj: Any) -> None:
    _check_int(obj, "vehicle_id", 0, 255)


@dataclass
@annotate.final
class TimeStamp(IdlStruct, typename="TimeStamp"):
    nanoseconds: types.uint64

    def __post_init__(self) -> None:
        _check_int(self, "nanoseconds", 0, UINT64_MAX)


@dataclass
@annotate.final
class Header(IdlStruct, typename="Header"):
    create_stamp: TimeStamp
    valid_after_stamp: TimeStamp

    def __post_init__(self) -> None:
        _check_type(self, "create_stamp", TimeStamp)
        _check_type(self, "valid_after_stamp", TimeStamp)


@dataclass
@annotate.final
class Pose2D(IdlStruct, typename="Pose2D"):
    x: types.float64
    y: types.float64
    yaw: types.float64

    def __post_init__(self) -> None:
        for name in ("x", "y", "yaw"):
            _check_float(self, name)


@dataclass
@annotate.final
class TrajectoryPoint(IdlStruct, typename="TrajectoryPoint"):
    t: TimeStamp
    px: types.float64
    py: types.float64
    vx: types.float64
    vy: types.float64

    def __post_init__(self) -> None:
        _check_type(self, "t", TimeStamp)
        for name in ("px", "py", "vx", "vy"):
            _check_float(self, name)


@dataclass
@annotate.final
class VehicleCommandTrajectory(IdlStruct, typename="VehicleCommandTrajectory"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    trajectory_points: types.sequence[TrajectoryPoint]

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_sequence(self, "trajectory_points", TrajectoryPoint)


@dataclass
@annotate.final
class PathPoint(IdlStruct, typename="PathPoint"):
    pose: Pose2D
    s: types.float64

    def __post_init__(self) -> None:
        _check_type(self, "pose", Pose2D)
        _check_float(self, "s")


@dataclass
@annotate.final
class VehicleCommandPathTracking(IdlStruct, typename="VehicleCommandPathTracking"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    path: types.sequence[PathPoint]
    speed: types.float64

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_sequence(self, "path", PathPoint)
        _check_float(self, "speed")


@dataclass
@annotate.final
class VehicleCommandDirect(IdlStruct, typename="VehicleCommandDirect"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    motor_throttle: types.float64
    steering_servo: types.float64

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_float(self, "motor_throttle", -1.0, 1.0)
        _check_float(self, "steering_servo", -1.0, 1.0)


@dataclass
@annotate.final
class VehicleCommandSpeedCurvature(IdlStruct, typename="VehicleCommandSpeedCurvature"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    speed: types.float64
    curvature: types.float64

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_float(self, "speed")
        _check_float(self, "curvature")


@dataclass
@annotate.final
class VehicleState(IdlStruct, typename="VehicleState"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    pose: Pose2D
    IPS_update_age_nanoseconds: types.uint64
    odometer_distance: types.float64
    imu_acceleration_forward: types.float64
    imu_acceleration_left: types.float64
    imu_acceleration_up: types.float64
    imu_yaw: types.float64
    imu_yaw_rate: types.float64
    speed: types.float64
    battery_voltage: types.float64
    motor_current: types.float64
    motor_throttle: types.float64
    steering_servo: types.float64
    is_real: bool

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_type(self, "pose", Pose2D)
        _check_int(self, "IPS_update_age_nanoseconds", 0, UINT64_MAX)
        for name in (
            "odometer_distance", "imu_acceleration_forward", "imu_acceleration_left",
            "imu_acceleration_up", "imu_yaw", "imu_yaw_rate", "speed",
            "battery_voltage", "motor_current",
        ):
            _check_float(self, name)
        _check_float(self, "motor_throttle", -1.0, 1.0)
        _check_float(self, "steering_servo", -1.0, 1.0)
        _check_type(self, "is_real", bool)


@dataclass
@annotate.final
class VehicleObservation(IdlStruct, typename="VehicleObservation"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")
    header: Header
    pose: Pose2D

    def __post_init__(self) -> None:
        _vehicle_id(self)
        _check_type(self, "header", Header)
        _check_type(self, "pose", Pose2D)


@dataclass
@annotate.final
class VehicleStateList(IdlStruct, typename="VehicleStateList"):
    t_now: types.uint64
    period_ms: types.uint64
    state_list: types.sequence[VehicleState]
    vehicle_observation_list: types.sequence[VehicleObservation]
    active_vehicle_ids: types.sequence[types.int32]

    def __post_init__(self) -> None:
        _check_int(self, "t_now", 0, UINT64_MAX)
        _check_int(self, "period_ms", 0, UINT64_MAX)
        # Fleet-wide lists are not bounded by the per-vehicle trajectory bound.
        _check_sequence(self, "state_list", VehicleState, max_len=None)
        _check_sequence(self, "vehicle_observation_list", VehicleObservation, max_len=None)
        ids = self.active_vehicle_ids
        if not isinstance(ids, (list, tuple)):
            raise MessageError(f"VehicleStateList.active_vehicle_ids must be a list, got {ids!r}")
        for i, v in enumerate(ids):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or not -(2**31) <= v < 2**31:
                raise MessageError(f"VehicleStateList.active_vehicle_ids[{i}] = {v!r} is not an int32")
        self.active_vehicle_ids = [int(v) for v in ids]


@dataclass
@annotate.final
class SystemTrigger(IdlStruct, typename="SystemTrigger"):
    next_start: TimeStamp

    def __post_init__(self) -> None:
        _check_type(self, "next_start", TimeStamp)

    @property
    def is_stop(self) -> bool:
        """uint64 max in ``next_start`` tells every participant to stop."""
        return self.next_start.nanoseconds == UINT64_MAX


@dataclass
@annotate.final
class ReadyStatus(IdlStruct, typename="ReadyStatus"):
    source_id: str
    next_start_stamp: TimeStamp

    def __post_init__(self) -> None:
        _check_type(self, "source_id", str)
        try:  # CDR strings are UTF-8 and end at the first NUL
            self.source_id.encode("utf-8")
        except UnicodeEncodeError:  # lone surrogates
            raise MessageError(f"ReadyStatus.source_id = {self.source_id!r} is not UTF-8 text") from None
        if "\x00" in self.source_id:
            raise MessageError(f"ReadyStatus.source_id = {self.source_id!r} contains a NUL character")
        if len(self.source_id) > 255:
            raise MessageError(f"ReadyStatus.source_id has {len(self.source_id)} characters; the lab accepts at most 255")
        _check_type(self, "next_start_stamp", TimeStamp)


@dataclass
@annotate.final
class StopRequest(IdlStruct, typename="StopRequest"):
    vehicle_id: types.uint8
    annotate.key("vehicle_id")

    def __post_init__(self) -> None:
        _vehicle_id(self)


#: Every message type of the reference's section 1, in its order.
ALL_TYPES = (
    TimeStamp, Header, Pose2D, TrajectoryPoint, VehicleCommandTrajectory, PathPoint,
    VehicleCommandPathTracking, VehicleCommandDirect, VehicleCommandSpeedCurvature,
    VehicleState, VehicleObservation, VehicleStateList, SystemTrigger, ReadyStatus, StopRequest,
)
COMMAND_TYPES = (
    VehicleCommandDirect, VehicleCommandSpeedCurvature, VehicleCommandPathTracking, VehicleCommandTrajectory,
)


def _failed_field(tb) -> str:
    """``Type.field[i].field...`` where the decoder stopped, from the traceback of its failure.

    The decoder (cyclonedds' struct and sequence machines) keeps the member
    being read in ``member`` and the sequence index in ``i``; should that
    change, the error names the type only.
    """
    path = ""
    while tb is not None:
        frame, tb = tb.tb_frame, tb.tb_next
        code, local = frame.f_code, frame.f_locals
        if code.co_name == "deserialize" and type(local.get("self")).__name__ == "StructMachine" and "member" in local:
            path += ("" if path else f"{local['self'].type.__name__}") + f".{local['member']}"
        elif code.co_name == "<listcomp>" and isinstance(local.get("i"), int) and path:
            path += f"[{local['i']}]"
    return path


def _deserialize(cls, data, has_header: bool = True, use_version_2: bool | None = None):
    """``IdlStruct.deserialize`` that raises only :class:`MessageError` (naming the field) on bad bytes."""
    if not isinstance(data, (bytes, bytearray, memoryview)):
        raise MessageError(f"{cls.__name__}: a sample must be bytes, got {type(data).__name__}")
    if not data:  # cyclonedds would decode a zeroed buffer of its own
        raise MessageError(f"{cls.__name__} encapsulation header: an empty sample is not a {cls.__name__}")
    try:
        return cls.__idl__.deserialize(bytes(data), has_header=has_header, use_version_2=use_version_2)
    except (MessageError, MissingExtra):  # MissingExtra: no Cyclone DDS (the dds extra) to decode with
        raise
    except Exception as error:  # struct.error, UnicodeDecodeError, ...: not a sample of this type
        where = _failed_field(error.__traceback__) or (
            f"{cls.__name__} encapsulation header" if has_header and len(data) < 4 else cls.__name__)
        raise MessageError(f"{where}: cannot decode {len(data)} bytes as a {cls.__name__} sample "
                           f"({type(error).__name__}: {error})") from None


for _cls in ALL_TYPES:
    _cls.deserialize = classmethod(_deserialize)


def check(msg: Any) -> None:
    """Run the construction checks of ``msg`` and of every message inside it again.

    Message fields can be assigned after construction; a receiver that must not
    trust its input calls this. Raises :class:`MessageError` naming the field.
    """
    msg.__post_init__()
    for name in field_names(type(msg)):
        value = getattr(msg, name)
        for item in value if isinstance(value, list) else (value,):
            if isinstance(item, IdlStruct):
                check(item)


def field_names(cls: type) -> list[str]:
    """The IDL field names of a message type, in order."""
    return [f.name for f in fields(cls)]


def header(create_ns: int, valid_after_ns: int | None = None) -> Header:
    """A header stamped ``create_ns``, valid from ``valid_after_ns`` (default: at once)."""
    return Header(TimeStamp(int(create_ns)), TimeStamp(int(create_ns if valid_after_ns is None else valid_after_ns)))


def trajectory_command(
    vehicle_id: int, t_ns: np.ndarray, pv: np.ndarray, create_ns: int, valid_after_ns: int | None = None
) -> VehicleCommandTrajectory:
    """Build a trajectory message from arrays (``t_ns`` (n,), ``pv`` (n, 4): px, py, vx, vy)."""
    pv = np.asarray(pv, dtype=float)
    points = [
        TrajectoryPoint(TimeStamp(int(t)), float(p[0]), float(p[1]), float(p[2]), float(p[3]))
        for t, p in zip(np.asarray(t_ns).tolist(), pv)
    ]
    return VehicleCommandTrajectory(int(vehicle_id), header(create_ns, valid_after_ns), points)


def trajectory_arrays(msg: VehicleCommandTrajectory) -> tuple[np.ndarray, np.ndarray]:
    """The points of a trajectory message as (``t_ns`` int64 (n,), ``pv`` float (n, 4))."""
    pts = msg.trajectory_points
    t_ns = np.array([p.t.nanoseconds for p in pts], dtype=np.uint64)
    if t_ns.size and t_ns.max() > np.iinfo(np.int64).max:
        i = int(np.argmax(t_ns))
        raise MessageError(f"VehicleCommandTrajectory.trajectory_points[{i}].t = {int(t_ns[i])} ns is beyond year 2262")
    pv = np.array([[p.px, p.py, p.vx, p.vy] for p in pts], dtype=float).reshape(-1, 4)
    return t_ns.astype(np.int64), pv


def path_arrays(msg: VehicleCommandPathTracking) -> tuple[np.ndarray, np.ndarray]:
    """The path of a path-tracking message as (``s`` (n,), ``pose`` (n, 3): x, y, yaw)."""
    s = np.array([p.s for p in msg.path], dtype=float)
    pose = np.array([[p.pose.x, p.pose.y, p.pose.yaw] for p in msg.path], dtype=float).reshape(-1, 3)
    return s, pose
