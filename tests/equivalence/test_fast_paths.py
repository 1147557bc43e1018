"""The fast paths of the control tick against the straightforward code they replaced.

The reference implementations below are the previous versions (np.roll delay lines, per-tick
random draws, every branch of the tracker computed for every car, a k-d tree for every
collision check); the optimised code must reproduce them exactly (same bits) where it does the
same operations. The compiled kernels (``cpm_traffic.kernels.jit``) do the same arithmetic in the same
order but call the C library's atan2, pow, sinh where numpy may use its own SIMD versions (its
AVX-512 builds): they are compared within 1e-12 relative (bit for bit when numpy runs without
them: ``NPY_DISABLE_CPU_FEATURES="X86_V4 AVX512_ICL AVX512_SPR"``).
"""

import numpy as np
import pytest

from cpm_traffic.sim import collisions as C
from cpm_traffic.trajectory import hermite as H
from cpm_traffic.trajectory import checks as TC
from cpm_traffic.vehicle.controllers import Reference, TrajectoryTracker, predict_through_delay, stop_throttle, wrap
from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, DT, DT_NS, FleetDynamics, ModelParameters
from cpm_traffic.vehicle.positioning import Positioning, PositioningConfig, StateEstimator
from cpm_traffic.trajectory.store import TrajectoryStore

from cpm_traffic.vehicle.controllers import TRACKER_GAINS, TrackerGains  # noqa: F401


# --- previous implementations ---------------------------------------------------------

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


def old_hermite(p0, v0, p1, v1, dt_s, tau):
    """Evaluate cubic Hermite segments (reference section 4, basis form).

    ``p0, v0, p1, v1`` have shape (..., 2); ``dt_s`` (segment duration in s)
    and ``tau`` (normalised time in [0, 1], extrapolates outside) have shape
    (...). Everything broadcasts, e.g. segments (S, 1, 2) against query times
    (S, M) or (1, M). The basis form reproduces p0/v0 at tau=0 and p1/v1 at
    tau=1 exactly (the non-zero basis weight there is exactly 1).

    Works per component on (...)-shaped arrays: broadcasting against a
    trailing axis of length 2 would make numpy's inner loops 2 long (slow).
    """
    p0 = np.asarray(p0, dtype=np.float64)
    v0 = np.asarray(v0, dtype=np.float64)
    p1 = np.asarray(p1, dtype=np.float64)
    v1 = np.asarray(v1, dtype=np.float64)
    dt = np.asarray(dt_s, dtype=np.float64)
    t = np.asarray(tau, dtype=np.float64)
    shape = np.broadcast_shapes(p0.shape[:-1], v0.shape[:-1], p1.shape[:-1], v1.shape[:-1], dt.shape, t.shape)

    t2 = t * t
    t3 = t2 * t
    h01 = 3.0 * t2 - 2.0 * t3
    h00 = 1.0 - h01
    h10 = t3 - 2.0 * t2 + t
    h11 = t3 - t2
    inv = 1.0 / dt
    # tau-derivatives of the basis; m = v dt, so dt cancels on the v0/v1 terms
    dh01 = (6.0 * (t - t2)) * inv
    dh10 = 3.0 * t2 - 4.0 * t + 1.0
    dh11 = 3.0 * t2 - 2.0 * t
    ddh01 = (6.0 - 12.0 * t) * (inv * inv)
    ddh10 = (6.0 * t - 4.0) * inv
    ddh11 = (6.0 * t - 2.0) * inv
    j_d = -12.0 * inv * inv * inv
    j_v = 6.0 * inv * inv

    out = np.empty((4, 2) + shape)  # component-major, returned as views
    for k in range(2):  # x and y components
        x0, x1, u0, u1 = p0[..., k], p1[..., k], v0[..., k], v1[..., k]
        d = x1 - x0
        out[0, k] = h00 * x0 + h01 * x1 + dt * (h10 * u0 + h11 * u1)
        out[1, k] = dh01 * d + dh10 * u0 + dh11 * u1
        out[2, k] = ddh01 * d + ddh10 * u0 + ddh11 * u1
        out[3, k] = j_d * d + j_v * (u0 + u1)
    return H.HermiteSample(*(np.moveaxis(f, 0, -1) for f in out))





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


def same(a, b):
    a, b = np.asarray(a), np.asarray(b)
    return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()


def close(a, b, rtol=1e-12):
    """Equal within ``rtol`` relative to the larger magnitude (NaN where the other is NaN); same shape, dtype."""
    a, b = np.asarray(a), np.asarray(b)
    if a.shape != b.shape or a.dtype != b.dtype:
        return False
    if a.dtype.kind != "f":
        return same(a, b)
    scale = np.maximum(np.abs(a), np.abs(b))
    with np.errstate(invalid="ignore"):
        ok = (a == b) | (np.abs(a - b) <= rtol * scale) | (np.isnan(a) & np.isnan(b))
    return bool(ok.all())


# --- tests ---------------------------------------------------------------------------


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_positioning_batched_draws_and_ring_equal_per_tick_version(delay):
    n = 7
    cfg = PositioningConfig(delay_steps=delay, drop_rate=0.2)
    new, old = Positioning(n, cfg, np.random.default_rng(4)), OldPositioning(n, cfg, np.random.default_rng(4))
    rng = np.random.default_rng(9)
    for k in range(3 * Positioning.DRAW_TICKS + 7):
        x, y, yaw = rng.normal(size=(3, n)) * 3
        if k == 40:
            new.blind[2] = old.blind[2] = True
        a, b = new.observe(k * DT_NS, x, y, yaw), old.observe(k * DT_NS, x, y, yaw)
        assert same(a[0], b[0]) and same(a[1], b[1]) and a[2] == b[2]


def test_estimator_ring_equals_rolled_history():
    n, cfg = 5, PositioningConfig()
    est = StateEstimator(n, cfg)
    est.reset(np.arange(n), np.zeros(n), np.ones(n), np.zeros(n))
    hist = est._hist.copy()  # the previous layout, oldest first, kept by hand
    rng = np.random.default_rng(2)
    for k in range(30):
        v, w = rng.uniform(0, 1, n), rng.uniform(-1, 1, n)
        x0, y0, yaw0 = est.x.copy(), est.y.copy(), est.yaw.copy()
        est.predict(v, w)
        hist = np.roll(hist, -1, axis=0)
        hist[-1, :, 0], hist[-1, :, 1], hist[-1, :, 2] = est.x, est.y, est.yaw
        h = (est._head + 1) % est._hist.shape[0]
        assert same(np.roll(est._hist, -h, axis=0), hist)
        valid = rng.random(n) > 0.3
        fixes = np.stack([x0, y0, yaw0], -1) + rng.normal(0, 0.01, (n, 3))
        est.correct(valid, fixes, k * DT_NS)
        upd = valid & est.initialised
        past = hist[0, upd]
        d = np.stack([fixes[upd, 0] - past[:, 0], fixes[upd, 1] - past[:, 1], wrap(fixes[upd, 2] - past[:, 2])], -1) * 0.3
        hist[:, upd] += d[None]
        hist[:, upd, 2] = wrap(hist[:, upd, 2])
        assert same(np.roll(est._hist, -h, axis=0), hist)


@pytest.mark.parametrize("delay", [0, 4])
def test_dynamics_in_place_delay_line_equals_roll(delay):
    p = ModelParameters(delay_steps=delay)
    new, old = FleetDynamics(6, p), FleetDynamics(6, p)
    rng = np.random.default_rng(3)
    new.v[:3] = old.v[:3] = 2.3  # above the derating speed
    for _ in range(40):
        f, s = rng.uniform(-1.5, 1.5, (2, 6))
        new.step(f, s)
        old_dynamics_step(old, f, s)
        for a in ("x", "y", "yaw", "v", "odometer", "applied", "pending", "accel_forward", "yaw_rate"):
            assert close(getattr(new, a), getattr(old, a)), a


def test_predict_through_delay_equals_per_step_derivatives():
    rng = np.random.default_rng(5)
    p = DEFAULT_PARAMETERS
    for trial in range(50):
        n = int(rng.integers(1, 9))
        x, y, yaw = rng.normal(size=(3, n))
        v = rng.uniform(-0.5, 2.5, n) if trial % 2 else rng.uniform(0, 1.5, n)  # some above the derating speed
        inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
        volt = rng.uniform(7, 8.4, n)
        a = predict_through_delay(p, x, y, yaw, v, inputs, volt)
        b = old_predict_through_delay(p, x, y, yaw, v, inputs, volt)
        assert all(close(u, w) for u, w in zip(a, b))


def test_tracker_equals_previous_tracker_on_all_branches():
    rng = np.random.default_rng(6)
    p = DEFAULT_PARAMETERS
    new, old = TrajectoryTracker(p), OldTracker(p)
    for trial in range(300):
        n = int(rng.integers(1, 12))
        x, y, yaw = rng.normal(size=(3, n))
        v = rng.uniform(0, 1.2, n) * (rng.random(n) > 0.3)
        inputs = rng.uniform(-1, 1, (p.delay_steps, n, 2))
        speed = rng.choice([0.0, 0.03, 0.06, 0.8], n) * (rng.random() > 0.2)  # standing, crawling, moving
        h = rng.uniform(-3, 3, n)
        pos = np.stack([x, y], -1) + rng.normal(0, rng.choice([0.001, 0.05]), (n, 2))
        vel = speed[:, None] * np.stack([np.cos(h), np.sin(h)], -1)
        acc = rng.normal(0, 0.5, (n, 2))
        ahead = None
        if trial % 3:
            ahead = pos + rng.normal(0, rng.choice([0.001, 0.01, 0.1]), (n, 2))
            ahead[rng.random(n) < 0.2] = np.nan
        if trial % 7 == 0 and ahead is not None:
            ahead[0] = np.inf
        ref = Reference(pos, vel, acc, ahead)
        volt = np.full(n, 7.8)
        with np.errstate(over="ignore"):  # the inf case
            a = new.control(x, y, yaw, v, inputs, volt, ref)
            b = old.control(x, y, yaw, v, inputs, volt, ref)
        assert all(close(u, w) for u, w in zip(a, b)), trial


def test_locate_hint_equals_bisection():
    rng = np.random.default_rng(8)
    k = 16
    store, fresh = TrajectoryStore(5, capacity=k), None
    t0 = 10**12
    for step in range(200):
        now = t0 + step * 20_000_000
        if step % 10 == 0:
            m = int(rng.integers(2, k))
            t = now - int(rng.integers(0, 3)) * 200_000_000 + np.arange(m, dtype=np.int64) * 200_000_000
            for row in range(5):
                if rng.random() < 0.8:
                    store.receive(row, t, rng.normal(size=(m, 4)), now)
                elif rng.random() < 0.5:
                    store.clear(row)
        q = np.stack([now + np.zeros(5, np.int64), now + 80_000_000 + np.zeros(5, np.int64),
                      now + 480_000_000 + np.zeros(5, np.int64)], 1)
        for query in (q, q[:, 0]):
            valid, start = store.locate(query)
            hint = store._hint
            store._hint = None
            v2, s2 = store.locate(query)  # bisection from scratch
            store._hint = hint
            assert same(valid, v2) and same(start, s2)


def test_all_pairs_overlaps_equal_tree_overlaps():
    rng = np.random.default_rng(0)
    for trial in range(400):
        n = int(rng.integers(0, C._ALL_PAIRS_MAX + 1))
        x, y = rng.uniform(0, rng.uniform(0.2, 3), (2, n))
        yaw = rng.uniform(-4, 4, n)
        length = C.CAR_LENGTH if trial % 2 else rng.uniform(0.1, 0.6, n)
        margin = float(rng.choice([0.0, 0.05]))
        a = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        limit, C._ALL_PAIRS_MAX = C._ALL_PAIRS_MAX, -1
        try:
            b = C.find_overlaps(x, y, yaw, length=length, margin=margin)
        finally:
            C._ALL_PAIRS_MAX = limit
        assert same(a[0], b[0]) and same(a[1], b[1])


def test_hermite_fields_and_segment_maxima_equal_full_evaluation():
    rng = np.random.default_rng(11)
    for trial in range(40):
        s = int(rng.integers(1, 25))
        p0, v0 = rng.normal(size=(2, s, 2))
        p1, v1 = p0 + 0.2 * v0 + rng.normal(0, 0.05, (s, 2)), v0 + rng.normal(0, 0.3, (s, 2))
        dt = rng.uniform(0.1, 0.4, s)
        tau = rng.uniform(-0.2, 1.2, (s, 7))
        new, old = H.hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau), \
            old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau)
        assert all(same(a, b) for a, b in zip(new, old))
        k, a = TC.segment_maxima(p0, v0, p1, v1, dt)
        c = TC._tau_polys(p0, v0, p1, v1, dt)
        grid = np.linspace(0.0, 1.0, 16)
        taus = np.concatenate([np.broadcast_to(grid, (s, 16)), TC._curvature_candidates(c)], axis=1)
        smp = old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], taus)
        k_ref = np.abs(H.curvature(smp)).max(axis=1)
        ends = old_hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], np.array([0.0, 1.0]))
        a_ref = np.hypot(ends.acceleration[..., 0], ends.acceleration[..., 1]).max(axis=1)
        assert same(k, k_ref) and same(a, a_ref)


def test_segment_maxima_reuses_the_last_calls_rows_exactly():
    rng = np.random.default_rng(12)
    s = 30
    p0, v0 = rng.normal(size=(2, s, 2))
    p1, v1 = p0 + 0.2 * v0, v0 + rng.normal(0, 0.5, (s, 2))
    dt = np.full(s, 0.2)
    p1[3] = np.nan
    full = TC._segment_maxima(p0, v0, p1, v1, dt, 16)
    assert all(same(a, b) for a, b in zip(TC.segment_maxima(p0, v0, p1, v1, dt), full))
    pick = rng.permutation(s)[:12]
    sub = TC.segment_maxima(p0[pick], v0[pick], p1[pick], v1[pick], dt[pick])  # all remembered
    assert same(sub[0], full[0][pick]) and same(sub[1], full[1][pick])
    v1b = v1.copy()
    v1b[pick[:4]] += 1e-3  # some rows new
    mixed = TC.segment_maxima(p0[pick], v0[pick], p1[pick], v1b[pick], dt[pick])
    ref = TC._segment_maxima(p0[pick], v0[pick], p1[pick], v1b[pick], dt[pick], 16)
    assert same(mixed[0], ref[0]) and same(mixed[1], ref[1])


def test_segment_maxima_remembers_the_two_last_calls_and_computes_only_new_rows(monkeypatch):
    """The runner checks a message's newest segments, the car the changed ones, then the runner
    the next message's: rows of the two last calls are not computed again (and give the same bits)."""
    rng = np.random.default_rng(5)
    s = 9
    p0, v0 = rng.normal(size=(2, s, 2))
    p1, v1 = p0 + 0.2 * v0, v0 + rng.normal(0, 0.5, (s, 2))
    dt = np.full(s, 0.2)
    full = TC._segment_maxima(p0, v0, p1, v1, dt, 16)
    computed = []
    real = TC._segment_maxima

    def counting(*args):
        computed.append(args[0].shape[0])
        return real(*args)

    monkeypatch.setattr(TC, "_segment_maxima", counting)
    a, b, c = np.arange(0, 3), np.arange(3, 6), np.arange(6, 9)
    for rows in (a, b):
        TC.segment_maxima(p0[rows], v0[rows], p1[rows], v1[rows], dt[rows])
    assert computed == [3, 3]
    both = np.r_[a[1:], b]  # rows of the last and of the one before: nothing computed
    got = TC.segment_maxima(p0[both], v0[both], p1[both], v1[both], dt[both])
    assert computed == [3, 3] and same(got[0], full[0][both]) and same(got[1], full[1][both])
    TC.segment_maxima(p0[c], v0[c], p1[c], v1[c], dt[c])  # now the last two calls are `both` and c
    rows = np.r_[a[:1], c]  # a[0] is three calls back: forgotten, computed again
    got = TC.segment_maxima(p0[rows], v0[rows], p1[rows], v1[rows], dt[rows])
    assert computed == [3, 3, 3, 1] and same(got[0], full[0][rows]) and same(got[1], full[1][rows])
