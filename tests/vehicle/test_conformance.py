"""Conformance of the simulated car to the command specification and the lab's firmware.

One test per numbered rule, each run under both firmware models (``spec`` and ``cpm_lab``,
``StackConfig.firmware``); where the models differ, the test says what each must do.

Specification (/work/shared/vehicle_commands.md):

- S1 precedence: Direct, then (SpeedCurvature,) PathTracking, then Trajectory.
- S2 Direct: dimensionless throttle and servo applied as given; 0 brakes; +1 servo = full left.
- S3 Path tracking: a path of poses and arc lengths, followed at the commanded speed.
- S4 Trajectory: a cubic Hermite spline through [t, px, py, vx, vy] in absolute time, tracked.
- S5 spacing 100..400 ms and 1000 ms lead: checked on the sender's side.
- S6 take-over: more than 0.5 m or 30 degrees off the reference deactivates and stops the car.
- S7 limits: a reference significantly beyond 3/m or 5 m/s^2 deactivates and stops the car.

Reference, section 3 (/work/shared/cpm_lab_reference.md):

- R1 among released (valid_after <= now), unexpired samples the highest create_stamp wins;
  age = now - valid_after; usable while age < 1 s.
- R2 precedence; no usable command: stop.
- R3 stop: steering 0, throttle 0.5 * (0 - v) clamped; |throttle| <= 0.05 is the brake deadband.
- R4 all outputs in [-1, 1] (and finite).
- R5 trajectory mode stops when the position fix is older than 3 s.
- R6 the low-level watchdog: no command, the car brakes and centres the servo.
- R7 trajectory merge semantics (spec) / newest message only, time-ordered (cpm_lab); no segment:
  brake and stop.

Then the cross-cutting rules: which sample wins, refused messages, non-finite state, the firmware's leniency, event storms.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cpm_traffic.trajectory import reference as refs
from cpm_traffic.trajectory.checks import check_cpm_lab, check_lead, check_spacing, check_trajectory
from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.command_stack import (
    CommandRejected, CommandStack, Deactivation, Mode, StackConfig, firmware_config,
)
from cpm_traffic.vehicle.fleet import SimulatedFleet
from cpm_traffic.vehicle.positioning import NOISELESS
from tests.support.commands import MS, S, straight

# hostile inputs must not make numpy print warnings on a run's stderr
pytestmark = pytest.mark.filterwarnings("error::RuntimeWarning")

FIRMWARES = ["spec", "cpm_lab"]
CAR = 3
firmware = pytest.mark.parametrize("fw", FIRMWARES)


def fleet_of(fw, vid=CAR, **config):
    f = SimulatedFleet([vid], positioning=NOISELESS, t0_ns=S, stack_config=firmware_config(fw, StackConfig(**config)))
    f.place([vid], 0.0, 0.0, 0.0)
    return f


LINE = straight(S, speed=0.8, duration_s=60.0)


def send_window(fleet, vid=CAR, create=None, va=None, horizon_ms=1600):
    t, pv = refs.window(*LINE, fleet.t_ns, horizon_ms * MS)
    c = fleet.t_ns if create is None else create
    fleet.send(m.trajectory_command(vid, t, pv, c, va))
    return t, pv


def drive(fleet, seconds, vid=CAR, resend=True):
    for _ in range(int(round(seconds * 50))):
        if resend and fleet.t_ns % (200 * MS) == 0:
            send_window(fleet, vid)
        fleet.tick()


def driving(fw, seconds=2.0, **config):
    fleet = fleet_of(fw, **config)
    drive(fleet, seconds)
    assert fleet.mode[0] == Mode.TRAJECTORY and fleet.dynamics.v[0] > 0.5
    fleet.drain_events()
    return fleet


def step_once(stack, t, x=0.0, y=0.0, yaw=0.0, v=0.0, age=0, voltage=7.8):
    a = lambda value: np.full(1, value, dtype=float)  # noqa: E731
    return stack.step(t, a(x), a(y), a(yaw), a(v), np.full(1, age, dtype=np.int64), a(voltage))


def stack_of(fw, vid=CAR):
    return CommandStack([vid], config=firmware_config(fw))


# --- the specification ------------------------------------------------------------------

@firmware
def test_S1_precedence_direct_over_path_over_trajectory(fw):
    fleet = driving(fw)
    t = fleet.t_ns
    pts = [m.PathPoint(m.Pose2D(0.1 * i, 0.0, 0.0), 0.1 * i) for i in range(30)]
    fleet.send(m.VehicleCommandPathTracking(CAR, m.header(t), pts, 0.5))
    fleet.tick()
    assert fleet.mode[0] == Mode.PATH_TRACKING
    fleet.send(m.VehicleCommandSpeedCurvature(CAR, m.header(fleet.t_ns), 0.3, 0.0))
    fleet.tick()
    assert fleet.mode[0] == Mode.SPEED_CURVATURE
    fleet.send(m.VehicleCommandDirect(CAR, m.header(fleet.t_ns), 0.2, 0.0))
    fleet.tick()
    assert fleet.mode[0] == Mode.DIRECT


@firmware
def test_S2_direct_values_are_applied_as_given(fw):
    stack = stack_of(fw)
    stack.receive(m.VehicleCommandDirect(CAR, m.header(S), 0.4, 1.0), S)
    f, s, mode = step_once(stack, S)
    assert mode[0] == Mode.DIRECT and f[0] == 0.4 and s[0] == 1.0
    stack.receive(m.VehicleCommandDirect(CAR, m.header(S + 20 * MS), 0.0, -1.0), S + 20 * MS)
    f, s, _ = step_once(stack, S + 20 * MS, v=0.5)
    assert f[0] == 0.0 and s[0] == -1.0


@firmware
def test_S3_path_tracking_follows_the_path_at_its_speed(fw):
    fleet = fleet_of(fw)
    pts = [m.PathPoint(m.Pose2D(0.1 * i, 0.0, 0.0), 0.1 * i) for i in range(60)]
    for _ in range(100):
        if fleet.t_ns % (200 * MS) == 0:
            fleet.send(m.VehicleCommandPathTracking(CAR, m.header(fleet.t_ns), pts, 0.6))
        fleet.tick()
    assert fleet.mode[0] == Mode.PATH_TRACKING
    assert abs(fleet.dynamics.v[0] - 0.6) < 0.15 and abs(fleet.dynamics.y[0]) < 0.05


@firmware
def test_S4_trajectory_is_tracked(fw):
    fleet = driving(fw, seconds=4.0)
    t = fleet.t_ns
    ref_x = 0.8 * (t - S) / S
    assert abs(fleet.dynamics.x[0] - ref_x) < 0.05 and abs(fleet.dynamics.y[0]) < 0.02


@firmware
def test_S5_spacing_and_lead_are_checked_by_the_sender(fw):
    t, pv = straight(S, duration_s=2.0, spacing_s=0.05)
    assert check_spacing(t) and check_lead(t, S + 1500 * MS)
    kinds = {v.check for v in check_trajectory(t, pv, send_time_ns=S + 1500 * MS, firmware=fw)}
    assert {"spacing", "lead"} <= kinds or any("spacing" in k for k in kinds)


@firmware
def test_S6_takeover_far_from_the_reference_deactivates(fw):
    fleet = fleet_of(fw)
    fleet.place([CAR], 0.0, 0.8, 0.0)  # 0.8 m beside the line
    drive(fleet, 0.5)
    events = [e for e in fleet.drain_events() if e.kind == "deactivation"]
    assert events and events[0].reason == "takeover_distance"
    assert fleet.mode[0] == Mode.STOP


@firmware
def test_S7_reference_beyond_the_limits_deactivates(fw):
    """spec: 1.5 x the specification's limits; cpm_lab: the firmware's plausibility limits (20 m/s^2)."""
    fleet = fleet_of(fw)
    a = 10.0 if fw == "spec" else 30.0
    tt = np.arange(0, 3.01, 0.2)
    v = 0.2 + a * np.clip(tt - 1.0, 0, None)
    x = np.concatenate([[0], np.cumsum(np.diff(tt) * (v[1:] + v[:-1]) / 2)])
    pv = np.stack([x, 0 * x, v, 0 * x], -1)
    t = S + (tt * S).astype(np.int64)
    fleet.send(m.trajectory_command(CAR, t, pv, S))
    fleet.tick()
    events = [e for e in fleet.drain_events() if e.kind == "deactivation"]
    assert events and events[0].reason == "acceleration_limit"
    assert fleet.mode[0] == Mode.STOP


@firmware
def test_S7_cpm_lab_lets_through_what_only_the_spec_margin_refuses(fw):
    """An 8 m/s^2 reference: beyond the specification's 1.5 x margin, within the firmware's 20 m/s^2."""
    fleet = fleet_of(fw)
    tt = np.arange(0, 3.01, 0.2)
    v = 0.2 + 8.0 * np.clip(tt - 1.0, 0, None)
    x = np.concatenate([[0], np.cumsum(np.diff(tt) * (v[1:] + v[:-1]) / 2)])
    fleet.send(m.trajectory_command(CAR, S + (tt * S).astype(np.int64), np.stack([x, 0 * x, v, 0 * x], -1), S))
    fleet.tick()
    deactivated = any(e.kind == "deactivation" for e in fleet.drain_events())
    assert deactivated == (fw == "spec")


# --- the reference, section 3 ---------------------------------------------------------

@firmware
def test_R1_highest_create_stamp_among_released_wins(fw):
    stack = stack_of(fw)
    a = m.VehicleCommandDirect(CAR, m.header(S, S + 500 * MS), 0.9, 0.0)  # created first, valid later
    b = m.VehicleCommandDirect(CAR, m.header(S + 100 * MS), 0.2, 0.0)  # created later, valid at once
    stack.receive(a, S)
    stack.receive(b, S + 100 * MS)
    f, _, _ = step_once(stack, S + 100 * MS)
    assert f[0] == 0.2
    f, _, mode = step_once(stack, S + 500 * MS)
    assert mode[0] == Mode.DIRECT and f[0] == 0.2, "a sample created earlier overrode a newer one"
    assert [e.reason for e in stack.drain_events()] == ["direct:stale"]


@firmware
def test_R1_usable_while_younger_than_1s(fw):
    stack = stack_of(fw)
    stack.receive(m.VehicleCommandDirect(CAR, m.header(S), 0.3, 0.0), S)
    assert step_once(stack, S + 999 * MS)[2][0] == Mode.DIRECT
    assert step_once(stack, S + 1000 * MS)[2][0] == Mode.STOP


@firmware
def test_R1_an_expired_sample_gives_way_to_an_older_created_valid_one(fw):
    stack = stack_of(fw)
    stack.receive(m.VehicleCommandDirect(CAR, m.header(2 * S), 0.5, 0.0), 2 * S)
    late = m.VehicleCommandDirect(CAR, m.header(2 * S - 10 * MS, 3 * S + 500 * MS), 0.1, 0.0)
    stack.receive(late, 2 * S)
    f, _, mode = step_once(stack, 3 * S + 500 * MS)  # the first expired at 3 s
    assert mode[0] == Mode.DIRECT and f[0] == 0.1


@firmware
def test_R2_no_usable_command_stops(fw):
    f, s, mode = step_once(stack_of(fw), S, v=0.6)
    assert mode[0] == Mode.STOP and s[0] == 0.0 and f[0] == pytest.approx(-0.3)


@firmware
@settings(max_examples=30, deadline=None)
@given(v=st.floats(-5.0, 5.0))
def test_R3_stop_brakes_actively_and_the_deadband(fw, v):
    f, s, _ = step_once(stack_of(fw), S, v=v)
    expected = min(1.0, max(-1.0, -0.5 * v))
    if fw == "cpm_lab" and abs(expected) <= 0.05:
        expected = 0.0  # inside the deadband the motor brakes
    assert f[0] == pytest.approx(expected) and s[0] == 0.0


@firmware
def test_R3_deadband_small_throttle_brakes_under_cpm_lab(fw):
    stack = stack_of(fw)
    stack.receive(m.VehicleCommandDirect(CAR, m.header(S), 0.04, 0.0), S)
    f, _, _ = step_once(stack, S)
    assert f[0] == (0.0 if fw == "cpm_lab" else 0.04)


@firmware
@settings(max_examples=40, deadline=None)
@given(state=st.lists(st.floats(allow_nan=True, allow_infinity=True), min_size=5, max_size=5),
       kind=st.sampled_from(["none", "trajectory", "path", "speed"]))
def test_R4_outputs_always_finite_and_in_range(fw, state, kind):
    stack = stack_of(fw)
    if kind == "trajectory":
        t, pv = straight(S, speed=0.5, duration_s=3.0)
        stack.receive(m.trajectory_command(CAR, t, pv, S), S)
    elif kind == "path":
        pts = [m.PathPoint(m.Pose2D(0.1 * i, 0.0, 0.0), 0.1 * i) for i in range(20)]
        stack.receive(m.VehicleCommandPathTracking(CAR, m.header(S), pts, 0.5), S)
    elif kind == "speed":
        stack.receive(m.VehicleCommandSpeedCurvature(CAR, m.header(S), 0.5, 1.0), S)
    x, y, yaw, v, volt = state
    f, s, mode = step_once(stack, S + 100 * MS, x, y, yaw, v, 0, volt)
    assert np.isfinite(f).all() and np.isfinite(s).all() and abs(f[0]) <= 1 and abs(s[0]) <= 1
    if not all(math.isfinite(z) for z in state):
        assert mode[0] == Mode.STOP
        assert [e.reason for e in stack.drain_events()] == ["state_not_finite"]


@firmware
def test_R4_wire_direct_out_of_range_clamped_by_cpm_lab_refused_by_spec(fw):
    fleet = driving(fw)
    msg = m.VehicleCommandDirect(CAR, m.header(fleet.t_ns), 0.5, 0.0)
    msg.motor_throttle = 1.7  # as deserialised from the wire: no construction check
    if fw == "cpm_lab":
        fleet.send(msg)
        fleet.tick()
        assert fleet.mode[0] == Mode.DIRECT and fleet.throttle[0] == 1.0
    else:
        with pytest.raises(CommandRejected, match="out_of_range"):
            fleet.send(msg)
        fleet.tick()
        assert fleet.mode[0] == Mode.TRAJECTORY


@firmware
def test_R5_stale_position_fix_stops_the_trajectory_after_3s(fw):
    fleet = driving(fw)
    fleet.positioning.blind[:] = True
    drive(fleet, 3.5)
    events = [e for e in fleet.drain_events() if e.kind == "deactivation"]
    assert [e.reason for e in events] == ["position_stale"]
    assert fleet.mode[0] == Mode.STOP


@firmware
def test_R6_without_commands_the_car_brakes_and_centres(fw):
    fleet = driving(fw)
    drive(fleet, 1.5, resend=False)
    assert fleet.mode[0] == Mode.STOP and fleet.servo[0] == 0.0 and abs(fleet.dynamics.v[0]) < 0.05


@firmware
def test_R7_merge_or_newest_message_only(fw):
    """spec: points arrive in any order and merge by time; cpm_lab: only the newest, ordered message."""
    fleet = fleet_of(fw)
    t, pv = straight(S, speed=0.5, duration_s=4.0)
    order = np.random.default_rng(3).permutation(t.size)
    msg = m.trajectory_command(CAR, t[order], pv[order], S)
    if fw == "spec":
        fleet.send(msg)
        fleet.run_for(500 * MS)
        assert fleet.mode[0] == Mode.TRAJECTORY and fleet.dynamics.x[0] > 0.05
    else:
        with pytest.raises(CommandRejected, match="not_time_ordered"):
            fleet.send(msg)
        fleet.run_for(500 * MS)
        assert fleet.mode[0] == Mode.STOP


@firmware
def test_R7_a_later_message_extends_or_replaces(fw):
    """Two messages: the first covering 0..1 s, the second 1..3 s. spec merges them (the car drives
    across 1 s on the joined spline); cpm_lab keeps the newest only: the second has no point at or
    before now until 1 s, so the car stops until then, and drives on after."""
    fleet = fleet_of(fw)
    t, pv = straight(S, speed=0.3, duration_s=3.0)
    fleet.send(m.trajectory_command(CAR, t[:6], pv[:6], S))
    fleet.run_for(200 * MS)
    fleet.send(m.trajectory_command(CAR, t[5:], pv[5:], fleet.t_ns))
    fleet.tick()
    assert fleet.mode[0] == (Mode.TRAJECTORY if fw == "spec" else Mode.STOP)
    fleet.run_for(900 * MS)  # now 1.12 s: the second message holds a point at or before now
    assert fleet.mode[0] == Mode.TRAJECTORY


@firmware
def test_R7_no_segment_brakes_and_stops(fw):
    fleet = driving(fw)
    t = fleet.t_ns
    fleet.send(m.trajectory_command(CAR, np.array([t + 5 * S, t + 6 * S]), LINE[1][:2], t))
    drive(fleet, 1.5, resend=False)
    assert fleet.mode[0] == Mode.STOP and abs(fleet.dynamics.v[0]) < 0.05


# --- sample choice, refusals, non-finite state, leniency, events --------------------------------------------------------

@firmware
def test_item1_late_copy_with_old_valid_after_does_not_replace_a_fresh_sample(fw):
    """A copy created before the sample in force, valid 900 ms ago, arrives late: it is discarded, so the
    car does not stop at +100 ms (as it would on the copy's age) but drives on the fresh sample."""
    stack = stack_of(fw)
    stack.receive(m.VehicleCommandSpeedCurvature(CAR, m.header(2 * S), 0.5, 0.0), 2 * S)
    late = m.VehicleCommandSpeedCurvature(CAR, m.header(2 * S - 950 * MS, 2 * S - 900 * MS), 0.5, 0.0)
    with pytest.raises(CommandRejected, match="stale"):
        stack.receive(late, 2 * S)
    assert step_once(stack, 2 * S + 500 * MS)[2][0] == Mode.SPEED_CURVATURE
    assert step_once(stack, 2 * S + 990 * MS)[2][0] == Mode.SPEED_CURVATURE


@firmware
def test_item1_stale_duplicate_trajectory_does_not_stop_a_driving_car(fw):
    fleet = fleet_of(fw)
    drive(fleet, 1.0)
    t0 = fleet.t_ns - 200 * MS
    old = m.trajectory_command(CAR, *refs.window(*LINE, t0 - 800 * MS, 1600 * MS), t0 - 800 * MS)
    drive(fleet, 1.0)
    with pytest.raises(CommandRejected, match="stale"):
        fleet.send(old)
    for _ in range(10):
        fleet.tick()
        assert fleet.mode[0] == Mode.TRAJECTORY


HOSTILE = ["nan", "inf", "empty", "valid_after_2_63", "valid_after_uint64_max", "same_t_twice", "direct_out_of_range"]


def _hostile(case, t):
    tw, pw = refs.window(*LINE, t, 1600 * MS)
    msg = m.trajectory_command(CAR, tw, pw, t)
    if case == "nan":
        msg.trajectory_points[2].px = math.nan
    elif case == "inf":
        msg.trajectory_points[3].vy = math.inf
    elif case == "empty":
        msg.trajectory_points = []
    elif case == "valid_after_2_63":
        msg.header = m.header(t, 2**63)
    elif case == "valid_after_uint64_max":
        msg.header = m.header(t, m.UINT64_MAX)
    elif case == "same_t_twice":
        msg.trajectory_points[4].t = m.TimeStamp(msg.trajectory_points[3].t.nanoseconds)
    else:
        msg = m.VehicleCommandDirect(CAR, m.header(t), 0.0, 0.0)
        msg.steering_servo = -3.0
    return msg


@firmware
@pytest.mark.parametrize("case", HOSTILE)
def test_item2_a_refused_message_changes_nothing(fw, case):
    fleet = driving(fw)
    msg = _hostile(case, fleet.t_ns)
    if fw == "cpm_lab" and case == "direct_out_of_range":
        fleet.send(msg)  # the firmware clamps what arrives (R4)
        fleet.tick()
        assert fleet.mode[0] == Mode.DIRECT and fleet.servo[0] == -1.0
        return
    with pytest.raises(CommandRejected):
        fleet.send(msg)
    for _ in range(10):
        fleet.tick()
        assert fleet.mode[0] == Mode.TRAJECTORY
    drive(fleet, 1.0)
    assert fleet.mode[0] == Mode.TRAJECTORY and fleet.dynamics.v[0] > 0.5
    events = fleet.drain_events()
    assert len(events) == 1 and events[0].kind == "rejected", events


@firmware
@pytest.mark.parametrize("kind", ["stop", "trajectory", "path"])
def test_item3_nan_state_gives_finite_outputs_and_a_named_stop(fw, kind):
    stack = stack_of(fw)
    if kind == "trajectory":
        t, pv = straight(S, speed=0.5, duration_s=3.0)
        stack.receive(m.trajectory_command(CAR, t, pv, S), S)
    elif kind == "path":
        pts = [m.PathPoint(m.Pose2D(0.1 * i, 0.0, 0.0), 0.1 * i) for i in range(20)]
        stack.receive(m.VehicleCommandPathTracking(CAR, m.header(S), pts, 0.5), S)
    step_once(stack, S, 0.0, 0.0, 0.0, 0.3)
    for tick in range(1, 6):
        f, s, mode = step_once(stack, S + tick * 20 * MS, math.nan, 0.0, math.nan, math.nan)
        assert np.isfinite(f).all() and np.isfinite(s).all() and mode[0] == Mode.STOP
    assert [(e.kind, e.reason) for e in stack.drain_events()] == [("stopped", "state_not_finite")]
    assert stack.event_repeats() == {(CAR, "stopped", "state_not_finite"): 4}


@firmware
@pytest.mark.parametrize("case", ["future_only", "reversed", "one_point", "short_coverage"])
def test_item4_what_the_firmware_refuses(fw, case):
    """spec drives on these (merge semantics); cpm_lab stops on them, as the lab's MPC does, or refuses
    the reversed one (which then changes nothing)."""
    fleet = driving(fw)
    t = fleet.t_ns
    tw, pw = refs.window(*LINE, t, 1600 * MS)
    if case == "future_only":
        tw, pw = tw[1:], pw[1:]
    elif case == "reversed":
        tw, pw = tw[::-1], pw[::-1]
    elif case == "one_point":
        tw, pw = tw[:1], pw[:1]
    else:  # about 100 ms of coverage: the newest past point and one 100 ms on
        tw = np.array([tw[0], t + 100 * MS])
        pw = np.stack([pw[0], pw[0] + [0.08, 0, 0, 0]])
    rejected = False
    try:
        fleet.send(m.trajectory_command(CAR, tw, pw, t))
    except CommandRejected:
        rejected = True
    for _ in range(10):
        fleet.tick()
    if fw == "spec":
        assert not rejected and fleet.mode[0] == Mode.TRAJECTORY
    elif case == "reversed":  # refused: like every refused message it changes nothing (item 2)
        assert rejected and fleet.mode[0] == Mode.TRAJECTORY
        assert [e.reason for e in fleet.drain_events()] == ["trajectory:not_time_ordered"]
    else:  # taken as the newest message, which cannot drive: the car stops, saying why
        assert not rejected and fleet.mode[0] == Mode.STOP
        assert [e.reason for e in fleet.drain_events()] == ["trajectory_coverage"]
    # the sender's check flags the same messages for cpm_lab
    assert check_cpm_lab(tw, pw, t, hold_ns=0)


@firmware
def test_item4_sender_check_passes_what_the_firmware_takes(fw):
    t = 5 * S
    tw, pw = refs.window(*LINE, t, 1600 * MS)
    assert check_cpm_lab(tw, pw, t, hold_ns=200 * MS) == []
    assert check_trajectory(tw, pw, send_time_ns=t, firmware=fw, hold_ns=200 * MS) == []


@firmware
def test_item5_resent_messages_raise_a_deactivation_once(fw):
    fleet = fleet_of(fw)
    fleet.place([CAR], 0.0, 0.8, 0.0)  # take-over too far: every resend would re-raise it
    drive(fleet, 2.0)
    events = fleet.drain_events()
    assert [e.reason for e in events] == ["takeover_distance"]
    assert fleet.stack.event_repeats()[(CAR, "deactivation", "takeover_distance")] >= 5
    fleet.stack.new_episode()
    drive(fleet, 0.4)
    assert [e.reason for e in fleet.drain_events()] == ["takeover_distance"]


@firmware
def test_item5_position_stale_raised_once(fw):
    fleet = driving(fw)
    fleet.positioning.blind[:] = True
    drive(fleet, 6.0)
    assert [e.reason for e in fleet.drain_events()] == ["position_stale"]


@firmware
def test_item5_the_trajectory_store_reports_what_it_drops(fw):
    fleet = fleet_of(fw, trajectory_capacity=16)
    t, pv = straight(S, speed=0.5, duration_s=6.0)  # 31 points
    fleet.send(m.trajectory_command(CAR, t, pv, S))
    events = fleet.drain_events()
    assert [(e.kind, e.reason) for e in events] == [("dropped", "trajectory:capacity")]
    assert events[0].value == 15


@firmware
def test_item5_future_samples_are_bounded_and_drops_reported(fw):
    stack = CommandStack([CAR], config=firmware_config(fw, StackConfig(max_pending=5)))
    for k in range(8):
        stack.receive(m.VehicleCommandDirect(CAR, m.header(S + k, 2 * S + k), 0.1, 0.0), S)
    assert len(stack._pending) == 5
    assert [(e.kind, e.reason) for e in stack.drain_events()] == [("dropped", "direct:pending_full")]
    assert stack.event_repeats() == {(CAR, "dropped", "direct:pending_full"): 2}
