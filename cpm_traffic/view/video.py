"""A run as an mp4 or gif, rendered headless with matplotlib (Agg) and imageio.

mp4 goes through the ffmpeg binary that the imageio-ffmpeg wheel ships; gif
through Pillow. One frame per display frame of :func:`~cpm_traffic.view.frames.from_run`,
played at that rate, so the video lasts as long as the run's window.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from cpm_traffic.view.draw import FramePainter

__all__ = ["write_video", "VIDEO_SUFFIXES"]

VIDEO_SUFFIXES = (".mp4", ".gif")


def _imageio():
    try:
        import imageio.v2 as imageio
        import imageio_ffmpeg  # noqa: F401
    except ImportError:
        raise RuntimeError("video export needs imageio and imageio-ffmpeg: pip install 'cpm_traffic[view]'") from None
    return imageio


def write_video(frames, path, *, fps: float, follow: int | None = None, size=(960, 960), dpi: int = 120,
                progress: bool = True) -> Path:
    """Render every frame of ``frames`` into ``path`` (.mp4 or .gif) at ``fps``; ``follow`` is a
    car index to keep centred. Returns the path."""
    import matplotlib

    matplotlib.use("Agg")
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    path = Path(path)
    if path.suffix.lower() not in VIDEO_SUFFIXES:
        raise ValueError(f"{path}: a video must end in .mp4 or .gif")
    imageio = _imageio()
    fig = Figure(figsize=(size[0] / dpi, size[1] / dpi), dpi=dpi)
    canvas = FigureCanvasAgg(fig)
    ax = fig.add_axes((0.08, 0.06, 0.9, 0.88))
    painter = FramePainter(ax, frames)
    if path.suffix.lower() == ".mp4":
        writer = imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=16,
                                    ffmpeg_log_level="error")
    else:
        writer = imageio.get_writer(path, mode="I", duration=1000.0 / fps, loop=0)
    n = frames.t.size
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=n, unit="frame", desc=f"rendering {path.name}")
    background = None
    if follow is None:  # a fixed view: the network is drawn once, the moving artists blitted over it
        for a in painter.moving:
            a.set_animated(True)
        canvas.draw()
        background = canvas.copy_from_bbox(fig.bbox)
    try:
        for f in range(n):
            painter.draw(f, follow=follow)
            if background is None:
                canvas.draw()
            else:
                canvas.restore_region(background)
                for a in painter.moving:
                    fig.draw_artist(a)
            writer.append_data(np.asarray(canvas.buffer_rgba())[..., :3])
            if bar is not None:
                bar.update(1)
    finally:
        writer.close()
        if bar is not None:
            bar.close()
    return path
