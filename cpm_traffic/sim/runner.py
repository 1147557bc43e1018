"""The closed-loop fleet scenario: SUMO -> agents -> trajectories -> cars -> records.

Time runs in 20 ms car ticks. SUMO steps every ``step_length`` and is kept
``lead`` ahead of the cars, so its vehicles show where the cars will be.
Every ``trajectory_period`` the agent turns SUMO's state into one new point
per car, and each car is sent its newest past point plus all planned
points (at most 100), which lead the car by at least 1 s. The cars run the
command stack and the simulated dynamics (or, over DDS, are real); their
true poses are checked for collisions against each other and against
SUMO's background vehicles as they were at the cars' time.

A controlled car that leaves trajectory mode (deactivated, stopped) is held
still in SUMO, so the traffic behind it queues instead of driving into it.
"""

from __future__ import annotations

import importlib
import json
import logging
import os
import signal
import sys
import time
from collections import deque
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cpm_traffic.sim import report as report_mod
import libsumo

from cpm_traffic.vehicle import messages as m_
from cpm_traffic.sim.collisions import find_overlaps
from cpm_traffic.traffic.intersections import IntersectionManager
from cpm_traffic.vehicle.command_stack import MODE_NAMES, Deactivation, Mode, StackConfig
from cpm_traffic.vehicle.dynamics import DT_NS
from cpm_traffic.trajectory.checks import segment_maxima
from cpm_traffic.network import NetworkSpec, check_capacity, resolve_network
from cpm_traffic.trajectory.shaping import JOINT_KNOTS, PlanBuffer
from cpm_traffic.planning.agent import Agent, PlannerConfig
from cpm_traffic.vehicle.positioning import NOISELESS, PositioningConfig
from cpm_traffic.sim.recorder import EVENT_TELEPORT, Recorder
from cpm_traffic.traffic.world import BACKGROUND_TYPE, CONTROLLED_TYPE, SumoWorld, VehicleType
from cpm_traffic.sim.scenario import Scenario, ScenarioError
from cpm_traffic.vehicle.fleet import SimulatedFleet

_TRAJECTORY = int(Mode.TRAJECTORY)  #: (a plain int: comparing an array with the enum member costs more)

log = logging.getLogger(__name__)
S_NS = 1_000_000_000
STOP_MARGIN = 0.05  #: m around a stopped car that a planned box must not reach
RESUME_AFTER_NS = 2 * S_NS  #: a held car that stood still this long drives on
#: cars out of trajectory mode for these reasons are resumed: not deactivated, or a segment beyond a limit
MOVE_TOLERANCE = 0.10  #: m; a twin put back farther from its car than this is put back again, its car stays held
MAX_RESUMES = 1  #: a car deactivated again after this many resumes stays held
RESUMABLE = (int(Deactivation.NONE), int(Deactivation.CURVATURE_LIMIT), int(Deactivation.ACCELERATION_LIMIT))
STOP_CURVATURE = 1.7  #: 1/m; a port is a place to stand only where the path around the car is straighter


def _ns(seconds: float) -> int:
    return int(round(seconds * S_NS))


def load_agent(spec: str, search: tuple[Path, ...] = ()) -> Agent:
    """The default agent, or ``module:Class`` naming an :class:`Agent` subclass.

    The module is looked for on ``sys.path``, then in ``search`` (the scenario
    file's folder and its parent) and the working directory.
    """
    if spec == "default":
        return Agent()
    if ":" not in spec:
        raise ScenarioError(f"agent {spec!r} must be 'default' or 'module:Class'")
    module, _, name = spec.partition(":")
    extra = [str(p) for p in (*search, Path.cwd()) if str(p) not in sys.path]
    sys.path[len(sys.path):] = extra
    try:
        cls = getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"agent {spec!r} cannot be loaded: {exc}") from None
    finally:
        for p in extra:
            sys.path.remove(p)
    agent = cls()
    if not isinstance(agent, Agent):
        raise ScenarioError(f"agent {spec!r} is not a cpm_traffic.planner.Agent")
    return agent


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    violations: list[str]

    @property
    def ok(self) -> bool:
        return not self.violations


class FleetRunner:
    """Runs one scenario; see the module docstring for the loop."""

    def __init__(self, scenario: Scenario, out_dir: str | Path | None = None, *, agent: Agent | None = None,
                 progress: bool | None = None, workdir: Path | None = None):
        self.scenario = sc = scenario
        self.out_dir = Path(out_dir) if out_dir is not None else None
        base = Path(sc.base_dir).resolve()
        self.agent = agent or load_agent(sc.agent, (base, base.parent))
        self.progress = sys.stderr.isatty() and not os.environ.get("CI") if progress is None else progress
        self.planner = PlannerConfig(period_ns=_ns(sc.trajectory_period), lead_ns=_ns(sc.lead),
                                     lateral_accel=sc.lateral_accel)
        self.step_ns = _ns(sc.step_length)
        self.net: NetworkSpec = resolve_network(sc.network_path, scale=sc.scale, workdir=workdir,
                                                demand=sc.demand)
        check_capacity(self.net, sc.vehicles + sc.background)
        self.stats = dict(collisions=0, background_collisions=0, sumo_collisions=0, limit_violations=0,
                          emergency_stops=0, resumed=0, resume_failed=0, sumo_events={},
                          deactivations=0, rejected=0, max_curvature=0.0, max_acceleration=0.0,
                          min_lead_ms=float("inf"), min_spacing_ms=float("inf"), max_spacing_ms=0.0,
                          tracking_error_sum=0.0, tracking_error_n=0, tracking_error_max=0.0)
        self._interrupted = False
        self._reported: set = set()  # (row, segment start) of the limit violations reported

    # --- set-up --------------------------------------------------------------------

    def _start(self):
        sc = self.scenario
        vtype = VehicleType(max_speed=sc.max_speed)
        self.world = SumoWorld(self.net, step_s=sc.step_length, action_step_s=sc.trajectory_period, seed=sc.seed,
                               controlled_type=vtype, time_to_teleport=sc.time_to_teleport, trip_edges=sc.trip_edges)
        routes = None if sc.routes == "random" else sc.routes
        self.sumo_ids = self.world.add_controlled(sc.vehicles, routes=routes)
        if sc.background:
            self.world.add_background(sc.background)
        self.agent.setup(self.world, self.planner)
        # the route tables for detours and extensions now, with the lane speed limits just set
        self.world.prepare_routes((CONTROLLED_TYPE, BACKGROUND_TYPE) if sc.background else (CONTROLLED_TYPE,))
        # Align SUMO to the trajectory grid, holding the cars still.
        self.world.hold(self.sumo_ids)
        period_steps = self.planner.period_ns // self.step_ns
        while _ns(self.world.time_s) % self.planner.period_ns:
            self.world.step()
        self.t0_ns = _ns(self.world.time_s)
        self.world.align_actions(self.world.controlled + self.world.background, sc.trajectory_period)
        self.vehicle_ids = np.arange(sc.vehicles, dtype=np.int64)
        # SUMO runs one period beyond the lead: the newest point may still be revised (PlanBuffer).
        self.sumo_lead_ns = self.planner.lead_ns + self.planner.period_ns
        self.plan = PlanBuffer(sc.vehicles, capacity=int(self.sumo_lead_ns // self.planner.period_ns) + 4)
        first = self.agent.plan(self.world.controlled_state)
        self.plan.append(self.t0_ns, first)
        yaw = self.agent.heading(self.world.controlled_state)  # standing cars: the path's heading
        if sc.transport == "dds":  # DDS cars (spawned simulated ones, or real ones placed by hand) at these poses
            from cpm_traffic.dds.link import make_fleet_link

            self.fleet = make_fleet_link(sc, self.vehicle_ids, (first[:, 0], first[:, 1], yaw), self.t0_ns)
        else:
            pos = PositioningConfig() if sc.positioning_noise else NOISELESS
            self.fleet = SimulatedFleet(self.vehicle_ids, seed=sc.seed, positioning=pos, t0_ns=self.t0_ns)
        self.fleet.place(self.vehicle_ids, first[:, 0], first[:, 1], yaw)
        # SUMO runs `lead` ahead: plan standing points over the lead, then release.
        self.bg_history: deque = deque(maxlen=int(self.sumo_lead_ns // self.step_ns) + 1)
        self._record_bg()
        for k in range(int(self.sumo_lead_ns // self.step_ns)):
            self.world.step()
            self._record_bg()
            if (k + 1) % period_steps == 0:
                self.plan.append(_ns(self.world.time_s), self.agent.plan(self.world.controlled_state))
        self.world.hold(self.sumo_ids, False)
        self.world.hold(self.world.background, False)  # insertion held them too
        self.held = np.zeros(sc.vehicles, dtype=bool)
        self.standing_since = np.full(sc.vehicles, -1, dtype=np.int64)  # held cars: when they stood still
        self.no_resume = np.zeros(sc.vehicles, dtype=bool)  # unreachable or gone from SUMO: stays held
        self.replaced = np.zeros(sc.vehicles, dtype=bool)  # a car that stays held: its twin put back once
        self.settle_at = np.full(sc.vehicles, -1, dtype=np.int64)  # resuming: when its twin was put back
        self.resumes = np.zeros(sc.vehicles, dtype=np.int64)
        self._moving: dict = {}  # twins put back this step: row -> ((lane, pos) before, asked front x, y)
        self.resume_held = True  #: (off where cars are held on purpose: the env's low action mode)
        self._row_of = {v: k for k, v in enumerate(self.sumo_ids)}
        # Lab-scale junctions tiled end to end gridlock under SUMO's own right of way; the
        # intersection manager reserves space first come, first served (as the lab's central
        # routing does). It handles single-lane edges, which the lab map and grids have.
        self.intersections = None
        use = sc.intersection_manager
        if use == "auto":
            use = all(libsumo.edge.getLaneNumber(e) == 1 for e in self.world.edges)
        if use:
            geometry = getattr(self.agent, "geometry", None)
            slack = None if geometry is None else {l: geometry.lane_deviation(l) for l in geometry.lanes}
            self.intersections = IntersectionManager(stop_ok=self._stop_ok, slack=slack)
            self.intersections.step(self.world)
        self.last_pairs: set = set()

    def _stop_ok(self, incoming: str, port: str) -> bool:
        """Can a car that stands with its front at the end of ``port`` start again within the
        curvature limit? A start from rest curves up to ~1.5 x its path (the first segment is a
        few millimetres long), so the path around the standing car's centre must be straight-ish."""
        geometry = getattr(self.agent, "geometry", None)
        if geometry is None:
            return True
        length = geometry.lengths.get(port, 0.0)
        half = self.world.controlled_type.length / 2
        after = [n for n in geometry.successors.get(port, [])] or [None]
        k = max(geometry.window_curvature((None, incoming, port, n, None), length - half - 0.03, length - half + 0.2)
                for n in after)
        return k < STOP_CURVATURE

    def _record_bg(self):
        """Background vehicles' centres (SUMO reports front bumpers) at SUMO's time."""
        b = self.world.background_state
        yaw = b.yaw
        half = self.world.controlled_type.length / 2
        self.bg_history.append((b.x - half * np.cos(yaw), b.y - half * np.sin(yaw), yaw.copy()))

    # --- the loop ------------------------------------------------------------------

    def start(self) -> None:
        """Start SUMO, insert the cars and open the outputs (``run`` calls it)."""
        self._wall0 = time.perf_counter()
        try:
            self._start()
        except BaseException:
            if getattr(self, "world", None) is not None:
                self.world.close()  # bad input must not leave the process's one SUMO running
            raise
        self.recorder = None
        if self.out_dir is not None:
            self.recorder = Recorder(self.out_dir, mode_names=MODE_NAMES)
            self.recorder.write_metadata(self._metadata())

    def step(self, ticks: int = 1) -> None:
        """Advance the closed loop by ``ticks`` car ticks (20 ms each)."""
        for _ in range(ticks):
            self._tick(self.recorder)

    def finish(self) -> RunResult:
        """Close SUMO and the outputs; summarize (from the CSVs when there are outputs)."""
        wall = time.perf_counter() - self._wall0
        sim_s = (self.fleet.t_ns - self.t0_ns) / S_NS
        self.world.close()
        if hasattr(self.fleet, "close"):
            self.fleet.close()  # DDS: stop the cars' time, leave the domain, stop spawned cars
        rec = self.recorder
        if rec is not None:
            rec.write_metadata({**self._metadata(), "wall_time_s": wall, "simulated_s": sim_s,
                                "real_time_factor": sim_s / wall if wall > 0 else None,
                                "interrupted": self._interrupted, "live": self._live_summary()})
            rec.close()
        summary = self._live_summary()
        summary.update(wall_time_s=wall, simulated_s=sim_s, real_time_factor=sim_s / wall if wall else None,
                       interrupted=self._interrupted)
        if self.out_dir is not None:
            summary = {**report_mod.report(self.out_dir, net_file=self.net.net_file), "live": summary}
        return RunResult(summary, self.out_dir, self._violations())

    def run(self) -> RunResult:
        """Run the whole scenario (SIGINT stops it early and still writes the summary)."""
        self.start()
        previous = signal.getsignal(signal.SIGINT)
        if threading_main():
            signal.signal(signal.SIGINT, self._on_sigint)
        n_ticks = int(round(self.scenario.duration * S_NS / DT_NS))
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=n_ticks, unit="tick", desc="simulating", smoothing=0.05)
        try:
            for tick in range(n_ticks):
                if self._interrupted:
                    break
                self._tick(self.recorder)
                if bar is not None and tick % 50 == 0:
                    bar.update(min(50, n_ticks - tick))
        finally:
            if bar is not None:
                bar.close()
            if threading_main():
                signal.signal(signal.SIGINT, previous)
        return self.finish()

    def _on_sigint(self, signum, frame):
        self._interrupted = True

    def _tick(self, rec):
        fleet, world, plan = self.fleet, self.world, self.plan
        t = fleet.t_ns
        rel = t - self.t0_ns
        if rel % self.step_ns == 0 and rel > 0:
            self._sumo_step()
        if rel % self.planner.period_ns == 0:
            self._send(rec, t)
        fleet.tick()
        d = fleet.dynamics
        mode = fleet.mode
        if rec is not None and self.scenario.record_states:
            rec.record_states(fleet.t_ns, self.vehicle_ids, d.x, d.y, d.yaw, d.v, mode)
        for ev in fleet.drain_events():
            key = "deactivations" if ev.kind == "deactivation" else "rejected"
            self.stats[key] += 1
            if rec is not None:
                rec.record_event(ev.t_ns, ev.vehicle_id, ev.kind, ev.value, f"{ev.reason}: {ev.message}")
        err = fleet.stack.tracking_error
        err = err[~np.isnan(err)]
        if err.size:
            st = self.stats
            st["tracking_error_sum"] += float(err.sum())
            st["tracking_error_n"] += err.size
            st["tracking_error_max"] = max(st["tracking_error_max"], float(err.max()))
        self._check_collisions(rec, fleet.t_ns)
        # A car that is not following its trajectory must not be driven on by SUMO, and the
        # cars whose trajectories (already sent, SUMO runs ahead) lead into it must stop too.
        off = mode != _TRAJECTORY
        newly = off & ~self.held
        if newly.any():  # blind, taken over or off its track: not resumed (the lab's operator decides)
            why = getattr(fleet.stack, "deactivated", None)
            if why is not None:
                self.no_resume |= newly & ~np.isin(np.asarray(why), RESUMABLE)
            # a car that keeps deactivating where it is resumed (a corner too tight to drive) stays
            again = newly & (self.resumes >= MAX_RESUMES)
            self.no_resume |= again if why is None else again & (np.asarray(why) != int(Deactivation.NONE))
        self._hold(newly, rec)

    def _hold(self, newly: np.ndarray, rec) -> None:
        """Hold the cars ``newly`` (their SUMO twins stop), then in turn the cars whose trajectories lead into them."""
        while newly.any():
            self.world.hold([self.sumo_ids[i] for i in np.flatnonzero(newly)])
            self.held |= newly
            newly = self._stop_followers(newly, rec)

    def _stop_followers(self, stopped: np.ndarray, rec) -> np.ndarray:
        """Stop the moving cars whose sent trajectories come within ``STOP_MARGIN`` of a stopped car.

        The stopped cars stand where they are (their SUMO twins are up to the lead ahead), so
        each following car's planned positions (the sent points from now on) are checked
        against their boxes; a car that would reach one is sent a SpeedCurvature command
        (speed 0, which takes precedence over its trajectory) and is held in its turn.
        Returns the cars stopped this way.
        """
        d, t = self.fleet.dynamics, self.fleet.t_ns
        first = max(int(np.searchsorted(self.plan.t_ns, t, side="right")) - 1, 0)
        pts = self.plan.points[first:]
        if not pts.shape[0]:
            return np.zeros_like(stopped)
        rows = np.flatnonzero(stopped)
        movers = np.flatnonzero(~self.held)
        out = np.zeros_like(stopped)
        if not movers.size:
            return out
        # boxes: the stopped cars as they are, the movers at each planned knot (group = knot)
        k = pts.shape[0]
        x = np.concatenate([np.tile(d.x[rows], k), pts[:, movers, 0].ravel()])
        y = np.concatenate([np.tile(d.y[rows], k), pts[:, movers, 1].ravel()])
        heading = np.arctan2(pts[:, movers, 3], pts[:, movers, 2]).ravel()
        heading = np.where(np.hypot(pts[:, movers, 2], pts[:, movers, 3]).ravel() > 1e-6, heading,
                           np.tile(d.yaw[movers], k))
        yaw = np.concatenate([np.tile(d.yaw[rows], k), heading])
        group = np.concatenate([np.repeat(np.arange(k), rows.size), np.repeat(np.arange(k), movers.size)])
        ok = np.isfinite(x) & np.isfinite(y)
        idx = np.flatnonzero(ok)
        # a stopped car still braking goes on a little: its braking distance at ~2 m/s^2
        margin = STOP_MARGIN + float(np.max(d.v[rows] ** 2)) / 4.0
        i, j = find_overlaps(x[idx], y[idx], yaw[idx], margin=margin, group=group[idx])
        i, j = idx[i], idx[j]
        n_stopped = rows.size * k
        hit = np.unique(np.concatenate([j[(i < n_stopped) & (j >= n_stopped)], i[(j < n_stopped) & (i >= n_stopped)]]))
        for h in hit:
            car = movers[(h - n_stopped) % movers.size]
            if out[car]:
                continue
            out[car] = True
            vid = int(self.vehicle_ids[car])
            self.fleet.send(m_.VehicleCommandSpeedCurvature(vid, m_.header(t), 0.0, 0.0))
            self.stats["emergency_stops"] += 1
            if rec is not None:
                rec.record_event(t, vid, "emergency_stop", 0.0, "its trajectory leads into a stopped car")
        return out

    def _sumo_step(self):
        world = self.world
        self.agent.before_step(world)
        world.step()
        moved = ()
        if self._moving:
            moved = {self.sumo_ids[i] for i in self._moving}  # (their subscribed states may be stale now)
            self._check_moves()
        if self.intersections is not None:
            results = world.results
            self.intersections.step(world, states=results if not moved else
                                    {v: r for v, r in results.items() if v not in moved})
            if self.intersections.rerouted:
                self.agent.route_changed(sorted(self.intersections.rerouted))
        if self.resume_held and self.held.any():  # (a grant of the intersection manager releases its
            world.hold([self.sumo_ids[i] for i in np.flatnonzero(self.held)])  # own holds: keep ours)
        self._record_bg()
        self.stats["sumo_collisions"] += len(world.collisions())
        rel_sumo = _ns(world.time_s) - self.t0_ns
        if rel_sumo % self.planner.period_ns == 0:
            self.plan.append(_ns(world.time_s), self.agent.plan(world.controlled_state))
        if rel_sumo % S_NS == 0:
            world.extend_routes(self.sumo_ids)
            live = [v for k, v in enumerate(self.sumo_ids) if not self.held[k]]
            rerouted, unreachable = world.repair_routes(live)
            if rerouted:
                self.agent.route_changed(rerouted)
            for v in rerouted:
                self._sumo_event(v, "reroute", "its route could no longer be driven (closed lane); rerouted",
                             stop=False)
            for v in unreachable:
                self._sumo_event(v, "unreachable", "no drivable route from where it is; brought to a stop")
        teleported, removed = world.sumo_events()
        for v in teleported:
            self._sumo_event(v, EVENT_TELEPORT, "SUMO teleported it")
        for v in removed:
            self._sumo_event(v, "removed", "left the simulation (arrived, or removed by SUMO)")

    def _sumo_event(self, sumo_id: str, kind: str, text: str, stop: bool = True) -> None:
        """Count a SUMO-side fault; with ``stop``, a controlled car it hits is stopped where it is (its
        twin in SUMO jumped, left or has nowhere to go) and the cars whose trajectories lead into it
        stop too."""
        self.stats["sumo_events"][kind] = self.stats["sumo_events"].get(kind, 0) + 1
        t = self.fleet.t_ns
        row = self._row_of.get(sumo_id)
        vid = int(self.vehicle_ids[row]) if row is not None else -1
        if self.recorder is not None:
            self.recorder.record_event(t, vid, kind, 0.0, f"{sumo_id}: {text}")
        if stop and row is not None and kind in ("unreachable", "removed"):
            self.no_resume[row] = True
        if not stop or row is None or self.held[row]:
            return
        self.fleet.send(m_.VehicleCommandSpeedCurvature(vid, m_.header(t), 0.0, 0.0))
        newly = np.zeros_like(self.held)
        newly[row] = True
        self._hold(newly, self.recorder)

    def _resume_held(self, rec, t) -> None:
        """Held cars that have stood still ``RESUME_AFTER_NS`` drive on, in two steps. First their SUMO
        twins are put back where the cars stand (a held twin stopped up to the lead ahead of its car;
        put back together, the twins keep the cars' own order) and stay held there for a lead. Then
        the car's points, from the newest past one on, creep from where the car stands onto its
        twin's (a few millimetres per point: the twin stands on the smoothed lane, the car within
        its tracking error of it), and SUMO drives it on (a new trajectory within the limits also
        lifts a deactivation)."""
        if not self.resume_held:
            return
        d = self.fleet.dynamics
        standing = self.held & (np.abs(d.v) < 1e-3)
        self.standing_since[~standing] = -1
        self.standing_since[standing & (self.standing_since < 0)] = t
        half = self.world.controlled_type.length / 2
        first = max(int(np.searchsorted(self.plan.t_ns, t, side="right")) - 1, 0)
        # second step: the plan now follows the put-back twin; creep onto it and release
        ready = (self.settle_at >= 0) & (t - self.settle_at >= self.sumo_lead_ns + self.planner.period_ns)
        for i in np.flatnonzero(ready):
            sid = self.sumo_ids[i]
            self.settle_at[i] = -1
            rows = self.plan.points[first:, i]
            if not standing[i] or sid not in self.world.present or not np.isfinite(rows).all():
                continue  # (it was moved meanwhile, or SUMO lost it: it stays held, tried again later)
            off = float(np.hypot(rows[-1, 0] - d.x[i], rows[-1, 1] - d.y[i]))
            if off > MOVE_TOLERANCE:
                self.no_resume[i], self.replaced[i] = True, True  # its twin's path does not start at it
                self.stats["resume_failed"] += 1
                if rec is not None:
                    rec.record_event(t, int(self.vehicle_ids[i]), "resume_failed", off,
                                     "its twin's points start too far from it; it stays held")
                continue
            w = np.linspace(0.0, 1.0, rows.shape[0])[:, None]
            rows[:, :2] = (1 - w) * np.array([d.x[i], d.y[i]]) + w * rows[-1, :2]
            rows[:, 2:] = 0.0
            self.plan.rest_offset[i] = 0.0
            self.held[i] = False
            self.standing_since[i] = -1
            self.world.hold([sid], False)
            self.stats["resumed"] += 1
            self.resumes[i] += 1
            if rec is not None:
                rec.record_event(t, int(self.vehicle_ids[i]), "resumed", 0.0, "stood still while held; drives on from where it stands")
        # a car that stays held: its twin once back where it stands, so SUMO queues the others behind it
        for i in np.flatnonzero(standing & self.no_resume & ~self.replaced):
            self.replaced[i] = self._move_twin(i, half) or self.sumo_ids[i] not in self.world.present
        due = standing & self.held & ~self.no_resume & (self.settle_at < 0) & (t - self.standing_since >= RESUME_AFTER_NS)
        if not due.any():
            return
        # a car queued right behind one that stays held waits (it would be stopped again at once)
        stay = np.flatnonzero(self.held & self.no_resume)
        if stay.size:
            go = np.flatnonzero(due)
            both = np.concatenate([go, stay])
            i, j = find_overlaps(d.x[both], d.y[both], d.yaw[both], margin=2 * STOP_MARGIN)
            blocked = np.concatenate([i[(i < go.size) & (j >= go.size)], j[(j < go.size) & (i >= go.size)]])
            due[go[blocked]] = False
        for i in np.flatnonzero(due):  # first step: the twin back to the car, still held
            if self.sumo_ids[i] not in self.world.present:
                self.no_resume[i] = True
            elif self._move_twin(i, half):
                self.settle_at[i] = t

    def _move_twin(self, i: int, half: float) -> bool:
        """Put car ``i``'s SUMO twin (front bumper) where the car is; False if SUMO refuses."""
        d = self.fleet.dynamics
        sid = self.sumo_ids[i]
        x, y, yaw = float(d.x[i]), float(d.y[i]), float(d.yaw[i])
        fx, fy = x + half * np.cos(yaw), y + half * np.sin(yaw)
        try:
            was = (libsumo.vehicle.getLaneID(sid), libsumo.vehicle.getLanePosition(sid))
            libsumo.vehicle.moveToXY(sid, "", -1, fx, fy, float((90.0 - np.degrees(yaw)) % 360.0), keepRoute=1)
        except libsumo.TraCIException:
            return False
        self._moving[i] = (was, fx, fy)  # checked after the next SUMO step (see _check_moves)
        self.world.changed([sid])
        self.agent.moved([sid])
        return True

    def _check_moves(self) -> None:
        """A twin SUMO put somewhere else than asked (the lab map's lanes lie a car's width apart, and
        its route may pass close by twice) goes back where it was; its car is not resumed."""
        for i, ((lane, pos), fx, fy) in sorted(self._moving.items()):
            sid = self.sumo_ids[i]
            if sid not in self.world.present:
                continue
            px, py = libsumo.vehicle.getPosition(sid)
            if np.hypot(px - fx, py - fy) <= MOVE_TOLERANCE:
                continue
            try:
                libsumo.vehicle.moveTo(sid, lane, pos)
            except libsumo.TraCIException:
                pass
            self.world.changed([sid])
            self.agent.moved([sid])
            self.no_resume[i], self.replaced[i], self.settle_at[i] = True, True, -1
            self.stats["resume_failed"] += 1
            if self.recorder is not None:
                self.recorder.record_event(self.fleet.t_ns, int(self.vehicle_ids[i]), "resume_failed",
                                           float(np.hypot(px - fx, py - fy)),
                                           "SUMO put its twin elsewhere; it stays held")
        self._moving = {}

    def _send(self, rec, t):
        self._resume_held(rec, t)
        # the stopped cars against the plans about to be sent (a stopped car may still have
        # been braking when it stopped; later plans reach further)
        if self.held.any():
            self._hold(self._stop_followers(self.held.copy(), rec), rec)
        first, last = self.plan.window(t, self.planner.max_points)
        last = min(last, self.plan.t_ns.size - 1)  # the newest point is still tentative (PlanBuffer)
        if last - first < 2:
            return
        t_w = self.plan.t_ns[first:last]
        pts = self.plan.points[first:last]
        live = ~self.held & np.isfinite(pts).all(axis=(0, 2))
        self._check_message(t, t_w, pts, rec, live)
        for exc in self.fleet.send_trajectories(self.vehicle_ids[live], t_w, pts[:, live].transpose(1, 0, 2),
                                               valid_after_ns=t):
            log.warning("%s", exc)  # recorded as a "rejected" event by the stack
        if rec is not None:
            m = t_w.size
            ids = np.repeat(self.vehicle_ids[live], m)
            tt = np.tile(t_w, int(live.sum()))
            pv = pts[:, live].transpose(1, 0, 2).reshape(-1, 4)
            rec.record_commands(t, ids, tt, pv)

    def _check_message(self, t, t_w, pts, rec, live):
        st = self.stats
        spacing = np.diff(t_w) / 1e6
        st["min_spacing_ms"] = min(st["min_spacing_ms"], float(spacing.min()))
        st["max_spacing_ms"] = max(st["max_spacing_ms"], float(spacing.max()))
        st["min_lead_ms"] = min(st["min_lead_ms"], (int(t_w[-1]) - t) / 1e6)
        # The segments a new point can still reshape: appending one may revise the knots sent the
        # last JOINT_KNOTS - 1 times (PlanBuffer). Older segments do not change (checking every
        # segment found the same counts). Each bad segment is reported once, for the cars the
        # message goes to (a held car's plan follows a twin that may be put back).
        cars = np.flatnonzero(live)
        n = cars.size
        if not n:
            return
        t_w = t_w[-(JOINT_KNOTS + 1):]
        sent = pts[-(JOINT_KNOTS + 1):, cars]
        p0, p1 = sent[:-1].reshape(-1, 4), sent[1:].reshape(-1, 4)
        dt = np.repeat(np.diff(t_w) / S_NS, n)
        k, a = segment_maxima(p0[:, :2], p0[:, 2:], p1[:, :2], p1[:, 2:], dt)
        st["max_curvature"] = max(st["max_curvature"], float(np.nanmax(k)))
        st["max_acceleration"] = max(st["max_acceleration"], float(np.nanmax(a)))
        bad = (k >= 3.0) | (a >= 5.0)
        for row in np.flatnonzero(bad):
            j, c = divmod(int(row), n)
            i = int(cars[c])
            key = (i, int(t_w[j]))
            if key in self._reported:
                continue
            self._reported.add(key)
            st["limit_violations"] += 1
            if rec is not None:
                rec.record_event(int(t_w[j]), int(self.vehicle_ids[i]), "limit_violation", float(max(k[row] / 3.0, a[row] / 5.0)),
                                 f"segment t={int(t_w[j])}ns: curvature {k[row]:.3f}/m (limit 3), acceleration {a[row]:.3f} m/s^2 (limit 5)")

    def _check_collisions(self, rec, t):
        d = self.fleet.dynamics
        n = d.x.size
        x, y, yaw = d.x, d.y, d.yaw
        present = None  # background vehicles SUMO has (their boxes follow the cars' in x, y, yaw)
        if self.bg_history and self.bg_history[0][0].size:
            bx, by, byaw = self.bg_history[0]
            present = ~np.isnan(bx)
            if present.any():
                x = np.concatenate([x, bx[present]])
                y = np.concatenate([y, by[present]])
                yaw = np.concatenate([yaw, byaw[present]])
        i, j = find_overlaps(x, y, yaw)
        pairs = set(zip(i.tolist(), j.tolist()))
        new = sorted(pairs - self.last_pairs)
        bg_ids = np.flatnonzero(present) if new and present is not None else None
        for a, b in new:
            if b < n:
                self.stats["collisions"] += 1
                kind, other = "collision", int(self.vehicle_ids[b])
                detail = f"cars {int(self.vehicle_ids[a])} and {other} overlap"
            elif a < n:
                self.stats["background_collisions"] += 1
                kind, other = "background_collision", -1
                detail = f"car {int(self.vehicle_ids[a])} overlaps background vehicle {self.world.background[bg_ids[b - n]]}"
            else:
                continue  # two background vehicles: SUMO's own business
            if rec is not None:
                rec.record_event(t, int(self.vehicle_ids[a]), kind, float(other), detail)
        self.last_pairs = pairs

    # --- results -------------------------------------------------------------------

    def _metadata(self) -> dict:
        sc = self.scenario
        meta = {k: v for k, v in asdict(sc).items() if k != "base_dir"}
        meta.update(network_file=str(self.net.net_file), network_name=self.net.name,
                    step_ns=self.step_ns, period_ns=self.planner.period_ns, lead_ns=self.planner.lead_ns,
                    sumo_ids=getattr(self, "sumo_ids", []))
        return meta

    def _live_summary(self) -> dict:
        st = dict(self.stats)
        n = st.pop("tracking_error_n")
        s = st.pop("tracking_error_sum")
        st["tracking_error_mean"] = s / n if n else None
        d = self.fleet.dynamics
        st["distance_per_car_min"] = float(d.odometer.min()) if d.odometer.size else 0.0
        st["distance_per_car_mean"] = float(d.odometer.mean()) if d.odometer.size else 0.0
        st["cars"] = int(d.odometer.size)
        for k in ("min_lead_ms", "min_spacing_ms"):
            if st[k] == float("inf"):
                st[k] = None
        return st

    def _violations(self) -> list[str]:
        st = self.stats
        out = []
        if st["collisions"] or st["background_collisions"]:
            out.append(f"{st['collisions']} collisions between cars, {st['background_collisions']} with background vehicles")
        if st["limit_violations"]:
            out.append(f"{st['limit_violations']} trajectory segments beyond the curvature/acceleration limits")
        if st["deactivations"]:
            out.append(f"{st['deactivations']} trajectory controller deactivations")
        if st["min_spacing_ms"] != float("inf") and (st["min_spacing_ms"] < 100 or st["max_spacing_ms"] > 400):
            out.append(f"point spacing {st['min_spacing_ms']}..{st['max_spacing_ms']} ms outside 100..400 ms")
        if st["min_lead_ms"] != float("inf") and st["min_lead_ms"] < 1000:
            out.append(f"lead {st['min_lead_ms']} ms below 1000 ms")
        return out


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def run(scenario: Scenario, out_dir=None, **kw) -> RunResult:
    """Run a scenario; see :class:`FleetRunner`."""
    return FleetRunner(scenario, out_dir, **kw).run()
