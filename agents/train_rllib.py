"""PPO (Ray RLlib) over the CPM fleet env: one policy shared by every car, CPU only.

Each RLlib env runner is a Ray actor process holding one
``cpm_traffic.rl.env.parallel_env`` (which runs SUMO in its own worker process),
so sampling scales with ``--env-runners`` on one machine or, with
``--address``, over a Ray cluster (cpm_traffic must be installed on every node)::

    pip install -e ".[train]"
    python agents/train_rllib.py --iterations 20                      # local Ray, 2 env runners
    python agents/train_rllib.py --address auto --env-runners 16      # an existing cluster

Seeding: ``--seed`` is the experiment seed. RLlib's own seed (``config.debugging(seed=...)``)
is set to it, and every env (env runner ``w``, sub-env ``v``) plays its own episode seeds,
starting from ``cpm_traffic.rl.env.seed_stream(seed, w, v)``, so runners add data instead
of copies and a run is reproducible from its seed.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys

from cpm_traffic.extras import require_or_exit

SHARED = "shared"


def make_config(env_config: dict, *, env_runners: int = 2, batch: int = 4000, minibatch: int = 500,
                epochs: int = 10, cpus_per_runner: float = 1.0, lr: float = 3e-4):
    """The PPO config: parameter sharing (every agent maps to one policy), CPU learner."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv
    from ray.tune.registry import register_env

    def env_creator(cfg):
        from cpm_traffic.rl.env import parallel_env, seed_stream

        # cfg is an EnvContext: the env config plus this env's runner and sub-env index
        index = (getattr(cfg, "worker_index", 0), getattr(cfg, "vector_index", 0))
        env_cfg = dict(cfg)
        env_cfg["seed"] = seed_stream(env_cfg.get("seed", 0), *index)
        return ParallelPettingZooEnv(parallel_env(**env_cfg))

    register_env("cpm_traffic", env_creator)
    return (
        PPOConfig()
        .environment("cpm_traffic", env_config=env_config)
        .framework("torch")
        .debugging(seed=env_config.get("seed", 0))
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=1,
                     num_cpus_per_env_runner=cpus_per_runner, sample_timeout_s=600)
        .learners(num_learners=0, num_gpus_per_learner=0)
        .multi_agent(policies={SHARED}, policy_mapping_fn=lambda agent_id, *a, **k: SHARED)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED: RLModuleSpec()}))
        .training(train_batch_size_per_learner=batch, minibatch_size=min(minibatch, batch),
                  num_epochs=epochs, lr=lr)
    )


def episode_return(result: dict) -> float:
    """Mean episode return (summed over agents) of an iteration, NaN before any episode ended."""
    er = result.get("env_runners", {})
    value = er.get("episode_return_mean", float("nan"))
    return float(value) if value is not None else float("nan")


def train(env_config: dict, iterations: int = 1, address: str | None = None, checkpoint_dir: str | None = None,
          log=print, **kw) -> dict:
    """Run PPO for ``iterations``; returns the last result dict."""
    import ray

    if not ray.is_initialized():
        if address:
            ray.init(address=address)
        else:  # local: room for the env runners next to the driver, even on 2 cores
            ray.init(num_cpus=max(os.cpu_count() or 1, kw.get("env_runners", 2) + 1), include_dashboard=False)
    algo = make_config(env_config, **kw).build_algo()
    try:
        result = {}
        for it in range(iterations):
            result = algo.train()
            er = result.get("env_runners", {})
            log(f"iteration {it + 1}: episode return {episode_return(result):.3f}, "
                f"episodes {er.get('num_episodes', 0)}, env steps {er.get('num_env_steps_sampled_lifetime', 0)}")
        if checkpoint_dir:
            log(f"checkpoint: {algo.save(os.path.abspath(checkpoint_dir))}")
        return result
    finally:
        algo.stop()


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description="PPO over the CPM fleet env (shared policy, CPU)")
    ap.add_argument("--address", default=None, help="Ray cluster address (ray.init(address=...)), e.g. 'auto' "
                                                    "or 'ray://head:10001'; default: a local Ray")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--env-runners", type=int, default=2, help="env runner processes (at least 2)")
    ap.add_argument("--cpus-per-runner", type=float, default=1.0)
    ap.add_argument("--batch", type=int, default=4000, help="env steps per training batch")
    ap.add_argument("--minibatch", type=int, default=500)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--network", default="cpm_lab")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--background", type=int, default=0)
    ap.add_argument("--action-mode", default="high", choices=["high", "low"])
    ap.add_argument("--max-cycles", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--checkpoint-dir", default=None)
    a = ap.parse_args(argv)
    require_or_exit("train", "training", "train_rllib")
    if a.env_runners < 2:
        ap.error("--env-runners must be at least 2")
    env_config = dict(network=a.network, vehicles=a.vehicles, background=a.background,
                      action_mode=a.action_mode, max_cycles=a.max_cycles, seed=a.seed)
    result = train(env_config, a.iterations, a.address, a.checkpoint_dir, env_runners=a.env_runners,
                   batch=a.batch, minibatch=a.minibatch, epochs=a.epochs, cpus_per_runner=a.cpus_per_runner)
    ret = episode_return(result)
    print(json.dumps({"episode_return_mean": ret if math.isfinite(ret) else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
