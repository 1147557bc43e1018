"""The replay page's size and load time: a 1000-car, 10-minute data set at 10 frames/s, opened in
headless Chromium (Debian's /usr/bin/chromium via Playwright) until it has decoded and drawn.

    python bench/bench_viewer.py [--cars 1000] [--minutes 10] [--repeat 3]
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from cpm_traffic.view.html import write_html  # noqa: E402
from tests.support.browser import chromium_page, open_viewer  # noqa: E402
from tests.support.synthetic_run import circling_frames  # noqa: E402


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cars", type=int, default=1000)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--repeat", type=int, default=3)
    a = p.parse_args()
    frames = circling_frames(cars=a.cars, minutes=a.minutes)
    with tempfile.TemporaryDirectory() as d:
        t = time.perf_counter()
        html = write_html(frames, Path(d) / "large.html")
        write_s = time.perf_counter() - t
        loads = []
        for _ in range(a.repeat):
            with chromium_page() as (page, errors):
                t = time.perf_counter()
                open_viewer(page, html, timeout_ms=300_000)
                loads.append(time.perf_counter() - t)
                t = time.perf_counter()
                for k in range(20):
                    page.evaluate(f"viewer.setTime({k * 29.0})")
                draw_ms = (time.perf_counter() - t) / 20 * 1000
        print(json.dumps({"cars": a.cars, "minutes": a.minutes, "frames": int(frames.t.size),
                          "trajectory_points": int(frames.pt_t.size), "file_mb": round(html.stat().st_size / 1e6, 1),
                          "write_s": round(write_s, 2), "load_s": [round(x, 2) for x in loads],
                          "draw_ms": round(draw_ms, 1), "load_average": os.getloadavg()[0]}))


if __name__ == "__main__":
    main()
