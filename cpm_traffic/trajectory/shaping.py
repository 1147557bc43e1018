"""Trajectory shaping: the plan buffer turns the agents' points into segments within the limits.

The agents' points are placed on the road; the plan buffer owns the points not yet sent and
revises the free knots (direction and speed of the newest points) so every Hermite segment
stays within the curvature and acceleration bounds, and makes segments that start or end at
rest straight.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from cpm_traffic.kernels.plan_shaping import _joint_velocities_kernel, _screen_kernel, _window_ratio_kernel
from cpm_traffic.trajectory.checks import _exact_maxima_into, _segment_maxima, _unit_grid, sampled_maxima


REST_SPEED = 0.1  #: m/s; slower planned points are points at rest (zero velocity)
BALANCE_SPEED = 0.3  #: m/s; faster knots between moving ones get the balancing direction
SHAPE_SPEED = 0.15  #: m/s; slower knots next to a rest point get the direction of zero curvature
GUARD_CURVATURE = 2.85  #: 1/m; a segment beyond this (limit 3) makes PlanBuffer search the free knot
GUARD_ACCEL = 4.6  #: m/s^2; the same for acceleration (limit 5)
FINE_ANGLES = np.deg2rad([-1.0, -0.5, 0.5, 1.0])  #: then around the best: these turns ...
FINE_SCALES = np.array([0.95, 1.0, 1.05])  #: ... times these speed factors
GUARD_EXACT = 8  #: candidates (best sampled) the search checks exactly
SCREEN = 0.9  #: a sampled score above this gets the exact one (a peak between 17 samples is < 10 % higher)
GUARD_SCALES = np.array([0.6, 0.75, 0.9, 1.0, 1.1, 1.25, 1.4, 1.6, 2.0, 2.5])  #: speed factors the search tries
JOINT_KNOTS = 3  #: knots the last stage revises together (the newest in the buffer: sent at most 3 times, >= 1.2 s ahead)
JOINT_TRIGGER = 2.95 / GUARD_CURVATURE  #: it runs where the window is above this ratio to the guard levels: 2.95/m, 4.76 m/s^2
JOINT_STEP = 0.01  #: its first steps: 0.01 rad of turn, 1 % of speed
JOINT_EVALS = 800  #: its budget of exact evaluations (Nelder-Mead), per car that needs it


_SCREEN_GRID = np.linspace(0.0, 1.0, 17)  #: the taus of _screen(..., 16) (sampled_maxima's 17 samples)


def _screen(p0, v0, p1, v1, dt, samples):
    return sampled_maxima(p0, v0, p1, v1, dt, samples + 1)


class PlanBuffer:
    """Planned points of the whole fleet at common times: times (B,), points (B, n, 4).

    A Hermite segment that starts or ends with zero velocity has unbounded
    curvature next to that end unless it is straight, and slow knots on a
    curve amplify any misalignment by 1/speed^2. So appending a point
    revises the newest ones (still ``lead`` - 1 period in the future, so no
    car uses them yet; resending overwrites them, as the specification
    allows):

    - points slower than ``REST_SPEED`` are at rest (zero velocity); the
      segments between them are straight crawls of a few millimetres;
    - a car coming to rest: the rest point moves onto the tangent of the
      last moving point (a shift of up to ~5 mm braking hard in tight curves, carried while the
      car stands), so the stopping segment is straight;
    - a car starting: the last rest point moves onto the tangent of the
      first moving point, behind it, so the starting segment is straight.

    Moving points keep the agent's tangents, so curvature stays within a
    few percent of the path's (measured in ``tests/test_planner.py``).
    """

    def __init__(self, n: int, capacity: int, shape_slow: bool = True):
        self.capacity = capacity
        self.shape_slow = shape_slow
        self.t_ns = np.zeros(0, dtype=np.int64)
        self.points = np.zeros((0, n, 4))
        self.rest_offset = np.zeros((n, 2))  # shift of a standing car's position off its lane
        self._hot = np.zeros(n, dtype=np.int64)  # appends left for which a car is a candidate of _joint

    def append(self, t_ns: int, points: np.ndarray) -> None:
        points = np.array(points, dtype=float)
        if self.shape_slow:
            speed = np.hypot(points[:, 2], points[:, 3])
            rest = speed < REST_SPEED
            points[rest, 2:] = 0.0
            if self.points.shape[0]:
                prev = self.points[-1]
                prev_speed = np.hypot(prev[:, 2], prev[:, 3])
                prev_rest = prev_speed == 0.0
                prev_moving, moving = ~prev_rest, ~rest
                stopping = rest & prev_moving
                dt = (int(t_ns) - int(self.t_ns[-1])) * 1e-9
                deep = self.points.shape[0] >= 2
                if deep:  # (the knot before prev keeps its velocity below: its speed is read once)
                    before = self.points[-2]
                    before_speed = np.hypot(before[:, 2], before[:, 3])
                    before_moving = before_speed > 0
                    slow_prev = prev_speed < SHAPE_SPEED
                # a slow knot amplifies any misalignment by 1/speed^2: its direction, which the
                # straight segment beside a rest point leaves free, is chosen so that the other
                # segment has zero curvature at it (v_b || 3 d - v_other dt)
                if deep:
                    slow_stop = stopping & slow_prev & before_moving
                    if slow_stop.any():
                        want = 3.0 * (prev[slow_stop, :2] - before[slow_stop, :2]) - before[slow_stop, 2:] * dt
                        self._point_along(prev, slow_stop, want, prev_speed)
                # a knot between two moving ones: the direction that balances the curvature of the
                # segments on either side of it (zero on one side is v || 3 d - v_other dt; the
                # balance of the two, for small angles, is their sum), not the path's tangent: one
                # cubic per 200 ms otherwise overshoots a short curvature peak by ~1.3x
                if deep:
                    both_moving = moving & prev_moving
                    mid = both_moving & before_moving & (prev_speed > BALANCE_SPEED)
                    if mid.any():
                        want = 6.0 * (points[mid, :2] - before[mid, :2]) - 2.0 * dt * (points[mid, 2:] + before[mid, 2:])
                        self._point_along(prev, mid, want, prev_speed)
                # coming to rest: onto the last moving point's tangent
                stop = stopping
                if stop.any():
                    dist = np.hypot(*(points[stop, :2] - prev[stop, :2]).T)
                    tangent = prev[stop, 2:] / prev_speed[stop, None]
                    target = prev[stop, :2] + dist[:, None] * tangent
                    self.rest_offset[stop] = target - points[stop, :2]
                points[rest, :2] += self.rest_offset[rest]
                # starting: the last rest point moves behind the first moving point, on its tangent;
                # if that rest point ends a stopping segment it must stay put, and the first moving
                # point turns its velocity onto the chord instead (a short stop-and-go)
                start = moving & prev_rest
                # the first moving point after a start (now one knot old): direction for zero
                # curvature at it in the segment to the new point; its rest point follows below
                if deep:
                    slow_go = both_moving & slow_prev & (before_speed == 0)
                    if self.points.shape[0] >= 3 and slow_go.any():
                        pinned_rest = np.hypot(self.points[-3][:, 2], self.points[-3][:, 3]) > 0
                        slow_go &= ~pinned_rest  # its rest point ends a stop: it stays, so does the chord rule
                    if slow_go.any():
                        want = 3.0 * (points[slow_go, :2] - prev[slow_go, :2]) - points[slow_go, 2:] * dt
                        self._point_along(prev, slow_go, want, prev_speed)
                        d = np.hypot(*(prev[slow_go, :2] - before[slow_go, :2]).T)
                        u = prev[slow_go, 2:] / prev_speed[slow_go, None]
                        before[slow_go, :2] = prev[slow_go, :2] - d[:, None] * u
                if start.any():
                    pinned = start & (before_moving if deep else np.hypot(prev[:, 2], prev[:, 3]) > 0.0)
                    free = start & ~pinned
                    dist = np.hypot(*(points[free, :2] - prev[free, :2]).T)
                    tangent = points[free, 2:] / speed[free, None]
                    prev[free, :2] = points[free, :2] - dist[:, None] * tangent
                    chord = points[pinned, :2] - prev[pinned, :2]
                    norm = np.hypot(chord[:, 0], chord[:, 1])
                    ok = norm > 1e-9
                    rows = np.flatnonzero(pinned)[ok]
                    points[rows, 2:] = chord[ok] / norm[ok, None] * speed[rows, None]
                self.rest_offset[moving] = 0.0
                if self.points.shape[0] >= 2:
                    self._guard(self.points[-2], prev, points, (int(self.t_ns[-1]) - int(self.t_ns[-2])) * 1e-9, dt)
        self.t_ns = np.append(self.t_ns, np.int64(t_ns))[-self.capacity :]
        self.points = np.concatenate([self.points, points[None]])[-self.capacity :]

    def _guard(self, before: np.ndarray, prev: np.ndarray, new: np.ndarray, dt1: float, dt2: float) -> None:
        """Last resort for the rules above: where a segment beside the unsent knot ``prev`` is still
        near a limit, that knot's velocity (direction and speed) is searched for the one that keeps
        both its segments furthest inside the limits. Positions stay SUMO's, except that a first
        moving knot turns about its rest point and a rest point follows the tangent of the knot
        before it. Where that is not enough, the knot sent last (``before``: 1.4 s ahead, so
        resending overwrites it before any car uses it) is searched the same way, then ``prev``
        again. It runs for the few cars near a limit."""
        rows = self._search(before, prev, new, dt1, dt2, np.arange(prev.shape[0]), stop_follow=True)
        if rows.size and self.points.shape[0] >= 3:
            older = self.points[-3]
            dt0 = (int(self.t_ns[-2]) - int(self.t_ns[-3])) * 1e-9
            moving = rows[np.hypot(prev[rows, 2], prev[rows, 3]) > 0]
            if self._search(older, before, prev, dt0, dt1, moving, stop_follow=False).size < moving.size:
                self._search(before, prev, new, dt1, dt2, rows, stop_follow=True)
        # rows near a limit stay candidates of the last stage while their segments are revisable
        self._hot[rows] = JOINT_KNOTS + 1
        if self.points.shape[0] >= JOINT_KNOTS + 1 and self._hot.any():
            self._joint(new, dt2, np.flatnonzero(self._hot))
        np.maximum(self._hot - 1, 0, out=self._hot)

    def _search(self, left: np.ndarray, knot: np.ndarray, right: np.ndarray, dt1: float, dt2: float,
                rows: np.ndarray, stop_follow: bool) -> np.ndarray:
        """Search ``knot``'s velocity for ``rows`` whose segments left-knot-right are near a limit;
        returns the rows still near one."""
        # the screen (sampled scores, a lower bound) in one compiled call; then the exact score of
        # the rows near a limit; the search itself (rare) as before
        rows = np.asarray(rows, dtype=np.int64)
        ok, near_mask = np.empty(rows.size, dtype=bool), np.empty(rows.size, dtype=bool)
        pos = np.empty((rows.size, 4))
        _screen_kernel(left, knot, right, rows, float(dt1), float(dt2), bool(stop_follow), _SCREEN_GRID,
                       GUARD_CURVATURE, GUARD_ACCEL, SCREEN, ok, near_mask, pos)
        cand = rows[ok]
        near = np.flatnonzero(near_mask[ok])
        if not near.size:
            return near
        # the exact maxima of both segments of the near rows in one call (as score() places them)
        r, p = cand[near], pos[ok][near]
        m = near.size
        k, a = _segment_maxima(np.concatenate([left[r, :2], p[:, :2]]), np.concatenate([left[r, 2:], knot[r, 2:]]),
                               np.concatenate([p[:, :2], p[:, 2:]]), np.concatenate([knot[r, 2:], right[r, 2:]]),
                               np.concatenate([np.full(m, dt1), np.full(m, dt2)]), 16)
        ratio = np.maximum(k / GUARD_CURVATURE, a / GUARD_ACCEL)
        now_near = np.maximum(ratio[:m], ratio[m:])
        if not (now_near > 1.0).any():
            return np.zeros(0, dtype=np.int64)
        return self._search_bad(left, knot, right, dt1, dt2, cand, near, now_near)

    def _search_bad(self, left: np.ndarray, knot: np.ndarray, right: np.ndarray, dt1: float, dt2: float,
                    cand: np.ndarray, near: np.ndarray, now_near: np.ndarray) -> np.ndarray:
        """``_search`` past its screen and exact score: ``cand`` the rows it takes, ``near`` (indices
        into ``cand``) those whose sampled score is above ``SCREEN``, ``now_near`` their exact score,
        some above 1."""
        sl, sk, sr = (np.hypot(a[cand, 2], a[cand, 3]) for a in (left, knot, right))
        stopping = sr == 0  # right is a rest point: it follows knot's tangent
        starting = sl == 0  # knot is the first moving one: it turns about its rest point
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
            # both segments in one call (the maxima are row by row)
            mc = m * c
            k, a = maxima(np.concatenate([flat(p0), flat(p1)]), np.concatenate([flat(v0), flat(v)]),
                          np.concatenate([flat(p1), flat(p2)]), np.concatenate([flat(v), flat(v2)]),
                          np.concatenate([np.full(mc, dt1), np.full(mc, dt2)]), 16)
            ratio = np.maximum(k / GUARD_CURVATURE, a / GUARD_ACCEL)  # no NaN: maxima give inf for it
            return np.maximum(ratio[:mc], ratio[mc:]).reshape(m, c)

        now = np.zeros(cand.size)
        now[near] = now_near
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

    def _joint(self, new: np.ndarray, dt_new: float, rows: np.ndarray) -> None:
        """Last stage: where a segment of the revisable window (the ``JOINT_KNOTS`` newest knots in
        the buffer, all still >= 1.2 s ahead, and ``new``, between the knot before them and
        ``new``) is still near a limit, its moving knots' velocities are optimised together
        (Nelder-Mead on the window's largest curvature/acceleration ratio): a turn and a speed
        factor for a knot between moving ones and for ``new``, a speed factor alone for a first
        moving knot (it stays on the chord from its rest point). Where the path itself bends at
        ~2.9/m, no single knot can keep a cubic below 3/m while the speed changes along it (a
        start from rest in the lab map's tightest corner, p13/p34/p54/p75: 3.04/m); turning a few
        knots by < 1 deg together can (2.94/m)."""
        w = JOINT_KNOTS
        knots = np.concatenate([self.points[-(w + 1):], new[None]])  # (w + 2, n, 4), a copy
        dt = np.append(np.diff(self.t_ns[-(w + 1):]) * 1e-9, dt_new)
        moving = np.hypot(knots[..., 2], knots[..., 3]) > 0  # (w + 2, n)
        turn = np.zeros_like(moving)  # knots that may turn and change speed
        turn[1:-1] = moving[1:-1] & moving[:-2] & moving[2:]
        turn[-1] = moving[-1] & moving[-2]
        scale = np.zeros_like(moving)  # first moving knots: speed only
        scale[1:-1] = moving[1:-1] & ~moving[:-2] & moving[2:]
        rows = rows[np.isfinite(knots[:, rows]).all(axis=(0, 2)) & (turn | scale)[:, rows].any(axis=0)]
        if not rows.size:
            return

        def ratio(seq, maxima):  # seq (w + 2, m, 4) -> the window's largest ratio to the guard levels, (m,)
            p0, p1 = seq[:-1].reshape(-1, 4), seq[1:].reshape(-1, 4)
            k, a = maxima(p0[:, :2], p0[:, 2:], p1[:, :2], p1[:, 2:], np.repeat(dt, seq.shape[1]), 16)
            return np.maximum(k / GUARD_CURVATURE, a / GUARD_ACCEL).reshape(seq.shape[0] - 1, -1).max(axis=0)

        rows = rows[ratio(knots[:, rows], _screen) > JOINT_TRIGGER * SCREEN]
        if not rows.size:
            return
        rows = rows[ratio(knots[:, rows], _segment_maxima) > JOINT_TRIGGER]
        grid = _unit_grid(16)
        for r in rows:
            seq = knots[:, r].copy()
            tc, sc = np.flatnonzero(turn[:, r]), np.flatnonzero(scale[:, r])
            nt = tc.size
            base = seq[:, 2:].copy()

            def velocities(x, base=base, tc=tc, sc=sc, nt=nt):  # x: turns (nt), then speed factors (nt + ns)
                v = np.empty_like(base)
                _joint_velocities_kernel(base, tc, sc, x, np.cos(x[:nt]), np.sin(x[:nt]), v)
                return v

            # the window's segments as _segment_maxima takes them (positions fixed, velocities from x),
            # its compiled path into arrays made once per car
            p0, p1 = seq[:-1, :2].copy(), seq[1:, :2].copy()
            bufs = (np.empty((w + 1, 5)), np.empty(w + 1), np.empty(w + 1), np.empty((w + 1, 2, 2)))

            def score(x, p0=p0, p1=p1, bufs=bufs):
                v = velocities(x)
                cand, k, tau, acc = bufs
                a = _exact_maxima_into(p0, v[:-1], p1, v[1:], dt, grid, cand, k, tau, acc)
                return _window_ratio_kernel(k, a, GUARD_CURVATURE, GUARD_ACCEL) + 1e-3 * float(np.abs(x).sum())

            m = 2 * nt + sc.size
            x0 = np.zeros(m)
            now = score(x0)
            simplex = np.vstack([x0, np.eye(m) * JOINT_STEP])
            res = minimize(score, x0, method="Nelder-Mead",
                           options=dict(maxfev=JOINT_EVALS, xatol=1e-6, fatol=1e-6, initial_simplex=simplex))
            if res.fun < now - 1e-4:
                v = velocities(res.x)
                self.points[-(w + 1):, r, 2:] = v[:-1]
                new[r, 2:] = v[-1]

    def _rest_instead(self, left, knot, right, dt1, dt2, rows, stopping, starting, found):
        """A car starting: its first moving knot, made a rest point where that beats ``found`` (the
        car starts one knot later, from the tangent of the knot after it, after a crawl of a few
        millimetres). The starting segment is then straight. Returns the rows changed and their
        scores. (Stopping one knot earlier the same way made the car overshoot its stop by ~1 cm in
        a junction, and in two lab-map runs collide with a crossing car, so stops are not changed.)"""
        sr = np.hypot(right[rows, 2], right[rows, 3])
        go = starting & ~stopping & (sr > 0)
        out = np.zeros(rows.size, dtype=bool)
        score = np.full(rows.size, np.inf)
        if not go.any():
            return out, score
        r = rows[go]
        d1 = np.hypot(*(right[r, :2] - knot[r, :2]).T)
        p = right[r, :2] - d1[:, None] * right[r, 2:] / sr[go, None]
        zero = np.zeros_like(p)
        k1, a1 = _segment_maxima(left[r, :2], left[r, 2:], p, zero, np.full(r.size, dt1), 16)
        k2, a2 = _segment_maxima(p, zero, right[r, :2], right[r, 2:], np.full(r.size, dt2), 16)
        score[go] = np.maximum.reduce([k1 / GUARD_CURVATURE, a1 / GUARD_ACCEL, k2 / GUARD_CURVATURE, a2 / GUARD_ACCEL])
        out[go] = score[go] < found[go]
        take = out[go]
        knot[r[take], :2], knot[r[take], 2:] = p[take], 0.0
        return out, score

    @staticmethod
    def _point_along(p: np.ndarray, rows: np.ndarray, direction: np.ndarray, speed: np.ndarray) -> None:
        """Turn the velocity of ``p[rows]`` onto ``direction`` (where it has one), keeping its speed."""
        n = np.hypot(direction[:, 0], direction[:, 1])
        ok = n > 1e-12
        idx = np.flatnonzero(rows)[ok]
        p[idx, 2:] = direction[ok] / n[ok, None] * speed[idx, None]

    def window(self, t_now_ns: int, max_points: int = 100):
        """Index range to send at ``t_now_ns``: the newest past point and every later one."""
        first = max(int(np.searchsorted(self.t_ns, t_now_ns, side="right")) - 1, 0)
        last = min(self.t_ns.size, first + max_points)
        return first, last
