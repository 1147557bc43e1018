"""Simulated CPM vehicle dynamics: the lab's identified grey-box model (reference section 6).

The fleet is one set of arrays, a row per vehicle; one :meth:`FleetDynamics.step`
advances every car by one 20 ms Euler step with no Python loop over cars.
Inputs (throttle, servo) reach the model 4 steps (80 ms) after they are
commanded, as on the real car.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

try:  # the clip ufunc itself: np.clip's Python wrapper costs more than the clipping of a fleet's row
    from numpy._core.umath import clip as _clip
except ImportError:  # numpy < 2
    from numpy.core.umath import clip as _clip

DT_NS = 20_000_000  #: the on-car control period, 20 ms
DT = DT_NS * 1e-9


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
        # p1 k p2 d^2 - p4 d + p1 k = 0; the small root in its cancellation-free form
        # (p2 < 0 keeps the discriminant positive).
        disc = np.sqrt(self.p4**2 - 4.0 * (self.p1 * k) ** 2 * self.p2)
        delta = 2.0 * self.p1 * k / (self.p4 + disc)
        return delta - self.p9

    def throttle_for_acceleration(self, accel: np.ndarray, speed: np.ndarray) -> np.ndarray:
        """Inverse of the speed equation: the throttle giving dv/dt = accel at this speed (unclamped)."""
        u = (np.asarray(accel, dtype=float) - self.p5 * np.asarray(speed, dtype=float)) / self.motor_gain
        return np.sign(u) * np.abs(u) ** (1.0 / self.p8)


DEFAULT_PARAMETERS = ModelParameters()


def derivatives(params: ModelParameters, yaw, v, throttle, servo, voltage):
    """dx/dt, dy/dt, dyaw/dt, dv/dt of the model for arrays of cars."""
    return _derivatives(params, yaw, v, throttle, servo, params.p6 + params.p7 * voltage)


def _derivatives(p: ModelParameters, yaw, v, throttle, servo, motor_gain):
    """``derivatives`` with ``motor_gain`` = p6 + p7 voltage given (callers that step repeatedly compute it once)."""
    delta = servo + p.p9
    ground = p.p1 * v * (1.0 + p.p2 * delta * delta)
    heading = yaw + p.p3 * delta + p.p10
    f = throttle
    if p.derate_width > 0:
        below = v <= p.derate_speed
        # below the derating speed the fade is exactly 1 (and f * 1.0 == f): skip it then
        if not (below.all() if isinstance(below, np.ndarray) else below):
            fade = _clip(1.0 - (v - p.derate_speed) / p.derate_width, 0.0, 1.0)
            f = np.where(f > 0, f * fade, f)
    dv = p.p5 * v + motor_gain * np.sign(f) * np.abs(f) ** p.p8
    return ground * np.cos(heading), ground * np.sin(heading), p.p4 * v * delta, dv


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
        if self.params.delay_steps > 0:
            # shift the delay line in place (oldest out, the new command in at the end)
            self.applied = self.pending[0].copy()
            self.pending[:-1] = self.pending[1:]
            cmd = self.pending[-1]
        else:
            cmd = self.applied = np.empty((self.n, 2))
        _clip(throttle, -1.0, 1.0, out=cmd[:, 0])
        _clip(servo, -1.0, 1.0, out=cmd[:, 1])
        f, s = self.applied[:, 0], self.applied[:, 1]
        dx, dy, dyaw, dv = derivatives(self.params, self.yaw, self.v, f, s, self.voltage)
        self.x += dx * DT
        self.y += dy * DT
        self.yaw = np.mod(self.yaw + dyaw * DT + np.pi, 2 * np.pi) - np.pi
        self.odometer += np.abs(self.v) * DT
        self.v = self.v + dv * DT
        self.accel_forward = dv
        self.yaw_rate = dyaw

    @property
    def inputs_in_flight(self) -> np.ndarray:
        """(delay_steps, n, 2) inputs already commanded but not yet acting, oldest first."""
        return self.pending
