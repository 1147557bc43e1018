"""The env as RLlib sees it (needs the ``train`` extra): an importable env class, the policy
mapping and the callback that logs the task metrics.

:class:`RllibEnv` is given to ``config.environment(env=RllibEnv)`` as a class, not as a
``register_env`` name, so a checkpoint names it by its import path and
``Algorithm.from_checkpoint`` works in a fresh process without registering anything.

**Seeds.** Each env plays the episode seeds of
:func:`cpm_traffic.rl.env.seed_stream` ``(experiment_seed, runner_index, sub_env_index)``:
the runner index is RLlib's ``worker_index``; the sub-env index is the env's place among the
envs made in its runner process (RLlib's multi-agent vector env gives every sub-env the same
``EnvContext``, ``vector_index`` 0). The seed RLlib passes to the first ``reset``
(``config.seed + worker_index + sub-env``, which would repeat across neighbouring experiment
seeds and fall into the held-out evaluation seeds) is ignored; RLlib's seed still seeds the
policy's sampling (torch, numpy, random) on every runner. Training seeds are never in
:data:`cpm_traffic.rl.env.HELD_OUT_SEEDS` (0-9999), which ``agents/evaluate.py`` uses.

**Agent ids.** RLlib's agent ids are the car indices (ints: agent ``i`` is the env's
``"cpm_<i>"``, ``RllibEnv.names[i]``). RLlib iterates agent ids as Python sets (in its
episodes, connectors and learner batches), so their order decides which car gets which
sampled action and how a batch is laid out. A set of strings iterates in an order that
changes with each process's string-hash seed (``PYTHONHASHSEED``), so two runs of one
experiment seed would sample different actions; a set of small ints iterates in the same order in
every process, so the same experiment seed gives the same run, env runners and learner alike.
"""

from __future__ import annotations

import itertools
import math

import gymnasium as gym
from ray.rllib.callbacks.callbacks import RLlibCallback
from ray.rllib.env.multi_agent_env import MultiAgentEnv

from cpm_traffic.rl.env import parallel_env, seed_stream
from cpm_traffic.rl.tasks import fleet_metrics

_made = itertools.count()  #: envs made in this process (the sub-env index)
SHARED = "shared"  #: the module id of the policy every car plays


def policy_mapping(agent_id, *args, **kwargs) -> str:
    """Every car plays the shared policy (importable from the package: runner processes and
    checkpoints find it by name, whatever script built the config)."""
    return SHARED


class RllibEnv(MultiAgentEnv):
    """``parallel_env(**config)`` for RLlib, with its own seed stream and integer agent ids
    (module docstring)."""

    def __init__(self, config=None):
        super().__init__()
        cfg = dict(config or {})
        self.runner_index = int(getattr(config, "worker_index", 0) or 0)
        self.sub_env_index = next(_made)
        self.experiment_seed = int(cfg.get("seed", 0))
        cfg["seed"] = seed_stream(self.experiment_seed, self.runner_index, self.sub_env_index)
        self.task = cfg.get("task")
        self.par_env = parallel_env(**cfg)
        self.names = list(self.par_env.possible_agents)  #: agent id i is the car named names[i]
        self._ids = {name: i for i, name in enumerate(self.names)}
        self.possible_agents = list(range(len(self.names)))
        self.agents = []
        self.observation_spaces = {i: self.par_env.observation_space(a) for i, a in enumerate(self.names)}
        self.action_spaces = {i: self.par_env.action_space(a) for i, a in enumerate(self.names)}
        self.observation_space = gym.spaces.Dict(self.observation_spaces)
        self.action_space = gym.spaces.Dict(self.action_spaces)
        self.reset()  # the first episode's seed is the stream's first (as RLlib's PettingZoo wrapper does)

    def _by_id(self, d: dict) -> dict:
        ids = self._ids
        return {ids[a]: v for a, v in d.items()}

    def reset(self, *, seed=None, options=None):
        obs, info = self.par_env.reset(seed=None, options=options)  # RLlib's seed: see the module docstring
        self.agents = [self._ids[a] for a in self.par_env.agents]
        return self._by_id(obs), self._by_id(info or {})

    def step(self, action_dict):
        names = self.names
        obs, rew, term, trunc, infos = self.par_env.step({names[i]: a for i, a in action_dict.items()})
        self.agents = [self._ids[a] for a in self.par_env.agents]
        term, trunc = self._by_id(term), self._by_id(trunc)
        term["__all__"] = all(term.values())
        trunc["__all__"] = all(trunc.values())
        return self._by_id(obs), self._by_id(rew), term, trunc, self._by_id(infos)

    def close(self):
        self.par_env.close()

    def render(self):
        return self.par_env.render()

    @property
    def episode_seed(self) -> int:
        return self.par_env.episode_seed


class TaskMetrics(RLlibCallback):
    """Logs the task's episode metrics (``env_runners/task/<name>`` in a result: the mean over
    the last 100 episodes, as RLlib's ``episode_return_mean``) from each car's last
    ``infos[agent]["episode"]``."""

    def on_episode_end(self, *, episode, metrics_logger=None, env=None, env_index=0, **kwargs):
        agents, steps = [], 0
        for aid, agent_episode in episode.agent_episodes.items():
            try:
                info = agent_episode.get_infos(-1)
            except (IndexError, ValueError):
                continue
            if isinstance(info, dict) and "episode" in info:
                agents.append(info["episode"])
                steps = max(steps, info["episode"]["steps"])
        if not agents or metrics_logger is None:
            return
        runner = kwargs.get("env_runner")
        task = runner.config.env_config.get("task") if runner is not None else None
        for key, value in fleet_metrics(task, agents, steps).items():
            if isinstance(value, (int, float)) and math.isfinite(value):
                metrics_logger.log_value(("task", key), float(value), reduce="mean", window=100)
