"""Child-process roles for the DDS tests (run as ``python tests/dds_procs.py ROLE ...``)."""

import argparse
import sys
from pathlib import Path


sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from cpm_traffic.dds import topics  # noqa: E402
from cpm_traffic.dds.link import DdsFleetLink  # noqa: E402
from cpm_traffic.trajectory.reference import circle, window  # noqa: E402


def sender(args) -> None:
    """Real time: drive one car around a circle with 5 Hz trajectory windows until killed."""
    link = DdsFleetLink([args.id], domain=args.domain, config=topics.loopback_config(args.domain))
    t0 = (link.t_ns // 200_000_000 + 3) * 200_000_000
    t, pv = circle(t0_ns=t0, duration_s=60.0)
    print("ready", flush=True)
    while True:
        link.tick()
        if (link.t_ns - link.timer.offset_ns) % 200_000_000 == 0:
            tw, pw = window(t, pv, link.t_ns, 2_000_000_000)
            link.send_trajectory(args.id, tw, pw, link.t_ns)
        if link.t_ns % 1_000_000_000 < 20_000_000:
            print("t", link.t_ns, "speed", float(link.speed[0]), flush=True)


if __name__ == "__main__":
    p = argparse.ArgumentParser()
    p.add_argument("role", choices=["sender"])
    p.add_argument("--domain", type=int, required=True)
    p.add_argument("--id", type=int, default=1)
    a = p.parse_args()
    {"sender": sender}[a.role](a)
