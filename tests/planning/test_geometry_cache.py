"""The lane geometry's cache between runs: a geometry of the same lanes starts with the entries an
earlier one saved (and builds none of them again), gives the same bits from them, and a run of the
lab map gives the same output bytes from a cold and from a warm cache."""

import filecmp

import numpy as np
import pytest

from cpm_traffic.planning import geometry, geometry_cache
from tests.support.arrays import same
from tests.support.lanes import chained_lanes


@pytest.fixture
def cache_dir(tmp_path, monkeypatch):
    monkeypatch.setenv(geometry_cache.ENV, str(tmp_path / "geometry"))
    return tmp_path / "geometry"


def _built(sigma=0.03):
    shapes, lengths, succ = chained_lanes(np.random.default_rng(5))
    g = geometry.LaneGeometry(shapes, lengths, succ, sigma=sigma)
    keys = [k for lane in g.lanes for k in g._contexts(lane)]
    ids = g.entries(keys)
    return g, keys, ids, (shapes, lengths, succ)


def test_a_new_geometry_of_the_same_lanes_takes_the_saved_entries_without_building(cache_dir, monkeypatch):
    g, keys, ids, inputs = _built()
    windows = {k: g.window_curvature(k, -0.05, 0.15) for k in keys}
    assert geometry_cache.save(g)
    assert not geometry_cache.save(g)  # nothing new since: not written again
    fresh = geometry.LaneGeometry(*inputs, sigma=0.03)
    assert geometry_cache.load(fresh) == len(g._counts)

    build = fresh._build

    def no_build(*a, **k):  # (window_curvature's whole-context build of a long lane is not an entry)
        if not k.get("full"):
            raise AssertionError("built an entry the cache holds")
        return build(*a, **k)

    monkeypatch.setattr(fresh, "_build", no_build)
    monkeypatch.setattr(fresh, "_build_many", no_build)
    rng = np.random.default_rng(1)
    got = np.array(fresh.entries(keys))
    pos, lat = rng.uniform(0, 0.5, got.size), rng.normal(0, 0.01, got.size)
    a = fresh.locate(got, pos, lat, 0.11, with_rate=True)
    b = g.locate(np.array(ids), pos, lat, 0.11, with_rate=True)
    assert all(same(x, y) for x, y in zip(a, b))
    assert {k: fresh.window_curvature(k, -0.05, 0.15) for k in keys} == windows
    assert all(fresh.max_curvature(l) == g.max_curvature(l) for l in g.lanes)


def test_other_lanes_or_parameters_are_another_file(cache_dir):
    g, _, _, inputs = _built()
    geometry_cache.save(g)
    other = geometry.LaneGeometry(*inputs, sigma=0.04)
    assert geometry_cache.cache_file(other) != geometry_cache.cache_file(g)
    assert geometry_cache.load(other) == 0
    shapes, lengths, succ = inputs
    moved = {l: s + (1e-9 if l == g.lanes[0] else 0.0) for l, s in shapes.items()}
    assert geometry_cache.load(geometry.LaneGeometry(moved, lengths, succ, sigma=0.03)) == 0


def test_a_subclass_of_the_geometry_is_not_cached(cache_dir):
    class Wider(geometry.LaneGeometry):
        SIGMA_LADDER = (2.0, 3.0)

    _, _, _, inputs = _built()
    g = Wider(*inputs, sigma=0.03)
    g.entries([k for lane in g.lanes for k in g._contexts(lane)])
    assert geometry_cache.cache_file(g) is None and not geometry_cache.save(g)
    assert not cache_dir.exists() or not list(cache_dir.iterdir())


def test_a_geometry_too_large_for_a_file_is_not_copied_or_pickled(cache_dir, monkeypatch):
    """Samples above MAX_BYTES are not written, and the snapshot (whose pickle would hold a second
    copy of them in memory) is not even made; below, the file is written."""
    g, _, _, _ = _built()
    g._arrays()
    samples = sum(a[:g._size].nbytes for a in (g.xy, g.heading, g.kappa, g.stretch))
    made = []
    snapshot = geometry_cache._snapshot
    monkeypatch.setattr(geometry_cache, "_snapshot", lambda geo: made.append(1) or snapshot(geo))
    monkeypatch.setattr(geometry_cache, "MAX_BYTES", samples - 1)
    assert not geometry_cache.save(g) and made == []
    assert not cache_dir.exists() or not list(cache_dir.iterdir())
    monkeypatch.setattr(geometry_cache, "MAX_BYTES", 2 * samples + 2**20)
    assert geometry_cache.save(g) and made == [1] and geometry_cache.cache_file(g).is_file()


def test_off_and_a_damaged_file_build_as_without_a_cache(cache_dir, monkeypatch):
    g, _, _, inputs = _built()
    geometry_cache.save(g)
    geometry_cache.cache_file(g).write_bytes(b"not a snapshot")
    assert geometry_cache.load(geometry.LaneGeometry(*inputs, sigma=0.03)) == 0
    monkeypatch.setenv(geometry_cache.ENV, "off")
    assert geometry_cache.cache_file(g) is None and not geometry_cache.save(g)


def test_a_lab_map_run_writes_the_same_bytes_from_a_cold_and_a_warm_cache(cache_dir, tmp_path, monkeypatch):
    from cpm_traffic.sim.runner import FleetRunner
    from cpm_traffic.sim.scenario import Scenario

    loaded, load = [], geometry_cache.load
    monkeypatch.setattr(geometry_cache, "load", lambda g: loaded.append(load(g)) or loaded[-1])
    for name in ("cold", "warm"):
        FleetRunner(Scenario(network="cpm_lab", vehicles=20, duration=4.0, seed=3, plots=False),
                    tmp_path / name, progress=False).run()
    assert loaded[0] == 0 and loaded[1] > 500  # the cold run built and saved, the warm one loaded it
    for f in ("commands.csv", "events.csv", "states.csv"):
        assert filecmp.cmp(tmp_path / "cold" / f, tmp_path / "warm" / f, shallow=False), f
