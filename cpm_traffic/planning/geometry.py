"""Lane geometry: smoothed centre lines of the lanes a route uses, in the context of its neighbours.

SUMO lane shapes are polylines whose kinks would put curvature spikes into a spline. A car's
path is placed on a smoothed copy of each lane's centre line, joined with the lanes before and
after it on the route (internal junction lanes included), so the trajectory points and their
velocities follow a curve whose curvature the Hermite segments can reproduce. The same
geometry gives each lane the top speed that keeps lateral acceleration within bounds.
"""

from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from cpm_traffic.kernels.akima import makima
from cpm_traffic.kernels.lane_points import _STUB_RATIO, _locate_finish_kernel, _locate_kernel

SAMPLE_SPACING = 0.01  #: m between samples of the smoothed centre lines
FIELD_WIDTH = 0.25  #: m; how gradually the smoothing width changes along a path (a fast change bends it)
#: a lane whose smoothed line is shorter than this share of its SUMO length is a stub (a junction lane
#: SUMO gives more length than its shape): positions before it are not scaled by its ratio (defined
#: beside the compiled locate, which reads it as a constant)
STUB_RATIO = _STUB_RATIO


def _floats(a, n: int) -> bool:
    """``a`` is a float64 array of ``n`` values (what the compiled locate takes as it is)."""
    return isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == (n,)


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
        n = idx.shape[0] if idx.ndim == 1 else -1
        if n > 0 and _floats(lane_pos, n) and _floats(lateral, n) and (_floats(behind, n) or isinstance(behind, float)):
            # (the agent's call every period: two compiled passes and numpy's cosine and sine)
            xy, head, rate, ok = np.empty((n, 2)), np.empty(n), np.empty(n), np.empty(n, dtype=bool)
            _locate_kernel(idx, lane_pos, np.full(n, float(behind)) if isinstance(behind, float) else behind, self.offsets,
                           self.counts, self.ratio, self.back_m, self.spacing, self.xy, self.heading, self.stretch,
                           xy, head, rate, ok)
            tangent, normal = np.empty((n, 2)), np.empty((n, 2))
            _locate_finish_kernel(xy, np.cos(head), np.sin(head), lateral, ok, tangent, normal)
            return (xy, tangent, normal, rate) if with_rate else (xy, tangent, normal)
        return self._locate_numpy(idx, lane_pos, lateral, behind, with_rate)

    def _locate_numpy(self, entries, lane_pos, lateral, behind=0.0, with_rate=False):
        """:meth:`locate` in numpy (the reference of its compiled path: the same bits)."""
        self._arrays()
        idx = np.asarray(entries, dtype=np.int64)
        ok = idx >= 0
        idx = np.where(ok, idx, 0)
        pos = np.nan_to_num(lane_pos)
        ratio = self.ratio[idx]
        # a position before a junction lane SUMO makes far longer than its shape (a car's centre
        # behind a stub shorter than half a car) lies on the lanes before it, whose samples are
        # metres of road: scaled by the stub's ratio it jumped forward by up to half a car
        before_stub = (pos < 0.0) & (ratio < STUB_RATIO) & (ratio > 0.0)
        pos = np.where(before_stub, pos, pos * ratio)
        f = (pos - behind + self.back_m[idx]) / self.spacing[idx]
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
            rate = (1 - w) * self.stretch[g0] + w * self.stretch[g1]
            # (an entry's stretch carries its lane's ratio, which does not apply before a stub)
            return xy, tangent, normal, np.where(before_stub, rate / np.where(before_stub, ratio, 1.0), rate)
        return xy, tangent, normal


