"""Agents that break a run on purpose, for the sweep tests: one raises, one hangs."""

import time

from cpm_traffic.planning.lane_following import LaneFollowingAgent


class RaisingAgent(LaneFollowingAgent):
    """Plans as the default agent until 1 s of SUMO time, then raises."""

    def plan(self, state):
        if getattr(self, "_calls", 0) >= 5:
            raise RuntimeError("planner exploded on purpose")
        self._calls = getattr(self, "_calls", 0) + 1
        return super().plan(state)


class SleepingAgent(LaneFollowingAgent):
    """Hangs in its first plan() call: the sweep's time limit must stop the run."""

    def plan(self, state):
        time.sleep(3600)
        return super().plan(state)


class BlockingAgent(LaneFollowingAgent):
    """Hangs with SIGALRM blocked, as a run stuck in native code would: only a kill stops it."""

    def plan(self, state):
        import signal

        signal.pthread_sigmask(signal.SIG_BLOCK, {signal.SIGALRM})
        time.sleep(3600)
        return super().plan(state)
