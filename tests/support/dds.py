"""Shared bits of the DDS tests: unique domains, in-process cars, car processes, circle driving."""

import itertools
import os
import subprocess
import sys
import threading
from pathlib import Path

import numpy as np

from cpm_traffic.dds import topics
from cpm_traffic.dds.vehicle import DdsVehicle
from cpm_traffic.trajectory.reference import circle, window

# A fresh domain per test (no crosstalk between tests, or with another run's leftovers).
_domains = itertools.count(100 + (os.getpid() % 8) * 15)
S = 1_000_000_000
ROOT = Path(__file__).resolve().parents[2]  # the checkout whose package the car processes run


def new_domain() -> tuple[int, str]:
    d = next(_domains)
    assert d <= 230, "out of DDS domain ids"
    return d, topics.loopback_config(d)


class CarThread:
    """A DDS car in a background thread of this process (its own participant)."""

    def __init__(self, vid, domain, config, pose, **kw):
        self.car = DdsVehicle(vid, domain=domain, config=config, pose=pose, simulated_time=True, **kw)
        self.ticks = None
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        self.ticks = self.car.run(start_timeout_s=30)

    def join(self, timeout=5.0):
        self.thread.join(timeout)
        assert not self.thread.is_alive(), "car did not stop on the stop trigger"


def circle_pose(phase=0.0, radius=1.0):
    t, pv = circle(radius=radius, phase=phase, duration_s=0.2)
    return float(pv[0, 0]), float(pv[0, 1]), float(np.arctan2(pv[0, 3], pv[0, 2]))


def drive_circles(link, phases, seconds, settle_s=2.0, radius=1.0, speed=1.0, horizon_s=2.0):
    """Send 5 Hz circle windows to every car of ``link``; returns tracking errors after ``settle_s`` (ticks, cars)."""
    refs = [circle(radius=radius, speed=speed, phase=ph, t0_ns=link.t_ns, duration_s=seconds + 5) for ph in phases]
    t_start = link.t_ns
    errs, poses = [], []
    for k in range(int(seconds * 50)):
        if k % 10 == 0:
            for vid, (t, pv) in zip(link.vehicle_ids.tolist(), refs):
                tw, pw = window(t, pv, link.t_ns, int(horizon_s * S))
                link.send_trajectory(vid, tw, pw, link.t_ns)
        link.tick()
        if link.t_ns - t_start >= settle_s * S:
            errs.append(link.tracking_error.copy())
            poses.append(np.stack([link.x, link.y], -1).copy())
    return np.array(errs), np.array(poses)


def car_environment(cfg):
    """The environment of a car process: the DDS config, this checkout first on the path."""
    env = topics.environment(cfg)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env["COLUMNS"] = "200"  # Cyclone's CLI prints through rich; no wrapping
    return env


def car_process(vid, domain, cfg, pose, *extra):
    """A DDS car (``cpm_traffic.dds.cli vehicle``) in its own process on loopback, output piped."""
    cmd = [sys.executable, "-m", "cpm_traffic.dds.cli", "vehicle", "--id", str(vid), "--domain", str(domain),
           "--loopback", f"--x={pose[0]!r}", f"--y={pose[1]!r}", f"--yaw={pose[2]!r}", *extra]
    return subprocess.Popen(cmd, env=car_environment(cfg), stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)


def finish(procs, timeout=10):
    """The output of each process once it ends (killed after ``timeout`` s)."""
    out = []
    for p in procs:
        try:
            out.append(p.communicate(timeout=timeout)[0])
        except subprocess.TimeoutExpired:
            p.kill()
            out.append(p.communicate()[0])
    return out
