"""The env's tasks (``task=``): goals, intersection passages, lane keeping, their metrics and the
per-episode reward terms in ``infos``. Real SUMO in the env's worker, small fleets on the lab map."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from cpm_traffic.rl.env import parallel_env
from cpm_traffic.rl.road import OFF_ROAD_DISTANCE, RoadFrame
from cpm_traffic.rl.tasks import TASKS, fleet_metrics
from cpm_traffic.sim.scenario import ScenarioError


def play(e, action, seed=1000):
    """One episode at a constant action: per-agent summed rewards and last infos."""
    obs, _ = e.reset(seed=seed)
    returns, last = {a: 0.0 for a in e.agents}, {}
    while e.agents:
        obs, rew, term, trunc, info = e.step({a: np.asarray(action, np.float32) for a in e.agents})
        for a, r in rew.items():
            returns[a] += r
        last.update(info)
        for a in obs:
            assert e.observation_space(a).contains(obs[a]), a
    return returns, last


@pytest.mark.parametrize("task", sorted(TASKS))
def test_episode_infos_sum_the_rewards_and_metrics_are_reported(task):
    action = [0.3, 0.0] if TASKS[task].action_mode == "low" else [1.2, 0.0]
    e = parallel_env(task=task, vehicles=3, max_cycles=25)
    try:
        returns, last = play(e, action)
        metrics = e.episode_metrics()
    finally:
        e.close()
    assert e.action_mode == TASKS[task].action_mode
    for a, ret in returns.items():
        ep = last[a]["episode"]
        assert ep["return"] == pytest.approx(ret, abs=1e-6)
        assert sum(ep["reward_terms"].values()) == pytest.approx(ret, abs=1e-6)
    head = TASKS[task].headline
    assert head in metrics and math.isfinite(metrics[head])
    assert metrics["return"] == pytest.approx(np.mean(list(returns.values())), abs=1e-6)


def test_reach_goal_terminates_at_the_goal_with_its_bonus():
    e = parallel_env(task="reach_goal", vehicles=3, max_cycles=150, goal_distance=1.0)
    try:
        _, last = play(e, [1.2, 0.0])
        near = e.episode_metrics()
        far = parallel_env(task="reach_goal", vehicles=3, max_cycles=30, goal_distance=50.0)
        try:
            play(far, [1.2, 0.0])
            far_metrics = far.episode_metrics()
        finally:
            far.close()
    finally:
        e.close()
    reached = [a for a, i in last.items() if i["episode"]["reached"]]
    assert reached, "no car drove 1 m along its route in 30 s"
    for a in reached:
        ep = last[a]["episode"]
        assert ep["reward_terms"]["goal"] == 10.0 and ep["progress_m"] >= 1.0
        assert ep["time_to_goal_s"] == pytest.approx(ep["steps"] * 0.2)
    assert near["success_rate"] == len(reached) / 3
    assert far_metrics["success_rate"] == 0.0 and math.isnan(far_metrics["time_to_goal_s"])


def test_intersection_passages_are_counted_per_minute():
    e = parallel_env(task="intersection_throughput", vehicles=4, max_cycles=100)
    try:
        _, last = play(e, [1.2, 0.0])
        m = e.episode_metrics()
    finally:
        e.close()
    passages = sum(i["episode"]["passages"] for i in last.values())
    assert passages >= 1, "no car crossed an intersection of the lab map in 20 s"
    assert m["passages"] == passages
    assert m["throughput_per_min"] == pytest.approx(passages / (m["episode_steps"] * 0.2 / 60))
    assert m["success"] == (1.0 if m["collisions"] == 0 else 0.0)
    for i in last.values():
        assert i["episode"]["reward_terms"]["passage"] == 2.0 * i["episode"]["passages"]


def test_lane_keeping_sees_its_lateral_offset_and_ends_off_road():
    e = parallel_env(task="lane_keeping", vehicles=1, max_cycles=150, positioning_noise=False)
    try:
        obs, _ = e.reset(seed=1000)
        lateral0 = float(obs["cpm_0"][-4])
        assert abs(lateral0) < 0.05 and obs["cpm_0"][-1] == 1.0  # starts on its lane, on the road
        steps, info = 0, {}
        while e.agents:  # full lock: off the lane
            obs, _, term, _, info = e.step({"cpm_0": np.array([1.0, 1.0], np.float32)})
            steps += 1
            if "cpm_0" in obs and e.agents:
                assert float(obs["cpm_0"][-4]) == pytest.approx(info["cpm_0"]["lateral"], abs=0.03)
        m = e.episode_metrics()
    finally:
        e.close()
    assert term["cpm_0"] and steps < 150
    assert info["cpm_0"]["off_road"] or info["cpm_0"]["wrong_way"] or info["cpm_0"]["collided"]
    assert m["off_road_rate"] + m["wrong_way_rate"] > 0


def test_task_misuse_is_one_clear_error():
    with pytest.raises(ValueError, match="task = 'fly'"):
        parallel_env(task="fly")
    with pytest.raises(ScenarioError, match="played in 'low' mode"):
        parallel_env(task="lane_keeping", action_mode="high")
    with pytest.raises(ValueError, match="goal_distance"):
        parallel_env(task="reach_goal", goal_distance=-1)
    assert parallel_env(task="reach-goal").task.name == "reach_goal"


@given(st.floats(-0.9, 0.9), st.floats(0.1, 1.9), st.floats(-0.5, 0.5))
def test_lateral_offset_is_signed_distance_from_the_centre(frac, along, heading):
    """A straight lane along +x: a point ``frac`` of the off-road distance to its left has
    lateral offset ``+frac * distance`` (right: negative), whatever the car's heading."""
    road = RoadFrame({"e_0": np.array([[0.0, 0.0], [2.0, 0.0]])})
    y = frac * OFF_ROAD_DISTANCE
    tangent, off_road, wrong_way, lane, lateral = road.place(np.array([along]), np.array([y]), np.array([heading]))
    assert not off_road[0] and not wrong_way[0] and road.lanes[lane[0]] == "e_0"
    assert lateral[0] == pytest.approx(y, abs=1e-9)
    _, off, _, lane_off, lat_off = road.place(np.array([along]), np.array([1.2 * OFF_ROAD_DISTANCE]), np.zeros(1))
    assert off[0] and lane_off[0] == -1 and lat_off[0] == 0.0


def test_fleet_metrics_throughput_and_success():
    car = dict(steps=300, return_=0.0, progress_m=1.0, collided=False, reached=False, passages=3,
               reward_terms={"passage": 6.0}, time_to_goal_s=None, mean_abs_lateral_m=0.0)
    car["return"] = car.pop("return_")
    m = fleet_metrics("intersection_throughput", [car, dict(car, passages=1)], 300)  # 60 s
    assert m["throughput_per_min"] == 4.0 and m["success"] == 1.0 and m["reward_terms/passage"] == 6.0
    m = fleet_metrics("intersection_throughput", [car, dict(car, collided=True)], 300)
    assert m["success"] == 0.0 and m["collisions"] == 1
