"""Hermite evaluation: position, velocity, acceleration and curvature for 10^6 query times.

Vectorized: ``hermite.evaluate(t_ns, pv, q)`` (segment lookup + power-form
Horner, one compiled loop over the queries) followed by ``hermite.curvature``
(compiled too), on a
100-point trajectory (the runner's window) and 10^6 sorted query times
over it. Baseline: a plain per-point Python loop (bisect for the segment,
the cubic Hermite basis in scalar floats, curvature), timed on 10^4
queries and scaled to 10^6. Both must agree (checked on the 10^4 queries).

    python bench/bench_hermite.py [--queries 1000000] [--repeat 5]

An "evaluation" is one query time with all four quantities (2-D position,
velocity, acceleration and the scalar curvature).
"""

from __future__ import annotations

import argparse
import bisect
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpm_traffic.trajectory import hermite  # noqa: E402


def trajectory(n: int = 100, seed: int = 0):
    """A smooth curvy path: n knots every 200 ms, the runner's trajectory period."""
    rng = np.random.default_rng(seed)
    t_ns = np.arange(n, dtype=np.int64) * 200_000_000 + 1_700_000_000_000_000_000  # absolute epoch ns
    s = np.arange(n) * 0.2
    heading = np.cumsum(rng.normal(0, 0.15, n))
    speed = 0.8 + 0.3 * np.sin(s / 3)
    vx, vy = speed * np.cos(heading), speed * np.sin(heading)
    px, py = np.cumsum(vx * 0.2), np.cumsum(vy * 0.2)
    return t_ns, np.stack([px, py, vx, vy], axis=1)


def queries(t_ns, m: int, seed: int = 1) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.sort(rng.integers(t_ns[0], t_ns[-1], m, endpoint=True)).astype(np.int64)


def vectorized(t_ns, pv, q):
    valid, s = hermite.evaluate(t_ns, pv, q)
    k = hermite.curvature(s)
    return s.position, s.velocity, s.acceleration, k


def loop(t_ns, pv, q):
    """Per point: locate the segment, evaluate the basis, curvature (plain Python floats)."""
    t = [int(x) for x in t_ns]
    rows = [tuple(float(v) for v in r) for r in pv]
    out = []
    n = len(t)
    for qi in q.tolist():
        i = min(max(bisect.bisect_right(t, qi) - 1, 0), n - 2)
        dt = (t[i + 1] - t[i]) / 1e9
        tau = (qi - t[i]) / 1e9 / dt
        x0, y0, u0, w0 = rows[i]
        x1, y1, u1, w1 = rows[i + 1]
        t2, t3 = tau * tau, tau * tau * tau
        h00, h01 = 2 * t3 - 3 * t2 + 1, -2 * t3 + 3 * t2
        h10, h11 = t3 - 2 * t2 + tau, t3 - t2
        d00, d01 = (6 * t2 - 6 * tau) / dt, (-6 * t2 + 6 * tau) / dt
        d10, d11 = 3 * t2 - 4 * tau + 1, 3 * t2 - 2 * tau
        e00, e01 = (12 * tau - 6) / dt / dt, (-12 * tau + 6) / dt / dt
        e10, e11 = (6 * tau - 4) / dt, (6 * tau - 2) / dt
        px = h00 * x0 + h01 * x1 + dt * (h10 * u0 + h11 * u1)
        py = h00 * y0 + h01 * y1 + dt * (h10 * w0 + h11 * w1)
        vx = d00 * x0 + d01 * x1 + d10 * u0 + d11 * u1
        vy = d00 * y0 + d01 * y1 + d10 * w0 + d11 * w1
        ax = e00 * x0 + e01 * x1 + e10 * u0 + e11 * u1
        ay = e00 * y0 + e01 * y1 + e10 * w0 + e11 * w1
        s2 = vx * vx + vy * vy
        k = (vx * ay - vy * ax) / (s2 * math.sqrt(s2)) if s2 >= hermite.MIN_SPEED_FOR_CURVATURE**2 else 0.0
        out.append((px, py, vx, vy, ax, ay, k))
    return out


def run(m: int = 1_000_000, m_loop: int = 10_000, repeat: int = 5) -> dict:
    t_ns, pv = trajectory()
    q = queries(t_ns, m)
    vectorized(t_ns, pv, q[:1000])  # warm-up
    best = best_cpu = float("inf")
    for _ in range(repeat):  # best of: the machine may be shared; CPU time is the contention-free figure
        t, c = time.perf_counter(), time.process_time()
        vectorized(t_ns, pv, q)
        best = min(best, time.perf_counter() - t)
        best_cpu = min(best_cpu, time.process_time() - c)
    ql = q[:: max(1, m // m_loop)][:m_loop]
    t_loop = c_loop = float("inf")
    for _ in range(max(1, repeat // 2)):
        t, c = time.perf_counter(), time.process_time()
        ref = loop(t_ns, pv, ql)
        t_loop = min(t_loop, time.perf_counter() - t)
        c_loop = min(c_loop, time.process_time() - c)
    # same numbers?
    p, v, a, k = vectorized(t_ns, pv, ql)
    got = np.column_stack([p, v, a, k])
    err = float(np.max(np.abs(got - np.array(ref)) / (1 + np.abs(np.array(ref)))))
    rate, rate_cpu = m / best, m / best_cpu
    rate_loop, rate_loop_cpu = len(ql) / t_loop, len(ql) / c_loop
    return dict(queries=m, knots=len(t_ns), vectorized_s=best, vectorized_cpu_s=best_cpu, evals_per_s=rate,
                evals_per_cpu_s=rate_cpu, loop_queries=len(ql), loop_s=t_loop, loop_cpu_s=c_loop,
                loop_s_scaled_to_queries=t_loop * m / len(ql), loop_evals_per_s=rate_loop,
                loop_evals_per_cpu_s=rate_loop_cpu, speedup=rate / rate_loop, speedup_cpu=rate_cpu / rate_loop_cpu,
                max_rel_diff=err)


def main(argv=None) -> dict:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--queries", type=int, default=1_000_000)
    p.add_argument("--loop-queries", type=int, default=10_000)
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    r = run(a.queries, a.loop_queries, a.repeat)
    if a.json:
        print(json.dumps(r))
    else:
        print(f"vectorized: {r['queries']:.0e} queries in {r['vectorized_s'] * 1e3:.1f} ms = "
              f"{r['evals_per_s'] / 1e6:.1f} M evals/s (best of {a.repeat}; CPU time: {r['evals_per_cpu_s'] / 1e6:.1f} M/s)")
        print(f"python loop: {r['loop_queries']} queries in {r['loop_s'] * 1e3:.1f} ms = "
              f"{r['loop_evals_per_s'] / 1e6:.3f} M evals/s ({r['loop_s_scaled_to_queries']:.1f} s for {r['queries']:.0e})")
        print(f"ratio: {r['speedup']:.0f}x (CPU time: {r['speedup_cpu']:.0f}x)   max relative difference: {r['max_rel_diff']:.1e}")
    return r


if __name__ == "__main__":
    main()
