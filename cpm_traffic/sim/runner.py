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

This module is the loop and its order of operations; the parts it calls
each live in their own module: the cars behind the
:class:`~cpm_traffic.vehicle.fleet_interface.Fleet` interface (chosen by
:mod:`~cpm_traffic.sim.transport`), the safety monitor
(:mod:`~cpm_traffic.sim.safety`), the SUMO-twin supervisor
(:mod:`~cpm_traffic.sim.twins`) and the run statistics
(:mod:`~cpm_traffic.sim.statistics`).
"""

from __future__ import annotations

import gc
import logging
import os
import signal
import sys
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from cpm_traffic.network import NetworkSpec, check_capacity, resolve_network
from cpm_traffic.plugins import import_object
from cpm_traffic.planning import geometry_cache
from cpm_traffic.planning.agent import Agent, PlannerConfig
from cpm_traffic.planning.geometry import LaneGeometry
from cpm_traffic.planning.lane_following import LaneFollowingAgent
from cpm_traffic.sim import report as report_mod
from cpm_traffic.sim.hooks import LoopHooks
from cpm_traffic.sim.outputs import OutputFolder, estimated_bytes
from cpm_traffic.sim.recorder import EVENT_AGENT_OUTPUT, EVENT_TELEPORT, Recorder
from cpm_traffic.sim.safety import SafetyMonitor
from cpm_traffic.sim.scenario import Scenario, ScenarioError
from cpm_traffic.vehicle.controllers.registry import DEFAULT_TRACKER, make_tracker
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, ModelParameters
from cpm_traffic.sim.statistics import RunStatistics
from cpm_traffic.sim.transport import check_available, make_fleet
from cpm_traffic.sim.twins import TwinSupervisor
from cpm_traffic.traffic.intersection_manager import IntersectionManager
from cpm_traffic.traffic.world import BACKGROUND_TYPE, CONTROLLED_TYPE, SumoWorld, VehicleType
from cpm_traffic.trajectory.shaping import PlanBuffer
from cpm_traffic.vehicle.command_stack import MODE_NAMES
from cpm_traffic.vehicle.dynamics import DT_NS

log = logging.getLogger(__name__)
S_NS = 1_000_000_000
STOP_CURVATURE = 1.7  #: 1/m; a port is a place to stand only where the path around the car is straighter


def _ns(seconds: float) -> int:
    return int(round(seconds * S_NS))


def load_agent(spec: str, search: tuple[Path, ...] = ()) -> Agent:
    """The default agent, or ``module:Class`` naming an :class:`Agent` subclass.

    The module is looked for on ``sys.path``, then in ``search`` (the scenario
    file's folder and its parent) and the working directory.
    """
    if spec == "default":
        return LaneFollowingAgent()
    if ":" not in spec:
        raise ScenarioError(f"agent {spec!r} must be 'default' or 'module:Class'")
    try:
        cls = import_object(spec, search)
    except (ImportError, AttributeError) as exc:
        raise ScenarioError(f"agent {spec!r} cannot be loaded: {exc}") from None
    except Exception as exc:  # the module itself raised while being imported
        raise ScenarioError(f"agent {spec!r} cannot be loaded: importing {spec.partition(':')[0]} raised "
                            f"{type(exc).__name__}: {exc}") from None
    # Checked before it is called: "sys:exit" or "os:abort" must not run.
    if not (isinstance(cls, type) and issubclass(cls, Agent)):
        raise ScenarioError(f"agent {spec!r} is not a subclass of cpm_traffic.planning.agent.Agent")
    try:
        agent = cls()
    except TypeError as exc:  # (an Agent subclass that leaves an abstract method unwritten says which)
        raise ScenarioError(f"agent {spec!r} cannot be made: {exc}") from None
    except Exception as exc:
        raise ScenarioError(f"agent {spec!r} cannot be made: {type(exc).__name__}: {exc}") from None
    return agent


def load_tracker(spec: str, params: ModelParameters, search: tuple[Path, ...] = ()):
    """The cars' trajectory controller the scenario key ``tracker`` names: None for the default
    (the command stack's compiled one), else an instance (ScenarioError, one line, if it cannot be made)."""
    if spec == DEFAULT_TRACKER:
        return None
    try:
        return make_tracker(spec, params, search)
    except ValueError as exc:
        raise ScenarioError(f"scenario key {exc}" if str(exc).startswith("tracker =") else str(exc)) from None


@dataclass
class RunResult:
    summary: dict
    out_dir: Path | None
    violations: list[str]

    @property
    def ok(self) -> bool:
        return not self.violations


class FleetRunner:
    """Runs one scenario; see the module docstring for the loop.

    The loop's parts, each in its own module: the fleet (:mod:`~cpm_traffic.sim.transport`
    picks it, the loop uses only the :class:`~cpm_traffic.vehicle.fleet_interface.Fleet`
    interface), the safety monitor (``safety``, :mod:`~cpm_traffic.sim.safety`), the twin
    supervisor (``twins``, :mod:`~cpm_traffic.sim.twins`) and the run statistics
    (``statistics``, :mod:`~cpm_traffic.sim.statistics`).

    Code that drives the loop from outside (the RL env) uses :meth:`start`, :meth:`step`,
    the parts' state (``fleet``, ``world``, ``plan``, ``held``, ``last_pairs``, ...) and the
    :class:`~cpm_traffic.sim.hooks.LoopHooks` passed as ``hooks``. ``shape_plans=False``
    appends the agent's points to the plan buffer unshaped: for a caller that holds every car
    and sends no trajectory (the env's low action mode), the shaping's search is wasted work.
    """

    def __init__(self, scenario: Scenario, out_dir: str | Path | None = None, *, agent: Agent | None = None,
                 progress: bool | None = None, workdir: Path | None = None, hooks: LoopHooks | None = None,
                 shape_plans: bool = True):
        self._created = time.perf_counter()
        self.scenario = sc = scenario
        check_available(sc)  # a missing transport extra before SUMO starts or an output is written
        self.out_dir = Path(out_dir) if out_dir is not None else None
        base = Path(sc.base_dir).resolve()
        self.agent = agent or load_agent(sc.agent, (base, base.parent))
        self.tracker = load_tracker(sc.tracker, DEFAULT_PARAMETERS, (base, base.parent))
        self.progress = sys.stderr.isatty() and not os.environ.get("CI") if progress is None else progress
        self.planner = PlannerConfig(period_ns=_ns(sc.trajectory_period), lead_ns=_ns(sc.lead),
                                     lateral_accel=sc.lateral_accel)
        self.step_ns = _ns(sc.step_length)
        self.net: NetworkSpec = resolve_network(sc.network_path, scale=sc.scale, workdir=workdir,
                                                demand=sc.demand)
        check_capacity(self.net, sc.vehicles + sc.background)
        self.statistics = RunStatistics()
        self.stats = self.statistics.counts  #: the run's counters by name (see RunStatistics)
        self._interrupted = False
        self.hooks = hooks or LoopHooks()
        self.shape_plans = shape_plans
        self._signal: str | None = None  #: the signal that stopped the run (SIGINT, SIGTERM)
        self._bad_agent_cars: set[int] = set()  # cars whose non-finite agent points were reported
        self._agent_name = sc.agent if agent is None else type(self.agent).__name__
        self.outputs: OutputFolder | None = None
        self._started = False  #: start() is done: agent faults are events from here on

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
        if not isinstance(self.agent.geometry, LaneGeometry):
            raise ScenarioError(f"agent {type(self.agent).__name__} set no lane geometry in setup (Agent.geometry "
                                "must be a LaneGeometry: the intersection manager needs it)")
        # the route tables for detours and extensions now, with the lane speed limits just set
        self.world.prepare_routes((CONTROLLED_TYPE, BACKGROUND_TYPE) if sc.background else (CONTROLLED_TYPE,))
        # Align SUMO to the trajectory grid, holding the cars still.
        self.world.hold(self.sumo_ids)
        period_steps = self.planner.period_ns // self.step_ns
        while _ns(self.world.time_s) % self.planner.period_ns:
            self.world.step()
        self.t0_ns = _ns(self.world.time_s)
        self.world.align_actions(self.world.controlled + self.world.background, sc.trajectory_period)
        self.vehicle_ids = np.array(sc.controlled_ids(), dtype=np.int64)
        # SUMO runs one period beyond the lead: the newest point may still be revised (PlanBuffer).
        self.sumo_lead_ns = self.planner.lead_ns + self.planner.period_ns
        self.plan = PlanBuffer(sc.vehicles, capacity=int(self.sumo_lead_ns // self.planner.period_ns) + 4,
                               shape_slow=self.shape_plans)
        first = self._agent_plan(self.world.controlled_state, None)
        self.plan.append(self.t0_ns, first)
        yaw = self.agent.heading(self.world.controlled_state)  # standing cars: the path's heading
        self.fleet = make_fleet(sc, self.vehicle_ids, (first[:, 0], first[:, 1], yaw), self.t0_ns, tracker=self.tracker)
        self.fleet.place(self.vehicle_ids, first[:, 0], first[:, 1], yaw)
        # SUMO runs `lead` ahead: plan standing points over the lead, then release.
        self.safety = SafetyMonitor(self.world, self.vehicle_ids, self.statistics,
                                    history=int(self.sumo_lead_ns // self.step_ns) + 1,
                                    hold_ns=self.planner.period_ns)
        self.statistics.cpm_lab = sc.vehicle_firmware == "cpm_lab"
        self.safety.record_background()
        for k in range(int(self.sumo_lead_ns // self.step_ns)):
            self.world.step()
            self.safety.record_background()
            if (k + 1) % period_steps == 0:
                self.plan.append(_ns(self.world.time_s), self._agent_plan(self.world.controlled_state, None))
        self.world.hold(self.sumo_ids, False)
        self.world.hold(self.world.background, False)  # insertion held them too
        self.twins = TwinSupervisor(self.world, self.fleet, self.agent, self.plan, self.sumo_ids, self.stats,
                                    settle_ns=self.sumo_lead_ns + self.planner.period_ns)
        self._row_of = {v: k for k, v in enumerate(self.sumo_ids)}
        # Lab-scale junctions tiled end to end gridlock under SUMO's own right of way; the
        # intersection manager reserves space first come, first served (as the lab's central
        # routing does). It handles single-lane edges, which the lab map and grids have; where
        # traffic lights govern, SUMO's signals and right of way do ("auto" leaves it off there).
        self.intersections = None
        use = sc.intersection_manager
        if use == "auto":
            use = not self.world.traffic_lights and all(self.world.lane_count(e) == 1 for e in self.world.edges)
        if use:
            geometry = self.agent.geometry
            slack = {l: geometry.lane_deviation(l) for l in geometry.lanes}
            self.intersections = IntersectionManager(self.world, stop_ok=self._stop_ok, slack=slack)
            self.intersections.step()

    def _stop_ok(self, incoming: str, port: str) -> bool:
        """Can a car that stands with its front at the end of ``port`` start again within the
        curvature limit? A start from rest curves up to ~1.5 x its path (the first segment is a
        few millimetres long), so the path around the standing car's centre must be straight-ish."""
        geometry = self.agent.geometry
        length = geometry.lengths.get(port, 0.0)
        half = self.world.controlled_type.length / 2
        after = [n for n in geometry.successors.get(port, [])] or [None]
        k = max(geometry.window_curvature((None, incoming, port, n, None), length - half - 0.03, length - half + 0.2)
                for n in after)
        return k < STOP_CURVATURE

    # --- the parts' state, as the RL env and the tests read it ----------------------

    @property
    def held(self) -> np.ndarray:
        """Cars whose SUMO twins are held (see :class:`~cpm_traffic.sim.twins.TwinSupervisor`)."""
        return self.twins.held

    @property
    def resume_held(self) -> bool:
        """Whether held cars drive on again (off where cars are held on purpose: the env's low action mode)."""
        return self.twins.resume_held

    @resume_held.setter
    def resume_held(self, value: bool) -> None:
        self.twins.resume_held = value

    @property
    def bg_history(self):
        """Background boxes per SUMO step over the lead (see :class:`~cpm_traffic.sim.safety.SafetyMonitor`)."""
        return self.safety.bg_history

    @property
    def last_pairs(self) -> set:
        """Rows of the boxes that overlapped at the last collision check (background after the cars)."""
        return self.safety.last_pairs

    @last_pairs.setter
    def last_pairs(self, value: set) -> None:
        self.safety.last_pairs = value

    # --- the loop ------------------------------------------------------------------

    def start(self) -> None:
        """Check and lock the outputs, start SUMO, insert the cars and open the outputs (``run`` calls it)."""
        self._wall0 = time.perf_counter()
        self.recorder = None
        if self.out_dir is not None:  # before SUMO starts: a bad --out is one line at once
            sc = self.scenario
            self.outputs = OutputFolder.open(self.out_dir, estimated_bytes(sc.vehicles, sc.duration,
                                                                           sc.trajectory_period, sc.record_states))
        try:
            self._start()
            #: s from this runner's creation (the net resolved, scaled or read from its cache) to the loop
            self.startup_s = time.perf_counter() - self._created
            if self.out_dir is not None:
                self.recorder = Recorder(self.out_dir, mode_names=MODE_NAMES)
                self.recorder.write_metadata(self._metadata())
                self.recorder.write_network(self.world.layout())
                # SUMO already runs the lead ahead: its background poses since t0, and its signals now
                for k, pose in enumerate(self.bg_history if self.world.background else ()):
                    self.recorder.record_background(self.t0_ns + k * self.step_ns, *pose)
                if self.world.traffic_lights:
                    self.recorder.record_traffic_lights(_ns(self.world.time_s), self.world.traffic_light_states())
        except BaseException:  # bad input, or Ctrl-C during start-up
            if self.recorder is not None:
                self.recorder.close()
            if getattr(self, "world", None) is not None:
                self.world.close()  # it must not leave the process's one SUMO running
            self._release_outputs()
            raise
        self._started = True
        # Start-up built the run's long-lived objects (network, lane geometry, routes: ~170,000 at
        # 100 cars); each full garbage collection in the loop would walk all of them again (~50 ms).
        # Frozen, collections leave them out until finish() (or thaw()) hands them back.
        gc.freeze()
        self._frozen = True

    def step(self, ticks: int = 1) -> None:
        """Advance the closed loop by ``ticks`` car ticks (20 ms each)."""
        for _ in range(ticks):
            self._tick(self.recorder)

    def finish(self, crashed: BaseException | None = None) -> RunResult:
        """Close SUMO and the outputs; summarize (from the CSVs when there are outputs).

        With ``crashed`` (the exception that stopped the loop) every step is attempted anyway, so
        the rows simulated so far reach the CSVs and the summary says where the run stopped.
        """
        wall = time.perf_counter() - self._wall0
        sim_s = (self.fleet.t_ns - self.t0_ns) / S_NS
        crash = None if crashed is None else f"{type(crashed).__name__}: {crashed}"
        try:
            for close in (self.world.close, self.fleet.close):  # DDS: stop the cars' time, leave the domain
                try:
                    close()
                except Exception:
                    if crashed is None:
                        raise
                    log.exception("closing after the crash")
            if isinstance(self.agent.geometry, LaneGeometry):  # what this run built, for the next one
                geometry_cache.save(self.agent.geometry)
            rec = self.recorder
            live = self.statistics.live_summary(self.fleet.poses())
            ending = {"wall_time_s": wall, "simulated_s": sim_s, "startup_s": getattr(self, "startup_s", None),
                      "real_time_factor": sim_s / wall if wall > 0 else None,
                      "interrupted": self._interrupted, "signal": self._signal, "crashed": crash}
            if rec is not None:
                rec.write_metadata({**self._metadata(), **ending, "live": live})
                rec.close()
            summary = self.statistics.live_summary(self.fleet.poses())
            summary.update(ending)
            if self.out_dir is not None:
                written = (report_mod.report(self.out_dir, net_file=self.net.net_file) if self.scenario.plots
                           else report_mod.summarize(self.out_dir))
                summary = {**written, "live": summary}
        finally:
            self._release_outputs()
            self.thaw()
        return RunResult(summary, self.out_dir, self.statistics.violations())

    def thaw(self) -> None:
        """Hand start-up's objects back to the garbage collector (``start`` froze them; ``finish``
        calls this, and who ends a run without ``finish`` calls it, or cycles of the run's objects
        would never be collected)."""
        if getattr(self, "_frozen", False):
            self._frozen = False
            gc.unfreeze()

    def _release_outputs(self) -> None:
        if self.outputs is not None:
            self.outputs.release()
            self.outputs = None

    def run(self) -> RunResult:
        """Run the whole scenario. SIGINT or SIGTERM stops it early, an exception in the loop
        ends it; either way the rows so far are written and the summary says why it stopped
        (``interrupted`` and ``signal``, or ``crashed``), then the exception goes on.

        The handlers are in place before start-up begins, so no signal falls between start-up and
        the loop: during start-up a signal does what the caller's handler does (Ctrl-C raises
        KeyboardInterrupt, also where the process inherited SIGINT ignored; the CLI's SIGTERM
        handler raises its own exception) and start-up stops with nothing left open; from the
        end of start-up on it stops the loop.
        """
        handlers = {}
        if threading_main():
            for sig in (signal.SIGINT, signal.SIGTERM):
                handlers[sig] = signal.signal(sig, self._on_signal)
        self._callers_handlers = handlers
        bar = None
        try:
            self.start()
            n_ticks = int(round(self.scenario.duration * S_NS / DT_NS))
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
            except BaseException as exc:
                if bar is not None:
                    bar.close()
                    bar = None
                self._finish_after_crash(exc)
                raise
            if bar is not None:
                bar.close()
            return self.finish()  # (a signal while the summary is written is held until it is done)
        finally:
            for sig, previous in handlers.items():
                signal.signal(sig, previous)

    def _finish_after_crash(self, exc: BaseException) -> None:
        """Write what the crashed run has, and note on ``exc`` where its outputs are."""
        try:
            self.finish(crashed=exc)
        except Exception as second:  # the exception that stopped the loop is the one to report
            log.exception("writing the outputs of the crashed run")
            exc.add_note(f"the outputs could not be completed either ({type(second).__name__}: {second})")
            return
        sim_s = (self.fleet.t_ns - self.t0_ns) / S_NS
        where = f"; the rows up to then and the summary are in {self.out_dir}" if self.out_dir is not None else ""
        exc.add_note(f"the run stopped after {sim_s:.2f} simulated s{where}")

    def _on_signal(self, signum, frame):
        if not self._started:  # start-up (see run)
            previous = self._callers_handlers.get(signum)
            if callable(previous):
                previous(signum, frame)
            elif signum == signal.SIGINT:
                raise KeyboardInterrupt
            elif previous != signal.SIG_IGN:  # SIGTERM's default action: the process ends
                signal.signal(signum, signal.SIG_DFL)
                os.kill(os.getpid(), signum)
            return
        self._interrupted = True
        self._signal = signal.Signals(signum).name

    def _agent_plan(self, state, rec) -> np.ndarray:
        """The agent's points for ``state``, checked: one finite (px, py, vx, vy) per car SUMO has.

        A wrong shape, or a non-finite point for a car SUMO has, is refused: the point becomes NaN
        (the car is sent no new trajectory and brakes), an ``agent_output`` event names the car and
        the agent, and it counts as a safety break. Before the outputs are open (start-up) it is
        a ScenarioError.
        """
        n = self.scenario.vehicles
        out = self.agent.plan(state)
        try:
            pts = np.asarray(out, dtype=np.float64)
        except (TypeError, ValueError):
            pts = None
        if pts is None or pts.shape != (n, 4):
            if -1 not in self._bad_agent_cars:  # reported once: every car stops
                self._bad_agent_cars.add(-1)
                shape = "an object" if pts is None else f"shape {pts.shape}"
                self._agent_fault(-1, f"returned {shape}, not one point (px, py, vx, vy) per car ({n}, 4); "
                                  "every car is stopped", rec)
            return np.full((n, 4), np.nan)
        present = state.present if state.present is not None else np.isfinite(state.x)
        bad = np.flatnonzero(present & ~np.isfinite(pts).all(axis=1))
        if bad.size:
            pts = pts.copy()
            for row in bad:
                vid = int(row)  # vehicle ids are the rows (see _start)
                if vid not in self._bad_agent_cars:
                    self._bad_agent_cars.add(vid)
                    self._agent_fault(vid, f"returned a non-finite point {pts[row].tolist()} for car {vid}", rec)
            pts[bad] = np.nan
        return pts

    def _agent_fault(self, vid: int, what: str, rec) -> None:
        text = f"agent {self._agent_name} {what}"
        if not self._started:
            raise ScenarioError(f"{text} at the start")
        self.stats["agent_faults"] += 1
        log.warning("%s", text)
        if rec is not None:
            rec.record_event(self.fleet.t_ns, vid, EVENT_AGENT_OUTPUT, float("nan"), text)

    def _tick(self, rec):
        fleet = self.fleet
        t = fleet.t_ns
        rel = t - self.t0_ns
        if rel % self.step_ns == 0 and rel > 0:
            self._sumo_step()
        if rel % self.planner.period_ns == 0:
            self._send(rec, t)
        fleet.tick()
        d = fleet.poses()
        mode = fleet.mode
        if rec is not None and self.scenario.record_states:
            rec.record_states(fleet.t_ns, self.vehicle_ids, d.x, d.y, d.yaw, d.speed, mode)
        self.safety.count_events(fleet.drain_events(), rec)
        self.statistics.add_tracking_error(fleet.tracking_error)
        self._check_collisions(rec, fleet.t_ns)
        self.twins.modes_changed(mode, rec)
        self.hooks.after_tick(self)

    def _sumo_step(self):
        world, twins = self.world, self.twins
        self.agent.before_step(world)
        self.hooks.before_sumo_step(self)
        world.step()
        moved = twins.moving
        if moved:
            twins.check_moves(self.recorder)
        if self.intersections is not None:
            results = world.results
            self.intersections.step(states=results if not moved else
                                    {v: r for v, r in results.items() if v not in moved})
            if self.intersections.rerouted:
                self.agent.route_changed(sorted(self.intersections.rerouted))
        twins.hold_again()
        self.safety.record_background()
        if self.recorder is not None:
            if world.background:
                self.recorder.record_background(_ns(world.time_s), *self.bg_history[-1])
            if world.traffic_lights:
                self.recorder.record_traffic_lights(_ns(world.time_s), world.traffic_light_states())
        self.stats["sumo_collisions"] += len(world.collisions())
        rel_sumo = _ns(world.time_s) - self.t0_ns
        if rel_sumo % self.planner.period_ns == 0:
            self.plan.append(_ns(world.time_s), self._agent_plan(world.controlled_state, self.recorder))
        if rel_sumo % S_NS == 0:
            self.hooks.extend_routes(self, self.sumo_ids)
            live = [v for k, v in enumerate(self.sumo_ids) if not twins.held[k]]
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
        self.statistics.add_sumo_event(kind)
        row = self._row_of.get(sumo_id)
        vid = int(self.vehicle_ids[row]) if row is not None else -1
        if self.recorder is not None:
            self.recorder.record_event(self.fleet.t_ns, vid, kind, 0.0, f"{sumo_id}: {text}")
        if stop and row is not None:
            self.twins.stop(row, kind in ("unreachable", "removed"), self.recorder)

    def _send(self, rec, t):
        self.twins.before_send(rec, t)
        first, last = self.plan.window(t, self.planner.max_points)
        last = min(last, self.plan.t_ns.size - 1)  # the newest point is still tentative (PlanBuffer)
        if last - first < 2:
            return
        t_w = self.plan.t_ns[first:last]
        pts = self.plan.points[first:last]
        live = ~self.twins.held & np.isfinite(pts).all(axis=(0, 2))
        self._check_message(t, t_w, pts, rec, live)
        self.hooks.message_checked(self, t_w, pts, live)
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
        self.safety.check_message(t, t_w, pts, rec, live)

    def _check_collisions(self, rec, t):
        self.safety.check_collisions(self.fleet.poses(), rec, t)

    # --- results -------------------------------------------------------------------

    def _metadata(self) -> dict:
        sc = self.scenario
        meta = {k: v for k, v in asdict(sc).items() if k != "base_dir"}
        meta.update(network_file=str(self.net.net_file), network_name=self.net.name,
                    step_ns=self.step_ns, period_ns=self.planner.period_ns, lead_ns=self.planner.lead_ns,
                    sumo_ids=getattr(self, "sumo_ids", []),
                    background_ids=list(getattr(getattr(self, "world", None), "background", [])),
                    car_length=VehicleType().length, car_width=VehicleType().width)
        return meta


def threading_main() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


def run(scenario: Scenario, out_dir=None, **kw) -> RunResult:
    """Run a scenario; see :class:`FleetRunner`."""
    return FleetRunner(scenario, out_dir, **kw).run()
