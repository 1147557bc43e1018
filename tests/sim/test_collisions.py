"""Car overlap detection (sim.collisions.find_overlaps): edge cases, shapely as the reference, large fleets."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from shapely import STRtree
from shapely.geometry import Polygon

from cpm_traffic.sim.collisions import CAR_LENGTH, CAR_WIDTH, box_corners, find_overlaps


def pairs(x, y, yaw, **kw):
    i, j = find_overlaps(x, y, yaw, **kw)
    return set(zip(i.tolist(), j.tolist()))


def polys(x, y, yaw, length=CAR_LENGTH, width=CAR_WIDTH):
    return [Polygon(c) for c in box_corners(x, y, yaw, length, width)]


def test_side_by_side_touching_and_apart():
    w = CAR_WIDTH
    assert pairs([0, 0], [0, w], [0, 0]) == {(0, 1)}  # edges touch
    assert pairs([0, 0], [0, w + 1e-9], [0, 0]) == set()
    assert pairs([0, CAR_LENGTH - 1e-6], [0, 0], [0, 0]) == {(0, 1)}  # nose to tail
    assert pairs([0, CAR_LENGTH + 1e-6], [0, 0], [0, 0]) == set()


def test_rotated_45_corner_crossing():
    # Box 1 at 45 deg placed so its corner pokes just into / stays just off
    # box 0's front edge (x = L/2).
    half_diag_x = 0.5 * (CAR_LENGTH + CAR_WIDTH) / np.sqrt(2)  # corner reach along x
    edge = CAR_LENGTH / 2
    assert pairs([0, edge + half_diag_x - 1e-4], [0, 0], [0, np.pi / 4]) == {(0, 1)}
    assert pairs([0, edge + half_diag_x + 1e-4], [0, 0], [0, np.pi / 4]) == set()


def test_one_inside_another_and_margin():
    i, j = find_overlaps([0.0, 0.01], [0.0, 0.0], [0.0, 1.0], length=[1.0, 0.22], width=[1.0, 0.108])
    assert (i.tolist(), j.tolist()) == ([0], [1])
    assert pairs([0, 0], [0, CAR_WIDTH + 0.02], [0, 0]) == set()
    assert pairs([0, 0], [0, CAR_WIDTH + 0.02], [0, 0], margin=0.05) == {(0, 1)}


def test_group_keeps_ticks_apart():
    assert pairs([0, 0], [0, 0], [0, 0], group=[0, 1]) == set()
    assert pairs([0, 0, 5], [0, 0, 5], [0, 0, 0], group=[3, 3, 3]) == {(0, 1)}


coord = st.floats(-0.4, 0.4, allow_nan=False)
ang = st.floats(-np.pi, np.pi, allow_nan=False)
size = st.floats(0.02, 0.5, allow_nan=False)


@settings(max_examples=400, deadline=None)
@given(coord, coord, ang, size, size, coord, coord, ang, size, size)
def test_matches_shapely(x0, y0, a0, l0, w0, x1, y1, a1, l1, w1):
    x, y, a = np.array([x0, x1]), np.array([y0, y1]), np.array([a0, a1])
    ln, wd = np.array([l0, l1]), np.array([w0, w1])
    got = len(find_overlaps(x, y, a, length=ln, width=wd)[0]) == 1
    p, q = polys(x, y, a, ln, wd)
    if p.distance(q) > 1e-9:
        assert not got
    elif p.intersection(q).area > 1e-12:
        assert got  # exact contact (area 0, distance 0) is either; float-limited


def test_dense_fleet_matches_brute_force():
    rng = np.random.default_rng(7)
    n = 600
    x, y = rng.uniform(0, 4.5, n), rng.uniform(0, 4.0, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    got = pairs(x, y, yaw)
    ps = polys(x, y, yaw)
    tree = STRtree(ps)
    a, b = tree.query(ps, predicate="intersects")
    want = {(int(i), int(j)) for i, j in zip(a, b) if i < j}
    assert len(want) > 200
    assert got == want


@pytest.mark.parametrize("n", [1000, 3000])
def test_large_fleets_match_shapely(n):
    """The k-d tree path (above the all-pairs limit) at the benchmark's sizes finds exactly shapely's pairs;
    its speed is measured by bench/bench_components.py."""
    rng = np.random.default_rng(n)
    side = np.sqrt(n * CAR_LENGTH * CAR_WIDTH / 0.1)  # 10 % of the area covered
    x, y, yaw = rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(-3, 3, n)
    ps = polys(x, y, yaw)
    a, b = STRtree(ps).query(ps, predicate="intersects")
    want = {(int(i), int(j)) for i, j in zip(a, b) if i < j}
    assert len(want) > n // 20
    assert pairs(x, y, yaw) == want
