"""cpm_traffic: a fleet of CPM Lab 1:18 model cars driving in SUMO traffic.

Data flow, one module per stage:
network -> routing -> planner (route to Hermite trajectory) -> messages ->
command_stack -> controllers -> dynamics (simulated) or dds (real cars).
"""

import os as _os
import sys as _sys

import _signal  # the interpreter's own signal module, loaded before any script: nothing to import first

__version__ = "0.1.0"


def _interrupted_while_importing(signum, frame):  # noqa: ARG001 - a signal handler's signature
    """Ctrl-C while the ``cpm-traffic`` command's modules load: one line and 130, as later (nothing
    is open yet). The command installs it before its first import (here, for the ``cpm-traffic``
    script; cli.py's first lines, for ``python -m cpm_traffic.cli``), and main() its own after."""
    try:  # (also installed again once main() returns: what the command printed is not lost)
        _sys.stdout.flush()
    except Exception:  # noqa: BLE001 - a flush interrupted mid-write, a closed pipe: nothing more to save
        pass
    _os.write(2, b"cpm-traffic: interrupted (SIGINT)\n")
    _os._exit(130)


if _os.path.basename(_sys.argv[0] if _sys.argv else "") == "cpm-traffic":  # the command, not a library import
    _signal.signal(_signal.SIGINT, _interrupted_while_importing)


def __getattr__(name):
    """``cpm_traffic.sweep(...)`` and ``cpm_traffic.load_run(...)``: imported on first use (pandas
    and the sweep and viewer machinery are not needed to run one scenario)."""
    if name == "sweep":
        import importlib

        return importlib.import_module("cpm_traffic.sweep")
    if name == "load_run":
        from cpm_traffic.view.tables import load_run

        return load_run
    raise AttributeError(f"module 'cpm_traffic' has no attribute {name!r}")
