"""ConflictMap's table (runs of conflicting points per lane pair) against a brute-force computation.

The brute force tests every pair of points of different lanes with the rule of the module
docstring (distance against conflict distance + slacks + heading reach, minus the pairs one
after the other along the lanes), with no k-d tree, no blocks and no runs. The map must hold
exactly these point pairs, and ``conflict`` must answer every stretch query as ``any`` over them.
"""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("libsumo")

from cpm_traffic.traffic.conflict_map import ConflictMap  # noqa: E402


def _random_net(seed: int):
    """Curvy lanes crossing in a 1.5 m square, some chained (a successor starts where its lane ends)."""
    rng = np.random.default_rng(seed)
    shapes, lengths, successors = {}, {}, {}
    names = [f"l{k}" for k in range(rng.integers(4, 8))]
    for k, name in enumerate(names):
        if k and rng.random() < 0.4:  # the successor of the previous lane
            start = shapes[names[k - 1]][-1]
            successors[names[k - 1]] = [name]
        else:
            start = rng.uniform(0, 1.5, 2)
        heading = rng.uniform(-np.pi, np.pi)
        pts = [start]
        for _ in range(rng.integers(1, 5)):  # polyline of 1-4 pieces, turning up to 1 rad
            heading += rng.uniform(-1, 1)
            pts.append(pts[-1] + rng.uniform(0.1, 0.6) * np.array([np.cos(heading), np.sin(heading)]))
        shapes[name] = np.array(pts)
        lengths[name] = float(np.hypot(*np.diff(shapes[name], axis=0).T).sum() * rng.uniform(0.95, 1.1))
    slack = {n: float(rng.uniform(0, 0.02)) for n in names if rng.random() < 0.5}
    return shapes, lengths, successors, slack


def _brute(cm: ConflictMap, shapes, spacing, conflict_distance, follow_distance, slack, heading_reach):
    """{(a, b): set of (index on a, index on b)}: every directed pair of conflicting points."""
    samples = {}
    for l in cm.lanes:
        shape = np.asarray(shapes[l], dtype=float)
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(shape, axis=0).T))])
        total = s[-1] if s[-1] > 0 else 1.0
        t = np.linspace(0.0, total, max(2, int(np.ceil(total / spacing)) + 1))
        xy = np.column_stack([np.interp(t, s, shape[:, 0]), np.interp(t, s, shape[:, 1])])
        d = np.gradient(xy, axis=0)
        pos = (t * cm.lengths[l] / total).astype(np.float32)
        np.testing.assert_array_equal(cm.positions(l), pos)  # the table's points are these
        samples[l] = (xy, np.arctan2(d[:, 1], d[:, 0]), pos)
    reach = {l: cm._reach(l, follow_distance) for l in cm.lanes}
    out = {}
    for ka, a in enumerate(cm.lanes):
        for b in cm.lanes[ka + 1 :]:  # a before b: the order in which the map tests a pair
            (pa, ha, sa), (pb, hb, sb) = samples[a], samples[b]
            d = np.hypot(pa[:, None, 0] - pb[None, :, 0], pa[:, None, 1] - pb[None, :, 1])
            lim = conflict_distance + slack.get(a, 0.0) + slack.get(b, 0.0) \
                + heading_reach * np.abs(np.sin(ha[:, None] - hb[None, :]))
            hit = set()
            for i, j in zip(*np.nonzero(d <= lim)):
                fa, fb = float(sa[i]), float(sb[j])
                if not (ConflictMap._follows(reach, a, fa, b, fb, follow_distance)
                        or ConflictMap._follows(reach, b, fb, a, fa, follow_distance)):
                    hit.add((int(i), int(j)))
            if hit:
                out[(a, b)] = hit
                out[(b, a)] = {(j, i) for i, j in hit}
    return out


def _expand(cm: ConflictMap):
    """The map's runs as point pairs, by index on each lane."""
    out = {}
    for a, b in cm.lane_pairs():
        rows = cm.runs(a, b)
        assert len(rows)
        pa, pb = cm.positions(a), cm.positions(b)
        got = set()
        for x, y0, y1 in rows:
            i = int(np.searchsorted(pa, x))
            assert pa[i] == x
            j0, j1 = int(np.searchsorted(pb, y0)), int(np.searchsorted(pb, y1))
            assert pb[j0] == y0 and pb[j1] == y1 and j0 <= j1
            n = len(got)
            got |= {(i, j) for j in range(j0, j1 + 1)}
            assert len(got) == n + j1 - j0 + 1  # runs do not overlap
        out[(a, b)] = got
    return out


@pytest.mark.parametrize("seed", range(8))
@pytest.mark.parametrize("heading_reach", [0.0, 0.11])
def test_conflict_table_equals_brute_force_point_pairs(seed, heading_reach):
    shapes, lengths, successors, slack = _random_net(seed)
    kw = dict(conflict_distance=0.125, follow_distance=0.35, spacing=0.02, slack=slack, heading_reach=heading_reach)
    cm = ConflictMap(shapes, lengths, successors, **kw)
    ref = _brute(cm, shapes, **{k: v for k, v in kw.items() if k != "slack"}, slack=slack)
    assert ref, "the random net should have conflicts"
    assert _expand(cm) == ref
    assert cm.partners == {a: sorted({b for (x, b) in ref if x == a}) for a in sorted({a for a, _ in ref})}
    # stretch queries: conflict == any point pair with both points inside the stretches
    rng = np.random.default_rng(seed + 100)
    pairs = sorted(ref) + [(a, b) for a in cm.lanes for b in cm.lanes if a != b and (a, b) not in ref][:5]
    answers = set()
    for a, b in pairs:
        pa, pb = cm.positions(a), cm.positions(b)
        hit = np.array(sorted(ref.get((a, b), ())), dtype=int).reshape(-1, 2)
        for _ in range(40):
            a0, a1 = np.sort(rng.uniform(-0.05, lengths[a] + 0.05, 2))
            b0, b1 = np.sort(rng.uniform(-0.05, lengths[b] + 0.05, 2))
            if rng.random() < 0.2:  # a stretch between two neighbouring points (no point inside)
                k = int(rng.integers(0, len(pb) - 1))
                b0 = b1 = (float(pb[k]) + float(pb[k + 1])) / 2
            if rng.random() < 0.5:  # Python floats compare with the float32 table in float32, numpy's in float64
                a0, a1, b0, b1 = float(a0), float(a1), float(b0), float(b1)
            want = bool(np.any((pa[hit[:, 0]] >= a0) & (pa[hit[:, 0]] <= a1)
                               & (pb[hit[:, 1]] >= b0) & (pb[hit[:, 1]] <= b1)))
            assert cm.conflict(a, a0, a1, b, b0, b1) == want, (a, a0, a1, b, b0, b1)
            answers.add(want)
    assert answers == {True, False}
