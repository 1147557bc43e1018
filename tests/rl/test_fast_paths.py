"""Low mode skips the plan shaping it never sends; a reset reloads SUMO (libsumo load) and keeps the
lane geometry, the road frame and the intersection manager's conflict map."""

from __future__ import annotations

import numpy as np

from cpm_traffic.rl.simulation import EnvRunner
from cpm_traffic.sim.scenario import Scenario
from cpm_traffic.traffic.world import SumoWorld
from cpm_traffic.trajectory.shaping import PlanBuffer


def test_low_mode_does_not_shape_plans(monkeypatch):
    calls = []
    guard = PlanBuffer._guard
    monkeypatch.setattr(PlanBuffer, "_guard", lambda self, *a: calls.append(1) or guard(self, *a))
    for mode, shaped in (("low", False), ("high", True)):
        calls.clear()
        r = EnvRunner(Scenario(vehicles=3, seed=1, record_states=False, intersection_manager=False), mode)
        r.start()
        try:
            for _ in range(5):
                r.env_step(np.tile([0.5, 0.0], (3, 1)))
        finally:
            r.close()
        assert r.plan.shape_slow == shaped and bool(calls) == shaped, mode


def test_reset_reloads_sumo_and_reuses_the_geometry():
    sc = Scenario(vehicles=3, seed=2, record_states=False)
    first = EnvRunner(sc, "high")
    first.start()
    first.close(keep_sumo=True)
    assert SumoWorld._loaded and not SumoWorld._running
    second = EnvRunner(sc, "high")
    second.start()  # libsumo load, not start
    try:
        assert second.agent.geometry is first.agent.geometry and second.road is first.road
        assert second.loop.intersections.map is first.loop.intersections.map  # the conflict map too
        assert np.array_equal(first.state(), second.state())  # same seed, same start
    finally:
        second.close()
    assert not SumoWorld._loaded and not SumoWorld._running
