"""Run a module or script in a fresh Python where some top-level packages do not import.

The prelude puts a finder first on ``sys.meta_path`` that raises ``ModuleNotFoundError`` for
the blocked packages, as on a machine where an extra is not installed, then runs the target
as ``__main__``: a module name (``cpm_traffic.cli``) or a path ending in ``.py``.
"""

from __future__ import annotations

import subprocess
import sys

PRELUDE = r"""
import runpy, sys
BLOCKED = set(sys.argv[1].split(","))

class _Blocked:
    def find_spec(self, name, path=None, target=None):
        if name.partition(".")[0] in BLOCKED:
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
        return None

sys.meta_path.insert(0, _Blocked())
target = sys.argv[2]
sys.argv = [target, *sys.argv[3:]]
if target.endswith(".py"):
    runpy.run_path(target, run_name="__main__")
else:
    runpy.run_module(target, run_name="__main__", alter_sys=True)
"""


def argv(blocked: tuple[str, ...], target: str, *args: str) -> list[str]:
    """The command line running ``target args`` with ``blocked`` packages missing."""
    return [sys.executable, "-c", PRELUDE, ",".join(blocked), target, *args]


def run(blocked: tuple[str, ...], target: str, *args: str, timeout: float = 300, **kw) -> subprocess.CompletedProcess:
    return subprocess.run(argv(blocked, target, *args), capture_output=True, text=True, timeout=timeout, **kw)
