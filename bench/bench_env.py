"""Env steps/s and agent-steps/s for 20 agents on the CPM Lab map, next to the plain fleet runner.

Three runs of the same scenario and seed, interleaved in this run (best of ``--rounds``)
(one env step = one 200 ms trajectory period = 10 car ticks):

- ``runner``: ``FleetRunner(Scenario(...), None).start(); step(10)``, the baseline;
- ``env in-process``: the env's :class:`~cpm_traffic.rl.simulation.EnvRunner` called
  directly (actions, rewards, observations, state), no worker: the cost of the RL interface;
- ``env (worker)``: ``cpm_traffic.rl.env.parallel_env`` through its worker
  process: adds the Pipe round trip and pickling (the cost of process isolation,
  also measured directly as the round trip minus the worker's own step time).

High mode with the neutral action (speed factor 1, keep lane) drives the same
traffic as the plain runner, so the rows are comparable. Low mode (``--mode low``) holds
every car and sends no trajectory, so it skips the plan buffer's shaping. The reset times are
the worker's start with the first reset, and a later reset (SUMO reloaded with libsumo
``load``, the lane geometry kept). Runs in well under 2 minutes::

    python bench/bench_env.py [--steps 200] [--vehicles 20] [--net cpm_lab] [--mode high] [--rounds 2]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, installed or not


def bench_runner(sc, steps):
    from cpm_traffic.sim.runner import FleetRunner

    r = FleetRunner(sc, None, progress=False)
    r.start()
    t = time.perf_counter()
    for _ in range(steps):
        r.step(10)
    dt = time.perf_counter() - t
    r.finish()
    return dt


def bench_in_process(sc, steps, mode):
    from cpm_traffic.rl.observation import KinematicsObservation
    from cpm_traffic.rl.reward import LaneProgressReward
    from cpm_traffic.rl.simulation import EnvRunner

    r = EnvRunner(sc, mode)
    r.start()
    observation, reward = KinematicsObservation(4), LaneProgressReward()
    act = np.tile([1.0, 0.0] if mode == "high" else [0.0, 0.0], (sc.vehicles, 1))
    observation.observe(r)
    t = time.perf_counter()
    for _ in range(steps):
        outcome = r.env_step(act)
        reward.reward(r, outcome)
        r.terminate(outcome)
        observation.observe(r)
        r.state()
    dt = time.perf_counter() - t
    r.close()
    return dt


def bench_env(cfg, steps, mode):
    from cpm_traffic.rl.env import parallel_env

    e = parallel_env(**cfg, action_mode=mode, max_cycles=steps + 1)
    t0 = time.perf_counter()
    e.reset(seed=cfg["seed"])
    t_reset = time.perf_counter() - t0
    neutral = np.array([1.0, 0.0] if mode == "high" else [0.0, 0.0], dtype=np.float32)
    agent_steps = 0
    busy0 = e._call("busy")
    t = time.perf_counter()
    for _ in range(steps):
        obs, *_ = e.step({a: neutral for a in e.agents})
        agent_steps += len(obs)
        if not e.agents:
            break
    dt = time.perf_counter() - t
    busy = e._call("busy") - busy0
    t0 = time.perf_counter()
    e.reset(seed=cfg["seed"] + 1)  # the worker keeps SUMO loaded and the lane geometry: a reload
    t_reload = time.perf_counter() - t0
    e.close()
    return dt, agent_steps, (t_reset, t_reload), dt - busy


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=200)
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--net", default="cpm_lab")
    ap.add_argument("--mode", default="high", choices=["high", "low"])
    ap.add_argument("--rounds", type=int, default=2, help="interleaved repetitions; the best of each is shown")
    a = ap.parse_args(argv)
    from cpm_traffic.sim.scenario import Scenario

    cfg = dict(network=a.net, vehicles=a.vehicles, seed=0, record_states=False)
    sc = Scenario(**cfg)
    n, steps = a.vehicles, a.steps
    rows = []
    # Interleaved rounds, best of each: a shared 2-core machine is noisy.
    t_run = t_in = t_env = float("inf")
    best_reset = None
    for _ in range(a.rounds):
        t_run = min(t_run, bench_runner(sc, steps))
        t_in = min(t_in, bench_in_process(sc, steps, a.mode))
        te, agent_steps, t_reset, boundary = bench_env(cfg, steps, a.mode)
        if te < t_env:
            t_env, t_boundary = te, boundary
        best_reset = t_reset if best_reset is None else min(best_reset, t_reset, key=lambda r: r[1])
    rows.append(("runner (plain)", steps / t_run, steps * n / t_run, 1e3 * t_run / steps))
    rows.append((f"env in-process ({a.mode})", steps / t_in, steps * n / t_in, 1e3 * t_in / steps))
    rows.append((f"env (worker, {a.mode})", steps / t_env, agent_steps / t_env, 1e3 * t_env / steps))
    print(f"{n} agents on {a.net}, {steps} env steps (one step = 200 ms = 10 car ticks), best of {a.rounds}\n")
    print(f"{'run':<26} {'env steps/s':>12} {'agent-steps/s':>14} {'ms/step':>9}")
    for name, sps, asps, ms in rows:
        print(f"{name:<26} {sps:12.1f} {asps:14.0f} {ms:9.2f}")
    print(f"\nenv (worker) / runner speed ratio: {t_run / t_env:.2f}")
    print(f"RL interface (actions, rewards, observations, state): {1e3 * (t_in - t_run) / steps:.2f} ms/step")
    print(f"worker process boundary (Pipe + pickling, round trip minus the worker's own step time): "
          f"{1e3 * t_boundary / steps:.2f} ms/step = {100 * t_boundary / t_env:.1f} % of an env step")
    t_reset = best_reset
    print(f"worker start + first reset: {t_reset[0]:.2f} s; a later reset (SUMO reloaded): {t_reset[1]:.2f} s")


if __name__ == "__main__":
    main()
