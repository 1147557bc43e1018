"""PlanBuffer's numpy ``_search`` (``RefBuffer``) and its screen alone (``screen_reference``): the
references for the compiled screen (``cpm_traffic.kernels.plan_shaping._screen_kernel``) and the
one-call exact scores of ``cpm_traffic.trajectory.shaping.PlanBuffer``, bit for bit; and its numpy
``_joint`` (``RefJointBuffer``), the reference of the compiled velocities and window scores of
its Nelder-Mead search; and its ``append`` before the knots' speeds were read once
(``RefAppendBuffer``).

These copies stay as they are: changing one changes what the equivalence tests guard.
"""

import numpy as np
from scipy.optimize import minimize

from cpm_traffic.trajectory import shaping
from cpm_traffic.trajectory.shaping import (FINE_ANGLES, FINE_SCALES, GUARD_ACCEL, GUARD_CURVATURE, GUARD_EXACT,
                                            GUARD_SCALES, JOINT_EVALS, JOINT_KNOTS, JOINT_STEP, JOINT_TRIGGER, SCREEN,
                                            BALANCE_SPEED, REST_SPEED, SHAPE_SPEED,
                                            _screen, _segment_maxima)


class RefBuffer(shaping.PlanBuffer):
    """PlanBuffer with the numpy ``_search`` (before the compiled screen, commit 8806781), verbatim."""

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


def screen_reference(left, knot, right, dt1, dt2, rows, stop_follow):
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


class RefJointBuffer(shaping.PlanBuffer):
    """PlanBuffer with the numpy ``_joint`` (before its compiled velocities and scores), verbatim."""

    def _joint(self, new: np.ndarray, dt_new: float, rows: np.ndarray) -> None:
        """``PlanBuffer._joint`` as it was (numpy velocities and scores), verbatim."""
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
        for r in rows:
            seq = knots[:, r].copy()
            tc, sc = np.flatnonzero(turn[:, r]), np.flatnonzero(scale[:, r])
            nt = tc.size

            def velocities(x, seq=seq, tc=tc, sc=sc, nt=nt):  # x: turns (nt), then speed factors (nt + ns)
                v = seq[:, 2:].copy()
                c, s_ = np.cos(x[:nt]), np.sin(x[:nt])
                vt = seq[tc, 2:]
                v[tc] = np.stack([c * vt[:, 0] - s_ * vt[:, 1], s_ * vt[:, 0] + c * vt[:, 1]], -1) * (1 + x[nt:2 * nt, None])
                v[sc] = seq[sc, 2:] * (1 + x[2 * nt:, None])
                return v

            def score(x, seq=seq):
                s_ = seq.copy()
                s_[:, 2:] = velocities(x)
                return float(ratio(s_[:, None], _segment_maxima)[0]) + 1e-3 * float(np.abs(x).sum())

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


class RefAppendBuffer(shaping.PlanBuffer):
    """PlanBuffer with ``append`` as it was before its speeds and masks were computed once, verbatim."""

    def append(self, t_ns: int, points: np.ndarray) -> None:
        """``PlanBuffer.append`` as it was (each speed read where it is used), verbatim."""
        points = np.array(points, dtype=float)
        if self.shape_slow:
            speed = np.hypot(points[:, 2], points[:, 3])
            rest = speed < REST_SPEED
            points[rest, 2:] = 0.0
            if self.points.shape[0]:
                prev = self.points[-1]
                prev_speed = np.hypot(prev[:, 2], prev[:, 3])
                prev_rest = prev_speed == 0.0
                dt = (int(t_ns) - int(self.t_ns[-1])) * 1e-9
                # a slow knot amplifies any misalignment by 1/speed^2: its direction, which the
                # straight segment beside a rest point leaves free, is chosen so that the other
                # segment has zero curvature at it (v_b || 3 d - v_other dt)
                if self.points.shape[0] >= 2:
                    before = self.points[-2]
                    slow_stop = rest & ~prev_rest & (prev_speed < SHAPE_SPEED) & (np.hypot(before[:, 2], before[:, 3]) > 0)
                    if slow_stop.any():
                        want = 3.0 * (prev[slow_stop, :2] - before[slow_stop, :2]) - before[slow_stop, 2:] * dt
                        self._point_along(prev, slow_stop, want, prev_speed)
                # a knot between two moving ones: the direction that balances the curvature of the
                # segments on either side of it (zero on one side is v || 3 d - v_other dt; the
                # balance of the two, for small angles, is their sum), not the path's tangent: one
                # cubic per 200 ms otherwise overshoots a short curvature peak by ~1.3x
                if self.points.shape[0] >= 2:
                    before = self.points[-2]
                    mid = ~rest & ~prev_rest & (np.hypot(before[:, 2], before[:, 3]) > 0) & (prev_speed > BALANCE_SPEED)
                    if mid.any():
                        want = 6.0 * (points[mid, :2] - before[mid, :2]) - 2.0 * dt * (points[mid, 2:] + before[mid, 2:])
                        self._point_along(prev, mid, want, prev_speed)
                # coming to rest: onto the last moving point's tangent
                stop = rest & ~prev_rest
                if stop.any():
                    dist = np.hypot(*(points[stop, :2] - prev[stop, :2]).T)
                    tangent = prev[stop, 2:] / prev_speed[stop, None]
                    target = prev[stop, :2] + dist[:, None] * tangent
                    self.rest_offset[stop] = target - points[stop, :2]
                standing = rest & prev_rest
                points[rest, :2] += self.rest_offset[rest]
                # starting: the last rest point moves behind the first moving point, on its tangent;
                # if that rest point ends a stopping segment it must stay put, and the first moving
                # point turns its velocity onto the chord instead (a short stop-and-go)
                start = ~rest & prev_rest
                # the first moving point after a start (now one knot old): direction for zero
                # curvature at it in the segment to the new point; its rest point follows below
                if self.points.shape[0] >= 2:
                    before = self.points[-2]
                    slow_go = ~rest & ~prev_rest & (prev_speed < SHAPE_SPEED) & (np.hypot(before[:, 2], before[:, 3]) == 0)
                    if self.points.shape[0] >= 3:
                        pinned_rest = np.hypot(self.points[-3][:, 2], self.points[-3][:, 3]) > 0
                        slow_go &= ~pinned_rest  # its rest point ends a stop: it stays, so does the chord rule
                    if slow_go.any():
                        want = 3.0 * (points[slow_go, :2] - prev[slow_go, :2]) - points[slow_go, 2:] * dt
                        self._point_along(prev, slow_go, want, prev_speed)
                        d = np.hypot(*(prev[slow_go, :2] - before[slow_go, :2]).T)
                        u = prev[slow_go, 2:] / prev_speed[slow_go, None]
                        before[slow_go, :2] = prev[slow_go, :2] - d[:, None] * u
                if start.any():
                    before = self.points[-2] if self.points.shape[0] >= 2 else prev
                    pinned = start & (np.hypot(before[:, 2], before[:, 3]) > 0.0)
                    free = start & ~pinned
                    dist = np.hypot(*(points[free, :2] - prev[free, :2]).T)
                    tangent = points[free, 2:] / speed[free, None]
                    prev[free, :2] = points[free, :2] - dist[:, None] * tangent
                    chord = points[pinned, :2] - prev[pinned, :2]
                    norm = np.hypot(chord[:, 0], chord[:, 1])
                    ok = norm > 1e-9
                    rows = np.flatnonzero(pinned)[ok]
                    points[rows, 2:] = chord[ok] / norm[ok, None] * speed[rows, None]
                self.rest_offset[~rest] = 0.0
                del standing
                if self.points.shape[0] >= 2:
                    self._guard(self.points[-2], prev, points, (int(self.t_ns[-1]) - int(self.t_ns[-2])) * 1e-9, dt)
        self.t_ns = np.append(self.t_ns, np.int64(t_ns))[-self.capacity :]
        self.points = np.concatenate([self.points, points[None]])[-self.capacity :]
