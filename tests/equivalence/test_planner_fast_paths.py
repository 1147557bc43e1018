"""Guards Agent.plan's lane-geometry fast paths against the code they replace, bit for bit: contexts
built together (LaneGeometry.entries / _build_many) against one at a time (``oracles.planning.OneAtATime``),
the stacked-column helpers against numpy/scipy called per array, the lanes' cached densified segments
against densifying the joined polyline."""

import math

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st
from scipy.ndimage import gaussian_filter1d

from cpm_traffic.planning import geometry
from tests.equivalence.oracles.planning import OneAtATime
from tests.support.arrays import same


def _polyline(rng, start, h, length, n, turn):
    pts = [np.asarray(start, dtype=float)]
    for _ in range(n - 1):
        h += turn
        pts.append(pts[-1] + length / (n - 1) * np.array([math.cos(h), math.sin(h)]))
    return np.array(pts), h


def _net(rng, lanes=24):
    """Lanes each starting exactly where the one before ends (SUMO's shapes), some short, some long
    straights (densified), two successors each: the next lane (joined) and one five on (not joined)."""
    shapes, succ = {}, {}
    end, h = np.zeros(2), 0.0
    for k in range(lanes):
        length = 0.1 if k % 4 == 0 else (rng.uniform(0.5, 2.0) if k % 3 == 0 else rng.uniform(0.3, 1.2))
        n = 2 if k % 3 == 0 else int(rng.integers(3, 9))
        turn = 0.0 if n == 2 else rng.uniform(-2.5, 2.5) * length / (n - 1)
        shapes[f"l{k:02d}"], h = _polyline(rng, end, h, length, n, turn)
        end = shapes[f"l{k:02d}"][-1]
    names = sorted(shapes)
    for k, name in enumerate(names):
        succ[name] = [names[(k + 1) % lanes], names[(k + 5) % lanes]]
    lengths = {l: float(np.hypot(*np.diff(s, axis=0).T).sum()) * 1.01 for l, s in shapes.items()}
    return shapes, lengths, succ


def _keys(rng, g):
    keys = [key for lane in g.lanes for key in g._contexts(lane)]
    names = g.lanes
    more = [(names[int(rng.integers(len(names)))], *k[1:4], names[int(rng.integers(len(names)))]) for k in keys]
    out = keys + more + [(None, None, l, None, None) for l in names]
    rng.shuffle(out)
    return out


def _check(shapes, lengths, succ, rng, batch):
    old = OneAtATime(shapes, lengths, succ, sigma=0.03)
    new = geometry.LaneGeometry(shapes, lengths, succ, sigma=0.03)
    keys = _keys(rng, old)
    old_ids = old.entries(keys)
    for i in range(0, len(keys), batch):
        new.entries(keys[i : i + batch] + keys[i : i + 2])  # (repeats and already built keys too)
    old._arrays(), new._arrays()
    for key, e in zip(keys, old_ids):
        f = new.keys[key]
        s0, s1 = slice(old.offsets[e], old.offsets[e] + old.counts[e]), slice(new.offsets[f], new.offsets[f] + new.counts[f])
        for attr in ("xy", "heading", "kappa", "stretch"):
            assert same(getattr(new, attr)[s1], getattr(old, attr)[s0]), (key, attr)
        assert (new._ratio[f], new._back[f], new._h[f], new._dev[f]) == (old._ratio[e], old._back[e], old._h[e], old._dev[e])
    assert old._window.keys() == new._window.keys() and old._window
    # keys with the same filled context share one entry (and the test covers such keys)
    assert len(set(new.keys.values())) < len(new.keys) and len(set(old.keys.values())) == len(old.keys)
    for key, w in old._window.items():
        assert all(same(a, b) for a, b in zip(w[:2], new._window[key][:2])) and w[2:] == new._window[key][2:]


def test_contexts_built_together_equal_one_at_a_time():
    rng = np.random.default_rng(3)
    shapes, lengths, succ = _net(rng)
    for batch in (2, 7, 60):
        _check(shapes, lengths, succ, np.random.default_rng(batch), batch)


def test_contexts_built_together_equal_one_at_a_time_on_unjoined_lanes():
    rng = np.random.default_rng(8)
    shapes, lengths, succ = _net(rng)
    shapes = {l: s + rng.normal(0, 1e-4, 2) for l, s in shapes.items()}  # no lane starts where one ends
    _check(shapes, lengths, succ, rng, 25)


def test_densified_lanes_equal_the_joined_polyline_densified():
    rng = np.random.default_rng(1)
    shapes, lengths, succ = _net(rng, lanes=12)
    g = geometry.LaneGeometry(shapes, lengths, succ)
    names = sorted(shapes)
    for k in range(len(names) - 3):
        lanes = names[k : k + 4]
        parts = [shapes[l] for l in lanes]
        want = geometry._densify_straights(np.concatenate([parts[0]] + [q[1:] for q in parts[1:]]))
        assert same(g._densified(lanes, parts), want)
    parts = [shapes[names[0]], shapes[names[5]]]  # not joined: densified as they are
    assert same(g._densified([names[0], names[5]], parts),
                geometry._densify_straights(np.concatenate([parts[0], parts[1][1:]])))


columns = st.lists(st.integers(2, 40), min_size=1, max_size=6)
finite = st.floats(-1e3, 1e3, allow_nan=False, allow_infinity=False)


@settings(max_examples=150, deadline=None)
@given(sizes=columns, width=st.sampled_from([1, 2]), seed=st.integers(0, 2**31 - 1), scale=finite)
def test_column_gradient_equals_np_gradient_per_array(sizes, width, seed, scale):
    rng = np.random.default_rng(seed)
    arrays = [rng.normal(0, 1, (n, width)) * scale for n in sizes]
    g = geometry._column_gradient(geometry._columns(arrays), sizes, width)
    for j, (a, n) in enumerate(zip(arrays, sizes)):
        assert same(g[:n, width * j : width * (j + 1)], np.gradient(a, geometry.SAMPLE_SPACING, axis=0))


@settings(max_examples=150, deadline=None)
@given(sizes=columns, seed=st.integers(0, 2**31 - 1), sigma=st.floats(0.5, 30.0))
def test_stacked_gaussian_equals_gaussian_per_array(sizes, seed, sigma):
    rng = np.random.default_rng(seed)
    arrays = [rng.normal(0, 1, (n, 2)) for n in sizes]
    sm = gaussian_filter1d(geometry._columns(arrays), sigma, axis=0, mode="nearest")
    for j, (a, n) in enumerate(zip(arrays, sizes)):
        assert same(sm[:n, 2 * j : 2 * j + 2], gaussian_filter1d(a, sigma, axis=0, mode="nearest"))


@settings(max_examples=150, deadline=None)
@given(sizes=columns, seed=st.integers(0, 2**31 - 1), step=st.floats(0.01, 4.0))
def test_stacked_heading_equals_unwrap_per_array(sizes, seed, step):
    rng = np.random.default_rng(seed)
    arrays = [np.cumsum(rng.normal(0, step, (n, 2)), axis=0) for n in sizes]  # (wraps included)
    d1 = geometry._column_gradient(geometry._columns(arrays), sizes, 2)
    heading = np.unwrap(np.arctan2(d1[:, 1::2], d1[:, 0::2]), axis=0)
    kappa = geometry._column_gradient(heading, sizes, 1)
    for j, (a, n) in enumerate(zip(arrays, sizes)):
        d = np.gradient(a, geometry.SAMPLE_SPACING, axis=0)
        h = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        assert same(heading[:n, j], h)
        assert same(kappa[:n, j], np.gradient(h, geometry.SAMPLE_SPACING))


@settings(max_examples=60, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), n=st.integers(1, 40), scalar_behind=st.booleans(), with_rate=st.booleans())
def test_compiled_locate_equals_numpy_locate(seed, n, scalar_behind, with_rate):
    """The compiled locate against its numpy reference, bit for bit: cars without an entry (-1),
    positions before a lane (stubs among the lanes: 0.1 m ones), beyond its end, NaN and infinite
    positions and offsets."""
    rng = np.random.default_rng(seed)
    g = _LOCATE_GEOMETRY
    n_entries = len(g._counts)
    entries = rng.integers(-1, n_entries, n)
    pos = rng.uniform(-0.3, 2.5, n)
    lateral = rng.normal(0, 0.05, n)
    special = rng.random(n)
    pos[special < 0.05] = np.nan
    pos[(special >= 0.05) & (special < 0.08)] = np.inf
    pos[(special >= 0.08) & (special < 0.1)] = -np.inf
    lateral[special > 0.95] = np.nan
    behind = float(rng.uniform(0, 0.2)) if scalar_behind else np.where(rng.random(n) < 0.5, 0.0, 0.11)
    got = g.locate(entries, pos, lateral, behind, with_rate=with_rate)
    with np.errstate(over="ignore", invalid="ignore"):  # (the infinite positions)
        want = g._locate_numpy(entries, pos, lateral, behind, with_rate=with_rate)
    assert len(got) == len(want) == (4 if with_rate else 3)
    assert all(same(a, b) for a, b in zip(got, want))


def test_the_locate_geometry_has_stubs():
    assert (_LOCATE_GEOMETRY.ratio < geometry.STUB_RATIO).any()


def test_compiled_locate_refuses_an_unknown_entry():
    g = _LOCATE_GEOMETRY
    with pytest.raises(IndexError):
        g.locate(np.array([len(g._counts)]), np.zeros(1), np.zeros(1))


def _locate_geometry():
    rng = np.random.default_rng(5)
    shapes, lengths, succ = _net(rng)
    for lane in sorted(shapes)[::4]:  # (the 0.1 m lanes) SUMO lengths 3x their shapes': stubs
        lengths[lane] *= 3.0
    g = geometry.LaneGeometry(shapes, lengths, succ)
    g.entries(_keys(rng, g))
    g._arrays()
    return g


_LOCATE_GEOMETRY = _locate_geometry()
