"""Checks of a trajectory against the limits of ``vehicle_commands.md``.

A sender calls these before publishing; the simulated vehicle applies the
same ones on receipt. Every check returns a list of ``Violation`` (empty when
fine) sorted by index, saying which point or segment fails and by how much.

Conventions: a segment index i means points i..i+1 of the given order.
Checks assume a time-ordered message (the lab firmware needs one);
``check_spacing`` flags any step that is not increasing, the other checks
skip such segments. Malformed input (shapes, dtypes, non-finite values,
negative timestamps) raises ``TrajectoryError`` exactly as the vehicle would.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from cpm_traffic.trajectory.hermite import MIN_SPEED_FOR_CURVATURE, _curvature, _hermite, curvature, evaluate, hermite  # noqa: F401
from cpm_traffic.trajectory.store import TrajectoryError, validate_points
from cpm_traffic.kernels.checks import _maxima_kernel, _recall_kernel, _stationary_kernel

__all__ = [
    "Violation",
    "MIN_SPEED_FOR_HEADING",
    "check_spacing",
    "check_lead",
    "check_limits",
    "check_takeover",
    "check_trajectory",
    "check_cpm_lab",
    "max_curvature",
    "max_acceleration",
]

#: Below this reference speed (m/s) the take-over heading check is skipped:
#: the heading of a standing reference is undefined.
MIN_SPEED_FOR_HEADING = 0.01

_NS = 1e9


@dataclass(frozen=True)
class Violation:
    """One failed check; index is a point index or a segment index (i..i+1)."""

    check: str
    index: int
    value: float
    limit: float
    message: str


def _times(t_ns) -> np.ndarray:
    t = np.asarray(t_ns)
    if t.ndim != 1 or t.dtype.kind not in "iu":
        raise TrajectoryError(f"t_ns: expected 1-D integer nanoseconds, got shape {t.shape} dtype {t.dtype}")
    return t.astype(np.int64)


def _by_index(violations: list[Violation]) -> list[Violation]:
    return sorted(violations, key=lambda v: v.index)


def check_spacing(t_ns, min_s: float = 0.1, max_s: float = 0.4) -> list[Violation]:
    """Time between consecutive points must lie in [min_s, max_s] (spec)."""
    t = _times(t_ns)
    dt = (t[1:] - t[:-1]) / _NS
    out = []
    for i in np.flatnonzero((dt < min_s) | (dt > max_s)):
        d = float(dt[i])
        if d <= 0:
            msg, limit = f"timestamps not increasing ({d * 1e3:.1f} ms step)", min_s
        elif d < min_s:
            msg, limit = f"spacing {d * 1e3:.1f} ms below minimum {min_s * 1e3:.0f} ms", min_s
        else:
            msg, limit = f"spacing {d * 1e3:.1f} ms above maximum {max_s * 1e3:.0f} ms", max_s
        out.append(Violation("spacing", int(i), d, limit, f"segment {i} (t={int(t[i])}ns): {msg}"))
    return out


def check_lead(t_ns, send_time_ns: int, min_lead_s: float = 1.0) -> list[Violation]:
    """The newest point must lie at least min_lead_s after the send time.

    The message needs network and controller lead time (spec: 1 s should be
    enough); the MPC also samples its reference up to 360 ms ahead.
    """
    t = _times(t_ns)
    if t.size == 0:
        return []
    i = int(np.argmax(t))
    lead = (int(t[i]) - int(send_time_ns)) / _NS
    if lead >= min_lead_s:
        return []
    return [
        Violation(
            "lead",
            i,
            lead,
            min_lead_s,
            f"point {i} (t={int(t[i])}ns), the newest, is {lead:.3f} s after the send time, "
            f"needs at least {min_lead_s} s",
        )
    ]


def _segment_polys(t, p):
    """Per segment: dt (s), ok mask, and tau-polynomial coefficients (S, 4, 2)."""
    dt_ns = t[1:] - t[:-1]
    ok = dt_ns > 0
    dt = np.where(ok, dt_ns, 1) / _NS
    return dt, ok, _tau_polys(p[:-1, :2], p[:-1, 2:], p[1:, :2], p[1:, 2:], dt)


def _tau_polys(p0, v0, p1, v1, dt):
    with np.errstate(over="ignore", invalid="ignore"):
        m0 = v0 * dt[:, None]
        m1 = v1 * dt[:, None]
        d = p1 - p0
        return np.stack([p0, m0, 3 * d - 2 * m0 - m1, m0 + m1 - 2 * d], axis=1)


def _polymul(a, b):
    """Product of ascending coefficient arrays (..., n) x (..., m), batched."""
    out = np.zeros(a.shape[:-1] + (a.shape[-1] + b.shape[-1] - 1,))
    for i in range(a.shape[-1]):  # loop over polynomial degree, not data
        out[..., i : i + b.shape[-1]] += a[..., i : i + 1] * b
    return out


def _polyder(a):
    return a[..., 1:] * np.arange(1, a.shape[-1])


def _curvature_candidates(c: np.ndarray) -> np.ndarray:
    """tau in [0, 1] of every stationary point of k(tau)^2 per segment, (S, 5).

    k = N / D^(3/2) with N = V x A (quadratic in tau) and D = |V|^2 (quartic),
    V, A the tau-derivatives. d(k^2)/dtau = N D^2 (2 N' D - 3 N D') / D^5, so
    interior extrema of |k| are roots of the quintic P = 2 N' D - 3 N D'.
    Roots come from batched companion-matrix eigenvalues; a negligible
    leading coefficient is replaced by a tiny one (moves roots in [0, 1] by
    rounding only, sends the spurious ones far away). All real parts are
    clipped to [0, 1], so every candidate is a real point of the segment.
    """
    c1, c2, c3 = c[:, 1], c[:, 2], c[:, 3]

    def cross(a, b):
        return a[:, 0] * b[:, 1] - a[:, 1] * b[:, 0]

    n_poly = np.stack([2 * cross(c1, c2), 6 * cross(c1, c3), 6 * cross(c2, c3)], axis=-1)
    vx = np.stack([c1[:, 0], 2 * c2[:, 0], 3 * c3[:, 0]], axis=-1)
    vy = np.stack([c1[:, 1], 2 * c2[:, 1], 3 * c3[:, 1]], axis=-1)
    d_poly = _polymul(vx, vx) + _polymul(vy, vy)
    p = 2 * _polymul(_polyder(n_poly), d_poly) - 3 * _polymul(n_poly, _polyder(d_poly))  # (S, 6)
    p[~np.isfinite(p).all(axis=-1)] = 0.0  # absurd values overflowed: the samples judge them

    scale = np.max(np.abs(p), axis=-1, keepdims=True)
    scale[scale == 0] = 1.0
    p = p / scale
    lead = p[:, 5].copy()
    tiny = 1e-9
    small = np.abs(lead) < tiny
    lead[small] = np.where(lead[small] < 0, -tiny, tiny)
    s = len(p)
    comp = np.zeros((s, 5, 5))
    comp[:, np.arange(1, 5), np.arange(4)] = 1.0
    comp[:, :, 4] = -p[:, :5] / lead[:, None]
    roots = np.linalg.eigvals(comp)
    return np.clip(roots.real, 0.0, 1.0)


def _segment_curvature(t, p, samples_per_segment: int):
    """Max |k| per segment, its tau, and the ok mask (dt > 0)."""
    with np.errstate(over="ignore", invalid="ignore"):
        return _segment_curvature_raw(t, p, samples_per_segment)


def _segment_curvature_raw(t, p, samples_per_segment):
    dt, ok, c = _segment_polys(t, p)
    k, tau = _curvature_maxima(p[:-1, :2], p[:-1, 2:], p[1:, :2], p[1:, 2:], dt, c, samples_per_segment)
    k[~ok] = 0.0
    return k, tau, ok


def _curvature_maxima(p0, v0, p1, v1, dt, c, samples_per_segment, candidates=None):
    s = len(dt)
    if s == 0:
        return np.zeros(0), np.zeros(0)
    grid = np.linspace(0.0, 1.0, max(int(samples_per_segment), 2))
    cand = _curvature_candidates(c) if candidates is None else candidates
    tau = np.concatenate([np.broadcast_to(grid, (s, grid.size)), cand], axis=1)
    _, vel, acc, _ = _hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], tau,
                              (False, True, True, False))
    k = np.abs(_curvature(vel, acc))
    k[np.isnan(k)] = np.inf  # overflow from absurd values is a violation, not a pass
    j = np.argmax(k, axis=1)
    rows = np.arange(s)
    return k[rows, j], tau[rows, j]


def segment_maxima(p0, v0, p1, v1, dt_s, samples_per_segment: int = 16):
    """Max |curvature| (1/m) and max |acceleration| (m/s^2) of many independent segments.

    ``p0, v0, p1, v1`` are (S, 2), ``dt_s`` (S,) > 0: the same dense method as
    :func:`check_limits` (stationary points of the curvature plus samples;
    acceleration at the ends), for a fleet's new segments in one call.
    """
    p0, v0, p1, v1 = (np.asarray(a, dtype=np.float64) for a in (p0, v0, p1, v1))
    dt = np.asarray(dt_s, dtype=np.float64)
    # Segments are independent. The fleet runner checks each new segment as it sends it, the car
    # checks it again on receipt, and the runner's next message repeats most of it: the rows of
    # the last two calls are remembered (keyed by their exact bits), so a call only computes
    # segments not seen in those. A row is found by a hash of its bits (sorted, searched), then
    # compared bit for bit: a hash shared by other rows at most makes a row computed again.
    s = dt.shape[0] if dt.ndim == 1 else -1
    if s > 0 and all(a.shape == (s, 2) for a in (p0, v0, p1, v1)):
        bits = np.concatenate([p0, v0, p1, v1, dt[:, None]], axis=1).view(np.uint64)
        h = _row_hash(bits)
        memory = _LAST_MAXIMA.get(samples_per_segment, ())
        k, a = np.empty(s), np.empty(s)
        miss = np.ones(s, dtype=bool)
        left = s
        for seen_bits, seen_k, seen_a, order, seen_h in memory:  # (the look-up of each in one compiled call)
            if not left:
                break
            left = _recall_kernel(bits, h, seen_bits, seen_h, order, seen_k, seen_a, k, a, miss)
        if left:
            rows = np.flatnonzero(miss) if left < s else slice(None)
            k[rows], a[rows] = _segment_maxima(p0[rows], v0[rows], p1[rows], v1[rows], dt[rows], samples_per_segment)
        order = np.argsort(h, kind="stable")
        _LAST_MAXIMA[samples_per_segment] = ((bits, k.copy(), a.copy(), order, h[order]),) + tuple(memory[:1])
        return k, a
    return _segment_maxima(p0, v0, p1, v1, dt, samples_per_segment)


#: samples_per_segment -> ((row bits (S, 9), k, a, argsort of the row hashes, the sorted hashes) of the
#: last segment_maxima call, the same of the call before)
_LAST_MAXIMA: dict = {}
#: odd 64-bit multipliers of the row hash (any fixed values: a hash only finds candidates)
_HASH_MULTIPLIERS = np.array([0x9E3779B97F4A7C15, 0xC2B2AE3D27D4EB4F, 0x165667B19E3779F9, 0xD6E8FEB86659FD93,
                              0xFF51AFD7ED558CCD, 0xC4CEB9FE1A85EC53, 0x94D049BB133111EB, 0xBF58476D1CE4E5B9,
                              0x2545F4914F6CDD1D], dtype=np.uint64)


def _row_hash(bits: np.ndarray) -> np.ndarray:
    """A 64-bit hash of each row of ``bits`` (S, 9) uint64 (wrapping products, xor-folded)."""
    m = bits * _HASH_MULTIPLIERS
    m ^= m >> np.uint64(29)
    return np.bitwise_xor.reduce(m, axis=1)


def _segment_maxima(p0, v0, p1, v1, dt, samples_per_segment):
    """``segment_maxima`` without its memory of the last call."""
    if _kernel_inputs(p0, v0, p1, v1, dt):
        s = dt.shape[0]
        k = np.empty(s)
        a = _exact_maxima_into(p0, v0, p1, v1, dt, _unit_grid(max(int(samples_per_segment), 2)), np.empty((s, 5)),
                               k, np.empty(s), np.empty((s, 2, 2))).max(axis=1)
        return k, np.where(np.isnan(a), np.inf, a)
    return _segment_maxima_numpy(p0, v0, p1, v1, dt, samples_per_segment)


def _exact_maxima_into(p0, v0, p1, v1, dt, grid, cand, k, tau, acc):
    """The compiled path of ``_segment_maxima`` into the caller's arrays (float64 segments as
    ``_kernel_inputs`` takes them; ``cand`` (S, 5), ``k``, ``tau`` (S,), ``acc`` (S, 2, 2)): the
    largest |curvature| of each segment in ``k`` (at the samples ``grid`` and the curvature's
    stationary points, the real roots in (0, 1) that ``kernels.checks._stationary_kernel`` finds);
    returns |acceleration| at its two ends (S, 2)."""
    _stationary_kernel(p0, v0, p1, v1, dt, cand)
    _maxima_kernel(p0, v0, p1, v1, dt, grid, cand, k, tau, acc)
    with np.errstate(over="ignore", invalid="ignore"):
        return np.hypot(acc[..., 0], acc[..., 1])


def _kernel_inputs(p0, v0, p1, v1, dt) -> bool:
    """Float64 segments (S, 2) and durations (S,), S > 0: the compiled path takes them as they are."""
    if not (isinstance(dt, np.ndarray) and dt.dtype == np.float64 and dt.ndim == 1 and dt.shape[0] > 0):
        return False
    shape = (dt.shape[0], 2)
    for a in (p0, v0, p1, v1):
        if not (isinstance(a, np.ndarray) and a.dtype == np.float64 and a.shape == shape):
            return False
    return True


@functools.lru_cache(maxsize=None)
def _unit_grid(samples: int) -> np.ndarray:
    """``np.linspace(0, 1, samples)``, made once per count (read-only): the compiled maxima take it
    on every call, a few hundred calls per simulated minute, each a fresh linspace otherwise."""
    grid = np.linspace(0.0, 1.0, samples)
    grid.flags.writeable = False
    return grid


def _segment_maxima_numpy(p0, v0, p1, v1, dt, samples_per_segment, candidates=None):
    """The vectorised numpy version. With the compiled path's ``candidates`` (its taus of the
    stationary points, ``kernels.checks._stationary_kernel``) the same bits; without, the real
    parts of the companion matrices' eigenvalues (``_curvature_candidates``): the same maxima to
    rounding where the speed stays above ``MIN_SPEED_FOR_CURVATURE`` (see kernels/checks.py)."""
    with np.errstate(over="ignore", invalid="ignore"):
        c = _tau_polys(p0, v0, p1, v1, dt)
        k, _ = _curvature_maxima(p0, v0, p1, v1, dt, c, samples_per_segment, candidates)
        acc = _hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt[:, None], np.array([0.0, 1.0]),
                       (False, False, True, False))[2]
        a = np.hypot(acc[..., 0], acc[..., 1]).max(axis=1) if len(dt) else np.zeros(0)
    a = np.where(np.isnan(a), np.inf, a)
    return k, a


def sampled_maxima(p0, v0, p1, v1, dt_s, samples: int = 17):
    """Max |curvature| at ``samples`` evenly spaced points and max |acceleration| (exact: it is
    linear along a cubic, so at an end) of many segments: a cheap lower bound of
    :func:`segment_maxima`, for screening which segments need the exact check."""
    if _kernel_inputs(p0, v0, p1, v1, dt_s) and samples >= 2:
        s = dt_s.shape[0]
        k, tau, acc = np.empty(s), np.empty(s), np.empty((s, 2, 2))
        _maxima_kernel(p0, v0, p1, v1, dt_s, _unit_grid(samples), np.zeros((s, 0)), k, tau, acc)
        with np.errstate(over="ignore", invalid="ignore"):
            a = np.hypot(acc[..., 0], acc[..., 1]).max(axis=1)
        return k, np.where(np.isnan(a), np.inf, a)
    return _sampled_maxima_numpy(p0, v0, p1, v1, dt_s, samples)


def _sampled_maxima_numpy(p0, v0, p1, v1, dt_s, samples: int = 17):
    """``sampled_maxima`` vectorised in numpy (the reference of the compiled path)."""
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        dt = np.asarray(dt_s, dtype=np.float64)[:, None]
        tau = np.linspace(0.0, 1.0, samples)
        _, vel, acc, _ = _hermite(p0[:, None], v0[:, None], p1[:, None], v1[:, None], dt, tau,
                                  (False, True, True, False))
        k = np.abs(_curvature(vel, acc))
        k = np.where(np.isnan(k), np.inf, k).max(axis=1)
        a = np.hypot(acc[:, [0, -1], 0], acc[:, [0, -1], 1]).max(axis=1)
    return k, np.where(np.isnan(a), np.inf, a)


def _segment_acceleration(t, p):
    """Max |a| per segment (exact: at an endpoint), its tau, the ok mask.

    Each component of a(tau) is affine, so |a(tau)| is convex in tau and its
    maximum over [0, 1] is at tau = 0 or 1.
    """
    dt, ok, _ = _segment_polys(t, p)
    tau = np.array([0.0, 1.0])
    with np.errstate(over="ignore", invalid="ignore"):
        acc = _hermite(p[:-1, None, :2], p[:-1, None, 2:], p[1:, None, :2], p[1:, None, 2:], dt[:, None], tau,
                       (False, False, True, False))[2]
    a = np.hypot(acc[..., 0], acc[..., 1])
    a[np.isnan(a)] = np.inf  # overflow from absurd values is a violation, not a pass
    a[~ok] = 0.0
    j = np.argmax(a, axis=1)
    rows = np.arange(len(dt))
    return a[rows, j], tau[j], ok


def max_curvature(t_ns, pv, samples_per_segment: int = 16) -> tuple[float, int]:
    """(max |curvature| in 1/m over the whole trajectory, its segment index).

    (0.0, -1) when there is no segment.
    """
    t, p = validate_points(t_ns, pv)
    k, _, _ = _segment_curvature(t, p, samples_per_segment)
    if k.size == 0:
        return 0.0, -1
    i = int(np.argmax(k))
    return float(k[i]), i


def max_acceleration(t_ns, pv) -> tuple[float, int]:
    """(max |acceleration| in m/s^2 over the whole trajectory, its segment)."""
    t, p = validate_points(t_ns, pv)
    a, _, _ = _segment_acceleration(t, p)
    if a.size == 0:
        return 0.0, -1
    i = int(np.argmax(a))
    return float(a[i]), i


def check_limits(
    t_ns,
    pv,
    max_curvature: float = 3.0,
    max_acceleration: float = 5.0,
    samples_per_segment: int = 16,
) -> list[Violation]:
    """Curvature and acceleration limits, everywhere along every segment.

    Acceleration: exact maximum (endpoint, see ``_segment_acceleration``).
    Curvature: |k| is evaluated at both endpoints, at every stationary point
    of k^2 inside the segment (roots of a quintic, see
    ``_curvature_candidates``) and, as a safety net, at
    ``samples_per_segment`` uniform samples. The maximum over [0, 1] of a
    smooth function is at an endpoint or a stationary point, so the value
    found is the true maximum up to rounding. Exception: k is defined 0
    below MIN_SPEED_FOR_CURVATURE, so near a stop the supremum can sit at
    that speed threshold; there |k| ~ 1/speed is huge and the samples catch it.
    """
    t, p = validate_points(t_ns, pv)
    out = []
    k, k_tau, _ = _segment_curvature(t, p, samples_per_segment)
    for i in np.flatnonzero(k > max_curvature):
        out.append(
            Violation(
                "curvature",
                int(i),
                float(k[i]),
                max_curvature,
                f"segment {i} (t={int(t[i])}ns): curvature {k[i]:.2f}/m exceeds {max_curvature}/m "
                f"(peak at tau={k_tau[i]:.2f})",
            )
        )
    a, a_tau, _ = _segment_acceleration(t, p)
    for i in np.flatnonzero(a > max_acceleration):
        at = "start" if a_tau[i] == 0.0 else "end"
        out.append(
            Violation(
                "acceleration",
                int(i),
                float(a[i]),
                max_acceleration,
                f"segment {i} (t={int(t[i])}ns): acceleration {a[i]:.2f} m/s^2 exceeds "
                f"{max_acceleration} m/s^2 (at the segment {at})",
            )
        )
    return _by_index(out)


def check_takeover(
    t_ns,
    pv,
    x: float,
    y: float,
    yaw: float,
    t_now_ns: int,
    max_distance: float = 0.5,
    max_yaw_deg: float = 30.0,
) -> list[Violation]:
    """On taking control, the reference at t_now must match the vehicle pose.

    Spec: ~0.5 m and ~30 degrees are tolerated, beyond that the controller
    stops the car. Heading comes from the reference velocity; the heading
    part is skipped when the reference speed is below MIN_SPEED_FOR_HEADING.
    The reference must have a segment at t_now (t_i <= t_now < t_(i+1)),
    as the vehicle requires; points are sorted first as the vehicle does.
    """
    t, p = validate_points(t_ns, pv)
    order = np.argsort(t, kind="stable")
    t, p = t[order], p[order]
    now = int(t_now_ns)
    if not (t[0] <= now < t[-1]):
        i = 0 if now < t[0] else len(t) - 1
        late = (now - int(t[i])) / _NS
        return [
            Violation(
                "takeover_time",
                i,
                late,
                0.0,
                f"no reference segment at t_now={now}ns: points cover [{int(t[0])}, {int(t[-1])}) ns "
                f"(t_now is {abs(late):.3f} s {'before' if late < 0 else 'after'} point {i})",
            )
        ]
    _, smp = evaluate(t, p, np.array([now], dtype=np.int64))
    i = int(np.searchsorted(t, now, side="right") - 1)
    pos = smp.position[0]
    vel = smp.velocity[0]
    out = []
    dist = float(np.hypot(pos[0] - x, pos[1] - y))
    if dist > max_distance:
        out.append(
            Violation(
                "takeover_distance",
                i,
                dist,
                max_distance,
                f"segment {i} (t={int(t[i])}ns): reference at t_now is {dist:.2f} m from the vehicle, "
                f"more than {max_distance} m",
            )
        )
    if np.hypot(vel[0], vel[1]) >= MIN_SPEED_FOR_HEADING:
        ref_yaw = np.arctan2(vel[1], vel[0])
        err = float(np.degrees(abs((ref_yaw - yaw + np.pi) % (2 * np.pi) - np.pi)))
        if err > max_yaw_deg:
            out.append(
                Violation(
                    "takeover_yaw",
                    i,
                    err,
                    max_yaw_deg,
                    f"segment {i} (t={int(t[i])}ns): reference heading differs from the vehicle's by "
                    f"{err:.1f} deg, more than {max_yaw_deg} deg",
                )
            )
    return out


#: What the lab's firmware and MPC refuse (cpm_lab_reference.md, sections 3 and 5); the car's side
#: of these rules is ``vehicle.command_stack`` with ``firmware = "cpm_lab"``.
CPM_LAB_COVERAGE_NS = 360_000_000
CPM_LAB_MAX_CURVATURE = 50.0
CPM_LAB_MAX_ACCELERATION = 20.0


def check_cpm_lab(t_ns, pv, valid_after_ns: int, hold_ns: int = 0) -> list[Violation]:
    """What the lab's firmware would refuse in this message, used from ``valid_after_ns`` until
    ``hold_ns`` later (a sender's period: its next message takes over then):

    - points not strictly time-ordered (section 3: the firmware needs them so);
    - no point at or before ``valid_after_ns`` (section 5: the MPC samples from now);
    - the last point before ``valid_after_ns + hold_ns + 360 ms`` (section 5: the MPC's reference
      reaches now + 360 ms);
    - a segment above 50/m curvature or 20 m/s^2 (section 5: the firmware's plausibility limits).
    """
    t, p = validate_points(t_ns, pv)
    out = []
    back = np.flatnonzero(np.diff(t) <= 0)
    for i in back:
        out.append(Violation("cpm_lab_order", int(i) + 1, float(t[i + 1]), float(t[i]),
                             f"point {int(i) + 1} (t={int(t[i + 1])}ns) is not after point {int(i)} (t={int(t[i])}ns): "
                             "the cpm_lab firmware needs time-ordered points"))
    va = int(valid_after_ns)
    if not (t <= va).any():
        out.append(Violation("cpm_lab_start", 0, (int(t.min()) - va) / _NS, 0.0,
                             f"no point at or before valid_after {va}ns (first t={int(t.min())}ns): the cpm_lab MPC "
                             "needs one"))
    need = va + int(hold_ns) + CPM_LAB_COVERAGE_NS
    if int(t.max()) < need:
        out.append(Violation("cpm_lab_coverage", int(np.argmax(t)), (int(t.max()) - va) / _NS, (need - va) / _NS,
                             f"the last point (t={int(t.max())}ns) is before {need}ns: the cpm_lab MPC needs the "
                             f"reference to reach now + 360 ms"))
    if not back.size and t.size >= 2:
        out += [Violation("cpm_lab_" + v.check, v.index, v.value, v.limit, v.message) for v in
                check_limits(t, p, max_curvature=CPM_LAB_MAX_CURVATURE, max_acceleration=CPM_LAB_MAX_ACCELERATION)]
    return _by_index(out)


_LIMIT_KEYS = {
    "min_s": "spacing",
    "max_s": "spacing",
    "min_lead_s": "lead",
    "max_curvature": "limits",
    "max_acceleration": "limits",
    "samples_per_segment": "limits",
}


def check_trajectory(t_ns, pv, send_time_ns: int | None = None, firmware: str = "spec", valid_after_ns=None,
                     hold_ns: int = 0, **limits) -> list[Violation]:
    """Run every check that applies: spacing, limits, and lead if a send time
    is given. ``limits`` are passed to the individual checks (min_s, max_s,
    min_lead_s, max_curvature, max_acceleration, samples_per_segment).
    ``firmware = "cpm_lab"`` adds :func:`check_cpm_lab` (what the lab's firmware refuses) for
    ``valid_after_ns`` (default: the send time) and ``hold_ns``.
    Take-over needs a vehicle pose: call ``check_takeover`` for that.
    """
    if firmware not in ("spec", "cpm_lab"):
        raise ValueError(f"firmware = {firmware!r}: expected 'spec' or 'cpm_lab'")
    unknown = set(limits) - set(_LIMIT_KEYS)
    if unknown:
        raise TypeError(f"unknown limits {sorted(unknown)}; known: {sorted(_LIMIT_KEYS)}")
    t, p = validate_points(t_ns, pv)

    def pick(group):
        return {k: v for k, v in limits.items() if _LIMIT_KEYS[k] == group}

    out = check_spacing(t, **pick("spacing"))
    out += check_limits(t, p, **pick("limits"))
    if send_time_ns is not None:
        out += check_lead(t, send_time_ns, **pick("lead"))
    if firmware == "cpm_lab":
        va = send_time_ns if valid_after_ns is None else valid_after_ns
        if va is None:
            raise TypeError("check_trajectory(firmware='cpm_lab') needs send_time_ns or valid_after_ns")
        out += check_cpm_lab(t, p, va, hold_ns)
    return _by_index(out)
