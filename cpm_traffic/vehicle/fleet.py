"""Simulated CPM cars: command stack -> controllers -> dynamics, with simulated positioning.

:class:`SimulatedFleet` is the in-process vehicle link: the fleet runner
sends command messages (or trajectory arrays) to vehicle ids and reads the
cars' states back, exactly as it would over DDS. Every tick (20 ms) runs,
for all cars at once: positioning fixes -> on-car state estimate -> command
stack (mode, controller) -> dynamics.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from cpm_traffic.kernels.fleet_tick import TICK_DONE, _tick_kernel
from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.command_stack import (
    _NO_GAINS, CRAWL_LOOKAHEAD_NS, CommandStack, StackConfig, StackEvent, TrajectoryTracker,
)
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, DT_NS, FleetDynamics, ModelParameters, model_array
from cpm_traffic.vehicle.fleet_interface import Fleet, FleetPoses
from cpm_traffic.vehicle.positioning import NO_FIX_AGE_NS, Positioning, PositioningConfig, StateEstimator

#: Vehicles stamp their messages valid_after = create + 60 ms.
STATE_VALID_AFTER_NS = 60_000_000

_F8 = np.dtype(np.float64)
_NO_MODEL = model_array(DEFAULT_PARAMETERS)  #: the kernel's tracker parameters when the stack runs the tracker


class SimulatedFleet(Fleet):
    """A fleet of simulated CPM cars, one array row per car (the :class:`Fleet` interface in process;
    ``stack`` and ``dynamics`` are its own command stack and true dynamics, for tests and the RL env)."""

    is_real = False

    def __init__(
        self,
        vehicle_ids: Sequence[int],
        *,
        seed: int = 0,
        positioning: PositioningConfig = PositioningConfig(),
        params: ModelParameters = DEFAULT_PARAMETERS,
        stack_config: StackConfig = StackConfig(),
        t0_ns: int = 0,
        tracker=None,
    ):
        """``tracker``: the trajectory controller of every car (a ``vehicle.controllers.Tracker``;
        None: the default, compiled one)."""
        self.vehicle_ids = np.array([int(v) for v in vehicle_ids], dtype=np.int64)
        n = self.n = self.vehicle_ids.size
        self.rng = np.random.default_rng(seed)
        self.params = params
        self.stack = CommandStack(self.vehicle_ids, params, stack_config, tracker)
        self.dynamics = FleetDynamics(n, params)
        self.positioning = Positioning(n, positioning, self.rng)
        self.estimate = StateEstimator(n, positioning)
        self.t_ns = int(t0_ns)
        self.throttle = np.zeros(n)
        self.servo = np.zeros(n)
        #: ticks in one compiled call where the parts allow it (False: always stage by stage)
        self.fused = True
        self._models: list = []  # (parameters, model_array) of the fused tick, newest first

    # --- set-up ---------------------------------------------------------------------

    def rows(self, vehicle_ids) -> np.ndarray:
        """Array rows of vehicle ids."""
        ids = np.atleast_1d(vehicle_ids)
        return np.array([self.stack._row(int(v)) for v in ids], dtype=np.int64)

    def place(self, vehicle_ids, x, y, yaw) -> None:
        """Put cars at rest at poses (the car knows where it was put)."""
        rows = self.rows(vehicle_ids)
        self.dynamics.set_pose(rows, x, y, yaw, 0.0)
        self.estimate.reset(rows, x, y, yaw)
        self.estimate.last_fix_ns[rows] = self.t_ns

    # --- the link: commands in, states out --------------------------------------------

    def send(self, msg) -> None:
        """Deliver a command message now (raises CommandRejected for a bad one)."""
        self.stack.receive(msg, self.t_ns)

    def send_stop(self, vehicle_id: int) -> None:
        """A speed-0 command now, in process (so for any id, also beyond the message type's uint8)."""
        self.stack.receive_speed_curvature(int(vehicle_id), 0.0, 0.0, self.t_ns)

    def send_trajectory(self, vehicle_id: int, t_ns, pv, valid_after_ns: int | None = None) -> None:
        """Deliver trajectory points as arrays (the fast path; same checks as a message)."""
        va = self.t_ns if valid_after_ns is None else int(valid_after_ns)
        self.stack.receive_trajectory(vehicle_id, t_ns, pv, va, self.t_ns)

    def send_trajectories(self, vehicle_ids, t_ns, pv, valid_after_ns: int | None = None) -> list:
        """Deliver one same-timed window to many cars (``pv`` (k, m, 4)); returns the rejections."""
        va = self.t_ns if valid_after_ns is None else int(valid_after_ns)
        return self.stack.receive_trajectories(vehicle_ids, t_ns, pv, va, self.t_ns)

    def tick(self) -> None:
        """Advance every car by one 20 ms tick: in one compiled call (:meth:`_tick_fused`) where
        the parts are this module's own and unchanged, else stage by stage (:meth:`_tick_staged`);
        the two give the same bits."""
        if self.fused and self._fusable():
            self._tick_fused()
        else:
            self._tick_staged()

    def _fusable(self) -> bool:
        """Whether the parts are the ones the fused kernel stands for: these classes, the picture not
        replaced on the instance (the DDS vehicle wraps ``observe``; who replaces another stage's
        method on an instance sets ``fused = False``), a voltage array of the kernel's type."""
        pos, v = self.positioning, self.dynamics.voltage
        return (type(pos) is Positioning and "observe" not in pos.__dict__ and type(self.stack) is CommandStack
                and type(self.estimate) is StateEstimator and type(self.dynamics) is FleetDynamics
                and type(v) is np.ndarray and v.dtype == _F8 and v.shape == (self.n,))

    def _tick_fused(self) -> None:
        """:meth:`_tick_staged` in one kernel call (``kernels/fleet_tick.py``); where the command
        stack has something to decide in Python, the kernel stops after the positioning stages and
        the stack's and the dynamics' own ``step`` finish the tick."""
        d, est, pos, st = self.dynamics, self.estimate, self.positioning, self.stack
        t, n = self.t_ns, self.n
        k, h, o, full = pos._advance(t)
        head = est._advance()
        tracker, store = st.tracker, st.store
        stack_ok = type(tracker) is TrajectoryTracker and not st.cpm_lab
        if stack_ok:
            st._begin_tick(t)
            pp_tracker, gains = self._model(tracker.params), st._tracker_gains()
        else:
            pp_tracker, gains = _NO_MODEL, _NO_GAINS
        c = st.config
        delay_ns = st.params.delay_steps * DT_NS
        rows = np.empty((8, n))
        fix_age = np.empty(n, dtype=np.int64)
        start = np.empty((n, 3), dtype=np.int64)
        hint = store._hint
        use_hint = hint is not None and hint.shape == start.shape
        mode = np.empty(n, dtype=np.int64)
        applied = np.empty((n, 2))
        done = _tick_kernel(
            d.yaw, pos._noise, pos._kept, k, pos.blind, pos._line, pos._valid, h, o, full, int(pos._stamp[o]),
            pos.config.fusion_gain,
            d.v, d.yaw_rate, est.x, est.y, est.yaw, est._hist, head, est.initialised, est.last_fix_ns, NO_FIX_AGE_NS,
            stack_ok, t, delay_ns, delay_ns + CRAWL_LOOKAHEAD_NS, store.t_ns, store.count, store._coef,
            hint if use_hint else start, use_hint, start,
            c.timeout_ns, st.direct_va, st.sc_va, st.path_va, st.traj_va, st.deactivated, st.engaged,
            c.position_timeout_ns, c.tracking_error_deactivate, st.mode, mode, st.integral, st.direct, d.voltage,
            pp_tracker, gains, st.outputs, st.tracking_error,
            self._model(d.params), d.pending, applied, d.x, d.y, d.odometer,
            rows, fix_age) == TICK_DONE
        est.v, est.yaw, throttle, servo, yaw, v, accel, yaw_rate = rows
        if done:
            store._hint, st.mode = start, mode
            self.throttle, self.servo = throttle, servo
            d.applied, d.yaw, d.v, d.accel_forward, d.yaw_rate = applied, yaw, v, accel, yaw_rate
        else:
            self.throttle, self.servo, _ = st.step(t, est.x, est.y, est.yaw, est.v, fix_age, d.voltage)
            d.step(self.throttle, self.servo)
        self.t_ns += DT_NS

    def _model(self, params: ModelParameters) -> np.ndarray:
        """``model_array(params)``, the last two kept (the tracker's and the dynamics' parameters,
        by identity: hashing the parameters costs more than the rest of a lookup)."""
        cache = self._models
        for p, array in cache:
            if p is params:
                return array
        array = model_array(params)
        cache.insert(0, (params, array))
        del cache[2:]
        return array

    def _tick_staged(self) -> None:
        """The tick stage by stage: positioning fixes -> estimate -> command stack -> dynamics."""
        d, est = self.dynamics, self.estimate
        valid, fixes, stamp = self.positioning.observe(self.t_ns, d.x, d.y, d.yaw)
        est.predict(d.v, d.yaw_rate)
        est.correct(valid, fixes, stamp)
        self.throttle, self.servo, _ = self.stack.step(
            self.t_ns, est.x, est.y, est.yaw, est.v, est.fix_age_ns(self.t_ns), d.voltage
        )
        d.step(self.throttle, self.servo)
        self.t_ns += DT_NS

    def run_for(self, duration_ns: int) -> None:
        for _ in range(int(duration_ns // DT_NS)):
            self.tick()

    def poses(self) -> FleetPoses:
        """The true poses (the dynamics' own arrays, not the cars' estimates)."""
        d = self.dynamics
        return FleetPoses(d.x, d.y, d.yaw, d.v, d.odometer)

    @property
    def mode(self) -> np.ndarray:
        return self.stack.mode

    @property
    def deactivation_reasons(self) -> np.ndarray:
        return self.stack.deactivated

    @property
    def tracking_error(self) -> np.ndarray:
        return self.stack.tracking_error

    def drain_events(self) -> list[StackEvent]:
        return self.stack.drain_events()

    def close(self) -> None:
        """Nothing to release in process."""

    def vehicle_states(self) -> list[m.VehicleState]:
        """The cars' ``VehicleState`` messages (what each car publishes at 50 Hz)."""
        d, est = self.dynamics, self.estimate
        age = est.fix_age_ns(self.t_ns)
        hdr = m.header(self.t_ns, self.t_ns + STATE_VALID_AFTER_NS)
        out = []
        for i, vid in enumerate(self.vehicle_ids.tolist()):
            out.append(
                m.VehicleState(
                    vid, hdr, m.Pose2D(float(est.x[i]), float(est.y[i]), float(est.yaw[i])),
                    int(min(age[i], m.UINT64_MAX)), float(d.odometer[i]), float(d.accel_forward[i]),
                    float(d.v[i] * d.yaw_rate[i]), 9.81, float(est.yaw[i]), float(d.yaw_rate[i]),
                    float(d.v[i]), float(d.voltage[i]), 0.0, float(self.throttle[i]), float(self.servo[i]), False,
                )
            )
        return out
