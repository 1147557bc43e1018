"""Planner pieces in closed form: lane-context geometry and the shaping of slow motion."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cpm_traffic.trajectory.shaping import REST_SPEED, PlanBuffer
from cpm_traffic.planning.geometry import LaneGeometry
from cpm_traffic.planning.agent import PlannerConfig
from cpm_traffic.trajectory.checks import max_acceleration, max_curvature, segment_maxima

S = 1_000_000_000


def arc(center, radius, a0, a1, n):
    a = np.linspace(a0, a1, n)
    return np.stack([center[0] + radius * np.cos(a), center[1] + radius * np.sin(a)], -1)


def three_lanes(radius=0.5, n_arc=8):
    """A straight lane, a left quarter turn of ``radius`` (a coarse polyline), another straight lane."""
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    b = arc((1.0, radius), radius, -math.pi / 2, 0.0, n_arc)
    c = np.array([[1.0 + radius, radius], [1.0 + radius, radius + 1.0]])
    shapes = {"a": a, "b": b, "c": c}
    lengths = {k: float(np.hypot(*np.diff(v, axis=0).T).sum()) for k, v in shapes.items()}
    return shapes, lengths, {"a": ["b"], "b": ["c"]}


def test_lanes_meet_with_the_same_position_and_heading():
    shapes, lengths, succ = three_lanes()
    g = LaneGeometry(shapes, lengths, succ, sigma=0.03)
    ea, eb, ec = g.entry((None, None, "a", "b", "c")), g.entry((None, "a", "b", "c", None)), g.entry(("a", "b", "c", None, None))
    z = np.zeros(1)
    for e1, l1, e2 in ((ea, "a", eb), (eb, "b", ec)):
        p1, t1, _ = g.locate(np.array([e1]), np.array([lengths[l1]]), z)
        p2, t2, _ = g.locate(np.array([e2]), z, z)
        assert np.hypot(*(p1 - p2)[0]) < 1e-3
        assert abs(math.atan2(t1[0, 1], t1[0, 0]) - math.atan2(t2[0, 1], t2[0, 0])) < 0.01


def test_smoothing_keeps_the_lane_and_its_curvature():
    shapes, lengths, succ = three_lanes(radius=0.5, n_arc=8)
    g = LaneGeometry(shapes, lengths, succ, sigma=0.03)
    eb = g.entry((None, "a", "b", "c", None))
    assert g.deviation(eb) < 0.01
    kappa = g.entry_curvature(eb)
    # a coarse 8-point polyline of a 0.5 m arc: the smoothed curvature stays near 2/m
    assert np.abs(kappa).max() < 2.0 * 1.35
    assert np.median(np.abs(kappa[len(kappa) // 4 : -len(kappa) // 4])) == pytest.approx(2.0, rel=0.15)


def test_points_refer_to_the_car_centre_behind_the_front():
    shapes, lengths, succ = three_lanes()
    g = LaneGeometry(shapes, lengths, succ, sigma=0.0)
    e = g.entry((None, None, "a", "b", "c"))
    front, _, _ = g.locate(np.array([e]), np.array([0.6]), np.zeros(1))
    centre, _, _ = g.locate(np.array([e]), np.array([0.6]), np.zeros(1), behind=0.11)
    assert front[0] == pytest.approx([0.6, 0.0]) and centre[0] == pytest.approx([0.49, 0.0])


@settings(max_examples=40, deadline=None)
@given(back=st.floats(0.001, 0.2), stub=st.floats(0.0001, 0.02))
def test_a_point_behind_a_junction_stub_lies_on_the_lane_before_it(back, stub):
    """SUMO gives a junction lane at least 0.1 m (lab-scale nets give their stubs the shape's
    length, at least 1 mm): a stub whose line is shorter than its SUMO length. A point ``back`` m
    before it (a car's centre with its front just past the stub) is on the lane before, as far
    from the stub's start as on that lane, at its speed, whatever the stub's ratio."""
    a = np.array([[0.0, 0.0], [1.0, 0.0]])
    s_ = np.array([[1.0, 0.0], [1.0 + stub, 0.0]])
    b = np.array([[1.0 + stub, 0.0], [2.0, 0.0]])
    shapes = {"a": a, "s": s_, "b": b}
    lengths = {"a": 1.0, "s": max(0.001, 5 * stub), "b": 1.0 - stub}  # SUMO's stub longer than its line
    g = LaneGeometry(shapes, lengths, {"a": ["s"], "s": ["b"]}, sigma=0.0)
    on_stub = g.entry((None, "a", "s", "b", None))
    on_a = g.entry((None, None, "a", "s", "b"))
    p_stub, _, _, rate_stub = g.locate(np.array([on_stub]), np.array([-back]), np.zeros(1), with_rate=True)
    p_a, _, _, rate_a = g.locate(np.array([on_a]), np.array([1.0 - back]), np.zeros(1), with_rate=True)
    assert np.hypot(*(p_stub - p_a)[0]) < 1e-6
    assert rate_stub[0] == pytest.approx(rate_a[0], abs=1e-6)  # (a car's speed along its points there)


def drive(radius, accel, decel, vmax, t_total=8.0, dt=0.2):
    """A car on a circle deciding its acceleration once per period, as SUMO does with its
    action step equal to the trajectory period: rest, accelerate, cruise, brake to rest.
    Speed is piecewise linear between knots (ballistic), so each segment is exactly quadratic."""
    t = np.arange(0.0, t_total + 1e-9, dt)
    v = np.zeros_like(t)
    s = np.zeros_like(t)
    for k in range(1, t.size):
        target = v[k - 1] + (accel if t[k - 1] < t_total / 2 else -decel) * dt if t[k - 1] >= 0.4 else 0.0
        v[k] = min(vmax, max(0.0, target))
        s[k] = s[k - 1] + 0.5 * (v[k - 1] + v[k]) * dt
    ang = s / radius
    p = np.stack([radius * np.sin(ang), radius - radius * np.cos(ang)], -1)
    tangent = np.stack([np.cos(ang), np.sin(ang)], -1)
    return t, np.concatenate([p, tangent * v[:, None]], 1)


def shaped(t, pts):
    buf = PlanBuffer(1, capacity=1000)
    for k in range(t.size):
        buf.append(int(round(t[k] * S)), pts[k][None])
    return buf.t_ns, buf.points[:, 0]


@settings(max_examples=40, deadline=None)
@given(radius=st.floats(0.35, 3.0), accel=st.floats(0.3, 1.5), decel=st.floats(0.5, 2.5), vmax=st.floats(0.3, 1.2))
def test_starting_and_stopping_on_curves_stay_near_the_path_curvature(radius, accel, decel, vmax):
    t, pts = drive(radius, accel, decel, vmax)
    raw_k, _ = max_curvature((t * S).astype(np.int64), pts)
    t_ns, pv = shaped(t, pts)
    k, _ = max_curvature(t_ns, pv)
    a, _ = max_acceleration(t_ns, pv)
    assert raw_k > 3.0 / radius  # unshaped, starting from rest on a curve spikes
    # measured worst: 1.2 x the path's curvature with the cars' normal braking (<= 1.2 m/s^2,
    # the SUMO type's decel); 1.75 x braking harder (up to SUMO's emergency decel and beyond)
    assert k <= (1.25 if decel <= 1.2 else 1.8) / radius + 0.02
    assert a < 5.0
    # rest points have zero velocity; nothing moved more than a few millimetres off the circle
    slow = np.hypot(pts[:, 2], pts[:, 3]) < REST_SPEED
    assert (pv[slow, 2:] == 0).all()
    off = np.abs(np.hypot(pv[:, 0], pv[:, 1] - radius) - radius)
    assert off.max() < 0.006


def test_window_is_the_newest_past_point_and_everything_after():
    buf = PlanBuffer(2, capacity=20, shape_slow=False)
    for k in range(10):
        buf.append(k * 200_000_000, np.full((2, 4), float(k)))
    first, last = buf.window(1_000_000_001, max_points=100)
    assert buf.t_ns[first] == 1_000_000_000 and last == 10
    first, last = buf.window(1_000_000_000, max_points=3)
    assert (first, last) == (5, 8)


@pytest.mark.parametrize("period_ms, lead_ms", [(50, 1600), (500, 2000), (200, 1100)])
def test_planner_config_rejects_what_breaks_the_specification(period_ms, lead_ms):
    with pytest.raises(ValueError, match="period|lead"):
        PlannerConfig(period_ns=period_ms * 1_000_000, lead_ns=lead_ms * 1_000_000)


def test_segment_maxima_matches_closed_forms():
    # constant velocity straight line: zero curvature and acceleration
    k, a = segment_maxima(np.zeros((1, 2)), np.array([[1.0, 0]]), np.array([[0.2, 0]]), np.array([[1.0, 0]]), np.array([0.2]))
    assert k[0] == pytest.approx(0.0, abs=1e-9) and a[0] == pytest.approx(0.0, abs=1e-9)
    # uniform acceleration from 0 to 1 m/s in 1 s along x: a = 1 m/s^2 everywhere
    k, a = segment_maxima(np.zeros((1, 2)), np.zeros((1, 2)), np.array([[0.5, 0]]), np.array([[1.0, 0]]), np.array([1.0]))
    assert a[0] == pytest.approx(1.0)


def _segments(t_ns, pv):
    dt = np.diff(t_ns) / S
    return segment_maxima(pv[:-1, :2], pv[:-1, 2:], pv[1:, :2], pv[1:, 2:], dt)


def test_a_stop_sharper_than_a_cubic_allows_is_reshaped_within_the_acceleration_limit():
    # SUMO's own speeds (measured on the lab map): 0.72 -> 0.48 -> 0 m/s, the last 0.2 s covering
    # 6.9 cm. A cubic ending at rest over that distance needs 5.5 m/s^2, so the knot at 0.48 m/s
    # (not yet sent) is the one to change.
    t = np.arange(5) * 0.2
    x = np.array([0.0, 0.12, 0.189, 0.189, 0.189])
    v = np.array([0.72, 0.48, 0.0, 0.0, 0.0])
    pts = np.stack([x, np.zeros(5), v, np.zeros(5)], 1)
    raw = _segments((t * S).astype(np.int64), pts)[1]
    assert raw.max() > 5.0
    t_ns, pv = shaped(t, pts)
    k, a = _segments(t_ns, pv)
    assert a.max() < 5.0 and k.max() < 1e-6
    assert np.allclose(pv[:, 1], 0.0) and np.allclose(pv[2:, :2], pv[2, :2])  # stops on the line, stays
    assert abs(pv[2, 0] - 0.189) < 0.005  # where SUMO stopped, within millimetres


@settings(max_examples=80, deadline=None)
@given(turn=st.lists(st.floats(-0.5, 0.5), min_size=3, max_size=3),
       speed=st.lists(st.floats(0.12, 1.0), min_size=3, max_size=3), stop=st.booleans(), start=st.booleans())
def test_the_knot_search_never_leaves_its_segments_worse(turn, speed, stop, start):
    from cpm_traffic.trajectory.shaping import GUARD_ACCEL, GUARD_CURVATURE

    heading = np.cumsum(turn)
    sp = np.array(speed)
    if stop:
        sp[2] = 0.0
    step = np.array([0.0, sp[0] + sp[1], max(sp[1], 0.02)]) * 0.1
    xy = np.cumsum(np.stack([np.cos(heading) * step, np.sin(heading) * step], 1), axis=0)
    pts = np.concatenate([xy, np.stack([np.cos(heading), np.sin(heading)], 1) * sp[:, None]], 1)
    if stop:  # as the rules leave it: the rest point on the tangent of the knot before it
        pts[2, :2] = pts[1, :2] + step[2] * np.array([np.cos(heading[1]), np.sin(heading[1])])
    if start:  # and the first moving knot heading along its chord from the rest point
        chord = pts[1, :2] - pts[0, :2]
        pts[0, 2:] = 0.0
        pts[1, 2:] = chord / np.hypot(*chord) * sp[1]

    def score(p):
        k, a = segment_maxima(p[:-1, :2], p[:-1, 2:], p[1:, :2], p[1:, 2:], np.full(2, 0.2))
        return max((k / GUARD_CURVATURE).max(), (a / GUARD_ACCEL).max())

    buf = PlanBuffer(1, capacity=10)
    left, knot, right = (pts[i : i + 1].copy() for i in range(3))
    still = buf._search(left, knot, right, 0.2, 0.2, np.arange(1), stop_follow=True)
    before, after = score(pts), score(np.concatenate([left, knot, right]))
    assert after <= before + 1e-9
    assert (still.size == 1) == (after > 1.0)
    assert np.array_equal(left, pts[:1])  # the sent knot is never touched
    if start and knot[0, 2:].any():  # still a straight start: along the chord from the rest point
        chord = knot[0, :2] - left[0, :2]
        assert abs(chord[0] * knot[0, 3] - chord[1] * knot[0, 2]) < 1e-9
    if stop:  # the rest point stays on the (new) tangent, the same distance on
        d = right[0, :2] - knot[0, :2]
        assert abs(d[0] * knot[0, 3] - d[1] * knot[0, 2]) < 1e-9 and np.hypot(*d) == pytest.approx(step[2])
    else:
        assert np.array_equal(right, pts[2:])


#: A car of the default run (vehicle 3, t = 299.8..303.2 s) starting from rest in the lab map's
#: tightest corner (lanelets 27 -> 32 through port p13, where the lanelets themselves bend at
#: ~3/m): the agent's points (t, px, py, vx, vy), as SUMO drove it.
TIGHT_START = np.array([
    [299.8, 2.475393, 3.440304, 0.000000, 0.000000],
    [300.0, 2.475393, 3.440304, 0.000000, 0.000000],
    [300.2, 2.475393, 3.440304, 0.000000, 0.000000],
    [300.4, 2.475393, 3.440304, 0.000000, 0.000000],
    [300.6, 2.475393, 3.440304, 0.000000, 0.000000],
    [300.8, 2.475393, 3.440304, 0.000000, 0.000000],
    [301.0, 2.475393, 3.440304, 0.000000, 0.000000],
    [301.2, 2.493449, 3.441864, 0.062302, 0.101461],
    [301.4, 2.511163, 3.468018, 0.117646, 0.157807],
    [301.6, 2.540673, 3.502592, 0.180222, 0.184875],
    [301.8, 2.584605, 3.540533, 0.260806, 0.190061],
    [302.0, 2.646522, 3.576850, 0.360315, 0.167094],
    [302.2, 2.727867, 3.604533, 0.454134, 0.103247],
    [302.4, 2.835421, 3.617291, 0.619351, 0.017053],
    [302.6, 2.953163, 3.612461, 0.555240, -0.051597],
    [302.8, 3.040500, 3.602970, 0.318080, -0.036021],
    [303.0, 3.080369, 3.598662, 0.080474, -0.008072],
    [303.2, 3.083089, 3.598386, 0.000000, 0.000000],
])


@pytest.mark.parametrize("joint", [True, False])
def test_a_start_in_the_tightest_corner_stays_below_the_curvature_limit(joint, monkeypatch):
    # The path bends at ~2.9/m while the car speeds up from 0.2 to 0.4 m/s: no single knot's
    # velocity keeps every cubic below 3/m (the search alone leaves 3.04/m); revising the window
    # of knots still >= 1.2 s ahead together does, by turning them < 1 deg.
    from cpm_traffic.trajectory import shaping

    if not joint:
        monkeypatch.setattr(shaping.PlanBuffer, "_joint", lambda self, *a: None)
    t, pts = TIGHT_START[:, 0], TIGHT_START[:, 1:]
    t_ns, pv = shaped(t, pts)
    k, a = _segments(t_ns, pv)
    if not joint:
        assert k.max() > 3.0  # what the single-knot search leaves
        return
    assert k.max() < 3.0 and a.max() < 5.0
    moving = np.hypot(pts[:, 2], pts[:, 3]) > 0.15
    turned = np.degrees(np.abs(np.arctan2(pv[:, 3], pv[:, 2]) - np.arctan2(pts[:, 3], pts[:, 2])))[moving]
    assert turned.max() < 1.0
    assert np.allclose(pv[moving][2:, :2], pts[moving][2:, :2])  # positions stay SUMO's


@settings(max_examples=30, deadline=None)
@given(curv=st.floats(2.0, 3.6), speed=st.lists(st.floats(0.12, 1.0), min_size=5, max_size=5),
       turn=st.lists(st.floats(-0.05, 0.05), min_size=5, max_size=5), rest=st.sampled_from([None, 0, 4]))
def test_the_joint_stage_never_leaves_its_window_worse(curv, speed, turn, rest):
    from cpm_traffic.trajectory.shaping import GUARD_ACCEL, GUARD_CURVATURE, JOINT_KNOTS

    # five knots on an arc of curvature `curv` at SUMO-like speeds, velocities a little off the tangent
    sp = np.array(speed)
    if rest is not None:
        sp[rest] = 0.0
    s = np.concatenate([[0.0], np.cumsum((sp[:-1] + sp[1:]) / 2 * 0.2)])
    heading = curv * s
    xy = np.stack([np.sin(heading), 1 - np.cos(heading)], 1) / curv
    h = heading + np.array(turn)
    pts = np.concatenate([xy, np.stack([np.cos(h), np.sin(h)], 1) * sp[:, None]], 1)

    def score(p):
        k, a = segment_maxima(p[:-1, :2], p[:-1, 2:], p[1:, :2], p[1:, 2:], np.full(len(p) - 1, 0.2))
        return max((k / GUARD_CURVATURE).max(), (a / GUARD_ACCEL).max())

    buf = PlanBuffer(1, capacity=10)
    buf.t_ns = np.arange(JOINT_KNOTS + 1, dtype=np.int64) * 200_000_000
    buf.points = pts[:-1, None].copy()
    new = pts[-1:].copy()
    buf._joint(new, 0.2, np.arange(1))
    out = np.concatenate([buf.points[:, 0], new])
    assert score(out) <= score(pts) + 1e-9
    assert np.array_equal(out[:, :2], pts[:, :2])  # positions stay
    assert np.array_equal(out[0], pts[0])  # the knot before the window stays
    if rest is not None:  # a rest point and the knot before it keep their velocities ...
        assert np.array_equal(out[max(rest - 1, 0) : rest + 1], pts[max(rest - 1, 0) : rest + 1])
        if rest + 1 < 5:  # ... and the first moving knot its direction (along the chord from the rest point)
            a, b = out[rest + 1, 2:], pts[rest + 1, 2:]
            assert abs(a[0] * b[1] - a[1] * b[0]) < 1e-12 and a @ b > 0
