"""Frames of the env (``render_mode="rgb_array"``): lanes drawn once, cars per frame (matplotlib Agg, no pyplot)."""

from __future__ import annotations

import numpy as np


class Renderer:
    """Lanes once, cars per frame (matplotlib Agg, no pyplot)."""

    def __init__(self, shapes: dict, size_px=(640, 640)):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.collections import LineCollection, PolyCollection
        from matplotlib.figure import Figure

        self.fig = Figure(figsize=(size_px[0] / 100, size_px[1] / 100), dpi=100)
        self.canvas = FigureCanvasAgg(self.fig)
        ax = self.ax = self.fig.add_axes([0, 0, 1, 1])
        lines = [s for k, s in shapes.items() if len(s) >= 2]
        ax.add_collection(LineCollection(lines, colors="0.75", linewidths=1.0))
        allpts = np.concatenate(lines) if lines else np.zeros((1, 2))
        lo, hi = allpts.min(0) - 0.2, allpts.max(0) + 0.2
        ax.set_xlim(lo[0], hi[0])
        ax.set_ylim(lo[1], hi[1])
        ax.set_aspect("equal")
        ax.axis("off")
        self.cars = PolyCollection([], facecolors="tab:blue", edgecolors="k", linewidths=0.5)
        self.bg = PolyCollection([], facecolors="0.4", edgecolors="k", linewidths=0.5)
        ax.add_collection(self.cars)
        ax.add_collection(self.bg)

    def frame(self, car_xyyaw, alive, bg_xyyaw) -> np.ndarray:
        from cpm_traffic.sim.collisions import box_corners

        def polys(x, y, yaw):
            ok = np.isfinite(x)
            return np.asarray(box_corners(x[ok], y[ok], yaw[ok])).reshape(-1, 4, 2) if ok.any() else []

        self.cars.set_verts(polys(*car_xyyaw))
        self.cars.set_facecolors(np.where(alive[:, None], [[0.12, 0.47, 0.71, 1.0]], [[0.84, 0.15, 0.16, 1.0]]))
        self.bg.set_verts(polys(*bg_xyyaw))
        self.canvas.draw()
        return np.asarray(self.canvas.buffer_rgba())[..., :3].copy()
