"""PlanBuffer's fast paths against the code they replace, bit for bit: the compiled screen of
``_search`` (``_plan_kernels._screen_kernel``) and its one-call exact scores, against the numpy
``_search`` it replaced (kept verbatim below as ``RefBuffer._search``), on random fleets of cars on
tight curves with rest points, starts and stops (so the guard's search, its deeper stages and
``_joint`` run); and numba's hypot (the C library's) against numpy's."""

import math

import numba
import numpy as np
from hypothesis import given, settings, strategies as st

from cpm_traffic.trajectory import shaping
from cpm_traffic.kernels.plan_shaping import _screen_kernel
from cpm_traffic.trajectory.shaping import (FINE_ANGLES, FINE_SCALES, GUARD_ACCEL, GUARD_CURVATURE, GUARD_EXACT,
                                            GUARD_SCALES, SCREEN, _screen, _segment_maxima)
from tests.support.arrays import same


class RefBuffer(shaping.PlanBuffer):
    """PlanBuffer with ``_search`` as it was before the compiled screen (commit 8806781)."""

    def _search(self, left: np.ndarray, knot: np.ndarray, right: np.ndarray, dt1: float, dt2: float,
                rows: np.ndarray, stop_follow: bool) -> np.ndarray:
        """Search ``knot``'s velocity for ``rows`` whose segments left-knot-right are near a limit;
        returns the rows still near one."""
        sl, sk, sr = (np.hypot(a[rows, 2], a[rows, 3]) for a in (left, knot, right))
        ok = (sk > 0) & np.isfinite(left[rows]).all(axis=1) & np.isfinite(knot[rows]).all(axis=1) \
            & np.isfinite(right[rows]).all(axis=1) & (stop_follow | (sr > 0))
        cand = rows[ok]
        if not cand.size:
            return cand
        stopping = sr[ok] == 0  # right is a rest point: it follows knot's tangent
        starting = sl[ok] == 0  # knot is the first moving one: it turns about its rest point
        dist = np.hypot(*(right[cand, :2] - knot[cand, :2]).T)
        dist0 = np.hypot(*(knot[cand, :2] - left[cand, :2]).T)

        def score(v: np.ndarray, i: np.ndarray, maxima=_segment_maxima) -> np.ndarray:  # v (m, C, 2), rows cand[i]
            m, c = v.shape[:2]
            r = cand[i]
            u = v / np.maximum(np.hypot(v[..., 0], v[..., 1]), 1e-12)[..., None]
            p1 = np.where(starting[i, None, None], left[r, None, :2] + dist0[i, None, None] * u, knot[r, None, :2])
            p2 = np.where(stopping[i, None, None], p1 + dist[i, None, None] * u, right[r, None, :2])
            v2 = np.broadcast_to(right[r, None, 2:], v.shape)
            p0 = np.broadcast_to(left[r, None, :2], v.shape)
            v0 = np.broadcast_to(left[r, None, 2:], v.shape)
            flat = lambda a: np.ascontiguousarray(a).reshape(-1, 2)
            k1, a1 = maxima(flat(p0), flat(v0), flat(p1), flat(v), np.full(m * c, dt1), 16)
            k2, a2 = maxima(flat(p1), flat(v), flat(p2), flat(v2), np.full(m * c, dt2), 16)
            return np.maximum.reduce([k1 / GUARD_CURVATURE, a1 / GUARD_ACCEL, k2 / GUARD_CURVATURE,
                                      a2 / GUARD_ACCEL]).reshape(m, c)

        # screen with samples (a lower bound), then the exact maxima for the rows near a limit
        near = np.flatnonzero(score(knot[cand, None, 2:], np.arange(cand.size), _screen)[:, 0] > SCREEN)
        if not near.size:
            return near
        now = np.zeros(cand.size)
        now[near] = score(knot[cand[near], None, 2:], near)[:, 0]
        bad = np.flatnonzero(now > 1.0)
        if not bad.size:
            return bad
        ang, scale = np.meshgrid(np.deg2rad(np.arange(-30.0, 30.5, 2.0)), GUARD_SCALES)
        ang, scale = ang.ravel(), scale.ravel()
        c, s = np.cos(ang), np.sin(ang)
        v = knot[cand[bad], 2:]
        rot = np.stack([c * v[:, :1] - s * v[:, 1:], s * v[:, :1] + c * v[:, 1:]], axis=-1) * scale[:, None]
        penalty = 1e-3 * (np.abs(ang) + np.abs(scale - 1.0))  # the smallest change among equals
        # every candidate sampled, the best few exactly
        top = np.argsort(score(rot, bad, _screen) + penalty, axis=1, kind="stable")[:, :GUARD_EXACT]
        sel = np.arange(bad.size)
        rot = rot[sel[:, None], top]
        j = score(rot, bad) + penalty[top]
        best = np.argmin(j, axis=1)
        # then finer, around the best
        pen = penalty[top][sel, best]
        c, s = np.cos(FINE_ANGLES), np.sin(FINE_ANGLES)
        v = rot[sel, best]
        fine = np.stack([c * v[:, :1] - s * v[:, 1:], s * v[:, :1] + c * v[:, 1:]], axis=-1)
        fine = np.concatenate([fine[:, None] * FINE_SCALES[None, :, None, None]], axis=1).reshape(bad.size, -1, 2)
        fine_pen = 1e-3 * (np.abs(FINE_ANGLES)[None, :] + np.abs(FINE_SCALES - 1.0)[:, None]).ravel()
        jf = score(fine, bad) + pen[:, None] + fine_pen
        bf = np.argmin(jf, axis=1)
        finer = jf[sel, bf] < j[sel, best]
        rot = np.concatenate([rot, fine], axis=1)
        j = np.concatenate([j, jf], axis=1)
        best = np.where(finer, rot.shape[1] - fine.shape[1] + bf, best)
        found = np.minimum(j[sel, best], now[bad])
        rested, rest_score = self._rest_instead(left, knot, right, dt1, dt2, cand[bad], stopping[bad], starting[bad],
                                                found)
        better = (j[sel, best] < now[bad]) & ~rested
        i = bad[better]
        r = cand[i]
        knot[r, 2:] = rot[sel[better], best[better]]
        u = knot[r, 2:] / np.hypot(knot[r, 2], knot[r, 3])[:, None]
        go = starting[i]
        knot[r[go], :2] = left[r[go], :2] + dist0[i[go], None] * u[go]
        st = stopping[i]
        target = knot[r[st], :2] + dist[i[st], None] * u[st]
        self.rest_offset[r[st]] += target - right[r[st], :2]
        right[r[st], :2] = target
        return cand[bad][np.where(rested, rest_score, np.minimum(j[sel, best], now[bad])) > 1.0]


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


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n=st.integers(1, 24), radius=st.floats(0.3, 0.6),
       noise=st.floats(0.0, 8.0), stop_p=st.floats(0.0, 0.4))
def test_append_equals_reference(seed, n, radius, noise, stop_p):
    """Whole fleets appended through the fast and the reference _search: the same buffer bit for bit."""
    seq = _fleet(seed, n, 16, radius, noise, stop_p)
    a, b = _run(shaping.PlanBuffer, seq, n), _run(RefBuffer, seq, n)
    for name in ("t_ns", "points", "rest_offset", "_hot"):
        assert same(getattr(a, name), getattr(b, name)), name


def test_fleets_reach_the_deep_paths():
    """The random fleets above do run the search past its screen, its exact score and _joint."""
    calls = {"bad": 0, "near": 0, "joint": 0}
    orig_bad, orig_joint, orig_max = shaping.PlanBuffer._search_bad, shaping.PlanBuffer._joint, shaping._segment_maxima

    class Counting(shaping.PlanBuffer):
        def _search_bad(self, *a):
            calls["bad"] += 1
            return orig_bad(self, *a)

        def _joint(self, *a):
            calls["joint"] += 1
            return orig_joint(self, *a)

    for seed in range(8):
        seq = _fleet(seed, 12, 16, 0.35, 6.0, 0.2)
        a, b = _run(Counting, seq, 12), _run(RefBuffer, seq, 12)
        assert same(a.points, b.points) and same(a.rest_offset, b.rest_offset)
    assert calls["bad"] > 2 and calls["joint"] > 2


def _screen_reference(left, knot, right, dt1, dt2, rows, stop_follow):
    """The old _search's screen: (ok, near in cand indices, p1, p2 of the cand rows)."""
    sl, sk, sr = (np.hypot(a[rows, 2], a[rows, 3]) for a in (left, knot, right))
    ok = (sk > 0) & np.isfinite(left[rows]).all(axis=1) & np.isfinite(knot[rows]).all(axis=1) \
        & np.isfinite(right[rows]).all(axis=1) & (stop_follow | (sr > 0))
    cand = rows[ok]
    stopping, starting = sr[ok] == 0, sl[ok] == 0
    dist = np.hypot(*(right[cand, :2] - knot[cand, :2]).T)
    dist0 = np.hypot(*(knot[cand, :2] - left[cand, :2]).T)
    v = knot[cand, None, 2:]
    u = v / np.maximum(np.hypot(v[..., 0], v[..., 1]), 1e-12)[..., None]
    p1 = np.where(starting[:, None, None], left[cand, None, :2] + dist0[:, None, None] * u, knot[cand, None, :2])
    p2 = np.where(stopping[:, None, None], p1 + dist[:, None, None] * u, right[cand, None, :2])
    p1, p2, v = p1[:, 0], p2[:, 0], v[:, 0]
    if not cand.size:
        return ok, np.zeros(0, dtype=np.int64), p1, p2
    k1, a1 = _screen(left[cand, :2], left[cand, 2:], p1, v, np.full(cand.size, dt1), 16)
    k2, a2 = _screen(p1, v, p2, right[cand, 2:], np.full(cand.size, dt2), 16)
    sc = np.maximum.reduce([k1 / GUARD_CURVATURE, a1 / GUARD_ACCEL, k2 / GUARD_CURVATURE, a2 / GUARD_ACCEL])
    return ok, np.flatnonzero(sc > SCREEN), p1, p2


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
        ok_r, near_r, p1, p2 = _screen_reference(left, knot, right, 0.2, 0.2, rows, stop_follow)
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
    ok_r, near_r, _, _ = _screen_reference(left, knot, right, 0.2, 0.2, rows, True)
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
