"""One frame of a run drawn with matplotlib: onto an Axes, or as an RGB array.

The video export draws with it, and so can anything else that wants the
replay's picture (the PettingZoo env's render modes): :class:`FramePainter`
builds the static network once and moves the cars' artists per frame.
"""

from __future__ import annotations

import numpy as np

from cpm_traffic.view.frames import CAR_LENGTH, CAR_WIDTH

__all__ = ["car_boxes", "hermite_curve", "FramePainter", "render_rgb", "MODE_COLORS"]

MODE_COLORS = {"stop": "#d62728", "direct": "#9467bd", "speed_curvature": "#ff7f0e",
               "path_tracking": "#8c564b", "trajectory": "#1f77b4"}
SIGNAL_COLORS = {"r": "#e00000", "R": "#e00000", "y": "#eebb00", "Y": "#eebb00", "g": "#00aa00", "G": "#00cc00",
                 "u": "#ee8800", "o": "#888888", "O": "#888888", "s": "#aa00aa"}


def car_boxes(x, y, yaw, length: float = CAR_LENGTH, width: float = CAR_WIDTH) -> np.ndarray:
    """(n, 4, 2) corners of boxes centred at (x, y) heading ``yaw``."""
    x, y, yaw = (np.atleast_1d(np.asarray(a, float)) for a in (x, y, yaw))
    local = np.array([[length / 2, width / 2], [-length / 2, width / 2], [-length / 2, -width / 2],
                      [length / 2, -width / 2]])
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    return np.stack([x[:, None] + c * local[:, 0] - s * local[:, 1],
                     y[:, None] + s * local[:, 0] + c * local[:, 1]], axis=-1)


def hermite_curve(t, pv, t_from: float, samples: int = 8) -> np.ndarray:
    """(k, 2) points along the cubic Hermite curve through points (t, px, py, vx, vy), from ``t_from`` on."""
    t, pv = np.asarray(t, float), np.asarray(pv, float)
    out = []
    for k in range(t.size - 1):
        t0, t1 = t[k], t[k + 1]
        if t1 <= t_from or t1 <= t0:
            continue
        dt = t1 - t0
        u = np.linspace(max(0.0, (t_from - t0) / dt), 1.0, samples + 1)[:, None]
        u2, u3 = u * u, u * u * u
        p = ((2 * u3 - 3 * u2 + 1) * pv[k, :2] + (u3 - 2 * u2 + u) * dt * pv[k, 2:]
             + (3 * u2 - 2 * u3) * pv[k + 1, :2] + (u3 - u2) * dt * pv[k + 1, 2:])
        out.append(p)
    return np.concatenate(out) if out else np.empty((0, 2))


class FramePainter:
    """Draws frames of a :class:`~cpm_traffic.view.frames.Frames` onto ``ax``: the network once,
    then :meth:`draw` per frame (cars, ids, trajectories, background vehicles, signals)."""

    def __init__(self, ax, frames, *, labels: bool | None = None):
        from matplotlib.collections import LineCollection, PolyCollection

        self.ax, self.fr = ax, frames
        layout = frames.layout
        self.labels = frames.cars <= 60 if labels is None else labels
        junctions = [np.asarray(j) for j in layout.get("junctions", [])]
        if junctions:
            ax.add_collection(PolyCollection(junctions, facecolors="#eceff3", edgecolors="none", zorder=0))
        lanes = [np.asarray(l["shape"]) for l in layout.get("lanes", []) if len(l.get("shape", ())) >= 2]
        if lanes:
            ax.add_collection(LineCollection(lanes, colors="#cfd5dc", linewidths=3, capstyle="round", zorder=1))
        self.lights = [(tl["id"], np.asarray(tl["links"], float)) for tl in layout.get("traffic_lights", [])
                       if tl.get("links")]
        pts = np.concatenate([*lanes, np.column_stack([frames.x[np.isfinite(frames.x)], frames.y[np.isfinite(frames.y)]])]) \
            if lanes else np.column_stack([frames.x[np.isfinite(frames.x)], frames.y[np.isfinite(frames.y)]])
        if pts.size:
            lo, hi = pts.min(axis=0) - 0.2, pts.max(axis=0) + 0.2
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
        self.extent = ax.get_xlim(), ax.get_ylim()
        ax.set_aspect("equal")
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        self.signals = ax.scatter([], [], s=18, zorder=2)
        self.bg = PolyCollection([], facecolors="#9aa3ad", edgecolors="none", zorder=3)
        ax.add_collection(self.bg)
        self.paths = LineCollection([], colors="#1f77b4", alpha=0.5, linewidths=1.2, zorder=4)
        ax.add_collection(self.paths)
        self.cars = PolyCollection([], edgecolors="none", zorder=5)
        ax.add_collection(self.cars)
        self.texts = [ax.text(0, 0, str(v), fontsize=7, ha="center", va="bottom", zorder=6, visible=False)
                      for v in (frames.car_ids if self.labels else [])]
        self.title = ax.set_title("")

    @property
    def moving(self) -> list:
        """The artists :meth:`draw` changes (a fixed view can blit them over the saved network)."""
        return [self.signals, self.bg, self.paths, self.cars, *self.texts, self.title]

    def draw(self, f: int, follow: int | None = None, half_width: float = 1.0) -> None:
        """Frame ``f``; with ``follow`` (a car index) the view is centred on that car."""
        fr = self.fr
        t = float(fr.t[f])
        on = np.flatnonzero(fr.mode[f] >= 0)
        x, y, yaw = fr.x[f, on], fr.y[f, on], fr.yaw[f, on]
        self.cars.set_verts(list(car_boxes(x, y, yaw, fr.car_length, fr.car_width)))
        self.cars.set_facecolors([MODE_COLORS.get(fr.mode_names[m], "#555555") for m in fr.mode[f, on]])
        paths = []
        for c in on:
            tt, pv = fr.trajectory_at(int(c), t)
            if tt.size >= 2:
                curve = hermite_curve(tt, pv, t)
                if curve.shape[0] >= 2:
                    paths.append(curve)
        self.paths.set_segments(paths)
        if fr.bg_x is not None:
            b = np.flatnonzero(np.isfinite(fr.bg_x[f]))
            self.bg.set_verts(list(car_boxes(fr.bg_x[f, b], fr.bg_y[f, b], fr.bg_yaw[f, b],
                                             fr.car_length, fr.car_width)))
        if self.lights:
            states = {}
            for ts, tls, state in fr.signals:
                if ts <= t + 1e-9:
                    states[tls] = state
            xy, colors = [], []
            for tls, links in self.lights:
                st = states.get(tls, "")
                for k, p in enumerate(links):
                    xy.append(p)
                    colors.append(SIGNAL_COLORS.get(st[k] if k < len(st) else "o", "#888888"))
            self.signals.set_offsets(np.asarray(xy))
            self.signals.set_facecolors(colors)
        if self.texts:
            shown = set(on.tolist())
            for c, txt in enumerate(self.texts):
                txt.set_visible(c in shown)
                if c in shown:
                    txt.set_position((fr.x[f, c], fr.y[f, c] + 0.07))
        if follow is not None and np.isfinite(fr.x[f, follow]):
            cx, cy = fr.x[f, follow], fr.y[f, follow]
            self.ax.set_xlim(cx - half_width, cx + half_width)
            self.ax.set_ylim(cy - half_width, cy + half_width)
        self.title.set_text(f"{fr.title}   t = {t:6.2f} s")


def render_rgb(frames, f: int, *, size=(800, 800), dpi: int = 100, follow: int | None = None) -> np.ndarray:
    """Frame ``f`` as an (h, w, 3) uint8 array."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.figure import Figure
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.06, 0.9, 0.88))
    FramePainter(ax, frames).draw(f, follow=follow)
    canvas.draw()
    return np.asarray(canvas.buffer_rgba())[..., :3].copy()
