"""The lab's speed controller (feed-forward + PI), SpeedCurvature steering and active braking,
vectorised over the cars they serve (reference section 5)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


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
