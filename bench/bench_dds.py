"""DDS benchmark: command-to-state round trip and sustained rates over loopback Cyclone DDS.

Two processes, as in the lab: a *car farm* (one participant standing in for
N cars: ``vehicleState`` for every car at 50 Hz, aligned to k * 20 ms) and a
*controller* (this process: a 5 Hz trajectory for every car, 11 points =
2 s ahead, the runner's window, sent in one burst per period). Round trip:
the farm answers every trajectory at once with a ``vehicleState`` of that car
whose ``create_stamp`` echoes the command's (odd nanoseconds, so it cannot
be mistaken for a periodic state on the 20 ms grid); the controller times
send -> echo. Loss: samples written vs taken, per topic (best effort).

    python bench/bench_dds.py [--cars 20 200] [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from cpm_traffic.extras import require_or_exit  # noqa: E402

require_or_exit("dds", "the DDS benchmark", "bench_dds")

from cyclonedds._clayer import ddspy_take, ddspy_write  # noqa: E402
from cyclonedds.core import InstanceState, ReadCondition, SampleState, ViewState, WaitSet  # noqa: E402
from cyclonedds.pub import DataWriter  # noqa: E402
from cyclonedds.sub import DataReader  # noqa: E402
from cyclonedds.topic import Topic  # noqa: E402
from cyclonedds.util import duration  # noqa: E402

from cpm_traffic.vehicle import messages as m  # noqa: E402
from cpm_traffic.dds import topics  # noqa: E402
from cpm_traffic.dds.fastcdr import decode_states, encode_states, record_of  # noqa: E402
from cpm_traffic.dds.timing import ANY, PeriodicTimer  # noqa: E402
from cpm_traffic.trajectory.reference import circle, window  # noqa: E402

PERIOD = 20_000_000
CMD_PERIOD = 200_000_000


def _endpoints(dp, name, depth):
    q = topics.qos(name)
    topic = Topic(dp, name, topics.TOPICS[name].type, qos=q)
    return topic, DataWriter(dp, topic, qos=q), DataReader(dp, topic, qos=topics.qos(name, depth=depth))


def _waitset(dp, reader):
    ws = WaitSet(dp)
    ws.attach(ReadCondition(reader, SampleState.NotRead | ViewState.Any | InstanceState.Any))
    return ws


def _state(vid, t):
    return m.VehicleState(vid, m.header(t, t + 60_000_000), m.Pose2D(2.0, 2.0, 0.0), 0, 0.0, 0.0, 0.0, 9.81,
                          0.0, 0.0, 1.0, 7.8, 0.0, 0.1, 0.0, False)


def farm(args) -> None:
    """The car-farm process: periodic states for ``cars`` cars, and an echo for every trajectory."""
    cfg = topics.loopback_config(args.domain)
    dp = topics.participant(args.domain, cfg)
    q = topics.qos("vehicleState")
    states = DataWriter(dp, Topic(dp, "vehicleState", m.VehicleState, qos=q), qos=q)
    qc = topics.qos("vehicleCommandTrajectory")
    cmds = DataReader(dp, Topic(dp, "vehicleCommandTrajectory", m.VehicleCommandTrajectory, qos=qc),
                      qos=topics.qos("vehicleCommandTrajectory", depth=4))
    ws = _waitset(dp, cmds)
    recs = np.stack([record_of(_state(v, 0)) for v in range(args.cars)])
    ref = states._ref
    timer = PeriodicTimer(PERIOD)
    sent = echoed = received = bad = 0
    print("ready", flush=True)
    t_end = time.time_ns() + int(args.seconds * 1e9)
    deadline = timer.next_deadline()
    while deadline < t_end:
        left = deadline - time.time_ns()
        if left > 0:
            ws.wait(duration(nanoseconds=left))
        got = ddspy_take(cmds._ref, ANY, 4 * args.cars)
        for data, info in got if not isinstance(got, int) else ():
            if not info.valid_data:
                continue
            received += 1
            # 200 real cars each decode their own command in parallel; one process standing in for them reads
            # only id and stamp (XCDR1 LE: id at 4, create_stamp at 12), so the figure is the transport's.
            if data[:2] != b"\x00\x01" or len(data) < 28:
                bad += 1
                continue
            vid, stamp = data[4], int.from_bytes(data[12:20], "little")
            r = recs[vid : vid + 1].copy()
            r["create_ns"] = stamp  # the echo: this state answers that command
            ddspy_write(ref, encode_states(r)[0])
            echoed += 1
        if time.time_ns() >= deadline:
            recs["create_ns"], recs["valid_after_ns"] = deadline, deadline + 60_000_000
            for data in encode_states(recs):
                ddspy_write(ref, data)
            sent += len(recs)
            deadline += PERIOD
            if time.time_ns() > deadline:  # overran: skip missed periods, count them as not sent
                deadline = timer.next_deadline()
    print(json.dumps(dict(periodic=sent, echoed=echoed, commands=received, malformed=bad)), flush=True)


def controller(cars: int, seconds: float, domain: int) -> dict:
    cfg = topics.loopback_config(domain)
    proc = subprocess.Popen([sys.executable, __file__, "--farm", "--cars", str(cars), "--seconds",
                             str(seconds + 3.0), "--domain", str(domain)],
                            stdout=subprocess.PIPE, text=True, env=topics.environment(cfg))
    assert proc.stdout.readline().strip() == "ready"
    dp = topics.participant(domain, cfg)
    qc = topics.qos("vehicleCommandTrajectory")
    cmd_w = DataWriter(dp, Topic(dp, "vehicleCommandTrajectory", m.VehicleCommandTrajectory, qos=qc), qos=qc)
    qs = topics.qos("vehicleState")
    st_r = DataReader(dp, Topic(dp, "vehicleState", m.VehicleState, qos=qs), qos=topics.qos("vehicleState", depth=8))
    ws = _waitset(dp, st_r)
    # Discovery: wait until every car's state arrives, then measure.
    seen = set()
    end = time.monotonic() + 20
    while len(seen) < cars and time.monotonic() < end:
        ws.wait(duration(milliseconds=50))
        got = ddspy_take(st_r._ref, ANY, 8 * cars)
        seen.update(m.VehicleState.deserialize(d).vehicle_id for d, i in got if i.valid_data)
    t_ref, pv = circle(t0_ns=time.time_ns(), duration_s=seconds + 10)
    pending: dict[tuple[int, int], int] = {}
    lat, periodic, echoes, sent_cmds = [], 0, 0, 0
    timer = PeriodicTimer(CMD_PERIOD, 3_000_000)
    t_start = time.time_ns()
    t_stop = t_start + int(seconds * 1e9)
    next_cmd = timer.next_deadline()
    while True:
        now = time.time_ns()
        if now >= next_cmd and next_cmd < t_stop:
            tw, pw = window(t_ref, pv, now, 2_000_000_000)
            for vid in range(cars):
                stamp = time.time_ns() | 1
                cmd_w.write(m.trajectory_command(vid, tw, pw, stamp, stamp))
                pending[(vid, stamp)] = time.perf_counter_ns()
                sent_cmds += 1
            next_cmd += CMD_PERIOD
        if now > t_stop + 500_000_000:
            break
        ws.wait(duration(nanoseconds=max(min(next_cmd - time.time_ns(), 5_000_000), 0)))
        got = ddspy_take(st_r._ref, ANY, 16 * cars)
        t_recv = time.perf_counter_ns()
        got = [] if isinstance(got, int) else [d for d, i in got if i.valid_data]
        recs, ok = decode_states(got)  # what DdsFleetLink does with every state
        for r in recs[ok]:
            stamp, vid = int(r["create_ns"]), int(r["vehicle_id"])
            if stamp & 1:
                t_sent = pending.pop((vid, stamp), None)
                if t_sent is not None:
                    lat.append(t_recv - t_sent)
                    echoes += 1
            elif t_start <= stamp < t_stop:
                periodic += 1
    farm_out = json.loads(proc.communicate(timeout=30)[0].strip().splitlines()[-1])
    lat = np.array(lat) / 1e6
    first = -(-t_start // PERIOD)  # periodic states are stamped on the 20 ms grid
    expected_periodic = cars * ((t_stop - 1) // PERIOD - first + 1)
    return dict(
        cars=cars, seconds=seconds, commands_sent=sent_cmds, commands_received=farm_out["commands"],
        command_loss=1 - farm_out["commands"] / max(sent_cmds, 1),
        echo_loss=1 - echoes / max(farm_out["echoed"], 1),
        state_rate=periodic / seconds, state_rate_expected=expected_periodic / seconds,
        state_loss=1 - periodic / expected_periodic,
        farm_rate=farm_out["periodic"] / (seconds + 3.0),
        lat_median_ms=float(np.median(lat)) if lat.size else float("nan"),
        lat_p99_ms=float(np.percentile(lat, 99)) if lat.size else float("nan"),
        lat_max_ms=float(lat.max()) if lat.size else float("nan"),
    )


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--cars", type=int, nargs="+", default=[20, 200])
    p.add_argument("--seconds", type=float, default=10.0)
    p.add_argument("--domain", type=int, default=90)
    p.add_argument("--farm", action="store_true", help=argparse.SUPPRESS)
    args = p.parse_args()
    if args.farm:
        args.cars = args.cars[0]
        farm(args)
        return
    rows = [controller(n, args.seconds, args.domain + i) for i, n in enumerate(args.cars)]
    head = ("cars", "cmd/s", "cmd loss", "states sent/s", "states taken/s (of)", "state loss", "echo loss",
            "rtt median", "rtt p99", "rtt max")
    print(" | ".join(head))
    for r in rows:
        print(" | ".join([
            f"{r['cars']}", f"{r['commands_sent'] / r['seconds']:.0f}", f"{100 * r['command_loss']:.2f} %",
            f"{r['farm_rate']:.0f}", f"{r['state_rate']:.0f} ({r['state_rate_expected']:.0f})",
            f"{100 * r['state_loss']:.2f} %",
            f"{100 * r['echo_loss']:.2f} %", f"{r['lat_median_ms']:.2f} ms", f"{r['lat_p99_ms']:.2f} ms",
            f"{r['lat_max_ms']:.2f} ms",
        ]))


if __name__ == "__main__":
    main()
