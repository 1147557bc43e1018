"""The benchmark suite: one command, CPU only, a table and bench/results.json.

    python bench/run_all.py            # everything (< 10 min on 2 idle cores)
    python bench/run_all.py --quick    # shorter simulated durations, for a smoke test
    python bench/run_all.py --only hermite overhead

Every closed-loop or SUMO measurement runs in its own subprocess
(bench/worker.py): libsumo allows one simulation per process, and peak
memory (ru_maxrss) is then per run. Each figure's baseline is measured in
the same invocation, right before the figure; figures 1 and 2 are run more
than once (SUMO alone and the closed loop alternately) and the fastest run
counts, since this machine's speed drifts within minutes. Wall time *and* CPU time
(process_time) are reported: on a shared machine the wall time includes
waiting for the CPU, the CPU time does not (every stage is single-threaded),
and the load average is recorded with each figure.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(ROOT))

# Grid sizes: cars at ~15-25 % of fleet_capacity (one car per 0.5 m of lane), so every size inserts and the
# 1000/3000 grids have the same density (lane length grows with the fleet, as it must for linear scaling).
OVERHEAD = [("grid:6x6", 100), ("grid:16x16", 1000)]
SCALING = [("grid:3x3", 10), ("grid:6x6", 100), ("grid:16x16", 1000), ("grid:28x28", 3000)]
#: runs of figures 1 and 2 (the fastest counts; all loop times are in the JSON and the table); figure 1
#: twice, so the suite stays within 10 minutes
REPEATS_OVERHEAD, REPEATS_RTF, REPEATS_SIZES = 2, 3, 3
GEOMETRY_CACHE_ENV = "CPM_TRAFFIC_GEOMETRY_CACHE"  #: (planning/geometry_cache.py's ENV: the suite does not import the package)
TRIP_EDGES = 12  #: the scaling figure's second run of 1000 and 3000 cars: trips of at most this many edges

FLOORS = dict(overhead_1000=1.5, overhead_any_size=2.0, rtf_default=100.0, our_part_per_3_33x_cars=3.3,
              memory_10000_mb=4096.0, scaling_3000_over_1000=3.3, memory_3000_mb=1500.0,
              hermite_evals_per_s=10e6, hermite_speedup=50.0)


def load() -> float:
    return round(os.getloadavg()[0], 2)


def worker(kind: str, net: str, n: int, duration: float, timeout: float = 900, extra=(), env=None) -> dict:
    """One bench/worker.py run in its own process; ``env``: variables set for it."""
    cmd = [sys.executable, str(HERE / "worker.py"), kind, "--net", net, "--vehicles", str(n),
           "--duration", str(duration), *extra]
    t = time.perf_counter()
    la = load()
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, cwd=ROOT,
                       env=None if env is None else {**os.environ, **env})
    lines = [l for l in p.stdout.splitlines() if l.startswith("{")]
    if p.returncode or not lines:
        return dict(kind=kind, net=net, vehicles=n, duration=duration, error=(p.stderr or p.stdout)[-3000:])
    out = json.loads(lines[-1])
    out.update(process_s=time.perf_counter() - t, load_before=la, load_after=load())
    return out


def _fastest(runs: list) -> dict:
    """The run with the shortest loop (an error if every run failed)."""
    ok = [r for r in runs if "error" not in r]
    return min(ok, key=lambda r: r["loop_s"]) if ok else runs[-1]


def _split(r: dict) -> dict:
    """A closed-loop run's wall and CPU time per simulated second, split into SUMO's part (SumoWorld.step
    and extend_routes) and the rest, and its peak memory."""
    sumo_part = r["breakdown"].get("SumoWorld.step", 0.0) + r["breakdown"].get("SumoWorld.extend_routes", 0.0)
    return dict(wall_per_sim_s=per_sim_s(r), cpu_per_sim_s=per_sim_s(r, "loop_cpu_s"), maxrss_mb=r["maxrss_mb"],
                sumo_per_sim_s=sumo_part / r["sim_s"], python_per_sim_s=(r["loop_s"] - sumo_part) / r["sim_s"])


def _ratios(a: dict, b: dict, name: str) -> dict:
    """b over a for each of _split's times: ``name``, ``name``_cpu, _sumo, _python."""
    return {name: b["wall_per_sim_s"] / a["wall_per_sim_s"], f"{name}_cpu": b["cpu_per_sim_s"] / a["cpu_per_sim_s"],
            f"{name}_sumo": b["sumo_per_sim_s"] / a["sumo_per_sim_s"],
            f"{name}_python": b["python_per_sim_s"] / a["python_per_sim_s"]}


def per_sim_s(r: dict, key: str = "loop_s") -> float:
    return r[key] / r["sim_s"]


def fig_overhead(dur: float) -> dict:
    rows = []
    for net, n in OVERHEAD:
        # SUMO alone and the closed loop alternately, REPEATS_OVERHEAD times, the fastest of each taken (this
        # machine's speed drifts by up to 40 % within minutes: one pair measured the drift as often
        # as the code); every run's loop time is kept
        runs = {"sumo": [], "closed": []}
        for _ in range(REPEATS_OVERHEAD):
            for kind in runs:
                runs[kind].append(worker(kind, net, n, dur))
        sumo, closed = (_fastest(runs[k]) for k in ("sumo", "closed"))
        row = dict(net=net, vehicles=n, duration=dur, sumo=sumo, closed=closed,
                   sumo_runs_s=[r.get("loop_s") for r in runs["sumo"]], closed_runs_s=[r.get("loop_s") for r in runs["closed"]])
        if "error" not in sumo and "error" not in closed:
            row.update(overhead=closed["loop_s"] / sumo["loop_s"], overhead_cpu=closed["loop_cpu_s"] / sumo["loop_cpu_s"],
                       overhead_vs_simulation_step=closed["loop_s"] / sumo["simulation_step_s"],
                       # the same closed loop over SUMO's share of it (SumoWorld.step inside the loop): SUMO alone
                       # on these grids gridlocks (no intersection manager; its mean speed is in the table) and a
                       # gridlocked step costs more than a flowing one, which flatters the figure above
                       overhead_vs_sumo_in_loop=closed["loop_s"] / closed["breakdown"]["SumoWorld.step"],
                       closed_mean_speed=closed.get("mean_speed"), sumo_mean_speed=sumo.get("mean_speed"),
                       sumo_us_per_car_step=sumo["us_per_car_step"],
                       sumo_us_per_car_step_cpu=1e6 * sumo["loop_cpu_s"] / sumo["steps"] / n,
                       sumo_world_us_per_car_step=sumo["us_per_car_step_world"])
        rows.append(row)
        _say(f"overhead {n} cars: {row.get('overhead', float('nan')):.2f} (cpu {row.get('overhead_cpu', float('nan')):.2f})")
    return dict(rows=rows)


def fig_rtf(dur: float) -> dict:
    rows = []
    for net, n, label, extra in [("cpm_lab", 20, "default scenario (CPM Lab map, 20 cars)", ()),
                                 ("cpm_lab", 20, "default scenario with its outputs", ("--outputs",)),
                                 ("grid:4x4", 20, "20 cars, grid:4x4", ())]:
        # (without the stage wrappers: the figure is the loop's speed, which nothing here breaks down)
        sumo = worker("sumo", net, n, dur, extra=("--no-instrument",))
        runs = [worker("closed", net, n, dur, extra=(*extra, "--no-instrument")) for _ in range(REPEATS_RTF)]
        closed = _fastest(runs)
        row = dict(label=label, net=net, vehicles=n, duration=dur, sumo=sumo, closed=closed, outputs=bool(extra),
                   closed_runs_s=[r.get("loop_s") for r in runs])
        if "error" not in closed:
            row.update(rtf=closed["sim_s"] / closed["loop_s"], rtf_cpu=closed["sim_s"] / closed["loop_cpu_s"],
                       mean_speed=closed.get("mean_speed"))
        if "error" not in sumo:
            row.update(sumo_rtf=sumo["sim_s"] / sumo["loop_s"], sumo_rtf_cpu=sumo["sim_s"] / sumo["loop_cpu_s"],
                       sumo_mean_speed=sumo.get("mean_speed"))
        rows.append(row)
        _say(f"rtf {label}: {row.get('rtf', float('nan')):.1f} (cpu {row.get('rtf_cpu', float('nan')):.1f})")
    return dict(rows=rows)


def fig_scaling(durations: dict) -> dict:
    rows = []
    for net, n in SCALING:
        r = worker("closed", net, n, durations[n])
        row = dict(net=net, vehicles=n, duration=durations[n], closed=r)
        if "error" not in r:
            row.update(_split(r), start_s=r["start_s"],
                       simulation_step_per_sim_s=r["breakdown"].get("libsumo.simulationStep", 0.0) / r["sim_s"])
        rows.append(row)
        _say(f"scaling {n} cars: {row.get('wall_per_sim_s', float('nan')):.3f} s per simulated s, "
             f"{row.get('maxrss_mb', float('nan')):.0f} MB")
    by = {r["vehicles"]: r for r in rows if "wall_per_sim_s" in r}
    out = dict(rows=rows)
    if 1000 in by and 3000 in by:
        out.update(_ratios(by[1000], by[3000], "ratio_3000_1000"))
    # the same 1000 and 3000 cars with trips of at most TRIP_EDGES edges (scenario key trip_edges):
    # SUMO's per-car step cost follows the route ahead, which grows with the net when destinations
    # are anywhere on it
    trips = {}
    for net, n in SCALING[-2:]:
        r = worker("closed", net, n, durations[n], extra=("--trip-edges", str(TRIP_EDGES)))
        if "error" not in r:
            trips[n] = dict(net=net, vehicles=n, duration=durations[n], trip_edges=TRIP_EDGES, closed=r, **_split(r))
            _say(f"scaling {n} cars, trips of at most {TRIP_EDGES} edges: {trips[n]['wall_per_sim_s']:.3f} s per simulated s")
    out["trips"] = list(trips.values())
    if 1000 in trips and 3000 in trips:
        out.update(_ratios(trips[1000], trips[3000], "trips_ratio_3000_1000"))
    # SUMO alone with the same 1000 and 3000 cars and bounded trips: how SUMO's own step grows at the
    # same density (the part of the loop this code does not write)
    alone = {}
    for net, n in SCALING[-2:]:
        r = worker("sumo", net, n, durations[n], extra=("--trip-edges", str(TRIP_EDGES)))
        if "error" not in r:
            alone[n] = dict(net=net, vehicles=n, duration=durations[n], trip_edges=TRIP_EDGES, sumo=r,
                            wall_per_sim_s=per_sim_s(r), simulation_step_per_sim_s=r["simulation_step_s"] / r["sim_s"],
                            us_per_car_step=r["us_per_car_step"], mean_speed=r.get("mean_speed"))
            _say(f"scaling, SUMO alone, {n} cars, trips of at most {TRIP_EDGES} edges: "
                 f"{alone[n]['wall_per_sim_s']:.3f} s per simulated s")
    out["sumo_alone"] = list(alone.values())
    if 1000 in alone and 3000 in alone:
        out["sumo_alone_ratio_3000_1000"] = alone[3000]["wall_per_sim_s"] / alone[1000]["wall_per_sim_s"]
        out["sumo_alone_step_ratio_3000_1000"] = (alone[3000]["simulation_step_per_sim_s"]
                                                  / alone[1000]["simulation_step_per_sim_s"])
    try:
        out["plot"] = plot_scaling(rows)
    except Exception as exc:  # the figure is still in the JSON
        out["plot_error"] = repr(exc)
    return out


def plot_scaling(rows) -> str:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    ok = [r for r in rows if "wall_per_sim_s" in r]
    n = np.array([r["vehicles"] for r in ok], dtype=float)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    ax.loglog(n, [r["wall_per_sim_s"] for r in ok], "o-", label="closed loop, wall")
    ax.loglog(n, [r["cpu_per_sim_s"] for r in ok], "s--", label="closed loop, CPU")
    ax.loglog(n, [r["sumo_per_sim_s"] for r in ok], "^-", label="of which SUMO (SumoWorld.step)")
    ax.loglog(n, [r["python_per_sim_s"] for r in ok], "v-", label="of which Python stack")
    ref = ok[len(ok) // 2] if ok else None
    if ref:
        ax.loglog(n, ref["wall_per_sim_s"] * n / ref["vehicles"], "k:", lw=1, label="linear")
    ax.axhline(1.0, color="grey", lw=0.8)
    ax.set_xlabel("controlled cars")
    ax.set_ylabel("wall time per simulated second (s)")
    ax.set_title("closed loop scaling")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    bx.semilogx(n, [r["maxrss_mb"] for r in ok], "o-")
    bx.axhline(1500, color="r", lw=0.8, ls="--", label="floor 1.5 GB")
    bx.set_xlabel("controlled cars")
    bx.set_ylabel("peak RSS (MB)")
    bx.set_title("peak memory (one process per size)")
    bx.grid(True, which="both", alpha=0.3)
    bx.legend(fontsize=8)
    fig.tight_layout()
    path = HERE / "scaling.png"
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path.relative_to(ROOT))


#: figure 6: closed loop against SUMO alone at every fleet size, on grids of one density (cars at
#: ~23 % of ``fleet_capacity``, the network growing with the fleet); 10,000 cars only with ``--sizes``
SIZES = {100: "grid:6x6", 1000: "grid:16x16", 3000: "grid:28x28", 10000: "grid:51x51"}
#: the same figure on the netgenerate grid of 3 m blocks (its cars: these sizes)
NETGENERATE_GRID = ["--grid", "--grid.number", "20", "--grid.length", "3", "--default.lanewidth", "0.2",
                    "--default.junctions.radius", "0.4", "--default.speed", "1.2"]
NETGENERATE_SIZES = (100, 1000)
#: figure 7: start-up of a 10,000-lane net (random net with two lanes a road and traffic lights)
NETGENERATE_RAND = ["--rand", "--rand.iterations", "450", "-L", "2", "--tls.guess", "--seed", "1"]


def _netgenerate(name: str, args: list) -> str:
    """A netgenerate net in bench/.nets/ (built once, reused: its file is the cache)."""
    from sumolib import checkBinary

    path = HERE / ".nets" / f"{name}.net.xml"
    if not path.exists():
        path.parent.mkdir(exist_ok=True)
        tmp = path.with_suffix(".tmp.xml")
        subprocess.run([checkBinary("netgenerate"), *args, "-o", str(tmp)], check=True, capture_output=True)
        os.replace(tmp, path)
    return str(path)


def _our_part(r: dict) -> float:
    """The closed loop's wall time less its SUMO share (SumoWorld.step and extend_routes), in us
    per car per simulated second: the part of the loop this code writes."""
    sumo_part = r["breakdown"].get("SumoWorld.step", 0.0) + r["breakdown"].get("SumoWorld.extend_routes", 0.0)
    return 1e6 * (r["loop_s"] - sumo_part) / r["sim_s"] / r["vehicles"]


def _size_row(net: str, n: int, dur: float, label: str, extra=()) -> dict:
    """One row of figure 6. The runs keep their lane geometry (``planning/geometry_cache.py``) in a
    directory of their own: the first closed-loop run starts from none, as a user's first run on
    a net does (its loop time is ``cold_loop_s``), and leaves it for the timed runs, which start
    from it as every later run does.

    Up to 1000 cars, SUMO alone and the closed loop run alternately ``REPEATS_SIZES`` times
    without the stage wrappers (``--no-instrument``: at 100 cars they are ~1 % of the loop), and
    the ratio is of the fastest of each; one more closed-loop run with the wrappers gives the
    breakdown and our part. Above 1000 cars (runs of minutes) one run of each, with the wrappers
    (their calls per simulated second do not grow with the fleet: well under 1 % there)."""
    small = n <= 1000
    plain = ("--no-instrument",) if small else ()
    with tempfile.TemporaryDirectory(prefix="bench_geometry_") as geometry:
        env = {GEOMETRY_CACHE_ENV: geometry}
        cold = worker("closed", net, n, dur, timeout=3600, extra=extra, env=env)
        runs = {"sumo": [], "closed": []}
        for _ in range(REPEATS_SIZES if small else 1):
            for kind in runs:
                runs[kind].append(worker(kind, net, n, dur, timeout=3600, extra=(*extra, *plain), env=env))
        staged = worker("closed", net, n, dur, timeout=3600, extra=extra, env=env) if small else None
    sumo, closed = (_fastest(runs[k]) for k in ("sumo", "closed"))
    staged = staged or closed
    row = dict(label=label, net=net, vehicles=n, duration=dur, sumo=sumo, closed=closed, closed_breakdown=staged,
               cold_loop_s=cold.get("loop_s"), sumo_runs_s=[r.get("loop_s") for r in runs["sumo"]],
               closed_runs_s=[r.get("loop_s") for r in runs["closed"]])
    if not any("error" in r for r in (sumo, closed, staged)):
        row.update(overhead=closed["loop_s"] / sumo["loop_s"], overhead_cpu=closed["loop_cpu_s"] / sumo["loop_cpu_s"],
                   our_us_per_car_s=_our_part(staged), sumo_alone_per_sim_s=per_sim_s(sumo),
                   our_us_per_car_s_cold=_our_part(cold) if "breakdown" in cold else None,
                   closed_per_sim_s=per_sim_s(closed), maxrss_mb=closed["maxrss_mb"], start_s=closed["start_s"],
                   collisions=closed.get("collisions"), limit_violations=closed.get("limit_violations"))
    _say(f"sizes {label} {n} cars: overhead {row.get('overhead', float('nan')):.2f}, "
         f"our part {row.get('our_us_per_car_s', float('nan')):.0f} us per car-s, {row.get('maxrss_mb', float('nan')):.0f} MB")
    return row


def fig_sizes(sizes, dur: dict, real_net: str | None) -> dict:
    """Figure 6: overhead (closed loop / SUMO alone, same net, cars, routes, step) and our part
    alone at each size, on the grids, the netgenerate 3 m grid and (``--real-net``) a real network
    at 1/18. Ratios of our part: per 3.33x cars, at most 3.3x (linear) is the floor."""
    rows = [_size_row(SIZES[n], n, dur[n], "grid") for n in sizes]
    ng = _netgenerate("grid20x20_3m", NETGENERATE_GRID)
    rows += [_size_row(ng, n, dur[n], "netgenerate 20x20, 3 m") for n in NETGENERATE_SIZES if n in sizes]
    if real_net:
        rows.append(_size_row(real_net, 20, dur[100], f"real net at 1/18 ({Path(real_net).name})",
                              extra=("--scale", str(1 / 18))))
    out = dict(rows=rows)
    grid = {r["vehicles"]: r for r in rows if r["label"] == "grid" and "overhead" in r}
    for a, b in ((1000, 3000), (3000, 10000)):
        if a in grid and b in grid:
            out[f"our_part_ratio_{b}_{a}"] = (grid[b]["our_us_per_car_s"] * b) / (grid[a]["our_us_per_car_s"] * a)
            if grid[a].get("our_us_per_car_s_cold") and grid[b].get("our_us_per_car_s_cold"):
                # (the first runs build all their lane geometry in the loop; the timed runs keep only what
                # the cache may hold: MAX_BYTES in planning/geometry_cache.py)
                out[f"our_part_ratio_{b}_{a}_cold"] = (grid[b]["our_us_per_car_s_cold"] * b) / (
                    grid[a]["our_us_per_car_s_cold"] * a)
    return out


def fig_startup() -> dict:
    """Figure 7: start-up (reading the net to the first tick) on the lab map, grid:28x28 with 3000
    cars and a 10,000-lane netgenerate net at lab scale with 20 cars, each the second of two runs
    (the first builds and caches the scaled net)."""
    rand = _netgenerate("rand10k", NETGENERATE_RAND)
    rows = []
    for net, n, label, extra in (("cpm_lab", 20, "CPM Lab map, 20 cars", ()),
                                 ("grid:28x28", 3000, "grid:28x28, 3000 cars", ()),
                                 (rand, 20, "10,000-lane netgenerate net at 1/18, 20 cars", ("--scale", str(1 / 18)))):
        worker("closed", net, n, 0.2, timeout=3600, extra=extra)
        r = worker("closed", net, n, 0.2, timeout=3600, extra=extra)
        rows.append(dict(label=label, net=net, vehicles=n, start_s=r.get("start_s"), error=r.get("error")))
        _say(f"startup {label}: {r.get('start_s', float('nan')):.1f} s")
    return dict(rows=rows)


def fig_hermite() -> dict:
    import bench_hermite

    r = bench_hermite.run()
    _say(f"hermite: {r['evals_per_s'] / 1e6:.1f} M evals/s, {r['speedup']:.0f}x the loop")
    return r


def fig_dds(seconds: float, timeout: float) -> dict:
    """bench_dds.py's controller/farm figures (as JSON through a small driver)."""
    if not (HERE / "bench_dds.py").exists():
        return dict(skipped="bench/bench_dds.py not present")
    code = ("import json, sys; sys.path.insert(0, 'bench'); import bench_dds as b; "
            f"print(json.dumps([b.controller(n, {seconds}, 90 + i) for i, n in enumerate([20, 200])]))")
    try:
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return dict(error=f"timed out after {timeout} s")
    lines = [l for l in p.stdout.splitlines() if l.startswith("[")]
    if p.returncode or not lines:
        return dict(error=(p.stderr or p.stdout)[-3000:])
    rows = json.loads(lines[-1])
    _say("dds: " + ", ".join(f"{r['cars']} cars rtt median {r['lat_median_ms']:.2f} ms" for r in rows))
    return dict(rows=rows)


def fig_env(timeout: float) -> dict:
    """The environment benchmark's own output, when bench/bench_env.py exists."""
    path = HERE / "bench_env.py"
    if not path.exists():
        return dict(skipped="bench/bench_env.py not present")
    try:
        p = subprocess.run([sys.executable, str(path)], capture_output=True, text=True, timeout=timeout, cwd=ROOT)
    except subprocess.TimeoutExpired:
        return dict(error=f"timed out after {timeout} s")
    if p.returncode:
        return dict(error=(p.stderr or p.stdout)[-3000:])
    rows = []
    for line in p.stdout.splitlines():  # "name  env-steps/s  agent-steps/s  ms/step" rows of its table
        parts = line.rsplit(None, 3)
        if len(parts) == 4:
            try:
                rows.append(dict(run=parts[0].strip(), env_steps_per_s=float(parts[1]),
                                 agent_steps_per_s=float(parts[2]), ms_per_step=float(parts[3])))
            except ValueError:
                pass
    _say(f"env: {len(rows)} rows")
    return dict(rows=rows, stdout=p.stdout)


def _say(msg: str) -> None:
    print(f"[{time.strftime('%H:%M:%S')}] {msg}", file=sys.stderr, flush=True)


def _runs(times) -> str:
    return ", ".join(f"{t:.1f}" for t in times or [] if t)


def _f(x, fmt="{:.2f}"):
    return "n/a" if x is None or x != x else fmt.format(x)


def table(res: dict) -> str:
    L = []

    def row(fig, what, value, floor="", ok=None):
        mark = "" if ok is None else ("yes" if ok else "NO")
        L.append(f"| {fig} | {what} | {value} | {floor} | {mark} |")

    L.append("| # | figure | measured (wall; CPU) | floor | met |")
    L.append("|---|---|---|---|---|")
    for r in res.get("overhead", {}).get("rows", []):
        n = r["vehicles"]
        if "overhead" not in r:
            row(1, f"overhead {n} cars ({r['net']})", "error")
            continue
        row(1, f"overhead over SUMO, {n} cars, {r['net']}, {r['duration']:.0f} s",
            f"{r['overhead']:.2f}; {r['overhead_cpu']:.2f}", "<= 1.5" if n == 1000 else "<= 2.0",
            r["overhead"] <= (1.5 if n == 1000 else 2.0))
        row(1, f"  closed loop / SUMO alone wall (s), fastest of {len(r.get('closed_runs_s', [1]))} "
               f"[all runs]; mean speed closed / SUMO alone (m/s)",
            f"{r['closed']['loop_s']:.1f} / {r['sumo']['loop_s']:.1f} "
            f"[{_runs(r.get('closed_runs_s'))} / {_runs(r.get('sumo_runs_s'))}]; "
            f"{_f(r.get('closed_mean_speed'))} / {_f(r.get('sumo_mean_speed'))}")
        if "overhead_vs_sumo_in_loop" in r:
            row(1, "  closed loop / its own SUMO share (SumoWorld.step in the loop, traffic flowing)",
                f"{r['overhead_vs_sumo_in_loop']:.2f}")
        row(1, f"  SUMO alone, us per car per 0.1 s step (simulationStep; + state arrays)",
            f"{r['sumo_us_per_car_step']:.1f}; {r['sumo_world_us_per_car_step']:.1f} (CPU {r['sumo_us_per_car_step_cpu']:.1f})",
            "")
    for r in res.get("rtf", {}).get("rows", []):
        if "rtf" not in r:
            row(2, f"RTF {r['label']}", "error")
            continue
        default = r["net"] == "cpm_lab"
        each = ", ".join("{:.1f}".format(r["duration"] / t) for t in r.get("closed_runs_s", []) if t)
        row(2, f"RTF {r['label']}, {r['duration']:.0f} s (fastest of {len(r.get('closed_runs_s', [1]))}; "
               f"all runs' RTF)", f"{r['rtf']:.1f}; {r['rtf_cpu']:.1f} ({each})",
            ">= 100" if default else "", (r["rtf"] >= 100) if default else None)
        if "sumo_rtf" in r:
            row(2, f"  SUMO alone RTF (mean speed closed {_f(r.get('mean_speed'))}, SUMO {_f(r.get('sumo_mean_speed'))} m/s)",
                f"{r['sumo_rtf']:.0f}; {r['sumo_rtf_cpu']:.0f}")
    sc = res.get("scaling", {})
    for r in sc.get("rows", []):
        if "wall_per_sim_s" not in r:
            row(3, f"{r['vehicles']} cars", "error")
            continue
        n = r["vehicles"]
        row(3, f"{n} cars ({r['net']}, {r['duration']:.0f} s): s per simulated s [SUMO + Python]; peak RSS",
            f"{r['wall_per_sim_s']:.3f}; {r['cpu_per_sim_s']:.3f} [{r['sumo_per_sim_s']:.3f} + {r['python_per_sim_s']:.3f}]; "
            f"{r['maxrss_mb']:.0f} MB", "< 1500 MB" if n == 3000 else "", (r["maxrss_mb"] < 1500) if n == 3000 else None)
    if "ratio_3000_1000" in sc:
        row(3, "3000 / 1000 cars time per simulated s (SUMO part; Python part)",
            f"{sc['ratio_3000_1000']:.2f}; {sc['ratio_3000_1000_cpu']:.2f} "
            f"({sc['ratio_3000_1000_sumo']:.2f}; {sc['ratio_3000_1000_python']:.2f})", "<= 3.3",
            sc["ratio_3000_1000"] <= 3.3)
    for r in sc.get("trips", []):
        row(3, f"  {r['vehicles']} cars, trips of at most {r['trip_edges']} edges: s per simulated s [SUMO + Python]",
            f"{r['wall_per_sim_s']:.3f}; {r['cpu_per_sim_s']:.3f} [{r['sumo_per_sim_s']:.3f} + {r['python_per_sim_s']:.3f}]")
    if "trips_ratio_3000_1000" in sc:
        row(3, f"  3000 / 1000 cars, trips of at most {TRIP_EDGES} edges (SUMO part; Python part)",
            f"{sc['trips_ratio_3000_1000']:.2f}; {sc['trips_ratio_3000_1000_cpu']:.2f} "
            f"({sc['trips_ratio_3000_1000_sumo']:.2f}; {sc['trips_ratio_3000_1000_python']:.2f})")
    for r in sc.get("sumo_alone", []):
        row(3, f"  SUMO alone, {r['vehicles']} cars, trips of at most {r['trip_edges']} edges: s per simulated s; "
               f"us per car-step (simulationStep); mean speed", f"{r['wall_per_sim_s']:.3f}; {r['us_per_car_step']:.1f}; "
               f"{_f(r.get('mean_speed'))} m/s")
    if "sumo_alone_ratio_3000_1000" in sc:
        row(3, f"  SUMO alone 3000 / 1000 cars, trips of at most {TRIP_EDGES} edges (simulationStep alone)",
            f"{sc['sumo_alone_ratio_3000_1000']:.2f} ({sc['sumo_alone_step_ratio_3000_1000']:.2f})")
    sz = res.get("sizes", {})
    for r in sz.get("rows", []):
        n = r["vehicles"]
        if "overhead" not in r:
            row(6, f"{r['label']}, {n} cars", "error")
            continue
        floor = "<= 1.5" if n == 1000 else "<= 2.0"
        limit = 1.5 if floor == "<= 1.5" else 2.0
        cold = r.get("cold_loop_s")
        row(6, f"overhead over SUMO alone, {r['label']} ({r['net'].rsplit('/', 1)[-1]}), {n} cars, {r['duration']:.0f} s; "
               f"our part (us per car per simulated s); peak RSS; the first run's loop (no lane geometry kept) over SUMO alone",
            f"{r['overhead']:.2f}; {r['overhead_cpu']:.2f}; {r['our_us_per_car_s']:.0f} us; {r['maxrss_mb']:.0f} MB; "
            + (f"{cold / r['sumo']['loop_s']:.2f}" if cold else "-"),
            floor + (", < 4 GB" if n == 10000 else ""), r["overhead"] <= limit and (n != 10000 or r["maxrss_mb"] < 4096))
    for key in ("our_part_ratio_3000_1000", "our_part_ratio_10000_3000"):
        if key in sz:
            cold = sz.get(f"{key}_cold")
            row(6, f"our part, {key.split('_')[3]} / {key.split('_')[4]} cars (grids); the same of the first runs "
                   f"(all lane geometry built in the loop)", f"{sz[key]:.2f}; " + (f"{cold:.2f}" if cold else "-"),
                "<= 3.3", sz[key] <= 3.3)
    for r in res.get("startup", {}).get("rows", []):
        row(7, f"start-up, {r['label']} (s)", _f(r.get("start_s"), "{:.1f}"))
    h = res.get("hermite")
    if h and "evals_per_s" in h:
        row(4, "Hermite p, v, a, curvature, 1e6 queries (M evals/s)",
            f"{h['evals_per_s'] / 1e6:.1f}; {h['evals_per_cpu_s'] / 1e6:.1f}", ">= 10", h["evals_per_s"] >= 10e6)
        row(4, "  per-point Python loop (M evals/s, timed on 1e4)",
            f"{h['loop_evals_per_s'] / 1e6:.3f}; {h['loop_evals_per_cpu_s'] / 1e6:.3f}")
        row(4, "  vectorized / loop", f"{h['speedup']:.0f}x; {h['speedup_cpu']:.0f}x", ">= 50x", h["speedup"] >= 50)
    d = res.get("dds", {})
    for r in d.get("rows", []):
        row(5, f"DDS {r['cars']} cars: rtt median / p99 (ms), state loss",
            f"{r['lat_median_ms']:.2f} / {r['lat_p99_ms']:.2f}, {100 * r['state_loss']:.2f} %")
    if "error" in d or "skipped" in d:
        row(5, "DDS", d.get("error", d.get("skipped", ""))[-120:].replace("\n", " ").replace("|", "/"))
    e = res.get("env", {})
    for r in e.get("rows", []):
        row(5, f"env: {r['run']} (env steps/s; agent-steps/s)", f"{r['env_steps_per_s']:.1f}; {r['agent_steps_per_s']:.0f}")
    if "error" in e or "skipped" in e:
        row(5, "env (bench_env.py)", e.get("error", e.get("skipped", ""))[-160:].replace("\n", " ").replace("|", "/"))
    return "\n".join(L)


def git_state() -> dict:
    def g(*a):
        try:
            return subprocess.run(["git", *a], capture_output=True, text=True, cwd=ROOT).stdout.strip()
        except OSError:
            return ""

    return dict(commit=g("rev-parse", "HEAD"), dirty=g("status", "--short", "--untracked-files=no").splitlines())


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short simulated durations (smoke test)")
    ap.add_argument("--only", nargs="+", choices=["overhead", "rtf", "scaling", "hermite", "dds", "env", "sizes",
                                                  "startup"])
    ap.add_argument("--sizes", nargs="+", type=int, choices=sorted(SIZES), default=[100, 1000, 3000],
                    help="fleet sizes of figure 6 (10000 takes about half an hour on 2 cores)")
    ap.add_argument("--real-net", default=None,
                    help="a real network (.net.xml or .sumocfg, e.g. RESCO's cologne8.sumocfg) for figure 6 at 1/18")
    ap.add_argument("--out", default=str(HERE / "results.json"))
    a = ap.parse_args(argv)
    q = 0.1 if a.quick else 1.0
    todo = a.only or ["hermite", "overhead", "rtf", "scaling", "dds", "env", "sizes", "startup"]
    t0 = time.perf_counter()
    res: dict = dict(started=time.strftime("%Y-%m-%d %H:%M:%S"), python=platform.python_version(),
                     machine=platform.machine(), cpus=os.cpu_count(), load_at_start=os.getloadavg(), git=git_state(),
                     floors=FLOORS, quick=a.quick)
    sys.path.insert(0, str(HERE))
    for name in todo:
        t = time.perf_counter()
        la = load()
        try:
            if name == "hermite":
                res[name] = fig_hermite()
            elif name == "overhead":
                res[name] = fig_overhead(60.0 * q)
            elif name == "rtf":
                res[name] = fig_rtf(60.0 * q)
            elif name == "scaling":
                res[name] = fig_scaling({10: 20.0 * q, 100: 20.0 * q, 1000: 10.0 * q, 3000: 10.0 * q})
            elif name == "dds":
                res[name] = fig_dds(3.0 if a.quick else 10.0, timeout=180)
            elif name == "env":
                res[name] = fig_env(timeout=240)
            elif name == "sizes":
                res[name] = fig_sizes(a.sizes, {100: 60.0 * q, 1000: 20.0 * q, 3000: 10.0 * q, 10000: 5.0 * q},
                                      a.real_net)
            elif name == "startup":
                res[name] = fig_startup()
        except Exception as exc:  # one broken figure must not lose the others
            res[name] = dict(error=repr(exc))
        res[name]["bench_wall_s"] = time.perf_counter() - t
        res[name]["load_before"], res[name]["load_after"] = la, load()
        Path(a.out).write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    res["total_wall_s"] = time.perf_counter() - t0
    res["table"] = table(res)
    Path(a.out).write_text(json.dumps(res, indent=1, default=str), encoding="utf-8")
    print(res["table"])
    print(f"\ntotal {res['total_wall_s']:.0f} s; load average at start {res['load_at_start'][0]:.1f} "
          f"on {os.cpu_count()} CPUs; results in {Path(a.out).relative_to(ROOT) if Path(a.out).is_relative_to(ROOT) else a.out}")
    return res


if __name__ == "__main__":
    main()
