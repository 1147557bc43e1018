"""The SUMO-twin supervisor: holds the twins of cars that stopped, and lets them drive on again.

Every controlled car has a twin in SUMO that runs the lead ahead of it. A car
that leaves trajectory mode (deactivated, stopped, its twin teleported or
gone) stands where it is, so its twin is held still in SUMO and the traffic
behind it queues instead of driving into it; the cars whose trajectories
(already sent) lead into a stopped car are sent a speed-0 command and held
in their turn (:meth:`TwinSupervisor.hold`).

A held car that stood still ``RESUME_AFTER_NS`` drives on, in two steps
(:meth:`TwinSupervisor.resume_standing`): its twin is put back where the car
stands, then the car's points creep onto the twin's and SUMO is let go. A
car that cannot be resumed (blind, taken over, unreachable, deactivated again
after ``MAX_RESUMES``) stays held, its twin put back once so SUMO queues the
others behind it.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.planning.agent import Agent
from cpm_traffic.sim.collisions import find_overlaps
from cpm_traffic.trajectory.shaping import PlanBuffer
from cpm_traffic.traffic.provider import TrafficError, TrafficProvider
from cpm_traffic.vehicle.command_stack import Deactivation, Mode
from cpm_traffic.vehicle.fleet_interface import Fleet

_TRAJECTORY = int(Mode.TRAJECTORY)  #: (a plain int: comparing an array with the enum member costs more)
S_NS = 1_000_000_000
STOP_MARGIN = 0.05  #: m around a stopped car that a planned box must not reach
RESUME_AFTER_NS = 2 * S_NS  #: a held car that stood still this long drives on
MOVE_TOLERANCE = 0.10  #: m; a twin put back farther from its car than this is put back again, its car stays held
MAX_RESUMES = 1  #: a car deactivated again after this many resumes stays held
#: cars out of trajectory mode for these reasons are resumed: not deactivated, or a segment beyond a limit
RESUMABLE = (int(Deactivation.NONE), int(Deactivation.CURVATURE_LIMIT), int(Deactivation.ACCELERATION_LIMIT))


class TwinSupervisor:
    """Which cars are held, and their twins in SUMO (see the module docstring). Arrays: one row per car."""

    def __init__(self, world: TrafficProvider, fleet: Fleet, agent: Agent, plan: PlanBuffer, sumo_ids: list[str],
                 stats: dict, settle_ns: int):
        self.world, self.fleet, self.agent, self.plan = world, fleet, agent, plan
        self.sumo_ids = sumo_ids
        self.vehicle_ids = fleet.vehicle_ids
        self.stats = stats
        self.settle_ns = settle_ns  #: how long a put-back twin stays held before its car drives on
        n = len(sumo_ids)
        self.held = np.zeros(n, dtype=bool)
        self.standing_since = np.full(n, -1, dtype=np.int64)  # held cars: when they stood still
        self.no_resume = np.zeros(n, dtype=bool)  # unreachable or gone from SUMO: stays held
        self.replaced = np.zeros(n, dtype=bool)  # a car that stays held: its twin put back once
        self.settle_at = np.full(n, -1, dtype=np.int64)  # resuming: when its twin was put back
        self.resumes = np.zeros(n, dtype=np.int64)
        self._moving: dict = {}  # twins put back this step: row -> ((lane, pos) before, asked front x, y)
        self.resume_held = True  #: (off where cars are held on purpose: the env's low action mode)

    # --- holding -------------------------------------------------------------------

    def modes_changed(self, mode: np.ndarray, rec) -> None:
        """A car that is not following its trajectory must not be driven on by SUMO, and the
        cars whose trajectories (already sent, SUMO runs ahead) lead into it must stop too."""
        off = mode != _TRAJECTORY
        if not np.count_nonzero(off):  # (every car follows its trajectory: none to hold; checked every tick)
            return
        newly = off & ~self.held
        if newly.any():  # blind, taken over or off its track: not resumed (the lab's operator decides)
            why = self.fleet.deactivation_reasons
            if why is not None:
                self.no_resume |= newly & ~np.isin(np.asarray(why), RESUMABLE)
            # a car that keeps deactivating where it is resumed (a corner too tight to drive) stays
            again = newly & (self.resumes >= MAX_RESUMES)
            self.no_resume |= again if why is None else again & (np.asarray(why) != int(Deactivation.NONE))
        self.hold(newly, rec)

    def hold(self, newly: np.ndarray, rec) -> None:
        """Hold the cars ``newly`` (their SUMO twins stop), then in turn the cars whose trajectories lead into them."""
        while newly.any():
            self.world.hold([self.sumo_ids[i] for i in np.flatnonzero(newly)])
            self.held |= newly
            newly = self.stop_followers(newly, rec)

    def stop(self, row: int, no_resume: bool, rec) -> None:
        """Stop car ``row`` where it is (a speed-0 command) and hold it; with ``no_resume`` it stays held."""
        if no_resume:
            self.no_resume[row] = True
        if self.held[row]:
            return
        vid = int(self.vehicle_ids[row])
        self.fleet.send_stop(vid)
        newly = np.zeros_like(self.held)
        newly[row] = True
        self.hold(newly, rec)

    def hold_again(self) -> None:
        """Hold the held cars' twins again after a SUMO step (a grant of the intersection manager
        releases its own holds: keep ours)."""
        if self.resume_held and np.count_nonzero(self.held):
            self.world.hold([self.sumo_ids[i] for i in np.flatnonzero(self.held)])

    def stop_followers(self, stopped: np.ndarray, rec) -> np.ndarray:
        """Stop the moving cars whose sent trajectories come within ``STOP_MARGIN`` of a stopped car.

        The stopped cars stand where they are (their SUMO twins are up to the lead ahead), so
        each following car's planned positions (the sent points from now on) are checked
        against their boxes; a car that would reach one is sent a SpeedCurvature command
        (speed 0, which takes precedence over its trajectory) and is held in its turn.
        Returns the cars stopped this way.
        """
        d, t = self.fleet.poses(), self.fleet.t_ns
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
        margin = STOP_MARGIN + float(np.max(d.speed[rows] ** 2)) / 4.0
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
            self.fleet.send_stop(vid)
            self.stats["emergency_stops"] += 1
            if rec is not None:
                rec.record_event(t, vid, "emergency_stop", 0.0, "its trajectory leads into a stopped car")
        return out

    def before_send(self, rec, t: int) -> None:
        """Before a window is sent: resume the cars that may drive on, then check the stopped cars
        against the plans about to be sent (a stopped car may still have been braking when it
        stopped; later plans reach further)."""
        self.resume_standing(rec, t)
        if self.held.any():
            self.hold(self.stop_followers(self.held.copy(), rec), rec)

    # --- resuming ------------------------------------------------------------------

    def resume_standing(self, rec, t) -> None:
        """Held cars that have stood still ``RESUME_AFTER_NS`` drive on, in two steps. First their SUMO
        twins are put back where the cars stand (a held twin stopped up to the lead ahead of its car;
        put back together, the twins keep the cars' own order) and stay held there for a lead. Then
        the car's points, from the newest past one on, creep from where the car stands onto its
        twin's (a few millimetres per point: the twin stands on the smoothed lane, the car within
        its tracking error of it), and SUMO drives it on (a new trajectory within the limits also
        lifts a deactivation)."""
        if not self.resume_held:
            return
        if not self.held.any() and not (self.settle_at >= 0).any():  # (nothing held, nothing settling)
            self.standing_since[:] = -1
            return
        d = self.fleet.poses()
        standing = self.held & (np.abs(d.speed) < 1e-3)
        self.standing_since[~standing] = -1
        self.standing_since[standing & (self.standing_since < 0)] = t
        half = self.world.controlled_type.length / 2
        first = max(int(np.searchsorted(self.plan.t_ns, t, side="right")) - 1, 0)
        # second step: the plan now follows the put-back twin; creep onto it and release
        ready = (self.settle_at >= 0) & (t - self.settle_at >= self.settle_ns)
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
        d = self.fleet.poses()
        sid = self.sumo_ids[i]
        x, y, yaw = float(d.x[i]), float(d.y[i]), float(d.yaw[i])
        fx, fy = x + half * np.cos(yaw), y + half * np.sin(yaw)
        try:
            was = (self.world.vehicle_lane(sid), self.world.vehicle_lane_position(sid))
            self.world.move_to_xy(sid, fx, fy, float((90.0 - np.degrees(yaw)) % 360.0), keep_route=1)
        except TrafficError:
            return False
        self._moving[i] = (was, fx, fy)  # checked after the next SUMO step (see check_moves)
        self.world.changed([sid])
        self.agent.moved([sid])
        return True

    @property
    def moving(self) -> set[str]:
        """SUMO ids of the twins put back this step (their subscribed states may be stale after the step)."""
        return {self.sumo_ids[i] for i in self._moving}

    def check_moves(self, rec) -> None:
        """After a SUMO step: a twin SUMO put somewhere else than asked (the lab map's lanes lie a car's
        width apart, and its route may pass close by twice) goes back where it was; its car is not resumed."""
        for i, ((lane, pos), fx, fy) in sorted(self._moving.items()):
            sid = self.sumo_ids[i]
            if sid not in self.world.present:
                continue
            px, py = self.world.vehicle_position(sid)
            if np.hypot(px - fx, py - fy) <= MOVE_TOLERANCE:
                continue
            try:
                self.world.move_to(sid, lane, pos)
            except TrafficError:
                pass
            self.world.changed([sid])
            self.agent.moved([sid])
            self.no_resume[i], self.replaced[i], self.settle_at[i] = True, True, -1
            self.stats["resume_failed"] += 1
            if rec is not None:
                rec.record_event(self.fleet.t_ns, int(self.vehicle_ids[i]), "resume_failed",
                                 float(np.hypot(px - fx, py - fy)),
                                 "SUMO put its twin elsewhere; it stays held")
        self._moving = {}
