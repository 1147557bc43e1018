"""A synthetic run at display rate: ``cars`` cars circling, for the viewer's size and load tests
(a real 1000-car, 10-minute run takes hours on the test machine; the page only sees frames)."""

from __future__ import annotations

import numpy as np

from cpm_traffic.view.frames import Frames


def circling_frames(cars: int = 1000, minutes: float = 10.0, fps: float = 10.0, msg_every_s: float = 3.0,
                    points: int = 7, seed: int = 0) -> Frames:
    rng = np.random.default_rng(seed)
    t = np.arange(0.0, minutes * 60.0, 1.0 / fps)
    side = int(np.ceil(np.sqrt(cars)))
    cx = (np.arange(cars) % side) * 1.2 + 0.6
    cy = (np.arange(cars) // side) * 1.2 + 0.6
    r, w = 0.45, 0.5 / 0.45  # 0.5 m/s on a 0.45 m circle
    phase = rng.uniform(0, 2 * np.pi, cars)
    ang = phase[None, :] + w * t[:, None]
    x, y = cx + r * np.cos(ang), cy + r * np.sin(ang)
    yaw = ang + np.pi / 2
    speed = np.full_like(x, 0.5)
    error = np.abs(rng.normal(0, 0.004, x.shape))
    mode = np.full(x.shape, 4, np.int8)
    msg_t = np.repeat(np.arange(0.0, t[-1], msg_every_s), cars)
    msg_car = np.tile(np.arange(cars), msg_t.size // cars)
    pt_t = (msg_t[:, None] + 0.2 * np.arange(points)[None, :]).ravel()
    car_of_pt = np.repeat(msg_car, points)
    a = phase[car_of_pt] + w * pt_t
    pv = np.column_stack([cx[car_of_pt] + r * np.cos(a), cy[car_of_pt] + r * np.sin(a),
                          -0.5 * np.sin(a), 0.5 * np.cos(a)])
    lanes = [{"id": f"ring{k}", "w": 0.15, "shape": np.column_stack(
        [cx[k] + r * np.cos(np.linspace(0, 2 * np.pi, 24)), cy[k] + r * np.sin(np.linspace(0, 2 * np.pi, 24))]).round(4).tolist()}
             for k in range(cars)]
    events = [{"t": float(t[k]), "car": int(k % cars), "vehicle_id": int(k % cars), "kind": "deactivation",
               "value": None, "detail": "synthetic"} for k in range(0, t.size, t.size // 20)]
    return Frames(0, t, np.arange(cars), x, y, yaw, speed, error, mode,
                  msg_t=msg_t, msg_car=msg_car, msg_start=np.arange(0, pt_t.size + 1, points),
                  pt_t=pt_t, pt_pv=pv, events=events,
                  layout={"lanes": lanes, "junctions": [], "traffic_lights": []},
                  title=f"synthetic: {cars} cars, {minutes:g} min")
