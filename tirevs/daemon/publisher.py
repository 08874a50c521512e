"""The send side of the daemon: the bounded send queue and the publisher thread.

The observer queues the frames the engine made (:meth:`Publisher.send_later`, overflow
counted); the publisher thread sends them with ``bus.send``. A failed send is counted,
logged rate-limited and retried with an exponential back-off that grows with the failures
in a row, across frames; a frame whose time has passed when its turn comes is dropped and
counted rather than sent late. Only the publisher waits for the bus.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable, Sequence
from typing import Any

import can

from tirevs.daemon.tuning import (
    DAEMON_LOGGER,
    JOIN_TIMEOUT_S,
    LOG_PERIOD_S,
    SEND_BACKOFF_S,
    SEND_MAX_AGE_S,
    SEND_QUEUE_SIZE,
    SEND_RETRIES,
    SEND_TIMEOUT_S,
)
from tirevs.engine.engine import OutFrame
from tirevs.ratelimit import RateLimitedLog

__all__ = ["Publisher"]

log = logging.getLogger(DAEMON_LOGGER)

_STOP = object()  # sentinel that wakes the publisher blocked on its queue


class Publisher:
    """The send queue and the publisher thread that empties it onto the bus.

    Parameters
    ----------
    clock : callable
        Monotonic clock [s]: a frame's age in the queue, the time of the last frame sent.
    stop : threading.Event
        The service's stop event: while it is set a failed send is not retried.
    bus : callable
        The bus in use (it may be reopened meanwhile).
    tire_period_s : callable
        The TIRE1/TIRE2 period [s] now (``output.tire_period_s``, which a reload changes):
        how old such a frame may be and still be sent.
    on_crash : callable
        Called with a description when the thread fails on a bug.

    Notes
    -----
    :meth:`send_later` runs on the observer thread and writes only ``queue_full``; the
    other counters are written by the publisher thread only; any thread reads them.
    """

    def __init__(self, clock: Callable[[], float], stop: threading.Event,
                 bus: Callable[[], can.BusABC], tire_period_s: Callable[[], float],
                 on_crash: Callable[[str], None]) -> None:
        self._clock = clock
        self._stop = stop
        self._bus = bus
        self._tire_period_s = tire_period_s
        self._on_crash = on_crash
        self._tx: queue.Queue = queue.Queue(maxsize=SEND_QUEUE_SIZE)
        self.thread: threading.Thread | None = None
        self.queue_full = 0  #: frames not queued: the send queue was full (observer thread)
        self._log_tx_drop = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        self.sent = 0
        self.errors = 0  #: failed attempts
        self.retries = 0  #: attempts after a failed one
        self.failed = 0  #: frames given up after SEND_RETRIES retries
        self.expired = 0  #: frames dropped as too old to be worth sending
        self.skipped = 0  #: frames not tried once a failure came while stopping
        self.last_error: str | None = None
        self.sent_mono: float | None = None  #: clock() at the last frame sent

    def start(self, name: str) -> None:
        """Start the publisher thread."""
        self.thread = threading.Thread(target=self._run, daemon=True, name=name)
        self.thread.start()

    def send_later(self, frames: Sequence[OutFrame]) -> None:
        """Queue frames for the publisher (observer thread; never blocks)."""
        put = self._tx.put_nowait
        queued = self._clock()  # the publisher drops what waited too long
        for f in frames:
            try:
                put((queued, f))
            except queue.Full:
                self.queue_full += 1
                self._log_tx_drop(self._clock(), "send queue full: frame not sent, %d so far",
                                  self.queue_full)

    def close(self) -> None:
        """After the last frames: wake the publisher with the sentinel and join it."""
        thread = self.thread
        assert thread is not None
        # put the sentinel while the thread is there to make room in the bounded queue
        while True:
            try:
                self._tx.put(_STOP, True, 0.1)
                break
            except queue.Full:
                if not thread.is_alive():
                    break
        thread.join(JOIN_TIMEOUT_S)
        if thread.is_alive():
            log.error("publisher thread did not stop within %.0f s", JOIN_TIMEOUT_S)

    def health(self) -> dict[str, Any]:
        """The send counters of :meth:`Service.health` (any thread)."""
        sent_mono = self.sent_mono
        return {"frames_sent": self.sent, "send_errors": self.errors,
                "send_retries": self.retries, "send_failures": self.failed,
                "send_expired": self.expired,
                "send_drops": self.queue_full + self.skipped + self.failed + self.expired,
                "last_send_error": self.last_error,
                "last_sent_age_s": None if sent_mono is None else self._clock() - sent_mono}

    def _run(self) -> None:
        try:
            self._loop()
        except Exception as exc:  # a bug: stop the service loudly
            log.exception("publisher thread failed; stopping")
            self._on_crash(f"publisher: {type(exc).__name__}: {exc}")

    def _loop(self) -> None:
        get = self._tx.get
        clock = self._clock
        stop = self._stop
        log_error = RateLimitedLog(log, logging.ERROR, LOG_PERIOD_S)
        log_drop = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        failures = 0  # failed attempts in a row, across frames: the back-off grows with it
        give_up = False  # after a failure once stopping: do not hold the shutdown up
        while True:
            item = get()
            if item is _STOP:
                return
            if give_up:
                self.skipped += 1
                continue
            queued, f = item
            max_age = self._max_age_s(f.kind)
            msg = can.Message(timestamp=f.t_s, arbitration_id=f.arbitration_id,
                              is_extended_id=True, data=f.data)
            retries = 0
            while True:
                if clock() - queued > max_age:
                    self.expired += 1
                    log_drop(clock(), "%s frame not sent: older than %g s when its turn came (%d "
                             "dropped so far; last send error: %s)", f.kind, max_age,
                             self.expired, self.last_error)
                    break
                try:
                    self._bus().send(msg, timeout=SEND_TIMEOUT_S)  # the bus may be reopened
                except (can.CanError, OSError) as exc:
                    failures += 1
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    log_error(clock(), "CAN send failed: %s (%d so far)", self.last_error,
                              self.errors)
                    if stop.is_set() or retries == SEND_RETRIES:
                        give_up = stop.is_set()
                        self.failed += 1
                        break
                    retries += 1
                    self.retries += 1
                    stop.wait(min(SEND_BACKOFF_S[0] * 2 ** (failures - 1), SEND_BACKOFF_S[1]))
                else:
                    failures = 0
                    self.sent += 1
                    self.sent_mono = clock()
                    break

    def _max_age_s(self, kind: str) -> float:
        """How old [s] a frame may be and still be worth sending."""
        if kind == "estimate":
            return SEND_MAX_AGE_S  # the next one is due a tenth of a second later
        if kind == "claim":
            return math.inf  # the address claim protocol needs every one of its frames
        return self._tire_period_s()  # TIRE1/TIRE2: news until the next one
