"""The default trajectory tracker (registry name ``"cpm_lab"``), compiled.

The lab runs a nonlinear MPC; this tracker meets the same job with less compute per car: it
predicts the car through its 80 ms input delay with the identified model and the inputs already
in flight (the MPC's delay compensation), then inverts the model for the acceleration and path
curvature that steer the predicted state onto the reference (second-order error dynamics in arc
length for the lateral error, in time for the longitudinal error). The arithmetic is
``kernels/control.py``'s ``_track_car``; the command stack runs it inside its per-tick kernel.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from cpm_traffic.kernels.control import _predict_kernel, _track_kernel
from cpm_traffic.vehicle.controllers.base import Reference
from cpm_traffic.vehicle.dynamics import ModelParameters, model_array


@dataclass(frozen=True)
class TrackerGains:
    #: lateral: e'' + 2 zeta w e' + w^2 e = 0 in arc length (w in 1/m)
    lateral_omega: float = 6.0
    lateral_zeta: float = 0.9
    #: longitudinal: position and speed feedback (1/s^2, 1/s)
    kp_long: float = 6.0
    kv_long: float = 5.0
    #: below this reference speed the lateral law is faded out (heading undefined)
    min_speed: float = 0.05
    max_curvature_command: float = 4.0
    creep_speed: float = 0.1  #: m/s, top speed onto a standing or crawling reference
    max_accel_command: float = 6.0


TRACKER_GAINS = TrackerGains()


@functools.lru_cache(maxsize=64)
def _gain_array(g: TrackerGains) -> np.ndarray:
    """Tracker gains as one float array for the kernel, indexed by the constants of kernels/control.py
    (with the constants the numpy code computed in Python, so the same bits)."""
    w, z = g.lateral_omega, g.lateral_zeta
    a = np.array([g.min_speed, w * w, 2 * z * w, 2 * g.min_speed, g.kp_long, g.kv_long, g.max_curvature_command,
                  g.max_accel_command, g.creep_speed])
    return a


def predict_through_delay(params: ModelParameters, x, y, yaw, v, inputs_in_flight, voltage):
    """State after the inputs already commanded (d, n, 2), by the identified model at 20 ms."""
    x, y, yaw, v = (np.asarray(a, dtype=float) for a in (x, y, yaw, v))
    out = np.empty((4, x.size))
    volt = np.asarray(voltage, dtype=float)
    if volt.shape != x.shape:
        volt = np.broadcast_to(volt, x.shape).copy()
    _predict_kernel(model_array(params), x.ravel(), y.ravel(), yaw.ravel(), v.ravel(),
                    np.asarray(inputs_in_flight, dtype=float), volt.ravel(), out)
    return tuple(out[k].reshape(x.shape) for k in range(4))


class TrajectoryTracker:
    """Model-inverting trajectory tracker with delay compensation (see module docstring)."""

    name: ClassVar[str] = "cpm_lab"

    def __init__(self, params: ModelParameters, gains: TrackerGains = TRACKER_GAINS):
        self.params = params
        self.gains = gains

    def control(self, x, y, yaw, v, inputs_in_flight, voltage, ref: Reference):
        """(throttle, servo, position error at the predicted time) for the tracked cars.

        ``x, y, yaw, v`` are the car's estimate now; ``ref`` is sampled at
        now + the input delay (the time the new inputs start to act).
        """
        n = np.shape(x)[0]
        out = np.empty((3, n))
        ahead = ref.ahead
        if np.ndim(voltage) == 0:
            voltage = np.full(n, float(voltage))
        _track_kernel(model_array(self.params), _gain_array(self.gains), x, y, yaw, v, inputs_in_flight,
                      voltage, ref.position, ref.velocity, ref.acceleration,
                      ref.position if ahead is None else ahead, ahead is not None, out)
        return out[0], out[1], out[2]
