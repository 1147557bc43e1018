"""The optional parts of the package (pyproject's extras) as a user without them meets them.

Each test runs fresh processes in which the extra's packages do not import
(:mod:`tests.support.blocked`): the simulated path runs and writes the same CSVs as with
Cyclone DDS installed; every entry point that needs a missing extra prints one stderr line
naming the extra and its install command, and exits with status 2.
"""

from __future__ import annotations

import sys
import tomllib

import pytest

from cpm_traffic import extras
from tests.support import blocked

NO_DDS = ("cyclonedds",)


def assert_names_the_extra(res, extra: str) -> None:
    """Exit status 2, nothing on stdout, and one stderr line with the extra and its install command."""
    assert res.returncode == 2, (res.returncode, res.stderr)
    lines = res.stderr.splitlines()
    assert len(lines) == 1, res.stderr
    assert f"(the '{extra}' extra)" in lines[0] and f"pip install 'cpm_traffic[{extra}]'" in lines[0], lines[0]
    assert res.stdout == ""


def test_the_blocked_interpreter_has_no_cyclonedds(tmp_path):
    res = blocked.run(tmp_path, NO_DDS, "-c", "from cpm_traffic.vehicle import idl; print(idl.HAVE_CYCLONEDDS); "
                                              "import cyclonedds")
    assert res.stdout == "False\n"
    assert "ModuleNotFoundError: No module named 'cyclonedds'" in res.stderr
    res = blocked.run(tmp_path, (), "-c", "from cpm_traffic.vehicle import idl; print(idl.HAVE_CYCLONEDDS)")
    assert res.stdout == "True\n", res.stderr


def test_default_scenario_without_cyclonedds_writes_the_same_csvs(tmp_path):
    for name, block in (("with", ()), ("without", NO_DDS)):
        res = blocked.run(tmp_path, block, "-m", "cpm_traffic.cli", "run", "--duration", "3", "-q",
                          "--out", str(tmp_path / name))
        assert res.returncode == 0, res.stderr
    for csv in ("states.csv", "commands.csv", "events.csv"):
        with_dds = (tmp_path / "with" / csv).read_bytes()
        assert csv == "events.csv" or with_dds.count(b"\n") > 100, csv
        assert (tmp_path / "without" / csv).read_bytes() == with_dds, csv


def test_env_runs_without_cyclonedds(tmp_path):
    """The env's worker process (spawned) runs the simulated fleet without Cyclone too."""
    script = tmp_path / "env_steps.py"
    script.write_text(
        "import sys\n"
        "from cpm_traffic.rl.env import parallel_env\n"
        "if __name__ == '__main__':\n"
        "    env = parallel_env(vehicles=2, max_cycles=5)\n"
        "    env.reset(seed=1)\n"
        "    for _ in range(3):\n"
        "        obs, rew, term, trunc, info = env.step({a: env.action_space(a).sample() for a in env.agents})\n"
        "    env.close()\n"
        "    print(len(obs), 'cyclonedds' in sys.modules)\n"
    )
    res = blocked.run(tmp_path, NO_DDS, str(script))
    assert res.returncode == 0, res.stderr
    assert res.stdout == "2 False\n"


DDS_ENTRY_POINTS = {
    "cpm-traffic vehicle": ("-m", "cpm_traffic.cli", "vehicle", "--id", "3", "--loopback", "--duration", "1"),
    "dds.cli vehicle": ("-m", "cpm_traffic.dds.cli", "vehicle", "--id", "3", "--loopback", "--duration", "1"),
    "run --transport dds": ("-m", "cpm_traffic.cli", "run", "--transport", "dds", "--duration", "1", "--out", "{out}"),
    "run scenario transport dds": ("-m", "cpm_traffic.cli", "run", "{scenario}", "--out", "{out}"),
    "bench_dds": ("bench/bench_dds.py", "--cars", "2", "--seconds", "1"),
}


@pytest.mark.parametrize("name", DDS_ENTRY_POINTS)
def test_dds_entry_points_name_the_dds_extra(tmp_path, name):
    scenario = tmp_path / "dds.toml"
    scenario.write_text('transport = "dds"\nduration = 1\n')
    args = [a.format(out=tmp_path / "out", scenario=scenario) for a in DDS_ENTRY_POINTS[name]]
    res = blocked.run(tmp_path, NO_DDS, *args, timeout=120)
    assert_names_the_extra(res, "dds")
    assert not (tmp_path / "out").exists()  # found out before SUMO started or anything was written


@pytest.mark.parametrize("missing", ["torch", "ray"])
def test_training_script_names_the_train_extra(tmp_path, missing):
    res = blocked.run(tmp_path, (missing,), "agents/train_rllib.py", "--iterations", "1", timeout=120)
    assert_names_the_extra(res, "train")


def test_the_checked_extras_are_pyproject_extras():
    project = tomllib.loads((blocked.ROOT / "pyproject.toml").read_text())["project"]
    declared = project["optional-dependencies"]
    assert not any(d.startswith("cyclonedds") for d in project["dependencies"])
    assert any(d.startswith("cyclonedds") for d in declared["dds"])
    assert "dds" in declared["dev"][-1]  # the suite (and .ci/run) install it
    assert set(extras.EXTRAS) <= set(declared)
    assert extras.missing("dds") == [] and extras.missing("dds", ("no_such_module_here",)) == ["no_such_module_here"]
    assert sys.modules.get("cyclonedds") is not None
