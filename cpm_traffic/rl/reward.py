"""Rewards, as objects a user can replace (the env's ``reward=``).

A :class:`Reward` turns one env step's :class:`StepOutcome` (what happened to every car over
the step, measured by the simulation) into one reward per car and its per-term breakdown;
the env reports the breakdown in ``infos[agent]["reward_terms"]``, so a user sees what drove a
return. It runs in the env's worker process: a reward given to the env must be picklable (a
module-level class or an instance of one).

``reward=`` takes a name of :data:`REWARDS`, a ``Reward`` subclass (made with no arguments),
an instance, or a dict of weights for the default. The default, ``"lane_progress"``, per car
and step::

    r = 10 progress - 10 collided - 10 (off_road + wrong_way) - 5 (deactivated + violations)
        - 0.05 |mean accel| - 0.5 |servo change|

``progress`` is signed progress (m) along the lane centre the car drives on
(:class:`~cpm_traffic.rl.road.RoadFrame`): reversing or circling earns nothing or loses; the
odometer is not used. ``collided``: the car's box overlapped another car or a background
vehicle during the step (both parties get it); ``off_road``: no lane centre within
:data:`~cpm_traffic.rl.road.OFF_ROAD_DISTANCE`; ``wrong_way``: heading against every lane
near the car; ``deactivated``: the car left trajectory mode (high mode); ``violations``: the
newest segments sent to the car beyond the specification's 3/m or 5 m/s^2; ``mean accel``:
the speed change over the step / 0.2 s; ``servo change``: that of the applied servo.
Collided, off-road, wrong-way and deactivated cars are terminated (by the env, whatever the
reward).

The tasks' rewards (:mod:`cpm_traffic.rl.tasks`) add terms to it: ``"reach_goal"``
(:class:`ReachGoalReward`) ``+ 10 reached - 0.05`` per step before the goal, and
``"throughput"`` (:class:`ThroughputReward`) ``+ 2`` per intersection the car leaves.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

REWARD = dict(progress=10.0, collision=10.0, off_road=10.0, wrong_way=10.0, violation=5.0, accel=0.05, servo=0.5)
GOAL_REWARD = dict(REWARD, goal=10.0, time=0.05)
THROUGHPUT_REWARD = dict(REWARD, passage=2.0)


@dataclass
class StepOutcome:
    """What one env step did to each car (arrays, one row per car)."""

    progress: np.ndarray  #: m, signed, along the lane centre
    odometer: np.ndarray  #: m driven (unsigned)
    collided: np.ndarray  #: bool
    off_road: np.ndarray  #: bool
    wrong_way: np.ndarray  #: bool
    deactivated: np.ndarray  #: bool
    violations: np.ndarray  #: int, segments beyond the limits
    accel: np.ndarray  #: m/s^2, mean over the step
    servo_change: np.ndarray  #: applied servo change over the step
    mode: np.ndarray  #: the command stack's mode at the end of the step
    lane: np.ndarray | None = None  #: index of the car's lane in the road frame's ``lanes`` (-1: off the road)
    lateral: np.ndarray | None = None  #: m, signed offset from that lane's centre (left positive)
    reached: np.ndarray | None = field(default=None)  #: bool, the car reached its task's goal this step
    passages: np.ndarray | None = field(default=None)  #: int, intersections the car left this step

    def __post_init__(self):
        n = len(self.progress)
        if self.lane is None:
            self.lane = np.full(n, -1)
        if self.lateral is None:
            self.lateral = np.zeros(n)
        if self.reached is None:
            self.reached = np.zeros(n, dtype=bool)
        if self.passages is None:
            self.passages = np.zeros(n, dtype=np.int64)


class Reward:
    """Base of the env's rewards; write :meth:`terms` (or override :meth:`reward` entirely)."""

    def terms(self, state, outcome: StepOutcome) -> dict[str, np.ndarray]:
        """Each term's contribution to the reward (already weighted and signed), per car."""
        raise NotImplementedError

    def reward(self, state, outcome: StepOutcome) -> tuple[np.ndarray, dict[str, np.ndarray]]:
        """Per car: the reward (the sum of :meth:`terms`) and the terms."""
        terms = self.terms(state, outcome)
        total = np.zeros(len(outcome.progress))
        for value in terms.values():
            total = total + np.asarray(value, dtype=float)
        return total, terms


class LaneProgressReward(Reward):
    """Signed lane progress minus penalties (see the module docstring); ``weights`` override :data:`REWARD`."""

    DEFAULTS = REWARD

    def __init__(self, **weights):
        unknown = sorted(set(weights) - set(self.DEFAULTS))
        if unknown:
            raise ValueError(f"reward weights {unknown}: unknown, use {sorted(self.DEFAULTS)}")
        self.weights = {**self.DEFAULTS, **{k: float(v) for k, v in weights.items()}}

    def terms(self, state, o: StepOutcome) -> dict[str, np.ndarray]:
        w = self.weights
        return {
            "progress": w["progress"] * o.progress,
            "collision": -w["collision"] * o.collided,
            "off_road": -w["off_road"] * o.off_road,
            "wrong_way": -w["wrong_way"] * o.wrong_way,
            "violation": -w["violation"] * (o.deactivated.astype(float) + o.violations),
            "comfort": -(w["accel"] * np.abs(o.accel) + w["servo"] * np.abs(o.servo_change)),
        }


class ReachGoalReward(LaneProgressReward):
    """Lane progress and penalties, plus ``goal`` when the car reaches its goal and minus ``time`` per step."""

    DEFAULTS = GOAL_REWARD

    def terms(self, state, o: StepOutcome) -> dict[str, np.ndarray]:
        terms = super().terms(state, o)
        terms["goal"] = self.weights["goal"] * o.reached
        terms["time"] = np.full(len(o.progress), -self.weights["time"])
        return terms


class ThroughputReward(LaneProgressReward):
    """Lane progress and penalties, plus ``passage`` per intersection the car leaves."""

    DEFAULTS = THROUGHPUT_REWARD

    def terms(self, state, o: StepOutcome) -> dict[str, np.ndarray]:
        terms = super().terms(state, o)
        terms["passage"] = self.weights["passage"] * o.passages
        return terms


#: name -> class of the built-in rewards
REWARDS = {"lane_progress": LaneProgressReward, "reach_goal": ReachGoalReward, "throughput": ThroughputReward}


def make_reward(spec) -> Reward:
    """The reward ``spec`` names: a name of :data:`REWARDS`, a Reward subclass or instance, or default weights."""
    if isinstance(spec, Reward):
        return spec
    if isinstance(spec, type) and issubclass(spec, Reward):
        return spec()
    if spec is None:
        return LaneProgressReward()
    if isinstance(spec, dict):
        return LaneProgressReward(**spec)
    if isinstance(spec, str) and spec in REWARDS:
        return REWARDS[spec]()
    raise ValueError(f"reward = {spec!r}: use one of {sorted(REWARDS)}, a Reward subclass or instance, "
                     "or a dict of weights")
