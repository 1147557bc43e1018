"""The sweep figure of issue 20: N seeds of the default scenario on 2 local workers against the same
runs one after another (a shell loop over ``cpm-traffic run``, what a sweep replaces).

    python bench/bench_sweep.py                         # the issue's figure: seeds 0-199, 60 s each (~2 h on 2 cores)
    python bench/bench_sweep.py --seeds 10 --duration 10 --out /tmp/bench_sweep   # a check that it works

Prints and writes (``--json``) both wall times, the speed-up, the verdict, whether every row is
present, whether the two ways gave byte-identical CSVs per seed, and the load average around
each half: the machine is shared, and the wall times count waiting for the CPU.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
CSVS = ("commands.csv", "states.csv", "events.csv")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200, help="seeds 0..N-1 (default 200)")
    ap.add_argument("--duration", type=float, default=60.0, help="simulated seconds per run (default 60)")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, help="output folder (default: a new temporary one)")
    ap.add_argument("--json", type=Path, help="write the figures here")
    args = ap.parse_args()
    out = args.out or Path(tempfile.mkdtemp(prefix="bench_sweep_"))
    out.mkdir(parents=True, exist_ok=True)
    sweep_file = out / "bench.toml"
    sweep_file.write_text(f'name = "bench"\n[scenario]\nduration = {args.duration!r}\n'
                          f'[axes]\nseed = {{range = [0, {args.seeds}]}}\n')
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
    report = json.loads((out / "sweep" / "bench" / "sweep.json").read_text())

    t0 = time.perf_counter()
    for seed in range(args.seeds):
        subprocess.run([*py, "run", "--seed", str(seed), "--duration", repr(args.duration),
                        "--out", str(out / "loop" / f"seed={seed}"), "-q"], cwd=ROOT, capture_output=True, check=False)
    loop_wall = time.perf_counter() - t0
    load2 = os.getloadavg()

    identical = all((out / "sweep" / "bench" / f"seed={s}" / f).read_bytes() == (out / "loop" / f"seed={s}" / f).read_bytes()
                    for s in range(args.seeds) for f in CSVS)
    res = {"seeds": args.seeds, "duration_s": args.duration, "jobs": args.jobs,
           "sweep_wall_s": round(sweep_wall, 1), "one_after_another_wall_s": round(loop_wall, 1),
           "speedup": round(loop_wall / sweep_wall, 2), "rows": report["runs"], "verdict": report["verdict"],
           "failed": report["failed"], "csvs_identical": identical,
           "loadavg_1min": {"before": load0[0], "after_sweep": load1[0], "after_loop": load2[0]}}
    print(json.dumps(res, indent=2))
    if args.json:
        args.json.write_text(json.dumps(res, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
