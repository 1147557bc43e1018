"""PettingZoo ParallelEnv over the fleet: one agent per controlled car (``"cpm_<id>"``).

``parallel_env(**config)`` (PettingZoo's module-level convention; ``env`` is
the AEC version) takes the scenario keys of :mod:`cpm_traffic.sim.scenario`
(default: the CPM Lab map, 20 cars) plus

- ``action_mode``: ``"high"`` (default) or ``"low"``, see *Actions*;
- ``max_cycles``: steps per episode before every agent is truncated (default 500);
- ``seed``: the seed of the first episode when ``reset()`` gets none;
- ``render_mode``: ``None`` or ``"rgb_array"``;
- ``neighbours``: K nearest vehicles in the observation (default 4).

One env step is one trajectory period (200 ms = 10 car ticks of 20 ms).
Underneath it is the closed loop of :class:`cpm_traffic.sim.runner.FleetRunner`:
SUMO, the route-to-trajectory agent, the command stack and the identified
dynamics, so a policy drives the same stack as a scenario script.

**Why a worker process.** libsumo allows one simulation per process, but
PettingZoo's seed test (and vectorized training) wants several envs in one
process. Each env therefore owns a ``multiprocessing`` worker (spawn context:
no forked libsumo or thread state) that runs the simulation and answers over
a Pipe with numpy arrays. The cost is one pickled round trip per step
(measured by ``bench/bench_env.py`` next to the plain runner). Scripts using
the env must guard their entry point with ``if __name__ == "__main__":``
(spawn re-imports ``__main__``).

**Actions** (``Box`` of 2 per agent):

- ``"high"``: ``[speed_factor in [0, 1.2], lane in [-1, 1]]``; ``lane`` is
  rounded to -1 (right), 0 (keep), +1 (left), and acts only on multi-lane
  edges (the lab map and the generated grids have one lane per edge) and
  for cars at 0.5 m/s or faster in SUMO. Applied to the car's SUMO
  vehicle (``setSpeedFactor``, ``changeLaneRelative``) before each SUMO
  step; the route-to-trajectory agent turns SUMO's motion into the
  trajectory the car is sent. SUMO runs the planning lead (1.8 s) ahead, so
  an action shows in the car's motion that much later (the planned points in
  the observation show it at once).
- ``"low"``: ``[throttle, servo] in [-1, 1]^2`` sent as a
  ``VehicleCommandDirect`` every step (Direct outranks everything in the
  command stack). No trajectories are sent; the car's SUMO vehicle follows
  the car (``moveToXY`` every SUMO step) so background traffic sees it.

**Observation** (``Box`` of ``OBS_DIM(K)`` float32 per agent, clipped to its bounds;
positions and velocities in the ego car's frame, x forward, y left):

====================  ====  ==================================================
ego                   12    speed, yaw rate, forward accel, applied throttle,
                            applied servo, tracking error (0 when not
                            tracking), tracking flag, mode one-hot (5: stop,
                            direct, speed_curvature, path_tracking, trajectory)
planned points        24    next 8 planned points: dx, dy, speed (zeros in
                            low mode, where nothing is planned)
lane ahead            12    centre line of the lanes ahead of the car's SUMO
                            vehicle, at 0, 0.5, 1, 1.5, 2, 3 m: dx, dy
neighbours            8 K   K nearest vehicles within 3 m (cars and
                            background): dx, dy, cos and sin of relative yaw,
                            dvx, dvy, present, is_car; zero-padded
====================  ====  ==================================================

**Reward** per agent and step::

    r = 10 * progress - 10 * collided - 5 * (deactivated + violations)
        - 0.05 * |mean accel| - 0.5 * |servo change|

``progress`` is the odometer delta (m) over the step; ``collided`` is 1 when
the car's box overlapped another car or a background vehicle during the
step (both parties get it); ``deactivated`` is 1 when the car left
trajectory mode (high mode: the trajectory controller deactivated or the
car stopped); ``violations`` counts the newest segments sent to the car
beyond the specification's 3/m or 5 m/s^2; ``mean accel`` is the speed
change over the step / 0.2 s; ``servo change`` is that of the applied servo.
``infos[agent]`` holds the terms: ``progress``, ``collided``, ``deactivated``,
``violations``, ``comfort`` (the last two terms together) and ``mode``.

**Termination**: collided or deactivated. Routes are extended forever, so
no car finishes. A terminated car leaves ``agents``, is braked to a stop
(Direct 0 then SpeedCurvature 0) and stays where it is, as an obstacle that
SUMO's traffic sees. **Truncation**: every agent after ``max_cycles`` steps.

``state()`` is every car's ``x, y, cos yaw, sin yaw, speed, yaw rate,
alive`` then every background vehicle's ``x, y, cos yaw, sin yaw, present``
(fixed size). ``reset(seed=s)`` restarts the worker's simulation with scenario
seed ``s``, so the same seed and actions give the same episode.
"""

from __future__ import annotations

import multiprocessing as mp
import time
import traceback
import weakref
from pathlib import Path

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from cpm_traffic.sim.scenario import ScenarioError, from_dict

STEP_TICKS = 10  #: car ticks per env step (200 ms)
PLAN_POINTS = 8
LANE_AHEAD = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
NEIGHBOUR_RADIUS = 3.0
LANE_CHANGE_SPEED = 0.5  #: m/s; slower cars ignore lane requests (see PolicyAgent.before_step)
EGO_DIM = 12
NB_DIM = 8
REWARD = dict(progress=10.0, collision=10.0, violation=5.0, accel=0.05, servo=0.5)
ENV_KEYS = ("action_mode", "max_cycles", "seed", "render_mode", "neighbours", "reward")


def obs_dim(k: int) -> int:
    return EGO_DIM + 3 * PLAN_POINTS + 2 * len(LANE_AHEAD) + NB_DIM * k


def obs_bounds(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature bounds of the observation (generous; values are clipped into them)."""
    ego_hi = [3.0, 10.0, 20.0, 1.0, 1.0, 2.0, 1.0] + [1.0] * 5
    ego_lo = [-3.0, -10.0, -20.0, -1.0, -1.0, 0.0, 0.0] + [0.0] * 5
    plan_hi, plan_lo = [6.0, 6.0, 3.0] * PLAN_POINTS, [-6.0, -6.0, 0.0] * PLAN_POINTS
    lane_hi = [10.0, 10.0] * len(LANE_AHEAD)
    nb_hi = [NEIGHBOUR_RADIUS, NEIGHBOUR_RADIUS, 1.0, 1.0, 6.0, 6.0, 1.0, 1.0] * k
    nb_lo = [-NEIGHBOUR_RADIUS, -NEIGHBOUR_RADIUS, -1.0, -1.0, -6.0, -6.0, 0.0, 0.0] * k
    hi = np.array(ego_hi + plan_hi + lane_hi + nb_hi, dtype=np.float32)
    lo = np.array(ego_lo + plan_lo + [-v for v in lane_hi] + nb_lo, dtype=np.float32)
    return lo, hi


STATE_BOUND = 1000.0


# ======================================================================================
# Worker side: the simulation
# ======================================================================================

def _make_runner_classes():
    """Imported in the worker only (SUMO lives there)."""
    from cpm_traffic.vehicle import messages as m
    from cpm_traffic.vehicle.command_stack import Mode
    from cpm_traffic.planning.lane_following import LaneFollowingAgent
    from cpm_traffic.sim.runner import FleetRunner
    from cpm_traffic.trajectory.checks import segment_maxima
    from cpm_traffic.traffic.provider import TrafficError

    class PolicyAgent(LaneFollowingAgent):
        """The default route-to-trajectory agent, with SUMO steered by the high-level actions."""

        def setup(self, world, config):
            super().setup(world, config)
            n = len(world.controlled)
            self.speed_factor = np.ones(n)
            self._applied = np.full(n, np.nan)
            self.lane_request = np.zeros(n, dtype=np.int64)
            self.steer = np.zeros(n, dtype=bool)  # cars whose actions are applied
            self._path_cache: dict = {}

        def before_step(self, world):
            super().before_step(world)  # (multi-lane nets: the lateral speed bound)
            ids = world.controlled
            change = self.steer & (self.speed_factor != self._applied)
            for i in np.flatnonzero(change):
                try:
                    world.set_speed_factor(ids[i], float(self.speed_factor[i]))
                except TrafficError:
                    pass
                self._applied[i] = self.speed_factor[i]
            # Lateral motion of a slow car is a tight curve (the cars cannot move sideways): only
            # cars at LANE_CHANGE_SPEED or faster (in SUMO) may start a lane change.
            fast = np.nan_to_num(world.controlled_state.speed) >= LANE_CHANGE_SPEED
            for i in np.flatnonzero(self.steer & (self.lane_request != 0) & fast):
                try:
                    world.change_lane_relative(ids[i], int(self.lane_request[i]), 1.0)
                except TrafficError:
                    pass  # no lane there
            self.lane_request[:] = 0

        def lane_ahead(self, state, distances):
            """Centre-line points ahead of each SUMO vehicle's centre along its path lanes, (n, len(d), 2)."""
            n = len(self.paths)
            out = np.full((n, len(distances), 2), np.nan)
            d = np.asarray(distances)
            g = self.geometry
            for i in range(n):
                path, j = self.paths[i], int(self.path_index[i])
                if not path or not state.present[i] or j >= len(path):
                    continue
                key = tuple(path[j:])
                cached = self._path_cache.get(key)
                if cached is None:
                    shapes = [g.shapes[l] for l in key if l in g.shapes]
                    if not shapes:
                        continue
                    pts = np.concatenate([shapes[0]] + [s[1:] for s in shapes[1:]])
                    s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(pts, axis=0).T))])
                    sumo_len = g.lengths.get(key[0], 0.0)
                    ratio = (np.hypot(*np.diff(shapes[0], axis=0).T).sum() / sumo_len) if sumo_len > 0 else 1.0
                    cached = self._path_cache[key] = (pts, s, ratio)
                    if len(self._path_cache) > 5000:
                        self._path_cache.clear()
                pts, s, ratio = cached
                q = float(state.lane_pos[i]) * ratio - self.half_length + d
                out[i, :, 0] = np.interp(q, s, pts[:, 0])
                out[i, :, 1] = np.interp(q, s, pts[:, 1])
            return out

    class EnvRunner(FleetRunner):
        """FleetRunner driven step by step by a policy.

        Overrides (all additive, calling the base): ``_sumo_step`` (SUMO
        vehicles of cars not driven by trajectories follow the cars),
        ``_check_collisions`` and ``_check_message`` (per-car flags for the
        reward); and it wraps its world's ``extend_routes`` so a vehicle
        that SUMO refuses a new route (placed on a junction lane) is skipped.
        """

        def __init__(self, scenario, action_mode, k):
            super().__init__(scenario, None, agent=PolicyAgent(), progress=False)
            self.low = action_mode == "low"
            self.k = k

        def start(self):
            super().start()
            n = self.scenario.vehicles
            self.alive = np.ones(n, dtype=bool)
            self.collided = np.zeros(n, dtype=bool)
            self.violations = np.zeros(n, dtype=np.int64)
            if self.low:
                self.held[:] = True  # no trajectories: the cars are driven directly
                self.resume_held = False
            else:
                self.agent.steer[:] = True
            self.agent_half = self.world.controlled_type.length / 2
            world, base = self.world, type(self.world).extend_routes

            def extend_routes(ids):
                # Vehicles placed by moveToXY may sit on a junction lane that leads elsewhere,
                # where SUMO refuses new routes: extend them one by one, skipping refusals.
                followed = [self.sumo_ids[i] for i in np.flatnonzero(self.held)]  # ordered: world.rng draws
                n = base(world, [v for v in ids if v not in set(followed)])
                for v in followed:
                    try:
                        n += base(world, [v])
                    except TrafficError:
                        pass
                return n

            world.extend_routes = extend_routes

        # --- hooks ---------------------------------------------------------------
        def _sumo_step(self):
            follow = np.flatnonzero(self.held)
            if follow.size:
                d = self.fleet.dynamics
                h = self.agent_half
                for i in follow:
                    x = d.x[i] + h * np.cos(d.yaw[i])  # SUMO positions are front bumpers
                    y = d.y[i] + h * np.sin(d.yaw[i])
                    try:  # (keep_route 2: SUMO may give it another route; the world reads it anew)
                        self.world.move_to_xy(self.sumo_ids[i], float(x), float(y),
                                              float(90.0 - np.rad2deg(d.yaw[i])), keep_route=2)
                    except TrafficError:
                        pass  # off the map: SUMO keeps its last position
            super()._sumo_step()

        def _check_collisions(self, rec, t):
            super()._check_collisions(rec, t)
            n = self.fleet.n
            for a, b in self.last_pairs:
                if a < n:
                    self.collided[a] = True
                if b < n:
                    self.collided[b] = True

        def _check_message(self, t, t_w, pts, rec, live):
            super()._check_message(t, t_w, pts, rec, live)
            p0, p1 = pts[-2], pts[-1]
            dt = (int(t_w[-1]) - int(t_w[-2])) / 1e9
            k, a = segment_maxima(p0[:, :2], p0[:, 2:], p1[:, :2], p1[:, 2:], np.full(p0.shape[0], dt))
            self.violations += ((k >= 3.0) | (a >= 5.0)) & ~self.held

        # --- the env step --------------------------------------------------------
        def apply(self, actions: np.ndarray):
            fleet, t = self.fleet, self.fleet.t_ns
            live = np.flatnonzero(self.alive)
            if self.low:
                a = np.clip(np.nan_to_num(actions), -1.0, 1.0)
                for i in live:
                    fleet.send(m.VehicleCommandDirect(int(self.vehicle_ids[i]), m.header(t),
                                                      float(a[i, 0]), float(a[i, 1])))
            else:
                ag = self.agent
                ag.speed_factor[live] = np.clip(np.nan_to_num(actions[live, 0], nan=1.0), 0.0, 1.2)
                lane = np.nan_to_num(actions[live, 1])
                ag.lane_request[live] = np.where(lane > 1 / 3, 1, np.where(lane < -1 / 3, -1, 0))
            for i in np.flatnonzero(~self.alive):  # brake the cars that left
                fleet.send(m.VehicleCommandSpeedCurvature(int(self.vehicle_ids[i]), m.header(t), 0.0, 0.0))

        def env_step(self, actions: np.ndarray, weights: dict):
            d = self.fleet.dynamics
            odo0, v0, servo0 = d.odometer.copy(), d.v.copy(), d.applied[:, 1].copy()
            self.collided[:] = False
            self.violations[:] = 0
            self.apply(actions)
            self.step(STEP_TICKS)
            progress = d.odometer - odo0
            accel = (d.v - v0) / (STEP_TICKS * 0.02)
            dservo = d.applied[:, 1] - servo0
            deactivated = (self.fleet.stack.deactivated != 0) | (self.held & (not self.low))
            viol = self.violations.astype(float)
            col = self.collided.astype(float)
            comfort = weights["accel"] * np.abs(accel) + weights["servo"] * np.abs(dservo)
            reward = (weights["progress"] * progress - weights["collision"] * col
                      - weights["violation"] * (deactivated.astype(float) + viol) - comfort)
            terminated = (self.collided | deactivated) & self.alive
            was_alive = self.alive.copy()
            self.alive &= ~terminated
            gone = np.flatnonzero(terminated)
            if gone.size:
                t = self.fleet.t_ns
                for i in gone:
                    if self.low:  # coast first; Direct outranks the braking command for its 1 s
                        self.fleet.send(m.VehicleCommandDirect(int(self.vehicle_ids[i]), m.header(t), 0.0, 0.0))
                    self.fleet.send(m.VehicleCommandSpeedCurvature(int(self.vehicle_ids[i]), m.header(t), 0.0, 0.0))
                if not self.low:
                    self.world.hold([self.sumo_ids[i] for i in gone if not self.held[i]])
                    self.held[gone] = True
                    self.agent.steer[gone] = False
            info = np.stack([progress, col, deactivated.astype(float), viol,
                             self.fleet.mode.astype(float), comfort], axis=1)
            return reward, terminated, was_alive, info

        # --- observations --------------------------------------------------------
        def observe(self) -> np.ndarray:
            fleet, d = self.fleet, self.fleet.dynamics
            n, k = fleet.n, self.k
            c, s = np.cos(d.yaw), np.sin(d.yaw)

            def ego(dx, dy):  # world offsets (n, m) -> ego frame
                return c[:, None] * dx + s[:, None] * dy, -s[:, None] * dx + c[:, None] * dy

            err = fleet.stack.tracking_error
            mode = np.eye(5)[np.clip(fleet.mode, 0, 4)]
            ego_f = np.column_stack([d.v, d.yaw_rate, d.accel_forward, d.applied[:, 0], d.applied[:, 1],
                                     np.nan_to_num(err), np.isfinite(err), mode])
            # planned points after the car's time
            plan_f = np.zeros((n, PLAN_POINTS, 3))
            if not self.low:
                first = int(np.searchsorted(self.plan.t_ns, fleet.t_ns, side="right"))
                pts = self.plan.points[first:first + PLAN_POINTS]  # (P', n, 4)
                if pts.shape[0]:
                    idx = np.minimum(np.arange(PLAN_POINTS), pts.shape[0] - 1)
                    p = pts[idx].transpose(1, 0, 2)
                    ex, ey = ego(p[:, :, 0] - d.x[:, None], p[:, :, 1] - d.y[:, None])
                    plan_f = np.stack([ex, ey, np.hypot(p[:, :, 2], p[:, :, 3])], -1)
                    plan_f[self.held] = 0.0
            lane = self.agent.lane_ahead(self.world.controlled_state, LANE_AHEAD)
            lx, ly = ego(lane[:, :, 0] - d.x[:, None], lane[:, :, 1] - d.y[:, None])
            lane_f = np.stack([lx, ly], -1)
            nb_f = self._neighbours(ego)
            obs = np.concatenate([ego_f, plan_f.reshape(n, -1), lane_f.reshape(n, -1), nb_f.reshape(n, -1)], axis=1)
            return np.nan_to_num(obs, nan=0.0, posinf=0.0, neginf=0.0)

        def _background_now(self):
            """Background centres, yaws and velocities at the cars' time (NaN rows: absent)."""
            h, m_ = self.bg_history, len(self.world.background)

            def entry(j):  # the first entry can predate the background's insertion: all absent
                if len(h) > j and h[j][0].size == m_:
                    return h[j]
                return (np.full(m_, np.nan),) * 3

            bx, by, byaw = entry(0)
            nx, ny, _ = entry(1)
            dt = self.step_ns / 1e9
            vx, vy = np.nan_to_num((nx - bx) / dt), np.nan_to_num((ny - by) / dt)
            return bx, by, byaw, vx, vy

        def _neighbours(self, ego):
            from scipy.spatial import cKDTree

            d = self.fleet.dynamics
            n, k = d.x.size, self.k
            out = np.zeros((n, k, NB_DIM))
            if k == 0:
                return out
            bx, by, byaw, bvx, bvy = self._background_now()
            ok = np.isfinite(bx) & np.isfinite(bvx) & np.isfinite(bvy)
            x = np.concatenate([d.x, bx[ok]])
            y = np.concatenate([d.y, by[ok]])
            yaw = np.concatenate([d.yaw, byaw[ok]])
            vx = np.concatenate([d.v * np.cos(d.yaw), bvx[ok]])
            vy = np.concatenate([d.v * np.sin(d.yaw), bvy[ok]])
            is_car = np.concatenate([np.ones(n), np.zeros(int(ok.sum()))])
            m_ = x.size
            kk = min(k + 1, m_)
            dist, idx = cKDTree(np.column_stack([x, y])).query(np.column_stack([d.x, d.y]), k=kk,
                                                              distance_upper_bound=NEIGHBOUR_RADIUS)
            dist, idx = dist.reshape(n, kk), idx.reshape(n, kk)
            valid = np.isfinite(dist) & (idx < m_) & (idx != np.arange(n)[:, None])
            order = np.argsort(~valid, axis=1, kind="stable")  # valid ones first, nearest first
            idx = np.take_along_axis(idx, order, 1)[:, :k]
            valid = np.take_along_axis(valid, order, 1)[:, :k]
            j = np.where(valid, idx, 0)
            ex, ey = ego(x[j] - d.x[:, None], y[j] - d.y[:, None])
            evx, evy = ego(vx[j] - (d.v * np.cos(d.yaw))[:, None], vy[j] - (d.v * np.sin(d.yaw))[:, None])
            ryaw = yaw[j] - d.yaw[:, None]
            feats = np.stack([ex, ey, np.cos(ryaw), np.sin(ryaw), evx, evy, np.ones_like(ex), is_car[j]], -1)
            w = valid.shape[1]
            out[:, :w] = np.where(valid[..., None], feats, 0.0)
            return out

        def state(self) -> np.ndarray:
            d = self.fleet.dynamics
            cars = np.column_stack([d.x, d.y, np.cos(d.yaw), np.sin(d.yaw), d.v, d.yaw_rate, self.alive])
            bx, by, byaw, _, _ = self._background_now()
            present = np.isfinite(bx)
            bg = np.column_stack([bx, by, np.cos(byaw), np.sin(byaw), present]) if bx.size else np.zeros((0, 5))
            st = np.concatenate([cars.ravel(), bg.ravel()])
            return np.clip(np.nan_to_num(st), -STATE_BOUND, STATE_BOUND).astype(np.float32)

        def place(self, i: int, x: float, y: float, yaw: float) -> None:
            """Put a car at rest at a pose (test and set-up helper; meant for low mode)."""
            self.fleet.place([int(self.vehicle_ids[i])], x, y, yaw)

    return EnvRunner


class _Renderer:
    """Lanes once, cars per frame (matplotlib Agg, no pyplot)."""

    def __init__(self, shapes: dict, size_px=(640, 640)):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.figure import Figure

        self.fig = Figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_axes([0, 0, 1, 1])
        lines = [s for k, s in shapes.items() if len(s) >= 2]
        ax.add_collection(LineCollection(lines, colors="0.75", linewidths=1.0))
        allpts = np.concatenate(lines) if lines else np.zeros((1, 2))
        lo, hi = allpts.min(0) - 0.2, allpts.max(0) + 0.2
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.axis("off")
        self.cars = PolyCollection([], facecolors="tab:blue", edgecolors="k", linewidths=0.5)
        self.bg = PolyCollection([], facecolors="0.4", edgecolors="k", linewidths=0.5)
        ax.add_collection(self.cars)
        ax.add_collection(self.bg)

    def frame(self, car_xyyaw, alive, bg_xyyaw) -> np.ndarray:
        from cpm_traffic.sim.collisions import box_corners

        def polys(x, y, yaw):
            ok = np.isfinite(x)
            return np.asarray(box_corners(x[ok], y[ok], yaw[ok])).reshape(-1, 4, 2) if ok.any() else []

        self.cars.set_verts(polys(*car_xyyaw))
        self.cars.set_facecolors(np.where(alive[:, None], [[0.12, 0.47, 0.71, 1.0]], [[0.84, 0.15, 0.16, 1.0]]))
        self.bg.set_verts(polys(*bg_xyyaw))
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()


def _worker(conn, env_cfg: dict) -> None:
    """Serve one env: each request is (command, *args); each answer ("ok", value) or ("error", text)."""
    EnvRunner = _make_runner_classes()
    runner = None
    renderer = None
    weights = {**REWARD, **(env_cfg.get("reward") or {})}
    busy = 0.0
    try:
        while True:
            try:
                msg = conn.recv()
            except (EOFError, OSError):
                break
            cmd, args = msg[0], msg[1:]
            try:
                if cmd == "close":
                    conn.send(("ok", None))
                    break
                if cmd == "reset":
                    (seed,) = args
                    if runner is not None:
                        runner.world.close()
                    sc = from_dict(env_cfg["scenario"]).override(seed=int(seed))
                    runner = EnvRunner(sc, env_cfg["action_mode"], env_cfg["neighbours"])
                    runner.start()
                    renderer = None
                    conn.send(("ok", (runner.observe(), runner.state())))
                elif cmd == "step":
                    t0 = time.perf_counter()
                    (actions,) = args
                    reward, terminated, was_alive, info = runner.env_step(actions, weights)
                    reply = ("ok", (runner.observe(), reward, terminated, info, runner.state()))
                    busy += time.perf_counter() - t0
                    conn.send(reply)
                elif cmd == "busy":  # seconds spent computing steps (the rest of a round trip is the Pipe)
                    conn.send(("ok", busy))
                elif cmd == "render":
                    if renderer is None:
                        renderer = _Renderer(runner.world.lane_shapes())
                    d = runner.fleet.dynamics
                    bx, by, byaw, _, _ = runner._background_now()
                    conn.send(("ok", renderer.frame((d.x, d.y, d.yaw), runner.alive, (bx, by, byaw))))
                elif cmd == "place":
                    runner.place(*args)
                    conn.send(("ok", runner.observe()))
                else:
                    raise ValueError(f"unknown command {cmd!r}")
            except Exception:
                conn.send(("error", traceback.format_exc()))
    finally:
        if runner is not None:
            try:
                runner.world.close()
            except Exception:
                pass
        conn.close()


def _shutdown(proc, conn) -> None:
    """Stop a worker (finalizer: must not hold the env)."""
    try:
        if proc.is_alive():
            conn.send(("close",))
            if conn.poll(5.0):
                conn.recv()
    except (OSError, EOFError, BrokenPipeError):
        pass
    try:
        conn.close()
    except OSError:
        pass
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join(5.0)
    if proc.is_alive():
        proc.kill()
        proc.join()


# ======================================================================================
# Main side: the PettingZoo env
# ======================================================================================

class CpmParallelEnv(ParallelEnv):
    """The fleet as a PettingZoo ParallelEnv; see the module docstring."""

    metadata = {"name": "cpm_traffic_v0", "render_modes": ["rgb_array"], "render_fps": 5, "is_parallelizable": True}

    def __init__(self, **config):
        env_cfg = {k: config.pop(k) for k in ENV_KEYS if k in config}
        self.action_mode = env_cfg.get("action_mode", "high")
        if self.action_mode not in ("high", "low"):
            raise ScenarioError(f"action_mode {self.action_mode!r}: use 'high' or 'low'")
        self.max_cycles = int(env_cfg.get("max_cycles", 500))
        self.render_mode = env_cfg.get("render_mode")
        if self.render_mode not in (None, "rgb_array"):
            raise ScenarioError(f"render_mode {self.render_mode!r}: use None or 'rgb_array'")
        self.k = int(env_cfg.get("neighbours", 4))
        base = {"vehicles": 20, "record_states": False}
        if self.action_mode == "low":
            # low-level actions move the SUMO vehicles onto the cars (moveToXY), which the
            # intersection manager's space bookkeeping does not follow
            base["intersection_manager"] = False
        base.update(config)
        if "seed" in env_cfg:
            base["seed"] = env_cfg["seed"]
        self.scenario = from_dict(base)  # checks every key here, not in the worker
        self._cfg = {"scenario": {**base, "seed": self.scenario.seed}, "action_mode": self.action_mode,
                     "neighbours": self.k, "reward": env_cfg.get("reward")}
        n = self.scenario.vehicles
        self.possible_agents = [f"cpm_{i}" for i in range(n)]
        self.agents = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        lo, hi = obs_bounds(self.k)
        self._obs_space = spaces.Box(lo, hi, dtype=np.float32)
        if self.action_mode == "high":
            self._act_space = spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.2, 1.0], np.float32))
            self._default_action = np.array([1.0, 0.0])
        else:
            self._act_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
            self._default_action = np.zeros(2)
        self.observation_spaces = {a: self._obs_space for a in self.possible_agents}
        self.action_spaces = {a: self._act_space for a in self.possible_agents}
        sdim = 7 * n + 5 * self.scenario.background
        self.state_space = spaces.Box(-STATE_BOUND, STATE_BOUND, shape=(sdim,), dtype=np.float32)
        self._seeds = np.random.default_rng(self.scenario.seed)
        self._next_seed = self.scenario.seed
        self._proc = None
        self._conn = None
        self._finalizer = None
        self._state = np.zeros(sdim, dtype=np.float32)
        self._alive = np.zeros(n, dtype=bool)
        self.num_steps = 0

    # --- spaces ---------------------------------------------------------------------

    def observation_space(self, agent):
        return self.observation_spaces[agent]

    def action_space(self, agent):
        return self.action_spaces[agent]

    # --- worker ---------------------------------------------------------------------

    def _ensure_worker(self):
        if self._proc is not None and self._proc.is_alive():
            return
        ctx = mp.get_context("spawn")
        parent, child = ctx.Pipe()
        proc = ctx.Process(target=_worker, args=(child, self._cfg), daemon=True, name="cpm_traffic-env")
        proc.start()
        child.close()
        self._proc, self._conn = proc, parent
        self._finalizer = weakref.finalize(self, _shutdown, proc, parent)

    def _call(self, *msg):
        self._conn.send(msg)
        try:
            status, value = self._conn.recv()
        except EOFError:
            raise RuntimeError(f"cpm_traffic env worker died (exit code {self._proc.exitcode})") from None
        if status != "ok":
            raise RuntimeError(f"cpm_traffic env worker failed:\n{value}")
        return value

    def close(self):
        """Stop the worker process (also done on garbage collection and at exit)."""
        if self._finalizer is not None:
            self._finalizer()
        self._proc = self._conn = self._finalizer = None
        self.agents = []

    # --- the API --------------------------------------------------------------------

    def _obs_dict(self, obs, agents):
        lo, hi = self._obs_space.low, self._obs_space.high
        obs = np.clip(obs.astype(np.float32), lo, hi)
        return {a: obs[self._index[a]] for a in agents}

    def reset(self, seed=None, options=None):
        if seed is not None:
            self._seeds = np.random.default_rng(seed)
            episode_seed = int(seed) % (2**31 - 1)
        else:
            episode_seed = self._next_seed
        self._next_seed = int(self._seeds.integers(0, 2**31 - 1))
        self._ensure_worker()
        obs, self._state = self._call("reset", episode_seed)
        self.episode_seed = episode_seed
        self.agents = list(self.possible_agents)
        self._alive[:] = True
        self.num_steps = 0
        return self._obs_dict(obs, self.agents), {a: {} for a in self.agents}

    def step(self, actions):
        acts = np.tile(self._default_action, (len(self.possible_agents), 1))
        for a, act in actions.items():
            i = self._index.get(a)
            if i is not None and self._alive[i]:
                acts[i] = np.asarray(act, dtype=float).reshape(2)
        obs, reward, terminated, info, self._state = self._call("step", acts)
        self.num_steps += 1
        live = self.agents
        trunc = self.num_steps >= self.max_cycles
        obs_d = self._obs_dict(obs, live)
        rew = {a: float(reward[self._index[a]]) for a in live}
        term = {a: bool(terminated[self._index[a]]) for a in live}
        truncs = {a: trunc and not term[a] for a in live}
        infos = {}
        for a in live:
            p, col, deact, viol, mode, comfort = info[self._index[a]]
            infos[a] = {"progress": float(p), "collided": bool(col), "deactivated": bool(deact),
                        "violations": int(viol), "mode": int(mode), "comfort": float(comfort)}
        self.agents = [a for a in live if not (term[a] or truncs[a])]
        for a in live:
            if term[a] or truncs[a]:
                self._alive[self._index[a]] = False
        return obs_d, rew, term, truncs, infos

    def state(self) -> np.ndarray:
        return self._state.copy()

    def render(self):
        if self.render_mode is None:
            import gymnasium

            gymnasium.logger.warn("render() without render_mode: pass render_mode='rgb_array'")
            return None
        return self._call("render")

    def save_png(self, path) -> Path:
        """Write the current frame to a PNG file."""
        from matplotlib.image import imsave

        path = Path(path)
        frame = self._call("render")
        imsave(path, frame)
        return path

    def place_car(self, agent: str, x: float, y: float, yaw: float):
        """Put a car at rest at a pose (for tests and set-ups, in low mode); returns the observations."""
        obs = self._call("place", self._index[agent], float(x), float(y), float(yaw))
        return self._obs_dict(obs, self.agents)


def parallel_env(**config) -> CpmParallelEnv:
    """The fleet as a PettingZoo ParallelEnv (see the module docstring for the config)."""
    return CpmParallelEnv(**config)


def env(**config):
    """The AEC version (PettingZoo's conversion), for tools that want one."""
    from pettingzoo.utils.conversions import parallel_to_aec

    return parallel_to_aec(parallel_env(**config))


raw_env = parallel_env
