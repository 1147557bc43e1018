"""One short RLlib PPO iteration over the env (``pytest -m training``; skipped without ray)."""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.training


def test_one_ppo_iteration():
    pytest.importorskip("ray.rllib")
    pytest.importorskip("torch")
    import ray

    sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "agents"))
    import train_rllib

    env_config = dict(vehicles=4, max_cycles=50, seed=1)
    try:
        result = train_rllib.train(env_config, iterations=1, env_runners=2, batch=200, minibatch=100, epochs=1,
                                   cpus_per_runner=0.5)
    finally:
        ray.shutdown()
    assert isinstance(result, dict) and "env_runners" in result
    assert result["env_runners"].get("num_episodes", 0) >= 1
    assert math.isfinite(train_rllib.episode_return(result))
