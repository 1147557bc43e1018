"""Start and stop DDS simulated cars (``cpm-traffic vehicle``), one process each, for a DDS fleet run.

Used by :func:`cpm_traffic.dds.link.make_fleet_link` when a scenario says
``transport = "dds"`` and ``dds_spawn = true``; never against real cars.
Each car gets its start pose (``repr`` of the floats, so it stands exactly
where the in-process fleet would place it), the DDS configuration the link
uses, and writes its log to a file (a pipe nobody drains would block it).

Stopping: the link sends the stop trigger (uint64 max) and the cars leave on
their own (in real time after braking to a stop, at most 2 s);
:meth:`VehicleProcesses.stop` waits for that, then sends SIGINT (a clean
exit too, for a car the trigger did not reach), then terminates, then kills.
Children still running when this process exits are killed (``atexit``); on
their own, cars in simulated time give up 30 s after the last trigger, cars
in real time wait for their start trigger for ever (as the lab's do).
"""

from __future__ import annotations

import atexit
import logging
import os
import signal
import subprocess
import sys
import tempfile
from pathlib import Path
from typing import Sequence

log = logging.getLogger(__name__)
_ROOT = Path(__file__).resolve().parents[2]  # the directory holding the cpm_traffic package


class VehicleProcesses:
    """N ``cpm-traffic vehicle`` processes: ``start()``, ``stop()``, ``logs()``; also a context manager."""

    def __init__(
        self,
        vehicle_ids: Sequence[int],
        poses: Sequence[tuple[float, float, float]],
        *,
        domain: int,
        config: str,
        simulated_time: bool = True,
        positioning_noise: bool = True,
        seed: int = 0,
        log_dir: str | Path | None = None,
        extra_args: Sequence[str] = (),
    ):
        if len(vehicle_ids) != len(poses):
            raise ValueError(f"{len(vehicle_ids)} vehicle ids but {len(poses)} poses")
        self.vehicle_ids = [int(v) for v in vehicle_ids]
        self.poses = [tuple(float(c) for c in p) for p in poses]
        self.domain, self.config = int(domain), config
        self.simulated_time, self.positioning_noise, self.seed = simulated_time, positioning_noise, int(seed)
        self.extra_args = list(extra_args)
        self._tmp = None if log_dir is not None else tempfile.TemporaryDirectory(prefix="cpm_cars_")
        self.log_dir = Path(log_dir if log_dir is not None else self._tmp.name)
        self.procs: list[subprocess.Popen] = []
        self._logs: list = []
        self.returncodes: list[int | None] = []

    def command(self, vid: int, pose) -> list[str]:
        x, y, yaw = pose
        cmd = [sys.executable, "-m", "cpm_traffic.cli", "vehicle", "--id", str(vid), "--domain", str(self.domain),
               "--config", self.config, f"--x={x!r}", f"--y={y!r}", f"--yaw={yaw!r}",
               "--seed", str(self.seed + vid)]
        if self.simulated_time:
            cmd.append("--simulated-time")
        if not self.positioning_noise:
            cmd.append("--no-positioning-noise")
        return cmd + self.extra_args

    def start(self) -> "VehicleProcesses":
        env = dict(os.environ)
        env["PYTHONPATH"] = str(_ROOT) + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
        env.pop("CYCLONEDDS_URI", None)  # the --config given is the whole configuration
        self.log_dir.mkdir(parents=True, exist_ok=True)
        atexit.register(self.kill)
        try:
            for vid, pose in zip(self.vehicle_ids, self.poses):
                f = open(self.log_dir / f"vehicle_{vid}.log", "w+")
                self._logs.append(f)
                self.procs.append(subprocess.Popen(self.command(vid, pose), env=env, stdout=f,
                                                   stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        except BaseException:
            self.kill()
            raise
        log.info("started %d DDS simulated cars on domain %d (logs in %s)", len(self.procs), self.domain, self.log_dir)
        return self

    def poll(self) -> list[int]:
        """Ids of cars whose process has ended."""
        return [vid for vid, p in zip(self.vehicle_ids, self.procs) if p.poll() is not None]

    def stop(self, timeout_s: float = 10.0) -> list[int | None]:
        """Wait for the cars to leave (after the stop trigger), then SIGINT, terminate, kill; returns exit codes."""
        import time

        end = time.monotonic() + timeout_s
        for p in self.procs:
            try:
                p.wait(max(0.0, end - time.monotonic()))
            except subprocess.TimeoutExpired:
                p.send_signal(signal.SIGINT)  # the stop trigger did not reach it: SIGINT ends it cleanly
        for step in (lambda p: p.terminate(), lambda p: p.kill()):
            for p in self.procs:
                try:
                    p.wait(2.0)
                except subprocess.TimeoutExpired:
                    step(p)
        for p in self.procs:
            p.wait()
        self.returncodes = [p.returncode for p in self.procs]
        bad = {v: rc for v, rc in zip(self.vehicle_ids, self.returncodes) if rc}
        if bad:
            log.warning("DDS simulated cars exited with codes %s (logs in %s)", bad, self.log_dir)
        atexit.unregister(self.kill)
        return self.returncodes

    def kill(self) -> None:
        for p in self.procs:
            if p.poll() is None:
                p.kill()
        for p in self.procs:
            try:
                p.wait(5.0)
            except subprocess.TimeoutExpired:  # pragma: no cover
                pass

    def logs(self) -> dict[int, str]:
        """Each car's log so far, by id."""
        out = {}
        for vid, f in zip(self.vehicle_ids, self._logs):
            f.flush()
            out[vid] = (self.log_dir / f"vehicle_{vid}.log").read_text(errors="replace")
        return out

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()
