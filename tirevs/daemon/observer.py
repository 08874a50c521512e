"""The observer thread of the daemon: the one thread that calls the engine.

It takes the received frames from the bounded queue, calls :meth:`Engine.on_frame` per frame
and :meth:`Engine.poll` at the bus time, hands the frames due to the publisher, publishes
snapshots (counters, wheel reports) for other threads, does the chores of each tick (reload,
bus watch, health line, bad-input line, checkpoint) and, once stopped, runs the shutdown.
"""

from __future__ import annotations

import logging
import math
import queue
import threading
from collections.abc import Callable
from pathlib import Path

from tirevs.config import ServiceConfig
from tirevs.daemon.checkpointer import CheckpointWriter, learnt_states
from tirevs.daemon.control import ResetInbox
from tirevs.daemon.publisher import Publisher
from tirevs.daemon.receive import Receiver
from tirevs.daemon.reload import reload_config
from tirevs.daemon.systemd import SystemdNotifier
from tirevs.daemon.tuning import DAEMON_LOGGER, LOG_PERIOD_S
from tirevs.engine.engine import Engine, WheelReport

__all__ = ["STOP", "Observer", "ReportCallback"]

log = logging.getLogger(DAEMON_LOGGER)

#: sentinel that wakes the observer blocked on the receive queue
STOP = object()

ReportCallback = Callable[[tuple[WheelReport, ...]], None]


def tick_of(config: ServiceConfig) -> float:
    """The observer's longest wait [s] for a frame: a fraction of the estimate period."""
    return min(0.02, 0.2 / config.output.estimate_rate_hz)


class Observer:
    """The observer thread around one engine, and what it publishes for other threads.

    Parameters
    ----------
    config : ServiceConfig
        The running configuration; a reload replaces :attr:`config`.
    engine : Engine
        The engine, which from :meth:`start` on only this thread calls.
    rx : queue.Queue
        The receive queue (:class:`~tirevs.daemon.receive.RxFrame`, or :data:`STOP`).
    clock : callable
        Monotonic clock [s].
    stop, done : threading.Event
        The service's stop request, and the end of the shutdown, which this thread sets.
    receiver, publisher
        The receive and the send side, which the shutdown stops in this order.
    config_path : Path, optional
        The configuration file a reload reads.
    health_line : callable
        The service's health line, logged every ``service.health_period_s`` and at the end.
    on_crash, on_fail : callable
        Report a bug of this thread (its last word), and an error while stopping (kept only
        if nothing failed before).

    Notes
    -----
    :attr:`stats`, :attr:`reports` and :attr:`bus_time_s` are written by this thread only
    (each a reference swap) and read by any.
    """

    def __init__(self, config: ServiceConfig, engine: Engine, rx: queue.Queue,
                 clock: Callable[[], float], stop: threading.Event, done: threading.Event,
                 receiver: Receiver, publisher: Publisher, config_path: Path | None,
                 health_line: Callable[[], str], on_crash: Callable[[str], None],
                 on_fail: Callable[[str], None]) -> None:
        self.config = config
        self._engine = engine
        self._rx = rx
        self._clock = clock
        self._stop = stop
        self._done = done
        self._receiver = receiver
        self._publisher = publisher
        self._config_path = config_path
        self._health_line = health_line
        self._on_crash = on_crash
        self._on_fail = on_fail
        self.reload_requested = threading.Event()
        self.reloads = 0  #: configuration reloads done
        self.checkpointer: CheckpointWriter | None = None  #: set before start()
        self.notifier: SystemdNotifier | None = None  #: set before start()
        self.control: ResetInbox | None = None  #: set before start(): reset requests
        #: set once READY=1 is sent: the watchdog's pings follow it
        self.ready = threading.Event()
        self.thread: threading.Thread | None = None
        self._tick_s = tick_of(config)
        self._bad_input_seen: dict[str, int] = {}  # counts logged so far
        self.stats: dict = engine.stats.as_dict()
        self.reports: tuple[WheelReport, ...] = ()
        self.bus_time_s: float | None = None
        self._subscribers: tuple[ReportCallback, ...] = ()
        self._subscribers_lock = threading.Lock()

    def start(self, name: str) -> None:
        """Start the observer thread."""
        self.thread = threading.Thread(target=self._run, daemon=True, name=name)
        self.thread.start()

    def subscribe(self, callback: ReportCallback) -> None:
        """Call ``callback(reports)`` after each poll that sent frames (any thread)."""
        with self._subscribers_lock:  # the observer reads the tuple without the lock
            self._subscribers = self._subscribers + (callback,)

    def unsubscribe(self, callback: ReportCallback) -> None:
        with self._subscribers_lock:
            self._subscribers = tuple(c for c in self._subscribers if c is not callback)

    def _run(self) -> None:
        anchor: tuple[float | None, float] | None = None
        try:
            anchor = self._loop()
        except Exception as exc:  # a bug: stop the service loudly rather than run deaf
            log.exception("observer thread failed; stopping")
            self._on_crash(f"observer: {type(exc).__name__}: {exc}")
        finally:
            if self.notifier is not None:
                self.notifier.stopping()
            try:
                # the Notifier first, in every case: a bus shut down under a running
                # Notifier makes every recv fail
                self._receiver.stop()
                if anchor is not None:
                    self._drain(*anchor)
            except Exception as exc:
                log.exception("observer thread failed while stopping")
                self._on_fail(f"observer: {type(exc).__name__}: {exc}")
            finally:
                self._shutdown()

    def _loop(self) -> tuple[float | None, float]:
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
        notifier = self.notifier
        watchdog_s = notifier.watchdog_period_s if notifier is not None else None
        next_watchdog = now_mono
        t_last: float | None = None
        rx_last = 0.0
        while not stop.is_set():
            try:
                item = get(True, self._tick_s)
            except queue.Empty:
                item = None
            if item is STOP:
                continue  # the loop condition sees the stop event
            now_mono = clock()
            now = None
            if item is not None:
                on_frame(item.arbitration_id, item.data, item.timestamp,
                         is_extended=item.is_extended, is_remote=item.is_remote,
                         is_error=item.is_error, is_fd=item.is_fd)
                # the engine rejects a non-finite time stamp; it must not become the bus
                # clock either, or every later poll (and staleness) would be at nan
                if isfinite(item.timestamp):
                    t_last, rx_last = item.timestamp, item.rx_mono_s
                    # bus time is the frame's own: the time it waited in the queue (this
                    # thread behind, under load) was no gap on the bus, whose later frames
                    # are behind it in the queue
                    now = t_last
            if t_last is not None:
                if now is None:
                    # nothing came within a tick: the last frame's time stamp plus the
                    # time since it came
                    now = t_last + (now_mono - rx_last)
                frames = poll(now)
                if frames:
                    self._publisher.send_later(frames)
                    self._publish_snapshot(now)
            if now_mono < next_chores:
                continue
            # once per tick at most: the rest is not per frame
            next_chores = now_mono + self._tick_s
            if self.reload_requested.is_set():
                self.reload_requested.clear()
                self._reload_config()
            self._receiver.watch(now_mono)
            if self.control is not None:
                self.control.poll(engine, None if t_last is None
                                  else t_last + (now_mono - rx_last), now_mono)
            if watchdog_s is not None and now_mono >= next_watchdog and self.ready.is_set():
                # from this loop, so that systemd restarts a daemon whose estimation hangs
                next_watchdog = now_mono + watchdog_s
                notifier.watchdog()  # type: ignore[union-attr]
            if now_mono >= next_health:
                next_health = now_mono + self.config.service.health_period_s
                self._snapshot_stats()
                line = self._health_line()
                log.info("%s", line)
                if notifier is not None:
                    notifier.status(line)
            if now_mono >= next_bad_input:
                next_bad_input = now_mono + LOG_PERIOD_S
                self._log_bad_input()
            if self.checkpointer is not None and now_mono >= next_checkpoint:
                next_checkpoint = now_mono + self.config.service.checkpoint_period_s
                wheels = learnt_states(self._engine, self.reports)
                if wheels:
                    self.checkpointer.submit(wheels)
        return t_last, rx_last

    def _reload_config(self) -> None:
        """Read the configuration file again and apply its safe parts."""
        running = reload_config(self._config_path, self.config, self._engine)
        if running is None:
            return
        if running is not self.config:
            self.config = running
            self._tick_s = tick_of(running)
        self.reloads += 1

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

    def _drain(self, t_last: float | None, rx_last: float) -> None:
        """Once the Notifier has stopped: run what it delivered through the engine."""
        engine = self._engine
        while True:
            try:
                item = self._rx.get_nowait()
            except queue.Empty:
                break
            if item is STOP:
                continue
            engine.on_frame(item.arbitration_id, item.data, item.timestamp,
                            is_extended=item.is_extended, is_remote=item.is_remote,
                            is_error=item.is_error, is_fd=item.is_fd)
            if math.isfinite(item.timestamp):
                t_last, rx_last = item.timestamp, item.rx_mono_s
        if t_last is not None:
            now = t_last + (self._clock() - rx_last)
            self._publisher.send_later(engine.poll(now))
            self._publish_snapshot(now)

    def _snapshot_stats(self) -> None:
        engine = self._engine
        self.stats = {**engine.stats.as_dict(), "gates": engine.gate_summary(),
                      "reference_torque": engine.reference.state()}

    def _publish_snapshot(self, now: float) -> None:
        self._snapshot_stats()
        reports = tuple(self._engine.report(now))
        self.reports = reports
        self.bus_time_s = now
        for callback in self._subscribers:
            try:
                callback(reports)
            except Exception:  # a subscriber's bug must not stop the estimation
                log.exception("report subscriber %r failed; unsubscribed", callback)
                self.unsubscribe(callback)

    def _shutdown(self) -> None:
        """The rest of the shutdown, once drained: the publisher, the bus, the checkpoint."""
        try:
            self._publisher.close()
            self._receiver.close()
            if self.checkpointer is not None:
                self.checkpointer.finish(self._engine, self.reports)
            self._snapshot_stats()
            log.info("stopped; %s", self._health_line())
        finally:
            self._done.set()
