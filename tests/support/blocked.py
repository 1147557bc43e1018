"""Run a command in fresh Python processes where some top-level packages do not import.

As on a machine where an extra is not installed: a ``sitecustomize`` module, put first on
``PYTHONPATH``, inserts a finder at the head of ``sys.meta_path`` that raises
``ModuleNotFoundError`` for the packages named in ``CPM_TEST_BLOCKED``. Being on
``PYTHONPATH``, it applies to every Python process the command starts too (the env's worker,
spawned DDS cars). The repository root is on ``PYTHONPATH`` after it, so scripts such as
``agents/train_rllib.py`` import this checkout's package.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]

SITECUSTOMIZE = r'''
import os, sys

_BLOCKED = set(filter(None, os.environ.get("CPM_TEST_BLOCKED", "").split(",")))


class _Blocked:
    """Finds the blocked packages first and refuses them, as if they were not installed."""

    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in _BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None


sys.meta_path.insert(0, _Blocked())
'''


def environment(tmp_path: Path, blocked: tuple[str, ...]) -> dict[str, str]:
    """``os.environ`` for a command that must not import ``blocked`` (nothing blocked if empty)."""
    site = tmp_path / "blocked_site"
    site.mkdir(exist_ok=True)
    (site / "sitecustomize.py").write_text(SITECUSTOMIZE)
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, (str(site), str(ROOT), env.get("PYTHONPATH"))))
    env["CPM_TEST_BLOCKED"] = ",".join(blocked)
    return env


def run(tmp_path: Path, blocked: tuple[str, ...], *args: str, timeout: float = 300,
        **kw) -> subprocess.CompletedProcess:
    """``python ARGS`` (a ``-m module`` or a script and its options) with ``blocked`` missing."""
    return subprocess.run([sys.executable, *args], capture_output=True, text=True, timeout=timeout, cwd=kw.pop("cwd", ROOT),
                          env=environment(tmp_path, blocked), **kw)
