"""Route to trajectory: each agent turns SUMO's plan of its car into timed Hermite points.

SUMO decides where every controlled car goes (lane-level route, car
following, right of way) and runs ahead of the cars by the planning lead.
Every trajectory period the agent samples its car's SUMO state at SUMO's
time and turns it into one trajectory point; the runner streams the newest
past point plus all points up to the lead to the car.

The default agent does not use SUMO's x, y directly: SUMO lane shapes are
polylines whose kinks would put curvature spikes into the spline. It places
the car on a smoothed copy of each lane's centre line (see
:class:`LaneGeometry`), at SUMO's lane position and lateral offset, with
the velocity along the smoothed tangent. The same geometry
gives each lane the top speed that keeps lateral acceleration below the
bound, which SUMO is told, so cars slow down before curves.

A user agent subclasses :class:`Agent` and overrides :meth:`Agent.plan`
(and, to steer SUMO, :meth:`Agent.before_step`); see ``agents/``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize
from scipy.ndimage import gaussian_filter1d

from .routing import SumoWorld, VehicleArrays
from ._akima import makima
from ._plan_kernels import _screen_kernel
from .trajectory_checks import _segment_maxima, sampled_maxima

SAMPLE_SPACING = 0.01  #: m between samples of the smoothed centre lines
FIELD_WIDTH = 0.25  #: m; how gradually the smoothing width changes along a path (a fast change bends it)


@dataclass(frozen=True)
class PlannerConfig:
    period_ns: int = 200_000_000  #: time between trajectory points (100..400 ms)
    lead_ns: int = 1_600_000_000  #: how far SUMO (and the newest point) runs ahead of the cars
    lateral_accel: float = 1.0  #: m/s^2, bound on v^2 kappa used for lane speed limits
    smoothing_sigma: float = 0.03  #: m, Gaussian smoothing of lane centre lines (LaneGeometry)
    max_points: int = 100

    def __post_init__(self) -> None:
        if not 100_000_000 <= self.period_ns <= 400_000_000:
            raise ValueError(f"trajectory period {self.period_ns / 1e6:g} ms is outside 100..400 ms")
        if self.lead_ns < 1_000_000_000 + self.period_ns:
            raise ValueError(f"planning lead {self.lead_ns / 1e9:g} s must be at least 1 s plus one period "
                             f"({(1_000_000_000 + self.period_ns) / 1e9:g} s) so every message leads by 1 s")
        if self.lateral_accel <= 0:
            raise ValueError("lateral_accel must be > 0")


def _length(shape: np.ndarray) -> float:
    return float(np.hypot(*np.diff(shape, axis=0).T).sum()) if len(shape) > 1 else 0.0


def _heading(shape: np.ndarray, at_end: bool) -> float:
    d = shape[-1] - shape[-2] if at_end else shape[1] - shape[0]
    return float(np.arctan2(d[1], d[0]))


def _densify_straights(pts: np.ndarray, longer: float = 0.15, step: float = 0.05) -> np.ndarray:
    """Subdivide polyline segments longer than ``longer`` (straight roads) so the cubic keeps them straight."""
    a, d_ab = pts[:-1], pts[1:] - pts[:-1]
    d = np.hypot(d_ab[:, 0], d_ab[:, 1])
    n = np.where(d > longer, np.ceil(d / step), 1).astype(np.int64)  # points per segment (its end included)
    first = np.cumsum(n) - n
    k = np.arange(int(n.sum()), dtype=np.int64) - np.repeat(first, n) + 1  # 1..n within each segment
    frac = k / np.repeat(n, n)
    return np.concatenate([pts[:1], np.repeat(a, n, axis=0) + np.repeat(d_ab, n, axis=0) * frac[:, None]])


def _columns(arrays: list) -> np.ndarray:
    """Arrays (n_k, w) side by side as columns (max n_k, w * K), each padded with its last row."""
    n, w = max(a.shape[0] for a in arrays), arrays[0].shape[1]
    out = np.empty((n, w * len(arrays)))
    for j, a in enumerate(arrays):
        out[: a.shape[0], w * j : w * (j + 1)] = a
        out[a.shape[0] :, w * j : w * (j + 1)] = a[-1]
    return out


def _column_gradient(f: np.ndarray, sizes: list, w: int) -> np.ndarray:
    """``np.gradient(f[:n_k, columns of k], SAMPLE_SPACING, axis=0)`` of every column group k (``w``
    columns each, the first ``sizes[k]`` rows real) in one call; the last real row of a shorter group
    is the one-sided difference of its last two rows, as ``np.gradient`` takes it at the end."""
    g = np.gradient(f, SAMPLE_SPACING, axis=0)
    short = [(n, j) for j, n in enumerate(sizes) if n < f.shape[0]]
    if short:
        rows = np.repeat(np.array([n for n, _ in short]), w)
        cols = (w * np.array([j for _, j in short])[:, None] + np.arange(w)).ravel()
        tails = np.stack([f[rows - 2, cols], f[rows - 1, cols]])
        g[rows - 1, cols] = np.gradient(tails, SAMPLE_SPACING, axis=0)[1]
    return g


class LaneGeometry:
    """Smoothed centre lines of lanes, each in the context of the lanes driven around it.

    A lane's geometry is smoothed together with the lanes driven just before
    and after it (a key ``(p2, p1, lane, n1, n2)``; missing neighbours are
    filled with the straightest continuation), resampled every 1 cm and
    Gaussian-smoothed. Keying by the lanes actually driven makes both sides
    of a join identical where it matters, so the path stays smooth across
    splits and merges (SUMO nets, the lab map among them, have kinks where
    lanes meet). ``sigma`` trades curvature for deviation from the lane: on
    the lab map 8 cm gives at most 2.9/m and 1.2 cm. Entries are cached and
    concatenated, so lookups for the whole fleet are one vectorized call.
    """

    def __init__(self, shapes: dict[str, np.ndarray], lengths: dict[str, float],
                 successors: dict[str, list[str]] | None = None, sigma: float = 0.08, context: float = 0.5,
                 back: float = 0.3, curvature_limit: float = 2.7, max_deviation: float = 0.03):
        self.shapes = {k: np.asarray(v, dtype=float) for k, v in shapes.items() if len(v) >= 2}
        self.lengths = lengths
        self.successors = successors or {}
        self.predecessors: dict[str, list[str]] = {}
        for lane, nxt in sorted(self.successors.items()):
            for n in nxt:
                self.predecessors.setdefault(n, []).append(lane)
        self.sigma, self.context, self.back, self.curvature_limit = sigma, context, back, curvature_limit
        self.max_deviation = max_deviation
        self._required: dict[str, float] = {}
        self._base: dict[str, float] = {}
        self.keys: dict[tuple, int] = {}
        self._xy, self._heading, self._kappa, self._stretch = [], [], [], []
        self._offsets, self._counts, self._ratio, self._back, self._dev, self._h = [], [], [], [], [], []
        self._size = 0
        self._dirty = True
        self.lanes = sorted(self.shapes)
        self._shape_length: dict[str, float] = {}  # _length of each shape, computed once
        self._window: dict[tuple, tuple] = {}  # key -> samples around a short lane's end (window_curvature)
        self._by_context: dict[tuple, tuple] = {}  # filled context (lanes before, lane, lanes after) -> first key

    #: the contexts of lanes shorter than this (m) keep their curvature around the lane's end when they
    #: are built, for :meth:`window_curvature` (the intersection manager asks about short ports, whose contexts
    #: the speed limits built already; rebuilding them was ~5 % of a 1000-car loop)
    WINDOW_KEEP_LENGTH = 1.0
    WINDOW_REACH = 0.2  #: m either side of such a lane's end whose curvature is kept (~0.6 KB a context)
    _META_ROWS = 1024  #: first capacity of the per-entry arrays (``_arrays``)

    def _len(self, lane: str) -> float:
        got = self._shape_length.get(lane)
        if got is None:
            got = self._shape_length[lane] = _length(self.shapes[lane])
        return got

    # --- building entries -------------------------------------------------------------

    def _chain(self, lane: str, forward: bool, length: float) -> list[str]:
        graph = self.successors if forward else self.predecessors
        out, total, cur = [], 0.0, lane
        while total < length:
            options = [n for n in graph.get(cur, []) if n in self.shapes and n not in out and n != lane]
            if not options:
                break
            h = _heading(self.shapes[cur], at_end=forward)
            cur = min(options, key=lambda n: (abs((_heading(self.shapes[n], at_end=not forward) - h + np.pi) % (2 * np.pi) - np.pi), n))
            out.append(cur)
            total += self._len(cur)
        return out

    #: smoothing widths tried, smallest first, until a lane is below ``curvature_limit``
    SIGMA_LADDER = (1.0, 1.5, 2.25, 3.4, 5.0, 7.5)

    def _base_sigma(self, lane: str) -> float:
        """The smallest smoothing (a step of SIGMA_LADDER x sigma) that keeps ``lane`` below
        ``curvature_limit`` with its straightest context and one width throughout."""
        got = self._base.get(lane)
        if got is None:
            got = self.sigma * self.SIGMA_LADDER[-1]
            for f in self.SIGMA_LADDER:
                _, _, k, _, h, b, _ = self._build((None, None, lane, None, None), self.sigma * f)
                if np.abs(k[int(round(b / h)):]).max(initial=0.0) <= self.curvature_limit:
                    got = self.sigma * f
                    break
            self._base[lane] = got
        return got

    def _contexts(self, lane: str) -> list[tuple]:
        """The keys of ``lane`` with each lane that can be driven just before and just after it."""
        preds = [p for p in self.predecessors.get(lane, []) if p in self.shapes] or [None]
        succs = [n for n in self.successors.get(lane, []) if n in self.shapes] or [None]
        return [(None, p, lane, n, None) for p in sorted(preds, key=str) for n in sorted(succs, key=str)]

    def required_sigma(self, lane: str) -> float:
        """The smoothing width of ``lane``: at least its :meth:`_base_sigma`, raised a ladder step at a
        time until every context it can be driven in (each predecessor x each successor, smoothed as a
        field with the neighbours' base widths) stays below ``curvature_limit``. Both checks matter:
        on the lab map a 0.1 m port between two tight junction curves is straight in its straightest
        context (1.4/m) and 3.8/m in the one cars drive. Smoothing cuts corners, which
        ``deviation`` reports, by at most ``max_deviation``. (Curvature here is per metre of the
        lane; along a cut corner's shorter line it is up to ~8 % higher: p34 2.63 -> 2.86/m.)"""
        got = self._required.get(lane)
        if got is None:
            base = self._base_sigma(lane)
            contexts = self._contexts(lane)
            got = base
            for s in [self.sigma * f for f in self.SIGMA_LADDER if self.sigma * f >= base - 1e-12]:
                built = [self._build(ctx, None, {lane: s}) for ctx in contexts]
                if s > base and max(bl[3] for bl in built) > self.max_deviation:
                    break  # cutting the corner further would bring the car too close to other lanes
                got = s
                if max(float(np.abs(k[int(round(b / h)):]).max(initial=0.0)) for _, _, k, _, h, b, _ in built) \
                        <= self.curvature_limit:
                    break
            self._required[lane] = got
        return got

    def entry(self, key: tuple) -> int:
        """Entry id of ``key`` = (p2, p1, lane, n1, n2), built on first use."""
        eid = self.keys.get(key)
        if eid is not None:
            return eid
        if not self._alias(key):
            self._add(key, self._build(key, None))
        return self.keys[key]

    def entries(self, keys) -> list[int]:
        """Entry ids of ``keys``, the missing ones built together: the same bits as :meth:`entry`
        one key at a time (:meth:`_build_many`), for a fraction of the numpy and scipy calls."""
        todo = [k for k in dict.fromkeys(keys) if k not in self.keys]
        todo = [k for k in todo if not self._alias(k)]
        if len(todo) == 1:
            self.entry(todo[0])
        elif todo:
            for key, built in zip(todo, self._build_many(todo)):
                self._add(key, built)
        return [self.keys[k] for k in keys]

    def _add(self, key: tuple, built: tuple) -> None:
        xy, heading, kappa, dev, h, b, ratio = built
        stretch = np.hypot(*np.gradient(xy, h, axis=0).T) if len(xy) >= 2 else np.ones(len(xy))
        eid = len(self._counts)
        self.keys[key] = eid
        self._xy.append(xy)
        self._heading.append(heading)
        self._kappa.append(kappa)
        self._stretch.append(stretch * ratio)
        self._offsets.append(self._size)
        self._counts.append(len(xy))
        self._ratio.append(ratio)
        self._back.append(b)
        self._h.append(h)
        self._dev.append(dev)
        self._size += len(xy)
        self._dirty = True

    def _build(self, key: tuple, sigma: float | None, override: dict[str, float] | None = None,
               full: bool = False):
        """Smoothed samples of the lane of ``key`` in its context, with ``sigma``.

        ``sigma=None``: each lane's own :meth:`required_sigma`, as a field along the
        path (itself smoothed over 10 cm), so that two entries sharing a stretch of lanes
        smooth it identically, whatever else their windows hold.

        Returns (xy, heading, curvature, deviation, spacing, back, ratio) at
        the entry's samples (the first back/spacing of them lie before the lane).
        """
        lane = key[2]
        before, after, shape, lb, ll, grid, raw = self._raw(key)
        if sigma is None and self.sigma > 0:
            sm = self._variable_smooth(raw, grid, [l for l in before] + [lane] + [l for l in after], override)
        elif sigma:
            sm = gaussian_filter1d(raw, sigma / SAMPLE_SPACING, axis=0, mode="nearest")
        else:
            sm = raw
        d1 = np.gradient(sm, SAMPLE_SPACING, axis=0)
        heading = np.unwrap(np.arctan2(d1[:, 1], d1[:, 0]))
        kappa = np.gradient(heading, SAMPLE_SPACING)
        return self._samples(key, lb, ll, grid, raw, sm, heading, kappa, sigma is None and override is None, full)

    def _samples(self, key, lb, ll, grid, raw, sm, heading, kappa, keep_window: bool, full: bool = False):
        """The rest of :meth:`_build`, from the smoothed context ``sm`` and its ``heading``, ``kappa``."""
        lane = key[2]
        if keep_window and ll < self.WINDOW_KEEP_LENGTH:
            # (window_curvature asks about short lanes again, around their end)
            rel = grid - lb
            i0, i1 = (int(i) for i in np.searchsorted(rel, [ll - self.WINDOW_REACH, ll + self.WINDOW_REACH]))
            i0, i1 = max(i0 - 1, 0), min(i1 + 1, rel.size)
            self._window[key] = (rel[i0:i1].copy(), np.abs(kappa[i0:i1]), i0 == 0, i1 == rel.size)
        if full:  # the whole context: its sample grid, curvature there, where the lane starts
            return grid, kappa, lb
        # samples h <= 1 cm apart, exactly at the lane's start and end, plus up to `back` before it
        m = max(2, int(np.ceil(ll / SAMPLE_SPACING)) + 1)
        h = ll / (m - 1) if ll > 0 else SAMPLE_SPACING
        nb = int(min(self.back, lb) // h)
        b = nb * h
        q = lb + h * np.arange(-nb, m)
        xy = np.stack([np.interp(q, grid, sm[:, 0]), np.interp(q, grid, sm[:, 1])], -1)
        inside = q >= lb
        exact = np.stack([np.interp(q[inside], grid, raw[:, 0]), np.interp(q[inside], grid, raw[:, 1])], -1)
        sumo_len = self.lengths.get(lane, ll)
        k = np.interp(q, grid, kappa)
        dev = float(np.hypot(*(xy[inside] - exact).T).max()) if inside.any() else 0.0
        return xy, np.interp(q, grid, heading), k, dev, h, b, (ll / sumo_len if sumo_len > 0 else 1.0)

    def _build_many(self, keys: list) -> list:
        """``[self._build(key, None) for key in keys]``, bit for bit, with the smoothing, gradients and
        unwrap of all contexts done in a few calls on their samples stacked as columns: a context
        shorter than the longest is padded with its last sample (what ``mode="nearest"`` extends
        it with, so the Gaussian sees the same values), the gradients' last sample of each column
        comes from its own last two samples (the one-sided difference ``np.gradient`` takes at an
        end), and ``np.unwrap``/``cumsum`` run down each column. These calls cost the same for one
        context as for a hundred (at 1000 cars ~70 contexts are new per plan); the cubic of
        :meth:`_raw` and the resampling stay per context."""
        if self.sigma <= 0:
            return [self._build(key, None) for key in keys]
        if any(self._raw(key)[5].size < 2 for key in keys):  # (np.gradient needs two samples)
            return [self._build(key, None) for key in keys]
        ctx, groups = [], {}
        for key in keys:
            before, after, shape, lb, ll, grid, raw = self._raw(key)
            lanes = [l for l in before] + [key[2]] + [l for l in after]
            levels = sorted(set(np.array([self.required_sigma(l) for l in lanes]).tolist()))
            c = [key, lb, ll, grid, raw, None]
            if len(levels) == 1:
                groups.setdefault(levels[0], []).append(c)
            else:
                c[5] = self._variable_smooth(raw, grid, lanes)
            ctx.append(c)
        for level, cs in groups.items():
            sm = gaussian_filter1d(_columns([c[4] for c in cs]), np.float64(level) / SAMPLE_SPACING, axis=0,
                                   mode="nearest")
            for j, c in enumerate(cs):
                c[5] = sm[: c[3].size, 2 * j : 2 * j + 2]
        sizes = [c[3].size for c in ctx]
        d1 = _column_gradient(_columns([c[5] for c in ctx]), sizes, 2)
        heading = np.unwrap(np.arctan2(d1[:, 1::2], d1[:, 0::2]), axis=0)
        kappa = _column_gradient(heading, sizes, 1)
        return [self._samples(c[0], c[1], c[2], c[3], c[4], c[5], heading[:n, j], kappa[:n, j], True)
                for j, (c, n) in enumerate(zip(ctx, sizes))]

    #: contexts whose resampled centre line ``_raw`` keeps (the smoothing-width searches build
    #: each context several times, with different widths, shortly one after the other)
    RAW_CACHE = 4096

    def _filled(self, key: tuple) -> tuple[list, list]:
        """The lanes before and after ``key``'s lane that its context smooths over: the key's own,
        missing context filled with the straightest continuation."""
        p2, p1, lane, n1, n2 = key
        before = [l for l in (p2, p1) if l in self.shapes]
        after = [l for l in (n1, n2) if l in self.shapes]
        reach = lambda ls: sum(self._len(l) for l in ls)  # noqa: E731
        if reach(before) < self.context:
            start = before[0] if before else lane
            before = self._chain(start, False, self.context - reach(before))[::-1] + before
        if reach(after) < self.context:
            start = after[-1] if after else lane
            after = after + self._chain(start, True, self.context - reach(after))
        return before, after

    def _alias(self, key: tuple) -> bool:
        """Give ``key`` the entry of an earlier key with the same filled context (the same lanes
        before, the lane, the same lanes after), if there is one: a build depends on those alone,
        so it would give the same bits. (15 % of the new keys on the lab map, e.g. a key naming
        the lane the straightest continuation would have filled in.)"""
        before, after = self._filled(key)
        seq = (tuple(before), key[2], tuple(after))
        first = self._by_context.setdefault(seq, key)
        if first == key or first not in self.keys:
            return False
        self.keys[key] = self.keys[first]
        if first in self._window:
            self._window[key] = self._window[first]
        return True

    def _raw(self, key: tuple):
        """The part of ``_build`` that depends on ``key`` alone: the context's lanes, its
        densified polyline through a local cubic on a 1 cm grid, where the lane starts, its length."""
        cache = self.__dict__.setdefault("_raw_cache", {})
        got = cache.pop(key, None)
        if got is None:
            lane = key[2]
            before, after = self._filled(key)
            reach = lambda ls: sum(self._len(l) for l in ls)  # noqa: E731
            shape = self.shapes[lane]
            parts = [self.shapes[l] for l in before] + [shape] + [self.shapes[l] for l in after]
            pts = self._densified([l for l in before] + [lane] + [l for l in after], parts)
            u = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
            keep = np.concatenate([[True], np.diff(u) > 1e-9])
            pts, u = pts[keep], u[keep]
            lb = reach(before)
            ll = self._len(lane)
            grid = np.arange(0.0, u[-1] + SAMPLE_SPACING, SAMPLE_SPACING)
            if len(u) >= 3:
                # a local cubic through the vertices recovers the curve a coarse polyline samples
                # (netconvert's junction curves have vertices ~10 cm apart); modified Akima does not
                # overshoot at real corners, where the Gaussian below rounds it off
                # (scipy's Akima1DInterpolator(u, pts, method="makima"), bit for bit, in one compiled call)
                raw = makima(u, pts, np.minimum(grid, u[-1]))
            else:
                raw = np.stack([np.interp(grid, u, pts[:, 0]), np.interp(grid, u, pts[:, 1])], -1)
            for arr in (grid, raw):
                arr.setflags(write=False)  # shared by every build of this context
            got = (before, after, shape, lb, ll, grid, raw)
            if len(cache) >= self.RAW_CACHE:
                del cache[next(iter(cache))]  # the least recently used
        cache[key] = got  # (re)inserted last: most recently used
        return got

    def _densified(self, lanes: list[str], parts: list[np.ndarray]) -> np.ndarray:
        """``_densify_straights`` of the lanes' shapes joined (each after the first without its first
        vertex), from each lane's own densified segments: a segment's subdivision depends on its two
        ends alone, so this is the same where each lane starts exactly where the one before ends
        (SUMO's shapes do); elsewhere, the joined polyline is densified as it is."""
        for a, b in zip(parts, parts[1:]):
            if a[-1].tobytes() != b[0].tobytes():
                return _densify_straights(np.concatenate([parts[0]] + [q[1:] for q in parts[1:]]))
        cache = self.__dict__.setdefault("_dense", {})
        segs = []
        for lane in lanes:
            got = cache.get(lane)
            if got is None:
                got = cache[lane] = _densify_straights(self.shapes[lane])[1:]
            segs.append(got)
        return np.concatenate([parts[0][:1]] + segs)

    def _variable_smooth(self, raw: np.ndarray, grid: np.ndarray, lanes: list[str],
                         override: dict[str, float] | None = None) -> np.ndarray:
        """Gaussian smoothing whose width follows the lanes' required widths along the path
        (``override``: while a lane's width is being chosen, it and its neighbours' base widths)."""
        ends = np.cumsum([self._len(l) for l in lanes])
        which = np.minimum(np.searchsorted(ends, grid, side="right"), len(lanes) - 1)
        width = (lambda l: override.get(l) or self._base_sigma(l)) if override is not None else self.required_sigma
        per_lane = np.array([width(l) for l in lanes])
        levels = np.array(sorted(set(per_lane.tolist())))
        if levels.size == 1:
            return gaussian_filter1d(raw, levels[0] / SAMPLE_SPACING, axis=0, mode="nearest")
        field = gaussian_filter1d(per_lane[which], FIELD_WIDTH / SAMPLE_SPACING, mode="nearest")
        smoothed = np.stack([gaussian_filter1d(raw, lv / SAMPLE_SPACING, axis=0, mode="nearest") for lv in levels])
        j = np.clip(np.searchsorted(levels, field, side="right") - 1, 0, levels.size - 2)
        w = np.clip((field - levels[j]) / (levels[j + 1] - levels[j]), 0.0, 1.0)[:, None]
        k = np.arange(grid.size)
        return (1 - w) * smoothed[j, k] + w * smoothed[j + 1, k]

    def _arrays(self):
        """The concatenated sample arrays, grown in place: entries keep being added while
        cars reach new lane sequences, and re-concatenating everything each time was a tenth
        of a 1000-car run."""
        if self._dirty:
            done = getattr(self, "_flushed", 0)
            cap = getattr(self, "_cap", 0)
            if self._size > cap:  # (by half: old and new arrays exist together while growing)
                cap = max(self._size, cap + cap // 2, 4096)
                xy, heading, kappa, stretch = np.zeros((cap, 2)), np.zeros(cap), np.zeros(cap), np.zeros(cap)
                if done:
                    used = self._offsets[done - 1] + self._counts[done - 1]
                    xy[:used], heading[:used], kappa[:used] = self.xy[:used], self.heading[:used], self.kappa[:used]
                    stretch[:used] = self.stretch[:used]
                self.xy, self.heading, self.kappa, self.stretch, self._cap = xy, heading, kappa, stretch, cap
            for e in range(done, len(self._counts)):
                a, b = self._offsets[e], self._offsets[e] + self._counts[e]
                self.xy[a:b], self.heading[a:b], self.kappa[a:b] = self._xy[e], self._heading[e], self._kappa[e]
                self.stretch[a:b] = self._stretch[e]
                self._xy[e] = self._heading[e] = self._kappa[e] = self._stretch[e] = None  # (one copy is enough)
            # per-entry values, also grown in place (np.array of the whole lists each time was
            # another tenth of a 1000-car run): views of the first len(entries) rows
            n = len(self._counts)
            meta = getattr(self, "_meta", None)
            if meta is None or n > meta[0].shape[0]:
                m = max(n, 2 * (0 if meta is None else meta[0].shape[0]), self._META_ROWS)
                grown = (np.zeros(m, dtype=np.int64), np.zeros(m, dtype=np.int64), np.zeros(m), np.zeros(m), np.zeros(m))
                if meta is not None:
                    for g, old in zip(grown, meta):
                        g[:done] = old[:done]
                meta = self._meta = grown
            for arr, values in zip(meta, (self._offsets, self._counts, self._ratio, self._back, self._h)):
                arr[done:n] = values[done:n]
            self.offsets, self.counts, self.ratio, self.back_m, self.spacing = (arr[:n] for arr in meta)
            self._flushed = n
            self._dirty = False

    def window_curvature(self, key: tuple, s0: float, s1: float) -> float:
        """Largest curvature of ``key``'s smoothed line between ``s0`` and ``s1`` m from the start of
        its lane (negative: on the lanes before it; beyond its length: after it)."""
        got = self._window.get(key)
        if got is not None:
            rel, ak, from_start, to_end = got  # kept samples: every sample of the window, if it lies within
            if (from_start or rel[0] < s0) and (to_end or rel[-1] > s1):
                return float(ak[(rel >= s0) & (rel <= s1)].max(initial=0.0))
        grid, kappa, lb = self._build(key, None, full=True)
        sel = (grid - lb >= s0) & (grid - lb <= s1)
        return float(np.abs(kappa[sel]).max(initial=0.0))

    def lane_entry(self, lane: str) -> int:
        """The entry of a lane with its straightest context (for lane-wide properties)."""
        return self.entry((None, None, lane, None, None))

    def max_curvature(self, lane: str) -> float:
        """Largest curvature of ``lane`` in any context it can be driven in (for its speed limit)."""
        out = 0.0
        for key in self._contexts(lane):
            k = self.entry_curvature(self.entry(key))
            out = max(out, float(np.abs(k).max(initial=0.0)))
        return out

    def entry_curvature(self, eid: int) -> np.ndarray:
        """Curvature of an entry's smoothed line along its lane (the samples before it left out)."""
        self._arrays()
        a = self._offsets[eid] + int(round(self._back[eid] / self._h[eid]))
        return self.kappa[a : self._offsets[eid] + self._counts[eid]]

    def deviation(self, eid: int) -> float:
        """Largest distance of an entry's smoothed line from its lane shape, m."""
        return self._dev[eid]

    def lane_deviation(self, lane: str) -> float:
        """Largest distance of ``lane``'s smoothed line from its shape in any context, m."""
        return max(self._dev[self.entry(key)] for key in self._contexts(lane))

    def locate(self, entries: np.ndarray, lane_pos: np.ndarray, lateral: np.ndarray, behind: float = 0.0,
               with_rate: bool = False):
        """Points ``behind`` m back from SUMO lane positions (on the entries' lines), with lateral offsets.

        Returns positions (n, 2), unit tangents (n, 2) and unit normals (n, 2); ``with_rate``
        also the metres of smoothed line per metre of SUMO lane there (below 1 where smoothing
        cuts a corner: a car's speed along its points is SUMO's speed times this rate).
        """
        self._arrays()
        idx = np.asarray(entries, dtype=np.int64)
        ok = idx >= 0
        idx = np.where(ok, idx, 0)
        f = (np.nan_to_num(lane_pos) * self.ratio[idx] - behind + self.back_m[idx]) / self.spacing[idx]
        f = np.clip(f, 0.0, self.counts[idx] - 1.0)
        i0 = np.clip(np.floor(f).astype(np.int64), 0, np.maximum(self.counts[idx] - 2, 0))
        w = np.clip(f - i0, 0.0, 1.0)
        g0 = self.offsets[idx] + i0
        g1 = np.minimum(g0 + 1, self.offsets[idx] + self.counts[idx] - 1)
        xy = (1 - w)[:, None] * self.xy[g0] + w[:, None] * self.xy[g1]
        head = (1 - w) * self.heading[g0] + w * self.heading[g1]
        tangent = np.stack([np.cos(head), np.sin(head)], -1)
        normal = np.stack([-tangent[:, 1], tangent[:, 0]], -1)
        xy = xy + normal * np.nan_to_num(lateral)[:, None]
        xy[~ok] = np.nan
        if with_rate:
            return xy, tangent, normal, (1 - w) * self.stretch[g0] + w * self.stretch[g1]
        return xy, tangent, normal


class Agent:
    """Turns SUMO's state of the controlled cars into one trajectory point each per period.

    Override :meth:`plan` to change what is sent, :meth:`before_step` to
    steer SUMO (speeds, lanes, targets). Both see the whole fleet as arrays.
    The default follows the lanes each car's route actually uses (internal
    junction lanes included), smoothed in that context (:class:`LaneGeometry`),
    and refers every point to the car's centre (SUMO positions are front bumpers).
    """

    def setup(self, world: SumoWorld, config: PlannerConfig) -> None:
        """Called once after the vehicles are inserted."""
        import libsumo

        self.world = world
        self.config = config
        shapes = world.lane_shapes()
        lengths = {l: libsumo.lane.getLength(l) for l in shapes}
        self._links = {l: [(link[0], link[4]) for link in libsumo.lane.getLinks(l)] for l in shapes}
        successors = {l: [via or to for to, via in links] for l, links in self._links.items()}
        self.geometry = LaneGeometry(shapes, lengths, successors, sigma=config.smoothing_sigma)
        self.half_length = world.controlled_type.length / 2
        n = len(world.controlled)
        self.paths: list[list[str]] = [[] for _ in range(n)]
        self.path_index = np.zeros(n, dtype=np.int64)
        self.lane_now = [""] * n
        self.entries = np.full(n, -1, dtype=np.int64)
        # the lane before, for points (the car's centre) that still lie on it
        self.prev_entries = np.full(n, -1, dtype=np.int64)
        self.prev_length = np.zeros(n)
        self._lengths = lengths
        # the lateral offset the points use: SUMO's, filtered along the distance driven (SUMO's
        # continuous lane change moves sideways at a constant speed, even standing: a kink in
        # heading the cars cannot drive)
        self.lat = np.zeros(n)
        self.dlat = np.zeros(n)  # d lat / d s
        self.lat_sumo = np.zeros(n)  # SUMO's offset at the last plan, on ``lat_lane``
        self.lat_lane = [""] * n
        self._limit_lane_speeds(world, config)
        self.lane_changes = any(libsumo.edge.getLaneNumber(e) > 1 for e in libsumo.edge.getIDList() if not e.startswith(":"))
        if self.lane_changes:  # SUMO keeps lateral gaps for a box that does not turn: a car changing
            # lanes is yawed by up to atan(LAT_SPEED_FACTOR), its corners that much further out
            from .routing import CONTROLLED_TYPE

            t = world.controlled_type
            libsumo.vehicletype.setWidth(CONTROLLED_TYPE, t.width + t.length * LAT_SPEED_FACTOR)
            for v in world.controlled:  # they stand until released: the bound of a standing car from now
                # (the runner steps SUMO over the planning lead before the first before_step; at the
                # type's lateral speed a held twin slid a whole lane away from its car)
                libsumo.vehicle.setMaxSpeedLat(v, LAT_SPEED_STANDING)

    def _limit_lane_speeds(self, world: SumoWorld, config: PlannerConfig) -> None:
        """Tell SUMO each lane's top speed so that v^2 kappa stays below the lateral bound."""
        import libsumo

        self.lane_speed = {}
        for lane in self.geometry.lanes:
            k = self.geometry.max_curvature(lane)
            limit = libsumo.lane.getMaxSpeed(lane)
            if k > 1e-6:
                limit = min(limit, float(np.sqrt(config.lateral_accel / k)))
            limit = max(limit, 0.1)
            libsumo.lane.setMaxSpeed(lane, limit)
            self.lane_speed[lane] = limit
        world.network_changed()  # (travel times changed: SUMO's fastest routes may too)

    def _lanes_ahead(self, lane: str, route: tuple, route_index: int, count: int = 8) -> list[str]:
        """The lanes a car on ``lane`` drives next along its route (internal lanes included)."""
        import libsumo

        out, cur, r = [], lane, route_index  # r: route index of the edge `cur` is on, or came from
        while len(out) < count:
            links = self._links.get(cur, [])
            if cur.startswith(":"):
                if not links:
                    break
                to, via = links[0]
                if not via:  # leaving the junction onto the next edge of the route
                    r += 1
                cur = via or to
            else:
                if r + 1 >= len(route):
                    break
                match = [(to, via) for to, via in links if libsumo.lane.getEdgeID(to) == route[r + 1]]
                if not match:
                    break  # a lane change comes first; the path is rebuilt when it happens
                to, via = match[0]
                if not via:
                    r += 1
                cur = via or to
            out.append(cur)
        return out

    def route_changed(self, vehicle_ids) -> None:
        """Vehicles whose SUMO route was changed (a detour): their lanes ahead are re-read."""
        index = {v: i for i, v in enumerate(self.world.controlled)}
        for v in vehicle_ids:
            i = index.get(v)
            if i is not None:
                # drop the old lanes ahead; the current lane keeps its geometry (switching it
                # under a moving car would jump its points), the next lane starts the new path
                self.paths[i] = self.paths[i][: int(self.path_index[i]) + 1]

    def moved(self, vehicle_ids) -> None:
        """Vehicles put elsewhere in SUMO (``moveToXY``): their paths are rebuilt from where they are."""
        index = {v: i for i, v in enumerate(self.world.controlled)}
        for v in vehicle_ids:
            i = index.get(v)
            if i is not None:
                self.paths[i], self.path_index[i], self.lane_now[i] = [], 0, ""
                self.prev_entries[i] = -1
                self.lat_lane[i] = ""

    def _update_paths(self, state: VehicleArrays) -> None:
        import libsumo

        changed = []  # (car, key of its lane, key of the lane before or None)
        for i, lane in enumerate(state.lane):
            if lane == self.lane_now[i] or not lane:
                continue
            path = self.paths[i]
            j0 = int(self.path_index[i])
            try:
                j = path.index(lane, j0, j0 + 8)
            except ValueError:
                j = -1
            if j < 0 or j + 3 >= len(path):
                vid = self.world.controlled[i]
                route, r = self.world.route_at(vid)
                if j >= 0:
                    behind = path[max(0, j - 2): j]
                else:  # not on the path: it skipped past its end (short lanes) or changed lanes
                    old = path[max(0, j0 - 1):]
                    connected = old and lane in self.geometry.successors.get(old[-1], [])
                    successor = self.lane_now[i] and lane in self.geometry.successors.get(self.lane_now[i], [])
                    behind = old[-2:] if connected else ([self.lane_now[i]] if successor else [])
                    if not behind:  # changed lanes (or moved here): a lane that leads into this one, not
                        # the one beside it (chained end to start, the two made a path doubling back)
                        behind = sorted(self.geometry.predecessors.get(lane, []))[:1]
                path = behind + [lane] + self._lanes_ahead(lane, route, max(r, 0))
                j = len(behind)
                self.paths[i] = path
            self.path_index[i] = j
            self.lane_now[i] = lane
            key = tuple(path[k] if 0 <= k < len(path) else None for k in range(j - 2, j + 3))
            if j >= 1:
                prev = tuple(path[k] if 0 <= k < len(path) else None for k in range(j - 3, j + 2))
                self.prev_length[i] = self._lengths.get(path[j - 1], 0.0)
                changed.append((i, key, prev))
            else:
                changed.append((i, key, None))
        if changed:  # the new contexts of all cars built together (LaneGeometry.entries)
            keys = [k for _, key, prev in changed for k in (key, prev) if k is not None]
            ids = iter(self.geometry.entries(keys))
            for i, key, prev in changed:
                self.entries[i] = next(ids)
                self.prev_entries[i] = -1 if prev is None else next(ids)

    def before_step(self, world: SumoWorld) -> None:
        """Called before every SUMO step. The default leaves SUMO to its own models, except that
        on nets with lane changes a car may move sideways only as fast as its heading allows
        (SUMO's continuous lane change moves at a constant lateral speed, standing too)."""
        if not self.lane_changes:
            return
        import libsumo

        speed = np.nan_to_num(world.controlled_state.speed)
        for i, v in enumerate(world.controlled):
            if v in world.present:
                libsumo.vehicle.setMaxSpeedLat(v, max(LAT_SPEED_STANDING, LAT_SPEED_FACTOR * float(speed[i])))

    def _centre(self, state: VehicleArrays):
        """Each car's centre on its path: on the lane its centre is on (the one before its front's,
        right after a lane change of the front), so a point never switches smoothings mid-lane."""
        self._update_paths(state)
        pos = np.nan_to_num(state.lane_pos)
        back = (pos < self.half_length) & (self.prev_entries >= 0)
        entries = np.where(back, self.prev_entries, self.entries)
        at = np.where(back, self.prev_length + pos - self.half_length, pos)
        behind = np.where(back, 0.0, self.half_length)
        return self.geometry.locate(entries, at, self.lat, behind, with_rate=True)

    def _follow_lateral(self, state: VehicleArrays) -> None:
        """Move the points' lateral offset towards SUMO's, as a critically damped response over the
        distance driven (length ``LANE_CHANGE_LENGTH``). SUMO's lateral speed is bounded by the
        speed (:meth:`before_step`), so its offset changes at most ``LAT_SPEED_FACTOR`` per metre:
        the response rounds the kinks at the start and end of a lane change to well below 1/m and
        lags SUMO by at most 2 x length x factor (2.4 cm; a longer filter left cars that stopped
        mid-change across the lane boundary their twins had crossed, and a car on the other lane
        hit them). Standing, it stays. A lane change re-refers SUMO's offset to the new lane;
        the filter's state is re-referred with it. (Nets without lane changes: always 0.)"""
        if not self.lane_changes:
            return
        lat = np.nan_to_num(state.lateral)
        dt = self.config.period_ns * 1e-9
        for i, lane in enumerate(state.lane):
            old = self.lat_lane[i]
            if lane == old or not lane:
                continue
            if not old:  # new, or put elsewhere: start where SUMO is
                self.lat[i], self.dlat[i] = lat[i], 0.0
            elif lane not in self.geometry.successors.get(old, []) and old not in self.geometry.successors.get(lane, []):
                self.lat[i] += lat[i] - self.lat_sumo[i] - np.nan_to_num(state.lateral_speed[i]) * dt
            self.lat_lane[i] = lane
        self.lat_sumo = lat
        ds = np.nan_to_num(state.speed) * dt
        ell = LANE_CHANGE_LENGTH
        e0, d0 = self.lat - lat, self.dlat
        decay = np.exp(-ds / ell)
        c = d0 + e0 / ell
        self.lat = lat + (e0 + c * ds) * decay
        self.dlat = (d0 - c * ds / ell) * decay

    def plan(self, state: VehicleArrays) -> np.ndarray:
        """One point (px, py, vx, vy) per controlled car, at its centre, at SUMO's current time, (n, 4)."""
        self._follow_lateral(state)
        xy, tangent, normal, rate = self._centre(state)
        speed = np.nan_to_num(state.speed) * rate
        v = tangent * speed[:, None] + normal * (self.dlat * speed)[:, None]
        return np.concatenate([xy, v], axis=1)

    def heading(self, state: VehicleArrays) -> np.ndarray:
        """Heading (rad) of each car's path at its centre."""
        _, tangent, _, _ = self._centre(state)
        return np.arctan2(tangent[:, 1], tangent[:, 0])


LAT_SPEED_FACTOR = 0.15  #: a lane-changing car's lateral speed at most this times its speed (8.5 deg off)
LAT_SPEED_STANDING = 1e-3  #: m/s; (0 leaves a car that must change lanes standing where it stands forever)
LANE_CHANGE_LENGTH = 0.08  #: m; distance over which the points follow SUMO's lateral offset (lag <= 2 x this x LAT_SPEED_FACTOR)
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
