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

from dataclasses import dataclass

import numpy as np

from .dynamics import DT, ModelParameters, _clip, _derivatives, derivatives  # noqa: F401 (derivatives: re-export)
from .positioning import wrap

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


def predict_through_delay(params: ModelParameters, x, y, yaw, v, inputs_in_flight, voltage):
    """State after the inputs already commanded (d, n, 2), by the identified model at 20 ms."""
    x, y, yaw, v = (np.array(a, dtype=float) for a in (x, y, yaw, v))
    p = params
    gain = p.p6 + p.p7 * voltage
    d = inputs_in_flight.shape[0]
    if d == 0:
        return x, y, wrap(yaw), v
    # ``derivatives`` step by step, with the parts that depend on the inputs alone computed
    # for all inputs at once (the same operations on the same numbers, so the same bits)
    f, s = inputs_in_flight[:, :, 0], inputs_in_flight[:, :, 1]
    delta = s + p.p9
    ground_f = 1.0 + p.p2 * delta * delta
    turn = p.p3 * delta
    motor = gain * np.sign(f) * np.abs(f) ** p.p8  # dv's input term, unless derating fades f
    derate = p.derate_width > 0
    for k in range(d):
        ground = p.p1 * v * ground_f[k]
        heading = yaw + turn[k] + p.p10
        if derate and not (v <= p.derate_speed).all():
            dv = _derivatives(p, yaw, v, f[k], s[k], gain)[3]
        else:
            dv = p.p5 * v + motor[k]
        dyaw = p.p4 * v * delta[k]
        x += ground * np.cos(heading) * DT
        y += ground * np.sin(heading) * DT
        yaw += dyaw * DT
        v += dv * DT
    return x, y, wrap(yaw), v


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
        p, g = self.params, self.gains
        px, py, pyaw, pv = predict_through_delay(p, x, y, yaw, v, inputs_in_flight, voltage)
        servo_now = inputs_in_flight[-1, :, 1] if inputs_in_flight.shape[0] else np.zeros_like(px)
        delta = servo_now + p.p9
        ground_factor = p.p1 * (1.0 + p.p2 * delta * delta)
        heading = pyaw + p.p3 * delta + p.p10  # direction of motion over ground

        rv = ref.velocity
        v_ref = np.hypot(rv[:, 0], rv[:, 1])
        moving = v_ref > g.min_speed
        still = ~moving
        any_still = bool(still.any())
        # Reference frame: its tangent where it moves; where it crawls, the direction it
        # crawls in (towards its later position); where it stands, the car's heading.
        # (Branches no car takes are skipped: np.where would return the other operand.)
        v_div = np.maximum(v_ref, 1e-9)
        if any_still:
            tx = np.where(moving, rv[:, 0] / v_div, np.cos(heading))
            ty = np.where(moving, rv[:, 1] / v_div, np.sin(heading))
        else:
            tx = rv[:, 0] / v_div
            ty = rv[:, 1] / v_div
        crawl = None
        any_crawl = False
        if ref.ahead is not None and any_still:
            d = ref.ahead - ref.position
            if not np.isfinite(d).all():
                d = np.nan_to_num(d)
            dn = np.hypot(d[:, 0], d[:, 1])
            crawl = still & (dn > 0.002)
            any_crawl = bool(crawl.any())
            if any_crawl:
                dn_div = np.maximum(dn, 1e-9)
                tx = np.where(crawl, d[:, 0] / dn_div, tx)
                ty = np.where(crawl, d[:, 1] / dn_div, ty)
        ex, ey = px - ref.position[:, 0], py - ref.position[:, 1]
        e_long = ex * tx + ey * ty
        e_lat = -ex * ty + ey * tx  # positive: car left of the reference
        ra = ref.acceleration
        a_t = ra[:, 0] * tx + ra[:, 1] * ty
        a_n = -ra[:, 0] * ty + ra[:, 1] * tx
        k_ref = a_n / np.maximum(v_ref, g.min_speed) ** 2
        if any_still:
            k_ref = np.where(moving, k_ref, 0.0)
        e_head = wrap(heading - np.arctan2(ty, tx))

        w, z = g.lateral_omega, g.lateral_zeta
        # steer while the reference or (crawling behind it) the car moves
        fade = _clip(np.maximum(v_ref, np.where(crawl, np.abs(pv), 0.0) if any_crawl else 0.0) / (2 * g.min_speed),
                     0.0, 1.0)
        # e' = sin(e_head) in arc length; e'' = kappa - kappa_ref (small errors)
        k_cmd = k_ref - fade * (w * w * e_lat + 2 * z * w * np.sin(e_head)) / np.maximum(np.cos(e_head), 0.3)
        k_cmd = _clip(k_cmd, -g.max_curvature_command, g.max_curvature_command)

        ground_speed = pv * ground_factor
        a_cmd = a_t - g.kv_long * (ground_speed - v_ref * np.cos(e_head)) - g.kp_long * e_long
        a_cmd = _clip(a_cmd, -g.max_accel_command, g.max_accel_command)
        # Slow reference (standing or crawling): pure pursuit onto the point, creeping at
        # most ``creep_speed``; the law above is for a reference that moves.
        slow = None
        if any_still:
            target = ref.position if ref.ahead is None else np.where(np.isnan(ref.ahead), ref.position, ref.ahead)
            dx, dy = target[:, 0] - px, target[:, 1] - py
            dist = np.hypot(dx, dy)
            slow = still & (dist > 0.01)
            if slow.any():
                alpha = wrap(np.arctan2(dy, dx) - heading)
                ahead_ok = np.cos(alpha) > 0.0  # never back up: a point behind is reached by waiting
                k_pp = _clip(2.0 * np.sin(alpha) / np.maximum(dist, 0.05), -g.max_curvature_command,
                             g.max_curvature_command)
                v_creep = np.where(ahead_ok, np.minimum(g.creep_speed, 2.0 * dist * np.cos(alpha)), 0.0)
                a_pp = _clip(-g.kv_long * (ground_speed - v_creep), -g.max_accel_command, g.max_accel_command)
                k_cmd = np.where(slow, k_pp, k_cmd)
                a_cmd = np.where(slow, a_pp, a_cmd)
        throttle = p.throttle_for_acceleration(a_cmd / ground_factor, pv)
        servo = p.servo_for_curvature(k_cmd)
        # Standing reference and car within 1 cm: hold the brake rather than creep on noise.
        if any_still:
            hold = still & (np.abs(pv) < 0.02) & ~slow
            if hold.any():
                throttle = np.where(hold, _clip(-0.5 * pv, -1.0, 1.0), throttle)  # stop_throttle
        return _clip(throttle, -1.0, 1.0), _clip(servo, -1.0, 1.0), np.hypot(ex, ey)
