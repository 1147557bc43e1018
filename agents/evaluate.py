"""Evaluate a trained policy, or a constant one, on held-out seeds and report the task's metrics.

::

    python agents/evaluate.py runs/lk/checkpoint_000020 --task lane_keeping --seeds 1000-1019
    python agents/evaluate.py --constant 0.3,0 --task lane_keeping --seeds 1000-1019
    python agents/evaluate.py runs/lk/checkpoint_000020 --constant 0.3,0 --constant 0.5,0.2   # side by side
    python agents/evaluate.py runs/lk/checkpoint_000020 --seeds 1000-1001 --record runs/lk/replay

A checkpoint (of ``agents/train_rllib.py``) is read in this process: the shared policy's RL
module (``learner_group/learner/rl_module/shared``) and the env config saved beside it
(``env_config.json``; ``--task``, ``--vehicles``, ``--network``, ``--background`` and
``--max-cycles`` override it). Actions are the policy's deterministic ones (the mean of its
Gaussian, mapped from [-1, 1] onto the action space as RLlib does). ``--constant A,B`` plays
the same action for every car at every step: the baseline a learned policy must beat.

Each seed is one episode (``reset(seed=s)``). Seeds must be held out
(:data:`cpm_traffic.rl.env.HELD_OUT_SEEDS`, 0-9999): training never draws them, so these are
test episodes. ``--record RUN_DIR`` writes each episode as a run folder
``RUN_DIR/<policy>/seed_<s>/`` the viewer opens. Prints one line per policy and seed, then a
JSON object: per policy, the mean of every metric over the seeds (``--json FILE`` writes it too).
"""

from __future__ import annotations

import argparse
import json
import math
import re
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, installed or not

MODULE_PATH = ("learner_group", "learner", "rl_module", "shared")
DEFAULTS = dict(network="cpm_lab", vehicles=20, background=0, max_cycles=300)


def parse_seeds(text: str) -> list[int]:
    """``"1000-1019"``, ``"1000,1005"`` or a mix; every seed held out."""
    from cpm_traffic.rl.env import HELD_OUT_SEEDS

    seeds = []
    for part in text.split(","):
        part = part.strip()
        m = re.fullmatch(r"(\d+)(?:-(\d+))?", part)
        if not m:
            raise ValueError(f"--seeds {text!r}: use FIRST-LAST or a comma-separated list of whole numbers")
        lo, hi = int(m.group(1)), int(m.group(2) or m.group(1))
        if hi < lo:
            raise ValueError(f"--seeds {part!r}: the last seed is below the first")
        seeds.extend(range(lo, hi + 1))
    outside = [s for s in seeds if s not in HELD_OUT_SEEDS]
    if outside:
        raise ValueError(f"--seeds: {outside[0]} is not a held-out seed (use {HELD_OUT_SEEDS.start}-"
                         f"{HELD_OUT_SEEDS.stop - 1}; training draws only above them)")
    return seeds


def parse_constant(text: str) -> np.ndarray:
    try:
        values = [float(v) for v in text.split(",")]
    except ValueError:
        values = []
    if len(values) != 2 or not all(math.isfinite(v) for v in values):
        raise ValueError(f"--constant {text!r}: give two numbers A,B (high mode: speed factor, lane; "
                         "low mode: throttle, servo)")
    return np.array(values, dtype=np.float32)


class ModulePolicy:
    """The checkpoint's shared RL module, acting deterministically."""

    def __init__(self, checkpoint: Path):
        import torch
        from ray.rllib.core.rl_module.rl_module import RLModule

        self.torch = torch
        self.module = RLModule.from_checkpoint(str(checkpoint.joinpath(*MODULE_PATH).resolve()))
        self.name = checkpoint.name

    def __call__(self, obs: dict, space) -> dict:
        from ray.rllib.utils.spaces.space_utils import unsquash_action

        agents = list(obs)
        if not agents:
            return {}
        batch = self.torch.as_tensor(np.stack([obs[a] for a in agents]), dtype=self.torch.float32)
        with self.torch.no_grad():
            out = self.module.forward_inference({"obs": batch})
        inputs = out["action_dist_inputs"].numpy()
        mean = inputs[:, : inputs.shape[1] // 2]
        return {a: unsquash_action(mean[i], space).astype(np.float32) for i, a in enumerate(agents)}


class ConstantPolicy:
    def __init__(self, action: np.ndarray):
        self.action = action
        self.name = "constant_" + "_".join(f"{v:g}" for v in action)

    def __call__(self, obs: dict, space) -> dict:
        return {a: self.action for a in obs}


def run_episodes(env_config: dict, policy, seeds: list[int], record: Path | None = None, log=print) -> list[dict]:
    """One env for the policy (its worker and SUMO kept across the seeds), one episode per seed."""
    from cpm_traffic.rl.env import parallel_env

    cfg = dict(env_config)
    if record is not None:
        cfg["record_dir"] = str(record / policy.name)
    e = parallel_env(**cfg)
    rows = []
    try:
        space = e.action_space(e.possible_agents[0])
        for seed in seeds:
            obs, _ = e.reset(seed=seed)
            while e.agents:
                obs, *_ = e.step(policy({a: obs[a] for a in e.agents}, space))
            rows.append(e.episode_metrics())
            log(policy, seed, rows[-1])
    finally:
        e.close()
    return rows


def summarize(rows: list[dict]) -> dict:
    keys = [k for k in rows[0] if isinstance(rows[0][k], (int, float))]
    out = {}
    for k in keys:
        values = [float(r[k]) for r in rows if isinstance(r.get(k), (int, float)) and math.isfinite(float(r[k]))]
        out[k] = float(np.mean(values)) if values else None
    out["episodes"] = len(rows)
    return out


def main(argv=None) -> int:
    from cpm_traffic.rl.tasks import TASKS, make_task

    ap = argparse.ArgumentParser(description="Evaluate a checkpoint or a constant policy on held-out seeds")
    ap.add_argument("checkpoint", nargs="?", default=None, help="a checkpoint folder of agents/train_rllib.py")
    ap.add_argument("--constant", action="append", default=[], metavar="A,B",
                    help="a constant action for every car (repeatable)")
    ap.add_argument("--task", default=None, choices=sorted(TASKS))
    ap.add_argument("--seeds", default="1000-1019", help="held-out seeds, e.g. 1000-1019 (default)")
    ap.add_argument("--network", default=None)
    ap.add_argument("--vehicles", type=int, default=None)
    ap.add_argument("--background", type=int, default=None)
    ap.add_argument("--max-cycles", type=int, default=None)
    ap.add_argument("--record", default=None, metavar="RUN_DIR", help="record each episode as a run folder")
    ap.add_argument("--json", default=None, metavar="FILE", help="write the summary here too")
    a = ap.parse_args(argv)
    try:
        seeds = parse_seeds(a.seeds)
        constants = [parse_constant(c) for c in a.constant]
    except ValueError as exc:
        ap.error(str(exc))
    if a.checkpoint is None and not constants:
        ap.error("give a CHECKPOINT folder, --constant A,B, or both")
    env_config = dict(DEFAULTS)
    policies = []
    if a.checkpoint is not None:
        ck = Path(a.checkpoint)
        if not ck.joinpath(*MODULE_PATH).is_dir():
            ap.error(f"{a.checkpoint}: not a checkpoint of agents/train_rllib.py (no {'/'.join(MODULE_PATH)})")
        from cpm_traffic.extras import require_or_exit

        require_or_exit("train", "evaluating a trained policy", "evaluate")
        saved = ck / "env_config.json"
        if saved.exists():
            env_config.update(json.loads(saved.read_text()))
        policies.append(ModulePolicy(ck))
    env_config.pop("seed", None)
    env_config.pop("record_dir", None)
    for key in ("task", "network", "vehicles", "background", "max_cycles"):
        if getattr(a, key) is not None:
            env_config[key] = getattr(a, key)
    policies += [ConstantPolicy(c) for c in constants]
    try:
        from cpm_traffic.rl.env import parallel_env

        probe = parallel_env(**env_config)
        probe.close()
    except ValueError as exc:
        ap.error(str(exc))
    headline = make_task(env_config.get("task")).headline
    summary = {"env_config": env_config, "seeds": [seeds[0], seeds[-1]] if seeds == list(range(seeds[0], seeds[-1] + 1))
               else seeds, "headline": headline, "policies": {}}
    record = Path(a.record) if a.record else None
    def log(policy, seed, m):
        print(f"{policy.name} seed {seed}: {headline} {m.get(headline, float('nan')):.3f}, "
              f"return {m['return']:.2f}, collisions {m['collisions']}", flush=True)

    for policy in policies:
        summary["policies"][policy.name] = summarize(run_episodes(env_config, policy, seeds, record, log))
    text = json.dumps(summary, indent=1)
    print(text)
    if a.json:
        Path(a.json).write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
