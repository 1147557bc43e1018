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

from cpm_traffic.vehicle import messages as m
from cpm_traffic.vehicle.command_stack import CommandStack, StackConfig, StackEvent
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, DT_NS, FleetDynamics, ModelParameters
from cpm_traffic.vehicle.fleet_interface import Fleet, FleetPoses
from cpm_traffic.vehicle.positioning import Positioning, PositioningConfig, StateEstimator

#: Vehicles stamp their messages valid_after = create + 60 ms.
STATE_VALID_AFTER_NS = 60_000_000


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
        """Advance every car by one 20 ms tick."""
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
