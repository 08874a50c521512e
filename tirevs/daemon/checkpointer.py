"""The checkpoint thread of the daemon, and resuming the engine from the checkpoint at start.

The slow states the engine learnt (:meth:`Engine.checkpoint`) are written atomically by a
thread of their own (:func:`tirevs.engine.checkpoint.write_checkpoint` is fsync'ed: 10-20 ms
on a VM's disk, far more on a busy SD card), so that the observer never waits for the disk.
"""

from __future__ import annotations

import logging
import os
import threading
import time
from collections.abc import Sequence
from pathlib import Path

from tirevs.config import ServiceConfig
from tirevs.daemon.tuning import DAEMON_LOGGER, JOIN_TIMEOUT_S, LOG_PERIOD_S
from tirevs.engine.checkpoint import (
    CheckpointError,
    WheelCheckpoint,
    read_checkpoint,
    remove_leftovers,
    write_checkpoint,
)
from tirevs.engine.engine import Engine, WheelReport
from tirevs.errors import TirevsError
from tirevs.ratelimit import RateLimitedLog

__all__ = ["CheckpointWriter", "learnt_states", "resume_from_checkpoint"]

log = logging.getLogger(DAEMON_LOGGER)


class CheckpointWriter:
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
            self._log_error(time.monotonic(), "cannot write the checkpoint %s (%d failed so far); "
                            "the previous one is kept", self.last_error, self.errors)
        else:
            self.writes += 1
        self.last_write_s = time.monotonic() - t0

    def finish(self, engine: Engine, reports: Sequence[WheelReport]) -> None:
        """Write the last checkpoint (the states :func:`learnt_states` gives) and end the
        thread; logged (observer thread, at shutdown)."""
        try:
            wheels = learnt_states(engine, reports)
        except Exception:  # the state of a failed engine: keep the previous checkpoint
            log.exception("no final checkpoint")
            wheels = []
        writes = self.writes
        if not self.close(wheels, JOIN_TIMEOUT_S):
            log.error("checkpoint thread did not stop within %.0f s", JOIN_TIMEOUT_S)
        elif self.writes > writes:
            log.info("checkpoint of %d wheel(s) written to %s", len(wheels), self.path)


def learnt_states(engine: Engine, reports: Sequence[WheelReport]) -> list[WheelCheckpoint]:
    """The engine's slow states of the wheels valid in ``reports``: a wheel whose inputs are
    stale has learnt nothing since they stopped (observer thread)."""
    valid = {r.location for r in reports if r.valid}
    return [w for w in engine.checkpoint() if w.location in valid]


def resume_from_checkpoint(config: ServiceConfig, engine: Engine) -> CheckpointWriter | None:
    """With ``service.checkpoint_file``: check that it can be written, seed ``engine`` from
    it if it is usable (else one line says why not), and make its writer (not started).

    Raises
    ------
    TirevsError
        If the checkpoint's folder does not exist or cannot be written, or the checkpoint
        is a folder.
    """
    settings = config.service
    if not settings.checkpoint_file:
        return None
    path = Path(settings.checkpoint_file)
    folder = path.parent
    where = f"{config.source}: " if config.source else ""
    if not folder.is_dir():
        raise TirevsError(f"{where}service.checkpoint_file: no such folder {folder}")
    if path.is_dir():
        raise TirevsError(f"{where}service.checkpoint_file: {path} is a folder")
    if not os.access(folder, os.W_OK | os.X_OK):
        raise TirevsError(f"{where}service.checkpoint_file: cannot write in {folder}")
    fp = engine.fingerprint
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
            n = engine.resume(resumed)
            log.info("resumed %d wheel(s) from checkpoint %s, written %.0f s ago", n,
                     path, time.time() - wall)
    return CheckpointWriter(path, fp, settings.checkpoint_max_age_s, resumed, wall)
