"""Short RLlib PPO runs over the env (``pytest -m training``; skipped without ray and torch).

One tiny run of the ``reach_goal`` task (4 cars, 10 s episodes) checkpoints every iteration;
a fresh process evaluates its first and its last checkpoint on held-out seeds
(``agents/evaluate.py``), and another resumes it (``Algorithm.from_checkpoint`` with nothing
registered). Two two-iteration runs with one experiment seed give the same metrics.
"""

from __future__ import annotations

import csv
import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.training
pytest.importorskip("ray.rllib")
pytest.importorskip("torch")

ROOT = Path(__file__).resolve().parents[2]
ENV = dict(task="reach_goal", vehicles=4, max_cycles=50, seed=1)
ITERATIONS = 6
SMALL = dict(env_runners=1, batch=400, minibatch=200, epochs=8, cpus_per_runner=0.5, lr=2e-3)


def agents_module():
    sys.path.insert(0, str(ROOT / "agents"))
    import train_rllib

    return train_rllib


def run(*args, timeout=900):
    return subprocess.run([sys.executable, *map(str, args)], capture_output=True, text=True, timeout=timeout,
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    import ray

    train_rllib = agents_module()
    out = tmp_path_factory.mktemp("ppo")
    try:
        result = train_rllib.train(dict(ENV), iterations=ITERATIONS, out=str(out), checkpoint_every=1, **SMALL)
    finally:
        ray.shutdown()
    return out, result


def evaluate(checkpoint, json_path):
    done = run(ROOT / "agents" / "evaluate.py", checkpoint, "--seeds", "1000-1002", "--json", json_path)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(Path(json_path).read_text())["policies"][Path(checkpoint).name]


def test_ppo_improves_over_its_first_iteration(trained, tmp_path):
    out, result = trained
    assert math.isfinite(agents_module().episode_return(result))
    first = evaluate(out / "checkpoint_000001", tmp_path / "first.json")
    last = evaluate(out / f"checkpoint_{ITERATIONS:06d}", tmp_path / "last.json")
    assert last["return"] > first["return"], (first, last)
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert [int(r["iteration"]) for r in rows] == list(range(1, ITERATIONS + 1))
    assert all(r["task/success_rate"] != "" for r in rows[1:])
    assert list((out / "tensorboard").iterdir())


def test_resume_in_a_fresh_process_continues_the_run(trained):
    out, _ = trained
    done = run(ROOT / "agents" / "train_rllib.py", "--resume", out / f"checkpoint_{ITERATIONS:06d}",
               "--iterations", "1", "--out", out)
    assert done.returncode == 0, done.stderr[-3000:]
    assert "resumed from" in done.stdout and (out / f"checkpoint_{ITERATIONS + 1:06d}").is_dir()
    rows = list(csv.DictReader((out / "metrics.csv").open()))
    assert int(rows[-1]["iteration"]) == ITERATIONS + 1


def test_same_experiment_seed_same_run(tmp_path):
    """Two runs of one experiment seed sample the same actions and learn the same update:
    their first two iterations' metrics are equal (the learner learns in this process, the
    env runner samples in a Ray actor; each has its own string-hash seed)."""
    import ray

    train_rllib = agents_module()
    rows = []
    for k in range(2):
        out = tmp_path / f"run{k}"
        try:
            train_rllib.train(dict(ENV, seed=5), iterations=2, out=str(out), **dict(SMALL, epochs=1))
        finally:
            ray.shutdown()
        rows.append([{c: v for c, v in r.items() if c != "time_total_s"}
                     for r in csv.DictReader((out / "metrics.csv").open())])
    assert len(rows[0]) == 2
    for key in ("env_steps_lifetime", "agent_steps_lifetime", "episode_return_mean", "task/return", "policy_loss"):
        assert rows[0][0][key] != "" and rows[0][1][key] != "", key
    assert rows[0] == rows[1]
