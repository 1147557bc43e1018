"""Plot a training run's return per iteration against constant policies (and the trained
policy) evaluated on held-out seeds.

::

    python agents/plot_learning_curve.py RUN_DIR/metrics.csv EVAL.json --out docs/learning_curve.png

``metrics.csv`` is ``agents/train_rllib.py``'s (the column ``task/return``: the mean return per
car over the last 100 training episodes, stochastic actions, training seeds); ``EVAL.json`` is
``agents/evaluate.py --json``'s (its policies' mean return per car, deterministic actions,
held-out seeds). The best constant policy is drawn as a line, the checkpoints as points.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("metrics", help="RUN_DIR/metrics.csv of agents/train_rllib.py")
    ap.add_argument("evaluation", help="JSON of agents/evaluate.py --json")
    ap.add_argument("--out", default="docs/learning_curve.png")
    ap.add_argument("--title", default=None)
    a = ap.parse_args(argv)
    for path in (a.metrics, a.evaluation):
        if not Path(path).is_file():
            ap.error(f"{path}: no such file")
    rows = [r for r in csv.DictReader(open(a.metrics)) if r.get("task/return")]
    if not rows:
        ap.error(f"{a.metrics}: no iteration with a finished episode (column task/return)")
    evaluation = json.loads(Path(a.evaluation).read_text())
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    it = [int(r["iteration"]) for r in rows]
    fig, ax = plt.subplots(figsize=(7, 4))
    ax.plot(it, [float(r["task/return"]) for r in rows], "o-", label="PPO, training episodes (mean of last 100)")
    policies = evaluation["policies"]
    constants = {k: v for k, v in policies.items() if k.startswith("constant_")}
    if constants:
        best = max(constants, key=lambda k: constants[k]["return"])
        ax.axhline(constants[best]["return"], color="tab:red", ls="--",
                   label=f"best constant ({best[9:].replace('_', ', ')}), held-out seeds")
    for name, m in policies.items():
        if name.startswith("checkpoint_"):
            ax.plot([int(name.split("_")[1])], [m["return"]], "s", color="tab:green", ms=8,
                    label=f"PPO {name}, held-out seeds (deterministic)")
    seeds = evaluation.get("seeds")
    ax.set_xlabel("PPO iteration")
    ax.set_ylabel("episode return per car")
    ax.set_title(a.title or f"{evaluation['env_config'].get('task', 'env')}: return per car (held-out seeds {seeds})")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(a.out, dpi=110)
    print(a.out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
