"""The example scenarios in agents/ run and keep the invariants; agents load by name."""

from pathlib import Path

import pytest

from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import load_agent, run
from cpm_traffic.sim.scenario import ScenarioError

AGENTS = Path(__file__).resolve().parents[2] / "agents"


@pytest.mark.parametrize("name", ["platoon.toml", "mixed_intersection.toml"])
def test_example_scenarios_keep_the_invariants(name, tmp_path):
    sc = scn.load(AGENTS / name).override(duration=15.0)
    result = run(sc, tmp_path, progress=False)
    assert result.ok, result.violations
    assert result.summary["live"]["tracking_error_max"] < 0.05


def test_platoon_agent_sets_short_time_gaps():
    import libsumo

    from cpm_traffic.sim.runner import FleetRunner

    r = FleetRunner(scn.load(AGENTS / "platoon.toml").override(duration=1.0), None, progress=False)
    r.start()
    try:
        assert type(r.agent).__name__ == "PlatoonAgent"
        assert all(libsumo.vehicle.getTau(v) == pytest.approx(0.4) for v in r.sumo_ids)
    finally:
        r.finish()


def test_unknown_agent_is_named():
    with pytest.raises(ScenarioError, match="agents.nothing:Nope"):
        load_agent("agents.nothing:Nope", (AGENTS.parent,))
    with pytest.raises(ScenarioError, match="module:Class"):
        load_agent("platoon")


def test_the_default_agent_asks_each_lanes_edge_once_and_its_contexts_are_the_lanes_around_it():
    """Paths are extended every few lanes: a lane's edge is SUMO's answer from the first time
    on, and the context keys are five lanes of the path, None beyond its ends."""
    from cpm_traffic.planning import lane_following as lf
    from cpm_traffic.sim.runner import FleetRunner

    r = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=12, duration=20.0, seed=2), None, progress=False)
    asked = []
    r.start()
    try:
        real = r.world.lane_edge
        r.world.lane_edge = lambda lane: asked.append(lane) or real(lane)
        r.step(50 * 19)
    finally:
        r.finish()
    assert asked and len(asked) == len(set(asked))
    path = ["a", "b", "c", "d", "e", "f"]
    assert lf._context(path, 1) == ("b", "c", "d", "e", "f")
    assert lf._context(path, -2) == (None, None, "a", "b", "c")
    assert lf._context(path, 3) == ("d", "e", "f", None, None)
