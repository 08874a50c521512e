"""Sending logs onto a python-can bus with their original timing, like can-utils'
``canplayer``: ``gap_ms`` ignores the time stamps and sends one frame every ``gap_ms``
(``-g`` with ``-t``), ``loop`` repeats (``-l``; ``math.inf`` for ever), ``skip_s`` skips gaps
longer than that (``-s``). The waits are waits on an Event, so a signal handler that sets
it stops playback at once."""

from __future__ import annotations

import dataclasses
import math
import os
import threading
import time
from collections.abc import Callable, Sequence
from typing import Any

from tirevs.errors import TirevsError
from tirevs.logs import open_log

__all__ = ["PlayStats", "parse_loop", "play"]


@dataclasses.dataclass
class PlayStats:
    """What :func:`play` did."""

    frames_sent: int = 0
    send_errors: int = 0
    error_frames_skipped: int = 0
    passes: int = 0
    stopped: bool = False
    malformed: int = 0


def parse_loop(text: str) -> float:
    """canplayer's ``-l`` value: a count, or ``i`` for ever (``math.inf``)."""
    if text.strip().lower() in ("i", "inf", "infinite"):
        return math.inf
    try:
        n = int(text)
    except ValueError:
        raise TirevsError(f"loop count {text!r}: expected a number or 'i'") from None
    if n < 1:
        raise TirevsError("loop count must be >= 1 (or 'i' for ever)")
    return float(n)


def play(log_paths: Sequence[str | os.PathLike], bus: Any, *, gap_ms: float | None = None,
         loop: float = 1, skip_s: float | None = None,
         stop_event: threading.Event | None = None, fmt: str | None = None,
         clock: Callable[[], float] = time.monotonic) -> PlayStats:
    """Send the frames of logs onto a bus with their original timing, like ``canplayer``.

    Parameters
    ----------
    log_paths : sequence of path
        Played one after the other, each pass from the first to the last.
    bus : can.BusABC
        Where to send.
    gap_ms : float, optional
        Ignore the time stamps and send one frame every ``gap_ms`` milliseconds
        (canplayer ``-t -g``).
    loop : float
        Passes over the logs (``-l``); ``math.inf`` for ever.
    skip_s : float, optional
        A gap of more than ``skip_s`` seconds between two frames is skipped (``-s``).
    stop_event : threading.Event, optional
        Set it (from a signal handler, say) to stop; the waits are waits on this event.
    fmt : str, optional
        Force the log format.
    clock : callable
        Monotonic clock [s] (for tests).

    Returns
    -------
    PlayStats
        Error frames cannot be sent and are counted as skipped; a send that fails
        (``can.CanError``, such as SocketCAN's ENOBUFS) is counted and the next frame sent.
    """
    import can

    stop = stop_event if stop_event is not None else threading.Event()
    stats = PlayStats()
    if loop < 1:
        raise TirevsError("loop must be >= 1 (math.inf for ever)")
    for p in log_paths:
        open_log(p, fmt)
    gap = gap_ms / 1000.0 if gap_ms is not None else None
    while stats.passes < loop and not stop.is_set():
        for p in log_paths:
            reader = open_log(p, fmt)
            start_wall = log_start = prev_t = math.nan  # the pass starts at its first frame
            for t, arb, data, ext, rtr, err, fd in reader:
                if err:
                    stats.error_frames_skipped += 1
                    continue
                if gap is not None:
                    if not math.isnan(prev_t) and stop.wait(gap):
                        break
                    prev_t = t
                else:
                    now = clock()
                    if math.isnan(start_wall):
                        start_wall, log_start = now, t
                    elif skip_s is not None and t - prev_t > skip_s:
                        # skip the pause: this frame goes out now, later ones keep its pace
                        log_start += t - prev_t
                    prev_t = t
                    delay = start_wall + (t - log_start) - now
                    if delay > 0.0005 and stop.wait(delay):
                        break
                if stop.is_set():
                    break
                msg = can.Message(arbitration_id=arb, data=data, is_extended_id=ext,
                                  is_remote_frame=rtr, is_fd=fd, dlc=len(data) if not rtr
                                  else 0, check=False)
                try:
                    bus.send(msg)
                    stats.frames_sent += 1
                except can.CanError:
                    stats.send_errors += 1
            stats.malformed += reader.malformed
            if stop.is_set():
                break
        stats.passes += 1
    stats.stopped = stop.is_set()
    return stats
