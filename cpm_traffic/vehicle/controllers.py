"""On-car controllers (reference section 5), vectorized over the cars they serve.

- :func:`speed_control`: the lab's speed controller (feed-forward + PI).
- :func:`curvature_feedforward`: SpeedCurvature steering.
- :func:`stanley`: path tracking on the front axle.
- :class:`TrajectoryTracker`: trajectory tracking. The lab runs a nonlinear
  MPC; this tracker meets the same job with less compute per car: it
  predicts the car through its 80 ms input delay with the identified model
  and the inputs already in flight (the MPC's delay compensation), then
  inverts the model for the acceleration and path curvature that steer the
  predicted state onto the reference (second-order error dynamics in arc
  length for the lateral error, in time for the longitudinal error).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import numpy as np

from cpm_traffic.kernels import jit as _j
from cpm_traffic.kernels.jit import F1, F2, F2W, F3, b1, kernel, njit, void
from cpm_traffic.vehicle.dynamics import (  # noqa: F401 (derivatives: re-export)
    DT, P1, P2, P3, P6, P7, P9, P10, ModelParameters, derivatives, derivatives_car, model_array,
    servo_for_curvature_car, throttle_for_acceleration_car,
)
from cpm_traffic.vehicle.positioning import wrap

# --- speed controller -------------------------------------------------------------


@dataclass(frozen=True)
class SpeedGains:
    ff_gain: float = 0.152744
    ff_exponent: float = 0.627910
    ki: float = 0.01
    kp: float = 0.3
    integral_limit: float = 0.5


SPEED_GAINS = SpeedGains()


def speed_control(v_ref, v, integral, gains: SpeedGains = SPEED_GAINS):
    """Throttle for a reference speed: f = f_ff(v_ref) + I + kp e; returns (throttle, new integral)."""
    v_ref = np.asarray(v_ref, dtype=float)
    e = v_ref - v
    integral = np.clip(integral + gains.ki * e, -gains.integral_limit, gains.integral_limit)
    ff = np.sign(v_ref) * np.abs(gains.ff_gain * v_ref) ** gains.ff_exponent
    return np.clip(ff + integral + gains.kp * e, -1.0, 1.0), integral


#: SpeedCurvature steering: servo per unit curvature.
CURVATURE_TO_SERVO = 0.241857


def curvature_feedforward(curvature):
    """Servo for a reference curvature (feed-forward only, clamped)."""
    return np.clip(CURVATURE_TO_SERVO * np.asarray(curvature, dtype=float), -1.0, 1.0)


def stop_throttle(v):
    """Active braking: throttle = 0.5 (0 - v), clamped."""
    return np.clip(-0.5 * np.asarray(v, dtype=float), -1.0, 1.0)


# --- path tracking (Stanley) ---------------------------------------------------------

WHEELBASE = 0.15


@dataclass(frozen=True)
class StanleyGains:
    k: float = 5.0
    softening: float = 0.3
    speed_damping: float = 0.25
    servo_gain: float = 0.452
    servo_shape: float = 3.509


STANLEY = StanleyGains()


def stanley(heading_error, cross_track_error, v, gains: StanleyGains = STANLEY):
    """Servo from the Stanley law on the front axle.

    ``cross_track_error`` is positive when the path lies to the car's left,
    ``heading_error`` = path yaw - car yaw (wrapped).
    """
    delta = heading_error + np.arctan(gains.k * cross_track_error / (gains.softening + np.abs(v)))
    delta = delta / (gains.speed_damping * v * v + 1.0)
    return np.clip(gains.servo_gain * np.sinh(gains.servo_shape * delta), -1.0, 1.0)


def nearest_on_path(px, py, path_xy, path_len):
    """Nearest sample of padded per-car paths to points (px, py).

    ``path_xy`` (n, M, 2) padded with NaN beyond ``path_len`` (n,). Returns
    the sample index (n,).
    """
    d2 = (path_xy[..., 0] - px[:, None]) ** 2 + (path_xy[..., 1] - py[:, None]) ** 2
    d2 = np.where(np.isnan(d2), np.inf, d2)
    return np.argmin(d2, axis=1)


# --- trajectory tracking ------------------------------------------------------------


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


@dataclass
class Reference:
    """A reference sample for each tracked car: position, velocity, acceleration (n, 2).

    ``ahead`` (n, 2), optional: the reference position a little later (NaN where
    unknown); it gives the direction to steer along where the reference
    crawls too slowly for its velocity to have one.
    """

    position: np.ndarray
    velocity: np.ndarray
    acceleration: np.ndarray
    ahead: np.ndarray | None = None


# Tracker gains as one float array for the kernel, indexed by these constants (with the constants
# the numpy code computed in Python, so the same bits).
_MIN_SPEED, _W_SQ, _TWO_Z_W, _TWO_MIN_SPEED, _KP_LONG, _KV_LONG, _MAX_K, _MAX_A, _CREEP = range(9)


@functools.lru_cache(maxsize=64)
def _gain_array(g: TrackerGains) -> np.ndarray:
    w, z = g.lateral_omega, g.lateral_zeta
    a = np.array([g.min_speed, w * w, 2 * z * w, 2 * g.min_speed, g.kp_long, g.kv_long, g.max_curvature_command,
                  g.max_accel_command, g.creep_speed])
    return a


@njit
def _predict_car(pp, x, y, yaw, v, inputs, i, gain):
    """Car i through its inputs in flight (d, n, 2) by the model at 20 ms; yaw not wrapped."""
    for k in range(inputs.shape[0]):
        dx, dy, dyaw, dv = derivatives_car(pp, yaw, v, inputs[k, i, 0], inputs[k, i, 1], gain)
        x += dx * DT
        y += dy * DT
        yaw += dyaw * DT
        v += dv * DT
    return x, y, yaw, v


@kernel(void(F1, F1, F1, F1, F1, F3, F1, F2W))
def _predict_kernel(pp, x, y, yaw, v, inputs, voltage, out):
    for i in range(x.shape[0]):
        gain = pp[P6] + pp[P7] * voltage[i]
        px, py, pyaw, pv = _predict_car(pp, x[i], y[i], yaw[i], v[i], inputs, i, gain)
        out[0, i], out[1, i], out[2, i], out[3, i] = px, py, _j.wrap(pyaw), pv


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


@njit
def _track_car(pp, gg, x, y, yaw, v, inputs, i, voltage, rpx, rpy, rvx, rvy, rax, ray, has_ahead, ahx, ahy):
    """The tracker for car i (row i of the inputs in flight (d, n, 2)): (throttle, servo, error).

    ``x, y, yaw, v, voltage``: the car's; ``rp*, rv*, ra*``: its reference position, velocity and
    acceleration; ``ah*``: the reference ahead (read only if ``has_ahead``). The operations of the
    vectorised code in its order (its branches were masks).
    """
    d = inputs.shape[0]
    min_speed, max_k, max_a, kv = gg[_MIN_SPEED], gg[_MAX_K], gg[_MAX_A], gg[_KV_LONG]
    gain = pp[P6] + pp[P7] * voltage
    px, py, pyaw, pv = _predict_car(pp, x, y, yaw, v, inputs, i, gain)
    pyaw = _j.wrap(pyaw)
    servo_now = inputs[d - 1, i, 1] if d else 0.0
    delta = servo_now + pp[P9]
    ground_factor = pp[P1] * (1.0 + pp[P2] * delta * delta)
    heading = pyaw + pp[P3] * delta + pp[P10]  # direction of motion over ground

    v_ref = math.hypot(rvx, rvy)
    moving = v_ref > min_speed
    # Reference frame: its tangent where it moves; where it crawls, the direction it
    # crawls in (towards its later position); where it stands, the car's heading.
    if moving:
        v_div = _j.maximum(v_ref, 1e-9)
        tx, ty = rvx / v_div, rvy / v_div
    else:
        tx, ty = math.cos(heading), math.sin(heading)
    crawl = False
    if has_ahead and not moving:
        dx = _j.nan_to_num(ahx - rpx)
        dy = _j.nan_to_num(ahy - rpy)
        dn = math.hypot(dx, dy)
        crawl = dn > 0.002
        if crawl:
            dn_div = _j.maximum(dn, 1e-9)
            tx, ty = dx / dn_div, dy / dn_div
    ex, ey = px - rpx, py - rpy
    e_long = ex * tx + ey * ty
    e_lat = -ex * ty + ey * tx  # positive: car left of the reference
    a_t = rax * tx + ray * ty
    a_n = -rax * ty + ray * tx
    if moving:
        vm = _j.maximum(v_ref, min_speed)
        k_ref = a_n / (vm * vm)
    else:
        k_ref = 0.0
    e_head = _j.wrap(heading - math.atan2(ty, tx))

    # steer while the reference or (crawling behind it) the car moves
    fade = _j.clip(_j.maximum(v_ref, abs(pv) if crawl else 0.0) / gg[_TWO_MIN_SPEED], 0.0, 1.0)
    # e' = sin(e_head) in arc length; e'' = kappa - kappa_ref (small errors)
    k_cmd = k_ref - fade * (gg[_W_SQ] * e_lat + gg[_TWO_Z_W] * math.sin(e_head)) / _j.maximum(math.cos(e_head), 0.3)
    k_cmd = _j.clip(k_cmd, -max_k, max_k)

    ground_speed = pv * ground_factor
    a_cmd = a_t - kv * (ground_speed - v_ref * math.cos(e_head)) - gg[_KP_LONG] * e_long
    a_cmd = _j.clip(a_cmd, -max_a, max_a)
    # Slow reference (standing or crawling): pure pursuit onto the point, creeping at
    # most ``creep_speed``; the law above is for a reference that moves.
    slow = False
    if not moving:
        tgx, tgy = rpx, rpy
        if has_ahead:
            if ahx == ahx:
                tgx = ahx
            if ahy == ahy:
                tgy = ahy
        dx, dy = tgx - px, tgy - py
        dist = math.hypot(dx, dy)
        slow = dist > 0.01
        if slow:
            alpha = _j.wrap(math.atan2(dy, dx) - heading)
            ahead_ok = math.cos(alpha) > 0.0  # never back up: a point behind is reached by waiting
            k_cmd = _j.clip(2.0 * math.sin(alpha) / _j.maximum(dist, 0.05), -max_k, max_k)
            v_creep = _j.minimum(gg[_CREEP], 2.0 * dist * math.cos(alpha)) if ahead_ok else 0.0
            a_cmd = _j.clip(-kv * (ground_speed - v_creep), -max_a, max_a)
    throttle = throttle_for_acceleration_car(pp, a_cmd / ground_factor, pv)
    servo = servo_for_curvature_car(pp, k_cmd)
    # Standing reference and car within 1 cm: hold the brake rather than creep on noise.
    if not moving and abs(pv) < 0.02 and not slow:
        throttle = _j.clip(-0.5 * pv, -1.0, 1.0)  # stop_throttle
    return _j.clip(throttle, -1.0, 1.0), _j.clip(servo, -1.0, 1.0), math.hypot(ex, ey)


@kernel(void(F1, F1, F1, F1, F1, F1, F3, F1, F2, F2, F2, F2, b1, F2W))
def _track_kernel(pp, gg, x, y, yaw, v, inputs, voltage, pos, vel, acc, ahead, has_ahead, out):
    """The tracker for every car (see ``TrajectoryTracker.control``); out (3, n): throttle, servo, error."""
    for i in range(x.shape[0]):
        out[0, i], out[1, i], out[2, i] = _track_car(
            pp, gg, x[i], y[i], yaw[i], v[i], inputs, i, voltage[i], pos[i, 0], pos[i, 1], vel[i, 0], vel[i, 1],
            acc[i, 0], acc[i, 1], has_ahead, ahead[i, 0], ahead[i, 1])


class TrajectoryTracker:
    """Model-inverting trajectory tracker with delay compensation (see module docstring)."""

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
