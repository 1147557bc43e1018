"""A run's output folder: checked before anything starts, locked for the run's lifetime.

Two runs writing one folder would interleave their rows and leave one run's
summary next to the other's CSVs, so a run takes an exclusive ``fcntl.flock``
on ``OUT/.lock`` and holds it until it has written its summary; a second run
on the same folder is refused with one line. The folder must be writable,
must not sit below a file, must be empty or a previous run's (a folder of
someone else's files is never written into), and
its file system must have room for the run's estimated size. A previous
run's summary and plots are removed at the start, so a run that is stopped
before its end never leaves them next to its own CSVs.
"""

from __future__ import annotations

import errno
import fcntl
import json
import os
import shutil
from pathlib import Path

LOCK_NAME = ".lock"
#: files only a run of this tool leaves: a folder holding one of them is a previous run's (a sweep
#: writes a run's scenario.toml, and failed.json for a run that failed, into the run's folder)
OWNER_FILES = frozenset({"run.json", "commands.csv", "states.csv", LOCK_NAME, "scenario.toml", "failed.json"})
#: outputs made from the CSVs at the end: stale once a new run starts writing
DERIVED_FILES = ("summary.json", "paths.png", "tracking_error.png", "speed.png", "replay.html", "error.log")
STATE_ROW_BYTES = 60  #: a states.csv row (t_ns, id, x, y, yaw, speed, mode)
COMMAND_ROW_BYTES = 70  #: a commands.csv row; about 8 points per car per trajectory period
SPACE_MARGIN_BYTES = 50_000_000


class OutputError(ValueError):
    """An output folder a run cannot use; the message names the folder and the reason."""


def estimated_bytes(vehicles: int, duration_s: float, period_s: float, record_states: bool) -> int:
    """Rough size of a run's CSVs: states every 20 ms, about 8 command rows per car and period."""
    states = vehicles * duration_s / 0.02 * STATE_ROW_BYTES if record_states else 0
    commands = vehicles * duration_s / period_s * 8 * COMMAND_ROW_BYTES
    return int(states + commands)


class OutputFolder:
    """An output folder checked and locked for one run (:meth:`open`); :meth:`release` unlocks it."""

    def __init__(self, path: Path, fd: int):
        self.path = path
        self._fd = fd

    @classmethod
    def open(cls, path, needed_bytes: int = 0) -> "OutputFolder":
        """Check ``path`` (OutputError, one line, if it cannot be used), lock it, clear its stale outputs."""
        path = Path(path)
        for parent in (path, *path.parents):
            if parent.exists() and not parent.is_dir():
                what = "is a file" if parent == path else f"is below {parent}, which is a file"
                raise OutputError(f"output folder {path} {what}")
            if parent.exists():
                break
        try:
            path.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise OutputError(f"output folder {path} cannot be made: {exc.strerror}") from None
        probe = path / ".write-test"
        try:  # (os.access says yes to root on a read-only file system)
            probe.write_bytes(b"")
            probe.unlink()
        except OSError as exc:
            raise OutputError(f"output folder {path} is not writable: {exc.strerror}") from None
        names = {p.name for p in path.iterdir()}
        if names and not names & OWNER_FILES:
            shown = ", ".join(sorted(names)[:3]) + (", ..." if len(names) > 3 else "")
            raise OutputError(f"output folder {path} is not empty and no run wrote it ({shown}); "
                              "use an empty folder or one a previous run wrote")
        free = shutil.disk_usage(path).free
        if needed_bytes + SPACE_MARGIN_BYTES > free:
            raise OutputError(f"output folder {path}: {free / 1e6:.0f} MB free, the run needs about "
                              f"{(needed_bytes + SPACE_MARGIN_BYTES) / 1e6:.0f} MB")
        try:
            fd = os.open(path / LOCK_NAME, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as exc:
            raise OutputError(f"output folder {path}: cannot make its lock file: {exc.strerror}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except OSError as exc:
            os.close(fd)
            if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
                raise OutputError(f"output folder {path} is in use by another run (pid {_holder(path)}); "
                                  "give each run its own --out") from None
            raise OutputError(f"output folder {path} cannot be locked: {exc.strerror}") from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        folder = cls(path, fd)
        try:
            for name in DERIVED_FILES:
                (path / name).unlink(missing_ok=True)
        except OSError as exc:
            folder.release()
            raise OutputError(f"output folder {path}: cannot remove the previous run's {name}: {exc.strerror}") from None
        return folder

    def release(self) -> None:
        """Unlock the folder (closing the lock file releases the flock); safe to call twice."""
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1


def check_not_in_use(path) -> None:
    """OutputError if a run holds the folder's lock now (its CSVs are still being written)."""
    lock = Path(path) / LOCK_NAME
    if not lock.is_file():
        return
    try:
        fd = os.open(lock, os.O_RDONLY)
    except OSError:
        return
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except OSError as exc:
        if exc.errno in (errno.EWOULDBLOCK, errno.EACCES):
            raise OutputError(f"{path} is being written by a running run (pid {_holder(Path(path))}); "
                              "report it when the run has ended") from None
    finally:
        os.close(fd)


def _holder(path: Path) -> str:
    try:
        return (path / LOCK_NAME).read_text().strip() or "unknown"
    except OSError:
        return "unknown"


def write_json_atomically(path, data: dict) -> None:
    """``path`` as sorted, indented JSON, via a temporary file and a rename: never half a file."""
    path = Path(path)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2, sort_keys=True) + "\n")
    os.replace(tmp, path)
