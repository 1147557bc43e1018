"""The PettingZoo env: PettingZoo's own tests, seeding, rewards, rendering and worker shutdown.

Real SUMO in the worker processes, no mocks. Small fleets on the lab map
keep the API tests fast; the rollout uses 20 agents.
"""

from __future__ import annotations

import gc
import multiprocessing as mp
from functools import partial
from types import SimpleNamespace

import numpy as np
import pytest
from pettingzoo.test import api_test, max_cycles_test, parallel_api_test, parallel_seed_test, seed_test

from cpm_traffic.rl import env as cenv
from cpm_traffic.rl.env import parallel_env
from cpm_traffic.rl.reward import REWARD


@pytest.fixture
def closing():
    """Envs made through it are closed at the end, even when the test fails."""
    made = []

    def make(**cfg):
        e = parallel_env(**cfg)
        made.append(e)
        return e

    yield make
    for e in made:
        e.close()


@pytest.mark.parametrize("mode", ["high", "low"])
def test_parallel_api(closing, mode):
    e = closing(vehicles=6, background=3, action_mode=mode)
    parallel_api_test(e, num_cycles=25)


def test_parallel_seed():
    parallel_seed_test(partial(parallel_env, vehicles=6, background=2, action_mode="low"), num_cycles=20)


def test_aec_api_and_seed():
    """The AEC names as PettingZoo has them: raw_env unwrapped, env wrapped; both pass its AEC tests."""
    from pettingzoo.utils.conversions import parallel_to_aec_wrapper
    from pettingzoo.utils.wrappers import OrderEnforcingWrapper

    raw = cenv.raw_env(vehicles=3)
    wrapped = cenv.env(vehicles=3)
    try:
        assert isinstance(raw, parallel_to_aec_wrapper) and isinstance(wrapped, OrderEnforcingWrapper)
        api_test(wrapped, num_cycles=15)
    finally:
        raw.close()
        wrapped.close()
    seed_test(partial(cenv.env, vehicles=3, action_mode="low"), num_cycles=10)


def test_max_cycles():
    mod = SimpleNamespace(parallel_env=partial(parallel_env, vehicles=6, seed=3),
                          env=partial(cenv.env, vehicles=6, seed=3))
    max_cycles_test(mod)


def _rollout(e, seed, steps, policy_seed=0):
    obs, _ = e.reset(seed=seed)
    rng = np.random.default_rng(policy_seed)
    out = [obs]
    for _ in range(steps):
        acts = {a: rng.uniform(e.action_space(a).low, e.action_space(a).high) for a in e.agents}
        step = e.step(acts)
        out.append(step)
        if not e.agents:
            break
    return out, e.state()


def _same(a, b):
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (tuple, list)):
        return len(a) == len(b) and all(_same(x, y) for x, y in zip(a, b))
    if isinstance(a, np.ndarray):
        return np.array_equal(a, b)
    return a == b


@pytest.mark.parametrize("mode", ["high", "low"])
def test_reset_seed_reproduces_episode(closing, mode):
    """Same seed and actions: same episode, in two envs of one process and after a reset in one env."""
    e1 = closing(vehicles=5, background=2, action_mode=mode)
    e2 = closing(vehicles=5, background=2, action_mode=mode)
    a, sa = _rollout(e1, 7, 30)
    b, sb = _rollout(e2, 7, 30)
    assert _same(a, b) and np.array_equal(sa, sb)
    c, sc = _rollout(e1, 7, 30)
    assert _same(a, c) and np.array_equal(sa, sc)
    d, _ = _rollout(e1, 8, 30)
    assert not _same(a, d)


@pytest.mark.parametrize("n_steps", [300, pytest.param(1000, marks=pytest.mark.slow)])
def test_random_rollout_20_agents(closing, n_steps):
    """Steps of a random policy with 20 agents, across episode ends (250 cycles each): observations
    in their spaces, finite, rewards by the formula."""
    e = closing(vehicles=20, background=4, max_cycles=250)
    space = e.observation_space("cpm_0")
    rng = np.random.default_rng(1)
    obs, _ = e.reset(seed=11)
    steps = advanced = progress_rewarded = collisions = resets = 0
    while steps < n_steps:
        for a, o in obs.items():
            assert o.dtype == np.float32 and np.isfinite(o).all() and space.contains(o), a
        assert e.state_space.contains(e.state())
        acts = {a: rng.uniform(e.action_space(a).low, e.action_space(a).high) for a in e.agents}
        obs, rew, term, trunc, info = e.step(acts)
        steps += 1
        for a, r in rew.items():
            i = info[a]
            assert np.isfinite(r)
            expect = (REWARD["progress"] * i["progress"] - REWARD["collision"] * i["collided"]
                      - REWARD["off_road"] * i["off_road"] - REWARD["wrong_way"] * i["wrong_way"]
                      - REWARD["violation"] * (i["deactivated"] + i["violations"]) - i["comfort"])
            assert r == pytest.approx(expect, abs=1e-9)
            assert r == pytest.approx(sum(i["reward_terms"].values()), abs=1e-9)
            assert i["comfort"] >= 0
            assert term[a] == (i["collided"] or i["deactivated"] or i["off_road"] or i["wrong_way"])
            collisions += i["collided"]
            if i["collided"]:
                assert r <= REWARD["progress"] * i["progress"] - REWARD["collision"]
            if i["progress"] > 0.05 and not (i["collided"] or i["deactivated"] or i["violations"]):
                advanced += 1
                progress_rewarded += r > 0
        if not e.agents:
            obs, _ = e.reset()
            resets += 1
    assert resets >= 1  # the episode ended and the next one began
    assert advanced > 100 and progress_rewarded >= 0.8 * advanced  # cars that advance are rewarded


def test_collision_is_penalized(closing):
    """Low mode: a car driven into a standing one gets the collision penalty and leaves."""
    e = closing(vehicles=2, action_mode="low", max_cycles=100, positioning_noise=False)
    e.reset(seed=2)
    x, y, c, s = e.state()[:4]
    e.place_car("cpm_1", x + 0.6 * c, y + 0.6 * s, float(np.arctan2(s, c)))
    for _ in range(40):
        obs, rew, term, trunc, info = e.step({"cpm_0": np.array([0.6, 0.0]), "cpm_1": np.zeros(2)})
        if term.get("cpm_0"):
            break
    assert term["cpm_0"] and info["cpm_0"]["collided"]
    assert rew["cpm_0"] <= -REWARD["collision"] + REWARD["progress"] * info["cpm_0"]["progress"]
    assert rew["cpm_1"] < -REWARD["collision"] / 2 and term["cpm_1"]  # the standing car was hit too
    assert e.agents == []


def test_progress_is_rewarded(closing):
    """High mode: cars driven at SUMO's speed earn more than cars told to stand (speed factor 0)."""
    totals = {}
    for factor in (1.0, 0.0):
        e = closing(vehicles=4, max_cycles=40, positioning_noise=False)
        e.reset(seed=4)
        total = progress = 0.0
        while e.agents:
            _, rew, _, _, info = e.step({a: np.array([factor, 0.0]) for a in e.agents})
            total += sum(rew.values())
            progress += sum(i["progress"] for i in info.values())
        totals[factor] = (total, progress)
        e.close()
    assert totals[1.0][1] > 4 * 0.5  # each car drove more than 0.5 m in 8 s
    assert totals[1.0][0] > 0 and totals[1.0][0] > totals[0.0][0] + 5


def test_render_and_png(closing, tmp_path):
    e = closing(vehicles=3, background=2, render_mode="rgb_array")
    e.reset(seed=0)
    e.step({a: e.action_space(a).sample() for a in e.agents})
    img = e.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3
    assert len(np.unique(img.reshape(-1, 3), axis=0)) > 3  # lanes and cars drawn, not blank
    path = e.save_png(tmp_path / "frame.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_worker_stops_on_close_and_gc():
    e = parallel_env(vehicles=2)
    e.reset(seed=0)
    proc = e._proc
    e.close()
    assert not proc.is_alive() and proc.exitcode == 0
    e = parallel_env(vehicles=2)
    e.reset(seed=0)
    proc = e._proc
    del e
    gc.collect()
    proc.join(10)
    assert not proc.is_alive() and proc.exitcode is not None
    assert proc not in mp.active_children()


def test_bad_config_fails_in_the_caller():
    with pytest.raises(ValueError, match="action_mode"):
        parallel_env(action_mode="medium")
    with pytest.raises(ValueError, match="unknown scenario key"):
        parallel_env(vehicels=3)


def test_low_mode_sumo_vehicles_follow_the_cars():
    """Low mode: each car's SUMO vehicle is where the car was at the last SUMO step (in-process runner)."""
    from cpm_traffic.rl.simulation import EnvRunner
    from cpm_traffic.sim.scenario import Scenario

    r = EnvRunner(Scenario(vehicles=4, background=3, seed=1, record_states=False), "low")
    r.start()
    try:
        for _ in range(20):
            r.env_step(np.tile([0.3, 0.1], (4, 1)))
        d, st = r.fleet.dynamics, r.world.controlled_state
        front_x, front_y = d.x + 0.11 * np.cos(d.yaw), d.y + 0.11 * np.sin(d.yaw)
        assert (d.odometer > 1.0).all()
        assert (np.hypot(st.x - front_x, st.y - front_y) <= d.v * 0.1 + 0.01).all()
    finally:
        r.close()


def test_an_episode_closed_without_its_run_folder_thaws_start_up_objects():
    """An episode's loop froze start-up's objects out of garbage collection; close hands them back
    (else every episode's cycles would stay uncollected)."""
    import gc

    from cpm_traffic.rl.simulation import EnvRunner
    from cpm_traffic.sim.scenario import Scenario

    r = EnvRunner(Scenario(vehicles=2, seed=1, record_states=False), "low")
    r.start()
    try:
        assert gc.get_freeze_count() > 10_000
        r.env_step(np.tile([0.3, 0.1], (2, 1)))
    finally:
        r.close()
    assert gc.get_freeze_count() == 0
