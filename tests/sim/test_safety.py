"""The safety monitor on its own: collisions counted once per overlap, segments beyond the limits
reported once, the fleet's events counted; and the run statistics made of the counts."""

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from cpm_traffic.sim.collisions import CAR_LENGTH, CAR_WIDTH
from cpm_traffic.sim.safety import SafetyMonitor
from cpm_traffic.sim.statistics import RunStatistics
from cpm_traffic.vehicle.command_stack import StackEvent
from cpm_traffic.vehicle.fleet_interface import FleetPoses

IDS = np.array([4, 9], dtype=np.int64)


class Events:
    def __init__(self):
        self.rows = []

    def record_event(self, t, vid, kind, value, detail):
        self.rows.append((t, vid, kind, value, detail))


def monitor():
    stats = RunStatistics()
    return SafetyMonitor(None, IDS, stats, history=3), stats  # (no background: SUMO's world is not read)


def two_cars(x0, y0, yaw, along, across):
    """Car 1 at an offset (along, across) in car 0's frame, same heading."""
    c, s = math.cos(yaw), math.sin(yaw)
    x = np.array([x0, x0 + along * c - across * s])
    y = np.array([y0, y0 + along * s + across * c])
    return FleetPoses(x, y, np.full(2, yaw), np.zeros(2), np.zeros(2))


coord = st.floats(-5, 5)
heading = st.floats(-math.pi, math.pi)


@settings(max_examples=60, deadline=None)
@given(coord, coord, heading, st.floats(-0.9, 0.9), st.floats(-0.9, 0.9), st.integers(1, 5))
def test_two_overlapping_boxes_are_one_collision_while_they_overlap(x0, y0, yaw, fa, fw, ticks):
    safety, stats = monitor()
    rec = Events()
    overlapping = two_cars(x0, y0, yaw, fa * CAR_LENGTH, fw * CAR_WIDTH)
    for k in range(ticks):
        safety.check_collisions(overlapping, rec, 1000 + k)
    assert stats.counts["collisions"] == 1 and stats.counts["background_collisions"] == 0
    assert rec.rows == [(1000, 4, "collision", 9.0, "cars 4 and 9 overlap")]
    assert safety.last_pairs == {(0, 1)}
    safety.check_collisions(two_cars(x0, y0, yaw, 3 * CAR_LENGTH, 0.0), rec, 2000)  # apart
    assert not safety.last_pairs
    safety.check_collisions(overlapping, rec, 3000)  # together again: a new collision
    assert stats.counts["collisions"] == 2 and rec.rows[-1][0] == 3000


@settings(max_examples=60, deadline=None)
@given(coord, coord, heading, st.floats(1.05, 10.0), st.floats(-3, 3))
def test_boxes_apart_are_no_collision(x0, y0, yaw, fa, fw):
    safety, stats = monitor()
    safety.check_collisions(two_cars(x0, y0, yaw, fa * CAR_LENGTH, fw * CAR_WIDTH), None, 0)
    assert stats.counts["collisions"] == 0 and not safety.last_pairs


def window(bend: float, n_points: int = 8, period_ns: int = 200_000_000, speed: float = 1.0):
    """Points along x at ``speed`` for both cars; the last point of car 1 is put ``bend`` m sideways."""
    t = np.arange(n_points, dtype=np.int64) * period_ns
    pts = np.zeros((n_points, 2, 4))
    pts[:, :, 0] = (t * 1e-9 * speed)[:, None]
    pts[:, 1, 1] = 1.0
    pts[:, :, 2] = speed
    pts[-1, 1, 1] += bend
    return t, pts


def test_a_segment_beyond_the_curvature_limit_is_reported_once():
    safety, stats = monitor()
    rec = Events()
    t_w, pts = window(0.0)
    live = np.ones(2, dtype=bool)
    safety.check_message(0, t_w, pts, rec, live)
    assert stats.counts["limit_violations"] == 0 and stats.counts["max_curvature"] < 1e-9
    assert stats.counts["min_spacing_ms"] == stats.counts["max_spacing_ms"] == 200.0
    assert stats.counts["min_lead_ms"] == 1400.0
    t_w, pts = window(0.1)  # a 10 cm sideways jump over a 20 cm segment: far beyond 3/m
    for _ in range(3):  # the same window sent again: the segment is reported once
        safety.check_message(0, t_w, pts, rec, live)
    assert stats.counts["limit_violations"] == 1 and stats.counts["max_curvature"] > 3.0
    (t, vid, kind, value, detail), = rec.rows
    assert (t, vid, kind) == (int(t_w[-2]), 9, "limit_violation") and value > 1.0 and "limit 3" in detail
    safety.check_message(0, t_w, pts, rec, np.array([True, False]))  # not sent to car 9: not its fault
    assert stats.counts["limit_violations"] == 1


def test_the_fleets_events_are_counted_by_kind():
    safety, stats = monitor()
    rec = Events()
    events = [StackEvent(5, 4, "deactivation", "curvature_limit", 3.2, 3.0, "too tight"),
              StackEvent(6, 9, "rejected", "stale", 0.0, 0.0, "too old"),
              StackEvent(7, 9, "deactivation", "tracking_error", 0.6, 0.5, "off")]
    safety.count_events(events, rec)
    assert stats.counts["deactivations"] == 2 and stats.counts["rejected"] == 1
    assert rec.rows[0] == (5, 4, "deactivation", 3.2, "curvature_limit: too tight")
    assert stats.violations() == ["2 trajectory controller deactivations"]


@settings(max_examples=50, deadline=None)
@given(st.lists(st.lists(st.one_of(st.floats(0, 1), st.just(math.nan)), min_size=2, max_size=2), min_size=1,
                max_size=20))
def test_tracking_error_mean_and_max_skip_cars_not_following(rows):
    stats = RunStatistics()
    for r in rows:
        stats.add_tracking_error(np.array(r))
    flat = np.array(rows, dtype=float).ravel()
    live = stats.live_summary(FleetPoses(*(np.zeros(2),) * 4, np.array([1.0, 3.0])))
    if np.isnan(flat).all():
        assert live["tracking_error_mean"] is None and live["tracking_error_max"] == 0.0
    else:
        assert math.isclose(live["tracking_error_mean"], float(np.nanmean(flat)), rel_tol=1e-9, abs_tol=1e-12)
        assert live["tracking_error_max"] == float(np.nanmax(flat))
    assert live["distance_per_car_min"] == 1.0 and live["distance_per_car_mean"] == 2.0 and live["cars"] == 2
    assert live["min_lead_ms"] is None and stats.violations() == []


@settings(max_examples=80, deadline=None)
@given(st.integers(1, 300), st.floats(0.0, 0.5), st.integers(0, 2**32 - 1))
def test_tracking_error_sums_are_numpys_sums_of_the_cars_following(n, nan_share, seed):
    """Sum, count and maximum are those of numpy's reductions over the non-NaN errors, bit for bit
    (with and without cars not following; sizes through numpy's pairwise-summation blocks)."""
    rng = np.random.default_rng(seed)
    stats = RunStatistics()
    want_sum, want_n, want_max = 0.0, 0, 0.0
    for _ in range(3):
        err = rng.exponential(0.01, n)
        err[rng.random(n) < nan_share] = math.nan
        stats.add_tracking_error(err)
        kept = err[~np.isnan(err)]
        if kept.size:
            want_sum += float(kept.sum())
            want_n += kept.size
            want_max = max(want_max, float(kept.max()))
    c = stats.counts
    assert (c["tracking_error_sum"], c["tracking_error_n"], c["tracking_error_max"]) == (want_sum, want_n, want_max)


def test_background_history_holds_centres_and_an_empty_entry_without_background():
    """Each SUMO step's background boxes (centres from SUMO's front bumpers) go into the history;
    a step without background vehicles leaves an empty entry; a car overlapping a recorded
    background box is a background collision."""
    from types import SimpleNamespace

    from cpm_traffic.traffic.provider import empty_arrays

    bg = empty_arrays(1)
    bg.x[:], bg.y[:], bg.angle[:] = 1.0 + CAR_LENGTH / 2, 2.0, 90.0  # heading +x, front bumper ahead of (1, 2)
    world = SimpleNamespace(background_state=empty_arrays(0), controlled_type=SimpleNamespace(length=CAR_LENGTH),
                            background=["bg0"])
    stats = RunStatistics()
    m = SafetyMonitor(world, IDS, stats, history=2)
    m.record_background()
    assert all(a.shape == (0,) for a in m.bg_history[-1])
    world.background_state = bg
    m.record_background()
    m.record_background()
    x, y, yaw = m.bg_history[0]
    assert np.allclose([x[0], y[0], yaw[0]], [1.0, 2.0, 0.0], atol=1e-12)
    m.check_collisions(FleetPoses(np.array([1.05, 5.0]), np.array([2.0, 5.0]), np.zeros(2), np.zeros(2), np.zeros(2)),
                       None, 0)
    assert stats.counts["background_collisions"] == 1 and stats.counts["collisions"] == 0


def test_background_boxes_are_those_of_the_oldest_entry_at_every_check():
    """The boxes of a history entry serve the checks until the next SUMO step's entry: a
    background vehicle that moved on is checked where it is now, not where the last check saw it."""
    from types import SimpleNamespace

    from cpm_traffic.traffic.provider import empty_arrays

    bg = empty_arrays(1)
    bg.x[:], bg.y[:], bg.angle[:] = 1.0 + CAR_LENGTH / 2, 2.0, 90.0  # centre (1, 2), heading +x
    world = SimpleNamespace(background_state=bg, controlled_type=SimpleNamespace(length=CAR_LENGTH),
                            background=["bg0"])
    stats = RunStatistics()
    m = SafetyMonitor(world, IDS, stats, history=1)
    m.record_background()

    def check(x):
        m.check_collisions(FleetPoses(np.array([x, 9.0]), np.array([2.0, 9.0]), np.zeros(2), np.zeros(2),
                                      np.zeros(2)), None, 0)

    check(1.05)
    check(1.05)
    assert stats.counts["background_collisions"] == 1
    moved = empty_arrays(1)
    moved.x[:], moved.y[:], moved.angle[:] = 3.0 + CAR_LENGTH / 2, 2.0, 90.0  # now at (3, 2)
    world.background_state = moved
    m.record_background()
    check(1.05)  # where it was: apart now
    assert not m.last_pairs
    check(3.05)
    assert stats.counts["background_collisions"] == 2


def test_a_car_whose_newest_segment_the_cpm_lab_firmware_would_refuse_is_one_refusal():
    """One bad segment among those a message can still reshape makes the car's message one the
    lab's MPC refuses (curvature >= 50/m); the straight car's is not."""
    safety, stats = monitor()
    t_w, pts = window(0.5)
    safety.check_message(0, t_w, pts, None, np.ones(2, dtype=bool))
    assert stats.counts["max_curvature"] >= 50.0
    assert stats.counts["cpm_lab_refusals"] == 1
