"""Frozen numpy implementations of the vehicle side (model, delay prediction, tracker, positioning,
estimator), the references the compiled kernels and in-place fast paths of ``cpm_traffic.vehicle``
must reproduce: the same bits where only +-*/, sqrt, sin, cos, mod are involved, within 1e-12
relative where atan2, pow, sinh are (numpy's SIMD builds differ from the C library's in the last bits).

These copies stay as they are: changing one changes what the equivalence tests guard.
"""

import numpy as np

from cpm_traffic.vehicle import positioning as P
from cpm_traffic.vehicle.controllers import TRACKER_GAINS, Reference, TrackerGains, stop_throttle, wrap
from cpm_traffic.vehicle.dynamics import DT, DT_NS, ModelParameters

def old_derivatives(params: ModelParameters, yaw, v, throttle, servo, voltage):
    """dx/dt, dy/dt, dyaw/dt, dv/dt of the model for arrays of cars."""
    p = params
    delta = servo + p.p9
    ground = p.p1 * v * (1.0 + p.p2 * delta * delta)
    heading = yaw + p.p3 * delta + p.p10
    f = throttle
    if p.derate_width > 0:
        fade = np.clip(1.0 - (v - p.derate_speed) / p.derate_width, 0.0, 1.0)
        f = np.where(f > 0, f * fade, f)
    dv = p.p5 * v + (p.p6 + p.p7 * voltage) * np.sign(f) * np.abs(f) ** p.p8
    return ground * np.cos(heading), ground * np.sin(heading), p.p4 * v * delta, dv


def old_predict_through_delay(params: ModelParameters, x, y, yaw, v, inputs_in_flight, voltage):
    """State after the inputs already commanded (d, n, 2), by the identified model at 20 ms."""
    x, y, yaw, v = (np.array(a, dtype=float) for a in (x, y, yaw, v))
    for k in range(inputs_in_flight.shape[0]):
        f, s = inputs_in_flight[k, :, 0], inputs_in_flight[k, :, 1]
        dx, dy, dyaw, dv = old_derivatives(params, yaw, v, f, s, voltage)
        x += dx * DT
        y += dy * DT
        yaw += dyaw * DT
        v += dv * DT
    return x, y, wrap(yaw), v


class OldTracker:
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
        px, py, pyaw, pv = old_predict_through_delay(p, x, y, yaw, v, inputs_in_flight, voltage)
        servo_now = inputs_in_flight[-1, :, 1] if inputs_in_flight.shape[0] else np.zeros_like(px)
        delta = servo_now + p.p9
        ground_factor = p.p1 * (1.0 + p.p2 * delta * delta)
        heading = pyaw + p.p3 * delta + p.p10  # direction of motion over ground

        rv = ref.velocity
        v_ref = np.hypot(rv[:, 0], rv[:, 1])
        moving = v_ref > g.min_speed
        # Reference frame: its tangent where it moves; where it crawls, the direction it
        # crawls in (towards its later position); where it stands, the car's heading.
        tx = np.where(moving, rv[:, 0] / np.maximum(v_ref, 1e-9), np.cos(heading))
        ty = np.where(moving, rv[:, 1] / np.maximum(v_ref, 1e-9), np.sin(heading))
        crawl = np.zeros_like(moving)
        if ref.ahead is not None:
            d = np.nan_to_num(ref.ahead - ref.position)
            dn = np.hypot(d[:, 0], d[:, 1])
            crawl = ~moving & (dn > 0.002)
            tx = np.where(crawl, d[:, 0] / np.maximum(dn, 1e-9), tx)
            ty = np.where(crawl, d[:, 1] / np.maximum(dn, 1e-9), ty)
        ex, ey = px - ref.position[:, 0], py - ref.position[:, 1]
        e_long = ex * tx + ey * ty
        e_lat = -ex * ty + ey * tx  # positive: car left of the reference
        ra = ref.acceleration
        a_t = ra[:, 0] * tx + ra[:, 1] * ty
        a_n = -ra[:, 0] * ty + ra[:, 1] * tx
        k_ref = np.where(moving, a_n / np.maximum(v_ref, g.min_speed) ** 2, 0.0)
        e_head = wrap(heading - np.arctan2(ty, tx))

        w, z = g.lateral_omega, g.lateral_zeta
        # steer while the reference or (crawling behind it) the car moves
        fade = np.clip(np.maximum(v_ref, np.where(crawl, np.abs(pv), 0.0)) / (2 * g.min_speed), 0.0, 1.0)
        # e' = sin(e_head) in arc length; e'' = kappa - kappa_ref (small errors)
        k_cmd = k_ref - fade * (w * w * e_lat + 2 * z * w * np.sin(e_head)) / np.maximum(np.cos(e_head), 0.3)
        k_cmd = np.clip(k_cmd, -g.max_curvature_command, g.max_curvature_command)

        ground_speed = pv * ground_factor
        a_cmd = a_t - g.kv_long * (ground_speed - v_ref * np.cos(e_head)) - g.kp_long * e_long
        a_cmd = np.clip(a_cmd, -g.max_accel_command, g.max_accel_command)
        # Slow reference (standing or crawling): pure pursuit onto the point, creeping at
        # most ``creep_speed``; the law above is for a reference that moves.
        target = ref.position if ref.ahead is None else np.where(np.isnan(ref.ahead), ref.position, ref.ahead)
        dx, dy = target[:, 0] - px, target[:, 1] - py
        dist = np.hypot(dx, dy)
        alpha = wrap(np.arctan2(dy, dx) - heading)
        slow = ~moving & (dist > 0.01)
        ahead_ok = np.cos(alpha) > 0.0  # never back up: a point behind is reached by waiting
        k_pp = np.clip(2.0 * np.sin(alpha) / np.maximum(dist, 0.05), -g.max_curvature_command, g.max_curvature_command)
        v_creep = np.where(ahead_ok, np.minimum(g.creep_speed, 2.0 * dist * np.cos(alpha)), 0.0)
        a_pp = np.clip(-g.kv_long * (ground_speed - v_creep), -g.max_accel_command, g.max_accel_command)
        k_cmd = np.where(slow, k_pp, k_cmd)
        a_cmd = np.where(slow, a_pp, a_cmd)
        throttle = p.throttle_for_acceleration(a_cmd / ground_factor, pv)
        servo = p.servo_for_curvature(k_cmd)
        # Standing reference and car within 1 cm: hold the brake rather than creep on noise.
        hold = ~moving & (np.abs(pv) < 0.02) & ~slow
        throttle = np.where(hold, stop_throttle(pv), throttle)
        return np.clip(throttle, -1.0, 1.0), np.clip(servo, -1.0, 1.0), np.hypot(ex, ey)


def old_dynamics_step(d, throttle, servo):
    cmd = np.stack([np.clip(throttle, -1.0, 1.0), np.clip(servo, -1.0, 1.0)], axis=-1)
    if d.params.delay_steps > 0:
        d.applied = d.pending[0]
        d.pending = np.roll(d.pending, -1, axis=0)
        d.pending[-1] = cmd
    else:
        d.applied = cmd
    f, s = d.applied[:, 0], d.applied[:, 1]
    dx, dy, dyaw, dv = old_derivatives(d.params, d.yaw, d.v, f, s, d.voltage)
    d.x += dx * DT
    d.y += dy * DT
    d.yaw = np.mod(d.yaw + dyaw * DT + np.pi, 2 * np.pi) - np.pi
    d.odometer += np.abs(d.v) * DT
    d.v = d.v + dv * DT
    d.accel_forward = dv
    d.yaw_rate = dyaw


class OldPositioning:
    def __init__(self, n, config, rng):
        self.config, self.n, self.rng = config, n, rng
        d = config.delay_steps
        self._line = np.zeros((d + 1, n, 3))
        self._valid = np.zeros((d + 1, n), dtype=bool)
        self._stamp = np.zeros(d + 1, dtype=np.int64)
        self.blind = np.zeros(n, dtype=bool)

    def observe(self, t_ns, x, y, yaw):
        c = self.config
        noise = self.rng.uniform(-1.0, 1.0, size=(self.n, 3)) * np.array([c.noise_xy, c.noise_xy, c.noise_yaw])
        kept = self.rng.random(self.n) >= c.drop_rate
        self._line = np.roll(self._line, -1, axis=0)
        self._valid = np.roll(self._valid, -1, axis=0)
        self._stamp = np.roll(self._stamp, -1)
        self._line[-1, :, 0] = x + noise[:, 0]
        self._line[-1, :, 1] = y + noise[:, 1]
        self._line[-1, :, 2] = wrap(yaw + noise[:, 2])
        self._valid[-1] = kept & ~self.blind
        self._stamp[-1] = t_ns
        if t_ns - self._stamp[0] != c.delay_steps * DT_NS:
            return np.zeros(self.n, dtype=bool), self._line[0], int(self._stamp[0])
        return self._valid[0].copy(), self._line[0], int(self._stamp[0])


def numpy_observe(pos, t_ns, x, y, yaw):
    """Positioning.observe's previous numpy body (its picture of this tick into the ring)."""
    c = pos.config
    if not pos._drawn:
        pos._draw()
    k = pos.DRAW_TICKS - pos._drawn
    pos._drawn -= 1
    noise, kept = pos._noise[k], pos._kept[k]
    slots = pos._stamp.size
    h = pos._head = (pos._head + 1) % slots
    line = pos._line[h]
    np.add(x, noise[:, 0], out=line[:, 0])
    np.add(y, noise[:, 1], out=line[:, 1])
    line[:, 2] = P.wrap(yaw + noise[:, 2])
    np.logical_and(kept, ~pos.blind, out=pos._valid[h])
    pos._stamp[h] = t_ns
    o = (h + 1) % slots
    if t_ns - pos._stamp[o] != c.delay_steps * 20_000_000:
        return np.zeros(pos.n, dtype=bool), pos._line[o].copy(), int(pos._stamp[o])
    return pos._valid[o].copy(), pos._line[o].copy(), int(pos._stamp[o])


class NumpyEstimator:
    """The estimator's previous numpy code (ring of the last d + 1 estimates)."""

    def __init__(self, n, config):
        self.config, self.n = config, n
        self.x, self.y, self.yaw, self.v = np.zeros((4, n))
        self.last_fix_ns = np.full(n, -1, dtype=np.int64)
        self.initialised = np.zeros(n, dtype=bool)
        self._hist = np.zeros((config.delay_steps + 1, n, 3))
        self._head = config.delay_steps

    def predict(self, speed, yaw_rate):
        self.v = np.asarray(speed, dtype=float).copy()
        self.x += self.v * np.cos(self.yaw) * DT
        self.y += self.v * np.sin(self.yaw) * DT
        self.yaw = wrap(self.yaw + yaw_rate * DT)
        self._head = (self._head + 1) % self._hist.shape[0]
        h = self._hist[self._head]
        h[:, 0], h[:, 1], h[:, 2] = self.x, self.y, self.yaw

    def correct(self, valid, fixes, stamp_ns):
        g = self.config.fusion_gain
        new = valid & ~self.initialised
        if new.any():
            self.x[new], self.y[new], self.yaw[new] = fixes[new, 0], fixes[new, 1], fixes[new, 2]
            self._hist[:, new, 0], self._hist[:, new, 1], self._hist[:, new, 2] = self.x[new], self.y[new], self.yaw[new]
            self.initialised |= new
        upd = valid & ~new
        if upd.any():
            past = self._hist[(self._head + 1) % self._hist.shape[0], upd]
            d = np.stack([fixes[upd, 0] - past[:, 0], fixes[upd, 1] - past[:, 1], wrap(fixes[upd, 2] - past[:, 2])], -1) * g
            self.x[upd] += d[:, 0]
            self.y[upd] += d[:, 1]
            self.yaw[upd] = wrap(self.yaw[upd] + d[:, 2])
            self._hist[:, upd] += d[None]
            self._hist[:, upd, 2] = wrap(self._hist[:, upd, 2])
        self.last_fix_ns[valid] = stamp_ns
