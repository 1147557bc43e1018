"""Seeing a run: its tables as DataFrames, a self-contained HTML replay, headless video.

One module per concept: :mod:`.tables` (``load_run``, Parquet), :mod:`.frames`
(the run resampled to display frames), :mod:`.draw` (one frame on a
matplotlib Axes or as an RGB array), :mod:`.html` (the replay page),
:mod:`.video` (mp4/gif).
"""

from cpm_traffic.view.tables import Run, load_run

__all__ = ["Run", "load_run"]
