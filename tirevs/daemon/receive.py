"""The receive side of the daemon: the bus, its Notifier and the listener that queues frames.

The Notifier (python-can, one thread per bus) calls :class:`QueueListener`, which copies each
frame into an immutable :class:`RxFrame` and puts it into the bounded receive queue without
ever blocking (a full queue drops the frame and counts it). :class:`Receiver` owns the bus and
the Notifier, and closes and reopens a bus the service opened once it keeps failing.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from typing import NamedTuple

import can

from tirevs.daemon.tuning import (
    BUS_REOPEN_AFTER_ERRORS,
    DAEMON_LOGGER,
    JOIN_TIMEOUT_S,
    LOG_PERIOD_S,
    NOTIFIER_TIMEOUT_S,
    RECV_BACKOFF_S,
    REOPEN_BACKOFF_S,
)
from tirevs.errors import TirevsError
from tirevs.ratelimit import RateLimitedLog

__all__ = ["QueueListener", "Receiver", "RxFrame"]

log = logging.getLogger(DAEMON_LOGGER)


class RxFrame(NamedTuple):
    """A received frame as it travels from the Notifier thread to the observer.

    A named tuple rather than a frozen dataclass: it is built once per frame on the Notifier
    thread, where a tuple costs a fraction of a dataclass, and it is just as immutable.
    """

    timestamp: float  #: bus time stamp [s] as python-can reports it
    arbitration_id: int
    data: bytes
    is_extended: bool
    is_remote: bool
    is_error: bool
    is_fd: bool
    rx_mono_s: float  #: the service clock (monotonic) [s] when the Notifier delivered it


class QueueListener(can.Listener):
    """The Notifier's only listener: copy the frame into the receive queue, never block.

    The counters are written by the Notifier thread only and read by others.

    ``on_error`` gets every exception of the Notifier thread (python-can passes it the
    errors of ``recv`` and of this listener alike). A bus error (:class:`can.CanError`,
    :class:`OSError`) is counted and backed off; after ``BUS_REOPEN_AFTER_ERRORS`` in a row it
    sets ``bus_failed`` (if given) for the observer to reopen the bus. Any other exception is
    a bug: ``on_fatal`` is called with its description, once. ``halt`` cuts a back-off short
    (set by the observer before it stops the Notifier).
    """

    def __init__(self, rx: queue.Queue, clock: Callable[[], float], *,
                 bus_failed: threading.Event | None = None,
                 on_fatal: Callable[[str], None] | None = None) -> None:
        self._put = rx.put_nowait
        self._clock = clock
        self.halt = threading.Event()
        self.bus_failed = bus_failed
        self._on_fatal = on_fatal
        self.frames = 0  #: frames received (accepted + dropped)
        self.dropped = 0  #: frames dropped because the receive queue was full
        self.errors = 0  #: exceptions the bus raised in recv
        self.last_error: str | None = None
        self.fatal: str | None = None  #: the first exception that was not a bus error
        self._consecutive_errors = 0
        self._log_drop = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        self._log_error = RateLimitedLog(log, logging.ERROR, LOG_PERIOD_S)

    def rearm(self) -> None:
        """Before a new Notifier starts on a reopened bus (observer thread, no Notifier)."""
        self._consecutive_errors = 0
        self.halt.clear()
        if self.bus_failed is not None:
            self.bus_failed.clear()

    def on_message_received(self, msg: can.Message) -> None:
        self.frames += 1
        self._consecutive_errors = 0
        try:
            self._put(RxFrame(msg.timestamp, msg.arbitration_id, bytes(msg.data),
                              msg.is_extended_id, msg.is_remote_frame, msg.is_error_frame,
                              msg.is_fd, self._clock()))
        except queue.Full:
            self.dropped += 1
            self._log_drop(self._clock(), "receive queue full (service.queue_size): frame "
                           "dropped, %d dropped so far", self.dropped)

    def on_error(self, exc: Exception) -> None:
        # returning normally tells the Notifier the error is handled, so its thread goes on;
        # raising would end that thread silently, hence the guard
        try:
            if isinstance(exc, (can.CanError, OSError)):
                self._bus_error(exc)
            else:
                self._internal_error(exc)
        except Exception:  # noqa: BLE001 - never let the receive thread die
            log.exception("error while handling a CAN receive error")
            self.halt.wait(RECV_BACKOFF_S[1])

    def _bus_error(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self._consecutive_errors += 1
        self._log_error(self._clock(), "CAN receive error: %s (%d so far)", self.last_error,
                        self.errors)
        if self._consecutive_errors == BUS_REOPEN_AFTER_ERRORS and self.bus_failed is not None:
            self.bus_failed.set()
        if self._consecutive_errors > 1:
            # the Notifier calls recv again at once: do not spin on a dead interface
            first, longest = RECV_BACKOFF_S
            backoff = min(first * 2 ** (self._consecutive_errors - 2), longest)
            self.halt.wait(backoff)

    def _internal_error(self, exc: Exception) -> None:
        if self.fatal is None:
            self.fatal = f"{type(exc).__name__}: {exc}"
            log.error("unexpected error in the CAN receive thread; stopping", exc_info=exc)
            if self._on_fatal is not None:
                self._on_fatal(f"receive thread: {self.fatal}")
        self.halt.wait(RECV_BACKOFF_S[1])  # until the observer stops the Notifier



class Receiver:
    """The bus, its Notifier and :class:`QueueListener`; reopens a failed bus it opened.

    Parameters
    ----------
    rx : queue.Queue
        The bounded receive queue the listener fills.
    clock : callable
        Monotonic clock [s].
    open_bus : callable
        Opens the configured bus (with the receive filters); raises :class:`TirevsError`.
    channel : str
        The configured channel, for the log.
    lock : threading.Lock
        The service's lifecycle lock, under which the Notifier is created and swapped:
        :meth:`listen` is called with it held, :meth:`stop` and the reopening take it.
    bus : can.BusABC, optional
        A bus the caller gave and keeps: never reopened nor shut down here.
    on_fatal : callable, optional
        Called with a description when the Notifier thread fails on a bug.
    """

    def __init__(self, rx: queue.Queue, clock: Callable[[], float],
                 open_bus: Callable[[], can.BusABC], channel: str, lock: threading.Lock, *,
                 bus: can.BusABC | None = None,
                 on_fatal: Callable[[str], None] | None = None) -> None:
        self.bus = bus
        self.owns_bus = bus is None
        self._clock = clock
        self._open_bus = open_bus
        self._channel = channel
        self._lock = lock
        # a bus that fails for good is reopened only if the service opened it
        self._bus_failed = threading.Event() if self.owns_bus else None
        self.listener = QueueListener(rx, clock, bus_failed=self._bus_failed, on_fatal=on_fatal)
        self._notifier: can.Notifier | None = None
        self.reopens = 0  #: times the bus was reopened (observer thread)
        self._reopen_attempts = 0  # observer thread: attempts since the last frame received
        self._next_reopen = -math.inf
        self._frames_at_reopen = 0
        self._log_reopen = RateLimitedLog(log, logging.ERROR, LOG_PERIOD_S)

    def open(self) -> can.BusABC:
        """Open the bus unless one was given; the bus in use."""
        if self.bus is None:
            self.bus = self._open_bus()
        return self.bus

    def listen(self) -> None:
        """Start the Notifier on the bus (the caller holds the lifecycle lock).

        Raises
        ------
        ValueError
            If the bus has a Notifier already (python-can's check).
        """
        self._notifier = can.Notifier(self.bus, [self.listener], timeout=NOTIFIER_TIMEOUT_S)

    def stop(self) -> None:
        """Stop the Notifier (and join its thread); first cut its back-off short."""
        with self._lock:  # start() may still be creating the Notifier
            notifier = self._notifier
        self.listener.halt.set()
        if notifier is not None:
            notifier.stop(JOIN_TIMEOUT_S)

    def close(self) -> None:
        """Shut the bus down if it was opened here (after :meth:`stop`)."""
        if self.owns_bus and self.bus is not None:
            try:
                self.bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.error("CAN bus shutdown failed: %s", exc)

    def watch(self, now_mono: float) -> None:
        """Reopen a failed bus once its back-off has passed; forget the back-off once frames
        come in again (observer thread, once per tick)."""
        if self._bus_failed is None:
            return
        if self._reopen_attempts and self.listener.frames > self._frames_at_reopen:
            self._reopen_attempts = 0
        if self._bus_failed.is_set() and now_mono >= self._next_reopen:
            self._reopen()

    def _reopen(self) -> None:
        """Stop the Notifier, close the failing bus and open it again."""
        listener = self.listener
        if self._reopen_attempts == 0:
            where = self.bus.channel_info if self.bus is not None else self._channel
            log.warning("CAN bus %s: %d receive errors in a row (%s); reopening it",
                        where, BUS_REOPEN_AFTER_ERRORS, listener.last_error)
        listener.halt.set()  # cut the Notifier thread's back-off short
        with self._lock:
            notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(JOIN_TIMEOUT_S)
            try:
                if self.bus is not None:
                    self.bus.shutdown()
            except (can.CanError, OSError) as exc:
                log.debug("closing the failed bus: %s", exc)
        self._reopen_attempts += 1
        self._frames_at_reopen = listener.frames  # frames after this: the bus works again
        delay = min(REOPEN_BACKOFF_S[0] * 2 ** (self._reopen_attempts - 1), REOPEN_BACKOFF_S[1])
        self._next_reopen = self._clock() + delay
        try:
            bus = self._open_bus()
        except TirevsError as exc:
            self._log_reopen(self._clock(), "%s; next attempt in %.1f s (attempt %d)", exc, delay,
                             self._reopen_attempts)
            return
        listener.rearm()
        with self._lock:
            self.bus = bus
            self._notifier = can.Notifier(bus, [listener], timeout=NOTIFIER_TIMEOUT_S)
        self.reopens += 1
        log.warning("CAN bus %s reopened (attempt %d)", bus.channel_info,
                    self._reopen_attempts)
