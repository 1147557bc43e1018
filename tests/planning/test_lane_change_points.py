"""The lane-following agent across a lane change, in closed form: two parallel straight lanes of
one edge whose starts are skewed (the left lane starts 5 cm further back, as where a junction cuts
an edge at an angle). SUMO keeps a car's lane position when it changes lanes, so the same position
lies 5 cm further back on the left lane; the points must not jump back with it."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from cpm_traffic.planning.agent import PlannerConfig
from cpm_traffic.planning.lane_following import LANE_CHANGE_CARRY, LaneFollowingAgent
from cpm_traffic.traffic.provider import VehicleArrays

SKEW = 0.05  #: m the left lane starts behind the right one
WIDTH = 0.18  #: m between the lanes' centre lines
LENGTH = 10.0  #: m, both lanes (SUMO gives an edge's lanes one length)
SPEED = 0.4  #: m/s
DT = 0.2  #: s between points
STEPS = 40  #: points; the change comes at the 14th


@dataclass
class _Type:
    length: float = 0.22
    width: float = 0.107


class TwoLaneEdge:
    """What the agent reads of a world with one two-lane edge ``e`` and one car ``c0`` on it."""

    controlled = ["c0"]
    controlled_type = _Type()
    present = {"c0"}

    def __init__(self):
        self.shapes = {"e_0": np.array([[0.0, 0.0], [LENGTH, 0.0]]),
                       "e_1": np.array([[-SKEW, WIDTH], [LENGTH - SKEW, WIDTH]])}
        self.controlled_state = None

    def lane_shapes(self):
        return self.shapes

    def lane_length(self, lane):
        return LENGTH

    def lane_links(self, lane):
        return []

    def edge_ids(self):
        return ["e"]

    def lane_count(self, edge):
        return 2

    def lane_edge(self, lane):
        return lane.rsplit("_", 1)[0]

    def route_at(self, vid):
        return ("e",), 0

    def lane_max_speed(self, lane):
        return 1.0

    def set_lane_max_speed(self, lane, speed, routes_follow=True):
        pass

    def set_type_width(self, type_id, width):
        pass

    def set_max_lateral_speed(self, vid, speed):
        pass


def _state(lane, pos, lateral, lateral_speed=0.0):
    one = lambda v: np.array([float(v)])  # noqa: E731
    return VehicleArrays(one(np.nan), one(np.nan), one(90.0), one(SPEED), one(pos), one(lateral), one(lateral_speed),
                         [lane], ["e"], np.array([True]))


def _drive():
    """Points of a car driving at SPEED, changing from the right lane to the left at 4 m: SUMO's
    offset moves 0.06 m towards the left lane, then re-refers to it."""
    agent = LaneFollowingAgent()
    world = TwoLaneEdge()
    agent.setup(world, PlannerConfig())
    assert agent.lane_changes
    points = []
    for k in range(STEPS):
        pos = 3.0 + SPEED * DT * k
        lane, lat = ("e_0", min(0.01 * k, 0.08)) if pos < 4.0 else ("e_1", 0.08 - WIDTH)
        points.append(agent.plan(_state(lane, pos, lat))[0])
    return np.array(points)


def test_points_do_not_jump_back_along_the_road_when_the_car_changes_lanes():
    pts = _drive()
    step = np.diff(pts[:, 0])  # metres along the road per point (the lanes run along +x)
    assert step.min() > 0.9 * SPEED * DT  # not 0.08 - 0.05 m: no jump back by the skew
    assert step.max() < 1.1 * SPEED * DT  # the offset fades into the speed by at most 10 %
    # the points' speed matches their spacing while the offset fades (consistent Hermite knots)
    speed = np.hypot(pts[:, 2], pts[:, 3])
    assert np.abs(0.5 * (speed[1:] + speed[:-1]) * DT - np.hypot(*np.diff(pts[:, :2], axis=0).T)).max() < 2e-3
    # after 8 x LANE_CHANGE_CARRY of driving the points are back on SUMO's position on the left lane
    # (its front bumper, less half a car: the points are the car's centre)
    front = 3.0 + SPEED * DT * (STEPS - 1)
    assert pts[-1, 0] == pytest.approx(front - TwoLaneEdge.controlled_type.length / 2 - SKEW, abs=1e-3)
    assert front - 4.0 > 8 * LANE_CHANGE_CARRY
