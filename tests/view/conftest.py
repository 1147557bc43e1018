"""One real run of the default scenario (its first minute) shared by the viewer tests."""

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def cli(*args, check=True, timeout=600):
    """``python -m cpm_traffic.cli ARGS`` of this checkout; the CompletedProcess."""
    proc = subprocess.run([sys.executable, "-m", "cpm_traffic.cli", *map(str, args)], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)
    if check:
        assert proc.returncode == 0, proc.stderr
    return proc


@pytest.fixture(scope="session")
def default_run(tmp_path_factory) -> Path:
    """The default scenario's first 60 s (CPM Lab map, 20 cars)."""
    out = tmp_path_factory.mktemp("view") / "default"
    cli("run", "--duration", 60, "--out", out, "-q")
    return out


@pytest.fixture
def run_copy(default_run, tmp_path) -> Path:
    """A copy of the default run the test may change."""
    dst = tmp_path / "run"
    shutil.copytree(default_run, dst)
    return dst
