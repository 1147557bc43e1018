"""Simulated CPM vehicle dynamics: the lab's identified grey-box model (reference section 6).

The fleet is one set of arrays, a row per vehicle; one :meth:`FleetDynamics.step`
advances every car by one 20 ms Euler step with no Python loop over cars.
Inputs (throttle, servo) reach the model 4 steps (80 ms) after they are
commanded, as on the real car.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from cpm_traffic.kernels.dynamics import (  # noqa: F401 (the index constants and per-car helpers: re-exported)
    DERATE_SPEED, DERATE_WIDTH, DT, DT_NS, INV_P8, MOTOR_GAIN, P1, P2, P3, P4, P4_SQ, P5, P6, P7, P8, P9, P10, TWO_P1,
    _derivatives_kernel, _servo_for_curvature_kernel, _step_kernel, _throttle_for_acceleration_kernel, derivatives_car,
    servo_for_curvature_car, throttle_for_acceleration_car,
)

try:  # the clip ufunc itself: np.clip's Python wrapper costs more than the clipping of a fleet's row
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip


@dataclass(frozen=True)
class ModelParameters:
    """Parameters p1..p10 of the identified model, battery voltage and input delay."""

    p1: float = 1.004582
    p2: float = -0.142938
    p3: float = 0.195236
    p4: float = 3.560576
    p5: float = -2.190728
    p6: float = -9.726828
    p7: float = 2.515565
    p8: float = 1.321199
    p9: float = 0.032208
    p10: float = -0.012863
    battery_voltage: float = 7.8
    delay_steps: int = 4
    #: The firmware derates the motor above about 1.94 m/s; modelled as a
    #: linear fade of positive throttle to zero over the next 0.3 m/s.
    derate_speed: float = 1.94
    derate_width: float = 0.3

    @property
    def motor_gain(self) -> float:
        """p6 + p7 V: acceleration per unit of |throttle|^p8 at the battery voltage."""
        return self.p6 + self.p7 * self.battery_voltage

    def steady_state_speed(self, throttle: float) -> float:
        """Speed where dv/dt = 0 under constant throttle (ignoring derating)."""
        f = float(throttle)
        return -self.motor_gain * np.sign(f) * abs(f) ** self.p8 / self.p5

    def curvature(self, servo: np.ndarray | float) -> np.ndarray:
        """Path curvature (1/m) of the model at constant servo: dyaw/ds over ground speed."""
        delta = np.asarray(servo, dtype=float) + self.p9
        return self.p4 * delta / (self.p1 * (1.0 + self.p2 * delta**2))

    def servo_for_curvature(self, curvature: np.ndarray) -> np.ndarray:
        """Inverse of :meth:`curvature`: the servo that yields a path curvature (unclamped)."""
        k = np.asarray(curvature, dtype=float)
        out = np.empty(k.shape)
        _servo_for_curvature_kernel(model_array(self), k.ravel(), out.reshape(-1))
        return out

    def throttle_for_acceleration(self, accel: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Inverse of the speed equation: the throttle giving dv/dt = accel at this speed (unclamped)."""
        a, v = np.broadcast_arrays(np.asarray(accel, dtype=float), np.asarray(speed, dtype=float))
        out = np.empty(a.shape)
        _throttle_for_acceleration_kernel(model_array(self), a.ravel(), v.ravel(), out.reshape(-1))
        return out


DEFAULT_PARAMETERS = ModelParameters()


# The parameters as one float array for the kernels, indexed by the constants of kernels/dynamics.py.

@functools.lru_cache(maxsize=64)
def model_array(p: ModelParameters) -> np.ndarray:
    """``p`` as the kernels take it (see the index constants)."""
    return np.array([p.p1, p.p2, p.p3, p.p4, p.p5, p.p6, p.p7, p.p8, p.p9, p.p10, p.derate_speed, p.derate_width,
                     p.motor_gain, 1.0 / p.p8, p.p4**2, 2.0 * p.p1])


def derivatives(params: ModelParameters, yaw, v, throttle, servo, voltage):
    """dx/dt, dy/dt, dyaw/dt, dv/dt of the model for arrays of cars."""
    args = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw, v, throttle, servo, voltage)))
    out = np.empty((4, args[0].size))
    _derivatives_kernel(model_array(params), *(np.ascontiguousarray(a).ravel() for a in args), out)
    return tuple(out[k].reshape(args[0].shape)[()] for k in range(4))


class FleetDynamics:
    """True state of every simulated car, a row per car, stepped at 20 ms."""

    def __init__(self, n: int, params: ModelParameters = DEFAULT_PARAMETERS):
        self.params = params
        self.n = n
        self.x = np.zeros(n)
        self.y = np.zeros(n)
        self.yaw = np.zeros(n)
        self.v = np.zeros(n)
        self.odometer = np.zeros(n)
        self.voltage = np.full(n, params.battery_voltage)
        # Inputs in flight: row k reaches the model in k steps.
        self.pending = np.zeros((params.delay_steps, n, 2))
        self.applied = np.zeros((n, 2))  # throttle, servo acting now
        self.accel_forward = np.zeros(n)
        self.yaw_rate = np.zeros(n)

    def set_pose(self, rows, x, y, yaw, v=0.0) -> None:
        """Place cars (no dynamics involved), e.g. at the start of a scenario."""
        self.x[rows] = x
        self.y[rows] = y
        self.yaw[rows] = yaw
        self.v[rows] = v

    def step(self, throttle: np.ndarray, servo: np.ndarray) -> None:
        """Command inputs now (they act after the delay) and advance one Euler step."""
        n = self.n
        throttle = np.asarray(throttle, dtype=float)
        servo = np.asarray(servo, dtype=float)
        if throttle.shape != (n,):
            throttle = np.broadcast_to(throttle, (n,)).copy()
        if servo.shape != (n,):
            servo = np.broadcast_to(servo, (n,)).copy()
        # the arrays the step replaces are new (callers may hold the previous tick's)
        self.applied = np.empty((n, 2))
        yaw, v, self.accel_forward, self.yaw_rate = np.empty((4, n))
        _step_kernel(model_array(self.params), self.pending, self.applied, throttle, servo, self.x, self.y, self.yaw,
                     self.v, self.odometer, self.voltage, yaw, v, self.accel_forward, self.yaw_rate)
        self.yaw, self.v = yaw, v

    @property
    def inputs_in_flight(self) -> np.ndarray:
        """(delay_steps, n, 2) inputs already commanded but not yet acting, oldest first."""
        return self.pending
