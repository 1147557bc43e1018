"""Observation and reward are objects a user replaces through the env's config, and the env uses them."""

from __future__ import annotations

import numpy as np
import pytest
from gymnasium import spaces

from cpm_traffic.rl.env import parallel_env
from cpm_traffic.rl.observation import KinematicsObservation, Observation
from cpm_traffic.rl.reward import LaneProgressReward, Reward


class SpeedAndPlace(Observation):
    """Each car's speed and position (a 3-vector of float64)."""

    def space(self):
        return spaces.Box(-100.0, 100.0, shape=(3,), dtype=np.float64)

    def observe(self, state):
        d = state.fleet.dynamics
        return {a: np.array([d.v[i], d.x[i], d.y[i]]) for i, a in enumerate(state.agent_names)}


class OdometerReward(Reward):
    """Metres driven, plus a constant the test can recognise."""

    def __init__(self, bonus: float = 0.25):
        self.bonus = bonus

    def terms(self, state, outcome):
        return {"driven": outcome.odometer, "bonus": np.full(len(outcome.odometer), self.bonus)}


def test_replaced_observation_and_reward_are_used():
    e = parallel_env(vehicles=2, max_cycles=8, observation=SpeedAndPlace, reward=OdometerReward(bonus=0.5))
    try:
        assert e.observation_space("cpm_0") == spaces.Box(-100.0, 100.0, shape=(3,), dtype=np.float64)
        obs, _ = e.reset(seed=1)
        st = e.state()
        for i, a in enumerate(e.possible_agents):
            assert obs[a].shape == (3,) and obs[a].dtype == np.float64
            assert obs[a][1:] == pytest.approx(st[7 * i:7 * i + 2], abs=1e-5)  # x, y as state() has them
        for _ in range(8):
            obs, rew, term, trunc, info = e.step({a: np.array([1.0, 0.0]) for a in e.agents})
            for a, r in rew.items():
                terms = info[a]["reward_terms"]
                assert set(terms) == {"driven", "bonus"} and terms["bonus"] == 0.5
                assert r == pytest.approx(terms["driven"] + 0.5) and terms["driven"] >= 0
                assert e.observation_space(a).contains(obs[a])
    finally:
        e.close()


def test_registry_names_and_weights():
    e = parallel_env(vehicles=1, observation="kinematics", neighbours=2, reward={"progress": 3.0})
    assert isinstance(e.observation, KinematicsObservation) and e.observation.k == 2
    assert isinstance(e.reward, LaneProgressReward) and e.reward.weights["progress"] == 3.0
    for bad, match in [(dict(observation="pixels"), "observation = 'pixels'"), (dict(reward="fun"), "reward = 'fun'"),
                       (dict(reward={"speed": 1.0}), "unknown")]:
        with pytest.raises(ValueError, match=match):
            parallel_env(vehicles=1, **bad)
