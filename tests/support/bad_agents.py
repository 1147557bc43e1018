"""Agents that misbehave on purpose, for the reliability tests: one raises, one returns NaN, one returns
the wrong number of points, each after a few planning periods of a normal start."""

import numpy as np

from cpm_traffic.planning.lane_following import LaneFollowingAgent

AFTER = 15  #: planning calls before the fault (start-up plans the lead's 9 points, then one per 0.2 s)


class _Counting(LaneFollowingAgent):
    def plan(self, state):
        self.calls = getattr(self, "calls", 0) + 1
        return super().plan(state)


class RaisingAgent(_Counting):
    """Raises once it has planned ``AFTER`` times (about 1.2 simulated seconds)."""

    def plan(self, state):
        pts = super().plan(state)
        if self.calls > AFTER:
            raise RuntimeError("planner exploded on purpose")
        return pts


class NanAgent(_Counting):
    """Car 1's point is NaN from the ``AFTER``-th call on."""

    def plan(self, state):
        pts = super().plan(state)
        if self.calls > AFTER:
            pts = pts.copy()
            pts[1] = np.nan
        return pts


class ShortAgent(_Counting):
    """One point too few from the ``AFTER``-th call on."""

    def plan(self, state):
        pts = super().plan(state)
        return pts[:-1] if self.calls > AFTER else pts


class CtrlCInExecAgent(LaneFollowingAgent):
    """Ctrl-C during start-up that lands in code run by ``exec`` of a string (as it does during
    imports that build functions that way: dataclasses, namedtuple, numba)."""

    def setup(self, world, planner):
        exec("import os, signal\nos.kill(os.getpid(), signal.SIGINT)\nfor _ in range(10 ** 7):\n    pass\n")
        super().setup(world, planner)
