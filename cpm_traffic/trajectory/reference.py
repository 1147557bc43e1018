"""Built-in reference trajectories on the lab floor: a circle and a figure eight.

They exercise the vehicle side without SUMO (tracking tests, the tracking
demo) and show how a sender streams a trajectory: every period it sends the
newest past point plus the future points up to its horizon, time-ordered
(what both the specification's merge semantics and the lab's firmware,
which only reads the newest message, accept).
"""

from __future__ import annotations

import numpy as np

LAB_CENTER = (2.25, 2.0)  #: the lab floor is 4.5 m x 4.0 m
S_NS = 1_000_000_000


def circle(radius=1.0, speed=1.0, center=LAB_CENTER, t0_ns=0, duration_s=30.0, spacing_s=0.2, phase=0.0):
    """Counter-clockwise circle at constant speed: (t_ns, pv) with points ``spacing_s`` apart."""
    n = int(round(duration_s / spacing_s)) + 1
    t = np.arange(n) * spacing_s
    a = phase + speed / radius * t
    pv = np.stack(
        [center[0] + radius * np.cos(a), center[1] + radius * np.sin(a), -speed * np.sin(a), speed * np.cos(a)], -1
    )
    return t0_ns + np.round(t * S_NS).astype(np.int64), pv


def figure_eight(size=2.0, speed=0.8, center=LAB_CENTER, t0_ns=0, duration_s=30.0, spacing_s=0.2):
    """Figure eight (lemniscate of Gerono, half-width ``size``) driven at constant speed.

    The curve is re-parametrised by arc length so the speed is exactly
    ``speed``; velocities are the curve's tangents times the speed.
    """
    u = np.linspace(0.0, 2 * np.pi, 20001)
    x = size * np.sin(u)
    y = size * np.sin(u) * np.cos(u)
    seg = np.hypot(np.diff(x), np.diff(y))
    s = np.concatenate([[0.0], np.cumsum(seg)])
    length = s[-1]
    n = int(round(duration_s / spacing_s)) + 1
    t = np.arange(n) * spacing_s
    sq = np.mod(speed * t, length)
    uq = np.interp(sq, s, u)
    px, py = size * np.sin(uq), size * np.sin(uq) * np.cos(uq)
    norm = np.hypot(size * np.cos(uq), size * np.cos(2 * uq))
    tx, ty = size * np.cos(uq) / norm, size * np.cos(2 * uq) / norm
    pv = np.stack([center[0] + px, center[1] + py, speed * tx, speed * ty], -1)
    return t0_ns + np.round(t * S_NS).astype(np.int64), pv


def window(t_ns, pv, t_now_ns: int, horizon_ns: int, max_points: int = 100):
    """What a sender sends at ``t_now_ns``: the newest past point plus future points up to the horizon."""
    first = max(int(np.searchsorted(t_ns, t_now_ns, side="right")) - 1, 0)
    last = int(np.searchsorted(t_ns, t_now_ns + horizon_ns, side="right"))
    last = min(last, first + max_points)
    return t_ns[first:last], pv[first:last]
