"""Command builders for the command-stack tests: one valid message of each kind, a straight trajectory."""

import math

import numpy as np

from cpm_traffic.vehicle import messages as m

S = 1_000_000_000
MS = 1_000_000


def straight(t0_ns, x0=0.0, y0=0.0, yaw=0.0, speed=0.5, duration_s=3.0, spacing_s=0.2):
    """(t_ns, pv) of a line at constant ``speed`` from (x0, y0) along ``yaw``, a point every ``spacing_s``."""
    n = int(round(duration_s / spacing_s)) + 1
    t = t0_ns + np.arange(n, dtype=np.int64) * int(spacing_s * S)
    s = speed * (t - t0_ns) / S
    pv = np.stack([x0 + s * math.cos(yaw), y0 + s * math.sin(yaw),
                   np.full(n, speed * math.cos(yaw)), np.full(n, speed * math.sin(yaw))], -1)
    return t, pv


def direct(vid, t_create, va=None, f=0.3, s=0.1):
    return m.VehicleCommandDirect(vid, m.header(t_create, va), f, s)


def speed_curv(vid, t_create, va=None, v=0.5, k=0.5):
    return m.VehicleCommandSpeedCurvature(vid, m.header(t_create, va), v, k)


def path(vid, t_create, va=None, speed=0.5):
    pts = [m.PathPoint(m.Pose2D(0.1 * i, 0.0, 0.0), 0.1 * i) for i in range(20)]
    return m.VehicleCommandPathTracking(vid, m.header(t_create, va), pts, speed)


def trajectory(vid, t_create, va=None):
    t, pv = straight(t_create)
    return m.trajectory_command(vid, t, pv, t_create, va)


MAKERS = {"direct": direct, "speed_curvature": speed_curv, "path_tracking": path, "trajectory": trajectory}
