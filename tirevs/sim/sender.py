"""Sending simulated frames on a python-can bus: as fast as it takes them or at their own pace,
until a stop event, send errors counted and their warnings rate-limited."""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Final, TypeAlias

import can

from tirevs.ratelimit import RateLimitedLog

log = logging.getLogger(__name__)

Frame: TypeAlias = tuple[float, int, bytes]
"""One frame: ``(t_s, arbitration_id, data)``, a 29-bit identifier and its data bytes."""

_ERROR_BACKOFF_S: Final = 0.001
_WARN_INTERVAL_S: Final = 5.0


@dataclass(frozen=True, slots=True)
class SendStats:
    """What :func:`send_to_bus` did: frames sent, send errors counted, whether it was stopped."""

    sent: int = 0
    errors: int = 0
    stopped: bool = False


class Playout:
    """Lets frames through until the stop event: at once, or (``realtime``) each when its
    time has come on the wall clock, counted from the first frame, sleeping on the stop event
    (never busy-waiting). ``stopped`` tells whether the stop event ended it."""

    def __init__(self, stop_event: threading.Event, realtime: bool,
                 clock: Callable[[], float]) -> None:
        self._stop = stop_event
        self._realtime = realtime
        self._clock = clock
        self._origin: tuple[float, float] | None = None  # (t_s, wall clock) of the first frame
        self.stopped = False

    def _due(self, t_s: float) -> bool:
        """Wait for ``t_s``; False if stopped first."""
        if not self._realtime:
            return not self._stop.is_set()
        now = self._clock()
        if self._origin is None:
            self._origin = (t_s, now)
        delay = (t_s - self._origin[0]) - (now - self._origin[1])
        if delay > 0.0:
            return not self._stop.wait(delay)
        return not self._stop.is_set()

    def __call__(self, frames: Iterable[Frame]) -> Iterator[Frame]:
        for frame in frames:
            if not self._due(frame[0]):
                self.stopped = True
                return
            yield frame


class Sender:
    """Sends frames, counting ``can.CanError`` and logging it at most every few seconds."""

    def __init__(self, bus: can.BusABC, stop_event: threading.Event,
                 clock: Callable[[], float], send_timeout_s: float) -> None:
        self._bus = bus
        self._stop = stop_event
        self._clock = clock
        self._timeout = send_timeout_s
        self._warn = RateLimitedLog(log, logging.WARNING, _WARN_INTERVAL_S)
        self.sent = 0
        self.errors = 0

    def send(self, t_s: float, arbitration_id: int, data: bytes) -> None:
        msg = can.Message(timestamp=t_s, arbitration_id=arbitration_id, is_extended_id=True,
                          data=data)
        try:
            self._bus.send(msg, timeout=self._timeout)
        except can.CanError as exc:
            self.errors += 1
            self._warn(self._clock(), "send of %08X at t = %.3f s failed: %s", arbitration_id,
                       t_s, exc)
            # a full queue or a bus without listeners: give it a moment rather than spin
            self._stop.wait(_ERROR_BACKOFF_S)
        else:
            self.sent += 1


def send_to_bus(frames: Iterable[Frame], bus: can.BusABC, realtime: bool = False,
                stop_event: threading.Event | None = None, *,
                clock: Callable[[], float] = time.monotonic,
                send_timeout_s: float = 0.1) -> SendStats:
    """Send frames on a python-can bus, as fast as possible or at their own pace.

    Parameters
    ----------
    frames : iterable of (t_s, arbitration_id, data)
        For example :meth:`tirevs.sim.traffic.BusSimulator.frames`.
    bus : can.BusABC
        An open bus; it is not shut down here.
    realtime : bool
        Send each frame when its ``t_s`` has come, counted from the first frame, by waiting on
        ``stop_event`` (never busy-waiting); otherwise as fast as the bus takes them.
    stop_event : threading.Event, optional
        Set it (from a signal handler, another thread) to stop early.
    clock : callable
        Monotonic clock [s] (tests pass their own).
    send_timeout_s : float
        Timeout of each ``bus.send``.

    Returns
    -------
    SendStats
        Frames sent, ``can.CanError`` counted (never raised), whether stopped.
    """
    stop = stop_event if stop_event is not None else threading.Event()
    playout = Playout(stop, realtime, clock)
    sender = Sender(bus, stop, clock, send_timeout_s)
    for t_s, arbitration_id, data in playout(frames):
        sender.send(t_s, arbitration_id, data)
    return SendStats(sender.sent, sender.errors, playout.stopped)
