"""The daemon behind ``tirevs run``: a live J1939 bus in, estimate frames out.

Threads and queues
------------------
::

    bus --Notifier thread--> _QueueListener --rx queue--> observer thread --tx queue--> publisher
        (python-can)         put_nowait, drops counted    Engine.on_frame/poll          bus.send

* The **Notifier** (python-can, one per bus) calls :class:`_QueueListener`, which only copies
  the frame's fields into an immutable :class:`RxFrame` and puts it into the bounded receive
  queue with ``put_nowait``: a full queue drops the frame and counts it (rate-limited
  warning), so the Notifier thread is never blocked and no frame is lost silently. Errors the
  bus raises in ``recv`` reach ``on_error``: counted, logged (rate-limited), kept for
  :meth:`Service.health`, and followed by a short back-off while they repeat, since the
  Notifier retries at once and a dead interface would otherwise spin a core.
* The **observer** thread owns the :class:`~tirevs.engine.engine.Engine`: no other thread calls it.
  It takes frames with a blocking ``get`` whose timeout is a fraction of the estimate period,
  calls :meth:`Engine.on_frame` per frame and :meth:`Engine.poll` after each frame and each
  timeout, at the *bus time* ``now = t_last + (clock() - rx_last)``: the last frame's bus
  time stamp plus the monotonic time since it was received. When the inputs stop, bus time
  still advances, so the engine finds them stale and keeps publishing estimates marked not
  available. (An observer that falls behind, on a starved machine, therefore publishes its
  estimates late by as much, skips the instants it missed, and marks an input stale once it
  is behind by more than that input's stale time: estimates stay on the real-time clock
  rather than come in a burst.) Before the first frame there is no bus time and nothing is
  sent (a node that hears nobody gets no acknowledgement anyway). The frames due go into the
  bounded send queue (overflow counted). After each poll that produced frames (so at least
  at the estimate rate) it publishes a snapshot of the engine counters and of
  ``Engine.report`` (a tuple of frozen :class:`~tirevs.engine.engine.WheelReport`) for other
  threads, and every ``service.health_period_s`` it logs the health line. A frame with a
  time stamp that is not finite never becomes the bus time (the engine counts it as
  BAD_TIMESTAMP). At most every ``LOG_PERIOD_S`` one line lists the bad input of each kind
  the engine counted meanwhile.
* The **publisher** thread sends with ``bus.send(msg, timeout=SEND_TIMEOUT_S)``. A send
  that fails (:class:`can.CanError`, ENOBUFS included, which SocketCAN raises at once) is
  counted, logged rate-limited and retried up to ``SEND_RETRIES`` times with an exponential
  back-off (``SEND_BACKOFF_S``; it grows with the failures in a row, across frames, so a dead
  bus is tried about twice a second, never in a spin). Only the publisher waits: the observer
  goes on estimating and queueing, and a frame whose time has passed by the time its turn
  comes (an estimate older than ``SEND_MAX_AGE_S``, a TIRE1/TIRE2 older than its period) is
  dropped and counted rather than sent late.
* A bus that **disappears** (``recv`` fails ``BUS_REOPEN_AFTER_ERRORS`` times in a row, as
  SocketCAN does with ENETDOWN when the interface goes down) is closed and reopened by the
  observer thread, with a back-off between attempts (``REOPEN_BACKOFF_S``), if the service
  opened it; a bus the caller gave is only waited for. Meanwhile the service keeps running,
  and since no frame arrives the engine marks the estimates stale by itself. An exception in
  the Notifier thread that is not a bus error (a bug) stops the service with a failure, so
  that ``tirevs run`` exits non-zero with the reason instead of running deaf.
* With ``service.checkpoint_file``, the observer hands :meth:`Engine.checkpoint` (a list of
  frozen records) every ``service.checkpoint_period_s`` and at shutdown to a **checkpoint**
  thread, which writes it atomically (:func:`tirevs.engine.checkpoint.write_checkpoint`; the write
  is fsync'ed, 10-20 ms on a VM's disk and far more on a busy SD card, so it stays off the
  observer). At start the file is read, and used if it fits this engine and is at most
  ``service.checkpoint_max_age_s`` old; otherwise one warning line says why it is ignored.
* **SIGHUP** (:func:`install_signal_handlers`) asks the observer thread to reload the
  configuration file; it applies what is safe to change while running (see
  :meth:`Service.request_reload`) and logs what it did not reload.
* With ``service.status_file``, a **status** thread (:class:`tirevs.daemon.health.StatusWriter`)
  rewrites that file with :meth:`Service.health` every ``service.status_period_s`` for
  ``tirevs health``. It has its own thread so that file I/O never holds up the observer, and
  a stuck observer or publisher shows in the file (no frame sent) instead of silencing it.
  It is started last and ends last: it writes the final state once the shutdown is done.

Start-up is bus, checkpoint thread, publisher, observer, Notifier; shutdown the reverse.
Whatever asks for the stop (:meth:`Service.stop`, a signal through
:func:`install_signal_handlers`, the end of ``duration_s``, or an unexpected exception in one
of our threads), the observer thread runs the shutdown: it stops the Notifier (which joins
its thread), drains the receive queue through the engine, wakes the publisher with a
sentinel after the last frames and joins it, shuts the bus down if the service opened it,
hands the last checkpoint to the checkpoint thread and joins it, and sets the "done" event
that :meth:`Service.join` waits on. The signal handler only sets the stop event; the main
thread never waits on that event (it waits on "done"), so the handler cannot find its lock
taken by the thread it interrupted.

Clock
-----
The engine runs on the time stamps python-can gives received frames. SocketCAN stamps them in
the kernel (``CLOCK_REALTIME``). python-can's ``virtual`` interface stamps a frame with the
*sender's* ``time.time()`` at ``send`` unless the sending bus was opened with
``preserve_timestamps=True``, in which case the frame keeps the ``timestamp`` the sender set.
Only differences of time stamps matter to the engine; the monotonic clock measures only the
time since the last frame.
"""

from __future__ import annotations

import dataclasses
import logging
import math
import os
import queue
import signal
import threading
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NamedTuple

import can

from tirevs.config import ServiceConfig, load_service_config
from tirevs.daemon.bus import open_bus
from tirevs.daemon.health import StatusWriter
from tirevs.engine.checkpoint import (
    CheckpointError,
    WheelCheckpoint,
    read_checkpoint,
    remove_leftovers,
    write_checkpoint,
)
from tirevs.engine.engine import Engine, OutFrame, WheelReport
from tirevs.engine.warning import level_name
from tirevs.errors import TirevsError
from tirevs.ratelimit import RateLimitedLog

__all__ = [
    "BUS_REOPEN_AFTER_ERRORS",
    "NOTIFIER_TIMEOUT_S",
    "RELOADABLE",
    "REOPEN_BACKOFF_S",
    "SEND_BACKOFF_S",
    "SEND_MAX_AGE_S",
    "SEND_QUEUE_SIZE",
    "SEND_RETRIES",
    "SEND_TIMEOUT_S",
    "RxFrame",
    "Service",
    "install_signal_handlers",
    "run_service",
]

log = logging.getLogger(__name__)

#: timeout [s] of the Notifier's ``recv``: how long stopping the Notifier can take
NOTIFIER_TIMEOUT_S = 0.1
#: frames the send queue holds (several seconds of output for a few wheels)
SEND_QUEUE_SIZE = 256
#: ``bus.send`` timeout [s] per frame
SEND_TIMEOUT_S = 0.1
#: at most one log line per this many seconds for each kind of repeated problem
LOG_PERIOD_S = 10.0
#: how long [s] the shutdown waits for each of our threads
JOIN_TIMEOUT_S = 5.0
#: back-off [s] of the Notifier thread after repeated bus errors: first, longest
_BACKOFF_S = (0.01, 1.0)
#: retries of a frame whose send failed (so at most 1 + SEND_RETRIES attempts)
SEND_RETRIES = 3
#: back-off [s] before retrying a send: first, longest; doubles with each failure in a row
SEND_BACKOFF_S = (0.005, 0.5)
#: an estimate frame older than this [s] when its turn comes is dropped, not sent late
#: (TIRE1/TIRE2 keep for their period ``output.tire_period_s``, address claims always)
SEND_MAX_AGE_S = 1.0
#: what a reload (SIGHUP) applies, by section of the configuration (None: all of it)
RELOADABLE: dict[str, tuple[str, ...] | None] = {
    "output": ("estimate_rate_hz", "tire_period_s", "max_frames_per_s"),
    "warning": None,
    "service": ("health_period_s", "checkpoint_period_s"),
}
#: receive errors in a row after which a bus the service opened is closed and reopened
#: (with the Notifier's back-off, about 1.3 s of errors)
BUS_REOPEN_AFTER_ERRORS = 8
#: back-off [s] between attempts to reopen the bus: first, longest; doubles per attempt
#: until a frame is received again
REOPEN_BACKOFF_S = (0.1, 5.0)

_STOP = object()  # sentinel that wakes a consumer blocked on a queue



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


class _QueueListener(can.Listener):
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
            self._log_drop(self._clock(), "receive queue full (service.queue_size): frame dropped, "
                           "%d dropped so far", self.dropped)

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
            self.halt.wait(_BACKOFF_S[1])

    def _bus_error(self, exc: Exception) -> None:
        self.errors += 1
        self.last_error = f"{type(exc).__name__}: {exc}"
        self._consecutive_errors += 1
        self._log_error(self._clock(), "CAN receive error: %s (%d so far)", self.last_error, self.errors)
        if self._consecutive_errors == BUS_REOPEN_AFTER_ERRORS and self.bus_failed is not None:
            self.bus_failed.set()
        if self._consecutive_errors > 1:
            # the Notifier calls recv again at once: do not spin on a dead interface
            backoff = min(_BACKOFF_S[0] * 2 ** (self._consecutive_errors - 2), _BACKOFF_S[1])
            self.halt.wait(backoff)

    def _internal_error(self, exc: Exception) -> None:
        if self.fatal is None:
            self.fatal = f"{type(exc).__name__}: {exc}"
            log.error("unexpected error in the CAN receive thread; stopping", exc_info=exc)
            if self._on_fatal is not None:
                self._on_fatal(f"receive thread: {self.fatal}")
        self.halt.wait(_BACKOFF_S[1])  # until the observer stops the Notifier


class _CheckpointWriter:
    """The checkpoint thread: writes the slow states the observer hands over, atomically.

    The observer calls :meth:`submit` with the :meth:`Engine.checkpoint` entries of the
    wheels whose estimate is valid now (frozen records, so nothing is shared that could
    change); the thread writes the newest submission and skips any it had no time for. A
    wheel missing from a submission (inputs stale, the truck parked, an estimator restarting)
    keeps its last entry for at most ``max_age_s`` after that entry was learnt, so that a
    restart then does not forget it; and the file's time is that of its oldest entry, so
    that a reader judges its age by what it was learnt from, not by when it was rewritten. A
    submission with no wheel writes nothing. A write that fails is counted and logged
    (rate-limited), and the previous file stays as it was.
    """

    def __init__(self, path: Path, fp: str, max_age_s: float,
                 resumed: Sequence[WheelCheckpoint] = (), resumed_wall_s: float = 0.0) -> None:
        self.path = path
        self._fp = fp
        self._max_age_s = max_age_s
        # location -> (entry, wall time it was learnt); the checkpoint thread's only
        self._entries = {w.location: (w, resumed_wall_s) for w in resumed}
        self._lock = threading.Lock()
        self._wake = threading.Event()
        self._pending: Sequence[WheelCheckpoint] | None = None
        self._closing = False
        self._thread: threading.Thread | None = None
        self.writes = 0  #: checkpoints written
        self.errors = 0  #: writes that failed
        self.last_error: str | None = None
        self.last_write_s: float | None = None  #: how long the last write took [s]
        self._log_error = RateLimitedLog(log, logging.ERROR, LOG_PERIOD_S)

    def start(self, name: str) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True, name=name)
        self._thread.start()

    def submit(self, wheels: Sequence[WheelCheckpoint]) -> None:
        """Hand over the newest slow states (any thread; returns at once)."""
        with self._lock:
            self._pending = wheels
        self._wake.set()

    def close(self, wheels: Sequence[WheelCheckpoint], timeout: float) -> bool:
        """Write ``wheels`` as the last checkpoint, end the thread; True if it ended."""
        with self._lock:
            self._pending = wheels
            self._closing = True
        self._wake.set()
        thread = self._thread
        if thread is None:
            return True
        thread.join(timeout)
        return not thread.is_alive()

    def _run(self) -> None:
        while True:
            self._wake.wait()
            with self._lock:
                self._wake.clear()
                wheels, self._pending = self._pending, None
                closing = self._closing
            if wheels:
                try:
                    self._write(wheels)
                except Exception as exc:  # a bug: keep the thread, and the daemon, going
                    self.errors += 1
                    self.last_error = f"{type(exc).__name__}: {exc}"
                    log.exception("checkpoint write failed")
            if closing:
                return

    def _write(self, wheels: Sequence[WheelCheckpoint]) -> None:
        now = time.time()
        for w in wheels:
            self._entries[w.location] = (w, now)
        for loc in [k for k, (_, t) in self._entries.items() if now - t > self._max_age_s]:
            del self._entries[loc]
        t0 = time.monotonic()
        learnt = min(t for _, t in self._entries.values())
        try:
            write_checkpoint(self.path, [w for w, _ in self._entries.values()],
                             wall_time_s=learnt, fp=self._fp)
        except OSError as exc:
            self.errors += 1
            self.last_error = f"{self.path}: {exc.strerror or exc}"
            self._log_error(time.monotonic(), "cannot write the checkpoint %s (%d failed so far); the previous "
                            "one is kept", self.last_error, self.errors)
        else:
            self.writes += 1
        self.last_write_s = time.monotonic() - t0


class Service:
    """The tirevs daemon: Notifier, observer and publisher around one :class:`Engine`.

    Parameters
    ----------
    config : ServiceConfig
        The service configuration; ``config.bus`` is used only if ``bus`` is not given.
    bus : can.BusABC, optional
        A bus to use instead of opening ``config.bus`` (tests, embedding). The caller keeps
        it: its filters are left as they are and it is not shut down by :meth:`stop`.
    clock : callable, optional
        Monotonic clock [s] for the time elapsed since the last frame, the health period and
        log rate limits.
    config_path : path, optional
        The file :meth:`request_reload` (SIGHUP) reads again; default ``config.source``, the
        file the configuration was loaded from (none: a reload only logs that it cannot).

    Notes
    -----
    A service runs once: :meth:`start`, then :meth:`stop` (or a signal, or
    :meth:`run_forever` with a duration), then it is done. :meth:`health`,
    :meth:`latest_reports` and :meth:`subscribe_reports` may be used from any thread.
    """

    def __init__(self, config: ServiceConfig, *, bus: can.BusABC | None = None,
                 clock: Callable[[], float] = time.monotonic,
                 config_path: str | os.PathLike[str] | None = None) -> None:
        self.config = config
        self._clock = clock
        self._bus = bus
        self._owns_bus = bus is None
        path = config_path if config_path is not None else (config.source or None)
        self._config_path = Path(path) if path is not None else None
        self._reload = threading.Event()
        self.reloads = 0  #: configuration reloads done (SIGHUP)
        self._stop = threading.Event()
        self._done = threading.Event()
        self._lifecycle = threading.Lock()
        self._started = False
        self._start_mono: float | None = None
        self.failure: str | None = None  #: why the service stopped itself, if it did
        # the engine is built here so that a bad DBC fails before any thread starts; from
        # start() on it belongs to the observer thread
        self._engine = Engine(config, on_warning=self._on_warning)
        self._rx: queue.Queue = queue.Queue(maxsize=config.service.queue_size)
        self._tx: queue.Queue = queue.Queue(maxsize=SEND_QUEUE_SIZE)
        # a bus that fails for good is reopened only if the service opened it
        self._bus_failed = threading.Event() if self._owns_bus else None
        self._listener = _QueueListener(self._rx, clock, bus_failed=self._bus_failed,
                                        on_fatal=self._fail)
        self._notifier: can.Notifier | None = None
        self._bus_reopens = 0  # observer thread: bus reopened
        self._reopen_attempts = 0  # observer thread: attempts since the last frame received
        self._next_reopen = -math.inf
        self._frames_at_reopen = 0
        self._log_reopen = RateLimitedLog(log, logging.ERROR, LOG_PERIOD_S)
        self._checkpointer: _CheckpointWriter | None = None  # made in start()
        self._bad_input_seen: dict[str, int] = {}  # observer thread: counts logged so far
        # created in start(), named after the bus so that several services can be told apart
        self._observer: threading.Thread | None = None
        self._publisher: threading.Thread | None = None
        rate = config.output.estimate_rate_hz
        self._tick_s = min(0.02, 0.2 / rate)
        # written by the observer thread only, read by any (each a reference swap)
        self._stats: dict = self._engine.stats.as_dict()
        self._reports: tuple[WheelReport, ...] = ()
        self._bus_time_s: float | None = None
        self._tx_dropped = 0
        self._log_tx_drop = RateLimitedLog(log, logging.WARNING, LOG_PERIOD_S)
        # written by the publisher thread only
        self._sent = 0
        self._send_errors = 0  # failed attempts
        self._send_retries = 0  # attempts after a failed one
        self._send_failed = 0  # frames given up after SEND_RETRIES retries
        self._send_expired = 0  # frames dropped as too old to be worth sending
        self._send_skipped = 0
        self._last_send_error: str | None = None
        self._sent_mono: float | None = None  # clock() at the last frame sent
        self._subscribers: tuple[Callable[[tuple[WheelReport, ...]], None], ...] = ()
        self._subscribers_lock = threading.Lock()
        self._status: StatusWriter | None = None
        if config.service.status_file:
            self._status = StatusWriter(config.service.status_file, self.health,
                                        config.service.status_period_s, self._done)

    # ------------------------------------------------------------------ lifecycle
    @property
    def bus(self) -> can.BusABC | None:
        """The bus in use (None before :meth:`start` when the service opens it)."""
        return self._bus

    def start(self) -> None:
        """Open the bus (unless one was given) and start the threads.

        Raises
        ------
        TirevsError
            If the bus cannot be opened (the message names the interface and channel), the
            bus already has a Notifier, or the checkpoint's folder is not writable.
        RuntimeError
            If the service was started before.
        """
        with self._lifecycle:
            if self._started:
                raise RuntimeError("a Service can be started only once")
            if self._status is not None:
                self._status.check()  # an unwritable status file fails before the bus opens
            checkpointer = self._resume_from_checkpoint()
            if self._bus is None:
                self._bus = self._open_bus()
            self._started = True
            self._start_mono = self._clock()
            where = self._bus.channel_info
            if checkpointer is not None:
                self._checkpointer = checkpointer
                checkpointer.start(name=f"tirevs-checkpoint for {where}")
            self._publisher = threading.Thread(target=self._publish, daemon=True,
                                               name=f"tirevs-publisher for {where}")
            self._observer = threading.Thread(target=self._observe, daemon=True,
                                              name=f"tirevs-observer for {where}")
            self._publisher.start()
            self._observer.start()
            try:
                self._notifier = can.Notifier(self._bus, [self._listener],
                                              timeout=NOTIFIER_TIMEOUT_S)
            except ValueError as exc:  # the bus has a Notifier already
                self.failure = str(exc)
                self._stop.set()
                notifier_error = exc
            else:
                notifier_error = None
        if notifier_error is not None:
            self.join(JOIN_TIMEOUT_S * 3)
            raise TirevsError(f"cannot listen on {self._bus.channel_info}: "
                              f"{notifier_error}") from None
        if self._status is not None:
            self._status.start(name=f"tirevs-status for {self._bus.channel_info}")
        log.info("listening on %s; %d wheel(s), estimates at %g Hz", self._bus.channel_info,
                 len(self.config.wheels), self.config.output.estimate_rate_hz)

    def _resume_from_checkpoint(self) -> _CheckpointWriter | None:
        """With ``service.checkpoint_file``: check that it can be written, seed the engine
        from it if it is usable (else one line says why not), and make its writer."""
        settings = self.config.service
        if not settings.checkpoint_file:
            return None
        path = Path(settings.checkpoint_file)
        folder = path.parent
        where = f"{self.config.source}: " if self.config.source else ""
        if not folder.is_dir():
            raise TirevsError(f"{where}service.checkpoint_file: no such folder {folder}")
        if path.is_dir():
            raise TirevsError(f"{where}service.checkpoint_file: {path} is a folder")
        if not os.access(folder, os.W_OK | os.X_OK):
            raise TirevsError(f"{where}service.checkpoint_file: cannot write in {folder}")
        fp = self._engine.fingerprint
        resumed: list[WheelCheckpoint] = []
        wall = time.time()
        n_left = remove_leftovers(path)
        if n_left:
            log.info("removed %d temporary file(s) of a checkpoint write that was cut off "
                     "(the checkpoint itself is whole: it is replaced in one rename)", n_left)
        if not path.exists():
            log.info("no checkpoint %s yet: every wheel starts from the reference pressure "
                     "and the ambient temperature", path)
        else:
            try:
                resumed = read_checkpoint(path, fp=fp, now_wall_s=wall,
                                          max_age_s=settings.checkpoint_max_age_s)
            except CheckpointError as exc:
                log.warning("%s", exc)  # one line: the file and why it is not used
            else:
                wall = min(wall, path.stat().st_mtime)
                n = self._engine.resume(resumed)
                log.info("resumed %d wheel(s) from checkpoint %s, written %.0f s ago", n,
                         path, time.time() - wall)
        return _CheckpointWriter(path, fp, settings.checkpoint_max_age_s, resumed, wall)

    def _open_bus(self) -> can.BusABC:
        return open_bus(self.config.bus, self._engine.can_filters())

    def request_stop(self) -> None:
        """Ask the service to stop; returns at once. Only sets the stop event, so it is safe
        in a signal handler; the observer thread notices it within a tick and shuts down."""
        if not self._stop.is_set():
            self._stop.set()

    def request_reload(self) -> None:
        """Ask the observer thread to reload the configuration file; returns at once (safe in
        a signal handler: it only sets an event).

        Within a tick the observer reads the file again. If it is invalid, one line says why
        and the running configuration stays. Otherwise it applies what can change without a
        restart, :data:`RELOADABLE`: the warning thresholds, the output rates
        (``output.estimate_rate_hz``, ``tire_period_s``, ``max_frames_per_s``), and
        ``service.health_period_s`` and ``checkpoint_period_s``. Everything else (bus, DBC,
        truck, torque chain, wheels, estimator, the node's address and NAME, the queue, the
        staleness, the status and checkpoint files) would need new threads, a new engine or
        a new address claim: a change there is logged as not reloaded. The log level is not
        in the configuration (``tirevs run -v``).
        """
        self._reload.set()

    def _fail(self, reason: str) -> None:
        """Stop the service because of an internal error (any thread)."""
        if self.failure is None:
            self.failure = reason
        self._stop.set()

    def stop(self, timeout: float | None = JOIN_TIMEOUT_S * 3) -> bool:
        """Stop the service and wait until every thread has ended (idempotent).

        From a report callback (the observer thread) it only requests the stop.

        Returns
        -------
        bool
            True if the shutdown completed within ``timeout`` [s].
        """
        self.request_stop()
        if threading.current_thread() in (self._observer, self._publisher):
            return False  # called from a report callback: the shutdown follows this return
        try:
            self._rx.put_nowait(_STOP)  # wake the observer now rather than at its next tick
        except queue.Full:
            pass  # it is busy with frames and sees the stop event after the next one
        return self.join(timeout)

    def join(self, timeout: float | None = None) -> bool:
        """Wait until the service has shut down (after a stop was requested).

        Returns
        -------
        bool
            True if it has shut down and all its threads have ended; True at once if it was
            never started.
        """
        observer = self._observer
        if observer is None:
            return True
        if not self._done.wait(timeout):
            return False
        observer.join(JOIN_TIMEOUT_S)
        status_ended = self._status is None or self._status.join(JOIN_TIMEOUT_S)
        return not observer.is_alive() and status_ended

    def run_forever(self, duration_s: float | None = None) -> None:
        """Start (if not started) and block until stopped, or for ``duration_s`` [s]."""
        if not self._started:
            self.start()
        # wait on "done", never on the stop event a signal handler sets (see module docs)
        if not self._done.wait(duration_s):
            self.stop(None)
        else:
            self.join(None)

    @property
    def stopped(self) -> bool:
        """True once the shutdown is complete."""
        return self._done.is_set()

    # ------------------------------------------------------------------ observer thread
    def _observe(self) -> None:
        anchor: tuple[float | None, float] | None = None
        try:
            anchor = self._observe_loop()
        except Exception as exc:  # a bug: stop the service loudly rather than run deaf
            log.exception("observer thread failed; stopping")
            self.failure = f"observer: {type(exc).__name__}: {exc}"
            self._stop.set()
        finally:
            try:
                # the Notifier first, in every case: a bus shut down under a running
                # Notifier makes every recv fail
                with self._lifecycle:  # start() may still be creating the Notifier
                    notifier = self._notifier
                self._listener.halt.set()  # cut a back-off in the Notifier thread short
                if notifier is not None:
                    notifier.stop(JOIN_TIMEOUT_S)
                if anchor is not None:
                    self._drain(*anchor)
            except Exception as exc:
                log.exception("observer thread failed while stopping")
                self.failure = self.failure or f"observer: {type(exc).__name__}: {exc}"
            finally:
                self._shutdown()

    def _observe_loop(self) -> tuple[float | None, float]:
        """Run until the stop event; return the bus-clock anchor (last frame's time stamp
        and the clock when it was received)."""
        engine = self._engine
        on_frame, poll = engine.on_frame, engine.poll
        get = self._rx.get
        clock = self._clock
        stop = self._stop
        isfinite = math.isfinite
        now_mono = clock()
        next_chores = now_mono
        next_health = now_mono + self.config.service.health_period_s
        next_checkpoint = now_mono + self.config.service.checkpoint_period_s
        next_bad_input = now_mono + LOG_PERIOD_S
        t_last: float | None = None
        rx_last = 0.0
        while not stop.is_set():
            try:
                item = get(True, self._tick_s)
            except queue.Empty:
                item = None
            if item is _STOP:
                continue  # the loop condition sees the stop event
            now_mono = clock()
            if item is not None:
                on_frame(item.arbitration_id, item.data, item.timestamp,
                         is_extended=item.is_extended, is_remote=item.is_remote,
                         is_error=item.is_error, is_fd=item.is_fd)
                # the engine rejects a non-finite time stamp; it must not become the bus
                # clock either, or every later poll (and staleness) would be at nan
                if isfinite(item.timestamp):
                    t_last, rx_last = item.timestamp, item.rx_mono_s
            if t_last is not None:
                now = t_last + (now_mono - rx_last)
                frames = poll(now)
                if frames:
                    self._send_later(frames)
                    self._publish_snapshot(now)
            if now_mono < next_chores:
                continue
            # once per tick at most: the rest is not per frame
            next_chores = now_mono + self._tick_s
            if self._reload.is_set():
                self._reload.clear()
                self._reload_config()
            if self._bus_failed is not None:
                self._watch_bus(now_mono)
            if now_mono >= next_health:
                next_health = now_mono + self.config.service.health_period_s
                self._snapshot_stats()
                log.info("%s", self.health_line())
            if now_mono >= next_bad_input:
                next_bad_input = now_mono + LOG_PERIOD_S
                self._log_bad_input()
            if self._checkpointer is not None and now_mono >= next_checkpoint:
                next_checkpoint = now_mono + self.config.service.checkpoint_period_s
                wheels = self._learnt_states()
                if wheels:
                    self._checkpointer.submit(wheels)
        return t_last, rx_last

    def _log_bad_input(self) -> None:
        """One line per ``LOG_PERIOD_S`` at most: the bad frames the engine counted since the
        last line, by kind (rejected frames by reason, samples out of order, clock jumps)."""
        st = self._engine.stats
        counts = dict(st.rejected)
        counts["OUT_OF_ORDER"] = st.out_of_order
        counts["TIME_JUMP"] = st.time_jumps
        new = {k: v - self._bad_input_seen.get(k, 0) for k, v in counts.items()}
        new = {k: v for k, v in new.items() if v}
        self._bad_input_seen = counts
        if new:
            log.warning("bad input in the last %.0f s: %s", LOG_PERIOD_S,
                        ", ".join(f"{k} {v}" for k, v in sorted(new.items())))

    def _watch_bus(self, now_mono: float) -> None:
        """Reopen a failed bus once its back-off has passed; forget the back-off once frames
        come in again."""
        assert self._bus_failed is not None
        if self._reopen_attempts and self._listener.frames > self._frames_at_reopen:
            self._reopen_attempts = 0
        if self._bus_failed.is_set() and now_mono >= self._next_reopen:
            self._reopen_bus()

    def _reopen_bus(self) -> None:
        """Observer thread: stop the Notifier, close the failing bus and open it again."""
        listener = self._listener
        if self._reopen_attempts == 0:
            log.warning("CAN bus %s: %d receive errors in a row (%s); reopening it",
                        self.config.bus.channel, BUS_REOPEN_AFTER_ERRORS, listener.last_error)
        listener.halt.set()  # cut the Notifier thread's back-off short
        with self._lifecycle:
            notifier, self._notifier = self._notifier, None
        if notifier is not None:
            notifier.stop(JOIN_TIMEOUT_S)
            try:
                if self._bus is not None:
                    self._bus.shutdown()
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
        with self._lifecycle:
            self._bus = bus
            self._notifier = can.Notifier(bus, [listener], timeout=NOTIFIER_TIMEOUT_S)
        self._bus_reopens += 1
        log.warning("CAN bus %s reopened (attempt %d)", bus.channel_info,
                    self._reopen_attempts)

    def _reload_config(self) -> None:
        """Observer thread: read the configuration file again and apply its safe parts."""
        path = self._config_path
        if path is None:
            log.warning("reload requested, but the configuration was not read from a file: "
                        "nothing reloaded")
            return
        try:
            new = load_service_config(path)
        except TirevsError as exc:
            log.error("reload: %s; the running configuration is kept", exc)
            return
        old = self.config
        parts = {}
        for section, keys in RELOADABLE.items():
            cur, fresh = getattr(old, section), getattr(new, section)
            parts[section] = fresh if keys is None else dataclasses.replace(
                cur, **{k: getattr(fresh, k) for k in keys})
        running = dataclasses.replace(old, **parts)
        applied = _changed_keys(old, running)
        ignored = [k for k in _changed_keys(running, new) if k != "source"]
        if applied:
            try:
                _reconfigure_engine(self._engine, running)
            except Exception:  # a reload must not stop the daemon
                log.exception("reload of %s failed; the running configuration is kept", path)
                return
            self.config = running
            self._tick_s = min(0.02, 0.2 / running.output.estimate_rate_hz)
        self.reloads += 1
        log.info("reloaded %s: %s", path,
                 "applied " + ", ".join(applied) if applied else "no reloadable change")
        if ignored:
            log.warning("reload: %s changed in %s but not reloaded (restart tirevs to apply "
                        "them; only %s are reloaded)", ", ".join(ignored), path,
                        ", ".join(s if k is None else f"{s}.{{{','.join(k)}}}"
                                  for s, k in RELOADABLE.items()))

    def _drain(self, t_last: float | None, rx_last: float) -> None:
        """Once the Notifier has stopped: run what it delivered through the engine."""
        engine = self._engine
        while True:
            try:
                item = self._rx.get_nowait()
            except queue.Empty:
                break
            if item is _STOP:
                continue
            engine.on_frame(item.arbitration_id, item.data, item.timestamp,
                            is_extended=item.is_extended, is_remote=item.is_remote,
                            is_error=item.is_error, is_fd=item.is_fd)
            if math.isfinite(item.timestamp):
                t_last, rx_last = item.timestamp, item.rx_mono_s
        if t_last is not None:
            now = t_last + (self._clock() - rx_last)
            self._send_later(engine.poll(now))
            self._publish_snapshot(now)

    def _send_later(self, frames: list[OutFrame]) -> None:
        put = self._tx.put_nowait
        queued = self._clock()  # the publisher drops what waited too long
        for f in frames:
            try:
                put((queued, f))
            except queue.Full:
                self._tx_dropped += 1
                self._log_tx_drop(self._clock(), "send queue full: frame not sent, %d so far",
                                  self._tx_dropped)

    def _snapshot_stats(self) -> None:
        self._stats = self._engine.stats.as_dict()

    def _publish_snapshot(self, now: float) -> None:
        self._stats = self._engine.stats.as_dict()
        reports = tuple(self._engine.report(now))
        self._reports = reports
        self._bus_time_s = now
        for callback in self._subscribers:
            try:
                callback(reports)
            except Exception:  # a subscriber's bug must not stop the estimation
                log.exception("report subscriber %r failed; unsubscribed", callback)
                self._unsubscribe(callback)

    def _on_warning(self, report: WheelReport) -> None:
        log.warning("wheel %s (location 0x%02X): %s, %.0f kPa (%.1f %% below reference)",
                    report.name, report.location,
                    level_name(report.warning),
                    report.estimate.pressure_pa / 1000.0, 100.0 * report.loss_fraction)

    def _shutdown(self) -> None:
        """The rest of the shutdown, on the observer thread once it has drained."""
        publisher = self._publisher
        assert publisher is not None
        try:
            self._put_blocking(self._tx, _STOP, publisher)
            publisher.join(JOIN_TIMEOUT_S)
            if publisher.is_alive():
                log.error("publisher thread did not stop within %.0f s", JOIN_TIMEOUT_S)
            if self._owns_bus and self._bus is not None:
                try:
                    self._bus.shutdown()
                except (can.CanError, OSError) as exc:
                    log.error("CAN bus shutdown failed: %s", exc)
            self._close_checkpointer()
            self._snapshot_stats()
            log.info("stopped; %s", self.health_line())
        finally:
            self._done.set()

    def _learnt_states(self) -> list[WheelCheckpoint]:
        """The engine's slow states of the wheels valid in the last reports: a wheel whose
        inputs are stale has learnt nothing since they stopped (observer thread)."""
        valid = {r.location for r in self._reports if r.valid}
        return [w for w in self._engine.checkpoint() if w.location in valid]

    def _close_checkpointer(self) -> None:
        """Write the last checkpoint and end the checkpoint thread."""
        writer = self._checkpointer
        if writer is None:
            return
        try:
            wheels = self._learnt_states()
        except Exception:  # the state of a failed engine: keep the previous checkpoint
            log.exception("no final checkpoint")
            wheels = []
        writes = writer.writes
        if not writer.close(wheels, JOIN_TIMEOUT_S):
            log.error("checkpoint thread did not stop within %.0f s", JOIN_TIMEOUT_S)
        elif writer.writes > writes:
            log.info("checkpoint of %d wheel(s) written to %s", len(wheels), writer.path)

    @staticmethod
    def _put_blocking(q: queue.Queue, item: object, consumer: threading.Thread) -> None:
        """Put a sentinel into a bounded queue while its consumer is there to make room."""
        while True:
            try:
                q.put(item, True, 0.1)
                return
            except queue.Full:
                if not consumer.is_alive():
                    return

    # ------------------------------------------------------------------ publisher thread
    def _publish(self) -> None:
        try:
            self._publish_loop()
        except Exception as exc:  # a bug: stop the service loudly
            log.exception("publisher thread failed; stopping")
            self.failure = f"publisher: {type(exc).__name__}: {exc}"
            self._stop.set()

    def _publish_loop(self) -> None:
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
                self._send_skipped += 1
                continue
            queued, f = item
            max_age = self._max_send_age_s(f.kind)
            msg = can.Message(timestamp=f.t_s, arbitration_id=f.arbitration_id,
                              is_extended_id=True, data=f.data)
            retries = 0
            while True:
                if clock() - queued > max_age:
                    self._send_expired += 1
                    log_drop(clock(), "%s frame not sent: older than %g s when its turn came (%d "
                             "dropped so far; last send error: %s)", f.kind, max_age,
                             self._send_expired, self._last_send_error)
                    break
                try:
                    self._bus.send(msg, timeout=SEND_TIMEOUT_S)  # the bus may be reopened
                except (can.CanError, OSError) as exc:
                    failures += 1
                    self._send_errors += 1
                    self._last_send_error = f"{type(exc).__name__}: {exc}"
                    log_error(clock(), "CAN send failed: %s (%d so far)", self._last_send_error,
                              self._send_errors)
                    if stop.is_set() or retries == SEND_RETRIES:
                        give_up = stop.is_set()
                        self._send_failed += 1
                        break
                    retries += 1
                    self._send_retries += 1
                    stop.wait(min(SEND_BACKOFF_S[0] * 2 ** (failures - 1), SEND_BACKOFF_S[1]))
                else:
                    failures = 0
                    self._sent += 1
                    self._sent_mono = clock()
                    break

    def _max_send_age_s(self, kind: str) -> float:
        """How old [s] a frame may be and still be worth sending."""
        if kind == "estimate":
            return SEND_MAX_AGE_S  # the next one is due a tenth of a second later
        if kind == "claim":
            return math.inf  # the address claim protocol needs every one of its frames
        return self.config.output.tire_period_s  # TIRE1/TIRE2: news until the next one

    # ------------------------------------------------------------------ views
    def latest_reports(self) -> tuple[WheelReport, ...]:
        """The wheel reports of the last poll that sent frames (empty before the first)."""
        return self._reports

    def subscribe_reports(self, callback: Callable[[tuple[WheelReport, ...]], None]
                          ) -> Callable[[], None]:
        """Call ``callback(reports)`` after each poll that sent frames (at least at the
        estimate rate), on the observer thread: it must be quick and must not block. A
        callback that raises is logged and unsubscribed. Returns a function that
        unsubscribes it."""
        with self._subscribers_lock:  # the observer reads the tuple without the lock
            self._subscribers = self._subscribers + (callback,)
        return lambda: self._unsubscribe(callback)

    def _unsubscribe(self, callback: Callable[[tuple[WheelReport, ...]], None]) -> None:
        with self._subscribers_lock:
            self._subscribers = tuple(c for c in self._subscribers if c is not callback)

    def health(self) -> dict:
        """Counters and per-wheel status; safe from any thread.

        The engine's counters (``frames``, ``decoded``, ``rejected``, ``ignored``,
        ``estimates_sent``, ...) are those of the last snapshot, taken at each poll that
        sends frames and at the end, so exact once the service has stopped. Frames the bus
        delivered are ``frames_read = frames + queue_drops`` (plus those still queued).
        ``last_sent_age_s`` is the time [s] since the last frame sent (None before the first).

        ``send_errors`` counts failed attempts, ``send_retries`` the attempts after one,
        ``send_failures`` the frames given up after ``SEND_RETRIES`` retries and
        ``send_expired`` those dropped as too old; ``send_drops`` is every frame the engine
        made that was not sent (send queue full, failed, expired, skipped when stopping).
        ``bus_reopens`` counts the times a failed bus was reopened; ``checkpoints_written``
        and ``checkpoint_errors`` the checkpoint thread's writes.
        """
        listener = self._listener
        sent_mono = self._sent_mono
        writer = self._checkpointer
        state = ("stopped" if self._done.is_set() else "stopping" if self._stop.is_set()
                 else "running" if self._started else "not started")
        uptime = (self._clock() - self._start_mono) if self._start_mono is not None else 0.0
        out = {"state": state, "uptime_s": uptime, "failure": self.failure,
               "bus_time_s": self._bus_time_s,
               "frames_read": listener.frames, "queue_drops": listener.dropped,
               "queue_depth": self._rx.qsize(), "queue_size": self.config.service.queue_size,
               "bus_errors": listener.errors, "last_bus_error": listener.last_error,
               "bus_reopens": self._bus_reopens}
        out.update(self._stats)
        out.update({"frames_sent": self._sent, "send_errors": self._send_errors,
                    "send_retries": self._send_retries, "send_failures": self._send_failed,
                    "send_expired": self._send_expired,
                    "send_drops": (self._tx_dropped + self._send_skipped + self._send_failed
                                   + self._send_expired),
                    "last_send_error": self._last_send_error,
                    "last_sent_age_s": None if sent_mono is None else self._clock() - sent_mono,
                    "checkpoints_written": writer.writes if writer is not None else 0,
                    "checkpoint_errors": writer.errors if writer is not None else 0,
                    "last_checkpoint_error": writer.last_error if writer is not None else None,
                    "reloads": self.reloads,
                    "wheels": [_wheel_dict(r) for r in self._reports]})
        return out

    def health_line(self) -> str:
        """One line for the log: the counters and every wheel's status."""
        h = self.health()
        wheels = "; ".join(
            f"{w['name']} {'valid' if w['valid'] else 'not valid (' + w['reason'] + ')'}, "
            f"{w['warning_name']}" for w in h["wheels"]) or "no estimate yet"
        return (f"frames read {h['frames_read']}, decoded {h['decoded']}, rejected "
                f"{h['rejected']}, ignored {h['ignored']}, queue drops {h['queue_drops']}, "
                f"bus errors {h['bus_errors']}; estimates sent {h['estimates_sent']}, "
                f"frames sent {h['frames_sent']}, send errors {h['send_errors']}, "
                f"send drops {h['send_drops']}; {wheels}")


def _wheel_dict(r: WheelReport) -> dict:
    e = r.estimate
    return {"name": r.name, "location": r.location, "valid": r.valid, "reason": r.reason,
            "warning": r.warning, "warning_name": level_name(r.warning),
            "pressure_kpa": e.pressure_pa / 1000.0 if r.valid else None,
            "temperature_degc": e.temperature_degc if r.valid else None,
            "quality": r.quality}


def _changed_keys(a: Any, b: Any, prefix: str = "") -> list[str]:
    """Dotted keys whose values differ between two configuration dataclasses."""
    if not (dataclasses.is_dataclass(a) and type(a) is type(b)):
        return [prefix] if a != b else []
    out: list[str] = []
    for f in dataclasses.fields(a):
        key = f"{prefix}.{f.name}" if prefix else f.name
        out.extend(_changed_keys(getattr(a, f.name), getattr(b, f.name), key))
    return out


def _reconfigure_engine(engine: Engine, config: ServiceConfig) -> None:
    """Give a running engine the reloadable parts of ``config`` (:data:`RELOADABLE`).

    The engine reads ``config.output.tire_period_s`` as it goes and each wheel's warning
    monitor its ``config``; the estimate period and the token bucket are derived once in
    ``Engine.__init__``, so they are taken from an engine built on the new configuration
    (same codec; nothing of it is kept).

    TODO(lead): this reaches into Engine's private attributes; an ``Engine.reconfigure``
    next to ``Engine.__init__`` would keep the derivations in one place.
    """
    fresh = Engine(config, codec=engine.codec)
    engine.config = config
    engine._est_period = fresh._est_period  # noqa: SLF001
    engine._bucket = fresh._bucket  # noqa: SLF001
    for wheel in engine._wheels:  # noqa: SLF001
        wheel.monitor.config = config.warning
    engine.next_poll_s = -math.inf  # let the next poll see the new rates


def install_signal_handlers(service: Service) -> dict[int, Any]:
    """Make SIGINT and SIGTERM ask ``service`` to stop, and SIGHUP ask it to reload its
    configuration (:meth:`Service.request_reload`); the handlers do nothing else.

    Must be called from the main thread (a Python rule for ``signal.signal``). Returns the
    previous handlers by signal number, to restore them with ``signal.signal``.
    """
    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("install_signal_handlers must be called from the main thread")

    def handler(signum: int, frame: object) -> None:
        service.request_stop()

    def reload_handler(signum: int, frame: object) -> None:
        service.request_reload()

    previous = {}
    for sig in (signal.SIGINT, signal.SIGTERM):
        previous[sig] = signal.signal(sig, handler)
    if hasattr(signal, "SIGHUP"):  # not on Windows
        previous[signal.SIGHUP] = signal.signal(signal.SIGHUP, reload_handler)
    return previous


def run_service(config: ServiceConfig | str | Path, *, interface: str | None = None,
                channel: str | None = None, bitrate: int | None = None,
                duration_s: float | None = None) -> int:
    """Run the daemon until SIGINT/SIGTERM (or for ``duration_s`` [s]); the exit code.

    ``interface``, ``channel`` and ``bitrate`` override the config's bus (``-i/-c/-b``).
    Signal handlers are installed (and restored afterwards) when called from the main
    thread (SIGHUP reloads the configuration file, :meth:`Service.request_reload`). Returns
    0 after a requested stop, 1 if the service stopped itself on an internal error, which
    is then logged as one line ``stopped on an internal error: ...``.

    Raises
    ------
    TirevsError
        If the configuration is invalid or the bus cannot be opened.
    """
    if not isinstance(config, ServiceConfig):
        config = load_service_config(config)
    service = Service(config.with_bus(interface, channel, bitrate),
                      config_path=config.source or None)
    previous = None
    if threading.current_thread() is threading.main_thread():
        previous = install_signal_handlers(service)
    try:
        service.start()
        service.run_forever(duration_s)
    finally:
        if previous is not None:
            for sig, old in previous.items():
                signal.signal(sig, old)
    if service.failure is not None:
        log.critical("stopped on an internal error: %s", service.failure)
        return 1
    return 0
