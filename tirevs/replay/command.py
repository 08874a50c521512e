"""``tirevs replay`` as the command line runs it: offline replay, or with ``--realtime``
playback onto a bus."""

from __future__ import annotations

import argparse
import sys
import threading
from typing import TextIO

from tirevs.config import ServiceConfig
from tirevs.errors import TirevsError
from tirevs.replay.playback import parse_loop, play
from tirevs.replay.progress import terminal_progress
from tirevs.replay.runner import exit_code, replay

__all__ = ["main_replay"]


def main_replay(args: argparse.Namespace, *, stdout: TextIO | None = None,
                stderr: TextIO | None = None) -> int:
    """``tirevs replay``: replay logs offline, or with ``args.realtime`` play them onto a bus.

    Reads ``args.logs`` and ``args.config`` and, when present, ``out`` (default
    ``replay-out``), ``format``, ``strict``, ``merge_inputs``, ``jobs``, ``plot``, ``truth``,
    ``realtime``, ``interface``, ``channel``, ``gap`` [ms], ``loop`` (a count or ``i``) and
    ``skip`` [s]. Writes the summaries to ``stdout`` and progress (on a terminal only) and
    warnings to ``stderr`` (default: ``sys.stdout`` and ``sys.stderr``, which the command
    line passes). Returns the exit code: :func:`exit_code` for a replay, 1 after send errors
    for a playback.
    """
    from tirevs.config import load_service_config

    out = stdout if stdout is not None else sys.stdout
    err = stderr if stderr is not None else sys.stderr
    opt = vars(args)
    config = load_service_config(args.config)
    if opt.get("realtime"):
        return _main_play(args, config, out)
    summaries = replay(config, args.logs, out_dir=opt.get("out") or "replay-out",
                       fmt=opt.get("format"), strict=bool(opt.get("strict")),
                       merge_inputs=bool(opt.get("merge_inputs")),
                       progress=terminal_progress(err), plot=opt.get("plot"),
                       truth=opt.get("truth"), jobs=opt.get("jobs"))
    for s in summaries:  # the warnings once, on stderr
        print(s.format_summary(warnings=False), file=out)
    for s in summaries:
        for w in s.warnings:
            print(f"tirevs: warning: {w}", file=err)
    return exit_code(summaries)


def _main_play(args: argparse.Namespace, config: ServiceConfig, out: TextIO) -> int:
    import signal

    from tirevs.daemon.bus import open_bus

    opt = vars(args)
    if not opt.get("interface"):
        # the config's bus is for the daemon; played onto its (default: in-process virtual)
        # bus the frames would reach no one
        raise TirevsError("replay --realtime needs the bus to play onto: -i IFACE -c CHANNEL "
                          "(e.g. -i socketcan -c vcan0)")
    cfg = config.with_bus(opt.get("interface"), opt.get("channel"))
    bus = open_bus(cfg.bus)
    stop = threading.Event()

    def handler(signum: int, frame: object) -> None:
        stop.set()

    # SIGTERM like SIGINT (can-utils); handlers can only be set from the main thread
    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)} \
        if threading.current_thread() is threading.main_thread() else {}
    try:
        loop = opt.get("loop")
        stats = play(args.logs, bus, gap_ms=opt.get("gap"),
                     loop=parse_loop(str(loop)) if loop is not None else 1.0,
                     skip_s=opt.get("skip"), stop_event=stop, fmt=opt.get("format"))
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        bus.shutdown()
    print(f"sent {stats.frames_sent} frames in {stats.passes} pass(es) on "
          f"{bus.channel_info}; {stats.send_errors} send errors, "
          f"{stats.error_frames_skipped} error frames skipped"
          + (", stopped" if stats.stopped else ""), file=out)
    return 0 if not stats.send_errors else 1
