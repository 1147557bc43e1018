"""Trajectory checks: each flags the right point/segment with the right value."""

import numpy as np
import pytest

from cpm_traffic.trajectory import checks as C
from cpm_traffic.trajectory.hermite import curvature, evaluate
from cpm_traffic.trajectory.store import TrajectoryError

T0 = 1_700_000_000_000_000_000
MS = 1_000_000


def circle(r=1.0, speed=1.0, dt_ms=200, turns=1.0):
    step = speed * dt_ms / 1000 / r
    th = np.arange(0, 2 * np.pi * turns + 1e-9, step)
    t = T0 + np.arange(len(th)) * dt_ms * MS
    pv = np.stack([r * np.cos(th), r * np.sin(th), -speed * np.sin(th), speed * np.cos(th)], axis=1)
    return t, pv


def line(ms, speed=1.0):
    t = T0 + np.array(ms) * MS
    x = speed * np.array(ms) / 1000
    return t, np.stack([x, 0 * x, 0 * x + speed, 0 * x], axis=1)


def test_smooth_circle_passes_everything():
    t, pv = circle()
    assert C.check_trajectory(t, pv, send_time_ns=int(t[-1]) - 2000 * MS) == []
    assert C.check_takeover(t, pv, 1.0, 0.0, np.pi / 2, int(t[0])) == []
    k, _ = C.max_curvature(t, pv)
    assert k == pytest.approx(1.0, rel=0.01)


@pytest.mark.parametrize("gap_ms,index,limit", [(50, 2, 0.1), (500, 2, 0.4)])
def test_spacing_flagged_with_index(gap_ms, index, limit):
    ms = [0, 200, 400, 400 + gap_ms, 600 + gap_ms]
    v = C.check_spacing(line(ms)[0])
    assert [(x.check, x.index) for x in v] == [("spacing", index)]
    assert v[0].value == pytest.approx(gap_ms / 1000) and v[0].limit == limit
    assert f"segment {index}" in v[0].message


def test_spacing_flags_non_increasing_times():
    v = C.check_spacing(line([0, 200, 200, 400])[0])
    assert [x.index for x in v] == [1] and "not increasing" in v[0].message


def test_lead_flagged():
    t, _ = line([0, 200, 400])
    v = C.check_lead(t, int(t[-1]) - 500 * MS)
    assert len(v) == 1 and v[0].index == 2 and v[0].value == pytest.approx(0.5) and v[0].limit == 1.0
    assert C.check_lead(t, int(t[-1]) - 1000 * MS) == []


def test_curvature_peak_between_points_is_found():
    # speed dips to a quarter mid-segment while the velocity turns: at the two
    # points the curvature is under 1/m, in between it peaks near 29/m
    a = 0.2
    t = T0 + np.array([0, 200 * MS])
    pv = np.array([[0.0, 0.0, np.cos(a), np.sin(a)], [0.1, 0.0, np.cos(a), -np.sin(a)]])
    _, at_points = evaluate(t, pv, t)
    assert np.abs(curvature(at_points)).max() < 1.0
    v = C.check_limits(t, pv, max_acceleration=1e9)
    assert [(x.check, x.index) for x in v] == [("curvature", 0)]
    assert v[0].value > 25 and "exceeds 3.0/m" in v[0].message
    # the dense maximum equals a brute-force 100k-sample maximum
    q = t[0] + np.linspace(0, 200 * MS, 100_001).astype(np.int64)
    _, s = evaluate(t, pv, q)
    assert v[0].value == pytest.approx(np.abs(curvature(s)).max(), rel=1e-6)
    assert C.check_limits(t, pv, samples_per_segment=2, max_acceleration=1e9)[0].value == pytest.approx(v[0].value)


def test_curvature_peak_found_from_stationary_points_alone():
    # endpoints only (samples_per_segment=2, k = 0.38/m there): the interior
    # peak of 12.5/m must come from the stationary-point candidates
    t = T0 + np.array([0, 400 * MS])
    pv = np.array([[0.0, 0.0, 0.8, 0.1], [0.16, 0.0, 0.8, -0.1]])
    _, ends = evaluate(t, pv, t)
    assert np.abs(curvature(ends)).max() < 0.5
    k2, _ = C.max_curvature(t, pv, samples_per_segment=2)
    q = t[0] + np.linspace(0, 400 * MS, 400_001).astype(np.int64)
    _, s = evaluate(t, pv, q)
    brute = np.abs(curvature(s)).max()
    assert k2 == pytest.approx(brute, rel=1e-4)


def test_curvature_6_flagged():
    t, pv = circle(r=1 / 6, speed=0.5, dt_ms=100)
    v = [x for x in C.check_limits(t, pv, max_acceleration=1e9) if x.check == "curvature"]
    assert len(v) == len(t) - 1  # every segment
    assert all(x.value == pytest.approx(6.0, rel=0.02) and x.limit == 3.0 for x in v)
    assert [x.index for x in v] == list(range(len(t) - 1))


def test_acceleration_10_flagged_at_the_right_segment():
    # constant acceleration 10 m/s^2 on segments 2..3 only
    ms = np.array([0, 200, 400, 600, 800])
    t = T0 + ms * MS
    pv = np.zeros((5, 4))
    pv[:3, 0] = ms[:3] / 1000  # 1 m/s until 400 ms
    pv[:3, 2] = 1.0
    for i in (3, 4):
        s = (ms[i] - 400) / 1000
        pv[i, 0] = 0.4 + s + 5 * s * s
        pv[i, 2] = 1 + 10 * s
    v = C.check_limits(t, pv)
    assert [(x.check, x.index) for x in v] == [("acceleration", 2), ("acceleration", 3)]
    assert all(x.value == pytest.approx(10.0) and x.limit == 5.0 for x in v)
    assert C.max_acceleration(t, pv) == (pytest.approx(10.0), 2)


def test_takeover():
    t, pv = line([0, 200, 400, 600, 800, 1000, 1200])  # along +x at 1 m/s
    now = int(t[0]) + 300 * MS  # reference at x = 0.3
    bad = C.check_takeover(t, pv, 0.3, 0.8, np.radians(45), now)
    assert [(x.check, x.index) for x in bad] == [("takeover_distance", 1), ("takeover_yaw", 1)]
    assert bad[0].value == pytest.approx(0.8) and bad[1].value == pytest.approx(45.0)
    assert C.check_takeover(t, pv, 0.3, 0.1, np.radians(-10), now) == []
    late = C.check_takeover(t, pv, 0.3, 0.0, 0.0, int(t[-1]))
    assert [x.check for x in late] == ["takeover_time"]


def test_takeover_heading_skipped_when_standing():
    t = T0 + np.array([0, 200, 400]) * MS
    pv = np.zeros((3, 4))
    assert C.check_takeover(t, pv, 0.0, 0.0, 2.5, int(t[0])) == []


def test_check_trajectory_sorted_by_index_and_rejects_bad_input():
    t, pv = circle(r=1 / 6, speed=0.5, dt_ms=100)
    t = t.copy()
    t[3:] += 450 * MS  # spacing violation at segment 2
    v = C.check_trajectory(t, pv, send_time_ns=int(t[-1]))
    idx = [x.index for x in v]
    assert idx == sorted(idx)
    assert {"spacing", "curvature", "lead"} <= {x.check for x in v}
    assert ("spacing", 2) in [(x.check, x.index) for x in v]
    with pytest.raises(TypeError):
        C.check_trajectory(t, pv, max_speed=1.0)
    pv[1, 2] = np.nan
    with pytest.raises(TrajectoryError, match=r"pv\[1\]\.vx"):
        C.check_trajectory(t, pv)


def test_violation_is_frozen():
    v = C.Violation("x", 1, 2.0, 1.0, "m")
    with pytest.raises(AttributeError):
        v.index = 3


def test_absurd_finite_values_are_flagged_not_crashing():
    t = np.array([0, 1])
    pv = np.array([[0.0, 0.0, 0.0, 9.1e161], [0.0, 0.0, 0.0, 0.0]])
    v = C.check_limits(t, pv)
    assert any(x.check == "acceleration" and x.value > 1e100 for x in v)
    pv[0, 3] = 1e300  # the cubic's coefficients overflow to inf/NaN
    assert any(x.check == "acceleration" and x.value == np.inf for x in C.check_limits(t, pv))
