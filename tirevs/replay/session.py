"""The replay of one log: a fresh :class:`~tirevs.engine.engine.Engine` fed the log's frames
as the daemon would have received them, its outputs written as they come, and the counts
that make the :class:`~tirevs.replay.summary.ReplaySummary`.

How replay stands in for the daemon (receive filter, polls at the frame time stamps and at
the daemon's receive timeout) is described in docs/architecture.md (replay).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import time
from collections import Counter
from collections.abc import Callable
from pathlib import Path
from typing import ClassVar

import numpy as np

from tirevs.config import ServiceConfig
from tirevs.engine.engine import (
    GAP_RESEED_S,
    POLL_CLOCK_BACK_S,
    Engine,
    OutFrame,
    WheelReport,
)
from tirevs.engine.kernel import IDLE
from tirevs.engine.report import ALL_OK, NAMES, Reason
from tirevs.j1939.ids import INPUT_NAMES, INPUT_PGNS, PGN_EEC1, PGN_ETC2, PGN_ID_MASK
from tirevs.logs import FrameBatch, LogReader, open_log
from tirevs.logs.candump import format_candump_line
from tirevs.replay.outputs import csv_header, csv_row
from tirevs.replay.plot import EstimateSeries, plot_series
from tirevs.replay.progress import ReplayProgress
from tirevs.replay.summary import InputPresence, ReplaySummary, input_presence

__all__ = ["IDLE_POLLS_MAX_S", "LogReplay", "ReplayJob", "ReplayOptions", "replay_log"]

#: the daemon's idle polls are replayed for at most this long after the last input [s]
IDLE_POLLS_MAX_S = GAP_RESEED_S
#: (the reason compared with once per quantity and row: a module's name)
_OK = Reason.OK


@dataclasses.dataclass(frozen=True)
class ReplayJob:
    """One log to replay, where its outputs go, and its place among the logs replayed."""

    log_path: Path
    csv_path: Path
    out_log_path: Path
    plot_path: Path | None = None
    index: int = 0
    total: int = 1


@dataclasses.dataclass(frozen=True)
class ReplayOptions:
    """How every log is replayed (see :func:`tirevs.replay.replay`)."""

    fmt: str | None = None
    strict: bool = False
    merge_inputs: bool = False
    truth: Path | None = None


def replay_log(config: ServiceConfig, job: ReplayJob, options: ReplayOptions,
               progress: Callable[[ReplayProgress], None] | None = None) -> ReplaySummary:
    """Replay one log (a function, so that a worker process can run it)."""
    return LogReplay(config, job, options, progress).run()


def _receive_table(engine: Engine) -> tuple[frozenset[int], list[tuple[int, frozenset[int]]]]:
    """The daemon's receive filters as one lookup on ``arbitration_id & 0x03FFFF00``.

    Returns the keys that pass (the input PGNs, and other received PGNs such as address
    claims) and the filters that do not fit them, as ``(mask, ids)`` groups to test one by
    one. A filter whose mask lacks at most 8 of the PGN bits (address claims and requests,
    any destination) is expanded into keys.
    """
    keys: set[int] = set()
    slow: dict[int, set[int]] = {}
    for f in engine.can_filters():
        mask = int(f["can_mask"]) & 0x1FFFFFFF
        ident = int(f["can_id"]) & mask
        free = PGN_ID_MASK & ~mask
        if mask & ~PGN_ID_MASK or free.bit_count() > 8:
            slow.setdefault(mask, set()).add(ident)
            continue
        bits = [b for b in range(29) if free >> b & 1]
        for combo in range(1 << len(bits)):
            keys.add(ident | sum(1 << b for k, b in enumerate(bits) if combo >> k & 1))
    return frozenset(keys), [(m, frozenset(ids)) for m, ids in slow.items()]


def _used_pgns(config: ServiceConfig) -> set[int]:
    used = {INPUT_PGNS[w.speed_signal.split(".")[0]] for w in config.wheels}
    used.add(INPUT_PGNS[config.speed_reference.split(".")[0]])
    used.add(PGN_EEC1)
    if not config.torque.gear_ratio:
        used.add(PGN_ETC2)
    return used


class LogReplay:
    """The replay of one log: the engine, the output files, the counters; :meth:`run` once.

    One read loop over the reader's batches. A batch's ordinary frames that pass the
    receive filter go to :meth:`Engine.ingest` as arrays, its other frames one by one to
    :meth:`_frame` (the daemon's call, :meth:`Engine.on_frame`), in file order; when every
    frame must be seen in order (``merge_inputs``, or receive filters that do not fit the
    lookup table) all of them go to :meth:`_frame`.
    """

    #: every frame through :meth:`_frame`, as the daemon receives it (the same results as
    #: the arrays through ``Engine.ingest``, which the tests check)
    frame_by_frame: ClassVar[bool] = False

    def __init__(self, config: ServiceConfig, job: ReplayJob, options: ReplayOptions,
                 progress: Callable[[ReplayProgress], None] | None = None) -> None:
        self.config = config
        self.job = job
        self.options = options
        self.progress = progress
        self.started = time.perf_counter()
        self.warning_events: list[tuple[float, str, int]] = []
        self.engine = engine = Engine(config, on_warning=self._on_warning)
        self._on_frame = engine.on_frame
        self._poll = engine.poll
        self._bus_clock = engine.bus_clock
        self._tick = min(0.02, 0.2 / config.output.estimate_rate_hz)
        self._received, self._slow_filters = _receive_table(engine)
        self._keys = np.array(sorted(self._received), dtype=np.uint32)
        self.series = EstimateSeries() if job.plot_path is not None else None
        self.sent: Counter[str] = Counter()
        self.rows = 0
        self.available = [0] * len(NAMES)  # rows with each quantity available
        self.first_t = self.last_t = math.nan
        self.channel = "can0"
        # the engine's bus clock after the last input frame (none yet), when the daemon's
        # receive timeout would make it poll next, and how many timeouts since that frame
        self._t_poll = math.inf
        self._next_idle = math.inf
        self._k_idle = 1
        self._write_csv: Callable[[str], object] = _unopened
        self._write_log: Callable[[str], object] = _unopened

    def _on_warning(self, r: WheelReport) -> None:
        self.warning_events.append((r.t_s, r.name, r.warning))

    def _reader_progress(self, r: LogReader) -> None:
        assert self.progress is not None
        job = self.job
        self.progress(ReplayProgress(str(job.log_path), job.index, job.total, r.frames,
                                     r.bytes_read, r.size_bytes,
                                     time.perf_counter() - self.started))

    # ------------------------------------------------------------------ the run
    def run(self) -> ReplaySummary:
        """Read the log through the engine, write the outputs, return the summary."""
        job, opt = self.job, self.options
        reader = open_log(job.log_path, opt.fmt, strict=opt.strict,
                          progress=self._reader_progress if self.progress is not None
                          else None)
        job.csv_path.parent.mkdir(parents=True, exist_ok=True)
        job.out_log_path.parent.mkdir(parents=True, exist_ok=True)
        with open(job.csv_path, "w", encoding="utf-8", newline="") as fcsv, \
                open(job.out_log_path, "w", encoding="ascii", newline="\n") as flog:
            fcsv.write(csv_header())
            self._write_csv = fcsv.write
            self._write_log = flog.write
            self._read(reader)
        return self._summary(reader)

    def _read(self, reader: LogReader) -> None:
        """The read loop."""
        one_by_one = self.frame_by_frame or self.options.merge_inputs \
            or bool(self._slow_filters)
        frame = self._frame
        for batch in reader.batches():
            if not len(batch):
                continue
            if self.first_t != self.first_t:
                self.first_t = batch.first_t()
                if reader.names_interfaces and reader.channels:
                    self.channel = reader.channels[0]
            if one_by_one:
                for fr in batch.frames():
                    frame(*fr)
            else:
                self._batch(batch)
            self.last_t = batch.last_t()

    def _batch(self, batch: FrameBatch) -> None:
        """A batch: runs of ordinary frames that pass the filter to the engine's compiled
        path, the extras between them one by one (frames the filter drops need nothing)."""
        keep = batch.ext & np.isin(batch.arb & PGN_ID_MASK, self._keys)
        start = 0
        for pos, fr in batch.extras + [(len(batch.t), None)]:
            sel = np.flatnonzero(keep[start:pos]) + start
            if len(sel):
                self._ingest(batch.t[sel], batch.arb[sel], batch.length[sel],
                             batch.payload[sel])
            if fr is not None:
                self._frame(*fr)
            start = pos

    # ------------------------------------------------------------------ the daemon's steps
    def _frame(self, t: float, arb: int, data: bytes, ext: bool, rtr: bool, err: bool,
               fd: bool) -> None:
        """One frame as the daemon receives it (through its receive filter)."""
        passes = arb & PGN_ID_MASK in self._received or bool(self._slow_filters) and any(
            arb & mask in ids for mask, ids in self._slow_filters)
        merge = self.options.merge_inputs
        if not passes or not ext:  # the filters are for 29-bit identifiers
            # not an input: the daemon's receive filter drops it; error frames are only
            # counted
            if merge:
                if t > self._next_idle:
                    self._idle_polls(t)
                self._write_log(format_candump_line(t, arb, data, ext, rtr, err, fd,
                                                    self.channel))
            if err:
                self._on_frame(arb, data, t, is_extended=ext, is_remote=rtr, is_error=True,
                               is_fd=fd)
            return
        if t > self._next_idle:
            self._idle_polls(t)
        if merge:
            self._write_log(format_candump_line(t, arb, data, ext, rtr, err, fd, self.channel))
        self._on_frame(arb, data, t, ext, rtr, err, fd)
        nxt = self.engine.next_poll_s
        if not nxt - POLL_CLOCK_BACK_S <= t < nxt:  # else poll() would return []
            out = self._poll(t)
            if out:
                self._emit(out)
        self._settle()

    def _ingest(self, t: np.ndarray, arb: np.ndarray, length: np.ndarray,
                payload: np.ndarray) -> None:
        """Ordinary 29-bit data frames that pass the receive filter, in order: the engine's
        compiled path between the polls, the same steps as :meth:`_frame` each."""
        engine = self.engine
        ingest, poll, emit, tick = engine.ingest, self._poll, self._emit, self._tick
        publisher = engine.publisher
        next_idle = self._next_idle
        k, n = 0, t.shape[0]
        while k < n:
            if t[k] > next_idle:
                self._idle_polls(float(t[k]))
            k, why = ingest(t, arb, length, payload, k, polls=True, idle_s=tick)
            next_idle = self._settle()
            if why == IDLE:
                continue
            tf = float(t[k - 1])
            nxt = publisher.next_poll_s  # engine.next_poll_s
            if not nxt - POLL_CLOCK_BACK_S <= tf < nxt:
                out = poll(tf)
                if out:
                    emit(out)

    def _idle_polls(self, until: float) -> None:
        """The daemon's receive timeout: every tick without a frame, it polls; at most for
        :data:`IDLE_POLLS_MAX_S` (a longer silence and a clock step look the same in a log,
        and a stray time stamp far ahead must not make millions of polls)."""
        until = min(until, self._t_poll + IDLE_POLLS_MAX_S)
        while self._next_idle < until:
            out = self._poll(self._next_idle)
            if out:
                self._emit(out)
            self._k_idle += 1
            self._next_idle = self._t_poll + self._k_idle * self._tick

    def _settle(self) -> float:
        """After an input frame the daemon's idle timer starts again from its bus clock;
        returns when it runs out next."""
        self._t_poll = t_poll = float(self._bus_clock[0])  # engine.bus_time_s
        self._next_idle = nxt = t_poll + self._tick if t_poll > -math.inf else math.inf
        self._k_idle = 1
        return nxt

    def _emit(self, out: list[OutFrame]) -> None:
        """Frames the engine sends: into the output log; estimates also into the CSV."""
        channel, sent = self.channel, self.sent
        has_est = False
        t_out = out[0].t_s
        stamp = f"{t_out:.6f}"  # the frames of a poll share their time (and the reports)
        lines = []
        for f in out:
            lines.append(format_candump_line(f.t_s, f.arbitration_id, f.data, True,
                                             channel=channel,
                                             stamp=stamp if f.t_s is t_out else None))
            kind = f.kind
            sent[kind] += 1
            if kind == "estimate":
                has_est = True
        self._write_log("".join(lines))
        if has_est:
            t_rep, reps = self.engine.last_reports
            if t_rep != out[0].t_s:
                reps = self.engine.report(out[0].t_s)
            available = self.available
            all_ok = 0
            for r in reps:
                if r.valid:
                    q = r.quantities
                    if q is ALL_OK:
                        all_ok += 1
                    else:
                        for i in _ok_indices(q):
                            available[i] += 1
            if all_ok:
                for i in range(len(available)):
                    available[i] += all_ok
            self._write_csv("".join([csv_row(r, stamp if r.t_s is t_out else None)
                                     for r in reps]))
            self.rows += len(reps)
            if self.series is not None:
                for r in reps:
                    self.series.add(r)

    # ------------------------------------------------------------------ the summary
    def _inputs(self, t0: float, t1: float) -> tuple[InputPresence, ...]:
        engine = self.engine
        used = _used_pgns(self.config)
        presence = engine.presence()
        return tuple(input_presence(INPUT_NAMES.get(pgn, str(pgn)), pgn, pgn in used,
                                    presence[pgn], engine.stale_time_s(pgn), t0, t1)
                     for pgn in sorted(engine.codec.input_pgns,
                                       key=lambda p: (p not in used, INPUT_NAMES.get(p, ""))))

    def _warnings(self, reader: LogReader, inputs: tuple[InputPresence, ...]) -> list[str]:
        log_path = self.job.log_path
        frames = reader.frames
        warnings = []
        if not any(p.used and p.frames for p in inputs):
            used_names = ", ".join(p.name for p in inputs if p.used)
            warnings.append(f"{log_path}: none of the configured inputs ({used_names}) in "
                            f"{frames} frames: no estimates")
        else:
            for p in inputs:
                if p.used and not p.frames:
                    warnings.append(f"{log_path}: input {p.name} never seen: estimates stay "
                                    "not available")
        if not self.engine.reference.known and any(w.driven for w in self.config.wheels):
            warnings.append(f"{log_path}: no engine reference torque (no usable EC1 and "
                            "no torque.engine_reference_torque_nm): the driven wheels' "
                            "estimates stay not available")
        if frames and not reader.has_timestamps:
            warnings.append(f"{log_path}: the log has no time stamps (candump without -t): "
                            "every frame is at t = 0")
        if reader.stopped_early:
            warnings.append(f"{log_path}: reading stopped before the end of the file")
        lost_to = getattr(getattr(self.engine, "claimer", None), "lost_to", None)
        if lost_to is not None:
            warnings.append(f"{log_path}: a node with NAME {lost_to:#018x} took source "
                            f"address {self.config.output.source_address:#04x}: the daemon "
                            "went silent")
        if len(reader.channels) > 1:
            warnings.append(f"{log_path}: frames from several interfaces "
                            f"({', '.join(reader.channels)}) are replayed as one bus")
        return warnings

    def _summary(self, reader: LogReader) -> ReplaySummary:
        job = self.job
        frames = reader.frames
        # counters: frames the filter kept away from the engine count as ignored
        stats = self.engine.stats.as_dict()
        t0 = self.first_t if frames else 0.0
        t1 = self.last_t if frames else 0.0
        inputs = self._inputs(t0, t1)
        warnings = self._warnings(reader, inputs)
        plot_written = None
        if job.plot_path is not None:
            assert self.series is not None
            plot_series(self.series, job.plot_path, warning_events=self.warning_events,
                        truth=self.options.truth, title=job.log_path.name, t0=t0)
            plot_written = str(job.plot_path)
        elapsed = time.perf_counter() - self.started
        if self.progress is not None:
            self.progress(ReplayProgress(str(job.log_path), job.index, job.total, frames,
                                         reader.size_bytes, reader.size_bytes, elapsed,
                                         done=True))
        return ReplaySummary(
            log=str(job.log_path), format=reader.format + (".gz" if reader.compressed else ""),
            size_bytes=reader.size_bytes, csv_path=str(job.csv_path),
            log_path=str(job.out_log_path), plot_path=plot_written, frames=frames,
            to_engine=stats["frames"], decoded=stats["decoded"],
            ignored=frames - stats["frames"] + stats["ignored"], rejected=stats["rejected"],
            rejected_by_reason=dict(stats["rejected_by_reason"]),
            na_values=stats["na_values"], malformed=reader.malformed,
            malformed_messages=tuple(reader.messages), first_s=t0, last_s=t1,
            channels=tuple(reader.channels), inputs=inputs, estimates_written=self.rows,
            frames_sent=dict(self.sent), warnings_raised=stats["warnings_raised"],
            warnings_cleared=stats["warnings_cleared"],
            warning_events=tuple(self.warning_events), resets=stats["resets"],
            out_of_order=stats["out_of_order"], rate_limited=stats.get("rate_limited", 0),
            has_inputs=any(p.used and p.frames for p in inputs), warnings=tuple(warnings),
            elapsed_s=elapsed, read_to_end=not reader.stopped_early,
            reference_torque=self.engine.reference.describe(t0),
            available_rows=dict(zip(NAMES, self.available, strict=True)),
            gates=self.engine.gate_summary())


@functools.cache
def _ok_indices(q: tuple) -> tuple[int, ...]:
    """The indices of the quantities available in ``q`` (per combination seen)."""
    return tuple(i for i, reason in enumerate(q) if reason is _OK)


def _unopened(text: str) -> object:
    raise RuntimeError("the output files are not open")
