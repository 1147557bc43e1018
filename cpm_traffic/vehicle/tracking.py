"""Tracking experiments: simulated cars streamed a built-in reference, errors measured.

This is the vehicle side on its own (no SUMO): it is how the tracking floor
is tested and what ``cpm-traffic track`` prints.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.trajectory import reference as refs
from cpm_traffic.trajectory.hermite import evaluate
from cpm_traffic.vehicle.positioning import PositioningConfig
from cpm_traffic.vehicle.fleet import SimulatedFleet

S_NS = 1_000_000_000


def track_reference(shape: str = "circle", *, duration_s: float = 20.0, seed: int = 0, cars: int = 1,
                    positioning: PositioningConfig = PositioningConfig(), settle_s: float = 2.0,
                    horizon_s: float = 1.6, period_s: float = 0.2) -> dict:
    """Stream ``shape`` to ``cars`` simulated cars (each phase-shifted) and measure tracking.

    Returns the mean and max distance to the reference and the mean speed
    error after ``settle_s``, and the deactivations seen.
    """
    if shape == "circle":
        make = lambda k: refs.circle(radius=1.0, speed=1.0, duration_s=duration_s + horizon_s + 1,  # noqa: E731
                                     spacing_s=period_s, phase=2 * np.pi * k / max(cars, 1))
    elif shape == "figure_eight":
        make = lambda k: refs.figure_eight(speed=0.8, duration_s=duration_s + horizon_s + 1, spacing_s=period_s)  # noqa: E731
    else:
        raise ValueError(f"unknown reference shape {shape!r}; use 'circle' or 'figure_eight'")
    trajs = [make(k) for k in range(cars)]
    fleet = SimulatedFleet(range(cars), seed=seed, positioning=positioning)
    for k, (t, pv) in enumerate(trajs):
        fleet.place([k], pv[0, 0], pv[0, 1], float(np.arctan2(pv[0, 3], pv[0, 2])))
    period_ns, horizon_ns = int(period_s * S_NS), int(horizon_s * S_NS)
    errors, speed_errors = [], []
    n_ticks = int(duration_s * S_NS // 20_000_000)
    for tick in range(n_ticks):
        now = fleet.t_ns
        if now % period_ns == 0:
            for k, (t, pv) in enumerate(trajs):
                tw, pw = refs.window(t, pv, now, horizon_ns)
                fleet.send_trajectory(k, tw, pw)
        fleet.tick()
        if fleet.t_ns >= settle_s * S_NS:
            d = fleet.dynamics
            for k, (t, pv) in enumerate(trajs):
                ok, s = evaluate(t, pv, np.array([fleet.t_ns]))
                ground = d.v[k] * fleet.params.p1 * (1 + fleet.params.p2 * (fleet.servo[k] + fleet.params.p9) ** 2)
                errors.append(np.hypot(d.x[k] - s.position[0, 0], d.y[k] - s.position[0, 1]))
                speed_errors.append(abs(ground - np.hypot(*s.velocity[0])))
    events = fleet.drain_events()
    return {
        "shape": shape,
        "cars": cars,
        "duration_s": duration_s,
        "tracking_error_mean_m": float(np.mean(errors)),
        "tracking_error_max_m": float(np.max(errors)),
        "speed_error_mean_mps": float(np.mean(speed_errors)),
        "deactivations": [e.message for e in events if e.kind == "deactivation"],
        "final_mode": [int(m) for m in fleet.mode],
    }
