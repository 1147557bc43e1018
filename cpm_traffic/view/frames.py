"""A run resampled to display frames: the arrays the replay page and the video draw.

States are recorded every 20 ms; a replay shows ``fps`` frames a second, each
frame the recorded poses at one recorded tick (no interpolation here, so a
frame shows exactly what states.csv holds at its time). The trajectories are
the messages as sent (each car draws the newest one sent at or before the
frame's time); background vehicles and traffic lights are taken at the newest
SUMO step at or before each frame.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from cpm_traffic.sim.recorder import DEFAULT_MODE_NAMES, read_csv

__all__ = ["Frames", "from_run", "CAR_LENGTH", "CAR_WIDTH"]

CAR_LENGTH = 0.22  #: m, the CPM Lab car's box
CAR_WIDTH = 0.108
NO_MODE = -1


@dataclass
class Frames:
    """Display frames of one run. Times in seconds from ``t0_ns``; (F, N) arrays per car, NaN
    (mode ``NO_MODE``) where a car has no state. Trajectory messages: ``msg_*`` (M,), their
    points ``pt_*`` (P,) from ``msg_start[k]`` to ``msg_start[k + 1]``."""

    t0_ns: int
    t: np.ndarray
    car_ids: np.ndarray
    x: np.ndarray
    y: np.ndarray
    yaw: np.ndarray
    speed: np.ndarray
    error: np.ndarray
    mode: np.ndarray
    mode_names: tuple = DEFAULT_MODE_NAMES
    msg_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    msg_car: np.ndarray = field(default_factory=lambda: np.empty(0, np.int64))
    msg_start: np.ndarray = field(default_factory=lambda: np.zeros(1, np.int64))
    pt_t: np.ndarray = field(default_factory=lambda: np.empty(0))
    pt_pv: np.ndarray = field(default_factory=lambda: np.empty((0, 4)))
    bg_x: np.ndarray | None = None  #: (F, B) background vehicles' centres, NaN where absent
    bg_y: np.ndarray | None = None
    bg_yaw: np.ndarray | None = None
    events: list = field(default_factory=list)  #: dicts t, car (index, -1: none), vehicle_id, kind, value, detail
    signals: list = field(default_factory=list)  #: [t, tls, state] as each light changes
    layout: dict = field(default_factory=dict)  #: network.json
    car_length: float = CAR_LENGTH
    car_width: float = CAR_WIDTH
    title: str = ""
    _by_car: list | None = field(default=None, repr=False, compare=False)

    @property
    def cars(self) -> int:
        return int(self.car_ids.size)

    def frame_at(self, t_s: float) -> int:
        """The newest frame at or before ``t_s`` (clipped to the run)."""
        return int(np.clip(np.searchsorted(self.t, t_s + 1e-9, side="right") - 1, 0, max(0, self.t.size - 1)))

    def trajectory_at(self, car: int, t_s: float):
        """Times and (px, py, vx, vy) of the newest message sent to ``car`` at or before ``t_s``."""
        if self._by_car is None:  # each car's messages in send order, built on first use
            order = np.lexsort((self.msg_t, self.msg_car))
            bounds = np.searchsorted(self.msg_car[order], np.arange(self.cars + 1))
            self._by_car = [(order[a:b], self.msg_t[order[a:b]]) for a, b in zip(bounds[:-1], bounds[1:])]
        msgs, times = self._by_car[car]
        k = int(np.searchsorted(times, t_s + 1e-9, side="right")) - 1
        if k < 0:
            return self.pt_t[:0], self.pt_pv[:0]
        m = msgs[k]
        sl = slice(self.msg_start[m], self.msg_start[m + 1])
        return self.pt_t[sl], self.pt_pv[sl]


def _grid(tick_t: np.ndarray, frame_ticks: np.ndarray, row_tick, row_col, cols: int, values):
    """(F, cols) arrays of ``values`` at the chosen ticks (NaN where a column has no row)."""
    pos = np.searchsorted(frame_ticks, row_tick)
    hit = (pos < frame_ticks.size) & (frame_ticks[np.minimum(pos, frame_ticks.size - 1)] == row_tick)
    out = []
    for v in values:
        a = np.full((frame_ticks.size, cols), np.nan)
        a[pos[hit], row_col[hit]] = v[hit]
        out.append(a)
    return out


def _latest_at(times: np.ndarray, frame_t: np.ndarray) -> np.ndarray:
    """Per frame, the index of the newest of ``times`` (sorted) at or before it (-1: none)."""
    return np.searchsorted(times, frame_t, side="right") - 1


def from_run(run_dir, fps: float = 10.0, t_from: float | None = None, t_to: float | None = None,
             max_points: int = 2_000_000) -> Frames:
    """The run in ``run_dir`` at ``fps`` frames a second, optionally only ``t_from``..``t_to``
    seconds after its start. At most ``max_points`` trajectory points are kept: beyond that only
    every k-th message of each car (the drawn trajectory is then up to k periods old)."""
    from cpm_traffic.sim.report import reference_positions

    run_dir = Path(run_dir)
    meta = json.loads((run_dir / "run.json").read_text()) if (run_dir / "run.json").is_file() else {}
    states = read_csv(run_dir / "states.csv")
    commands = read_csv(run_dir / "commands.csv") if (run_dir / "commands.csv").is_file() else None
    ticks = np.unique(states["t_ns"])
    if not ticks.size:
        raise ValueError(f"{run_dir}/states.csv holds no states")
    t0 = int(ticks[0])
    tick_s = (ticks - t0) / 1e9
    dt = float(np.median(np.diff(tick_s))) if ticks.size > 1 else 0.02
    step = max(1, int(round(1.0 / (fps * dt))))
    keep = np.arange(0, ticks.size, step)
    lo, hi = (t_from if t_from is not None else -np.inf), (t_to if t_to is not None else np.inf)
    keep = keep[(tick_s[keep] >= lo - 1e-9) & (tick_s[keep] <= hi + 1e-9)]
    if not keep.size:
        window = f"{'the start' if t_from is None else f'{t_from:g} s'} and {'the end' if t_to is None else f'{t_to:g} s'}"
        raise ValueError(f"no states between {window} (the run spans 0..{tick_s[-1]:.1f} s)")
    frame_ticks = ticks[keep]
    car_ids, col = np.unique(states["vehicle_id"], return_inverse=True)
    names, mode_code = np.unique(states["mode"], return_inverse=True)
    order = list(DEFAULT_MODE_NAMES) + [n for n in names if n not in DEFAULT_MODE_NAMES]
    mode_names = tuple(order)
    code_of = np.array([order.index(n) for n in names], np.int64)
    x, y, yaw, speed, mode = _grid(ticks, frame_ticks, states["t_ns"], col, car_ids.size,
                                   [states["x"], states["y"], states["yaw"], states["speed"],
                                    code_of[mode_code].astype(float)])
    error = np.full_like(x, np.nan)
    if commands is not None and commands["t_ns"].size:
        f, c = np.nonzero(np.isfinite(x))
        ref, ok = reference_positions(commands, car_ids[c], frame_ticks[f])
        error[f[ok], c[ok]] = np.hypot(x[f[ok], c[ok]] - ref[ok, 0], y[f[ok], c[ok]] - ref[ok, 1])
    fr = Frames(t0, (frame_ticks - t0) / 1e9, car_ids, x, y, yaw, speed, error,
                np.where(np.isnan(mode), NO_MODE, mode).astype(np.int8), mode_names,
                car_length=float(meta.get("car_length", CAR_LENGTH)), car_width=float(meta.get("car_width", CAR_WIDTH)),
                title=f"{meta.get('network_name', run_dir.name)}: {car_ids.size} cars")
    if commands is not None and commands["t_ns"].size:
        _add_trajectories(fr, commands, car_ids, t0, fr.t[-1], max_points)
    _add_background(fr, run_dir, t0)
    _add_events(fr, run_dir, car_ids, t0)
    if (run_dir / "traffic_lights.csv").is_file():
        tl = read_csv(run_dir / "traffic_lights.csv")
        fr.signals = [[round((int(t) - t0) / 1e9, 3), str(s), str(v)] for t, s, v in zip(tl["t_ns"], tl["tls"], tl["state"])]
    if (run_dir / "network.json").is_file():
        fr.layout = json.loads((run_dir / "network.json").read_text())
    elif meta.get("network_file") and Path(meta["network_file"]).is_file():
        from cpm_traffic.sim.report import lanes_from_net

        fr.layout = {"lanes": [{"id": str(k), "w": 0.15, "shape": l[:, :2].round(4).tolist()}
                               for k, l in enumerate(lanes_from_net(meta["network_file"]))],
                     "junctions": [], "traffic_lights": []}
    return fr


def _add_trajectories(fr: Frames, c: dict, car_ids, t0: int, t_end: float, max_points: int) -> None:
    send = (c["send_time_ns"] - t0) / 1e9
    col = np.searchsorted(car_ids, c["vehicle_id"])
    known = (col < car_ids.size) & (car_ids[np.minimum(col, car_ids.size - 1)] == c["vehicle_id"])
    rows = np.flatnonzero(known & (send >= fr.t[0] - 2.0) & (send <= t_end + 1e-9))
    # one message = the rows of one (send time, car), in file order
    key_change = np.r_[True, (np.diff(c["send_time_ns"][rows]) != 0) | (np.diff(col[rows]) != 0)]
    starts = np.flatnonzero(key_change)
    if rows.size > max_points and starts.size:
        every = int(np.ceil(rows.size / max_points))
        msg_car = col[rows[starts]]
        # the k-th message of each car, counted per car
        order = np.argsort(msg_car, kind="stable")
        rank = np.empty_like(order)
        first = np.searchsorted(msg_car[order], msg_car[order])
        rank[order] = np.arange(order.size) - first
        chosen = np.flatnonzero(rank % every == 0)
        bounds = np.r_[starts, rows.size]
        take = np.concatenate([np.arange(bounds[k], bounds[k + 1]) for k in chosen]) if chosen.size else np.empty(0, int)
        rows = rows[take]
        key_change = np.r_[True, (np.diff(c["send_time_ns"][rows]) != 0) | (np.diff(col[rows]) != 0)]
        starts = np.flatnonzero(key_change)
    fr.msg_t = send[rows[starts]]
    fr.msg_car = col[rows[starts]]
    fr.msg_start = np.r_[starts, rows.size].astype(np.int64)
    fr.pt_t = (c["t_ns"][rows] - t0) / 1e9
    fr.pt_pv = np.column_stack([c[k][rows] for k in ("px", "py", "vx", "vy")])


def _add_background(fr: Frames, run_dir: Path, t0: int) -> None:
    path = run_dir / "background.csv"
    if not path.is_file():
        return
    b = read_csv(path)
    if not b["t_ns"].size:
        return
    steps = np.unique(b["t_ns"])
    at = _latest_at((steps - t0) / 1e9, fr.t)
    chosen = steps[np.clip(at, 0, None)]
    n = int(b["vehicle_id"].max()) + 1
    uniq, inv = np.unique(chosen, return_inverse=True)
    gx, gy, gyaw = _grid(steps, uniq, b["t_ns"], b["vehicle_id"], n, [b["x"], b["y"], b["yaw"]])
    gx[at < 0] = np.nan
    fr.bg_x, fr.bg_y, fr.bg_yaw = gx[inv], gy[inv], gyaw[inv]
    fr.bg_x[at < 0] = np.nan


def _add_events(fr: Frames, run_dir: Path, car_ids, t0: int) -> None:
    path = run_dir / "events.csv"
    if not path.is_file():
        return
    e = read_csv(path)
    col = {int(v): k for k, v in enumerate(car_ids)}
    fr.events = [{"t": round((int(t) - t0) / 1e9, 3), "car": col.get(int(v), -1), "vehicle_id": int(v), "kind": str(k),
                  "value": None if not np.isfinite(val) else round(float(val), 4), "detail": str(d)}
                 for t, v, k, val, d in zip(e["t_ns"], e["vehicle_id"], e["kind"], e["value"], e["detail"])]
