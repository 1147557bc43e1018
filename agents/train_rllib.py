"""PPO (Ray RLlib) over the CPM fleet env: one policy shared by every car.

Each RLlib env runner is a Ray actor process holding ``--envs-per-runner`` envs
(:class:`cpm_traffic.rl.rllib_env.RllibEnv`, each running SUMO in its own worker process), so
sampling scales with ``--env-runners`` on one machine or, with ``--address``, over a Ray
cluster (cpm_traffic installed with the ``train`` extra on every node). ``--env-runners 0``
samples in this process. ``--num-learners`` learner actors (0: learn in this process) with
``--num-gpus`` GPUs each::

    pip install -e ".[train]"
    python agents/train_rllib.py --task lane_keeping --iterations 20 --out runs/lk
    python agents/train_rllib.py --resume runs/lk/checkpoint_000020 --iterations 10 --out runs/lk
    python agents/train_rllib.py --address auto --env-runners 32 --num-learners 2 --num-gpus 1 ...

Outputs (``--out RUN_DIR``): ``metrics.csv``, one row per iteration (episode return, episode
length, the task's metrics ``task/...`` and reward terms, the learner's losses; appended on
``--resume``), TensorBoard scalars in ``RUN_DIR/tensorboard`` when tensorboardX is installed
(RLlib's ``train()`` outside Tune logs nothing itself), a checkpoint every
``--checkpoint-every`` iterations and at the end (``RUN_DIR/checkpoint_<iteration>``, also on
Ctrl-C). Each checkpoint holds ``env_config.json``, which ``agents/evaluate.py`` reads.

Seeding: ``--seed`` is the experiment seed. RLlib's own seed (``config.debugging(seed=...)``)
is set to it (the policy's sampling on every runner), and every env (runner ``w``, sub-env
``v``) plays its own episode seeds starting from ``seed_stream(seed, w, v)``, all outside
the held-out evaluation seeds 0-9999 (:mod:`cpm_traffic.rl.rllib_env`), so runners add data
instead of copies. RLlib's agent ids are the car indices (ints), whose set order is the same in
every process, so a run is reproducible from its seed: the same seed gives the same sampled
actions and the same updates (``tests/rl/test_training.py``, one env runner, torch on CPU).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import numbers
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # this checkout's package, installed or not

from cpm_traffic.extras import require_or_exit

SHARED = "shared"  #: the one policy every car plays (cpm_traffic.rl.rllib_env.policy_mapping)
ENV_CONFIG_FILE = "env_config.json"
BASE_COLUMNS = ["iteration", "time_total_s", "env_steps_lifetime", "agent_steps_lifetime", "episodes",
                "episode_return_mean", "episode_len_mean", "policy_loss", "vf_loss", "entropy"]


def make_config(env_config: dict, *, env_runners: int = 2, envs_per_runner: int = 1, batch: int = 4000,
                minibatch: int = 500, epochs: int = 10, cpus_per_runner: float = 1.0, lr: float = 3e-4,
                num_learners: int = 0, num_gpus: float = 0.0):
    """The PPO config: parameter sharing (every agent maps to one policy)."""
    from ray.rllib.algorithms.ppo import PPOConfig
    from ray.rllib.core.rl_module.multi_rl_module import MultiRLModuleSpec
    from ray.rllib.core.rl_module.rl_module import RLModuleSpec

    from cpm_traffic.rl.rllib_env import RllibEnv, TaskMetrics, policy_mapping

    return (
        PPOConfig()
        .environment(RllibEnv, env_config=env_config)
        .framework("torch")
        .debugging(seed=env_config.get("seed", 0))
        .callbacks(TaskMetrics)
        .env_runners(num_env_runners=env_runners, num_envs_per_env_runner=envs_per_runner,
                     num_cpus_per_env_runner=cpus_per_runner, sample_timeout_s=600)
        .learners(num_learners=num_learners, num_gpus_per_learner=num_gpus)
        .multi_agent(policies={SHARED}, policy_mapping_fn=policy_mapping)
        .rl_module(rl_module_spec=MultiRLModuleSpec(rl_module_specs={SHARED: RLModuleSpec()}))
        .training(train_batch_size_per_learner=batch, minibatch_size=min(minibatch, batch),
                  num_epochs=epochs, lr=lr)
    )


def episode_return(result: dict) -> float:
    """Mean episode return (summed over agents) of an iteration, NaN before any episode ended."""
    value = result.get("env_runners", {}).get("episode_return_mean", float("nan"))
    return float(value) if value is not None else float("nan")


def _number(value) -> float:
    """A reported number as a float (NaN when missing); RLlib reports numpy scalars and some counts per module."""
    if isinstance(value, dict):
        value = value.get("__all_modules__", sum(v for v in value.values() if isinstance(v, numbers.Real)))
    return float(value) if isinstance(value, numbers.Real) and math.isfinite(float(value)) else float("nan")


def metrics_row(result: dict) -> dict:
    """The CSV row of one iteration's result."""
    er, learner = result.get("env_runners", {}), result.get("learners", {}).get(SHARED, {})
    row = {
        "iteration": result.get("training_iteration"),
        "time_total_s": _number(result.get("time_total_s")),
        "env_steps_lifetime": _number(er.get("num_env_steps_sampled_lifetime")),
        "agent_steps_lifetime": _number(er.get("num_agent_steps_sampled_lifetime")),
        "episodes": _number(er.get("num_episodes")),
        "episode_return_mean": _number(er.get("episode_return_mean")),
        "episode_len_mean": _number(er.get("episode_len_mean")),
        "policy_loss": _number(learner.get("policy_loss")),
        "vf_loss": _number(learner.get("vf_loss")),
        "entropy": _number(learner.get("entropy")),
    }
    for key, value in sorted(er.get("task", {}).items()):
        row[f"task/{key}"] = _number(value)
    return row


class MetricsLog:
    """``metrics.csv`` (appended across resumes; columns fixed by the first row written) and
    TensorBoard scalars when tensorboardX is installed."""

    def __init__(self, out: Path):
        self.path = out / "metrics.csv"
        self.columns = None
        if self.path.exists() and self.path.stat().st_size:
            with self.path.open() as f:
                self.columns = next(csv.reader(f), None)
        try:
            from tensorboardX import SummaryWriter

            self.tb = SummaryWriter(str(out / "tensorboard"))
        except ImportError:
            self.tb = None

    def write(self, row: dict) -> None:
        if self.columns is None:
            self.columns = BASE_COLUMNS + sorted(k for k in row if k not in BASE_COLUMNS)
            with self.path.open("w", newline="") as f:
                csv.writer(f).writerow(self.columns)
        with self.path.open("a", newline="") as f:
            csv.writer(f).writerow(["" if not isinstance(row.get(c), numbers.Real) or math.isnan(row[c]) else row[c]
                                    for c in self.columns])
        if self.tb is not None:
            for key, value in row.items():
                if key != "iteration" and isinstance(value, float) and math.isfinite(value):
                    self.tb.add_scalar(key, value, int(row["iteration"]))
            self.tb.flush()

    def close(self):
        if self.tb is not None:
            self.tb.close()


def save(algo, out: Path, env_config: dict, log=print) -> Path:
    """A checkpoint ``out/checkpoint_<iteration>`` with the env config beside the algorithm's state."""
    path = out / f"checkpoint_{algo.iteration:06d}"
    algo.save(str(path.resolve()))
    (path / ENV_CONFIG_FILE).write_text(json.dumps(env_config, indent=1))
    log(f"checkpoint: {path}")
    return path


def init_ray(address: str | None, env_runners: int, cpus_per_runner: float, num_learners: int):
    import ray

    if ray.is_initialized():
        return
    if address:
        ray.init(address=address)
    else:  # local: room for the env runners and learners next to the driver, even on 2 cores
        need = math.ceil(env_runners * cpus_per_runner) + num_learners + 1
        ray.init(num_cpus=max(os.cpu_count() or 1, need), include_dashboard=False)


def train(env_config: dict, iterations: int = 1, address: str | None = None, out: str | None = None,
          checkpoint_every: int = 0, resume: str | None = None, log=print, **kw) -> dict:
    """Run PPO for ``iterations`` more iterations; returns the last result dict."""
    from ray.rllib.algorithms.algorithm import Algorithm

    init_ray(address, kw.get("env_runners", 2), kw.get("cpus_per_runner", 1.0), kw.get("num_learners", 0))
    if resume:
        algo = Algorithm.from_checkpoint(str(Path(resume).resolve()))
        saved = Path(resume) / ENV_CONFIG_FILE
        if saved.exists():
            env_config = json.loads(saved.read_text())
        log(f"resumed from {resume} at iteration {algo.iteration}")
    else:
        algo = make_config(env_config, **kw).build_algo()
    out_dir = Path(out) if out else None
    metrics = None
    if out_dir is not None:
        out_dir.mkdir(parents=True, exist_ok=True)
        metrics = MetricsLog(out_dir)
    result, saved_at = {}, None
    try:
        for _ in range(iterations):
            result = algo.train()
            row = metrics_row(result)
            if metrics is not None:
                metrics.write(row)
            task = {k[5:]: v for k, v in row.items() if k.startswith("task/") and "reward_terms" not in k}
            log(f"iteration {row['iteration']}: episode return {row['episode_return_mean']:.3f}, "
                f"episodes {row['episodes']:.0f}, env steps {row['env_steps_lifetime']:.0f}, "
                f"{row['time_total_s']:.0f} s" + (f", task {json.dumps(task)}" if task else ""))
            if out_dir is not None and checkpoint_every and algo.iteration % checkpoint_every == 0:
                saved_at = save(algo, out_dir, env_config, log)
        if out_dir is not None and (saved_at is None or saved_at.name != f"checkpoint_{algo.iteration:06d}"):
            save(algo, out_dir, env_config, log)
        return result
    except KeyboardInterrupt:
        if out_dir is not None:
            save(algo, out_dir, env_config, log)
        raise
    finally:
        if metrics is not None:
            metrics.close()
        algo.stop()


def main(argv=None) -> int:
    from cpm_traffic.rl.tasks import TASKS

    ap = argparse.ArgumentParser(description="PPO over the CPM fleet env (one policy shared by every car)")
    ap.add_argument("--address", default=None, help="Ray cluster address (ray.init(address=...)), e.g. 'auto' "
                                                    "or 'ray://head:10001' (needs ray[client]); default: a local Ray")
    ap.add_argument("--task", default=None, choices=sorted(TASKS), help="the task (cpm_traffic.rl.tasks); "
                                                                        "default: the plain env")
    ap.add_argument("--iterations", type=int, default=10)
    ap.add_argument("--env-runners", type=int, default=2, help="env runner actors (0: sample in this process)")
    ap.add_argument("--envs-per-runner", type=int, default=1, help="envs (each with its SUMO process) per runner")
    ap.add_argument("--cpus-per-runner", type=float, default=1.0)
    ap.add_argument("--num-learners", type=int, default=0, help="learner actors (0: learn in this process)")
    ap.add_argument("--num-gpus", type=float, default=0.0, help="GPUs per learner")
    ap.add_argument("--batch", type=int, default=4000, help="env steps per training batch (per learner)")
    ap.add_argument("--minibatch", type=int, default=500)
    ap.add_argument("--epochs", type=int, default=10)
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--network", default="cpm_lab")
    ap.add_argument("--vehicles", type=int, default=20)
    ap.add_argument("--background", type=int, default=0)
    ap.add_argument("--action-mode", default=None, choices=["high", "low"], help="default: the task's (or high)")
    ap.add_argument("--max-cycles", type=int, default=300)
    ap.add_argument("--seed", type=int, default=0, help="the experiment seed")
    ap.add_argument("--out", default=None, help="run folder: metrics.csv, tensorboard/, checkpoints")
    ap.add_argument("--checkpoint-every", type=int, default=0, metavar="N", help="checkpoint every N iterations "
                                                                                 "(and always at the end)")
    ap.add_argument("--resume", default=None, metavar="CHECKPOINT_DIR", help="continue from a checkpoint "
                                                                             "(its config and env config)")
    a = ap.parse_args(argv)
    for name in ("iterations", "vehicles", "max_cycles", "envs_per_runner", "batch", "minibatch", "epochs"):
        if getattr(a, name) < 1:
            ap.error(f"--{name.replace('_', '-')} must be at least 1")
    for name in ("env_runners", "num_learners", "checkpoint_every", "background", "num_gpus"):
        if getattr(a, name) < 0:
            ap.error(f"--{name.replace('_', '-')} must be at least 0")
    if a.cpus_per_runner <= 0:
        ap.error("--cpus-per-runner must be > 0")
    if a.resume and not Path(a.resume).is_dir():
        ap.error(f"--resume {a.resume}: no such checkpoint folder")
    if (a.checkpoint_every or a.resume) and not a.out:
        ap.error("--checkpoint-every and --resume need --out RUN_DIR (where checkpoints and metrics go)")
    env_config = dict(network=a.network, vehicles=a.vehicles, background=a.background, max_cycles=a.max_cycles,
                      seed=a.seed)
    if a.task:
        env_config["task"] = a.task
    if a.action_mode:
        env_config["action_mode"] = a.action_mode
    try:
        from cpm_traffic.rl.env import parallel_env

        parallel_env(**env_config).close()  # bad settings: one line here, not in a runner's traceback
    except (ValueError, KeyError) as exc:
        ap.error(str(exc))
    require_or_exit("train", "training", "train_rllib")
    try:
        result = train(env_config, a.iterations, a.address, a.out, a.checkpoint_every, a.resume,
                       env_runners=a.env_runners, envs_per_runner=a.envs_per_runner, batch=a.batch,
                       minibatch=a.minibatch, epochs=a.epochs, cpus_per_runner=a.cpus_per_runner, lr=a.lr,
                       num_learners=a.num_learners, num_gpus=a.num_gpus)
    except KeyboardInterrupt:
        return 130
    ret = episode_return(result)
    print(json.dumps({"episode_return_mean": ret if math.isfinite(ret) else None}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
