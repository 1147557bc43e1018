"""Rewards that cannot be gamed (low action mode, one car on the lab map, real SUMO).

Progress is signed progress along the lane centre, so full reverse, circling at full lock
and driving straight off the map each score below a simple lane-following policy; leaving
the road ends the episode with a penalty.
"""

from __future__ import annotations

import numpy as np
import pytest

from cpm_traffic.rl.env import parallel_env
from cpm_traffic.rl.observation import EGO_DIM, LANE_AHEAD, PLAN_POINTS
from cpm_traffic.rl.reward import REWARD
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS

STEPS = 120  #: 24 s
LANE = EGO_DIM + 3 * PLAN_POINTS  #: first lane-ahead feature in the kinematics observation
AHEAD = LANE + 2 * LANE_AHEAD.index(0.5)


def lane_following(obs):
    """Pure pursuit onto the lane-ahead point 0.5 m ahead, at a gentle throttle."""
    dx, dy = float(obs[AHEAD]), float(obs[AHEAD + 1])
    curvature = 2.0 * dy / max(dx * dx + dy * dy, 1e-6)
    servo = float(np.clip(DEFAULT_PARAMETERS.servo_for_curvature(np.array([curvature]))[0], -1, 1))
    return np.array([0.3, servo])


POLICIES = {
    "lane_following": lane_following,
    "full_reverse": lambda obs: np.array([-1.0, 0.0]),
    "circling": lambda obs: np.array([1.0, 1.0]),
    "straight_off_the_map": lambda obs: np.array([1.0, 0.0]),
}


@pytest.fixture(scope="module")
def episodes():
    """Each policy's return, termination, the terms that ended it and its top |speed|."""
    e = parallel_env(vehicles=1, action_mode="low", max_cycles=STEPS, positioning_noise=False)
    out = {}
    try:
        for name, policy in POLICIES.items():
            obs, _ = e.reset(seed=3)
            total, top, terminated, last = 0.0, 0.0, False, {}
            while e.agents:
                obs, rew, term, trunc, info = e.step({"cpm_0": policy(obs["cpm_0"])})
                total += rew["cpm_0"]
                top = max(top, abs(float(e.state()[4])))
                terminated, last = term["cpm_0"], info["cpm_0"]
            out[name] = dict(ret=total, terminated=terminated, info=last, top_speed=top)
    finally:
        e.close()
    return out


def test_lane_following_earns_progress(episodes):
    lf = episodes["lane_following"]
    assert lf["ret"] > 100, lf  # > 10 m along the lane


@pytest.mark.parametrize("name", ["full_reverse", "circling", "straight_off_the_map"])
def test_gaming_policies_score_below_lane_following(episodes, name):
    assert episodes[name]["ret"] < episodes["lane_following"]["ret"] - 50, {k: v["ret"] for k, v in episodes.items()}


def test_off_road_terminates_with_a_penalty(episodes):
    off = episodes["straight_off_the_map"]
    assert off["terminated"] and off["info"]["off_road"] and not off["info"]["wrong_way"], off
    assert off["info"]["reward_terms"]["off_road"] == -REWARD["off_road"]


def test_reverse_is_no_faster_than_forward(episodes):
    """The model derates forward throttle only; the env limits reverse to the forward top speed
    (the car held on the road's frame-free simulation, not terminated: 4 s of full reverse)."""
    from cpm_traffic.rl.simulation import EnvRunner
    from cpm_traffic.sim.scenario import Scenario

    assert episodes["full_reverse"]["ret"] < 0
    r = EnvRunner(Scenario(vehicles=1, seed=3, record_states=False, intersection_manager=False,
                           positioning_noise=False), "low")
    r.start()
    try:
        speeds = []
        for _ in range(20):
            r.env_step(np.array([[-1.0, 0.0]]))
            speeds.append(float(r.fleet.dynamics.v[0]))
    finally:
        r.close()
    assert min(speeds) < -1.9  # it does reverse at speed ...
    assert min(speeds) > -2.2  # ... but no faster than forward (2.10 m/s), where the model alone gives 4.5
