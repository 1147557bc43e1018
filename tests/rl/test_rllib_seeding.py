"""Seeding of the RLlib envs (``cpm_traffic.rl.rllib_env``), without torch and without training.

Each env runner is a process of its own: here, one subprocess per runner makes its sub-envs
the way RLlib's multi-agent runner does (one ``EnvContext`` for all of them, ``worker_index``
the runner's, RLlib's seed passed to the first reset) and reports the episode seeds its
envs play. Two "runs" of one experiment seed draw the same episodes; runners and sub-envs
draw different ones; none is a held-out evaluation seed.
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
