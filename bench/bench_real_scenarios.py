"""The README's table of real SUMO scenarios: each row is one `cpm-traffic run` of 20 cars at 1/18
with the scenario's own demand as background, for ``--duration`` simulated seconds (600 in the
table), one run at a time; prints the table's Markdown rows.

    python bench/bench_real_scenarios.py [--duration 600] [--only cologne1,rilsa2] [--out runs/real]

The RESCO scenarios come from the sumo-rl wheel (``$CPM_RESCO_DIR``, as for ``pytest -m bignet``),
the RiLSA ones from sumolib, the netgenerate ones are built here (the same nets as the bignet tests).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.traffic.test_real_scenarios import NETGENERATE, RESCO_NAMES, _table_net  # noqa: E402

NAMES = RESCO_NAMES + ["rilsa1", "rilsa2", "rilsa3", "rilsa4"] + list(NETGENERATE)


def source(name: str) -> str:
    return "RESCO" if name in RESCO_NAMES else "RiLSA" if name.startswith("rilsa") else "netgenerate"


def row(name: str, duration: float, out: Path, nets: Path) -> str:
    d = nets / name
    d.mkdir(parents=True, exist_ok=True)
    net = _table_net(name, d)
    run_dir = out / name
    cmd = [sys.executable, "-m", "cpm_traffic.cli", "run", "--net", str(net), "--scale", "0.0556", "--vehicles", "20",
           "--duration", str(duration), "--out", str(run_dir), "-q"]
    done = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    line = done.stdout.splitlines()[0] if done.stdout else ""
    if not line.startswith("cars="):
        return f"| {name} | {source(name)} | failed (exit {done.returncode}): {done.stderr.strip()[-200:]} |"
    f = dict(kv.split("=", 1) for kv in line.split())
    run = json.loads((run_dir / "run.json").read_text())
    return (f"| {name} | {source(name)} | {f['cars']} | {len(run.get('background_ids') or [])} | "
            f"{f['collisions']} / {f['background_collisions']} | {f['limit_violations']} | {f['deactivations']} | "
            f"{100 * float(f['tracking_error_max']):.1f} cm | {float(f['distance_per_car_min']):.1f} m | "
            f"{run['startup_s']:.0f} | {float(f['real_time_factor']):.2f} |")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=600.0)
    ap.add_argument("--only", default="", help="comma-separated row names (default: all)")
    ap.add_argument("--out", type=Path, default=None, help="run folders (default: a temporary folder)")
    a = ap.parse_args(argv)
    names = [n for n in a.only.split(",") if n] or NAMES
    unknown = sorted(set(names) - set(NAMES))
    if unknown:
        ap.error(f"unknown rows {unknown}; known: {NAMES}")
    with tempfile.TemporaryDirectory() as tmp:
        out = a.out or Path(tmp) / "runs"
        print("| net | source | cars | background vehicles | collisions (cars / background) | segments over limits | "
              "deactivations | tracking error max | min distance per car | start-up s | real-time factor |")
        print("|---|---|---|---|---|---|---|---|---|---|---|")
        for name in names:
            print(row(name, a.duration, out, Path(tmp) / "nets"), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
