"""Offline replay of CAN logs through the engine, and real-time playback onto a bus.

Replay
------
:func:`replay` feeds each log through a fresh :class:`~tirevs.engine.engine.Engine` exactly as the
daemon (:mod:`tirevs.daemon.service`) would have seen it, deterministically and as fast as the CPU
allows (no threads; the only time is the log's):

* The daemon opens its bus with the codec's receive filters (the input PGNs, any source
  address), so it never sees other traffic. Replay applies the same filter first, by one set
  lookup on ``arbitration_id & 0x03FFFF00``; other frames are counted and skipped. Error
  frames go to :meth:`Engine.on_frame` only to be counted.
* For each frame that passes: :meth:`Engine.on_frame`, then :meth:`Engine.poll` at the
  frame's time stamp.
* When no frame arrives for a while the daemon still polls, every ``min(0.02, 0.2 /
  estimate_rate_hz)`` s after the last frame (its receive timeout), so that missing inputs
  show as stale estimates. Replay polls at the same instants of the log clock.

The estimates therefore depend only on the input frames, never on the background traffic
around them, and a log replayed twice gives byte-identical outputs.

Outputs, per log, in ``out_dir`` (``<stem>`` is the log's name without ``.gz`` and its format
suffix; several logs with the same stem get ``-2``, ``-3``, ...):

``<stem>.estimates.csv``
    Header, then one row per wheel each time the engine sends estimates (``estimate_rate_hz``),
    written as it goes: ``timestamp`` (log clock [s]), ``wheel``, ``tire_location`` (J1939
    SPN 929 code), ``valid`` (0/1), ``reason``, ``pressure_kpa``, ``temperature_degc``,
    ``radius_m``, ``crr``, ``warning`` (SPN 2587: 2 none, 3 under, 4 extreme under, 7 not
    available), ``loss_fraction``, ``quality`` (0-5, 7 n/a), ``v_mps``, ``omega_radps``. The
    estimate columns are **empty** when the row is not valid (pandas reads them as NaN), as
    the frames on the bus then say "not available".
``<stem>.tirevs.log``
    The frames the daemon would have sent (TIREVS_EST, TIRE1, TIRE2), as ``candump -L``
    lines that ``canplayer`` plays, on the log's interface name (``can0`` when the log does
    not say; ``canplayer vcan0=can0 -I FILE`` sends them elsewhere); with ``merge_inputs``
    the log's own frames too, in time order. A merged log keeps what the frame tuples carry:
    CAN FD frames are written with flags 0 (BRS/ESI are not kept), remote frames without
    their DLC, and every frame on the first interface of the log.

The :class:`ReplaySummary` of each log counts frames read, decoded, ignored and rejected by
reason, malformed lines, the time span, each input's presence (frames, longest gap, time
stale), warnings raised and cleared, estimates written; :meth:`ReplaySummary.format_summary`
prints it. A log holding none of the configured inputs gets a warning in its summary and
:func:`exit_code` is then non-zero.

Several logs run in parallel over the machine's cores (one process per log, results in the
input order); ``jobs=1`` replays them one after the other in this process.

Playback
--------
:func:`play` sends logs onto a python-can bus with their original timing, like
``canplayer``: ``gap_ms`` ignores the time stamps and sends one frame every ``gap_ms`` (``-g``
with ``-t``), ``loop`` repeats (``-l``; ``math.inf`` for ever), ``skip_s`` skips gaps longer
than that (``-s``). It waits on an Event, so a signal handler that sets ``stop_event`` stops it
at once.
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import math
import os
import sys
import threading
import time
from array import array
from collections import Counter
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from tirevs.config import ServiceConfig
from tirevs.engine.engine import GAP_RESEED_S, POLL_CLOCK_BACK_S, Engine, WheelReport
from tirevs.engine.kernel import IDLE
from tirevs.engine.warning import level_name
from tirevs.errors import TirevsError
from tirevs.j1939.ids import (
    INPUT_NAMES,
    INPUT_PGNS,
    PGN_EEC1,
    PGN_ETC2,
    PGN_ID_MASK,
)
from tirevs.logs.candump import format_candump_line
from tirevs.logs.reader import FORMATS, LogReader, open_log

__all__ = [
    "CSV_COLUMNS",
    "InputPresence",
    "PlayStats",
    "ReplayProgress",
    "ReplaySummary",
    "exit_code",
    "main_replay",
    "output_paths",
    "parse_loop",
    "play",
    "plot_estimates",
    "replay",
    "terminal_progress",
]

#: columns of ``<stem>.estimates.csv``
CSV_COLUMNS = ("timestamp", "wheel", "tire_location", "valid", "reason", "pressure_kpa",
               "temperature_degc", "radius_m", "crr", "warning", "loss_fraction", "quality",
               "v_mps", "omega_radps")
_FORMAT_SUFFIXES = (".log", ".asc", ".blf", ".trc", ".csv", ".mf4", ".txt", ".candump")


# ---------------------------------------------------------------------------------------------
# Results
# ---------------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class InputPresence:
    """How one input PGN was present in a log.

    ``longest_gap_s`` is the longest time without a decoded frame, the stretch before the
    first and after the last frame of the log included, and ``longest_gap_at_s`` where it
    began (seconds from the start of the log); ``stale_s`` the total time the input was
    older than its staleness limit (``stale_multiple`` times its period); ``used`` whether
    the configuration reads it.
    """

    name: str
    pgn: int
    used: bool
    frames: int
    first_s: float
    last_s: float
    longest_gap_s: float
    longest_gap_at_s: float
    stale_s: float
    stale_limit_s: float


@dataclasses.dataclass(frozen=True)
class ReplaySummary:
    """What one replayed log contained and what replay wrote (see :meth:`format_summary`)."""

    log: str
    format: str
    size_bytes: int
    csv_path: str
    log_path: str
    plot_path: str | None
    frames: int
    to_engine: int
    decoded: int
    ignored: int
    rejected: int
    rejected_by_reason: dict[str, int]
    na_values: int
    malformed: int
    malformed_messages: tuple[str, ...]
    first_s: float
    last_s: float
    channels: tuple[str, ...]
    inputs: tuple[InputPresence, ...]
    estimates_written: int
    frames_sent: dict[str, int]
    warnings_raised: int
    warnings_cleared: int
    warning_events: tuple[tuple[float, str, int], ...]
    resets: int
    out_of_order: int
    rate_limited: int
    has_inputs: bool
    warnings: tuple[str, ...]
    elapsed_s: float

    @property
    def span_s(self) -> float:
        return self.last_s - self.first_s if self.frames else 0.0

    def format_summary(self) -> str:
        """A few lines for a person: counts, inputs, outputs, warnings."""
        lines = []
        rate = self.frames / self.elapsed_s if self.elapsed_s > 0 else math.inf
        lines.append(f"{self.log} ({self.format}, {_size(self.size_bytes)}): {self.frames} "
                     f"frames, {self.span_s:.3f} s of log time"
                     + (f" from {self.first_s:.6f} to {self.last_s:.6f}" if self.frames else "")
                     + f"; replayed in {self.elapsed_s:.2f} s ({rate:,.0f} frames/s)")
        rej = ", ".join(f"{k.lower().replace('_', ' ')} {v}" for k, v in
                        sorted(self.rejected_by_reason.items()))
        lines.append(f"  frames: {self.decoded} decoded, {self.ignored} ignored (not an input), "
                     f"{self.rejected} rejected{f' ({rej})' if rej else ''}; "
                     f"{self.na_values} not-available values; {self.malformed} malformed lines")
        for m in self.malformed_messages:
            lines.append(f"    {m}")
        if self.malformed > len(self.malformed_messages):
            lines.append(f"    ... and {self.malformed - len(self.malformed_messages)} more")
        for p in self.inputs:
            if not p.used and not p.frames:
                continue
            tag = "" if p.used else " (not used by this configuration)"
            if not p.frames:
                lines.append(f"  input {p.name}: missing for the whole log{tag}")
                continue
            lines.append(f"  input {p.name}: {p.frames} frames, longest gap {p.longest_gap_s:.3f}"
                         f" s at +{p.longest_gap_at_s:.3f} s, stale {p.stale_s:.3f} s "
                         f"(limit {p.stale_limit_s:g} s){tag}")
        sent = ", ".join(f"{v} {k}" for k, v in sorted(self.frames_sent.items()))
        lines.append(f"  outputs: {self.estimates_written} estimate rows; frames {sent or 'none'};"
                     f" warnings raised {self.warnings_raised}, cleared "
                     f"{self.warnings_cleared}; estimator resets {self.resets}"
                     + (f"; {self.out_of_order} frames out of time order"
                        if self.out_of_order else "")
                     + (f"; {self.rate_limited} frames held back by the rate limit"
                        if self.rate_limited else ""))
        for t, wheel, level in self.warning_events:
            lines.append(f"    +{t - self.first_s:.3f} s {wheel}: {level_name(level)}")
        wrote = [self.csv_path, self.log_path] + ([self.plot_path] if self.plot_path else [])
        lines.append(f"  wrote {', '.join(wrote)}")
        for w in self.warnings:
            lines.append(f"  warning: {w}")
        return "\n".join(lines)




def _size(n: int) -> str:
    for unit, scale in (("GB", 1e9), ("MB", 1e6), ("kB", 1e3)):
        if n >= scale:
            return f"{n / scale:.1f} {unit}"
    return f"{n} B"


@dataclasses.dataclass(frozen=True)
class ReplayProgress:
    """Progress of one log (``done`` at its end): for :func:`terminal_progress`."""

    log: str
    index: int
    total: int
    frames: int
    bytes_read: int
    size_bytes: int
    elapsed_s: float
    done: bool = False

    @property
    def fraction(self) -> float:
        return min(1.0, self.bytes_read / self.size_bytes) if self.size_bytes else 1.0

    @property
    def rate(self) -> float:
        return self.frames / self.elapsed_s if self.elapsed_s > 0 else 0.0


def terminal_progress(stream: TextIO | None = None,
                      min_interval_s: float = 0.2) -> Callable[[ReplayProgress], None] | None:
    """A progress callback that redraws one line on ``stream`` (default stderr) when it is a
    terminal; None (no progress) when it is not."""
    stream = stream if stream is not None else sys.stderr
    try:
        if not stream.isatty():
            return None
    except (AttributeError, ValueError):
        return None
    last = [0.0]

    def show(p: ReplayProgress) -> None:
        now = time.monotonic()
        if not p.done and now - last[0] < min_interval_s:
            return
        last[0] = now
        name = Path(p.log).name
        head = f"[{p.index + 1}/{p.total}] " if p.total > 1 else ""
        text = (f"{head}{name}: {p.frames:,} frames, {100 * p.fraction:5.1f} %, "
                f"{p.rate:,.0f} frames/s")
        stream.write(f"\r{text:<78.78}" + ("\n" if p.done else ""))
        stream.flush()

    return show


# ---------------------------------------------------------------------------------------------
# Replay of one log
# ---------------------------------------------------------------------------------------------

def _stem(path: Path) -> str:
    name = path.name
    if name.lower().endswith(".gz"):
        name = name[:-3]
    for suffix in _FORMAT_SUFFIXES:
        if name.lower().endswith(suffix) and len(name) > len(suffix):
            return name[: -len(suffix)]
    return Path(name).stem or name


def output_paths(log_paths: Sequence[str | os.PathLike], out_dir: str | os.PathLike
                 ) -> list[tuple[Path, Path]]:
    """``(<stem>.estimates.csv, <stem>.tirevs.log)`` in ``out_dir`` for each log; stems
    that repeat get ``-2``, ``-3``, ..."""
    out = Path(out_dir)
    seen: Counter = Counter()
    result = []
    for p in log_paths:
        stem = _stem(Path(p))
        seen[stem] += 1
        if seen[stem] > 1:
            stem = f"{stem}-{seen[stem]}"
        result.append((out / f"{stem}.estimates.csv", out / f"{stem}.tirevs.log"))
    return result


def _used_pgns(config: ServiceConfig) -> set[int]:
    used = {INPUT_PGNS[w.speed_signal.split(".")[0]] for w in config.wheels}
    used.add(INPUT_PGNS[config.speed_reference.split(".")[0]])
    used.add(PGN_EEC1)
    if not config.torque.gear_ratio:
        used.add(PGN_ETC2)
    return used


def _fmt(x: float, spec: str) -> str:
    return format(x, spec) if math.isfinite(x) else ""


def _csv_row(r: WheelReport) -> str:
    e = r.estimate
    name = _csv_text(r.name)
    if r.valid and math.isfinite(e.pressure_pa + e.temperature_degc + e.radius_m + e.crr
                                 + r.loss_fraction + e.v_mps + e.omega_radps):
        # the common case in one format (a sum is finite only if every term is)
        return (f"{r.t_s:.6f},{name},{r.location},1,{_csv_text(r.reason)},"
                f"{e.pressure_pa / 1000.0:.3f},{e.temperature_degc:.3f},{e.radius_m:.6f},"
                f"{e.crr:.7f},{r.warning},{r.loss_fraction:.5f},{r.quality},{e.v_mps:.4f},"
                f"{e.omega_radps:.4f}\n")
    if r.valid:
        vals = (_fmt(e.pressure_pa / 1000.0, ".3f"), _fmt(e.temperature_degc, ".3f"),
                _fmt(e.radius_m, ".6f"), _fmt(e.crr, ".7f"), _fmt(r.loss_fraction, ".5f"),
                _fmt(e.v_mps, ".4f"), _fmt(e.omega_radps, ".4f"))
    else:
        vals = ("",) * 7
    return (f"{r.t_s:.6f},{name},{r.location},{1 if r.valid else 0},{_csv_text(r.reason)},"
            f"{vals[0]},{vals[1]},{vals[2]},{vals[3]},{r.warning},{vals[4]},{r.quality},"
            f"{vals[5]},{vals[6]}\n")


def _csv_text(s: str) -> str:
    if "," in s or '"' in s or "\n" in s:
        return '"' + s.replace('"', '""') + '"'
    return s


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


def _presence(name: str, pgn: int, used: bool, seen: tuple, limit: float, t0: float,
              t1: float) -> InputPresence:
    """An input's presence over the log ``[t0, t1]`` from the engine's record of the frames
    it used (:meth:`Engine.presence`), the log's start and end counted as gaps too."""
    frames, first, last, longest, longest_at, stale = seen
    if frames == 0:
        span = max(t1 - t0, 0.0)
        return InputPresence(name, pgn, used, 0, math.nan, math.nan, span, 0.0, span, limit)
    for start, end in ((t0, first), (last, t1)):
        g = end - start
        if g > longest:
            longest, longest_at = g, start
        if g > limit:
            stale += g - limit
    return InputPresence(name, pgn, used, frames, first, last, longest, longest_at - t0,
                         stale, limit)


def _first_time(batch: Any) -> float:
    """The time stamp of a batch's first frame (the batch has one)."""
    if batch.extras and batch.extras[0][0] == 0 or not len(batch.t):
        return batch.extras[0][1][0]
    return float(batch.t[0])


def _last_time(batch: Any) -> float:
    """The time stamp of a batch's last frame (the batch has one)."""
    if batch.extras and batch.extras[-1][0] == len(batch.t):
        return batch.extras[-1][1][0]
    return float(batch.t[-1])


#: read candump -L logs in batches through the engine's compiled path (False: frame by frame
#: through ``Engine.on_frame``, the daemon's call; the same results, which the tests check)
BATCHES = True
#: the daemon's idle polls are replayed for at most this long after the last input [s]
IDLE_POLLS_MAX_S = GAP_RESEED_S


def _replay_one(config: ServiceConfig, log_path: Path, csv_path: Path, out_log_path: Path, *,
                fmt: str | None, strict: bool, merge_inputs: bool,
                progress: Callable[[ReplayProgress], None] | None, index: int, total: int,
                plot_path: Path | None, truth: Path | None) -> ReplaySummary:
    started = time.perf_counter()
    warning_events: list[tuple[float, str, int]] = []

    def on_warning(r: WheelReport) -> None:
        warning_events.append((r.t_s, r.name, r.warning))

    engine = Engine(config, on_warning=on_warning)
    codec = engine.codec
    tick = min(0.02, 0.2 / config.output.estimate_rate_hz)
    received, slow_filters = _receive_table(engine)

    reader_cb = None
    if progress is not None:
        def reader_cb(r: LogReader) -> None:
            progress(ReplayProgress(str(log_path), index, total, r.frames, r.bytes_read,
                                    r.size_bytes, time.perf_counter() - started))

    reader = open_log(log_path, fmt, strict=strict, progress=reader_cb)
    series = _Series() if plot_path is not None else None
    csv_path.parent.mkdir(parents=True, exist_ok=True)
    out_log_path.parent.mkdir(parents=True, exist_ok=True)
    sent: Counter = Counter()
    n_rows = 0
    first_t = last_t = math.nan
    channel = "can0"

    with open(csv_path, "w", encoding="utf-8", newline="") as fcsv, \
            open(out_log_path, "w", encoding="ascii", newline="\n") as flog:
        fcsv.write(",".join(CSV_COLUMNS) + "\n")
        write_csv = fcsv.write
        write_log = flog.write
        st = engine.stats
        on_frame = engine.on_frame
        poll = engine.poll
        report = engine.report

        def emit(out: list) -> None:
            nonlocal n_rows
            has_est = False
            for f in out:
                write_log(format_candump_line(f.t_s, f.arbitration_id, f.data, True,
                                              channel=channel))
                sent[f.kind] += 1
                if f.kind == "estimate":
                    has_est = True
            if has_est:
                t_rep, reps = engine.last_reports
                if t_rep != out[0].t_s:
                    reps = report(out[0].t_s)
                for r in reps:
                    write_csv(_csv_row(r))
                n_rows += len(reps)
                if series is not None:
                    for r in reps:
                        series.add(r)

        t_poll = math.inf  # the engine's bus clock after the last input frame (none yet)
        next_idle = math.inf  # when the daemon's receive timeout would make it poll
        k_idle = 1

        def idle_polls(until: float) -> None:
            # the daemon's receive timeout: every tick without a frame, it polls; at most
            # for IDLE_POLLS_MAX_S (a longer silence and a clock step look the same in a
            # log, and a stray time stamp far ahead must not make millions of polls)
            nonlocal next_idle, k_idle
            until = min(until, t_poll + IDLE_POLLS_MAX_S)
            while next_idle < until:
                out = poll(next_idle)
                if out:
                    emit(out)
                k_idle += 1
                next_idle = t_poll + k_idle * tick

        def settle() -> None:
            # after an input frame the daemon's idle timer starts again from its bus clock
            nonlocal t_poll, next_idle, k_idle
            t_poll = engine.bus_time_s
            next_idle = t_poll + tick if t_poll > -math.inf else math.inf
            k_idle = 1

        def one(t: float, arb: int, data: bytes, ext: bool, rtr: bool, err: bool,
                fd: bool) -> None:
            """One frame as the daemon receives it (through its receive filter)."""
            passes = arb & PGN_ID_MASK in received or bool(slow_filters) and any(
                arb & mask in ids for mask, ids in slow_filters)
            if not passes or not ext:  # the filters are for 29-bit identifiers
                # not an input: the daemon's receive filter drops it; error frames are
                # only counted
                if merge_inputs:
                    if t > next_idle:
                        idle_polls(t)
                    write_log(format_candump_line(t, arb, data, ext, rtr, err, fd, channel))
                if err:
                    on_frame(arb, data, t, is_extended=ext, is_remote=rtr, is_error=True,
                             is_fd=fd)
                return
            if t > next_idle:
                idle_polls(t)
            if merge_inputs:
                write_log(format_candump_line(t, arb, data, ext, rtr, err, fd, channel))
            on_frame(arb, data, t, ext, rtr, err, fd)
            nxt = engine.next_poll_s
            if not nxt - POLL_CLOCK_BACK_S <= t < nxt:  # else poll() would return []
                out = poll(t)
                if out:
                    emit(out)
            settle()

        def ingest_inputs(t, arb, length, payload) -> None:
            """Ordinary 29-bit data frames that pass the receive filter, in order: the
            engine's compiled path between the polls, the same steps as ``one`` each."""
            k, n = 0, t.shape[0]
            while k < n:
                if t[k] > next_idle:
                    idle_polls(float(t[k]))
                k, why = engine.ingest(t, arb, length, payload, k, polls=True, idle_s=tick)
                settle()
                if why == IDLE:
                    continue
                tf = float(t[k - 1])
                nxt = engine.next_poll_s
                if not nxt - POLL_CLOCK_BACK_S <= tf < nxt:
                    out = poll(tf)
                    if out:
                        emit(out)

        batched = BATCHES and reader.format == "candump" and not merge_inputs \
            and not slow_filters
        if batched:
            keys = np.array(sorted(received), dtype=np.uint32)
            for batch in reader.batches():
                if not len(batch.t) and not batch.extras:
                    continue
                if first_t != first_t:
                    first_t = _first_time(batch)
                    if reader.channels:
                        channel = reader.channels[0]
                keep = batch.ext & np.isin(batch.arb & PGN_ID_MASK, keys)
                start = 0
                for pos, fr in batch.extras + [(len(batch.t), None)]:
                    sel = np.flatnonzero(keep[start:pos]) + start
                    if len(sel):
                        ingest_inputs(batch.t[sel], batch.arb[sel], batch.length[sel],
                               batch.payload[sel])
                    if fr is not None:
                        one(*fr)
                    start = pos
                last_t = _last_time(batch)
        else:
            for fr in reader:
                if first_t != first_t:
                    first_t = fr[0]
                    if reader.format.startswith("candump") and reader.channels:
                        channel = reader.channels[0]
                one(*fr)
                last_t = fr[0]
    frames = reader.frames
    # counters: frames the filter kept away from the engine count as ignored
    stats = st.as_dict()
    ignored = frames - stats["frames"] + stats["ignored"]
    used = _used_pgns(config)
    t0 = first_t if frames else 0.0
    t1 = last_t if frames else 0.0
    presence = engine.presence()
    inputs = tuple(_presence(INPUT_NAMES.get(pgn, str(pgn)), pgn, pgn in used,
                             presence[pgn], engine.stale_time_s(pgn), t0, t1)
                   for pgn in sorted(codec.input_pgns, key=lambda p: (p not in used,
                                                                      INPUT_NAMES.get(p, ""))))
    warnings = []
    has_inputs = any(p.used and p.frames for p in inputs)
    used_names = ", ".join(p.name for p in inputs if p.used)
    if not has_inputs:
        warnings.append(f"{log_path}: none of the configured inputs ({used_names}) in "
                        f"{frames} frames: no estimates")
    else:
        for p in inputs:
            if p.used and not p.frames:
                warnings.append(f"{log_path}: input {p.name} never seen: estimates stay not "
                                "available")
    if frames and not reader.has_timestamps:
        warnings.append(f"{log_path}: the log has no time stamps (candump without -t): every "
                        "frame is at t = 0")
    if reader.stopped_early:
        warnings.append(f"{log_path}: reading stopped before the end of the file")
    lost_to = getattr(getattr(engine, "claimer", None), "lost_to", None)
    if lost_to is not None:
        warnings.append(f"{log_path}: a node with NAME {lost_to:#018x} took source address "
                        f"{config.output.source_address:#04x}: the daemon went silent")
    if len(reader.channels) > 1:
        warnings.append(f"{log_path}: frames from several interfaces "
                        f"({', '.join(reader.channels)}) are replayed as one bus")
    plot_written = None
    if plot_path is not None:
        _plot(series, plot_path, warning_events=warning_events, truth=truth,
              title=log_path.name, t0=t0)
        plot_written = str(plot_path)
    elapsed = time.perf_counter() - started
    if progress is not None:
        progress(ReplayProgress(str(log_path), index, total, frames, reader.size_bytes,
                                reader.size_bytes, elapsed, done=True))
    return ReplaySummary(
        log=str(log_path), format=reader.format + (".gz" if reader.compressed else ""),
        size_bytes=reader.size_bytes, csv_path=str(csv_path), log_path=str(out_log_path),
        plot_path=plot_written, frames=frames, to_engine=stats["frames"],
        decoded=stats["decoded"], ignored=ignored, rejected=stats["rejected"],
        rejected_by_reason=dict(stats["rejected_by_reason"]), na_values=stats["na_values"],
        malformed=reader.malformed, malformed_messages=tuple(reader.messages),
        first_s=t0, last_s=t1, channels=tuple(reader.channels), inputs=inputs,
        estimates_written=n_rows, frames_sent=dict(sent),
        warnings_raised=stats["warnings_raised"], warnings_cleared=stats["warnings_cleared"],
        warning_events=tuple(warning_events), resets=stats["resets"],
        out_of_order=stats["out_of_order"], rate_limited=stats.get("rate_limited", 0),
        has_inputs=has_inputs, warnings=tuple(warnings),
        elapsed_s=elapsed)


# ---------------------------------------------------------------------------------------------
# Several logs
# ---------------------------------------------------------------------------------------------

def replay(config: ServiceConfig, log_paths: Sequence[str | os.PathLike], *,
           out_dir: str | os.PathLike, fmt: str | None = None, strict: bool = False,
           merge_inputs: bool = False,
           progress: Callable[[ReplayProgress], None] | None = None,
           plot: str | os.PathLike | None = None, truth: str | os.PathLike | None = None,
           jobs: int | None = None) -> list[ReplaySummary]:
    """Replay logs through the engine; write the estimates CSV and the output log of each.

    Parameters
    ----------
    config : ServiceConfig
        Wheels, torque chain, estimator, outputs (as for ``tirevs run``).
    log_paths : sequence of path
        The logs, each replayed on its own from a fresh engine.
    out_dir : path
        Folder of the outputs (created).
    fmt : str, optional
        Force the log format (one of :data:`tirevs.logs.reader.FORMATS`), else detected per file.
    strict : bool
        Stop at the first malformed line (:class:`~tirevs.errors.LogFormatError`).
    merge_inputs : bool
        Write the log's own frames into ``<stem>.tirevs.log`` too.
    progress : callable, optional
        Called with a :class:`ReplayProgress` about once per megabyte and at the end of each
        log (with several logs in parallel: only at the end of each).
    plot : path, optional
        PNG of the estimates against time (needs matplotlib); with several logs,
        ``<plot stem>-<log stem>.png`` beside it.
    truth : path, optional
        Ground-truth CSV (``t_s, location, pressure_kpa, temperature_degc, radius_m, crr``)
        overlaid on the plot.
    jobs : int, optional
        Worker processes for several logs (default: one per core, at most one per log);
        1 replays in this process.

    Returns
    -------
    list of ReplaySummary
        In the order of ``log_paths``.

    Raises
    ------
    LogFormatError
        A log cannot be opened or its format is unknown (checked for every log before any
        is replayed), or, with ``strict``, a malformed line.
    """
    paths = [Path(p) for p in log_paths]
    if not paths:
        raise TirevsError("no log to replay")
    if fmt is not None and fmt not in FORMATS:
        raise TirevsError(f"unknown log format {fmt!r} (known: {', '.join(FORMATS)})")
    for p in paths:
        open_log(p, fmt)  # fail early, naming the file, before any work
    if plot is not None:
        _require_matplotlib()
    outs = output_paths(paths, out_dir)
    plots: list[Path | None] = [None] * len(paths)
    if plot is not None:
        plot = Path(plot)
        if len(paths) == 1:
            plots = [plot]
        else:
            plots = [plot.with_name(f"{plot.stem}-{c.name[:-len('.estimates.csv')]}"
                                    f"{plot.suffix or '.png'}") for c, _ in outs]
    truth_path = Path(truth) if truth is not None else None
    n = len(paths)
    workers = min(jobs or os.cpu_count() or 1, n)
    kw = {"fmt": fmt, "strict": strict, "merge_inputs": merge_inputs, "truth": truth_path}
    if workers <= 1:
        return [_replay_one(config, p, c, o, progress=progress, index=i, total=n,
                            plot_path=pl, **kw)
                for i, (p, (c, o), pl) in enumerate(zip(paths, outs, plots))]
    with ProcessPoolExecutor(max_workers=workers) as pool:
        futures = [pool.submit(_replay_one, config, p, c, o, progress=None, index=i, total=n,
                               plot_path=pl, **kw)
                   for i, (p, (c, o), pl) in enumerate(zip(paths, outs, plots))]
        results = []
        for i, fut in enumerate(futures):
            s = fut.result()
            if progress is not None:
                progress(ReplayProgress(s.log, i, n, s.frames, s.size_bytes, s.size_bytes,
                                        s.elapsed_s, done=True))
            results.append(s)
    return results


def exit_code(summaries: Sequence[ReplaySummary]) -> int:
    """0 if every log held configured inputs, else 1 (for the command line)."""
    return 0 if all(s.has_inputs for s in summaries) else 1


# ---------------------------------------------------------------------------------------------
# Plot
# ---------------------------------------------------------------------------------------------

def _require_matplotlib() -> Any:
    try:
        import matplotlib
    except ImportError:
        raise TirevsError("--plot needs matplotlib, which is not installed "
                          "(pip install matplotlib, or pip install tirevs[plot])") from None
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _read_truth(path: Path) -> dict[int, dict[str, list[float]]]:
    need = ("t_s", "location", "pressure_kpa", "temperature_degc", "radius_m", "crr")
    out: dict[int, dict[str, list[float]]] = {}
    try:
        with open(path, encoding="utf-8", newline="") as f:
            rd = csv.DictReader(f)
            missing = [c for c in need if c not in (rd.fieldnames or ())]
            if missing:
                raise TirevsError(f"{path}: truth CSV lacks column(s) {', '.join(missing)}")
            for lineno, row in enumerate(rd, 2):
                try:
                    loc = int(row["location"], 0)
                    vals = {k: float(row[k]) if row[k] not in ("", None) else math.nan
                            for k in need if k != "location"}
                except ValueError as exc:
                    raise TirevsError(f"{path}:{lineno}: {exc}") from None
                d = out.setdefault(loc, {k: [] for k in need if k != "location"})
                for k, v in vals.items():
                    d[k].append(v)
    except OSError as exc:
        raise TirevsError(f"{path}: cannot read: {exc.strerror or exc}") from None
    return out


_PANELS = (("pressure_kpa", "pressure [kPa]"), ("temperature_degc", "temperature [degC]"),
           ("radius_m", "effective radius [m]"), ("crr", "rolling resistance [-]"))


class _Series:
    """The estimates of each wheel for the plot, as float arrays (8 bytes a value); not
    valid estimates are NaN."""

    def __init__(self) -> None:
        self.by_wheel: dict[tuple[str, int], dict[str, array]] = {}

    def add(self, r: WheelReport) -> None:
        d = self.by_wheel.get((r.name, r.location))
        if d is None:
            d = self.by_wheel[(r.name, r.location)] = {
                k: array("d") for k in ("t", *(key for key, _ in _PANELS))}
        e = r.estimate
        nan = math.nan
        ok = r.valid
        d["t"].append(r.t_s)
        d["pressure_kpa"].append(e.pressure_pa / 1000.0 if ok else nan)
        d["temperature_degc"].append(e.temperature_degc if ok else nan)
        d["radius_m"].append(e.radius_m if ok else nan)
        d["crr"].append(e.crr if ok else nan)


def plot_estimates(rows: Sequence[WheelReport], path: str | os.PathLike, *,
                   warning_events: Sequence[tuple[float, str, int]] = (),
                   truth: str | os.PathLike | None = None, title: str = "",
                   t0: float = 0.0) -> None:
    """PNG of pressure, temperature, radius and rolling resistance against time per wheel.

    Time is in seconds from ``t0`` (the start of the log). Invalid estimates are gaps;
    warning changes are vertical lines (red: raised, green: cleared). ``truth`` rows are
    dashed; their time stamps are taken on the log clock, or as seconds from the start of
    the log when they are all far below ``t0`` (a simulator's own clock).
    """
    series = _Series()
    for r in rows:
        series.add(r)
    _plot(series, path, warning_events=warning_events, truth=truth, title=title, t0=t0)


def _plot(series: _Series, path: str | os.PathLike, *,
          warning_events: Sequence[tuple[float, str, int]], truth: str | os.PathLike | None,
          title: str, t0: float) -> None:
    plt = _require_matplotlib()
    panels = _PANELS
    by_wheel = series.by_wheel
    tru = _read_truth(Path(truth)) if truth is not None else {}
    fig, axes = plt.subplots(len(panels), 1, sharex=True, figsize=(10, 9))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, ((name, loc), d) in enumerate(sorted(by_wheel.items(), key=lambda kv: kv[0][1])):
        c = colours[i % len(colours)]
        for ax, (key, label) in zip(axes, panels):
            ax.plot([t - t0 for t in d["t"]], d[key], color=c, lw=1.0,
                    label=f"{name} (0x{loc:02X})")
            ax.set_ylabel(label)
        td = tru.get(loc)
        if td:
            ts = td["t_s"]
            # truth on the simulator's own clock (from 0) beside a log on the epoch clock
            shift = t0 if ts and t0 > 1e6 and max(ts) < t0 - 1e6 else 0.0
            tt = [t + shift - t0 for t in ts]
            for ax, (key, _) in zip(axes, panels):
                ax.plot(tt, td[key], color=c, lw=1.0, ls="--", label=f"truth 0x{loc:02X}")
    for t, _, level in warning_events:
        for ax in axes:
            ax.axvline(t - t0, color="tab:red" if level in (3, 4) else "tab:green", lw=0.8,
                       alpha=0.7)
    if by_wheel:
        axes[0].legend(loc="best", fontsize="small")
    else:
        axes[0].text(0.5, 0.5, "no estimates", transform=axes[0].transAxes, ha="center")
    axes[-1].set_xlabel("time from the start of the log [s]")
    if title:
        axes[0].set_title(title)
    fig.tight_layout()
    fig.savefig(str(path), dpi=100)
    plt.close(fig)


# ---------------------------------------------------------------------------------------------
# Real-time playback
# ---------------------------------------------------------------------------------------------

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


# ---------------------------------------------------------------------------------------------
# Command line (called by tirevs.cli)
# ---------------------------------------------------------------------------------------------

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
    for s in summaries:
        print(s.format_summary(), file=out)
    for s in summaries:
        for w in s.warnings:
            print(f"tirevs: warning: {w}", file=err)
    return exit_code(summaries)


def _main_play(args: argparse.Namespace, config: ServiceConfig, out: TextIO) -> int:
    import signal

    from tirevs.daemon.bus import open_bus

    opt = vars(args)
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
          f"{cfg.bus.interface} {cfg.bus.channel}; {stats.send_errors} send errors, "
          f"{stats.error_frames_skipped} error frames skipped"
          + (", stopped" if stats.stopped else ""), file=out)
    return 0 if not stats.send_errors else 1
