"""One run of a sweep in its own folder: executing it, telling a finished one, recording a failure.

A run folder ``<out>/<sweep>/<key>/`` holds an ordinary run's outputs plus
``scenario.toml`` (the run's whole scenario, so ``cpm-traffic run`` repeats it)
and, for a run that raised or timed out, ``failed.json`` with the error. A run
is finished when its ``summary.json`` and ``run.json`` parse, the run was not
interrupted and it simulated every tick of its duration: only then is it skipped
on a rerun, so a run cut short by a kill or Ctrl-C is run again from the start.
"""

from __future__ import annotations

import json
import shutil
import signal
import time
import traceback
from pathlib import Path

from cpm_traffic.sim.scenario import KEYS, Scenario

TICK_S = 0.02  #: the cars' tick: a run of duration D simulates round(D / TICK_S) ticks
FAILED = "failed.json"
SCENARIO = "scenario.toml"
WALL_CLOCK_FIELDS = ("wall_time_s", "real_time_factor")  #: summary figures that depend on the machine's load


class RunTimeout(Exception):
    """Raised inside a run that exceeded the sweep's per-run time limit."""


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float)):
        return repr(v)
    if isinstance(v, str):
        return json.dumps(v)  # a JSON string is a TOML basic string
    if isinstance(v, (list, tuple)):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise TypeError(f"cannot write {v!r} as TOML")


def scenario_toml(sc: Scenario) -> str:
    """The scenario as a TOML file, paths absolute so it runs from any folder."""
    lines = []
    for k in KEYS:
        v = getattr(sc, k)
        if v is None:
            continue
        if k == "network":
            v = sc.network_path
            if v != "cpm_lab" and not v.startswith("grid:"):
                v = str(Path(v).resolve())
        lines.append(f"{k} = {_toml_value(v)}")
    return "\n".join(lines) + "\n"


def reproduce_command(folder: Path, sc: Scenario) -> str:
    """The command that repeats a run by itself."""
    return f"cpm-traffic run {folder / SCENARIO} --seed {sc.seed} --out {folder.parent / ('repeat_' + folder.name)}"


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def finished(folder: Path, sc: Scenario) -> bool:
    """Whether the folder holds the complete outputs of this run (see the module docstring)."""
    summary = _read_json(folder / "summary.json")
    meta = _read_json(folder / "run.json")
    if not isinstance(summary, dict) or not isinstance(meta, dict):
        return False
    return (meta.get("interrupted") is False and "live" in meta
            and summary.get("ticks") == int(round(sc.duration / TICK_S)))


def failure(folder: Path) -> str | None:
    """The recorded error of a failed run, or None."""
    rec = _read_json(folder / FAILED)
    return rec.get("error") if isinstance(rec, dict) else None


def record_failure(folder: Path, error: str) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    (folder / FAILED).write_text(json.dumps({"error": error}, indent=2) + "\n")


def _on_alarm(signum, frame):
    raise RunTimeout("timed out")


def execute(sc: Scenario, folder: Path, timeout: float | None = None) -> dict:
    """Run one scenario into ``folder`` (emptied first); never raises for the run's own errors.

    Returns ``{"ok": bool, "error": str | None, "wall_s": float}``. A time limit is kept
    with SIGALRM where this is the main thread (a run stuck in Python code, e.g. an agent
    that sleeps, raises :class:`RunTimeout`); the executors also kill a run that does not
    come back shortly after its limit, for one stuck inside SUMO.
    """
    from cpm_traffic.sim.runner import run

    folder = Path(folder)
    if folder.exists():
        shutil.rmtree(folder)
    folder.mkdir(parents=True)
    (folder / SCENARIO).write_text(scenario_toml(sc))
    t0 = time.perf_counter()
    alarm = timeout is not None and _main_thread()
    if alarm:
        previous = signal.signal(signal.SIGALRM, _on_alarm)
        signal.setitimer(signal.ITIMER_REAL, timeout)
    error = None
    try:
        run(sc, folder, progress=False)
    except RunTimeout:
        error = f"timed out after {timeout:g} s"
    except BaseException as exc:  # noqa: BLE001 - a run's failure is data for the table
        if isinstance(exc, KeyboardInterrupt):
            raise
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        error = f"{type(exc).__name__}: {exc}{where}"
    finally:
        if alarm:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, previous)
    if error is None and not finished(folder, sc):
        error = "the run stopped before its duration"
    if error is not None:
        _close_sumo()
        record_failure(folder, error)
    return {"ok": error is None, "error": error, "wall_s": time.perf_counter() - t0}


def _close_sumo() -> None:
    """A run that raised may leave the process's one libsumo simulation open."""
    from cpm_traffic.traffic.world import SumoWorld

    SumoWorld.close_any()


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()
