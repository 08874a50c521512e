"""The ``tirevs`` command line: one console script with subcommands.

Errors are printed as one line ``tirevs: error: ...``; ``--debug`` shows the traceback.
This is the only module that parses argv, prints or configures logging.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Sequence

from tirevs import __version__
from tirevs.errors import TirevsError
from tirevs.resources import CONFIG_DIR

log = logging.getLogger("tirevs")


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "reproduce", help="reproduce section IV and Table III of the paper",
        description="Simulate the paper's scenario (section IV) and Table III's cases 0-5, run "
        "every estimator on the same measurements at the paper's 0.2 ms and at CAN sampling "
        "periods (10, 20, 100 ms), print the paper's errors beside each estimator's (metric "
        "(19)), and write results.json, results.csv, table.txt and figures to the output "
        "folder.")
    p.add_argument("-o", "--out", default="reproduce-out", type=Path,
                   help="output folder (default: %(default)s)")
    p.add_argument("--quick", action="store_true",
                   help="a short version (30 s drive, 0.2 ms and 20 ms only) for tests")
    p.add_argument("--estimators", help="comma-separated subset of the estimators")
    p.add_argument("--periods", help="comma-separated sampling periods in seconds")
    p.add_argument("--cases", help="comma-separated subset of Table III's cases (0-5)")
    p.add_argument("--scenario", type=Path, help="scenario YAML (default: the paper's)")
    p.add_argument("-j", "--jobs", type=int, default=None,
                   help="worker processes (default: one per core)")
    p.add_argument("--no-figures", action="store_true", help="skip the PNG figures")
    p.set_defaults(func=_cmd_reproduce)


def _csv(text: str | None, conv):
    if not text:
        return None
    try:
        return [conv(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise TirevsError(f"cannot parse {text!r} as a comma-separated list") from None


def _cmd_reproduce(args: argparse.Namespace) -> int:
    from tirevs.paper.reproduce import reproduce

    def progress(msg: str) -> None:
        if sys.stderr.isatty():
            print(f"\r{msg:<60}", end="", file=sys.stderr, flush=True)

    result = reproduce(args.out, quick=args.quick, estimators=_csv(args.estimators, str),
                       periods=_csv(args.periods, float), case_ids=_csv(args.cases, int),
                       scenario_path=args.scenario, jobs=args.jobs,
                       figures=not args.no_figures, progress=progress)
    if sys.stderr.isatty():
        print(file=sys.stderr)
    for table in result["tables"]:
        print(table)
    print(f"wrote {', '.join(str(f) for f in result['files'])}")
    print(f"elapsed {result['elapsed_s']:.1f} s")
    return 0


def _add_observability(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "observability", help="rank test (15)-(17) along a simulated trajectory",
        description="Simulate a scenario and evaluate the local observability rank condition "
        "(15)-(17) of the model (14) with outputs y = [v, omega] along the trajectory: rank "
        "of dQ/dx, its singular values and condition number (raw and with scaled states).")
    p.add_argument("--scenario", type=Path, help="scenario YAML (default: the paper's)")
    p.add_argument("-n", "--points", type=int, default=200,
                   help="trajectory points to test (default: %(default)s)")
    p.set_defaults(func=_cmd_observability)


def _cmd_observability(args: argparse.Namespace) -> int:
    import dataclasses

    from tirevs.paper.observability import observability_along
    from tirevs.sim import PAPER_SCENARIO, load_scenario, simulate

    sc = load_scenario(args.scenario or PAPER_SCENARIO)
    if args.points < 1:
        raise TirevsError("--points must be >= 1")
    period = max(sc.measurement.period_s, sc.duration_s / max(args.points, 1) / 10)
    period = sc.step_s * max(1, round(period / sc.step_s))
    sc = dataclasses.replace(sc, measurement=dataclasses.replace(sc.measurement,
                                                                 period_s=period))
    report = observability_along(simulate(sc), sc.plant_params(), n_points=args.points,
                                 t_ambient_degc=sc.ambient_temperature_degc)
    print(report.format_table())
    return 0


def _add_bus_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("-i", "--interface", help="python-can interface (overrides the config's "
                   "bus.interface), e.g. socketcan, virtual")
    p.add_argument("-c", "--channel", help="channel (overrides bus.channel), e.g. vcan0, can0")
    p.add_argument("-b", "--bitrate", type=int, help="bitrate (overrides bus.bitrate)")


def _load_config(path: Path, args: argparse.Namespace):
    from tirevs.config import load_service_config

    cfg = load_service_config(path)
    return cfg.with_bus(getattr(args, "interface", None), getattr(args, "channel", None),
                        getattr(args, "bitrate", None))


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate", help="simulate the truck and emit its J1939 traffic",
        description="Run the plant (the paper's model for every monitored wheel, one vehicle "
        "speed) through SCENARIO and emit the input messages (HRW, EBC2, CCVS1, VDS, EEC1, "
        "ETC2) at their J1939 rates, quantised by the DBC, with unrelated traffic beside "
        "them: onto a python-can bus (the config's, or -i/-c), or with --log into a candump "
        "-L file (then no bus is opened unless -i is given). Ground truth goes to --truth.")
    p.add_argument("config", type=Path, help="service configuration YAML")
    p.add_argument("scenario", type=Path, help="scenario YAML (e.g. configs/scenarios/paper-bus.yaml)")
    _add_bus_args(p)
    p.add_argument("--log", type=Path, help="write a candump -L log instead of (or, with "
                   "-i, beside) sending")
    p.add_argument("--truth", type=Path, help="write the ground truth to this CSV (time "
                   "stamped on the --log's clock, columns named as replay's estimates CSV)")
    p.add_argument("--realtime", action="store_true",
                   help="pace the frames in real time (default: as fast as possible)")
    p.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    p.add_argument("--seed", type=int, help="override the noise seed")
    p.add_argument("--no-background", action="store_true",
                   help="emit only the input messages, no unrelated traffic")
    p.add_argument("--log-channel", default="can0",
                   help="interface name written in the log lines (default: %(default)s)")
    p.set_defaults(func=_cmd_simulate)


def _cmd_simulate(args: argparse.Namespace) -> int:
    import dataclasses
    import threading

    from tirevs.sim import load_scenario, run_simulation

    cfg = _load_config(args.config, args)
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        if args.duration <= 0:
            raise TirevsError("--duration must be > 0")
        sc = dataclasses.replace(sc, duration_s=args.duration)
    bus = None
    if args.log is None or args.interface:
        from tirevs.daemon.bus import open_bus

        bus = open_bus(cfg.bus)
    stop = threading.Event()
    tty = sys.stderr.isatty()

    def progress(t: float, total: float) -> None:
        if tty:
            print(f"\rsimulated {t:8.1f} / {total:.0f} s", end="", file=sys.stderr, flush=True)

    try:
        summary = run_simulation(cfg, sc, bus=bus, log_path=args.log, truth_path=args.truth,
                                 realtime=args.realtime, stop_event=stop, progress=progress,
                                 seed=args.seed, background=not args.no_background,
                                 channel=args.log_channel, scenario_dir=args.scenario.parent)
    except KeyboardInterrupt:
        stop.set()
        return 130
    finally:
        if bus is not None:
            bus.shutdown()
    if tty:
        print(file=sys.stderr)
    print(f"simulated {summary.simulated_s:.1f} s in {summary.wall_s:.1f} s: {summary.frames} "
          f"frames ({summary.frames_per_s:,.0f} frames/s), sent {summary.sent}, "
          f"send errors {summary.send_errors}, written {summary.written}")
    for pgn, n in sorted(summary.frames_per_pgn.items()):
        print(f"  PGN {pgn:5d} (0x{pgn:04X}): {n} frames")
    if summary.log_path:
        print(f"log: {summary.log_path}")
    if summary.truth_path:
        print(f"truth: {summary.truth_path} ({summary.truth_rows} rows)")
    return 0


def _add_run(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "run", help="run the daemon on a CAN bus",
        description="Read the J1939 inputs from the bus (kernel filters on the input PGNs), "
        "estimate every monitored tire on each frame, and publish TIRE1/TIRE2 per wheel every "
        "10 s and on a warning change, and TIREVS_EST at the configured rate. Stops cleanly "
        "on SIGINT or SIGTERM (exit 0); SIGHUP reloads the configuration file (the warning "
        "thresholds, output rates, health and checkpoint periods; it logs what needs a "
        "restart). A health line is logged periodically (-v to see it).")
    p.add_argument("config", type=Path, help="service configuration YAML")
    _add_bus_args(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=_cmd_run)


def _cmd_run(args: argparse.Namespace) -> int:
    from tirevs.daemon.run import run_service

    if args.verbose == 0:
        logging.getLogger("tirevs").setLevel(logging.INFO)
    cfg = _load_config(args.config, args)
    return run_service(cfg, duration_s=args.duration)


#: the package's own configs (shipped in the wheel: tirevs.resources)
DEFAULT_CONFIG = CONFIG_DIR / "paper-truck-virtual.yaml"
DEFAULT_SCENARIO = CONFIG_DIR / "scenarios" / "paper-bus.yaml"


def _add_demo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "demo", help="simulator and daemon together on the virtual bus, with a live table",
        description="Run the bus simulator and the daemon in one process on python-can's "
        "virtual bus with the paper's scenario (20 % pressure drop from 90 s to 100 s), and "
        "print a live table of each wheel's published estimate against the truth, with the "
        "under-inflation warning.")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="service configuration (default: %(default)s)")
    p.add_argument("--scenario", type=Path, default=DEFAULT_SCENARIO,
                   help="scenario (default: %(default)s)")
    p.add_argument("--speed", type=float, default=10.0,
                   help="simulated seconds per second of wall time (default: %(default)s)")
    p.add_argument("--duration", type=float, help="override the scenario's duration [s]")
    p.set_defaults(func=_cmd_demo)


class _EventHandler(logging.Handler):
    """Log records into the demo's event lines (shown below its live table)."""

    def __init__(self, events) -> None:
        super().__init__()
        self.events = events

    def emit(self, record: logging.LogRecord) -> None:
        try:
            self.events.append(self.format(record))
        except Exception:  # noqa: BLE001 - logging's own rule: never raise from a handler
            self.handleError(record)


def _cmd_demo(args: argparse.Namespace) -> int:
    import dataclasses

    from tirevs.sim import load_scenario
    from tirevs.sim.demo import LEVEL_NAMES, EventLines, run_demo

    if args.speed <= 0:
        raise TirevsError("--speed must be > 0")
    cfg = _load_config(args.config, args)
    sc = load_scenario(args.scenario)
    if args.duration is not None:
        sc = dataclasses.replace(sc, duration_s=args.duration)
    print(f"tirevs demo: {sc.name}, {sc.duration_s:g} s simulated at {args.speed:g}x on the "
          f"virtual bus; estimates decoded from the daemon's own frames")
    if not sys.stdout.isatty():
        res = run_demo(cfg, sc, speed=args.speed, out=sys.stdout)
    else:
        # the table is redrawn in place: the log goes to a region below it, not the terminal
        events = EventLines()
        root = logging.getLogger()
        saved = root.handlers[:]
        handler = _EventHandler(events)
        handler.setFormatter(logging.Formatter("%(levelname)s %(name)s: %(message)s"))
        root.handlers = [handler]
        try:
            res = run_demo(cfg, sc, speed=args.speed, out=sys.stdout, events=events)
        finally:
            root.handlers = saved
    print(f"\nsimulated {res.simulated_s:.1f} s in {res.wall_s:.1f} s; "
          f"{res.frames_received} frames published by the daemon")
    for name, changes in res.warnings.items():
        text = ", ".join(f"{LEVEL_NAMES.get(lvl, lvl)} at {t:.1f} s" for t, lvl in changes)
        print(f"  {name}: warning {text or 'never changed'}")
    for name, err in res.final_errors.items():
        print(f"  {name}: final error pressure {err['pressure_pct']:+.2f} %, radius "
              f"{err['radius_pct']:+.3f} %, temperature {err['temperature_degc']:+.2f} degC")
    return 0


def _add_health(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "health", help="say whether the running daemon is healthy (exit 0) or not (exit 1)",
        description="Read the status file the daemon rewrites (service.status_file) and print "
        "one line: healthy (exit 0) when the file is fresh, the daemon's process is alive and "
        "running, it receives input frames, at least one wheel has a valid estimate and it "
        "has sent a frame recently; unhealthy (exit 1) with the reason otherwise. Meant for "
        "a Docker HEALTHCHECK or a monitoring script, run in the daemon's pid namespace.")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("config", nargs="?", type=Path,
                       help="the daemon's configuration YAML (its service.status_file)")
    where.add_argument("--status-file", type=Path, help="the status file itself")
    p.add_argument("--max-age", type=float, help="oldest status, and longest time without a "
                   "frame sent, still healthy [s] (default: 5, or 3 status periods if longer)")
    p.set_defaults(func=_cmd_health)


def _cmd_health(args: argparse.Namespace) -> int:
    from tirevs.daemon.health import check_status_file, status_file_of

    if args.max_age is not None and not args.max_age > 0:
        raise TirevsError("--max-age must be > 0")
    path = args.status_file or status_file_of(args.config)
    verdict = check_status_file(path, max_age_s=args.max_age)
    print(verdict.line())
    return 0 if verdict.healthy else 1


def _add_replay(sub: argparse._SubParsersAction) -> None:
    from tirevs.logs import FORMATS

    p = sub.add_parser(
        "replay", help="run the estimators over recorded CAN logs",
        description="Replay CAN logs through the daemon's own per-frame path, offline and as "
        "fast as the CPU allows (deterministic, the frames' own time stamps), writing per log "
        "<stem>.estimates.csv (pandas-readable) and <stem>.tirevs.log (candump -L of the frames "
        "the daemon would have sent) and a summary; several logs run in parallel. With "
        "--realtime, play the logs onto the bus of -i/-c instead (canplayer's -g/-l/-s).",
        epilog="Exit status: 0 when every log held the configured inputs; 1 when one held none "
        "of them (its outputs are written with no estimate, and a warning says so), and on an "
        "error: an empty or unreadable log, a bad configuration, --realtime without -i "
        "(nothing is written then); 130 on Ctrl-C.")
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="CAN logs: candump -L, candump screen output (-ta/-tz/-td/-tA or none), "
                   ".asc, .blf, .trc, .csv, .mf4 (needs asammdf), any of them .gz")
    p.add_argument("--config", type=Path, default=DEFAULT_CONFIG,
                   help="service configuration (default: %(default)s)")
    p.add_argument("-o", "--out", default="replay-out",
                   help="output folder: <stem>.estimates.csv and <stem>.tirevs.log per log")
    p.add_argument("--format", choices=FORMATS,
                   help="log format, instead of detecting it per file")
    p.add_argument("--strict", action="store_true", help="stop at the first malformed line")
    p.add_argument("--merge-inputs", action="store_true",
                   help="write the log's own frames into <stem>.tirevs.log too, in time order")
    p.add_argument("-j", "--jobs", type=int,
                   help="worker processes for several logs (default: one per core)")
    p.add_argument("--plot", metavar="FILE.png",
                   help="estimates against time per wheel, warnings marked (needs matplotlib)")
    p.add_argument("--truth", metavar="FILE.csv", help="ground truth for the plot (the "
                   "simulator's CSV: timestamp, tire_location, pressure_kpa, ..., on the "
                   "log's clock, so it joins the estimates CSV on tire_location, timestamp)")
    p.add_argument("--realtime", action="store_true",
                   help="play the logs onto the bus of -i/-c with their original timing")
    p.add_argument("-i", "--interface", help="--realtime: python-can interface")
    p.add_argument("-c", "--channel", help="--realtime: channel")
    p.add_argument("-g", "--gap", type=float, metavar="MS",
                   help="--realtime: ignore time stamps, one frame every MS ms")
    p.add_argument("-l", "--loop", default="1", metavar="N",
                   help="--realtime: N passes, 'i' for ever (default: %(default)s)")
    p.add_argument("-s", "--skip", type=float, metavar="S",
                   help="--realtime: skip gaps longer than S seconds")
    p.set_defaults(func=_cmd_replay)


def _cmd_replay(args: argparse.Namespace) -> int:
    from tirevs.replay import main_replay

    return main_replay(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tirevs",
        description="Virtual tire sensor for heavy-duty vehicles: estimates each tire's "
        "inflation pressure, temperature, effective rolling radius and rolling resistance "
        "coefficient from J1939 wheel speed, vehicle speed and torque.")
    parser.add_argument("--version", action="version", version=f"tirevs {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    parser.add_argument("-v", "--verbose", action="count", default=0,
                        help="more log output (-vv for debug)")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_reproduce(sub)
    _add_observability(sub)
    _add_simulate(sub)
    _add_run(sub)
    _add_demo(sub)
    _add_replay(sub)
    _add_health(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    level = logging.WARNING - 10 * min(args.verbose, 2)
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if not getattr(args, "func", None):
        parser.print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        return 130
    except (TirevsError, OSError) as exc:
        if args.debug:
            raise
        print(f"tirevs: error: {exc}", file=sys.stderr)
        return 1


def console_main() -> None:
    """Entry point of the ``tirevs`` console script."""
    sys.exit(main())
