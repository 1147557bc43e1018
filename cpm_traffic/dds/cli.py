"""The ``cpm-traffic vehicle`` subcommand: a simulated car as its own DDS participant."""

from __future__ import annotations

import argparse
import logging
import os

from cpm_traffic.dds import topics


def add_vehicle_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``vehicle`` on the main CLI's subparsers; it dispatches through ``args.func``."""
    v = subparsers.add_parser("vehicle", help="a simulated CPM car on DDS (stand-in for a real one)")
    v.add_argument("--id", type=int, required=True, help="vehicle id, 0..255")
    v.add_argument("--domain", type=int, default=topics.DEFAULT_DOMAIN, help="DDS domain (the lab uses 21)")
    v.add_argument("--x", type=float, default=2.25, help="start pose x (m)")
    v.add_argument("--y", type=float, default=2.0, help="start pose y (m)")
    v.add_argument("--yaw", type=float, default=0.0, help="start heading (rad)")
    v.add_argument("--simulated-time", action="store_true",
                   help="step on SystemTrigger (simulated time) instead of the wall clock (real time: announce "
                        "with ReadyStatus, start on the start trigger, brake and end on the stop trigger)")
    net = v.add_mutually_exclusive_group()
    net.add_argument("--peers", nargs="+", metavar="ADDR", help="the lab's setting: multicast off, these discovery peers")
    net.add_argument("--loopback", action="store_true", help="127.0.0.1 only, no multicast (tests, one machine)")
    net.add_argument("--config", help="Cyclone XML (or file://...) instead of a generated one")
    v.add_argument("--seed", type=int, default=None, help="positioning noise seed (default: the id)")
    v.add_argument("--duration", type=float, default=None, help="stop after this many seconds (of car time)")
    v.add_argument("--offset-ms", type=float, default=0.0, help="real time: wake at k*20 ms + this offset")
    v.add_argument("--no-positioning-noise", action="store_true",
                   help="noiseless simulated positioning (no noise, no dropouts; the 60 ms delay stays)")
    v.add_argument("--drop-commands", type=float, default=0.0, help="fault injection: drop this share of command samples")
    v.add_argument("--firmware", choices=["spec", "cpm_lab"], default="spec",
                   help="how the car decides: the specification's semantics, or as the lab's firmware "
                        "(newest message only, 360 ms coverage, plausibility limits, deadband)")
    v.add_argument("--no-start-trigger", action="store_true",
                   help="real time: drive from power-up as the lab's firmware does, without waiting for the start trigger")
    v.add_argument("--log-level", default=os.environ.get("CPM_LOG", "INFO"))
    v.set_defaults(func=cmd_vehicle)
    return v


def config_from_args(args) -> str | None:
    """The Cyclone configuration the flags ask for (None: ``CYCLONEDDS_URI`` / Cyclone defaults)."""
    if args.config:
        return args.config
    if args.loopback:
        return topics.loopback_config(args.domain)
    if args.peers:
        return topics.lab_config(args.peers, args.domain)
    return None


def cmd_vehicle(args) -> int:
    from cpm_traffic.dds.vehicle import run_vehicle

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        force=True)  # the main CLI configured logging already
    if not 0 <= args.id <= 255:
        raise SystemExit(f"--id {args.id}: vehicle ids are 0..255")
    run_vehicle(args.id, domain=args.domain, config=config_from_args(args), x=args.x, y=args.y, yaw=args.yaw,
                simulated_time=args.simulated_time, duration_s=args.duration, seed=args.seed,
                offset_ns=int(args.offset_ms * 1e6), drop_commands=args.drop_commands,
                positioning_noise=not args.no_positioning_noise, firmware=args.firmware,
                start_trigger=not args.no_start_trigger)
    return 0


def main(argv=None) -> int:
    """Standalone ``python -m cpm_traffic.dds.cli vehicle ...`` (until the main CLI wires it)."""
    p = argparse.ArgumentParser(prog="cpm-traffic")
    sub = p.add_subparsers(dest="command", required=True)
    add_vehicle_parser(sub)
    args = p.parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    raise SystemExit(main())
