"""Observations: what each agent sees, as objects a user can replace (the env's ``observation=``).

An :class:`Observation` says its per-agent space (:meth:`Observation.space`, built in the
caller's process) and turns the simulation into one array per agent
(:meth:`Observation.observe`; :meth:`Observation.observe_fleet` gives them as one array, a
row per car, which the worker sends; both run in the env's worker process, so an observation given to the
env must be picklable: a module-level class or an instance of one). ``observe`` gets an
:class:`~cpm_traffic.rl.simulation.EnvRunner`; what it may read is listed there (cars' poses
and dynamics, SUMO's vehicles, the plan buffer, the agent's lane geometry, the background).

``observation=`` takes a name of :data:`OBSERVATIONS`, an ``Observation`` subclass (made with
no arguments) or an instance. The default, ``"kinematics"``:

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

Positions and velocities are in the ego car's frame (x forward, y left), clipped to the space.
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

PLAN_POINTS = 8
LANE_AHEAD = (0.0, 0.5, 1.0, 1.5, 2.0, 3.0)
NEIGHBOUR_RADIUS = 3.0
EGO_DIM = 12
NB_DIM = 8


class Observation:
    """Base of the env's observations; subclass it and write :meth:`space` and :meth:`observe`."""

    def space(self) -> spaces.Space:
        """The space of one agent's observation (the same for every agent)."""
        raise NotImplementedError

    def observe(self, state) -> dict[str, np.ndarray]:
        """One observation per agent name of ``state.agent_names`` (every car, alive or not)."""
        raise NotImplementedError

    def observe_fleet(self, state):
        """The observation of every car as one array (one row per car, in the order of
        ``state.agent_names``), or, for a space rows cannot hold, the dict of :meth:`observe`.
        The env's worker sends this (one array is one pickle, where a dict of arrays is one
        per car); the default stacks :meth:`observe` for a Box space."""
        obs = self.observe(state)
        if isinstance(self._box(), spaces.Box):
            return np.stack([np.asarray(obs[a]) for a in state.agent_names])
        return obs

    def _box(self):
        sp = self.__dict__.get("_space")
        if sp is None:
            sp = self._space = self.space()
        return sp

    def clip_rows(self, rows: np.ndarray) -> np.ndarray:
        """Rows (one per car) as float32, NaN and infinities zeroed, clipped into :meth:`space`
        when it is a Box (the space is made once: a gymnasium Box costs milliseconds to build)."""
        sp = self._box()
        rows = np.nan_to_num(np.asarray(rows, dtype=np.float32), nan=0.0, posinf=0.0, neginf=0.0)
        if isinstance(sp, spaces.Box):
            rows = np.clip(rows, sp.low, sp.high).astype(sp.dtype)
        return rows

    def per_agent(self, state, rows: np.ndarray) -> dict[str, np.ndarray]:
        """Rows (one per car, in the order of ``state.agent_names``) as the dict ``observe`` returns,
        clipped into :meth:`space` when it is a Box (the space is made once: a gymnasium Box
        costs milliseconds to build)."""
        rows = self.clip_rows(rows)
        return dict(zip(state.agent_names, rows))


def obs_dim(k: int) -> int:
    return EGO_DIM + 3 * PLAN_POINTS + 2 * len(LANE_AHEAD) + NB_DIM * k


def obs_bounds(k: int) -> tuple[np.ndarray, np.ndarray]:
    """Per-feature bounds of the kinematics observation (generous; values are clipped into them)."""
    ego_hi = [3.0, 10.0, 20.0, 1.0, 1.0, 2.0, 1.0] + [1.0] * 5
    ego_lo = [-3.0, -10.0, -20.0, -1.0, -1.0, 0.0, 0.0] + [0.0] * 5
    plan_hi, plan_lo = [6.0, 6.0, 3.0] * PLAN_POINTS, [-6.0, -6.0, 0.0] * PLAN_POINTS
    lane_hi = [10.0, 10.0] * len(LANE_AHEAD)
    nb_hi = [NEIGHBOUR_RADIUS, NEIGHBOUR_RADIUS, 1.0, 1.0, 6.0, 6.0, 1.0, 1.0] * k
    nb_lo = [-NEIGHBOUR_RADIUS, -NEIGHBOUR_RADIUS, -1.0, -1.0, -6.0, -6.0, 0.0, 0.0] * k
    hi = np.array(ego_hi + plan_hi + lane_hi + nb_hi, dtype=np.float32)
    lo = np.array(ego_lo + plan_lo + [-v for v in lane_hi] + nb_lo, dtype=np.float32)
    return lo, hi


class KinematicsObservation(Observation):
    """Ego state, planned points, lane ahead and the ``neighbours`` nearest vehicles (module docstring)."""

    def __init__(self, neighbours: int = 4):
        if int(neighbours) != neighbours or neighbours < 0:
            raise ValueError(f"neighbours = {neighbours!r}: must be a whole number >= 0")
        self.k = int(neighbours)

    def space(self) -> spaces.Box:
        lo, hi = obs_bounds(self.k)
        return spaces.Box(lo, hi, dtype=np.float32)

    def observe(self, state) -> dict[str, np.ndarray]:
        return self.per_agent(state, self.rows(state))

    def observe_fleet(self, state) -> np.ndarray:
        if type(self).observe is not KinematicsObservation.observe:  # a subclass's observe decides
            return Observation.observe_fleet(self, state)
        return self.clip_rows(self.rows(state))

    def rows(self, state) -> np.ndarray:
        """The observation as one row per car (unclipped)."""
        fleet, d = state.fleet, state.fleet.dynamics
        n = fleet.n
        c, s = np.cos(d.yaw), np.sin(d.yaw)

        def ego(dx, dy):  # world offsets (n, m) -> ego frame
            return c[:, None] * dx + s[:, None] * dy, -s[:, None] * dx + c[:, None] * dy

        err = fleet.stack.tracking_error
        mode = np.eye(5)[np.clip(fleet.mode, 0, 4)]
        ego_f = np.column_stack([d.v, d.yaw_rate, d.accel_forward, d.applied[:, 0], d.applied[:, 1],
                                 np.nan_to_num(err), np.isfinite(err), mode])
        plan_f = np.zeros((n, PLAN_POINTS, 3))
        if not state.low:  # planned points after the car's time
            plan = state.plan
            first = int(np.searchsorted(plan.t_ns, fleet.t_ns, side="right"))
            pts = plan.points[first:first + PLAN_POINTS]  # (P', n, 4)
            if pts.shape[0]:
                idx = np.minimum(np.arange(PLAN_POINTS), pts.shape[0] - 1)
                p = pts[idx].transpose(1, 0, 2)
                ex, ey = ego(p[:, :, 0] - d.x[:, None], p[:, :, 1] - d.y[:, None])
                plan_f = np.stack([ex, ey, np.hypot(p[:, :, 2], p[:, :, 3])], -1)
                plan_f[state.held] = 0.0
        lane = state.agent.lane_ahead(state.world.controlled_state, LANE_AHEAD)
        lx, ly = ego(lane[:, :, 0] - d.x[:, None], lane[:, :, 1] - d.y[:, None])
        lane_f = np.stack([lx, ly], -1)
        nb_f = self._neighbours(state, ego)
        return np.concatenate([ego_f, plan_f.reshape(n, -1), lane_f.reshape(n, -1), nb_f.reshape(n, -1)], axis=1)

    def _neighbours(self, state, ego):
        from scipy.spatial import cKDTree

        d = state.fleet.dynamics
        n, k = d.x.size, self.k
        out = np.zeros((n, k, NB_DIM))
        if k == 0:
            return out
        bx, by, byaw, bvx, bvy = state.background_now()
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


class TaskObservation(KinematicsObservation):
    """The kinematics observation followed by a task's features (:mod:`cpm_traffic.rl.tasks`),
    read from ``state.task`` (the task the worker runs)."""

    def __init__(self, neighbours: int = 4, bounds: tuple | None = None):
        super().__init__(neighbours)
        lo, hi = bounds if bounds is not None else (np.zeros(0), np.zeros(0))
        self.extra_lo, self.extra_hi = np.asarray(lo, np.float32), np.asarray(hi, np.float32)

    def space(self) -> spaces.Box:
        lo, hi = obs_bounds(self.k)
        return spaces.Box(np.concatenate([lo, self.extra_lo]), np.concatenate([hi, self.extra_hi]), dtype=np.float32)

    def observe(self, state) -> dict[str, np.ndarray]:
        return dict(zip(state.agent_names, self._task_rows(state)))

    def observe_fleet(self, state) -> np.ndarray:
        if type(self).observe is not TaskObservation.observe:  # a subclass's observe decides
            return Observation.observe_fleet(self, state)
        return self._task_rows(state)

    def _task_rows(self, state) -> np.ndarray:
        extra = np.asarray(state.task.features(state), dtype=float).reshape(len(state.agent_names), -1)
        return self.clip_rows(np.concatenate([self.rows(state), extra], axis=1))


#: name -> factory(neighbours) of the built-in observations
OBSERVATIONS = {"kinematics": KinematicsObservation}


def make_observation(spec, neighbours: int = 4) -> Observation:
    """The observation ``spec`` names: a name of :data:`OBSERVATIONS`, an Observation subclass or instance."""
    if isinstance(spec, Observation):
        return spec
    if isinstance(spec, type) and issubclass(spec, Observation):
        return spec()
    if isinstance(spec, str) and spec in OBSERVATIONS:
        return OBSERVATIONS[spec](neighbours=neighbours)
    raise ValueError(f"observation = {spec!r}: use one of {sorted(OBSERVATIONS)}, an Observation subclass "
                     "or an instance of one")
