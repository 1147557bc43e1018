"""Seeding of the RLlib envs (``cpm_traffic.rl.rllib_env``), without torch and without training.

In this process: two sub-envs of one runner play the seed streams of their (runner, sub-env)
indices and ignore the seed RLlib passes to reset. The full version (``pytest -m training``,
a minute: four Python start-ups with ray.rllib): each env runner is a process of its own,
one subprocess per runner makes its sub-envs the way RLlib's multi-agent runner does (one
``EnvContext`` for all of them, ``worker_index`` the runner's, RLlib's seed passed to the
first reset) and reports the episode seeds its envs play. Two "runs" of one experiment seed
draw the same episodes; runners and sub-envs draw different ones; none is a held-out
evaluation seed.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytest.importorskip("ray.rllib")

ROOT = Path(__file__).resolve().parents[2]
RUNNER = """
import json, sys
from ray.rllib.env.env_context import EnvContext
from cpm_traffic.rl.rllib_env import RllibEnv
if __name__ == "__main__":
    seed, worker, sub_envs = (int(v) for v in sys.argv[1:4])
    ctx = EnvContext({"vehicles": 1, "max_cycles": 5, "seed": seed}, worker_index=worker, num_workers=2)
    envs = [RllibEnv(ctx) for _ in range(sub_envs)]
    out = []
    for v, e in enumerate(envs):
        seeds = [e.episode_seed]  # the wrapper's first reset (ParallelPettingZooEnv resets once)
        e.reset(seed=seed + worker + v)  # what RLlib passes to the first reset: ignored
        seeds.append(e.episode_seed)
        out.append(seeds)
        e.par_env.close()
    print(json.dumps(out))
"""


def episode_seeds(tmp_path, seed, worker, sub_envs=2):
    script = tmp_path / "runner.py"
    script.write_text(RUNNER)
    done = subprocess.run([sys.executable, str(script), str(seed), str(worker), str(sub_envs)], capture_output=True,
                          text=True, timeout=300, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


def test_sub_envs_of_a_runner_play_their_streams_and_ignore_rllibs_reset_seed():
    import numpy as np
    from ray.rllib.env.env_context import EnvContext

    from cpm_traffic.rl.env import HELD_OUT_SEEDS, SEED_LIMIT, seed_stream
    from cpm_traffic.rl.rllib_env import RllibEnv

    ctx = EnvContext({"vehicles": 1, "max_cycles": 5, "seed": 7}, worker_index=2, num_workers=2)
    envs = []
    try:
        for _ in range(2):
            envs.append(RllibEnv(ctx))  # one EnvContext for every sub-env, as RLlib's runner does
        first, second = envs
        assert second.sub_env_index == first.sub_env_index + 1
        for e in envs:
            stream = seed_stream(7, 2, e.sub_env_index)
            assert e.runner_index == 2 and e.experiment_seed == 7
            assert e.episode_seed == stream  # the wrapper's first reset
            e.reset(seed=7 + 2 + e.sub_env_index)  # what RLlib passes to the first reset: ignored
            assert e.episode_seed == int(np.random.default_rng(stream).integers(HELD_OUT_SEEDS.stop, SEED_LIMIT))
        assert first.episode_seed != second.episode_seed
    finally:
        for e in envs:
            e.par_env.close()


@pytest.mark.training
def test_one_experiment_seed_same_episodes_runners_and_sub_envs_differ(tmp_path):
    from cpm_traffic.rl.env import HELD_OUT_SEEDS

    run1 = {w: episode_seeds(tmp_path, 7, w) for w in (1, 2)}
    run2 = {w: episode_seeds(tmp_path, 7, w) for w in (1, 2)}
    assert run1 == run2  # same experiment seed: same episodes, env by env
    streams = [tuple(s) for w in (1, 2) for s in run1[w]]
    assert len(set(streams)) == 4  # two runners x two sub-envs: four different streams
    every = [s for stream in streams for s in stream]
    assert len(set(every)) == len(every)  # no episode played twice
    assert not any(s in HELD_OUT_SEEDS for s in every)


def test_rllib_config_carries_the_experiment_seed_and_the_env_class():
    sys.path.insert(0, str(ROOT / "agents"))
    import train_rllib

    from cpm_traffic.rl.rllib_env import RllibEnv, TaskMetrics

    cfg = train_rllib.make_config(dict(vehicles=2, seed=11), env_runners=3, envs_per_runner=2, num_learners=2,
                                  num_gpus=0.5)
    assert cfg.seed == 11 and cfg.env is RllibEnv and cfg.callbacks_class is TaskMetrics
    assert (cfg.num_env_runners, cfg.num_envs_per_env_runner) == (3, 2)
    assert (cfg.num_learners, cfg.num_gpus_per_learner) == (2, 0.5)
