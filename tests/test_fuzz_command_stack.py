"""Hostile input (issue #7): every command receive path of the command stack, for a moving car.

Two cars drive: car 5 on a command of one kind, car 6 on a trajectory. Car 5 then gets a
hostile command of its kind (through ``receive`` with message objects whose fields may
have been assigned anything after construction, ``receive_trajectory`` with arbitrary
arrays, ``receive_trajectories`` with arbitrary fleet windows). Then:

* the outcome is a ``CommandRejected`` (raised, or returned by ``receive_trajectories``)
  naming the vehicle and the field, or an accepted command; never another exception;
* a rejected command stops car 5: 1.5 s later it stands (|v| < 0.01 m/s);
* every tick (``step``) runs, every output is finite, car 6 keeps driving its trajectory;
* a later valid command moves car 5 again.
"""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import pytest
from hypothesis import example, given, settings, strategies as st

from cpm_traffic import messages as m
from cpm_traffic import reference_trajectories as refs
from cpm_traffic.command_stack import CommandRejected, Mode
from cpm_traffic.positioning import NOISELESS
from cpm_traffic.vehicle_sim import SimulatedFleet
from fuzz_support import EXTREME_NUMBERS, HOSTILE, NUMBERS, WRONG_TYPES

S = 1_000_000_000
MS = 1_000_000
CAR, OTHER = 5, 6
KINDS = ("direct", "speed_curvature", "path_tracking", "trajectory")
MODE = {"direct": Mode.DIRECT, "speed_curvature": Mode.SPEED_CURVATURE, "path_tracking": Mode.PATH_TRACKING,
        "trajectory": Mode.TRAJECTORY}
CLS = {"direct": m.VehicleCommandDirect, "speed_curvature": m.VehicleCommandSpeedCurvature,
       "path_tracking": m.VehicleCommandPathTracking, "trajectory": m.VehicleCommandTrajectory}
#: Words of which a rejection must contain at least one: the field at fault.
FIELDS = {
    "direct": ("vehicle_id", "header", "valid_after", "motor_throttle", "steering_servo", "TimeStamp."),
    "speed_curvature": ("vehicle_id", "header", "valid_after", "speed", "curvature", "TimeStamp."),
    "path_tracking": ("vehicle_id", "header", "valid_after", "path", "speed", "Pose2D.", "PathPoint.", "TimeStamp."),
    "trajectory": ("vehicle_id", "header", "valid_after", "trajectory_points", "t_ns", "pv", "TrajectoryPoint.",
                   "TimeStamp."),
}


def straight(t0_ns, y0, speed=0.8, duration_s=30.0, x0=0.0):
    n = int(round(duration_s / 0.2)) + 1
    t = t0_ns + np.arange(n, dtype=np.int64) * 200 * MS
    x = x0 + speed * (t - t0_ns) / S
    return t, np.stack([x, np.full(n, y0), np.full(n, speed), np.zeros(n)], -1)


OTHER_T, OTHER_PV = straight(S, 1.0)
CAR_T, CAR_PV = straight(S, 0.0)  # car 5's trajectory while warming up


def valid_command(kind, t_now, x0=0.0):
    hdr = m.header(t_now)
    if kind == "direct":
        return m.VehicleCommandDirect(CAR, hdr, 0.3, 0.0)
    if kind == "speed_curvature":
        return m.VehicleCommandSpeedCurvature(CAR, hdr, 0.5, 0.0)
    if kind == "path_tracking":
        return m.VehicleCommandPathTracking(CAR, hdr, [m.PathPoint(m.Pose2D(x0 + 0.1 * i, 0.0, 0.0), 0.1 * i)
                                                       for i in range(100)], 0.5)
    t, pv = straight(t_now, 0.0, speed=0.5, duration_s=1.6, x0=x0)
    return m.trajectory_command(CAR, t, pv, t_now)


def feed_other(fleet):
    if fleet.t_ns % (200 * MS) == 0:
        fleet.send_trajectory(OTHER, *refs.window(OTHER_T, OTHER_PV, fleet.t_ns, 1600 * MS))


@functools.cache
def _warm(kind):
    fleet = SimulatedFleet([CAR, OTHER], positioning=NOISELESS, t0_ns=S)
    fleet.place([CAR, OTHER], 0.0, np.array([0.0, 1.0]), 0.0)
    for _ in range(60):
        if fleet.t_ns % (200 * MS) == 0:
            if kind == "trajectory":
                fleet.send_trajectory(CAR, *refs.window(CAR_T, CAR_PV, fleet.t_ns, 1600 * MS))
            else:
                fleet.send(valid_command(kind, fleet.t_ns))
        feed_other(fleet)
        fleet.tick()
    assert fleet.mode.tolist() == [MODE[kind], Mode.TRAJECTORY] and fleet.dynamics.v[0] > 0.1
    fleet.drain_events()
    return fleet


def moving_fleet(kind):
    """A fresh copy of the two driving cars (car 5 on `kind`, car 6 on a trajectory)."""
    return copy.deepcopy(_warm(kind))


def check_outcome(fleet, kind, rejections, vid_ok=True):
    """After the hostile command: the per-tick loop, stopping, the other car, recovery."""
    for exc in rejections:
        assert isinstance(exc, CommandRejected)
        text = str(exc)
        assert any(f in text for f in FIELDS[kind]), text
        if vid_ok:
            assert f"vehicle {CAR}" in text, text
    rejected = bool(rejections)
    if rejected and vid_ok:
        assert [e.kind for e in fleet.stack.events if e.vehicle_id == CAR][-1:] == ["rejected"]
    d = fleet.dynamics
    deactivated = False
    for k in range(75):  # 1.5 s
        feed_other(fleet)
        fleet.tick()
        if k == 0:  # an accepted command the trajectory controller refuses at once (limits, take-over)
            deactivated = any(e.kind == "deactivation" and e.vehicle_id == CAR for e in fleet.stack.events)
        assert np.isfinite(fleet.throttle).all() and np.isfinite(fleet.servo).all()
        assert (np.abs(fleet.throttle) <= 1).all() and (np.abs(fleet.servo) <= 1).all()
        assert np.isfinite(d.x).all() and np.isfinite(d.y).all() and np.isfinite(d.v).all()
    assert fleet.mode[1] == Mode.TRAJECTORY and d.v[1] > 0.5, "the other car was disturbed"
    if (rejected and vid_ok) or deactivated:
        assert fleet.mode[0] == Mode.STOP and abs(d.v[0]) < 0.01, "car drives on after a rejected command"
    for _ in range(5):  # back on the 200 ms grid of the senders
        feed_other(fleet)
        fleet.tick()
    # a later valid command is taken (an accepted trajectory's points stay merged with later ones: no check then)
    fleet.send(valid_command(kind, fleet.t_ns, x0=float(d.x[0])))
    for _ in range(5):
        feed_other(fleet)
        fleet.tick()
    if kind != "trajectory" or rejected:
        assert fleet.mode[0] == MODE[kind]
    assert fleet.mode[1] == Mode.TRAJECTORY


# --- strategies ----------------------------------------------------------------------

def raw(cls, **values):
    """A message object holding `values` without the constructor's checks (fields assigned after construction)."""
    msg = object.__new__(cls)
    for k, v in values.items():
        object.__setattr__(msg, k, v)
    return msg


def maybe(valid, hostile, p_hostile=0.3):
    return st.one_of(valid, hostile) if p_hostile >= 0.5 else st.one_of(valid, valid, hostile)


big = st.one_of(EXTREME_NUMBERS, st.floats(allow_nan=True, allow_infinity=True))
stamp = st.one_of(st.integers(0, 20 * S), st.integers(0, m.UINT64_MAX), st.integers(-(2**70), 2**70), WRONG_TYPES)


@st.composite
def timestamps(draw, t_now):
    """Times around now: ordered, unordered, duplicated, or anything."""
    n = draw(st.one_of(st.integers(0, 12), st.integers(0, 150)))
    base = [t_now - 200 * MS + k * 200 * MS for k in range(n)]
    how = draw(st.sampled_from(["ordered", "shuffled", "duplicates", "perturbed", "anything"]))
    if how == "shuffled":
        base = draw(st.permutations(base))
    elif how == "duplicates" and n:
        base = [base[draw(st.integers(0, n - 1))] for _ in range(n)]
    elif how == "perturbed" and n:
        for _ in range(draw(st.integers(1, 3))):
            base[draw(st.integers(0, n - 1))] = draw(stamp)
    elif how == "anything":
        base = draw(st.lists(stamp, max_size=12))
    return base


@st.composite
def point_values(draw, n, width=4):
    """(n, width) values: a plausible straight drive (px, py, vx, vy or x, y, yaw) with some hostile entries."""
    rows = [[0.1 * k, 0.0, 0.5, 0.0] if width == 4 else [0.1 * k, 0.0, 0.0] for k in range(n)]
    for _ in range(draw(st.integers(0, 3))):
        if n:
            rows[draw(st.integers(0, n - 1))][draw(st.integers(0, width - 1))] = draw(maybe(big, HOSTILE))
    return rows


def header_field(t_now):
    valid = st.builds(m.header, st.just(t_now), st.sampled_from([t_now, t_now + 100 * MS, t_now - 500 * MS]))
    mutated = st.builds(lambda va: raw(m.Header, create_stamp=m.TimeStamp(t_now), valid_after_stamp=va),
                        st.one_of(st.builds(lambda ns: raw(m.TimeStamp, nanoseconds=ns), stamp), HOSTILE))
    return maybe(valid, st.one_of(mutated, HOSTILE))


@st.composite
def hostile_commands(draw, kind, t_now):
    vid = draw(maybe(st.just(CAR), st.one_of(HOSTILE, st.just(CAR + 0.0), st.just(np.uint8(CAR))), 0.1))
    hdr = draw(header_field(t_now))
    if kind == "direct":
        f, s = draw(maybe(st.floats(-1, 1), HOSTILE, 0.5)), draw(maybe(st.floats(-1, 1), HOSTILE, 0.5))
        return raw(m.VehicleCommandDirect, vehicle_id=vid, header=hdr, motor_throttle=f, steering_servo=s)
    if kind == "speed_curvature":
        v, k = draw(maybe(big, HOSTILE, 0.5)), draw(maybe(big, HOSTILE, 0.5))
        return raw(m.VehicleCommandSpeedCurvature, vehicle_id=vid, header=hdr, speed=v, curvature=k)
    if kind == "path_tracking":
        n = draw(st.one_of(st.integers(0, 6), st.integers(0, 130)))
        s = draw(st.one_of(st.just([0.1 * i for i in range(n)]), st.lists(big, min_size=n, max_size=n),
                           st.just([0.0] * n), st.just([-0.1 * i for i in range(n)])))
        poses = draw(point_values(n, width=3))
        pts = [raw(m.PathPoint, pose=raw(m.Pose2D, x=p[0], y=p[1], yaw=p[2]), s=si) for p, si in zip(poses, s)]
        path = draw(maybe(st.just(pts), st.one_of(HOSTILE, st.just(pts + [None]), st.just(tuple(pts)))))
        speed = draw(maybe(st.floats(-3, 3), big))
        return raw(m.VehicleCommandPathTracking, vehicle_id=vid, header=hdr, path=path, speed=speed)
    t = draw(timestamps(t_now))
    pv = draw(point_values(len(t)))
    stamps = [m.TimeStamp(ti) if type(ti) is int and 0 <= ti <= m.UINT64_MAX else raw(m.TimeStamp, nanoseconds=ti)
              for ti in t]
    for _ in range(draw(st.integers(0, 1))):
        if stamps:
            stamps[draw(st.integers(0, len(stamps) - 1))] = draw(HOSTILE)
    pts = [raw(m.TrajectoryPoint, t=ti, px=p[0], py=p[1], vx=p[2], vy=p[3]) for ti, p in zip(stamps, pv)]
    points = draw(maybe(st.just(pts), st.one_of(HOSTILE, st.just(pts + ["x"]))))
    return raw(m.VehicleCommandTrajectory, vehicle_id=vid, header=hdr, trajectory_points=points)


def _vid_ok(msg):
    v = getattr(msg, "vehicle_id", None)
    return type(v) is int and v == CAR


# --- receive(msg) ----------------------------------------------------------------------

def _receive(fleet, msg):
    try:
        fleet.send(msg)
    except CommandRejected as exc:
        return [exc]
    return []


T_AT = S + 60 * 20 * MS  # fleet time after the warm-up


def _path_msg(s, poses, speed=0.5, vid=CAR):
    pts = [m.PathPoint(m.Pose2D(*p), si) for p, si in zip(poses, s)]
    return m.VehicleCommandPathTracking(vid, m.header(T_AT), pts, speed)


command_cases = st.sampled_from(KINDS).flatmap(lambda k: hostile_commands(k, T_AT).map(lambda msg: (k, msg)))


@settings(max_examples=200, deadline=None)
@given(case=command_cases)
# a path spanning 1e9 m: sampling it every 1 cm asked for 1e11 points (MemoryError); now sampled more coarsely
@example(case=("path_tracking", _path_msg([0.0, 1e9], [(0, 0, 0), (1e9, 0, 0)])))
# s spanning more than the float range: OverflowError (cannot convert float infinity to integer)
@example(case=("path_tracking", _path_msg([-1e308, 1e308], [(0, 0, 0), (1, 0, 0)])))
# coordinates that overflow the spline: NaN path samples, NaN servo
@example(case=("path_tracking", _path_msg([0.0, 1.0], [(1e308, 0, 0), (-1e308, 0, 0)])))
# a point time beyond int64: MessageError from trajectory_arrays, not a rejection (the car drove on)
@example(case=("trajectory", m.VehicleCommandTrajectory(CAR, m.header(T_AT), [
    m.TrajectoryPoint(m.TimeStamp(T_AT), 0, 0, 0.5, 0), m.TrajectoryPoint(m.TimeStamp(2**63), 1, 0, 0.5, 0)])))
# a trajectory through 1e308: the spline overflows, its maxima were NaN (not > limit): NaN throttle
@example(case=("trajectory", m.trajectory_command(CAR, np.array([T_AT - 200 * MS, T_AT + 200 * MS]),
                                                  np.array([[0.0, 0, 0.5, 0], [1e308, 0, 0.5, 0]]), T_AT)))
# fields assigned after construction: TypeError / ValueError / AttributeError from inside the stack
@example(case=("direct", raw(m.VehicleCommandDirect, vehicle_id=CAR, header=m.header(T_AT), motor_throttle=None,
                             steering_servo=0.0)))
@example(case=("direct", raw(m.VehicleCommandDirect, vehicle_id="nan", header=m.header(T_AT), motor_throttle=0.3,
                             steering_servo=0.0)))
@example(case=("speed_curvature", raw(m.VehicleCommandSpeedCurvature, vehicle_id=CAR, header=math.nan, speed=0.5,
                                      curvature=0.0)))
@example(case=("speed_curvature", raw(m.VehicleCommandSpeedCurvature, vehicle_id=CAR, header=raw(
    m.Header, create_stamp=m.TimeStamp(0), valid_after_stamp=raw(m.TimeStamp, nanoseconds=math.nan)),
    speed=0.5, curvature=0.0)))
@example(case=("path_tracking", raw(m.VehicleCommandPathTracking, vehicle_id=CAR, header=m.header(T_AT),
                                    path=[m.PathPoint(m.Pose2D(0, 0, 0), 0.0), None], speed=0.5)))
@example(case=("path_tracking", raw(m.VehicleCommandPathTracking, vehicle_id=CAR, header=m.header(T_AT), path=[
    raw(m.PathPoint, pose=raw(m.Pose2D, x="a", y=0, yaw=0), s=0.0), m.PathPoint(m.Pose2D(1, 0, 0), 1.0)], speed=0.5)))
@example(case=("trajectory", raw(m.VehicleCommandTrajectory, vehicle_id=CAR, header=m.header(T_AT),
                                 trajectory_points=[raw(m.TrajectoryPoint, t=None, px=0, py=0, vx=0, vy=0)] * 2)))
# a bad command valid only later was queued, and never reported to its sender
@example(case=("trajectory", raw(m.VehicleCommandTrajectory, vehicle_id=CAR, header=m.header(T_AT, T_AT + 100 * MS),
                                 trajectory_points=[m.TrajectoryPoint(m.TimeStamp(T_AT), 0, 0, 0, 0), raw(
                                     m.TrajectoryPoint, t=m.TimeStamp(T_AT + S), px=math.nan, py=0, vx=0, vy=0)])))
def test_hostile_command_message_is_rejected_naming_the_field_and_the_car_stops(case):
    kind, msg = case
    fleet = moving_fleet(kind)
    errors = _receive(fleet, msg)
    check_outcome(fleet, kind, errors, vid_ok=_vid_ok(msg))


# --- receive_trajectory(vehicle_id, t_ns, pv, valid_after_ns, t_now_ns) ----------------------------

@st.composite
def array_windows(draw):
    t = draw(timestamps(T_AT))
    as_array = draw(st.sampled_from(["list", "int64", "uint64", "float", "object"]))
    if as_array != "list":
        try:
            t = np.array(t, dtype={"int64": np.int64, "uint64": np.uint64, "float": float, "object": object}[as_array])
        except (OverflowError, ValueError, TypeError):
            pass
    n = len(t) if hasattr(t, "__len__") else 0
    pv = draw(st.one_of(
        point_values(n).map(lambda r: np.array(r, dtype=object)),
        point_values(n).map(lambda r: np.array([[float(x) if isinstance(x, (int, float)) and not isinstance(x, bool)
                                                 and abs(x) < 1e308 else math.nan for x in row] for row in r])),
        st.just(np.zeros((n, 3))), st.just(np.zeros((max(n - 1, 0), 4))), HOSTILE,
        st.just([[0.0, 0.0, 0.5]] * n),  # ragged
    ))
    return t, pv


valid_after = st.one_of(st.just(T_AT), st.just(T_AT + 100 * MS), st.just(np.int64(T_AT)), stamp, NUMBERS)
vehicle_ids = st.one_of(st.just(CAR), st.just(CAR), st.just(CAR), st.just(np.int64(CAR)), HOSTILE)


def _vid_is_car(v):
    return type(v) in (int, np.int64) and v == CAR


@settings(max_examples=90, deadline=None)
@given(vid=vehicle_ids, window=array_windows(), va=valid_after)
@example(vid="5", window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=T_AT)  # int("5") drove car 5
@example(vid=math.nan, window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=T_AT)  # ValueError
@example(vid=2**70, window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=T_AT)  # OverflowError
@example(vid=CAR, window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=None)  # TypeError
@example(vid=CAR, window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=math.nan)  # ValueError
@example(vid=CAR, window=refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS), va=-(2**63) + 1)  # stale looked fresh
@example(vid=CAR, window=([T_AT, T_AT + S], [[0, 0, 0.5, 0], [0, 0, "x", 0]]), va=T_AT)
def test_hostile_trajectory_arrays_are_rejected_naming_the_field_and_the_car_stops(vid, window, va):
    fleet = moving_fleet("trajectory")
    t, pv = window
    try:
        fleet.stack.receive_trajectory(vid, t, pv, va, fleet.t_ns)
        errors = []
    except CommandRejected as exc:
        errors = [exc]
    if not _vid_is_car(vid) or not isinstance(va, (int, np.integer)) or isinstance(va, bool) or va < 0:
        assert errors, "a bad vehicle id or valid_after must be refused"
    check_outcome(fleet, "trajectory", errors, vid_ok=_vid_is_car(vid))


# --- receive_trajectories(vehicle_ids, t_ns, pv, valid_after_ns, t_now_ns) ---------------------------

def _fleet_id(v):
    return isinstance(v, (int, np.integer)) and not isinstance(v, bool) and v in (CAR, OTHER)


@st.composite
def fleet_windows(draw):
    """(ids, t_ns, pv, with_other): car 5 (and maybe car 6, with its valid window) and junk ids, per-car values."""
    t_ok, pv_car = refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS)
    _, pv_other = refs.window(OTHER_T, OTHER_PV, T_AT, 1600 * MS)
    t, pv5 = draw(st.one_of(st.just((t_ok, pv_car)), array_windows(), array_windows().map(lambda w: (t_ok, w[1]))))
    with_other = t is t_ok and draw(st.booleans())
    junk = draw(st.lists(st.one_of(st.integers(-5, 300), HOSTILE).filter(lambda v: not _fleet_id(v)), max_size=2))
    ids = [CAR] + [OTHER] * with_other + junk
    rows = [pv5] + [pv_other] * with_other + [np.zeros_like(pv_car)] * len(junk)
    shape = draw(st.sampled_from(["stacked", "list", "short", "hostile"]))
    if shape == "hostile":
        pv = draw(HOSTILE)
    elif shape == "short":
        pv = rows[:1]
    else:
        try:
            pv = np.stack([np.asarray(r, dtype=float) for r in rows])
        except (ValueError, TypeError, OverflowError):
            pv = [r.tolist() if hasattr(r, "tolist") else r for r in rows]
        if shape == "list" and isinstance(pv, np.ndarray):
            pv = pv.tolist()
    ids = draw(st.sampled_from([ids, np.array(ids, dtype=object), tuple(ids)]))
    return ids, t, pv, with_other, len(junk)


_T_OK, _PV_OK = refs.window(CAR_T, CAR_PV, T_AT, 1600 * MS)


@settings(max_examples=90, deadline=None)
@given(case=fleet_windows(), va=st.one_of(st.just(T_AT), valid_after))
# ids that are no int64: OverflowError, ValueError from np.asarray(ids, dtype=int64); 5.7 drove car 5
@example(case=([CAR, 2**70], _T_OK, np.stack([_PV_OK, _PV_OK]), False, 1), va=T_AT)
@example(case=([CAR, "x"], _T_OK, np.stack([_PV_OK, _PV_OK]), False, 1), va=T_AT)
@example(case=([CAR + 0.7], _T_OK, _PV_OK[None], False, 1), va=T_AT)
# pv not one window per id: IndexError
@example(case=([CAR], _T_OK, np.zeros((3, 9, 4)), False, 0), va=T_AT)
@example(case=([CAR], _T_OK, "pv", False, 0), va=T_AT)
# windows of unequal length for two cars: ValueError (inhomogeneous) for both instead of car 5 only
@example(case=([CAR, OTHER], _T_OK, [[], refs.window(OTHER_T, OTHER_PV, T_AT, 1600 * MS)[1].tolist()], True, 0),
         va=T_AT)
# valid_after None: TypeError
@example(case=([CAR], _T_OK, _PV_OK[None], False, 0), va=None)
# uint64 times >= 2**63 took the fast path and wrapped negative (an unsorted row); the slow path rejects them
@example(case=([CAR], np.array([T_AT - 100 * MS, 2**63 + 5], dtype=np.uint64), np.zeros((1, 2, 4)), False, 0), va=T_AT)
# a segment through 1e308 overflowed: its maxima were NaN, which is not above the limits (NaN throttle)
@example(case=([CAR], np.array([T_AT - 100 * MS, T_AT + 100 * MS]),
               np.array([[[0.0, 0, 0.5, 0], [1e308, 0, 0.5, 0]]]), False, 0), va=T_AT)
def test_hostile_fleet_windows_are_rejected_per_car_and_the_others_drive_on(case, va):
    ids, t, pv, with_other, n_junk = case
    fleet = moving_fleet("trajectory")
    errors = fleet.stack.receive_trajectories(ids, t, pv, va, fleet.t_ns)
    assert isinstance(errors, list) and all(isinstance(e, CommandRejected) for e in errors)
    assert len([e for e in errors if "vehicle_id" in str(e)]) >= n_junk  # junk ids are reported, applied to nobody
    mine = [e for e in errors if f"vehicle {CAR} " in str(e)]
    if [e for e in errors if f"vehicle {OTHER} " in str(e)]:
        assert mine, "car 6's valid window was refused for car 5's values"
    check_outcome(fleet, "trajectory", mine, vid_ok=True)
