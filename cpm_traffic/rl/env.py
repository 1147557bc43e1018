"""The fleet as a PettingZoo environment: one agent per controlled car (``"cpm_<id>"``).

PettingZoo's module-level names: ``parallel_env(**config)`` (the
:class:`CpmParallelEnv`), ``raw_env(**config)`` (its AEC conversion, unwrapped) and
``env(**config)`` (the AEC env with PettingZoo's standard wrappers: actions clipped into
their space, call order enforced). Config: the scenario keys of
:mod:`cpm_traffic.sim.scenario` (default: the CPM Lab map, 20 cars) plus

- ``action_mode``: ``"high"`` (default) or ``"low"`` (:mod:`cpm_traffic.rl.actions`);
- ``observation``: a name, an :class:`~cpm_traffic.rl.observation.Observation` subclass or
  instance (default ``"kinematics"``; :mod:`cpm_traffic.rl.observation`);
- ``reward``: a name, a :class:`~cpm_traffic.rl.reward.Reward` subclass or instance, or a
  dict of the default's weights (default ``"lane_progress"``; :mod:`cpm_traffic.rl.reward`);
- ``neighbours``: K nearest vehicles in the default observation (default 4);
- ``max_cycles``: steps per episode before every agent is truncated (default 500);
- ``seed``: the seed of the first episode when ``reset()`` gets none;
- ``task``: ``None`` (default) or a task of :mod:`cpm_traffic.rl.tasks` (``"reach_goal"``,
  ``"intersection_throughput"``, ``"lane_keeping"``): it sets the action mode, the default
  observation and reward, and what :meth:`CpmParallelEnv.episode_metrics` reports (the table
  in :mod:`cpm_traffic.rl`); ``goal_distance``: metres to each car's goal in ``reach_goal`` (default 6);
- ``record_dir``: a folder; each episode is recorded in ``record_dir/seed_<seed>/`` as a run
  folder the viewer opens (states recorded; SUMO is restarted at each reset);
- ``render_mode``: ``None`` or ``"rgb_array"``.

One env step is one trajectory period (200 ms = 10 car ticks of 20 ms). Underneath it is
the closed loop of :class:`cpm_traffic.sim.runner.FleetRunner` (SUMO, the lane-following
agent, the command stack and the identified dynamics), run in a worker process
(:mod:`cpm_traffic.rl.worker`) by :class:`cpm_traffic.rl.simulation.EnvRunner`, so a policy
drives the same stack as a scenario script.

``infos[agent]`` holds ``reward_terms`` (each term's share of the step's reward), and
``progress``, ``collided``, ``off_road``, ``wrong_way``, ``deactivated``, ``violations``,
``mode``, ``comfort``. **Termination**: collided, off the road, wrong way or deactivated; a
terminated car leaves ``agents``, is braked to a stop and stays where it is, as an obstacle
SUMO's traffic sees. Routes are extended forever, so no car finishes. **Truncation**: every
agent after ``max_cycles`` steps.

**Seeds.** ``reset(seed=s)`` plays scenario seed ``s`` (``0 <= s < 2**31``, SUMO's range),
so the same seed and actions give the same episode; the following seedless resets draw their
seeds from ``numpy.random.default_rng(s)``. Parallel envs of one experiment each get their
own stream with :func:`seed_stream` ``(experiment_seed, runner_index, env_index)``
(``agents/train_rllib.py`` does this for every RLlib env runner and sub-env).

``state()`` is every car's ``x, y, cos yaw, sin yaw, speed, yaw rate, alive`` then every
background vehicle's ``x, y, cos yaw, sin yaw, present`` (fixed size).
"""

from __future__ import annotations

import numbers
from pathlib import Path

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cpm_traffic.rl import actions as act
from cpm_traffic.rl.observation import TaskObservation, make_observation
from cpm_traffic.rl.reward import make_reward
from cpm_traffic.rl.tasks import EpisodeTally, fleet_metrics, make_task
from cpm_traffic.rl.worker import WorkerClient, WorkerDied  # noqa: F401 - WorkerDied is part of the API
from cpm_traffic.sim.scenario import ScenarioError, from_dict

STATE_BOUND = 1000.0
SEED_LIMIT = 2**31  #: scenario (SUMO) seeds are 0 <= seed < SEED_LIMIT
HELD_OUT_SEEDS = range(0, 10_000)  #: evaluation seeds: training's seed streams and seedless resets never draw them
#: the largest vehicle_id a lab message carries (uint8)
MAX_MESSAGE_ID = 255

ENV_KEYS = ("action_mode", "max_cycles", "seed", "render_mode", "neighbours", "reward", "observation", "task",
            "goal_distance", "record_dir")
INFO_KEYS = ("progress", "collided", "off_road", "wrong_way", "deactivated", "violations", "mode", "reached",
             "passages", "lateral")


def seed_stream(experiment_seed: int, *indices: int) -> int:
    """A scenario seed of its own for each (runner, sub-env) index of one experiment seed
    (numpy's SeedSequence: distinct indices give independent streams)."""
    state = np.random.SeedSequence([_check_seed(experiment_seed), *(int(i) for i in indices)]).generate_state(1)
    return HELD_OUT_SEEDS.stop + int(state[0] % (SEED_LIMIT - HELD_OUT_SEEDS.stop))


def _check_seed(seed) -> int:
    if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"seed = {seed!r}: must be a whole number in 0 .. {SEED_LIMIT - 1}")
    if not 0 <= int(seed) < SEED_LIMIT:
        raise ValueError(f"seed = {seed}: must be in 0 .. {SEED_LIMIT - 1} (SUMO's seed range)")
    return int(seed)


class CpmParallelEnv(ParallelEnv):
    """The fleet as a PettingZoo ParallelEnv; see the module docstring."""

    metadata = {"name": "cpm_traffic_v0", "render_modes": ["rgb_array"], "render_fps": 5, "is_parallelizable": True}

    def __init__(self, **config):
        env_cfg = {k: config.pop(k) for k in ENV_KEYS if k in config}
        self.max_cycles = env_cfg.get("max_cycles", 500)
        if isinstance(self.max_cycles, bool) or not isinstance(self.max_cycles, numbers.Integral) or self.max_cycles < 1:
            raise ValueError(f"max_cycles = {self.max_cycles!r}: must be a whole number >= 1")
        goal = env_cfg.get("goal_distance", 6.0)
        if isinstance(goal, bool) or not isinstance(goal, numbers.Real) or not np.isfinite(goal) or goal <= 0:
            raise ValueError(f"goal_distance = {goal!r}: must be a number of metres > 0")
        self.task = make_task(env_cfg.get("task"), max_cycles=self.max_cycles, goal_distance=float(goal))
        self.action_mode = env_cfg.get("action_mode", self.task.action_mode or "high")
        if self.action_mode not in act.MODES:
            raise ScenarioError(f"action_mode {self.action_mode!r}: use 'high' or 'low'")
        if self.task.action_mode and self.action_mode != self.task.action_mode:
            raise ScenarioError(f"action_mode {self.action_mode!r}: task {self.task.name!r} is played in "
                                f"{self.task.action_mode!r} mode")
        self.render_mode = env_cfg.get("render_mode")
        if self.render_mode not in (None, "rgb_array"):
            raise ScenarioError(f"render_mode {self.render_mode!r}: use None or 'rgb_array'")
        neighbours = env_cfg.get("neighbours", 4)
        if isinstance(neighbours, bool) or not isinstance(neighbours, numbers.Integral) or neighbours < 0:
            raise ValueError(f"neighbours = {neighbours!r}: must be a whole number >= 0")
        if "observation" not in env_cfg and self.task.feature_names:
            self.observation = TaskObservation(int(neighbours), self.task.feature_bounds())
        else:
            self.observation = make_observation(env_cfg.get("observation", "kinematics"), neighbours=int(neighbours))
        self.reward = make_reward(env_cfg["reward"]) if "reward" in env_cfg else self.task.reward()
        base = {"vehicles": 20, "record_states": False}
        if self.action_mode == "low":
            # low-level actions move the SUMO vehicles onto the cars (moveToXY), which the
            # intersection manager's space bookkeeping does not follow
            base["intersection_manager"] = False
        base.update(config)
        if "seed" in env_cfg:
            base["seed"] = _check_seed(env_cfg["seed"])
        self.scenario = from_dict(base)  # checks every key here, not in the worker
        n = self.scenario.vehicles
        if n < 1:
            raise ValueError(f"vehicles = {n}: the env needs at least one car (one agent)")
        if self.action_mode == "low" and max(self.scenario.controlled_ids()) > MAX_MESSAGE_ID:
            # low mode sends each car the lab's VehicleCommandDirect, whose vehicle_id is a uint8
            raise ScenarioError(f"vehicles = {n}: action_mode 'low' sends the lab's Direct messages, whose "
                                f"vehicle ids end at {MAX_MESSAGE_ID}; use at most {MAX_MESSAGE_ID + 1} cars "
                                "or action_mode 'high'")
        self._cfg = {"scenario": {**base, "seed": self.scenario.seed}, "action_mode": self.action_mode,
                     "observation": self.observation, "reward": self.reward, "task": self.task,
                     "record_dir": str(Path(env_cfg["record_dir"]).resolve()) if env_cfg.get("record_dir") else None}
        self.possible_agents = [f"cpm_{i}" for i in range(n)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._obs_space = self.observation.space()
        self._act_space = act.action_space(self.action_mode)
        self._default_action = act.default_action(self.action_mode)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        sdim = 7 * n + 5 * self.scenario.background
        self.state_space = spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(sdim,), dtype=np.float32)
        self._seeds = np.random.default_rng(self.scenario.seed)
        self._next_seed = self.scenario.seed
        self._worker: WorkerClient | None = None
        self._closed = False
        self._started = False
        self._state = np.zeros(sdim, dtype=np.float32)
        self._alive = np.zeros(n, dtype=bool)
        self.num_steps = 0
        self._tally = EpisodeTally(n)

    # --- spaces ---------------------------------------------------------------------

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # --- worker ---------------------------------------------------------------------

    @property
    def _proc(self):
        """The worker process (None before the first reset and after close)."""
        return self._worker.proc if self._worker is not None else None

    def _call(self, *msg):
        if self._closed:
            raise RuntimeError(f"{msg[0]}() after close(): this env is closed, make a new one")
        if self._worker is None or not self._started:
            raise RuntimeError(f"{msg[0]}() before reset(): call reset() first")
        return self._worker.call(*msg)

    def close(self):
        """Stop the worker process (also done on garbage collection and at exit)."""
        if self._worker is not None:
            self._worker.close()
        self._worker = None
        self._closed = True
        self.agents = []

    # --- the API --------------------------------------------------------------------

    def _obs_dict(self, obs: dict, agents):
        return {a: obs[a] for a in agents}

    def reset(self, seed=None, options=None):
        if self._closed:
            raise RuntimeError("reset() after close(): this env is closed, make a new one")
        if seed is not None:
            episode_seed = _check_seed(seed)
            self._seeds = np.random.default_rng(episode_seed)
        else:
            episode_seed = self._next_seed
        self._next_seed = int(self._seeds.integers(HELD_OUT_SEEDS.stop, SEED_LIMIT))
        if self._worker is None or not self._worker.alive:
            self._worker = WorkerClient(self._cfg)
        self._started = True
        obs, self._state = self._worker.call("reset", episode_seed)
        self.episode_seed = episode_seed
        self.agents = list(self.possible_agents)
        self._alive[:] = True
        self.num_steps = 0
        self._tally = EpisodeTally(len(self.possible_agents))
        return self._obs_dict(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions):
        unknown = sorted(str(a) for a in actions if a not in self._index)
        if unknown:
            raise ValueError(f"unknown agent(s) {unknown} in the action dict: this env's agents are "
                             f"cpm_0 .. cpm_{len(self.possible_agents) - 1}")
        acts = np.tile(self._default_action, (len(self.possible_agents), 1))
        for a, action in actions.items():
            i = self._index[a]
            if self._alive[i]:
                acts[i] = np.asarray(action, dtype=float).reshape(2)
        obs, reward, terms, terminated, outcome, self._state = self._call("step", acts)
        self.num_steps += 1
        live = self.agents
        trunc = self.num_steps >= self.max_cycles
        rew = {a: float(reward[self._index[a]]) for a in live}
        term = {a: bool(terminated[self._index[a]]) for a in live}
        truncs = {a: trunc and not term[a] for a in live}
        self._tally.add(np.array([self._index[a] for a in live], dtype=np.int64), np.asarray(reward, dtype=float),
                        terms, outcome)
        infos = {}
        for a in live:
            i = self._index[a]
            info = {k: getattr(outcome, k)[i].item() for k in INFO_KEYS}
            info["reward_terms"] = {k: float(v[i]) for k, v in terms.items()}
            info["comfort"] = -info["reward_terms"].get("comfort", 0.0)
            if term[a] or truncs[a]:
                info["episode"] = self._tally.agent(i)
            infos[a] = info
        self.agents = [a for a in live if not (term[a] or truncs[a])]
        for a in live:
            if term[a] or truncs[a]:
                self._alive[self._index[a]] = False
        return self._obs_dict(obs, live), rew, term, truncs, infos

    def state(self) -> np.ndarray:
        return self._state.copy()

    def episode_metrics(self) -> dict:
        """The task's metrics of the episode so far, over every car (:func:`cpm_traffic.rl.tasks.fleet_metrics`)."""
        return fleet_metrics(self.task.name, [self._tally.agent(i) for i in range(len(self.possible_agents))],
                             self.num_steps)

    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        return self._call("render")

    def save_png(self, path) -> Path:
        """Write the current frame to a PNG file."""
        from matplotlib.image import imsave

        path = Path(path)
        imsave(path, self._call("render"))
        return path

    def place_car(self, agent: str, x: float, y: float, yaw: float):
        """Put a car at rest at a pose (for tests and set-ups, in low mode); returns the observations."""
        obs = self._call("place", self._index[agent], float(x), float(y), float(yaw))
        return self._obs_dict(obs, self.agents)


def parallel_env(**config) -> CpmParallelEnv:
    """The fleet as a PettingZoo ParallelEnv (see the module docstring for the config)."""
    return CpmParallelEnv(**config)


def raw_env(**config):
    """The AEC version, unwrapped (PettingZoo's ``parallel_to_aec_wrapper`` over :func:`parallel_env`)."""
    from pettingzoo.utils.conversions import parallel_to_aec_wrapper

    return parallel_to_aec_wrapper(parallel_env(**config))


def env(**config):
    """The AEC version with PettingZoo's standard wrappers: out-of-bounds actions clipped, call order enforced."""
    from pettingzoo.utils import wrappers

    return wrappers.OrderEnforcingWrapper(wrappers.ClipOutOfBoundsWrapper(raw_env(**config)))
