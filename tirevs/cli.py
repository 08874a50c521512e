"""The ``tirevs`` command line: one console script with subcommands.

Errors are printed as one line ``tirevs: error: ...``; ``--debug`` shows the traceback.
This is the only module that parses argv, prints or configures logging.
"""

from __future__ import annotations

import argparse
import logging
import os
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
    """python-can's bus arguments, with the flags of ``can.cli.add_bus_arguments`` (those of
    ``python -m can.logger``), over the config's ``bus`` section, over python-can's own
    configuration (README, "Configuration"). Declared here rather than with can.cli, which
    imports python-can and its interface table (0.1 s) for every command, ``--help`` and
    ``tirevs health`` included; python-can converts the values (:func:`_bus_overrides`)."""
    g = p.add_argument_group(
        "bus arguments (python-can's; they override the config's bus section, which "
        "overrides CAN_INTERFACE, CAN_CHANNEL, CAN_BITRATE and python-can's config files "
        "such as ~/.canrc; with no interface anywhere, python-can's virtual bus)")
    g.add_argument("-c", "--channel", help="channel, e.g. can0, vcan0")
    g.add_argument("-i", "--interface", help="python-can interface, e.g. socketcan, "
                   "virtual, pcan, kvaser")
    g.add_argument("-b", "--bitrate", type=int, help="bitrate [bit/s]")
    g.add_argument("--fd", action="store_true", default=None, help="CAN FD")
    g.add_argument("--data-bitrate", type=int, help="CAN FD data phase bitrate [bit/s]")
    g.add_argument("--timing", nargs="+", metavar="KEY=VALUE",
                   help="bit timing, e.g. f_clock=8000000 brp=1 tseg1=5 tseg2=2 sjw=2 "
                   "nof_samples=1 (the fields of python-can's BitTiming or BitTimingFd)")
    g.add_argument("--bus-kwargs", nargs="+", metavar="KEY=VALUE",
                   help="more keyword arguments of the interface's bus class, e.g. "
                   "receive_own_messages=False")


def _key_values(option: str, items: Sequence[str] | None) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items or ():
        key, sep, value = item.partition("=")
        if not sep or not key.isidentifier():
            raise TirevsError(f"{option}: expected KEY=VALUE, got {item!r}")
        out[key] = value
    return out


def _bus_overrides(args: argparse.Namespace) -> dict:
    """``--fd``, ``--data-bitrate``, ``--timing`` and ``--bus-kwargs`` as ``can.Bus``
    keywords; strings stay strings: python-can's ``load_config`` casts them and makes the
    timing keys a ``BitTiming``, as for its own config files."""
    out: dict = {}
    if getattr(args, "fd", None):
        out["fd"] = True
    if getattr(args, "data_bitrate", None) is not None:
        out["data_bitrate"] = args.data_bitrate
    out.update(_key_values("--timing", getattr(args, "timing", None)))
    out.update(_key_values("--bus-kwargs", getattr(args, "bus_kwargs", None)))
    return out


def _load_config(path: Path, args: argparse.Namespace):
    from tirevs.config import load_service_config

    cfg = load_service_config(path)
    cfg = cfg.with_bus(getattr(args, "interface", None), getattr(args, "channel", None),
                       getattr(args, "bitrate", None), _bus_overrides(args))
    if getattr(args, "timing", None):
        from tirevs.daemon.bus import resolve_bus

        if "timing" not in resolve_bus(cfg.bus).kwargs:
            raise TirevsError("--timing: incomplete bit timing: give f_clock, brp, tseg1, "
                              "tseg2, sjw and nof_samples (CAN FD: f_clock and nom_brp, "
                              "nom_tseg1, nom_tseg2, nom_sjw, data_brp, data_tseg1, "
                              "data_tseg2, data_sjw)")
    return cfg


def _add_simulate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "simulate", help="simulate the truck and emit its J1939 traffic",
        description="Run the plant (the paper's model for every monitored wheel, one vehicle "
        "speed) through SCENARIO and emit the input messages (HRW, EBC2, CCVS1, VDS, EEC1, "
        "ETC2) at their J1939 rates, quantised by the DBC, with unrelated traffic beside "
        "them: onto a python-can bus (the config's, or -i/-c), or with --log into a candump "
        "-L file (then no bus is opened unless -i is given). Ground truth goes to --truth. "
        "A scenario that names a truck file (vehicle: configs/trucks/...), or --vehicle, "
        "simulates every tire of that truck instead (steer, drive, trailer; free-rolling and "
        "dual wheel ends; CCVS1 from wheel speeds; the trailer's speeds through a gateway), "
        "the config giving only the bus and the DBC files; its truth CSV has a row per tire.")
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
    p.add_argument("--vehicle", type=Path,
                   help="truck file (configs/trucks/) to simulate, instead of the scenario's")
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
    if args.vehicle is not None:
        sc = dataclasses.replace(sc, vehicle=str(args.vehicle.resolve()))
    bus = None
    if args.log is None or getattr(args, "interface", None):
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
        "restart). Logs at INFO by default: the start, a health line every "
        "service.health_period_s and the warnings (-q: warnings and errors only, -v: debug). "
        "Under systemd it writes journald's priority prefixes and speaks sd_notify (READY, "
        "WATCHDOG, STOPPING).")
    p.add_argument("config", type=Path, help="service configuration YAML")
    _add_bus_args(p)
    p.add_argument("--duration", type=float, help="stop after this many seconds")
    p.set_defaults(func=_cmd_run, default_log_level=logging.INFO)


def _cmd_run(args: argparse.Namespace) -> int:
    from tirevs.daemon.run import run_service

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
    from tirevs.sim.demo import EventLines, run_demo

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
    print()
    print("\n".join(res.summary_lines()))
    return 0


def _add_health(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "health", help="say whether the running daemon is healthy (exit 0) or not (exit 1)",
        description="Read the status file the daemon rewrites (service.status_file) and print "
        "one line: healthy (exit 0) when the file is fresh, the daemon's process is alive and "
        "running, it receives input frames, at least one wheel has a valid estimate and it "
        "has sent a frame recently; unhealthy (exit 1) with the reason otherwise. Meant for "
        "a Docker HEALTHCHECK or a monitoring script, run in the daemon's pid namespace. "
        "Below the verdict, the calibration: per wheel learning (how far) or calibrated "
        "(its reference pressure and since when), and the resets accepted and refused.")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("config", nargs="?", type=Path,
                       help="the daemon's configuration YAML (its service.status_file)")
    where.add_argument("--status-file", type=Path, help="the status file itself")
    p.add_argument("--max-age", type=float, help="oldest status, and longest time without a "
                   "frame sent, still healthy [s] (default: 5, or 3 status periods if longer)")
    p.set_defaults(func=_cmd_health)


def _cmd_health(args: argparse.Namespace) -> int:
    from tirevs.daemon.health import health_report, status_file_of

    if args.max_age is not None and not args.max_age > 0:
        raise TirevsError("--max-age must be > 0")
    verdict, lines = health_report(args.status_file or status_file_of(args.config),
                                   max_age_s=args.max_age)
    print("\n".join([verdict.line(), *lines]))
    return 0 if verdict.healthy else 1


def _add_calibrate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "calibrate", help="reset the running daemon's calibration (tires just inflated)",
        description="Ask the running daemon (through its service.status_file's folder) to "
        "reset its calibration once the tires are at their cold reference pressure: every "
        "wheel learns again. Refused during an under-inflation warning (the low pressure "
        "would become the reference and hide the leak) unless --force; no source address "
        "or standstill needed, unlike the bus's TPRS. Exit 0 accepted, 1 refused (and "
        "why), 2 no daemon answering or bad input.")
    where = p.add_mutually_exclusive_group(required=True)
    where.add_argument("config", nargs="?", type=Path, help="the daemon's configuration YAML")
    where.add_argument("--status-file", type=Path, help="the daemon's status file itself")
    p.add_argument("--force", action="store_true", help="reset even during a warning (only "
                   "once the tire that warned is checked and inflated)")
    p.add_argument("--reference", action="append", metavar="LOCATION=KPA", help="new cold "
                   "reference of a tire location (SPN 929), e.g. 0x10=820; repeatable")
    p.add_argument("--timeout", type=float, help="wait at most this long for the answer [s] "
                   "(default: 3 status periods + 2 s)")
    p.set_defaults(func=_cmd_calibrate)


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from tirevs.daemon.control import main_calibrate
    return main_calibrate(args)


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


def _add_verbosity(p: argparse.ArgumentParser, dest_prefix: str = "") -> None:
    """``-v``/``-q``, before the command (``dest_prefix`` empty) or after it: both count."""
    p.add_argument("-v", "--verbose", action="count", dest=f"{dest_prefix}verbose",
                   default=argparse.SUPPRESS if dest_prefix else 0,
                   help="more log output: INFO, -vv DEBUG (tirevs run logs INFO already: "
                   "-v gives DEBUG)")
    p.add_argument("-q", "--quiet", action="count", dest=f"{dest_prefix}quiet",
                   default=argparse.SUPPRESS if dest_prefix else 0,
                   help="less log output: errors only (tirevs run: -q warnings and errors, "
                   "-qq errors)")


def _log_level(args: argparse.Namespace) -> int:
    """The level of the tirevs loggers: the command's default (WARNING; INFO for ``run``),
    10 lower per ``-v`` and 10 higher per ``-q``, wherever they are on the line."""
    steps = (getattr(args, "quiet", 0) + getattr(args, "sub_quiet", 0)
             - getattr(args, "verbose", 0) - getattr(args, "sub_verbose", 0))
    base = getattr(args, "default_log_level", logging.WARNING)
    return min(max(base + 10 * steps, logging.DEBUG), logging.CRITICAL)


def _configure_logging(args: argparse.Namespace) -> None:
    """Log to stderr, with journald's priority prefixes and no time stamp when stderr is
    the journal (``JOURNAL_STREAM``); other libraries' records below WARNING only with -v.

    Like ``logging.basicConfig``, it does nothing if the root logger has handlers already
    (an embedding program's, or pytest's).
    """
    level = _log_level(args)
    verbose = getattr(args, "verbose", 0) + getattr(args, "sub_verbose", 0)
    handler = logging.StreamHandler(sys.stderr)
    formatter = None
    if os.environ.get("JOURNAL_STREAM"):
        from tirevs.daemon.systemd import JournalFormatter, stderr_is_journal

        if stderr_is_journal(sys.stderr):
            formatter = JournalFormatter()
            logging.captureWarnings(True)  # Python's warnings too get their priority
    handler.setFormatter(formatter or logging.Formatter(
        "%(asctime)s %(levelname)s %(name)s: %(message)s"))
    if not verbose:
        handler.addFilter(lambda r: r.levelno >= logging.WARNING
                          or r.name == "tirevs" or r.name.startswith("tirevs."))
    logging.basicConfig(level=level, handlers=[handler])
def _add_fleet(sub: argparse._SubParsersAction) -> None:
    from tirevs.logs import FORMATS

    p = sub.add_parser(
        "fleet", help="replay a fleet's logs on a Dask cluster into one Parquet dataset",
        description="Replay every log as one task on a Dask cluster (a local one, one worker "
        "per core, unless --scheduler or Dask's configuration names one), each through the "
        "same replay as 'tirevs replay', into one Parquet dataset partitioned by truck and "
        "day (OUT/estimates, warnings, inputs, tires, summaries) and a fleet report "
        "(OUT/fleet-report.txt). A log that fails is reported and the others go on; logs "
        "done before (same content, same configuration) are skipped. Needs the 'fleet' "
        "extra (dask[distributed], pyarrow). Logs, configurations and OUT must be visible "
        "to every worker under the same paths.")
    p.add_argument("config", type=Path, metavar="CONFIG",
                   help="a service configuration for every truck, or a fleet file (YAML with "
                   "a 'fleet' key: config, pattern like '{truck}_{day}.log*', trucks: id -> "
                   "config, folders: folder -> config)")
    p.add_argument("logs", nargs="+", metavar="LOG",
                   help="logs, or folders searched for logs (as 'tirevs replay' reads); "
                   "names '<truck>_<YYYY-MM-DD>.<ext>' give truck and day")
    p.add_argument("-o", "--out", default="fleet-out", help="dataset folder "
                   "(default: %(default)s)")
    p.add_argument("--scheduler", metavar="ADDRESS",
                   help="a running Dask scheduler, e.g. tcp://10.0.0.5:8786 (default: Dask's "
                   "'scheduler-address' configuration or DASK_SCHEDULER_ADDRESS, else a "
                   "local cluster)")
    p.add_argument("-w", "--workers", type=int,
                   help="worker processes of the local cluster (default: one per core)")
    p.add_argument("--dashboard", default=":8787", metavar="[HOST]:PORT",
                   help="where the local cluster serves its dashboard (needs bokeh; ':0' for "
                   "any free port, '' for none; default: %(default)s)")
    p.add_argument("--format", choices=FORMATS, help="log format, instead of detecting it")
    p.add_argument("--strict", action="store_true",
                   help="a malformed line fails its log's task")
    p.add_argument("--force", action="store_true", help="replay logs done before too")
    p.set_defaults(func=_cmd_fleet)


def _cmd_fleet(args: argparse.Namespace) -> int:
    import os

    # Dask's own logging (its processes read it from the environment when they start):
    # task failures are in the report; -v shows Dask's warnings, -vv its progress
    os.environ.setdefault("DASK_LOGGING__DISTRIBUTED",
                          ("critical", "warning", "info")[min(args.verbose, 2)])
    from tirevs.fleet.command import main_fleet

    return main_fleet(args)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="tirevs",
        description="Virtual tire sensor for heavy-duty vehicles: estimates each tire's "
        "inflation pressure, temperature, effective rolling radius and rolling resistance "
        "coefficient from J1939 wheel speed, vehicle speed and torque.")
    parser.add_argument("--version", action="version", version=f"tirevs {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    _add_verbosity(parser)
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    _add_reproduce(sub)
    _add_observability(sub)
    _add_simulate(sub)
    _add_run(sub)
    _add_demo(sub)
    _add_replay(sub)
    _add_fleet(sub)
    _add_health(sub)
    _add_calibrate(sub)
    for command in sub.choices.values():
        _add_verbosity(command, dest_prefix="sub_")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit code."""
    parser = build_parser()
    args = parser.parse_args(argv)
    _configure_logging(args)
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
