"""A sweep's one table, its verdict and its plots, all read back from the run folders.

The table has a row per run, in the sweep's run order: ``key``, the axis values,
``status`` (``ok``, ``violations`` or ``failed``), ``error``, the invariant
counts the verdict uses, then every figure of the run's ``summary.json``
(nested tables flattened to dotted names; per-vehicle tables left out, their
width would depend on the fleet) and of its live counts (``live.*``, the
runner's own, as ``cpm-traffic run`` reports them). Built from the folders
alone, a resumed sweep's table equals an uninterrupted one's.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from cpm_traffic.sweep import runfolder
from cpm_traffic.sweep.spec import Sweep

PER_VEHICLE = ("distance_m", "min_distance_m", "speed_max_per_vehicle_mps")
#: the invariants: every run must hold each at 0
INVARIANTS = ("collisions", "limit_violations", "deactivations")
#: (column, label) of the figures plotted against each axis
PLOTTED = (("collisions", "collisions"), ("limit_violations", "limit violations"),
           ("deactivations", "deactivations"), ("mean_speed_mps", "mean speed, m/s"),
           ("tracking_error_mean_m", "mean tracking error, m"), ("real_time_factor", "real-time factor"))
WORST_SHOWN = 5


def _flatten(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        name = f"{prefix}{k}"
        if isinstance(v, dict):
            out.update(_flatten(v, name + "."))
        elif isinstance(v, list):
            out[name] = json.dumps(v)
        else:
            out[name] = v
    return out


def _read(path: Path) -> dict:
    try:
        d = json.loads(path.read_text())
        return d if isinstance(d, dict) else {}
    except (OSError, ValueError):
        return {}


def row(sweep: Sweep, run, folder: Path) -> dict:
    """One run's row, from its folder."""
    r = {"key": run.key, **{a: run.values.get(a) for a in sweep.axes}}
    error = runfolder.failure(folder)
    done = error is None and runfolder.finished(folder, run.scenario)
    if not done and error is None:
        error = "not run"
    summary = _read(folder / "summary.json") if done else {}
    live = _read(folder / "run.json").get("live", {}) if done else {}
    figures = {}
    if done:
        figures["collisions"] = int(live.get("collisions", 0)) + int(live.get("background_collisions", 0))
        figures["limit_violations"] = int(live.get("limit_violations", 0))
        figures["deactivations"] = int(live.get("deactivations", 0))
        sim_s = summary.get("sim_duration_s") or 0.0
        mean_dist = live.get("distance_per_car_mean")
        figures["mean_speed_mps"] = mean_dist / sim_s if sim_s and mean_dist is not None else None
        figures["tracking_error_mean_m"] = summary.get("tracking_error", {}).get("mean_m")
    status = "failed" if not done else ("violations" if any(figures[i] for i in INVARIANTS) else "ok")
    r.update(status=status, error=error, **figures)
    r.update(_flatten({k: v for k, v in summary.items() if k not in PER_VEHICLE}))
    r.update(_flatten({k: v for k, v in live.items() if k != "sumo_events"}, "live."))
    r["reproduce"] = runfolder.reproduce_command(folder, run.scenario)
    return r


def build(sweep: Sweep, sweep_dir: Path):
    """The sweep's table as a pandas DataFrame, a row per run in run order."""
    import pandas as pd

    rows = [row(sweep, run, sweep_dir / run.key) for run in sweep.runs]
    df = pd.DataFrame(rows)
    head = ["key", *sweep.axes, "status", "error", *INVARIANTS, "mean_speed_mps", "tracking_error_mean_m"]
    rest = sorted(c for c in df.columns if c not in head and c != "reproduce")
    return df[[c for c in head if c in df.columns] + rest + ["reproduce"]]


def _badness(r) -> tuple:
    failed = r["status"] == "failed"
    return (failed, *(0 if failed else _num(r.get(i)) for i in INVARIANTS))


def _num(v) -> float:
    try:
        f = float(v)
    except (TypeError, ValueError):
        return 0.0
    return 0.0 if math.isnan(f) else f


def verdict(df) -> dict:
    """Totals and the verdict: pass only when every run finished and held every invariant."""
    bad = [r for _, r in df.iterrows() if r["status"] != "ok"]
    bad.sort(key=_badness, reverse=True)
    worst = []
    for r in bad[:WORST_SHOWN]:
        if r["status"] == "failed":
            why = f"failed: {r['error']}"
        else:
            why = ", ".join(f"{int(r[i])} {i.replace('_', ' ')}" for i in INVARIANTS if _num(r[i]))
        worst.append({"key": r["key"], "why": why, "command": r["reproduce"]})
    totals = {i: int(sum(_num(v) for v in df[i])) if i in df else 0 for i in INVARIANTS}
    return {
        "runs": int(len(df)),
        "ok": int((df["status"] == "ok").sum()),
        "with_violations": int((df["status"] == "violations").sum()),
        "failed": int((df["status"] == "failed").sum()),
        "totals": totals,
        "verdict": "pass" if not bad else "fail",
        "worst": worst,
    }


def write(df, sweep_dir: Path, extra: dict) -> dict:
    """sweep.csv, sweep.parquet and sweep.json (totals, verdict, ``extra``); returns the JSON."""
    df.to_csv(sweep_dir / "sweep.csv", index=False)
    table = df.copy()
    for c in table.columns:  # a column mixing types (a value in one run, None in another) as text
        if table[c].dtype == object:
            table[c] = table[c].map(lambda v: None if v is None or (isinstance(v, float) and math.isnan(v)) else str(v))
    table.to_parquet(sweep_dir / "sweep.parquet", index=False)
    out = {**verdict(df), **extra}
    (sweep_dir / "sweep.json").write_text(json.dumps(out, indent=2, default=str) + "\n")
    return out


def plot(df, sweep: Sweep, sweep_dir: Path) -> list[Path]:
    """One PNG per axis, ``plot_<axis>.png``: each plotted figure against the axis's values."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    paths = []
    ran = df[df["status"] != "failed"]
    for axis in sweep.axes:
        values = [v for v in dict.fromkeys(sweep_value(r.values.get(axis)) for r in sweep.runs)]
        numeric = all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in values)
        fig, axs = plt.subplots(2, 3, figsize=(13, 7), constrained_layout=True)
        for ax, (col, label) in zip(axs.flat, PLOTTED):
            if col in ran and len(ran):
                xs = ran[axis].map(sweep_value)
                pos = xs if numeric else xs.map({v: i for i, v in enumerate(values)})
                ys = ran[col].map(_num)
                ax.scatter(pos, ys, s=14, alpha=0.6)
                means = ys.groupby(pos).mean().sort_index()
                ax.plot(means.index, means.values, color="C1", lw=1.5, label="mean")
            if not numeric:
                ax.set_xticks(range(len(values)), [str(v) for v in values], rotation=30, ha="right")
            ax.set_xlabel(axis)
            ax.set_ylabel(label)
            ax.grid(alpha=0.3)
        fig.suptitle(f"sweep {sweep.name}: {len(ran)} of {len(df)} runs finished")
        path = sweep_dir / f"plot_{runfolder_safe(axis)}.png"
        fig.savefig(path, dpi=90)
        plt.close(fig)
        paths.append(path)
    return paths


def sweep_value(v):
    """An axis value as the plots use it (lists as text)."""
    return json.dumps(v) if isinstance(v, (list, dict)) else v


def runfolder_safe(name: str) -> str:
    return "".join(c if c.isalnum() or c in "._-" else "_" for c in name)
