"""A sweep of N seeds of the default scenario on local workers against the same runs one after
another (a shell loop over ``cpm-traffic run``, what a sweep replaces).

    python bench/bench_sweep.py                      # seeds 0-199, 60 s each, --jobs 2 (hours on 2 cores)
    python bench/bench_sweep.py --seeds 4 --duration 5 --out /tmp/bench_sweep   # a check that it works

Reports the rows present (runs with their figures in sweep.csv, of N), the verdict, both wall
times and their ratio, whether the two ways wrote byte-identical CSVs for every seed, and the
1-minute load average around each half: the machine may be shared, and the wall times count
waiting for the CPU. ``--no-run-plots`` runs both halves without the runs' own plots.
Exit status 0 when every row is present and every CSV identical, else 1.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CSVS = ("commands.csv", "states.csv", "events.csv")
FINISHED = ("ok", "violations")  #: a row's status when the run finished and its figures are in the row


def _positive_int(text: str) -> int:
    value = int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=_positive_int, default=200, help="seeds 0..N-1 (default 200)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (default 60)")
    ap.add_argument("--jobs", type=_positive_int, default=2, help="the sweep's worker processes (default 2)")
    ap.add_argument("--no-run-plots", action="store_true", help="runs draw no plots of their own (both halves)")
    ap.add_argument("--out", type=Path, help="output folder (default: a new temporary one)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    out = (args.out or Path(tempfile.mkdtemp(prefix="bench_sweep_"))).resolve()
    out.mkdir(parents=True, exist_ok=True)
    scenario = out / "bench_scenario.toml"  # the default scenario but its duration (and plots)
    scenario.write_text(f"duration = {args.duration!r}\n" + ("plots = false\n" if args.no_run_plots else ""))
    sweep_file = out / "bench.toml"
    sweep_file.write_text(f'name = "bench"\nbase = "{scenario.name}"\n[axes]\nseed = {{range = [0, {args.seeds}]}}\n')
    py = [sys.executable, "-m", "cpm_traffic.cli"]

    load0 = os.getloadavg()
    t0 = time.perf_counter()
    p = subprocess.run([*py, "sweep", str(sweep_file), "--jobs", str(args.jobs), "--out", str(out / "sweep"), "-q"],
                       cwd=ROOT, capture_output=True, text=True)
    sweep_wall = time.perf_counter() - t0
    load1 = os.getloadavg()
    if p.returncode not in (0, 3):
        print(p.stderr, file=sys.stderr)
        return 1
    sweep_dir = out / "sweep" / "bench"
    report = json.loads((sweep_dir / "sweep.json").read_text())
    with open(sweep_dir / "sweep.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    present = sum(r["status"] in FINISHED for r in rows)

    t0 = time.perf_counter()
    loop_failed = []
    for seed in range(args.seeds):
        r = subprocess.run([*py, "run", str(scenario), "--seed", str(seed), "--out", str(out / "loop" / f"seed={seed}"),
                            "-q"], cwd=ROOT, capture_output=True, text=True)
        if r.returncode not in (0, 3):
            loop_failed.append(seed)
    loop_wall = time.perf_counter() - t0
    load2 = os.getloadavg()

    def same(seed: int, name: str) -> bool:
        a, b = sweep_dir / f"seed={seed}" / name, out / "loop" / f"seed={seed}" / name
        return a.is_file() and b.is_file() and a.read_bytes() == b.read_bytes()

    identical = all(same(s, f) for s in range(args.seeds) for f in CSVS)
    res = {"seeds": args.seeds, "duration_s": args.duration, "jobs": args.jobs, "run_plots": not args.no_run_plots,
           "rows_present": present, "rows_expected": args.seeds, "verdict": report["verdict"],
           "failed": report["failed"], "one_after_another_failed": loop_failed,
           "sweep_wall_s": round(sweep_wall, 1), "one_after_another_wall_s": round(loop_wall, 1),
           "ratio": round(loop_wall / sweep_wall, 2), "csvs_identical": identical,
           "loadavg_1min": {"before": load0[0], "after_sweep": load1[0], "after_one_after_another": load2[0]},
           "out": str(out)}
    print(f"rows present {present} of {args.seeds}, verdict {report['verdict'].upper()}; sweep --jobs {args.jobs} "
          f"{sweep_wall:.1f} s, one after another {loop_wall:.1f} s, ratio {loop_wall / sweep_wall:.2f}; "
          f"CSVs {'identical' if identical else 'DIFFERENT'}")
    print(json.dumps(res, indent=2))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0 if present == args.seeds and identical and not loop_failed else 1


if __name__ == "__main__":
    sys.exit(main())
