"""The env's tasks (``task=``): what a car is asked to do, how it is rewarded, when it is done,
and the success metrics that say whether a policy does it.

The table of the tasks (observation, action, reward, termination, metrics) is in the
:mod:`cpm_traffic.rl` package docstring (and the README).

Without ``task=`` the env keeps its plain configuration (its ``action_mode``, the
``"kinematics"`` observation, the ``"lane_progress"`` reward) and reports the metrics every task
shares (``return``, ``collisions``, ``progress_m``, ``survival_s``).

- **Goal** (``reach_goal``): each car's destination is the point ``goal_distance`` metres
  (env option, default :data:`GOAL_DISTANCE`) ahead along its route at the reset; the remaining
  distance falls by the car's signed progress along the lane centre, and the car has reached
  its goal when it is at or below 0. A car at its goal leaves ``agents`` (terminated, braked
  to a stop where it is).
- **Intersection passage**: the car's lane (the road frame's, :class:`~cpm_traffic.rl.road.RoadFrame`)
  changes from one edge to another at a junction that at least two incoming edges lead into
  (an intersection; a junction that only joins two edges one after the other is not one).
- **Lateral offset, heading error**: from the lane centre point the road frame picks for the car.

Per car, the last step's ``infos[agent]["episode"]`` holds its episode: the summed
``reward_terms``, ``return``, ``steps`` and the metrics above for that car;
:meth:`~cpm_traffic.rl.env.CpmParallelEnv.episode_metrics` gives the fleet's metrics of the
episode so far, and :func:`fleet_metrics` computes them from the per-car episode dicts (what
``agents/train_rllib.py`` logs and ``agents/evaluate.py`` reports).

The task objects run in two places: the env process (:meth:`Task.feature_bounds`, the
metrics) and the env's worker process (:meth:`Task.reset`, :meth:`Task.update`,
:meth:`Task.features`, on the :class:`~cpm_traffic.rl.simulation.EnvRunner`).
"""

from __future__ import annotations

import math

import numpy as np

from cpm_traffic.rl.reward import LaneProgressReward, ReachGoalReward, ThroughputReward

STEP_S = 0.2  #: s per env step (one trajectory period)
GOAL_DISTANCE = 6.0  #: m along the route to each car's goal (``reach_goal``)


class Task:
    """The plain env (no task): the shared metrics, no features, no goal."""

    name = "none"
    action_mode: str | None = None  #: the action mode the task needs (None: any)
    reward = LaneProgressReward
    headline = "progress_m"  #: the metric evaluation and the learning curve lead with
    feature_names: tuple = ()

    def __init__(self, max_cycles: int = 500, goal_distance: float = GOAL_DISTANCE):
        self.max_cycles = int(max_cycles)
        self.goal_distance = float(goal_distance)

    # --- env process ------------------------------------------------------------------
    def feature_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Bounds of the features the task appends to the kinematics observation."""
        return np.zeros(0, np.float32), np.zeros(0, np.float32)

    # --- worker process ---------------------------------------------------------------
    def reset(self, runner) -> None:
        """A new episode on ``runner`` (started)."""
        runner.task = self
        self.steps = 0

    def update(self, runner, outcome) -> None:
        """After an env step: fill the task's fields of ``outcome`` (``reached``, ``passages``)."""
        self.steps += 1

    def features(self, runner) -> np.ndarray:
        """The task's observation features, one row per car."""
        return np.zeros((runner.fleet.n, 0))

    def _time_left(self, n: int) -> np.ndarray:
        return np.full(n, max(1.0 - self.steps / self.max_cycles, 0.0))


class ReachGoal(Task):
    name = "reach_goal"
    action_mode = "high"
    reward = ReachGoalReward
    headline = "success_rate"
    feature_names = ("goal_left", "time_left")

    def feature_bounds(self):
        return np.array([-1.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32)

    def reset(self, runner):
        super().reset(runner)
        self.left = np.full(runner.fleet.n, self.goal_distance)
        self.done = np.zeros(runner.fleet.n, dtype=bool)

    def update(self, runner, outcome):
        super().update(runner, outcome)
        alive = runner.alive & ~self.done
        self.left = np.where(alive, self.left - outcome.progress, self.left)
        outcome.reached = alive & (self.left <= 0.0)
        self.done |= outcome.reached

    def features(self, runner):
        return np.column_stack([self.left / self.goal_distance, self._time_left(runner.fleet.n)])


class IntersectionThroughput(Task):
    name = "intersection_throughput"
    action_mode = "high"
    reward = ThroughputReward
    headline = "throughput_per_min"
    feature_names = ("on_intersection", "time_left")

    def feature_bounds(self):
        return np.array([0.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32)

    def reset(self, runner):
        super().reset(runner)
        layout = getattr(runner.road, "junction_layout", None)  # kept with the road frame (one per network)
        if layout is None:
            layout = runner.road.junction_layout = self._layout(runner)
        self.lane_edge, self.ends_at_intersection, self.in_intersection = layout
        d = runner.fleet.dynamics
        _, _, _, lane, _ = runner.road.place(d.x, d.y, d.yaw)
        self.last_edge = np.where(lane >= 0, self.lane_edge[lane], -1)
        self.lane = lane

    @staticmethod
    def _layout(runner):
        """Per road-frame lane: its edge's index (-1 for junction lanes), per edge whether it
        ends at an intersection, per lane whether it lies inside one."""
        lanes = runner.road.lanes
        edges = sorted({lane.rsplit("_", 1)[0] for lane in lanes if not lane.startswith(":")})
        edge_index = {e: k for k, e in enumerate(edges)}
        lane_edge = np.array([-1 if lane.startswith(":") else edge_index[lane.rsplit("_", 1)[0]] for lane in lanes])
        incoming: dict[str, set] = {}
        end_of: dict[str, str] = {}
        for lane in lanes:
            if lane.startswith(":"):
                continue
            edge = lane.rsplit("_", 1)[0]
            for _to, via in runner.world.lane_links(lane):
                if via:
                    junction = via[1:].rsplit("_", 2)[0]
                    incoming.setdefault(junction, set()).add(edge)
                    end_of[edge] = junction
        crossings = {j for j, into in incoming.items() if len(into) >= 2}
        ends = np.array([end_of.get(e) in crossings for e in edges] + [False])  # index -1: none
        inside = np.array([lane.startswith(":") and lane[1:].rsplit("_", 2)[0] in crossings for lane in lanes])
        return lane_edge, ends, inside

    def update(self, runner, outcome):
        super().update(runner, outcome)
        self.lane = outcome.lane
        edge = np.where(outcome.lane >= 0, self.lane_edge[outcome.lane], -1)
        moved = (edge >= 0) & (self.last_edge >= 0) & (edge != self.last_edge)
        passed = moved & self.ends_at_intersection[self.last_edge] & runner.alive
        outcome.passages = passed.astype(np.int64)
        self.last_edge = np.where(edge >= 0, edge, self.last_edge)

    def features(self, runner):
        on = np.where(self.lane >= 0, self.in_intersection[self.lane], False)
        return np.column_stack([on.astype(float), self._time_left(runner.fleet.n)])


class LaneKeeping(Task):
    name = "lane_keeping"
    action_mode = "low"
    reward = LaneProgressReward
    headline = "progress_m"
    feature_names = ("lateral", "sin_heading_error", "cos_heading_error", "on_road")

    def feature_bounds(self):
        return np.array([-0.3, -1.0, -1.0, 0.0], np.float32), np.array([0.3, 1.0, 1.0, 1.0], np.float32)

    def features(self, runner):
        d = runner.fleet.dynamics
        tangent, off_road, _, _, lateral = runner.road.place(d.x, d.y, d.yaw)
        heading = np.arctan2(tangent[:, 1], tangent[:, 0])
        err = np.where(off_road, 0.0, d.yaw - heading)
        return np.column_stack([lateral, np.sin(err), np.where(off_road, 1.0, np.cos(err)), ~off_road])


#: name -> class of the built-in tasks
TASKS = {t.name: t for t in (ReachGoal, IntersectionThroughput, LaneKeeping)}


def make_task(spec, **kw) -> Task:
    """The task ``spec`` names (None or ``"none"``, :attr:`Task.name`: the plain env); ``-`` and
    ``_`` are the same in names."""
    if spec is None or spec == Task.name:
        return Task(**kw)
    if isinstance(spec, Task):
        return spec
    name = spec.replace("-", "_") if isinstance(spec, str) else spec
    if name not in TASKS:
        raise ValueError(f"task = {spec!r}: use one of {sorted(TASKS)}")
    return TASKS[name](**kw)


class EpisodeTally:
    """Per car, the running sums of one episode (env process): what ``infos[agent]["episode"]`` reports."""

    def __init__(self, n: int):
        self.n = n
        self.steps = np.zeros(n, dtype=np.int64)
        self.ret = np.zeros(n)
        self.progress = np.zeros(n)
        self.abs_lateral = np.zeros(n)
        self.passages = np.zeros(n, dtype=np.int64)
        self.flags = {k: np.zeros(n, dtype=bool) for k in ("collided", "off_road", "wrong_way", "deactivated",
                                                            "reached")}
        self.reach_step = np.full(n, -1)
        self.terms: dict[str, np.ndarray] = {}

    def add(self, live: np.ndarray, reward: np.ndarray, terms: dict, outcome) -> None:
        """One env step for the cars in ``live`` (indices)."""
        self.steps[live] += 1
        self.ret[live] += reward[live]
        self.progress[live] += outcome.progress[live]
        self.abs_lateral[live] += np.abs(outcome.lateral[live])
        self.passages[live] += outcome.passages[live]
        for k, flag in self.flags.items():
            flag[live] |= np.asarray(getattr(outcome, k))[live].astype(bool)
        newly = np.zeros(self.n, dtype=bool)
        newly[live] = np.asarray(outcome.reached)[live] & (self.reach_step[live] < 0)
        self.reach_step[newly] = self.steps[newly]
        for k, v in terms.items():
            acc = self.terms.setdefault(k, np.zeros(self.n))
            acc[live] += np.asarray(v, dtype=float)[live]

    def agent(self, i: int) -> dict:
        """Car ``i``'s episode so far."""
        steps = int(self.steps[i])
        reached = bool(self.flags["reached"][i])
        return {
            "steps": steps,
            "return": float(self.ret[i]),
            "reward_terms": {k: float(v[i]) for k, v in self.terms.items()},
            "progress_m": float(self.progress[i]),
            "mean_abs_lateral_m": float(self.abs_lateral[i] / steps) if steps else 0.0,
            "passages": int(self.passages[i]),
            "reached": reached,
            "time_to_goal_s": float(self.reach_step[i] * STEP_S) if reached else None,  # (no NaN in infos)
            **{k: bool(v[i]) for k, v in self.flags.items() if k != "reached"},
        }


def fleet_metrics(task: str | None, agents: list[dict], episode_steps: int) -> dict:
    """A task's metrics of one episode from its per-car episode dicts (see the module docstring)."""
    name = make_task(task).name
    n = max(len(agents), 1)

    def mean(key):
        return float(sum(float(a[key]) for a in agents) / n)

    out = {
        "cars": len(agents),
        "episode_steps": int(episode_steps),
        "return": mean("return"),
        "collisions": int(sum(a["collided"] for a in agents)),
        "progress_m": mean("progress_m"),
        "survival_s": mean("steps") * STEP_S,
    }
    if name == "reach_goal":
        times = [a["time_to_goal_s"] for a in agents if a["reached"]]
        out["success_rate"] = mean("reached")
        out["time_to_goal_s"] = float(np.mean(times)) if times else float("nan")
    elif name == "intersection_throughput":
        minutes = episode_steps * STEP_S / 60.0
        passages = int(sum(a["passages"] for a in agents))
        out["passages"] = passages
        out["throughput_per_min"] = passages / minutes if minutes > 0 else 0.0
        out["success"] = 1.0 if out["collisions"] == 0 else 0.0
    elif name == "lane_keeping":
        out["off_road_rate"] = mean("off_road")
        out["wrong_way_rate"] = mean("wrong_way")
        out["mean_abs_lateral_m"] = mean("mean_abs_lateral_m")
    terms = sorted({k for a in agents for k in a["reward_terms"]})
    for k in terms:
        out[f"reward_terms/{k}"] = float(sum(a["reward_terms"].get(k, 0.0) for a in agents) / n)
    return {k: (v if not (isinstance(v, float) and math.isinf(v)) else float("nan")) for k, v in out.items()}
