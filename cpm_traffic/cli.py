"""``cpm-traffic``: run fleet scenarios, rebuild reports, drive the built-in tracking demo."""

from __future__ import annotations

import argparse
import json
import logging
import sys
from pathlib import Path

EXIT_SAFETY = 3  #: a safety invariant (collision, limit violation, deactivation) was broken
EXIT_INPUT = 2  #: bad input: scenario, network, routes, options


def _summary_line(summary: dict) -> str:
    live = summary.get("live", summary)
    keys = ("cars", "collisions", "background_collisions", "limit_violations", "deactivations", "tracking_error_mean",
            "tracking_error_max", "min_lead_ms", "min_spacing_ms", "max_spacing_ms", "distance_per_car_min",
            "real_time_factor")
    parts = []
    for k in keys:
        v = live.get(k)
        if isinstance(v, float):
            v = f"{v:.4g}"
        parts.append(f"{k}={v}")
    return " ".join(parts)


def cmd_run(args) -> int:
    from cpm_traffic.sim import scenario as scn
    from cpm_traffic.network import NetworkError
    from cpm_traffic.traffic.world import RoutingError
    from cpm_traffic.sim.runner import run

    try:
        sc = scn.load(args.scenario) if args.scenario else scn.Scenario()
        sc = sc.override(network=args.net, scale=args.scale, vehicles=args.vehicles, duration=args.duration, seed=args.seed,
                         background=args.background, transport=args.transport)
        if args.net:
            sc = sc.override(base_dir=Path.cwd())
        result = run(sc, args.out, progress=None if not args.quiet else False)
    except (scn.ScenarioError, NetworkError, RoutingError, TimeoutError) as exc:  # TimeoutError: DDS cars not ready
        print(f"cpm-traffic: {exc}", file=sys.stderr)
        return EXIT_INPUT
    print(_summary_line(result.summary))
    print(f"outputs in {args.out}")
    if result.violations:
        for v in result.violations:
            print(f"SAFETY: {v}", file=sys.stderr)
        return EXIT_SAFETY
    return 0


def cmd_net_info(args) -> int:
    from cpm_traffic.network import NetworkError
    from cpm_traffic.network.info import describe

    if not (args.scale > 0):
        print(f"cpm-traffic: --scale must be > 0, got {args.scale}", file=sys.stderr)
        return EXIT_INPUT
    try:
        print(describe(args.net, args.scale))
    except NetworkError as exc:
        print(f"cpm-traffic: {exc}", file=sys.stderr)
        return EXIT_INPUT
    return 0


def cmd_report(args) -> int:
    from cpm_traffic.sim import report

    out = Path(args.out)
    if not (out / "states.csv").is_file() and not (out / "commands.csv").is_file():
        print(f"cpm-traffic: {out} holds no run (no states.csv or commands.csv)", file=sys.stderr)
        return EXIT_INPUT
    net = args.net
    meta = out / "run.json"
    if net is None and meta.is_file():
        net = json.loads(meta.read_text()).get("network_file")
        if net and not Path(net).is_file():
            net = None
    summary = report.report(out, net_file=net)
    print(_summary_line(summary))
    return 0


def cmd_track(args) -> int:
    from cpm_traffic.vehicle.tracking import track_reference

    res = track_reference(args.shape, duration_s=args.duration, seed=args.seed)
    print(json.dumps(res, indent=2))
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="cpm-traffic", description="CPM Lab model cars driving in SUMO traffic.")
    p.add_argument("-v", "--verbose", action="store_true", help="log deactivations and rejections")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a fleet scenario (default: CPM Lab map, 20 cars, headless)")
    r.add_argument("scenario", nargs="?", help="scenario TOML file (default: the CPM Lab map, 20 cars, 10 min)")
    r.add_argument("--net", help="network: cpm_lab, grid:RxC, or a .net.xml/.sumocfg path")
    r.add_argument("--scale", type=float, help="full-size network -> lab size, e.g. 0.0556 for 1:18 (default 1)")
    r.add_argument("--vehicles", type=int, help="number of controlled cars")
    r.add_argument("--background", type=int, help="number of SUMO-only background vehicles")
    r.add_argument("--duration", type=float, help="simulated seconds")
    r.add_argument("--seed", type=int, help="random seed (routes, positioning noise)")
    r.add_argument("--transport", choices=["sim", "dds"], help="simulated cars, or DDS cars (real; or spawned simulated ones with dds_spawn = true)")
    r.add_argument("--out", default="out", help="output directory (default: ./out)")
    r.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    r.set_defaults(func=cmd_run)

    ni = sub.add_parser("net-info", help="lanes, drivable part, junctions, traffic lights, what scaling closes, "
                                         "how many cars fit")
    ni.add_argument("net", help="network: cpm_lab, grid:RxC, or a .net.xml/.net.xml.gz/.sumocfg path")
    ni.add_argument("--scale", type=float, default=1.0, help="full-size network -> lab size (default 1)")
    ni.set_defaults(func=cmd_net_info)

    rp = sub.add_parser("report", help="rebuild summary.json and the plots from a run's CSVs")
    rp.add_argument("out", help="a run's output directory")
    rp.add_argument("--net", help="network file for the map plot (default: from run.json)")
    rp.set_defaults(func=cmd_report)

    t = sub.add_parser("track", help="simulated cars on a built-in trajectory, printing tracking figures")
    t.add_argument("shape", choices=["circle", "figure_eight"], nargs="?", default="circle")
    t.add_argument("--duration", type=float, default=20.0)
    t.add_argument("--seed", type=int, default=0)
    t.set_defaults(func=cmd_track)

    from cpm_traffic.dds.cli import add_vehicle_parser

    add_vehicle_parser(sub)

    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.verbose else logging.ERROR, format="%(levelname)s %(message)s")
    return args.func(args)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
