"""Run a fleet scenario from Python and print its safety figures.

    python agents/run_fleet.py agents/mixed_intersection.toml --out out/mixed
"""

import argparse
import json

from cpm_traffic.sim import scenario
from cpm_traffic.sim.runner import FleetRunner


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("scenario")
    ap.add_argument("--out", default="out/fleet")
    ap.add_argument("--duration", type=float)
    args = ap.parse_args()
    sc = scenario.load(args.scenario).override(duration=args.duration)
    runner = FleetRunner(sc, args.out)
    runner.start()
    ticks = int(sc.duration / 0.02)
    for _ in range(ticks // 50):  # one simulated second at a time; a script may look in between
        runner.step(50)
    result = runner.finish()
    print(json.dumps({k: result.summary["live"][k] for k in ("collisions", "limit_violations", "deactivations",
                                                              "tracking_error_mean", "tracking_error_max")}, indent=2))
    return 0 if result.ok else 3


if __name__ == "__main__":
    raise SystemExit(main())
