"""``step_fleet`` / ``reset_fleet`` (every car's row in one array) play the same episode as the
PettingZoo ``step`` / ``reset``: same observations, rewards, flags, infos and episode dicts,
cars ending and all (low mode with random actions: cars leave the road and are terminated)."""

from __future__ import annotations

import numpy as np
import pytest

from cpm_traffic.rl.env import INFO_KEYS, parallel_env


def play_both(mode, steps, seed):
    rng = np.random.default_rng(seed)
    cfg = dict(vehicles=6, action_mode=mode, max_cycles=steps, seed=seed)
    a, b = parallel_env(**cfg), parallel_env(**cfg)
    ended = 0
    try:
        obs_a, _ = a.reset()
        obs_b, info_b = b.reset_fleet()
        assert info_b == {} and obs_b.shape == (6,) + a.observation_space("cpm_0").shape
        for i, name in enumerate(a.possible_agents):
            np.testing.assert_array_equal(obs_a[name], obs_b[i])
        for _ in range(steps):
            assert a.agents == b.agents
            if not a.agents:
                break
            acts = rng.uniform(-1, 1, (6, 2)).astype(np.float32)
            if mode == "high":
                acts[:, 0] = rng.uniform(0.5, 1.5, 6)
            live = [a.possible_agents.index(n) for n in a.agents]
            obs_a, rew_a, term_a, trunc_a, info_a = a.step({a.possible_agents[i]: acts[i] for i in live})
            obs_b, rew_b, term_b, trunc_b, info_b = b.step_fleet(acts)
            assert np.flatnonzero(info_b["live"]).tolist() == live
            dead = ~info_b["live"]
            assert not rew_b[dead].any() and not term_b[dead].any() and not trunc_b[dead].any()
            for i in live:
                name = a.possible_agents[i]
                np.testing.assert_array_equal(obs_a[name], obs_b[i])
                assert rew_a[name] == rew_b[i] and term_a[name] == term_b[i] and trunc_a[name] == trunc_b[i]
                for k in INFO_KEYS:
                    assert info_a[name][k] == info_b[k][i], k
                assert info_a[name]["reward_terms"] == {k: v[i] for k, v in info_b["reward_terms"].items()}
                if term_a[name] or trunc_a[name]:
                    assert info_a[name]["episode"] == info_b["episode"][i]
                    ended += 1
                else:
                    assert "episode" not in info_a[name] and i not in info_b["episode"]
        assert a.episode_metrics() == b.episode_metrics()
    finally:
        a.close()
        b.close()
    return ended


def test_step_fleet_plays_the_same_episode_as_step():
    assert play_both("low", 25, seed=3) == 6  # every car ended (off the road, collided, or truncated)
    assert play_both("high", 6, seed=4) == 6  # truncated together


def test_step_fleet_wants_one_row_per_car():
    e = parallel_env(vehicles=2, max_cycles=3, seed=1)
    try:
        e.reset_fleet()
        with pytest.raises(ValueError, match=r"\(2, 2\)"):
            e.step_fleet(np.zeros((1, 2)))
    finally:
        e.close()
