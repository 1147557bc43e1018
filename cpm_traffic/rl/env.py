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

**The fleet as arrays.** :meth:`CpmParallelEnv.reset_fleet` and
:meth:`CpmParallelEnv.step_fleet` play the same episode as ``reset`` and ``step`` with one row
per car (in the order of ``possible_agents``) instead of one dict entry per agent: with
hundreds of cars per env the per-agent dicts (observations, rewards, flags, infos, actions)
cost more than the observation itself. The worker sends observations as one array either way
(:meth:`~cpm_traffic.rl.observation.Observation.observe_fleet`).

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

    def _obs_dict(self, obs, agents):
        """The worker's observations (one array, a row per car, or a dict) for ``agents``."""
        if isinstance(obs, np.ndarray):
            index = self._index
            return {a: obs[index[a]] for a in agents}
        return {a: obs[a] for a in agents}

    def _reset(self, seed, options):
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
        return obs

    def reset(self, seed=None, options=None):
        obs = self._reset(seed, options)
        return self._obs_dict(obs, self.agents), {a: {} for a in self.agents}

    def _step(self, acts: np.ndarray):
        """One env step from every car's action row (rows of cars not in ``agents`` are
        replaced by the default action); the arrays of :meth:`step_fleet` and the indices of
        the cars that were agents before the step."""
        live = np.flatnonzero(self._alive)
        acts = np.where(self._alive[:, None], acts, self._default_action)
        obs, reward, terms, terminated, outcome, self._state = self._call("step", acts)
        self.num_steps += 1
        reward = np.where(self._alive, np.asarray(reward, dtype=float), 0.0)
        terminated = np.asarray(terminated, dtype=bool) & self._alive
        truncated = self._alive & ~terminated if self.num_steps >= self.max_cycles else np.zeros_like(terminated)
        self._tally.add(live, reward, terms, outcome)
        self._alive &= ~(terminated | truncated)
        names = self.possible_agents
        self.agents = [names[i] for i in np.flatnonzero(self._alive)]
        return obs, reward, terms, terminated, truncated, outcome, live

    def step(self, actions):
        index = self._index
        try:
            rows = [index[a] for a in actions]
        except KeyError:
            unknown = sorted(str(a) for a in actions if a not in index)
            raise ValueError(f"unknown agent(s) {unknown} in the action dict: this env's agents are "
                             f"cpm_0 .. cpm_{len(self.possible_agents) - 1}") from None
        acts = np.tile(self._default_action, (len(self.possible_agents), 1))
        if rows:
            acts[rows] = np.asarray([np.asarray(a, dtype=float).reshape(2) for a in actions.values()])
        obs, reward, terms, terminated, truncated, outcome, live = self._step(acts)
        names = self.possible_agents
        live_names = [names[i] for i in live]
        rew = dict(zip(live_names, reward[live].tolist()))
        term = dict(zip(live_names, terminated[live].tolist()))
        truncs = dict(zip(live_names, truncated[live].tolist()))
        cols = [(k, getattr(outcome, k)[live].tolist()) for k in INFO_KEYS]
        term_cols = [(k, np.asarray(v, dtype=float)[live].tolist()) for k, v in terms.items()]
        infos = {}
        for j, a in enumerate(live_names):
            info = {k: v[j] for k, v in cols}
            info["reward_terms"] = {k: v[j] for k, v in term_cols}
            info["comfort"] = -info["reward_terms"].get("comfort", 0.0)
            infos[a] = info
        for i in np.flatnonzero(terminated | truncated):
            infos[names[i]]["episode"] = self._tally.agent(int(i))
        return self._obs_dict(obs, live_names), rew, term, truncs, infos

    # --- the fleet as arrays -----------------------------------------------------------

    def reset_fleet(self, seed=None, options=None):
        """:meth:`reset` with every car's observation as one array, a row per car (in the
        order of ``possible_agents``); the second value is an empty dict (the infos)."""
        return self._fleet_obs(self._reset(seed, options)), {}

    def step_fleet(self, actions):
        """:meth:`step` for the whole fleet as arrays, one row per car in the order of
        ``possible_agents``: ``actions`` is ``(cars, 2)`` (the rows of cars no longer in
        ``agents`` are ignored). Returns ``obs`` (a row per car), ``rewards``, ``terminated``,
        ``truncated`` (0 / False for cars that were not agents this step) and ``info``: the
        arrays of ``infos``' keys (``progress``, ``collided``, ...), ``reward_terms`` (a dict
        of arrays), ``live`` (the cars that were agents this step) and ``episode`` (car index
        -> its episode dict, for the cars this step ended). The same step as :meth:`step`, with
        no per-agent dicts: what a vectorized learner or a benchmark of many cars reads."""
        acts = np.asarray(actions, dtype=float)
        n = len(self.possible_agents)
        if acts.shape != (n, 2):
            raise ValueError(f"actions of shape {acts.shape}: step_fleet takes one row per car, ({n}, 2)")
        obs, reward, terms, terminated, truncated, outcome, live = self._step(acts)
        info = {k: getattr(outcome, k) for k in INFO_KEYS}
        info["reward_terms"] = {k: np.asarray(v, dtype=float) for k, v in terms.items()}
        info["live"] = np.zeros(n, dtype=bool)
        info["live"][live] = True
        info["episode"] = {int(i): self._tally.agent(int(i)) for i in np.flatnonzero(terminated | truncated)}
        return self._fleet_obs(obs), reward, terminated, truncated, info

    def _fleet_obs(self, obs) -> np.ndarray:
        if isinstance(obs, np.ndarray):
            return obs
        if isinstance(self._obs_space, spaces.Box):
            return np.stack([np.asarray(obs[a]) for a in self.possible_agents])
        raise TypeError(f"the observation's space {self._obs_space} has no rows: use reset() and step()")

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
