"""One measurement in its own process (libsumo runs one simulation per process).

    python bench/worker.py closed --net grid:16x16 --vehicles 1000 --duration 60
    python bench/worker.py sumo   --net grid:16x16 --vehicles 1000 --duration 60
    python bench/worker.py closed ... --profile bench/profile_1000.html   # pyinstrument

Prints one JSON object as the last stdout line: start and loop wall times,
simulated seconds, peak RSS of this process (``ru_maxrss``, so memory is
per size), and a breakdown of the loop's wall time by stage. The breakdown
comes from wrapping a few methods with a perf_counter accumulator (a few
hundred calls per simulated second whatever the fleet: about 1 % of the loop
at 100 cars, less above; ``--no-instrument`` leaves them out); it is not a
profiler, it only says how the loop splits between SUMO and the rest.

``closed``: :class:`cpm_traffic.sim.runner.FleetRunner` without outputs
(``out_dir=None``): SUMO + agent + trajectories + command stack + 50 Hz
dynamics + collision checks. Timed: ``step(ticks)`` for ``duration``. With
``--outputs`` the run writes what the CLI's run writes (commands, states, events),
and the timing ends after the recorder's last flush.

``sumo``: SUMO alone, as the closed loop drives it: the same
:class:`~cpm_traffic.traffic.world.SumoWorld` (net, lab vehicle type, seed, step
length, action step = trajectory period), the same cars and random routes
(``add_controlled`` with the same seed), the agent's lane speed limits
(``LaneFollowingAgent.setup``, outside the timing, so SUMO drives the same traffic),
actions aligned to the period, cars released (``hold(ids, False)``); then ``world.step()`` for ``duration`` with
``extend_routes`` every simulated second, exactly what the runner does
with SUMO. ``simulation_step_s`` is the part spent inside libsumo's
``simulationStep`` (C++ only, no Python state arrays).
"""

from __future__ import annotations

import argparse
import functools
import inspect
import json
import resource
import shutil
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

TIMES: dict[str, float] = defaultdict(float)
CPU: dict[str, float] = defaultdict(float)  # --cpu-breakdown: the same stages in CPU time (process_time)
CALLS: dict[str, int] = defaultdict(int)
CPU_BREAKDOWN = False  # (process_time costs ~1.5 us a call, 2-3 % of the 20-car loop: only when asked)


def _timed(name, fn):
    @functools.wraps(fn)
    def wrapper(*a, **k):
        t = time.perf_counter()
        c = time.process_time() if CPU_BREAKDOWN else 0.0
        try:
            return fn(*a, **k)
        finally:
            TIMES[name] += time.perf_counter() - t
            if CPU_BREAKDOWN:
                CPU[name] += time.process_time() - c
            CALLS[name] += 1

    return wrapper


def _wrap(owner, attr, name=None):
    fn = getattr(owner, attr, None)
    if not callable(fn):
        return
    w = _timed(name or f"{getattr(owner, '__name__', owner)}.{attr}", fn)
    if isinstance(inspect.getattr_static(owner, attr), staticmethod):
        w = staticmethod(w)
    setattr(owner, attr, w)


def instrument(closed: bool) -> None:
    """Accumulate wall time of the loop's stages (the names are the keys of ``breakdown``)."""
    import libsumo

    from cpm_traffic.traffic import world as routing

    _wrap(libsumo, "simulationStep", "libsumo.simulationStep")
    _wrap(routing.SumoWorld, "step")
    _wrap(routing.SumoWorld, "extend_routes")
    _wrap(routing.SumoWorld, "_arrays")
    if not closed:
        return
    from cpm_traffic.traffic import intersection_manager as intersections
    from cpm_traffic.sim import runner, safety
    from cpm_traffic.vehicle import fleet as vehicle_sim
    from cpm_traffic.planning import lane_following
    from cpm_traffic.trajectory import shaping

    _wrap(intersections.IntersectionManager, "step")
    _wrap(lane_following.LaneFollowingAgent, "plan")
    _wrap(lane_following.LaneFollowingAgent, "before_step")
    _wrap(shaping.PlanBuffer, "append")
    _wrap(vehicle_sim.SimulatedFleet, "tick")
    _wrap(vehicle_sim.SimulatedFleet, "send_trajectories")
    for m in ("_sumo_step", "_send", "_check_collisions", "_check_message"):
        _wrap(runner.FleetRunner, m)
    _wrap(safety.SafetyMonitor, "record_background")


def maxrss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # KiB on Linux


def scenario(a):
    from cpm_traffic.sim.scenario import Scenario

    return Scenario(network=a.net, vehicles=a.vehicles, duration=a.duration, seed=a.seed, record_states=a.outputs,
                    trip_edges=a.trip_edges, scale=a.scale)


def run_closed(a) -> dict:
    from cpm_traffic.vehicle.dynamics import DT_NS
    from cpm_traffic.sim.runner import FleetRunner

    sc = scenario(a)
    ticks = int(round(sc.duration * 1e9 / DT_NS))
    t0 = time.perf_counter()
    out_dir = tempfile.mkdtemp(prefix="bench_run_") if a.outputs else None
    r = FleetRunner(sc, out_dir, progress=False)
    r.start()
    t1 = time.perf_counter()
    c1 = time.process_time()
    TIMES.clear(), CPU.clear(), CALLS.clear()
    prof = None
    if a.profile:
        from pyinstrument import Profiler

        prof = Profiler(interval=0.001)
        prof.start()
    per_s = int(round(1e9 / DT_NS))  # ticks per simulated second
    per_second, sumo_per_second, done = [], [], 0
    while done < ticks:  # one simulated second at a time: the start's transient is visible in the JSON
        w, s0, n = time.perf_counter(), TIMES.get("SumoWorld.step", 0.0), min(per_s, ticks - done)
        r.step(n)
        done += n
        per_second.append(time.perf_counter() - w)
        sumo_per_second.append(TIMES.get("SumoWorld.step", 0.0) - s0)
    if r.recorder is not None:  # what the loop recorded reaches its files inside the timing
        r.recorder.flush()
    if prof is not None:
        prof.stop()
    t2 = time.perf_counter()
    c2 = time.process_time()
    loop = dict(TIMES)
    loop_cpu = dict(CPU)
    calls = dict(CALLS)
    res = r.finish()
    if out_dir is not None:
        shutil.rmtree(out_dir, ignore_errors=True)
    s = res.summary
    out = dict(kind="closed", net=a.net, vehicles=sc.vehicles, duration=sc.duration, start_s=t1 - t0, loop_s=t2 - t1,
               loop_cpu_s=c2 - c1, sim_s=(r.fleet.t_ns - r.t0_ns) / 1e9, maxrss_mb=maxrss_mb(), breakdown=loop, breakdown_cpu=loop_cpu or None, calls=calls,
               collisions=s.get("collisions"), deactivations=s.get("deactivations"),
               limit_violations=s.get("limit_violations"), mean_speed=_mean_speed(r),
               wall_per_sim_second=per_second, sumo_per_sim_second=sumo_per_second)
    if prof is not None:
        Path(a.profile).parent.mkdir(parents=True, exist_ok=True)
        Path(a.profile).write_text(prof.output_html(), encoding="utf-8")
        out["profile_html"] = str(a.profile)
        out["profile_top"] = top_functions(prof.last_session, loop_s=t2 - t1)
        Path(a.profile).with_suffix(".txt").write_text(
            prof.output_text(unicode=False, color=False, show_all=False), encoding="utf-8")
    return out


def _mean_speed(r) -> float | None:
    try:
        import numpy as np

        return float(np.nanmean(r.fleet.dynamics.v))
    except Exception:
        return None


def top_functions(session, loop_s: float, n: int = 25) -> list[dict]:
    """Self time per function (file:function) from a pyinstrument session, largest first."""
    from pyinstrument.session import Session  # noqa: F401

    self_t: dict[str, float] = defaultdict(float)
    incl_t: dict[str, float] = defaultdict(float)
    root = session.root_frame()

    def walk(frame, stack):
        key = f"{_short(frame.file_path)}:{frame.function}"
        kids = [c for c in frame.children if c.function != "[self]"]  # pyinstrument's synthetic self-time frames
        self_t[key] += frame.time - sum(c.time for c in kids)
        if key not in stack:  # inclusive time without double counting recursion
            incl_t[key] += frame.time
        for c in kids:
            walk(c, stack | {key})

    walk(root, frozenset())
    total = root.time or 1.0
    rows = sorted(self_t.items(), key=lambda kv: -kv[1])[:n]
    return [dict(function=k, self_s=v, self_share=v / total, inclusive_s=incl_t[k], inclusive_share=incl_t[k] / total)
            for k, v in rows]


def _short(path) -> str:
    if not path:
        return "<native>"
    p = str(path)
    for marker in ("/cpm_traffic/", "/site-packages/", "/lib/python"):
        if marker in p:
            return (marker.strip("/") + "/" if marker == "/cpm_traffic/" else "") + p.split(marker, 1)[1]
    return p


def run_sumo(a) -> dict:
    import libsumo

    from cpm_traffic.network import resolve_network
    from cpm_traffic.planning.agent import PlannerConfig
    from cpm_traffic.planning.lane_following import LaneFollowingAgent
    from cpm_traffic.traffic.world import SumoWorld, VehicleType

    sc = scenario(a)
    t0 = time.perf_counter()
    net = resolve_network(sc.network_path, scale=sc.scale)
    world = SumoWorld(net, step_s=sc.step_length, action_step_s=sc.trajectory_period, seed=sc.seed,
                      controlled_type=VehicleType(max_speed=sc.max_speed), trip_edges=sc.trip_edges)
    ids = world.add_controlled(sc.vehicles)
    lane_limits = True
    try:  # the agent's lane speed limits, so SUMO drives the traffic the closed loop drives
        LaneFollowingAgent().setup(world, PlannerConfig(period_ns=int(sc.trajectory_period * 1e9),
                                                        lead_ns=int(sc.lead * 1e9), lateral_accel=sc.lateral_accel))
    except Exception as exc:  # planner under edit: measure SUMO without them, and say so
        lane_limits = f"failed: {exc!r}"
    period_steps = round(sc.trajectory_period / sc.step_length)
    while round(world.time_s / sc.step_length) % period_steps:
        world.step()
    world.align_actions(world.controlled, sc.trajectory_period)
    world.hold(ids, False)  # add_vehicles leaves them at speed 0; the runner releases them like this
    steps = int(round(sc.duration / sc.step_length))
    per_s = round(1.0 / sc.step_length)
    t1 = time.perf_counter()
    c1 = time.process_time()
    TIMES.clear(), CPU.clear(), CALLS.clear()
    per_second = []
    for k in range(1, steps + 1):
        world.step()
        if k % per_s == 0:
            world.extend_routes(ids)
            per_second.append(time.process_time())
    t2 = time.perf_counter()
    c2 = time.process_time()
    loop = dict(TIMES)
    speeds = [libsumo.vehicle.getSpeed(v) for v in ids]
    world.close()
    sim = loop.get("libsumo.simulationStep", float("nan"))
    return dict(kind="sumo", net=a.net, vehicles=sc.vehicles, duration=sc.duration, start_s=t1 - t0, loop_s=t2 - t1,
                loop_cpu_s=c2 - c1, cpu_per_sim_second=[b - a for a, b in zip([c1] + per_second, per_second)],
                sim_s=steps * sc.step_length, steps=steps, maxrss_mb=maxrss_mb(), breakdown=loop, calls=dict(CALLS),
                simulation_step_s=sim, lane_limits=lane_limits,
                us_per_car_step=1e6 * sim / steps / max(sc.vehicles, 1),
                us_per_car_step_world=1e6 * (t2 - t1) / steps / max(sc.vehicles, 1),
                mean_speed=sum(speeds) / max(len(speeds), 1))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("kind", choices=["closed", "sumo"])
    p.add_argument("--net", default="grid:6x6")
    p.add_argument("--vehicles", type=int, default=100)
    p.add_argument("--duration", type=float, default=60.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--profile", default=None, help="pyinstrument HTML output (closed loop only)")
    p.add_argument("--trip-edges", type=int, default=None,
                   help="random destinations at most this many edges away (the scenario key trip_edges; default anywhere)")
    p.add_argument("--outputs", action="store_true", help="closed loop with its outputs (CSVs in a temporary folder)")
    p.add_argument("--scale", type=float, default=1.0, help="the scenario key scale (1/18: 0.0556)")
    p.add_argument("--no-instrument", action="store_true", help="no stage breakdown wrappers")
    p.add_argument("--cpu-breakdown", action="store_true", help="the breakdown in CPU time too (breakdown_cpu)")
    a = p.parse_args(argv)
    global CPU_BREAKDOWN
    CPU_BREAKDOWN = a.cpu_breakdown
    if not a.no_instrument:
        instrument(a.kind == "closed")
    out = run_closed(a) if a.kind == "closed" else run_sumo(a)
    print(json.dumps(out), flush=True)


if __name__ == "__main__":
    main()
