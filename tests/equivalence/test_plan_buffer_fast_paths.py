"""Guards PlanBuffer's fast paths against the code they replace, bit for bit: the compiled screen of
``_search`` (``kernels.plan_shaping._screen_kernel``) and its one-call exact scores against the numpy
``_search`` (``oracles.shaping.RefBuffer``, its screen alone ``oracles.shaping.screen_reference``), on
random fleets of cars on tight curves with rest points, starts and stops (so the guard's search, its
deeper stages and ``_joint`` run); and numba's hypot (the C library's) against numpy's."""

import math

import numba
import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cpm_traffic.trajectory import shaping
from cpm_traffic.kernels.plan_shaping import _screen_kernel
from cpm_traffic.trajectory.shaping import GUARD_ACCEL, GUARD_CURVATURE, SCREEN
from tests.support.arrays import same
from tests.equivalence.oracles.shaping import RefBuffer, screen_reference


def _fleet(seed: int, n: int, steps: int, radius: float, noise_deg: float, stop_p: float):
    """Per step (t_ns, points (n, 4)): cars on circles of about ``radius`` (curvature near the
    limit), speeds a random walk that stops (below REST_SPEED) and starts again, directions off the
    tangent by up to ``noise_deg``; some cars on straights, one sometimes NaN."""
    rng = np.random.default_rng(seed)
    r = radius * rng.uniform(0.8, 1.25, n)
    r[rng.random(n) < 0.2] = 1e6  # straights
    side = rng.choice([-1.0, 1.0], n)
    s = rng.uniform(0, 3, n)
    v = rng.uniform(0.0, 1.5, n)
    out, t = [], 10_000_000_000
    for k in range(steps):
        stop = rng.random(n) < stop_p
        v = np.where(stop, rng.uniform(0.0, 0.09, n), np.clip(v + rng.normal(0, 0.4, n), 0.0, 2.0))
        s = s + v * 0.2
        h = side * s / r + np.deg2rad(rng.uniform(-noise_deg, noise_deg, n))
        ang = side * s / r
        x, y = r * np.sin(ang), side * r * (1 - np.cos(ang))
        x = np.where(r > 1e5, s, x)
        y = np.where(r > 1e5, 0.0, y)
        pts = np.stack([x, y, v * np.cos(h), v * np.sin(h)], axis=1)
        if rng.random() < 0.05:
            pts[rng.integers(n), rng.integers(4)] = np.nan
        out.append((t, pts))
        t += 200_000_000
    return out


def _run(cls, seq, n):
    b = cls(n, capacity=12)
    for t, pts in seq:
        b.append(t, pts)
    return b


def _check_append(seed, n, steps, radius, noise, stop_p):
    """Whole fleets appended through the fast and the reference _search: the same buffer bit for bit."""
    seq = _fleet(seed, n, steps, radius, noise, stop_p)
    a, b = _run(shaping.PlanBuffer, seq, n), _run(RefBuffer, seq, n)
    for name in ("t_ns", "points", "rest_offset", "_hot"):
        assert same(getattr(a, name), getattr(b, name)), name


_fleet_shape = dict(seed=st.integers(0, 2**32 - 1), radius=st.floats(0.3, 0.6), noise=st.floats(0.0, 8.0),
                    stop_p=st.floats(0.0, 0.4))


@settings(max_examples=8, deadline=None)
@given(n=st.integers(1, 4), **_fleet_shape)
def test_append_equals_reference(seed, n, radius, noise, stop_p):
    """Small fleets (up to 4 cars, 8 plans): the default suite's examples."""
    _check_append(seed, n, 8, radius, noise, stop_p)


@pytest.mark.slow
@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 24), **_fleet_shape)
def test_append_equals_reference_full_size(seed, n, radius, noise, stop_p):
    """Fleets of up to 24 cars over 16 plans (minutes: the ``slow`` suite)."""
    _check_append(seed, n, 16, radius, noise, stop_p)


def _check_deep_paths(seeds, n, steps):
    """The random fleets above do run the search past its screen, its exact score and _joint, and there
    the fast and the reference buffer agree."""
    calls = {"bad": 0, "near": 0, "joint": 0}
    orig_bad, orig_joint = shaping.PlanBuffer._search_bad, shaping.PlanBuffer._joint

    class Counting(shaping.PlanBuffer):
        def _search_bad(self, *a):
            calls["bad"] += 1
            return orig_bad(self, *a)

        def _joint(self, *a):
            calls["joint"] += 1
            return orig_joint(self, *a)

    for seed in seeds:
        seq = _fleet(seed, n, steps, 0.35, 6.0, 0.2)
        a, b = _run(Counting, seq, n), _run(RefBuffer, seq, n)
        assert same(a.points, b.points) and same(a.rest_offset, b.rest_offset)
    assert calls["bad"] > 2 and calls["joint"] > 2


def test_fleets_reach_the_deep_paths():
    """Two fleets of 4 cars over 10 plans (each reaches _joint six times)."""
    _check_deep_paths(seeds=(0, 2), n=4, steps=10)


@pytest.mark.slow
def test_fleets_reach_the_deep_paths_full_size():
    """Eight fleets of 12 cars over 16 plans."""
    _check_deep_paths(seeds=range(8), n=12, steps=16)


@settings(max_examples=100, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 30), stop_follow=st.booleans(), subset=st.booleans())
def test_screen_kernel_equals_numpy(seed, n, stop_follow, subset):
    """The compiled screen: the same rows taken, the same near rows, the same placed positions, on
    knots from curves near the limit, rest points on either side, NaN/inf and tiny speeds."""
    rng = np.random.default_rng(seed)
    seq = _fleet(seed, n, 3, rng.uniform(0.3, 0.6), rng.uniform(0, 10), 0.3)
    left, knot, right = (p.copy() for _, p in seq)
    for a in (left, knot, right):
        a[rng.random(n) < 0.15, 2:] = 0.0  # rest points
        a[rng.random(n) < 0.05, 2:] = rng.choice([1e-13, 1e-300, np.inf], 2)
    rows = np.flatnonzero(rng.random(n) < 0.6) if subset else np.arange(n)
    ok, near = np.empty(rows.size, dtype=bool), np.empty(rows.size, dtype=bool)
    pos = np.empty((rows.size, 4))
    with np.errstate(all="ignore"):
        _screen_kernel(left, knot, right, rows, 0.2, 0.2, stop_follow, shaping._SCREEN_GRID, GUARD_CURVATURE,
                       GUARD_ACCEL, SCREEN, ok, near, pos)
        ok_r, near_r, p1, p2 = screen_reference(left, knot, right, 0.2, 0.2, rows, stop_follow)
    assert same(ok, ok_r)
    assert same(np.flatnonzero(near[ok]), near_r)
    assert same(pos[ok][:, :2], p1) and same(pos[ok][:, 2:], p2)


def test_screen_kernel_finds_near_rows():
    """Not vacuous: tight curves give near rows, and moving the knot onto a straight removes them."""
    seq = _fleet(3, 40, 3, 0.33, 6.0, 0.1)
    left, knot, right = (p.copy() for _, p in seq)
    rows = np.arange(40)
    ok, near, pos = np.empty(40, dtype=bool), np.empty(40, dtype=bool), np.empty((40, 4))
    _screen_kernel(left, knot, right, rows, 0.2, 0.2, True, shaping._SCREEN_GRID, GUARD_CURVATURE, GUARD_ACCEL,
                   SCREEN, ok, near, pos)
    ok_r, near_r, _, _ = screen_reference(left, knot, right, 0.2, 0.2, rows, True)
    assert near_r.size > 3 and same(np.flatnonzero(near[ok]), near_r)


def test_numba_hypot_is_numpys():
    """The kernels' hypot (the C library's, through numba) gives numpy's bits."""
    rng = np.random.default_rng(1)
    x = rng.standard_normal(200_000) * np.exp(rng.uniform(-40, 40, 200_000))
    y = rng.standard_normal(200_000) * np.exp(rng.uniform(-40, 40, 200_000))
    x[:5], y[:5] = [np.nan, np.inf, 0.0, -0.0, 1e-310], [np.inf, np.nan, -0.0, 3.0, 1e-310]

    @numba.njit
    def h(x, y, o):
        for i in range(x.size):
            o[i] = math.hypot(x[i], y[i])

    o = np.empty_like(x)
    h(x, y, o)
    assert same(o, np.hypot(x, y))


def test_joint_search_equals_numpy_joint(monkeypatch):
    """The compiled velocities and window scores of _joint's Nelder-Mead search against the numpy
    _joint (``oracles.shaping.RefJointBuffer``), bit for bit, on fleets whose plans run the search."""
    from tests.equivalence.oracles import shaping as ref

    searches = []
    real = ref.minimize

    def counting(fun, x0, **kw):
        res = real(fun, x0, **kw)
        searches.append(res.nfev)
        return res

    monkeypatch.setattr(ref, "minimize", counting)
    for seed in (0, 2, 5):
        seq = _fleet(seed, 6, 12, 0.35, 6.0, 0.2)
        a, b = _run(shaping.PlanBuffer, seq, 6), _run(ref.RefJointBuffer, seq, 6)
        assert same(a.points, b.points) and same(a.rest_offset, b.rest_offset)
    assert len(searches) >= 3 and sum(searches) > 100, searches


def test_joint_velocities_kernel_equals_numpy():
    from cpm_traffic.kernels.plan_shaping import _joint_velocities_kernel

    rng = np.random.default_rng(9)
    for _ in range(200):
        base = rng.normal(0, 1, (5, 2))
        knots = rng.permutation(5)
        nt = int(rng.integers(0, 4))
        ns = int(rng.integers(0, 5 - nt))
        tc, sc = np.sort(knots[:nt]), np.sort(knots[nt:nt + ns])
        x = rng.normal(0, 0.05, 2 * nt + ns)
        want = base.copy()
        c, s = np.cos(x[:nt]), np.sin(x[:nt])
        vt = base[tc]
        want[tc] = np.stack([c * vt[:, 0] - s * vt[:, 1], s * vt[:, 0] + c * vt[:, 1]], -1) * (1 + x[nt:2 * nt, None])
        want[sc] = base[sc] * (1 + x[2 * nt:, None])
        got = np.empty_like(base)
        _joint_velocities_kernel(base, tc, sc, x, c, s, got)
        assert same(got, want)


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 8), **_fleet_shape)
def test_append_equals_the_append_reading_each_speed_where_used(seed, n, radius, noise, stop_p):
    """append with the knots' speeds and masks computed once against the append that read them
    where each rule used them (``oracles.shaping.RefAppendBuffer``): the same buffer bit for bit,
    on fleets that stop, start and crawl."""
    from tests.equivalence.oracles.shaping import RefAppendBuffer

    seq = _fleet(seed, n, 10, radius, noise, stop_p)
    a, b = _run(shaping.PlanBuffer, seq, n), _run(RefAppendBuffer, seq, n)
    for name in ("t_ns", "points", "rest_offset", "_hot"):
        assert same(getattr(a, name), getattr(b, name)), name
