"""Compiled kernels of the identified vehicle model (``vehicle/dynamics.py``): one car's
derivatives, the model's inverses, and the fleet's 20 ms Euler step.

Parameters come as one float array (``vehicle.dynamics.model_array``), indexed by the constants below.
"""

from __future__ import annotations

import math

from cpm_traffic.kernels import jit as _j
from cpm_traffic.kernels.jit import F1, F1W, F2W, F3W, kernel, njit, void

DT_NS = 20_000_000  #: the on-car control period, 20 ms
DT = DT_NS * 1e-9

# The parameters as one float array for the kernels (``model_array``), indexed by these constants;
# the last four are constants the numpy code computed in Python (so the same bits).
P1, P2, P3, P4, P5, P6, P7, P8, P9, P10, DERATE_SPEED, DERATE_WIDTH, MOTOR_GAIN, INV_P8, P4_SQ, TWO_P1 = range(16)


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

