"""The agent interface: abstract members must be written, an agent without lane geometry is refused
at start with one line (CLI: exit 2, no traceback), and an agent written on the bare interface runs."""

import subprocess
import sys
import textwrap

import numpy as np
import pytest

from cpm_traffic.planning.agent import Agent
from cpm_traffic.planning.lane_following import LaneFollowingAgent
from cpm_traffic.sim import scenario as scn
from cpm_traffic.sim.runner import FleetRunner, load_agent
from cpm_traffic.sim.scenario import ScenarioError

AGENT_MODULE = textwrap.dedent('''
    import numpy as np

    from cpm_traffic.planning.agent import Agent


    class NoGeometry(Agent):
        def setup(self, world, config):
            self.n = len(world.controlled)

        def plan(self, state):
            return np.zeros((self.n, 4))

        def heading(self, state):
            return np.zeros(self.n)


    class NoPlan(Agent):
        def setup(self, world, config):
            pass

        def heading(self, state):
            return None
''')


def test_the_interface_names_its_abstract_members():
    assert Agent.__abstractmethods__ == {"setup", "plan", "heading"}
    assert Agent.geometry is None  # declared; set by setup
    assert not LaneFollowingAgent.__abstractmethods__


def test_an_agent_without_plan_is_refused_by_name(tmp_path, monkeypatch):
    (tmp_path / "my_agents.py").write_text(AGENT_MODULE)
    with pytest.raises(ScenarioError, match=r"'my_agents:NoPlan' cannot be made: .*abstract.*plan"):
        load_agent("my_agents:NoPlan", (tmp_path,))


def test_an_agent_without_geometry_is_refused_at_start_and_sumo_is_closed(tmp_path):
    (tmp_path / "my_agents.py").write_text(AGENT_MODULE)
    sc = scn.Scenario(network="grid:2x2", vehicles=2, duration=1.0)
    r = FleetRunner(sc, None, agent=load_agent("my_agents:NoGeometry", (tmp_path,)), progress=False)
    with pytest.raises(ScenarioError, match="agent NoGeometry set no lane geometry in setup") as err:
        r.start()
    assert "\n" not in str(err.value)
    ok = FleetRunner(sc, None, progress=False)  # the process's one SUMO was closed: a new run starts
    ok.start()
    ok.step(5)
    ok.finish()


def test_the_cli_refuses_an_agent_without_geometry_in_one_line(tmp_path):
    (tmp_path / "my_agents.py").write_text(AGENT_MODULE)
    (tmp_path / "run.toml").write_text('network = "grid:2x2"\nvehicles = 2\nduration = 1.0\n'
                                       'agent = "my_agents:NoGeometry"\n')
    p = subprocess.run([sys.executable, "-m", "cpm_traffic.cli", "run", str(tmp_path / "run.toml"), "-q",
                        "--out", str(tmp_path / "out")], capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = [ln for ln in p.stderr.splitlines() if ln.strip()]
    assert lines == ["cpm-traffic: agent NoGeometry set no lane geometry in setup (Agent.geometry must be a "
                     "LaneGeometry: the intersection manager needs it)"], p.stderr


class Borrowed(Agent):
    """An agent on the bare interface: its own points (the default's, moved 0 m), a borrowed geometry."""

    def setup(self, world, config):
        self._inner = LaneFollowingAgent()
        self._inner.setup(world, config)
        self.geometry = self._inner.geometry
        self.calls = 0

    def plan(self, state):
        self.calls += 1
        return self._inner.plan(state) + np.zeros(4)

    def heading(self, state):
        return self._inner.heading(state)


def test_an_agent_on_the_bare_interface_runs():
    agent = Borrowed()
    result = FleetRunner(scn.Scenario(network="grid:3x3", vehicles=3, duration=5.0, seed=1), None, agent=agent,
                         progress=False).run()
    assert result.ok, result.violations
    assert agent.calls > 20 and result.summary["distance_per_car_mean"] > 0.5
