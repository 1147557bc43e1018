"""Path tracking (PathTracking commands): the Stanley law on the front axle, vectorised over cars."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
