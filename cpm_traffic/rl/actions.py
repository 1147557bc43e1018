"""The env's two action modes: their spaces and how an action reaches the cars.

- ``"high"``: ``[speed_factor in [0, 1.2], lane in [-1, 1]]``; ``lane`` is rounded to -1
  (right), 0 (keep), +1 (left), and acts only on multi-lane edges (the lab map and the
  generated grids have one lane per edge) and for cars at 0.5 m/s or faster in SUMO.
  Applied to the car's SUMO vehicle (``setSpeedFactor``, ``changeLaneRelative``) before
  each SUMO step; the lane-following agent turns SUMO's motion into the trajectory the car
  is sent. SUMO runs the planning lead (1.8 s) ahead, so an action shows in the car's
  motion that much later (the planned points in the observation show it at once).
- ``"low"``: ``[throttle, servo] in [-1, 1]^2`` sent as a ``VehicleCommandDirect`` every
  step (Direct outranks everything in the command stack). No trajectories are sent; the
  car's SUMO vehicle follows the car (``moveToXY`` every SUMO step) so background traffic
  sees it. Reverse throttle is limited to :func:`reverse_throttle_limit`: the identified
  model (``cpm_lab_reference.md`` section 6) derates only forward throttle, so full reverse
  would settle at ``motor_gain / -p5`` (about 4.5 m/s, 2.2x the derated forward top speed
  and beyond what the lab's firmware drives); the limit makes the reverse top speed the
  forward one. The model itself is left as identified (the fleet runs depend on it).
"""

from __future__ import annotations

import numpy as np
from gymnasium import spaces

from cpm_traffic.vehicle.dynamics import DEFAULT_PARAMETERS, ModelParameters

MODES = ("high", "low")


def action_space(mode: str) -> spaces.Box:
    if mode == "high":
        return spaces.Box(np.array([0.0, -1.0], np.float32), np.array([1.2, 1.0], np.float32))
    return spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)


def default_action(mode: str) -> np.ndarray:
    """The action of an agent missing from an action dict: drive on (high), coast (low)."""
    return np.array([1.0, 0.0]) if mode == "high" else np.zeros(2)


def forward_top_speed(p: ModelParameters = DEFAULT_PARAMETERS) -> float:
    """Speed where full forward throttle, derated, gives dv/dt = 0 (bisection on the model)."""
    lo, hi = 0.0, p.derate_speed + p.derate_width
    for _ in range(60):
        v = 0.5 * (lo + hi)
        fade = min(max(1.0 - (v - p.derate_speed) / p.derate_width, 0.0), 1.0) if v > p.derate_speed else 1.0
        if p.p5 * v + p.motor_gain * fade > 0:
            lo = v
        else:
            hi = v
    return 0.5 * (lo + hi)


def reverse_throttle_limit(p: ModelParameters = DEFAULT_PARAMETERS) -> float:
    """The reverse throttle (< 0) whose steady-state speed is the forward top speed."""
    return -float((forward_top_speed(p) * -p.p5 / p.motor_gain) ** (1.0 / p.p8))


REVERSE_LIMIT = reverse_throttle_limit()


def apply_low(actions: np.ndarray) -> np.ndarray:
    """Low-mode actions as the throttle and servo sent: NaN to 0, clipped, reverse limited."""
    a = np.clip(np.nan_to_num(np.asarray(actions, dtype=float)), -1.0, 1.0)
    a[:, 0] = np.maximum(a[:, 0], REVERSE_LIMIT)
    return a


def apply_high(actions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """High-mode actions as (speed factor, lane request in {-1, 0, 1})."""
    speed = np.clip(np.nan_to_num(actions[:, 0], nan=1.0), 0.0, 1.2)
    lane = np.nan_to_num(actions[:, 1])
    return speed, np.where(lane > 1 / 3, 1, np.where(lane < -1 / 3, -1, 0))
