"""The loop's public hooks are called where LoopHooks says: per SUMO step, per second, per window, per tick."""

from __future__ import annotations

from collections import Counter

from cpm_traffic.sim.hooks import LoopHooks
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.scenario import Scenario


class Counting(LoopHooks):
    def __init__(self):
        self.calls = Counter()

    def before_sumo_step(self, runner):
        self.calls["sumo"] += 1

    def extend_routes(self, runner, sumo_ids):
        self.calls["extend"] += 1
        assert list(sumo_ids) == list(runner.sumo_ids)
        return super().extend_routes(runner, sumo_ids)

    def message_checked(self, runner, t_w, points, live):
        self.calls["message"] += 1
        assert points.shape[1] == live.size == runner.fleet.n and t_w.size == points.shape[0]

    def after_tick(self, runner):
        self.calls["tick"] += 1


def test_hooks_are_called_at_their_points():
    hooks = Counting()
    r = FleetRunner(Scenario(vehicles=3, seed=1, record_states=False), None, progress=False, hooks=hooks)
    r.start()
    try:
        r.step(100)  # 2 s of car ticks
    finally:
        r.finish()
    c = hooks.calls
    assert c["tick"] == 100
    assert c["sumo"] == round(2.0 / r.scenario.step_length) - 1  # one per SUMO step (not at the first tick)
    assert c["message"] == 10  # one window per 200 ms period
    assert c["extend"] == 2  # once per simulated second of SUMO
