"""Simulated CPM vehicle dynamics: the lab's identified grey-box model (reference section 6).

The fleet is one set of arrays, a row per vehicle; one :meth:`FleetDynamics.step`
advances every car by one 20 ms Euler step with no Python loop over cars.
Inputs (throttle, servo) reach the model 4 steps (80 ms) after they are
commanded, as on the real car.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from cpm_traffic.kernels import jit as _j
from cpm_traffic.kernels.jit import F1, F1W, F2W, F3W, kernel, njit, void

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

# The parameters as one float array for the kernels (``model_array``), indexed by these constants;
# the last four are constants the numpy code computed in Python (so the same bits).
P1, P2, P3, P4, P5, P6, P7, P8, P9, P10, DERATE_SPEED, DERATE_WIDTH, MOTOR_GAIN, INV_P8, P4_SQ, TWO_P1 = range(16)


@functools.lru_cache(maxsize=64)
def model_array(p: ModelParameters) -> np.ndarray:
    """``p`` as the kernels take it (see the index constants)."""
    return np.array([p.p1, p.p2, p.p3, p.p4, p.p5, p.p6, p.p7, p.p8, p.p9, p.p10, p.derate_speed, p.derate_width,
                     p.motor_gain, 1.0 / p.p8, p.p4**2, 2.0 * p.p1])


@njit
def derivatives_car(pp, yaw, v, f, s, motor_gain):
    """dx/dt, dy/dt, dyaw/dt, dv/dt of one car (``motor_gain`` = p6 + p7 voltage)."""
    delta = s + pp[P9]
    ground = pp[P1] * v * (1.0 + pp[P2] * delta * delta)
    heading = yaw + pp[P3] * delta + pp[P10]
    # derating: positive throttle fades linearly above the derating speed (below it the fade is exactly 1)
    if pp[DERATE_WIDTH] > 0 and not v <= pp[DERATE_SPEED] and f > 0:
        f = f * _j.clip(1.0 - (v - pp[DERATE_SPEED]) / pp[DERATE_WIDTH], 0.0, 1.0)
    dv = pp[P5] * v + motor_gain * _j.sign(f) * abs(f) ** pp[P8]
    return ground * math.cos(heading), ground * math.sin(heading), pp[P4] * v * delta, dv


@njit
def throttle_for_acceleration_car(pp, accel, speed):
    """The throttle giving dv/dt = accel at this speed (unclamped)."""
    u = (accel - pp[P5] * speed) / pp[MOTOR_GAIN]
    return _j.sign(u) * abs(u) ** pp[INV_P8]


@njit
def servo_for_curvature_car(pp, k):
    """The servo that yields path curvature k (unclamped)."""
    # p1 k p2 d^2 - p4 d + p1 k = 0; the small root in its cancellation-free form
    # (p2 < 0 keeps the discriminant positive).
    pk = pp[P1] * k
    disc = math.sqrt(pp[P4_SQ] - 4.0 * (pk * pk) * pp[P2])
    return pp[TWO_P1] * k / (pp[P4] + disc) - pp[P9]


@kernel(void(F1, F1, F1W))
def _servo_for_curvature_kernel(pp, k, out):
    for i in range(k.shape[0]):
        out[i] = servo_for_curvature_car(pp, k[i])


@kernel(void(F1, F1, F1, F1W))
def _throttle_for_acceleration_kernel(pp, a, v, out):
    for i in range(a.shape[0]):
        out[i] = throttle_for_acceleration_car(pp, a[i], v[i])


@kernel(void(F1, F1, F1, F1, F1, F1, F2W))
def _derivatives_kernel(pp, yaw, v, f, s, voltage, out):
    for i in range(yaw.shape[0]):
        out[0, i], out[1, i], out[2, i], out[3, i] = derivatives_car(pp, yaw[i], v[i], f[i], s[i],
                                                                     pp[P6] + pp[P7] * voltage[i])


def derivatives(params: ModelParameters, yaw, v, throttle, servo, voltage):
    """dx/dt, dy/dt, dyaw/dt, dv/dt of the model for arrays of cars."""
    args = np.broadcast_arrays(*(np.asarray(a, dtype=float) for a in (yaw, v, throttle, servo, voltage)))
    out = np.empty((4, args[0].size))
    _derivatives_kernel(model_array(params), *(np.ascontiguousarray(a).ravel() for a in args), out)
    return tuple(out[k].reshape(args[0].shape)[()] for k in range(4))


@kernel(void(F1, F3W, F2W, F1, F1, F1W, F1W, F1, F1, F1W, F1, F1W, F1W, F1W, F1W))
def _step_kernel(pp, pending, applied, throttle, servo, x, y, yaw, v, odometer, voltage, yaw_out, v_out, accel_out,
                 yaw_rate_out):
    """One Euler step of every car: the delay line shifted in place, the new command in at its end."""
    d = pending.shape[0]
    for i in range(x.shape[0]):
        if d > 0:
            applied[i, 0], applied[i, 1] = pending[0, i, 0], pending[0, i, 1]
            for k in range(d - 1):
                pending[k, i, 0], pending[k, i, 1] = pending[k + 1, i, 0], pending[k + 1, i, 1]
            pending[d - 1, i, 0] = _j.clip(throttle[i], -1.0, 1.0)
            pending[d - 1, i, 1] = _j.clip(servo[i], -1.0, 1.0)
        else:
            applied[i, 0] = _j.clip(throttle[i], -1.0, 1.0)
            applied[i, 1] = _j.clip(servo[i], -1.0, 1.0)
        dx, dy, dyaw, dv = derivatives_car(pp, yaw[i], v[i], applied[i, 0], applied[i, 1],
                                           pp[P6] + pp[P7] * voltage[i])
        x[i] += dx * DT
        y[i] += dy * DT
        yaw_out[i] = _j.wrap(yaw[i] + dyaw * DT)
        odometer[i] += abs(v[i]) * DT
        v_out[i] = v[i] + dv * DT
        accel_out[i] = dv
        yaw_rate_out[i] = dyaw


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
