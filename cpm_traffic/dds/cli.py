"""The ``cpm-traffic vehicle`` subcommand: a simulated car as its own DDS participant."""

from __future__ import annotations

import argparse
import ipaddress
import logging
import math
import os
import re
import xml.etree.ElementTree as ET
from pathlib import Path

from cpm_traffic.dds import config as dds_config
from cpm_traffic.errors import InputError
from cpm_traffic.extras import require

MAX_DOMAIN = 232  #: DDS domain ids Cyclone maps to UDP ports (0..232)
LOG_LEVELS = ("CRITICAL", "ERROR", "WARNING", "INFO", "DEBUG")
_HOSTNAME = re.compile(r"(?=.{1,253}$)[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?(?:\.[A-Za-z0-9](?:[A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*")


def add_vehicle_parser(subparsers) -> argparse.ArgumentParser:
    """Register ``vehicle`` on the main CLI's subparsers; it dispatches through ``args.func``."""
    v = subparsers.add_parser("vehicle", help="a simulated CPM car on DDS (stand-in for a real one)")
    v.add_argument("--id", type=int, required=True, help="vehicle id, 0..255")
    v.add_argument("--domain", type=int, default=dds_config.DEFAULT_DOMAIN, help="DDS domain (the lab uses 21)")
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
        return dds_config.loopback_config(args.domain)
    if args.peers:
        return dds_config.lab_config(args.peers, args.domain)
    return None


def _check_peer(peer: str) -> None:
    """A discovery peer: an IP address or a host name, optionally with a port (``host:port``, ``[v6]:port``)."""
    host, port = peer, None
    if peer.startswith("["):
        host, _, rest = peer[1:].partition("]")
        port = rest[1:] if rest.startswith(":") else (None if not rest else "bad")
    elif peer.count(":") == 1:
        host, port = peer.split(":")
    if port is not None and not (port.isdigit() and 0 < int(port) < 65536):
        raise _input_error(f"--peers {peer!r}: the port must be 1..65535")
    try:
        ipaddress.ip_address(host)
        return
    except ValueError:
        pass
    if not _HOSTNAME.fullmatch(host) or host.replace(".", "").isdigit():
        raise _input_error(f"--peers {peer!r} is not an IP address or a host name")


def _check_config(config: str) -> None:
    """Cyclone XML given inline, as a path or as file://path: it must be a CycloneDDS document."""
    text = config.strip()
    if not text.startswith("<"):
        path = Path(text.removeprefix("file://"))
        if not path.is_file():
            raise _input_error(f"--config {config}: no such file")
        try:
            text = path.read_text(encoding="utf-8")
        except (OSError, UnicodeDecodeError) as exc:
            raise _input_error(f"--config {config} cannot be read: {exc}") from None
    try:
        root = ET.fromstring(text)
    except ET.ParseError as exc:
        raise _input_error(f"--config {config}: not valid XML ({exc})") from None
    if root.tag.rsplit("}", 1)[-1] != "CycloneDDS":
        raise _input_error(f"--config {config}: the root element is <{root.tag}>, Cyclone needs <CycloneDDS>")


def _input_error(text: str) -> Exception:
    return InputError(text)


def check_args(args) -> None:
    """Every option checked before Cyclone sees it (InputError, one line, naming the option)."""
    if not 0 <= args.id <= 255:
        raise _input_error(f"--id {args.id}: vehicle ids are 0..255")
    if not 0 <= args.domain <= MAX_DOMAIN:
        raise _input_error(f"--domain {args.domain}: DDS domains are 0..{MAX_DOMAIN}")
    for name in ("x", "y", "yaw", "offset_ms", "drop_commands"):
        if not math.isfinite(getattr(args, name)):
            raise _input_error(f"--{name.replace('_', '-')} {getattr(args, name)}: must be a finite number")
    if args.duration is not None and not (math.isfinite(args.duration) and args.duration > 0):
        raise _input_error(f"--duration {args.duration}: must be a positive number of seconds")
    if not 0 <= args.offset_ms < 20:
        raise _input_error(f"--offset-ms {args.offset_ms}: the wake-up offset is 0..20 ms (one tick)")
    if not 0 <= args.drop_commands <= 1:
        raise _input_error(f"--drop-commands {args.drop_commands}: a share, 0..1")
    if args.seed is not None and not 0 <= args.seed < 2**32:
        raise _input_error(f"--seed {args.seed}: seeds are 0..2**32-1")
    if str(args.log_level).upper() not in LOG_LEVELS:
        raise _input_error(f"--log-level {args.log_level!r}: use one of {', '.join(LOG_LEVELS)}")
    for peer in args.peers or ():
        _check_peer(peer)
    if args.config:
        _check_config(args.config)


def cmd_vehicle(args) -> int:
    check_args(args)  # before Cyclone is imported: a bad option is one line, at once
    require("dds", "the vehicle command (a simulated car on DDS)")
    from cpm_traffic.dds.vehicle import run_vehicle

    logging.basicConfig(level=args.log_level.upper(), format="%(asctime)s %(name)s %(levelname)s %(message)s",
                        force=True)  # the main CLI configured logging already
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
    from cpm_traffic.cli import guarded

    return guarded(args.func, args)


if __name__ == "__main__":
    raise SystemExit(main())
