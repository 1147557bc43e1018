"""User code named in a scenario as ``module:Class`` (agents, trackers): found and imported here.

The module is looked for on ``sys.path``, then in ``search`` (the scenario file's folder and its
parent) and the working directory; those folders are on ``sys.path`` only while it is imported.
The caller checks what it got before calling it (a scenario must not be able to run ``os:abort``).
"""

from __future__ import annotations

import importlib
import sys
from pathlib import Path


def import_object(spec: str, search: tuple[Path, ...] = ()):
    """The attribute ``Class`` of module ``module`` for ``spec`` = ``"module:Class"``.

    Raises what importing raises (ImportError, AttributeError, or the module's own exception).
    """
    module, _, name = spec.partition(":")
    extra = [str(p) for p in (*search, Path.cwd()) if str(p) not in sys.path]
    sys.path[len(sys.path):] = extra
    try:
        return getattr(importlib.import_module(module), name)
    finally:
        for p in extra:
            sys.path.remove(p)
