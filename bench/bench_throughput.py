"""Training throughput: agent-steps/s of the env as training uses it, resets included.

``--procs P`` processes each hold one ``cpm_traffic.rl.env.parallel_env`` (which runs SUMO in
its own worker process, at the product's fidelity: 50 Hz command stack and dynamics, 10 car
ticks per 200 ms env step) and play episodes of ``--max-cycles`` steps back to back for
``--seconds`` of wall time, resets included (each reset reloads SUMO with libsumo ``load``).
Agent-steps are the live agents summed over the env steps (env steps x cars while every car
drives; terminated cars no longer count). Policies, chosen to keep cars driving as a trained
policy would: high mode, the neutral action (speed factor 1, keep lane); low mode, pure
pursuit onto the lane-ahead point 0.5 m ahead at throttle 0.3.

``--api dict`` (default) steps the PettingZoo API (a dict per agent: observations, rewards,
infos, actions); ``--api fleet`` steps :meth:`~cpm_traffic.rl.env.CpmParallelEnv.step_fleet`
(the same step, every car's row in one array, no per-agent dicts). ``--fleet`` is the
many-cars configuration: high mode, 500 cars per env on ``grid:16x16``, 300-step episodes
(60 simulated s), ``--api fleet``; the other options still override it. ::

    python bench/bench_throughput.py                  # --mode both --procs 2 --vehicles 20 --seconds 60
    python bench/bench_throughput.py --fleet          # high, 2 procs x 500 cars, grid:16x16, --api fleet
    python bench/bench_throughput.py --mode low --procs 2 --vehicles 20 --profile low.prof

Prints one line per mode (agent-steps/s of wall time, env steps/s, episodes, mean reset time,
and agent-steps per CPU second: the env processes' and their workers' CPU time, the figure
a shared machine does not halve) and a JSON line. ``--profile FILE`` runs cProfile in the
env's worker process of a single env (one process, ``--seconds`` of stepping) and prints the
top functions by cumulative time.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing as mp
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # this checkout's package, installed or not


def follow(obs: np.ndarray) -> np.ndarray:
    """Pure pursuit onto the lane-ahead point 0.5 m ahead (kinematics observation), throttle 0.3."""
    from cpm_traffic.rl.observation import EGO_DIM, LANE_AHEAD, PLAN_POINTS
    from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS

    k = EGO_DIM + 3 * PLAN_POINTS + 2 * LANE_AHEAD.index(0.5)
    dx, dy = float(obs[k]), float(obs[k + 1])
    curvature = 2.0 * dy / max(dx * dx + dy * dy, 1e-6)
    servo = float(np.clip(DEFAULT_PARAMETERS.servo_for_curvature(np.array([curvature]))[0], -1, 1))
    return np.array([0.3, servo], np.float32)


def follow_fleet(obs: np.ndarray) -> np.ndarray:
    """:func:`follow` for every row of a fleet observation at once."""
    from cpm_traffic.rl.observation import EGO_DIM, LANE_AHEAD, PLAN_POINTS
    from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS

    k = EGO_DIM + 3 * PLAN_POINTS + 2 * LANE_AHEAD.index(0.5)
    dx, dy = obs[:, k].astype(float), obs[:, k + 1].astype(float)
    curvature = 2.0 * dy / np.maximum(dx * dx + dy * dy, 1e-6)
    servo = np.clip(DEFAULT_PARAMETERS.servo_for_curvature(curvature), -1, 1)
    return np.column_stack([np.full(len(servo), 0.3), servo]).astype(np.float32)


def play(args) -> dict:
    """One process: episodes back to back for ``seconds``; counts, reset times and CPU time."""
    mode, vehicles, max_cycles, seconds, seed, net, api, scenario = args
    from cpm_traffic.rl.env import parallel_env

    e = parallel_env(network=net, vehicles=vehicles, action_mode=mode, max_cycles=max_cycles, seed=seed, **scenario)
    neutral = np.array([1.0, 0.0], np.float32)
    fleet = api == "fleet"
    try:
        if fleet:
            obs, _ = e.reset_fleet()  # the worker's start: not counted
            neutral_rows = np.tile(neutral, (vehicles, 1))
        else:
            obs, _ = e.reset()
        agent_steps = env_steps = episodes = 0
        resets = []
        cpu0, worker0 = time.process_time(), e._call("cpu")
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            if not e.agents:
                t = time.perf_counter()
                obs, _ = e.reset_fleet() if fleet else e.reset()
                resets.append(time.perf_counter() - t)
                episodes += 1
            if fleet:
                live = len(e.agents)
                obs, *_ = e.step_fleet(neutral_rows if mode == "high" else follow_fleet(obs))
                agent_steps += live
            else:
                acts = {a: (neutral if mode == "high" else follow(obs[a])) for a in e.agents}
                obs, *_ = e.step(acts)
                agent_steps += len(acts)
            env_steps += 1
        wall = time.perf_counter() - t0
        cpu = time.process_time() - cpu0 + e._call("cpu") - worker0
    finally:
        e.close()
    return dict(agent_steps=agent_steps, env_steps=env_steps, episodes=episodes, resets=resets, wall=wall, cpu=cpu)


def _play_into(queue, args) -> None:
    queue.put(play(args))


def measure(mode, procs, vehicles, max_cycles, seconds, net, api="dict", scenario=None) -> dict:
    scenario = dict(scenario or {})
    ctx = mp.get_context("spawn")
    results = ctx.Queue()
    workers = [ctx.Process(target=_play_into, args=(results, (mode, vehicles, max_cycles, seconds, 1_000_000 + p, net, api, scenario)))
               for p in range(procs)]  # not a Pool: its daemonic workers may not start the env's worker
    for w in workers:
        w.start()
    parts = [results.get() for _ in workers]
    for w in workers:
        w.join()
    wall = max(p["wall"] for p in parts)
    resets = [r for p in parts for r in p["resets"]]
    agent_steps = sum(p["agent_steps"] for p in parts)
    env_steps = sum(p["env_steps"] for p in parts)
    cpu = sum(p["cpu"] for p in parts)
    return dict(mode=mode, api=api, net=net, **scenario, procs=procs, vehicles=vehicles, max_cycles=max_cycles,
                seconds=round(wall, 1), agent_steps_per_s=round(agent_steps / wall, 1),
                agent_steps_per_cpu_s=round(agent_steps / cpu, 1), env_steps_per_s=round(env_steps / wall, 2),
                episodes=sum(p["episodes"] for p in parts), reset_s_mean=round(float(np.mean(resets)), 3)
                if resets else None, agents_per_step=round(agent_steps / max(env_steps, 1), 2))


def profile(mode, vehicles, max_cycles, seconds, net, out) -> None:
    """cProfile of the worker process's step loop (in process: the env's EnvRunner, as its worker runs it)."""
    import cProfile
    import pstats

    from cpm_traffic.rl.env import parallel_env
    from cpm_traffic.rl.simulation import EnvRunner
    from cpm_traffic.rl.tasks import Task

    e = parallel_env(network=net, vehicles=vehicles, action_mode=mode, max_cycles=max_cycles)
    cfg = e._cfg
    from cpm_traffic.sim.scenario import from_dict

    observation, reward, task = cfg["observation"], cfg["reward"], Task(max_cycles)
    runner = EnvRunner(from_dict(cfg["scenario"]), mode)
    runner.start()
    task.reset(runner)
    obs = observation.observe_fleet(runner)
    neutral = np.tile([1.0, 0.0], (vehicles, 1))

    def loop():
        nonlocal obs
        t0 = time.perf_counter()
        while time.perf_counter() - t0 < seconds:
            acts = neutral if mode == "high" else follow_fleet(obs)
            outcome = runner.env_step(acts)
            task.update(runner, outcome)
            reward.reward(runner, outcome)
            obs = observation.observe_fleet(runner)
            runner.state()

    prof = cProfile.Profile()
    prof.runcall(loop)
    runner.close()
    prof.dump_stats(out)
    stats = pstats.Stats(out)
    stats.sort_stats("cumulative").print_stats(25)


FLEET = dict(mode="high", vehicles=500, net="grid:16x16", max_cycles=300, api="fleet")  #: --fleet


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mode", default=None, choices=["high", "low", "both"], help="default: both (--fleet: high)")
    ap.add_argument("--procs", type=int, default=2, help="env processes in parallel (each with its SUMO worker)")
    ap.add_argument("--vehicles", type=int, default=None, help="cars per env (default 20; --fleet: 500)")
    ap.add_argument("--max-cycles", type=int, default=None, help="steps per episode (default 100; --fleet: 300)")
    ap.add_argument("--seconds", type=float, default=60.0, help="wall time per mode")
    ap.add_argument("--net", default=None, help="default cpm_lab (--fleet: grid:16x16)")
    ap.add_argument("--api", default=None, choices=["dict", "fleet"], help="PettingZoo dicts or step_fleet's "
                                                                           "arrays (default dict; --fleet: fleet)")
    ap.add_argument("--step-length", type=float, default=None, help="SUMO's step (s; scenario default 0.1): "
                                                                     "0.2 steps SUMO once per env step, the cars' "
                                                                     "50 Hz ticks unchanged")
    ap.add_argument("--fleet", action="store_true", help="the many-cars configuration (module docstring)")
    ap.add_argument("--profile", default=None, metavar="FILE", help="cProfile one env's step loop instead")
    a = ap.parse_args(argv)
    base = FLEET if a.fleet else dict(mode="both", vehicles=20, net="cpm_lab", max_cycles=100, api="dict")
    for key, value in base.items():
        if getattr(a, key) is None:
            setattr(a, key, value)
    if a.procs < 1 or a.vehicles < 1 or a.max_cycles < 1 or a.seconds <= 0:
        ap.error("--procs, --vehicles, --max-cycles must be at least 1 and --seconds > 0")
    if a.profile:
        profile("low" if a.mode == "both" else a.mode, a.vehicles, a.max_cycles, a.seconds, a.net, a.profile)
        return 0
    rows = []
    for mode in (["high", "low"] if a.mode == "both" else [a.mode]):
        scenario = {} if a.step_length is None else {"step_length": a.step_length}
        r = measure(mode, a.procs, a.vehicles, a.max_cycles, a.seconds, a.net, a.api, scenario)
        rows.append(r)
        print(f"{mode:>4} ({a.api}, {a.net}{'' if a.step_length is None else f', step {a.step_length} s'}): {r['agent_steps_per_s']:8.0f} agent-steps/s, "
              f"{r['agent_steps_per_cpu_s']:8.0f} per CPU s, {r['env_steps_per_s']:6.1f} env steps/s "
              f"({r['procs']} procs x {r['vehicles']} cars, {r['agents_per_step']} live agents per step), "
              f"{r['episodes']} resets, mean reset {r['reset_s_mean']} s", flush=True)
    print(json.dumps(rows))
    return 0


if __name__ == "__main__":
    sys.exit(main())
