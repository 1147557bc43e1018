"""A run that raises, one that hangs in Python and one that hangs where SIGALRM cannot reach are
each reported with their key and error; the other runs complete; exit status 3."""

import json

import pandas as pd

from tests.sweep.conftest import cli

SWEEP = """\
name = "broken"
[scenario]
duration = 3.0
vehicles = 4
[[runs]]
seed = 0
[[runs]]
seed = 1
agent = "tests.support.sweep_agents:RaisingAgent"
[[runs]]
seed = 2
agent = "tests.support.sweep_agents:SleepingAgent"
[[runs]]
seed = 3
agent = "tests.support.sweep_agents:BlockingAgent"
[[runs]]
seed = 4
"""
RAISING = "seed=1,agent=tests.support.sweep_agents_RaisingAgent"
SLEEPING = "seed=2,agent=tests.support.sweep_agents_SleepingAgent"
BLOCKING = "seed=3,agent=tests.support.sweep_agents_BlockingAgent"
# The time limit: a few times what a good run of this sweep takes (1.5 s with its plots on an idle
# machine, 3 s at load 4); the blocked run is killed KILL_GRACE_S (10 s) after it.
LIMIT_S = 8


def test_failed_runs_are_reported_and_the_rest_complete(tmp_path):
    f = tmp_path / "broken.toml"
    f.write_text(SWEEP)
    p = cli("sweep", f, "--jobs", 2, "--timeout", LIMIT_S, "--out", tmp_path / "runs", "-q")
    assert p.returncode == 3, (p.stdout, p.stderr)
    assert "2 ok" in p.stdout and "3 failed" in p.stdout and "FAIL" in p.stdout
    err = p.stderr
    assert f"run {RAISING}: failed: RuntimeError: planner exploded on purpose" in err
    assert f"run {SLEEPING}: failed: timed out after {LIMIT_S} s" in err
    assert f"run {BLOCKING}: failed: timed out after {LIMIT_S} s (killed)" in err
    assert "cpm-traffic run " in err and "--seed 1" in err
    sdir = tmp_path / "runs" / "broken"
    df = pd.read_csv(sdir / "sweep.csv").set_index("key")
    assert list(df.index) == ["seed=0", RAISING, SLEEPING, BLOCKING, "seed=4"]
    assert list(df["status"]) == ["ok", "failed", "failed", "failed", "ok"]
    assert df.loc[RAISING, "error"].startswith("RuntimeError: planner exploded on purpose")
    assert df.loc[SLEEPING, "error"] == f"timed out after {LIMIT_S} s"  # stopped inside the run (SIGALRM)
    assert df.loc[BLOCKING, "error"] == f"timed out after {LIMIT_S} s (killed)"  # its process killed
    assert (df.loc[["seed=0", "seed=4"], "ticks"] == 150).all()
    rep = json.loads((sdir / "sweep.json").read_text())
    assert rep["verdict"] == "fail" and rep["failed"] == 3
    assert {w["key"] for w in rep["worst"]} == {RAISING, SLEEPING, BLOCKING}
