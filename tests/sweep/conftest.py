"""Shared sweeps for the sweep tests: one small sweep run once with --jobs 2, the reference the
Ray and resume tests compare with."""

import json
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
WALL_CLOCK = ("wall_time_s", "real_time_factor", "live.real_time_factor")

SMALL = """\
name = "small"
[scenario]
duration = 30.0
vehicles = 5
[axes]
seed = {range = [0, 4]}
"""


def cli(*args, check_rc=None, **kw):
    """``python -m cpm_traffic.cli`` from the worktree root (this checkout's code)."""
    p = subprocess.run([sys.executable, "-m", "cpm_traffic.cli", *map(str, args)], cwd=ROOT,
                       capture_output=True, text=True, **kw)
    if check_rc is not None:
        assert p.returncode == check_rc, (p.returncode, p.stdout, p.stderr)
    return p


def summary_without_wall_clock(folder: Path) -> dict:
    d = json.loads((folder / "summary.json").read_text())
    return {k: v for k, v in d.items() if k not in WALL_CLOCK}


def comparable(df):
    """A sweep table without what depends on the machine's load or the output folder."""
    return df.drop(columns=[c for c in df.columns if c in WALL_CLOCK or c == "reproduce"])


@pytest.fixture(scope="session")
def small_file(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("sweepfile") / "small.toml"
    path.write_text(SMALL)
    return path


@pytest.fixture(scope="session")
def small_local(small_file, tmp_path_factory):
    """The small sweep on 2 local workers: (completed process, sweep directory)."""
    out = tmp_path_factory.mktemp("local")
    p = cli("sweep", small_file, "--jobs", 2, "--out", out, "-q")
    return p, out / "small"
