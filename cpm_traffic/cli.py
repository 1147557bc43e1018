"""``cpm-traffic``: run fleet scenarios, rebuild reports, view runs, drive the built-in tracking demo.

Every command ends in one of these exit statuses, with one line on stderr naming the problem
(a traceback only with ``-v``): 0 fine, 2 bad input, 3 a safety break, 1 an internal error
(its traceback goes to a log file the line names), 130 / 143 stopped by SIGINT / SIGTERM.
"""

from __future__ import annotations

import sys

if __name__ == "__main__":  # ``python -m cpm_traffic.cli`` (the ``cpm-traffic`` script: the package did it)
    import _signal

    from cpm_traffic import _interrupted_while_importing

    _signal.signal(_signal.SIGINT, _interrupted_while_importing)

import argparse  # noqa: E402
import json  # noqa: E402
import logging  # noqa: E402
import signal  # noqa: E402
import tempfile  # noqa: E402
import traceback  # noqa: E402
from pathlib import Path  # noqa: E402

from cpm_traffic.argparsing import OneLineParser  # noqa: E402
from cpm_traffic.errors import InputError  # noqa: E402

EXIT_INTERNAL = 1  #: a bug or an unexpected failure; the traceback is in the log file the message names
EXIT_SAFETY = 3  #: a safety invariant (collision, limit violation, deactivation, refused agent output) was broken
EXIT_INPUT = 2  #: bad input: scenario, network, routes, options, output folder, damaged run
EXIT_INTERRUPTED = 130  #: Ctrl-C stopped the command (the shell's code for SIGINT)
EXIT_TERMINATED = 143  #: SIGTERM stopped the command
EXIT_BY_SIGNAL = {"SIGINT": EXIT_INTERRUPTED, "SIGTERM": EXIT_TERMINATED}


class Terminated(BaseException):
    """SIGTERM outside a run's loop (which notes it and stops cleanly)."""


_INPUT_ERROR_TYPES = (("cpm_traffic.extras", "MissingExtra"), ("cpm_traffic.network", "NetworkError"),
                      ("cpm_traffic.sim.outputs", "OutputError"), ("cpm_traffic.sim.report", "ReportError"),
                      ("cpm_traffic.sim.scenario", "ScenarioError"), ("cpm_traffic.traffic.world", "RoutingError"))


def _input_errors() -> tuple[type[BaseException], ...]:
    """The exception types that mean bad input or a missing extra (exit 2). Only those of modules
    imported already: an exception of a module not loaded cannot have been raised, and loading
    one (the simulator, scipy) would add a second to every early error."""
    return (InputError, *(getattr(sys.modules[module], name) for module, name in _INPUT_ERROR_TYPES
                          if module in sys.modules))


def cmd_run(args) -> int:
    from cpm_traffic.network import user_network_file
    from cpm_traffic.sim import scenario as scn

    sc = scn.load(args.scenario) if args.scenario else scn.Scenario()
    sc = sc.override(network=args.net, scale=args.scale, vehicles=args.vehicles, duration=args.duration, seed=args.seed,
                     background=args.background, transport=args.transport, vehicle_firmware=args.firmware)
    if args.net:
        sc = sc.override(base_dir=Path.cwd())
    if sc.network != "cpm_lab" and not sc.network.startswith("grid:"):
        user_network_file(sc.network_path)  # a missing file is named before the simulator loads
    from cpm_traffic.sim import report
    from cpm_traffic.sim.runner import run

    try:
        result = run(sc, args.out, progress=None if not args.quiet else False)
    except TimeoutError as exc:  # DDS cars not ready
        raise InputError(str(exc)) from None
    print(report.summary_line(result.summary))
    print(f"outputs in {args.out}")
    live = result.summary.get("live", {})
    if result.violations:
        print("SAFETY: " + "; ".join(result.violations), file=sys.stderr)
    if live.get("interrupted"):
        name = live.get("signal") or "SIGINT"
        print(f"cpm-traffic: stopped by {name} after {live.get('simulated_s', 0):.2f} of {sc.duration:g} simulated s; "
              f"the summary covers that part", file=sys.stderr)
        return EXIT_BY_SIGNAL.get(name, EXIT_INTERRUPTED)
    return EXIT_SAFETY if result.violations else 0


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
    if not out.is_dir():
        raise InputError(f"{out} is not a folder")
    if not (out / "states.csv").is_file() and not (out / "commands.csv").is_file():
        raise InputError(f"{out} holds no run (no states.csv or commands.csv)")
    from cpm_traffic.sim.outputs import check_not_in_use

    check_not_in_use(out)
    net = args.net
    meta = out / "run.json"
    if net is None and meta.is_file():
        try:
            net = json.loads(meta.read_text()).get("network_file")
        except (OSError, ValueError, AttributeError, RecursionError):
            net = None  # the summary says run.json is unreadable
        if not (isinstance(net, str) and net and Path(net).is_file()):
            net = None
    summary = report.report(out, net_file=net)
    print(report.summary_line(summary))
    damage = "; ".join(f"{name}: {what}" for name, what in summary["damaged_files"].items())
    broken = report.violations(summary)
    if broken:  # one line: the safety breaks, and what was wrong with the files they were read from
        print("SAFETY: " + "; ".join(broken) + (f" (damaged run files in {out}: {damage})" if damage else ""),
              file=sys.stderr)
    elif damage:
        print(f"cpm-traffic: warning: damaged run files in {out}: {damage}", file=sys.stderr)
    if args.format == "parquet":
        from cpm_traffic.view.tables import RunError, write_parquet

        try:
            written = write_parquet(out)
        except RunError as exc:
            print(f"cpm-traffic: {exc}", file=sys.stderr)
            return EXIT_INPUT
        print("tables in " + ", ".join(str(p) for p in written))
    return EXIT_SAFETY if broken else 0


def cmd_view(args) -> int:
    """The replay page (default) or a video of a run."""
    out = Path(args.run)
    if not (out / "states.csv").is_file():
        print(f"cpm-traffic: {out} holds no run to view (no states.csv)", file=sys.stderr)
        return EXIT_INPUT
    if args.fps <= 0:
        print(f"cpm-traffic: --fps must be positive, not {args.fps:g}", file=sys.stderr)
        return EXIT_INPUT
    if args.video and Path(args.video).suffix.lower() not in (".mp4", ".gif"):
        print(f"cpm-traffic: --video {args.video}: the file must end in .mp4 or .gif", file=sys.stderr)
        return EXIT_INPUT
    try:
        from cpm_traffic.view.frames import from_run

        frames = from_run(out, fps=args.fps, t_from=args.t_from, t_to=args.t_to)
    except ValueError as exc:
        print(f"cpm-traffic: {exc}", file=sys.stderr)
        return EXIT_INPUT
    follow = None
    if args.follow is not None:
        hits = [k for k, v in enumerate(frames.car_ids) if int(v) == args.follow]
        if not hits:
            print(f"cpm-traffic: --follow {args.follow}: no such car in {out} (cars "
                  f"{int(frames.car_ids.min())}..{int(frames.car_ids.max())})", file=sys.stderr)
            return EXIT_INPUT
        follow = hits[0]
    if args.video:
        try:
            from cpm_traffic.view.video import write_video

            path = write_video(frames, args.video, fps=args.fps, follow=follow, progress=not args.quiet)
        except RuntimeError as exc:  # imageio missing: names the extra
            print(f"cpm-traffic: {exc}", file=sys.stderr)
            return EXIT_INPUT
        print(path)
        return 0
    from cpm_traffic.view.html import write_html

    path = write_html(frames, args.out or out / "replay.html", follow=follow)
    print(path)
    if args.open:
        import webbrowser

        webbrowser.open(path.resolve().as_uri())
    return 0


def cmd_sweep(args) -> int:
    from cpm_traffic import sweep as sw

    try:
        result = sw.run_sweep(args.sweep, args.out, jobs=args.jobs, ray_address=args.ray_address,
                              ray_shared=args.ray_shared, timeout=args.timeout,
                              progress=False if args.quiet else None, run_plots=not args.no_run_plots)
    except (sw.SweepError, sw.MissingExtra) as exc:
        print(f"cpm-traffic: {exc}", file=sys.stderr)
        return EXIT_INPUT
    except sw.SweepInterrupted as exc:
        print(f"cpm-traffic: {exc}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except ConnectionError as exc:  # Ray: no cluster at that address
        print(f"cpm-traffic: cannot reach the Ray cluster at {args.ray_address}: {exc}", file=sys.stderr)
        return EXIT_INPUT
    rep = result.report
    print(f"sweep {rep['name']}: {rep['runs']} runs ({rep['executed']} executed, {rep['skipped']} already finished), "
          f"{rep['ok']} ok, {rep['with_violations']} with violations, {rep['failed']} failed; "
          f"collisions {rep['totals']['collisions']}, limit violations {rep['totals']['limit_violations']}, "
          f"deactivations {rep['totals']['deactivations']}: {rep['verdict'].upper()}")
    print(f"table in {result.directory / 'sweep.csv'}")
    if not result.passed:
        for w in rep["worst"]:
            print(f"SAFETY: run {w['key']}: {w['why']}; reproduce: {w['command']}", file=sys.stderr)
        return EXIT_SAFETY
    return 0


def cmd_track(args) -> int:
    from cpm_traffic.vehicle.tracking import track_reference

    res = track_reference(args.shape, duration_s=args.duration, seed=args.seed)
    print(json.dumps(res, indent=2))
    return 0


def _positive_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be at least 1, got {value}")
    return value


def _positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number of seconds, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a positive number of seconds, got {text}")
    return value


def main(argv: list[str] | None = None) -> int:
    """The command line; a Ctrl-C before a command's own boundary is reached is one line too.

    Ctrl-C raises KeyboardInterrupt for the whole command, also in a process that inherited
    SIGINT ignored (a background job of a non-interactive shell, e.g. a test runner started
    with ``&``): Python keeps an inherited SIG_IGN, so start-up would go on past the Ctrl-C
    that a run's loop, which installs its own handler, stops for.
    """
    previous = signal.signal(signal.SIGINT, signal.default_int_handler) if _main_thread() else None
    try:
        code = _main(argv)
    except KeyboardInterrupt:
        print("cpm-traffic: interrupted (SIGINT)", file=sys.stderr)
        code = EXIT_INTERRUPTED
    finally:
        if previous is not None:
            signal.signal(signal.SIGINT, previous)
    if code == EXIT_INTERRUPTED:
        _forget_caught_interrupt()
    return code


def _forget_caught_interrupt() -> None:
    """Let ``python -m cpm_traffic.cli`` end with the status main returns after a Ctrl-C.

    CPython (3.10 to 3.13) notes a KeyboardInterrupt that leaves code run by ``exec`` or ``eval``
    of a string (dataclasses, namedtuple and numba make functions that way, so Ctrl-C during
    imports lands there) as unhandled, even when it is caught further up; under ``python -m``
    the interpreter then ends the process by SIGINT (status -2) instead of with 130. Running
    any string through ``exec`` clears that note (the ``cpm-traffic`` script runs as a file
    and exits with the status either way).
    """
    exec("")


def _main(argv: list[str] | None) -> int:
    p = OneLineParser(prog="cpm-traffic", description="CPM Lab model cars driving in SUMO traffic.")
    p.add_argument("-v", "--verbose", action="store_true", help="log deactivations and rejections")
    sub = p.add_subparsers(dest="command", required=True)

    r = sub.add_parser("run", help="run a fleet scenario (default: CPM Lab map, 20 cars, headless)")
    r.add_argument("scenario", nargs="?", help="scenario TOML file (default: the CPM Lab map, 20 cars, 10 min)")
    r.add_argument("--net", help="network: cpm_lab, grid:RxC, or a .net.xml/.sumocfg path")
    r.add_argument("--scale", type=float, help="full-size network -> lab size, e.g. 0.0556 for 1:18 (default 1)")
    r.add_argument("--vehicles", type=_positive_int, help="number of controlled cars")
    r.add_argument("--background", type=int, help="number of SUMO-only background vehicles")
    r.add_argument("--duration", type=_positive_float, help="simulated seconds")
    r.add_argument("--seed", type=int, help="random seed (routes, positioning noise)")
    r.add_argument("--transport", choices=["sim", "dds"], help="simulated cars, or DDS cars (real; or spawned simulated ones with dds_spawn = true)")
    r.add_argument("--firmware", choices=["spec", "cpm_lab"],
                   help="the simulated cars' firmware model (scenario key vehicle_firmware; default spec)")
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
    rp.add_argument("--format", choices=["csv", "parquet"], default="csv",
                    help="parquet: also write the tables as <table>.parquet (pandas + pyarrow)")
    rp.set_defaults(func=cmd_report)

    sw = sub.add_parser("sweep", help="run a scenario over many seeds and settings: one table, one verdict")
    sw.add_argument("sweep", help="sweep TOML file: a base scenario and its axes (see README, Sweeps)")
    sw.add_argument("--jobs", type=_positive_int, default=1, help="local worker processes, one SUMO each (default 1)")
    sw.add_argument("--ray-address", help="run on a Ray cluster instead: auto, ray://HOST:PORT or HOST:PORT")
    sw.add_argument("--ray-shared", action="store_true",
                    help="Ray: --out is a path every node sees; tasks write there (default: files come back to this machine)")
    sw.add_argument("--out", default="runs", help="output root; runs go to OUT/<sweep name>/<key>/ (default: ./runs)")
    sw.add_argument("--timeout", type=_positive_float, help="seconds a run may take before it is stopped and recorded failed")
    sw.add_argument("--no-run-plots", action="store_true",
                    help="runs draw no plots of their own (scenario key plots = false; `cpm-traffic report RUN` "
                         "draws them later); the sweep's plots stay")
    sw.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    sw.set_defaults(func=cmd_sweep)

    v = sub.add_parser("view", help="a run as one self-contained HTML replay page, or as a video")
    v.add_argument("run", help="a run's output directory")
    v.add_argument("--out", help="the HTML file to write (default: RUN/replay.html)")
    v.add_argument("--open", action="store_true", help="open the page in the web browser")
    v.add_argument("--video", help="write a video instead (.mp4 or .gif)")
    v.add_argument("--from", dest="t_from", type=float, help="start, seconds after the run's start")
    v.add_argument("--to", dest="t_to", type=float, help="end, seconds after the run's start")
    v.add_argument("--follow", type=int, metavar="CAR", help="keep this car (vehicle id) in the centre")
    v.add_argument("--fps", type=float, default=10.0, help="display frames per second (default 10)")
    v.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    v.set_defaults(func=cmd_view)

    t = sub.add_parser("track", help="simulated cars on a built-in trajectory, printing tracking figures")
    t.add_argument("shape", choices=["circle", "figure_eight"], nargs="?", default="circle")
    t.add_argument("--duration", type=float, default=20.0)
    t.add_argument("--seed", type=int, default=0)
    t.set_defaults(func=cmd_track)

    from cpm_traffic.dds.cli import add_vehicle_parser

    add_vehicle_parser(sub)

    args = p.parse_args(argv)
    logging.basicConfig(level=logging.WARNING if args.verbose else logging.ERROR, format="%(levelname)s %(message)s")
    return guarded(args.func, args)


def _on_sigterm(signum, frame):
    raise Terminated()


def guarded(func, args) -> int:
    """Run one command inside the error boundary: every failure is one line and an exit status."""
    previous = signal.signal(signal.SIGTERM, _on_sigterm) if _main_thread() else None
    try:
        return func(args)
    except KeyboardInterrupt:
        print("cpm-traffic: interrupted (SIGINT)", file=sys.stderr)
        _forget_caught_interrupt()
        return EXIT_INTERRUPTED
    except Terminated:
        print("cpm-traffic: terminated (SIGTERM)", file=sys.stderr)
        return EXIT_TERMINATED
    except SystemExit:
        raise
    except Exception as exc:
        if isinstance(exc, _input_errors()):
            if getattr(args, "verbose", False):
                traceback.print_exc()
            print(f"cpm-traffic: {exc}", file=sys.stderr)
            return EXIT_INPUT
        return _internal_error(exc, args)
    finally:
        if previous is not None:
            signal.signal(signal.SIGTERM, previous)


def _internal_error(exc: BaseException, args) -> int:
    """One line naming the error and the log file its traceback went to (printed too with -v)."""
    text = "".join(traceback.format_exception(exc))
    notes = "; ".join(getattr(exc, "__notes__", []))
    log = _error_log(args, text)
    if getattr(args, "verbose", False):
        print(text, file=sys.stderr, end="")
    first = str(exc).splitlines()[0] if str(exc) else ""
    line = f"cpm-traffic: internal error: {type(exc).__name__}: {first}"
    if notes:
        line += f" ({notes})"
    print(f"{line}; traceback in {log}" if log else line, file=sys.stderr)
    return EXIT_INTERNAL


def _error_log(args, text: str) -> str | None:
    """Where the traceback was written: OUT/error.log for a run's folder, else a temporary file."""
    out = getattr(args, "out", None) if getattr(args, "command", None) in ("run", "report") else None
    try:
        if out is not None and Path(out).is_dir():
            path = Path(out) / "error.log"
            path.write_text(text)
            return str(path)
        with tempfile.NamedTemporaryFile("w", prefix="cpm-traffic-error-", suffix=".log", delete=False) as f:
            f.write(text)
            return f.name
    except OSError:
        return None


def _main_thread() -> bool:
    import threading

    return threading.current_thread() is threading.main_thread()


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
