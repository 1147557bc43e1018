"""Per-call cost of two per-tick components that the test suite checks for behaviour only.

- ``sim.collisions.find_overlaps`` on 1000 and 3000 cars covering 10 % of a square (the k-d tree
  path): best of 20 calls, and the time per car (linear growth keeps it flat). Bound kept from the
  test suite: at most 2 x 5 ms per 3000 cars.
- ``sim.recorder.Recorder.record_states`` for 1000 cars over 200 ticks with the flushes: time per
  tick. Bound kept from the test suite: at most 2 ms.

    python bench/bench_components.py        # prints one JSON line; exit status 1 if a bound is missed
"""

from __future__ import annotations

import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpm_traffic.sim.collisions import CAR_LENGTH, CAR_WIDTH, find_overlaps  # noqa: E402
from cpm_traffic.sim.recorder import Recorder  # noqa: E402


def collisions(n: int, repeat: int = 20) -> dict:
    rng = np.random.default_rng(n)
    side = np.sqrt(n * CAR_LENGTH * CAR_WIDTH / 0.1)  # 10 % of the area covered
    x, y, yaw = rng.uniform(0, side, n), rng.uniform(0, side, n), rng.uniform(-3, 3, n)
    find_overlaps(x, y, yaw)  # compile and warm
    best = float("inf")
    for _ in range(repeat):
        t = time.perf_counter()
        find_overlaps(x, y, yaw)
        best = min(best, time.perf_counter() - t)
    bound = 5e-3 * n / 3000 * 2
    return dict(cars=n, best_s=best, us_per_car=1e6 * best / n, bound_s=bound, met=best < bound)


def recorder(n: int = 1000, ticks: int = 200) -> dict:
    rng = np.random.default_rng(0)
    cols = rng.uniform(-50, 50, (4, n))
    mode = rng.integers(0, 5, n)
    with tempfile.TemporaryDirectory() as d, Recorder(Path(d)) as rec:
        t0 = time.perf_counter()
        for k in range(ticks):
            rec.record_states(k * 20_000_000, np.arange(n), *cols, mode)
        rec.flush()
        per_tick = (time.perf_counter() - t0) / ticks
    return dict(cars=n, ticks=ticks, ms_per_tick=1e3 * per_tick, bound_ms=2.0, met=per_tick < 2e-3)


def main() -> int:
    out = dict(collisions=[collisions(n) for n in (1000, 3000)], recorder=recorder())
    print(json.dumps(out))
    return 0 if all(r["met"] for r in out["collisions"]) and out["recorder"]["met"] else 1


if __name__ == "__main__":
    sys.exit(main())
