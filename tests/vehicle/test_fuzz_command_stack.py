"""Hostile input: every command receive path of the command stack, for a moving car.

Two cars drive: car 5 on a command of one kind, car 6 on a trajectory. Car 5 then gets a
hostile command of its kind (through ``receive`` with message objects whose fields may
have been assigned anything after construction, ``receive_trajectory`` with arbitrary
arrays, ``receive_trajectories`` with arbitrary fleet windows). Then:

* the outcome is a ``CommandRejected`` (raised, or returned by ``receive_trajectories``)
  naming the vehicle and the field, or an accepted command; never another exception;
* a rejected command changes nothing: car 5 drives on with its previous command
  the tick after, and stops when that one times out (1 s); an accepted command the trajectory
  controller refuses stops car 5: 1.5 s later it stands (|v| < 0.01 m/s);
* every tick (``step``) runs, every output is finite, car 6 keeps driving its trajectory;
* a later valid command moves car 5 again.
"""

from __future__ import annotations

import copy
import functools
import math

import numpy as np
import pytest
from hypothesis import event, example, given, settings, strategies as st

from cpm_traffic.vehicle import messages as m
from cpm_traffic.trajectory import reference as refs
from cpm_traffic.vehicle.command_stack import CommandRejected, Mode
from cpm_traffic.vehicle.positioning import NOISELESS
from cpm_traffic.vehicle.fleet import SimulatedFleet
from tests.support.fuzz import EXTREME_NUMBERS, HOSTILE, NUMBERS, WRONG_TYPES, weighted

# hostile inputs must not make numpy print warnings on a run's stderr
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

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
    event(f"{kind}: {'rejected' if rejected else 'accepted'}")
    if rejected and vid_ok:
        assert [e.kind for e in fleet.stack.events if e.vehicle_id == CAR][-1:] == ["rejected"]
    d = fleet.dynamics
    deactivated = False
    for k in range(75):  # 1.5 s
        feed_other(fleet)
        fleet.tick()
        if k == 0:  # an accepted command the trajectory controller refuses at once (limits, take-over)
            deactivated = any(e.kind == "deactivation" and e.vehicle_id == CAR for e in fleet.stack.events)
            if rejected and vid_ok and not deactivated:
                assert fleet.mode[0] == MODE[kind], "a rejected command changed the car's mode"
        assert np.isfinite(fleet.throttle).all() and np.isfinite(fleet.servo).all()
        assert (np.abs(fleet.throttle) <= 1).all() and (np.abs(fleet.servo) <= 1).all()
        assert np.isfinite(d.x).all() and np.isfinite(d.y).all() and np.isfinite(d.v).all()
    assert fleet.mode[1] == Mode.TRAJECTORY and d.v[1] > 0.5, "the other car was disturbed"
    if deactivated:
        event(f"{kind}: accepted and deactivated")
    if deactivated:
        assert fleet.mode[0] == Mode.STOP and abs(d.v[0]) < 0.01, "car drives on after a deactivation"
    elif rejected and vid_ok:
        assert fleet.mode[0] == Mode.STOP and abs(d.v[0]) < 0.1, "car drives on after its command timed out"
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


big = st.one_of(EXTREME_NUMBERS, st.floats(allow_nan=True, allow_infinity=True))
finite_big = st.one_of(st.floats(allow_nan=False, allow_infinity=False),
                       st.sampled_from([1e308, -1e308, 1e300, 5e-324, -0.0]))
stamp = st.one_of(st.integers(0, 20 * S), st.integers(0, m.UINT64_MAX), st.integers(-(2**70), 2**70), WRONG_TYPES)


@st.composite
def corrupted(draw, fields):
    """The fields to corrupt: none (a third of the cases), one or two."""
    n = draw(st.sampled_from([0, 1, 1, 2]))
    return set(draw(st.lists(st.sampled_from(fields), min_size=n, max_size=n)))


@st.composite
def window_points(draw, t_now, bad: bool):
    """(times, rows) near car 5's reference: in order or not, repeated, shifted, stretched, too many;
    `bad`: with NaN/inf/wrong-typed entries, conflicting repeats, times out of range, or empty."""
    t, pv = refs.window(CAR_T, CAR_PV, t_now, 1600 * MS)
    t, rows = [int(x) for x in t], pv.tolist()
    how = draw(st.sampled_from(["as is", "shuffled", "repeated", "shifted", "fast", "far", "long", "short"]))
    if how == "shuffled":
        order = draw(st.permutations(range(len(t))))
        t, rows = [t[i] for i in order], [rows[i] for i in order]
    elif how == "repeated":
        k = draw(st.integers(0, len(t) - 1))
        t, rows = t + [t[k]], rows + [list(rows[k])]
    elif how == "shifted":
        dt, dx = draw(st.integers(-3 * S, 3 * S)), draw(st.floats(-2, 2))
        t, rows = [x + dt for x in t], [[r[0] + dx, *r[1:]] for r in rows]
    elif how == "fast":  # beyond the limits
        f = draw(st.floats(2, 1e6))
        rows = [[r[0] * f, r[1], r[2] * f, r[3]] for r in rows]
    elif how == "far":  # finite but far away or huge
        off = draw(finite_big)
        rows = [[r[0] + off, r[1], r[2], r[3]] for r in rows]
    elif how == "long":  # more than a message may hold (100), more than the store holds (128)
        n = draw(st.integers(101, 140))
        t = [t[0] + k * 100 * MS for k in range(n)]
        rows = [[0.8 * (x - S) / S, 0.0, 0.8, 0.0] for x in t]
    elif how == "short":
        t, rows = t[:1], rows[:1]
    if bad:
        what = draw(st.sampled_from(["value", "value", "time", "conflict", "empty"]))
        if what == "value":
            rows[draw(st.integers(0, len(rows) - 1))][draw(st.integers(0, 3))] = draw(st.one_of(big, HOSTILE))
        elif what == "time":
            t[draw(st.integers(0, len(t) - 1))] = draw(stamp)
        elif what == "conflict":
            t, rows = t + [t[-1]], rows + [[rows[-1][0] + 1.0, *rows[-1][1:]]]
        else:
            t, rows = [], []
    return t, rows


def header_field(t_now, bad):
    if not bad:
        return st.builds(m.header, st.just(t_now), st.sampled_from([t_now, t_now + 100 * MS, t_now - 500 * MS]))
    mutated = st.builds(lambda va: raw(m.Header, create_stamp=m.TimeStamp(t_now), valid_after_stamp=va),
                        st.one_of(st.builds(lambda ns: raw(m.TimeStamp, nanoseconds=ns), stamp), HOSTILE))
    return st.one_of(mutated, HOSTILE, st.builds(m.header, st.just(t_now), st.integers(2**63, m.UINT64_MAX)))


FIELDS_OF = {"direct": ["vehicle_id", "header", "motor_throttle", "steering_servo"],
             "speed_curvature": ["vehicle_id", "header", "speed", "curvature"],
             "path_tracking": ["vehicle_id", "header", "path", "speed"],
             "trajectory": ["vehicle_id", "header", "trajectory_points"]}


@st.composite
def path_points(draw, bad):
    n = draw(st.sampled_from([2, 20, 100]))
    spacing = draw(st.sampled_from([0.1, 0.001, 10.0, 1e6]))
    off = draw(st.sampled_from([0.0, 0.0, 1e6, 1e300]))
    bend = draw(st.sampled_from([0.0, 0.3]))
    s = [spacing * i for i in range(n)]
    poses = [[off + spacing * i, 0.0, bend * math.sin(i)] for i in range(n)]
    if bad:
        what = draw(st.sampled_from(["value", "value", "s", "count", "element", "container"]))
        if what == "value":
            poses[draw(st.integers(0, n - 1))][draw(st.integers(0, 2))] = draw(st.one_of(big, HOSTILE))
        elif what == "s":
            s[draw(st.integers(1, n - 1))] = draw(st.one_of(st.just(s[0]), big, HOSTILE))
        elif what == "count":
            k = draw(st.sampled_from([0, 1, 101, 120]))
            s, poses = [0.1 * i for i in range(k)], [[0.1 * i, 0.0, 0.0] for i in range(k)]
    pts = [raw(m.PathPoint, pose=raw(m.Pose2D, x=p[0], y=p[1], yaw=p[2]), s=si) for p, si in zip(poses, s)]
    if bad and what == "element":
        pts[draw(st.integers(0, len(pts) - 1))] = draw(st.one_of(HOSTILE, st.just(m.Pose2D(0, 0, 0))))
    if bad and what == "container":
        return draw(st.one_of(HOSTILE, st.just(tuple(pts)), st.just(iter(pts))))
    return pts


@st.composite
def hostile_commands(draw, kind, t_now):
    """A command of `kind` for car 5, with a few (or no) fields corrupted, built without the constructor's checks."""
    bad = draw(corrupted(FIELDS_OF[kind]))
    vid = draw(st.one_of(HOSTILE, st.just(CAR + 0.0)) if "vehicle_id" in bad else st.sampled_from([CAR, np.uint8(CAR)]))
    hdr = draw(header_field(t_now, "header" in bad))

    def number(name, valid):
        return draw(HOSTILE if name in bad else valid)

    if kind == "direct":
        unit = st.one_of(st.floats(-1, 1), st.sampled_from([-1.0, 1.0, 0]))
        return raw(m.VehicleCommandDirect, vehicle_id=vid, header=hdr, motor_throttle=number("motor_throttle", unit),
                   steering_servo=number("steering_servo", unit))
    if kind == "speed_curvature":
        return raw(m.VehicleCommandSpeedCurvature, vehicle_id=vid, header=hdr, speed=number("speed", finite_big),
                   curvature=number("curvature", finite_big))
    if kind == "path_tracking":
        return raw(m.VehicleCommandPathTracking, vehicle_id=vid, header=hdr, path=draw(path_points("path" in bad)),
                   speed=number("speed", st.one_of(st.floats(-3, 3), finite_big)))
    t, rows = draw(window_points(t_now, "trajectory_points" in bad))
    stamps = [m.TimeStamp(x) if type(x) is int and 0 <= x <= m.UINT64_MAX else raw(m.TimeStamp, nanoseconds=x)
              for x in t]
    pts = [raw(m.TrajectoryPoint, t=ts, px=r[0], py=r[1], vx=r[2], vy=r[3]) for ts, r in zip(stamps, rows)]
    return raw(m.VehicleCommandTrajectory, vehicle_id=vid, header=hdr, trajectory_points=pts)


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
    """(t_ns, pv) as lists or arrays; clean, or with bad values, a bad time dtype or a bad pv container."""
    mode = draw(st.sampled_from(["clean", "clean", "values", "t dtype", "pv form"]))
    t, rows = draw(window_points(T_AT, mode == "values"))
    as_t = draw(st.sampled_from(["float", "object", "uint64"] if mode == "t dtype" else ["list", "int64"]))
    if as_t != "list":
        try:
            t = np.array(t, dtype={"int64": np.int64, "uint64": np.uint64, "float": float, "object": object}[as_t])
        except (OverflowError, ValueError, TypeError):
            pass
    as_pv = draw(st.sampled_from(["object", "wrong shape", "hostile"] if mode == "pv form" else ["list", "array"]))
    if as_pv == "array":
        try:
            rows = np.array(rows, dtype=float)
        except (OverflowError, ValueError, TypeError):
            pass
    elif as_pv == "object":
        rows = np.array(rows, dtype=object) if rows else np.zeros((0, 4), dtype=object)
    elif as_pv == "wrong shape":
        rows = draw(st.sampled_from([np.zeros((len(rows), 3)), np.zeros((len(rows) + 1, 4)), np.zeros(4),
                                     [[0.0, 0.0, 0.5]] * len(rows)]))
    elif as_pv == "hostile":
        rows = draw(HOSTILE)
    return t, rows


valid_after = weighted(*[st.just(T_AT)] * 3, st.just(T_AT + 100 * MS), st.just(np.int64(T_AT)), stamp, NUMBERS)
vehicle_ids = weighted(*[st.just(CAR)] * 3, st.just(np.int64(CAR)), HOSTILE)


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
@given(case=fleet_windows(), va=weighted(st.just(T_AT), valid_after))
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
