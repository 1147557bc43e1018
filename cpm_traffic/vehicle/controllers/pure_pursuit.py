"""A pure-pursuit trajectory tracker (registry name ``"pure_pursuit"``), plain numpy.

Steering: the arc from the car to the reference a look-ahead time later (its position, velocity
and acceleration extrapolated to second order), curvature 2 sin(alpha) / distance with alpha the
bearing of that point from the car's direction of motion. Speed: the reference's acceleration fed forward,
with feedback on the speed error and on the position error along the reference. The car is
carried through its input delay at constant speed and heading only (the default tracker
predicts it with the identified model and the inputs in flight), so it tracks less tightly; it
is the simple alternative to compare against and the example of a tracker written in Python.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from cpm_traffic.vehicle.controllers.base import Reference
from cpm_traffic.vehicle.dynamics import DT, ModelParameters


@dataclass(frozen=True)
class PurePursuitGains:
    lookahead_time: float = 0.35  #: s: the steering aims at the reference this much later
    min_lookahead: float = 0.1  #: m: the aim point is at least this far from the car
    kv: float = 4.0  #: 1/s, speed error feedback
    kp: float = 3.0  #: 1/s^2, along-track position error feedback
    min_speed: float = 0.05  #: m/s: below, the reference stands and the car brakes onto it
    max_curvature_command: float = 4.0
    max_accel_command: float = 6.0


class PurePursuitTracker:
    """Pure pursuit of a point ahead of the reference, with speed feed-forward (see module docstring)."""

    name: ClassVar[str] = "pure_pursuit"

    def __init__(self, params: ModelParameters, gains: PurePursuitGains = PurePursuitGains()):
        self.params = params
        self.gains = gains

    def control(self, x, y, yaw, v, inputs_in_flight, voltage, ref: Reference):
        """(throttle, servo, distance to the reference) for the tracked cars (see ``base.Tracker``)."""
        g, p = self.gains, self.params
        x, y, yaw, v = (np.asarray(a, dtype=float) for a in (x, y, yaw, v))
        inputs = np.asarray(inputs_in_flight, dtype=float)
        delay = inputs.shape[0] * DT  # the reference is sampled when the new inputs act
        # direction of motion over ground: the heading plus the model's side slip at the servo last commanded
        servo_now = inputs[-1, :, 1] if inputs.shape[0] else np.zeros_like(x)
        course = yaw + p.p3 * (servo_now + p.p9) + p.p10
        cx, cy = x + v * np.cos(course) * delay, y + v * np.sin(course) * delay
        rp, rv, ra = ref.position, ref.velocity, ref.acceleration
        v_ref = np.hypot(rv[:, 0], rv[:, 1])
        moving = v_ref > g.min_speed
        with np.errstate(invalid="ignore", divide="ignore"):
            tx = np.where(moving, rv[:, 0] / np.maximum(v_ref, 1e-9), np.cos(course))
            ty = np.where(moving, rv[:, 1] / np.maximum(v_ref, 1e-9), np.sin(course))
        tau = g.lookahead_time
        gx = rp[:, 0] + rv[:, 0] * tau + 0.5 * ra[:, 0] * tau * tau - cx
        gy = rp[:, 1] + rv[:, 1] * tau + 0.5 * ra[:, 1] * tau * tau - cy
        dist = np.maximum(np.hypot(gx, gy), g.min_lookahead)
        alpha = np.arctan2(gy, gx) - course
        k_cmd = np.clip(2.0 * np.sin(alpha) / dist, -g.max_curvature_command, g.max_curvature_command)
        ex, ey = cx - rp[:, 0], cy - rp[:, 1]
        e_long = ex * tx + ey * ty  # positive: the car is ahead of its reference
        a_t = ra[:, 0] * tx + ra[:, 1] * ty
        a_cmd = np.clip(a_t - g.kv * (v - v_ref) - g.kp * e_long, -g.max_accel_command, g.max_accel_command)
        throttle = np.where(moving, p.throttle_for_acceleration(a_cmd, v), np.clip(-0.5 * v, -1.0, 1.0))
        servo = np.where(moving, p.servo_for_curvature(k_cmd), 0.0)  # a standing reference: brake, wheels straight
        return np.clip(throttle, -1.0, 1.0), np.clip(servo, -1.0, 1.0), np.hypot(ex, ey)
