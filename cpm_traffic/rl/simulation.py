"""The env's simulation: the fleet loop driven one env step at a time, in the worker process.

:class:`EnvRunner` owns a :class:`~cpm_traffic.sim.runner.FleetRunner` (SUMO, the
lane-following :class:`~cpm_traffic.rl.policy_agent.PolicyAgent`, the command stack and the
identified dynamics) and drives it through its public API: ``start``, ``step(ticks)`` and
the :class:`~cpm_traffic.sim.hooks.LoopHooks` it implements itself:

- ``before_sumo_step``: in low mode, each car's SUMO vehicle is moved onto the car;
- ``extend_routes``: cars moved that way may sit on a junction lane where SUMO refuses a new
  route: they are extended one by one, refusals skipped;
- ``message_checked``: per-car limit violations of the segments sent (for the reward);
- ``after_tick``: per-car collision flags (for the reward and termination).

What an :class:`~cpm_traffic.rl.observation.Observation` or a
:class:`~cpm_traffic.rl.reward.Reward` may read (the "state" they get): ``agent_names``,
``low``, ``alive``, ``fleet`` (poses, ``dynamics``, ``stack``, ``mode``, ``t_ns``),
``world`` (SUMO: ``controlled_state``, lane shapes), ``plan`` (the plan buffer), ``held``,
``agent`` (its ``geometry`` and :meth:`~cpm_traffic.rl.policy_agent.PolicyAgent.lane_ahead`),
``road`` (:class:`~cpm_traffic.rl.road.RoadFrame`) and :meth:`EnvRunner.background_now`.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.rl import actions as act
from cpm_traffic.rl.policy_agent import PolicyAgent
from cpm_traffic.rl.reward import StepOutcome
from cpm_traffic.rl.road import RoadFrame
from cpm_traffic.sim.hooks import LoopHooks
from cpm_traffic.sim.runner import FleetRunner
from cpm_traffic.sim.scenario import Scenario
from cpm_traffic.trajectory.checks import segment_maxima
from cpm_traffic.traffic.provider import TrafficError
from cpm_traffic.vehicle import messages as m

STEP_TICKS = 10  #: car ticks per env step (200 ms)
STATE_BOUND = 1000.0


class EnvRunner(LoopHooks):
    """One episode of the fleet loop, stepped by actions (see the module docstring)."""

    _roads: dict = {}  #: lane shapes -> RoadFrame, kept across episodes on one network (this process)

    def __init__(self, scenario: Scenario, action_mode: str = "high", out_dir=None):
        self.low = action_mode == "low"
        self.out_dir = out_dir  #: a run folder to record the episode in (the viewer opens it), or None
        self.loop = FleetRunner(scenario, out_dir, agent=PolicyAgent(), progress=False, hooks=self,
                                shape_plans=not self.low)
        self.scenario = scenario
        self.agent_names = [f"cpm_{i}" for i in range(scenario.vehicles)]

    # --- the loop's parts, as observations and rewards read them --------------------
    @property
    def fleet(self):
        return self.loop.fleet

    @property
    def world(self):
        return self.loop.world

    @property
    def plan(self):
        return self.loop.plan

    @property
    def held(self) -> np.ndarray:
        return self.loop.held

    @property
    def agent(self) -> PolicyAgent:
        return self.loop.agent

    def start(self) -> None:
        loop = self.loop
        loop.start()
        n = self.scenario.vehicles
        self.alive = np.ones(n, dtype=bool)
        self.collided = np.zeros(n, dtype=bool)
        self.violations = np.zeros(n, dtype=np.int64)
        if self.low:
            loop.held[:] = True  # no trajectories: the cars are driven directly
            loop.resume_held = False
        else:
            loop.agent.steer[:] = True
        self.agent_half = loop.world.controlled_type.length / 2
        shapes = loop.world.lane_shapes()
        key = tuple(sorted((lane, np.asarray(xy).tobytes()) for lane, xy in shapes.items()))
        if key not in self._roads:
            self._roads.clear()
            self._roads[key] = RoadFrame(shapes)
        self.road = self._roads[key]

    def close(self, keep_sumo: bool = False) -> None:
        """Close the simulation; ``keep_sumo`` leaves SUMO loaded for the next episode's ``load``
        (a recorded episode finishes its run folder and closes SUMO)."""
        if self.out_dir is not None:
            self.loop.finish()
        else:
            self.loop.world.close(keep_loaded=keep_sumo)
            self.loop.thaw()

    # --- hooks ---------------------------------------------------------------------
    def before_sumo_step(self, runner) -> None:
        follow = np.flatnonzero(runner.held) if self.low else ()
        if len(follow):
            d, h = runner.fleet.dynamics, self.agent_half
            for i in follow:
                x = d.x[i] + h * np.cos(d.yaw[i])  # SUMO positions are front bumpers
                y = d.y[i] + h * np.sin(d.yaw[i])
                try:  # (keep_route 2: SUMO may give it another route; the world reads it anew)
                    runner.world.move_to_xy(runner.sumo_ids[i], float(x), float(y),
                                            float(90.0 - np.rad2deg(d.yaw[i])), keep_route=2)
                except TrafficError:
                    pass  # off the map: SUMO keeps its last position (the road frame says off-road)

    def extend_routes(self, runner, sumo_ids) -> int:
        # Vehicles placed by moveToXY may sit on a junction lane that leads elsewhere, where SUMO
        # refuses new routes: extend them one by one, skipping refusals.
        held = set(runner.sumo_ids[i] for i in np.flatnonzero(runner.held))
        followed = [v for v in sumo_ids if v in held]  # ordered: the world's rng draws
        count = runner.world.extend_routes([v for v in sumo_ids if v not in held])
        for v in followed:
            try:
                count += runner.world.extend_routes([v])
            except TrafficError:
                pass
        return count

    def message_checked(self, runner, t_w, points, live) -> None:
        p0, p1 = points[-2], points[-1]
        dt = (int(t_w[-1]) - int(t_w[-2])) / 1e9
        k, a = segment_maxima(p0[:, :2], p0[:, 2:], p1[:, :2], p1[:, 2:], np.full(p0.shape[0], dt))
        self.violations += ((k >= 3.0) | (a >= 5.0)) & ~runner.held

    def after_tick(self, runner) -> None:
        n = runner.fleet.n
        for a, b in runner.last_pairs:
            if a < n:
                self.collided[a] = True
            if b < n:
                self.collided[b] = True

    # --- the env step --------------------------------------------------------------
    def apply(self, actions: np.ndarray) -> None:
        fleet, t = self.fleet, self.fleet.t_ns
        live = np.flatnonzero(self.alive)
        if self.low:
            a = act.apply_low(actions)
            for i in live:
                fleet.send(m.VehicleCommandDirect(int(self.loop.vehicle_ids[i]), m.header(t),
                                                  float(a[i, 0]), float(a[i, 1])))
        else:
            speed, lane = act.apply_high(actions[live])
            self.agent.speed_factor[live] = speed
            self.agent.lane_request[live] = lane
        for i in np.flatnonzero(~self.alive):  # brake the cars that left
            fleet.send(m.VehicleCommandSpeedCurvature(int(self.loop.vehicle_ids[i]), m.header(t), 0.0, 0.0))

    def env_step(self, actions: np.ndarray) -> StepOutcome:
        """Apply the actions, run one env step (10 car ticks), return what happened to each car."""
        d = self.fleet.dynamics
        x0, y0 = d.x.copy(), d.y.copy()
        odo0, v0, servo0 = d.odometer.copy(), d.v.copy(), d.applied[:, 1].copy()
        self.collided[:] = False
        self.violations[:] = 0
        self.apply(actions)
        self.loop.step(STEP_TICKS)
        progress, off_road, wrong_way, lane, lateral = self.road.step(x0, y0, d.x, d.y, d.yaw)
        deactivated = (self.fleet.stack.deactivated != 0) | (self.held & (not self.low))
        return StepOutcome(progress=progress, odometer=d.odometer - odo0, collided=self.collided.copy(),
                           off_road=off_road, wrong_way=wrong_way, deactivated=deactivated,
                           violations=self.violations.copy(), accel=(d.v - v0) / (STEP_TICKS * 0.02),
                           servo_change=d.applied[:, 1] - servo0, mode=self.fleet.mode.copy(),
                           lane=lane, lateral=lateral)

    def terminate(self, outcome: StepOutcome) -> np.ndarray:
        """The cars this step ends (collided, off the road, wrong way, deactivated, or at their
        task's goal); they are braked to a stop and stay where they are, as obstacles SUMO's
        traffic sees."""
        o = outcome
        terminated = (o.collided | o.off_road | o.wrong_way | o.deactivated | o.reached) & self.alive
        self.alive &= ~terminated
        gone = np.flatnonzero(terminated)
        if gone.size:
            t, ids = self.fleet.t_ns, self.loop.vehicle_ids
            for i in gone:
                if self.low:  # coast first; Direct outranks the braking command for its 1 s
                    self.fleet.send(m.VehicleCommandDirect(int(ids[i]), m.header(t), 0.0, 0.0))
                self.fleet.send(m.VehicleCommandSpeedCurvature(int(ids[i]), m.header(t), 0.0, 0.0))
            if not self.low:
                self.world.hold([self.loop.sumo_ids[i] for i in gone if not self.held[i]])
                self.held[gone] = True
                self.agent.steer[gone] = False
        return terminated

    # --- what observations read ----------------------------------------------------
    def background_now(self):
        """Background centres, yaws and velocities at the cars' time (NaN rows: absent)."""
        h, m_ = self.loop.bg_history, len(self.world.background)

        def entry(j):  # the first entry can predate the background's insertion: all absent
            if len(h) > j and h[j][0].size == m_:
                return h[j]
            return (np.full(m_, np.nan),) * 3

        bx, by, byaw = entry(0)
        nx, ny, _ = entry(1)
        dt = self.loop.step_ns / 1e9
        vx, vy = np.nan_to_num((nx - bx) / dt), np.nan_to_num((ny - by) / dt)
        return bx, by, byaw, vx, vy

    def state(self) -> np.ndarray:
        """Every car's ``x, y, cos yaw, sin yaw, speed, yaw rate, alive``, then every background
        vehicle's ``x, y, cos yaw, sin yaw, present`` (fixed size)."""
        d = self.fleet.dynamics
        cars = np.column_stack([d.x, d.y, np.cos(d.yaw), np.sin(d.yaw), d.v, d.yaw_rate, self.alive])
        bx, by, byaw, _, _ = self.background_now()
        present = np.isfinite(bx)
        bg = np.column_stack([bx, by, np.cos(byaw), np.sin(byaw), present]) if bx.size else np.zeros((0, 5))
        st = np.concatenate([cars.ravel(), bg.ravel()])
        return np.clip(np.nan_to_num(st), -STATE_BOUND, STATE_BOUND).astype(np.float32)

    def place(self, i: int, x: float, y: float, yaw: float) -> None:
        """Put a car at rest at a pose (test and set-up helper; meant for low mode)."""
        self.fleet.place([int(self.loop.vehicle_ids[i])], x, y, yaw)
