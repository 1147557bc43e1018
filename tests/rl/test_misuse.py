"""Misuse of the env gives one clear exception naming the problem (and seeds mean what they say)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from cpm_traffic.rl.env import SEED_LIMIT, WorkerDied, parallel_env, seed_stream


def test_step_before_reset_and_after_close():
    e = parallel_env(vehicles=1)
    with pytest.raises(RuntimeError, match=r"step\(\) before reset\(\)"):
        e.step({})
    e.reset(seed=0)
    e.close()
    with pytest.raises(RuntimeError, match=r"step\(\) after close\(\)"):
        e.step({"cpm_0": np.array([1.0, 0.0])})
    with pytest.raises(RuntimeError, match=r"reset\(\) after close\(\)"):
        e.reset()


def test_unknown_agent_in_actions():
    e = parallel_env(vehicles=2)
    try:
        e.reset(seed=0)
        with pytest.raises(ValueError, match=r"unknown agent\(s\) \['car_7'\].*cpm_0 \.\. cpm_1"):
            e.step({"cpm_0": np.array([1.0, 0.0]), "car_7": np.array([1.0, 0.0])})
    finally:
        e.close()


@pytest.mark.parametrize("config, match", [
    (dict(vehicles=0), "vehicles"),
    (dict(neighbours=-1), "neighbours = -1"),
    (dict(neighbours=1.5), "neighbours = 1.5"),
    (dict(max_cycles=0), "max_cycles = 0"),
    (dict(seed=-3), "seed = -3"),
    (dict(seed="seven"), "seed = 'seven'"),
    (dict(action_mode="low", vehicles=257, network="grid:16x16"), "vehicle ids end at 255"),
])
def test_bad_construction(config, match):
    with pytest.raises(ValueError, match=match):
        parallel_env(**config)


def test_low_mode_takes_every_id_a_message_carries():
    """Low mode sends Direct messages (uint8 ids): 256 cars (ids 0..255) are its largest fleet."""
    env = parallel_env(action_mode="low", vehicles=256, network="grid:16x16")
    assert len(env.possible_agents) == 256
    env.close()


@settings(max_examples=30, deadline=None)
@given(st.one_of(st.integers(max_value=-1), st.integers(min_value=SEED_LIMIT), st.floats(), st.booleans()))
def test_bad_reset_seed_is_refused_before_the_worker(seed):
    e = parallel_env(vehicles=1)
    with pytest.raises(ValueError, match="seed"):
        e.reset(seed=seed)
    assert e._proc is None  # refused in the caller, no worker started


def test_largest_seed_is_not_seed_zero():
    e = parallel_env(vehicles=3, background=2)
    try:
        e.reset(seed=0)
        zero = e.state()
        e.reset(seed=SEED_LIMIT - 1)
        assert not np.array_equal(e.state(), zero)
        assert e.episode_seed == SEED_LIMIT - 1
    finally:
        e.close()


def test_seed_streams_differ_per_runner_and_env_and_repeat():
    seeds = {seed_stream(0, w, v) for w in range(8) for v in range(4)}
    assert len(seeds) == 32 and all(0 <= s < SEED_LIMIT for s in seeds)
    assert seed_stream(5, 1, 0) == seed_stream(5, 1, 0) != seed_stream(6, 1, 0)


def test_dead_worker_says_it_died_and_why():
    e = parallel_env(vehicles=1)
    try:
        e.reset(seed=0)
        os.kill(e._proc.pid, signal.SIGKILL)  # the worker this test started
        e._proc.join(10)
        with pytest.raises(WorkerDied, match=r"worker process died \(killed by SIGKILL"):
            e.step({"cpm_0": np.array([1.0, 0.0])})
        e.reset(seed=0)  # a reset starts a new worker
        e.step({"cpm_0": np.array([1.0, 0.0])})
    finally:
        e.close()


def test_worker_that_cannot_start_says_why(tmp_path):
    """A script fed on stdin: spawn cannot re-import it, so the worker never starts."""
    script = "from cpm_traffic.rl.env import parallel_env\nparallel_env(vehicles=1).reset(seed=0)\n"
    root = str(Path(__file__).resolve().parents[2])  # this checkout's package, not an installed one
    done = subprocess.run([sys.executable, "-"], input=script, capture_output=True, text=True, timeout=120,
                          cwd=tmp_path, env={**os.environ, "PYTHONPATH": root})
    assert done.returncode != 0
    last = done.stderr.strip().splitlines()[-1]
    assert "WorkerDied" in last and "could not start" in last and "__main__" in last, done.stderr[-2000:]
