"""The command stack: precedence, valid_after, timeouts, stop, deactivation, bad input."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cpm_traffic.vehicle import messages as m
from cpm_traffic.trajectory import reference as refs
from cpm_traffic.vehicle.command_stack import CommandRejected, CommandStack, Deactivation, Mode
from cpm_traffic.vehicle.dynamics import DT_NS
from cpm_traffic.vehicle.positioning import NOISELESS
from cpm_traffic.vehicle.fleet import SimulatedFleet
from tests.support.commands import MAKERS, MS, S, direct, straight

MODE_OF = {"direct": Mode.DIRECT, "speed_curvature": Mode.SPEED_CURVATURE, "path_tracking": Mode.PATH_TRACKING,
           "trajectory": Mode.TRAJECTORY}
T_NOW = 10 * S


def stack_mode(commands, t_now=T_NOW):
    """Mode of one car at rest at the origin after receiving (kind, age_or_future) commands."""
    st_ = CommandStack([4])
    for kind, offset in commands:
        # offset > 0: created `offset` before now (age); offset < 0: valid only |offset| after now
        if offset >= 0:
            msg = MAKERS[kind](4, t_now - offset)
            st_.receive(msg, t_now - offset)
        else:
            msg = MAKERS[kind](4, t_now, t_now - offset)
            st_.receive(msg, t_now)
    z = np.zeros(1)
    _, _, mode = st_.step(t_now, z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))
    return Mode(int(mode[0]))


FRESH, STALE, FUTURE = 100 * MS, 1000 * MS, -300 * MS

PRECEDENCE_CASES = [
    # (commands, expected mode)
    ([], Mode.STOP),
    *[([(k, FRESH)], MODE_OF[k]) for k in MAKERS],
    *[([(k, STALE)], Mode.STOP) for k in MAKERS if k != "trajectory"],
    *[([(k, FUTURE)], Mode.STOP) for k in MAKERS],
    ([("direct", 999 * MS)], Mode.DIRECT),
    ([("direct", FRESH), ("trajectory", FRESH)], Mode.DIRECT),
    ([("trajectory", FRESH), ("direct", FRESH)], Mode.DIRECT),
    ([("speed_curvature", FRESH), ("path_tracking", FRESH)], Mode.SPEED_CURVATURE),
    ([("path_tracking", FRESH), ("trajectory", FRESH)], Mode.PATH_TRACKING),
    ([("direct", FRESH), ("speed_curvature", FRESH), ("path_tracking", FRESH), ("trajectory", FRESH)], Mode.DIRECT),
    ([("direct", STALE), ("trajectory", FRESH)], Mode.TRAJECTORY),
    ([("direct", FUTURE), ("speed_curvature", FRESH)], Mode.SPEED_CURVATURE),
    ([("speed_curvature", STALE), ("path_tracking", STALE), ("trajectory", FRESH)], Mode.TRAJECTORY),
    ([("direct", FUTURE), ("speed_curvature", FUTURE), ("path_tracking", FUTURE), ("trajectory", FUTURE)], Mode.STOP),
]


@pytest.mark.parametrize("commands, expected", PRECEDENCE_CASES)
def test_precedence_and_timeouts(commands, expected):
    assert stack_mode(commands) == expected


def test_stale_trajectory_command_is_not_used():
    # The trajectory's points still cover now, but the message itself is 1 s old.
    st_ = CommandStack([1])
    t, pv = straight(T_NOW - S, duration_s=5.0)
    st_.receive(m.trajectory_command(1, t, pv, T_NOW - S), T_NOW - S)
    z = np.zeros(1)
    mode = st_.step(T_NOW, z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))[2]
    assert mode[0] == Mode.STOP
    mode = st_.step(T_NOW - 20 * MS, z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))[2]
    assert mode[0] == Mode.TRAJECTORY


def test_future_command_takes_effect_at_valid_after():
    st_ = CommandStack([2])
    st_.receive(direct(2, T_NOW, T_NOW + 100 * MS), T_NOW)
    z = np.zeros(1)
    args = (z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))
    modes = [int(st_.step(T_NOW + k * DT_NS, *args)[2][0]) for k in range(8)]
    assert modes == [Mode.STOP] * 5 + [Mode.DIRECT] * 3


def test_direct_outputs_are_the_command():
    st_ = CommandStack([3])
    st_.receive(direct(3, T_NOW, f=-0.4, s=0.7), T_NOW)
    z = np.zeros(1)
    f, s, mode = st_.step(T_NOW, z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))
    assert (f[0], s[0], mode[0]) == (-0.4, 0.7, Mode.DIRECT)


def driving_fleet(seconds=2.0, vid=5):
    """A car tracking a long straight trajectory (re-sent every 200 ms) for `seconds`."""
    fleet = SimulatedFleet([vid], positioning=NOISELESS, t0_ns=S)
    fleet.place([vid], 0.0, 0.0, 0.0)
    t, pv = straight(S, speed=0.8, duration_s=30.0)
    for _ in range(int(seconds * 50)):
        if fleet.t_ns % (200 * MS) == 0:
            tw, pw = refs.window(t, pv, fleet.t_ns, 1600 * MS)
            fleet.send_trajectory(vid, tw, pw)
        fleet.tick()
    return fleet, t, pv


def test_fresh_direct_command_overrides_a_running_trajectory():
    fleet, t, pv = driving_fleet()
    assert fleet.mode[0] == Mode.TRAJECTORY and fleet.dynamics.v[0] > 0.5
    fleet.send(direct(5, fleet.t_ns, f=0.0, s=-0.6))
    fleet.tick()
    assert fleet.mode[0] == Mode.DIRECT
    assert (fleet.throttle[0], fleet.servo[0]) == (0.0, -0.6)


def test_no_usable_command_stops_the_car_within_1s_plus_one_tick():
    fleet, t, pv = driving_fleet()
    last_sent = fleet.t_ns - (fleet.t_ns % (200 * MS))
    while fleet.mode[0] == Mode.TRAJECTORY:
        fleet.tick()
    # the tick that switched to STOP ran at fleet.t_ns - 20 ms
    assert fleet.t_ns - DT_NS - last_sent <= S + DT_NS
    assert fleet.throttle[0] < 0  # active braking
    v = []
    for _ in range(100):
        fleet.tick()
        v.append(fleet.dynamics.v[0])
    assert all(b <= a + 1e-12 for a, b in zip(v, v[1:]))
    assert abs(v[-1]) < 0.01


def run_trajectory(t, pv, x0, y0, yaw0, seconds=3.0, vid=1):
    fleet = SimulatedFleet([vid], positioning=NOISELESS, t0_ns=int(t[0]))
    fleet.place([vid], x0, y0, yaw0)
    for _ in range(int(seconds * 50)):
        if (fleet.t_ns - int(t[0])) % (200 * MS) == 0:
            tw, pw = refs.window(t, pv, fleet.t_ns, 1600 * MS)
            if tw.size:
                fleet.send_trajectory(vid, tw, pw)
        fleet.tick()
    return fleet, fleet.drain_events()


@pytest.mark.parametrize(
    "x0, y0, yaw0, reason",
    [(0.0, 0.8, 0.0, Deactivation.TAKEOVER_DISTANCE), (0.0, 0.0, math.radians(45), Deactivation.TAKEOVER_HEADING)],
)
def test_inconsistent_takeover_deactivates_and_stops(x0, y0, yaw0, reason):
    t, pv = straight(S, speed=0.5, duration_s=10)
    fleet, events = run_trajectory(t, pv, x0, y0, yaw0)
    deacts = [e for e in events if e.kind == "deactivation"]
    assert deacts and deacts[0].reason == reason.name.lower()
    assert "vehicle 1" in deacts[0].message and "t=" in deacts[0].message
    assert fleet.mode[0] == Mode.STOP and abs(fleet.dynamics.v[0]) < 0.01


def curvy(t0, kappa_peak):
    """Straight, then one segment whose velocity turns sharply: curvature peaks at about kappa_peak."""
    t, pv = straight(t0, speed=0.6, duration_s=10.0)
    # bend the trajectory after 2 s with a circle of radius 1/kappa_peak
    r = 1.0 / kappa_peak
    i0 = 10
    for i in range(i0, t.size):
        a = 0.6 * (t[i] - t[i0]) / S / r
        cx, cy = pv[i0, 0], pv[i0, 1] + r
        pv[i] = [cx + r * math.sin(a), cy - r * math.cos(a), 0.6 * math.cos(a), 0.6 * math.sin(a)]
    return t, pv


def test_curvature_far_beyond_the_limit_deactivates():
    t, pv = curvy(S, 6.0)
    fleet, events = run_trajectory(t, pv, 0.0, 0.0, 0.0)
    deacts = [e for e in events if e.kind == "deactivation"]
    assert deacts and deacts[0].reason == "curvature_limit" and deacts[0].value > 4.5
    assert fleet.mode[0] == Mode.STOP


def test_acceleration_far_beyond_the_limit_deactivates():
    t = S + np.arange(16, dtype=np.int64) * 200 * MS
    tt = (t - S) / S
    a = np.where(tt > 1.0, 10.0, 0.0)
    v = np.cumsum(np.concatenate([[0], np.diff(tt) * a[1:]])) + 0.2
    x = np.concatenate([[0], np.cumsum(np.diff(tt) * (v[1:] + v[:-1]) / 2)])
    pv = np.stack([x, np.zeros_like(x), v, np.zeros_like(x)], -1)
    fleet, events = run_trajectory(t, pv, 0.0, 0.0, 0.0)
    deacts = [e for e in events if e.kind == "deactivation"]
    assert deacts and deacts[0].reason == "acceleration_limit" and deacts[0].value > 7.5
    assert fleet.mode[0] == Mode.STOP


@settings(max_examples=8, deadline=None)
@given(radius=st.floats(0.4, 3.0), speed=st.floats(0.2, 1.2), phase=st.floats(0, 6.28))
def test_trajectories_within_the_limits_never_deactivate(radius, speed, phase):
    if speed * speed / radius > 4.0:
        speed = math.sqrt(4.0 * radius)
    t, pv = refs.circle(radius=radius, speed=speed, center=(0.0, 0.0), t0_ns=S, duration_s=8.0, phase=phase)
    fleet, events = run_trajectory(t, pv, pv[0, 0], pv[0, 1], math.atan2(pv[0, 3], pv[0, 2]), seconds=4.0)
    assert not [e for e in events if e.kind == "deactivation"]
    assert fleet.mode[0] == Mode.TRAJECTORY


def test_stale_position_fix_deactivates_after_3s():
    fleet, t, pv = driving_fleet()
    fleet.positioning.blind[:] = True
    blind_at = fleet.t_ns
    for _ in range(200):
        if fleet.t_ns % (200 * MS) == 0:
            tw, pw = refs.window(t, pv, fleet.t_ns, 1600 * MS)
            fleet.send_trajectory(5, tw, pw)
        fleet.tick()
    events = [e for e in fleet.drain_events() if e.kind == "deactivation"]
    assert events and events[0].reason == "position_stale"
    assert 3 * S <= events[0].t_ns - blind_at + 60 * MS <= 3 * S + 100 * MS
    assert fleet.mode[0] == Mode.STOP


# --- bad input -----------------------------------------------------------------------

def _bad_trajectories(now):
    t, pv = straight(now, speed=0.8, duration_s=2.0)
    nan = pv.copy(); nan[3, 1] = np.nan
    inf = pv.copy(); inf[2, 2] = np.inf
    dup_t = t.copy(); dup_t[4] = dup_t[3]
    return {
        "nan": (t, nan, "nan"),
        "inf": (t, inf, "inf"),
        "empty": (t[:0], pv[:0], "empty|no points"),
        "duplicate": (dup_t, pv, "duplicate|repeat"),
        "wrong_shape": (t, pv[:, :3], "shape"),
        "negative_time": (-t, pv, "t_ns"),
    }


@pytest.mark.parametrize("case", ["nan", "inf", "empty", "duplicate", "wrong_shape", "negative_time"])
def test_bad_trajectory_is_rejected_and_the_car_drives_on(case):
    """A refused message changes nothing: the car keeps tracking the trajectory it had."""
    fleet, t, pv = driving_fleet()
    tb, pb, pattern = _bad_trajectories(fleet.t_ns)[case]
    with pytest.raises(CommandRejected, match="vehicle 5") as info:
        fleet.send_trajectory(5, tb, pb)
    assert any(p in str(info.value).lower() for p in pattern.split("|")), str(info.value)
    v_before = fleet.dynamics.v[0]
    for _ in range(10):
        fleet.tick()
    assert fleet.mode[0] == Mode.TRAJECTORY
    assert fleet.dynamics.v[0] > 0.5 * v_before
    assert [e.kind for e in fleet.drain_events()] == ["rejected"]


def test_single_point_trajectory_gives_no_segment_and_stops():
    fleet, t, pv = driving_fleet()
    fleet.stack.store.clear(0)
    fleet.send_trajectory(5, t[:1] + fleet.t_ns, pv[:1])
    fleet.tick()
    assert fleet.mode[0] == Mode.STOP


def test_unordered_points_are_sorted_and_tracked():
    fleet = SimulatedFleet([5], positioning=NOISELESS, t0_ns=S)
    fleet.place([5], 0.0, 0.0, 0.0)
    t, pv = straight(S, speed=0.5, duration_s=4.0)
    order = np.random.default_rng(3).permutation(t.size)
    fleet.send_trajectory(5, t[order], pv[order])
    fleet.run_for(500 * MS)
    assert fleet.mode[0] == Mode.TRAJECTORY and fleet.dynamics.x[0] > 0.05


def test_command_for_another_vehicle_is_refused_and_moves_nobody():
    fleet, t, pv = driving_fleet()
    x_before = fleet.dynamics.x.copy()
    with pytest.raises(CommandRejected, match="vehicle_id 9 is not in this fleet"):
        fleet.send(direct(9, fleet.t_ns, f=1.0, s=1.0))
    fleet.tick()
    assert fleet.mode[0] == Mode.TRAJECTORY
    assert fleet.throttle[0] != 1.0 and fleet.dynamics.x[0] > x_before[0]


@settings(max_examples=60, deadline=None)
@given(values=st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=4, max_size=40),
       times=st.lists(st.integers(-2**63, 2**63 - 1), min_size=1, max_size=10))
def test_hostile_trajectory_arrays_never_crash_the_stack(values, times):
    stack = CommandStack([0])
    n = len(times)
    pv = np.resize(np.array(values, dtype=float), (n, 4))
    t = np.array(times, dtype=np.int64)
    try:
        stack.receive_trajectory(0, t, pv, 0, 0)
    except CommandRejected as exc:
        assert "vehicle 0" in str(exc)
        assert stack.store.count[0] == 0
    z = np.zeros(1)
    f, s, mode = stack.step(0, z, z, z, z, np.zeros(1, dtype=np.int64), np.full(1, 7.8))
    assert np.isfinite(f).all() and np.isfinite(s).all()
    assert -1 <= f[0] <= 1 and -1 <= s[0] <= 1


def test_step_takes_plain_sequences_and_scalars():
    """Lists and a scalar voltage are taken (converted once) like arrays."""
    stack = CommandStack([1, 2])
    stack.receive(direct(1, T_NOW), T_NOW)
    f, s, mode = stack.step(T_NOW, [0.0, 0.0], [0.0, 0.0], [0.0, 0.0], [0.5, 0.5], [0, 0], 7.8)
    assert mode.tolist() == [Mode.DIRECT, Mode.STOP]
    assert f.tolist() == [0.3, -0.25] and s.tolist() == [0.1, 0.0]
